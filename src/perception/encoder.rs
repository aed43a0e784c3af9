//! The context-encoding stage as the runtime calls it per frame: depth D(t) → Alg. 1
//! B(t) → Alg. 2 split (or, without depth, the motion split), with every output buffer
//! owned by the caller and reused.
//!
//! Reuse map: [`super::depth`] backends, [`super::keyframes::KeyframePolicy`] with any
//! [`Detector`] / [`Segmenter`] / [`MaskTracker`], [`ContextSplitter`], [`MotionSplitter`].

use super::context::{ContextOptions, ContextSplitter, Split, SplitOutcome, SplitSource};
use super::depth::{DepthEstimator, DepthMap};
use super::detect::Detector;
use super::keyframes::{KeyframeOptions, KeyframePolicy, StepReport};
use super::motion_split::{MotionOutcome, MotionSplitOptions, MotionSplitter};
use super::segment::{MaskTracker, Segmenter};
use crate::capture::Frame;
use opencv::core::{Mat, Scalar};
use opencv::prelude::*;

/// Options of the whole stage (config `[perception]`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionOptions {
    /// Alg. 2.
    pub context: ContextOptions,
    /// Alg. 1.
    pub dynamic: KeyframeOptions,
    /// The model-free split without depth.
    pub motion_split: MotionSplitOptions,
}

/// The Alg. 1 backends (all three or none: without them B(t) is empty).
pub struct DynamicBackends {
    /// d_det.
    pub detector: Box<dyn Detector>,
    /// s_seg.
    pub segmenter: Box<dyn Segmenter>,
    /// s_tra.
    pub tracker: Box<dyn MaskTracker>,
}

/// What the stage did on a frame (for stats: `split_source`, outcomes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncodeReport {
    /// Where the split came from.
    pub source: SplitSource,
    /// Whether the depth backend gave a map.
    pub had_depth: bool,
    /// Alg. 2's outcome (depth frames).
    pub outcome: Option<SplitOutcome>,
    /// The motion split's outcome (frames without depth).
    pub motion: Option<MotionOutcome>,
    /// Alg. 1's report (when the backends are set).
    pub dynamic: Option<StepReport>,
}

/// Depth, dynamic masks and the split of each frame.
pub struct ContextEncoder {
    depth: Box<dyn DepthEstimator>,
    dynamic: Option<(DynamicBackends, KeyframePolicy)>,
    splitter: ContextSplitter,
    motion: MotionSplitter,
}

impl ContextEncoder {
    /// The stage from options and backends; `Err` names a bad option.
    pub fn new(
        opts: &PerceptionOptions,
        depth: Box<dyn DepthEstimator>,
        dynamic: Option<DynamicBackends>,
    ) -> anyhow::Result<ContextEncoder> {
        let dynamic = match dynamic {
            Some(b) => Some((b, KeyframePolicy::new(opts.dynamic)?)),
            None => None,
        };
        Ok(ContextEncoder {
            depth,
            dynamic,
            splitter: ContextSplitter::new(&opts.context)?,
            motion: MotionSplitter::new(opts.motion_split)?,
        })
    }

    /// Sets Alg. 1's detection interval K (frames, ≥ 1) from the next frame on; `false` when
    /// there are no Alg. 1 backends. The runtime's `lengthen_k` degrade rung uses it.
    pub fn set_interval_k(&mut self, k: u32) -> bool {
        match &mut self.dynamic {
            Some((_, policy)) => {
                policy.set_interval_k(k);
                true
            }
            None => false,
        }
    }

    /// The depth backend's name.
    pub fn depth_name(&self) -> &str {
        self.depth.name()
    }

    /// One frame: `gray` is I(t) in grey (`CV_8UC1`); fills `depth` (left as is and
    /// reported `had_depth = false` when the backend has none), `dynamic` = B(t) (`CV_8UC1`,
    /// 255 = dynamic, all 0 without Alg. 1 backends) and `split`.
    pub fn encode(
        &mut self,
        frame: &Frame,
        gray: &Mat,
        depth: &mut DepthMap,
        dynamic: &mut Mat,
        split: &mut Split,
    ) -> anyhow::Result<EncodeReport> {
        let mut rep = EncodeReport {
            source: SplitSource::None,
            had_depth: false,
            outcome: None,
            motion: None,
            dynamic: None,
        };
        match &mut self.dynamic {
            Some((b, policy)) => {
                rep.dynamic = Some(policy.step(
                    frame,
                    &mut *b.detector,
                    &mut *b.segmenter,
                    &mut *b.tracker,
                    dynamic,
                )?);
            }
            None => super::mat_util::fill_u8(dynamic, gray.rows(), gray.cols(), 0)?,
        }
        rep.had_depth = self.depth.estimate_into(frame, depth)?;
        if rep.had_depth {
            rep.outcome = Some(self.splitter.split(depth, dynamic, split)?);
        } else {
            rep.motion = Some(self.motion.update(gray, split)?);
            // B(t) is masked out of the motion split too.
            if !dynamic.empty() && split.source != SplitSource::None {
                split.intra.set_to(&Scalar::all(0.0), &*dynamic)?;
                split.extra.set_to(&Scalar::all(0.0), &*dynamic)?;
            }
        }
        rep.source = split.source;
        Ok(rep)
    }
}
