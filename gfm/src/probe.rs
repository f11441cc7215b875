//! Layer-probe trainer (issue 9, paper Sec. III-C, Fig. `places_layers`): which GFM layer's tokens carry the
//! traversable ground best?
//!
//! For a labelled dataset, the tokens of every probed layer are extracted once and cached on disk; one
//! [`ground_head::GroundHead`] per layer is trained under the same budget ([`ProbeConfig::train`]) on the
//! `train` split, early-stopped on `val`, and scored by ground IoU on the held-out `test` scenes. The result
//! is written as a CSV and a PNG plot of IoU per layer with the best layer starred.
//!
//! ## Dataset format ([`Dataset`])
//! ```text
//! DIR/split.txt           one frame per line: `<split> <scene> <name>`, split in {train, val, test};
//!                         `#` starts a comment. Scenes of different splits must be disjoint.
//! DIR/images/<name>.ppm   RGB, binary Netpbm P6, 8 bit; every image has the same size (a multiple of the
//!                         model's patch size)
//! DIR/masks/<name>.pgm    ground mask, binary Netpbm P5, 8 bit, same size; nonzero = traversable ground
//! ```
//! (Netpbm because the gfm crate has no PNG decoder; `sim/examples/ground_dataset.rs` writes this format.)
//!
//! ## Token cache
//! `CACHE/meta.json` (fingerprint of the source and the dataset, frame names, per-layer grid and channels) and
//! `CACHE/layer_LLL.f32` (little-endian `f32`, frames in `split.txt` order, each `[gh * gw, C]` row-major).
//! A cache whose fingerprint matches is reused; otherwise it is rebuilt.

use std::collections::BTreeSet;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use ground_head::{GroundMask, HeadConfig, Sample, TrainConfig, UpsampleMode};
use ndarray::Array4;
use serde::{Deserialize, Serialize};

use crate::error::GfmError;
use crate::image::RgbImage;
use crate::runtime::Model;

/// Errors of the layer probe.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// Error from the model runtime.
    #[error(transparent)]
    Gfm(#[from] GfmError),
    /// Error from the ground head (shapes, training, weights I/O).
    #[error(transparent)]
    Head(#[from] ground_head::GroundHeadError),
    /// I/O error on a path.
    #[error("{path}: {source}")]
    Io {
        /// File or folder.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A malformed dataset (split file, image, mask, sizes).
    #[error("dataset: {0}")]
    Dataset(String),
    /// Tokens from a source that do not fit what was asked.
    #[error("token source: {0}")]
    Tokens(String),
}

/// Result alias of the probe.
pub type ProbeResult<T> = std::result::Result<T, ProbeError>;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ProbeError + '_ {
    move |source| ProbeError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Dataset split of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Split {
    /// Training frames.
    Train,
    /// Validation frames (early stopping).
    Val,
    /// Held-out test frames (the IoU that picks the layer).
    Test,
}

/// One labelled frame of a [`Dataset`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetEntry {
    /// Split.
    pub split: Split,
    /// Scene (world) id.
    pub scene: String,
    /// Frame name (file stem in `images/` and `masks/`).
    pub name: String,
}

/// A labelled ground dataset on disk (see the module docs for the format).
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    entries: Vec<DatasetEntry>,
}

