//! Masked ORB (inF, extF; paper eq. 1) for both contexts in one pass, ORB-SLAM's extractor
//! with OpenCV ORB's arithmetic:
//! 1. one image pyramid per frame (`features::pyramid`, levels by `features::resize`, OpenCV's
//!    `INTER_LINEAR_EXACT` bit for bit), shared by both contexts;
//! 2. FAST-9 with non-maximum suppression on every level (`features::fast`, OpenCV's FAST bit
//!    for bit), only where either context's mask is set;
//! 3. each corner goes to the context whose mask holds it with a margin of
//!    [`OrbOptions::edge_margin_px`] · scale^octave around it (sampled on two rings): the
//!    cabin/window edge moves with the head, so corners near a mask edge belong to neither
//!    context and are dropped ("masks without false corners");
//! 4. each context keeps its own budget, split over the levels as ORB-SLAM and OpenCV ORB do
//!    (geometric in 1/scale; a level short of corners passes its rest on), and spread within a
//!    level over its strongest `oversample` × budget corners on a grid of `cell_px` level
//!    pixels (`features::grid`: strongest first, at most `cell_cap` per cell, the cap doubling
//!    each round; with cap 1 every occupied cell gets a feature before any cell gets two);
//! 5. orientation by intensity centroid and rBRIEF on the smoothed level (`features::blur`,
//!    OpenCV's bit-exact Gaussian, only around the kept keypoints), computed only for the kept
//!    keypoints (`features::describe`; OpenCV ORB's pattern and rounding).
//!
//! Everything is integer or fixed-order float arithmetic: the output is deterministic. All
//! buffers (pyramid `Mat`s, score rows, grids, key lists) belong to the extractor and are
//! reused; after the first frame of a size nothing is allocated (by Rust or by OpenCV: the
//! per-frame work calls OpenCV only for `bitwise_or` of the two masks and `fastAtan2`).

use super::describe;
use super::fast::{Fast, Plane};
use super::grid::{self, Corner, LevelCands, Spreader};
use super::pyramid::{self, Pyramid};
use super::subpixel;
use super::{FeatureExtractor, Features, Keypoint};
use opencv::core::{self, Mat};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// Default oversampling ([`OrbOptions::oversample`]).
const DEFAULT_OVERSAMPLE: f32 = 1.5;
/// ORB's patch size (OpenCV and ORB-SLAM: 31 px); the keypoint size is this × scale.
const PATCH_PX: f32 = 31.0;
/// No corner closer than this to a level's edge (ORB-SLAM's EDGE_THRESHOLD, 19 px): the
/// rotated rBRIEF pattern reaches 13·√2 ≈ 18.4 px, the orientation disc 15 px.
const EDGE_PX: usize = 19;
/// Directions sampled on each ring of the mask-edge test.
const RING_SAMPLES: usize = 16;
/// Default first-round cap per grid cell ([`OrbOptions::cell_cap`]).
const DEFAULT_CELL_CAP: u32 = 1;

/// Options of the masked ORB extractor (config `[features.orb]`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrbOptions {
    /// Pyramid levels (ORB-SLAM: 8).
    pub levels: u8,
    /// Per context (as `subpixel_max_px`), the levels its features come from, the lowest
    /// ones; 0 = all `levels`. A context whose camera stays at one distance from its scene
    /// (the cabin) gains nothing from the upper levels but their coarser keypoints.
    pub context_levels: [u8; 2],
    /// Scale between pyramid levels (ORB-SLAM: 1.2).
    pub scale_factor: f32,
    /// FAST threshold (OpenCV and ORB-SLAM initial: 20).
    pub fast_threshold: u8,
    /// Keypoints closer than this to a mask edge (level-0 pixels, × scale^octave) are dropped.
    pub edge_margin_px: f32,
    /// Grid cell of the spreading at level 0, pixels (× scale^level at higher levels).
    pub cell_px: f32,
    /// Size of the spreading's pool: a level's features are spread over its strongest
    /// ⌈oversample · budget⌉ corners (all of them when those run short).
    pub oversample: f32,
    /// Features a grid cell may hold in the first round of the spreading; the cap doubles
    /// each round until the budget is met (1 = ORB-SLAM's one per cell first).
    pub cell_cap: u32,
    /// Per context (0 = the first mask of `extract_contexts`, 1 = the second), refine each
    /// kept corner to sub-pixel precision on its level (`features::subpixel`, Förstner's
    /// operator), moving it by at most this many level pixels per axis; 0 = off, FAST's
    /// integer position, as OpenCV ORB and ORB-SLAM.
    pub subpixel_max_px: [f32; 2],
    /// Map a level's pixel to level 0 through the pixel centres and the level's true size,
    /// (x + ½)·cols / cols_l − ½, as the pyramid's resize samples them; off = x·s^l, as
    /// OpenCV ORB and ORB-SLAM, which puts a level-l keypoint ½(s^l − 1) px up and left of
    /// where the corner is (1.3 px at level 7), plus the rounding of the level's size (up
    /// to 0.5 px at level 4 of a 480-pixel image).
    pub pixel_centres: bool,
}

