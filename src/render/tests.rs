//! Renderer tests: anchoring holds (eq. 4–6), fading, the central zone and the switch at
//! draw time, the looks, and the drawing cost (an ignored bench).

use super::*;
use crate::geometry::{Camera, Pose};
use crate::recommend::{OverlaySwitch, Plan, PlannedOverlay, PolicyUsed, SafetyConfig};
use crate::slam::{TrackOutput, TrackedPoint, TrackingState};
use crate::vehicle::VehicleState;
use nalgebra::{Point2, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Scalar, CV_8UC3};
use opencv::prelude::*;

const W: u32 = 640;
const H: u32 = 480;

fn cam() -> Camera {
    Camera::pinhole(W, H, 400.0, 400.0, 320.0, 240.0)
}

fn tracking(pose: Pose) -> TrackOutput {
    TrackOutput {
        state: TrackingState::Ok,
        pose: Some(pose),
        map_id: 1,
        ..TrackOutput::default()
    }
}

fn overlay(kind: OverlayKind, context: Context, bbox: [f64; 4]) -> PlannedOverlay {
    PlannedOverlay {
        kind,
        context,
        bbox,
        alpha: 0.6,
        text: String::new(),
    }
}

fn plan(overlays: Vec<PlannedOverlay>) -> Plan {
    Plan {
        trigger_id: 0,
        frame: 0,
        t_ns: 0,
        policy: PolicyUsed::Rules,
        overlays,
    }
}

fn renderer() -> (Renderer, OverlaySwitch) {
    let sw = OverlaySwitch::new(true);
    (
        Renderer::new(
            &RenderConfig::default(),
            &SafetyConfig::default(),
            sw.clone(),
            W,
            H,
        )
        .unwrap(),
        sw,
    )
}

fn head_pose(t: f64) -> Pose {
    // Head motion in the cabin: small turns and a few cm of translation.
    Pose::from_parts(
        Translation3::new(
            0.03 * (t * 1.3).sin(),
            0.01 * t.cos(),
            0.02 * (t * 0.7).sin(),
        ),
        UnitQuaternion::from_euler_angles(0.03 * t.sin(), 0.08 * (t * 0.9).sin(), 0.01 * t),
    )
}

