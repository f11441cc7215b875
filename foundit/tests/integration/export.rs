//! Exports checked by outside readers: the Spark-DSG JSON loads in `spark_dsg` (PyPI 1.1.3) with the
//! right node and edge counts, our JSON round-trips (and refuses other versions), the PLY is read by
//! open3d with the right point count, the PNG decodes to a non-trivial map (sizes, colours, the path
//! colour) and, with `--features rerun`, the `.rrd` reads back in `rerun-sdk` 0.36.3 with the
//! expected entity paths.
//!
//! The scene is hand-built: a 6 x 4 m floor integrated into a real `places::PlacesLayer`, three
//! regions from two queries (one place set overlapping, so places can have two room parents),
//! three objects (one yawed by 30 degrees, one on a shelf 1.2 m above the floor), a trajectory, a
//! sparse coloured map and one planned path.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use foundit::export::{
    self, ExportError, ExportOptions, MapPoint, SceneGraph, TopDownStyle, TrajectoryPoint,
    object_parts, region_parts,
};
use memory::{ObjectInstance, Observation, OrientedBox};
use nalgebra::{Matrix4, Point3, Rotation3, Vector3};
use places::petgraph::stable_graph::NodeIndex;
use places::{GroundPoint, KeyframeId, PlacesLayer, Route, SubmapId, SubmapObservation};
use regions::Region;
use serde_json::Value;

use crate::common::python;

