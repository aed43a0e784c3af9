//! Tracking (ORB-SLAM's `Tracking`): constant-velocity prediction → projection of the last
//! frame's points → windowed descriptor match → pose-only optimisation (Huber); fallback to
//! brute-force matching against the reference keyframe; tracking of the local map (local
//! keyframes and their points, frustum test, projection search, second pose optimisation);
//! keyframe decision (ORB-SLAM's monocular rules) and synchronous local mapping.

use super::branch::MetricScale;
use super::branch::SlamBranch;
use super::distance_prior::{centre, CentrePrior};
use super::map::{KfId, Map, MpId};
use super::matcher::{search_from_last, search_keyframe, search_local, Candidate};
use super::optimizer::{optimize_pose_with, PoseObs};
use nalgebra::Point2;

/// Window (px at level 0) when projecting the last frame's points (ORB-SLAM monocular: 15).
const LAST_FRAME_RADIUS: f64 = 15.0;
/// Matches from the last frame below which the window is doubled (ORB-SLAM: 20).
const LAST_FRAME_MIN_MATCHES: usize = 20;
/// Least pose inliers after the motion-model or reference-keyframe step (ORB-SLAM: 10).
const MIN_FRAME_INLIERS: usize = 10;
/// Least matches with the reference keyframe to attempt the fallback (ORB-SLAM: 15).
const REF_KF_MIN_MATCHES: usize = 15;
/// Ratio test of the reference-keyframe fallback (ORB-SLAM: 0.7).
const REF_KF_RATIO: f64 = 0.7;
/// Viewing-angle cosine limit of the frustum test (ORB-SLAM: 0.5, 60°).
const VIEW_COS_MIN: f64 = 0.5;
/// Local keyframes at most (ORB-SLAM: 80).
const MAX_LOCAL_KFS: usize = 80;
/// Best covisible keyframes added per local keyframe (ORB-SLAM: 10).
const LOCAL_NEIGHBOURS: usize = 10;
/// Window factor in the local-map search just after relocalisation (ORB-SLAM: 5, else 1).
const RELOC_WINDOW_FACTOR: f64 = 5.0;
/// Window factor of the local-map search from the predicted pose alone (last fallback).
const PREDICTED_WINDOW_FACTOR: f64 = 3.0;
/// Frames after a relocalisation in which the stricter inlier count applies.
const RELOC_GRACE_FRAMES: u64 = 30;
/// Observations a reference-keyframe point needs to count in the keyframe decision.
const KF_REF_MIN_OBS: usize = 2;
/// Tracked inliers above which a keyframe may be inserted (ORB-SLAM: 15).
const KF_MIN_INLIERS: usize = 15;
/// Keyframe decision: below this fraction of the reference keyframe's tracked points the
/// frame becomes a keyframe whatever its baseline (`keyframe_min_baseline_ratio`), so that
/// tracking that is running out of points gets new ones.
const KF_WEAK_TRACKING_RATIO: f64 = 0.5;

/// CAN pose prior (`can_tracking_prior`): frames further apart than this (s) get none.
const CAN_PRIOR_MAX_DT_S: f64 = 0.5;
/// CAN pose prior: below this CAN distance since the last frame (m) there is none (a car
/// standing still: the distance carries no scale and the direction is undefined).
const CAN_PRIOR_MIN_DIST_M: f64 = 0.05;
/// CAN pose prior: least motion-model step, as a fraction of the CAN distance.
const CAN_PRIOR_MIN_MODEL_STEP: f64 = 0.25;

