//! Optional metric scale from a known ArUco marker (issue 5 item 2; `metric_scale =
//! "aruco"`, meant for the cabin branch, off by default).
//!
//! While the map is not metric, each tracked frame is searched for the configured marker
//! (OpenCV ArUco, subpixel corners refined on the camera model's normalised plane — the
//! tracker works in the distorted image, so PnP runs on bearings from `unproject`, see
//! [`crate::eval::markers::marker_pose`]). PnP gives the marker's centre `m_i` in the camera,
//! in metres; it is well determined even where the marker's orientation is not (a small
//! marker's IPPE ambiguity moves its rotation, hardly its centre). The map gives the
//! camera→map pose `(R_i, C_i)` of the same frame in map units. The marker is fixed in the
//! map at `X`, so `X = C_i + u · R_i m_i` with `u` the map units per metre: one linear
//! least-squares problem in `(X, u)` over all samples, i.e. the map's camera baselines against
//! the metric ones; the map's unit drifts while samples accumulate, so `u` (and `X`) are
//! modelled as linear in time over the window and `u` is taken at the newest sample. The fit is accepted once its standard error is small (enough samples
//! spread over enough head motion); the branch then rescales its whole map once by
//! `s = 1 / u` metres per map unit ([`super::map::Map::rescale`]) at a safe point (no
//! background BA in flight) and from then on reports metres.

use crate::eval::markers::{marker_pose, Detection, MarkerDetector};
use crate::geometry::{Camera, Pose};
use nalgebra::{Matrix3, Point2, SMatrix, SVector, Vector3};

/// Unknowns of the fit: X, X_rate, u_now, u_rate.
const NP: usize = 8;
/// Least samples (frames with the marker and a tracked pose) before a fit is tried.
const MIN_SAMPLES: usize = 15;
/// Most samples kept (a sliding window, ≈ 4 s at 30 fps): the map's own scale drifts, so
/// old samples are dropped (and the fit models a linear drift within the window).
const MAX_SAMPLES: usize = 120;
/// Least RMS spread of the metric camera positions relative to the marker (m): below it
/// the baselines are too short for the fit (PnP depth noise is ~1 mm at 480², 0.6 m).
const MIN_SPREAD_M: f64 = 0.01;
/// Largest relative standard error of `u` to accept the fit.
const MAX_REL_STD_ERR: f64 = 0.02;
/// Samples whose residual exceeds this many times the median residual are dropped before
/// the final fit (tracking glitches, a misdetected corner).
const OUTLIER_FACTOR: f64 = 3.0;
/// Margin (px) a marker corner must keep from the image border: a marker cut by the border
/// gives a biased PnP.
const BORDER_MARGIN_PX: f64 = 2.0;
/// Nearest and farthest marker-centre depths (m) accepted from PnP (rejects flipped or
/// degenerate solutions).
const DEPTH_RANGE_M: (f64, f64) = (0.05, 20.0);

/// One frame's evidence: the camera→map pose (map units) and the marker centre in the
/// camera (metres).
#[derive(Clone, Copy, Debug)]
struct Sample {
    /// `R_i m_i`: the marker centre seen from the camera, in map orientation, metres.
    a: Vector3<f64>,
    /// Camera centre `C_i` in the map, map units.
    c: Vector3<f64>,
    /// Frame time, ns.
    t_ns: i64,
}

/// A measured marker: its centre in the camera (m) and its corners (px, TL TR BR BL).
pub type MarkerSeen = (Vector3<f64>, [Point2<f64>; 4]);

/// A solved linear model.
#[derive(Clone, Copy, Debug)]
struct Linear {
    x: Vector3<f64>,
    x_rate: Vector3<f64>,
    u_now: f64,
    u_rate: f64,
    t_last: i64,
    spread_m: f64,
    rel_std_err: f64,
}

impl Linear {
    fn residual(&self, s: &Sample) -> Vector3<f64> {
        let tau = (s.t_ns - self.t_last) as f64 / 1e9;
        s.c - self.x - tau * self.x_rate + (self.u_now + self.u_rate * tau) * s.a
    }
}

