//! The measurements of the report, one function per case, each timed in its own process (the
//! `report measure CASE SIZE REPS DIR` child) so that its peak resident set is its own.
//!
//! Timing: one warm-up call (also builds caches), then `reps` timed repetitions. A repetition
//! runs `inner` calls back to back, `inner` chosen from the warm-up so that one repetition lasts
//! at least [`MIN_REP_S`]; the per-call time of a repetition is its time over `inner`. The Python
//! peers (`bench/peers/peers.py`) time themselves the same way.

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Vector3;
use serde_json::{Map, Value, json};

use crate::inputs;

/// The shortest repetition: calls shorter than this are batched.
pub const MIN_REP_S: f64 = 0.005;

/// The timed result of one case in one process.
#[derive(Debug, Clone, Default)]
pub struct Measurement {
    /// Seconds per call, one entry per repetition.
    pub times_s: Vec<f64>,
    /// Case-specific results (final errors, kappas, counts) for the agreement checks.
    pub info: Map<String, Value>,
}

/// Times `f`: a warm-up call, then `reps` repetitions of `inner` calls (see the module docs).
pub fn time_reps<T>(reps: usize, mut f: impl FnMut() -> Result<T>) -> Result<(Vec<f64>, T)> {
    let t0 = Instant::now();
    let mut last = f()?;
    let warm = t0.elapsed().as_secs_f64().max(1e-9);
    let inner = ((MIN_REP_S / warm).ceil() as usize).clamp(1, 100_000);
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        for _ in 0..inner {
            last = black_box(f()?);
        }
        times.push(t.elapsed().as_secs_f64() / inner as f64);
    }
    Ok((times, last))
}

/// Every case this module measures, with a one-line description (the report's table rows).
pub const CASES: &[(&str, &str)] = &[
    (
        "sl4_lm",
        "sl4-graph Levenberg-Marquardt (size 0: gtsam's sphere2500 Pose3, else an SL(4) ring of SIZE nodes)",
    ),
    (
        "gmm",
        "regions::gmm_split_with, 1-D 2-component GMM on SIZE points",
    ),
    (
        "gmm_linfa",
        "linfa-clustering GaussianMixtureModel, same data and tolerances",
    ),
    (
        "louvain",
        "regions::louvain on a places-like graph of SIZE nodes",
    ),
    (
        "dijkstra",
        "places::dijkstra_path corner to corner on a places-like graph of SIZE nodes",
    ),
    (
        "vmf_fit",
        "vmf::Vmf::fit of 1000 samples in SIZE dimensions (kappa 40)",
    ),
    (
        "vmf_fit_batch",
        "vmf::fit_batch of 10,000 places x 1024 d streaming statistics",
    ),
    (
        "plane",
        "places::fit_plane (RANSAC 200 iterations + LS refinement) on SIZE points",
    ),
    (
        "obb_pca",
        "memory::OrientedBox::fit(Pca) on SIZE object points",
    ),
    (
        "obb_min",
        "memory::OrientedBox::fit(MinVolume) on SIZE object points",
    ),
    (
        "lk",
        "gfm keyframe tracker: two pyramids + LK of 1000 points, 518 x 294",
    ),
    ("minilm", "gfm MiniLM-L6 embedding of a short query"),
    (
        "ground_head",
        "ground-head inference: 17 frames of 37 x 21 tokens, C = 2048, to 518 x 294 logits",
    ),
    ("region_query", "regions::query on SIZE places, d = 512"),
    (
        "region_query_prepared",
        "regions::RegionIndex::query on SIZE places, d = 512 (index built once)",
    ),
    (
        "object_query",
        "memory::ObjectMemory::query cache miss over SIZE keyframes, d = 1024, empty segmenter",
    ),
    (
        "segmented_keyframe",
        "memory: one segmented keyframe (518 x 294, the largest object in view, GFM-oracle depth) to filtered points and a minimal box, foundit's settings",
    ),
    (
        "places_integrate",
        "places: integrate one submap of 16 x 518 x 294 points into a layer holding 2",
    ),
    ("render", "sim ray caster: one 518 x 294 frame"),
];

