//! End-to-end tests of the ONNX backends on the test models of `scripts/make_test_models.py`
//! (graphs with the real exports' names, ranks and dtypes whose outputs are known functions of
//! their inputs), run through ONNX Runtime from the `.venv` wheel.
//!
//! The models are built into `models/test/` with `.venv/bin/python` when missing or older than
//! the script. Without the Python packages `onnx` + `numpy`, or without the `onnxruntime` wheel,
//! every test prints why and returns early.

use opencv::core::{Mat, Rect, Scalar, CV_8UC1, CV_8UC3};
use opencv::prelude::*;
use seer_var::capture::Frame;
use seer_var::models::cli::{check_models, run_cli, CheckArgs, CheckStatus, ModelsArgs, ModelsCmd};
use seer_var::models::config::{file_names, ModelsConfig, Provider};
use seer_var::models::gdino::{DetectionSet, GroundingDino};
use seer_var::models::preprocess::imagenet_value;
use seer_var::models::sam2::{MaskTracker, Sam2};
use seer_var::models::session::{find_library, Model};
use seer_var::models::spec;
use seer_var::models::superpoint::{LightGlue, SpFeatures, SuperPoint};
use seer_var::models::{DepthAnythingV2, Detection};
use seer_var::perception::depth::{DepthEstimator, DepthKind};
use seer_var::perception::keyframes::{KeyframeOptions, KeyframePolicy};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Counts this binary's Rust heap allocations per thread (ONNX Runtime's and OpenCV's C++
/// buffers do not go through it), for the allocation figures of the Alg. 1 ONNX path.
struct CountingAlloc;

thread_local! {
    static THREAD_ALLOCS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a thread-local without allocation.
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        let _ = THREAD_ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, n: usize) -> *mut u8 {
        let _ = THREAD_ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.realloc(p, l, n) }
    }
}

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn thread_allocs() -> u64 {
    THREAD_ALLOCS.with(|c| c.get())
}

/// The test-model folder, or why the tests cannot run.
fn models_dir() -> Result<PathBuf, String> {
    static DIR: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(ROOT).join("models/test");
        let script = Path::new(ROOT).join("scripts/make_test_models.py");
        let stamp = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
        let marker = dir.join("wrong_shape").join(file_names::DEPTH);
        let fresh = match (stamp(&marker), stamp(&script)) {
            (Some(m), Some(s)) => m >= s,
            _ => false,
        };
        if !fresh {
            let py = Path::new(ROOT).join(".venv/bin/python");
            if !py.is_file() {
                return Err(format!("{} missing: run scripts/setup (needs Python packages onnx, numpy)", py.display()));
            }
            let out = Command::new(&py).arg(&script).arg(&dir).output().map_err(|e| format!("{}: {e}", py.display()))?;
            if !out.status.success() {
                return Err(format!(
                    "make_test_models.py failed (Python package `onnx` or `numpy` missing? pip install onnx numpy): {}",
                    String::from_utf8_lossy(&out.stderr).trim()
                ));
            }
        }
        find_library(&ModelsConfig::default())
            .map_err(|e| format!("ONNX Runtime missing (Python package `onnxruntime` in .venv): {e:#}"))?;
        Ok(dir)
    })
    .clone()
}

macro_rules! dir_or_skip {
    () => {
        match models_dir() {
            Ok(d) => d,
            Err(why) => {
                eprintln!("SKIPPED: {why}");
                return;
            }
        }
    };
}

fn frame(image: Mat) -> Frame {
    Frame {
        index: 0,
        t_ns: 0,
        image,
    }
}

fn bgr(rows: i32, cols: i32, v: f64) -> Mat {
    Mat::new_rows_cols_with_default(rows, cols, CV_8UC3, Scalar::all(v)).unwrap()
}