impl Dataset {
    /// Reads `DIR/split.txt` and checks that the splits' scenes are disjoint and the files exist.
    pub fn open(root: &Path) -> ProbeResult<Self> {
        let split_path = root.join("split.txt");
        let text = std::fs::read_to_string(&split_path).map_err(io_err(&split_path))?;
        let mut entries = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let f: Vec<&str> = line.split_whitespace().collect();
            let split = match f.first().copied() {
                Some("train") => Split::Train,
                Some("val") => Split::Val,
                Some("test") => Split::Test,
                _ => {
                    return Err(ProbeError::Dataset(format!(
                        "split.txt line {}: `{line}`: want `<train|val|test> <scene> <name>`",
                        i + 1
                    )));
                }
            };
            if f.len() != 3 {
                return Err(ProbeError::Dataset(format!(
                    "split.txt line {}: `{line}`: want 3 fields",
                    i + 1
                )));
            }
            entries.push(DatasetEntry {
                split,
                scene: f[1].to_string(),
                name: f[2].to_string(),
            });
        }
        for s in [Split::Train, Split::Test] {
            if !entries.iter().any(|e| e.split == s) {
                return Err(ProbeError::Dataset(format!(
                    "split.txt has no {s:?} frames"
                )));
            }
        }
        let scenes = |s: Split| {
            entries
                .iter()
                .filter(|e| e.split == s)
                .map(|e| e.scene.clone())
                .collect::<BTreeSet<_>>()
        };
        let (tr, va, te) = (
            scenes(Split::Train),
            scenes(Split::Val),
            scenes(Split::Test),
        );
        if let Some(s) = tr
            .intersection(&te)
            .next()
            .or_else(|| va.intersection(&te).next())
        {
            return Err(ProbeError::Dataset(format!(
                "scene `{s}` is in the test split and in train/val"
            )));
        }
        let ds = Self {
            root: root.to_path_buf(),
            entries,
        };
        for e in &ds.entries {
            for p in [ds.image_path(e), ds.mask_path(e)] {
                if !p.is_file() {
                    return Err(ProbeError::Dataset(format!("missing file {}", p.display())));
                }
            }
        }
        Ok(ds)
    }

    /// Frames in `split.txt` order.
    pub fn entries(&self) -> &[DatasetEntry] {
        &self.entries
    }

    /// Folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `DIR/images/<name>.ppm`.
    pub fn image_path(&self, e: &DatasetEntry) -> PathBuf {
        self.root.join("images").join(format!("{}.ppm", e.name))
    }

    /// `DIR/masks/<name>.pgm`.
    pub fn mask_path(&self, e: &DatasetEntry) -> PathBuf {
        self.root.join("masks").join(format!("{}.pgm", e.name))
    }

    /// The RGB image of a frame.
    pub fn image(&self, e: &DatasetEntry) -> ProbeResult<RgbImage> {
        let (w, h, data) = read_netpbm(&self.image_path(e), 3)?;
        Ok(RgbImage::new(w, h, data)?)
    }

    /// The ground mask of a frame.
    pub fn mask(&self, e: &DatasetEntry) -> ProbeResult<GroundMask> {
        let (w, h, data) = read_netpbm(&self.mask_path(e), 1)?;
        Ok(GroundMask::new(
            h,
            w,
            data.into_iter().map(|v| v != 0).collect(),
        )?)
    }
}

/// Reads a binary Netpbm file: P6 (`channels = 3`) or P5 (`channels = 1`), maxval 255.
pub fn read_netpbm(path: &Path, channels: usize) -> ProbeResult<(usize, usize, Vec<u8>)> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io_err(path))?;
    let bad = |m: &str| ProbeError::Dataset(format!("{}: {m}", path.display()));
    let magic = if channels == 3 { b"P6" } else { b"P5" };
    if bytes.len() < 2 || &bytes[..2] != magic {
        return Err(bad(&format!(
            "not a binary {} file",
            String::from_utf8_lossy(magic)
        )));
    }
    let mut pos = 2;
    let mut fields = [0usize; 3];
    for field in &mut fields {
        loop {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
            } else {
                break;
            }
        }
        let start = pos;
        while pos < bytes.len() && bytes[pos].is_ascii_digit() {
            pos += 1;
        }
        *field = std::str::from_utf8(&bytes[start..pos])
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("bad header"))?;
    }
    pos += 1; // single whitespace after maxval
    let [w, h, maxval] = fields;
    if maxval != 255 || w == 0 || h == 0 {
        return Err(bad(&format!(
            "want 8-bit, non-empty; got {w}x{h} maxval {maxval}"
        )));
    }
    let n = w * h * channels;
    if bytes.len() < pos + n {
        return Err(bad(&format!(
            "truncated: {} data bytes, need {n}",
            bytes.len().saturating_sub(pos)
        )));
    }
    Ok((w, h, bytes[pos..pos + n].to_vec()))
}

