//! Shortest paths over the places graph (Dijkstra, petgraph).
//!
//! [`dijkstra_path`] runs Dijkstra on any petgraph graph through its visitor traits (`IntoEdges +
//! NodeIndexable`), with dense arrays, a binary heap and early exit at the goal; it records
//! predecessors (which `petgraph::algo::dijkstra` does not) so the path comes out directly. The tests
//! check it against `petgraph::algo::bellman_ford`.

use nalgebra::Point3;
use petgraph::stable_graph::NodeIndex;
use petgraph::visit::{EdgeRef, IntoEdges, NodeIndexable};

use crate::{PlaceId, PlacesError, PlacesLayer};

/// A path through the places graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    /// Places from start to goal (inclusive).
    pub places: Vec<PlaceId>,
    /// Their graph nodes.
    pub nodes: Vec<NodeIndex>,
    /// Their centres (world), a polyline to follow.
    pub points: Vec<Point3<f64>>,
    /// Sum of the edge weights along the path (metres).
    pub length: f64,
}

/// Outcome of a path query. "No path" is an answer, not an error.
#[derive(Debug, Clone, PartialEq)]
pub enum Route {
    /// A shortest path.
    Found(Path),
    /// Start and goal are in different connected components (or the layer is empty).
    Unreachable,
}

impl Route {
    /// The path, if one was found.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Route::Found(p) => Some(p),
            Route::Unreachable => None,
        }
    }
}

impl PlacesLayer {
    /// Shortest path between two places.
    ///
    /// # Errors
    /// [`PlacesError::UnknownPlace`] when either id is not a place (pruned or never existed).
    pub fn shortest_path(&self, from: PlaceId, to: PlaceId) -> Result<Route, PlacesError> {
        let a = self.node(from).ok_or(PlacesError::UnknownPlace(from))?;
        let b = self.node(to).ok_or(PlacesError::UnknownPlace(to))?;
        Ok(self.shortest_path_nodes(a, b))
    }

    /// Shortest path from the place nearest `from` to the place nearest `to` (arbitrary 3D points).
    pub fn shortest_path_between_points(&self, from: &Point3<f64>, to: &Point3<f64>) -> Route {
        let (Some(a), Some(b)) = (self.nearest_place(from), self.nearest_place(to)) else {
            return Route::Unreachable;
        };
        match (self.node(a), self.node(b)) {
            (Some(a), Some(b)) => self.shortest_path_nodes(a, b),
            _ => Route::Unreachable,
        }
    }

    /// Shortest path from the place nearest the point `from` to the place `to`.
    ///
    /// # Errors
    /// [`PlacesError::UnknownPlace`] when `to` is not a place.
    pub fn shortest_path_from_point(
        &self,
        from: &Point3<f64>,
        to: PlaceId,
    ) -> Result<Route, PlacesError> {
        let b = self.node(to).ok_or(PlacesError::UnknownPlace(to))?;
        let Some(a) = self.nearest_place(from).and_then(|id| self.node(id)) else {
            return Ok(Route::Unreachable);
        };
        Ok(self.shortest_path_nodes(a, b))
    }

    fn shortest_path_nodes(&self, a: NodeIndex, b: NodeIndex) -> Route {
        let g = &self.graph;
        match dijkstra_path(g, a, b, |e| *e.weight()) {
            None => Route::Unreachable,
            Some((length, nodes)) => Route::Found(Path {
                places: nodes.iter().map(|&n| g[n].id).collect(),
                points: nodes.iter().map(|&n| g[n].centre).collect(),
                nodes,
                length,
            }),
        }
    }
}

/// Heap entry ordered by ascending cost (ties by index, so the search is deterministic).
#[derive(Clone, Copy, PartialEq)]
struct Entry(f64, usize);

impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other
            .0
            .total_cmp(&self.0)
            .then_with(|| other.1.cmp(&self.1))
    }
}

/// Dijkstra from `start` to `goal` on any petgraph graph (`IntoEdges + NodeIndexable`), with dense
/// per-node arrays (no hashing) and early exit at the goal. Returns the cost and the node sequence;
/// `None` when the goal is not reachable. Costs must be non-negative and finite.
///
/// The cost of a node is accumulated along its predecessor chain in path order, so the returned cost
/// equals the sum of the path's edge costs exactly (same additions, same order).
pub fn dijkstra_path<G, F>(
    graph: G,
    start: G::NodeId,
    goal: G::NodeId,
    mut cost: F,
) -> Option<(f64, Vec<G::NodeId>)>
where
    G: IntoEdges + NodeIndexable,
    F: FnMut(G::EdgeRef) -> f64,
{
    let n = graph.node_bound();
    let (s, t) = (graph.to_index(start), graph.to_index(goal));
    let mut dist = vec![f64::INFINITY; n];
    let mut prev = vec![usize::MAX; n];
    let mut done = vec![false; n];
    let mut heap = std::collections::BinaryHeap::new();
    dist[s] = 0.0;
    heap.push(Entry(0.0, s));
    while let Some(Entry(d, u)) = heap.pop() {
        if done[u] {
            continue;
        }
        done[u] = true;
        if u == t {
            break;
        }
        for e in graph.edges(graph.from_index(u)) {
            let v = graph.to_index(e.target());
            if done[v] {
                continue;
            }
            let nd = d + cost(e);
            if nd < dist[v] {
                dist[v] = nd;
                prev[v] = u;
                heap.push(Entry(nd, v));
            }
        }
    }
    if !done[t] {
        return None;
    }
    let mut path = vec![goal];
    let mut x = t;
    while x != s {
        x = prev[x];
        path.push(graph.from_index(x));
    }
    path.reverse();
    Some((dist[t], path))
}
