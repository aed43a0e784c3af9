//! Synthetic dual-context driving sequences with full ground truth (`seer-var synth`).
//!
//! A drive is ray cast from an analytic scene ([`scene`]): a textured cabin around the
//! driver's eye that moves with the car, and a textured world outside (road, buildings,
//! poles, parked and moving cars). The driver's head glances around inside the cabin
//! ([`motion`]). Each frame gives I(t), D(t) (z in mm) and labels (0 exterior, 1 cabin,
//! 2 dynamic: steering wheel and moving cars) from the same rays, so they agree exactly; the
//! poses inT_C (`gt/intra.tum`) and extT_C (`gt/extra.tum`) are the ones rendered. Two ArUco
//! markers (DICT_4X4_50, one on the dashboard, one outside near the start), a `candump -l` log
//! with speed and fuel at 50 Hz plus unrelated traffic, and its DBC complete the drive.
//!
//! Reuse map: the drive is written with [`crate::capture::replay::ReplayWriter`] (meta.toml
//! last, so a crashed run leaves no drive that looks complete); cameras are
//! [`crate::geometry::Camera`] (`unproject` per pixel once, `project` in the tests).

pub mod cabin;
pub mod can;
pub mod motion;
pub mod presets;
pub mod raycast;
pub mod rng;
pub mod scene;
pub mod textures;
pub mod world;

#[cfg(test)]
mod tests;

use crate::capture::replay::{pose_toml, MarkerSpec, ReplayMeta, ReplayWriter, FORMAT};
use crate::geometry::{Camera, CameraParams, Pose, Trajectory};
use crate::vehicle::VehicleMapping;
use crate::Context;
use anyhow::Context as _;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use opencv::core::{Mat, Scalar, CV_16UC1, CV_8UC1, CV_8UC3};
use opencv::prelude::*;
use presets::{PresetKind, PresetParams, PRESET_NAMES};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use presets::PresetKind as Preset;

/// `seer-var synth` arguments.
#[derive(Clone, Debug, clap::Args)]
pub struct SynthArgs {
    /// Preset: garage, urban, highway.
    #[arg(long, default_value = "urban")]
    pub preset: String,
    /// Output folder (a new replay drive).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Image size (square), pixels.
    #[arg(long, default_value_t = 480)]
    pub size: u32,
    /// Camera model: pinhole, kannala_brandt, fisheye624.
    #[arg(long, default_value = "pinhole")]
    pub camera: String,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rays per pixel side of each pixel's colour (1 = point sampling, no anti-aliasing).
    #[arg(long, default_value_t = raycast::PIXEL_SUBSAMPLES)]
    pub subsamples: usize,
}

/// Runs `seer-var synth`.
pub fn run_cli(args: &SynthArgs) -> anyhow::Result<()> {
    let mut cfg = SynthConfig::preset(&args.preset)?;
    cfg.frames = args.frames;
    cfg.size = args.size;
    cfg.camera = CameraModel::parse(&args.camera)?;
    cfg.seed = args.seed;
    if args.subsamples == 0 {
        anyhow::bail!("--subsamples 0: expected at least 1 ray per pixel side");
    }
    cfg.subsamples = args.subsamples;
    let s = synthesize(&cfg, &args.out)?;
    println!(
        "synth: wrote {} frames ({}x{}, {}, preset {}) to {}; path {:.1} m; rendering {:.2} ms/frame mean",
        s.frames.len(),
        cfg.size,
        cfg.size,
        cfg.camera.name(),
        cfg.preset.name(),
        s.dir.display(),
        s.path_length_m,
        s.render_ms_mean
    );
    Ok(())
}