/// Writes a binary Netpbm file (P6 for 3 channels, P5 for 1).
pub fn write_netpbm(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    data: &[u8],
) -> ProbeResult<()> {
    let magic = if channels == 3 { "P6" } else { "P5" };
    let mut bytes = format!("{magic}\n{width} {height}\n255\n").into_bytes();
    bytes.extend_from_slice(data);
    ground_head::write_atomic(path, &bytes)?;
    Ok(())
}

/// Patch tokens of one layer for one image.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchTokens {
    /// Layer index.
    pub layer: usize,
    /// Patch grid (rows, cols).
    pub grid: (usize, usize),
    /// Channels `C`.
    pub channels: usize,
    /// `rows * cols * C` values, row-major over the grid, special tokens dropped.
    pub data: Vec<f32>,
}

/// Anything that gives the tokens of each layer for an image: a GFM through ONNX Runtime
/// ([`OnnxTokenSource`]), or a stand-in in tests.
pub trait TokenSource {
    /// Number of layers with token taps.
    fn layer_count(&self) -> usize;
    /// Patch size in pixels.
    fn patch_size(&self) -> usize;
    /// A string that changes whenever the tokens would (model file, weights): keys the cache.
    fn fingerprint(&self) -> String;
    /// The patch tokens of `layers` for `image`, in the order of `layers`.
    fn tokens(&self, image: &RgbImage, layers: &[usize]) -> ProbeResult<Vec<PatchTokens>>;
}

/// A model run through gfm's ONNX runtime ([`crate::geometric::run_with_tokens`]); inputs are scaled to
/// `[0, 1]` and normalised with the manifest's `mean`/`std` of the image input.
#[derive(Debug, Clone)]
pub struct OnnxTokenSource {
    model: Arc<Model>,
    fingerprint: String,
    mean: [f32; 3],
    std: [f32; 3],
}

impl OnnxTokenSource {
    /// Wraps a loaded model; `fingerprint` should name the model file (e.g. its path and size).
    pub fn new(model: Arc<Model>, fingerprint: String) -> ProbeResult<Self> {
        let m = model.manifest();
        if m.layer_output_name(0).is_none() || m.layer_count == 0 {
            return Err(ProbeError::Tokens(
                "model manifest has no per-layer token outputs (`layer_outputs`)".into(),
            ));
        }
        let input = m.image_input();
        let pick = |v: Option<&Vec<f32>>, d: f32| -> [f32; 3] {
            match v {
                Some(v) if v.len() == 3 => [v[0], v[1], v[2]],
                _ => [d; 3],
            }
        };
        let mean = pick(input.and_then(|i| i.mean.as_ref()), 0.0);
        let std = pick(input.and_then(|i| i.std.as_ref()), 1.0);
        Ok(Self {
            model,
            fingerprint,
            mean,
            std,
        })
    }
}

impl TokenSource for OnnxTokenSource {
    fn layer_count(&self) -> usize {
        self.model.manifest().layer_count
    }

    fn patch_size(&self) -> usize {
        self.model.manifest().patch_size.unwrap_or(14)
    }

    fn fingerprint(&self) -> String {
        self.fingerprint.clone()
    }