/// A fit of the marker scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaleFit {
    /// Metres per map unit, `s = 1 / u`.
    pub metres_per_unit: f64,
    /// Relative standard error of the fit.
    pub rel_std_err: f64,
    /// Samples used.
    pub samples: usize,
    /// RMS spread of the metric camera positions (m).
    pub spread_m: f64,
}

/// Detection, sample accumulation and the scale fit of one branch.
pub struct MarkerScale {
    detector: MarkerDetector,
    /// Marker id to use; `None`: the lowest id seen in each frame.
    id: Option<i32>,
    side_m: f64,
    dets: Vec<Detection>,
    samples: std::collections::VecDeque<Sample>,
    /// Scratch: sample indices in the fit, residuals, sorted residuals.
    set: Vec<usize>,
    res: Vec<f64>,
    sorted: Vec<f64>,
    /// Map the samples belong to.
    map_id: u32,
    /// A fit accepted and not yet applied to the map.
    pub pending: Option<ScaleFit>,
    /// Frames in which the marker was found (counter).
    pub detections: u64,
}

impl MarkerScale {
    /// An estimator for markers of `dictionary` (e.g. `"DICT_4X4_50"`) with black-square
    /// edge `side_m` metres; `id` picks one marker. `Err` for an unknown dictionary or a
    /// side that is not positive.
    pub fn new(dictionary: &str, id: Option<i32>, side_m: f64) -> anyhow::Result<Self> {
        anyhow::ensure!(
            side_m.is_finite() && side_m > 0.0,
            "aruco_side_m must be > 0 m (got {side_m})"
        );
        Ok(MarkerScale {
            detector: MarkerDetector::new(dictionary)?,
            id,
            side_m,
            dets: Vec::new(),
            samples: std::collections::VecDeque::with_capacity(MAX_SAMPLES),
            set: Vec::with_capacity(MAX_SAMPLES),
            res: Vec::with_capacity(MAX_SAMPLES),
            sorted: Vec::with_capacity(MAX_SAMPLES),
            map_id: u32::MAX,
            pending: None,
            detections: 0,
        })
    }

    /// Forgets the samples (new map, or the map was rescaled).
    pub fn reset(&mut self) {
        self.samples.clear();
        self.pending = None;
        self.map_id = u32::MAX;
    }

    /// The marker centre in the camera (metres) in `gray`, when the marker is fully inside
    /// the image and PnP succeeds.
    pub fn measure(
        &mut self,
        gray: &opencv::core::Mat,
        camera: &Camera,
    ) -> anyhow::Result<Option<MarkerSeen>> {
        use opencv::prelude::MatTraitConst;
        if gray.empty() {
            return Ok(None);
        }
        self.detector.detect(gray, Some(camera), &mut self.dets)?;
        let det = self
            .dets
            .iter()
            .filter(|d| d.quiet_zone_clear && self.id.is_none_or(|id| d.id == id))
            .min_by_key(|d| d.id);
        let Some(det) = det else {
            return Ok(None);
        };
        if !det
            .corners
            .iter()
            .all(|c| camera.in_image(c, BORDER_MARGIN_PX))
        {
            return Ok(None);
        }
        let Some(pose) = marker_pose(camera, &det.corners, self.side_m) else {
            return Ok(None);
        };
        let m = pose.translation.vector;
        if !(m.iter().all(|v| v.is_finite()) && m.z >= DEPTH_RANGE_M.0 && m.z <= DEPTH_RANGE_M.1) {
            return Ok(None);
        }
        self.detections += 1;
        Ok(Some((m, det.corners)))
    }

    /// Adds the evidence of one tracked frame of map `map_id`: camera→map pose `twc` and
    /// the measured marker centre `m` (camera, metres). Tries a fit; an accepted one is kept
    /// in [`MarkerScale::pending`].
    pub fn add(&mut self, map_id: u32, t_ns: i64, twc: &Pose, m: &Vector3<f64>) {
        if map_id != self.map_id {
            self.reset();
            self.map_id = map_id;
        }
        if self.samples.len() >= MAX_SAMPLES {
            self.samples.pop_front();
        }
        self.samples.push_back(Sample {
            a: twc.rotation * m,
            c: twc.translation.vector,
            t_ns,
        });
        if self.pending.is_none() {
            self.pending = self.fit();
        }
    }