/// Frame rate of synthetic drives (Aria's RGB rate).
pub const FPS: f64 = 30.0;
/// Clock at the drive's t = 0, ns (frames.csv, can.log and gt/*.tum share it).
pub const T0_NS: i64 = 1_700_000_000_000_000_000;
/// Horizontal field of view of the pinhole camera: fx = size / 2 gives 90°.
const PINHOLE_F_PER_PX: f64 = 0.5;
/// Focal length of the fisheye models per pixel of image size (≈ 115° across, ≈ 165°
/// over the diagonal).
const FISHEYE_F_PER_PX: f64 = 0.5;
/// Largest image size accepted (the format's frame numbers and memory stay sane).
const MAX_SIZE_PX: u32 = 4096;
/// Most frames in a drive (six-digit frame numbers).
const MAX_FRAMES: usize = 999_999;

/// Camera model of a synthetic drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraModel {
    /// Pinhole, 90° field of view, no distortion.
    Pinhole,
    /// Kannala–Brandt fisheye with mild k1..k4.
    KannalaBrandt,
    /// Aria Fisheye624 with mild radial, tangential and thin-prism terms.
    Fisheye624,
}

impl CameraModel {
    /// Parses `pinhole`, `kannala_brandt` or `fisheye624`.
    pub fn parse(name: &str) -> anyhow::Result<CameraModel> {
        match name {
            "pinhole" => Ok(CameraModel::Pinhole),
            "kannala_brandt" => Ok(CameraModel::KannalaBrandt),
            "fisheye624" => Ok(CameraModel::Fisheye624),
            _ => anyhow::bail!("--camera {name:?}: expected pinhole, kannala_brandt or fisheye624"),
        }
    }

    /// The model's name in meta.toml.
    pub fn name(self) -> &'static str {
        match self {
            CameraModel::Pinhole => "pinhole",
            CameraModel::KannalaBrandt => "kannala_brandt",
            CameraModel::Fisheye624 => "fisheye624",
        }
    }

    /// The camera of a `size × size` drive.
    pub fn camera(self, size: u32) -> Camera {
        let s = size as f64;
        let c = (s - 1.0) / 2.0;
        let params = match self {
            CameraModel::Pinhole => {
                let f = PINHOLE_F_PER_PX * s;
                CameraParams::Pinhole {
                    fx: f,
                    fy: f,
                    cx: c,
                    cy: c,
                    k1: 0.0,
                    k2: 0.0,
                    p1: 0.0,
                    p2: 0.0,
                    k3: 0.0,
                }
            }
            CameraModel::KannalaBrandt => {
                let f = FISHEYE_F_PER_PX * s;
                CameraParams::KannalaBrandt {
                    fx: f,
                    fy: f,
                    cx: c,
                    cy: c,
                    k1: -0.01,
                    k2: 0.002,
                    k3: 0.0,
                    k4: 0.0,
                }
            }
            CameraModel::Fisheye624 => CameraParams::Fisheye624 {
                f: Some(FISHEYE_F_PER_PX * s),
                fx: None,
                fy: None,
                cx: c,
                cy: c,
                k: [0.01, -0.004, 0.0, 0.0, 0.0, 0.0],
                p: [0.0002, -0.0001],
                s: [0.0001, 0.0, -0.0001, 0.0],
            },
        };
        Camera {
            width: size,
            height: size,
            params,
        }
    }
}

/// What to synthesise.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    /// The preset.
    pub preset: PresetKind,
    /// Number of frames (at [`FPS`]).
    pub frames: usize,
    /// Square image size, pixels.
    pub size: u32,
    /// Camera model.
    pub camera: CameraModel,
    /// Seed of every random choice (same seed → same bytes).
    pub seed: u64,
    /// Rays per pixel side of each pixel's colour (`raycast::PIXEL_SUBSAMPLES`; 1 = point
    /// sampling). Depth and labels always come from the pixel's centre ray.
    pub subsamples: usize,
}

impl SynthConfig {
    /// The defaults of a preset (`garage`, `urban`, `highway`): 300 frames, 480², pinhole,
    /// seed 1. `Err` names the unknown preset.
    pub fn preset(name: &str) -> anyhow::Result<SynthConfig> {
        let preset = PresetKind::parse(name).ok_or_else(|| {
            anyhow::anyhow!(
                "--preset {name:?}: expected one of {}",
                PRESET_NAMES.join(", ")
            )
        })?;
        Ok(SynthConfig {
            preset,
            frames: 300,
            size: 480,
            camera: CameraModel::Pinhole,
            seed: 1,
            subsamples: raycast::PIXEL_SUBSAMPLES,
        })
    }
}

