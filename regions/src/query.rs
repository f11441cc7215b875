//! The open-vocabulary region query: score, propagate, split, connected components (Sec. III-D).

use petgraph::visit::{GraphProp, IntoNeighbors, IntoNodeIdentifiers, NodeIndexable};

use crate::csr::Adjacency;
use crate::error::{RegionsError, check_finite};
use crate::gmm::{GmmParams, Split, gmm_split_with};
use crate::propagate::{
    Propagated, PropagationParams, check_kappas, dot, normalized_query, propagate_adj,
};

/// Default minimum region size, in places. The paper gives no value; with 0.5 m tiles three places
/// cover 0.75 m^2, about the smallest floor patch worth calling a region.
pub const DEFAULT_MIN_SIZE: usize = 3;

/// The semantic statistic and position of one place.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PlaceStat {
    /// Unit mean direction `mu_i` of the place's vMF.
    pub mean: Vec<f32>,
    /// Concentration `kappa_i >= 0` (0 = no information, e.g. an unobserved place).
    pub kappa: f64,
    /// Position of the place (world frame, metres), used for region centroids.
    pub position: [f64; 3],
}

impl PlaceStat {
    /// A place statistic from its parts.
    pub fn new(mean: Vec<f32>, kappa: f64, position: [f64; 3]) -> Self {
        Self {
            mean,
            kappa,
            position,
        }
    }

    /// From a fitted vMF.
    pub fn from_vmf(vmf: &vmf::Vmf, position: [f64; 3]) -> Self {
        Self::new(vmf.mean().to_vec(), vmf.kappa(), position)
    }

    /// From a place's streaming statistics, with the estimator the regions layer relies on:
    /// [`vmf::VmfStats::fit_regularized`] under [`vmf::VmfPrior::default`] (one pseudo-view toward
    /// the uniform distribution: finite kappa for a single view, growing with agreeing views).
    /// A place without views ([`vmf::VmfError::Empty`]) or with views that cancel
    /// ([`vmf::VmfError::ZeroResultant`]) carries no information: kappa 0 and a zero mean, so it
    /// scores 0 and only inherits from its neighbours in the propagation.
    pub fn from_stats(stats: &vmf::VmfStats, position: [f64; 3]) -> Result<Self, RegionsError> {
        match stats.fit_regularized(&vmf::VmfPrior::default()) {
            Ok(v) => Ok(Self::from_vmf(&v, position)),
            Err(vmf::VmfError::Empty | vmf::VmfError::ZeroResultant) => {
                Ok(Self::new(vec![0.0; stats.dim()], 0.0, position))
            }
            Err(e) => Err(e.into()),
        }
    }
}

/// Query settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct Params {
    /// Label propagation settings.
    pub propagation: PropagationParams,
    /// Split (EM) settings.
    pub gmm: GmmParams,
    /// Keep connected components with at least this many places (default [`DEFAULT_MIN_SIZE`]).
    pub min_size: usize,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            propagation: PropagationParams::default(),
            gmm: GmmParams::default(),
            min_size: DEFAULT_MIN_SIZE,
        }
    }
}

/// One region: a connected set of in-region places.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Region<N> {
    /// The places, in increasing index order.
    pub places: Vec<N>,
    /// Mean propagated score of the places.
    pub score: f64,
    /// Mean position of the places.
    pub centroid: [f64; 3],
}

/// Everything a query computed, for callers that want more than the regions.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryOutcome<N> {
    /// Regions, best score first.
    pub regions: Vec<Region<N>>,
    /// Raw scores `s_i` (indexed by `to_index`; holes hold 0).
    pub scores: Vec<f64>,
    /// Propagated scores.
    pub propagated: Propagated,
    /// The split of the propagated scores.
    pub split: Split,
}

