//! Timing of Alg. 2 (`seer-var bench` and `benches/perception.rs` call it): a square frame
//! of metric depth with a near cabin, a far window, unknown pixels and a dynamic blob,
//! quantised once, then split repeatedly on one thread; median over the iterations.

use super::context::{ContextOptions, ContextSplitter, Split};
use super::depth::{DepthKind, DepthMap};
use super::quantize::{DepthBinning, DepthQuantizer, QuantizedDepth};
use opencv::core::{self, Mat, Point, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use std::time::Instant;

/// A timing figure, milliseconds per frame.
#[derive(Clone, Copy, Debug)]
pub struct SplitBench {
    /// Alg. 2 alone (histogram, thresholds, both masks), median.
    pub split_median_ms: f64,
    /// Quantisation of a metric map (depth stage), median.
    pub quantize_median_ms: f64,
}

/// A `size²` metric depth map (cabin 0.5–1.5 m, a window disc at 8–40 m, an unknown strip)
/// and a dynamic blob.
pub fn test_depth(size: i32) -> opencv::Result<(DepthMap, Mat)> {
    let mut v = Mat::new_rows_cols_with_default(size, size, core::CV_32FC1, Scalar::all(0.0))?;
    for r in 0..size {
        let row = v.at_row_mut::<f32>(r)?;
        for (c, z) in row.iter_mut().enumerate() {
            let (x, y) = (c as f32 / size as f32 - 0.5, r as f32 / size as f32 - 0.4);
            *z = if x * x + y * y < 0.09 {
                8.0 + 32.0 * (1.0 - y - 0.1).clamp(0.0, 1.0)
            } else {
                0.5 + (x + 0.5)
            };
        }
    }
    imgproc::rectangle(
        &mut v,
        core::Rect::new(0, size - size / 20, size, size / 20),
        Scalar::all(0.0),
        -1,
        imgproc::LINE_8,
        0,
    )?;
    let mut dynm = Mat::new_rows_cols_with_default(size, size, core::CV_8UC1, Scalar::all(0.0))?;
    imgproc::circle(
        &mut dynm,
        Point::new(size / 5, size * 3 / 4),
        size / 10,
        Scalar::all(255.0),
        -1,
        imgproc::LINE_8,
        0,
    )?;
    Ok((
        DepthMap {
            values: v,
            kind: DepthKind::Metric,
        },
        dynm,
    ))
}

/// Times quantisation and Alg. 2 on a `size²` frame, `iters` times, on the caller's OpenCV threads (benches: one).
pub fn bench_split(size: i32, iters: usize) -> anyhow::Result<SplitBench> {
    let (d, dynm) = test_depth(size)?;
    let quant = DepthQuantizer::new(DepthBinning::default()).map_err(anyhow::Error::msg)?;
    let mut q = QuantizedDepth::default();
    let mut splitter = ContextSplitter::new(&ContextOptions::default())?;
    let mut out = Split::default();
    quant.quantize(&d, &mut q)?;
    splitter.split_quantized(&q, &dynm, &mut out)?;
    let median = |mut t: Vec<f64>| {
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    let (mut ts, mut tq) = (Vec::new(), Vec::new());
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        quant.quantize(&d, &mut q)?;
        tq.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        splitter.split_quantized(&q, &dynm, &mut out)?;
        ts.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(SplitBench {
        split_median_ms: median(ts),
        quantize_median_ms: median(tq),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::context::SplitOutcome;

    #[test]
    fn bench_frame_splits_into_cabin_and_window() {
        let (d, dynm) = test_depth(200).unwrap();
        let mut s = ContextSplitter::new(&ContextOptions::default()).unwrap();
        let mut out = Split::default();
        assert_eq!(
            s.split(&d, &dynm, &mut out).unwrap(),
            SplitOutcome::TwoPeaks
        );
        let (ni, ne) = (
            core::count_non_zero(&out.intra).unwrap(),
            core::count_non_zero(&out.extra).unwrap(),
        );
        // Window disc r = 0.3·200 → ≈ 11 300 px; the rest minus the strip and the blob is cabin.
        assert!((10_500..12_000).contains(&ne), "extra {ne}");
        assert!((20_000..28_000).contains(&ni), "intra {ni}");
        assert!(bench_split(64, 2).is_ok());
    }
}
