//! The candidate walk and instance formation on small worlds with known truth (tests/common):
//! patience over spatially distinct empty views, touching parts kept apart, a second side of an
//! object fused into it (revisits), instances beyond the first view's border found from a view
//! that also shows found ones (novel surface), and occluded objects not fused through the mask
//! votes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{MockImage, MockSegmenter, TestWorld, WorldBox, intrinsics, look_at};
use memory::cloud::CloudParams;
use memory::metrics::clio_quirk_contains;
use memory::store::{KeyframeStore, NewKeyframe};
use memory::{ObjectInstance, ObjectMemory, OrientedBox, QueryConfig, QueryResult};
use nalgebra::{Matrix4, Point3};

const DIM: usize = 32;

fn b(class: &'static str, min: [f64; 3], max: [f64; 3]) -> WorldBox {
    WorldBox {
        class,
        min: Point3::from(min),
        max: Point3::from(max),
    }
}

fn gt_box(b: &WorldBox) -> OrientedBox {
    OrientedBox::axis_aligned(
        Point3::from((b.min.coords + b.max.coords) / 2.0),
        b.max - b.min,
    )
}

/// A store holding one keyframe per `(eye, target)` view (node = keyframe id, posed), with depth
/// multiplied by `1 + noise * r`, `r` a deterministic pseudo-random number in [-1, 1].
fn memory_of(
    dir: &std::path::Path,
    w: &TestWorld,
    views: &[([f64; 3], [f64; 3])],
    noise: f32,
    cfg: QueryConfig,
) -> ObjectMemory {
    let k = intrinsics(240, 180);
    let mut store = KeyframeStore::create(dir, DIM).unwrap();
    store.set_durable(false);
    let mut mem = ObjectMemory::new(store, cfg);
    let enc = MockImage { dim: DIM, world: w };
    let mut nodes = Vec::new();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    for (i, (eye, target)) in views.iter().enumerate() {
        let pose = look_at(Point3::from(*eye), Point3::from(*target));
        let mut f = w.render(&pose, &k);
        for d in f.depth.data.iter_mut() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let r = (state >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0;
            *d *= 1.0 + noise * r;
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
        nodes.push((i as u64, pose));
    }
    mem.set_world_from_nodes(&nodes).unwrap();
    mem
}

fn seg(w: &TestWorld) -> MockSegmenter<'_> {
    MockSegmenter {
        world: w,
        min_pixels: 20,
        calls: Default::default(),
    }
}

/// A 10 cm mug on a 0.7 m stand at `x` (the mug's corner at `(x, 0, 0.7)`).
fn mug_on_a_stand(x: f64) -> [WorldBox; 2] {
    [
        b("mug", [x, 0.0, 0.7], [x + 0.1, 0.1, 0.8]),
        b("stand", [x - 0.2, -0.2, 0.0], [x + 0.3, 0.3, 0.7]),
    ]
}

/// A sofa around `(0.1, 3.45)` and [`mug_on_a_stand`] at `x = 4`, out of the sofa's views.
fn sofa_and_mug_on_a_stand() -> Vec<WorldBox> {
    let mut boxes = vec![b("sofa", [-1.0, 3.0, 0.0], [1.2, 3.9, 0.8])];
    boxes.extend(mug_on_a_stand(4.0));
    boxes
}

