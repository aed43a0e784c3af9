//! Masked ORB on a textured frame: budgets, masks with margins, spread, matching.

use super::bench::test_frame;
use super::*;
use opencv::core::{self, Mat, Scalar};
use opencv::prelude::*;

fn mask_distance_ok(mask: &Mat, k: &Keypoint, r: f32) -> bool {
    let (x0, y0) = (k.x.round() as i32, k.y.round() as i32);
    let ri = r.floor() as i32;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if ((dx * dx + dy * dy) as f32) > r * r {
                continue;
            }
            let (x, y) = (x0 + dx, y0 + dy);
            if x < 0
                || y < 0
                || x >= mask.cols()
                || y >= mask.rows()
                || *mask.at_2d::<u8>(y, x).unwrap() == 0
            {
                return false;
            }
        }
    }
    true
}

/// Both contexts of the test frame with budgets 400 (cabin) and 300 (exterior), each
/// asserted to nearly fill its budget without exceeding it.
fn extract_400_300(opts: &OrbOptions, gray: &Mat, intra: &Mat, extra: &Mat) -> [Features; 2] {
    let mut ex = OrbExtractor::new(opts).unwrap();
    let mut out = [Features::default(), Features::default()];
    ex.extract_contexts(gray, [intra, extra], [400, 300], &mut out)
        .unwrap();
    for (c, budget) in [(0, 400), (1, 300)] {
        let n = out[c].len();
        assert!(
            n > budget - 100 && n <= budget,
            "context {c}: {n} of {budget}"
        );
    }
    out
}

#[test]
fn both_contexts_keep_budget_and_stay_off_mask_edges() {
    let (gray, intra, extra) = test_frame(480).unwrap();
    let opts = OrbOptions::default();
    let out = extract_400_300(&opts, &gray, &intra, &extra);
    for (c, m) in [&intra, &extra].into_iter().enumerate() {
        assert_eq!(out[c].keypoints.len(), out[c].descriptors.len());
        let mut bad = 0;
        for k in &out[c].keypoints {
            // Inside the mask and clear of its edge by (nearly) the margin at its level.
            let r = opts.edge_margin_px * opts.scale_factor.powi(i32::from(k.octave)) * 0.7;
            bad += usize::from(!mask_distance_ok(m, k, r));
        }
        assert_eq!(
            bad, 0,
            "context {c}: {bad} keypoints near or across the mask edge"
        );
        assert!(
            out[c].keypoints.iter().any(|k| k.octave > 0),
            "context {c}: pyramid unused"
        );
    }
    // Spread: the 8×8 grid cells of the cabin region nearly all get features.
    let mut cells = [[0usize; 8]; 8];
    for k in &out[0].keypoints {
        cells[(k.y / 60.0) as usize][(k.x / 60.0) as usize] += 1;
    }
    let occupied = cells.iter().flatten().filter(|&&n| n > 0).count();
    assert!(
        occupied >= 44,
        "only {occupied} of 64 cells hold cabin features"
    );
    let max_cell = cells.iter().flatten().copied().max().unwrap_or(0);
    assert!(
        max_cell < 40,
        "a cell holds {max_cell} features: not spread"
    );
}

#[test]
fn a_context_takes_its_features_from_its_own_levels() {
    // The cabin on the lowest 3 levels, the exterior on all 8: each keeps its budget, the
    // cabin's keypoints all come from levels 0–2 and the exterior still uses the upper ones.
    let (gray, intra, extra) = test_frame(480).unwrap();
    let opts = OrbOptions {
        context_levels: [3, 0],
        ..OrbOptions::default()
    };
    let ex = OrbExtractor::new(&opts).unwrap();
    assert_eq!((ex.context_levels(0), ex.context_levels(1)), (3, 8));
    let out = extract_400_300(&opts, &gray, &intra, &extra);
    let top = |f: &Features| f.keypoints.iter().map(|k| k.octave).max().unwrap_or(0);
    assert_eq!(top(&out[0]), 2, "cabin keypoints beyond its 3 levels");
    assert!(top(&out[1]) >= 5, "exterior kept to level {}", top(&out[1]));
    // Level 0 gets a larger share when fewer levels split the budget.
    let l0 = out[0].keypoints.iter().filter(|k| k.octave == 0).count();
    assert!(
        l0 * 3 > out[0].len(),
        "level 0 holds {l0} of {}",
        out[0].len()
    );
    // More levels for a context than the pyramid has is refused, naming the key.
    let bad = OrbOptions {
        context_levels: [9, 0],
        ..OrbOptions::default()
    };
    assert!(OrbExtractor::new(&bad)
        .err()
        .is_some_and(|e| e.to_string().contains("context_levels")));
}

