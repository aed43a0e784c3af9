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

/// Initialises on frames 0 and 6 of a forward drive at 2.1 m/s (0.42 m between the views,
/// 6.5° off the optical axis, the head turning 0.08°) with 10 % wrong matches, and returns the errors of the
/// reconstructed motion: (rotation °, translation direction °), or `None` when it declined.
fn windscreen_init(seed: u64, lo_ransac: bool) -> Option<(f64, f64)> {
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
    let pa = &pa[..pa.len().min(400)];
    let mut pb = pb[..pa.len()].to_vec();
    // One match in ten is wrong: its second keypoint is another one of the band.
    let n = pb.len();
    for k in (0..n).step_by(10) {
        pb[k] = pb[(k * 7 + 13) % n];
    }
    let (mut fa, mut fb) = (Frame::default(), Frame::default());
    fa.load(0, &features(pa), &cam);
    fb.load(1, &features(&pb), &cam);
    let matches: Vec<(u32, u32)> = (0..n as u32).map(|i| (i, i)).collect();
    let res = initialize(
        &cam,
        &ScalePyramid::new(1.2, 8),
        &fa,
        &fb,
        &matches,
        &InitConfig {
            // The world branch's least parallax (`BranchConfig::for_context`).
            min_parallax_deg: 0.75,
            lo_ransac,
            ..InitConfig::default()
        },
    )
    .expect("initialise")?;
    let t21_gt = twc1.inverse() * twc0;
    let rot = (res.t21.rotation * t21_gt.rotation.inverse())
        .angle()
        .to_degrees();
    let dir = res
        .t21
        .translation
        .vector
        .normalize()
        .dot(&t21_gt.translation.vector.normalize())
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
