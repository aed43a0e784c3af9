//! Trajectory error of one branch (inT_C or extT_C) against ground truth, with `evo`'s
//! definitions (evo 1.38, checked against it in the tests below):
//!
//! - association: `evo.core.sync.associate_trajectories` (nearest stamp within
//!   `--t_max_diff`, default 0.01 s, the shorter trajectory matched into the longer);
//! - `ate_sim3_rmse_m`: `evo_ape tum GT EST --align --correct_scale` (translation part, RMSE);
//! - `ate_se3_rmse_m`: `evo_ape tum GT EST --align`;
//! - `rot_rmse_deg`: `evo_ape tum GT EST --align --correct_scale -r angle_deg` (the rotation of
//!   Umeyama does not depend on the scale, so SE(3) and Sim(3) give the same number);
//! - `ate_pct_of_length`: `ate_sim3_rmse_m` / path length of the associated GT × 100;
//! - `rpe_1s_*`: evo's RPE error `E_ij = (G_i⁻¹G_j)⁻¹ (P_i⁻¹P_j)` after the Sim(3) alignment
//!   (`evo_rpe --align --correct_scale`), translation norm and rotation angle, RMSE, over
//!   consecutive non-overlapping pairs chosen by time (evo offers only frames/metres/angles as
//!   delta units; its consecutive-pairs rule is applied to the GT stamps: the next pair starts
//!   where the last ended, at the first pose ≥ 1 s later; a pair spanning more than
//!   1.5 s, across a tracking gap, is not scored).

use super::align::{umeyama, Sim3};
use crate::geometry::{Pose, Trajectory};
use nalgebra::Vector3;

/// A metric value, or why it could not be computed (reported as `null` + `"<key>_why"`).
pub type Metric = Result<f64, String>;

/// evo's default `--t_max_diff` (s): largest stamp difference for two poses to be associated.
pub const T_MAX_DIFF_S: f64 = 0.01;
/// Window of the relative pose error (s), the "RPE over 1 s windows".
pub const RPE_WINDOW_S: f64 = 1.0;
/// Slack on the window (s) so that a 1 s window of 30 fps stamps is not missed by rounding.
pub const PAIR_EPS_S: f64 = 1e-6;
/// A time pair spanning more than `window × (1 + this)` (a tracking gap) is not scored.
pub const RPE_MAX_OVERSHOOT: f64 = 0.5;
/// Shortest GT path (m) for which a percentage of path length is meaningful.
pub const MIN_PATH_LENGTH_M: f64 = 1e-6;

/// Index pairs `(i_1, i_2)` of `stamps_1` / `stamps_2` matched by nearest time within
/// `max_diff` (evo's `matching_time_indices`, sorted stamps); `stamps_2` must be increasing.
pub fn matching_time_indices(
    stamps_1: &[f64],
    stamps_2: &[f64],
    max_diff: f64,
) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let (Some(first), Some(last)) = (stamps_2.first(), stamps_2.last()) else {
        return out;
    };
    for (i1, &s1) in stamps_1.iter().enumerate() {
        if s1 < first - max_diff || s1 > last + max_diff {
            continue;
        }
        let mut i2 = stamps_2.partition_point(|&s| s <= s1);
        if i2 >= stamps_2.len() {
            i2 = stamps_2.len() - 1;
        }
        let diff_ub = stamps_2[i2] - s1;
        let diff_lb = if i2 > 0 {
            s1 - stamps_2[i2 - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            i2
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            i2 - 1
        } else {
            continue;
        };
        out.push((i1, best));
    }
    out
}

/// evo's `associate_trajectories(ref, est)`: pairs `(ref index, est index)`, matching the
/// trajectory with fewer poses into the other one.
pub fn associate(ref_stamps: &[f64], est_stamps: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    if est_stamps.len() > ref_stamps.len() {
        matching_time_indices(ref_stamps, est_stamps, max_diff)
    } else {
        matching_time_indices(est_stamps, ref_stamps, max_diff)
            .into_iter()
            .map(|(e, r)| (r, e))
            .collect()
    }
}

/// How the pairs of the relative pose error are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RpeDelta {
    /// Consecutive pairs by time (s), as described in the module docs.
    Seconds(f64),
    /// Consecutive pairs every `n` poses (`evo_rpe --delta n --delta_unit f`).
    Frames(usize),
}

