//! The model-free mask tracker s_tra: per object, corners inside its mask on the previous
//! frame (Shi–Tomasi, in the mask's bounding box), followed by pyramidal Lucas–Kanade
//! optical flow, a similarity warp (rotation, uniform scale, translation) fitted with RANSAC,
//! and the mask warped by it. An object is lost when too few points follow, the warp has too
//! few inliers, or the warped mask mostly leaves the image.

use super::mat_util::ensure_u8;
use super::nn_warp::NnWarp;
use super::segment::{MaskTracker, ObjectMask};
use crate::capture::Frame;
use opencv::core::{self, Mat, Point2f, Scalar, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc, video};

/// Corners sampled per object.
const MAX_POINTS: i32 = 64;
/// Shi–Tomasi quality level, relative to the best corner.
const CORNER_QUALITY: f64 = 0.01;
/// Least distance between sampled corners, pixels.
const CORNER_MIN_DISTANCE: f64 = 4.0;
/// LK window, pixels.
const LK_WINDOW: i32 = 21;
/// LK pyramid levels above the base.
const LK_LEVELS: i32 = 3;
/// LK iterations and epsilon.
const LK_ITERS: i32 = 20;
/// LK convergence epsilon, pixels.
const LK_EPS: f64 = 0.03;
/// RANSAC inlier threshold of the similarity warp, pixels.
const RANSAC_PX: f64 = 3.0;
/// RANSAC iterations.
const RANSAC_ITERS: usize = 200;
/// RANSAC confidence.
const RANSAC_CONFIDENCE: f64 = 0.99;

/// Options of [`LkMaskTracker`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LkOptions {
    /// Fewer followed points (or warp inliers) than this: lost.
    pub min_points: usize,
    /// The warped mask keeps less than this share of its area (left the image): lost.
    pub min_area_kept: f32,
}

impl Default for LkOptions {
    fn default() -> Self {
        LkOptions {
            min_points: 6,
            min_area_kept: 0.3,
        }
    }
}

/// Sparse-LK mask tracker (buffers reused between frames).
pub struct LkMaskTracker {
    opts: LkOptions,
    prev: Mat,
    gray: Mat,
    have_prev: bool,
    /// LK image pyramids of `prev` and `gray`, built once per frame for all objects (not
    /// once per object and frame, as passing images to LK does); `prev_pyr_valid` says
    /// whether `prev_pyr` is `prev`'s (it is built only on frames that track something).
    prev_pyr: Vector<Mat>,
    pyr: Vector<Mat>,
    prev_pyr_valid: bool,
    corners: Vector<Point2f>,
    next: Vector<Point2f>,
    status: Vector<u8>,
    err: Vector<f32>,
    from: Vector<Point2f>,
    to: Vector<Point2f>,
    inliers: Mat,
    warped: Mat,
    nn_warp: NnWarp,
}

impl LkMaskTracker {
    /// A tracker with options.
    pub fn new(opts: LkOptions) -> LkMaskTracker {
        LkMaskTracker {
            opts,
            prev: Mat::default(),
            gray: Mat::default(),
            have_prev: false,
            prev_pyr: Vector::new(),
            pyr: Vector::new(),
            prev_pyr_valid: false,
            corners: Vector::new(),
            next: Vector::new(),
            status: Vector::new(),
            err: Vector::new(),
            from: Vector::new(),
            to: Vector::new(),
            inliers: Mat::default(),
            warped: Mat::default(),
            nn_warp: NnWarp::default(),
        }
    }

