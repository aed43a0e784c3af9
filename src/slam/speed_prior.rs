//! A car's steady speed in the world branch's tracking when its map has no metric scale
//! (`[slam.extra] speed_tracking_prior_rel`): the camera centre's step from the last frame,
//! along the motion model's direction, is held to the car's speed (the chord of the camera
//! centres of the last [`SPEED_FRAMES`] tracked frames, [`RecentCentres`]) times the time
//! since the last frame, with a relative σ: MonoSLAM's constant-velocity
//! model with its acceleration noise, as a factor (ORB-SLAM's motion model only predicts).
//! The metric map's form is the CAN step factor (`can_tracking_prior`), which measures the
//! step instead of assuming it.
//!
//! Why: far scenery through the windscreen holds one frame's forward translation weakly.
//! On the 480² seed-2 highway without a metric scale a frame's step varied by ±20 % from
//! the next one's and once fell to a third of it; the keyframes inserted after short steps
//! triangulated their new points nearer by as much (the new points' depths against the
//! replay's depth followed the tracked steps to within a few per cent, and were on average
//! 3–6 % nearer than the older points' at the same true depth), and the map's unit shrank
//! with them, 3–4 % a second on the five highways of seeds 1–5. A car's speed changes by
//! about 1 % a frame at most (10 m/s² at 30 m/s and 30 FPS). The unit still drifts, more
//! slowly: only a metric scale stops it.
//!
//! The speed is the chord of the camera centres over a second, in map units a second: 1.1 %
//! short in a 30°/s city corner, and it lags a braking car by half a second (2.5 m/s at
//! 5 m/s², where σ at 10 m/s is 0.2 m/s), which costs the urban drives a little
//! (`BranchConfig::for_context`). Extrapolating the speed with the acceleration from the
//! window's two halves (measured over two seconds) took that lag away but let the unit
//! drift faster on a long highway. Over a third of a second the factor fed on itself: where
//! the scenery held nothing (the synthetic far drive's far-only frames) the speed wandered
//! 40 % in 12 frames; over a second, 15 %. σ is `rel · d + ABS_SIGMA` for a step `d`: the
//! absolute part keeps a car standing still (a step of the head's fraction of a millimetre)
//! from being held to zero.
//!
//! The local BA's keyframes get the same speed (`[slam.extra] speed_distance_prior_rel`):
//! the distance between consecutive keyframes is held to the speed integrated between
//! them, as the CAN distance factors do on a metric map (`distance_prior`), but only where
//! the car kept a steady speed ([`RecentCentres::steady_speed`]): each third of the
//! second's window moved at the window's speed within 2 % and along its chord within 2°,
//! and the speed is carried to the window's end with the acceleration between its first
//! and last thirds. A pair whose later keyframe comes after the last steady frame gets no
//! factor (no speed held past it), nor one with more than a second between steady frames
//! (`SpeedLog::distance_within`). The tracking factor alone left the local BA shrinking
//! the highway maps' unit by 1.5–3 % a second; on every keyframe pair these factors would
//! hold it, but a stop, a pull-away or a slow car under a turning head is no steady speed
//! at keyframe spacing: the gate keeps them to the highways' steady stretches
//! (`BranchConfig::for_context`). The speed is measured in map units, so the factors hold
//! the unit of a second ago: a drift that tracking shares goes through them.

use nalgebra::Vector3;
use std::collections::VecDeque;

/// Tracked frames over which the speed is measured (a second at 30 FPS).
pub const SPEED_FRAMES: usize = 30;
/// A window longer than this (s) gives no speed (many frames dropped or skipped).
pub const MAX_SPAN_S: f64 = 2.0;
/// Absolute σ of the step, map units: a monocular map starts with median depth 1, so
/// 10⁻⁴ of the scene's depth (1.5 mm in a street 15 m deep; a head moves about 0.3 mm a
/// frame).
pub const ABS_SIGMA: f64 = 1e-4;

/// The camera centres of the world branch's last tracked frames, with their map's id.
#[derive(Clone, Debug, Default)]
pub struct RecentCentres {
    samples: VecDeque<Sample>,
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    t_ns: i64,
    map: u32,
    centre: Vector3<f64>,
}

impl RecentCentres {
    /// Records the camera centre of a tracked frame of map `map`. A time not after the last
    /// sample's, or another map, starts the record again.
    pub fn push(&mut self, t_ns: i64, map: u32, centre: Vector3<f64>) {
        if self
            .samples
            .back()
            .is_some_and(|b| b.t_ns >= t_ns || b.map != map)
        {
            self.samples.clear();
        }
        if self.samples.len() > SPEED_FRAMES {
            self.samples.pop_front();
        }
        self.samples.push_back(Sample { t_ns, map, centre });
    }