/// Consecutive, non-overlapping index pairs about `delta` seconds apart (module docs).
pub fn time_pairs(stamps: &[f64], delta: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    if stamps.is_empty() {
        return out;
    }
    let mut last = 0usize;
    for i in 1..stamps.len() {
        if stamps[i] - stamps[last] >= delta - PAIR_EPS_S {
            if stamps[i] - stamps[last] <= delta * (1.0 + RPE_MAX_OVERSHOOT) {
                out.push((last, i));
            }
            last = i;
        }
    }
    out
}

/// evo's `filter_pairs_by_index(poses, n, all_pairs=False)`.
pub fn frame_pairs(len: usize, n: usize) -> Vec<(usize, usize)> {
    if n == 0 {
        return Vec::new();
    }
    let ids: Vec<usize> = (0..len).step_by(n).collect();
    ids.windows(2).map(|w| (w[0], w[1])).collect()
}

/// Rotation angle of a pose's rotation in degrees (evo's `so3_log_angle`, degrees), computed
/// with `atan2` so that small angles keep their precision.
pub fn rotation_angle_deg(p: &Pose) -> f64 {
    let q = p.rotation.quaternion();
    (2.0 * q.imag().norm().atan2(q.w.abs())).to_degrees()
}

/// Root mean square; `None` for an empty slice.
pub fn rmse(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        None
    } else {
        Some((v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt())
    }
}

/// Sum of distances between consecutive positions (evo's `path_length`).
pub fn path_length(poses: &[Pose]) -> f64 {
    poses
        .windows(2)
        .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
        .sum()
}

/// Relative pose errors over `pairs`: (translation norms in the units of the poses, rotation
/// angles in degrees); `gt` and `est` are associated (same length).
pub fn rpe_errors(gt: &[Pose], est: &[Pose], pairs: &[(usize, usize)]) -> (Vec<f64>, Vec<f64>) {
    let mut tr = Vec::with_capacity(pairs.len());
    let mut rot = Vec::with_capacity(pairs.len());
    for &(i, j) in pairs {
        let e = (gt[i].inverse() * gt[j]).inverse() * (est[i].inverse() * est[j]);
        tr.push(e.translation.vector.norm());
        rot.push(rotation_angle_deg(&e));
    }
    (tr, rot)
}

/// The metrics of one branch (DESIGN.md §3.3 keys, plus a few extra ones).
#[derive(Clone, Debug)]
pub struct BranchMetrics {
    /// Fraction of the drive's frames that have a run pose within `T_MAX_DIFF_S`.
    pub coverage: Metric,
    /// ATE RMSE (m) after Sim(3) Umeyama alignment.
    pub ate_sim3_rmse_m: Metric,
    /// ATE RMSE (m) after SE(3) Umeyama alignment.
    pub ate_se3_rmse_m: Metric,
    /// `ate_sim3_rmse_m` as a percentage of the associated GT path length.
    pub ate_pct_of_length: Metric,
    /// Scale s of the Sim(3) alignment (GT metres per estimate unit).
    pub sim3_scale: Metric,
    /// Rotation RMSE (degrees) after alignment.
    pub rot_rmse_deg: Metric,
    /// Rotation RMSE (degrees) after aligning the rotations only (the best single rotation,
    /// estimate frame → GT frame). For the cabin, whose camera moves only centimetres, a
    /// position-based Sim(3) fit leaves the rotation of the alignment ill-defined; this one
    /// does not depend on positions.
    pub rot_rmse_deg_rot_aligned: Metric,
    /// RPE translation RMSE (m) over `RPE_WINDOW_S` windows, after Sim(3) alignment.
    pub rpe_1s_trans_rmse_m: Metric,
    /// RPE rotation RMSE (degrees) over `RPE_WINDOW_S` windows.
    pub rpe_1s_rot_rmse_deg: Metric,
    /// RPE rotation RMSE (degrees) between consecutive matched poses (`evo_rpe --delta 1
    /// --delta_unit f -r angle_deg`): the frame-to-frame rotation noise. A tracker can
    /// wander tenths of a degree every frame while its drift over a second stays small;
    /// a second branch used as a rotation reference must be quieter than this.
    pub rpe_1f_rot_rmse_deg: Metric,
    /// Number of associated GT/estimate pose pairs.
    pub matched_poses: usize,
    /// Path length (m) of the associated GT.
    pub path_length_m: Metric,
    /// Number of RPE pairs scored.
    pub rpe_pairs: usize,
    /// The Sim(3) alignment (estimate → GT), when it could be computed.
    pub sim3: Option<Sim3>,
    /// Associated GT positions and aligned estimate positions (for plots).
    pub aligned: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// Per-pose translation error after Sim(3) (m), for plots and distributions.
    pub ate_errors_m: Vec<f64>,
}