/// Runs one case (`size` as in [`CASES`]; `dir` holds shared input files).
pub fn run_case(case: &str, size: usize, reps: usize, dir: &Path) -> Result<Measurement> {
    let mut info = Map::new();
    let times = match case {
        "sl4_lm" => {
            let path = sl4_input(dir, size)?;
            let problem = sl4_graph::problem::Problem::from_file(
                sl4_graph::io::read_graph(&path).with_context(|| format!("{}", path.display()))?,
            )?;
            let (t, sol) = time_reps(reps, || {
                Ok(sl4_graph::Optimizer::default()
                    .optimize(&problem.graph, problem.values.clone())?)
            })?;
            info.insert("final_error".into(), json!(sol.final_error));
            info.insert("initial_error".into(), json!(sol.initial_error));
            info.insert("iterations".into(), json!(sol.iterations));
            t
        }
        "gmm" => {
            let data = gmm_data(size);
            let p = regions::GmmParams::default();
            let (t, s) = time_reps(reps, || Ok(regions::gmm_split_with(&data, &p)?))?;
            info.insert("means".into(), json!(s.mixture.means));
            info.insert("iterations".into(), json!(s.iterations));
            t
        }
        "gmm_linfa" => {
            use linfa::prelude::*;
            let data = gmm_data(size);
            let p = regions::GmmParams::default();
            let x = ndarray016::Array2::from_shape_vec((data.len(), 1), data)?;
            let ds = DatasetBase::from(x);
            let (t, m) = time_reps(reps, || {
                linfa_clustering::GaussianMixtureModel::params(2)
                    .tolerance(p.tol)
                    .max_n_iterations(p.max_iter as u64)
                    .reg_covariance(p.reg_covar)
                    .fit(&ds)
                    .map_err(|e| anyhow!("linfa: {e}"))
            })?;
            let mut means: Vec<f64> = m.means().iter().copied().collect();
            means.sort_by(f64::total_cmp);
            info.insert("means".into(), json!(means));
            t
        }
        "louvain" => {
            let (g, _) = louvain_graph(size);
            let (t, comms) =
                time_reps(reps, || Ok(regions::louvain(&g, |e| *e.weight(), 1.0, 0)?))?;
            let q = regions::modularity(&g, |e| *e.weight(), &comms, 1.0)?;
            info.insert("modularity".into(), json!(q));
            info.insert(
                "communities".into(),
                json!(comms.iter().max().map_or(0, |m| m + 1)),
            );
            t
        }
        "dijkstra" => {
            let (g, side) = dijkstra_graph(size);
            let a = petgraph::graph::NodeIndex::new(0);
            let b = petgraph::graph::NodeIndex::new(side * side - 1);
            let (t, r) = time_reps(reps, || {
                places::dijkstra_path(&g, a, b, |e| *e.weight())
                    .ok_or_else(|| anyhow!("unreachable"))
            })?;
            info.insert("length".into(), json!(r.0));
            info.insert("path_nodes".into(), json!(r.1.len()));
            t
        }
        "vmf_fit" => {
            let data = inputs::vmf_samples(size, 1000, 40.0, 3)?;
            let (t, v) = time_reps(reps, || Ok(vmf::Vmf::fit(size, &data)?))?;
            info.insert("kappa".into(), json!(v.kappa()));
            t
        }
        "vmf_fit_batch" => {
            let places = fit_batch_places(size.max(1));
            let (t, out) = time_reps(reps, || Ok(vmf::fit_batch(&places)))?;
            info.insert(
                "fitted".into(),
                json!(out.iter().filter(|r| r.is_ok()).count()),
            );
            t
        }
        "plane" => {
            let pts = inputs::plane_cloud(size, 5);
            let p = places::PlaneFitParams::default();
            let (t, fit) = time_reps(reps, || Ok(places::fit_plane(&pts, &p)?))?;
            let n = fit.plane.normal;
            info.insert("normal".into(), json!([n.x, n.y, n.z]));
            info.insert("inliers_checked".into(), json!(fit.inliers));
            t
        }
        "obb_pca" | "obb_min" => {
            let pts = inputs::object_cloud(size, 6);
            let how = if case == "obb_pca" {
                memory::BoxFit::Pca
            } else {
                memory::BoxFit::MinVolume
            };
            let up = Vector3::z();
            let (t, b) = time_reps(reps, || {
                memory::OrientedBox::fit(&pts, how, &up).ok_or_else(|| anyhow!("no box"))
            })?;
            info.insert("volume".into(), json!(b.volume()));
            t
        }
        "lk" => {
            let inp = inputs::lk_input()?;
            let to_f = |v: &[u8]| v.iter().map(|&x| f32::from(x)).collect::<Vec<f32>>();
            let a = gfm::GrayImage::new(inp.width, inp.height, to_f(&inp.a))?;
            let b = gfm::GrayImage::new(inp.width, inp.height, to_f(&inp.b))?;
            let lk = gfm::keyframe::LkParams::default();
            let (t, tracks) = time_reps(reps, || {
                let pa = gfm::keyframe::Pyramid::new(&a, lk.max_level);
                let pb = gfm::keyframe::Pyramid::new(&b, lk.max_level);
                Ok(gfm::keyframe::track(&pa, &pb, &inp.points, None, &lk)?)
            })?;
            let pa = gfm::keyframe::Pyramid::new(&a, lk.max_level);
            let pb = gfm::keyframe::Pyramid::new(&b, lk.max_level);
            let (t_track, _) = time_reps(reps, || {
                Ok(gfm::keyframe::track(&pa, &pb, &inp.points, None, &lk)?)
            })?;
            info.insert(
                "track_only_median_s".into(),
                json!(crate::stats::median(&t_track)),
            );
            info.insert("ok".into(), json!(tracks.iter().filter(|t| t.ok).count()));
            let next: Vec<[f32; 2]> = tracks.iter().map(|t| [t.x, t.y]).collect();
            info.insert("next".into(), json!(next));
            t
        }
        "minilm" => {
            let dir = gfm::minilm::MiniLm::locate_with_python(&inputs::python())
                .context("run ./setup.sh: MiniLM weights missing")?;
            let m = gfm::minilm::MiniLm::from_dir(&dir)?;
            let (t, e) = time_reps(reps, || Ok(m.embed("turn off the stove")?))?;
            info.insert("dim".into(), json!(e.len()));
            t
        }
        "ground_head" => {
            use candle_core::{Device, Tensor};
            let config = ground_head::HeadConfig::default();
            let head = ground_head::GroundHead::new(config.clone(), 0)?;
            let tokens = Tensor::randn(
                0f32,
                1.0,
                (17, config.tokens_per_frame(), config.in_channels),
                &Device::Cpu,
            )?;
            let (t, out) = time_reps(reps, || Ok(head.predict_logits(&tokens)?))?;
            info.insert("output_shape".into(), json!(out.dims()));
            t
        }
        "region_query" => {
            let p = inputs::region_problem(size, 512);
            let params = regions::Params::default();
            let (t, r) = time_reps(reps, || {
                Ok(regions::query(&p.graph, &p.stats, &p.query, &params)?)
            })?;
            info.insert("places".into(), json!(p.graph.node_count()));
            info.insert("regions".into(), json!(r.len()));
            t
        }
        "region_query_prepared" => {
            let p = inputs::region_problem(size, 512);
            let params = regions::Params::default();
            let t_build = Instant::now();
            let index = regions::RegionIndex::new(&p.graph, &p.stats, &params)?;
            info.insert(
                "index_build_s".into(),
                json!(t_build.elapsed().as_secs_f64()),
            );
            let (t, r) = time_reps(reps, || Ok(index.query(&p.query)?))?;
            info.insert("places".into(), json!(p.graph.node_count()));
            info.insert("regions".into(), json!(r.len()));
            t
        }
        "object_query" => {
            let base = inputs::store_parent(dir);
            let tmp = tempfile::tempdir_in(&base)?;
            info.insert("store_on".into(), json!(base.display().to_string()));
            let t_build = Instant::now();
            let (mut mem, q) = inputs::keyframe_store(tmp.path(), size, 1024)?;
            info.insert(
                "store_build_s".into(),
                json!(t_build.elapsed().as_secs_f64()),
            );
            let text = FixedText(q);
            let (t, out) = time_reps(reps, || {
                mem.invalidate("get the mug");
                Ok(mem.query("get the mug", &text, &NothingSegmenter)?)
            })?;
            info.insert("candidates".into(), json!(out.stats.candidates));
            t
        }
        "segmented_keyframe" => {
            let kfs = inputs::segmented_keyframes(size.max(1), 5)?;
            // `foundit`'s cloud settings (its `Config` default): plane depth over 9 x 9
            let params = memory::cloud::CloudParams {
                plane_depth: true,
                depth_edge_window: 4,
                ..memory::cloud::CloudParams::default()
            };
            // back-projection, filters and the minimal box of one keyframe; its point count
            let one = |kf: &inputs::SegmentedKeyframe| -> Result<usize> {
                let cloud = memory::cloud::backproject_mask(
                    &kf.mask,
                    &kf.depth,
                    Some(&kf.confidence),
                    kf.threshold,
                    &kf.intrinsics,
                    &kf.world_from_camera,
                    &params,
                )?;
                black_box(memory::OrientedBox::fit(
                    &cloud.world,
                    memory::BoxFit::MinVolume,
                    &Vector3::z(),
                ));
                Ok(cloud.world.len())
            };
            // every call processes all keyframes once; the time is per keyframe below
            let (t, points) = time_reps(reps, || kfs.iter().map(one).sum::<Result<usize>>())?;
            let mask_px: usize = kfs.iter().map(|k| k.mask.count()).sum();
            info.insert("keyframes".into(), json!(kfs.len()));
            info.insert("mean_mask_pixels".into(), json!(mask_px / kfs.len()));
            info.insert("mean_points".into(), json!(points / kfs.len()));
            t.into_iter().map(|x| x / kfs.len() as f64).collect()
        }
        "places_integrate" => {
            let mut base = places::PlacesLayer::new(places::Params::default())?;
            for s in 0..2u64 {
                let inp = inputs::submap_input(16, 10 + s)?;
                base.integrate_submap(places::SubmapId(s), &observation(&inp))?;
            }
            let inp = inputs::submap_input(16, 1)?;
            let obs = observation(&inp);
            let mut times = Vec::with_capacity(reps);
            let mut layer = base.clone();
            layer.integrate_submap(places::SubmapId(100), &obs)?; // warm-up
            for _ in 0..reps {
                let mut layer = base.clone();
                let t = Instant::now();
                layer.integrate_submap(places::SubmapId(100), &obs)?;
                times.push(t.elapsed().as_secs_f64());
                black_box(&layer);
            }
            info.insert("places".into(), json!(layer.len()));
            info.insert("points".into(), json!(inp.ground.len() + inp.other.len()));
            times
        }
        "render" => {
            let world = sim::World::generate(&sim::WorldParams::default())?;
            let traj = world.trajectory(&sim::TrajectoryParams::default())?;
            let k = sim::Intrinsics::default();
            let poses: Vec<_> = (0..64)
                .map(|i| traj[i * traj.len() / 64].world_from_camera)
                .collect();
            let mut i = 0usize;
            let (t, _) = time_reps(reps, || {
                i += 1;
                Ok(sim::render(&world, &k, &poses[i % poses.len()]))
            })?;
            t
        }
        other => bail!("unknown case {other:?}"),
    };
    Ok(Measurement {
        times_s: times,
        info,
    })
}

