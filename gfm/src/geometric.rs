//! Geometric foundation models (VGGT; Depth Anything 3 as a drop-in): preprocessing, the 9-D pose
//! encoding, per-layer token taps, and mapping of the results back to the original image size.
//!
//! # Preprocessing (VGGT `load_and_preprocess_images`)
//! *Crop* (VGGT's default): width -> 518, height -> `round(h * 518 / w / 14) * 14` (Python's
//! round-half-even), PIL bicubic, values in [0, 1]; if the height exceeds 518 its centre 518 rows are
//! kept. *Pad*: the longer side -> 518, the other rounded to a multiple of 14 the same way, then padded
//! with white (1.0) to 518 x 518, centred. Finally the manifest's normalization `(x - mean) / std`.
//!
//! A continuous coordinate `x` of the original image (pixel `i` centred at `i + 0.5`) lands at
//! `x' = s x + o` in the model's image, with `s = w'/w` (per axis) and `o` the pad offset or minus the
//! crop offset ([`FrameTransform`]).
//!
//! # Pose encoding (VGGT `pose_encoding_to_extri_intri`)
//! `[t_x, t_y, t_z, q_x, q_y, q_z, q_w, fov_h, fov_w]`: `R = R(q / |q|)` (scalar-last quaternion),
//! extrinsic `[R | t]` = **camera_from_world** (OpenCV axes: x right, y down, z forward; the world
//! frame is the first frame's camera), and with the model image `W' x H'`:
//! `f_y = (H'/2) / tan(fov_h / 2)`, `f_x = (W'/2) / tan(fov_w / 2)`, `c = (W'/2, H'/2)`.
//! Mapped back: `f_x = f_x' / s_x`, `c_x = (c_x' - o_x) / s_x` (same for y), in the half-pixel-centre
//! convention (pixel `(u, v)` centred at `(u + 0.5, v + 0.5)`, upstream VGGT's).
//!
//! # Tokens
//! Each per-layer output has shape `[S, n_special + P, C]` (VGGT: 5 special tokens = 1 camera + 4
//! register, `P = (H'/14) (W'/14)`, `C = 2048`). [`LayerTokens`] splits them into special and patch
//! tokens with the patch grid `(H'/14, W'/14)` in row-major order.

use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use ndarray::{Array3, Array4, ArrayD, Axis, IxDyn, s};

use crate::error::{GfmError, Result};
use crate::image::{RgbImage, resize_bicubic_u8, sample_bilinear};
use crate::manifest::ModelFamily;
use crate::runtime::{InputTensor, Model};

/// VGGT's input width (and the side of the padded square).
pub const VGGT_TARGET_SIZE: usize = 518;
/// VGGT / DA3 patch size.
pub const VGGT_PATCH_SIZE: usize = 14;
/// VGGT's special tokens before the patch tokens: 1 camera + 4 register.
pub const VGGT_SPECIAL_TOKENS: usize = 5;
/// VGGT's aggregator depth (layers with tokens).
pub const VGGT_LAYERS: usize = 24;
/// Depth Anything 3 LARGE layers.
pub const DA3_LARGE_LAYERS: usize = 24;
/// Depth Anything 3 GIANT layers.
pub const DA3_GIANT_LAYERS: usize = 40;

/// How frames are brought to the model's size (VGGT `load_and_preprocess_images` modes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ResizeMode {
    /// Width to 518, height to a multiple of 14, centre-crop to 518 if taller (VGGT's default).
    #[default]
    Crop,
    /// Longer side to 518, pad with white to 518 x 518.
    Pad,
}

/// Where original continuous pixel coordinates land in the model's image: `x' = scale_x x + offset_x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTransform {
    /// Original width.
    pub orig_width: usize,
    /// Original height.
    pub orig_height: usize,
    /// Model input width.
    pub model_width: usize,
    /// Model input height.
    pub model_height: usize,
    /// Horizontal scale.
    pub scale_x: f64,
    /// Vertical scale.
    pub scale_y: f64,
    /// Horizontal offset (pad; negative for a crop).
    pub offset_x: f64,
    /// Vertical offset (pad; negative for a crop).
    pub offset_y: f64,
}

