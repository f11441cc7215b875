//! Shortest paths over the places graph (Dijkstra, petgraph).
//!
//! `petgraph::algo::dijkstra` gives the cost `g(x)` of every settled node; the path is recovered by
//! walking back from the goal along edges with `g(y) + w(y, x) = g(x)` (to a relative 1e-12), which holds
//! for the predecessor on a shortest path. The reported length is the sum of the path's edge weights.

use nalgebra::Point3;
use petgraph::stable_graph::NodeIndex;
use petgraph::visit::EdgeRef;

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
        let scores = petgraph::algo::dijkstra(g, a, Some(b), |e| *e.weight());
        let Some(&goal_cost) = scores.get(&b) else {
            return Route::Unreachable;
        };
        let mut nodes = vec![b];
        let mut x = b;
        let mut length = 0.0;
        while x != a {
            let gx = scores[&x];
            let mut best: Option<(f64, NodeIndex, f64)> = None;
            for e in g.edges(x) {
                let y = if e.source() == x {
                    e.target()
                } else {
                    e.source()
                };
                if let Some(&gy) = scores.get(&y)
                    && gy < gx
                {
                    let slack = (gy + e.weight() - gx).abs();
                    if best.is_none_or(|(s, _, _)| slack < s) {
                        best = Some((slack, y, *e.weight()));
                    }
                }
            }
            match best {
                Some((slack, y, w)) if slack <= 1e-12 * gx.max(1.0) + 1e-12 => {
                    length += w;
                    nodes.push(y);
                    x = y;
                }
                // Cannot happen for a correct Dijkstra result (positive weights); treat as no path
                // rather than loop or panic.
                _ => return Route::Unreachable,
            }
        }
        nodes.reverse();
        debug_assert!((length - goal_cost).abs() <= 1e-9 * goal_cost.max(1.0));
        Route::Found(Path {
            places: nodes.iter().map(|&n| g[n].id).collect(),
            points: nodes.iter().map(|&n| g[n].centre).collect(),
            nodes,
            length,
        })
    }
}
