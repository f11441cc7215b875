//! The main job: map the built-in simulated apartment with oracle models, run a default set of
//! object, region and path queries, and measure everything against the simulator's ground truth.
//!
//! Evaluation frame: the map is metric and gravity-aligned by construction but its yaw and origin are
//! arbitrary (and its scale is only as good as the ground-plane fit), so every estimate is first
//! mapped into the ground-truth world by the Umeyama similarity that best aligns the estimated
//! keyframe camera centres to the true ones (the usual ATE alignment). The metrics then follow the
//! protocols of DESIGN.md: Clio (objects), HOV-SG (rooms), SG3D (tasks).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use memory::metrics::{ClioMetrics, ScoredBox, Tasks, clio_metrics};
use nalgebra::Point3;
use places::Route;
use serde::Serialize;
use sim::{
    EncoderOracle, EncoderOracleParams, GfmOracle, GfmParams, Intrinsics, LabelEmbedder,
    SegmenterOracle, SegmenterParams, TrajectoryParams, World, WorldParams,
};

use crate::config::Config;
use crate::geometry::{Similarity, rmse, umeyama};
use crate::labels::Labels;
use crate::pipeline::{Anchoring, Mapper, PipelineError, Result, SubmapTiming};
use crate::sim_source::{PoseBook, SimRun, SimSegmenter, SimTextEncoder};

/// Options of the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// World and oracle seed.
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Pipeline configuration.
    pub config: Config,
    /// Only the first this many frames of the trajectory (all when `None`).
    pub frames: Option<usize>,
    /// Evaluate the finished map an earlier demo run left in `out/map` instead of mapping again
    /// (a query-time ablation: the object and region query settings of `config` replace the
    /// map's, and its cached object queries are dropped). The map must have been made with the
    /// same seed, frames and labels, and `config`'s mapping-time sections must equal the map's;
    /// otherwise a typed input error. The timing figures are the map's own.
    pub reuse_map: bool,
    /// Posed input, the paper's setup for its object (Clio) and task-grounding (SG3D) tables:
    /// each frame's rendered depth and true pose take the GFM oracle's place ([`Anchoring::Posed`]),
    /// so the metrics measure the object, place and region layers without the map's drift. The
    /// default (`false`) is the full monocular pipeline with the GFM oracle.
    pub posed: bool,
}

/// Reopens the finished demo map in `map_dir` for [`DemoOptions::reuse_map`]: checks that it was
/// made by the demo with `source` (seed, frames, labels) and with `config`'s mapping-time
/// settings, then installs `config`'s query-time ones ([`Mapper::set_query_config`], saved).
/// Returns the map, the keyframes' true poses and the run's counts (of the `frames` frames of the
/// trajectory every `keyframes.frame_stride`-th was processed, as the map is finished).
fn reopen_demo_map(
    map_dir: &Path,
    source: &serde_json::Value,
    config: &Config,
    frames: usize,
) -> Result<(Mapper, PoseBook, crate::source::DriveStats)> {
    let bad = |why: String| {
        PipelineError::Input(format!(
            "cannot reuse the map in {}: {why}; run the demo without reusing it",
            map_dir.display()
        ))
    };
    if !map_dir.join("map.json").exists() {
        return Err(bad("there is no map".into()));
    }
    let mut mapper = Mapper::open(map_dir)?;
    if mapper.source() != source {
        return Err(bad(format!(
            "it was made by {} (this run: {source})",
            mapper.source()
        )));
    }
    if !mapper.is_finished() {
        return Err(bad("its mapping did not finish".into()));
    }
    let mut mapping = config.clone();
    mapping.memory = mapper.config().memory;
    mapping.regions = mapper.config().regions;
    if &mapping != mapper.config() {
        return Err(bad(
            "it was made with other mapping settings (only [memory] and [regions] may differ)"
                .into(),
        ));
    }
    let pose_book = PoseBook::load(&map_dir.join(crate::commands::SIM_POSES_FILE))?;
    mapper.set_query_config(config.memory, config.regions);
    mapper.save()?;
    mapper.save_cache()?;
    let stats = crate::source::DriveStats {
        frames: frames.div_ceil(mapper.config().keyframes.frame_stride.max(1)),
        keyframes: mapper.keyframes().len(),
        submaps: mapper.submap_count(),
        ..Default::default()
    };
    Ok((mapper, pose_book, stats))
}

