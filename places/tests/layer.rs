//! Behaviour of the layer through its public API: filters, merge, deformation, planning, save/load.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use common::*;
use nalgebra::{Matrix4, Point3, Vector3};
use places::{Params, PlaceId, PlacesError, PlacesLayer, Route, SubmapId};

fn single(scene: &Scene, h: Matrix4<f64>) -> PlacesLayer {
    let s = cut(scene, 0, (-100.0, 100.0), (-100.0, 100.0), h);
    build(&Params::default(), &[s])
}

#[test]
fn quadrant_and_overhang_filters() {
    let mut s = Scene::default();
    s.floor((0.0, 6.0), (0.0, 4.0), 0.0, 0.05);
    s.slab((2.0, 3.0), (1.0, 2.0), 0.75, 0.05); // table: blocks
    s.slab((4.0, 5.0), (1.0, 2.0), 1.9, 0.05); // shelf above d_max: does not block
    s.slab((0.5, 1.0), (3.0, 3.5), 0.02, 0.05); // a rug-thin object below overhang_min: does not block
    let layer = single(&s, Matrix4::identity());
    let n = 0.5;
    let tiles: Vec<_> = layer.places().map(|p| p.centre).collect();
    // every kept tile lies in the floor, away from the table's footprint
    for c in &tiles {
        assert!(c.x > 0.0 && c.x < 6.0 && c.y > 0.0 && c.y < 4.0);
        let under_table =
            (c.x - 2.5).abs() < 0.5 + n / 2.0 - 1e-6 && (c.y - 1.5).abs() < 0.5 + n / 2.0 - 1e-6;
        assert!(!under_table, "tile under the table at {c}");
    }
    assert!(
        tiles
            .iter()
            .any(|c| (c.x - 4.5).abs() < 0.5 && (c.y - 1.5).abs() < 0.5),
        "shelf blocked"
    );
    assert!(
        tiles
            .iter()
            .any(|c| (c.x - 0.75).abs() < 0.3 && (c.y - 3.25).abs() < 0.3),
        "rug blocked"
    );
    // area: 24 m^2 = 96 grid tiles; gap tiles (placed off the grid, flush against the floor's edges
    // and the table) add at most a strip's worth each, so the count stays well below twice that,
    // and the union of the tiles covers nearly all of the floor outside the table's footprint.
    assert!(
        tiles.len() > 60 && tiles.len() <= 2 * 96,
        "{} tiles",
        tiles.len()
    );
    let (mut free, mut covered) = (0, 0);
    for i in 0..120 {
        for j in 0..80 {
            let (x, y) = (i as f64 * 0.05 + 0.025, j as f64 * 0.05 + 0.025);
            if (2.0..3.0).contains(&x) && (1.0..2.0).contains(&y) {
                continue;
            }
            free += 1;
            covered += usize::from(
                tiles
                    .iter()
                    .any(|c| (c.x - x).abs() <= n / 2.0 && (c.y - y).abs() <= n / 2.0),
            );
        }
    }
    let coverage = covered as f64 / free as f64;
    assert!(coverage > 0.95, "coverage {coverage}");
    // heights: on the floor
    assert!(tiles.iter().all(|c| c.z.abs() < 1e-9));
    // keyframe counts: a tile of 0.5 m at 0.05 m spacing has 100 points
    // (a tile well inside the floor, away from its edges and the table)
    let p = layer
        .places()
        .find(|p| (0.5..1.5).contains(&p.centre.x) && (0.5..1.5).contains(&p.centre.y))
        .unwrap();
    assert_eq!(p.keyframes.iter().map(|k| k.points).sum::<u32>(), 100);
}

#[test]
fn partially_observed_tile_is_dropped() {
    // Floor only in x < 1.1. Every n/4 block of a tile must hold ground points
    // (`Params::observed_blocks` = 4), so no tile reaches n/4 or more beyond the observed floor
    // (placement is not tied to a fixed grid: a tile may end anywhere on the n/16 lattice).
    let mut s = Scene::default();
    s.floor((0.0, 1.1), (0.0, 2.0), 0.0, 0.01);
    let layer = single(&s, Matrix4::identity());
    for p in layer.places() {
        assert!(
            p.centre.x + 0.25 < 1.1 + 0.125,
            "partial tile kept at {}",
            p.centre
        );
    }
    assert!(!layer.is_empty());
}