impl Default for OrbOptions {
    fn default() -> Self {
        OrbOptions {
            levels: 8,
            context_levels: [0; 2],
            scale_factor: 1.2,
            fast_threshold: 20,
            edge_margin_px: 4.0,
            cell_px: 32.0,
            oversample: DEFAULT_OVERSAMPLE,
            cell_cap: DEFAULT_CELL_CAP,
            subpixel_max_px: [0.0; 2],
            pixel_centres: false,
        }
    }
}

impl OrbOptions {
    /// Checks the options; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=16).contains(&self.levels) {
            return Err(format!(
                "features.orb.levels = {}: expected 1..=16",
                self.levels
            ));
        }
        if let Some(l) = self.context_levels.iter().find(|l| **l > self.levels) {
            return Err(format!(
                "features.orb.context_levels: {l} levels for a context, above the pyramid's {}",
                self.levels
            ));
        }
        if !(self.scale_factor > 1.0 && self.scale_factor <= 2.0) {
            return Err(format!(
                "features.orb.scale_factor = {}: expected 1 < s ≤ 2",
                self.scale_factor
            ));
        }
        if !(self.edge_margin_px >= 0.0 && self.edge_margin_px <= 64.0) {
            return Err(format!(
                "features.orb.edge_margin_px = {}: expected 0..=64",
                self.edge_margin_px
            ));
        }
        let max = super::subpixel::MAX_OFFSET;
        if let Some(m) = self
            .subpixel_max_px
            .iter()
            .find(|m| !(**m >= 0.0 && **m <= max))
        {
            return Err(format!(
                "features.orb.subpixel_max_px = {m}: expected 0 (off) ..= {max} level px"
            ));
        }
        if self.cell_px.is_nan() || self.cell_px < 4.0 {
            return Err(format!(
                "features.orb.cell_px = {}: expected ≥ 4",
                self.cell_px
            ));
        }
        if !(self.oversample >= 1.0 && self.oversample <= 20.0) {
            return Err(format!(
                "features.orb.oversample = {}: expected 1..=20",
                self.oversample
            ));
        }
        Ok(())
    }
}

/// A kept keypoint before description: its context, level and corner.
#[derive(Clone, Copy, Debug)]
struct Chosen {
    ctx: u8,
    level: u8,
    corner: Corner,
}

/// The masked ORB extractor. One instance serves both contexts; it owns every buffer.
pub struct OrbExtractor {
    opts: OrbOptions,
    /// s^l per level (OpenCV's `getScale`: `(float)pow(s, l)`).
    scales: Vec<f32>,
    pyr: Pyramid,
    fast: Fast,
    /// Candidates per level, [intra, extra].
    cands: Vec<[LevelCands; 2]>,
    sel: Selector,
    union: Mat,
    /// Per level column / row: the level-0 mask column / row it samples ([`OUTSIDE`]: none).
    col_map: Vec<u32>,
    row_map: Vec<u32>,
    /// Continuous copies of non-continuous inputs (grey, intra mask, extra mask).
    copies: [Mat; 3],
    ring: [(f32, f32); RING_SAMPLES],
    disc: describe::Disc,
}

impl OrbExtractor {
    /// An extractor; `Err` names a bad option.
    pub fn new(opts: &OrbOptions) -> anyhow::Result<OrbExtractor> {
        opts.validate().map_err(anyhow::Error::msg)?;
        let mut ring = [(0.0, 0.0); RING_SAMPLES];
        for (i, r) in ring.iter_mut().enumerate() {
            let a = i as f32 * std::f32::consts::TAU / RING_SAMPLES as f32;
            *r = (a.cos(), a.sin());
        }
        let scales = (0..opts.levels)
            .map(|l| f64::from(opts.scale_factor).powf(f64::from(l)) as f32)
            .collect();
        Ok(OrbExtractor {
            opts: *opts,
            scales,
            pyr: Pyramid::default(),
            fast: Fast::default(),
            cands: (0..opts.levels).map(|_| Default::default()).collect(),
            sel: Selector::default(),
            union: Mat::default(),
            col_map: Vec::new(),
            row_map: Vec::new(),
            copies: Default::default(),
            ring,
            disc: describe::Disc::new(),
        })
    }

