//! `SlamBranch`: one CASB branch (ORB-SLAM3-like monocular tracker) implementing
//! [`Tracker`]. The runtime builds two, `intra` and `extra`, each with its own
//! [`BranchConfig`], and calls [`Tracker::track`] per frame with the context's features.
//!
//! State machine: NotInitialised → (two-view init) → Ok ⇄ Lost → relocalised (Ok) or, after
//! `new_map_after_s` lost, a new map (map id + 1, NotInitialised).

use super::final_trajectory::FinalTrajectory;
use super::frame::{Frame, ScalePyramid};
use super::initializer::{initialize, motion_heading_deg, refine, InitConfig, InitResult};
use super::local_mapping::{LocalMapper, LocalMappingConfig, TriangulationLimits};
use super::map::{KfId, Map};
use super::mapping_thread::MappingThread;

use super::matcher::search_for_init;
use super::self_check::{SelfCheck, SpeedLog};
use super::{TrackOutput, TrackedPoint, Tracker, TrackingState};
use crate::context_kind::Context;
use crate::features::Features;
use crate::geometry::Camera;
use nalgebra::{Isometry3, Point2, Point3};

pub use super::branch_config::{BranchConfig, BranchStats, MetricScale};

/// A map lost while it holds fewer keyframes than this is dropped at once and a new one
/// initialised (ORB-SLAM3 monocular: 10 keyframes; the synthetic highway lost its
/// two-keyframe initial map at the next frame and then waited the full `new_map_after_s`).
const EARLY_LOSS_KEYFRAMES: usize = 6;

/// One SLAM branch.
pub struct SlamBranch {
    pub(super) name: String,
    pub(super) context: Context,
    pub(super) camera: Camera,
    pub(super) cfg: BranchConfig,
    pub(super) pyramid: ScalePyramid,
    pub(super) map: Map,
    pub(super) state: TrackingState,
    pub(super) cur: Frame,
    pub(super) last: Frame,
    pub(super) init_ref: Option<Frame>,
    pub(super) init_prev: Vec<Point2<f32>>,
    pub(super) init_matches: Vec<Option<u32>>,
    /// Constant-velocity model: `tcw_cur · tcw_last⁻¹` of the last two tracked frames.
    pub(super) velocity: Option<Isometry3<f64>>,
    pub(super) ref_kf: Option<KfId>,
    pub(super) frame_index: u64,
    pub(super) last_kf_frame: u64,
    pub(super) last_reloc_frame: Option<u64>,
    pub(super) lost_since_ns: Option<i64>,
    pub(super) last_t_ns: Option<i64>,
    pub(super) mapper: LocalMapper,
    pub(super) self_check: SelfCheck,
    pub(super) speed: SpeedLog,
    /// The car's speed in map units a second at the tracked frames where it was steady
    /// (`speed_distance_prior_rel`, a map without a metric scale; `speed_prior`).
    pub(super) map_speed: SpeedLog,
    /// The cabin branch's rotations (world branch; `cabin_rotation_prior`).
    pub(super) cabin: super::cabin_rotation_prior::CabinRotations,
    pub(super) stats: BranchStats,
    pub(super) scratch: super::tracking::Scratch,
    pub(super) mapping_thread: Option<MappingThread>,
    /// Whether the current map's unit is metres (CAN at initialisation, or the marker).
    pub(super) metric: bool,
    /// `metric_scale = "aruco"`: marker detection and the scale fit.
    pub(super) marker_scale: Option<super::marker_scale::MarkerScale>,
    /// The marker fit applied to the current map.
    pub(super) marker_fit: Option<super::marker_scale::ScaleFit>,
    /// Frame index of the last CAN scale check.
    pub(super) last_can_check: u64,
    /// Every tracked frame anchored on its reference keyframe, for the final-map trajectory.
    pub(super) final_traj: FinalTrajectory,
    /// `rotation_only_before_init`: the rotation chain before the map exists.
    pub(super) chain: Option<RotationChain>,
    /// Whether the current frame got a rotation-only pose (in `cur.tcw`).
    pub(super) rot_only_frame: bool,
    /// The motion factors of the frame being tracked (the CAN step, `can_tracking_prior`;
    /// the cabin's rotation, `cabin_tracking_prior_deg`); none outside `track_frame`, so
    /// relocalisation gets none.
    pub(super) priors: super::optimizer::PosePriors,
    /// The car's orientation at the last tracked frames (`cabin_tracking_prior`).
    pub(super) car: super::cabin_tracking_prior::CarRotations,
    /// The camera centres of the last tracked frames (`speed_tracking_prior_rel`).
    pub(super) centres: super::speed_prior::RecentCentres,
    /// Buffers of the rotation-only estimate.
    pub(super) rot_scratch: super::rotation_only::RotationScratch,
    /// `new_map_continues`: the last tracked frame before tracking was lost, until a map
    /// initialises or a relocalisation succeeds.
    pub(super) continuation: Option<Continuation>,
    /// `new_map_continues`: the last map's world→camera pose of the frame the next map
    /// grows from (the rotation chain's first frame, or the initialisation reference
    /// without one), when its rotation from the last tracked frame was measured.
    pub(super) continuation_base: Option<Isometry3<f64>>,
    /// `patch_refinement`: the images the matches are aligned against (`None` when off).
    pub(super) patch: Option<Box<super::patch_align::PatchImages>>,
    /// `init_provisional_parallax_deg`: the provisional map's reference, until the map is
    /// rebuilt or dropped.
    pub(super) provisional: Option<Box<super::provisional::Provisional>>,
    /// With a provisional map: the current frame's rotation-only world→camera rotation from
    /// the reference (`TrackOutput::rotation_only`), `None` when not measured.
    pub(super) provisional_rotation: Option<nalgebra::UnitQuaternion<f64>>,
}

