//! The windowed epipolar search for triangulation (`matcher::search_for_triangulation`)
//! against the plain double loop it replaced: the same pairs on random two-view scenes
//! (forward and sideways motion, so that candidates near and far from the epipole occur).

use super::*;
use crate::features::Descriptor;
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use crate::synth::rng::SplitMix64 as Rng;

/// The plain double loop the grouped search replaced (every pair, every test).
fn reference(
    v1: &EpiView,
    v2: &EpiView,
    r21: &Matrix3<f64>,
    t21: &Vector3<f64>,
    pyramid: &ScalePyramid,
    max_sin: f64,
) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    let e_dir = t21 / t21.norm();
    let mut best_for_2 = vec![(u32::MAX, u32::MAX); v2.keypoints.len()];
    for (i, b1) in v1.bearings.iter().enumerate() {
        if v1.matched[i] || b1.norm_squared() < 0.5 {
            continue;
        }
        let n = t21.cross(&(r21 * b1));
        let nn = n.norm();
        if nn < 1e-12 {
            continue;
        }
        let n = n / nn;
        let lvl1 = v1.keypoints[i].octave;
        let (mut best, mut second, mut bi) = (u32::MAX, u32::MAX, u32::MAX);
        for (j, b2) in v2.bearings.iter().enumerate() {
            if v2.matched[j]
                || v2.keypoints[j].octave.abs_diff(lvl1) > 1
                || b2.dot(&n).abs() > max_sin * pyramid.factor(v2.keypoints[j].octave)
                || e_dir.cross(b2).norm() < 0.01
            {
                continue;
            }
            let d = hamming(&v1.descriptors[i], &v2.descriptors[j]);
            if d < best {
                second = best;
                best = d;
                bi = j as u32;
            } else if d < second {
                second = d;
            }
        }
        if best <= TH_LOW && (best as f64) < 0.75 * second as f64 {
            let slot = &mut best_for_2[bi as usize];
            if best < slot.0 {
                *slot = (best, i as u32);
            }
        }
    }
    for (j, &(_, i)) in best_for_2.iter().enumerate() {
        if i != u32::MAX {
            out.push((i, j as u32));
        }
    }
    orientation_filter(&mut out, v1.keypoints, v2.keypoints);
    out
}

fn keypoint(rng: &mut Rng, octave: u8, angle: f32) -> Keypoint {
    Keypoint {
        x: (rng.next_f64() * 640.0) as f32,
        y: (rng.next_f64() * 480.0) as f32,
        octave,
        angle,
        response: 1.0,
        size: 31.0,
    }
}

fn noisy(rng: &mut Rng, b: Vector3<f64>, sigma: f64) -> Vector3<f64> {
    (b + Vector3::new(
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
    ) * sigma)
        .normalize()
}

