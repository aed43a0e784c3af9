//! Marker reprojection error, as SEER-VAR's supplementary Sec. 3 defines it.
//!
//! For a marker R seen (OpenCV ArUco) in frames t_0, t_1, …: take its pose C_ti_T_R at
//! frame t_i (PnP on the four detected corners, IPPE-square then Levenberg–Marquardt, on
//! bearings from [`Camera::unproject`] so any camera model works), chain it with the run's
//! estimated C_t0_T_C_ti = (T_t0)⁻¹ · T_ti (inT_C for markers in the cabin, extT_C for markers
//! in the world; its translation times the Sim(3) scale when the branch has one, since a
//! monocular run has no metric scale and PnP has), project the corners X_j with the
//! sequence's camera into t_0 ([`Camera::project`]) and take e_j = ‖x̄_j − x_j‖ against the
//! corners detected at t_0. t_0 is the first frame where the marker is detected and the branch
//! has a pose; the statistics are over the corners of every other such frame (mean and
//! population standard deviation), also scaled to a 1408-pixel-wide image.

use super::traj_metrics::matching_time_indices;
use crate::capture::replay::MarkerSpec;
use crate::geometry::{Camera, Pose, Trajectory};
use nalgebra::{Point2, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Point2f, Point3d, Ptr, Vector};
use opencv::prelude::*;
use opencv::{aruco, calib3d, core, imgproc};

/// Image width (px) the normalised error refers to: Aria's 1408² RGB frames, as the paper.
pub const REFERENCE_WIDTH_PX: f64 = 1408.0;

/// One detected marker: id and corners (TL, TR, BR, BL, subpixel), and whether it is seen
/// whole ([`quiet_zone_clear`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Marker id in its dictionary.
    pub id: i32,
    /// Corners in pixels, OpenCV order TL, TR, BR, BL.
    pub corners: [Point2<f64>; 4],
    /// The white quiet zone is seen all around the black border, inside the image: the
    /// marker is not partly hidden, so its corners are its own (see [`quiet_zone_clear`]).
    pub quiet_zone_clear: bool,
}

/// The OpenCV `PREDEFINED_DICTIONARY_NAME` value of a dictionary name such as `"DICT_4X4_50"`.
pub fn dictionary_id(name: &str) -> Option<i32> {
    const NAMES: [&str; 21] = [
        "DICT_4X4_50",
        "DICT_4X4_100",
        "DICT_4X4_250",
        "DICT_4X4_1000",
        "DICT_5X5_50",
        "DICT_5X5_100",
        "DICT_5X5_250",
        "DICT_5X5_1000",
        "DICT_6X6_50",
        "DICT_6X6_100",
        "DICT_6X6_250",
        "DICT_6X6_1000",
        "DICT_7X7_50",
        "DICT_7X7_100",
        "DICT_7X7_250",
        "DICT_7X7_1000",
        "DICT_ARUCO_ORIGINAL",
        "DICT_APRILTAG_16h5",
        "DICT_APRILTAG_25h9",
        "DICT_APRILTAG_36h10",
        "DICT_APRILTAG_36h11",
    ];
    NAMES.iter().position(|n| *n == name).map(|i| i as i32)
}

/// An ArUco detector for one dictionary, with subpixel corner refinement; its buffers are
/// reused from frame to frame.
pub struct MarkerDetector {
    dictionary: Ptr<aruco::Dictionary>,
    params: Ptr<aruco::DetectorParameters>,
    corners: Vector<Vector<Point2f>>,
    ids: Vector<i32>,
    rejected: Vector<Vector<Point2f>>,
    grey: Mat,
    /// Scratch of [`quiet_zone_clear`]: grey levels outside and inside the border.
    outer: Vec<f64>,
    inner: Vec<f64>,
}

/// Window half-size (px) of the subpixel corner refinement (OpenCV's default is 5).
pub const CORNER_REFINE_WIN_PX: i32 = 5;
/// Iterations of the subpixel corner refinement.
pub const CORNER_REFINE_MAX_ITER: i32 = 100;
/// Convergence of the subpixel corner refinement (px).
pub const CORNER_REFINE_MIN_ACCURACY_PX: f64 = 0.001;