/// Writes the input files a peer needs for `case` at `size` into `dir` and returns the peer's
/// arguments after the case name (see `bench/peers/peers.py`). `None`: the case has no peer.
pub fn prepare_peer(case: &str, size: usize, dir: &Path) -> Result<Option<Vec<String>>> {
    let s = |p: &Path| p.display().to_string();
    Ok(Some(match case {
        "sl4_lm" => vec![s(&sl4_input(dir, size)?)],
        "gmm" => {
            let p = dir.join(format!("gmm{size}.f64"));
            inputs::write_f64(&p, &gmm_data(size))?;
            let g = regions::GmmParams::default();
            vec![
                s(&p),
                g.tol.to_string(),
                g.max_iter.to_string(),
                g.reg_covar.to_string(),
            ]
        }
        "louvain" => {
            let p = dir.join(format!("louvain{size}.edges"));
            inputs::write_edges(&p, &louvain_graph(size).0)?;
            vec![s(&p)]
        }
        "dijkstra" => {
            let (g, side) = dijkstra_graph(size);
            let p = dir.join(format!("dijkstra{size}.edges"));
            inputs::write_edges(&p, &g)?;
            vec![s(&p), "0".into(), (side * side - 1).to_string()]
        }
        "vmf_fit" => {
            let p = dir.join(format!("vmf{size}.f32"));
            inputs::write_f32(&p, &inputs::vmf_samples(size, 1000, 40.0, 3)?)?;
            vec![s(&p), size.to_string()]
        }
        "plane" => {
            let p = dir.join(format!("plane{size}.f64"));
            inputs::write_points(&p, &inputs::plane_cloud(size, 5))?;
            let f = places::PlaneFitParams::default();
            vec![
                s(&p),
                f.inlier_threshold.to_string(),
                f.iterations.to_string(),
            ]
        }
        "obb_pca" | "obb_min" => {
            let p = dir.join(format!("object{size}.f64"));
            inputs::write_points(&p, &inputs::object_cloud(size, 6))?;
            vec![s(&p)]
        }
        "lk" => {
            let inp = inputs::lk_input()?;
            let (a, b, pts) = (
                dir.join("lk_a.u8"),
                dir.join("lk_b.u8"),
                dir.join("lk_pts.f32"),
            );
            std::fs::write(&a, &inp.a)?;
            std::fs::write(&b, &inp.b)?;
            let flat: Vec<f32> = inp.points.iter().flat_map(|p| [p.0, p.1]).collect();
            inputs::write_f32(&pts, &flat)?;
            vec![
                s(&a),
                s(&b),
                inp.width.to_string(),
                inp.height.to_string(),
                s(&pts),
            ]
        }
        _ => return Ok(None),
    }))
}

