//! Segmentation s_seg and mask tracking s_tra giving the dynamic mask B(t): the
//! [`Segmenter`] and [`MaskTracker`] traits, the [`ReplaySegmenter`] (ground-truth labels)
//! and the model-free [`LkMaskTracker`] ([`super::lk_tracker`]); SAM2 on ONNX Runtime is
//! `crate::models::alg1::{Sam2Segmenter, Sam2Tracker}` (`[stages] dynamic = "onnx"`).

use super::detect::{box_iou, dynamic_components, Detection};
use crate::capture::replay::ReplaySequence;
use crate::capture::Frame;
use opencv::core::{self, Mat, Rect, Scalar};
use opencv::prelude::*;

pub use super::lk_tracker::{LkMaskTracker, LkOptions};

/// One object's mask at frame size (`CV_8UC1`, 255 = object).
pub struct ObjectMask {
    /// The mask.
    pub mask: Mat,
    /// Pixels set.
    pub area: usize,
}

/// The segmenter s_seg: one mask per box.
pub trait Segmenter: Send {
    /// Backend name.
    fn name(&self) -> &str;
    /// Masks of the objects in `boxes` on `frame`, into `out` (cleared first; an object
    /// with no mask is left out).
    fn segment(
        &mut self,
        frame: &Frame,
        boxes: &[Detection],
        out: &mut Vec<ObjectMask>,
    ) -> anyhow::Result<()>;
}

/// The mask tracker s_tra. Called on **every** frame, in order, so it always knows the
/// previous image.
pub trait MaskTracker: Send {
    /// Backend name.
    fn name(&self) -> &str;
    /// Moves each mask from the previous frame to `frame` in place; `lost[i]` (resized to
    /// `masks.len()`) says which could not be followed (their masks are then unspecified).
    fn track(
        &mut self,
        frame: &Frame,
        masks: &mut [ObjectMask],
        lost: &mut Vec<bool>,
    ) -> anyhow::Result<()>;
}

/// Replay segmenter: for each box, the dynamic component of `gt/labels` that the box
/// covers best (the component a [`super::detect::ReplayDetector`] box came from).
pub struct ReplaySegmenter {
    seq: ReplaySequence,
}

impl ReplaySegmenter {
    /// A replay segmenter over an opened drive.
    pub fn new(seq: ReplaySequence) -> ReplaySegmenter {
        ReplaySegmenter { seq }
    }
}

/// The replay s_seg: for each box, the connected component of `labels` (ids, with their
/// boxes in `objects`) that it overlaps best by box IoU, as a mask appended to `out`; boxes
/// that overlap none are skipped. Each object's box must hold its whole component (as
/// `Components` gives it): the mask is compared inside that box only. Shared by the
/// file-reading and the prefetched segmenters.
pub fn masks_for_boxes(
    labels: &Mat,
    objects: &[(i32, [i32; 4])],
    boxes: &[Detection],
    out: &mut Vec<ObjectMask>,
) -> anyhow::Result<()> {
    for b in boxes {
        let best = objects
            .iter()
            .map(|&(id, r)| (box_iou(r, b.bbox), id, r))
            .max_by(|x, y| x.0.total_cmp(&y.0));
        let Some((iou, id, r)) = best else { continue };
        if iou <= 0.0 {
            continue;
        }
        // The component lies in its box: the mask is compared there only (one zeroed
        // frame-size buffer per object, no whole-frame compare per box).
        let rect = Rect::new(r[0], r[1], r[2] - r[0], r[3] - r[1])
            & Rect::new(0, 0, labels.cols(), labels.rows());
        let mut mask = Mat::zeros(labels.rows(), labels.cols(), core::CV_8UC1)?.to_mat()?;
        let mut area = 0;
        if rect.width > 0 && rect.height > 0 {
            let src = Mat::roi(labels, rect)?;
            let mut dst = Mat::roi_mut(&mut mask, rect)?;
            core::compare(&src, &Scalar::all(f64::from(id)), &mut dst, core::CMP_EQ)?;
            area = core::count_non_zero(&dst)? as usize;
        }
        out.push(ObjectMask { mask, area });
    }
    Ok(())
}

impl Segmenter for ReplaySegmenter {
    fn name(&self) -> &str {
        "replay"
    }
    fn segment(
        &mut self,
        frame: &Frame,
        boxes: &[Detection],
        out: &mut Vec<ObjectMask>,
    ) -> anyhow::Result<()> {
        out.clear();
        let Some(c) = dynamic_components(&self.seq, frame)? else {
            return Ok(());
        };
        masks_for_boxes(&c.labels, &c.objects, boxes, out)
    }
}
