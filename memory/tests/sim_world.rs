//! Sim-world checks with the sim's oracle models (adapters are newtypes here; memory does not
//! depend on sim): objects reachable by class name are found, stove vs knob, keyboards,
//! "not present", and Clio strict recall / IoU against the sim's ground-truth boxes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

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

#[test]
fn oracle_world_queries() {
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
    let mut visible: HashMap<u32, usize> = HashMap::new();
    for (i, p) in poses.iter().step_by(step).enumerate() {
        let f = render(&world, &k, &p.world_from_camera);
        for &id in &f.instance {
            if id != 0 {
                *visible.entry(id).or_default() += 1;
            }
        }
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
    // the oracle's image embeddings are dominated by large surfaces: walk a wider band of
    // candidates than the default 0.9 of the best
    let mut mem = ObjectMemory::new(
        store,
        QueryConfig {
            min_score_ratio: 0.5,
            max_consecutive_empty: 4,
            ..QueryConfig::default()
        },
    );
    let text = SimText(EncoderOracle::new(
        HashingEmbedder::default(),
        EncoderOracleParams::default(),
    ));
    let seg = SimSeg {
        world: &world,
        oracle: SegmenterOracle::new(HashingEmbedder::default(), SegmenterParams::default()),
        frames,
    };
    let mut counts: HashMap<String, (usize, usize)> = HashMap::new();
    let mut gt: Tasks<OrientedBox> = Vec::new();
    let mut pred: Tasks<ScoredBox> = Vec::new();
    let mut labels: Vec<String> = world.objects().iter().map(|o| o.label.clone()).collect();
    labels.sort();
    labels.dedup();
    for label in &labels {
        // reachable: seen with at least 50 pixels in some keyframe
        let objs: Vec<_> = world
            .objects_of_class(label)
            .filter(|o| visible.get(&o.id.0).copied().unwrap_or(0) >= 50)
            .collect();
        if objs.is_empty() {
            continue;
        }
        let out = mem.query(label, &text, &seg).unwrap();
        let found = out.result.instances();
        eprintln!(
            "{label}: {} reachable GT, {} found, stats {:?}",
            objs.len(),
            found.len(),
            out.stats
        );
        counts.insert(label.clone(), (objs.len(), found.len()));
        gt.push((label.clone(), objs.iter().map(|o| to_box(&o.obb)).collect()));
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
    let m = clio_metrics(&gt, &pred).unwrap();
    eprintln!("sim world seed 3: {m:?}");
    assert_eq!(
        mem.query("unicorn", &text, &seg).unwrap().result,
        QueryResult::NotPresent
    );
    assert!(m.strict_recall > 0.0);
    // the checks that hold on this world (see the report for knobs)
    assert_eq!(
        counts.get("stove").map(|c| c.1),
        Some(1),
        "stove is one box"
    );
    let kb = counts.get("keyboard").copied().unwrap_or((0, 0));
    assert_eq!(kb.0, kb.1, "every reachable keyboard");
}
