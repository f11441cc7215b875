//! An OpenAI-compatible chat-completions client with tool calling.
//!
//! Works with hosted endpoints and local servers (llama.cpp `server`, vLLM, Ollama's `/v1`): `POST
//! {base_url}/chat/completions` with `model`, `messages`, `tools` and `tool_choice: "auto"`. The API key
//! is read from an environment variable at construction and is never logged, serialized or printed (its
//! `Debug` is redacted). Transient failures (timeouts, connection errors, HTTP 408/429/5xx) are retried
//! with exponential backoff; other errors are returned at once. Streaming is not used.

use std::fmt;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::error::LlmError;

/// Role of a chat message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// System prompt.
    System,
    /// User turn.
    User,
    /// Model turn.
    Assistant,
    /// A tool's result.
    Tool,
}

/// The function part of a tool call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FunctionCall {
    /// Tool name.
    pub name: String,
    /// Arguments as the model wrote them (a JSON text that may be malformed).
    #[serde(deserialize_with = "arguments_text")]
    pub arguments: String,
}

/// Some servers send `arguments` as a JSON object instead of a string: accept both.
fn arguments_text<'de, D: serde::Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    let v = Value::deserialize(d)?;
    Ok(match v {
        Value::String(s) => s,
        Value::Null => String::new(),
        other => other.to_string(),
    })
}

/// A tool call requested by the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToolCallMessage {
    /// Call id, echoed in the tool result.
    #[serde(default)]
    pub id: String,
    /// Always `function`.
    #[serde(rename = "type", default = "function_kind")]
    pub kind: String,
    /// The call.
    pub function: FunctionCall,
}

fn function_kind() -> String {
    "function".to_string()
}

/// One chat message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatMessage {
    /// Who speaks.
    pub role: Role,
    /// Text (may be absent on an assistant turn that only calls tools).
    #[serde(default)]
    pub content: Option<String>,
    /// Tool calls of an assistant turn.
    #[serde(
        default,
        skip_serializing_if = "Vec::is_empty",
        deserialize_with = "null_as_empty"
    )]
    pub tool_calls: Vec<ToolCallMessage>,
    /// For a tool result: the id of the call it answers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_call_id: Option<String>,
}

fn null_as_empty<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<ToolCallMessage>, D::Error> {
    Ok(Option::<Vec<ToolCallMessage>>::deserialize(d)?.unwrap_or_default())
}

impl ChatMessage {
    /// A system message.
    pub fn system(text: impl Into<String>) -> Self {
        Self::text(Role::System, text)
    }
    /// A user message.
    pub fn user(text: impl Into<String>) -> Self {
        Self::text(Role::User, text)
    }
    /// A tool result for call `id`.
    pub fn tool_result(id: impl Into<String>, content: impl Into<String>) -> Self {
        Self {
            role: Role::Tool,
            content: Some(content.into()),
            tool_calls: Vec::new(),
            tool_call_id: Some(id.into()),
        }
    }
    fn text(role: Role, text: impl Into<String>) -> Self {
        Self {
            role,
            content: Some(text.into()),
            tool_calls: Vec::new(),
            tool_call_id: None,
        }
    }
}

/// One model answer.
#[derive(Debug, Clone, PartialEq)]
pub struct ChatResponse {
    /// The assistant message.
    pub message: ChatMessage,
    /// `stop`, `tool_calls`, `length`, ... as the server says.
    pub finish_reason: Option<String>,
}

/// Anything that answers a chat with tools: the HTTP client, or a scripted stand-in in tests.
pub trait ChatBackend {
    /// One round trip.
    fn chat(&mut self, messages: &[ChatMessage], tools: &[Value])
    -> Result<ChatResponse, LlmError>;
}

/// An API key that never shows in logs.
#[derive(Clone)]
pub struct ApiKey(String);

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(<redacted>)")
    }
}

/// Settings of [`OpenAiClient`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpenAiConfig {
    /// Base URL up to and including `/v1` (default `http://127.0.0.1:8080/v1`, llama.cpp's server).
    pub base_url: String,
    /// Model name.
    pub model: String,
    /// Name of the environment variable that holds the API key (default `OPENAI_API_KEY`). Unset or
    /// empty: no `Authorization` header (local servers).
    pub api_key_env: String,
    /// Time limit of one request, including reading the answer (default 60 s).
    pub timeout: Duration,
    /// Attempts after the first for retryable errors (default 3).
    pub max_retries: u32,
    /// Wait before the first retry; doubles each retry (default 500 ms).
    pub backoff: Duration,
    /// Sampling temperature (default 0: deterministic tool use).
    pub temperature: f32,
}

impl Default for OpenAiConfig {
    fn default() -> Self {
        Self {
            base_url: "http://127.0.0.1:8080/v1".to_string(),
            model: "default".to_string(),
            api_key_env: "OPENAI_API_KEY".to_string(),
            timeout: Duration::from_secs(60),
            max_retries: 3,
            backoff: Duration::from_millis(500),
            temperature: 0.0,
        }
    }
}

/// Blocking chat-completions client.
pub struct OpenAiClient {
    config: OpenAiConfig,
    key: Option<ApiKey>,
    http: ureq::Agent,
    attempts: u64,
}

