//! Allocations per frame on the hot path, after warm-up, measured with a counting global
//! allocator: two lock-step runs of the same drive that differ only in length; the difference
//! in allocation count divided by the difference in frames is the steady-state per-frame
//! figure (start-up and warm-up cancel out). Counts Rust allocations only (OpenCV's own
//! C++ buffers are reused `Mat`s and do not go through this allocator). A measurement, so
//! `#[ignore]`d; run with `cargo test --release --test hil_alloc -- --ignored --nocapture`.
//! With `HIL_ALLOC_SITES=N` it also prints the call sites of every N-th allocation of the
//! longer run, most frequent first (for finding what still allocates).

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

#[test]
#[ignore = "a measurement (allocations per frame), reported in issue 8's note"]
fn allocations_per_frame_after_warm_up() {
    let (_t, dir) = tmp();
    drive(&dir.join("drive"), "urban", 120, 240);
    let sample: u64 = std::env::var("HIL_ALLOC_SITES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    SAMPLE.store(sample, Ordering::Relaxed);
    let mut counts = Vec::new();
    for (i, n) in [40usize, 120].into_iter().enumerate() {
        let cfg = format!("[runtime]\nmax_frames = {n}\n");
        let a0 = ALLOCS.load(Ordering::Relaxed);
        let b0 = BYTES.load(Ordering::Relaxed);
        TRACING.store(i == 1, Ordering::Relaxed);
        run(&dir.join("drive"), &dir.join(format!("r{i}")), &cfg);
        TRACING.store(false, Ordering::Relaxed);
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
        "allocations per frame after warm-up: {per_frame:.1} ({:.1} KiB/frame)",
        bytes_per_frame / 1024.0
    );
    if sample > 0 {
        let sites = std::mem::take(&mut *SITES.lock().unwrap());
        let mut by: HashMap<String, usize> = HashMap::new();
        for bt in &sites {
            *by.entry(site_key(bt)).or_default() += 1;
        }
        let mut by: Vec<_> = by.into_iter().collect();
        by.sort_by_key(|e| std::cmp::Reverse(e.1));
        for (k, c) in by.iter().take(40) {
            println!("{:6.1}/frame  {k}", (*c as u64 * sample) as f64 / n1 as f64);
        }
    }
    assert!(per_frame.is_finite() && per_frame >= 0.0);
}
