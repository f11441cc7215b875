//! Cosine scoring of a query against the embedding matrix.

/// Rows scored per parallel task.
#[cfg(feature = "rayon")]
const ROWS_PER_TASK: usize = 512;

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
