//! The branch's trajectory on its final map, as ORB-SLAM3 saves it (`SaveTrajectoryTUM`):
//! each tracked frame is kept as its pose relative to its reference keyframe, and when the
//! run ends (or the map is replaced) it is re-expressed on that keyframe's final pose, after
//! every local bundle adjustment, culling and rescale that came later. A frame tracked
//! shortly after initialisation, on a two-keyframe map, so gets the benefit of the map the
//! branch built afterwards; the pose the renderer used at the frame's time is the online one
//! (`TrackOutput::pose`, written to `intra.online.tum` / `extra.online.tum`).
//!
//! Beyond ORB-SLAM3, a frame's pose can also be re-solved against the final positions of
//! the map points it tracked ([`FinalTrajectory::enable_refinement`]): a keyframe-relative
//! pose carries the error of the young map the frame was tracked against, which later
//! bundle adjustments move the points away from. Each frame keeps its inlier observations
//! (map point, pixel, level; 16 bytes each) until it is refined, `delay_s` after it was
//! tracked or when its map is resolved, whichever comes first, so the memory is bounded by
//! the delay. A rotation-only frame from before the map (`rotation_only_before_init`) joins
//! with its matches to the map's first keyframe ([`FinalTrajectory::record_observed`]), so
//! it is re-solved as a 6-DoF pose. A frame is re-solved on whatever of its points survive,
//! down to [`REFINE_MIN_POINTS`]: culling removes about half of a young map's points, and
//! those it keeps are the ones later bundle adjustments placed. The map's first keyframe,
//! which every bundle adjustment holds fixed as the map's gauge, is re-solved on its own
//! observations as they are then ([`FinalTrajectory::record_keyframe`]): its pose is the
//! two-view reconstruction's, while the points it sees move with every later BA. Each
//! re-solve has a second pass on the matches within the χ² bound of its residuals' own
//! robust scale ([`CHI2_2DOF`]). Measured on the cabin: see
//! `BranchConfig::final_pose_refinement_s`.

use super::frame::{Frame, ScalePyramid};
use super::map::{KfId, Map, MpId};
use super::optimizer::{optimize_pose, PoseObs, CHI2_2DOF};
use crate::features::Keypoint;
use crate::geometry::{Camera, Pose, Trajectory};
use nalgebra::{Isometry3, Point2, Vector3};
use std::collections::VecDeque;

/// Least surviving map points (and inliers after the re-solve) to refine a frame, as the
/// tracker's own least inliers (ORB-SLAM: 30).
const REFINE_MIN_POINTS: usize = 30;
/// Least bound of the re-solve's second pass, pixels (below it a residual is noise at any
/// scale). That pass drops the observations farther from their projection than the χ²
/// bound ([`CHI2_2DOF`]) of the residuals' own robust scale and solves the pose again.
/// The first pass classifies against the detector's σ per pyramid level (1 px at
/// level 0), but the cabin's matches are patch-aligned to about 0.2 px: a few matches
/// 2–5 px off (against the ground truth's projection of their final points) stayed
/// inliers and pulled the pose along its weak direction (a rotation about a point at
/// the cabin's depth with its matching translation; seed-10 highway, session 27).
const ROBUST_MIN_PX: f64 = 0.5;
/// Median of a 2-D Gaussian residual's norm in units of its per-axis σ: √(2 ln 2).
const MEDIAN_NORM_PER_SIGMA: f64 = 1.177_410_022_515_474_7;

/// Where one tracked frame is anchored.
#[derive(Clone, Copy, Debug)]
enum Anchor {
    /// Relative to keyframe `kf` of the current map: `tcw_frame · tcw_kf⁻¹`, recorded when
    /// the map's [`Map::scale_applied`] was `scale_at`.
    Keyframe {
        kf: KfId,
        t_c_kf: Isometry3<f64>,
        scale_at: f64,
    },
    /// Final camera→frame pose (re-expressed, or online when no keyframe could anchor it).
    Resolved(Pose),
}

