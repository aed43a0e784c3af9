//! Local mapping with the triangulation deferred to the mapping job (what the background
//! thread runs) against local mapping in place (`LocalMapper::process`): on a three-keyframe
//! map of a synthetic scene both create the same points, with the same ids, positions and
//! observations; with the local BA the map agrees to rounding. Also: a discarded job's
//! result never reaches the next job's caller, and a worker with discarded results shuts
//! down.

use super::*;
use crate::features::{Descriptor, Features, Keypoint};
use crate::slam::cabin_rotation_prior::CabinRotations;
use crate::slam::frame::Frame;
use crate::slam::mapping_thread::MappingThread;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::synth::rng::SplitMix64 as Rng;

fn camera() -> Camera {
    Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)
}

/// Scene points, three keyframes moving sideways, the first 35 % of the points already
/// mapped (seen by all three keyframes), covisibility set up.
fn three_keyframe_map() -> Map {
    let cam = camera();
    let pyramid = ScalePyramid::new(1.2, 8);
    let mut rng = Rng::new(0x2545_f491_4f6c_dd1d);
    let n = 900;
    let pts: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                rng.range(-1.0, 1.0) * 6.0,
                rng.range(-1.0, 1.0) * 4.0,
                6.0 + rng.next_f64() * 14.0,
            )
        })
        .collect();
    let descs: Vec<Descriptor> = (0..n)
        .map(|_| std::array::from_fn(|_| rng.next_u64() as u8))
        .collect();
    let octaves: Vec<u8> = (0..n).map(|_| (rng.next_u64() % 3) as u8).collect();
    let angles: Vec<f32> = (0..n).map(|_| (rng.next_f64() * 360.0) as f32).collect();
    let mut map = Map::new(0);
    let mut mp_of: Vec<Option<MpId>> = vec![None; n];
    for k in 0..3 {
        let tcw = Isometry3::from_parts(
            Translation3::new(-0.5 * k as f64, 0.02 * k as f64, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.01 * k as f64, 0.0),
        );
        let mut f = Features::default();
        let mut index_of = Vec::new();
        for (p, x) in pts.iter().enumerate() {
            let xc = tcw * nalgebra::Point3::from(*x);
            let Some(px) = cam.project(&xc.coords) else {
                continue;
            };
            let (u, v) = (
                px.x + 0.3 * rng.range(-1.0, 1.0),
                px.y + 0.3 * rng.range(-1.0, 1.0),
            );
            if !(0.0..640.0).contains(&u) || !(0.0..480.0).contains(&v) {
                continue;
            }
            let mut d = descs[p];
            let bit = rng.next_u64() % 256;
            d[(bit / 8) as usize] ^= 1 << (bit % 8);
            f.keypoints.push(Keypoint {
                x: u as f32,
                y: v as f32,
                octave: octaves[p],
                angle: angles[p],
                response: 1.0,
                size: 31.0,
            });
            f.descriptors.push(d);
            index_of.push(p);
        }
        let mut frame = Frame::default();
        frame.load(k as i64 * 100_000_000, &f, &cam);
        frame.tcw = tcw;
        for (i, &p) in index_of.iter().enumerate() {
            frame.points[i] = mp_of[p];
        }
        let kf = map.add_keyframe(&frame);
        if k == 0 {
            for (i, &p) in index_of.iter().enumerate() {
                if p * 100 < n * 35 {
                    mp_of[p] = map.add_point(pts[p], kf, i as u32);
                }
            }
        }
    }
    let ids: Vec<MpId> = map.points.keys().copied().collect();
    for mp in ids {
        map.update_normal_and_depth(mp, &pyramid);
        map.update_descriptor(mp);
    }
    for kf in 0..3 {
        map.update_connections(kf);
    }
    map
}

fn config(bundle_adjust: bool) -> LocalMappingConfig {
    LocalMappingConfig {
        triangulation_neighbours: 10,
        triangulation: Default::default(),
        local_window: 10,
        bundle_adjust,
        cull_keyframes: true,
        fuse: false,
        distance_prior: None,
        cabin_rotation_prior_rad: None,
    }
}

/// The map after local mapping of keyframe 2, in place or through a deferred job.
fn map_after(deferred: bool, bundle_adjust: bool) -> (Map, u64) {
    let cam = camera();
    let pyramid = ScalePyramid::new(1.2, 8);
    let mut map = three_keyframe_map();
    let mut mapper = LocalMapper::default();
    let cfg = config(bundle_adjust);
    let speed = SpeedLog::default();
    let cabin = CabinRotations::default();
    if deferred {
        let mut job = mapper
            .process_front(&mut map, 2, &cam, &pyramid, &cfg, &speed, &cabin, true)
            .expect("a job for a keyframe with neighbours");
        assert!(job.tri.as_ref().is_some_and(|t| !t.done));
        assert_eq!(job.ba.is_some(), bundle_adjust);
        let before = map.points.len();
        run_job(&cam, &pyramid, &mut job);
        // Nothing reaches the map until the job is applied.
        assert_eq!(map.points.len(), before);
        let mut new_kf_points = Vec::new();
        mapper.apply_job(&mut map, &mut job, &cam, &pyramid, &mut new_kf_points);
        assert!(!new_kf_points.is_empty());
        if !bundle_adjust {
            // (The BA may remove observations again.)
            for (i, mp) in &new_kf_points {
                assert_eq!(map.keyframes[&2].points[*i as usize], Some(*mp));
            }
        }
        mapper.process_back(&mut map, 2, &cfg);
    } else {
        mapper.process(&mut map, 2, &cam, &pyramid, &cfg, &speed, &cabin);
    }
    (map, mapper.created)
}

