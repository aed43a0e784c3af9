//! Alg. 1 policy: schedule, loss triggers, the IoU rule; the LK tracker and the replay
//! backends on crafted frames.

use super::*;
use crate::capture::replay::{ReplayMeta, ReplaySequence, ReplayWriter, FORMAT};
use crate::geometry::CameraParams;
use crate::perception::detect::ReplayDetector;
use crate::perception::mat_util::mask_iou;
use crate::perception::segment::{LkMaskTracker, LkOptions, ReplaySegmenter};
use opencv::core::{self, Rect};
use opencv::imgproc;
use std::collections::HashSet;

const W: i32 = 64;

fn frame(index: u64) -> Frame {
    let image = Mat::new_rows_cols_with_default(W, W, core::CV_8UC3, Scalar::all(0.0)).unwrap();
    Frame {
        index,
        t_ns: index as i64 * 33_000_000,
        image,
    }
}

fn rect_mask(x: i32, y: i32, w: i32, h: i32) -> ObjectMask {
    let mut mask = Mat::new_rows_cols_with_default(W, W, core::CV_8UC1, Scalar::all(0.0)).unwrap();
    imgproc::rectangle(
        &mut mask,
        Rect::new(x, y, w, h),
        Scalar::all(255.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    ObjectMask {
        mask,
        area: (w * h) as usize,
    }
}

/// A rectangle (x, y, w, h).
type RectXywh = (i32, i32, i32, i32);

/// Detector / segmenter / tracker scripted per frame, recording calls.
#[derive(Default)]
struct Script {
    detect_frames: Vec<u64>,
    lose_on: HashSet<u64>,
    /// Objects the segmenter returns on a frame: (x, y, w, h).
    objects: Vec<(u64, Vec<RectXywh>)>,
    tracked_calls: usize,
}

struct Det<'a>(&'a std::cell::RefCell<Script>);
struct Seg<'a>(&'a std::cell::RefCell<Script>);
struct Trk<'a>(&'a std::cell::RefCell<Script>);
// The tests run single-threaded; `Send` is only asked for by the traits.
unsafe impl Send for Det<'_> {}
unsafe impl Send for Seg<'_> {}
unsafe impl Send for Trk<'_> {}

impl Detector for Det<'_> {
    fn name(&self) -> &str {
        "script"
    }
    fn detect(&mut self, f: &Frame, out: &mut Vec<Detection>) -> anyhow::Result<()> {
        self.0.borrow_mut().detect_frames.push(f.index);
        out.clear();
        out.push(Detection {
            bbox: [0, 0, 1, 1],
            score: 1.0,
            label: "x".into(),
        });
        Ok(())
    }
}
impl Segmenter for Seg<'_> {
    fn name(&self) -> &str {
        "script"
    }
    fn segment(
        &mut self,
        f: &Frame,
        _b: &[Detection],
        out: &mut Vec<ObjectMask>,
    ) -> anyhow::Result<()> {
        out.clear();
        let s = self.0.borrow();
        let objs = s
            .objects
            .iter()
            .rev()
            .find(|(i, _)| *i <= f.index)
            .map(|o| o.1.clone())
            .unwrap_or_default();
        out.extend(objs.iter().map(|&(x, y, w, h)| rect_mask(x, y, w, h)));
        Ok(())
    }
}
impl MaskTracker for Trk<'_> {
    fn name(&self) -> &str {
        "script"
    }
    fn track(
        &mut self,
        f: &Frame,
        masks: &mut [ObjectMask],
        lost: &mut Vec<bool>,
    ) -> anyhow::Result<()> {
        let mut s = self.0.borrow_mut();
        s.tracked_calls += 1;
        lost.clear();
        lost.extend(masks.iter().map(|_| s.lose_on.contains(&f.index)));
        Ok(())
    }
}

fn run(k: u32, n: u64, script: Script) -> (Script, Vec<StepReport>, Mat) {
    let cell = std::cell::RefCell::new(script);
    let mut p = KeyframePolicy::new(KeyframeOptions {
        interval_k: k,
        ..Default::default()
    })
    .unwrap();
    let mut b = Mat::default();
    let mut reps = Vec::new();
    for i in 0..n {
        reps.push(
            p.step(
                &frame(i),
                &mut Det(&cell),
                &mut Seg(&cell),
                &mut Trk(&cell),
                &mut b,
            )
            .unwrap(),
        );
    }
    (cell.into_inner(), reps, b)
}