/// Reused buffers for tracking (no per-frame allocation after warm-up).
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    /// Keypoint index buffer for grid searches.
    pub idx: Vec<u32>,
    /// Pose observations.
    pub obs: Vec<PoseObs>,
    /// Keypoint index of each pose observation.
    pub obs_kp: Vec<usize>,
    /// Outlier flags of the pose observations.
    pub outl: Vec<bool>,
    /// Local-map candidates.
    pub cands: Vec<Candidate>,
    /// Keyframe matches.
    pub pairs: Vec<(u32, u32)>,
    /// Local keyframes.
    pub local_kfs: Vec<KfId>,
    /// Local points.
    pub local_mps: Vec<MpId>,
    /// Observing keyframe of each matched point (with repeats), sorted to count votes.
    pub kf_votes: Vec<KfId>,
    /// Local keyframes already taken (membership only; order comes from `local_kfs`).
    pub kf_taken: std::collections::HashSet<KfId>,
    /// Points already matched in the current frame, sorted and unique.
    pub matched: Vec<MpId>,
    /// Keyframes by time (CAN scale correction).
    pub kf_times: Vec<(i64, KfId)>,
    /// Point depths (the reference keyframe's median depth at the keyframe decision).
    pub depths: Vec<f64>,
    /// Points a finished mapping job created for its keyframe: (keypoint, point).
    pub new_kf_points: Vec<(u32, MpId)>,
    /// Best covisible keyframes of one local keyframe.
    pub covis: Vec<KfId>,
    /// Sort buffer of the covisibility query.
    pub covis_pairs: Vec<(u32, KfId)>,
    /// Matches of the search from the last frame.
    pub last_pairs: Vec<(u32, u32)>,
}

impl SlamBranch {
    /// Tracks `self.cur` from `self.last`; `true` when the pose is good (state stays Ok).
    pub(super) fn track_frame(&mut self) -> bool {
        if self.cur.len() < MIN_FRAME_INLIERS {
            return false;
        }
        // Its inputs (the last frame, the motion model, CAN) stay fixed while this frame is
        // tracked: built once for every pose optimisation below.
        let can = self.can_pose_prior();
        let speed = if can.is_none() {
            self.speed_pose_prior()
        } else {
            None
        };
        let from_speed = speed.is_some();
        self.priors.centre = can.or(speed);
        self.priors.rotation = self.cabin_tracking_prior();
        let ok = self.track_frame_steps();
        if ok && self.priors.centre.is_some() {
            if from_speed {
                self.stats.speed_pose_priors += 1;
            } else {
                self.stats.can_pose_priors += 1;
            }
        }
        if ok && self.priors.rotation.is_some() {
            self.stats.cabin_tracking_priors += 1;
        }
        self.priors = Default::default();
        ok
    }

    fn track_frame_steps(&mut self) -> bool {
        let mut ok = false;
        if let Some(v) = self.velocity {
            ok = self.track_motion_model(v);
        }
        if !ok {
            ok = self.track_reference_keyframe();
        }
        if !ok {
            if let Some(v) = self.velocity {
                // The view changed too fast for the last frame's points (a gantry passing
                // overhead on the highway takes most of them at once): search the local
                // map directly around the predicted pose, with a wider window.
                self.cur.tcw = self.predicted_pose(&v);
                self.cur.points.iter_mut().for_each(|p| *p = None);
                return self.track_local_map(PREDICTED_WINDOW_FACTOR);
            }
            return false;
        }
        self.track_local_map(self.cfg.local_search_factor)
    }

    /// The motion model's pose of the current frame: ORB-SLAM's constant velocity,
    /// `v · T_last`; with the cabin's rotation (`cabin_tracking_prior`), its predicted
    /// rotation and the camera centre's last step repeated in the map's frame (a glance
    /// turns the camera, not the car's direction of travel).
    fn predicted_pose(&self, v: &nalgebra::Isometry3<f64>) -> nalgebra::Isometry3<f64> {
        let Some(r) = &self.priors.rotation else {
            return super::optimizer::renormalize(&(v * self.last.tcw));
        };
        let c_last = centre(&self.last.tcw);
        let c_prev = centre(&(v.inverse() * self.last.tcw));
        let c = 2.0 * c_last - c_prev;
        nalgebra::Isometry3::from_parts((-(r.r_pred * c)).into(), r.r_pred)
    }

    /// The cabin rotation factor of the current frame (`cabin_tracking_prior_deg`): when the
    /// cabin branch has poses of one map at this frame's time and the last frame's, and the
    /// last frame was tracked on this map.
    fn cabin_tracking_prior(&self) -> Option<super::cabin_tracking_prior::RotationPrior> {
        let sigma = self.cfg.cabin_tracking_prior_deg;
        if sigma.is_nan() || sigma <= 0.0 || self.velocity.is_none() {
            return None;
        }
        let (map, r_c) = self.cabin.at(self.cur.t_ns)?;
        let q = self
            .car
            .predict(self.last.t_ns, self.cur.t_ns, map, self.map.id)?;
        let dt = (self.cur.t_ns - self.last.t_ns) as f64 / 1e9;
        Some(super::cabin_tracking_prior::RotationPrior::new(
            &r_c,
            &q,
            sigma.to_radians(),
            dt,
        ))
    }

