//! Adapters for the vision stages: context encoding (depth D(t), Alg. 1 → B(t), Alg. 2 →
//! inV / extV) on the perception thread, masked ORB features (inF, extF) on the tracking
//! thread, and `--save-labels`.

use super::degrade::{DegradeLadder, Rung};
use super::packet::Packet;
use super::prefetched::{
    LabelSlot, PrefetchedDepth, PrefetchedDetector, PrefetchedSegmenter, ReusableDepth,
    SharedDepth, SharedLabels,
};
use super::stage::{Stage, StageOutcome};
use super::stats::{bump, RunStats};
use crate::capture::replay::ReplaySequence;
use crate::capture::Frame;
use crate::config::{Backend, Config};
use crate::features::orb::{OrbExtractor, OrbOptions};
use crate::perception::depth::{DepthEstimator, NoDepth};
use crate::perception::encoder::{ContextEncoder, DynamicBackends};
use crate::perception::lk_tracker::{LkMaskTracker, LkOptions};
use anyhow::Context as _;
use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// How much Alg. 1's detection interval K grows on the ladder's `lengthen_k` rung.
const LENGTHEN_K_FACTOR: u32 = 2;

/// Depth → B(t) → split, with the configured backends. Replay depth and labels arrive
/// decoded in the packet (source thread) and reach the backends through shared slots.
pub struct PerceptionStage {
    enc: ContextEncoder,
    ladder: Arc<DegradeLadder>,
    /// Set when depth comes from the replay drive (prefetched by the source).
    depth_slot: Option<SharedDepth>,
    /// Set when B(t) comes from the replay drive's labels (prefetched by the source).
    label_slot: Option<SharedLabels>,
    /// Raised while a depth model's last map is reused (`reuse_depth` rung).
    reuse_model_depth: Arc<AtomicBool>,
    /// Whether the backends need only I(t)'s grey image (no model): then the encoder is
    /// given a frame holding the shared grey image, and Alg. 1's tracker converts nothing.
    gray_only: bool,
    gray_frame: Frame,
    /// Alg. 1's configured K and whether it is lengthened now.
    base_k: u32,
    k_lengthened: bool,
}

/// The depth and Alg. 1 backends a configuration resolves to for an input.
fn resolve_backends(cfg: &Config, seq: Option<&ReplaySequence>) -> (Backend, Backend) {
    let has_depth = seq.is_some_and(|s| s.has_depth());
    let has_labels = seq.is_some_and(|s| !s.is_empty() && s.labels_path(0).is_file());
    let depth = match cfg.stages.depth {
        Backend::Auto if has_depth => Backend::Replay,
        Backend::Auto => Backend::None,
        b => b,
    };
    let dynamic = match cfg.stages.dynamic {
        Backend::Auto if has_labels => Backend::Replay,
        Backend::Auto => Backend::None,
        b => b,
    };
    (depth, dynamic)
}

/// Which replay companion data the source must decode per frame: (depth, labels).
pub fn replay_aux_wanted(cfg: &Config, seq: Option<&ReplaySequence>) -> (bool, bool) {
    if cfg.slam.whole_frame {
        // No perception stage in whole-frame mode.
        return (false, false);
    }
    let (d, l) = resolve_backends(cfg, seq);
    (d == Backend::Replay, l == Backend::Replay)
}