    fn tokens(&self, image: &RgbImage, layers: &[usize]) -> ProbeResult<Vec<PatchTokens>> {
        let (w, h) = (image.width, image.height);
        let mut arr = Array4::<f32>::zeros((1, 3, h, w));
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let v = f32::from(image.data[(y * w + x) * 3 + c]) / 255.0;
                    arr[[0, c, y, x]] = (v - self.mean[c]) / self.std[c];
                }
            }
        }
        let (taps, _) = crate::geometric::run_with_tokens(&self.model, &arr, layers, &[])?;
        taps.into_iter()
            .map(|t| {
                let (_, p, c) = t.tokens.dim();
                if p != t.grid.0 * t.grid.1 {
                    return Err(ProbeError::Tokens(format!(
                        "layer {}: {p} patch tokens for grid {:?}",
                        t.layer, t.grid
                    )));
                }
                Ok(PatchTokens {
                    layer: t.layer,
                    grid: t.grid,
                    channels: c,
                    data: t.tokens.iter().copied().collect(),
                })
            })
            .collect()
    }
}

/// Settings of a probe run.
#[derive(Debug, Clone)]
pub struct ProbeConfig {
    /// Layers to probe (`None`: all).
    pub layers: Option<Vec<usize>>,
    /// Widths of each head (see [`HeadConfig::hidden`]).
    pub hidden: Vec<usize>,
    /// Upsampling of the heads.
    pub upsample: UpsampleMode,
    /// Training budget, identical for every layer (seed included).
    pub train: TrainConfig,
    /// Token cache folder.
    pub cache_dir: PathBuf,
    /// Where each layer's best head is saved (`head_layer_LLL.safetensors`), if set.
    pub heads_dir: Option<PathBuf>,
}

impl ProbeConfig {
    /// Defaults: all layers, the default head widths, [`TrainConfig::default`] without a progress bar.
    pub fn new(cache_dir: PathBuf) -> Self {
        Self {
            layers: None,
            hidden: HeadConfig::default().hidden,
            upsample: UpsampleMode::Bilinear,
            train: TrainConfig {
                progress: false,
                ..TrainConfig::default()
            },
            cache_dir,
            heads_dir: None,
        }
    }
}

/// Result of one layer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayerResult {
    /// Layer index.
    pub layer: usize,
    /// Token channels.
    pub channels: usize,
    /// Ground IoU on the test split (held-out scenes).
    pub test_iou: f64,
    /// Best validation IoU (NaN without a validation split).
    pub val_iou: f64,
    /// Epochs run.
    pub epochs: usize,
    /// Training seconds.
    pub train_seconds: f64,
}

/// Result of a probe run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeReport {
    /// One entry per probed layer, in layer order.
    pub layers: Vec<LayerResult>,
    /// Layer with the highest test IoU.
    pub best_layer: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CacheMeta {
    fingerprint: String,
    frames: Vec<String>,
    layers: Vec<(usize, usize, usize, usize)>, // (layer, rows, cols, channels)
}

fn dataset_fingerprint(
    source: &dyn TokenSource,
    ds: &Dataset,
    layers: &[usize],
) -> ProbeResult<String> {
    let mut s = format!("{}|{:?}|", source.fingerprint(), layers);
    for e in ds.entries() {
        let len = std::fs::metadata(ds.image_path(e))
            .map(|m| m.len())
            .unwrap_or(0);
        s.push_str(&format!("{}:{len};", e.name));
    }
    Ok(s)
}