#[test]
fn deferred_triangulation_creates_the_points_of_in_place_triangulation() {
    let initial = three_keyframe_map().points.len();
    let (a, ca) = map_after(false, false);
    let (b, cb) = map_after(true, false);
    assert_eq!(ca, cb);
    assert!(ca > 100, "{ca} points created (from {initial})");
    assert_eq!(a.points.len(), b.points.len());
    for (id, p) in &a.points {
        let q = &b.points[id];
        assert_eq!(p.pos, q.pos, "point {id}");
        assert_eq!(p.obs, q.obs, "point {id}");
        assert_eq!(p.descriptor, q.descriptor, "point {id}");
    }
    for (id, k) in &a.keyframes {
        assert_eq!(k.points, b.keyframes[id].points, "keyframe {id}");
        assert_eq!(k.covis, b.keyframes[id].covis, "keyframe {id}");
    }
}

#[test]
fn deferred_triangulation_joins_the_local_ba() {
    let (a, ca) = map_after(false, true);
    let (b, cb) = map_after(true, true);
    assert_eq!(ca, cb);
    // The BA's outlier removal keeps the same points; positions and poses agree to
    // rounding (a keyframe window listed in another order sums in another order).
    assert_eq!(a.points.len(), b.points.len());
    let keys_a: Vec<MpId> = a.points.keys().copied().collect();
    let keys_b: Vec<MpId> = b.points.keys().copied().collect();
    assert_eq!(keys_a, keys_b);
    let new = a.points.values().filter(|p| p.first_kf == 2).count();
    assert!(new > 100, "{new} new points kept");
    for (id, p) in &a.points {
        let q = &b.points[id];
        assert!((p.pos - q.pos).norm() <= 1e-9 * p.pos.norm(), "point {id}");
        assert_eq!(p.obs, q.obs, "point {id}");
    }
    for (id, k) in &a.keyframes {
        let d = k.tcw.inverse() * b.keyframes[id].tcw;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
    }
}

#[test]
fn triangulation_limits_gate_the_new_points() {
    // Points created in place with the given limits (the default's count is > 100 above).
    let created = |limits: TriangulationLimits| {
        let mut map = three_keyframe_map();
        let mut mapper = LocalMapper::default();
        let cfg = LocalMappingConfig {
            triangulation: limits,
            ..config(false)
        };
        let cam = camera();
        let pyramid = ScalePyramid::new(1.2, 8);
        mapper.process(
            &mut map,
            2,
            &cam,
            &pyramid,
            &cfg,
            &SpeedLog::default(),
            &Default::default(),
        );
        mapper.created
    };
    let default = created(TriangulationLimits::default());
    assert!(default > 100, "{default}");
    // A baseline longer than any neighbour's median depth: no pair is tried.
    let far = TriangulationLimits {
        min_baseline_ratio: 1e6,
        ..Default::default()
    };
    assert_eq!(created(far), 0);
    // A parallax of 60° no ray pair of these keyframes reaches.
    let steep = TriangulationLimits {
        max_parallax_cos: 60f64.to_radians().cos(),
        ..Default::default()
    };
    assert_eq!(created(steep), 0);
}

fn empty_job(kf: KfId) -> Box<MappingJob> {
    Box::new(MappingJob {
        kf,
        map_id: 0,
        tri: None,
        ba: None,
    })
}

#[test]
fn a_discarded_job_is_never_returned_and_the_worker_still_shuts_down() {
    let mut th =
        MappingThread::spawn("test", camera(), ScalePyramid::new(1.2, 8)).expect("a thread starts");
    assert!(th.submit(empty_job(1), 1).is_ok());
    th.discard();
    assert!(th.take(true).is_none(), "nothing in flight after discard");
    assert!(th.submit(empty_job(2), 2).is_ok());
    th.discard();
    assert!(th.submit(empty_job(3), 3).is_ok());
    let got = th.take(true).expect("the job in flight");
    assert_eq!(got.kf, 3);
    // Two discarded results pending at drop: the worker must not block.
    assert!(th.submit(empty_job(4), 4).is_ok());
    th.discard();
    assert!(th.submit(empty_job(5), 5).is_ok());
    th.discard();
    assert!(th.submit(empty_job(6), 6).is_ok());
    drop(th);
}
