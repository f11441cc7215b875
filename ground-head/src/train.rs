//! Training (BCE + Dice, AdamW, flip augmentation, early stopping on validation IoU) and evaluation.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::HeadConfig;
use crate::error::{GroundHeadError, Result};
use crate::model::GroundHead;

/// A binary ground mask at image resolution (row-major, `true` = traversable ground).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroundMask {
    /// Height in pixels.
    pub height: usize,
    /// Width in pixels.
    pub width: usize,
    /// `height * width` labels.
    pub data: Vec<bool>,
}

impl GroundMask {
    /// A mask from row-major labels; errors if `data.len() != height * width`.
    pub fn new(height: usize, width: usize, data: Vec<bool>) -> Result<Self> {
        if data.len() != height * width {
            return Err(GroundHeadError::MaskShape {
                expected_h: height,
                expected_w: width,
                got_h: height,
                got_w: width,
                len: data.len(),
            });
        }
        Ok(Self {
            height,
            width,
            data,
        })
    }

    /// Area-averaged ground fraction on an `oh x ow` grid: cell `(i, j)` averages the pixels
    /// `[floor(i H / oh), ceil((i+1) H / oh)) x [floor(j W / ow), ceil((j+1) W / ow))` (soft training targets).
    pub fn downsample(&self, oh: usize, ow: usize) -> Vec<f32> {
        let (h, w) = (self.height, self.width);
        let mut out = Vec::with_capacity(oh * ow);
        for i in 0..oh {
            let y0 = i * h / oh;
            let y1 = ((i + 1) * h).div_ceil(oh).min(h).max(y0 + 1);
            for j in 0..ow {
                let x0 = j * w / ow;
                let x1 = ((j + 1) * w).div_ceil(ow).min(w).max(x0 + 1);
                let mut s = 0usize;
                for y in y0..y1 {
                    s += self.data[y * w + x0..y * w + x1]
                        .iter()
                        .filter(|&&v| v)
                        .count();
                }
                out.push(s as f32 / ((y1 - y0) * (x1 - x0)) as f32);
            }
        }
        out
    }
}

/// One labelled frame: the tokens of one layer (`[tokens_per_frame, in_channels]` row-major, special tokens
/// included if the config has them) and its ground mask at image resolution.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Flat tokens, `tokens_per_frame * in_channels` values.
    pub tokens: Vec<f32>,
    /// Ground mask, `image_height x image_width`.
    pub mask: GroundMask,
}

/// Hyper-parameters of [`train`]. Defaults follow the usual recipe for small segmentation heads.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    /// Maximum number of epochs.
    pub epochs: usize,
    /// Frames per optimiser step.
    pub batch_size: usize,
    /// AdamW learning rate.
    pub learning_rate: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// Weight `w_bce` of the binary cross-entropy term.
    pub bce_weight: f64,
    /// Weight `w_dice` of the soft-Dice term.
    pub dice_weight: f64,
    /// Probability of a horizontal flip (tokens and mask together) per sample and epoch.
    pub flip_probability: f64,
    /// Stop after this many epochs without a validation-IoU gain of more than `min_delta`.
    pub patience: usize,
    /// Minimum validation-IoU gain that counts as an improvement.
    pub min_delta: f64,
    /// Seed of initialisation, shuffling and augmentation: same seed, same weights.
    pub seed: u64,
    /// Show a progress bar (only drawn when stderr is a terminal).
    pub progress: bool,
    /// Where the best weights so far are written (atomically) after each improvement.
    pub checkpoint: Option<PathBuf>,
    /// Optional wall-clock budget in seconds; training stops after the epoch that exceeds it.
    pub time_budget_s: Option<f64>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 30,
            batch_size: 8,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            bce_weight: 1.0,
            dice_weight: 1.0,
            flip_probability: 0.5,
            patience: 5,
            min_delta: 1e-4,
            seed: 0,
            progress: true,
            checkpoint: None,
            time_budget_s: None,
        }
    }
}

/// Statistics of one epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochStats {
    /// Epoch index (0-based).
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Validation IoU (NaN if there is no validation set).
    pub val_iou: f64,
}

