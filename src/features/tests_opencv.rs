//! The extractor against OpenCV on real photos (KITTI 06 frame 12, 1241×376, and OpenCV's
//! 640×480 marker photo, from ../shared/data): FAST corners, orientations and rBRIEF
//! descriptors bit for bit, and count, spread and repeatability under a known homography,
//! per context, against OpenCV ORB run once per mask (what the extractor replaced).

use super::describe;
use super::fast::{Fast, Simd};
use super::pyramid::{plane, Pyramid};
use super::*;
use opencv::core::{self, KeyPoint, Mat, Point2f, Ptr, Scalar, Vector};
use opencv::features2d::{self, ORB_ScoreType, ORB};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use std::collections::HashMap;

const KITTI: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/kitti/kitti06-12.png"
);
const MARKERS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/aruco/singlemarkersoriginal.jpg"
);
/// A match is right when the homography puts it within this many pixels.
const INLIER_PX: f64 = 3.0;

fn grey(path: &str) -> Option<Mat> {
    if !std::path::Path::new(path).exists() {
        eprintln!("skipped: {path} is missing");
        return None;
    }
    let m = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE).unwrap();
    assert!(!m.empty(), "{path} did not decode");
    Some(m)
}

fn filled(like: &Mat, v: f64) -> Mat {
    Mat::new_rows_cols_with_default(like.rows(), like.cols(), core::CV_8UC1, Scalar::all(v))
        .unwrap()
}

/// OpenCV ORB with the extractor's parameters (FAST score, 8 levels, 1.2, FAST 20).
fn opencv_orb(n: i32) -> Ptr<ORB> {
    ORB::create(n, 1.2, 8, 31, 0, 2, ORB_ScoreType::FAST_SCORE, 31, 20).unwrap()
}

#[test]
fn fast_corners_equal_opencv_fast() {
    let Some(img) = grey(KITTI) else { return };
    let (noise, _, _) = super::bench::test_frame(320).unwrap();
    for (name, im) in [("kitti", &img), ("noise", &noise)] {
        let mask = filled(im, 255.0);
        let border = 19;
        let mut mine = Vec::new();
        Fast::default().detect(
            plane(im).unwrap(),
            plane(&mask).unwrap(),
            border,
            20,
            |x, y, s| mine.push((y, x, s)),
        );
        let mut kps = Vector::<KeyPoint>::new();
        features2d::fast(im, &mut kps, 20, true).unwrap();
        let (w, h) = (im.cols() as usize, im.rows() as usize);
        let mut theirs: Vec<(usize, usize, u8)> = kps
            .iter()
            .map(|k| (k.pt().y as usize, k.pt().x as usize, k.response() as u8))
            .filter(|&(y, x, _)| x >= border && x < w - border && y >= border && y < h - border)
            .collect();
        theirs.sort_unstable();
        assert!(mine.len() > 1000, "{name}: only {} corners", mine.len());
        assert_eq!(
            mine, theirs,
            "{name}: FAST corners or scores differ from OpenCV's"
        );
        // Every instruction set, and a mask with holes, give the same corners where it is set.
        let mut holes = mask.clone();
        for y in 0..im.rows() {
            for x in 0..im.cols() {
                if (x / 7 + y / 5) % 3 == 0 {
                    *holes.at_2d_mut::<u8>(y, x).unwrap() = 0;
                }
            }
        }
        let mut runs = Vec::new();
        for simd in [Simd::Scalar, Simd::Sse2, Simd::Best] {
            let mut got = Vec::new();
            Fast::with_simd(simd).detect(
                plane(im).unwrap(),
                plane(&holes).unwrap(),
                border,
                20,
                |x, y, s| got.push((y, x, s)),
            );
            runs.push(got);
        }
        assert!(
            runs.windows(2).all(|w| w[0] == w[1]),
            "{name}: instruction sets disagree"
        );
        let inside =
            |&(y, x, _): &(usize, usize, u8)| *holes.at_2d::<u8>(y as i32, x as i32).unwrap() != 0;
        assert!(
            runs[0].iter().all(inside),
            "{name}: a corner where the mask is unset"
        );
    }
}

