use super::scene::{LABEL_CABIN, LABEL_DYNAMIC, LABEL_EXTERIOR};
use super::*;
use crate::capture::replay::ReplaySequence;
use nalgebra::{Point2, Point3, Vector3};
use opencv::core::{self, Vector};
use opencv::{features2d, imgproc};

/// A small drive written to a temporary folder.
fn small_drive(
    preset: &str,
    frames: usize,
    size: u32,
    seed: u64,
) -> (tempfile::TempDir, SynthSummary) {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = SynthConfig::preset(preset).unwrap();
    cfg.frames = frames;
    cfg.size = size;
    cfg.seed = seed;
    let s = synthesize(&cfg, &tmp.path().join("drive")).unwrap();
    (tmp, s)
}

fn at_u16(m: &Mat, x: i32, y: i32) -> u16 {
    *m.at_2d::<u16>(y, x).unwrap()
}

fn at_u8(m: &Mat, x: i32, y: i32) -> u8 {
    *m.at_2d::<u8>(y, x).unwrap()
}

/// Whether the predicted depth `z` (m) at sub-pixel `px` agrees with a neighbouring pixel of
/// the expected label in the other frame's depth (pixel rounding at depth edges and slanted
/// surfaces make the nearest pixel alone too strict): `None` when a neighbour has another
/// label or all of them are nearer (the point is occluded there, e.g. by a pillar after the head
/// turned or a column after the car moved); `Some(false)` when the surface is not where the
/// poses say.
fn agrees(depth: &Mat, labels: &Mat, px: &Point2<f64>, z: f64, label: u8) -> Option<bool> {
    /// Depth tolerance: 1 cm plus 2 % (mm quantisation, f32 rendering, slant over a pixel).
    const TOL_ABS_M: f64 = 0.01;
    const TOL_REL: f64 = 0.02;
    let (x0, y0) = (px.x.floor() as i32, px.y.floor() as i32);
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
        let (x, y) = (x0 + dx, y0 + dy);
        if x < 0 || y < 0 || x >= depth.cols() || y >= depth.rows() {
            continue;
        }
        if at_u8(labels, x, y) != label {
            // At a label edge the surface's depth is not bracketed: not a fair check.
            return None;
        }
        let d = at_u16(depth, x, y) as f64 / 1000.0;
        lo = lo.min(d);
        hi = hi.max(d);
    }
    let tol = TOL_ABS_M + TOL_REL * z;
    if !lo.is_finite() || hi < z - tol {
        return None;
    }
    Some(z >= lo - tol)
}

/// Back-projects `label` pixels of frame `a`, moves them by the GT poses of `ctx` into
/// frame `b`, and returns (projected into the image, landing on the label, agreeing in depth).
fn cross_check(
    seq: &ReplaySequence,
    ctx: Context,
    label: u8,
    a: usize,
    b: usize,
) -> (usize, usize, usize) {
    let gt = seq.gt(ctx).unwrap().unwrap();
    let (ta, tb) = (gt.poses[a], gt.poses[b]);
    let b_from_a = tb.inverse() * ta;
    let (da, la) = (
        seq.load_depth_mm(a).unwrap().unwrap(),
        seq.load_labels(a).unwrap().unwrap(),
    );
    let (db, lb) = (
        seq.load_depth_mm(b).unwrap().unwrap(),
        seq.load_labels(b).unwrap().unwrap(),
    );
    let cam = &seq.camera;
    let (mut checked, mut visible, mut ok) = (0, 0, 0);
    for y in (2..da.rows() - 2).step_by(3) {
        for x in (2..da.cols() - 2).step_by(3) {
            let d = at_u16(&da, x, y);
            if at_u8(&la, x, y) != label || d == 0 || d == raycast::DEPTH_FAR_MM {
                continue;
            }
            let ray: Vector3<f64> = cam.unproject(&Point2::new(x as f64, y as f64)).unwrap();
            let p_a = ray * (d as f64 / 1000.0 / ray.z);
            let p_b = b_from_a * Point3::from(p_a);
            let Some(px) = cam.project(&p_b.coords) else {
                continue;
            };
            if !cam.in_image(&px, 1.0) {
                continue;
            }
            checked += 1;
            if let Some(agree) = agrees(&db, &lb, &px, p_b.z, label) {
                visible += 1;
                ok += usize::from(agree);
            }
        }
    }
    (checked, visible, ok)
}

