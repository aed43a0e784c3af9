//! Optional metric distance factors between keyframes from CAN speed (world branch,
//! `metric_scale = "can_speed"` with `can_distance_prior = true`): a monocular map's scale is
//! free in every local BA and drifts (measured on the synthetic drives: the world branch's
//! metres per unit doubled to tripled over 10 s although CAN fixed it at initialisation). As
//! systems with wheel odometry do, each local BA gets, for consecutive keyframes (in time)
//! among its cameras, the factor `e = ‖C_a − C_b‖ − d_ab` with `d_ab` the distance integrated
//! from CAN speed between their times, whitened by `σ = rel · d + abs` (CAN accuracy, the
//! chord-vs-arc difference on curves and the head's motion in the cabin) under the same
//! Huber kernel as the reprojection factors.
//!
//! Camera centre `C = −Rᵀ t` of a world→camera pose `(R, t)`; under the left update
//! `T ← (exp(ω), v) · T`, `δC = −Rᵀ δv`, so `∂e/∂(ω, v)_a = [0, −(R_a u)ᵀ]`,
//! `∂e/∂(ω, v)_b = [0, (R_b u)ᵀ]` with `u = (C_a − C_b) / ‖C_a − C_b‖`.

use super::local_mapping::LocalBa;
use super::map::Map;
use super::self_check::SpeedLog;
use nalgebra::{Isometry3, Vector3, Vector6};

/// Keyframe pairs further apart in time than this (s) get no factor (the chord would
/// differ from the integrated path on curves).
const MAX_PAIR_DT_S: f64 = 1.5;
/// Pairs whose CAN distance is below this (m) get no factor (a car standing still: the
/// distance carries no scale and the direction `u` is undefined).
const MIN_PAIR_DIST_M: f64 = 0.1;

/// One distance factor between poses `a` and `b` of a BA problem.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistObs {
    /// First pose index.
    pub a: usize,
    /// Second pose index.
    pub b: usize,
    /// Measured distance between the camera centres (map units = metres).
    pub d: f64,
    /// Information 1/σ².
    pub inv_sigma2: f64,
}

/// Settings of the factor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistancePriorConfig {
    /// Relative σ of a distance.
    pub rel_sigma: f64,
    /// Absolute σ of a distance, metres.
    pub abs_sigma_m: f64,
}

/// Residual `e` and Jacobians (6-vectors over `(ω, v)` of `a` and `b`) of a factor; `None`
/// when the two centres coincide.
pub fn linearise(
    poses: &[Isometry3<f64>],
    o: &DistObs,
) -> Option<(f64, Vector6<f64>, Vector6<f64>)> {
    let (pa, pb) = (poses.get(o.a)?, poses.get(o.b)?);
    let ca = centre(pa);
    let cb = centre(pb);
    let diff = ca - cb;
    let n = diff.norm();
    if n.is_nan() || n <= 1e-9 {
        return None;
    }
    let u = diff / n;
    let ra = pa.rotation * u;
    let rb = pb.rotation * u;
    let ja = Vector6::new(0.0, 0.0, 0.0, -ra.x, -ra.y, -ra.z);
    let jb = Vector6::new(0.0, 0.0, 0.0, rb.x, rb.y, rb.z);
    Some((n - o.d, ja, jb))
}

/// Whitened squared residual of a factor (0 when it cannot be evaluated).
pub fn chi2(poses: &[Isometry3<f64>], o: &DistObs) -> f64 {
    match (poses.get(o.a), poses.get(o.b)) {
        (Some(pa), Some(pb)) => ((centre(pa) - centre(pb)).norm() - o.d).powi(2) * o.inv_sigma2,
        _ => 0.0,
    }
}

fn centre(tcw: &Isometry3<f64>) -> Vector3<f64> {
    -(tcw.rotation.inverse() * tcw.translation.vector)
}

/// Adds the factors of a local BA: consecutive keyframes (by time) among its cameras, not
/// both fixed, at most `MAX_PAIR_DT_S` apart, with a CAN distance of at least
/// `MIN_PAIR_DIST_M`. Returns how many were added.
pub fn add_distance_priors(
    ba: &mut LocalBa,
    map: &Map,
    speed: &SpeedLog,
    cfg: &DistancePriorConfig,
) -> usize {
    let mut n = 0;
    for (ta, a, tb, b) in ba.consecutive_pairs(map, MAX_PAIR_DT_S) {
        let Some(d) = speed.distance(ta, tb) else {
            continue;
        };
        if d.is_nan() || d < MIN_PAIR_DIST_M {
            continue;
        }
        let sigma = cfg.rel_sigma * d + cfg.abs_sigma_m;
        ba.prob.dist.push(DistObs {
            a,
            b,
            d,
            inv_sigma2: 1.0 / (sigma * sigma).max(1e-12),
        });
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::optimizer::apply_left;

    #[test]
    fn jacobian_matches_finite_differences() {
        let poses = vec![
            Isometry3::new(Vector3::new(0.3, -0.2, 1.0), Vector3::new(0.1, 0.2, -0.05)),
            Isometry3::new(Vector3::new(-0.4, 0.1, 3.0), Vector3::new(-0.05, 0.1, 0.02)),
        ];
        let o = DistObs {
            a: 0,
            b: 1,
            d: 1.5,
            inv_sigma2: 1.0,
        };
        let (e, ja, jb) = linearise(&poses, &o).unwrap();
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let mut p = poses.clone();
            p[0] = apply_left(&p[0], &d);
            let (ea, _, _) = linearise(&p, &o).unwrap();
            assert!(((ea - e) / h - ja[k]).abs() < 1e-5, "a {k}");
            let mut p = poses.clone();
            p[1] = apply_left(&p[1], &d);
            let (eb, _, _) = linearise(&p, &o).unwrap();
            assert!(((eb - e) / h - jb[k]).abs() < 1e-5, "b {k}");
        }
    }
}