fn sl4_input(dir: &Path, size: usize) -> Result<std::path::PathBuf> {
    if size == 0 {
        Ok(inputs::gtsam_data_dir()?.join("sphere2500.txt"))
    } else {
        inputs::sl4_ring(dir, size)
    }
}

fn gmm_data(size: usize) -> Vec<f64> {
    let n0 = size * 3 / 5;
    inputs::bimodal(n0, size - n0, 1)
}

fn louvain_graph(size: usize) -> (petgraph::graph::UnGraph<[f64; 3], f64>, usize) {
    let side = ((size as f64).sqrt().round() as usize).max(2);
    (inputs::places_like_graph(side, 20, false, 1).0, side)
}

/// Rooms of 20 x 20 tiles with one door per wall: `side` is a multiple of 20 so that every room is
/// whole and connected (about `size` nodes).
fn dijkstra_graph(size: usize) -> (petgraph::graph::UnGraph<[f64; 3], f64>, usize) {
    let side = (((size as f64).sqrt() / 20.0).round() as usize).max(1) * 20;
    (inputs::places_like_graph(side, 20, true, 4).0, side)
}

fn observation(inp: &inputs::SubmapInput) -> places::SubmapObservation<'_> {
    places::SubmapObservation {
        ground: &inp.ground,
        other: &inp.other,
        world_from_submap: inp.world_from_submap,
        up_hint: None,
    }
}

