//! The degrade ladder: when the critical path (frame in → sink) misses its deadline, the
//! runtime sheds optional work in a declared order, and climbs back when load falls.
//!
//! Rungs, in order (each includes the ones before):
//! 1. `reuse_depth` — the depth stage reuses the last depth map instead of computing one
//!    (replay: the source does not decode it; a model is not run), for at most
//!    [`MAX_DEPTH_REUSE`] frames in a row, then takes a fresh one; Alg. 1 and Alg. 2 still
//!    run, so B(t) stays fresh (counters `reuse_depth_frames`, `reuse_depth_refreshed`);
//! 2. `lengthen_k` — Alg. 1's detection interval K is doubled, and restored when the ladder
//!    steps below this rung (counters `lengthen_k_frames`, `_engaged`, `_restored`);
//! 3. `lower_features` — each context's feature budget is halved;
//! 4. `skip_nonsafety_overlays` — only safety overlays (low-fuel warning, dashboard) are drawn;
//! 5. `drop_frames` — the source drops every other frame.
//!
//! The controller is shared by all threads through atomics; stages read the current rung
//! without locks. Every frame processed on a rung counts that rung's action in stats.json
//! `degrade`, so nothing is shed silently.

use std::sync::atomic::{AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::time::Instant;

/// A rung of the ladder (0 = nothing shed).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum Rung {
    /// Everything runs.
    Normal = 0,
    /// Depth reuses the previous map.
    ReuseDepth = 1,
    /// Detection interval K doubled.
    LengthenK = 2,
    /// Feature budgets halved.
    LowerFeatures = 3,
    /// Non-safety overlays not drawn.
    SkipNonSafetyOverlays = 4,
    /// Every other frame dropped at the source.
    DropFrames = 5,
}

impl Rung {
    /// The highest rung.
    pub const TOP: Rung = Rung::DropFrames;

    /// The stats.json name of the rung's action.
    pub fn action(self) -> &'static str {
        match self {
            Rung::Normal => "none",
            Rung::ReuseDepth => "reuse_depth",
            Rung::LengthenK => "lengthen_k",
            Rung::LowerFeatures => "lower_features",
            Rung::SkipNonSafetyOverlays => "skip_nonsafety_overlays",
            Rung::DropFrames => "drop_frames",
        }
    }

    fn from_u8(v: u8) -> Rung {
        match v {
            0 => Rung::Normal,
            1 => Rung::ReuseDepth,
            2 => Rung::LengthenK,
            3 => Rung::LowerFeatures,
            4 => Rung::SkipNonSafetyOverlays,
            _ => Rung::DropFrames,
        }
    }
}

/// Consecutive late frames before climbing one rung...
const LATE_FRAMES_TO_CLIMB: u32 = 3;
/// ...spread over at least this long (ms): an overload, not one spike. At 704² the pipeline
/// has ~5 ms of slack per frame, so the frames queued behind a single 100–150 ms spike are
/// late too; counting frames alone, such a spike climbed rungs, and on the 1408² highway in
/// real time the ladder then ran `reuse_depth` / `lengthen_k` on most frames and the world
/// branch lost its map 2–4 times (one map with the ladder off).
const LATE_MS_TO_CLIMB: f64 = 400.0;
/// Consecutive relaxed frames (latency under [`RELAX_FRACTION`] of the deadline) before
/// stepping one rung down.
const RELAXED_FRAMES_TO_DESCEND: u32 = 30;
/// A frame is "relaxed" when its latency is below this fraction of the deadline. At 0.6
/// (30 ms of a 50 ms deadline) a healthy pipeline of four threads at 704², whose latency
/// p50 is 27–33 ms, rarely saw 30 relaxed frames in a row: one overload put the ladder on
/// its top rung for the rest of the drive (1408² highway, real-time: 118 of 300 frames
/// dropped, rung 5 at the end). 0.8 keeps a 10 ms margin below the deadline.
const RELAX_FRACTION: f64 = 0.8;