#[test]
fn reader_accepts_drive_and_geometry_agrees() {
    let (_tmp, s) = small_drive("urban", 10, 128, 3);
    let seq = ReplaySequence::open(&s.dir).unwrap();
    assert_eq!(seq.len(), 10);
    assert_eq!(seq.meta.vehicle.as_ref(), Some(&s.mapping));
    assert_eq!(seq.markers().unwrap(), s.markers);
    assert!(seq.has_depth());
    assert!(seq.can_log_path().is_some() && seq.dbc_path().is_some());
    let intra = seq.gt(Context::Intra).unwrap().unwrap();
    let extra = seq.gt(Context::Extra).unwrap().unwrap();
    assert_eq!(intra.len(), 10);
    for (i, f) in s.frames.iter().enumerate() {
        assert!((intra.stamps[i] - f.t_ns as f64 / 1e9).abs() < 1e-6);
        assert_eq!(seq.frames[i].t_ns, f.t_ns);
        assert!(
            (extra.poses[i].translation.vector - f.cam_in_world.translation.vector).norm() < 1e-6
        );
    }
    // The cabin with the cabin pose, the world with the world pose.
    /// Share of the back-projected points that must land on their context again.
    const MIN_VISIBLE: f64 = 0.6;
    /// Share of those whose depth must agree.
    const MIN_AGREE: f64 = 0.97;
    for (ctx, label) in [
        (Context::Intra, LABEL_CABIN),
        (Context::Extra, LABEL_EXTERIOR),
    ] {
        let (checked, visible, ok) = cross_check(&seq, ctx, label, 0, 9);
        eprintln!("{ctx}: {checked} projected, {visible} on the label, {ok} agree");
        assert!(checked > 100, "{ctx}: only {checked} pixels checked");
        assert!(
            visible as f64 >= MIN_VISIBLE * checked as f64,
            "{ctx}: {visible}/{checked} land on the label"
        );
        assert!(
            ok as f64 >= MIN_AGREE * visible as f64,
            "{ctx}: {ok}/{visible} agree in depth"
        );
    }
    // The wrong pose must not explain the cabin (the check has teeth).
    let gt_i = seq.gt(Context::Intra).unwrap().unwrap();
    let gt_e = seq.gt(Context::Extra).unwrap().unwrap();
    let moved = (gt_e.poses[9].translation.vector - gt_e.poses[0].translation.vector).norm();
    let head = (gt_i.poses[9].translation.vector - gt_i.poses[0].translation.vector).norm();
    assert!(
        moved > 1.0 && head < 0.1,
        "car moved {moved} m, head {head} m"
    );
}

#[test]
fn fisheye_drive_geometry_agrees() {
    for model in [CameraModel::KannalaBrandt, CameraModel::Fisheye624] {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            frames: 8,
            size: 112,
            camera: model,
            ..SynthConfig::preset("garage").unwrap()
        };
        let s = synthesize(&cfg, &tmp.path().join("d")).unwrap();
        let seq = ReplaySequence::open(&s.dir).unwrap();
        assert_eq!(seq.camera, s.camera);
        for (ctx, label) in [
            (Context::Intra, LABEL_CABIN),
            (Context::Extra, LABEL_EXTERIOR),
        ] {
            let (checked, visible, ok) = cross_check(&seq, ctx, label, 0, 7);
            assert!(
                checked > 100 && visible * 10 >= checked * 6,
                "{model:?} {ctx}: {visible}/{checked} visible"
            );
            assert!(
                ok * 100 >= visible * 97,
                "{model:?} {ctx}: {ok}/{visible} agree"
            );
        }
    }
}

