//! Closed-set partition (paper IV-C) on a synthetic places-like world, scored with the HOV-SG metrics.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

#[path = "../benches/common/mod.rs"]
mod fixtures;

use regions::metrics::{region_precision_recall, tiles_to_points};
use regions::{PartitionParams, closed_set_partition};

const DIM: usize = 64;

#[test]
fn partition_recovers_rooms_with_high_precision_and_recall() {
    let (g, room_of) = fixtures::places_like_graph(30, 10, true, 9);
    let room_category = vec![0, 3, 1, 2, 4, 2, 1, 3, 0];
    let mut stats = fixtures::place_stats(&g, &room_of, &room_category, DIM, 1.0, 4);
    // 5% of the places were never observed (kappa 0): BFS must label them.
    for (i, s) in stats.iter_mut().enumerate() {
        if i % 20 == 7 {
            s.kappa = 0.0;
        }
    }
    let cats: Vec<Vec<f32>> = (0..5)
        .map(|c| fixtures::category_direction(c, DIM))
        .collect();
    let part = closed_set_partition(&g, &stats, &cats, &PartitionParams::default()).unwrap();
    // Every place gets a valid label; accuracy against the GT category.
    let correct = (0..g.node_count())
        .filter(|&i| part.labels[i] == room_category[room_of[i]])
        .count();
    let acc = correct as f64 / g.node_count() as f64;
    let positions: Vec<[f64; 3]> = g.node_weights().copied().collect();
    let to_room = |places: &[usize]| {
        tiles_to_points(
            &places.iter().map(|&i| positions[i]).collect::<Vec<_>>(),
            1.0,
        )
    };
    let pred: Vec<Vec<[f64; 3]>> = part.rooms.iter().map(|r| to_room(&r.places)).collect();
    let gt: Vec<Vec<[f64; 3]>> = (0..9)
        .map(|r| {
            to_room(
                &(0..g.node_count())
                    .filter(|&i| room_of[i] == r)
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    let s = region_precision_recall(&pred, &gt).unwrap();
    eprintln!(
        "synthetic 30x30, 9 rooms: {} communities, {} rooms, label accuracy {acc:.4}, precision {:.4}, recall {:.4}",
        part.community_category.len(),
        part.rooms.len(),
        s.precision,
        s.recall
    );
    assert!(acc > 0.95, "accuracy {acc}");
    assert!(s.precision > 0.85 && s.recall > 0.85, "{s:?}");
}

/// Step 8: rooms of one category are joined when their views overlap enough (in chains), never
/// across categories, and the place labels are left alone.
#[test]
fn covisible_rooms_of_one_category_are_joined() {
    use regions::{Partition, RegionsError, Room, join_covisible_rooms};
    let room = |category: usize, places: &[usize]| Room {
        category,
        places: places.to_vec(),
    };
    let make = || Partition {
        labels: vec![0, 0, 0, 0, 0, 1, 1, 0, 0, 0],
        communities: vec![0; 10],
        community_category: vec![0],
        initial_labels: vec![0; 10],
        normalized: Vec::new(),
        rooms: vec![
            room(0, &[0, 1, 2]), // A: views 1, 2, 3
            room(0, &[3, 4]),    // B: views 2, 3 (both in A's)
            room(1, &[5, 6]),    // C: the same views as A, another category
            room(0, &[7, 8]),    // D: views 3, 9 (one of two shared with B)
            room(0, &[9]),       // E: no views
        ],
    };
    let views: Vec<Vec<u64>> = vec![
        vec![1, 2],
        vec![3],
        vec![1],
        vec![2],
        vec![3],
        vec![1, 2],
        vec![3],
        vec![9],
        vec![3],
        vec![],
    ];
    // With half of the smaller room's views shared: A + B (2 of 2), then D through B or A
    // (1 of 2); C and E stay.
    let mut p = make();
    assert_eq!(join_covisible_rooms(&mut p, &views, 0.5).unwrap(), 2);
    assert_eq!(
        p.rooms,
        vec![
            room(0, &[0, 1, 2, 3, 4, 7, 8]),
            room(1, &[5, 6]),
            room(0, &[9])
        ]
    );
    assert_eq!(p.labels, make().labels);
    // A stricter share keeps D apart.
    let mut p = make();
    assert_eq!(join_covisible_rooms(&mut p, &views, 0.6).unwrap(), 1);
    assert_eq!(
        p.rooms,
        vec![
            room(0, &[0, 1, 2, 3, 4]),
            room(1, &[5, 6]),
            room(0, &[7, 8]),
            room(0, &[9])
        ]
    );
    // Bad input leaves the partition as it was.
    let mut p = make();
    assert!(matches!(
        join_covisible_rooms(&mut p, &views, 0.0),
        Err(RegionsError::InvalidParameter { .. })
    ));
    assert!(matches!(
        join_covisible_rooms(&mut p, &views[..5], 0.5),
        Err(RegionsError::LengthMismatch { .. })
    ));
    assert_eq!(p, make());
}

/// Step 9: rooms of one category in different graph components are joined when two of their
/// places within the gap see each other; never through a wall, beyond the gap, across
/// categories, or so that two rooms of one component end up in one room.
#[test]
fn visible_rooms_in_other_components_are_joined() {
    use regions::{Partition, RegionsError, Room, join_visible_rooms};
    let room = |category: usize, places: &[usize]| Room {
        category,
        places: places.to_vec(),
    };
    // places on a line (x), a wall at x = 5
    let x = [0.0, 0.5, 1.0, 2.5, 3.0, 5.5, 6.0, 1.5, 2.0, 3.5];
    let positions: Vec<[f64; 3]> = x.iter().map(|&x| [x, 0.0, 0.0]).collect();
    let components = vec![0, 0, 0, 1, 1, 2, 2, 4, 4, 1];
    let make = || Partition {
        labels: vec![0; 10],
        communities: vec![0; 10],
        community_category: vec![0],
        initial_labels: vec![0; 10],
        normalized: Vec::new(),
        rooms: vec![
            room(0, &[0, 1, 2]), // A, component 0
            room(0, &[3, 4]),    // B, component 1: 1.5 m from A, in sight
            room(0, &[5, 6]),    // C, component 2: 2.5 m from B, behind the wall
            room(1, &[7, 8]),    // D, another category between A and B
            room(0, &[9]),       // F, component 1 like B, 2.5 m from A
        ],
    };
    let mut asked = Vec::new();
    let mut sees = |i: usize, j: usize| {
        asked.push((i, j));
        let (a, b) = (x[i].min(x[j]), x[i].max(x[j]));
        !(a < 5.0 && b > 5.0)
    };
    let mut p = make();
    assert_eq!(
        join_visible_rooms(&mut p, &positions, &components, 2.5, &mut sees).unwrap(),
        1
    );
    assert_eq!(
        p.rooms,
        vec![
            room(0, &[0, 1, 2, 3, 4]),
            room(0, &[5, 6]),
            room(1, &[7, 8]),
            room(0, &[9])
        ]
    );
    // the nearest pair was asked first; C was asked (B-C within the gap) and refused by the wall
    assert_eq!(asked[0], (2, 3));
    assert!(asked.contains(&(4, 5)));
    // without the wall C joins too; with a 1 m gap nothing is joined
    let mut p = make();
    assert_eq!(
        join_visible_rooms(&mut p, &positions, &components, 2.5, |_, _| true).unwrap(),
        2
    );
    assert_eq!(p.rooms[0], room(0, &[0, 1, 2, 3, 4, 5, 6]));
    assert!(p.rooms.contains(&room(0, &[9])));
    let mut p = make();
    assert_eq!(
        join_visible_rooms(&mut p, &positions, &components, 1.0, |_, _| true).unwrap(),
        0
    );
    assert_eq!(p, make());
    // bad input leaves the partition as it was
    let mut p = make();
    for gap in [0.0, f64::NAN] {
        assert!(matches!(
            join_visible_rooms(&mut p, &positions, &components, gap, |_, _| true),
            Err(RegionsError::InvalidParameter { .. })
        ));
    }
    assert!(matches!(
        join_visible_rooms(&mut p, &positions[..9], &components, 2.5, |_, _| true),
        Err(RegionsError::LengthMismatch { .. })
    ));
    assert!(matches!(
        join_visible_rooms(&mut p, &positions, &components[..3], 2.5, |_, _| true),
        Err(RegionsError::LengthMismatch { .. })
    ));
    assert_eq!(p, make());
}
