//! Item 8 of the branch: "knowing which context a branch follows". A tracker that says OK can
//! follow the wrong rigid context (the reference SLAM follows the cabin on whole frames,
//! DESIGN.md §5). Once per second each branch checks its own motion:
//! - `intra` (cabin): the camera must move like a head — speed bounded in map units (the
//!   map's unit is the median scene depth at initialisation, ≈ the cabin's depth) and a
//!   bounded rotation rate;
//! - `extra` (world): the camera must move like a car — with CAN speed, its speed must agree
//!   with the vehicle's: in metres when the map was scaled by CAN; else in the map's unit
//!   through the metres per unit of the last window that passed. A monocular map's unit
//!   drifts (the 480² synthetic highways' world maps shrank to 0.5–0.6 of their first unit
//!   within 10 s), so a reference fixed in the first window failed sound branches within
//!   seconds; following the wrong context, or a map whose unit collapses, changes it by more
//!   than `car_speed_factor` from one window to the next.
//!
//! A branch that fails `new_map_after_failures` checks in a row starts a new map (its map
//! no longer follows its context, and would not recover).
//!
//! The CAN speed log also gives the world branch its optional metric scale at initialisation.

use crate::context_kind::Context;
use crate::geometry::Pose;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Nanoseconds per second.
const NS: f64 = 1e9;
/// Longest time a speed sample is held when integrating a distance (s): the vehicle
/// state's staleness limit, after which its speed is unknown.
pub const SPEED_MAX_HOLD_S: f64 = crate::vehicle::config::SPEED_MAX_AGE_S;

/// Speed samples kept (≈ 10 s at 100 Hz).
const SPEED_LOG_CAP: usize = 1024;

/// Failed checks in a row (seconds, at one check a second) before a new map. Measured on a
/// 40 s 480² highway (seed 2, `synth --frames 1200 --subsamples 1`) without a metric scale:
/// the world map's unit shrank by about 20 % a second (its camera speed 0.57 → 0.087 map
/// units a second over 9 s), then collapsed (0.001 within 20 s); every check failed from
/// then on until the branch was lost (frame 643 of 1 200). World frames tracked with a
/// passing check: 330 of 1 200 with the first window's unit as the reference, 860 with the
/// last passing window's and a new map after 3 failures (2 such maps; 982 frames tracked,
/// 122 of them failing); 1 037 with the world's later 0.3° triangulation limit (1 159
/// tracked, never lost, 2 maps renewed).
const NEW_MAP_AFTER_FAILURES: u32 = 3;

/// Self-check thresholds (part of the branch config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelfCheckConfig {
    /// Whether the check runs.
    pub enabled: bool,
    /// Check window, seconds (the issue: every second).
    pub window_s: f64,
    /// Cabin: largest camera speed in map units (≈ cabin depths) per second.
    pub head_max_speed: f64,
    /// Cabin with a metric map (`metric_scale = "aruco"` applied): largest camera speed,
    /// m/s (a head: well under 1 m/s; a car: metres per second and more).
    pub head_max_speed_mps: f64,
    /// Cabin: largest mean rotation rate, degrees per second.
    pub head_max_rot_deg_s: f64,
    /// World: CAN speeds below this (m/s) are not checked (a car standing still).
    pub car_min_speed_mps: f64,
    /// World: allowed factor between SLAM speed (scaled) and CAN speed, both ways.
    pub car_speed_factor: f64,
    /// Failed checks in a row after which the branch starts a new map; 0 = never.
    pub new_map_after_failures: u32,
}

impl Default for SelfCheckConfig {
    fn default() -> Self {
        SelfCheckConfig {
            enabled: true,
            window_s: 1.0,
            head_max_speed: 1.0,
            head_max_speed_mps: 1.5,
            head_max_rot_deg_s: 400.0,
            car_min_speed_mps: 2.0,
            car_speed_factor: 2.0,
            new_map_after_failures: NEW_MAP_AFTER_FAILURES,
        }
    }
}

/// Vehicle speed samples from CAN (X(t).speed), for metric scale and the self-check.
#[derive(Clone, Debug, Default)]
pub struct SpeedLog {
    samples: VecDeque<(i64, f64)>,
}

impl SpeedLog {
    /// Records a speed sample (m/s) at `t_ns`; out-of-order or non-finite samples are ignored.
    pub fn push(&mut self, t_ns: i64, speed_mps: f64) {
        if !speed_mps.is_finite() || self.samples.back().is_some_and(|b| b.0 > t_ns) {
            return;
        }
        if self.samples.len() >= SPEED_LOG_CAP {
            self.samples.pop_front();
        }
        self.samples.push_back((t_ns, speed_mps.abs()));
    }