impl Anchor {
    /// A keyframe anchor on `map` as it is now: the keyframe, its world→camera pose, and
    /// the frame's world→camera pose re-expressed on it (the relative translation scaled by
    /// every rescale since the frame was recorded). `None` for a resolved anchor, a
    /// keyframe `map` cannot place, or an unusable scale.
    fn on_map(&self, map: &Map) -> Option<(KfId, Isometry3<f64>, Isometry3<f64>)> {
        let Anchor::Keyframe {
            kf,
            t_c_kf,
            scale_at,
        } = *self
        else {
            return None;
        };
        if !(scale_at > 0.0 && map.scale_applied > 0.0) {
            return None;
        }
        let kf_tcw = map.final_tcw(kf)?;
        let mut rel = t_c_kf;
        rel.translation.vector *= map.scale_applied / scale_at;
        Some((kf, kf_tcw, rel * kf_tcw))
    }
}

/// One tracked frame.
#[derive(Clone, Copy, Debug)]
struct Record {
    t_ns: i64,
    anchor: Anchor,
    /// The pose computed at the frame's time (camera→frame), the fallback.
    online: Pose,
    /// Its observations: `count` of them from the global observation index `first`.
    first: u64,
    count: u32,
    /// The record is its anchor keyframe's own frame, re-solved on that keyframe's
    /// observations as they are when it is refined ([`FinalTrajectory::record_keyframe`]).
    own_kf: bool,
}

/// One inlier observation of a tracked frame, kept until the frame is refined.
#[derive(Clone, Copy, Debug)]
struct Obs {
    mp: MpId,
    x: f32,
    y: f32,
    octave: u8,
}

/// What re-solving a frame needs.
#[derive(Clone, Debug)]
struct Refinement {
    camera: Camera,
    pyramid: ScalePyramid,
    delay_ns: i64,
}

/// Per-frame anchors of one branch's trajectory (one small record per tracked frame).
#[derive(Debug, Default)]
pub struct FinalTrajectory {
    records: Vec<Record>,
    /// Records before this index are resolved (they belong to maps already replaced).
    resolved_upto: usize,
    /// Records before this index hold no observations any more (refined, or resolved).
    refined_upto: usize,
    /// Observations of the records from `refined_upto` on; `obs[0]` has global index
    /// `obs_base`.
    obs: VecDeque<Obs>,
    obs_base: u64,
    refinement: Option<Refinement>,
    scratch: Vec<PoseObs>,
    outlier: Vec<bool>,
    /// Residual norms of the re-solve's inliers (second pass).
    residuals: Vec<f64>,
    refined: u64,
}

impl FinalTrajectory {
    /// Re-solve each frame's pose against its map points' positions `delay_s` after it was
    /// tracked, or when its map is resolved if that comes first (module doc).
    pub fn enable_refinement(&mut self, camera: &Camera, pyramid: &ScalePyramid, delay_s: f64) {
        self.refinement = Some(Refinement {
            camera: camera.clone(),
            pyramid: pyramid.clone(),
            delay_ns: (delay_s.max(0.0) * 1e9) as i64,
        });
    }

    /// Frames whose pose was re-solved so far.
    pub fn refined(&self) -> u64 {
        self.refined
    }

    /// Observations held for frames not yet refined (bounded by the refinement's delay).
    pub fn pending_observations(&self) -> usize {
        self.obs.len()
    }

    /// Records a frame tracked at `t_ns` with pose `tcw` on `map`, against its reference
    /// keyframe `ref_kf` (the online pose alone when there is none).
    pub fn record(&mut self, t_ns: i64, map: &Map, tcw: &Isometry3<f64>, ref_kf: Option<KfId>) {
        let online = tcw.inverse();
        let anchor = match ref_kf.and_then(|k| map.keyframes.get(&k)) {
            Some(kf) => Anchor::Keyframe {
                kf: kf.id,
                t_c_kf: tcw * kf.tcw.inverse(),
                scale_at: map.scale_applied,
            },
            None => Anchor::Resolved(online),
        };
        self.records.push(Record {
            t_ns,
            anchor,
            online,
            first: self.obs_base + self.obs.len() as u64,
            count: 0,
            own_kf: false,
        });
    }

    /// [`FinalTrajectory::record`] of keyframe `kf`'s own frame, to be re-solved (when
    /// refinement is on) on the keyframe's observations as they are then: for the map's
    /// first keyframe, which every bundle adjustment holds fixed as the map's gauge, so
    /// that its pose stays what the two-view reconstruction gave it while the points it
    /// sees move (and more are added) with every later BA.
    pub fn record_keyframe(&mut self, t_ns: i64, map: &Map, tcw: &Isometry3<f64>, kf: KfId) {
        self.record(t_ns, map, tcw, Some(kf));
        if self.refinement.is_some() {
            if let Some(r) = self.records.last_mut() {
                r.own_kf = matches!(r.anchor, Anchor::Keyframe { .. });
            }
        }
    }