impl FrameTransform {
    /// Model-image coordinates of an original continuous coordinate.
    pub fn to_model(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.scale_x * x + self.offset_x,
            self.scale_y * y + self.offset_y,
        )
    }
}

/// Python's `round` (half to even).
fn py_round(x: f64) -> f64 {
    let r = x.round();
    if (x - x.trunc()).abs() == 0.5 {
        2.0 * (x / 2.0).round()
    } else {
        r
    }
}

/// Computes the resize/crop/pad geometry of one frame.
pub fn frame_transform(
    width: usize,
    height: usize,
    mode: ResizeMode,
    target: usize,
    patch: usize,
) -> Result<FrameTransform> {
    if width == 0 || height == 0 || target == 0 || patch == 0 {
        return Err(GfmError::InvalidInput(
            "zero image size, target or patch".into(),
        ));
    }
    let (w, h) = (width as f64, height as f64);
    let multiple = |v: f64| -> usize {
        (py_round(v / patch as f64) * patch as f64).max(patch as f64) as usize
    };
    let (new_w, new_h) = match mode {
        ResizeMode::Crop => (target, multiple(h * (target as f64 / w))),
        ResizeMode::Pad => {
            if width >= height {
                (target, multiple(h * (target as f64 / w)))
            } else {
                (multiple(w * (target as f64 / h)), target)
            }
        }
    };
    let scale_x = new_w as f64 / w;
    let scale_y = new_h as f64 / h;
    let (model_w, model_h, ox, oy) = match mode {
        ResizeMode::Crop => {
            if new_h > target {
                (new_w, target, 0.0, -(((new_h - target) / 2) as f64))
            } else {
                (new_w, new_h, 0.0, 0.0)
            }
        }
        ResizeMode::Pad => {
            let pad_left = (target - new_w.min(target)) / 2;
            let pad_top = (target - new_h.min(target)) / 2;
            (target, target, pad_left as f64, pad_top as f64)
        }
    };
    Ok(FrameTransform {
        orig_width: width,
        orig_height: height,
        model_width: model_w,
        model_height: model_h,
        scale_x,
        scale_y,
        offset_x: ox,
        offset_y: oy,
    })
}

/// A preprocessed batch.
#[derive(Debug, Clone)]
pub struct Preprocessed {
    /// `[S, 3, H', W']`, normalized.
    pub images: Array4<f32>,
    /// The geometry shared by all frames.
    pub transform: FrameTransform,
}

/// Preprocesses frames of one size as VGGT does (see the module docs), then `(x - mean) / std`.
pub fn preprocess(
    frames: &[RgbImage],
    mode: ResizeMode,
    mean: [f32; 3],
    std: [f32; 3],
) -> Result<Preprocessed> {
    let Some(first) = frames.first() else {
        return Err(GfmError::InvalidInput("empty batch of frames".into()));
    };
    if frames
        .iter()
        .any(|f| f.width != first.width || f.height != first.height)
    {
        return Err(GfmError::InvalidInput(
            "all frames of a batch must have the same size".into(),
        ));
    }
    let t = frame_transform(
        first.width,
        first.height,
        mode,
        VGGT_TARGET_SIZE,
        VGGT_PATCH_SIZE,
    )?;
    let new_w = (t.scale_x * first.width as f64).round() as usize;
    let new_h = (t.scale_y * first.height as f64).round() as usize;
    let (mw, mh) = (t.model_width, t.model_height);
    let mut images = Array4::<f32>::zeros((frames.len(), 3, mh, mw));
    for (i, f) in frames.iter().enumerate() {
        let r = resize_bicubic_u8(f, new_w, new_h)?;
        for c in 0..3 {
            let fill = (1.0 - mean[c]) / std[c];
            let mut plane = images.slice_mut(s![i, c, .., ..]);
            plane.fill(fill);
            for y in 0..mh {
                let sy = y as i64 - t.offset_y as i64;
                if sy < 0 || sy >= new_h as i64 {
                    continue;
                }
                for x in 0..mw {
                    let sx = x as i64 - t.offset_x as i64;
                    if sx < 0 || sx >= new_w as i64 {
                        continue;
                    }
                    let v = f32::from(r.data[(sy as usize * new_w + sx as usize) * 3 + c]) / 255.0;
                    plane[[y, x]] = (v - mean[c]) / std[c];
                }
            }
        }
    }
    Ok(Preprocessed {
        images,
        transform: t,
    })
}

