//! ONNX model sets: the pipeline's models from user-supplied exports (crate `gfm`).
//!
//! A `models.toml` with an `[onnx]` table names a geometric foundation model (VGGT or Depth
//! Anything 3 with its manifest beside the `.onnx`), an optional ground head (crate `ground_head`,
//! safetensors with its config embedded) on the tokens of one GFM layer, a CLIP-like image and
//! text encoder pair with the CLIP BPE vocabulary, and a text-prompted segmenter:
//!
//! ```toml
//! [onnx]
//! library = "/opt/onnxruntime/lib/libonnxruntime.so"   # else ORT_DYLIB_PATH
//! providers = ["tensorrt", "cuda", "cpu"]              # in order of preference; cpu always last
//! threads = 0                                           # intra-op threads (0 = one per core)
//! gfm = "vggt.onnx"                                     # + vggt.toml beside it
//! ground_head = "ground-head-l17.safetensors"           # optional
//! ground_layer = 17                                     # GFM layer whose tokens feed the head
//! image_encoder = "pe-image.onnx"
//! text_encoder = "pe-text.onnx"
//! vocabulary = "bpe_simple_vocab_16e6.txt.gz"
//! segmenter = "sam3.onnx"
//! segmenter_threshold = 0.5
//! posed = false                                         # true: the dataset's depth and poses
//! ```
//!
//! Relative paths are relative to the folder of the `models.toml`; [`OnnxModelSpec::resolve`]
//! makes them absolute, so a map records where its models are and later commands (`query`,
//! `region`, `path`, resuming `map`) reload the same files from any working directory.
//!
//! **Geometry.** One GFM call per submap (16 keyframes + the overlap frame): depth, confidence,
//! camera poses and intrinsics decoded from VGGT's 9-D pose encoding and mapped back to the input
//! image size (`gfm::geometric`). The submap frame is the batch's world frame (VGGT: the first
//! frame's camera), so `submap_from_camera = (camera_from_world)^-1`, and submaps are chained on
//! SL(4) through their shared overlap frame ([`crate::Anchoring::Projective`]): GFM depth has an
//! arbitrary scale per batch, which the projective chaining absorbs. Intrinsics follow gfm's
//! continuous-pixel convention (pixel `(u, v)` centred at `(u + 0.5, v + 0.5)`).
//!
//! **Posed RGB-D** (`posed = true`: TUM, Replica, real-time lines with depth and a pose; the
//! paper's setup for its Clio table): each frame's own depth and pose replace the GFM's, with
//! [`crate::source::posed_geometry`]'s range confidence, and the map is
//! [`crate::Anchoring::Posed`]. The GFM runs only to feed the ground head its tokens; without a
//! head it is not loaded (and `gfm` may be left out), and no pixel is ground.
//!
//! **Ground.** With a ground head, the tokens of `ground_layer` (`[S, P, C]` patch tokens, special
//! tokens prepended when the head's config expects them) give logits at the model's resolution;
//! each original pixel samples them bilinearly at its model position and is ground when the logit
//! is positive (probability > 0.5). Pixels outside the model's view (crop) are not ground. Without
//! a head no pixel is ground: the map has no places (objects and the trajectory still work).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{Device, Tensor};
use gfm::clip::{ClipImageEncoder, ClipTextEncoder, ClipTokenizer};
use gfm::geometric::{FrameTransform, GeometricModel, GfmConfig, ResizeMode};
use gfm::segmenter::{SegmenterConfig, TextSegmenter};
use gfm::{ExecutionProvider, Runtime, RuntimeConfig};
use ground_head::GroundHead;
use serde::{Deserialize, Serialize};

use crate::pipeline::{Anchoring, PipelineError, Result};
use crate::source::{FrameGeometry, Models, SourceFrame, posed_geometry};

fn default_providers() -> Vec<String> {
    vec!["cpu".into()]
}

fn default_threshold() -> f32 {
    SegmenterConfig::default().score_threshold
}

fn default_resize() -> String {
    "crop".into()
}