#[test]
fn intra_anchor_never_moves_and_the_box_follows_the_cabin() {
    let (mut r, _) = renderer();
    let bbox = [20.0, 20.0, 160.0, 90.0];
    let v = VehicleState::default();
    let p0 = head_pose(0.0);
    let extra = TrackOutput::default();
    let recs = r.update(
        0,
        0,
        &cam(),
        &[tracking(p0), extra.clone()],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::LowFuelWarning,
            Context::Intra,
            bbox,
        )])),
    );
    assert_eq!(recs.len(), 1);
    assert_eq!(
        recs[0].bbox, bbox,
        "drawn where planned on the planning frame"
    );
    let anchor = recs[0].anchor_frame.unwrap();
    assert!(
        (recs[0].anchor_cam.unwrap()[2] - Z_A_M).abs() < 1e-9,
        "eq. 4: at z_a in the camera"
    );
    for i in 1..60 {
        let p = head_pose(i as f64 * 0.1);
        let recs = r.update(i, i as i64, &cam(), &[tracking(p), extra.clone()], &v, None);
        assert_eq!(recs.len(), 1);
        assert_eq!(
            recs[0].anchor_frame.unwrap(),
            anchor,
            "cabin-frame anchor is fixed"
        );
        // Where the cabin point is in this image, computed independently.
        let pc = p.inverse() * Point3::from(anchor);
        let want = Point2::new(400.0 * pc.x / pc.z + 320.0, 400.0 * pc.y / pc.z + 240.0);
        let b = recs[0].bbox;
        let got = Point2::new((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
        assert!((got - want).norm() < 1e-6, "frame {i}: {got:?} vs {want:?}");
        assert!(((b[2] - b[0]) - 140.0).abs() < 1e-9);
    }
}

#[test]
fn extra_anchor_uses_the_world_points_in_the_box_and_follows_the_car() {
    let (mut r, _) = renderer();
    let bbox = [470.0, 20.0, 620.0, 100.0];
    let v = VehicleState::default();
    // World points 20 m ahead, seen inside the box from the identity pose.
    let c = cam();
    let mut t0 = tracking(Pose::identity());
    for (u, vv) in [(500.0, 40.0), (560.0, 60.0), (600.0, 80.0), (100.0, 300.0)] {
        let b = c.unproject(&Point2::new(u, vv)).unwrap();
        t0.tracked.push(TrackedPoint {
            px: Point2::new(u as f32, vv as f32),
            point: Point3::from(b * (20.0 / b.z)),
        });
    }
    let intra = TrackOutput::default();
    let recs = r.update(
        0,
        0,
        &c,
        &[intra.clone(), t0.clone()],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::NavigationHint,
            Context::Extra,
            bbox,
        )])),
    );
    let a = Vector3::from(recs[0].anchor_frame.unwrap());
    let want =
        (t0.tracked[0].point.coords + t0.tracked[1].point.coords + t0.tracked[2].point.coords)
            / 3.0;
    assert!(
        (a - want).norm() < 1e-9,
        "eq. 5: centre of the points inside the box"
    );
    assert_eq!(recs[0].bbox, bbox);
    // The car drives 2 m forward: the anchor comes closer and moves outwards in the image.
    let recs = r.update(
        1,
        1,
        &c,
        &[
            intra,
            tracking(Pose::from_parts(
                Translation3::new(0.0, 0.0, 2.0),
                UnitQuaternion::identity(),
            )),
        ],
        &v,
        None,
    );
    let d = recs[0].anchor_cam.unwrap();
    assert!((d[2] - (want.z - 2.0)).abs() < 1e-9);
    assert!(
        recs[0].bbox[0] > bbox[0],
        "moves right as it approaches: {:?}",
        recs[0]
    );
}

#[test]
fn overlays_fade_out_in_place_when_the_branch_stops_tracking() {
    let (mut r, _) = renderer();
    let bbox = [20.0, 20.0, 160.0, 90.0];
    let v = VehicleState::default();
    let off = TrackOutput::default();
    r.update(
        0,
        0,
        &cam(),
        &[tracking(Pose::identity()), off.clone()],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::Dashboard,
            Context::Intra,
            bbox,
        )])),
    );
    let lost = TrackOutput {
        state: TrackingState::Lost,
        ..TrackOutput::default()
    };
    let mut alphas = Vec::new();
    for i in 1..20 {
        let recs = r.update(i, i as i64, &cam(), &[lost.clone(), off.clone()], &v, None);
        if let Some(rec) = recs.first() {
            assert_eq!(rec.bbox, bbox, "does not float");
            assert!(rec.anchor_cam.is_none());
            alphas.push(rec.alpha);
        }
    }
    assert!(!alphas.is_empty() && alphas.len() < DEFAULT_FADE_OUT_FRAMES as usize);
    assert!(alphas.windows(2).all(|w| w[1] < w[0]), "{alphas:?}");
    // Tracking again: it comes back, fading in.
    let recs = r.update(30, 30, &cam(), &[tracking(Pose::identity()), off], &v, None);
    assert_eq!(recs.len(), 1);
    assert!(recs[0].alpha > 0.0 && recs[0].alpha <= 0.6);
}

