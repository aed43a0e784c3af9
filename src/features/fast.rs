//! FAST-9 corners with non-maximum suppression, OpenCV's `FAST(…, nonmax = true)` bit for bit
//! (Rosten & Drummond): a pixel is a corner when at least 9 contiguous pixels of the 16-pixel
//! circle of radius 3 are all brighter than centre + t or all darker than centre − t; its score
//! is the largest t for which it still is (OpenCV's `cornerScore<16>`); a corner survives when
//! its score beats all 8 neighbours'. Only pixels where the level's mask is set are examined,
//! and 16-pixel blocks without a set mask pixel are skipped with one compare.
//!
//! The row loop keeps three score rows (as OpenCV does) so that suppression runs one row
//! behind detection; all buffers are reused between calls.

/// The circle of radius 3, (dx, dy), in OpenCV's order (clockwise from the bottom).
const CIRCLE: [(isize, isize); 16] = [
    (0, 3),
    (1, 3),
    (2, 2),
    (3, 1),
    (3, 0),
    (3, -1),
    (2, -2),
    (1, -3),
    (0, -3),
    (-1, -3),
    (-2, -2),
    (-3, -1),
    (-3, 0),
    (-3, 1),
    (-2, 2),
    (-1, 3),
];
/// A corner needs an arc longer than this (OpenCV's K = 8: at least 9 of 16 pixels).
const ARC: usize = 8;
/// The circle walked once and a half, so that every arc of 9 is contiguous in it.
const RING: usize = 16 + ARC + 1;
/// The circle's radius: rows and columns closer than this to the image edge have no circle.
const RADIUS: usize = 3;

/// A borrowed single-channel 8-bit image: `rows` rows of `cols` bytes, `step` bytes apart.
#[derive(Clone, Copy)]
pub(super) struct Plane<'a> {
    /// The bytes, at least `(rows − 1) · step + cols` long.
    pub data: &'a [u8],
    /// Bytes between rows.
    pub step: usize,
    /// Width, pixels.
    pub cols: usize,
    /// Height, pixels.
    pub rows: usize,
}

impl Plane<'_> {
    /// Row `y` (`cols` bytes).
    fn row(&self, y: usize) -> &[u8] {
        &self.data[y * self.step..y * self.step + self.cols]
    }
}

/// Which instruction sets the detector may use (all give the same corners).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(not(test), allow(dead_code))] // the narrower sets are for the tests
pub(super) enum Simd {
    /// Plain Rust.
    Scalar,
    /// 16-pixel SSE2 blocks (x86-64 baseline).
    Sse2,
    /// 32-pixel AVX2 blocks, then SSE2 (when the CPU has AVX2).
    Best,
}

/// Scratch of the detector: three score rows and three corner-position rows.
pub(super) struct Fast {
    score: [Vec<u8>; 3],
    pos: [Vec<u16>; 3],
    simd: Simd,
}

impl Default for Fast {
    fn default() -> Self {
        Fast::with_simd(Simd::Best)
    }
}

impl Fast {
    /// A detector limited to `simd`.
    pub fn with_simd(simd: Simd) -> Fast {
        Fast {
            score: Default::default(),
            pos: Default::default(),
            simd,
        }
    }

