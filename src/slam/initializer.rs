//! Monocular two-view initialisation (ORB-SLAM's `TwoViewReconstruction`), on bearings:
//! homography and essential matrix are both estimated (OpenCV RANSAC, for the essential
//! matrix optionally also LO-RANSAC, on normalised coordinates of the undistorted bearings
//! with an identity K — no image undistortion), each is scored with ORB-SLAM's symmetric χ²
//! score, the model is chosen by `R_H = S_H / (S_H + S_F)`, and every motion hypothesis of the chosen model is checked by
//! triangulation (cheirality, reprojection error in distorted pixels, parallax). The winner
//! must clearly beat the others.

use super::frame::{Frame, ScalePyramid};
use super::optimizer::CHI2_2DOF;
use crate::geometry::Camera;
use anyhow::Context as _;
use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point2, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use opencv::core::{Mat, Point2d, Vector};
use opencv::prelude::*;

/// χ² threshold at 95 % for 1 degree of freedom (epipolar distance); the 2-DoF one (transfer
/// error, also the score offset) is the optimizer's [`CHI2_2DOF`].
const CHI2_1DOF: f64 = 3.841;
/// Homography chosen when `R_H` exceeds this (ORB-SLAM2: 0.40, ORB-SLAM3: 0.50).
const RH_THRESHOLD: f64 = 0.45;
/// Smallest bearing z for normalised coordinates (beyond ≈ 84° off-axis a point is not used).
const MIN_BEARING_Z: f64 = 0.1;
/// RANSAC confidence.
const RANSAC_CONFIDENCE: f64 = 0.999;
/// Estimators of the essential matrix: OpenCV's RANSAC (five-point), then, with
/// [`InitConfig::lo_ransac`], USAC with local optimisation (LO-RANSAC: each new best
/// hypothesis is re-fitted on its inliers). Each runs on the same matches, and the solution
/// with the best χ² score wins, with its estimator's inliers (ORB-SLAM likewise keeps its
/// best-scoring RANSAC hypothesis). RANSAC's best minimal sample can sit on the bas-relief
/// ambiguity's wrong motion when the features fill only a band of the image.
const E_ESTIMATORS: [i32; 2] = [opencv::calib3d::RANSAC, opencv::calib3d::USAC_ACCURATE];
/// RANSAC iterations for the essential matrix.
const RANSAC_ITERS: i32 = 2000;
/// RANSAC inlier threshold in pixels (converted to normalised units with the focal length).
const RANSAC_PX: f64 = 1.5;
/// Reprojection error² limit in pixels² × σ² for a triangulated point (ORB-SLAM: 4σ²).
const REPROJ_TH2: f64 = 4.0;
/// A triangulated point counts towards the parallax when its parallax cosine is below this.
const PARALLAX_COS_COUNT: f64 = 0.99998;
/// A second hypothesis within this fraction of the best one's good points makes the
/// reconstruction ambiguous (ORB-SLAM `ReconstructF`: 0.7; the homography's is
/// [`InitConfig::h_ambiguity_ratio`]).
const AMBIGUITY_RATIO: f64 = 0.7;
/// Index into the parallaxes sorted largest first used as "the" parallax (ORB-SLAM: 50).
const PARALLAX_RANK: usize = 50;

/// Initialisation thresholds (part of the branch config).
#[derive(Clone, Debug)]
pub struct InitConfig {
    /// Least parallax, degrees (ORB-SLAM: 1.0).
    pub min_parallax_deg: f64,
    /// Least number of triangulated points (ORB-SLAM: 50).
    pub min_triangulated: usize,
    /// Fraction of the model's inliers that must triangulate (ORB-SLAM F: 0.9).
    pub min_good_fraction: f64,
    /// When the model chosen by `R_H` is rejected, check the other one too (the cabin: a
    /// near-planar dashboard seen under mostly rotation makes the homography's two-fold
    /// decomposition ambiguous while the essential matrix resolves it).
    pub try_other_model: bool,
    /// A second homography decomposition with more than this fraction of the best one's
    /// good points makes it ambiguous (ORB-SLAM `ReconstructH`: 0.75; ours by default 0.7,
    /// as for the essential matrix).
    pub h_ambiguity_ratio: f64,
    /// Estimate the essential matrix with USAC's LO-RANSAC too, and keep the best-scoring
    /// solution of both (see [`E_ESTIMATORS`]).
    pub lo_ransac: bool,
}