#[test]
fn multi_level_tiles_keep_their_height() {
    // Two storeys stacked in one submap (3 m apart) plus a raised platform 0.2 m (a step).
    let mut s = Scene::default();
    s.floor((0.0, 4.0), (0.0, 4.0), 0.0, 0.05);
    s.floor((0.0, 4.0), (0.0, 2.0), 3.0, 0.05);
    s.floor((4.0, 6.0), (0.0, 4.0), 0.2, 0.05);
    let layer = single(&s, Matrix4::identity());
    let hs: Vec<f64> = layer.places().map(|p| p.centre.z).collect();
    assert!(hs.iter().any(|h| (h - 3.0).abs() < 1e-6));
    assert!(hs.iter().any(|h| (h - 0.2).abs() < 1e-6));
    // the lower storey under the upper one is not blocked (3 m > d_max)
    assert!(
        layer
            .places()
            .any(|p| p.centre.z.abs() < 1e-6 && p.centre.y < 2.0)
    );
    // the upper storey is not connected to the lower one; the step is
    let up = layer
        .places()
        .find(|p| (p.centre.z - 3.0).abs() < 1e-6)
        .unwrap()
        .id;
    let low = layer.nearest_place(&Point3::new(1.0, 3.0, 0.0)).unwrap();
    let step = layer.nearest_place(&Point3::new(5.0, 2.0, 0.2)).unwrap();
    assert_eq!(layer.shortest_path(up, low).unwrap(), Route::Unreachable);
    assert!(matches!(
        layer.shortest_path(low, step).unwrap(),
        Route::Found(_)
    ));
}

#[test]
fn sl4_and_se3_give_the_same_world_places() {
    // The same world scene, once given in world coordinates (identity), once in a scaled and
    // slightly projective submap frame: world places agree.
    let mut s = Scene::default();
    s.floor((0.0, 5.0), (0.0, 3.0), 0.0, 0.05);
    s.slab((2.0, 3.0), (1.0, 2.0), 0.75, 0.05);
    let a = single(&s, se3(0.4, 0.0, Vector3::new(1.0, 2.0, 0.0)));
    // SL(4): scale 2 (submap units are half metres), a tiny projective row, det normalized to 1
    let mut h = se3(0.4, 0.0, Vector3::new(1.0, 2.0, 0.0)) * Matrix4::new_scaling(2.0);
    h[(3, 3)] = 1.0;
    h[(3, 0)] = 1e-9;
    let h = h / h.determinant().powf(0.25);
    assert!((h.determinant() - 1.0).abs() < 1e-12);
    let b = single(&s, h);
    assert_eq!(a.len(), b.len());
    for p in a.places() {
        let q = b.place(p.id).unwrap();
        assert!(
            (p.centre - q.centre).norm() < 1e-6,
            "{} vs {}",
            p.centre,
            q.centre
        );
    }
}