/// Run a region query: the regions (zero, one or several), best mean score first.
///
/// `place_stats[i]` belongs to the node with `to_index(n) == i`; its length must be `node_bound()`
/// (holes of a `StableGraph` may hold anything). The query is normalized here.
///
/// ```
/// use petgraph::graph::UnGraph;
/// use regions::{PlaceStat, Params, query};
/// // A corridor of 8 places: the first four see "kitchen" ([1, 0]), the rest "bedroom" ([0, 1]).
/// let g = UnGraph::<(), ()>::from_edges((0..7u32).map(|i| (i, i + 1)));
/// let stats: Vec<PlaceStat> = (0..8)
///     .map(|i| {
///         let mean = if i < 4 { vec![1.0, 0.0] } else { vec![0.0, 1.0] };
///         PlaceStat::new(mean, 20.0, [i as f64 * 0.5, 0.0, 0.0])
///     })
///     .collect();
/// let kitchen = query(&g, &stats, &[1.0, 0.0], &Params::default())?;
/// assert_eq!(kitchen.len(), 1);
/// assert_eq!(kitchen[0].places.iter().map(|n| n.index()).collect::<Vec<_>>(), vec![0, 1, 2, 3]);
/// assert!((kitchen[0].centroid[0] - 0.75).abs() < 1e-12);
/// # Ok::<(), regions::RegionsError>(())
/// ```
pub fn query<G>(
    graph: G,
    place_stats: &[PlaceStat],
    query_embedding: &[f32],
    params: &Params,
) -> Result<Vec<Region<G::NodeId>>, RegionsError>
where
    G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable + GraphProp,
{
    query_detailed(graph, place_stats, query_embedding, params).map(|o| o.regions)
}

/// [`query`], returning the intermediate scores and the split as well.
pub fn query_detailed<G>(
    graph: G,
    place_stats: &[PlaceStat],
    query_embedding: &[f32],
    params: &Params,
) -> Result<QueryOutcome<G::NodeId>, RegionsError>
where
    G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable + GraphProp,
{
    let adj = Adjacency::from_graph(graph);
    let n = adj.bound();
    if place_stats.len() != n {
        return Err(RegionsError::LengthMismatch {
            what: "place_stats",
            expected: n,
            got: place_stats.len(),
        });
    }
    let present: Vec<usize> = (0..n).filter(|&i| adj.present[i]).collect();
    if present.is_empty() {
        return Err(RegionsError::Empty { what: "graph" });
    }
    let dim = query_embedding.len();
    let q = normalized_query(query_embedding, dim)?;
    let mut kappas = vec![0.0; n];
    let mut scores = vec![0.0; n];
    for &i in &present {
        let p = &place_stats[i];
        if p.mean.len() != dim {
            return Err(RegionsError::LengthMismatch {
                what: "place mean (query dimension)",
                expected: dim,
                got: p.mean.len(),
            });
        }
        kappas[i] = p.kappa;
        scores[i] = p.kappa * f64::from(dot(&p.mean, &q));
    }
    check_kappas(&kappas)?;
    check_finite("scores", &scores)?;
    let propagated = propagate_adj(&adj, &scores, &kappas, &params.propagation)?;
    let values: Vec<f64> = present.iter().map(|&i| propagated.values[i]).collect();
    let split = gmm_split_with(&values, &params.gmm)?;
    let in_region: Vec<bool> = (0..n)
        .map(|i| adj.present[i] && split.in_region(propagated.values[i]))
        .collect();
    let mut regions = Vec::new();
    for comp in components(&adj, &in_region) {
        if comp.len() < params.min_size.max(1) {
            continue;
        }
        let k = comp.len() as f64;
        let score = comp.iter().map(|&i| propagated.values[i]).sum::<f64>() / k;
        let mut centroid = [0.0; 3];
        for &i in &comp {
            for (c, p) in centroid.iter_mut().zip(place_stats[i].position) {
                *c += p;
            }
        }
        centroid.iter_mut().for_each(|c| *c /= k);
        check_finite("region centroid (place positions)", &centroid)?;
        regions.push(Region {
            places: comp.into_iter().map(|i| graph.from_index(i)).collect(),
            score,
            centroid,
        });
    }
    regions.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(QueryOutcome {
        regions,
        scores,
        propagated,
        split,
    })
}

/// Connected components of the nodes with `keep[i]`, each sorted, ordered by smallest index.
pub(crate) fn components(adj: &Adjacency, keep: &[bool]) -> Vec<Vec<usize>> {
    let n = adj.bound();
    let mut seen = vec![false; n];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for s in 0..n {
        if !keep[s] || seen[s] {
            continue;
        }
        seen[s] = true;
        stack.push(s);
        let mut comp = Vec::new();
        while let Some(i) = stack.pop() {
            comp.push(i);
            for &j in adj.neighbors(i) {
                if keep[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        comp.sort_unstable();
        out.push(comp);
    }
    out
}