/// On the `reuse_depth` rung, at most this many frames in a row reuse the last depth map;
/// the next one gets a fresh map. The split follows the head: a map reused for as long as
/// the rung is in force (seconds, under a sustained overload) puts the window edge, and the
/// world's features near it, where the head was. With 2, the split is at most 2 frames
/// (67 ms at 30 FPS) old and two thirds of the depth work is still shed.
pub const MAX_DEPTH_REUSE: u32 = 2;

/// The ladder controller, fed with each finished frame's latency.
#[derive(Debug)]
pub struct DegradeLadder {
    rung: AtomicU8,
    late: AtomicU32,
    /// When the current run of late frames began (ns since `base`).
    late_since_ns: AtomicU64,
    relaxed: AtomicU32,
    /// Frames in a row that have reused the depth map ([`DegradeLadder::reuse_depth_now`]).
    depth_reuse_run: AtomicU32,
    deadline_ms: f64,
    enabled: bool,
    base: Instant,
}

impl DegradeLadder {
    /// A ladder for a deadline in ms; a disabled ladder never climbs (lock-step replay).
    pub fn new(deadline_ms: f64, enabled: bool) -> Self {
        DegradeLadder {
            rung: AtomicU8::new(0),
            late: AtomicU32::new(0),
            late_since_ns: AtomicU64::new(0),
            relaxed: AtomicU32::new(0),
            depth_reuse_run: AtomicU32::new(0),
            deadline_ms,
            enabled,
            base: Instant::now(),
        }
    }

    /// The current rung (lock-free read for stages).
    pub fn rung(&self) -> Rung {
        Rung::from_u8(self.rung.load(Ordering::Relaxed))
    }

    /// Whether `r`'s action is in force now.
    pub fn at_least(&self, r: Rung) -> bool {
        self.rung() >= r
    }

    /// Whether the next frame reuses the last depth map: on the `reuse_depth` rung, yes for
    /// up to [`MAX_DEPTH_REUSE`] frames in a row, then one fresh map. Called once per frame,
    /// by the thread that reads frames in (the decision then travels with the frame as
    /// [`crate::capture::SourceAux::skip_depth`]).
    pub fn reuse_depth_now(&self) -> bool {
        if !self.at_least(Rung::ReuseDepth) {
            self.depth_reuse_run.store(0, Ordering::Relaxed);
            return false;
        }
        let run = self.depth_reuse_run.load(Ordering::Relaxed);
        let reuse = run < MAX_DEPTH_REUSE;
        self.depth_reuse_run
            .store(if reuse { run + 1 } else { 0 }, Ordering::Relaxed);
        reuse
    }

    /// Puts the ladder on rung `r` (tests; an operator override). The controller goes on
    /// from there with the next observed frame.
    pub fn set_rung(&self, r: Rung) {
        self.rung.store(r as u8, Ordering::Relaxed);
        self.late.store(0, Ordering::Relaxed);
        self.relaxed.store(0, Ordering::Relaxed);
    }

    /// The deadline in ms.
    pub fn deadline_ms(&self) -> f64 {
        self.deadline_ms
    }

    /// Feeds one finished frame's latency; returns the rung after the update. Called by one
    /// thread (the last stage group), read by all.
    pub fn observe(&self, latency_ms: f64) -> Rung {
        self.observe_at(latency_ms, Instant::now())
    }

