//! The whole run configuration (TOML), validated at start-up with errors that name the key.
//!
//! Every table rejects unknown keys (`deny_unknown_fields`), so a typo such as
//! `[runtime] queue_capasity = 4` fails with the key's name and line instead of being
//! silently ignored. Stage tables belong to their rooms; this module only assembles them.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What a bounded queue does when it is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Overflow {
    /// The producer waits (lock-step replay: nothing is ever dropped).
    Block,
    /// The oldest queued item is dropped to make room (live: freshest frame wins).
    DropOldest,
    /// The new item is dropped.
    DropNewest,
}

/// How the runtime paces a drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Every frame processed, no drops, deterministic outputs.
    Lockstep,
    /// Frames and CAN arrive at their recorded times, as if live; the runtime keeps up or degrades.
    Realtime,
}

/// `[runtime]`: scheduling, queues, budgets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Lock-step or real-time.
    pub mode: Mode,
    /// Capacity of each inter-stage queue, frames.
    pub queue_capacity: usize,
    /// Overflow policy of the queues in real-time mode (lock-step always blocks).
    pub overflow: Overflow,
    /// Per-stage, per-frame budget in ms; 0 = derived from the camera rate (1000 / fps).
    pub budget_ms: f64,
    /// Stop after this many frames (0 = whole input).
    pub max_frames: usize,
    /// Deadline of the critical path (frame in → sink), ms; the degrade ladder acts when
    /// frames miss it (real-time mode only).
    pub deadline_ms: f64,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        RuntimeConfig {
            mode: Mode::Lockstep,
            queue_capacity: 4,
            overflow: Overflow::DropOldest,
            budget_ms: 0.0,
            max_frames: 0,
            deadline_ms: 50.0,
        }
    }
}

/// `[input]`: where frames come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputConfig {
    /// Source spec: `replay:DIR` (or a bare folder), `video:FILE`, `v4l:/dev/videoN`,
    /// `aria:FILE.vrs`. `seer-var run --input` overrides it.
    pub source: Option<String>,
    /// `loop = N`: play a replay drive N times in a row (≥ 1; default 1), e.g. a short drive
    /// as a 10 000-frame soak run. Times stay strictly increasing (each loop is shifted by
    /// the drive's span plus one frame period) and frame numbers too (shifted by the last
    /// number + 1), so intra.tum / extra.tum hold the loops one after the other; CAN is not
    /// replayed again (X(t) holds its last value after the first loop). `seer-var run
    /// --loop N` overrides it.
    #[serde(rename = "loop")]
    pub loops: usize,
    /// Processing resolution: a source whose larger side exceeds this many pixels is
    /// downscaled, on the source thread and before any stage, by the smallest integer factor
    /// that brings it within (Aria's 1408² RGB → 704²); the camera model is scaled with it
    /// ([`crate::geometry::Camera::scaled`]), so poses, map points and every output stay in
    /// the same frames and units, and image outputs (rendered frames, saved labels) come at
    /// the processing size. 0 = always the native size. Default 1024 (ORB-SLAM-class
    /// trackers are tuned for VGA–XGA images; 1408² costs four times the pixels for little
    /// accuracy at 1 000 features).
    pub max_side: u32,
    /// Read and decode the whole drive into memory before the run (frames then arrive
    /// decoded, as from a live camera: the replay format's PNG decoding is off the clock).
    /// For benchmarks; at most 4 GiB of decoded frames, decoded once and replayed from memory
    /// on every loop (`loop = N`). `seer-var run --preload` sets it.
    pub preload: bool,
}

impl InputConfig {
    /// The integer factor frames of `width`×`height` are downscaled by (1 = native).
    pub fn downscale_for(&self, width: u32, height: u32) -> u32 {
        let side = width.max(height);
        if self.max_side == 0 || side <= self.max_side {
            1
        } else {
            side.div_ceil(self.max_side)
        }
    }
}

impl Default for InputConfig {
    fn default() -> Self {
        InputConfig {
            source: None,
            loops: 1,
            max_side: 1024,
            preload: false,
        }
    }
}

/// `[output]`: what the run writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Output folder; `seer-var run --out` overrides it.
    pub dir: Option<PathBuf>,
    /// Display sinks, e.g. `["video:demo.avi", "null"]`; relative paths are under `dir`.
    pub sinks: Vec<String>,
    /// Write `labels/NNNNNN.png` (the split), as `--save-labels`.
    pub save_labels: bool,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            dir: None,
            sinks: vec!["video:overlays.avi".into()],
            save_labels: false,
        }
    }
}

