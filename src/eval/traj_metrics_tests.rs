//! Tests of the trajectory metrics, against `evo` 1.38.1 on evo's own test data.
//! The reference numbers come from `src/eval/testdata/evo_reference.py` (which lists the
//! equivalent evo CLI commands).

use super::*;
use crate::geometry::pose::pose_from_xyz_qxyzw;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/traj/");

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

/// KITTI pose rows "r00 r01 r02 tx r10 ... tz" (camera→world), stamps = row index.
fn read_kitti(path: &str) -> Trajectory {
    let text = std::fs::read_to_string(path).unwrap();
    let mut t = Trajectory::default();
    for (i, line) in text.lines().enumerate() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!(v.len(), 12, "{path}:{}", i + 1);
        let m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
        let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
        t.push(
            i as f64,
            Pose::from_parts(Translation3::new(v[3], v[7], v[11]), r),
        );
    }
    t
}

/// TUM rows as evo reads them: the fr2_desk GT repeats a stamp (line 10863), which evo keeps
/// and `Trajectory::read_tum` refuses, so this test reads the files itself.
fn read_tum_like_evo(path: &str) -> Trajectory {
    let text = std::fs::read_to_string(path).unwrap();
    let mut t = Trajectory::default();
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        t.push(
            v[0],
            pose_from_xyz_qxyzw([v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]]).unwrap(),
        );
    }
    t
}

#[test]
fn matches_evo_on_fr2_desk_tum() {
    let gt = read_tum_like_evo(&format!("{DATA}evo_fr2_desk_groundtruth.txt"));
    let est = read_tum_like_evo(&format!("{DATA}evo_fr2_desk_ORB.txt"));
    let m = branch_metrics(
        &est.stamps,
        Ok(&gt),
        Ok(&est),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert_eq!(m.matched_poses, 2174);
    // evo_ape tum evo_fr2_desk_groundtruth.txt evo_fr2_desk_ORB.txt --align --correct_scale
    assert!(rel(m.ate_sim3_rmse_m.clone().unwrap(), 0.006123163030157291) < 1e-6);
    // ... --align
    assert!(rel(m.ate_se3_rmse_m.clone().unwrap(), 0.008118977562045396) < 1e-6);
    // ... --align --correct_scale -r angle_deg
    assert!(rel(m.rot_rmse_deg.clone().unwrap(), 0.9890356583679113) < 1e-6);
    assert!(rel(m.sim3_scale.clone().unwrap(), 0.9969698308032563) < 1e-9);
    assert!(rel(m.path_length_m.clone().unwrap(), 18.69098334802095) < 1e-9);
    // evo's rpe_base on time pairs (evo_reference.py), 76 pairs.
    assert_eq!(m.rpe_pairs, 76);
    assert!(rel(m.rpe_1s_trans_rmse_m.clone().unwrap(), 0.00766387653102732) < 1e-6);
    assert!(rel(m.rpe_1s_rot_rmse_deg.clone().unwrap(), 0.5069493074477258) < 1e-6);
    // evo_rpe tum ... --align --correct_scale --delta 1 --delta_unit f -r angle_deg
    assert!(rel(m.rpe_1f_rot_rmse_deg.clone().unwrap(), 0.28051922626732656) < 1e-6);
    // evo_rpe tum ... --align --correct_scale --delta 30 --delta_unit f [-r angle_deg]
    let f = branch_metrics(
        &est.stamps,
        Ok(&gt),
        Ok(&est),
        T_MAX_DIFF_S,
        RpeDelta::Frames(30),
    );
    assert!(rel(f.rpe_1s_trans_rmse_m.unwrap(), 0.007881771226471499) < 1e-6);
    assert!(rel(f.rpe_1s_rot_rmse_deg.unwrap(), 0.5086848093259911) < 1e-6);
    assert_eq!(m.coverage, Ok(1.0));
}

#[test]
fn matches_evo_on_kitti_00() {
    let gt = read_kitti(&format!("{DATA}evo_KITTI_00_gt.txt"));
    let est = read_kitti(&format!("{DATA}evo_KITTI_00_ORB.txt"));
    // Index stamps 1 s apart: association is one to one, as evo's kitti mode.
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&est),
        T_MAX_DIFF_S,
        RpeDelta::Frames(10),
    );
    assert_eq!(m.matched_poses, 4541);
    // evo_ape kitti evo_KITTI_00_gt.txt evo_KITTI_00_ORB.txt --align --correct_scale
    assert!(rel(m.ate_sim3_rmse_m.unwrap(), 0.937709073611404) < 1e-6);
    // evo_ape kitti ... --align   (CLI prints 1.303450)
    assert!(rel(m.ate_se3_rmse_m.unwrap(), 1.303449714565045) < 1e-6);
    assert!(rel(m.rot_rmse_deg.unwrap(), 0.7563005166348626) < 1e-5);
    assert!(rel(m.sim3_scale.unwrap(), 1.0046980764526638) < 1e-9);
    // evo_rpe kitti ... --align --correct_scale --delta 10 --delta_unit f [-r angle_deg]
    assert!(rel(m.rpe_1s_trans_rmse_m.unwrap(), 0.18926635013619342) < 1e-6);
    assert!(rel(m.rpe_1s_rot_rmse_deg.unwrap(), 0.6234098838093698) < 1e-5);
    // ... --delta 1 --delta_unit f -r angle_deg
    assert!(rel(m.rpe_1f_rot_rmse_deg.unwrap(), 0.11497352125979235) < 1e-5);
}

