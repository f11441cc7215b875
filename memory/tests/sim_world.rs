//! Sim-world checks with the sim's oracle models (adapters are newtypes here; memory does not
//! depend on sim): every object reachable by its class name is found, stove vs knob, keyboards,
//! "not present", and Clio strict recall / IoU against the sim's ground-truth boxes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeSet, HashMap};

use memory::metrics::{ScoredBox, Tasks, clio_metrics};
use memory::store::{KeyframeStore, NewKeyframe};
use memory::{
    FloatImage, Intrinsics, Mask, ModelError, ObjectMemory, OrientedBox, PixelCentre, QueryConfig,
    QueryResult,
};
use memory::{RgbImage, ScoredMask, Segmenter, TextEncoder};
use nalgebra::Matrix4;
use sim::oracle::{
    EncoderOracle, EncoderOracleParams, HashingEmbedder, SegmenterOracle, SegmenterParams,
};
use sim::render::{Frame, render};
use sim::world::{World, WorldParams};

struct SimText(EncoderOracle<HashingEmbedder>);
impl TextEncoder for SimText {
    fn dim(&self) -> usize {
        self.0.text_embedding("x").len()
    }
    fn encode_text(&self, t: &str) -> Result<Vec<f32>, ModelError> {
        Ok(self.0.text_embedding(t))
    }
}

/// The sim's segmenter needs the rendered frame: the adapter finds it by the (losslessly
/// stored) image bytes.
struct SimSeg<'a> {
    world: &'a World,
    oracle: SegmenterOracle<HashingEmbedder>,
    frames: HashMap<Vec<u8>, Frame>,
}
impl Segmenter for SimSeg<'_> {
    fn segment(&self, prompt: &str, image: &RgbImage) -> Result<Vec<ScoredMask>, ModelError> {
        let f = self.frames.get(&image.data).ok_or("unknown frame")?;
        self.oracle
            .segment(self.world, f, prompt)
            .into_iter()
            .map(|s| {
                Ok(ScoredMask {
                    mask: Mask::new(f.width, f.height, s.mask)?,
                    score: s.score,
                })
            })
            .collect()
    }
}

fn to_box(b: &sim::geometry::OrientedBox) -> OrientedBox {
    OrientedBox {
        center: b.center,
        rotation: b.rotation.to_rotation_matrix().into_inner(),
        extents: b.extents,
    }
}

/// A three-room world (seed 3) seen by 80 keyframes at 320 x 240 with ground-truth poses and
/// depth, in a store; `reachable[label]` holds the instances of class `label` that the
/// segmenter, prompted with `label`, cuts from at least one keyframe (the ground truth of "found
/// by its class name", independent of the memory's ranking and walk).
struct Fixture {
    world: World,
    _dir: tempfile::TempDir,
    store: KeyframeStore,
    frames: HashMap<Vec<u8>, Frame>,
    reachable: Vec<(String, BTreeSet<u32>)>,
}