/// `n` places of 1024-d streaming statistics with 2-8 views each (as in `vmf/benches/vmf.rs`).
pub fn fit_batch_places(n: usize) -> Vec<vmf::VmfStats> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let dim = 1024;
    (0..n)
        .map(|i| {
            let base: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect();
            let mut s = vmf::VmfStats::new(dim);
            let spread = 0.2 + 0.1 * (i % 7) as f32;
            for _ in 0..(2 + i % 7) {
                let v: Vec<f32> = base
                    .iter()
                    .map(|b| b + spread * (rng.random::<f32>() * 2.0 - 1.0))
                    .collect();
                // random views are finite and non-zero
                let _ = s.push(&v);
            }
            s
        })
        .collect()
}

/// A text encoder that returns a fixed embedding.
pub struct FixedText(pub Vec<f32>);

impl memory::TextEncoder for FixedText {
    fn dim(&self) -> usize {
        self.0.len()
    }
    fn encode_text(&self, _: &str) -> std::result::Result<Vec<f32>, memory::ModelError> {
        Ok(self.0.clone())
    }
}

/// A segmenter that finds nothing, instantly: what remains is the memory's own cost.
pub struct NothingSegmenter;

impl memory::Segmenter for NothingSegmenter {
    fn segment(
        &self,
        _: &str,
        _: &memory::RgbImage,
    ) -> std::result::Result<Vec<memory::ScoredMask>, memory::ModelError> {
        Ok(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_reps_counts() {
        let mut calls = 0;
        let (t, v) = time_reps(3, || {
            calls += 1;
            Ok(calls)
        })
        .unwrap();
        assert_eq!(t.len(), 3);
        assert!(v >= 4);
        assert!(t.iter().all(|x| *x >= 0.0));
    }

    #[test]
    fn small_cases_run() {
        let dir = tempfile::tempdir().unwrap();
        for (case, size) in [
            ("gmm", 500),
            ("gmm_linfa", 500),
            ("louvain", 400),
            ("dijkstra", 400),
            ("vmf_fit", 16),
            ("plane", 2000),
            ("obb_pca", 500),
            ("obb_min", 500),
            ("region_query", 400),
            ("region_query_prepared", 400),
            ("object_query", 50),
            ("segmented_keyframe", 2),
        ] {
            let m = run_case(case, size, 2, dir.path()).unwrap();
            assert_eq!(m.times_s.len(), 2, "{case}");
        }
        assert!(run_case("nope", 1, 1, dir.path()).is_err());
    }
}
