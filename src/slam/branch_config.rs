//! A branch's settings (config `[slam.intra]` / `[slam.extra]`), its metric-scale options
//! and its counters.

use super::local_mapping::triangulation::{MAX_PARALLAX_COS, MIN_BASELINE_RATIO};
use super::mapping_thread::LocalMappingMode;
use super::self_check::SelfCheckConfig;
use crate::context_kind::Context;
use serde::{Deserialize, Serialize};

/// Default relative σ of a CAN distance factor. Measured on the 24 480² drives (seeds 1–8,
/// session 19, with `can_tracking_prior`), world ATE mean / median / worst, drives ≤ 0.5 %:
/// 0.05 gave 0.19 / 0.17 / 0.43 %, 24; 0.02 0.15 / 0.14 / 0.28 %, 24; 0.01 with an absolute
/// σ of 0.02 m 0.14 / 0.13 / 0.26 %, 24. Without the tracking factor 0.02 alone gave 0.25 /
/// 0.19 / 1.01 %, 22. 0.02 keeps room for a real CAN's error (tyre radius, sample-and-hold
/// latency under acceleration) that the synthetic CAN does not have.
pub const CAN_DISTANCE_REL_SIGMA: f64 = 0.02;

/// How a branch gets a metric scale (off by default: the map unit is the median scene depth
/// at initialisation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MetricScale {
    /// Monocular scale: median depth 1 at initialisation.
    #[default]
    None,
    /// World branch: the initial baseline is set to the distance integrated from CAN speed
    /// ([`SlamBranch::observe_speed`]) between the two initial frames.
    CanSpeed,
    /// Cabin branch (any branch that sees a fixed marker): once enough frames show the known
    /// ArUco marker (`aruco_dictionary`, `aruco_id`, `aruco_side_m`), the map is rescaled to
    /// metres by the marker's PnP positions against the map's camera baselines
    /// (`marker_scale`). Until then the map is in median-depth units.
    Aruco,
}

