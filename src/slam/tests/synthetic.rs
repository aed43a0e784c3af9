//! Synthetic sequences: a random 3-D point cloud seen through a known trajectory, each point
//! with its own random 32-byte descriptor (a few bits of noise per view). Tracking must
//! follow ground truth (ATE after Sim(3) alignment, rotation error), and a lost branch must
//! relocalise when it revisits mapped places.

use super::util::umeyama;
use crate::context_kind::Context;
use crate::features::{Features, Keypoint};
use crate::geometry::Camera;
use crate::slam::{BranchConfig, SlamBranch, TrackOutput, Tracker, TrackingState};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Deterministic LCG for test data.
pub struct Rng(u64);
impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn u64(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 11
    }
    pub fn uniform(&mut self) -> f64 {
        self.u64() as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
    pub fn gauss(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-12);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

pub struct Scene {
    pub points: Vec<Vector3<f64>>,
    pub descs: Vec<[u8; 32]>,
    pub octaves: Vec<u8>,
}

/// A corridor of points around the path (z forward), 3–40 m deep.
pub fn scene(n: usize, seed: u64) -> Scene {
    scene_with(n, seed, |r| {
        Vector3::new(
            r.range(-12.0, 12.0),
            r.range(-4.0, 3.0),
            r.range(-5.0, 45.0),
        )
    })
}

/// `n` points drawn by `point`, each with a random descriptor and octave (drawn after it).
pub fn scene_with(n: usize, seed: u64, mut point: impl FnMut(&mut Rng) -> Vector3<f64>) -> Scene {
    let mut r = Rng::new(seed);
    let mut sc = Scene {
        points: Vec::with_capacity(n),
        descs: Vec::with_capacity(n),
        octaves: Vec::with_capacity(n),
    };
    for _ in 0..n {
        sc.points.push(point(&mut r));
        let mut d = [0u8; 32];
        for b in d.iter_mut() {
            *b = r.u64() as u8;
        }
        sc.descs.push(d);
        sc.octaves.push((r.u64() % 4) as u8);
    }
    sc
}

/// Camera→world pose at frame `k`: forward along z with a lateral weave and some yaw/pitch.
pub fn gt_pose(k: usize) -> Isometry3<f64> {
    let t = k as f64 / 30.0;
    let pos = Vector3::new(0.6 * (1.3 * t).sin(), 0.1 * (2.1 * t).sin(), 3.0 * t);
    let rot = UnitQuaternion::from_euler_angles(
        0.03 * (1.7 * t).sin(),
        0.08 * (0.9 * t).sin(),
        0.02 * (1.1 * t).cos(),
    );
    Isometry3::from_parts(Translation3::from(pos), rot)
}

/// Features of the scene seen from `twc` (pixel noise σ = 0.5 px, 3 flipped bits).
pub fn render(sc: &Scene, cam: &Camera, twc: &Isometry3<f64>, rng: &mut Rng, out: &mut Features) {
    out.clear();
    let tcw = twc.inverse();
    for (i, p) in sc.points.iter().enumerate() {
        let pc = tcw * Point3::from(*p);
        if pc.z < 0.5 {
            continue;
        }
        let Some(px) = cam.project(&pc.coords) else {
            continue;
        };
        let noise = if std::env::var_os("SEER_SYNTH_NOISELESS").is_some() {
            0.0
        } else {
            0.5
        };
        let (x, y) = (px.x + noise * rng.gauss(), px.y + noise * rng.gauss());
        if !cam.in_image(&nalgebra::Point2::new(x, y), 2.0) {
            continue;
        }
        let mut d = sc.descs[i];
        for _ in 0..3 {
            let bit = (rng.u64() % 256) as usize;
            d[bit / 8] ^= 1 << (bit % 8);
        }
        out.keypoints.push(Keypoint {
            x: x as f32,
            y: y as f32,
            octave: sc.octaves[i],
            angle: 0.0,
            response: 1.0,
            size: 31.0,
        });
        out.descriptors.push(d);
    }
}

fn camera() -> Camera {
    Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)
}

/// ATE (RMS, after Sim(3) alignment) and RMS rotation error (degrees, of the rotation
/// relative to the first Ok frame: gauge-free, unlike a rotation after a position-only fit
/// on a nearly straight path) of (estimate, ground truth) pairs, and the GT path length.
fn errors(est: &[(Isometry3<f64>, Isometry3<f64>)]) -> (f64, f64, f64) {
    let e: Vec<Vector3<f64>> = est.iter().map(|(p, _)| p.translation.vector).collect();
    let g: Vec<Vector3<f64>> = est.iter().map(|(_, g)| g.translation.vector).collect();
    let (s, r, t) = umeyama(&e, &g);
    let mut se = 0.0;
    let mut re = 0.0;
    let (p0, g0) = est[0];
    for (k, (p, g)) in est.iter().enumerate() {
        let a = s * (r * p.translation.vector) + t;
        se += (a - g.translation.vector).norm_squared();
        let rel_e = p0.rotation.inverse() * p.rotation;
        let rel_g = g0.rotation.inverse() * g.rotation;
        re += (rel_e.inverse() * rel_g).angle().to_degrees().powi(2);
        if std::env::var_os("SEER_SLAM_DEBUG").is_some() {
            let (pe, pg) = if k > 0 {
                (est[k - 1].0, est[k - 1].1)
            } else {
                (*p, *g)
            };
            let rpe = ((pe.rotation.inverse() * p.rotation).inverse()
                * (pg.rotation.inverse() * g.rotation))
                .angle()
                .to_degrees();
            eprintln!(
                "pose {k}: rot err {:.3}°, rpe {rpe:.4}° pos err {:.4} est {:?} gt {:?}",
                (rel_e.inverse() * rel_g).angle().to_degrees(),
                (a - g.translation.vector).norm(),
                rel_e.scaled_axis().map(f64::to_degrees),
                rel_g.scaled_axis().map(f64::to_degrees)
            );
        }
    }
    let n = est.len() as f64;
    let path: f64 = g.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    ((se / n).sqrt(), (re / n).sqrt(), path)
}

/// A branch for `context` with the default config (not `for_context`'s), named after it. The
/// `unwrap`: a default config is valid, and a failure is the test failing.
fn default_branch(context: Context, cam: &Camera) -> SlamBranch {
    SlamBranch::new(
        context.name(),
        context,
        cam.clone(),
        BranchConfig::default(),
    )
    .unwrap()
}

