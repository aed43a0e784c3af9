//! Local mapping on a background thread (issue 5 item 4): in `deterministic` mode two runs
//! give identical poses, and they track ground truth as well as the synchronous mode.

use super::synthetic::{gt_pose, render, scene, Rng};
use super::util::umeyama;
use crate::context_kind::Context;
use crate::features::Features;
use crate::geometry::Camera;
use crate::slam::{
    BranchConfig, LocalMappingMode, SlamBranch, TrackOutput, Tracker, TrackingState,
};
use nalgebra::{Isometry3, Vector3};

/// Frames of the sequence.
const N: usize = 90;

fn run(mode: LocalMappingMode, lag: u32) -> Vec<(usize, Isometry3<f64>)> {
    let cam = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    let sc = scene(2000, 7);
    let mut rng = Rng::new(99);
    let cfg = BranchConfig {
        local_mapping: mode,
        local_mapping_lag_frames: lag,
        ..BranchConfig::for_context(Context::Extra)
    };
    let mut b = SlamBranch::new("extra", Context::Extra, cam.clone(), cfg).unwrap();
    let gray = opencv::core::Mat::default();
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    let mut poses = Vec::new();
    // `when_ready` applies the worker's result whenever it is done, and a keyframe waits for
    // an idle worker: fed as fast as the loop runs, a loaded machine's worker finished too
    // few jobs in the 90 frames (3 keyframes). Fed at the camera's pace, as in real time.
    let start = std::time::Instant::now();
    for k in 0..N {
        if mode == LocalMappingMode::WhenReady {
            let due = std::time::Duration::from_micros(33_333 * k as u64);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        render(&sc, &cam, &gt_pose(k), &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        if out.state == TrackingState::Ok {
            poses.push((k, out.pose.unwrap()));
        }
    }
    assert!(b.stats().keyframes >= 4, "{:?}", b.stats());
    poses
}

fn ate_pct(poses: &[(usize, Isometry3<f64>)]) -> f64 {
    let e: Vec<Vector3<f64>> = poses.iter().map(|(_, p)| p.translation.vector).collect();
    let g: Vec<Vector3<f64>> = poses
        .iter()
        .map(|(k, _)| gt_pose(*k).translation.vector)
        .collect();
    let (s, r, t) = umeyama(&e, &g);
    let se: f64 = e
        .iter()
        .zip(&g)
        .map(|(a, b)| (s * (r * a) + t - b).norm_squared())
        .sum();
    let path: f64 = g.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    100.0 * (se / e.len() as f64).sqrt() / path
}

#[test]
fn deterministic_background_mapping_repeats_exactly_and_tracks_ground_truth() {
    let a = run(LocalMappingMode::Deterministic, 2);
    let b = run(LocalMappingMode::Deterministic, 2);
    assert_eq!(a.len(), b.len());
    for ((ka, pa), (kb, pb)) in a.iter().zip(&b) {
        assert_eq!(ka, kb);
        // Bit-identical: the same input gives the same map and poses.
        assert_eq!(pa.to_homogeneous(), pb.to_homogeneous(), "frame {ka}");
    }
    assert!(a.len() >= N - 15, "{} / {N} frames tracked", a.len());
    let ate = ate_pct(&a);
    assert!(ate < 1.0, "ATE {ate:.3} % of path");
}

#[test]
fn lag_one_background_mapping_equals_sync_quality() {
    let sync = run(LocalMappingMode::Sync, 1);
    let thr = run(LocalMappingMode::Deterministic, 1);
    assert!(
        thr.len() + 2 >= sync.len(),
        "{} vs {}",
        thr.len(),
        sync.len()
    );
    let (a, b) = (ate_pct(&sync), ate_pct(&thr));
    assert!(
        b < 1.0 && b < 2.0 * a + 0.1,
        "sync {a:.3} %, threaded {b:.3} %"
    );
}

#[test]
fn when_ready_background_mapping_tracks() {
    let p = run(LocalMappingMode::WhenReady, 1);
    assert!(p.len() >= N - 15, "{} / {N}", p.len());
    assert!(ate_pct(&p) < 1.0);
}
