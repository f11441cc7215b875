//! The `foundit` commands end to end on a short stretch of the simulated trajectory: `map` with an
//! interruption (a submap limit, and a killed process) continues where it stopped and builds the
//! same map as an uninterrupted run; `query`, `region`, `path` and `eval` answer from the saved map
//! in new processes; a TUM sequence written by the simulator maps like the simulator's own input.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use foundit::commands::{self, InputFormat, LabelChoice, LabelSource, MapOptions, ModelsFile};
use serde_json::Value;

use crate::common::{bin, python, run, run_err, run_json};

/// Frames of the trajectory used here (stride 2: 60 frames, 4-5 submaps).
const FRAMES: usize = 120;

fn map_args(out: &Path, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "map",
        "--format",
        "sim",
        "--labels",
        "hashing",
        "--frames",
        &FRAMES.to_string(),
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn map_file(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join("map.json")).unwrap()).unwrap()
}

/// The parts of two maps that must agree: keyframes (frame indices), submap transforms, places.
fn assert_same_map(a: &Path, b: &Path) {
    let (ma, mb) = (map_file(a), map_file(b));
    let frames = |m: &Value| -> Vec<u64> {
        m["keyframes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k["frame_index"].as_u64().unwrap())
            .collect()
    };
    assert_eq!(frames(&ma), frames(&mb), "keyframes differ");
    let subs = |m: &Value| -> Vec<Vec<f64>> {
        m["submaps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                s["world_from_submap"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect()
            })
            .collect()
    };
    let (sa, sb) = (subs(&ma), subs(&mb));
    assert_eq!(sa.len(), sb.len());
    for (x, y) in sa.iter().zip(&sb) {
        for (p, q) in x.iter().zip(y) {
            assert!((p - q).abs() < 1e-9, "submap transforms differ: {p} vs {q}");
        }
    }
    assert!(ma["finished"].as_bool().unwrap() && mb["finished"].as_bool().unwrap());
    let pa = foundit::Mapper::open(a).unwrap();
    let pb = foundit::Mapper::open(b).unwrap();
    assert_eq!(pa.places().len(), pb.places().len());
    assert_eq!(pa.memory().store().len(), pb.memory().store().len());
}

