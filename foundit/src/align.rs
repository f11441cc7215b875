//! Submap alignment in the pipeline, on top of `sl4_graph::align`.

use nalgebra::{Matrix4, Point3, Vector3};
use sl4_graph::align::{RansacConfig, dlt_homography, ransac_homography};

use crate::pipeline::{PipelineError, Result};

/// Most matches used by one estimate: the overlap frame has ~9,000 confident pixels at the default
/// stride; 2,000 evenly spaced ones fix 15 parameters with ample redundancy at a fifth of the cost.
pub const MAX_MATCHES: usize = 2000;

fn subsample<T: Copy>(v: &[T], n: usize) -> Vec<T> {
    if v.len() <= n {
        return v.to_vec();
    }
    (0..n).map(|i| v[i * v.len() / n]).collect()
}

/// `dst ≃ H src` (15-DoF, VGGT-SLAM 1.0) from the overlap frame's points in the current submap
/// (`src`) and in the previous one (`dst`), by 5-point DLT + RANSAC + least-squares refit. The
/// RANSAC threshold is 2 % of the median distance of `dst` to its centroid (scale-free: submaps come
/// in the GFM's arbitrary units).
pub fn overlap_homography(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Result<Matrix4<f64>> {
    if src.len() < 20 {
        return Err(PipelineError::Input(format!(
            "the overlap frame has {} pixels confident in both submaps; need at least 20",
            src.len()
        )));
    }
    let pairs: Vec<(Point3<f64>, Point3<f64>)> =
        src.iter().copied().zip(dst.iter().copied()).collect();
    let pairs = subsample(&pairs, MAX_MATCHES);
    let s: Vec<Vector3<f64>> = pairs.iter().map(|(a, _)| a.coords).collect();
    let d: Vec<Vector3<f64>> = pairs.iter().map(|(_, b)| b.coords).collect();
    let centroid = d.iter().sum::<Vector3<f64>>() / d.len() as f64;
    let mut dist: Vec<f64> = d.iter().map(|p| (p - centroid).norm()).collect();
    dist.sort_by(f64::total_cmp);
    let spread = dist[dist.len() / 2].max(1e-6);
    let cfg = RansacConfig {
        inlier_threshold: 0.02 * spread,
        ..RansacConfig::default()
    };
    let est = ransac_homography(&s, &d, &cfg)?;
    Ok(positive_w(*est.h.matrix(), &s))
}

/// Least-squares projective map `dst ≃ P src` from exact correspondences (a GFM's camera points and
/// its point map of the same pixels), by normalized DLT on at most [`MAX_MATCHES`] of them.
pub fn fit_projective(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Result<Matrix4<f64>> {
    let pairs: Vec<(Point3<f64>, Point3<f64>)> =
        src.iter().copied().zip(dst.iter().copied()).collect();
    let pairs = subsample(&pairs, MAX_MATCHES);
    let s: Vec<Vector3<f64>> = pairs.iter().map(|(a, _)| a.coords).collect();
    let d: Vec<Vector3<f64>> = pairs.iter().map(|(_, b)| b.coords).collect();
    let idx: Vec<usize> = (0..s.len()).collect();
    let m = dlt_homography(&s, &d, &idx)?;
    Ok(positive_w(m, &s))
}

/// `H` and `-H` are the same projective map (and both have det > 0 in 4-D); pick the sign that gives
/// the points a positive homogeneous coordinate, so that chained transforms keep the scene on the
/// affine side that the places layer (and any `dehom` without care) expects.
pub fn positive_w(m: Matrix4<f64>, pts: &[Vector3<f64>]) -> Matrix4<f64> {
    let n = pts.len().max(1) as f64;
    let c = pts.iter().sum::<Vector3<f64>>() / n;
    let w = m[(3, 0)] * c.x + m[(3, 1)] * c.y + m[(3, 2)] * c.z + m[(3, 3)];
    if w < 0.0 { -m } else { m }
}