/// Object metrics (Clio protocol) plus per-query outcomes.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectReport {
    /// Strict recall (osR).
    pub strict_recall: f64,
    /// Weak recall.
    pub weak_recall: f64,
    /// Mean IoU over ground-truth boxes.
    pub iou: f64,
    /// Clio's full metrics.
    pub clio: ClioMetrics,
    /// Per query: instances found (0 = "not present"), ground-truth count, and the query's counters.
    pub queries: BTreeMap<String, QueryReport>,
    /// Queries for classes that are not in the world, and whether each answered "not present".
    pub absent_queries: BTreeMap<String, bool>,
    /// Segmenter calls of all the object queries above (present and absent classes): the cost
    /// of the walk in model inferences (SAM3 on a GPU: tens of milliseconds each).
    pub segmenter_calls: usize,
    /// Wall time of all the object queries (seconds), the simulator's segmenter oracle included.
    pub query_wall_s: f64,
}

/// One object query of the demo.
#[derive(Debug, Clone, Serialize)]
pub struct QueryReport {
    /// Instances found (0 = "not present").
    pub found: usize,
    /// Ground-truth instances of the class.
    pub truth: usize,
    /// Clio's metrics of this task alone (its share of the overall figures: `strict_recall x truth`
    /// strict matches, `avg_iou x truth` summed IoU).
    pub clio: ClioMetrics,
    /// The memory's counters (candidates, segmenter calls, detections, ...).
    pub stats: memory::QueryStats,
}

/// Room metrics (HOV-SG protocol) of the closed-set partition, and open-vocabulary region queries.
#[derive(Debug, Clone, Serialize)]
pub struct RoomReport {
    /// Mean best share of predicted rooms (HOV-SG), each room densely covering the floor mask
    /// (the paper's adaptation (b): every floor cell within 1.5 m of a place takes the room of its
    /// nearest place, `regions::metrics::fill_floor`).
    pub precision: f64,
    /// Mean best share of ground-truth rooms, as `precision`.
    pub recall: f64,
    /// Precision with each room as its places' tiles only (no dense coverage).
    pub tiles_precision: f64,
    /// Recall with each room as its places' tiles only (capped by the traversable share of the
    /// floor).
    pub tiles_recall: f64,
    /// Predicted rooms.
    pub predicted_rooms: usize,
    /// Ground-truth rooms.
    pub gt_rooms: usize,
    /// Rooms of the partition joined because one set of keyframes saw them (step 8,
    /// `regions::join_covisible_rooms`).
    pub covisible_joins: usize,
    /// Joins of same-category rooms in different graph components whose places see each other
    /// across furniture (`regions::join_visible_rooms` with `places::PlacesLayer::line_of_sight`).
    pub visible_joins: usize,
    /// Per region query: the ground-truth rooms (names) that the returned regions mostly cover.
    pub region_queries: BTreeMap<String, Vec<String>>,
    /// Per ground-truth room (in the world's order): its best share against the predicted rooms
    /// (the terms of `recall`) and the category of the predicted room that gives it.
    pub per_room: Vec<RoomRecall>,
}

/// One ground-truth room's term of the room recall.
#[derive(Debug, Clone, Serialize)]
pub struct RoomRecall {
    /// The room's name.
    pub room: String,
    /// The world's room id.
    pub id: u16,
    /// Best share against the predicted rooms.
    pub share: f64,
    /// Category of the predicted room with that share.
    pub predicted: String,
}

/// One planned path between two room centres.
#[derive(Debug, Clone, Serialize)]
pub struct RouteReport {
    /// Start and goal rooms.
    pub from: String,
    /// See `from`.
    pub to: String,
    /// Whether the places graph connects them.
    pub found: bool,
    /// Waypoints (place centres) of the path.
    pub points: usize,
    /// Waypoints that, aligned to the ground truth, are not on traversable floor.
    pub off_floor_points: usize,
    /// Those waypoints, `[x, y]` in the ground-truth frame.
    pub off_floor: Vec<[f64; 2]>,
    /// Largest distance of such a waypoint to traversable floor (metres, searched to 1 m in 1 cm
    /// steps; 1 m when none is nearer).
    pub max_off_floor_m: f64,
}

/// Path metrics.
#[derive(Debug, Clone, Serialize)]
pub struct PathReport {
    /// Paths planned between room centres.
    pub planned: usize,
    /// Fraction found and entirely on traversable ground.
    pub valid_fraction: f64,
    /// Mean ratio of planned length to the ground-truth shortest floor path.
    pub mean_length_ratio: f64,
    /// Per planned path, in order.
    pub routes: Vec<RouteReport>,
}

/// Task grounding (SG3D protocol) by the offline baseline agent on tasks generated from the world.
#[derive(Debug, Clone, Serialize)]
pub struct AgentReport {
    /// Fraction of steps grounded to the right instance.
    pub s_acc: f64,
    /// Fraction of tasks with every step right.
    pub t_acc: f64,
    /// Tasks.
    pub tasks: usize,
    /// Steps.
    pub steps: usize,
    /// Steps whose object is absent, answered "none".
    pub absent_answered_none: usize,
    /// Steps whose object is absent.
    pub absent_steps: usize,
}

