//! `seer-var run`: builds the pipeline from the configuration and writes the run outputs of
//! DESIGN.md §3.2.
//!
//! Output completeness: `stats.json` is written last (atomically), with `"complete": true`.
//! A run folder without it is an interrupted run, never a complete-looking one; SIGUSR1
//! writes a snapshot of the run so far in its place (atomically, `"complete": false`).

use super::adapters;
use super::degrade::DegradeLadder;
use super::pipeline::{Pipeline, PipelineOptions};
use super::stats::RunStats;
use crate::capture::preload::PreloadedSource;
use crate::capture::replay::{ReplaySequence, ReplaySource};
use crate::capture::FrameSource;
use crate::config::{Config, Mode};
use anyhow::Context as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// `seer-var run` arguments.
#[derive(Clone, Debug, clap::Args)]
pub struct RunArgs {
    /// The run configuration (TOML). Default: the embedded `configs/demo.toml`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Input source (overrides `[input] source`): a replay folder, `replay:DIR`, ...
    #[arg(long)]
    pub input: Option<String>,
    /// Output folder (overrides `[output] dir`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Scheduling mode (overrides `[runtime] mode`).
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Write labels/NNNNNN.png (the split).
    #[arg(long)]
    pub save_labels: bool,
    /// Show a progress bar.
    #[arg(long)]
    pub progress: bool,
    /// Stop after N frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Play a replay drive N times in a row (overrides `[input] loop`).
    #[arg(long = "loop", value_name = "N")]
    pub loops: Option<usize>,
    /// Decode the whole drive into memory first (sets `[input] preload`; benchmarks).
    #[arg(long)]
    pub preload: bool,
}

/// The embedded default configuration (`configs/demo.toml`).
pub const DEMO_CONFIG: &str = include_str!("../../configs/demo.toml");

/// Loads the config named by the args (or the embedded default) and applies the overrides.
pub fn resolve_config(args: &RunArgs) -> anyhow::Result<Config> {
    let mut cfg = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::parse(DEMO_CONFIG, "configs/demo.toml (embedded)")?,
    };
    if let Some(i) = &args.input {
        cfg.input.source = Some(i.clone());
    }
    if let Some(o) = &args.out {
        cfg.output.dir = Some(o.clone());
    }
    if let Some(m) = args.mode {
        cfg.runtime.mode = m;
    }
    if args.save_labels {
        cfg.output.save_labels = true;
    }
    if let Some(n) = args.max_frames {
        cfg.runtime.max_frames = n;
    }
    if let Some(n) = args.loops {
        anyhow::ensure!(n >= 1, "--loop {n}: expected at least 1");
        cfg.input.loops = n;
    }
    if args.preload {
        cfg.input.preload = true;
    }
    Ok(cfg)
}

/// The replay folder named by a source spec (`replay:DIR` or a bare folder), if it is one.
pub fn replay_of(spec: &str) -> Option<PathBuf> {
    if let Some(rest) = spec.strip_prefix("replay:") {
        return Some(PathBuf::from(rest));
    }
    let p = Path::new(spec);
    (!spec.contains(':') && (p.is_dir() || p.extension().is_none())).then(|| PathBuf::from(spec))
}

