//! Small helpers shared by the perception stages: reusable `CV_8UC1` buffers and row access.
//!
//! Reuse map: every stage keeps its output `Mat`s between frames and calls [`ensure_u8`],
//! which reallocates only when the frame size changes (no per-frame allocation after warm-up).

use opencv::core::{self, Mat, Rect, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

/// Makes `m` a `CV_8UC1` image of `rows × cols`, reallocating only when its size or type
/// differs; its contents are left as they are (callers overwrite every pixel or clear it).
pub fn ensure_u8(m: &mut Mat, rows: i32, cols: i32) -> opencv::Result<()> {
    if m.rows() != rows || m.cols() != cols || m.typ() != core::CV_8UC1 {
        *m = Mat::new_rows_cols_with_default(rows, cols, core::CV_8UC1, Scalar::all(0.0))?;
    }
    Ok(())
}

/// Makes `m` a `CV_8UC1` image of `rows × cols` with every pixel set to `value`.
pub fn fill_u8(m: &mut Mat, rows: i32, cols: i32, value: u8) -> opencv::Result<()> {
    ensure_u8(m, rows, cols)?;
    m.set_to_def(&Scalar::all(f64::from(value)))?;
    Ok(())
}

/// Whether `mask` is a usable `CV_8UC1` mask of `rows × cols` (an empty `Mat` means "none").
pub fn check_mask(mask: &Mat, rows: i32, cols: i32, what: &str) -> anyhow::Result<bool> {
    if mask.empty() {
        return Ok(false);
    }
    anyhow::ensure!(
        mask.typ() == core::CV_8UC1 && mask.rows() == rows && mask.cols() == cols,
        "{what}: expected a {cols}x{rows} CV_8UC1 mask, found {}x{} of OpenCV type {}",
        mask.cols(),
        mask.rows(),
        mask.typ()
    );
    Ok(true)
}

/// Number of non-zero pixels of a `CV_8UC1` mask (0 for an empty `Mat`).
pub fn count_set(mask: &Mat) -> opencv::Result<usize> {
    if mask.empty() {
        return Ok(0);
    }
    Ok(core::count_non_zero(mask)? as usize)
}

/// Intersection over union of two `CV_8UC1` masks of the same size (non-zero = set);
/// 0 when both are empty.
pub fn mask_iou(a: &Mat, b: &Mat) -> opencv::Result<f64> {
    let (ea, eb) = (MaskExtent::of(a)?, MaskExtent::of(b)?);
    mask_iou_with(a, &ea, b, &eb)
}

/// Where a `CV_8UC1` mask's set pixels are: their bounding box and their count. Computed
/// once per mask ([`MaskExtent::of`], one scan), it lets [`mask_iou_with`] look at two
/// masks' overlap only, instead of at every pixel of the frame for every pair.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MaskExtent {
    /// Bounding box of the set pixels (empty when none is set).
    pub rect: Rect,
    /// Number of set pixels.
    pub area: usize,
}

impl MaskExtent {
    /// The extent of `mask` (an empty `Mat` has none).
    pub fn of(mask: &Mat) -> opencv::Result<MaskExtent> {
        if mask.empty() {
            return Ok(MaskExtent::default());
        }
        let rect = imgproc::bounding_rect(mask)?;
        Self::in_rect(mask, rect)
    }

    /// The extent of `mask` whose set pixels are known to lie in `within` (clipped to the
    /// mask): the bounding box is tightened and the pixels counted there only.
    pub fn in_rect(mask: &Mat, within: Rect) -> opencv::Result<MaskExtent> {
        let within = within & Rect::new(0, 0, mask.cols(), mask.rows());
        if within.width <= 0 || within.height <= 0 {
            return Ok(MaskExtent::default());
        }
        let roi = Mat::roi(mask, within)?;
        let area = core::count_non_zero(&roi)? as usize;
        if area == 0 {
            return Ok(MaskExtent::default());
        }
        let mut rect = imgproc::bounding_rect(&roi)?;
        rect.x += within.x;
        rect.y += within.y;
        Ok(MaskExtent { rect, area })
    }
}

/// [`mask_iou`] of two masks whose extents are known: the intersection is counted inside
/// the overlap of the two boxes only, the union is `area_a + area_b − intersection` (the
/// same integer ratio, so the same value, as counting every pixel).
pub fn mask_iou_with(a: &Mat, ea: &MaskExtent, b: &Mat, eb: &MaskExtent) -> opencv::Result<f64> {
    let both = ea.rect & eb.rect;
    let mut inter = 0u64;
    if both.width > 0 && both.height > 0 {
        let (x0, x1) = (both.x as usize, (both.x + both.width) as usize);
        for r in both.y..both.y + both.height {
            let ra = &a.at_row::<u8>(r)?[x0..x1];
            let rb = &b.at_row::<u8>(r)?[x0..x1];
            inter += ra
                .iter()
                .zip(rb)
                .map(|(&x, &y)| u64::from(x != 0 && y != 0))
                .sum::<u64>();
        }
    }
    let union = ea.area as u64 + eb.area as u64 - inter;
    Ok(if union == 0 {
        0.0
    } else {
        inter as f64 / union as f64
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// IoU by counting every pixel (the definition).
    fn iou_brute(a: &Mat, b: &Mat) -> f64 {
        let (mut i, mut u) = (0u64, 0u64);
        for r in 0..a.rows() {
            for (&x, &y) in a
                .at_row::<u8>(r)
                .unwrap()
                .iter()
                .zip(b.at_row::<u8>(r).unwrap())
            {
                i += u64::from(x != 0 && y != 0);
                u += u64::from(x != 0 || y != 0);
            }
        }
        if u == 0 {
            0.0
        } else {
            i as f64 / u as f64
        }
    }

    fn blobs(spots: &[(i32, i32, i32)]) -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(40, 50, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        for &(x, y, r) in spots {
            imgproc::circle(
                &mut m,
                core::Point::new(x, y),
                r,
                Scalar::all(255.0),
                -1,
                imgproc::LINE_8,
                0,
            )
            .unwrap();
        }
        m
    }

    #[test]
    fn iou_from_extents_is_the_whole_frame_iou() {
        let masks = [
            blobs(&[]),
            blobs(&[(10, 10, 5)]),
            blobs(&[(13, 11, 6)]),
            blobs(&[(40, 30, 4)]),
            blobs(&[(10, 10, 5), (40, 30, 4)]),
            blobs(&[(0, 0, 3), (49, 39, 3)]),
        ];
        for a in &masks {
            let ea = MaskExtent::of(a).unwrap();
            assert_eq!(ea.area, count_set(a).unwrap());
            for b in &masks {
                let eb = MaskExtent::of(b).unwrap();
                let want = iou_brute(a, b);
                assert_eq!(mask_iou_with(a, &ea, b, &eb).unwrap(), want);
                assert_eq!(mask_iou(a, b).unwrap(), want);
            }
        }
        // A box known to hold the mask gives the same extent; one that misses it, none.
        let m = blobs(&[(13, 11, 6)]);
        let e = MaskExtent::of(&m).unwrap();
        assert_eq!(
            MaskExtent::in_rect(&m, Rect::new(-5, -5, 100, 100)).unwrap(),
            e
        );
        assert_eq!(
            MaskExtent::in_rect(&m, Rect::new(30, 30, 5, 5)).unwrap(),
            MaskExtent::default()
        );
    }
}