fn fixture() -> Fixture {
    let world = World::generate(&WorldParams {
        seed: 3,
        room_count: 3,
        ..WorldParams::default()
    })
    .unwrap();
    let k = sim::camera::Intrinsics::new(320, 240, 220.0, 220.0, 159.5, 119.5).unwrap();
    let poses = world
        .trajectory(&sim::trajectory::TrajectoryParams::default())
        .unwrap();
    let step = (poses.len() / 80).max(1);
    let enc = EncoderOracle::new(HashingEmbedder::default(), EncoderOracleParams::default());
    let dim = enc.text_embedding("x").len();
    let dir = tempfile::tempdir().unwrap();
    let mut store = KeyframeStore::create(dir.path(), dim).unwrap();
    store.set_durable(false);
    let mut frames = HashMap::new();
    let mut nodes = Vec::new();
    for (i, p) in poses.iter().step_by(step).enumerate() {
        let f = render(&world, &k, &p.world_from_camera);
        let emb = enc.image_embedding(&world, &f, &p.world_from_camera, i as u64);
        let depth: Vec<f32> = f
            .depth
            .iter()
            .map(|&d| if d.is_finite() { d } else { f32::NAN })
            .collect();
        store
            .insert(NewKeyframe {
                image: RgbImage::new(f.width, f.height, f.rgb.clone()).unwrap(),
                depth: FloatImage::new(f.width, f.height, depth).unwrap(),
                confidence: None,
                intrinsics: Intrinsics {
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                    width: k.width,
                    height: k.height,
                    pixel_centre: PixelCentre::Integer,
                },
                node: i as u64,
                node_from_camera: Matrix4::identity(),
                confidence_threshold: None,
                embedding: emb,
            })
            .unwrap();
        nodes.push((i as u64, p.world_from_camera.to_homogeneous()));
        frames.insert(f.rgb.clone(), f);
    }
    store.set_world_from_nodes(&nodes).unwrap();
    let oracle = SegmenterOracle::new(HashingEmbedder::default(), SegmenterParams::default());
    let mut labels: Vec<String> = world.objects().iter().map(|o| o.label.clone()).collect();
    labels.sort();
    labels.dedup();
    let reachable = labels
        .into_iter()
        .map(|label| {
            let ids: BTreeSet<u32> = frames
                .values()
                .flat_map(|f| oracle.segment(&world, f, &label))
                .filter(|s| s.label == label)
                .map(|s| s.instance.0)
                .collect();
            (label, ids)
        })
        .filter(|(_, ids)| !ids.is_empty())
        .collect();
    Fixture {
        world,
        _dir: dir,
        store,
        frames,
        reachable,
    }
}

/// The most ground-truth boxes that can each be given a distinct estimate whose centre lies
/// inside it (maximum bipartite matching by augmenting paths): an object is found when an
/// instance cut from it is returned, and the centre of a box fitted to its own points lies in
/// its box even when the view showed one side only (Clio's weak test, the estimate containing
/// the ground-truth centre, fails then: a book seen by its spine).
fn found_one_to_one(gt: &[OrientedBox], est: &[OrientedBox]) -> usize {
    fn augment(
        g: usize,
        adj: &[Vec<usize>],
        seen: &mut [bool],
        owner: &mut [Option<usize>],
    ) -> bool {
        for &e in &adj[g] {
            if !seen[e] {
                seen[e] = true;
                if owner[e].is_none_or(|o| augment(o, adj, seen, owner)) {
                    owner[e] = Some(g);
                    return true;
                }
            }
        }
        false
    }
    let adj: Vec<Vec<usize>> = gt
        .iter()
        .map(|g| {
            (0..est.len())
                .filter(|&e| g.contains(&est[e].center))
                .collect()
        })
        .collect();
    let mut owner = vec![None; est.len()];
    (0..gt.len())
        .filter(|&g| augment(g, &adj, &mut vec![false; est.len()], &mut owner))
        .count()
}

/// Per reachable class: (reachable instances, instances the query returned, reachable
/// instances found one to one), and Clio's metrics of the returned boxes against the
/// reachable ground-truth boxes.
struct Run {
    counts: HashMap<String, (usize, usize, usize)>,
    metrics: memory::metrics::ClioMetrics,
    segmenter_calls: usize,
    unicorn: QueryResult,
}

fn run(fx: Fixture, config: QueryConfig) -> Run {
    let Fixture {
        world,
        _dir,
        store,
        frames,
        reachable,
    } = fx;
    let mut mem = ObjectMemory::new(store, config);
    let text = SimText(EncoderOracle::new(
        HashingEmbedder::default(),
        EncoderOracleParams::default(),
    ));
    let seg = SimSeg {
        world: &world,
        oracle: SegmenterOracle::new(HashingEmbedder::default(), SegmenterParams::default()),
        frames,
    };
    let mut counts = HashMap::new();
    let mut gt: Tasks<OrientedBox> = Vec::new();
    let mut pred: Tasks<ScoredBox> = Vec::new();
    let mut segmenter_calls = 0;
    for (label, ids) in &reachable {
        let out = mem.query(label, &text, &seg).unwrap();
        let found = out.result.instances();
        eprintln!(
            "{label}: {} reachable GT, {} found, stats {:?}",
            ids.len(),
            found.len(),
            out.stats
        );
        segmenter_calls += out.stats.segmenter_calls;
        let boxes: Vec<OrientedBox> = ids
            .iter()
            .map(|&id| to_box(&world.object(sim::ids::InstanceId(id)).unwrap().obb))
            .collect();
        let est: Vec<OrientedBox> = found.iter().map(|f| f.bbox).collect();
        let matched = found_one_to_one(&boxes, &est);
        counts.insert(label.clone(), (ids.len(), found.len(), matched));
        gt.push((label.clone(), boxes));
        pred.push((
            label.clone(),
            found
                .iter()
                .map(|f| ScoredBox {
                    bbox: f.bbox,
                    score: f64::from(f.score),
                })
                .collect(),
        ));
    }
    let metrics = clio_metrics(&gt, &pred).unwrap();
    eprintln!("sim world seed 3: {metrics:?}, {segmenter_calls} segmenter calls");
    let unicorn = mem.query("unicorn", &text, &seg).unwrap().result;
    Run {
        counts,
        metrics,
        segmenter_calls,
        unicorn,
    }
}

