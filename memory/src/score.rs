//! Cosine scoring of a query against the embedding matrix.

/// Rows scored per parallel task.
#[cfg(feature = "rayon")]
const ROWS_PER_TASK: usize = 512;

/// The similarity cutoff `s - (1 - ratio) |s|` at `ratio` of a score `s` (`ratio s` for positive
/// `s`, and still below `s` for a negative one): the walk's bound below the best keyframe
/// ([`crate::QueryConfig::min_score_ratio`]) and below a found one
/// ([`crate::QueryConfig::found_score_ratio`]).
#[inline]
pub fn score_cutoff(score: f32, ratio: f32) -> f32 {
    score - (1.0 - ratio) * score.abs()
}

/// Dot product with 8 independent accumulators (lets the compiler vectorize).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `scores[i] = <M_i, q>` for the row-major `n x dim` matrix `m` (rows and `q` unit: cosines).
pub fn cosine_scores(m: &[f32], dim: usize, q: &[f32]) -> Vec<f32> {
    let n = m.len().checked_div(dim).unwrap_or(0);
    let mut out = vec![0.0f32; n];
    #[cfg(feature = "rayon")]
    {
        use rayon::prelude::*;
        out.par_chunks_mut(ROWS_PER_TASK)
            .zip(m.par_chunks(ROWS_PER_TASK * dim))
            .for_each(|(o, rows)| {
                for (s, row) in o.iter_mut().zip(rows.chunks_exact(dim)) {
                    *s = dot(row, q);
                }
            });
    }
    #[cfg(not(feature = "rayon"))]
    for (s, row) in out.iter_mut().zip(m.chunks_exact(dim)) {
        *s = dot(row, q);
    }
    out
}

/// Slack added to the quantization bound for f32 rounding in the approximate dot products.
const ROUNDING_SLACK: f32 = 1e-5;

/// An `i8` copy of the embedding matrix for a first scoring pass at a quarter of the memory
/// traffic. Row `i` is `scale_i * codes_i` with `scale_i = max|e_i| / 127`; `err_i = |e_i -
/// scale_i codes_i|_2` bounds the error of its approximate score for a unit query
/// (Cauchy-Schwarz), so candidate sets computed from it are exact after rescoring in `f32`.
#[derive(Debug, Clone, Default)]
pub struct QuantizedRows {
    dim: usize,
    codes: Vec<i8>,
    scale: Vec<f32>,
    err: Vec<f32>,
}

impl QuantizedRows {
    /// Empty set of rows of `dim`.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            ..Self::default()
        }
    }

    /// Quantizes a whole row-major matrix.
    pub fn from_matrix(m: &[f32], dim: usize) -> Self {
        let mut q = Self::new(dim);
        for row in m.chunks_exact(dim.max(1)) {
            q.push(row);
        }
        q
    }

    /// Appends one row.
    pub fn push(&mut self, row: &[f32]) {
        let amax = row.iter().fold(0.0f32, |a, x| a.max(x.abs()));
        let scale = if amax > 0.0 { amax / 127.0 } else { 1.0 };
        let mut e2 = 0.0f64;
        for &x in row {
            let c = (x / scale).round().clamp(-127.0, 127.0) as i8;
            let d = f64::from(x) - f64::from(scale) * f64::from(c);
            e2 += d * d;
            self.codes.push(c);
        }
        self.scale.push(scale);
        self.err.push(e2.sqrt() as f32 + ROUNDING_SLACK);
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.scale.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.scale.is_empty()
    }

    /// Approximate scores `scale_i <codes_i, q>`.
    pub fn approx_scores(&self, q: &[f32]) -> Vec<f32> {
        let dim = self.dim;
        let mut out = vec![0.0f32; self.len()];
        let row_dot = |codes: &[i8], q: &[f32]| {
            let mut acc = [0.0f32; 8];
            let cc = codes.chunks_exact(8);
            let cq = q.chunks_exact(8);
            let (rc, rq) = (cc.remainder(), cq.remainder());
            for (x, y) in cc.zip(cq) {
                for k in 0..8 {
                    acc[k] += f32::from(x[k]) * y[k];
                }
            }
            let mut s: f32 = acc.iter().sum();
            for (x, y) in rc.iter().zip(rq) {
                s += f32::from(*x) * y;
            }
            s
        };
        #[cfg(feature = "rayon")]
        {
            use rayon::prelude::*;
            out.par_chunks_mut(ROWS_PER_TASK)
                .zip(self.codes.par_chunks(ROWS_PER_TASK * dim))
                .zip(self.scale.par_chunks(ROWS_PER_TASK))
                .for_each(|((o, rows), sc)| {
                    for ((s, row), k) in o.iter_mut().zip(rows.chunks_exact(dim)).zip(sc) {
                        *s = k * row_dot(row, q);
                    }
                });
        }
        #[cfg(not(feature = "rayon"))]
        for ((s, row), k) in out
            .iter_mut()
            .zip(self.codes.chunks_exact(dim))
            .zip(&self.scale)
        {
            *s = k * row_dot(row, q);
        }
        out
    }

    /// Exact candidates `{i : <e_i, q> >= best - (1 - ratio)|best|}` with their exact scores, best
    /// first (ties by index), and the exact best score; `m` is the `f32` matrix these rows quantize
    /// and `q` is unit. Only rows whose bound reaches the cutoff are rescored in `f32`.
    pub fn candidates(&self, m: &[f32], q: &[f32], ratio: f32) -> (Vec<(u32, f32)>, f32) {
        let dim = self.dim;
        let approx = self.approx_scores(q);
        let exact = |i: usize| dot(&m[i * dim..(i + 1) * dim], q);
        let lower = approx
            .iter()
            .zip(&self.err)
            .map(|(s, e)| s - e)
            .fold(f32::NEG_INFINITY, f32::max);
        if !lower.is_finite() {
            return (Vec::new(), f32::NEG_INFINITY);
        }
        let best = (0..approx.len())
            .filter(|&i| approx[i] + self.err[i] >= lower)
            .map(exact)
            .fold(f32::NEG_INFINITY, f32::max);
        let cutoff = score_cutoff(best, ratio);
        let mut c: Vec<(u32, f32)> = (0..approx.len())
            .filter(|&i| approx[i] + self.err[i] >= cutoff)
            .map(|i| (i as u32, exact(i)))
            .filter(|&(_, s)| s >= cutoff)
            .collect();
        c.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        (c, best)
    }
}
