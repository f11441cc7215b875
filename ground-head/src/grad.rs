//! The training step's forward and backward pass written out by hand (no autodiff graph).
//!
//! Everything after the 1x1 projection, for a batch whose projection `z = T W_p` (without its bias)
//! the trainer has already computed: the forward pass reuses the inference kernels of
//! [`crate::infer`], keeping the activations; the backward pass applies the adjoint of each layer:
//!
//! - loss on the native logits `z` (targets `y`, `N` pixels, `n` frames, `p = sigmoid(z)`):
//!   `dL/dz = w_bce (p - y) / N + (w_dice / n) dD_f/dp p (1 - p)` with
//!   `dD_f/dp = -(2 y (S + 1) - (2 I + 1)) / (S + 1)^2`, `I = sum p y`, `S = sum p + sum y`;
//! - 2x upsampling: its transpose (bilinear: `dx[j] = 0.75 (d[2j] + d[2j+1]) + 0.25 d[2j+2] +
//!   0.25 d[2j-1]`, the clamped edge taps folded back onto `j = 0` and `j = n - 1`; nearest:
//!   `d[2j] + d[2j+1]`), height then width (the forward runs width then height);
//! - ReLU: the gradient passes where the activation is positive;
//! - 3x3 convolution (padding 1): `dW[dy, dx, c, o] = sum_px x[px + d - 1, c] g[px, o]`,
//!   `db = sum_px g`, `dx[q, c] = sum_{d, o} g[q - d + 1, o] W[d, c, o]`;
//! - 1x1 output layer: `dw = sum_px r[px] g[px]`, `dr = g w`.
//!
//! Why by hand: candle 0.11 runs every element-wise op of at least 64 Ki values on its own spinning
//! thread pool; on a loaded machine the spinning thread waits for a core at each of the several
//! hundred ops of a step (an epoch took 23 s at load 8, 6 s with that pool off). Here the work is a
//! few loops over small NHWC maps, parallel over frames (rayon) and summed in frame order, so the
//! result is deterministic. Tested against candle's autodiff of [`crate::GroundHead::forward`].

use rayon::prelude::*;

use crate::config::{HeadConfig, UpsampleMode};
use crate::infer::{self, Map};

/// Loss of a batch and the gradients of everything but the projection weight.
pub(crate) struct Gradients {
    /// The batch loss (as [`crate::loss`]).
    pub loss: f64,
    /// Gradient of `z` (the projection before its bias), `[n hw, h0]`.
    pub dz: Vec<f32>,
    /// Gradients in [`crate::param_specs`] order; entry 0 (the projection weight) is left empty.
    pub params: Vec<Vec<f32>>,
}