#[test]
fn overlays_are_withdrawn_while_their_branch_fails_its_self_check() {
    let (mut r, _) = renderer();
    let bbox = [20.0, 20.0, 160.0, 90.0];
    let v = VehicleState::default();
    let off = TrackOutput::default();
    let p = plan(vec![overlay(OverlayKind::Dashboard, Context::Intra, bbox)]);
    r.update(
        0,
        0,
        &cam(),
        &[tracking(head_pose(0.0)), off.clone()],
        &v,
        Some(&p),
    );
    for i in 1..30 {
        r.update(
            i,
            i as i64,
            &cam(),
            &[tracking(head_pose(0.0)), off.clone()],
            &v,
            None,
        );
    }
    assert_eq!(r.records().len(), 1);
    assert_eq!(r.records()[0].alpha, 0.6);
    let bbox = r.records()[0].bbox;
    // Tracking on, but the self-check fails: the pose moves, the box does not follow it.
    let mut alphas = Vec::new();
    for i in 30..50 {
        let failing = TrackOutput {
            self_check_failed: true,
            ..tracking(head_pose((i - 29) as f64 * 0.1))
        };
        let recs = r.update(i, i as i64, &cam(), &[failing, off.clone()], &v, None);
        if let Some(rec) = recs.first() {
            assert_eq!(rec.bbox, bbox, "does not follow an untrusted pose");
            alphas.push(rec.alpha);
        }
    }
    assert!(!alphas.is_empty() && alphas.len() < DEFAULT_FADE_OUT_FRAMES as usize);
    assert!(alphas.windows(2).all(|w| w[1] < w[0]), "{alphas:?}");
    assert_eq!(r.stats().withdrawn_self_check, alphas.len() as u64 + 1);
    // The check passes again: the overlay comes back where its anchor is now.
    let recs = r.update(60, 60, &cam(), &[tracking(head_pose(1.9)), off], &v, None);
    assert_eq!(recs.len(), 1);
    assert!(recs[0].alpha > 0.0 && recs[0].alpha <= 0.6);
    assert_ne!(recs[0].bbox, bbox, "follows the trusted pose again");
}

#[test]
fn a_box_that_moves_into_the_central_zone_is_hidden_at_once() {
    let (mut r, _) = renderer();
    let bbox = [40.0, 200.0, 140.0, 260.0];
    let v = VehicleState::default();
    let off = TrackOutput::default();
    r.update(
        0,
        0,
        &cam(),
        &[tracking(Pose::identity()), off.clone()],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::LowFuelWarning,
            Context::Intra,
            bbox,
        )])),
    );
    // Turn the head left by ~12°: cabin things move right in the image, into the centre.
    let turned = Pose::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_euler_angles(0.0, -0.2, 0.0),
    );
    let recs = r.update(1, 1, &cam(), &[tracking(turned), off.clone()], &v, None);
    assert!(recs.is_empty(), "{recs:?}");
    assert_eq!(r.stats().hidden_central_zone, 1);
    let recs = r.update(2, 2, &cam(), &[tracking(Pose::identity()), off], &v, None);
    assert_eq!(recs.len(), 1, "back when the head turns back");
}

#[test]
fn the_live_switch_hides_everything_at_once() {
    let (mut r, sw) = renderer();
    let v = VehicleState::default();
    let off = TrackOutput::default();
    let t = [tracking(Pose::identity()), off];
    assert_eq!(
        r.update(
            0,
            0,
            &cam(),
            &t,
            &v,
            Some(&plan(vec![overlay(
                OverlayKind::Dashboard,
                Context::Intra,
                [20.0, 20.0, 160.0, 90.0]
            )]))
        )
        .len(),
        1
    );
    sw.set(false);
    assert!(r.update(1, 1, &cam(), &t, &v, None).is_empty());
    let mut img =
        Mat::new_rows_cols_with_default(H as i32, W as i32, CV_8UC3, Scalar::all(77.0)).unwrap();
    r.draw(&mut img).unwrap();
    assert_eq!(
        opencv::core::norm_def(&img).unwrap(),
        opencv::core::norm_def(
            &Mat::new_rows_cols_with_default(H as i32, W as i32, CV_8UC3, Scalar::all(77.0))
                .unwrap()
        )
        .unwrap()
    );
    sw.set(true);
    assert_eq!(r.update(2, 2, &cam(), &t, &v, None).len(), 1);
}