#[test]
fn orientations_and_descriptors_equal_opencv_orb() {
    let Some(img) = grey(KITTI) else { return };
    let full = filled(&img, 255.0);
    let mut ex = OrbExtractor::new(&OrbOptions::default()).unwrap();
    let mut f = Features::default();
    ex.extract(&img, &full, 1500, &mut f).unwrap();
    assert!(f.len() >= 1400, "{} features", f.len());

    // Orientation: OpenCV ORB's keypoints at the same level and position carry the same angle.
    let mut orb = opencv_orb(200_000);
    let mut cv_kps = Vector::<KeyPoint>::new();
    orb.detect(&img, &mut cv_kps, &core::no_array()).unwrap();
    let by_pos: HashMap<(i32, u32, u32), f32> = cv_kps
        .iter()
        .map(|k| {
            (
                (k.octave(), k.pt().x.to_bits(), k.pt().y.to_bits()),
                k.angle(),
            )
        })
        .collect();
    let (mut found, mut same) = (0, 0);
    for k in &f.keypoints {
        if let Some(&a) = by_pos.get(&(i32::from(k.octave), k.x.to_bits(), k.y.to_bits())) {
            found += 1;
            same += usize::from((a - k.angle).abs() < 1e-3);
        }
    }
    assert!(
        found * 2 > f.len(),
        "only {found} of {} found in OpenCV's",
        f.len()
    );
    assert_eq!(same, found, "angles differ from OpenCV's");

    // Descriptors: OpenCV ORB's compute on the same keypoints. Its smoothing runs on a
    // sub-matrix of its bordered pyramid, which takes OpenCV's generic (not the bit-exact)
    // Gaussian; fed that smoothing, the pattern and the rotation give the same bits, and the
    // extractor's own (bit-exact) smoothing changes a fraction of a bit per descriptor.
    let mut kv = Vector::<KeyPoint>::new();
    for (i, k) in f.keypoints.iter().enumerate() {
        let kp = KeyPoint::new_point(
            Point2f::new(k.x, k.y),
            k.size,
            k.angle,
            k.response,
            i32::from(k.octave),
            i as i32,
        )
        .unwrap();
        kv.push(kp);
    }
    let mut desc = Mat::default();
    orb.compute(&img, &mut kv, &mut desc).unwrap();
    assert!(
        kv.len() * 10 >= f.len() * 8,
        "OpenCV kept {} of {}",
        kv.len(),
        f.len()
    );
    let scales: Vec<f32> = (0..8).map(|l| 1.2f64.powf(f64::from(l)) as f32).collect();
    let mut pyr = Pyramid::default();
    pyr.build(&img, &full, &scales).unwrap();
    let smooth: Vec<Mat> = (0..8)
        .map(|l| opencv_orb_smoothing(pyr.image(&img, l)))
        .collect();
    let (mut equal, mut same_as_mine, mut bits) = (0usize, 0usize, 0u32);
    for (r, kp) in kv.iter().enumerate() {
        let mut d: Descriptor = [0; DESCRIPTOR_BYTES];
        d.copy_from_slice(desc.at_row::<u8>(r as i32).unwrap());
        let k = f.keypoints[kp.class_id() as usize];
        let l = usize::from(k.octave);
        let (x, y) = (
            (k.x / scales[l]).round() as usize,
            (k.y / scales[l]).round() as usize,
        );
        let theirs_way = describe::descriptor(plane(&smooth[l]).unwrap(), x, y, k.angle);
        equal += usize::from(theirs_way == d);
        let h = hamming(&d, &f.descriptors[kp.class_id() as usize]);
        same_as_mine += usize::from(h == 0);
        bits += h;
    }
    assert_eq!(equal, kv.len(), "descriptors differ from OpenCV's");
    let n = kv.len();
    println!("own smoothing: {same_as_mine} of {n} descriptors identical to OpenCV's, {bits} bits differ");
    assert!(same_as_mine * 2 >= n, "{same_as_mine} of {n} identical");
    assert!(
        bits as usize <= n,
        "{bits} bits differ over {n} descriptors"
    );
}

/// A level smoothed as OpenCV ORB does: inside a 31-px reflected border, as a sub-matrix.
fn opencv_orb_smoothing(level: &Mat) -> Mat {
    let b = 31;
    let mut big = Mat::default();
    core::copy_make_border(
        level,
        &mut big,
        b,
        b,
        b,
        b,
        core::BORDER_REFLECT_101,
        Scalar::all(0.0),
    )
    .unwrap();
    let mut out = big.try_clone().unwrap();
    let r = core::Rect::new(b, b, level.cols(), level.rows());
    {
        let src = Mat::roi(&big, r).unwrap();
        let mut dst = Mat::roi_mut(&mut out, r).unwrap();
        imgproc::gaussian_blur(
            &src,
            &mut dst,
            core::Size::new(7, 7),
            2.0,
            2.0,
            core::BORDER_REFLECT_101,
        )
        .unwrap();
    }
    Mat::roi(&out, r).unwrap().try_clone().unwrap()
}

