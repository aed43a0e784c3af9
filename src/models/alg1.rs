//! Alg. 1 on the ONNX backends: Grounding DINO as d_det ([`GdinoDetector`]), SAM2 as s_seg
//! ([`Sam2Segmenter`], box prompts from the detector) and s_tra ([`Sam2Tracker`], each mask
//! re-prompted with its previous box and an inner point; the loss rule [`sam2::is_lost`] makes
//! Alg. 1 re-detect). [`dynamic_backends`] builds all three for `[stages] dynamic = "onnx"`.
//!
//! Reuse map: the stage traits and the policy are `perception::{detect, segment, keyframes}`;
//! inference, pre- and post-processing are [`super::gdino`] and [`super::sam2`]. New here: the
//! adapters, and one SAM2 shared by segmenter and tracker behind a mutex, so the image encoder
//! runs once per frame ([`Sam2::ensure_image`]) — Alg. 1 tracks, then (on keyframes) segments
//! the same frame.

use super::config::ModelsConfig;
use super::gdino::{DetectionSet, GroundingDino};
use super::sam2::{self, inner_point, Sam2};
use crate::capture::Frame;
use crate::perception::detect::{Detection, Detector};
use crate::perception::encoder::DynamicBackends;
use crate::perception::mat_util::{mask_iou_with, MaskExtent};
use crate::perception::segment::{MaskTracker, ObjectMask, Segmenter};
use anyhow::anyhow;
use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;
use std::sync::{Arc, Mutex, MutexGuard};

/// s_seg keeps a mask only when the decoder's predicted IoU reaches this: a mask the tracker's
/// loss rule would drop on the next frame would only make Alg. 1 re-detect on every frame.
pub const SEG_MIN_IOU: f32 = sam2::TRACK_MIN_IOU;
/// s_seg keeps a mask only when it has at least this many pixels (the tracker's floor).
pub const SEG_MIN_AREA_PX: usize = sam2::TRACK_MIN_AREA_PX;

/// s_seg keeps one of two masks of a keyframe that overlap at least this much (the same object
/// found by two detector queries); Alg. 1's own "same object" IoU (paper: 0.8).
pub const DUPLICATE_MASK_IOU: f64 = crate::perception::keyframes::NEW_OBJECT_IOU;
/// Float noise tolerated on a box edge before it counts as touching the next pixel
/// (0.7 × 160 computes as 112.00001, which must stay 112).
pub const BOX_EDGE_EPS_PX: f32 = 1e-3;

/// One SAM2 (encoder + decoder sessions, feature buffers) shared by s_seg and s_tra.
pub type SharedSam2 = Arc<Mutex<Sam2>>;

fn lock(sam: &SharedSam2) -> anyhow::Result<MutexGuard<'_, Sam2>> {
    sam.lock()
        .map_err(|_| anyhow!("SAM2: a stage panicked while holding the model"))
}

/// Grounding DINO's float box as the stage's integer box `[x0, y0, x1, y1]` (x1, y1
/// exclusive): the pixels the float box touches (edges within [`BOX_EDGE_EPS_PX`] of a pixel
/// border snap to it), clamped to the frame.
pub fn pixel_box(b: [f32; 4], cols: i32, rows: i32) -> [i32; 4] {
    let lo = |v: f32, max: i32| ((v + BOX_EDGE_EPS_PX).floor() as i32).clamp(0, max);
    let hi = |v: f32, max: i32| ((v - BOX_EDGE_EPS_PX).ceil() as i32).clamp(0, max);
    [
        lo(b[0], cols),
        lo(b[1], rows),
        hi(b[2], cols),
        hi(b[3], rows),
    ]
}

/// d_det: Grounding DINO, both passes (dynamic-object prompt, then "ticket" removal).
pub struct GdinoDetector {
    dino: GroundingDino,
    set: DetectionSet,
    name: String,
}

impl GdinoDetector {
    /// Opens `[models] detector` and `detector_vocab`.
    pub fn new(models: &ModelsConfig) -> anyhow::Result<Self> {
        let dino = GroundingDino::new(models)?;
        let name = format!(
            "grounding-dino:{}",
            models
                .path(models.detector.as_deref().unwrap_or_default())
                .display()
        );
        Ok(GdinoDetector {
            dino,
            set: DetectionSet::default(),
            name,
        })
    }
}

impl Detector for GdinoDetector {
    fn name(&self) -> &str {
        &self.name
    }

    fn detect(&mut self, frame: &Frame, out: &mut Vec<Detection>) -> anyhow::Result<()> {
        self.dino.detect_into(frame, &mut self.set)?;
        let (rows, cols) = (frame.image.rows(), frame.image.cols());
        // Reuses the entries (and their label strings) of the previous keyframe.
        let mut n = 0;
        for d in &self.set.dynamic {
            let bbox = pixel_box(d.bbox, cols, rows);
            if bbox[2] <= bbox[0] || bbox[3] <= bbox[1] {
                continue;
            }
            if let Some(slot) = out.get_mut(n) {
                slot.bbox = bbox;
                slot.score = d.score;
                slot.label.clone_from(&d.phrase);
            } else {
                out.push(Detection {
                    bbox,
                    score: d.score,
                    label: d.phrase.clone(),
                });
            }
            n += 1;
        }
        out.truncate(n);
        Ok(())
    }
}

/// s_seg: one SAM2 mask per detector box (the decoder's best-IoU mask); masks below
/// [`SEG_MIN_IOU`] / [`SEG_MIN_AREA_PX`] and duplicates ([`DUPLICATE_MASK_IOU`]) are left out.
pub struct Sam2Segmenter {
    sam: SharedSam2,
    scratch: sam2::ObjectMask,
    /// Extents of the masks kept on this keyframe (reused): the duplicate test counts the
    /// overlap of two masks' boxes only.
    kept: Vec<MaskExtent>,
    name: String,
}

