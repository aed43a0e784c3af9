//! `[models]`: where the ONNX model files are and how ONNX Runtime runs them.
//!
//! Every model is optional: the default config names none, and the model-free pipeline never
//! loads ONNX Runtime. A role is enabled by naming its file, relative to `dir`:
//!
//! ```toml
//! [models]
//! dir = "models"
//! depth = "depth_anything_v2_vits.onnx"
//! detector = "groundingdino_swint_ogc.onnx"
//! detector_vocab = "vocab.txt"
//! segment_encoder = "sam2_hiera_tiny.encoder.onnx"
//! segment_decoder = "sam2_hiera_tiny.decoder.onnx"
//! superpoint = "superpoint.onnx"
//! lightglue = "superpoint_lightglue.onnx"
//! providers = ["cpu"]          # or ["cuda", "cpu"], ["tensorrt", "cuda", "cpu"]
//! provider_fallback = false    # true: a GPU provider this machine lacks is skipped (warning)
//! ```
//!
//! A GPU provider that the ONNX Runtime library or the machine cannot enable is a start-up
//! error naming the model, the provider and the library (a CPU-only box silently running
//! "cuda" would miss every budget); `provider_fallback = true` turns it into a warning and the
//! session runs on the remaining providers (ONNX Runtime's CPU provider always comes last).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Default shorter-side size of the Depth Anything V2 input (its training resolution).
pub const DEPTH_INPUT_SIZE_DEFAULT: u32 = 518;
/// Default shorter side of the Grounding DINO input (the original repo's `RandomResize([800])`).
pub const DETECTOR_SHORT_SIDE_DEFAULT: u32 = 800;
/// Default cap on the longer side of the Grounding DINO input (`max_size=1333`).
pub const DETECTOR_LONG_SIDE_MAX_DEFAULT: u32 = 1333;

/// An ONNX Runtime execution provider.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Provider {
    /// The CPU provider (always available; the default).
    Cpu,
    /// NVIDIA CUDA (needs an ONNX Runtime build with CUDA, e.g. the `onnxruntime-gpu` wheel).
    Cuda,
    /// NVIDIA TensorRT (needs an ONNX Runtime build with TensorRT).
    Tensorrt,
}

/// `[models]`: model files and the ONNX Runtime set-up. All roles optional.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelsConfig {
    /// Folder the model file names are relative to.
    pub dir: PathBuf,
    /// The ONNX Runtime shared library (`libonnxruntime.so.1.x`); when unset, the env var
    /// `ORT_DYLIB_PATH`, then `.venv/lib/python3*/site-packages/onnxruntime/capi/`.
    pub ort_library: Option<PathBuf>,
    /// Execution providers in order of preference; the CPU is always the last resort.
    pub providers: Vec<Provider>,
    /// Skip (with a warning) a GPU provider that cannot be enabled, instead of failing.
    pub provider_fallback: bool,
    /// Intra-op threads per session (0 = ONNX Runtime's default).
    pub intra_threads: usize,
    /// Depth Anything V2 (d_dep), the fabio-sim/Depth-Anything-ONNX export (`image` → `depth`).
    pub depth: Option<String>,
    /// Shorter side of the depth input for dynamic-size exports (multiple of 14).
    pub depth_input_size: u32,
    /// Grounding DINO (d_det), the IDEA-Research export with inputs `img`, `input_ids`,
    /// `attention_mask`, `position_ids`, `token_type_ids`, `text_token_mask`.
    pub detector: Option<String>,
    /// BERT uncased WordPiece vocabulary of the detector (`vocab.txt`, one token a line).
    pub detector_vocab: String,
    /// Shorter side of the detector input for dynamic-size exports.
    pub detector_short_side: u32,
    /// Cap on the longer side of the detector input for dynamic-size exports.
    pub detector_long_side_max: u32,
    /// SAM2 image encoder (s_seg), the ibaiGorordo/ONNX-SAM2-Segment-Anything export.
    pub segment_encoder: Option<String>,
    /// SAM2 prompt / mask decoder (s_seg, s_tra), same export.
    pub segment_decoder: Option<String>,
    /// SuperPoint, the fabio-sim/LightGlue-ONNX standalone extractor export.
    pub superpoint: Option<String>,
    /// LightGlue for SuperPoint features, the fabio-sim/LightGlue-ONNX standalone matcher export.
    pub lightglue: Option<String>,
}

