//! Local mapping (ORB-SLAM's `LocalMapping`), run on keyframe insertion: point updates and
//! covisibility, culling of recent map points, triangulation of new points with covisible
//! keyframes (epipolar-guided matching), local bundle adjustment (the keyframe and its
//! covisible window free, the other observers fixed; Schur LM from `optimizer`), outlier
//! removal, and redundant-keyframe culling.
//!
//! The branch runs it synchronously inside `track` (default), or hands the expensive parts —
//! triangulation (~10 ms per keyframe at 704², 1 000 features) and the local BA — to a
//! background thread (`mapping_thread`): the cheap map edits ([`LocalMapper::process_front`])
//! stay on the tracking thread, the keyframe and its neighbours are copied out for the
//! triangulation ([`Triangulation`]) and the BA problem too ([`LocalBa`]), both run on the
//! worker as one [`MappingJob`] (the new points join the BA), and the result is applied at a
//! point fixed by the branch's `LocalMappingMode` ([`LocalMapper::apply_job`]).

mod job;
pub(crate) mod triangulation;

use super::cabin_rotation_prior::CabinRotations;
use super::frame::ScalePyramid;
use super::map::{KfId, Map, MpId};
use super::optimizer::{bundle_adjust_with, BaObs, BaProblem, BaScratch, CHI2_2DOF};
use super::self_check::SpeedLog;
use crate::geometry::Camera;
pub use job::{run_job, run_job_with, MappingJob};
use nalgebra::Point2;
pub use triangulation::{NewPoint, Triangulation, TriangulationLimits};

/// A recent point is culled when found/visible falls below this (ORB-SLAM: 0.25).
const CULL_FOUND_RATIO: f64 = 0.25;
/// A recent point seen by at most this many keyframes after two more keyframes is culled
/// (ORB-SLAM monocular: 2).
const CULL_MIN_OBS: usize = 2;
/// Keyframes after which a point is no longer "recent".
const RECENT_SPAN: u32 = 3;
/// Local BA: first pass iterations (ORB-SLAM: 5).
const BA_ITERS_FIRST: usize = 5;
/// Local BA: iterations after outlier removal (ORB-SLAM: 10).
const BA_ITERS_SECOND: usize = 10;
/// A keyframe is redundant when this fraction of its points is seen by ≥ 3 others (ORB: 0.9).
const REDUNDANT_FRACTION: f64 = 0.9;
/// Observers needed to call a point redundant in a keyframe.
const REDUNDANT_OBSERVERS: usize = 3;
/// Largest number of fixed keyframes in the local BA (bounds its cost).
const MAX_FIXED_KFS: usize = 20;

/// Local-mapping settings (from the branch config).
#[derive(Clone, Debug)]
pub struct LocalMappingConfig {
    /// Covisible keyframes used for triangulation (ORB-SLAM monocular: 20).
    pub triangulation_neighbours: usize,
    /// When new points are triangulated (baseline and parallax).
    pub triangulation: TriangulationLimits,
    /// Covisible keyframes free in the local BA (with the new one).
    pub local_window: usize,
    /// Whether the local BA runs.
    pub bundle_adjust: bool,
    /// Whether redundant keyframes are culled.
    pub cull_keyframes: bool,
    /// Whether the new keyframe's points are fused with its neighbours' (ORB-SLAM's
    /// `SearchInNeighbors`).
    pub fuse: bool,
    /// CAN distance factors in the local BA (metric maps only; `distance_prior`).
    pub distance_prior: Option<super::distance_prior::DistancePriorConfig>,
    /// σ (rad) of the cabin rotation factors in the local BA (`cabin_rotation_prior`).
    pub cabin_rotation_prior_rad: Option<f64>,
}

/// Local-mapping state kept between keyframes.
#[derive(Clone, Debug, Default)]
pub struct LocalMapper {
    recent: Vec<MpId>,
    /// Triangulation buffers kept between keyframes.
    spare_tri: Option<Box<Triangulation>>,
    /// Ids of the points created from the last triangulation.
    ids: Vec<Option<MpId>>,
    fuse_scratch: super::fusion::FuseScratch,
    /// Local BA buffers of the synchronous path ([`LocalMapper::process`]).
    ba_scratch: BaScratch,
    /// Points fused so far.
    pub fused: u64,
    /// Cabin rotation factors added to local BAs so far (`cabin_rotation_prior`).
    pub cabin_rotation_factors: u64,
    /// Distance factors (CAN or steady speed) added to local BAs so far (`distance_prior`).
    pub distance_factors: u64,
    /// Points created so far.
    pub created: u64,
    /// Points culled so far.
    pub culled: u64,
    /// Keyframes culled so far.
    pub culled_keyframes: u64,
}

