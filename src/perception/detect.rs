//! Detection d_det: boxes of potentially dynamic objects for the prompt
//! ("steering wheel, person, car, bicycle, motorbike"; box and text thresholds 0.25,
//! "ticket" filtered at 0.35 — [`DYNAMIC_PROMPT`], [`BOX_THRESHOLD`], [`TEXT_THRESHOLD`],
//! [`TICKET_THRESHOLD`]). Backends: [`ReplayDetector`] (ground-truth labels, for tests and for
//! everything downstream) and Grounding DINO on ONNX Runtime
//! (`crate::models::alg1::GdinoDetector`, `[stages] dynamic = "onnx"`).

use crate::capture::replay::ReplaySequence;
use crate::capture::Frame;
use opencv::core::{self, Mat, Rect, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

/// The paper's detection prompt for B(t).
pub const DYNAMIC_PROMPT: &str = "steering wheel, person, car, bicycle, motorbike";
/// Grounding DINO box threshold (paper: 0.25).
pub const BOX_THRESHOLD: f32 = 0.25;
/// Grounding DINO text threshold (paper: 0.25).
pub const TEXT_THRESHOLD: f32 = 0.25;
/// Threshold for the "ticket" phrase (paper: 0.35).
pub const TICKET_THRESHOLD: f32 = 0.35;
/// Ground-truth label of dynamic pixels in `gt/labels`.
pub const GT_LABEL_DYNAMIC: u8 = 2;
/// Connected components smaller than this (pixels) are not objects. 1: ground-truth labels
/// are exact, and a far car a few pixels wide still moves against the world.
pub const MIN_OBJECT_PX: i32 = 1;

/// One detected object.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// `[x0, y0, x1, y1]` in image pixels (x1, y1 exclusive).
    pub bbox: [i32; 4],
    /// Confidence in [0, 1].
    pub score: f32,
    /// Phrase of the prompt it matched.
    pub label: String,
}

/// The detector d_det.
pub trait Detector: Send {
    /// Backend name.
    fn name(&self) -> &str;
    /// Boxes of the dynamic objects in `frame`, into `out` (cleared first).
    fn detect(&mut self, frame: &Frame, out: &mut Vec<Detection>) -> anyhow::Result<()>;
}

/// The connected components of `gt/labels == 2` of one frame: a `CV_32S` component image
/// and the stats rows (x, y, w, h, area) of the components kept. Reusable: the replay source's
/// prefetched labels compute into one set of buffers every detection frame.
///
/// The labelling runs on the box of the dynamic pixels only (its corner on even pixel
/// coordinates, so OpenCV's 2×2-block scan meets the components in the same order and
/// numbers them as on the whole frame); the component image is 0 elsewhere.
#[derive(Default)]
pub(crate) struct Components {
    pub(crate) labels: Mat,
    pub(crate) objects: Vec<(i32, [i32; 4])>,
    dynm: Mat,
    stats: Mat,
    centroids: Mat,
    /// The part of `labels` written by the last call (the rest is 0).
    written: Rect,
}

/// Pixel connectivity of a dynamic object's component.
const CONNECTIVITY: i32 = 8;

impl Components {
    /// Splits the dynamic pixels of the labels image `gt` (`CV_8UC1`) into components,
    /// reusing the buffers.
    pub(crate) fn compute(&mut self, gt: &Mat) -> anyhow::Result<()> {
        core::compare(
            gt,
            &Scalar::all(f64::from(GT_LABEL_DYNAMIC)),
            &mut self.dynm,
            core::CMP_EQ,
        )?;
        let (rows, cols) = (self.dynm.rows(), self.dynm.cols());
        if self.labels.rows() != rows
            || self.labels.cols() != cols
            || self.labels.typ() != core::CV_32S
        {
            self.labels =
                Mat::new_rows_cols_with_default(rows, cols, core::CV_32S, Scalar::all(0.0))?;
        } else if self.written.width > 0 {
            Mat::roi_mut(&mut self.labels, self.written)?.set_to_def(&Scalar::all(0.0))?;
        }
        self.written = Rect::default();
        self.objects.clear();
        let r = imgproc::bounding_rect(&self.dynm)?;
        if r.width <= 0 || r.height <= 0 {
            return Ok(());
        }
        // Even corner: the block grid of the labelling matches the whole frame's.
        let (x0, y0) = (r.x & !1, r.y & !1);
        let roi = Rect::new(x0, y0, r.x + r.width - x0, r.y + r.height - y0);
        let n = {
            let src = Mat::roi(&self.dynm, roi)?;
            let mut dst = Mat::roi_mut(&mut self.labels, roi)?;
            imgproc::connected_components_with_stats(
                &src,
                &mut dst,
                &mut self.stats,
                &mut self.centroids,
                CONNECTIVITY,
                core::CV_32S,
            )?
        };
        self.written = roi;
        for id in 1..n {
            let s = |c: i32| self.stats.at_2d::<i32>(id, c).copied();
            let (x, y, w, h, area) = (
                s(imgproc::CC_STAT_LEFT)? + x0,
                s(imgproc::CC_STAT_TOP)? + y0,
                s(imgproc::CC_STAT_WIDTH)?,
                s(imgproc::CC_STAT_HEIGHT)?,
                s(imgproc::CC_STAT_AREA)?,
            );
            if area >= MIN_OBJECT_PX {
                self.objects.push((id, [x, y, x + w, y + h]));
            }
        }
        Ok(())
    }
}

