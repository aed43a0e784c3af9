//! Triangulation of new map points at keyframe insertion (ORB-SLAM's
//! `CreateNewMapPoints`), split so that the expensive part can run off the tracking thread:
//! [`Triangulation::fill`] copies the new keyframe and its covisible neighbours out of the map
//! (poses, features, which keypoints already have points, median depths), [`Triangulation::run`]
//! matches and triangulates on that copy (anywhere: it owns its data), and
//! [`Triangulation::add_to_map`] creates the points. Run back to back on one thread the three give
//! the points the former in-map loop gave, in the same order (so the same ids): the loop
//! only ever changed, between neighbours, which keypoints of the new keyframe were matched,
//! and the copy keeps that up to date.

use super::super::frame::{approx_focal, ScalePyramid};
use super::super::initializer::triangulate;
use super::super::map::{KeyFrame, KfId, Map, MpId};
use super::super::matcher::{search_for_triangulation, EpiScratch, EpiView};
use super::super::optimizer::CHI2_2DOF;
use crate::features::{Descriptor, Keypoint};
use crate::geometry::Camera;
use nalgebra::{Isometry3, Point3, Vector3};

/// Least baseline / median depth for triangulating with a neighbour (ORB-SLAM: 0.01).
pub const MIN_BASELINE_RATIO: f64 = 0.01;
/// Largest parallax cosine for a new point (ORB-SLAM: 0.9998, i.e. 1.15°).
pub const MAX_PARALLAX_COS: f64 = 0.9998;

/// When a keyframe pair and a ray pair are triangulated (ORB-SLAM's monocular tests).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulationLimits {
    /// Least baseline / the neighbour's median depth (ORB-SLAM: 0.01).
    pub min_baseline_ratio: f64,
    /// Largest cosine of the angle between the two rays (ORB-SLAM: 0.9998).
    pub max_parallax_cos: f64,
}

impl Default for TriangulationLimits {
    fn default() -> Self {
        Self {
            min_baseline_ratio: MIN_BASELINE_RATIO,
            max_parallax_cos: MAX_PARALLAX_COS,
        }
    }
}
/// Scale-consistency factor on top of the pyramid's scale factor (ORB-SLAM: 1.5).
const RATIO_FACTOR: f64 = 1.5;
/// Epipolar band half-width in σ units (√3.84).
const EPIPOLAR_SIGMAS: f64 = 1.96;

/// One keyframe as triangulation reads it, copied out of the map (buffers reused).
#[derive(Clone, Debug, Default)]
pub struct KfCopy {
    /// Keyframe id.
    pub id: KfId,
    /// World→camera pose.
    pub tcw: Isometry3<f64>,
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors.
    pub descriptors: Vec<Descriptor>,
    /// Unit bearings.
    pub bearings: Vec<Vector3<f64>>,
    /// Whether each keypoint observes a map point.
    pub matched: Vec<bool>,
    /// Median depth of its points (neighbours only; `None` without points).
    pub median_depth: Option<f64>,
}

impl KfCopy {
    fn fill(&mut self, k: &KeyFrame, median_depth: Option<f64>) {
        self.id = k.id;
        self.tcw = k.tcw;
        self.keypoints.clone_from(&k.keypoints);
        self.descriptors.clone_from(&k.descriptors);
        self.bearings.clone_from(&k.bearings);
        self.matched.clear();
        self.matched.extend(k.points.iter().map(|p| p.is_some()));
        self.median_depth = median_depth;
    }

    fn view(&self) -> EpiView<'_> {
        EpiView {
            keypoints: &self.keypoints,
            descriptors: &self.descriptors,
            bearings: &self.bearings,
            matched: &self.matched,
        }
    }

    fn center(&self) -> Vector3<f64> {
        self.tcw.inverse().translation.vector
    }
}

/// A new point: world position, keypoint `i` of the new keyframe, keypoint `j` of
/// neighbour `n`.
#[derive(Clone, Copy, Debug)]
pub struct NewPoint {
    /// Position (branch frame).
    pub xw: Vector3<f64>,
    /// Keypoint index in the new keyframe.
    pub i: u32,
    /// The neighbour keyframe.
    pub n: KfId,
    /// Keypoint index in the neighbour.
    pub j: u32,
}

/// The triangulation step of one keyframe insertion (see the module doc).
#[derive(Clone, Debug, Default)]
pub struct Triangulation {
    /// The new keyframe.
    pub k1: KfCopy,
    /// Its covisible neighbours, best first (`neighbours[..n_used]`; the rest are spare
    /// buffers).
    neighbours: Vec<KfCopy>,
    n_used: usize,
    pairs: Vec<(u32, u32)>,
    search: EpiScratch,
    /// The points found by [`Triangulation::run`].
    pub new_points: Vec<NewPoint>,
    /// Whether [`Triangulation::run`] has run since the last fill.
    pub done: bool,
    /// Best covisible neighbours of the new keyframe (reused by [`Triangulation::fill`]).
    covis: Vec<KfId>,
    /// Sort buffer of the covisibility query.
    covis_pairs: Vec<(u32, KfId)>,
    /// Depth buffer of the neighbours' median depths.
    depths: Vec<f64>,
    /// The limits of this step (set by [`Triangulation::fill`]).
    limits: TriangulationLimits,
}