    /// [`FinalTrajectory::record`] of a tracked `frame` with, when refinement is on, its
    /// inlier observations; then refines the frames older than the refinement's delay.
    pub fn record_frame(&mut self, map: &Map, frame: &Frame, ref_kf: Option<KfId>) {
        let inliers = frame
            .points
            .iter()
            .zip(&frame.outlier)
            .zip(&frame.keypoints)
            .filter_map(|((mp, out), kp)| match (mp, out) {
                (Some(mp), false) => Some((*mp, *kp)),
                _ => None,
            });
        self.record_observed(frame.t_ns, map, &frame.tcw, ref_kf, inliers);
        if let Some(delay_ns) = self.refinement.as_ref().map(|r| r.delay_ns) {
            self.refine_until(map, frame.t_ns.saturating_sub(delay_ns));
        }
    }

    /// [`FinalTrajectory::record`] with the frame's observations `(map point, keypoint)`,
    /// kept (when refinement is on) to re-solve its pose later; refines nothing now. For
    /// frames recorded after their time, as a rotation-only frame once the map exists.
    pub fn record_observed(
        &mut self,
        t_ns: i64,
        map: &Map,
        tcw: &Isometry3<f64>,
        ref_kf: Option<KfId>,
        obs: impl IntoIterator<Item = (MpId, Keypoint)>,
    ) {
        self.record(t_ns, map, tcw, ref_kf);
        if self.refinement.is_none() {
            return;
        }
        let before = self.obs.len();
        self.obs.extend(obs.into_iter().map(|(mp, kp)| Obs {
            mp,
            x: kp.x,
            y: kp.y,
            octave: kp.octave,
        }));
        if let Some(r) = self.records.last_mut() {
            r.count = (self.obs.len() - before) as u32;
        }
    }

    /// Refines the records tracked at or before `t_ns` not refined yet, and frees their
    /// observations.
    fn refine_until(&mut self, map: &Map, t_ns: i64) {
        while let Some(r) = self.records.get(self.refined_upto) {
            if r.t_ns > t_ns {
                break;
            }
            self.refine_record(map, self.refined_upto);
            let r = self.records[self.refined_upto];
            let end = (r.first + r.count as u64).saturating_sub(self.obs_base) as usize;
            self.obs.drain(..end.min(self.obs.len()));
            self.obs_base = self.obs_base.max(r.first + r.count as u64);
            self.refined_upto += 1;
        }
    }

    /// Re-solves record `i`'s pose against `map`'s points, starting from its
    /// keyframe-relative pose; kept as it is when too few of its points survive or the
    /// solve keeps too few inliers.
    fn refine_record(&mut self, map: &Map, i: usize) {
        let Some(ref_) = self.refinement.as_ref() else {
            return;
        };
        let r = self.records[i];
        if r.count == 0 && !r.own_kf {
            return;
        }
        let Some((kf, kf_tcw, mut tcw)) = r.anchor.on_map(map) else {
            return;
        };
        self.scratch.clear();
        if r.own_kf {
            let Some(k) = map.keyframes.get(&kf) else {
                return;
            };
            for (mp, kp) in k.points.iter().zip(&k.keypoints) {
                if let Some(p) = mp.and_then(|mp| map.points.get(&mp)) {
                    let o = pose_obs(&ref_.pyramid, p.pos, kp.x, kp.y, kp.octave);
                    self.scratch.push(o);
                }
            }
        } else {
            let start = r.first.saturating_sub(self.obs_base) as usize;
            let end = (start + r.count as usize).min(self.obs.len());
            for o in self.obs.range(start.min(end)..end) {
                if let Some(p) = map.points.get(&o.mp) {
                    let o = pose_obs(&ref_.pyramid, p.pos, o.x, o.y, o.octave);
                    self.scratch.push(o);
                }
            }
        }
        // Too few points left to re-solve on (however many of its points were culled: the
        // points of a young map that culling keeps are the ones later BAs placed well).
        if self.scratch.len() < REFINE_MIN_POINTS {
            return;
        }
        self.outlier.clear();
        self.outlier.resize(self.scratch.len(), false);
        let mut inliers = optimize_pose(&ref_.camera, &mut tcw, &self.scratch, &mut self.outlier);
        if inliers >= REFINE_MIN_POINTS
            && keep_within_robust_scale(
                &ref_.camera,
                &tcw,
                &mut self.scratch,
                &self.outlier,
                &mut self.residuals,
            )
            && self.scratch.len() >= REFINE_MIN_POINTS
        {
            self.outlier.clear();
            self.outlier.resize(self.scratch.len(), false);
            inliers = optimize_pose(&ref_.camera, &mut tcw, &self.scratch, &mut self.outlier);
        }
        let finite = tcw.translation.vector.iter().all(|v| v.is_finite())
            && tcw.rotation.coords.iter().all(|v| v.is_finite());
        if inliers >= REFINE_MIN_POINTS && finite {
            self.records[i].anchor = Anchor::Keyframe {
                kf,
                t_c_kf: tcw * kf_tcw.inverse(),
                scale_at: map.scale_applied,
            };
            self.refined += 1;
        }
    }