#[test]
fn detects_every_k_frames_and_tracks_between() {
    let s = Script {
        objects: vec![(0, vec![(5, 5, 10, 10)])],
        ..Default::default()
    };
    let (s, reps, b) = run(3, 10, s);
    assert_eq!(s.detect_frames, vec![0, 3, 6, 9]);
    assert_eq!(s.tracked_calls, 10, "the tracker sees every frame");
    assert!(reps.iter().all(|r| !r.on_loss));
    assert_eq!(reps[0].added, 1);
    assert_eq!(
        reps[3].refreshed, 1,
        "the same object again is not added twice"
    );
    assert_eq!(reps[9].objects, 1);
    assert_eq!(
        core::count_non_zero(&b).unwrap(),
        100,
        "B(t) is the tracked mask"
    );
    let (s, _, _) = run(1, 4, Script::default());
    assert_eq!(
        s.detect_frames,
        vec![0, 1, 2, 3],
        "K = 1 detects on every frame"
    );
    assert!(KeyframePolicy::new(KeyframeOptions {
        interval_k: 0,
        ..Default::default()
    })
    .is_err());
}

#[test]
fn a_lost_mask_triggers_detection_at_once_and_restarts_the_count() {
    let s = Script {
        objects: vec![(0, vec![(5, 5, 10, 10)])],
        lose_on: [4].into(),
        ..Default::default()
    };
    let (s, reps, _) = run(3, 10, s);
    assert_eq!(s.detect_frames, vec![0, 3, 4, 7]);
    assert!(reps[4].on_loss && reps[4].lost == 1 && reps[4].added == 1);
    // Nothing tracked → nothing to lose → the schedule alone.
    let (s, _, _) = run(
        3,
        7,
        Script {
            lose_on: [1, 2, 4].into(),
            ..Default::default()
        },
    );
    assert_eq!(s.detect_frames, vec![0, 3, 6]);
}

#[test]
fn iou_rule_adds_only_objects_below_0_8() {
    // Frame 0: A. Frame 3: A shifted by one pixel (IoU 0.82 → refresh), and B overlapping A
    // by half (IoU 1/3 → new).
    let objects = vec![
        (0, vec![(10, 10, 10, 10)]),
        (3, vec![(11, 10, 10, 10), (15, 10, 10, 10)]),
    ];
    let (_, reps, b) = run(
        3,
        4,
        Script {
            objects,
            ..Default::default()
        },
    );
    assert_eq!(
        (reps[3].refreshed, reps[3].added, reps[3].objects),
        (1, 1, 2)
    );
    // B(t) = union of the shifted A and B: x 11..25 × y 10..20.
    assert_eq!(core::count_non_zero(&b).unwrap(), 140);
    // Boundary: IoU exactly 0.8 is "not below" → refresh (10×10 vs 10×8 inside it).
    let objects = vec![(0, vec![(10, 10, 10, 10)]), (1, vec![(10, 10, 10, 8)])];
    let (_, reps, _) = run(
        1,
        2,
        Script {
            objects,
            ..Default::default()
        },
    );
    assert_eq!((reps[1].refreshed, reps[1].added), (1, 0));
}

#[test]
fn a_tracked_mask_not_found_again_at_the_next_detection_is_retired() {
    // Frame 0: A and B detected. Frame 3 (next detection, K = 3): only A is found again.
    // The tracker keeps both in between (it never loses them), so without retirement B
    // would be carried on for ever and B(t) would keep its pixels.
    let objects = vec![
        (0, vec![(10, 10, 10, 10), (40, 40, 10, 10)]),
        (3, vec![(10, 10, 10, 10)]),
    ];
    let (_, reps, b) = run(
        3,
        5,
        Script {
            objects,
            ..Default::default()
        },
    );
    assert_eq!((reps[0].added, reps[0].objects), (2, 2));
    assert_eq!(
        (reps[2].retired, reps[2].objects),
        (0, 2),
        "kept while tracked"
    );
    assert_eq!(
        (
            reps[3].refreshed,
            reps[3].added,
            reps[3].retired,
            reps[3].objects
        ),
        (1, 0, 1, 1)
    );
    assert_eq!(reps[4].objects, 1);
    // B(t) at the last frame is A alone.
    assert_eq!(core::count_non_zero(&b).unwrap(), 100);
    // Two fresh masks that both overlap one tracked mask: only one refreshes it.
    let objects = vec![
        (0, vec![(10, 10, 10, 10)]),
        (1, vec![(10, 10, 10, 10), (10, 11, 10, 10)]),
    ];
    let (_, reps, _) = run(
        1,
        2,
        Script {
            objects,
            ..Default::default()
        },
    );
    assert_eq!(
        (reps[1].refreshed, reps[1].added, reps[1].objects),
        (1, 1, 2)
    );
}