/// Pinhole intrinsics in the half-pixel-centre convention (pixel `(u, v)` centred at `(u+0.5, v+0.5)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along u (pixels).
    pub fx: f64,
    /// Focal length along v (pixels).
    pub fy: f64,
    /// Principal point u (continuous pixels).
    pub cx: f64,
    /// Principal point v (continuous pixels).
    pub cy: f64,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
}

/// Decodes VGGT's 9-D pose encoding for a `width x height` model image into
/// (camera_from_world, intrinsics); see the module docs.
pub fn decode_pose_encoding(
    enc: &[f32],
    width: usize,
    height: usize,
) -> Result<(Isometry3<f64>, Intrinsics)> {
    if enc.len() != 9 || enc.iter().any(|v| !v.is_finite()) {
        return Err(GfmError::BadTensor {
            name: "pose_enc".into(),
            message: format!("need 9 finite values, got {enc:?}"),
        });
    }
    let e: Vec<f64> = enc.iter().map(|&v| f64::from(v)).collect();
    let q = Quaternion::new(e[6], e[3], e[4], e[5]);
    if q.norm() < 1e-12 {
        return Err(GfmError::BadTensor {
            name: "pose_enc".into(),
            message: "zero quaternion".into(),
        });
    }
    let rot = UnitQuaternion::from_quaternion(q);
    let (fov_h, fov_w) = (e[7], e[8]);
    if !(fov_h > 0.0 && fov_h < std::f64::consts::PI && fov_w > 0.0 && fov_w < std::f64::consts::PI)
    {
        return Err(GfmError::BadTensor {
            name: "pose_enc".into(),
            message: format!("field of view ({fov_h}, {fov_w}) outside (0, pi)"),
        });
    }
    let (w, h) = (width as f64, height as f64);
    let k = Intrinsics {
        fx: (w / 2.0) / (fov_w / 2.0).tan(),
        fy: (h / 2.0) / (fov_h / 2.0).tan(),
        cx: w / 2.0,
        cy: h / 2.0,
        width,
        height,
    };
    Ok((
        Isometry3::from_parts(Translation3::new(e[0], e[1], e[2]), rot),
        k,
    ))
}

/// Encodes a camera as VGGT's 9-D pose encoding (inverse of [`decode_pose_encoding`]).
pub fn encode_pose(camera_from_world: &Isometry3<f64>, k: &Intrinsics) -> [f32; 9] {
    let t = camera_from_world.translation.vector;
    let q = camera_from_world.rotation.quaternion();
    let fov_h = 2.0 * ((k.height as f64 / 2.0) / k.fy).atan();
    let fov_w = 2.0 * ((k.width as f64 / 2.0) / k.fx).atan();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w, fov_h, fov_w].map(|v| v as f32)
}