/// Where a lost map left off (`new_map_continues`).
#[derive(Clone, Debug)]
pub(super) struct Continuation {
    /// The last tracked frame (its pose on the lost map in `tcw`).
    pub(super) frame: Frame,
    /// Median scene depth of its reference keyframe, in the lost map's unit.
    pub(super) depth: f64,
}

/// Rotation-only tracking before initialisation (`rotation_only_before_init`): the frame of
/// the chain is the camera of its first frame (its origin); the map that initialises from
/// it is expressed in that frame, so the rotation-only poses and the map's agree. When the
/// map continues a lost one (`new_map_continues`), both are reported in the lost map's
/// frame instead: the poses through `SlamBranch::continuation_base`, the map moved into it
/// once it initialises.
#[derive(Clone, Debug, Default)]
pub struct RotationChain {
    /// World→camera rotation of the current initialisation reference in the chain's frame.
    pub(super) ref_rot: nalgebra::UnitQuaternion<f64>,
    /// Rotation-only poses reported so far, for the final-map trajectory once the map
    /// exists.
    pub(super) poses: Vec<ChainPose>,
    /// The matches of the poses with the current reference (`final_pose_refinement_s`):
    /// once the reference is the map's first keyframe, the map points they observe.
    pub(super) obs: Vec<ChainObs>,
}

/// One rotation-only pose of a [`RotationChain`].
#[derive(Clone, Debug)]
pub(super) struct ChainPose {
    pub(super) t_ns: i64,
    /// World→camera, in the chain's frame.
    pub(super) tcw: Isometry3<f64>,
    /// Its matches with the current reference: `RotationChain::obs[obs]` (empty when they
    /// were with an earlier reference, or when none are kept).
    pub(super) obs: std::ops::Range<usize>,
}

/// A match of a rotation-only frame's keypoint `kp` with keypoint `ref_idx` of the chain's
/// reference.
#[derive(Clone, Copy, Debug)]
pub(super) struct ChainObs {
    pub(super) ref_idx: u32,
    pub(super) kp: crate::features::Keypoint,
}

/// Most chain matches kept for the re-solve of rotation-only poses: about 10 s of a
/// 1 000-feature head held still (28 bytes each, 8 MB); later poses keep their rotation.
const MAX_CHAIN_OBS: usize = 300_000;