/// Which backend a stage uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// The replay drive's data when it has it (depth/, gt/labels), else none (the default:
    /// a drive without depth still runs, on the motion split, and stats say so).
    Auto,
    /// From the replay drive (depth/ folder; gt/labels dynamic objects).
    Replay,
    /// An ONNX model named in `[models]`.
    Onnx,
    /// None: the model-free fallback (motion split without depth; empty B(t)).
    None,
}

/// `[stages]`: which backend each perception stage uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StagesConfig {
    /// Depth D(t): `auto`, `replay` (the drive's depth/), `onnx` (Depth Anything V2), `none`.
    pub depth: Backend,
    /// Alg. 1 dynamic objects B(t): `auto`, `replay` (gt/labels), `onnx` (Grounding DINO +
    /// SAM2; needs `[models] detector`, `detector_vocab`, `segment_encoder`,
    /// `segment_decoder`), `none`.
    pub dynamic: Backend,
}

impl Default for StagesConfig {
    fn default() -> Self {
        StagesConfig {
            depth: Backend::Auto,
            dynamic: Backend::Auto,
        }
    }
}

/// `[features]`: masked ORB (paper eq. 1) per context.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeaturesConfig {
    /// Feature budget of the cabin context (inF).
    pub intra_budget: usize,
    /// Feature budget of the exterior context (extF).
    pub extra_budget: usize,
    /// Pyramid levels of the cabin's features, the lowest ones of the pyramid (the
    /// `[slam.intra]` branch's scale pyramid follows). See `Default` for the measured default.
    pub intra_levels: u8,
    /// Pyramid levels of the exterior's features (ORB-SLAM: 8; `[slam.extra]` follows).
    pub extra_levels: u8,
    /// Scale between levels (both branches' scale pyramids follow).
    pub scale_factor: f32,
    /// FAST threshold.
    pub fast_threshold: u8,
    /// Keypoints nearer than this to a mask edge (level-0 px, × scale^octave) are dropped.
    pub edge_margin_px: f32,
    /// Sub-pixel refinement of the cabin's keypoints: the most a corner may move, level
    /// pixels (0 = off; `OrbOptions::subpixel_max_px`). See `Default` for the measured
    /// defaults.
    pub intra_subpixel_max_px: f32,
    /// The same for the exterior's keypoints.
    pub extra_subpixel_max_px: f32,
    /// Level pixels mapped to level 0 through pixel centres and the level's true size
    /// (`OrbOptions::pixel_centres`); off = x·s^l, as OpenCV ORB and ORB-SLAM.
    pub pixel_centres: bool,
}

/// Default [`FeaturesConfig::intra_levels`]. The head stays at one distance from the cabin,
/// so the upper levels only add coarse keypoints: with all 8, half the cabin's tracked
/// points were on levels 3–7, their reprojection RMS 1.2–3.0 px against 0.7 px on level 0
/// (480² seed-2 highway). Measured on the 24 480² drives of `scripts/slam-seeds`, seeds 1–8
/// with `can_speed` (session 18; cabin marker error at 1408 px mean / median / worst, drives
/// ≤ 0.5 px, rotation worst, drives whose 6-DoF map starts within 15 frames): 8 levels
/// 1.44 / 0.73 / 14.75 px, 3, 1.09°, 23; 5: 1.21 / 0.73 / 8.51 px, 3, 0.91°, 22; 4: 1.03 /
/// 0.72 / 3.51 px, 2, 0.82°, 18; **3: 0.75 / 0.67 / 2.07 px, 5, 0.28° (24 of 24 ≤ 0.3°),
/// 17**; 2: 1.14 / 0.66 / 10.06 px, 7, 2.29°, 19. With fewer levels the cabin's two-view
/// initialisation waits longer for its 0.5° of parallax (the cabin's first motion is 1–6 mm;
/// on the 8-level features most initialisations took a motion 20–110° off the true one), but
/// its rotation-only poses cover the wait: 0 frames without a pose on 22 of 24 drives (was 0
/// on 4). The 0.4° parallax that would start the maps as early (23 of 24) gave 4.37 / 0.86 /
/// 69.2 px. Each setting has a drive or two whose young map goes astray (2: the seed-7
/// highway, 4: the seed-3 garage), so the ranking between neighbours is partly luck.
pub const DEFAULT_INTRA_LEVELS: u8 = 3;
/// Default [`FeaturesConfig::intra_subpixel_max_px`]. Measured on the 15 480² drives of
/// `scripts/slam-seeds` (anti-aliased renders, `can_speed`, session 14): with 1 px the cabin's
/// rotation error is 0.19° mean (14 of 15 ≤ 0.3°) and its marker error 1.43 px; with 3 px
/// 0.25° (10 of 15) and 1.90 px; unrefined 0.32° (12 of 15) and 1.47 px. Why the cabin
/// prefers the tighter bound while the world prefers the wider one is not understood.
pub const DEFAULT_INTRA_SUBPIXEL_MAX_PX: f32 = 1.0;
/// Default [`FeaturesConfig::extra_subpixel_max_px`]. Same drives: world ATE mean / median /
/// worst 0.25 / 0.19 / 0.61 % (13 of 15 ≤ 0.5 %) with 3 px (0.24 / 0.17 / 0.61 %, 14 of 15,
/// after `subpixel::gauss_row` changed the last bits of the weights), 0.62 / 0.21 / 4.32 %
/// (12 of 15) with 1 px, 0.81 / 0.19 / 5.47 % (13 of 15) unrefined.
pub const DEFAULT_EXTRA_SUBPIXEL_MAX_PX: f32 = 3.0;