impl MarkerDetector {
    /// A detector for a predefined dictionary name; `Err` names an unknown one.
    pub fn new(dictionary: &str) -> anyhow::Result<Self> {
        let id = dictionary_id(dictionary).ok_or_else(|| {
            anyhow::anyhow!(
                "unknown ArUco dictionary {dictionary:?} (expected e.g. \"DICT_4X4_50\")"
            )
        })?;
        let dictionary = aruco::get_predefined_dictionary_i32(id)?;
        let mut params = aruco::DetectorParameters::create()?;
        params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
        params.set_corner_refinement_win_size(CORNER_REFINE_WIN_PX);
        params.set_corner_refinement_max_iterations(CORNER_REFINE_MAX_ITER);
        params.set_corner_refinement_min_accuracy(CORNER_REFINE_MIN_ACCURACY_PX);
        Ok(MarkerDetector {
            dictionary,
            params,
            corners: Vector::new(),
            ids: Vector::new(),
            rejected: Vector::new(),
            grey: Mat::default(),
            outer: Vec::new(),
            inner: Vec::new(),
        })
    }

    /// Detects the markers of a BGR or grey image into `out` (cleared first). With a camera,
    /// each corner is refined by [`refine_corners`] (edge lines; see there). Each detection
    /// says whether it is seen whole ([`Detection::quiet_zone_clear`]); a caller that needs
    /// the marker's true corners (a pose, a scale) skips the others.
    pub fn detect(
        &mut self,
        image: &Mat,
        camera: Option<&Camera>,
        out: &mut Vec<Detection>,
    ) -> anyhow::Result<()> {
        out.clear();
        if image.channels() == 3 {
            imgproc::cvt_color_def(image, &mut self.grey, imgproc::COLOR_BGR2GRAY)?;
        } else {
            image.copy_to(&mut self.grey)?;
        }
        let src = &self.grey;
        aruco::detect_markers(
            src,
            &self.dictionary,
            &mut self.corners,
            &mut self.ids,
            &self.params,
            &mut self.rejected,
        )?;
        for (k, id) in self.ids.iter().enumerate() {
            let c = self.corners.get(k)?;
            if c.len() != 4 {
                continue;
            }
            let mut corners = [Point2::origin(); 4];
            for (j, p) in c.iter().enumerate() {
                corners[j] = Point2::new(p.x as f64, p.y as f64);
            }
            if let Some(cam) = camera {
                if let Some(r) = refine_corners(src, cam, &corners) {
                    corners = r;
                }
            }
            let quiet_zone_clear =
                quiet_zone_clear(src, &corners, &mut self.outer, &mut self.inner);
            out.push(Detection {
                id,
                corners,
                quiet_zone_clear,
            });
        }
        Ok(())
    }
}

/// Distance from a side of [`quiet_zone_clear`]'s quiet-zone samples, in cells of the
/// smallest dictionary ([`MIN_CELLS_PER_SIDE`]; the middle of a one-cell quiet zone), and
/// of its border samples, in cells of the largest ([`MAX_CELLS_PER_SIDE`]; inside the black
/// border of any dictionary).
const QUIET_OFFSET_CELLS: f64 = 0.5;
/// Least distance (px) of the quiet-zone samples from the side, beyond its anti-aliased
/// edge: a marker whose half cell is less is too small to check (18 px a side for 4×4).
const QUIET_MIN_OFFSET_PX: f64 = 1.5;
/// Least level of a quiet-zone sample, as a fraction of the way from the border's black
/// to the quiet zone's white. On the real photo of `../shared/data/aruco` the darkest of
/// each marker's samples is at 0.92–0.97. On the synthetic drives the levels spread from
/// below 0 to 1 (8 115 of 8 879 detections at 1.0; measured before markers under 18 px
/// were exempted); at 1408² the markers scored, their errors and floors are the same with
/// any level from 0.3 to 0.8.
const QUIET_MIN_LEVEL: f64 = 0.6;
/// Samples per side of [`quiet_zone_clear`] (about one per 2 px, within these bounds).
const QUIET_SAMPLES: (usize, usize) = (8, 64);

