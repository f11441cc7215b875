//! Object metrics exactly as Clio's evaluation (`MIT-SPARK/Clio`, `clio_eval/evaluate_helpers.py`,
//! `compute_recall_and_iou` and `compute_precision`; DESIGN.md "Evaluation protocols").
//!
//! Per task with `k` ground-truth boxes:
//! 1. take the top `k` estimates by score (stable descending sort, so ties keep file order);
//! 2. repeat: find the (GT, estimate) pair of largest volumetric IoU (first pair in GT-major order
//!    on ties, strict `>`); stop when it is 0; add it to `sum_iou`; the match is *weak* when the
//!    estimate's `center +- extent` contains the GT centre, and *strict* when in addition the GT's
//!    `center +- extent` contains the estimate's centre (Clio's quirk: full extents used as half
//!    sizes, rotation ignored); remove both.
//!
//! `weak_recall = weak / #GT`, `strict_recall = strict / #GT`, `avg_iou = sum_iou / #GT`, all over
//! every task. Precision (Clio's `compute_precision`, `min_sim_ratio = 0.9`): in Clio each estimate
//! joins the task its CLIP feature is most similar to; here a prediction file already lists each
//! estimate under one task, so that assignment is the file's. Per task the relevant estimates are
//! those with `score > 0.9 * max(0, max score of the task)` (Clio starts the max at 0); they are
//! matched greedily as above, and `weak/strict_precision = matches / #relevant` (0 when none).
//! Prediction tasks absent from the ground truth are ignored (Clio iterates GT tasks only).

use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;
use serde_norway::Value;

use crate::error::{MemoryError, Result};
use crate::obb::OrientedBox;

/// Clio's `min_sim_ratio` for precision.
pub const CLIO_MIN_SIM_RATIO: f64 = 0.9;

/// A predicted box with the text similarity that ranks it within its task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScoredBox {
    /// The box.
    pub bbox: OrientedBox,
    /// Similarity of the estimate to the task.
    pub score: f64,
}

/// Tasks in file order, each with its boxes.
pub type Tasks<T> = Vec<(String, Vec<T>)>;

/// Clio's metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClioMetrics {
    /// Matches whose estimate contains the GT centre, over #GT.
    pub weak_recall: f64,
    /// Matches where both contain the other's centre (osR), over #GT.
    pub strict_recall: f64,
    /// Sum of matched IoUs over #GT.
    pub avg_iou: f64,
    /// Weak matches over #relevant estimates.
    pub weak_precision: f64,
    /// Strict matches over #relevant estimates.
    pub strict_precision: f64,
    /// F1 of weak precision and recall (Clio's `Results.f1`).
    pub f1: f64,
    /// Number of ground-truth boxes.
    pub num_gt: usize,
    /// Number of estimates in the prediction file (over GT tasks).
    pub num_estimates: usize,
}

fn yerr(what: &str, message: impl Into<String>) -> MemoryError {
    MemoryError::Invalid {
        what: "Clio YAML",
        message: format!("{what}: {}", message.into()),
    }
}

fn f64s(v: &Value, what: &str) -> Result<Vec<f64>> {
    let seq = v
        .as_sequence()
        .ok_or_else(|| yerr(what, "expected a list"))?;
    seq.iter()
        .map(|x| x.as_f64().ok_or_else(|| yerr(what, "expected numbers")))
        .collect()
}

fn get<'a>(m: &'a Value, key: &str, what: &str) -> Result<&'a Value> {
    m.get(key)
        .ok_or_else(|| yerr(what, format!("missing `{key}`")))
}

