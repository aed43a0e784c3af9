//! Optional relative-rotation factors in the world branch's local BA from the cabin branch
//! (`[slam.extra] cabin_rotation_prior_deg`). Both branches track the same camera: between
//! two times a and b, the world camera's relative rotation `R_b R_aᵀ` (world→camera
//! rotations) and the cabin camera's `C_ab = R^cab_b (R^cab_a)ᵀ` differ only by the car's
//! own rotation over that interval, conjugated into the camera frame. On far scenery seen
//! through a band of the image, a monocular world map leaves a yaw traded for a sideways
//! translation almost unobserved (the bas-relief ambiguity), and a young map's local BA
//! slides along it; the cabin, near and filling most of the image, measures the head's
//! rotation to ~0.1°. Each local BA therefore gets, for consecutive keyframes (in time) among
//! its cameras, the factor `e = Log(R_b R_aᵀ C_abᵀ)`, whitened by `σ` and under the same
//! Huber kernel as the reprojection factors: it holds where the car drives straight and
//! gives way where it turns (its residual then is the car's turn).
//!
//! The cabin's rotation-only poses (before its map, `rotation_only`) count as well: a
//! rotation chain and the map that grows from it share one frame and one map id (a broken
//! chain takes a new id). A world map that starts before the cabin's would otherwise get no
//! factor in its first, most ambiguous local BAs. While the cabin's map is provisional
//! (`slam::provisional`), the cabin's rotation-only poses go on being the ones recorded
//! (`TrackOutput::rotation_only`).
//!
//! Under the left update `R ← exp(ω) R`: `e ≈ e₀ + ω_b − C_ab ω_a`, so
//! `∂e/∂(ω, v)_a = [−C_ab, 0]`, `∂e/∂(ω, v)_b = [I, 0]`.

use super::local_mapping::LocalBa;
use super::map::Map;
use nalgebra::{Isometry3, Matrix3, Matrix3x6, Rotation3, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// Cabin rotations kept (≈ 8 s at 30 FPS; a local BA spans the last keyframes only).
const CAPACITY: usize = 256;
/// Keyframe pairs further apart in time than this (s) get no factor (the car may turn).
pub const MAX_PAIR_DT_S: f64 = 0.5;

/// The cabin branch's world→camera rotations by frame time, with its map id (rotations of
/// different cabin maps are in different frames and are never compared).
#[derive(Clone, Debug, Default)]
pub struct CabinRotations {
    samples: VecDeque<(i64, u32, UnitQuaternion<f64>)>,
}

impl CabinRotations {
    /// Records the cabin's world→camera rotation at `t_ns` (times must increase; an older or
    /// repeated time is ignored).
    pub fn push(&mut self, t_ns: i64, map_id: u32, r_cw: UnitQuaternion<f64>) {
        if self.samples.back().is_some_and(|b| b.0 >= t_ns) {
            return;
        }
        if self.samples.len() >= CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back((t_ns, map_id, r_cw));
    }

    /// The rotation recorded at exactly `t_ns`, with its cabin map id.
    pub fn at(&self, t_ns: i64) -> Option<(u32, UnitQuaternion<f64>)> {
        let i = self.samples.binary_search_by_key(&t_ns, |s| s.0).ok()?;
        self.samples.get(i).map(|s| (s.1, s.2))
    }
}

/// One relative-rotation factor between poses `a` and `b` of a BA problem.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotObs {
    /// First pose index (earlier time).
    pub a: usize,
    /// Second pose index.
    pub b: usize,
    /// The cabin's relative camera rotation `C_ab`.
    pub c: Rotation3<f64>,
    /// Information 1/σ² (rad⁻²).
    pub inv_sigma2: f64,
}

/// Residual `e` and Jacobians (3×6 over `(ω, v)` of `a` and `b`) of a factor; `None` when a
/// pose index is out of range.
pub fn linearise(
    poses: &[Isometry3<f64>],
    o: &RotObs,
) -> Option<(Vector3<f64>, Matrix3x6<f64>, Matrix3x6<f64>)> {
    let (pa, pb) = (poses.get(o.a)?, poses.get(o.b)?);
    let e = (pb.rotation * pa.rotation.inverse()).to_rotation_matrix() * o.c.inverse();
    let mut ja = Matrix3x6::zeros();
    let mut jb = Matrix3x6::zeros();
    ja.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-o.c.matrix()));
    jb.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    Some((e.scaled_axis(), ja, jb))
}