#[test]
fn windowed_epipolar_search_gives_the_pairs_of_the_plain_double_loop() {
    let pyramid = ScalePyramid::new(1.2, 8);
    let mut total = 0;
    for seed in 1..=12u64 {
        let mut rng = Rng::new(0x9e37_79b9_7f4a_7c15 ^ seed);
        let axis = Unit::new_normalize(Vector3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ));
        let r21 = *Rotation3::from_axis_angle(&axis, 0.05 * rng.range(-1.0, 1.0)).matrix();
        // Odd seeds move sideways, even ones forward (the epipole inside the view).
        let t21 = if seed % 2 == 1 {
            Vector3::new(
                rng.range(-1.0, 1.0),
                0.2 * rng.range(-1.0, 1.0),
                0.3 * rng.range(-1.0, 1.0),
            )
        } else {
            Vector3::new(0.1 * rng.range(-1.0, 1.0), 0.1 * rng.range(-1.0, 1.0), 1.0)
        };
        // A narrow and a wide-angle focal length (band widths 0.004 and 0.013 at level 0).
        let max_sin = if seed % 3 == 0 {
            1.96 / 150.0
        } else {
            1.96 / 500.0
        };
        let (mut k1, mut k2) = (Vec::new(), Vec::new());
        let (mut d1, mut d2): (Vec<Descriptor>, Vec<Descriptor>) = (Vec::new(), Vec::new());
        let (mut b1, mut b2) = (Vec::new(), Vec::new());
        // True correspondences (a few bits of descriptor noise, bearing noise around the
        // epipolar tolerance), some sharing a descriptor (ties), and distractors.
        let shared: Descriptor = std::array::from_fn(|_| rng.next_u64() as u8);
        for p in 0..400usize {
            let x = Vector3::new(
                rng.range(-1.0, 1.0) * 4.0,
                rng.range(-1.0, 1.0) * 3.0,
                2.0 + rng.next_f64() * 20.0,
            );
            let mut d: Descriptor = if p.is_multiple_of(37) {
                shared
            } else {
                std::array::from_fn(|_| rng.next_u64() as u8)
            };
            let octave = (rng.next_u64() % 5) as u8;
            let angle = (rng.next_f64() * 360.0) as f32;
            k1.push(keypoint(&mut rng, octave, angle));
            d1.push(d);
            b1.push(noisy(&mut rng, x.normalize(), 0.002));
            for _ in 0..(rng.next_u64() % 8) {
                let bit = rng.next_u64() % 256;
                d[(bit / 8) as usize] ^= 1 << (bit % 8);
            }
            let o2 = (octave as i64 + (rng.next_u64() % 3) as i64 - 1).clamp(0, 7) as u8;
            k2.push(keypoint(&mut rng, o2, angle + 12.0));
            let b_true = noisy(&mut rng, (r21 * x + t21).normalize(), 0.002);
            // A decoy next to the true match: a similar descriptor, its bearing just inside
            // or just outside the epipolar band of the first view's keypoint, so whether
            // the search visits it decides the ratio test.
            let n = t21.cross(&(r21 * b1[p])).normalize();
            let q = (b_true - n * b_true.dot(&n)).normalize();
            let th = max_sin * pyramid.factor(o2);
            let sin_a = th * (0.8 + 0.4 * rng.next_f64());
            let b_decoy = q * (1.0 - sin_a * sin_a).sqrt() + n * sin_a;
            let mut dd = d;
            for _ in 0..(3 + rng.next_u64() % 6) {
                let bit = rng.next_u64() % 256;
                dd[(bit / 8) as usize] ^= 1 << (bit % 8);
            }
            d2.push(d);
            b2.push(b_true);
            k2.push(keypoint(&mut rng, o2, angle + 12.0));
            d2.push(dd);
            b2.push(b_decoy);
        }
        for _ in 0..300 {
            let b = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 1.0).normalize();
            let octave = (rng.next_u64() % 5) as u8;
            k2.push(keypoint(&mut rng, octave, 0.0));
            d2.push(std::array::from_fn(|_| rng.next_u64() as u8));
            b2.push(b);
        }
        // A keypoint the camera model could not unproject.
        b2[5] = Vector3::zeros();
        let m1: Vec<bool> = (0..k1.len())
            .map(|_| rng.next_u64().is_multiple_of(5))
            .collect();
        let m2: Vec<bool> = (0..k2.len())
            .map(|_| rng.next_u64().is_multiple_of(5))
            .collect();
        let v1 = EpiView {
            keypoints: &k1,
            descriptors: &d1,
            bearings: &b1,
            matched: &m1,
        };
        let v2 = EpiView {
            keypoints: &k2,
            descriptors: &d2,
            bearings: &b2,
            matched: &m2,
        };
        let want = reference(&v1, &v2, &r21, &t21, &pyramid, max_sin);
        let mut scratch = EpiScratch::default();
        let mut got = Vec::new();
        search_for_triangulation(
            &v1,
            &v2,
            &r21,
            &t21,
            &pyramid,
            max_sin,
            &mut scratch,
            &mut got,
        );
        assert_eq!(got, want, "seed {seed}");
        total += got.len();
    }
    // The fixture exercises the search: most true pairs are found.
    assert!(total > 12 * 150, "{total} pairs");
}
