//! Sub-pixel keypoint positions: Förstner's corner operator (one step of what OpenCV's
//! `cornerSubPix` iterates). FAST places a corner on its level's integer grid, ±0.5 level
//! pixels (±0.5 · 1.2^l level-0 pixels) from where the corner is; that quantisation moves
//! with the view, so every pose and map point estimated from the keypoint inherits it. The
//! corner point q is the one that minimises Σ w (gᵢ · (q − pᵢ))² over a window: every image
//! gradient gᵢ is perpendicular to the line from pᵢ to the corner. Solved in closed form:
//! q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p.

use super::fast::Plane;

/// Half-width of the window (level pixels): 9 × 9 gradients around the FAST corner.
const RADIUS: usize = 4;
/// Side of the window.
const SIDE: usize = 2 * RADIUS + 1;
/// σ of the Gaussian weights (level pixels), centred on the current estimate.
const SIGMA: f32 = 1.5;
/// Steps: each re-centres the weights on the last estimate (cornerSubPix re-centres its
/// window); the first from the integer position.
const STEPS: usize = 3;
/// Least roundness 4·det / trace² of the structure tensor (1 = isotropic, 0 = a straight
/// edge, along which the position is undetermined) for the refinement to be taken.
const MIN_ROUNDNESS: f32 = 0.1;
/// Largest offset a caller may allow (level pixels): beyond it the window (±4 px) no longer
/// holds the corner's edges on all sides.
pub(super) const MAX_OFFSET: f32 = 3.0;

/// exp(k (p − q)²) at the window's positions p = −RADIUS..=RADIUS, by the recurrence
/// w(p + 1) = w(p) · r(p), r(p + 1) = r(p) · exp(2k): three `exp` instead of one per position
/// (the refinement's main cost).
#[inline]
fn gauss_row(k: f32, q: f32) -> [f32; SIDE] {
    let p0 = -(RADIUS as f32) - q;
    let mut w = (k * p0 * p0).exp();
    let mut r = (k * (2.0 * p0 + 1.0)).exp();
    let c = (2.0 * k).exp();
    let mut out = [0f32; SIDE];
    for o in out.iter_mut() {
        *o = w;
        w *= r;
        r *= c;
    }
    out
}

