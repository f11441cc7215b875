//! The keyframe store: one folder per map.
//!
//! ```text
//! <map>/memory.json          version header {"format": "foundit-memory", "version": 1, "dim": D}
//! <map>/keyframes.log        append-only log: 16-byte header, then one checksummed record per keyframe
//!                            (metadata JSON + its L2-normalized embedding)
//! <map>/nodes.json           world_from_node table (rewritten atomically when the optimizer moves nodes)
//! <map>/kf/<id>/image.png    RGB8 keyframe image
//! <map>/kf/<id>/depth.f32    depth (m, NaN = invalid), raw little-endian f32 + checksum
//! <map>/kf/<id>/confidence.f32  depth confidence (optional)
//! ```
//!
//! A keyframe is committed in three durable steps: its files are written and fsynced inside
//! `kf/.tmp-<id>`, that folder is renamed to `kf/<id>` (and the parent fsynced), and finally its
//! record is appended to the log and fsynced. The log is the commit point: on [`KeyframeStore::open`]
//! a torn last record is cut off, and keyframe folders without a record (a crash between rename and
//! append) or temporary folders are removed. Every keyframe whose `insert` returned is intact.
//!
//! **Background writes.** [`KeyframeStore::set_background_writes`] moves the file writes of
//! `insert` (PNG encoding, the three steps above) to one writer thread: `insert` then validates,
//! updates the embedding matrix and metadata in RAM and queues the files, which readers of this
//! store get from RAM until they are on disk. [`KeyframeStore::flush`] waits until every queued
//! keyframe is committed (and reports a failed write); the writer commits in id order, so the log
//! on disk is always a prefix of the store in RAM, and a crash loses only queued keyframes, never
//! a committed one. `nodes.json` rewrites go through the same queue. A caller with its own commit point (foundit's `map.json`) flushes before it.
//!
//! Raw `f32` is used for depth and confidence instead of 16-bit PNG: it is exact (GFM depth is
//! floating point; NaN marks invalid pixels), and reading 1.2 MB is faster than PNG decoding.
//!
//! The embedding matrix is loaded into one contiguous row-major `N x D` buffer (about 40 MB for
//! 10,000 x 1024): the workspace denies `unsafe`, which memory-mapping would need, and the buffer
//! is scored at memory bandwidth anyway.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, mpsc};

use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use crate::error::{MemoryError, Result, io_err};
use crate::image::{FloatImage, Intrinsics, RgbImage};
use crate::io::{
    encode_float_image, encode_png_rgb, fnv1a64, open_append, read_all, read_float_image,
    read_png_rgb, sync_dir, write_atomic, write_synced,
};

/// Index of a keyframe in its store (0, 1, 2, ... in insertion order).
pub type KeyframeId = u32;
/// Id of an optimizer node (a submap or keyframe node of the pose graph).
pub type NodeId = u64;

/// Store format version written in `memory.json` and the log header.
pub const STORE_VERSION: u32 = 1;
const FORMAT_NAME: &str = "foundit-memory";
const LOG_MAGIC: &[u8; 8] = b"FITKFLOG";
const RECORD_MAGIC: u32 = 0x4B46_5245;
const HEADER_FILE: &str = "memory.json";
const LOG_FILE: &str = "keyframes.log";
const NODES_FILE: &str = "nodes.json";
const KF_DIR: &str = "kf";
/// Percentile of a keyframe's confidences used as its threshold when none is given (DESIGN.md
/// "Geometric mapping": VGGT-SLAM keeps points above the 25th percentile).
pub const DEFAULT_CONFIDENCE_PERCENTILE: f64 = 25.0;

#[derive(Debug, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    dim: usize,
}

/// JSON for an `f32` that may be infinite: finite values as numbers, `inf` / `-inf` / `nan` as
/// strings (serde_json would write `null` and fail to read it back).
mod nonfinite_f32 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f32, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f32(*v)
        } else if v.is_nan() {
            s.serialize_str("nan")
        } else if *v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Number(f32),
        Text(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Number(x) => Ok(x),
            Repr::Text(t) => match t.as_str() {
                "inf" => Ok(f32::INFINITY),
                "-inf" => Ok(f32::NEG_INFINITY),
                "nan" => Ok(f32::NAN),
                other => Err(serde::de::Error::custom(format!(
                    "expected a number, \"inf\", \"-inf\" or \"nan\", got \"{other}\""
                ))),
            },
        }
    }
}

/// What the store keeps in RAM about a keyframe (everything but pixels and embedding).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframeMeta {
    /// Keyframe id.
    pub id: KeyframeId,
    /// Optimizer node the keyframe belongs to.
    pub node: NodeId,
    /// Camera intrinsics (with pixel convention).
    pub intrinsics: Intrinsics,
    /// `node_from_camera`, row-major 4x4 (identity when each keyframe is its own node).
    pub node_from_camera: [f64; 16],
    /// Pixels with confidence `>=` this are used for back-projection (ties kept, so a constant
    /// confidence keeps every pixel). `-inf` keeps every pixel (stored as the string `"-inf"`:
    /// JSON has no infinities).
    #[serde(with = "nonfinite_f32")]
    pub confidence_threshold: f32,
    /// Whether a confidence image is stored.
    pub has_confidence: bool,
}