#[test]
fn same_seed_same_bytes_other_seed_differs() {
    let (_a, sa) = small_drive("garage", 3, 64, 5);
    let (_b, sb) = small_drive("garage", 3, 64, 5);
    let (_c, sc) = small_drive("garage", 3, 64, 6);
    for f in [
        "frames/000002.png",
        "depth/000002.png",
        "gt/labels/000002.png",
        "can.log",
        "gt/extra.tum",
        "meta.toml",
    ] {
        let a = std::fs::read(sa.dir.join(f)).unwrap();
        let b = std::fs::read(sb.dir.join(f)).unwrap();
        assert_eq!(a, b, "{f} differs between two runs with the same seed");
    }
    let a = std::fs::read(sa.dir.join("frames/000002.png")).unwrap();
    let c = std::fs::read(sc.dir.join("frames/000002.png")).unwrap();
    assert_ne!(a, c, "another seed gives the same frame");
}

#[test]
fn can_log_carries_the_ground_truth() {
    let (_tmp, s) = small_drive("highway", 30, 32, 1);
    let text = std::fs::read_to_string(s.dir.join("can.log")).unwrap();
    let mut rdr = socketcan::dump::Reader::from_reader(text.as_bytes());
    use socketcan::{EmbeddedFrame, Frame};
    let (mut speeds, mut fuels, mut other, mut ext) = (0, 0, 0, 0);
    while let Some(rec) = rdr.next_record().unwrap() {
        let socketcan::CanAnyFrame::Normal(f) = rec.frame else {
            panic!("unexpected frame kind")
        };
        let t_ns = rec.t_us as i64 * 1000;
        let d = f.data();
        match f.raw_id() {
            can::SPEED_ID => {
                let raw = u16::from_le_bytes([d[0], d[1]]) as f64;
                let v = raw * can::SPEED_FACTOR_KMH / 3.6;
                assert_eq!(Some(v), can::held_value(&s.can_speed, t_ns));
                speeds += 1;
            }
            can::FUEL_ID => {
                let raw = u16::from_be_bytes([d[0], d[1]]) as f64;
                let v = raw * can::FUEL_FACTOR_PCT / 100.0;
                assert_eq!(Some(v), can::held_value(&s.can_fuel, t_ns));
                fuels += 1;
            }
            can::AMBIENT_EXT_ID => {
                assert!(f.is_extended());
                ext += 1;
            }
            _ => other += 1,
        }
    }
    // 1 s of drive plus the margins at 50 Hz.
    let span_s = 1.0 + 2.0 * can::LOG_MARGIN_US as f64 * 1e-6;
    assert!(
        (speeds as f64 - 50.0 * span_s).abs() <= 2.0,
        "{speeds} speed messages"
    );
    assert!(
        (fuels as f64 - 50.0 * span_s).abs() <= 2.0,
        "{fuels} fuel messages"
    );
    assert!(other > speeds && ext > 0);
    // At every frame, the bus value is the true one within the DBC's resolution plus the
    // change over one message period.
    for f in &s.frames {
        let v = f.can_speed_mps.unwrap();
        assert!(
            (v - f.speed_mps).abs() < can::SPEED_FACTOR_KMH / 3.6 + 0.1,
            "{v} vs {}",
            f.speed_mps
        );
        let fuel = f.can_fuel_frac.unwrap();
        assert!((fuel - f.fuel_frac).abs() < 0.001);
    }
    // The DBC parses and names the mapped signals.
    let dbc = can_dbc::Dbc::try_from(can::VEHICLE_DBC).unwrap();
    for (msg, sig) in [
        can::SPEED_SIGNAL.split_once('.').unwrap(),
        can::FUEL_SIGNAL.split_once('.').unwrap(),
    ] {
        let m = dbc.messages.iter().find(|m| m.name == msg).unwrap();
        assert!(
            m.signals.iter().any(|s| s.name == sig),
            "{msg}.{sig} not in DBC"
        );
    }
    assert!(dbc
        .messages
        .iter()
        .any(|m| m.id.raw() == can::AMBIENT_EXT_ID | 1 << 31));
}

