//! Weighted Louvain community detection (Blondel et al. 2008) with multi-level aggregation, and
//! the modularity it maximizes.
//!
//! Modularity of a partition `C` of a weighted undirected graph with total weight `m`, node strengths
//! `k_i` (a self-loop counts twice) and resolution `gamma`:
//! `Q = sum_{c in C} [ L_c / m - gamma (K_c / 2m)^2 ]`, with `L_c` the weight of edges inside `c`
//! (each once, self-loops once) and `K_c = sum_{i in c} k_i` (networkx's `modularity`).
//!
//! Algorithm (the schedule of networkx's `louvain_communities`): per level, visit the nodes in an
//! order shuffled once by a `ChaCha8Rng` seeded with `seed`; move each node to the neighbouring
//! community with the largest gain `k_{i,d} - gamma K_d k_i / 2m` if that beats staying (strictly);
//! repeat passes until a pass moves nothing. Then merge each community into one node (internal weight
//! becomes a self-loop) and repeat on the aggregated graph while a level raises `Q` by more than
//! [`LOUVAIN_THRESHOLD`]. Deterministic for a given graph, weights and seed.

use petgraph::visit::{IntoEdgeReferences, IntoNodeIdentifiers, NodeIndexable};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::csr::WeightedAdjacency;
use crate::error::RegionsError;

/// Minimum modularity gain of a level to continue (networkx's default `threshold`).
pub const LOUVAIN_THRESHOLD: f64 = 1e-7;
/// Label given to indices of [`NodeIndexable`] that are not nodes (holes of a `StableGraph`).
pub const NO_COMMUNITY: usize = usize::MAX;
/// Safety cap on local-moving passes per level (a pass that moves nothing ends the level first).
const MAX_PASSES: usize = 10_000;

/// Louvain communities: `result[to_index(n)]` is the community of node `n`, numbered `0..k` in
/// order of first appearance by index; holes get [`NO_COMMUNITY`]. Edges are read as undirected
/// (each `edge_references()` item once); `weight` must return finite, non-negative values.
/// A graph with zero total weight gives every node its own community.
///
/// ```
/// use petgraph::graph::UnGraph;
/// // Two triangles joined by one edge.
/// let g = UnGraph::<(), f64>::from_edges([(0, 1, 1.), (1, 2, 1.), (0, 2, 1.), (3, 4, 1.), (4, 5, 1.), (3, 5, 1.), (2, 3, 1.)]);
/// let c = regions::louvain(&g, |e| *e.weight(), 1.0, 7)?;
/// assert_eq!(c, vec![0, 0, 0, 1, 1, 1]);
/// let q = regions::modularity(&g, |e| *e.weight(), &c, 1.0)?;
/// assert!((q - 5.0 / 14.0).abs() < 1e-12);
/// # Ok::<(), regions::RegionsError>(())
/// ```
pub fn louvain<G, F>(
    graph: G,
    weight: F,
    resolution: f64,
    seed: u64,
) -> Result<Vec<usize>, RegionsError>
where
    G: IntoEdgeReferences + IntoNodeIdentifiers + NodeIndexable,
    F: FnMut(G::EdgeRef) -> f64,
{
    check_resolution(resolution)?;
    let adj = WeightedAdjacency::from_graph(graph, weight)?;
    Ok(louvain_adj(&adj, resolution, seed))
}

/// Modularity `Q` of `communities` (indexed by `to_index`; holes ignored) at `resolution`.
///
/// Errors when the total edge weight is zero (Q is 0/0) or `communities` has the wrong length.
pub fn modularity<G, F>(
    graph: G,
    weight: F,
    communities: &[usize],
    resolution: f64,
) -> Result<f64, RegionsError>
where
    G: IntoEdgeReferences + IntoNodeIdentifiers + NodeIndexable,
    F: FnMut(G::EdgeRef) -> f64,
{
    check_resolution(resolution)?;
    let adj = WeightedAdjacency::from_graph(graph, weight)?;
    if communities.len() != adj.bound() {
        return Err(RegionsError::LengthMismatch {
            what: "communities",
            expected: adj.bound(),
            got: communities.len(),
        });
    }
    modularity_adj(&adj, communities, resolution)
}

