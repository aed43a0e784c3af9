//! [`evaluate`]: reads a drive and a run, computes every metric, writes `report.json`,
//! `report.md` and the plots. Missing or malformed inputs become `null` + `"<key>_why"`.

use super::markers::{self, MarkerDetector, MarkerErrors, MarkerObs, REFERENCE_WIDTH_PX};
use super::report::{branch_json, put, put_missing};
use super::sections;
use super::traj_metrics::{
    self, branch_metrics, BranchMetrics, RpeDelta, RPE_WINDOW_S, T_MAX_DIFF_S,
};
use crate::capture::replay::ReplaySequence;
use crate::geometry::Trajectory;
use crate::Context;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Tag of `report.json`.
pub const REPORT_FORMAT: &str = "seer-var-eval/1";
/// Most frames scored for NIQE / LPIPS (evenly spread over the frames with overlays).
pub const PERCEPTUAL_MAX_FRAMES: usize = 200;

/// Options of [`evaluate`].
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Largest stamp difference (s) for associating poses and frames (evo's `--t_max_diff`).
    pub t_max_diff_s: f64,
    /// Pairing of the relative pose error (default: 1 s windows).
    pub rpe_delta: RpeDelta,
    /// Central zone (fractions `[x0, y0, x1, y1]`); `None`: the run's, else the default.
    pub central_zone: Option<[f64; 4]>,
    /// Models folder with `lpips.onnx`.
    pub models: Option<PathBuf>,
    /// ONNX Runtime library for LPIPS.
    pub ort_dylib: Option<PathBuf>,
    /// Frames with overlays drawn (default `RUN/rendered`).
    pub rendered: Option<PathBuf>,
    /// Write the PNG plots.
    pub plots: bool,
    /// Show progress bars (they draw only on a terminal).
    pub progress: bool,
    /// Scale the run's relative translations by its Sim(3) scale in the marker error (a
    /// monocular run has no metric scale); `false` uses them as they are.
    pub marker_scale_from_sim3: bool,
    /// Most frames scored for perceptual metrics.
    pub perceptual_max_frames: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            t_max_diff_s: T_MAX_DIFF_S,
            rpe_delta: RpeDelta::Seconds(RPE_WINDOW_S),
            central_zone: None,
            models: None,
            ort_dylib: None,
            rendered: None,
            plots: true,
            progress: false,
            marker_scale_from_sim3: true,
            perceptual_max_frames: PERCEPTUAL_MAX_FRAMES,
        }
    }
}

pub(super) fn bar(opts: &EvalOptions, len: usize, what: &str) -> ProgressBar {
    if !opts.progress {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len as u64);
    if let Ok(s) = ProgressStyle::with_template("{msg:12} [{bar:40}] {pos}/{len} {eta}") {
        b.set_style(s.progress_chars("=> "));
    }
    b.set_message(what.to_string());
    b
}

fn read_run_traj(run: &Path, ctx: Context) -> Result<Trajectory, String> {
    read_run_traj_named(run, ctx, &format!("{}.tum", ctx.name()))
}

fn read_run_traj_named(run: &Path, ctx: Context, name: &str) -> Result<Trajectory, String> {
    let p = run.join(name);
    if !p.is_file() {
        return Err(format!(
            "{}: missing (the run wrote no {} poses)",
            p.display(),
            ctx.name()
        ));
    }
    Trajectory::read_tum(&p).map_err(|e| e.to_string())
}

fn read_json(p: &Path) -> Result<Value, String> {
    let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
}

