//! A deterministic agent with no language model, so that task grounding can be evaluated offline.
//!
//! For each step it extracts noun phrases with a small lexicon (action verbs, articles, pronouns and
//! particles are dropped; the text is cut into chunks at prepositions; "of" stays inside a phrase so
//! "pile of clothes" survives), then grounds the step:
//! 1. the step's object phrases in order (direct object first, then prepositional objects);
//! 2. a phrase after "in"/"inside" is taken as a region: the object is looked up with
//!    `objects_in_region` first, then anywhere, preferring objects inside the region;
//! 3. a phrase that is "not present" is retried by its head noun (its last word): "dining table" ->
//!    "table";
//! 4. the best-scoring instance is the answer; if nothing is found the answer is "none".
//!
//! Every call goes through the same [`ToolExecutor`] as the LLM agent's, so validation, the task's scene
//! graph and the transcript are identical in form.

use std::time::Instant;

use serde_json::{Value, json};

use crate::llm::{ChatMessage, FunctionCall, Role, ToolCallMessage};
use crate::run::{StopReason, Task, TaskOutcome, TranscriptEntry};
use crate::scene::SceneGraph;
use crate::tools::ToolExecutor;

const VERBS: &[&str] = &[
    "go", "walk", "move", "head", "navigate", "approach", "open", "close", "shut", "take", "grab",
    "pick", "get", "bring", "fetch", "carry", "put", "place", "set", "turn", "switch", "find",
    "locate", "look", "use", "wash", "clean", "wipe", "sit", "lie", "throw", "push", "pull",
    "press", "hang", "fill", "pour", "cut", "cook", "heat", "watch", "read", "drop", "leave",
    "return", "check", "plug", "unplug", "store", "remove", "water", "feed", "fold", "type",
    "play", "grab", "lift", "lower", "start", "stop", "boil", "make",
];

const STOPWORDS: &[&str] = &[
    "the", "a", "an", "me", "my", "your", "our", "it", "them", "this", "that", "these", "those",
    "then", "and", "please", "up", "down", "off", "some", "there", "here", "again", "now", "first",
    "next", "finally", "also", "its", "their", "one", "is", "are", "be", "you", "i", "we", "all",
    "back", "away", "over", "out",
];

const PREPOSITIONS: &[&str] = &[
    "in", "inside", "on", "onto", "into", "at", "to", "from", "near", "beside", "by", "under",
    "with", "behind", "above", "below", "for", "toward", "towards", "across", "through", "around",
    "between", "against",
];

/// Phrases of one step.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct StepPhrases {
    /// Object phrases in priority order.
    pub objects: Vec<String>,
    /// A region phrase ("in the kitchen"), if any.
    pub region: Option<String>,
}

/// Extracts the object and region phrases of a step (see the module doc).
pub fn parse_step(text: &str) -> StepPhrases {
    let clean: String = text
        .to_lowercase()
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' {
                c
            } else {
                ' '
            }
        })
        .collect();
    let mut chunks: Vec<(Option<&str>, Vec<&str>)> = vec![(None, Vec::new())];
    for w in clean.split_whitespace() {
        if PREPOSITIONS.contains(&w) {
            chunks.push((Some(w), Vec::new()));
        } else if let Some(last) = chunks.last_mut() {
            last.1.push(w);
        }
    }
    let mut out = StepPhrases::default();
    let mut region_chunks = Vec::new();
    for (prep, words) in chunks {
        let kept: Vec<&str> = words
            .into_iter()
            .filter(|w| !VERBS.contains(w) && !STOPWORDS.contains(w))
            .collect();
        // Leading/trailing "of" cannot stand alone.
        let phrase = kept.join(" ");
        let phrase = phrase
            .trim_start_matches("of ")
            .trim_end_matches(" of")
            .to_string();
        if phrase.is_empty() || phrase == "of" {
            continue;
        }
        if matches!(prep, Some("in") | Some("inside")) && out.region.is_none() {
            out.region = Some(phrase.clone());
            region_chunks.push(phrase);
        } else {
            out.objects.push(phrase);
        }
    }
    // A region phrase may also be the object itself ("put it in the sink").
    out.objects.extend(region_chunks);
    out
}

/// The offline baseline agent.
#[derive(Debug, Clone, Default)]
pub struct BaselineAgent;

