//! Sub-pixel refinement of a tracked match by patch alignment (`BranchConfig::patch_refinement`),
//! as SVO's feature alignment: the keypoint matched to a map point is moved to where the
//! patch around the point's observation in its reference keyframe, warped into the current
//! frame, fits the current image best (inverse-compositional Lucas–Kanade on a translation
//! and a brightness offset).
//!
//! Why: a detector's corner is placed anew in every frame, and where it lands depends on
//! the corner's sub-pixel phase and on the pyramid level it was found on. On the cabin of
//! the 480² seed-1 urban drive, a keypoint tracked from one frame to the next was 0.60 px
//! RMS (per axis, level 0 on both frames) from where the ground-truth motion and depth put
//! it, and 0.96 px when the two frames found it on adjacent levels; the pose-only
//! optimisation's predicted noise from those errors (0.03° and 0.4 mm per axis) is the
//! per-frame jitter the cabin's poses show. An aligned patch measures the displacement of
//! the texture itself, whichever level the corner came from.
//!
//! The warp from the current frame to the reference keyframe is affine: the Jacobian of
//! reference pixel with respect to current pixel for a plane through the point facing the
//! reference camera (SVO's `getWarpMatrixAffine`), from the frame's predicted pose, so the
//! patch follows the head's roll and the change of distance.
//!
//! Before the map exists, the matches that a rotation-only frame keeps for its final-map
//! pose are aligned the same way on the initialisation reference's image, the warp being
//! the rotation between the two poses ([`PatchImages::align_on_init_ref`]).

use super::branch::SlamBranch;
use super::map::{KfId, Map};
use crate::features::Keypoint;
use crate::geometry::Camera;
use nalgebra::{Isometry3, Matrix2, Matrix3, Point2, Vector3};
use std::collections::BTreeMap;

/// Half-width of the aligned patch, level-0 pixels: 9 × 9 samples.
const HALF: i32 = 4;
/// Side of the patch.
const SIDE: usize = (2 * HALF + 1) as usize;
/// Side of the template: the patch plus a one-pixel border for its gradients.
const TSIDE: usize = SIDE + 2;
/// Gauss–Newton iterations at most.
const MAX_ITERS: usize = 10;
/// Converged when a step is below this (px).
const STEP_EPS: f64 = 0.01;
/// Least roundness 4·det / trace² of the template's gradient structure tensor: below, the
/// patch is an edge or flat and the alignment slides along it (as `features::subpixel`).
const MIN_ROUNDNESS: f64 = 0.1;
/// Least gradient energy per sample (grey levels²): a flat patch is left alone.
const MIN_GRADIENT_ENERGY: f64 = 4.0;
/// Farthest an aligned match may move from the detector's keypoint (level-0 px, per axis):
/// the detector's error between adjacent levels is about 1 px RMS, up to 1.4 px between
/// levels 0 and 2. On the 24 480² drives (`can_speed`, with the residual bound below) 3 px
/// gave a cabin marker error of 0.44 / 0.39 / 0.95 px (mean / median / worst, 17 of 24
/// ≤ 0.5 px), 2 px 0.50 / 0.45 / 0.90 px (16); on the seed-1 urban 122 936 matches
/// aligned with 3 px, 114 685 with 2 px.
const MAX_SHIFT_PX: f64 = 3.0;
/// Largest residual RMS after alignment, as a fraction of the template's contrast (RMS
/// about its mean): beyond it the patch did not fit (occlusion, another corner). On the
/// seed-1 urban a bound of 0.25 refused 32 112 alignments, of which only 773 were above
/// 0.5. On the 24 480² drives (`can_speed`, 2 px shift bound) the cabin marker error was
/// 0.58 / 0.57 / 1.04 px with 0.25 (7 of 24 ≤ 0.5 px), 0.50 / 0.45 / 0.90 px with 0.5
/// (16), 0.52 / 0.48 / 1.00 px with 0.8 (14).
const MAX_RESIDUAL_FRACTION: f64 = 0.5;