/// Evaluates `run` against the drive `seq`, writes `out/report.json`, `out/report.md` and the
/// plots, and returns the report. `Err` only when `out` cannot be written; a drive or run
/// that is missing or malformed is reported inside (`"seq_why"`, `"<key>_why"`).
pub fn evaluate(seq: &Path, run: &Path, out: &Path, opts: &EvalOptions) -> anyhow::Result<Value> {
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    let mut rep = Map::new();
    rep.insert("format".into(), json!(REPORT_FORMAT));
    rep.insert("seq".into(), json!(seq.display().to_string()));
    rep.insert("run".into(), json!(run.display().to_string()));
    rep.insert(
        "definitions".into(),
        json!({
            "ate_sim3_rmse_m": "evo_ape tum GT EST --align --correct_scale --t_max_diff T",
            "ate_se3_rmse_m": "evo_ape tum GT EST --align",
            "rot_rmse_deg": "evo_ape tum GT EST --align --correct_scale -r angle_deg",
            "rpe_1s": "evo_rpe --align --correct_scale, consecutive pairs >= 1 s apart by time (<= 1.5 s)",
            "rpe_1f_rot_rmse_deg": "evo_rpe --align --correct_scale --delta 1 --delta_unit f -r angle_deg",
            "t_max_diff_s": opts.t_max_diff_s,
            "marker_error": "supplementary Sec. 3; t_0 = first frame with detection and pose; corners of later frames",
        }),
    );
    let stats = read_json(&run.join("stats.json"));
    let sq = match ReplaySequence::open(seq) {
        Ok(s) => s,
        Err(e) => {
            let why = format!("drive unreadable: {e}");
            rep.insert("seq_why".into(), json!(why));
            for ctx in Context::ALL {
                rep.insert(
                    ctx.name().into(),
                    branch_json(&BranchMetrics::missing(&why)),
                );
            }
            rep.insert("markers".into(), json!([]));
            rep.insert("markers_why".into(), json!(why));
            for k in ["split", "overlays", "perceptual"] {
                put_missing(&mut rep, k, &why);
            }
            insert_stats(&mut rep, stats);
            return write_report(out, Value::Object(rep));
        }
    };
    let frame_t: Vec<f64> = sq.frames.iter().map(|f| f.t_ns as f64 * 1e-9).collect();
    let mut trajs: BTreeMap<Context, Result<Trajectory, String>> = BTreeMap::new();
    let mut gts: BTreeMap<Context, Result<Trajectory, String>> = BTreeMap::new();
    let mut branches: BTreeMap<Context, BranchMetrics> = BTreeMap::new();
    for ctx in Context::ALL {
        let est = read_run_traj(run, ctx);
        let gt = match sq.gt(ctx) {
            Ok(Some(g)) => Ok(g),
            Ok(None) => Err(format!(
                "{}/gt/{}.tum: missing (the drive has no {} ground truth)",
                seq.display(),
                ctx.name(),
                ctx.name()
            )),
            Err(e) => Err(e.to_string()),
        };
        let m = branch_metrics(
            &frame_t,
            gt.as_ref().map_err(Clone::clone),
            est.as_ref().map_err(Clone::clone),
            opts.t_max_diff_s,
            opts.rpe_delta,
        );
        rep.insert(ctx.name().into(), branch_json(&m));
        branches.insert(ctx, m);
        trajs.insert(ctx, est);
        gts.insert(ctx, gt);
    }

    let detections = detect_markers(&sq, opts);
    let marker_errs = markers_section(&sq, &detections, &trajs, &gts, &branches, opts, &mut rep);
    online_section(&sq, run, &frame_t, &gts, &detections, opts, &mut rep);
    sections::split_section(&sq, run, opts, &mut rep);
    let audit = sections::overlays_section(
        &sq,
        run,
        gts.get(&Context::Intra).and_then(|g| g.as_ref().ok()),
        stats.as_ref().ok(),
        opts,
        &mut rep,
    );
    sections::perceptual_section(&sq, run, audit.as_ref(), opts, &mut rep);
    if opts.plots {
        sections::plots_section(out, &branches, &marker_errs, stats.as_ref().ok(), &mut rep);
    }
    insert_stats(&mut rep, stats);
    write_report(out, Value::Object(rep))
}

/// Report key of the marker metric's floor: the mean error at 1408 px with ground-truth poses.
const FLOOR_KEY: &str = "reproj_mean_px_1408_gt_poses";

/// The ground-truth poses at the stamps of `stamps` that have one within `max_diff` (the
/// frames a branch has a pose for), for the marker metric's floor.
fn gt_at_stamps(gt: &Trajectory, stamps: &[f64], max_diff: f64) -> Trajectory {
    let mut out = Trajectory::default();
    for (i, k) in traj_metrics::matching_time_indices(stamps, &gt.stamps, max_diff) {
        out.stamps.push(stamps[i]);
        out.poses.push(gt.poses[k]);
    }
    out
}

