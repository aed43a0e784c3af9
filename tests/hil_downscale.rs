//! HIL: processing at a smaller size (`[input] max_side`) and preloaded replay
//! (`[input] preload`). A 480² drive processed at 240²: every stage sees the small frames,
//! depth, labels and camera; both branches track and the outputs score against the drive's
//! full-size ground truth. Preloading changes nothing but where the decoding happens: the
//! lock-step outputs are byte-identical.

mod hil_common;
use hil_common::*;
use seer_var::eval::{evaluate, EvalOptions};

#[test]
fn a_drive_processed_at_half_size_tracks_and_preloading_changes_nothing() {
    let (_t, dir) = tmp();
    let drive_dir = dir.join("drive");
    drive(&drive_dir, "urban", 60, 480);
    let cfg = "[input]\nmax_side = 240\n[output]\nsave_labels = true\n";
    let a = run(&drive_dir, &dir.join("a"), cfg);
    assert!(a["stages"].get("downscale").is_some(), "{a}");
    // The saved split is at the processing size.
    let lab = opencv::imgcodecs::imread(
        dir.join("a/labels/000010.png").to_str().unwrap(),
        opencv::imgcodecs::IMREAD_UNCHANGED,
    )
    .unwrap();
    use opencv::prelude::*;
    assert_eq!((lab.cols(), lab.rows()), (240, 240));
    for ctx in ["intra", "extra"] {
        let ok = a["branches"][ctx]["ok"].as_u64().unwrap();
        assert!(
            ok >= 30,
            "{ctx} tracked only {ok} of 60 frames at 240²: {a}"
        );
    }
    let opts = EvalOptions {
        plots: false,
        ..EvalOptions::default()
    };
    let r = evaluate(&drive_dir, &dir.join("a"), &dir.join("a/eval"), &opts).unwrap();
    let num = |p: &str| r.pointer(p).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
    // The split scored against the 480² ground truth, resized to 240².
    assert!(num("/split/iou_cabin") > 0.95, "{:#}", r["split"]);
    assert!(num("/split/iou_exterior") > 0.95, "{:#}", r["split"]);
    // Poses are in the same frames and units as at the native size (a camera left unscaled
    // breaks tracking or bends the path). 240² is a small image for ORB: measured 0.97 /
    // 2.5 % / 0.49° here, against 0.98 / 0.76 % / 0.12° at the native 480². (At 160² the
    // world branch has ~100 matches, and its first reconstructions on this drive moved the
    // camera 60–82° off its axis; the initialisation's heading check waits them out.)
    assert!(num("/extra/coverage") > 0.75, "{:#}", r["extra"]);
    assert!(num("/extra/ate_pct_of_length") < 10.0, "{:#}", r["extra"]);
    assert!(
        num("/extra/rot_rmse_deg_rot_aligned") < 2.0,
        "{:#}",
        r["extra"]
    );
    assert!(
        num("/intra/rot_rmse_deg_rot_aligned") < 2.0,
        "{:#}",
        r["intra"]
    );

    // Preloaded: the same outputs, byte for byte.
    let b = run(
        &drive_dir,
        &dir.join("b"),
        "[input]\nmax_side = 240\npreload = true\n[output]\nsave_labels = true\n",
    );
    assert_eq!(a["branches"], b["branches"]);
    for f in [
        "intra.tum",
        "extra.tum",
        "overlays.jsonl",
        "labels/000030.png",
    ] {
        let x = std::fs::read(dir.join("a").join(f)).unwrap();
        let y = std::fs::read(dir.join("b").join(f)).unwrap();
        assert!(x == y, "{f} differs with preload");
    }
}
