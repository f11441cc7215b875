//! Validation of tool calls: every malformed call becomes a typed error, never a panic.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

mod common;

use agent::tools::{MAX_STRING_LEN, ToolCall, parse_call, tool_schemas};
use agent::{ToolError, ToolExecutor};
use common::TestScene;
use proptest::prelude::*;

#[test]
fn valid_calls_parse() {
    assert_eq!(
        parse_call("find_objects", r#"{"query": " stove "}"#),
        Ok(ToolCall::FindObjects {
            query: "stove".into()
        })
    );
    assert_eq!(parse_call("list_cached", ""), Ok(ToolCall::ListCached));
    assert_eq!(parse_call("list_cached", "{}"), Ok(ToolCall::ListCached));
    assert_eq!(
        parse_call("answer", r#"{"step": 2, "object_id": null}"#),
        Ok(ToolCall::Answer {
            step: 2,
            object_id: None
        })
    );
    assert_eq!(
        parse_call("answer", r#"{"step": 1.0, "object_id": "obj-1"}"#),
        Ok(ToolCall::Answer {
            step: 1,
            object_id: Some("obj-1".into())
        })
    );
}

#[test]
fn every_kind_of_bad_call_is_a_typed_error() {
    assert!(
        matches!(parse_call("make_coffee", "{}"), Err(ToolError::UnknownTool(n)) if n == "make_coffee")
    );
    assert!(matches!(
        parse_call("find_objects", r#"{"query": "stove""#),
        Err(ToolError::MalformedArguments { .. })
    ));
    assert!(matches!(
        parse_call("find_objects", r#"["stove"]"#),
        Err(ToolError::MalformedArguments { .. })
    ));
    assert!(matches!(
        parse_call("find_objects", "{}"),
        Err(ToolError::MissingArgument { arg, .. }) if arg == "query"
    ));
    assert!(matches!(
        parse_call("find_objects", r#"{"query": 3}"#),
        Err(ToolError::WrongType { arg, .. }) if arg == "query"
    ));
    assert!(matches!(
        parse_call("find_objects", r#"{"query": "a", "k": 5}"#),
        Err(ToolError::UnexpectedArgument { arg, .. }) if arg == "k"
    ));
    let long = "x".repeat(MAX_STRING_LEN + 1);
    assert!(matches!(
        parse_call("find_regions", &format!(r#"{{"query": "{long}"}}"#)),
        Err(ToolError::BadStringLength { len, .. }) if len == MAX_STRING_LEN + 1
    ));
    assert!(matches!(
        parse_call("find_regions", r#"{"query": "   "}"#),
        Err(ToolError::BadStringLength { len: 0, .. })
    ));
    assert!(matches!(
        parse_call("answer", r#"{"step": "two", "object_id": null}"#),
        Err(ToolError::WrongType { arg, .. }) if arg == "step"
    ));
    assert!(matches!(
        parse_call("answer", r#"{"step": 1.5, "object_id": null}"#),
        Err(ToolError::WrongType { .. })
    ));
    assert!(matches!(
        parse_call("answer", r#"{"step": 1, "object_id": 7}"#),
        Err(ToolError::WrongType { arg, .. }) if arg == "object_id"
    ));
}

#[test]
fn execution_checks_ids_and_steps() {
    let mut scene = TestScene::apartment();
    let mut exec = ToolExecutor::new(&mut scene, 2);
    assert!(matches!(
        exec.call_raw("answer", r#"{"step": 1, "object_id": "obj-99"}"#),
        Err(ToolError::UnknownObject(id)) if id == "obj-99"
    ));
    assert!(matches!(
        exec.call_raw("answer", r#"{"step": 3, "object_id": null}"#),
        Err(ToolError::StepOutOfRange { step: 3, steps: 2 })
    ));
    assert!(matches!(
        exec.call_raw("answer", r#"{"step": 0, "object_id": null}"#),
        Err(ToolError::StepOutOfRange { step: 0, .. })
    ));
    assert!(matches!(
        exec.call_raw("plan_path", r#"{"from": "1,2", "to": "nowhere"}"#),
        Err(ToolError::UnresolvedLocation(_))
    ));
    // A good path between a point, an object id and a region name.
    let v = exec
        .call_raw("plan_path", r#"{"from": "0.5, 0.5, 0", "to": "obj-2"}"#)
        .expect("path");
    assert_eq!(v["status"], "path");
    assert!((v["length_m"].as_f64().unwrap_or(0.0) - (3.5f64.powi(2) + 0.25).sqrt()).abs() < 1e-3);
    let v = exec
        .call_raw("plan_path", r#"{"from": "obj-1", "to": "living room"}"#)
        .expect("path");
    assert_eq!(v["status"], "path");
    let v = exec
        .call_raw("plan_path", r#"{"from": "obj-1", "to": "[500, 0, 0]"}"#)
        .expect("unreachable is a result");
    assert_eq!(v["status"], "unreachable");
    // Nothing was answered by the failed calls.
    assert_eq!(exec.unanswered(), vec![1, 2]);
    exec.call_raw("answer", r#"{"step": 2, "object_id": "obj-1"}"#)
        .expect("answer");
    let (answers, graph) = exec.finish();
    assert_eq!(answers, vec![None, Some("obj-1".to_string())]);
    assert!(graph.objects.contains_key("obj-1") && graph.objects.contains_key("obj-2"));
    assert!(graph.regions.contains_key("reg-living"));
    assert_eq!(graph.paths.len(), 2);
}

#[test]
fn schemas_cover_every_tool_with_required_arguments() {
    let schemas = tool_schemas();
    let names: Vec<&str> = schemas
        .iter()
        .filter_map(|s| s["function"]["name"].as_str())
        .collect();
    assert_eq!(
        names,
        [
            "find_objects",
            "find_regions",
            "objects_in_region",
            "plan_path",
            "list_cached",
            "answer"
        ]
    );
    for s in &schemas {
        let params = &s["function"]["parameters"];
        assert_eq!(params["type"], "object");
        assert_eq!(params["additionalProperties"], false);
        let required = params["required"].as_array().map(Vec::len).unwrap_or(99);
        let props = params["properties"]
            .as_object()
            .map(|o| o.len())
            .unwrap_or(0);
        assert_eq!(required, props);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// Arbitrary names and argument texts never panic, and only well-formed calls are accepted.
    #[test]
    fn arbitrary_calls_never_panic(name in prop::sample::select(vec![
        "find_objects", "find_regions", "objects_in_region", "plan_path", "list_cached", "answer", "rm"]),
        args in ".{0,80}") {
        let mut scene = TestScene::apartment();
        let mut exec = ToolExecutor::new(&mut scene, 3);
        let _ = exec.call_raw(name, &args);
        if let Ok(call) = parse_call(name, &args) {
            prop_assert!(name != "rm");
            let v: serde_json::Value = serde_json::from_str(args.trim()).unwrap_or(serde_json::json!({}));
            prop_assert!(v.is_object() || args.trim().is_empty() || v.is_null(), "{call:?} from {args}");
        }
    }
}