    /// Distance travelled between `t0` and `t1` (sample-and-hold integration); `None`
    /// without samples covering the start, or when a sample would be held longer than
    /// [`SPEED_MAX_HOLD_S`] within the span (CAN gone: its last speed is no distance).
    pub fn distance(&self, t0: i64, t1: i64) -> Option<f64> {
        if t1 <= t0 {
            return None;
        }
        let first = self.samples.front()?;
        if first.0 > t0 {
            return None;
        }
        let max_hold = (SPEED_MAX_HOLD_S * NS) as i64;
        let mut d = 0.0;
        for (k, &(t, v)) in self.samples.iter().enumerate() {
            let next = self.samples.get(k + 1).map(|s| s.0).unwrap_or(i64::MAX);
            let a = t.max(t0);
            let b = next.min(t1);
            if b > a {
                if b - t > max_hold {
                    return None;
                }
                d += v * (b - a) as f64 / NS;
            }
        }
        Some(d)
    }

    /// [`SpeedLog::distance`] between `t0` and `t1` when a sample at or after `t1` exists:
    /// no speed is held past the last sample (a speed measured late).
    pub fn distance_within(&self, t0: i64, t1: i64) -> Option<f64> {
        if self.samples.back()?.0 < t1 {
            return None;
        }
        self.distance(t0, t1)
    }

    /// Whether any sample was received.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Forgets all samples.
    pub fn clear(&mut self) {
        self.samples.clear();
    }
}

/// Outcome of the most recent check.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CheckReport {
    /// Whether the check failed.
    pub failed: bool,
    /// Speed of the camera in map units per second over the window.
    pub speed: f64,
    /// Mean rotation rate, degrees per second.
    pub rot_deg_s: f64,
    /// CAN speed over the window (m/s), when known.
    pub can_speed: Option<f64>,
    /// Metres per map unit implied by CAN over this window, when known.
    pub scale: Option<f64>,
}

/// The per-branch self-check.
#[derive(Clone, Debug)]
pub struct SelfCheck {
    context: Context,
    cfg: SelfCheckConfig,
    /// Poses (camera→frame) of the current window.
    window: VecDeque<(i64, Pose)>,
    /// Metres per map unit of the last window that passed (non-metric maps).
    ref_scale: Option<f64>,
    /// Checks failed in a row.
    pub consecutive_failures: u32,
    /// Whether the map is metric (scaled by CAN at initialisation, or by the marker).
    metric: bool,
    /// Last report.
    pub last: CheckReport,
    /// Number of checks that failed.
    pub failures: u64,
    /// Number of checks run.
    pub checks: u64,
}

impl SelfCheck {
    /// A check for a branch following `context`.
    pub fn new(context: Context, cfg: SelfCheckConfig) -> Self {
        SelfCheck {
            context,
            cfg,
            window: VecDeque::with_capacity(128),
            ref_scale: None,
            consecutive_failures: 0,
            metric: false,
            last: CheckReport::default(),
            failures: 0,
            checks: 0,
        }
    }

    /// Forgets history (new map); `metric` says whether the new map's unit is metres.
    pub fn reset(&mut self, metric: bool) {
        self.window.clear();
        self.ref_scale = None;
        self.consecutive_failures = 0;
        self.metric = metric;
        self.last = CheckReport::default();
    }

    /// Feeds a tracked pose; runs the check when the window is full. Returns whether the
    /// branch currently fails its check.
    pub fn update(&mut self, t_ns: i64, pose: &Pose, speed: &SpeedLog) -> bool {
        if !self.cfg.enabled {
            return false;
        }
        self.window.push_back((t_ns, *pose));
        let (t0, p0) = match self.window.front() {
            Some(f) => *f,
            None => return false,
        };
        let dt = (t_ns - t0) as f64 / NS;
        if dt < self.cfg.window_s {
            return self.last.failed;
        }
        // Path length and rotation over the window.
        let mut path = 0.0;
        let mut rot = 0.0;
        let mut prev = p0;
        for (_, p) in self.window.iter().skip(1) {
            path += (p.translation.vector - prev.translation.vector).norm();
            rot += (prev.rotation.inverse() * p.rotation).angle();
            prev = *p;
        }
        let speed_u = path / dt;
        let rot_deg_s = rot.to_degrees() / dt;
        let can = speed.distance(t0, t_ns).map(|d| d / dt);
        let mut rep = CheckReport {
            failed: false,
            speed: speed_u,
            rot_deg_s,
            can_speed: can,
            scale: None,
        };
        match self.context {
            Context::Intra => {
                let max_speed = if self.metric {
                    self.cfg.head_max_speed_mps
                } else {
                    self.cfg.head_max_speed
                };
                rep.failed = speed_u > max_speed || rot_deg_s > self.cfg.head_max_rot_deg_s;
            }
            Context::Extra => {
                if let Some(v) = can {
                    if v >= self.cfg.car_min_speed_mps {
                        let f = self.cfg.car_speed_factor;
                        if self.metric {
                            let r = speed_u / v;
                            rep.failed = !(r >= 1.0 / f && r <= f);
                        } else if speed_u > 1e-9 {
                            let s = v / speed_u;
                            rep.scale = Some(s);
                            if let Some(s0) = self.ref_scale {
                                let r = s / s0;
                                rep.failed = !(r >= 1.0 / f && r <= f);
                            }
                            // The reference follows the map's drift through the windows
                            // that pass; a failing window leaves it as it was.
                            if !rep.failed {
                                self.ref_scale = Some(s);
                            }
                        } else {
                            rep.failed = true;
                        }
                    }
                }
            }
        }
        self.checks += 1;
        if rep.failed {
            self.failures += 1;
            self.consecutive_failures += 1;
        } else {
            self.consecutive_failures = 0;
        }
        self.last = rep;
        self.window.clear();
        self.window.push_back((t_ns, *pose));
        rep.failed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Vector3};

