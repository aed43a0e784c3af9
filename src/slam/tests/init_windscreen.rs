//! The two-view initialiser on the world seen through a windscreen: a car moving forward,
//! the exterior features confined to a horizontal band of the image (a quarter of it, as on
//! the synthetic garage drives), depths 3–40 m. The rotation about the vertical axis and a
//! sideways translation explain such a band's flow almost equally well (the bas-relief
//! ambiguity), and a wrong pick distorts the whole map that grows from it.

use super::synthetic::Rng;
use crate::features::{Features, Keypoint};
use crate::geometry::Camera;
use crate::slam::frame::{Frame, ScalePyramid};
use crate::slam::initializer::{initialize, InitConfig};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// The synthetic drives' 480² pinhole (90° field of view).
fn camera() -> Camera {
    Camera::pinhole(480, 480, 240.0, 240.0, 239.5, 239.5)
}

/// Image rows of the windscreen band.
const BAND_ROWS: (f64, f64) = (150.0, 270.0);

/// Features of `points` seen from camera→world `twc`: those projecting into the band, pixel
/// noise σ = 0.5 px, octave 0; `None` entries keep the indices of the two views aligned.
fn view(
    cam: &Camera,
    points: &[Vector3<f64>],
    twc: &Isometry3<f64>,
    rng: &mut Rng,
) -> Vec<Option<(f64, f64)>> {
    let tcw = twc.inverse();
    points
        .iter()
        .map(|p| {
            let pc = tcw * Point3::from(*p);
            let px = cam.project(&pc.coords)?;
            let (x, y) = (px.x + 0.5 * rng.gauss(), px.y + 0.5 * rng.gauss());
            (pc.z > 0.5
                && y >= BAND_ROWS.0
                && y <= BAND_ROWS.1
                && cam.in_image(&nalgebra::Point2::new(x, y), 2.0))
            .then_some((x, y))
        })
        .collect()
}

fn features(px: &[(f64, f64)]) -> Features {
    let mut f = Features::default();
    for &(x, y) in px {
        f.keypoints.push(Keypoint {
            x: x as f32,
            y: y as f32,
            octave: 0,
            angle: 0.0,
            response: 1.0,
            size: 31.0,
        });
        f.descriptors.push([0; 32]);
    }
    f
}

/// Frames 0 and 6 of a forward drive at 2.1 m/s (0.42 m between the views, 6.5° off the
/// optical axis, the head turning 0.08°) with 10 % wrong matches: the camera, the two
/// frames, the matches (keypoint i with i) and the true reference → current motion.
struct WindscreenPair {
    cam: Camera,
    reference: Frame,
    cur: Frame,
    matches: Vec<(u32, u32)>,
    t21: Isometry3<f64>,
}

fn windscreen_pair(seed: u64) -> WindscreenPair {
    let cam = camera();
    let mut rng = Rng::new(seed);
    // Pillars, walls, parked cars and the far end of a garage hall.
    let points: Vec<Vector3<f64>> = (0..4000)
        .map(|_| {
            let z = 3.0 + 37.0 * rng.uniform().powi(2);
            Vector3::new(rng.range(-12.0, 12.0), rng.range(-1.2, 1.5), z)
        })
        .collect();
    let twc0 = Isometry3::identity();
    let twc1 = Isometry3::from_parts(
        Translation3::new(0.015, -0.045, 0.42),
        UnitQuaternion::from_euler_angles(0.0008, 0.0012, 0.0003),
    );
    let (a, b) = (
        view(&cam, &points, &twc0, &mut rng),
        view(&cam, &points, &twc1, &mut rng),
    );
    let mut pa = Vec::new();
    let mut pb = Vec::new();
    for (x, y) in a.iter().zip(&b) {
        if let (Some(x), Some(y)) = (x, y) {
            pa.push(*x);
            pb.push(*y);
        }
    }
    pa.truncate(400);
    pb.truncate(pa.len());
    // One match in ten is wrong: its second keypoint is another one of the band.
    let n = pb.len();
    for k in (0..n).step_by(10) {
        pb[k] = pb[(k * 7 + 13) % n];
    }
    let (mut reference, mut cur) = (Frame::default(), Frame::default());
    reference.load(0, &features(&pa), &cam);
    cur.load(1, &features(&pb), &cam);
    WindscreenPair {
        cam,
        reference,
        cur,
        matches: (0..n as u32).map(|i| (i, i)).collect(),
        t21: twc1.inverse() * twc0,
    }
}

/// Initialises on [`windscreen_pair`] with the world branch's least parallax; `None` when
/// it declined.
fn init_on(p: &WindscreenPair, lo_ransac: bool) -> Option<Isometry3<f64>> {
    let cfg = InitConfig {
        // The world branch's least parallax (`BranchConfig::for_context`).
        min_parallax_deg: 0.75,
        lo_ransac,
        ..InitConfig::default()
    };
    let pyramid = ScalePyramid::new(1.2, 8);
    initialize(&p.cam, &pyramid, &p.reference, &p.cur, &p.matches, &cfg)
        .expect("initialise")
        .map(|r| r.t21)
}