/// Extracts the tokens of `layers` for every frame (one model run per frame) into the cache, unless a
/// cache with the same fingerprint exists. Returns per layer `(rows, cols, channels)`.
pub fn build_cache(
    source: &dyn TokenSource,
    ds: &Dataset,
    layers: &[usize],
    cache_dir: &Path,
) -> ProbeResult<Vec<(usize, usize, usize)>> {
    let fingerprint = dataset_fingerprint(source, ds, layers)?;
    let meta_path = cache_dir.join("meta.json");
    if let Ok(text) = std::fs::read_to_string(&meta_path)
        && let Ok(meta) = serde_json::from_str::<CacheMeta>(&text)
        && meta.fingerprint == fingerprint
        && meta
            .layers
            .iter()
            .all(|&(l, ..)| cache_dir.join(format!("layer_{l:03}.f32")).is_file())
    {
        return Ok(meta
            .layers
            .iter()
            .map(|&(_, r, c, ch)| (r, c, ch))
            .collect());
    }
    std::fs::create_dir_all(cache_dir).map_err(io_err(cache_dir))?;
    let mut writers = Vec::new();
    for &l in layers {
        let p = cache_dir.join(format!("layer_{l:03}.f32"));
        writers.push(BufWriter::new(
            std::fs::File::create(&p).map_err(io_err(&p))?,
        ));
    }
    let mut dims: Vec<Option<(usize, usize, usize)>> = vec![None; layers.len()];
    for e in ds.entries() {
        let image = ds.image(e)?;
        let taps = source.tokens(&image, layers)?;
        if taps.len() != layers.len() {
            return Err(ProbeError::Tokens(format!(
                "asked {} layers, got {}",
                layers.len(),
                taps.len()
            )));
        }
        for (k, t) in taps.iter().enumerate() {
            let d = (t.grid.0, t.grid.1, t.channels);
            if t.data.len() != d.0 * d.1 * d.2 || dims[k].is_some_and(|old| old != d) {
                return Err(ProbeError::Tokens(format!(
                    "layer {}: inconsistent token shape {d:?} for frame {}",
                    t.layer, e.name
                )));
            }
            dims[k] = Some(d);
            let bytes: Vec<u8> = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            writers[k].write_all(&bytes).map_err(io_err(cache_dir))?;
        }
    }
    for w in &mut writers {
        w.flush().map_err(io_err(cache_dir))?;
    }
    let dims: Vec<(usize, usize, usize)> =
        dims.into_iter().map(|d| d.unwrap_or((0, 0, 0))).collect();
    let meta = CacheMeta {
        fingerprint,
        frames: ds.entries().iter().map(|e| e.name.clone()).collect(),
        layers: layers
            .iter()
            .zip(&dims)
            .map(|(&l, &(r, c, ch))| (l, r, c, ch))
            .collect(),
    };
    let json = serde_json::to_vec_pretty(&meta).map_err(|e| ProbeError::Tokens(e.to_string()))?;
    ground_head::write_atomic(&meta_path, &json)?;
    Ok(dims)
}

/// Reads one layer's cached tokens: one `Vec<f32>` per frame, in dataset order.
pub fn read_cached_layer(
    cache_dir: &Path,
    layer: usize,
    frames: usize,
    frame_len: usize,
) -> ProbeResult<Vec<Vec<f32>>> {
    let p = cache_dir.join(format!("layer_{layer:03}.f32"));
    let bytes = std::fs::read(&p).map_err(io_err(&p))?;
    if bytes.len() != frames * frame_len * 4 {
        return Err(ProbeError::Tokens(format!(
            "{}: {} bytes, expected {}",
            p.display(),
            bytes.len(),
            frames * frame_len * 4
        )));
    }
    Ok(bytes
        .chunks_exact(frame_len * 4)
        .map(|f| {
            f.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        })
        .collect())
}