#[test]
fn single_mask_trait_call_and_empty_masks() {
    let (gray, intra, _) = test_frame(240).unwrap();
    let mut ex = OrbExtractor::new(&OrbOptions::default()).unwrap();
    let mut f = Features::default();
    ex.extract(&gray, &intra, 150, &mut f).unwrap();
    assert!(!f.is_empty() && f.len() <= 150);
    let zero = Mat::new_rows_cols_with_default(240, 240, core::CV_8UC1, Scalar::all(0.0)).unwrap();
    ex.extract(&gray, &zero, 150, &mut f).unwrap();
    assert!(f.is_empty(), "an empty mask gives no features");
    // Black frame: no corners, no error.
    let black = Mat::new_rows_cols_with_default(240, 240, core::CV_8UC1, Scalar::all(0.0)).unwrap();
    ex.extract(&black, &intra, 150, &mut f).unwrap();
    assert!(f.is_empty());
    // Wrong type is an error naming what is wrong.
    let bgr = Mat::new_rows_cols_with_default(240, 240, core::CV_8UC3, Scalar::all(0.0)).unwrap();
    assert!(ex
        .extract(&bgr, &intra, 150, &mut f)
        .unwrap_err()
        .to_string()
        .contains("CV_8UC1"));
}

/// Features of two frames under one mask (`budget` each) and their descriptor matches.
fn extract_and_match(
    opts: &OrbOptions,
    a: &Mat,
    b: &Mat,
    mask: &Mat,
    budget: usize,
) -> (Features, Features, Vec<DescriptorMatch>) {
    let mut ex = OrbExtractor::new(opts).unwrap();
    let (mut fa, mut fb) = (Features::default(), Features::default());
    ex.extract(a, mask, budget, &mut fa).unwrap();
    ex.extract(b, mask, budget, &mut fb).unwrap();
    let mut ms = Vec::new();
    Matcher::new(MatchOptions::default()).match_sets(&fa.descriptors, &fb.descriptors, &mut ms);
    (fa, fb, ms)
}

#[test]
fn features_match_across_a_shift() {
    let (gray, intra, _) = test_frame(320).unwrap();
    // The same texture shifted by (5, 3) px.
    let m = Mat::from_slice_2d(&[[1.0f64, 0.0, 5.0], [0.0, 1.0, 3.0]]).unwrap();
    let mut moved = Mat::default();
    opencv::imgproc::warp_affine_def(&gray, &mut moved, &m, gray.size().unwrap()).unwrap();
    let (a, b, ms) = extract_and_match(&OrbOptions::default(), &gray, &moved, &intra, 300);
    assert!(ms.len() > 100, "{} matches", ms.len());
    let good = ms
        .iter()
        .filter(|m| {
            let (p, q) = (a.keypoints[m.query as usize], b.keypoints[m.train as usize]);
            (q.x - p.x - 5.0).abs() < 2.0 && (q.y - p.y - 3.0).abs() < 2.0
        })
        .count();
    assert!(
        good * 100 >= ms.len() * 95,
        "{good} of {} matches are right",
        ms.len()
    );
}

/// Side of the sub-pixel test frames, pixels.
const RECT_FRAME_PX: usize = 480;