fn check_resolution(resolution: f64) -> Result<(), RegionsError> {
    crate::error::check_non_negative("resolution", resolution)
}

pub(crate) fn modularity_adj(
    adj: &WeightedAdjacency,
    communities: &[usize],
    resolution: f64,
) -> Result<f64, RegionsError> {
    let m = adj.total_weight();
    if m <= 0.0 {
        return Err(RegionsError::NoEdgeWeight);
    }
    let n = adj.bound();
    let k = communities
        .iter()
        .enumerate()
        .filter(|&(i, _)| adj.present[i])
        .map(|(_, &c)| c)
        .max()
        .map_or(0, |c| c + 1);
    if k > n {
        // Labels need not be compact; remap them.
        let mut remap = std::collections::HashMap::new();
        let compact: Vec<usize> = communities
            .iter()
            .map(|c| {
                let next = remap.len();
                *remap.entry(*c).or_insert(next)
            })
            .collect();
        return modularity_adj(adj, &compact, resolution);
    }
    let mut inner = vec![0.0; k];
    let mut tot = vec![0.0; k];
    for i in 0..n {
        if !adj.present[i] {
            continue;
        }
        let c = communities[i];
        tot[c] += adj.strength(i);
        inner[c] += adj.self_weight[i];
        for (&j, &w) in adj.targets[adj.offsets[i]..adj.offsets[i + 1]]
            .iter()
            .zip(&adj.weights[adj.offsets[i]..adj.offsets[i + 1]])
        {
            if j > i && communities[j] == c {
                inner[c] += w;
            }
        }
    }
    Ok(inner
        .iter()
        .zip(&tot)
        .map(|(l, t)| l / m - resolution * (t / (2.0 * m)).powi(2))
        .sum())
}

/// A level of the multi-level scheme: a compact weighted graph.
struct Level {
    offsets: Vec<usize>,
    targets: Vec<usize>,
    weights: Vec<f64>,
    self_weight: Vec<f64>,
    strength: Vec<f64>,
}

impl Level {
    fn len(&self) -> usize {
        self.self_weight.len()
    }
}

pub(crate) fn louvain_adj(adj: &WeightedAdjacency, resolution: f64, seed: u64) -> Vec<usize> {
    let bound = adj.bound();
    let nodes: Vec<usize> = (0..bound).filter(|&i| adj.present[i]).collect();
    let mut compact = vec![NO_COMMUNITY; bound];
    for (c, &i) in nodes.iter().enumerate() {
        compact[i] = c;
    }
    // Level 0: present nodes only, renumbered 0..n.
    let mut offsets = vec![0usize];
    let mut targets = Vec::with_capacity(adj.targets.len());
    let mut weights = Vec::with_capacity(adj.weights.len());
    for &i in &nodes {
        for k in adj.offsets[i]..adj.offsets[i + 1] {
            targets.push(compact[adj.targets[k]]);
            weights.push(adj.weights[k]);
        }
        offsets.push(targets.len());
    }
    let self_weight: Vec<f64> = nodes.iter().map(|&i| adj.self_weight[i]).collect();
    let mut level = make_level(offsets, targets, weights, self_weight);
    let m = adj.total_weight();
    // membership of each compact node in the current level's nodes
    let mut member: Vec<usize> = (0..nodes.len()).collect();
    if m > 0.0 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut q = level_modularity(&level, &(0..level.len()).collect::<Vec<_>>(), m, resolution);
        loop {
            let (comm, moved) = one_level(&level, m, resolution, &mut rng);
            if !moved {
                break;
            }
            let (comm, k) = renumber(&comm);
            for c in member.iter_mut() {
                *c = comm[*c];
            }
            let new_q = level_modularity(&level, &comm, m, resolution);
            if new_q - q <= LOUVAIN_THRESHOLD {
                break;
            }
            q = new_q;
            level = aggregate(&level, &comm, k);
        }
    }
    let (member, _) = renumber(&member);
    let mut out = vec![NO_COMMUNITY; bound];
    for (c, &i) in nodes.iter().enumerate() {
        out[i] = member[c];
    }
    out
}

