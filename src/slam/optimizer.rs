//! Non-linear least squares, written in-house on nalgebra (no solver crate is in the
//! dependency set): pose-only Gauss–Newton with a Huber kernel and ORB-SLAM's four rounds of
//! outlier classification, and a Schur-complement Levenberg–Marquardt bundle adjustment over
//! a local window (free keyframes, fixed neighbours, free points).
//!
//! Factors: reprojection `e = π(R p + t) − z` in distorted pixels through the camera model's
//! `project_with_jacobian`, whitened by the keypoint level's σ. Poses are world→camera and
//! updated on the left, `T ← (exp(ω), v) · T`, so `∂p_c/∂(ω, v) = [−[p_c]×  I]`.

use super::frame::project_jac;
use crate::geometry::Camera;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix2x3, Matrix3, Matrix6, Point2, Translation3, UnitQuaternion,
    Vector2, Vector3, Vector6,
};

/// χ² threshold at 95 % for 2 degrees of freedom (ORB-SLAM's outlier test).
pub const CHI2_2DOF: f64 = 5.991;
/// Huber threshold on the whitened residual norm, √5.991.
const HUBER_DELTA: f64 = 2.447_651_936_039_926;
/// Pose-only: rounds of optimisation with outlier re-classification (ORB-SLAM: 4).
const POSE_ROUNDS: usize = 4;
/// Pose-only: Gauss–Newton iterations per round (ORB-SLAM: 10).
const POSE_ITERS: usize = 10;
/// Convergence: stop when the update is smaller than this (rad / units).
const STEP_EPS: f64 = 1e-8;

/// One observation for pose-only optimisation: a fixed world point and its pixel.
#[derive(Clone, Copy, Debug)]
pub struct PoseObs {
    /// World point.
    pub point: Vector3<f64>,
    /// Observed pixel.
    pub px: Point2<f64>,
    /// Information 1/σ² of the keypoint's level.
    pub inv_sigma2: f64,
}

/// Applies a left update `(ω, v)` to a world→camera pose.
pub fn apply_left(t: &Isometry3<f64>, d: &Vector6<f64>) -> Isometry3<f64> {
    let r = UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
    let v = Vector3::new(d[3], d[4], d[5]);
    // Renormalised: products of unit quaternions drift, and a non-unit rotation scales
    // points (invisible in reprojection, fatal for the motion model).
    Isometry3::from_parts(
        Translation3::from(r * t.translation.vector + v),
        UnitQuaternion::new_normalize(r.into_inner() * t.rotation.into_inner()),
    )
}

/// The same pose with its quaternion renormalised.
pub fn renormalize(t: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        t.translation,
        UnitQuaternion::new_normalize(t.rotation.into_inner()),
    )
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Huber weight for a whitened squared residual `chi2`.
#[inline]
fn huber_weight(chi2: f64) -> f64 {
    let e = chi2.sqrt();
    if e <= HUBER_DELTA {
        1.0
    } else {
        HUBER_DELTA / e
    }
}

/// Robust cost of a whitened squared residual.
#[inline]
fn huber_cost(chi2: f64) -> f64 {
    let e = chi2.sqrt();
    if e <= HUBER_DELTA {
        chi2
    } else {
        2.0 * HUBER_DELTA * e - HUBER_DELTA * HUBER_DELTA
    }
}

/// Residual and Jacobians of one reprojection factor.
#[inline]
fn residual(
    camera: &Camera,
    tcw: &Isometry3<f64>,
    p: &Vector3<f64>,
    z: &Point2<f64>,
) -> Option<(Vector2<f64>, Matrix2x3<f64>, Vector3<f64>)> {
    let pc = tcw.rotation * p + tcw.translation.vector;
    let (px, j) = project_jac(camera, &pc)?;
    Some((Vector2::new(px.x - z.x, px.y - z.y), j, pc))
}

/// Pose-only optimisation of `tcw` (world→camera) against fixed points, Huber kernel and
/// four rounds of χ² outlier classification. `outlier[i]` is read as the prior and written.
/// Returns the number of inliers.
pub fn optimize_pose(
    camera: &Camera,
    tcw: &mut Isometry3<f64>,
    obs: &[PoseObs],
    outlier: &mut [bool],
) -> usize {
    optimize_pose_with(camera, tcw, obs, outlier, &PosePriors::default())
}