impl Triangulation {
    /// Copies keyframe `kf` and its `neighbours` best covisible keyframes out of `map`;
    /// [`Triangulation::run`] will apply `limits`. `false` when `kf` is not in the map.
    pub fn fill(
        &mut self,
        map: &Map,
        kf: KfId,
        neighbours: usize,
        limits: TriangulationLimits,
    ) -> bool {
        let Some(k1) = map.keyframes.get(&kf) else {
            return false;
        };
        self.limits = limits;
        self.k1.fill(k1, None);
        self.n_used = 0;
        k1.best_covisible_into(neighbours, &mut self.covis_pairs, &mut self.covis);
        for &n in &self.covis {
            let Some(k2) = map.keyframes.get(&n) else {
                continue;
            };
            if self.neighbours.len() == self.n_used {
                self.neighbours.push(KfCopy::default());
            }
            let md = k2.median_depth_with(map, &mut self.depths);
            self.neighbours[self.n_used].fill(k2, md);
            self.n_used += 1;
        }
        self.new_points.clear();
        self.done = false;
        true
    }

    /// The neighbour copy of keyframe `id`, if it was taken.
    pub fn neighbour(&self, id: KfId) -> Option<&KfCopy> {
        self.neighbours[..self.n_used].iter().find(|k| k.id == id)
    }

    /// Matches the new keyframe with each neighbour along epipolar lines and triangulates
    /// (parallax, cheirality, reprojection χ² and scale-consistency tests) into
    /// `new_points`.
    pub fn run(&mut self, camera: &Camera, pyramid: &ScalePyramid) {
        self.new_points.clear();
        self.done = true;
        let f = approx_focal(camera);
        let max_sin = EPIPOLAR_SIGMAS / f;
        let k1 = &mut self.k1;
        let c1 = k1.center();
        let t1w_inv = k1.tcw.inverse();
        for k2 in &self.neighbours[..self.n_used] {
            let baseline = (c1 - k2.center()).norm();
            let Some(md) = k2.median_depth else {
                continue;
            };
            if baseline / md.max(1e-12) < self.limits.min_baseline_ratio {
                continue;
            }
            let t21 = k2.tcw * k1.tcw.inverse();
            let r21 = *t21.rotation.to_rotation_matrix().matrix();
            let tv = t21.translation.vector;
            search_for_triangulation(
                &k1.view(),
                &k2.view(),
                &r21,
                &tv,
                pyramid,
                max_sin,
                &mut self.search,
                &mut self.pairs,
            );
            let first_new = self.new_points.len();
            for &(i, j) in &self.pairs {
                let b1 = k1.bearings[i as usize];
                let b2 = k2.bearings[j as usize];
                let ray_cos = (r21 * b1).dot(&b2);
                if ray_cos > self.limits.max_parallax_cos {
                    continue;
                }
                let Some(x1) = triangulate(&b1, &b2, &r21, &tv) else {
                    continue;
                };
                let x2 = r21 * x1 + tv;
                if x1.dot(&b1) <= 0.0 || x2.dot(&b2) <= 0.0 {
                    continue;
                }
                let kp1 = &k1.keypoints[i as usize];
                let kp2 = &k2.keypoints[j as usize];
                let ok = |x: &Vector3<f64>, kp: &Keypoint| match camera.project(x) {
                    Some(px) => {
                        ((px.x - kp.x as f64).powi(2) + (px.y - kp.y as f64).powi(2))
                            * pyramid.inv_sigma2(kp.octave)
                            <= CHI2_2DOF
                    }
                    None => false,
                };
                if !ok(&x1, kp1) || !ok(&x2, kp2) {
                    continue;
                }
                let d1 = x1.norm();
                let d2 = x2.norm();
                if d1 < 1e-12 || d2 < 1e-12 {
                    continue;
                }
                let ratio_dist = d2 / d1;
                let ratio_oct = pyramid.factor(kp1.octave) / pyramid.factor(kp2.octave);
                let rf = RATIO_FACTOR * pyramid.scale_factor;
                if ratio_dist * rf < ratio_oct || ratio_dist > ratio_oct * rf {
                    continue;
                }
                let xw = (t1w_inv * Point3::from(x1)).coords;
                self.new_points.push(NewPoint { xw, i, n: k2.id, j });
            }
            // The next neighbour sees these keypoints as matched (as in the map).
            for p in &self.new_points[first_new..] {
                k1.matched[p.i as usize] = true;
            }
        }
    }

    /// Creates the points of `new_points` in `map` (observed by the new keyframe and the
    /// neighbour), refreshes their normals and descriptors, and writes the id of each (or
    /// `None` when its keyframes or keypoints are gone or taken) to `ids`.
    pub fn add_to_map(&self, map: &mut Map, pyramid: &ScalePyramid, ids: &mut Vec<Option<MpId>>) {
        ids.clear();
        let kf = self.k1.id;
        for p in &self.new_points {
            let free = |k: KfId, idx: u32| {
                map.keyframes
                    .get(&k)
                    .and_then(|k| k.points.get(idx as usize))
                    .is_some_and(|s| s.is_none())
            };
            if !free(kf, p.i) || !free(p.n, p.j) {
                ids.push(None);
                continue;
            }
            let id = map.add_point(p.xw, kf, p.i);
            if let Some(mp) = id {
                map.add_observation(mp, p.n, p.j);
                map.update_normal_and_depth(mp, pyramid);
                map.update_descriptor(mp);
            }
            ids.push(id);
        }
    }
}
