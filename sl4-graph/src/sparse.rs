//! Block-sparse symmetric systems on faer's supernodal sparse Cholesky.
//!
//! The pattern is built once from the block adjacency. Its fill-reducing ordering is computed on
//! the **block** graph (faer's AMD on `nb` blocks instead of `n` scalars: a 15-wide SL(4) block
//! is one node, not 15), and the matrix is stored in that order: the lower triangle, CSC, block
//! columns in elimination order. faer's factorization then needs no permutation of its own
//! (`SymmetricOrdering::Identity`) and reads the values in place (its supernodal factor is lower
//! triangular, so the lower storage needs no transposed copy either). The symbolic factorization
//! is computed once and reused for every numeric factorization with the same pattern. Vectors
//! (right-hand sides, `x` of [`BlockPattern::quadratic_form`]) keep the caller's block order
//! ([`BlockPattern::offsets`]); only the stored matrix is permuted.

use crate::error::{Error, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use std::collections::BTreeSet;

/// The pattern of a block-sparse symmetric matrix and its symbolic Cholesky.
pub struct BlockPattern {
    /// Scalar offset of each block (the caller's order, for vectors).
    pub offsets: Vec<usize>,
    /// Size of each block.
    pub dims: Vec<usize>,
    /// Total size.
    pub n: usize,
    /// Elimination position of each block.
    pos: Vec<usize>,
    /// Scalar offset of each block in the stored (elimination) order.
    stored_offsets: Vec<usize>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// For block pair (i ≤ j, caller's ids): index into `col_start` of its first column.
    pair_base: std::collections::HashMap<(usize, usize), usize>,
    /// Per slot column: the value index where the block's rows start in that column (for a
    /// diagonal block, the index of the diagonal entry: its column `k` holds rows `k..d`).
    col_start: Vec<usize>,
    /// Value index of diagonal entry `d` (caller's scalar order).
    diag_pos: Vec<usize>,
    symbolic: SymbolicCholesky<usize>,
    symbolic_mat: SymbolicSparseColMat<usize>,
}

/// Elimination position of each of `nb` blocks with adjacency `rows_of` (`rows_of[j]`: the blocks
/// `i <= j` coupled to `j`, `j` itself included): faer's AMD on the block graph (identity for
/// fewer than three blocks or if AMD fails, which only costs fill).
fn block_order(rows_of: &[BTreeSet<usize>]) -> Vec<usize> {
    let nb = rows_of.len();
    let identity: Vec<usize> = (0..nb).collect();
    if nb < 3 {
        return identity;
    }
    let mut col_ptr = Vec::with_capacity(nb + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for rows in rows_of {
        row_idx.extend(rows.iter().copied());
        col_ptr.push(row_idx.len());
    }
    let nnz = row_idx.len();
    // columns of sorted block ids `i <= j`: a valid upper-triangular pattern
    let mat = SymbolicSparseColMat::new_checked(nb, nb, col_ptr, None, row_idx);
    let (mut perm, mut perm_inv) = (vec![0usize; nb], vec![0usize; nb]);
    let Ok(mut buf) =
        MemBuffer::try_new(faer::sparse::linalg::amd::order_scratch::<usize>(nb, nnz))
    else {
        return identity;
    };
    let ordered = faer::sparse::linalg::amd::order(
        &mut perm,
        &mut perm_inv,
        mat.as_ref(),
        Default::default(),
        MemStack::new(&mut buf),
    );
    // `perm[new] = old`, `perm_inv[old] = new`
    if ordered.is_err() || !is_permutation(&perm_inv) {
        return identity;
    }
    perm_inv
}

fn is_permutation(p: &[usize]) -> bool {
    let mut seen = vec![false; p.len()];
    p.iter()
        .all(|&i| i < p.len() && !std::mem::replace(&mut seen[i], true))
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
        let pos = block_order(&rows_of);
        let mut order = vec![0usize; nb];
        for (b, &p) in pos.iter().enumerate() {
            order[p] = b;
        }
        let mut stored_offsets = vec![0usize; nb];
        let mut acc = 0;
        for &b in &order {
            stored_offsets[b] = acc;
            acc += dims[b];
        }
        // the lower triangle in elimination order: column block `b` holds the blocks coupled to
        // it that are eliminated after it (itself first), by position
        let mut lower_of: Vec<Vec<usize>> = vec![Vec::new(); nb];
        for (j, rows) in rows_of.iter().enumerate() {
            for &i in rows {
                let (c, r) = if pos[i] <= pos[j] { (i, j) } else { (j, i) };
                lower_of[c].push(r);
            }
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut pair_base = std::collections::HashMap::new();
        let mut col_start = Vec::new();
        let mut diag_pos = vec![0; n];
        col_ptr.push(0);
        for &c in &order {
            let rows = &mut lower_of[c];
            rows.sort_unstable_by_key(|&r| pos[r]);
            let mut bases: Vec<(usize, usize)> = Vec::with_capacity(rows.len());
            for &r in rows.iter() {
                let key = if r <= c { (r, c) } else { (c, r) };
                let base = col_start.len();
                pair_base.insert(key, base);
                col_start.extend(std::iter::repeat_n(usize::MAX, dims[c]));
                bases.push((r, base));
            }
            for k in 0..dims[c] {
                for &(r, base) in &bases {
                    col_start[base + k] = row_idx.len();
                    let first = if r == c { k } else { 0 };
                    if r == c {
                        diag_pos[offsets[c] + k] = row_idx.len();
                    }
                    for q in first..dims[r] {
                        row_idx.push(stored_offsets[r] + q);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let symbolic_mat =
            SymbolicSparseColMat::new_checked(n, n, col_ptr.clone(), None, row_idx.clone());
        // Without a permutation faer's symbolic analysis reads the pattern as the upper triangle
        // (whatever the side), so it gets the transpose of the stored lower pattern; the numeric
        // factorization then reads the lower values as they are.
        let upper = symbolic_mat
            .as_ref()
            .to_row_major()
            .map_err(|e| Error::Solver(format!("pattern transpose: {e:?}")))?
            .into_transpose();
        let symbolic = factorize_symbolic_cholesky(
            upper.as_ref(),
            Side::Upper,
            faer::sparse::linalg::cholesky::SymmetricOrdering::Identity,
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
            offsets,
            dims: dims.to_vec(),
            n,
            pos,
            stored_offsets,
            col_ptr,
            row_idx,
            pair_base,
            col_start,
            diag_pos,
            symbolic,
            symbolic_mat,
        })
    }

    /// Number of stored (lower, in elimination order) entries.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// Whether the off-diagonal pair `(bi, bj)` is stored transposed: in the column block of
    /// `bi` (eliminated first), with the rows of `bj`.
    #[inline]
    fn column_of_first(&self, bi: usize, bj: usize) -> bool {
        self.pos[bi] < self.pos[bj]
    }

    /// Adds the dense block `m` (`dims[bi] × dims[bj]`) at block position `(bi, bj)` of the full
    /// symmetric matrix (one triangle is stored; pass each off-diagonal pair once, and a
    /// diagonal block symmetric).
    ///
    /// # Panics
    /// If the pair is not in the pattern (a programming error).
    #[track_caller]
    pub fn add_block(&self, values: &mut [f64], bi: usize, bj: usize, m: &nalgebra::DMatrix<f64>) {
        let key = if bi <= bj { (bi, bj) } else { (bj, bi) };
        let base = self.pair_base[&key];
        if bi == bj {
            for k in 0..self.dims[bj] {
                let start = self.col_start[base + k];
                for r in k..self.dims[bi] {
                    values[start + r - k] += m[(r, k)];
                }
            }
        } else if self.column_of_first(bi, bj) {
            for k in 0..self.dims[bi] {
                let start = self.col_start[base + k];
                for r in 0..self.dims[bj] {
                    values[start + r] += m[(k, r)];
                }
            }
        } else {
            for k in 0..self.dims[bj] {
                let start = self.col_start[base + k];
                for r in 0..self.dims[bi] {
                    values[start + r] += m[(r, k)];
                }
            }
        }
    }

    /// Position of the diagonal entry `(d, d)` (caller's scalar order) in the value array.
    pub fn diag_position(&self, d: usize) -> usize {
        self.diag_pos[d]
    }

    /// `x` (caller's order, `n × ncols` column-major) in the stored order, or back (`inverse`),
    /// written to `out` (same size).
    fn permute_into(&self, x: &[f64], out: &mut [f64], ncols: usize, inverse: bool) {
        for c in 0..ncols {
            let col = c * self.n;
            for (b, &d) in self.dims.iter().enumerate() {
                let (from, to) = if inverse {
                    (self.stored_offsets[b], self.offsets[b])
                } else {
                    (self.offsets[b], self.stored_offsets[b])
                };
                out[col + to..col + to + d].copy_from_slice(&x[col + from..col + from + d]);
            }
        }
    }

    /// `xᵀ A x` for the symmetric matrix with values `values` (`x` in the caller's order).
    pub fn quadratic_form(&self, values: &[f64], x: &[f64]) -> f64 {
        let mut stored = vec![0.0; x.len()];
        self.permute_into(x, &mut stored, 1, false);
        let x = stored;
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
    /// for `rhs` in place (several right-hand sides: column-major, `n × ncols`, caller's order).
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
                Side::Lower,
                Default::default(),
                par,
                stack,
                Default::default(),
            )
            .map_err(|e| Error::Solver(format!("numeric Cholesky: {e:?}")))?;
        let mut stored = vec![0.0; rhs.len()];
        self.permute_into(rhs, &mut stored, ncols, false);
        let rhs_mat = MatMut::from_column_major_slice_mut(&mut stored, self.n, ncols);
        llt.solve_in_place_with_conj(Conj::No, rhs_mat, par, stack);
        self.permute_into(&stored, rhs, ncols, true);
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
        let (di, dj) = (self.dims[bi], self.dims[bj]);
        if bi == bj {
            // column k holds rows k..d
            for (k, bcol) in b.chunks_exact(m).take(dj).enumerate() {
                let start = self.col_start[slot + k] - k;
                for (r, acol) in a.chunks_exact(m).enumerate().take(di).skip(k) {
                    values[start + r] += dot(acol, bcol);
                }
            }
        } else if self.column_of_first(bi, bj) {
            // stored transposed: column r of `bi`, rows of `bj`
            for (r, acol) in a.chunks_exact(m).take(di).enumerate() {
                let start = self.col_start[slot + r];
                for (k, bcol) in b.chunks_exact(m).take(dj).enumerate() {
                    values[start + k] += dot(acol, bcol);
                }
            }
        } else {
            for (k, bcol) in b.chunks_exact(m).take(dj).enumerate() {
                let start = self.col_start[slot + k];
                for (r, acol) in a.chunks_exact(m).take(di).enumerate() {
                    values[start + r] += dot(acol, bcol);
                }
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use proptest::prelude::*;

    /// A block-sparse SPD system written through every entry point (`add_jtj_at` for the
    /// factors' `JᵀJ`, `add_block` for a dense block, the diagonal through `diag_position`) next
    /// to the same matrix assembled densely.
    fn system(
        dims: &[usize],
        pairs: &[(usize, usize)],
        seed: u64,
    ) -> (BlockPattern, Vec<f64>, DMatrix<f64>) {
        let mut state = seed | 1;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let p = BlockPattern::new(dims, pairs.iter().copied()).unwrap();
        let n = p.n;
        let mut values = vec![0.0; p.nnz()];
        let mut dense = DMatrix::<f64>::zeros(n, n);
        let m = 4;
        // each pair (and each block alone) is a factor with a random m-row Jacobian
        let factors: Vec<(usize, usize)> = pairs
            .iter()
            .copied()
            .chain((0..dims.len()).map(|b| (b, b)))
            .collect();
        for &(x, y) in &factors {
            let (bi, bj) = if x <= y { (x, y) } else { (y, x) };
            let ja: Vec<f64> = (0..m * dims[bi]).map(|_| rnd()).collect();
            let jb: Vec<f64> = if bi == bj {
                ja.clone()
            } else {
                (0..m * dims[bj]).map(|_| rnd()).collect()
            };
            let a = DMatrix::from_column_slice(m, dims[bi], &ja);
            let b = DMatrix::from_column_slice(m, dims[bj], &jb);
            let pairs_of = if bi == bj {
                vec![(bi, &a, bi, &a)]
            } else {
                vec![(bi, &a, bi, &a), (bi, &a, bj, &b), (bj, &b, bj, &b)]
            };
            for (u, au, v, bv) in pairs_of {
                let blk = au.transpose() * bv;
                let (ou, ov) = (p.offsets[u], p.offsets[v]);
                dense
                    .view_mut((ou, ov), (dims[u], dims[v]))
                    .add_assign(&blk);
                if u != v {
                    dense
                        .view_mut((ov, ou), (dims[v], dims[u]))
                        .add_assign(&blk.transpose());
                }
                let slot = p.pair_slot(u, v).unwrap();
                p.add_jtj_at(&mut values, slot, u, v, au.as_slice(), bv.as_slice(), m);
            }
        }
        // a dense block through add_block, in the order (larger, smaller) when the pair allows
        if let Some(&(x, y)) = pairs.first() {
            let (bi, bj) = (x.max(y), x.min(y));
            let blk = DMatrix::from_fn(dims[bi], dims[bj], |_, _| 0.1 * rnd());
            p.add_block(&mut values, bi, bj, &blk);
            let (oi, oj) = (p.offsets[bi], p.offsets[bj]);
            dense
                .view_mut((oi, oj), (dims[bi], dims[bj]))
                .add_assign(&blk);
            dense
                .view_mut((oj, oi), (dims[bj], dims[bi]))
                .add_assign(&blk.transpose());
        }
        // damping on the diagonal keeps it positive definite
        for d in 0..n {
            values[p.diag_position(d)] += 2.0 + d as f64 * 0.01;
            dense[(d, d)] += 2.0 + d as f64 * 0.01;
        }
        (p, values, dense)
    }

    trait AddAssign {
        fn add_assign(self, other: &DMatrix<f64>);
    }
    impl AddAssign for nalgebra::DMatrixViewMut<'_, f64> {
        fn add_assign(mut self, other: &DMatrix<f64>) {
            for (a, b) in self.iter_mut().zip(other.iter()) {
                *a += b;
            }
        }
    }

    /// A chain with loop closures and mixed block sizes (15, 6, 3, 1): the solve, the quadratic
    /// form and the diagonal agree with the dense matrix (solution and form to 1e-9 relative).
    #[test]
    fn permuted_lower_storage_matches_the_dense_matrix() {
        let dims = [15, 6, 15, 3, 15, 1, 6, 15, 15, 6];
        let mut pairs: Vec<(usize, usize)> = (1..dims.len()).map(|j| (j - 1, j)).collect();
        pairs.extend([(0, 9), (2, 7), (8, 3), (5, 1), (9, 4)]);
        let (p, values, dense) = system(&dims, &pairs, 7);
        let n = p.n;
        let rhs: Vec<f64> = (0..2 * n).map(|i| ((i * 37) % 11) as f64 - 5.0).collect();
        let mut x = rhs.clone();
        p.solve_in_place(&values, &mut x, 2).unwrap();
        let chol = dense.clone().cholesky().unwrap();
        for c in 0..2 {
            let b = DVector::from_column_slice(&rhs[c * n..(c + 1) * n]);
            let want = chol.solve(&b);
            let got = DVector::from_column_slice(&x[c * n..(c + 1) * n]);
            assert!((&got - &want).norm() <= 1e-9 * want.norm(), "column {c}");
        }
        let v = DVector::from_column_slice(&rhs[..n]);
        let q = p.quadratic_form(&values, &rhs[..n]);
        let want = (v.transpose() * &dense * &v)[0];
        assert!((q - want).abs() <= 1e-9 * want.abs());
        // (the sums run in another order than nalgebra's product: 1e-12 relative)
        for d in 0..n {
            let (got, want) = (values[p.diag_position(d)], dense[(d, d)]);
            assert!((got - want).abs() <= 1e-12 * want.abs(), "diagonal {d}");
        }
    }

    proptest! {
        /// Random patterns (any block sizes 1 to 15, any pairs): the sparse solve equals the
        /// dense Cholesky solve to 1e-8 relative.
        #[test]
        fn random_patterns_solve_as_the_dense_matrix(
            dims in proptest::collection::vec(1usize..16, 1..12),
            raw in proptest::collection::vec((0usize..12, 0usize..12), 0..30),
            seed in 1u64..u64::MAX,
        ) {
            let nb = dims.len();
            let pairs: Vec<(usize, usize)> = raw
                .into_iter()
                .map(|(a, b)| (a % nb, b % nb))
                .filter(|(a, b)| a != b)
                .collect();
            let (p, values, dense) = system(&dims, &pairs, seed);
            let rhs: Vec<f64> = (0..p.n).map(|i| (i as f64 * 0.7).sin()).collect();
            let mut x = rhs.clone();
            p.solve_in_place(&values, &mut x, 1).unwrap();
            let want = dense.cholesky().unwrap().solve(&DVector::from_column_slice(&rhs));
            let got = DVector::from_column_slice(&x);
            prop_assert!((&got - &want).norm() <= 1e-8 * want.norm().max(1e-12));
        }
    }
}