/// Motion factors of one frame's pose-only optimisation, besides its reprojections.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PosePriors {
    /// Metric step of the camera centre from CAN speed (`can_tracking_prior`).
    pub centre: Option<super::distance_prior::CentrePrior>,
    /// Rotation predicted from the cabin branch's (`cabin_tracking_prior_deg`).
    pub rotation: Option<super::cabin_tracking_prior::RotationPrior>,
}

/// [`optimize_pose`] with optional motion factors ([`PosePriors`]), under the Huber kernel
/// in every round; they are never classified as outliers.
pub fn optimize_pose_with(
    camera: &Camera,
    tcw: &mut Isometry3<f64>,
    obs: &[PoseObs],
    outlier: &mut [bool],
    priors: &PosePriors,
) -> usize {
    if obs.len() < 3 {
        return 0;
    }
    for o in outlier.iter_mut() {
        *o = false;
    }
    let mut inliers = 0;
    for round in 0..POSE_ROUNDS {
        let use_huber = round < POSE_ROUNDS - 2;
        let start = *tcw;
        for _ in 0..POSE_ITERS {
            let mut h = Matrix6::<f64>::zeros();
            let mut b = Vector6::<f64>::zeros();
            let mut n = 0;
            for (o, out) in obs.iter().zip(outlier.iter()) {
                if *out {
                    continue;
                }
                let Some((e, jp, pc)) = residual(camera, tcw, &o.point, &o.px) else {
                    continue;
                };
                let chi2 = e.norm_squared() * o.inv_sigma2;
                let w = o.inv_sigma2 * if use_huber { huber_weight(chi2) } else { 1.0 };
                let mut jd = nalgebra::Matrix2x6::<f64>::zeros();
                jd.fixed_view_mut::<2, 3>(0, 0)
                    .copy_from(&(jp * -skew(&pc)));
                jd.fixed_view_mut::<2, 3>(0, 3).copy_from(&jp);
                h += jd.transpose() * jd * w;
                b -= jd.transpose() * e * w;
                n += 1;
            }
            if n < 3 {
                break;
            }
            if let Some(p) = &priors.centre {
                let (e, j) = p.linearise(tcw);
                let w = p.inv_sigma2 * huber_weight(e * e * p.inv_sigma2);
                h += j * j.transpose() * w;
                b -= j * e * w;
            }
            if let Some(p) = &priors.rotation {
                // ∂e/∂ω = I, ∂e/∂v = 0.
                let e = p.residual(tcw);
                let w = p.inv_sigma2 * huber_weight(e.norm_squared() * p.inv_sigma2);
                for k in 0..3 {
                    h[(k, k)] += w;
                    b[k] -= e[k] * w;
                }
            }
            let Some(d) = h.cholesky().map(|c| c.solve(&b)) else {
                tracing::trace!("pose-only: cholesky failed with {n} observations");
                break;
            };
            if !d.iter().all(|x| x.is_finite()) {
                *tcw = start;
                break;
            }
            *tcw = apply_left(tcw, &d);
            if d.norm() < STEP_EPS {
                break;
            }
        }
        inliers = 0;
        for (o, out) in obs.iter().zip(outlier.iter_mut()) {
            let chi2 = match residual(camera, tcw, &o.point, &o.px) {
                Some((e, _, pc)) if pc.z > 0.0 => e.norm_squared() * o.inv_sigma2,
                _ => f64::INFINITY,
            };
            *out = chi2 > CHI2_2DOF;
            if !*out {
                inliers += 1;
            }
        }
        if inliers < 10 {
            break;
        }
    }
    inliers
}

/// One observation in bundle adjustment.
#[derive(Clone, Copy, Debug)]
pub struct BaObs {
    /// Pose index.
    pub cam: usize,
    /// Point index.
    pub point: usize,
    /// Observed pixel.
    pub px: Point2<f64>,
    /// Information 1/σ².
    pub inv_sigma2: f64,
}