/// Whitened squared residual of a factor (0 when it cannot be evaluated).
pub fn chi2(poses: &[Isometry3<f64>], o: &RotObs) -> f64 {
    linearise(poses, o)
        .map(|(e, _, _)| e.norm_squared() * o.inv_sigma2)
        .unwrap_or(0.0)
}

/// Adds the factors of a local BA: consecutive keyframes (by time) among its cameras, not
/// both fixed, at most [`MAX_PAIR_DT_S`] apart, both with a cabin rotation of one cabin map.
/// Returns how many were added.
pub fn add_cabin_rotation_priors(
    ba: &mut LocalBa,
    map: &Map,
    cabin: &CabinRotations,
    sigma_rad: f64,
) -> usize {
    if sigma_rad.is_nan() || sigma_rad <= 0.0 {
        return 0;
    }
    let mut n = 0;
    for (ta, a, tb, b) in ba.consecutive_pairs(map, MAX_PAIR_DT_S) {
        let (Some((ma, ra)), Some((mb, rb))) = (cabin.at(ta), cabin.at(tb)) else {
            continue;
        };
        if ma != mb {
            continue;
        }
        ba.prob.rot.push(RotObs {
            a,
            b,
            c: (rb * ra.inverse()).to_rotation_matrix(),
            inv_sigma2: 1.0 / (sigma_rad * sigma_rad),
        });
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::optimizer::apply_left;
    use nalgebra::{Translation3, Vector6};

    fn pose(roll: f64, pitch: f64, yaw: f64, t: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let poses = vec![
            pose(0.1, -0.2, 0.3, [0.5, 0.1, -1.0]),
            pose(0.12, -0.17, 0.36, [0.4, 0.2, -2.0]),
        ];
        let c = UnitQuaternion::from_euler_angles(0.015, 0.04, 0.05).to_rotation_matrix();
        let o = RotObs {
            a: 0,
            b: 1,
            c,
            inv_sigma2: 1.0,
        };
        let (e0, ja, jb) = linearise(&poses, &o).unwrap();
        let h = 1e-6;
        for (which, j) in [(0usize, ja), (1, jb)] {
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let mut p = poses.clone();
                p[which] = apply_left(&p[which], &d);
                let (e1, _, _) = linearise(&p, &o).unwrap();
                let num = (e1 - e0) / h;
                // First order in the residual (≈ 0.03 rad here): a few per cent.
                let err = (num - j.column(k)).norm();
                assert!(
                    err < 0.05,
                    "pose {which}, column {k}: numeric {num:?} vs {:?}",
                    j.column(k)
                );
            }
        }
    }

    #[test]
    fn a_consistent_pair_has_no_residual_and_a_turn_has_its_angle() {
        let a = pose(0.1, -0.2, 0.3, [0.0, 0.0, 0.0]);
        let turn = UnitQuaternion::from_euler_angles(0.0, 0.02, 0.0);
        let b = Isometry3::from_parts(a.translation, turn * a.rotation);
        let same = RotObs {
            a: 0,
            b: 1,
            c: turn.to_rotation_matrix(),
            inv_sigma2: 1.0,
        };
        assert!(chi2(&[a, b], &same) < 1e-20);
        let straight = RotObs {
            c: Rotation3::identity(),
            ..same
        };
        assert!((chi2(&[a, b], &straight).sqrt() - 0.02).abs() < 1e-9);
    }

    #[test]
    fn rotations_are_found_by_exact_time_and_kept_in_order() {
        let mut log = CabinRotations::default();
        let q = UnitQuaternion::from_euler_angles(0.0, 0.1, 0.0);
        log.push(10, 1, q);
        log.push(20, 1, q.inverse());
        log.push(15, 1, q); // older: ignored
        assert_eq!(log.at(10).map(|s| s.0), Some(1));
        assert!(log.at(15).is_none());
        assert!(log
            .at(20)
            .is_some_and(|(_, r)| r.angle_to(&q.inverse()) < 1e-12));
        for t in 0..(CAPACITY as i64 + 10) {
            log.push(100 + t, 2, q);
        }
        assert!(log.at(10).is_none(), "the oldest samples are dropped");
        assert!(log.at(100 + CAPACITY as i64 + 9).is_some());
    }
}