impl KeyframeMeta {
    /// `node_from_camera` as a matrix.
    pub fn node_from_camera(&self) -> Matrix4<f64> {
        Matrix4::from_row_slice(&self.node_from_camera)
    }
}

/// A keyframe to insert.
#[derive(Debug, Clone)]
pub struct NewKeyframe {
    /// RGB image.
    pub image: RgbImage,
    /// Depth in metres along the optical axis (NaN / <= 0 invalid), same size as the image.
    pub depth: FloatImage,
    /// Depth confidence, same size as the image (None: every valid pixel is confident).
    pub confidence: Option<FloatImage>,
    /// Intrinsics; `width x height` must match the images.
    pub intrinsics: Intrinsics,
    /// Node the keyframe belongs to.
    pub node: NodeId,
    /// `node_from_camera` (identity when the keyframe is its own node).
    pub node_from_camera: Matrix4<f64>,
    /// Confidence threshold (None: the [`DEFAULT_CONFIDENCE_PERCENTILE`] of this keyframe).
    pub confidence_threshold: Option<f32>,
    /// Image embedding (any scale; L2-normalized on insert). Length must equal the store's `dim`.
    pub embedding: Vec<f32>,
}

/// What [`KeyframeStore::open`] repaired after an interrupted write.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Bytes of a torn last log record cut off.
    pub truncated_log_bytes: u64,
    /// Keyframe folders (temporary or without a log record) removed.
    pub removed_folders: usize,
}

/// The on-disk keyframe memory with its embedding matrix in RAM.
#[derive(Debug)]
pub struct KeyframeStore {
    root: PathBuf,
    dim: usize,
    embeddings: Vec<f32>,
    quantized: crate::score::QuantizedRows,
    keyframes: Vec<KeyframeMeta>,
    nodes: HashMap<NodeId, Matrix4<f64>>,
    node_epoch: u64,
    recovery: Recovery,
    durable: bool,
    read_only: bool,
    writer: Option<Writer>,
}

/// The files of a keyframe queued for the background writer.
#[derive(Debug)]
struct PendingFiles {
    image: RgbImage,
    depth: FloatImage,
    confidence: Option<FloatImage>,
}

/// One write of the background writer, done in queue order.
enum Job {
    /// Commit a keyframe: its files and its log record.
    Keyframe {
        id: KeyframeId,
        files: Arc<PendingFiles>,
        record: Vec<u8>,
        durable: bool,
    },
    /// Rewrite `nodes.json` atomically with these bytes.
    Nodes { json: Vec<u8>, durable: bool },
}

/// What the store and its writer thread share.
#[derive(Debug, Default)]
struct WriterState {
    /// Queued keyframes not on disk yet.
    pending: HashMap<KeyframeId, Arc<PendingFiles>>,
    /// Jobs queued and not finished yet.
    outstanding: usize,
    /// The first failed write (sticky: later jobs are not done).
    error: Option<String>,
    /// Milliseconds the writer spent committing keyframes.
    busy_ms: f64,
    /// Keyframes committed by the writer.
    written: usize,
}

#[derive(Debug, Default)]
struct WriterShared {
    state: Mutex<WriterState>,
    changed: Condvar,
}

/// The background writer thread of a store.
#[derive(Debug)]
struct Writer {
    tx: Option<mpsc::Sender<Job>>,
    handle: Option<std::thread::JoinHandle<()>>,
    shared: Arc<WriterShared>,
}