#[test]
fn no_edges_through_a_thin_wall_between_two_submaps() {
    // Room A x < 2, room B x > 2.1, 0.1 m wall; the two submaps' grids are offset so that tiles face
    // each other across the wall closer than 1.5 n.
    let mut s = Scene::default();
    s.floor((0.0, 2.0), (0.0, 3.0), 0.0, 0.025);
    s.floor((2.1, 4.1), (0.0, 3.0), 0.0, 0.025);
    s.wall((2.0, 0.0), (2.0, 3.0), 2.5, 0.05);
    s.wall((2.1, 0.0), (2.1, 3.0), 2.5, 0.05);
    let a = cut(&s, 0, (-1.0, 2.05), (-1.0, 5.0), Matrix4::identity());
    let b = cut(&s, 1, (2.05, 5.0), (-1.0, 5.0), Matrix4::identity());
    let layer = build(&Params::default(), &[a, b]);
    let left = layer.places().filter(|p| p.centre.x < 2.0).count();
    let right = layer.places().filter(|p| p.centre.x > 2.1).count();
    assert!(left > 10 && right > 10);
    let min_gap = layer
        .places()
        .filter(|p| p.centre.x < 2.0)
        .flat_map(|p| {
            layer
                .places()
                .filter(|q| q.centre.x > 2.1)
                .map(move |q| (p.centre - q.centre).norm())
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        min_gap < 0.75,
        "test setup: tiles across the wall should be within 1.5 n ({min_gap})"
    );
    for (x, y, _) in edge_list(&layer) {
        let (cx, cy) = (
            layer.place(x).unwrap().centre.x,
            layer.place(y).unwrap().centre.x,
        );
        assert!((cx < 2.05) == (cy < 2.05), "edge across the wall");
    }
}

#[test]
fn merge_prunes_strong_overlaps_only() {
    let mut s = Scene::default();
    s.floor((0.0, 6.0), (0.0, 6.0), 0.0, 0.05);
    let a = cut(&s, 0, (0.0, 6.0), (0.0, 6.0), Matrix4::identity());
    // the same floor again from a submap rotated by 45 degrees: most of its tiles overlap strongly
    let b = cut(
        &s,
        1,
        (0.0, 6.0),
        (0.0, 6.0),
        se3(
            std::f64::consts::FRAC_PI_4,
            0.0,
            Vector3::new(3.0, 3.0, 0.0),
        ),
    );
    let la = build(&Params::default(), std::slice::from_ref(&a));
    let lab = build(&Params::default(), &[a, b]);
    let added = lab.len() - la.len();
    assert!(added < la.len() / 2, "{added} added to {}", la.len());
    // every kept tile of submap 1 overlaps every earlier kept tile by at most overlap_max
    let n = 0.5;
    for p in lab.places().filter(|p| p.submap == SubmapId(1)) {
        for q in lab.places().filter(|q| q.submap == SubmapId(0)) {
            let d = p.centre - q.centre;
            let ov = (1.0 - d.x.abs() / n).max(0.0) * (1.0 - d.y.abs() / n).max(0.0);
            assert!(ov <= 0.5 + 1e-9, "overlap {ov}");
        }
    }
}

#[test]
fn loop_closure_deformation_equals_rebuild() {
    let scene = office();
    let submaps = office_submaps(&scene);
    let params = Params::default();
    let mut layer = build(&params, &submaps);
    let total_tiles = layer.candidate_tiles().count();
    // a loop closure shifts submap 7 by 0.23 m and 2 degrees (and one other by a tiny amount)
    let delta = se3(0.035, 0.0, Vector3::new(0.23, -0.11, 0.0));
    let new7 = delta * submaps[7].world_from_submap;
    let new3 = se3(0.001, 0.0, Vector3::new(0.004, 0.0, 0.0)) * submaps[3].world_from_submap;
    let summary = layer
        .update_transforms([(SubmapId(7), new7), (SubmapId(3), new3)])
        .unwrap();
    assert!(
        summary.status_checked < total_tiles,
        "{} of {total_tiles}",
        summary.status_checked
    );
    let mut fresh_maps = submaps.clone();
    fresh_maps[7] = submaps[7].with_transform(new7);
    fresh_maps[3] = submaps[3].with_transform(new3);
    let fresh = build(&params, &fresh_maps);
    assert_same_graph(&layer, &fresh, 1e-9);
    // and back again
    layer
        .update_transforms([
            (SubmapId(7), submaps[7].world_from_submap),
            (SubmapId(3), submaps[3].world_from_submap),
        ])
        .unwrap();
    assert_same_graph(&layer, &build(&params, &submaps), 1e-9);
}

#[test]
fn large_deformation_equals_rebuild() {
    // Move every submap a lot (pruning cascades) and compare with a rebuild.
    let scene = office();
    let submaps = office_submaps(&scene);
    let params = Params::default();
    let mut layer = build(&params, &submaps);
    let updates: Vec<_> = submaps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            (
                s.id,
                se3(0.05 * i as f64, 0.0, Vector3::new(0.1 * i as f64, 0.2, 0.0))
                    * s.world_from_submap,
            )
        })
        .collect();
    layer.update_transforms(updates.clone()).unwrap();
    let moved: Vec<_> = submaps
        .iter()
        .zip(&updates)
        .map(|(s, (_, h))| s.with_transform(*h))
        .collect();
    assert_same_graph(&layer, &build(&params, &moved), 1e-9);
}