/// Runs a peer script on `file` and parses its one-line JSON output.
fn peer(script: &str, file: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/peers")
        .join(script);
    let out = Command::new(python())
        .arg(&script)
        .arg(file)
        .output()
        .expect("run the Python peer");
    assert!(
        out.status.success(),
        "{} failed (run ./setup.sh if a package is missing):\n{}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().expect("peer output");
    serde_json::from_str(line).unwrap_or_else(|e| panic!("peer output {line}: {e}"))
}

struct Fixture {
    layer: PlacesLayer,
    objects: Vec<(String, Vec<ObjectInstance>)>,
    regions: Vec<(String, Vec<Region<NodeIndex>>)>,
    trajectory: Vec<TrajectoryPoint>,
    points: Vec<MapPoint>,
}

fn instance(
    center: Point3<f64>,
    extents: Vector3<f64>,
    yaw: f64,
    keyframes: &[u32],
) -> ObjectInstance {
    let rotation = *Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix();
    let bbox = OrientedBox {
        center,
        rotation,
        extents,
    };
    // 64 points on a 4 x 4 x 4 lattice inside the box.
    let mut points = Vec::new();
    for i in 0..4 {
        for j in 0..4 {
            for k in 0..4 {
                let s = Vector3::new(
                    (f64::from(i) + 0.5) / 4.0 - 0.5,
                    (f64::from(j) + 0.5) / 4.0 - 0.5,
                    (f64::from(k) + 0.5) / 4.0 - 0.5,
                );
                points.push(center + rotation * s.component_mul(&extents));
            }
        }
    }
    ObjectInstance {
        bbox,
        points,
        score: 0.3,
        observations: keyframes
            .iter()
            .map(|&k| Observation {
                keyframe: k,
                node: 0,
                mask_score: 0.9,
                similarity: 0.3,
                camera_points: Vec::new(),
                truncated: false,
            })
            .collect(),
    }
}

fn fixture() -> Fixture {
    let mut layer = PlacesLayer::new(places::Params::default()).unwrap();
    // Ground points every 5 cm on a 6 x 4 m floor at z = 0; the keyframe is the 1 m column.
    let mut ground = Vec::new();
    for i in 0..120 {
        for j in 0..80 {
            let (x, y) = (0.025 + 0.05 * f64::from(i), 0.025 + 0.05 * f64::from(j));
            ground.push(GroundPoint {
                position: Point3::new(x, y, 0.0),
                keyframe: KeyframeId(x.floor() as u64),
            });
        }
    }
    layer
        .integrate_submap(
            SubmapId(0),
            &SubmapObservation {
                ground: &ground,
                other: &[],
                world_from_submap: Matrix4::identity(),
                up_hint: Some(Vector3::z()),
            },
        )
        .unwrap();
    assert!(layer.len() > 50, "fixture floor has {} places", layer.len());

    let g = layer.graph();
    let region = |pred: &dyn Fn(&Point3<f64>) -> bool, score: f64| {
        let places: Vec<NodeIndex> = g.node_indices().filter(|n| pred(&g[*n].centre)).collect();
        let mut c = [0.0; 3];
        for n in &places {
            let p = g[*n].centre;
            c[0] += p.x / places.len() as f64;
            c[1] += p.y / places.len() as f64;
            c[2] += p.z / places.len() as f64;
        }
        Region {
            places,
            score,
            centroid: c,
        }
    };
    let regions = vec![
        ("kitchen".to_string(), vec![region(&|p| p.x < 3.0, 0.8)]),
        (
            "bedroom".to_string(),
            vec![
                region(&|p| p.x >= 3.0 && p.y < 2.0, 0.7),
                region(&|p| p.x >= 3.0 && p.y >= 2.0, 0.6),
            ],
        ),
        // A second query that overlaps the kitchen: places get two room parents.
        (
            "place to cook".to_string(),
            vec![region(&|p| p.x < 1.5, 0.5)],
        ),
    ];
    let objects = vec![
        (
            "chair".to_string(),
            vec![
                instance(
                    Point3::new(1.0, 1.0, 0.45),
                    Vector3::new(0.5, 0.5, 0.9),
                    0.0,
                    &[1, 1, 2],
                ),
                instance(
                    Point3::new(4.2, 3.0, 0.45),
                    Vector3::new(0.5, 0.6, 0.9),
                    30f64.to_radians(),
                    &[4],
                ),
            ],
        ),
        (
            "mug".to_string(),
            // On a shelf: 1.2 m above the floor, still attached to the floor below.
            vec![instance(
                Point3::new(5.0, 1.0, 1.2),
                Vector3::new(0.1, 0.1, 0.12),
                0.0,
                &[5],
            )],
        ),
    ];
    let trajectory = (0..12)
        .map(|k| TrajectoryPoint {
            keyframe: k,
            position: [
                0.5 + 0.45 * f64::from(k),
                2.0 + 0.5 * (f64::from(k) * 0.7).sin(),
                1.2,
            ],
        })
        .collect();
    let mut points = Vec::new();
    for i in 0..30 {
        for j in 0..20 {
            points.push(MapPoint {
                position: [0.1 + 0.2 * f64::from(i), 0.1 + 0.2 * f64::from(j), 2.4],
                color: [(i * 8) as u8, (j * 12) as u8, 200],
            });
        }
    }
    Fixture {
        layer,
        objects,
        regions,
        trajectory,
        points,
    }
}

fn build(f: &Fixture) -> SceneGraph {
    let objects = f.objects.iter().flat_map(|(q, v)| object_parts(q, v));
    let regions = f.regions.iter().flat_map(|(q, v)| region_parts(q, v));
    let mut sg = SceneGraph::from_parts(
        &f.layer,
        objects,
        regions,
        f.trajectory.iter().copied(),
        &ExportOptions::default(),
    )
    .unwrap()
    .with_points(f.points.iter().copied());
    let Route::Found(path) = f
        .layer
        .shortest_path_between_points(&Point3::new(0.3, 0.3, 0.0), &Point3::new(5.7, 3.7, 0.0))
    else {
        panic!("fixture path unreachable");
    };
    sg.add_path("kitchen -> bedroom", &path).unwrap();
    sg
}

#[test]
fn scene_graph_edges_follow_the_parts() {
    let f = fixture();
    let sg = build(&f);
    assert_eq!(sg.places.len(), f.layer.len());
    assert_eq!(sg.place_edges.len(), f.layer.graph().edge_count());
    assert_eq!(sg.objects.len(), 3);
    assert_eq!(sg.regions.len(), 4);
    let member: usize = f
        .regions
        .iter()
        .flat_map(|(_, v)| v.iter().map(|r| r.places.len()))
        .sum();
    assert_eq!(sg.region_place_edges.len(), member);
    // Every object has a place; its place is the nearest (horizontally) floor tile.
    assert_eq!(sg.object_place_edges.len(), 3);
    for e in &sg.object_place_edges {
        let o = sg.objects.iter().find(|o| o.id == e.object).unwrap();
        let p = &sg.places[e.place as usize];
        let h = |c: &[f64; 3]| ((c[0] - o.center[0]).powi(2) + (c[1] - o.center[1]).powi(2)).sqrt();
        assert!((h(&p.centre) - e.distance).abs() < 1e-12);
        let best = sg
            .places
            .iter()
            .map(|q| h(&q.centre))
            .fold(f64::INFINITY, f64::min);
        assert!(
            (e.distance - best).abs() < 1e-12,
            "{} not nearest",
            e.object
        );
        assert!(e.distance <= 0.5 * sg.tile_size * std::f64::consts::SQRT_2 + 1e-9);
    }
    assert_eq!(sg.objects[0].keyframes, vec![1, 2]);
    assert_eq!(sg.objects[0].id, "chair#0");
    assert_eq!(sg.objects[2].id, "mug#0");
    assert_eq!(sg.regions[2].id, "bedroom@1");
    // A region naming a node the graph does not have is refused.
    let bad = Region {
        places: vec![NodeIndex::new(100_000)],
        score: 1.0,
        centroid: [0.0; 3],
    };
    let err = SceneGraph::from_parts(
        &f.layer,
        std::iter::empty(),
        region_parts("nowhere", std::slice::from_ref(&bad)),
        std::iter::empty(),
        &ExportOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, ExportError::UnknownPlace { node: 100_000, .. }),
        "{err}"
    );
}

