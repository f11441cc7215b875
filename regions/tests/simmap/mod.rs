//! Shared sim-world builder for the sim-world tests: a places graph built by the `places` crate from
//! rendered ground of a `sim` world, and per-place vMFs of the sim's encoder-oracle keyframe
//! embeddings (with any label embedder).
#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)]

use nalgebra::{Matrix4, Point3, Vector3};
use petgraph::visit::NodeIndexable;
use places::{GroundPoint, KeyframeId, PlacesLayer, SubmapId, SubmapObservation};
use regions::PlaceStat;
use sim::{
    EncoderOracle, EncoderOracleParams, Intrinsics, LabelEmbedder, TrajectoryParams, World,
    WorldParams, render,
};

/// Keyframes rendered from the sim trajectory (every `len / KEYFRAMES`-th pose).
pub const KEYFRAMES: usize = 400;
/// Render scale of the default 518 x 294 camera.
pub const RENDER_SCALE: f64 = 0.2;

/// A mapped sim world.
pub struct SimMap<E: LabelEmbedder> {
    /// The world.
    pub world: World,
    /// Its places layer.
    pub layer: PlacesLayer,
    /// Per-place statistics (indexed like the graph).
    pub stats: Vec<PlaceStat>,
    /// The encoder oracle.
    pub oracle: EncoderOracle<E>,
}

/// Map the world of `seed` with keyframe embeddings from `oracle`.
pub fn build<E: LabelEmbedder>(seed: u64, oracle: EncoderOracle<E>) -> SimMap<E> {
    let world = World::generate(&WorldParams {
        seed,
        ..WorldParams::default()
    })
    .unwrap();
    let poses = world.trajectory(&TrajectoryParams::default()).unwrap();
    let k = Intrinsics::default().scaled(RENDER_SCALE);
    let step = (poses.len() / KEYFRAMES).max(1);
    let (mut ground, mut other, mut embeddings) = (Vec::new(), Vec::new(), Vec::new());
    for (kf, pose) in poses.iter().step_by(step).enumerate() {
        let frame = render(&world, &k, &pose.world_from_camera);
        embeddings.push(oracle.image_embedding(&world, &frame, &pose.world_from_camera, kf as u64));
        for v in 0..frame.height {
            for u in 0..frame.width {
                let i = frame.index(u, v);
                let d = f64::from(frame.depth[i]);
                if !d.is_finite() {
                    continue;
                }
                let p = pose.world_from_camera * k.backproject(f64::from(u), f64::from(v), d);
                if frame.ground[i] {
                    ground.push(GroundPoint {
                        position: p,
                        keyframe: KeyframeId(kf as u64),
                    });
                } else {
                    other.push(p);
                }
            }
        }
    }
    let mut layer = PlacesLayer::new(places::Params::default()).unwrap();
    let obs = SubmapObservation {
        ground: &ground,
        other: &other,
        world_from_submap: Matrix4::identity(),
        up_hint: Some(Vector3::z()),
    };
    layer.integrate_submap(SubmapId(0), &obs).unwrap();
    let g = layer.graph();
    let dim = embeddings[0].len();
    let stats = (0..g.node_bound())
        .map(|i| {
            let n = petgraph::graph::NodeIndex::new(i);
            match g.node_weight(n) {
                Some(place) => {
                    let mut s = vmf::VmfStats::new(dim);
                    for kc in &place.keyframes {
                        s.push(&embeddings[kc.keyframe.0 as usize]).unwrap();
                    }
                    let c = place.centre;
                    PlaceStat::from_stats(&s, [c.x, c.y, c.z]).unwrap()
                }
                None => PlaceStat::new(vec![0.0; dim], 0.0, [0.0; 3]),
            }
        })
        .collect();
    SimMap {
        world,
        layer,
        stats,
        oracle,
    }
}

/// The ground-truth room id at a point.
pub fn gt_room(world: &World, p: &Point3<f64>) -> Option<u16> {
    world.room_at(p.x, p.y).map(|r| r.0)
}

/// The demo's encoder-oracle settings (foundit `demo_encoder_params`).
pub fn demo_encoder_params(seed: u64) -> EncoderOracleParams {
    EncoderOracleParams {
        noise: 0.02,
        room_weight: 0.3,
        seed,
        ..EncoderOracleParams::default()
    }
}