#[test]
fn errors_leave_the_layer_unchanged() {
    let scene = office();
    let submaps = office_submaps(&scene);
    let mut layer = build(&Params::default(), &submaps[..3]);
    let before = layer.to_json().unwrap();
    assert!(matches!(
        layer.integrate_submap(SubmapId(0), &submaps[0].obs()),
        Err(PlacesError::DuplicateSubmap(_))
    ));
    let mut bad = submaps[4].clone();
    bad.world_from_submap = Matrix4::zeros();
    assert!(matches!(
        layer.integrate_submap(bad.id, &bad.obs()),
        Err(PlacesError::InvalidTransform { .. })
    ));
    bad.world_from_submap[(0, 0)] = f64::NAN;
    assert!(matches!(
        layer.integrate_submap(bad.id, &bad.obs()),
        Err(PlacesError::InvalidTransform { .. })
    ));
    let mut few = submaps[4].clone();
    few.ground.truncate(10);
    assert!(matches!(
        layer.integrate_submap(few.id, &few.obs()),
        Err(PlacesError::TooFewPoints { .. })
    ));
    let mut nan = submaps[4].clone();
    nan.other[5].y = f64::INFINITY;
    assert!(matches!(
        layer.integrate_submap(nan.id, &nan.obs()),
        Err(PlacesError::NonFinitePoint { .. })
    ));
    assert!(matches!(
        layer.update_transforms([
            (SubmapId(1), Matrix4::identity()),
            (SubmapId(99), Matrix4::identity())
        ]),
        Err(PlacesError::UnknownSubmap(SubmapId(99)))
    ));
    assert!(matches!(
        layer.update_transforms([(SubmapId(1), -Matrix4::identity())]),
        Err(PlacesError::InvalidTransform { .. })
    ));
    assert_eq!(before, layer.to_json().unwrap());
}

#[test]
fn planning_results_not_panics() {
    let scene = office();
    let layer = build(&Params::default(), &office_submaps(&scene));
    // across the doorway
    let r = layer
        .shortest_path_between_points(&Point3::new(2.0, 6.0, 0.0), &Point3::new(18.0, 1.0, 0.0));
    let path = r.path().expect("rooms connected through the door").clone();
    // every path segment passes the interior wall only through the doorway
    for w in path.points.windows(2) {
        let (a, b) = (w[0], w[1]);
        if (a.x - 10.0) * (b.x - 10.0) < 0.0 {
            let t = (10.0 - a.x) / (b.x - a.x);
            let y = a.y + t * (b.y - a.y);
            assert!((3.5..=4.5).contains(&y), "crosses the wall at y = {y}");
        }
    }
    // length vs the straight line through the door: within 10 % of the geodesic (2,6)->(10,4)->(18,1)
    let geo = (Point3::new(2.0, 6.0, 0.0) - Point3::new(10.0, 4.0, 0.0)).norm()
        + (Point3::new(10.0, 4.0, 0.0) - Point3::new(18.0, 1.0, 0.0)).norm();
    assert!(
        path.length < 1.1 * geo && path.length > 0.9 * geo,
        "{} vs {geo}",
        path.length
    );
    // sum of edges
    let g = layer.graph();
    let sum: f64 = path
        .nodes
        .windows(2)
        .map(|w| g[g.find_edge(w[0], w[1]).unwrap()])
        .sum();
    assert!((sum - path.length).abs() < 1e-9);
    // unknown place is an error, an empty layer is Unreachable
    let ghost = PlaceId {
        submap: SubmapId(77),
        tile: 0,
    };
    assert!(matches!(
        layer.shortest_path(ghost, path.places[0]),
        Err(PlacesError::UnknownPlace(_))
    ));
    let empty = PlacesLayer::new(Params::default()).unwrap();
    assert_eq!(
        empty.shortest_path_between_points(&Point3::origin(), &Point3::origin()),
        Route::Unreachable
    );
    // same start and goal: a one-place path of length 0
    let p = path.places[0];
    let same = layer.shortest_path(p, p).unwrap();
    assert_eq!(same.path().unwrap().places, vec![p]);
    assert_eq!(same.path().unwrap().length, 0.0);
}