/// Everything `metrics.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    /// Seed.
    pub seed: u64,
    /// Where the map's geometry came from: `"gfm_oracle"` (the full monocular pipeline) or
    /// `"posed"` (the frames' true depth and poses, [`DemoOptions::posed`]).
    pub geometry: &'static str,
    /// Objects.
    pub objects: ObjectReport,
    /// Rooms.
    pub rooms: RoomReport,
    /// Paths.
    pub paths: PathReport,
    /// Trajectory.
    pub trajectory: TrajectoryReport,
    /// Sequential task grounding.
    pub agent: AgentReport,
    /// Mean per-submap timing (ms) per component.
    pub timing_ms_per_submap: SubmapTiming,
    /// Sizes of the map.
    pub map: MapReport,
    /// Wall time of the whole demo (s).
    pub wall_s: f64,
}

/// Trajectory error.
#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryReport {
    /// RMSE of keyframe camera centres after similarity alignment (m).
    pub ate_rmse_m: f64,
    /// Scale of the alignment (1 = the metric anchor was exact).
    pub alignment_scale: f64,
    /// Keyframes evaluated.
    pub keyframes: usize,
}

/// Sizes.
#[derive(Debug, Clone, Serialize)]
pub struct MapReport {
    /// Frames rendered.
    pub frames: usize,
    /// Keyframes.
    pub keyframes: usize,
    /// Submaps.
    pub submaps: usize,
    /// Places.
    pub places: usize,
    /// Place edges.
    pub place_edges: usize,
}

/// Candidate queries for objects that a world may not contain; those absent from the world's classes
/// check that the memory answers "not present".
pub const ABSENT_CANDIDATES: &[&str] = &[
    "piano",
    "fire extinguisher",
    "surfboard",
    "bathtub",
    "guitar",
];

/// The encoder oracle of the demo: embedding noise of norm 0.02 and room weight 0.3 per structure
/// pixel (the simulator's defaults are 0.05 and 1.0). A CLIP-like encoder responds to salient objects
/// more than their pixel share suggests; with the defaults a mug covering 0.5 % of the image is
/// below the noise, and the room term drowns it.
pub fn demo_encoder_params(seed: u64) -> EncoderOracleParams {
    EncoderOracleParams {
        noise: 0.02,
        room_weight: 0.3,
        seed,
        ..EncoderOracleParams::default()
    }
}

fn mean_timing(t: &[SubmapTiming]) -> SubmapTiming {
    let n = t.len().max(1) as f64;
    SubmapTiming {
        gfm: t.iter().map(|x| x.gfm).sum::<f64>() / n,
        geometric_mapping: t.iter().map(|x| x.geometric_mapping).sum::<f64>() / n,
        object_memory: t.iter().map(|x| x.object_memory).sum::<f64>() / n,
        places_regions: t.iter().map(|x| x.places_regions).sum::<f64>() / n,
        encoder: t.iter().map(|x| x.encoder).sum::<f64>() / n,
        persist: t.iter().map(|x| x.persist).sum::<f64>() / n,
        keyframe_writes: t.iter().map(|x| x.keyframe_writes).sum::<f64>() / n,
    }
}

fn to_memory_box(b: &sim::OrientedBox) -> memory::OrientedBox {
    memory::OrientedBox {
        center: b.center,
        rotation: *b.rotation.to_rotation_matrix().matrix(),
        extents: b.extents,
    }
}

fn align_box(a: &Similarity, b: &memory::OrientedBox) -> memory::OrientedBox {
    memory::OrientedBox {
        center: a.apply(&b.center),
        rotation: a.rotation * b.rotation,
        extents: b.extents * a.scale,
    }
}