#[test]
fn json_round_trips_and_checks_its_version() {
    let sg = build(&fixture());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/scene_graph.json");
    export::write_json(&sg, &path).unwrap();
    let back = export::read_json(&path).unwrap();
    assert_eq!(back, sg);
    // No temporary file is left next to it.
    let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");

    let mut v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(v["schema"], export::SCHEMA);
    assert_eq!(v["version"], export::SCHEMA_VERSION);
    v["version"] = Value::from(export::SCHEMA_VERSION + 1);
    let newer = dir.path().join("newer.json");
    std::fs::write(&newer, serde_json::to_vec(&v).unwrap()).unwrap();
    match export::read_json(&newer) {
        Err(ExportError::Version {
            found, supported, ..
        }) => {
            assert_eq!(
                (found, supported),
                (export::SCHEMA_VERSION + 1, export::SCHEMA_VERSION)
            );
        }
        other => panic!("expected a version error, got {other:?}"),
    }
    v["schema"] = Value::from("something-else");
    std::fs::write(&newer, serde_json::to_vec(&v).unwrap()).unwrap();
    assert!(matches!(
        export::read_json(&newer),
        Err(ExportError::Schema { .. })
    ));
    // A dangling edge is refused on read.
    let mut v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    v["place_edges"][0]["b"] = Value::from(1_000_000);
    std::fs::write(&newer, serde_json::to_vec(&v).unwrap()).unwrap();
    assert!(matches!(
        export::read_json(&newer),
        Err(ExportError::Invalid(_))
    ));
    std::fs::write(&newer, b"{ not json").unwrap();
    assert!(matches!(
        export::read_json(&newer),
        Err(ExportError::Json { .. })
    ));
}

#[test]
fn spark_dsg_json_loads_in_spark_dsg() {
    let sg = build(&fixture());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene_graph.dsg.json");
    export::write_spark_dsg(&sg, &path).unwrap();
    let out = peer("spark_dsg_load.py", &path);
    let layer = |name: &str, what: &str| out["layers"][name][what].as_u64().unwrap() as usize;
    assert_eq!(layer("objects", "nodes"), sg.objects.len());
    assert_eq!(layer("places", "nodes"), sg.places.len());
    assert_eq!(layer("rooms", "nodes"), sg.regions.len());
    assert_eq!(layer("places", "edges"), sg.place_edges.len());
    assert_eq!(layer("objects", "edges"), 0);
    assert_eq!(layer("rooms", "edges"), 0);
    let inter = |k: &str| out["interlayer"][k].as_u64().unwrap_or(0) as usize;
    assert_eq!(inter("2-3"), sg.object_place_edges.len());
    assert_eq!(inter("3-4"), sg.region_place_edges.len());
    assert_eq!(
        out["num_nodes"].as_u64().unwrap() as usize,
        sg.objects.len() + sg.places.len() + sg.regions.len()
    );
    assert_eq!(
        out["num_edges"].as_u64().unwrap() as usize,
        sg.place_edges.len() + sg.object_place_edges.len() + sg.region_place_edges.len()
    );
    let mut rooms: Vec<&str> = sg.regions.iter().map(|r| r.id.as_str()).collect();
    rooms.sort_unstable();
    let got: Vec<&str> = out["rooms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap())
        .collect();
    assert_eq!(got, rooms);
    // Object attributes as spark_dsg parsed them (its boxes are float32: tolerance 1e-5).
    for o in out["objects"].as_array().unwrap() {
        let name = o["name"].as_str().unwrap();
        let ours = sg.objects.iter().find(|x| x.id == name).unwrap();
        for i in 0..3 {
            assert!((o["position"][i].as_f64().unwrap() - ours.center[i]).abs() < 1e-5);
            assert!((o["center"][i].as_f64().unwrap() - ours.center[i]).abs() < 1e-5);
            assert!((o["dimensions"][i].as_f64().unwrap() - ours.extents[i]).abs() < 1e-5);
        }
        assert!(o["bbox_type"].as_str().unwrap().contains("OBB"), "{o}");
        assert_eq!(o["metadata"]["query"], Value::from(ours.query.clone()));
    }
}

#[test]
fn ply_is_read_by_open3d() {
    let sg = build(&fixture());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("map.ply");
    let n = export::write_ply(&sg, &path).unwrap();
    let object_points: usize = sg.objects.iter().map(|o| o.points.len()).sum();
    assert_eq!(n, sg.points.len() + object_points);
    assert!(object_points > 0);
    let out = peer("open3d_ply.py", &path);
    assert_eq!(out["count"].as_u64().unwrap() as usize, n);
    assert!(out["has_colors"].as_bool().unwrap());
    // Float32 coordinates: tolerance 1e-5 m.
    for i in 0..3 {
        assert!((out["first"][i].as_f64().unwrap() - sg.points[0].position[i]).abs() < 1e-5);
        assert!(
            (out["first_color"][i].as_f64().unwrap() - f64::from(sg.points[0].color[i])).abs()
                < 0.5
        );
        let last = sg.objects.last().unwrap().points.last().unwrap();
        assert!((out["last"][i].as_f64().unwrap() - last[i]).abs() < 1e-5);
    }
}

#[test]
fn png_top_down_map_is_non_trivial() {
    let sg = build(&fixture());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("map.png");
    let style = TopDownStyle::default();
    let (w, h) = export::write_png(&sg, &path, &style).unwrap();
    // To look at it: FOUNDIT_EXPORT_KEEP=DIR keeps a copy.
    if let Some(keep) = std::env::var_os("FOUNDIT_EXPORT_KEEP") {
        std::fs::create_dir_all(&keep).unwrap();
        std::fs::copy(&path, Path::new(&keep).join("fixture_map.png")).unwrap();
    }
    // The places' tiles (they cover everything else in this scene) plus 0.5 m margins, at
    // 0.05 m/px (one pixel of rounding).
    let span = |i: usize| {
        let (lo, hi) = sg
            .places
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.centre[i]), hi.max(p.centre[i]))
            });
        ((hi - lo + sg.tile_size + 2.0 * style.margin_m) / style.metres_per_pixel).round() as u32
    };
    assert!(
        w.abs_diff(span(0)) <= 1 && h.abs_diff(span(1)) <= 1,
        "{w} x {h}"
    );
    assert!(
        w >= 140 && h >= 100,
        "{w} x {h}: the 6 x 4 m floor does not fit"
    );

    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (w, h));
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let texts: Vec<(String, String)> = reader
        .info()
        .uncompressed_latin1_text
        .iter()
        .map(|t| (t.keyword.clone(), t.text.clone()))
        .collect();
    assert!(
        texts
            .iter()
            .any(|(k, v)| k == "foundit:metres_per_pixel" && v == "0.05"),
        "{texts:?}"
    );
    let px = &buf[..info.buffer_size()];
    let mut colours = std::collections::HashMap::<[u8; 3], usize>::new();
    for c in px.chunks_exact(3) {
        *colours.entry([c[0], c[1], c[2]]).or_default() += 1;
    }
    assert!(colours.len() >= 6, "only {} colours", colours.len());
    let count = |c: [u8; 3]| colours.get(&c).copied().unwrap_or(0);
    // The path (5 px wide over ~6 m) and every region's colour are there, and the background
    // does not dominate.
    assert!(
        count(export::png::PATH_COLOUR) > 200,
        "path pixels {}",
        count(export::png::PATH_COLOUR)
    );
    assert!(count(export::png::OBJECT_COLOUR) > 50);
    assert!(count(export::png::TRAJECTORY_COLOUR) > 20);
    for i in 0..3 {
        assert!(
            count(export::palette(i)) > 100,
            "region colour {i}: {}",
            count(export::palette(i))
        );
    }
    assert!(count(export::png::BACKGROUND) < (w * h) as usize / 2);
    // The path's start tile is red at the expected pixel (fixed scale).
    let f = export::png::frame(&sg, &style).unwrap();
    let (x, y) = f.pixel(&sg.paths[0].points[0]);
    let i = 3 * (y as usize * w as usize + x as usize);
    assert_eq!([px[i], px[i + 1], px[i + 2]], export::png::PATH_COLOUR);
    // A scale that would make a huge image is refused.
    let tiny = TopDownStyle {
        metres_per_pixel: 1e-4,
        ..style
    };
    assert!(matches!(
        export::write_png(&sg, &dir.path().join("huge.png"), &tiny),
        Err(ExportError::ImageTooLarge { .. })
    ));
}