/// A grey image kept for alignment: the current frame's and each keyframe's (level 0,
/// row-major, no padding). Buffers are reused.
#[derive(Clone, Debug, Default)]
pub struct GrayImage {
    /// Columns.
    pub cols: usize,
    /// Rows.
    pub rows: usize,
    /// Pixels, `cols × rows`.
    pub data: Vec<u8>,
}

impl GrayImage {
    /// Copies an 8-bit single-channel `Mat` into this buffer (its capacity reused). An
    /// empty or non-8-bit `Mat` leaves an empty image (alignment then refines nothing).
    pub fn copy_from_mat(&mut self, m: &opencv::core::Mat) {
        use opencv::prelude::*;
        self.cols = 0;
        self.rows = 0;
        self.data.clear();
        if m.empty() || m.typ() != opencv::core::CV_8UC1 {
            return;
        }
        let (cols, rows) = (m.cols() as usize, m.rows() as usize);
        for r in 0..rows {
            match m.at_row::<u8>(r as i32) {
                Ok(row) if row.len() >= cols => self.data.extend_from_slice(&row[..cols]),
                _ => {
                    self.data.clear();
                    return;
                }
            }
        }
        self.cols = cols;
        self.rows = rows;
    }

    /// Copies `other` into this buffer (its capacity reused).
    pub fn copy_from(&mut self, other: &GrayImage) {
        self.cols = other.cols;
        self.rows = other.rows;
        self.data.clear();
        self.data.extend_from_slice(&other.data);
    }

    /// Whether it holds no image.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The `SIDE × SIDE` bilinear samples centred on (`x`, `y`) at whole-pixel offsets into
    /// `out` (row-major): the offsets share one fractional part, so one set of weights and
    /// one bounds check serve all. `false` when the patch leaves the image.
    #[inline]
    fn patch(&self, x: f64, y: f64, out: &mut [f64; SIDE * SIDE]) -> bool {
        let (x0, y0) = (x - HALF as f64, y - HALF as f64);
        if !(x0 >= 0.0 && y0 >= 0.0) {
            return false;
        }
        let (c0, r0) = (x0 as usize, y0 as usize);
        if c0 + SIDE >= self.cols || r0 + SIDE >= self.rows {
            return false;
        }
        let (fx, fy) = (x0 - c0 as f64, y0 - r0 as f64);
        let (w00, w01) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy));
        let (w10, w11) = ((1.0 - fx) * fy, fx * fy);
        let d = &self.data;
        for (j, row) in out.chunks_exact_mut(SIDE).enumerate() {
            let top = &d[(r0 + j) * self.cols + c0..][..SIDE + 1];
            let bottom = &d[(r0 + j + 1) * self.cols + c0..][..SIDE + 1];
            for (i, o) in row.iter_mut().enumerate() {
                *o = w00 * f64::from(top[i])
                    + w01 * f64::from(top[i + 1])
                    + w10 * f64::from(bottom[i])
                    + w11 * f64::from(bottom[i + 1]);
            }
        }
        true
    }

    /// Bilinear sample at (`x`, `y`) (pixel centres at integers); `None` outside.
    #[inline]
    fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        if x0 + 1 >= self.cols || y0 + 1 >= self.rows {
            return None;
        }
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let i = y0 * self.cols + x0;
        let d = &self.data;
        let (a, b) = (f64::from(d[i]), f64::from(d[i + 1]));
        let (c, e) = (f64::from(d[i + self.cols]), f64::from(d[i + self.cols + 1]));
        Some((a + (b - a) * fx) * (1.0 - fy) + (c + (e - c) * fx) * fy)
    }
}

