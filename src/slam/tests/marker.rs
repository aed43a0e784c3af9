//! `metric_scale = "aruco"` on a cabin-like synthetic sequence: points 0.6–1.6 m in front of a
//! head-like camera (features from the point cloud, as in `synthetic`), and grey images in
//! which the dashboard marker (DICT_4X4_50 id 7, 9 cm) is drawn through its true homography,
//! so detection, PnP and the scale fit run on real pixels.

use super::synthetic::{render, scene_with, Rng, Scene};
use crate::context_kind::Context;
use crate::features::Features;
use crate::geometry::Camera;
use crate::slam::marker_scale::MarkerScale;
use crate::slam::{BranchConfig, MetricScale, SlamBranch, TrackOutput, Tracker, TrackingState};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Scalar, Size, CV_8UC1};
use opencv::prelude::*;

/// Marker edge (m).
const SIDE_M: f64 = 0.09;
/// Marker id.
const ID: i32 = 7;
/// Pixels per marker cell in the texture.
const CELL_PX: i32 = 12;
/// Frames of the sequence.
const N: usize = 150;

fn camera() -> Camera {
    Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5)
}

/// Cabin points: a box 0.6–1.6 m ahead.
fn cabin(n: usize, seed: u64) -> Scene {
    scene_with(n, seed, |r| {
        Vector3::new(r.range(-0.9, 0.9), r.range(-0.6, 0.6), r.range(0.6, 1.6))
    })
}

/// Head-like camera→cabin pose at frame `k`: centimetres of sway, glances of a few degrees.
fn head(k: usize) -> Isometry3<f64> {
    let t = k as f64 / 30.0;
    let pos = Vector3::new(
        0.03 * (1.1 * t).sin(),
        0.02 * (1.7 * t).sin(),
        0.015 * (0.8 * t).sin(),
    );
    let rot = UnitQuaternion::from_euler_angles(
        0.05 * (0.9 * t).sin(),
        0.10 * (0.6 * t).sin(),
        0.02 * (1.3 * t).sin(),
    );
    Isometry3::from_parts(Translation3::from(pos), rot)
}