/// Runs the probe: caches tokens, trains and scores one head per layer under the same budget.
pub fn run_probe(
    source: &dyn TokenSource,
    ds: &Dataset,
    config: &ProbeConfig,
) -> ProbeResult<ProbeReport> {
    let layers: Vec<usize> = match &config.layers {
        Some(l) => l.clone(),
        None => (0..source.layer_count()).collect(),
    };
    if layers.is_empty() {
        return Err(ProbeError::Tokens("no layers to probe".into()));
    }
    if let Some(&l) = layers.iter().find(|&&l| l >= source.layer_count()) {
        return Err(ProbeError::Tokens(format!(
            "layer {l} requested, source has {}",
            source.layer_count()
        )));
    }
    let dims = build_cache(source, ds, &layers, &config.cache_dir)?;
    let masks: Vec<GroundMask> = ds
        .entries()
        .iter()
        .map(|e| ds.mask(e))
        .collect::<ProbeResult<_>>()?;
    let (mh, mw) = (masks[0].height, masks[0].width);
    if masks.iter().any(|m| m.height != mh || m.width != mw) {
        return Err(ProbeError::Dataset("masks differ in size".into()));
    }
    let patch = source.patch_size();
    let mut results = Vec::new();
    for (&layer, &(rows, cols, channels)) in layers.iter().zip(&dims) {
        if rows * patch != mh || cols * patch != mw {
            return Err(ProbeError::Dataset(format!(
                "layer {layer}: grid {rows}x{cols} at patch {patch} does not cover masks {mh}x{mw}"
            )));
        }
        let head_config = HeadConfig {
            in_channels: channels,
            hidden: config.hidden.clone(),
            upsample: config.upsample,
            patch_size: patch,
            image_height: mh,
            image_width: mw,
            special_tokens: 0,
        };
        let tokens = read_cached_layer(
            &config.cache_dir,
            layer,
            ds.entries().len(),
            rows * cols * channels,
        )?;
        let mut sets: [Vec<Sample>; 3] = Default::default();
        for ((e, t), m) in ds.entries().iter().zip(tokens).zip(&masks) {
            let k = match e.split {
                Split::Train => 0,
                Split::Val => 1,
                Split::Test => 2,
            };
            sets[k].push(Sample {
                tokens: t,
                mask: m.clone(),
            });
        }
        let out = ground_head::train(&head_config, &sets[0], &sets[1], &config.train)?;
        let test_iou = ground_head::evaluate(&out.head, &sets[2], config.train.batch_size)?.iou();
        if let Some(dir) = &config.heads_dir {
            std::fs::create_dir_all(dir).map_err(io_err(dir))?;
            out.head
                .save(&dir.join(format!("head_layer_{layer:03}.safetensors")))?;
        }
        results.push(LayerResult {
            layer,
            channels,
            test_iou,
            val_iou: out.best_val_iou,
            epochs: out.history.len(),
            train_seconds: out.seconds,
        });
    }
    let best_layer = results
        .iter()
        .max_by(|a, b| a.test_iou.total_cmp(&b.test_iou))
        .map_or(0, |r| r.layer);
    Ok(ProbeReport {
        layers: results,
        best_layer,
    })
}

/// Writes `layer,channels,test_iou,val_iou,epochs,train_seconds,best` rows.
pub fn write_csv(path: &Path, report: &ProbeReport) -> ProbeResult<()> {
    let mut s = String::from("layer,channels,test_iou,val_iou,epochs,train_seconds,best\n");
    for r in &report.layers {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{},{:.2},{}\n",
            r.layer,
            r.channels,
            r.test_iou,
            r.val_iou,
            r.epochs,
            r.train_seconds,
            u8::from(r.layer == report.best_layer)
        ));
    }
    ground_head::write_atomic(path, s.as_bytes())?;
    Ok(())
}

/// An RGB canvas for the plot.
struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.set(x, y, c);
            }
        }
    }
    /// Filled 5-pointed star centred at (cx, cy) (point-in-polygon test on its 10 vertices).
    fn star(&mut self, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
        let verts: Vec<(f64, f64)> = (0..10)
            .map(|k| {
                let a = -std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 5.0;
                let rr = if k % 2 == 0 { r } else { 0.4 * r };
                (cx + rr * a.cos(), cy + rr * a.sin())
            })
            .collect();
        for y in (cy - r).floor() as i64..=(cy + r).ceil() as i64 {
            for x in (cx - r).floor() as i64..=(cx + r).ceil() as i64 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let mut inside = false;
                for i in 0..10 {
                    let (x1, y1) = verts[i];
                    let (x2, y2) = verts[(i + 1) % 10];
                    if (y1 > py) != (y2 > py) && px < x1 + (py - y1) * (x2 - x1) / (y2 - y1) {
                        inside = !inside;
                    }
                }
                if inside {
                    self.set(x, y, c);
                }
            }
        }
    }
}