/// Forward and backward pass of one batch: `p` holds the parameters in [`crate::param_specs`]
/// order (flat), `z` is `[n gh gw, h0]`, `target` is `[n, output_height, output_width]`.
pub(crate) fn loss_and_gradients(
    config: &HeadConfig,
    p: &[Vec<f32>],
    z: &[f32],
    n: usize,
    target: &[f32],
    bce_weight: f64,
    dice_weight: f64,
) -> Gradients {
    let (gh, gw, h0) = (config.grid_height(), config.grid_width(), config.hidden[0]);
    let stages = config.stages();
    let mode = config.upsample;
    let np = p.len();
    // forward, keeping the activations
    let mut a0 = z.to_vec();
    for row in a0.chunks_exact_mut(h0) {
        for (v, b) in row.iter_mut().zip(&p[1]) {
            *v = (*v + b).max(0.0);
        }
    }
    let a0 = Map {
        b: n,
        h: gh,
        w: gw,
        c: h0,
        data: a0,
    };
    let mut rs: Vec<Map> = Vec::with_capacity(stages);
    let mut us: Vec<Map> = Vec::with_capacity(stages.saturating_sub(1));
    for i in 0..stages {
        let r = {
            let input = if i == 0 { &a0 } else { &us[i - 1] };
            infer::conv3x3_relu(input, &p[2 + 2 * i], &p[3 + 2 * i])
        };
        if i + 1 < stages {
            us.push(infer::upsample2x(&r, mode));
        }
        rs.push(r);
    }
    let last = rs.last().unwrap_or(&a0);
    let out_bias = p[np - 1].first().copied().unwrap_or(0.0);
    let lg0 = infer::logits(last, &p[np - 2], out_bias);
    let (h_last, w_last) = (lg0.h, lg0.w);
    let lg = if stages > 0 {
        infer::upsample2x(&lg0, mode)
    } else {
        lg0
    };

    // loss and its gradient on the logits
    let per = lg.h * lg.w;
    let total = (n * per) as f64;
    let mut dl = vec![0.0f32; n * per];
    let (mut bce_sum, mut dice_sum) = (0.0f64, 0.0f64);
    for ((zs, ys), ds) in lg
        .data
        .chunks_exact(per)
        .zip(target.chunks_exact(per))
        .zip(dl.chunks_exact_mut(per))
    {
        let (mut inter, mut sp, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        for (&z, &y) in zs.iter().zip(ys) {
            let (z, y) = (f64::from(z), f64::from(y));
            bce_sum += z.max(0.0) - z * y + (-z.abs()).exp().ln_1p();
            let pz = sigmoid(z);
            inter += pz * y;
            sp += pz;
            sy += y;
        }
        let s1 = sp + sy + 1.0;
        dice_sum += 1.0 - (2.0 * inter + 1.0) / s1;
        for ((d, &z), &y) in ds.iter_mut().zip(zs).zip(ys) {
            let (pz, y) = (sigmoid(f64::from(z)), f64::from(y));
            let dd = -(2.0 * y * s1 - (2.0 * inter + 1.0)) / (s1 * s1);
            *d = (bce_weight * (pz - y) / total + dice_weight / n as f64 * dd * pz * (1.0 - pz))
                as f32;
        }
    }
    let loss = bce_weight * bce_sum / total + dice_weight * dice_sum / n as f64;

    // backward
    let dl = Map {
        b: n,
        h: lg.h,
        w: lg.w,
        c: 1,
        data: dl,
    };
    let dlg0 = if stages > 0 {
        upsample2x_adjoint(&dl, mode)
    } else {
        dl
    };
    debug_assert_eq!((dlg0.h, dlg0.w), (h_last, w_last));
    let mut grads = vec![Vec::new(); np];
    // 1x1 output layer
    let wout = &p[np - 2];
    let cl = last.c;
    let frame = h_last * w_last;
    let partial: Vec<(Vec<f32>, f32)> = (0..n)
        .into_par_iter()
        .map(|f| {
            let mut dw = vec![0.0f32; cl];
            let mut db = 0.0f32;
            let g = &dlg0.data[f * frame..(f + 1) * frame];
            let r = &last.data[f * frame * cl..(f + 1) * frame * cl];
            for (&gv, px) in g.iter().zip(r.chunks_exact(cl)) {
                db += gv;
                for (d, &x) in dw.iter_mut().zip(px) {
                    *d += x * gv;
                }
            }
            (dw, db)
        })
        .collect();
    let (dwout, dbout) = sum_in_order(partial, cl);
    grads[np - 2] = dwout;
    grads[np - 1] = dbout;
    let mut dr = Map {
        b: n,
        h: h_last,
        w: w_last,
        c: cl,
        data: dlg0
            .data
            .iter()
            .flat_map(|&g| wout.iter().map(move |&w| g * w))
            .collect(),
    };
    for i in (0..stages).rev() {
        for (d, &r) in dr.data.iter_mut().zip(&rs[i].data) {
            if r <= 0.0 {
                *d = 0.0;
            }
        }
        let input = if i == 0 { &a0 } else { &us[i - 1] };
        let (dw, db) = conv3x3_weight_grad(input, &dr);
        grads[2 + 2 * i] = dw;
        grads[3 + 2 * i] = db;
        let dx = conv3x3_input_grad(&dr, &p[2 + 2 * i], input.c);
        dr = if i > 0 {
            upsample2x_adjoint(&dx, mode)
        } else {
            dx
        };
    }
    // dr is now the gradient of a0 = relu(z + b0)
    for (d, &a) in dr.data.iter_mut().zip(&a0.data) {
        if a <= 0.0 {
            *d = 0.0;
        }
    }
    let mut db0 = vec![0.0f32; h0];
    for row in dr.data.chunks_exact(h0) {
        for (s, &g) in db0.iter_mut().zip(row) {
            *s += g;
        }
    }
    grads[1] = db0;
    Gradients {
        loss,
        dz: dr.data,
        params: grads,
    }
}

fn sigmoid(z: f64) -> f64 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// Sums per-frame `(weight, bias)` partial gradients in frame order (deterministic).
fn sum_in_order(partial: Vec<(Vec<f32>, f32)>, len: usize) -> (Vec<f32>, Vec<f32>) {
    let mut w = vec![0.0f32; len];
    let mut b = 0.0f32;
    for (pw, pb) in partial {
        for (s, v) in w.iter_mut().zip(pw) {
            *s += v;
        }
        b += pb;
    }
    (w, vec![b])
}

/// Runs `f::<true>` in an AVX2 + FMA build where the CPU has both (runtime detection), else
/// `f::<false>` (portable, separate multiply and add).
macro_rules! dispatch {
    ($avx:ident, $generic:ident ( $($arg:expr),* )) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                #[allow(unsafe_code)]
                // SAFETY: the function only enables AVX2 and FMA, which the running CPU has
                // (checked just above).
                return unsafe { $avx($($arg),*) };
            }
        }
        $generic::<false>($($arg),*)
    }};
}

