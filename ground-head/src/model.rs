//! The decoder network, its forward pass and its weights file.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{HeadConfig, UpsampleMode};
use crate::error::{GroundHeadError, Result};
use crate::infer;

/// Metadata key under which the JSON [`HeadConfig`] is stored in a weights file.
pub const CONFIG_METADATA_KEY: &str = "ground_head.config";
/// Metadata key of the file format tag.
pub const FORMAT_METADATA_KEY: &str = "format";
/// File format tag written into every weights file.
pub const FORMAT_TAG: &str = "ground-head/1";

/// One named parameter of the head with its shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamSpec {
    /// Name in the weights file.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Fan-in used by the initialisation (0 for biases).
    pub fan_in: usize,
}

/// The parameter list of a config, in a fixed order: `proj.weight [C, h0]`, `proj.bias [h0]`, then per stage
/// `stage{i}.weight [3, 3, h_i, h_{i+1}]` (HWIO layout: `[dy][dx][in][out]`), `stage{i}.bias`, and the 1x1
/// output layer `out.weight [h_last, 1]`, `out.bias [1]`.
pub fn param_specs(config: &HeadConfig) -> Vec<ParamSpec> {
    let spec = |name: String, shape: Vec<usize>, fan_in: usize| ParamSpec {
        name,
        shape,
        fan_in,
    };
    let h = &config.hidden;
    let mut specs = vec![
        spec(
            "proj.weight".into(),
            vec![config.in_channels, h[0]],
            config.in_channels,
        ),
        spec("proj.bias".into(), vec![h[0]], 0),
    ];
    for i in 0..config.stages() {
        specs.push(spec(
            format!("stage{i}.weight"),
            vec![3, 3, h[i], h[i + 1]],
            h[i] * 9,
        ));
        specs.push(spec(format!("stage{i}.bias"), vec![h[i + 1]], 0));
    }
    let last = h[h.len() - 1];
    specs.push(spec("out.weight".into(), vec![last, 1], last));
    specs.push(spec("out.bias".into(), vec![1], 0));
    specs
}

/// A ground-segmentation head: GFM tokens of one layer -> ground logits.
///
/// Parameters are candle [`Var`]s so the same object trains and infers.
#[derive(Debug, Clone)]
pub struct GroundHead {
    config: HeadConfig,
    vars: Vec<Var>,
}

impl GroundHead {
    /// A freshly initialised head (He-uniform weights `U(-sqrt(6/fan_in), sqrt(6/fan_in))` drawn from a
    /// ChaCha8 stream seeded by `seed`, zero biases; the output layer is scaled by 0.1). Deterministic.
    pub fn new(config: HeadConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let specs = param_specs(&config);
        let mut vars = Vec::with_capacity(specs.len());
        for s in &specs {
            let n: usize = s.shape.iter().product();
            let data: Vec<f32> = if s.fan_in == 0 {
                vec![0.0; n]
            } else {
                let scale = if s.name.starts_with("out.") { 0.1 } else { 1.0 };
                let bound = (6.0 / s.fan_in as f64).sqrt() * scale;
                (0..n)
                    .map(|_| rng.random_range(-bound..bound) as f32)
                    .collect()
            };
            vars.push(Var::from_tensor(&Tensor::from_vec(
                data,
                s.shape.as_slice(),
                &Device::Cpu,
            )?)?);
        }
        Ok(Self { config, vars })
    }

    /// The architecture.
    pub fn config(&self) -> &HeadConfig {
        &self.config
    }