    fn track_motion_model(&mut self, v: nalgebra::Isometry3<f64>) -> bool {
        self.cur.tcw = self.predicted_pose(&v);
        self.cur.points.iter_mut().for_each(|p| *p = None);
        let mut n = search_from_last(
            &mut self.cur,
            &self.last,
            &self.map,
            &self.camera,
            &self.pyramid,
            LAST_FRAME_RADIUS,
            &mut self.scratch.idx,
            &mut self.scratch.last_pairs,
        );
        if n < LAST_FRAME_MIN_MATCHES {
            self.cur.points.iter_mut().for_each(|p| *p = None);
            n = search_from_last(
                &mut self.cur,
                &self.last,
                &self.map,
                &self.camera,
                &self.pyramid,
                2.0 * LAST_FRAME_RADIUS,
                &mut self.scratch.idx,
                &mut self.scratch.last_pairs,
            );
        }
        if n < LAST_FRAME_MIN_MATCHES {
            return false;
        }
        self.optimise_current() >= MIN_FRAME_INLIERS
    }

    pub(super) fn track_reference_keyframe(&mut self) -> bool {
        let Some(kf) = self.ref_kf.and_then(|k| self.map.keyframes.get(&k)) else {
            return false;
        };
        search_keyframe(kf, &self.cur, REF_KF_RATIO, &mut self.scratch.pairs);
        if self.scratch.pairs.len() < REF_KF_MIN_MATCHES {
            return false;
        }
        self.cur.points.iter_mut().for_each(|p| *p = None);
        for &(i, j) in &self.scratch.pairs {
            self.cur.points[j as usize] = kf.points[i as usize];
        }
        self.cur.tcw = self.last.tcw;
        self.optimise_current() >= MIN_FRAME_INLIERS
    }

    /// Pose-only optimisation of the current frame against its matched points; outliers are
    /// unmatched. Returns the inlier count.
    pub(super) fn optimise_current(&mut self) -> usize {
        let s = &mut self.scratch;
        s.obs.clear();
        s.obs_kp.clear();
        for (i, mp) in self.cur.points.iter().enumerate() {
            let Some(mp) = mp else { continue };
            let Some(p) = self.map.points.get(mp) else {
                continue;
            };
            let kp = &self.cur.keypoints[i];
            s.obs.push(PoseObs {
                point: p.pos,
                px: Point2::new(kp.x as f64, kp.y as f64),
                inv_sigma2: self.pyramid.inv_sigma2(kp.octave),
            });
            s.obs_kp.push(i);
        }
        s.outl.clear();
        s.outl.resize(s.obs.len(), false);
        let n = optimize_pose_with(
            &self.camera,
            &mut self.cur.tcw,
            &s.obs,
            &mut s.outl,
            &self.priors,
        );
        for (k, &i) in s.obs_kp.iter().enumerate() {
            self.cur.outlier[i] = false;
            if s.outl[k] {
                self.cur.points[i] = None;
            }
        }
        for i in 0..self.cur.len() {
            if self.cur.points[i].is_some_and(|m| !self.map.points.contains_key(&m)) {
                self.cur.points[i] = None;
            }
        }
        n
    }

    /// The CAN step factor on the current frame's centre (`can_tracking_prior`): from the
    /// last frame's centre along the motion model's step, when that frame was tracked on
    /// this map (a velocity exists), the map is metric from CAN, the car moved, and the
    /// motion model's step is at least `CAN_PRIOR_MIN_MODEL_STEP` of CAN's (below, its
    /// direction is noise: a car pulling away).
    fn can_pose_prior(&self) -> Option<CentrePrior> {
        if !(self.cfg.can_tracking_prior
            && self.metric
            && self.cfg.metric_scale == MetricScale::CanSpeed)
        {
            return None;
        }
        let v = self.velocity.as_ref()?;
        let (t0, t1) = (self.last.t_ns, self.cur.t_ns);
        if t1 <= t0 || (t1 - t0) as f64 / 1e9 > CAN_PRIOR_MAX_DT_S {
            return None;
        }
        let d = self.speed.distance(t0, t1)?;
        if d.is_nan() || d < CAN_PRIOR_MIN_DIST_M {
            return None;
        }
        self.step_prior(v, d, &self.can_distance_config())
    }