#[test]
fn highway_fuel_falls_below_ten_percent() {
    let (_tmp, s) = small_drive("highway", 60, 16, 1);
    assert!(s.frames[0].fuel_frac > 0.115);
    assert!(s.frames.last().unwrap().fuel_frac < 0.095);
    assert!(s.can_fuel.iter().any(|&(_, f)| f < 0.1));
    assert!(s.frames.iter().all(|f| f.speed_mps > 25.0));
}

#[test]
fn urban_drive_stops() {
    let mut cfg = SynthConfig::preset("urban").unwrap();
    cfg.frames = 300;
    cfg.size = 16;
    let d = Drive::new(&cfg).unwrap();
    let speeds: Vec<f64> = (0..300).map(|i| d.motion.speed(i as f64 / FPS)).collect();
    assert!(speeds.contains(&0.0));
    assert!(speeds[0] > 9.0 && speeds[299] > 9.0);
}

/// Counts ORB keypoints under the (eroded) mask of pixels with `label`.
fn orb_count(bgr: &Mat, labels: &Mat, label: u8) -> usize {
    let mut mask = Mat::default();
    core::compare(labels, &Scalar::all(label as f64), &mut mask, core::CMP_EQ).unwrap();
    let mut eroded = Mat::default();
    let k =
        imgproc::get_structuring_element_def(imgproc::MORPH_RECT, core::Size::new(7, 7)).unwrap();
    imgproc::erode_def(&mask, &mut eroded, &k).unwrap();
    let mut grey = Mat::default();
    imgproc::cvt_color_def(bgr, &mut grey, imgproc::COLOR_BGR2GRAY).unwrap();
    let mut orb = features2d::ORB::create_def().unwrap();
    let mut kps = Vector::<core::KeyPoint>::new();
    orb.detect(&grey, &mut kps, &eroded).unwrap();
    kps.len()
}

#[test]
fn textures_give_corners_on_both_contexts() {
    /// ORB (500 max) must find at least this many keypoints per context.
    const MIN_KEYPOINTS: usize = 60;
    for name in PRESET_NAMES {
        let mut cfg = SynthConfig::preset(name).unwrap();
        cfg.size = 240;
        let mut d = Drive::new(&cfg).unwrap();
        let mut img = FrameImages::new(cfg.size).unwrap();
        for i in [0, 150] {
            d.render(i, &mut img).unwrap();
            let cabin = orb_count(&img.bgr, &img.labels, LABEL_CABIN);
            let world = orb_count(&img.bgr, &img.labels, LABEL_EXTERIOR);
            assert!(
                cabin >= MIN_KEYPOINTS && world >= MIN_KEYPOINTS,
                "{name} frame {i}: {cabin} cabin, {world} world keypoints"
            );
        }
    }
}

#[test]
fn labels_hold_wheel_and_traffic() {
    let mut cfg = SynthConfig::preset("urban").unwrap();
    cfg.size = 96;
    let mut d = Drive::new(&cfg).unwrap();
    let mut img = FrameImages::new(cfg.size).unwrap();
    let mut seen = [0usize; 3];
    for i in (0..300).step_by(30) {
        d.render(i, &mut img).unwrap();
        for &l in img.labels.data_bytes().unwrap() {
            assert!(l <= LABEL_DYNAMIC, "label {l}");
            seen[l as usize] += 1;
        }
    }
    assert!(seen.iter().all(|&n| n > 100), "label counts {seen:?}");
}

/// Projects a marker's corners with the GT camera pose.
fn gt_corners(d: &Drive, m: &MarkerSpec, cam_pose: &Pose) -> [Point2<f64>; 4] {
    let pose = m.pose().unwrap();
    m.corners_marker().map(|c| {
        let p = cam_pose.inverse() * (pose * c);
        d.camera.project(&p.coords).unwrap()
    })
}