    /// The trainable parameters, in [`param_specs`] order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// All parameters as flat `f32` vectors, in [`param_specs`] order (for comparisons and tests).
    pub fn weights(&self) -> Result<Vec<Vec<f32>>> {
        self.vars
            .iter()
            .map(|v| Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?))
            .collect()
    }

    /// Number of scalar parameters.
    pub fn num_parameters(&self) -> usize {
        self.vars.iter().map(|v| v.elem_count()).sum()
    }

    /// Checks that `tokens` is `[B, tokens_per_frame, in_channels]`, f32, and returns `B`.
    pub fn check_tokens(&self, tokens: &Tensor) -> Result<usize> {
        let c = &self.config;
        let dims = tokens.dims();
        let ok = dims.len() == 3
            && dims[1] == c.tokens_per_frame()
            && dims[2] == c.in_channels
            && tokens.dtype() == DType::F32;
        if !ok {
            return Err(GroundHeadError::TokenShape {
                expected: format!(
                    "f32 [B, {} (= {} special + {}x{} patches), {}]",
                    c.tokens_per_frame(),
                    c.special_tokens,
                    c.grid_height(),
                    c.grid_width(),
                    c.in_channels
                ),
                got: format!("{:?} {:?}", tokens.dtype(), dims),
            });
        }
        Ok(dims[0])
    }

    /// Native-resolution logits `[B, 1, gh * 2^s, gw * 2^s]` (the training output). Tracks gradients.
    pub fn forward(&self, tokens: &Tensor) -> Result<Tensor> {
        let params: Vec<Tensor> = self.vars.iter().map(|v| v.as_tensor().clone()).collect();
        self.forward_with(tokens, &params)
    }

    /// Same network as [`Self::forward`], for inference: no autodiff graph, and a separate
    /// implementation ([`crate::infer`] docs: GEMMs on candle, convolutions as output shifts, plain
    /// loops for the rest) that agrees with `forward` to float rounding (tested).
    pub fn forward_inference(&self, tokens: &Tensor) -> Result<Tensor> {
        let m = self.infer_native(tokens)?;
        Ok(Tensor::from_vec(m.data, (m.b, 1, m.h, m.w), &Device::Cpu)?)
    }

    fn infer_native(&self, tokens: &Tensor) -> Result<infer::Map> {
        let b = self.check_tokens(tokens)?;
        let c = &self.config;
        let (gh, gw) = (c.grid_height(), c.grid_width());
        let hw = gh * gw;
        let x = if c.special_tokens > 0 {
            tokens.narrow(1, c.special_tokens, hw)?
        } else {
            tokens.clone()
        };
        let x = x.contiguous()?.reshape((b * hw, c.in_channels))?;
        let p: Vec<Tensor> = self.vars.iter().map(|v| v.as_tensor().detach()).collect();
        let vec = |t: &Tensor| -> Result<Vec<f32>> { Ok(t.flatten_all()?.to_vec1()?) };
        let data = infer::dense_relu(&x, &p[0], &vec(&p[1])?)?;
        let mut m = infer::Map {
            b,
            h: gh,
            w: gw,
            c: c.hidden[0],
            data,
        };
        let stages = c.stages();
        for i in 0..stages {
            m = infer::conv3x3_relu(&m, &vec(&p[2 + 2 * i])?, &vec(&p[3 + 2 * i])?);
            if i + 1 < stages {
                m = infer::upsample2x(&m, c.upsample);
            }
        }
        let n = p.len();
        let bias = vec(&p[n - 1])?.first().copied().unwrap_or(0.0);
        let mut logits = infer::logits(&m, &vec(&p[n - 2])?, bias);
        if stages > 0 {
            logits = infer::upsample2x(&logits, c.upsample);
        }
        Ok(logits)
    }

    fn forward_with(&self, tokens: &Tensor, p: &[Tensor]) -> Result<Tensor> {
        let b = self.check_tokens(tokens)?;
        let c = &self.config;
        let (gh, gw) = (c.grid_height(), c.grid_width());
        let hw = gh * gw;
        let x = if c.special_tokens > 0 {
            tokens.narrow(1, c.special_tokens, hw)?
        } else {
            tokens.clone()
        };
        // 1x1 projection as one GEMM over all patches: [B*hw, C] x [C, h0]. Feature maps stay NHWC.
        let x = x.contiguous()?.reshape((b * hw, c.in_channels))?;
        let x = x.matmul(&p[0])?.broadcast_add(&p[1])?.relu()?;
        let mut x = x.reshape((b, gh, gw, c.hidden[0]))?;
        let stages = c.stages();
        for i in 0..stages.saturating_sub(1) {
            x = conv3x3_nhwc(&x, &p[2 + 2 * i], &p[3 + 2 * i])?.relu()?;
            x = upsample2x_nhwc(&x, c.upsample)?;
        }
        if stages > 0 {
            x = conv3x3_nhwc(&x, &p[2 * stages], &p[1 + 2 * stages])?.relu()?;
        }
        // The 1x1 output layer commutes with the (linear, weights summing to 1) upsampling, so the last
        // stage upsamples the 1-channel logit map instead of its h_s-channel input: same result, less work.
        let (_, oh, ow, ch) = x.dims4()?;
        let n = p.len();
        let logits = x
            .reshape((b * oh * ow, ch))?
            .matmul(&p[n - 2])?
            .broadcast_add(&p[n - 1])?
            .reshape((b, oh, ow, 1))?;
        let logits = if stages > 0 {
            upsample2x_nhwc(&logits, c.upsample)?
        } else {
            logits
        };
        let (_, oh, ow, _) = logits.dims4()?;
        Ok(logits.reshape((b, 1, oh, ow))?)
    }

    /// Ground logits at image resolution, `[B, 1, image_height, image_width]` (bilinear resize of the native
    /// logits, `align_corners = false`). No autodiff graph. Accepts any batch size (17 frames in the paper).
    pub fn predict_logits(&self, tokens: &Tensor) -> Result<Tensor> {
        let native = self.infer_native(tokens)?;
        let c = &self.config;
        let (h, w) = (c.image_height, c.image_width);
        let data = if native.h == h && native.w == w {
            native.data
        } else {
            infer::resize_bilinear(&native, h, w)
        };
        Ok(Tensor::from_vec(data, (native.b, 1, h, w), &Device::Cpu)?)
    }

    /// Ground masks at image resolution (`logit > 0`, i.e. probability > 0.5), one per frame, row-major.
    pub fn predict_masks(&self, tokens: &Tensor) -> Result<Vec<Vec<bool>>> {
        let logits = self.predict_logits(tokens)?;
        let b = logits.dim(0)?;
        let flat = logits.flatten_all()?.to_vec1::<f32>()?;
        let per = flat.len() / b.max(1);
        Ok(flat
            .chunks(per.max(1))
            .map(|f| f.iter().map(|&z| z > 0.0).collect())
            .collect())
    }

    /// Serialises the weights to safetensors bytes with the config (JSON) in the metadata.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let specs = param_specs(&self.config);
        let mut buffers = Vec::with_capacity(specs.len());
        for v in &self.vars {
            let vals = v.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            buffers.push(
                vals.iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect::<Vec<u8>>(),
            );
        }
        let mut views = Vec::with_capacity(specs.len());
        for (s, buf) in specs.iter().zip(&buffers) {
            views.push((
                s.name.clone(),
                safetensors::tensor::TensorView::new(
                    safetensors::Dtype::F32,
                    s.shape.clone(),
                    buf,
                )?,
            ));
        }
        let mut meta = HashMap::new();
        meta.insert(
            CONFIG_METADATA_KEY.to_string(),
            serde_json::to_string(&self.config)?,
        );
        meta.insert(FORMAT_METADATA_KEY.to_string(), FORMAT_TAG.to_string());
        Ok(safetensors::serialize(views, Some(meta))?)
    }

    /// Parses safetensors bytes written by [`Self::to_bytes`]; the architecture comes from the metadata.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, metadata) = safetensors::SafeTensors::read_metadata(bytes)?;
        let json = metadata
            .metadata()
            .as_ref()
            .and_then(|m| m.get(CONFIG_METADATA_KEY))
            .ok_or_else(|| {
                GroundHeadError::Metadata(format!("no `{CONFIG_METADATA_KEY}` entry"))
            })?;
        let config: HeadConfig =
            serde_json::from_str(json).map_err(|e| GroundHeadError::Metadata(e.to_string()))?;
        config.validate()?;
        let st = safetensors::SafeTensors::deserialize(bytes)?;
        let mut vars = Vec::new();
        for s in param_specs(&config) {
            let view = st
                .tensor(&s.name)
                .map_err(|_| GroundHeadError::MissingTensor(s.name.clone()))?;
            if view.dtype() != safetensors::Dtype::F32 || view.shape() != s.shape.as_slice() {
                return Err(GroundHeadError::TensorMismatch {
                    name: s.name.clone(),
                    expected: s.shape.clone(),
                    got: format!("{:?} {:?}", view.dtype(), view.shape()),
                });
            }
            let vals: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            vars.push(Var::from_tensor(&Tensor::from_vec(
                vals,
                s.shape.as_slice(),
                &Device::Cpu,
            )?)?);
        }
        Ok(Self { config, vars })
    }

    /// Writes the weights file atomically (a temporary file in the same folder, then a rename), so an
    /// interrupted save never leaves a truncated file at `path`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        write_atomic(path, &bytes)
    }

    /// Reads a weights file written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path)?;
        Self::from_bytes(&bytes)
    }
}