impl BranchMetrics {
    /// Every metric missing for the same reason.
    pub fn missing(why: &str) -> Self {
        let e = || Err(why.to_string());
        BranchMetrics {
            coverage: e(),
            ate_sim3_rmse_m: e(),
            ate_se3_rmse_m: e(),
            ate_pct_of_length: e(),
            sim3_scale: e(),
            rot_rmse_deg: e(),
            rot_rmse_deg_rot_aligned: e(),
            rpe_1s_trans_rmse_m: e(),
            rpe_1s_rot_rmse_deg: e(),
            rpe_1f_rot_rmse_deg: e(),
            matched_poses: 0,
            path_length_m: e(),
            rpe_pairs: 0,
            sim3: None,
            aligned: Vec::new(),
            ate_errors_m: Vec::new(),
        }
    }
}

/// Fraction of `frame_stamps` (s) that have an estimate pose within `max_diff`.
pub fn coverage(frame_stamps: &[f64], est: &Trajectory, max_diff: f64) -> Metric {
    if frame_stamps.is_empty() {
        return Err("the drive lists no frames".into());
    }
    let n = matching_time_indices(frame_stamps, &est.stamps, max_diff).len();
    Ok(n as f64 / frame_stamps.len() as f64)
}

/// Rotation RMSE (degrees) after the best rotation-only alignment R (estimate frame → GT
/// frame): R maximises Σ tr(R_gt_iᵀ · R · R_est_i), i.e. R = polar factor of
/// Σ R_gt_i · R_est_iᵀ (SVD, with the sign fixed to a proper rotation).
pub fn rotation_only_rmse_deg(gt: &[Pose], est: &[Pose]) -> Metric {
    if gt.is_empty() || gt.len() != est.len() {
        return Err("no matched poses".into());
    }
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for (g, e) in gt.iter().zip(est) {
        m += g.rotation.to_rotation_matrix().matrix()
            * e.rotation.to_rotation_matrix().matrix().transpose();
    }
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err("rotation alignment: SVD did not converge".into());
    };
    let mut d = nalgebra::Matrix3::<f64>::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = nalgebra::Rotation3::from_matrix_unchecked(u * d * v_t);
    let errs: Vec<f64> = gt
        .iter()
        .zip(est)
        .map(|(g, e)| {
            let rel =
                g.rotation.to_rotation_matrix().inverse() * r * e.rotation.to_rotation_matrix();
            // Via the quaternion: its angle is robust where acos of the trace would give NaN
            // for a rotation that is numerically the identity.
            nalgebra::UnitQuaternion::from_rotation_matrix(&rel)
                .angle()
                .to_degrees()
        })
        .collect();
    rmse(&errs).ok_or_else(|| "no poses".to_string())
}