#[test]
fn map_resumes_after_interruptions_and_commands_answer_from_the_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("full");
    let args = map_args(&full, &[]);
    let v = run_json(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(v["finished"], true);
    assert!(v["submaps"].as_u64().unwrap() >= 3, "{v}");
    // a finished map: rerunning does nothing
    let again = run_json(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(again["new_submaps"], 0);
    assert_eq!(again["frames_read"], 0);

    // interrupted by a submap limit, then continued
    let stepped = tmp.path().join("stepped");
    let a1 = map_args(&stepped, &["--max-submaps", "2"]);
    let v1 = run_json(&a1.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(v1["finished"], false);
    assert_eq!(v1["submaps"], 2);
    let a2 = map_args(&stepped, &[]);
    let v2 = run_json(&a2.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(v2["resumed"], true);
    assert_same_map(&full, &stepped);

    // killed mid-run (SIGKILL once two submaps are saved), then continued
    let killed = tmp.path().join("killed");
    let mut child = Command::new(bin())
        .args(map_args(&killed, &[]))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        let done = killed.join("map.json").exists()
            && std::fs::read(killed.join("map.json"))
                .ok()
                .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
                .is_some_and(|m| m["submaps"].as_array().is_some_and(|s| s.len() >= 2));
        if done || child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "mapping stalled");
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    let v3 = run_json(
        &map_args(&killed, &[])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert_eq!(v3["finished"], true);
    assert_same_map(&full, &killed);

    // a different input for an existing map is refused
    let other = run_err(&[
        "map",
        "--format",
        "sim",
        "--labels",
        "hashing",
        "--frames",
        "80",
        "--out",
        full.to_str().unwrap(),
    ]);
    assert!(other.contains("was mapped from"), "{other}");

    // queries in new processes
    let m = full.to_str().unwrap();
    let world = sim::World::generate(&sim::WorldParams::default()).unwrap();
    let q = run_json(&["query", m, "get the sofa"]);
    assert_eq!(q["query"], "sofa");
    assert_eq!(q["from_cache"], false);
    let absent = run_json(&["query", m, "piano"]);
    assert!(world.class_id("piano").is_none());
    assert_eq!(absent["status"], "not_present");
    let cached = run_json(&["query", m, "sofa"]);
    assert_eq!(
        cached["from_cache"], true,
        "the cache is saved with the map"
    );
    assert_eq!(cached["instances"], q["instances"]);
    if q["status"] == "found" {
        // each box centre lies near a true sofa (the map frame is metric and gravity-aligned, so
        // compare heights, which need no alignment, within 0.5 m)
        let truth: Vec<f64> = world
            .objects()
            .iter()
            .filter(|o| o.label == "sofa")
            .map(|o| o.obb.center.z)
            .collect();
        for inst in q["instances"].as_array().unwrap() {
            let z = inst["box"]["center"][2].as_f64().unwrap();
            assert!(
                truth.iter().any(|t| (t - z).abs() < 0.5),
                "sofa at height {z}"
            );
            assert!(!inst["keyframes"].as_array().unwrap().is_empty());
        }
    }
    let r = run_json(&["region", m, "living room"]);
    assert_eq!(r["query"], "living room");
    assert!(r["regions"].is_array());
    let p = run_json(&["path", m, "--from", "0,0,0", "--to", "0.5,0.5,0"]);
    assert!(
        p["status"] == "found" || p["status"] == "unreachable",
        "{p}"
    );
    if p["status"] == "found" {
        assert!(p["length_m"].as_f64().unwrap() >= 0.0);
        // the ends' distances from the asked points
        let pts = p["points"].as_array().unwrap();
        let xyz = |v: &Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_f64().unwrap())
                .collect()
        };
        let (first, last) = (xyz(&pts[0]), xyz(&pts[pts.len() - 1]));
        let d = |a: &[f64], b: [f64; 3]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let snap = &p["snap_m"];
        assert!(
            (snap["from"].as_f64().unwrap() - d(&first, [0.0; 3])).abs() < 1e-9,
            "{p}"
        );
        assert!(
            (snap["to"].as_f64().unwrap() - d(&last, [0.5, 0.5, 0.0])).abs() < 1e-9,
            "{p}"
        );
    }
    let bad = run_err(&["path", m, "--from", "0,0", "--to", "sofa"]);
    assert!(bad.contains("X,Y,Z"), "{bad}");
    // a text that names nothing is an error of every query command, and is not cached
    for args in [
        vec!["query", m, "?!"],
        vec!["region", m, ""],
        vec!["path", m, "--from", "0,0,0", "--to", " . "],
    ] {
        let bad = run_err(&args);
        assert!(bad.contains("names nothing"), "{args:?}: {bad}");
    }
    let cache: Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("cache.json")).unwrap()).unwrap();
    let cached: Vec<&str> = cache["entries"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["query"].as_str().unwrap())
        .collect();
    assert!(
        cached.contains(&"sofa") && !cached.contains(&""),
        "{cached:?}"
    );
    // a truncated map file or places file, cut at a third, a half and two thirds: an error that
    // names the file and the position; the map opens again once the file is whole
    let places_file = map_file(&full)["places_file"].as_str().unwrap().to_owned();
    for name in ["map.json", places_file.as_str()] {
        let path = full.join(name);
        let whole = std::fs::read(&path).unwrap();
        for cut in [whole.len() / 3, whole.len() / 2, whole.len() * 2 / 3] {
            std::fs::write(&path, &whole[..cut]).unwrap();
            let bad = run_err(&["region", m, "living room"]);
            // (the parser's message depends on where the cut falls: "EOF while parsing ..." or,
            // inside a map key written as a quoted number, "expected `\"`")
            assert!(
                bad.contains(name) && bad.contains(" column "),
                "{name} cut at {cut}: {bad}"
            );
        }
        std::fs::write(&path, &whole).unwrap();
    }
    assert_eq!(run_json(&["region", m, "living room"]), r);

    // exports of the saved map, with a region query and a planned path
    for (format, file) in [
        ("json", "sg.json"),
        ("spark-dsg", "dsg.json"),
        ("ply", "map.ply"),
        ("png", "map.png"),
    ] {
        let out = tmp.path().join(file);
        let v = run_json(&[
            "export",
            m,
            "--format",
            format,
            "--out",
            out.to_str().unwrap(),
            "--regions",
            "living room",
            "--points",
            "5000",
        ]);
        assert!(out.exists(), "{format}: {v}");
        assert_eq!(v["format"], format);
        let places = foundit::Mapper::open(&full).unwrap().places().len();
        assert_eq!(v["counts"]["places"].as_u64().unwrap() as usize, places);
        if format == "json" {
            let g = foundit::export::read_json(&out).unwrap();
            assert_eq!(g.places.len(), places);
            // the cached sofa query is in the object layer, the absent piano is not
            assert!(g.objects.iter().all(|o| o.query != "piano"));
            // the export's prepared region index answers as the one-shot `region` command did
            let one_shot = r["regions"].as_array().unwrap();
            assert_eq!(g.regions.len(), one_shot.len());
            for (a, b) in g.regions.iter().zip(one_shot) {
                assert_eq!(a.id, b["id"].as_str().unwrap());
                assert_eq!(a.places.len(), b["places"].as_array().unwrap().len());
                assert!(
                    (a.score - b["score"].as_f64().unwrap()).abs() < 1e-9,
                    "{}",
                    a.id
                );
                for k in 0..3 {
                    let c = b["centroid"][k].as_f64().unwrap();
                    assert!((a.centroid[k] - c).abs() < 1e-9, "{}", a.id);
                }
            }
        }
    }
    let bad = run_err(&["export", m, "--format", "obj"]);
    assert!(bad.contains("unknown export format"), "{bad}");

    // SG3D on the map with the offline baseline agent: transcripts saved
    let sg = run_json(&["eval", "sg3d", m]);
    assert_eq!(sg["agent"], "baseline");
    let (s, t) = (sg["s_acc"].as_f64().unwrap(), sg["t_acc"].as_f64().unwrap());
    assert!((0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t) && t <= s + 1e-12);
    assert!(full.join("sg3d").join("task-0.json").exists());
}

