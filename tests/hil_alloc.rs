//! Allocations per frame on the hot path, after warm-up, measured with a counting global
//! allocator: two lock-step runs of the same drive that differ only in length; the difference
//! in allocation count divided by the difference in frames is the steady-state per-frame
//! figure (start-up and warm-up cancel out). Counts Rust allocations only (OpenCV's own
//! C++ buffers are reused `Mat`s and do not go through this allocator). A measurement, so
//! `#[ignore]`d; run with `cargo test --release --test hil_alloc -- --ignored --nocapture`.
//! With `HIL_ALLOC_SITES=N` it also samples the call sites of every N-th allocation of
//! both runs, and per site the steady-state rate (difference of the two runs' samples over the
//! difference in frames), most frequent first (for finding what still allocates).

mod hil_common;
use hil_common::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);
/// Sampling period of call sites (0 = off).
static SAMPLE: AtomicU64 = AtomicU64::new(0);
static TRACING: AtomicBool = AtomicBool::new(false);
static SITES: Mutex<Vec<std::backtrace::Backtrace>> = Mutex::new(Vec::new());

thread_local! {
    static IN_HOOK: Cell<bool> = const { Cell::new(false) };
}

fn sample_site() {
    let every = SAMPLE.load(Ordering::Relaxed);
    if every == 0 || !TRACING.load(Ordering::Relaxed) {
        return;
    }
    if !ALLOCS.load(Ordering::Relaxed).is_multiple_of(every) {
        return;
    }
    IN_HOOK.with(|h| {
        if h.replace(true) {
            return;
        }
        let bt = std::backtrace::Backtrace::force_capture();
        if let Ok(mut s) = SITES.lock() {
            s.push(bt);
        }
        h.set(false);
    });
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(l.size() as u64, Ordering::Relaxed);
        sample_site();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// The first frames of a backtrace inside this crate (not std / alloc), as one key.
fn site_key(bt: &std::backtrace::Backtrace) -> String {
    let text = format!("{bt}");
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        let Some((_, name)) = line.split_once(": ") else {
            continue;
        };
        if name.starts_with("seer_var::") || name.starts_with("opencv::") {
            out.push(name.to_string());
            if out.len() == 3 {
                break;
            }
        }
    }
    out.join(" < ")
}

/// Steady-state allocations and bytes per frame of the drive in `dir` with the TOML lines
/// `extra` after `[runtime] max_frames`, printed under `label`; with `sample` > 0 also the
/// call sites' rates.
fn measure(dir: &std::path::Path, label: &str, extra: &str, sample: u64) -> f64 {
    SAMPLE.store(sample, Ordering::Relaxed);
    let mut counts = Vec::new();
    let mut runs_sites: Vec<Vec<std::backtrace::Backtrace>> = Vec::new();
    for (i, n) in [40usize, 120].into_iter().enumerate() {
        let cfg = format!("[runtime]\nmax_frames = {n}\n{extra}");
        let a0 = ALLOCS.load(Ordering::Relaxed);
        let b0 = BYTES.load(Ordering::Relaxed);
        TRACING.store(true, Ordering::Relaxed);
        run(&dir.join("drive"), &dir.join(format!("{label}-r{i}")), &cfg);
        TRACING.store(false, Ordering::Relaxed);
        // The sampled run's own backtraces are counted too: with sampling on, the headline
        // figure is inflated; the per-site rates are what it is for.
        let taken = SITES.lock().map(|mut s| std::mem::take(&mut *s));
        runs_sites.push(taken.unwrap_or_default());
        counts.push((
            n,
            ALLOCS.load(Ordering::Relaxed) - a0,
            BYTES.load(Ordering::Relaxed) - b0,
        ));
    }
    let (n0, a0, b0) = counts[0];
    let (n1, a1, b1) = counts[1];
    let per_frame = (a1 as f64 - a0 as f64) / (n1 - n0) as f64;
    let bytes_per_frame = (b1 as f64 - b0 as f64) / (n1 - n0) as f64;
    println!(
        "allocations per frame after warm-up ({label}): {per_frame:.1} ({:.1} KiB/frame)",
        bytes_per_frame / 1024.0
    );
    if sample > 0 {
        let mut by: HashMap<String, (i64, i64)> = HashMap::new();
        for (r, sites) in runs_sites.iter().enumerate() {
            for bt in sites {
                let e = by.entry(site_key(bt)).or_default();
                if r == 0 {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        let mut by: Vec<_> = by.into_iter().collect();
        by.sort_by_key(|e| std::cmp::Reverse(e.1 .1 - e.1 .0));
        println!("steady-state rate per site (allocs/frame; whole-run rate of the long run):");
        for (k, (c0, c1)) in by.iter().take(40) {
            println!(
                "{:7.1}/frame ({:6.1})  {k}",
                ((c1 - c0) * sample as i64) as f64 / (n1 - n0) as f64,
                (*c1 as u64 * sample) as f64 / n1 as f64
            );
        }
    }
    per_frame
}

/// Measured twice: with the defaults, and with both branches' final-map re-solve
/// (`final_pose_refinement_s`, 10 s in both by default) after 1 s, so that it
/// runs on every frame of the difference (frames 40–120 of the 4 s drive; after 10 s it
/// never would): its per-frame work is one pose-only solve at any delay, only the
/// observations it holds grow with the delay.
#[test]
#[ignore = "a measurement (allocations per frame), reported in issue 8's note"]
fn allocations_per_frame_after_warm_up() {
    let (_t, dir) = tmp();
    drive(&dir.join("drive"), "urban", 120, 240);
    let sample: u64 = std::env::var("HIL_ALLOC_SITES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for (label, extra) in [
        ("defaults", ""),
        (
            "re-solve after 1 s",
            "[slam.intra]\nfinal_pose_refinement_s = 1.0\n[slam.extra]\nfinal_pose_refinement_s = 1.0\n",
        ),
    ] {
        let per_frame = measure(&dir, label, extra, sample);
        assert!(per_frame.is_finite() && per_frame >= 0.0, "{label}");
    }
}