/// A bundle-adjustment problem: poses (world→camera), which are fixed, points, observations.
#[derive(Clone, Debug, Default)]
pub struct BaProblem {
    /// Poses.
    pub poses: Vec<Isometry3<f64>>,
    /// Whether each pose is held fixed.
    pub fixed: Vec<bool>,
    /// Points.
    pub points: Vec<Vector3<f64>>,
    /// Observations.
    pub obs: Vec<BaObs>,
    /// Metric distance factors between poses (optional; `distance_prior`).
    pub dist: Vec<super::distance_prior::DistObs>,
    /// Relative-rotation factors between poses from the cabin branch (optional;
    /// `cabin_rotation_prior`).
    pub rot: Vec<super::cabin_rotation_prior::RotObs>,
}

impl BaProblem {
    /// Robust total cost.
    pub fn cost(&self, camera: &Camera) -> f64 {
        self.obs
            .iter()
            .map(
                |o| match residual(camera, &self.poses[o.cam], &self.points[o.point], &o.px) {
                    Some((e, _, _)) => huber_cost(e.norm_squared() * o.inv_sigma2),
                    None => huber_cost(1e4),
                },
            )
            .sum::<f64>()
            + dist_cost(self)
    }

    /// Whitened squared residual of observation `i` (infinite when behind the camera).
    pub fn chi2(&self, camera: &Camera, i: usize) -> f64 {
        let o = &self.obs[i];
        match residual(camera, &self.poses[o.cam], &self.points[o.point], &o.px) {
            Some((e, _, pc)) if pc.z > 0.0 => e.norm_squared() * o.inv_sigma2,
            _ => f64::INFINITY,
        }
    }
}

/// Reused buffers of [`bundle_adjust_with`]: a caller that keeps one between calls (the
/// local mapper, a mapping worker) makes the bundle adjustment allocate nothing once they
/// have grown to its problems' size. Working storage only: it carries nothing from one call
/// to the next, and a clone starts empty.
#[derive(Debug)]
pub struct BaScratch {
    free_idx: Vec<usize>,
    order: Vec<usize>,
    jc: Vec<nalgebra::Matrix2x6<f64>>,
    jl: Vec<Matrix2x3<f64>>,
    res: Vec<Vector2<f64>>,
    wts: Vec<f64>,
    cross: Vec<(usize, usize, Matrix6<f64>)>,
    hcc: Vec<Matrix6<f64>>,
    bc: DVector<f64>,
    hll: Vec<Matrix3<f64>>,
    bl: Vec<Vector3<f64>>,
    s: DMatrix<f64>,
    rhs: DVector<f64>,
    hll_inv: Vec<Matrix3<f64>>,
    rhs_l: Vec<Vector3<f64>>,
    old_poses: Vec<Isometry3<f64>>,
    old_points: Vec<Vector3<f64>>,
}

impl Default for BaScratch {
    fn default() -> Self {
        BaScratch {
            free_idx: Vec::new(),
            order: Vec::new(),
            jc: Vec::new(),
            jl: Vec::new(),
            res: Vec::new(),
            wts: Vec::new(),
            cross: Vec::new(),
            hcc: Vec::new(),
            bc: DVector::zeros(0),
            hll: Vec::new(),
            bl: Vec::new(),
            s: DMatrix::zeros(0, 0),
            rhs: DVector::zeros(0),
            hll_inv: Vec::new(),
            rhs_l: Vec::new(),
            old_poses: Vec::new(),
            old_points: Vec::new(),
        }
    }
}

impl Clone for BaScratch {
    fn clone(&self) -> Self {
        BaScratch::default()
    }
}

/// `v` cleared and filled with `n` copies of `x` (capacity kept).
fn refill<T: Clone>(v: &mut Vec<T>, n: usize, x: T) {
    v.clear();
    v.resize(n, x);
}

/// Levenberg–Marquardt bundle adjustment with the Schur complement on the points.
/// `skip[i]` excludes observation `i` (outliers). Returns the final cost. Allocates its
/// buffers; [`bundle_adjust_with`] reuses the caller's.
pub fn bundle_adjust(
    camera: &Camera,
    prob: &mut BaProblem,
    iterations: usize,
    skip: &[bool],
) -> f64 {
    bundle_adjust_with(camera, prob, iterations, skip, &mut BaScratch::default())
}