#[test]
fn save_load_round_trip() {
    let scene = office();
    let submaps = office_submaps(&scene);
    let mut layer = build(&Params::default(), &submaps);
    // some pruned-then-deformed state so node indices have holes
    layer
        .update_transforms([(
            SubmapId(2),
            se3(0.2, 0.0, Vector3::new(0.3, 0.0, 0.0)) * submaps[2].world_from_submap,
        )])
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("places.json");
    layer.save(&path).unwrap();
    let mut loaded = PlacesLayer::load(&path).unwrap();
    assert_same_graph(&layer, &loaded, 0.0);
    for p in layer.places() {
        assert_eq!(
            layer.node(p.id),
            loaded.node(p.id),
            "node index of {:?}",
            p.id
        );
    }
    assert_eq!(layer.to_json().unwrap(), loaded.to_json().unwrap());
    // the reopened layer keeps working like the original
    let h = se3(-0.1, 0.0, Vector3::new(-0.2, 0.1, 0.0)) * submaps[5].world_from_submap;
    layer.update_transforms([(SubmapId(5), h)]).unwrap();
    loaded.update_transforms([(SubmapId(5), h)]).unwrap();
    assert_same_graph(&layer, &loaded, 1e-12);
    // no temporary file is left behind; truncated files are typed errors
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    assert!(matches!(
        PlacesLayer::load(&path),
        Err(PlacesError::Serde(_))
    ));
    assert!(matches!(
        PlacesLayer::load(&dir.path().join("missing.json")),
        Err(PlacesError::Io { .. })
    ));
}

/// Regression (found by the Dijkstra bench): ground-only submaps whose origin lies on the floor got
/// random normal orientations, and tiles with opposite normals never shared an edge, splitting the
/// graph into interleaved components.
#[test]
fn gh_bench_opposite_normals_split_graph() {
    let mut s = Scene::default();
    s.floor((0.0, 21.0), (0.0, 11.0), 0.0, 0.1);
    let mut subs = Vec::new();
    for (i, x0) in [0.0, 10.0, 20.0].into_iter().enumerate() {
        subs.push(cut(
            &s,
            i as u64,
            (x0 - 0.5, x0 + 10.5),
            (-0.5, 11.5),
            Matrix4::identity(),
        ));
    }
    let layer = build(&Params::default(), &subs);
    assert!(
        layer.places().all(|p| p.normal.z > 0.99),
        "normals point up"
    );
    assert_eq!(
        petgraph::algo::connected_components(&layer.compact_graph()),
        1
    );
}

/// Place centres inside the table footprint `[2, 3] x [1, 2]`, shrunk by `margin`.
fn under_table(layer: &PlacesLayer, margin: f64) -> Vec<Point3<f64>> {
    layer
        .places()
        .map(|p| p.centre)
        .filter(|c| (c.x - 2.5).abs() < 0.5 - margin && (c.y - 1.5).abs() < 0.5 - margin)
        .collect()
}

#[test]
fn floor_under_a_table_seen_from_another_submap_is_dropped() {
    // Submap 0 sees the whole floor and not the table top above [2, 3] x [1, 2] (too close, or at
    // too grazing an angle); submap 1 sees the top and the floor around it (not under it).
    let mut floor = Scene::default();
    floor.floor((0.0, 6.0), (0.0, 4.0), 0.0, 0.05);
    let mut table = floor.clone();
    table
        .ground
        .retain(|(p, _)| !((2.0..3.0).contains(&p.x) && (1.0..2.0).contains(&p.y)));
    table.slab((2.0, 3.0), (1.0, 2.0), 0.75, 0.05);
    let h0 = se3(0.0, 0.0, Vector3::zeros());
    let h1 = se3(0.4, 0.02, Vector3::new(0.3, -0.2, 0.0));
    let a = cut(&floor, 0, (-100.0, 100.0), (-100.0, 100.0), h0);
    let b = cut(&table, 1, (1.0, 4.0), (0.0, 3.0), h1);
    // Negative control: submap 0 alone, or without the cross-submap test, keeps tiles under the top.
    let off = Params {
        cross_submap_blocking: false,
        ..Params::default()
    };
    assert!(!under_table(&build(&Params::default(), std::slice::from_ref(&a)), 0.05).is_empty());
    assert!(!under_table(&build(&off, &[a.clone(), b.clone()]), 0.05).is_empty());
    // With it, in either integration order, no place centre lies over the top's footprint (cells
    // are 3.1 cm; 5 cm keeps the test off the footprint's edge), and the rest of the floor is kept.
    for order in [[a.clone(), b.clone()], [b.clone(), a.clone()]] {
        let layer = build(&Params::default(), &order);
        let under = under_table(&layer, 0.05);
        assert!(under.is_empty(), "places under the table: {under:?}");
        assert!(
            layer
                .places()
                .any(|p| (p.centre.x - 0.75).abs() < 0.5 && (p.centre.y - 3.0).abs() < 0.5),
            "floor away from the table lost"
        );
    }
    // Moving submap 1 (and its table evidence) away brings the tiles back, moving it back drops
    // them again; both equal a build from scratch.
    let mut layer = build(&Params::default(), &[a.clone(), b.clone()]);
    let away = se3(0.0, 0.0, Vector3::new(0.0, 20.0, 0.0)) * h1;
    layer.update_transforms([(SubmapId(1), away)]).unwrap();
    let fresh = build(&Params::default(), &[a.clone(), b.with_transform(away)]);
    assert_same_graph(&layer, &fresh, 1e-9);
    assert!(!under_table(&layer, 0.05).is_empty());
    layer.update_transforms([(SubmapId(1), h1)]).unwrap();
    assert_same_graph(&layer, &build(&Params::default(), &[a, b]), 1e-9);
    assert!(under_table(&layer, 0.05).is_empty());
}

