//! End-to-end tests of `seer_var::eval::evaluate` on a tiny synthetic drive built here with
//! `ReplayWriter`: an ArUco marker (DICT_4X4_50 id 7) fixed in the cabin, rendered by a known
//! pose into a 1408² pinhole frame (supersampled, so corners are unbiased), GT labels, and run
//! folders derived from the ground truth.

use nalgebra::{Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Rect, Scalar, Size, CV_8UC1, CV_8UC3};
use opencv::prelude::*;
use opencv::{aruco, imgproc};
use seer_var::capture::replay::{pose_toml, MarkerSpec, ReplayMeta, ReplayWriter, FORMAT};
use seer_var::eval::{evaluate, EvalOptions};
use seer_var::geometry::{Camera, CameraParams, Pose, Trajectory};
use seer_var::Context;
use serde_json::Value;
use std::path::Path;

const W: u32 = 1408;
const H: u32 = 1408;
const F: f64 = 1000.0;
const FPS: f64 = 30.0;
const N: usize = 40;
const SIDE_M: f64 = 0.2;
/// Supersampling factor of the renderer.
const SS: i32 = 3;

fn camera() -> Camera {
    Camera::pinhole(W, H, F, F, (W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0)
}

/// marker→cabin: 1 m in front of the first camera, facing it (marker z towards the camera).
fn marker_pose() -> Pose {
    Pose::from_parts(
        Translation3::new(0.05, -0.03, 1.0),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.1, 0.05),
    )
}

/// camera→cabin at frame i: a small head motion (translation and rotation).
fn gt_intra(i: usize) -> Pose {
    let a = i as f64 / N as f64 * std::f64::consts::TAU;
    Pose::from_parts(
        Translation3::new(
            0.06 * a.sin(),
            0.03 * (a.cos() - 1.0),
            0.02 * (2.0 * a).sin(),
        ),
        UnitQuaternion::from_euler_angles(0.03 * a.sin(), 0.05 * (a * 0.7).sin(), 0.02 * a.cos()),
    )
}

/// camera→world: the cabin moves 10 m/s forward (+z) in the world.
fn gt_extra(i: usize) -> Pose {
    let t = i as f64 / FPS;
    Pose::from_parts(
        Translation3::new(0.0, 0.0, 10.0 * t),
        UnitQuaternion::identity(),
    ) * gt_intra(i)
}

fn stamp(i: usize) -> f64 {
    1.0 + i as f64 / FPS
}

