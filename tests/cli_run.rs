//! `seer-var run` end to end on small drives, and its bad-input behaviour (one clear error,
//! non-zero exit, no complete-looking output).

use opencv::core::{Mat, Scalar, CV_8UC3};
use seer_var::capture::replay::{ReplayMeta, ReplayWriter, FORMAT};
use seer_var::geometry::Camera;
use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_seer-var"))
}

fn tiny_drive(dir: &Path, n: usize) {
    let meta = ReplayMeta {
        format: FORMAT.into(),
        name: "tiny".into(),
        fps: 30.0,
        width: 64,
        height: 48,
        camera: Camera::pinhole(64, 48, 40.0, 40.0, 32.0, 24.0).params,
        vehicle: None,
    };
    let mut w = ReplayWriter::create(dir, meta).unwrap();
    for i in 0..n {
        let img =
            Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all((i * 20) as f64)).unwrap();
        w.write_frame(
            i as u64,
            1_000_000_000 + i as i64 * 33_333_333,
            &img,
            None,
            None,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn run_writes_stats_and_one_overlay_line_per_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    tiny_drive(&drive, 5);
    let out = tmp.path().join("run");
    let o = bin()
        .args(["run", "--input"])
        .arg(&drive)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stats.json")).unwrap()).unwrap();
    assert_eq!(stats["frames_in"], 5);
    assert_eq!(stats["frames_out"], 5);
    assert_eq!(stats["frames_dropped"], 0);
    for key in [
        "fps",
        "wall_s",
        "peak_rss_mb",
        "latency_ms",
        "stages",
        "branches",
        "degrade",
        "split_source",
    ] {
        assert!(stats.get(key).is_some(), "stats.json lacks {key}");
    }
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("overlays.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    assert_eq!(lines[2]["frame"], 2);
    assert_eq!(lines[2]["t_ns"], 1_066_666_666i64);
}

#[test]
fn bad_config_fails_with_the_key_named() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    tiny_drive(&drive, 2);
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "[runtime]\nqueue_capasity = 3\n").unwrap();
    let out = tmp.path().join("run");
    let o = bin()
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--input")
        .arg(&drive)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("queue_capasity") && err.contains("bad.toml:2"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.join("stats.json").exists());
}

#[test]
fn broken_drive_and_unwritable_output_fail_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    tiny_drive(&drive, 2);
    std::fs::write(drive.join("frames.csv"), "frame,t_ns\n0,5\n1,5\n").unwrap();
    let o = bin()
        .args(["run", "--input"])
        .arg(&drive)
        .arg("--out")
        .arg(tmp.path().join("r"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("frames.csv:3"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    let drive2 = tmp.path().join("drive2");
    tiny_drive(&drive2, 2);
    let blocker = tmp.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let o = bin()
        .args(["run", "--input"])
        .arg(&drive2)
        .arg("--out")
        .arg(blocker.join("sub"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("output folder"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

fn read_stats(p: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

fn wait_for<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    // Generous: the machine may be loaded; this bounds a hang, it is not a timing assertion.
    for _ in 0..1200 {
        if let Some(v) = f() {
            return v;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    panic!("gave up waiting for {what}");
}

#[test]
fn sigusr1_writes_a_stats_snapshot_and_the_run_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    tiny_drive(&drive, 10);
    let out = tmp.path().join("run");
    // 10 frames × 100 loops at the recorded 30 FPS: ~33 s if left alone; stopped by SIGINT.
    let mut child = bin()
        .args(["run", "--mode", "realtime", "--loop", "100", "--input"])
        .arg(&drive)
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id().to_string();
    // overlays.jsonl is created after the signal handlers are installed.
    wait_for("overlays.jsonl", || {
        out.join("overlays.jsonl").exists().then_some(())
    });
    let kill = |sig: &str| {
        assert!(Command::new("kill")
            .args([sig, &pid])
            .status()
            .unwrap()
            .success());
    };
    kill("-USR1");
    let snap = wait_for("the snapshot", || read_stats(&out.join("stats.json")));
    assert_eq!(snap["complete"], false, "{snap}");
    assert!(snap["stages"].as_object().is_some_and(|s| !s.is_empty()));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run stopped on SIGUSR1"
    );
    kill("-INT");
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let fin = read_stats(&out.join("stats.json")).unwrap();
    assert_eq!(fin["complete"], true);
    assert_eq!(fin["counters"]["stats_snapshots"], 1);
    assert_eq!(fin["counters"]["stopped_by_signal"], 1);
    assert!(fin["frames_in"].as_u64().unwrap() >= snap["frames_in"].as_u64().unwrap());
    assert!(
        fin["frames_in"].as_u64().unwrap() < 1000,
        "SIGINT did not stop the run"
    );
}

#[test]
fn loop_replays_the_drive_with_increasing_times() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = tmp.path().join("drive");
    tiny_drive(&drive, 5);
    let out = tmp.path().join("run");
    let o = bin()
        .args(["run", "--loop", "3", "--input"])
        .arg(&drive)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stats = read_stats(&out.join("stats.json")).unwrap();
    assert_eq!(stats["frames_in"], 15);
    assert_eq!(stats["frames_out"], 15);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("overlays.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 15);
    let key = |l: &serde_json::Value| (l["frame"].as_u64().unwrap(), l["t_ns"].as_i64().unwrap());
    assert!(lines
        .windows(2)
        .all(|w| key(&w[1]) > key(&w[0]) && w[1]["t_ns"].as_i64() > w[0]["t_ns"].as_i64()));
    // Loop 1 starts one frame period after loop 0's last frame.
    assert_eq!(key(&lines[5]), (5, 1_000_000_000 + 5 * 33_333_333));
    assert_eq!(
        stats["rss_mb_by_frame"]["15"].as_f64().map(|v| v > 0.0),
        Some(true)
    );
    // Preloaded, the drive is decoded once and looped from memory: the same run.
    let pre = tmp.path().join("run-preloaded");
    let o = bin()
        .args(["run", "--loop", "3", "--preload", "--input"])
        .arg(&drive)
        .arg("--out")
        .arg(&pre)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        read_stats(&pre.join("stats.json")).unwrap()["frames_in"],
        15
    );
    assert_eq!(
        std::fs::read(pre.join("overlays.jsonl")).unwrap(),
        std::fs::read(out.join("overlays.jsonl")).unwrap()
    );
}