impl LocalMapper {
    /// Registers points created by initialisation as recent.
    pub fn add_recent(&mut self, mp: MpId) {
        self.recent.push(mp);
    }

    /// Forgets state (new map).
    pub fn reset(&mut self) {
        self.recent.clear();
    }

    /// Processes a newly inserted keyframe (synchronously, local BA included).
    #[allow(clippy::too_many_arguments)]
    pub fn process(
        &mut self,
        map: &mut Map,
        kf: KfId,
        camera: &Camera,
        pyramid: &ScalePyramid,
        cfg: &LocalMappingConfig,
        speed: &SpeedLog,
        cabin: &CabinRotations,
    ) {
        if let Some(mut job) =
            self.process_front(map, kf, camera, pyramid, cfg, speed, cabin, false)
        {
            run_job_with(camera, pyramid, &mut job, &mut self.ba_scratch);
            let mut new_kf_points = Vec::new();
            self.apply_job(map, &mut job, camera, pyramid, &mut new_kf_points);
        }
        self.process_back(map, kf, cfg);
    }

    /// The part of [`LocalMapper::process`] before the local BA: point updates, culling,
    /// triangulation, fusion; returns the local BA to solve (when enabled and non-empty).
    /// With `defer_triangulation` (and no fusion, which needs the new points) the
    /// triangulation is only copied out, to run with the BA in [`run_job`]: the tracking
    /// thread keeps the cheap map edits.
    #[allow(clippy::too_many_arguments)]
    pub fn process_front(
        &mut self,
        map: &mut Map,
        kf: KfId,
        camera: &Camera,
        pyramid: &ScalePyramid,
        cfg: &LocalMappingConfig,
        speed: &SpeedLog,
        cabin: &CabinRotations,
        defer_triangulation: bool,
    ) -> Option<MappingJob> {
        let k = map.keyframes.get(&kf)?;
        let pts: Vec<MpId> = k.points.iter().flatten().copied().collect();
        for mp in pts {
            map.update_normal_and_depth(mp, pyramid);
            map.update_descriptor(mp);
        }
        map.update_connections(kf);
        self.cull_points(map, kf);
        let mut deferred = None;
        if defer_triangulation && !cfg.fuse {
            let mut tri = self.spare_tri.take().unwrap_or_default();
            if tri.fill(map, kf, cfg.triangulation_neighbours, cfg.triangulation) {
                deferred = Some(tri);
            } else {
                self.spare_tri = Some(tri);
            }
        } else {
            self.create_points(map, kf, camera, pyramid, cfg);
            map.update_connections(kf);
        }
        if cfg.fuse {
            self.fused += super::fusion::search_in_neighbours(
                map,
                kf,
                camera,
                pyramid,
                &mut self.fuse_scratch,
            ) as u64;
        }
        let ba = if cfg.bundle_adjust {
            build_local_ba(map, kf, cfg.local_window, pyramid).map(|mut ba| {
                if let Some(dp) = &cfg.distance_prior {
                    self.distance_factors +=
                        super::distance_prior::add_distance_priors(&mut ba, map, speed, dp) as u64;
                }
                if let Some(sigma) = cfg.cabin_rotation_prior_rad {
                    self.cabin_rotation_factors +=
                        super::cabin_rotation_prior::add_cabin_rotation_priors(
                            &mut ba, map, cabin, sigma,
                        ) as u64;
                }
                ba
            })
        } else {
            None
        };
        if ba.is_none() && deferred.is_none() {
            return None;
        }
        Some(MappingJob {
            kf,
            map_id: map.id,
            tri: deferred,
            ba,
        })
    }

    /// The part after the local BA has been applied: redundant-keyframe culling.
    pub fn process_back(&mut self, map: &mut Map, kf: KfId, cfg: &LocalMappingConfig) {
        if cfg.cull_keyframes && map.keyframes.contains_key(&kf) {
            self.culled_keyframes += cull_keyframes(map, kf) as u64;
        }
        tracing::trace!(
            "kf {kf}: created {} fused {} culled {} culled kfs {}, map {} kfs {} pts",
            self.created,
            self.fused,
            self.culled,
            self.culled_keyframes,
            map.keyframes.len(),
            map.points.len()
        );
    }