impl Default for ModelsConfig {
    fn default() -> Self {
        ModelsConfig {
            dir: PathBuf::from("models"),
            ort_library: None,
            providers: vec![Provider::Cpu],
            provider_fallback: false,
            intra_threads: 0,
            depth: None,
            depth_input_size: DEPTH_INPUT_SIZE_DEFAULT,
            detector: None,
            detector_vocab: "vocab.txt".into(),
            detector_short_side: DETECTOR_SHORT_SIDE_DEFAULT,
            detector_long_side_max: DETECTOR_LONG_SIDE_MAX_DEFAULT,
            segment_encoder: None,
            segment_decoder: None,
            superpoint: None,
            lightglue: None,
        }
    }
}

impl ModelsConfig {
    /// A config with every role set to its conventional file name under `dir` (what
    /// `scripts/export-models` writes and `models check DIR` looks for).
    pub fn conventional(dir: &Path) -> Self {
        ModelsConfig {
            dir: dir.to_path_buf(),
            depth: Some(file_names::DEPTH.into()),
            detector: Some(file_names::DETECTOR.into()),
            segment_encoder: Some(file_names::SEGMENT_ENCODER.into()),
            segment_decoder: Some(file_names::SEGMENT_DECODER.into()),
            superpoint: Some(file_names::SUPERPOINT.into()),
            lightglue: Some(file_names::LIGHTGLUE.into()),
            ..ModelsConfig::default()
        }
    }

    /// Whether any ONNX backend is configured (only then is ONNX Runtime loaded).
    pub fn any(&self) -> bool {
        self.depth.is_some()
            || self.detector.is_some()
            || self.segment_encoder.is_some()
            || self.segment_decoder.is_some()
            || self.superpoint.is_some()
            || self.lightglue.is_some()
    }

    /// The path of a model file named in the config (`dir/name`, or `name` when absolute).
    pub fn path(&self, name: &str) -> PathBuf {
        let p = Path::new(name);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        }
    }

    /// Checks the values that do not need the files (sizes, pairs); each backend checks its file
    /// on load, and [`ModelsConfig::check_files`] checks them all at once.
    pub fn validate(&self) -> anyhow::Result<()> {
        if self.depth_input_size == 0 || !self.depth_input_size.is_multiple_of(14) {
            anyhow::bail!(
                "[models] depth_input_size = {}: must be a positive multiple of 14 (ViT patch size)",
                self.depth_input_size
            );
        }
        if self.detector_short_side == 0 || self.detector_long_side_max < self.detector_short_side {
            anyhow::bail!(
                "[models] detector_short_side = {} / detector_long_side_max = {}: need 0 < short <= long",
                self.detector_short_side,
                self.detector_long_side_max
            );
        }
        if self.segment_encoder.is_some() != self.segment_decoder.is_some() {
            anyhow::bail!(
                "[models] segment_encoder and segment_decoder: SAM2 needs both or neither"
            );
        }
        if self.lightglue.is_some() && self.superpoint.is_none() {
            anyhow::bail!("[models] lightglue is set but superpoint is not: LightGlue matches SuperPoint features");
        }
        Ok(())
    }

    /// Start-up check without ONNX Runtime: every configured file exists; the error names the
    /// key, the path and what was expected.
    pub fn check_files(&self) -> anyhow::Result<()> {
        let files = [
            (
                "depth",
                &self.depth,
                "Depth Anything V2 (fabio-sim/Depth-Anything-ONNX)",
            ),
            (
                "detector",
                &self.detector,
                "Grounding DINO (IDEA-Research export)",
            ),
            (
                "segment_encoder",
                &self.segment_encoder,
                "SAM2 encoder (ibaiGorordo/ONNX-SAM2)",
            ),
            (
                "segment_decoder",
                &self.segment_decoder,
                "SAM2 decoder (ibaiGorordo/ONNX-SAM2)",
            ),
            (
                "superpoint",
                &self.superpoint,
                "SuperPoint (fabio-sim/LightGlue-ONNX)",
            ),
            (
                "lightglue",
                &self.lightglue,
                "LightGlue (fabio-sim/LightGlue-ONNX)",
            ),
        ];
        for (key, file, what) in files {
            if let Some(f) = file {
                let p = self.path(f);
                if !p.is_file() {
                    anyhow::bail!("[models] {key} = {f:?}: {} not found (expected a {what} model; see scripts/export-models)", p.display());
                }
            }
        }
        if self.detector.is_some() && !self.path(&self.detector_vocab).is_file() {
            anyhow::bail!(
                "[models] detector_vocab = {:?}: {} not found (expected BERT uncased vocab.txt)",
                self.detector_vocab,
                self.path(&self.detector_vocab).display()
            );
        }
        Ok(())
    }
}

