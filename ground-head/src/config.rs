//! Architecture parameters of the head.

use serde::{Deserialize, Serialize};

use crate::error::{GroundHeadError, Result};

/// How a decoder stage doubles the resolution of its feature map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum UpsampleMode {
    /// Nearest neighbour (each cell copied into a 2x2 block).
    Nearest,
    /// Bilinear, `align_corners = false` (PyTorch's default): output pixel `2i` is
    /// `0.75 x[i] + 0.25 x[i-1]`, pixel `2i+1` is `0.75 x[i] + 0.25 x[i+1]`, edges replicated;
    /// separable, applied along width then height. Built from differentiable tensor ops.
    #[default]
    Bilinear,
}

/// Architecture of a [`crate::GroundHead`]; embedded in every weights file.
///
/// The head maps the tokens of one GFM layer, `[B, special_tokens + gh*gw, in_channels]` with
/// `gh = image_height / patch_size`, `gw = image_width / patch_size` (row-major patch order), to ground
/// logits. `hidden[0]` is the width of the 1x1 projection; every further entry `hidden[i]` adds one stage
/// `3x3 conv (hidden[i-1] -> hidden[i]) + ReLU + 2x upsample`, so there are `hidden.len() - 1` stages and the
/// native output grid is `(gh * 2^s) x (gw * 2^s)`; a last 3x3 conv gives one logit channel, and inference
/// resizes it bilinearly to `image_height x image_width`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HeadConfig {
    /// Token channels `C` (1024 for DA3-LARGE, 2048 for VGGT's concatenated frame/global tokens, ...).
    pub in_channels: usize,
    /// Widths: projection width, then one entry per decoder stage.
    pub hidden: Vec<usize>,
    /// Upsampling of the decoder stages.
    pub upsample: UpsampleMode,
    /// Patch size of the GFM's ViT (14 for VGGT and DA3).
    pub patch_size: usize,
    /// Image height in pixels (a multiple of `patch_size`).
    pub image_height: usize,
    /// Image width in pixels (a multiple of `patch_size`).
    pub image_width: usize,
    /// Number of leading non-patch tokens per frame (camera/register tokens) that the head drops.
    pub special_tokens: usize,
}

impl Default for HeadConfig {
    /// VGGT-sized default: C = 2048, 518x294 images (a 37x21 patch grid of 14 px), widths 32 -> 16 -> 16
    /// (two 2x stages, native output 148x84). The 1x1 projection of 17 x 777 tokens dominates inference
    /// (`2 * 13209 * 2048 * h0` flops), so `h0 = 32` rather than 64 halves the cost; see the crate docs.
    fn default() -> Self {
        Self {
            in_channels: 2048,
            hidden: vec![32, 16, 16],
            upsample: UpsampleMode::Bilinear,
            patch_size: 14,
            image_height: 294,
            image_width: 518,
            special_tokens: 0,
        }
    }
}

impl HeadConfig {
    /// Checks that the config describes a head.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(GroundHeadError::Config(m));
        if self.in_channels == 0 {
            return bad("in_channels is 0".into());
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(format!(
                "hidden widths must be non-empty and positive, got {:?}",
                self.hidden
            ));
        }
        if self.hidden.len() > 8 {
            return bad(format!("at most 7 stages, got {}", self.hidden.len() - 1));
        }
        if self.patch_size == 0 {
            return bad("patch_size is 0".into());
        }
        if self.image_height == 0
            || self.image_width == 0
            || !self.image_height.is_multiple_of(self.patch_size)
            || !self.image_width.is_multiple_of(self.patch_size)
        {
            return bad(format!(
                "image {}x{} (h x w) is not a positive multiple of patch size {}",
                self.image_height, self.image_width, self.patch_size
            ));
        }
        Ok(())
    }

    /// Patch grid height `gh`.
    pub fn grid_height(&self) -> usize {
        self.image_height / self.patch_size.max(1)
    }

    /// Patch grid width `gw`.
    pub fn grid_width(&self) -> usize {
        self.image_width / self.patch_size.max(1)
    }

    /// Number of 2x upsampling stages.
    pub fn stages(&self) -> usize {
        self.hidden.len().saturating_sub(1)
    }

    /// Height of the native (training) output grid, `gh * 2^stages`.
    pub fn output_height(&self) -> usize {
        self.grid_height() << self.stages()
    }

    /// Width of the native (training) output grid, `gw * 2^stages`.
    pub fn output_width(&self) -> usize {
        self.grid_width() << self.stages()
    }

    /// Tokens per frame including the special ones, `special_tokens + gh * gw`.
    pub fn tokens_per_frame(&self) -> usize {
        self.special_tokens + self.grid_height() * self.grid_width()
    }

    /// Number of `f32` values of one frame's tokens.
    pub fn frame_len(&self) -> usize {
        self.tokens_per_frame() * self.in_channels
    }
}