/// `online`: the same trajectory metrics and marker errors for the poses each branch had at
/// each frame's time (`{intra,extra}.online.tum`, what the renderer anchored overlays with),
/// beside the top-level ones for the trajectory on the final map (`{intra,extra}.tum`).
/// Absent when the run wrote no online trajectories (runs before they existed).
fn online_section(
    sq: &ReplaySequence,
    run: &Path,
    frame_t: &[f64],
    gts: &BTreeMap<Context, Result<Trajectory, String>>,
    det: &Result<MarkerDetections, String>,
    opts: &EvalOptions,
    rep: &mut Map<String, Value>,
) {
    if !Context::ALL
        .iter()
        .any(|c| run.join(format!("{}.online.tum", c.name())).is_file())
    {
        return;
    }
    let mut o = Map::new();
    let mut trajs = BTreeMap::new();
    let mut branches = BTreeMap::new();
    for ctx in Context::ALL {
        let est = read_run_traj_named(run, ctx, &format!("{}.online.tum", ctx.name()));
        let gt = match gts.get(&ctx) {
            Some(Ok(g)) => Ok(g),
            Some(Err(e)) => Err(e.clone()),
            None => Err("internal: no ground truth entry".to_string()),
        };
        let m = branch_metrics(
            frame_t,
            gt,
            est.as_ref().map_err(Clone::clone),
            opts.t_max_diff_s,
            opts.rpe_delta,
        );
        o.insert(ctx.name().into(), branch_json(&m));
        branches.insert(ctx, m);
        trajs.insert(ctx, est);
    }
    let mut scratch = Map::new();
    markers_section(sq, det, &trajs, gts, &branches, opts, &mut scratch);
    for k in ["markers_by_branch", "markers_why"] {
        if let Some(v) = scratch.remove(k) {
            o.insert(k.into(), v);
        }
    }
    rep.insert("online".into(), Value::Object(o));
}

fn insert_stats(rep: &mut Map<String, Value>, stats: Result<Value, String>) {
    match stats {
        Ok(v) => {
            rep.insert("stats".into(), v);
        }
        Err(why) => put_missing(rep, "stats", &why),
    }
}

fn write_report(out: &Path, report: Value) -> anyhow::Result<Value> {
    let p = out.join("report.json");
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(&p, text + "\n").map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    let p = out.join("report.md");
    std::fs::write(&p, super::report::markdown(&report))
        .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    Ok(report)
}

/// The ArUco detections of a drive's listed markers, made once and scored against each
/// trajectory set (the final-map one and the online one).
struct MarkerDetections {
    specs: Vec<crate::capture::replay::MarkerSpec>,
    /// Per dictionary: why its detector could not be made, if so.
    detector_errors: BTreeMap<String, String>,
    /// The detections seen whole ([`markers::quiet_zone_clear`]), the ones scored.
    obs: BTreeMap<(String, i32), Vec<MarkerObs>>,
    /// Frames where a marker was detected but partly hidden (not scored).
    partly_hidden: BTreeMap<(String, i32), usize>,
    unreadable: Vec<String>,
}

