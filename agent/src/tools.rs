//! The agent's tools: JSON schemas, validation of every call, and execution against a [`SceneGraph`].
//!
//! One table ([`TOOLS`]) is the single source of truth: the JSON schemas sent to the model and the
//! validation of the model's calls are both derived from it, so they cannot disagree. Every call goes
//! through [`parse_call`]; an unknown tool, malformed JSON, a missing, extra or wrong-typed argument, a
//! string that is empty or longer than [`MAX_STRING_LEN`], or an unknown object id becomes a
//! [`ToolError`] that is returned to the model as the tool's result, never a crash.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use crate::error::ToolError;
use crate::scene::{
    Location, ObjectInfo, ObjectsResult, PathInfo, PathResult, Point3, RegionInfo, SceneGraph,
};

/// Longest string argument accepted, in characters. Queries are short noun phrases; anything longer is
/// a model that lost its way (or an injection attempt) and is refused.
pub const MAX_STRING_LEN: usize = 200;

/// Type of a tool argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArgType {
    /// A non-empty string of at most [`MAX_STRING_LEN`] characters.
    String,
    /// An integer.
    Integer,
    /// A string or JSON `null`.
    StringOrNull,
}

/// One argument of a tool.
#[derive(Debug, Clone, Copy)]
pub struct ArgSpec {
    /// Name.
    pub name: &'static str,
    /// Type.
    pub ty: ArgType,
    /// Description shown to the model.
    pub description: &'static str,
}

/// One tool.
#[derive(Debug, Clone, Copy)]
pub struct ToolSpec {
    /// Name.
    pub name: &'static str,
    /// Description shown to the model.
    pub description: &'static str,
    /// Arguments; all are required.
    pub args: &'static [ArgSpec],
}

/// The tools of the paper's agent (Sec. III-E).
pub const TOOLS: &[ToolSpec] = &[
    ToolSpec {
        name: "find_objects",
        description: "Find objects in the 3D scene matching a short noun phrase, at the granularity of \
                      the phrase (e.g. 'stove' or 'stove knob'). Returns instances with ids, or \
                      not_present when the scene does not contain it.",
        args: &[ArgSpec {
            name: "query",
            ty: ArgType::String,
            description: "a short noun phrase naming the object",
        }],
    },
    ToolSpec {
        name: "find_regions",
        description: "Find regions of the scene (rooms or areas such as 'kitchen' or 'parking lot'). \
                      Returns zero, one or several regions with ids and centroids.",
        args: &[ArgSpec {
            name: "query",
            ty: ArgType::String,
            description: "a short phrase naming the region",
        }],
    },
    ToolSpec {
        name: "objects_in_region",
        description: "Find objects matching object_query that lie inside a region matching region_query.",
        args: &[
            ArgSpec {
                name: "object_query",
                ty: ArgType::String,
                description: "a short noun phrase naming the object",
            },
            ArgSpec {
                name: "region_query",
                ty: ArgType::String,
                description: "a short phrase naming the region",
            },
        ],
    },
    ToolSpec {
        name: "plan_path",
        description: "Plan a path on the traversable places graph. Each location is 'x,y,z' in metres, \
                      an object id, or a region id or name.",
        args: &[
            ArgSpec {
                name: "from",
                ty: ArgType::String,
                description: "start: 'x,y,z', an object id, or a region",
            },
            ArgSpec {
                name: "to",
                ty: ArgType::String,
                description: "goal: 'x,y,z', an object id, or a region",
            },
        ],
    },
    ToolSpec {
        name: "list_cached",
        description: "List the objects and regions that earlier queries found (the cached memory).",
        args: &[],
    },
    ToolSpec {
        name: "answer",
        description: "Ground one step of the task: the id of the object the step acts on, or null when \
                      the object is not in the scene.",
        args: &[
            ArgSpec {
                name: "step",
                ty: ArgType::Integer,
                description: "the step number, starting at 1",
            },
            ArgSpec {
                name: "object_id",
                ty: ArgType::StringOrNull,
                description: "an object id returned by a query, or null",
            },
        ],
    },
];

