//! One frame as the tracker sees it: keypoints in distorted pixels, their unit bearings
//! (from the camera model's `unproject`), a grid for window searches, and the map-point
//! association per keypoint. Buffers are reused between frames.

use crate::features::{Descriptor, Features, Keypoint};
use crate::geometry::Camera;
use nalgebra::{Isometry3, Matrix2x3, Point2, Vector3};

/// Grid columns used for window searches (ORB-SLAM uses 64×48).
const GRID_COLS: usize = 64;
/// Grid rows used for window searches.
const GRID_ROWS: usize = 48;

/// Scale pyramid parameters of the ORB extractor (per level: scale factor, σ², 1/σ²).
#[derive(Clone, Debug)]
pub struct ScalePyramid {
    /// Scale factor between levels (ORB: 1.2).
    pub scale_factor: f64,
    /// Scale of each level, `scale_factor^level`.
    pub factors: Vec<f64>,
    /// Measurement variance σ² of each level (`factor²`, pixels²).
    pub sigma2: Vec<f64>,
    /// Information 1/σ² of each level.
    pub inv_sigma2: Vec<f64>,
}

impl ScalePyramid {
    /// A pyramid of `levels` levels with `scale_factor` between them.
    pub fn new(scale_factor: f64, levels: usize) -> Self {
        let levels = levels.max(1);
        let factors: Vec<f64> = (0..levels).map(|l| scale_factor.powi(l as i32)).collect();
        let sigma2: Vec<f64> = factors.iter().map(|f| f * f).collect();
        let inv_sigma2 = sigma2.iter().map(|s| 1.0 / s).collect();
        ScalePyramid {
            scale_factor,
            factors,
            sigma2,
            inv_sigma2,
        }
    }

    /// Number of levels.
    pub fn levels(&self) -> usize {
        self.factors.len()
    }

    /// Scale of a level (clamped to the pyramid).
    pub fn factor(&self, level: u8) -> f64 {
        self.factors[(level as usize).min(self.factors.len() - 1)]
    }

    /// σ² of a level (clamped).
    pub fn sigma2(&self, level: u8) -> f64 {
        self.sigma2[(level as usize).min(self.sigma2.len() - 1)]
    }

    /// 1/σ² of a level (clamped).
    pub fn inv_sigma2(&self, level: u8) -> f64 {
        self.inv_sigma2[(level as usize).min(self.inv_sigma2.len() - 1)]
    }

    /// Predicted pyramid level of a point seen at `dist` whose largest valid distance is
    /// `max_dist` (ORB-SLAM's `PredictScale`).
    pub fn predict_level(&self, max_dist: f64, dist: f64) -> u8 {
        let ratio = max_dist / dist.max(1e-12);
        let l = (ratio.ln() / self.scale_factor.ln()).ceil();
        l.clamp(0.0, (self.levels() - 1) as f64) as u8
    }
}

/// A uniform grid of keypoint indices over the image, for window searches. Stored flat
/// (compressed rows: one index buffer, one start offset per cell), so that a rebuild and a
/// copy into a keyframe allocate nothing per cell.
#[derive(Clone, Debug, Default)]
pub struct Grid {
    cell_w: f64,
    cell_h: f64,
    /// Start of each cell's indices in `idx`, row-major, plus the end (`GRID_COLS ×
    /// GRID_ROWS + 1` entries once built; empty before).
    start: Vec<u32>,
    /// Keypoint indices cell by cell, ascending within a cell.
    idx: Vec<u32>,
}

impl Grid {
    /// The cell of a keypoint.
    fn cell_of(&self, kp: &Keypoint) -> usize {
        let cx =
            ((kp.x as f64 / self.cell_w).floor() as i64).clamp(0, GRID_COLS as i64 - 1) as usize;
        let cy =
            ((kp.y as f64 / self.cell_h).floor() as i64).clamp(0, GRID_ROWS as i64 - 1) as usize;
        cy * GRID_COLS + cx
    }

    /// Refills the grid with `kps` for an image of `width`×`height` (buffers keep capacity).
    pub fn build(&mut self, kps: &[Keypoint], width: u32, height: u32) {
        self.cell_w = (width.max(1) as f64) / GRID_COLS as f64;
        self.cell_h = (height.max(1) as f64) / GRID_ROWS as f64;
        let n = GRID_COLS * GRID_ROWS;
        let mut start = std::mem::take(&mut self.start);
        start.clear();
        start.resize(n + 1, 0);
        // Counts, then exclusive prefix sums: start[c] = first slot of cell c.
        for kp in kps {
            start[self.cell_of(kp) + 1] += 1;
        }
        for c in 0..n {
            start[c + 1] += start[c];
        }
        // Counting sort in keypoint order (ascending within a cell). start[c] is used as
        // cell c's write cursor, ending at the next cell's first slot; shifting by one
        // restores the starts.
        self.idx.clear();
        self.idx.resize(kps.len(), 0);
        for (i, kp) in kps.iter().enumerate() {
            let c = self.cell_of(kp);
            self.idx[start[c] as usize] = i as u32;
            start[c] += 1;
        }
        for c in (1..=n).rev() {
            start[c] = start[c - 1];
        }
        start[0] = 0;
        self.start = start;
    }