/// The known warp of a `w` × `h` image: rotation by 4° and scale 0.92 about the centre, then
/// a (9, −6) px shift.
fn warp(w: i32, h: i32) -> [[f64; 3]; 3] {
    let (a, s) = (4f64.to_radians(), 0.92);
    let (c, n) = (s * a.cos(), s * a.sin());
    let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
    // x' = R·(x − centre) + centre + shift.
    [
        [c, -n, cx - (c * cx - n * cy) + 9.0],
        [n, c, cy - (n * cx + c * cy) - 6.0],
        [0.0, 0.0, 1.0],
    ]
}

fn apply(h: &[[f64; 3]; 3], x: f64, y: f64) -> (f64, f64) {
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    (
        (h[0][0] * x + h[0][1] * y + h[0][2]) / w,
        (h[1][0] * x + h[1][1] * y + h[1][2]) / w,
    )
}

fn warped(m: &Mat, h: &[[f64; 3]; 3], nearest: bool) -> Mat {
    let hm = Mat::from_slice_2d(h).unwrap();
    let mut out = Mat::default();
    let flags = if nearest {
        imgproc::INTER_NEAREST
    } else {
        imgproc::INTER_LINEAR
    };
    imgproc::warp_perspective(
        m,
        &mut out,
        &hm,
        m.size().unwrap(),
        flags,
        core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )
    .unwrap();
    out
}

