//! The scheduler: one thread for the source and one per stage group, connected by bounded
//! queues, with packets recycled through a pool.
//!
//! ```text
//!  source ─q─► perception ─q─► features ─q─► tracking (intra, extra) ─q─► output ──────┐
//!    ▲                                                                                  │
//!    └───────────────────────────── packet pool (recycled buffers) ◄────────────────────┘
//! ```
//!
//! Lock-step mode blocks on full queues (nothing is dropped; deterministic). Real-time mode
//! paces the source at the recorded frame times and applies the configured overflow policy;
//! every drop is counted. Shutdown: at end of input, or when the stop flag is raised
//! (SIGINT/SIGTERM), the source stops, the queues drain, every stage's `finish` runs.

use super::degrade::{DegradeLadder, Rung};
use super::notify::Notifier;
use super::packet::Packet;
use super::queue::{queue, QueueCounters, QueueRx, QueueTx, SendOutcome};
use super::stage::{Stage, StageOutcome};
use super::stats::{bump, peak_rss_mb, process_cpu_s, rss_mb, RunStats, StageStats};
use crate::capture::{FillOutcome, FrameSource};
use crate::config::{Mode, Overflow};
use anyhow::Context as _;
use crossbeam::channel;
use opencv::imgproc;
use opencv::prelude::*;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often blocked threads look at the stop flag.
const POLL: Duration = Duration::from_millis(50);
/// How many stage errors are logged in full before only counting them.
const LOGGED_ERRORS: u64 = 5;
/// Pool slots per queue beyond its capacity (the packet in work on each side, a spare).
const POOL_SLACK: usize = 3;
/// Resident memory is sampled into stats.json `rss_mb_by_frame` every this many frames read
/// (RSS flatness over long runs; one `/proc` read per sample).
const RSS_SAMPLE_FRAMES: u64 = 1000;

/// `stats.json` snapshots taken on request (SIGUSR1) while the run goes on.
#[derive(Clone, Debug)]
pub struct SnapshotOptions {
    /// Raised (by the SIGUSR1 handler) to ask for a snapshot; lowered when it is taken.
    pub request: Arc<AtomicBool>,
    /// Where each snapshot is written, atomically (the run's `stats.json`).
    pub path: PathBuf,
}

/// Scheduling options.
#[derive(Clone, Debug)]
pub struct PipelineOptions {
    /// Lock-step or real-time.
    pub mode: Mode,
    /// Capacity of each queue.
    pub queue_capacity: usize,
    /// Overflow policy in real-time mode.
    pub overflow: Overflow,
    /// Per-stage budget, ms.
    pub budget_ms: f64,
    /// Stop after this many frames (0 = all).
    pub max_frames: usize,
    /// Raised to stop the run early (signals, tests).
    pub stop: Arc<AtomicBool>,
    /// Show a progress bar.
    pub progress: bool,
    /// The degrade ladder, shared with the stages that shed work.
    pub ladder: Arc<DegradeLadder>,
    /// Snapshots of `stats.json` on request (none: only the final one).
    pub snapshot: Option<SnapshotOptions>,
    /// Processing size (width, height) when the source's frames are downscaled before any
    /// stage (`[input] max_side`); `None` = native size.
    pub work_size: Option<(i32, i32)>,
}

/// A pipeline: a source and groups of stages, each group on its own thread.
pub struct Pipeline {
    source: Box<dyn FrameSource>,
    groups: Vec<(String, Vec<Box<dyn Stage>>)>,
    opts: PipelineOptions,
}

struct GroupIo {
    rx: QueueRx<Box<Packet>>,
    next: Option<QueueTx<Box<Packet>>>,
    pool: channel::Sender<Box<Packet>>,
    /// Snapshot generation to answer, and where to send this thread's statistics.
    snap: Option<(Arc<AtomicU64>, SnapSender)>,
}

/// Where a group thread sends (snapshot generation, its statistics so far).
type SnapSender = channel::Sender<(u64, RunStats)>;

