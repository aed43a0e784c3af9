//! KITTI 06 frames 12/13/14: the two-view initialiser against ground-truth relative poses.

use super::util::{kitti_poses, orb_features};
use crate::geometry::Camera;
use crate::slam::frame::{Frame, ScalePyramid};
use crate::slam::initializer::{initialize, refine, InitConfig};
use crate::slam::matcher::search_for_init;
use nalgebra::Point2;

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti");

fn load(i: usize) -> Option<opencv::core::Mat> {
    // Frame 14 exists only in colour; IMREAD_GRAYSCALE converts it.
    for name in [
        format!("{DIR}/kitti06-{i}.png"),
        format!("{DIR}/kitti06-{i}-color.png"),
    ] {
        if !std::path::Path::new(&name).exists() {
            continue;
        }
        let m = opencv::imgcodecs::imread(&name, opencv::imgcodecs::IMREAD_GRAYSCALE).ok()?;
        if opencv::prelude::MatTraitConst::rows(&m) > 0 {
            return Some(m);
        }
    }
    None
}

fn check_pair(a: usize, b: usize, icfg: &InitConfig) {
    let (Some(ia), Some(ib)) = (load(a), load(b)) else {
        eprintln!("KITTI frames not found under {DIR}; skipping");
        return;
    };
    let cam = Camera::pinhole(1241, 376, 718.856, 718.856, 607.1928, 185.2157);
    let pyr = ScalePyramid::new(1.2, 8);
    let mut fa = Frame::default();
    let mut fb = Frame::default();
    fa.load(0, &orb_features(&ia, 2000), &cam);
    fb.load(1, &orb_features(&ib, 2000), &cam);
    let prev: Vec<Point2<f32>> = fa.keypoints.iter().map(|k| Point2::new(k.x, k.y)).collect();
    let mut m = Vec::new();
    let mut scratch = Vec::new();
    let n = search_for_init(&fa, &fb, &prev, 150.0, &mut m, &mut scratch);
    let pairs: Vec<(u32, u32)> = m
        .iter()
        .enumerate()
        .filter_map(|(i, j)| j.map(|j| (i as u32, j)))
        .collect();
    assert!(n > 200, "only {n} matches");
    let mut res = initialize(&cam, &pyr, &fa, &fb, &pairs, icfg)
        .unwrap()
        .expect("initialisation failed");
    refine(&cam, &pyr, &fa, &fb, &pairs, &mut res);
    let text =
        std::fs::read_to_string(format!("{DIR}/data_videos_kitti06_groundtruth.txt")).unwrap();
    let gt = kitti_poses(&text);
    let t21_gt = gt[b].inverse() * gt[a];
    let rot_err = (res.t21.rotation * t21_gt.rotation.inverse())
        .angle()
        .to_degrees();
    let te = res.t21.translation.vector.normalize();
    let tg = t21_gt.translation.vector.normalize();
    let dir_err = te.dot(&tg).clamp(-1.0, 1.0).acos().to_degrees();
    let npts = res.points.iter().flatten().count();
    eprintln!("KITTI {a}->{b}: {n} matches, model {:?}, R_H {:.2}, parallax {:.2}°, {npts} points, rot err {rot_err:.3}°, dir err {dir_err:.2}°", res.model, res.rh, res.parallax_deg);
    assert!(rot_err < 1.0, "rotation error {rot_err}°");
    // "A few degrees": forward motion constrains the direction least (2–5° measured here).
    assert!(dir_err < 5.0, "translation direction error {dir_err}°");
}

#[test]
fn kitti06_two_view_12_14_matches_ground_truth() {
    check_pair(12, 14, &InitConfig::default());
}

#[test]
fn kitti06_two_view_12_13_matches_ground_truth() {
    check_pair(12, 13, &InitConfig::default());
}

/// The cabin's setting (the other model is checked when the chosen one is rejected) still
/// gives the ground-truth geometry.
#[test]
fn kitti06_two_view_with_model_fallback_matches_ground_truth() {
    let icfg = InitConfig {
        try_other_model: true,
        ..InitConfig::default()
    };
    check_pair(12, 13, &icfg);
    check_pair(12, 14, &icfg);
}

/// The world's setting (LO-RANSAC beside RANSAC for the essential matrix) still gives the
/// ground-truth geometry.
#[test]
fn kitti06_two_view_with_lo_ransac_matches_ground_truth() {
    let icfg = InitConfig {
        lo_ransac: true,
        ..InitConfig::default()
    };
    check_pair(12, 13, &icfg);
    check_pair(12, 14, &icfg);
}