/// A textured square on a flat grey background at (x, y).
fn blob_frame(index: u64, x: i32, y: i32, size: i32) -> Frame {
    let mut image =
        Mat::new_rows_cols_with_default(size, size, core::CV_8UC3, Scalar::all(90.0)).unwrap();
    for cy in 0..5 {
        for cx in 0..5 {
            let v = if (cx + cy) % 2 == 0 { 250.0 } else { 10.0 };
            let r = Rect::new(x + cx * 6, y + cy * 6, 6, 6);
            imgproc::rectangle(&mut image, r, Scalar::all(v), -1, imgproc::LINE_8, 0).unwrap();
        }
    }
    Frame {
        index,
        t_ns: index as i64,
        image,
    }
}

#[test]
fn lk_tracker_follows_a_moving_object_and_loses_a_vanished_one() {
    let size = 160;
    let mut trk = LkMaskTracker::new(LkOptions::default());
    let truth = |x: i32, y: i32| {
        let mut m =
            Mat::new_rows_cols_with_default(size, size, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        imgproc::rectangle(
            &mut m,
            Rect::new(x, y, 30, 30),
            Scalar::all(255.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        m
    };
    let mut masks = vec![ObjectMask {
        mask: truth(40, 50),
        area: 900,
    }];
    let mut lost = Vec::new();
    trk.track(&blob_frame(0, 40, 50, size), &mut masks, &mut lost)
        .unwrap();
    assert_eq!(lost, vec![true], "no previous frame: cannot follow");
    let mut masks = vec![ObjectMask {
        mask: truth(40, 50),
        area: 900,
    }];
    for i in 1..=6 {
        let (x, y) = (40 + 3 * i, 50 + 2 * i);
        trk.track(&blob_frame(i as u64, x, y, size), &mut masks, &mut lost)
            .unwrap();
        assert_eq!(lost, vec![false], "frame {i}");
        let iou = mask_iou(&masks[0].mask, &truth(x, y)).unwrap();
        assert!(iou > 0.85, "frame {i}: IoU {iou}");
    }
    let flat = Frame {
        index: 7,
        t_ns: 7,
        image: Mat::new_rows_cols_with_default(size, size, core::CV_8UC3, Scalar::all(90.0))
            .unwrap(),
    };
    trk.track(&flat, &mut masks, &mut lost).unwrap();
    trk.track(&blob_frame(8, 100, 100, size), &mut masks, &mut lost)
        .unwrap();
    assert_eq!(lost, vec![true], "a flat region gives no corners to follow");
}

#[test]
fn replay_backends_give_one_object_per_dynamic_component() {
    let dir = tempfile::tempdir().unwrap();
    let meta = ReplayMeta {
        format: FORMAT.into(),
        name: "t".into(),
        fps: 30.0,
        width: W as u32,
        height: W as u32,
        camera: CameraParams::Pinhole {
            fx: 50.0,
            fy: 50.0,
            cx: 32.0,
            cy: 32.0,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
        vehicle: None,
    };
    let drive = dir.path().join("d");
    let mut w = ReplayWriter::create(&drive, meta).unwrap();
    let mut labels =
        Mat::new_rows_cols_with_default(W, W, core::CV_8UC1, Scalar::all(1.0)).unwrap();
    imgproc::rectangle(
        &mut labels,
        Rect::new(2, 2, 10, 10),
        Scalar::all(2.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    imgproc::rectangle(
        &mut labels,
        Rect::new(30, 40, 20, 5),
        Scalar::all(2.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    imgproc::rectangle(
        &mut labels,
        Rect::new(60, 60, 2, 2),
        Scalar::all(2.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    w.write_frame(0, 0, &frame(0).image, None, Some(&labels))
        .unwrap();
    w.write_frame(1, 10, &frame(1).image, None, None).unwrap();
    w.finish().unwrap();
    let seq = ReplaySequence::open(&drive).unwrap();
    let (mut det, mut seg) = (ReplayDetector::new(seq.clone()), ReplaySegmenter::new(seq));
    let mut boxes = Vec::new();
    det.detect(&frame(0), &mut boxes).unwrap();
    let mut bb: Vec<[i32; 4]> = boxes.iter().map(|d| d.bbox).collect();
    bb.sort();
    assert_eq!(bb, vec![[2, 2, 12, 12], [30, 40, 50, 45], [60, 60, 62, 62]]);
    let mut masks = Vec::new();
    seg.segment(&frame(0), &boxes, &mut masks).unwrap();
    let mut areas: Vec<usize> = masks.iter().map(|m| m.area).collect();
    areas.sort();
    assert_eq!(areas, vec![4, 100, 100]);
    det.detect(&frame(1), &mut boxes).unwrap();
    assert!(boxes.is_empty(), "a frame without labels has no objects");
}