/// What turns merged thread statistics into the run's: queue counters, wall time, memory.
struct Finisher {
    counters: Vec<Arc<QueueCounters>>,
    group_stages: Vec<Vec<&'static str>>,
    started: Instant,
    /// The process's CPU seconds when the run started.
    cpu0_s: f64,
}

impl Finisher {
    fn finish(&self, stats: &mut RunStats) {
        for (i, c) in self.counters.iter().enumerate() {
            let dropped = c.dropped.load(Ordering::Relaxed);
            // Each stage reports the depth of its group's input queue.
            for name in &self.group_stages[i] {
                if let Some(st) = stats.stages.get_mut(*name) {
                    st.queue_max = c.depth_max.load(Ordering::Relaxed);
                }
            }
            stats.frames_dropped += dropped;
            stats.count(&format!("queue{i}_dropped"), dropped);
            stats.count(
                &format!("queue{i}_depth_max"),
                c.depth_max.load(Ordering::Relaxed) as u64,
            );
            stats.count(
                &format!("queue{i}_wait_us_max"),
                c.wait_us_max.load(Ordering::Relaxed),
            );
        }
        stats.wall_s = self.started.elapsed().as_secs_f64();
        stats.cpu_s = process_cpu_s() - self.cpu0_s;
        stats.peak_rss_mb = peak_rss_mb();
    }
}

/// The source thread's side of snapshots: asks every group thread for its statistics and
/// writes the merged document once all have answered.
struct Snapshots {
    opts: SnapshotOptions,
    gen: Arc<AtomicU64>,
    rx: channel::Receiver<(u64, RunStats)>,
    groups: usize,
    got: Vec<RunStats>,
    /// The generation last written.
    written: u64,
}

impl Snapshots {
    /// Starts a snapshot when one is requested; writes it when every group has answered.
    fn poll(&mut self, own: &mut RunStats, fin: &Finisher) -> anyhow::Result<()> {
        if self.opts.request.swap(false, Ordering::AcqRel) {
            self.gen.fetch_add(1, Ordering::AcqRel);
            self.got.clear();
        }
        let cur = self.gen.load(Ordering::Acquire);
        while let Ok((g, s)) = self.rx.try_recv() {
            if g == cur {
                self.got.push(s);
            }
        }
        if cur == self.written || self.got.len() < self.groups {
            return Ok(());
        }
        self.written = cur;
        own.count("stats_snapshots", 1);
        let mut snap = own.clone();
        for s in self.got.drain(..) {
            merge(&mut snap, s);
        }
        fin.finish(&mut snap);
        let mut j = snap.to_json();
        // A snapshot of a run still going on; the final stats.json says `true`.
        j["complete"] = serde_json::Value::Bool(false);
        super::app::write_atomic(&self.opts.path, &serde_json::to_vec_pretty(&j)?)?;
        tracing::info!(path = %self.opts.path.display(), "stats snapshot written");
        Ok(())
    }
}

impl Pipeline {
    /// A pipeline over `source`.
    pub fn new(source: Box<dyn FrameSource>, opts: PipelineOptions) -> Pipeline {
        Pipeline {
            source,
            groups: Vec::new(),
            opts,
        }
    }

    /// Adds a group of stages run in order on one thread named `name`.
    pub fn add_group(&mut self, name: &str, stages: Vec<Box<dyn Stage>>) {
        self.groups.push((name.to_string(), stages));
    }

