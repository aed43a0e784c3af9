//! Spreading one pyramid level's corners, per context, as ORB-SLAM's distribution intends
//! (features over the whole mask, not piled on the strongest texture) while keeping the
//! strongest corners where OpenCV ORB would: the level is cut into square cells and corners
//! are taken strongest first with at most `cap` per cell; when a round ends short of the
//! budget the cap doubles and the round repeats over what is left, until the budget is met
//! or the corners run out. With cap 1 this is ORB-SLAM's "every occupied cell before any
//! cell gets two"; with no cap it is OpenCV ORB's strongest-first.
//!
//! Candidates are kept per (context, level) in reused vectors, ordered by a counting sort on
//! the 8-bit FAST score (stable: raster order among equal scores), so the order is
//! deterministic. The mask-edge test is lazy: it runs only on corners about to be taken.

/// One corner, level pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) struct Corner {
    /// Column, level pixels.
    pub x: u16,
    /// Row, level pixels.
    pub y: u16,
    /// FAST score.
    pub score: u8,
}

impl Corner {
    fn pack(self) -> u64 {
        (u64::from(self.score) << 32) | (u64::from(self.y) << 16) | u64::from(self.x)
    }

    fn unpack(k: u64) -> Corner {
        Corner {
            x: (k & 0xFFFF) as u16,
            y: ((k >> 16) & 0xFFFF) as u16,
            score: ((k >> 32) & 0xFF) as u8,
        }
    }
}

/// A candidate not yet looked at.
const OPEN: u8 = 0;
/// A candidate taken.
const TAKEN: u8 = 1;
/// A candidate that failed the mask-edge test.
const REJECTED: u8 = 2;

/// One (context, level)'s candidates; storage is reused between frames.
#[derive(Default)]
pub(super) struct LevelCands {
    raw: Vec<u64>,
    sorted: Vec<u64>,
    state: Vec<u8>,
}

impl LevelCands {
    /// Empties the set, keeping capacity.
    pub fn clear(&mut self) {
        self.raw.clear();
        self.sorted.clear();
        self.state.clear();
    }

    /// Adds a corner (in raster order).
    #[inline]
    pub fn push(&mut self, c: Corner) {
        self.raw.push(c.pack());
    }

    /// Orders the candidates strongest first (stable) and marks all open.
    pub fn sort(&mut self, hist: &mut [usize; 256]) {
        hist.fill(0);
        for &k in &self.raw {
            hist[255 - ((k >> 32) & 0xFF) as usize] += 1;
        }
        let mut at = 0;
        for h in hist.iter_mut() {
            let n = *h;
            *h = at;
            at += n;
        }
        self.sorted.clear();
        self.sorted.resize(self.raw.len(), 0);
        for &k in &self.raw {
            let b = 255 - ((k >> 32) & 0xFF) as usize;
            self.sorted[hist[b]] = k;
            hist[b] += 1;
        }
        self.state.clear();
        self.state.resize(self.raw.len(), OPEN);
    }
}

/// The selection's scratch: per-cell counts and the sort histogram.
pub(super) struct Spreader {
    counts: Vec<u32>,
    /// Counting-sort histogram (public to the extractor for [`LevelCands::sort`]).
    pub hist: [usize; 256],
}

impl Default for Spreader {
    fn default() -> Self {
        Spreader {
            counts: Vec::new(),
            hist: [0; 256],
        }
    }
}

