//! A measurement harness independent of the runtime's feature extractor: both branches on an
//! existing synthetic drive (`seer-var synth ...`), OpenCV ORB (fixed settings) inside the
//! ground-truth label masks eroded by an edge margin, writing `intra.tum` / `extra.tum` for
//! `seer-var eval --seq DRIVE --run OUT`. Run on demand:
//! `S5_DRIVE=/tmp/s5/urban S5_OUT=/tmp/s5/h/urban cargo test --release --lib
//! slam::tests::harness -- --ignored --nocapture` (optional `S5_FRAMES`, and `S5_CONFIG`, a
//! TOML file with `[intra]` / `[extra]` tables overriding each branch's defaults).

use crate::capture::replay::ReplaySequence;
use crate::context_kind::Context;
use crate::features::{Features, Keypoint};
use crate::geometry::Trajectory;
use crate::slam::{BranchConfig, SlamBranch, TrackOutput, Tracker, TrackingState};
use opencv::prelude::*;

/// Mask erosion (px) so no corner lies on a context edge.
const EDGE_MARGIN_PX: i32 = 6;

fn masked_orb(
    orb: &mut opencv::core::Ptr<opencv::features2d::ORB>,
    gray: &opencv::core::Mat,
    mask: &opencv::core::Mat,
    out: &mut Features,
) {
    let mut kps = opencv::core::Vector::<opencv::core::KeyPoint>::new();
    let mut desc = opencv::core::Mat::default();
    orb.detect_and_compute(gray, mask, &mut kps, &mut desc, false)
        .unwrap();
    out.clear();
    for (i, kp) in kps.iter().enumerate() {
        let mut d = [0u8; 32];
        for (b, v) in d.iter_mut().enumerate() {
            *v = *desc.at_2d::<u8>(i as i32, b as i32).unwrap();
        }
        out.keypoints.push(Keypoint {
            x: kp.pt().x,
            y: kp.pt().y,
            octave: kp.octave().clamp(0, 7) as u8,
            angle: kp.angle(),
            response: kp.response(),
            size: kp.size(),
        });
        out.descriptors.push(d);
    }
}

fn branch_config(ctx: Context) -> BranchConfig {
    let mut cfg = BranchConfig::for_context(ctx);
    if let Ok(path) = std::env::var("S5_CONFIG") {
        let text = std::fs::read_to_string(&path).unwrap();
        let root: toml::Table = toml::from_str(&text).unwrap();
        if let Some(user) = root.get(ctx.name()).and_then(|v| v.as_table()) {
            let mut base = toml::Table::try_from(&cfg).unwrap();
            for (k, v) in user {
                base.insert(k.clone(), v.clone());
            }
            cfg = base.try_into().unwrap();
        }
    }
    cfg
}

#[test]
#[ignore = "measurement on an existing drive (S5_DRIVE, S5_OUT); figures in issue 5's note"]
fn harness_on_a_drive() {
    let (Ok(drive), Ok(out_dir)) = (std::env::var("S5_DRIVE"), std::env::var("S5_OUT")) else {
        eprintln!("S5_DRIVE / S5_OUT not set: nothing to measure");
        return;
    };
    let seq = ReplaySequence::open(std::path::Path::new(&drive)).unwrap();
    let n = std::env::var("S5_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(seq.len())
        .min(seq.len());
    let mut orb = opencv::features2d::ORB::create(
        1000,
        1.2,
        8,
        31,
        0,
        2,
        opencv::features2d::ORB_ScoreType::FAST_SCORE,
        31,
        20,
    )
    .unwrap();
    let mut branches: Vec<SlamBranch> = Context::ALL
        .iter()
        .map(|&c| SlamBranch::new(c.name(), c, seq.camera.clone(), branch_config(c)).unwrap())
        .collect();
    let mut traj = [Trajectory::default(), Trajectory::default()];
    let mut first_ok = [None, None];
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    let mut gray = opencv::core::Mat::default();
    let mut mask = opencv::core::Mat::default();
    let mut eroded = opencv::core::Mat::default();
    let kernel = opencv::imgproc::get_structuring_element(
        opencv::imgproc::MORPH_RECT,
        opencv::core::Size::new(2 * EDGE_MARGIN_PX + 1, 2 * EDGE_MARGIN_PX + 1),
        opencv::core::Point::new(-1, -1),
    )
    .unwrap();
    let t_start = std::time::Instant::now();
    for i in 0..n {
        let img = seq.load_image(i).unwrap();
        opencv::imgproc::cvt_color_def(&img, &mut gray, opencv::imgproc::COLOR_BGR2GRAY).unwrap();
        let labels = seq.load_labels(i).unwrap().expect("drive without labels");
        let t_ns = seq.frames[i].t_ns;
        for (b, ctx) in branches.iter_mut().zip(Context::ALL) {
            let v = if ctx == Context::Intra { 1.0 } else { 0.0 };
            opencv::core::compare(
                &labels,
                &opencv::core::Scalar::all(v),
                &mut mask,
                opencv::core::CMP_EQ,
            )
            .unwrap();
            opencv::imgproc::erode_def(&mask, &mut eroded, &kernel).unwrap();
            masked_orb(&mut orb, &gray, &eroded, &mut f);
            b.track(t_ns, &gray, &f, &mut out).unwrap();
            if std::env::var("S5_VERBOSE").is_ok_and(|v| v == ctx.name()) {
                eprintln!(
                    "{} {i}: {} feats, {:?}, {} tracked, kfs {}, pts {}",
                    ctx.name(),
                    f.keypoints.len(),
                    out.state,
                    out.tracked.len(),
                    b.map().keyframes.len(),
                    b.map().points.len()
                );
            }
            if out.state == TrackingState::Ok {
                if let Some(p) = out.pose {
                    traj[ctx.index()].push(t_ns as f64 / 1e9, p);
                    first_ok[ctx.index()].get_or_insert(i);
                }
            }
        }
    }
    std::fs::create_dir_all(&out_dir).unwrap();
    for (b, ctx) in branches.iter().zip(Context::ALL) {
        traj[ctx.index()]
            .write_tum(&std::path::Path::new(&out_dir).join(format!("{}.tum", ctx.name())))
            .unwrap();
        eprintln!(
            "{}: first Ok frame {:?}, {} / {n} Ok, stats {:?}",
            ctx.name(),
            first_ok[ctx.index()],
            traj[ctx.index()].len(),
            b.stats()
        );
    }
    eprintln!("{n} frames in {:.1} s", t_start.elapsed().as_secs_f64());
}
