//! Object queries end to end on a small self-contained world (tests/common): stove vs knob,
//! several keyboards, "not present", cache hits, frustum skipping, and cached objects following
//! node transforms after a loop closure (rigid and SL(4)).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{MockImage, MockSegmenter, MockText, TestWorld, WorldBox, intrinsics, look_at};
use memory::cloud::transform_point;
use memory::metrics::clio_quirk_contains;
use memory::store::{KeyframeStore, NewKeyframe};
use memory::{ObjectMemory, OrientedBox, QueryConfig, QueryResult};
use nalgebra::{Matrix4, Point3, Vector3};

const DIM: usize = 64;

fn world() -> TestWorld {
    let b = |class, min: [f64; 3], max: [f64; 3]| WorldBox {
        class,
        min: Point3::from(min),
        max: Point3::from(max),
    };
    let mut boxes = vec![b("stove", [0.0, 0.0, 0.0], [0.8, 0.6, 0.9])];
    for i in 0..4 {
        let x = 0.08 + 0.19 * i as f64;
        boxes.push(b("knob", [x, -0.1, 0.72], [x + 0.1, 0.0, 0.82]));
    }
    boxes.push(b("desk", [2.5, 0.0, 0.0], [4.1, 0.7, 0.72]));
    for i in 0..3 {
        let x = 2.6 + 0.5 * i as f64;
        boxes.push(b("keyboard", [x, 0.15, 0.72], [x + 0.42, 0.32, 0.76]));
    }
    boxes.push(b("sofa", [-1.0, 3.0, 0.0], [1.2, 3.9, 0.8]));
    TestWorld { boxes }
}

fn gt_box(b: &WorldBox) -> OrientedBox {
    OrientedBox::axis_aligned(
        Point3::from((b.min.coords + b.max.coords) / 2.0),
        b.max - b.min,
    )
}

fn build(dir: &std::path::Path, w: &TestWorld) -> ObjectMemory {
    build_noisy(dir, w, 0.0)
}

/// [`build`] with relative depth noise `sigma` per pixel (`d (1 + sigma z)`, the sim GFM's model,
/// seeded per keyframe).
fn build_noisy(dir: &std::path::Path, w: &TestWorld, sigma: f64) -> ObjectMemory {
    use rand::{RngExt, SeedableRng};
    let k = intrinsics(160, 120);
    let mut store = KeyframeStore::create(dir, DIM).unwrap();
    store.set_durable(false);
    let cfg = QueryConfig {
        // the mock segmenter's masks are exact: no edge erosion needed
        cloud: memory::cloud::CloudParams {
            erode_radius: 0,
            ..Default::default()
        },
        ..QueryConfig::default()
    };
    let mut mem = ObjectMemory::new(store, cfg);
    let enc = MockImage { dim: DIM, world: w };
    let mut poses = Vec::new();
    // views of the stove (front), of the desk (front), of the sofa, and overview shots
    for (eye, target) in [
        ([0.4, -1.0, 1.7], [0.4, 0.2, 0.7]),
        ([-0.2, -1.1, 1.7], [0.4, 0.3, 0.6]),
        ([1.0, -1.0, 1.6], [0.4, 0.2, 0.7]),
        ([3.3, -1.0, 1.5], [3.3, 0.3, 0.7]),
        ([2.6, -1.2, 1.4], [3.4, 0.3, 0.7]),
        ([4.2, -1.1, 1.3], [3.2, 0.3, 0.7]),
        ([0.1, 1.3, 1.3], [0.1, 3.4, 0.4]),
        ([1.6, -3.5, 2.5], [1.6, 0.5, 0.5]),
        ([1.6, 5.5, 2.0], [0.5, 3.0, 0.4]),
    ] {
        poses.push(look_at(Point3::from(eye), Point3::from(target)));
    }
    let mut nodes = Vec::new();
    for (i, pose) in poses.iter().enumerate() {
        let mut f = w.render(pose, &k);
        if sigma > 0.0 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
            for d in &mut f.depth.data {
                let u: f64 = rng.random_range(f64::EPSILON..1.0);
                let v: f64 = rng.random_range(0.0..1.0);
                let z = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
                *d = (f64::from(*d) * (1.0 + sigma * z)) as f32;
            }
        }
        let kf = NewKeyframe {
            image: f.image,
            depth: f.depth,
            confidence: None,
            intrinsics: k,
            node: i as u64,
            node_from_camera: Matrix4::identity(),
            confidence_threshold: None,
            embedding: vec![],
        };
        mem.insert_keyframe(kf, &enc).unwrap();
        nodes.push((i as u64, *pose));
    }
    mem.set_world_from_nodes(&nodes).unwrap();
    mem
}

