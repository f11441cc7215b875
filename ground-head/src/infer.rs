//! The inference path: the same network as [`crate::GroundHead::forward`] without autodiff: the
//! projection on candle's GEMM, everything else as plain loops over NHWC buffers (candle's im2col
//! copies and GEMM packing dominate the 3x3 convolutions at a head's channel counts).
//!
//! - 1x1 projection: one candle GEMM `[B hw, C] x [C, h0]`, then bias + ReLU.
//! - 3x3 conv (padding 1) computed directly per output pixel (see [`conv3x3_relu`]): for the
//!   channel counts of a head (tens) candle's GEMM spends its time packing and im2col copying.
//! - 2x upsampling (bilinear `align_corners = false` or nearest) and the final resize to image
//!   resolution (bilinear, `align_corners = false`, PyTorch's source-index rule) as separable loops.
//!
//! Frames (or rows) run in parallel with rayon.

use candle_core::Tensor;
use rayon::prelude::*;

use crate::error::Result;

use crate::config::UpsampleMode;

/// An NHWC feature map.
pub(crate) struct Map {
    pub b: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
}

/// `relu(x W + bias)` for `x [n, k]`, `W [k, m]` (candle tensors; the GEMM is candle's, whose
/// register blocking reuses each loaded row of `W` over several tokens).
pub(crate) fn dense_relu(x: &Tensor, w: &Tensor, bias: &[f32]) -> Result<Vec<f32>> {
    let mut y: Vec<f32> = x.matmul(w)?.flatten_all()?.to_vec1()?;
    let m = bias.len();
    y.par_chunks_mut(m * 256).for_each(|rows| {
        for row in rows.chunks_exact_mut(m) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v = (*v + b).max(0.0);
            }
        }
    });
    Ok(y)
}

/// 3x3 convolution (padding 1) + bias + ReLU of `x` with HWIO weights `w` (`[3, 3, c_in, c_out]`,
/// flat), computed directly: per output pixel, `acc = bias + sum_{dy, dx, c} x[nb, c] w[dy, dx, c, :]`
/// (a broadcast-multiply-add over the `c_out` outputs). No im2col matrix and no GEMM packing, which
/// dominate for these small channel counts. Rows run in parallel; on x86-64 with AVX2 + FMA the same
/// loop runs as an AVX2 + FMA build (runtime detection).
pub(crate) fn conv3x3_relu(x: &Map, w: &[f32], bias: &[f32]) -> Map {
    let co = bias.len();
    let n = x.b * x.h * x.w;
    let mut out = vec![0.0f32; n * co];
    out.par_chunks_mut(x.w * co)
        .enumerate()
        .for_each(|(row, dst)| conv_row(x, w, bias, row, dst));
    Map {
        b: x.b,
        h: x.h,
        w: x.w,
        c: co,
        data: out,
    }
}

/// One output row `(b, i) = (row / h, row % h)` of [`conv3x3_relu`].
fn conv_row(x: &Map, w: &[f32], bias: &[f32], row: usize, dst: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            #[allow(unsafe_code)]
            // SAFETY: `conv_row_avx2` only enables AVX2 and FMA, which the running CPU has
            // (checked just above).
            unsafe {
                conv_row_avx2(x, w, bias, row, dst)
            };
            return;
        }
    }
    conv_row_generic::<false>(x, w, bias, row, dst);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn conv_row_avx2(x: &Map, w: &[f32], bias: &[f32], row: usize, dst: &mut [f32]) {
    conv_row_generic::<true>(x, w, bias, row, dst);
}

/// See [`conv_row`]; `F` selects fused multiply-adds (only in the FMA build).
#[inline(always)]
fn conv_row_generic<const F: bool>(x: &Map, w: &[f32], bias: &[f32], row: usize, dst: &mut [f32]) {
    let (h, wd, ci) = (x.h, x.w, x.c);
    let co = bias.len();
    let (b, i) = (row / h, row % h);
    // outputs in blocks of `BLK` kept in registers; the last block may be shorter
    const BLK: usize = 16;
    for (j, px) in dst.chunks_exact_mut(co).enumerate() {
        for o0 in (0..co).step_by(BLK) {
            let nb = BLK.min(co - o0);
            let mut acc = [0.0f32; BLK];
            acc[..nb].copy_from_slice(&bias[o0..o0 + nb]);
            for dy in 0..3 {
                let ii = i as isize + dy as isize - 1;
                if ii < 0 || ii >= h as isize {
                    continue;
                }
                for dx in 0..3 {
                    let jj = j as isize + dx as isize - 1;
                    if jj < 0 || jj >= wd as isize {
                        continue;
                    }
                    let src = ((b * h + ii as usize) * wd + jj as usize) * ci;
                    let xp = &x.data[src..src + ci];
                    let wk = &w[(3 * dy + dx) * ci * co..(3 * dy + dx + 1) * ci * co];
                    if nb == BLK {
                        for (&xv, wr) in xp.iter().zip(wk.chunks_exact(co)) {
                            let Ok(wb) = <&[f32; BLK]>::try_from(&wr[o0..o0 + BLK]) else {
                                continue;
                            };
                            for l in 0..BLK {
                                acc[l] = if F {
                                    xv.mul_add(wb[l], acc[l])
                                } else {
                                    acc[l] + xv * wb[l]
                                };
                            }
                        }
                    } else {
                        for (&xv, wr) in xp.iter().zip(wk.chunks_exact(co)) {
                            for (a, &wv) in acc.iter_mut().zip(&wr[o0..o0 + nb]) {
                                *a = if F { xv.mul_add(wv, *a) } else { *a + xv * wv };
                            }
                        }
                    }
                }
            }
            for (d, a) in px[o0..o0 + nb].iter_mut().zip(&acc) {
                *d = a.max(0.0);
            }
        }
    }
}