/// The tools in the chat-completions `tools` format (JSON schema per function).
pub fn tool_schemas() -> Vec<Value> {
    TOOLS
        .iter()
        .map(|t| {
            let mut props = Map::new();
            for a in t.args {
                let ty = match a.ty {
                    ArgType::String => {
                        json!({"type": "string", "minLength": 1, "maxLength": MAX_STRING_LEN})
                    }
                    ArgType::Integer => json!({"type": "integer", "minimum": 1}),
                    ArgType::StringOrNull => {
                        json!({"type": ["string", "null"], "maxLength": MAX_STRING_LEN})
                    }
                };
                let mut ty = ty;
                ty["description"] = Value::String(a.description.to_string());
                props.insert(a.name.to_string(), ty);
            }
            let required: Vec<&str> = t.args.iter().map(|a| a.name).collect();
            json!({
                "type": "function",
                "function": {
                    "name": t.name,
                    "description": t.description,
                    "parameters": {
                        "type": "object",
                        "properties": props,
                        "required": required,
                        "additionalProperties": false,
                    }
                }
            })
        })
        .collect()
}

/// A validated tool call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "tool", rename_all = "snake_case")]
pub enum ToolCall {
    /// `find_objects(query)`.
    FindObjects {
        /// Object query.
        query: String,
    },
    /// `find_regions(query)`.
    FindRegions {
        /// Region query.
        query: String,
    },
    /// `objects_in_region(object_query, region_query)`.
    ObjectsInRegion {
        /// Object query.
        object_query: String,
        /// Region query.
        region_query: String,
    },
    /// `plan_path(from, to)`.
    PlanPath {
        /// Start location text.
        from: String,
        /// Goal location text.
        to: String,
    },
    /// `list_cached()`.
    ListCached,
    /// `answer(step, object_id | null)`.
    Answer {
        /// Step number, 1-based, as given (range checked on execution).
        step: i64,
        /// The object id, or `None` for "not in the scene".
        object_id: Option<String>,
    },
}

/// Validates a call: `name` and the raw `arguments` text as the model produced it.
pub fn parse_call(name: &str, arguments: &str) -> Result<ToolCall, ToolError> {
    let spec = TOOLS
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| ToolError::UnknownTool(truncate(name, 64)))?;
    let tool = spec.name.to_string();
    let trimmed = arguments.trim();
    // Models commonly send "" for a tool without arguments.
    let value: Value = if trimmed.is_empty() {
        Value::Object(Map::new())
    } else {
        serde_json::from_str(trimmed).map_err(|e| ToolError::MalformedArguments {
            tool: tool.clone(),
            reason: e.to_string(),
        })?
    };
    let obj = match value {
        Value::Object(o) => o,
        Value::Null if spec.args.is_empty() => Map::new(),
        other => {
            return Err(ToolError::MalformedArguments {
                tool,
                reason: format!("expected an object, got {}", json_kind(&other)),
            });
        }
    };
    for key in obj.keys() {
        if !spec.args.iter().any(|a| a.name == key) {
            return Err(ToolError::UnexpectedArgument {
                tool,
                arg: truncate(key, 64),
            });
        }
    }
    let mut strings: BTreeMap<&str, Option<String>> = BTreeMap::new();
    let mut integers: BTreeMap<&str, i64> = BTreeMap::new();
    for a in spec.args {
        let v = obj.get(a.name).ok_or_else(|| ToolError::MissingArgument {
            tool: tool.clone(),
            arg: a.name.to_string(),
        })?;
        let wrong = |expected| ToolError::WrongType {
            tool: tool.clone(),
            arg: a.name.to_string(),
            expected,
        };
        match a.ty {
            ArgType::Integer => {
                let i = match v {
                    Value::Number(n) => n.as_i64().or_else(|| {
                        n.as_f64()
                            .filter(|f| f.fract() == 0.0 && f.abs() < 1e15)
                            .map(|f| f as i64)
                    }),
                    _ => None,
                }
                .ok_or_else(|| wrong("an integer"))?;
                integers.insert(a.name, i);
            }
            ArgType::String | ArgType::StringOrNull => {
                let s = match (v, a.ty) {
                    (Value::String(s), _) => Some(s.trim().to_string()),
                    (Value::Null, ArgType::StringOrNull) => None,
                    (_, ArgType::String) => return Err(wrong("a string")),
                    _ => return Err(wrong("a string or null")),
                };
                if let Some(s) = &s {
                    let len = s.chars().count();
                    let empty_ok = a.ty == ArgType::StringOrNull;
                    if len > MAX_STRING_LEN || (len == 0 && !empty_ok) {
                        return Err(ToolError::BadStringLength {
                            tool,
                            arg: a.name.to_string(),
                            len,
                            max: MAX_STRING_LEN,
                        });
                    }
                }
                // An empty string for a nullable id means "none", as null does.
                strings.insert(a.name, s.filter(|s| !s.is_empty()));
            }
        }
    }
    let mut take = |k: &str| strings.remove(k).flatten().unwrap_or_default();
    Ok(match spec.name {
        "find_objects" => ToolCall::FindObjects {
            query: take("query"),
        },
        "find_regions" => ToolCall::FindRegions {
            query: take("query"),
        },
        "objects_in_region" => ToolCall::ObjectsInRegion {
            object_query: take("object_query"),
            region_query: take("region_query"),
        },
        "plan_path" => ToolCall::PlanPath {
            from: take("from"),
            to: take("to"),
        },
        "list_cached" => ToolCall::ListCached,
        _ => ToolCall::Answer {
            step: integers.get("step").copied().unwrap_or(0),
            object_id: strings.remove("object_id").flatten(),
        },
    })
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