/// The `[onnx]` table of a `models.toml` (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxModelSpec {
    /// `libonnxruntime.so`; `None` = the `ORT_DYLIB_PATH` environment variable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub library: Option<PathBuf>,
    /// Execution providers in order of preference: `cpu`, `cuda`, `cuda:N`, `tensorrt`,
    /// `tensorrt:N` (N = device). CPU is always the final fallback.
    #[serde(default = "default_providers")]
    pub providers: Vec<String>,
    /// Intra-op threads per session (0 = one per core).
    #[serde(default)]
    pub threads: usize,
    /// The geometric foundation model (`.onnx`, manifest beside it). Needed unless `posed` without
    /// a ground head.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gfm: Option<PathBuf>,
    /// Posed RGB-D (`tum`, `replica`, real-time lines with depth and a pose): each frame's own
    /// depth and pose replace the GFM's geometry, as in the paper's Clio evaluation, and the map
    /// is posed ([`Anchoring::Posed`]). The GFM then runs only for the ground head's tokens.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub posed: bool,
    /// `crop` (VGGT's default: width 518, centre crop to a multiple of 14) or `pad`.
    #[serde(default = "default_resize")]
    pub resize: String,
    /// Ground head weights (safetensors).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_head: Option<PathBuf>,
    /// GFM layer whose tokens feed the ground head (VGGT: 17, DA3-LARGE: 13).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_layer: Option<usize>,
    /// CLIP-like image encoder (`.onnx`).
    pub image_encoder: PathBuf,
    /// CLIP-like text encoder (`.onnx`), in the image encoder's embedding space.
    pub text_encoder: PathBuf,
    /// CLIP BPE vocabulary (`bpe_simple_vocab_16e6.txt[.gz]`) of the text encoder and segmenter.
    pub vocabulary: PathBuf,
    /// Text-prompted instance segmenter (`.onnx`, family `sam`).
    pub segmenter: PathBuf,
    /// Instances scoring below this are dropped (VGGT-SLAM 2.0: 0.5).
    #[serde(default = "default_threshold")]
    pub segmenter_threshold: f32,
}

impl OnnxModelSpec {
    /// Makes every relative path absolute against `base` (the folder of the `models.toml`).
    pub fn resolve(mut self, base: &Path) -> Self {
        let abs = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(l) = self.library.as_mut() {
            abs(l);
        }
        if let Some(g) = self.gfm.as_mut() {
            abs(g);
        }
        if let Some(h) = self.ground_head.as_mut() {
            abs(h);
        }
        abs(&mut self.image_encoder);
        abs(&mut self.text_encoder);
        abs(&mut self.vocabulary);
        abs(&mut self.segmenter);
        self
    }

    /// Checks the spec without loading anything: every file exists, the provider names parse, a
    /// ground head has its layer.
    pub fn check(&self) -> Result<()> {
        let mut files = vec![
            ("image_encoder", &self.image_encoder),
            ("text_encoder", &self.text_encoder),
            ("vocabulary", &self.vocabulary),
            ("segmenter", &self.segmenter),
        ];
        if let Some(h) = &self.ground_head {
            files.push(("ground_head", h));
        }
        if let Some(g) = &self.gfm {
            files.push(("gfm", g));
        }
        if let Some(l) = &self.library {
            files.push(("library", l));
        }
        for (key, p) in files {
            if !p.is_file() {
                return Err(PipelineError::Input(format!(
                    "[onnx] {key} = {}: no such file",
                    p.display()
                )));
            }
        }
        if self.ground_head.is_some() != self.ground_layer.is_some() {
            return Err(PipelineError::Input(
                "[onnx] ground_head and ground_layer go together".into(),
            ));
        }
        if self.gfm.is_none() && self.needs_gfm() {
            return Err(PipelineError::Input(if self.posed {
                "[onnx] gfm is missing: the ground head runs on its tokens".into()
            } else {
                "[onnx] gfm is missing: it gives the geometry unless posed = true".into()
            }));
        }
        if !(0.0..=1.0).contains(&self.segmenter_threshold) {
            return Err(PipelineError::Input(format!(
                "[onnx] segmenter_threshold = {} is not in [0, 1]",
                self.segmenter_threshold
            )));
        }
        self.resize_mode()?;
        self.runtime_config()?;
        Ok(())
    }