fn make_level(
    offsets: Vec<usize>,
    targets: Vec<usize>,
    weights: Vec<f64>,
    self_weight: Vec<f64>,
) -> Level {
    let strength = (0..self_weight.len())
        .map(|i| weights[offsets[i]..offsets[i + 1]].iter().sum::<f64>() + 2.0 * self_weight[i])
        .collect();
    Level {
        offsets,
        targets,
        weights,
        self_weight,
        strength,
    }
}

/// Renumber labels to 0..k in order of first appearance.
fn renumber(labels: &[usize]) -> (Vec<usize>, usize) {
    let max = labels.iter().copied().max().map_or(0, |c| c + 1);
    let mut map = vec![NO_COMMUNITY; max];
    let mut k = 0;
    let out = labels
        .iter()
        .map(|&c| {
            if map[c] == NO_COMMUNITY {
                map[c] = k;
                k += 1;
            }
            map[c]
        })
        .collect();
    (out, k)
}

fn level_modularity(level: &Level, comm: &[usize], m: f64, resolution: f64) -> f64 {
    let k = comm.iter().copied().max().map_or(0, |c| c + 1);
    let mut inner = vec![0.0; k];
    let mut tot = vec![0.0; k];
    for i in 0..level.len() {
        let c = comm[i];
        tot[c] += level.strength[i];
        inner[c] += level.self_weight[i];
        for e in level.offsets[i]..level.offsets[i + 1] {
            let j = level.targets[e];
            if j > i && comm[j] == c {
                inner[c] += level.weights[e];
            }
        }
    }
    inner
        .iter()
        .zip(&tot)
        .map(|(l, t)| l / m - resolution * (t / (2.0 * m)).powi(2))
        .sum()
}

/// Local moving on one level; returns the community of each level node and whether any moved.
fn one_level(level: &Level, m: f64, resolution: f64, rng: &mut ChaCha8Rng) -> (Vec<usize>, bool) {
    let n = level.len();
    let mut comm: Vec<usize> = (0..n).collect();
    let mut tot = level.strength.clone();
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(rng);
    let mut to_comm = vec![0.0f64; n];
    let mut touched: Vec<usize> = Vec::new();
    let mut mark = vec![false; n];
    let scale = resolution / (2.0 * m);
    let mut moved_any = false;
    for _ in 0..MAX_PASSES {
        let mut moves = 0usize;
        for &i in &order {
            let own = comm[i];
            let ki = level.strength[i];
            for e in level.offsets[i]..level.offsets[i + 1] {
                let c = comm[level.targets[e]];
                if !mark[c] {
                    mark[c] = true;
                    touched.push(c);
                }
                to_comm[c] += level.weights[e];
            }
            tot[own] -= ki;
            let stay = to_comm[own] - scale * tot[own] * ki;
            let mut best = own;
            let mut best_gain = stay;
            for &c in &touched {
                let gain = to_comm[c] - scale * tot[c] * ki;
                if gain > best_gain {
                    best_gain = gain;
                    best = c;
                }
            }
            tot[best] += ki;
            if best != own {
                comm[i] = best;
                moves += 1;
            }
            for &c in &touched {
                to_comm[c] = 0.0;
                mark[c] = false;
            }
            touched.clear();
        }
        if moves == 0 {
            break;
        }
        moved_any = true;
    }
    (comm, moved_any)
}

/// Merge each community into one node; internal weight (each edge once) becomes its self-loop.
fn aggregate(level: &Level, comm: &[usize], k: usize) -> Level {
    let mut self_weight = vec![0.0; k];
    let mut edges: Vec<(usize, usize, f64)> = Vec::new();
    for i in 0..level.len() {
        let ci = comm[i];
        self_weight[ci] += level.self_weight[i];
        for e in level.offsets[i]..level.offsets[i + 1] {
            let j = level.targets[e];
            if j <= i {
                continue;
            }
            let cj = comm[j];
            if ci == cj {
                self_weight[ci] += level.weights[e];
            } else {
                edges.push((ci.min(cj), ci.max(cj), level.weights[e]));
            }
        }
    }
    let agg = WeightedAdjacency::from_edges(vec![true; k], &edges, self_weight);
    make_level(agg.offsets, agg.targets, agg.weights, agg.self_weight)
}