    /// The steady-speed factor on the current frame's centre (`speed_tracking_prior_rel`,
    /// `speed_prior`): from the last frame's centre along the motion model's step, the
    /// speed of the last frames times the time since the last one, while the map has no
    /// metric scale and the last frame was tracked on it.
    fn speed_pose_prior(&self) -> Option<CentrePrior> {
        let rel = self.cfg.speed_tracking_prior_rel;
        if rel.is_nan() || rel <= 0.0 || self.metric {
            return None;
        }
        let v = self.velocity.as_ref()?;
        let speed = self.centres.speed(self.last.t_ns, self.map.id)?;
        let d = speed * (self.cur.t_ns - self.last.t_ns) as f64 / 1e9;
        let cfg = super::distance_prior::DistancePriorConfig {
            rel_sigma: rel,
            abs_sigma_m: super::speed_prior::ABS_SIGMA,
            min_dist: 0.0,
            within_samples: false,
        };
        self.step_prior(v, d, &cfg)
    }

    /// A step factor of length `d` from the last frame's centre along the motion model's
    /// (velocity `v`) step; none when that step is under `CAN_PRIOR_MIN_MODEL_STEP` of `d`
    /// (its direction is noise: a car pulling away).
    fn step_prior(
        &self,
        v: &nalgebra::Isometry3<f64>,
        d: f64,
        cfg: &super::distance_prior::DistancePriorConfig,
    ) -> Option<CentrePrior> {
        let c0 = centre(&self.last.tcw);
        let step = centre(&(v * self.last.tcw)) - c0;
        let len = step.norm();
        if d.is_nan() || d < 0.0 || len.is_nan() || len < CAN_PRIOR_MIN_MODEL_STEP * d {
            return None;
        }
        CentrePrior::new(c0, step, d, cfg)
    }

    /// Local map tracking; `th` widens the search window. `true` when enough inliers.
    pub(super) fn track_local_map(&mut self, th: f64) -> bool {
        self.update_local_map();
        let s = &mut self.scratch;
        s.cands.clear();
        s.matched.clear();
        s.matched.extend(self.cur.points.iter().flatten().copied());
        s.matched.sort_unstable();
        s.matched.dedup();
        for mp in &s.local_mps {
            if s.matched.binary_search(mp).is_ok() {
                continue;
            }
            let Some(p) = self.map.points.get_mut(mp) else {
                continue;
            };
            if let Some((px, level, view_cos)) =
                Map::in_frustum(p, &self.cur.tcw, &self.camera, &self.pyramid, VIEW_COS_MIN)
            {
                p.visible += 1;
                s.cands.push(Candidate {
                    mp: *mp,
                    px,
                    level,
                    view_cos,
                });
            }
        }
        for mp in &s.matched {
            if let Some(p) = self.map.points.get_mut(mp) {
                p.visible += 1;
            }
        }
        let recently_relocalised = self
            .last_reloc_frame
            .is_some_and(|f| self.frame_index < f + 2);
        let th = if recently_relocalised {
            th.max(RELOC_WINDOW_FACTOR)
        } else {
            th
        };
        let cands = std::mem::take(&mut self.scratch.cands);
        search_local(
            &mut self.cur,
            &cands,
            &self.map,
            &self.pyramid,
            th,
            &mut self.scratch.idx,
        );
        self.scratch.cands = cands;
        self.refine_matches();
        let n = self.optimise_current();
        tracing::trace!(
            "{} frame {}: local map {} kfs {} pts {} cands -> {n} inliers (ref kf {:?})",
            self.name,
            self.frame_index - 1,
            self.scratch.local_kfs.len(),
            self.scratch.local_mps.len(),
            self.scratch.cands.len(),
            self.ref_kf
        );
        for mp in self.cur.points.iter().flatten() {
            if let Some(p) = self.map.points.get_mut(mp) {
                p.found += 1;
            }
        }
        let need = if self
            .last_reloc_frame
            .is_some_and(|f| self.frame_index < f + RELOC_GRACE_FRAMES)
        {
            self.cfg.min_inliers_after_reloc
        } else {
            self.cfg.min_inliers
        };
        n >= need
    }

