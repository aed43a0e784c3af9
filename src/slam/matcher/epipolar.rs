//! Epipolar-guided matching for triangulation (ORB-SLAM's `SearchForTriangulation`), on
//! bearings, without a vocabulary: each unmatched keypoint of the first view is compared
//! with the unmatched keypoints of the second view that lie on its epipolar plane.
//!
//! Every epipolar plane contains the epipole direction `e` (the baseline seen from view 2),
//! so a second-view bearing `b` at angle θ from `e` and azimuth ψ about `e` is on the plane
//! with normal `n` (azimuth ψₙ) within the band `|b·n| ≤ th` iff
//! `sin θ · |cos(ψ − ψₙ)| ≤ th`. The candidates are sorted by ψ (mod π) in buckets of
//! `sin θ`, and each plane only scans the azimuth window its band allows in each bucket; the
//! exact band test then runs on those, so the pairs are those of the plain double loop (a
//! test, `tests/latency_epipolar.rs`, holds it to that).

use super::super::frame::{hamming, ScalePyramid};
use super::{orientation_filter, TH_LOW};
use crate::features::{Descriptor, Keypoint};
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::{FRAC_PI_2, PI};

/// Ratio test for triangulation matches.
const RATIO: f64 = 0.75;
/// Smallest angle (sine) between a bearing in view 2 and the epipole: matches next to the
/// epipole triangulate badly (ORB-SLAM rejects them too).
const EPIPOLE_MIN_SIN: f64 = 0.01;
/// Lower `sin θ` bound of each bucket of candidates (the first is [`EPIPOLE_MIN_SIN`]).
const BUCKET_MIN_SIN: [f64; 4] = [EPIPOLE_MIN_SIN, 0.03, 0.1, 0.3];
/// Widening of each azimuth window (radians and relative) so that rounding in the angles
/// can never drop a candidate the exact test would keep.
const WINDOW_MARGIN: f64 = 1e-6;

/// A keyframe's features as the epipolar search reads them (borrowed from the map or from a
/// copy taken for the mapping thread); `matched[i]`: keypoint `i` already has a map point.
#[derive(Clone, Copy, Debug)]
pub struct EpiView<'a> {
    /// Keypoints (distorted pixels).
    pub keypoints: &'a [Keypoint],
    /// Descriptors, one per keypoint.
    pub descriptors: &'a [Descriptor],
    /// Unit bearings, one per keypoint (zero when not unprojectable).
    pub bearings: &'a [Vector3<f64>],
    /// Whether each keypoint already observes a map point.
    pub matched: &'a [bool],
}

/// A second-view candidate: azimuth about the epipole in [0, π), bearing, keypoint index.
type Cand = (f64, Vector3<f64>, u32);

/// Reused buffers of [`search_for_triangulation`].
#[derive(Clone, Debug, Default)]
pub struct EpiScratch {
    /// Candidates of the second view per pyramid level and `sin θ` bucket, by azimuth.
    by_level: Vec<[Vec<Cand>; BUCKET_MIN_SIN.len()]>,
    /// Best (distance, first-view index) per second-view keypoint.
    best_for_2: Vec<(u32, u32)>,
}