impl PerceptionStage {
    /// Builds the encoder; replay backends need a replay drive, ONNX ones a `[models]` file.
    pub fn new(
        cfg: &Config,
        seq: Option<&ReplaySequence>,
        ladder: Arc<DegradeLadder>,
    ) -> anyhow::Result<Self> {
        let need_seq = |what: &str| {
            seq.cloned().with_context(|| {
                format!("[stages] {what} = \"replay\" needs a replay drive as input")
            })
        };
        let (depth_backend, dynamic_backend) = resolve_backends(cfg, seq);
        if depth_backend == Backend::None && cfg.stages.depth == Backend::Auto {
            tracing::info!(
                "no depth in the input: the split falls back to motion (stats: split_source)"
            );
        }
        let reuse_model_depth = Arc::new(AtomicBool::new(false));
        let mut depth_slot = None;
        let depth: Box<dyn DepthEstimator> = match depth_backend {
            Backend::Replay => {
                let s = need_seq("depth")?;
                anyhow::ensure!(
                    s.has_depth(),
                    "{}: depth backend \"replay\" needs a depth/ folder in the drive",
                    s.dir.display()
                );
                let slot = SharedDepth::default();
                depth_slot = Some(slot.clone());
                Box::new(PrefetchedDepth::new(slot))
            }
            Backend::Onnx => Box::new(ReusableDepth::new(
                Box::new(
                    crate::models::DepthAnythingV2::new(&cfg.models).context("[models] depth")?,
                ),
                reuse_model_depth.clone(),
            )),
            Backend::None | Backend::Auto => Box::new(NoDepth),
        };
        let mut label_slot = None;
        let dynamic = match dynamic_backend {
            Backend::Replay => {
                let s = need_seq("dynamic")?;
                let factor = cfg.input.downscale_for(s.meta.width, s.meta.height);
                let slot = if factor > 1 {
                    Arc::new(std::sync::Mutex::new(LabelSlot::with_native_size((
                        s.meta.width as i32,
                        s.meta.height as i32,
                    ))))
                } else {
                    SharedLabels::default()
                };
                label_slot = Some(slot.clone());
                Some(DynamicBackends {
                    detector: Box::new(PrefetchedDetector::new(slot.clone())),
                    segmenter: Box::new(PrefetchedSegmenter::new(slot)),
                    tracker: Box::new(LkMaskTracker::new(LkOptions::default())),
                })
            }
            Backend::Onnx => Some(
                crate::models::dynamic_backends(&cfg.models)
                    .context("[stages] dynamic = \"onnx\" (Grounding DINO + SAM2)")?,
            ),
            Backend::None | Backend::Auto => None,
        };
        let enc = ContextEncoder::new(&cfg.perception, depth, dynamic).context("[perception]")?;
        Ok(PerceptionStage {
            enc,
            ladder,
            depth_slot,
            label_slot,
            reuse_model_depth,
            gray_only: depth_backend != Backend::Onnx && dynamic_backend != Backend::Onnx,
            gray_frame: Frame {
                index: 0,
                t_ns: 0,
                image: Mat::default(),
            },
            base_k: cfg.perception.dynamic.interval_k,
            k_lengthened: false,
        })
    }

    /// The `lengthen_k` rung: K × [`LENGTHEN_K_FACTOR`] while in force, K again after.
    fn apply_interval_k(&mut self, stats: &mut RunStats) {
        let want = self.ladder.at_least(Rung::LengthenK);
        if want != self.k_lengthened {
            let k = if want {
                self.base_k.saturating_mul(LENGTHEN_K_FACTOR)
            } else {
                self.base_k
            };
            if self.enc.set_interval_k(k) {
                self.k_lengthened = want;
                stats.count(
                    if want {
                        "lengthen_k_engaged"
                    } else {
                        "lengthen_k_restored"
                    },
                    1,
                );
            }
        }
        if self.k_lengthened {
            stats.count("lengthen_k_frames", 1);
        }
    }

    /// Hands the source's decoded depth to the depth slot; on the `reuse_depth` rung (or when
    /// the source left depth out because of it) the last map stays.
    fn take_depth(&mut self, p: &mut Packet, reuse: bool, stats: &mut RunStats) {
        let Some(slot) = &self.depth_slot else {
            self.reuse_model_depth.store(reuse, Ordering::Relaxed);
            if reuse {
                stats.count("reuse_depth_frames", 1);
            }
            return;
        };
        let mut d = slot.lock().unwrap_or_else(|e| e.into_inner());
        if d.valid && reuse {
            stats.count("reuse_depth_frames", 1);
        } else {
            std::mem::swap(&mut d.mm, &mut p.aux.depth_mm);
            d.valid = p.aux.has_depth;
        }
    }
}