fn instances_of<'a>(w: &'a TestWorld, class: &str) -> Vec<&'a WorldBox> {
    w.boxes.iter().filter(|b| b.class == class).collect()
}

#[test]
fn stove_knobs_keyboards_and_not_present() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let mut mem = build(dir.path(), &w);
    let text = MockText { dim: DIM };
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    for (query, class) in [
        ("get the stove", "stove"),
        ("find knob", "knob"),
        ("bring me keyboard", "keyboard"),
        ("sofa", "sofa"),
    ] {
        let out = mem.query(query, &text, &seg).unwrap();
        assert_eq!(out.query, class);
        let QueryResult::Found(found) = &out.result else {
            panic!("{query}: not found {:?}", out.stats)
        };
        let gts = instances_of(&w, class);
        assert_eq!(
            found.len(),
            gts.len(),
            "{query}: {} instances, stats {:?}",
            found.len(),
            out.stats
        );
        for g in &gts {
            let gb = gt_box(g);
            let best = found.iter().map(|f| f.bbox.iou(&gb)).fold(0.0, f64::max);
            // strict hit as Clio's osR counts it (center +- extent both ways)
            let hit = found.iter().any(|f| {
                clio_quirk_contains(&f.bbox, &gb.center) && clio_quirk_contains(&gb, &f.bbox.center)
            });
            eprintln!(
                "{query}: GT {:?} best IoU {best:.3} strict hit {hit}; est {:?}",
                g.min,
                found
                    .iter()
                    .map(|f| (f.bbox.center, f.bbox.extents, f.points.len()))
                    .collect::<Vec<_>>()
            );
            assert!(hit, "{query}: GT instance at {:?} not found", g.min);
            assert!(best > 0.1, "{query}: IoU {best}");
        }
    }
    let calls = seg.calls.get();
    let out = mem.query("piano", &text, &seg).unwrap();
    assert_eq!(out.result, QueryResult::NotPresent);
    assert!(seg.calls.get() > calls, "the segmenter was asked");
    // cache: a rephrased query hits without calling the segmenter
    let calls = seg.calls.get();
    let hit = mem.query("Please get the stove.", &text, &seg).unwrap();
    assert!(hit.from_cache && seg.calls.get() == calls);
    assert_eq!(hit.result.instances().len(), 1);
    let miss_again = mem.query("piano", &text, &seg).unwrap();
    assert!(
        miss_again.from_cache,
        "not present is cached while no keyframe arrives"
    );
}

#[test]
fn frustum_check_skips_keyframes_that_already_see_the_object() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let mut mem = build(dir.path(), &w);
    let text = MockText { dim: DIM };
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    let out = mem.query("stove", &text, &seg).unwrap();
    assert!(out.stats.skipped_seen >= 1, "{:?}", out.stats);
    assert!(
        out.stats.segmenter_calls + out.stats.skipped_seen + out.stats.skipped_unposed
            <= out.stats.candidates
    );
}

#[test]
fn cached_objects_follow_loop_closure_rigid_and_sl4() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let mut mem = build(dir.path(), &w);
    let text = MockText { dim: DIM };
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    let before = mem
        .query("keyboard", &text, &seg)
        .unwrap()
        .result
        .instances()
        .to_vec();
    for correction in [
        Matrix4::new_translation(&Vector3::new(0.5, -0.2, 0.1))
            * nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 0.3).to_homogeneous(),
        {
            let mut h: Matrix4<f64> = Matrix4::new(
                1.05, 0.02, 0.0, 0.1, 0.0, 0.97, 0.03, 0.0, 0.0, 0.01, 1.0, -0.05, 0.002, 0.001,
                0.0, 1.0,
            );
            let d: f64 = h.determinant();
            h /= d.powf(0.25);
            h
        },
    ] {
        let moved: Vec<(u64, Matrix4<f64>)> = (0..mem.store().len() as u64)
            .map(|n| (n, correction * mem.store().world_from_node(n).unwrap()))
            .collect();
        let prev = mem.cached("keyboard").unwrap().result.instances().to_vec();
        mem.set_world_from_nodes(&moved).unwrap();
        let after = mem.cached("keyboard").unwrap();
        assert!(after.from_cache);
        for (a, b) in prev.iter().zip(after.result.instances()) {
            assert_eq!(a.points.len(), b.points.len());
            for (p, q) in a.points.iter().zip(&b.points) {
                assert!((transform_point(&correction, p).unwrap() - q).norm() < 1e-9);
            }
        }
    }
    assert_eq!(before.len(), 3);
}

