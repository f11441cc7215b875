//! Text-prompted instance segmenter on ONNX (SAM3-style: image + text tokens -> instance masks,
//! boxes, scores), keeping instances with score >= 0.5 (VGGT-SLAM 2.0's threshold).
//!
//! Contract of the model (checked through its manifest): an image input `[1, 3, H, W]` (fixed or
//! dynamic size; the frame is resized to a fixed size with PIL bicubic, then `(x - mean) / std`),
//! an int64 token input `[1, T]` (CLIP BPE ids, zero-padded), and outputs `masks [N, h, w]` (logits,
//! or probabilities with `mask_threshold = 0.5`), `boxes [N, 4]` (`x0, y0, x1, y1` in input pixels)
//! and `scores [N]`. Masks are resampled to the original frame by nearest neighbour at
//! `x_mask = (u + 0.5) w / W_orig`; boxes are rescaled by `W_orig / W`, `H_orig / H`.

use std::sync::Arc;

use ndarray::{Array2, Array4};

use crate::clip::ClipTokenizer;
use crate::error::{GfmError, Result};
use crate::image::{RgbImage, resize_bicubic_u8};
use crate::manifest::{DType, Dim};
use crate::runtime::{InputTensor, Model};

/// Segmenter parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmenterConfig {
    /// Keep instances scoring at least this (VGGT-SLAM 2.0: 0.5).
    pub score_threshold: f32,
    /// A mask pixel is on when its value exceeds this (0.0 for logits, 0.5 for probabilities).
    pub mask_threshold: f32,
}

impl Default for SegmenterConfig {
    fn default() -> Self {
        Self {
            score_threshold: 0.5,
            mask_threshold: 0.0,
        }
    }
}

/// One segmented instance, in original image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    /// Mask width (= image width).
    pub width: usize,
    /// Mask height.
    pub height: usize,
    /// Row-major flags.
    pub mask: Vec<bool>,
    /// `[x0, y0, x1, y1]` in original pixels.
    pub bbox: [f32; 4],
    /// Score in [0, 1].
    pub score: f32,
}

/// The ONNX segmenter adapter.
#[derive(Debug, Clone)]
pub struct TextSegmenter {
    model: Arc<Model>,
    tokenizer: Arc<ClipTokenizer>,
    config: SegmenterConfig,
    image_input: String,
    ids_input: String,
    context: usize,
    size: Option<(usize, usize)>,
    mean: [f32; 3],
    std: [f32; 3],
    masks: String,
    boxes: String,
    scores: String,
}

impl TextSegmenter {
    /// Wraps a model of family `sam` (see the module docs for the contract).
    pub fn new(
        model: Arc<Model>,
        tokenizer: Arc<ClipTokenizer>,
        config: SegmenterConfig,
    ) -> Result<Self> {
        let m = model.manifest();
        let image = m.image_input().ok_or_else(|| {
            GfmError::InvalidInput("segmenter manifest has no image input".into())
        })?;
        let ids = m
            .inputs
            .iter()
            .find(|i| i.dtype == DType::I64 && i.shape.len() == 2)
            .ok_or_else(|| {
                GfmError::InvalidInput("segmenter manifest has no [1, T] int64 token input".into())
            })?;
        let context = match ids.shape[1] {
            Dim::Fixed(n) if n > 0 => n as usize,
            _ => crate::clip::CLIP_CONTEXT,
        };
        let size = match (&image.shape[2], &image.shape[3]) {
            (Dim::Fixed(h), Dim::Fixed(w)) if *h > 0 && *w > 0 => Some((*w as usize, *h as usize)),
            _ => None,
        };
        let three = |v: &Option<Vec<f32>>, d: f32| {
            v.as_ref()
                .filter(|v| v.len() == 3)
                .map_or([d; 3], |v| [v[0], v[1], v[2]])
        };
        let out = |role: &str| -> Result<String> {
            m.output_for(role, role)
                .map(|o| o.name.clone())
                .ok_or_else(|| GfmError::MissingOutput {
                    model: m.name.clone(),
                    name: role.into(),
                    available: m.outputs.iter().map(|o| o.name.clone()).collect(),
                })
        };
        Ok(Self {
            image_input: image.name.clone(),
            ids_input: ids.name.clone(),
            context,
            size,
            mean: three(&image.mean, 0.0),
            std: three(&image.std, 1.0),
            masks: out("masks")?,
            boxes: out("boxes")?,
            scores: out("scores")?,
            model,
            tokenizer,
            config,
        })
    }

