//! ONNX Runtime sessions: library loading, execution providers, session creation and reuse, and a
//! validated [`Model`] (session + manifest) that runs on named `f32`/`i64` tensors.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use ndarray::ArrayD;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{DynValue, Tensor, ValueType};
use serde::{Deserialize, Serialize};

use crate::error::{GfmError, Result};
use crate::manifest::{DType, ModelManifest, format_shape, shape_compatible};

/// Environment variable read for the library path when the config gives none.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// An ONNX Runtime execution provider. CUDA and TensorRT need the cargo features `cuda` / `tensorrt`
/// (and a GPU build of the runtime library); asking for one that is not compiled in is a typed error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExecutionProvider {
    /// The default CPU provider.
    #[default]
    Cpu,
    /// NVIDIA CUDA on the given device.
    Cuda {
        /// CUDA device index.
        device_id: i32,
    },
    /// NVIDIA TensorRT on the given device (falls back to the next provider for unsupported nodes).
    TensorRt {
        /// CUDA device index.
        device_id: i32,
    },
}

/// What to do when a requested GPU provider is compiled in but the loaded library cannot use it
/// (a CPU-only `libonnxruntime`, missing CUDA/TensorRT libraries, no device).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProviderFallback {
    /// Drop that provider with a warning on stderr (also kept in [`Runtime::provider_warnings`]) and go
    /// on with the next one, CPU last. Registration failures at session creation are likewise
    /// logged by ONNX Runtime and fall through to the next provider.
    #[default]
    Cpu,
    /// Fail with [`GfmError::ProviderNotAvailable`], both when the library lacks the provider and when
    /// registering it on a session fails.
    Error,
}

impl ExecutionProvider {
    /// The provider's short name (`cpu`, `cuda`, `tensorrt`).
    pub fn name(&self) -> &'static str {
        match self {
            ExecutionProvider::Cpu => "cpu",
            ExecutionProvider::Cuda { .. } => "cuda",
            ExecutionProvider::TensorRt { .. } => "tensorrt",
        }
    }
}

/// Runtime configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RuntimeConfig {
    /// Path of `libonnxruntime.so`; `None` reads [`ORT_DYLIB_ENV`].
    pub library_path: Option<PathBuf>,
    /// Execution providers in order of preference; CPU is always the final fallback.
    pub execution_providers: Vec<ExecutionProvider>,
    /// Intra-op threads per session (0 = ONNX Runtime's default, one per core).
    pub intra_threads: usize,
    /// Inter-op threads per session (0 = default).
    pub inter_threads: usize,
    /// Full graph optimizations (`true`, default) or basic ones only.
    pub optimize: bool,
    /// What happens when a requested GPU provider is unavailable at run time (default: warn and fall
    /// back). A provider whose cargo feature is off is always [`GfmError::ProviderUnavailable`].
    pub provider_fallback: ProviderFallback,
}

impl RuntimeConfig {
    /// CPU only, with the library from `ORT_DYLIB_PATH`.
    pub fn cpu() -> Self {
        Self::default()
    }

    /// Prefers CUDA on `device_id`, then CPU (needs the `cuda` feature and a CUDA build of the library).
    pub fn with_cuda(mut self, device_id: i32) -> Self {
        self.execution_providers
            .insert(0, ExecutionProvider::Cuda { device_id });
        self
    }

    /// Prefers TensorRT on `device_id` (needs the `tensorrt` feature), then what was configured before
    /// (`RuntimeConfig::cpu().with_cuda(0).with_tensorrt(0)` tries TensorRT, CUDA, CPU).
    pub fn with_tensorrt(mut self, device_id: i32) -> Self {
        self.execution_providers
            .insert(0, ExecutionProvider::TensorRt { device_id });
        self
    }

    /// Sets the [`ProviderFallback`] policy.
    pub fn with_provider_fallback(mut self, fallback: ProviderFallback) -> Self {
        self.provider_fallback = fallback;
        self
    }
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            library_path: None,
            execution_providers: vec![ExecutionProvider::Cpu],
            intra_threads: 0,
            inter_threads: 0,
            optimize: true,
            provider_fallback: ProviderFallback::Cpu,
        }
    }
}

/// ONNX Runtime allows one environment per process: it is created on first use and shared.
static ENVIRONMENT: OnceLock<Mutex<Option<(ort::environment::Environment, PathBuf)>>> =
    OnceLock::new();