    /// Runs to the end of input (or until stopped) and returns the merged statistics.
    pub fn run(self) -> anyhow::Result<RunStats> {
        let Pipeline {
            mut source,
            groups,
            opts,
        } = self;
        anyhow::ensure!(!groups.is_empty(), "pipeline has no stages");
        let started = Instant::now();
        let cpu0_s = process_cpu_s();
        let policy = match opts.mode {
            Mode::Lockstep => Overflow::Block,
            Mode::Realtime => opts.overflow,
        };
        // Bounded (an array: no allocation per message, unlike an unbounded list channel),
        // with room for every packet that can exist: one queued or in work per slot of
        // each queue and thread, plus slack. Returns use `try_send`: a packet that finds the
        // pool full is freed, never waited on.
        let pool_cap = (opts.queue_capacity + POOL_SLACK) * (groups.len() + 1);
        let (pool_tx, pool_rx) = channel::bounded::<Box<Packet>>(pool_cap);
        // Queue i feeds group i.
        let mut txs = Vec::new();
        let mut rxs = Vec::new();
        let mut counters: Vec<Arc<QueueCounters>> = Vec::new();
        for _ in 0..groups.len() {
            let (tx, rx, c) = queue::<Box<Packet>>(opts.queue_capacity, policy);
            txs.push(tx);
            rxs.push(rx);
            counters.push(c);
        }
        let first_tx = txs.remove(0);
        let mut nexts: Vec<Option<QueueTx<Box<Packet>>>> = txs.into_iter().map(Some).collect();
        nexts.push(None);

        let budget_ms = opts.budget_ms;
        let group_stages: Vec<Vec<&'static str>> = groups
            .iter()
            .map(|(_, st)| st.iter().map(|s| s.name()).collect())
            .collect();
        let (snap_tx, snap_rx) = channel::unbounded::<(u64, RunStats)>();
        let snap_gen = Arc::new(AtomicU64::new(0));
        let mut snapshots = opts.snapshot.clone().map(|o| Snapshots {
            opts: o,
            gen: snap_gen.clone(),
            rx: snap_rx,
            groups: groups.len(),
            got: Vec::new(),
            written: 0,
        });
        let mut handles = Vec::new();
        for (((name, stages), rx), next) in groups.into_iter().zip(rxs).zip(nexts) {
            let io = GroupIo {
                rx,
                next,
                pool: pool_tx.clone(),
                snap: snapshots
                    .is_some()
                    .then(|| (snap_gen.clone(), snap_tx.clone())),
            };
            let ladder = opts.ladder.clone();
            let h = std::thread::Builder::new()
                .name(name.clone())
                .spawn(move || run_group(stages, io, budget_ms, ladder))
                .with_context(|| format!("cannot start thread {name}"))?;
            handles.push((name, h));
        }
        drop(snap_tx);
        let fin = Finisher {
            counters,
            group_stages,
            started,
            cpu0_s,
        };

        let mut stats = RunStats::default();
        let src_res = run_source(
            source.as_mut(),
            first_tx,
            (&pool_rx, &pool_tx),
            &opts,
            &mut stats,
            snapshots.as_mut().map(|s| (s, &fin)),
        );
        drop(pool_tx);

        for (name, h) in handles {
            match h.join() {
                Ok(Ok(s)) => merge(&mut stats, s),
                Ok(Err(e)) => return Err(e.context(format!("stage thread {name}"))),
                Err(_) => anyhow::bail!("stage thread {name} panicked"),
            }
        }
        src_res?;
        stats.rss_mb_by_frame.insert(stats.frames_in, rss_mb());
        fin.finish(&mut stats);
        Ok(stats)
    }
}

