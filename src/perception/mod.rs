//! Perception, the paper's first module (context encoding): depth D(t) ([`depth`]) and its
//! 256-bin quantisation ([`quantize`]), detection d_det ([`detect`]), segmentation and mask
//! tracking s_seg / s_tra ([`segment`]), the Alg. 1 keyframe policy ([`keyframes`]) that
//! gives the dynamic mask B(t), the Alg. 2 depth-guided split into inV / extV
//! ([`context`]), the model-free split from motion when there is no depth
//! ([`motion_split`]), the split's label image for `run --save-labels` ([`labels`]), and
//! [`encoder::ContextEncoder`], the whole stage as the runtime calls it per frame.

pub mod bench;
pub mod context;
pub mod depth;
pub mod detect;
pub mod encoder;
pub mod keyframes;
pub mod labels;
pub mod lk_tracker;
pub mod mat_util;
pub mod motion_split;
pub mod nn_warp;
pub mod quantize;
pub mod segment;

#[cfg(test)]
mod acceptance_tests;
