//! Nearest-neighbour affine warp of a binary mask, computed only where the warped object
//! can land: the LK mask tracker ([`super::lk_tracker`]) moves each object's frame-size mask
//! every frame, and a whole-frame `warpAffine` per object was most of its cost.
//!
//! Bit-identical to OpenCV's `warpAffine(.., INTER_NEAREST, BORDER_CONSTANT 0)` on the whole
//! frame: the same inverse matrix and the same fixed-point source coordinates (OpenCV's
//! `AB_BITS` = 10), evaluated on the destination pixels inside the forward image of the
//! source mask's bounding box; every other destination pixel reads outside the object, so is 0.

use opencv::core::{Mat, Rect};
use opencv::prelude::*;

/// Fixed-point bits of OpenCV's warp coordinates (`AB_BITS` in imgwarp.cpp).
const AB_BITS: u32 = 10;
/// `1 << AB_BITS` as a float (`AB_SCALE`).
const AB_SCALE: f64 = (1u32 << AB_BITS) as f64;
/// Rounding term of a nearest-neighbour coordinate (`AB_SCALE / 2`).
const ROUND_DELTA: i64 = 1 << (AB_BITS - 1);
/// Pixels added around the forward image of the source box: covers the half-pixel reach of
/// nearest-neighbour rounding and the fixed-point error (≪ 1 px), with room to spare.
const ROI_MARGIN_PX: f64 = 2.0;

/// OpenCV's `saturate_cast<int>(double)`: round half to even, saturated.
fn cv_round(v: f64) -> i64 {
    v.round_ties_even()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i64
}

/// The inverse of the 2×3 forward warp `m` (row-major), as OpenCV computes it inside
/// `warpAffine` (a singular warp gives the zero matrix, as there).
fn invert(m: &[f64; 6]) -> [f64; 6] {
    let d = m[0] * m[4] - m[1] * m[3];
    let d = if d != 0.0 { 1.0 / d } else { 0.0 };
    let (a11, a22) = (m[4] * d, m[0] * d);
    let (m1, m3) = (m[1] * -d, m[3] * -d);
    let b1 = -a11 * m[2] - m1 * m[5];
    let b2 = -m3 * m[2] - a22 * m[5];
    [a11, m1, b1, m3, a22, b2]
}

/// The destination box (clipped to `cols × rows`) that can receive pixels of a source box
/// `src` under the forward warp `m`; empty when none.
fn dst_roi(m: &[f64; 6], src: Rect, cols: i32, rows: i32) -> Rect {
    let (x0, y0) = (f64::from(src.x) - 1.0, f64::from(src.y) - 1.0);
    let (x1, y1) = (f64::from(src.x + src.width), f64::from(src.y + src.height));
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for (x, y) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
        let p = [m[0] * x + m[1] * y + m[2], m[3] * x + m[4] * y + m[5]];
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let clip = |v: f64, max: i32| -> i32 {
        if v.is_nan() {
            0
        } else {
            v.clamp(0.0, f64::from(max)) as i32
        }
    };
    let (ax, ay) = (
        clip((lo[0] - ROI_MARGIN_PX).floor(), cols),
        clip((lo[1] - ROI_MARGIN_PX).floor(), rows),
    );
    let (bx, by) = (
        clip((hi[0] + ROI_MARGIN_PX).ceil() + 1.0, cols),
        clip((hi[1] + ROI_MARGIN_PX).ceil() + 1.0, rows),
    );
    if bx <= ax || by <= ay {
        Rect::default()
    } else {
        Rect::new(ax, ay, bx - ax, by - ay)
    }
}

/// The warp's reusable buffers (per-column fixed-point offsets).
#[derive(Debug, Default)]
pub struct NnWarp {
    adelta: Vec<i64>,
    bdelta: Vec<i64>,
}