/// Whether a detected marker is seen whole: half a cell outside each side, along its whole
/// length up to its corners, the image is as bright as the marker's quiet zone (at least
/// [`QUIET_MIN_LEVEL`] of the way from the black border's median, sampled just inside the
/// sides, to the brightest tenth of the quiet-zone samples), with every sample inside the
/// image. A marker too small for that (half a cell under [`QUIET_MIN_OFFSET_PX`]) shows no
/// sign of a hidden part and counts as clear. ArUco decodes a marker from its bits and
/// takes its corners from the outline of the dark quad it found: when a mirror, a pillar or
/// the image's edge hides part of the border or of the quiet zone next to it, that outline
/// follows the occluder, or the edge refinement ([`refine_corners`]) takes the occluder's
/// edge for the border's, and the corners (so the marker's pose) are off by up to pixels
/// though the id is right. On the 1408² synthetic urban drive of seed 1 such detections
/// (the world marker passing behind the rear-view mirror) were 7 of 26 and made nearly all
/// of the marker metric's floor (0.93 px, 0.01 px without them). `outer` and `inner` are
/// scratch buffers.
pub fn quiet_zone_clear(
    grey: &Mat,
    c: &[Point2<f64>; 4],
    outer: &mut Vec<f64>,
    inner: &mut Vec<f64>,
) -> bool {
    outer.clear();
    inner.clear();
    let centre = c
        .iter()
        .fold(nalgebra::Vector2::zeros(), |s, p| s + p.coords)
        / 4.0;
    for k in 0..4 {
        let (a, b) = (c[k], c[(k + 1) % 4]);
        let d = b - a;
        let len = d.norm();
        if len.is_nan() {
            return false;
        }
        // The side's normal, turned to point into the marker.
        let mut n = nalgebra::Vector2::new(-d.y, d.x) / len;
        if n.dot(&(centre - a.coords)) < 0.0 {
            n = -n;
        }
        let off = len / MIN_CELLS_PER_SIDE * QUIET_OFFSET_CELLS;
        if off < QUIET_MIN_OFFSET_PX {
            // Too small to tell its quiet zone from the blur of its border: no sign of a
            // hidden part (ArUco itself keeps detections 3 px from the image's edge).
            return true;
        }
        let off_in = (len / MAX_CELLS_PER_SIDE * QUIET_OFFSET_CELLS).max(QUIET_MIN_OFFSET_PX);
        let m = ((len / 2.0) as usize).clamp(QUIET_SAMPLES.0, QUIET_SAMPLES.1);
        for i in 0..=m {
            let t = i as f64 / m as f64;
            let p = a + d * t;
            let Some(v) = bilinear(grey, p.x - n.x * off, p.y - n.y * off) else {
                return false;
            };
            outer.push(v);
            // On the border, off the adjacent sides' edges.
            let along = t * len;
            if along >= 2.0 * off_in && along <= len - 2.0 * off_in {
                let Some(v) = bilinear(grey, p.x + n.x * off_in, p.y + n.y * off_in) else {
                    return false;
                };
                inner.push(v);
            }
        }
    }
    if inner.is_empty() {
        return false;
    }
    let darkest_outer = outer.iter().copied().fold(f64::INFINITY, f64::min);
    let k = outer.len() * 9 / 10;
    let white = *outer.select_nth_unstable_by(k, f64::total_cmp).1;
    let k = inner.len() / 2;
    let black = *inner.select_nth_unstable_by(k, f64::total_cmp).1;
    let contrast = white - black;
    contrast >= EDGE_MIN_CONTRAST && darkest_outer >= black + QUIET_MIN_LEVEL * contrast
}

/// Part of each side used for edge points (the ends, near the corners, are skipped).
const EDGE_SPAN: (f64, f64) = (0.15, 0.85);
/// Most edge samples per side.
const EDGE_MAX_SAMPLES: usize = 64;
/// Step (px) of the intensity profile across an edge.
const EDGE_STEP_PX: f64 = 0.25;
/// Largest half-length (px) of the profile across an edge; it is also kept under half a
/// marker cell so that the inner bits' edges stay out of it.
const EDGE_MAX_REACH_PX: f64 = 4.0;
/// Samples at each end of a profile that give the dark and bright levels.
const EDGE_LEVEL_SAMPLES: usize = 3;
/// Least grey-level step (0–255) for a profile to be used.
const EDGE_MIN_CONTRAST: f64 = 20.0;
/// Fewest edge points for a side's line.
const EDGE_MIN_POINTS: usize = 6;
/// Largest move (px) a refinement may make; beyond it the detector's corner is kept.
const EDGE_MAX_SHIFT_PX: f64 = 1.5;
/// Marker cells along a side for the 4×4 … 7×7 dictionaries plus border: the smallest (4 + 2).
const MIN_CELLS_PER_SIDE: f64 = 6.0;
/// The same, the largest (7 + 2): the black border is at least this part of a side.
const MAX_CELLS_PER_SIDE: f64 = 9.0;