    /// Runs FAST-`threshold` on `img` where `mask` (same size, non-zero = examine) is set and
    /// calls `emit(x, y, score)` for every suppressed-maximum corner at least `border` pixels
    /// from the image edge (x in `border..cols − border`, likewise y), in raster order.
    pub fn detect(
        &mut self,
        img: Plane<'_>,
        mask: Plane<'_>,
        border: usize,
        threshold: u8,
        mut emit: impl FnMut(usize, usize, u8),
    ) {
        let (w, h) = (img.cols, img.rows);
        // Scores are needed one pixel outside the emitted region, and the circle needs RADIUS
        // more; x is stored in u16.
        if border < RADIUS + 1
            || w < 2 * border + 1
            || h < 2 * border + 1
            || w > usize::from(u16::MAX)
            || mask.cols != w
            || mask.rows != h
        {
            return;
        }
        let mut offs = [0isize; RING];
        let step = img.step as isize;
        for (k, o) in offs.iter_mut().enumerate() {
            let (dx, dy) = CIRCLE[k % 16];
            *o = dx + dy * step;
        }
        for i in 0..3 {
            self.score[i].clear();
            self.score[i].resize(w, 0);
            self.pos[i].clear();
        }
        let t = threshold;
        let (xs, xe) = (border - 1, w - border + 1);
        for y in border - 1..h - border + 1 {
            let cur = y % 3;
            // Zero only what the row held three rows ago.
            let (score, pos) = (&mut self.score[cur], &mut self.pos[cur]);
            for &x in pos.iter() {
                score[usize::from(x)] = 0;
            }
            pos.clear();
            detect_row(img, mask.row(y), y, xs, xe, t, &offs, score, pos, self.simd);
            if y < border + 1 {
                continue;
            }
            // Suppression of row y − 1 against rows y − 2 and y.
            let (pp, pc, pn) = ((y + 1) % 3, (y + 2) % 3, cur);
            let (prev, curr, next) = (&self.score[pp], &self.score[pc], &self.score[pn]);
            for &x in &self.pos[pc] {
                let x = usize::from(x);
                if x < border || x >= w - border {
                    continue;
                }
                let s = curr[x];
                if s > curr[x - 1]
                    && s > curr[x + 1]
                    && s > prev[x - 1]
                    && s > prev[x]
                    && s > prev[x + 1]
                    && s > next[x - 1]
                    && s > next[x]
                    && s > next[x + 1]
                {
                    emit(x, y - 1, s);
                }
            }
        }
    }
}