/// A deterministic standard normal sampler (LCG + Box–Muller), so tests need no rand crate.
pub(crate) struct Gauss(u64);
impl Gauss {
    pub(crate) fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub(crate) fn next(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

fn circle(n: usize, fps: f64) -> Trajectory {
    let mut t = Trajectory::default();
    for i in 0..n {
        let s = i as f64 / fps;
        let a = 0.2 * s;
        let p = pose_from_xyz_qxyzw(
            [5.0 * a.cos(), 0.3 * (3.0 * a).sin(), 5.0 * a.sin()],
            [0.0, (a / 2.0).sin(), 0.0, (a / 2.0).cos()],
        )
        .unwrap();
        t.push(s, p);
    }
    t
}

#[test]
fn ground_truth_as_estimate_gives_zero() {
    let gt = circle(300, 30.0);
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&gt),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(RPE_WINDOW_S),
    );
    assert!(m.ate_sim3_rmse_m.unwrap() < 1e-9);
    assert!(m.ate_se3_rmse_m.unwrap() < 1e-9);
    assert!(m.rot_rmse_deg.unwrap() < 1e-6);
    assert!(m.rpe_1s_trans_rmse_m.unwrap() < 1e-9);
    assert!(m.rpe_1f_rot_rmse_deg.unwrap() < 1e-6);
    assert!((m.sim3_scale.unwrap() - 1.0).abs() < 1e-9);
    assert_eq!(m.rpe_pairs, 9);
    assert_eq!(m.coverage, Ok(1.0));
}

#[test]
fn known_noise_gives_expected_ate() {
    let gt = circle(6000, 30.0);
    let sigma = 0.05;
    let mut g = Gauss(7);
    // The estimate lives in a frame rotated, shifted and scaled by 1/3 (monocular scale).
    let w = Sim3 {
        rotation: UnitQuaternion::from_euler_angles(0.4, 0.1, -0.7)
            .to_rotation_matrix()
            .into_inner(),
        translation: Vector3::new(2.0, -1.0, 0.5),
        scale: 1.0 / 3.0,
    };
    let mut est = Trajectory::default();
    for (s, p) in gt.stamps.iter().zip(&gt.poses) {
        let mut q = *p;
        q.translation.vector += Vector3::new(g.next(), g.next(), g.next()) * sigma;
        est.push(*s + 0.002, w.apply_pose(&q));
    }
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&est),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(RPE_WINDOW_S),
    );
    let expected = sigma * 3f64.sqrt();
    assert!(
        rel(m.ate_sim3_rmse_m.clone().unwrap(), expected) < 0.02,
        "{:?}",
        m.ate_sim3_rmse_m
    );
    assert!((m.sim3_scale.unwrap() - 3.0).abs() < 0.01);
    // Without scale the estimate is a third the size: SE(3) ATE is large.
    assert!(m.ate_se3_rmse_m.unwrap() > 1.0);
    // RPE translation of independent noise at both ends: sqrt(2)·sigma·sqrt(3).
    assert!(rel(m.rpe_1s_trans_rmse_m.unwrap(), expected * 2f64.sqrt()) < 0.1);
}

