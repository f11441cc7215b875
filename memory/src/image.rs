//! Small image, mask and camera types used by the model traits and the store.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{MemoryError, Result};

/// Where the centre of pixel `(u, v)` lies in continuous image coordinates.
///
/// Sources disagree (DESIGN.md "Conventions"): VGGT-SLAM's VGGT fork back-projects with
/// `X = (u - cx) d / fx` ([`PixelCentre::Integer`]); upstream VGGT adds half a pixel
/// ([`PixelCentre::Half`]: `X = (u + 0.5 - cx) d / fx`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum PixelCentre {
    /// Pixel `(u, v)` is centred at `(u, v)`.
    #[default]
    Integer,
    /// Pixel `(u, v)` is centred at `(u + 0.5, v + 0.5)`.
    Half,
}

impl PixelCentre {
    /// Offset added to a pixel index to get its centre: 0 or 0.5.
    pub fn offset(self) -> f64 {
        match self {
            PixelCentre::Integer => 0.0,
            PixelCentre::Half => 0.5,
        }
    }
}

/// Pinhole intrinsics `K = [[fx,0,cx],[0,fy,cy],[0,0,1]]` of an image of `width x height` pixels,
/// with the pixel-centre convention they were estimated under.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along u (pixels).
    pub fx: f64,
    /// Focal length along v (pixels).
    pub fy: f64,
    /// Principal point u (pixels).
    pub cx: f64,
    /// Principal point v (pixels).
    pub cy: f64,
    /// Image width (columns).
    pub width: u32,
    /// Image height (rows).
    pub height: u32,
    /// Pixel-centre convention of `cx, cy`.
    #[serde(default)]
    pub pixel_centre: PixelCentre,
}

impl Intrinsics {
    /// Checks that focal lengths are positive and everything is finite.
    pub fn validate(&self) -> Result<()> {
        if ![self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|x| x.is_finite())
        {
            return Err(MemoryError::NonFinite { what: "intrinsics" });
        }
        if self.fx <= 0.0 || self.fy <= 0.0 || self.width == 0 || self.height == 0 {
            return Err(MemoryError::Invalid {
                what: "intrinsics",
                message: format!(
                    "fx = {}, fy = {}, size {}x{}",
                    self.fx, self.fy, self.width, self.height
                ),
            });
        }
        Ok(())
    }

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Camera-frame point of pixel `(u, v)` at depth `d` (along the optical axis):
    /// `X = (u + o - cx) d / fx`, `Y = (v + o - cy) d / fy`, `Z = d`, with `o` the centre offset.
    #[inline]
    pub fn backproject(&self, u: u32, v: u32, d: f64) -> Point3<f64> {
        let o = self.pixel_centre.offset();
        Point3::new(
            (f64::from(u) + o - self.cx) * d / self.fx,
            (f64::from(v) + o - self.cy) * d / self.fy,
            d,
        )
    }

    /// Pixel holding the camera-frame point `p` (`None` behind the camera or outside the image).
    #[inline]
    pub fn project_to_pixel(&self, p: &Vector3<f64>) -> Option<(u32, u32)> {
        if !(p.z > 0.0) {
            return None;
        }
        let o = self.pixel_centre.offset();
        // continuous coordinate of the pixel centre is index + o; the pixel covers [index+o-0.5, index+o+0.5)
        let uc = self.fx * p.x / p.z + self.cx - o + 0.5;
        let vc = self.fy * p.y / p.z + self.cy - o + 0.5;
        if !(uc >= 0.0 && vc >= 0.0 && uc < f64::from(self.width) && vc < f64::from(self.height)) {
            return None;
        }
        Some((uc as u32, vc as u32))
    }
}

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height * 3` bytes, row-major.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Wraps `data`, checking its length.
    pub fn new(width: u32, height: u32, data: Vec<u8>) -> Result<Self> {
        let expected = width as usize * height as usize * 3;
        if data.len() != expected {
            return Err(MemoryError::SizeMismatch {
                what: "RGB image bytes",
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }
}

/// A single-channel `f32` image (depth in metres along the optical axis, or a confidence), row-major.
/// Non-finite or non-positive depth marks an invalid pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height` values, row-major.
    pub data: Vec<f32>,
}

impl FloatImage {
    /// Wraps `data`, checking its length.
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(MemoryError::SizeMismatch {
                what: "float image values",
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Value at column `u`, row `v` (panics out of bounds: a programmer bug).
    #[inline]
    #[track_caller]
    pub fn at(&self, u: u32, v: u32) -> f32 {
        self.data[v as usize * self.width as usize + u as usize]
    }
}

/// A binary instance mask, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height` flags, row-major; `true` = object.
    pub data: Vec<bool>,
}

impl Mask {
    /// Wraps `data`, checking its length.
    pub fn new(width: u32, height: u32, data: Vec<bool>) -> Result<Self> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(MemoryError::SizeMismatch {
                what: "mask pixels",
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Number of set pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b).count()
    }

    /// Morphological erosion by a `(2r+1) x (2r+1)` square (separable min filter); pixels whose
    /// window leaves the image are cleared, so masks touching the border lose their edge too.
    pub fn eroded(&self, radius: u32) -> Mask {
        if radius == 0 {
            return self.clone();
        }
        let (w, h, r) = (self.width as usize, self.height as usize, radius as usize);
        // horizontal pass: run length of set pixels ending / starting at each pixel
        let mut horiz = vec![false; w * h];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            let mut run = 0usize; // consecutive set pixels up to x
            let mut left = vec![0usize; w];
            for x in 0..w {
                run = if row[x] { run + 1 } else { 0 };
                left[x] = run;
            }
            for x in r..w.saturating_sub(r) {
                horiz[y * w + x] = left[x + r] > 2 * r;
            }
        }
        let mut out = vec![false; w * h];
        for x in 0..w {
            let mut run = 0usize;
            let mut up = vec![0usize; h];
            for y in 0..h {
                run = if horiz[y * w + x] { run + 1 } else { 0 };
                up[y] = run;
            }
            for y in r..h.saturating_sub(r) {
                out[y * w + x] = up[y + r] > 2 * r;
            }
        }
        Mask {
            width: self.width,
            height: self.height,
            data: out,
        }
    }
}

/// One instance proposed by a [`crate::Segmenter`]: a mask and the segmenter's confidence in it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredMask {
    /// The instance's pixels.
    pub mask: Mask,
    /// Segmenter score in `[0, 1]` (SAM3 keeps masks above 0.5).
    pub score: f32,
}
