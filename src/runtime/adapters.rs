//! Adapters that wrap each room's stage trait as a runtime [`Stage`], and the assembly of
//! the stage groups (threads) from the configuration.

use super::degrade::DegradeLadder;
use super::overlay_stage::OverlayStage;
use super::packet::Packet;
use super::stage::{Stage, StageOutcome};
use super::stats::{BranchCounts, RunStats};
use super::vision_stages::{FeaturesStage, LabelsStage, PerceptionStage, SlamStage};
use crate::capture::replay::ReplaySequence;
use crate::config::{Config, Mode};
use crate::geometry::Trajectory;
use crate::slam::TrackingState;
use crate::vehicle::{VehicleFeed, VehicleReader, VehicleThread};
use crate::Context;
use anyhow::Context as _;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A named group of stages (one thread).
pub type Group = (&'static str, Vec<Box<dyn Stage>>);

/// Collects each branch's poses as computed at each frame's time (what the renderer used) and
/// its states; writes `intra.online.tum` / `extra.online.tum` at the end and counts frames per
/// state in stats.json `branches`. `intra.tum` / `extra.tum`, the trajectory on the final map,
/// come from the branch itself ([`SlamStage`]); for a branch that is off, this stage writes
/// its (empty) `*.tum`.
pub struct TrajectoryStage {
    out: PathBuf,
    /// Which branches run a tracker (whole-frame mode turns the cabin's off).
    tracked: [bool; 2],
    traj: [Trajectory; 2],
    counts: [BranchCounts; 2],
    last_map: [Option<u32>; 2],
}

impl TrajectoryStage {
    /// Writes into `out`; `capacity` frames are reserved up front; `tracked[i]` tells whether
    /// branch `i` ([`Context::index`]) runs a tracker that writes its own `*.tum`.
    pub fn new(out: &Path, capacity: usize, tracked: [bool; 2]) -> Self {
        let mk = || Trajectory {
            stamps: Vec::with_capacity(capacity),
            poses: Vec::with_capacity(capacity),
        };
        TrajectoryStage {
            out: out.to_path_buf(),
            tracked,
            traj: [mk(), mk()],
            counts: Default::default(),
            last_map: [None; 2],
        }
    }
}

impl Stage for TrajectoryStage {
    fn name(&self) -> &'static str {
        "trajectory"
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        let t_s = p.frame.t_ns as f64 * 1e-9;
        for ctx in Context::ALL {
            let i = ctx.index();
            let tr = &p.track[i];
            let c = &mut self.counts[i];
            match tr.state {
                TrackingState::Ok => c.ok += 1,
                TrackingState::Lost => c.lost += 1,
                TrackingState::NotInitialised => c.not_initialised += 1,
                TrackingState::RotationOnly => c.rotation_only += 1,
            }
            if tr.self_check_failed {
                c.self_check_failed += 1;
            }
            if tr.state.has_pose() {
                if self.last_map[i] != Some(tr.map_id) {
                    c.maps += 1;
                    self.last_map[i] = Some(tr.map_id);
                }
                if let Some(pose) = tr.pose {
                    self.traj[i].push(t_s, pose);
                }
            }
        }
        Ok(StageOutcome::Continue)
    }
    fn finish(&mut self, stats: &mut RunStats) -> anyhow::Result<()> {
        for ctx in Context::ALL {
            let i = ctx.index();
            let mut names = vec![format!("{}.online.tum", ctx.name())];
            if !self.tracked[i] {
                names.push(format!("{}.tum", ctx.name()));
            }
            for name in names {
                let p = self.out.join(name);
                self.traj[i]
                    .write_tum(&p)
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            stats
                .branches
                .insert(ctx.name().to_string(), self.counts[i].clone());
        }
        Ok(())
    }
}

/// Writes `overlays.jsonl`: one line per frame (the renderer fills `Packet::overlay_line`;
/// without a renderer the line lists no overlays).
pub struct OverlayLogStage {
    file: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl OverlayLogStage {
    /// Creates `out/overlays.jsonl`.
    pub fn create(out: &Path) -> anyhow::Result<Self> {
        let path = out.join("overlays.jsonl");
        let f = std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        Ok(OverlayLogStage {
            file: std::io::BufWriter::new(f),
            path,
        })
    }
}

impl Stage for OverlayLogStage {
    fn name(&self) -> &'static str {
        "overlay_log"
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        if p.overlay_line.is_empty() {
            writeln!(
                self.file,
                "{{\"frame\":{},\"t_ns\":{},\"overlays\":[]}}",
                p.frame.index, p.frame.t_ns
            )?;
        } else {
            writeln!(self.file, "{}", p.overlay_line)?;
        }
        Ok(StageOutcome::Continue)
    }
    fn finish(&mut self, _stats: &mut RunStats) -> anyhow::Result<()> {
        self.file
            .flush()
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

/// Vehicle state X(t) at each frame's time. Lock-step: the CAN log is consumed up to the
/// frame's time on this thread (deterministic). Real-time and live: a CAN thread feeds a
/// lock-free cell and the stage reads it.
pub struct VehicleStage {
    feed: Option<VehicleFeed>,
    thread: Option<VehicleThread>,
    reader: VehicleReader,
}

impl VehicleStage {
    /// Opens the configured CAN source (or the drive's can.log).
    pub fn open(
        cfg: &Config,
        seq: Option<&ReplaySequence>,
        config_dir: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let mut feed = VehicleFeed::open(&cfg.vehicle, seq, config_dir)?;
        if let (Some(s), true) = (seq, cfg.input.loops > 1) {
            // A looped drive loops its CAN log too, on the frames' shift, so X(t) (speed for
            // the world branch's check, fuel for the triggers) follows the frames.
            let dt = crate::capture::replay_source::LoopShift::of(s).dt_ns;
            let start = s.frames.first().map_or(0, |f| f.t_ns);
            if !feed.loop_replay(cfg.input.loops, start, dt) && feed.is_live() {
                tracing::warn!(
                    "vehicle: the drive loops {} times but {} is a live bus: X(t) does not follow the loops",
                    cfg.input.loops,
                    feed.source_name()
                );
            }
        }
        let reader = feed.reader();
        if cfg.runtime.mode == Mode::Realtime || feed.is_live() {
            let t0 = seq.and_then(|s| s.frames.first()).map(|f| f.t_ns);
            let thread = feed.spawn(if feed_is_replay(&cfg.vehicle) {
                t0
            } else {
                None
            })?;
            Ok(VehicleStage {
                feed: None,
                reader,
                thread: Some(thread),
            })
        } else {
            Ok(VehicleStage {
                feed: Some(feed),
                reader,
                thread: None,
            })
        }
    }
}

fn feed_is_replay(cfg: &crate::vehicle::VehicleConfig) -> bool {
    !cfg.source
        .as_deref()
        .is_some_and(|s| s.starts_with("socketcan:"))
}

impl Stage for VehicleStage {
    fn name(&self) -> &'static str {
        "vehicle"
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        p.vehicle = match &mut self.feed {
            Some(feed) => feed.advance_to(p.frame.t_ns)?,
            None => self.reader.state_at(p.frame.t_ns),
        };
        Ok(StageOutcome::Continue)
    }
    fn finish(&mut self, stats: &mut RunStats) -> anyhow::Result<()> {
        let vs = match (self.feed.as_ref(), self.thread.take()) {
            (Some(f), _) => f.stats(),
            (None, Some(t)) => t.stop()?,
            (None, None) => return Ok(()),
        };
        stats.count("can_frames", vs.frames);
        stats.count("can_unknown_ids", vs.unknown_ids);
        stats.count("can_short_frames", vs.short_frames);
        stats.count("can_out_of_range", vs.out_of_range);
        if vs.source.loop_skipped > 0 {
            stats.count("can_loop_skipped", vs.source.loop_skipped);
        }
        Ok(())
    }
}

/// A deliberately slowed stage (`[debug] inject_delay_ms`), for tests of the degrade ladder.
pub struct DelayStage {
    delay: std::time::Duration,
    from: u64,
    to: u64,
}

impl Stage for DelayStage {
    fn name(&self) -> &'static str {
        "injected_delay"
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        if p.seq >= self.from && (self.to == 0 || p.seq < self.to) {
            std::thread::sleep(self.delay);
        }
        Ok(StageOutcome::Continue)
    }
}

/// What the stages need to know of the source.
pub struct SourceInfo {
    /// The camera model.
    pub camera: crate::geometry::Camera,
    /// Nominal frame rate.
    pub fps: f64,
    /// Number of frames when known (0 = unknown), for reserving.
    pub len_hint: usize,
}

/// Builds the stage groups for a configuration, source and (when replaying) drive.
pub fn build_stages(
    cfg: &Config,
    seq: Option<&ReplaySequence>,
    info: &SourceInfo,
    out: &Path,
    config_dir: Option<&Path>,
    ladder: Arc<DegradeLadder>,
) -> anyhow::Result<Vec<Group>> {
    // X(t) first, so every later stage (the world branch's metric scale and self-check, the
    // recommender) sees the frame's vehicle state.
    // The grey image I(t) is made on the source thread (pipeline), once per frame.
    let whole_frame = cfg.slam.whole_frame;
    let mut perception: Vec<Box<dyn Stage>> =
        vec![Box::new(VehicleStage::open(cfg, seq, config_dir)?)];
    if !whole_frame {
        perception.push(Box::new(PerceptionStage::new(cfg, seq, ladder.clone())?));
        if cfg.output.save_labels {
            perception.push(Box::new(LabelsStage::new(out)?));
        }
    }
    // Masked ORB on its own thread: at 704² it costs as much as both trackers with their
    // local mapping, so the tracking thread alone would bound the frame rate.
    let features: Vec<Box<dyn Stage>> = vec![Box::new(FeaturesStage::new(cfg, ladder.clone())?)];
    let mut tracking: Vec<Box<dyn Stage>> = Vec::new();
    if !whole_frame {
        // Whole-frame mode (`[slam] whole_frame`): the intra branch is off.
        tracking.push(Box::new(SlamStage::new(
            cfg,
            Context::Intra,
            &info.camera,
            out,
        )?));
    }
    tracking.push(Box::new(SlamStage::new(
        cfg,
        Context::Extra,
        &info.camera,
        out,
    )?));
    if cfg.debug.inject_delay_ms > 0.0 {
        tracking.push(Box::new(DelayStage {
            delay: std::time::Duration::from_secs_f64(cfg.debug.inject_delay_ms / 1000.0),
            from: cfg.debug.inject_from_frame,
            to: cfg.debug.inject_to_frame,
        }));
    }
    let output: Vec<Box<dyn Stage>> = vec![
        Box::new(OverlayStage::new(cfg, &info.camera, info.fps, out, ladder)?),
        Box::new(TrajectoryStage::new(
            out,
            info.len_hint,
            [!whole_frame, true],
        )),
        Box::new(OverlayLogStage::create(out)?),
    ];
    let mut groups: Vec<Group> = vec![("perception", perception), ("features", features)];
    groups.push(("tracking", tracking));
    groups.push(("output", output));
    Ok(groups)
}