#[test]
fn export_dispatches_by_format() {
    let sg = build(&fixture());
    let dir = tempfile::tempdir().unwrap();
    for f in export::Format::ALL {
        assert_eq!(f.name().parse::<export::Format>().unwrap(), f);
        let path = dir.path().join(f.default_file_name());
        let r = export::export(&sg, f, &path);
        if f.available() {
            let s = r.unwrap();
            assert!(path.exists());
            assert_eq!(s.counts["places"], sg.places.len());
        } else {
            assert!(matches!(r, Err(ExportError::FeatureDisabled { .. })));
        }
    }
    assert!("obj".parse::<export::Format>().is_err());
}

/// The rerun-sdk version the peer must report: the workspace's exact `rerun` pin and the
/// `rerun-sdk` pin of python/requirements.txt.
#[cfg(feature = "rerun")]
const RERUN_SDK_VERSION: &str = "0.36.3";

/// Everything that differs between a scene graph and what `rerun_rrd.py` read back from its
/// `.rrd` (empty when the recording holds exactly the graph): the application id, the set of
/// entity paths (all static), and per entity the instance counts, strip lengths, labels and the
/// component-wise sums of positions / box centres / half sizes (f32 in the file, so a tolerance
/// of 1e-6 per summed coordinate plus f32 rounding).
#[cfg(feature = "rerun")]
fn rrd_mismatches(sg: &SceneGraph, out: &Value) -> Vec<String> {
    type P = [f64; 3];
    let mut bad = Vec::new();
    if out["version"] != RERUN_SDK_VERSION {
        bad.push(format!("rerun-sdk version {}", out["version"]));
    }
    if out["application_ids"] != serde_json::json!([export::rrd::APPLICATION_ID]) {
        bad.push(format!("application ids {}", out["application_ids"]));
    }
    if out["footer"] != true {
        bad.push("no footer/manifest: the recording was not finished".to_string());
    }
    if out["manifest_chunks"] != out["chunks"] {
        bad.push(format!(
            "manifest lists {} chunks, the stream has {}",
            out["manifest_chunks"], out["chunks"]
        ));
    }
    let empty = serde_json::Map::new();
    let entities = out["entities"].as_object().unwrap_or(&empty);
    let mut got: Vec<&str> = entities
        .keys()
        .map(String::as_str)
        .filter(|k| *k != "/__properties")
        .collect();
    got.sort_unstable();
    let mut want: Vec<String> = export::rrd::entity_paths(sg)
        .iter()
        .map(|e| format!("/{e}"))
        .collect();
    want.sort_unstable();
    if got != want {
        bad.push(format!("entities {got:?}, expected {want:?}"));
    }
    for (k, e) in entities {
        if e["static"] != true {
            bad.push(format!("{k} is not static"));
        }
    }
    let col = |e: &str, c: &str| &entities.get(e).unwrap_or(&Value::Null)["columns"][c];
    let count = |e: &str, c: &str, n: usize, bad: &mut Vec<String>| {
        let got = col(e, c)["count"].as_u64();
        if got != Some(n as u64) {
            bad.push(format!("{e} {c}: {got:?} instances, expected {n}"));
        }
    };
    let f32r = |x: f64| f64::from(x as f32);
    let sum = |e: &str, c: &str, pts: &[P], bad: &mut Vec<String>| {
        let mut want = [0.0; 3];
        for p in pts {
            for i in 0..3 {
                want[i] += f32r(p[i]);
            }
        }
        let got: Vec<f64> = col(e, c)["sum"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_default();
        let tol = 1e-6 * (1.0 + pts.len() as f64);
        if got.len() != 3 || (0..3).any(|i| (got[i] - want[i]).abs() > tol) {
            bad.push(format!("{e} {c}: sum {got:?}, expected {want:?}"));
        }
    };
    let lengths = |e: &str, want: &[usize], bad: &mut Vec<String>| {
        let got: Vec<u64> = col(e, "LineStrips3D:strips")["lengths"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_u64).collect())
            .unwrap_or_default();
        let want: Vec<u64> = want.iter().map(|&n| n as u64).collect();
        if got != want {
            bad.push(format!("{e}: strip lengths {got:?}, expected {want:?}"));
        }
    };
    let labels = |e: &str, c: &str, want: Vec<String>, bad: &mut Vec<String>| {
        if col(e, c)["labels"] != serde_json::json!(want) {
            bad.push(format!(
                "{e} {c}: labels {}, expected {want:?}",
                col(e, c)["labels"]
            ));
        }
    };
    let centre = |i: u32| sg.places[i as usize].centre;

    count("/world", "ViewCoordinates:xyz", 1, &mut bad);
    if !sg.trajectory.is_empty() {
        let t: Vec<P> = sg.trajectory.iter().map(|t| t.position).collect();
        count("/world/trajectory", "LineStrips3D:strips", 1, &mut bad);
        lengths("/world/trajectory", &[t.len()], &mut bad);
        sum("/world/trajectory", "LineStrips3D:strips", &t, &mut bad);
        let e = "/world/trajectory/keyframes";
        count(e, "Points3D:positions", t.len(), &mut bad);
        sum(e, "Points3D:positions", &t, &mut bad);
        let names = sg.trajectory.iter().map(|t| format!("kf {}", t.keyframe));
        labels(e, "Points3D:labels", names.collect(), &mut bad);
    }
    if !sg.points.is_empty() {
        let m: Vec<P> = sg.points.iter().map(|p| p.position).collect();
        count("/world/map", "Points3D:positions", m.len(), &mut bad);
        count("/world/map", "Points3D:colors", m.len(), &mut bad);
        sum("/world/map", "Points3D:positions", &m, &mut bad);
    }
    if !sg.places.is_empty() {
        let c: Vec<P> = sg.places.iter().map(|p| p.centre).collect();
        count("/world/places", "Points3D:positions", c.len(), &mut bad);
        count("/world/places", "Points3D:colors", c.len(), &mut bad);
        sum("/world/places", "Points3D:positions", &c, &mut bad);
    }
    if !sg.place_edges.is_empty() {
        let e = "/world/places/edges";
        let ends: Vec<P> = sg
            .place_edges
            .iter()
            .flat_map(|e| [centre(e.a), centre(e.b)])
            .collect();
        count(e, "LineStrips3D:strips", sg.place_edges.len(), &mut bad);
        lengths(e, &vec![2; sg.place_edges.len()], &mut bad);
        sum(e, "LineStrips3D:strips", &ends, &mut bad);
    }
    if !sg.regions.is_empty() {
        let c: Vec<P> = sg.regions.iter().map(|r| r.centroid).collect();
        count("/world/regions", "Points3D:positions", c.len(), &mut bad);
        sum("/world/regions", "Points3D:positions", &c, &mut bad);
        let ids = sg.regions.iter().map(|r| r.id.clone()).collect();
        labels("/world/regions", "Points3D:labels", ids, &mut bad);
    }
    if !sg.region_place_edges.is_empty() {
        let e = "/world/regions/places";
        let n = sg.region_place_edges.len();
        let ends: Vec<P> = sg
            .region_place_edges
            .iter()
            .flat_map(|e| {
                let r = sg.regions.iter().find(|r| r.id == e.region).unwrap();
                [r.centroid, centre(e.place)]
            })
            .collect();
        count(e, "LineStrips3D:strips", n, &mut bad);
        count(e, "LineStrips3D:colors", n, &mut bad);
        lengths(e, &vec![2; n], &mut bad);
        sum(e, "LineStrips3D:strips", &ends, &mut bad);
    }
    if !sg.objects.is_empty() {
        let e = "/world/objects";
        let n = sg.objects.len();
        let centres: Vec<P> = sg.objects.iter().map(|o| o.center).collect();
        // Half sizes are halved in f32 by the SDK: exact, so halve the f32 full sizes here too.
        let halves: Vec<P> = sg
            .objects
            .iter()
            .map(|o| o.extents.map(|x| f32r(x) / 2.0))
            .collect();
        for c in ["centers", "half_sizes", "quaternions", "colors", "labels"] {
            count(e, &format!("Boxes3D:{c}"), n, &mut bad);
        }
        sum(e, "Boxes3D:centers", &centres, &mut bad);
        sum(e, "Boxes3D:half_sizes", &halves, &mut bad);
        let ids = sg.objects.iter().map(|o| o.id.clone()).collect();
        labels(e, "Boxes3D:labels", ids, &mut bad);
    }
    let object_points: Vec<P> = sg
        .objects
        .iter()
        .flat_map(|o| o.points.iter().copied())
        .collect();
    if !object_points.is_empty() {
        let e = "/world/objects/points";
        count(e, "Points3D:positions", object_points.len(), &mut bad);
        count(e, "Points3D:colors", object_points.len(), &mut bad);
        sum(e, "Points3D:positions", &object_points, &mut bad);
    }
    if !sg.object_place_edges.is_empty() {
        let e = "/world/objects/places";
        let n = sg.object_place_edges.len();
        let ends: Vec<P> = sg
            .object_place_edges
            .iter()
            .flat_map(|e| {
                let o = sg.objects.iter().find(|o| o.id == e.object).unwrap();
                [o.center, centre(e.place)]
            })
            .collect();
        count(e, "LineStrips3D:strips", n, &mut bad);
        lengths(e, &vec![2; n], &mut bad);
        sum(e, "LineStrips3D:strips", &ends, &mut bad);
    }
    if !sg.paths.is_empty() {
        let e = "/world/paths";
        let pts: Vec<P> = sg.paths.iter().flat_map(|p| p.points.clone()).collect();
        count(e, "LineStrips3D:strips", sg.paths.len(), &mut bad);
        let lens: Vec<usize> = sg.paths.iter().map(|p| p.points.len()).collect();
        lengths(e, &lens, &mut bad);
        sum(e, "LineStrips3D:strips", &pts, &mut bad);
        let names = sg.paths.iter().map(|p| p.name.clone()).collect();
        labels(e, "LineStrips3D:labels", names, &mut bad);
    }
    bad
}

