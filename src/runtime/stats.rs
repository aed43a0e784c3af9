//! Run statistics: fixed-size latency histograms (no allocation per sample), per-stage
//! figures, and the `stats.json` document of DESIGN.md §3.2.

use serde::Serialize;
use std::collections::BTreeMap;

/// Width of one histogram bucket, µs. 100 µs resolution is finer than any budget we judge.
const BUCKET_US: u64 = 100;
/// Number of buckets: 100 µs × 16384 ≈ 1.6 s (lock-step latencies include queueing);
/// slower samples land in the last bucket and still count exactly in `max`.
const BUCKETS: usize = 16384;

/// A latency histogram with fixed memory: percentiles to 50 µs, exact max.
#[derive(Clone)]
pub struct LatencyHistogram {
    counts: Box<[u32; BUCKETS]>,
    n: u64,
    max_us: u64,
    sum_us: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            counts: Box::new([0; BUCKETS]),
            n: 0,
            max_us: 0,
            sum_us: 0,
        }
    }
}

impl std::fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "LatencyHistogram(n={}, p50={:.2}ms, max={:.2}ms)",
            self.n,
            self.percentile_ms(50.0),
            self.max_ms()
        )
    }
}

impl LatencyHistogram {
    /// Records one sample in µs.
    pub fn record_us(&mut self, us: u64) {
        let b = ((us / BUCKET_US) as usize).min(BUCKETS - 1);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.n += 1;
        self.max_us = self.max_us.max(us);
        self.sum_us += us;
    }

    /// Records a duration.
    pub fn record(&mut self, d: std::time::Duration) {
        self.record_us(d.as_micros() as u64);
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The p-th percentile (0..100) in ms, at the upper edge of its bucket (capped at max);
    /// 0 when empty.
    pub fn percentile_ms(&self, p: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let rank = ((p / 100.0) * self.n as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c as u64;
            if seen >= rank {
                if i == BUCKETS - 1 {
                    return self.max_ms();
                }
                let upper = (i as u64 + 1) * BUCKET_US;
                return upper.min(self.max_us) as f64 / 1000.0;
            }
        }
        self.max_ms()
    }

    /// Largest sample, ms.
    pub fn max_ms(&self) -> f64 {
        self.max_us as f64 / 1000.0
    }

    /// Mean, ms.
    pub fn mean_ms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.sum_us as f64 / self.n as f64 / 1000.0
        }
    }

    /// Bucket counts as (upper edge ms, count), non-empty buckets only (for plots).
    pub fn buckets_ms(&self) -> Vec<(f64, u32)> {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(i, &c)| ((i as u64 + 1) as f64 * BUCKET_US as f64 / 1000.0, c))
            .collect()
    }
}

/// One stage's figures in `stats.json`.
#[derive(Clone, Debug, Default)]
pub struct StageStats {
    /// Time spent per frame in the stage.
    pub latency: LatencyHistogram,
    /// Per-frame budget, ms.
    pub budget_ms: f64,
    /// Frames over budget.
    pub over_budget: u64,
    /// Highest depth of the stage's input queue.
    pub queue_max: usize,
    /// Frames dropped at the stage's input queue.
    pub dropped: u64,
}

impl StageStats {
    /// A stage with a budget.
    pub fn new(budget_ms: f64) -> Self {
        StageStats {
            budget_ms,
            ..Default::default()
        }
    }

    /// Records one frame's time in the stage.
    pub fn record(&mut self, d: std::time::Duration) {
        self.latency.record(d);
        if d.as_secs_f64() * 1000.0 > self.budget_ms {
            self.over_budget += 1;
        }
    }

    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "p50_ms": round3(self.latency.percentile_ms(50.0)),
            "p95_ms": round3(self.latency.percentile_ms(95.0)),
            "p99_ms": round3(self.latency.percentile_ms(99.0)),
            "max_ms": round3(self.latency.max_ms()),
            "mean_ms": round3(self.latency.mean_ms()),
            "budget_ms": round3(self.budget_ms),
            "over_budget": self.over_budget,
            "queue_max": self.queue_max,
            "dropped": self.dropped,
            "frames": self.latency.count(),
        })
    }
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Per-branch tracking counts.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BranchCounts {
    /// Frames tracked.
    pub ok: u64,
    /// Frames lost.
    pub lost: u64,
    /// Frames before initialisation.
    pub not_initialised: u64,
    /// Frames before initialisation with a rotation-only pose (`TrackingState::RotationOnly`).
    pub rotation_only: u64,
    /// Maps started (1 for a drive tracked without a reset).
    pub maps: u64,
    /// Frames on which the branch's self-check failed.
    pub self_check_failed: u64,
}

