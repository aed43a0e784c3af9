//! Replay drives, format `seer-var-replay/1` (DESIGN.md §3.1): a validating reader
//! ([`ReplaySequence`]), a writer ([`ReplayWriter`]) and the replay [`FrameSource`].
//!
//! The reader checks the whole folder up front (meta, every row of `frames.csv`, that every
//! frame file exists, TUM files, markers) and names the file and line of the first problem;
//! images are decoded lazily, one at a time. The writer writes `meta.toml` last, so a folder
//! that a crashed writer left behind is refused by the reader rather than read half-complete.

pub use super::replay_source::ReplaySource;
#[cfg(test)]
use super::{FrameSource, SourceEvent};
use crate::config::toml_error_line;
use crate::geometry::pose::{pose_from_xyz_qxyzw, pose_to_xyz_qxyzw};
use crate::geometry::{Camera, CameraParams, Pose, Trajectory};
use crate::vehicle::VehicleMapping;
use crate::Context;
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use opencv::{core, imgcodecs};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The format tag in `meta.toml`.
pub const FORMAT: &str = "seer-var-replay/1";

/// A replay error naming the file (and line) at fault.
#[derive(Debug, thiserror::Error)]
#[error("{path}{}: {msg}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct ReplayError {
    /// The file or folder at fault.
    pub path: String,
    /// 1-based line, when the problem is on a line.
    pub line: Option<usize>,
    /// What is wrong.
    pub msg: String,
}

impl ReplayError {
    fn new(path: &Path, line: Option<usize>, msg: impl Into<String>) -> Self {
        ReplayError {
            path: path.display().to_string(),
            line,
            msg: msg.into(),
        }
    }
}

/// Top-level keys of `meta.toml` that this reader knows; others are reported as warnings
/// (drives written by other tools may carry extra keys) rather than refused.
const META_KEYS: [&str; 7] = [
    "format", "name", "fps", "width", "height", "camera", "vehicle",
];

/// `meta.toml` of a replay drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayMeta {
    /// Must be [`FORMAT`].
    pub format: String,
    /// Name of the drive (the folder's name when absent).
    #[serde(default)]
    pub name: String,
    /// Nominal frame rate.
    pub fps: f64,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Camera model and parameters.
    pub camera: CameraParams,
    /// Which CAN signals carry the vehicle state (when `can.log` is present).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<VehicleMapping>,
}

/// One row of `frames.csv`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameEntry {
    /// Frame number (six-digit file name).
    pub index: u64,
    /// Capture time in ns.
    pub t_ns: i64,
}

/// A marker pose as written in `gt/markers.toml` (marker→frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseToml {
    /// Translation in metres.
    pub translation: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

/// An ArUco marker of `gt/markers.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSpec {
    /// Marker id in its dictionary.
    pub id: i32,
    /// OpenCV predefined dictionary name, e.g. `"DICT_4X4_50"`.
    pub dictionary: String,
    /// Edge of the black square in metres.
    pub side_m: f64,
    /// The frame the pose is in.
    pub frame: Context,
    /// marker→frame pose; origin at the marker centre, x right, y up, z out of the face.
    pub pose: PoseToml,
}

impl MarkerSpec {
    /// The marker→frame pose.
    pub fn pose(&self) -> Option<Pose> {
        pose_from_xyz_qxyzw(self.pose.translation, self.pose.rotation_xyzw)
    }