/// Conventional model file names (as written by `scripts/export-models` and the test models).
pub mod file_names {
    /// Depth Anything V2 small.
    pub const DEPTH: &str = "depth_anything_v2_vits.onnx";
    /// Grounding DINO Swin-T OGC.
    pub const DETECTOR: &str = "groundingdino_swint_ogc.onnx";
    /// BERT uncased vocabulary.
    pub const VOCAB: &str = "vocab.txt";
    /// SAM2 Hiera tiny image encoder.
    pub const SEGMENT_ENCODER: &str = "sam2_hiera_tiny.encoder.onnx";
    /// SAM2 Hiera tiny decoder.
    pub const SEGMENT_DECODER: &str = "sam2_hiera_tiny.decoder.onnx";
    /// SuperPoint.
    pub const SUPERPOINT: &str = "superpoint.onnx";
    /// LightGlue for SuperPoint.
    pub const LIGHTGLUE: &str = "superpoint_lightglue.onnx";
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_needs_no_model_and_parses_from_empty_table() {
        let c: ModelsConfig = toml::from_str("").expect("empty table parses");
        assert!(!c.any());
        assert_eq!(c, ModelsConfig::default());
        c.validate().expect("default is valid");
    }

    #[test]
    fn unknown_key_is_rejected_with_its_name() {
        let e = toml::from_str::<ModelsConfig>("deph = \"x.onnx\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("deph"), "{e}");
    }

    #[test]
    fn paths_are_relative_to_dir_and_bad_sizes_fail() {
        let c: ModelsConfig =
            toml::from_str("dir = \"/m\"\ndepth = \"d.onnx\"\nproviders = [\"cuda\", \"cpu\"]")
                .expect("parses");
        assert_eq!(c.path("d.onnx"), PathBuf::from("/m/d.onnx"));
        assert_eq!(c.path("/abs/x.onnx"), PathBuf::from("/abs/x.onnx"));
        assert_eq!(c.providers, vec![Provider::Cuda, Provider::Cpu]);
        let bad = ModelsConfig {
            depth_input_size: 500,
            ..ModelsConfig::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("depth_input_size"));
        let half = ModelsConfig {
            segment_encoder: Some("e.onnx".into()),
            ..ModelsConfig::default()
        };
        assert!(half
            .validate()
            .unwrap_err()
            .to_string()
            .contains("segment_decoder"));
    }

    #[test]
    fn check_files_names_the_missing_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("d.onnx"), b"x").unwrap();
        let ok = ModelsConfig {
            dir: dir.path().into(),
            depth: Some("d.onnx".into()),
            ..ModelsConfig::default()
        };
        ok.check_files().unwrap();
        let bad = ModelsConfig {
            detector: Some("g.onnx".into()),
            ..ok
        };
        let e = bad.check_files().unwrap_err().to_string();
        assert!(
            e.contains("[models] detector") && e.contains("g.onnx") && e.contains("Grounding DINO"),
            "{e}"
        );
    }
}