/// The affine warp `A` taking a pixel offset around the current keypoint to the offset
/// around the reference observation (`ref_px` in the reference keyframe of world→camera
/// pose `ref_tcw`, the point `point_w` in the world), for the current pose `cur_tcw`: a
/// plane through the point facing the reference camera. `None` where the camera model
/// cannot unproject or project the neighbourhood.
pub fn warp_cur_to_ref(
    camera: &Camera,
    ref_tcw: &Isometry3<f64>,
    cur_tcw: &Isometry3<f64>,
    ref_px: &Point2<f64>,
    point_w: &Vector3<f64>,
) -> Option<Matrix2<f64>> {
    let range = (ref_tcw * nalgebra::Point3::from(*point_w)).coords.norm();
    if !(range.is_finite() && range > 0.0) {
        return None;
    }
    let cur_from_ref = cur_tcw * ref_tcw.inverse();
    let at = |dx: f64, dy: f64| -> Option<Point2<f64>> {
        let ray = camera.unproject(&Point2::new(ref_px.x + dx, ref_px.y + dy))?;
        let p = cur_from_ref * nalgebra::Point3::from(ray.normalize() * range);
        camera.project(&p.coords)
    };
    let c = at(0.0, 0.0)?;
    let u = at(1.0, 0.0)? - c;
    let v = at(0.0, 1.0)? - c;
    // Columns: current-pixel change per reference pixel; its inverse maps current offsets
    // to reference offsets.
    Matrix2::new(u.x, v.x, u.y, v.y).try_inverse()
}

/// Scratch of one alignment (no allocation).
#[derive(Clone, Debug)]
pub struct PatchAligner {
    template: [f64; TSIDE * TSIDE],
    gx: [f64; SIDE * SIDE],
    gy: [f64; SIDE * SIDE],
    /// The current image's patch at the iterate.
    cur: [f64; SIDE * SIDE],
}

impl Default for PatchAligner {
    fn default() -> Self {
        PatchAligner {
            template: [0.0; TSIDE * TSIDE],
            gx: [0.0; SIDE * SIDE],
            gy: [0.0; SIDE * SIDE],
            cur: [0.0; SIDE * SIDE],
        }
    }
}

impl PatchAligner {
    /// Where in `cur` the patch of `reference` around `ref_px`, warped by `a` (current
    /// offset → reference offset, [`warp_cur_to_ref`]), fits best, starting from `start`
    /// and moving at most `max_shift` px from it. `None` when the patch leaves either
    /// image, is flat or an edge, does not converge or fits badly.
    pub fn align(
        &mut self,
        cur: &GrayImage,
        reference: &GrayImage,
        ref_px: &Point2<f64>,
        a: &Matrix2<f64>,
        start: &Point2<f64>,
        max_shift: f64,
    ) -> Option<Point2<f64>> {
        // The warped template on the patch plus its border, in current-pixel offsets.
        let mut sum = 0.0;
        let mut sum2 = 0.0;
        for j in 0..TSIDE {
            for i in 0..TSIDE {
                let (ox, oy) = (i as f64 - (HALF + 1) as f64, j as f64 - (HALF + 1) as f64);
                let x = ref_px.x + a[(0, 0)] * ox + a[(0, 1)] * oy;
                let y = ref_px.y + a[(1, 0)] * ox + a[(1, 1)] * oy;
                let v = reference.sample(x, y)?;
                self.template[j * TSIDE + i] = v;
                if (1..=SIDE).contains(&i) && (1..=SIDE).contains(&j) {
                    sum += v;
                    sum2 += v * v;
                }
            }
        }
        let n = (SIDE * SIDE) as f64;
        let contrast = (sum2 / n - (sum / n).powi(2)).max(0.0).sqrt();
        // Gradients and the Gauss–Newton matrix of (dx, dy, brightness offset), once.
        let mut h = Matrix3::<f64>::zeros();
        for j in 0..SIDE {
            for i in 0..SIDE {
                let t = |di: usize, dj: usize| self.template[(j + dj) * TSIDE + i + di];
                let gx = 0.5 * (t(2, 1) - t(0, 1));
                let gy = 0.5 * (t(1, 2) - t(1, 0));
                self.gx[j * SIDE + i] = gx;
                self.gy[j * SIDE + i] = gy;
                let jv = Vector3::new(gx, gy, 1.0);
                h += jv * jv.transpose();
            }
        }
        let (a11, a12, a22) = (h[(0, 0)], h[(0, 1)], h[(1, 1)]);
        let (det, trace) = (a11 * a22 - a12 * a12, a11 + a22);
        if trace < MIN_GRADIENT_ENERGY * n || 4.0 * det < MIN_ROUNDNESS * trace * trace {
            return None;
        }
        let h_inv = h.try_inverse()?;
        let mut u = *start;
        let mut bias = 0.0;
        let mut converged = false;
        let mut rss = 0.0;
        for _ in 0..MAX_ITERS {
            rss = 0.0;
            if !cur.patch(u.x, u.y, &mut self.cur) {
                return None;
            }
            let (mut b0, mut b1, mut b2) = (0.0, 0.0, 0.0);
            for j in 0..SIDE {
                let t = &self.template[(j + 1) * TSIDE + 1..][..SIDE];
                let k = j * SIDE;
                let (c, gx, gy) = (
                    &self.cur[k..k + SIDE],
                    &self.gx[k..k + SIDE],
                    &self.gy[k..k + SIDE],
                );
                for i in 0..SIDE {
                    let e = t[i] + bias - c[i];
                    rss += e * e;
                    b0 += gx[i] * e;
                    b1 += gy[i] * e;
                    b2 += e;
                }
            }
            let b = Vector3::new(b0, b1, b2);
            let d = -(h_inv * b);
            // Inverse compositional: the template moved by (dx, dy), so the image point
            // moves the other way.
            u.x -= d.x;
            u.y -= d.y;
            bias += d.z;
            if !(u.x.is_finite() && u.y.is_finite())
                || (u.x - start.x).abs() > max_shift
                || (u.y - start.y).abs() > max_shift
            {
                return None;
            }
            if d.x * d.x + d.y * d.y < STEP_EPS * STEP_EPS {
                converged = true;
                break;
            }
        }
        let rms = (rss / n).sqrt();
        (converged && rms <= MAX_RESIDUAL_FRACTION * contrast).then_some(u)
    }
}