/// Ground truth of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTruth {
    /// Frame number.
    pub index: u64,
    /// Capture time, ns on the drive's clock.
    pub t_ns: i64,
    /// True speed at the frame time, m/s.
    pub speed_mps: f64,
    /// True fuel fraction at the frame time.
    pub fuel_frac: f64,
    /// Speed of the latest CAN message at or before the frame time, as decoded (m/s).
    pub can_speed_mps: Option<f64>,
    /// Fuel of the latest CAN message at or before the frame time, as decoded (fraction).
    pub can_fuel_frac: Option<f64>,
    /// inT_C: camera→cabin.
    pub cam_in_cabin: Pose,
    /// extT_C: camera→world.
    pub cam_in_world: Pose,
}

/// What [`synthesize`] wrote, with the ground truth it used.
#[derive(Clone, Debug)]
pub struct SynthSummary {
    /// The drive's folder.
    pub dir: PathBuf,
    /// Its camera.
    pub camera: Camera,
    /// Per-frame ground truth.
    pub frames: Vec<FrameTruth>,
    /// Every speed value on the bus: (t_ns, m/s as decoded at the DBC's resolution).
    pub can_speed: Vec<can::Sample>,
    /// Every fuel value on the bus: (t_ns, fraction as decoded).
    pub can_fuel: Vec<can::Sample>,
    /// The markers of gt/markers.toml.
    pub markers: Vec<MarkerSpec>,
    /// The `[vehicle]` mapping written to meta.toml.
    pub mapping: VehicleMapping,
    /// Distance the car travelled, metres.
    pub path_length_m: f64,
    /// Mean time to ray cast one frame (excluding PNG encoding), ms.
    pub render_ms_mean: f64,
}

/// The ArUco bit pattern of `id` in DICT_4X4_50, border included (6 × 6 cells, 0 black,
/// 1 white), drawn by OpenCV so its detector finds it.
pub fn aruco_bits(id: i32) -> anyhow::Result<(Vec<u8>, usize)> {
    /// OpenCV's PREDEFINED_DICTIONARY_NAME value of DICT_4X4_50.
    const DICT_4X4_50: i32 = 0;
    /// 4 × 4 bits plus a one-cell black border on each side.
    const CELLS: usize = 6;
    let dict = opencv::aruco::get_predefined_dictionary_i32(DICT_4X4_50)?;
    let mut img = Mat::default();
    opencv::aruco::draw_marker(&dict, id, CELLS as i32, &mut img, 1)
        .context("aruco draw_marker")?;
    let bytes = img.data_bytes()?;
    anyhow::ensure!(
        bytes.len() == CELLS * CELLS,
        "aruco marker image has {} bytes, expected {}",
        bytes.len(),
        CELLS * CELLS
    );
    Ok((bytes.iter().map(|&b| u8::from(b > 127)).collect(), CELLS))
}

