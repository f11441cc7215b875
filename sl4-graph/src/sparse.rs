//! Block-sparse symmetric systems on faer's supernodal sparse Cholesky.
//!
//! The pattern (upper triangle, CSC) is built once from the block adjacency; the symbolic
//! factorization (with faer's AMD fill-reducing ordering) is computed once and reused for every
//! numeric factorization with the same pattern.

use crate::error::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use std::collections::BTreeSet;

/// The pattern of a block-sparse symmetric matrix and its symbolic Cholesky.
pub struct BlockPattern {
    /// Scalar offset of each block.
    pub offsets: Vec<usize>,
    /// Size of each block.
    pub dims: Vec<usize>,
    /// Total size.
    pub n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// For block pair (i ≤ j): index into `col_start` of its first column.
    pair_base: std::collections::HashMap<(usize, usize), usize>,
    col_start: Vec<usize>,
    diag_pos: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    symbolic_mat: SymbolicSparseColMat<usize>,
}

impl BlockPattern {
    /// Builds the pattern for blocks of sizes `dims` and the (unordered) block pairs in `pairs`
    /// (diagonal blocks are always present).
    ///
    /// # Errors
    /// [`Error::Solver`] if the symbolic factorization fails.
    pub fn new(dims: &[usize], pairs: impl IntoIterator<Item = (usize, usize)>) -> Result<Self> {
        let nb = dims.len();
        let mut offsets = Vec::with_capacity(nb);
        let mut n = 0;
        for &d in dims {
            offsets.push(n);
            n += d;
        }
        let mut rows_of: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); nb];
        for (b, rows) in rows_of.iter_mut().enumerate() {
            rows.insert(b);
        }
        for (a, b) in pairs {
            let (i, j) = if a <= b { (a, b) } else { (b, a) };
            rows_of[j].insert(i);
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut pair_base = std::collections::HashMap::new();
        let mut col_start = Vec::new();
        let mut diag_pos = vec![0; n];
        col_ptr.push(0);
        for j in 0..nb {
            for &i in &rows_of[j] {
                pair_base.insert((i, j), col_start.len());
                col_start.extend(std::iter::repeat_n(usize::MAX, dims[j]));
            }
            let bases: Vec<(usize, usize)> = rows_of[j]
                .iter()
                .map(|&i| (i, pair_base[&(i, j)]))
                .collect();
            for k in 0..dims[j] {
                let col = offsets[j] + k;
                for &(i, base) in &bases {
                    col_start[base + k] = row_idx.len();
                    let rows = if i == j { k + 1 } else { dims[i] };
                    for r in 0..rows {
                        row_idx.push(offsets[i] + r);
                    }
                    if i == j {
                        diag_pos[col] = row_idx.len() - 1;
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let symbolic_mat =
            SymbolicSparseColMat::new_checked(n, n, col_ptr.clone(), None, row_idx.clone());
        let symbolic = factorize_symbolic_cholesky(
            symbolic_mat.as_ref(),
            Side::Upper,
            Default::default(),
            // Supernodal always: the blocks are dense (6 or 15 wide), which supernodes factor
            // as dense panels. faer's automatic choice took the simplicial factorization for the
            // ~100-submap SL(4) chains of `foundit demo`, where this one cut the optimization
            // per submap from 6.0 to 4.1 ms (seed 0, one run each); the `lm` benches on
            // sphere2500 and a 2000-node SL(4) ring took 1.66 / 0.65 s with it, 1.77 / 0.76 s
            // without (one run each, within this machine's noise).
            faer::sparse::linalg::cholesky::CholeskySymbolicParams {
                supernodal_flop_ratio_threshold:
                    faer::sparse::linalg::SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            },
        )
        .map_err(|e| Error::Solver(format!("symbolic factorization: {e:?}")))?;
        Ok(Self {
            offsets: offsets.clone(),
            dims: dims.to_vec(),
            n,
            col_ptr,
            row_idx,
            pair_base,
            col_start,
            diag_pos,
            symbolic,
            symbolic_mat,
        })
    }

    /// Number of stored (upper) entries.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// Adds the dense block `m` (`dims[bi] × dims[bj]`) at block position `(bi, bj)` of the full
    /// symmetric matrix (only the upper triangle is stored; pass each off-diagonal pair once).
    ///
    /// # Panics
    /// If the pair is not in the pattern (a programming error).
    #[track_caller]
    pub fn add_block(&self, values: &mut [f64], bi: usize, bj: usize, m: &nalgebra::DMatrix<f64>) {
        if bi <= bj {
            let base = self.pair_base[&(bi, bj)];
            for k in 0..self.dims[bj] {
                let start = self.col_start[base + k];
                let rows = if bi == bj { k + 1 } else { self.dims[bi] };
                for r in 0..rows {
                    values[start + r] += m[(r, k)];
                }
            }
        } else {
            let base = self.pair_base[&(bj, bi)];
            for k in 0..self.dims[bi] {
                let start = self.col_start[base + k];
                for r in 0..self.dims[bj] {
                    values[start + r] += m[(k, r)];
                }
            }
        }
    }

    /// Position of the diagonal entry `(d, d)` in the value array.
    pub fn diag_position(&self, d: usize) -> usize {
        self.diag_pos[d]
    }

    /// `xᵀ A x` for the symmetric matrix with upper values `values`.
    pub fn quadratic_form(&self, values: &[f64], x: &[f64]) -> f64 {
        let mut s = 0.0;
        for j in 0..self.n {
            let range = self.col_ptr[j]..self.col_ptr[j + 1];
            for (&i, &val) in self.row_idx[range.clone()].iter().zip(&values[range]) {
                let v = val * x[i] * x[j];
                s += if i == j { v } else { 2.0 * v };
            }
        }
        s
    }

    /// Factorizes the matrix with these values (reusing the symbolic factorization) and solves
    /// for `rhs` in place (several right-hand sides: column-major, `n × ncols`).
    ///
    /// # Errors
    /// [`Error::Solver`] if the matrix is not positive definite.
    pub fn solve_in_place(&self, values: &[f64], rhs: &mut [f64], ncols: usize) -> Result<()> {
        let par = Par::Seq;
        let mat = SparseColMatRef::new(self.symbolic_mat.as_ref(), values);
        let mut l_values = vec![0.0; self.symbolic.len_val()];
        let scratch = self
            .symbolic
            .factorize_numeric_llt_scratch::<f64>(par, Default::default())
            .or(self.symbolic.solve_in_place_scratch::<f64>(ncols, par));
        let mut buf = MemBuffer::try_new(scratch)
            .map_err(|_| Error::Solver("out of memory for the factorization".into()))?;
        let stack = MemStack::new(&mut buf);
        let llt = self
            .symbolic
            .factorize_numeric_llt::<f64>(
                &mut l_values,
                mat,
                Side::Upper,
                Default::default(),
                par,
                stack,
                Default::default(),
            )
            .map_err(|e| Error::Solver(format!("numeric Cholesky: {e:?}")))?;
        let rhs_mat = MatMut::from_column_major_slice_mut(rhs, self.n, ncols);
        llt.solve_in_place_with_conj(Conj::No, rhs_mat, par, stack);
        Ok(())
    }

    /// Base slot of block pair `(i, j)` for [`BlockPattern::add_jtj_at`] (`None` if absent).
    pub fn pair_slot(&self, bi: usize, bj: usize) -> Option<usize> {
        let key = if bi <= bj { (bi, bj) } else { (bj, bi) };
        self.pair_base.get(&key).copied()
    }

    /// Adds `Σ_r a[r, k] b[r, l]` (i.e. `AᵀB`, with `A`, `B` column-major `m × dims`) at block
    /// `(bi, bj)` with `bi <= bj` and precomputed `slot` (see [`BlockPattern::pair_slot`]).
    #[allow(clippy::too_many_arguments)]
    pub fn add_jtj_at(
        &self,
        values: &mut [f64],
        slot: usize,
        bi: usize,
        bj: usize,
        a: &[f64],
        b: &[f64],
        m: usize,
    ) {
        if m == 0 {
            return;
        }
        for k in 0..self.dims[bj] {
            let start = self.col_start[slot + k];
            let bcol = &b[k * m..(k + 1) * m];
            let rows = if bi == bj { k + 1 } else { self.dims[bi] };
            for (r, acol) in a.chunks_exact(m).take(rows).enumerate() {
                values[start + r] += dot(acol, bcol);
            }
        }
    }
}

/// `Σ_t a[t] b[t]` over four interleaved partial sums (which vectorize; a single running sum is
/// a chain of dependent additions).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0f64; 4];
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}