/// A [`RECT_FRAME_PX`]² frame of 300 random axis-aligned rectangles of 10–50 px (the
/// corners of the synthetic drives' textures), each pixel the area-weighted mean of what
/// covers it (as a camera integrates light), zoomed by `zoom` about the centre and moved by
/// `shift` px.
fn rect_frame(shift: (f64, f64), zoom: f64) -> Mat {
    let size = RECT_FRAME_PX;
    let c = size as f64 / 2.0;
    let mut img = vec![128.0f64; size * size];
    let mut rng = crate::synth::rng::SplitMix64::new(12345);
    // The share of pixel [i, i + 1) that [a, b) covers.
    let cover = |i: usize, a: f64, b: f64| (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0);
    for _ in 0..300 {
        let (w, h) = (rng.range(10.0, 50.0), rng.range(10.0, 50.0));
        let (w, h) = (w * zoom, h * zoom);
        let (x0, y0) = (
            c + zoom * (rng.range(0.0, size as f64) - c) + shift.0,
            c + zoom * (rng.range(0.0, size as f64) - c) + shift.1,
        );
        let level = rng.range(0.0, 255.0);
        let (x1, y1) = (x0 + w, y0 + h);
        let xs = (x0.floor().max(0.0) as usize)..(x1.ceil().min(size as f64) as usize);
        for y in (y0.floor().max(0.0) as usize)..(y1.ceil().min(size as f64) as usize) {
            let cy = cover(y, y0, y1);
            for x in xs.clone() {
                let c = cy * cover(x, x0, x1);
                let v = &mut img[y * size + x];
                *v += c * (level - *v);
            }
        }
    }
    let bytes: Vec<u8> = img
        .iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect();
    Mat::new_rows_cols_with_data(size as i32, size as i32, &bytes)
        .unwrap()
        .try_clone()
        .unwrap()
}

/// RMS error (level-0 px) of matched keypoints' displacement against a sub-pixel shift of
/// the frame, with the given options.
fn shift_error(opts: &OrbOptions, shift: (f64, f64), zoom: f64) -> (f64, usize) {
    let c = RECT_FRAME_PX as f64 / 2.0;
    let (_, intra, _) = test_frame(RECT_FRAME_PX as i32).unwrap();
    let (gray, moved) = (rect_frame((0.0, 0.0), 1.0), rect_frame(shift, zoom));
    let (a, b, ms) = extract_and_match(opts, &gray, &moved, &intra, 500);
    let (mut se, mut n) = (0.0, 0);
    for m in &ms {
        let (p, q) = (a.keypoints[m.query as usize], b.keypoints[m.train as usize]);
        if p.octave != q.octave {
            continue;
        }
        let (ex_, ey) = (
            f64::from(q.x) - (c + zoom * (f64::from(p.x) - c) + shift.0),
            f64::from(q.y) - (c + zoom * (f64::from(p.y) - c) + shift.1),
        );
        // A wrong match, not a localisation error.
        if ex_.abs() > 3.0 || ey.abs() > 3.0 {
            continue;
        }
        se += ex_ * ex_ + ey * ey;
        n += 1;
    }
    ((se / n.max(1) as f64).sqrt(), n)
}

/// A frame moved by a fraction of a pixel: refined keypoints (`OrbOptions::subpixel_max_px`,
/// `pixel_centres`) move with it; FAST's integer ones jump by whole level pixels. An
/// out-of-range bound is refused.
#[test]
fn subpixel_keypoints_follow_a_subpixel_shift() {
    let shift = (0.37, 0.61);
    let refined = OrbOptions {
        subpixel_max_px: [super::subpixel::MAX_OFFSET; 2],
        pixel_centres: true,
        ..OrbOptions::default()
    };
    let off = shift_error(&OrbOptions::default(), shift, 1.0);
    let on = shift_error(&refined, shift, 1.0);
    let zoom_off = shift_error(&OrbOptions::default(), shift, 1.06);
    let zoom_on = shift_error(&refined, shift, 1.06);
    // Measured: 1.03 px with FAST's integer positions (±0.5 level px, 1.8 px at level 7),
    // 0.34 px refined (362 / 360 matches); with a 6 % zoom as well 1.10 / 0.45 px.
    assert!(off.1 >= 200 && on.1 >= 200, "matches: {} / {}", off.1, on.1);
    let bad = OrbOptions {
        subpixel_max_px: [0.0, 4.0],
        ..OrbOptions::default()
    };
    assert!(bad.validate().unwrap_err().contains("subpixel_max_px"));
    assert!(
        on.0 <= 0.5 && on.0 * 2.0 <= off.0,
        "RMS displacement error {:.2} px refined, {:.2} px on the integer grid",
        on.0,
        off.0
    );
    assert!(
        zoom_on.0 <= 0.6 && zoom_on.0 * 1.8 <= zoom_off.0,
        "with a 6 % zoom: {:.2} px refined, {:.2} px on the integer grid",
        zoom_on.0,
        zoom_off.0
    );
}