impl SlamBranch {
    /// A branch named `name` (`"intra"`, `"extra"`) following `context`, for images of
    /// `camera`. `Err` when the config is not usable.
    pub fn new(
        name: &str,
        context: Context,
        camera: Camera,
        cfg: BranchConfig,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            cfg.scale_factor > 1.0 && cfg.scale_factor.is_finite(),
            "slam.{name}.scale_factor must be > 1 (got {})",
            cfg.scale_factor
        );
        anyhow::ensure!(
            (1..=16).contains(&cfg.levels),
            "slam.{name}.levels must be 1..=16 (got {})",
            cfg.levels
        );
        anyhow::ensure!(
            cfg.min_inliers >= 10,
            "slam.{name}.min_inliers must be ≥ 10 (got {})",
            cfg.min_inliers
        );
        anyhow::ensure!(
            cfg.init_search_frac > 0.0,
            "slam.{name}.init_search_frac must be > 0"
        );
        camera
            .validate()
            .map_err(|e| anyhow::anyhow!("slam.{name}: camera: {e}"))?;
        let pyramid = ScalePyramid::new(cfg.scale_factor, cfg.levels);
        let marker_scale = match cfg.metric_scale {
            MetricScale::Aruco => Some(
                super::marker_scale::MarkerScale::new(
                    &cfg.aruco_dictionary,
                    cfg.aruco_id,
                    cfg.aruco_side_m,
                )
                .map_err(|e| anyhow::anyhow!("slam.{name}: metric_scale = \"aruco\": {e}"))?,
            ),
            _ => None,
        };
        let mut final_traj = FinalTrajectory::default();
        if cfg.final_pose_refinement_s > 0.0 {
            final_traj.enable_refinement(&camera, &pyramid, cfg.final_pose_refinement_s);
        }
        SlamBranch {
            name: name.to_string(),
            context,
            camera,
            pyramid,
            map: Map::new(0),
            state: TrackingState::NotInitialised,
            cur: Frame::default(),
            last: Frame::default(),
            init_ref: None,
            init_prev: Vec::new(),
            init_matches: Vec::new(),
            velocity: None,
            ref_kf: None,
            frame_index: 0,
            last_kf_frame: 0,
            last_reloc_frame: None,
            lost_since_ns: None,
            last_t_ns: None,
            mapper: LocalMapper::default(),
            self_check: SelfCheck::new(context, cfg.self_check.clone()),
            speed: SpeedLog::default(),
            map_speed: SpeedLog::default(),
            cabin: Default::default(),
            stats: BranchStats::default(),
            scratch: Default::default(),
            mapping_thread: None,
            metric: false,
            marker_scale,
            marker_fit: None,
            last_can_check: 0,
            final_traj,
            chain: None,
            rot_only_frame: false,
            priors: Default::default(),
            car: Default::default(),
            centres: Default::default(),
            rot_scratch: Default::default(),
            continuation: None,
            continuation_base: None,
            patch: cfg
                .patch_refinement
                .then(|| Box::new(super::patch_align::PatchImages::default())),
            provisional: None,
            provisional_rotation: None,
            cfg,
        }
        .with_local_mapping_thread()
    }

    /// The context this branch follows.
    pub fn context(&self) -> Context {
        self.context
    }

    /// Its config.
    pub fn config(&self) -> &BranchConfig {
        &self.cfg
    }

    /// The map (read-only; e.g. [`Map::points_in_box`] for the renderer).
    pub fn map(&self) -> &Map {
        &self.map
    }

    /// Current state.
    pub fn state(&self) -> TrackingState {
        self.state
    }

    /// Counters.
    pub fn stats(&self) -> &BranchStats {
        &self.stats
    }

    /// The last self-check report.
    pub fn self_check_report(&self) -> super::self_check::CheckReport {
        self.self_check.last
    }

    /// σ of the CAN distance factors (local BA and tracking).
    pub(super) fn can_distance_config(&self) -> super::distance_prior::DistancePriorConfig {
        super::distance_prior::DistancePriorConfig {
            rel_sigma: self.cfg.can_distance_rel_sigma,
            abs_sigma_m: self.cfg.can_distance_abs_sigma_m,
            min_dist: super::distance_prior::MIN_PAIR_DIST_M,
            within_samples: false,
        }
    }

    pub(super) fn local_mapping_config(&self) -> LocalMappingConfig {
        LocalMappingConfig {
            triangulation_neighbours: self.cfg.triangulation_neighbours,
            triangulation: TriangulationLimits {
                min_baseline_ratio: self.cfg.triangulation_min_baseline_ratio,
                max_parallax_cos: self.cfg.triangulation_min_parallax_deg.to_radians().cos(),
            },
            local_window: self.cfg.local_window,
            bundle_adjust: true,
            cull_keyframes: self.cfg.cull_keyframes,
            fuse: self.cfg.fuse_points,
            distance_prior: (self.cfg.can_distance_prior
                && self.metric
                && self.cfg.metric_scale == MetricScale::CanSpeed)
                .then(|| self.can_distance_config())
                .or_else(|| {
                    let rel = self.cfg.speed_distance_prior_rel;
                    (rel > 0.0 && !self.metric).then_some(
                        super::distance_prior::DistancePriorConfig {
                            rel_sigma: rel,
                            abs_sigma_m: super::speed_prior::ABS_SIGMA,
                            min_dist: super::speed_prior::ABS_SIGMA,
                            within_samples: true,
                        },
                    )
                }),
            cabin_rotation_prior_rad: (self.cfg.cabin_rotation_prior_deg > 0.0)
                .then(|| self.cfg.cabin_rotation_prior_deg.to_radians()),
        }
    }

    /// Starts a new, empty map (map id + 1).
    pub(super) fn new_map(&mut self) {
        // A job for the old map is given up without waiting (its result is dropped when it
        // arrives: its map id no longer matches).
        if let Some(th) = self.mapping_thread.as_mut() {
            th.discard();
        }
        self.final_traj.resolve(&self.map);
        self.clear_map(self.map.id + 1);
        self.state = TrackingState::NotInitialised;
        self.init_ref = None;
        self.provisional = None;
        self.chain = None;
        self.continuation_base = None;
        self.velocity = None;
        self.ref_kf = None;
        self.lost_since_ns = None;
        self.self_check
            .reset(self.cfg.metric_scale == MetricScale::CanSpeed);
        self.metric = false;
        self.stats.new_maps += 1;
    }

    /// Empties the map (id `id`) and what was measured on it: the local mapper's queue, the
    /// car's recent rotations, centres and speeds, the marker scale fit.
    pub(super) fn clear_map(&mut self, id: u32) {
        self.map.reset(id);
        self.mapper.reset();
        self.car.clear();
        self.centres.clear();
        self.map_speed.clear();
        self.marker_fit = None;
        if let Some(m) = self.marker_scale.as_mut() {
            m.reset();
        }
    }

    /// Monocular initialisation step on `self.cur`. Returns whether a map was created.
    pub(super) fn try_initialise(&mut self) -> anyhow::Result<bool> {
        if self.cur.len() < self.cfg.init_min_features {
            self.init_ref = None;
            self.break_chain();
            return Ok(false);
        }
        let Some(reference) = self.init_ref.as_ref() else {
            self.set_init_reference(None);
            return Ok(false);
        };
        let radius = self.cfg.init_search_frac * self.camera.width.max(self.camera.height) as f64;
        let n = search_for_init(
            reference,
            &self.cur,
            &self.init_prev,
            radius,
            &mut self.init_matches,
            &mut self.scratch.idx,
        );
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(n);
        for (i, m) in self.init_matches.iter().enumerate() {
            if let Some(j) = m {
                let kp = self.cur.keypoints[*j as usize];
                self.init_prev[i] = Point2::new(kp.x, kp.y);
                pairs.push((i as u32, *j));
            }
        }
        let rot = self.track_rotation(&pairs);
        if n < self.cfg.init_min_matches {
            tracing::debug!(
                "{}: init: {n} matches < {}, new reference",
                self.name,
                self.cfg.init_min_matches
            );
            self.set_init_reference(rot);
            return Ok(false);
        }
        let Some(reference) = self.init_ref.as_ref() else {
            return Ok(false);
        };
        // A provisional first map may start below the full parallax (`slam::provisional`);
        // not for a map that continues a lost one (its frame is the lost map's).
        let provisional_deg = self.cfg.init_provisional_parallax_deg;
        let allow_provisional = provisional_deg > 0.0
            && provisional_deg < self.cfg.init_min_parallax_deg
            && self.continuation_base.is_none();
        let icfg = self.init_config(if allow_provisional {
            provisional_deg
        } else {
            self.cfg.init_min_parallax_deg
        });
        let Some((res, scale, metric)) = self.reconstruct(reference, &pairs, &icfg)? else {
            tracing::debug!("{}: init rejected ({n} matches)", self.name);
            return Ok(false);
        };
        let chain = self.chain.take();
        let mut ref_frame = self.init_ref.take().unwrap_or_default();
        self.build_map(&mut ref_frame, &res, &pairs, chain.as_ref(), scale, metric);
        let provisional = allow_provisional && res.parallax_deg < self.cfg.init_min_parallax_deg;
        // The frame's rotation-only pose, measured above (`TrackOutput::rotation_only`).
        self.provisional_rotation = if provisional { rot } else { None };
        if provisional {
            self.start_provisional(ref_frame, chain, res.parallax_deg);
        }
        Ok(true)
    }

    /// The two-view initialisation's thresholds, with least parallax `min_parallax_deg`.
    pub(super) fn init_config(&self, min_parallax_deg: f64) -> InitConfig {
        InitConfig {
            min_parallax_deg,
            min_triangulated: self.cfg.init_min_points,
            try_other_model: self.cfg.init_try_other_model,
            h_ambiguity_ratio: self.cfg.init_h_ambiguity_ratio,
            lo_ransac: self.cfg.init_lo_ransac,
            ..InitConfig::default()
        }
    }

    /// Two-view reconstruction of `reference` and the current frame from their matches
    /// `pairs`, refined by the initial BA and checked (points, heading); with the map's
    /// scale (median depth 1, or the CAN distance between the two frames) and whether that
    /// scale is metric. `None` when it is rejected.
    pub(super) fn reconstruct(
        &self,
        reference: &Frame,
        pairs: &[(u32, u32)],
        icfg: &InitConfig,
    ) -> anyhow::Result<Option<(InitResult, f64, bool)>> {
        let Some(mut res) = initialize(
            &self.camera,
            &self.pyramid,
            reference,
            &self.cur,
            pairs,
            icfg,
        )?
        else {
            return Ok(None);
        };
        refine(
            &self.camera,
            &self.pyramid,
            reference,
            &self.cur,
            pairs,
            &mut res,
        );
        let npts = res.points.iter().flatten().count();
        if npts < self.cfg.init_min_points {
            tracing::debug!("{}: init: {npts} points after BA", self.name);
            return Ok(None);
        }
        let heading = motion_heading_deg(&res.t21);
        if self.cfg.init_max_heading_deg > 0.0 && heading > self.cfg.init_max_heading_deg {
            tracing::debug!(
                "{}: init rejected: motion {heading:.1}° off the optical axis (most {}°)",
                self.name,
                self.cfg.init_max_heading_deg
            );
            return Ok(None);
        }
        tracing::debug!(
            "{}: init: {npts} points, parallax {:.2}°, motion {heading:.1}° off the optical \
             axis (frames at {} and {} ns, direction {:?}, rotation {:?})",
            self.name,
            res.parallax_deg,
            reference.t_ns,
            self.cur.t_ns,
            res.t21.translation.vector.normalize().as_slice(),
            res.t21.rotation.scaled_axis().as_slice()
        );
        let mut depths: Vec<f64> = res.points.iter().flatten().map(|p| p.z).collect();
        depths.sort_by(f64::total_cmp);
        let median = depths[depths.len() / 2];
        if !(median.is_finite() && median > 0.0) {
            return Ok(None);
        }
        let mut scale = 1.0 / median;
        let mut metric = false;
        if self.cfg.metric_scale == MetricScale::CanSpeed {
            /// Least CAN distance (m) between the initial frames to trust it as the baseline.
            const MIN_CAN_BASELINE_M: f64 = 0.05;
            if let Some(d) = self.speed.distance(reference.t_ns, self.cur.t_ns) {
                if d > MIN_CAN_BASELINE_M {
                    scale = d / res.t21.translation.vector.norm().max(1e-12);
                    metric = true;
                }
            }
        }
        Ok(Some((res, scale, metric)))
    }

    /// Builds the map from the two-view reconstruction `res` of `ref_frame` (its first
    /// keyframe) and the current frame (its second) with matches `pairs`, at `scale`
    /// (`metric`: metres); the rotation-only poses of `chain` join the final-map trajectory.
    pub(super) fn build_map(
        &mut self,
        ref_frame: &mut Frame,
        res: &InitResult,
        pairs: &[(u32, u32)],
        chain: Option<&RotationChain>,
        scale: f64,
        metric: bool,
    ) {
        // Build the map: reference keyframe at the origin (or where the rotation chain has
        // it: turned, at the chain's origin), current at t21 from it.
        let origin = chain.map_or_else(Isometry3::identity, |c| {
            Isometry3::from_parts(nalgebra::Translation3::identity(), c.ref_rot)
        });
        ref_frame.tcw = origin;
        ref_frame.points.iter_mut().for_each(|p| *p = None);
        let mut t21 = res.t21;
        t21.translation.vector *= scale;
        self.cur.tcw = t21 * origin;
        self.rot_only_frame = false;
        self.cur.points.iter_mut().for_each(|p| *p = None);
        self.cur.outlier.iter_mut().for_each(|o| *o = false);
        let kf0 = self.map.add_keyframe(ref_frame);
        let kf1 = self.map.add_keyframe(&self.cur);
        if let Some(p) = self.patch.as_mut() {
            p.keep_for_keyframe(&self.map, kf0, true);
            p.keep_for_keyframe(&self.map, kf1, false);
        }
        let to_world = origin.inverse();
        for (k, p) in res.points.iter().enumerate() {
            let Some(p) = p else { continue };
            let (i, j) = pairs[k];
            let pos = to_world.transform_vector(&(p * scale));
            if let Some(mp) = self.map.add_point(pos, kf0, i) {
                self.map.add_observation(mp, kf1, j);
                self.cur.points[j as usize] = Some(mp);
                self.mapper.add_recent(mp);
            }
        }
        // The initial reference frame is the map's first keyframe: its pose is computed (the
        // origin, refined by every BA that follows), so the final-map trajectory has it too.
        // The rotation-only poses of the chain join the final-map trajectory on the first
        // keyframe, in time order around it (the current frame is a keyframe, not one), once
        // its points exist for their matches to observe.
        if let Some(c) = chain {
            let t_ref = ref_frame.t_ns;
            self.record_chain(c, kf0, |t| t < t_ref);
        }
        self.final_traj
            .record_keyframe(ref_frame.t_ns, &self.map, &ref_frame.tcw, kf0);
        if let Some(c) = chain {
            let (t_ref, t_cur) = (ref_frame.t_ns, self.cur.t_ns);
            self.record_chain(c, kf0, |t| t > t_ref && t < t_cur);
        }
        let ids: Vec<u32> = self.map.points.keys().copied().collect();
        for mp in ids {
            self.map.update_normal_and_depth(mp, &self.pyramid);
            self.map.update_descriptor(mp);
        }
        self.map.update_connections(kf0);
        self.map.update_connections(kf1);
        self.ref_kf = Some(kf1);
        self.last_kf_frame = self.frame_index;
        self.velocity = None;
        self.stats.keyframes += 2;
        self.self_check.reset(metric);
        self.metric = metric;
        self.init_ref = None;
        // `new_map_continues`: the map, built in its own frame, moved into the lost one's.
        if let Some(base) = self.continuation_base.take() {
            let s = match (&self.continuation, metric) {
                (Some(c), false) => c.depth,
                _ => 1.0,
            };
            self.map.transform(s, &base.inverse());
            if let Some(k) = self.map.keyframes.get(&kf1) {
                self.cur.tcw = k.tcw;
            }
            self.stats.maps_continued += 1;
        }
        self.continuation = None;
    }

    /// The last tracked frame and its reference keyframe's median depth, for the next map
    /// to continue from (`new_map_continues`); `None` without a usable depth.
    fn where_lost(&mut self) -> Option<Continuation> {
        let k = self.ref_kf.and_then(|k| self.map.keyframes.get(&k))?;
        let depth = k.median_depth_with(&self.map, &mut self.scratch.depths)?;
        (depth.is_finite() && depth > 0.0).then(|| Continuation {
            frame: self.last.clone(),
            depth,
        })
    }

    /// Makes the current frame the initialisation reference. With rotation-only tracking,
    /// `rot` is its rotation in the chain (the chain goes on); without one, a new chain
    /// starts at this frame.
    fn set_init_reference(&mut self, rot: Option<nalgebra::UnitQuaternion<f64>>) {
        let mut f = self.init_ref.take().unwrap_or_default();
        f.clone_from(&self.cur);
        if let Some(p) = self.patch.as_mut() {
            p.keep_current_as_init_ref();
        }
        self.init_prev.clear();
        self.init_prev
            .extend(f.keypoints.iter().map(|k| Point2::new(k.x, k.y)));
        self.init_ref = Some(f);
        if !self.cfg.rotation_only_before_init {
            // Without a chain the reference is the next map's origin.
            self.continuation_base = self.measure_continuation();
            return;
        }
        match (rot, self.chain.as_mut()) {
            (Some(r), Some(c)) => {
                c.ref_rot = r;
                // The kept matches are with the old reference, which no map will hold.
                c.obs.clear();
                c.poses.iter_mut().for_each(|p| p.obs = 0..0);
            }
            _ => {
                self.break_chain();
                self.continuation_base = self.measure_continuation();
                // The chain's origin: its pose is the identity by definition.
                self.cur.tcw = Isometry3::identity();
                self.chain = Some(RotationChain {
                    ref_rot: nalgebra::UnitQuaternion::identity(),
                    poses: vec![ChainPose {
                        t_ns: self.cur.t_ns,
                        tcw: self.cur.tcw,
                        obs: 0..0,
                    }],
                    obs: Vec::new(),
                });
                self.rot_only_frame = true;
            }
        }
    }

    /// Ends the rotation chain. When it reported poses, the next chain (and the map that
    /// grows from it) is in another frame: it gets a new map id, as a new map would.
    fn break_chain(&mut self) {
        self.continuation_base = None;
        if self.chain.take().is_some_and(|c| !c.poses.is_empty()) {
            let id = self.map.id + 1;
            self.map.reset(id);
            self.stats.new_maps += 1;
        }
    }

    /// `new_map_continues`: the lost map's world→camera pose of the current frame, its
    /// rotation measured from the last tracked frame's matches (`rotation_only`), its centre
    /// held at that frame's. `None` without a continuation or when the rotation cannot be
    /// measured.
    fn measure_continuation(&mut self) -> Option<Isometry3<f64>> {
        let c = self.continuation.as_ref()?;
        let radius = self.cfg.init_search_frac * self.camera.width.max(self.camera.height) as f64;
        // Once per new map: the buffers are not worth keeping.
        let prev: Vec<Point2<f32>> = c
            .frame
            .keypoints
            .iter()
            .map(|k| Point2::new(k.x, k.y))
            .collect();
        let mut matches = Vec::new();
        search_for_init(
            &c.frame,
            &self.cur,
            &prev,
            radius,
            &mut matches,
            &mut self.scratch.idx,
        );
        let pairs: Vec<(u32, u32)> = matches
            .iter()
            .enumerate()
            .filter_map(|(i, m)| m.map(|j| (i as u32, j)))
            .collect();
        let Some(est) = super::rotation_only::estimate_rotation(
            &self.camera,
            &self.pyramid,
            &c.frame.bearings,
            &self.cur.keypoints,
            &self.cur.bearings,
            &pairs,
            // The head may have moved between the two frames (a glance that lost
            // tracking): the rotation is wanted, not a rotation-only pose, and the inlier
            // tests already refuse a view no rotation explains.
            f64::INFINITY,
            &mut self.rot_scratch,
        ) else {
            tracing::debug!(
                "{}: no rotation from the last tracked frame ({} matches): the next map starts at its own origin",
                self.name,
                pairs.len()
            );
            return None;
        };
        let centre = c.frame.tcw.inverse().translation.vector;
        let rot = est.r21 * c.frame.tcw.rotation;
        tracing::debug!(
            "{}: the next map continues the last one's frame ({} of {} matches, {:.2}° turned)",
            self.name,
            est.inliers,
            pairs.len(),
            est.r21.angle().to_degrees()
        );
        Some(Isometry3::from_parts(
            nalgebra::Translation3::from(-(rot * centre)),
            rot,
        ))
    }

    /// With a rotation chain: the current frame's rotation from the reference's matches
    /// (`rotation_only`), set as its pose (centre at the chain's origin) and kept in the
    /// chain. Returns the rotation (world→camera), `None` when it could not be estimated.
    fn track_rotation(&mut self, pairs: &[(u32, u32)]) -> Option<nalgebra::UnitQuaternion<f64>> {
        let chain = self.chain.as_mut()?;
        let reference = self.init_ref.as_ref()?;
        let est = super::rotation_only::estimate_rotation(
            &self.camera,
            &self.pyramid,
            &reference.bearings,
            &self.cur.keypoints,
            &self.cur.bearings,
            pairs,
            super::rotation_only::MAX_RMS_PX,
            &mut self.rot_scratch,
        )?;
        let rot = est.r21 * chain.ref_rot;
        self.cur.tcw = Isometry3::from_parts(nalgebra::Translation3::identity(), rot);
        let start = chain.obs.len();
        if self.cfg.final_pose_refinement_s > 0.0 {
            let ref_tcw = Isometry3::from_parts(nalgebra::Translation3::identity(), chain.ref_rot);
            keep_chain_matches(
                &mut chain.obs,
                &self.camera,
                reference,
                &ref_tcw,
                &self.cur,
                &self.cur.tcw,
                pairs,
                self.patch.as_deref_mut(),
                &mut self.stats,
            );
        }
        chain.poses.push(ChainPose {
            t_ns: self.cur.t_ns,
            tcw: self.cur.tcw,
            obs: start..chain.obs.len(),
        });
        self.rot_only_frame = true;
        Some(rot)
    }

    /// The rotation-only poses of `chain` at times `keep` admits join the final-map
    /// trajectory on the map's first keyframe `kf0` (the chain's reference), with their
    /// matches to `kf0`'s keypoints that became map points, so that
    /// `final_pose_refinement_s` re-solves them as 6-DoF poses on the map.
    fn record_chain(&mut self, chain: &RotationChain, kf0: KfId, keep: impl Fn(i64) -> bool) {
        let kf0_points = self
            .map
            .keyframes
            .get(&kf0)
            .map_or(&[][..], |k| &k.points[..]);
        for p in chain.poses.iter().filter(|p| keep(p.t_ns)) {
            let obs = chain.obs.get(p.obs.clone()).unwrap_or_default();
            let observed = obs.iter().filter_map(|o| {
                let mp = (*kf0_points.get(o.ref_idx as usize)?)?;
                Some((mp, o.kp))
            });
            self.final_traj
                .record_observed(p.t_ns, &self.map, &p.tcw, Some(kf0), observed);
        }
    }

    fn fill_output(&mut self, out: &mut TrackOutput, state: TrackingState) {
        out.state = state;
        out.map_id = self.map.id;
        out.tracked.clear();
        out.pose = None;
        out.provisional = self.state == TrackingState::Ok && self.provisional.is_some();
        out.rotation_only = None;
        if out.provisional {
            out.rotation_only = self
                .provisional_rotation
                .map(|r| Isometry3::from_parts(nalgebra::Translation3::identity(), r.inverse()));
        }
        if state == TrackingState::RotationOnly {
            // In the lost map's frame when the next map continues it.
            let tcw = match &self.continuation_base {
                Some(base) => self.cur.tcw * base,
                None => self.cur.tcw,
            };
            out.pose = Some(tcw.inverse());
        }
        if self.state == TrackingState::Ok {
            let twc = self.cur.tcw.inverse();
            out.pose = Some(twc);
            for (i, mp) in self.cur.points.iter().enumerate() {
                let Some(mp) = mp else { continue };
                if self.cur.outlier[i] {
                    continue;
                }
                if let Some(p) = self.map.points.get(mp) {
                    let kp = &self.cur.keypoints[i];
                    out.tracked.push(TrackedPoint {
                        px: Point2::new(kp.x, kp.y),
                        point: Point3::from(p.pos),
                    });
                }
            }
            let failed = self.self_check.update(self.cur.t_ns, &twc, &self.speed);
            self.stats.self_check_failures = self.self_check.failures;
            out.self_check_failed = failed;
        } else {
            out.self_check_failed = false;
        }
    }
}