/// A loaded ONNX Runtime with a cache of models (loading the same file twice reuses its session).
pub struct Runtime {
    config: RuntimeConfig,
    environment: ort::environment::Environment,
    library: PathBuf,
    /// The requested providers the loaded library offers, in order (CPU last).
    active: Vec<ExecutionProvider>,
    warnings: Vec<String>,
    models: Mutex<HashMap<PathBuf, Arc<Model>>>,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("config", &self.config)
            .field("library", &self.library)
            .field("active", &self.active)
            .finish()
    }
}

/// Resolves the library path from the config or [`ORT_DYLIB_ENV`].
pub fn resolve_library_path(config: &RuntimeConfig) -> Result<PathBuf> {
    if let Some(p) = &config.library_path {
        return Ok(p.clone());
    }
    match std::env::var_os(ORT_DYLIB_ENV) {
        Some(p) if !p.is_empty() => Ok(PathBuf::from(p)),
        _ => Err(GfmError::NoLibrary),
    }
}

impl Runtime {
    /// Loads ONNX Runtime from the configured library (typed errors for a missing or wrong file).
    ///
    /// The library is loaded once per process; later runtimes share it (and its environment) and only
    /// differ in their session options.
    pub fn new(config: RuntimeConfig) -> Result<Self> {
        for ep in &config.execution_providers {
            check_provider_compiled(*ep)?;
        }
        let lock = ENVIRONMENT.get_or_init(|| Mutex::new(None));
        let mut guard = lock
            .lock()
            .map_err(|_| GfmError::Ort("environment lock poisoned".into()))?;
        if let Some((env, lib)) = guard.as_ref() {
            let (active, warnings) = resolve_providers(&config)?;
            return Ok(Self {
                config,
                environment: env.clone(),
                library: lib.clone(),
                active,
                warnings,
                models: Mutex::default(),
            });
        }
        let path = resolve_library_path(&config)?;
        if !path.is_file() {
            return Err(GfmError::LibraryNotFound { path });
        }
        let builder = ort::init_from(&path).map_err(|e| GfmError::LibraryLoad {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let environment = builder.with_name("gfm").build()?;
        *guard = Some((environment.clone(), path.clone()));
        let (active, warnings) = resolve_providers(&config)?;
        Ok(Self {
            config,
            environment,
            library: path,
            active,
            warnings,
            models: Mutex::default(),
        })
    }

    /// The providers sessions register, in order: the requested ones the library offers, then CPU.
    pub fn active_providers(&self) -> &[ExecutionProvider] {
        &self.active
    }

    /// Warnings about requested providers that were dropped (see [`ProviderFallback::Cpu`]).
    pub fn provider_warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The library file actually in use.
    pub fn library(&self) -> &Path {
        &self.library
    }

    /// The configuration.
    pub fn config(&self) -> &RuntimeConfig {
        &self.config
    }

    /// Creates a bare session for an ONNX file with this runtime's options.
    pub fn session(&self, onnx: &Path) -> Result<Session> {
        if !onnx.is_file() {
            return Err(GfmError::Io {
                path: onnx.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "model file not found"),
            });
        }
        let mut b = Session::builder(&self.environment)?;
        b = b.with_optimization_level(if self.config.optimize {
            GraphOptimizationLevel::All
        } else {
            GraphOptimizationLevel::Level1
        })?;
        if self.config.intra_threads > 0 {
            b = b.with_intra_threads(self.config.intra_threads)?;
        }
        if self.config.inter_threads > 0 {
            b = b.with_inter_threads(self.config.inter_threads)?;
        }
        let strict = self.config.provider_fallback == ProviderFallback::Error;
        let eps = build_providers(&self.active, strict)?;
        if !eps.is_empty() {
            b = b.with_execution_providers(eps).map_err(|e| {
                let provider = self
                    .active
                    .iter()
                    .find(|p| **p != ExecutionProvider::Cpu)
                    .map_or("cpu", ExecutionProvider::name);
                GfmError::ProviderNotAvailable {
                    provider,
                    reason: e.to_string(),
                }
            })?;
        }
        Ok(b.commit_from_file(onnx)?)
    }

    /// Loads (or returns the cached) model at `onnx` with the manifest beside it, validated.
    pub fn load(&self, onnx: &Path) -> Result<Arc<Model>> {
        let (manifest, _) = ModelManifest::beside(onnx)?;
        self.load_with_manifest(onnx, manifest)
    }

    /// Loads (or returns the cached) model with an explicit manifest, validated against the session.
    pub fn load_with_manifest(&self, onnx: &Path, manifest: ModelManifest) -> Result<Arc<Model>> {
        let key = onnx.canonicalize().unwrap_or_else(|_| onnx.to_path_buf());
        {
            let cache = self
                .models
                .lock()
                .map_err(|_| GfmError::Ort("model cache poisoned".into()))?;
            if let Some(m) = cache.get(&key)
                && m.manifest == manifest
            {
                return Ok(Arc::clone(m));
            }
        }
        let session = self.session(onnx)?;
        let model = Arc::new(Model::new(session, manifest, onnx.display().to_string())?);
        let mut cache = self
            .models
            .lock()
            .map_err(|_| GfmError::Ort("model cache poisoned".into()))?;
        cache.insert(key, Arc::clone(&model));
        Ok(model)
    }
}

fn check_provider_compiled(ep: ExecutionProvider) -> Result<()> {
    match ep {
        ExecutionProvider::Cpu => Ok(()),
        ExecutionProvider::Cuda { .. } => {
            if cfg!(feature = "cuda") {
                Ok(())
            } else {
                Err(GfmError::ProviderUnavailable("cuda"))
            }
        }
        ExecutionProvider::TensorRt { .. } => {
            if cfg!(feature = "tensorrt") {
                Ok(())
            } else {
                Err(GfmError::ProviderUnavailable("tensorrt"))
            }
        }
    }
}

/// Whether the loaded library offers `ep` (`Err` with ONNX Runtime's message when it cannot tell).
fn provider_available(ep: ExecutionProvider) -> std::result::Result<bool, String> {
    #[cfg(any(feature = "cuda", feature = "tensorrt"))]
    use ort::ep::ExecutionProvider as _;
    match ep {
        ExecutionProvider::Cpu => Ok(true),
        #[cfg(feature = "cuda")]
        ExecutionProvider::Cuda { .. } => ort::ep::CUDA::is_available().map_err(|e| e.to_string()),
        #[cfg(feature = "tensorrt")]
        ExecutionProvider::TensorRt { .. } => {
            ort::ep::TensorRT::is_available().map_err(|e| e.to_string())
        }
        #[allow(unreachable_patterns)]
        _ => Ok(false),
    }
}

/// The requested providers the library offers (CPU appended when missing), applying the fallback
/// policy to the others; returns them and the warnings issued.
fn resolve_providers(config: &RuntimeConfig) -> Result<(Vec<ExecutionProvider>, Vec<String>)> {
    let mut active = Vec::new();
    let mut warnings = Vec::new();
    for &ep in &config.execution_providers {
        check_provider_compiled(ep)?;
        let reason = match provider_available(ep) {
            Ok(true) => {
                if !active.contains(&ep) {
                    active.push(ep);
                }
                continue;
            }
            Ok(false) => "the loaded ONNX Runtime library does not include it".to_string(),
            Err(e) => e,
        };
        if config.provider_fallback == ProviderFallback::Error {
            return Err(GfmError::ProviderNotAvailable {
                provider: ep.name(),
                reason,
            });
        }
        let w = format!(
            "execution provider {} requested but unavailable ({reason}); using the next one",
            ep.name()
        );
        eprintln!("gfm: warning: {w}");
        warnings.push(w);
    }
    if !active.contains(&ExecutionProvider::Cpu) {
        active.push(ExecutionProvider::Cpu);
    }
    Ok((active, warnings))
}

fn build_providers(
    eps: &[ExecutionProvider],
    strict: bool,
) -> Result<Vec<ort::ep::ExecutionProviderDispatch>> {
    let mut out = Vec::new();
    for ep in eps {
        let dispatch = match *ep {
            ExecutionProvider::Cpu => ort::ep::CPU::default().build(),
            #[cfg(feature = "cuda")]
            ExecutionProvider::Cuda { device_id } => {
                ort::ep::CUDA::default().with_device_id(device_id).build()
            }
            #[cfg(feature = "tensorrt")]
            ExecutionProvider::TensorRt { device_id } => ort::ep::TensorRT::default()
                .with_device_id(device_id)
                .build(),
            #[allow(unreachable_patterns)]
            other => {
                check_provider_compiled(other)?;
                continue;
            }
        };
        out.push(if strict && *ep != ExecutionProvider::Cpu {
            dispatch.error_on_failure()
        } else {
            dispatch
        });
    }
    Ok(out)
}

/// A tensor fed to a model.
#[derive(Debug, Clone)]
pub enum InputTensor {
    /// `f32` data.
    F32(ArrayD<f32>),
    /// `i64` data (token ids).
    I64(ArrayD<i64>),
}

impl InputTensor {
    fn shape(&self) -> &[usize] {
        match self {
            InputTensor::F32(a) => a.shape(),
            InputTensor::I64(a) => a.shape(),
        }
    }
}

/// Description of one session input or output as ONNX Runtime reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorInfo {
    /// Name.
    pub name: String,
    /// Shape (`-1` = dynamic).
    pub shape: Vec<i64>,
    /// Whether the element type is `f32`, `i64`, ...
    pub dtype: Option<DType>,
}