#[test]
fn cross_submap_test_probes_around_the_tile_centre() {
    // Submap 0 sees the whole floor, under the table [2, 3] x [1, 2] too, and none of its top.
    // Submap 1 sees the floor around the table (not under it) and only a strip of the top, from
    // y = 1 to its last row of points at y = e (a grazing view records a few lines of a top). A
    // tile of submap 0 whose centre lies within `cross_submap_radius` (0.1 m, less the probes'
    // spacing and a cell) of the strip is dropped; probing the centre alone keeps those beyond
    // the strip's last cell. Cells are 3.1 cm.
    let mut floor = Scene::default();
    floor.floor((0.0, 6.0), (0.0, 4.0), 0.0, 0.05);
    let a = cut(
        &floor,
        0,
        (-100.0, 100.0),
        (-100.0, 100.0),
        Matrix4::identity(),
    );
    let centre_only = Params {
        cross_submap_radius: 0.0,
        ..Params::default()
    };
    let in_band = |layer: &PlacesLayer, lo: f64, hi: f64| -> Vec<Point3<f64>> {
        layer
            .places()
            .filter(|p| {
                p.id.submap == SubmapId(0)
                    && (2.05..2.95).contains(&p.centre.x)
                    && (lo..hi).contains(&p.centre.y)
            })
            .map(|p| p.centre)
            .collect()
    };
    let mut caught_only_by_radius = 0;
    for k in 0..50 {
        let y1 = 1.15 + 0.01 * f64::from(k);
        let mut top = floor.clone();
        top.ground
            .retain(|(p, _)| !((2.0..3.0).contains(&p.x) && (1.0..2.0).contains(&p.y)));
        top.slab((2.0, 3.0), (1.0, y1), 0.75, 0.01);
        let e = top.other.iter().map(|p| p.y).fold(f64::MIN, f64::max);
        let b = cut(&top, 1, (1.0, 4.0), (0.0, 3.0), Matrix4::identity());
        let layer = build(&Params::default(), &[a.clone(), b.clone()]);
        // eight probes on the circle reach r cos(22.5 deg) = 0.092 m in every direction, less
        // up to a raster cell (3.1 cm) where the strip's last cell ends
        let near = in_band(&layer, 1.0, e + 0.055);
        assert!(
            near.is_empty(),
            "e = {e}: places within 0.1 m of the strip: {near:?}"
        );
        assert!(
            layer
                .places()
                .any(|p| (p.centre.x - 0.75).abs() < 0.5 && (p.centre.y - 3.0).abs() < 0.5),
            "floor away from the table lost"
        );
        let plain = build(&centre_only, &[a.clone(), b]);
        let over = in_band(&plain, 1.0, e);
        assert!(over.is_empty(), "e = {e}: places over the strip: {over:?}");
        if !in_band(&plain, e + 0.035, e + 0.055).is_empty() {
            caught_only_by_radius += 1;
        }
    }
    // negative control: for some strips the centre-only test kept a place the probes drop
    assert!(caught_only_by_radius > 0);
}

