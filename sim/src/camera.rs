//! Pinhole camera intrinsics and camera poses (OpenCV axes: x right, y down, z forward).

use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use serde::{Deserialize, Serialize};

use crate::SimError;

/// Pinhole intrinsics `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
///
/// **Pixel convention: integer centres.** Pixel `(u, v)` (column `u`, row `v`) has its centre at image
/// coordinates `(u, v)`; its ray is `((u - cx) / fx, (v - cy) / fy, 1)` in the camera frame, and a
/// camera point `X` projects to `(fx X/Z + cx, fy Y/Z + cy)`. The image spans `[-0.5, width - 0.5]`,
/// so a centred principal point is `cx = (width - 1) / 2`. (This is the convention of the office frame
/// in `data/` and of VGGT-SLAM's back-projection `X = (u - cx) d / fx`.)
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Focal length along x (pixels).
    pub fx: f64,
    /// Focal length along y (pixels).
    pub fy: f64,
    /// Principal point x (pixels, integer-centre convention).
    pub cx: f64,
    /// Principal point y (pixels, integer-centre convention).
    pub cy: f64,
}

impl Intrinsics {
    /// Smallest horizontal field of view [`Intrinsics::from_hfov`] accepts (degrees).
    pub const MIN_HFOV_DEG: f64 = 60.0;
    /// Largest horizontal field of view [`Intrinsics::from_hfov`] accepts (degrees).
    pub const MAX_HFOV_DEG: f64 = 90.0;
    /// Default image width.
    pub const DEFAULT_WIDTH: u32 = 518;
    /// Default image height.
    pub const DEFAULT_HEIGHT: u32 = 294;
    /// Default horizontal field of view (degrees).
    pub const DEFAULT_HFOV_DEG: f64 = 75.0;

    /// Checked constructor: positive size, positive finite focal lengths, finite principal point.
    pub fn new(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, SimError> {
        if width == 0 || height == 0 {
            return Err(SimError::SizeMismatch(format!(
                "image size {width}x{height} must be positive"
            )));
        }
        for (name, v) in [("fx", fx), ("fy", fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::BadParameter {
                    name,
                    value: v,
                    reason: "focal length must be positive and finite",
                });
            }
        }
        for (name, v) in [("cx", cx), ("cy", cy)] {
            if !v.is_finite() {
                return Err(SimError::BadParameter {
                    name,
                    value: v,
                    reason: "principal point must be finite",
                });
            }
        }
        Ok(Intrinsics {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        })
    }

    /// Square pixels, centred principal point, horizontal FOV `hfov_deg` in [60, 90] degrees:
    /// `fx = fy = (width / 2) / tan(hfov / 2)`, `cx = (width - 1) / 2`, `cy = (height - 1) / 2`.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Result<Self, SimError> {
        if !(hfov_deg.is_finite() && (Self::MIN_HFOV_DEG..=Self::MAX_HFOV_DEG).contains(&hfov_deg))
        {
            return Err(SimError::FovOutOfRange {
                hfov_deg,
                min_deg: Self::MIN_HFOV_DEG,
                max_deg: Self::MAX_HFOV_DEG,
            });
        }
        let f = (width as f64 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
        Self::new(
            width,
            height,
            f,
            f,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        )
    }

    /// Horizontal field of view (degrees), `2 atan(width / (2 fx))`.
    pub fn hfov_deg(&self) -> f64 {
        (2.0 * (self.width as f64 / (2.0 * self.fx)).atan()).to_degrees()
    }

    /// The same camera at `factor` times the resolution (integer-centre convention preserved:
    /// `c' = (c + 0.5) factor - 0.5`).
    pub fn scaled(&self, factor: f64) -> Intrinsics {
        let w = ((self.width as f64 * factor).round() as u32).max(1);
        let h = ((self.height as f64 * factor).round() as u32).max(1);
        let sx = w as f64 / self.width as f64;
        let sy = h as f64 / self.height as f64;
        Intrinsics {
            width: w,
            height: h,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// The matrix `K`.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Ray through pixel coordinates `(u, v)` with unit z: `((u - cx)/fx, (v - cy)/fy, 1)`.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Camera point of pixel `(u, v)` at z-depth `depth`.
    pub fn backproject(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        Point3::from(self.ray(u, v) * depth)
    }

    /// Pixel coordinates of a camera point, `None` behind the camera (`z <= 0`).
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Point2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// Integer pixel containing pixel coordinates `p`, if inside the image.
    pub fn pixel_of(&self, p: &Point2<f64>) -> Option<(u32, u32)> {
        let u = (p.x + 0.5).floor();
        let v = (p.y + 0.5).floor();
        (u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64)
            .then_some((u as u32, v as u32))
    }
}

impl Default for Intrinsics {
    /// 518 x 294, 75 degree horizontal FOV.
    fn default() -> Self {
        let f =
            (Self::DEFAULT_WIDTH as f64 / 2.0) / (Self::DEFAULT_HFOV_DEG.to_radians() / 2.0).tan();
        Intrinsics {
            width: Self::DEFAULT_WIDTH,
            height: Self::DEFAULT_HEIGHT,
            fx: f,
            fy: f,
            cx: (Self::DEFAULT_WIDTH as f64 - 1.0) / 2.0,
            cy: (Self::DEFAULT_HEIGHT as f64 - 1.0) / 2.0,
        }
    }
}

/// `world_from_camera` for a camera at `position` looking along heading `yaw` (radians from world +x,
/// counter-clockwise about z) tilted down by `pitch_down` (radians), no roll. OpenCV axes: camera x
/// right, y down, z forward; world z up.
pub fn camera_pose(position: Point3<f64>, yaw: f64, pitch_down: f64) -> Isometry3<f64> {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch_down.sin_cos();
    let forward = Vector3::new(cy * cp, sy * cp, -sp);
    let right = Vector3::new(sy, -cy, 0.0);
    let down = forward.cross(&right);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
    Isometry3::from_parts(
        Translation3::from(position.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Heading (yaw, radians) and downward pitch of a `world_from_camera` pose's optical axis.
pub fn yaw_pitch(world_from_camera: &Isometry3<f64>) -> (f64, f64) {
    let f = world_from_camera.rotation * Vector3::z();
    (f.y.atan2(f.x), (-f.z).clamp(-1.0, 1.0).asin())
}