/// Epipolar-guided matching of unmatched keypoints of `v1` and `v2` for triangulation.
/// `r21`, `t21` map view-1 camera coordinates into view 2's. `max_sin` is the largest sine
/// of the angle between a bearing and the epipolar plane at level 0 (scaled by the level's
/// factor). Pairs `(v1 index, v2 index)` go to `out`: the best match within two descriptor
/// ratio tests, one per second-view keypoint, orientation-consistent.
///
/// Best and second-best distances do not depend on the order candidates are visited in, and
/// a tie for the best fails the ratio test whichever index is kept, so the windowed scan
/// gives the pairs of the plain double loop.
#[allow(clippy::too_many_arguments)]
pub fn search_for_triangulation(
    v1: &EpiView,
    v2: &EpiView,
    r21: &Matrix3<f64>,
    t21: &Vector3<f64>,
    pyramid: &ScalePyramid,
    max_sin: f64,
    scratch: &mut EpiScratch,
    out: &mut Vec<(u32, u32)>,
) {
    out.clear();
    let tn = t21.norm();
    if tn < 1e-12 {
        return;
    }
    let e_dir = t21 / tn;
    // An orthonormal basis (u, w) of the plane normal to the epipole direction.
    let seed = if e_dir.x.abs() < 0.6 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = e_dir.cross(&seed).normalize();
    let w = e_dir.cross(&u);
    let azimuth = |v: &Vector3<f64>| v.dot(&w).atan2(v.dot(&u)).rem_euclid(PI);
    let n_levels = v2
        .keypoints
        .iter()
        .map(|k| k.octave as usize + 1)
        .max()
        .unwrap_or(0);
    let groups = &mut scratch.by_level;
    if groups.len() < n_levels {
        groups.resize_with(n_levels, Default::default);
    }
    groups.iter_mut().flatten().for_each(|g| g.clear());
    for (j, b2) in v2.bearings.iter().enumerate() {
        if v2.matched[j] {
            continue;
        }
        let s = e_dir.cross(b2).norm();
        if s < EPIPOLE_MIN_SIN {
            continue;
        }
        let bucket = BUCKET_MIN_SIN.iter().rposition(|lo| s >= *lo).unwrap_or(0);
        let p = b2 - e_dir * b2.dot(&e_dir);
        groups[v2.keypoints[j].octave as usize][bucket].push((azimuth(&p), *b2, j as u32));
    }
    for g in groups.iter_mut().flatten() {
        g.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    }
    let best_for_2 = &mut scratch.best_for_2;
    best_for_2.clear();
    best_for_2.resize(v2.keypoints.len(), (u32::MAX, u32::MAX));
    for (i, b1) in v1.bearings.iter().enumerate() {
        if v1.matched[i] || b1.norm_squared() < 0.5 {
            continue;
        }
        let n = t21.cross(&(r21 * b1));
        let nn = n.norm();
        if nn < 1e-12 {
            continue;
        }
        let n = n / nn;
        // Bearings on the plane have azimuth ψₙ ± π/2.
        let centre = (azimuth(&n) + FRAC_PI_2).rem_euclid(PI);
        let lvl1 = v1.keypoints[i].octave as usize;
        let d0 = &v1.descriptors[i];
        let (mut best, mut second, mut bi) = (u32::MAX, u32::MAX, u32::MAX);
        let mut visit = |cands: &[Cand], th: f64| {
            for (_, b2, j) in cands {
                if b2.dot(&n).abs() > th {
                    continue;
                }
                let d = hamming(d0, &v2.descriptors[*j as usize]);
                if d < best {
                    second = best;
                    best = d;
                    bi = *j;
                } else if d < second {
                    second = d;
                }
            }
        };
        // Levels lvl1 - 1 ..= lvl1 + 1 (ORB-SLAM's scale consistency).
        let (lo, hi) = (lvl1.saturating_sub(1), (lvl1 + 2).min(n_levels));
        for (lvl2, buckets) in groups.iter().enumerate().take(hi).skip(lo) {
            let th = max_sin * pyramid.factor(lvl2 as u8);
            for (cands, s_lo) in buckets.iter().zip(BUCKET_MIN_SIN) {
                if cands.is_empty() {
                    continue;
                }
                // |cos(ψ − ψₙ)| ≤ th / sin θ ≤ th / s_lo: ψ within `half` of the centre.
                let ratio = th / (s_lo * (1.0 - WINDOW_MARGIN));
                let half = ratio.min(1.0).asin() * (1.0 + WINDOW_MARGIN) + WINDOW_MARGIN;
                if 2.0 * half >= PI {
                    // The window is the whole half-turn (and must not be visited twice).
                    visit(cands, th);
                    continue;
                }
                let (a, b) = (centre - half, centre + half);
                let range = |lo: f64, hi: f64| {
                    let s = cands.partition_point(|c| c.0 < lo);
                    let e = cands.partition_point(|c| c.0 <= hi);
                    &cands[s..e.max(s)]
                };
                if a < 0.0 {
                    visit(range(a + PI, PI), th);
                    visit(range(0.0, b), th);
                } else if b >= PI {
                    visit(range(a, PI), th);
                    visit(range(0.0, b - PI), th);
                } else {
                    visit(range(a, b), th);
                }
            }
        }
        if best <= TH_LOW && (best as f64) < RATIO * second as f64 {
            let slot = &mut best_for_2[bi as usize];
            if best < slot.0 {
                *slot = (best, i as u32);
            }
        }
    }
    for (j, &(_, i)) in best_for_2.iter().enumerate() {
        if i != u32::MAX {
            out.push((i, j as u32));
        }
    }
    orientation_filter(out, v1.keypoints, v2.keypoints);
}
