//! SAM2 (s_seg, s_tra) on ONNX Runtime: masks from box prompts, and mask tracking between
//! keyframes by prompting the decoder with the previous mask's box and an inner point
//! (centroid, or the pixel farthest from the edge when the centroid falls outside).
//!
//! Export: ibaiGorordo/ONNX-SAM2-Segment-Anything (also used by X-AnyLabeling). Encoder:
//! `image` [1,3,1024,1024] (ImageNet-normalised RGB, the frame stretched to the input) →
//! `high_res_feats_0`, `high_res_feats_1`, `image_embed`. Decoder: those three plus
//! `point_coords` [1,N,2] (encoder-input pixels), `point_labels` [1,N] (1 = positive point,
//! 2 / 3 = box corners), `mask_input` [1,1,256,256], `has_mask_input` [1], `orig_im_size` [2]
//! (int32 rows, cols) → `masks` [1,M,h,w] logits, `iou_predictions` [1,M]. The best-IoU mask is
//! kept, resized to the frame if needed, and thresholded at 0.
//!
//! Loss rule (triggers Alg. 1's re-detection): a tracked mask is lost when its predicted IoU
//! falls below [`TRACK_MIN_IOU`], or its area collapses below [`TRACK_MIN_AREA_RATIO`] of the
//! previous area or below [`TRACK_MIN_AREA_PX`].

use super::config::ModelsConfig;
use super::gdino::Detection;
use super::preprocess::{fixed_hw, imagenet_blob};
use super::session::Model;
use super::spec;
use crate::capture::Frame;
use anyhow::anyhow;
use opencv::core::{self, Mat, Size};
use opencv::imgproc;
use opencv::prelude::*;
use ort::value::TensorRef;

/// SAM2's encoder input side when the export leaves it dynamic.
pub const SAM2_INPUT_SIDE: i32 = 1024;
/// Mask logits above this are inside the mask (SAM2's `mask_threshold`).
pub const MASK_LOGIT_THRESHOLD: f32 = 0.0;
/// s_tra: a tracked mask whose predicted IoU is below this is lost.
pub const TRACK_MIN_IOU: f32 = 0.5;
/// s_tra: a tracked mask whose area drops below this fraction of its previous area is lost.
pub const TRACK_MIN_AREA_RATIO: f64 = 0.2;
/// s_tra: a tracked mask smaller than this many pixels is lost.
pub const TRACK_MIN_AREA_PX: usize = 16;

/// Point label of a positive click.
const LABEL_POINT: f32 = 1.0;
/// Point labels of a box's top-left and bottom-right corners.
const LABEL_BOX_TL: f32 = 2.0;
const LABEL_BOX_BR: f32 = 3.0;

/// Identity of an encoded frame: (index, t_ns, rows, cols). Alg. 1 calls the tracker and then
/// the segmenter on the same frame; this key lets the second reuse the first's encoding.
type FrameKey = (u64, i64, i32, i32);

/// The s_tra loss rule: whether a mask re-predicted at `area` pixels with predicted IoU `iou`,
/// from a mask of `prev_area` pixels, is lost (then Alg. 1 re-detects).
pub fn is_lost(prev_area: usize, iou: f32, area: usize) -> bool {
    iou < TRACK_MIN_IOU
        || area < TRACK_MIN_AREA_PX
        || (area as f64) < TRACK_MIN_AREA_RATIO * prev_area as f64
}

/// One object mask at frame size.
#[derive(Debug, Default)]
pub struct ObjectMask {
    /// `CV_8UC1`, 255 inside.
    pub mask: Mat,
    /// The decoder's predicted IoU of the kept mask.
    pub iou: f32,
    /// Pixels inside.
    pub area: usize,
    /// Bounding box `[x0, y0, x1, y1]` of the mask (pixels; x1, y1 exclusive), zeros when empty.
    pub bbox: [f32; 4],
}

/// SAM2 encoder + decoder.
pub struct Sam2 {
    encoder: Model,
    decoder: Model,
    enc_hw: (i32, i32),
    mask_in_hw: (usize, usize),
    frame_hw: (i32, i32),
    encoded: Option<FrameKey>,
    encoder_runs: u64,
    resized: Mat,
    blob: Vec<f32>,
    feats: [([usize; 4], Vec<f32>); 3],
    mask_input: Vec<f32>,
    coords: Vec<f32>,
    labels: Vec<f32>,
    logits: Mat,
}

const FEAT_NAMES: [&str; 3] = ["high_res_feats_0", "high_res_feats_1", "image_embed"];