/// Settings of one branch (config `[slam.intra]` / `[slam.extra]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BranchConfig {
    /// Feature budget the runtime should ask the extractor for (ORB-SLAM: 1000–2000).
    pub features: usize,
    /// ORB pyramid scale factor (the extractor's: the runtime sets it from `[features]`
    /// and refuses it in `[slam.*]`).
    pub scale_factor: f64,
    /// ORB pyramid levels (the extractor's for this context: the runtime sets it from
    /// `[features] intra_levels` / `extra_levels` and refuses it in `[slam.*]`).
    pub levels: usize,
    /// Least features in a frame to attempt initialisation.
    pub init_min_features: usize,
    /// Least matches with the initial reference frame; fewer → the reference is replaced.
    pub init_min_matches: usize,
    /// Initialisation search window, as a fraction of the larger image side.
    pub init_search_frac: f64,
    /// Least parallax for initialisation, degrees (ORB-SLAM: 1.0).
    pub init_min_parallax_deg: f64,
    /// Least parallax of a provisional first map, degrees; 0 = off (ORB-SLAM has none; the
    /// cabin: see `for_context`). A reconstruction between this and `init_min_parallax_deg`
    /// starts the map at once, and the branch keeps matching the same reference: once a
    /// frame reaches `init_min_parallax_deg` with it (within
    /// [`PROVISIONAL_WINDOW_S`](crate::slam::provisional::PROVISIONAL_WINDOW_S)), the map
    /// is rebuilt from that pair in the same frame and the provisional map's frames are
    /// re-solved on it; otherwise it is dropped and a new map started (`slam::provisional`).
    pub init_provisional_parallax_deg: f64,
    /// Least triangulated points for initialisation (ORB-SLAM: 50).
    pub init_min_points: usize,
    /// Check the other two-view model (homography / essential) when the one chosen by
    /// `R_H` is rejected (ORB-SLAM: no; the cabin: yes, see `InitConfig::try_other_model`;
    /// the world: no, see `for_context`).
    pub init_try_other_model: bool,
    /// Initialisation: a second homography decomposition with more than this fraction of
    /// the best one's good points makes it ambiguous (ORB-SLAM `ReconstructH`: 0.75; by
    /// default 0.7, as for the essential matrix; the cabin: 0.75, see `for_context`).
    pub init_h_ambiguity_ratio: f64,
    /// Initialisation: the camera's direction of motion between the two frames may be at most
    /// this far (degrees) from its optical axis, forward or backward; a reconstruction beyond
    /// it is rejected and the next frame tried. 0 = off (ORB-SLAM has none; the world: 45°,
    /// see `for_context`; off in whole-frame mode, the plain monocular baseline).
    pub init_max_heading_deg: f64,
    /// Initialisation: estimate the essential matrix with OpenCV's USAC (LO-RANSAC) as well
    /// as with plain RANSAC and keep the solution with the better χ² score (ORB-SLAM: RANSAC
    /// only; the world: on, see `for_context`; the cabin: off).
    pub init_lo_ransac: bool,
    /// σ (degrees) of the cabin rotation factors in the local BA: consecutive keyframes'
    /// relative rotation held to the cabin branch's over the same interval, under a Huber
    /// kernel (`cabin_rotation_prior`). 0 = off (ORB-SLAM has none; the world: 0.2°, see
    /// `for_context`; the cabin branch receives no such rotations).
    pub cabin_rotation_prior_deg: f64,
    /// σ (degrees per frame at 30 FPS) of the cabin rotation factor in pose-only tracking:
    /// the frame's rotation predicted from the cabin branch's rotation of the same frame and
    /// the car's orientation at the last frames, also used as the motion model's rotation
    /// (`cabin_tracking_prior`). 0 = off (ORB-SLAM has none; the world: see `for_context`;
    /// the cabin branch receives no such rotations).
    pub cabin_tracking_prior_deg: f64,
    /// Relative σ of the steady-speed factor in pose-only tracking while the map has no
    /// metric scale: the camera centre's step along the motion model's direction is the
    /// speed of the last frames times the time since the last one (`speed_prior`). 0 = off
    /// (ORB-SLAM has none; the world: see `for_context`; a head keeps no steady speed, so
    /// the cabin keeps it off). A metric map from CAN has the CAN step factor instead.
    pub speed_tracking_prior_rel: f64,
    /// Relative σ of the steady-speed distance factors in the local BA while the map has no
    /// metric scale: consecutive keyframes are as far apart as the car's steady speed
    /// (measured from the tracked frames, only where it held steady) says (`speed_prior`,
    /// `distance_prior`). 0 = off (ORB-SLAM has none; the world: see `for_context`).
    pub speed_distance_prior_rel: f64,
    /// Before the map exists, track the camera's rotation from the initialisation's
    /// reference frame and report it (state `RotationOnly`, centre held at the reference's;
    /// `rotation_only`). Off by default (ORB-SLAM has none); on for the cabin (see
    /// `for_context`).
    pub rotation_only_before_init: bool,
    /// Pose inliers needed to stay Ok (ORB-SLAM: 30; the world branch: 20, see `for_context`).
    pub min_inliers: usize,
    /// Pose inliers needed just after relocalisation (ORB-SLAM: 50).
    pub min_inliers_after_reloc: usize,
    /// Least frames between keyframes (sync local mapping: stands in for "mapping idle").
    pub keyframe_min_frames: u32,
    /// Most frames between keyframes (ORB-SLAM: the frame rate).
    pub keyframe_max_frames: u32,
    /// Insert a keyframe when tracked points fall under this fraction of the reference
    /// keyframe's (ORB-SLAM monocular: 0.9).
    pub keyframe_ratio: f64,
    /// Window factor of the local-map projection search when tracking (ORB-SLAM: 1, i.e.
    /// 2.5–4 px × the level's scale).
    pub local_search_factor: f64,
    /// Covisible keyframes free in the local BA (ORB-SLAM3 frees every covisible one). The
    /// world branch was measured with 20 (session 13, with point fusion, 15 480² drives,
    /// `can_speed`): ATE mean 0.72 → 0.44 %, worst 3.75 → 1.00 % (the seed-5 garage's
    /// 0.13°/frame rotation drift gone), but ≤ 0.5 % on 12 → 10 drives, 15 lost the seed-4
    /// highway's map and 40 broke four urban drives (3.9–19.3 %); each BA took about twice
    /// as long, and real-time runs of the 480² demo drive on 2 cores dropped 6–24 frames
    /// in 3 of 5 runs (with 10: none in 5; without fusion: 3 frames in 1 of 2). Kept at 10.
    pub local_window: usize,
    /// Covisible keyframes used to triangulate new points.
    pub triangulation_neighbours: usize,
    /// Least baseline between a new keyframe and a neighbour, as a fraction of the
    /// neighbour's median depth, to triangulate with it (ORB-SLAM monocular: 0.01). Measured
    /// on the 480² drives (cabin marker error at 1408 px, urban / highway / garage, 0.89 /
    /// 1.22 / 2.17 px with the defaults): 0.004 gave 2.53 / 0.85 / 1.87 px, 0.003 with a
    /// 0.5° parallax 1.94 / 1.96 / 3.35 px — no setting better on all three.
    pub triangulation_min_baseline_ratio: f64,
    /// Least angle between the two rays of a new point, degrees (ORB-SLAM: 1.15°, a cosine
    /// of 0.9998). 2.0° gave 2.37 / 1.38 / 1.59 px on the drives above.
    pub triangulation_min_parallax_deg: f64,
    /// Fuse a new keyframe's points with its covisible keyframes' (ORB-SLAM's
    /// `SearchInNeighbors`). Off in [`BranchConfig::default`]; on for the world branch
    /// ([`BranchConfig::for_context`], where it is measured), off for the cabin (neutral
    /// there, and it moves the keyframe's triangulation onto the tracking thread).
    pub fuse_points: bool,
    /// Cull redundant keyframes (ORB-SLAM: 90 % of their points seen by three others).
    pub cull_keyframes: bool,
    /// Least baseline between a new keyframe and its reference keyframe, as a fraction of
    /// the reference's median depth, while tracking holds at least half the reference's
    /// points; 0 = off (ORB-SLAM has none; the cabin: 0.01, see `for_context`).
    pub keyframe_min_baseline_ratio: f64,
    /// Where local mapping runs: `sync` (in `track`), `deterministic` (background thread,
    /// applied `local_mapping_lag_frames` later; lock-step) or `when_ready` (background,
    /// applied when done; real time). See `mapping_thread`.
    pub local_mapping: LocalMappingMode,
    /// `deterministic` mode: the local BA of a keyframe inserted at frame k is applied before
    /// frame k + this is tracked (≥ 1).
    pub local_mapping_lag_frames: u32,
    /// Most recent keyframes searched when relocalising.
    pub reloc_keyframes: usize,
    /// Seconds lost before a new map is started (ORB-SLAM3's Atlas).
    pub new_map_after_s: f64,
    /// A map started after tracking was lost continues the last map's frame instead of
    /// starting at its own origin: its first frame is placed at the last tracked frame's
    /// centre, turned by the rotation measured between the two frames (`rotation_only`),
    /// and its unit is set so that its first keyframe's median depth is the last reference
    /// keyframe's (unless the new map is metric). Poses and overlay anchors then go on in
    /// one frame across the new map, to the accuracy of that bridge; when the rotation cannot
    /// be measured (the view changed too much), the new map starts at its own origin, as
    /// ORB-SLAM3's Atlas does. Off in [`BranchConfig::default`]; see `for_context`.
    pub new_map_continues: bool,
    /// Metric scale option.
    pub metric_scale: MetricScale,
    /// `metric_scale = "can_speed"`: also hold the scale in every local BA by distance
    /// factors between consecutive keyframes, their distance integrated from CAN speed
    /// (`distance_prior`). On by default (acts only with `can_speed`): measured on the
    /// synthetic drives, `can_speed` alone sets the initial scale but drifts 2–10× (urban
    /// extra ATE 1.56 %), with both options 0.41 %.
    pub can_distance_prior: bool,
    /// `metric_scale = "can_speed"`: every few frames, rescale the map about the camera so
    /// that its recent keyframe distances match CAN's (`can_scale`). On by default (acts
    /// only with `can_speed`).
    pub can_scale_correction: bool,
    /// `metric_scale = "can_speed"`: also hold each tracked frame's step from the last frame,
    /// along the motion model's direction, to the CAN distance in its pose-only optimisation
    /// (`distance_prior::CentrePrior`, the same σ as the BA's factors), as the BA holds its
    /// keyframes'. On by default (acts only with `can_speed`). Measured on the 24 480²
    /// drives (seeds 1–8, session 19), world ATE mean / median / worst, drives ≤ 0.5 %:
    /// without it 0.23 / 0.18 / 0.83 %, 22 (the seed-8 highway's map 4–11 % short at five
    /// CAN checks in a row during a glance; with σ 0.02 its steps fell to 40–60 % of the
    /// car's for ten frames while a bus passing on the left hid the near side of the road);
    /// with it 0.19 / 0.17 / 0.43 %, 24 (with σ 0.02: 0.15 / 0.14 / 0.28 %).
    /// A distance-only form (`‖C − c₀‖ = d`) drove the seed-8 highway in reverse (1.7 %).
    pub can_tracking_prior: bool,
    /// Relative σ of a CAN distance factor (BA and tracking). [`CAN_DISTANCE_REL_SIGMA`].
    pub can_distance_rel_sigma: f64,
    /// Absolute σ of a CAN distance factor, metres.
    pub can_distance_abs_sigma_m: f64,
    /// `metric_scale = "aruco"`: OpenCV predefined dictionary of the marker.
    pub aruco_dictionary: String,
    /// `metric_scale = "aruco"`: id of the marker (absent: the lowest id seen in a frame).
    pub aruco_id: Option<i32>,
    /// `metric_scale = "aruco"`: edge of the marker's black square, metres (required).
    pub aruco_side_m: f64,
    /// Seconds after which a tracked frame's pose on the final map (`intra.tum` /
    /// `extra.tum`) is re-solved against the current positions of the map points it tracked,
    /// instead of only following its reference keyframe (`final_trajectory`; also when its
    /// map is resolved earlier: a new map, a CAN scale correction, the end of the run). 0 =
    /// off, ORB-SLAM3's keyframe-relative poses. The online poses (what the overlays were
    /// drawn with) are unchanged. Memory: 16 bytes per inlier of every frame within the
    /// delay (3 s at 30 FPS and 300 inliers: 0.4 MB); about 0.1 ms a frame. Off in
    /// [`BranchConfig::default`]; the cabin's 3 s is measured in `for_context`.
    pub final_pose_refinement_s: f64,
    /// Before the last pose-only optimisation of a tracked frame, each match is moved to
    /// where the patch around its map point's observation in the reference keyframe fits
    /// the frame best (`patch_align`: an affine-warped 9 × 9 patch, Lucas–Kanade on a
    /// shift and a brightness offset); a frame that becomes a keyframe keeps the aligned
    /// positions. Keeps one grey image per keyframe of the current map. Off in
    /// [`BranchConfig::default`]; the cabin's default is measured in `for_context`.
    pub patch_refinement: bool,
    /// Self-check (item 8).
    pub self_check: SelfCheckConfig,
}

impl Default for BranchConfig {
    fn default() -> Self {
        BranchConfig {
            features: 1000,
            scale_factor: 1.2,
            levels: 8,
            init_min_features: 100,
            init_min_matches: 100,
            init_search_frac: 0.1,
            init_min_parallax_deg: 1.0,
            init_provisional_parallax_deg: 0.0,
            init_min_points: 50,
            init_try_other_model: false,
            init_h_ambiguity_ratio: 0.7,
            init_max_heading_deg: 0.0,
            init_lo_ransac: false,
            cabin_rotation_prior_deg: 0.0,
            cabin_tracking_prior_deg: 0.0,
            speed_tracking_prior_rel: 0.0,
            speed_distance_prior_rel: 0.0,
            rotation_only_before_init: false,
            min_inliers: 30,
            min_inliers_after_reloc: 50,
            keyframe_min_frames: 2,
            keyframe_max_frames: 30,
            keyframe_ratio: 0.9,
            local_search_factor: 1.0,
            local_window: 10,
            triangulation_neighbours: 10,
            triangulation_min_baseline_ratio: MIN_BASELINE_RATIO,
            triangulation_min_parallax_deg: MAX_PARALLAX_COS.acos().to_degrees(),
            fuse_points: false,
            cull_keyframes: true,
            keyframe_min_baseline_ratio: 0.0,
            local_mapping: LocalMappingMode::Sync,
            local_mapping_lag_frames: 1,
            reloc_keyframes: 20,
            new_map_after_s: 3.0,
            new_map_continues: false,
            metric_scale: MetricScale::None,
            can_distance_prior: true,
            can_scale_correction: true,
            can_tracking_prior: true,
            can_distance_rel_sigma: CAN_DISTANCE_REL_SIGMA,
            can_distance_abs_sigma_m: 0.05,
            aruco_dictionary: "DICT_4X4_50".to_string(),
            aruco_id: None,
            aruco_side_m: 0.0,
            final_pose_refinement_s: 0.0,
            patch_refinement: false,
            self_check: SelfCheckConfig::default(),
        }
    }
}

