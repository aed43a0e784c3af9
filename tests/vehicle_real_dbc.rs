//! Vehicle state X(t) end to end through the public API: a synthetic drive replayed in
//! lock-step against the ground truth the synthesiser used, and the real Genesis log decoded
//! with the real Hyundai DBC.

use seer_var::capture::replay::ReplaySequence;
use seer_var::vehicle::source::SourceSpec;
use seer_var::vehicle::{VehicleConfig, VehicleFeed, VehicleMapping};
use std::path::PathBuf;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/can/");

/// X(t) at a frame equals what the synthesiser wrote to the bus for it (`at`: which loop).
fn assert_ground_truth(
    s: &seer_var::vehicle::VehicleState,
    f: &seer_var::synth::FrameTruth,
    at: &str,
) {
    for (what, got, want) in [
        ("speed", s.speed_mps, f.can_speed_mps),
        ("fuel", s.fuel_frac, f.can_fuel_frac),
    ] {
        match (got, want) {
            (Some(a), Some(b)) => {
                assert!(
                    (a - b).abs() < 1e-9,
                    "{at}frame {}: {what} {a} vs {b}",
                    f.index
                )
            }
            (a, b) => assert_eq!(a.is_some(), b.is_some(), "{at}frame {}: {what}", f.index),
        }
    }
}

/// A 24-frame 64² synthetic drive of `preset` in `dir`, opened, with the feed of its own
/// CAN set-up.
fn synthetic_drive(
    preset: &str,
    dir: &std::path::Path,
) -> (seer_var::synth::SynthSummary, ReplaySequence, VehicleFeed) {
    let out = dir.join("drive");
    let mut cfg = seer_var::synth::SynthConfig::preset(preset).expect("preset");
    cfg.frames = 24;
    cfg.size = 64;
    let summary = match seer_var::synth::synthesize(&cfg, &out) {
        Ok(s) => s,
        Err(e) => panic!("synthesize: {e:#}"),
    };
    let seq = ReplaySequence::open(&out).expect("the synthetic drive opens");
    let feed =
        VehicleFeed::from_replay(&seq, &VehicleConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    (summary, seq, feed)
}

/// A looped drive loops its CAN log in step: at every frame of every loop, X(t) is what it
/// was at that frame in the drive (the runtime's `--loop N`).
#[test]
fn a_looped_drive_replays_its_can_log_in_step() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (summary, seq, mut feed) = synthetic_drive("highway", dir.path());
    let shift = seer_var::capture::replay_source::LoopShift::of(&seq);
    assert!(feed.loop_replay(3, seq.frames[0].t_ns, shift.dt_ns));
    for l in 0..3 {
        for f in &summary.frames {
            let (_, t) = shift.apply(l, f.index, f.t_ns);
            let s = feed.advance_to(t).expect("replay");
            assert_ground_truth(&s, f, &format!("loop {l}, "));
        }
    }
    let st = feed.stats();
    assert!(
        st.source.loop_skipped > 0,
        "the log's tail is left out of loops 0 and 1"
    );
}

/// Replaying a synthetic drive's can.log gives, at every frame time, the speed and fuel of
/// the latest CAN message the synthesiser wrote (its ground truth at the DBC's resolution),
/// and speed within one resolution step (0.01 km/h) of the true speed at that message.
#[test]
fn synthetic_drive_replays_to_its_ground_truth() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (summary, _seq, mut feed) = synthetic_drive("urban", dir.path());
    assert!(
        feed.source_name().ends_with("can.log"),
        "{}",
        feed.source_name()
    );
    let reader = feed.reader();
    for f in &summary.frames {
        let s = feed.advance_to(f.t_ns).expect("replay");
        assert_eq!(reader.state_at(f.t_ns), s);
        assert_ground_truth(&s, f, "");
    }
    let st = feed.stats();
    assert!(
        st.frames > 0 && st.unknown_ids > 0,
        "the synthetic bus has unknown ids: {st:?}"
    );
    assert_eq!((st.short_frames, st.source.malformed_lines), (0, 0));
}

