//! A keyframe's background mapping work ([`MappingJob`]): the deferred triangulation and the
//! local BA, built on the tracking thread, run anywhere ([`run_job`]), applied back to the
//! map ([`LocalMapper::apply_job`]). The points the triangulation finds join the local BA
//! (as they would had they been created in the map first), and get their map ids when the
//! job is applied.

use super::super::frame::ScalePyramid;
use super::super::map::{KfId, Map, MpId};
use super::super::optimizer::{BaObs, BaScratch};
use super::{apply_local_ba, solve_local_ba, LocalBa, LocalMapper, Triangulation};
use crate::geometry::Camera;
use nalgebra::Point2;

/// The work of one keyframe insertion that can run off the tracking thread: the
/// triangulation of new points (when deferred) and the local BA. Built on the tracking
/// thread ([`LocalMapper::process_front`]), run anywhere ([`run_job`]), applied back
/// ([`LocalMapper::apply_job`]).
#[derive(Debug)]
pub struct MappingJob {
    /// The keyframe whose insertion asked for it.
    pub kf: KfId,
    /// Id of the map it was built from (a result for an older map is dropped).
    pub map_id: u32,
    /// Triangulation still to run (deferred) or run (`done`).
    pub tri: Option<Box<Triangulation>>,
    /// The local BA, if any.
    pub ba: Option<LocalBa>,
}

/// Runs a job: the deferred triangulation, whose points join the local BA (observed by the
/// new keyframe and their neighbour, a fixed pose when the neighbour is outside the BA's
/// window), then the local BA.
pub fn run_job(camera: &Camera, pyramid: &ScalePyramid, job: &mut MappingJob) {
    run_job_with(camera, pyramid, job, &mut BaScratch::default());
}

/// [`run_job`] with the local BA on reused buffers (a mapper's or a worker's).
pub fn run_job_with(
    camera: &Camera,
    pyramid: &ScalePyramid,
    job: &mut MappingJob,
    scratch: &mut BaScratch,
) {
    if let Some(tri) = job.tri.as_mut() {
        if !tri.done {
            tri.run(camera, pyramid);
            if let Some(ba) = job.ba.as_mut() {
                ba.add_new_points(tri, pyramid);
            }
        }
    }
    if let Some(ba) = job.ba.as_mut() {
        solve_local_ba(camera, ba, scratch);
    }
}

impl LocalMapper {
    /// Applies a finished [`MappingJob`] to `map`: the points it triangulated are created
    /// (and put into its local BA's result), then the local BA is applied. The caller runs
    /// [`LocalMapper::process_back`] after it. Returns the ids of the new points of the
    /// new keyframe by keypoint, as `(keypoint, point)` in `new_kf_points`.
    pub fn apply_job(
        &mut self,
        map: &mut Map,
        job: &mut MappingJob,
        camera: &Camera,
        pyramid: &ScalePyramid,
        new_kf_points: &mut Vec<(u32, MpId)>,
    ) {
        new_kf_points.clear();
        if job.map_id != map.id {
            self.recycle(job);
            return;
        }
        if let Some(tri) = job.tri.take() {
            if tri.done {
                self.add_points(map, &tri, pyramid);
                for (p, id) in tri.new_points.iter().zip(&self.ids) {
                    if let Some(id) = id {
                        new_kf_points.push((p.i, *id));
                    }
                }
                if let Some(ba) = job.ba.as_mut() {
                    ba.bind_new_points(&self.ids);
                }
                map.update_connections(job.kf);
            }
            self.spare_tri = Some(tri);
        }
        if let Some(ba) = job.ba.as_ref() {
            apply_local_ba(map, ba, camera, pyramid);
        }
    }

    /// Keeps the buffers of a job that will not be applied.
    pub fn recycle(&mut self, job: &mut MappingJob) {
        if let Some(tri) = job.tri.take() {
            self.spare_tri = Some(tri);
        }
    }
}

/// Placeholder id of a point that is not in the map (yet, or no more).
const NO_POINT: MpId = MpId::MAX;

impl LocalBa {
    /// Consecutive keyframes (by time) among the problem's cameras, not both fixed, at most
    /// `max_dt_s` apart: `(t_a, pose a, t_b, pose b)`, for the factors between poses
    /// (`distance_prior`, `cabin_rotation_prior`).
    pub fn consecutive_pairs(&self, map: &Map, max_dt_s: f64) -> Vec<(i64, usize, i64, usize)> {
        let mut cams: Vec<(i64, usize)> = self
            .cam_ids
            .iter()
            .enumerate()
            .filter_map(|(ci, id)| map.keyframes.get(id).map(|k| (k.t_ns, ci)))
            .collect();
        cams.sort_unstable();
        cams.windows(2)
            .map(|w| (w[0].0, w[0].1, w[1].0, w[1].1))
            .filter(|&(ta, a, tb, b)| {
                !(self.prob.fixed[a] && self.prob.fixed[b]) && (tb - ta) as f64 / 1e9 <= max_dt_s
            })
            .collect()
    }

    /// Adds the points of a deferred triangulation to the problem (ids bound later by
    /// [`LocalBa::bind_new_points`]).
    pub(super) fn add_new_points(&mut self, tri: &Triangulation, pyramid: &ScalePyramid) {
        let (p0, o0) = (self.prob.points.len(), self.obs_ref.len());
        let cam_of = |ba: &mut LocalBa, id: KfId| -> Option<usize> {
            if let Some(ci) = ba.cam_ids.iter().position(|c| *c == id) {
                return Some(ci);
            }
            let k = tri.neighbour(id)?;
            ba.cam_ids.push(id);
            ba.prob.poses.push(k.tcw);
            ba.prob.fixed.push(true);
            Some(ba.cam_ids.len() - 1)
        };
        let Some(c1) = cam_of(self, tri.k1.id) else {
            return;
        };
        for p in &tri.new_points {
            let (Some(c2), Some(k2)) = (cam_of(self, p.n), tri.neighbour(p.n)) else {
                // Cannot happen (every neighbour was copied); the point stays out of the BA
                // and keeps its triangulated position.
                continue;
            };
            let pi = self.prob.points.len();
            self.prob.points.push(p.xw);
            self.point_ids.push(NO_POINT);
            // In keyframe-id order, as `build_local_ba` lists a point's observations.
            let mut pair = [
                (c1, tri.k1.id, &tri.k1.keypoints[p.i as usize]),
                (c2, p.n, &k2.keypoints[p.j as usize]),
            ];
            if p.n < tri.k1.id {
                pair.swap(0, 1);
            }
            for (cam, kf, kp) in pair {
                self.prob.obs.push(BaObs {
                    cam,
                    point: pi,
                    px: Point2::new(kp.x as f64, kp.y as f64),
                    inv_sigma2: pyramid.inv_sigma2(kp.octave),
                });
                self.obs_ref.push((NO_POINT, kf));
            }
        }
        self.new_from = Some((p0, o0));
    }

    /// Binds the new points of the problem to the map ids they were created with (`None`:
    /// not created; their results are then ignored).
    pub(super) fn bind_new_points(&mut self, ids: &[Option<MpId>]) {
        let Some((p0, o0)) = self.new_from else {
            return;
        };
        for (k, id) in ids.iter().enumerate() {
            let id = id.unwrap_or(NO_POINT);
            if let Some(slot) = self.point_ids.get_mut(p0 + k) {
                *slot = id;
            }
            for o in 0..2 {
                if let Some(r) = self.obs_ref.get_mut(o0 + 2 * k + o) {
                    r.0 = id;
                }
            }
        }
    }
}