impl BranchConfig {
    /// The defaults for a context. Both branches accept a lower initial parallax than
    /// ORB-SLAM's 1° (the cabin 0.5°, the world 0.75°) and the cabin, when the model chosen
    /// by `R_H` is rejected, also checks the other one:
    /// - the cabin: a head translates by centimetres in front of a cabin ≈ 1 m away, so 1°
    ///   takes seconds to build up, and the homography's two-fold decomposition is ambiguous
    ///   on the near-planar dashboard seen under mostly rotation (the essential matrix
    ///   resolves it);
    /// - the world: on the highway (forward motion, far scenery, the road plane filling the
    ///   lower image) the homography wins `R_H` but its decomposition is ambiguous, while the
    ///   essential matrix reaches only 0.5–0.8° before the reference frame's matches run out
    ///   (measured on `synth --preset highway`: with ORB-SLAM's rules the world branch
    ///   initialised at frame 8 on a poor homography and was lost at frame 39); below 0.75°
    ///   its first reconstruction can be ill-conditioned (see `EXTRA_INIT_PARALLAX_DEG`).
    pub fn for_context(context: Context) -> Self {
        /// Initial parallax of the cabin branch, degrees (the world's: below). Session 27,
        /// seeds 1–5 at 480², default config (the cabin's 6-DoF map started after frame 15
        /// on 5 of the 15 drives, frames 17–25): the head moves 3–6 mm in the first 25
        /// frames of the slowest drives (seed 5). On the seed-5 highway the ground truth's
        /// 88th-percentile parallax over the cabin's pixels is 0.33° at frame 15 and 0.55°
        /// at frame 24, against the detector's noise of 0.12° (RMS epipolar residual,
        /// 0.5 px). With 0.35° the map started within 15 frames on 15 of 15, but the cabin
        /// marker error went 0.37 → 2.02 px mean, worst 12.8 px: the seed-1 urban and
        /// seed-3 highway maps started on noise (2.3 and 1.9 mm of head motion, initial
        /// motions 106° and 146° off the true ones) and were lost and restarted. With the
        /// matches aligned on the reference's patch (residual 0.03–0.08°) and the relative
        /// pose refined by least squares on every inlier (Sampson distance: RANSAC's
        /// minimal sample leaves a small translation's direction to the noise), the
        /// motions came within a few degrees of the truth, yet 0.35° still gave 1.25 px
        /// mean (11 of 15 within 15 frames). At 0.5°, the refined pose alone started later
        /// (6 of 15: the noise no longer inflates the parallax measured; 0.52 px mean), the
        /// aligned matches alone 11 of 15, 0.38 px mean, 12 of 15 ≤ 0.5 px (was 15). A map
        /// started on little parallax stays worse for the whole drive; the cabin's
        /// rotation-only poses cover the frames before it.
        const INIT_PARALLAX_DEG: f64 = 0.5;
        /// World branch: seconds lost before a new map. Driving forward rarely returns to a
        /// mapped place, so relocalisation seldom succeeds (highway, runtime features: lost
        /// at frame 47, new map only at 140 with 3 s; 96 % coverage with 0.3 s).
        const EXTRA_NEW_MAP_AFTER_S: f64 = 0.3;
        /// World branch: local-map inliers to stay Ok. The world mask is the window, a part
        /// of the image, and far scenery; ORB-SLAM's 30 is for whole frames. With 30 the
        /// highway world map fell to 25 inliers when a gantry passed overhead (frames
        /// 40–47) and was lost and restarted four times (5 maps, 91 % coverage); with 20 it
        /// kept one map (99 %). With point fusion (`EXTRA_FUSE_POINTS`) a duplicated point
        /// no longer counts twice: on the seed-1 480² highway the gantry at frames 175–185
        /// took the inliers to 17 and a new map started (ATE 29 % with `can_speed`); with 15
        /// it keeps one map (0.32 %). Urban and garage never come near it.
        const EXTRA_MIN_INLIERS: usize = 15;
        /// World branch: ORB-SLAM's map-point fusion after each keyframe's triangulation.
        /// Without it the same scene point lives on as several map points, each seen by a few
        /// keyframes: consecutive keyframes share few points, the local BA's free window
        /// floats against its fixed keyframes and the scale and heading drift (seed-4 480²
        /// highway: the world's rotation 58° off over frames 180–240 while tracking held
        /// 50–150 inliers). Measured on the 15 480² drives (`scripts/slam-seeds`, three
        /// presets × seeds 1–5) with `EXTRA_MIN_INLIERS` 15: with `can_speed`, ATE mean
        /// 1.60 → 0.72 %, median 0.42 → 0.29 %, worst 10.06 → 3.75 %, ≤ 0.5 % on 10 → 12
        /// drives, coverage ≥ 0.95 on 14 → 15; without scale, ATE mean 4.43 → 2.89 %,
        /// median 1.26 → 0.86 %, ≤ 0.5 % on 0 → 4, but the online frame-to-frame rotation
        /// error mean / worst 0.22 / 0.77 → 0.30 / 1.77° (the seed-3 highway, whose map now
        /// starts at frame 21 instead of 11, coverage 0.967 → 0.903). The cabin is neutral with it (marker error mean 1.55 → 1.61 px,
        /// median 1.14 → 1.00 px; rotation 0.25 → 0.26°) and keeps it off.
        const EXTRA_FUSE_POINTS: bool = true;
        /// World branch: only the model R_H picks is tried at initialisation. Falling back
        /// to the essential matrix when the homography preferred by R_H is ambiguous took
        /// an ill-conditioned reconstruction on the garage (R_H 0.48, parallax 1.2°): its
        /// heading was 27° off, the rotation then drifted 0.3°/frame to 25° and the
        /// Sim(3)-aligned ATE was 6.4 % (CAN: 4.0 %); without it 0.5 % (CAN: 0.4 %), urban
        /// and highway still initialise within 2 frames.
        const EXTRA_TRY_OTHER_MODEL: bool = false;
        /// World branch: initial parallax, degrees. At 0.5° the 1408² highway's world map
        /// started at frame 1, on a 1 m baseline to scenery ~50 m away: the translation
        /// direction of its first 45 frames was 30–55° off and the rotation drifted 29° in
        /// 1.4 s (Sim(3) ATE 2.4 %, rotation 8.8°; with CAN 0.15 %, 0.36°). At 0.75° it starts
        /// at frame 2: 0.83 %, 0.20° (CAN: 0.10 %, 0.23°). The other five synthetic drives
        /// (urban, garage at 1408²; all three at 480²) start at the same frame as with 0.5°
        /// and give the same trajectories. 1.0° also started the 480² drives one frame later
        /// and lost the 480² highway's map once with CAN (26 % ATE).
        const EXTRA_INIT_PARALLAX_DEG: f64 = 0.75;
        /// World branch: the largest angle between the initial motion and the optical axis.
        /// A car drives along its axis and its driver looks where it goes: on the 15 synthetic
        /// 480² drives the true direction of motion stays within 24° of the camera's axis. The
        /// world branch's two-view reconstruction on far scenery in the windows can instead
        /// trade a yaw for a sideways translation (the bas-relief ambiguity): five of its 17
        /// initialisations on those drives moved the camera 63–87° off its axis (the true
        /// motion 4–21° off), with one clear decomposition and enough parallax, and the map
        /// carried the error (ATE 2.4–10.8 % with `can_speed`, rotation 1.3–7.9°); the
        /// twelve others were 7–26° off. With the check, the 15 drives' world ATE (can) is
        /// 1.60 % mean instead of 2.30 %, ≤ 0.5 % on 10 instead of 8 (seed 2 highway 4.55 →
        /// 0.42 %, seed 3 urban 4.41 → 0.34 %, seed 5 highway 4.68 → 0.66 %; seed 4 highway
        /// 2.41 → 4.80 %: a good start, then a drift at frames 180–240). A driver who looks
        /// aside at the moment only delays the initialisation until they look ahead again.
        const EXTRA_INIT_MAX_HEADING_DEG: f64 = 45.0;
        /// World branch: LO-RANSAC beside RANSAC for the initial essential matrix
        /// (`init_lo_ransac`). Through the windscreen, plain RANSAC still stopped on the
        /// bas-relief's wrong motion within the heading check: on the seed-7 garage its
        /// motion was 44.6° off the optical axis (the truth 7°, 1.7° of false yaw), scoring
        /// 3888 where the true motion scores 4213; the map grew from that distorted start
        /// (points beyond 15 m at a third of their depth relative to those at 5 m, its scale
        /// shrinking 0.4 % a frame under CAN's corrections) and its ATE was 3.76 %. USAC
        /// (score 4089) found 7.3°: ATE 0.13 %. On 24 480² drives (seeds 1–8, `can_speed`):
        /// ATE mean 0.47 → 0.27 %, median 0.22 → 0.18 %, worst 3.76 → 0.96 %, ≤ 0.5 % on
        /// 20 → 22; marker error mean 5.84 → 4.98 px, worst 29.5 → 20.1 px (seed-8 garage
        /// 1.36 → 0.14 %, seed-1 highway 0.61 → 0.20 %). Worse: the seed-6 highway, 0.22 →
        /// 0.96 % and 2.8 → 20.1 px: RANSAC's wrong motion (28° off, the truth 6°) had
        /// parallax enough at frame 5, the true one only at frame 9, from a weaker start
        /// (0.82°, 139 points). Without scale (seeds 1–5): ATE mean 1.37 → 1.21 %, median
        /// 0.63 → 0.41 %, ≤ 0.5 % on 6 → 8, self-check failures on 3 → 2 drives. The cabin
        /// keeps RANSAC only: with both, its 6-DoF map started after frame 15 on 8 of the 24
        /// drives instead of 1 (rotation mean 0.13 → 0.19°).
        const EXTRA_INIT_LO_RANSAC: bool = true;
        /// World branch: the cabin rotation factors' σ, degrees per keyframe pair
        /// (`cabin_rotation_prior_deg`; the Huber kernel gives way beyond 2.45 σ = 0.49° per
        /// pair, a turn of 7°/s with a keyframe every 2 frames at 30 FPS). With LO-RANSAC the seed-6
        /// highway's young map slid along the bas-relief ambiguity (its yaw 18° off by frame
        /// 37, ATE 0.96 %, marker error 20.1 px); with the factors 0.39 %, 3.57 px. On 24 480²
        /// drives (seeds 1–8, `can_speed`): ATE mean 0.27 → 0.23 %, median 0.18 → 0.19 %,
        /// worst 0.96 → 0.60 %, ≤ 0.5 % on 22 → 22 (the seed-7 highway 0.49 → 0.56 %);
        /// marker error mean 4.98 → 4.21 px, median 3.56 → 3.18 px, worst 20.1 → 11.0 px;
        /// online frame-to-frame rotation error mean 0.16 → 0.14°, worst 0.34 → 0.26°.
        /// Worse by more than 0.05 %: seed-4 urban 0.11 → 0.16 %, seed-8 urban 0.17 →
        /// 0.25 %, seed-7 highway. Without scale (seeds 1–5) it is mixed: ATE mean 1.21 →
        /// 1.17 %, worst 5.12 → 3.56 % (the seed-1, -2 and -4 highways 2.3 / 3.5 / 5.1 → 1.7
        /// / 2.7 / 3.5 %), but median 0.41 → 0.49 % and worse on 9 of 15 (urban and garage
        /// drives by 0.05–0.4 %; ≤ 0.5 % on 8 → 8); self-check failures on two drives either
        /// way (the seed-2 highway's gone, the seed-5 highway's back). Other σ on the 24
        /// drives (`can_speed`): 0.1° ATE mean 0.25 %, worst 1.08 %, ≤ 0.5 % on 23; 0.4° mean
        /// 1.42 %, worst 29.0 % (the seed-8 highway both times: 0.60 % at 0.2°). Session 18:
        /// the cabin's rotation-only poses before its map count too; on the 24 drives (cabin
        /// unchanged, 8 levels) ATE mean 0.23 → 0.22 %, worst 0.60 → 0.50 %, ≤ 0.5 % on 22
        /// → 23, marker error mean 4.21 → 4.13 px.
        const EXTRA_CABIN_ROTATION_PRIOR_DEG: f64 = 0.2;
        /// World branch: the least angle between the two rays of a new point, degrees
        /// (`triangulation_min_parallax_deg`; ORB-SLAM's 1.15° before session 22). Scenery
        /// tens of metres away seen from keyframes a few metres apart gives 1° only for the
        /// points whose noisy depth came out short, so the limit kept those and dropped the
        /// rest: the map's unit shrank (the 480² highways without scale: keyframe steps 0.5–0.6
        /// of the first unit within 10 s). Measured in session 22 (world ATE mean / median /
        /// worst, drives ≤ 0.5 %; online frame-to-frame rotation error mean; the cabin is
        /// unchanged in every row):
        ///
        /// | limit | 24 drives, seeds 1–8, `can_speed` | 15 drives, seeds 1–5, no scale |
        /// |---|---|---|
        /// | 1.15° | 0.18 / 0.16 / 0.39 %, 24; 0.14°; marker 4.08 px | 1.03 / 0.55 / 2.93 %, 7 |
        /// | 0.7° | 0.14 / 0.13 / 0.24 %, 24; 0.11°; 4.07 px | 1.05 / 0.43 / 2.99 %, 9 |
        /// | 0.5° | 0.14 / 0.13 / 0.48 %, 24; 0.10°; 4.43 px | 0.89 / 0.35 / 2.65 %, 10 |
        /// | 0.3° | 0.13 / 0.13 / 0.28 %, 24; 0.09°; 4.05 px | 0.76 / 0.39 / 2.19 %, 10 |
        /// | 0.2° | 0.15 / 0.13 / 0.58 %, 23; 0.09°; 5.03 px | 0.67 / 0.27 / 2.37 %, 10 |
        ///
        /// The seed-5 highway is not monotone in the limit: with CAN 0.11 % at 1.15°, 0.11 % at
        /// 0.7°, 0.48 % (12.5 px) at 0.5°, 0.08 % at 0.3°, 0.58 % (27 px) at 0.2°; without
        /// scale its marker error reaches 34 px at 0.2°. 0.3° is near the edge of what these
        /// drives allow; 0.7° is the cheaper, more conservative setting. The
        /// highways without scale still shrink (0.95–2.2 % ATE), less than before. Cost: more
        /// world points. Lock-step on the 480² seed-1 urban drive (local BA waited for), the
        /// world stage's mean went 22 → 34–37 ms a frame (0.7°: 27 ms, 0.5°: 34 ms) and the
        /// run 33 → 22–24 FPS; in real time on the 1408² urban drive (`configs/bench.toml`,
        /// preloaded, BA in the background) 29.7 → 29.8 FPS, 0 dropped either way, the world
        /// stage 6.6 → 7.1 ms mean, latency p99 74.6 → 65.3 ms (one run each); allocations
        /// 84.1 → 98.5 a frame (`tests/hil_alloc.rs`, 240²).
        const EXTRA_TRIANGULATION_MIN_PARALLAX_DEG: f64 = 0.3;
        /// Cabin branch: the homography's ambiguity ratio, ORB-SLAM's `ReconstructH` 0.75
        /// (the world keeps 0.7). With 0.7 the 1408² highway's cabin map started only at
        /// frame 17 (goal ≤ 15; coverage 0.947): from frame ~8 the homography had the
        /// parallax, but its second decomposition kept 0.72–0.9 of the best one's good
        /// points. With 0.75 it starts at frame 11 (ratio 0.715; coverage 0.967; rotation
        /// 0.07 → 0.08°, marker error 0.95 → 1.18 px), the 1408² urban's at frame 9 instead
        /// of 12 (marker error 1.83 → 0.74 px, rotation 0.18 → 0.13°); the 1408² garage and
        /// the three 480² drives are unchanged. Against the ground truth on the highway, the
        /// best decomposition was the closer one in 4 of 5 ambiguous frames; the essential
        /// matrix's rotation was 0.2–0.5° off, so it cannot break the tie. The world branch
        /// keeps 0.7: with 0.75 the synthetic street of `slam::tests::synthetic` started at
        /// frame 1 on an ambiguous homography (ATE 1.7 % of path, rotation 1.8°).
        const INTRA_H_AMBIGUITY_RATIO: f64 = 0.75;
        /// Cabin branch: a keyframe needs a baseline of 1 % of its reference keyframe's
        /// median depth (the triangulation limit) unless tracking holds fewer than half the
        /// reference's points. A head held still in front of the cabin otherwise makes a
        /// keyframe every other frame by ORB-SLAM's rules (tracked points below 90 % of the
        /// reference's), none of which can triangulate, each bundle-adjusted over a near-zero
        /// baseline and culled; the pose zig-zagged ±0.2° frame to frame (480² urban, seed
        /// 2: 116 map points, none added in 300 frames, rotation 0.89° RMS). Measured on 15
        /// 480² drives (three presets × `synth --seed` 1–5), cabin marker error at 1408 px:
        /// mean 2.86 → 1.61 px, worst 11.95 → 4.66 px, better on 11 of 15; rotation
        /// (rotation-aligned) mean 0.38 → 0.25°, worst 1.87 → 0.85°; on the three 1408²
        /// seed-1 drives 0.74 / 1.18 / 2.28 → 0.68 / 0.53 / 0.94 px, the garage's rotation
        /// 0.74 → 0.09°. The world branch keeps ORB-SLAM's rule: on six 480² drives the
        /// same setting was mixed (highway seed 1 ATE 9.1 → 5.4 %, seed 2's marker error
        /// 97 → 407 px).
        const INTRA_KEYFRAME_MIN_BASELINE_RATIO: f64 = MIN_BASELINE_RATIO;
        /// Cabin branch: rotation-only poses before the map. A head turning about its neck
        /// gives the two-view initialisation no parallax for up to 23 frames (4 of the 15
        /// 480² drives initialised after frame 15; coverage 0.927–0.987, 4 below 0.95), but
        /// its rotation is measurable from the first frame. With rotation-only tracking
        /// (`slam::rotation_only`) the 15 drives have a cabin pose on 0.970–1.000 of their
        /// frames (0–9 frames without one; the 6-DoF map still starts at frames 5–23), the
        /// rotation-only poses 0.03–0.17° mean (0.33° worst) from the ground truth; the
        /// cabin's rotation error after alignment is unchanged (mean 0.25°), its marker
        /// error 1.61 → 1.55 px mean, and the world branch identical. The world keeps ORB-SLAM's
        /// behaviour (not measured with the option): a car's first motion is a translation,
        /// which the rotation-only model rejects by its reprojection check.
        const INTRA_ROTATION_ONLY_BEFORE_INIT: bool = true;
        /// Cabin branch: each frame's final-map pose re-solved against its points 10 s after
        /// it was tracked (`final_pose_refinement_s`; 3 s until session 21, measured below). The cabin's first 1–3 s are tracked
        /// against a young map (two keyframes until the head has moved 1 % of the cabin's
        /// depth): against the mature map's frames, their marker error at 1408 px was 2–4 px
        /// where later frames had 0.3–1 px (seed-1 urban: frames 6–42 0.3–0.76° off in
        /// rotation), and a keyframe-relative pose keeps that error. Measured on the 15 480²
        /// drives (`scripts/slam-seeds`, `can_speed`): cabin rotation mean 0.19 → 0.09°,
        /// worst 0.56 → 0.15° (≤ 0.3° on 14 → 15), marker error mean 1.43 → 0.99 px, median
        /// 1.23 → 0.81 px, worst 3.73 → 2.23 px (better on 11 of 15; worse on seed-2 urban
        /// 0.52 → 0.68 px, seed-2 garage 0.68 → 0.76 px, seed-4 garage 1.06 → 1.08 px,
        /// seed-5 garage 1.68 → 2.02 px); re-solving only at the end of these 10 s drives
        /// gave the same rotation and a mean marker error of 0.99 px too. The world keeps it off: neutral there (with `can_speed` ATE
        /// unchanged, marker error 3.90 → 3.87 px; without scale ATE mean 1.36 → 1.37 %,
        /// median 0.62 → 0.64 %), as its error is the scale's drift. Session 21, on the 24
        /// 480² drives of seeds 1–8 (`can_speed`), with patch alignment: a frame is re-solved
        /// on its surviving points however many were culled (it needed half: the frames
        /// after the seed-6 garage's initialisation kept 45–49 % and stayed 0.5° off), and
        /// the rotation-only frames before the map are re-solved on their matches to its
        /// first keyframe (held at the chain's origin they were up to 5.4 px off on the
        /// seed-5 highway, whose map starts at frame 25): cabin marker error mean 0.44 →
        /// 0.38 px, median 0.39 → 0.37 px, worst 0.95 → 0.66 px, ≤ 0.5 px on 17 → 20 of 24;
        /// rotation mean 0.06 → 0.05°, worst 0.16 → 0.11°. The culling rule alone: 0.42 /
        /// 0.39 / 0.68 px, 17 of 24. The world is unchanged (its cabin rotation factors take
        /// the online poses). With the rotation-only frames' matches aligned on the
        /// initialisation reference's patch (`patch_refinement`): mean 0.38 px, median 0.36
        /// px, worst 0.66 px, ≤ 0.5 px on 21 of 24; the seed-4 highway's first 15 frames 0.5–1.7
        /// → 0.15–0.37 px, but its mean 0.26 → 0.47 px, as the evaluation's Sim(3) scale, fit
        /// on every frame, moved 0.869 → 0.881. Aligning the frames' own keypoints, so that
        /// the initialisation used them too, was mixed: median 0.31 px but worst 1.10 px (the
        /// seed-8 garage's map started at frame 1, after 0.3 mm of head motion, on a spurious
        /// 0.54° parallax: the rotation alone explained the aligned matches to 0.27 px RMS).
        /// The delay then went 3 → 10 s (on these 10 s drives every frame is re-solved on
        /// the final map): mean 0.38 → 0.35 px, median 0.36 → 0.37 px, worst 0.66 → 0.56
        /// px, ≤ 0.5 px on 21 → 22 of 24 (better on 18; worse by more than 0.02 px on the
        /// seed-1 garage 0.35 → 0.41, the seed-7 highway 0.26 → 0.31, the seed-3 highway
        /// 0.36 → 0.38, the seed-7 garage 0.54 → 0.56); default config, seeds 1–5: 0.40 /
        /// 0.41 / 0.54 → 0.37 / 0.38 / 0.49 px, ≤ 0.5 px on 14 → 15 of 15. The observations
        /// held for it: 10 s × 30 FPS × about 420 inliers × 16 bytes, 2 MB at 480².
        /// Session 27: the map's first keyframe (the BA's fixed gauge, the first frame of
        /// the marker metric on most drives) is re-solved too, on its own observations as
        /// they are at the end (`FinalTrajectory::record_keyframe`). Default config: seeds
        /// 1–5 cabin marker error mean 0.37 px either way, worst 0.49 → 0.48 px (15 of 15
        /// ≤ 0.5 px either way); 12 unseen drives of seeds 9–12 0.43 → 0.39 px mean, ≤ 0.5
        /// px on 9 → 10 (the seed-12 highway 0.65 → 0.38 px: its first frame's pose was
        /// 0.39 px off where the frames after it were 0.07 px; the seed-11 garage 0.62 →
        /// 0.56 px); no drive worse by more than 0.03 px; the world identical. Re-solving it
        /// on the points it had at initialisation instead was mixed (9–12: 0.37 px mean,
        /// 11 of 12; 1–5: 12 of 15, the seed-4 urban 0.41 → 0.59 px). Then a second pass of
        /// each re-solve drops the matches beyond the χ² bound of the residuals' own robust
        /// scale (`optimizer::CHI2_2DOF`): on the seed-10 highway frames 14–44 were
        /// 1–3.8 px off, each pulled 0.3° along its weak direction by a few matches 2–5 px
        /// from the ground truth's projection of their points (the rest: median 0.16 px).
        /// Cabin marker error mean / median / worst: seeds 1–5 0.37 / 0.40 / 0.48 → 0.28 /
        /// 0.31 / 0.40 px; seeds 6–8 0.32 / 0.27 / 0.55 → 0.25 / 0.19 / 0.54 px (≤ 0.5 px on
        /// 7 → 8 of 9); seeds 9–12 0.39 / 0.41 / 0.65 → 0.31 / 0.34 / 0.46 px (10 → 12 of
        /// 12; the seed-10 highway 0.72 → 0.36 px); better or equal on 35 of the 36 drives
        /// (the seed-11 urban 0.40 → 0.42 px); rotation mean 0.04 → 0.02–0.03°; the world
        /// identical. 1408², seed 1 (urban / highway / garage): 0.19 / 0.17 / 0.29 → 0.14 /
        /// 0.16 / 0.22 px. The same re-solve on the world (`[slam.extra] final_pose_refinement_s
        /// = 10`), seeds 1–5, session 30: marker error mean 4.37 → 4.33 px, median 3.78 →
        /// 3.73 px, better on 12 of 15 (the urban drives by 0.1–0.5 px) but the seed-3
        /// highway 3.75 → 4.74 px; ATE within 0.02 % on every drive. Made the world's
        /// default in session 33 on its 1408² figures (`EXTRA_FINAL_POSE_REFINEMENT_S`).
        const INTRA_FINAL_POSE_REFINEMENT_S: f64 = 10.0;
        /// Cabin branch: a new map continues the last one's frame (`new_map_continues`). The
        /// cabin is one rigid scene, and a head stays within centimetres of where tracking
        /// was lost, so the last pose places the new map. Measured on 24 480² drives (seeds
        /// 1–8): the seed-7 highway's young cabin map (two keyframes) was lost in a fast
        /// glance (17° in 10 frames) and the new map began 19.6° away in its own frame:
        /// cabin rotation error after alignment 8.17°, marker error 260 px, online
        /// frame-to-frame rotation error 1.30°. Continued (the bridge: 484 of 485 matches,
        /// 1.93° turned): 1.09°, 14.75 px, 0.10°; what is left is the first map's own drift
        /// before the loss (2.2° at frame 62). No other drive started a new map in either
        /// branch; all 23 are unchanged. The world keeps its own origin: a car moves metres
        /// between the last pose and a new map, and it was not measured.
        const INTRA_NEW_MAP_CONTINUES: bool = true;
        /// Cabin branch: matches are aligned on their reference keyframe's patch
        /// (`patch_refinement`). The cabin's per-frame pose jitter (0.05° and 0.6 mm per
        /// frame, white) is what its keypoints' errors predict through the pose-only
        /// optimisation: a keypoint tracked to the next frame was 0.60 px RMS per axis off
        /// the ground truth's motion on the same level, 0.96 px across adjacent levels
        /// (480² seed-1 urban); aligned, the median error fell from 0.50 to 0.22 px
        /// (0.97 → 0.22 px across levels). Measured on the 24 480² drives of seeds 1–8
        /// (`can_speed`; the bounds of `patch_align` are measured there): cabin marker error
        /// at 1408 px mean 0.75 → 0.44 px, median 0.67 → 0.39 px, worst 2.07 → 0.95 px,
        /// ≤ 0.5 px on 5 → 17 of 24 (better on 22; worse on the seed-1 highway 0.52 → 0.59
        /// and the seed-3 urban 0.51 → 0.53), rotation mean 0.09 → 0.06°, worst 0.28 →
        /// 0.16°, online frame-to-frame 0.09 → 0.06°; the world moves only through the cabin
        /// rotation factors (ATE mean / median / worst 0.15 / 0.14 / 0.28 → 0.18 / 0.16 /
        /// 0.39 %, 24 of 24). On the 1408² seed-1 drives the cabin's marker error went
        /// 0.33 / 0.29 / 0.37 → 0.31 / 0.24 / 0.35 px (urban / highway / garage), its
        /// rotation 0.07 / 0.05 / 0.06 → 0.06 / 0.04 / 0.05°. Default config (no scale),
        /// seeds 1–5: cabin marker error mean 0.82 → 0.43 px, worst 2.07 → 0.63 px, ≤ 0.5 px
        /// on 1 → 10 of 15; the world without scale (through the cabin rotation factors) ATE
        /// mean 1.21 → 1.03 %, worst 5.63 → 2.93 %, ≤ 0.5 % on 6 → 7 of 15, self-check
        /// failures 145 → 54 frames. With the first bounds (residual 0.25 of the contrast, 2 px):
        /// 0.58 / 0.57 / 1.04 px, 7 of 24; doubling the σ of the matches that did not align
        /// then gave 0.62 / 0.52 / 1.32 px and one world drive at 0.55 %. Cost: about 2.5 ms
        /// of CPU a frame at 480² (`perf`); the cabin stage's median 2.2 → 5.4 ms, its mean 4.8
        /// → 8.9 ms (seed-1 urban, nothing else running). The world keeps it off (session
        /// 21, the same 24 drives with it on in both branches): its rotation was a little
        /// steadier (online frame-to-frame error mean 0.14 → 0.12°), but its ATE mean 0.18 → 0.21 %, worst 0.39 → 0.56 %, ≤ 0.5 % on 24 → 21 of 24 (the
        /// seed-5, -6 and -8 highways 0.11 / 0.16 / 0.37 → 0.56 / 0.54 / 0.55 %; marker
        /// error 2.50 → 14.8 px and 2.76 → 45.1 px on the first two). The plane facing the
        /// reference camera that the warp assumes is a poor model of the road seen at a
        /// grazing angle.
        const INTRA_PATCH_REFINEMENT: bool = true;
        /// Cabin branch: a provisional map from 0.35° of parallax, rebuilt from the same
        /// reference at `INIT_PARALLAX_DEG` (`init_provisional_parallax_deg`,
        /// `slam::provisional`). Session 31, 480², `scripts/slam-seeds`, default config:
        /// seeds 1–5, the cabin's map within 15 frames on 10 → 15 of 15 drives (frames 3–12,
        /// were 6–25), marker error mean / median / worst 0.28 / 0.31 / 0.40 → 0.28 / 0.31 /
        /// 0.39 px, rotation 0.03° mean either way (the final map is the full-parallax one),
        /// online frame-to-frame rotation 0.05 → 0.06° mean, worst 0.08 → 0.12° (the steps
        /// at the start and at the rebuild); 12 unseen drives of seeds 9–12, 10 → 12 of 12,
        /// marker error 0.31 / 0.34 / 0.46 px either way; 24 of the 27 rebuilt, 3 reached
        /// 0.5° at once, none dropped. The world, whose cabin rotation factors take the
        /// cabin's rotation-only poses until the rebuild (`TrackOutput::rotation_only`), is
        /// unchanged on all 27 (every row of the summary identical). Fed the provisional
        /// map's poses instead, it was worse without a scale: ATE 0.33 / 0.38 / 0.55 → 0.40 /
        /// 0.38 / 0.88 % (≤ 0.5 % on 11 → 9 of 15) and 0.36 / 0.23 / 0.85 → 0.46 / 0.37 /
        /// 1.20 % on seeds 9–12 (four highways and an unscaled map's early scale); with the
        /// rotation-only poses but none on the provisional map's first frame, 0.34 / 0.27 /
        /// 0.83 % and 0.43 / 0.30 / 1.42 % (the world diverged from that one frame on). The
        /// same 0.35° as the map's own start (no rebuild): cabin marker error 1.92 px mean,
        /// worst 12.85 px (`INIT_PARALLAX_DEG`). With `can_speed`, the 24 drives of seeds 1–8:
        /// the cabin within 15 frames on 17 → 24, marker error 0.26 / 0.27 / 0.54 px either
        /// way, the world identical (ATE 0.12 / 0.11 / 0.28 %). 1408², seed 1, default: the
        /// cabin's map from frames 16 / 11 / 15 → 9 / 10 / 9 (urban / highway / garage),
        /// marker error 0.14 / 0.16 / 0.22 px either way; the world identical.
        const INTRA_PROVISIONAL_PARALLAX_DEG: f64 = 0.35;
        /// World branch: the cabin's rotation in tracking (`cabin_tracking_prior_deg`, σ
        /// 0.1° a frame; `cabin_tracking_prior`): the frame's rotation predicted from the
        /// cabin's of the same frame and the car's orientation at the last frames, as the
        /// motion model's rotation and as a factor of the pose-only optimisation. The cabin
        /// holds a frame's rotation better than the far scenery does (online frame-to-frame
        /// error 0.06° against the world's 0.09°, 24 480² drives), and the car's orientation
        /// does not move in a glance. Found on a run with the cabin's keyframes at half the
        /// baseline rule (not landed): on the seed-8 highway the world's rotation drifted
        /// after a glance (13° out and back in 15 frames) at 0.8° a frame, 17° off ten
        /// frames later, ATE 0.23 → 5.72 %; with the factor (σ 0.2°) 0.14 %. Measured on the
        /// 24 480² drives of seeds 1–8 with `can_speed` (σ 0.2° / 0.1°): world ATE mean /
        /// median / worst 0.13 / 0.13 / 0.28 % → 0.13 / 0.12 / 0.21 % / 0.12 / 0.11 / 0.28
        /// %, ≤ 0.5 % on 24 of 24 in each; online frame-to-frame rotation mean 0.09 → 0.09 /
        /// 0.08°, worst 0.19 → 0.18 / 0.16°; marker error mean 4.05 → 4.05 / 4.06 px, median
        /// 3.11 → 2.92 / 2.70 px; the cabin identical. Default config (no scale), seeds 1–5:
        /// with σ 0.2° ATE mean 0.76 → 0.73 %, median 0.39 → 0.44 %, ≤ 0.5 % on 10 → 8 of 15
        /// (the seed-1 and seed-3 urban 0.43 / 0.39 → 0.63 / 0.50 %); with σ 0.1° mean 0.68
        /// %, median 0.27 %, worst 2.19 → 1.93 %, ≤ 0.5 % on 10 of 15 (better on 12; worse
        /// on the seed-2 highway 0.95 → 1.33 %, the seed-1 garage 0.10 → 0.14 %), marker
        /// error mean 5.71 → 5.41 px, worst 10.17 → 8.29 px, frame-to-frame 0.10 → 0.08°.
        /// Not every figure moves its way: on the 12 unseen drives of seeds 9–12 with σ 0.1°,
        /// `can_speed`: ATE 0.13 / 0.11 / 0.21 → 0.15 / 0.13 / 0.24 %, 12 of 12; default
        /// config 1.13 / 0.34 / 4.91 → 1.19 / 0.38 / 5.34 %, 8 of 12 either way, but the
        /// seed-10 highway no longer fails its self-check (61 frames and a renewed map
        /// before, none after). The world's rotation after rotation alignment (evo's
        /// `-r angle_deg`, whole drive) mean 0.175 → 0.181° (24, `can_speed`), 0.172 → 0.193°
        /// (15, default), 0.166 → 0.195° (12 unseen, `can_speed`), 0.211 → 0.197° (12 unseen,
        /// default); held off for the first 3 s of each cabin map (its young map's
        /// rotation drifts most) it was 0.182° on the 24, so that is not its cause. The
        /// 1408² seed-1 drives (urban / highway / garage), where the world's own rotation is
        /// as steady as the cabin's (frame-to-frame 0.04° against 0.03°): `can_speed` ATE
        /// 0.22 / 0.03 / 0.05 → 0.28 / 0.03 / 0.07 %, marker error 1.59 / 0.46 / 0.44 →
        /// 1.49 / 0.54 / 0.48 px; default 0.19 / 0.12 / 0.08 → 0.09 / 0.23 / 0.05 %, 1.74 /
        /// 0.65 / 0.54 → 1.36 / 1.10 / 0.51 px. The prediction alone, without the factor
        /// (default config, seeds 1–5): ATE mean 0.71 %, median 0.28 %, frame-to-frame
        /// 0.10°. So the accuracy figures move within the spread of these chaotic runs; what
        /// the factor adds for sure is a steadier rotation frame to frame and the glances.
        const EXTRA_CABIN_TRACKING_PRIOR_DEG: f64 = 0.1;
        /// World branch: the steady-speed factor in tracking while the map has no metric scale
        /// (`speed_tracking_prior_rel`, σ 2 % of the step; `speed_prior`). Measured in session 24
        /// on the 15 480² drives of seeds 1–5, default config (before → after): world ATE mean 0.68
        /// → 0.51 %, median 0.27 → 0.34 %, worst 1.93 → 1.34 %, ≤ 0.5 % on 10 → 10; the five
        /// highways 1.84 / 1.33 / 1.56 / 1.93 / 1.52 → 1.34 / 0.99 / 1.15 / 0.95 / 1.06 % (the
        /// map's unit after 9 s 0.63–0.77 → 0.70–0.84 of its first second's), the urban drives
        /// worse, mean 0.28 → 0.33 % (0.41 / 0.35 / 0.27 / 0.17 / 0.22 → 0.34 / 0.38 / 0.38 / 0.25
        /// / 0.29 %: the second's mean speed lags a braking car), the garages 0.13 → 0.11 %; marker
        /// error mean 5.41 → 4.88 px; online ATE mean 0.66 → 0.50 %, median 0.19 → 0.28 %;
        /// frame-to-frame rotation 0.08 → 0.09° mean. The 40 s highway (`synth --preset highway
        /// --seed 2 --frames 1200 --subsamples 1`): self-check failures 6 (122 frames) → 0, maps
        /// renewed by it 2 → 0, ATE 28.0 → 9.1 %. The 12 unseen drives of seeds 9–12, default
        /// config: ATE mean 1.19 → 0.66 %, median 0.38 → 0.26 %, worst 5.34 → 1.85 %, ≤ 0.5 % on 8
        /// → 7 (the seed-9 urban 0.47 → 0.58 %), every highway better. 1408², seed 1 (urban /
        /// highway / garage), default: ATE 0.09 / 0.23 / 0.05 → 0.17 / 0.17 / 0.04 %, marker error
        /// 1.36 / 1.10 / 0.51 → 1.41 / 0.82 / 0.45 px. The 24 `can_speed` drives are identical (a
        /// metric map has the CAN step factor instead; no frame held this one). Also measured, not
        /// kept: the speed over a third of a second (highways 1.54 / 1.52 / 1.00 / 1.00 / 1.37 %,
        /// the 40 s highway 12.0 %, no failure); the speed over two seconds extrapolated with its
        /// acceleration (urban mean 0.25 %, highways 1.35 / 0.92 / 1.09 / 1.68 / 1.28 %, but the 40
        /// s highway failed 3 checks, one map renewed, ATE 28.1 %). These drives are chaotic: the
        /// prototype of the third-of-a- second form, with σ 2 % and no absolute part, had the
        /// highways at 0.99 / 0.65 / 0.60 / 0.80 / 0.82 %, so single figures move by ±0.3 % with
        /// small changes; every form bettered the five highways' mean, 1.64 % → 0.77–1.29 %.
        const EXTRA_SPEED_TRACKING_PRIOR_REL: f64 = 0.02;
        /// World branch: the steady-speed distance factors between consecutive keyframes in
        /// the local BA while the map has no metric scale (`speed_distance_prior_rel`, σ 2 %;
        /// `speed_prior`: only where each third of the second's window held the window's
        /// speed within 2 % and its direction within 2°, the speed carried to the window's end
        /// with its acceleration, none past the last steady frame). Measured in session 26 on
        /// the 15 480² drives of seeds 1–5, default config (before → after): world ATE mean
        /// 0.51 → 0.33 %, median 0.34 → 0.38 %, worst 1.34 → 0.55 %, ≤ 0.5 % on 10 → 11; the
        /// highways (1 124–1 309 factors each) 1.34 / 0.99 / 1.15 / 0.95 / 1.06 → 0.39 / 0.52 /
        /// 0.55 / 0.54 / 0.54 %; the urban drives identical but seed 1's, 0.34 → 0.43 % (81
        /// factors; seeds 2, 3 and 5 none); the garages (59–299) 0.13 / 0.12 / 0.13 / 0.08 /
        /// 0.10 → 0.16 / 0.14 / 0.12 / 0.16 / 0.08 %; marker error mean 4.88 → 4.37 px; online
        /// ATE mean 0.50 → 0.32 %. The 12 unseen drives of seeds 9–12: ATE mean 0.66 → 0.36 %,
        /// median 0.26 → 0.23 %, worst 1.85 → 0.85 %, ≤ 0.5 % on 7 → 8, the highways 1.85 /
        /// 1.67 / 1.13 / 1.36 → 0.85 / 0.76 / 0.23 / 0.51 %, the urban drives identical, the
        /// garages mean 0.14 → 0.16 %, marker error mean 4.97 → 4.27 px. 1408², seed 1 (urban /
        /// highway / garage): ATE 0.17 / 0.17 / 0.04 → 0.17 / 0.10 / 0.04 %, marker error 1.41
        /// / 0.82 / 0.45 → 1.41 / 0.78 / 0.33 px (the urban drive got no factor). The 40 s
        /// highway: ATE 9.1 → 10.0 %, no self-check failure either way; its unit still shrinks
        /// (to a 17th in 39 s): a speed measured in map units follows the map's unit, so only a metric scale
        /// stops that drift. Measured and not kept (seeds 1–5): on every pair, no gate (session
        /// 24) the urban drives 1.8–4.4 %; a 5 % gate, the speed stamped at the window's middle
        /// and held up to 1 s past it: mean 0.46 %, worst 0.70 %, ≤ 0.5 % on 12, but the garages
        /// 0.43–0.50 % (its lag on a car whose speed swings 1.2–3 m/s); the same, none past the
        /// last steady sample: the highways 0.72–1.24 % (the newest keyframe's pair, where the
        /// factor matters, got none); a 5 % gate, carried to the end and held up to 1 s: 0.55 /
        /// 0.48 / 1.12 %, 9 of 15; carried, none past it: 0.37 / 0.34 / 0.94 %, 12 of 15, the
        /// garages 0.13–0.42 %; a 3 % gate: 0.42 / 0.38 / 1.00 %, 12; σ 1 % with the 2 % gate:
        /// 0.34 / 0.33 / 0.63 %, 12, a garage at 0.52 %; a gate on the speed's linearity
        /// instead (the middle third within 1 % of the mean of the first and last, at most
        /// 20 % of change): 0.58 / 0.36 / 1.57 %, 10 (fewer factors on the highways, more on
        /// the garages). I kept the 2 % gate and σ 2 % for the best worst drive (none of the 27
        /// worse by more than 0.1 %) and the tracking factor's σ.
        const EXTRA_SPEED_DISTANCE_PRIOR_REL: f64 = 0.02;
        /// World branch: each frame's final-map pose re-solved against its points 10 s after
        /// it was tracked, as the cabin's (`final_pose_refinement_s`, with the same robust
        /// second pass). The world's marker is seen in its first 1–1.5 s, so the metric
        /// scores those frames' poses relative to the first; re-solved on the final map
        /// their rotation is steadier. Measured in session 33, 1408², seed 1 (urban /
        /// highway / garage), default config: marker error 1.41 / 0.78 / 0.33 → 1.21 /
        /// 0.68 / 0.31 px (floors 0.93 / 0.10 / 0.21), ATE 0.17 / 0.10 / 0.04 → 0.16 / 0.10 /
        /// 0.03 %, rotation 0.071 / 0.084 / 0.098 → 0.044 / 0.082 / 0.096°; `can_speed`
        /// marker error 1.50 / 0.54 / 0.48 → 1.41 / 0.36 / 0.47 px (the highway now within
        /// 0.5 px). At 480², seeds 1–5, default: marker error mean 4.37 → 4.33 px, median
        /// 3.78 → 3.73 px, better on 12 of 15, the seed-3 highway worse (3.75 → 4.74 px:
        /// its first frames' rotation 0.04 → 0.13° off), ATE within 0.02 % on every drive.
        /// At 480² the world's marker error is the scale's drift over the drive, which no
        /// single frame's pose can mend: on the seed-1 highway the map's unit in the
        /// marker's first second is 12 % off the Sim(3) fit's (2 % at 1408², 0.5 % with
        /// `can_speed`), and the metric's own floor was 1.55–7.69 px on seeds 1–5 (0.95–10.83 px
        /// on seeds 1–8 once session 34 scored only the markers seen whole).
        const EXTRA_FINAL_POSE_REFINEMENT_S: f64 = 10.0;
        let base = BranchConfig {
            init_min_parallax_deg: INIT_PARALLAX_DEG,
            init_try_other_model: true,
            ..BranchConfig::default()
        };
        match context {
            Context::Intra => BranchConfig {
                rotation_only_before_init: INTRA_ROTATION_ONLY_BEFORE_INIT,
                init_h_ambiguity_ratio: INTRA_H_AMBIGUITY_RATIO,
                keyframe_min_baseline_ratio: INTRA_KEYFRAME_MIN_BASELINE_RATIO,
                final_pose_refinement_s: INTRA_FINAL_POSE_REFINEMENT_S,
                new_map_continues: INTRA_NEW_MAP_CONTINUES,
                patch_refinement: INTRA_PATCH_REFINEMENT,
                init_provisional_parallax_deg: INTRA_PROVISIONAL_PARALLAX_DEG,
                ..base
            },
            Context::Extra => BranchConfig {
                new_map_after_s: EXTRA_NEW_MAP_AFTER_S,
                min_inliers: EXTRA_MIN_INLIERS,
                fuse_points: EXTRA_FUSE_POINTS,
                init_try_other_model: EXTRA_TRY_OTHER_MODEL,
                init_min_parallax_deg: EXTRA_INIT_PARALLAX_DEG,
                init_max_heading_deg: EXTRA_INIT_MAX_HEADING_DEG,
                init_lo_ransac: EXTRA_INIT_LO_RANSAC,
                cabin_rotation_prior_deg: EXTRA_CABIN_ROTATION_PRIOR_DEG,
                cabin_tracking_prior_deg: EXTRA_CABIN_TRACKING_PRIOR_DEG,
                speed_tracking_prior_rel: EXTRA_SPEED_TRACKING_PRIOR_REL,
                speed_distance_prior_rel: EXTRA_SPEED_DISTANCE_PRIOR_REL,
                triangulation_min_parallax_deg: EXTRA_TRIANGULATION_MIN_PARALLAX_DEG,
                final_pose_refinement_s: EXTRA_FINAL_POSE_REFINEMENT_S,
                ..base
            },
        }
    }
}