impl NnWarp {
    /// Warps the `CV_8UC1` mask `src`, whose set pixels lie in `src_box`, by the forward
    /// 2×3 warp `m` (`CV_64FC1`, as `estimateAffinePartial2D` gives) into `dst` (same size,
    /// type `CV_8UC1`, already all 0): only the box returned is written, and it holds every
    /// set pixel of the result.
    pub fn warp_mask(
        &mut self,
        src: &Mat,
        src_box: Rect,
        m: &Mat,
        dst: &mut Mat,
    ) -> anyhow::Result<Rect> {
        warp_mask_nearest(src, src_box, m, dst, &mut self.adelta, &mut self.bdelta)
    }
}

/// [`NnWarp::warp_mask`] with its buffers passed in.
fn warp_mask_nearest(
    src: &Mat,
    src_box: Rect,
    m: &Mat,
    dst: &mut Mat,
    adelta: &mut Vec<i64>,
    bdelta: &mut Vec<i64>,
) -> anyhow::Result<Rect> {
    anyhow::ensure!(
        m.rows() == 2 && m.cols() == 3 && m.typ() == opencv::core::CV_64FC1,
        "warp_mask_nearest: expected a 2x3 CV_64F warp, found {}x{} of type {}",
        m.rows(),
        m.cols(),
        m.typ()
    );
    let (rows, cols) = (src.rows(), src.cols());
    anyhow::ensure!(
        dst.rows() == rows && dst.cols() == cols,
        "warp_mask_nearest: destination {}x{} is not the source's {cols}x{rows}",
        dst.cols(),
        dst.rows()
    );
    let mut fw = [0.0; 6];
    for (k, v) in fw.iter_mut().enumerate() {
        *v = *m.at_2d::<f64>((k / 3) as i32, (k % 3) as i32)?;
    }
    let det = fw[0] * fw[4] - fw[1] * fw[3];
    let roi = if det != 0.0 && det.is_finite() {
        dst_roi(&fw, src_box, cols, rows)
    } else {
        // OpenCV maps a singular warp's whole frame onto one source pixel: all of it.
        Rect::new(0, 0, cols, rows)
    };
    if roi.width == 0 {
        return Ok(roi);
    }
    let im = invert(&fw);
    // One slice for the source when it is continuous (a whole-frame mask); else row access.
    let flat = if src.is_continuous() {
        Some(src.data_bytes()?)
    } else {
        None
    };
    let step = cols as usize;
    // OpenCV: adelta[x] = round(M0·x·S), bdelta[x] = round(M3·x·S) per column, then per row
    // X0 = round((M1·y + M2)·S) + S/2, Y0 = round((M4·y + M5)·S) + S/2, X = (X0 + adelta) >> 10.
    adelta.clear();
    bdelta.clear();
    for x in roi.x..roi.x + roi.width {
        let fx = f64::from(x);
        adelta.push(cv_round(im[0] * fx * AB_SCALE));
        bdelta.push(cv_round(im[3] * fx * AB_SCALE));
    }
    let x_lo = roi.x as usize;
    for y in roi.y..roi.y + roi.height {
        let fy = f64::from(y);
        let x0 = cv_round((im[1] * fy + im[2]) * AB_SCALE) + ROUND_DELTA;
        let y0 = cv_round((im[4] * fy + im[5]) * AB_SCALE) + ROUND_DELTA;
        let out = &mut dst.at_row_mut::<u8>(y)?[x_lo..x_lo + adelta.len()];
        for ((o, &ad), &bd) in out.iter_mut().zip(adelta.iter()).zip(bdelta.iter()) {
            let sx = (x0 + ad) >> AB_BITS;
            let sy = (y0 + bd) >> AB_BITS;
            // saturate_cast<short>, then BORDER_CONSTANT 0 outside the source.
            let (sx, sy) = (
                sx.clamp(i64::from(i16::MIN), i64::from(i16::MAX)),
                sy.clamp(i64::from(i16::MIN), i64::from(i16::MAX)),
            );
            if (0..i64::from(cols)).contains(&sx) && (0..i64::from(rows)).contains(&sy) {
                let (sx, sy) = (sx as usize, sy as usize);
                *o = match flat {
                    Some(d) => d[sy * step + sx],
                    None => src.at_row::<u8>(sy as i32)?[sx],
                };
            }
        }
    }
    Ok(roi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{self, Scalar};
    use opencv::imgproc;

    /// A mask with a filled ellipse and a few isolated pixels.
    fn blob(w: i32, h: i32) -> (Mat, Rect) {
        let mut m = Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        imgproc::ellipse(
            &mut m,
            core::Point::new(w / 2, h / 2),
            core::Size::new(w / 5, h / 7),
            17.0,
            0.0,
            360.0,
            Scalar::all(255.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        for (x, y) in [(w / 2 - w / 5, h / 2), (w / 2 + 3, h / 2 + h / 7 - 1)] {
            *m.at_2d_mut::<u8>(y, x).unwrap() = 255;
        }
        let r = imgproc::bounding_rect(&m).unwrap();
        (m, r)
    }

    fn warp(angle: f64, scale: f64, tx: f64, ty: f64) -> Mat {
        let (c, s) = (scale * angle.cos(), scale * angle.sin());
        Mat::from_slice_2d(&[[c, -s, tx], [s, c, ty]]).unwrap()
    }

    #[test]
    fn matches_opencv_warp_affine_on_the_whole_frame() {
        let (w, h) = (161, 123);
        let (src, r) = blob(w, h);
        let mut cases = vec![
            warp(0.0, 1.0, 0.0, 0.0),
            warp(0.0, 1.0, 0.5, -0.5),
            warp(0.0, 1.0, 3.25, 7.75),
            warp(0.31, 1.07, -4.3, 2.9),
            warp(-0.02, 0.93, 60.0, 1.5),
            // Mostly out of the frame, and fully out of it.
            warp(0.1, 1.0, 150.0, 100.0),
            warp(0.0, 1.0, 500.0, 0.0),
            // Singular: OpenCV maps every pixel to the source origin.
            warp(0.0, 0.0, 0.0, 0.0),
        ];
        // A sweep of sub-pixel shifts and small rotations, where rounding ties happen.
        for i in 0..40 {
            let f = f64::from(i);
            cases.push(warp(
                0.003 * f,
                1.0 + 0.001 * f,
                0.125 * f - 2.0,
                0.5 - 0.0625 * f,
            ));
        }
        // Pseudo-random similarity warps of the size LK gives between frames.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for _ in 0..300 {
            cases.push(warp(
                0.2 * rnd(),
                1.0 + 0.2 * rnd(),
                30.0 * rnd(),
                30.0 * rnd(),
            ));
        }
        let mut warper = NnWarp::default();
        for m in &cases {
            let mut want = Mat::default();
            imgproc::warp_affine(
                &src,
                &mut want,
                m,
                src.size().unwrap(),
                imgproc::INTER_NEAREST,
                core::BORDER_CONSTANT,
                Scalar::all(0.0),
            )
            .unwrap();
            let mut got =
                Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, Scalar::all(0.0)).unwrap();
            let roi = warper.warp_mask(&src, r, m, &mut got).unwrap();
            let diff = core::norm2(&want, &got, core::NORM_L1, &core::no_array()).unwrap();
            // The singular warp reads the source origin (0), so its result is empty too.
            assert_eq!(diff, 0.0, "warp {:?}", m.data_typed::<f64>().unwrap());
            // Everything set lies in the returned box.
            let inside = if roi.width > 0 {
                core::count_non_zero(&Mat::roi(&got, roi).unwrap()).unwrap()
            } else {
                0
            };
            assert_eq!(inside, core::count_non_zero(&got).unwrap());
        }
    }

    #[test]
    fn rejects_a_bad_warp_matrix() {
        let (src, r) = blob(32, 32);
        let mut dst = src.clone();
        let m3 = Mat::from_slice_2d(&[[1.0f32, 0.0, 0.0], [0.0, 1.0, 0.0]]).unwrap();
        assert!(NnWarp::default().warp_mask(&src, r, &m3, &mut dst).is_err());
    }
}