#[test]
fn line_of_sight_crosses_low_furniture_and_not_walls() {
    // A 6 x 4 m floor split by a 2.5 m wall at x = 2 and, right of it, by a 0.6 m high bar
    // (a bed across the room) over [3.5, 4.5] x [0, 4]; two submaps (the second moved and tilted,
    // so the test runs through each submap's own frame).
    let mut scene = Scene::default();
    scene.floor((0.0, 6.0), (0.0, 4.0), 0.0, 0.05);
    scene
        .ground
        .retain(|(p, _)| !((1.97..2.03).contains(&p.x) || (3.5..4.5).contains(&p.x)));
    // (walls sampled every 2 cm, denser than the 3.1 cm cells: no holes)
    scene.wall((2.0, 0.0), (2.0, 4.0), 2.5, 0.02);
    scene.slab((3.5, 4.5), (0.0, 4.0), 0.6, 0.05);
    scene.wall((3.5, 0.0), (3.5, 4.0), 0.6, 0.02);
    scene.wall((4.5, 0.0), (4.5, 4.0), 0.6, 0.02);
    let h1 = se3(0.3, 0.02, Vector3::new(0.4, -0.3, 0.0));
    let subs = [
        cut(
            &scene,
            0,
            (-100.0, 100.0),
            (-100.0, 2.0),
            se3(0.0, 0.0, Vector3::zeros()),
        ),
        cut(&scene, 1, (-100.0, 100.0), (2.0, 100.0), h1),
    ];
    let layer = build(&Params::default(), &subs);
    // the bar splits the floor right of the wall: no edge joins its two sides
    let g = layer.graph();
    assert!(g.edge_indices().all(|e| {
        let (a, b) = g.edge_endpoints(e).unwrap();
        let (xa, xb) = (g[a].centre.x, g[b].centre.x);
        !(xa.min(xb) < 3.5 && xa.max(xb) > 4.5)
    }));
    // and three graph components: left of the wall, between wall and bar, right of the bar
    let comp = layer.components();
    let side = |x: f64| match x {
        x if x < 2.0 => 0,
        x if x < 3.5 => 1,
        _ => 2,
    };
    let mut of_side = [None; 3];
    for n in g.node_indices() {
        let (s, c) = (side(g[n].centre.x), comp[n.index()]);
        assert_eq!(*of_side[s].get_or_insert(c), c, "one component per side");
    }
    assert!(of_side.iter().all(Option::is_some));
    assert!(
        of_side[0] != of_side[1] && of_side[1] != of_side[2] && of_side[0] != of_side[2],
        "{of_side:?} {:?}",
        g.edge_indices()
            .map(|e| {
                let (a, b) = g.edge_endpoints(e).unwrap();
                (g[a].centre.x, g[b].centre.x, g[a].centre.y, g[b].centre.y)
            })
            .filter(|(a, b, _, _)| side(*a) != side(*b))
            .collect::<Vec<_>>()
    );
    assert_eq!(comp.len(), petgraph::visit::NodeIndexable::node_bound(g));
    let p = |x: f64, y: f64| Point3::new(x, y, 0.0);
    for y in [0.5, 1.5, 2.5, 3.5] {
        // across the wall: no; across the bar (in each submap's part of the floor): yes
        assert!(
            !layer.line_of_sight(&p(1.0, y), &p(3.0, y)),
            "wall at y {y}"
        );
        assert!(layer.line_of_sight(&p(3.0, y), &p(5.5, y)), "bar at y {y}");
        assert!(layer.line_of_sight(&p(0.3, y), &p(1.7, y + 0.3)));
    }
    // diagonal, from one submap's floor to the other's: the wall still blocks
    assert!(!layer.line_of_sight(&p(0.5, 0.5), &p(5.5, 3.5)));
    assert!(layer.line_of_sight(&p(2.5, 0.5), &p(5.5, 3.5)));
    assert!(!layer.line_of_sight(&p(f64::NAN, 0.5), &p(5.5, 3.5)));
    // negative control: with walls from 0.5 m the bar blocks the view too
    let low = Params {
        wall_min_height: 0.5,
        ..Params::default()
    };
    let layer = build(&low, &subs);
    assert!(!layer.line_of_sight(&p(3.0, 1.5), &p(5.5, 1.5)));
    // and the range is checked
    for bad in [0.01, 1.5, f64::NAN] {
        let e = PlacesLayer::new(Params {
            wall_min_height: bad,
            ..Params::default()
        });
        assert!(
            matches!(
                e,
                Err(PlacesError::InvalidParams {
                    name: "wall_min_height",
                    ..
                })
            ),
            "{bad}"
        );
    }
}