    /// Corners in marker coordinates, OpenCV order TL, TR, BR, BL.
    pub fn corners_marker(&self) -> [nalgebra::Point3<f64>; 4] {
        let h = self.side_m / 2.0;
        [
            nalgebra::Point3::new(-h, h, 0.0),
            nalgebra::Point3::new(h, h, 0.0),
            nalgebra::Point3::new(h, -h, 0.0),
            nalgebra::Point3::new(-h, -h, 0.0),
        ]
    }
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct MarkersFile {
    #[serde(default)]
    markers: Vec<MarkerSpec>,
}

/// A validated replay drive. Opening checks the folder; images are loaded on demand.
#[derive(Clone, Debug)]
pub struct ReplaySequence {
    /// The folder.
    pub dir: PathBuf,
    /// Its `meta.toml`.
    pub meta: ReplayMeta,
    /// The camera built from `meta`.
    pub camera: Camera,
    /// The rows of `frames.csv`, in order.
    pub frames: Vec<FrameEntry>,
    frame_paths: Vec<PathBuf>,
}

fn read_text(path: &Path) -> Result<String, ReplayError> {
    std::fs::read_to_string(path).map_err(|e| ReplayError::new(path, None, e.to_string()))
}

/// Parses `frames.csv` text: header `frame,t_ns`, integer rows, t_ns strictly increasing.
pub fn parse_frames_csv(text: &str, path: &Path) -> Result<Vec<FrameEntry>, ReplayError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == "frame,t_ns" => {}
        Some((_, h)) => {
            return Err(ReplayError::new(
                path,
                Some(1),
                format!("header must be \"frame,t_ns\", found {h:?}"),
            ))
        }
        None => {
            return Err(ReplayError::new(
                path,
                Some(1),
                "empty file (expected header \"frame,t_ns\")",
            ))
        }
    }
    let mut out: Vec<FrameEntry> = Vec::new();
    for (i, line) in lines {
        let ln = i + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split(',');
        let (Some(a), Some(b), None) = (parts.next(), parts.next(), parts.next()) else {
            return Err(ReplayError::new(
                path,
                Some(ln),
                format!("expected two fields \"frame,t_ns\", found {line:?}"),
            ));
        };
        let index: u64 = a.trim().parse().map_err(|_| {
            ReplayError::new(
                path,
                Some(ln),
                format!("frame {a:?} is not a non-negative integer"),
            )
        })?;
        if index > 999_999 {
            return Err(ReplayError::new(
                path,
                Some(ln),
                format!("frame {index} does not fit six digits"),
            ));
        }
        let t_ns: i64 = b.trim().parse().map_err(|_| {
            ReplayError::new(path, Some(ln), format!("t_ns {b:?} is not an integer"))
        })?;
        if let Some(last) = out.last() {
            if t_ns <= last.t_ns {
                return Err(ReplayError::new(
                    path,
                    Some(ln),
                    format!(
                        "t_ns {t_ns} is not greater than the previous row's {}",
                        last.t_ns
                    ),
                ));
            }
            if index <= last.index {
                return Err(ReplayError::new(
                    path,
                    Some(ln),
                    format!(
                        "frame {index} is not greater than the previous row's {}",
                        last.index
                    ),
                ));
            }
        }
        out.push(FrameEntry { index, t_ns });
    }
    if out.is_empty() {
        return Err(ReplayError::new(path, None, "no frames listed"));
    }
    Ok(out)
}