    /// Indices of keypoints within `r` pixels (square window) of `(x, y)` whose octave lies in
    /// `[min_level, max_level]`, into `out` (cleared first).
    // Eight plain arguments on the hottest path of tracking; a parameter struct would be
    // built per query.
    #[allow(clippy::too_many_arguments)]
    pub fn in_area(
        &self,
        kps: &[Keypoint],
        x: f64,
        y: f64,
        r: f64,
        min_level: u8,
        max_level: u8,
        out: &mut Vec<u32>,
    ) {
        out.clear();
        if self.start.is_empty() {
            return;
        }
        let c0 = (((x - r) / self.cell_w).floor() as i64).max(0);
        let c1 = (((x + r) / self.cell_w).floor() as i64).min(GRID_COLS as i64 - 1);
        let r0 = (((y - r) / self.cell_h).floor() as i64).max(0);
        let r1 = (((y + r) / self.cell_h).floor() as i64).min(GRID_ROWS as i64 - 1);
        if c0 > c1 || r0 > r1 {
            return;
        }
        for row in r0..=r1 {
            for col in c0..=c1 {
                let c = row as usize * GRID_COLS + col as usize;
                let cell = &self.idx[self.start[c] as usize..self.start[c + 1] as usize];
                for &i in cell {
                    let kp = &kps[i as usize];
                    if kp.octave < min_level || kp.octave > max_level {
                        continue;
                    }
                    if (kp.x as f64 - x).abs() <= r && (kp.y as f64 - y).abs() <= r {
                        out.push(i);
                    }
                }
            }
        }
    }
}

/// The current frame: features, bearings, grid, pose (world→camera `tcw`) and associations.
#[derive(Clone, Debug, Default)]
pub struct Frame {
    /// Time, ns.
    pub t_ns: i64,
    /// Keypoints (distorted pixels).
    pub keypoints: Vec<Keypoint>,
    /// Descriptors, one per keypoint.
    pub descriptors: Vec<Descriptor>,
    /// Unit bearing per keypoint (zero when the model cannot unproject it).
    pub bearings: Vec<Vector3<f64>>,
    /// Grid over the keypoints.
    pub grid: Grid,
    /// Map point matched to each keypoint.
    pub points: Vec<Option<u32>>,
    /// Whether the match of each keypoint was rejected by the pose optimisation.
    pub outlier: Vec<bool>,
    /// World→camera pose (inverse of the paper's camera→frame T_C).
    pub tcw: Isometry3<f64>,
}

impl Frame {
    /// Loads `features` of time `t_ns` (buffers reused); associations cleared.
    pub fn load(&mut self, t_ns: i64, features: &Features, camera: &Camera) {
        self.t_ns = t_ns;
        self.keypoints.clear();
        self.descriptors.clear();
        self.bearings.clear();
        let n = features.keypoints.len().min(features.descriptors.len());
        for i in 0..n {
            let kp = features.keypoints[i];
            if !kp.x.is_finite() || !kp.y.is_finite() {
                continue;
            }
            let b = camera
                .unproject(&Point2::new(kp.x as f64, kp.y as f64))
                .unwrap_or_else(Vector3::zeros);
            self.keypoints.push(kp);
            self.descriptors.push(features.descriptors[i]);
            self.bearings.push(b);
        }
        self.grid
            .build(&self.keypoints, camera.width, camera.height);
        self.points.clear();
        self.points.resize(self.keypoints.len(), None);
        self.outlier.clear();
        self.outlier.resize(self.keypoints.len(), false);
    }

    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Number of keypoints matched to a map point and not outliers.
    pub fn inliers(&self) -> usize {
        self.points
            .iter()
            .zip(&self.outlier)
            .filter(|(p, o)| p.is_some() && !**o)
            .count()
    }
}

/// Hamming distance between two 256-bit descriptors, on 64-bit words.
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    let mut d = 0;
    for k in 0..4 {
        let mut wa = [0u8; 8];
        let mut wb = [0u8; 8];
        wa.copy_from_slice(&a[k * 8..k * 8 + 8]);
        wb.copy_from_slice(&b[k * 8..k * 8 + 8]);
        d += (u64::from_ne_bytes(wa) ^ u64::from_ne_bytes(wb)).count_ones();
    }
    d
}

/// Projection with its Jacobian: analytic for an undistorted pinhole, the camera model's
/// `project_with_jacobian` otherwise.
#[inline]
pub fn project_jac(camera: &Camera, p: &Vector3<f64>) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
    if let crate::geometry::CameraParams::Pinhole {
        fx,
        fy,
        cx,
        cy,
        k1,
        k2,
        p1,
        p2,
        k3,
    } = camera.params
    {
        if k1 == 0.0 && k2 == 0.0 && p1 == 0.0 && p2 == 0.0 && k3 == 0.0 {
            if p.z <= 1e-9 {
                return None;
            }
            let iz = 1.0 / p.z;
            let iz2 = iz * iz;
            let px = Point2::new(fx * p.x * iz + cx, fy * p.y * iz + cy);
            let j = Matrix2x3::new(fx * iz, 0.0, -fx * p.x * iz2, 0.0, fy * iz, -fy * p.y * iz2);
            return Some((px, j));
        }
    }
    camera.project_with_jacobian(p)
}

