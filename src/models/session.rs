//! ONNX Runtime loading and session creation.
//!
//! The runtime library is loaded with `ort::init_from(path)` the first time a configured
//! backend opens a model, never before: the model-free default runs without it. ONNX Runtime
//! allows one environment per process, so it is created once and shared (cloned) by all
//! sessions. Every failure is an `Err` that names the library or model file at fault.

use super::config::{ModelsConfig, Provider};
use super::spec::{self, DType, ModelSpec};
use anyhow::anyhow;
use ort::environment::Environment;
use ort::session::builder::SessionBuilder;
use ort::session::Session;
use ort::value::{DynTensor, Tensor};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Environment variable naming the ONNX Runtime library (ort's own convention).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// The one ONNX Runtime environment of the process, created on first use.
static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);

/// Finds the ONNX Runtime shared library: the config's `ort_library`, else `ORT_DYLIB_PATH`,
/// else `onnxruntime/capi/libonnxruntime.so*` of a `.venv` in the working directory, its
/// parents, or this crate's folder. The error lists where it looked.
pub fn find_library(cfg: &ModelsConfig) -> anyhow::Result<PathBuf> {
    if let Some(p) = &cfg.ort_library {
        if p.is_file() {
            return Ok(p.clone());
        }
        anyhow::bail!("[models] ort_library = {}: no such file", p.display());
    }
    if let Some(p) = std::env::var_os(ORT_DYLIB_ENV) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        anyhow::bail!("{ORT_DYLIB_ENV}={}: no such file", p.display());
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    for root in &roots {
        if let Some(p) = venv_library(&root.join(".venv")) {
            return Ok(p);
        }
    }
    anyhow::bail!(
        "ONNX Runtime library not found: set [models] ort_library or {ORT_DYLIB_ENV}, or install the \
         onnxruntime wheel into .venv (scripts/setup); looked in .venv/lib/python3*/site-packages/\
         onnxruntime/capi/ under {} and its parents, and under {}",
        std::env::current_dir().map(|p| p.display().to_string()).unwrap_or_default(),
        env!("CARGO_MANIFEST_DIR")
    )
}

/// `VENV/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.*`, newest name first.
fn venv_library(venv: &Path) -> Option<PathBuf> {
    let lib = std::fs::read_dir(venv.join("lib")).ok()?;
    let mut found = Vec::new();
    for py in lib.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        if let Ok(files) = std::fs::read_dir(&capi) {
            for f in files.flatten() {
                let name = f.file_name().to_string_lossy().into_owned();
                if name.starts_with("libonnxruntime.so.") {
                    found.push(f.path());
                }
            }
        }
    }
    found.sort();
    found.pop()
}

/// The process's ONNX Runtime environment, loading the library on first call.
pub fn environment(cfg: &ModelsConfig) -> anyhow::Result<Environment> {
    let mut guard = ENVIRONMENT
        .lock()
        .map_err(|_| anyhow!("ONNX Runtime environment lock poisoned"))?;
    if let Some(env) = guard.as_ref() {
        return Ok(env.clone());
    }
    let lib = find_library(cfg)?;
    let builder = ort::init_from(&lib)
        .map_err(|e| anyhow!("loading ONNX Runtime from {}: {e}", lib.display()))?;
    let env = builder
        .with_name("seer-var")
        .with_telemetry(false)
        .build()
        .map_err(|e| {
            anyhow!(
                "creating the ONNX Runtime environment ({}): {e}",
                lib.display()
            )
        })?;
    tracing::info!(library = %lib.display(), "ONNX Runtime loaded");
    *guard = Some(env.clone());
    Ok(env)
}

/// Turns an ONNX Runtime C status into a `Result`.
///
/// # Safety
/// `status` must be a status returned by the ONNX Runtime C API (null = success).
unsafe fn check_status(status: ort::sys::OrtStatusPtr, what: &str) -> anyhow::Result<()> {
    if status.0.is_null() {
        return Ok(());
    }
    let api = ort::api();
    // SAFETY: a non-null status owns a NUL-terminated message until released below.
    let msg = unsafe { std::ffi::CStr::from_ptr((api.GetErrorMessage)(status.0)) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: the status came from the API and is released exactly once.
    unsafe { (api.ReleaseStatus)(status.0) };
    Err(anyhow!("{what}: {msg}"))
}

/// Appends the CUDA or TensorRT execution provider through the C API (ort's typed wrappers
/// need cargo features this crate does not enable). Untested on this machine (no GPU).
fn append_gpu_provider(builder: &mut SessionBuilder, p: Provider) -> anyhow::Result<()> {
    use ort::AsPointer as _;
    let api = ort::api();
    let opts_ptr = builder.ptr_mut();
    match p {
        Provider::Cpu => Ok(()),
        Provider::Cuda => {
            let mut opts: *mut ort::sys::OrtCUDAProviderOptionsV2 = std::ptr::null_mut();
            // SAFETY: C API calls with valid out-pointers; the options are released after use.
            unsafe {
                check_status(
                    (api.CreateCUDAProviderOptions)(&mut opts),
                    "[models] providers: cuda",
                )?;
                let r = check_status(
                    (api.SessionOptionsAppendExecutionProvider_CUDA_V2)(opts_ptr, opts),
                    "enabling the CUDA execution provider ([models] providers)",
                );
                (api.ReleaseCUDAProviderOptions)(opts);
                r
            }
        }
        Provider::Tensorrt => {
            let mut opts: *mut ort::sys::OrtTensorRTProviderOptionsV2 = std::ptr::null_mut();
            // SAFETY: as above.
            unsafe {
                check_status(
                    (api.CreateTensorRTProviderOptions)(&mut opts),
                    "[models] providers: tensorrt",
                )?;
                let r = check_status(
                    (api.SessionOptionsAppendExecutionProvider_TensorRT_V2)(opts_ptr, opts),
                    "enabling the TensorRT execution provider ([models] providers)",
                );
                (api.ReleaseTensorRTProviderOptions)(opts);
                r
            }
        }
    }
}

/// A loaded, validated model: its session, file and spec.
pub struct Model {
    /// The ONNX Runtime session.
    pub session: Session,
    /// The file it came from (for messages).
    pub path: PathBuf,
    /// The export it was checked against.
    pub spec: &'static ModelSpec,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("path", &self.path)
            .field("role", &self.spec.role)
            .finish()
    }
}