impl Default for FeaturesConfig {
    fn default() -> Self {
        FeaturesConfig {
            intra_budget: 1000,
            extra_budget: 1000,
            intra_levels: DEFAULT_INTRA_LEVELS,
            extra_levels: 8,
            scale_factor: 1.2,
            fast_threshold: 20,
            edge_margin_px: 4.0,
            intra_subpixel_max_px: DEFAULT_INTRA_SUBPIXEL_MAX_PX,
            extra_subpixel_max_px: DEFAULT_EXTRA_SUBPIXEL_MAX_PX,
            pixel_centres: true,
        }
    }
}

/// `[slam.intra]` and `[slam.extra]`: one table per branch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlamConfig {
    /// The cabin branch (inT_C).
    pub intra: crate::slam::branch::BranchConfig,
    /// The world branch (extT_C).
    pub extra: crate::slam::branch::BranchConfig,
    /// `whole_frame = true`: a plain monocular baseline for measurement (issue 5) — no
    /// context split (no depth, no Alg. 1 / Alg. 2): the extra branch tracks features from
    /// the whole, unsplit frame with `[features] extra_budget`, and the intra branch is off
    /// (intra.tum stays empty). Compare its extra.tum with a split run's.
    pub whole_frame: bool,
}

impl Default for SlamConfig {
    fn default() -> Self {
        use crate::slam::branch::BranchConfig;
        SlamConfig {
            intra: BranchConfig::for_context(crate::Context::Intra),
            extra: BranchConfig::for_context(crate::Context::Extra),
            whole_frame: false,
        }
    }
}

/// `[debug]`: fault injection for hardware-in-the-loop tests of the degrade ladder.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DebugConfig {
    /// Extra time spent per frame in the tracking thread, ms (0 = off): a deliberately slowed stage.
    pub inject_delay_ms: f64,
    /// First frame (run sequence number) of the slowdown.
    pub inject_from_frame: u64,
    /// Frame after the last one of the slowdown (0 = to the end).
    pub inject_to_frame: u64,
}

/// The whole configuration of `seer-var run`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[input]`.
    pub input: InputConfig,
    /// `[output]`.
    pub output: OutputConfig,
    /// `[runtime]`.
    pub runtime: RuntimeConfig,
    /// `[vehicle]`: CAN source, DBC and signal mapping (default: the drive's own can.log).
    pub vehicle: crate::vehicle::VehicleConfig,
    /// `[stages]`: backend per perception stage.
    pub stages: StagesConfig,
    /// `[perception]`: Alg. 1 / Alg. 2 / motion-split options.
    pub perception: crate::perception::encoder::PerceptionOptions,
    /// `[features]`.
    pub features: FeaturesConfig,
    /// `[slam]`: the two branches.
    pub slam: SlamConfig,
    /// `[recommend]`: the agent π (rules by default, or an LLM endpoint).
    pub recommend: crate::recommend::RecommendConfig,
    /// `[safety]`: the safety envelope (alpha bound, central zone, overlay switch...).
    pub safety: crate::recommend::SafetyConfig,
    /// `[render]`: anchoring and drawing.
    pub render: crate::render::RenderConfig,
    /// `[models]`: ONNX model files (none by default: the model-free path).
    pub models: crate::models::ModelsConfig,
    /// `[debug]`.
    pub debug: DebugConfig,
}