impl Stage for PerceptionStage {
    fn name(&self) -> &'static str {
        "perception"
    }
    fn process(&mut self, p: &mut Packet, stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        // Decided where the frame came in (`DegradeLadder::reuse_depth_now`), so that the
        // source and this stage agree on it.
        let reuse = p.aux.skip_depth;
        if !reuse && self.ladder.at_least(Rung::ReuseDepth) {
            stats.count("reuse_depth_refreshed", 1);
        }
        self.apply_interval_k(stats);
        self.take_depth(p, reuse, stats);
        if let Some(slot) = &self.label_slot {
            let mut l = slot.lock().unwrap_or_else(|e| e.into_inner());
            l.put(&mut p.aux.labels_png, p.aux.has_labels, p.frame.index);
        }
        let depth = p.depth.get_or_insert_with(Default::default);
        let split = p.split.get_or_insert_with(Default::default);
        let rep = if self.gray_only {
            // The encoder sees I(t) as its grey image (same pixels the colour conversion
            // would give), lent from the packet for this call.
            std::mem::swap(&mut self.gray_frame.image, &mut p.gray);
            self.gray_frame.index = p.frame.index;
            self.gray_frame.t_ns = p.frame.t_ns;
            let r = self.enc.encode(
                &self.gray_frame,
                &self.gray_frame.image,
                depth,
                &mut p.dynamic,
                split,
            );
            std::mem::swap(&mut self.gray_frame.image, &mut p.gray);
            r?
        } else {
            self.enc
                .encode(&p.frame, &p.gray, depth, &mut p.dynamic, split)?
        };
        bump(&mut stats.split_source, rep.source.name(), 1);
        if let Some(d) = rep.dynamic {
            if d.detected {
                stats.count("alg1_detections", 1);
            }
            if d.on_loss {
                stats.count("alg1_redetect_on_loss", 1);
            }
            if d.retired > 0 {
                stats.count("alg1_masks_retired", d.retired as u64);
            }
        }
        Ok(StageOutcome::Continue)
    }
}

/// Masked ORB for both contexts in one pass (paper eq. 1), budgets halved on the ladder's
/// `lower_features` rung. In whole-frame mode (`[slam] whole_frame`) the extra context's
/// mask is the whole frame and the intra context gets no features.
pub struct FeaturesStage {
    orb: OrbExtractor,
    budgets: [usize; 2],
    ladder: Arc<DegradeLadder>,
    /// Whole-frame mode: an all-255 mask at frame size, made on the first frame.
    whole: Option<Mat>,
}

impl FeaturesStage {
    /// From `[features]`.
    pub fn new(cfg: &Config, ladder: Arc<DegradeLadder>) -> anyhow::Result<Self> {
        let f = &cfg.features;
        let opts = OrbOptions {
            levels: f.intra_levels.max(f.extra_levels),
            context_levels: [f.intra_levels, f.extra_levels],
            scale_factor: f.scale_factor,
            fast_threshold: f.fast_threshold,
            edge_margin_px: f.edge_margin_px,
            subpixel_max_px: [f.intra_subpixel_max_px, f.extra_subpixel_max_px],
            pixel_centres: f.pixel_centres,
            ..OrbOptions::default()
        };
        opts.validate()
            .map_err(|e| anyhow::anyhow!("[features]: {e}"))?;
        Ok(FeaturesStage {
            orb: OrbExtractor::new(&opts)?,
            budgets: if cfg.slam.whole_frame {
                [0, f.extra_budget]
            } else {
                [f.intra_budget, f.extra_budget]
            },
            ladder,
            whole: cfg.slam.whole_frame.then(Mat::default),
        })
    }
}

impl Stage for FeaturesStage {
    fn name(&self) -> &'static str {
        "features"
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        let mut budgets = self.budgets;
        if self.ladder.at_least(Rung::LowerFeatures) {
            budgets = [budgets[0] / 2, budgets[1] / 2];
        }
        if let Some(whole) = self.whole.as_mut() {
            let (rows, cols) = (p.gray.rows(), p.gray.cols());
            if whole.rows() != rows || whole.cols() != cols {
                *whole = Mat::new_rows_cols_with_default(
                    rows,
                    cols,
                    opencv::core::CV_8UC1,
                    opencv::core::Scalar::all(255.0),
                )?;
            }
            // Budget 0 for intra: its mask is not looked at.
            self.orb
                .extract_contexts(&p.gray, [&*whole, &*whole], budgets, &mut p.features)?;
            return Ok(StageOutcome::Continue);
        }
        let Some(split) = p.split.as_ref() else {
            return Ok(StageOutcome::Continue);
        };
        self.orb.extract_contexts(
            &p.gray,
            [&split.intra, &split.extra],
            budgets,
            &mut p.features,
        )?;
        Ok(StageOutcome::Continue)
    }
    fn finish(&mut self, stats: &mut RunStats) -> anyhow::Result<()> {
        if self.whole.is_some() {
            stats.count("whole_frame_mode", 1);
        }
        Ok(())
    }
}