/// The marker→frame pose of a marker facing −x (x right = −y, y up = +z, z out = −x).
fn marker_pose(center: [f64; 3]) -> Pose {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, -1.0, //
        -1.0, 0.0, 0.0, //
        0.0, 1.0, 0.0,
    ));
    Pose::from_parts(
        Translation3::new(center[0], center[1], center[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// One drive being rendered: the scene, the motion and the renderer of a config. Frames
/// can be rendered in any order ([`Drive::render`]); [`synthesize`] writes them all.
pub struct Drive {
    /// The config.
    pub cfg: SynthConfig,
    /// The camera.
    pub camera: Camera,
    /// The motion ground truth.
    pub motion: motion::Motion,
    world: scene::World,
    cabin: scene::Cabin,
    renderer: raycast::Renderer,
    /// The marker on the dashboard (cabin frame).
    pub cabin_marker: world::MarkerPlacement,
    /// The marker outside (world frame).
    pub world_marker: world::MarkerPlacement,
    /// Distance the car travels over the drive, metres.
    pub length_m: f64,
}

/// Images of one rendered frame, reused from frame to frame.
pub struct FrameImages {
    /// I(t), `CV_8UC3` BGR.
    pub bgr: Mat,
    /// D(t), `CV_16UC1` mm along the optical axis (0 unknown, 65535 far).
    pub depth_mm: Mat,
    /// Labels, `CV_8UC1`: 0 exterior static, 1 cabin static, 2 dynamic.
    pub labels: Mat,
}

impl FrameImages {
    /// Buffers for `size × size` frames.
    pub fn new(size: u32) -> anyhow::Result<FrameImages> {
        let n = size as i32;
        Ok(FrameImages {
            bgr: Mat::new_rows_cols_with_default(n, n, CV_8UC3, Scalar::all(0.0))?,
            depth_mm: Mat::new_rows_cols_with_default(n, n, CV_16UC1, Scalar::all(0.0))?,
            labels: Mat::new_rows_cols_with_default(n, n, CV_8UC1, Scalar::all(0.0))?,
        })
    }
}

impl Drive {
    /// Builds the scene and motion of a config.
    pub fn new(cfg: &SynthConfig) -> anyhow::Result<Drive> {
        anyhow::ensure!(
            cfg.frames >= 1 && cfg.frames <= MAX_FRAMES,
            "frames = {}: expected 1..={MAX_FRAMES}",
            cfg.frames
        );
        anyhow::ensure!(
            cfg.size >= 16 && cfg.size <= MAX_SIZE_PX,
            "size = {}: expected 16..={MAX_SIZE_PX}",
            cfg.size
        );
        let params = PresetParams::of(cfg.preset);
        let camera = cfg.camera.camera(cfg.size);
        let mut rng = rng::SplitMix64::new(cfg.seed);
        let duration_s = cfg.frames as f64 / FPS;
        let mut motion_rng = rng.fork(1);
        let mut world_rng = rng.fork(2);
        let mut cabin_rng = rng.fork(3);
        let motion = motion::Motion::new(&params, duration_s, &mut motion_rng);
        let length_m = motion.distance(duration_s);
        let stop_x = params.stop.map(|s| motion.distance(s[1] * duration_s));
        let (world, world_marker) = world::build_world(
            &params,
            length_m,
            duration_s,
            stop_x,
            aruco_bits(world::WORLD_MARKER_ID)?,
            &mut world_rng,
        );
        let (cabin, cabin_marker) =
            cabin::build_cabin(&mut cabin_rng, aruco_bits(cabin::CABIN_MARKER_ID)?);
        let renderer = raycast::Renderer::with_subsamples(&camera, cfg.subsamples);
        Ok(Drive {
            cfg: cfg.clone(),
            camera,
            motion,
            world,
            cabin,
            renderer,
            cabin_marker,
            world_marker,
            length_m,
        })
    }

    /// Capture time of frame `i`, ns on the drive's clock.
    pub fn t_ns(&self, i: usize) -> i64 {
        T0_NS + (i as f64 * 1e9 / FPS).round() as i64
    }

    /// Renders frame `i` into `out`; returns (inT_C, extT_C) of the frame.
    pub fn render(&mut self, i: usize, out: &mut FrameImages) -> anyhow::Result<(Pose, Pose)> {
        let t = (self.t_ns(i) - T0_NS) as f64 * 1e-9;
        let cam_in_cabin = self.motion.camera_in_cabin(t);
        let cabin_in_world = self.motion.cabin_in_world(t);
        self.world.place_moving(t, self.motion.distance(t));
        self.renderer.render(
            &self.cabin,
            &self.world,
            &cam_in_cabin,
            &cabin_in_world,
            self.motion.steering(t) as f32,
            raycast::FrameOut {
                bgr: out.bgr.data_bytes_mut()?,
                depth_mm: out.depth_mm.data_typed_mut::<u16>()?,
                labels: out.labels.data_bytes_mut()?,
            },
        );
        Ok((cam_in_cabin, cabin_in_world * cam_in_cabin))
    }

    /// The markers of `gt/markers.toml`: the cabin's and the world's.
    pub fn markers(&self) -> Vec<MarkerSpec> {
        let spec = |m: &world::MarkerPlacement, frame: Context| MarkerSpec {
            id: m.id,
            dictionary: "DICT_4X4_50".into(),
            side_m: m.side_m,
            frame,
            pose: pose_toml(&marker_pose(m.center)),
        };
        vec![
            spec(&self.cabin_marker, Context::Intra),
            spec(&self.world_marker, Context::Extra),
        ]
    }
}

/// The `[vehicle]` mapping of synthetic drives.
pub fn vehicle_mapping() -> VehicleMapping {
    VehicleMapping {
        speed: Some(can::SPEED_SIGNAL.into()),
        speed_unit: Some("km/h".into()),
        fuel: Some(can::FUEL_SIGNAL.into()),
        fuel_unit: Some("%".into()),
        tank_l: None,
    }
}

/// Synthesises a drive into `out` (which must not already hold one) and returns the ground
/// truth it used. Deterministic: the same config gives the same bytes.
pub fn synthesize(cfg: &SynthConfig, out: &Path) -> anyhow::Result<SynthSummary> {
    let mut drive = Drive::new(cfg)?;
    let mapping = vehicle_mapping();
    let meta = ReplayMeta {
        format: FORMAT.into(),
        name: format!(
            "synth-{}-{}-seed{}",
            cfg.preset.name(),
            cfg.camera.name(),
            cfg.seed
        ),
        fps: FPS,
        width: cfg.size,
        height: cfg.size,
        camera: drive.camera.params.clone(),
        vehicle: Some(mapping.clone()),
    };
    let mut writer = ReplayWriter::create(out, meta)?;
    let mut images = FrameImages::new(cfg.size)?;
    let t_last_ns = drive.t_ns(cfg.frames - 1);
    let bus = {
        let m = &drive.motion;
        can::write_can_log(T0_NS, T0_NS, t_last_ns, &|t| m.speed(t), &|t| {
            m.fuel_frac(t)
        })
    };
    let mut intra = Trajectory::default();
    let mut extra = Trajectory::default();
    let mut frames = Vec::with_capacity(cfg.frames);
    let mut render_s = 0.0;
    for i in 0..cfg.frames {
        let t_ns = drive.t_ns(i);
        let t = (t_ns - T0_NS) as f64 * 1e-9;
        let started = Instant::now();
        let (cam_in_cabin, cam_in_world) = drive.render(i, &mut images)?;
        render_s += started.elapsed().as_secs_f64();
        writer.write_frame(
            i as u64,
            t_ns,
            &images.bgr,
            Some(&images.depth_mm),
            Some(&images.labels),
        )?;
        let stamp = t_ns as f64 / 1e9;
        intra.push(stamp, cam_in_cabin);
        extra.push(stamp, cam_in_world);
        frames.push(FrameTruth {
            index: i as u64,
            t_ns,
            speed_mps: drive.motion.speed(t),
            fuel_frac: drive.motion.fuel_frac(t),
            can_speed_mps: can::held_value(&bus.speed_mps, t_ns),
            can_fuel_frac: can::held_value(&bus.fuel_frac, t_ns),
            cam_in_cabin,
            cam_in_world,
        });
    }
    writer.write_gt(Context::Intra, &intra)?;
    writer.write_gt(Context::Extra, &extra)?;
    let markers = drive.markers();
    writer.write_markers(&markers)?;
    writer.write_file("can.log", &bus.text)?;
    writer.write_file("vehicle.dbc", can::VEHICLE_DBC)?;
    let dir = writer.finish()?;
    Ok(SynthSummary {
        dir,
        camera: drive.camera.clone(),
        frames,
        can_speed: bus.speed_mps,
        can_fuel: bus.fuel_frac,
        markers,
        mapping,
        path_length_m: drive.length_m,
        render_ms_mean: render_s * 1e3 / cfg.frames as f64,
    })
}
