//! Alg. 1 as a policy: detection d_det + segmentation s_seg every K frames, or at once when
//! a tracked object mask is lost; between, the masks are propagated by the tracker s_tra.
//! A newly segmented object whose IoU with every tracked mask is below 0.8
//! ([`NEW_OBJECT_IOU`]) is added; one that overlaps a tracked mask at least that much
//! replaces it (the fresh segmentation stops the tracker's drift). B(t) is the union of the
//! tracked masks (`CV_8UC1`, 255 = dynamic).
//!
//! Per frame, in order: (1) the tracker moves every tracked mask to this frame and lost ones
//! are dropped; (2) this frame detects when it is the first, when K frames have passed since
//! the last detection, or when (1) lost a mask — the count restarts at every detection;
//! (3) B(t) is drawn.

use super::detect::{Detection, Detector};
use super::mat_util::{ensure_u8, mask_iou_with, MaskExtent};
use super::segment::{MaskTracker, ObjectMask, Segmenter};
use crate::capture::Frame;
use opencv::core::{Mat, Scalar};
use opencv::prelude::*;

/// Default detection interval K, frames (1/3 s at 30 FPS; the paper leaves K to the setup).
pub const DEFAULT_INTERVAL_K: u32 = 10;
/// A segmented object is new when its IoU with every tracked mask is below this (paper: 0.8).
pub const NEW_OBJECT_IOU: f64 = 0.8;

/// Options of the Alg. 1 policy (config `[perception.dynamic]`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyframeOptions {
    /// Detection interval K, frames (≥ 1).
    pub interval_k: u32,
    /// IoU below which a segmented object is added as new.
    pub new_object_iou: f64,
}

impl Default for KeyframeOptions {
    fn default() -> Self {
        KeyframeOptions {
            interval_k: DEFAULT_INTERVAL_K,
            new_object_iou: NEW_OBJECT_IOU,
        }
    }
}

/// What the policy did on a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct StepReport {
    /// Detection + segmentation ran on this frame.
    pub detected: bool,
    /// ... because a tracked mask was lost (not the schedule).
    pub on_loss: bool,
    /// Masks the tracker lost on this frame.
    pub lost: usize,
    /// New objects added.
    pub added: usize,
    /// Tracked masks replaced by a fresh segmentation.
    pub refreshed: usize,
    /// Tracked masks that the detection pass did not find again, dropped (on a detection
    /// frame B(t) is the fresh segmentation, as in Alg. 1; a stale mask is not carried on).
    pub retired: usize,
    /// Objects tracked after this frame.
    pub objects: usize,
}

/// The Alg. 1 policy and its state (tracked masks, buffers).
pub struct KeyframePolicy {
    opts: KeyframeOptions,
    since_detect: Option<u32>,
    objects: Vec<ObjectMask>,
    lost: Vec<bool>,
    boxes: Vec<Detection>,
    segs: Vec<ObjectMask>,
    /// Per tracked object: matched by this detection pass (reused buffer).
    matched: Vec<bool>,
    /// Extents of the tracked masks and of the fresh segmentations on a detection frame
    /// (reused buffers): the IoU of two masks is counted in the overlap of their boxes.
    obj_ext: Vec<MaskExtent>,
    seg_ext: Vec<MaskExtent>,
}

impl KeyframePolicy {
    /// A policy; `Err` names a bad option.
    pub fn new(opts: KeyframeOptions) -> anyhow::Result<KeyframePolicy> {
        anyhow::ensure!(
            opts.interval_k >= 1,
            "perception.dynamic.interval_k = 0: expected ≥ 1"
        );
        anyhow::ensure!(
            opts.new_object_iou > 0.0 && opts.new_object_iou <= 1.0,
            "perception.dynamic.new_object_iou = {}: expected 0 < IoU ≤ 1",
            opts.new_object_iou
        );
        Ok(KeyframePolicy {
            opts,
            since_detect: None,
            objects: Vec::new(),
            lost: Vec::new(),
            boxes: Vec::new(),
            segs: Vec::new(),
            matched: Vec::new(),
            obj_ext: Vec::new(),
            seg_ext: Vec::new(),
        })
    }