/// The run's statistics, written as `stats.json`.
#[derive(Clone, Debug, Default)]
pub struct RunStats {
    /// Frames read from the source.
    pub frames_in: u64,
    /// Frames that reached the sink.
    pub frames_out: u64,
    /// Frames dropped anywhere (queues, unreadable frames).
    pub frames_dropped: u64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// CPU time (user + system, all threads) the process spent during the run, s: with
    /// the cores, the bound on throughput that depends least on what else the machine runs.
    pub cpu_s: f64,
    /// Peak resident memory, MB.
    pub peak_rss_mb: f64,
    /// Frame in → sink latency.
    pub latency: LatencyHistogram,
    /// Per stage, by name.
    pub stages: BTreeMap<String, StageStats>,
    /// Per branch (`intra`, `extra`).
    pub branches: BTreeMap<String, BranchCounts>,
    /// Degrade actions taken, by name.
    pub degrade: BTreeMap<String, u64>,
    /// Frames per split source.
    pub split_source: BTreeMap<String, u64>,
    /// Other counters (skipped frames, rejected overlays, policy fallbacks...).
    pub counters: BTreeMap<String, u64>,
    /// Resident memory (VmRSS, MB) sampled every 1000 frames read and at the end, by frames
    /// read so far: flat over a long run means no leak.
    pub rss_mb_by_frame: BTreeMap<u64, f64>,
}

impl RunStats {
    /// Adds to a named counter (allocates only the first time a name is seen).
    pub fn count(&mut self, name: &str, n: u64) {
        bump(&mut self.counters, name, n);
    }

    /// The `stats.json` document.
    pub fn to_json(&self) -> serde_json::Value {
        let fps = if self.wall_s > 0.0 {
            self.frames_out as f64 / self.wall_s
        } else {
            0.0
        };
        let stages: serde_json::Map<String, serde_json::Value> = self
            .stages
            .iter()
            .map(|(k, v)| (k.clone(), v.to_json()))
            .collect();
        serde_json::json!({
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "frames_dropped": self.frames_dropped,
            "fps": round3(fps),
            "wall_s": round3(self.wall_s),
            "cpu_s": round3(self.cpu_s),
            "cpu_ms_per_frame": round3(if self.frames_in > 0 {
                1000.0 * self.cpu_s / self.frames_in as f64
            } else {
                0.0
            }),
            "peak_rss_mb": round3(self.peak_rss_mb),
            "latency_ms": {
                "p50": round3(self.latency.percentile_ms(50.0)),
                "p95": round3(self.latency.percentile_ms(95.0)),
                "p99": round3(self.latency.percentile_ms(99.0)),
                "max": round3(self.latency.max_ms()),
            },
            "stages": stages,
            "branches": self.branches,
            "degrade": self.degrade,
            "split_source": self.split_source,
            "counters": self.counters,
            "rss_mb_by_frame": self.rss_mb_by_frame.iter()
                .map(|(k, v)| (k.to_string(), serde_json::json!(round3(*v))))
                .collect::<serde_json::Map<String, serde_json::Value>>(),
            "complete": true,
        })
    }
}

/// Adds `n` to `map[key]`, allocating the key only when it is new (no per-frame allocation
/// for counters bumped every frame).
pub fn bump(map: &mut BTreeMap<String, u64>, key: &str, n: u64) {
    match map.get_mut(key) {
        Some(v) => *v += n,
        None => {
            map.insert(key.to_string(), n);
        }
    }
}

/// Peak resident set size of this process in MB (Linux `VmHWM`), 0 when unknown.
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

/// CPU time (user + system) of this process so far, s (Linux `/proc/self/stat`, in
/// `USER_HZ` = 100 ticks per second); 0 when unknown.
pub fn process_cpu_s() -> f64 {
    /// `/proc` reports times in USER_HZ, which Linux fixes at 100 for user space.
    const TICKS_PER_S: f64 = 100.0;
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            // Fields after the command name (which is in parentheses and may hold spaces):
            // utime and stime are fields 14 and 15 of the line, 12 and 13 after ")".
            let rest = s.get(s.rfind(')')? + 1..)?;
            let mut f = rest.split_whitespace().skip(11);
            let ut = f.next()?.parse::<f64>().ok()?;
            let st = f.next()?.parse::<f64>().ok()?;
            Some((ut + st) / TICKS_PER_S)
        })
        .unwrap_or(0.0)
}

/// Current resident set size in MB (Linux `VmRSS`), 0 when unknown.
pub fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::default();
        for ms in 1..=100u64 {
            h.record_us(ms * 1000);
        }
        assert!(
            (h.percentile_ms(50.0) - 50.05).abs() < 0.06,
            "{}",
            h.percentile_ms(50.0)
        );
        assert!((h.percentile_ms(99.0) - 99.05).abs() < 0.06);
        assert_eq!(h.max_ms(), 100.0);
        assert!((h.mean_ms() - 50.5).abs() < 1e-9);
        h.record_us(5_000_000);
        assert_eq!(h.max_ms(), 5000.0);
        assert!(
            (h.percentile_ms(99.0) - 100.1).abs() < 0.11,
            "one slow sample (of 101) stays out of p99"
        );
        assert_eq!(h.percentile_ms(100.0), 5000.0);
    }

    #[test]
    fn over_budget_is_counted() {
        let mut s = StageStats::new(10.0);
        s.record(std::time::Duration::from_millis(5));
        s.record(std::time::Duration::from_millis(15));
        assert_eq!(s.over_budget, 1);
        let j = s.to_json();
        assert_eq!(j["over_budget"], 1);
    }
}