impl ReplaySequence {
    /// Opens and validates a replay folder.
    pub fn open(dir: &Path) -> Result<ReplaySequence, ReplayError> {
        if !dir.is_dir() {
            return Err(ReplayError::new(
                dir,
                None,
                "not a folder (expected a seer-var-replay/1 drive)",
            ));
        }
        let meta_path = dir.join("meta.toml");
        let meta_text = read_text(&meta_path)?;
        let mut meta: ReplayMeta = toml::from_str(&meta_text).map_err(|e| {
            ReplayError::new(
                &meta_path,
                toml_error_line(&meta_text, &e),
                e.message().to_string(),
            )
        })?;
        if let Ok(table) = meta_text.parse::<toml::Table>() {
            for k in table.keys().filter(|k| !META_KEYS.contains(&k.as_str())) {
                tracing::warn!("{}: unknown key {k:?} ignored", meta_path.display());
            }
        }
        if meta.name.is_empty() {
            meta.name = dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
        }
        if meta.format != FORMAT {
            return Err(ReplayError::new(
                &meta_path,
                None,
                format!("format = {:?}, expected {FORMAT:?}", meta.format),
            ));
        }
        if !(meta.fps.is_finite() && meta.fps > 0.0) {
            return Err(ReplayError::new(
                &meta_path,
                None,
                format!("fps = {} must be > 0", meta.fps),
            ));
        }
        let camera = Camera::new(meta.width, meta.height, meta.camera.clone())
            .map_err(|m| ReplayError::new(&meta_path, None, format!("[camera]: {m}")))?;
        let csv_path = dir.join("frames.csv");
        let frames = parse_frames_csv(&read_text(&csv_path)?, &csv_path)?;
        let frames_dir = dir.join("frames");
        if !frames_dir.is_dir() {
            return Err(ReplayError::new(
                &frames_dir,
                None,
                "missing frames/ folder",
            ));
        }
        let mut frame_paths = Vec::with_capacity(frames.len());
        for (row, f) in frames.iter().enumerate() {
            let png = frames_dir.join(format!("{:06}.png", f.index));
            let jpg = frames_dir.join(format!("{:06}.jpg", f.index));
            let p = if png.is_file() {
                png
            } else if jpg.is_file() {
                jpg
            } else {
                return Err(ReplayError::new(
                    &csv_path,
                    Some(row + 2),
                    format!(
                        "frame {} has no image (looked for {} and .jpg)",
                        f.index,
                        png.display()
                    ),
                ));
            };
            frame_paths.push(p);
        }
        let seq = ReplaySequence {
            dir: dir.to_path_buf(),
            meta,
            camera,
            frames,
            frame_paths,
        };
        // Validate the optional ground truth now, so a bad file fails at start-up.
        for ctx in Context::ALL {
            seq.gt(ctx)?;
        }
        seq.markers()?;
        Ok(seq)
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are no frames (never true for an opened sequence).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Path of the image of the `i`-th row.
    pub fn frame_path(&self, i: usize) -> &Path {
        &self.frame_paths[i]
    }

    /// Loads the `i`-th frame as `CV_8UC3` BGR; the error names the file.
    pub fn load_image(&self, i: usize) -> Result<Mat, ReplayError> {
        let p = self.frame_path(i);
        let img = imread(p, imgcodecs::IMREAD_COLOR)?;
        check_size(p, &img, self.meta.width, self.meta.height)?;
        Ok(img)
    }

    /// Path of the optional depth PNG of the `i`-th row.
    pub fn depth_path(&self, i: usize) -> PathBuf {
        self.dir
            .join("depth")
            .join(format!("{:06}.png", self.frames[i].index))
    }

    /// Loads the optional depth of the `i`-th row (`CV_16UC1`, mm, 0 = unknown).
    pub fn load_depth_mm(&self, i: usize) -> Result<Option<Mat>, ReplayError> {
        let p = self.depth_path(i);
        if !p.is_file() {
            return Ok(None);
        }
        let img = imread(&p, imgcodecs::IMREAD_UNCHANGED)?;
        if img.typ() != core::CV_16UC1 {
            return Err(ReplayError::new(
                &p,
                None,
                format!(
                    "depth must be a 16-bit grey PNG (millimetres), found OpenCV type {}",
                    img.typ()
                ),
            ));
        }
        check_size(&p, &img, self.meta.width, self.meta.height)?;
        Ok(Some(img))
    }

    /// Whether the drive has a depth folder.
    pub fn has_depth(&self) -> bool {
        self.dir.join("depth").is_dir()
    }

    /// Path of the optional ground-truth labels of the `i`-th row.
    pub fn labels_path(&self, i: usize) -> PathBuf {
        self.dir
            .join("gt")
            .join("labels")
            .join(format!("{:06}.png", self.frames[i].index))
    }

    /// Loads the optional labels of the `i`-th row (`CV_8UC1`: 0 exterior, 1 cabin, 2 dynamic).
    pub fn load_labels(&self, i: usize) -> Result<Option<Mat>, ReplayError> {
        let p = self.labels_path(i);
        if !p.is_file() {
            return Ok(None);
        }
        let img = imread(&p, imgcodecs::IMREAD_UNCHANGED)?;
        if img.typ() != core::CV_8UC1 {
            return Err(ReplayError::new(
                &p,
                None,
                format!(
                    "labels must be an 8-bit grey PNG, found OpenCV type {}",
                    img.typ()
                ),
            ));
        }
        check_size(&p, &img, self.meta.width, self.meta.height)?;
        Ok(Some(img))
    }

    /// The optional ground-truth trajectory of a context (`gt/intra.tum`, `gt/extra.tum`).
    pub fn gt(&self, ctx: Context) -> Result<Option<Trajectory>, ReplayError> {
        let p = self.dir.join("gt").join(format!("{}.tum", ctx.name()));
        if !p.is_file() {
            return Ok(None);
        }
        Trajectory::read_tum(&p).map(Some).map_err(|e| ReplayError {
            path: p.display().to_string(),
            line: None,
            msg: e.to_string(),
        })
    }

    /// The optional markers of `gt/markers.toml` (empty when absent).
    pub fn markers(&self) -> Result<Vec<MarkerSpec>, ReplayError> {
        let p = self.dir.join("gt").join("markers.toml");
        if !p.is_file() {
            return Ok(Vec::new());
        }
        let text = read_text(&p)?;
        let f: MarkersFile = toml::from_str(&text).map_err(|e| {
            ReplayError::new(&p, toml_error_line(&text, &e), e.message().to_string())
        })?;
        for m in &f.markers {
            if m.pose().is_none() || m.side_m.is_nan() || m.side_m <= 0.0 {
                return Err(ReplayError::new(
                    &p,
                    None,
                    format!("marker {}: bad pose or side_m", m.id),
                ));
            }
        }
        Ok(f.markers)
    }

    /// `can.log` when present.
    pub fn can_log_path(&self) -> Option<PathBuf> {
        Some(self.dir.join("can.log")).filter(|p| p.is_file())
    }

    /// `vehicle.dbc` when present.
    pub fn dbc_path(&self) -> Option<PathBuf> {
        Some(self.dir.join("vehicle.dbc")).filter(|p| p.is_file())
    }

    /// Row index of the frame with time `t_ns`, if any.
    pub fn row_of_t_ns(&self, t_ns: i64) -> Option<usize> {
        self.frames.binary_search_by_key(&t_ns, |f| f.t_ns).ok()
    }
}

fn imread(p: &Path, flags: i32) -> Result<Mat, ReplayError> {
    let s = p
        .to_str()
        .ok_or_else(|| ReplayError::new(p, None, "path is not UTF-8"))?;
    let img = imgcodecs::imread(s, flags).map_err(|e| ReplayError::new(p, None, e.to_string()))?;
    if img.empty() {
        return Err(ReplayError::new(
            p,
            None,
            "image does not decode (corrupt or truncated)",
        ));
    }
    Ok(img)
}

/// Checks an image's size against `meta.toml`'s; the error names the file.
pub(super) fn check_size(p: &Path, img: &Mat, w: u32, h: u32) -> Result<(), ReplayError> {
    if img.cols() != w as i32 || img.rows() != h as i32 {
        return Err(ReplayError::new(
            p,
            None,
            format!(
                "image is {}x{}, meta.toml says {w}x{h}",
                img.cols(),
                img.rows()
            ),
        ));
    }
    Ok(())
}

/// Writes a replay folder. `meta.toml` is written by [`ReplayWriter::finish`], last.
pub struct ReplayWriter {
    dir: PathBuf,
    meta: ReplayMeta,
    rows: String,
    last_t_ns: Option<i64>,
    last_index: Option<u64>,
    png_params: Vector<i32>,
}

fn io_err(p: &Path, e: impl std::fmt::Display) -> ReplayError {
    ReplayError::new(p, None, e.to_string())
}

impl ReplayWriter {
    /// Creates the folder (and `frames/`); refuses a folder that already holds a drive.
    pub fn create(dir: &Path, meta: ReplayMeta) -> Result<ReplayWriter, ReplayError> {
        if dir.join("meta.toml").exists() {
            return Err(ReplayError::new(
                dir,
                None,
                "already holds a drive (meta.toml exists); choose an empty folder",
            ));
        }
        std::fs::create_dir_all(dir.join("frames")).map_err(|e| io_err(dir, e))?;
        let mut png_params = Vector::new();
        png_params.push(imgcodecs::IMWRITE_PNG_COMPRESSION);
        png_params.push(1);
        Ok(ReplayWriter {
            dir: dir.to_path_buf(),
            meta,
            rows: String::from("frame,t_ns\n"),
            last_t_ns: None,
            last_index: None,
            png_params,
        })
    }

