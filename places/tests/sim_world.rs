//! Places built from the sim world's ground-truth depth, ground masks and poses (issue 5 checks):
//! coverage of the traversable floor, tile area on non-traversable ground, room connectivity through
//! doorways, a room-to-room path that stays on traversable ground and its length against the
//! ground-truth shortest floor path.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use nalgebra::{Isometry3, Matrix4, Point2, Point3};
use places::{GroundPoint, KeyframeId, Params, PlacesLayer, Route, SubmapId, SubmapObservation};
use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};

/// Frames kept from the 10 Hz trajectory (one in `STRIDE`), grouped into submaps of 16 keyframes.
const STRIDE: usize = 6;
const KEYFRAMES_PER_SUBMAP: usize = 16;
/// Render at half the default 518 x 294 to keep the test fast.
const SCALE: f64 = 0.5;

struct Built {
    world: World,
    layer: PlacesLayer,
    frames: usize,
}

fn build() -> Built {
    let world = World::generate(&WorldParams::default()).unwrap();
    let poses = world.trajectory(&TrajectoryParams::default()).unwrap();
    let k = Intrinsics::default().scaled(SCALE);
    let keyframes: Vec<(usize, Isometry3<f64>)> = poses
        .iter()
        .enumerate()
        .step_by(STRIDE)
        .map(|(i, p)| (i, p.world_from_camera))
        .collect();
    // PLACES_SIM_N / PLACES_SIM_OV override tile size / overlap for experiments (defaults otherwise).
    let mut params = Params::default();
    if let Ok(v) = std::env::var("PLACES_SIM_N") {
        params.tile_size = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("PLACES_SIM_OV") {
        params.overlap_max = v.parse().unwrap();
    }
    let mut layer = PlacesLayer::new(params).unwrap();
    for (s, chunk) in keyframes.chunks(KEYFRAMES_PER_SUBMAP).enumerate() {
        // the submap frame is the first keyframe's camera (true SE(3) transform)
        let world_from_submap: Isometry3<f64> = chunk[0].1;
        let submap_from_world = world_from_submap.inverse();
        let mut ground = Vec::new();
        let mut other = Vec::new();
        for &(i, world_from_camera) in chunk {
            let frame = render(&world, &k, &world_from_camera);
            let submap_from_camera = submap_from_world * world_from_camera;
            for v in 0..frame.height {
                for u in 0..frame.width {
                    let idx = frame.index(u, v);
                    let d = frame.depth[idx];
                    if !d.is_finite() {
                        continue;
                    }
                    let p = submap_from_camera * k.backproject(u as f64, v as f64, d as f64);
                    if frame.ground[idx] {
                        ground.push(GroundPoint {
                            position: p,
                            keyframe: KeyframeId(i as u64),
                        });
                    } else {
                        other.push(p);
                    }
                }
            }
        }
        let obs = SubmapObservation {
            ground: &ground,
            other: &other,
            world_from_submap: world_from_submap.to_homogeneous(),
            up_hint: None,
        };
        layer.integrate_submap(SubmapId(s as u64), &obs).unwrap();
    }
    Built {
        world,
        layer,
        frames: keyframes.len(),
    }
}

fn in_footprint(c: &places::CandidateTile<'_>, x: f64, y: f64, half: f64) -> bool {
    let q = Point3::new(x, y, c.frame.centre.z) - c.frame.centre;
    q.dot(&c.frame.u).abs() <= half && q.dot(&c.frame.v).abs() <= half
}

#[test]
fn sim_world_places() {
    let t0 = std::time::Instant::now();
    let Built {
        world,
        layer,
        frames,
    } = build();
    let build_s = t0.elapsed().as_secs_f64();
    let n = layer.params().tile_size;
    let half = n / 2.0;
    let kept: Vec<_> = layer.candidate_tiles().filter(|c| c.kept).collect();

    // Coverage of the traversable floor (5 cm grid; cells in rooms, indoor and outdoor area).
    let grid = world.floor_grid(0.05);
    let (mut trav, mut covered, mut trav_in, mut cov_in) = (0usize, 0usize, 0usize, 0usize);
    let mut cell_tiles: std::collections::HashMap<(i64, i64), Vec<usize>> = Default::default();
    for (t, c) in kept.iter().enumerate() {
        let key = (
            (c.frame.centre.x / n).floor() as i64,
            (c.frame.centre.y / n).floor() as i64,
        );
        cell_tiles.entry(key).or_default().push(t);
    }
    let covered_at = |x: f64, y: f64| {
        let (i, j) = ((x / n).floor() as i64, (y / n).floor() as i64);
        (-2..=2).any(|di| {
            (-2..=2).any(|dj| {
                cell_tiles
                    .get(&(i + di, j + dj))
                    .is_some_and(|v| v.iter().any(|&t| in_footprint(&kept[t], x, y, half)))
            })
        })
    };
    for j in 0..grid.height {
        for i in 0..grid.width {
            let id = j * grid.width + i;
            if !grid.traversable[id] || grid.room[id].is_none() {
                continue;
            }
            let c = grid.cell_center(i, j);
            let indoor = grid.room[id]
                .and_then(|r| world.room(r))
                .is_some_and(|r| !r.outdoor);
            let cov = covered_at(c.x, c.y);
            trav += 1;
            covered += usize::from(cov);
            if indoor {
                trav_in += 1;
                cov_in += usize::from(cov);
            }
        }
    }
    let coverage = covered as f64 / trav as f64;
    let coverage_in = cov_in as f64 / trav_in as f64;

    // Tile area on non-traversable ground (10 x 10 samples per tile).
    let (mut bad, mut total) = (0usize, 0usize);
    for c in &kept {
        for a in 0..10 {
            for b in 0..10 {
                let (fa, fb) = ((a as f64 + 0.5) / 10.0 - 0.5, (b as f64 + 0.5) / 10.0 - 0.5);
                let p = c.frame.centre
                    + c.frame.u.into_inner() * (fa * n)
                    + c.frame.v.into_inner() * (fb * n);
                total += 1;
                bad += usize::from(!world.is_traversable(p.x, p.y));
            }
        }
    }
    let bad_frac = bad as f64 / total as f64;

    // Connectivity: every room has places in the largest component.
    let g = layer.compact_graph();
    let mut uf = petgraph::unionfind::UnionFind::new(g.node_count());
    for e in g.raw_edges() {
        uf.union(e.source().index(), e.target().index());
    }
    let labels = uf.into_labeling();
    let mut sizes = std::collections::HashMap::new();
    for l in &labels {
        *sizes.entry(*l).or_insert(0usize) += 1;
    }
    let (&main, &main_size) = sizes.iter().max_by_key(|(_, s)| **s).unwrap();
    let mut rooms_ok = true;
    let mut room_report = Vec::new();
    for room in world.rooms() {
        let (mut in_main, mut all) = (0, 0);
        for (i, w) in g.node_weights().enumerate() {
            if world.room_at(w.centre.x, w.centre.y) == Some(room.id) {
                all += 1;
                in_main += usize::from(labels[i] == main);
            }
        }
        room_report.push(format!("{} {in_main}/{all}", room.name));
        rooms_ok &= in_main > 0;
    }

    // A path between the two rooms farthest apart, snapped to their central places.
    let rooms: Vec<_> = world.indoor_rooms().collect();
    let mut best = (0.0, 0, 0);
    for a in 0..rooms.len() {
        for b in a + 1..rooms.len() {
            let d = (rooms[a].footprint.center() - rooms[b].footprint.center()).norm();
            if d > best.0 {
                best = (d, a, b);
            }
        }
    }
    // start and goal: the places of the largest component nearest the two rooms' centres
    let snap = |room: &sim::world::Room| {
        let c = room.footprint.center();
        g.node_weights()
            .enumerate()
            .filter(|(i, w)| {
                labels[*i] == main && world.room_at(w.centre.x, w.centre.y) == Some(room.id)
            })
            .map(|(_, w)| ((w.centre.xy() - c).norm(), w.id))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, id)| id)
            .expect("room has places in the main component")
    };
    let route = layer
        .shortest_path(snap(rooms[best.1]), snap(rooms[best.2]))
        .unwrap();
    let (mut off, mut samples, mut ratio, mut gt, mut path_places, mut path_len) =
        (0usize, 0usize, f64::NAN, f64::NAN, 0, f64::NAN);
    if let Route::Found(path) = &route {
        for w in path.points.windows(2) {
            let m = ((w[1] - w[0]).norm() / 0.02).ceil() as usize;
            for s in 0..=m {
                let p = w[0] + (w[1] - w[0]) * (s as f64 / m.max(1) as f64);
                samples += 1;
                off += usize::from(!world.is_traversable(p.x, p.y));
            }
        }
        let first = path.points[0];
        let last = *path.points.last().unwrap();
        gt = world
            .shortest_floor_path(
                Point2::new(first.x, first.y),
                Point2::new(last.x, last.y),
                0.05,
            )
            .unwrap_or(f64::NAN);
        ratio = path.length / gt;
        path_places = path.places.len();
        path_len = path.length;
    }
    eprintln!(
        "sim world: {frames} keyframes, {} submaps, {} places, {} edges, built in {build_s:.1} s\n\
         coverage {:.2} % of traversable floor in rooms ({:.2} % indoor); {:.2} % of tile area non-traversable\n\
         largest component {main_size} of {} places; rooms (in main / all): {}\n\
         path {} -> {}: {} places, length {:.2} m vs ground truth {gt:.2} m (ratio {ratio:.3}); {off} of {samples} samples off traversable ground",
        layer.submap_ids().count(),
        layer.len(),
        layer.graph().edge_count(),
        100.0 * coverage,
        100.0 * coverage_in,
        100.0 * bad_frac,
        g.node_count(),
        room_report.join(", "),
        rooms[best.1].name,
        rooms[best.2].name,
        path_places,
        path_len,
    );
    assert!(route.path().is_some(), "no path between the rooms");
    // Issue 5 target: >= 90 % of the traversable floor covered, <= 2 % of tile area off it.
    assert!(coverage >= 0.90, "coverage {coverage}");
    assert!(bad_frac <= 0.02, "non-traversable tile area {bad_frac}");
    assert!(rooms_ok, "a room is not connected: {room_report:?}");
    assert_eq!(off, 0, "path leaves traversable ground");
    assert!((ratio - 1.0).abs() <= 0.10, "path length ratio {ratio}");
    let _ = Matrix4::<f64>::identity();
}