    /// The options.
    pub fn options(&self) -> &OrbOptions {
        &self.opts
    }

    /// Levels context `ctx` (0 or 1) takes its features from.
    pub fn context_levels(&self, ctx: usize) -> usize {
        match self.opts.context_levels[ctx] {
            0 => self.scales.len(),
            l => usize::from(l).min(self.scales.len()),
        }
    }

    /// Extracts both contexts' features of `gray` (`CV_8UC1`) in one pass: `masks` are inV^α
    /// and extV^α (`CV_8UC1`, non-zero = in; an empty `Mat` = context off), `budgets` the
    /// per-context feature budgets, `out` [intra, extra] (cleared first, capacity kept).
    pub fn extract_contexts(
        &mut self,
        gray: &Mat,
        masks: [&Mat; 2],
        budgets: [usize; 2],
        out: &mut [Features; 2],
    ) -> anyhow::Result<()> {
        for o in out.iter_mut() {
            o.clear();
        }
        anyhow::ensure!(
            gray.typ() == core::CV_8UC1,
            "features: expected a CV_8UC1 grey image, found type {}",
            gray.typ()
        );
        let (rows, cols) = (gray.rows(), gray.cols());
        let ctx_levels = [self.context_levels(0), self.context_levels(1)];
        let mut used = [false; 2];
        for (c, m) in masks.iter().enumerate() {
            used[c] = budgets[c] > 0
                && crate::perception::mat_util::check_mask(m, rows, cols, "features mask")?;
        }
        if !used[0] && !used[1] {
            return Ok(());
        }
        // Continuous views of the inputs (copies only for ROIs).
        let [cg, ci, ce] = &mut self.copies;
        let gray = continuous(gray, cg)?;
        let masks = [continuous(masks[0], ci)?, continuous(masks[1], ce)?];
        let union: &Mat = match (used[0], used[1]) {
            (true, true) => {
                core::bitwise_or_def(masks[0], masks[1], &mut self.union)?;
                &self.union
            }
            (true, false) => masks[0],
            _ => masks[1],
        };
        self.pyr.build(gray, union, &self.scales)?;

        // Detect on every level; each corner to the context whose mask holds it.
        let views = [
            if used[0] {
                Some(pyramid::plane(masks[0])?)
            } else {
                None
            },
            if used[1] {
                Some(pyramid::plane(masks[1])?)
            } else {
                None
            },
        ];
        for l in 0..self.scales.len() {
            let img = pyramid::plane(self.pyr.image(gray, l))?;
            let lmask = pyramid::plane(self.pyr.mask(union, l))?;
            let s = self.scales[l];
            let cands = &mut self.cands[l];
            for c in cands.iter_mut() {
                c.clear();
            }
            // Level pixel → level-0 mask pixel (the rounding of `mask_at`), once per level.
            let (mcols, mrows) = (cols.max(0) as usize, rows.max(0) as usize);
            level_map(&mut self.col_map, img.cols, s, mcols);
            level_map(&mut self.row_map, img.rows, s, mrows);
            let (col_map, row_map) = (&self.col_map, &self.row_map);
            let live = |c: usize| views[c].filter(|_| l < ctx_levels[c]).map(|v| v.data);
            let [m0, m1] = [live(0), live(1)];
            self.fast.detect(
                img,
                lmask,
                EDGE_PX,
                self.opts.fast_threshold,
                |x, y, score| {
                    let (c, r) = (col_map[x], row_map[y]);
                    if c == OUTSIDE || r == OUTSIDE {
                        return;
                    }
                    // Both masks are `cols` × `rows`, continuous (checked above).
                    let i = r as usize * mcols + c as usize;
                    let ctx = if m0.is_some_and(|m| m[i] != 0) {
                        0
                    } else if m1.is_some_and(|m| m[i] != 0) {
                        1
                    } else {
                        return;
                    };
                    cands[ctx].push(Corner {
                        x: x as u16,
                        y: y as u16,
                        score,
                    });
                },
            );
            for c in cands.iter_mut() {
                c.sort(&mut self.sel.spread.hist);
            }
        }

        // Per context: level budgets, spread within a level, lazily clear of mask edges.
        self.sel.chosen.clear();
        for (ctx, view) in views.iter().enumerate() {
            if let Some(m) = view {
                let edge = EdgeTest {
                    mask: m,
                    ring: &self.ring,
                    margin: self.opts.edge_margin_px,
                };
                self.sel.choose(
                    &mut self.cands[..ctx_levels[ctx]],
                    &self.pyr,
                    &self.scales,
                    &self.opts,
                    &edge,
                    ctx,
                    budgets[ctx],
                );
            }
        }

        // Orientation and descriptors of the kept ones only.
        let levels = self.scales.len();
        for l in 0..levels {
            // The level's keypoints' bounding box.
            let (mut x0, mut y0, mut x1, mut y1) = (u16::MAX, u16::MAX, 0u16, 0u16);
            for c in self.sel.chosen.iter().filter(|c| usize::from(c.level) == l) {
                x0 = x0.min(c.corner.x);
                y0 = y0.min(c.corner.y);
                x1 = x1.max(c.corner.x);
                y1 = y1.max(c.corner.y);
            }
            if x1 >= x0 && y1 >= y0 {
                let (x0, y0) = (i32::from(x0), i32::from(y0));
                let r = core::Rect::new(x0, y0, i32::from(x1) - x0 + 1, i32::from(y1) - y0 + 1);
                self.pyr.smooth(gray, l, r)?;
            }
        }
        for l in 0..levels {
            let Some(first) = self
                .sel
                .chosen
                .iter()
                .position(|c| usize::from(c.level) == l)
            else {
                continue;
            };
            let img = pyramid::plane(self.pyr.image(gray, l))?;
            let smooth = self.pyr.smoothed(l);
            let s = self.scales[l];
            // The level's true scale per axis: its size is rounded (`Pyramid::build`), so
            // a level-l pixel spans cols / cols_l level-0 pixels, not exactly s^l.
            let (sx, sy) = (cols as f32 / img.cols as f32, rows as f32 / img.rows as f32);
            for c in &self.sel.chosen[first..] {
                if usize::from(c.level) != l {
                    continue;
                }
                let (x, y) = (usize::from(c.corner.x), usize::from(c.corner.y));
                let (m01, m10) = describe::moments(img, &self.disc, x, y);
                let angle = core::fast_atan2(m01 as f32, m10 as f32)?;
                let max_px = self.opts.subpixel_max_px[usize::from(c.ctx)];
                let (dx, dy) = if max_px > 0.0 {
                    subpixel::offset(&img, x, y, max_px)
                } else {
                    (0.0, 0.0)
                };
                let (kx, ky) = if self.opts.pixel_centres {
                    (
                        (x as f32 + dx + 0.5) * sx - 0.5,
                        (y as f32 + dy + 0.5) * sy - 0.5,
                    )
                } else {
                    ((x as f32 + dx) * s, (y as f32 + dy) * s)
                };
                let o = &mut out[usize::from(c.ctx)];
                o.keypoints.push(Keypoint {
                    x: kx,
                    y: ky,
                    octave: c.level,
                    angle,
                    response: f32::from(c.corner.score),
                    size: PATCH_PX * s,
                });
                o.descriptors
                    .push(describe::descriptor(smooth, x, y, angle));
            }
        }
        Ok(())
    }
}