    /// The folder being written.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn write_png(&self, sub: &str, index: u64, img: &Mat) -> Result<(), ReplayError> {
        let d = self.dir.join(sub);
        std::fs::create_dir_all(&d).map_err(|e| io_err(&d, e))?;
        let p = d.join(format!("{index:06}.png"));
        let s = p
            .to_str()
            .ok_or_else(|| ReplayError::new(&p, None, "path is not UTF-8"))?;
        let ok = imgcodecs::imwrite(s, img, &self.png_params).map_err(|e| io_err(&p, e))?;
        if !ok {
            return Err(ReplayError::new(&p, None, "could not write PNG"));
        }
        Ok(())
    }

    /// Writes one frame: BGR image, optional depth (`CV_16UC1` mm) and labels (`CV_8UC1`).
    pub fn write_frame(
        &mut self,
        index: u64,
        t_ns: i64,
        bgr: &Mat,
        depth_mm: Option<&Mat>,
        labels: Option<&Mat>,
    ) -> Result<(), ReplayError> {
        if self.last_t_ns.is_some_and(|t| t_ns <= t) || self.last_index.is_some_and(|i| index <= i)
        {
            return Err(ReplayError::new(
                &self.dir,
                None,
                format!("frame {index} at {t_ns} ns is not after the previous one"),
            ));
        }
        self.write_png("frames", index, bgr)?;
        if let Some(d) = depth_mm {
            self.write_png("depth", index, d)?;
        }
        if let Some(l) = labels {
            self.write_png("gt/labels", index, l)?;
        }
        let _ = writeln!(self.rows, "{index},{t_ns}");
        self.last_t_ns = Some(t_ns);
        self.last_index = Some(index);
        Ok(())
    }