    /// Least-squares `(X, u)` over the samples (outliers dropped once); `None` until the
    /// fit is well determined.
    pub fn fit(&mut self) -> Option<ScaleFit> {
        if self.samples.len() < MIN_SAMPLES {
            return None;
        }
        let mut set = std::mem::take(&mut self.set);
        set.clear();
        set.extend(0..self.samples.len());
        let fit = self.fit_set(&mut set);
        self.set = set;
        fit
    }

    fn fit_set(&mut self, set: &mut Vec<usize>) -> Option<ScaleFit> {
        let first = self.solve(set)?;
        // Residuals of the first fit; drop gross outliers.
        self.res.clear();
        self.res
            .extend(self.samples.iter().map(|s| first.residual(s).norm()));
        self.sorted.clear();
        self.sorted.extend_from_slice(&self.res);
        self.sorted.sort_by(f64::total_cmp);
        let limit = OUTLIER_FACTOR * self.sorted[self.sorted.len() / 2].max(1e-12);
        set.retain(|&k| self.res[k] <= limit);
        if set.len() < MIN_SAMPLES {
            return None;
        }
        let lin = self.solve(set)?;
        let u = lin.u_now;
        if !(u > 0.0 && u.is_finite())
            || lin.spread_m < MIN_SPREAD_M
            || lin.rel_std_err > MAX_REL_STD_ERR
        {
            return None;
        }
        Some(ScaleFit {
            metres_per_unit: 1.0 / u,
            rel_std_err: lin.rel_std_err,
            samples: set.len(),
            spread_m: lin.spread_m,
        })
    }

    /// Least squares over `set` of `C_i = X(τ_i) − u(τ_i) a_i` with `u(τ) = u_now + u_rate τ`,
    /// `X(τ) = X + X_rate τ`, `τ_i` the sample's time relative to the newest (s): the map's
    /// own scale drifts while the samples accumulate — about the marker (X fixed) or about
    /// the map's origin (X scaled with u), both covered by a linear X(τ) — so the unit is
    /// taken at the newest sample, not averaged.
    fn solve(&self, set: &[usize]) -> Option<Linear> {
        let n = set.len();
        if n < MIN_SAMPLES.min(5) {
            return None;
        }
        let t_last = set.iter().map(|&k| self.samples[k].t_ns).max()?;
        let mut h = SMatrix::<f64, NP, NP>::zeros();
        let mut g = SVector::<f64, NP>::zeros();
        let mut ma = Vector3::zeros();
        for &k in set {
            let s = &self.samples[k];
            let j = Self::jacobian(s, t_last);
            h += j.transpose() * j;
            g -= j.transpose() * s.c;
            ma += s.a;
        }
        ma /= n as f64;
        let chol = h.cholesky()?;
        let theta = chol.solve(&g);
        let lin = Linear {
            x: Vector3::new(theta[0], theta[1], theta[2]),
            x_rate: Vector3::new(theta[3], theta[4], theta[5]),
            u_now: theta[6],
            u_rate: theta[7],
            t_last,
            spread_m: 0.0,
            rel_std_err: f64::INFINITY,
        };
        let mut sse = 0.0;
        let mut saa = 0.0;
        for &k in set {
            let s = &self.samples[k];
            sse += lin.residual(s).norm_squared();
            saa += (s.a - ma).norm_squared();
        }
        // 3n equations, NP unknowns.
        let dof = (3 * n).saturating_sub(NP).max(1) as f64;
        let cov = chol.inverse() * (sse / dof);
        let std_u = cov[(6, 6)].max(0.0).sqrt();
        Some(Linear {
            spread_m: (saa / n as f64).sqrt(),
            rel_std_err: std_u / lin.u_now.abs().max(1e-300),
            ..lin
        })
    }

