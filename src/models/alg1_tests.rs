//! Alg. 1 on the test models (scripts/make_test_models.py): Grounding DINO gives constant
//! boxes (cx, cy, w, h of its query table), SAM2's decoder gives exactly the prompt box with
//! predicted IoU sigmoid(4 · mean of the normalised image) — bright frames keep a mask, a black
//! frame (IoU ≈ 0.0004) loses it.

use super::*;
use crate::models::config::file_names;
use crate::models::test_models::test_models_or_skip;
use crate::perception::keyframes::{KeyframeOptions, KeyframePolicy};
use opencv::core::{self, Rect, Scalar, CV_8UC1, CV_8UC3};

const ROWS: i32 = 120;
const COLS: i32 = 160;
/// The test detector's four dynamic objects on a 160 × 120 frame (the "car" query lies on the
/// ticket and is removed), in query order.
const OBJECTS: [(&str, [i32; 4]); 4] = [
    ("steering wheel", [48, 84, 112, 108]),
    ("person", [24, 24, 56, 96]),
    ("motorbike", [104, 60, 120, 84]),
    ("bicycle", [48, 24, 80, 48]),
];

fn frame(index: u64, grey: f64) -> Frame {
    Frame {
        index,
        t_ns: index as i64 * 33_333_333,
        image: Mat::new_rows_cols_with_default(ROWS, COLS, CV_8UC3, Scalar::all(grey)).unwrap(),
    }
}

fn box_mask(b: [i32; 4]) -> Mat {
    let mut m = Mat::new_rows_cols_with_default(ROWS, COLS, CV_8UC1, Scalar::all(0.0)).unwrap();
    Mat::roi_mut(&mut m, Rect::new(b[0], b[1], b[2] - b[0], b[3] - b[1]))
        .unwrap()
        .set_to_def(&Scalar::all(255.0))
        .unwrap();
    m
}

fn same(a: &Mat, b: &Mat) -> bool {
    let mut d = Mat::default();
    core::bitwise_xor_def(a, b, &mut d).unwrap();
    core::count_non_zero(&d).unwrap() == 0
}

fn union_of_objects() -> Mat {
    let mut u = Mat::new_rows_cols_with_default(ROWS, COLS, CV_8UC1, Scalar::all(0.0)).unwrap();
    for (_, b) in OBJECTS {
        let m = box_mask(b);
        m.copy_to_masked(&mut u, &m).unwrap();
    }
    u
}

fn detections() -> Vec<Detection> {
    OBJECTS
        .iter()
        .map(|(l, b)| Detection {
            bbox: *b,
            score: 1.0,
            label: (*l).into(),
        })
        .collect()
}

#[test]
fn pixel_box_covers_touched_pixels_snaps_noise_and_clamps() {
    assert_eq!(pixel_box([1.2, 2.0, 3.5, 4.0], 10, 10), [1, 2, 4, 4]);
    assert_eq!(
        pixel_box([47.99999, 0.0, 112.00001, 5.0], 160, 120),
        [48, 0, 112, 5]
    );
    assert_eq!(
        pixel_box([-3.0, -1.0, 200.0, 130.0], 160, 120),
        [0, 0, 160, 120]
    );
}

#[test]
fn inner_point_is_the_centroid_or_inside_a_ring() {
    let mut dist = Mat::default();
    let m = box_mask([10, 20, 30, 40]);
    let p = sam2::inner_point(&m, &mut dist).unwrap().unwrap();
    assert_eq!(p, [19.5, 29.5]);
    // A ring: the centroid is in the hole, the point must be on the ring.
    let mut ring = box_mask([10, 10, 70, 70]);
    Mat::roi_mut(&mut ring, Rect::new(20, 20, 40, 40))
        .unwrap()
        .set_to_def(&Scalar::all(0.0))
        .unwrap();
    let p = sam2::inner_point(&ring, &mut dist).unwrap().unwrap();
    assert_eq!(
        *ring.at_2d::<u8>(p[1] as i32, p[0] as i32).unwrap(),
        255,
        "{p:?}"
    );
    let empty = Mat::new_rows_cols_with_default(8, 8, CV_8UC1, Scalar::all(0.0)).unwrap();
    assert_eq!(sam2::inner_point(&empty, &mut dist).unwrap(), None);
}