/// The per-context selection's buffers.
#[derive(Default)]
struct Selector {
    level_budget: Vec<usize>,
    spread: Spreader,
    chosen: Vec<Chosen>,
}

impl Selector {
    /// Picks up to `budget` corners of context `ctx` into `chosen`: each level its share
    /// (plus what lower levels could not fill), spread over the level's cells; what is still
    /// missing after the top level is taken from any level's leftovers, bottom up.
    #[allow(clippy::too_many_arguments)]
    fn choose(
        &mut self,
        cands: &mut [[LevelCands; 2]],
        pyr: &Pyramid,
        scales: &[f32],
        opts: &OrbOptions,
        edge: &EdgeTest<'_>,
        ctx: usize,
        budget: usize,
    ) {
        let levels = cands.len();
        grid::level_budgets(budget, levels, opts.scale_factor, &mut self.level_budget);
        let cell = (opts.cell_px.round() as usize).max(1);
        let mut carry = 0usize;
        for pass in 0..2 {
            for (l, lc) in cands.iter_mut().enumerate() {
                let want = if pass == 0 {
                    self.level_budget[l] + carry
                } else {
                    carry
                };
                let sz = pyr.size(l);
                let s = scales[l];
                let chosen = &mut self.chosen;
                let n = self.spread.take(
                    &mut lc[ctx],
                    sz.width as usize,
                    sz.height as usize,
                    cell,
                    opts.cell_cap,
                    opts.oversample,
                    want,
                    |c| edge.clear(f32::from(c.x) * s, f32::from(c.y) * s, s),
                    |corner| {
                        chosen.push(Chosen {
                            ctx: ctx as u8,
                            level: l as u8,
                            corner,
                        })
                    },
                );
                carry = want - n;
            }
            if carry == 0 {
                break;
            }
        }
    }
}