impl Default for InitConfig {
    fn default() -> Self {
        InitConfig {
            min_parallax_deg: 1.0,
            min_triangulated: 50,
            min_good_fraction: 0.7,
            try_other_model: false,
            h_ambiguity_ratio: AMBIGUITY_RATIO,
            lo_ransac: false,
        }
    }
}

/// Which two-view model explained the motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwoViewModel {
    /// Homography (planar scene or pure rotation).
    Homography,
    /// Essential matrix (general scene).
    Essential,
}

/// A successful two-view reconstruction.
#[derive(Clone, Debug)]
pub struct InitResult {
    /// Reference camera → current camera (`x_cur = T x_ref`), unit-free translation.
    pub t21: Isometry3<f64>,
    /// Triangulated point per match (reference camera frame), `None` when rejected.
    pub points: Vec<Option<Vector3<f64>>>,
    /// The model chosen.
    pub model: TwoViewModel,
    /// Parallax of the reconstruction, degrees.
    pub parallax_deg: f64,
    /// Score ratio R_H.
    pub rh: f64,
}

/// Linear triangulation of one point from two unit bearings; `b1` in camera 1, `b2` in
/// camera 2, `x2 = r21 x1 + t21`. Returns the point in camera 1.
pub fn triangulate(
    b1: &Vector3<f64>,
    b2: &Vector3<f64>,
    r21: &Matrix3<f64>,
    t21: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    // Rows of [b]× P for both views; solve A X = 0 by the smallest eigenvector of AᵀA.
    let p1 = nalgebra::Matrix3x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    let mut p2 = nalgebra::Matrix3x4::zeros();
    p2.fixed_view_mut::<3, 3>(0, 0).copy_from(r21);
    p2.fixed_view_mut::<3, 1>(0, 3).copy_from(t21);
    let mut ata = Matrix4::<f64>::zeros();
    for (b, p) in [(b1, &p1), (b2, &p2)] {
        let s = Matrix3::new(0.0, -b.z, b.y, b.z, 0.0, -b.x, -b.y, b.x, 0.0);
        let a = s * p;
        ata += a.transpose() * a;
    }
    let eig = ata.symmetric_eigen();
    let (mut k, mut min) = (0, f64::INFINITY);
    for i in 0..4 {
        if eig.eigenvalues[i] < min {
            min = eig.eigenvalues[i];
            k = i;
        }
    }
    let v = eig.eigenvectors.column(k);
    if v[3].abs() < 1e-12 {
        return None;
    }
    let x = Vector3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3]);
    x.iter().all(|c| c.is_finite()).then_some(x)
}

fn mat3(m: &Mat) -> anyhow::Result<Matrix3<f64>> {
    let mut r = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            r[(i, j)] = *m.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    Ok(r)
}

fn vec3(m: &Mat) -> anyhow::Result<Vector3<f64>> {
    Ok(Vector3::new(
        *m.at_2d::<f64>(0, 0)?,
        *m.at_2d::<f64>(1, 0)?,
        *m.at_2d::<f64>(2, 0)?,
    ))
}

/// A checked hypothesis: good points, parallax (°), triangulated points, R, t.
type Checked = (
    usize,
    f64,
    Vec<Option<Vector3<f64>>>,
    Matrix3<f64>,
    Vector3<f64>,
);