/// Renders the IoU-per-layer plot (bars on a 0..1 axis with grid lines every 0.1; the best layer's bar is
/// orange with a star above it) into an RGB buffer: returns `(width, height, rgb)`.
pub fn render_plot(report: &ProbeReport) -> (usize, usize, Vec<u8>) {
    let n = report.layers.len().max(1);
    let bar = 16usize;
    let gap = 6usize;
    let (left, right, top, bottom) = (40usize, 20usize, 40usize, 30usize);
    let plot_h = 300usize;
    let w = left + right + n * (bar + gap);
    let h = top + plot_h + bottom;
    let mut c = Canvas::new(w, h);
    let y_of = |v: f64| (top as f64 + (1.0 - v.clamp(0.0, 1.0)) * plot_h as f64).round() as i64;
    for k in 0..=10 {
        let y = y_of(k as f64 / 10.0);
        let shade = if k % 5 == 0 {
            [150, 150, 150]
        } else {
            [220, 220, 220]
        };
        c.rect(left as i64 - 4, y, (w - right) as i64, y, shade);
    }
    c.rect(
        left as i64 - 1,
        top as i64,
        left as i64 - 1,
        (top + plot_h) as i64,
        [0, 0, 0],
    );
    c.rect(
        left as i64 - 1,
        (top + plot_h) as i64,
        (w - right) as i64,
        (top + plot_h) as i64,
        [0, 0, 0],
    );
    for (i, r) in report.layers.iter().enumerate() {
        let x0 = (left + gap / 2 + i * (bar + gap)) as i64;
        let best = r.layer == report.best_layer;
        let color = if best { [230, 120, 20] } else { [60, 110, 190] };
        let v = if r.test_iou.is_finite() {
            r.test_iou
        } else {
            0.0
        };
        c.rect(
            x0,
            y_of(v),
            x0 + bar as i64 - 1,
            (top + plot_h) as i64 - 1,
            color,
        );
        // layer tick: one dot per 5 layers below the axis, a long tick every 5th layer
        let tick = if r.layer % 5 == 0 { 8 } else { 3 };
        c.rect(
            x0 + bar as i64 / 2,
            (top + plot_h) as i64 + 2,
            x0 + bar as i64 / 2,
            (top + plot_h + tick) as i64,
            [0, 0, 0],
        );
        if best {
            c.star(
                x0 as f64 + bar as f64 / 2.0,
                y_of(v) as f64 - 14.0,
                11.0,
                [200, 30, 30],
            );
        }
    }
    (w, h, c.px)
}

/// Writes the plot of [`render_plot`] as a PNG (8-bit RGB, zlib "stored" blocks: no compressor needed).
pub fn write_plot_png(path: &Path, report: &ProbeReport) -> ProbeResult<()> {
    let (w, h, rgb) = render_plot(report);
    ground_head::write_atomic(path, &encode_png_rgb(w, h, &rgb))?;
    Ok(())
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Encodes an 8-bit RGB PNG (filter 0 on every row, deflate stored blocks, Adler-32, CRC-32 per chunk).
pub fn encode_png_rgb(w: usize, h: usize, rgb: &[u8]) -> Vec<u8> {
    let mut raw = Vec::with_capacity(h * (w * 3 + 1));
    for y in 0..h {
        raw.push(0);
        raw.extend_from_slice(&rgb[y * w * 3..(y + 1) * w * 3]);
    }
    let mut z = vec![0x78, 0x01];
    let chunks: Vec<&[u8]> = raw.chunks(65_535).collect();
    for (i, block) in chunks.iter().enumerate() {
        z.push(u8::from(i + 1 == chunks.len()));
        let len = block.len() as u16;
        z.extend_from_slice(&len.to_le_bytes());
        z.extend_from_slice(&(!len).to_le_bytes());
        z.extend_from_slice(block);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &v in &raw {
        a = (a + u32::from(v)) % 65_521;
        b = (b + a) % 65_521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    let mut out = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let mut chunk = |kind: &[u8; 4], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &z);
    chunk(b"IEND", &[]);
    out
}