    fn cull_points(&mut self, map: &mut Map, cur: KfId) {
        let mut keep = Vec::with_capacity(self.recent.len());
        for &mp in &self.recent {
            let Some(p) = map.points.get(&mp) else {
                continue;
            };
            let age = cur.saturating_sub(p.first_kf);
            if p.found_ratio() < CULL_FOUND_RATIO || (age >= 2 && p.obs.len() <= CULL_MIN_OBS) {
                map.erase_point(mp);
                self.culled += 1;
            } else if age < RECENT_SPAN {
                keep.push(mp);
            }
        }
        self.recent = keep;
    }

    /// Triangulates new points of `kf` with its covisible neighbours, in place.
    fn create_points(
        &mut self,
        map: &mut Map,
        kf: KfId,
        camera: &Camera,
        pyramid: &ScalePyramid,
        cfg: &LocalMappingConfig,
    ) {
        let mut tri = self.spare_tri.take().unwrap_or_default();
        if tri.fill(map, kf, cfg.triangulation_neighbours, cfg.triangulation) {
            tri.run(camera, pyramid);
            self.add_points(map, &tri, pyramid);
        }
        self.spare_tri = Some(tri);
    }

    /// Creates the points `tri` found (recent, counted); their ids go to `self.ids`.
    fn add_points(&mut self, map: &mut Map, tri: &Triangulation, pyramid: &ScalePyramid) {
        let mut ids = std::mem::take(&mut self.ids);
        tri.add_to_map(map, pyramid, &mut ids);
        for mp in ids.iter().flatten() {
            self.recent.push(*mp);
            self.created += 1;
        }
        self.ids = ids;
    }
}

/// A local bundle adjustment taken out of the map: the problem and which keyframes, points
/// and observations its entries stand for. Built on the tracking thread, solved anywhere
/// (it owns its data), applied back to the map.
#[derive(Clone, Debug)]
pub struct LocalBa {
    /// The keyframe whose insertion asked for it.
    pub kf: KfId,
    /// Id of the map it was built from (a result for an older map is dropped).
    pub map_id: u32,
    /// The problem (poses, points, observations).
    pub prob: BaProblem,
    /// Keyframe of each pose of `prob`.
    pub(super) cam_ids: Vec<KfId>,
    point_ids: Vec<MpId>,
    obs_ref: Vec<(MpId, KfId)>,
    /// First point and first observation index of the deferred triangulation's points (two
    /// observations each), when [`LocalBa::add_new_points`] added them.
    new_from: Option<(usize, usize)>,
}

/// Local bundle adjustment around `kf`: it and up to `window` covisible keyframes are free,
/// other keyframes observing the local points are fixed, as is the map's first keyframe.
/// Outlier observations (χ² > 5.991 or behind the camera) are removed from the map.
pub fn local_bundle_adjust(
    map: &mut Map,
    kf: KfId,
    camera: &Camera,
    pyramid: &ScalePyramid,
    window: usize,
) {
    if let Some(mut ba) = build_local_ba(map, kf, window, pyramid) {
        solve_local_ba(camera, &mut ba, &mut BaScratch::default());
        apply_local_ba(map, &ba, camera, pyramid);
    }
}