    /// Segments every instance of `prompt`; an empty answer means "not in the image".
    pub fn segment(&self, prompt: &str, img: &RgbImage) -> Result<Vec<Instance>> {
        let (iw, ih) = self.size.unwrap_or((img.width, img.height));
        let resized = if (iw, ih) == (img.width, img.height) {
            img.clone()
        } else {
            resize_bicubic_u8(img, iw, ih)?
        };
        let mut x = Array4::<f32>::zeros((1, 3, ih, iw));
        for (i, p) in resized.data.chunks_exact(3).enumerate() {
            let (y, xx) = (i / iw, i % iw);
            for c in 0..3 {
                x[[0, c, y, xx]] = (f32::from(p[c]) / 255.0 - self.mean[c]) / self.std[c];
            }
        }
        let ids = self.tokenizer.encode_padded(prompt, self.context, true)?;
        let ids = Array2::from_shape_vec((1, self.context), ids)
            .map_err(|e| GfmError::InvalidInput(e.to_string()))?;
        let mut outs = self.model.run(
            &[
                (self.image_input.as_str(), InputTensor::F32(x.into_dyn())),
                (self.ids_input.as_str(), InputTensor::I64(ids.into_dyn())),
            ],
            &[
                self.masks.as_str(),
                self.boxes.as_str(),
                self.scores.as_str(),
            ],
        )?;
        let mut take = |n: &str| {
            outs.remove(n).ok_or_else(|| GfmError::BadTensor {
                name: n.into(),
                message: "missing".into(),
            })
        };
        let masks = take(&self.masks)?;
        let boxes = take(&self.boxes)?;
        let scores = take(&self.scores)?;
        let squeeze = |a: ndarray::ArrayD<f32>, rank: usize| {
            if a.ndim() == rank + 1 && a.shape()[0] == 1 {
                a.index_axis_move(ndarray::Axis(0), 0)
            } else {
                a
            }
        };
        let masks = squeeze(masks, 3);
        let boxes = squeeze(boxes, 2);
        let scores = squeeze(scores, 1);
        let n = scores.len();
        if masks.ndim() != 3 || masks.shape()[0] != n || boxes.shape() != [n, 4] {
            return Err(GfmError::BadTensor {
                name: self.masks.clone(),
                message: format!(
                    "masks {:?}, boxes {:?} for {n} scores",
                    masks.shape(),
                    boxes.shape()
                ),
            });
        }
        let (mh, mw) = (masks.shape()[1], masks.shape()[2]);
        let (w, h) = (img.width, img.height);
        let (sx, sy) = (w as f32 / iw as f32, h as f32 / ih as f32);
        let mut result = Vec::new();
        for k in 0..n {
            let score = scores[[k]];
            if score.is_nan() || score < self.config.score_threshold {
                continue;
            }
            let mut mask = vec![false; w * h];
            for v in 0..h {
                let my = (((v as f32 + 0.5) * mh as f32 / h as f32) as usize).min(mh - 1);
                for u in 0..w {
                    let mx = (((u as f32 + 0.5) * mw as f32 / w as f32) as usize).min(mw - 1);
                    mask[v * w + u] = masks[[k, my, mx]] > self.config.mask_threshold;
                }
            }
            let bbox = [
                boxes[[k, 0]] * sx,
                boxes[[k, 1]] * sy,
                boxes[[k, 2]] * sx,
                boxes[[k, 3]] * sy,
            ];
            result.push(Instance {
                width: w,
                height: h,
                mask,
                bbox,
                score,
            });
        }
        result.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(result)
    }
}