fn bilinear(g: &Mat, x: f64, y: f64) -> Option<f64> {
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= g.cols() as f64 || y0 + 1.0 >= g.rows() as f64 {
        return None;
    }
    let (fx, fy) = (x - x0, y - y0);
    let (c, r) = (x0 as i32, y0 as i32);
    let p = |r: i32, c: i32| g.at_2d::<u8>(r, c).ok().map(|v| *v as f64);
    let (a, b, cc, d) = (p(r, c)?, p(r, c + 1)?, p(r + 1, c)?, p(r + 1, c + 1)?);
    Some(a * (1.0 - fx) * (1.0 - fy) + b * fx * (1.0 - fy) + cc * (1.0 - fx) * fy + d * fx * fy)
}

/// Refines the four corners of a detected marker: along each side, the subpixel edge (the
/// gradient peak of an intensity profile across it, parabola-refined) at up to 64 points;
/// a line fitted to them on the normalised image plane (bearings from `unproject`, where
/// the sides of the square are straight whatever the lens); corners = intersections of
/// adjacent lines, projected back. `None` (keep the detector's corners) when a side has too
/// few edge points or a corner would move more than `EDGE_MAX_SHIFT_PX`.
pub fn refine_corners(
    grey: &Mat,
    camera: &Camera,
    c: &[Point2<f64>; 4],
) -> Option<[Point2<f64>; 4]> {
    let mut lines = [(nalgebra::Vector2::zeros(), nalgebra::Vector2::zeros()); 4];
    let mut profile = Vec::with_capacity(64);
    for k in 0..4 {
        let (a, b) = (c[k], c[(k + 1) % 4]);
        let d = b - a;
        let len = d.norm();
        if len < 8.0 {
            return None;
        }
        let n = nalgebra::Vector2::new(-d.y, d.x) / len;
        let reach = (len / MIN_CELLS_PER_SIDE / 2.0).min(EDGE_MAX_REACH_PX);
        let steps = (reach / EDGE_STEP_PX).floor() as i32;
        let samples =
            ((len * (EDGE_SPAN.1 - EDGE_SPAN.0)) as usize).clamp(EDGE_MIN_POINTS, EDGE_MAX_SAMPLES);
        let mut pts: Vec<nalgebra::Vector2<f64>> = Vec::with_capacity(samples);
        for i in 0..samples {
            let t = EDGE_SPAN.0 + (EDGE_SPAN.1 - EDGE_SPAN.0) * (i as f64 + 0.5) / samples as f64;
            let p = a + d * t;
            profile.clear();
            for s in -steps..=steps {
                let q = p + n * (s as f64 * EDGE_STEP_PX);
                match bilinear(grey, q.x, q.y) {
                    Some(v) => profile.push(v),
                    None => break,
                }
            }
            if profile.len() != (2 * steps + 1) as usize {
                continue;
            }
            // Edge position by the area under the normalised profile: for a step at e blurred
            // by any symmetric kernel, ∫ q(s) ds over [−R, R] = R − e. Unlike a gradient peak,
            // this is not pulled towards pixel centres by the interpolation.
            let m = EDGE_LEVEL_SAMPLES.min(profile.len() / 4).max(1);
            let lo = profile[..m].iter().sum::<f64>() / m as f64;
            let hi = profile[profile.len() - m..].iter().sum::<f64>() / m as f64;
            if (hi - lo).abs() < EDGE_MIN_CONTRAST {
                continue;
            }
            let q: Vec<f64> = profile.iter().map(|v| (v - lo) / (hi - lo)).collect();
            let area: f64 = q
                .windows(2)
                .map(|w| 0.5 * (w[0] + w[1]) * EDGE_STEP_PX)
                .sum();
            let reach_used = steps as f64 * EDGE_STEP_PX;
            let s = reach_used - area;
            if s.abs() > reach_used {
                continue;
            }
            let e = p + n * s;
            let bear = camera.unproject(&Point2::from(e.coords))?;
            if bear.z <= 1e-9 {
                return None;
            }
            pts.push(nalgebra::Vector2::new(bear.x / bear.z, bear.y / bear.z));
        }
        if pts.len() < EDGE_MIN_POINTS {
            return None;
        }
        // Total least squares: the line through the centroid along the main direction.
        let cen = pts.iter().fold(nalgebra::Vector2::zeros(), |s, p| s + p) / pts.len() as f64;
        let mut cov = nalgebra::Matrix2::zeros();
        for p in &pts {
            let q = p - cen;
            cov += q * q.transpose();
        }
        let eig = cov.symmetric_eigen();
        let i = if eig.eigenvalues[0] > eig.eigenvalues[1] {
            0
        } else {
            1
        };
        lines[k] = (cen, eig.eigenvectors.column(i).into_owned());
    }
    let mut out = [Point2::origin(); 4];
    for k in 0..4 {
        // Corner k is where side k−1 (c[k−1] → c[k]) meets side k (c[k] → c[k+1]).
        let (p1, d1) = lines[(k + 3) % 4];
        let (p2, d2) = lines[k];
        let m = nalgebra::Matrix2::from_columns(&[d1, -d2]);
        let ts = m.try_inverse()? * (p2 - p1);
        let x = p1 + d1 * ts[0];
        let px = camera.project(&nalgebra::Vector3::new(x.x, x.y, 1.0))?;
        if (px - c[k]).norm() > EDGE_MAX_SHIFT_PX {
            return None;
        }
        out[k] = px;
    }
    Some(out)
}