#[test]
fn a_refresh_with_the_same_kind_keeps_the_anchor() {
    let (mut r, _) = renderer();
    let v = VehicleState::default();
    let off = TrackOutput::default();
    let a0 = r.update(
        0,
        0,
        &cam(),
        &[tracking(Pose::identity()), off.clone()],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::Dashboard,
            Context::Intra,
            [20.0, 20.0, 160.0, 90.0],
        )])),
    )[0]
    .anchor_frame;
    let moved = head_pose(1.0);
    let recs = r.update(
        1,
        1,
        &cam(),
        &[tracking(moved), off.clone()],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::Dashboard,
            Context::Intra,
            [20.0, 20.0, 160.0, 90.0],
        )])),
    );
    assert_eq!(recs[0].anchor_frame, a0);
    // A plan without it retires it (fade out), a new kind appears.
    let recs = r.update(
        2,
        2,
        &cam(),
        &[tracking(moved), off],
        &v,
        Some(&plan(vec![overlay(
            OverlayKind::LowFuelWarning,
            Context::Intra,
            [20.0, 120.0, 160.0, 190.0],
        )])),
    );
    let kinds: Vec<_> = recs.iter().map(|r| r.kind).collect();
    assert!(kinds.contains(&OverlayKind::LowFuelWarning));
}

fn all_kinds_plan(w: f64, h: f64) -> Plan {
    let b = |x0: f64, y0: f64, x1: f64, y1: f64| [x0 * w, y0 * h, x1 * w, y1 * h];
    plan(vec![
        overlay(
            OverlayKind::Dashboard,
            Context::Intra,
            b(0.04, 0.52, 0.27, 0.68),
        ),
        overlay(
            OverlayKind::LowFuelWarning,
            Context::Intra,
            b(0.04, 0.05, 0.28, 0.20),
        ),
        PlannedOverlay {
            text: "Fuel".into(),
            ..overlay(
                OverlayKind::NavigationHint,
                Context::Intra,
                b(0.72, 0.05, 0.96, 0.20),
            )
        },
        PlannedOverlay {
            text: "Parking, 3 cars".into(),
            ..overlay(
                OverlayKind::ParkingInformation,
                Context::Intra,
                b(0.74, 0.34, 0.96, 0.50),
            )
        },
        PlannedOverlay {
            text: "Rest area: cafe".into(),
            ..overlay(
                OverlayKind::ServiceAdvertisement,
                Context::Intra,
                b(0.74, 0.55, 0.96, 0.70),
            )
        },
    ])
}

#[test]
fn drawing_blends_inside_the_boxes_only() {
    let cfg = SafetyConfig {
        max_overlays: 5,
        ..SafetyConfig::default()
    };
    let mut r = Renderer::new(
        &RenderConfig {
            fade_in_frames: 1,
            ..RenderConfig::default()
        },
        &cfg,
        OverlaySwitch::new(true),
        W,
        H,
    )
    .unwrap();
    let v = VehicleState {
        t_ns: 0,
        speed_mps: Some(13.9),
        fuel_frac: Some(0.08),
        driving_time_s: None,
    };
    let recs = r
        .update(
            0,
            0,
            &cam(),
            &[tracking(Pose::identity()), TrackOutput::default()],
            &v,
            Some(&all_kinds_plan(W as f64, H as f64)),
        )
        .to_vec();
    assert_eq!(recs.len(), 5);
    let grey =
        Mat::new_rows_cols_with_default(H as i32, W as i32, CV_8UC3, Scalar::all(128.0)).unwrap();
    let mut img = grey.clone();
    r.draw(&mut img).unwrap();
    let inside = |x: i32, y: i32| {
        recs.iter().any(|o| {
            // Drawn pixels: [round(x0), round(x0) + round(width)), likewise in y.
            let (x0, y0) = (o.bbox[0].round(), o.bbox[1].round());
            let (w, h) = (
                (o.bbox[2] - o.bbox[0]).round(),
                (o.bbox[3] - o.bbox[1]).round(),
            );
            x as f64 >= x0 && (x as f64) < x0 + w && y as f64 >= y0 && (y as f64) < y0 + h
        })
    };
    let mut changed_inside = 0;
    for y in 0..H as i32 {
        for x in 0..W as i32 {
            let a = img.at_2d::<opencv::core::Vec3b>(y, x).unwrap().0;
            if inside(x, y) {
                changed_inside += usize::from(a != [128, 128, 128]);
                // Blended at alpha 0.6: a pixel moves at most 0.6 of the way to 0 or 255.
                assert!(
                    a.iter()
                        .all(|&c| (c as f64 - 128.0).abs() <= 0.6 * 128.0 + 1.0),
                    "{a:?} at {x},{y}"
                );
            } else {
                assert_eq!(a, [128, 128, 128], "untouched outside the boxes at {x},{y}");
            }
        }
    }
    assert!(changed_inside > 5000);
    if let Ok(dir) = std::env::var("SEER_VAR_RENDER_PNG") {
        let _ = opencv::imgcodecs::imwrite(
            format!("{dir}/overlays.png"),
            &img,
            &opencv::core::Vector::new(),
        );
    }
}