/// Prepares the output folder: creates it, checks it is writable, removes a stale
/// `stats.json` so an interrupted run never looks complete.
pub fn prepare_out_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let probe = dir.join(".write-test");
    std::fs::write(&probe, b"")
        .with_context(|| format!("output folder {} is not writable", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    let stats = dir.join("stats.json");
    if stats.exists() {
        std::fs::remove_file(&stats)
            .with_context(|| format!("cannot remove stale {}", stats.display()))?;
    }
    Ok(())
}

/// Writes a file atomically (temp file in the same folder, then rename).
pub fn write_atomic(path: &Path, contents: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Runs the pipeline for a resolved configuration; returns the statistics.
pub fn run(
    cfg: &Config,
    config_dir: Option<&Path>,
    progress: bool,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<RunStats> {
    run_with_snapshots(cfg, config_dir, progress, stop, None)
}

/// As [`run`]; while it runs, raising `snapshot` (the SIGUSR1 handler does) writes a
/// `stats.json` of the run so far (atomically, `"complete": false`) without stopping it.
pub fn run_with_snapshots(
    cfg: &Config,
    config_dir: Option<&Path>,
    progress: bool,
    stop: Arc<AtomicBool>,
    snapshot: Option<Arc<AtomicBool>>,
) -> anyhow::Result<RunStats> {
    let spec = cfg
        .input
        .source
        .clone()
        .context("no input: give --input DIR or set [input] source in the config")?;
    let out = cfg
        .output
        .dir
        .clone()
        .context("no output folder: give --out DIR or set [output] dir")?;
    // A replay drive also feeds the replay backends (depth, labels, CAN); other sources
    // (video, V4L2, Aria) give frames only.
    let seq = match replay_of(&spec) {
        Some(dir) => Some(ReplaySequence::open(&dir)?),
        None => None,
    };
    cfg.models.check_files()?;
    prepare_out_dir(&out)?;
    let source: Box<dyn FrameSource> = match &seq {
        Some(s) => {
            // Everything a replay frame needs is read and decoded on the source thread.
            let (depth, labels) = super::vision_stages::replay_aux_wanted(cfg, seq.as_ref());
            let replay = ReplaySource::new(s.clone()).with_aux(depth, labels);
            if cfg.input.preload {
                // Decoded once, looped in memory with the replay's own shift per loop.
                let shift = replay.loop_shift();
                Box::new(PreloadedSource::new(Box::new(replay))?.with_loops(cfg.input.loops, shift))
            } else {
                Box::new(replay.with_loops(cfg.input.loops))
            }
        }
        None => {
            anyhow::ensure!(
                cfg.input.loops == 1,
                "[input] loop = {} needs a replay drive as input, not {spec:?}",
                cfg.input.loops
            );
            let live = crate::capture::open_source(&spec)?;
            if cfg.input.preload {
                Box::new(PreloadedSource::new(live)?)
            } else {
                live
            }
        }
    };
    let fps = source.fps();
    let budget_ms = if cfg.runtime.budget_ms > 0.0 {
        cfg.runtime.budget_ms
    } else {
        1000.0 / fps
    };
    // The processing size: every stage sees frames, depth, labels and a camera at it.
    let native = source.camera();
    let factor = cfg.input.downscale_for(native.width, native.height);
    let camera = if factor > 1 {
        native.scaled(1.0 / f64::from(factor))
    } else {
        native.clone()
    };
    let work_size = (factor > 1).then_some((camera.width as i32, camera.height as i32));
    if factor > 1 {
        tracing::info!(
            "frames {}x{} are processed at {}x{} ([input] max_side = {})",
            native.width,
            native.height,
            camera.width,
            camera.height,
            cfg.input.max_side
        );
    }
    let info = adapters::SourceInfo {
        camera,
        fps,
        len_hint: source.len_hint().unwrap_or(0),
    };
    let opts = PipelineOptions {
        mode: cfg.runtime.mode,
        queue_capacity: cfg.runtime.queue_capacity,
        overflow: cfg.runtime.overflow,
        budget_ms,
        max_frames: cfg.runtime.max_frames,
        stop,
        progress,
        ladder: Arc::new(DegradeLadder::new(
            cfg.runtime.deadline_ms,
            cfg.runtime.mode == Mode::Realtime,
        )),
        snapshot: snapshot.map(|request| super::pipeline::SnapshotOptions {
            request,
            path: out.join("stats.json"),
        }),
        work_size,
    };
    let ladder = opts.ladder.clone();
    let mut pipeline = Pipeline::new(source, opts);
    for (name, stages) in
        adapters::build_stages(cfg, seq.as_ref(), &info, &out, config_dir, ladder)?
    {
        pipeline.add_group(name, stages);
    }
    let stats = pipeline.run()?;
    let json = serde_json::to_vec_pretty(&stats.to_json())?;
    write_atomic(&out.join("stats.json"), &json)?;
    Ok(stats)
}

/// Runs `seer-var run`, with SIGINT/SIGTERM stopping the run cleanly (outputs flushed).
pub fn run_cli(args: &RunArgs) -> anyhow::Result<()> {
    let cfg = resolve_config(args)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handler")?;
    }
    let snapshot = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, snapshot.clone())
        .context("cannot install the SIGUSR1 (stats snapshot) handler")?;
    let config_dir = args.config.as_deref().and_then(Path::parent);
    let stats = run_with_snapshots(&cfg, config_dir, args.progress, stop, Some(snapshot))?;
    let j = stats.to_json();
    tracing::info!(
        frames_in = stats.frames_in,
        frames_out = stats.frames_out,
        dropped = stats.frames_dropped,
        fps = %j["fps"],
        p99_ms = %j["latency_ms"]["p99"],
        "run finished"
    );
    Ok(())
}