impl Sam2 {
    /// Opens `[models] segment_encoder` and `segment_decoder`.
    pub fn new(cfg: &ModelsConfig) -> anyhow::Result<Self> {
        cfg.validate()?;
        let enc = cfg
            .segment_encoder
            .as_deref()
            .ok_or_else(|| anyhow!("[models] segment_encoder is not set"))?;
        let dec = cfg
            .segment_decoder
            .as_deref()
            .ok_or_else(|| anyhow!("[models] segment_decoder is not set"))?;
        let encoder = Model::open(cfg, enc, &spec::SEGMENT_ENCODER)?;
        let decoder = Model::open(cfg, dec, &spec::SEGMENT_DECODER)?;
        let enc_hw =
            fixed_hw(&encoder.input_dims("image")).unwrap_or((SAM2_INPUT_SIDE, SAM2_INPUT_SIDE));
        let mask_in_hw = match fixed_hw(&decoder.input_dims("mask_input")) {
            Some((h, w)) => (h as usize, w as usize),
            None => ((enc_hw.0 / 4) as usize, (enc_hw.1 / 4) as usize),
        };
        Ok(Sam2 {
            encoder,
            decoder,
            enc_hw,
            mask_in_hw,
            frame_hw: (0, 0),
            encoded: None,
            encoder_runs: 0,
            resized: Mat::default(),
            blob: Vec::new(),
            feats: Default::default(),
            mask_input: vec![0.0; mask_in_hw.0 * mask_in_hw.1],
            coords: Vec::new(),
            labels: Vec::new(),
            logits: Mat::default(),
        })
    }

    /// Encodes `frame` unless it is the frame encoded last (same index, time and size):
    /// the image encoder runs once per frame however many stages prompt it. Returns whether
    /// it ran.
    pub fn ensure_image(&mut self, frame: &Frame) -> anyhow::Result<bool> {
        if self.encoded == Some(frame_key(frame)) {
            return Ok(false);
        }
        self.set_image(frame)?;
        Ok(true)
    }

    /// How many times the image encoder has run (tests check it runs once per frame).
    pub fn encoder_runs(&self) -> u64 {
        self.encoder_runs
    }

    /// Encodes a frame (always; prompts then reuse the features). See [`Sam2::ensure_image`].
    pub fn set_image(&mut self, frame: &Frame) -> anyhow::Result<()> {
        self.encoded = None;
        let (eh, ew) = self.enc_hw;
        imagenet_blob(
            &frame.image,
            eh,
            ew,
            imgproc::INTER_LINEAR,
            &mut self.resized,
            &mut self.blob,
        )?;
        let path = &self.encoder.path;
        let input = TensorRef::from_array_view((
            [1usize, 3, eh as usize, ew as usize],
            self.blob.as_slice(),
        ))
        .map_err(|e| anyhow!("{}: input `image`: {e}", path.display()))?;
        let outputs = self
            .encoder
            .session
            .run(ort::inputs!["image" => input])
            .map_err(|e| anyhow!("{}: inference failed: {e}", path.display()))?;
        for (slot, name) in self.feats.iter_mut().zip(FEAT_NAMES) {
            let (shape, data) = outputs[name]
                .try_extract_tensor::<f32>()
                .map_err(|e| anyhow!("{}: output `{name}`: {e}", path.display()))?;
            slot.0 = match **shape {
                [a, b, c, d] => [a as usize, b as usize, c as usize, d as usize],
                _ => anyhow::bail!(
                    "{}: output `{name}` has shape {shape:?}, expected rank 4",
                    path.display()
                ),
            };
            slot.1.clear();
            slot.1.extend_from_slice(data);
        }
        self.frame_hw = (frame.image.rows(), frame.image.cols());
        self.encoded = Some(frame_key(frame));
        self.encoder_runs += 1;
        Ok(())
    }