#[cfg(feature = "rerun")]
#[test]
fn rrd_reads_back_in_rerun_sdk() {
    let sg = build(&fixture());
    // Every entity of the module doc is exercised by the fixture.
    assert_eq!(export::rrd::entity_paths(&sg).len(), 12);
    assert!(sg.objects.iter().all(|o| !o.points.is_empty()));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("map.rrd");
    export::write_rrd(&sg, &path).unwrap();
    // Atomic write: only the final file is left in the folder.
    let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(files.len(), 1);
    let out = peer("rerun_rrd.py", &path);
    let bad = rrd_mismatches(&sg, &out);
    assert!(
        bad.is_empty(),
        "rrd differs from the scene graph:\n{}",
        bad.join("\n")
    );
    // The SDK's `RERUN=off` switch does not turn an explicit export off: a child process with
    // it set writes the same recording (this test binary re-run on just this test).
    if std::env::var_os("FOUNDIT_RRD_CHILD").is_some() {
        return;
    }
    // libtest names the test by its module path below the crate root.
    let name = match module_path!().split_once("::") {
        Some((_, module)) => format!("{module}::rrd_reads_back_in_rerun_sdk"),
        None => "rrd_reads_back_in_rerun_sdk".to_string(),
    };
    let child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", &name, "--test-threads", "1"])
        .env("RERUN", "off")
        .env("FOUNDIT_RRD_CHILD", "1")
        .output()
        .unwrap();
    let child_out = String::from_utf8_lossy(&child.stdout);
    assert!(
        child.status.success() && child_out.contains("1 passed"),
        "with RERUN=off:\n{child_out}"
    );
    // The entity the fixture's counts depend on, spelled out.
    let objects = &out["entities"]["/world/objects"]["columns"]["Boxes3D:centers"];
    assert_eq!(objects["count"], 3);

    // The comparison catches a wrong count, a shifted coordinate and a missing entity: the same
    // recording checked against slightly different graphs.
    let mut fewer = sg.clone();
    let gone = fewer.objects.pop().unwrap();
    fewer.object_place_edges.retain(|e| e.object != gone.id);
    let bad = rrd_mismatches(&fewer, &out);
    assert!(
        bad.iter()
            .any(|m| m.contains("/world/objects Boxes3D:centers")),
        "{bad:?}"
    );
    let mut shorter = sg.clone();
    shorter.trajectory.pop();
    let bad = rrd_mismatches(&shorter, &out);
    assert!(
        bad.iter()
            .any(|m| m.contains("/world/trajectory: strip lengths")),
        "{bad:?}"
    );
    let mut moved = sg.clone();
    moved.places[0].centre[2] += 0.01;
    let bad = rrd_mismatches(&moved, &out);
    assert!(
        bad.iter()
            .any(|m| m.contains("/world/places Points3D:positions: sum")),
        "{bad:?}"
    );
    let mut no_paths = sg.clone();
    no_paths.paths.clear();
    assert!(rrd_mismatches(&no_paths, &out)[0].starts_with("entities"));

    // A file that is not a recording is refused by the reader (the peer fails), and a recording
    // cut short (no footer) either fails to read or is reported as unfinished.
    let run = |file: &Path| {
        Command::new(python())
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/rerun_rrd.py"))
            .arg(file)
            .output()
            .unwrap()
    };
    let junk = dir.path().join("junk.rrd");
    std::fs::write(&junk, b"not a recording").unwrap();
    assert!(!run(&junk).status.success());
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.rrd");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let o = run(&cut);
    if o.status.success() {
        let text = String::from_utf8_lossy(&o.stdout);
        let got: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        assert!(
            rrd_mismatches(&sg, &got)
                .iter()
                .any(|m| m.contains("footer"))
        );
    }
}