fn mean_norm(v: u8) -> f32 {
    (0..3).map(|c| imagenet_value(v, c)).sum::<f32>() / 3.0
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[test]
fn depth_anything_v2_end_to_end() {
    let dir = dir_or_skip!();
    let cfg = ModelsConfig {
        depth: Some(file_names::DEPTH.into()),
        ..ModelsConfig::conventional(&dir)
    };
    let mut d = DepthAnythingV2::new(&cfg).unwrap();
    // 64 × 48 frame: left half black, right half white.
    let mut img = bgr(48, 64, 0.0);
    Mat::roi_mut(&mut img, Rect::new(32, 0, 32, 48))
        .unwrap()
        .set_to_def(&Scalar::all(255.0))
        .unwrap();
    assert_eq!(d.input_size_for(48, 64), (518, 686));
    let map = d.estimate(&frame(img)).unwrap().expect("a depth map");
    assert_eq!(map.kind, DepthKind::RelativeInverse);
    assert_eq!(
        (map.values.rows(), map.values.cols(), map.values.typ()),
        (48, 64, opencv::core::CV_32FC1)
    );
    // depth = channel mean of the normalised input, resized back to the frame.
    let left = *map.values.at_2d::<f32>(24, 8).unwrap();
    let right = *map.values.at_2d::<f32>(24, 56).unwrap();
    assert!(
        (left - mean_norm(0)).abs() < 1e-4,
        "{left} vs {}",
        mean_norm(0)
    );
    assert!(
        (right - mean_norm(255)).abs() < 1e-4,
        "{right} vs {}",
        mean_norm(255)
    );
}

fn close(a: &[f32; 4], b: [f32; 4]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3)
}

#[test]
fn grounding_dino_end_to_end_with_ticket_pass() {
    let dir = dir_or_skip!();
    let mut det = GroundingDino::new(&ModelsConfig::conventional(&dir)).unwrap();
    // The test vocabulary: [CLS]=2, [SEP]=3, "."=5, steering=8, wheel=9, person=10, car=11,
    // bicycle=12, motor=13, ##bike=14.
    assert_eq!(
        det.dynamic_text().ids,
        vec![2, 8, 9, 5, 10, 5, 11, 5, 12, 5, 13, 14, 5, 3]
    );
    let set: DetectionSet = det.detect(&frame(bgr(100, 200, 128.0))).unwrap();
    let got: Vec<(&str, f32)> = set
        .dynamic
        .iter()
        .map(|d| (d.phrase.as_str(), d.score))
        .collect();
    let want = [
        ("steering wheel", sigmoid(3.0)),
        ("person", sigmoid(1.0)),
        ("motorbike", sigmoid(0.5)),
        ("bicycle", sigmoid(1.0)),
    ];
    assert_eq!(got.len(), want.len(), "{:?}", set.dynamic);
    for ((p, s), (wp, ws)) in got.iter().zip(want) {
        assert_eq!(*p, wp);
        assert!((s - ws).abs() < 1e-5);
    }
    // Boxes: cxcywh × (200, 100) → pixels.
    assert!(
        close(&set.dynamic[0].bbox, [60.0, 70.0, 140.0, 90.0]),
        "{:?}",
        set.dynamic[0]
    );
    assert!(
        close(&set.dynamic[1].bbox, [30.0, 20.0, 70.0, 80.0]),
        "{:?}",
        set.dynamic[1]
    );
    // The "car" on the ticket's box was removed; the 0.31 ticket (below 0.35) removed nothing.
    assert_eq!(set.tickets.len(), 1, "{:?}", set.tickets);
    assert_eq!(set.tickets[0].phrase, "ticket");
    assert!(close(&set.tickets[0].bbox, [150.0, 15.0, 170.0, 25.0]));
}

#[test]
fn sam2_box_prompt_tracking_and_loss() {
    let dir = dir_or_skip!();
    let mut sam = Sam2::new(&ModelsConfig::conventional(&dir)).unwrap();
    let person = Detection {
        bbox: [100.0, 100.0, 300.0, 200.0],
        phrase: "person".into(),
        score: 0.9,
    };
    let mut tracker = MaskTracker::default();
    let white = frame(bgr(480, 640, 255.0));
    tracker.start(&mut sam, &white, &[person]).unwrap();
    let t = &tracker.tracks[0];
    assert_eq!(t.mask.area, 200 * 100);
    assert_eq!(t.mask.bbox, [100.0, 100.0, 300.0, 200.0]);
    assert!((t.mask.iou - sigmoid(4.0 * mean_norm(255))).abs() < 1e-4);
    assert!(!t.lost);
    assert_eq!(*t.mask.mask.at_2d::<u8>(150, 200).unwrap(), 255);
    assert_eq!(*t.mask.mask.at_2d::<u8>(99, 200).unwrap(), 0);
    // s_tra: prompted with the previous mask's box, the mask holds.
    assert!(!tracker.track(&mut sam, &white).unwrap());
    assert_eq!(tracker.tracks[0].mask.area, 20_000);
    let mut b = Mat::default();
    tracker.union(480, 640, &mut b).unwrap();
    assert_eq!(opencv::core::count_non_zero(&b).unwrap(), 20_000);
    // A black frame: the predicted IoU collapses (sigmoid(4 · −1.99)) → lost → re-detect.
    assert!(tracker.track(&mut sam, &frame(bgr(480, 640, 0.0))).unwrap());
    assert!(tracker.tracks[0].lost);
    tracker.union(480, 640, &mut b).unwrap();
    assert_eq!(opencv::core::count_non_zero(&b).unwrap(), 0);
}

