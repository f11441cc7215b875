//! Traits for the models the memory calls. The sim's oracles and the `gfm` ONNX adapters implement
//! them; this crate never depends on either.

use crate::error::ModelError;
use crate::image::{RgbImage, ScoredMask};

/// A CLIP-like image encoder: one embedding per keyframe image (Perception Encoder PE-Core-L14-336
/// in the paper). The memory L2-normalizes what it returns.
pub trait ImageEncoder {
    /// Embedding dimension.
    fn dim(&self) -> usize;
    /// Embeds one image.
    fn encode_image(&self, image: &RgbImage) -> Result<Vec<f32>, ModelError>;
}

/// The text tower of the same CLIP-like model. The memory L2-normalizes what it returns.
pub trait TextEncoder {
    /// Embedding dimension (must equal the image encoder's).
    fn dim(&self) -> usize;
    /// Embeds one (normalized) query text.
    fn encode_text(&self, text: &str) -> Result<Vec<f32>, ModelError>;
}

/// A text-prompted instance segmenter (SAM3 in the paper): prompt + image -> instance masks with
/// scores. An empty answer means the concept is not in the image ("nonentity").
pub trait Segmenter {
    /// Segments every instance of `prompt` in `image`.
    fn segment(&self, prompt: &str, image: &RgbImage) -> Result<Vec<ScoredMask>, ModelError>;
}

impl<T: ImageEncoder + ?Sized> ImageEncoder for &T {
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn encode_image(&self, image: &RgbImage) -> Result<Vec<f32>, ModelError> {
        (**self).encode_image(image)
    }
}

impl<T: TextEncoder + ?Sized> TextEncoder for &T {
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn encode_text(&self, text: &str) -> Result<Vec<f32>, ModelError> {
        (**self).encode_text(text)
    }
}

impl<T: Segmenter + ?Sized> Segmenter for &T {
    fn segment(&self, prompt: &str, image: &RgbImage) -> Result<Vec<ScoredMask>, ModelError> {
        (**self).segment(prompt, image)
    }
}