#[test]
fn once_found_the_walk_goes_on_below_the_best_keyframes_cutoff() {
    // the best-ranked view shows a sofa, not the query; one mug is in the second view, another
    // (4 m away, on its own stand) in the third, which ranks below 0.7 of the best
    let mut boxes = sofa_and_mug_on_a_stand();
    boxes.extend(mug_on_a_stand(8.0));
    let w = TestWorld { boxes };
    let views = [
        ([0.1, 0.5, 1.4], [0.1, 3.4, 0.4]),
        ([4.05, -0.9, 1.2], [4.05, 0.05, 0.75]),
        ([8.05, -0.9, 1.2], [8.05, 0.05, 0.75]),
    ];
    let cands = [(0u32, 0.6f32), (1, 0.5), (2, 0.38)];
    let cutoff = 0.7 * 0.6;
    let off = QueryConfig {
        cloud: CloudParams {
            erode_radius: 0,
            ..CloudParams::default()
        },
        ..QueryConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let mem = memory_of(dir.path(), &w, &views, 0.0, off);
    let s = seg(&w);
    // the best keyframe's cutoff alone stops before the second mug
    let (r, stats) = mem.resolve_beyond("mug", &cands, cutoff, &s).unwrap();
    assert_eq!(r.instances().len(), 1, "{stats:?}");
    assert_eq!(
        (stats.candidates, stats.segmenter_calls, stats.beyond_cutoff),
        (2, 2, 0)
    );
    // found at 0.5, the walk goes on to 0.7 of that (0.35) and finds it
    let on = QueryConfig {
        found_score_ratio: 0.7,
        ..off
    };
    let mem = ObjectMemory::new(mem.into_store(), on);
    let (r, stats) = mem.resolve_beyond("mug", &cands, cutoff, &s).unwrap();
    let found = r.instances();
    assert_eq!(found.len(), 2, "{stats:?}");
    assert_eq!((stats.segmenter_calls, stats.beyond_cutoff), (3, 1));
    for g in [&w.boxes[1], &w.boxes[3]] {
        let g = gt_box(g);
        assert!(
            found
                .iter()
                .any(|f| clio_quirk_contains(&f.bbox, &g.center))
        );
    }
    // an absent concept finds nothing, so its walk keeps the cutoff
    let (r, stats) = mem.resolve_beyond("piano", &cands, cutoff, &s).unwrap();
    assert_eq!(r, QueryResult::NotPresent);
    assert_eq!((stats.segmenter_calls, stats.beyond_cutoff), (2, 0));
    // without a cutoff every candidate is within reach
    let (r, _) = mem.resolve("mug", &cands, &s).unwrap();
    assert_eq!(r.instances().len(), 2);
}

#[test]
fn patience_reaches_a_low_ranked_view_and_absence_costs_the_patience() {
    // a mug on a stand seen only from the last view; five spatially distinct views of a sofa
    // (1.5 m apart) rank above it, as the encoder ranks what co-occurs with a small object
    let w = TestWorld {
        boxes: sofa_and_mug_on_a_stand(),
    };
    let mut views: Vec<([f64; 3], [f64; 3])> = (0..5)
        .map(|i| ([-3.0 + 1.5 * f64::from(i), 0.5, 1.4], [0.1, 3.4, 0.4]))
        .collect();
    views.push(([4.05, -0.9, 1.2], [4.05, 0.05, 0.75]));
    let cands: Vec<(u32, f32)> = (0..6).map(|i| (i, 0.9 - 0.01 * i as f32)).collect();
    let dir = tempfile::tempdir().unwrap();
    let base = QueryConfig {
        cloud: CloudParams {
            erode_radius: 0,
            ..CloudParams::default()
        },
        ..QueryConfig::default()
    };
    // the earlier rule (two empty calls end the walk) gives up before the mug
    let impatient = QueryConfig {
        max_consecutive_empty: 2,
        ..base
    };
    let mem = memory_of(dir.path(), &w, &views, 0.0, impatient);
    let s = seg(&w);
    let (r, stats) = mem.resolve("mug", &cands, &s).unwrap();
    assert_eq!(r, QueryResult::NotPresent, "{stats:?}");
    assert_eq!(stats.segmenter_calls, 2);
    // the default patience walks the five distinct empty views and finds it
    let mem = ObjectMemory::new(mem.into_store(), base);
    let (r, stats) = mem.resolve("mug", &cands, &s).unwrap();
    let found = r.instances();
    assert_eq!(found.len(), 1, "{stats:?}");
    assert_eq!(stats.segmenter_calls, 6);
    let g = gt_box(&w.boxes[1]);
    assert!(clio_quirk_contains(&found[0].bbox, &g.center));
    assert!(clio_quirk_contains(&g, &found[0].bbox.center));
    // an absent concept costs at most the patience (20 distinct views; 6 exist here)
    let before = s.calls.get();
    let (r, _) = mem.resolve("piano", &cands, &s).unwrap();
    assert_eq!(r, QueryResult::NotPresent);
    assert_eq!(s.calls.get() - before, 6);
    let d = QueryConfig::default();
    assert_eq!(d.max_consecutive_empty, 20);
    assert_eq!(d.max_segmenter_calls, 64);
}

#[test]
fn touching_parts_stay_separate_instances_across_views() {
    // six 5 cm washers 5.5 cm apart on a wall (0.5 cm gaps), seen from two sides 70 degrees
    // apart, with 1 % depth noise: their boxes overlap their neighbours', the masks do not
    let mut boxes = vec![b("wall", [-0.5, 0.05, 0.0], [0.8, 0.15, 2.0])];
    for i in 0..6 {
        let x = 0.055 * f64::from(i);
        boxes.push(b("washer", [x, 0.03, 1.0], [x + 0.05, 0.05, 1.05]));
    }
    let w = TestWorld { boxes };
    let views = [
        ([0.15, -1.0, 1.1], [0.15, 0.0, 1.02]),
        ([-0.75, -0.35, 1.1], [0.15, 0.0, 1.02]),
    ];
    let dir = tempfile::tempdir().unwrap();
    // these washers are 2 cm deep boxes: the minimum extent says so
    let cfg = QueryConfig {
        cloud: CloudParams {
            erode_radius: 0,
            ..CloudParams::default()
        },
        min_extent_m: 0.02,
        ..QueryConfig::default()
    };
    let mem = memory_of(dir.path(), &w, &views, 0.01, cfg);
    let s = seg(&w);
    let (r, stats) = mem.resolve("washer", &[(0, 0.9), (1, 0.8)], &s).unwrap();
    let found = r.instances();
    assert_eq!(found.len(), 6, "{stats:?}");
    // the second view (a new side) was segmented and each of its masks joined its own washer
    assert_eq!(stats.revisits, 1, "{stats:?}");
    assert_eq!(stats.segmenter_calls, 2);
    let two_views = found.iter().filter(|f| f.observations.len() == 2).count();
    assert!(two_views >= 5, "{two_views} washers fused over both views");
    for g in w.boxes.iter().filter(|b| b.class == "washer") {
        let gb = gt_box(g);
        let n = found
            .iter()
            .filter(|f| clio_quirk_contains(&f.bbox, &gb.center))
            .count();
        assert!(n >= 1, "washer at {:?} found", g.min);
        let best = found.iter().map(|f| f.bbox.iou(&gb)).fold(0.0, f64::max);
        assert!(best > 0.2, "washer at {:?}: IoU {best}", g.min);
    }
}

#[test]
fn a_second_side_of_an_object_completes_its_box() {
    // a wardrobe seen from the front and then from its side: the paper's frustum rule skips the
    // side view (the front face already maps there) and the box stays one face deep
    let wardrobe = b("wardrobe", [0.0, 0.0, 0.0], [1.0, 0.6, 2.0]);
    let w = TestWorld {
        boxes: vec![wardrobe.clone()],
    };
    let views = [
        ([0.5, -4.0, 1.6], [0.5, 0.3, 1.0]),
        ([4.6, 0.3, 1.6], [0.5, 0.3, 1.0]),
    ];
    let cands = [(0u32, 0.9f32), (1, 0.85)];
    let g = gt_box(&wardrobe);
    let dir = tempfile::tempdir().unwrap();
    let paper = QueryConfig {
        revisit_angle_deg: 180.0,
        novel_surface_fraction: 2.0,
        ..QueryConfig::default()
    };
    let mem = memory_of(dir.path(), &w, &views, 0.005, paper);
    let s = seg(&w);
    let (r, stats) = mem.resolve("wardrobe", &cands, &s).unwrap();
    assert_eq!(stats.skipped_seen, 1, "{stats:?}");
    let one_side = r.instances()[0].bbox.iou(&g);
    let mem = ObjectMemory::new(mem.into_store(), QueryConfig::default());
    let (r, stats) = mem.resolve("wardrobe", &cands, &s).unwrap();
    assert_eq!(r.instances().len(), 1, "{stats:?}");
    assert_eq!(stats.revisits, 1);
    let inst = &r.instances()[0];
    assert_eq!(inst.observations.len(), 2);
    let both = inst.bbox.iou(&g);
    eprintln!("wardrobe IoU: one side {one_side:.3}, two sides {both:.3}");
    assert!(one_side < 0.35, "{one_side}");
    assert!(both > 0.7, "{both}");
    assert!(
        clio_quirk_contains(&inst.bbox, &g.center) && clio_quirk_contains(&g, &inst.bbox.center)
    );
}

#[test]
fn an_object_hidden_behind_another_is_not_fused_into_it() {
    // chair A far behind chair B on the line of sight of the second view: A's points project
    // into B's mask, far behind B's surface: no vote, no box overlap, two chairs
    let a = b("chair", [0.0, 3.0, 0.0], [0.45, 3.45, 0.9]);
    let bb = b("chair", [0.0, 0.0, 0.0], [0.45, 0.45, 0.9]);
    let w = TestWorld {
        boxes: vec![a.clone(), bb.clone()],
    };
    let views = [
        ([2.5, 3.2, 1.3], [0.2, 3.2, 0.45]),
        ([0.22, -1.5, 1.0], [0.22, 0.2, 0.45]),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mem = memory_of(dir.path(), &w, &views, 0.005, QueryConfig::default());
    let s = seg(&w);
    let (r, stats) = mem.resolve("chair", &[(0, 0.9), (1, 0.85)], &s).unwrap();
    let found = r.instances();
    assert_eq!(found.len(), 2, "{stats:?}");
    // one instance in each chair (the near one is seen from one side only: a thin box)
    for g in [&a, &bb] {
        let gb = gt_box(g);
        let n = found
            .iter()
            .filter(|f| clio_quirk_contains(&gb, &f.bbox.center))
            .count();
        assert_eq!(n, 1, "chair at {:?}", g.min);
    }
    // the far chair's top, visible above the near one in the second view, joined the far chair
    assert!(found.iter().any(|f| f.observations.len() == 2));
}

#[test]
fn flat_parts_seen_from_the_front_get_a_minimum_depth() {
    // a 1 cm thick picture on a wall seen from the front: its points lie on one plane
    let pic = b("picture", [0.0, -0.01, 1.0], [0.4, 0.0, 1.3]);
    let w = TestWorld {
        boxes: vec![b("wall", [-1.0, 0.0, 0.0], [1.5, 0.1, 2.5]), pic.clone()],
    };
    let views = [([0.2, -1.5, 1.2], [0.2, 0.0, 1.15])];
    let g = gt_box(&pic);
    let dir = tempfile::tempdir().unwrap();
    let flat = QueryConfig {
        min_extent_m: 0.0,
        ..QueryConfig::default()
    };
    let mem = memory_of(dir.path(), &w, &views, 0.0, flat);
    let s = seg(&w);
    let (r, _) = mem.resolve("picture", &[(0, 0.9)], &s).unwrap();
    let f = r.instances()[0].bbox;
    assert!(f.extents.min() < 1e-6, "{:?}", f.extents);
    assert!(!clio_quirk_contains(&f, &g.center));
    assert!(f.iou(&g) < 1e-4);
    let cfg = QueryConfig::default();
    let mem = ObjectMemory::new(mem.into_store(), cfg);
    let (r, _) = mem.resolve("picture", &[(0, 0.9)], &s).unwrap();
    let f = r.instances()[0].bbox;
    assert!((f.extents.min() - cfg.min_extent_m).abs() < 1e-9);
    assert!(clio_quirk_contains(&f, &g.center) && clio_quirk_contains(&g, &f.center));
    // the box grew behind the seen face (y = -0.01, camera at y = -1.5): it is the picture's
    // 1 cm; grown about the face it would be half in front of the picture (IoU 1/3)
    assert!((f.center.y + 0.005).abs() < 1e-6, "{:?}", f.center);
    assert!(f.iou(&g) > 0.9, "IoU {}", f.iou(&g));
}

/// A 2 m wardrobe (1 m wide, 0.6 m deep) standing at the origin.
fn wardrobe() -> WorldBox {
    b("wardrobe", [-0.5, 0.0, 0.0], [0.5, 0.6, 2.0])
}

/// Two views of [`wardrobe`] from the same side by a camera 0.9 m high: from 1 m (it cuts off the
/// wardrobe's top and bottom), then from 6 m (it shows the wardrobe whole); the candidates in that
/// order.
const WARDROBE_VIEWS: [([f64; 3], [f64; 3]); 2] = [
    ([0.0, -1.0, 0.9], [0.0, 0.0, 0.9]),
    ([0.0, -6.0, 0.9], [0.0, 0.0, 1.0]),
];
const WARDROBE_CANDIDATES: [(u32, f32); 2] = [(0, 0.9), (1, 0.8)];

/// A memory of [`WARDROBE_VIEWS`] (exact depth) of world `w` under `cfg`.
fn wardrobe_memory(dir: &std::path::Path, w: &TestWorld, cfg: QueryConfig) -> ObjectMemory {
    memory_of(dir, w, &WARDROBE_VIEWS, 0.0, cfg)
}

/// `i` spans the wardrobe's whole 2 m height (to 10 cm) and is not cut off.
fn assert_whole_wardrobe(i: &ObjectInstance) {
    assert!(!i.truncated());
    assert!(
        (i.bbox.extents.max() - 2.0).abs() < 0.1,
        "{:?}",
        i.bbox.extents
    );
}

#[test]
fn an_object_cut_off_by_the_image_border_is_segmented_again_from_a_view_that_holds_it() {
    let wd = wardrobe();
    let w = TestWorld {
        boxes: vec![wd.clone()],
    };
    let g = gt_box(&wd);
    let dir = tempfile::tempdir().unwrap();
    let paper = QueryConfig {
        truncated_margin: 0.0,
        novel_surface_fraction: 2.0,
        ..QueryConfig::default()
    };
    let mem = wardrobe_memory(dir.path(), &w, paper);
    let s = seg(&w);
    let cands = WARDROBE_CANDIDATES;
    let (r, stats) = mem.resolve("wardrobe", &cands, &s).unwrap();
    assert_eq!((stats.segmenter_calls, stats.skipped_seen), (1, 1));
    let short = r.instances()[0].bbox;
    assert!(r.instances()[0].truncated());
    assert!(short.extents.max() < 1.5, "{:?}", short.extents);
    let mem = ObjectMemory::new(mem.into_store(), QueryConfig::default());
    let (r, stats) = mem.resolve("wardrobe", &cands, &s).unwrap();
    assert_eq!((stats.segmenter_calls, stats.revisits), (2, 1), "{stats:?}");
    let found = r.instances();
    assert_eq!(found.len(), 1);
    assert_whole_wardrobe(&found[0]);
    let whole = found[0].bbox;
    // the whole height about the right centre (its depth is its front face: one side seen)
    assert!(
        (whole.center.z - g.center.z).abs() < 0.05,
        "{:?}",
        whole.center
    );
    assert!((short.center.z - g.center.z).abs() < 0.2);
}

#[test]
fn a_view_that_holds_a_cut_off_instance_whole_is_segmented_though_it_also_shows_a_seen_one() {
    // the wardrobe of the test above and a small cabinet of the same query in front of it, both
    // seen by the close view (the cabinet whole, the wardrobe cut off) and by the far view from
    // the same side: that the far view shows the cabinet again must not hide that it shows the
    // wardrobe whole
    let wd = wardrobe();
    let small = b("wardrobe", [0.1, -0.3, 0.8], [0.3, -0.15, 1.0]);
    let w = TestWorld {
        boxes: vec![wd.clone(), small.clone()],
    };
    let dir = tempfile::tempdir().unwrap();
    let cfg = QueryConfig {
        novel_surface_fraction: 2.0,
        ..QueryConfig::default()
    };
    let mem = wardrobe_memory(dir.path(), &w, cfg);
    let s = seg(&w);
    let (r, stats) = mem.resolve("wardrobe", &WARDROBE_CANDIDATES, &s).unwrap();
    assert_eq!((stats.segmenter_calls, stats.revisits), (2, 1), "{stats:?}");
    let found = r.instances();
    assert_eq!(found.len(), 2, "{stats:?}");
    let g = gt_box(&wd);
    // the wardrobe's instance: centred on it across the view (seen from one side, its depth is
    // its front face)
    let tall = found
        .iter()
        .find(|f| (f.bbox.center.x - g.center.x).abs() < 0.1 && f.bbox.extents.max() > 0.5)
        .expect("the wardrobe");
    assert_whole_wardrobe(tall);
    let gs = gt_box(&small);
    assert!(found.iter().any(|f| f.bbox.iou(&gs) > 0.1));
}

#[test]
fn instances_beyond_the_first_views_border_are_found_from_a_view_that_also_shows_found_ones() {
    // nine 6 cm washers in a row on a wall, 0.3 m apart; view A (1.5 m from the wall, half field
    // of view 29 degrees: x in [-0.83, 0.83]) shows the first five, view B (x in [0.47, 2.13])
    // the fifth, which A mapped, and the four beyond A's border, from the same side as A
    let mut boxes = vec![b("wall", [-2.0, 0.0, 0.0], [3.0, 0.1, 2.5])];
    for i in 0..9 {
        let x = -0.5 + 0.3 * f64::from(i);
        boxes.push(b("washer", [x, -0.02, 1.0], [x + 0.06, 0.0, 1.06]));
    }
    let w = TestWorld { boxes };
    let views = [
        ([0.0, -1.5, 1.03], [0.0, 0.0, 1.03]),
        ([1.3, -1.5, 1.03], [1.3, 0.0, 1.03]),
    ];
    let cands = [(0u32, 0.9f32), (1, 0.85)];
    let base = QueryConfig {
        cloud: CloudParams {
            erode_radius: 0,
            ..CloudParams::default()
        },
        min_extent_m: 0.02,
        // the paper's rule for a known side, so that only the novelty rule can segment view B
        revisit_angle_deg: 180.0,
        ..QueryConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let paper = QueryConfig {
        novel_surface_fraction: 2.0,
        ..base
    };
    let mem = memory_of(dir.path(), &w, &views, 0.005, paper);
    let s = seg(&w);
    let (r, stats) = mem.resolve("washer", &cands, &s).unwrap();
    assert_eq!(r.instances().len(), 5, "{stats:?}");
    assert_eq!((stats.segmenter_calls, stats.skipped_seen), (1, 1));
    let mem = ObjectMemory::new(mem.into_store(), base);
    let (r, stats) = mem.resolve("washer", &cands, &s).unwrap();
    assert_eq!(
        (stats.segmenter_calls, stats.novel_views),
        (2, 1),
        "{stats:?}"
    );
    let found = r.instances();
    assert_eq!(found.len(), 9, "{stats:?}");
    // the washer both views show is one instance seen twice
    assert_eq!(
        found.iter().filter(|f| f.observations.len() == 2).count(),
        1
    );
    for g in w.boxes.iter().filter(|b| b.class == "washer") {
        let gb = gt_box(g);
        assert!(
            found
                .iter()
                .any(|f| clio_quirk_contains(&f.bbox, &gb.center)
                    && clio_quirk_contains(&gb, &f.bbox.center)),
            "washer at {:?}",
            g.min
        );
    }
    // a view that shows little beyond what A saw near the mapped washers (from 0.1 m further
    // back and right: x in [-0.79, 0.99], 9 % of it beyond A's border) is still skipped
    let views = [views[0], ([0.1, -1.6, 1.03], [0.1, 0.0, 1.03])];
    let dir = tempfile::tempdir().unwrap();
    let mem = memory_of(dir.path(), &w, &views, 0.005, base);
    let (r, stats) = mem.resolve("washer", &cands, &s).unwrap();
    assert_eq!(r.instances().len(), 5, "{stats:?}");
    assert_eq!(
        (stats.segmenter_calls, stats.skipped_seen, stats.novel_views),
        (1, 1, 0)
    );
}