impl Writer {
    fn spawn(root: PathBuf) -> Result<Self> {
        let (tx, rx) = mpsc::channel::<Job>();
        let shared = Arc::new(WriterShared::default());
        let sh = shared.clone();
        let dir = root.clone();
        let handle = std::thread::Builder::new()
            .name("keyframe-writer".into())
            .spawn(move || {
                for job in rx {
                    let failed = lock_state(&sh).error.is_some();
                    let t = std::time::Instant::now();
                    let (id, res) = match &job {
                        _ if failed => (None, Ok(())),
                        Job::Keyframe {
                            id,
                            files,
                            record,
                            durable,
                        } => (
                            Some(*id),
                            commit_keyframe(&dir, *id, files, record, *durable),
                        ),
                        Job::Nodes { json, durable } => {
                            (None, write_atomic(&dir.join(NODES_FILE), json, *durable))
                        }
                    };
                    let mut st = lock_state(&sh);
                    st.busy_ms += t.elapsed().as_secs_f64() * 1e3;
                    st.outstanding = st.outstanding.saturating_sub(1);
                    if let Job::Keyframe { id, .. } = &job {
                        st.pending.remove(id);
                    }
                    match res {
                        Ok(()) if !failed && id.is_some() => st.written += 1,
                        Ok(()) => {}
                        Err(e) => {
                            let what = match id {
                                Some(id) => format!("keyframe {id}"),
                                None => NODES_FILE.to_string(),
                            };
                            st.error.get_or_insert_with(|| format!("{what}: {e}"));
                        }
                    }
                    drop(st);
                    sh.changed.notify_all();
                }
            })
            .map_err(|e| MemoryError::Io {
                path: root.clone(),
                source: e,
            })?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            shared,
        })
    }

    /// Queues a job (`pending` files first, so readers find them); errors once a write failed.
    fn send(&self, job: Job) -> Result<()> {
        let mut st = lock_state(&self.shared);
        if let Some(message) = &st.error {
            return Err(MemoryError::Invalid {
                what: "background keyframe write",
                message: message.clone(),
            });
        }
        let id = match &job {
            Job::Keyframe { id, files, .. } => {
                st.pending.insert(*id, files.clone());
                Some(*id)
            }
            Job::Nodes { .. } => None,
        };
        st.outstanding += 1;
        drop(st);
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(job).is_ok());
        if !sent {
            let mut st = lock_state(&self.shared);
            st.outstanding = st.outstanding.saturating_sub(1);
            if let Some(id) = id {
                st.pending.remove(&id);
            }
            return Err(MemoryError::Invalid {
                what: "background keyframe write",
                message: "the writer thread has stopped".into(),
            });
        }
        Ok(())
    }

    /// Waits until nothing is queued; the sticky error, if a write failed.
    fn flush(&self) -> Result<()> {
        let mut st = lock_state(&self.shared);
        while st.outstanding > 0 {
            st = self
                .shared
                .changed
                .wait(st)
                .unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        match &st.error {
            Some(message) => Err(MemoryError::Invalid {
                what: "background keyframe write",
                message: message.clone(),
            }),
            None => Ok(()),
        }
    }
}

