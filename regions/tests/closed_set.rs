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