/// Keeps the matches `pairs` of frame `cur` (world→camera `cur_tcw`, its rotation only: a
/// rotation-only pose, or a provisional map's pose near the reference) with the chain's
/// reference `reference` (world→camera `ref_tcw`, a rotation) in `obs`, for the final-map
/// re-solve; with `patch_refinement` each aligned on the reference's patch (the frame's own
/// keypoints, which the initialisation uses, stay the detector's). Nothing beyond
/// [`MAX_CHAIN_OBS`].
#[allow(clippy::too_many_arguments)]
pub(super) fn keep_chain_matches(
    obs: &mut Vec<ChainObs>,
    camera: &Camera,
    reference: &Frame,
    ref_tcw: &Isometry3<f64>,
    cur: &Frame,
    cur_tcw: &Isometry3<f64>,
    pairs: &[(u32, u32)],
    mut patch: Option<&mut super::patch_align::PatchImages>,
    stats: &mut BranchStats,
) {
    if obs.len() + pairs.len() > MAX_CHAIN_OBS {
        return;
    }
    let cur_rot = Isometry3::from_parts(nalgebra::Translation3::identity(), cur_tcw.rotation);
    for &(i, j) in pairs {
        let (Some(mut kp), Some(rk), Some(rb)) = (
            cur.keypoints.get(j as usize).copied(),
            reference.keypoints.get(i as usize),
            reference.bearings.get(i as usize),
        ) else {
            continue;
        };
        if let Some(p) = patch.as_deref_mut() {
            if let Some(u) = p.align_on_init_ref(camera, ref_tcw, &cur_rot, rk, rb, &kp) {
                kp.x = u.x as f32;
                kp.y = u.y as f32;
                stats.patch_refinements += 1;
            }
        }
        obs.push(ChainObs { ref_idx: i, kp });
    }
}