/// Marker→camera pose C_T_R of a square marker of side `side_m` from its detected corners
/// (PnP on normalised bearings: IPPE-square, then Levenberg–Marquardt). `None` when a corner
/// does not unproject or PnP fails.
pub fn marker_pose(camera: &Camera, corners: &[Point2<f64>; 4], side_m: f64) -> Option<Pose> {
    let h = side_m / 2.0;
    let obj: Vector<Point3d> = [(-h, h), (h, h), (h, -h), (-h, -h)]
        .iter()
        .map(|&(x, y)| Point3d::new(x, y, 0.0))
        .collect();
    let mut img: Vector<core::Point2d> = Vector::with_capacity(4);
    for c in corners {
        let b = camera.unproject(c)?;
        if b.z <= 1e-9 {
            return None;
        }
        img.push(core::Point2d::new(b.x / b.z, b.y / b.z));
    }
    let k = Mat::eye(3, 3, core::CV_64F).ok()?.to_mat().ok()?;
    let dist = Mat::default();
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let ok = calib3d::solve_pnp(
        &obj,
        &img,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_IPPE_SQUARE,
    )
    .ok()?;
    if !ok {
        return None;
    }
    let crit =
        core::TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-12)
            .ok()?;
    calib3d::solve_pnp_refine_lm(&obj, &img, &k, &dist, &mut rvec, &mut tvec, crit).ok()?;
    let r = Vector3::new(
        *rvec.at::<f64>(0).ok()?,
        *rvec.at::<f64>(1).ok()?,
        *rvec.at::<f64>(2).ok()?,
    );
    let t = Vector3::new(
        *tvec.at::<f64>(0).ok()?,
        *tvec.at::<f64>(1).ok()?,
        *tvec.at::<f64>(2).ok()?,
    );
    Some(Pose::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_scaled_axis(r),
    ))
}

/// The detections of one marker in one frame.
#[derive(Clone, Copy, Debug)]
pub struct MarkerObs {
    /// Row of the frame in `frames.csv`.
    pub row: usize,
    /// Frame time (s).
    pub t_s: f64,
    /// Detected corners.
    pub corners: [Point2<f64>; 4],
}