/// Result of [`train`]: the best head (by validation IoU) and the history.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// Weights of the best epoch (the last epoch without a validation set).
    pub head: GroundHead,
    /// Validation IoU of `head` (NaN without a validation set).
    pub best_val_iou: f64,
    /// Epoch of `head`.
    pub best_epoch: usize,
    /// One entry per epoch run.
    pub history: Vec<EpochStats>,
    /// Whether early stopping ended training.
    pub stopped_early: bool,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Intersection and union counts of binary masks, accumulated over frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IouCounts {
    /// Pixels predicted ground and labelled ground.
    pub intersection: u64,
    /// Pixels predicted ground or labelled ground.
    pub union: u64,
}

impl IouCounts {
    /// Adds one frame.
    pub fn add(&mut self, predicted: &[bool], truth: &[bool]) {
        for (&p, &t) in predicted.iter().zip(truth) {
            self.intersection += u64::from(p && t);
            self.union += u64::from(p || t);
        }
    }

    /// `|P ∩ G| / |P ∪ G|`, 1 when both are empty.
    pub fn iou(&self) -> f64 {
        if self.union == 0 {
            1.0
        } else {
            self.intersection as f64 / self.union as f64
        }
    }
}

fn check_sample(config: &HeadConfig, s: &Sample) -> Result<()> {
    if s.tokens.len() != config.frame_len() {
        return Err(GroundHeadError::TokenShape {
            expected: format!(
                "{} values ({} x {})",
                config.frame_len(),
                config.tokens_per_frame(),
                config.in_channels
            ),
            got: format!("{} values", s.tokens.len()),
        });
    }
    if s.mask.height != config.image_height
        || s.mask.width != config.image_width
        || s.mask.data.len() != s.mask.height * s.mask.width
    {
        return Err(GroundHeadError::MaskShape {
            expected_h: config.image_height,
            expected_w: config.image_width,
            got_h: s.mask.height,
            got_w: s.mask.width,
            len: s.mask.data.len(),
        });
    }
    Ok(())
}

/// Appends the `gh x gw x ch` patch-grid rows of `z` to `out`, mirrored left-right if `flip` (an
/// involution: the same call undoes it).
fn push_grid(z: &[f32], gh: usize, gw: usize, ch: usize, flip: bool, out: &mut Vec<f32>) {
    if !flip {
        out.extend_from_slice(z);
        return;
    }
    for y in 0..gh {
        for x in (0..gw).rev() {
            let o = (y * gw + x) * ch;
            out.extend_from_slice(&z[o..o + ch]);
        }
    }
}

/// AdamW (decoupled weight decay; candle-nn's update rule and default betas / epsilon) on the
/// head's parameters, as flat vectors.
struct AdamW {
    lr: f64,
    weight_decay: f64,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: i32,
}

impl AdamW {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    fn new(head: &GroundHead, lr: f64, weight_decay: f64) -> Self {
        let zeros: Vec<Vec<f32>> = head
            .vars()
            .iter()
            .map(|v| vec![0.0; v.elem_count()])
            .collect();
        Self {
            lr,
            weight_decay,
            m: zeros.clone(),
            v: zeros,
            t: 0,
        }
    }

