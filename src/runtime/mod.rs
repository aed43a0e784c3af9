//! The runtime spine: stage threads connected by bounded, self-measuring queues
//! ([`queue`]), a per-frame [`packet::Packet`] recycled through a pool, per-stage budgets
//! and statistics ([`stats`]), and clean shutdown at end of input or on SIGINT/SIGTERM.

pub mod adapters;
pub mod app;
pub mod degrade;
pub mod notify;
pub mod overlay_stage;
pub mod packet;
pub mod pipeline;
pub mod prefetched;
pub mod queue;
pub mod stage;
pub mod stats;
pub mod vision_stages;

pub use pipeline::{Pipeline, PipelineOptions};
pub use stage::{Stage, StageOutcome};