/// `--save-labels`: writes the split as `labels/NNNNNN.png`, coded as gt/labels
/// (0 exterior, 1 cabin, 2 dynamic, 255 not classified). The path is rewritten in place in
/// one reused buffer (no per-frame path formatting).
pub struct LabelsStage {
    dir: PathBuf,
    /// `out/labels/` followed by the current file name.
    path: String,
    /// Length of the folder part of `path`.
    dir_len: usize,
    buf: opencv::core::Mat,
    params: Vector<i32>,
}

impl LabelsStage {
    /// Creates `out/labels/`.
    pub fn new(out: &Path) -> anyhow::Result<Self> {
        let dir = out.join("labels");
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let mut path = dir
            .to_str()
            .with_context(|| format!("labels folder {} is not UTF-8", dir.display()))?
            .to_string();
        path.push('/');
        let dir_len = path.len();
        // Room for the six-digit name (or more) so the buffer never grows.
        path.reserve(LABEL_NAME_RESERVE);
        Ok(LabelsStage {
            dir,
            path,
            dir_len,
            buf: Default::default(),
            params: Vector::new(),
        })
    }
}

/// Bytes reserved for a labels file name (`NNNNNN.png` with room for larger numbers).
const LABEL_NAME_RESERVE: usize = 24;

impl Stage for LabelsStage {
    fn name(&self) -> &'static str {
        "save_labels"
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        use std::fmt::Write as _;
        let Some(split) = p.split.as_ref() else {
            return Ok(StageOutcome::Continue);
        };
        crate::perception::labels::encode_labels(split, &p.dynamic, &mut self.buf)?;
        self.path.truncate(self.dir_len);
        write!(self.path, "{:06}.png", p.frame.index)?;
        anyhow::ensure!(
            imgcodecs::imwrite(&self.path, &self.buf, &self.params)?,
            "cannot write {} (in {})",
            self.path,
            self.dir.display()
        );
        Ok(StageOutcome::Continue)
    }
}

/// One SLAM branch (CASB) on its context's features: `intra` → inT_C, `extra` → extT_C.
pub struct SlamStage {
    branch: crate::slam::branch::SlamBranch,
    ctx: crate::Context,
    /// Where `{intra,extra}.tum` (the trajectory on the final map) is written at the end.
    out: std::path::PathBuf,
}

impl SlamStage {
    /// A branch for `ctx` with its `[slam.intra]` / `[slam.extra]` table; its final-map
    /// trajectory goes to `out/{intra,extra}.tum`.
    pub fn new(
        cfg: &Config,
        ctx: crate::Context,
        camera: &crate::geometry::Camera,
        out: &std::path::Path,
    ) -> anyhow::Result<Self> {
        let (mut bc, levels) = match ctx {
            crate::Context::Intra => (cfg.slam.intra.clone(), cfg.features.intra_levels),
            crate::Context::Extra => (cfg.slam.extra.clone(), cfg.features.extra_levels),
        };
        // The branch's scale pyramid is its context's features' (`FeaturesStage`).
        bc.levels = usize::from(levels);
        bc.scale_factor = f64::from(cfg.features.scale_factor);
        // Lock-step promises byte-identical outputs: a background BA applied "when ready"
        // depends on thread timing, so in lock-step it is applied at a fixed frame instead.
        if cfg.runtime.mode == crate::config::Mode::Lockstep
            && bc.local_mapping == crate::slam::LocalMappingMode::WhenReady
        {
            tracing::info!(
                "[slam.{}] local_mapping = \"when_ready\" runs as \"deterministic\" in lock-step mode",
                ctx.name()
            );
            bc.local_mapping = crate::slam::LocalMappingMode::Deterministic;
        }
        // Whole-frame mode is the plain monocular baseline: no heading check (ORB-SLAM has
        // none, and the unsplit frame mostly follows the cabin, which moves with the head).
        if cfg.slam.whole_frame {
            bc.init_max_heading_deg = 0.0;
        }
        let branch = crate::slam::branch::SlamBranch::new(ctx.name(), ctx, camera.clone(), bc)?;
        Ok(SlamStage {
            branch,
            ctx,
            out: out.to_path_buf(),
        })
    }
}