/// Detects DICT_4X4_50 markers with OpenCV (subpixel corners): (id, corners TL TR BR BL).
fn detect(bgr: &Mat) -> Vec<(i32, [Point2<f64>; 4])> {
    let dict = opencv::aruco::get_predefined_dictionary_i32(0).unwrap();
    let mut params = opencv::aruco::DetectorParameters::create().unwrap();
    params.set_corner_refinement_method(opencv::aruco::CORNER_REFINE_SUBPIX);
    let mut corners = Vector::<Vector<core::Point2f>>::new();
    let mut ids = Vector::<i32>::new();
    let mut rejected = Vector::<Vector<core::Point2f>>::new();
    opencv::aruco::detect_markers(bgr, &dict, &mut corners, &mut ids, &params, &mut rejected)
        .unwrap();
    ids.iter()
        .zip(corners.iter())
        .map(|(id, c)| {
            let mut out = [Point2::origin(); 4];
            for (j, p) in c.iter().enumerate().take(4) {
                out[j] = Point2::new(p.x as f64, p.y as f64);
            }
            (id, out)
        })
        .collect()
}

#[test]
fn markers_are_detected_where_the_ground_truth_says() {
    /// Largest distance between a detected corner (subpixel, on aliased edges) and the GT
    /// projection, px, for markers at least `MIN_SIDE_PX` wide.
    const MAX_CORNER_ERR_PX: f64 = 1.0;
    const MIN_SIDE_PX: f64 = 30.0;
    let mut cfg = SynthConfig::preset("urban").unwrap();
    cfg.size = 480;
    let mut d = Drive::new(&cfg).unwrap();
    let mut img = FrameImages::new(cfg.size).unwrap();
    let markers = d.markers();
    let mut seen = [false; 2];
    for i in [0usize, 20, 30] {
        let (in_c, ex_c) = d.render(i, &mut img).unwrap();
        let found = detect(&img.bgr);
        for (k, m) in markers.iter().enumerate() {
            let Some((_, det)) = found.iter().find(|f| f.0 == m.id) else {
                continue;
            };
            let pose = if m.frame == Context::Intra {
                in_c
            } else {
                ex_c
            };
            let gt = gt_corners(&d, m, &pose);
            let side = (gt[1] - gt[0]).norm();
            let err = (0..4).map(|j| (gt[j] - det[j]).norm()).fold(0.0, f64::max);
            eprintln!(
                "marker {} frame {i}: side {side:.1} px, worst corner {err:.2} px",
                m.id
            );
            if side >= MIN_SIDE_PX {
                assert!(
                    err < MAX_CORNER_ERR_PX,
                    "marker {} frame {i}: corner {err:.2} px off",
                    m.id
                );
            }
            seen[k] = true;
        }
    }
    assert!(
        seen[0] && seen[1],
        "markers seen: cabin {} world {}",
        seen[0],
        seen[1]
    );
}

#[test]
fn bad_config_is_refused() {
    assert!(SynthConfig::preset("moon")
        .unwrap_err()
        .to_string()
        .contains("moon"));
    assert!(CameraModel::parse("orthographic").is_err());
    let (_tmp, s) = small_drive("garage", 1, 16, 1);
    let cfg = SynthConfig {
        frames: 1,
        size: 16,
        ..SynthConfig::preset("garage").unwrap()
    };
    let err = synthesize(&cfg, &s.dir).unwrap_err().to_string();
    assert!(err.contains("already holds a drive"), "{err}");
    let cfg = SynthConfig { frames: 0, ..cfg };
    assert!(synthesize(&cfg, &s.dir.join("x")).is_err());
}

/// Writes a few frames of every preset to /tmp/synth_preview for a look (not a check).
#[test]
#[ignore = "writes preview images to /tmp for a look; asserts nothing"]
fn preview_frames() {
    let dir = std::path::Path::new("/tmp/synth_preview");
    std::fs::create_dir_all(dir).unwrap();
    for name in PRESET_NAMES {
        let mut cfg = SynthConfig::preset(name).unwrap();
        cfg.size = 320;
        let mut drive = Drive::new(&cfg).unwrap();
        let mut img = FrameImages::new(cfg.size).unwrap();
        for i in [0usize, 100, 200] {
            drive.render(i, &mut img).unwrap();
            let p = dir.join(format!("{name}_{i:03}.png"));
            opencv::imgcodecs::imwrite(p.to_str().unwrap(), &img.bgr, &Vector::new()).unwrap();
            let mut lab = Mat::default();
            img.labels
                .convert_to(&mut lab, core::CV_8U, 100.0, 0.0)
                .unwrap();
            let p = dir.join(format!("{name}_{i:03}_lab.png"));
            opencv::imgcodecs::imwrite(p.to_str().unwrap(), &lab, &Vector::new()).unwrap();
        }
    }
}