#[test]
fn detector_gives_the_test_boxes_in_pixels_with_phrases() {
    let dir = test_models_or_skip!();
    let mut det = GdinoDetector::new(&ModelsConfig::conventional(&dir)).unwrap();
    let mut out = Vec::new();
    det.detect(&frame(0, 128.0), &mut out).unwrap();
    let got: Vec<(&str, [i32; 4])> = out.iter().map(|d| (d.label.as_str(), d.bbox)).collect();
    assert_eq!(got, OBJECTS.to_vec());
    assert!((out[0].score - 1.0 / (1.0 + (-3.0f32).exp())).abs() < 1e-5);
    // A second keyframe refills the same vector.
    det.detect(&frame(1, 128.0), &mut out).unwrap();
    assert_eq!(out.len(), 4);
    assert!(det.name().contains(file_names::DETECTOR));
}

#[test]
fn segmenter_masks_are_the_box_pixels_and_untrusted_masks_are_left_out() {
    let dir = test_models_or_skip!();
    let sam: SharedSam2 = Arc::new(Mutex::new(
        Sam2::new(&ModelsConfig::conventional(&dir)).unwrap(),
    ));
    let mut seg = Sam2Segmenter::new(sam.clone(), "sam2".into());
    let mut out = Vec::new();
    seg.segment(&frame(0, 200.0), &detections(), &mut out)
        .unwrap();
    assert_eq!(out.len(), 4);
    for (m, (_, b)) in out.iter().zip(OBJECTS) {
        assert_eq!(m.area, ((b[2] - b[0]) * (b[3] - b[1])) as usize);
        assert!(same(&m.mask, &box_mask(b)), "{b:?}");
    }
    // The same object from two queries (the person twice, one box a pixel wider): one mask.
    let mut twice = detections();
    twice.insert(
        2,
        Detection {
            bbox: [24, 24, 57, 96],
            score: 0.5,
            label: "person".into(),
        },
    );
    seg.segment(&frame(3, 200.0), &twice, &mut out).unwrap();
    assert_eq!(out.len(), 4);
    assert!(same(&out[1].mask, &box_mask(OBJECTS[1].1)));
    // Black frame: predicted IoU sigmoid(4 · −1.99) < 0.5, every mask is left out.
    seg.segment(&frame(1, 0.0), &detections(), &mut out)
        .unwrap();
    assert!(out.is_empty());
    // No boxes: nothing to encode.
    seg.segment(&frame(2, 200.0), &[], &mut out).unwrap();
    assert_eq!(lock(&sam).unwrap().encoder_runs(), 3);
}

#[test]
fn tracker_holds_masks_on_bright_frames_and_loses_them_on_a_black_one() {
    let dir = test_models_or_skip!();
    let sam: SharedSam2 = Arc::new(Mutex::new(
        Sam2::new(&ModelsConfig::conventional(&dir)).unwrap(),
    ));
    let mut seg = Sam2Segmenter::new(sam.clone(), "sam2".into());
    let mut tra = Sam2Tracker::new(sam.clone(), "sam2".into());
    let mut masks = Vec::new();
    seg.segment(&frame(0, 200.0), &detections(), &mut masks)
        .unwrap();
    let mut lost = Vec::new();
    for i in 1..4 {
        tra.track(&frame(i, 128.0), &mut masks, &mut lost).unwrap();
        assert_eq!(lost, vec![false; 4], "frame {i}");
        for (m, (_, b)) in masks.iter().zip(OBJECTS) {
            assert!(same(&m.mask, &box_mask(b)), "frame {i}: {b:?}");
        }
    }
    tra.track(&frame(4, 0.0), &mut masks, &mut lost).unwrap();
    assert_eq!(lost, vec![true; 4]);
    // A mask of another size (resolution change) is lost, not an error.
    let mut odd = vec![ObjectMask {
        mask: Mat::new_rows_cols_with_default(10, 10, CV_8UC1, Scalar::all(255.0)).unwrap(),
        area: 100,
    }];
    tra.track(&frame(5, 200.0), &mut odd, &mut lost).unwrap();
    assert_eq!(lost, vec![true]);
}