    /// Whether mapping runs the GFM: for the geometry, or (posed) for the ground head's tokens.
    pub fn needs_gfm(&self) -> bool {
        !self.posed || self.ground_head.is_some()
    }

    fn resize_mode(&self) -> Result<ResizeMode> {
        match self.resize.as_str() {
            "crop" => Ok(ResizeMode::Crop),
            "pad" => Ok(ResizeMode::Pad),
            other => Err(PipelineError::Input(format!(
                "[onnx] resize = '{other}' (crop | pad)"
            ))),
        }
    }

    /// The runtime configuration this spec asks for.
    pub fn runtime_config(&self) -> Result<RuntimeConfig> {
        let mut providers = Vec::new();
        for p in &self.providers {
            let (name, dev) = match p.split_once(':') {
                Some((n, d)) => (
                    n,
                    d.parse::<i32>().map_err(|_| {
                        PipelineError::Input(format!("[onnx] provider '{p}': bad device number"))
                    })?,
                ),
                None => (p.as_str(), 0),
            };
            providers.push(match name {
                "cpu" => ExecutionProvider::Cpu,
                "cuda" => ExecutionProvider::Cuda { device_id: dev },
                "tensorrt" => ExecutionProvider::TensorRt { device_id: dev },
                other => {
                    return Err(PipelineError::Input(format!(
                        "[onnx] unknown provider '{other}' (cpu | cuda[:N] | tensorrt[:N])"
                    )));
                }
            });
        }
        if !providers.contains(&ExecutionProvider::Cpu) {
            providers.push(ExecutionProvider::Cpu);
        }
        Ok(RuntimeConfig {
            library_path: self.library.clone(),
            execution_providers: providers,
            intra_threads: self.threads,
            ..RuntimeConfig::default()
        })
    }

    fn runtime(&self) -> Result<Runtime> {
        self.check()?;
        Ok(Runtime::new(self.runtime_config()?)?)
    }

    fn tokenizer(&self) -> Result<Arc<ClipTokenizer>> {
        Ok(Arc::new(ClipTokenizer::from_file(&self.vocabulary)?))
    }
}

/// The mapping half of an ONNX model set: GFM, ground head and image encoder.
pub struct OnnxMapping {
    /// `None` when posed without a ground head.
    gfm: Option<GeometricModel>,
    head: Option<(GroundHead, usize)>,
    image: ClipImageEncoder,
    resize: ResizeMode,
    posed: bool,
}

impl std::fmt::Debug for OnnxMapping {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxMapping")
            .field(
                "gfm",
                &self.gfm.as_ref().map(|g| &g.model().manifest().name),
            )
            .field("posed", &self.posed)
            .field("ground_layer", &self.head.as_ref().map(|h| h.1))
            .field("dim", &self.image.dim())
            .finish()
    }
}

impl OnnxMapping {
    /// Loads and validates the models (typed errors naming a missing file, input or output).
    pub fn load(spec: &OnnxModelSpec) -> Result<Self> {
        let rt = spec.runtime()?;
        let gfm = match &spec.gfm {
            Some(path) if spec.needs_gfm() => Some(GeometricModel::new(
                rt.load(path)?,
                GfmConfig {
                    resize_mode: spec.resize_mode()?,
                    map_to_original: true,
                },
            )?),
            _ => None,
        };
        let head = match (&spec.ground_head, spec.ground_layer, &gfm) {
            (Some(p), Some(layer), Some(gfm)) => {
                let h = GroundHead::load(p)?;
                if layer >= gfm.layer_count() {
                    return Err(PipelineError::Input(format!(
                        "[onnx] ground_layer = {layer}, but the GFM has {} layers",
                        gfm.layer_count()
                    )));
                }
                Some((h, layer))
            }
            _ => None,
        };
        let image = ClipImageEncoder::new(rt.load(&spec.image_encoder)?)?;
        Ok(Self {
            gfm,
            head,
            image,
            resize: spec.resize_mode()?,
            posed: spec.posed,
        })
    }