/// 2x upsampling of `x` along width, then height (the order of [`crate::upsample2x`]).
pub(crate) fn upsample2x(x: &Map, mode: UpsampleMode) -> Map {
    let (h, w, c) = (x.h, x.w, x.c);
    // width: [b, h, w, c] -> [b, h, 2w, c]
    let mut wide = vec![0.0f32; x.b * h * 2 * w * c];
    wide.par_chunks_mut(2 * w * c)
        .zip(x.data.par_chunks(w * c))
        .for_each(|(dst, src)| {
            for j in 0..w {
                let cur = &src[j * c..(j + 1) * c];
                let (prev, next) = match mode {
                    UpsampleMode::Nearest => (cur, cur),
                    UpsampleMode::Bilinear => (
                        &src[j.saturating_sub(1) * c..(j.saturating_sub(1) + 1) * c],
                        &src[(j + 1).min(w - 1) * c..((j + 1).min(w - 1) + 1) * c],
                    ),
                };
                let (even, odd) = dst[2 * j * c..(2 * j + 2) * c].split_at_mut(c);
                lerp2(mode, cur, prev, next, even, odd);
            }
        });
    // height: [b, h, 2w, c] -> [b, 2h, 2w, c]
    let rw = 2 * w * c;
    let mut out = vec![0.0f32; x.b * 2 * h * rw];
    out.par_chunks_mut(2 * rw)
        .enumerate()
        .for_each(|(row, dst)| {
            let (b, i) = (row / h, row % h);
            let at = |ii: usize| &wide[(b * h + ii) * rw..(b * h + ii + 1) * rw];
            let cur = at(i);
            let (prev, next) = (at(i.saturating_sub(1)), at((i + 1).min(h - 1)));
            let (even, odd) = dst.split_at_mut(rw);
            lerp2(mode, cur, prev, next, even, odd);
        });
    Map {
        b: x.b,
        h: 2 * h,
        w: 2 * w,
        c,
        data: out,
    }
}

/// `even = 0.75 cur + 0.25 prev`, `odd = 0.75 cur + 0.25 next` (bilinear) or copies (nearest).
#[inline]
fn lerp2(
    mode: UpsampleMode,
    cur: &[f32],
    prev: &[f32],
    next: &[f32],
    even: &mut [f32],
    odd: &mut [f32],
) {
    match mode {
        UpsampleMode::Nearest => {
            even.copy_from_slice(cur);
            odd.copy_from_slice(cur);
        }
        UpsampleMode::Bilinear => {
            for (((e, o), (&x, &p)), &n) in even
                .iter_mut()
                .zip(odd.iter_mut())
                .zip(cur.iter().zip(prev))
                .zip(next)
            {
                *e = x * 0.75 + p * 0.25;
                *o = x * 0.75 + n * 0.25;
            }
        }
    }
}

/// The 1x1 output layer: one logit per pixel, `[b, h, w, 1]`.
pub(crate) fn logits(x: &Map, w: &[f32], bias: f32) -> Map {
    let mut out = vec![0.0f32; x.b * x.h * x.w];
    out.par_chunks_mut(x.w)
        .zip(x.data.par_chunks(x.w * x.c))
        .for_each(|(dst, src)| {
            for (d, px) in dst.iter_mut().zip(src.chunks_exact(x.c)) {
                *d = bias + px.iter().zip(w).map(|(a, b)| a * b).sum::<f32>();
            }
        });
    Map {
        b: x.b,
        h: x.h,
        w: x.w,
        c: 1,
        data: out,
    }
}

/// Source indices and weight of one output coordinate (PyTorch's `align_corners = false` rule, as
/// candle's `upsample_bilinear2d`: `src = (dst + 0.5) in / out - 0.5`, clamped at 0).
fn taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f64)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let s = (scale * (o as f64 + 0.5) - 0.5).max(0.0);
            let i0 = s.floor() as usize;
            let i1 = (i0 + 1).min(n_in - 1);
            (i0.min(n_in - 1), i1, (s - i0 as f64).clamp(0.0, 1.0))
        })
        .collect()
}

/// Bilinear resize of single-channel frames `[b, h, w]` to `[b, out_h, out_w]` (the values of
/// candle's `upsample_bilinear2d(out_h, out_w, false)` to float rounding), separable: each input row
/// is interpolated along x once, then output rows blend two of those.
pub(crate) fn resize_bilinear(x: &Map, out_h: usize, out_w: usize) -> Vec<f32> {
    let (h, w) = (x.h, x.w);
    let th = taps(h, out_h);
    let tw: Vec<(usize, usize, f32)> = taps(w, out_w)
        .into_iter()
        .map(|(a, b, t)| (a, b, t as f32))
        .collect();
    let mut out = vec![0.0f32; x.b * out_h * out_w];
    out.par_chunks_mut(out_h * out_w)
        .zip(x.data.par_chunks(h * w))
        .for_each(|(dst, src)| {
            let mut rows = vec![0.0f32; h * out_w];
            for (r, s) in rows.chunks_exact_mut(out_w).zip(src.chunks_exact(w)) {
                for (d, &(x0, x1, t)) in r.iter_mut().zip(&tw) {
                    *d = s[x0] * (1.0 - t) + s[x1] * t;
                }
            }
            for (d, &(y0, y1, t)) in dst.chunks_exact_mut(out_w).zip(&th) {
                let t = t as f32;
                let (r0, r1) = (
                    &rows[y0 * out_w..(y0 + 1) * out_w],
                    &rows[y1 * out_w..(y1 + 1) * out_w],
                );
                for ((v, &a), &b) in d.iter_mut().zip(r0).zip(r1) {
                    *v = a * (1.0 - t) + b * t;
                }
            }
        });
    out
}