/// The images patch refinement aligns on: the current frame's, the initialisation
/// reference's (the first keyframe to be), and one per keyframe of the current map. The
/// buffers of keyframes that left the map are reused for the next ones, so memory is one
/// image per live keyframe and nothing is allocated once the map's size settles.
#[derive(Debug, Default)]
pub struct PatchImages {
    cur: GrayImage,
    init_ref: GrayImage,
    keyframes: BTreeMap<(u32, KfId), GrayImage>,
    free: Vec<GrayImage>,
    aligner: PatchAligner,
    /// Buffer of the keys pruned at an insertion.
    gone: Vec<(u32, KfId)>,
}

impl PatchImages {
    /// Keeps the current frame's grey image.
    pub fn set_current(&mut self, gray: &opencv::core::Mat) {
        self.cur.copy_from_mat(gray);
    }

    /// The current frame becomes the initialisation reference: its image is kept for the
    /// map's first keyframe.
    pub fn keep_current_as_init_ref(&mut self) {
        self.init_ref.copy_from(&self.cur);
    }

    /// Keeps the image of keyframe `kf` just added to `map`: the initialisation
    /// reference's (`from_init_ref`) or the current frame's. Images of keyframes no longer
    /// in `map` (culled, or of an earlier map) are released first.
    pub fn keep_for_keyframe(&mut self, map: &Map, kf: KfId, from_init_ref: bool) {
        self.gone.clear();
        self.gone.extend(
            self.keyframes
                .keys()
                .filter(|(m, k)| *m != map.id || !map.keyframes.contains_key(k)),
        );
        for key in &self.gone {
            if let Some(img) = self.keyframes.remove(key) {
                self.free.push(img);
            }
        }
        let mut img = self.free.pop().unwrap_or_default();
        img.copy_from(if from_init_ref {
            &self.init_ref
        } else {
            &self.cur
        });
        self.keyframes.insert((map.id, kf), img);
    }

