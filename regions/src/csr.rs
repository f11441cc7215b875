//! Compressed adjacency built once from any petgraph graph through its visitor traits.
//!
//! All algorithms of the crate run on this form: rows indexed by [`NodeIndexable::to_index`],
//! neighbours sorted and de-duplicated, self-loops dropped (unweighted form) or kept apart
//! (weighted form, as Louvain needs them after aggregation).

use petgraph::visit::{
    EdgeRef, GraphProp, IntoEdgeReferences, IntoNeighbors, IntoNodeIdentifiers, NodeIndexable,
};

use crate::error::RegionsError;

/// Unweighted adjacency, symmetrized: `j` is a neighbour of `i` iff the graph reports `i -> j` or `j -> i`.
#[derive(Debug, Clone)]
pub(crate) struct Adjacency {
    /// `present[i]`: index `i` is a node of the graph (false for holes of a `StableGraph`).
    pub present: Vec<bool>,
    /// Row offsets, length `node_bound + 1`.
    pub offsets: Vec<usize>,
    /// Concatenated neighbour indices.
    pub targets: Vec<usize>,
}

impl Adjacency {
    /// Build from `neighbors()`. Undirected graphs already list every incident node; for directed
    /// graphs both directions are taken, so they are read as undirected.
    pub fn from_graph<G>(graph: G) -> Self
    where
        G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable + GraphProp,
    {
        let both = graph.is_directed();
        let bound = graph.node_bound();
        if !both {
            return Self::from_undirected(graph);
        }
        let mut present = vec![false; bound];
        let mut counts = vec![0usize; bound + 1];
        for n in graph.node_identifiers() {
            let i = graph.to_index(n);
            present[i] = true;
            for m in graph.neighbors(n) {
                counts[i + 1] += 1;
                if both {
                    counts[graph.to_index(m) + 1] += 1;
                }
            }
        }
        for i in 0..bound {
            counts[i + 1] += counts[i];
        }
        let mut raw = vec![0usize; counts[bound]];
        let mut fill = counts.clone();
        for n in graph.node_identifiers() {
            let i = graph.to_index(n);
            for m in graph.neighbors(n) {
                let j = graph.to_index(m);
                raw[fill[i]] = j;
                fill[i] += 1;
                if both {
                    raw[fill[j]] = i;
                    fill[j] += 1;
                }
            }
        }
        // Sort, de-duplicate and drop self-loops, compacting in place.
        let mut offsets = vec![0usize; bound + 1];
        let mut w = 0usize;
        for i in 0..bound {
            let (lo, hi) = (counts[i], counts[i + 1]);
            raw[lo..hi].sort_unstable();
            let mut last = usize::MAX;
            for k in lo..hi {
                let j = raw[k];
                if j != i && j != last {
                    raw[w] = j;
                    w += 1;
                    last = j;
                }
            }
            offsets[i + 1] = w;
        }
        raw.truncate(w);
        Self {
            present,
            offsets,
            targets: raw,
        }
    }

    /// Undirected graphs list every incident node from both ends: one pass collects each row
    /// (rows come in any order; a row's neighbours are contiguous), then rows are sorted,
    /// de-duplicated and laid out in index order.
    fn from_undirected<G>(graph: G) -> Self
    where
        G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable,
    {
        let bound = graph.node_bound();
        let mut present = vec![false; bound];
        let mut span = vec![(0usize, 0usize); bound];
        let mut raw: Vec<usize> = Vec::with_capacity(bound * 8);
        for n in graph.node_identifiers() {
            let i = graph.to_index(n);
            present[i] = true;
            let start = raw.len();
            raw.extend(graph.neighbors(n).map(|m| graph.to_index(m)));
            let row = &mut raw[start..];
            row.sort_unstable();
            span[i] = (start, raw.len());
        }
        let mut offsets = vec![0usize; bound + 1];
        let mut targets = Vec::with_capacity(raw.len());
        for i in 0..bound {
            let (lo, hi) = span[i];
            let mut last = usize::MAX;
            for &j in &raw[lo..hi] {
                if j != i && j != last {
                    targets.push(j);
                    last = j;
                }
            }
            offsets[i + 1] = targets.len();
        }
        Self {
            present,
            offsets,
            targets,
        }
    }

    /// Number of node slots (`node_bound`).
    pub fn bound(&self) -> usize {
        self.present.len()
    }