    /// Drops the records from time `t_ns` on that are not resolved yet, with their
    /// observations: their map was replaced by one they will be recorded on again
    /// (`slam::provisional`).
    pub fn discard_from(&mut self, t_ns: i64) {
        let k = self.records[self.resolved_upto..]
            .iter()
            .position(|r| r.t_ns >= t_ns)
            .map_or(self.records.len(), |i| self.resolved_upto + i);
        if k >= self.records.len() {
            return;
        }
        if k < self.refined_upto {
            // Every observation held belongs to a record from `refined_upto` on.
            self.obs_base += self.obs.len() as u64;
            self.obs.clear();
            self.refined_upto = k;
        } else {
            let keep = self.records[k].first.saturating_sub(self.obs_base) as usize;
            self.obs.truncate(keep);
        }
        self.records.truncate(k);
    }

    /// Re-expresses every frame recorded since the last call on `map`'s keyframes as they
    /// are now (refining first those not refined yet). Call it before the map is replaced
    /// and when the run ends.
    pub fn resolve(&mut self, map: &Map) {
        self.refine_until(map, i64::MAX);
        for r in &mut self.records[self.resolved_upto..] {
            if let Anchor::Resolved(_) = r.anchor {
                continue;
            }
            let pose = r
                .anchor
                .on_map(map)
                .map(|(_, _, tcw)| tcw.inverse())
                .filter(|p| p.translation.vector.iter().all(|v| v.is_finite()))
                .unwrap_or(r.online);
            r.anchor = Anchor::Resolved(pose);
        }
        self.resolved_upto = self.records.len();
    }

    /// The trajectory: resolved frames on their final keyframes, the rest (not yet
    /// resolved) at their online poses.
    pub fn trajectory(&self) -> Trajectory {
        let mut t = Trajectory {
            stamps: Vec::with_capacity(self.records.len()),
            poses: Vec::with_capacity(self.records.len()),
        };
        for r in &self.records {
            let pose = match r.anchor {
                Anchor::Resolved(p) => p,
                Anchor::Keyframe { .. } => r.online,
            };
            t.push(r.t_ns as f64 * 1e-9, pose);
        }
        t
    }
}

/// The pose-only factor of a point at `point` seen at pixel (`x`, `y`) on pyramid level
/// `octave`.
fn pose_obs(pyramid: &ScalePyramid, point: Vector3<f64>, x: f32, y: f32, octave: u8) -> PoseObs {
    PoseObs {
        point,
        px: Point2::new(x as f64, y as f64),
        inv_sigma2: pyramid.inv_sigma2(octave),
    }
}

/// Pixel distance of an observation from its point's projection under `tcw`.
fn residual_px(camera: &Camera, tcw: &Isometry3<f64>, o: &PoseObs) -> Option<f64> {
    let pc = tcw * nalgebra::Point3::from(o.point);
    if pc.z <= 0.0 {
        return None;
    }
    camera.project(&pc.coords).map(|px| (px - o.px).norm())
}

