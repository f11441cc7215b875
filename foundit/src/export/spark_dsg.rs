//! Spark-DSG JSON: the layout that `spark_dsg.DynamicSceneGraph.load` (PyPI `spark-dsg` 1.1.3)
//! reads, i.e. what its own `save(path, include_mesh=False)` writes for a `.json` path.
//!
//! Layout (read off the package's writer): a header `SPARK_DSG_header {project_name, version}`,
//! `directed: false`, `multigraph: false`, `metadata`, `layer_keys` / `layer_names` (the default
//! layers: OBJECTS and AGENTS = 2, PLACES = 3, ROOMS = 4, BUILDINGS = 5, partition 0), `nodes`
//! (`{id, layer, partition, attributes}`, attributes tagged by `type`) and `edges`
//! (`{source, target, info: EdgeAttributes}`). Node ids are `NodeSymbol`s: `(char << 56) | index`.
//!
//! Mapping:
//! - objects -> layer 2, symbol `O`, `ObjectNodeAttributes` with an `OBB` bounding box
//!   (`dimensions` = full side lengths, `world_P_center`, `world_R_center` = the box rotation as a
//!   quaternion), `world_R_object` = the same rotation, `name` = our object id; the query, score and
//!   source keyframes go into `metadata`;
//! - places -> layer 3, symbol `p`, `PlaceNodeAttributes` (`position` = tile centre, `orientation`
//!   = the rotation taking +z to the ground normal, `distance` = half the tile side: the free radius
//!   a tile guarantees, `real_place: true`); submap, tile and keyframes in `metadata`;
//! - regions -> layer 4, symbol `R`, `RoomNodeAttributes` (`position` = centroid, `name` = our
//!   region id); query and score in `metadata`;
//! - edges: place-place (weighted by length), object -> place and region -> place (interlayer).

use std::path::Path;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use super::{ExportError, Result, SceneGraph, palette, write_bytes};

/// Spark-DSG layer id of objects.
pub const LAYER_OBJECTS: u64 = 2;
/// Spark-DSG layer id of places.
pub const LAYER_PLACES: u64 = 3;
/// Spark-DSG layer id of rooms.
pub const LAYER_ROOMS: u64 = 4;
/// The `spark-dsg` version whose layout this writer follows (the header's version).
pub const SPARK_DSG_VERSION: (u32, u32, u32) = (1, 1, 3);
/// `NO_SEMANTIC_LABEL` of spark_dsg (`u32::MAX`).
const NO_SEMANTIC_LABEL: u64 = u32::MAX as u64;

/// A Spark-DSG `NodeSymbol`: the character in the top byte, the index in the low 56 bits.
pub fn node_symbol(c: char, index: u64) -> u64 {
    ((c as u64) << 56) | (index & ((1u64 << 56) - 1))
}

fn quat(q: &UnitQuaternion<f64>) -> Value {
    json!({"w": q.w, "x": q.i, "y": q.j, "z": q.k})
}

