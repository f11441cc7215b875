//! # gfm: foundation models on ONNX Runtime for FOUND-IT
//!
//! The crate that runs the foundation models of the pipeline (DESIGN.md "Geometric mapping", "Objects
//! layer"): a geometric foundation model (VGGT; Depth Anything 3 as a drop-in) with per-layer token
//! taps, CLIP-like image/text encoders, a text-prompted segmenter, the MiniLM-L6 sentence encoder
//! (candle), and the keyframe selector in front of them. Users bring their own ONNX exports with a
//! small manifest beside each file ([`manifest`]); nothing is downloaded.
//!
//! * [`runtime`]: `ort` with `load-dynamic` ([`Runtime::new`] loads `libonnxruntime.so` from
//!   [`RuntimeConfig::library_path`] or `ORT_DYLIB_PATH`; a missing or wrong library is a
//!   [`GfmError`], never a panic), execution providers (CPU; CUDA/TensorRT with the cargo features
//!   `cuda`/`tensorrt`, chosen by [`RuntimeConfig::execution_providers`] or
//!   `RuntimeConfig::cpu().with_cuda(0).with_tensorrt(0)`; a provider the loaded library lacks is
//!   dropped with a warning, or is [`GfmError::ProviderNotAvailable`] under
//!   [`ProviderFallback::Error`]), threads, session reuse, manifest validation on load.
//! * [`geometric`]: VGGT preprocessing (width 518, height a multiple of 14), 9-D pose decoding
//!   `f_y = (H/2)/tan(fov_h/2)`, `f_x = (W/2)/tan(fov_w/2)`, camera_from_world extrinsics, tokens
//!   `[S, P, C]` of any layers, results mapped back to the original image size.
//! * [`clip`]: CLIP BPE tokenizer, PIL-exact bicubic preprocessing, ONNX image/text towers
//!   (L2-normalized embeddings).
//! * [`minilm`]: MiniLM-L6 sentence encoder in candle, `e = sum_i m_i h_i / sum_i m_i`, `e / |e|`
//!   ([`minilm::MiniLm::embed`]), the sim's label embedder.
//! * [`segmenter`]: text-prompted instance segmenter (SAM3-style), score threshold 0.5.
//! * [`keyframe`]: Shi-Tomasi + pyramidal Lucas-Kanade (window 21, 3 levels), keyframe when the mean
//!   displacement exceeds 50 px, re-seed under 10 tracks, submaps of 16 keyframes + 1 overlap frame.
//! * feature `memory`: the `memory` crate's `ImageEncoder`, `TextEncoder`, `Segmenter` for the
//!   adapters; features `cuda` / `tensorrt`: ONNX Runtime's GPU execution providers.
//!
//! ```no_run
//! use gfm::{Runtime, RuntimeConfig};
//! use gfm::geometric::{GeometricModel, GfmConfig};
//! # fn main() -> Result<(), gfm::GfmError> {
//! let rt = Runtime::new(RuntimeConfig::default())?; // ORT_DYLIB_PATH=.../libonnxruntime.so
//! let model = rt.load(std::path::Path::new("vggt.onnx"))?; // reads vggt.toml beside it
//! let vggt = GeometricModel::new(model, GfmConfig::default())?;
//! let frames: Vec<gfm::RgbImage> = Vec::new(); // 16 keyframes + 1 overlap frame
//! let out = vggt.infer(&frames, &[4, 11, 17, 23])?;
//! for f in &out.frames {
//!     println!("fx = {}, depth px = {}", f.intrinsics.fx, f.depth.len());
//! }
//! # Ok(()) }
//! ```

pub mod clip;
pub mod error;
pub mod geometric;
pub mod image;
pub mod keyframe;
pub mod manifest;
#[cfg(feature = "memory")]
pub mod memory_impls;
pub mod minilm;
pub mod probe;
pub mod runtime;
pub mod segmenter;

pub use error::{GfmError, Result};
pub use image::{GrayImage, RgbImage, gray_from_rgb};
pub use manifest::{ModelFamily, ModelManifest};
pub use runtime::{
    ExecutionProvider, InputTensor, Model, ProviderFallback, Runtime, RuntimeConfig,
};