struct Hypothesis {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

/// Tries to reconstruct the two views from matched keypoints `(ref index, cur index)`.
/// `Ok(None)` when the motion is not enough (parallax, ambiguity, too few points).
pub fn initialize(
    camera: &Camera,
    pyramid: &ScalePyramid,
    reference: &Frame,
    cur: &Frame,
    matches: &[(u32, u32)],
    cfg: &InitConfig,
) -> anyhow::Result<Option<InitResult>> {
    let f = super::frame::approx_focal(camera);
    let mut use_idx = Vec::with_capacity(matches.len());
    let mut p1: Vector<Point2d> = Vector::with_capacity(matches.len());
    let mut p2: Vector<Point2d> = Vector::with_capacity(matches.len());
    for (k, &(i, j)) in matches.iter().enumerate() {
        let b1 = reference.bearings[i as usize];
        let b2 = cur.bearings[j as usize];
        if b1.z < MIN_BEARING_Z || b2.z < MIN_BEARING_Z {
            continue;
        }
        p1.push(Point2d::new(b1.x / b1.z, b1.y / b1.z));
        p2.push(Point2d::new(b2.x / b2.z, b2.y / b2.z));
        use_idx.push(k);
    }
    if use_idx.len() < cfg.min_triangulated.max(8) {
        return Ok(None);
    }
    let thr = RANSAC_PX / f;
    let mut mask_h = Mat::default();
    let h = opencv::calib3d::find_homography(&p1, &p2, &mut mask_h, opencv::calib3d::RANSAC, thr)
        .context("find_homography")?;
    let k_id = Mat::eye(3, 3, opencv::core::CV_64F)?.to_mat()?;
    let mut e_runs: Vec<(Vec<Matrix3<f64>>, Mat)> = Vec::with_capacity(E_ESTIMATORS.len());
    let n_estimators = if cfg.lo_ransac { 2 } else { 1 };
    for method in E_ESTIMATORS.into_iter().take(n_estimators) {
        let mut mask = Mat::default();
        let e = match opencv::calib3d::find_essential_mat(
            &p1,
            &p2,
            &k_id,
            method,
            RANSAC_CONFIDENCE,
            thr,
            RANSAC_ITERS,
            &mut mask,
        ) {
            Ok(e) => e,
            // LO-RANSAC only adds candidates: when it fails, RANSAC's still stand.
            Err(err) if method != E_ESTIMATORS[0] => {
                tracing::debug!("init: LO-RANSAC essential matrix failed: {err}");
                continue;
            }
            Err(err) => return Err(err).context("find_essential_mat"),
        };
        // The five-point solver can leave several solutions, stacked 3 rows each.
        let mut cands = Vec::new();
        let mut r = 0;
        while r + 3 <= e.rows() {
            let sub = Mat::roi(&e, opencv::core::Rect::new(0, r, 3, 3))?.try_clone()?;
            cands.push(mat3(&sub)?);
            r += 3;
        }
        e_runs.push((cands, mask));
    }
    let f2 = f * f;
    let sig2 =
        |k: usize| pyramid.sigma2(reference.keypoints[matches[use_idx[k]].0 as usize].octave);
    // Scores.
    let mut s_h = 0.0;
    let hm = if h.rows() == 3 { Some(mat3(&h)?) } else { None };
    if let Some(hm) = hm {
        if let Some(hinv) = hm.try_inverse() {
            for k in 0..use_idx.len() {
                let a = p1.get(k)?;
                let b = p2.get(k)?;
                let x1 = Vector3::new(a.x, a.y, 1.0);
                let x2 = Vector3::new(b.x, b.y, 1.0);
                let y2 = hm * x1;
                let y1 = hinv * x2;
                let e2 =
                    ((y2.x / y2.z - x2.x).powi(2) + (y2.y / y2.z - x2.y).powi(2)) * f2 / sig2(k);
                let e1 =
                    ((y1.x / y1.z - x1.x).powi(2) + (y1.y / y1.z - x1.y).powi(2)) * f2 / sig2(k);
                if e1.is_finite() && e1 < CHI2_2DOF {
                    s_h += CHI2_2DOF - e1;
                }
                if e2.is_finite() && e2 < CHI2_2DOF {
                    s_h += CHI2_2DOF - e2;
                }
            }
        }
    }
    let epi_score = |em: &Matrix3<f64>| -> anyhow::Result<f64> {
        let mut s = 0.0;
        for k in 0..use_idx.len() {
            let a = p1.get(k)?;
            let b = p2.get(k)?;
            let x1 = Vector3::new(a.x, a.y, 1.0);
            let x2 = Vector3::new(b.x, b.y, 1.0);
            let l2 = em * x1;
            let l1 = em.transpose() * x2;
            let num = x2.dot(&l2).powi(2);
            let d2 = num / (l2.x * l2.x + l2.y * l2.y) * f2 / sig2(k);
            let d1 = num / (l1.x * l1.x + l1.y * l1.y) * f2 / sig2(k);
            if d1.is_finite() && d1 < CHI2_1DOF {
                s += CHI2_2DOF - d1;
            }
            if d2.is_finite() && d2 < CHI2_1DOF {
                s += CHI2_2DOF - d2;
            }
        }
        Ok(s)
    };
    // The best-scoring solution over every estimator's candidates, with the inliers of the
    // estimator that found it.
    let mut best_e: Option<(f64, Matrix3<f64>, usize)> = None;
    for (run, (cands, _)) in e_runs.iter().enumerate() {
        for em in cands {
            let s = epi_score(em)?;
            if best_e.as_ref().is_none_or(|b| s > b.0) {
                best_e = Some((s, *em, run));
            }
        }
    }
    let s_f = best_e.as_ref().map(|b| b.0).unwrap_or(0.0);
    if s_h + s_f <= 0.0 {
        return Ok(None);
    }
    let rh = s_h / (s_h + s_f);
    let h_hyps = |h: &Mat| -> anyhow::Result<Vec<Hypothesis>> {
        let mut rots: Vector<Mat> = Vector::new();
        let mut trans: Vector<Mat> = Vector::new();
        let mut normals: Vector<Mat> = Vector::new();
        opencv::calib3d::decompose_homography_mat(h, &k_id, &mut rots, &mut trans, &mut normals)
            .context("decompose_homography_mat")?;
        let mut hyps = Vec::new();
        for i in 0..rots.len() {
            hyps.push(Hypothesis {
                r: mat3(&rots.get(i)?)?,
                t: vec3(&trans.get(i)?)?,
            });
        }
        Ok(hyps)
    };
    let e_hyps = |em: &Matrix3<f64>| -> anyhow::Result<Vec<Hypothesis>> {
        let mut em_cv = Mat::new_rows_cols_with_default(3, 3, opencv::core::CV_64F, 0.0.into())?;
        for i in 0..3 {
            for j in 0..3 {
                *em_cv.at_2d_mut::<f64>(i, j)? = em[(i as usize, j as usize)];
            }
        }
        let (mut r1, mut r2, mut t) = (Mat::default(), Mat::default(), Mat::default());
        opencv::calib3d::decompose_essential_mat(&em_cv, &mut r1, &mut r2, &mut t)
            .context("decompose_essential_mat")?;
        let (r1, r2, t) = (mat3(&r1)?, mat3(&r2)?, vec3(&t)?);
        Ok(vec![
            Hypothesis { r: r1, t },
            Hypothesis { r: r1, t: -t },
            Hypothesis { r: r2, t },
            Hypothesis { r: r2, t: -t },
        ])
    };
    // The model chosen by R_H first; when its reconstruction is rejected and
    // `try_other_model` is set, the other model is checked too (every acceptance test still
    // applies to it).
    let h_first = rh > RH_THRESHOLD && hm.is_some();
    let order = if h_first {
        [TwoViewModel::Homography, TwoViewModel::Essential]
    } else {
        [TwoViewModel::Essential, TwoViewModel::Homography]
    };
    let n_models = if cfg.try_other_model { 2 } else { 1 };
    for model in order.into_iter().take(n_models) {
        let (hyps, mask) = match model {
            TwoViewModel::Homography if hm.is_some() => (h_hyps(&h)?, &mask_h),
            TwoViewModel::Essential => match &best_e {
                Some((_, em, run)) => (e_hyps(em)?, &e_runs[*run].1),
                None => continue,
            },
            _ => continue,
        };
        if let Some(res) = check_model(
            camera, pyramid, reference, cur, matches, &use_idx, &hyps, mask, model, rh, cfg,
        ) {
            return Ok(Some(res));
        }
    }
    Ok(None)
}

/// Checks every motion hypothesis of one model by triangulation and returns the
/// reconstruction when one hypothesis clearly wins and passes the parallax / point tests.
#[allow(clippy::too_many_arguments)]
fn check_model(
    camera: &Camera,
    pyramid: &ScalePyramid,
    reference: &Frame,
    cur: &Frame,
    matches: &[(u32, u32)],
    use_idx: &[usize],
    hyps: &[Hypothesis],
    mask: &Mat,
    model: TwoViewModel,
    rh: f64,
    cfg: &InitConfig,
) -> Option<InitResult> {
    let inlier = |k: usize| -> bool { mask.at::<u8>(k as i32).map(|v| *v != 0).unwrap_or(false) };
    let n_inliers = (0..use_idx.len()).filter(|&k| inlier(k)).count();
    // Check every hypothesis by triangulation.
    let mut results: Vec<Checked> = Vec::new();
    for hyp in hyps {
        let tn = hyp.t.norm();
        if tn < 1e-12 {
            continue;
        }
        let t = hyp.t / tn;
        let o2 = -(hyp.r.transpose() * t);
        let mut pts: Vec<Option<Vector3<f64>>> = vec![None; matches.len()];
        let mut parallaxes: Vec<f64> = Vec::new();
        let mut good = 0;
        for (k, &mi) in use_idx.iter().enumerate() {
            if !inlier(k) {
                continue;
            }
            let (i, j) = matches[mi];
            let b1 = reference.bearings[i as usize];
            let b2 = cur.bearings[j as usize];
            let Some(x1) = triangulate(&b1, &b2, &hyp.r, &t) else {
                continue;
            };
            let x2 = hyp.r * x1 + t;
            let n1 = x1.norm();
            let n2 = (x1 - o2).norm();
            let cos_par = x1.dot(&(x1 - o2)) / (n1 * n2).max(1e-300);
            if x1.dot(&b1) <= 0.0 || x2.dot(&b2) <= 0.0 {
                continue;
            }
            let ok_px = |x: &Vector3<f64>, kp: &crate::features::Keypoint| -> bool {
                match camera.project(x) {
                    Some(px) => {
                        (px.x - kp.x as f64).powi(2) + (px.y - kp.y as f64).powi(2)
                            <= REPROJ_TH2 * pyramid.sigma2(kp.octave)
                    }
                    None => false,
                }
            };
            if !ok_px(&x1, &reference.keypoints[i as usize])
                || !ok_px(&x2, &cur.keypoints[j as usize])
            {
                continue;
            }
            good += 1;
            parallaxes.push(cos_par.clamp(-1.0, 1.0).acos().to_degrees());
            if cos_par < PARALLAX_COS_COUNT {
                pts[mi] = Some(x1);
            }
        }
        // ORB-SLAM sorts the parallax cosines ascending: this is the 50th *largest* parallax.
        parallaxes.sort_by(|a, b| b.total_cmp(a));
        let par = if parallaxes.is_empty() {
            0.0
        } else {
            parallaxes[PARALLAX_RANK.min(parallaxes.len() - 1)]
        };
        results.push((good, par, pts, hyp.r, t));
    }
    results.sort_by_key(|r| std::cmp::Reverse(r.0));
    let best = results.first()?;
    let ratio = match model {
        TwoViewModel::Homography => cfg.h_ambiguity_ratio,
        TwoViewModel::Essential => AMBIGUITY_RATIO,
    };
    let similar = results
        .iter()
        .filter(|r| r.0 as f64 > ratio * best.0 as f64)
        .count();
    let n_pts = best.2.iter().filter(|p| p.is_some()).count();
    let good_enough = model == TwoViewModel::Homography
        || best.0 as f64 >= cfg.min_good_fraction * n_inliers as f64;
    tracing::debug!(
        "init: model {model:?} rh {rh:.2} matches {} inliers {n_inliers} hyps {:?} parallax {:.2} pts {n_pts}",
        use_idx.len(),
        results.iter().map(|r| r.0).collect::<Vec<_>>(),
        best.1
    );
    if similar > 1 || best.1 < cfg.min_parallax_deg || n_pts < cfg.min_triangulated || !good_enough
    {
        return None;
    }
    // OpenCV's decompositions are orthonormal only to rounding: project, then normalise.
    let rot = UnitQuaternion::new_normalize(
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&best.3)).into_inner(),
    );
    Some(InitResult {
        t21: Isometry3::from_parts(Translation3::from(best.4), rot),
        points: best.2.clone(),
        model,
        parallax_deg: best.1,
        rh,
    })
}

