//! Orientation by intensity centroid and rBRIEF descriptors, OpenCV ORB's arithmetic: the
//! angle is `fastAtan2(m01, m10)` of the moments of the circular 31-px patch on the level
//! image; the descriptor compares 256 point pairs of [`BIT_PATTERN_31`], rotated by the angle
//! and rounded, on the level image smoothed by a 7×7, σ = 2 Gaussian.

use super::fast::Plane;
use super::pattern::BIT_PATTERN_31;
use super::{Descriptor, DESCRIPTOR_BYTES};

/// Half the ORB patch (31 px): the radius of the orientation disc.
pub(super) const HALF_PATCH: usize = 15;

/// The orientation disc's half-widths per row, `u_max[v]` (OpenCV ORB's construction, which
/// makes the disc symmetric).
pub(super) fn disc_half_widths() -> [usize; HALF_PATCH + 2] {
    let mut umax = [0usize; HALF_PATCH + 2];
    let hp = HALF_PATCH as f64;
    let vmax = (hp * std::f64::consts::SQRT_2 / 2.0 + 1.0).floor() as usize;
    let vmin = (hp * std::f64::consts::SQRT_2 / 2.0).ceil() as usize;
    for (v, u) in umax.iter_mut().enumerate().take(vmax + 1) {
        *u = (hp * hp - (v * v) as f64).sqrt().round_ties_even() as usize;
    }
    let mut v0 = 0;
    let mut v = HALF_PATCH;
    while v >= vmin {
        while umax[v0] == umax[v0 + 1] {
            v0 += 1;
        }
        umax[v] = v0;
        v0 += 1;
        v -= 1;
    }
    umax
}

/// Intensity-centroid moments (m01, m10) of the disc about (x, y) on `img`; the caller
/// keeps (x, y) at least [`HALF_PATCH`] from every edge.
pub(super) fn moments(
    img: Plane<'_>,
    umax: &[usize; HALF_PATCH + 2],
    x: usize,
    y: usize,
) -> (i32, i32) {
    let step = img.step;
    let c = y * step + x;
    let p = img.data;
    let h = HALF_PATCH as isize;
    let mut m10 = 0i32;
    for u in -h..=h {
        m10 += u as i32 * i32::from(p[c.wrapping_add_signed(u)]);
    }
    let mut m01 = 0i32;
    for (v, &half) in umax.iter().enumerate().take(HALF_PATCH + 1).skip(1) {
        let d = half as isize;
        let (above, below) = (c + v * step, c - v * step);
        let mut v_sum = 0i32;
        for u in -d..=d {
            let plus = i32::from(p[above.wrapping_add_signed(u)]);
            let minus = i32::from(p[below.wrapping_add_signed(u)]);
            v_sum += plus - minus;
            m10 += u as i32 * (plus + minus);
        }
        m01 += v as i32 * v_sum;
    }
    (m01, m10)
}

/// The pattern's points as floats: x of point i (two points per bit).
static PATTERN_X: [f32; 512] = pattern_coords(0);
/// The pattern's points as floats: y of point i.
static PATTERN_Y: [f32; 512] = pattern_coords(1);

/// Coordinate `axis` (0 = x, 1 = y) of the 512 pattern points, in bit order.
const fn pattern_coords(axis: usize) -> [f32; 512] {
    let mut out = [0f32; 512];
    let mut i = 0;
    while i < 256 {
        out[2 * i] = BIT_PATTERN_31[i][axis] as f32;
        out[2 * i + 1] = BIT_PATTERN_31[i][2 + axis] as f32;
        i += 1;
    }
    out
}

/// The rBRIEF descriptor of a keypoint at (x, y) on the smoothed level `img` with angle
/// `angle_deg` (OpenCV convention); the caller keeps (x, y) at least 19 px from every edge
/// (the rotated pattern reaches 13·√2 px).
pub(super) fn descriptor(img: Plane<'_>, x: usize, y: usize, angle_deg: f32) -> Descriptor {
    // Offsets are small integers (|o| < 2²⁴), exact in f32.
    let step = img.step as f32;
    let c = y * img.step + x;
    let p = img.data;
    // OpenCV: angle *= (float)(CV_PI/180.f); a = (float)cos(angle), b = (float)sin(angle).
    let ang = angle_deg * (std::f64::consts::PI / 180.0) as f32;
    let (a, b) = (ang.cos(), ang.sin());
    // Rotated, rounded offsets of all 512 points first (a loop the compiler vectorises).
    let mut off = [0i32; 512];
    for ((o, &px), &py) in off.iter_mut().zip(&PATTERN_X).zip(&PATTERN_Y) {
        let ix = round_even(px * a - py * b);
        let iy = round_even(px * b + py * a);
        *o = (iy * step + ix) as i32;
    }
    let at = |o: i32| p[c.wrapping_add_signed(o as isize)];
    let mut d: Descriptor = [0; DESCRIPTOR_BYTES];
    for (byte, o) in d.iter_mut().zip(off.chunks_exact(16)) {
        let mut val = 0u8;
        for bit in 0..8 {
            val |= u8::from(at(o[2 * bit]) < at(o[2 * bit + 1])) << bit;
        }
        *byte = val;
    }
    d
}

/// Rounds to the nearest integer, ties to even (OpenCV's `cvRound`), for |v| < 2²²: adding
/// and removing 1.5 · 2²³ leaves no fraction bits, so IEEE round-to-nearest-even does it (one
/// add and one subtract instead of a `roundevenf` call).
#[inline]
fn round_even(v: f32) -> f32 {
    /// 1.5 · 2²³.
    const MAGIC: f32 = 12_582_912.0;
    (v + MAGIC) - MAGIC
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_even_is_cv_round() {
        for v in [
            -18.5f32, -2.5, -1.5, -0.5, -0.49, 0.0, 0.5, 1.5, 2.5, 2.51, 13.2, 18.4999,
        ] {
            assert_eq!(round_even(v), v.round_ties_even(), "{v}");
        }
    }

    #[test]
    fn disc_is_symmetric_and_round() {
        let u = disc_half_widths();
        assert_eq!(u[0], 15);
        assert_eq!(u[15], 3);
        // OpenCV's construction: non-increasing from the centre row outwards.
        assert!(u[..16].windows(2).all(|w| w[0] >= w[1]), "{u:?}");
    }

    #[test]
    fn moments_point_to_the_bright_side() {
        // A horizontal ramp brightening to the right: m10 > 0, m01 = 0, angle 0°.
        let (w, h) = (40usize, 40usize);
        let data: Vec<u8> = (0..w * h).map(|i| (i % w) as u8 * 5).collect();
        let img = Plane {
            data: &data,
            step: w,
            cols: w,
            rows: h,
        };
        let (m01, m10) = moments(img, &disc_half_widths(), 20, 20);
        assert_eq!(m01, 0);
        assert!(m10 > 0);
    }
}