impl Drop for Writer {
    fn drop(&mut self) {
        // closing the channel ends the thread after the queued jobs
        self.tx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn lock_state(sh: &WriterShared) -> std::sync::MutexGuard<'_, WriterState> {
    sh.state
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Writes a keyframe's files and appends its record: the three durable steps of the module docs.
fn commit_keyframe(
    root: &Path,
    id: KeyframeId,
    files: &PendingFiles,
    record: &[u8],
    durable: bool,
) -> Result<()> {
    let kf_root = root.join(KF_DIR);
    let tmp = kf_root.join(format!(".tmp-{}", kf_dir_name(id)));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    fs::create_dir(&tmp).map_err(io_err(&tmp))?;
    let png_path = tmp.join("image.png");
    write_synced(
        &png_path,
        &encode_png_rgb(&files.image, &png_path)?,
        durable,
    )?;
    write_synced(
        &tmp.join("depth.f32"),
        &encode_float_image(&files.depth),
        durable,
    )?;
    if let Some(c) = &files.confidence {
        write_synced(&tmp.join("confidence.f32"), &encode_float_image(c), durable)?;
    }
    if durable {
        sync_dir(&tmp)?;
    }
    let fin = kf_root.join(kf_dir_name(id));
    if fin.exists() {
        // left by a crash after rename but before the log append: not committed
        fs::remove_dir_all(&fin).map_err(io_err(&fin))?;
    }
    fs::rename(&tmp, &fin).map_err(io_err(&fin))?;
    if durable {
        sync_dir(&kf_root)?;
    }
    let lpath = root.join(LOG_FILE);
    let mut log = open_append(&lpath)?;
    let before = log.metadata().map_err(io_err(&lpath))?.len();
    let res = log
        .write_all(record)
        .and_then(|_| if durable { log.sync_data() } else { Ok(()) });
    if let Err(e) = res {
        // never leave a torn record behind in a live store
        let _ = log.set_len(before);
        return Err(MemoryError::Io {
            path: lpath,
            source: e,
        });
    }
    Ok(())
}

/// L2-normalizes `v` in place; errors on non-finite values or zero norm.
pub fn normalize_embedding(v: &mut [f32], what: &'static str) -> Result<()> {
    let mut n2 = 0.0f64;
    for &x in v.iter() {
        if !x.is_finite() {
            return Err(MemoryError::NonFinite { what });
        }
        n2 += f64::from(x) * f64::from(x);
    }
    if !(n2 > 0.0) || !n2.is_finite() {
        return Err(MemoryError::NonFinite { what });
    }
    let inv = (1.0 / n2.sqrt()) as f32;
    v.iter_mut().for_each(|x| *x *= inv);
    Ok(())
}

/// `p`-th percentile (0..100, nearest rank on the sorted finite values); None if no finite value.
pub fn percentile(values: &[f32], p: f64) -> Option<f32> {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let k = (((p / 100.0) * (v.len() - 1) as f64).round() as usize).min(v.len() - 1);
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    Some(*x)
}

fn check_matrix(m: &Matrix4<f64>, what: &'static str) -> Result<()> {
    if !m.iter().all(|x| x.is_finite()) {
        return Err(MemoryError::NonFinite { what });
    }
    if m.try_inverse().is_none() {
        return Err(MemoryError::Invalid {
            what,
            message: "matrix is singular".into(),
        });
    }
    Ok(())
}

fn kf_dir_name(id: KeyframeId) -> String {
    format!("{id:08}")
}

#[derive(Serialize, Deserialize)]
struct NodeEntry {
    id: NodeId,
    /// row-major 4x4
    world_from_node: [f64; 16],
}

#[derive(Serialize, Deserialize)]
struct NodesFile {
    version: u32,
    nodes: Vec<NodeEntry>,
}

impl KeyframeStore {
    /// Creates a new map folder (the folder may exist but must not hold a memory).
    pub fn create(root: impl AsRef<Path>, dim: usize) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        if dim == 0 {
            return Err(MemoryError::Invalid {
                what: "embedding dimension",
                message: "0".into(),
            });
        }
        fs::create_dir_all(&root).map_err(io_err(&root))?;
        if root.join(HEADER_FILE).exists() {
            return Err(MemoryError::AlreadyExists(root));
        }
        fs::create_dir_all(root.join(KF_DIR)).map_err(io_err(root.join(KF_DIR)))?;
        let log = root.join(LOG_FILE);
        write_atomic(&log, &log_header(dim), true)?;
        let header = Header {
            format: FORMAT_NAME.into(),
            version: STORE_VERSION,
            dim,
        };
        let json = serde_json::to_vec_pretty(&header).map_err(|source| MemoryError::Json {
            what: HEADER_FILE.into(),
            source,
        })?;
        // The header is written last: a folder without it is not a memory yet.
        write_atomic(&root.join(HEADER_FILE), &json, true)?;
        Ok(Self {
            root,
            dim,
            embeddings: Vec::new(),
            quantized: crate::score::QuantizedRows::new(dim),
            keyframes: Vec::new(),
            nodes: HashMap::new(),
            node_epoch: 0,
            recovery: Recovery::default(),
            durable: true,
            read_only: false,
            writer: None,
        })
    }

    /// Opens an existing map folder, repairing an interrupted write (see [`Self::recovery`]).
    pub fn open(root: impl AsRef<Path>) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let dim = read_header(&root)?.dim;
        let lpath = root.join(LOG_FILE);
        let bytes = read_all(&lpath)?;
        let (keyframes, embeddings, good_len) = parse_log(&lpath, &bytes, dim)?;
        let mut recovery = Recovery::default();
        if good_len < bytes.len() {
            let f = fs::OpenOptions::new()
                .write(true)
                .open(&lpath)
                .map_err(io_err(&lpath))?;
            f.set_len(good_len as u64).map_err(io_err(&lpath))?;
            f.sync_all().map_err(io_err(&lpath))?;
            recovery.truncated_log_bytes = (bytes.len() - good_len) as u64;
        }
        // remove incomplete keyframe folders, check committed ones
        let kf = root.join(KF_DIR);
        for entry in fs::read_dir(&kf).map_err(io_err(&kf))? {
            let entry = entry.map_err(io_err(&kf))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let committed = name
                .parse::<u32>()
                .ok()
                .is_some_and(|id| (id as usize) < keyframes.len());
            if !committed {
                let p = entry.path();
                if p.is_dir() {
                    fs::remove_dir_all(&p)
                } else {
                    fs::remove_file(&p)
                }
                .map_err(io_err(&p))?;
                recovery.removed_folders += 1;
            }
        }
        if recovery.removed_folders > 0 {
            sync_dir(&kf)?;
        }
        for m in &keyframes {
            let d = kf.join(kf_dir_name(m.id));
            if !d.join("depth.f32").exists() || !d.join("image.png").exists() {
                return Err(MemoryError::Format {
                    path: d,
                    message: "committed keyframe lost its files".into(),
                });
            }
        }
        let nodes = read_nodes(&root)?;
        // remove a stale nodes.json.tmp from an interrupted rewrite
        let _ = fs::remove_file(root.join("nodes.json.tmp"));
        Ok(Self {
            root,
            dim,
            quantized: crate::score::QuantizedRows::from_matrix(&embeddings, dim),
            embeddings,
            keyframes,
            nodes,
            node_epoch: 0,
            recovery,
            durable: true,
            read_only: false,
            writer: None,
        })
    }