fn dots(points: &[(i32, i32, f64)]) -> Mat {
    let mut m = Mat::new_rows_cols_with_default(48, 64, CV_8UC1, Scalar::all(0.0)).unwrap();
    for &(x, y, v) in points {
        *m.at_2d_mut::<u8>(y, x).unwrap() = v as u8;
    }
    m
}

#[test]
fn superpoint_masked_extraction_and_lightglue_matches() {
    let dir = dir_or_skip!();
    let cfg = ModelsConfig::conventional(&dir);
    let mut sp = SuperPoint::new(&cfg).unwrap();
    let mut lg = LightGlue::new(&cfg).unwrap();
    let a_img = dots(&[
        (10, 10, 250.0),
        (40, 20, 200.0),
        (30, 40, 150.0),
        (55, 5, 100.0),
    ]);
    let mut a = SpFeatures::default();
    sp.extract(&a_img, &Mat::default(), 100, &mut a).unwrap();
    let xy: Vec<(f32, f32)> = a.keypoints.iter().map(|k| (k.x, k.y)).collect();
    assert_eq!(
        xy,
        vec![(10.0, 10.0), (40.0, 20.0), (30.0, 40.0), (55.0, 5.0)]
    );
    assert!((a.descriptors[1][255] - 200.0 / 255.0 / 16.0).abs() < 1e-6);
    // Eq. 1: mask out the left third; budget 2 keeps the two best inside.
    let mut mask = Mat::new_rows_cols_with_default(48, 64, CV_8UC1, Scalar::all(255.0)).unwrap();
    Mat::roi_mut(&mut mask, Rect::new(0, 0, 20, 48))
        .unwrap()
        .set_to_def(&Scalar::all(0.0))
        .unwrap();
    let mut masked = SpFeatures::default();
    sp.extract(&a_img, &mask, 2, &mut masked).unwrap();
    let xy: Vec<(f32, f32)> = masked.keypoints.iter().map(|k| (k.x, k.y)).collect();
    assert_eq!(xy, vec![(40.0, 20.0), (30.0, 40.0)]);
    // The second view: shifted 2 px right, without the (10, 10) dot.
    let mut b = SpFeatures::default();
    sp.extract(
        &dots(&[(42, 20, 200.0), (32, 40, 150.0), (57, 5, 100.0)]),
        &Mat::default(),
        100,
        &mut b,
    )
    .unwrap();
    let mut m = Vec::new();
    lg.match_features(&a, &b, &mut m).unwrap();
    let pairs: Vec<(usize, usize)> = m.iter().map(|x| (x.i0, x.i1)).collect();
    assert_eq!(pairs, vec![(1, 0), (2, 1), (3, 2)]);
    let d = 2.0f32 / 32.0; // 2 px in LightGlue's normalisation (scale = 64 / 2)
    assert!(m
        .iter()
        .all(|x| (x.score - (-10.0 * d * d).exp()).abs() < 1e-5));
}

#[test]
fn models_check_accepts_test_models_and_rejects_wrong_ones_naming_them() {
    let dir = dir_or_skip!();
    let reports = check_models(&ModelsConfig::conventional(&dir), 1);
    assert_eq!(reports.len(), 7);
    for r in &reports {
        assert!(
            matches!(r.status, CheckStatus::Ok(_)),
            "{}: {:?}",
            r.path.display(),
            r.status
        );
    }
    for (sub, needle) in [
        ("wrong_name", "input `image`"),
        ("wrong_shape", "dimension 1 is 1"),
    ] {
        let cfg = ModelsConfig {
            depth: Some(file_names::DEPTH.into()),
            ..ModelsConfig {
                dir: dir.join(sub),
                ..Default::default()
            }
        };
        let r = check_models(&cfg, 1);
        let CheckStatus::Failed(msg) = &r[0].status else {
            panic!("{sub}: accepted: {:?}", r[0].status)
        };
        assert!(
            msg.contains(needle) && msg.contains(&format!("{sub}/{}", file_names::DEPTH)),
            "{msg}"
        );
        // The same model fails the backend at start-up with the same message.
        let e = DepthAnythingV2::new(&cfg)
            .err()
            .expect("rejected")
            .to_string();
        assert!(e.contains(needle), "{e}");
    }
}