/// The sub-pixel offset (dx, dy), level pixels, of the corner at integer (`x`, `y`) of
/// `img`; (0, 0) where the window leaves the image, the gradients do not pin a point (an
/// edge, a flat patch) or the point lies more than `max_offset` (≤ [`MAX_OFFSET`]) away on
/// an axis. FAST's maximum often lies a pixel or two inside the corner, so a small
/// `max_offset` refuses many, and a corner refined in one frame but not in the next is
/// worse than none (`subpixel_keypoints_follow_a_subpixel_shift`'s frame: 1.45 px RMS with
/// 1 px, 0.34 px with 3, 1.03 px unrefined).
pub(super) fn offset(img: &Plane<'_>, x: usize, y: usize, max_offset: f32) -> (f32, f32) {
    let max_offset = max_offset.min(MAX_OFFSET);
    // The gradients reach one pixel beyond the window.
    let reach = RADIUS + 1;
    if x < reach || y < reach || x + reach >= img.cols || y + reach >= img.rows {
        return (0.0, 0.0);
    }
    let at = |c: usize, r: usize| f32::from(img.data[r * img.step + c]);
    // The window's gradient products, once.
    let mut g = [[(0f32, 0f32, 0f32); SIDE]; SIDE];
    for (j, row) in g.iter_mut().enumerate() {
        let r = y + j - RADIUS;
        for (i, v) in row.iter_mut().enumerate() {
            let c = x + i - RADIUS;
            let gx = 0.5 * (at(c + 1, r) - at(c - 1, r));
            let gy = 0.5 * (at(c, r + 1) - at(c, r - 1));
            *v = (gx * gx, gx * gy, gy * gy);
        }
    }
    let k = -0.5 / (SIGMA * SIGMA);
    let (mut qx, mut qy) = (0f32, 0f32);
    for _ in 0..STEPS {
        let (wx, wy) = (gauss_row(k, qx), gauss_row(k, qy));
        let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0f32, 0f32, 0f32, 0f32, 0f32);
        for (j, row) in g.iter().enumerate() {
            let py = j as f32 - RADIUS as f32;
            for (i, &(xx, xy, yy)) in row.iter().enumerate() {
                let px = i as f32 - RADIUS as f32;
                let w = wx[i] * wy[j];
                let (xx, xy, yy) = (w * xx, w * xy, w * yy);
                a11 += xx;
                a12 += xy;
                a22 += yy;
                b1 += xx * px + xy * py;
                b2 += xy * px + yy * py;
            }
        }
        let det = a11 * a22 - a12 * a12;
        let trace = a11 + a22;
        if trace.is_nan() || trace <= 0.0 || 4.0 * det < MIN_ROUNDNESS * trace * trace {
            return (0.0, 0.0);
        }
        qx = (a22 * b1 - a12 * b2) / det;
        qy = (a11 * b2 - a12 * b1) / det;
        if qx.abs() > max_offset || qy.abs() > max_offset {
            return (0.0, 0.0);
        }
    }
    (qx, qy)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Side of the test images.
    const N: usize = 24;

    /// A 24 × 24 image of a dark quadrant whose corner is at (`cx`, `cy`), anti-aliased by
    /// area coverage (16 × 16 samples per pixel).
    fn quadrant(cx: f32, cy: f32) -> Vec<u8> {
        let n = N;
        let mut img = vec![0u8; n * n];
        for r in 0..n {
            for c in 0..n {
                let mut cover = 0u32;
                for sy in 0..16 {
                    for sx in 0..16 {
                        let x = c as f32 - 0.5 + (sx as f32 + 0.5) / 16.0;
                        let y = r as f32 - 0.5 + (sy as f32 + 0.5) / 16.0;
                        if x < cx && y < cy {
                            cover += 1;
                        }
                    }
                }
                img[r * n + c] = (220.0 - 180.0 * cover as f32 / 256.0).round() as u8;
            }
        }
        img
    }

    fn plane(data: &[u8]) -> Plane<'_> {
        Plane {
            data,
            step: N,
            cols: N,
            rows: N,
        }
    }

    #[test]
    fn gauss_row_matches_exp() {
        let k = -0.5 / (SIGMA * SIGMA);
        for q in [0.0f32, 0.37, -1.8, 2.9] {
            for (i, w) in gauss_row(k, q).iter().enumerate() {
                let p = i as f32 - RADIUS as f32;
                let e = (k * (p - q) * (p - q)).exp();
                assert!(
                    (w - e).abs() <= 1e-5 * e.max(1e-3),
                    "q {q} p {p}: {w} vs {e}"
                );
            }
        }
    }

    #[test]
    fn follows_a_corner_between_pixels() {
        // Förstner's point of a discrete L corner sits a constant fraction of a pixel inside
        // it (the gradients of the inner corner pixels point along the diagonal); what
        // matters for tracking is that it moves with the corner, which FAST's grid does not.
        let mut bias = Vec::new();
        for i in 0..=10 {
            let (cx, cy) = (11.5 + 0.1 * i as f32, 12.4 - 0.09 * i as f32);
            let img = quadrant(cx, cy);
            // Pixel c covers [c − 0.5, c + 0.5]: the corner is (cx, cy) in those units.
            let (x, y) = (cx.round() as usize, cy.round() as usize);
            let (dx, dy) = offset(&plane(&img), x, y, MAX_OFFSET);
            bias.push((x as f32 + dx - cx, y as f32 + dy - cy));
        }
        // Over a pixel of shifts FAST's integer position would be off by up to ±0.5 px.
        let n = bias.len() as f32;
        let bx = bias.iter().map(|b| b.0).sum::<f32>() / n;
        let by = bias.iter().map(|b| b.1).sum::<f32>() / n;
        assert!(bx.abs() < 0.25 && by.abs() < 0.25, "bias {bias:?}");
        for &(x, y) in &bias {
            assert!(
                (x - bx).abs() < 0.1 && (y - by).abs() < 0.1,
                "the refined corner does not follow the corner: errors {bias:?}"
            );
        }
    }

    #[test]
    fn an_edge_or_flat_patch_or_the_border_keeps_the_integer_position() {
        let flat = vec![128u8; 24 * 24];
        assert_eq!(offset(&plane(&flat), 12, 12, MAX_OFFSET), (0.0, 0.0));
        // A vertical edge: no point along it is preferred.
        let edge: Vec<u8> = (0..24 * 24)
            .map(|i| if i % 24 < 12 { 40 } else { 220 })
            .collect();
        assert_eq!(offset(&plane(&edge), 12, 12, MAX_OFFSET), (0.0, 0.0));
        let img = quadrant(12.0, 12.0);
        assert_eq!(offset(&plane(&img), 3, 12, MAX_OFFSET), (0.0, 0.0));
        assert_eq!(offset(&plane(&img), 12, 20, MAX_OFFSET), (0.0, 0.0));
    }
}