fn json_kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// What a task left behind: exactly the objects, regions and paths that its tool calls returned.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TaskGraph {
    /// Objects by id.
    pub objects: BTreeMap<String, ObjectInfo>,
    /// Regions by id.
    pub regions: BTreeMap<String, RegionInfo>,
    /// Object queries issued (normalized by the backend or as given).
    pub object_queries: BTreeSet<String>,
    /// Region queries issued.
    pub region_queries: BTreeSet<String>,
    /// Object queries answered "not present".
    pub absent: BTreeSet<String>,
    /// Planned paths.
    pub paths: Vec<PathInfo>,
}

/// The answer given for one step.
pub type StepAnswer = Option<String>;

/// Runs validated calls against a scene graph for one task, recording the task's scene graph and the
/// answers.
pub struct ToolExecutor<'a, S: SceneGraph + ?Sized> {
    scene: &'a mut S,
    answers: Vec<Option<StepAnswer>>,
    graph: TaskGraph,
}

impl<'a, S: SceneGraph + ?Sized> ToolExecutor<'a, S> {
    /// An executor for a task of `steps` steps.
    pub fn new(scene: &'a mut S, steps: usize) -> Self {
        Self {
            scene,
            answers: vec![None; steps],
            graph: TaskGraph::default(),
        }
    }

    /// Parses and executes one raw call; the result is the JSON the model sees.
    pub fn call_raw(&mut self, name: &str, arguments: &str) -> Result<Value, ToolError> {
        let call = parse_call(name, arguments)?;
        self.execute(&call)
    }

    /// Executes a validated call.
    pub fn execute(&mut self, call: &ToolCall) -> Result<Value, ToolError> {
        let scene_err = |e: crate::scene::SceneError| ToolError::Scene(e.0);
        match call {
            ToolCall::FindObjects { query } => {
                let r = self.scene.find_objects(query).map_err(scene_err)?;
                self.record_objects(query, &r);
                Ok(objects_json(query, &r))
            }
            ToolCall::FindRegions { query } => {
                let regions = self.scene.find_regions(query).map_err(scene_err)?;
                self.record_regions(query, &regions);
                Ok(regions_json(query, &regions))
            }
            ToolCall::ObjectsInRegion {
                object_query,
                region_query,
            } => {
                let (r, regions) = self
                    .scene
                    .objects_in_region(object_query, region_query)
                    .map_err(scene_err)?;
                self.record_regions(region_query, &regions);
                self.record_objects(object_query, &r);
                let mut v = objects_json(object_query, &r);
                v["regions"] = regions_json(region_query, &regions)["regions"].clone();
                Ok(v)
            }
            ToolCall::PlanPath { from, to } => {
                let a = self.resolve(from)?;
                let b = self.resolve(to)?;
                match self.scene.plan_path(&a, &b).map_err(scene_err)? {
                    PathResult::Unreachable => {
                        Ok(json!({"status": "unreachable", "from": from, "to": to}))
                    }
                    PathResult::Path(p) => {
                        let v = json!({"status": "path", "length_m": round3(p.length_m),
                                       "waypoints": p.waypoints.len(),
                                       "start": p.waypoints.first().map(|w| round_point(*w)),
                                       "goal": p.waypoints.last().map(|w| round_point(*w))});
                        self.graph.paths.push(p);
                        Ok(v)
                    }
                }
            }
            ToolCall::ListCached => Ok(json!({"cached": self.scene.list_cached()})),
            ToolCall::Answer { step, object_id } => {
                let steps = self.answers.len();
                if *step < 1 || *step as u64 > steps as u64 {
                    return Err(ToolError::StepOutOfRange { step: *step, steps });
                }
                if let Some(id) = object_id {
                    let obj = self
                        .scene
                        .object(id)
                        .ok_or_else(|| ToolError::UnknownObject(truncate(id, 64)))?;
                    self.graph.objects.entry(id.clone()).or_insert(obj);
                }
                self.answers[(*step - 1) as usize] = Some(object_id.clone());
                Ok(
                    json!({"status": "recorded", "step": step, "object_id": object_id,
                          "unanswered_steps": self.unanswered()}),
                )
            }
        }
    }