/// Builds the local BA of `kf` (see [`local_bundle_adjust`]); `None` when there is nothing
/// to optimise.
pub fn build_local_ba(
    map: &Map,
    kf: KfId,
    window: usize,
    pyramid: &ScalePyramid,
) -> Option<LocalBa> {
    let k = map.keyframes.get(&kf)?;
    let first_kf = map.keyframes.keys().next().copied().unwrap_or(kf);
    // Vectors sized once instead of ordered sets and maps (one allocation per node): the
    // window is a few dozen keyframes (linear lookups), the points sorted and unique give
    // the ascending order the set gave.
    let mut local: Vec<KfId> = Vec::with_capacity(window.saturating_add(1).min(k.covis.len() + 1));
    local.push(kf);
    local.extend(k.best_covisible(window));
    let mut point_set: Vec<MpId> = Vec::with_capacity(
        local
            .iter()
            .filter_map(|id| map.keyframes.get(id))
            .map(|k| k.points.len())
            .sum(),
    );
    for id in &local {
        if let Some(k) = map.keyframes.get(id) {
            point_set.extend(k.points.iter().flatten().copied());
        }
    }
    point_set.sort_unstable();
    point_set.dedup();
    let mut n_obs = 0;
    let mut votes: Vec<KfId> = Vec::new();
    for mp in &point_set {
        if let Some(p) = map.points.get(mp) {
            n_obs += p.obs.len();
            votes.extend(p.obs.keys().copied().filter(|o| !local.contains(o)));
        }
    }
    votes.sort_unstable();
    let mut fixed: Vec<(usize, KfId)> = Vec::new();
    let mut i = 0;
    while i < votes.len() {
        let mut j = i;
        while j < votes.len() && votes[j] == votes[i] {
            j += 1;
        }
        fixed.push((j - i, votes[i]));
        i = j;
    }
    drop(votes);
    fixed.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    fixed.truncate(MAX_FIXED_KFS);
    let n_cams = local.len() + fixed.len();
    let mut prob = BaProblem {
        poses: Vec::with_capacity(n_cams),
        fixed: Vec::with_capacity(n_cams),
        points: Vec::with_capacity(point_set.len()),
        obs: Vec::with_capacity(n_obs),
        dist: Vec::new(),
        rot: Vec::new(),
    };
    let mut cam_ids: Vec<KfId> = Vec::with_capacity(n_cams);
    for id in local.iter().chain(fixed.iter().map(|(_, k)| k)) {
        if let Some(k) = map.keyframes.get(id) {
            prob.poses.push(k.tcw);
            prob.fixed.push(!local.contains(id) || *id == first_kf);
            cam_ids.push(*id);
        }
    }
    if !prob.fixed.iter().any(|f| *f) {
        // No anchor: hold the oldest keyframe of the window (gauge freedom).
        if let Some((pos, _)) = cam_ids.iter().enumerate().min_by_key(|(_, id)| **id) {
            prob.fixed[pos] = true;
        }
    }
    let mut point_ids: Vec<MpId> = Vec::with_capacity(point_set.len());
    let mut obs_ref: Vec<(MpId, KfId)> = Vec::with_capacity(n_obs);
    for mp in &point_set {
        let Some(p) = map.points.get(mp) else {
            continue;
        };
        let pi = prob.points.len();
        let mut n = 0;
        for (kfid, &idx) in &p.obs {
            // The pose index of an observer in the problem (ids are distinct).
            let Some(ci) = cam_ids.iter().position(|c| c == kfid) else {
                continue;
            };
            let Some(k) = map.keyframes.get(kfid) else {
                continue;
            };
            let kp = &k.keypoints[idx as usize];
            prob.obs.push(BaObs {
                cam: ci,
                point: pi,
                px: Point2::new(kp.x as f64, kp.y as f64),
                inv_sigma2: pyramid.inv_sigma2(kp.octave),
            });
            obs_ref.push((*mp, *kfid));
            n += 1;
        }
        if n > 0 {
            prob.points.push(p.pos);
            point_ids.push(*mp);
        }
    }
    if prob.obs.is_empty() || prob.fixed.iter().all(|f| *f) {
        return None;
    }
    tracing::trace!(
        "local BA at kf {kf}: {} poses ({} fixed: {:?}), {} points, {} obs, kfs in map {:?}",
        prob.poses.len(),
        prob.fixed.iter().filter(|f| **f).count(),
        cam_ids
            .iter()
            .zip(&prob.fixed)
            .filter(|(_, f)| **f)
            .map(|(k, _)| *k)
            .collect::<Vec<_>>(),
        prob.points.len(),
        prob.obs.len(),
        map.keyframes.keys().collect::<Vec<_>>()
    );
    Some(LocalBa {
        kf,
        map_id: map.id,
        prob,
        cam_ids,
        point_ids,
        obs_ref,
        new_from: None,
    })
}