/// Tokens of one layer.
#[derive(Debug, Clone)]
pub struct LayerTokens {
    /// Layer index (0-based).
    pub layer: usize,
    /// Patch tokens `[S, P, C]`, `P = grid.0 * grid.1`, row-major over the patch grid.
    pub tokens: Array3<f32>,
    /// Special tokens `[S, n_special, C]` (VGGT: camera, then 4 register tokens).
    pub special: Array3<f32>,
    /// Patch grid (rows, cols) = (H'/patch, W'/patch).
    pub grid: (usize, usize),
}

/// Drops a leading batch dimension of size 1 when the array has one more axis than expected.
fn squeeze_batch(a: ArrayD<f32>, rank: usize) -> ArrayD<f32> {
    if a.ndim() == rank + 1 && a.shape()[0] == 1 {
        a.index_axis_move(Axis(0), 0)
    } else {
        a
    }
}

/// Runs any model with per-layer token outputs (VGGT, DA3, a ViT) on `images` `[S, 3, H, W]`
/// (already normalized) and returns the tokens of `layers`, split into special and patch tokens.
/// Other outputs named in `extra` are returned too.
pub fn run_with_tokens(
    model: &Model,
    images: &Array4<f32>,
    layers: &[usize],
    extra: &[&str],
) -> Result<(Vec<LayerTokens>, crate::runtime::Outputs)> {
    let m = model.manifest();
    let input = m
        .image_input()
        .map(|i| i.name.clone())
        .or_else(|| model.inputs().first().map(|i| i.name.clone()))
        .ok_or_else(|| GfmError::InvalidInput("model has no inputs".into()))?;
    let patch = m.patch_size.unwrap_or(VGGT_PATCH_SIZE);
    let (s_len, _, h, w) = images.dim();
    if !h.is_multiple_of(patch) || !w.is_multiple_of(patch) {
        return Err(GfmError::InvalidInput(format!(
            "image {w}x{h} is not a multiple of the patch size {patch}"
        )));
    }
    let grid = (h / patch, w / patch);
    let mut names = Vec::new();
    for &l in layers {
        if l >= m.layer_count {
            return Err(GfmError::InvalidInput(format!(
                "layer {l} requested, model has {}",
                m.layer_count
            )));
        }
        names.push(m.layer_output_name(l).ok_or_else(|| {
            GfmError::InvalidInput("model has no per-layer token outputs".into())
        })?);
    }
    let mut wanted: Vec<&str> = names.iter().map(String::as_str).collect();
    wanted.extend_from_slice(extra);
    let rank = model
        .inputs()
        .iter()
        .find(|i| i.name == input)
        .map_or(4, |i| i.shape.len());
    let arr = if rank == 5 {
        images.clone().insert_axis(Axis(0)).into_dyn()
    } else {
        images.clone().into_dyn()
    };
    let mut outs = model.run(&[(input.as_str(), InputTensor::F32(arr))], &wanted)?;
    let mut result = Vec::new();
    for (&l, name) in layers.iter().zip(&names) {
        let a = outs.remove(name).ok_or_else(|| GfmError::BadTensor {
            name: name.clone(),
            message: "missing".into(),
        })?;
        let a = squeeze_batch(a, 3);
        let sh = a.shape().to_vec();
        let p = grid.0 * grid.1;
        let n_special = m.special_tokens;
        if sh.len() != 3 || sh[0] != s_len || sh[1] != n_special + p {
            return Err(GfmError::BadTensor {
                name: name.clone(),
                message: format!("shape {sh:?}, expected [{s_len}, {n_special} + {p}, C]"),
            });
        }
        let a = a
            .into_dimensionality::<ndarray::Ix3>()
            .map_err(|e| GfmError::BadTensor {
                name: name.clone(),
                message: e.to_string(),
            })?;
        result.push(LayerTokens {
            layer: l,
            special: a.slice(s![.., ..n_special, ..]).to_owned(),
            tokens: a.slice(s![.., n_special.., ..]).to_owned(),
            grid,
        });
    }
    Ok((result, outs))
}

