//! The cabin's rotation in the world branch's tracking (`[slam.extra]
//! cabin_tracking_prior_deg`): the world camera's rotation predicted from the cabin branch's
//! rotation of the same frame, used as the motion model's rotation and as a factor in the
//! pose-only optimisation, as a visual-inertial tracker uses its gyroscope.
//!
//! Both branches track one camera. With `R^w` the world branch's and `R^c` the cabin
//! branch's world→camera rotations (the rotations of the paper's `extT_C⁻¹` and `inT_C⁻¹`),
//! `Q = (R^c)ᵀ R^w` is the world map's frame seen from the cabin's: the car's orientation,
//! which does not move with the head. A head glance turns
//! the camera by degrees a frame; the car turns by hundredths of a degree a frame on a
//! highway and at most about one in a tight turn, and slowly changes how fast. So the world
//! camera's rotation at the current frame is predicted as `R^w_pred = R^c_cur · D · Q_last`,
//! with `Q_last` from the last tracked frame and `D` the car's rotation since then,
//! extrapolated from its rate over the last few frames ([`CarRotations`]). ORB-SLAM's
//! constant-velocity model instead repeats the last frame's camera motion, which in a glance
//! is wrong by the head's angular acceleration, and the far scenery through a band of the
//! image holds a single frame's rotation less well than the cabin, near and filling most of
//! the image, does (online frame-to-frame rotation error on the 24 480² drives: world 0.09°,
//! cabin 0.06° mean).
//!
//! The factor `e = Log(R R_predᵀ)`, whitened by `σ` (per frame at 30 FPS, scaled by the
//! time since the last frame) under the pose-only optimisation's Huber kernel; under the left
//! update `R ← exp(ω) R`, `∂e/∂(ω, v) ≈ [I, 0]`.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// Car orientations kept: the rate is taken over at most this many frames.
const CAPACITY: usize = 6;
/// Frame period (s) the factor's σ refers to.
pub const FRAME_PERIOD_S: f64 = 1.0 / 30.0;
/// Frames further apart than this (s) get no factor (the car may have turned any way).
pub const MAX_DT_S: f64 = 0.5;

/// The car's orientation `Q = (R^c)ᵀ R^w` at the world branch's last tracked frames, with
/// the cabin's and the world's map ids (orientations of different maps are in different
/// frames and are never compared).
#[derive(Clone, Debug, Default)]
pub struct CarRotations {
    samples: VecDeque<Sample>,
}

#[derive(Clone, Copy, Debug)]
struct Sample {
    t_ns: i64,
    cabin_map: u32,
    world_map: u32,
    q: UnitQuaternion<f64>,
}

impl CarRotations {
    /// Records the car's orientation at a tracked world frame from its world→camera rotation
    /// `r_w` and the cabin's `r_c` of the same time. A time not after the last one, or other
    /// map ids than the last sample's, starts the record again.
    pub fn push(
        &mut self,
        t_ns: i64,
        cabin_map: u32,
        world_map: u32,
        r_c: &UnitQuaternion<f64>,
        r_w: &UnitQuaternion<f64>,
    ) {
        if self
            .samples
            .back()
            .is_some_and(|b| b.t_ns >= t_ns || b.cabin_map != cabin_map || b.world_map != world_map)
        {
            self.samples.clear();
        }
        if self.samples.len() >= CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back(Sample {
            t_ns,
            cabin_map,
            world_map,
            q: r_c.inverse() * r_w,
        });
    }

    /// Forgets every sample (a new world map, tracking lost).
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// The predicted car orientation at `t_ns`, from the sample at `t_last_ns` (it must be the
    /// last one, of these map ids) and the car's rotation rate over the samples before it;
    /// `None` without such a sample or when `t_ns` is not within [`MAX_DT_S`] after it.
    pub fn predict(
        &self,
        t_last_ns: i64,
        t_ns: i64,
        cabin_map: u32,
        world_map: u32,
    ) -> Option<UnitQuaternion<f64>> {
        let last = self.samples.back()?;
        if last.t_ns != t_last_ns || last.cabin_map != cabin_map || last.world_map != world_map {
            return None;
        }
        let dt = (t_ns - t_last_ns) as f64 / 1e9;
        if !(dt > 0.0 && dt <= MAX_DT_S) {
            return None;
        }
        let first = self.samples.front()?;
        let span = (last.t_ns - first.t_ns) as f64 / 1e9;
        let rate = if span > 0.0 {
            (last.q * first.q.inverse()).scaled_axis() / span
        } else {
            Vector3::zeros()
        };
        Some(UnitQuaternion::from_scaled_axis(rate * dt) * last.q)
    }
}

