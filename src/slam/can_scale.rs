//! Optional periodic scale correction from CAN speed (world branch, `metric_scale =
//! "can_speed"` with `can_scale_correction = true`). A monocular map's scale drifts as it
//! grows (synthetic garage: the keyframe baselines fell to 40 % of the CAN distances within
//! 3 s although CAN fixed the scale at initialisation; distance factors in the local BA
//! cannot undo drift already held by the fixed keyframes). Every `CHECK_EVERY_FRAMES`
//! frames the branch compares the distances between its recent keyframes (BA-refined
//! centres, consecutive in time, over the last `WINDOW_S`) with the distance CAN integrates
//! between the same times, and when they differ by more than `TOLERANCE` it applies one
//! similarity to the whole map: scale `r = d_CAN / d_map` about the current camera centre.
//! The map stays consistent (a gauge change) and the camera keeps its pose, so the reported
//! trajectory stays continuous; only the motion after it is in the corrected unit.

use super::branch::{MetricScale, SlamBranch};

/// Frames between two checks.
const CHECK_EVERY_FRAMES: u64 = 10;
/// Recent keyframes considered (s before the last frame).
const WINDOW_S: f64 = 2.0;
/// Least keyframes in the window.
const MIN_KEYFRAMES: usize = 3;
/// Least CAN distance over the window (m): below it (a car standing still, the head moving)
/// the ratio is noise.
const MIN_CAN_DISTANCE_M: f64 = 1.0;
/// Keyframe pairs further apart than this (s) are skipped (chord vs arc on curves).
const MAX_PAIR_DT_S: f64 = 1.5;
/// Relative difference below which no correction is applied.
const TOLERANCE: f64 = 0.02;
/// Largest single correction factor (and its inverse): a glitch cannot blow the map up.
const MAX_STEP: f64 = 1.5;

impl SlamBranch {
    /// Whether the periodic CAN scale correction applies to the current map.
    fn can_correction_active(&self) -> bool {
        self.cfg.can_scale_correction
            && self.metric
            && self.cfg.metric_scale == MetricScale::CanSpeed
            && self.state == super::TrackingState::Ok
    }

    /// At the start of a frame (no background BA in flight): checks the map's recent scale
    /// against CAN and corrects it (see the module doc).
    pub(super) fn correct_can_scale(&mut self) {
        if !self.can_correction_active()
            || self.mapping_busy()
            || self.frame_index < self.last_can_check + CHECK_EVERY_FRAMES
        {
            return;
        }
        let Some(t_last) = self.last_t_ns else {
            return;
        };
        self.last_can_check = self.frame_index;
        let t0 = t_last - (WINDOW_S * 1e9) as i64;
        let kfs = &mut self.scratch.kf_times;
        kfs.clear();
        kfs.extend(
            self.map
                .keyframes
                .values()
                .filter(|k| k.t_ns >= t0)
                .map(|k| (k.t_ns, k.id)),
        );
        kfs.sort_unstable();
        if kfs.len() < MIN_KEYFRAMES {
            return;
        }
        let (mut d_map, mut d_can) = (0.0, 0.0);
        for w in kfs.windows(2) {
            let ((ta, a), (tb, b)) = (w[0], w[1]);
            if (tb - ta) as f64 / 1e9 > MAX_PAIR_DT_S {
                continue;
            }
            let (Some(ka), Some(kb), Some(d)) = (
                self.map.keyframes.get(&a),
                self.map.keyframes.get(&b),
                self.speed.distance(ta, tb),
            ) else {
                continue;
            };
            d_map += (ka.center() - kb.center()).norm();
            d_can += d;
        }
        if d_can < MIN_CAN_DISTANCE_M || d_map <= 1e-9 {
            return;
        }
        let r = (d_can / d_map).clamp(1.0 / MAX_STEP, MAX_STEP);
        if (r - 1.0).abs() <= TOLERANCE {
            return;
        }
        let c = self.last.tcw.inverse().translation.vector;
        // Frames tracked so far keep the map as it is now: the correction is for the scale
        // drift of the recent keyframes, and would bend the older part of the trajectory.
        self.final_traj.resolve(&self.map);
        self.map.rescale_about(&c, r);
        // The last frame sits at `c` (unchanged); the motion model's translation scales.
        if let Some(v) = self.velocity.as_mut() {
            v.translation.vector *= r;
        }
        self.stats.can_scale_corrections += 1;
        tracing::debug!(
            "{} frame {}: CAN scale correction ×{r:.3} ({d_map:.2} map units vs {d_can:.2} m over {} keyframes)",
            self.name,
            self.frame_index,
            kfs.len()
        );
    }
}
