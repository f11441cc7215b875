//! Submap alignment estimators after VGGT-SLAM.
//!
//! * 2.0 ([`scale_only_alignment`]): consecutive submaps share their overlap frame, so the
//!   projective transform between them is fixed up to one scale:
//!   `H = K4_prev⁻¹ · K4_curr · diag(s, s, s, 1)` with
//!   `s = median_i ‖p_prev,i‖ / ‖R p_curr,i‖` over the overlap frame's pixels that are confident
//!   in both submaps (`R` an optional rotation, identity by default); the result is normalized to
//!   det 1.
//! * 1.0 ([`ransac_homography`]): a full 15-DoF `H` with `q ≃ H p` (homogeneous) from 3D-3D
//!   matches of the overlap frame: 5-point DLT in RANSAC, then a least-squares DLT refit on all
//!   inliers and a Gauss-Newton refinement of the Euclidean error on SL(4), normalized by
//!   `det^{1/4}`.

use crate::error::{Error, Result};
use crate::factor::{AutoFactor, FactorGraph, Residual};
use crate::lie::SL4;
use crate::linalg::{Real, c};
use crate::noise::GaussianNoise;
use crate::optimizer::{LmParams, Optimizer};
use crate::values::{Key, Values};
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

/// `K4 = [[K, 0], [0, 1]]`.
pub fn k4(k: &Matrix3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(k);
    m
}

/// Parameters of [`scale_only_alignment`].
#[derive(Clone, Debug)]
pub struct ScaleAlignConfig {
    /// Fewest confident pixels before falling back (VGGT-SLAM uses every confident pixel; 10 keeps
    /// a median meaningful).
    pub min_points: usize,
    /// Points closer than this to the camera centre are ignored (degenerate ratios).
    pub min_norm: f64,
}

impl Default for ScaleAlignConfig {
    fn default() -> Self {
        Self {
            min_points: 10,
            min_norm: 1e-6,
        }
    }
}

/// Which data the scale came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScaleSource {
    /// Pixels confident in both submaps (the normal case).
    ConfidentInBoth,
    /// Fall-back 1: too few of those; pixels confident in either submap.
    ConfidentInEither,
    /// Fall-back 2: still too few; every pixel with finite, non-degenerate points in both.
    AllValid,
    /// Fall-back 3: nothing usable; `s = 1`.
    UnitScale,
}

/// Result of [`scale_only_alignment`].
#[derive(Clone, Debug)]
pub struct ScaleAlignment {
    /// `H` normalized to SL(4) (`prev_from_curr`).
    pub h: SL4,
    /// The scale `s`.
    pub scale: f64,
    /// Pixels the median used.
    pub points_used: usize,
    /// Where `s` came from.
    pub source: ScaleSource,
}

/// One pixel of the shared overlap frame as seen by both submaps.
#[derive(Clone, Copy, Debug)]
pub struct OverlapPixel {
    /// Camera-frame point in the previous submap.
    pub p_prev: Vector3<f64>,
    /// Camera-frame point in the current submap.
    pub p_curr: Vector3<f64>,
    /// Confidence in the previous submap.
    pub conf_prev: f64,
    /// Confidence in the current submap.
    pub conf_curr: f64,
}