/// Drawing cost at 1408×1408 (the goal is ≤ 1 ms for all overlays of a frame). Run with
/// `cargo test --release --lib render::tests::bench_draw_1408 -- --ignored --nocapture`.
#[test]
#[ignore = "timing measurement (release only); figures in issue 7's note"]
fn bench_draw_1408() {
    let n = 1408;
    let cfg = SafetyConfig {
        max_overlays: 5,
        ..SafetyConfig::default()
    };
    let c = Camera::pinhole(n, n, 600.0, 600.0, 704.0, 704.0);
    let mut r = Renderer::new(
        &RenderConfig {
            fade_in_frames: 1,
            ..RenderConfig::default()
        },
        &cfg,
        OverlaySwitch::new(true),
        n,
        n,
    )
    .unwrap();
    let v = VehicleState {
        t_ns: 0,
        speed_mps: Some(13.9),
        fuel_frac: Some(0.08),
        driving_time_s: None,
    };
    let t = [tracking(Pose::identity()), TrackOutput::default()];
    r.update(0, 0, &c, &t, &v, Some(&all_kinds_plan(n as f64, n as f64)));
    let mut img =
        Mat::new_rows_cols_with_default(n as i32, n as i32, CV_8UC3, Scalar::all(128.0)).unwrap();
    r.draw(&mut img).unwrap();
    let reps = 300;
    let mut times = Vec::with_capacity(reps);
    for i in 0..reps {
        r.update(i as u64, 0, &c, &t, &v, None);
        let t0 = std::time::Instant::now();
        r.draw(&mut img).unwrap();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "draw 5 overlays at 1408x1408: median {:.3} ms, p95 {:.3} ms, max {:.3} ms",
        times[reps / 2],
        times[reps * 95 / 100],
        times[reps - 1]
    );
}

