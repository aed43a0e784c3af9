//! The test models of `scripts/make_test_models.py` for this room's unit tests (the same
//! folder and freshness rule as tests/onnx_backends.rs): built into `models/test/` with
//! `.venv/bin/python` when missing or older than the script; `Err` says why they cannot be.

use super::config::{file_names, ModelsConfig};
use super::session::find_library;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The test-model folder, or why the tests that need it are skipped.
pub(crate) fn dir() -> Result<PathBuf, String> {
    static DIR: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let dir = root.join("models/test");
        let script = root.join("scripts/make_test_models.py");
        let stamp = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
        let marker = dir.join("wrong_shape").join(file_names::DEPTH);
        let fresh = matches!((stamp(&marker), stamp(&script)), (Some(m), Some(s)) if m >= s);
        if !fresh {
            let py = root.join(".venv/bin/python");
            if !py.is_file() {
                return Err(format!("{} missing: run scripts/setup", py.display()));
            }
            let out = Command::new(&py)
                .arg(&script)
                .arg(&dir)
                .output()
                .map_err(|e| format!("{}: {e}", py.display()))?;
            if !out.status.success() {
                return Err(format!(
                    "make_test_models.py failed (Python packages onnx, numpy?): {}",
                    String::from_utf8_lossy(&out.stderr).trim()
                ));
            }
        }
        find_library(&ModelsConfig::default())
            .map_err(|e| format!("ONNX Runtime missing (onnxruntime wheel in .venv): {e:#}"))?;
        Ok(dir)
    })
    .clone()
}

/// `let dir = test_models_or_skip!();` — the folder, or print why and return.
macro_rules! test_models_or_skip {
    () => {
        match crate::models::test_models::dir() {
            Ok(d) => d,
            Err(why) => {
                eprintln!("SKIPPED: {why}");
                return;
            }
        }
    };
}
pub(crate) use test_models_or_skip;
