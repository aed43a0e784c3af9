//! Perceptual fidelity of the rendered overlays, as the paper's table: mean ± std per overlay
//! kind, over the frames with that overlay, of NIQE of the frame with overlays (no reference,
//! [`super::niqe`]) and LPIPS between the frame with and without overlays (an ONNX LPIPS
//! model, run with ONNX Runtime loaded from a given library, only when one is given).
//!
//! The frames with overlays are read from the run's rendered frames
//! (`RUN/rendered/NNNNNN.png` by default); the frames without are the drive's own.

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{core, imgproc};
use std::path::Path;

/// File name of the LPIPS model inside the models folder. Inputs: two `1×3×H×W` float RGB
/// images in [−1, 1]; output: the distance (any shape, averaged).
pub const LPIPS_MODEL: &str = "lpips.onnx";
/// Side (px) the frames are resized to for LPIPS when the model's input size is dynamic.
pub const LPIPS_DEFAULT_SIDE: usize = 256;

/// Converts a BGR or grey `Mat` to a row-major grey `f64` buffer (OpenCV's BGR→grey weights).
pub fn grey_f64(img: &Mat, grey: &mut Mat, out: &mut Vec<f64>) -> Result<(usize, usize), String> {
    let src = if img.channels() == 3 {
        imgproc::cvt_color_def(img, grey, imgproc::COLOR_BGR2GRAY).map_err(|e| e.to_string())?;
        &*grey
    } else {
        img
    };
    if src.typ() != core::CV_8UC1 {
        return Err(format!(
            "expected an 8-bit image, found OpenCV type {}",
            src.typ()
        ));
    }
    out.clear();
    for r in 0..src.rows() {
        out.extend(
            src.at_row::<u8>(r)
                .map_err(|e| e.to_string())?
                .iter()
                .map(|&v| v as f64),
        );
    }
    Ok((src.cols() as usize, src.rows() as usize))
}

/// An LPIPS network in ONNX Runtime.
pub struct Lpips {
    session: ort::session::Session,
    side: (usize, usize),
}

impl Lpips {
    /// Loads `models/lpips.onnx` with ONNX Runtime from `dylib`; `Err` names what is missing.
    pub fn load(models: &Path, dylib: Option<&Path>) -> Result<Lpips, String> {
        let model = models.join(LPIPS_MODEL);
        if !model.is_file() {
            return Err(format!(
                "{}: missing (an ONNX LPIPS model is needed)",
                model.display()
            ));
        }
        // One ONNX Runtime environment per process (ORT allows no second one): the models
        // room owns it, and its library search (config, ORT_DYLIB_PATH, .venv) is reused.
        let cfg = crate::models::ModelsConfig {
            ort_library: dylib.map(Path::to_path_buf),
            ..Default::default()
        };
        let env = crate::models::session::environment(&cfg).map_err(|e| format!("{e:#}"))?;
        let session = ort::session::Session::builder(&env)
            .and_then(|mut b| b.commit_from_file(&model))
            .map_err(|e| format!("{}: {e}", model.display()))?;
        if session.inputs().len() != 2 {
            return Err(format!(
                "{}: expected 2 inputs (image with, image without overlays), found {}",
                model.display(),
                session.inputs().len()
            ));
        }
        let shape: Vec<i64> = session.inputs()[0]
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .unwrap_or_default();
        let side = if shape.len() == 4 && shape[2] > 0 && shape[3] > 0 {
            (shape[3] as usize, shape[2] as usize)
        } else {
            (LPIPS_DEFAULT_SIDE, LPIPS_DEFAULT_SIDE)
        };
        Ok(Lpips { session, side })
    }

    fn tensor(&self, bgr: &Mat) -> Result<ort::value::Tensor<f32>, String> {
        let (w, h) = self.side;
        let mut small = Mat::default();
        imgproc::resize(
            bgr,
            &mut small,
            Size::new(w as i32, h as i32),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )
        .map_err(|e| e.to_string())?;
        let mut data = vec![0f32; 3 * w * h];
        for y in 0..h {
            let row = small
                .at_row::<core::Vec3b>(y as i32)
                .map_err(|e| e.to_string())?;
            for (x, px) in row.iter().enumerate() {
                for c in 0..3 {
                    // BGR → RGB planes, [0, 255] → [−1, 1].
                    data[c * w * h + y * w + x] = px[2 - c] as f32 / 127.5 - 1.0;
                }
            }
        }
        ort::value::Tensor::from_array(([1usize, 3, h, w], data)).map_err(|e| e.to_string())
    }

    /// LPIPS distance between two BGR frames of the same size.
    pub fn distance(&mut self, a: &Mat, b: &Mat) -> Result<f64, String> {
        let (ta, tb) = (self.tensor(a)?, self.tensor(b)?);
        let out = self
            .session
            .run(ort::inputs![ta, tb])
            .map_err(|e| format!("LPIPS run: {e}"))?;
        let (_, v) = out[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| format!("LPIPS output: {e}"))?;
        if v.is_empty() {
            return Err("LPIPS output is empty".into());
        }
        Ok(v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, CV_8UC3};

    #[test]
    fn lpips_runs_an_onnx_model_with_two_image_inputs() {
        let Ok(lib) = crate::models::session::find_library(&Default::default()) else {
            eprintln!("skipped: no libonnxruntime.so (set ORT_DYLIB_PATH or run scripts/setup)");
            return;
        };
        // A stand-in with LPIPS's interface: mean |in0 − in1| (testdata/make_lpips_stub.py).
        let stub = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/eval/testdata/lpips_stub");
        let mut l = Lpips::load(&stub, Some(&lib)).unwrap();
        let a =
            Mat::new_rows_cols_with_default(100, 120, CV_8UC3, Scalar::new(0.0, 127.5, 255.0, 0.0))
                .unwrap();
        let b = Mat::new_rows_cols_with_default(
            100,
            120,
            CV_8UC3,
            Scalar::new(255.0, 127.5, 255.0, 0.0),
        )
        .unwrap();
        // Channel B differs by 255 → 2.0 in [−1, 1]; the mean over three channels is 2/3.
        let d = l.distance(&a, &b).unwrap();
        assert!((d - 2.0 / 3.0).abs() < 1e-3, "{d}");
        assert!(l.distance(&a, &a).unwrap().abs() < 1e-6);
        match Lpips::load(Path::new("/nonexistent"), Some(&lib)) {
            Err(e) => assert!(e.contains("lpips.onnx"), "{e}"),
            Ok(_) => panic!("a missing model must be an error"),
        }
    }
}