/// The real Hyundai DBC on the real Genesis log: EMS11.VS peaks at 64 km/h at
/// 1598827829.424686 s (cantools 45.1.0 gives the same; see the dbc unit tests).
#[test]
fn real_genesis_log_with_real_dbc() {
    let m = VehicleMapping {
        speed: Some("EMS11.VS".into()),
        ..VehicleMapping::default()
    };
    let spec = SourceSpec::Candump(PathBuf::from(format!("{DATA}genesis_mphloggenesis.log")));
    let dbc = PathBuf::from(format!("{DATA}hyundai_2015_ccan.dbc"));
    let mut feed = VehicleFeed::from_parts(&spec, &dbc, &m, &VehicleConfig::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let s = feed.advance_to(1_598_827_829_424_686_000).expect("replay");
    assert!((s.speed_mps.expect("fresh") - 64.0 / 3.6).abs() < 1e-9);
    assert_eq!(s.fuel_frac, None, "fuel not mapped");
}

/// A config signal the real DBC lacks fails at start-up naming the file, line and signal.
#[test]
fn missing_signal_in_real_dbc_fails_at_start_up() {
    let m = VehicleMapping {
        speed: Some("EMS11.SPEED".into()),
        ..VehicleMapping::default()
    };
    let spec = SourceSpec::Candump(PathBuf::from(format!("{DATA}genesis_mphloggenesis.log")));
    let dbc = PathBuf::from(format!("{DATA}hyundai_2015_ccan.dbc"));
    let e = VehicleFeed::from_parts(&spec, &dbc, &m, &VehicleConfig::default())
        .map(|_| ())
        .expect_err("missing");
    let e = e.to_string();
    assert!(
        e.contains("hyundai_2015_ccan.dbc:1229") && e.contains("EMS11.SPEED"),
        "{e}"
    );
}

/// Counts this thread's heap allocations (a test-binary-wide allocator; counting is per
/// thread so other tests running in parallel do not disturb it).
struct CountingAlloc;

thread_local! {
    static ALLOCS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only adds a thread-local counter bump.
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// The frame path allocates nothing after warm-up: `advance_to` over the real log (7 583
/// frames, read, parsed, decoded, published) and the lock-free read.
#[test]
fn frame_path_does_not_allocate_after_warm_up() {
    let start = ALLOCS.with(|c| c.get());
    let m = VehicleMapping {
        speed: Some("EMS11.VS".into()),
        ..VehicleMapping::default()
    };
    let cfg = VehicleConfig {
        extra: vec!["EMS11.N".into(), "CLU11.CF_Clu_Vanz".into()],
        ..VehicleConfig::default()
    };
    let spec = SourceSpec::Candump(PathBuf::from(format!("{DATA}genesis_mphloggenesis.log")));
    let dbc = PathBuf::from(format!("{DATA}hyundai_2015_ccan.dbc"));
    let mut feed = VehicleFeed::from_parts(&spec, &dbc, &m, &cfg).unwrap_or_else(|e| panic!("{e}"));
    let reader = feed.reader();
    let t0 = 1_598_827_794_745_895_000i64;
    feed.advance_to(t0 + 1_000_000_000).expect("warm-up");
    let before = ALLOCS.with(|c| c.get());
    assert!(
        before > start + 100,
        "the counter sees start-up allocations (DBC parse)"
    );
    let mut t = t0 + 1_000_000_000;
    let mut fresh = 0;
    while t < t0 + 52_000_000_000 {
        let s = feed.advance_to(t).expect("replay");
        fresh += usize::from(reader.state_at(t).speed_mps.is_some() && s.speed_mps.is_some());
        t += 33_333_333;
    }
    let allocs = ALLOCS.with(|c| c.get()) - before;
    assert!(fresh > 1400, "{fresh}");
    assert_eq!(allocs, 0, "allocations on the frame path");
}