/// Counters of one branch (for the runtime's stats).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BranchStats {
    /// Frames tracked (state Ok).
    pub ok: u64,
    /// Frames lost.
    pub lost: u64,
    /// Frames before initialisation without a pose.
    pub not_initialised: u64,
    /// Frames before initialisation with a rotation-only pose.
    pub rotation_only: u64,
    /// Frames skipped (time not increasing).
    pub skipped: u64,
    /// Successful relocalisations.
    pub relocalisations: u64,
    /// Maps started after the first.
    pub new_maps: u64,
    /// Provisional maps (`init_provisional_parallax_deg`) rebuilt at full parallax.
    pub provisional_rebuilt: u64,
    /// Provisional maps dropped (the full parallax not reached in time, or tracking lost).
    pub provisional_dropped: u64,
    /// Of them, maps started because the self-check failed `new_map_after_failures` times
    /// in a row.
    pub self_check_new_maps: u64,
    /// New maps placed in the last map's frame (`BranchConfig::new_map_continues`).
    pub maps_continued: u64,
    /// Keyframes inserted.
    pub keyframes: u64,
    /// Cabin rotation factors added to the local BAs (`cabin_rotation_prior_deg`).
    pub cabin_rotation_factors: u64,
    /// Keyframe distance factors added to the local BAs (CAN `can_distance_prior`, or the
    /// steady speed `speed_distance_prior_rel`).
    pub distance_factors: u64,
    /// Self-check failures (checks, not frames).
    pub self_check_failures: u64,
    /// Maps rescaled to metres by the ArUco marker (`metric_scale = "aruco"`).
    pub metric_rescales: u64,
    /// Periodic CAN scale corrections applied (`can_scale_correction`).
    pub can_scale_corrections: u64,
    /// Matches moved by patch alignment (`patch_refinement`).
    pub patch_refinements: u64,
    /// Tracked frames whose pose held a CAN step factor (`can_tracking_prior`).
    pub can_pose_priors: u64,
    /// Tracked frames whose pose held a cabin rotation factor (`cabin_tracking_prior_deg`).
    pub cabin_tracking_priors: u64,
    /// Tracked frames whose pose held a steady-speed factor (`speed_tracking_prior_rel`).
    pub speed_pose_priors: u64,
}