/// Undistorted normalised image coordinates of a pixel (`None` when it cannot be
/// unprojected or is too far off-axis).
pub fn normalised(camera: &Camera, px: &Point2<f64>) -> Option<Point2<f64>> {
    let b = camera.unproject(px)?;
    (b.z >= MIN_BEARING_Z).then(|| Point2::new(b.x / b.z, b.y / b.z))
}

/// Angle (degrees, 0–90) between the camera's motion from the first to the second frame of
/// a two-view pose `t21` (`x₂ = R x₁ + t`) and the first camera's optical axis, forward or
/// backward: the second centre is `C₂ = −Rᵀ t` in the first camera's frame. 90 when the two
/// centres coincide (no direction).
pub fn motion_heading_deg(t21: &Isometry3<f64>) -> f64 {
    let c2 = t21.inverse().translation.vector;
    let n = c2.norm();
    if !(n.is_finite() && n > 0.0) {
        return 90.0;
    }
    (c2.z.abs() / n).clamp(0.0, 1.0).acos().to_degrees()
}

/// Initial bundle adjustment of a two-view reconstruction (reference fixed), then the
/// translation is renormalised to unit length and points with χ² > 5.991 are dropped.
pub fn refine(
    camera: &Camera,
    pyramid: &ScalePyramid,
    reference: &Frame,
    cur: &Frame,
    matches: &[(u32, u32)],
    res: &mut InitResult,
) {
    use super::optimizer::{bundle_adjust, BaObs, BaProblem};
    /// Iterations of the initial bundle adjustment.
    const INIT_BA_ITERS: usize = 20;
    let mut prob = BaProblem {
        poses: vec![Isometry3::identity(), res.t21],
        fixed: vec![true, false],
        ..Default::default()
    };
    let mut point_of: Vec<usize> = vec![usize::MAX; matches.len()];
    for (k, p) in res.points.iter().enumerate() {
        if let Some(p) = p {
            point_of[k] = prob.points.len();
            prob.points.push(*p);
            let (i, j) = matches[k];
            for (cam, kp) in [
                (0usize, &reference.keypoints[i as usize]),
                (1, &cur.keypoints[j as usize]),
            ] {
                prob.obs.push(BaObs {
                    cam,
                    point: point_of[k],
                    px: Point2::new(kp.x as f64, kp.y as f64),
                    inv_sigma2: pyramid.inv_sigma2(kp.octave),
                });
            }
        }
    }
    if prob.points.is_empty() {
        return;
    }
    let skip = vec![false; prob.obs.len()];
    bundle_adjust(camera, &mut prob, INIT_BA_ITERS, &skip);
    let tn = prob.poses[1].translation.vector.norm();
    if !(tn.is_finite() && tn > 1e-9) {
        return;
    }
    let mut bad = vec![false; prob.points.len()];
    for (o, _) in prob.obs.iter().enumerate() {
        if prob.chi2(camera, o) > CHI2_2DOF {
            bad[prob.obs[o].point] = true;
        }
    }
    res.t21 = prob.poses[1];
    res.t21.translation.vector /= tn;
    for (k, p) in res.points.iter_mut().enumerate() {
        if point_of[k] != usize::MAX {
            *p = (!bad[point_of[k]]).then(|| prob.points[point_of[k]] / tn);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::motion_heading_deg;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    /// `x₂ = R x₁ + t` with the second camera at `c` (first camera's frame) turned by `r`.
    fn pose(c: Vector3<f64>, r: UnitQuaternion<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(-(r * c)), r)
    }

    #[test]
    fn heading_is_the_angle_of_the_motion_to_the_optical_axis() {
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
        // Forward, whatever the camera's turn between the frames.
        let fwd = motion_heading_deg(&pose(Vector3::new(0.0, 0.0, 2.0), yaw));
        assert!(fwd.abs() < 1e-9, "{fwd}");
        // Backward (reversing) counts as along the axis.
        let back = motion_heading_deg(&pose(Vector3::new(0.0, 0.0, -1.0), yaw));
        assert!(back.abs() < 1e-9, "{back}");
        // 60° to the side, in the first camera's frame.
        let side = motion_heading_deg(&pose(
            Vector3::new(60f64.to_radians().sin(), 0.0, 60f64.to_radians().cos()),
            yaw,
        ));
        assert!((side - 60.0).abs() < 1e-9, "{side}");
        // No motion: no direction, reported as the largest angle.
        let none = motion_heading_deg(&Isometry3::identity());
        assert_eq!(none, 90.0);
    }
}