    /// Opens a map folder that another process may be writing, without repairing or changing
    /// anything: the log is read up to its last complete record (at most `max_keyframes` of them),
    /// unfinished keyframe folders are left alone, [`Self::insert`] and [`Self::truncate`] fail
    /// with [`MemoryError::ReadOnly`], and [`Self::set_world_from_nodes`] changes the transforms
    /// in RAM only. Node transforms start as those of the last complete `nodes.json` (an atomic
    /// rename).
    pub fn open_read_only(root: impl AsRef<Path>, max_keyframes: Option<usize>) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let dim = read_header(&root)?.dim;
        let lpath = root.join(LOG_FILE);
        let bytes = read_all(&lpath)?;
        let (mut keyframes, mut embeddings, _) = parse_log(&lpath, &bytes, dim)?;
        if let Some(n) = max_keyframes
            && n < keyframes.len()
        {
            keyframes.truncate(n);
            embeddings.truncate(n * dim);
        }
        let nodes = read_nodes(&root)?;
        Ok(Self {
            root,
            dim,
            quantized: crate::score::QuantizedRows::from_matrix(&embeddings, dim),
            embeddings,
            keyframes,
            nodes,
            node_epoch: 0,
            recovery: Recovery::default(),
            durable: false,
            read_only: true,
            writer: None,
        })
    }

    /// Whether the store was opened with [`Self::open_read_only`].
    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    fn check_writable(&self) -> Result<()> {
        if self.read_only {
            Err(MemoryError::ReadOnly(self.root.clone()))
        } else {
            Ok(())
        }
    }

    /// Opens `root` if it holds a memory, else creates one with `dim`.
    pub fn open_or_create(root: impl AsRef<Path>, dim: usize) -> Result<Self> {
        let root = root.as_ref();
        if root.join(HEADER_FILE).exists() {
            let s = Self::open(root)?;
            if s.dim != dim {
                return Err(MemoryError::SizeMismatch {
                    what: "stored embedding dimension",
                    expected: dim,
                    actual: s.dim,
                });
            }
            Ok(s)
        } else {
            Self::create(root, dim)
        }
    }

    /// Turns fsync off (`false`) for bulk imports where a crash may lose the import, or back on
    /// (default). Writes stay atomic (temp + rename) either way; only durability changes.
    pub fn set_durable(&mut self, durable: bool) {
        self.durable = durable;
    }

    /// Whether writes are fsynced (see [`Self::set_durable`]).
    pub fn durable(&self) -> bool {
        self.durable
    }

    /// What the last [`Self::open`] repaired.
    pub fn recovery(&self) -> &Recovery {
        &self.recovery
    }

    /// Map folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Embedding dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of keyframes.
    pub fn len(&self) -> usize {
        self.keyframes.len()
    }

    /// Whether the store holds no keyframe.
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    /// Metadata of every keyframe, by id.
    pub fn keyframes(&self) -> &[KeyframeMeta] {
        &self.keyframes
    }

    /// Metadata of one keyframe.
    pub fn keyframe(&self, id: KeyframeId) -> Result<&KeyframeMeta> {
        self.keyframes
            .get(id as usize)
            .ok_or(MemoryError::UnknownKeyframe(id))
    }

    /// The contiguous row-major `len x dim` embedding matrix (rows L2-normalized).
    pub fn embeddings(&self) -> &[f32] {
        &self.embeddings
    }

    /// Embedding of one keyframe.
    pub fn embedding(&self, id: KeyframeId) -> Result<&[f32]> {
        let i = id as usize;
        if i >= self.keyframes.len() {
            return Err(MemoryError::UnknownKeyframe(id));
        }
        Ok(&self.embeddings[i * self.dim..(i + 1) * self.dim])
    }

    /// Inserts a keyframe durably and returns its id. Nothing is stored if validation fails.
    pub fn insert(&mut self, kf: NewKeyframe) -> Result<KeyframeId> {
        self.check_writable()?;
        let NewKeyframe {
            image,
            depth,
            confidence,
            intrinsics,
            node,
            node_from_camera,
            confidence_threshold,
            mut embedding,
        } = kf;
        intrinsics.validate()?;
        let n = intrinsics.pixel_count();
        if embedding.len() != self.dim {
            return Err(MemoryError::SizeMismatch {
                what: "embedding",
                expected: self.dim,
                actual: embedding.len(),
            });
        }
        normalize_embedding(&mut embedding, "keyframe embedding")?;
        if (image.width, image.height) != (intrinsics.width, intrinsics.height) {
            return Err(MemoryError::SizeMismatch {
                what: "image pixels vs intrinsics",
                expected: n,
                actual: image.data.len() / 3,
            });
        }
        if (depth.width, depth.height) != (intrinsics.width, intrinsics.height)
            || depth.data.len() != n
        {
            return Err(MemoryError::SizeMismatch {
                what: "depth pixels vs intrinsics",
                expected: n,
                actual: depth.data.len(),
            });
        }
        if let Some(c) = &confidence
            && ((c.width, c.height) != (intrinsics.width, intrinsics.height) || c.data.len() != n)
        {
            return Err(MemoryError::SizeMismatch {
                what: "confidence pixels vs intrinsics",
                expected: n,
                actual: c.data.len(),
            });
        }
        check_matrix(&node_from_camera, "node_from_camera")?;
        // infinite depth is as invalid as NaN: store NaN so every reader sees one marker
        let mut depth = depth;
        depth.data.iter_mut().for_each(|d| {
            if !(d.is_finite() && *d > 0.0) {
                *d = f32::NAN;
            }
        });
        let threshold = match (confidence_threshold, &confidence) {
            (Some(t), _) if t.is_finite() => t,
            (Some(_), _) => {
                return Err(MemoryError::NonFinite {
                    what: "confidence threshold",
                });
            }
            (None, Some(c)) => {
                percentile(&c.data, DEFAULT_CONFIDENCE_PERCENTILE).unwrap_or(f32::INFINITY)
            }
            (None, None) => f32::NEG_INFINITY,
        };
        let id = self.keyframes.len() as KeyframeId;
        let meta = KeyframeMeta {
            id,
            node,
            intrinsics,
            node_from_camera: row_major(&node_from_camera),
            confidence_threshold: threshold,
            has_confidence: confidence.is_some(),
        };
        let record = encode_record(&meta, &embedding)?;
        let files = Arc::new(PendingFiles {
            image,
            depth,
            confidence,
        });
        match &self.writer {
            None => commit_keyframe(&self.root, id, &files, &record, self.durable)?,
            Some(w) => w.send(Job::Keyframe {
                id,
                files,
                record,
                durable: self.durable,
            })?,
        }
        self.quantized.push(&embedding);
        self.embeddings.extend_from_slice(&embedding);
        self.keyframes.push(meta);
        Ok(id)
    }

    /// Keeps the first `len` keyframes and removes the rest from the log, the folder and RAM (a map
    /// rolls back to its last consistent state after a crash between inserting a submap's keyframes
    /// and recording the submap). The log is cut at a record boundary and fsynced before the
    /// keyframe folders go, so a crash during `truncate` leaves either the old or the new store.
    /// `len >= self.len()` does nothing.
    pub fn truncate(&mut self, len: usize) -> Result<()> {
        self.check_writable()?;
        self.flush()?;
        if len >= self.keyframes.len() {
            return Ok(());
        }
        let lpath = self.root.join(LOG_FILE);
        let bytes = read_all(&lpath)?;
        let mut at = 16usize;
        for _ in 0..len {
            let mlen = u32_at(&bytes, at + 8).ok_or_else(|| MemoryError::Truncated {
                path: lpath.clone(),
                message: "record header while truncating".into(),
            })? as usize;
            at += 12 + mlen + self.dim * 4 + 8;
        }
        if at > bytes.len() {
            return Err(MemoryError::Truncated {
                path: lpath,
                message: "record while truncating".into(),
            });
        }
        let f = fs::OpenOptions::new()
            .write(true)
            .open(&lpath)
            .map_err(io_err(&lpath))?;
        f.set_len(at as u64).map_err(io_err(&lpath))?;
        f.sync_all().map_err(io_err(&lpath))?;
        let kf = self.root.join(KF_DIR);
        for id in len..self.keyframes.len() {
            let d = kf.join(kf_dir_name(id as KeyframeId));
            if d.exists() {
                fs::remove_dir_all(&d).map_err(io_err(&d))?;
            }
        }
        sync_dir(&kf)?;
        self.keyframes.truncate(len);
        self.embeddings.truncate(len * self.dim);
        self.quantized = crate::score::QuantizedRows::from_matrix(&self.embeddings, self.dim);
        Ok(())
    }

    /// Sets (or moves) the world transforms of nodes, e.g. after an optimizer run or loop closure,
    /// and rewrites `nodes.json` atomically. Matrices are general invertible 4x4 (SE(3), Sim(3),
    /// SL(4)); points map as `dehomogenize(world_from_node * [p; 1])`.
    pub fn set_world_from_nodes(&mut self, updates: &[(NodeId, Matrix4<f64>)]) -> Result<()> {
        for (_, m) in updates {
            check_matrix(m, "world_from_node")?;
        }
        let mut nodes = self.nodes.clone();
        for (id, m) in updates {
            nodes.insert(*id, *m);
        }
        let mut entries: Vec<NodeEntry> = nodes
            .iter()
            .map(|(id, m)| NodeEntry {
                id: *id,
                world_from_node: row_major(m),
            })
            .collect();
        entries.sort_by_key(|e| e.id);
        let json = serde_json::to_vec(&NodesFile {
            version: STORE_VERSION,
            nodes: entries,
        })
        .map_err(|source| MemoryError::Json {
            what: NODES_FILE.into(),
            source,
        })?;
        // a read-only store keeps the transforms in RAM only (a reader applying a snapshot)
        if !self.read_only {
            match &self.writer {
                // in queue order after the keyframes inserted so far
                Some(w) => w.send(Job::Nodes {
                    json,
                    durable: self.durable,
                })?,
                None => write_atomic(&self.root.join(NODES_FILE), &json, self.durable)?,
            }
        }
        self.nodes = nodes;
        self.node_epoch += 1;
        Ok(())
    }

    /// `world_from_node` of a node.
    pub fn world_from_node(&self, node: NodeId) -> Result<Matrix4<f64>> {
        self.nodes
            .get(&node)
            .copied()
            .ok_or(MemoryError::UnknownNode(node))
    }

    /// `world_from_camera = world_from_node * node_from_camera` of a keyframe.
    pub fn world_from_camera(&self, id: KeyframeId) -> Result<Matrix4<f64>> {
        let m = self.keyframe(id)?;
        Ok(self.world_from_node(m.node)? * m.node_from_camera())
    }

    /// Counter bumped by every [`Self::set_world_from_nodes`] (in this process).
    pub fn node_epoch(&self) -> u64 {
        self.node_epoch
    }

    fn kf_path(&self, id: KeyframeId, file: &str) -> Result<PathBuf> {
        self.keyframe(id)?;
        Ok(self.root.join(KF_DIR).join(kf_dir_name(id)).join(file))
    }

    /// Loads a keyframe's image from disk.
    pub fn load_image(&self, id: KeyframeId) -> Result<RgbImage> {
        if let Some(p) = self.pending_files(id) {
            return Ok(p.image.clone());
        }
        read_png_rgb(&self.kf_path(id, "image.png")?)
    }

    /// Loads a keyframe's depth from disk (NaN = invalid).
    pub fn load_depth(&self, id: KeyframeId) -> Result<FloatImage> {
        if let Some(p) = self.pending_files(id) {
            return Ok(p.depth.clone());
        }
        read_float_image(&self.kf_path(id, "depth.f32")?)
    }

    /// Loads a keyframe's confidence (None if it was stored without one).
    pub fn load_confidence(&self, id: KeyframeId) -> Result<Option<FloatImage>> {
        if !self.keyframe(id)?.has_confidence {
            return Ok(None);
        }
        if let Some(p) = self.pending_files(id) {
            return Ok(p.confidence.clone());
        }
        read_float_image(&self.kf_path(id, "confidence.f32")?).map(Some)
    }

    fn pending_files(&self, id: KeyframeId) -> Option<Arc<PendingFiles>> {
        let w = self.writer.as_ref()?;
        lock_state(&w.shared).pending.get(&id).cloned()
    }

    /// Moves the file writes of [`Self::insert`] to a background thread (`true`) or back
    /// (`false`, after a flush); see the module docs. Read-only stores never write.
    pub fn set_background_writes(&mut self, on: bool) -> Result<()> {
        self.check_writable()?;
        match (on, self.writer.is_some()) {
            (true, false) => self.writer = Some(Writer::spawn(self.root.clone())?),
            (false, true) => {
                self.flush()?;
                self.writer = None;
            }
            _ => {}
        }
        Ok(())
    }

    /// Whether inserts write in the background.
    pub fn background_writes(&self) -> bool {
        self.writer.is_some()
    }

    /// Waits until every inserted keyframe is committed on disk. Errors if a background write
    /// failed (and keeps failing: the keyframes after it exist only in RAM, so this store must not
    /// be used as if they were stored; reopen the folder to get the committed prefix). A no-op
    /// without background writes.
    pub fn flush(&self) -> Result<()> {
        match &self.writer {
            Some(w) => w.flush(),
            None => Ok(()),
        }
    }

    /// Writes queued for the background writer and not finished yet (0 without background
    /// writes): a caller can commit its own state without waiting once this is 0.
    pub fn queued_writes(&self) -> usize {
        self.writer
            .as_ref()
            .map_or(0, |w| lock_state(&w.shared).outstanding)
    }

    /// Keyframes the background writer committed so far and the milliseconds it spent on them
    /// (`(0, 0.0)` without background writes).
    pub fn background_stats(&self) -> (usize, f64) {
        match &self.writer {
            Some(w) => {
                let st = lock_state(&w.shared);
                (st.written, st.busy_ms)
            }
            None => (0, 0.0),
        }
    }

    /// Keyframes whose cosine with the query is at least `best - (1 - ratio)|best|`, with their
    /// exact scores, best first, and the best score. A first pass runs over an `i8` copy of the
    /// matrix with a per-row error bound, so the set is exactly the one full `f32` scoring gives.
    pub fn candidates(&self, query: &[f32], ratio: f32) -> Result<(Vec<(KeyframeId, f32)>, f32)> {
        if query.len() != self.dim {
            return Err(MemoryError::SizeMismatch {
                what: "query embedding",
                expected: self.dim,
                actual: query.len(),
            });
        }
        let mut q = query.to_vec();
        normalize_embedding(&mut q, "query embedding")?;
        Ok(self.quantized.candidates(&self.embeddings, &q, ratio))
    }

    /// Cosine scores of a query embedding against every keyframe (`scores[i] = <e_i, q / |q|>`).
    pub fn scores(&self, query: &[f32]) -> Result<Vec<f32>> {
        if query.len() != self.dim {
            return Err(MemoryError::SizeMismatch {
                what: "query embedding",
                expected: self.dim,
                actual: query.len(),
            });
        }
        let mut q = query.to_vec();
        normalize_embedding(&mut q, "query embedding")?;
        Ok(crate::score::cosine_scores(&self.embeddings, self.dim, &q))
    }
}

