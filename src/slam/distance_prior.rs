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
pub const MIN_PAIR_DIST_M: f64 = 0.1;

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
    /// Keyframe pairs nearer than this get no local-BA factor (a car standing still: the
    /// distance carries no scale and the direction `u` is undefined); map units.
    pub min_dist: f64,
    /// Only pairs within the speed samples' span (no speed held past the last sample).
    pub within_samples: bool,
}

/// The factor's form in pose-only tracking (`BranchConfig::can_tracking_prior`): the step
/// from the last frame's camera centre `c₀` along the motion model's direction `û` is the
/// CAN distance `d` since it, `e = ûᵀ (C − c₀) − d`. Far scenery constrains one frame's
/// forward translation weakly. The distance alone, `‖C − c₀‖ = d`, is blind to the sign:
/// started just behind `c₀`, it pushed the step backwards, and the motion model then drove
/// the world branch in reverse (synthetic seed-8 highway); along `û` it is linear and keeps
/// the car going the way it went.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CentrePrior {
    /// Fixed camera centre `c₀` (map units = metres).
    pub centre: Vector3<f64>,
    /// Unit direction `û` of the predicted step (map frame).
    pub dir: Vector3<f64>,
    /// Measured distance along it.
    pub d: f64,
    /// Information 1/σ².
    pub inv_sigma2: f64,
}

impl CentrePrior {
    /// The factor for distance `d` from `centre` along `dir` (normalised here; `None` when
    /// it has no length), whitened as the BA's ([`information`]).
    pub fn new(
        centre: Vector3<f64>,
        dir: Vector3<f64>,
        d: f64,
        cfg: &DistancePriorConfig,
    ) -> Option<Self> {
        let n = dir.norm();
        (n.is_finite() && n > 1e-12).then(|| CentrePrior {
            centre,
            dir: dir / n,
            d,
            inv_sigma2: information(d, cfg),
        })
    }

    /// Residual `e` and its Jacobian over `(ω, v)` of the free pose `tcw` (`δC = −Rᵀ δv`).
    pub fn linearise(&self, tcw: &Isometry3<f64>) -> (f64, Vector6<f64>) {
        let e = self.dir.dot(&(centre(tcw) - self.centre)) - self.d;
        let r = tcw.rotation * self.dir;
        (e, Vector6::new(0.0, 0.0, 0.0, -r.x, -r.y, -r.z))
    }
}

/// Information `1/σ²` of a CAN distance `d`, `σ = rel · d + abs`.
pub fn information(d: f64, cfg: &DistancePriorConfig) -> f64 {
    let sigma = cfg.rel_sigma * d + cfg.abs_sigma_m;
    1.0 / (sigma * sigma).max(1e-12)
}

/// Residual `e` and Jacobians (6-vectors over `(ω, v)` of `a` and `b`) of a factor; `None`
/// when the two centres coincide.
pub fn linearise(
    poses: &[Isometry3<f64>],
    o: &DistObs,
) -> Option<(f64, Vector6<f64>, Vector6<f64>)> {
    let (pa, pb) = (poses.get(o.a)?, poses.get(o.b)?);
    let diff = centre(pa) - centre(pb);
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

/// Camera centre `C = −Rᵀ t` of a world→camera pose.
pub fn centre(tcw: &Isometry3<f64>) -> Vector3<f64> {
    -(tcw.rotation.inverse() * tcw.translation.vector)
}

/// Adds the factors of a local BA: consecutive keyframes (by time) among its cameras, not
/// both fixed, at most `MAX_PAIR_DT_S` apart, with a distance from `speed` of at least
/// `cfg.min_dist`. Returns how many were added.
pub fn add_distance_priors(
    ba: &mut LocalBa,
    map: &Map,
    speed: &SpeedLog,
    cfg: &DistancePriorConfig,
) -> usize {
    let mut n = 0;
    for (ta, a, tb, b) in ba.consecutive_pairs(map, MAX_PAIR_DT_S) {
        let d = if cfg.within_samples {
            speed.distance_within(ta, tb)
        } else {
            speed.distance(ta, tb)
        };
        let Some(d) = d else {
            continue;
        };
        if d.is_nan() || d < cfg.min_dist {
            continue;
        }
        ba.prob.dist.push(DistObs {
            a,
            b,
            d,
            inv_sigma2: information(d, cfg),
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
        // The pose-only form: along a direction, against a fixed centre.
        let cfg = DistancePriorConfig {
            rel_sigma: 0.05,
            abs_sigma_m: 0.05,
            min_dist: MIN_PAIR_DIST_M,
            within_samples: false,
        };
        let prior =
            CentrePrior::new(centre(&poses[1]), Vector3::new(0.2, -0.1, 1.0), o.d, &cfg).unwrap();
        let (e, j) = prior.linearise(&poses[0]);
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let (ep, _) = prior.linearise(&apply_left(&poses[0], &d));
            assert!(((ep - e) / h - j[k]).abs() < 1e-5, "pose-only {k}");
        }
        assert!(CentrePrior::new(Vector3::zeros(), Vector3::zeros(), 1.0, &cfg).is_none());
    }
}