#[test]
fn eval_commands_score_known_answers() {
    let tmp = tempfile::tempdir().unwrap();
    let world = sim::World::generate(&sim::WorldParams::default()).unwrap();
    // Clio: the ground truth as its own prediction is perfect; one box moved far is a miss.
    let tasks = sim::export::clio_tasks(&world);
    let gt = tmp.path().join("tasks.yaml");
    sim::export::write_clio_tasks(&gt, &tasks).unwrap();
    let parsed = memory::metrics::parse_clio_tasks(&std::fs::read_to_string(&gt).unwrap()).unwrap();
    let perfect: memory::metrics::Tasks<memory::metrics::ScoredBox> = parsed
        .iter()
        .map(|(q, boxes)| {
            (
                q.clone(),
                boxes
                    .iter()
                    .map(|b| memory::metrics::ScoredBox {
                        bbox: *b,
                        score: 1.0,
                    })
                    .collect(),
            )
        })
        .collect();
    let pred = tmp.path().join("pred.yaml");
    std::fs::write(&pred, memory::metrics::write_clio_predictions(&perfect)).unwrap();
    let v = run_json(&[
        "eval",
        "clio",
        "--gt",
        gt.to_str().unwrap(),
        "--pred",
        pred.to_str().unwrap(),
    ]);
    for k in ["strict_recall", "weak_recall", "iou", "precision"] {
        assert!((v[k].as_f64().unwrap() - 1.0).abs() < 1e-9, "{k}: {v}");
    }
    // JSON of the same structure is accepted too
    let gj = tmp.path().join("tasks.json");
    let conv = Command::new(python())
        .args([
            "-c",
            "import json, sys, yaml; json.dump(yaml.safe_load(open(sys.argv[1])), open(sys.argv[2], 'w'))",
            pred.to_str().unwrap(),
            gj.to_str().unwrap(),
        ])
        .status()
        .unwrap();
    assert!(
        conv.success(),
        "PyYAML in the venv converts the predictions to JSON"
    );
    let vj = run_json(&[
        "eval",
        "clio",
        "--gt",
        gt.to_str().unwrap(),
        "--pred",
        gj.to_str().unwrap(),
    ]);
    assert_eq!(vj["strict_recall"], v["strict_recall"]);

    // Rooms: the truth scores 1/1; merging everything into one room keeps recall, loses precision
    let rooms = sim::export::room_points(&world, 0.05);
    let rg = tmp.path().join("rooms_gt.json");
    sim::export::write_room_points(&rg, &rooms).unwrap();
    let v = run_json(&[
        "eval",
        "rooms",
        "--gt",
        rg.to_str().unwrap(),
        "--pred",
        rg.to_str().unwrap(),
    ]);
    assert!((v["precision"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{v}");
    assert!((v["recall"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{v}");
    let all: Vec<[f64; 3]> = rooms.iter().flat_map(|r| r.points.clone()).collect();
    let merged = serde_json::json!([{ "id": 0, "label": "all", "points": all }]);
    let rp = tmp.path().join("rooms_pred.json");
    std::fs::write(&rp, merged.to_string()).unwrap();
    let v = run_json(&[
        "eval",
        "rooms",
        "--gt",
        rg.to_str().unwrap(),
        "--pred",
        rp.to_str().unwrap(),
    ]);
    assert!((v["recall"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{v}");
    let largest = rooms.iter().map(|r| r.points.len()).max().unwrap() as f64;
    let expect = largest / all.len() as f64;
    assert!(
        (v["precision"].as_f64().unwrap() - expect).abs() < 0.02,
        "one merged room: precision {v} vs largest share {expect}"
    );
    // malformed input is a clear error
    std::fs::write(&rp, "{\"rooms\": 3}").unwrap();
    let e = run_err(&[
        "eval",
        "rooms",
        "--gt",
        rg.to_str().unwrap(),
        "--pred",
        rp.to_str().unwrap(),
    ]);
    assert!(e.contains("rooms_pred.json"), "{e}");
    // ground truth without a room point is an error too, not a score of 0 (an empty
    // prediction still scores 0 against real ground truth)
    let empty = tmp.path().join("rooms_empty.json");
    for text in ["[]", "[{\"id\": 0, \"label\": \"hall\", \"points\": []}]"] {
        std::fs::write(&empty, text).unwrap();
        let (g, p) = (empty.to_str().unwrap(), rg.to_str().unwrap());
        let e = run_err(&["eval", "rooms", "--gt", g, "--pred", p]);
        assert!(e.contains("no room points"), "{text}: {e}");
        let v = run_json(&["eval", "rooms", "--gt", p, "--pred", g]);
        assert_eq!(
            (v["precision"].as_f64(), v["recall"].as_f64()),
            (Some(0.0), Some(0.0))
        );
    }
}

/// A child process that is killed when a failing test unwinds past it.
struct KillOnDrop(Option<std::process::Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn tum_sequence_from_the_simulator_maps_like_the_simulator() {
    let tmp = tempfile::tempdir().unwrap();
    let world = sim::World::generate(&sim::WorldParams::default()).unwrap();
    let tp = sim::TrajectoryParams::default();
    let poses = world.trajectory(&tp).unwrap();
    let k = sim::Intrinsics::default();
    let tum = tmp.path().join("tum");
    let n = foundit::sim_source::write_tum_sequence(&world, &k, &poses[..FRAMES], 1, &tum).unwrap();
    assert_eq!(n, FRAMES);
    let labels = LabelSource::default();
    let models = ModelsFile {
        sim: Some(commands::SimModelSpec {
            seed: 0,
            labels: LabelChoice::Hashing,
            posed: true,
        }),
        onnx: None,
    };
    let base = MapOptions {
        format: InputFormat::Sim,
        input: None,
        out: tmp.path().join("sim-posed"),
        config: None,
        models: Some(models.clone()),
        seed: 0,
        labels: LabelChoice::Hashing,
        frames: Some(FRAMES),
        max_submaps: None,
        live: None,
    };
    let a = commands::map(&base, &labels, |_| {}, || false).unwrap();
    let from_tum = MapOptions {
        format: InputFormat::Tum,
        input: Some(tum.clone()),
        out: tmp.path().join("tum-map"),
        ..base.clone()
    };
    let b = commands::map(&from_tum, &labels, |_| {}, || false).unwrap();
    assert_eq!(a["keyframes"], b["keyframes"], "{a} vs {b}");
    assert_eq!(a["submaps"], b["submaps"]);
    let (ma, mb) = (
        foundit::Mapper::open(&base.out).unwrap(),
        foundit::Mapper::open(&from_tum.out).unwrap(),
    );
    let fa: Vec<usize> = ma.keyframes().iter().map(|k| k.frame_index).collect();
    let fb: Vec<usize> = mb.keyframes().iter().map(|k| k.frame_index).collect();
    assert_eq!(fa, fb, "same images, same keyframes");
    // Depth differs only by TUM's 0.2 mm quantization, but that tilts each submap's fitted ground
    // plane by a hair and with it the tile grid, so tiles differ one by one: compare the floor
    // they cover (tile footprints rasterized at 5 cm), IoU >= 0.85.
    let cover = |m: &foundit::Mapper| -> std::collections::HashSet<(i64, i64)> {
        let half = m.config().places.tile_size / 2.0;
        let mut set = std::collections::HashSet::new();
        for p in m.places().graph().node_weights() {
            let (x0, x1) = (
                ((p.centre.x - half) / 0.05).round() as i64,
                ((p.centre.x + half) / 0.05).round() as i64,
            );
            let (y0, y1) = (
                ((p.centre.y - half) / 0.05).round() as i64,
                ((p.centre.y + half) / 0.05).round() as i64,
            );
            for i in x0..x1 {
                for j in y0..y1 {
                    set.insert((i, j));
                }
            }
        }
        set
    };
    let (ca, cb) = (cover(&ma), cover(&mb));
    let iou = ca.intersection(&cb).count() as f64 / ca.union(&cb).count().max(1) as f64;
    eprintln!(
        "places: {} (sim) vs {} (TUM), covered-floor IoU {iou:.3}",
        ma.places().len(),
        mb.places().len()
    );
    assert!(!ca.is_empty() && iou >= 0.85, "covered-floor IoU {iou}");
    // The same sequence in real time: frame lines appended to a list file while `foundit map
    // --realtime` tails it; a query meanwhile opens the live map read-only, a second writer is
    // refused; the result equals the batch TUM map.
    let list = tum.join("live.txt");
    let gt_lines: Vec<String> = std::fs::read_to_string(tum.join("groundtruth.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().skip(1).collect::<Vec<_>>().join(" "))
        .collect();
    let lines: Vec<String> = (0..FRAMES)
        .map(|i| format!("rgb/{i:06}.png depth/{i:06}.png {}", gt_lines[i]))
        .collect();
    // The first part ends with the frame that completes the first submap, so the mapper must
    // save that submap while it waits for the next line: it used to save a submap only once its
    // keyframe files were written as seen between frames, and blocked on the missing line
    // before the background writer was done (on a loaded CI machine, with frames left in the
    // first part; the map stayed without submaps until the idle limit ended the input).
    let first_part = fb[15] + 1;
    std::fs::write(&list, lines[..first_part].join("\n") + "\n").unwrap();
    let models_toml = tmp.path().join("models.toml");
    std::fs::write(
        &models_toml,
        "[sim]\nseed = 0\nlabels = \"hashing\"\nposed = true\n",
    )
    .unwrap();
    let live_map = tmp.path().join("live-map");
    let intrinsics = tum.join("intrinsics.json");
    let live_args = |out: &Path| -> Vec<String> {
        let paths =
            [list.as_path(), &intrinsics, &models_toml, out].map(|p| p.display().to_string());
        let [l, i, m, o] = paths;
        [
            "map",
            "--realtime",
            "--input",
            &l,
            "--intrinsics",
            &i,
            "--models",
            &m,
            "--out",
            &o,
        ]
        .map(String::from)
        .to_vec()
    };
    // a depth scale that is not a positive number is refused before anything is read or made
    let bad_out = tmp.path().join("bad-live-map");
    for scale in ["0", "-5000", "nan"] {
        let mut args = live_args(&bad_out);
        args.push(format!("--depth-scale={scale}"));
        let err = run_err(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(err.contains("--depth-scale"), "{scale}: {err}");
        assert!(!bad_out.exists(), "no map folder is made");
    }
    // The list ends with `END`; the idle limit only ends a run whose test died before appending
    // it, so it outlasts the query and the refused second writer below however loaded the machine
    // is (here the first submap appears after 1.7 s; the query and the second writer take 0.2 s).
    let mut child = KillOnDrop(Some(
        Command::new(bin())
            .args(live_args(&live_map))
            .args(["--idle-s", "900"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    ));
    let t0 = Instant::now();
    let has_submap = |dir: &Path| {
        std::fs::read(dir.join("map.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .is_some_and(|m| m["submaps"].as_array().is_some_and(|s| !s.is_empty()))
    };
    while !has_submap(&live_map) {
        assert!(
            child.0.as_mut().unwrap().try_wait().unwrap().is_none(),
            "the live mapper exited early"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "live mapping stalled"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let t_first = t0.elapsed();
    let during = run_json(&["query", live_map.to_str().unwrap(), "sofa"]);
    assert!(during["status"].is_string(), "{during}");
    let second = run_err(
        &map_args(&live_map, &[])
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(second.contains("being mapped by process"), "{second}");
    eprintln!(
        "live: first submap after {:.1} s, query and second writer {:.1} s",
        t_first.as_secs_f64(),
        (t0.elapsed() - t_first).as_secs_f64()
    );
    let mut rest = lines[first_part..].join("\n");
    rest.push_str("\nEND\n");
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&list)
        .unwrap();
    std::io::Write::write_all(&mut f, rest.as_bytes()).unwrap();
    drop(f);
    let out = child.0.take().unwrap().wait_with_output().unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_str(
        String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(v["finished"], true, "{v}");
    assert!(v["fps"].as_f64().unwrap() > 0.0);
    let ml = foundit::Mapper::open(&live_map).unwrap();
    let fl: Vec<usize> = ml.keyframes().iter().map(|k| k.frame_index).collect();
    assert_eq!(
        fl, fb,
        "real-time and batch mapping of the same frames agree"
    );
    assert_eq!(ml.places().len(), mb.places().len());
    drop(ml);

    // and an object query finds the same boxes within 2 cm
    let qa = commands::query(&base.out, "sofa", &labels, None).unwrap();
    let qb = commands::query(&from_tum.out, "sofa", &labels, None).unwrap();
    assert_eq!(qa["status"], qb["status"]);
    let ia = qa["instances"].as_array().unwrap();
    let ib = qb["instances"].as_array().unwrap();
    assert_eq!(ia.len(), ib.len());
    for (x, y) in ia.iter().zip(ib) {
        for d in 0..3 {
            let (p, q) = (
                x["box"]["center"][d].as_f64().unwrap(),
                y["box"]["center"][d].as_f64().unwrap(),
            );
            assert!((p - q).abs() < 0.02, "box centres {p} vs {q}");
        }
    }
}

/// The demo's map records how it was made and the keyframes' true poses, so the query commands
/// reopen it with the demo's models: in a new process each object the demo found is found again
/// with as many instances (the walk is deterministic), and a region query answers.
#[test]
fn the_demo_map_answers_queries_in_a_new_process() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let o = out.to_str().unwrap();
    let out_run = run(&[
        "demo", "--seed", "0", "--frames", "150", "--labels", "hashing", "--out", o,
    ]);
    assert!(
        out_run.status.success(),
        "{}",
        String::from_utf8_lossy(&out_run.stderr)
    );
    let metrics: Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let found: Vec<(String, u64)> = metrics["objects"]["queries"]
        .as_object()
        .unwrap()
        .iter()
        .filter_map(|(q, r)| {
            let n = r["found"].as_u64().unwrap();
            (n > 0).then(|| (q.clone(), n))
        })
        .collect();
    assert!(found.len() >= 3, "the demo found too little: {found:?}");
    let map = out.join("map");
    let m = map.to_str().unwrap();
    for (q, n) in found.iter().take(3) {
        let v = run_json(&["query", m, q]);
        assert_eq!(v["status"], "found", "{q}: {v}");
        assert_eq!(v["instances"].as_array().unwrap().len() as u64, *n, "{q}");
    }
    let r = run_json(&["region", m, "kitchen"]);
    assert!(r["regions"].is_array(), "{r}");

    // `--reuse-map` evaluates the same map again without mapping: with the same settings every
    // object figure and answer is the first run's (the walk is deterministic and the cache was
    // dropped, so each query ran again: its segmenter calls are counted anew).
    fn demo<'a>(seed: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
        let mut args = vec![
            "demo",
            "--seed",
            seed,
            "--frames",
            "150",
            "--labels",
            "hashing",
            "--out",
            out,
            "--reuse-map",
        ];
        args.extend_from_slice(extra);
        args
    }
    let again = run(&demo("0", o, &[]));
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(stderr.contains("reusing the map"), "{stderr}");
    assert!(!stderr.contains("mapping: frame"), "{stderr}");
    let reused: Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    for key in [
        "strict_recall",
        "weak_recall",
        "iou",
        "clio",
        "segmenter_calls",
    ] {
        assert_eq!(reused["objects"][key], metrics["objects"][key], "{key}");
    }
    for (q, r) in metrics["objects"]["queries"].as_object().unwrap() {
        assert_eq!(reused["objects"]["queries"][q]["found"], r["found"], "{q}");
    }
    for key in ["rooms", "paths", "trajectory", "agent", "map"] {
        assert_eq!(reused[key], metrics[key], "{key}");
    }
    // the paper's four components come from the map as saved (its save and background-write
    // figures also count the saves that followed the first run's metrics)
    for key in [
        "gfm",
        "geometric_mapping",
        "object_memory",
        "places_regions",
    ] {
        let t = "timing_ms_per_submap";
        assert_eq!(reused[t][key], metrics[t][key], "{key}");
    }

    // A query-time setting takes effect (every box then at least 0.4 m along each axis, and
    // `foundit query` answers with it from the saved map); a mapping-time one, another seed or a
    // missing map is refused with the reason, and the map is left as it was.
    let cfg = tmp.path().join("floor.toml");
    std::fs::write(&cfg, "[memory]\nmin_extent_m = 0.4\n").unwrap();
    let c = cfg.to_str().unwrap();
    let floor = run(&demo("0", o, &["--config", c]));
    assert!(
        floor.status.success(),
        "{}",
        String::from_utf8_lossy(&floor.stderr)
    );
    let (q, _) = &found[0];
    let v = run_json(&["query", m, q]);
    for inst in v["instances"].as_array().unwrap() {
        for e in inst["box"]["extents"].as_array().unwrap() {
            assert!(e.as_f64().unwrap() >= 0.4 - 1e-9, "{q}: {inst}");
        }
    }
    let map_json = std::fs::read(map.join("map.json")).unwrap();
    std::fs::write(&cfg, "[submap]\npoint_stride = 3\n").unwrap();
    let err = run_err(&demo("0", o, &["--config", c]));
    assert!(err.contains("other mapping settings"), "{err}");
    let err = run_err(&demo("1", o, &[]));
    assert!(err.contains("it was made by"), "{err}");
    assert_eq!(std::fs::read(map.join("map.json")).unwrap(), map_json);
    let empty = tmp.path().join("empty");
    let err = run_err(&demo("0", empty.to_str().unwrap(), &[]));
    assert!(err.contains("there is no map"), "{err}");
}

/// `demo --posed` maps on the frames' true depth and poses (the paper's setup for its object
/// table): the map's trajectory is the true one (ATE at rounding level, alignment scale 1) where
/// the GFM oracle's map drifts, its metrics say which geometry made them, and the map is reused
/// only by a run that asks for the same geometry.
#[test]
fn the_posed_demo_maps_on_the_true_geometry() {
    let tmp = tempfile::tempdir().unwrap();
    let metrics = |out: &std::path::Path| -> Value {
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap()
    };
    let base = [
        "demo", "--seed", "0", "--frames", "96", "--labels", "hashing",
    ];
    let posed = tmp.path().join("posed");
    let gfm = tmp.path().join("gfm");
    let (p, g) = (posed.to_str().unwrap(), gfm.to_str().unwrap());
    for (out, extra) in [(p, &["--posed"][..]), (g, &[][..])] {
        let mut args = base.to_vec();
        args.extend_from_slice(&["--out", out]);
        args.extend_from_slice(extra);
        let line = run_json(&args);
        assert!(line["objects.iou"].is_number(), "{line}");
    }
    let (mp, mg) = (metrics(&posed), metrics(&gfm));
    assert_eq!(mp["geometry"], "posed");
    assert_eq!(mg["geometry"], "gfm_oracle");
    let ate = |m: &Value| m["trajectory"]["ate_rmse_m"].as_f64().unwrap();
    let scale = |m: &Value| m["trajectory"]["alignment_scale"].as_f64().unwrap();
    assert!(ate(&mp) < 1e-9, "posed ATE {}", ate(&mp));
    assert!(
        (scale(&mp) - 1.0).abs() < 1e-9,
        "posed scale {}",
        scale(&mp)
    );
    // the oracle's drift and per-submap scale: millimetres at least, after alignment
    assert!(ate(&mg) > 1e-3, "GFM-oracle ATE {}", ate(&mg));
    assert_eq!(mp["map"]["keyframes"], mg["map"]["keyframes"]);
    // the map records its geometry: reusing it needs the same choice
    let mut again = base.to_vec();
    again.extend_from_slice(&["--out", p, "--reuse-map"]);
    let err = run_err(&again);
    assert!(err.contains("it was made by"), "{err}");
    again.push("--posed");
    let line = run_json(&again);
    assert_eq!(line["objects.iou"], mp["objects"]["iou"], "{line}");
}