    /// Checks, before mapping starts, that images of `width x height` fit the models: the GFM's
    /// input size for them (width 518, height a multiple of 14) is the ground head's.
    pub fn check_image_size(&self, width: usize, height: usize) -> Result<()> {
        if self.gfm.is_none() {
            return Ok(());
        }
        let t = gfm::geometric::frame_transform(
            width,
            height,
            self.resize,
            gfm::geometric::VGGT_TARGET_SIZE,
            gfm::geometric::VGGT_PATCH_SIZE,
        )?;
        self.check_head(&t)
    }

    fn check_head(&self, t: &FrameTransform) -> Result<()> {
        if let Some((head, _)) = &self.head {
            let c = head.config();
            if (c.image_width, c.image_height) != (t.model_width, t.model_height) {
                return Err(PipelineError::Input(format!(
                    "the ground head was trained on {}x{} images, the GFM runs at {}x{}",
                    c.image_width, c.image_height, t.model_width, t.model_height
                )));
            }
        }
        Ok(())
    }

    /// Ground masks of one batch at the original image size from the head's logits.
    fn ground(
        &self,
        out: &gfm::geometric::GfmOutput,
        width: usize,
        height: usize,
    ) -> Result<Vec<Vec<bool>>> {
        let n = out.frames.len();
        let Some((head, layer)) = &self.head else {
            return Ok(vec![vec![false; width * height]; n]);
        };
        let t = out
            .tokens
            .iter()
            .find(|t| t.layer == *layer)
            .ok_or_else(|| {
                PipelineError::Input(format!("the GFM gave no tokens of layer {layer}"))
            })?;
        let c = head.config();
        let tr: &FrameTransform = &out.transform;
        self.check_head(tr)?;
        let (s, p, ch) = t.tokens.dim();
        let special = c.special_tokens;
        if special > t.special.dim().1 {
            return Err(PipelineError::Input(format!(
                "the ground head expects {special} special tokens, layer {layer} has {}",
                t.special.dim().1
            )));
        }
        let per = special + p;
        let mut flat: Vec<f32> = Vec::with_capacity(s * per * ch);
        for f in 0..s {
            for k in 0..special {
                flat.extend(t.special.slice(ndarray::s![f, k, ..]).iter());
            }
            flat.extend(t.tokens.slice(ndarray::s![f, .., ..]).iter());
        }
        let tokens = Tensor::from_vec(flat, (s, per, ch), &Device::Cpu)
            .map_err(|e| PipelineError::Input(format!("ground head input: {e}")))?;
        let logits = head.predict_logits(&tokens)?;
        let logits = logits
            .flatten_all()
            .and_then(|l| l.to_vec1::<f32>())
            .map_err(|e| PipelineError::Input(format!("ground head output: {e}")))?;
        let (mw, mh) = (tr.model_width, tr.model_height);
        let mut masks = Vec::with_capacity(s);
        for f in 0..s {
            let l = &logits[f * mw * mh..(f + 1) * mw * mh];
            let mut m = vec![false; width * height];
            for v in 0..height {
                for u in 0..width {
                    let (x, y) = tr.to_model(u as f64 + 0.5, v as f64 + 0.5);
                    m[v * width + u] =
                        gfm::image::sample_bilinear(l, mw, mh, x, y).is_some_and(|z| z > 0.0);
                }
            }
            masks.push(m);
        }
        Ok(masks)
    }
}

fn gfm_image(rgb: &memory::RgbImage) -> Result<gfm::RgbImage> {
    Ok(gfm::RgbImage::new(
        rgb.width as usize,
        rgb.height as usize,
        rgb.data.clone(),
    )?)
}

