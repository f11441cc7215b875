//! Rendering throughput of the ray caster at the default 518x294 resolution.
#![allow(clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};

fn bench_render(c: &mut Criterion) {
    let world = World::generate(&WorldParams::default()).expect("default world");
    let traj = world
        .trajectory(&TrajectoryParams::default())
        .expect("default trajectory");
    let k = Intrinsics::default();
    // Cycle through 64 poses spread over the whole trajectory (every room, outdoors).
    let poses: Vec<_> = (0..64)
        .map(|i| traj[i * traj.len() / 64].world_from_camera)
        .collect();
    let mut i = 0usize;
    let mut g = c.benchmark_group("render");
    g.throughput(criterion::Throughput::Elements(1));
    g.bench_function("frame_518x294", |b| {
        b.iter(|| {
            let f = render(&world, &k, &poses[i % poses.len()]);
            i += 1;
            f
        })
    });
    g.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