/// One box from Clio's dict: `center: [x,y,z]`, `extents: [full lengths]`, `rotation: {w,x,y,z}` or
/// `[w, x, y, z]` (normalized as scipy's `Rotation.from_quat` does).
fn parse_box(v: &Value, what: &str) -> Result<OrientedBox> {
    let c = f64s(get(v, "center", what)?, what)?;
    let e = f64s(get(v, "extents", what)?, what)?;
    if c.len() != 3 || e.len() != 3 {
        return Err(yerr(what, "center and extents need 3 values"));
    }
    let r = get(v, "rotation", what)?;
    let q = if r.is_sequence() {
        let q = f64s(r, what)?;
        if q.len() != 4 {
            return Err(yerr(what, "rotation list needs [w, x, y, z]"));
        }
        Quaternion::new(q[0], q[1], q[2], q[3])
    } else {
        let f = |k: &str| {
            get(r, k, what)?
                .as_f64()
                .ok_or_else(|| yerr(what, "rotation components must be numbers"))
        };
        Quaternion::new(f("w")?, f("x")?, f("y")?, f("z")?)
    };
    if !(q.norm() > 0.0)
        || ![c[0], c[1], c[2], e[0], e[1], e[2]]
            .iter()
            .all(|x| x.is_finite())
    {
        return Err(MemoryError::NonFinite { what: "Clio box" });
    }
    let rot = UnitQuaternion::from_quaternion(q)
        .to_rotation_matrix()
        .into_inner();
    Ok(OrientedBox {
        center: Point3::new(c[0], c[1], c[2]),
        rotation: rot,
        extents: Vector3::new(e[0], e[1], e[2]),
    })
}

fn parse_tasks<T>(
    yaml: &str,
    what: &str,
    item: impl Fn(&Value, &str) -> Result<T>,
) -> Result<Tasks<T>> {
    let doc: Value = serde_norway::from_str(yaml).map_err(|source| MemoryError::Yaml {
        what: what.to_string(),
        source,
    })?;
    let map = doc
        .as_mapping()
        .ok_or_else(|| yerr(what, "top level must map task -> boxes"))?;
    let mut out = Vec::with_capacity(map.len());
    for (k, v) in map {
        let task = match k {
            Value::String(s) => s.clone(),
            other => serde_norway::to_string(other)
                .unwrap_or_default()
                .trim()
                .to_string(),
        };
        let items = match v {
            Value::Null => Vec::new(),
            Value::Sequence(s) => s
                .iter()
                .map(|b| item(b, &task))
                .collect::<Result<Vec<T>>>()?,
            _ => return Err(yerr(&task, "expected a list of boxes")),
        };
        out.push((task, items));
    }
    Ok(out)
}

/// Parses Clio's `tasks_<scene>.yaml` (task -> list of {center, extents, rotation}).
pub fn parse_clio_tasks(yaml: &str) -> Result<Tasks<OrientedBox>> {
    parse_tasks(yaml, "Clio tasks", parse_box)
}

/// Parses predictions in the same layout, each box with a `score`.
pub fn parse_clio_predictions(yaml: &str) -> Result<Tasks<ScoredBox>> {
    parse_tasks(yaml, "Clio predictions", |v, task| {
        let bbox = parse_box(v, task)?;
        let score = get(v, "score", task)?
            .as_f64()
            .ok_or_else(|| yerr(task, "score must be a number"))?;
        if !score.is_finite() {
            return Err(MemoryError::NonFinite {
                what: "prediction score",
            });
        }
        Ok(ScoredBox { bbox, score })
    })
}

/// Writes predictions in the layout [`parse_clio_predictions`] reads (rotation as `{w,x,y,z}`).
pub fn write_clio_predictions(preds: &Tasks<ScoredBox>) -> String {
    let mut s = String::new();
    for (task, boxes) in preds {
        s.push_str(&format!(
            "{}:\n",
            serde_json::to_string(task).unwrap_or_default()
        ));
        if boxes.is_empty() {
            s.push_str("  []\n");
        }
        for b in boxes {
            let q = UnitQuaternion::from_matrix(&b.bbox.rotation);
            let c = b.bbox.center;
            let e = b.bbox.extents;
            s.push_str(&format!(
                "  - center: [{:?}, {:?}, {:?}]\n    extents: [{:?}, {:?}, {:?}]\n    rotation: {{w: {:?}, x: {:?}, y: {:?}, z: {:?}}}\n    score: {:?}\n",
                c.x, c.y, c.z, e.x, e.y, e.z, q.w, q.i, q.j, q.k, b.score
            ));
        }
    }
    s
}

/// Clio's `contains_centroid` quirk: is `p` within `b.center +- b.extents` (axis-aligned, full extents)?
pub fn clio_quirk_contains(b: &OrientedBox, p: &Point3<f64>) -> bool {
    (0..3).all(|k| b.center[k] - b.extents[k] <= p[k] && p[k] <= b.center[k] + b.extents[k])
}

