//! ONNX model backends (Depth Anything V2, Grounding DINO, SAM2, SuperPoint + LightGlue),
//! loaded with ONNX Runtime only when configured; the model-free default never needs them.
//!
//! Reuse map: the stage traits (`perception::depth::DepthEstimator`) and types
//! (`perception::depth::DepthMap`, `features::Keypoint`) come from their rooms; this room adds
//! the ONNX Runtime loading ([`session`]), the export specs checked at start-up ([`spec`]),
//! shared pre-processing ([`preprocess`]), one file per backend ([`depth`], [`gdino`] with its
//! [`wordpiece`] tokenizer), Alg. 1 on Grounding DINO + SAM2 ([`alg1`]), and the `models check`
//! tool.

pub mod alg1;
pub mod cli;
pub mod config;
pub mod depth;
pub mod gdino;
pub mod preprocess;
pub mod sam2;
pub mod session;
pub mod spec;
pub mod superpoint;
pub mod wordpiece;

#[cfg(test)]
pub(crate) mod test_models;

pub use alg1::dynamic_backends;
pub use cli::{run_cli, ModelsArgs};
pub use config::{ModelsConfig, Provider};
pub use depth::DepthAnythingV2;
pub use gdino::{Detection, DetectionSet, GroundingDino};
pub use sam2::{MaskTracker, ObjectMask, Sam2, Track};
pub use session::Model;
pub use superpoint::{LightGlue, Match, SpFeatures, SuperPoint};