    /// Neighbours of row `i`.
    pub fn neighbors(&self, i: usize) -> &[usize] {
        &self.targets[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Degree of row `i` (distinct neighbours, no self-loop).
    pub fn degree(&self, i: usize) -> usize {
        self.offsets[i + 1] - self.offsets[i]
    }
}

/// Weighted undirected adjacency: every edge appears in both rows, parallel edges summed,
/// self-loops kept in `self_weight`.
#[derive(Debug, Clone)]
pub(crate) struct WeightedAdjacency {
    pub present: Vec<bool>,
    pub offsets: Vec<usize>,
    pub targets: Vec<usize>,
    pub weights: Vec<f64>,
    /// Weight of the self-loop of each node (counted once, as networkx does in modularity).
    pub self_weight: Vec<f64>,
}

impl WeightedAdjacency {
    /// Build from `edge_references()` with `weight(edge)`; each edge is taken as undirected.
    pub fn from_graph<G, F>(graph: G, mut weight: F) -> Result<Self, RegionsError>
    where
        G: IntoEdgeReferences + IntoNodeIdentifiers + NodeIndexable,
        F: FnMut(G::EdgeRef) -> f64,
    {
        let bound = graph.node_bound();
        let mut present = vec![false; bound];
        for n in graph.node_identifiers() {
            present[graph.to_index(n)] = true;
        }
        let mut self_weight = vec![0.0; bound];
        let mut edges: Vec<(usize, usize, f64)> = Vec::new();
        for (index, e) in graph.edge_references().enumerate() {
            let w = weight(e);
            if !w.is_finite() {
                return Err(RegionsError::NonFinite {
                    what: "edge weight",
                    index,
                    value: w,
                });
            }
            if w < 0.0 {
                return Err(RegionsError::Negative {
                    what: "edge weight",
                    index,
                    value: w,
                });
            }
            let a = graph.to_index(e.source());
            let b = graph.to_index(e.target());
            if a == b {
                self_weight[a] += w;
            } else {
                edges.push((a, b, w));
            }
        }
        Ok(Self::from_edges(present, &edges, self_weight))
    }

    /// Build from an undirected edge list (no self-loops in `edges`).
    pub fn from_edges(
        present: Vec<bool>,
        edges: &[(usize, usize, f64)],
        self_weight: Vec<f64>,
    ) -> Self {
        let bound = present.len();
        let mut counts = vec![0usize; bound + 1];
        for &(a, b, _) in edges {
            counts[a + 1] += 1;
            counts[b + 1] += 1;
        }
        for i in 0..bound {
            counts[i + 1] += counts[i];
        }
        let mut fill = counts.clone();
        let mut raw = vec![(0usize, 0.0f64); counts[bound]];
        for &(a, b, w) in edges {
            raw[fill[a]] = (b, w);
            fill[a] += 1;
            raw[fill[b]] = (a, w);
            fill[b] += 1;
        }
        let mut offsets = vec![0usize; bound + 1];
        let mut targets = Vec::with_capacity(raw.len());
        let mut weights = Vec::with_capacity(raw.len());
        for i in 0..bound {
            let row = &mut raw[counts[i]..counts[i + 1]];
            row.sort_unstable_by_key(|p| p.0);
            let mut last = usize::MAX;
            for &(j, w) in row.iter() {
                if j == last {
                    if let Some(x) = weights.last_mut() {
                        *x += w;
                    }
                } else {
                    targets.push(j);
                    weights.push(w);
                    last = j;
                }
            }
            offsets[i + 1] = targets.len();
        }
        Self {
            present,
            offsets,
            targets,
            weights,
            self_weight,
        }
    }

    /// Number of node slots.
    pub fn bound(&self) -> usize {
        self.present.len()
    }

    /// Strength k_i = sum of incident weights, a self-loop counting twice (networkx convention).
    pub fn strength(&self, i: usize) -> f64 {
        self.weights[self.offsets[i]..self.offsets[i + 1]]
            .iter()
            .sum::<f64>()
            + 2.0 * self.self_weight[i]
    }

    /// Total edge weight m (each edge once, self-loops once).
    pub fn total_weight(&self) -> f64 {
        0.5 * self.weights.iter().sum::<f64>() + self.self_weight.iter().sum::<f64>()
    }
}