/// The reprojection errors of one marker against one branch.
#[derive(Clone, Debug, Default)]
pub struct MarkerErrors {
    /// e_j for every corner of every scored frame (px).
    pub errors_px: Vec<f64>,
    /// Frames scored (those with a detection, a branch pose and a PnP pose, t_0 excluded).
    pub frames_scored: usize,
    /// Row of the reference frame t_0.
    pub reference_row: usize,
}

/// Mean and population standard deviation; `None` when empty.
pub fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    Some((m, var.sqrt()))
}

/// The reprojection errors of one marker (supplementary Sec. 3; module docs). `scale` is
/// applied to the run's relative translations (the Sim(3) scale, or 1). `Err` says why none
/// could be computed.
pub fn reprojection_errors(
    camera: &Camera,
    spec: &MarkerSpec,
    obs: &[MarkerObs],
    est: &Trajectory,
    scale: f64,
    max_diff: f64,
) -> Result<MarkerErrors, String> {
    if obs.is_empty() {
        return Err(format!(
            "marker {} ({}) was never detected",
            spec.id, spec.dictionary
        ));
    }
    let with_pose: Vec<(&MarkerObs, Pose)> = obs
        .iter()
        .filter_map(|o| {
            let m = matching_time_indices(&[o.t_s], &est.stamps, max_diff);
            m.first().map(|&(_, k)| (o, est.poses[k]))
        })
        .collect();
    let Some(&(o0, t0)) = with_pose.first() else {
        return Err(format!(
            "the {} branch has no pose at any of the {} frames where marker {} is seen",
            spec.frame,
            obs.len(),
            spec.id
        ));
    };
    if with_pose.len() < 2 {
        return Err(format!(
            "marker {} is seen in only one frame with a {} pose (t_0 itself)",
            spec.id, spec.frame
        ));
    }
    let corners = spec.corners_marker();
    let t0_inv = t0.inverse();
    let mut out = MarkerErrors {
        reference_row: o0.row,
        ..Default::default()
    };
    for &(o, ti) in &with_pose[1..] {
        let Some(c_ti_t_r) = marker_pose(camera, &o.corners, spec.side_m) else {
            continue;
        };
        let mut rel = t0_inv * ti;
        rel.translation.vector *= scale;
        let chain = rel * c_ti_t_r;
        let mut errs = [0.0; 4];
        let mut ok = true;
        for (j, x) in corners.iter().enumerate() {
            let p: Point3<f64> = chain * x;
            match camera.project(&p.coords) {
                Some(px) => errs[j] = (px - o0.corners[j]).norm(),
                None => ok = false,
            }
        }
        if ok {
            out.errors_px.extend_from_slice(&errs);
            out.frames_scored += 1;
        }
    }
    if out.frames_scored == 0 {
        return Err(format!(
            "marker {}: no frame after t_0 gave a marker pose that projects into t_0",
            spec.id
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::imgcodecs;

    const ARUCO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/aruco/");

    #[test]
    fn detects_the_six_markers_of_the_opencv_sample() {
        let img = imgcodecs::imread(
            format!("{ARUCO}singlemarkersoriginal.jpg"),
            imgcodecs::IMREAD_COLOR,
        )
        .unwrap();
        assert!(!img.empty());
        let mut d = MarkerDetector::new("DICT_6X6_250").unwrap();
        let mut out = Vec::new();
        d.detect(&img, None, &mut out).unwrap();
        let mut ids: Vec<i32> = out.iter().map(|m| m.id).collect();
        ids.sort();
        assert_eq!(ids, vec![23, 40, 62, 98, 124, 203]);
        // tutorial_camera_params.yml's K (its small distortion left out): every marker gets a
        // pose in front of the camera whose corners reproject within 2 px.
        let cam = Camera::pinhole(640, 480, 628.158, 628.156, 324.099, 260.908);
        for m in &out {
            let p = marker_pose(&cam, &m.corners, 0.05).unwrap();
            assert!(p.translation.vector.z > 0.0);
            for (j, x) in [
                (-0.025, 0.025),
                (0.025, 0.025),
                (0.025, -0.025),
                (-0.025, -0.025),
            ]
            .iter()
            .enumerate()
            {
                let q = p * Point3::new(x.0, x.1, 0.0);
                let px = cam.project(&q.coords).unwrap();
                assert!(
                    (px - m.corners[j]).norm() < 2.0,
                    "marker {} corner {j}",
                    m.id
                );
            }
        }
        // Printed on white paper, all six are seen whole.
        assert!(out.iter().all(|m| m.quiet_zone_clear));
        // Edge-line refinement on a real photo keeps all six and moves corners by < 1.5 px.
        let mut refined = Vec::new();
        d.detect(&img, Some(&cam), &mut refined).unwrap();
        assert_eq!(refined.len(), 6);
        assert!(refined.iter().all(|m| m.quiet_zone_clear));
        for (a, b) in out.iter().zip(&refined) {
            assert_eq!(a.id, b.id);
            for j in 0..4 {
                assert!((a.corners[j] - b.corners[j]).norm() <= EDGE_MAX_SHIFT_PX);
            }
        }
        assert!(MarkerDetector::new("DICT_9X9_1").is_err());
    }

    /// A 120-px DICT_4X4_50 marker (20-px cells) with its top-left at (x, y) on a white
    /// 320×240 image.
    fn marker_on_white(x: i32, y: i32) -> Mat {
        let dict = aruco::get_predefined_dictionary_i32(0).unwrap();
        let mut m = Mat::default();
        aruco::draw_marker(&dict, 7, 120, &mut m, 1).unwrap();
        let mut img =
            Mat::new_rows_cols_with_default(240, 320, core::CV_8UC1, core::Scalar::all(255.0))
                .unwrap();
        let mut roi = Mat::roi_mut(&mut img, core::Rect::new(x, y, 120, 120)).unwrap();
        m.copy_to(&mut roi).unwrap();
        img
    }

    /// The one detection of `img` (id 7), with and without the edge refinement.
    fn detect_one(img: &Mat) -> [Detection; 2] {
        let cam = Camera::pinhole(320, 240, 300.0, 300.0, 160.0, 120.0);
        let mut d = MarkerDetector::new("DICT_4X4_50").unwrap();
        let mut plain = Vec::new();
        d.detect(img, None, &mut plain).unwrap();
        let mut refined = Vec::new();
        d.detect(img, Some(&cam), &mut refined).unwrap();
        assert_eq!(plain.len(), 1, "{plain:?}");
        assert_eq!(refined.len(), 1, "{refined:?}");
        assert_eq!(plain[0].id, 7);
        [plain[0], refined[0]]
    }

    #[test]
    fn a_marker_in_its_quiet_zone_is_clear() {
        for d in detect_one(&marker_on_white(100, 60)) {
            assert!(d.quiet_zone_clear, "{d:?}");
        }
    }

    #[test]
    fn a_marker_whose_quiet_zone_is_partly_hidden_is_detected_but_not_clear() {
        // A mid-grey bar (150 of 255) over the white above the marker's left half, down to
        // 2 px from its border: ArUco still finds the marker and its id, from the black
        // quad and its bits.
        let mut img = marker_on_white(100, 60);
        imgproc::rectangle(
            &mut img,
            core::Rect::new(80, 20, 90, 38),
            core::Scalar::all(150.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        for d in detect_one(&img) {
            assert!(!d.quiet_zone_clear, "{d:?}");
        }
    }

    #[test]
    fn a_marker_against_the_image_edge_is_detected_but_not_clear() {
        // Its border 5 px from the left edge: the quiet zone there is outside the image.
        for d in detect_one(&marker_on_white(5, 60)) {
            assert!(!d.quiet_zone_clear, "{d:?}");
        }
    }

    #[test]
    fn pnp_recovers_a_known_pose() {
        let cam = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        let pose = Pose::from_parts(
            Translation3::new(0.1, -0.05, 1.2),
            UnitQuaternion::from_euler_angles(0.3, -0.4, 0.2),
        );
        let h = 0.1;
        let mut c = [Point2::origin(); 4];
        for (j, (x, y)) in [(-h, h), (h, h), (h, -h), (-h, -h)].iter().enumerate() {
            let p = pose * Point3::new(*x, *y, 0.0);
            c[j] = cam.project(&p.coords).unwrap();
        }
        let est = marker_pose(&cam, &c, 2.0 * h).unwrap();
        assert!((est.translation.vector - pose.translation.vector).norm() < 1e-9);
        assert!(est.rotation.angle_to(&pose.rotation) < 1e-9);
    }
}
