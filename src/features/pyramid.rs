//! The image pyramid shared by both contexts, built once per frame into reused `Mat`s: level
//! l is level l − 1 resized by 1/s (bilinear, OpenCV's bit-exact `INTER_LINEAR_EXACT`, the
//! resampling OpenCV ORB uses) to `round(cols / s^l)` × `round(rows / s^l)`; level 0 is the
//! frame itself. Each level also gets the union of the context masks (nearest-neighbour from
//! level 0), which FAST uses to skip masked-out pixels, and — only when asked, and only
//! around the kept keypoints — its 7×7, σ = 2 Gaussian smoothing for the descriptors.

use super::fast::Plane;
use opencv::core::{self, Mat, Size};
use opencv::imgproc;
use opencv::prelude::*;

/// Gaussian kernel of the descriptor smoothing (OpenCV ORB, ORB-SLAM: 7×7).
const BLUR_KSIZE: i32 = 7;
/// Its σ, pixels.
const BLUR_SIGMA: f64 = 2.0;
/// Smoothed margin around the keypoints, pixels: the rotated pattern's reach (13·√2 ≈ 18.4,
/// so 19) plus the kernel's radius (3) plus 1 so no read pixel sees the part's edge.
pub(super) const SMOOTH_MARGIN: i32 = 23;

/// The pyramid's buffers; index 0 of `images` / `masks` is unused (level 0 is the caller's).
#[derive(Default)]
pub(super) struct Pyramid {
    sizes: Vec<Size>,
    images: Vec<Mat>,
    masks: Vec<Mat>,
    blurred: Vec<Mat>,
    blurred_ok: Vec<bool>,
}

impl Pyramid {
    /// Builds the levels of `gray` (continuous `CV_8UC1`) and the level masks of `union`
    /// (same size) for `scales` (s^l per level, `scales[0]` = 1).
    pub fn build(&mut self, gray: &Mat, union: &Mat, scales: &[f32]) -> opencv::Result<()> {
        let n = scales.len();
        self.sizes.clear();
        self.images.resize_with(n, Mat::default);
        self.masks.resize_with(n, Mat::default);
        self.blurred.resize_with(n, Mat::default);
        self.blurred_ok.clear();
        self.blurred_ok.resize(n, false);
        let (cols, rows) = (gray.cols(), gray.rows());
        for (l, &s) in scales.iter().enumerate() {
            // OpenCV ORB: Size(cvRound(cols / scale), cvRound(rows / scale)), float division.
            let sz = Size::new(
                (cols as f32 / s).round_ties_even() as i32,
                (rows as f32 / s).round_ties_even() as i32,
            );
            self.sizes.push(sz);
            if l == 0 {
                continue;
            }
            let (done, rest) = self.images.split_at_mut(l);
            let prev: &Mat = if l == 1 { gray } else { &done[l - 1] };
            imgproc::resize(
                prev,
                &mut rest[0],
                sz,
                0.0,
                0.0,
                imgproc::INTER_LINEAR_EXACT,
            )?;
            imgproc::resize(
                union,
                &mut self.masks[l],
                sz,
                0.0,
                0.0,
                imgproc::INTER_NEAREST,
            )?;
        }
        Ok(())
    }

    /// Size of level `l`.
    pub fn size(&self, l: usize) -> Size {
        self.sizes[l]
    }

    /// Level `l`'s image (`gray` for level 0).
    pub fn image<'a>(&'a self, gray: &'a Mat, l: usize) -> &'a Mat {
        if l == 0 {
            gray
        } else {
            &self.images[l]
        }
    }

    /// Level `l`'s union mask (`union` for level 0).
    pub fn mask<'a>(&'a self, union: &'a Mat, l: usize) -> &'a Mat {
        if l == 0 {
            union
        } else {
            &self.masks[l]
        }
    }

    /// Smooths the part of level `l` the descriptors read: `rect` (level pixels: the
    /// keypoints' bounding box) grown by [`SMOOTH_MARGIN`], once per frame per level. The
    /// smoothing treats the part's edge as the image edge (`BORDER_ISOLATED`), which keeps
    /// OpenCV on its bit-exact Gaussian; the margin keeps that edge away from every pixel read.
    pub fn smooth(&mut self, gray: &Mat, l: usize, rect: core::Rect) -> opencv::Result<()> {
        if self.blurred_ok[l] {
            return Ok(());
        }
        let sz = self.sizes[l];
        let b = &mut self.blurred[l];
        if b.size()? != sz || b.typ() != core::CV_8UC1 {
            *b = Mat::new_size_with_default(sz, core::CV_8UC1, core::Scalar::all(0.0))?;
        }
        let x0 = (rect.x - SMOOTH_MARGIN).max(0);
        let y0 = (rect.y - SMOOTH_MARGIN).max(0);
        let x1 = (rect.x + rect.width + SMOOTH_MARGIN).min(sz.width);
        let y1 = (rect.y + rect.height + SMOOTH_MARGIN).min(sz.height);
        if x1 <= x0 || y1 <= y0 {
            return Ok(());
        }
        let r = core::Rect::new(x0, y0, x1 - x0, y1 - y0);
        let src: &Mat = if l == 0 { gray } else { &self.images[l] };
        let part = Mat::roi(src, r)?;
        let mut out = Mat::roi_mut(b, r)?;
        imgproc::gaussian_blur(
            &part,
            &mut out,
            Size::new(BLUR_KSIZE, BLUR_KSIZE),
            BLUR_SIGMA,
            BLUR_SIGMA,
            core::BORDER_REFLECT_101 | core::BORDER_ISOLATED,
        )?;
        self.blurred_ok[l] = true;
        Ok(())
    }

    /// Level `l` smoothed ([`Self::smooth`] first).
    pub fn smoothed(&self, l: usize) -> &Mat {
        &self.blurred[l]
    }
}

/// A continuous `CV_8UC1` `Mat` as a [`Plane`].
pub(super) fn plane(m: &Mat) -> anyhow::Result<Plane<'_>> {
    anyhow::ensure!(
        m.typ() == core::CV_8UC1 && m.is_continuous(),
        "features: expected a continuous CV_8UC1 image, found type {}",
        m.typ()
    );
    let cols = m.cols().max(0) as usize;
    Ok(Plane {
        data: if m.empty() { &[] } else { m.data_bytes()? },
        step: cols,
        cols,
        rows: m.rows().max(0) as usize,
    })
}