fn render(cam_to_cabin: &Pose) -> Mat {
    let dict = aruco::get_predefined_dictionary_i32(0).unwrap();
    let mut marker = Mat::default();
    aruco::draw_marker(&dict, 7, 300, &mut marker, 1).unwrap();
    // Quiet zone: the marker in the middle of a white canvas 1.5× its side.
    let n = 450;
    let mut canvas = Mat::new_rows_cols_with_default(n, n, CV_8UC1, Scalar::all(255.0)).unwrap();
    let mut roi = Mat::roi_mut(&mut canvas, Rect::new(75, 75, 300, 300)).unwrap();
    marker.copy_to(&mut roi).unwrap();
    let s = SIDE_M * 1.5;
    let nf = n as f64;
    let a = Matrix3::new(
        s / nf,
        0.0,
        (0.5 / nf - 0.5) * s,
        0.0,
        -s / nf,
        (0.5 - 0.5 / nf) * s,
        0.0,
        0.0,
        1.0,
    );
    let m2c = cam_to_cabin.inverse() * marker_pose();
    let r = m2c.rotation.to_rotation_matrix().into_inner();
    let t = m2c.translation.vector;
    let rt = Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), t]);
    let ss = SS as f64;
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    // A final pixel covers SS×SS supersampled pixels whose centres average at SS·x + (SS−1)/2.
    let k = Matrix3::new(
        F * ss,
        0.0,
        cx * ss + (ss - 1.0) / 2.0,
        0.0,
        F * ss,
        cy * ss + (ss - 1.0) / 2.0,
        0.0,
        0.0,
        1.0,
    );
    let h = k * rt * a;
    let hm = Mat::from_slice_2d(&[
        [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
        [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
        [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
    ])
    .unwrap();
    let mut big =
        Mat::new_rows_cols_with_default(H as i32 * SS, W as i32 * SS, CV_8UC1, Scalar::all(128.0))
            .unwrap();
    let big_size = big.size().unwrap();
    imgproc::warp_perspective(
        &canvas,
        &mut big,
        &hm,
        big_size,
        imgproc::INTER_LINEAR,
        opencv::core::BORDER_TRANSPARENT,
        Scalar::all(0.0),
    )
    .unwrap();
    let mut small = Mat::default();
    imgproc::resize(
        &big,
        &mut small,
        Size::new(W as i32, H as i32),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .unwrap();
    let mut bgr = Mat::default();
    imgproc::cvt_color_def(&small, &mut bgr, imgproc::COLOR_GRAY2BGR).unwrap();
    bgr
}

/// GT labels: top half cabin, bottom half exterior, a dynamic square.
fn labels() -> Mat {
    let mut l =
        Mat::new_rows_cols_with_default(H as i32, W as i32, CV_8UC1, Scalar::all(0.0)).unwrap();
    imgproc::rectangle(
        &mut l,
        Rect::new(0, 0, W as i32, H as i32 / 2),
        Scalar::all(1.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    imgproc::rectangle(
        &mut l,
        Rect::new(100, 900, 200, 200),
        Scalar::all(2.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    l
}

fn traj(f: impl Fn(usize) -> Pose) -> Trajectory {
    let mut t = Trajectory::default();
    for i in 0..N {
        t.push(stamp(i), f(i));
    }
    t
}

fn build_drive(dir: &Path) {
    let meta = ReplayMeta {
        format: FORMAT.into(),
        name: "eval-test".into(),
        fps: FPS,
        width: W,
        height: H,
        camera: camera().params,
        vehicle: None,
    };
    let mut w = ReplayWriter::create(dir, meta).unwrap();
    let lab = labels();
    for i in 0..N {
        let img = render(&gt_intra(i));
        w.write_frame(
            i as u64,
            (stamp(i) * 1e9).round() as i64,
            &img,
            None,
            Some(&lab),
        )
        .unwrap();
    }
    w.write_gt(Context::Intra, &traj(gt_intra)).unwrap();
    w.write_gt(Context::Extra, &traj(gt_extra)).unwrap();
    w.write_markers(&[MarkerSpec {
        id: 7,
        dictionary: "DICT_4X4_50".into(),
        side_m: SIDE_M,
        frame: Context::Intra,
        pose: pose_toml(&marker_pose()),
    }])
    .unwrap();
    w.finish().unwrap();
}

fn write_run(dir: &Path, intra: &Trajectory, extra: &Trajectory) {
    std::fs::create_dir_all(dir.join("labels")).unwrap();
    intra.write_tum(&dir.join("intra.tum")).unwrap();
    extra.write_tum(&dir.join("extra.tum")).unwrap();
    let stats = serde_json::json!({"frames_in": N, "frames_out": N, "stages": {"depth": {"p50_ms": 3.0, "p95_ms": 4.0, "p99_ms": 5.0, "max_ms": 6.0, "budget_ms": 8.0}}});
    std::fs::write(dir.join("stats.json"), stats.to_string()).unwrap();
    let mut lines = String::new();
    for i in 0..N {
        // A dashboard glued to the cabin (its drawn anchor follows the GT projection) and a
        // navigation hint over the centre (a violation).
        let a = Point3::new(-0.3, -0.3, 1.0);
        let c = gt_intra(i).inverse() * a;
        lines.push_str(&format!(
            "{{\"frame\": {i}, \"t_ns\": {}, \"overlays\": [{{\"kind\": \"dashboard\", \"context\": \"intra\", \"bbox\": [10, 10, 200, 100], \"anchor_cam\": [{}, {}, {}], \"anchor_frame\": [-0.3, -0.3, 1.0], \"alpha\": 0.5}}, {{\"kind\": \"navigation_hint\", \"context\": \"extra\", \"bbox\": [600, 600, 800, 700], \"anchor_cam\": null, \"anchor_frame\": null, \"alpha\": 0.6}}]}}\n",
            (stamp(i) * 1e9).round() as i64,
            c.x,
            c.y,
            c.z
        ));
    }
    std::fs::write(dir.join("overlays.jsonl"), lines).unwrap();
    // Predicted labels: the GT, with the left quarter of the cabin called exterior.
    let mut l = labels();
    imgproc::rectangle(
        &mut l,
        Rect::new(0, 0, W as i32 / 4, H as i32 / 2),
        Scalar::all(0.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    for i in 0..N {
        opencv::imgcodecs::imwrite(
            dir.join(format!("labels/{i:06}.png")).to_str().unwrap(),
            &l,
            &opencv::core::Vector::new(),
        )
        .unwrap();
    }
}

fn num(v: &Value, ptr: &str) -> f64 {
    v.pointer(ptr)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{ptr} missing in {v:#}"))
}

fn opts() -> EvalOptions {
    EvalOptions {
        plots: true,
        ..EvalOptions::default()
    }
}

#[test]
fn ground_truth_run_scores_zero_and_rotation_error_grows_as_predicted() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("drive");
    build_drive(&seq);

    // 1. Ground truth as the run output.
    let run = tmp.path().join("run_gt");
    write_run(&run, &traj(gt_intra), &traj(gt_extra));
    let r = evaluate(&seq, &run, &run.join("eval"), &opts()).unwrap();
    for b in ["intra", "extra"] {
        assert!(num(&r, &format!("/{b}/ate_sim3_rmse_m")) < 1e-6, "{b}");
        assert!(num(&r, &format!("/{b}/ate_se3_rmse_m")) < 1e-6);
        assert_eq!(num(&r, &format!("/{b}/coverage")), 1.0);
        assert!(num(&r, &format!("/{b}/rpe_1s_trans_rmse_m")) < 1e-6);
    }
    assert_eq!(
        num(&r, "/markers/0/frames_seen"),
        N as f64,
        "{:#}",
        r["markers"]
    );
    // Every frame sees the marker whole (a white canvas 1.5× its side around it).
    assert_eq!(num(&r, "/markers/0/frames_partly_hidden"), 0.0);
    let e0 = num(&r, "/markers/0/reproj_mean_px_1408");
    eprintln!(
        "GT marker error: {e0} px (1408-wide), std {}",
        num(&r, "/markers/0/reproj_std_px")
    );
    assert!(e0 < 0.05, "marker error with GT poses: {e0} px");
    // Split: cabin IoU 0.75 (a quarter of the cabin called exterior), dynamic pixels ignored.
    assert!((num(&r, "/split/iou_cabin") - 0.75).abs() < 1e-6);
    assert_eq!(num(&r, "/split/frames_scored"), N as f64);
    // Overlays: alpha 0.6 max, one central violation per frame, glued dashboard.
    assert_eq!(num(&r, "/overlays/count"), 2.0 * N as f64);
    assert!((num(&r, "/overlays/alpha_max") - 0.6).abs() < 1e-12);
    assert_eq!(num(&r, "/overlays/central_zone_violations"), N as f64);
    assert_eq!(num(&r, "/overlays/intra_anchor_drift_m_max"), 0.0);
    assert!(num(&r, "/overlays/intra_image_drift_px_max") < 1e-6);
    assert!(
        r["perceptual"]["niqe"].is_null()
            && r["perceptual"]["niqe_why"]
                .as_str()
                .unwrap()
                .contains("rendered")
    );
    assert!(run.join("eval/report.json").is_file() && run.join("eval/report.md").is_file());
    assert!(run.join("eval/trajectories_top.png").is_file());
    assert!(run.join("eval/reprojection_box.png").is_file());
    assert!(run.join("eval/stage_latency.png").is_file());

    // 2. A known rotation error δ about the camera's y axis at every frame but t_0.
    let delta = 0.5f64.to_radians();
    let rd = Pose::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), delta),
    );
    let perturbed = traj(|i| {
        if i == 0 {
            gt_intra(0)
        } else {
            gt_intra(i) * rd
        }
    });
    let run2 = tmp.path().join("run_rot");
    write_run(&run2, &perturbed, &traj(gt_extra));
    // The online poses (what the renderer used) are the ground truth here: they are scored
    // apart, in `online`.
    traj(gt_intra)
        .write_tum(&run2.join("intra.online.tum"))
        .unwrap();
    let r2 = evaluate(&seq, &run2, &run2.join("eval"), &opts()).unwrap();
    assert!(
        r.get("online").is_none(),
        "no online trajectories, no section"
    );
    assert!(num(&r2, "/online/intra/rot_rmse_deg") < 1e-6);
    assert!(num(&r2, "/online/markers_by_branch/intra/reproj_mean_px_1408") < 0.05);
    assert!(
        r2["online"]["extra"]["coverage"].is_null(),
        "{:#}",
        r2["online"]
    );
    // Geometry: corner X_j, seen at t_i, lands at π((T_0)⁻¹ T_i R_δ (T_i)⁻¹ M X_j) instead of
    // π((T_0)⁻¹ M X_j).
    let cam = camera();
    let h = SIDE_M / 2.0;
    let corners = [(-h, h), (h, h), (h, -h), (-h, -h)];
    let mut pred = Vec::new();
    let t0i = gt_intra(0).inverse();
    for i in 1..N {
        let ti = gt_intra(i);
        for (x, y) in corners {
            let xm = marker_pose() * Point3::new(x, y, 0.0);
            let p_ci = ti.inverse() * xm;
            let moved = t0i * ti * rd * p_ci;
            let truth = t0i * xm;
            pred.push(
                (cam.project(&moved.coords).unwrap() - cam.project(&truth.coords).unwrap()).norm(),
            );
        }
    }
    let predicted = pred.iter().sum::<f64>() / pred.len() as f64;
    let measured = num(&r2, "/markers/0/reproj_mean_px");
    eprintln!("rotation 0.5°: predicted {predicted} px, measured {measured} px");
    assert!(predicted > 5.0);
    assert!(
        (measured - predicted).abs() < 0.02 * predicted + 0.05,
        "measured {measured}, predicted {predicted}"
    );
    assert!(num(&r2, "/intra/rot_rmse_deg") > 0.3);
    // The floor (the same metric on the ground-truth poses at the run's frames) is the GT
    // run's error, whatever the run's poses: it measures the detector and the marker PnP.
    for r_ in [&r, &r2] {
        for ptr in [
            "/markers/0/reproj_mean_px_1408_gt_poses",
            "/markers_by_branch/intra/reproj_mean_px_1408_gt_poses",
        ] {
            let floor = num(r_, ptr);
            assert!((floor - e0).abs() < 1e-9, "{ptr}: {floor} vs {e0}");
        }
    }
    assert!(num(&r2, "/markers_by_branch/intra/reproj_mean_px_1408") > 100.0 * e0.max(1e-3));
    // A branch without a scored marker has no floor either, and says why.
    assert!(r2["markers_by_branch"]["extra"]["reproj_mean_px_1408_gt_poses"].is_null());
    assert!(r2["markers_by_branch"]["extra"]["reproj_mean_px_1408_gt_poses_why"].is_string());

    // 3. The CLI path: one report, then the two runs side by side.
    let args = |run: Option<std::path::PathBuf>, compare: Option<Vec<std::path::PathBuf>>| {
        seer_var::eval::EvalArgs {
            seq: seq.clone(),
            run,
            out: None,
            compare,
            t_max_diff: 0.01,
            central_zone: Some(vec![0.3, 0.3, 0.7, 0.7]),
            models: None,
            ort_dylib: None,
            rendered: None,
            no_plots: true,
        }
    };
    seer_var::eval::run_cli(&args(Some(run.clone()), None)).unwrap();
    seer_var::eval::run_cli(&args(None, Some(vec![run.clone(), run2.clone()]))).unwrap();
    let mut bad = args(Some(run.clone()), None);
    bad.central_zone = Some(vec![0.7, 0.3, 0.3, 0.7]);
    assert!(seer_var::eval::run_cli(&bad).is_err());
}

#[test]
fn missing_and_malformed_inputs_are_reported() {
    let tmp = tempfile::tempdir().unwrap();
    // No drive at all.
    let r = evaluate(
        &tmp.path().join("nope"),
        &tmp.path().join("run"),
        &tmp.path().join("o1"),
        &opts(),
    )
    .unwrap();
    assert!(r["seq_why"].as_str().unwrap().contains("nope"));
    assert!(
        r["intra"]["ate_sim3_rmse_m"].is_null() && r["intra"]["ate_sim3_rmse_m_why"].is_string()
    );
    assert!(r["stats"].is_null() && r["stats_why"].is_string());

    // A tiny drive without ground truth or markers, and an empty run folder.
    let seq = tmp.path().join("drive");
    let meta = ReplayMeta {
        format: FORMAT.into(),
        name: "x".into(),
        fps: FPS,
        width: 64,
        height: 48,
        camera: CameraParams::Pinhole {
            fx: 50.0,
            fy: 50.0,
            cx: 32.0,
            cy: 24.0,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
        vehicle: None,
    };
    let mut w = ReplayWriter::create(&seq, meta).unwrap();
    let img = Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all(90.0)).unwrap();
    for i in 0..3 {
        w.write_frame(i, (stamp(i as usize) * 1e9) as i64, &img, None, None)
            .unwrap();
    }
    w.finish().unwrap();
    let run = tmp.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let r = evaluate(&seq, &run, &tmp.path().join("o2"), &opts()).unwrap();
    for key in ["coverage", "ate_sim3_rmse_m", "rpe_1s_rot_rmse_deg"] {
        assert!(r["intra"][key].is_null());
        assert!(
            r["intra"][format!("{key}_why")]
                .as_str()
                .unwrap()
                .contains("intra.tum"),
            "{:#}",
            r["intra"]
        );
    }
    assert!(r["markers_why"].as_str().unwrap().contains("markers.toml"));
    assert!(r["split"]["iou_cabin_why"]
        .as_str()
        .unwrap()
        .contains("labels"));
    assert!(r["overlays"]["count_why"]
        .as_str()
        .unwrap()
        .contains("overlays.jsonl"));
    assert!(r["plots"]["trajectories_top"].is_null());

    // Malformed files: a bad TUM row, bad JSON, a bad overlay line.
    std::fs::write(run.join("intra.tum"), "1.0 0 0 0 0 0 0 1\nnot a row\n").unwrap();
    std::fs::write(run.join("stats.json"), "{oops").unwrap();
    std::fs::write(run.join("overlays.jsonl"), "{\"frame\": 0}\ngarbage\n").unwrap();
    let r = evaluate(&seq, &run, &tmp.path().join("o3"), &opts()).unwrap();
    assert!(r["intra"]["ate_sim3_rmse_m_why"]
        .as_str()
        .unwrap()
        .contains("intra.tum"));
    assert!(r["stats_why"].as_str().unwrap().contains("stats.json"));
    assert_eq!(num(&r, "/overlays/malformed_lines"), 2.0);
    // A run with poses but no GT: coverage is measured, ATE says why not.
    let mut t = Trajectory::default();
    t.push(stamp(0), Pose::identity());
    t.write_tum(&run.join("extra.tum")).unwrap();
    let r = evaluate(&seq, &run, &tmp.path().join("o4"), &opts()).unwrap();
    assert!((num(&r, "/extra/coverage") - 1.0 / 3.0).abs() < 1e-12);
    assert!(r["extra"]["ate_sim3_rmse_m_why"]
        .as_str()
        .unwrap()
        .contains("gt/extra.tum"));
}