/// The errors of the reconstructed motion on seed `seed`: (rotation °, translation
/// direction °), or `None` when the initialiser declined.
fn windscreen_init(seed: u64, lo_ransac: bool) -> Option<(f64, f64)> {
    let p = windscreen_pair(seed);
    let t21 = init_on(&p, lo_ransac)?;
    let rot = (t21.rotation * p.t21.rotation.inverse())
        .angle()
        .to_degrees();
    let dir = t21
        .translation
        .vector
        .normalize()
        .dot(&p.t21.translation.vector.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    Some((rot, dir))
}

/// (worst rotation error °, worst direction error °, pairs declined) over 12 seeds.
fn windscreen_inits(lo_ransac: bool) -> (f64, f64, usize) {
    let mut worst = (0.0f64, 0.0f64);
    let mut declined = 0;
    for seed in 1..=12 {
        match windscreen_init(seed, lo_ransac) {
            Some((rot, dir)) => {
                eprintln!(
                    "LO-RANSAC {lo_ransac}, seed {seed}: rotation error {rot:.3}°, direction error {dir:.2}°"
                );
                worst = (worst.0.max(rot), worst.1.max(dir));
            }
            None => {
                eprintln!("LO-RANSAC {lo_ransac}, seed {seed}: declined");
                declined += 1;
            }
        }
    }
    (worst.0, worst.1, declined)
}

#[test]
fn a_forward_motion_seen_through_the_windscreen_initialises_along_the_road() {
    let (rot, dir, declined) = windscreen_inits(true);
    let (rot_r, dir_r, declined_r) = windscreen_inits(false);
    eprintln!(
        "worst: with LO-RANSAC {rot:.3}° / {dir:.2}° ({declined} declined), RANSAC only {rot_r:.3}° / {dir_r:.2}° ({declined_r} declined)"
    );
    // Measured: with LO-RANSAC 0.45° / 10.0° at worst, none declined; RANSAC alone 0.80° /
    // 91.6° (one sideways motion, three more 14–19° off). Declining a pair is safe (the next
    // frame is tried); a wrong motion is not.
    assert!(declined <= 2, "{declined} of 12 pairs declined");
    assert!(rot < 0.6, "rotation error up to {rot:.3}°");
    assert!(dir < 12.0, "direction error up to {dir:.2}°");
}

/// Degenerate matches (every keypoint on one image row, the second view identical) give
/// RANSAC and LO-RANSAC nothing to fit: the initialiser declines or errs cleanly, never
/// panics, and with LO-RANSAC never errs where RANSAC alone does not.
#[test]
fn degenerate_matches_are_declined_with_or_without_lo_ransac() {
    let cam = camera();
    let row: Vec<(f64, f64)> = (0..80).map(|i| (20.0 + 5.5 * i as f64, 200.0)).collect();
    let same: Vec<(f64, f64)> = vec![(240.0, 240.0); 80];
    for px in [row, same] {
        let (mut a, mut b) = (Frame::default(), Frame::default());
        a.load(0, &features(&px), &cam);
        b.load(1, &features(&px), &cam);
        let matches: Vec<(u32, u32)> = (0..px.len() as u32).map(|i| (i, i)).collect();
        let pyramid = ScalePyramid::new(1.2, 8);
        let run = |lo_ransac| {
            let cfg = InitConfig {
                lo_ransac,
                ..InitConfig::default()
            };
            initialize(&cam, &pyramid, &a, &b, &matches, &cfg).map(|r| r.is_some())
        };
        let (plain, lo) = (run(false), run(true));
        eprintln!("degenerate matches: RANSAC {plain:?}, with LO-RANSAC {lo:?}");
        assert!(
            !matches!(plain, Ok(true)),
            "RANSAC initialised on no motion"
        );
        assert!(
            !matches!(lo, Ok(true)),
            "LO-RANSAC initialised on no motion"
        );
        assert!(
            plain.is_err() || lo.is_ok(),
            "LO-RANSAC erred where RANSAC did not: {lo:?}"
        );
    }
}

/// The initialiser's cost on the 400 windscreen matches, with and without LO-RANSAC.
#[test]
#[ignore = "timing measurement (release only); figures in issue 5's note, never a timed assertion"]
fn windscreen_init_cost() {
    for lo_ransac in [false, true] {
        let mut ms = Vec::new();
        for seed in 1..=12 {
            let p = windscreen_pair(seed);
            for _ in 0..5 {
                let t0 = std::time::Instant::now();
                let _ = init_on(&p, lo_ransac);
                ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        ms.sort_by(f64::total_cmp);
        eprintln!(
            "two-view initialisation, 400 matches, LO-RANSAC {lo_ransac}: median {:.2} ms, p90 {:.2} ms (n={})",
            ms[ms.len() / 2],
            ms[ms.len() * 9 / 10],
            ms.len()
        );
    }
}