fn identity_quat() -> Value {
    json!({"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0})
}

fn color(c: [u8; 3]) -> Value {
    json!({"r": c[0], "g": c[1], "b": c[2], "a": 255})
}

fn empty_feature() -> Value {
    json!({"rows": 0, "cols": 0, "data": null})
}

fn invalid_bbox() -> Value {
    json!({
        "type": "INVALID",
        "dimensions": [0.0, 0.0, 0.0],
        "world_P_center": [0.0, 0.0, 0.0],
        "world_R_center": identity_quat(),
    })
}

fn edge(source: u64, target: u64, weight: Option<f64>) -> Value {
    json!({
        "source": source,
        "target": target,
        "info": {
            "type": "EdgeAttributes",
            "weighted": weight.is_some(),
            "weight": weight.unwrap_or(1.0),
            "metadata": {},
        },
    })
}

fn layer_key(layer: u64) -> Value {
    json!({"layer": layer, "partition": 0})
}

/// The Spark-DSG JSON document of a scene graph.
///
/// # Errors
/// [`ExportError::Invalid`] for an inconsistent graph.
pub fn to_spark_dsg_value(graph: &SceneGraph) -> Result<Value> {
    graph.validate()?;
    let mut nodes =
        Vec::with_capacity(graph.objects.len() + graph.places.len() + graph.regions.len());
    let mut object_ids = std::collections::HashMap::new();
    for (i, o) in graph.objects.iter().enumerate() {
        let id = node_symbol('O', i as u64);
        object_ids.insert(o.id.as_str(), id);
        let r = Matrix3::from_fn(|a, b| o.rotation[a][b]);
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
        nodes.push(json!({
            "id": id,
            "layer": LAYER_OBJECTS,
            "partition": 0,
            "attributes": {
                "type": "ObjectNodeAttributes",
                "name": o.id,
                "position": o.center,
                "bounding_box": {
                    "type": "OBB",
                    "dimensions": o.extents,
                    "world_P_center": o.center,
                    "world_R_center": quat(&q),
                },
                "world_R_object": quat(&q),
                "color": color(palette(i)),
                "semantic_label": NO_SEMANTIC_LABEL,
                "semantic_feature": empty_feature(),
                "mesh_connections": [],
                "registered": false,
                "is_active": false,
                "is_predicted": false,
                "last_update_time_ns": 0,
                "metadata": {
                    "foundit_id": o.id,
                    "query": o.query,
                    "score": o.score,
                    "keyframes": o.keyframes,
                },
            },
        }));
    }
    let place_id = |p: u32| node_symbol('p', u64::from(p));
    for p in &graph.places {
        let n = Vector3::from(p.normal);
        let q = UnitQuaternion::rotation_between(&Vector3::z(), &n).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        nodes.push(json!({
            "id": place_id(p.id),
            "layer": LAYER_PLACES,
            "partition": 0,
            "attributes": {
                "type": "PlaceNodeAttributes",
                "name": format!("place({},{})", p.submap, p.tile),
                "position": p.centre,
                "orientation": quat(&q),
                "distance": graph.tile_size / 2.0,
                "num_basis_points": 0,
                "real_place": true,
                "need_cleanup": false,
                "active_frontier": false,
                "anti_frontier": false,
                "frontier_scale": [0.0, 0.0, 0.0],
                "num_frontier_voxels": 0,
                "deformation_connections": [],
                "voxblox_mesh_connections": [],
                "pcl_mesh_connections": [],
                "mesh_vertex_labels": [],
                "bounding_box": invalid_bbox(),
                "color": color([128, 128, 128]),
                "semantic_label": NO_SEMANTIC_LABEL,
                "semantic_feature": empty_feature(),
                "is_active": false,
                "is_predicted": false,
                "last_update_time_ns": 0,
                "metadata": {
                    "submap": p.submap,
                    "tile": p.tile,
                    "keyframes": p.keyframes,
                },
            },
        }));
    }
    let mut region_ids = std::collections::HashMap::new();
    for (i, r) in graph.regions.iter().enumerate() {
        let id = node_symbol('R', i as u64);
        region_ids.insert(r.id.as_str(), id);
        nodes.push(json!({
            "id": id,
            "layer": LAYER_ROOMS,
            "partition": 0,
            "attributes": {
                "type": "RoomNodeAttributes",
                "name": r.id,
                "position": r.centroid,
                "bounding_box": invalid_bbox(),
                "color": color(palette(i)),
                "semantic_label": NO_SEMANTIC_LABEL,
                "semantic_class_probabilities": {},
                "semantic_feature": empty_feature(),
                "is_active": false,
                "is_predicted": false,
                "last_update_time_ns": 0,
                "metadata": {
                    "foundit_id": r.id,
                    "query": r.query,
                    "score": r.score,
                },
            },
        }));
    }
    let mut edges = Vec::new();
    for e in &graph.place_edges {
        edges.push(edge(place_id(e.a), place_id(e.b), Some(e.length)));
    }
    for e in &graph.object_place_edges {
        let o = object_ids.get(e.object.as_str()).ok_or_else(|| {
            ExportError::Invalid(format!("edge from missing object '{}'", e.object))
        })?;
        edges.push(edge(place_id(e.place), *o, None));
    }
    for e in &graph.region_place_edges {
        let r = region_ids.get(e.region.as_str()).ok_or_else(|| {
            ExportError::Invalid(format!("edge from missing region '{}'", e.region))
        })?;
        edges.push(edge(*r, place_id(e.place), None));
    }
    let (major, minor, patch) = SPARK_DSG_VERSION;
    Ok(json!({
        "SPARK_DSG_header": {
            "project_name": "foundit",
            "version": {"major": major, "minor": minor, "patch": patch},
        },
        "directed": false,
        "multigraph": false,
        "metadata": {
            "foundit_schema": super::SCHEMA,
            "foundit_schema_version": super::SCHEMA_VERSION,
            "tile_size": graph.tile_size,
        },
        "layer_keys": [layer_key(2), layer_key(3), layer_key(4), layer_key(5)],
        "layer_names": {
            "AGENTS": layer_key(2),
            "OBJECTS": layer_key(LAYER_OBJECTS),
            "PLACES": layer_key(LAYER_PLACES),
            "ROOMS": layer_key(LAYER_ROOMS),
            "BUILDINGS": layer_key(5),
        },
        "nodes": nodes,
        "edges": edges,
    }))
}

/// Writes the Spark-DSG JSON (atomically). Load it with `spark_dsg.DynamicSceneGraph.load(path)`.
///
/// # Errors
/// [`ExportError::Invalid`] for an inconsistent graph, I/O errors.
pub fn write_spark_dsg(graph: &SceneGraph, path: &Path) -> Result<()> {
    let v = to_spark_dsg_value(graph)?;
    let text = serde_json::to_vec(&v).map_err(|source| ExportError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_bytes(path, &text)
}