/// An approximate focal length in pixels (for converting pixel thresholds into angles):
/// the image motion of a small angle at the optical axis.
pub fn approx_focal(camera: &Camera) -> f64 {
    const SMALL_ANGLE: f64 = 1e-3;
    let a = camera.project(&Vector3::new(0.0, 0.0, 1.0));
    let b = camera.project(&Vector3::new(SMALL_ANGLE, 0.0, 1.0));
    match (a, b) {
        (Some(a), Some(b)) if (b.x - a.x).abs() > 1e-9 => (b.x - a.x).abs() / SMALL_ANGLE,
        _ => camera.width.max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hamming_matches_bytewise() {
        let mut a = [0u8; 32];
        let mut b = [0u8; 32];
        for i in 0..32 {
            a[i] = (i * 37) as u8;
            b[i] = (i * 11 + 3) as u8;
        }
        assert_eq!(hamming(&a, &b), crate::features::hamming(&a, &b));
    }

    #[test]
    fn grid_finds_points_in_window() {
        let kps: Vec<Keypoint> = (0..100)
            .map(|i| Keypoint {
                x: (i % 10) as f32 * 10.0,
                y: (i / 10) as f32 * 10.0,
                ..Default::default()
            })
            .collect();
        let mut g = Grid::default();
        g.build(&kps, 100, 100);
        let mut out = Vec::new();
        g.in_area(&kps, 50.0, 50.0, 10.5, 0, 7, &mut out);
        assert_eq!(out.len(), 9);
    }

    #[test]
    fn grid_returns_cells_row_major_then_index_order() {
        // Scattered keypoints (several per cell, some outside the image): the window search
        // returns the ones inside the window, cell by cell (row-major), ascending within a
        // cell, as the former per-cell vectors did.
        let (w, h) = (320u32, 240u32);
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as f32 / (1u64 << 31) as f32
        };
        let kps: Vec<Keypoint> = (0..2000)
            .map(|i| Keypoint {
                x: next() * (w as f32 + 20.0) - 10.0,
                y: next() * (h as f32 + 20.0) - 10.0,
                octave: (i % 8) as u8,
                ..Default::default()
            })
            .collect();
        let mut g = Grid::default();
        g.build(&kps[..500], w, h);
        g.build(&kps, w, h);
        let cell = |kp: &Keypoint| {
            let cx = ((kp.x as f64 / (w as f64 / GRID_COLS as f64)).floor() as i64)
                .clamp(0, GRID_COLS as i64 - 1);
            let cy = ((kp.y as f64 / (h as f64 / GRID_ROWS as f64)).floor() as i64)
                .clamp(0, GRID_ROWS as i64 - 1);
            (cy, cx)
        };
        let mut out = Vec::new();
        for &(x, y, r, lo, hi) in &[
            (100.0, 80.0, 15.0, 0u8, 7u8),
            (5.0, 5.0, 30.0, 1, 3),
            (310.0, 230.0, 40.0, 0, 0),
            (160.0, 120.0, 200.0, 2, 5),
        ] {
            g.in_area(&kps, x, y, r, lo, hi, &mut out);
            let mut want: Vec<u32> = (0..kps.len() as u32)
                .filter(|&i| {
                    let kp = &kps[i as usize];
                    let (cy, cx) = cell(kp);
                    let c0 = ((x - r) / (w as f64 / GRID_COLS as f64)).floor() as i64;
                    let c1 = ((x + r) / (w as f64 / GRID_COLS as f64)).floor() as i64;
                    let r0 = ((y - r) / (h as f64 / GRID_ROWS as f64)).floor() as i64;
                    let r1 = ((y + r) / (h as f64 / GRID_ROWS as f64)).floor() as i64;
                    (c0..=c1).contains(&cx)
                        && (r0..=r1).contains(&cy)
                        && kp.octave >= lo
                        && kp.octave <= hi
                        && (kp.x as f64 - x).abs() <= r
                        && (kp.y as f64 - y).abs() <= r
                })
                .collect();
            want.sort_by_key(|&i| (cell(&kps[i as usize]), i));
            assert!(!want.is_empty());
            assert_eq!(out, want);
        }
    }

    #[test]
    fn pinhole_jacobian_matches_numeric() {
        let cam = Camera::pinhole(640, 480, 500.0, 510.0, 320.0, 240.0);
        let p = Vector3::new(0.3, -0.2, 2.0);
        let (px, j) = project_jac(&cam, &p).unwrap();
        for k in 0..3 {
            let mut q = p;
            q[k] += 1e-6;
            let pq = cam.project(&q).unwrap();
            assert!(((pq.x - px.x) / 1e-6 - j[(0, k)]).abs() < 1e-3);
            assert!(((pq.y - px.y) / 1e-6 - j[(1, k)]).abs() < 1e-3);
        }
    }
}