/// The source thread: fills pooled packets (frame, replay aux data, grey image), paces them
/// in real-time mode and feeds the first queue.
fn run_source(
    source: &mut dyn FrameSource,
    tx: QueueTx<Box<Packet>>,
    (pool, pool_back): (
        &channel::Receiver<Box<Packet>>,
        &channel::Sender<Box<Packet>>,
    ),
    opts: &PipelineOptions,
    stats: &mut RunStats,
    mut snapshots: Option<(&mut Snapshots, &Finisher)>,
) -> anyhow::Result<()> {
    let bar = (opts.progress).then(|| {
        let b = indicatif::ProgressBar::new(source.len_hint().unwrap_or(0) as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} frames {per_sec} eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    // The source's own costs: reading + decoding (`source`), the grey image (`gray`).
    stats
        .stages
        .insert("source".into(), StageStats::new(opts.budget_ms));
    stats
        .stages
        .insert("gray".into(), StageStats::new(opts.budget_ms));
    if opts.work_size.is_some() {
        stats
            .stages
            .insert("downscale".into(), StageStats::new(opts.budget_ms));
    }
    let wall0 = Instant::now();
    let mut notifier = Notifier::from_env();
    notifier.send("READY=1");
    let mut t0_ns: Option<i64> = None;
    let mut seq = 0u64;
    // A packet taken from the pool but not sent (skipped or dropped frame), used next.
    let mut spare: Option<Box<Packet>> = None;
    let res = loop {
        notifier.ping();
        if let Some((s, fin)) = snapshots.as_mut() {
            if let Err(e) = s.poll(stats, fin) {
                tracing::warn!("stats snapshot not written: {e:#}");
            }
        }
        if opts.stop.load(Ordering::Relaxed) {
            stats.count("stopped_by_signal", 1);
            break Ok(());
        }
        if opts.max_frames > 0 && seq as usize >= opts.max_frames {
            break Ok(());
        }
        let mut p = match spare.take().map_or_else(|| pool.try_recv().ok(), Some) {
            Some(p) => p,
            None => Box::new(Packet::empty()),
        };
        // On the `reuse_depth` rung the last depth map stands in (for up to MAX_DEPTH_REUSE
        // frames in a row): the source need not decode one. The stages honour this decision.
        p.aux.skip_depth = opts.ladder.reuse_depth_now();
        let t = Instant::now();
        if opts.work_size.is_some() {
            // The source decodes into the native-size buffers kept from the last frame.
            p.swap_native();
        }
        let outcome = match source.next_into(&mut p.frame, &mut p.aux) {
            Ok(o) => o,
            Err(e) => break Err(e.context(format!("source {}", source.name()))),
        };
        match outcome {
            FillOutcome::End => break Ok(()),
            FillOutcome::Skipped { index, reason } => {
                stats.frames_dropped += 1;
                stats.count("frames_unreadable", 1);
                tracing::warn!(?index, "frame skipped: {reason}");
                spare = Some(p);
                continue;
            }
            FillOutcome::Frame => {}
        }
        record(stats, "source", t.elapsed());
        if let Some(size) = opts.work_size {
            let t = Instant::now();
            if let Err(e) = p.downscale(size) {
                break Err(anyhow::Error::from(e).context("downscaling to the processing size"));
            }
            record(stats, "downscale", t.elapsed());
        }
        if opts.mode == Mode::Realtime {
            // Pace at the recorded times: frame k is released at t_k − t_0 after start.
            let t0 = *t0_ns.get_or_insert(p.frame.t_ns);
            let due = Duration::from_nanos((p.frame.t_ns - t0).max(0) as u64);
            if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        stats.frames_in += 1;
        if stats.frames_in.is_multiple_of(RSS_SAMPLE_FRAMES) {
            stats.rss_mb_by_frame.insert(stats.frames_in, rss_mb());
        }
        if opts.ladder.at_least(Rung::DropFrames) && seq % 2 == 1 {
            // Top rung: every other frame is dropped at the source (counted).
            stats.frames_dropped += 1;
            bump(&mut stats.degrade, Rung::DropFrames.action(), 1);
            seq += 1;
            spare = Some(p);
            continue;
        }
        let t = Instant::now();
        if let Err(e) = to_gray(&p.frame.image, &mut p.gray) {
            break Err(anyhow::Error::from(e).context("grey image"));
        }
        record(stats, "gray", t.elapsed());
        p.reset(seq);
        seq += 1;
        match tx.send(p) {
            SendOutcome::Queued => {}
            SendOutcome::DroppedOldest(old) | SendOutcome::DroppedNewest(old) => {
                let _ = pool_back.try_send(old);
            }
            SendOutcome::Disconnected(_) => {
                break Err(anyhow::anyhow!("first stage thread ended early"))
            }
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
    };
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    notifier.send("STOPPING=1");
    res
}

/// I(t) in grey, once per frame (shared by Alg. 1's tracker, features and trackers).
fn to_gray(image: &opencv::core::Mat, gray: &mut opencv::core::Mat) -> opencv::Result<()> {
    if image.channels() == 1 {
        image.copy_to(gray)
    } else {
        imgproc::cvt_color_def(image, gray, imgproc::COLOR_BGR2GRAY)
    }
}

fn record(stats: &mut RunStats, stage: &str, dt: Duration) {
    if let Some(st) = stats.stages.get_mut(stage) {
        st.record(dt);
    }
}

fn run_group(
    mut stages: Vec<Box<dyn Stage>>,
    io: GroupIo,
    budget_ms: f64,
    ladder: Arc<DegradeLadder>,
) -> anyhow::Result<RunStats> {
    let mut stats = RunStats::default();
    for s in &stages {
        stats
            .stages
            .insert(s.name().to_string(), StageStats::new(budget_ms));
    }
    let last = io.next.is_none();
    let mut snap_seen = 0u64;
    loop {
        if let Some((gen, tx)) = &io.snap {
            let g = gen.load(Ordering::Acquire);
            if g != snap_seen {
                snap_seen = g;
                let _ = tx.send((g, stats.clone()));
            }
        }
        let mut p = match io.rx.recv_timeout(POLL) {
            Ok(p) => p,
            Err(true) => break,
            Err(false) => continue,
        };
        let mut keep = true;
        for s in stages.iter_mut() {
            let t = Instant::now();
            let r = s.process(&mut p, &mut stats);
            let dt = t.elapsed();
            if let Some(st) = stats.stages.get_mut(s.name()) {
                st.record(dt);
            }
            match r {
                Ok(StageOutcome::Continue) => {}
                Ok(StageOutcome::Drop) => {
                    stats.frames_dropped += 1;
                    if let Some(st) = stats.stages.get_mut(s.name()) {
                        st.dropped += 1;
                    }
                    keep = false;
                    break;
                }
                Err(e) => {
                    let key = format!("stage_errors.{}", s.name());
                    stats.count(&key, 1);
                    if stats.counters[&key] <= LOGGED_ERRORS {
                        tracing::warn!(
                            stage = s.name(),
                            frame = p.frame.index,
                            "frame dropped: {e:#}"
                        );
                    }
                    stats.frames_dropped += 1;
                    keep = false;
                    break;
                }
            }
        }
        if !keep {
            let _ = io.pool.try_send(p);
            continue;
        }
        if last {
            stats.frames_out += 1;
            let lat = p.t_in.elapsed();
            stats.latency.record(lat);
            let rung = ladder.observe(lat.as_secs_f64() * 1000.0);
            // Count every action in force for this frame (rungs are cumulative).
            for r in [
                Rung::ReuseDepth,
                Rung::LengthenK,
                Rung::LowerFeatures,
                Rung::SkipNonSafetyOverlays,
            ] {
                if rung >= r {
                    bump(&mut stats.degrade, r.action(), 1);
                }
            }
            let _ = io.pool.try_send(p);
        } else if let Some(next) = &io.next {
            match next.send(p) {
                SendOutcome::Queued => {}
                SendOutcome::DroppedOldest(old) | SendOutcome::DroppedNewest(old) => {
                    let _ = io.pool.try_send(old);
                }
                SendOutcome::Disconnected(_) => anyhow::bail!("next stage thread ended early"),
            }
        }
    }
    for s in stages.iter_mut() {
        s.finish(&mut stats)
            .with_context(|| format!("finishing stage {}", s.name()))?;
    }
    if last {
        // Where the ladder stands at the end: 0 when the run recovered from any overload.
        stats.count("degrade_rung_at_end", ladder.rung() as u64);
    }
    Ok(stats)
}

/// Adds a thread's statistics into the run's.
fn merge(into: &mut RunStats, from: RunStats) {
    into.frames_out += from.frames_out;
    into.frames_dropped += from.frames_dropped;
    if from.latency.count() > 0 {
        into.latency = from.latency;
    }
    into.stages.extend(from.stages);
    for (k, v) in from.branches {
        into.branches.insert(k, v);
    }
    for (k, v) in from.degrade {
        *into.degrade.entry(k).or_default() += v;
    }
    for (k, v) in from.split_source {
        *into.split_source.entry(k).or_default() += v;
    }
    for (k, v) in from.counters {
        *into.counters.entry(k).or_default() += v;
    }
    into.rss_mb_by_frame.extend(from.rss_mb_by_frame);
}
