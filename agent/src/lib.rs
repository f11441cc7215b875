//! # agent: an LLM agent that builds the task-driven scene graph through tools
//!
//! The agent of FOUND-IT (paper Sec. III-E) takes a task ("turn off the stove", "bring me the towel in
//! the kitchen"), queries the scene graph for the objects and regions the task needs through tools,
//! learns when an object is not in the scene (the object query answers *not present*) and may try a
//! related one, and answers each step with an object id or "none". What the task leaves behind, its
//! [`TaskGraph`], holds exactly what its tool calls returned: the task-relevant scene graph.
//!
//! - [`scene`]: the [`SceneGraph`] trait that a mapping backend implements (the `foundit` pipeline wires
//!   the `memory`, `regions` and `places` crates into it), and the result types.
//! - [`tools`]: the tools `find_objects(query)`, `find_regions(query)`,
//!   `objects_in_region(object_query, region_query)`, `plan_path(from, to)`, `list_cached()`,
//!   `answer(step, object_id | null)`, their JSON schemas and the validation of every call.
//! - [`llm`]: an OpenAI-compatible chat-completions client with tool calling, timeouts, and retries
//!   with exponential backoff; the API key comes from an environment variable and is never logged.
//! - [`run`]: the LLM agent loop with limits on turns, tool calls and time, and saved transcripts.
//! - [`baseline`]: a deterministic agent without an LLM, so grounding can be evaluated offline.
//! - [`sg3d`]: SG3D's task format and its metrics, s-acc (per step) and t-acc (per task).
//!
//! ## Example
//!
//! ```
//! use agent::scene::*;
//! use agent::{BaselineAgent, Task};
//!
//! /// A scene with one stove and no towel.
//! struct Kitchen;
//! impl SceneGraph for Kitchen {
//!     fn find_objects(&mut self, q: &str) -> Result<ObjectsResult, SceneError> {
//!         Ok(if q == "stove" {
//!             ObjectsResult::Found { objects: vec![ObjectInfo {
//!                 id: "obj-1".into(), label: "stove".into(),
//!                 center: [1.0, 2.0, 0.45], extents: [0.6, 0.6, 0.9], score: 0.31 }] }
//!         } else {
//!             ObjectsResult::NotPresent
//!         })
//!     }
//!     fn find_regions(&mut self, _q: &str) -> Result<Vec<RegionInfo>, SceneError> { Ok(vec![]) }
//!     fn plan_path(&mut self, _a: &Location, _b: &Location) -> Result<PathResult, SceneError> {
//!         Ok(PathResult::Unreachable)
//!     }
//!     fn object(&self, id: &str) -> Option<ObjectInfo> {
//!         let mut s = Kitchen;
//!         match s.find_objects("stove") {
//!             Ok(ObjectsResult::Found { objects }) => objects.into_iter().find(|o| o.id == id),
//!             _ => None,
//!         }
//!     }
//!     fn region(&self, _id: &str) -> Option<RegionInfo> { None }
//!     fn list_cached(&self) -> Vec<CachedEntry> { vec![] }
//! }
//!
//! let task = Task {
//!     id: "t0".into(),
//!     description: "cook".into(),
//!     steps: vec!["turn off the stove".into(), "take the towel".into()],
//! };
//! let outcome = BaselineAgent.run(&task, &mut Kitchen);
//! assert_eq!(outcome.answers, vec![Some("obj-1".to_string()), None]);
//! assert!(outcome.graph.absent.contains("towel"));
//! ```
#![warn(missing_docs)]

pub mod baseline;
pub mod error;
pub mod llm;
pub mod run;
pub mod scene;
pub mod sg3d;
pub mod tools;

pub use baseline::{BaselineAgent, parse_step};
pub use error::{AgentError, LlmError, ToolError};
pub use llm::{ChatBackend, ChatMessage, OpenAiClient, OpenAiConfig};
pub use run::{Limits, LlmAgent, StopReason, Task, TaskOutcome};
pub use scene::SceneGraph;
pub use sg3d::{Sg3dScores, Sg3dTask, evaluate, read_sg3d};
pub use tools::{TaskGraph, ToolCall, ToolExecutor, parse_call, tool_schemas};