impl Tracker for SlamBranch {
    fn name(&self) -> &str {
        &self.name
    }

    fn track(
        &mut self,
        t_ns: i64,
        gray: &opencv::core::Mat,
        features: &Features,
        out: &mut TrackOutput,
    ) -> anyhow::Result<()> {
        if self.last_t_ns.is_some_and(|t| t_ns <= t) {
            // Repeated frame or time going backwards: skip, report no pose.
            self.stats.skipped += 1;
            out.state = self.state;
            out.pose = None;
            out.map_id = self.map.id;
            out.provisional = false;
            out.rotation_only = None;
            out.tracked.clear();
            return Ok(());
        }
        self.last_t_ns = Some(t_ns);
        self.frame_index += 1;
        self.poll_local_mapping(false);
        self.apply_marker_scale();
        self.correct_can_scale();
        self.cur.load(t_ns, features, &self.camera);
        if let Some(p) = self.patch.as_mut() {
            p.set_current(gray);
        }
        self.rot_only_frame = false;
        match self.state {
            TrackingState::NotInitialised | TrackingState::RotationOnly => {
                if self.try_initialise()? {
                    self.state = TrackingState::Ok;
                }
            }
            TrackingState::Ok => {
                if self.try_rebuild()? {
                    // The provisional map rebuilt on this frame (its second keyframe).
                } else if self.track_frame() {
                    self.after_tracking();
                    self.keep_provisional_frame();
                } else {
                    self.forget_provisional("tracking lost");
                    tracing::debug!("{} frame {}: lost", self.name, self.frame_index - 1);
                    if self.cfg.new_map_continues {
                        self.continuation = self.where_lost();
                    }
                    self.state = TrackingState::Lost;
                    self.lost_since_ns = Some(t_ns);
                    self.velocity = None;
                    self.car.clear();
                    self.centres.clear();
                    if self.map.keyframes.len() < EARLY_LOSS_KEYFRAMES
                        && self.cur.len() >= self.cfg.init_min_features
                    {
                        // Lost right after initialisation although the frame has features
                        // (ORB-SLAM3 resets such a map): the map is too young to relocalise
                        // against; start again from this frame. (A covered lens stays Lost.)
                        self.new_map();
                        self.try_initialise()?;
                    }
                }
            }
            TrackingState::Lost => {
                if self.relocalise()? {
                    self.continuation = None;
                    self.state = TrackingState::Ok;
                    self.stats.relocalisations += 1;
                    self.lost_since_ns = None;
                    self.last_reloc_frame = Some(self.frame_index);
                    self.after_tracking();
                    // The last frame was lost: no velocity from it.
                    self.velocity = None;
                } else if self
                    .lost_since_ns
                    .is_some_and(|t0| (t_ns - t0) as f64 / 1e9 > self.cfg.new_map_after_s)
                {
                    self.new_map();
                    self.try_initialise()?;
                }
            }
        }
        // Before the map exists, a frame with a rotation-only pose reports it as such.
        let reported = if self.state == TrackingState::NotInitialised && self.rot_only_frame {
            TrackingState::RotationOnly
        } else {
            self.state
        };
        match reported {
            TrackingState::Ok => self.stats.ok += 1,
            TrackingState::Lost => self.stats.lost += 1,
            TrackingState::NotInitialised => self.stats.not_initialised += 1,
            TrackingState::RotationOnly => self.stats.rotation_only += 1,
        }
        self.fill_output(out, reported);
        if self.state == TrackingState::Ok {
            self.final_traj
                .record_frame(&self.map, &self.cur, self.ref_kf);
        }
        self.observe_marker(gray);
        std::mem::swap(&mut self.cur, &mut self.last);
        // A map that fails its self-check again and again no longer follows its context
        // (the wrong one, or a unit collapsed): the next frame starts a new one.
        let n = self.cfg.self_check.new_map_after_failures;
        if n > 0 && self.self_check.consecutive_failures >= n {
            tracing::debug!(
                "{} frame {}: self-check failed {n} times in a row, new map",
                self.name,
                self.frame_index
            );
            self.stats.self_check_new_maps += 1;
            self.new_map();
        }
        Ok(())
    }

    fn observe_speed(&mut self, t_ns: i64, speed_mps: f64) {
        self.speed.push(t_ns, speed_mps);
    }

    fn observe_cabin_pose(&mut self, t_ns: i64, map_id: u32, pose: &crate::geometry::Pose) {
        self.cabin.push(t_ns, map_id, pose.rotation.inverse());
    }

    fn final_trajectory(&mut self) -> Option<crate::geometry::Trajectory> {
        // The last background bundle adjustment belongs to the final map.
        self.poll_local_mapping(true);
        self.final_traj.resolve(&self.map);
        Some(self.final_traj.trajectory())
    }
}
