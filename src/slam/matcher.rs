//! Descriptor matching (ORB-SLAM's `ORBmatcher`): windowed search for initialisation,
//! search by projection (last frame, local map), brute force against a keyframe (fallback and
//! relocalisation), and epipolar-guided search for triangulation.

use super::frame::{hamming, Frame, ScalePyramid};
use super::map::{KeyFrame, Map, MpId};
use crate::features::Keypoint;
use crate::geometry::Camera;
use nalgebra::{Point2, Point3};

mod epipolar;
pub use epipolar::{search_for_triangulation, EpiScratch, EpiView};

/// Strict descriptor distance (ORB-SLAM `TH_LOW`).
pub const TH_LOW: u32 = 50;
/// Loose descriptor distance (ORB-SLAM `TH_HIGH`).
pub const TH_HIGH: u32 = 100;
/// Orientation histogram bins (ORB-SLAM: 30).
const HISTO_BINS: usize = 30;

/// The orientation bins a set of matches keeps (ORB-SLAM's rotation consistency check): the
/// three most populated, the second and third only with ≥ 10 % of the first. Fixed-size, so
/// the check allocates nothing.
#[derive(Clone, Copy, Debug)]
pub struct OrientationBins {
    keep: [usize; 3],
    n: usize,
}

impl OrientationBins {
    /// The orientation bin of a match `(a, b)` (rotation `a − b`).
    fn bin(p: &(u32, u32), a: &[Keypoint], b: &[Keypoint]) -> usize {
        let mut rot = a[p.0 as usize].angle as f64 - b[p.1 as usize].angle as f64;
        if rot < 0.0 {
            rot += 360.0;
        }
        ((rot / 360.0 * HISTO_BINS as f64).round() as usize) % HISTO_BINS
    }

    /// The bins kept for `pairs` ((a, b) keypoint indices); `None` when there are too few
    /// pairs for the check (all are kept).
    pub fn of(pairs: &[(u32, u32)], a: &[Keypoint], b: &[Keypoint]) -> Option<Self> {
        if pairs.len() < 8 {
            return None;
        }
        let mut hist = [0usize; HISTO_BINS];
        for p in pairs {
            hist[Self::bin(p, a, b)] += 1;
        }
        let mut idx = [0usize; HISTO_BINS];
        for (i, v) in idx.iter_mut().enumerate() {
            *v = i;
        }
        // Ties are broken by the bin, so the order is total and an unstable sort gives the
        // order a stable one would.
        idx.sort_unstable_by(|x, y| hist[*y].cmp(&hist[*x]).then(x.cmp(y)));
        let top = hist[idx[0]];
        // ORB-SLAM keeps the second and third bins only when they hold ≥ 10 % of the first.
        let mut bins = OrientationBins { keep: [0; 3], n: 0 };
        for &i in idx.iter().take(3) {
            if hist[i] * 10 >= top && hist[i] > 0 {
                bins.keep[bins.n] = i;
                bins.n += 1;
            }
        }
        Some(bins)
    }

    /// Whether the match `p` falls in a kept bin.
    pub fn keeps(&self, p: &(u32, u32), a: &[Keypoint], b: &[Keypoint]) -> bool {
        self.keep[..self.n].contains(&Self::bin(p, a, b))
    }
}

/// Keeps only the matches whose keypoint rotation falls in the three most populated
/// orientation bins (ORB-SLAM's rotation consistency check, [`OrientationBins`]). `pairs`
/// are (a, b) keypoint indices.
pub fn orientation_filter(pairs: &mut Vec<(u32, u32)>, a: &[Keypoint], b: &[Keypoint]) {
    if let Some(bins) = OrientationBins::of(pairs, a, b) {
        pairs.retain(|p| bins.keeps(p, a, b));
    }
}