/// Configuration of the GFM adapter.
#[derive(Debug, Clone, PartialEq)]
pub struct GfmConfig {
    /// Crop (VGGT default) or pad.
    pub resize_mode: ResizeMode,
    /// Map depth, confidence, points and intrinsics back to the original image size.
    pub map_to_original: bool,
}

impl Default for GfmConfig {
    fn default() -> Self {
        Self {
            resize_mode: ResizeMode::Crop,
            map_to_original: true,
        }
    }
}

/// Per-frame geometry.
#[derive(Debug, Clone)]
pub struct FrameGeometry {
    /// Width of `depth` / `confidence`.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Depth along the optical axis, row-major; NaN where the model did not see the pixel (crop).
    pub depth: Vec<f32>,
    /// Depth confidence (VGGT: `1 + exp(x)` >= 1); 0 where unseen.
    pub confidence: Vec<f32>,
    /// Camera-from-world pose (world = first frame's camera).
    pub camera_from_world: Isometry3<f64>,
    /// Intrinsics for `width x height`.
    pub intrinsics: Intrinsics,
    /// World points `[x, y, z]` per pixel, if the model has the `world_points` head.
    pub world_points: Option<Vec<[f32; 3]>>,
}

/// Output of one GFM batch.
#[derive(Debug, Clone)]
pub struct GfmOutput {
    /// One entry per input frame.
    pub frames: Vec<FrameGeometry>,
    /// Tokens of the requested layers.
    pub tokens: Vec<LayerTokens>,
    /// The preprocessing geometry.
    pub transform: FrameTransform,
}

/// A VGGT / Depth Anything 3 model behind the adapter.
#[derive(Debug, Clone)]
pub struct GeometricModel {
    model: Arc<Model>,
    config: GfmConfig,
    depth: String,
    depth_conf: String,
    pose_enc: String,
    world_points: Option<String>,
    mean: [f32; 3],
    std: [f32; 3],
}

impl GeometricModel {
    /// Wraps a loaded model of family `vggt` or `da3` whose manifest names depth, confidence and pose
    /// outputs (by role or by VGGT's names `depth`, `depth_conf`, `pose_enc`, `world_points`).
    pub fn new(model: Arc<Model>, config: GfmConfig) -> Result<Self> {
        let m = model.manifest();
        if !matches!(m.family, ModelFamily::Vggt | ModelFamily::Da3) {
            return Err(GfmError::InvalidInput(format!(
                "family {:?} is not a geometric model",
                m.family
            )));
        }
        let need = |role: &str| -> Result<String> {
            m.output_for(role, role)
                .map(|o| o.name.clone())
                .ok_or_else(|| GfmError::MissingOutput {
                    model: m.name.clone(),
                    name: role.to_string(),
                    available: m.outputs.iter().map(|o| o.name.clone()).collect(),
                })
        };
        let depth = need("depth")?;
        let depth_conf = need("depth_conf")?;
        let pose_enc = need("pose_enc")?;
        let world_points = m
            .output_for("world_points", "world_points")
            .map(|o| o.name.clone())
            .filter(|n| model.has_output(n));
        let input = m
            .image_input()
            .ok_or_else(|| GfmError::InvalidInput("manifest has no image input".into()))?;
        let three = |v: &Option<Vec<f32>>, d: f32| -> Result<[f32; 3]> {
            match v {
                None => Ok([d; 3]),
                Some(v) if v.len() == 3 => Ok([v[0], v[1], v[2]]),
                Some(v) => Err(GfmError::InvalidInput(format!(
                    "normalization needs 3 values, got {}",
                    v.len()
                ))),
            }
        };
        let mean = three(&input.mean, 0.0)?;
        let std = three(&input.std, 1.0)?;
        Ok(Self {
            model,
            config,
            depth,
            depth_conf,
            pose_enc,
            world_points,
            mean,
            std,
        })
    }

    /// The underlying model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// Number of layers with tokens.
    pub fn layer_count(&self) -> usize {
        self.model.manifest().layer_count
    }

