//! What the runtime holds: a CAN source, the state tracker, and the lock-free cell that
//! carries the latest [`VehicleSnapshot`] to the frame path.
//!
//! Two ways to drive it:
//! - lock-step (replay): call [`VehicleFeed::advance_to`] with each camera frame's `t_ns`;
//!   it consumes every CAN frame stamped at or before it, as fast as possible, and returns
//!   X(t) at that time. Deterministic: the same drive gives the same states.
//! - background (live bus, or replay at recorded pace): [`VehicleFeed::spawn`] moves the feed
//!   to a thread; the pipeline reads [`VehicleReader::state_at`] (no lock, no allocation).

use super::cell::{cell, CellReader, CellWriter};
use super::config::VehicleConfig;
use super::dbc::DbcFile;
use super::source::{CanPoll, CanSource, NoneSource, Pacing, SourceSpec};
use super::state::{MaxAges, StateTracker, VehicleSnapshot, VehicleStats, SNAPSHOT_WORDS};
use super::{VehicleError, VehicleMapping, VehicleState};
use crate::capture::replay::ReplaySequence;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long the background thread waits for a frame before checking its stop flag.
const THREAD_POLL: Duration = Duration::from_millis(50);

/// A lock-free reader of the latest vehicle state; `Clone + Send + Sync`.
#[derive(Clone)]
pub struct VehicleReader {
    cell: CellReader<VehicleSnapshot, SNAPSHOT_WORDS>,
    ages: MaxAges,
    extra_names: Arc<[String]>,
}

impl VehicleReader {
    /// X(t) at drive time `t_ns` (stale fields `None`).
    pub fn state_at(&self, t_ns: i64) -> VehicleState {
        self.cell.load().state_at(t_ns, &self.ages)
    }

    /// X(t) now, on the wall clock (UNIX-epoch ns, the clock of SocketCAN's kernel
    /// timestamps): for a live bus when the frame times are on another clock.
    pub fn state_now(&self) -> VehicleState {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
            .unwrap_or(0);
        self.state_at(now)
    }

    /// The latest snapshot, with per-field timestamps.
    pub fn snapshot(&self) -> VehicleSnapshot {
        self.cell.load()
    }

    /// An extra signal by its `"Message.Signal"` name at `t_ns` (`None`: unknown, stale, or not
    /// listed in the config's `extra`).
    pub fn extra(&self, name: &str, t_ns: i64) -> Option<f64> {
        let i = self.extra_names.iter().position(|n| n == name)?;
        self.cell.load().extra_at(i, t_ns, &self.ages)
    }

    /// Names of the extra signals.
    pub fn extra_names(&self) -> &[String] {
        &self.extra_names
    }

    /// Number of publishes so far (changes whenever new frames were decoded).
    pub fn version(&self) -> u64 {
        self.cell.version()
    }

    /// The max ages in force.
    pub fn ages(&self) -> MaxAges {
        self.ages
    }
}

/// A CAN source with its tracker and state cell.
pub struct VehicleFeed {
    source: Box<dyn CanSource>,
    tracker: StateTracker,
    writer: CellWriter<VehicleSnapshot, SNAPSHOT_WORDS>,
    reader: VehicleReader,
    realtime: bool,
}

fn resolve(base: Option<&Path>, p: &Path) -> PathBuf {
    match base {
        Some(b) if p.is_relative() => b.join(p),
        _ => p.to_path_buf(),
    }
}

impl VehicleFeed {
    /// A feed over an opened source and a compiled tracker.
    pub fn new(source: Box<dyn CanSource>, tracker: StateTracker, realtime: bool) -> VehicleFeed {
        let (writer, cell_reader) = cell(VehicleSnapshot::default());
        let reader = VehicleReader {
            cell: cell_reader,
            ages: tracker.ages(),
            extra_names: tracker.extra_names().to_vec().into(),
        };
        VehicleFeed {
            source,
            tracker,
            writer,
            reader,
            realtime,
        }
    }

    /// The `none` feed: every field stays unknown.
    pub fn none(cfg: &VehicleConfig) -> VehicleFeed {
        VehicleFeed::new(Box::new(NoneSource), StateTracker::empty(cfg), false)
    }

    /// Builds the feed a run config asks for. Source: `cfg.source`, else the drive's
    /// `can.log`, else none. DBC: `cfg.dbc`, else the drive's `vehicle.dbc`. Mapping: the
    /// drive's meta `[vehicle]` overridden by `cfg`. Relative paths in `cfg` are taken from
    /// `base` (the config file's folder). Every problem fails here, at start-up.
    pub fn open(
        cfg: &VehicleConfig,
        drive: Option<&ReplaySequence>,
        base: Option<&Path>,
    ) -> Result<VehicleFeed, VehicleError> {
        cfg.validate()?;
        let spec = match (&cfg.source, drive.and_then(|d| d.can_log_path())) {
            (Some(s), _) => SourceSpec::parse(s, base)?,
            (None, Some(log)) => SourceSpec::Candump(log),
            (None, None) => SourceSpec::None,
        };
        if spec == SourceSpec::None {
            return Ok(VehicleFeed::none(cfg));
        }
        let dbc_path = match (&cfg.dbc, drive.and_then(|d| d.dbc_path())) {
            (Some(p), _) => resolve(base, p),
            (None, Some(p)) => p,
            (None, None) => {
                return Err(VehicleError::new(
                    format!("CAN source {spec:?}"),
                    None,
                    "needs a DBC: set [vehicle] dbc, or put vehicle.dbc in the drive",
                ))
            }
        };
        let mapping = cfg.mapping(drive.and_then(|d| d.meta.vehicle.as_ref()));
        if mapping.speed.is_none() && mapping.fuel.is_none() {
            tracing::warn!("vehicle: CAN source {spec:?} but neither speed nor fuel is mapped; X(t) stays unknown");
        }
        VehicleFeed::from_parts(&spec, &dbc_path, &mapping, cfg)
    }

