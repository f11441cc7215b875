//! The offline baseline agent: grounding, "not present", the task graph, and SG3D metrics.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

mod common;

use agent::scene::SceneGraph;
use agent::sg3d::{Sg3dStep, Sg3dTask, evaluate, parse_sg3d, read_sg3d, write_sg3d};
use agent::{BaselineAgent, Task, parse_step};
use common::TestScene;

#[test]
fn step_phrases() {
    let p = parse_step("Turn off the stove.");
    assert_eq!(p.objects, vec!["stove"]);
    assert_eq!(p.region, None);
    let p = parse_step("Bring me the towel in the kitchen");
    assert_eq!(p.objects[0], "towel");
    assert_eq!(p.region.as_deref(), Some("kitchen"));
    let p = parse_step("put it on the dining table");
    assert_eq!(p.objects, vec!["dining table"]);
    let p = parse_step("pick up the pile of clothes");
    assert_eq!(p.objects, vec!["pile of clothes"]);
    let p = parse_step("put it in the sink");
    assert_eq!(p.objects, vec!["sink"]);
    assert_eq!(p.region.as_deref(), Some("sink"));
}

fn task(id: &str, steps: &[&str]) -> Task {
    Task {
        id: id.into(),
        description: steps.join("; "),
        steps: steps.iter().map(|s| s.to_string()).collect(),
    }
}

#[test]
fn grounds_steps_prefers_region_and_answers_none_for_absent() {
    let mut scene = TestScene::apartment();
    let t = task(
        "t1",
        &[
            "open the fridge",
            "take the milk",
            "put it on the dining table",
            "bring me the towel in the bathroom",
            "turn on the television",
        ],
    );
    let out = BaselineAgent.run(&t, &mut scene);
    assert_eq!(
        out.answers,
        vec![
            Some("obj-2".to_string()),
            Some("obj-3".to_string()),
            Some("obj-7".to_string()),
            Some("obj-5".to_string()), // the bathroom towel, not the kitchen one
            None,                      // no television: "none" after querying
        ]
    );
    assert!(
        out.graph.absent.contains("television"),
        "{:?}",
        out.graph.absent
    );
    // Every step was answered through the answer tool, and no call failed validation.
    assert_eq!(out.tool_errors, 0);
    assert!(out.transcript.len() > 2 * t.steps.len());
}

#[test]
fn task_graph_holds_exactly_what_was_queried() {
    let mut scene = TestScene::apartment();
    let t = task(
        "t2",
        &["turn off the stove", "take the towel in the kitchen"],
    );
    let out = BaselineAgent.run(&t, &mut scene);
    assert_eq!(
        out.answers,
        vec![Some("obj-1".to_string()), Some("obj-4".to_string())]
    );
    let ids: Vec<&str> = out.graph.objects.keys().map(String::as_str).collect();
    // The stove and the kitchen towel: the region filter dropped the bathroom towel.
    assert_eq!(ids, vec!["obj-1", "obj-4"]);
    let regions: Vec<&str> = out.graph.regions.keys().map(String::as_str).collect();
    assert_eq!(regions, vec!["reg-kitchen"]);
    // The backend's cache holds the same queries and nothing else.
    let cached: Vec<String> = scene.list_cached().into_iter().map(|c| c.query).collect();
    assert_eq!(cached, vec!["stove", "towel", "kitchen"]);
    assert!(out.graph.object_queries.iter().all(|q| cached.contains(q)));
}

#[test]
fn sg3d_reader_and_metrics() {
    let json = r#"[
      {"scan_id": "apt0", "task_description": "breakfast",
       "action_steps": [{"action": "open the fridge", "target_id": 2, "label": "fridge"},
                        {"action": "take the milk", "target_id": "3", "label": "milk"},
                        {"action": "turn on the television", "target_id": null}]},
      {"scan_id": "apt0", "task_description": "clean",
       "action_steps": [{"action": "take the towel in the bathroom", "target_id": 5},
                        {"action": "wash the lamp", "target_id": -1}]}
    ]"#;
    let tasks = parse_sg3d(json).expect("parse");
    assert_eq!(tasks.len(), 2);
    assert_eq!(tasks[0].action_steps[0].target_id.as_deref(), Some("2"));
    assert_eq!(tasks[0].action_steps[2].target_id, None);
    assert_eq!(tasks[1].action_steps[1].target_id, None);
    // Round trip through a file.
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("tasks.json");
    write_sg3d(&path, &tasks).expect("write");
    assert_eq!(read_sg3d(&path).expect("read"), tasks);
    // Truncated file: a clear error naming the file.
    std::fs::write(&path, &json[..40]).expect("write");
    let err = read_sg3d(&path).expect_err("truncated");
    assert!(err.to_string().contains("tasks.json"), "{err}");

    // Ground with the baseline; map our ids "obj-N" to the GT ids "N".
    let mut scene = TestScene::apartment();
    let preds: Vec<Vec<Option<String>>> = tasks
        .iter()
        .enumerate()
        .map(|(k, t)| {
            BaselineAgent
                .run(&t.to_task(format!("{k}")), &mut scene)
                .answers
                .into_iter()
                .map(|a| a.map(|id| id.trim_start_matches("obj-").to_string()))
                .collect()
        })
        .collect();
    let s = evaluate(&tasks, &preds).expect("eval");
    // Task 1: all three right (fridge, milk, none). Task 2: towel right; the lamp exists but the GT
    // says absent, so step 2 is wrong: 4/5 steps, 1/2 tasks.
    assert_eq!(
        (s.steps, s.steps_correct, s.tasks, s.tasks_correct),
        (5, 4, 2, 1)
    );
    assert!((s.s_acc - 0.8).abs() < 1e-12 && (s.t_acc - 0.5).abs() < 1e-12);
    assert!(evaluate(&tasks, &preds[..1]).is_err());
    let short = vec![preds[0].clone(), vec![None]];
    assert!(evaluate(&tasks, &short).is_err());
    let _ = Sg3dTask {
        scan_id: String::new(),
        task_description: String::new(),
        action_steps: vec![Sg3dStep {
            action: String::new(),
            target_id: None,
            label: None,
        }],
    };
}