/// `a * b + c`, fused in the FMA build.
#[inline(always)]
fn madd<const F: bool>(a: f32, b: f32, c: f32) -> f32 {
    if F { a.mul_add(b, c) } else { a * b + c }
}

/// Gradients of the HWIO weights `[3, 3, ci, co]` and the bias of a 3x3 convolution (padding 1)
/// with input `x` and output gradient `g`: one partial sum per frame (in parallel), added in frame
/// order.
fn conv3x3_weight_grad(x: &Map, g: &Map) -> (Vec<f32>, Vec<f32>) {
    let (ci, co) = (x.c, g.c);
    let partial: Vec<(Vec<f32>, Vec<f32>)> = (0..x.b)
        .into_par_iter()
        .map(|b| weight_grad_frame(x, g, b))
        .collect();
    let mut dw = vec![0.0f32; 9 * ci * co];
    let mut db = vec![0.0f32; co];
    for (pw, pb) in partial {
        for (s, v) in dw.iter_mut().zip(pw) {
            *s += v;
        }
        for (s, v) in db.iter_mut().zip(pb) {
            *s += v;
        }
    }
    (dw, db)
}

fn weight_grad_frame(x: &Map, g: &Map, b: usize) -> (Vec<f32>, Vec<f32>) {
    dispatch!(weight_grad_frame_avx2, weight_grad_frame_generic(x, g, b))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn weight_grad_frame_avx2(x: &Map, g: &Map, b: usize) -> (Vec<f32>, Vec<f32>) {
    weight_grad_frame_generic::<true>(x, g, b)
}

/// Frame `b`'s part of [`conv3x3_weight_grad`]: `dW[d, c, :] += x[px + d - 1, c] g[px, :]`.
#[inline(always)]
fn weight_grad_frame_generic<const F: bool>(x: &Map, g: &Map, b: usize) -> (Vec<f32>, Vec<f32>) {
    let (h, w, ci, co) = (x.h, x.w, x.c, g.c);
    let mut dw = vec![0.0f32; 9 * ci * co];
    let mut db = vec![0.0f32; co];
    for i in 0..h {
        for j in 0..w {
            let o = ((b * h + i) * w + j) * co;
            let gp = &g.data[o..o + co];
            for (s, &v) in db.iter_mut().zip(gp) {
                *s += v;
            }
            for dy in 0..3 {
                let ii = i + dy;
                if ii < 1 || ii > h {
                    continue;
                }
                for dx in 0..3 {
                    let jj = j + dx;
                    if jj < 1 || jj > w {
                        continue;
                    }
                    let src = ((b * h + ii - 1) * w + jj - 1) * ci;
                    let xp = &x.data[src..src + ci];
                    let wk = &mut dw[(3 * dy + dx) * ci * co..(3 * dy + dx + 1) * ci * co];
                    for (&xv, row) in xp.iter().zip(wk.chunks_exact_mut(co)) {
                        for (d, &gv) in row.iter_mut().zip(gp) {
                            *d = madd::<F>(xv, gv, *d);
                        }
                    }
                }
            }
        }
    }
    (dw, db)
}

/// Gradient of the input (`ci` channels) of a 3x3 convolution (padding 1) with HWIO weights `wt`
/// from its output gradient `g`: `dx[q, c] = sum_{dy, dx, o} g[q - d + 1, o] W[dy, dx, c, o]`,
/// computed per input pixel as broadcast-multiply-adds over `c` with the weights transposed to
/// `[3, 3, co, ci]`.
fn conv3x3_input_grad(g: &Map, wt: &[f32], ci: usize) -> Map {
    let (h, w, co) = (g.h, g.w, g.c);
    let mut wtt = vec![0.0f32; 9 * co * ci];
    for k in 0..9 {
        for c in 0..ci {
            for o in 0..co {
                wtt[(k * co + o) * ci + c] = wt[(k * ci + c) * co + o];
            }
        }
    }
    let mut out = vec![0.0f32; g.b * h * w * ci];
    out.par_chunks_mut(w * ci)
        .enumerate()
        .for_each(|(row, dst)| input_grad_row(g, &wtt, ci, row, dst));
    Map {
        b: g.b,
        h,
        w,
        c: ci,
        data: out,
    }
}

fn input_grad_row(g: &Map, wtt: &[f32], ci: usize, row: usize, dst: &mut [f32]) {
    dispatch!(
        input_grad_row_avx2,
        input_grad_row_generic(g, wtt, ci, row, dst)
    )
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn input_grad_row_avx2(g: &Map, wtt: &[f32], ci: usize, row: usize, dst: &mut [f32]) {
    input_grad_row_generic::<true>(g, wtt, ci, row, dst);
}

/// Input row `row = (b, ii)` of [`conv3x3_input_grad`] (`wtt`: weights as `[3, 3, co, ci]`).
#[inline(always)]
fn input_grad_row_generic<const F: bool>(
    g: &Map,
    wtt: &[f32],
    ci: usize,
    row: usize,
    dst: &mut [f32],
) {
    let (h, w, co) = (g.h, g.w, g.c);
    let (b, ii) = (row / h, row % h);
    for (jj, px) in dst.chunks_exact_mut(ci).enumerate() {
        for dy in 0..3 {
            // output row i = ii - dy + 1
            let i = ii as isize - dy as isize + 1;
            if i < 0 || i >= h as isize {
                continue;
            }
            for dx in 0..3 {
                let j = jj as isize - dx as isize + 1;
                if j < 0 || j >= w as isize {
                    continue;
                }
                let o = ((b * h + i as usize) * w + j as usize) * co;
                let gp = &g.data[o..o + co];
                let wk = &wtt[(3 * dy + dx) * co * ci..(3 * dy + dx + 1) * co * ci];
                for (&gv, wr) in gp.iter().zip(wk.chunks_exact(ci)) {
                    for (d, &wv) in px.iter_mut().zip(wr) {
                        *d = madd::<F>(gv, wv, *d);
                    }
                }
            }
        }
    }
}

/// The transpose of [`infer::upsample2x`]: `[b, 2h, 2w, c]` -> `[b, h, w, c]`.
fn upsample2x_adjoint(d: &Map, mode: UpsampleMode) -> Map {
    let (h, w, c) = (d.h / 2, d.w / 2, d.c);
    // height (the forward's second pass): [b, 2h, 2w, c] -> [b, h, 2w, c]
    let rw = 2 * w * c;
    let mut tall = vec![0.0f32; d.b * h * rw];
    tall.par_chunks_mut(h * rw)
        .zip(d.data.par_chunks(2 * h * rw))
        .for_each(|(dst, src)| adjoint_1d(src, h, rw, mode, dst));
    // width: [b, h, 2w, c] -> [b, h, w, c]
    let mut out = vec![0.0f32; d.b * h * w * c];
    out.par_chunks_mut(w * c)
        .zip(tall.par_chunks(rw))
        .for_each(|(dst, src)| adjoint_1d(src, w, c, mode, dst));
    Map {
        b: d.b,
        h,
        w,
        c,
        data: out,
    }
}

/// Transpose of the 1-D 2x upsampling of `n` positions of `s` values each: `src` holds `2n`
/// positions, `dst` (zeroed) receives `n`.
fn adjoint_1d(src: &[f32], n: usize, s: usize, mode: UpsampleMode, dst: &mut [f32]) {
    let at = |k: usize| &src[k * s..(k + 1) * s];
    for (j, o) in dst.chunks_exact_mut(s).enumerate().take(n) {
        let mut add = |k: usize, wgt: f32| {
            for (v, &x) in o.iter_mut().zip(at(k)) {
                *v += wgt * x;
            }
        };
        match mode {
            UpsampleMode::Nearest => {
                add(2 * j, 1.0);
                add(2 * j + 1, 1.0);
            }
            UpsampleMode::Bilinear => {
                add(2 * j, 0.75);
                add(2 * j + 1, 0.75);
                if j + 1 < n {
                    add(2 * j + 2, 0.25);
                }
                if j >= 1 {
                    add(2 * j - 1, 0.25);
                }
                if j == 0 {
                    add(0, 0.25);
                }
                if j == n - 1 {
                    add(2 * n - 1, 0.25);
                }
            }
        }
    }
}