impl BaselineAgent {
    /// Runs one task.
    pub fn run<S: SceneGraph + ?Sized>(&self, task: &Task, scene: &mut S) -> TaskOutcome {
        let start = Instant::now();
        let mut rec = Recorder {
            exec: ToolExecutor::new(scene, task.steps.len()),
            transcript: vec![TranscriptEntry {
                t_s: 0.0,
                message: ChatMessage::user(crate::run::task_prompt(task)),
            }],
            start,
            calls: 0,
            errors: 0,
        };
        for (i, step) in task.steps.iter().enumerate() {
            let phrases = parse_step(step);
            let answer = ground(&mut rec, &phrases);
            rec.call("answer", json!({"step": i + 1, "object_id": answer}));
        }
        let (calls, errors) = (rec.calls, rec.errors);
        let transcript = rec.transcript;
        let (answers, graph) = rec.exec.finish();
        TaskOutcome {
            task_id: task.id.clone(),
            answers,
            stop: StopReason::Finished,
            graph,
            turns: 0,
            tool_calls: calls,
            tool_errors: errors,
            transcript,
        }
    }
}

fn ground<S: SceneGraph + ?Sized>(
    rec: &mut Recorder<'_, S>,
    phrases: &StepPhrases,
) -> Option<String> {
    for phrase in &phrases.objects {
        if Some(phrase) == phrases.region.as_ref() && phrases.objects.len() > 1 {
            // The region phrase is a last resort as an object.
            continue;
        }
        if let Some(id) = ground_phrase(rec, phrase, phrases.region.as_deref()) {
            return Some(id);
        }
    }
    if let Some(r) = &phrases.region {
        return ground_phrase(rec, r, None);
    }
    None
}

fn ground_phrase<S: SceneGraph + ?Sized>(
    rec: &mut Recorder<'_, S>,
    phrase: &str,
    region: Option<&str>,
) -> Option<String> {
    let mut candidates = vec![phrase.to_string()];
    if let Some(head) = phrase.rsplit(' ').next().filter(|h| *h != phrase) {
        candidates.push(head.to_string());
    }
    for q in candidates {
        if let Some(r) = region.filter(|r| *r != q) {
            let v = rec.call(
                "objects_in_region",
                json!({"object_query": q, "region_query": r}),
            );
            if let Some(id) = best_object(&v) {
                return Some(id);
            }
        }
        let v = rec.call("find_objects", json!({ "query": q }));
        if let Some(id) = best_object(&v) {
            return Some(id);
        }
    }
    None
}

fn best_object(v: &Value) -> Option<String> {
    v.get("objects")?
        .as_array()?
        .iter()
        .filter_map(|o| Some((o.get("score")?.as_f64()?, o.get("id")?.as_str()?)))
        .fold(None::<(f64, &str)>, |best, (s, id)| match best {
            Some((bs, _)) if bs >= s => best,
            _ => Some((s, id)),
        })
        .map(|(_, id)| id.to_string())
}

struct Recorder<'a, S: SceneGraph + ?Sized> {
    exec: ToolExecutor<'a, S>,
    transcript: Vec<TranscriptEntry>,
    start: Instant,
    calls: usize,
    errors: usize,
}

impl<S: SceneGraph + ?Sized> Recorder<'_, S> {
    fn call(&mut self, name: &str, args: Value) -> Value {
        self.calls += 1;
        let id = format!("call_{}", self.calls);
        let arguments = args.to_string();
        let t_s = self.start.elapsed().as_secs_f64();
        self.transcript.push(TranscriptEntry {
            t_s,
            message: ChatMessage {
                role: Role::Assistant,
                content: None,
                tool_calls: vec![ToolCallMessage {
                    id: id.clone(),
                    kind: "function".to_string(),
                    function: FunctionCall {
                        name: name.to_string(),
                        arguments: arguments.clone(),
                    },
                }],
                tool_call_id: None,
            },
        });
        let result = match self.exec.call_raw(name, &arguments) {
            Ok(v) => v,
            Err(e) => {
                self.errors += 1;
                json!({"error": e.to_string()})
            }
        };
        self.transcript.push(TranscriptEntry {
            t_s: self.start.elapsed().as_secs_f64(),
            message: ChatMessage::tool_result(id, result.to_string()),
        });
        result
    }
}
