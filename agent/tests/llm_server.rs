//! The LLM agent against a local chat-completions server on 127.0.0.1 that plays scripted answers:
//! the full tool loop, malformed tool arguments, an unknown tool, timeouts, HTTP 500 and a malformed
//! response are each survived with a clear result.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

use agent::llm::{ChatBackend, ChatMessage, Role};
use agent::{Limits, LlmAgent, OpenAiClient, OpenAiConfig, StopReason, Task};
use common::TestScene;
use serde_json::{Value, json};

#[derive(Clone)]
enum Reply {
    /// 200 with a completion whose message calls these tools: (name, arguments text).
    Calls(Vec<(&'static str, String)>),
    /// 200 with a plain text answer (no tool calls).
    Text(&'static str),
    /// An HTTP error status.
    Status(u16),
    /// Wait this long, then answer with the inner reply.
    Delay(Duration, Box<Reply>),
    /// 200 with this raw body.
    Raw(&'static str),
}

struct Request {
    headers: Vec<String>,
    body: Value,
}

struct Server {
    url: String,
    requests: Arc<Mutex<Vec<Request>>>,
}

/// Serves the replies in order, one per request (the last one repeats).
fn serve(replies: Vec<Reply>) -> Server {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind loopback");
    let url = format!("http://{}/v1", listener.local_addr().expect("addr"));
    let requests = Arc::new(Mutex::new(Vec::new()));
    let log = Arc::clone(&requests);
    thread::spawn(move || {
        let mut k = 0usize;
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { break };
            let mut reader = BufReader::new(stream.try_clone().expect("clone"));
            let mut headers = Vec::new();
            let mut len = 0usize;
            loop {
                let mut line = String::new();
                if reader.read_line(&mut line).unwrap_or(0) == 0 {
                    break;
                }
                let line = line.trim_end().to_string();
                if line.is_empty() {
                    break;
                }
                if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                    len = v.trim().parse().unwrap_or(0);
                }
                headers.push(line);
            }
            let mut body = vec![0u8; len];
            if reader.read_exact(&mut body).is_err() {
                continue;
            }
            let body: Value = serde_json::from_slice(&body).unwrap_or(Value::Null);
            log.lock().expect("lock").push(Request { headers, body });
            let reply = replies[k.min(replies.len() - 1)].clone();
            k += 1;
            thread::spawn(move || respond(&mut stream, reply));
        }
    });
    Server { url, requests }
}

fn respond(stream: &mut std::net::TcpStream, reply: Reply) {
    let (status, body) = match reply {
        Reply::Delay(d, inner) => {
            thread::sleep(d);
            return respond(stream, *inner);
        }
        Reply::Status(s) => (s, r#"{"error": {"message": "internal error"}}"#.to_string()),
        Reply::Raw(b) => (200, b.to_string()),
        Reply::Text(t) => (200, completion(json!({"role": "assistant", "content": t}))),
        Reply::Calls(calls) => {
            let tool_calls: Vec<Value> = calls
                .iter()
                .enumerate()
                .map(|(i, (name, args))| {
                    json!({"id": format!("c{i}"), "type": "function",
                           "function": {"name": name, "arguments": args}})
                })
                .collect();
            (
                200,
                completion(json!({"role": "assistant", "content": null, "tool_calls": tool_calls})),
            )
        }
    };
    let text = format!(
        "HTTP/1.1 {status} X\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(text.as_bytes());
    let _ = stream.flush();
}

fn completion(message: Value) -> String {
    json!({"id": "x", "object": "chat.completion",
           "choices": [{"index": 0, "message": message, "finish_reason": "tool_calls"}]})
    .to_string()
}

fn client(url: &str, timeout_ms: u64, retries: u32) -> OpenAiClient {
    OpenAiClient::new(OpenAiConfig {
        base_url: url.to_string(),
        model: "scripted".to_string(),
        // Cargo sets this variable for test processes: it stands in for a secret key.
        api_key_env: "CARGO_MANIFEST_DIR".to_string(),
        timeout: Duration::from_millis(timeout_ms),
        max_retries: retries,
        backoff: Duration::from_millis(10),
        temperature: 0.0,
    })
    .expect("client")
}

fn stove_task() -> Task {
    Task {
        id: "t".into(),
        description: "cooking".into(),
        steps: vec!["turn off the stove".into()],
    }
}

fn tool_messages(req: &Request) -> Vec<String> {
    req.body["messages"]
        .as_array()
        .map(|m| {
            m.iter()
                .filter(|m| m["role"] == "tool")
                .filter_map(|m| m["content"].as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn full_tool_loop_and_key_handling() {
    let server = serve(vec![
        Reply::Calls(vec![("find_objects", r#"{"query": "stove"}"#.into())]),
        Reply::Calls(vec![(
            "answer",
            r#"{"step": 1, "object_id": "obj-1"}"#.into(),
        )]),
    ]);
    let mut scene = TestScene::apartment();
    let c = client(&server.url, 5000, 0);
    let key = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it");
    assert!(
        !format!("{c:?}").contains(&key),
        "the key must not show in Debug"
    );
    let mut agent = LlmAgent::new(c, Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(out.answers, vec![Some("obj-1".to_string())]);
    assert_eq!((out.turns, out.tool_calls, out.tool_errors), (2, 2, 0));
    let reqs = server.requests.lock().expect("lock");
    assert_eq!(reqs.len(), 2);
    let auth = format!("authorization: bearer {}", key.to_ascii_lowercase());
    assert!(
        reqs[0]
            .headers
            .iter()
            .any(|h| h.to_ascii_lowercase() == auth)
    );
    assert_eq!(reqs[0].body["model"], "scripted");
    assert_eq!(reqs[0].body["tools"].as_array().map(Vec::len), Some(6));
    let results = tool_messages(&reqs[1]);
    assert!(
        results[0].contains("\"found\"") && results[0].contains("obj-1"),
        "{results:?}"
    );
    // The saved transcript has the whole conversation and no key.
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("t.json");
    out.save(&path).expect("save");
    let text = std::fs::read_to_string(&path).expect("read");
    assert!(!text.contains(&key));
    assert_eq!(out.transcript.len(), 2 + 2 + 2);
    assert_eq!(out.graph.objects.keys().collect::<Vec<_>>(), vec!["obj-1"]);
}

#[test]
fn malformed_arguments_and_unknown_tool_go_back_to_the_model() {
    let server = serve(vec![
        Reply::Calls(vec![
            ("find_objects", r#"{"query": "stove""#.into()),
            ("teleport", r#"{"to": "kitchen"}"#.into()),
        ]),
        Reply::Calls(vec![("find_objects", r#"{"query": "stove"}"#.into())]),
        Reply::Calls(vec![(
            "answer",
            r#"{"step": 1, "object_id": "obj-1"}"#.into(),
        )]),
    ]);
    let mut scene = TestScene::apartment();
    let mut agent = LlmAgent::new(client(&server.url, 5000, 0), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(out.answers, vec![Some("obj-1".to_string())]);
    assert_eq!(out.tool_errors, 2);
    let reqs = server.requests.lock().expect("lock");
    let results = tool_messages(&reqs[1]);
    assert!(results[0].contains("not a JSON object"), "{results:?}");
    assert!(
        results[1].contains("unknown tool 'teleport'"),
        "{results:?}"
    );
}

#[test]
fn arguments_as_object_are_accepted() {
    let server = serve(vec![Reply::Raw(
        r#"{"choices":[{"message":{"role":"assistant","tool_calls":[{"id":"a","type":"function",
        "function":{"name":"answer","arguments":{"step":1,"object_id":null}}}]}}]}"#,
    )]);
    let mut scene = TestScene::apartment();
    let mut agent = LlmAgent::new(client(&server.url, 5000, 0), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(out.answers, vec![None]);
    assert_eq!(out.tool_errors, 0);
}

#[test]
fn timeout_is_retried_then_reported() {
    // First attempt is too slow, the retry succeeds.
    let slow = Reply::Delay(Duration::from_millis(1500), Box::new(Reply::Text("late")));
    let server = serve(vec![
        slow.clone(),
        Reply::Calls(vec![("answer", r#"{"step": 1, "object_id": null}"#.into())]),
    ]);
    let mut c = client(&server.url, 300, 2);
    let r = c
        .chat(&[ChatMessage::user("hi")], &[])
        .expect("retry succeeds");
    assert_eq!(r.message.role, Role::Assistant);
    assert_eq!(c.attempts(), 2);
    // Always too slow: the agent ends the task with a clear reason, no panic.
    let server = serve(vec![slow]);
    let mut scene = TestScene::apartment();
    let mut agent = LlmAgent::new(client(&server.url, 200, 1), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    match &out.stop {
        StopReason::Llm(msg) => assert!(
            msg.contains("timed out") && msg.contains("2 attempts"),
            "{msg}"
        ),
        other => panic!("expected an LLM error, got {other:?}"),
    }
    assert_eq!(out.answers, vec![None]);
}

#[test]
fn http_500_is_retried_and_then_reported() {
    let server = serve(vec![
        Reply::Status(500),
        Reply::Calls(vec![(
            "answer",
            r#"{"step": 1, "object_id": "obj-1"}"#.into(),
        )]),
    ]);
    let mut scene = TestScene::apartment();
    let mut agent = LlmAgent::new(client(&server.url, 5000, 3), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(agent.backend().attempts(), 2);

    let server = serve(vec![Reply::Status(500)]);
    let mut agent = LlmAgent::new(client(&server.url, 5000, 2), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    match &out.stop {
        StopReason::Llm(msg) => assert!(
            msg.contains("HTTP 500") && msg.contains("3 attempts"),
            "{msg}"
        ),
        other => panic!("expected an LLM error, got {other:?}"),
    }
    // A 400 is not retried.
    let server = serve(vec![Reply::Status(400)]);
    let mut agent = LlmAgent::new(client(&server.url, 5000, 2), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert!(matches!(&out.stop, StopReason::Llm(m) if m.contains("HTTP 400")));
    assert_eq!(agent.backend().attempts(), 1);
}

#[test]
fn malformed_response_body_is_a_clear_error() {
    let server = serve(vec![Reply::Raw("this is not json")]);
    let mut scene = TestScene::apartment();
    let mut agent = LlmAgent::new(client(&server.url, 5000, 2), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert!(
        matches!(&out.stop, StopReason::Llm(m) if m.contains("malformed")),
        "{:?}",
        out.stop
    );
    assert_eq!(agent.backend().attempts(), 1);
}

#[test]
fn limits_bound_a_looping_model() {
    let server = serve(vec![Reply::Calls(vec![(
        "find_objects",
        r#"{"query": "stove"}"#.into(),
    )])]);
    let mut scene = TestScene::apartment();
    let limits = Limits {
        max_turns: 50,
        max_tool_calls: 3,
        max_time: Duration::from_secs(30),
    };
    let mut agent = LlmAgent::new(client(&server.url, 5000, 0), limits);
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::MaxToolCalls);
    assert_eq!(out.tool_calls, 3);
    let limits = Limits {
        max_turns: 2,
        max_tool_calls: 100,
        max_time: Duration::from_secs(30),
    };
    let mut agent = LlmAgent::new(client(&server.url, 5000, 0), limits);
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::MaxTurns);
    assert_eq!(out.turns, 2);
    // A model that stops talking ends the task; unanswered steps are None.
    let server = serve(vec![Reply::Text("I am done.")]);
    let mut agent = LlmAgent::new(client(&server.url, 5000, 0), Limits::default());
    let out = agent.run(&stove_task(), &mut scene);
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(out.answers, vec![None]);
}

#[test]
fn bad_base_url_is_a_config_error() {
    let err = OpenAiClient::new(OpenAiConfig {
        base_url: "ftp://x".into(),
        ..OpenAiConfig::default()
    })
    .expect_err("bad url");
    assert!(err.to_string().contains("base_url"));
}