    /// Forgets every sample (a new map, tracking lost).
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// The camera's speed (map units a second) over the last [`SPEED_FRAMES`] steps, ending
    /// at the sample of `t_last_ns` (it must be the last one, of map `map`); `None` with fewer
    /// steps or a window longer than [`MAX_SPAN_S`].
    pub fn speed(&self, t_last_ns: i64, map: u32) -> Option<f64> {
        let last = self.samples.back()?;
        if last.t_ns != t_last_ns || last.map != map || self.samples.len() <= SPEED_FRAMES {
            return None;
        }
        let first = self.samples.front()?;
        let span = (last.t_ns - first.t_ns) as f64 / 1e9;
        if !(span > 0.0 && span <= MAX_SPAN_S) {
            return None;
        }
        Some((last.centre - first.centre).norm() / span)
    }
}

/// Parts of the speed window whose speeds and directions must agree for a steady sample.
pub const STEADY_PARTS: usize = 3;

/// When the car's speed counts as steady over the window (`RecentCentres::steady_speed`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteadyGate {
    /// Largest relative difference of a part's speed from the window's.
    pub rel: f64,
    /// Largest angle (rad) between a part's chord and the window's.
    pub dir_rad: f64,
}

impl Default for SteadyGate {
    /// 2 % and 2° (measured in session 26, `BranchConfig::for_context`).
    fn default() -> Self {
        SteadyGate {
            rel: 0.02,
            dir_rad: 2f64.to_radians(),
        }
    }
}