#[test]
fn synthetic_sequence_tracks_ground_truth() {
    let cam = camera();
    let sc = scene(2000, 7);
    let mut rng = Rng::new(99);
    let mut b = default_branch(Context::Extra, &cam);
    let gray = opencv::core::Mat::default();
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    let mut est = Vec::new();
    let mut first_ok = None;
    const N: usize = 90;
    for k in 0..N {
        render(&sc, &cam, &gt_pose(k), &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        if out.state == TrackingState::Ok && std::env::var_os("SEER_SLAM_DEBUG").is_some() {
            let tcw = out.pose.unwrap().inverse();
            let mut err = 0.0;
            for tp in &out.tracked {
                let px = cam.project(&(tcw * tp.point).coords).unwrap();
                err += ((px.x - tp.px.x as f64).powi(2) + (px.y - tp.px.y as f64).powi(2)).sqrt();
            }
            eprintln!(
                "frame {k}: {} tracked, mean reproj {:.3} px",
                out.tracked.len(),
                err / out.tracked.len().max(1) as f64
            );
        }
        if out.state == TrackingState::Ok {
            first_ok.get_or_insert(k);
            est.push((out.pose.unwrap(), gt_pose(k)));
        }
    }
    if std::env::var_os("SEER_SLAM_DEBUG").is_some() {
        let mut e = Vec::new();
        let mut g = Vec::new();
        for p in b.map().points.values() {
            let best = sc
                .descs
                .iter()
                .enumerate()
                .min_by_key(|(_, d)| crate::slam::frame::hamming(d, &p.descriptor))
                .unwrap();
            if crate::slam::frame::hamming(best.1, &p.descriptor) < 30 {
                e.push(p.pos);
                g.push(sc.points[best.0]);
            }
        }
        let (s, r, t) = umeyama(&e, &g);
        let mut errs: Vec<(f64, Vector3<f64>)> = e
            .iter()
            .zip(&g)
            .map(|(a, b)| ((s * r * a + t - b).norm(), *b))
            .collect();
        errs.sort_by(|a, b| a.0.total_cmp(&b.0));
        eprintln!(
            "map vs gt: {} points, median err {:.3} m, p90 {:.3}, max {:.3} at {:?}",
            errs.len(),
            errs[errs.len() / 2].0,
            errs[errs.len() * 9 / 10].0,
            errs.last().unwrap().0,
            errs.last().unwrap().1
        );
        let ra = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix(&r));
        {
            let gtcw = gt_pose(N - 1).inverse();
            let (mut e_assoc, mut e_aligned, mut n) = (0.0, 0.0, 0);
            for tp in &out.tracked {
                let mp = b
                    .map()
                    .points
                    .values()
                    .find(|p| (p.pos - tp.point.coords).norm() < 1e-12)
                    .unwrap();
                let best = sc
                    .descs
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, d)| crate::slam::frame::hamming(d, &mp.descriptor))
                    .unwrap()
                    .0;
                let px = cam.project(&(gtcw * Point3::from(sc.points[best])).coords);
                let pa = cam.project(&(gtcw * Point3::from(s * r * mp.pos + t)).coords);
                if let (Some(px), Some(pa)) = (px, pa) {
                    e_assoc +=
                        ((px.x - tp.px.x as f64).powi(2) + (px.y - tp.px.y as f64).powi(2)).sqrt();
                    e_aligned +=
                        ((pa.x - tp.px.x as f64).powi(2) + (pa.y - tp.px.y as f64).powi(2)).sqrt();
                    n += 1;
                }
            }
            let pe = out.pose.unwrap();
            for tp in out.tracked.iter().take(3) {
                let xe = pe.inverse() * tp.point;
                let xg = gtcw * Point3::from(s * r * tp.point.coords + t);
                eprintln!(
                    "  X_c est·s {:?} vs gt {:?}",
                    (xe.coords * s).as_slice(),
                    xg.coords.as_slice()
                );
            }
            let gt_in_est = Isometry3::from_parts(
                Translation3::from(r.transpose() * (gt_pose(N - 1).translation.vector - t) / s),
                ra.inverse() * gt_pose(N - 1).rotation,
            );
            eprintln!("  est pose {:?}\n  gt in est frame {:?}", pe, gt_in_est);
            eprintln!("last frame: GT point of each tracked descriptor reprojects at {:.3} px; aligned map point at {:.3} px (n={n}); aligned est centre err {:.4}, rot err {:.3}°", e_assoc / n as f64, e_aligned / n as f64, (s * r * pe.translation.vector + t - gt_pose(N - 1).translation.vector).norm(), ((ra * pe.rotation).inverse() * gt_pose(N - 1).rotation).angle().to_degrees());
        }
        for (i, (pe, pg)) in est.iter().enumerate() {
            if i % 5 == 0 {
                eprintln!(
                    "pose {i}: abs rot err via map alignment {:.3}°",
                    ((ra * pe.rotation).inverse() * pg.rotation)
                        .angle()
                        .to_degrees()
                );
            }
        }
        for (k, kf) in b.map().keyframes.iter() {
            let c = s * r * kf.center() + t;
            let tk = (kf.t_ns / 33_333_333) as usize;
            eprintln!(
                "kf {k} frame {tk}: centre err {:.4}",
                (c - gt_pose(tk).translation.vector).norm()
            );
        }
    }
    let (ate, rot, path) = errors(&est);
    eprintln!(
        "synthetic: {} features/frame, first Ok at frame {:?}, {} / {N} Ok, ATE {ate:.4} m ({:.3} % of {path:.1} m), rot RMS {rot:.3}°, stats {:?}, points {}",
        f.len(),
        first_ok,
        est.len(),
        100.0 * ate / path,
        b.stats(),
        b.map().points.len()
    );
    let first_ok = first_ok.expect("never initialised");
    assert!(first_ok <= 10, "initialised at frame {first_ok}");
    assert_eq!(est.len(), N - first_ok, "frames lost after initialisation");
    assert!(ate / path < 0.01, "ATE {ate} over path {path}");
    // The goal for the cabin branch: ≤ 0.3° RMS.
    assert!(rot < 0.3, "rotation RMS {rot}°");
}

#[test]
fn lost_branch_relocalises_when_revisiting() {
    let cam = camera();
    let sc = scene(2000, 11);
    let mut rng = Rng::new(5);
    let mut b = default_branch(Context::Extra, &cam);
    let gray = opencv::core::Mat::default();
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    let mut est = Vec::new();
    let mut states = Vec::new();
    // 0..50 drive; 50..56 covered lens (no features); 56..80 back at the poses of 20..44.
    for k in 0..80usize {
        let gt = if k < 50 {
            Some(gt_pose(k))
        } else if k < 56 {
            None
        } else {
            Some(gt_pose(k - 36))
        };
        match gt {
            Some(g) => render(&sc, &cam, &g, &mut rng, &mut f),
            None => f.clear(),
        }
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        states.push((out.state, out.map_id));
        if let (TrackingState::Ok, Some(g)) = (out.state, gt) {
            est.push((out.pose.unwrap(), g));
        }
        if gt.is_none() {
            assert!(
                out.pose.is_none(),
                "a pose was reported without features at frame {k}"
            );
        }
    }
    let (ate, rot, path) = errors(&est);
    eprintln!(
        "reloc: states {:?}, ATE {ate:.4} ({:.3} %), rot {rot:.3}°, stats {:?}",
        states.iter().map(|s| s.0).collect::<Vec<_>>(),
        100.0 * ate / path,
        b.stats()
    );
    assert!(
        states[50..56].iter().all(|s| s.0 == TrackingState::Lost),
        "not lost under a covered lens"
    );
    let back = (56..80)
        .find(|&k| states[k].0 == TrackingState::Ok)
        .expect("never relocalised");
    assert!(back <= 60, "relocalised only at frame {back}");
    assert!(
        states[back..]
            .iter()
            .all(|s| s.0 == TrackingState::Ok && s.1 == states[0].1.max(states[49].1)),
        "lost again or new map after relocalisation"
    );
    assert_eq!(b.stats().relocalisations, 1);
    assert!(
        ate / path < 0.02,
        "ATE after relocalisation {ate} over {path}"
    );
}