    /// `patch_refinement` before the map: where the keypoint `kp` of the current frame
    /// (world→camera `cur_tcw`, a rotation-only pose), matched with the initialisation
    /// reference's keypoint `ref_kp` of bearing `ref_bearing` (reference pose `ref_tcw`),
    /// fits the reference's patch best, warped by the rotation between the two poses (both
    /// centres at the origin, so the scene's depth does not enter). `None` without the
    /// images or when it does not align ([`PatchAligner::align`]).
    pub fn align_on_init_ref(
        &mut self,
        camera: &Camera,
        ref_tcw: &Isometry3<f64>,
        cur_tcw: &Isometry3<f64>,
        ref_kp: &Keypoint,
        ref_bearing: &Vector3<f64>,
        kp: &Keypoint,
    ) -> Option<Point2<f64>> {
        if self.cur.is_empty() || self.init_ref.is_empty() || ref_bearing.norm_squared() == 0.0 {
            return None;
        }
        let ref_px = Point2::new(f64::from(ref_kp.x), f64::from(ref_kp.y));
        let point = ref_tcw.inverse() * nalgebra::Point3::from(*ref_bearing);
        let a = warp_cur_to_ref(camera, ref_tcw, cur_tcw, &ref_px, &point.coords)?;
        let start = Point2::new(f64::from(kp.x), f64::from(kp.y));
        self.aligner
            .align(&self.cur, &self.init_ref, &ref_px, &a, &start, MAX_SHIFT_PX)
    }

    /// Images kept for keyframes (for tests and memory accounting).
    pub fn keyframe_images(&self) -> usize {
        self.keyframes.len()
    }
}