    /// [`DegradeLadder::observe`] for a frame finished at `now`. A rung is climbed after
    /// [`LATE_FRAMES_TO_CLIMB`] late frames in a row spanning [`LATE_MS_TO_CLIMB`]; one
    /// step down after [`RELAXED_FRAMES_TO_DESCEND`] relaxed frames in a row.
    pub fn observe_at(&self, latency_ms: f64, now: Instant) -> Rung {
        if !self.enabled {
            return Rung::Normal;
        }
        let now_ns = now.saturating_duration_since(self.base).as_nanos() as u64;
        let cur = self.rung.load(Ordering::Relaxed);
        if latency_ms > self.deadline_ms {
            self.relaxed.store(0, Ordering::Relaxed);
            let late = self.late.fetch_add(1, Ordering::Relaxed) + 1;
            if late == 1 {
                self.late_since_ns.store(now_ns, Ordering::Relaxed);
            }
            let since = self.late_since_ns.load(Ordering::Relaxed);
            let span_ms = now_ns.saturating_sub(since) as f64 / 1e6;
            if late >= LATE_FRAMES_TO_CLIMB && span_ms >= LATE_MS_TO_CLIMB && cur < Rung::TOP as u8
            {
                self.rung.store(cur + 1, Ordering::Relaxed);
                // The next rung needs an overload of its own.
                self.late.store(0, Ordering::Relaxed);
            }
        } else {
            self.late.store(0, Ordering::Relaxed);
            if latency_ms < RELAX_FRACTION * self.deadline_ms {
                let relaxed = self.relaxed.fetch_add(1, Ordering::Relaxed) + 1;
                if relaxed >= RELAXED_FRAMES_TO_DESCEND && cur > 0 {
                    self.rung.store(cur - 1, Ordering::Relaxed);
                    self.relaxed.store(0, Ordering::Relaxed);
                }
            } else {
                self.relaxed.store(0, Ordering::Relaxed);
            }
        }
        self.rung()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames `dt_ms` apart from `t0`.
    fn feed(l: &DegradeLadder, t: &mut Instant, dt_ms: u64, latency_ms: f64, n: u32) -> Rung {
        let mut r = l.rung();
        for _ in 0..n {
            *t += std::time::Duration::from_millis(dt_ms);
            r = l.observe_at(latency_ms, *t);
        }
        r
    }

    #[test]
    fn depth_is_reused_for_at_most_two_frames_in_a_row() {
        let l = DegradeLadder::new(33.0, true);
        assert!(!l.reuse_depth_now(), "not on the rung");
        l.set_rung(Rung::LengthenK);
        let got: Vec<bool> = (0..7).map(|_| l.reuse_depth_now()).collect();
        assert_eq!(got, [true, true, false, true, true, false, true]);
        l.set_rung(Rung::Normal);
        assert!(!l.reuse_depth_now());
        // The run starts again when the rung is back.
        l.set_rung(Rung::ReuseDepth);
        assert_eq!((l.reuse_depth_now(), l.reuse_depth_now()), (true, true));
        assert!(!l.reuse_depth_now());
    }

    #[test]
    fn climbs_under_load_and_recovers() {
        let l = DegradeLadder::new(33.0, true);
        let mut t = Instant::now();
        // Late frames, but over less than LATE_MS_TO_CLIMB: a spike, not an overload.
        assert_eq!(feed(&l, &mut t, 33, 80.0, 10), Rung::Normal);
        assert_eq!(feed(&l, &mut t, 33, 10.0, 1), Rung::Normal);
        // Late for longer: one rung per LATE_MS_TO_CLIMB.
        let frames = (LATE_MS_TO_CLIMB / 33.0).ceil() as u32 + 1;
        assert_eq!(feed(&l, &mut t, 33, 80.0, frames), Rung::ReuseDepth);
        // Few frames get through a heavy overload, far apart: they still climb.
        assert_eq!(feed(&l, &mut t, 150, 400.0, 4), Rung::LengthenK);
        feed(&l, &mut t, 33, 80.0, 1000);
        assert_eq!(l.rung(), Rung::TOP, "stays at the top while late");
        // Between relax and deadline: holds.
        feed(&l, &mut t, 33, 30.0, 100);
        assert_eq!(l.rung(), Rung::TOP);
        feed(&l, &mut t, 33, 5.0, RELAXED_FRAMES_TO_DESCEND * 5);
        assert_eq!(l.rung(), Rung::Normal);
    }

    #[test]
    fn disabled_ladder_never_climbs() {
        let l = DegradeLadder::new(1.0, false);
        for _ in 0..100 {
            l.observe(1000.0);
        }
        assert_eq!(l.rung(), Rung::Normal);
    }
}