impl Models for OnnxMapping {
    fn dim(&self) -> usize {
        self.image.dim()
    }

    fn anchoring(&self) -> Anchoring {
        if self.posed {
            Anchoring::Posed
        } else {
            Anchoring::Projective
        }
    }

    fn geometry(&self, frames: &[SourceFrame], _submap: usize) -> Result<Vec<FrameGeometry>> {
        let Some(first) = frames.first() else {
            return Ok(Vec::new());
        };
        let (w, h) = (first.rgb.width, first.rgb.height);
        if let Some(f) = frames
            .iter()
            .find(|f| (f.rgb.width, f.rgb.height) != (w, h))
        {
            return Err(PipelineError::Input(format!(
                "frame {} is {}x{}, the submap's first frame {w}x{h}",
                f.index, f.rgb.width, f.rgb.height
            )));
        }
        let Some(gfm) = &self.gfm else {
            // posed without a ground head: the frames' own geometry, no ground
            return frames
                .iter()
                .map(|f| posed_geometry(f, vec![false; (w * h) as usize]))
                .collect();
        };
        let images = frames
            .iter()
            .map(|f| gfm_image(&f.rgb))
            .collect::<Result<Vec<_>>>()?;
        let layers: Vec<usize> = self.head.iter().map(|h| h.1).collect();
        let out = gfm.infer(&images, &layers)?;
        if out.frames.len() != frames.len() {
            return Err(PipelineError::Input(format!(
                "the GFM returned {} frames for {}",
                out.frames.len(),
                frames.len()
            )));
        }
        let ground = self.ground(&out, w as usize, h as usize)?;
        if self.posed {
            // the GFM ran for the ground head's tokens; depth and poses are the frames' own
            return frames
                .iter()
                .zip(ground)
                .map(|(f, g)| posed_geometry(f, g))
                .collect();
        }
        out.frames
            .into_iter()
            .zip(ground)
            .zip(frames)
            .map(|((g, ground), f)| {
                if (g.width, g.height) != (w as usize, h as usize) {
                    return Err(PipelineError::Input(format!(
                        "frame {}: the GFM geometry is {}x{}, the image {w}x{h}",
                        f.index, g.width, g.height
                    )));
                }
                let k = g.intrinsics;
                Ok(FrameGeometry {
                    depth: g.depth,
                    confidence: g.confidence,
                    ground,
                    intrinsics: memory::Intrinsics {
                        fx: k.fx,
                        fy: k.fy,
                        cx: k.cx,
                        cy: k.cy,
                        width: w,
                        height: h,
                        pixel_centre: memory::PixelCentre::Half,
                    },
                    submap_from_camera: g.camera_from_world.inverse().to_homogeneous(),
                })
            })
            .collect()
    }

    fn embed(&self, frame: &SourceFrame) -> Result<Vec<f32>> {
        Ok(self.image.encode(&gfm_image(&frame.rgb)?)?)
    }
}

/// The query half of an ONNX model set: text encoder and segmenter.
pub struct OnnxQuerying {
    /// Text encoder (CLIP-like).
    pub text: ClipTextEncoder,
    /// Segmenter.
    pub segmenter: TextSegmenter,
}

impl OnnxQuerying {
    /// Loads the text encoder and the segmenter; `dim` is the map's embedding dimension.
    pub fn load(spec: &OnnxModelSpec, dim: usize) -> Result<Self> {
        let rt = spec.runtime()?;
        let tok = spec.tokenizer()?;
        let text = ClipTextEncoder::new(rt.load(&spec.text_encoder)?, tok.clone())?;
        if text.dim() != dim {
            return Err(PipelineError::Input(format!(
                "the text encoder embeds in {} dimensions, the map's keyframes in {dim}",
                text.dim()
            )));
        }
        let segmenter = TextSegmenter::new(
            rt.load(&spec.segmenter)?,
            tok,
            SegmenterConfig {
                score_threshold: spec.segmenter_threshold,
                ..SegmenterConfig::default()
            },
        )?;
        Ok(Self { text, segmenter })
    }
}