impl SlamBranch {
    /// `patch_refinement`: moves each match of the current frame to where its map point's
    /// patch in the point's reference keyframe, warped by the frame's pose, fits best
    /// ([`PatchAligner::align`]); the keypoint's bearing and the frame's grid follow. A
    /// match that does not align keeps the detector's position.
    pub(super) fn refine_matches(&mut self) {
        let Some(p) = self.patch.as_mut() else {
            return;
        };
        if p.cur.is_empty() {
            return;
        }
        let mut moved = 0u64;
        for i in 0..self.cur.keypoints.len() {
            let Some(mp) = self.cur.points[i] else {
                continue;
            };
            let Some(point) = self.map.points.get(&mp) else {
                continue;
            };
            let (Some(kf), Some(img)) = (
                self.map.keyframes.get(&point.ref_kf),
                p.keyframes.get(&(self.map.id, point.ref_kf)),
            ) else {
                continue;
            };
            let Some(rk) = point
                .obs
                .get(&point.ref_kf)
                .and_then(|&k| kf.keypoints.get(k as usize))
            else {
                continue;
            };
            let ref_px = Point2::new(f64::from(rk.x), f64::from(rk.y));
            let Some(a) =
                warp_cur_to_ref(&self.camera, &kf.tcw, &self.cur.tcw, &ref_px, &point.pos)
            else {
                continue;
            };
            let kp = &mut self.cur.keypoints[i];
            let start = Point2::new(f64::from(kp.x), f64::from(kp.y));
            let Some(u) = p
                .aligner
                .align(&p.cur, img, &ref_px, &a, &start, MAX_SHIFT_PX)
            else {
                continue;
            };
            kp.x = u.x as f32;
            kp.y = u.y as f32;
            self.cur.bearings[i] = self.camera.unproject(&u).unwrap_or_else(Vector3::zeros);
            moved += 1;
        }
        if moved > 0 {
            self.cur
                .grid
                .build(&self.cur.keypoints, self.camera.width, self.camera.height);
        }
        self.stats.patch_refinements += moved;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The smooth blob texture's grey level at (`x`, `y`).
    fn blobs(x: f64, y: f64) -> f64 {
        120.0 + 50.0 * ((x * 0.45).sin() * (y * 0.31).cos()) + 30.0 * ((x * 0.17 + y * 0.23).sin())
    }

    /// A 64 × 64 image whose pixel (c, r) shows the texture at `at(c, r)`: continuous, so a
    /// sub-pixel shift is a real sub-pixel shift.
    fn image(at: impl Fn(f64, f64) -> (f64, f64), gain: f64) -> GrayImage {
        let n = 64;
        let mut data = Vec::with_capacity(n * n);
        for r in 0..n {
            for c in 0..n {
                let (x, y) = at(c as f64, r as f64);
                data.push((blobs(x, y) + gain).clamp(0.0, 255.0).round() as u8);
            }
        }
        GrayImage {
            cols: n,
            rows: n,
            data,
        }
    }

    /// The texture shifted by (`sx`, `sy`) px and brightened by `gain` grey levels.
    fn texture(sx: f64, sy: f64, gain: f64) -> GrayImage {
        image(|c, r| (c - sx, r - sy), gain)
    }

    #[test]
    fn the_warp_carries_current_offsets_to_reference_offsets() {
        // The current image shows the reference turned by 12° and 5 % nearer about
        // reference pixel (30, 31), which lands on current pixel (32.3, 29.6).
        let reference = texture(0.0, 0.0, 0.0);
        let (r0, u0) = (Point2::new(30.0, 31.0), Point2::new(32.3, 29.6));
        let a = nalgebra::Rotation2::new(12f64.to_radians()).into_inner() / 1.05;
        let cur = image(
            |c, r| {
                let d = a * nalgebra::Vector2::new(c - u0.x, r - u0.y);
                (r0.x + d.x, r0.y + d.y)
            },
            0.0,
        );
        let mut al = PatchAligner::default();
        let start = Point2::new(u0.x + 0.6, u0.y - 0.4);
        let got = al
            .align(&cur, &reference, &r0, &a, &start, 2.0)
            .expect("aligned with the warp");
        assert!(
            (got - u0).norm() < 0.05,
            "with the warp: {got:?}, want {u0:?}"
        );
        // Without it (the reference patch unturned) the fit is refused or off.
        let plain = al.align(&cur, &reference, &r0, &Matrix2::identity(), &start, 2.0);
        assert!(
            plain.is_none_or(|p| (p - u0).norm() > 0.1),
            "without the warp: {plain:?}"
        );
    }

    #[test]
    fn finds_a_subpixel_shift_under_a_brightness_change() {
        let reference = texture(0.0, 0.0, 0.0);
        let (sx, sy) = (0.37, -0.62);
        let cur = texture(sx, sy, 12.0);
        let mut al = PatchAligner::default();
        let r = Point2::new(30.0, 31.0);
        // The detector put the corner a pixel off.
        let start = Point2::new(r.x + sx + 0.8, r.y + sy - 0.5);
        let got = al
            .align(&cur, &reference, &r, &Matrix2::identity(), &start, 2.0)
            .expect("aligned");
        let err = ((got.x - r.x - sx).powi(2) + (got.y - r.y - sy).powi(2)).sqrt();
        assert!(err < 0.05, "error {err:.3} px at {got:?}");
        // Held to its bound: a start 3 px away with a 1 px bound is refused.
        let far = Point2::new(r.x + sx + 3.0, r.y + sy);
        assert!(al
            .align(&cur, &reference, &r, &Matrix2::identity(), &far, 1.0)
            .is_none());
    }

    #[test]
    fn refuses_a_flat_patch_an_edge_and_the_border() {
        let flat = GrayImage {
            cols: 32,
            rows: 32,
            data: vec![100; 32 * 32],
        };
        let mut al = PatchAligner::default();
        let p = Point2::new(16.0, 16.0);
        let id = Matrix2::identity();
        assert!(al.align(&flat, &flat, &p, &id, &p, 2.0).is_none());
        let edge = GrayImage {
            cols: 32,
            rows: 32,
            data: (0..32 * 32)
                .map(|i| if i % 32 < 16 { 40 } else { 200 })
                .collect(),
        };
        assert!(al.align(&edge, &edge, &p, &id, &p, 2.0).is_none());
        let t = texture(0.0, 0.0, 0.0);
        let border = Point2::new(2.0, 30.0);
        assert!(al.align(&t, &t, &border, &id, &border, 2.0).is_none());
    }

    #[test]
    fn the_warp_of_a_pure_rotation_about_the_axis_is_that_rotation() {
        let cam = Camera::pinhole(200, 200, 200.0, 200.0, 100.0, 100.0);
        let reference = Isometry3::identity();
        let roll = 0.1;
        let cur = Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll),
        );
        let a = warp_cur_to_ref(
            &cam,
            &reference,
            &cur,
            &Point2::new(100.0, 100.0),
            &Vector3::new(0.0, 0.0, 2.0),
        )
        .expect("warp");
        let want = nalgebra::Rotation2::new(-roll).into_inner();
        assert!((a - want).norm() < 1e-3, "{a} vs {want}");
    }

    #[test]
    fn matches_before_the_map_align_on_the_initialisation_reference() {
        let cam = Camera::pinhole(64, 64, 50.0, 50.0, 32.0, 32.0);
        let at = |x: f32, y: f32| Keypoint {
            x,
            y,
            ..Default::default()
        };
        let (ref_kp, far_ref) = (at(30.0, 31.0), at(20.0, 22.0));
        let bearing = |k: &Keypoint| {
            cam.unproject(&Point2::new(f64::from(k.x), f64::from(k.y)))
                .expect("inside the pinhole image")
        };
        // Found 0.9 px off, and 30 px off (no alignment reaches it).
        let (kp, far) = (at(31.0, 30.0), at(50.0, 50.0));
        let same = Isometry3::identity();
        // The current image: the reference's texture 0.37 px right, 0.62 px up, brighter.
        let mut imgs = PatchImages {
            cur: texture(0.37, -0.62, 12.0),
            ..PatchImages::default()
        };
        let b = bearing(&ref_kp);
        // Without the reference's image nothing aligns.
        assert!(imgs
            .align_on_init_ref(&cam, &same, &same, &ref_kp, &b, &kp)
            .is_none());
        imgs.init_ref = texture(0.0, 0.0, 0.0);
        let got = imgs
            .align_on_init_ref(&cam, &same, &same, &ref_kp, &b, &kp)
            .expect("aligned");
        let want = Point2::new(30.37, 30.38);
        assert!((got - want).norm() < 0.05, "{got} vs {want}");
        let b = bearing(&far_ref);
        assert!(imgs
            .align_on_init_ref(&cam, &same, &same, &far_ref, &b, &far)
            .is_none());
        // A bearing the camera could not give (zero) is refused.
        assert!(imgs
            .align_on_init_ref(&cam, &same, &same, &ref_kp, &Vector3::zeros(), &kp)
            .is_none());
    }

    #[test]
    fn keyframe_images_follow_the_map_and_reuse_their_buffers() {
        use super::super::frame::Frame;
        let frame = |v: u8| {
            opencv::core::Mat::new_rows_cols_with_default(
                8,
                8,
                opencv::core::CV_8UC1,
                opencv::core::Scalar::all(f64::from(v)),
            )
            .expect("an 8 × 8 Mat")
        };
        let mut imgs = PatchImages::default();
        let mut map = Map::new(3);
        imgs.set_current(&frame(10));
        imgs.keep_current_as_init_ref();
        imgs.set_current(&frame(21));
        let kf0 = map.add_keyframe(&Frame::default());
        let kf1 = map.add_keyframe(&Frame::default());
        imgs.keep_for_keyframe(&map, kf0, true);
        imgs.keep_for_keyframe(&map, kf1, false);
        assert_eq!(imgs.keyframes[&(3, kf0)].data, vec![10; 64]);
        assert_eq!(imgs.keyframes[&(3, kf1)].data, vec![21; 64]);
        // A culled keyframe's image is released at the next insertion, and its buffer
        // serves the new keyframe.
        map.erase_keyframe(kf0);
        imgs.set_current(&frame(30));
        let kf2 = map.add_keyframe(&Frame::default());
        imgs.keep_for_keyframe(&map, kf2, false);
        assert_eq!(imgs.keyframe_images(), 2);
        assert!(!imgs.keyframes.contains_key(&(3, kf0)));
        assert!(imgs.free.is_empty());
        // A new map (ids start again) drops every image of the old one.
        map.reset(4);
        let k = map.add_keyframe(&Frame::default());
        imgs.keep_for_keyframe(&map, k, false);
        assert_eq!(imgs.keyframe_images(), 1);
        assert_eq!(imgs.keyframes[&(4, k)].data, vec![30; 64]);
        // A frame the aligner cannot read (not 8-bit grey) leaves an empty image.
        let rgb = opencv::core::Mat::new_rows_cols_with_default(
            4,
            4,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(1.0),
        )
        .expect("a 4 × 4 Mat");
        imgs.set_current(&rgb);
        assert!(imgs.cur.is_empty());
    }
}
