//! Rotation-only (3-DoF) tracking before a map exists: the camera's rotation between the
//! initialisation's reference frame and the current frame from their matches alone, the
//! model `x₂ ∝ R₂₁ x₁` of a camera turning about its centre.
//!
//! Why the cabin branch uses it: a head translates by millimetres in front of a cabin about
//! 1 m away, so the two-view initialisation can wait a second for its parallax (on the
//! synthetic drives up to frame 23, with 3–3.5 mm of head motion at frame 15), while the head
//! turns from the first frame on. The rotation is what anchors a cabin overlay; the error
//! of holding the translation at the reference's is that translation over the scene depth
//! (3 mm at 0.7 m: 0.25°), and the residuals grow with it, so [`estimate_rotation`] refuses
//! once the model no longer explains the matches. Phones' AR frameworks do the same (a
//! 3-DoF pose until the map has parallax); once the map exists, the final-map trajectory
//! re-solves these frames as 6-DoF poses on its points (`final_pose_refinement_s`, through
//! their matches with the reference, the map's first keyframe). Two-point RANSAC on unit
//! bearings ([`Camera::unproject`], any camera model), then the least-squares rotation of
//! the inliers (Kabsch, by SVD), reprojection test in pixels ([`Camera::project`]).

use super::frame::ScalePyramid;
use crate::features::Keypoint;
use crate::geometry::Camera;
use nalgebra::{Matrix3, Point2, Rotation3, UnitQuaternion, Vector3};

/// RANSAC iterations (two-point samples; the cabin's matches are mostly inliers).
const ITERATIONS: usize = 64;
/// Inlier threshold, pixels at level 0 (× the level's scale): the 95 % χ² bound of 2 DoF
/// at 1 px, as the other reprojection tests.
const INLIER_PX: f64 = 2.45;
/// Least inliers to report a rotation.
pub const MIN_INLIERS: usize = 30;
/// Least fraction of the matches that must be inliers.
const MIN_INLIER_FRACTION: f64 = 0.7;
/// Largest RMS reprojection error (px at level 0) of the inliers for a rotation-only pose:
/// above it the camera has translated too far for the rotation-only model.
pub const MAX_RMS_PX: f64 = 1.5;

/// A rotation between two frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotationEstimate {
    /// `R₂₁`: a direction in the first camera's frame, seen from the second.
    pub r21: UnitQuaternion<f64>,
    /// Matches within the threshold.
    pub inliers: usize,
    /// RMS reprojection error of the inliers, pixels.
    pub rms_px: f64,
}

/// Reused buffers of [`estimate_rotation`].
#[derive(Clone, Debug, Default)]
pub struct RotationScratch {
    b1: Vec<Vector3<f64>>,
    b2: Vec<Vector3<f64>>,
    px2: Vec<(Point2<f64>, f64)>,
    inlier: Vec<bool>,
    best: Vec<bool>,
}

/// `R₂₁` from matches `(i, j)` of the first frame's unit bearings `bearings1` (as
/// [`Camera::unproject`] gives them, zero where it could not) to the second frame's
/// keypoints `kps2` and their bearings `bearings2`; `None` when too few matches fit a
/// rotation (see the module doc) or their RMS error exceeds `max_rms_px` (pixels at level
/// 0; [`MAX_RMS_PX`] for a pose, infinite where only the rotation is wanted and the
/// translation is known to be there). Deterministic (a fixed sampling sequence).
#[allow(clippy::too_many_arguments)]
pub fn estimate_rotation(
    camera: &Camera,
    pyramid: &ScalePyramid,
    bearings1: &[Vector3<f64>],
    kps2: &[Keypoint],
    bearings2: &[Vector3<f64>],
    pairs: &[(u32, u32)],
    max_rms_px: f64,
    s: &mut RotationScratch,
) -> Option<RotationEstimate> {
    s.b1.clear();
    s.b2.clear();
    s.px2.clear();
    for &(i, j) in pairs {
        let (Some(d1), Some(b), Some(d2)) = (
            bearings1.get(i as usize),
            kps2.get(j as usize),
            bearings2.get(j as usize),
        ) else {
            continue;
        };
        // Zero: outside the camera model's domain.
        if !(valid(d1) && valid(d2)) {
            continue;
        }
        let th = INLIER_PX * pyramid.sigma2(b.octave).sqrt();
        s.b1.push(*d1);
        s.b2.push(*d2);
        s.px2.push((Point2::new(b.x as f64, b.y as f64), th * th));
    }
    let n = s.b1.len();
    if n < MIN_INLIERS {
        return None;
    }
    let mut best_count = 0;
    s.best.clear();
    s.best.resize(n, false);
    s.inlier.clear();
    s.inlier.resize(n, false);
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    for _ in 0..ITERATIONS {
        seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let k1 = (seed >> 33) as usize % n;
        let k2 = (k1 + 1 + (seed >> 11) as usize % (n - 1)) % n;
        let h = s.b2[k1] * s.b1[k1].transpose() + s.b2[k2] * s.b1[k2].transpose();
        let Some(r) = kabsch(&h) else { continue };
        let count = count_inliers(camera, &r, &s.b1, &s.px2, &mut s.inlier);
        if count > best_count {
            best_count = count;
            s.best.copy_from_slice(&s.inlier);
        }
    }
    if best_count < MIN_INLIERS {
        return None;
    }
    // Least squares on the inliers, then the final inlier set and its error.
    let mut h = Matrix3::zeros();
    for k in (0..n).filter(|&k| s.best[k]) {
        h += s.b2[k] * s.b1[k].transpose();
    }
    let r = kabsch(&h)?;
    let inliers = count_inliers(camera, &r, &s.b1, &s.px2, &mut s.inlier);
    let mut sq = 0.0;
    for k in (0..n).filter(|&k| s.inlier[k]) {
        if let Some(px) = camera.project(&(r * s.b1[k])) {
            sq += (px - s.px2[k].0).norm_squared();
        }
    }
    let rms_px = (sq / inliers.max(1) as f64).sqrt();
    let ok = inliers >= MIN_INLIERS
        && inliers as f64 >= MIN_INLIER_FRACTION * n as f64
        && rms_px <= max_rms_px;
    if !ok {
        tracing::trace!("rotation only: refused, {inliers} of {n} inliers, RMS {rms_px:.2} px");
    }
    ok.then(|| RotationEstimate {
        r21: UnitQuaternion::from_rotation_matrix(&r),
        inliers,
        rms_px,
    })
}