    fn resolve(&mut self, text: &str) -> Result<Location, ToolError> {
        if let Some(p) = parse_point(text) {
            return Ok(Location::Point(p));
        }
        if let Some(o) = self.scene.object(text) {
            self.graph.objects.entry(o.id.clone()).or_insert(o);
            return Ok(Location::Object(text.to_string()));
        }
        if let Some(r) = self.scene.region(text) {
            self.graph.regions.entry(r.id.clone()).or_insert(r);
            return Ok(Location::Region(text.to_string()));
        }
        let regions = self
            .scene
            .find_regions(text)
            .map_err(|e| ToolError::Scene(e.0))?;
        self.record_regions(text, &regions);
        let best = regions
            .iter()
            .max_by(|a, b| a.score.total_cmp(&b.score))
            .ok_or_else(|| ToolError::UnresolvedLocation(truncate(text, 64)))?;
        Ok(Location::Region(best.id.clone()))
    }

    fn record_objects(&mut self, query: &str, r: &ObjectsResult) {
        self.graph.object_queries.insert(query.to_string());
        match r {
            ObjectsResult::NotPresent => {
                self.graph.absent.insert(query.to_string());
            }
            ObjectsResult::Found { objects } => {
                for o in objects {
                    self.graph.objects.insert(o.id.clone(), o.clone());
                }
            }
        }
    }

    fn record_regions(&mut self, query: &str, regions: &[RegionInfo]) {
        self.graph.region_queries.insert(query.to_string());
        for r in regions {
            self.graph.regions.insert(r.id.clone(), r.clone());
        }
    }

    /// Steps (1-based) without an answer yet.
    pub fn unanswered(&self) -> Vec<usize> {
        (1..=self.answers.len())
            .filter(|i| self.answers[i - 1].is_none())
            .collect()
    }

    /// Whether every step has an answer.
    pub fn all_answered(&self) -> bool {
        self.answers.iter().all(Option::is_some)
    }

    /// The scene graph (read access, e.g. for a baseline agent's decisions).
    pub fn scene(&self) -> &S {
        self.scene
    }

    /// Final answers per step (`None` where the step was never answered or answered "none") and the
    /// task's scene graph.
    pub fn finish(self) -> (Vec<StepAnswer>, TaskGraph) {
        (
            self.answers.into_iter().map(Option::flatten).collect(),
            self.graph,
        )
    }
}

/// Parses `x,y,z` (spaces allowed, optional brackets) into a point.
pub fn parse_point(text: &str) -> Option<Point3> {
    let t = text
        .trim()
        .trim_start_matches(['[', '('])
        .trim_end_matches([']', ')']);
    let parts: Vec<&str> = t.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return None;
    }
    let mut p = [0.0; 3];
    for (k, s) in parts.iter().enumerate() {
        p[k] = s.parse::<f64>().ok().filter(|v| v.is_finite())?;
    }
    Some(p)
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn round_point(p: Point3) -> [f64; 3] {
    [round3(p[0]), round3(p[1]), round3(p[2])]
}

fn objects_json(query: &str, r: &ObjectsResult) -> Value {
    match r {
        ObjectsResult::NotPresent => json!({"status": "not_present", "query": query}),
        ObjectsResult::Found { objects } => json!({
            "status": "found",
            "query": query,
            "objects": objects.iter().map(|o| json!({
                "id": o.id, "label": o.label, "center": round_point(o.center),
                "extents": round_point(o.extents), "score": round3(o.score)
            })).collect::<Vec<_>>()
        }),
    }
}

fn regions_json(query: &str, regions: &[RegionInfo]) -> Value {
    json!({
        "query": query,
        "regions": regions.iter().map(|r| json!({
            "id": r.id, "label": r.label, "centroid": round_point(r.centroid),
            "places": r.places.len(), "score": round3(r.score)
        })).collect::<Vec<_>>()
    })
}