    /// Follows one mask from `self.prev` to `self.gray`; `Ok(false)` when lost.
    fn follow(&mut self, m: &mut ObjectMask) -> anyhow::Result<bool> {
        if m.area == 0 {
            return Ok(false);
        }
        let rect = imgproc::bounding_rect(&m.mask)?;
        if rect.width < 2 || rect.height < 2 {
            return Ok(false);
        }
        let prev_roi = Mat::roi(&self.prev, rect)?;
        let mask_roi = Mat::roi(&m.mask, rect)?;
        imgproc::good_features_to_track(
            &prev_roi,
            &mut self.corners,
            MAX_POINTS,
            CORNER_QUALITY,
            CORNER_MIN_DISTANCE,
            &mask_roi,
            3,
            false,
            0.04,
        )?;
        if self.corners.len() < self.opts.min_points {
            return Ok(false);
        }
        let off = Point2f::new(rect.x as f32, rect.y as f32);
        for i in 0..self.corners.len() {
            let p = self.corners.get(i)?;
            self.corners.set(i, p + off)?;
        }
        let crit = TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            LK_ITERS,
            LK_EPS,
        )?;
        video::calc_optical_flow_pyr_lk(
            &self.prev_pyr,
            &self.pyr,
            &self.corners,
            &mut self.next,
            &mut self.status,
            &mut self.err,
            Size::new(LK_WINDOW, LK_WINDOW),
            LK_LEVELS,
            crit,
            0,
            1e-4,
        )?;
        self.from.clear();
        self.to.clear();
        for i in 0..self.corners.len() {
            if self.status.get(i)? != 0 {
                self.from.push(self.corners.get(i)?);
                self.to.push(self.next.get(i)?);
            }
        }
        if self.from.len() < self.opts.min_points {
            return Ok(false);
        }
        let warp = calib3d::estimate_affine_partial_2d(
            &self.from,
            &self.to,
            &mut self.inliers,
            calib3d::RANSAC,
            RANSAC_PX,
            RANSAC_ITERS,
            RANSAC_CONFIDENCE,
            10,
        )?;
        if warp.empty() || (core::count_non_zero(&self.inliers)? as usize) < self.opts.min_points {
            return Ok(false);
        }
        // Only where the object can land is warped and counted (a clear of the reused
        // buffer, then the object's box): the same pixels as a whole-frame warpAffine.
        ensure_u8(&mut self.warped, m.mask.rows(), m.mask.cols())?;
        self.warped.set_to_def(&Scalar::all(0.0))?;
        let roi = self
            .nn_warp
            .warp_mask(&m.mask, rect, &warp, &mut self.warped)?;
        let area = if roi.width > 0 {
            core::count_non_zero(&Mat::roi(&self.warped, roi)?)? as usize
        } else {
            0
        };
        if (area as f32) < self.opts.min_area_kept * m.area as f32 {
            return Ok(false);
        }
        std::mem::swap(&mut m.mask, &mut self.warped);
        m.area = area;
        Ok(true)
    }
}

impl MaskTracker for LkMaskTracker {
    fn name(&self) -> &str {
        "lk"
    }

    fn track(
        &mut self,
        frame: &Frame,
        masks: &mut [ObjectMask],
        lost: &mut Vec<bool>,
    ) -> anyhow::Result<()> {
        lost.clear();
        lost.resize(masks.len(), true);
        if frame.image.channels() == 1 {
            frame.image.copy_to(&mut self.gray)?;
        } else {
            imgproc::cvt_color_def(&frame.image, &mut self.gray, imgproc::COLOR_BGR2GRAY)?;
        }
        let mut pyr_built = false;
        if self.have_prev && self.prev.size()? == self.gray.size()? && !masks.is_empty() {
            let win = Size::new(LK_WINDOW, LK_WINDOW);
            if !self.prev_pyr_valid {
                video::build_optical_flow_pyramid_def(
                    &self.prev,
                    &mut self.prev_pyr,
                    win,
                    LK_LEVELS,
                )?;
            }
            video::build_optical_flow_pyramid_def(&self.gray, &mut self.pyr, win, LK_LEVELS)?;
            pyr_built = true;
            for (m, l) in masks.iter_mut().zip(lost.iter_mut()) {
                *l = !self.follow(m)?;
            }
        }
        std::mem::swap(&mut self.prev, &mut self.gray);
        std::mem::swap(&mut self.prev_pyr, &mut self.pyr);
        self.prev_pyr_valid = pyr_built;
        self.have_prev = true;
        Ok(())
    }
}
