//! HIL: the whole-frame measurement mode (`[slam] whole_frame = true`, issue 5's plain
//! monocular baseline): no split, the extra branch tracks the unsplit frame and writes
//! extra.tum; the intra branch is off.

mod hil_common;
use hil_common::*;

#[test]
fn whole_frame_mode_tracks_the_unsplit_frame() {
    let (_t, dir) = tmp();
    drive(&dir.join("drive"), "urban", 60, 160);
    let stats = run(
        &dir.join("drive"),
        &dir.join("run"),
        "[slam]\nwhole_frame = true\n",
    );
    assert_eq!(stats["counters"]["whole_frame_mode"], 1, "{stats}");
    assert!(
        stats["split_source"].as_object().unwrap().is_empty(),
        "no split is made: {stats}"
    );
    assert!(stats["stages"].get("perception").is_none());
    assert!(stats["stages"].get("slam_intra").is_none());
    let extra = std::fs::read_to_string(dir.join("run/extra.tum")).unwrap();
    let poses = extra.lines().filter(|l| !l.starts_with('#')).count();
    assert!(poses > 30, "extra branch tracked {poses} of 60 frames");
    let intra = std::fs::read_to_string(dir.join("run/intra.tum")).unwrap();
    assert_eq!(intra.lines().filter(|l| !l.starts_with('#')).count(), 0);
    assert_eq!(stats["branches"]["intra"]["ok"], 0);
}