    /// Preprocesses frames with this model's normalization.
    pub fn preprocess(&self, frames: &[RgbImage]) -> Result<Preprocessed> {
        preprocess(frames, self.config.resize_mode, self.mean, self.std)
    }

    /// Runs a batch (VGGT-SLAM: 16 keyframes + 1 overlap frame) and returns per-frame geometry and the
    /// tokens of `layers`.
    pub fn infer(&self, frames: &[RgbImage], layers: &[usize]) -> Result<GfmOutput> {
        let pre = self.preprocess(frames)?;
        let mut extra = vec![
            self.depth.as_str(),
            self.depth_conf.as_str(),
            self.pose_enc.as_str(),
        ];
        if let Some(w) = &self.world_points {
            extra.push(w);
        }
        let (tokens, mut outs) = run_with_tokens(&self.model, &pre.images, layers, &extra)?;
        let t = pre.transform;
        let s_len = frames.len();
        let (mw, mh) = (t.model_width, t.model_height);
        let mut take = |name: &str, shape: &[usize]| -> Result<ArrayD<f32>> {
            let a = outs.remove(name).ok_or_else(|| GfmError::BadTensor {
                name: name.into(),
                message: "missing".into(),
            })?;
            let mut a = squeeze_batch(a, shape.len());
            if a.shape() != shape && a.len() == shape.iter().product::<usize>() {
                // e.g. depth [S, H, W] instead of [S, H, W, 1]
                a = a
                    .into_shape_with_order(IxDyn(shape))
                    .map_err(|e| GfmError::BadTensor {
                        name: name.into(),
                        message: e.to_string(),
                    })?;
            }
            if a.shape() != shape {
                return Err(GfmError::BadTensor {
                    name: name.into(),
                    message: format!("shape {:?}, expected {shape:?}", a.shape()),
                });
            }
            Ok(a.as_standard_layout().to_owned())
        };
        let depth = take(&self.depth, &[s_len, mh, mw])?;
        let conf = take(&self.depth_conf, &[s_len, mh, mw])?;
        let pose = take(&self.pose_enc, &[s_len, 9])?;
        let points = match &self.world_points {
            Some(n) => Some(take(n, &[s_len, mh, mw, 3])?),
            None => None,
        };
        let mut out_frames = Vec::with_capacity(s_len);
        for i in 0..s_len {
            let enc: Vec<f32> = pose.slice(s![i, ..]).iter().copied().collect();
            let (camera_from_world, k) = decode_pose_encoding(&enc, mw, mh)?;
            let d: Vec<f32> = depth.slice(s![i, .., ..]).iter().copied().collect();
            let c: Vec<f32> = conf.slice(s![i, .., ..]).iter().copied().collect();
            let p: Option<Vec<[f32; 3]>> = points.as_ref().map(|p| {
                p.slice(s![i, .., .., ..]).as_slice().map_or_else(
                    || {
                        p.slice(s![i, .., .., ..])
                            .iter()
                            .copied()
                            .collect::<Vec<f32>>()
                            .chunks_exact(3)
                            .map(|c| [c[0], c[1], c[2]])
                            .collect()
                    },
                    |sl| sl.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                )
            });
            let frame = if self.config.map_to_original {
                map_back(&t, &d, &c, p.as_deref(), camera_from_world, &k)
            } else {
                FrameGeometry {
                    width: mw,
                    height: mh,
                    depth: d,
                    confidence: c,
                    camera_from_world,
                    intrinsics: k,
                    world_points: p,
                }
            };
            out_frames.push(frame);
        }
        Ok(GfmOutput {
            frames: out_frames,
            tokens,
            transform: t,
        })
    }
}

