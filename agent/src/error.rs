//! Errors of the agent crate.

use thiserror::Error;

/// An error that a tool call produces. It is sent back to the model as the tool's result (the model may
/// correct itself); it never aborts the task.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ToolError {
    /// The model called a tool that does not exist.
    #[error(
        "unknown tool '{0}'; available tools: find_objects, find_regions, objects_in_region, plan_path, list_cached, answer"
    )]
    UnknownTool(String),
    /// The arguments are not a JSON object.
    #[error("arguments of '{tool}' are not a JSON object: {reason}")]
    MalformedArguments {
        /// Tool name.
        tool: String,
        /// What the parser said.
        reason: String,
    },
    /// A required argument is missing.
    #[error("'{tool}' needs the argument '{arg}'")]
    MissingArgument {
        /// Tool name.
        tool: String,
        /// Argument name.
        arg: String,
    },
    /// An argument has the wrong JSON type.
    #[error("argument '{arg}' of '{tool}' must be {expected}")]
    WrongType {
        /// Tool name.
        tool: String,
        /// Argument name.
        arg: String,
        /// The expected type, in words.
        expected: &'static str,
    },
    /// An argument that the tool does not take.
    #[error("'{tool}' takes no argument '{arg}'")]
    UnexpectedArgument {
        /// Tool name.
        tool: String,
        /// Argument name.
        arg: String,
    },
    /// A string argument longer than [`crate::tools::MAX_STRING_LEN`] characters, or an empty one.
    #[error("argument '{arg}' of '{tool}' has {len} characters; it must have 1 to {max}")]
    BadStringLength {
        /// Tool name.
        tool: String,
        /// Argument name.
        arg: String,
        /// Its length in characters.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// An object id that the scene graph does not hold.
    #[error(
        "no object with id '{0}' exists; use an id returned by find_objects or objects_in_region"
    )]
    UnknownObject(String),
    /// A step number outside 1..=steps.
    #[error("step {step} does not exist; the task has steps 1 to {steps}")]
    StepOutOfRange {
        /// The step given.
        step: i64,
        /// Number of steps of the task.
        steps: usize,
    },
    /// A location for `plan_path` that is neither `x,y,z`, an object id, nor a region the scene finds.
    #[error("cannot resolve location '{0}': give 'x,y,z', an object id, or a region name")]
    UnresolvedLocation(String),
    /// The scene graph backend failed.
    #[error("scene graph error: {0}")]
    Scene(String),
}

/// An error of the chat-completions client.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum LlmError {
    /// The request did not complete in time.
    #[error("the chat-completions request timed out")]
    Timeout,
    /// The connection failed (refused, reset, DNS, TLS).
    #[error("transport error: {0}")]
    Transport(String),
    /// The server answered with an HTTP error status.
    #[error("HTTP {status} from the chat-completions server: {body}")]
    Http {
        /// Status code.
        status: u16,
        /// The first part of the response body.
        body: String,
    },
    /// The server's answer is not a chat-completions response.
    #[error("malformed chat-completions response: {0}")]
    MalformedResponse(String),
    /// Every attempt failed with a retryable error.
    #[error("gave up after {attempts} attempts; last error: {last}")]
    RetriesExhausted {
        /// Number of attempts made.
        attempts: u32,
        /// The last error.
        last: Box<LlmError>,
    },
    /// The client is misconfigured (bad URL, missing API key variable that was required).
    #[error("configuration error: {0}")]
    Config(String),
}

impl LlmError {
    /// Whether a new attempt may succeed (timeouts, connection failures, HTTP 408/429/5xx).
    pub fn is_retryable(&self) -> bool {
        match self {
            LlmError::Timeout | LlmError::Transport(_) => true,
            LlmError::Http { status, .. } => *status == 408 || *status == 429 || *status >= 500,
            _ => false,
        }
    }
}

/// Errors of the agent crate outside a single tool call.
#[derive(Debug, Error)]
pub enum AgentError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file does not have the expected layout.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// Predictions and ground truth do not line up.
    #[error("evaluation input mismatch: {0}")]
    Mismatch(String),
}