impl Model {
    /// Opens `cfg.dir/file`, checks it against `spec`; fails naming the file and what was expected.
    pub fn open(cfg: &ModelsConfig, file: &str, spec: &'static ModelSpec) -> anyhow::Result<Model> {
        Self::open_path(cfg, &cfg.path(file), spec)
    }

    /// Opens a model by path (see [`Model::open`]).
    pub fn open_path(
        cfg: &ModelsConfig,
        path: &Path,
        spec: &'static ModelSpec,
    ) -> anyhow::Result<Model> {
        if !path.is_file() {
            anyhow::bail!(
                "{} model {}: no such file (expected the {}; see scripts/export-models)",
                spec.role,
                path.display(),
                spec.export
            );
        }
        let env = environment(cfg)?;
        let wrap = |e: String| anyhow!("{}: {e}", path.display());
        let mut builder = Session::builder(&env).map_err(|e| wrap(e.to_string()))?;
        for p in &cfg.providers {
            match append_gpu_provider(&mut builder, *p) {
                Ok(()) => {}
                Err(e) if cfg.provider_fallback => tracing::warn!(
                    model = %path.display(),
                    "{e:#}; [models] provider_fallback = true: using the next provider"
                ),
                Err(e) => {
                    return Err(e.context(format!(
                    "{} (ONNX Runtime library {}; use a GPU build of ONNX Runtime, set [models] \
                         providers = [\"cpu\"], or provider_fallback = true to fall back)",
                    path.display(),
                    find_library(cfg)
                        .map(|l| l.display().to_string())
                        .unwrap_or_default()
                )))
                }
            }
        }
        if cfg.intra_threads > 0 {
            builder = builder
                .with_intra_threads(cfg.intra_threads)
                .map_err(|e| wrap(e.to_string()))?;
        }
        let session = builder.commit_from_file(path).map_err(|e| {
            anyhow!(
                "{} model {}: ONNX Runtime could not load it: {e}",
                spec.role,
                path.display()
            )
        })?;
        spec::validate(&session, spec, path)?;
        Ok(Model {
            session,
            path: path.to_path_buf(),
            spec,
        })
    }

    /// The model's dimensions of an input (`-1` where dynamic).
    pub fn input_dims(&self, name: &str) -> Vec<i64> {
        spec::input_dims(&self.session, name)
    }

    /// Runs the model once on constant inputs (the spec's probe sizes where the model leaves a
    /// dimension dynamic) and returns the wall time: `models check`'s dry run.
    pub fn dry_run(&mut self) -> anyhow::Result<Duration> {
        let mut inputs: Vec<(String, DynTensor)> = Vec::with_capacity(self.spec.inputs.len());
        for t in self.spec.inputs {
            let model_dims = self.input_dims(t.name);
            let shape: Vec<i64> = t
                .probe
                .iter()
                .enumerate()
                .map(|(i, p)| model_dims.get(i).copied().filter(|d| *d > 0).unwrap_or(*p))
                .collect();
            let n: usize = shape.iter().map(|d| *d as usize).product();
            let err =
                |e: ort::Error| anyhow!("{}: dry-run input `{}`: {e}", self.path.display(), t.name);
            let v: DynTensor = match t.dtype {
                DType::F32 => Tensor::from_array((shape, vec![t.fill as f32; n]))
                    .map_err(err)?
                    .upcast(),
                DType::I64 => Tensor::from_array((shape, vec![t.fill as i64; n]))
                    .map_err(err)?
                    .upcast(),
                DType::I32 => Tensor::from_array((shape, vec![t.fill as i32; n]))
                    .map_err(err)?
                    .upcast(),
                DType::Bool => Tensor::from_array((shape, vec![t.fill != 0.0; n]))
                    .map_err(err)?
                    .upcast(),
            };
            inputs.push((t.name.to_string(), v));
        }
        let t0 = Instant::now();
        let out = self
            .session
            .run(inputs)
            .map_err(|e| anyhow!("{}: dry run failed: {e}", self.path.display()))?;
        let dt = t0.elapsed();
        drop(out);
        Ok(dt)
    }
}