/// [`bundle_adjust`] with reused buffers (same arithmetic, same result).
pub fn bundle_adjust_with(
    camera: &Camera,
    prob: &mut BaProblem,
    iterations: usize,
    skip: &[bool],
    scratch: &mut BaScratch,
) -> f64 {
    /// Initial LM damping, relative to the diagonal.
    const LAMBDA0: f64 = 1e-4;
    /// Damping floor added to every diagonal entry (keeps 3×3 blocks invertible).
    const DIAG_FLOOR: f64 = 1e-9;
    let BaScratch {
        free_idx,
        order,
        jc,
        jl,
        res,
        wts,
        cross,
        hcc,
        bc,
        hll,
        bl,
        s,
        rhs,
        hll_inv,
        rhs_l,
        old_poses,
        old_points,
    } = scratch;
    let np = prob.poses.len();
    refill(free_idx, np, usize::MAX);
    let mut nf = 0;
    for (i, f) in prob.fixed.iter().enumerate() {
        if !*f {
            free_idx[i] = nf;
            nf += 1;
        }
    }
    let nl = prob.points.len();
    // Observations grouped by point, sorted unstably on a key made unique by the index: the
    // order of a stable sort by (point, camera), without its scratch.
    // Sized once: a filtered `extend` would grow it by doubling.
    order.clear();
    order.reserve(prob.obs.len());
    order.extend((0..prob.obs.len()).filter(|&i| !skip.get(i).copied().unwrap_or(false)));
    order.sort_unstable_by_key(|&i| (prob.obs[i].point, prob.obs[i].cam, i));
    let order = &order[..];
    let mut lambda = LAMBDA0;
    let mut cost = cost_skip(camera, prob, order);
    refill(jc, order.len(), Default::default());
    refill(jl, order.len(), Default::default());
    refill(res, order.len(), Default::default());
    refill(wts, order.len(), 0.0);
    cross.clear();
    // The iterations' and damping attempts' buffers: each is zeroed, copied over or fully
    // written where a fresh one was created before; the dense ones are reallocated only
    // when the number of free cameras changes.
    refill(hcc, nf, Matrix6::zeros());
    if bc.nrows() != 6 * nf {
        *bc = DVector::zeros(6 * nf);
    }
    refill(hll, nl, Matrix3::zeros());
    refill(bl, nl, Vector3::zeros());
    if rhs.nrows() != 6 * nf {
        *rhs = DVector::zeros(6 * nf);
    }
    refill(hll_inv, nl, Matrix3::zeros());
    refill(rhs_l, nl, Vector3::zeros());
    old_poses.clear();
    old_poses.extend_from_slice(&prob.poses);
    old_points.clear();
    old_points.extend_from_slice(&prob.points);
    for _ in 0..iterations {
        // Linearise.
        hcc.fill(Matrix6::zeros());
        bc.fill(0.0);
        hll.fill(Matrix3::zeros());
        bl.fill(Vector3::zeros());
        for (k, &i) in order.iter().enumerate() {
            let o = &prob.obs[i];
            let tcw = &prob.poses[o.cam];
            match residual(camera, tcw, &prob.points[o.point], &o.px) {
                Some((e, jp, pc)) => {
                    let chi2 = e.norm_squared() * o.inv_sigma2;
                    let w = o.inv_sigma2 * huber_weight(chi2);
                    let mut j6 = nalgebra::Matrix2x6::<f64>::zeros();
                    j6.fixed_view_mut::<2, 3>(0, 0)
                        .copy_from(&(jp * -skew(&pc)));
                    j6.fixed_view_mut::<2, 3>(0, 3).copy_from(&jp);
                    jc[k] = j6;
                    jl[k] = jp * tcw.rotation.to_rotation_matrix().matrix();
                    res[k] = e;
                    wts[k] = w;
                }
                None => {
                    wts[k] = 0.0;
                    continue;
                }
            }
            let w = wts[k];
            let e = res[k];
            hll[o.point] += jl[k].transpose() * jl[k] * w;
            bl[o.point] -= jl[k].transpose() * e * w;
            let fi = free_idx[o.cam];
            if fi != usize::MAX {
                hcc[fi] += jc[k].transpose() * jc[k] * w;
                let g = jc[k].transpose() * e * w;
                for r in 0..6 {
                    bc[6 * fi + r] -= g[r];
                }
            }
        }
        // Distance factors (camera–camera): diagonal blocks into hcc, the others kept apart.
        cross.clear();
        for o in &prob.dist {
            let Some((e, ja, jb)) = super::distance_prior::linearise(&prob.poses, o) else {
                continue;
            };
            let w = o.inv_sigma2 * huber_weight(e * e * o.inv_sigma2);
            let (fa, fb) = (free_idx[o.a], free_idx[o.b]);
            for (f, j) in [(fa, &ja), (fb, &jb)] {
                if f != usize::MAX {
                    hcc[f] += j * j.transpose() * w;
                    for r in 0..6 {
                        bc[6 * f + r] -= j[r] * e * w;
                    }
                }
            }
            if fa != usize::MAX && fb != usize::MAX {
                cross.push((fa, fb, ja * jb.transpose() * w));
            }
        }
        // Cabin rotation factors (camera–camera), likewise.
        for o in &prob.rot {
            let Some((e, ja, jb)) = super::cabin_rotation_prior::linearise(&prob.poses, o) else {
                continue;
            };
            let w = o.inv_sigma2 * huber_weight(e.norm_squared() * o.inv_sigma2);
            let (fa, fb) = (free_idx[o.a], free_idx[o.b]);
            for (f, j) in [(fa, &ja), (fb, &jb)] {
                if f != usize::MAX {
                    hcc[f] += j.transpose() * j * w;
                    let g = j.transpose() * e * w;
                    for r in 0..6 {
                        bc[6 * f + r] -= g[r];
                    }
                }
            }
            if fa != usize::MAX && fb != usize::MAX {
                cross.push((fa, fb, ja.transpose() * jb * w));
            }
        }
        // Damped solve with the Schur complement; retry with more damping on failure.
        let mut accepted = false;
        for _attempt in 0..6 {
            if s.nrows() != 6 * nf || s.ncols() != 6 * nf {
                // Another size, or a failed factorisation consumed it.
                *s = DMatrix::zeros(6 * nf, 6 * nf);
            } else {
                s.fill(0.0);
            }
            rhs.copy_from(bc);
            for (fi, h) in hcc.iter().enumerate() {
                let mut hd = *h;
                for r in 0..6 {
                    hd[(r, r)] += lambda * h[(r, r)] + DIAG_FLOOR;
                }
                s.view_mut((6 * fi, 6 * fi), (6, 6)).copy_from(&hd);
            }
            for (fa, fb, blk) in cross.iter() {
                let mut v = s.view_mut((6 * fa, 6 * fb), (6, 6));
                v += blk;
                let mut v = s.view_mut((6 * fb, 6 * fa), (6, 6));
                v += blk.transpose();
            }
            for (j, h) in hll.iter().enumerate() {
                let mut hd = *h;
                for r in 0..3 {
                    hd[(r, r)] += lambda * h[(r, r)] + DIAG_FLOOR;
                }
                hll_inv[j] = hd.try_inverse().unwrap_or_else(Matrix3::zeros);
            }
            // For each point, its observations by free cameras: subtract H_cj H_jj⁻¹ H_jc.
            let mut k0 = 0;
            while k0 < order.len() {
                let j = prob.obs[order[k0]].point;
                let mut k1 = k0;
                while k1 < order.len() && prob.obs[order[k1]].point == j {
                    k1 += 1;
                }
                let hinv = hll_inv[j];
                for a in k0..k1 {
                    let fa = free_idx[prob.obs[order[a]].cam];
                    if fa == usize::MAX || wts[a] == 0.0 {
                        continue;
                    }
                    let hcj_a = jc[a].transpose() * jl[a] * wts[a];
                    let tmp = hcj_a * hinv;
                    let r = tmp * bl[j];
                    for q in 0..6 {
                        rhs[6 * fa + q] -= r[q];
                    }
                    for b in k0..k1 {
                        let fb = free_idx[prob.obs[order[b]].cam];
                        if fb == usize::MAX || wts[b] == 0.0 {
                            continue;
                        }
                        let hcj_b = jc[b].transpose() * jl[b] * wts[b];
                        let blk = tmp * hcj_b.transpose();
                        let mut v = s.view_mut((6 * fa, 6 * fb), (6, 6));
                        v -= blk;
                    }
                }
                k0 = k1;
            }
            if nf > 0 {
                // Factorised in place; the storage comes back for the next attempt (a
                // failed factorisation drops it and the next attempt allocates anew).
                match std::mem::replace(s, DMatrix::zeros(0, 0)).cholesky() {
                    Some(c) => {
                        c.solve_mut(rhs);
                        *s = c.unpack_dirty();
                    }
                    None => {
                        lambda *= 10.0;
                        continue;
                    }
                }
            }
            // `rhs` now holds the camera update (empty without free cameras).
            let dc = &*rhs;
            // Back-substitute the points.
            rhs_l.copy_from_slice(bl);
            for (k, &i) in order.iter().enumerate() {
                let o = &prob.obs[i];
                let fi = free_idx[o.cam];
                if fi == usize::MAX || wts[k] == 0.0 {
                    continue;
                }
                let hcj = jc[k].transpose() * jl[k] * wts[k];
                let d = dc.fixed_rows::<6>(6 * fi);
                rhs_l[o.point] -= hcj.transpose() * d;
            }
            old_poses.copy_from_slice(&prob.poses);
            old_points.copy_from_slice(&prob.points);
            for (i, p) in prob.poses.iter_mut().enumerate() {
                let fi = free_idx[i];
                if fi != usize::MAX {
                    let d: Vector6<f64> = dc.fixed_rows::<6>(6 * fi).into();
                    *p = apply_left(p, &d);
                }
            }
            for (j, p) in prob.points.iter_mut().enumerate() {
                *p += hll_inv[j] * rhs_l[j];
            }
            let new_cost = cost_skip(camera, prob, order);
            if new_cost.is_finite() && new_cost < cost {
                cost = new_cost;
                lambda = (lambda / 3.0).max(1e-9);
                accepted = true;
                break;
            }
            prob.poses.copy_from_slice(old_poses);
            prob.points.copy_from_slice(old_points);
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    cost
}

/// Robust cost of the distance and rotation factors.
fn dist_cost(prob: &BaProblem) -> f64 {
    prob.dist
        .iter()
        .map(|o| huber_cost(super::distance_prior::chi2(&prob.poses, o)))
        .sum::<f64>()
        + prob
            .rot
            .iter()
            .map(|o| huber_cost(super::cabin_rotation_prior::chi2(&prob.poses, o)))
            .sum::<f64>()
}

fn cost_skip(camera: &Camera, prob: &BaProblem, order: &[usize]) -> f64 {
    dist_cost(prob)
        + order
            .iter()
            .map(|&i| {
                let o = &prob.obs[i];
                match residual(camera, &prob.poses[o.cam], &prob.points[o.point], &o.px) {
                    Some((e, _, _)) => huber_cost(e.norm_squared() * o.inv_sigma2),
                    None => huber_cost(1e4),
                }
            })
            .sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)
    }

    /// Deterministic uniform numbers in [−1, 1) from `seed` (an LCG).
    fn uniform_pm1(mut s: u64) -> impl FnMut() -> f64 {
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    fn cloud(n: usize) -> Vec<Vector3<f64>> {
        let mut r = uniform_pm1(12345);
        (0..n)
            .map(|_| Vector3::new(r() * 2.0, r() * 1.5, 4.0 + r()))
            .collect()
    }

    #[test]
    fn pose_only_recovers_perturbed_pose_and_rejects_outliers() {
        let c = cam();
        let truth = Isometry3::new(
            Vector3::new(0.1, -0.05, 0.2),
            Vector3::new(0.02, -0.03, 0.01),
        );
        let pts = cloud(200);
        let mut obs: Vec<PoseObs> = pts
            .iter()
            .map(|p| PoseObs {
                point: *p,
                px: c
                    .project(&(truth * nalgebra::Point3::from(*p)).coords)
                    .unwrap(),
                inv_sigma2: 1.0,
            })
            .collect();
        for o in obs.iter_mut().take(20) {
            o.px.x += 40.0;
        }
        let mut est = Isometry3::identity();
        let mut outl = vec![false; obs.len()];
        let n = optimize_pose(&c, &mut est, &obs, &mut outl);
        assert!(n >= 175, "inliers {n}");
        assert!(outl[..20].iter().all(|o| *o));
        let d = est.inverse() * truth;
        assert!(d.translation.vector.norm() < 1e-6 && d.rotation.angle() < 1e-6);
    }

    #[test]
    fn a_can_distance_holds_the_forward_translation_that_far_points_leave_loose() {
        use super::super::distance_prior::{centre, CentrePrior, DistancePriorConfig};
        // Far scenery (1–2 km) seen with 1 px of noise: a 1 m step forward moves its
        // projections by ~0.1 px, so the points alone leave the step barely observed.
        let c = cam();
        let mut r = uniform_pm1(777);
        let pts: Vec<Vector3<f64>> = (0..40)
            .map(|_| {
                let z = 1500.0 + 500.0 * r();
                Vector3::new(r() * 0.5 * z, r() * 0.3 * z, z)
            })
            .collect();
        // Camera centre at (0, 0, 1): world→camera translation −1 along z.
        let truth = Isometry3::translation(0.0, 0.0, -1.0);
        let obs: Vec<PoseObs> = pts
            .iter()
            .map(|p| {
                let px = c
                    .project(&(truth * nalgebra::Point3::from(*p)).coords)
                    .unwrap();
                PoseObs {
                    point: *p,
                    px: Point2::new(px.x + r(), px.y + r()),
                    inv_sigma2: 1.0,
                }
            })
            .collect();
        // The forward step found, starting from a motion model that predicted 0.8 m.
        let step_error = |prior: Option<&CentrePrior>| {
            let mut est = Isometry3::translation(0.0, 0.0, -0.8);
            let mut outl = vec![false; obs.len()];
            let priors = PosePriors {
                centre: prior.copied(),
                rotation: None,
            };
            let n = optimize_pose_with(&c, &mut est, &obs, &mut outl, &priors);
            assert!(n >= 35, "inliers {n}");
            (centre(&est).z - 1.0).abs()
        };
        let cfg = DistancePriorConfig {
            rel_sigma: 0.05,
            abs_sigma_m: 0.05,
            min_dist: 0.1,
            within_samples: false,
        };
        // The motion model's direction, a little off the true one.
        let prior = CentrePrior::new(Vector3::zeros(), Vector3::new(0.02, 0.0, 1.0), 1.0, &cfg)
            .expect("the direction has a length");
        let (loose, held) = (step_error(None), step_error(Some(&prior)));
        assert!(held < 0.05, "with the CAN distance: {held} m off");
        assert!(
            loose > 3.0 * held,
            "points alone {loose} m off, with CAN {held} m"
        );
    }

    #[test]
    fn bundle_adjust_reduces_cost_to_noise_level() {
        let c = cam();
        let poses: Vec<Isometry3<f64>> = (0..4)
            .map(|k| {
                Isometry3::new(
                    Vector3::new(-0.3 * k as f64, 0.0, 0.0),
                    Vector3::new(0.0, 0.02 * k as f64, 0.0),
                )
            })
            .collect();
        let pts = cloud(150);
        let mut prob = BaProblem {
            poses: poses.clone(),
            fixed: vec![true, true, false, false],
            points: pts.clone(),
            obs: Vec::new(),
            dist: Vec::new(),
            rot: Vec::new(),
        };
        for (ci, p) in poses.iter().enumerate() {
            for (pi, x) in pts.iter().enumerate() {
                let px = c.project(&(p * nalgebra::Point3::from(*x)).coords).unwrap();
                prob.obs.push(BaObs {
                    cam: ci,
                    point: pi,
                    px,
                    inv_sigma2: 1.0,
                });
            }
        }
        prob.poses[2] = apply_left(
            &prob.poses[2],
            &Vector6::new(0.01, -0.01, 0.005, 0.02, 0.01, -0.03),
        );
        prob.poses[3] = apply_left(
            &prob.poses[3],
            &Vector6::new(-0.01, 0.01, 0.0, -0.02, 0.03, 0.01),
        );
        for (i, p) in prob.points.iter_mut().enumerate() {
            *p += Vector3::new(0.01, -0.02, 0.03) * ((i % 5) as f64 - 2.0);
        }
        let c0 = prob.cost(&c);
        let skip = vec![false; prob.obs.len()];
        let c1 = bundle_adjust(&c, &mut prob, 15, &skip);
        assert!(c1 < 1e-6 * c0.max(1.0), "{c0} -> {c1}");
        for (est, truth) in prob.poses.iter().zip(&poses).skip(2) {
            let d = est.inverse() * truth;
            assert!(d.translation.vector.norm() < 1e-4 && d.rotation.angle() < 1e-5);
        }
    }
}
