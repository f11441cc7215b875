//! Training (BCE + Dice, AdamW, flip augmentation, early stopping on validation IoU) and evaluation.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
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

/// Copies the tokens of one frame into `out`, mirrored left-right on the patch grid if `flip`.
fn push_tokens(config: &HeadConfig, tokens: &[f32], flip: bool, out: &mut Vec<f32>) {
    if !flip {
        out.extend_from_slice(tokens);
        return;
    }
    let c = config.in_channels;
    let (gh, gw) = (config.grid_height(), config.grid_width());
    let sp = config.special_tokens * c;
    out.extend_from_slice(&tokens[..sp]);
    for y in 0..gh {
        for x in (0..gw).rev() {
            let o = sp + (y * gw + x) * c;
            out.extend_from_slice(&tokens[o..o + c]);
        }
    }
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
    let mut opt = AdamW::new(
        head.vars().to_vec(),
        ParamsAdamW {
            lr: tc.learning_rate,
            weight_decay: tc.weight_decay,
            ..Default::default()
        },
    )?;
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
            let mut tok = Vec::with_capacity(batch.len() * config.frame_len());
            let mut tgt = Vec::with_capacity(batch.len() * oh * ow);
            for &i in batch {
                let flip = rng.random_bool(tc.flip_probability.clamp(0.0, 1.0));
                push_tokens(config, &train_set[i].tokens, flip, &mut tok);
                push_target(&targets[i], oh, ow, flip, &mut tgt);
            }
            let n = batch.len();
            let tok = Tensor::from_vec(
                tok,
                (n, config.tokens_per_frame(), config.in_channels),
                &Device::Cpu,
            )?;
            let tgt = Tensor::from_vec(tgt, (n, 1, oh, ow), &Device::Cpu)?;
            let logits = head.forward(&tok)?;
            let l = loss(&logits, &tgt, tc.bce_weight, tc.dice_weight)?;
            opt.backward_step(&l)?;
            loss_sum += f64::from(l.to_scalar::<f32>()?) * n as f64;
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