/// Loads the labels of `frame` from `seq` and splits its dynamic pixels into components;
/// `Ok(None)` when the frame has no labels file.
pub(crate) fn dynamic_components(
    seq: &ReplaySequence,
    frame: &Frame,
) -> anyhow::Result<Option<Components>> {
    let Ok(row) = seq.frames.binary_search_by_key(&frame.index, |f| f.index) else {
        return Ok(None);
    };
    let Some(gt) = seq.load_labels(row)? else {
        return Ok(None);
    };
    let mut c = Components::default();
    c.compute(&gt)?;
    Ok(Some(c))
}

/// Intersection over union of two pixel boxes `[x0, y0, x1, y1]` (a [`Detection`]'s
/// `bbox`); 0 when both are empty.
pub fn box_iou(a: [i32; 4], b: [i32; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0) as f64;
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0) as f64;
    let area = |r: [i32; 4]| ((r[2] - r[0]).max(0) * (r[3] - r[1]).max(0)) as f64;
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Replay detector: one box per connected component of the dynamic pixels of the frame's
/// `gt/labels` (score 1, label "dynamic"); none when the frame has no labels file.
pub struct ReplayDetector {
    seq: ReplaySequence,
}

impl ReplayDetector {
    /// A replay detector over an opened drive.
    pub fn new(seq: ReplaySequence) -> ReplayDetector {
        ReplayDetector { seq }
    }
}

impl Detector for ReplayDetector {
    fn name(&self) -> &str {
        "replay"
    }
    fn detect(&mut self, frame: &Frame, out: &mut Vec<Detection>) -> anyhow::Result<()> {
        out.clear();
        if let Some(c) = dynamic_components(&self.seq, frame)? {
            out.extend(c.objects.iter().map(|&(_, bbox)| Detection {
                bbox,
                score: 1.0,
                label: "dynamic".into(),
            }));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::segment::masks_for_boxes;

    /// Labels (0 exterior, 2 dynamic) with blobs at odd and even corners, touching the
    /// border, and two in one block row.
    fn labels() -> Mat {
        let mut gt =
            Mat::new_rows_cols_with_default(61, 77, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        for (x, y, w, h) in [
            (7, 3, 5, 4),
            (1, 4, 2, 9),
            (40, 3, 3, 3),
            (33, 20, 10, 7),
            (70, 50, 7, 11),
            (15, 41, 1, 1),
            (16, 42, 4, 2),
        ] {
            imgproc::rectangle(
                &mut gt,
                core::Rect::new(x, y, w, h),
                Scalar::all(f64::from(GT_LABEL_DYNAMIC)),
                -1,
                imgproc::LINE_8,
                0,
            )
            .unwrap();
        }
        gt
    }

    #[test]
    fn components_number_objects_as_the_whole_frame_labelling() {
        let gt = labels();
        let mut dynm = Mat::default();
        core::compare(&gt, &Scalar::all(2.0), &mut dynm, core::CMP_EQ).unwrap();
        let (mut full, mut stats, mut cent) = (Mat::default(), Mat::default(), Mat::default());
        let n = imgproc::connected_components_with_stats(
            &dynm,
            &mut full,
            &mut stats,
            &mut cent,
            CONNECTIVITY,
            core::CV_32S,
        )
        .unwrap();
        let mut c = Components::default();
        // Twice: the second call reuses (and clears) the buffers of the first.
        for _ in 0..2 {
            c.compute(&gt).unwrap();
            assert_eq!(c.objects.len() as i32, n - 1);
            let diff = core::norm2(&full, &c.labels, core::NORM_INF, &core::no_array()).unwrap();
            assert_eq!(
                diff, 0.0,
                "component image differs from the whole-frame one"
            );
            for &(id, b) in &c.objects {
                let s = |k: i32| *stats.at_2d::<i32>(id, k).unwrap();
                let (x, y) = (s(imgproc::CC_STAT_LEFT), s(imgproc::CC_STAT_TOP));
                let want = [
                    x,
                    y,
                    x + s(imgproc::CC_STAT_WIDTH),
                    y + s(imgproc::CC_STAT_HEIGHT),
                ];
                assert_eq!(b, want, "component {id}");
            }
            // s_seg's mask of each component is its pixels of the whole-frame labelling.
            let boxes: Vec<Detection> = c
                .objects
                .iter()
                .map(|&(_, bbox)| Detection {
                    bbox,
                    score: 1.0,
                    label: "d".into(),
                })
                .collect();
            let mut out = Vec::new();
            masks_for_boxes(&c.labels, &c.objects, &boxes, &mut out).unwrap();
            assert_eq!(out.len(), boxes.len());
            for (m, &(id, _)) in out.iter().zip(&c.objects) {
                let mut want = Mat::default();
                core::compare(&full, &Scalar::all(f64::from(id)), &mut want, core::CMP_EQ).unwrap();
                let d = core::norm2(&want, &m.mask, core::NORM_INF, &core::no_array()).unwrap();
                assert_eq!(d, 0.0, "mask of component {id}");
                assert_eq!(m.area, core::count_non_zero(&want).unwrap() as usize);
            }
        }
        // A frame without dynamic pixels leaves no objects and an all-0 component image.
        let empty =
            Mat::new_rows_cols_with_default(61, 77, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        c.compute(&empty).unwrap();
        assert!(c.objects.is_empty());
        assert_eq!(core::count_non_zero(&c.labels).unwrap(), 0);
    }
}