/// Windowed matching for initialisation: each reference keypoint is searched within
/// `radius` px of `prev[i]` (its last matched position) in `cur`. Writes `matches[i]` (cur
/// index) and returns the number of matches.
pub fn search_for_init(
    reference: &Frame,
    cur: &Frame,
    prev: &[Point2<f32>],
    radius: f64,
    matches: &mut Vec<Option<u32>>,
    scratch: &mut Vec<u32>,
) -> usize {
    /// Ratio between best and second-best distance (ORB-SLAM: 0.9 for initialisation).
    const RATIO: f64 = 0.9;
    matches.clear();
    matches.resize(reference.len(), None);
    let mut best_for_cur: Vec<(u32, u32)> = vec![(u32::MAX, u32::MAX); cur.len()];
    for (i, kp) in reference.keypoints.iter().enumerate() {
        let p = prev.get(i).copied().unwrap_or(Point2::new(kp.x, kp.y));
        let lo = kp.octave.saturating_sub(1);
        cur.grid.in_area(
            &cur.keypoints,
            p.x as f64,
            p.y as f64,
            radius,
            lo,
            kp.octave + 1,
            scratch,
        );
        let d0 = &reference.descriptors[i];
        let (mut best, mut second, mut bi) = (u32::MAX, u32::MAX, u32::MAX);
        for &j in scratch.iter() {
            let d = hamming(d0, &cur.descriptors[j as usize]);
            if d < best {
                second = best;
                best = d;
                bi = j;
            } else if d < second {
                second = d;
            }
        }
        if best > TH_LOW || (best as f64) >= RATIO * second as f64 {
            continue;
        }
        let slot = &mut best_for_cur[bi as usize];
        if best < slot.0 {
            if slot.1 != u32::MAX {
                matches[slot.1 as usize] = None;
            }
            *slot = (best, i as u32);
            matches[i] = Some(bi);
        }
    }
    let mut pairs: Vec<(u32, u32)> = matches
        .iter()
        .enumerate()
        .filter_map(|(i, m)| m.map(|j| (i as u32, j)))
        .collect();
    orientation_filter(&mut pairs, &reference.keypoints, &cur.keypoints);
    matches.iter_mut().for_each(|m| *m = None);
    for &(i, j) in &pairs {
        matches[i as usize] = Some(j);
    }
    pairs.len()
}

/// Projects the map points matched in `last` into `cur` (pose `cur.tcw` predicted) and
/// matches them within `radius`·scale px. Returns the number of new matches. `scratch` and
/// `pairs` are reused buffers (the pairs found, as (last, cur) keypoint indices, are left in
/// `pairs`).
// Eight plain arguments on the per-frame tracking path; the two buffers are the caller's
// scratch, so that nothing is allocated per frame.
#[allow(clippy::too_many_arguments)]
pub fn search_from_last(
    cur: &mut Frame,
    last: &Frame,
    map: &Map,
    camera: &Camera,
    pyramid: &ScalePyramid,
    radius: f64,
    scratch: &mut Vec<u32>,
    pairs: &mut Vec<(u32, u32)>,
) -> usize {
    /// Ratio test for projection searches.
    const RATIO: f64 = 0.9;
    pairs.clear();
    for (i, mp) in last.points.iter().enumerate() {
        let Some(mp) = mp else { continue };
        if last.outlier[i] {
            continue;
        }
        let Some(p) = map.points.get(mp) else {
            continue;
        };
        let pc = cur.tcw * Point3::from(p.pos);
        let Some(px) = camera.project(&pc.coords) else {
            continue;
        };
        if !camera.in_image(&px, 0.0) {
            continue;
        }
        let oct = last.keypoints[i].octave;
        let r = radius * pyramid.factor(oct);
        cur.grid.in_area(
            &cur.keypoints,
            px.x,
            px.y,
            r,
            oct.saturating_sub(1),
            oct + 1,
            scratch,
        );
        let (mut best, mut second, mut bi) = (u32::MAX, u32::MAX, u32::MAX);
        for &j in scratch.iter() {
            if cur.points[j as usize].is_some() {
                continue;
            }
            let d = hamming(&p.descriptor, &cur.descriptors[j as usize]);
            if d < best {
                second = best;
                best = d;
                bi = j;
            } else if d < second {
                second = d;
            }
        }
        if best <= TH_HIGH && (best as f64) < RATIO * second as f64 {
            cur.points[bi as usize] = Some(*mp);
            cur.outlier[bi as usize] = false;
            pairs.push((i as u32, bi));
        }
    }
    // The rotation check; the matches it rejects are undone (each cur keypoint appears in
    // at most one pair, so the order of undoing does not matter).
    if let Some(bins) = OrientationBins::of(pairs, &last.keypoints, &cur.keypoints) {
        for p in pairs.iter() {
            if !bins.keeps(p, &last.keypoints, &cur.keypoints) {
                cur.points[p.1 as usize] = None;
            }
        }
        pairs.retain(|p| bins.keeps(p, &last.keypoints, &cur.keypoints));
    }
    pairs.len()
}