/// With a walk that segments every keyframe (no cutoff, no patience), every object the
/// segmenter can cut by its class name is found: each reachable object gets its own returned
/// instance whose box centre lies inside its ground-truth box, knobs included. Against the
/// reachable ground-truth boxes, from ground-truth poses and depth: Clio's weak and strict
/// recall at least 0.9 and IoU at least 0.7 (measured 0.952, 0.952, 0.778; the four objects
/// that fail the weak test were seen from one side only: three books by their spines, a bottle,
/// and the stove from the front, whose boxes hold their own centres but not the objects').
#[test]
fn exhaustive_walk_finds_every_reachable_object() {
    let r = run(
        fixture(),
        QueryConfig {
            // a cutoff s - (1 + 1e6) |s| below -1: every keyframe is a candidate
            min_score_ratio: -1e6,
            max_consecutive_empty: usize::MAX,
            max_segmenter_calls: usize::MAX,
            ..QueryConfig::default()
        },
    );
    let reachable: usize = r.counts.values().map(|c| c.0).sum();
    assert!(reachable >= 80, "{reachable} reachable objects");
    for (label, &(n, _, matched)) in &r.counts {
        assert_eq!(matched, n, "{label}: {matched} of {n} reachable found");
    }
    assert!(r.metrics.weak_recall >= 0.9, "{:?}", r.metrics);
    assert!(r.metrics.strict_recall >= 0.9, "{:?}", r.metrics);
    assert!(r.metrics.avg_iou >= 0.7, "{:?}", r.metrics);
    assert_eq!(
        r.counts.get("knob").map(|c| (c.0, c.2)),
        Some((4, 4)),
        "the stove's knobs"
    );
    assert_eq!(
        r.counts.get("stove").map(|c| c.1),
        Some(1),
        "stove is one box"
    );
    assert_eq!(r.unicorn, QueryResult::NotPresent);
}

/// With a bounded walk (0.5 of the best similarity, patience 4: the oracle's image embeddings
/// are dominated by large surfaces): the stove is one box, every reachable keyboard is found,
/// an absent class is "not present", at a fraction of the exhaustive walk's segmenter calls
/// (measured 101 against 1398). The small parts that the whole-image embedding does not rank
/// (the knobs, a bottle, a kettle) are what this walk gives up (strict recall 0.81).
#[test]
fn bounded_walk_queries() {
    let r = run(
        fixture(),
        QueryConfig {
            min_score_ratio: 0.5,
            max_consecutive_empty: 4,
            ..QueryConfig::default()
        },
    );
    assert_eq!(r.unicorn, QueryResult::NotPresent);
    assert!(r.metrics.strict_recall >= 0.75, "{:?}", r.metrics);
    assert_eq!(
        r.counts.get("stove").map(|c| c.1),
        Some(1),
        "stove is one box"
    );
    let kb = r.counts.get("keyboard").copied().unwrap_or((0, 0, 0));
    assert!(kb.0 > 0 && kb.2 == kb.0, "every reachable keyboard: {kb:?}");
    assert!(r.segmenter_calls < 200, "{} calls", r.segmenter_calls);
}