/// Writes `bytes` to `path` through a sibling temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "weights".into());
    let tmp = path.with_file_name(format!(".{file_name}.tmp{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// 3x3 convolution (padding 1) plus bias on an NHWC map, as im2col + one GEMM:
/// `y[b, i, j, o] = bias[o] + sum_{dy, dx, c} x[b, i + dy - 1, j + dx - 1, c] w[dy, dx, c, o]`.
/// (candle's CPU `conv2d` is several times slower for these small channel counts.)
fn conv3x3_nhwc(x: &Tensor, w: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (b, h, wd, ci) = x.dims4()?;
    let co = w.dim(3)?;
    let padded = x.pad_with_zeros(1, 1, 1)?.pad_with_zeros(2, 1, 1)?;
    let mut cols = Vec::with_capacity(9);
    for dy in 0..3 {
        let rows = padded.narrow(1, dy, h)?;
        for dx in 0..3 {
            cols.push(rows.narrow(2, dx, wd)?.contiguous()?);
        }
    }
    let cols = Tensor::cat(&cols, 3)?.reshape((b * h * wd, 9 * ci))?;
    let y = cols
        .matmul(&w.reshape((9 * ci, co))?)?
        .broadcast_add(bias)?;
    Ok(y.reshape((b, h, wd, co))?)
}

/// 2x upsampling of an NCHW map `[B, C, H, W]` (see [`UpsampleMode`]); differentiable for both modes.
pub fn upsample2x(x: &Tensor, mode: UpsampleMode) -> Result<Tensor> {
    let x = upsample2x_dim(x, 3, mode)?;
    upsample2x_dim(&x, 2, mode)
}

/// 2x upsampling of an NHWC map `[B, H, W, C]`.
fn upsample2x_nhwc(x: &Tensor, mode: UpsampleMode) -> Result<Tensor> {
    let x = upsample2x_dim(x, 2, mode)?;
    upsample2x_dim(&x, 1, mode)
}

/// 2x along one dim: nearest (`[x, x]` interleaved) or bilinear (`align_corners = false`, edge replicate).
fn upsample2x_dim(x: &Tensor, dim: usize, mode: UpsampleMode) -> Result<Tensor> {
    let n = x.dim(dim)?;
    let (even, odd) = match mode {
        UpsampleMode::Nearest => (x.clone(), x.clone()),
        UpsampleMode::Bilinear => {
            let (prev, next) = if n == 1 {
                (x.clone(), x.clone())
            } else {
                let first = x.narrow(dim, 0, 1)?;
                let last = x.narrow(dim, n - 1, 1)?;
                (
                    Tensor::cat(&[&first, &x.narrow(dim, 0, n - 1)?], dim)?,
                    Tensor::cat(&[&x.narrow(dim, 1, n - 1)?, &last], dim)?,
                )
            };
            (
                ((x * 0.75)? + (prev * 0.25)?)?,
                ((x * 0.75)? + (next * 0.25)?)?,
            )
        }
    };
    let stacked = Tensor::stack(&[&even, &odd], dim + 1)?;
    let mut shape = x.dims().to_vec();
    shape[dim] *= 2;
    Ok(stacked.reshape(shape)?)
}