impl Spreader {
    /// Takes up to `n` more corners of `cands` (a level of `cols` × `rows` pixels, cells of
    /// `cell` pixels, first round's cap `cap`) from the strongest ⌈`pool` · (n + taken
    /// before)⌉ candidates (all of them if that is not enough), calling `ok` on each before
    /// taking it (false = never take it) and `out` on each taken; returns how many were taken.
    #[allow(clippy::too_many_arguments)]
    pub fn take(
        &mut self,
        cands: &mut LevelCands,
        cols: usize,
        rows: usize,
        cell: usize,
        cap: u32,
        pool: f32,
        n: usize,
        mut ok: impl FnMut(Corner) -> bool,
        mut out: impl FnMut(Corner),
    ) -> usize {
        if n == 0 || cands.sorted.is_empty() {
            return 0;
        }
        let cell = cell.max(1);
        let gcols = cols.div_ceil(cell);
        self.counts.clear();
        self.counts.resize(gcols * rows.div_ceil(cell), 0);
        let cell_of = |c: Corner| (usize::from(c.y) / cell) * gcols + usize::from(c.x) / cell;
        // What earlier calls took counts against the caps and the pool.
        let mut before = 0usize;
        for (&k, &s) in cands.sorted.iter().zip(&cands.state) {
            if s == TAKEN {
                self.counts[cell_of(Corner::unpack(k))] += 1;
                before += 1;
            }
        }
        let all = cands.sorted.len();
        let mut end = (((n + before) as f32 * pool).ceil() as usize).clamp(1, all);
        let mut taken = 0;
        loop {
            let mut round_cap = cap.max(1);
            loop {
                let mut capped = false;
                for (&k, s) in cands.sorted[..end]
                    .iter()
                    .zip(cands.state[..end].iter_mut())
                {
                    if *s != OPEN {
                        continue;
                    }
                    let c = Corner::unpack(k);
                    let cnt = &mut self.counts[cell_of(c)];
                    if *cnt >= round_cap {
                        capped = true;
                        continue;
                    }
                    if !ok(c) {
                        *s = REJECTED;
                        continue;
                    }
                    *s = TAKEN;
                    *cnt += 1;
                    out(c);
                    taken += 1;
                    if taken == n {
                        return taken;
                    }
                }
                if !capped {
                    break;
                }
                round_cap = round_cap.saturating_mul(2);
            }
            if end == all {
                return taken;
            }
            end = all;
        }
    }
}

/// Features per level for a total of `n` over `levels` levels with scale factor `s`
/// (ORB-SLAM / OpenCV ORB: a geometric series with ratio 1/s, the remainder on the last).
pub(super) fn level_budgets(n: usize, levels: usize, s: f32, out: &mut Vec<usize>) {
    out.clear();
    if levels == 0 {
        return;
    }
    let f = 1.0 / f64::from(s);
    let first = n as f64 * (1.0 - f) / (1.0 - f.powi(levels as i32));
    let mut sum = 0usize;
    let mut want = first;
    for _ in 0..levels - 1 {
        let k = (want.round() as usize).min(n - sum);
        out.push(k);
        sum += k;
        want *= f;
    }
    out.push(n - sum);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(x: u16, y: u16, score: u8) -> Corner {
        Corner { x, y, score }
    }

    #[test]
    fn spreads_first_then_fills_strongest_first() {
        let mut cands = LevelCands::default();
        // Cell (0, 0) of 32 px holds three strong corners, cell (1, 0) one weak one.
        for k in [c(1, 1, 90), c(5, 5, 80), c(9, 9, 80), c(40, 1, 30)] {
            cands.push(k);
        }
        let mut sp = Spreader::default();
        cands.sort(&mut sp.hist);
        let mut got = Vec::new();
        let n = sp.take(
            &mut cands,
            64,
            32,
            32,
            1,
            100.0,
            3,
            |_| true,
            |k| got.push(k),
        );
        // Round 1 (cap 1): 90 and the weak 30; round 2 (cap 2): 80 at (5, 5) — raster order
        // breaks the tie.
        assert_eq!(n, 3);
        assert_eq!(got, vec![c(1, 1, 90), c(40, 1, 30), c(5, 5, 80)]);
        // A later call continues where this one stopped, and a rejected one is skipped.
        got.clear();
        let n = sp.take(
            &mut cands,
            64,
            32,
            32,
            1,
            100.0,
            5,
            |k| k.x != 9,
            |k| got.push(k),
        );
        assert_eq!((n, got.len()), (0, 0));
    }

    #[test]
    fn level_budgets_sum_and_fall_geometrically() {
        let mut b = Vec::new();
        level_budgets(1000, 8, 1.2, &mut b);
        assert_eq!(b.iter().sum::<usize>(), 1000);
        assert_eq!(b.len(), 8);
        assert!(b.windows(2).take(6).all(|w| w[0] > w[1]), "{b:?}");
        assert_eq!(b[0], 217, "{b:?}");
        level_budgets(3, 8, 1.2, &mut b);
        assert_eq!(b.iter().sum::<usize>(), 3);
    }
}