/// Whether `d` is a bearing (finite, not the zero of an unprojection that failed).
fn valid(d: &Vector3<f64>) -> bool {
    let n = d.norm_squared();
    n.is_finite() && n > 0.5
}

/// The rotation `R` maximising `Σ bᵢᵀ R aᵢ` given `H = Σ bᵢ aᵢᵀ` (Kabsch); `None` when the
/// SVD fails.
fn kabsch(h: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (u * vt).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt;
    r.iter()
        .all(|v| v.is_finite())
        .then(|| Rotation3::from_matrix_unchecked(r))
}

/// Flags (and counts) the matches whose first bearing, turned by `r`, projects within the
/// threshold of the second keypoint.
fn count_inliers(
    camera: &Camera,
    r: &Rotation3<f64>,
    b1: &[Vector3<f64>],
    px2: &[(Point2<f64>, f64)],
    inlier: &mut [bool],
) -> usize {
    let mut count = 0;
    for (k, (b, (px, th2))) in b1.iter().zip(px2).enumerate() {
        let ok = camera
            .project(&(r * b))
            .is_some_and(|p| (p - px).norm_squared() <= *th2);
        inlier[k] = ok;
        count += ok as usize;
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kp(p: Point2<f64>) -> Keypoint {
        Keypoint {
            x: p.x as f32,
            y: p.y as f32,
            octave: 0,
            angle: 0.0,
            response: 1.0,
            size: 31.0,
        }
    }

    /// Points 0.4–1.5 m in front of a 480² pinhole camera (a cabin), seen before and after
    /// the camera turns by `r` and moves by `t` (metres); every tenth match is garbage.
    fn views(r: UnitQuaternion<f64>, t: Vector3<f64>) -> (Vec<Keypoint>, Vec<Keypoint>) {
        let cam = Camera::pinhole(480, 480, 240.0, 240.0, 239.5, 239.5);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        while a.len() < 300 {
            let z = 0.4 + 1.1 * rnd();
            let p = Vector3::new((rnd() - 0.5) * 1.4 * z, (rnd() - 0.5) * 1.4 * z, z);
            let q = r * p + t;
            let (Some(pa), Some(pb)) = (cam.project(&p), cam.project(&q)) else {
                continue;
            };
            let garbage = a.len() % 10 == 9;
            a.push(kp(pa));
            b.push(kp(if garbage {
                Point2::new(480.0 * rnd(), 480.0 * rnd())
            } else {
                pb
            }));
        }
        (a, b)
    }

    fn run(r: UnitQuaternion<f64>, t: Vector3<f64>) -> Option<RotationEstimate> {
        let cam = Camera::pinhole(480, 480, 240.0, 240.0, 239.5, 239.5);
        let pyr = ScalePyramid::new(1.2, 8);
        let (a, b) = views(r, t);
        let bearings = |kps: &[Keypoint]| -> Vec<Vector3<f64>> {
            kps.iter()
                .map(|k| {
                    cam.unproject(&Point2::new(k.x as f64, k.y as f64))
                        .unwrap_or_else(Vector3::zeros)
                })
                .collect()
        };
        let (ba, bb) = (bearings(&a), bearings(&b));
        let pairs: Vec<(u32, u32)> = (0..a.len() as u32).map(|i| (i, i)).collect();
        let mut s = RotationScratch::default();
        estimate_rotation(&cam, &pyr, &ba, &b, &bb, &pairs, MAX_RMS_PX, &mut s)
    }

    #[test]
    fn recovers_a_head_turn_despite_garbage_matches() {
        let r = UnitQuaternion::from_euler_angles(0.02, -0.15, 0.01);
        let e = run(r, Vector3::zeros()).expect("a pure rotation");
        let err = (e.r21.inverse() * r).angle().to_degrees();
        assert!(err < 1e-6, "rotation error {err}°");
        // The garbage (one in ten) is out, the rest in.
        assert_eq!(e.inliers, 270, "{e:?}");
        // A millimetre of head motion biases it by a fraction of its parallax (≤ 0.1°).
        let e = run(r, Vector3::new(0.001, 0.0005, 0.0)).expect("a head turn");
        let err = (e.r21.inverse() * r).angle().to_degrees();
        assert!(err < 0.1, "rotation error {err}° with 1 mm of translation");
    }

    #[test]
    fn refuses_once_the_camera_has_translated() {
        // 3 cm sideways at 0.4–1.5 m: parallax of 5–18 px, no rotation explains it.
        let r = UnitQuaternion::from_euler_angles(0.0, 0.05, 0.0);
        assert_eq!(run(r, Vector3::new(0.03, 0.0, 0.0)), None);
    }
}