/// The mask-edge test of one context: set at the point and on two rings of radius
/// margin · s and half that around it (outside the image counts as unset).
struct EdgeTest<'a> {
    mask: &'a Plane<'a>,
    ring: &'a [(f32, f32); RING_SAMPLES],
    margin: f32,
}

impl EdgeTest<'_> {
    fn clear(&self, x: f32, y: f32, s: f32) -> bool {
        clear_of_edge(self.ring, self.mask, x, y, self.margin * s)
    }
}

/// `m` itself when continuous, else a continuous copy in `buf` (reused).
fn continuous<'a>(m: &'a Mat, buf: &'a mut Mat) -> opencv::Result<&'a Mat> {
    if m.empty() || m.is_continuous() {
        return Ok(m);
    }
    m.copy_to(buf)?;
    Ok(buf)
}

/// A level pixel that samples no level-0 mask pixel.
const OUTSIDE: u32 = u32::MAX;

/// `map[i]` = round(i · s) for i in 0..n where that is below `limit`, else [`OUTSIDE`] (the
/// rounding [`mask_at`] does; reused buffer).
fn level_map(map: &mut Vec<u32>, n: usize, s: f32, limit: usize) {
    map.clear();
    map.extend((0..n).map(|i| match round_index(i as f32 * s) {
        Some(v) if v < limit => v as u32,
        _ => OUTSIDE,
    }));
}

/// Whether `mask` is set at (x, y) rounded (outside the image counts as unset).
#[inline]
fn mask_at(mask: &Plane<'_>, x: f32, y: f32) -> bool {
    let (Some(c), Some(r)) = (round_index(x), round_index(y)) else {
        return false;
    };
    if c >= mask.cols || r >= mask.rows {
        return false;
    }
    mask.data[r * mask.step + c] != 0
}

/// `v.round()` (half away from zero) as an index, `None` where that is negative or `v` is
/// not a number — without the `roundf` call `f32::round` costs on baseline x86-64. Exact:
/// for |v| < 2²³ the fraction `v − trunc(v)` is exact in f32; beyond, v is an integer.
#[inline]
fn round_index(v: f32) -> Option<usize> {
    // round(v) ≥ 0 ⇔ v > −0.5.
    if v.is_nan() || v <= -0.5 {
        return None;
    }
    // Truncation toward zero (0 for −0.5 < v < 0); saturates for huge v.
    let t = v as u64;
    let frac = v - t as f32;
    Some(t as usize + usize::from(frac >= 0.5))
}

/// Whether `mask` is set at (x, y) and on two rings of radius r and r/2 around it.
fn clear_of_edge(
    ring: &[(f32, f32); RING_SAMPLES],
    mask: &Plane<'_>,
    x: f32,
    y: f32,
    r: f32,
) -> bool {
    if !mask_at(mask, x, y) {
        return false;
    }
    if r < 0.5 {
        return true;
    }
    ring.iter().all(|&(dx, dy)| {
        mask_at(mask, x + dx * r, y + dy * r) && mask_at(mask, x + dx * r * 0.5, y + dy * r * 0.5)
    })
}

impl FeatureExtractor for OrbExtractor {
    fn name(&self) -> &str {
        "orb"
    }

    fn extract(
        &mut self,
        gray: &Mat,
        mask: &Mat,
        budget: usize,
        out: &mut Features,
    ) -> anyhow::Result<()> {
        let mut both = [std::mem::take(out), Features::default()];
        let empty = Mat::default();
        let r = self.extract_contexts(gray, [mask, &empty], [budget, 0], &mut both);
        *out = std::mem::take(&mut both[0]);
        r
    }
}

#[cfg(test)]
mod round_tests {
    use super::round_index;

    #[test]
    fn round_index_is_f32_round() {
        let mut vals = vec![
            -0.5f32,
            -0.49999997,
            -0.0,
            0.0,
            0.49999997,
            0.5,
            1.5,
            2.5,
            1e7 + 0.5,
        ];
        for i in 0..20_000 {
            vals.push(i as f32 * 0.173_205_08);
            vals.push(i as f32 * 1.2 + 0.5);
            vals.push(f32::from_bits(0x3F00_0000 + i));
        }
        for v in vals {
            let want = v.round();
            let want = (want >= 0.0).then_some(want as usize);
            assert_eq!(round_index(v), want, "{v}");
        }
        assert_eq!(round_index(f32::NAN), None);
    }
}
