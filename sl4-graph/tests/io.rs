//! Graph file I/O: reads what it writes; malformed and truncated lines are errors with line numbers.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::needless_range_loop)]

mod common;

use sl4_graph::Error;
use sl4_graph::io::{GraphFile, format_graph, parse_graph, read_graph, write_graph};

fn same(a: &GraphFile, b: &GraphFile) {
    match (a, b) {
        (
            GraphFile::Se3 {
                graph: x,
                syntax: sx,
            },
            GraphFile::Se3 {
                graph: y,
                syntax: sy,
            },
        ) => {
            assert_eq!(sx, sy);
            assert_eq!(x.vertices.len(), y.vertices.len());
            assert_eq!(x.edges.len(), y.edges.len());
            for (k, v) in &x.vertices {
                let w = &y.vertices[k];
                assert!(
                    (v.rotation - w.rotation).amax() < 1e-12
                        && (v.translation - w.translation).amax() < 1e-12
                );
            }
            for (e, f) in x.edges.iter().zip(&y.edges) {
                assert_eq!((e.from, e.to), (f.from, f.to));
                assert!((e.measured.rotation - f.measured.rotation).amax() < 1e-12);
                assert!((e.measured.translation - f.measured.translation).amax() < 1e-12);
                assert!((&e.information - &f.information).amax() < 1e-9);
            }
        }
        (GraphFile::Sl4(x), GraphFile::Sl4(y)) => {
            for (k, v) in &x.vertices {
                assert!((v.matrix() - y.vertices[k].matrix()).amax() < 1e-12);
            }
            for (e, f) in x.edges.iter().zip(&y.edges) {
                assert!((e.measured.matrix() - f.measured.matrix()).amax() < 1e-12);
                assert_eq!(e.information, f.information);
            }
        }
        _ => panic!("different kinds"),
    }
}

#[test]
fn gtsam_files_round_trip() {
    let data = common::gtsam_data();
    let dir = tempfile::tempdir().unwrap();
    for name in ["pose3example.txt", "sphere2500.txt"] {
        let a = read_graph(data.join(name)).expect("read");
        let out = dir.path().join(name);
        write_graph(&out, &a).expect("write");
        let b = read_graph(&out).expect("re-read");
        same(&a, &b);
    }
    let s = read_graph(data.join("sphere2500.txt")).unwrap();
    assert_eq!((s.num_vertices(), s.num_edges()), (0, 4949));
}

const SL4_TEXT: &str = "# a tiny SL(4) graph\nVERTEX_SL4 0 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\nVERTEX_SL4 1 2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 0.5\n";

fn sl4_edge() -> String {
    let mut s = String::from("EDGE_SL4 0 1 1 0 0 0 0 1 0 0 0 0 1 0 0.1 0 0 1");
    for i in 0..15 {
        for j in i..15 {
            s.push_str(if i == j { " 400" } else { " 0" });
        }
    }
    s
}

#[test]
fn sl4_format_round_trips_and_normalizes() {
    let text = format!("{SL4_TEXT}{}\n", sl4_edge());
    let a = parse_graph(&text).expect("parse");
    let GraphFile::Sl4(g) = &a else {
        panic!("not SL4")
    };
    assert!((g.vertices[&1].matrix().determinant() - 1.0).abs() < 1e-12);
    assert_eq!(g.edges[0].information[(3, 3)], 400.0);
    let b = parse_graph(&format_graph(&a)).expect("re-parse");
    same(&a, &b);
}

fn line_of(e: Error) -> usize {
    match e {
        Error::Parse { line, .. } => line,
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn malformed_lines_are_errors_with_line_numbers() {
    // truncated edge on line 5 (after a blank line 4)
    let edge = sl4_edge();
    let truncated = format!("{SL4_TEXT}\n{}\n", &edge[..edge.len() - 8]);
    assert_eq!(line_of(parse_graph(&truncated).unwrap_err()), 5);
    // extra value
    let extra = format!("{SL4_TEXT}{edge} 1\n");
    assert_eq!(line_of(parse_graph(&extra).unwrap_err()), 4);
    // det <= 0
    let neg = "VERTEX_SL4 0 -1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n";
    assert_eq!(line_of(parse_graph(neg).unwrap_err()), 1);
    // not a number, unknown tag, mixed kinds
    assert_eq!(
        line_of(parse_graph("VERTEX_SE3:QUAT 0 0 0 x 0 0 0 1\n").unwrap_err()),
        1
    );
    assert_eq!(line_of(parse_graph("\nFOO 1 2\n").unwrap_err()), 2);
    let mixed = "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SL4 1 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n";
    assert_eq!(line_of(parse_graph(mixed).unwrap_err()), 2);
    assert!(matches!(
        parse_graph("# nothing\n"),
        Err(Error::UnknownFormat)
    ));
}

#[test]
fn truncated_gtsam_files_fail_at_the_cut() {
    let data = common::gtsam_data();
    for name in ["pose3example.txt", "sphere2500.txt"] {
        let text = std::fs::read_to_string(data.join(name)).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let cut = lines.len() / 2;
        let mut t = lines[..cut].join("\n");
        t.push('\n');
        let half = &lines[cut][..lines[cut].len() / 2];
        t.push_str(half);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cut.txt");
        std::fs::write(&p, t).unwrap();
        assert_eq!(line_of(read_graph(&p).unwrap_err()), cut + 1, "{name}");
    }
}

#[test]
fn g2o_information_is_permuted_to_rotation_first() {
    let mut line = String::from("EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1");
    let diag = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    for i in 0..6 {
        for j in i..6 {
            line.push_str(&format!(" {}", if i == j { diag[i] } else { 0.0 }));
        }
    }
    let f = parse_graph(&format!("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n{line}\n")).unwrap();
    let GraphFile::Se3 { graph, .. } = f else {
        panic!()
    };
    let info = &graph.edges[0].information;
    // file [t; q] = 1..6 -> ours [w; v]
    assert_eq!(
        (0..6).map(|i| info[(i, i)]).collect::<Vec<_>>(),
        vec![4.0, 5.0, 6.0, 1.0, 2.0, 3.0]
    );
}
