//! CASB: one ORB-SLAM3-like monocular branch (map, initialisation, tracking, local mapping,
//! relocalisation), run twice: `intra` (cabin frame, inT_C) and `extra` (world, extT_C).

pub mod branch;
pub mod branch_config;
pub mod cabin_rotation_prior;
pub mod cabin_tracking_prior;
pub mod can_scale;
pub mod distance_prior;
pub mod final_trajectory;
pub mod frame;
pub mod fusion;
pub mod initializer;
pub mod local_mapping;
pub mod map;
pub mod mapping_thread;
pub mod marker_scale;
pub mod matcher;
pub mod optimizer;
pub mod patch_align;
pub mod provisional;
pub mod relocalization;
pub mod rotation_only;
pub mod self_check;
pub mod speed_prior;
pub mod tracking;

pub use branch::{BranchConfig, BranchStats, MetricScale, SlamBranch};
pub use mapping_thread::LocalMappingMode;
pub use self_check::SelfCheckConfig;

use crate::features::Features;
use crate::geometry::Pose;
use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

/// Tracking state of a branch (ORB-SLAM's state machine).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackingState {
    /// No map yet (initialising).
    NotInitialised,
    /// Tracking.
    Ok,
    /// Lost; relocalising.
    Lost,
    /// No map yet, but the camera's rotation is tracked from the initialisation's reference
    /// frame, its centre held at the reference's ([`rotation_only`]; the cabin branch).
    RotationOnly,
}

impl TrackingState {
    /// Whether a frame in this state has a pose (Ok: 6-DoF; RotationOnly: 3-DoF).
    pub fn has_pose(self) -> bool {
        matches!(self, TrackingState::Ok | TrackingState::RotationOnly)
    }
}

/// A map point seen in the current frame: where it is in the image and in the branch frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackedPoint {
    /// Pixel position in the current frame.
    pub px: Point2<f32>,
    /// Position in the branch's frame (cabin for intra, world for extra).
    pub point: Point3<f64>,
}

/// What a branch reports for one frame; reused between frames (no per-frame allocation).
#[derive(Clone, Debug)]
pub struct TrackOutput {
    /// Tracking state after this frame.
    pub state: TrackingState,
    /// Camera→frame pose (inT_C or extT_C) when tracking.
    pub pose: Option<Pose>,
    /// Map id: changes when the branch starts a new map.
    pub map_id: u32,
    /// Whether `pose` is on a provisional map (`slam::provisional`), to be rebuilt.
    pub provisional: bool,
    /// On a provisional map: this frame's rotation-only pose from the initialisation's
    /// reference (`rotation_only`; camera→frame, centre at the origin), `None` when it
    /// could not be measured. Consumers that compare the branch's rotations across frames
    /// (the world's cabin rotation factors) take it instead of `pose`: it continues the
    /// rotation-only poses of before the map into the rebuilt map, without the steps of the
    /// provisional map, which is built on little parallax.
    pub rotation_only: Option<Pose>,
    /// Map points matched in this frame (for the renderer's extra anchors, eq. 5).
    pub tracked: Vec<TrackedPoint>,
    /// Whether the branch's self-check (head-like or car-like motion) currently fails.
    pub self_check_failed: bool,
}

impl Default for TrackOutput {
    fn default() -> Self {
        TrackOutput {
            state: TrackingState::NotInitialised,
            pose: None,
            map_id: 0,
            provisional: false,
            rotation_only: None,
            tracked: Vec::new(),
            self_check_failed: false,
        }
    }
}

/// One SLAM branch as the runtime sees it.
pub trait Tracker: Send {
    /// Branch name (`"intra"`, `"extra"`).
    fn name(&self) -> &str;
    /// Tracks one frame given its grey image and the context's features; fills `out`.
    fn track(
        &mut self,
        t_ns: i64,
        gray: &opencv::core::Mat,
        features: &Features,
        out: &mut TrackOutput,
    ) -> anyhow::Result<()>;
    /// Feeds the vehicle speed X(t).speed (m/s) at `t_ns` from CAN: used by the world
    /// branch's optional metric scale and by the self-check (item 8). Default: ignored.
    fn observe_speed(&mut self, t_ns: i64, speed_mps: f64) {
        let _ = (t_ns, speed_mps);
    }
    /// Feeds the cabin branch's tracked pose inT_C at `t_ns` (camera→cabin, on cabin map
    /// `map_id`), for the world branch's optional cabin rotation factors
    /// (`cabin_rotation_prior`). Default: ignored.
    fn observe_cabin_pose(&mut self, t_ns: i64, map_id: u32, pose: &crate::geometry::Pose) {
        let _ = (t_ns, map_id, pose);
    }
    /// At the end of a run: every tracked frame's camera→frame pose re-expressed on the final
    /// map (ORB-SLAM3's saved trajectory: the pose relative to the frame's reference keyframe,
    /// composed with that keyframe's final pose). `None` when the tracker keeps no map; the
    /// online poses of [`TrackOutput::pose`] are then the trajectory.
    fn final_trajectory(&mut self) -> Option<crate::geometry::Trajectory> {
        None
    }
}

#[cfg(test)]
mod tests;