/// A local-map point predicted visible in the current frame.
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    /// Map point.
    pub mp: MpId,
    /// Predicted pixel.
    pub px: Point2<f64>,
    /// Predicted pyramid level.
    pub level: u8,
    /// Cosine of the viewing angle against the point's mean direction.
    pub view_cos: f64,
}

/// Matches local-map candidates into `cur` (ORB-SLAM `SearchByProjection` for the local map).
/// `th` scales the window. Returns the number of matches.
pub fn search_local(
    cur: &mut Frame,
    cands: &[Candidate],
    map: &Map,
    pyramid: &ScalePyramid,
    th: f64,
    scratch: &mut Vec<u32>,
) -> usize {
    /// Ratio test when best and second are at the same level (ORB-SLAM: 0.8).
    const RATIO: f64 = 0.8;
    /// Window when the viewing direction is close to the mean (ORB-SLAM: 2.5 px).
    const R_FRONTAL: f64 = 2.5;
    /// Window otherwise (ORB-SLAM: 4 px).
    const R_OBLIQUE: f64 = 4.0;
    /// Viewing-angle cosine separating the two windows.
    const FRONTAL_COS: f64 = 0.998;
    let mut n = 0;
    for c in cands {
        let Some(p) = map.points.get(&c.mp) else {
            continue;
        };
        let r =
            th * if c.view_cos > FRONTAL_COS {
                R_FRONTAL
            } else {
                R_OBLIQUE
            } * pyramid.factor(c.level);
        cur.grid.in_area(
            &cur.keypoints,
            c.px.x,
            c.px.y,
            r,
            c.level.saturating_sub(1),
            c.level + 1,
            scratch,
        );
        let (mut best, mut second, mut bi, mut best_lvl, mut second_lvl) =
            (u32::MAX, u32::MAX, u32::MAX, 0u8, 0u8);
        for &j in scratch.iter() {
            if cur.points[j as usize].is_some() && !cur.outlier[j as usize] {
                continue;
            }
            let d = hamming(&p.descriptor, &cur.descriptors[j as usize]);
            let lvl = cur.keypoints[j as usize].octave;
            if d < best {
                second = best;
                second_lvl = best_lvl;
                best = d;
                best_lvl = lvl;
                bi = j;
            } else if d < second {
                second = d;
                second_lvl = lvl;
            }
        }
        if best <= TH_HIGH {
            if best_lvl == second_lvl && (best as f64) > RATIO * second as f64 {
                continue;
            }
            cur.points[bi as usize] = Some(c.mp);
            cur.outlier[bi as usize] = false;
            n += 1;
        }
    }
    n
}

/// Brute-force matching of the keyframe's map-point keypoints against all of `cur`
/// (fallback tracking and relocalisation). Returns (kf keypoint, cur keypoint) pairs in `out`.
pub fn search_keyframe(kf: &KeyFrame, cur: &Frame, ratio: f64, out: &mut Vec<(u32, u32)>) {
    out.clear();
    let mut best_for_cur: Vec<(u32, u32)> = vec![(u32::MAX, u32::MAX); cur.len()];
    for (i, mp) in kf.points.iter().enumerate() {
        if mp.is_none() {
            continue;
        }
        let d0 = &kf.descriptors[i];
        let (mut best, mut second, mut bi) = (u32::MAX, u32::MAX, u32::MAX);
        for (j, d1) in cur.descriptors.iter().enumerate() {
            let d = hamming(d0, d1);
            if d < best {
                second = best;
                best = d;
                bi = j as u32;
            } else if d < second {
                second = d;
            }
        }
        if best <= TH_LOW && (best as f64) < ratio * second as f64 {
            let slot = &mut best_for_cur[bi as usize];
            if best < slot.0 {
                *slot = (best, i as u32);
            }
        }
    }
    for (j, &(_, i)) in best_for_cur.iter().enumerate() {
        if i != u32::MAX {
            out.push((i, j as u32));
        }
    }
    orientation_filter(out, &kf.keypoints, &cur.keypoints);
}

#[cfg(test)]
#[path = "tests/latency_epipolar.rs"]
mod tests;