impl Stage for SlamStage {
    fn name(&self) -> &'static str {
        match self.ctx {
            crate::Context::Intra => "slam_intra",
            crate::Context::Extra => "slam_extra",
        }
    }
    fn process(&mut self, p: &mut Packet, _stats: &mut RunStats) -> anyhow::Result<StageOutcome> {
        use crate::slam::Tracker;
        let i = self.ctx.index();
        if let Some(v) = p.vehicle.speed_mps {
            self.branch.observe_speed(p.frame.t_ns, v);
        }
        // The tracking group runs the cabin branch first: its pose of this frame is there,
        // 6-DoF or rotation-only (`cabin_rotation_prior`).
        if self.ctx == crate::Context::Extra {
            let cabin = &p.track[crate::Context::Intra.index()];
            // On a provisional cabin map, its rotation-only pose (`TrackOutput::rotation_only`).
            let pose = if cabin.provisional {
                cabin.rotation_only.as_ref()
            } else {
                cabin.pose.as_ref()
            };
            if let (
                crate::slam::TrackingState::Ok | crate::slam::TrackingState::RotationOnly,
                Some(pose),
            ) = (cabin.state, pose)
            {
                self.branch
                    .observe_cabin_pose(p.frame.t_ns, cabin.map_id, pose);
            }
        }
        self.branch
            .track(p.frame.t_ns, &p.gray, &p.features[i], &mut p.track[i])?;
        Ok(StageOutcome::Continue)
    }
    fn finish(&mut self, stats: &mut RunStats) -> anyhow::Result<()> {
        let s = self.branch.stats();
        let n = self.ctx.name();
        stats.count(&format!("slam.{n}.relocalisations"), s.relocalisations);
        stats.count(&format!("slam.{n}.new_maps"), s.new_maps);
        stats.count(&format!("slam.{n}.maps_continued"), s.maps_continued);
        stats.count(
            &format!("slam.{n}.provisional_rebuilt"),
            s.provisional_rebuilt,
        );
        stats.count(
            &format!("slam.{n}.provisional_dropped"),
            s.provisional_dropped,
        );
        stats.count(
            &format!("slam.{n}.cabin_rotation_factors"),
            s.cabin_rotation_factors,
        );
        stats.count(&format!("slam.{n}.distance_factors"), s.distance_factors);
        stats.count(&format!("slam.{n}.keyframes"), s.keyframes);
        stats.count(
            &format!("slam.{n}.self_check_failures"),
            s.self_check_failures,
        );
        stats.count(&format!("slam.{n}.metric_rescales"), s.metric_rescales);
        stats.count(
            &format!("slam.{n}.can_scale_corrections"),
            s.can_scale_corrections,
        );
        stats.count(
            &format!("slam.{n}.self_check_new_maps"),
            s.self_check_new_maps,
        );
        stats.count(&format!("slam.{n}.can_pose_priors"), s.can_pose_priors);
        stats.count(&format!("slam.{n}.speed_pose_priors"), s.speed_pose_priors);
        stats.count(
            &format!("slam.{n}.cabin_tracking_priors"),
            s.cabin_tracking_priors,
        );
        stats.count(&format!("slam.{n}.patch_refinements"), s.patch_refinements);
        stats.count(
            &format!("slam.{n}.metric"),
            u64::from(self.branch.is_metric()),
        );
        use crate::slam::Tracker;
        if let Some(t) = self.branch.final_trajectory() {
            let p = self.out.join(format!("{n}.tum"));
            t.write_tum(&p)
                .with_context(|| format!("writing {}", p.display()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_branch_takes_its_scale_pyramid_from_its_features() {
        let cfg = Config::parse("[features]\nintra_levels = 2\nscale_factor = 1.3\n", "x")
            .expect("a valid config");
        let cam = crate::geometry::Camera::pinhole(480, 480, 240.0, 240.0, 239.5, 239.5);
        let dir = std::env::temp_dir();
        let levels = |ctx| {
            let s = SlamStage::new(&cfg, ctx, &cam, &dir).expect("a branch");
            let c = s.branch.config();
            (c.levels, c.scale_factor)
        };
        let sf = f64::from(1.3f32);
        assert_eq!(levels(crate::Context::Intra), (2, sf));
        assert_eq!(levels(crate::Context::Extra), (8, sf));
    }
}