/// A configuration error naming the file, line and key.
#[derive(Debug, thiserror::Error)]
#[error("{path}{}: {msg}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct ConfigError {
    /// The config file.
    pub path: String,
    /// 1-based line of the problem, when known.
    pub line: Option<usize>,
    /// What is wrong, naming the key.
    pub msg: String,
}

/// The 1-based line a TOML error points at: the line of the unknown key it names when there
/// is one (toml's span for an unknown field covers the whole table), else the span's start.
pub fn toml_error_line(text: &str, e: &toml::de::Error) -> Option<usize> {
    let msg = e.message();
    if let Some(rest) = msg.strip_prefix("unknown field `") {
        if let Some(key) = rest.split('`').next() {
            let start = e.span().map(|s| s.start).unwrap_or(0).min(text.len());
            let before = text[..start].lines().count();
            for (i, line) in text.lines().enumerate().skip(before.saturating_sub(1)) {
                let l = line.trim_start();
                if l.starts_with(key) && l[key.len()..].trim_start().starts_with('=') {
                    return Some(i + 1);
                }
            }
        }
    }
    e.span()
        .map(|s| text[..s.start.min(text.len())].lines().count().max(1))
}

impl Config {
    /// Parses and validates TOML text; `name` is used in errors.
    pub fn parse(text: &str, name: &str) -> Result<Config, ConfigError> {
        let mut cfg: Config = toml::from_str(text).map_err(|e| ConfigError {
            path: name.to_string(),
            line: toml_error_line(text, &e),
            msg: e.message().to_string(),
        })?;
        cfg.apply_branch_defaults(text).map_err(|msg| ConfigError {
            path: name.to_string(),
            line: None,
            msg,
        })?;
        cfg.validate().map_err(|msg| ConfigError {
            path: name.to_string(),
            line: None,
            msg,
        })?;
        Ok(cfg)
    }