    /// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
    /// `theta = theta (1 - lr wd) - lr m_hat / (sqrt(v_hat) + eps)` (bias-corrected moments).
    fn step(&mut self, head: &GroundHead, params: Vec<Vec<f32>>, grads: &[Vec<f32>]) -> Result<()> {
        self.t += 1;
        let (b1, b2) = (Self::BETA1 as f32, Self::BETA2 as f32);
        let scale_m = (1.0 / (1.0 - Self::BETA1.powi(self.t))) as f32;
        let scale_v = (1.0 / (1.0 - Self::BETA2.powi(self.t))) as f32;
        let decay = (1.0 - self.lr * self.weight_decay) as f32;
        let (lr, eps) = (self.lr as f32, Self::EPS as f32);
        for (k, (var, mut theta)) in head.vars().iter().zip(params).enumerate() {
            let (m, v, g) = (&mut self.m[k], &mut self.v[k], &grads[k]);
            for (((th, m), v), &g) in theta.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                *m = *m * b1 + g * (1.0 - b1);
                *v = *v * b2 + g * g * (1.0 - b2);
                let (mh, vh) = (*m * scale_m, *v * scale_v);
                *th = *th * decay - mh / (vh.sqrt() + eps) * lr;
            }
            var.set(&Tensor::from_vec(theta, var.shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }
}

/// One AdamW step on a batch of `(sample, flip)` frames; returns the batch loss.
///
/// The projection `z = T W_p` is computed here, frame by frame, from the cached tokens (no copy of
/// the batch into one tensor; candle's GEMM). Since the projection acts on each patch alone,
/// flipping a frame's patch grid commutes with it: the flip is applied to `z` (h0 channels) instead
/// of the tokens (C channels). The rest of the network, forward and backward, is
/// [`crate::grad::loss_and_gradients`]; the gradient of `W_p` is `sum_frames T_f^T dz_f` (`dz_f`
/// un-flipped), one more GEMM per frame. (candle's autodiff of `T W_p` would also form the gradient
/// of the tokens, `[B hw, C]`, which nothing uses and which costs as much again.)
fn train_step(
    head: &GroundHead,
    opt: &mut AdamW,
    samples: &[Sample],
    targets: &[Vec<f32>],
    batch: &[(usize, bool)],
    tc: &TrainConfig,
) -> Result<f64> {
    let (loss, params, grads) = batch_gradients(head, samples, targets, batch, tc)?;
    opt.step(head, params, &grads)?;
    Ok(loss)
}

/// Flat parameter (or gradient) vectors in [`crate::param_specs`] order.
type Params = Vec<Vec<f32>>;

/// The loss of a batch, the parameters (flat, [`crate::param_specs`] order) and their gradients
/// (see [`train_step`]).
fn batch_gradients(
    head: &GroundHead,
    samples: &[Sample],
    targets: &[Vec<f32>],
    batch: &[(usize, bool)],
    tc: &TrainConfig,
) -> Result<(f64, Params, Params)> {
    let config = head.config();
    let (gh, gw, c, h0) = (
        config.grid_height(),
        config.grid_width(),
        config.in_channels,
        config.hidden[0],
    );
    let (oh, ow) = (config.output_height(), config.output_width());
    let hw = gh * gw;
    let sp = config.special_tokens * c;
    let w = head.vars()[0].as_tensor().detach();
    let n = batch.len();
    let mut frames = Vec::with_capacity(n);
    let mut z = Vec::with_capacity(n * hw * h0);
    let mut tgt = Vec::with_capacity(n * oh * ow);
    for &(i, flip) in batch {
        let t = Tensor::from_slice(&samples[i].tokens[sp..sp + hw * c], (hw, c), &Device::Cpu)?;
        let zi = t.matmul(&w)?.flatten_all()?.to_vec1::<f32>()?;
        push_grid(&zi, gh, gw, h0, flip, &mut z);
        push_target(&targets[i], oh, ow, flip, &mut tgt);
        frames.push(t);
    }
    let params = head.weights()?;
    let mut g = crate::grad::loss_and_gradients(
        config,
        &params,
        &z,
        n,
        &tgt,
        tc.bce_weight,
        tc.dice_weight,
    );
    let mut dw = vec![0.0f32; c * h0];
    for (k, (t, &(_, flip))) in frames.iter().zip(batch).enumerate() {
        let mut gk = Vec::with_capacity(hw * h0);
        push_grid(
            &g.dz[k * hw * h0..(k + 1) * hw * h0],
            gh,
            gw,
            h0,
            flip,
            &mut gk,
        );
        let gk = Tensor::from_vec(gk, (hw, h0), &Device::Cpu)?;
        let d = t.t()?.matmul(&gk)?.flatten_all()?.to_vec1::<f32>()?;
        for (s, v) in dw.iter_mut().zip(d) {
            *s += v;
        }
    }
    g.params[0] = dw;
    Ok((g.loss, params, g.params))
}

fn push_target(target: &[f32], oh: usize, ow: usize, flip: bool, out: &mut Vec<f32>) {
    if !flip {
        out.extend_from_slice(target);
        return;
    }
    for y in 0..oh {
        out.extend(target[y * ow..(y + 1) * ow].iter().rev());
    }
}

/// The training loss on native-resolution logits `z` and soft targets `y` (both `[B, 1, h, w]`):
///
/// `L = w_bce * mean(max(z, 0) - z y + log(1 + exp(-|z|)))
///    + w_dice * mean_b (1 - (2 sum p y + 1) / (sum p + sum y + 1))`, `p = sigmoid(z)`.
pub fn loss(logits: &Tensor, target: &Tensor, bce_weight: f64, dice_weight: f64) -> Result<Tensor> {
    let bce = ((logits.relu()? - (logits * target)?)?
        + (logits.abs()?.neg()?.exp()? + 1.0)?.log()?)?
    .mean_all()?;
    let p = candle_nn::ops::sigmoid(logits)?;
    let b = logits.dim(0)?;
    let p = p.reshape((b, ()))?;
    let y = target.reshape((b, ()))?;
    let inter = (&p * &y)?.sum(1)?;
    let denom = (p.sum(1)? + y.sum(1)?)?;
    let dice = (1.0 - ((inter * 2.0)? + 1.0)?.div(&(denom + 1.0)?)?)?.mean_all()?;
    Ok(((bce * bce_weight)? + (dice * dice_weight)?)?)
}

/// Ground IoU of a head over labelled frames at image resolution (dataset-level: counts summed over frames).
pub fn evaluate(head: &GroundHead, samples: &[Sample], batch_size: usize) -> Result<IouCounts> {
    let config = head.config();
    let mut counts = IouCounts::default();
    let bs = batch_size.max(1);
    for chunk in samples.chunks(bs) {
        let mut buf = Vec::with_capacity(chunk.len() * config.frame_len());
        for s in chunk {
            check_sample(config, s)?;
            buf.extend_from_slice(&s.tokens);
        }
        let t = Tensor::from_vec(
            buf,
            (chunk.len(), config.tokens_per_frame(), config.in_channels),
            &Device::Cpu,
        )?;
        let masks = head.predict_masks(&t)?;
        for (m, s) in masks.iter().zip(chunk) {
            counts.add(m, &s.mask.data);
        }
    }
    Ok(counts)
}

fn progress_bar(enabled: bool, len: u64) -> indicatif::ProgressBar {
    if !enabled || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps {msg}",
    ) {
        bar.set_style(style);
    }
    bar
}

/// Trains a fresh head of architecture `config` on `train_set`, early-stopping on the IoU over `val_set`.
///
/// Each epoch shuffles the training frames (ChaCha8 seeded by `tc.seed`), flips each frame horizontally with
/// probability `tc.flip_probability` (tokens mirrored on the patch grid, targets mirrored), and takes AdamW
/// steps on [`loss`] against the area-averaged masks at the native output resolution. The best weights are
/// kept (and checkpointed); training stops after `tc.patience` epochs without improvement.
pub fn train(
    config: &HeadConfig,
    train_set: &[Sample],
    val_set: &[Sample],
    tc: &TrainConfig,
) -> Result<TrainOutcome> {
    config.validate()?;
    if train_set.is_empty() {
        return Err(GroundHeadError::EmptyDataset("no training samples".into()));
    }
    for s in train_set.iter().chain(val_set) {
        check_sample(config, s)?;
    }
    let start = Instant::now();
    let head = GroundHead::new(config.clone(), tc.seed)?;
    let mut opt = AdamW::new(&head, tc.learning_rate, tc.weight_decay);
    let mut rng = ChaCha8Rng::seed_from_u64(tc.seed ^ 0x9e37_79b9_7f4a_7c15);
    let (oh, ow) = (config.output_height(), config.output_width());
    let targets: Vec<Vec<f32>> = train_set
        .iter()
        .map(|s| s.mask.downsample(oh, ow))
        .collect();
    let bs = tc.batch_size.max(1);
    let steps_per_epoch = train_set.len().div_ceil(bs);
    let bar = progress_bar(tc.progress, (steps_per_epoch * tc.epochs) as u64);

    let mut best: Option<(GroundHead, f64, usize)> = None;
    let mut history = Vec::new();
    let mut since_best = 0usize;
    let mut stopped_early = false;
    let mut order: Vec<usize> = (0..train_set.len()).collect();
    for epoch in 0..tc.epochs {
        // Fisher-Yates shuffle.
        for i in (1..order.len()).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        let mut loss_sum = 0.0;
        for batch in order.chunks(bs) {
            let frames: Vec<(usize, bool)> = batch
                .iter()
                .map(|&i| (i, rng.random_bool(tc.flip_probability.clamp(0.0, 1.0))))
                .collect();
            let l = train_step(&head, &mut opt, train_set, &targets, &frames, tc)?;
            loss_sum += l * batch.len() as f64;
            bar.inc(1);
        }
        let train_loss = loss_sum / train_set.len() as f64;
        let val_iou = if val_set.is_empty() {
            f64::NAN
        } else {
            evaluate(&head, val_set, bs)?.iou()
        };
        history.push(EpochStats {
            epoch,
            train_loss,
            val_iou,
        });
        bar.set_message(format!(
            "epoch {epoch} loss {train_loss:.4} val IoU {val_iou:.4}"
        ));
        let improved = match &best {
            None => true,
            Some(_) if val_set.is_empty() => true,
            Some((_, b, _)) => val_iou > b + tc.min_delta,
        };
        if improved {
            let snapshot = snapshot(&head)?;
            if let Some(path) = &tc.checkpoint {
                snapshot.save(path)?;
            }
            best = Some((snapshot, val_iou, epoch));
            since_best = 0;
        } else {
            since_best += 1;
            if since_best >= tc.patience {
                stopped_early = true;
                break;
            }
        }
        if tc
            .time_budget_s
            .is_some_and(|b| start.elapsed().as_secs_f64() > b)
        {
            break;
        }
    }
    bar.finish_and_clear();
    let (head, best_val_iou, best_epoch) = match best {
        Some(b) => b,
        None => (snapshot(&head)?, f64::NAN, 0),
    };
    Ok(TrainOutcome {
        head,
        best_val_iou,
        best_epoch,
        history,
        stopped_early,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// A deep copy of the head's weights (the optimiser keeps updating the original).
fn snapshot(head: &GroundHead) -> Result<GroundHead> {
    GroundHead::from_bytes(&head.to_bytes()?)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use crate::config::UpsampleMode;

    /// The hand-written gradients of a batch (with flipped frames) equal candle's autodiff of
    /// [`GroundHead::forward`] + [`loss`] on the same (flipped) frames.
    #[test]
    fn batch_gradients_match_candle_autodiff() {
        for (hidden, mode) in [
            (vec![6, 5, 4], UpsampleMode::Bilinear),
            (vec![6, 5, 4], UpsampleMode::Nearest),
            (vec![5, 3], UpsampleMode::Bilinear),
            (vec![4], UpsampleMode::Bilinear),
        ] {
            let config = HeadConfig {
                in_channels: 12,
                image_height: 56,
                image_width: 70,
                patch_size: 14,
                special_tokens: 2,
                hidden: hidden.clone(),
                upsample: mode,
            };
            let head = GroundHead::new(config.clone(), 3).unwrap();
            let mut state = 7u64;
            let mut rnd = move || {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            };
            let samples: Vec<Sample> = (0..3)
                .map(|k| Sample {
                    tokens: (0..config.frame_len()).map(|_| 2.0 * rnd()).collect(),
                    mask: GroundMask::new(
                        56,
                        70,
                        (0..56 * 70)
                            .map(|i| (i / 70 + k * 7) % 5 < 2 || i % 70 > 50)
                            .collect(),
                    )
                    .unwrap(),
                })
                .collect();
            let (oh, ow) = (config.output_height(), config.output_width());
            let targets: Vec<Vec<f32>> =
                samples.iter().map(|s| s.mask.downsample(oh, ow)).collect();
            let batch = [(0, false), (1, true), (2, true)];
            let tc = TrainConfig::default();
            let (l, _, grads) = batch_gradients(&head, &samples, &targets, &batch, &tc).unwrap();

            // candle autodiff on the flipped tokens and targets
            let (mut tok, mut tgt) = (Vec::new(), Vec::new());
            let (gh, gw, c) = (
                config.grid_height(),
                config.grid_width(),
                config.in_channels,
            );
            for &(i, flip) in &batch {
                let t = &samples[i].tokens;
                let sp = config.special_tokens * c;
                tok.extend_from_slice(&t[..sp]);
                push_grid(&t[sp..], gh, gw, c, flip, &mut tok);
                push_target(&targets[i], oh, ow, flip, &mut tgt);
            }
            let tok =
                Tensor::from_vec(tok, (3, config.tokens_per_frame(), c), &Device::Cpu).unwrap();
            let tgt = Tensor::from_vec(tgt, (3, 1, oh, ow), &Device::Cpu).unwrap();
            let lc = loss(&head.forward(&tok).unwrap(), &tgt, 1.0, 1.0).unwrap();
            let gc = lc.backward().unwrap();
            let lc = f64::from(lc.to_scalar::<f32>().unwrap());
            assert!(
                (l - lc).abs() < 1e-5 * lc.abs().max(1.0),
                "{hidden:?}: loss {l} vs {lc}"
            );
            for (k, var) in head.vars().iter().enumerate() {
                let want: Vec<f32> = gc
                    .get(var.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
                let err = want
                    .iter()
                    .zip(&grads[k])
                    .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
                eprintln!(
                    "{hidden:?} {mode:?}: parameter {k}: max |diff| {err:.2e}, max |grad| {scale:.2e}"
                );
                assert_eq!(want.len(), grads[k].len());
                assert!(
                    err <= 1e-4 * scale,
                    "{hidden:?} {mode:?}: parameter {k}: max |diff| {err} (max |grad| {scale})"
                );
            }
        }
    }

    /// The hand-written AdamW gives candle-nn's AdamW updates.
    #[test]
    fn adamw_matches_candle_nn() {
        use candle_nn::Optimizer;
        let config = HeadConfig {
            in_channels: 12,
            image_height: 56,
            image_width: 70,
            patch_size: 14,
            special_tokens: 0,
            hidden: vec![6, 5],
            upsample: UpsampleMode::Bilinear,
        };
        let ours = GroundHead::new(config.clone(), 5).unwrap();
        let theirs = GroundHead::new(config, 5).unwrap();
        let (lr, wd) = (3e-3, 1e-2);
        let mut opt = AdamW::new(&ours, lr, wd);
        let mut reference = candle_nn::AdamW::new(
            theirs.vars().to_vec(),
            candle_nn::ParamsAdamW {
                lr,
                weight_decay: wd,
                ..Default::default()
            },
        )
        .unwrap();
        for step in 0..3 {
            // gradients g_k(i) = sin(i + step) via the loss sum_k <theta_k, g_k>
            let grads: Vec<Vec<f32>> = ours
                .vars()
                .iter()
                .map(|v| {
                    (0..v.elem_count())
                        .map(|i| ((i + 3 * step) as f32 * 0.37).sin())
                        .collect()
                })
                .collect();
            opt.step(&ours, ours.weights().unwrap(), &grads).unwrap();
            let mut l = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu).unwrap();
            for (v, g) in theirs.vars().iter().zip(&grads) {
                let g = Tensor::from_vec(g.clone(), v.shape(), &Device::Cpu).unwrap();
                l = (l + (v.as_tensor() * g).unwrap().sum_all().unwrap()).unwrap();
            }
            reference.backward_step(&l).unwrap();
        }
        for (a, b) in ours
            .weights()
            .unwrap()
            .iter()
            .zip(theirs.weights().unwrap())
        {
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-6 * (1.0 + y.abs()), "{x} vs {y}");
            }
        }
    }
}