/// Maps model-resolution results back to the original size: bilinear resampling of depth, confidence
/// and points at `x' = s x + o` (NaN / 0 outside the model's view) and `f = f'/s`, `c = (c' - o)/s`.
pub fn map_back(
    t: &FrameTransform,
    depth: &[f32],
    conf: &[f32],
    points: Option<&[[f32; 3]]>,
    camera_from_world: Isometry3<f64>,
    k: &Intrinsics,
) -> FrameGeometry {
    let (w, h) = (t.orig_width, t.orig_height);
    let (mw, mh) = (t.model_width, t.model_height);
    let mut d_out = vec![f32::NAN; w * h];
    let mut c_out = vec![0.0f32; w * h];
    let planes: Option<[Vec<f32>; 3]> =
        points.map(|p| [0, 1, 2].map(|c| p.iter().map(|v| v[c]).collect()));
    let mut p_out = points.map(|_| vec![[f32::NAN; 3]; w * h]);
    for v in 0..h {
        for u in 0..w {
            let (x, y) = t.to_model(u as f64 + 0.5, v as f64 + 0.5);
            let idx = v * w + u;
            if let Some(dv) = sample_bilinear(depth, mw, mh, x, y) {
                d_out[idx] = dv;
                c_out[idx] = sample_bilinear(conf, mw, mh, x, y).unwrap_or(0.0);
                if let (Some(pl), Some(po)) = (&planes, p_out.as_mut()) {
                    for c in 0..3 {
                        po[idx][c] = sample_bilinear(&pl[c], mw, mh, x, y).unwrap_or(f32::NAN);
                    }
                }
            }
        }
    }
    let intrinsics = Intrinsics {
        fx: k.fx / t.scale_x,
        fy: k.fy / t.scale_y,
        cx: (k.cx - t.offset_x) / t.scale_x,
        cy: (k.cy - t.offset_y) / t.scale_y,
        width: w,
        height: h,
    };
    FrameGeometry {
        width: w,
        height: h,
        depth: d_out,
        confidence: c_out,
        camera_from_world,
        intrinsics,
        world_points: p_out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_geometry_matches_vggt() {
        // 640x480 -> 518 x round(388.5/14)*14 = 518 x 392
        let t = frame_transform(640, 480, ResizeMode::Crop, 518, 14).unwrap();
        assert_eq!((t.model_width, t.model_height), (518, 392));
        // portrait 480x640 -> height 690.67 -> round(49.33)*14 = 686 > 518 -> crop 84 rows
        let t = frame_transform(480, 640, ResizeMode::Crop, 518, 14).unwrap();
        assert_eq!((t.model_width, t.model_height), (518, 518));
        assert_eq!(t.offset_y, -84.0);
        let t = frame_transform(480, 640, ResizeMode::Pad, 518, 14).unwrap();
        assert_eq!((t.model_width, t.model_height), (518, 518));
        // width 388.5 -> round(27.75) * 14 = 392, pad (518-392)/2 = 63
        assert_eq!(t.offset_x, 63.0);
        assert_eq!(py_round(2.5), 2.0);
        assert_eq!(py_round(3.5), 4.0);
    }

    #[test]
    fn pose_roundtrip() {
        let iso = Isometry3::new(
            nalgebra::Vector3::new(0.1, -0.2, 0.3),
            nalgebra::Vector3::new(0.2, 0.1, -0.3),
        );
        let k = Intrinsics {
            fx: 400.0,
            fy: 380.0,
            cx: 259.0,
            cy: 196.0,
            width: 518,
            height: 392,
        };
        let enc = encode_pose(&iso, &k);
        let (iso2, k2) = decode_pose_encoding(&enc, 518, 392).unwrap();
        assert!((iso2.to_homogeneous() - iso.to_homogeneous()).abs().max() < 1e-5);
        assert!((k2.fx - 400.0).abs() < 1e-3 && (k2.fy - 380.0).abs() < 1e-3);
        assert!(decode_pose_encoding(&[0.0; 9], 518, 392).is_err());
    }
}