    /// Segments the object in `bbox` (`[x0, y0, x1, y1]` frame pixels) of the last encoded
    /// frame, optionally with a positive point, into `out`.
    pub fn segment_box(
        &mut self,
        bbox: [f32; 4],
        point: Option<[f32; 2]>,
        out: &mut ObjectMask,
    ) -> anyhow::Result<()> {
        let (rows, cols) = self.frame_hw;
        anyhow::ensure!(rows > 0, "SAM2: segment_box before set_image");
        let (sx, sy) = (
            self.enc_hw.1 as f32 / cols as f32,
            self.enc_hw.0 as f32 / rows as f32,
        );
        self.coords.clear();
        self.labels.clear();
        self.coords
            .extend_from_slice(&[bbox[0] * sx, bbox[1] * sy, bbox[2] * sx, bbox[3] * sy]);
        self.labels.extend_from_slice(&[LABEL_BOX_TL, LABEL_BOX_BR]);
        if let Some(p) = point {
            self.coords.extend_from_slice(&[p[0] * sx, p[1] * sy]);
            self.labels.push(LABEL_POINT);
        }
        let n = self.labels.len();
        let path = &self.decoder.path;
        let e = |what: &str, err: ort::Error| anyhow!("{}: input `{what}`: {err}", path.display());
        let f = &self.feats;
        let hr0 = TensorRef::from_array_view((f[0].0, f[0].1.as_slice()))
            .map_err(|x| e(FEAT_NAMES[0], x))?;
        let hr1 = TensorRef::from_array_view((f[1].0, f[1].1.as_slice()))
            .map_err(|x| e(FEAT_NAMES[1], x))?;
        let emb = TensorRef::from_array_view((f[2].0, f[2].1.as_slice()))
            .map_err(|x| e(FEAT_NAMES[2], x))?;
        let pc = TensorRef::from_array_view(([1usize, n, 2], self.coords.as_slice()))
            .map_err(|x| e("point_coords", x))?;
        let pl = TensorRef::from_array_view(([1usize, n], self.labels.as_slice()))
            .map_err(|x| e("point_labels", x))?;
        let (mh, mw) = self.mask_in_hw;
        let mi = TensorRef::from_array_view(([1usize, 1, mh, mw], self.mask_input.as_slice()))
            .map_err(|x| e("mask_input", x))?;
        let no_mask = [0.0f32];
        let hm = TensorRef::from_array_view(([1usize], &no_mask[..]))
            .map_err(|x| e("has_mask_input", x))?;
        let size = [rows, cols];
        let os =
            TensorRef::from_array_view(([2usize], &size[..])).map_err(|x| e("orig_im_size", x))?;
        let outputs = self
            .decoder
            .session
            .run(ort::inputs![
                "image_embed" => emb, "high_res_feats_0" => hr0, "high_res_feats_1" => hr1,
                "point_coords" => pc, "point_labels" => pl, "mask_input" => mi,
                "has_mask_input" => hm, "orig_im_size" => os
            ])
            .map_err(|err| anyhow!("{}: inference failed: {err}", path.display()))?;
        let (ms, masks) = outputs["masks"]
            .try_extract_tensor::<f32>()
            .map_err(|err| anyhow!("{}: output `masks`: {err}", path.display()))?;
        let (_, ious) = outputs["iou_predictions"]
            .try_extract_tensor::<f32>()
            .map_err(|err| anyhow!("{}: output `iou_predictions`: {err}", path.display()))?;
        let (m, h, w) = match **ms {
            [_, m, h, w] if m > 0 && h > 0 && w > 0 => (m as usize, h as i32, w as i32),
            _ => anyhow::bail!(
                "{}: output `masks` has shape {ms:?}, expected [1, M, h, w]",
                path.display()
            ),
        };
        anyhow::ensure!(
            ious.len() >= m,
            "{}: `iou_predictions` has {} values for {m} masks",
            path.display(),
            ious.len()
        );
        let best = (0..m)
            .max_by(|a, b| ious[*a].total_cmp(&ious[*b]))
            .unwrap_or(0);
        let plane = (h * w) as usize;
        let view = Mat::new_rows_cols_with_data(h, w, &masks[best * plane..(best + 1) * plane])?;
        let thr = core::Scalar::all(f64::from(MASK_LOGIT_THRESHOLD));
        // Logits > threshold → 255, straight into the caller's (reused) CV_8UC1 mask.
        if (h, w) != (rows, cols) {
            imgproc::resize(
                &view,
                &mut self.logits,
                Size::new(cols, rows),
                0.0,
                0.0,
                imgproc::INTER_LINEAR,
            )?;
            core::compare(&self.logits, &thr, &mut out.mask, core::CMP_GT)?;
        } else {
            core::compare(&view, &thr, &mut out.mask, core::CMP_GT)?;
        }
        out.iou = ious[best];
        describe_mask(out)?;
        Ok(())
    }
}

/// Fills a mask's area and bounding box from its pixels.
fn describe_mask(m: &mut ObjectMask) -> opencv::Result<()> {
    m.area = core::count_non_zero(&m.mask)? as usize;
    m.bbox = if m.area == 0 {
        [0.0; 4]
    } else {
        let r = imgproc::bounding_rect(&m.mask)?;
        [
            r.x as f32,
            r.y as f32,
            (r.x + r.width) as f32,
            (r.y + r.height) as f32,
        ]
    };
    Ok(())
}