impl fmt::Debug for OpenAiClient {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OpenAiClient")
            .field("config", &self.config)
            .field("key", &self.key)
            .finish()
    }
}

impl OpenAiClient {
    /// A client; reads the key from `config.api_key_env` now.
    pub fn new(config: OpenAiConfig) -> Result<Self, LlmError> {
        if !(config.base_url.starts_with("http://") || config.base_url.starts_with("https://")) {
            return Err(LlmError::Config(format!(
                "base_url must start with http:// or https://, got '{}'",
                config.base_url
            )));
        }
        #[cfg(not(feature = "tls"))]
        if config.base_url.starts_with("https://") {
            return Err(LlmError::Config(
                "https:// needs the agent crate's `tls` feature".to_string(),
            ));
        }
        let key = std::env::var(&config.api_key_env)
            .ok()
            .filter(|k| !k.trim().is_empty())
            .map(|k| ApiKey(k.trim().to_string()));
        let builder = ureq::Agent::config_builder()
            .timeout_global(Some(config.timeout))
            .http_status_as_error(false);
        // rustls with the `ring` provider: aws-lc-rs (rustls' default) needs cmake and a long C build.
        // ring lacks the post-quantum key exchange, hence the deprecation note that is silenced here.
        #[cfg(feature = "tls")]
        #[allow(deprecated)]
        let builder = builder.tls_config(
            ureq::tls::TlsConfig::builder()
                .provider(ureq::tls::TlsProvider::Rustls)
                .unversioned_rustls_crypto_provider(std::sync::Arc::new(
                    rustls::crypto::ring::default_provider(),
                ))
                .build(),
        );
        let http: ureq::Agent = builder.build().into();
        Ok(Self {
            config,
            key,
            http,
            attempts: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &OpenAiConfig {
        &self.config
    }

    /// HTTP requests made so far, retries included.
    pub fn attempts(&self) -> u64 {
        self.attempts
    }

    fn once(&mut self, body: &Value) -> Result<ChatResponse, LlmError> {
        self.attempts += 1;
        let url = format!(
            "{}/chat/completions",
            self.config.base_url.trim_end_matches('/')
        );
        let mut req = self
            .http
            .post(&url)
            .header("Content-Type", "application/json");
        if let Some(k) = &self.key {
            req = req.header("Authorization", format!("Bearer {}", k.0));
        }
        let text = body.to_string();
        let mut resp = req.send(text.as_bytes()).map_err(map_ureq)?;
        let status = resp.status().as_u16();
        let body = resp.body_mut().read_to_string().map_err(map_ureq)?;
        if !(200..300).contains(&status) {
            return Err(LlmError::Http {
                status,
                body: body.chars().take(300).collect(),
            });
        }
        parse_response(&body)
    }
}

fn map_ureq(e: ureq::Error) -> LlmError {
    match e {
        ureq::Error::Timeout(_) => LlmError::Timeout,
        ureq::Error::Io(io) if io.kind() == std::io::ErrorKind::TimedOut => LlmError::Timeout,
        ureq::Error::StatusCode(s) => LlmError::Http {
            status: s,
            body: String::new(),
        },
        other => LlmError::Transport(other.to_string()),
    }
}

/// Parses a chat-completions response body.
pub fn parse_response(body: &str) -> Result<ChatResponse, LlmError> {
    #[derive(Deserialize)]
    struct Choice {
        message: ChatMessage,
        #[serde(default)]
        finish_reason: Option<String>,
    }
    #[derive(Deserialize)]
    struct Completion {
        choices: Vec<Choice>,
    }
    let c: Completion = serde_json::from_str(body)
        .map_err(|e| LlmError::MalformedResponse(format!("{e} (body starts: {:.120})", body)))?;
    let choice = c
        .choices
        .into_iter()
        .next()
        .ok_or_else(|| LlmError::MalformedResponse("no choices".to_string()))?;
    Ok(ChatResponse {
        message: choice.message,
        finish_reason: choice.finish_reason,
    })
}

impl ChatBackend for OpenAiClient {
    fn chat(
        &mut self,
        messages: &[ChatMessage],
        tools: &[Value],
    ) -> Result<ChatResponse, LlmError> {
        let mut body = json!({
            "model": self.config.model,
            "messages": messages,
            "temperature": self.config.temperature,
        });
        if !tools.is_empty() {
            body["tools"] = Value::Array(tools.to_vec());
            body["tool_choice"] = Value::String("auto".to_string());
        }
        let mut wait = self.config.backoff;
        let mut attempt = 0u32;
        loop {
            match self.once(&body) {
                Ok(r) => return Ok(r),
                Err(e) if e.is_retryable() && attempt < self.config.max_retries => {
                    attempt += 1;
                    std::thread::sleep(wait);
                    wait = wait.saturating_mul(2);
                }
                Err(e) if e.is_retryable() => {
                    return Err(LlmError::RetriesExhausted {
                        attempts: attempt + 1,
                        last: Box::new(e),
                    });
                }
                Err(e) => return Err(e),
            }
        }
    }
}