/// Corners of row `y` in `xs..xe` where `mrow` is set: their scores into `score`, their
/// columns (ascending) into `pos`.
#[allow(clippy::too_many_arguments)]
fn detect_row(
    img: Plane<'_>,
    mrow: &[u8],
    y: usize,
    xs: usize,
    xe: usize,
    t: u8,
    offs: &[isize; RING],
    score: &mut [u8],
    pos: &mut Vec<u16>,
    simd: Simd,
) {
    let base = y * img.step;
    let mut x = xs;
    #[cfg(target_arch = "x86_64")]
    {
        if simd == Simd::Best && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            x = unsafe { avx2::detect_blocks(img.data, base, mrow, x, xe, t, offs, score, pos) };
        }
        if simd != Simd::Scalar {
            // SAFETY: SSE2 is part of the x86-64 baseline, so the CPU has it.
            x = unsafe { sse2::detect_blocks(img.data, base, mrow, x, xe, t, offs, score, pos) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = simd;
    while x < xe {
        if mrow[x] != 0 && is_corner(img.data, base + x, offs, t) {
            score[x] = corner_score(img.data, base + x, offs, t);
            pos.push(x as u16);
        }
        x += 1;
    }
}

/// Whether the pixel at `c` is a FAST-9 corner for threshold `t` (strict comparisons).
fn is_corner(p: &[u8], c: usize, offs: &[isize; RING], t: u8) -> bool {
    let v = i16::from(p[c]);
    let (hi, lo) = (v + i16::from(t), v - i16::from(t));
    let (mut bright, mut dark) = (0usize, 0usize);
    for &o in offs {
        let x = i16::from(p[c.wrapping_add_signed(o)]);
        if x > hi {
            bright += 1;
            dark = 0;
            if bright > ARC {
                return true;
            }
        } else if x < lo {
            dark += 1;
            bright = 0;
            if dark > ARC {
                return true;
            }
        } else {
            bright = 0;
            dark = 0;
        }
    }
    false
}

/// The FAST score of a corner at `c`: the largest threshold for which it stays a corner
/// (OpenCV's `cornerScore<16>`, same arithmetic).
fn corner_score(p: &[u8], c: usize, offs: &[isize; RING], threshold: u8) -> u8 {
    let v = i32::from(p[c]);
    let mut d = [0i32; RING];
    for (dk, &o) in d.iter_mut().zip(offs) {
        *dk = v - i32::from(p[c.wrapping_add_signed(o)]);
    }
    let mut a0 = i32::from(threshold);
    for k in (0..16).step_by(2) {
        let mut a = d[k + 1].min(d[k + 2]).min(d[k + 3]);
        if a <= a0 {
            continue;
        }
        a = a
            .min(d[k + 4])
            .min(d[k + 5])
            .min(d[k + 6])
            .min(d[k + 7])
            .min(d[k + 8]);
        a0 = a0.max(a.min(d[k])).max(a.min(d[k + 9]));
    }
    let mut b0 = -a0;
    for k in (0..16).step_by(2) {
        let mut b = d[k + 1]
            .max(d[k + 2])
            .max(d[k + 3])
            .max(d[k + 4])
            .max(d[k + 5]);
        if b >= b0 {
            continue;
        }
        b = b.max(d[k + 6]).max(d[k + 7]).max(d[k + 8]);
        b0 = b0.min(b.max(d[k])).min(b.max(d[k + 9]));
    }
    // A corner's score lies in threshold..=254 (|d| ≤ 255, strict comparisons).
    (-b0 - 1).clamp(0, 255) as u8
}

#[cfg(target_arch = "x86_64")]
mod sse2 {
    //! The 16-pixel block test of OpenCV's SSE2 FAST with a vectorised score (SSE2 is part
    //! of x86-64).
    use super::RING;
    use std::arch::x86_64::*;

    /// Pixels per block.
    pub(super) const LANES: usize = 16;

    /// Loads a block at `i` (bounds-checked).
    #[inline]
    #[target_feature(enable = "sse2")]
    fn load(p: &[u8], i: usize) -> __m128i {
        let s = &p[i..i + LANES];
        // SAFETY: `s` is LANES readable bytes; the load is unaligned.
        unsafe { _mm_loadu_si128(s.as_ptr().cast()) }
    }

    /// Stores a block at `i` (bounds-checked).
    #[inline]
    #[target_feature(enable = "sse2")]
    fn store(p: &mut [u8], i: usize, v: __m128i) {
        let s = &mut p[i..i + LANES];
        // SAFETY: `s` is LANES writable bytes; the store is unaligned.
        unsafe { _mm_storeu_si128(s.as_mut_ptr().cast(), v) }
    }

    /// Per lane: the largest, over the 16 arcs of 9 contiguous circle pixels, of the
    /// smallest difference on the arc (min over doubling windows 2, 4, 8, then + 1).
    #[inline]
    #[target_feature(enable = "sse2")]
    fn arc9(d: &[__m128i; 16]) -> __m128i {
        let mut m2 = [_mm_setzero_si128(); 16];
        for k in 0..16 {
            m2[k] = _mm_min_epu8(d[k], d[(k + 1) % 16]);
        }
        let mut m4 = [_mm_setzero_si128(); 16];
        for k in 0..16 {
            m4[k] = _mm_min_epu8(m2[k], m2[(k + 2) % 16]);
        }
        let mut best = _mm_setzero_si128();
        for k in 0..16 {
            let m8 = _mm_min_epu8(m4[k], m4[(k + 4) % 16]);
            best = _mm_max_epu8(best, _mm_min_epu8(m8, d[(k + 8) % 16]));
        }
        best
    }

    /// Runs whole blocks from `x` while they (and their circles) fit before `xe`; returns
    /// where the scalar tail starts.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "sse2")]
    pub(super) fn detect_blocks(
        p: &[u8],
        base: usize,
        mrow: &[u8],
        mut x: usize,
        xe: usize,
        t: u8,
        offs: &[isize; RING],
        score: &mut [u8],
        pos: &mut Vec<u16>,
    ) -> usize {
        let delta = _mm_set1_epi8(i8::MIN);
        let tv = _mm_set1_epi8(t as i8);
        let zero = _mm_setzero_si128();
        let ones = _mm_set1_epi8(-1);
        let one = _mm_set1_epi8(1);
        while x + LANES <= xe {
            let unset = _mm_cmpeq_epi8(load(mrow, x), zero);
            let set = !(_mm_movemask_epi8(unset) as u32) & 0xFFFF;
            if set == 0 {
                x += LANES;
                continue;
            }
            let c = base + x;
            macro_rules! at {
                ($k:expr) => {
                    load(p, c.wrapping_add_signed(offs[$k]))
                };
            }
            let v = load(p, c);
            // Quick test (OpenCV's): an arc of 9 holds two neighbouring compass points of
            // the four, both brighter than v + t or both darker than v − t (signed views,
            // saturated bounds).
            let hi = _mm_xor_si128(_mm_adds_epu8(v, tv), delta);
            let lo = _mm_xor_si128(_mm_subs_epu8(v, tv), delta);
            let x0 = _mm_xor_si128(at!(0), delta);
            let x1 = _mm_xor_si128(at!(4), delta);
            let x2 = _mm_xor_si128(at!(8), delta);
            let x3 = _mm_xor_si128(at!(12), delta);
            macro_rules! b {
                ($a:expr, $b:expr) => {
                    _mm_and_si128(_mm_cmpgt_epi8($a, hi), _mm_cmpgt_epi8($b, hi))
                };
            }
            macro_rules! d {
                ($a:expr, $b:expr) => {
                    _mm_and_si128(_mm_cmpgt_epi8(lo, $a), _mm_cmpgt_epi8(lo, $b))
                };
            }
            let bright = _mm_or_si128(
                _mm_or_si128(b!(x0, x1), b!(x1, x2)),
                _mm_or_si128(b!(x2, x3), b!(x3, x0)),
            );
            let dark = _mm_or_si128(
                _mm_or_si128(d!(x0, x1), d!(x1, x2)),
                _mm_or_si128(d!(x2, x3), d!(x3, x0)),
            );
            let quick = _mm_or_si128(bright, dark);
            if (_mm_movemask_epi8(quick) as u32) & set == 0 {
                x += LANES;
                continue;
            }
            // Score of every lane at once (OpenCV's cornerScore<16>, rearranged): the best
            // arc of 9 of the brighter-by and darker-by differences (saturated at 0).
            let mut bd = [zero; 16];
            let mut dd = [zero; 16];
            for k in 0..16 {
                let pk = at!(k);
                bd[k] = _mm_subs_epu8(pk, v);
                dd[k] = _mm_subs_epu8(v, pk);
            }
            let best = _mm_max_epu8(arc9(&bd), arc9(&dd));
            // Corner ⇔ best > t; its score is best − 1 (≥ t).
            let corner = _mm_xor_si128(_mm_cmpeq_epi8(_mm_max_epu8(best, tv), tv), ones);
            let mut hits = (_mm_movemask_epi8(corner) as u32) & set;
            if hits == 0 {
                x += LANES;
                continue;
            }
            let scores = _mm_and_si128(_mm_subs_epu8(best, one), corner);
            store(score, x, _mm_andnot_si128(unset, scores));
            while hits != 0 {
                let k = hits.trailing_zeros() as usize;
                hits &= hits - 1;
                pos.push((x + k) as u16);
            }
            x += LANES;
        }
        x
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! The SSE2 block test on 32-pixel blocks (AVX2, when the CPU has it); same results.
    use super::RING;
    use std::arch::x86_64::*;

    /// Pixels per block.
    pub(super) const LANES: usize = 32;

    /// Loads a block at `i` (bounds-checked).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn load(p: &[u8], i: usize) -> __m256i {
        let s = &p[i..i + LANES];
        // SAFETY: `s` is LANES readable bytes; the load is unaligned.
        unsafe { _mm256_loadu_si256(s.as_ptr().cast()) }
    }

    /// Stores a block at `i` (bounds-checked).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn store(p: &mut [u8], i: usize, v: __m256i) {
        let s = &mut p[i..i + LANES];
        // SAFETY: `s` is LANES writable bytes; the store is unaligned.
        unsafe { _mm256_storeu_si256(s.as_mut_ptr().cast(), v) }
    }

    /// Per lane: the largest, over the 16 arcs of 9 contiguous circle pixels, of the
    /// smallest difference on the arc (min over doubling windows 2, 4, 8, then + 1).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn arc9(d: &[__m256i; 16]) -> __m256i {
        let mut m2 = [_mm256_setzero_si256(); 16];
        for k in 0..16 {
            m2[k] = _mm256_min_epu8(d[k], d[(k + 1) % 16]);
        }
        let mut m4 = [_mm256_setzero_si256(); 16];
        for k in 0..16 {
            m4[k] = _mm256_min_epu8(m2[k], m2[(k + 2) % 16]);
        }
        let mut best = _mm256_setzero_si256();
        for k in 0..16 {
            let m8 = _mm256_min_epu8(m4[k], m4[(k + 4) % 16]);
            best = _mm256_max_epu8(best, _mm256_min_epu8(m8, d[(k + 8) % 16]));
        }
        best
    }

    /// Runs whole blocks from `x` while they (and their circles) fit before `xe`; returns
    /// where the scalar tail starts.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    pub(super) fn detect_blocks(
        p: &[u8],
        base: usize,
        mrow: &[u8],
        mut x: usize,
        xe: usize,
        t: u8,
        offs: &[isize; RING],
        score: &mut [u8],
        pos: &mut Vec<u16>,
    ) -> usize {
        let delta = _mm256_set1_epi8(i8::MIN);
        let tv = _mm256_set1_epi8(t as i8);
        let zero = _mm256_setzero_si256();
        let ones = _mm256_set1_epi8(-1);
        let one = _mm256_set1_epi8(1);
        while x + LANES <= xe {
            let unset = _mm256_cmpeq_epi8(load(mrow, x), zero);
            let set = !(_mm256_movemask_epi8(unset) as u32);
            if set == 0 {
                x += LANES;
                continue;
            }
            let c = base + x;
            macro_rules! at {
                ($k:expr) => {
                    load(p, c.wrapping_add_signed(offs[$k]))
                };
            }
            let v = load(p, c);
            // Quick test (OpenCV's): an arc of 9 holds two neighbouring compass points of
            // the four, both brighter than v + t or both darker than v − t (signed views,
            // saturated bounds).
            let hi = _mm256_xor_si256(_mm256_adds_epu8(v, tv), delta);
            let lo = _mm256_xor_si256(_mm256_subs_epu8(v, tv), delta);
            let x0 = _mm256_xor_si256(at!(0), delta);
            let x1 = _mm256_xor_si256(at!(4), delta);
            let x2 = _mm256_xor_si256(at!(8), delta);
            let x3 = _mm256_xor_si256(at!(12), delta);
            macro_rules! b {
                ($a:expr, $b:expr) => {
                    _mm256_and_si256(_mm256_cmpgt_epi8($a, hi), _mm256_cmpgt_epi8($b, hi))
                };
            }
            macro_rules! d {
                ($a:expr, $b:expr) => {
                    _mm256_and_si256(_mm256_cmpgt_epi8(lo, $a), _mm256_cmpgt_epi8(lo, $b))
                };
            }
            let bright = _mm256_or_si256(
                _mm256_or_si256(b!(x0, x1), b!(x1, x2)),
                _mm256_or_si256(b!(x2, x3), b!(x3, x0)),
            );
            let dark = _mm256_or_si256(
                _mm256_or_si256(d!(x0, x1), d!(x1, x2)),
                _mm256_or_si256(d!(x2, x3), d!(x3, x0)),
            );
            let quick = _mm256_or_si256(bright, dark);
            if (_mm256_movemask_epi8(quick) as u32) & set == 0 {
                x += LANES;
                continue;
            }
            // Score of every lane at once (OpenCV's cornerScore<16>, rearranged): the best
            // arc of 9 of the brighter-by and darker-by differences (saturated at 0).
            let mut bd = [zero; 16];
            let mut dd = [zero; 16];
            for k in 0..16 {
                let pk = at!(k);
                bd[k] = _mm256_subs_epu8(pk, v);
                dd[k] = _mm256_subs_epu8(v, pk);
            }
            let best = _mm256_max_epu8(arc9(&bd), arc9(&dd));
            // Corner ⇔ best > t; its score is best − 1 (≥ t).
            let corner = _mm256_xor_si256(_mm256_cmpeq_epi8(_mm256_max_epu8(best, tv), tv), ones);
            let mut hits = (_mm256_movemask_epi8(corner) as u32) & set;
            if hits == 0 {
                x += LANES;
                continue;
            }
            let scores = _mm256_and_si256(_mm256_subs_epu8(best, one), corner);
            store(score, x, _mm256_andnot_si256(unset, scores));
            while hits != 0 {
                let k = hits.trailing_zeros() as usize;
                hits &= hits - 1;
                pos.push((x + k) as u16);
            }
            x += LANES;
        }
        x
    }
}
