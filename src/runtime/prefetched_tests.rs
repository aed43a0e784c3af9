//! The prefetched path (source-side decoding, shared slots, grey frame for Alg. 1) gives
//! byte-identical depth splits and B(t) to the file-reading replay backends, and the degrade
//! rungs `reuse_depth` / `lengthen_k` act.

use crate::capture::replay::{ReplaySequence, ReplaySource};
use crate::capture::{FillOutcome, FrameSource};
use crate::config::Config;
use crate::perception::depth::ReplayDepth;
use crate::perception::detect::ReplayDetector;
use crate::perception::encoder::{ContextEncoder, DynamicBackends};
use crate::perception::lk_tracker::{LkMaskTracker, LkOptions};
use crate::perception::segment::ReplaySegmenter;
use crate::runtime::degrade::{DegradeLadder, Rung};
use crate::runtime::packet::Packet;
use crate::runtime::stage::Stage;
use crate::runtime::stats::RunStats;
use crate::runtime::vision_stages::{replay_aux_wanted, PerceptionStage};
use opencv::core::{self, Mat};
use opencv::imgproc;
use std::sync::Arc;

fn same(a: &Mat, b: &Mat) -> bool {
    let (Ok(sa), Ok(sb)) = (a.size(), b.size()) else {
        return false;
    };
    use opencv::prelude::*;
    sa == sb
        && a.typ() == b.typ()
        && core::norm2(a, b, core::NORM_INF, &core::no_array()).unwrap() == 0.0
}

fn synth(dir: &std::path::Path, frames: usize, size: u32) -> ReplaySequence {
    let mut cfg = crate::synth::SynthConfig::preset("urban").unwrap();
    cfg.frames = frames;
    cfg.size = size;
    crate::synth::synthesize(&cfg, dir).unwrap();
    ReplaySequence::open(dir).unwrap()
}

/// Fills `p` with the next frame as the pipeline's source thread does.
fn fill(src: &mut ReplaySource, p: &mut Packet, seq: u64) -> bool {
    match src.next_into(&mut p.frame, &mut p.aux).unwrap() {
        FillOutcome::Frame => {}
        _ => return false,
    }
    imgproc::cvt_color_def(&p.frame.image, &mut p.gray, imgproc::COLOR_BGR2GRAY).unwrap();
    p.reset(seq);
    true
}

#[test]
fn prefetched_backends_match_the_file_reading_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = synth(tmp.path(), 40, 128);
    let cfg = Config::default();
    assert_eq!(replay_aux_wanted(&cfg, Some(&seq)), (true, true));
    let ladder = Arc::new(DegradeLadder::new(50.0, false));
    let mut stage = PerceptionStage::new(&cfg, Some(&seq), ladder).unwrap();
    let mut reference = ContextEncoder::new(
        &cfg.perception,
        Box::new(ReplayDepth::new(seq.clone()).unwrap()),
        Some(DynamicBackends {
            detector: Box::new(ReplayDetector::new(seq.clone())),
            segmenter: Box::new(ReplaySegmenter::new(seq.clone())),
            tracker: Box::new(LkMaskTracker::new(LkOptions::default())),
        }),
    )
    .unwrap();
    let mut src = ReplaySource::new(seq.clone()).with_aux(true, true);
    let mut p = Packet::empty();
    let mut stats = RunStats::default();
    let (mut depth, mut dynamic) = (Default::default(), Mat::default());
    let mut split = Default::default();
    let mut n = 0;
    while fill(&mut src, &mut p, n) {
        stage.process(&mut p, &mut stats).unwrap();
        let frame = crate::capture::Frame {
            index: p.frame.index,
            t_ns: p.frame.t_ns,
            image: seq.load_image(n as usize).unwrap(),
        };
        let rep = reference
            .encode(&frame, &p.gray, &mut depth, &mut dynamic, &mut split)
            .unwrap();
        let got = p.split.as_ref().unwrap();
        assert_eq!(got.source, rep.source, "frame {n}");
        assert_eq!(got.k_min, split.k_min, "frame {n}");
        assert!(same(&got.intra, &split.intra), "intra differs at frame {n}");
        assert!(same(&got.extra, &split.extra), "extra differs at frame {n}");
        assert!(same(&p.dynamic, &dynamic), "B(t) differs at frame {n}");
        n += 1;
    }
    assert_eq!(n, 40);
    assert!(stats.counters.get("alg1_detections").copied().unwrap_or(0) >= 4);
}

#[test]
fn lengthen_k_rung_doubles_the_interval_and_restores_it() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = synth(tmp.path(), 60, 320);
    let cfg = Config::default();
    let run = |rung: Option<Rung>| {
        let ladder = Arc::new(DegradeLadder::new(50.0, true));
        let mut stage = PerceptionStage::new(&cfg, Some(&seq), ladder.clone()).unwrap();
        let mut src = ReplaySource::new(seq.clone()).with_aux(true, true);
        let (mut p, mut stats) = (Packet::empty(), RunStats::default());
        let mut i = 0;
        loop {
            // Rung in force for the first 40 frames, then back to normal; the depth decision
            // is made before the frame is read, as the pipeline does.
            let r = if i < 40 {
                rung.unwrap_or(Rung::Normal)
            } else {
                Rung::Normal
            };
            if ladder.rung() != r {
                ladder.set_rung(r);
            }
            p.aux.skip_depth = ladder.reuse_depth_now();
            if !fill(&mut src, &mut p, i) {
                break;
            }
            stage.process(&mut p, &mut stats).unwrap();
            i += 1;
        }
        stats.counters
    };
    let normal = run(None);
    let long = run(Some(Rung::LengthenK));
    let scheduled = |c: &std::collections::BTreeMap<String, u64>| {
        c.get("alg1_detections").copied().unwrap_or(0)
            - c.get("alg1_redetect_on_loss").copied().unwrap_or(0)
    };
    // K = 10: 6 scheduled detections in 60 frames; K = 20 for 40 frames then 10: fewer.
    assert!(
        scheduled(&long) < scheduled(&normal),
        "normal {normal:?} lengthened {long:?}"
    );
    assert_eq!(long.get("lengthen_k_frames"), Some(&40));
    assert_eq!(long.get("lengthen_k_engaged"), Some(&1));
    assert_eq!(long.get("lengthen_k_restored"), Some(&1));
    // Rung 2 includes rung 1: depth is reused (no new map taken) on two frames of every
    // three of those 40: 27, less frames 0 and 1, which have no map to reuse yet.
    assert_eq!(long.get("reuse_depth_frames"), Some(&25));
    assert_eq!(long.get("reuse_depth_refreshed"), Some(&13));
    assert_eq!(normal.get("lengthen_k_frames"), None);
}