/// Keeps in `obs` the first pass's inliers within the χ² bound of their residuals' robust
/// scale ([`CHI2_2DOF`], [`ROBUST_MIN_PX`]); returns whether it dropped any. `residuals`
/// is scratch: each observation's residual (∞ for an outlier or a point behind the
/// camera), then the finite ones again, for their median.
fn keep_within_robust_scale(
    camera: &Camera,
    tcw: &Isometry3<f64>,
    obs: &mut Vec<PoseObs>,
    outlier: &[bool],
    residuals: &mut Vec<f64>,
) -> bool {
    let n = obs.len();
    residuals.clear();
    residuals.extend(obs.iter().enumerate().map(|(i, o)| match outlier.get(i) {
        Some(false) => residual_px(camera, tcw, o).unwrap_or(f64::INFINITY),
        _ => f64::INFINITY,
    }));
    for i in 0..n {
        if residuals[i].is_finite() {
            residuals.push(residuals[i]);
        }
    }
    let finite = &mut residuals[n..];
    if finite.is_empty() {
        return false;
    }
    let mid = finite.len() / 2;
    let (_, median, _) = finite.select_nth_unstable_by(mid, f64::total_cmp);
    let sigma = *median / MEDIAN_NORM_PER_SIGMA;
    let bound = (CHI2_2DOF.sqrt() * sigma).max(ROBUST_MIN_PX);
    let mut k = 0;
    obs.retain(|_| {
        let keep = residuals[k] <= bound;
        k += 1;
        keep
    });
    obs.len() < n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::frame::Frame;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn pose(x: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.2, -0.1),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw),
        )
    }

    fn map_with_keyframes(tcws: &[Isometry3<f64>]) -> (Map, Vec<KfId>) {
        let mut map = Map::new(3);
        let mut ids = Vec::new();
        for t in tcws {
            let f = Frame {
                tcw: *t,
                ..Frame::default()
            };
            ids.push(map.add_keyframe(&f));
        }
        (map, ids)
    }

    #[test]
    fn a_frame_follows_its_keyframe_after_it_moves() {
        let (mut map, ids) = map_with_keyframes(&[pose(0.0, 0.0)]);
        let frame_tcw = pose(0.3, 0.1);
        let mut ft = FinalTrajectory::default();
        ft.record(5, &map, &frame_tcw, Some(ids[0]));
        // A bundle adjustment moves the keyframe by a known correction.
        let corr = pose(0.05, -0.02);
        let kf = map.keyframes.get_mut(&ids[0]).unwrap();
        kf.tcw *= corr;
        ft.resolve(&map);
        let t = ft.trajectory();
        assert_eq!(t.len(), 1);
        let want = (frame_tcw * corr).inverse();
        assert!((t.poses[0].translation.vector - want.translation.vector).norm() < 1e-12);
        assert!(t.poses[0].rotation.angle_to(&want.rotation) < 1e-12);
        assert_eq!(t.stamps[0], 5e-9);
    }

    #[test]
    fn a_rescale_scales_the_relative_translation_and_a_culled_keyframe_chains_to_its_parent() {
        let (mut map, ids) = map_with_keyframes(&[pose(0.0, 0.0), pose(0.4, 0.2)]);
        map.keyframes.get_mut(&ids[1]).unwrap().parent = Some(ids[0]);
        let frame_tcw = pose(0.5, 0.25);
        let mut ft = FinalTrajectory::default();
        ft.record(1, &map, &frame_tcw, Some(ids[1]));
        // Ground truth: the whole map (and so the frame) scaled by 2 about the origin.
        let twc_before = frame_tcw.inverse();
        map.rescale(2.0);
        map.erase_keyframe(ids[1]);
        assert!(map.erased.contains_key(&ids[1]));
        ft.resolve(&map);
        let got = ft.trajectory().poses[0];
        assert!((got.translation.vector - 2.0 * twc_before.translation.vector).norm() < 1e-12);
        assert!(got.rotation.angle_to(&twc_before.rotation) < 1e-12);
    }

    #[test]
    fn without_a_keyframe_the_online_pose_is_kept() {
        let (map, _) = map_with_keyframes(&[pose(0.0, 0.0)]);
        let mut ft = FinalTrajectory::default();
        let tcw = pose(1.0, 0.3);
        ft.record(1, &map, &tcw, None);
        ft.record(2, &map, &tcw, Some(999));
        // Not yet resolved: online poses.
        assert_eq!(ft.trajectory().poses[1], tcw.inverse());
        let empty = Map::new(4);
        ft.resolve(&empty);
        let t = ft.trajectory();
        assert_eq!(t.len(), 2);
        assert_eq!(t.poses[0], tcw.inverse());
        assert_eq!(t.poses[1], tcw.inverse());
    }

    #[test]
    fn discarded_records_leave_with_their_observations_and_resolved_ones_stay() {
        let truth = pose(0.04, 0.05);
        let (map, camera, mut frame, _) = scene(64, &truth);
        let kf = map.keyframes.keys().next().copied().unwrap_or_default();
        let mut ft = FinalTrajectory::default();
        ft.enable_refinement(&camera, &ScalePyramid::new(1.2, 8), 10.0);
        // One frame of an earlier map, resolved; three of the current one, with 64
        // observations each.
        ft.record(1, &map, &truth, Some(kf));
        ft.resolve(&map);
        for t in 2..5 {
            frame.t_ns = t;
            ft.record_frame(&map, &frame, Some(kf));
        }
        assert_eq!(ft.pending_observations(), 3 * 64);
        // From t = 3 on: two records and their observations go.
        ft.discard_from(3);
        assert_eq!(ft.trajectory().len(), 2);
        assert_eq!(ft.pending_observations(), 64);
        // A resolved record is never discarded.
        ft.discard_from(0);
        assert_eq!(ft.trajectory().len(), 1);
        assert_eq!(ft.pending_observations(), 0);
        // Recorded again, the frames are refined on their own observations.
        for t in 3..5 {
            frame.t_ns = t;
            ft.record_frame(&map, &frame, Some(kf));
        }
        assert_eq!(ft.pending_observations(), 2 * 64);
        ft.resolve(&map);
        assert_eq!(ft.refined(), 2);
        let t = ft.trajectory();
        assert_eq!(t.stamps.len(), 3);
        let want = truth.inverse();
        assert!((t.poses[2].translation.vector - want.translation.vector).norm() < 1e-6);
    }

    /// A keyframe at the origin seeing `n` points at 1–3 m, a camera, and a frame at
    /// `truth` that sees every point at its exact projection.
    fn scene(n: usize, truth: &Isometry3<f64>) -> (Map, Camera, Frame, Vec<MpId>) {
        let camera = Camera::pinhole(480, 480, 240.0, 240.0, 239.5, 239.5);
        let pts: Vec<Vector3<f64>> = (0..n)
            .map(|i| {
                let (u, v) = ((i % 8) as f64 / 7.0 - 0.5, (i / 8) as f64 / 7.0 - 0.5);
                let z = 1.0 + 2.0 * ((i * 7) % 11) as f64 / 10.0;
                Vector3::new(u * z, v * z, z)
            })
            .collect();
        let project = |tcw: &Isometry3<f64>| -> Vec<crate::features::Keypoint> {
            pts.iter()
                .map(|p| {
                    let px = camera.project(&(tcw * nalgebra::Point3::from(*p)).coords);
                    let px = px.expect("in front of the camera by construction");
                    crate::features::Keypoint {
                        x: px.x as f32,
                        y: px.y as f32,
                        ..Default::default()
                    }
                })
                .collect()
        };
        let kf_frame = Frame {
            keypoints: project(&Isometry3::identity()),
            descriptors: vec![[0u8; crate::features::DESCRIPTOR_BYTES]; n],
            ..Frame::default()
        };
        let mut map = Map::new(0);
        let kf = map.add_keyframe(&kf_frame);
        let ids: Vec<MpId> = pts
            .iter()
            .enumerate()
            .filter_map(|(i, p)| map.add_point(*p, kf, i as u32))
            .collect();
        let frame = Frame {
            t_ns: 1,
            keypoints: project(truth),
            points: ids.iter().map(|&id| Some(id)).collect(),
            outlier: vec![false; n],
            tcw: *truth,
            ..Frame::default()
        };
        (map, camera, frame, ids)
    }

    #[test]
    fn a_refined_frame_lands_on_its_points_final_positions() {
        let truth = pose(0.04, 0.05);
        let (map, camera, mut frame, ids) = scene(64, &truth);
        // Tracked against a younger map: its pose came out 0.5° and 1 cm off.
        frame.tcw = pose(0.05, 0.05 + 0.5f64.to_radians());
        let pyramid = ScalePyramid::new(1.2, 8);
        let kf = Some(map.keyframes.keys().next().copied().unwrap_or_default());
        let mut plain = FinalTrajectory::default();
        plain.record_frame(&map, &frame, kf);
        let mut refined = FinalTrajectory::default();
        refined.enable_refinement(&camera, &pyramid, 3.0);
        refined.record_frame(&map, &frame, kf);
        // Held until the delay, or the resolve.
        assert_eq!(refined.pending_observations(), ids.len());
        plain.resolve(&map);
        refined.resolve(&map);
        assert_eq!(refined.pending_observations(), 0);
        assert_eq!(refined.refined(), 1);
        let want = truth.inverse();
        let got = refined.trajectory().poses[0];
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-6);
        assert!(got.rotation.angle_to(&want.rotation) < 1e-6);
        let kept = plain.trajectory().poses[0];
        assert!(kept.rotation.angle_to(&want.rotation) > 0.4f64.to_radians());
    }

    #[test]
    fn a_few_matches_off_by_pixels_are_dropped_by_the_second_pass() {
        let truth = pose(0.04, 0.05);
        let (map, camera, mut frame, _) = scene(64, &truth);
        // Six matches 2 px off in x: within the detector's χ² bound at level 0 (2.45 px),
        // far beyond the others' (exact) scale.
        for k in [3usize, 11, 19, 27, 35, 43] {
            frame.keypoints[k].x += 2.0;
        }
        let pyramid = ScalePyramid::new(1.2, 8);
        let kf = map.keyframes.keys().next().copied();
        // What the first pass alone gives.
        let mut obs: Vec<PoseObs> = frame
            .points
            .iter()
            .zip(&frame.keypoints)
            .filter_map(|(mp, kp)| {
                let p = map.points.get(&(*mp)?)?.pos;
                Some(pose_obs(&pyramid, p, kp.x, kp.y, kp.octave))
            })
            .collect();
        let mut first = truth;
        let mut outlier = vec![false; obs.len()];
        assert_eq!(optimize_pose(&camera, &mut first, &obs, &mut outlier), 64);
        let pulled = (first.inverse().translation.vector - truth.inverse().translation.vector)
            .norm()
            + first.rotation.angle_to(&truth.rotation);
        assert!(pulled > 1e-4, "{pulled}");
        let mut residuals = Vec::new();
        assert!(keep_within_robust_scale(
            &camera,
            &first,
            &mut obs,
            &outlier,
            &mut residuals
        ));
        // All six go (and a few exact ones, to f32 rounding, that the pulled pose misfits
        // by more than 0.5 px).
        assert!((50..=58).contains(&obs.len()), "{}", obs.len());
        assert!(obs
            .iter()
            .all(|o| residual_px(&camera, &truth, o).is_some_and(|r| r < 1e-3)));
        // The re-solve drops them and lands on the truth.
        let mut ft = FinalTrajectory::default();
        ft.enable_refinement(&camera, &pyramid, 3.0);
        ft.record_frame(&map, &frame, kf);
        ft.resolve(&map);
        let want = truth.inverse();
        let got = ft.trajectory().poses[0];
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-6);
        assert!(got.rotation.angle_to(&want.rotation) < 1e-6);
    }

    #[test]
    fn the_first_keyframe_is_re_solved_on_its_own_observations_after_the_points_move() {
        let (mut map, camera, _, ids) = scene(64, &Isometry3::identity());
        let kf0 = map.keyframes.keys().next().copied().unwrap_or_default();
        let pyramid = ScalePyramid::new(1.2, 8);
        let mut refined = FinalTrajectory::default();
        refined.enable_refinement(&camera, &pyramid, 3.0);
        refined.record_keyframe(0, &map, &Isometry3::identity(), kf0);
        let mut plain = FinalTrajectory::default();
        plain.record(0, &map, &Isometry3::identity(), Some(kf0));
        // Later bundle adjustments, the keyframe held fixed as the gauge, move every point
        // it sees by `m`: the pose its observations now give is camera→world `m`.
        let m = pose(0.03, 0.4f64.to_radians());
        for id in &ids {
            if let Some(p) = map.points.get_mut(id) {
                p.pos = m.transform_vector(&p.pos) + m.translation.vector;
            }
        }
        refined.resolve(&map);
        plain.resolve(&map);
        assert_eq!(refined.refined(), 1);
        let got = refined.trajectory().poses[0];
        assert!((got.translation.vector - m.translation.vector).norm() < 1e-6);
        assert!(got.rotation.angle_to(&m.rotation) < 1e-6);
        // Without it the frame keeps the fixed keyframe's pose.
        let kept = plain.trajectory().poses[0];
        assert!(kept.rotation.angle_to(&m.rotation) > 0.3f64.to_radians());
    }

    /// The final pose of a frame tracked 1 cm and 0.6° off `truth` when `culled` of its 64
    /// points are erased before the resolve, and the frames refined.
    fn refined_after_culling(culled: usize) -> (Pose, Pose, u64) {
        let truth = pose(0.04, 0.05);
        let (mut map, camera, mut frame, ids) = scene(64, &truth);
        frame.tcw = pose(0.05, 0.06);
        let kf = map.keyframes.keys().next().copied();
        let mut ft = FinalTrajectory::default();
        ft.enable_refinement(&camera, &ScalePyramid::new(1.2, 8), 3.0);
        ft.record_frame(&map, &frame, kf);
        for id in &ids[..culled] {
            map.erase_point(*id);
        }
        ft.resolve(&map);
        (ft.trajectory().poses[0], frame.tcw.inverse(), ft.refined())
    }

    #[test]
    fn a_frame_whose_points_were_culled_keeps_its_keyframe_pose() {
        // 24 points left, fewer than `REFINE_MIN_POINTS`.
        let (got, recorded, refined) = refined_after_culling(40);
        assert_eq!(refined, 0);
        assert!(got.rotation.angle_to(&recorded.rotation) < 1e-12);
    }

    #[test]
    fn a_frame_that_lost_most_of_its_points_is_refined_on_the_rest() {
        // 31 of 64 left: a young map's culling removes about as many.
        let (got, _, refined) = refined_after_culling(33);
        assert_eq!(refined, 1);
        let want = pose(0.04, 0.05).inverse();
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-6);
        assert!(got.rotation.angle_to(&want.rotation) < 1e-6);
    }

    #[test]
    fn observations_recorded_later_are_refined_like_a_tracked_frames() {
        // A rotation-only frame joins once the map exists: its matches as (point, keypoint).
        let truth = pose(0.04, 0.05);
        let (map, camera, frame, ids) = scene(64, &truth);
        let kf = map.keyframes.keys().next().copied();
        let mut ft = FinalTrajectory::default();
        ft.enable_refinement(&camera, &ScalePyramid::new(1.2, 8), 3.0);
        // Held at the origin, as a rotation-only pose is.
        let held = Isometry3::from_parts(nalgebra::Translation3::identity(), truth.rotation);
        let obs = ids.iter().copied().zip(frame.keypoints.iter().copied());
        ft.record_observed(frame.t_ns, &map, &held, kf, obs);
        assert_eq!(ft.pending_observations(), ids.len());
        ft.resolve(&map);
        assert_eq!(ft.refined(), 1);
        let got = ft.trajectory().poses[0];
        let want = truth.inverse();
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-6);
        // Without refinement nothing is kept and the held pose stays.
        let mut plain = FinalTrajectory::default();
        let obs = ids.iter().copied().zip(frame.keypoints.iter().copied());
        plain.record_observed(frame.t_ns, &map, &held, kf, obs);
        assert_eq!(plain.pending_observations(), 0);
        plain.resolve(&map);
        assert!(plain.trajectory().poses[0].translation.vector.norm() < 1e-12);
    }

    #[test]
    fn observations_are_held_only_for_the_delay() {
        let truth = pose(0.04, 0.05);
        let (map, camera, mut frame, ids) = scene(64, &truth);
        let kf = map.keyframes.keys().next().copied();
        let mut ft = FinalTrajectory::default();
        // 0.1 s at 30 FPS: the frame itself and the three before it.
        ft.enable_refinement(&camera, &ScalePyramid::new(1.2, 8), 0.1);
        let mut most = 0;
        for k in 0..30i64 {
            frame.t_ns = k * 33_333_333;
            ft.record_frame(&map, &frame, kf);
            most = most.max(ft.pending_observations());
        }
        assert_eq!(most, 4 * ids.len());
        assert_eq!(ft.refined(), 26);
        ft.resolve(&map);
        assert_eq!(ft.refined(), 30);
        assert_eq!(ft.pending_observations(), 0);
        for p in &ft.trajectory().poses {
            assert!(p.rotation.angle_to(&truth.inverse().rotation) < 1e-6);
        }
    }
}