/// Detects every listed marker in every frame; `Err` says why no marker can be scored.
fn detect_markers(sq: &ReplaySequence, opts: &EvalOptions) -> Result<MarkerDetections, String> {
    // Validated when the drive was opened, so this only fails if the file changed since.
    let specs = sq.markers().map_err(|e| e.to_string())?;
    if specs.is_empty() {
        return Err(format!(
            "{}/gt/markers.toml: missing or lists no markers",
            sq.dir.display()
        ));
    }
    let mut detectors: BTreeMap<String, Result<MarkerDetector, String>> = BTreeMap::new();
    for s in &specs {
        detectors
            .entry(s.dictionary.clone())
            .or_insert_with(|| MarkerDetector::new(&s.dictionary).map_err(|e| e.to_string()));
    }
    let mut obs: BTreeMap<(String, i32), Vec<MarkerObs>> = BTreeMap::new();
    let mut partly_hidden = BTreeMap::new();
    let mut unreadable = Vec::new();
    let mut found = Vec::new();
    let pb = bar(opts, sq.len(), "markers");
    for row in 0..sq.len() {
        pb.inc(1);
        let img = match sq.load_image(row) {
            Ok(i) => i,
            Err(e) => {
                unreadable.push(e.to_string());
                continue;
            }
        };
        for (dict, det) in detectors.iter_mut() {
            let Ok(det) = det else { continue };
            if let Err(e) = det.detect(&img, Some(&sq.camera), &mut found) {
                unreadable.push(format!("frame {}: ArUco: {e}", sq.frames[row].index));
                continue;
            }
            for d in &found {
                if !d.quiet_zone_clear {
                    *partly_hidden.entry((dict.clone(), d.id)).or_default() += 1;
                    continue;
                }
                obs.entry((dict.clone(), d.id))
                    .or_default()
                    .push(MarkerObs {
                        row,
                        t_s: sq.frames[row].t_ns as f64 * 1e-9,
                        corners: d.corners,
                    });
            }
        }
    }
    pb.finish_and_clear();
    let detector_errors = detectors
        .into_iter()
        .filter_map(|(k, d)| d.err().map(|e| (k, e)))
        .collect();
    Ok(MarkerDetections {
        specs,
        detector_errors,
        obs,
        partly_hidden,
        unreadable,
    })
}

