//! Projective application of a 4x4 `world_from_submap` (SE(3) or SL(4)) to points and local frames.
//!
//! With `H = [[A, b], [c^T, e]]`, a point maps as `x' = (A x + b) / (c^T x + e)`. Its Jacobian is
//! `J = (A - x' c^T) / (c^T x + e)`; tangent vectors map by `J`, and the normal of a surface with
//! tangents `u, v` maps to `J u x J v` (proportional to `cof(J) (u x v) = det(J) J^{-T} n`).

use nalgebra::{Matrix3, Matrix4, Point3, Unit, Vector3};

use crate::{PlacesError, SubmapId};

/// Rejects non-finite or orientation-reversing / singular matrices.
pub(crate) fn validate(h: &Matrix4<f64>, submap: SubmapId) -> Result<(), PlacesError> {
    if !h.iter().all(|v| v.is_finite()) {
        return Err(PlacesError::InvalidTransform {
            submap,
            reason: "non-finite entry".into(),
        });
    }
    let det = h.determinant();
    let scale = h.norm().powi(4).max(f64::MIN_POSITIVE);
    if det.is_nan() || det <= 1e-12 * scale {
        return Err(PlacesError::InvalidTransform {
            submap,
            reason: format!("determinant {det:.3e} must be > 0 (SL(4)/SE(3) elements have det 1)"),
        });
    }
    Ok(())
}

/// A point with its Jacobian under `h`.
pub(crate) struct Mapped {
    pub point: Point3<f64>,
    pub jacobian: Matrix3<f64>,
}

/// Maps `x` through `h`; `None` when `x` goes to (or beyond) infinity.
pub(crate) fn map_point(h: &Matrix4<f64>, x: &Point3<f64>) -> Option<Mapped> {
    let a = h.fixed_view::<3, 3>(0, 0);
    let b = h.fixed_view::<3, 1>(0, 3);
    let c = h.fixed_view::<1, 3>(3, 0);
    let w = (c * x.coords)[0] + h[(3, 3)];
    let s = h[(3, 3)].abs().max(1e-300);
    if (w / s).is_nan() || w / s <= 1e-9 {
        return None;
    }
    let xp = (a * x.coords + b) / w;
    let jacobian = (a - xp * c) / w;
    Some(Mapped {
        point: Point3::from(xp),
        jacobian,
    })
}

/// Local metric scale `|det J|^(1/3)` of `h` at `x` (1 for SE(3)).
pub(crate) fn local_scale(h: &Matrix4<f64>, x: &Point3<f64>) -> Option<f64> {
    let m = map_point(h, x)?;
    let s = m.jacobian.determinant().abs().cbrt();
    (s.is_finite() && s > 0.0).then_some(s)
}

/// A world-frame tile frame: centre, in-plane unit axes and unit normal.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TileFrame {
    /// Tile centre.
    pub centre: Point3<f64>,
    /// First in-plane axis.
    pub u: Unit<Vector3<f64>>,
    /// Second in-plane axis, `normal x u`.
    pub v: Unit<Vector3<f64>>,
    /// Unit normal (pointing up, away from the ground).
    pub normal: Unit<Vector3<f64>>,
}

/// Maps a local tile frame to the world; `None` when it degenerates.
pub(crate) fn map_frame(h: &Matrix4<f64>, local: &TileFrame) -> Option<TileFrame> {
    let m = map_point(h, &local.centre)?;
    let ju = m.jacobian * local.u.into_inner();
    let jv = m.jacobian * local.v.into_inner();
    let n = ju.cross(&jv);
    let normal = Unit::try_new(n, 1e-12)?;
    let u = Unit::try_new(ju, 1e-12)?;
    let v = Unit::new_normalize(normal.cross(&u));
    let p = m.point;
    p.coords.iter().all(|c| c.is_finite()).then_some(TileFrame {
        centre: p,
        u,
        v,
        normal,
    })
}
