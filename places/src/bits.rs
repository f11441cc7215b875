//! Binary rasters as rows of 64-bit words, for the tiling's block tests and morphology.
//!
//! Bit `i % 64` of word `i / 64` of row `j` is cell `(i, j)`; bits at `i >= w` are always zero.
//! Shifting a row by `d` (`out_i = in_{i + d}`, zero outside `[0, w)`) is a few word operations per
//! 64 cells, so a box operation of radius `r` costs `O(r)` word operations per 64 cells instead of
//! per-cell counting:
//!
//! * dilation by a `(2r+1)^2` square: `out_i = OR_{|d| <= r} in_{i+d}` along rows, then along
//!   columns; cells outside the raster count as unset;
//! * erosion: `AND` instead of `OR`; as cells outside count as unset, a cell within `r` of the border
//!   is never set (exactly the count-based definition `inside && count == (2r+1)^2`);
//! * "any set in the window `[i, i + s) x [j, j + s)`": `OR_{0 <= d < s}` along rows and columns.

/// A `w x h` binary raster (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Bits {
    pub w: usize,
    pub h: usize,
    /// Words per row, `ceil(w / 64)`.
    pub wpr: usize,
    pub words: Vec<u64>,
}

impl Bits {
    pub fn new(w: usize, h: usize) -> Self {
        let wpr = w.div_ceil(64);
        Bits {
            w,
            h,
            wpr,
            words: vec![0; wpr * h],
        }
    }

    /// The raster of `pred(cell index)` over `w x h` cells in row-major order.
    pub fn from_fn(w: usize, h: usize, mut pred: impl FnMut(usize) -> bool) -> Self {
        let mut b = Bits::new(w, h);
        for j in 0..h {
            let row = &mut b.words[j * b.wpr..(j + 1) * b.wpr];
            for (m, word) in row.iter_mut().enumerate() {
                let lo = m * 64;
                let mut x = 0u64;
                for i in lo..(lo + 64).min(w) {
                    x |= u64::from(pred(j * w + i)) << (i - lo);
                }
                *word = x;
            }
        }
        b
    }

    #[cfg(test)]
    pub fn get(&self, i: usize, j: usize) -> bool {
        self.words[j * self.wpr + i / 64] >> (i % 64) & 1 == 1
    }

    #[inline(always)]
    pub fn set(&mut self, i: usize, j: usize) {
        self.words[j * self.wpr + i / 64] |= 1 << (i % 64);
    }

    pub fn row(&self, j: usize) -> &[u64] {
        &self.words[j * self.wpr..(j + 1) * self.wpr]
    }

    /// Mask of the valid bits of the last word of a row.
    fn last_mask(&self) -> u64 {
        match self.w % 64 {
            0 => u64::MAX,
            r => (1u64 << r) - 1,
        }
    }

    /// The cells `(i, j)` that are set, row by row (`f(i, j)`).
    pub fn for_each_set(&self, mut f: impl FnMut(usize, usize)) {
        for j in 0..self.h {
            for (m, &word) in self.row(j).iter().enumerate() {
                let mut x = word;
                while x != 0 {
                    let b = x.trailing_zeros() as usize;
                    f(m * 64 + b, j);
                    x &= x - 1;
                }
            }
        }
    }

    /// `out = in OP (in shifted by d)` folded over `ds` along the rows, restricted to the first
    /// `w_out` cells; `and` selects AND (else OR).
    fn fold_rows(&self, ds: impl Iterator<Item = isize> + Clone, and: bool, w_out: usize) -> Bits {
        let mut out = Bits::new(w_out, self.h);
        let mask = out.last_mask();
        for j in 0..self.h {
            let src = self.row(j);
            let dst = &mut out.words[j * out.wpr..(j + 1) * out.wpr];
            for (m, o) in dst.iter_mut().enumerate() {
                let mut acc = if and { u64::MAX } else { 0 };
                for d in ds.clone() {
                    let x = shifted_word(src, m, d);
                    acc = if and { acc & x } else { acc | x };
                }
                *o = acc;
            }
            if let Some(last) = dst.last_mut() {
                *last &= mask;
            }
        }
        out
    }

    /// Column counterpart of [`Bits::fold_rows`]: row `j` of the output folds rows `j + d`
    /// (rows outside the raster are all unset), for the first `h_out` rows.
    fn fold_cols(&self, ds: impl Iterator<Item = isize> + Clone, and: bool, h_out: usize) -> Bits {
        let mut out = Bits::new(self.w, h_out);
        let wpr = self.wpr;
        for j in 0..h_out {
            let dst = &mut out.words[j * wpr..(j + 1) * wpr];
            dst.fill(if and { u64::MAX } else { 0 });
            for d in ds.clone() {
                let jj = j as isize + d;
                if jj < 0 || jj >= self.h as isize {
                    if and {
                        dst.fill(0);
                        break;
                    }
                    continue;
                }
                let src = self.row(jj as usize);
                for (o, &x) in dst.iter_mut().zip(src) {
                    *o = if and { *o & x } else { *o | x };
                }
            }
        }
        out
    }

    /// Dilation (`dilate`) or erosion by the square of half-side `r` (see the module docs).
    pub fn morph(&self, r: usize, dilate: bool) -> Bits {
        let r = r as isize;
        self.fold_rows(-r..=r, !dilate, self.w)
            .fold_cols(-r..=r, !dilate, self.h)
    }