    /// A replay drive's own CAN set-up (can.log, vehicle.dbc, meta `[vehicle]`), with `cfg`'s
    /// overrides; a drive without can.log gives the `none` feed.
    pub fn from_replay(
        seq: &ReplaySequence,
        cfg: &VehicleConfig,
    ) -> Result<VehicleFeed, VehicleError> {
        VehicleFeed::open(cfg, Some(seq), None)
    }

    /// From explicit parts: a source spec, a DBC file and a mapping.
    pub fn from_parts(
        spec: &SourceSpec,
        dbc: &Path,
        mapping: &VehicleMapping,
        cfg: &VehicleConfig,
    ) -> Result<VehicleFeed, VehicleError> {
        let db = DbcFile::load(dbc)?;
        let tracker = StateTracker::new(&db, mapping, cfg)?;
        let source = spec.open()?;
        Ok(VehicleFeed::new(
            source,
            tracker,
            cfg.realtime && matches!(spec, SourceSpec::Candump(_)),
        ))
    }

    /// Plays a recorded log `loops` times in step with a looped replay drive (first frame at
    /// `start_ns`, loop `l` shifted by `l × dt_ns`, the drive's
    /// [`crate::capture::replay_source::LoopShift`]); `false` when the source cannot loop (a
    /// live bus, none).
    pub fn loop_replay(&mut self, loops: usize, start_ns: i64, dt_ns: i64) -> bool {
        self.source.set_loops(loops, start_ns, dt_ns)
    }

    /// Whether the config asked for real-time replay (use [`spawn`](Self::spawn)).
    pub fn wants_realtime(&self) -> bool {
        self.realtime
    }

    /// Whether the source is a live bus (use [`spawn`](Self::spawn)).
    pub fn is_live(&self) -> bool {
        self.source.is_live()
    }

    /// The source's name (`"candump:…"`, `"socketcan:can0"`, `"none"`).
    pub fn source_name(&self) -> &str {
        self.source.name()
    }

    /// A lock-free reader of the latest state.
    pub fn reader(&self) -> VehicleReader {
        self.reader.clone()
    }

    /// Counters (tracker and source).
    pub fn stats(&self) -> VehicleStats {
        let mut s = self.tracker.stats().clone();
        s.source = self.source.counters();
        s
    }

    /// Lock-step: consumes every frame stamped at or before `t_ns`, publishes, and returns
    /// X(t_ns). Call with non-decreasing times (one call per camera frame).
    pub fn advance_to(&mut self, t_ns: i64) -> anyhow::Result<VehicleState> {
        let mut fed = false;
        while let CanPoll::Frame(f) = self.source.poll_until(t_ns)? {
            self.tracker.on_frame(&f);
            fed = true;
        }
        if fed {
            self.writer.publish(&self.tracker.snapshot());
        }
        Ok(self.tracker.snapshot().state_at(t_ns, &self.tracker.ages()))
    }

    /// Pulls one frame waiting at most `timeout`, feeds and publishes it (the `can` tool's
    /// loop). Returns the poll result.
    pub fn step(&mut self, timeout: Duration) -> anyhow::Result<CanPoll> {
        let p = self.source.recv_timeout(timeout)?;
        if let CanPoll::Frame(f) = &p {
            self.tracker.on_frame(f);
            self.writer.publish(&self.tracker.snapshot());
        }
        Ok(p)
    }

    /// Paces a candump replay at its recorded speed from now on: drive time `anchor_t_ns`
    /// is now. Returns `false` for sources that have their own pace (live, none).
    pub fn set_pacing(&mut self, anchor_t_ns: i64) -> bool {
        self.source.set_pacing(Some(Pacing {
            anchor_t_ns,
            anchor: Instant::now(),
        }))
    }

    /// Moves the feed to a background thread (live bus; or replay at recorded pace when
    /// `pace_from_t_ns` is given: that drive time is "now"). Read with the thread's reader.
    pub fn spawn(mut self, pace_from_t_ns: Option<i64>) -> std::io::Result<VehicleThread> {
        if let Some(t) = pace_from_t_ns {
            self.set_pacing(t);
        }
        let stop = Arc::new(AtomicBool::new(false));
        let reader = self.reader();
        let stop2 = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("vehicle-can".into())
            .spawn(move || {
                while !stop2.load(Ordering::Relaxed) {
                    if self.step(THREAD_POLL)? == CanPoll::End {
                        break;
                    }
                }
                Ok(self.stats())
            })?;
        Ok(VehicleThread {
            stop,
            handle,
            reader,
        })
    }
}

/// A feed running on its own thread.
pub struct VehicleThread {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<anyhow::Result<VehicleStats>>,
    reader: VehicleReader,
}

impl VehicleThread {
    /// A lock-free reader of the latest state.
    pub fn reader(&self) -> VehicleReader {
        self.reader.clone()
    }

    /// Whether the thread has finished (end of log or error).
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Stops the thread and returns its counters (or the error that ended it).
    pub fn stop(self) -> anyhow::Result<VehicleStats> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .join()
            .map_err(|_| anyhow::anyhow!("vehicle CAN thread panicked"))?
    }
}
