//! The LLM agent loop (paper Sec. III-E): the model reads the task, calls tools, learns when an object
//! is absent and may try a related one, and answers each step. Limits on model turns, tool calls and
//! wall time bound every task; whatever happens, the task ends with a [`TaskOutcome`].

use std::path::Path;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::error::AgentError;
use crate::llm::{ChatBackend, ChatMessage};
use crate::scene::SceneGraph;
use crate::tools::{StepAnswer, TaskGraph, ToolExecutor, tool_schemas};

/// A sequential task: a description and its steps, each grounded to one object (or none).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// Task id.
    pub id: String,
    /// The task as a whole ("prepare breakfast").
    pub description: String,
    /// The steps, in order ("open the fridge", "take the milk", ...).
    pub steps: Vec<String>,
}

/// Bounds on one task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Model turns (chat round trips). Default 24.
    pub max_turns: usize,
    /// Tool calls in all. Default 48.
    pub max_tool_calls: usize,
    /// Wall time. Default 300 s.
    pub max_time: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_turns: 24,
            max_tool_calls: 48,
            max_time: Duration::from_secs(300),
        }
    }
}

/// Why a task ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "reason", content = "detail", rename_all = "snake_case")]
pub enum StopReason {
    /// Every step is answered, or the model ended its turn without further calls.
    Finished,
    /// The turn limit was reached.
    MaxTurns,
    /// The tool-call limit was reached.
    MaxToolCalls,
    /// The time limit was reached.
    TimeLimit,
    /// The model backend failed (after its retries).
    Llm(String),
}

/// One entry of a task's transcript.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TranscriptEntry {
    /// Seconds since the task started.
    pub t_s: f64,
    /// The message.
    pub message: ChatMessage,
}

/// The result of one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskOutcome {
    /// Task id.
    pub task_id: String,
    /// Per step: the object id given, or `None` (answered "none" or never answered).
    pub answers: Vec<StepAnswer>,
    /// Why it ended.
    pub stop: StopReason,
    /// The task-relevant scene graph: what the tool calls returned, nothing else.
    pub graph: TaskGraph,
    /// Model turns used.
    pub turns: usize,
    /// Tool calls made (valid or not).
    pub tool_calls: usize,
    /// Tool calls that returned an error to the model.
    pub tool_errors: usize,
    /// The conversation.
    pub transcript: Vec<TranscriptEntry>,
}

impl TaskOutcome {
    /// Writes the outcome with its transcript as pretty JSON, atomically (temp file + rename).
    pub fn save(&self, path: &Path) -> Result<(), AgentError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| AgentError::Format {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        write_atomic(path, text.as_bytes())
    }
}

pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AgentError> {
    use std::io::Write;
    let io = |source| AgentError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)
}

/// The system prompt of the agent.
pub const SYSTEM_PROMPT: &str = "You are a robot's planner. You ground each step of a task to one \
object of a 3D scene graph by calling tools. Use find_objects with short noun phrases at the granularity \
the step needs (e.g. 'stove knob' rather than 'stove' when a knob is meant); use find_regions or \
objects_in_region when the step names a room or area. When find_objects answers not_present, the object \
is not in the scene: you may try one closely related name, otherwise answer the step with object_id null. \
Answer every step with the answer tool (steps start at 1), then stop.";

/// An agent driven by a chat model.
pub struct LlmAgent<B: ChatBackend> {
    backend: B,
    limits: Limits,
    system_prompt: String,
}

impl<B: ChatBackend> LlmAgent<B> {
    /// An agent with the default system prompt.
    pub fn new(backend: B, limits: Limits) -> Self {
        Self {
            backend,
            limits,
            system_prompt: SYSTEM_PROMPT.to_string(),
        }
    }

    /// Replaces the system prompt.
    pub fn with_system_prompt(mut self, prompt: impl Into<String>) -> Self {
        self.system_prompt = prompt.into();
        self
    }

    /// The backend (e.g. to read its statistics).
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// Runs one task against a scene graph.
    pub fn run<S: SceneGraph + ?Sized>(&mut self, task: &Task, scene: &mut S) -> TaskOutcome {
        let start = Instant::now();
        let tools = tool_schemas();
        let mut exec = ToolExecutor::new(scene, task.steps.len());
        let mut messages = vec![
            ChatMessage::system(self.system_prompt.clone()),
            ChatMessage::user(task_prompt(task)),
        ];
        let mut transcript: Vec<TranscriptEntry> = messages
            .iter()
            .map(|m| TranscriptEntry {
                t_s: 0.0,
                message: m.clone(),
            })
            .collect();
        let (mut turns, mut calls, mut errors) = (0usize, 0usize, 0usize);
        let stop = 'outer: loop {
            if turns >= self.limits.max_turns {
                break StopReason::MaxTurns;
            }
            if start.elapsed() >= self.limits.max_time {
                break StopReason::TimeLimit;
            }
            turns += 1;
            let resp = match self.backend.chat(&messages, &tools) {
                Ok(r) => r,
                Err(e) => break StopReason::Llm(e.to_string()),
            };
            let msg = resp.message;
            messages.push(msg.clone());
            transcript.push(TranscriptEntry {
                t_s: start.elapsed().as_secs_f64(),
                message: msg.clone(),
            });
            if msg.tool_calls.is_empty() {
                break StopReason::Finished;
            }
            for (k, tc) in msg.tool_calls.iter().enumerate() {
                let id = if tc.id.is_empty() {
                    format!("call_{turns}_{k}")
                } else {
                    tc.id.clone()
                };
                let content = if calls >= self.limits.max_tool_calls {
                    json!({"error": "tool-call limit reached"}).to_string()
                } else {
                    calls += 1;
                    match exec.call_raw(&tc.function.name, &tc.function.arguments) {
                        Ok(v) => v.to_string(),
                        Err(e) => {
                            errors += 1;
                            json!({"error": e.to_string()}).to_string()
                        }
                    }
                };
                let reply = ChatMessage::tool_result(id, content);
                messages.push(reply.clone());
                transcript.push(TranscriptEntry {
                    t_s: start.elapsed().as_secs_f64(),
                    message: reply,
                });
            }
            if exec.all_answered() {
                break 'outer StopReason::Finished;
            }
            if calls >= self.limits.max_tool_calls {
                break StopReason::MaxToolCalls;
            }
        };
        let (answers, graph) = exec.finish();
        TaskOutcome {
            task_id: task.id.clone(),
            answers,
            stop,
            graph,
            turns,
            tool_calls: calls,
            tool_errors: errors,
            transcript,
        }
    }
}

/// The user message that states a task.
pub fn task_prompt(task: &Task) -> String {
    let mut s = format!("Task: {}\nSteps:\n", task.description);
    for (i, step) in task.steps.iter().enumerate() {
        s.push_str(&format!("{}. {}\n", i + 1, step));
    }
    s.push_str("Ground every step with the answer tool.");
    s
}