/// All trajectory metrics of one branch. `gt` / `est` are `Err(why)` when missing.
pub fn branch_metrics(
    frame_stamps: &[f64],
    gt: Result<&Trajectory, String>,
    est: Result<&Trajectory, String>,
    max_diff: f64,
    delta: RpeDelta,
) -> BranchMetrics {
    let est = match est {
        Ok(e) => e,
        Err(why) => return BranchMetrics::missing(&why),
    };
    let mut m = BranchMetrics::missing("");
    m.coverage = coverage(frame_stamps, est, max_diff);
    let gt = match gt {
        Ok(g) => g,
        Err(why) => {
            let cov = m.coverage.clone();
            m = BranchMetrics::missing(&why);
            m.coverage = cov;
            return m;
        }
    };
    let fail = |m: &mut BranchMetrics, why: String| {
        let cov = m.coverage.clone();
        let matched = m.matched_poses;
        *m = BranchMetrics::missing(&why);
        m.coverage = cov;
        m.matched_poses = matched;
    };
    if est.is_empty() {
        fail(&mut m, "the run's trajectory has no poses".into());
        return m;
    }
    let pairs = associate(&gt.stamps, &est.stamps, max_diff);
    m.matched_poses = pairs.len();
    if pairs.is_empty() {
        fail(
            &mut m,
            format!("no run pose within {max_diff} s of a ground-truth stamp (t_max_diff)"),
        );
        return m;
    }
    let g: Vec<Pose> = pairs.iter().map(|&(r, _)| gt.poses[r]).collect();
    let g_t: Vec<f64> = pairs.iter().map(|&(r, _)| gt.stamps[r]).collect();
    let e: Vec<Pose> = pairs.iter().map(|&(_, k)| est.poses[k]).collect();
    let gx: Vec<Vector3<f64>> = g.iter().map(|p| p.translation.vector).collect();
    let ex: Vec<Vector3<f64>> = e.iter().map(|p| p.translation.vector).collect();
    let len = path_length(&g);
    m.path_length_m = Ok(len);
    m.rot_rmse_deg_rot_aligned = rotation_only_rmse_deg(&g, &e);

    let ate = |a: &Sim3| -> (Vec<f64>, Vec<Pose>) {
        let al: Vec<Pose> = e.iter().map(|p| a.apply_pose(p)).collect();
        let errs = al
            .iter()
            .zip(&g)
            .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
            .collect();
        (errs, al)
    };
    match umeyama(&ex, &gx, false) {
        Ok(a) => {
            let (errs, _) = ate(&a);
            m.ate_se3_rmse_m = rmse(&errs).ok_or_else(|| "no poses".to_string());
        }
        Err(why) => m.ate_se3_rmse_m = Err(why),
    }
    match umeyama(&ex, &gx, true) {
        Ok(a) => {
            let (errs, al) = ate(&a);
            let r = rmse(&errs).unwrap_or(0.0);
            m.ate_sim3_rmse_m = Ok(r);
            m.sim3_scale = Ok(a.scale);
            m.ate_pct_of_length = if len > MIN_PATH_LENGTH_M {
                Ok(100.0 * r / len)
            } else {
                Err(format!(
                    "ground-truth path length {len:.3e} m is too short for a percentage"
                ))
            };
            let rot: Vec<f64> = al
                .iter()
                .zip(&g)
                .map(|(a, b)| rotation_angle_deg(&(b.inverse() * a)))
                .collect();
            m.rot_rmse_deg = rmse(&rot).ok_or_else(|| "no poses".to_string());
            let rpe_pairs = match delta {
                RpeDelta::Seconds(s) => time_pairs(&g_t, s),
                RpeDelta::Frames(n) => frame_pairs(g.len(), n),
            };
            m.rpe_pairs = rpe_pairs.len();
            if rpe_pairs.is_empty() {
                let why = format!(
                    "no pose pair {delta:?} apart among {} matched poses",
                    g.len()
                );
                m.rpe_1s_trans_rmse_m = Err(why.clone());
                m.rpe_1s_rot_rmse_deg = Err(why);
            } else {
                let (tr, rot) = rpe_errors(&g, &al, &rpe_pairs);
                m.rpe_1s_trans_rmse_m = Ok(rmse(&tr).unwrap_or(0.0));
                m.rpe_1s_rot_rmse_deg = Ok(rmse(&rot).unwrap_or(0.0));
            }
            let (_, rot) = rpe_errors(&g, &al, &frame_pairs(g.len(), 1));
            m.rpe_1f_rot_rmse_deg =
                rmse(&rot).ok_or_else(|| format!("fewer than 2 of {} poses", g.len()));
            m.aligned = gx
                .iter()
                .zip(&al)
                .map(|(a, b)| (*a, b.translation.vector))
                .collect();
            m.ate_errors_m = errs;
            m.sim3 = Some(a);
        }
        Err(why) => {
            for k in [
                &mut m.ate_sim3_rmse_m,
                &mut m.sim3_scale,
                &mut m.ate_pct_of_length,
                &mut m.rot_rmse_deg,
                &mut m.rpe_1s_trans_rmse_m,
                &mut m.rpe_1s_rot_rmse_deg,
                &mut m.rpe_1f_rot_rmse_deg,
            ] {
                *k = Err(why.clone());
            }
        }
    }
    m
}

#[cfg(test)]
#[path = "traj_metrics_tests.rs"]
mod tests;