#[test]
fn models_check_cli_exit_status() {
    let dir = dir_or_skip!();
    let args = |d: PathBuf| ModelsArgs {
        cmd: ModelsCmd::Check(CheckArgs {
            dir: d,
            config: None,
            ort_library: None,
            runs: 1,
        }),
    };
    run_cli(&args(dir.clone())).unwrap();
    let e = run_cli(&args(dir.join("wrong_name")))
        .unwrap_err()
        .to_string();
    assert!(e.contains("do not match"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    let e = run_cli(&args(empty.path().into())).unwrap_err().to_string();
    assert!(e.contains("no model found"), "{e}");
}

#[test]
fn missing_model_or_library_fails_at_start_up_naming_it() {
    let dir = dir_or_skip!();
    let cfg = ModelsConfig {
        depth: Some("nope.onnx".into()),
        ..ModelsConfig {
            dir: dir.clone(),
            ..Default::default()
        }
    };
    let e = DepthAnythingV2::new(&cfg)
        .err()
        .expect("missing")
        .to_string();
    assert!(
        e.contains("nope.onnx") && e.contains("Depth-Anything-ONNX"),
        "{e}"
    );
    let vocab = ModelsConfig {
        detector_vocab: "missing_vocab.txt".into(),
        ..ModelsConfig::conventional(&dir)
    };
    let e = GroundingDino::new(&vocab)
        .err()
        .expect("missing vocab")
        .to_string();
    assert!(e.contains("missing_vocab.txt"), "{e}");
    let lib = ModelsConfig {
        ort_library: Some("/nonexistent/libonnxruntime.so".into()),
        ..Default::default()
    };
    let e = find_library(&lib).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/libonnxruntime.so"), "{e}");
}

#[test]
fn gpu_provider_on_a_cpu_build_is_an_error_not_a_panic() {
    let dir = dir_or_skip!();
    for p in [Provider::Cuda, Provider::Tensorrt] {
        let cfg = ModelsConfig {
            providers: vec![p, Provider::Cpu],
            ..ModelsConfig::conventional(&dir)
        };
        match Model::open(&cfg, file_names::DEPTH, &spec::DEPTH) {
            Err(e) => {
                let e = format!("{e:#}");
                assert!(
                    e.contains("execution provider") && e.contains(file_names::DEPTH),
                    "{e}"
                );
                eprintln!("{p:?} refused as expected: {e}");
            }
            // An ONNX Runtime with GPU support and a GPU: the session opens.
            Ok(_) => eprintln!("{p:?} available here"),
        }
        // The documented fallback: the provider is skipped and the model runs on the CPU.
        let fallback = ModelsConfig {
            providers: vec![p, Provider::Cpu],
            provider_fallback: true,
            ..ModelsConfig::conventional(&dir)
        };
        let mut d = DepthAnythingV2::new(&fallback).unwrap();
        let map = d
            .estimate(&frame(bgr(48, 64, 255.0)))
            .unwrap()
            .expect("a map");
        assert!((*map.values.at_2d::<f32>(10, 10).unwrap() - mean_norm(255)).abs() < 1e-4);
    }
}

#[test]
fn runtime_with_dynamic_onnx_and_no_models_fails_at_start_up_naming_the_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    alg1_drive(&drive, 200.0, 200.0);
    let toml = format!(
        "[input]\nsource = \"replay:{}\"\n[output]\ndir = \"{}\"\nsinks = [\"null\"]\n[stages]\ndynamic = \"onnx\"\n",
        drive.display(),
        tmp.path().join("run").display()
    );
    let cfg = seer_var::config::Config::parse(&toml, "no-models config").unwrap();
    let e = match seer_var::runtime::app::run(&cfg, None, false, Arc::new(AtomicBool::new(false))) {
        Ok(_) => panic!("dynamic = \"onnx\" without [models] was accepted"),
        Err(e) => format!("{e:#}"),
    };
    assert!(
        e.contains("[stages] dynamic = \"onnx\"")
            && e.contains("detector, segment_encoder, segment_decoder"),
        "{e}"
    );
    assert!(!tmp.path().join("run/stats.json").exists());
}

/// Not an assertion on time: prints per-backend CPU latency on the test models (report figure).
#[test]
fn backend_latency_on_test_models() {
    let dir = dir_or_skip!();
    let cfg = ModelsConfig::conventional(&dir);
    let time = |name: &str, mut f: Box<dyn FnMut()>| {
        f();
        let mut v: Vec<f64> = (0..5)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        v.sort_by(f64::total_cmp);
        eprintln!(
            "latency {name}: median {:.2} ms (5 runs, CPU, test model)",
            v[2]
        );
    };
    let img = frame(bgr(480, 640, 128.0));
    let mut d = DepthAnythingV2::new(&cfg).unwrap();
    time(
        "depth 640x480 (518x686 input)",
        Box::new(move || drop(d.estimate(&img).unwrap())),
    );
    let img = frame(bgr(480, 640, 128.0));
    let mut g = GroundingDino::new(&cfg).unwrap();
    time(
        "detector 640x480 (800x1066 input, 2 passes)",
        Box::new(move || drop(g.detect(&img).unwrap())),
    );
    let img = frame(bgr(480, 640, 255.0));
    let mut s = Sam2::new(&cfg).unwrap();
    let mut t = MaskTracker::default();
    let det = [Detection {
        bbox: [100.0, 100.0, 300.0, 200.0],
        phrase: "car".into(),
        score: 1.0,
    }];
    time(
        "sam2 encode + 1 box 640x480",
        Box::new(move || t.start(&mut s, &img, &det).unwrap()),
    );
    // Alg. 1 on the ONNX path, 640 × 480, 4 objects: one policy step on a keyframe (s_tra +
    // d_det + s_seg, the encoder run once) and between keyframes (s_tra only). The frame
    // number changes each call so SAM2 re-encodes as on a real drive.
    for (k, what) in [
        (1, "keyframe: track + detect + segment"),
        (1000, "tracked frame"),
    ] {
        let mut b = seer_var::models::dynamic_backends(&cfg).unwrap();
        let mut policy = KeyframePolicy::new(KeyframeOptions {
            interval_k: k,
            ..KeyframeOptions::default()
        })
        .unwrap();
        let mut f = frame(bgr(480, 640, 200.0));
        let mut dynamic = Mat::default();
        time(
            &format!("alg1 onnx step 640x480, 4 objects, {what}"),
            Box::new(move || {
                f.index += 1;
                let r = policy
                    .step(
                        &f,
                        &mut *b.detector,
                        &mut *b.segmenter,
                        &mut *b.tracker,
                        &mut dynamic,
                    )
                    .unwrap();
                assert_eq!(r.objects, 4);
            }),
        );
    }
    let gray = Mat::new_rows_cols_with_default(480, 640, CV_8UC1, Scalar::all(7.0)).unwrap();
    let mut sp = SuperPoint::new(&cfg).unwrap();
    let mut lg = LightGlue::new(&cfg).unwrap();
    let mut f = SpFeatures::default();
    sp.extract(&dots(&[(10, 10, 250.0)]), &Mat::default(), 32, &mut f)
        .unwrap();
    let f2 = f.clone();
    time(
        "superpoint 640x480",
        Box::new(move || sp.extract(&gray, &Mat::default(), 32, &mut f).unwrap()),
    );
    let mut m = Vec::new();
    time(
        "lightglue 1x1",
        Box::new(move || lg.match_features(&f2, &f2, &mut m).unwrap()),
    );
}

/// The test detector's four dynamic objects on a 160 × 120 frame (`[x0, y0, x1, y1]`):
/// steering wheel, person, motorbike, bicycle (the "car" lies on the ticket and is removed).
const ALG1_BOXES: [[i32; 4]; 4] = [
    [48, 84, 112, 108],
    [24, 24, 56, 96],
    [104, 60, 120, 84],
    [48, 24, 80, 48],
];
/// The e2e drive: 20 frames of 160 × 120, K = 5, frame 7 black (SAM2's predicted IoU
/// collapses there: the tracker loses every mask and the fresh masks are not trusted).
const E2E_FRAMES: usize = 20;
const E2E_BLACK: usize = 7;

/// A replay drive of `E2E_FRAMES` frames, `left` grey on x < 80 and `right` on x ≥ 80, black
/// at `E2E_BLACK`.
fn alg1_drive(dir: &Path, left: f64, right: f64) {
    use seer_var::capture::replay::{ReplayMeta, ReplayWriter, FORMAT};
    let meta = ReplayMeta {
        format: FORMAT.into(),
        name: "alg1-onnx".into(),
        fps: 30.0,
        width: 160,
        height: 120,
        camera: seer_var::geometry::Camera::pinhole(160, 120, 100.0, 100.0, 80.0, 60.0).params,
        vehicle: None,
    };
    let mut w = ReplayWriter::create(dir, meta).unwrap();
    for i in 0..E2E_FRAMES {
        let mut img = bgr(120, 160, left);
        Mat::roi_mut(&mut img, Rect::new(80, 0, 80, 120))
            .unwrap()
            .set_to_def(&Scalar::all(right))
            .unwrap();
        if i == E2E_BLACK {
            img = bgr(120, 160, 0.0);
        }
        w.write_frame(
            i as u64,
            1_000_000_000 + i as i64 * 33_333_333,
            &img,
            None,
            None,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

/// Runs the runtime on `drive` with `[stages] depth = depth, dynamic = "onnx"`, K = 5,
/// labels saved; returns stats.json and the label images.
fn run_alg1(models: &Path, drive: &Path, out: &Path, depth: &str) -> (serde_json::Value, Vec<Mat>) {
    let toml = format!(
        r#"
[input]
source = "replay:{drive}"
[output]
dir = "{out}"
sinks = ["null"]
save_labels = true
[runtime]
mode = "lockstep"
[stages]
depth = "{depth}"
dynamic = "onnx"
[perception.dynamic]
interval_k = 5
[models]
dir = "{models}"
depth = "{d}"
detector = "{g}"
segment_encoder = "{e}"
segment_decoder = "{s}"
"#,
        drive = drive.display(),
        out = out.display(),
        models = models.display(),
        d = file_names::DEPTH,
        g = file_names::DETECTOR,
        e = file_names::SEGMENT_ENCODER,
        s = file_names::SEGMENT_DECODER,
    );
    let cfg = seer_var::config::Config::parse(&toml, "alg1 e2e config").unwrap();
    seer_var::runtime::app::run(&cfg, None, false, Arc::new(AtomicBool::new(false))).unwrap();
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stats.json")).unwrap()).unwrap();
    let labels = (0..E2E_FRAMES)
        .map(|i| {
            let p = out.join(format!("labels/{i:06}.png"));
            let m =
                opencv::imgcodecs::imread(p.to_str().unwrap(), opencv::imgcodecs::IMREAD_UNCHANGED)
                    .unwrap();
            assert!(!m.empty(), "{} missing", p.display());
            m
        })
        .collect();
    (stats, labels)
}

/// Pixels labelled dynamic (2) that are outside the union of the boxes, and box pixels that
/// are not labelled dynamic.
fn dynamic_mismatch(labels: &Mat, boxes: &[[i32; 4]]) -> (usize, usize) {
    let inside = |x: i32, y: i32| {
        boxes
            .iter()
            .any(|b| x >= b[0] && x < b[2] && y >= b[1] && y < b[3])
    };
    let (mut extra, mut missing) = (0, 0);
    for y in 0..labels.rows() {
        for x in 0..labels.cols() {
            let dynm = *labels.at_2d::<u8>(y, x).unwrap() == 2;
            match (dynm, inside(x, y)) {
                (true, false) => extra += 1,
                (false, true) => missing += 1,
                _ => {}
            }
        }
    }
    (extra, missing)
}

/// Alg. 1's schedule on the e2e drive: detections at 0, 5 (every K), 7 (on loss), 12, 17;
/// B(t) is the four boxes on every frame from a keyframe to the black frame and after 12,
/// empty from 7 (the untrusted masks are dropped) until the next scheduled detection.
fn assert_alg1_schedule(stats: &serde_json::Value, labels: &[Mat]) {
    assert_eq!(stats["frames_out"], E2E_FRAMES);
    assert_eq!(
        stats["counters"]["alg1_detections"], 5,
        "{}",
        stats["counters"]
    );
    assert_eq!(
        stats["counters"]["alg1_redetect_on_loss"], 1,
        "{}",
        stats["counters"]
    );
    for (i, l) in labels.iter().enumerate() {
        let tracked = !(E2E_BLACK..12).contains(&i);
        let want: &[[i32; 4]] = if tracked { &ALG1_BOXES } else { &[] };
        assert_eq!(dynamic_mismatch(l, want), (0, 0), "frame {i}: B(t)");
    }
}

#[test]
fn runtime_with_dynamic_onnx_runs_alg1_on_grounding_dino_and_sam2() {
    let dir = dir_or_skip!();
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    alg1_drive(&drive, 200.0, 200.0);
    let (stats, labels) = run_alg1(&dir, &drive, &tmp.path().join("run"), "none");
    assert_alg1_schedule(&stats, &labels);
}

/// The paper's full perception: Depth Anything V2 → Alg. 2 with B(t) from Grounding DINO +
/// SAM2. The test depth model gives brightness, so the bright left half (230) is near (cabin,
/// label 1) and the right half (150) far (exterior, 0); the black frame has no known depth.
#[test]
fn runtime_with_depth_and_dynamic_onnx_is_the_full_pipeline() {
    let dir = dir_or_skip!();
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    alg1_drive(&drive, 230.0, 150.0);
    let (stats, labels) = run_alg1(&dir, &drive, &tmp.path().join("run"), "onnx");
    assert_alg1_schedule(&stats, &labels);
    eprintln!("split_source: {}", stats["split_source"]);
    assert_eq!(
        stats["split_source"]["depth"], E2E_FRAMES,
        "{}",
        stats["split_source"]
    );
    for (i, l) in labels.iter().enumerate().filter(|(i, _)| *i != E2E_BLACK) {
        let (mut cabin_bad, mut ext_bad) = (0, 0);
        for y in 0..120 {
            for x in 0..160 {
                let v = *l.at_2d::<u8>(y, x).unwrap();
                if v == 2 {
                    continue;
                }
                // A few columns either side of the seam get interpolated depth.
                if x < 76 && v != 1 {
                    cabin_bad += 1;
                }
                if x >= 84 && v != 0 {
                    ext_bad += 1;
                }
            }
        }
        assert_eq!((cabin_bad, ext_bad), (0, 0), "frame {i}: split");
    }
}

/// Rust allocations of one Alg. 1 step on the ONNX path after warm-up (a measurement printed
/// for the report; asserted only to stay flat: a tracked frame allocates the same as the last).
#[test]
fn alg1_onnx_steady_state_allocations_do_not_grow() {
    let dir = dir_or_skip!();
    let mut b = seer_var::models::dynamic_backends(&ModelsConfig::conventional(&dir)).unwrap();
    let mut policy = KeyframePolicy::new(KeyframeOptions {
        interval_k: 4,
        ..KeyframeOptions::default()
    })
    .unwrap();
    let mut f = frame(bgr(120, 160, 200.0));
    let mut dynamic = Mat::default();
    let mut per_frame = Vec::new();
    for i in 0..12u64 {
        f.index = i;
        let a0 = thread_allocs();
        let r = policy
            .step(
                &f,
                &mut *b.detector,
                &mut *b.segmenter,
                &mut *b.tracker,
                &mut dynamic,
            )
            .unwrap();
        per_frame.push((r.detected, thread_allocs() - a0));
    }
    eprintln!("alg1 onnx Rust allocations per step (detected, count): {per_frame:?}");
    // Where they are: one encoder run and one decoder run (ort's Session::run: input and
    // output name vectors, output values).
    let mut sam = Sam2::new(&ModelsConfig::conventional(&dir)).unwrap();
    let mut m = seer_var::models::sam2::ObjectMask::default();
    sam.set_image(&f).unwrap();
    sam.segment_box([10.0, 10.0, 50.0, 50.0], None, &mut m)
        .unwrap();
    let a0 = thread_allocs();
    sam.set_image(&f).unwrap();
    let a1 = thread_allocs();
    sam.segment_box([10.0, 10.0, 50.0, 50.0], Some([30.0, 30.0]), &mut m)
        .unwrap();
    let a2 = thread_allocs();
    eprintln!(
        "sam2 encoder run: {} allocations, decoder run: {}",
        a1 - a0,
        a2 - a1
    );
    let tracked: Vec<u64> = per_frame[4..]
        .iter()
        .filter(|(d, _)| !d)
        .map(|x| x.1)
        .collect();
    assert!(tracked.windows(2).all(|w| w[0] == w[1]), "{per_frame:?}");
}
