//! The `memory` crate's model traits for the ONNX adapters (cargo feature `memory`).

use memory::image::{Mask, RgbImage as MemImage, ScoredMask};
use memory::models::{ImageEncoder, Segmenter, TextEncoder};

use crate::clip::{ClipImageEncoder, ClipTextEncoder};
use crate::image::RgbImage;
use crate::segmenter::TextSegmenter;

type ModelError = Box<dyn std::error::Error + Send + Sync + 'static>;

fn convert(image: &MemImage) -> Result<RgbImage, ModelError> {
    Ok(RgbImage::new(
        image.width as usize,
        image.height as usize,
        image.data.clone(),
    )?)
}

impl ImageEncoder for ClipImageEncoder {
    fn dim(&self) -> usize {
        ClipImageEncoder::dim(self)
    }
    fn encode_image(&self, image: &MemImage) -> Result<Vec<f32>, ModelError> {
        Ok(self.encode(&convert(image)?)?)
    }
}

impl TextEncoder for ClipTextEncoder {
    fn dim(&self) -> usize {
        ClipTextEncoder::dim(self)
    }
    fn encode_text(&self, text: &str) -> Result<Vec<f32>, ModelError> {
        Ok(self.encode(text)?)
    }
}

impl Segmenter for TextSegmenter {
    fn segment(&self, prompt: &str, image: &MemImage) -> Result<Vec<ScoredMask>, ModelError> {
        let found = TextSegmenter::segment(self, prompt, &convert(image)?)?;
        let mut out = Vec::with_capacity(found.len());
        for inst in found {
            let mask = Mask::new(inst.width as u32, inst.height as u32, inst.mask)?;
            out.push(ScoredMask {
                mask,
                score: inst.score,
            });
        }
        Ok(out)
    }
}
