//! Robust plane fit: RANSAC on a seeded subsample, then least-squares (total least squares / PCA)
//! refinement on the consensus set.
//!
//! A plane is `{x : n . x + d = 0}` with `|n| = 1`. For three sampled points `a, b, c` the hypothesis
//! normal is `(b - a) x (c - a)`; a sample is degenerate when
//! `|(b - a) x (c - a)| <= 1e-6 |b - a| |c - a|` (the three points are collinear to within 1e-6 rad).
//! A point is an inlier when its distance `|n . x + d|` is below the threshold `tau`. The number of
//! hypotheses adapts to the best inlier ratio `w` seen so far:
//! `N = log(1 - p) / log(1 - w^3)` with confidence `p` = [`PlaneFitParams::confidence`],
//! capped by [`PlaneFitParams::iterations`].
//!
//! Refinement minimizes `sum_i (n . x_i + d)^2` over the inliers subject to `|n| = 1`: the solution is the
//! centroid `x_bar` and the eigenvector of the smallest eigenvalue of the scatter matrix
//! `S = sum_i (x_i - x_bar)(x_i - x_bar)^T`, with `d = -n . x_bar`. Inliers are re-selected with the
//! refined plane and the solve repeated ([`PlaneFitParams::refine_rounds`]).

use nalgebra::{Matrix3, Point3, Unit, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::PlacesError;

/// A plane `n . x + d = 0` with unit normal `n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Unit normal.
    pub normal: Unit<Vector3<f64>>,
    /// Offset `d`.
    pub offset: f64,
}

impl Plane {
    /// Signed distance `n . x + d`.
    pub fn signed_distance(&self, x: &Point3<f64>) -> f64 {
        self.normal.dot(&x.coords) + self.offset
    }

    /// The same plane with the normal flipped.
    pub fn flipped(&self) -> Plane {
        Plane {
            normal: -self.normal,
            offset: -self.offset,
        }
    }
}

/// Settings of [`fit_plane`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaneFitParams {
    /// Inlier distance threshold `tau`, metres (world units). 0.03 m: about 3 sigma of a good RGB-D
    /// sensor's depth noise at 2 m and of GFM depth on floors, while still separating a 5 cm door sill.
    pub inlier_threshold: f64,
    /// Maximum number of RANSAC hypotheses (200 reaches p = 0.999 already at 32 % inliers).
    pub iterations: usize,
    /// Confidence `p` for adaptive termination.
    pub confidence: f64,
    /// Hypotheses are scored on at most this many points drawn (seeded) from the input; keeps RANSAC
    /// cost independent of the cloud size (one submap has ~10^6 ground points).
    pub max_samples: usize,
    /// Refinement uses at most this many points (seeded subsample); 16,384 points pin the normal of a
    /// 5 m floor patch with 1 cm noise to ~0.002 degree (sigma / (extent sqrt(N))).
    pub refine_max_points: usize,
    /// Least-squares refinement rounds (re-selecting inliers each time).
    pub refine_rounds: usize,
    /// Fewer finite points than this is [`PlacesError::TooFewPoints`].
    pub min_points: usize,
    /// The best hypothesis must hold at least this fraction of the RANSAC sample, else
    /// [`PlacesError::NoConsensus`]. 0.2: ground masks are mostly floor; a fit that explains less than a
    /// fifth of the "ground" is not a ground plane.
    pub min_inlier_fraction: f64,
    /// Eigenvalue ratio `lambda_2 / lambda_1` of the scatter below which points count as collinear.
    pub collinear_ratio: f64,
    /// Seed of the ChaCha8 generator (the fit is deterministic for a given input and seed).
    pub seed: u64,
}

impl Default for PlaneFitParams {
    fn default() -> Self {
        PlaneFitParams {
            inlier_threshold: 0.03,
            iterations: 200,
            confidence: 0.999,
            max_samples: 2048,
            refine_max_points: 16_384,
            refine_rounds: 2,
            min_points: 50,
            min_inlier_fraction: 0.2,
            collinear_ratio: 1e-9,
            seed: 0x5eed_9a7e,
        }
    }
}

/// Result of [`fit_plane`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlaneFit {
    /// The refined plane.
    pub plane: Plane,
    /// Inliers of the refined plane among the points used for refinement.
    pub inliers: usize,
    /// Number of points used for refinement.
    pub checked: usize,
    /// Root-mean-square distance of those inliers to the plane.
    pub rms: f64,
    /// Centroid of the refinement inliers (lies on the plane).
    pub centroid: Point3<f64>,
}