type PixelFilter<'a> = dyn Fn(&OverlapPixel) -> bool + 'a;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// VGGT-SLAM 2.0's scale-only alignment on the shared overlap frame (see the module docs).
/// `threshold_prev`/`threshold_curr` are the submaps' confidence thresholds (DESIGN.md: the 25th
/// percentile of each submap's confidences); a pixel is confident when its confidence exceeds it.
///
/// # Errors
/// [`Error::NonPositiveDeterminant`] if the intrinsics give `det(H) <= 0`.
pub fn scale_only_alignment(
    k_prev: &Matrix3<f64>,
    k_curr: &Matrix3<f64>,
    pixels: &[OverlapPixel],
    threshold_prev: f64,
    threshold_curr: f64,
    rotation: Option<&Matrix3<f64>>,
    config: &ScaleAlignConfig,
) -> Result<ScaleAlignment> {
    let r = rotation.copied().unwrap_or_else(Matrix3::identity);
    let ratio = |p: &OverlapPixel| -> Option<f64> {
        let a = p.p_prev.norm();
        let b = (r * p.p_curr).norm();
        (a.is_finite() && b.is_finite() && a > config.min_norm && b > config.min_norm)
            .then_some(a / b)
    };
    let tiers: [(ScaleSource, &PixelFilter<'_>); 3] = [
        (ScaleSource::ConfidentInBoth, &|p| {
            p.conf_prev > threshold_prev && p.conf_curr > threshold_curr
        }),
        (ScaleSource::ConfidentInEither, &|p| {
            p.conf_prev > threshold_prev || p.conf_curr > threshold_curr
        }),
        (ScaleSource::AllValid, &|_| true),
    ];
    let mut chosen = (1.0, 0, ScaleSource::UnitScale);
    for (source, keep) in tiers {
        let mut ratios: Vec<f64> = pixels
            .iter()
            .filter(|p| keep(p))
            .filter_map(ratio)
            .collect();
        if ratios.len() >= config.min_points.max(1) {
            let n = ratios.len();
            chosen = (median(&mut ratios), n, source);
            break;
        }
    }
    let (scale, points_used, source) = chosen;
    let k_prev_inv = k4(k_prev)
        .try_inverse()
        .ok_or(Error::NonPositiveDeterminant { det: 0.0 })?;
    let h =
        k_prev_inv * k4(k_curr) * Matrix4::from_diagonal(&Vector4::new(scale, scale, scale, 1.0));
    Ok(ScaleAlignment {
        h: SL4::from_matrix(h)?,
        scale,
        points_used,
        source,
    })
}

/// Parameters of [`ransac_homography`].
#[derive(Clone, Debug)]
pub struct RansacConfig {
    /// RANSAC iterations (minimal 5-point samples).
    pub iterations: usize,
    /// Inlier threshold on the Euclidean error `‖dehom(H p) − q‖` (metres of `q`).
    pub inlier_threshold: f64,
    /// Seed of the sampler (results are deterministic).
    pub seed: u64,
    /// Refine the refit by Gauss-Newton on the Euclidean error.
    pub refine: bool,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            iterations: 500,
            inlier_threshold: 0.05,
            seed: 0x5eed,
            refine: true,
        }
    }
}

/// Result of [`ransac_homography`].
#[derive(Clone, Debug)]
pub struct HomographyEstimate {
    /// `dst ≃ H src`, det 1.
    pub h: SL4,
    /// Indices of the inlier matches.
    pub inliers: Vec<usize>,
    /// RMS Euclidean error over the inliers.
    pub rms: f64,
}

fn normalizer(pts: &[&Vector3<f64>]) -> Matrix4<f64> {
    let n = pts.len() as f64;
    let centroid = pts.iter().fold(Vector3::zeros(), |a, p| a + *p) / n;
    let mean_dist = pts.iter().map(|p| (*p - centroid).norm()).sum::<f64>() / n;
    let s = if mean_dist > 1e-12 {
        3f64.sqrt() / mean_dist
    } else {
        1.0
    };
    let mut t = Matrix4::identity() * s;
    t[(3, 3)] = 1.0;
    t.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-centroid * s));
    t
}

/// Direct linear transform for `dst ≃ H src` from at least 5 matches (Hartley-normalized; each
/// match gives 3 equations `q_k (h₄·p) − h_k·p = 0`; the solution is the eigenvector of `AᵀA`
/// with the smallest eigenvalue). Not normalized to det 1.
///
/// # Errors
/// [`Error::NotEnoughData`] for fewer than 5 matches, [`Error::Dimension`] for unequal lengths.
pub fn dlt_homography(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    idx: &[usize],
) -> Result<Matrix4<f64>> {
    if src.len() != dst.len() {
        return Err(Error::Dimension {
            what: "homography matches",
            expected: src.len(),
            got: dst.len(),
        });
    }
    if idx.len() < 5 {
        return Err(Error::NotEnoughData(format!(
            "DLT needs 5 matches, got {}",
            idx.len()
        )));
    }
    let ps: Vec<&Vector3<f64>> = idx.iter().map(|&i| &src[i]).collect();
    let qs: Vec<&Vector3<f64>> = idx.iter().map(|&i| &dst[i]).collect();
    let ts = normalizer(&ps);
    let td = normalizer(&qs);
    let mut ata = nalgebra::SMatrix::<f64, 16, 16>::zeros();
    for (p, q) in ps.iter().zip(&qs) {
        let pn = ts * p.push(1.0);
        let qn = td * q.push(1.0);
        for k in 0..3 {
            let mut row = nalgebra::SVector::<f64, 16>::zeros();
            for j in 0..4 {
                row[4 * k + j] = -pn[j];
                row[12 + j] = qn[k] * pn[j];
            }
            ata += row * row.transpose();
        }
    }
    let eig = ata.symmetric_eigen();
    let mut best = 0;
    for i in 1..16 {
        if eig.eigenvalues[i] < eig.eigenvalues[best] {
            best = i;
        }
    }
    let h = eig.eigenvectors.column(best);
    let hn = Matrix4::from_row_slice(h.as_slice());
    let tdi = td
        .try_inverse()
        .ok_or_else(|| Error::NotEnoughData("degenerate points".into()))?;
    Ok(tdi * hn * ts)
}