/// Greedy max-IoU matching; returns (weak, strict, sum of IoU).
fn greedy_match(gt: &[OrientedBox], est: &[OrientedBox]) -> (usize, usize, f64) {
    let mut gt: Vec<OrientedBox> = gt.to_vec();
    let mut est: Vec<OrientedBox> = est.to_vec();
    let (mut weak, mut strict, mut sum) = (0usize, 0usize, 0.0f64);
    while !gt.is_empty() && !est.is_empty() {
        let mut best = 0.0f64;
        let mut pair = None;
        for (gi, g) in gt.iter().enumerate() {
            for (ei, e) in est.iter().enumerate() {
                let iou = e.iou(g);
                if iou > best {
                    best = iou;
                    pair = Some((gi, ei));
                }
            }
        }
        let Some((gi, ei)) = pair else { break };
        sum += best;
        let (g, e) = (gt[gi], est[ei]);
        if clio_quirk_contains(&e, &g.center) {
            weak += 1;
            if clio_quirk_contains(&g, &e.center) {
                strict += 1;
            }
        }
        gt.remove(gi);
        est.remove(ei);
    }
    (weak, strict, sum)
}

fn predictions_for<'a>(preds: &'a Tasks<ScoredBox>, task: &str) -> &'a [ScoredBox] {
    preds
        .iter()
        .find(|(t, _)| t == task)
        .map(|(_, v)| v.as_slice())
        .unwrap_or(&[])
}

/// Clio's `compute_recall_and_iou`: returns `(weak_recall, strict_recall, avg_iou)`.
pub fn compute_recall_and_iou(
    gt: &Tasks<OrientedBox>,
    preds: &Tasks<ScoredBox>,
) -> Result<(f64, f64, f64)> {
    let total: usize = gt.iter().map(|(_, b)| b.len()).sum();
    if total == 0 {
        return Err(MemoryError::EmptyGroundTruth);
    }
    let (mut weak, mut strict, mut sum) = (0usize, 0usize, 0.0f64);
    for (task, gtb) in gt {
        let mut p: Vec<ScoredBox> = predictions_for(preds, task).to_vec();
        p.sort_by(|a, b| b.score.total_cmp(&a.score)); // stable: ties keep file order
        let top: Vec<OrientedBox> = p.iter().take(gtb.len()).map(|s| s.bbox).collect();
        let (w, s, i) = greedy_match(gtb, &top);
        weak += w;
        strict += s;
        sum += i;
    }
    let t = total as f64;
    Ok((weak as f64 / t, strict as f64 / t, sum / t))
}

/// Clio's `compute_precision`: returns `(weak_precision, strict_precision)`.
pub fn compute_precision(
    gt: &Tasks<OrientedBox>,
    preds: &Tasks<ScoredBox>,
    min_sim_ratio: f64,
) -> (f64, f64) {
    let (mut total, mut weak, mut strict) = (0usize, 0usize, 0usize);
    for (task, gtb) in gt {
        let p = predictions_for(preds, task);
        let max_sim = p
            .iter()
            .fold(0.0f64, |m, s| if s.score > m { s.score } else { m });
        let rel: Vec<OrientedBox> = p
            .iter()
            .filter(|s| s.score > min_sim_ratio * max_sim)
            .map(|s| s.bbox)
            .collect();
        total += rel.len();
        let (w, s, _) = greedy_match(gtb, &rel);
        weak += w;
        strict += s;
    }
    if total == 0 {
        return (0.0, 0.0);
    }
    (weak as f64 / total as f64, strict as f64 / total as f64)
}

/// All of Clio's object metrics (precision with [`CLIO_MIN_SIM_RATIO`]).
pub fn clio_metrics(gt: &Tasks<OrientedBox>, preds: &Tasks<ScoredBox>) -> Result<ClioMetrics> {
    let (weak_recall, strict_recall, avg_iou) = compute_recall_and_iou(gt, preds)?;
    let (weak_precision, strict_precision) = compute_precision(gt, preds, CLIO_MIN_SIM_RATIO);
    let f1 = if weak_precision == 0.0 && weak_recall == 0.0 {
        0.0
    } else {
        2.0 * weak_precision * weak_recall / (weak_precision + weak_recall)
    };
    Ok(ClioMetrics {
        weak_recall,
        strict_recall,
        avg_iou,
        weak_precision,
        strict_precision,
        f1,
        num_gt: gt.iter().map(|(_, b)| b.len()).sum(),
        num_estimates: gt
            .iter()
            .map(|(t, _)| predictions_for(preds, t).len())
            .sum(),
    })
}