#[test]
fn bad_input_never_panics_nor_reports_invented_poses() {
    let cam = camera();
    let sc = scene(2000, 3);
    let mut rng = Rng::new(1);
    let mut b = default_branch(Context::Intra, &cam);
    let gray = opencv::core::Mat::default();
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    // Empty frames before anything.
    for k in 0..3 {
        b.track(k, &gray, &f, &mut out).unwrap();
        assert_eq!(out.state, TrackingState::NotInitialised);
        assert!(out.pose.is_none());
    }
    for k in 3..30usize {
        render(&sc, &cam, &gt_pose(k), &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
    }
    assert_eq!(out.state, TrackingState::Ok);
    // Same time again, then time going backwards: skipped, no pose.
    b.track(29 * 33_333_333, &gray, &f, &mut out).unwrap();
    assert!(out.pose.is_none());
    b.track(10, &gray, &f, &mut out).unwrap();
    assert!(out.pose.is_none());
    assert_eq!(b.stats().skipped, 2);
    // Garbage keypoints (NaN, far outside) and mismatched lengths.
    f.keypoints.push(Keypoint {
        x: f32::NAN,
        y: 3.0,
        ..Default::default()
    });
    f.keypoints.push(Keypoint {
        x: 1e9,
        y: -1e9,
        octave: 200,
        ..Default::default()
    });
    b.track(31 * 33_333_333, &gray, &f, &mut out).unwrap();
    // Covered lens: lost, no pose.
    f.clear();
    b.track(32 * 33_333_333, &gray, &f, &mut out).unwrap();
    assert_eq!(out.state, TrackingState::Lost);
    assert!(out.pose.is_none());
}

/// Tracking cost per frame at ≈ 1 000 features (run on demand, release):
/// `cargo test --release --lib slam::tests::synthetic::tracking_cost -- --ignored --nocapture`.
/// Measured twice: local mapping in `track` (`sync`), and on its worker as in real time
/// (`when_ready`: a keyframe frame then costs the tracking thread only the keyframe's
/// insertion). A third run adds the final-map re-solve (`final_pose_refinement_s`, on in
/// both branches' defaults at 10 s) with a 1 s delay, so that from frame 30 on each
/// frame also re-solves the frame tracked 1 s before: the re-solve's cost per frame is the
/// same at any delay (one pose-only solve on that frame's points), only when it starts
/// differs. Prints the median and the 90th percentile; asserts only that tracking held
/// (and, in the third run, that frames were re-solved).
#[test]
#[ignore = "timing measurement (release only); figures in issue 5's note, never a timed assertion"]
fn tracking_cost_at_1000_features() {
    use crate::slam::mapping_thread::LocalMappingMode;
    for (mode, refine_s) in [
        (LocalMappingMode::Sync, 0.0),
        (LocalMappingMode::WhenReady, 0.0),
        (LocalMappingMode::WhenReady, 1.0),
    ] {
        let cam = camera();
        let sc = scene(2000, 7);
        let mut rng = Rng::new(99);
        let cfg = BranchConfig {
            final_pose_refinement_s: refine_s,
            ..BranchConfig::default()
        };
        // The unwrap: the defaults with a positive refinement delay are valid.
        let mut b = SlamBranch::new("cost", Context::Extra, cam.clone(), cfg).unwrap();
        b.set_local_mapping(mode).unwrap();
        let gray = opencv::core::Mat::default();
        let mut f = Features::default();
        let mut out = TrackOutput::default();
        let mut all = Vec::new();
        let mut kf_frames = Vec::new();
        let mut nfeat = 0;
        for k in 0..90usize {
            render(&sc, &cam, &gt_pose(k), &mut rng, &mut f);
            nfeat += f.len();
            let kfs = b.stats().keyframes;
            let t0 = std::time::Instant::now();
            b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            if out.state == TrackingState::Ok {
                if b.stats().keyframes > kfs {
                    kf_frames.push(dt);
                } else {
                    all.push(dt);
                }
            }
        }
        all.sort_by(f64::total_cmp);
        kf_frames.sort_by(f64::total_cmp);
        let refined = b.final_traj.refined();
        eprintln!(
            "tracking cost ({mode:?} local mapping, final-map re-solve after {refine_s} s: {refined} frames re-solved): {:.0} features/frame; frames without keyframe: median {:.2} ms, p90 {:.2} ms (n={}); keyframe frames: median {:.2} ms, max {:.2} ms (n={})",
            nfeat as f64 / 90.0,
            all[all.len() / 2],
            all[all.len() * 9 / 10],
            all.len(),
            kf_frames.get(kf_frames.len() / 2).copied().unwrap_or(0.0),
            kf_frames.last().copied().unwrap_or(0.0),
            kf_frames.len()
        );
        assert!(all.len() + kf_frames.len() >= 80, "{mode:?}");
        assert!(
            refine_s == 0.0 || refined >= 40,
            "{refined} frames re-solved"
        );
    }
}

/// Runs the corridor for 90 frames with `fuse_points` on or off (otherwise the world
/// branch's defaults) and returns (Ok frames, ATE % of path, map points, map points that
/// duplicate another: each map point is the scene point with the nearest descriptor, and a
/// scene point held by k map points counts k − 1).
fn corridor_with_fusion(fuse: bool) -> (usize, f64, usize, usize) {
    let cam = camera();
    let sc = scene(2000, 7);
    let mut rng = Rng::new(99);
    let cfg = BranchConfig {
        fuse_points: fuse,
        ..BranchConfig::for_context(Context::Extra)
    };
    // The unwrap: the world defaults with one flag changed are valid; a failure fails the test.
    let mut b = SlamBranch::new("fuse", Context::Extra, cam.clone(), cfg).unwrap();
    let est: Vec<_> = track_sequence(&mut b, &sc, &cam, 90, gt_pose, &mut rng)
        .into_iter()
        .filter_map(|(s, p, g)| p.filter(|_| s == TrackingState::Ok).map(|p| (p, g)))
        .collect();
    let (ate, _, len) = errors(&est);
    let mut held = vec![0usize; sc.descs.len()];
    let map = b.map();
    for p in map.points.values() {
        // The scene's descriptors are random: the nearest is the point's own (3 bits
        // flipped per observation), any other ~128 bits away.
        if let Some((i, _)) = sc
            .descs
            .iter()
            .enumerate()
            .map(|(i, d)| (i, crate::slam::frame::hamming(d, &p.descriptor)))
            .filter(|&(_, h)| h < 40)
            .min_by_key(|&(_, h)| h)
        {
            held[i] += 1;
        }
    }
    let dup = held.iter().map(|&k| k.saturating_sub(1)).sum();
    (est.len(), 100.0 * ate / len, map.points.len(), dup)
}

#[test]
fn point_fusion_merges_duplicated_points() {
    let (ok_off, ate_off, n_off, dup_off) = corridor_with_fusion(false);
    let (ok_on, ate_on, n_on, dup_on) = corridor_with_fusion(true);
    eprintln!(
        "fusion off: {ok_off} Ok, ATE {ate_off:.2} %, {n_off} points, {dup_off} duplicates; \
         on: {ok_on} Ok, ATE {ate_on:.2} %, {n_on} points, {dup_on} duplicates"
    );
    assert!(
        ok_off >= 80 && ok_on >= 80,
        "tracking held: {ok_off} / {ok_on} Ok frames"
    );
    // Without fusion a point re-triangulated by a later keyframe lives on twice.
    assert!(
        dup_off > 0,
        "the corridor should duplicate points without fusion"
    );
    // Measured: 32 → 13. Some stay: a point that was never in a fused keyframe's view.
    assert!(
        5 * dup_on <= 3 * dup_off,
        "fusion should merge at least 40 % of the duplicates: {dup_on} vs {dup_off}"
    );
    assert!(ate_on < 1.0, "ATE with fusion {ate_on:.2} % of path");
}

/// Keyframes a branch inserts while the camera, after initialising on the forward path,
/// stops and turns in place (0.25° per frame for 60 frames, no translation), counted from
/// the 20th frame of the turn (a keyframe early in the turn still has the path's baseline
/// to its reference keyframe, inserted before the stop: with the baseline rule the last
/// one comes 16 frames into the turn), and the RMS rotation error (relative to the first
/// Ok frame) over the whole run.
fn keyframes_while_turning_in_place(min_baseline_ratio: f64) -> (u64, f64) {
    let cam = camera();
    let sc = scene(2000, 7);
    let mut rng = Rng::new(3);
    let cfg = BranchConfig {
        keyframe_min_baseline_ratio: min_baseline_ratio,
        ..BranchConfig::default()
    };
    // The unwrap: a default config with a valid ratio is valid; a failure fails the test.
    let mut b = SlamBranch::new("turn", Context::Intra, cam.clone(), cfg).unwrap();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    const MOVING: usize = 20;
    let stop = gt_pose(MOVING);
    let mut est = Vec::new();
    let mut kf_at_stop = None;
    for k in 0..MOVING + 60 {
        let twc = if k <= MOVING {
            gt_pose(k)
        } else {
            let yaw = ((k - MOVING) as f64 * 0.25).to_radians();
            stop * UnitQuaternion::from_euler_angles(0.0, yaw, 0.0)
        };
        render(&sc, &cam, &twc, &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        if k == MOVING + 20 {
            kf_at_stop = Some(b.stats().keyframes);
        }
        if out.state == TrackingState::Ok {
            // The unwrap: an Ok frame has a pose.
            est.push((out.pose.unwrap(), twc));
        }
    }
    assert_eq!(out.state, TrackingState::Ok, "lost while turning");
    let (_, rot, _) = errors(&est);
    // The unwrap: set at frame MOVING + 20, inside the loop.
    (b.stats().keyframes - kf_at_stop.unwrap(), rot)
}

#[test]
fn a_camera_turning_in_place_adds_no_keyframes_without_baseline() {
    let (kf_orb, rot_orb) = keyframes_while_turning_in_place(0.0);
    // The cabin's setting: the triangulation limit.
    let (kf_rule, rot_rule) = keyframes_while_turning_in_place(
        crate::slam::local_mapping::triangulation::MIN_BASELINE_RATIO,
    );
    eprintln!(
        "turning in place: ORB-SLAM's rules {kf_orb} keyframes (rotation {rot_orb:.3}°), \
         with the baseline rule {kf_rule} ({rot_rule:.3}°)"
    );
    assert!(
        kf_orb >= 2,
        "the turn should trigger ORB-SLAM's rules: {kf_orb}"
    );
    assert_eq!(kf_rule, 0, "keyframes without baseline");
    assert!(rot_rule < 0.3, "rotation RMS {rot_rule}°");
}

/// Frame at which a branch with `init_max_heading_deg = max_heading` first reports Ok over
/// 40 frames of the corridor, the camera moving `sideways` (along its x axis, 2 m/s) or
/// forward (`gt_pose`).
fn first_ok_frame(max_heading: f64, sideways: bool) -> Option<usize> {
    let cam = camera();
    let sc = scene(2000, 7);
    let mut rng = Rng::new(5);
    let cfg = BranchConfig {
        init_max_heading_deg: max_heading,
        ..BranchConfig::default()
    };
    // The unwrap: a default config with a heading in [0, 90] is valid; a failure fails the
    // test.
    let mut b = SlamBranch::new("heading", Context::Extra, cam.clone(), cfg).unwrap();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    for k in 0..40 {
        let twc = if sideways {
            Isometry3::from_parts(
                Translation3::new(2.0 * k as f64 / 30.0, 0.0, 0.0),
                UnitQuaternion::identity(),
            )
        } else {
            gt_pose(k)
        };
        render(&sc, &cam, &twc, &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        if out.state == TrackingState::Ok {
            return Some(k);
        }
    }
    None
}

#[test]
fn initialisation_heading_check_rejects_sideways_motion_only() {
    // Without the check, sideways motion initialises (a well-posed two-view problem).
    let free = first_ok_frame(0.0, true);
    assert!(free.is_some_and(|k| k < 15), "sideways, no check: {free:?}");
    // With it, the same motion never does: 90° off the optical axis.
    assert_eq!(first_ok_frame(45.0, true), None);
    // Forward motion (the weave and yaw keep it within 20° of the axis) initialises as
    // without the check.
    let fwd = first_ok_frame(45.0, false);
    assert!(
        fwd.is_some() && fwd == first_ok_frame(0.0, false),
        "forward: {fwd:?}"
    );
}

/// A cabin: points 0.6–2 m in front of the camera, spread over the view.
fn cabin_scene(n: usize, seed: u64) -> Scene {
    scene_with(n, seed, |r| {
        let z = r.range(0.6, 2.0);
        Vector3::new(r.range(-1.2, 1.2) * z, r.range(-0.9, 0.9) * z, z)
    })
}

/// A head in the cabin: for 30 frames turning about its centre (no parallax to initialise
/// on) by 1.5°/frame about the vertical and 0.1°/frame about the horizontal axis, far
/// enough (45°) that the initialisation's reference frame is replaced on the way; then
/// translating 4 mm/frame while turning 0.2°/frame.
fn head_pose(k: usize) -> Isometry3<f64> {
    let slow = k.min(30) as f64;
    let fast = k.saturating_sub(30) as f64;
    let t = Vector3::new(0.004 * fast, 0.001 * fast, 0.0);
    let rot = UnitQuaternion::from_euler_angles(
        (0.1 * k as f64).to_radians(),
        (1.5 * slow + 0.2 * fast).to_radians(),
        0.0,
    );
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// The cabin branch for the head motion, with or without rotation-only tracking. ORB-SLAM's
/// initial parallax: the cabin's 0.5° can take noise under a pure rotation for parallax (an
/// essential matrix initialised frame 4 of this motion).
fn head_branch(cam: &Camera, rotation_only: bool) -> SlamBranch {
    let cfg = BranchConfig {
        rotation_only_before_init: rotation_only,
        init_min_parallax_deg: 1.0,
        // The map at full parallax only (a provisional one: `a_provisional_cabin_map_…`).
        init_provisional_parallax_deg: 0.0,
        ..BranchConfig::for_context(Context::Intra)
    };
    // The unwrap: the cabin's defaults are valid; a failure fails the test.
    SlamBranch::new("cabin", Context::Intra, cam.clone(), cfg).unwrap()
}

/// State, pose and ground truth of each frame, frame by frame.
type Run = Vec<(TrackingState, Option<Isometry3<f64>>, Isometry3<f64>)>;

/// Tracks `frames` frames of `sc` seen from `pose(k)` (30 FPS) with `b`.
fn track_sequence(
    b: &mut SlamBranch,
    sc: &Scene,
    cam: &Camera,
    frames: usize,
    pose: impl Fn(usize) -> Isometry3<f64>,
    rng: &mut Rng,
) -> Run {
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    let mut v = Vec::with_capacity(frames);
    for k in 0..frames {
        let twc = pose(k);
        render(sc, cam, &twc, rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        v.push((out.state, out.pose, twc));
    }
    v
}

/// States, poses and the ground truth of a branch on the head motion (60 frames).
fn run_head(rotation_only: bool) -> Run {
    let cam = camera();
    let sc = cabin_scene(700, 11);
    let mut rng = Rng::new(13);
    let mut b = head_branch(&cam, rotation_only);
    track_sequence(&mut b, &sc, &cam, 60, head_pose, &mut rng)
}

#[test]
fn rotation_only_poses_before_the_map_share_its_frame() {
    let with = run_head(true);
    let without = run_head(false);
    // Without it, nothing before the map; the map needs the parallax of the fast part.
    let first_ok = without.iter().position(|s| s.0 == TrackingState::Ok);
    assert!(
        first_ok.is_some_and(|k| k > 30),
        "initialised at {first_ok:?}"
    );
    assert!(without[..30].iter().all(|s| s.1.is_none()));
    // With it: a rotation-only pose from the first frame, and the same map later.
    assert!(
        with[..30]
            .iter()
            .all(|s| s.0 == TrackingState::RotationOnly && s.1.is_some()),
        "{:?}",
        with[..30].iter().map(|s| s.0).collect::<Vec<_>>()
    );
    assert_eq!(
        with.iter().position(|s| s.0 == TrackingState::Ok),
        first_ok,
        "the map starts where it did without"
    );
    // Every pose (rotation-only or not) in one frame, the first camera's: its rotation
    // against the ground truth relative to frame 0.
    let err = |(_, p, g): &(TrackingState, Option<Isometry3<f64>>, Isometry3<f64>)| {
        let p = p.expect("a pose");
        (p.rotation.inverse() * g.rotation).angle().to_degrees()
    };
    let worst_rot = with[..30].iter().map(err).fold(0.0, f64::max);
    assert!(worst_rot < 0.3, "rotation-only error {worst_rot}°");
    // The map's first poses continue in the chain's frame: its two-view start on this
    // sparse cabin is 2–3° off (and drifts after; not this test's business), where a map
    // left in the last reference's frame is off by the 30° the head turned since the
    // chain's origin (measured: 32.8° with the map at the last reference).
    let first_mapped = with
        .iter()
        .filter(|s| s.0 == TrackingState::Ok)
        .take(5)
        .map(err)
        .fold(0.0, f64::max);
    assert!(
        first_mapped < 5.0,
        "mapped error {first_mapped}° (frame of the chain lost?)"
    );
    // Rotation-only poses keep the centre at the origin.
    assert!(with[..30]
        .iter()
        .all(|s| s.1.is_some_and(|p| p.translation.vector.norm() < 1e-12)));
}

#[test]
fn rotation_only_bad_input_reports_no_invented_pose() {
    let cam = camera();
    let sc = cabin_scene(700, 11);
    let mut rng = Rng::new(13);
    let mut b = head_branch(&cam, true);
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    let t = |k: usize| k as i64 * 33_333_333;
    // No features: no chain, no pose.
    b.track(t(0), &gray, &f, &mut out).unwrap();
    assert_eq!(out.state, TrackingState::NotInitialised);
    assert!(out.pose.is_none());
    for k in 1..6 {
        render(&sc, &cam, &head_pose(k), &mut rng, &mut f);
        b.track(t(k), &gray, &f, &mut out).unwrap();
    }
    assert_eq!(out.state, TrackingState::RotationOnly);
    assert!(out.pose.is_some());
    // Same time again, then time going backwards: skipped, no pose.
    b.track(t(5), &gray, &f, &mut out).unwrap();
    assert!(out.pose.is_none());
    b.track(t(2), &gray, &f, &mut out).unwrap();
    assert!(out.pose.is_none());
    assert_eq!(b.stats().skipped, 2);
    // Garbage keypoints among good ones: a pose still (or none), never a panic nor a NaN.
    render(&sc, &cam, &head_pose(6), &mut rng, &mut f);
    f.keypoints[0].x = f32::NAN;
    f.keypoints[1].x = 1e9;
    f.keypoints[1].octave = 200;
    b.track(t(6), &gray, &f, &mut out).unwrap();
    if let Some(p) = out.pose {
        assert!(p.rotation.coords.iter().all(|c| c.is_finite()), "{p:?}");
    }
    // Covered lens before the map: the chain ends, no pose; the next chain is a new map.
    f.clear();
    b.track(t(7), &gray, &f, &mut out).unwrap();
    assert_eq!(out.state, TrackingState::NotInitialised);
    assert!(out.pose.is_none());
    assert_eq!(b.stats().new_maps, 1);
    // Features back: a new chain at its own origin.
    render(&sc, &cam, &head_pose(8), &mut rng, &mut f);
    b.track(t(8), &gray, &f, &mut out).unwrap();
    assert_eq!(out.state, TrackingState::RotationOnly);
    assert!(out.pose.is_some_and(|p| p.rotation.angle() < 1e-12));
}

/// A head that drifts 1.5 mm a frame sideways (0.5 mm down) while turning 0.3° a frame:
/// the cabin's parallax builds up slowly, so its first frames get rotation-only poses,
/// their centres held at the chain's origin.
fn drift_pose(k: usize) -> Isometry3<f64> {
    let k = k as f64;
    let t = Vector3::new(0.0015 * k, 0.0005 * k, 0.0);
    let rot = UnitQuaternion::from_euler_angles(0.0, (0.3 * k).to_radians(), 0.0);
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// The centre error of the cabin's final-map poses on the head drift, with or without
/// `final_pose_refinement_s`: the RMS error of the frames before the map over the RMS of
/// their true displacement from frame 0 (after a Sim(3) fit of all frames), and the first
/// mapped frame.
fn drift_pre_map_error(refine: bool) -> (f64, usize) {
    let (mut b, _, first_ok) = drift_run(BranchConfig {
        init_min_parallax_deg: 1.0,
        init_provisional_parallax_deg: 0.0,
        final_pose_refinement_s: if refine { 3.0 } else { 0.0 },
        ..BranchConfig::for_context(Context::Intra)
    });
    let err = final_centre_error(&mut b, drift_pose, |k| k > 0 && k < first_ok);
    (err, first_ok)
}

/// The cabin branch of `cfg` on 90 frames of the head drift: the branch, its run and the
/// first frame tracked on a map.
fn drift_run(cfg: BranchConfig) -> (SlamBranch, Run, usize) {
    let (cam, sc, mut rng, mut b) = drift_branch(cfg);
    let run = track_sequence(&mut b, &sc, &cam, 90, drift_pose, &mut rng);
    let first_ok = run
        .iter()
        .position(|s| s.0 == TrackingState::Ok)
        .expect("the map initialises");
    (b, run, first_ok)
}

/// The camera, cabin, noise and cabin branch (config `cfg`) of the head drift.
fn drift_branch(cfg: BranchConfig) -> (Camera, Scene, Rng, SlamBranch) {
    let cam = camera();
    // The unwrap: the cabin's defaults with the callers' changes are valid; a failure fails
    // the test.
    let b = SlamBranch::new("cabin", Context::Intra, cam.clone(), cfg).unwrap();
    (cam, cabin_scene(700, 11), Rng::new(17), b)
}

/// `drift_branch` with a provisional map from 0.5° of parallax and the full map at 1°, so a
/// few drift frames lie between the two.
fn provisional_drift_branch() -> (Camera, Scene, Rng, SlamBranch) {
    drift_branch(BranchConfig {
        init_min_parallax_deg: 1.0,
        init_provisional_parallax_deg: 0.5,
        ..BranchConfig::for_context(Context::Intra)
    })
}

/// The RMS centre error of `b`'s final-map trajectory at the frames `keep` admits, after a
/// Sim(3) fit of all its frames to `pose`, over the RMS of their true displacement from
/// frame 0.
fn final_centre_error(
    b: &mut SlamBranch,
    pose: impl Fn(usize) -> Isometry3<f64>,
    keep: impl Fn(usize) -> bool,
) -> f64 {
    let traj = b.final_trajectory().expect("a final trajectory");
    assert!(
        traj.stamps.windows(2).all(|w| w[0] < w[1]),
        "one final pose per frame, in time order"
    );
    let pairs: Vec<(usize, Isometry3<f64>)> = traj
        .stamps
        .iter()
        .zip(&traj.poses)
        .map(|(t, p)| ((t / 0.033_333_333).round() as usize, *p))
        .collect();
    let e: Vec<Vector3<f64>> = pairs.iter().map(|(_, p)| p.translation.vector).collect();
    let g: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|(k, _)| pose(*k).translation.vector)
        .collect();
    let (s, r, t) = umeyama(&e, &g);
    let (mut err, mut moved) = (0.0, 0.0);
    for ((k, _), (e, g)) in pairs.iter().zip(e.iter().zip(&g)) {
        if keep(*k) {
            err += (s * (r * e) + t - g).norm_squared();
            moved += (g - pose(0).translation.vector).norm_squared();
        }
    }
    (err / moved.max(1e-30)).sqrt()
}

#[test]
fn rotation_only_frames_are_re_solved_on_the_final_map() {
    let (refined, first_ok) = drift_pre_map_error(true);
    let (kept, first_ok_kept) = drift_pre_map_error(false);
    assert_eq!(first_ok, first_ok_kept, "the same run online");
    assert!(
        first_ok > 5,
        "rotation-only frames first (map at {first_ok})"
    );
    // Kept at the origin, their error is their displacement (measured: 1.08, the map at
    // frame 11); re-solved on the map's points they follow the head (measured: 0.11).
    assert!(kept > 0.8, "without the re-solve {kept}");
    assert!(refined < 0.3, "re-solved {refined} (without {kept})");
}

/// The cabin on the head drift (initial parallax 1°, as `drift_pre_map_error`) with a
/// provisional map from `provisional_deg` (0: none): the first frame tracked on a map, the
/// branch's counters, the final-map trajectory's centre error over every frame
/// (`final_centre_error`) and the rotation error (°) of the online poses, worst frame.
fn drift_provisional(provisional_deg: f64) -> (usize, crate::slam::BranchStats, f64, f64) {
    let (mut b, run, first_ok) = drift_run(BranchConfig {
        init_min_parallax_deg: 1.0,
        init_provisional_parallax_deg: provisional_deg,
        ..BranchConfig::for_context(Context::Intra)
    });
    let worst_rot = run
        .iter()
        .filter_map(|(_, p, g)| p.map(|p| (p.rotation.inverse() * g.rotation).angle()))
        .fold(0.0, f64::max)
        .to_degrees();
    let err = final_centre_error(&mut b, drift_pose, |k| k > 0);
    (first_ok, b.stats().clone(), err, worst_rot)
}

#[test]
fn a_provisional_cabin_map_starts_early_and_is_rebuilt_at_full_parallax() {
    let (first_full, stats_full, err_full, rot_full) = drift_provisional(0.0);
    let (first_prov, stats_prov, err_prov, rot_prov) = drift_provisional(0.5);
    // Without it, no map before the full parallax and nothing to rebuild.
    assert_eq!(
        stats_full.provisional_rebuilt + stats_full.provisional_dropped,
        0
    );
    // With it, the map starts earlier and is rebuilt once, on the same reference.
    assert!(
        first_prov < first_full,
        "provisional map at {first_prov}, full parallax at {first_full}"
    );
    assert_eq!(
        (
            stats_prov.provisional_rebuilt,
            stats_prov.provisional_dropped
        ),
        (1, 0),
        "{stats_prov:?}"
    );
    // The rebuilt map gives the whole trajectory, the frames tracked on the provisional map
    // included, the accuracy of a map started at full parallax (measured: 0.0062 with,
    // 0.0060 without; the provisional map kept instead, 0.0063).
    assert!(
        err_prov < 1.5 * err_full + 0.001,
        "final-map error {err_prov} with, {err_full} without"
    );
    // Online, the frames after the rebuild track on the full-parallax map (worst rotation
    // error measured: 0.24° with, 0.28° without; the provisional map kept instead, 0.67°).
    assert!(
        rot_prov < 0.4 && rot_full < 0.4,
        "online rotation {rot_prov}° with, {rot_full}° without"
    );
}

#[test]
fn a_provisional_map_reports_the_rotation_only_pose_beside_its_own() {
    let (cam, sc, mut rng, mut b) = provisional_drift_branch();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    let (mut provisional, mut measured, mut worst) = (0, 0, 0.0f64);
    let mut rebuilt_at = None;
    for k in 0..60 {
        render(&sc, &cam, &drift_pose(k), &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        if out.provisional {
            assert_eq!(out.state, TrackingState::Ok);
            assert!(rebuilt_at.is_none(), "provisional again after the rebuild");
            // The map's first frame has the rotation-only pose measured before the map was
            // built: without it the world's cabin factors miss that frame.
            assert!(
                provisional > 0 || out.rotation_only.is_some(),
                "no rotation-only pose on the provisional map's first frame {k}"
            );
            provisional += 1;
            if let Some(r) = out.rotation_only {
                // In the chain's frame (frame 0's camera), its centre at the origin.
                assert!(r.translation.vector.norm() < 1e-12);
                let e = (r.rotation.inverse() * drift_pose(k).rotation).angle();
                worst = worst.max(e.to_degrees());
                measured += 1;
            }
        } else {
            assert!(out.rotation_only.is_none());
            if provisional > 0 && rebuilt_at.is_none() {
                rebuilt_at = Some(k);
            }
        }
    }
    assert_eq!(b.stats().provisional_rebuilt, 1);
    assert!(
        provisional >= 3,
        "{provisional} provisional frames, rebuilt at {rebuilt_at:?}"
    );
    // The head drifts 1.5 mm a frame: the rotation-only model explains the matches on the
    // first provisional frames only (measured: 2 of 8, 0.28° off), then refuses them
    // (`rotation_only::MAX_RMS_PX`) and the frame has none.
    assert!(
        measured >= 1 && measured < provisional,
        "{measured} of {provisional}"
    );
    assert!(worst < 0.4, "rotation-only error {worst}°");
}

#[test]
fn a_provisional_map_that_never_reaches_full_parallax_is_dropped_for_a_new_map() {
    // The head drifts until the provisional map starts, then holds still: the parallax with
    // the reference never grows to the full 1°, and after `PROVISIONAL_WINDOW_S` (3 s) the
    // provisional map must go, for a new map, rather than stay built on 0.5°.
    let (cam, sc, mut rng, mut b) = provisional_drift_branch();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    let (mut held, mut first_map, mut dropped_at) = (None, None, None);
    for k in 0..160 {
        let pose = drift_pose(held.unwrap_or(k));
        render(&sc, &cam, &pose, &mut rng, &mut f);
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        if out.provisional && held.is_none() {
            held = Some(k);
            first_map = Some(out.map_id);
        }
        if let (Some(id), None) = (first_map, dropped_at) {
            if !out.provisional {
                assert_ne!(
                    out.map_id, id,
                    "frame {k}: left the provisional map, same id"
                );
                dropped_at = Some(k);
            }
        }
        if dropped_at.is_some() {
            // No pose of the dropped map is reported again.
            assert!(!out.provisional && out.rotation_only.is_none(), "frame {k}");
        }
    }
    let (held, dropped_at) = (
        held.expect("a provisional map"),
        dropped_at.expect("dropped"),
    );
    let s = b.stats();
    assert_eq!(
        (s.provisional_rebuilt, s.provisional_dropped),
        (0, 1),
        "{s:?}"
    );
    assert!(s.new_maps >= 1, "{s:?}");
    // Dropped once the window from the reference (before `held`) has passed, not before.
    let window = (crate::slam::provisional::PROVISIONAL_WINDOW_S / 0.033_333_333) as usize;
    assert!(
        dropped_at > held + window / 2 && dropped_at <= held + window + 1,
        "provisional from frame {held}, dropped at {dropped_at}"
    );
}

/// A head that translates 3 mm/frame (frames 0–29: the first map), turns in place by
/// 1.5°/frame (30–59; the lens covered at 40–42, long enough for a new map) and translates
/// again (60–: the new map's parallax).
fn glance_pose(k: usize) -> Isometry3<f64> {
    let moving = (k.min(30) + k.saturating_sub(60)) as f64;
    let turning = (k.clamp(30, 60) - 30) as f64;
    let t = Vector3::new(0.003 * moving, 0.001 * moving, 0.0);
    let rot =
        UnitQuaternion::from_euler_angles(0.0, (0.1 * moving + 1.5 * turning).to_radians(), 0.0);
    Isometry3::from_parts(Translation3::from(t), rot)
}

/// The glance with the lens covered at frames 40–42, with or without `new_map_continues`,
/// the head turned `jump_deg` further about the vertical while covered: the run and the
/// branch's counts of new and continued maps.
fn run_covered_glance(continues: bool, jump_deg: f64) -> (Run, u64, u64) {
    let cam = camera();
    let sc = cabin_scene(700, 11);
    let mut rng = Rng::new(13);
    let cfg = BranchConfig {
        init_min_parallax_deg: 1.0,
        new_map_after_s: 0.05,
        new_map_continues: continues,
        ..BranchConfig::for_context(Context::Intra)
    };
    // The unwrap: the cabin's defaults with these changes are valid; a failure fails the test.
    let mut b = SlamBranch::new("cabin", Context::Intra, cam.clone(), cfg).unwrap();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    let mut run = Vec::new();
    let jump = UnitQuaternion::from_euler_angles(0.0, jump_deg.to_radians(), 0.0);
    for k in 0..100 {
        let mut twc = glance_pose(k);
        if k >= 41 {
            twc.rotation *= jump;
        }
        render(&sc, &cam, &twc, &mut rng, &mut f);
        if (40..43).contains(&k) {
            f.clear();
        }
        b.track(k as i64 * 33_333_333, &gray, &f, &mut out).unwrap();
        run.push((out.state, out.pose, twc));
    }
    (run, b.stats().new_maps, b.stats().maps_continued)
}

#[test]
fn a_new_cabin_map_continues_the_lost_ones_frame() {
    // The error rotation of frame k against the ground truth; continuity: the error of
    // the new map's poses is the last tracked frame's.
    let err = |s: &(TrackingState, Option<Isometry3<f64>>, Isometry3<f64>)| {
        s.1.map(|p| p.rotation.inverse() * s.2.rotation)
    };
    let jumps = |run: &Run| -> (f64, f64) {
        let last = err(&run[39]).expect("frame 39 tracked");
        let jump = |s: &(TrackingState, Option<Isometry3<f64>>, Isometry3<f64>)| {
            err(s).map_or(0.0, |e| (last.inverse() * e).angle().to_degrees())
        };
        let rot_only = run[43..60]
            .iter()
            .filter(|s| s.0 == TrackingState::RotationOnly)
            .map(jump)
            .fold(0.0, f64::max);
        let mapped = run[60..]
            .iter()
            .filter(|s| s.0 == TrackingState::Ok)
            .take(10)
            .map(jump)
            .fold(0.0, f64::max);
        (rot_only, mapped)
    };
    let (with, new_maps, continued) = run_covered_glance(true, 0.0);
    assert_eq!((new_maps, continued), (1, 1));
    assert_eq!(with[39].0, TrackingState::Ok);
    assert!(
        with[40..43].iter().all(|s| s.1.is_none()),
        "no pose while covered"
    );
    assert!(
        with[60..].iter().any(|s| s.0 == TrackingState::Ok),
        "the new map initialises"
    );
    let (rot_only, mapped) = jumps(&with);
    // Measured: 0.04° (the bridge's rotation) / 0.78° (the young new map's own error);
    // 22.5° / 23.2° without.
    assert!(
        rot_only < 0.3,
        "rotation-only poses {rot_only}° from the lost map's frame"
    );
    assert!(
        mapped < 1.5,
        "the new map's poses {mapped}° from the lost map's frame"
    );
    // The unit goes on too: metres per map unit over the first map's last translating
    // frames and the new map's (after its first 10 frames, whose translation is still
    // settling: 2.5 m per unit against 1.3 on the first map, then 1.5).
    let unit = |run: &Run, a: usize, b: usize| {
        let (Some(pa), Some(pb)) = (run[a].1, run[b].1) else {
            return f64::NAN;
        };
        (run[b].2.translation.vector - run[a].2.translation.vector).norm()
            / (pb.translation.vector - pa.translation.vector).norm()
    };
    let first_new = 60
        + with[60..]
            .iter()
            .position(|s| s.0 == TrackingState::Ok)
            .unwrap_or(0);
    let ratio = unit(&with, first_new + 10, 99) / unit(&with, 20, 29);
    // Measured: 1.21 (the two maps' own scale drifts).
    assert!(
        (ratio - 1.0).abs() < 0.3,
        "unit ratio new / old map {ratio}"
    );
    // Without: the new map starts in its own frame, as far off as the head turned.
    let (without, new_maps, continued) = run_covered_glance(false, 0.0);
    assert_eq!((new_maps, continued), (1, 0));
    let (rot_only, mapped) = jumps(&without);
    assert!(
        rot_only > 10.0 && mapped > 10.0,
        "without continuing: {rot_only}° / {mapped}°"
    );
}

#[test]
fn a_new_cabin_map_starts_at_its_own_origin_when_the_view_changed_too_much() {
    // Turned 40° more while covered: the last tracked frame's features are out of the
    // matcher's window, no rotation is measured, and the next map starts at its own
    // origin, as without the option; nothing is invented.
    let (run, new_maps, continued) = run_covered_glance(true, 40.0);
    // Measured: two new maps (frame 42; frame 45, when the new rotation chain breaks).
    assert!(
        new_maps >= 1 && continued == 0,
        "{new_maps} new, {continued} continued"
    );
    assert!(
        run[40..43].iter().all(|s| s.1.is_none()),
        "no pose while covered"
    );
    let first = run[43..]
        .iter()
        .find_map(|s| s.1)
        .expect("a pose after the cover");
    assert!(
        first.rotation.angle() < 1e-12 && first.translation.vector.norm() < 1e-12,
        "the new chain's first pose is its origin: {first:?}"
    );
}

/// Camera→world pose at frame `k` of a fast straight drive (1 m a frame, 30 m/s) past far
/// scenery, with a small lateral weave.
fn far_drive_pose(k: usize) -> Isometry3<f64> {
    let t = k as f64 / 30.0;
    Isometry3::from_parts(
        Translation3::new(0.4 * (1.3 * t).sin(), 0.0, k as f64),
        UnitQuaternion::from_euler_angles(0.0, 0.02 * (0.9 * t).sin(), 0.0),
    )
}

/// Frames of the far drive in which the near scenery is hidden (a bus passing on the left
/// hid the near side of the road on the synthetic seed-8 highway).
const FAR_ONLY: std::ops::Range<usize> = 50..70;

/// The far drive's scenery: near (5–40 m) and far (300–1500 m) points, and the far ones
/// alone (`FAR_ONLY`).
fn far_drive_scenes() -> (Scene, Scene) {
    // Near scenery (5–40 m) builds a good map (metric with CAN); the far one (300–1500 m) alone barely
    // moves with a 1 m step.
    let full = scene_with(3000, 11, |r| {
        if r.uniform() < 0.7 {
            Vector3::new(r.range(-15.0, 15.0), r.range(-4.0, 3.0), r.range(5.0, 40.0))
        } else {
            Vector3::new(
                r.range(-400.0, 400.0),
                r.range(-30.0, 15.0),
                r.range(300.0, 1500.0),
            )
        }
    });
    let mut far = Scene {
        points: Vec::new(),
        descs: Vec::new(),
        octaves: Vec::new(),
    };
    for i in 0..full.points.len() {
        if full.points[i].z >= 300.0 {
            far.points.push(full.points[i]);
            far.descs.push(full.descs[i]);
            far.octaves.push(full.octaves[i]);
        }
    }
    (full, far)
}

/// The world branch with `cfg` on the far drive (CAN at `can_mps` when given): the
/// branch, and each step between consecutive tracked frames as `(frame, online step
/// length, true step length)`.
fn far_drive_steps(
    cfg: BranchConfig,
    can_mps: Option<f64>,
) -> (SlamBranch, Vec<(usize, f64, f64)>) {
    let cam = camera();
    let (full, far) = far_drive_scenes();
    // The unwrap: the callers' configs are valid; a failure fails the test.
    let mut b = SlamBranch::new("extra", Context::Extra, cam.clone(), cfg).unwrap();
    let mut rng = Rng::new(5);
    let gray = opencv::core::Mat::default();
    let mut f = Features::default();
    let mut out = TrackOutput::default();
    let mut last: Option<(usize, Vector3<f64>)> = None;
    let mut steps = Vec::new();
    for k in 0..90 {
        let t_ns = k as i64 * 33_333_333;
        let sc = if FAR_ONLY.contains(&k) { &far } else { &full };
        render(sc, &cam, &far_drive_pose(k), &mut rng, &mut f);
        if let Some(v) = can_mps {
            b.observe_speed(t_ns, v);
        }
        // The unwrap: tracking a rendered frame returns no error; one fails the test.
        b.track(t_ns, &gray, &f, &mut out).unwrap();
        let pose = out.pose.filter(|_| out.state == TrackingState::Ok);
        if let (Some(p), Some((j, c))) = (pose, last) {
            if j + 1 == k {
                let gt = (far_drive_pose(k).translation.vector
                    - far_drive_pose(j).translation.vector)
                    .norm();
                steps.push((k, (p.translation.vector - c).norm(), gt));
            }
        }
        last = pose.map(|p| (k, p.translation.vector));
    }
    (b, steps)
}

/// Online step-length error (RMS, m, over `FAR_ONLY`) of a metric (`can_speed`) world
/// branch on the far drive, and the frames whose pose held a CAN step factor.
fn far_drive_step_error(can_tracking_prior: bool) -> (f64, u64) {
    let cfg = BranchConfig {
        metric_scale: crate::slam::MetricScale::CanSpeed,
        can_tracking_prior,
        ..BranchConfig::default()
    };
    let (b, steps) = far_drive_steps(cfg, Some(30.0));
    let far: Vec<f64> = steps
        .iter()
        .filter(|s| FAR_ONLY.contains(&s.0))
        .map(|s| s.1 - s.2)
        .collect();
    let n = far.len();
    assert!(b.is_metric(), "the map never took CAN's scale");
    assert!(n >= 15, "only {n} steps tracked on the far scenery");
    let se: f64 = far.iter().map(|e| e * e).sum();
    ((se / n as f64).sqrt(), b.stats().can_pose_priors)
}

#[test]
fn can_speed_holds_the_step_length_that_far_scenery_leaves_loose() {
    let (held, priors) = far_drive_step_error(true);
    let (loose, none) = far_drive_step_error(false);
    eprintln!("step error with the CAN factor {held:.3} m ({priors} frames), without {loose:.3} m");
    assert_eq!(none, 0, "a factor without can_tracking_prior");
    assert!(priors >= 60, "{priors} frames held a CAN step factor");
    // Measured: 0.08 m with it, 0.15 m without (σ of a 1 m step: 0.07 m).
    assert!(held < 0.1, "step error {held} m with the CAN factor");
    assert!(loose > 1.5 * held, "without: {loose} m, with: {held} m");
}

/// Online step jitter of a world branch without a metric scale on the far drive, with
/// `speed_tracking_prior_rel = rel`: the RMS change of the step length from one frame to
/// the next over frames 40–89 (after the near scenery's first map, through `FAR_ONLY` and
/// after it), relative to the mean step (the true step is 1 m a frame throughout); and the
/// frames whose pose held the factor.
fn far_drive_step_jitter(rel: f64) -> (f64, u64) {
    let cfg = BranchConfig {
        speed_tracking_prior_rel: rel,
        ..BranchConfig::default()
    };
    let (b, steps) = far_drive_steps(cfg, None);
    assert!(!b.is_metric());
    let pairs: Vec<(f64, f64)> = steps
        .windows(2)
        .filter(|w| w[0].0 + 1 == w[1].0 && w[1].0 > 40)
        .map(|w| (w[0].1, w[1].1))
        .collect();
    assert!(pairs.len() >= 40, "only {} consecutive steps", pairs.len());
    let mean = pairs.iter().map(|p| p.1).sum::<f64>() / pairs.len() as f64;
    let ms = pairs.iter().map(|(a, b)| (b - a).powi(2)).sum::<f64>() / pairs.len() as f64;
    (ms.sqrt() / mean, b.stats().speed_pose_priors)
}

#[test]
fn a_steady_speed_holds_the_step_that_far_scenery_leaves_loose_without_a_metric_scale() {
    let rel = BranchConfig::for_context(Context::Extra).speed_tracking_prior_rel;
    let (held, priors) = far_drive_step_jitter(rel);
    let (loose, none) = far_drive_step_jitter(0.0);
    eprintln!("step jitter with the speed factor {held:.4} ({priors} frames), without {loose:.4}");
    assert_eq!(none, 0, "a factor with speed_tracking_prior_rel = 0");
    assert!(priors >= 40, "{priors} frames held a speed factor");
    // Measured: 0.098 with it (σ 2 %), 0.207 without.
    assert!(held < 0.6 * loose, "with: {held}, without: {loose}");
}

/// The world branch without a metric scale driving straight down a long corridor, 0.2 m a
/// frame for 180 frames (the head's sway 5 cm each way), frame `k` stamped `t_ns(k)`, with
/// `speed_distance_prior_rel = rel` (the tracking factor off, to see these alone): the
/// distance factors its local BAs held, and its frames tracked.
fn corridor_distance_factors(t_ns: fn(usize) -> i64, rel: f64) -> (u64, u64) {
    let cam = camera();
    let sc = scene_with(5000, 21, |r| {
        Vector3::new(
            r.range(-12.0, 12.0),
            r.range(-4.0, 3.0),
            r.range(-5.0, 80.0),
        )
    });
    let mut rng = Rng::new(9);
    let cfg = BranchConfig {
        speed_distance_prior_rel: rel,
        ..BranchConfig::default()
    };
    // The unwrap: the config is valid; a failure fails the test.
    let mut b = SlamBranch::new("extra", Context::Extra, cam.clone(), cfg).unwrap();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    for k in 0..180 {
        let sway = 0.05 * (k as f64 / 30.0 * 1.3).sin();
        let pose = Isometry3::from_parts(
            Translation3::new(sway, 0.0, 0.2 * k as f64),
            gt_pose(k).rotation,
        );
        render(&sc, &cam, &pose, &mut rng, &mut f);
        // The unwrap: tracking a rendered frame returns no error; one fails the test.
        b.track(t_ns(k), &gray, &f, &mut out).unwrap();
    }
    assert!(!b.is_metric());
    (b.stats().distance_factors, b.stats().ok)
}

/// A car at a steady 6 m/s: a frame every 1/30 s.
fn steady_time(k: usize) -> i64 {
    k as i64 * 33_333_333
}

/// The same frames from a car braking at 0.5 m/s² from 6 m/s: frame `k` (0.2·k m along)
/// is reached at `t = (6 − √(36 − 0.2·k)) / 0.5` s (at 2.5 m/s by frame 149).
fn braking_time(k: usize) -> i64 {
    ((6.0 - (36.0 - 0.2 * k as f64).sqrt()) / 0.5 * 1e9) as i64
}

#[test]
fn steady_speed_distance_factors_enter_the_local_ba_only_while_the_speed_holds() {
    let rel = BranchConfig::for_context(Context::Extra).speed_distance_prior_rel;
    let (steady, ok_steady) = corridor_distance_factors(steady_time, rel);
    let (braking, ok_braking) = corridor_distance_factors(braking_time, rel);
    let (off, _) = corridor_distance_factors(steady_time, 0.0);
    eprintln!("distance factors: steady {steady}, braking {braking}, off {off}");
    assert!(
        ok_steady >= 160 && ok_braking >= 160,
        "{ok_steady} / {ok_braking} frames tracked"
    );
    // Measured: 7. Few: this map's unit drifts 6–9 % a second (the window's first third
    // 3–8 % faster than the window), so few windows pass the gate even at a steady speed.
    assert!(steady >= 5, "{steady} distance factors at a steady speed");
    // Braking, the first and last thirds of a second's window are 3–37 % off its speed: no
    // steady speed.
    assert_eq!(braking, 0, "distance factors while braking");
    assert_eq!(off, 0, "distance factors with speed_distance_prior_rel = 0");
}

/// The world branch (no metric scale) on the corridor for 8 s, CAN at the camera's 3 m/s
/// for the first 3 s and then at 300 m/s (a branch whose motion stops agreeing with the
/// car's, as when it follows the wrong context): the branch's stats.
fn self_check_run(new_map_after_failures: u32) -> crate::slam::BranchStats {
    let cam = camera();
    let sc = scene(3000, 21);
    let mut rng = Rng::new(9);
    let mut cfg = BranchConfig::default();
    cfg.self_check.new_map_after_failures = new_map_after_failures;
    // The unwrap: a default config is valid; a failure fails the test.
    let mut b = SlamBranch::new("extra", Context::Extra, cam.clone(), cfg).unwrap();
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    for k in 0..240 {
        let t_ns = k as i64 * 33_333_333;
        render(&sc, &cam, &gt_pose(k), &mut rng, &mut f);
        b.observe_speed(t_ns, if k < 90 { 3.0 } else { 300.0 });
        // The unwrap: tracking a rendered frame returns no error; one fails the test.
        b.track(t_ns, &gray, &f, &mut out).unwrap();
    }
    b.stats().clone()
}

#[test]
fn a_branch_that_keeps_failing_its_self_check_starts_a_new_map() {
    let kept = self_check_run(0);
    let renewed = self_check_run(3);
    eprintln!("self-check: never renewed {kept:?}\nrenewed after 3: {renewed:?}");
    // Without renewal the map fails every check from the change on (4–7 s).
    assert_eq!(kept.self_check_new_maps, 0);
    assert!(kept.self_check_failures >= 4, "{kept:?}");
    // With it: three failures, a new map, whose first window sets its unit, and no more.
    assert_eq!(renewed.self_check_new_maps, 1, "{renewed:?}");
    assert_eq!(renewed.self_check_failures, 3, "{renewed:?}");
    assert!(renewed.new_maps >= 1);
}

/// The head's yaw at frame `k` of the glance drive (radians): still for 30 frames, then a
/// glance to the left at 3° a frame (25°, held for 15 frames) and back, repeated.
fn glance_yaw(k: usize) -> f64 {
    let rate = 3f64.to_radians();
    let phase = k.saturating_sub(30) % 60;
    let out = (phase.min(8) as f64 + (phase as f64 - 8.0).clamp(0.0, 0.33)) * rate;
    let back =
        (phase.saturating_sub(23).min(8) as f64 + (phase as f64 - 31.0).clamp(0.0, 0.33)) * rate;
    out - back
}

/// The head's rotation (camera→car) at frame `k` of the glance drive: the yaw about the
/// camera's vertical axis and a slow nod.
fn glance_head(k: usize) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.01 * (0.2 * k as f64).sin(), glance_yaw(k), 0.0)
}

/// Online frame-to-frame rotation error (RMS, degrees) of the world branch over the glance
/// drive's frames (the corridor's car path, the head glancing), with the cabin branch's
/// rotations fed to it (the head's, 0.02° noise) and `cabin_tracking_prior_deg = sigma`;
/// also the frames tracked and those whose pose held the factor.
fn glance_drive(sigma: f64) -> (f64, usize, u64) {
    let cam = camera();
    // Few points (62–120 in view, 89 on average): the scenery holds one frame's rotation loosely, as the
    // far scenery through the windscreen does.
    let sc = scene(180, 7);
    let cfg = BranchConfig {
        cabin_tracking_prior_deg: sigma,
        ..BranchConfig::default()
    };
    let mut b = SlamBranch::new("extra", Context::Extra, cam.clone(), cfg).unwrap();
    let mut rng = Rng::new(3);
    let gray = opencv::core::Mat::default();
    let (mut f, mut out) = (Features::default(), TrackOutput::default());
    let mut last: Option<(usize, UnitQuaternion<f64>)> = None;
    let (mut se, mut n, mut ok) = (0.0, 0usize, 0usize);
    for k in 0..150 {
        let t_ns = k as i64 * 33_333_333;
        let head = glance_head(k);
        let twc = gt_pose(k) * Isometry3::from_parts(Default::default(), head);
        render(&sc, &cam, &twc, &mut rng, &mut f);
        let noise = UnitQuaternion::from_scaled_axis(
            Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * 0.02f64.to_radians(),
        );
        let cabin = Isometry3::from_parts(Default::default(), noise * head);
        b.observe_cabin_pose(t_ns, 0, &cabin);
        b.track(t_ns, &gray, &f, &mut out).unwrap();
        let pose = out.pose.filter(|_| out.state == TrackingState::Ok);
        if let Some(p) = pose {
            ok += 1;
            if let Some((j, r)) = last.filter(|(j, _)| j + 1 == k) {
                let gt =
                    (gt_pose(j).rotation * glance_head(j)).inverse() * (gt_pose(k).rotation * head);
                let est = r.inverse() * p.rotation;
                se += gt.angle_to(&est).to_degrees().powi(2);
                n += 1;
            }
        }
        last = pose.map(|p| (k, p.rotation));
    }
    assert!(n >= 100, "only {n} frame pairs tracked");
    ((se / n as f64).sqrt(), ok, b.stats().cabin_tracking_priors)
}

#[test]
fn the_cabins_rotation_steadies_the_world_through_glances() {
    let sigma = BranchConfig::for_context(Context::Extra).cabin_tracking_prior_deg;
    let (held, ok_held, priors) = glance_drive(sigma);
    let (loose, ok_loose, none) = glance_drive(0.0);
    eprintln!(
        "frame-to-frame rotation error with the cabin factor {held:.4}° ({ok_held} frames Ok, \
         {priors} with the factor), without {loose:.4}° ({ok_loose} Ok)"
    );
    assert_eq!(none, 0, "a factor with cabin_tracking_prior_deg = 0");
    assert!(
        priors >= 120,
        "{priors} frames held a cabin rotation factor"
    );
    assert!(
        ok_held >= ok_loose,
        "Ok frames {ok_held} with, {ok_loose} without"
    );
    // Measured: 0.043° with it (σ 0.1°), 0.061° without.
    assert!(held < 0.8 * loose, "with: {held}°, without: {loose}°");
}