    /// `out(i, j)` = any cell set in `[i, i + s) x [j, j + s)`, for `i <= w - s`, `j <= h - s`.
    pub fn window_any(&self, s: usize) -> Bits {
        let s = s as isize;
        self.fold_rows(0..s, false, self.w + 1 - s as usize)
            .fold_cols(0..s, false, self.h + 1 - s as usize)
    }

    /// `out(i, j)` = every cell `(i + k d, j)` set for `k < n` (along rows), for `i <= w - 1 - (n-1) d`.
    pub fn all_along_rows(&self, n: usize, d: usize) -> Bits {
        let span = (n - 1) * d;
        self.fold_rows((0..n).map(|k| (k * d) as isize), true, self.w - span)
    }

    /// `out(i, j)` = every cell `(i, j + k d)` set for `k < n` (along columns).
    pub fn all_along_cols(&self, n: usize, d: usize) -> Bits {
        let span = (n - 1) * d;
        self.fold_cols((0..n).map(|k| (k * d) as isize), true, self.h - span)
    }

    /// Cell-wise OR with another raster of the same size.
    pub fn or_with(&mut self, other: &Bits) {
        for (a, &b) in self.words.iter_mut().zip(&other.words) {
            *a |= b;
        }
    }
}

/// Word `m` of the row `src` shifted by `d`: bit `i` of the result is bit `i + d` of `src`
/// (zero where `i + d` falls outside the row's words; bits past the row's width are zero already).
#[inline(always)]
fn shifted_word(src: &[u64], m: usize, d: isize) -> u64 {
    let word = |k: isize| -> u64 {
        if k < 0 || k as usize >= src.len() {
            0
        } else {
            src[k as usize]
        }
    };
    let base = m as isize * 64 + d;
    let (q, r) = (base.div_euclid(64), base.rem_euclid(64) as u32);
    if r == 0 {
        word(q)
    } else {
        (word(q) >> r) | (word(q + 1) << (64 - r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(w: usize, h: usize, p: f64, seed: u64) -> Vec<bool> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..w * h).map(|_| rng.random::<f64>() < p).collect()
    }

    /// Straightforward count-based box morphology (outside counts as unset).
    fn naive_morph(v: &[bool], w: usize, h: usize, r: usize, dilate: bool) -> Vec<bool> {
        let r = r as isize;
        let mut out = vec![false; w * h];
        for j in 0..h as isize {
            for i in 0..w as isize {
                let mut cnt = 0;
                for dj in -r..=r {
                    for di in -r..=r {
                        let (x, y) = (i + di, j + dj);
                        if x >= 0 && y >= 0 && x < w as isize && y < h as isize {
                            cnt += usize::from(v[y as usize * w + x as usize]);
                        }
                    }
                }
                let full = ((2 * r + 1) * (2 * r + 1)) as usize;
                out[j as usize * w + i as usize] = if dilate { cnt > 0 } else { cnt == full };
            }
        }
        out
    }

    fn to_vec(b: &Bits) -> Vec<bool> {
        (0..b.h)
            .flat_map(|j| (0..b.w).map(move |i| (i, j)))
            .map(|(i, j)| b.get(i, j))
            .collect()
    }

    #[test]
    fn morphology_matches_counting() {
        for (w, h, r, seed) in [
            (7, 5, 1, 1),
            (70, 33, 4, 2),
            (130, 40, 10, 3),
            (64, 64, 3, 4),
        ] {
            for p in [0.05, 0.5, 0.9] {
                let v = random(w, h, p, seed);
                let b = Bits::from_fn(w, h, |c| v[c]);
                for dilate in [true, false] {
                    assert_eq!(
                        to_vec(&b.morph(r, dilate)),
                        naive_morph(&v, w, h, r, dilate),
                        "{w}x{h} r {r} dilate {dilate}"
                    );
                }
            }
        }
    }

    #[test]
    fn windows_match_brute_force() {
        for (w, h, s, seed) in [
            (9, 6, 2, 5),
            (131, 70, 4, 6),
            (200, 20, 16, 7),
            (64, 17, 8, 8),
        ] {
            let v = random(w, h, 0.02, seed);
            let b = Bits::from_fn(w, h, |c| v[c]);
            let any = b.window_any(s);
            assert_eq!((any.w, any.h), (w + 1 - s, h + 1 - s));
            for j in 0..any.h {
                for i in 0..any.w {
                    let want = (0..s).any(|dj| (0..s).any(|di| v[(j + dj) * w + i + di]));
                    assert_eq!(any.get(i, j), want);
                }
            }
            let dense = Bits::from_fn(w, h, |c| !v[c]);
            let (n, d) = (3, s);
            if (n - 1) * d < w && (n - 1) * d < h {
                let rows = dense.all_along_rows(n, d);
                let cols = dense.all_along_cols(n, d);
                for j in 0..h {
                    for i in 0..w - (n - 1) * d {
                        assert_eq!(rows.get(i, j), (0..n).all(|k| !v[j * w + i + k * d]));
                    }
                }
                for j in 0..h - (n - 1) * d {
                    for i in 0..w {
                        assert_eq!(cols.get(i, j), (0..n).all(|k| !v[(j + k * d) * w + i]));
                    }
                }
            }
            let mut seen = Vec::new();
            b.for_each_set(|i, j| seen.push(j * w + i));
            let want: Vec<usize> = (0..w * h).filter(|&c| v[c]).collect();
            assert_eq!(seen, want);
        }
    }
}