/// Rendering cost at 480² (run in release: `cargo test --release --lib synth::tests::render_timing -- --ignored --nocapture`).
#[test]
#[ignore = "timing measurement (release only); figure in issue 2's note"]
fn render_timing() {
    for name in PRESET_NAMES {
        let mut cfg = SynthConfig::preset(name).unwrap();
        cfg.size = 480;
        let mut d = Drive::new(&cfg).unwrap();
        let mut img = FrameImages::new(cfg.size).unwrap();
        let n = 60;
        let started = std::time::Instant::now();
        for i in 0..n {
            d.render(i * 5, &mut img).unwrap();
        }
        let ms = started.elapsed().as_secs_f64() * 1e3 / n as f64;
        println!("render {name} 480x480: {ms:.2} ms/frame");
    }
}

/// Prints in which frames OpenCV finds each marker (a look, not a check).
#[test]
#[ignore = "prints marker visibility per frame for a look; asserts nothing"]
fn marker_visibility() {
    for name in PRESET_NAMES {
        let cfg = SynthConfig {
            size: 480,
            ..SynthConfig::preset(name).unwrap()
        };
        let mut d = Drive::new(&cfg).unwrap();
        let mut img = FrameImages::new(cfg.size).unwrap();
        let mut seen = [Vec::new(), Vec::new()];
        for i in (0..300).step_by(6) {
            d.render(i, &mut img).unwrap();
            for (id, _) in detect(&img.bgr) {
                match id {
                    cabin::CABIN_MARKER_ID => seen[0].push(i),
                    world::WORLD_MARKER_ID => seen[1].push(i),
                    other => println!("{name} frame {i}: false marker id {other}"),
                }
            }
        }
        println!(
            "{name}: cabin marker in {:?}\n  world marker in {:?}",
            seen[0], seen[1]
        );
    }
}

#[test]
fn supersampling_converges_to_the_pixel_mean() {
    /// The 3 × 3 render must be at least this much closer (mean absolute difference) to a
    /// 6 × 6 reference than the point-sampled one is.
    const MIN_GAIN: f64 = 2.0;
    let mut cfg = SynthConfig::preset("urban").unwrap();
    cfg.size = 160;
    let mut frames = Vec::new();
    for n in [1, 3, 6] {
        cfg.subsamples = n;
        let mut d = Drive::new(&cfg).unwrap();
        let mut img = FrameImages::new(cfg.size).unwrap();
        d.render(30, &mut img).unwrap();
        frames.push(img);
    }
    let bytes = |m: &Mat| m.data_bytes().unwrap().to_vec();
    let mad = |a: &[u8], b: &[u8]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| f64::from(x.abs_diff(*y)))
            .sum::<f64>()
            / a.len() as f64
    };
    let [p1, p3, p6] = [0, 1, 2].map(|i| bytes(&frames[i].bgr));
    // Depth and labels come from the centre ray, whatever the colour's sampling.
    for f in &frames[1..] {
        assert_eq!(bytes(&f.depth_mm), bytes(&frames[0].depth_mm));
        assert_eq!(bytes(&f.labels), bytes(&frames[0].labels));
    }
    let (d1, d3) = (mad(&p1, &p6), mad(&p3, &p6));
    assert!(
        d1 > 0.0 && d3 * MIN_GAIN <= d1,
        "mean abs difference to the 6 x 6 reference: point-sampled {d1:.2}, 3 x 3 {d3:.2}"
    );
}