/// Marker reprojection errors of the trajectories `trajs` (`markers`, `markers_by_branch`
/// in `rep`); returns the corner errors per branch (for the box plot). Beside each figure,
/// `*_gt_poses`: the same metric with the ground-truth poses at the frames the branch has a
/// pose for (same t_0, same frames, scale 1) — the floor the detector and the marker PnP
/// leave, below which no trajectory can score.
fn markers_section(
    sq: &ReplaySequence,
    det: &Result<MarkerDetections, String>,
    trajs: &BTreeMap<Context, Result<Trajectory, String>>,
    gts: &BTreeMap<Context, Result<Trajectory, String>>,
    branches: &BTreeMap<Context, BranchMetrics>,
    opts: &EvalOptions,
    rep: &mut Map<String, Value>,
) -> BTreeMap<Context, Vec<f64>> {
    let mut per_branch: BTreeMap<Context, Vec<f64>> = BTreeMap::new();
    let mut floor_per_branch: BTreeMap<Context, Vec<f64>> = BTreeMap::new();
    let det = match det {
        Ok(d) => d,
        Err(why) => {
            rep.insert("markers".into(), json!([]));
            rep.insert("markers_why".into(), json!(why));
            return per_branch;
        }
    };
    let (specs, obs, unreadable) = (&det.specs, &det.obs, &det.unreadable);
    let width = sq.meta.width as f64;
    // The ground-truth poses at each branch's stamps, once per branch (for the floor).
    let gt_at_branch: BTreeMap<Context, Trajectory> = trajs
        .iter()
        .filter_map(|(ctx, t)| match (t, gts.get(ctx)) {
            (Ok(t), Some(Ok(g))) => Some((*ctx, gt_at_stamps(g, &t.stamps, opts.t_max_diff_s))),
            _ => None,
        })
        .collect();
    let mut list = Vec::new();
    for s in specs {
        let mut o = Map::new();
        o.insert("id".into(), json!(s.id));
        o.insert("frame".into(), json!(s.frame.name()));
        o.insert("dictionary".into(), json!(s.dictionary));
        let seen = obs
            .get(&(s.dictionary.clone(), s.id))
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        o.insert("frames_seen".into(), json!(seen.len()));
        let hidden = det.partly_hidden.get(&(s.dictionary.clone(), s.id));
        o.insert("frames_partly_hidden".into(), json!(hidden.unwrap_or(&0)));
        let scale = match branches.get(&s.frame).map(|b| &b.sim3_scale) {
            Some(Ok(sc)) if opts.marker_scale_from_sim3 => *sc,
            _ => 1.0,
        };
        let res: Result<MarkerErrors, String> =
            match (det.detector_errors.get(&s.dictionary), trajs.get(&s.frame)) {
                (Some(e), _) => Err(e.clone()),
                (_, Some(Err(e))) => Err(e.clone()),
                (_, Some(Ok(t))) => {
                    markers::reprojection_errors(&sq.camera, s, seen, t, scale, opts.t_max_diff_s)
                }
                _ => Err("internal: no branch".into()),
            };
        o.insert("translation_scale".into(), json!(scale));
        let floor = match gt_at_branch.get(&s.frame) {
            Some(g) if res.is_ok() => {
                markers::reprojection_errors(&sq.camera, s, seen, g, 1.0, opts.t_max_diff_s)
                    .ok()
                    .and_then(|e| {
                        floor_per_branch
                            .entry(s.frame)
                            .or_default()
                            .extend_from_slice(&e.errors_px);
                        markers::mean_std(&e.errors_px)
                    })
            }
            _ => None,
        };
        let floor = floor
            .map(|(m, _)| m * REFERENCE_WIDTH_PX / width)
            .ok_or_else(|| {
                "no ground-truth floor: the branch scored no frame or the drive has no ground truth"
                    .to_string()
            });
        put(&mut o, FLOOR_KEY, &floor);
        match res {
            Ok(e) => {
                let (m, sd) = markers::mean_std(&e.errors_px).unwrap_or((f64::NAN, f64::NAN));
                o.insert("frames_scored".into(), json!(e.frames_scored));
                o.insert(
                    "reference_frame".into(),
                    json!(sq.frames[e.reference_row].index),
                );
                put(&mut o, "reproj_mean_px", &Ok(m));
                put(&mut o, "reproj_std_px", &Ok(sd));
                put(
                    &mut o,
                    "reproj_mean_px_1408",
                    &Ok(m * REFERENCE_WIDTH_PX / width),
                );
                put(
                    &mut o,
                    "reproj_std_px_1408",
                    &Ok(sd * REFERENCE_WIDTH_PX / width),
                );
                per_branch
                    .entry(s.frame)
                    .or_default()
                    .extend_from_slice(&e.errors_px);
            }
            Err(why) => {
                o.insert("frames_scored".into(), json!(0));
                for k in [
                    "reproj_mean_px",
                    "reproj_std_px",
                    "reproj_mean_px_1408",
                    "reproj_std_px_1408",
                ] {
                    put_missing(&mut o, k, &why);
                }
            }
        }
        list.push(Value::Object(o));
    }
    rep.insert("markers".into(), Value::Array(list));
    let mut summary = Map::new();
    for ctx in Context::ALL {
        let mut o = Map::new();
        match per_branch.get(&ctx).and_then(|v| markers::mean_std(v)) {
            Some((m, sd)) => {
                put(&mut o, "reproj_mean_px", &Ok(m));
                put(&mut o, "reproj_std_px", &Ok(sd));
                put(
                    &mut o,
                    "reproj_mean_px_1408",
                    &Ok(m * REFERENCE_WIDTH_PX / width),
                );
                put(
                    &mut o,
                    "reproj_std_px_1408",
                    &Ok(sd * REFERENCE_WIDTH_PX / width),
                );
                o.insert("corners".into(), json!(per_branch[&ctx].len()));
                let floor = floor_per_branch
                    .get(&ctx)
                    .and_then(|v| markers::mean_std(v))
                    .map(|(m, _)| m * REFERENCE_WIDTH_PX / width)
                    .ok_or_else(|| format!("no {} ground truth to score", ctx.name()));
                put(&mut o, FLOOR_KEY, &floor);
            }
            None => {
                let why = format!("no {} marker was scored", ctx.name());
                for k in [
                    "reproj_mean_px",
                    "reproj_std_px",
                    "reproj_mean_px_1408",
                    "reproj_std_px_1408",
                    FLOOR_KEY,
                ] {
                    put_missing(&mut o, k, &why);
                }
            }
        }
        summary.insert(ctx.name().into(), Value::Object(o));
    }
    rep.insert("markers_by_branch".into(), Value::Object(summary));
    if !unreadable.is_empty() {
        rep.insert("markers_frames_unreadable".into(), json!(unreadable.len()));
        rep.insert("markers_first_problem".into(), json!(unreadable[0]));
    }
    per_branch
}