/// The factor in one frame's pose-only optimisation: its world→camera rotation held to
/// `r_pred`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotationPrior {
    /// Predicted world→camera rotation.
    pub r_pred: UnitQuaternion<f64>,
    /// Information 1/σ² (rad⁻²).
    pub inv_sigma2: f64,
}

impl RotationPrior {
    /// The factor predicting the world camera's rotation from the cabin's rotation `r_c` at
    /// the frame and the car's predicted orientation `q`, with `σ` (rad) per frame scaled by
    /// `dt_s` in frame periods (at least one).
    pub fn new(
        r_c: &UnitQuaternion<f64>,
        q: &UnitQuaternion<f64>,
        sigma_rad: f64,
        dt_s: f64,
    ) -> Self {
        let s = sigma_rad * (dt_s / FRAME_PERIOD_S).max(1.0);
        RotationPrior {
            r_pred: r_c * q,
            inv_sigma2: 1.0 / (s * s),
        }
    }

    /// Residual `e = Log(R R_predᵀ)` of the pose `tcw` (its Jacobian over `(ω, v)` is
    /// `[I, 0]` to first order).
    pub fn residual(&self, tcw: &Isometry3<f64>) -> Vector3<f64> {
        (tcw.rotation * self.r_pred.inverse()).scaled_axis()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn a_car_turning_steadily_is_extrapolated_and_the_head_cancels() {
        // The car yaws 0.5° a frame; the head turns by a different amount every frame.
        let car =
            |k: i64| UnitQuaternion::from_euler_angles(0.0, 0.0, (0.5 * k as f64).to_radians());
        let head = |k: i64| {
            UnitQuaternion::from_euler_angles(0.1 * (k as f64).sin(), 0.03 * k as f64, 0.0)
        };
        let mut log = CarRotations::default();
        for k in 0..5 {
            // R^w = R^c Q.
            log.push(k * 33 * MS, 1, 7, &head(k), &(head(k) * car(k)));
        }
        let q = log.predict(4 * 33 * MS, 5 * 33 * MS, 1, 7).unwrap();
        assert!(q.angle_to(&car(5)) < 1e-9, "{}", q.angle_to(&car(5)));
        let prior = RotationPrior::new(&head(5), &q, 0.2f64.to_radians(), 0.033);
        let truth = Isometry3::from_parts(Default::default(), head(5) * car(5));
        assert!(prior.residual(&truth).norm() < 1e-9);
        // A pose 1° off about x has that residual.
        let off = Isometry3::from_parts(
            Default::default(),
            UnitQuaternion::from_euler_angles(1f64.to_radians(), 0.0, 0.0) * truth.rotation,
        );
        assert!((prior.residual(&off).norm().to_degrees() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn no_prediction_across_maps_gaps_or_from_an_older_frame() {
        let r = UnitQuaternion::identity();
        let mut log = CarRotations::default();
        log.push(0, 1, 7, &r, &r);
        log.push(33 * MS, 1, 7, &r, &r);
        assert!(log.predict(33 * MS, 66 * MS, 1, 7).is_some());
        // (last frame's time, this frame's time, cabin map, world map) that predict nothing.
        let refused = [
            ((0, 66 * MS, 1, 7), "not the last frame"),
            ((33 * MS, 66 * MS, 2, 7), "another cabin map"),
            ((33 * MS, 66 * MS, 1, 8), "another world map"),
            ((33 * MS, 900 * MS, 1, 7), "too long after"),
            ((33 * MS, 33 * MS, 1, 7), "no time passed"),
        ];
        for ((t_last, t, cabin, world), why) in refused {
            assert!(log.predict(t_last, t, cabin, world).is_none(), "{why}");
        }
        // A sample of another map starts the record again: no rate from the old map.
        log.push(
            66 * MS,
            2,
            7,
            &r,
            &UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
        );
        let q = log.predict(66 * MS, 99 * MS, 2, 7).unwrap();
        assert!(
            (q.angle() - 1.0).abs() < 1e-12,
            "held, not extrapolated: {}",
            q.angle()
        );
        log.clear();
        assert!(log.predict(66 * MS, 99 * MS, 2, 7).is_none());
    }

    #[test]
    fn sigma_grows_with_the_time_between_frames() {
        let r = UnitQuaternion::identity();
        let one = RotationPrior::new(&r, &r, 0.01, FRAME_PERIOD_S);
        let three = RotationPrior::new(&r, &r, 0.01, 3.0 * FRAME_PERIOD_S);
        let faster = RotationPrior::new(&r, &r, 0.01, 0.5 * FRAME_PERIOD_S);
        assert!((one.inv_sigma2 - 1e4).abs() < 1e-6);
        assert!((three.inv_sigma2 - 1e4 / 9.0).abs() < 1e-6);
        assert_eq!(faster.inv_sigma2, one.inv_sigma2);
    }
}
