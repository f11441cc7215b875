//! Sequential task grounding (SG3D): the task format, a reader for SG3D's own JSON, and its metrics.
//!
//! SG3D (`sg-3d/sg3d`) stores tasks as `{scan_id, task_description, action_steps: [{action, target_id,
//! label}]}`. Metrics: **s-acc** = fraction of steps grounded to the right instance; **t-acc** = fraction
//! of tasks whose every step is right. A step whose target is absent from the scene (`target_id` null,
//! "none" or negative) is right only when answered "none".

use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;

use crate::error::AgentError;
use crate::run::Task;

/// One step of an SG3D task.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sg3dStep {
    /// The step's text.
    pub action: String,
    /// Ground-truth target instance (`None`: absent from the scene).
    #[serde(default, deserialize_with = "target_id")]
    pub target_id: Option<String>,
    /// Class label of the target, if given.
    #[serde(default)]
    pub label: Option<String>,
}

/// One SG3D task.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sg3dTask {
    /// Scene id.
    pub scan_id: String,
    /// Task description.
    pub task_description: String,
    /// Steps.
    pub action_steps: Vec<Sg3dStep>,
}

/// SG3D writes ids as integers or strings; null, "none", "" and negative numbers mean "absent".
fn target_id<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    Ok(match Value::deserialize(d)? {
        Value::Null => None,
        Value::Number(n) if n.as_i64().is_some_and(|i| i < 0) => None,
        Value::Number(n) => Some(n.to_string()),
        Value::String(s) if s.is_empty() || s.eq_ignore_ascii_case("none") => None,
        Value::String(s) => Some(s),
        other => {
            return Err(serde::de::Error::custom(format!(
                "target_id must be an integer, a string or null, got {other}"
            )));
        }
    })
}

impl Sg3dTask {
    /// The task as the agents take it.
    pub fn to_task(&self, id: impl Into<String>) -> Task {
        Task {
            id: id.into(),
            description: self.task_description.clone(),
            steps: self.action_steps.iter().map(|s| s.action.clone()).collect(),
        }
    }
}

/// Reads SG3D tasks: a JSON array of tasks, one task object, or `{"tasks": [...]}`.
pub fn read_sg3d(path: &Path) -> Result<Vec<Sg3dTask>, AgentError> {
    let text = std::fs::read_to_string(path).map_err(|source| AgentError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_sg3d(&text).map_err(|reason| AgentError::Format {
        path: path.display().to_string(),
        reason,
    })
}

/// Parses SG3D tasks from JSON text (see [`read_sg3d`]).
pub fn parse_sg3d(text: &str) -> Result<Vec<Sg3dTask>, String> {
    let v: Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let v = match v {
        Value::Object(mut o) if o.contains_key("tasks") => o.remove("tasks").unwrap_or(Value::Null),
        Value::Object(o) => Value::Array(vec![Value::Object(o)]),
        other => other,
    };
    serde_json::from_value(v).map_err(|e| e.to_string())
}

/// Writes tasks in SG3D's layout (pretty JSON array), atomically.
pub fn write_sg3d(path: &Path, tasks: &[Sg3dTask]) -> Result<(), AgentError> {
    let text = serde_json::to_string_pretty(tasks).map_err(|e| AgentError::Format {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    crate::run::write_atomic(path, text.as_bytes())
}

/// SG3D scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sg3dScores {
    /// Steps evaluated.
    pub steps: usize,
    /// Steps grounded right.
    pub steps_correct: usize,
    /// Tasks evaluated.
    pub tasks: usize,
    /// Tasks with every step right.
    pub tasks_correct: usize,
    /// steps_correct / steps.
    pub s_acc: f64,
    /// tasks_correct / tasks.
    pub t_acc: f64,
}

/// Scores predictions (already mapped to ground-truth instance ids; `None` = "none") against the
/// tasks. Each task needs one prediction per step.
pub fn evaluate(
    gt: &[Sg3dTask],
    predictions: &[Vec<Option<String>>],
) -> Result<Sg3dScores, AgentError> {
    if gt.len() != predictions.len() {
        return Err(AgentError::Mismatch(format!(
            "{} tasks but {} predictions",
            gt.len(),
            predictions.len()
        )));
    }
    let (mut steps, mut steps_correct, mut tasks_correct) = (0, 0, 0);
    for (k, (task, pred)) in gt.iter().zip(predictions).enumerate() {
        if task.action_steps.len() != pred.len() {
            return Err(AgentError::Mismatch(format!(
                "task {k} has {} steps but {} predictions",
                task.action_steps.len(),
                pred.len()
            )));
        }
        let mut all = true;
        for (s, p) in task.action_steps.iter().zip(pred) {
            steps += 1;
            if s.target_id == *p {
                steps_correct += 1;
            } else {
                all = false;
            }
        }
        tasks_correct += usize::from(all);
    }
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Ok(Sg3dScores {
        steps,
        steps_correct,
        tasks: gt.len(),
        tasks_correct,
        s_acc: ratio(steps_correct, steps),
        t_acc: ratio(tasks_correct, gt.len()),
    })
}