impl Sam2Segmenter {
    /// A segmenter on a shared SAM2.
    pub fn new(sam: SharedSam2, name: String) -> Self {
        Sam2Segmenter {
            sam,
            scratch: sam2::ObjectMask::default(),
            kept: Vec::new(),
            name,
        }
    }
}

impl Segmenter for Sam2Segmenter {
    fn name(&self) -> &str {
        &self.name
    }

    fn segment(
        &mut self,
        frame: &Frame,
        boxes: &[Detection],
        out: &mut Vec<ObjectMask>,
    ) -> anyhow::Result<()> {
        out.clear();
        self.kept.clear();
        if boxes.is_empty() {
            return Ok(());
        }
        let mut sam = lock(&self.sam)?;
        sam.ensure_image(frame)?;
        for b in boxes {
            let bbox = b.bbox.map(|v| v as f32);
            sam.segment_box(bbox, None, &mut self.scratch)?;
            if self.scratch.iou < SEG_MIN_IOU || self.scratch.area < SEG_MIN_AREA_PX {
                continue;
            }
            // Grounding DINO has no NMS: two queries on one object give the same mask twice.
            // The decoder's box (x1, y1 exclusive) holds every set pixel: counted there only.
            let b = self.scratch.bbox.map(|v| v as i32);
            let ext = MaskExtent::in_rect(
                &self.scratch.mask,
                opencv::core::Rect::new(b[0], b[1], b[2] - b[0], b[3] - b[1]),
            )?;
            let mut duplicate = false;
            for (kept, ke) in out.iter().zip(&self.kept) {
                if mask_iou_with(&kept.mask, ke, &self.scratch.mask, &ext)? >= DUPLICATE_MASK_IOU {
                    duplicate = true;
                    break;
                }
            }
            if duplicate {
                continue;
            }
            self.kept.push(ext);
            out.push(ObjectMask {
                mask: std::mem::take(&mut self.scratch.mask),
                area: self.scratch.area,
            });
        }
        Ok(())
    }
}

/// s_tra: each mask re-segmented on the new frame from its previous box and an inner point.
pub struct Sam2Tracker {
    sam: SharedSam2,
    scratch: sam2::ObjectMask,
    dist: Mat,
    name: String,
}

impl Sam2Tracker {
    /// A tracker on a shared SAM2.
    pub fn new(sam: SharedSam2, name: String) -> Self {
        Sam2Tracker {
            sam,
            scratch: sam2::ObjectMask::default(),
            dist: Mat::default(),
            name,
        }
    }
}

impl MaskTracker for Sam2Tracker {
    fn name(&self) -> &str {
        &self.name
    }

    fn track(
        &mut self,
        frame: &Frame,
        masks: &mut [ObjectMask],
        lost: &mut Vec<bool>,
    ) -> anyhow::Result<()> {
        lost.clear();
        lost.resize(masks.len(), false);
        if masks.is_empty() {
            // Nothing to follow: the encoder is left for the segmenter, if this is a keyframe.
            return Ok(());
        }
        let (rows, cols) = (frame.image.rows(), frame.image.cols());
        let mut sam = lock(&self.sam)?;
        sam.ensure_image(frame)?;
        for (m, l) in masks.iter_mut().zip(lost.iter_mut()) {
            if m.area == 0 || m.mask.rows() != rows || m.mask.cols() != cols {
                *l = true;
                continue;
            }
            let r = imgproc::bounding_rect(&m.mask)?;
            let bbox = [
                r.x as f32,
                r.y as f32,
                (r.x + r.width) as f32,
                (r.y + r.height) as f32,
            ];
            let point = inner_point(&m.mask, &mut self.dist)?;
            sam.segment_box(bbox, point, &mut self.scratch)?;
            *l = sam2::is_lost(m.area, self.scratch.iou, self.scratch.area);
            // The new mask into the caller's slot; the old buffer (same size) is reused next.
            std::mem::swap(&mut m.mask, &mut self.scratch.mask);
            m.area = self.scratch.area;
        }
        Ok(())
    }
}

/// The Alg. 1 backends of `[stages] dynamic = "onnx"`: Grounding DINO (d_det) and one SAM2
/// shared by s_seg and s_tra, each model loaded once. Fails at start-up naming the unset key,
/// the missing file, or the model that is not the expected export.
pub fn dynamic_backends(models: &ModelsConfig) -> anyhow::Result<DynamicBackends> {
    let missing: Vec<&str> = [
        ("detector", models.detector.is_none()),
        ("segment_encoder", models.segment_encoder.is_none()),
        ("segment_decoder", models.segment_decoder.is_none()),
    ]
    .into_iter()
    .filter_map(|(k, unset)| unset.then_some(k))
    .collect();
    anyhow::ensure!(
        missing.is_empty(),
        "[stages] dynamic = \"onnx\" needs [models] {} (Grounding DINO + SAM2 files; see \
         scripts/export-models): not set",
        missing.join(", ")
    );
    models.check_files()?;
    let detector = GdinoDetector::new(models)?;
    let sam = Arc::new(Mutex::new(Sam2::new(models)?));
    let name = format!(
        "sam2:{}",
        models
            .path(models.segment_decoder.as_deref().unwrap_or_default())
            .display()
    );
    Ok(DynamicBackends {
        detector: Box::new(detector),
        segmenter: Box::new(Sam2Segmenter::new(sam.clone(), name.clone())),
        tracker: Box::new(Sam2Tracker::new(sam, name)),
    })
}

#[cfg(test)]
#[path = "alg1_tests.rs"]
mod tests;