/// Solves a local BA: a first pass, outliers (χ² > 5.991) excluded, a second pass, on the
/// caller's reused buffers.
pub fn solve_local_ba(camera: &Camera, ba: &mut LocalBa, scratch: &mut BaScratch) {
    let prob = &mut ba.prob;
    let mut skip = vec![false; prob.obs.len()];
    bundle_adjust_with(camera, prob, BA_ITERS_FIRST, &skip, scratch);
    for (i, s) in skip.iter_mut().enumerate() {
        *s = prob.chi2(camera, i) > CHI2_2DOF;
    }
    bundle_adjust_with(camera, prob, BA_ITERS_SECOND, &skip, scratch);
    if !prob.dist.is_empty() && tracing::enabled!(tracing::Level::TRACE) {
        let got: Vec<String> = prob
            .dist
            .iter()
            .map(|o| {
                let c =
                    |p: &nalgebra::Isometry3<f64>| -(p.rotation.inverse() * p.translation.vector);
                let n = (c(&prob.poses[o.a]) - c(&prob.poses[o.b])).norm();
                format!(
                    "{:.3}/{:.3}{}{}",
                    n,
                    o.d,
                    if prob.fixed[o.a] { "F" } else { "" },
                    if prob.fixed[o.b] { "F" } else { "" }
                )
            })
            .collect();
        tracing::trace!(
            "kf {}: distance factors (BA / CAN): {}",
            ba.kf,
            got.join(" ")
        );
    }
}

/// Writes a solved local BA back: free keyframe poses and point positions (those still in
/// the map), outlier observations erased, normals and scale ranges refreshed.
pub fn apply_local_ba(map: &mut Map, ba: &LocalBa, camera: &Camera, pyramid: &ScalePyramid) {
    if ba.map_id != map.id {
        return;
    }
    let prob = &ba.prob;
    for (ci, id) in ba.cam_ids.iter().enumerate() {
        if !prob.fixed[ci] {
            if let Some(k) = map.keyframes.get_mut(id) {
                k.tcw = prob.poses[ci];
            }
        }
    }
    for (pi, id) in ba.point_ids.iter().enumerate() {
        if let Some(p) = map.points.get_mut(id) {
            p.pos = prob.points[pi];
        }
    }
    for (i, &(mp, kfid)) in ba.obs_ref.iter().enumerate() {
        if prob.chi2(camera, i) > CHI2_2DOF {
            map.erase_observation(mp, kfid);
        }
    }
    for id in &ba.point_ids {
        map.update_normal_and_depth(*id, pyramid);
    }
}

/// Erases covisible keyframes of `kf` whose points are ≥ 90 % seen by three other
/// keyframes at the same or a finer scale. Never the first keyframe nor `kf`. Returns how
/// many were erased.
pub fn cull_keyframes(map: &mut Map, kf: KfId) -> usize {
    let Some(k) = map.keyframes.get(&kf) else {
        return 0;
    };
    let first_kf = map.keyframes.keys().next().copied().unwrap_or(kf);
    let cands = k.best_covisible(usize::MAX);
    let mut erased = 0;
    for c in cands {
        if c == first_kf || c == kf {
            continue;
        }
        let Some(ck) = map.keyframes.get(&c) else {
            continue;
        };
        // Its points first (cheap), so that the scan below can stop as soon as the
        // keyframe cannot be redundant any more: same decision, most candidates decided
        // after a few non-redundant points.
        let n = ck
            .points
            .iter()
            .flatten()
            .filter(|mp| map.points.contains_key(mp))
            .count();
        let need = REDUNDANT_FRACTION * n as f64;
        let (mut redundant, mut seen) = (0usize, 0usize);
        for (i, mp) in ck.points.iter().enumerate() {
            if (redundant + (n - seen)) as f64 <= need {
                break;
            }
            let Some(mp) = mp else { continue };
            let Some(p) = map.points.get(mp) else {
                continue;
            };
            seen += 1;
            if p.obs.len() <= REDUNDANT_OBSERVERS {
                continue;
            }
            let lvl = ck.keypoints[i].octave;
            let others = p
                .obs
                .iter()
                .filter(|(o, &idx)| {
                    **o != c
                        && map
                            .keyframes
                            .get(o)
                            .is_some_and(|ok| ok.keypoints[idx as usize].octave <= lvl + 1)
                })
                .take(REDUNDANT_OBSERVERS)
                .count();
            if others >= REDUNDANT_OBSERVERS {
                redundant += 1;
            }
        }
        if n > 0 && redundant as f64 > need {
            map.erase_keyframe(c);
            erased += 1;
        }
    }
    erased
}

#[cfg(test)]
#[path = "tests/latency_deferred.rs"]
mod latency_tests;
