//! Criterion benches of each crate's hot paths, on the shared inputs of `bench::inputs` (the same
//! inputs the report gives the peers).
//!
//! `cargo bench -p bench --bench hot_paths -- --warm-up-time 1 --measurement-time 3`
//! (a filter such as `regions/` runs one group).
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

use bench::inputs;
use bench::measure::{FixedText, NothingSegmenter, fit_batch_places};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;

fn sl4_graph(c: &mut Criterion) {
    let dir = std::env::temp_dir().join("bench-hot-paths");
    std::fs::create_dir_all(&dir).unwrap();
    let path = inputs::sl4_ring(&dir, 500).expect("run ./setup.sh (gtsam makes the ring)");
    let problem =
        sl4_graph::problem::Problem::from_file(sl4_graph::io::read_graph(&path).unwrap()).unwrap();
    let mut g = c.benchmark_group("sl4_graph");
    g.sample_size(10);
    g.bench_function("lm_sl4_ring500", |b| {
        b.iter(|| {
            sl4_graph::Optimizer::default()
                .optimize(&problem.graph, problem.values.clone())
                .unwrap()
        })
    });
    g.finish();
}

fn vmf(c: &mut Criterion) {
    let data = inputs::vmf_samples(64, 1000, 40.0, 3).unwrap();
    let places = fit_batch_places(2000);
    let mut g = c.benchmark_group("vmf");
    g.bench_function("fit_1000x64", |b| {
        b.iter(|| vmf::Vmf::fit(64, black_box(&data)).unwrap())
    });
    g.bench_function("fit_batch_2000x1024", |b| {
        b.iter(|| vmf::fit_batch(black_box(&places)))
    });
    g.finish();
}

fn regions(c: &mut Criterion) {
    let data = inputs::bimodal(6000, 4000, 1);
    let (graph, _) = inputs::places_like_graph(100, 20, false, 1);
    let p = inputs::region_problem(10_000, 512);
    let params = regions::Params::default();
    let mut g = c.benchmark_group("regions");
    g.bench_function("gmm_split_10000", |b| {
        b.iter(|| regions::gmm_split(black_box(&data)).unwrap())
    });
    g.bench_function("louvain_10000", |b| {
        b.iter(|| regions::louvain(black_box(&graph), |e| *e.weight(), 1.0, 0).unwrap())
    });
    g.bench_function("query_10000_d512", |b| {
        b.iter(|| regions::query(&p.graph, black_box(&p.stats), &p.query, &params).unwrap())
    });
    g.finish();
}

fn places(c: &mut Criterion) {
    let pts = inputs::plane_cloud(100_000, 5);
    let (graph, _) = inputs::places_like_graph(140, 20, true, 4);
    let (a, z) = (
        petgraph::graph::NodeIndex::new(0),
        petgraph::graph::NodeIndex::new(140 * 140 - 1),
    );
    let sub = inputs::submap_input(4, 1).unwrap();
    let obs = places::SubmapObservation {
        ground: &sub.ground,
        other: &sub.other,
        world_from_submap: sub.world_from_submap,
        up_hint: None,
    };
    let mut g = c.benchmark_group("places");
    g.bench_function("fit_plane_100k", |b| {
        b.iter(|| places::fit_plane(black_box(&pts), &places::PlaneFitParams::default()).unwrap())
    });
    g.bench_function("dijkstra_19600", |b| {
        b.iter(|| places::dijkstra_path(&graph, a, z, |e| *e.weight()).unwrap())
    });
    g.sample_size(10);
    g.bench_function("integrate_submap_4x518x294", |b| {
        b.iter_batched(
            || places::PlacesLayer::new(places::Params::default()).unwrap(),
            |mut layer| {
                layer.integrate_submap(places::SubmapId(1), &obs).unwrap();
                layer
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn memory(c: &mut Criterion) {
    let pts = inputs::object_cloud(20_000, 6);
    let dir = tempfile::tempdir_in(inputs::store_parent(&std::env::temp_dir())).unwrap();
    let (mut mem, q) = inputs::keyframe_store(dir.path(), 10_000, 1024).unwrap();
    let text = FixedText(q);
    let up = Vector3::z();
    let mut g = c.benchmark_group("memory");
    g.bench_function("box_pca_20k", |b| {
        b.iter(|| memory::OrientedBox::fit(black_box(&pts), memory::BoxFit::Pca, &up))
    });
    g.bench_function("box_min_volume_20k", |b| {
        b.iter(|| memory::OrientedBox::fit(black_box(&pts), memory::BoxFit::MinVolume, &up))
    });
    g.bench_function("query_miss_10k_x_1024", |b| {
        b.iter(|| {
            mem.invalidate("get the mug");
            mem.query("get the mug", &text, &NothingSegmenter).unwrap()
        })
    });
    g.finish();
}

fn gfm(c: &mut Criterion) {
    let inp = inputs::lk_input().unwrap();
    let to_img = |v: &[u8]| {
        gfm::GrayImage::new(
            inp.width,
            inp.height,
            v.iter().map(|&x| f32::from(x)).collect(),
        )
        .unwrap()
    };
    let (a, b) = (to_img(&inp.a), to_img(&inp.b));
    let lk = gfm::keyframe::LkParams::default();
    let pa = gfm::keyframe::Pyramid::new(&a, lk.max_level);
    let pb = gfm::keyframe::Pyramid::new(&b, lk.max_level);
    let mut g = c.benchmark_group("gfm");
    g.bench_function("lk_track_1000_518x294", |bch| {
        bch.iter(|| gfm::keyframe::track(&pa, &pb, black_box(&inp.points), None, &lk).unwrap())
    });
    g.bench_function("pyramid_518x294", |bch| {
        bch.iter(|| gfm::keyframe::Pyramid::new(black_box(&b), lk.max_level))
    });
    g.finish();
}

fn ground_head(c: &mut Criterion) {
    use candle_core::{Device, Tensor};
    let config = ground_head::HeadConfig::default();
    let head = ground_head::GroundHead::new(config.clone(), 0).unwrap();
    let tokens = Tensor::randn(
        0f32,
        1.0,
        (17, config.tokens_per_frame(), config.in_channels),
        &Device::Cpu,
    )
    .unwrap();
    let mut g = c.benchmark_group("ground_head");
    g.sample_size(10);
    g.bench_function("infer_17_frames", |b| {
        b.iter(|| head.predict_logits(&tokens).unwrap())
    });
    g.finish();
}

fn sim(c: &mut Criterion) {
    let world = sim::World::generate(&sim::WorldParams::default()).unwrap();
    let traj = world.trajectory(&sim::TrajectoryParams::default()).unwrap();
    let k = sim::Intrinsics::default();
    let pose = traj[traj.len() / 2].world_from_camera;
    let mut g = c.benchmark_group("sim");
    g.sample_size(20);
    g.bench_function("render_518x294", |b| {
        b.iter(|| sim::render(&world, &k, black_box(&pose)))
    });
    g.finish();
}

criterion_group!(
    benches,
    sl4_graph,
    vmf,
    regions,
    places,
    memory,
    gfm,
    ground_head,
    sim
);
criterion_main!(benches);