    /// Writes a ground-truth trajectory (`gt/intra.tum` or `gt/extra.tum`).
    pub fn write_gt(&self, ctx: Context, traj: &Trajectory) -> Result<(), ReplayError> {
        let d = self.dir.join("gt");
        std::fs::create_dir_all(&d).map_err(|e| io_err(&d, e))?;
        let p = d.join(format!("{}.tum", ctx.name()));
        traj.write_tum(&p).map_err(|e| io_err(&p, e))
    }

    /// Writes `gt/markers.toml`.
    pub fn write_markers(&self, markers: &[MarkerSpec]) -> Result<(), ReplayError> {
        let d = self.dir.join("gt");
        std::fs::create_dir_all(&d).map_err(|e| io_err(&d, e))?;
        let p = d.join("markers.toml");
        let text = toml::to_string(&MarkersFile {
            markers: markers.to_vec(),
        })
        .map_err(|e| io_err(&p, e))?;
        std::fs::write(&p, text).map_err(|e| io_err(&p, e))
    }

    /// Writes an auxiliary file at the drive's root (`can.log`, `vehicle.dbc`).
    pub fn write_file(&self, name: &str, contents: &str) -> Result<(), ReplayError> {
        let p = self.dir.join(name);
        std::fs::write(&p, contents).map_err(|e| io_err(&p, e))
    }

    /// Writes `frames.csv` and then `meta.toml`, completing the drive.
    pub fn finish(self) -> Result<PathBuf, ReplayError> {
        let csv = self.dir.join("frames.csv");
        std::fs::write(&csv, &self.rows).map_err(|e| io_err(&csv, e))?;
        let p = self.dir.join("meta.toml");
        let text = toml::to_string(&self.meta).map_err(|e| io_err(&p, e))?;
        let tmp = self.dir.join(".meta.toml.tmp");
        std::fs::write(&tmp, text).map_err(|e| io_err(&tmp, e))?;
        std::fs::rename(&tmp, &p).map_err(|e| io_err(&p, e))?;
        Ok(self.dir)
    }
}

/// Converts a pose to the `PoseToml` of `gt/markers.toml`.
pub fn pose_toml(p: &Pose) -> PoseToml {
    let (translation, rotation_xyzw) = pose_to_xyz_qxyzw(p);
    PoseToml {
        translation,
        rotation_xyzw,
    }
}

#[cfg(test)]
#[path = "replay_tests.rs"]
mod tests;