fn frame_key(frame: &Frame) -> FrameKey {
    (
        frame.index,
        frame.t_ns,
        frame.image.rows(),
        frame.image.cols(),
    )
}

/// Centroid of a binary mask, if it has pixels.
fn centroid(mask: &Mat) -> opencv::Result<Option<[f32; 2]>> {
    let mo = imgproc::moments(mask, true)?;
    Ok((mo.m00 > 0.0).then(|| [(mo.m10 / mo.m00) as f32, (mo.m01 / mo.m00) as f32]))
}

/// A positive point prompt inside a binary mask: its centroid when that pixel is set, else
/// (a ring, a crescent) the pixel farthest from the mask's edge. `dist` is a reused buffer.
pub fn inner_point(mask: &Mat, dist: &mut Mat) -> opencv::Result<Option<[f32; 2]>> {
    let Some(c) = centroid(mask)? else {
        return Ok(None);
    };
    let (x, y) = (c[0] as i32, c[1] as i32);
    if x >= 0 && y >= 0 && x < mask.cols() && y < mask.rows() && *mask.at_2d::<u8>(y, x)? != 0 {
        return Ok(Some(c));
    }
    imgproc::distance_transform(
        mask,
        dist,
        imgproc::DIST_L2,
        imgproc::DIST_MASK_3,
        core::CV_32F,
    )?;
    let mut far = core::Point::default();
    core::min_max_loc(dist, None, None, None, Some(&mut far), &core::no_array())?;
    Ok(Some([far.x as f32, far.y as f32]))
}

/// One tracked object.
#[derive(Debug, Default)]
pub struct Track {
    /// The detector's phrase.
    pub phrase: String,
    /// Current mask.
    pub mask: ObjectMask,
    /// Whether the loss rule fired on the last step.
    pub lost: bool,
}

/// s_seg on keyframes and s_tra between them; `union` gives the dynamic mask B(t).
#[derive(Debug, Default)]
pub struct MaskTracker {
    /// Live tracks.
    pub tracks: Vec<Track>,
    tmp: Mat,
    dist: Mat,
}

impl MaskTracker {
    /// Keyframe (s_seg): one mask per detection box on `frame`; replaces all tracks.
    pub fn start(
        &mut self,
        sam: &mut Sam2,
        frame: &Frame,
        detections: &[Detection],
    ) -> anyhow::Result<()> {
        sam.set_image(frame)?;
        self.tracks.resize_with(detections.len(), Track::default);
        for (t, d) in self.tracks.iter_mut().zip(detections) {
            sam.segment_box(d.bbox, None, &mut t.mask)?;
            t.phrase.clone_from(&d.phrase);
            t.lost = t.mask.area < TRACK_MIN_AREA_PX;
        }
        Ok(())
    }

    /// Between keyframes (s_tra): re-prompts each track with its previous mask's box and
    /// centroid. Returns whether any track was lost (then Alg. 1 re-detects).
    pub fn track(&mut self, sam: &mut Sam2, frame: &Frame) -> anyhow::Result<bool> {
        sam.set_image(frame)?;
        let mut any_lost = false;
        for t in &mut self.tracks {
            if t.mask.area == 0 {
                t.lost = true;
                any_lost = true;
                continue;
            }
            let prev_area = t.mask.area;
            let bbox = t.mask.bbox;
            let point = inner_point(&t.mask.mask, &mut self.dist)?;
            sam.segment_box(bbox, point, &mut t.mask)?;
            t.lost = is_lost(prev_area, t.mask.iou, t.mask.area);
            any_lost |= t.lost;
        }
        Ok(any_lost)
    }

    /// B(t): the union of all live (not lost) masks, `CV_8UC1` 255 = dynamic, at `rows × cols`.
    pub fn union(&mut self, rows: i32, cols: i32, out: &mut Mat) -> anyhow::Result<()> {
        if out.rows() != rows || out.cols() != cols || out.typ() != core::CV_8UC1 {
            *out =
                Mat::new_rows_cols_with_default(rows, cols, core::CV_8UC1, core::Scalar::all(0.0))?;
        } else {
            out.set_to_def(&core::Scalar::all(0.0))?;
        }
        for t in self.tracks.iter().filter(|t| !t.lost && t.mask.area > 0) {
            core::bitwise_or_def(&*out, &t.mask.mask, &mut self.tmp)?;
            std::mem::swap(out, &mut self.tmp);
        }
        Ok(())
    }
}