#[test]
fn unposed_keyframes_are_skipped_and_errors_are_typed() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let mut mem = build(dir.path(), &w);
    // a keyframe whose node has no transform yet
    let f = w.render(
        &look_at(Point3::new(0.4, -1.3, 1.2), Point3::new(0.4, 0.3, 0.7)),
        &intrinsics(160, 120),
    );
    let kf = NewKeyframe {
        image: f.image,
        depth: f.depth,
        confidence: None,
        intrinsics: intrinsics(160, 120),
        node: 999,
        node_from_camera: Matrix4::identity(),
        confidence_threshold: None,
        embedding: vec![],
    };
    mem.insert_keyframe(
        kf,
        &MockImage {
            dim: DIM,
            world: &w,
        },
    )
    .unwrap();
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    let out = mem.query("stove", &MockText { dim: DIM }, &seg).unwrap();
    assert!(out.stats.skipped_unposed >= 1 || out.stats.skipped_seen >= 1);
    assert!(matches!(
        mem.query("chair", &MockText { dim: 8 }, &seg),
        Err(memory::MemoryError::SizeMismatch { .. })
    ));
    // a text that names nothing is refused before any model runs, and is not cached
    let calls = seg.calls.get();
    for text in ["", "   ", "?!", "..."] {
        match mem.query(text, &MockText { dim: DIM }, &seg) {
            Err(memory::MemoryError::EmptyQuery { text: t }) => assert_eq!(t, text),
            other => panic!("{text:?}: expected EmptyQuery, got {other:?}"),
        }
    }
    assert_eq!(
        seg.calls.get(),
        calls,
        "no segmenter call for an empty query"
    );
    assert!(mem.cached_queries().all(|q| !q.is_empty()));
    assert!(mem.cached("").is_none());
    // a query is still answered afterwards, from the cache
    assert!(
        mem.query("stove", &MockText { dim: DIM }, &seg)
            .unwrap()
            .from_cache
    );
    // a setting out of range is refused before the walk, naming the setting
    QueryConfig::default().validate().unwrap();
    let good = *mem.config();
    for (bad, name) in [
        (
            QueryConfig {
                min_extent_m: f64::NAN,
                ..good
            },
            "min_extent_m",
        ),
        (
            QueryConfig {
                min_score_ratio: 1.5,
                ..good
            },
            "min_score_ratio",
        ),
        (
            QueryConfig {
                revisit_angle_deg: -1.0,
                ..good
            },
            "revisit_angle_deg",
        ),
        (
            QueryConfig {
                up: Vector3::zeros(),
                ..good
            },
            "up",
        ),
        (
            QueryConfig {
                cloud: memory::cloud::CloudParams {
                    sor_std_ratio: 0.0,
                    ..good.cloud
                },
                ..good
            },
            "sor_std_ratio",
        ),
    ] {
        mem.set_config(bad);
        match mem.query("stove", &MockText { dim: DIM }, &seg) {
            Err(memory::MemoryError::Invalid { message, .. }) => {
                assert!(message.starts_with(name), "{name}: {message}")
            }
            other => panic!("{name}: expected Invalid, got {other:?}"),
        }
        assert_eq!(mem.cached_queries().count(), 0, "nothing is cached");
    }
    mem.set_config(good);
    assert!(mem.query("stove", &MockText { dim: DIM }, &seg).is_ok());
}

#[test]
fn cache_survives_reopen_and_follows_moved_nodes() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let mut mem = build(dir.path(), &w);
    let text = MockText { dim: DIM };
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    let keyboards = mem
        .query("keyboard", &text, &seg)
        .unwrap()
        .result
        .instances()
        .to_vec();
    assert!(!keyboards.is_empty());
    let absent = mem.query("giraffe", &text, &seg).unwrap();
    assert_eq!(absent.result, memory::QueryResult::NotPresent);
    let cache = dir.path().join("cache.json");
    mem.save_cache(&cache).unwrap();
    // a fresh process: reopen the store, move every node, load the cache
    let store = KeyframeStore::open(dir.path()).unwrap();
    let mut again = ObjectMemory::new(store, *mem.config());
    let shift = Matrix4::new_translation(&Vector3::new(0.3, 0.1, -0.2));
    let moved: Vec<(u64, Matrix4<f64>)> = (0..again.store().len() as u64)
        .map(|n| (n, shift * again.store().world_from_node(n).unwrap()))
        .collect();
    again.set_world_from_nodes(&moved).unwrap();
    assert_eq!(again.load_cache(&cache).unwrap(), 2);
    let hit = again.cached("keyboard").unwrap();
    assert!(hit.from_cache);
    assert_eq!(hit.result.instances().len(), keyboards.len());
    for (a, b) in keyboards.iter().zip(hit.result.instances()) {
        // rebuilt from the camera-frame points with the moved nodes: shifted by exactly `shift`
        assert!((b.bbox.center - (a.bbox.center + Vector3::new(0.3, 0.1, -0.2))).norm() < 1e-9);
        assert_eq!(a.score, b.score);
    }
    assert_eq!(
        again.cached("giraffe").unwrap().result,
        memory::QueryResult::NotPresent
    );
    // a corrupt or foreign file is a typed error and leaves the cache as it was
    std::fs::write(&cache, b"{\"format\":\"x\",\"version\":1,\"entries\":[]}").unwrap();
    assert!(matches!(
        again.load_cache(&cache).unwrap_err(),
        memory::MemoryError::Format { .. }
    ));
    std::fs::write(&cache, b"{\"format\"").unwrap();
    assert!(again.load_cache(&cache).is_err());
    assert!(again.cached("keyboard").is_some());
}