    /// Sets the detection interval K (frames; 0 is taken as 1) from the next frame on.
    pub fn set_interval_k(&mut self, k: u32) {
        self.opts.interval_k = k.max(1);
    }

    /// The tracked object masks.
    pub fn objects(&self) -> &[ObjectMask] {
        &self.objects
    }

    /// One frame of Alg. 1: updates the tracked masks and writes B(t) into `dynamic`.
    pub fn step(
        &mut self,
        frame: &Frame,
        detector: &mut dyn Detector,
        segmenter: &mut dyn Segmenter,
        tracker: &mut dyn MaskTracker,
        dynamic: &mut Mat,
    ) -> anyhow::Result<StepReport> {
        let mut rep = StepReport::default();
        tracker.track(frame, &mut self.objects, &mut self.lost)?;
        let mut i = 0;
        self.objects.retain(|_| {
            let keep = !self.lost.get(i).copied().unwrap_or(true);
            i += 1;
            keep
        });
        rep.lost = self.lost.iter().filter(|&&l| l).count();
        let due = self
            .since_detect
            .is_none_or(|n| n + 1 >= self.opts.interval_k);
        if due || rep.lost > 0 {
            rep.detected = true;
            rep.on_loss = !due;
            detector.detect(frame, &mut self.boxes)?;
            segmenter.segment(frame, &self.boxes, &mut self.segs)?;
            let n_tracked = self.objects.len();
            self.matched.clear();
            self.matched.resize(n_tracked, false);
            // One scan per mask for its extent; then each pair costs its boxes' overlap
            // (nothing for disjoint objects), not a whole frame.
            self.obj_ext.clear();
            for o in &self.objects {
                self.obj_ext.push(MaskExtent::of(&o.mask)?);
            }
            self.seg_ext.clear();
            for s in &self.segs {
                self.seg_ext.push(MaskExtent::of(&s.mask)?);
            }
            for (s, se) in self.segs.drain(..).zip(self.seg_ext.iter()) {
                let mut best = (0.0, None);
                for (j, (o, oe)) in self.objects[..n_tracked]
                    .iter()
                    .zip(&self.obj_ext)
                    .enumerate()
                {
                    let iou = mask_iou_with(&s.mask, se, &o.mask, oe)?;
                    if iou > best.0 {
                        best = (iou, Some(j));
                    }
                }
                match best {
                    (iou, Some(j)) if iou >= self.opts.new_object_iou && !self.matched[j] => {
                        self.objects[j] = s;
                        // Later segmentations are compared with the replacement.
                        self.obj_ext[j] = *se;
                        self.matched[j] = true;
                        rep.refreshed += 1;
                    }
                    _ => {
                        self.objects.push(s);
                        rep.added += 1;
                    }
                }
            }
            // Alg. 1: on a detection frame B(t) comes from d_det + s_seg; a tracked mask the
            // detector no longer finds (the object left, or the mask drifted off it) is
            // retired rather than carried on forever.
            let mut j = 0;
            let matched = &self.matched;
            self.objects.retain(|_| {
                let keep = j >= n_tracked || matched[j];
                j += 1;
                keep
            });
            rep.retired = self.matched.iter().filter(|&&m| !m).count();
            self.since_detect = Some(0);
        } else {
            self.since_detect = self.since_detect.map(|n| n + 1);
        }
        rep.objects = self.objects.len();
        let (rows, cols) = (frame.image.rows(), frame.image.cols());
        ensure_u8(dynamic, rows, cols)?;
        dynamic.set_to_def(&Scalar::all(0.0))?;
        for o in &self.objects {
            if o.mask.rows() == rows && o.mask.cols() == cols {
                // Copies 255 where the object is: an in-place union, no allocation.
                o.mask.copy_to_masked(dynamic, &o.mask)?;
            }
        }
        Ok(rep)
    }
}

#[cfg(test)]
#[path = "keyframes_tests.rs"]
mod tests;