impl RecentCentres {
    /// The car's speed at the sample of `t_last_ns` (map units a second), when each of the
    /// window's [`STEADY_PARTS`] parts moved at the window's speed ([`RecentCentres::speed`])
    /// and in its direction within `gate`; `None` otherwise (braking, pulling away, standing
    /// still, or the head's motion dominating a slow car's). The window's speed belongs to
    /// its middle; it is carried to its end with the acceleration between its first and last
    /// parts, so that it does not lag a car that speeds up or slows down within the gate.
    pub fn steady_speed(&self, t_last_ns: i64, map: u32, gate: &SteadyGate) -> Option<f64> {
        let v = self.speed(t_last_ns, map)?;
        let first = self.samples.front()?;
        let last = self.samples.back()?;
        let chord = last.centre - first.centre;
        let n = chord.norm();
        if !(n > 0.0 && v > 0.0) {
            return None;
        }
        let u = chord / n;
        let cos_max = gate.dir_rad.cos();
        let step = SPEED_FRAMES / STEADY_PARTS;
        // Each part's (middle time, s; speed).
        let mut parts = [(0.0, 0.0); STEADY_PARTS];
        for (k, part) in parts.iter_mut().enumerate() {
            let a = self.samples.get(k * step)?;
            let b = self.samples.get((k + 1) * step)?;
            let dt = (b.t_ns - a.t_ns) as f64 / 1e9;
            let d = b.centre - a.centre;
            let dn = d.norm();
            if !(dt > 0.0 && dn > 0.0) {
                return None;
            }
            let vk = dn / dt;
            if !((vk - v).abs() <= gate.rel * v && d.dot(&u) / dn >= cos_max) {
                return None;
            }
            *part = ((a.t_ns + (b.t_ns - a.t_ns) / 2) as f64 / 1e9, vk);
        }
        let (p0, p1) = (parts[0], parts[STEADY_PARTS - 1]);
        let accel = (p1.1 - p0.1) / (p1.0 - p0.0);
        let t_mid = first.t_ns + (last.t_ns - first.t_ns) / 2;
        let v_now = v + accel * (last.t_ns - t_mid) as f64 / 1e9;
        (v_now > 0.0).then_some(v_now)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME_NS: i64 = 33_333_333;

    fn drive(n: usize, map: u32) -> RecentCentres {
        let mut c = RecentCentres::default();
        for k in 0..n {
            // 0.6 map units a second along a slanted direction, plus a head's wobble.
            let t = k as f64 * FRAME_NS as f64 / 1e9;
            let wobble = 1e-4 * (k as f64 * 1.3).sin();
            c.push(
                k as i64 * FRAME_NS,
                map,
                Vector3::new(0.36 * t, wobble, 0.48 * t),
            );
        }
        c
    }

    #[test]
    fn a_steady_car_gives_its_speed_once_the_window_is_full() {
        let c = drive(SPEED_FRAMES, 1);
        let last = (SPEED_FRAMES as i64 - 1) * FRAME_NS;
        assert_eq!(c.speed(last, 1), None, "one step short of the window");
        let c = drive(40, 1);
        let last = 39 * FRAME_NS;
        let v = c.speed(last, 1).unwrap();
        assert!((v - 0.6).abs() < 2e-3, "{v}");
    }

    #[test]
    fn no_speed_from_another_map_an_older_frame_or_a_long_gap() {
        let c = drive(40, 1);
        let last = 39 * FRAME_NS;
        assert!(c.speed(last, 1).is_some());
        assert_eq!(c.speed(last, 2), None, "another map");
        assert_eq!(c.speed(last - FRAME_NS, 1), None, "not the last frame");
        // A window of SPEED_FRAMES steps with a 2 s gap in it: longer than MAX_SPAN_S.
        let mut gap = RecentCentres::default();
        for k in 0..=SPEED_FRAMES as i64 {
            let t = if k == 0 {
                0
            } else {
                2_000_000_000 + k * FRAME_NS
            };
            gap.push(t, 1, Vector3::new(k as f64, 0.0, 0.0));
        }
        let end = 2_000_000_000 + SPEED_FRAMES as i64 * FRAME_NS;
        assert_eq!(gap.speed(end, 1), None);
    }

    #[test]
    fn a_sample_of_a_new_map_or_a_time_going_back_restarts_the_record() {
        let mut c = drive(40, 1);
        c.push(40 * FRAME_NS, 2, Vector3::zeros());
        assert_eq!(c.speed(40 * FRAME_NS, 2), None);
        let mut c = drive(40, 1);
        c.push(10 * FRAME_NS, 1, Vector3::zeros());
        assert_eq!(c.speed(10 * FRAME_NS, 1), None);
    }

    /// A car along x whose distance at time `t` (s) is `x(t)`, with a sideways offset
    /// `y(t)`, sampled at 30 FPS for `n` frames.
    fn path(n: usize, x: impl Fn(f64) -> f64, y: impl Fn(f64) -> f64) -> RecentCentres {
        let mut c = RecentCentres::default();
        for k in 0..n {
            let t = k as f64 * FRAME_NS as f64 / 1e9;
            c.push(k as i64 * FRAME_NS, 1, Vector3::new(x(t), y(t), 0.0));
        }
        c
    }

    #[test]
    fn a_steady_speed_is_carried_to_the_last_frame_and_given_only_while_steady() {
        let gate = SteadyGate {
            rel: 0.05,
            dir_rad: 2f64.to_radians(),
        };
        let last = 39 * FRAME_NS;
        let v = drive(40, 1)
            .steady_speed(last, 1, &gate)
            .expect("a steady car");
        assert!((v - 0.6).abs() < 2e-3, "{v}");
        // Braking at 0.2 units/s², from 1 unit/s: the first and last thirds (frames 9–19 and
        // 29–39) are 8 % off the window's speed, more than the gate's 5 %.
        let braking = path(40, |t| t - 0.1 * t * t, |_| 0.0);
        assert!(braking.speed(last, 1).is_some());
        assert_eq!(braking.steady_speed(last, 1, &gate), None, "braking");
        // A gate of 10 % lets it pass, with the speed at frame 39 (1.3 s), not the window's
        // mean (0.84 at its middle).
        let loose = SteadyGate { rel: 0.1, ..gate };
        let v = braking.steady_speed(last, 1, &loose).expect("within 10 %");
        assert!((v - (1.0 - 0.2 * 1.3)).abs() < 1e-6, "{v}");
        // A slow car (0.3 units/s) under a head swaying 3 cm sideways each way, about a
        // second a sway: the first third's chord is 25° off the window's.
        let swaying = path(40, |t| 0.3 * t, |t| 0.03 * (6.0 * t).sin());
        assert_eq!(swaying.steady_speed(last, 1, &gate), None, "head sway");
        // The same sway on a car at 10 units/s: within 1°.
        let fast = path(40, |t| 10.0 * t, |t| 0.03 * (6.0 * t).sin());
        assert!(fast.steady_speed(last, 1, &gate).is_some());
        // A car standing still gives no speed.
        let still = path(40, |_| 0.0, |_| 0.0);
        assert_eq!(still.steady_speed(last, 1, &gate), None);
    }
}