/// Runs the demo with the given label embedder; writes `metrics.json` and the exports to `out`.
///
/// The map records the embedder's kind ([`Labels::choice`]) with the seed as its source, so that
/// `foundit query MAP ...` reopens the demo's map with the same models.
pub fn run_demo(opts: &DemoOptions, labels: &Labels, mut log: impl FnMut(&str)) -> Result<Metrics> {
    let start = Instant::now();
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| PipelineError::Io { path, source }
    };
    std::fs::create_dir_all(&opts.out).map_err(io(&opts.out))?;
    let world = World::generate(&WorldParams {
        seed: opts.seed,
        ..WorldParams::default()
    })?;
    let traj_params = TrajectoryParams::default();
    let mut poses = world.trajectory(&traj_params)?;
    if let Some(n) = opts.frames {
        poses.truncate(n.max(1));
    }
    let intrinsics = Intrinsics::default();
    let mut config = opts.config.clone();
    config.mapping.camera_height_m = traj_params.camera_height;
    log(&format!(
        "world: {} rooms, {} objects; trajectory: {} frames",
        world.rooms().len(),
        world.objects().len(),
        poses.len()
    ));
    let gfm = GfmOracle::new(GfmParams {
        seed: opts.seed,
        ..GfmParams::default()
    })?;
    let encoder = EncoderOracle::new(labels, demo_encoder_params(opts.seed));
    let map_dir = opts.out.join("map");
    // how the map was made, so that the query commands reopen it with the demo's models
    let source = crate::commands::MapSource {
        format: crate::commands::InputFormat::Sim,
        input: None,
        frames: opts.frames,
        models: crate::commands::ModelSpec::Sim(crate::commands::SimModelSpec {
            seed: opts.seed,
            labels: labels.choice(),
            posed: opts.posed,
        }),
    };
    let source = serde_json::to_value(&source).map_err(|e| PipelineError::Input(e.to_string()))?;
    let poses_file = map_dir.join(crate::commands::SIM_POSES_FILE);
    let (mut mapper, pose_book, stats) = if opts.reuse_map {
        let (mapper, pose_book, stats) = reopen_demo_map(&map_dir, &source, &config, poses.len())?;
        log(&format!(
            "reusing the map in {}: {} keyframes in {} submaps, {} places",
            map_dir.display(),
            stats.keyframes,
            stats.submaps,
            mapper.places().len()
        ));
        (mapper, pose_book, stats)
    } else {
        if map_dir.exists() {
            std::fs::remove_dir_all(&map_dir).map_err(io(&map_dir))?;
        }
        let anchoring = if opts.posed {
            Anchoring::Posed
        } else {
            Anchoring::Projective
        };
        let mut mapper = Mapper::create(config.clone(), anchoring, &map_dir, labels.dim())?;
        mapper.set_source(source);
        let pose_book = PoseBook::default();
        let run = SimRun {
            world: &world,
            intrinsics,
            poses: &poses,
            gfm: (!opts.posed).then_some(&gfm),
            encoder: &encoder,
            pose_book: pose_book.clone(),
        };
        let mut last = 0usize;
        let stats = run.run(&mut mapper, |i, n| {
            if i * 10 / n.max(1) != last * 10 / n.max(1) || i == n {
                log(&format!("mapping: frame {i}/{n}"));
            }
            last = i;
        })?;
        // the keyframes' true poses, which the segmenter oracle renders at query time
        pose_book.save(&poses_file)?;
        log(&format!(
            "mapped {} keyframes in {} submaps, {} places",
            stats.keyframes,
            stats.submaps,
            mapper.places().len()
        ));
        (mapper, pose_book, stats)
    };

    // Alignment of the map to the ground truth (ATE).
    let (align, trajectory) = trajectory_alignment(&mapper)?;

    // Objects.
    let text = SimTextEncoder(&encoder);
    let segmenter = SimSegmenter {
        world: &world,
        intrinsics,
        oracle: SegmenterOracle::new(labels, SegmenterParams::default()),
        poses: pose_book,
    };
    let gt_tasks = sim::export::clio_tasks(&world);
    let mut gt: Tasks<memory::OrientedBox> = Vec::new();
    let mut preds: Tasks<ScoredBox> = Vec::new();
    let mut queries = BTreeMap::new();
    let mut query_wall = std::time::Duration::ZERO;
    let mut segmenter_calls = 0usize;
    for (q, boxes) in &gt_tasks {
        gt.push((
            q.clone(),
            boxes.iter().map(|b| to_memory_box(&(b.into()))).collect(),
        ));
        let t = Instant::now();
        let outcome = mapper.query_objects(q, &text, &segmenter)?;
        query_wall += t.elapsed();
        segmenter_calls += outcome.stats.segmenter_calls;
        let inst = outcome.result.instances();
        let pred: Vec<ScoredBox> = inst
            .iter()
            .map(|o| ScoredBox {
                bbox: align_box(&align, &o.bbox),
                score: f64::from(o.score),
            })
            .collect();
        let task_gt = gt.last().map(|t| vec![t.clone()]).unwrap_or_default();
        let task_clio = clio_metrics(&task_gt, &vec![(q.clone(), pred.clone())])?;
        queries.insert(
            q.clone(),
            QueryReport {
                found: inst.len(),
                truth: boxes.len(),
                clio: task_clio,
                stats: outcome.stats,
            },
        );
        preds.push((q.clone(), pred));
    }
    let clio = clio_metrics(&gt, &preds)?;
    // The ground truth and the (aligned) predictions, so `foundit eval clio` reproduces the figure.
    sim::export::write_clio_tasks(&opts.out.join("objects_gt.yaml"), &gt_tasks)
        .map_err(|e| PipelineError::Input(e.to_string()))?;
    sim::export::write_atomic(
        &opts.out.join("objects_pred.yaml"),
        memory::metrics::write_clio_predictions(&preds).as_bytes(),
    )
    .map_err(|e| PipelineError::Input(e.to_string()))?;
    let mut absent_queries = BTreeMap::new();
    for q in ABSENT_CANDIDATES
        .iter()
        .filter(|q| world.class_id(q).is_none())
    {
        let t = Instant::now();
        let o = mapper.query_objects(q, &text, &segmenter)?;
        query_wall += t.elapsed();
        segmenter_calls += o.stats.segmenter_calls;
        absent_queries.insert(
            q.to_string(),
            matches!(o.result, memory::QueryResult::NotPresent),
        );
    }
    log(&format!(
        "objects: strict recall {:.3}, weak recall {:.3}, IoU {:.3}",
        clio.strict_recall, clio.weak_recall, clio.avg_iou
    ));
    let objects = ObjectReport {
        strict_recall: clio.strict_recall,
        weak_recall: clio.weak_recall,
        iou: clio.avg_iou,
        clio,
        queries,
        absent_queries,
        segmenter_calls,
        query_wall_s: query_wall.as_secs_f64(),
    };

    // Rooms: closed-set partition against the ground-truth rooms (HOV-SG).
    let stats_places = mapper.place_stats()?;
    let mut vocab: Vec<&str> = Vec::new();
    for r in world.rooms() {
        if !vocab.contains(&r.kind.label()) {
            vocab.push(r.kind.label());
        }
    }
    let categories: Vec<Vec<f32>> = vocab.iter().map(|v| labels.embed(v)).collect();
    let mut partition = regions::closed_set_partition(
        mapper.places().graph(),
        &stats_places,
        &categories,
        &regions::closed_set::PartitionParams::default(),
    )?;
    let tile = config.places.tile_size;
    let g = mapper.places().graph();
    // Per place index: the keyframes that saw it (step 8) and its centre (step 9).
    let (views, place_centres): (Vec<Vec<u64>>, Vec<[f64; 3]>) = (0
        ..petgraph::visit::NodeIndexable::node_bound(g))
        .map(
            |i| match g.node_weight(petgraph::stable_graph::NodeIndex::new(i)) {
                Some(p) => (
                    p.keyframes.iter().map(|k| k.keyframe.0).collect(),
                    [p.centre.x, p.centre.y, p.centre.z],
                ),
                None => (Vec::new(), [f64::NAN; 3]),
            },
        )
        .unzip();
    // Step 8: same-category rooms seen from the same keyframes are one room (floor that the
    // graph cannot reach past furniture).
    let covisible_joins = regions::join_covisible_rooms(
        &mut partition,
        &views,
        regions::closed_set::DEFAULT_COVISIBLE_SHARE,
    )?;
    // Step 9: same-category rooms in different graph components whose places see each other
    // across furniture (no wall between them) are one room.
    let components = mapper.places().components();
    let visible_joins = regions::join_visible_rooms(
        &mut partition,
        &place_centres,
        &components,
        regions::closed_set::DEFAULT_VISIBLE_GAP,
        |i, j| {
            let (a, b) = (place_centres[i], place_centres[j]);
            mapper
                .places()
                .line_of_sight(&Point3::from(a), &Point3::from(b))
        },
    )?;
    let place_cloud = |nodes: &[usize]| -> Vec<[f64; 3]> {
        // Each place stands for its tile: fill it on the 0.05 m evaluation grid.
        let mut pts = Vec::new();
        let steps = (tile / 0.05).round().max(1.0) as i32;
        for &n in nodes {
            let Some(p) = g.node_weight(petgraph::stable_graph::NodeIndex::new(n)) else {
                continue;
            };
            let c = align.apply(&p.centre);
            for i in 0..steps {
                for j in 0..steps {
                    let dx = (f64::from(i) + 0.5) * 0.05 - tile / 2.0;
                    let dy = (f64::from(j) + 0.5) * 0.05 - tile / 2.0;
                    pts.push([c.x + dx * align.scale, c.y + dy * align.scale, c.z]);
                }
            }
        }
        pts
    };
    let tile_rooms: Vec<Vec<[f64; 3]>> = partition
        .rooms
        .iter()
        .map(|r| place_cloud(&r.places))
        .collect();
    let gt_rooms_pts = sim::export::room_points(&world, 0.05);
    let gt_rooms: Vec<Vec<[f64; 3]>> = gt_rooms_pts.iter().map(|r| r.points.clone()).collect();
    // Ground-truth rooms flattened once, for the tile, filled and per-room scores.
    let flat = |rooms: &[Vec<[f64; 3]>]| {
        rooms
            .iter()
            .map(|r| regions::metrics::FlatRoom::from_points(r))
            .collect::<std::result::Result<Vec<_>, _>>()
    };
    let gt_flat = flat(&gt_rooms)?;
    let tile_scores = regions::metrics::precision_recall_flat(&flat(&tile_rooms)?, &gt_flat);
    // Dense coverage of the floor mask (HOV-SG's evaluation area) by nearest place.
    let floor: Vec<[f64; 3]> = gt_rooms.iter().flatten().copied().collect();
    let centres: Vec<Vec<[f64; 3]>> = partition
        .rooms
        .iter()
        .map(|r| {
            r.places
                .iter()
                .filter_map(|&n| {
                    g.node_weight(petgraph::stable_graph::NodeIndex::new(n))
                        .map(|p| {
                            let c = align.apply(&p.centre);
                            [c.x, c.y, c.z]
                        })
                })
                .collect()
        })
        .collect();
    let pred_rooms = regions::metrics::fill_floor(&centres, &floor, 1.5)?;
    let pred_flat = flat(&pred_rooms)?;
    let scores = regions::metrics::precision_recall_flat(&pred_flat, &gt_flat);
    let per_room: Vec<RoomRecall> = gt_rooms_pts
        .iter()
        .zip(&gt_flat)
        .map(|(r, g)| {
            let (k, share) = pred_flat
                .iter()
                .map(|p| regions::metrics::share(g, p))
                .enumerate()
                .fold(
                    (usize::MAX, 0.0),
                    |b, (k, v)| if v > b.1 { (k, v) } else { b },
                );
            RoomRecall {
                room: r.label.clone(),
                id: r.id,
                share,
                predicted: partition
                    .rooms
                    .get(k)
                    .and_then(|p| vocab.get(p.category))
                    .map_or_else(String::new, |v| v.to_string()),
            }
        })
        .collect();
    // Open-vocabulary region queries: which ground-truth rooms do the regions cover?
    let mut region_queries = BTreeMap::new();
    let region_index = mapper.region_index(stats_places)?;
    for v in &vocab {
        let regs = region_index.query(&labels.embed(v))?;
        let mut hit = Vec::new();
        for r in &regs {
            let mut votes: BTreeMap<String, usize> = BTreeMap::new();
            for n in &r.places {
                if let Some(p) = g.node_weight(*n) {
                    let c = align.apply(&p.centre);
                    if let Some(room) = world.room_at(c.x, c.y).and_then(|id| world.room(id)) {
                        *votes.entry(room.name.clone()).or_default() += 1;
                    }
                }
            }
            if let Some((name, _)) = votes.into_iter().max_by_key(|(_, c)| *c) {
                hit.push(name);
            }
        }
        region_queries.insert(v.to_string(), hit);
    }
    log(&format!(
        "rooms: precision {:.3}, recall {:.3} ({} predicted, {} true)",
        scores.precision,
        scores.recall,
        pred_rooms.len(),
        gt_rooms.len()
    ));
    let rooms = RoomReport {
        precision: scores.precision,
        recall: scores.recall,
        tiles_precision: tile_scores.precision,
        tiles_recall: tile_scores.recall,
        predicted_rooms: pred_rooms.len(),
        gt_rooms: gt_rooms.len(),
        covisible_joins,
        visible_joins,
        region_queries,
        per_room,
    };

    // Paths between consecutive room centres.
    let inv = |p: Point3<f64>| -> Point3<f64> {
        Point3::from(align.rotation.transpose() * ((p.coords - align.translation) / align.scale))
    };
    let room_centres: Vec<(String, Point3<f64>)> = world
        .rooms()
        .iter()
        .filter_map(|r| {
            let c = r.footprint.center();
            // A traversable floor point near the room centre (furniture may stand at the centre).
            gt_rooms_pts
                .iter()
                .find(|g| g.id == r.id.0)?
                .points
                .iter()
                .filter(|p| world.is_traversable(p[0], p[1]))
                .min_by(|a, b| {
                    let da = (a[0] - c.x).powi(2) + (a[1] - c.y).powi(2);
                    let db = (b[0] - c.x).powi(2) + (b[1] - c.y).powi(2);
                    da.total_cmp(&db)
                })
                .map(|p| (r.name.clone(), Point3::new(p[0], p[1], p[2])))
        })
        .collect();
    let (mut planned, mut valid, mut ratios) = (0usize, 0usize, Vec::new());
    let mut routes = Vec::new();
    for w in room_centres.windows(2) {
        let ((from, a), (to, b)) = (&w[0], &w[1]);
        planned += 1;
        let mut route = RouteReport {
            from: from.clone(),
            to: to.clone(),
            found: false,
            points: 0,
            off_floor_points: 0,
            off_floor: Vec::new(),
            max_off_floor_m: 0.0,
        };
        if let Route::Found(path) = mapper.plan(&inv(*a), &inv(*b)) {
            let pts: Vec<Point3<f64>> = path.points.iter().map(|p| align.apply(p)).collect();
            route.found = true;
            route.points = pts.len();
            for p in pts.iter().filter(|p| !world.is_traversable(p.x, p.y)) {
                route.off_floor_points += 1;
                route.off_floor.push([p.x, p.y]);
                route.max_off_floor_m = route.max_off_floor_m.max(distance_to_floor(&world, p));
            }
            if route.off_floor_points == 0 {
                valid += 1;
            }
            if let Some(truth) = world.shortest_floor_path(
                nalgebra::Point2::new(a.x, a.y),
                nalgebra::Point2::new(b.x, b.y),
                0.05,
            ) && truth > 0.0
            {
                ratios.push(path.length * align.scale / truth);
            }
        }
        routes.push(route);
    }
    let paths = PathReport {
        planned,
        valid_fraction: if planned == 0 {
            0.0
        } else {
            valid as f64 / planned as f64
        },
        mean_length_ratio: if ratios.is_empty() {
            0.0
        } else {
            ratios.iter().sum::<f64>() / ratios.len() as f64
        },
        routes,
    };
    log(&format!(
        "paths: {valid}/{planned} valid, mean length ratio {:.3}",
        paths.mean_length_ratio
    ));

    // Sequential task grounding with the offline baseline agent (SG3D s-acc / t-acc).
    let tasks = crate::sim_tasks::sim_tasks(&world, "apartment");
    let n_places = mapper.places().len();
    let n_edges = mapper.places().graph().edge_count();
    let timing = mean_timing(mapper.timings());
    let agent = ground_tasks(
        &mut mapper,
        &text,
        &segmenter,
        &world,
        &align,
        &tasks,
        &mut |t, scene| agent::BaselineAgent.run(t, scene),
        &opts.out.join("agent"),
    )?;
    let tasks_path = opts.out.join("sg3d_tasks.json");
    agent::sg3d::write_sg3d(&tasks_path, &tasks)
        .map_err(|e| PipelineError::Input(e.to_string()))?;
    log(&format!(
        "agent (baseline): s-acc {:.3}, t-acc {:.3} over {} tasks",
        agent.s_acc, agent.t_acc, agent.tasks
    ));

    let metrics = Metrics {
        seed: opts.seed,
        geometry: if opts.posed { "posed" } else { "gfm_oracle" },
        objects,
        rooms,
        paths,
        trajectory,
        agent,
        timing_ms_per_submap: timing,
        map: MapReport {
            frames: stats.frames,
            keyframes: stats.keyframes,
            submaps: stats.submaps,
            places: n_places,
            place_edges: n_edges,
        },
        wall_s: start.elapsed().as_secs_f64(),
    };
    let path = opts.out.join("metrics.json");
    let text =
        serde_json::to_string_pretty(&metrics).map_err(|e| PipelineError::Input(e.to_string()))?;
    crate::io::write_atomic(&path, text.as_bytes()).map_err(io(&path))?;
    Ok(metrics)
}

