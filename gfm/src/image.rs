//! Minimal image types and the resamplers the preprocessing needs.
//!
//! [`resize_bicubic_u8`] reproduces PIL's `Image.resize(..., BICUBIC)` on 8-bit RGB exactly (the
//! resampler VGGT's and CLIP's preprocessing use): separable convolution, horizontal pass first, with the
//! Keys cubic kernel (a = -0.5) widened by the scale factor when downsampling (antialiasing),
//! coefficients normalized to sum 1 and quantized to 22 fractional bits, and rounding to 8 bits after
//! each pass.

use crate::error::{GfmError, Result};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Wraps `data`, checking its length.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        if width == 0 || height == 0 || data.len() != width * height * 3 {
            return Err(GfmError::InvalidInput(format!(
                "RGB image {width}x{height} needs {} bytes, got {}",
                width * height * 3,
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Luminance in [0, 255] as `f32` (ITU-R BT.601 weights, as OpenCV's RGB2GRAY).
    pub fn to_gray(&self) -> GrayImage {
        gray_from_rgb(self.width, self.height, &self.data)
    }
}

/// Luminance in [0, 255] as `f32` of interleaved 8-bit RGB (`width x height`, row-major; ITU-R
/// BT.601 weights, as OpenCV's RGB2GRAY), the scale the keyframe tracker's thresholds expect
/// ([`crate::keyframe::LkParams::min_eigen_threshold`]). A trailing partial pixel is ignored.
pub fn gray_from_rgb(width: usize, height: usize, rgb: &[u8]) -> GrayImage {
    let data = rgb
        .chunks_exact(3)
        .map(|p| 0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2]))
        .collect();
    GrayImage {
        width,
        height,
        data,
    }
}

/// A single-channel `f32` image, row-major. The keyframe tracker expects intensities in [0, 255]
/// ([`RgbImage::to_gray`], [`gray_from_rgb`]).
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` values.
    pub data: Vec<f32>,
}

impl GrayImage {
    /// Wraps `data`, checking its length.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        if width == 0 || height == 0 || data.len() != width * height {
            return Err(GfmError::InvalidInput(format!(
                "gray image {width}x{height} needs {} values, got {}",
                width * height,
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Value at column `x`, row `y` (panics out of bounds: a programmer bug).
    #[inline]
    #[track_caller]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
}

const PRECISION_BITS: u32 = 32 - 8 - 2;

fn bicubic_kernel(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// Per output index: first input index and fixed-point weights.
fn pil_coefficients(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i32>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let mut out = Vec::with_capacity(out_size);
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64)
            .min(in_size as i64)
            .max(xmin as i64) as usize;
        let mut k: Vec<f64> = (xmin..xmax)
            .map(|x| bicubic_kernel((x as f64 - center + 0.5) * ss))
            .collect();
        let ww: f64 = k.iter().sum();
        if ww != 0.0 {
            for v in &mut k {
                *v /= ww;
            }
        }
        let one = f64::from(1u32 << PRECISION_BITS);
        let ki = k
            .iter()
            .map(|&v| {
                if v < 0.0 {
                    (-0.5 + v * one) as i32
                } else {
                    (0.5 + v * one) as i32
                }
            })
            .collect();
        out.push((xmin, ki));
    }
    out
}

#[inline]
fn clip8(v: i32) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes an RGB image like PIL's `resize((w, h), Image.BICUBIC)` (bit-exact on 8-bit input).
pub fn resize_bicubic_u8(img: &RgbImage, width: usize, height: usize) -> Result<RgbImage> {
    if width == 0 || height == 0 {
        return Err(GfmError::InvalidInput(format!(
            "cannot resize to {width}x{height}"
        )));
    }
    let half = 1i32 << (PRECISION_BITS - 1);
    let (w0, h0) = (img.width, img.height);
    // horizontal pass
    let horiz = if width != w0 {
        let coeffs = pil_coefficients(w0, width);
        let mut out = vec![0u8; width * h0 * 3];
        for y in 0..h0 {
            let row = &img.data[y * w0 * 3..(y + 1) * w0 * 3];
            for (x, (xmin, k)) in coeffs.iter().enumerate() {
                for c in 0..3 {
                    let mut ss = half;
                    for (i, &kv) in k.iter().enumerate() {
                        ss = ss.wrapping_add(i32::from(row[(xmin + i) * 3 + c]).wrapping_mul(kv));
                    }
                    out[(y * width + x) * 3 + c] = clip8(ss);
                }
            }
        }
        out
    } else {
        img.data.clone()
    };
    // vertical pass
    let data = if height != h0 {
        let coeffs = pil_coefficients(h0, height);
        let mut out = vec![0u8; width * height * 3];
        for (y, (ymin, k)) in coeffs.iter().enumerate() {
            for x in 0..width * 3 {
                let mut ss = half;
                for (i, &kv) in k.iter().enumerate() {
                    ss = ss.wrapping_add(
                        i32::from(horiz[(ymin + i) * width * 3 + x]).wrapping_mul(kv),
                    );
                }
                out[y * width * 3 + x] = clip8(ss);
            }
        }
        out
    } else {
        horiz
    };
    RgbImage::new(width, height, data)
}

/// Samples a row-major `f32` grid bilinearly at continuous coordinates (pixel `(i, j)` centred at
/// `(i + 0.5, j + 0.5)`), clamping at the border; `None` outside `[0, w] x [0, h]`.
pub fn sample_bilinear(data: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= w as f64 && y <= h as f64) {
        return None;
    }
    let fx = (x - 0.5).clamp(0.0, (w - 1) as f64);
    let fy = (y - 0.5).clamp(0.0, (h - 1) as f64);
    let x0 = fx.floor() as usize;
    let y0 = fy.floor() as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let ax = (fx - x0 as f64) as f32;
    let ay = (fy - y0 as f64) as f32;
    let v00 = data[y0 * w + x0];
    let v01 = data[y0 * w + x1];
    let v10 = data[y1 * w + x0];
    let v11 = data[y1 * w + x1];
    Some((v00 * (1.0 - ax) + v01 * ax) * (1.0 - ay) + (v10 * (1.0 - ax) + v11 * ax) * ay)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_resize_and_constant() {
        let img = RgbImage::new(5, 4, vec![77; 60]).unwrap();
        let same = resize_bicubic_u8(&img, 5, 4).unwrap();
        assert_eq!(same, img);
        let big = resize_bicubic_u8(&img, 13, 9).unwrap();
        assert!(big.data.iter().all(|&v| v == 77));
        let small = resize_bicubic_u8(&img, 2, 3).unwrap();
        assert!(small.data.iter().all(|&v| v == 77));
    }

    #[test]
    fn gray_is_on_the_8_bit_scale() {
        // white, black, pure red / green / blue: BT.601 weights times 255
        let rgb = vec![255, 255, 255, 0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255];
        let g = gray_from_rgb(5, 1, &rgb);
        let want = [255.0, 0.0, 0.299 * 255.0, 0.587 * 255.0, 0.114 * 255.0];
        for (a, b) in g.data.iter().zip(want) {
            assert!((a - b).abs() < 1e-3, "{:?}", g.data);
        }
        let img = RgbImage::new(5, 1, rgb).unwrap();
        assert_eq!(img.to_gray(), g);
    }
}