    /// Local keyframes: observers of the current matches plus their best covisibles; the
    /// reference keyframe becomes the one sharing most points. Local points: theirs.
    fn update_local_map(&mut self) {
        // Every buffer is scratch reused across frames (no allocation after warm-up); the
        // sort + run-length count visits keyframes in id order, as a BTreeMap would, so the
        // window and the reference keyframe are deterministic.
        let s = &mut self.scratch;
        s.kf_votes.clear();
        for mp in self.cur.points.iter().flatten() {
            if let Some(p) = self.map.points.get(mp) {
                s.kf_votes.extend(p.obs.keys().copied());
            }
        }
        if s.kf_votes.is_empty() {
            // No matches yet (prediction fallback): the reference keyframe seeds the window.
            if let Some(kf) = self.ref_kf.filter(|k| self.map.keyframes.contains_key(k)) {
                s.kf_votes.push(kf);
            }
        }
        s.kf_votes.sort_unstable();
        s.local_kfs.clear();
        s.kf_taken.clear();
        let mut best: Option<(u32, KfId)> = None;
        let mut i = 0;
        while i < s.kf_votes.len() {
            let kf = s.kf_votes[i];
            let mut j = i;
            while j < s.kf_votes.len() && s.kf_votes[j] == kf {
                j += 1;
            }
            let c = (j - i) as u32;
            if best.is_none_or(|b| c > b.0) {
                best = Some((c, kf));
            }
            s.local_kfs.push(kf);
            s.kf_taken.insert(kf);
            i = j;
        }
        let n_first = s.local_kfs.len();
        for f in 0..n_first {
            if s.kf_taken.len() >= MAX_LOCAL_KFS {
                break;
            }
            if let Some(k) = self.map.keyframes.get(&s.local_kfs[f]) {
                k.best_covisible_into(LOCAL_NEIGHBOURS, &mut s.covis_pairs, &mut s.covis);
                for &n in &s.covis {
                    if s.kf_taken.insert(n) {
                        s.local_kfs.push(n);
                    }
                }
                if let Some(p) = k.parent {
                    if s.kf_taken.insert(p) {
                        s.local_kfs.push(p);
                    }
                }
            }
        }
        if let Some((_, kf)) = best {
            self.ref_kf = Some(kf);
        }
        s.local_mps.clear();
        for kf in &s.local_kfs {
            if let Some(k) = self.map.keyframes.get(kf) {
                s.local_mps.extend(k.points.iter().flatten().copied());
            }
        }
        // Sorted and unique, as the BTreeSet it replaces gave them.
        s.local_mps.sort_unstable();
        s.local_mps.dedup();
    }

    /// After a good pose: velocity, keyframe decision, local mapping, the car's orientation.
    pub(super) fn after_tracking(&mut self) {
        self.after_tracking_map();
        if self.cfg.speed_tracking_prior_rel > 0.0 || self.cfg.speed_distance_prior_rel > 0.0 {
            self.centres
                .push(self.cur.t_ns, self.map.id, centre(&self.cur.tcw));
        }
        if self.cfg.speed_distance_prior_rel > 0.0 && !self.metric {
            if let Some(v) = self.centres.steady_speed(
                self.cur.t_ns,
                self.map.id,
                &super::speed_prior::SteadyGate::default(),
            ) {
                self.map_speed.push(self.cur.t_ns, v);
            }
        }
        if self.cfg.cabin_tracking_prior_deg > 0.0 {
            match self.cabin.at(self.cur.t_ns) {
                Some((map, r_c)) => self.car.push(
                    self.cur.t_ns,
                    map,
                    self.map.id,
                    &r_c,
                    &self.cur.tcw.rotation,
                ),
                None => self.car.clear(),
            }
        }
    }

