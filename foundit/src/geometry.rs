//! Small geometry helpers of the pipeline: projective transforms, similarity alignment (Umeyama).

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};

/// Applies a 4x4 transform projectively: `dehom(M [p; 1])`. `None` at the plane at infinity.
pub fn transform(m: &Matrix4<f64>, p: &Point3<f64>) -> Option<Point3<f64>> {
    dehomogenize(&(m * Vector4::new(p.x, p.y, p.z, 1.0)))
}

/// `dehom(h) = (h_x, h_y, h_z) / h_w`; `None` for a non-finite `h` or one at the plane at
/// infinity (`|h_w| <= 1e-12`).
#[inline]
pub fn dehomogenize(h: &Vector4<f64>) -> Option<Point3<f64>> {
    (h.w.abs() > 1e-12 && h.iter().all(|v| v.is_finite()))
        .then(|| Point3::new(h.x / h.w, h.y / h.w, h.z / h.w))
}

/// A similarity `x -> s R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Scale.
    pub scale: f64,
    /// Rotation.
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Applies it to a point.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.scale * (self.rotation * p.coords) + self.translation)
    }

    /// As a 4x4 matrix.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
}

/// Least-squares similarity (Umeyama 1991) mapping `src[i]` onto `dst[i]`: minimizes
/// `sum |dst_i - (s R src_i + t)|^2`. `with_scale = false` fixes `s = 1` (rigid). `None` for fewer
/// than 3 pairs or input that does not fix the similarity: either set without spread (variance
/// below 1e-18 m^2), or collinear points (the cross-covariance's second singular value at most
/// 1e-9 of its first), about whose line the rotation is free.
pub fn umeyama(src: &[Point3<f64>], dst: &[Point3<f64>], with_scale: bool) -> Option<Similarity> {
    let n = src.len();
    if n < 3 || n != dst.len() {
        return None;
    }
    let nf = n as f64;
    let mu_s = src.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nf;
    let mu_d = dst.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nf;
    let mut cov = Matrix3::zeros();
    let (mut var_s, mut var_d) = (0.0, 0.0);
    for (s, d) in src.iter().zip(dst) {
        let a = s.coords - mu_s;
        let b = d.coords - mu_d;
        cov += b * a.transpose();
        var_s += a.norm_squared();
        var_d += b.norm_squared();
    }
    cov /= nf;
    var_s /= nf;
    var_d /= nf;
    // (non-finite input fails here too)
    if !(var_s >= 1e-18 && var_d >= 1e-18 && var_s.is_finite() && var_d.is_finite()) {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut sv_sorted = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    sv_sorted.sort_by(|a, b| b.total_cmp(a));
    if sv_sorted[1] <= 1e-9 * sv_sorted[0] {
        return None;
    }
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let sv = svd.singular_values;
    let trace = sv[0] * d[(0, 0)] + sv[1] * d[(1, 1)] + sv[2] * d[(2, 2)];
    let scale = if with_scale { trace / var_s } else { 1.0 };
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    let t = mu_d - scale * (r * mu_s);
    Some(Similarity {
        scale,
        rotation: r,
        translation: t,
    })
}

/// Root-mean-square distance between `a[i]` and `b[i]`.
pub fn rmse(a: &[Point3<f64>], b: &[Point3<f64>]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    (a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).norm_squared())
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

/// An isometry from `[tx, ty, tz, qx, qy, qz, qw]` (the quaternion is normalized).
pub fn isometry_from_tq(p: &[f64; 7]) -> nalgebra::Isometry3<f64> {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        p[6], p[3], p[4], p[5],
    ));
    nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(p[0], p[1], p[2]), q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn umeyama_recovers_a_similarity() {
        let r = Rotation3::from_euler_angles(0.3, -0.2, 1.1).into_inner();
        let truth = Similarity {
            scale: 1.7,
            rotation: r,
            translation: Vector3::new(1.0, -2.0, 0.5),
        };
        let src: Vec<Point3<f64>> = (0..20)
            .map(|i| {
                let f = i as f64;
                Point3::new(f.sin() * 3.0, (f * 0.7).cos() * 2.0, f * 0.1)
            })
            .collect();
        let dst: Vec<Point3<f64>> = src.iter().map(|p| truth.apply(p)).collect();
        let est = umeyama(&src, &dst, true).expect("fit");
        assert!((est.scale - 1.7).abs() < 1e-9);
        assert!((est.rotation - r).norm() < 1e-9);
        assert!((est.translation - truth.translation).norm() < 1e-9);
        let moved: Vec<Point3<f64>> = src.iter().map(|p| est.apply(p)).collect();
        assert!(rmse(&moved, &dst) < 1e-9);
        // Rigid fit of scaled data keeps s = 1.
        assert_eq!(umeyama(&src, &dst, false).expect("fit").scale, 1.0);
        // Degenerate input: too few pairs, a target without spread, collinear points.
        assert!(umeyama(&src[..2], &dst[..2], true).is_none());
        let one = vec![Point3::new(1.0, 2.0, 3.0); src.len()];
        assert!(umeyama(&src, &one, true).is_none());
        assert!(umeyama(&one, &dst, true).is_none());
        let mut nan = src.clone();
        nan[3].y = f64::NAN;
        assert!(umeyama(&nan, &dst, true).is_none());
        let line: Vec<Point3<f64>> = (0..20)
            .map(|i| Point3::new(1.0, 2.0, 0.0) + Vector3::new(0.3, -0.4, 0.5) * i as f64)
            .collect();
        let line_dst: Vec<Point3<f64>> = line.iter().map(|p| truth.apply(p)).collect();
        assert!(umeyama(&line, &line_dst, true).is_none());
        // planar points (a robot at constant height) fix it
        let plane: Vec<Point3<f64>> = src.iter().map(|p| Point3::new(p.x, p.y, 0.9)).collect();
        let plane_dst: Vec<Point3<f64>> = plane.iter().map(|p| truth.apply(p)).collect();
        let est = umeyama(&plane, &plane_dst, true).expect("planar fit");
        assert!((est.rotation - r).norm() < 1e-9 && (est.scale - 1.7).abs() < 1e-9);
    }
}