/// Masks of the two contexts: a "window" disc (extra) and the rest (intra), inside `valid`.
fn context_masks(img: &Mat, valid: &Mat) -> (Mat, Mat) {
    let mut extra = filled(img, 0.0);
    let (w, h) = (img.cols(), img.rows());
    imgproc::circle(
        &mut extra,
        core::Point::new(w / 2, h / 3),
        h / 2,
        Scalar::all(255.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    let mut intra = Mat::default();
    core::bitwise_not_def(&extra, &mut intra).unwrap();
    let (mut i2, mut e2) = (Mat::default(), Mat::default());
    core::bitwise_and_def(&intra, valid, &mut i2).unwrap();
    core::bitwise_and_def(&extra, valid, &mut e2).unwrap();
    (i2, e2)
}

/// Fraction of `a`'s features whose mutual ratio-test match in `b` lands within
/// [`INLIER_PX`] of where `h` puts them.
fn inlier_rate(a: &Features, b: &Features, h: &[[f64; 3]; 3]) -> f64 {
    let mut m = Matcher::new(MatchOptions::default());
    let mut ms = Vec::new();
    m.match_sets(&a.descriptors, &b.descriptors, &mut ms);
    let good = ms
        .iter()
        .filter(|m| {
            let (p, q) = (a.keypoints[m.query as usize], b.keypoints[m.train as usize]);
            let (x, y) = apply(h, f64::from(p.x), f64::from(p.y));
            (x - f64::from(q.x)).hypot(y - f64::from(q.y)) < INLIER_PX
        })
        .count();
    good as f64 / a.len().max(1) as f64
}

/// Grid cells (`cell` px) holding at least one feature.
fn cells_covered(f: &Features, cell: f32) -> usize {
    let mut set: Vec<(i32, i32)> = f
        .keypoints
        .iter()
        .map(|k| ((k.x / cell) as i32, (k.y / cell) as i32))
        .collect();
    set.sort_unstable();
    set.dedup();
    set.len()
}

/// OpenCV ORB on one mask, as [`Features`].
fn opencv_features(img: &Mat, mask: &Mat, n: i32) -> Features {
    let mut orb = opencv_orb(n);
    let mut kps = Vector::<KeyPoint>::new();
    let mut desc = Mat::default();
    orb.detect_and_compute(img, mask, &mut kps, &mut desc, false)
        .unwrap();
    let mut f = Features::default();
    for (r, k) in kps.iter().enumerate() {
        let mut d: Descriptor = [0; DESCRIPTOR_BYTES];
        d.copy_from_slice(desc.at_row::<u8>(r as i32).unwrap());
        f.keypoints.push(Keypoint {
            x: k.pt().x,
            y: k.pt().y,
            octave: k.octave().clamp(0, 255) as u8,
            angle: k.angle(),
            response: k.response(),
            size: k.size(),
        });
        f.descriptors.push(d);
    }
    f
}

#[test]
fn count_spread_and_repeatability_hold_against_opencv_orb() {
    for path in [KITTI, MARKERS] {
        let Some(img) = grey(path) else { return };
        let h = warp(img.cols(), img.rows());
        let moved = warped(&img, &h, false);
        let valid = warped(&filled(&img, 255.0), &h, true);
        let (i1, e1) = context_masks(&img, &filled(&img, 255.0));
        let (i2, e2) = context_masks(&moved, &valid);
        let budget = 500;
        let mut ex = OrbExtractor::new(&OrbOptions::default()).unwrap();
        let mut a = [Features::default(), Features::default()];
        let mut b = [Features::default(), Features::default()];
        ex.extract_contexts(&img, [&i1, &e1], [budget, budget], &mut a)
            .unwrap();
        ex.extract_contexts(&moved, [&i2, &e2], [budget, budget], &mut b)
            .unwrap();
        let cell = img.cols().min(img.rows()) as f32 / 8.0;
        let mut failures = Vec::new();
        for (c, (m1, m2)) in [(&i1, &i2), (&e1, &e2)].into_iter().enumerate() {
            let ca = opencv_features(&img, m1, budget as i32);
            let cb = opencv_features(&moved, m2, budget as i32);
            let (mine, theirs) = (inlier_rate(&a[c], &b[c], &h), inlier_rate(&ca, &cb, &h));
            let (sm, st) = (cells_covered(&a[c], cell), cells_covered(&ca, cell));
            println!(
                "{path} context {c}: features {} vs OpenCV {}; cells {sm} vs {st}; \
                 inlier rate {mine:.3} vs {theirs:.3}",
                a[c].len(),
                ca.len()
            );
            if a[c].len() * 100 < ca.len().min(budget) * 95 {
                failures.push(format!(
                    "context {c}: {} features, OpenCV {}",
                    a[c].len(),
                    ca.len()
                ));
            }
            if sm < st {
                failures.push(format!("context {c}: {sm} cells covered, OpenCV {st}"));
            }
            if mine < 0.9 * theirs {
                failures.push(format!(
                    "context {c}: inlier rate {mine:.3}, OpenCV {theirs:.3}"
                ));
            }
        }
        assert!(failures.is_empty(), "{path}: {failures:?}");
    }
}

#[test]
fn deterministic_and_same_result_for_a_roi_input() {
    let Some(img) = grey(MARKERS) else { return };
    let (i1, e1) = context_masks(&img, &filled(&img, 255.0));
    let mut ex = OrbExtractor::new(&OrbOptions::default()).unwrap();
    let mut a = [Features::default(), Features::default()];
    let mut b = [Features::default(), Features::default()];
    ex.extract_contexts(&img, [&i1, &e1], [300, 300], &mut a)
        .unwrap();
    // A fresh extractor, and the same frame as a non-continuous view into a larger one.
    let mut big = Mat::default(); // the frame with 8 px either side
    core::copy_make_border(
        &img,
        &mut big,
        0,
        0,
        8,
        8,
        core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )
    .unwrap();
    let step = big.step1(0).unwrap();
    let start = big.ptr_mut(0).unwrap().wrapping_add(8);
    // SAFETY: a header over `big`'s rows from column 8, `img.cols()` wide; `big` outlives it.
    let roi = unsafe {
        Mat::new_rows_cols_with_data_unsafe(
            img.rows(),
            img.cols(),
            core::CV_8UC1,
            start.cast(),
            step,
        )
    }
    .unwrap();
    assert!(!roi.is_continuous(), "the view is not continuous");
    let mut ex2 = OrbExtractor::new(&OrbOptions::default()).unwrap();
    ex2.extract_contexts(&roi, [&i1, &e1], [300, 300], &mut b)
        .unwrap();
    for c in 0..2 {
        assert!(!a[c].is_empty());
        assert_eq!(a[c].keypoints, b[c].keypoints, "context {c}");
        assert_eq!(a[c].descriptors, b[c].descriptors, "context {c}");
    }
}