/// Runs an agent on sequential tasks over the map and scores it (SG3D s-acc / t-acc) against the
/// simulated world: an answer counts when it is the instance of the step's label nearest (within
/// 1 m) to the answered box centre, after mapping the box into the world with `align`. Each
/// task's outcome (transcript and scene graph) is saved as `out/task-K.json`.
#[allow(clippy::too_many_arguments)]
pub fn ground_tasks<T: memory::TextEncoder, S: memory::Segmenter>(
    mapper: &mut Mapper,
    text: T,
    segmenter: S,
    world: &World,
    align: &Similarity,
    tasks: &[agent::sg3d::Sg3dTask],
    run: &mut dyn FnMut(&agent::Task, &mut dyn agent::scene::SceneGraph) -> agent::TaskOutcome,
    out: &Path,
) -> Result<AgentReport> {
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| PipelineError::Io { path, source }
    };
    let gt_objects: Vec<(String, u32, Point3<f64>)> = world
        .objects()
        .iter()
        .map(|o| (o.label.clone(), o.id.0, o.obb.center))
        .collect();
    let mut scene = crate::scene::MapScene::new(mapper, text, segmenter)?;
    let mut predictions = Vec::new();
    let (mut absent_steps, mut absent_none) = (0usize, 0usize);
    std::fs::create_dir_all(out).map_err(io(out))?;
    for (k, t) in tasks.iter().enumerate() {
        let outcome = run(&t.to_task(format!("task-{k}")), &mut scene);
        let save = out.join(format!("task-{k}.json"));
        outcome
            .save(&save)
            .map_err(|e| PipelineError::Input(e.to_string()))?;
        let mut answers = Vec::new();
        for (step, a) in t.action_steps.iter().zip(&outcome.answers) {
            // An answer is the instance of its label nearest to the (aligned) box centre.
            let gt_id = a
                .as_ref()
                .and_then(|id| outcome.graph.objects.get(id))
                .and_then(|o| {
                    let c = align.apply(&Point3::from(o.center));
                    gt_objects
                        .iter()
                        .filter(|(label, _, _)| *label == o.label)
                        .map(|(_, id, p)| (id, (p - c).norm()))
                        .filter(|(_, d)| *d < 1.0)
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .map(|(id, _)| id.to_string())
                });
            if step.target_id.is_none() {
                absent_steps += 1;
                absent_none += usize::from(a.is_none());
            }
            answers.push(gt_id);
        }
        predictions.push(answers);
    }
    let s =
        agent::evaluate(tasks, &predictions).map_err(|e| PipelineError::Input(e.to_string()))?;
    Ok(AgentReport {
        s_acc: s.s_acc,
        t_acc: s.t_acc,
        tasks: s.tasks,
        steps: s.steps,
        absent_answered_none: absent_none,
        absent_steps,
    })
}