#[test]
fn missing_and_degenerate_inputs_are_reasons() {
    let gt = circle(10, 30.0);
    let m = branch_metrics(
        &gt.stamps,
        Err("no gt".into()),
        Ok(&gt),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert_eq!(m.coverage, Ok(1.0));
    assert_eq!(m.ate_sim3_rmse_m, Err("no gt".into()));
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Err("no run".into()),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert!(m.coverage.is_err());
    let empty = Trajectory::default();
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&empty),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert_eq!(m.coverage, Ok(0.0));
    assert!(m.ate_sim3_rmse_m.unwrap_err().contains("no poses"));
    assert!(m.rpe_1f_rot_rmse_deg.is_err());
    let mut shifted = gt.clone();
    shifted.stamps.iter_mut().for_each(|s| *s += 100.0);
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&shifted),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert!(m.ate_se3_rmse_m.unwrap_err().contains("t_max_diff"));
    // Two matched poses: too few to align; only 0.3 s long: no RPE pair.
    let mut two = Trajectory::default();
    two.push(gt.stamps[0], gt.poses[0]);
    two.push(gt.stamps[1], gt.poses[1]);
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&two),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert!(m.ate_sim3_rmse_m.unwrap_err().contains("at least 3"));
    let m = branch_metrics(
        &gt.stamps,
        Ok(&gt),
        Ok(&gt),
        T_MAX_DIFF_S,
        RpeDelta::Seconds(1.0),
    );
    assert!(m.rpe_1s_trans_rmse_m.is_err());
}

#[test]
fn association_follows_evo() {
    let a = [0.0, 1.0, 2.0, 3.0];
    let b = [0.004, 0.996, 2.02, 3.0, 4.0];
    // est longer: ref matched into est.
    assert_eq!(associate(&a, &b, 0.01), vec![(0, 0), (1, 1), (3, 3)]);
    assert_eq!(associate(&b, &a, 0.01), vec![(0, 0), (1, 1), (3, 3)]);
    assert_eq!(frame_pairs(7, 3), vec![(0, 3), (3, 6)]);
    assert_eq!(
        time_pairs(&[0.0, 0.5, 1.0, 1.6, 2.0, 4.0, 5.0], 1.0),
        vec![(0, 2), (2, 4), (5, 6)]
    );
}

#[test]
fn rotation_only_alignment_removes_a_global_rotation_and_keeps_a_local_error() {
    use nalgebra::{UnitQuaternion, Vector3};
    // A head that only turns (positions fixed): the estimate is the GT seen from a frame
    // rotated by 30° about z, plus a 2° error on one pose of ten.
    let off = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
    let mut gt = Vec::new();
    let mut est = Vec::new();
    for i in 0..10 {
        let q = UnitQuaternion::from_euler_angles(0.0, (i as f64 * 5.0).to_radians(), 0.0);
        gt.push(Pose::from_parts(Vector3::zeros().into(), q));
        let mut qe = off.inverse() * q;
        if i == 4 {
            qe *= UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 2f64.to_radians());
        }
        est.push(Pose::from_parts(Vector3::zeros().into(), qe));
    }
    let r = rotation_only_rmse_deg(&gt, &est).unwrap();
    // One 2° error among ten poses: RMSE ≈ 2/√10 ≈ 0.632° (the alignment absorbs a little).
    assert!((r - 2.0 / 10f64.sqrt()).abs() < 0.1, "{r}");
    est[4] = Pose::from_parts(Vector3::zeros().into(), off.inverse() * gt[4].rotation);
    // acos near 1 limits the precision of a zero angle to ~1e-6°.
    let z = rotation_only_rmse_deg(&gt, &est).unwrap();
    assert!(z < 1e-5, "{z}");
}