/// Marker→cabin pose: centre 0.7 m ahead, facing the camera (x right, y up, z towards it).
fn marker_in_cabin(centre: Vector3<f64>) -> Isometry3<f64> {
    let r = nalgebra::Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
    ));
    Isometry3::from_parts(
        Translation3::from(centre),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The marker texture with one white cell of quiet zone around it.
fn texture() -> Mat {
    let dict = opencv::aruco::get_predefined_dictionary_i32(opencv::aruco::DICT_4X4_50).unwrap();
    let mut m = Mat::default();
    opencv::aruco::draw_marker(&dict, ID, 6 * CELL_PX, &mut m, 1).unwrap();
    let mut padded = Mat::default();
    opencv::core::copy_make_border(
        &m,
        &mut padded,
        CELL_PX,
        CELL_PX,
        CELL_PX,
        CELL_PX,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(255.0),
    )
    .unwrap();
    padded
}

/// Draws the marker (pose `tcm`, marker→camera) into a grey image of `cam` (pinhole).
fn draw(cam: &Camera, tex: &Mat, tcm: &Isometry3<f64>, out: &mut Mat) {
    *out = Mat::new_rows_cols_with_default(
        cam.height as i32,
        cam.width as i32,
        CV_8UC1,
        Scalar::all(120.0),
    )
    .unwrap();
    let (fx, fy) = cam.params.focal().unwrap();
    let (cx, cy) = cam.params.principal_point();
    let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
    let r = tcm.rotation.to_rotation_matrix();
    let t = tcm.translation.vector;
    let mut rt = Matrix3::zeros();
    rt.set_column(0, &r.matrix().column(0));
    rt.set_column(1, &r.matrix().column(1));
    rt.set_column(2, &t);
    let size = tex.cols() as f64;
    let ppm = (6 * CELL_PX) as f64 / SIDE_M;
    let a = Matrix3::new(
        1.0 / ppm,
        0.0,
        -size / 2.0 / ppm,
        0.0,
        -1.0 / ppm,
        size / 2.0 / ppm,
        0.0,
        0.0,
        1.0,
    );
    let h = k * rt * a;
    let mut hm =
        Mat::new_rows_cols_with_default(3, 3, opencv::core::CV_64F, Scalar::all(0.0)).unwrap();
    for i in 0..3 {
        for j in 0..3 {
            *hm.at_2d_mut::<f64>(i, j).unwrap() = h[(i as usize, j as usize)];
        }
    }
    opencv::imgproc::warp_perspective(
        tex,
        out,
        &hm,
        Size::new(cam.width as i32, cam.height as i32),
        opencv::imgproc::INTER_LINEAR,
        opencv::core::BORDER_TRANSPARENT,
        Scalar::all(0.0),
    )
    .unwrap();
}

/// Per frame: the estimated pose (None when not tracked) and the ground truth.
type PosesVsTruth = Vec<(Option<Isometry3<f64>>, Isometry3<f64>)>;

/// Runs a branch on the sequence; `marker` places the marker (None: images without it).
/// Returns (per-frame pose or None, ground truth) and the branch.
fn run(cfg: BranchConfig, marker: Option<Vector3<f64>>) -> (PosesVsTruth, SlamBranch) {
    let cam = camera();
    let sc = cabin(1500, 3);
    let mut rng = Rng::new(11);
    let tex = texture();
    let mut b = SlamBranch::new("intra", Context::Intra, cam.clone(), cfg).unwrap();
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    let mut gray = Mat::default();
    let mut poses = Vec::new();
    for k in 0..N {
        let twc = head(k);
        render(&sc, &cam, &twc, &mut rng, &mut f);
        match marker {
            Some(c) => draw(&cam, &tex, &(twc.inverse() * marker_in_cabin(c)), &mut gray),
            None => {
                gray =
                    Mat::new_rows_cols_with_default(480, 640, CV_8UC1, Scalar::all(120.0)).unwrap()
            }
        }
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        let pose = (out.state == TrackingState::Ok)
            .then_some(out.pose)
            .flatten();
        poses.push((pose, twc));
    }
    (poses, b)
}

/// The cabin's defaults without patch alignment: these branches track projected points,
/// not the image's corners (the image holds only the marker), so aligning their matches on
/// image patches would make the poses depend on whether the marker is drawn.
fn cabin_config() -> BranchConfig {
    BranchConfig {
        patch_refinement: false,
        ..BranchConfig::for_context(Context::Intra)
    }
}

fn aruco_config() -> BranchConfig {
    BranchConfig {
        metric_scale: MetricScale::Aruco,
        aruco_id: Some(ID),
        aruco_side_m: SIDE_M,
        ..cabin_config()
    }
}

/// Estimated over true path length between frames `step` apart, over frames `from..`.
fn scale_ratio(
    poses: &[(Option<Isometry3<f64>>, Isometry3<f64>)],
    from: usize,
    step: usize,
) -> f64 {
    let (mut e, mut g) = (0.0, 0.0);
    for k in from..poses.len().saturating_sub(step) {
        if let ((Some(a), ga), (Some(b), gb)) = (poses[k], poses[k + step]) {
            e += (b.translation.vector - a.translation.vector).norm();
            g += (gb.translation.vector - ga.translation.vector).norm();
        }
    }
    e / g.max(1e-12)
}

/// Umeyama scale (truth metres per estimate unit) over the tracked frames.
fn sim3_scale(poses: &[(Option<Isometry3<f64>>, Isometry3<f64>)]) -> f64 {
    let (e, g): (Vec<_>, Vec<_>) = poses
        .iter()
        .filter_map(|(p, g)| p.map(|p| (p.translation.vector, g.translation.vector)))
        .unzip();
    super::util::umeyama(&e, &g).0
}

#[test]
fn aruco_marker_makes_the_cabin_map_metric() {
    let centre = Vector3::new(0.05, 0.12, 0.7);
    let (poses, b) = run(aruco_config(), Some(centre));
    assert!(b.is_metric(), "stats {:?}", b.stats());
    assert_eq!(b.stats().metric_rescales, 1);
    let fit = b.marker_scale_fit().unwrap();
    // The frame after which the map is metric: the scale jumps there.
    let (off, _) = run(cabin_config(), Some(centre));
    let first_diff = poses
        .iter()
        .zip(&off)
        .position(|(a, b)| a.0 != b.0)
        .expect("the rescale changes the poses");
    let r = scale_ratio(&poses, first_diff, 10);
    eprintln!(
        "fit {fit:?}, metric from frame {first_diff}, estimate / truth = {r:.4}, sim3 after {:.4}, off: sim3 {:.4} before {:.4} after {:.4}, ratio {:.4} {:.4}",
        sim3_scale(&poses[first_diff..]),
        sim3_scale(&off),
        sim3_scale(&off[..first_diff]),
        sim3_scale(&off[first_diff..]),
        scale_ratio(&off, 0, 10),
        scale_ratio(&off[first_diff..], 0, 10),
    );
    assert!((r - 1.0).abs() < 0.03, "scale ratio {r}");
    let s = sim3_scale(&poses[first_diff..]);
    assert!((s - 1.0).abs() < 0.03, "Sim(3) scale after the rescale {s}");
    // Before it, the unit was the median depth (≈ 0.6–1.6 m scene): far from metric.
    let r0 = scale_ratio(&off, 0, 10);
    assert!((r0 - 1.0).abs() > 0.05, "unscaled ratio {r0}");
    assert!(first_diff < N - 30, "metric only at frame {first_diff}");
}

#[test]
fn aruco_option_off_or_without_marker_changes_nothing() {
    let centre = Vector3::new(0.05, 0.12, 0.7);
    let (off, b_off) = run(cabin_config(), Some(centre));
    assert!(!b_off.is_metric());
    // Option on, but no marker in any image: the same poses, never metric.
    let (blind, b) = run(aruco_config(), None);
    assert!(!b.is_metric());
    assert_eq!(b.stats().metric_rescales, 0);
    assert_eq!(off, blind);
    // Marker fields set but the option off: the same poses.
    let cfg = BranchConfig {
        aruco_id: Some(ID),
        aruco_side_m: SIDE_M,
        ..cabin_config()
    };
    let (same, _) = run(cfg, Some(centre));
    assert_eq!(off, same);
    assert!(off.iter().filter(|p| p.0.is_some()).count() > N / 2);
}

#[test]
fn marker_measurement_handles_partial_and_missing_markers() {
    let cam = camera();
    let tex = texture();
    let mut ms = MarkerScale::new("DICT_4X4_50", Some(ID), SIDE_M).unwrap();
    let mut gray = Mat::default();
    // Fully visible: the PnP centre matches the truth.
    let c = Vector3::new(0.05, 0.12, 0.7);
    let tcm = marker_in_cabin(c);
    draw(&cam, &tex, &tcm, &mut gray);
    let (m, _) = ms.measure(&gray, &cam).unwrap().expect("marker found");
    assert!((m - c).norm() < 0.005, "{m:?} vs {c:?}");
    // Partly outside the image (centre at the right border): no measurement, no panic.
    let edge = Vector3::new(0.7 * 319.5 / 500.0, 0.0, 0.7);
    draw(&cam, &tex, &marker_in_cabin(edge), &mut gray);
    assert_eq!(ms.measure(&gray, &cam).unwrap(), None);
    // Another id only: nothing.
    let mut other = MarkerScale::new("DICT_4X4_50", Some(ID + 1), SIDE_M).unwrap();
    draw(&cam, &tex, &tcm, &mut gray);
    assert_eq!(other.measure(&gray, &cam).unwrap(), None);
}