/// The similarity that maps the map's keyframe camera centres onto their ground-truth centres
/// (Umeyama with scale), and the RMSE after it (ATE). A posed map ([`Anchoring::Posed`]) is in
/// the ground truth's frame already: its alignment is the identity, not estimated (a trajectory
/// that only turns on the spot has no similarity to estimate).
pub fn trajectory_alignment(mapper: &Mapper) -> Result<(Similarity, TrajectoryReport)> {
    let (mut est, mut gt) = (Vec::new(), Vec::new());
    for k in mapper.keyframes() {
        if let (Some(c), Some(p)) = (mapper.camera_centre(k), k.gt_pose) {
            est.push(c);
            gt.push(Point3::new(p[0], p[1], p[2]));
        }
    }
    let align = if mapper.anchoring() == Anchoring::Posed {
        Similarity::identity()
    } else if let Some(a) = umeyama(&est, &gt, true) {
        a
    } else {
        // The centres alone do not fix a similarity (a turn on the spot, a straight walk): each
        // keyframe also gives its point one unit along the optical axis (in the map's units,
        // metres by its metric anchor), where the cameras' orientations differ.
        let (mut est2, mut gt2) = (est.clone(), gt.clone());
        for k in mapper.keyframes() {
            let (Some(p), Some(ahead)) = (
                k.gt_pose,
                crate::geometry::transform(
                    &mapper.world_from_camera(k),
                    &Point3::new(0.0, 0.0, 1.0),
                ),
            ) else {
                continue;
            };
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                p[6], p[3], p[4], p[5],
            ));
            est2.push(ahead);
            gt2.push(Point3::new(p[0], p[1], p[2]) + q * nalgebra::Vector3::z());
        }
        umeyama(&est2, &gt2, true).ok_or_else(|| {
            PipelineError::Input(format!(
                "cannot align the map to the ground truth: {} keyframes with a true pose do not fix a similarity",
                est.len()
            ))
        })?
    };
    let moved: Vec<Point3<f64>> = est.iter().map(|p| align.apply(p)).collect();
    let report = TrajectoryReport {
        ate_rmse_m: rmse(&moved, &gt),
        alignment_scale: align.scale,
        keyframes: est.len(),
    };
    Ok((align, report))
}

/// Distance (metres) from `p` to the nearest traversable floor of `world` in the horizontal plane,
/// searched on rings of 1 cm steps (16 directions per ring, more on larger rings) up to 1 m; 1 m when
/// nothing nearer is traversable.
fn distance_to_floor(world: &sim::World, p: &Point3<f64>) -> f64 {
    for step in 1..=100 {
        let r = f64::from(step) * 0.01;
        let n = (16.0_f64).max((2.0 * std::f64::consts::PI * r / 0.01).ceil()) as usize;
        for k in 0..n {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            if world.is_traversable(p.x + r * a.cos(), p.y + r * a.sin()) {
                return r;
            }
        }
    }
    1.0
}