    fn after_tracking_map(&mut self) {
        self.velocity = Some(super::optimizer::renormalize(
            &(self.cur.tcw * self.last.tcw.inverse()),
        ));
        if !self.mapping_busy() && self.need_keyframe() {
            let kf = self.map.add_keyframe(&self.cur);
            if let Some(p) = self.patch.as_mut() {
                p.keep_for_keyframe(&self.map, kf, false);
            }
            tracing::trace!(
                "{} frame {}: keyframe {kf}",
                self.name,
                self.frame_index - 1
            );
            self.stats.keyframes += 1;
            self.last_kf_frame = self.frame_index;
            let cfg = self.local_mapping_config();
            // The speeds of `cfg.distance_prior`: CAN's on a metric map, else the steady ones.
            let speed = if self.metric {
                &self.speed
            } else {
                &self.map_speed
            };
            self.ref_kf = Some(kf);
            let job = match self.mapping_thread.as_ref() {
                Some(_) => self.mapper.process_front(
                    &mut self.map,
                    kf,
                    &self.camera,
                    &self.pyramid,
                    &cfg,
                    speed,
                    &self.cabin,
                    true,
                ),
                None => {
                    self.mapper.process(
                        &mut self.map,
                        kf,
                        &self.camera,
                        &self.pyramid,
                        &cfg,
                        speed,
                        &self.cabin,
                    );
                    None
                }
            };
            self.stats.cabin_rotation_factors = self.mapper.cabin_rotation_factors;
            self.stats.distance_factors = self.mapper.distance_factors;
            let mut left = None;
            if let (Some(job), Some(th)) = (job, self.mapping_thread.as_mut()) {
                let frame = self.frame_index;
                left = th.submit(Box::new(job), frame).err();
            }
            if let Some(mut job) = left {
                // The worker is gone: run the job here.
                super::local_mapping::run_job(&self.camera, &self.pyramid, &mut job);
                self.finish_job(&mut job);
            } else if self.mapping_thread.is_some() && !self.mapping_busy() {
                // Nothing handed off: finish the keyframe here.
                self.mapper.process_back(&mut self.map, kf, &cfg);
            }
            // Local BA may have moved the keyframe: the frame follows it.
            if let Some(k) = self.map.keyframes.get(&kf) {
                self.cur.tcw = k.tcw;
                for (i, p) in self.cur.points.iter_mut().enumerate() {
                    *p = k.points.get(i).copied().flatten();
                }
            }
        }
        if self
            .ref_kf
            .is_some_and(|k| !self.map.keyframes.contains_key(&k))
        {
            self.ref_kf = self.map.keyframes.keys().next_back().copied();
        }
    }

    /// ORB-SLAM's monocular keyframe rules, then, with `keyframe_min_baseline_ratio`, a
    /// baseline to the reference keyframe while tracking holds.
    fn need_keyframe(&mut self) -> bool {
        let since = self.frame_index.saturating_sub(self.last_kf_frame);
        if self
            .last_reloc_frame
            .is_some_and(|f| self.frame_index < f + self.cfg.keyframe_max_frames as u64)
            && self.map.keyframes.len() > self.cfg.keyframe_max_frames as usize
        {
            return false;
        }
        // ORB-SLAM uses 3 observations once the map has more than two keyframes; without its
        // neighbour fusion our points gather fewer observations, so 2 is the equivalent.
        let min_obs = KF_REF_MIN_OBS;
        let n_ref = self
            .ref_kf
            .and_then(|k| self.map.keyframes.get(&k))
            .map(|k| k.tracked_points(&self.map, min_obs))
            .unwrap_or(0);
        let inliers = self.cur.inliers();
        let c1a = since >= self.cfg.keyframe_max_frames as u64;
        let c1b = since >= self.cfg.keyframe_min_frames as u64;
        let c2 =
            (inliers as f64) < self.cfg.keyframe_ratio * n_ref as f64 && inliers > KF_MIN_INLIERS;
        if !((c1a || c1b) && c2) {
            return false;
        }
        let min_ratio = self.cfg.keyframe_min_baseline_ratio;
        if min_ratio <= 0.0 || (inliers as f64) < KF_WEAK_TRACKING_RATIO * n_ref as f64 {
            return true;
        }
        // A keyframe too close to its reference keyframe to triangulate with it adds no
        // structure, only a bundle adjustment over a near-zero baseline, whose result the
        // frame then follows (a head still in front of the cabin: a keyframe every other
        // frame, each culled, the pose zig-zagging ±0.2° frame to frame).
        let Some(k) = self.ref_kf.and_then(|k| self.map.keyframes.get(&k)) else {
            return true;
        };
        let Some(depth) = k.median_depth_with(&self.map, &mut self.scratch.depths) else {
            return true;
        };
        let baseline = (self.cur.tcw.inverse().translation.vector - k.center()).norm();
        baseline >= min_ratio * depth
    }
}
