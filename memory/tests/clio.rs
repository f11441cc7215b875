//! Clio object metrics vs a numpy reproduction of `compute_recall_and_iou` / `compute_precision`
//! (tests/peers/clio_metric.py) on shared fixtures (tests/fixtures/clio_*.yaml), tolerance 1e-9
//! on recalls/precisions (counts) and 1e-6 on the IoU sum.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use memory::metrics::{
    ScoredBox, clio_metrics, clio_quirk_contains, compute_recall_and_iou, parse_clio_predictions,
    parse_clio_tasks, write_clio_predictions,
};
use memory::{MemoryError, OrientedBox};
use nalgebra::{Point3, Vector3};

#[test]
fn agrees_with_numpy_reproduction_of_clio() {
    for name in ["a", "b", "c"] {
        let gt_path = common::fixture(&format!("clio_gt_{name}.yaml"));
        let pr_path = common::fixture(&format!("clio_pred_{name}.yaml"));
        let gt = parse_clio_tasks(&std::fs::read_to_string(&gt_path).unwrap()).unwrap();
        let pr = parse_clio_predictions(&std::fs::read_to_string(&pr_path).unwrap()).unwrap();
        let ours = clio_metrics(&gt, &pr).unwrap();
        let out = common::run_peer(
            "clio_metric.py",
            &[gt_path.to_str().unwrap(), pr_path.to_str().unwrap()],
            "",
        );
        let peer: serde_json::Value = serde_json::from_str(&out).unwrap();
        let f = |k: &str| peer[k].as_f64().unwrap();
        eprintln!("fixture {name}: ours {ours:?}\n            peer {peer}");
        assert!((ours.weak_recall - f("weak_recall")).abs() < 1e-9);
        assert!((ours.strict_recall - f("strict_recall")).abs() < 1e-9);
        assert!((ours.avg_iou - f("avg_iou")).abs() < 1e-6);
        assert!((ours.weak_precision - f("weak_precision")).abs() < 1e-9);
        assert!((ours.strict_precision - f("strict_precision")).abs() < 1e-9);
        // round trip through our writer
        let again = parse_clio_predictions(&write_clio_predictions(&pr)).unwrap();
        let m2 = clio_metrics(&gt, &again).unwrap();
        assert!((m2.avg_iou - ours.avg_iou).abs() < 1e-9 && m2.strict_recall == ours.strict_recall);
    }
}

fn aabb(c: [f64; 3], e: [f64; 3]) -> OrientedBox {
    OrientedBox::axis_aligned(Point3::from(c), Vector3::from(e))
}

#[test]
fn quirk_uses_full_extent_as_half_size() {
    let b = aabb([0.0; 3], [1.0; 3]);
    // 0.9 from the centre is outside the real box (half size 0.5) but inside Clio's center +- extent
    assert!(!b.contains(&Point3::new(0.9, 0.0, 0.0)));
    assert!(clio_quirk_contains(&b, &Point3::new(0.9, 0.0, 0.0)));
    assert!(!clio_quirk_contains(&b, &Point3::new(1.1, 0.0, 0.0)));
}

#[test]
fn top_k_and_greedy_matching_by_hand() {
    let g1 = aabb([0.0; 3], [1.0; 3]);
    let g2 = aabb([5.0, 0.0, 0.0], [1.0; 3]);
    let gt = vec![("get cup".to_string(), vec![g1, g2])];
    // three estimates, k = 2: the low-scored perfect match of g2 is not in the top 2
    let pr = vec![(
        "get cup".to_string(),
        vec![
            ScoredBox {
                bbox: aabb([0.1, 0.0, 0.0], [1.0; 3]),
                score: 0.3,
            },
            ScoredBox {
                bbox: aabb([9.0, 0.0, 0.0], [1.0; 3]),
                score: 0.3,
            },
            ScoredBox {
                bbox: g2,
                score: 0.1,
            },
        ],
    )];
    let (weak, strict, iou) = compute_recall_and_iou(&gt, &pr).unwrap();
    assert_eq!((weak, strict), (0.5, 0.5));
    assert!((iou - (0.9 / 1.1) / 2.0).abs() < 1e-12);
    let m = clio_metrics(&gt, &pr).unwrap();
    // precision: relevant = score > 0.9 * 0.3 -> the two 0.3 estimates; one matches
    assert_eq!(m.weak_precision, 0.5);
    assert!(matches!(
        compute_recall_and_iou(&vec![("x".into(), vec![])], &pr),
        Err(MemoryError::EmptyGroundTruth)
    ));
}

#[test]
fn malformed_yaml_is_a_typed_error() {
    assert!(
        parse_clio_tasks(
            "task: [ {center: [0, 0], extents: [1,1,1], rotation: {w: 1, x: 0, y: 0, z: 0}} ]"
        )
        .is_err()
    );
    assert!(parse_clio_tasks("task: [ {center: [0, 0, 0], extents: [1,1,1]} ]").is_err());
    assert!(
        parse_clio_tasks(
            "task: [ {center: [0,0,0], extents: [1,1,1], rotation: {w: 0, x: 0, y: 0, z: 0}} ]"
        )
        .is_err()
    );
    assert!(
        parse_clio_predictions(
            "task: [ {center: [0,0,0], extents: [1,1,1], rotation: [1,0,0,0]} ]"
        )
        .is_err()
    );
    assert!(parse_clio_tasks(": : :").is_err());
    let ok = parse_clio_tasks("task:\n  - center: [0, 0, 0]\n    extents: [1, 2, 3]\n    rotation: [0.7071068, 0, 0, 0.7071068]\nempty:\n").unwrap();
    assert_eq!(ok.len(), 2);
    assert!(
        (ok[0].1[0].rotation[(1, 0)] - 1.0).abs() < 1e-6,
        "list rotation is [w, x, y, z]"
    );
}