/// The check on a synthetic drive: fuel crosses 10 %; a low-fuel warning (intra) and
/// a navigation hint (extra) appear within 1 s, outside the central zone, and stay anchored:
/// the intra anchor never moves and its drawn box follows the cabin within 2 px.
#[test]
fn synthetic_drive_low_fuel_overlays_appear_within_a_second_and_stay_anchored() {
    use crate::recommend::{RecommendConfig, RecommendInputs, Recommender};
    let c = cam();
    let fps = 30.0;
    let safety = SafetyConfig::default();
    let mut rec = Recommender::new(&RecommendConfig::default(), &safety, W, H).unwrap();
    let mut ren = Renderer::new(&RenderConfig::default(), &safety, rec.switch(), W, H).unwrap();
    // A fixed world: points on a lattice 15–80 m ahead, spread left/right and up.
    let mut world = Vec::new();
    for i in 0..40 {
        for j in 0..12 {
            for k in 0..4 {
                world.push(Point3::new(
                    -30.0 + 1.5 * i as f64,
                    -12.0 + 1.0 * j as f64,
                    15.0 + 16.0 * k as f64 + 0.37 * i as f64,
                ));
            }
        }
    }
    let crossing = 30u64;
    let mut first_seen: [Option<u64>; 2] = [None, None];
    let mut intra_anchor: Option<[f64; 3]> = None;
    for f in 0..150u64 {
        let t = f as f64 / fps;
        let head = head_pose(t);
        let ext = Pose::from_parts(
            Translation3::new(0.0, 0.0, 10.0 * t),
            UnitQuaternion::identity(),
        ) * head;
        let mut extra = tracking(ext);
        extra.tracked.clear();
        let inv = ext.inverse();
        for p in &world {
            if let Some(px) = c.project(&(inv * p).coords) {
                if c.in_image(&px, 0.0) {
                    extra.tracked.push(TrackedPoint {
                        px: Point2::new(px.x as f32, px.y as f32),
                        point: *p,
                    });
                }
            }
        }
        let tracks = [tracking(head), extra];
        let fuel = if f < crossing {
            0.12 - 0.0005 * f as f64
        } else {
            0.099 - 0.0001 * (f - crossing) as f64
        };
        let v = VehicleState {
            t_ns: (t * 1e9) as i64,
            speed_mps: Some(10.0),
            fuel_frac: Some(fuel),
            driving_time_s: Some(600.0 + t),
        };
        let x = RecommendInputs {
            frame: f,
            t_ns: v.t_ns,
            vehicle: &v,
            tracks: &tracks,
            split: None,
            dynamic_mask: None,
            image: None,
            cars_seen: None,
        };
        let plan = rec.on_frame(&x);
        let recs = ren
            .update(f, v.t_ns, &c, &tracks, &v, plan.as_ref())
            .to_vec();
        for r in &recs {
            assert!(
                !safety.covers_central_zone(&r.bbox, W, H),
                "frame {f}: {r:?}"
            );
            assert!(r.alpha <= safety.max_alpha);
            let slot = match r.kind {
                OverlayKind::LowFuelWarning => 0,
                OverlayKind::NavigationHint => 1,
                _ => continue,
            };
            first_seen[slot].get_or_insert(f);
            if r.kind == OverlayKind::LowFuelWarning {
                let a = r.anchor_frame.unwrap();
                assert_eq!(
                    *intra_anchor.get_or_insert(a),
                    a,
                    "intra anchor moved at frame {f}"
                );
                let pc = head.inverse() * Point3::from(a);
                let want = c.project(&pc.coords).unwrap();
                let got = Point2::new((r.bbox[0] + r.bbox[2]) / 2.0, (r.bbox[1] + r.bbox[3]) / 2.0);
                assert!(
                    (got - want).norm() <= 2.0,
                    "frame {f}: drawn {got:?}, cabin at {want:?}"
                );
            }
        }
    }
    for (slot, name) in [(0, "low_fuel_warning"), (1, "navigation_hint")] {
        let f = first_seen[slot].unwrap_or_else(|| panic!("{name} never shown"));
        assert!(
            f >= crossing && f - crossing <= fps as u64,
            "{name} first shown at frame {f}, crossing at {crossing}"
        );
    }
}

#[test]
fn cached_panels_are_repainted_when_their_content_changes() {
    let (mut r, _) = renderer();
    let t = [tracking(Pose::identity()), TrackOutput::default()];
    let p = plan(vec![overlay(
        OverlayKind::Dashboard,
        Context::Intra,
        [20.0, 20.0, 180.0, 100.0],
    )]);
    let grey =
        Mat::new_rows_cols_with_default(H as i32, W as i32, CV_8UC3, Scalar::all(128.0)).unwrap();
    let mut draw_at = |f: u64, speed: f64, plan: Option<&Plan>| {
        let v = VehicleState {
            t_ns: 0,
            speed_mps: Some(speed),
            fuel_frac: Some(0.5),
            driving_time_s: None,
        };
        for _ in 0..DEFAULT_FADE_IN_FRAMES {
            r.update(f, 0, &cam(), &t, &v, plan);
        }
        let mut img = grey.clone();
        r.draw(&mut img).unwrap();
        img
    };
    let a = draw_at(0, 10.0, Some(&p));
    let b = draw_at(1, 10.0, None);
    let c = draw_at(2, 30.0, None);
    let diff = |x: &Mat, y: &Mat| opencv::core::norm2_def(x, y).unwrap();
    assert_eq!(diff(&a, &b), 0.0, "same content, same pixels");
    assert!(diff(&b, &c) > 0.0, "36 km/h → 108 km/h is repainted");
}