    /// A `[slam.intra]` / `[slam.extra]` table overrides its branch's own defaults
    /// (`BranchConfig::for_context`), not the generic ones: keys the table leaves out keep the
    /// cabin's (or world's) settings.
    fn apply_branch_defaults(&mut self, text: &str) -> Result<(), String> {
        use crate::slam::branch::BranchConfig;
        let Ok(root) = text.parse::<toml::Table>() else {
            return Ok(());
        };
        let Some(slam) = root.get("slam").and_then(|v| v.as_table()) else {
            return Ok(());
        };
        for ctx in crate::Context::ALL {
            let Some(user) = slam.get(ctx.name()).and_then(|v| v.as_table()) else {
                continue;
            };
            let mut base =
                toml::Table::try_from(BranchConfig::for_context(ctx)).map_err(|e| e.to_string())?;
            for (k, v) in user {
                if k == "levels" || k == "scale_factor" {
                    return Err(format!(
                        "slam.{}.{k}: the branch's scale pyramid is its features' (set \
                         [features] {}_levels and scale_factor)",
                        ctx.name(),
                        ctx.name()
                    ));
                }
                base.insert(k.clone(), v.clone());
            }
            let merged: BranchConfig = base
                .try_into()
                .map_err(|e| format!("slam.{}: {e}", ctx.name()))?;
            match ctx {
                crate::Context::Intra => self.slam.intra = merged,
                crate::Context::Extra => self.slam.extra = merged,
            }
        }
        Ok(())
    }

    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            path: path.display().to_string(),
            line: None,
            msg: e.to_string(),
        })?;
        Config::parse(&text, &path.display().to_string())
    }

    /// Checks values that parse but make no sense; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.input.loops == 0 {
            return Err("input.loop must be at least 1".into());
        }
        if self.runtime.queue_capacity == 0 {
            return Err("runtime.queue_capacity must be at least 1".into());
        }
        for (key, l) in [
            ("intra_levels", self.features.intra_levels),
            ("extra_levels", self.features.extra_levels),
        ] {
            if !(1..=16).contains(&l) {
                return Err(format!("features.{key} = {l} must be 1..=16"));
            }
        }
        if !(self.runtime.budget_ms.is_finite() && self.runtime.budget_ms >= 0.0) {
            return Err(format!(
                "runtime.budget_ms = {} must be ≥ 0 (0 = from the camera rate)",
                self.runtime.budget_ms
            ));
        }
        for (name, b) in [("intra", &self.slam.intra), ("extra", &self.slam.extra)] {
            let r = b.triangulation_min_baseline_ratio;
            if !(r.is_finite() && r >= 0.0) {
                return Err(format!(
                    "slam.{name}.triangulation_min_baseline_ratio = {r} must be ≥ 0"
                ));
            }
            let h = b.init_h_ambiguity_ratio;
            if !(h.is_finite() && h > 0.0 && h <= 1.0) {
                return Err(format!(
                    "slam.{name}.init_h_ambiguity_ratio = {h} must be in (0, 1]"
                ));
            }
            let k = b.keyframe_min_baseline_ratio;
            if !(k.is_finite() && k >= 0.0) {
                return Err(format!(
                    "slam.{name}.keyframe_min_baseline_ratio = {k} must be ≥ 0"
                ));
            }
            for (key, v) in [
                ("cabin_rotation_prior_deg", b.cabin_rotation_prior_deg),
                ("cabin_tracking_prior_deg", b.cabin_tracking_prior_deg),
                ("speed_tracking_prior_rel", b.speed_tracking_prior_rel),
                ("speed_distance_prior_rel", b.speed_distance_prior_rel),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!("slam.{name}.{key} = {v} must be ≥ 0 (0 = off)"));
                }
            }
            let m = b.init_max_heading_deg;
            if !(m.is_finite() && (0.0..=90.0).contains(&m)) {
                return Err(format!(
                    "slam.{name}.init_max_heading_deg = {m} must be in [0, 90] (0 = off)"
                ));
            }
            let d = b.triangulation_min_parallax_deg;
            if !(d.is_finite() && (0.0..90.0).contains(&d)) {
                return Err(format!(
                    "slam.{name}.triangulation_min_parallax_deg = {d} must be in [0, 90)"
                ));
            }
            let (p, full) = (b.init_provisional_parallax_deg, b.init_min_parallax_deg);
            if !(p.is_finite() && (p == 0.0 || (p > 0.0 && p < full))) {
                return Err(format!(
                    "slam.{name}.init_provisional_parallax_deg = {p} must be 0 (off) or \
                     below init_min_parallax_deg = {full}"
                ));
            }
            let f = b.final_pose_refinement_s;
            if !(f.is_finite() && f >= 0.0) {
                return Err(format!(
                    "slam.{name}.final_pose_refinement_s = {f} must be ≥ 0 (0 = off)"
                ));
            }
        }
        self.models
            .validate()
            .map_err(|e| format!("models: {e:#}"))?;
        if !(self.runtime.deadline_ms.is_finite() && self.runtime.deadline_ms > 0.0) {
            return Err(format!(
                "runtime.deadline_ms = {} must be > 0",
                self.runtime.deadline_ms
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_side_picks_the_smallest_integer_factor_that_fits() {
        let mut c = InputConfig::default();
        assert_eq!(c.downscale_for(1408, 1408), 2); // default 1024: Aria RGB → 704²
        assert_eq!(c.downscale_for(640, 480), 1);
        assert_eq!(c.downscale_for(1024, 768), 1);
        assert_eq!(c.downscale_for(1920, 1080), 2);
        c.max_side = 500;
        assert_eq!(c.downscale_for(1408, 1408), 3);
        c.max_side = 0;
        assert_eq!(c.downscale_for(4000, 3000), 1);
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let e = Config::parse("[runtime]\nqueue_capasity = 4\n", "x.toml").unwrap_err();
        assert_eq!(e.line, Some(2));
        assert!(e.msg.contains("queue_capasity"), "{e}");
    }

    #[test]
    fn bad_value_is_named() {
        let e = Config::parse("[runtime]\nqueue_capacity = 0\n", "x.toml").unwrap_err();
        assert!(e.msg.contains("runtime.queue_capacity"), "{e}");
        let e = Config::parse("[slam.intra]\nfinal_pose_refinement_s = -1.0\n", "x").unwrap_err();
        assert!(e.msg.contains("slam.intra.final_pose_refinement_s"), "{e}");
        let c = Config::parse("[slam.intra]\nfinal_pose_refinement_s = 0.0\n", "x")
            .expect("0 turns the refinement off");
        assert_eq!(c.slam.intra.final_pose_refinement_s, 0.0);
        assert_eq!(Config::default().slam.intra.final_pose_refinement_s, 10.0);
        assert_eq!(Config::default().slam.extra.final_pose_refinement_s, 10.0);
        // Patch alignment of the matches in the cabin only; a table can turn it off.
        assert!(Config::default().slam.intra.patch_refinement);
        assert!(!Config::default().slam.extra.patch_refinement);
        let c = Config::parse("[slam.intra]\npatch_refinement = false\n", "x")
            .expect("patch_refinement is a slam key");
        assert!(!c.slam.intra.patch_refinement);
        // A provisional map in the cabin only, below its full parallax; 0 turns it off.
        assert_eq!(
            Config::default().slam.intra.init_provisional_parallax_deg,
            0.35
        );
        assert_eq!(
            Config::default().slam.extra.init_provisional_parallax_deg,
            0.0
        );
        for bad in ["-0.1", "0.5", "nan"] {
            let t = format!("[slam.intra]\ninit_provisional_parallax_deg = {bad}\n");
            let e = Config::parse(&t, "x").unwrap_err();
            assert!(
                e.msg.contains("init_provisional_parallax_deg"),
                "{bad}: {e}"
            );
        }
        let c = Config::parse("[slam.intra]\ninit_provisional_parallax_deg = 0.0\n", "x")
            .expect("0 turns it off");
        assert_eq!(c.slam.intra.init_provisional_parallax_deg, 0.0);
        // A new map continues the lost one's frame in the cabin only.
        assert!(Config::default().slam.intra.new_map_continues);
        assert!(!Config::default().slam.extra.new_map_continues);
        let c = Config::parse("[slam.intra]\nnew_map_continues = false\n", "x")
            .expect("a bool turns it off");
        assert!(!c.slam.intra.new_map_continues);
        // New world points at a lower parallax than ORB-SLAM's 1.15° (the cabin keeps it).
        assert_eq!(
            Config::default().slam.extra.triangulation_min_parallax_deg,
            0.3
        );
        assert!((Config::default().slam.intra.triangulation_min_parallax_deg - 1.146).abs() < 1e-3);
        let e = Config::parse("[slam.extra]\ntriangulation_min_parallax_deg = 95.0\n", "x")
            .unwrap_err();
        assert!(
            e.msg.contains("slam.extra.triangulation_min_parallax_deg"),
            "{e}"
        );
        let e = Config::parse(
            "[slam.intra]\ntriangulation_min_baseline_ratio = -1.0\n",
            "x",
        )
        .unwrap_err();
        assert!(
            e.msg
                .contains("slam.intra.triangulation_min_baseline_ratio"),
            "{e}"
        );
        let e =
            Config::parse("[slam.extra]\nkeyframe_min_baseline_ratio = -0.01\n", "x").unwrap_err();
        assert!(
            e.msg.contains("slam.extra.keyframe_min_baseline_ratio"),
            "{e}"
        );
        let e = Config::parse("[slam.intra]\ninit_h_ambiguity_ratio = 1.5\n", "x").unwrap_err();
        assert!(e.msg.contains("slam.intra.init_h_ambiguity_ratio"), "{e}");
        let e = Config::parse("[slam.extra]\ninit_max_heading_deg = 120.0\n", "x").unwrap_err();
        assert!(e.msg.contains("slam.extra.init_max_heading_deg"), "{e}");
        let ok = Config::parse("[slam.intra]\ninit_max_heading_deg = 30.0\n", "x").unwrap();
        assert_eq!(ok.slam.intra.init_max_heading_deg, 30.0);
        assert_eq!(ok.slam.extra.init_max_heading_deg, 45.0);
        // LO-RANSAC at initialisation: the world's default, the cabin's choice.
        assert!(ok.slam.extra.init_lo_ransac && !ok.slam.intra.init_lo_ransac);
        let ok = Config::parse("[slam.intra]\ninit_lo_ransac = true\n", "x").unwrap();
        assert!(ok.slam.intra.init_lo_ransac);
        // The cabin rotation factors: the world's, 0.2°; a negative σ is refused.
        assert_eq!(ok.slam.extra.cabin_rotation_prior_deg, 0.2);
        assert_eq!(ok.slam.intra.cabin_rotation_prior_deg, 0.0);
        let e = Config::parse("[slam.extra]\ncabin_rotation_prior_deg = -1.0\n", "x").unwrap_err();
        assert!(e.msg.contains("slam.extra.cabin_rotation_prior_deg"), "{e}");
        // The cabin's rotation in tracking: the world's, 0.1° a frame; settable; a NaN or
        // negative σ is refused.
        assert_eq!(ok.slam.extra.cabin_tracking_prior_deg, 0.1);
        assert_eq!(ok.slam.intra.cabin_tracking_prior_deg, 0.0);
        let off = Config::parse("[slam.extra]\ncabin_tracking_prior_deg = 0.0\n", "x").unwrap();
        assert_eq!(off.slam.extra.cabin_tracking_prior_deg, 0.0);
        let e = Config::parse("[slam.extra]\ncabin_tracking_prior_deg = -0.1\n", "x").unwrap_err();
        assert!(e.msg.contains("slam.extra.cabin_tracking_prior_deg"), "{e}");
        let e = Config::parse("[slam.extra]\ncabin_tracking_prior_deg = nan\n", "x").unwrap_err();
        assert!(e.msg.contains("slam.extra.cabin_tracking_prior_deg"), "{e}");
        // The steady-speed factors, on each frame's step in tracking and on the local BA's
        // keyframe pairs: the world's σ 2 %; the cabin's off; 0 settable; a negative,
        // infinite or NaN σ is refused with the key's name.
        let speed_rels = |c: &Config| {
            let (e, i) = (&c.slam.extra, &c.slam.intra);
            [
                (e.speed_tracking_prior_rel, i.speed_tracking_prior_rel),
                (e.speed_distance_prior_rel, i.speed_distance_prior_rel),
            ]
        };
        assert_eq!(speed_rels(&ok), [(0.02, 0.0), (0.02, 0.0)]);
        for (k, key) in ["speed_tracking_prior_rel", "speed_distance_prior_rel"]
            .into_iter()
            .enumerate()
        {
            let off = Config::parse(&format!("[slam.extra]\n{key} = 0.0\n"), "x").unwrap();
            assert_eq!(speed_rels(&off)[k], (0.0, 0.0), "{key}");
            assert_eq!(speed_rels(&off)[1 - k], (0.02, 0.0), "{key}");
            for bad in ["-0.01", "inf", "nan"] {
                let e = Config::parse(&format!("[slam.extra]\n{key} = {bad}\n"), "x").unwrap_err();
                assert!(e.msg.contains(&format!("slam.extra.{key}")), "{e}");
            }
        }
        let e = Config::parse("[runtime]\nmode = \"fast\"\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("x.toml:2"), "{e}");
    }

    #[test]
    fn a_branch_table_keeps_its_branch_defaults() {
        use crate::slam::branch::BranchConfig;
        let c = Config::parse("[slam.intra]\nfeatures = 800\n", "x").unwrap();
        assert_eq!(
            c.slam.intra,
            BranchConfig {
                features: 800,
                ..BranchConfig::for_context(crate::Context::Intra)
            }
        );
        assert_eq!(
            c.slam.extra,
            BranchConfig::for_context(crate::Context::Extra)
        );
        assert!(Config::parse("[slam.extra]\nfeatures = \"many\"\n", "x").is_err());
    }

    #[test]
    fn the_branch_pyramids_are_set_in_features_only() {
        let c = Config::parse("[features]\nintra_levels = 3\n", "x").unwrap();
        assert_eq!((c.features.intra_levels, c.features.extra_levels), (3, 8));
        for text in [
            "[slam.intra]\nlevels = 4\n",
            "[slam.extra]\nscale_factor = 1.3\n",
        ] {
            let e = Config::parse(text, "x").unwrap_err();
            assert!(e.msg.contains("[features]"), "{e}");
        }
        let e = Config::parse("[features]\nextra_levels = 0\n", "x").unwrap_err();
        assert!(e.msg.contains("features.extra_levels"), "{e}");
        let e = Config::parse("[features]\nlevels = 8\n", "x").unwrap_err();
        assert!(e.msg.contains("levels"), "{e}");
    }

    #[test]
    fn empty_config_is_the_default() {
        assert_eq!(Config::parse("", "x").unwrap(), Config::default());
    }
}