fn row_major(m: &Matrix4<f64>) -> [f64; 16] {
    let mut a = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            a[r * 4 + c] = m[(r, c)];
        }
    }
    a
}

fn log_header(dim: usize) -> Vec<u8> {
    let mut h = Vec::with_capacity(16);
    h.extend_from_slice(LOG_MAGIC);
    h.extend_from_slice(&STORE_VERSION.to_le_bytes());
    h.extend_from_slice(&(dim as u32).to_le_bytes());
    h
}

/// record: u32 magic, u32 id, u32 meta_len, meta JSON, dim x f32, u64 FNV-1a of all preceding bytes.
fn encode_record(meta: &KeyframeMeta, emb: &[f32]) -> Result<Vec<u8>> {
    let json = serde_json::to_vec(meta).map_err(|source| MemoryError::Json {
        what: "keyframe record".into(),
        source,
    })?;
    let mut r = Vec::with_capacity(12 + json.len() + emb.len() * 4 + 8);
    r.extend_from_slice(&RECORD_MAGIC.to_le_bytes());
    r.extend_from_slice(&meta.id.to_le_bytes());
    r.extend_from_slice(&(json.len() as u32).to_le_bytes());
    r.extend_from_slice(&json);
    for x in emb {
        r.extend_from_slice(&x.to_le_bytes());
    }
    let sum = fnv1a64(&r);
    r.extend_from_slice(&sum.to_le_bytes());
    Ok(r)
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    b.get(at..at + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Parses the log; returns the committed records and the length of the valid prefix.
/// Reads and checks `memory.json` (format name and version).
fn read_header(root: &Path) -> Result<Header> {
    let hpath = root.join(HEADER_FILE);
    let header: Header =
        serde_json::from_slice(&read_all(&hpath)?).map_err(|source| MemoryError::Json {
            what: hpath.display().to_string(),
            source,
        })?;
    if header.format != FORMAT_NAME || header.version != STORE_VERSION {
        return Err(MemoryError::Format {
            path: hpath,
            message: format!(
                "format {} version {}, expected {FORMAT_NAME} {STORE_VERSION}",
                header.format, header.version
            ),
        });
    }
    Ok(header)
}

/// Reads `nodes.json` (no file: no node transforms yet).
fn read_nodes(root: &Path) -> Result<HashMap<NodeId, Matrix4<f64>>> {
    let npath = root.join(NODES_FILE);
    let mut nodes = HashMap::new();
    if npath.exists() {
        let nf: NodesFile =
            serde_json::from_slice(&read_all(&npath)?).map_err(|source| MemoryError::Json {
                what: npath.display().to_string(),
                source,
            })?;
        for n in nf.nodes {
            nodes.insert(n.id, Matrix4::from_row_slice(&n.world_from_node));
        }
    }
    Ok(nodes)
}

fn parse_log(
    path: &Path,
    bytes: &[u8],
    dim: usize,
) -> Result<(Vec<KeyframeMeta>, Vec<f32>, usize)> {
    if bytes.len() < 16 {
        return Err(MemoryError::Truncated {
            path: path.into(),
            message: "log header".into(),
        });
    }
    if &bytes[..8] != LOG_MAGIC || u32_at(bytes, 8) != Some(STORE_VERSION) {
        return Err(MemoryError::Format {
            path: path.into(),
            message: "bad log magic or version".into(),
        });
    }
    if u32_at(bytes, 12) != Some(dim as u32) {
        return Err(MemoryError::Format {
            path: path.into(),
            message: "log dimension differs from header".into(),
        });
    }
    let mut at = 16usize;
    let mut metas = Vec::new();
    let mut emb = Vec::new();
    while let Some(magic) = u32_at(bytes, at) {
        let (Some(id), Some(mlen)) = (u32_at(bytes, at + 4), u32_at(bytes, at + 8)) else {
            break;
        };
        if magic != RECORD_MAGIC {
            break;
        }
        let mstart = at + 12;
        let estart = mstart + mlen as usize;
        let sstart = estart + dim * 4;
        let end = sstart + 8;
        if end > bytes.len() {
            break; // torn last record
        }
        let mut s = [0u8; 8];
        s.copy_from_slice(&bytes[sstart..end]);
        if fnv1a64(&bytes[at..sstart]) != u64::from_le_bytes(s) {
            break;
        }
        let meta: KeyframeMeta =
            serde_json::from_slice(&bytes[mstart..estart]).map_err(|source| MemoryError::Json {
                what: format!("record {id} of {}", path.display()),
                source,
            })?;
        if meta.id as usize != metas.len() || meta.id != id {
            return Err(MemoryError::Format {
                path: path.into(),
                message: format!("record {} out of order", meta.id),
            });
        }
        emb.extend(
            bytes[estart..sstart]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
        );
        metas.push(meta);
        at = end;
    }
    Ok((metas, emb, at))
}