    fn drive(check: &mut SelfCheck, log: &mut SpeedLog, v_map: f64, v_can: f64) -> bool {
        let mut failed = false;
        for k in 0..=60 {
            let t = k as i64 * 33_333_333;
            log.push(t, v_can);
            let p = Isometry3::translation(0.0, 0.0, v_map * t as f64 / NS);
            failed = check.update(t, &p, log);
        }
        failed
    }

    #[test]
    fn head_like_motion_passes_and_car_like_motion_fails_for_cabin() {
        let mut c = SelfCheck::new(Context::Intra, SelfCheckConfig::default());
        let mut log = SpeedLog::default();
        assert!(!drive(&mut c, &mut log, 0.1, 10.0));
        let mut c = SelfCheck::new(Context::Intra, SelfCheckConfig::default());
        assert!(drive(&mut c, &mut log, 5.0, 10.0));
    }

    #[test]
    fn world_branch_speed_must_agree_with_can() {
        let mut c = SelfCheck::new(Context::Extra, SelfCheckConfig::default());
        c.reset(true);
        let mut log = SpeedLog::default();
        assert!(!drive(&mut c, &mut log, 10.0, 11.0));
        let mut c = SelfCheck::new(Context::Extra, SelfCheckConfig::default());
        c.reset(true);
        let mut log = SpeedLog::default();
        // Following the cabin: centimetres per second while the car does 10 m/s.
        assert!(drive(&mut c, &mut log, 0.05, 10.0));
    }

    /// Feeds one 1 s window (30 frames) of a camera at `v_map` map units per second on from
    /// `x0` at time `t0` (CAN at `v_can`); returns the end position and time, and whether
    /// the branch fails.
    fn window(
        check: &mut SelfCheck,
        log: &mut SpeedLog,
        (x0, t0): (f64, i64),
        v_map: f64,
        v_can: f64,
    ) -> ((f64, i64), bool) {
        let mut failed = false;
        let (mut x, mut t) = (x0, t0);
        for _ in 0..31 {
            log.push(t, v_can);
            failed = check.update(t, &Isometry3::translation(0.0, 0.0, x), log);
            x += v_map / 30.0;
            t += 33_333_334;
        }
        ((x, t), failed)
    }

    #[test]
    fn a_world_map_whose_unit_drifts_slowly_passes_until_it_follows_the_cabin() {
        let mut c = SelfCheck::new(Context::Extra, SelfCheckConfig::default());
        c.reset(false);
        let mut log = SpeedLog::default();
        // The car at 25 m/s; the map's unit shrinks 7 % a second, to 0.11 of the first
        // unit after 30 s (the map's speed in its unit grows as its unit shrinks).
        let mut at = (0.0, 0);
        let mut v_map = 2.0;
        for k in 0..30 {
            let (next, failed) = window(&mut c, &mut log, at, v_map, 25.0);
            assert!(!failed, "window {k}: a slow drift is not the wrong context");
            at = next;
            v_map /= 0.93;
        }
        assert!(v_map > 8.0 * 2.0, "{v_map}");
        // The branch locks onto the cabin: centimetres per second in the map's unit.
        let (next, failed) = window(&mut c, &mut log, at, 0.05, 25.0);
        assert!(failed);
        // It keeps failing while it follows the cabin: the reference did not follow it.
        let (next, failed) = window(&mut c, &mut log, next, 0.05, 25.0);
        assert!(failed);
        assert_eq!(c.consecutive_failures, 2);
        // Back on the road at the last passing window's unit: it passes again.
        let (_, failed) = window(&mut c, &mut log, next, v_map, 25.0);
        assert!(!failed);
        assert_eq!((c.failures, c.consecutive_failures), (2, 0));
    }

    #[test]
    fn speed_log_integrates_distance() {
        let mut log = SpeedLog::default();
        log.push(0, 10.0);
        log.push(1_000_000_000, 20.0);
        let d = log.distance(0, 2_000_000_000).unwrap();
        assert!((d - 30.0).abs() < 1e-9);
        // CAN gone after 1 s: its last speed is held at most SPEED_MAX_HOLD_S.
        assert!(log.distance(1_500_000_000, 2_500_000_000).is_none());
        assert!(log.distance(0, 500_000_000).is_some());
        // Within the samples only: nothing held past the last sample's time.
        assert_eq!(log.distance_within(0, 1_000_000_000), Some(10.0));
        assert_eq!(log.distance_within(0, 1_000_000_001), None);
        assert!(log.distance(0, 1_000_000_001).is_some());
        let _ = Vector3::<f64>::zeros();
    }
}