fn tensor_info(name: &str, ty: &ValueType) -> TensorInfo {
    let (shape, dtype) = match ty {
        ValueType::Tensor { ty, shape, .. } => {
            let d = match ty {
                ort::value::TensorElementType::Float32 => Some(DType::F32),
                ort::value::TensorElementType::Int64 => Some(DType::I64),
                ort::value::TensorElementType::Int32 => Some(DType::I32),
                _ => None,
            };
            (shape.to_vec(), d)
        }
        _ => (Vec::new(), None),
    };
    TensorInfo {
        name: name.to_string(),
        shape,
        dtype,
    }
}

/// A session with its validated manifest. `run` is serialized by a mutex (ONNX Runtime sessions
/// parallelize internally), so a `Model` can be shared between threads.
pub struct Model {
    session: Mutex<Session>,
    manifest: ModelManifest,
    inputs: Vec<TensorInfo>,
    outputs: Vec<TensorInfo>,
    label: String,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("label", &self.label)
            .field("manifest", &self.manifest)
            .finish()
    }
}

/// Named outputs of one run, as `f32` arrays (integer outputs are converted).
pub type Outputs = HashMap<String, ArrayD<f32>>;

impl Model {
    /// Wraps a session, validating the manifest: every promised input and (non-optional) output exists
    /// with a compatible shape and type, and so does every per-layer token output.
    pub fn new(session: Session, manifest: ModelManifest, label: String) -> Result<Self> {
        let inputs: Vec<TensorInfo> = session
            .inputs()
            .iter()
            .map(|o| tensor_info(o.name(), o.dtype()))
            .collect();
        let outputs: Vec<TensorInfo> = session
            .outputs()
            .iter()
            .map(|o| tensor_info(o.name(), o.dtype()))
            .collect();
        for spec in &manifest.inputs {
            let Some(actual) = inputs.iter().find(|i| i.name == spec.name) else {
                return Err(GfmError::MissingInput {
                    model: label,
                    name: spec.name.clone(),
                    available: inputs.iter().map(|i| i.name.clone()).collect(),
                });
            };
            if !shape_compatible(&spec.shape, &actual.shape) || actual.dtype != Some(spec.dtype) {
                return Err(GfmError::ShapeMismatch {
                    model: label,
                    name: spec.name.clone(),
                    actual: actual.shape.clone(),
                    promised: format!("{} {:?}", format_shape(&spec.shape), spec.dtype),
                });
            }
            for (what, v) in [("mean", &spec.mean), ("std", &spec.std)] {
                if let Some(v) = v
                    && (spec.shape.len() != 4 || v.is_empty())
                {
                    return Err(GfmError::Manifest {
                        path: PathBuf::from(&label),
                        message: format!("input {}: {what} given for a non-image input", spec.name),
                    });
                }
            }
            if let Some(s) = &spec.std
                && s.iter().any(|x| !(x.is_finite() && *x > 0.0))
            {
                return Err(GfmError::Manifest {
                    path: PathBuf::from(&label),
                    message: format!("input {}: std must be positive", spec.name),
                });
            }
        }
        for spec in &manifest.outputs {
            match outputs.iter().find(|o| o.name == spec.name) {
                None if spec.optional => {}
                None => {
                    return Err(GfmError::MissingOutput {
                        model: label,
                        name: spec.name.clone(),
                        available: outputs.iter().map(|o| o.name.clone()).collect(),
                    });
                }
                Some(actual) => {
                    if !shape_compatible(&spec.shape, &actual.shape) {
                        return Err(GfmError::ShapeMismatch {
                            model: label,
                            name: spec.name.clone(),
                            actual: actual.shape.clone(),
                            promised: format_shape(&spec.shape),
                        });
                    }
                }
            }
        }
        for layer in 0..manifest.layer_count {
            let Some(name) = manifest.layer_output_name(layer) else {
                break;
            };
            let Some(actual) = outputs.iter().find(|o| o.name == name) else {
                return Err(GfmError::MissingOutput {
                    model: label,
                    name,
                    available: outputs.iter().map(|o| o.name.clone()).collect(),
                });
            };
            let rank_ok =
                actual.shape.len() == 3 || (actual.shape.len() == 4 && actual.shape[0] <= 1);
            let dim_ok = match (manifest.token_dim, actual.shape.last()) {
                (Some(c), Some(&a)) => a < 0 || a as usize == c,
                _ => true,
            };
            if !rank_ok || !dim_ok {
                return Err(GfmError::ShapeMismatch {
                    model: label,
                    name,
                    actual: actual.shape.clone(),
                    promised: format!(
                        "[S, special+P, {}]",
                        manifest.token_dim.map_or("C".into(), |c| c.to_string())
                    ),
                });
            }
        }
        Ok(Self {
            session: Mutex::new(session),
            manifest,
            inputs,
            outputs,
            label,
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &ModelManifest {
        &self.manifest
    }

    /// The session's inputs.
    pub fn inputs(&self) -> &[TensorInfo] {
        &self.inputs
    }

    /// The session's outputs.
    pub fn outputs(&self) -> &[TensorInfo] {
        &self.outputs
    }

    /// Whether the session has an output of this name.
    pub fn has_output(&self, name: &str) -> bool {
        self.outputs.iter().any(|o| o.name == name)
    }

    /// Runs the model on named inputs and returns the requested outputs (all outputs when `wanted` is
    /// empty). Every input of the session must be given, with a matching rank and fixed dims.
    pub fn run(&self, inputs: &[(&str, InputTensor)], wanted: &[&str]) -> Result<Outputs> {
        for info in &self.inputs {
            let Some((_, t)) = inputs.iter().find(|(n, _)| *n == info.name) else {
                return Err(GfmError::BadTensor {
                    name: info.name.clone(),
                    message: "input not given".into(),
                });
            };
            let s = t.shape();
            let ok = s.len() == info.shape.len()
                && s.iter()
                    .zip(&info.shape)
                    .all(|(&a, &b)| b < 0 || a as i64 == b);
            if !ok {
                return Err(GfmError::BadTensor {
                    name: info.name.clone(),
                    message: format!("shape {s:?} does not fit the model's {:?}", info.shape),
                });
            }
        }
        for w in wanted {
            if !self.has_output(w) {
                return Err(GfmError::MissingOutput {
                    model: self.label.clone(),
                    name: (*w).to_string(),
                    available: self.outputs.iter().map(|o| o.name.clone()).collect(),
                });
            }
        }
        let mut values: Vec<(
            std::borrow::Cow<'_, str>,
            ort::session::SessionInputValue<'_>,
        )> = Vec::new();
        for (name, t) in inputs {
            let v: DynValue = match t {
                InputTensor::F32(a) => Tensor::from_array(a.clone())?.into_dyn(),
                InputTensor::I64(a) => Tensor::from_array(a.clone())?.into_dyn(),
            };
            values.push((std::borrow::Cow::Owned((*name).to_string()), v.into()));
        }
        let mut session = self
            .session
            .lock()
            .map_err(|_| GfmError::Ort("session lock poisoned".into()))?;
        let outs = session.run(values)?;
        let mut result = HashMap::new();
        for (name, value) in &outs {
            if !wanted.is_empty() && !wanted.contains(&name) {
                continue;
            }
            result.insert(name.to_string(), extract_f32(name, &value)?);
        }
        Ok(result)
    }
}

fn extract_f32(name: &str, value: &ort::value::DynValueRef<'_>) -> Result<ArrayD<f32>> {
    if let Ok(a) = value.try_extract_array::<f32>() {
        return Ok(a.to_owned());
    }
    if let Ok(a) = value.try_extract_array::<i64>() {
        return Ok(a.mapv(|x| x as f32));
    }
    if let Ok(a) = value.try_extract_array::<i32>() {
        return Ok(a.mapv(|x| x as f32));
    }
    if let Ok(a) = value.try_extract_array::<bool>() {
        return Ok(a.mapv(|x| if x { 1.0 } else { 0.0 }));
    }
    Err(GfmError::BadTensor {
        name: name.to_string(),
        message: "output is not an f32/i64/i32/bool tensor".into(),
    })
}