    /// Row block of sample `s` for the unknowns `(X, X_rate, u_now, u_rate)`: the residual
    /// is `C_i + J θ`.
    fn jacobian(s: &Sample, t_last: i64) -> SMatrix<f64, 3, NP> {
        let tau = (s.t_ns - t_last) as f64 / 1e9;
        let mut j = SMatrix::<f64, 3, NP>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-Matrix3::<f64>::identity()));
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-Matrix3::<f64>::identity() * tau));
        j.set_column(6, &s.a);
        j.set_column(7, &(s.a * tau));
        j
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether no sample is held.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

impl super::branch::SlamBranch {
    /// Whether the current map's unit is metres (`metric_scale = "can_speed"` at
    /// initialisation, or `"aruco"` once the marker fit was applied).
    pub fn is_metric(&self) -> bool {
        self.metric
    }

    /// The marker fit applied to the current map (metres per initial map unit), when
    /// `metric_scale = "aruco"`.
    pub fn marker_scale_fit(&self) -> Option<ScaleFit> {
        self.marker_fit
    }

    /// After a tracked frame: with `metric_scale = "aruco"` and a map not yet metric, looks
    /// for the marker in `gray` and adds the evidence to the fit. Never fails the frame: a
    /// detection error is logged and the frame skipped.
    pub(super) fn observe_marker(&mut self, gray: &opencv::core::Mat) {
        if self.metric || self.state != super::TrackingState::Ok {
            return;
        }
        let Some(ms) = self.marker_scale.as_mut() else {
            return;
        };
        if ms.pending.is_some() {
            return;
        }
        match ms.measure(gray, &self.camera) {
            Ok(Some((m, _))) => {
                let twc = self.cur.tcw.inverse();
                ms.add(self.map.id, self.cur.t_ns, &twc, &m);
            }
            Ok(None) => {}
            Err(e) => tracing::debug!("{}: marker detection failed: {e}", self.name),
        }
    }

    /// Multiplies the map unit by `s`: the map, the last frame and the motion model.
    fn rescale(&mut self, s: f64) {
        self.map.rescale(s);
        self.last.tcw.translation.vector *= s;
        self.cur.tcw.translation.vector *= s;
        if let Some(v) = self.velocity.as_mut() {
            v.translation.vector *= s;
        }
    }

    /// Applies an accepted marker fit at a safe point (start of a frame, no background BA in
    /// flight, same map): the map, the last frame and the motion model are rescaled to
    /// metres and the self-check switches to metric limits.
    pub(super) fn apply_marker_scale(&mut self) {
        if self.mapping_busy() {
            return;
        }
        let map_id = self.map.id;
        let Some(ms) = self.marker_scale.as_mut() else {
            return;
        };
        let Some(fit) = ms.pending.take() else {
            return;
        };
        if ms.map_id != map_id || self.metric || self.state == super::TrackingState::NotInitialised
        {
            ms.reset();
            return;
        }
        ms.reset();
        let s = fit.metres_per_unit;
        self.rescale(s);
        self.metric = true;
        self.marker_fit = Some(fit);
        self.self_check.reset(true);
        self.stats.metric_rescales += 1;
        tracing::info!(
            "{}: map {} rescaled to metres by the marker: {:.4} m per unit ({} samples, spread {:.3} m, rel. std. err. {:.4})",
            self.name,
            map_id,
            s,
            fit.samples,
            fit.spread_m,
            fit.rel_std_err
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A head-like camera path in a map whose unit is `unit_m` metres, looking at a marker
    /// at `x` (metres, cabin frame); returns (twc in map units, m_i in metres).
    fn samples(unit_m: f64, n: usize, noise_m: f64) -> Vec<(Pose, Vector3<f64>)> {
        let x = Vector3::new(0.6, 0.1, -0.3);
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.1;
                let c = Vector3::new(0.03 * t.sin(), 0.04 * (0.7 * t).cos(), 0.01 * t.cos());
                let r = UnitQuaternion::from_euler_angles(0.1 * t.sin(), 0.2 * t.cos(), 0.05);
                // m = R⁻¹ (X − C), metres, plus a deterministic "noise".
                let wiggle =
                    noise_m * Vector3::new((7.0 * t).sin(), (11.0 * t).cos(), (5.0 * t).sin());
                let m = r.inverse() * (x - c) + wiggle;
                let twc = Isometry3::from_parts(Translation3::from(c / unit_m), r);
                (twc, m)
            })
            .collect()
    }