/// Without the feature the `.rrd` export is refused with an error naming the feature (the
/// rerun-sdk read-back tests above are compiled out: build with `--features rerun` to run them).
#[cfg(not(feature = "rerun"))]
#[test]
fn rrd_export_needs_the_rerun_feature() {
    let sg = build(&fixture());
    let dir = tempfile::tempdir().unwrap();
    let err = export::export(&sg, export::Format::Rrd, &dir.path().join("map.rrd")).unwrap_err();
    assert!(matches!(
        err,
        ExportError::FeatureDisabled {
            feature: "rerun",
            ..
        }
    ));
    assert!(err.to_string().contains("rerun"), "{err}");
    assert!(!dir.path().join("map.rrd").exists());
}

#[test]
fn store_gives_trajectory_and_sparse_map() {
    use memory::{FloatImage, Intrinsics, KeyframeStore, NewKeyframe, PixelCentre, RgbImage};
    let dir = tempfile::tempdir().unwrap();
    let mut store = KeyframeStore::create(dir.path().join("keyframes"), 4).unwrap();
    let (w, h) = (8u32, 6u32);
    let k = Intrinsics {
        fx: 4.0,
        fy: 4.0,
        cx: 4.0,
        cy: 3.0,
        width: w,
        height: h,
        pixel_centre: PixelCentre::Integer,
    };
    for i in 0..2u32 {
        let mut m = Matrix4::identity();
        m[(0, 3)] = f64::from(i);
        let image: Vec<u8> = (0..w * h).flat_map(|p| [p as u8, i as u8, 7]).collect();
        // The last row has no depth.
        let depth: Vec<f32> = (0..w * h)
            .map(|p| if p / w == h - 1 { f32::NAN } else { 2.0 })
            .collect();
        store
            .insert(NewKeyframe {
                image: RgbImage::new(w, h, image).unwrap(),
                depth: FloatImage::new(w, h, depth).unwrap(),
                confidence: None,
                intrinsics: k,
                node: u64::from(i),
                node_from_camera: m,
                confidence_threshold: None,
                embedding: vec![1.0, 0.0, 0.0, 0.0],
            })
            .unwrap();
    }
    // Node 1 has no pose yet: only keyframe 0 counts.
    store
        .set_world_from_nodes(&[(0, Matrix4::identity())])
        .unwrap();
    assert_eq!(export::trajectory_from_store(&store).unwrap().len(), 1);
    assert_eq!(
        export::sparse_map_from_store(&store, 2, usize::MAX)
            .unwrap()
            .len(),
        12
    );
    store
        .set_world_from_nodes(&[(1, Matrix4::identity())])
        .unwrap();
    let t = export::trajectory_from_store(&store).unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!(t[1].keyframe, 1);
    assert!((t[1].position[0] - 1.0).abs() < 1e-12 && t[1].position[1].abs() < 1e-12);
    // Stride 2: 4 x 3 grid pixels per keyframe, the row v = 4 valid, v = 5 not on the grid.
    let pts = export::sparse_map_from_store(&store, 2, usize::MAX).unwrap();
    assert_eq!(pts.len(), 2 * 4 * 3);
    // Pixel (0, 0) of keyframe 1 at depth 2: X = (0 - 4) 2 / 4 = -2 (+1 for the node), Y = -1.5.
    let p = pts[12];
    assert!((p.position[0] + 1.0).abs() < 1e-9, "{p:?}");
    assert!((p.position[1] + 1.5).abs() < 1e-9 && (p.position[2] - 2.0).abs() < 1e-9);
    assert_eq!(p.color, [0, 1, 7]);
    // Subsampling keeps at most the requested count.
    assert!(export::sparse_map_from_store(&store, 1, 10).unwrap().len() <= 10);
    // The points go through the PLY.
    let sg = SceneGraph::empty(0.5).with_points(pts.iter().copied());
    let path = dir.path().join("map.ply");
    assert_eq!(export::write_ply(&sg, &path).unwrap(), 24);
    assert_eq!(peer("open3d_ply.py", &path)["count"], 24);
}

