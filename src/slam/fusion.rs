//! Map-point fusion (ORB-SLAM's `SearchInNeighbors` / `ORBmatcher::Fuse`): after a keyframe's
//! new points are triangulated, its points are projected into its covisible keyframes (and
//! theirs into it); a point that lands on a keypoint with a matching descriptor becomes an
//! observation of that keyframe, or is merged with the point that keypoint already observes.
//! Without it the same scene point lives on as several map points, each seen by few
//! keyframes, and the local BA holds consecutive keyframes together by few shared points:
//! the scale drifts.

use super::frame::{hamming, ScalePyramid};
use super::map::{KfId, Map, MpId};
use super::matcher::TH_LOW;
use super::optimizer::CHI2_2DOF;
use crate::geometry::Camera;
use nalgebra::Point3;
use std::collections::BTreeSet;

/// First-order covisible keyframes fused with a new keyframe (ORB-SLAM monocular: 20).
const FUSE_NEIGHBOURS: usize = 20;
/// Second-order neighbours added per first-order one (ORB-SLAM: 5).
const FUSE_SECOND_NEIGHBOURS: usize = 5;
/// Search radius factor, × the level's scale, in pixels (ORB-SLAM: 3).
const FUSE_RADIUS: f64 = 3.0;
/// Largest viewing angle against a point's mean direction (cos 60°, ORB-SLAM).
const FUSE_VIEW_COS: f64 = 0.5;
/// Tolerance on the scale range of a point (ORB-SLAM: 0.8 / 1.2 in the frustum test).
const DIST_SLACK: (f64, f64) = (0.8, 1.2);

/// Reused buffers of the fusion.
#[derive(Clone, Debug, Default)]
pub struct FuseScratch {
    idx: Vec<u32>,
    points: Vec<MpId>,
}

/// Projects `points` into keyframe `target` and fuses them (observation added, or the two
/// points merged, keeping the one with more observations). Returns how many were fused.
pub fn fuse_into(
    map: &mut Map,
    target: KfId,
    points: &[MpId],
    camera: &Camera,
    pyramid: &ScalePyramid,
    idx: &mut Vec<u32>,
) -> usize {
    let mut fused = 0;
    for &mp in points {
        let Some(k) = map.keyframes.get(&target) else {
            return fused;
        };
        let Some(p) = map.points.get(&mp) else {
            continue;
        };
        if p.obs.contains_key(&target) {
            continue;
        }
        let pc = k.tcw * Point3::from(p.pos);
        if pc.z <= 0.0 {
            continue;
        }
        let Some(px) = camera.project(&pc.coords) else {
            continue;
        };
        if !camera.in_image(&px, 0.0) {
            continue;
        }
        let center = k.center();
        let po = p.pos - center;
        let dist = po.norm();
        if dist < DIST_SLACK.0 * p.min_dist || dist > DIST_SLACK.1 * p.max_dist {
            continue;
        }
        if po.dot(&p.normal) < FUSE_VIEW_COS * dist {
            continue;
        }
        let level = pyramid.predict_level(p.max_dist, dist);
        let r = FUSE_RADIUS * pyramid.factor(level);
        k.grid.in_area(
            &k.keypoints,
            px.x,
            px.y,
            r,
            level.saturating_sub(1),
            level,
            idx,
        );
        let (mut best, mut bi) = (u32::MAX, u32::MAX);
        for &j in idx.iter() {
            let kp = &k.keypoints[j as usize];
            let e2 = (px.x - kp.x as f64).powi(2) + (px.y - kp.y as f64).powi(2);
            if e2 * pyramid.inv_sigma2(kp.octave) > CHI2_2DOF {
                continue;
            }
            let d = hamming(&p.descriptor, &k.descriptors[j as usize]);
            if d < best {
                best = d;
                bi = j;
            }
        }
        if best > TH_LOW {
            continue;
        }
        match k.points[bi as usize] {
            Some(other) if other != mp => {
                let (n_mp, n_other) = (
                    p.obs.len(),
                    map.points.get(&other).map(|q| q.obs.len()).unwrap_or(0),
                );
                if n_other >= n_mp {
                    map.replace_point(mp, other);
                } else {
                    map.replace_point(other, mp);
                }
            }
            Some(_) => {}
            None => map.add_observation(mp, target, bi),
        }
        fused += 1;
    }
    fused
}

/// Fuses keyframe `kf`'s points with its neighbours' (both ways), then refreshes the
/// descriptors, normals and covisibility it touched. Returns the number of fusions.
pub fn search_in_neighbours(
    map: &mut Map,
    kf: KfId,
    camera: &Camera,
    pyramid: &ScalePyramid,
    s: &mut FuseScratch,
) -> usize {
    let Some(k) = map.keyframes.get(&kf) else {
        return 0;
    };
    let first = k.best_covisible(FUSE_NEIGHBOURS);
    let mut targets: Vec<KfId> = Vec::new();
    let mut seen: BTreeSet<KfId> = BTreeSet::new();
    seen.insert(kf);
    for n in &first {
        if seen.insert(*n) {
            targets.push(*n);
        }
    }
    for n in &first {
        if let Some(nk) = map.keyframes.get(n) {
            for m in nk.best_covisible(FUSE_SECOND_NEIGHBOURS) {
                if seen.insert(m) {
                    targets.push(m);
                }
            }
        }
    }
    let mut fused = 0;
    // The new keyframe's points into every target.
    for t in &targets {
        s.points.clear();
        if let Some(k) = map.keyframes.get(&kf) {
            s.points.extend(k.points.iter().flatten().copied());
        }
        let pts = std::mem::take(&mut s.points);
        fused += fuse_into(map, *t, &pts, camera, pyramid, &mut s.idx);
        s.points = pts;
    }
    // The targets' points into the new keyframe.
    let mut cand: BTreeSet<MpId> = BTreeSet::new();
    for t in &targets {
        if let Some(tk) = map.keyframes.get(t) {
            cand.extend(tk.points.iter().flatten().copied());
        }
    }
    s.points.clear();
    s.points.extend(cand);
    let pts = std::mem::take(&mut s.points);
    fused += fuse_into(map, kf, &pts, camera, pyramid, &mut s.idx);
    s.points = pts;
    // Refresh what changed.
    let mine: Vec<MpId> = map
        .keyframes
        .get(&kf)
        .map(|k| k.points.iter().flatten().copied().collect())
        .unwrap_or_default();
    for mp in mine {
        map.update_descriptor(mp);
        map.update_normal_and_depth(mp, pyramid);
    }
    map.update_connections(kf);
    for t in targets {
        map.update_connections(t);
    }
    fused
}