/// Fits the dominant plane of `points` (see the module docs for the method).
///
/// The inlier threshold is `params.inlier_threshold` in the units of `points`.
///
/// # Errors
/// [`PlacesError::NonFinitePoint`], [`PlacesError::TooFewPoints`], [`PlacesError::NoConsensus`],
/// [`PlacesError::Collinear`].
pub fn fit_plane(points: &[Point3<f64>], params: &PlaneFitParams) -> Result<PlaneFit, PlacesError> {
    if let Some(index) = points
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(PlacesError::NonFinitePoint {
            what: "fit_plane points",
            index,
        });
    }
    fit_plane_with(points.len(), |i| points[i], params.inlier_threshold, params)
}

/// Plane fit over `len` points produced by `at(i)` (all finite), threshold `tau` in point units.
pub(crate) fn fit_plane_with(
    len: usize,
    at: impl Fn(usize) -> Point3<f64>,
    tau: f64,
    params: &PlaneFitParams,
) -> Result<PlaneFit, PlacesError> {
    let needed_points = params.min_points.max(3);
    if len < needed_points {
        return Err(PlacesError::TooFewPoints {
            got: len,
            needed: needed_points,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let sample = subsample(len, params.max_samples.max(3), &mut rng, &at);
    let m = sample.len();

    let mut best: Option<(Plane, usize)> = None;
    let mut budget = params.iterations.max(1);
    let mut it = 0;
    while it < budget {
        it += 1;
        let i0 = rng.random_range(0..m);
        let mut i1 = rng.random_range(0..m - 1);
        if i1 >= i0 {
            i1 += 1;
        }
        let mut i2 = rng.random_range(0..m - 2);
        for lo in sorted2(i0, i1) {
            if i2 >= lo {
                i2 += 1;
            }
        }
        let (a, b, c) = (sample[i0], sample[i1], sample[i2]);
        let (ab, ac) = (b - a, c - a);
        let cross = ab.cross(&ac);
        let cn = cross.norm();
        if cn.is_nan() || cn <= 1e-6 * ab.norm() * ac.norm() || cn == 0.0 {
            continue;
        }
        let normal = cross / cn;
        let offset = -normal.dot(&a.coords);
        let count = sample
            .iter()
            .filter(|p| (normal.dot(&p.coords) + offset).abs() < tau)
            .count();
        if best.is_none_or(|(_, c)| count > c) {
            best = Some((
                Plane {
                    normal: Unit::new_unchecked(normal),
                    offset,
                },
                count,
            ));
            let w = count as f64 / m as f64;
            let denom = (1.0 - w * w * w).ln();
            if denom < 0.0 {
                let n = ((1.0 - params.confidence).ln() / denom).ceil();
                if n.is_finite() && n >= 0.0 {
                    budget = budget.min((n as usize).max(it));
                }
            }
        }
    }
    let Some((mut plane, best_count)) = best else {
        let ratio = scatter_ratio(sample.iter().copied());
        return Err(PlacesError::Collinear { ratio });
    };
    let needed = ((params.min_inlier_fraction * m as f64).ceil() as usize).max(3);
    if best_count < needed {
        return Err(PlacesError::NoConsensus {
            best_inliers: best_count,
            sampled: m,
            needed,
        });
    }

    let refine_set = if len <= params.refine_max_points {
        (0..len).map(&at).collect::<Vec<_>>()
    } else {
        subsample(len, params.refine_max_points, &mut rng, &at)
    };
    let reference = plane.normal;
    let mut result = None;
    for _ in 0..params.refine_rounds.max(1) {
        let inl: Vec<Point3<f64>> = refine_set
            .iter()
            .copied()
            .filter(|p| plane.signed_distance(p).abs() < tau)
            .collect();
        if inl.len() < 3 {
            break;
        }
        let (centroid, eig_vals, eig_vecs) = scatter_eigen(inl.iter().copied());
        let ratio = if eig_vals[2] > 0.0 {
            eig_vals[1] / eig_vals[2]
        } else {
            0.0
        };
        if ratio < params.collinear_ratio {
            return Err(PlacesError::Collinear { ratio });
        }
        let mut n: Vector3<f64> = eig_vecs.column(0).into_owned();
        if n.dot(&reference) < 0.0 {
            n = -n;
        }
        let normal = Unit::new_normalize(n);
        plane = Plane {
            normal,
            offset: -normal.dot(&centroid.coords),
        };
        result = Some(centroid);
    }
    let Some(_) = result else {
        return Err(PlacesError::NoConsensus {
            best_inliers: best_count,
            sampled: m,
            needed,
        });
    };
    // Final statistics with the refined plane.
    let mut count = 0usize;
    let mut ss = 0.0;
    let mut sum = Vector3::zeros();
    for p in &refine_set {
        let r = plane.signed_distance(p);
        if r.abs() < tau {
            count += 1;
            ss += r * r;
            sum += p.coords;
        }
    }
    let centroid = if count > 0 {
        Point3::from(sum / count as f64)
    } else {
        Point3::origin()
    };
    Ok(PlaneFit {
        plane,
        inliers: count,
        checked: refine_set.len(),
        rms: if count > 0 {
            (ss / count as f64).sqrt()
        } else {
            0.0
        },
        centroid,
    })
}

fn sorted2(a: usize, b: usize) -> [usize; 2] {
    if a < b { [a, b] } else { [b, a] }
}

/// Up to `cap` points drawn uniformly (with replacement, seeded) or all points when `len <= cap`.
fn subsample(
    len: usize,
    cap: usize,
    rng: &mut ChaCha8Rng,
    at: &impl Fn(usize) -> Point3<f64>,
) -> Vec<Point3<f64>> {
    if len <= cap {
        (0..len).map(at).collect()
    } else {
        (0..cap).map(|_| at(rng.random_range(0..len))).collect()
    }
}

/// Centroid, ascending eigenvalues and matching eigenvectors (columns) of the scatter matrix.
fn scatter_eigen(
    points: impl Iterator<Item = Point3<f64>> + Clone,
) -> (Point3<f64>, [f64; 3], Matrix3<f64>) {
    let mut n = 0usize;
    let mut sum = Vector3::zeros();
    for p in points.clone() {
        n += 1;
        sum += p.coords;
    }
    let c = sum / n.max(1) as f64;
    let mut s = Matrix3::zeros();
    for p in points {
        let d = p.coords - c;
        s += d * d.transpose();
    }
    let eig = s.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let vals = [
        eig.eigenvalues[idx[0]].max(0.0),
        eig.eigenvalues[idx[1]].max(0.0),
        eig.eigenvalues[idx[2]].max(0.0),
    ];
    let vecs = Matrix3::from_columns(&[
        eig.eigenvectors.column(idx[0]).into_owned(),
        eig.eigenvectors.column(idx[1]).into_owned(),
        eig.eigenvectors.column(idx[2]).into_owned(),
    ]);
    (Point3::from(c), vals, vecs)
}

/// `lambda_2 / lambda_1` (middle over largest) of the scatter; 0 for coincident points.
fn scatter_ratio(points: impl Iterator<Item = Point3<f64>> + Clone) -> f64 {
    let (_, vals, _) = scatter_eigen(points);
    if vals[2] > 0.0 {
        vals[1] / vals[2]
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_plane(n: usize, tilt: f64) -> Vec<Point3<f64>> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let x = i as f64 * 0.1;
                let y = j as f64 * 0.1;
                v.push(Point3::new(x, y, tilt * x + 1.0));
            }
        }
        v
    }

    #[test]
    fn fits_tilted_plane_with_outliers() {
        let mut pts = grid_plane(40, 0.2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..600 {
            pts.push(Point3::new(
                rng.random_range(0.0..4.0),
                rng.random_range(0.0..4.0),
                rng.random_range(-3.0..3.0),
            ));
        }
        let fit = fit_plane(&pts, &PlaneFitParams::default()).expect("fit");
        let truth = Vector3::new(-0.2, 0.0, 1.0).normalize();
        assert!(fit.plane.normal.dot(&truth).abs() > 1.0 - 1e-9);
        assert!(fit.inliers >= 1600);
    }

    #[test]
    fn typed_errors() {
        let p = PlaneFitParams::default();
        let few = grid_plane(3, 0.0);
        assert!(matches!(
            fit_plane(&few, &p),
            Err(PlacesError::TooFewPoints { got: 9, .. })
        ));
        let line: Vec<_> = (0..100)
            .map(|i| Point3::new(i as f64, 2.0 * i as f64, 0.0))
            .collect();
        assert!(matches!(
            fit_plane(&line, &p),
            Err(PlacesError::Collinear { .. })
        ));
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let cloud: Vec<_> = (0..2000)
            .map(|_| {
                Point3::new(
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                )
            })
            .collect();
        assert!(matches!(
            fit_plane(&cloud, &p),
            Err(PlacesError::NoConsensus { .. })
        ));
        let mut nan = grid_plane(10, 0.0);
        nan[7].x = f64::NAN;
        assert!(matches!(
            fit_plane(&nan, &p),
            Err(PlacesError::NonFinitePoint { index: 7, .. })
        ));
    }

    #[test]
    fn deterministic() {
        let pts = grid_plane(30, 0.1);
        let a = fit_plane(&pts, &PlaneFitParams::default()).expect("fit");
        let b = fit_plane(&pts, &PlaneFitParams::default()).expect("fit");
        assert_eq!(a, b);
    }
}