    /// One frame at 30 fps, ns.
    const FRAME_NS: i64 = 33_333_333;

    #[test]
    fn follows_a_drifting_map_unit() {
        // The map's unit drifts linearly from 0.70 to 0.77 m over the samples: the fit gives
        // the unit at the newest sample.
        let mut e = estimator();
        let n = 90;
        for (k, (twc, m)) in samples(1.0, n, 0.0003).into_iter().enumerate() {
            let unit = 0.70 + 0.07 * k as f64 / (n - 1) as f64;
            let twc = Isometry3::from_parts(
                Translation3::from(twc.translation.vector / unit),
                twc.rotation,
            );
            e.add(0, k as i64 * FRAME_NS, &twc, &m);
            if e.pending.is_some() && k < n - 1 {
                e.pending = None;
            }
        }
        let fit = e.pending.expect("a fit");
        assert!(
            (fit.metres_per_unit / 0.77 - 1.0).abs() < 0.01,
            "{fit:?} (truth 0.77)"
        );
    }

    fn estimator() -> MarkerScale {
        MarkerScale::new("DICT_4X4_50", Some(7), 0.09).unwrap()
    }

    #[test]
    fn recovers_the_map_unit_from_camera_baselines() {
        let mut e = estimator();
        for (k, (twc, m)) in samples(0.73, 60, 0.0005).into_iter().enumerate() {
            e.add(0, k as i64 * FRAME_NS, &twc, &m);
        }
        // Accepted as soon as its standard error is under MAX_REL_STD_ERR; the error is
        // within a few standard errors of it.
        let fit = e.pending.expect("a fit");
        let err = (fit.metres_per_unit / 0.73 - 1.0).abs();
        assert!(
            err < 0.05 && err < 3.0 * fit.rel_std_err,
            "{fit:?} (truth 0.73)"
        );
    }

    #[test]
    fn no_fit_without_enough_motion_or_samples() {
        let mut e = estimator();
        for (k, (twc, m)) in samples(0.73, MIN_SAMPLES - 1, 0.0).into_iter().enumerate() {
            e.add(0, k as i64 * FRAME_NS, &twc, &m);
        }
        assert!(e.pending.is_none());
        // A camera standing still: no baseline, no scale.
        let mut e = estimator();
        let (twc, m) = samples(0.73, 1, 0.0)[0];
        for k in 0..50 {
            e.add(0, k * FRAME_NS, &twc, &m);
        }
        assert!(e.pending.is_none());
    }

    #[test]
    fn samples_of_another_map_are_dropped() {
        let mut e = estimator();
        for (k, (twc, m)) in samples(0.73, 10, 0.0).into_iter().enumerate() {
            e.add(0, k as i64 * FRAME_NS, &twc, &m);
        }
        for (k, (twc, m)) in samples(0.5, 10, 0.0).into_iter().enumerate() {
            e.add(1, (10 + k as i64) * FRAME_NS, &twc, &m);
        }
        assert_eq!(e.len(), 10);
        assert!(e.pending.is_none());
    }

    #[test]
    fn bad_config_is_rejected() {
        assert!(MarkerScale::new("DICT_NOPE", None, 0.09).is_err());
        assert!(MarkerScale::new("DICT_4X4_50", None, 0.0).is_err());
        assert!(MarkerScale::new("DICT_4X4_50", None, f64::NAN).is_err());
    }

    #[test]
    fn images_without_a_marker_give_nothing() {
        let cam = Camera::pinhole(64, 48, 50.0, 50.0, 31.5, 23.5);
        let mut e = estimator();
        let black = opencv::core::Mat::zeros(48, 64, opencv::core::CV_8UC1)
            .unwrap()
            .to_mat()
            .unwrap();
        use opencv::prelude::MatExprTraitConst;
        assert_eq!(e.measure(&black, &cam).unwrap(), None);
        assert_eq!(
            e.measure(&opencv::core::Mat::default(), &cam).unwrap(),
            None
        );
    }
}