#[test]
fn alg1_detects_on_keyframes_and_loss_tracks_between_encoding_once_per_frame() {
    let dir = test_models_or_skip!();
    let cfg = ModelsConfig::conventional(&dir);
    let sam: SharedSam2 = Arc::new(Mutex::new(Sam2::new(&cfg).unwrap()));
    let mut det = GdinoDetector::new(&cfg).unwrap();
    let mut seg = Sam2Segmenter::new(sam.clone(), "sam2".into());
    let mut tra = Sam2Tracker::new(sam.clone(), "sam2".into());
    let mut policy = KeyframePolicy::new(KeyframeOptions {
        interval_k: 3,
        ..KeyframeOptions::default()
    })
    .unwrap();
    let union = union_of_objects();
    let empty = Mat::new_rows_cols_with_default(ROWS, COLS, CV_8UC1, Scalar::all(0.0)).unwrap();
    // (grey, detected, on_loss, lost, added, refreshed, objects); frame 4 is black.
    let want = [
        (200.0, true, false, 0, 4, 0, 4),
        (200.0, false, false, 0, 0, 0, 4),
        (200.0, false, false, 0, 0, 0, 4),
        (200.0, true, false, 0, 0, 4, 4),
        (0.0, true, true, 4, 0, 0, 0),
        (200.0, false, false, 0, 0, 0, 0),
        (200.0, false, false, 0, 0, 0, 0),
        (200.0, true, false, 0, 4, 0, 4),
    ];
    let mut b = Mat::default();
    for (i, w) in want.iter().enumerate() {
        let r = policy
            .step(&frame(i as u64, w.0), &mut det, &mut seg, &mut tra, &mut b)
            .unwrap();
        let got = (
            w.0,
            r.detected,
            r.on_loss,
            r.lost,
            r.added,
            r.refreshed,
            r.objects,
        );
        assert_eq!(got, *w, "frame {i}");
        let want_b = if w.6 > 0 { &union } else { &empty };
        assert!(same(&b, want_b), "frame {i}: B(t)");
    }
    // Encoder runs: frame 0 (segmenter), 1, 2 (tracker), 3 and 4 (tracker; the segmenter
    // reuses the encoding), 7 (segmenter); frames 5, 6 have nothing to track.
    assert_eq!(lock(&sam).unwrap().encoder_runs(), 6);
}

#[test]
fn dynamic_backends_fail_at_start_up_naming_key_file_or_export() {
    let e = dynamic_backends(&ModelsConfig::default())
        .err()
        .expect("no models")
        .to_string();
    assert!(
        e.contains("detector, segment_encoder, segment_decoder") && e.contains("not set"),
        "{e}"
    );
    let dir = test_models_or_skip!();
    let missing = ModelsConfig {
        segment_decoder: Some("nope.onnx".into()),
        ..ModelsConfig::conventional(&dir)
    };
    let e = format!(
        "{:#}",
        dynamic_backends(&missing).err().expect("missing file")
    );
    assert!(
        e.contains("segment_decoder") && e.contains("nope.onnx"),
        "{e}"
    );
    // The depth model given as the SAM2 decoder: refused, naming the file and the export.
    let wrong = ModelsConfig {
        segment_decoder: Some(file_names::DEPTH.into()),
        ..ModelsConfig::conventional(&dir)
    };
    let e = format!(
        "{:#}",
        dynamic_backends(&wrong).err().expect("wrong export")
    );
    assert!(e.contains(file_names::DEPTH) && e.contains("SAM2"), "{e}");
    let b = dynamic_backends(&ModelsConfig::conventional(&dir)).unwrap();
    assert!(b.detector.name().starts_with("grounding-dino:"));
    assert!(b.segmenter.name().starts_with("sam2:") && b.tracker.name().starts_with("sam2:"));
}