#[test]
fn near_duplicates_of_empty_views_are_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    // keyframe 6 looks at the sofa, away from the desk (no keyboard); offered twice, then a desk
    // view (3)
    let cands = [(6u32, 0.9f32), (6, 0.89), (3, 0.88)];
    let mut mem = build(dir.path(), &w);
    let strict = QueryConfig {
        max_consecutive_empty: 2,
        empty_view_radius_m: 0.0,
        ..*mem.config()
    };
    let off = ObjectMemory::new(KeyframeStore::open(dir.path()).unwrap(), strict);
    let mut nodes = Vec::new();
    for k in 0..mem.store().len() as u64 {
        nodes.push((k, mem.store().world_from_node(k).unwrap()));
    }
    let mut off = off;
    off.set_world_from_nodes(&nodes).unwrap();
    let (r, stats) = off.resolve("keyboard", &cands, &seg).unwrap();
    assert!(
        matches!(r, QueryResult::NotPresent),
        "two empty calls end the walk: {stats:?}"
    );
    assert_eq!(stats.segmenter_calls, 2);
    let on = QueryConfig {
        empty_view_radius_m: 0.5,
        ..strict
    };
    mem = ObjectMemory::new(mem.into_store(), on);
    let (r, stats) = mem.resolve("keyboard", &cands, &seg).unwrap();
    assert_eq!(stats.skipped_similar_empty, 1);
    assert_eq!(stats.segmenter_calls, 2);
    assert!(matches!(r, QueryResult::Found(_)), "{stats:?}");
}

/// Keyboards (4 cm thick) under 1 % per-pixel depth noise: their fitted boxes are 3 cm too tall
/// on average (noise along the oblique rays); with `depth_noise` set to the noise (the moment of
/// every fused view's rays) the excess falls below 0.6 of that (measured 1.5 cm), the 42 cm side
/// stays within 5 % and no side falls below the truth. Both configurations query the same
/// keyframes.
#[test]
fn depth_noise_shrinks_the_noise_out_of_fused_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let w = world();
    let text = MockText { dim: DIM };
    let seg = MockSegmenter {
        world: &w,
        min_pixels: 20,
        calls: Default::default(),
    };
    let mem = build_noisy(dir.path(), &w, 0.01);
    let base = *mem.config();
    let nodes: Vec<(u64, Matrix4<f64>)> = (0..mem.store().len() as u64)
        .map(|k| (k, mem.store().world_from_node(k).unwrap()))
        .collect();
    let mut store = Some(mem.into_store());
    let mut height_error = |sigma: f64| {
        let mut m = ObjectMemory::new(
            store.take().unwrap(),
            QueryConfig {
                depth_noise: sigma,
                ..base
            },
        );
        m.set_world_from_nodes(&nodes).unwrap();
        let out = m.query("keyboard", &text, &seg).unwrap();
        let found = out.result.instances().to_vec();
        let mut err = 0.0;
        for g in instances_of(&w, "keyboard") {
            let gb = gt_box(g);
            let f = found
                .iter()
                .max_by(|a, b| a.bbox.iou(&gb).total_cmp(&b.bbox.iou(&gb)))
                .expect("a keyboard box");
            let c = f.bbox.canonical();
            eprintln!("sigma {sigma}: {:?} vs {:?}", c.extents, gb.extents);
            // the long side is seen whole, and no side is shrunk below the truth
            assert!(
                (c.extents[0] / gb.extents[0] - 1.0).abs() < 0.05,
                "{:?}",
                c.extents
            );
            for j in 1..3 {
                assert!(c.extents[j] > 0.95 * gb.extents[j], "{:?}", c.extents);
            }
            err += (c.extents[2] - gb.extents[2]).abs();
        }
        store = Some(m.into_store());
        err / 3.0
    };
    let plain = height_error(0.0);
    let shrunk = height_error(0.01);
    eprintln!("mean keyboard height error: {plain:.4} m plain, {shrunk:.4} m shrunk");
    assert!(plain > 0.02, "the noise inflates the boxes: {plain}");
    assert!(shrunk < 0.6 * plain, "{shrunk} vs {plain}");
}