/// A real map: the first 240 frames of the simulated apartment through the pipeline (GFM oracle,
/// hashing label embedder), four object queries, one region query and one path; every export is
/// built with `from_mapper` and read back by its peer.
#[test]
fn sim_map_exports_load_in_the_peers() {
    use foundit::sim_source::{PoseBook, SimRun, SimSegmenter, SimTextEncoder};
    use foundit::{Anchoring, Config, Mapper};
    use memory::TextEncoder;
    use sim::{
        EncoderOracle, EncoderOracleParams, GfmOracle, GfmParams, HashingEmbedder, Intrinsics,
        LabelEmbedder, SegmenterOracle, SegmenterParams, TrajectoryParams, World, WorldParams,
    };

    let world = World::generate(&WorldParams::default()).unwrap();
    let traj = TrajectoryParams::default();
    let all = world.trajectory(&traj).unwrap();
    let poses = &all[..240.min(all.len())];
    let k = Intrinsics::default();
    let labels = HashingEmbedder::new(HashingEmbedder::DEFAULT_DIM).unwrap();
    let gfm = GfmOracle::new(GfmParams::default()).unwrap();
    let encoder = EncoderOracle::new(labels.clone(), EncoderOracleParams::default());
    let mut config = Config::default();
    config.mapping.camera_height_m = traj.camera_height;
    let dir = tempfile::tempdir().unwrap();
    let mut mapper = Mapper::create(
        config.clone(),
        Anchoring::Projective,
        &dir.path().join("map"),
        labels.dim(),
    )
    .unwrap();
    let book = PoseBook::default();
    let run = SimRun {
        world: &world,
        intrinsics: k,
        poses,
        gfm: Some(&gfm),
        encoder: &encoder,
        pose_book: book.clone(),
    };
    run.run(&mut mapper, |_, _| {}).unwrap();
    let text = SimTextEncoder(&encoder);
    let seg = SimSegmenter {
        world: &world,
        intrinsics: k,
        oracle: SegmenterOracle::new(labels.clone(), SegmenterParams::default()),
        poses: book,
    };
    // Four object classes of the world (the first four labels; some may be outside the first 240
    // frames) and one room kind.
    let mut classes: Vec<String> = Vec::new();
    for o in world.objects() {
        if !classes.contains(&o.label) {
            classes.push(o.label.clone());
        }
    }
    let mut found = 0;
    for q in classes.iter().take(4) {
        found += mapper
            .query_objects(q, &text, &seg)
            .unwrap()
            .result
            .instances()
            .len();
    }
    let stats = mapper.place_stats().unwrap();
    let room = world.rooms()[0].kind.label().to_string();
    let regs = mapper
        .query_regions(&stats, &text.encode_text(&room).unwrap())
        .unwrap();
    let ks = mapper.keyframes();
    let (a, b) = (
        mapper.camera_centre(&ks[0]).unwrap(),
        mapper.camera_centre(&ks[ks.len() - 1]).unwrap(),
    );
    let mut sg = export::from_mapper(
        &mapper,
        region_parts(&room, &regs),
        &ExportOptions::default(),
    )
    .unwrap()
    .with_points(export::sparse_map_from_store(mapper.memory().store(), 16, 20_000).unwrap());
    if let Route::Found(p) = mapper.plan(&a, &b) {
        sg.add_path("first -> last keyframe", &p).unwrap();
    }

    assert_eq!(sg.places.len(), mapper.places().len());
    assert!(sg.places.len() > 20, "{} places", sg.places.len());
    assert_eq!(sg.objects.len(), found);
    assert!(found > 0, "no objects found for {classes:?}");
    assert_eq!(sg.regions.len(), regs.len());
    assert_eq!(sg.trajectory.len(), ks.len());
    assert!(!sg.points.is_empty() && sg.points.len() <= 20_000);
    // Objects stand on (or above) mapped floor: most get a place.
    assert!(
        2 * sg.object_place_edges.len() >= sg.objects.len(),
        "{} of {} objects have a place",
        sg.object_place_edges.len(),
        sg.objects.len()
    );

    let out = dir.path().join("exports");
    let dsg = out.join("scene_graph.dsg.json");
    export::write_spark_dsg(&sg, &dsg).unwrap();
    let got = peer("spark_dsg_load.py", &dsg);
    assert_eq!(got["layers"]["objects"]["nodes"], sg.objects.len());
    assert_eq!(got["layers"]["places"]["nodes"], sg.places.len());
    assert_eq!(got["layers"]["rooms"]["nodes"], sg.regions.len());
    assert_eq!(got["layers"]["places"]["edges"], sg.place_edges.len());
    assert_eq!(
        got["num_edges"],
        sg.place_edges.len() + sg.object_place_edges.len() + sg.region_place_edges.len()
    );
    let json = out.join("scene_graph.json");
    export::write_json(&sg, &json).unwrap();
    assert_eq!(export::read_json(&json).unwrap(), sg);
    let ply = out.join("map.ply");
    let n = export::write_ply(&sg, &ply).unwrap();
    assert_eq!(peer("open3d_ply.py", &ply)["count"], n);
    let (w, h) = export::write_png(&sg, &out.join("map.png"), &TopDownStyle::default()).unwrap();
    assert!(w > 50 && h > 50, "{w} x {h}");
    if let Some(keep) = std::env::var_os("FOUNDIT_EXPORT_KEEP") {
        std::fs::create_dir_all(&keep).unwrap();
        std::fs::copy(out.join("map.png"), Path::new(&keep).join("sim_map.png")).unwrap();
    }
    #[cfg(feature = "rerun")]
    {
        let rrd = out.join("map.rrd");
        export::write_rrd(&sg, &rrd).unwrap();
        let got = peer("rerun_rrd.py", &rrd);
        let bad = rrd_mismatches(&sg, &got);
        assert!(
            bad.is_empty(),
            "rrd differs from the scene graph:\n{}",
            bad.join("\n")
        );
    }
}