fn transfer_error(h: &Matrix4<f64>, p: &Vector3<f64>, q: &Vector3<f64>) -> f64 {
    let y = h * p.push(1.0);
    if y.w.abs() < 1e-12 {
        return f64::INFINITY;
    }
    (y.xyz() / y.w - q).norm()
}

/// Normalizes `h` to det 1 (`−H` is the same projective map with the same determinant in 4D, so a
/// negative determinant cannot be fixed by a sign and is an error).
fn to_sl4(h: &Matrix4<f64>) -> Result<SL4> {
    SL4::from_matrix(*h)
}

struct SplitMix(u64);
impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

struct TransferResidual {
    p: Vector4<f64>,
    q: Vector3<f64>,
}
impl Residual<SL4> for TransferResidual {
    fn dim(&self) -> usize {
        3
    }
    fn residual<T: Real>(&self, x: &[SL4<T>]) -> nalgebra::DVector<T> {
        let y = x[0].matrix() * self.p.map(c::<T>);
        nalgebra::DVector::from_fn(3, |i, _| y[i] / y[3] - c::<T>(self.q[i]))
    }
}

/// VGGT-SLAM 1.0's 15-DoF homography from 3D-3D matches `dst[i] ≃ H src[i]` (see module docs).
///
/// # Errors
/// [`Error::NotEnoughData`] with fewer than 5 matches or no hypothesis with 5 inliers;
/// [`Error::NonPositiveDeterminant`] if the refit has `det <= 0`.
pub fn ransac_homography(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    config: &RansacConfig,
) -> Result<HomographyEstimate> {
    if src.len() != dst.len() {
        return Err(Error::Dimension {
            what: "homography matches",
            expected: src.len(),
            got: dst.len(),
        });
    }
    let n = src.len();
    if n < 5 {
        return Err(Error::NotEnoughData(format!("need 5 matches, got {n}")));
    }
    let mut rng = SplitMix(config.seed);
    let mut best: Vec<usize> = Vec::new();
    let mut best_cost = f64::INFINITY;
    for _ in 0..config.iterations.max(1) {
        let mut sample = Vec::with_capacity(5);
        while sample.len() < 5 {
            let i = rng.below(n);
            if !sample.contains(&i) {
                sample.push(i);
            }
        }
        let Ok(h) = dlt_homography(src, dst, &sample) else {
            continue;
        };
        if h.determinant() <= 0.0 {
            continue;
        }
        let mut inliers = Vec::new();
        let mut cost = 0.0;
        for i in 0..n {
            let e = transfer_error(&h, &src[i], &dst[i]);
            if e < config.inlier_threshold {
                inliers.push(i);
                cost += e * e;
            }
        }
        if inliers.len() > best.len() || (inliers.len() == best.len() && cost < best_cost) {
            best = inliers;
            best_cost = cost;
        }
    }
    if best.len() < 5 {
        return Err(Error::NotEnoughData("no hypothesis with 5 inliers".into()));
    }
    // least-squares refit on all inliers, then re-collect inliers once
    let mut h = dlt_homography(src, dst, &best)?;
    let inl: Vec<usize> = (0..n)
        .filter(|&i| transfer_error(&h, &src[i], &dst[i]) < config.inlier_threshold)
        .collect();
    if inl.len() >= 5 {
        h = dlt_homography(src, dst, &inl)?;
        best = inl;
    }
    let mut hs = to_sl4(&h)?;
    if config.refine {
        let mut graph = FactorGraph::new();
        let noise = GaussianNoise::isotropic(3, 1.0)?;
        for &i in &best {
            graph.add(AutoFactor::new(
                &[Key::<SL4>::new(0)],
                TransferResidual {
                    p: src[i].push(1.0),
                    q: dst[i],
                },
                noise.clone(),
            )?);
        }
        let mut v = Values::new();
        v.insert(Key::<SL4>::new(0), hs.clone());
        let sol = Optimizer::new(LmParams::default()).optimize(&graph, v)?;
        if let Ok(refined) = sol.values.get(Key::<SL4>::new(0)) {
            hs = refined.clone();
        }
    }
    let rms = (best
        .iter()
        .map(|&i| transfer_error(hs.matrix(), &src[i], &dst[i]).powi(2))
        .sum::<f64>()
        / best.len() as f64)
        .sqrt();
    Ok(HomographyEstimate {
        h: hs,
        inliers: best,
        rms,
    })
}
