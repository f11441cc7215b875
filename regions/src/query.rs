//! The open-vocabulary region query: score, propagate, split, connected components (Sec. III-D).

use std::borrow::Cow;

use petgraph::visit::{GraphProp, IntoNeighbors, IntoNodeIdentifiers, NodeIndexable};

use crate::csr::Adjacency;
use crate::error::{RegionsError, check_finite};
use crate::gmm::{GmmParams, Split, gmm_split_with};
use crate::propagate::{
    Propagated, PropagationParams, check_kappas, dot, normalized_query, propagate_adj,
    propagate_from_adj,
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

/// Default [`Params::max_region_fraction`]: an upper mixture component holding more than half of
/// the places is split again.
pub const DEFAULT_MAX_REGION_FRACTION: f64 = 0.5;
/// Most nested splits [`query`] runs (the first split included).
pub const MAX_SPLIT_DEPTH: usize = 4;

/// What the split of a query operates on.
///
/// The paper scores `s_i = kappa_i <mu_i, q>` and splits its propagation `x = P s`. A regularized
/// vMF fitted to `n` agreeing views has `kappa ~ d (n + 1) / 2` (crate `vmf`), so `kappa` mostly
/// counts views: on the sim apartment with MiniLM embeddings it spans 530..2950 within one room
/// while `<mu_i, q>` spans 0.6..0.9 across rooms, and the product ranks a often-seen place with a
/// poor match above a rarely seen place with a good one (e.g. kitchen places above bathroom
/// places for "bathroom"). [`Scoring::ConfidenceWeighted`] divides by the propagated confidence:
/// `v_i = (P s)_i / (P kappa)_i`, with the same propagation operator `P` (same `alpha_i`). Since
/// `P` is linear with non-negative weights, `v_i` is a weighted mean of the cosines
/// `<mu_j, q>` with weights `kappa_j` times the propagation kernel from `j` to `i`: confident places
/// still dominate their neighbourhood and under-observed or boundary places still contribute
/// proportionally less (the paper's intent), but the absolute view count no longer shifts the value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Scoring {
    /// `v = P s / P kappa` (default; see the type docs).
    #[default]
    ConfidenceWeighted,
    /// `v = P s`, the paper's literal quantity.
    Kappa,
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
    /// What is split (default [`Scoring::ConfidenceWeighted`]).
    pub scoring: Scoring,
    /// Nested split: while the upper component holds more than this fraction of the informed
    /// places, fit the two-component mixture again on the upper component's values only (at most
    /// [`MAX_SPLIT_DEPTH`] fits). A 1-D two-component mixture picks the strongest bimodality of
    /// the scores, which for a room query is often indoor vs outdoor (outdoor views match no room
    /// name: on the sim apartment "patio" places score 0.35..0.6 for every indoor room against
    /// 0.6..0.9 indoors), so the first split returns every indoor room; the nested split then
    /// separates the queried room inside the upper mode. `1.0` = the paper's single split.
    /// Default [`DEFAULT_MAX_REGION_FRACTION`].
    pub max_region_fraction: f64,
}

impl Params {
    /// Checks every setting: the propagation's ([`PropagationParams::validate`]), the split's
    /// ([`GmmParams::validate`]) and `max_region_fraction` in `(0, 1]`. Every query checks them.
    ///
    /// # Errors
    /// [`RegionsError::InvalidParameter`] naming the first setting out of range.
    pub fn validate(&self) -> Result<(), RegionsError> {
        self.propagation.validate()?;
        self.gmm.validate()?;
        if !(self.max_region_fraction > 0.0 && self.max_region_fraction <= 1.0) {
            return Err(RegionsError::InvalidParameter {
                name: "max_region_fraction",
                value: self.max_region_fraction,
                why: "must be in (0, 1]",
            });
        }
        Ok(())
    }
}

impl Default for Params {
    fn default() -> Self {
        Self {
            propagation: PropagationParams::default(),
            gmm: GmmParams::default(),
            min_size: DEFAULT_MIN_SIZE,
            scoring: Scoring::default(),
            max_region_fraction: DEFAULT_MAX_REGION_FRACTION,
        }
    }
}

/// One region: a connected set of in-region places.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Region<N> {
    /// The places, in increasing index order.
    pub places: Vec<N>,
    /// Mean of the split values of its places ([`QueryOutcome::values`]: the confidence-weighted
    /// cosine by default, the propagated score under [`Scoring::Kappa`]).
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
    /// Propagated scores `P s`.
    pub propagated: Propagated,
    /// The values that were split (indexed by `to_index`): `P s` under [`Scoring::Kappa`],
    /// `P s / P kappa` under [`Scoring::ConfidenceWeighted`] (0 where `P kappa = 0`: a component
    /// without any observed place, which is never in region).
    pub values: Vec<f64>,
    /// The last (innermost) split of the values; in region = `values >= split.threshold`.
    pub split: Split,
    /// Mixture fits run (1 = the paper's single split; more when the nested split applied).
    pub split_depth: usize,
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
    RegionIndex::unprepared(graph, Cow::Borrowed(place_stats), params)?.once(query_embedding)
}

/// `P kappa` under [`Scoring::ConfidenceWeighted`] (`None` under [`Scoring::Kappa`]).
fn confidence_of(
    adj: &Adjacency,
    kappas: &[f64],
    params: &Params,
) -> Result<Option<Vec<f64>>, RegionsError> {
    Ok(if params.scoring == Scoring::ConfidenceWeighted {
        Some(propagate_adj(adj, kappas, kappas, &params.propagation)?.values)
    } else {
        None
    })
}

/// [`RegionIndex::score`] of the places of `adj` (checked: `stats` has `adj.bound()` entries,
/// the present ones of dimension `dim`).
fn score_places(
    adj: &Adjacency,
    stats: &[PlaceStat],
    kappas: &[f64],
    dim: usize,
    query_embedding: &[f32],
) -> Result<Scored, RegionsError> {
    if query_embedding.len() != dim {
        return Err(RegionsError::LengthMismatch {
            what: "place mean (query dimension)",
            expected: query_embedding.len(),
            got: dim,
        });
    }
    let q = normalized_query(query_embedding, dim)?;
    let mut cosines = vec![0.0; adj.bound()];
    for_each_chunk(&mut cosines, SCORE_CHUNK, |start, chunk| {
        for (k, c) in chunk.iter_mut().enumerate() {
            let i = start + k;
            if adj.present[i] {
                *c = f64::from(dot(&stats[i].mean, &q));
            }
        }
    });
    let scores: Vec<f64> = cosines.iter().zip(kappas).map(|(c, k)| k * c).collect();
    check_finite("scores", &scores)?;
    Ok(Scored { scores, cosines })
}

/// Raw scores and cosines of one query (see [`RegionIndex::score`]).
struct Scored {
    scores: Vec<f64>,
    cosines: Vec<f64>,
}

/// Places per scoring task (about 1 MB of 512-d means: large enough that a task costs far more
/// than its scheduling, small enough to balance two to a few dozen cores).
const SCORE_CHUNK: usize = 512;

/// `f(start, chunk)` on consecutive chunks of `out` of `size` elements, in parallel with the
/// `rayon` feature.
fn for_each_chunk<T: Send>(out: &mut [T], size: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    #[cfg(feature = "rayon")]
    {
        use rayon::prelude::*;
        out.par_chunks_mut(size)
            .enumerate()
            .for_each(|(c, chunk)| f(c * size, chunk));
    }
    #[cfg(not(feature = "rayon"))]
    for (c, chunk) in out.chunks_mut(size).enumerate() {
        f(c * size, chunk);
    }
}

/// `(a(), b())`, on two rayon tasks with the `rayon` feature.
fn join<A: Send, B: Send>(a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    #[cfg(feature = "rayon")]
    {
        rayon::join(a, b)
    }
    #[cfg(not(feature = "rayon"))]
    {
        (a(), b())
    }
}

/// A places graph and its statistics prepared for many region queries.
///
/// Everything that does not depend on the query is done once in [`RegionIndex::new`]: the
/// compressed adjacency, the checks of the statistics, and under [`Scoring::ConfidenceWeighted`]
/// the propagated confidence `P kappa`. [`RegionIndex::query`] then scores, propagates `s` alone
/// (started from `(P kappa) c`, `c` the cosines, which is the fixed point wherever the cosines are
/// locally constant), splits and extracts components. [`query`] builds an index and queries it
/// once (propagating `P kappa` while it scores the places, on two rayon tasks with the `rayon`
/// feature), so both give the same results, bit for bit.
///
/// The index borrows the statistics ([`RegionIndex::new`]) or owns them
/// ([`RegionIndex::new_owned`], for a holder that outlives the caller's copy, such as a scene
/// answering an agent's queries): rebuild it when the places graph or the statistics change.
///
/// ```
/// use petgraph::graph::UnGraph;
/// use regions::{PlaceStat, Params, RegionIndex, query};
/// let g = UnGraph::<(), ()>::from_edges((0..7u32).map(|i| (i, i + 1)));
/// let stats: Vec<PlaceStat> = (0..8)
///     .map(|i| {
///         let mean = if i < 4 { vec![1.0, 0.0] } else { vec![0.0, 1.0] };
///         PlaceStat::new(mean, 20.0, [i as f64 * 0.5, 0.0, 0.0])
///     })
///     .collect();
/// let index = RegionIndex::new(&g, &stats, &Params::default())?;
/// for q in [[1.0, 0.0], [0.0, 1.0]] {
///     assert_eq!(index.query(&q)?, query(&g, &stats, &q, &Params::default())?);
/// }
/// # Ok::<(), regions::RegionsError>(())
/// ```
#[derive(Debug, Clone)]
pub struct RegionIndex<'a, N> {
    adj: Adjacency,
    /// Node id of every index (holes included; never returned for them).
    ids: Vec<N>,
    stats: Cow<'a, [PlaceStat]>,
    present: Vec<usize>,
    kappas: Vec<f64>,
    dim: usize,
    params: Params,
    /// `P kappa` (under [`Scoring::ConfidenceWeighted`], when prepared).
    confidence: Option<Vec<f64>>,
}

impl<'a, N: Copy> RegionIndex<'a, N> {
    /// Prepares `graph` and `place_stats` (indexed by `to_index`, length `node_bound()`) for
    /// queries with `params`. Errors: a length mismatch, an empty graph, means of different
    /// lengths, a negative or non-finite kappa, an invalid parameter.
    pub fn new<G>(
        graph: G,
        place_stats: &'a [PlaceStat],
        params: &Params,
    ) -> Result<Self, RegionsError>
    where
        G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable<NodeId = N> + GraphProp,
    {
        Self::prepared(graph, Cow::Borrowed(place_stats), params)
    }

    /// [`RegionIndex::new`] owning `place_stats`.
    pub fn new_owned<G>(
        graph: G,
        place_stats: Vec<PlaceStat>,
        params: &Params,
    ) -> Result<RegionIndex<'static, N>, RegionsError>
    where
        G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable<NodeId = N> + GraphProp,
    {
        RegionIndex::prepared(graph, Cow::Owned(place_stats), params)
    }

    /// [`RegionIndex::unprepared`] with `P kappa`.
    fn prepared<G>(
        graph: G,
        place_stats: Cow<'a, [PlaceStat]>,
        params: &Params,
    ) -> Result<Self, RegionsError>
    where
        G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable<NodeId = N> + GraphProp,
    {
        let mut index = Self::unprepared(graph, place_stats, params)?;
        index.confidence = confidence_of(&index.adj, &index.kappas, &index.params)?;
        Ok(index)
    }

    /// The checked adjacency and statistics, without `P kappa` (see [`confidence_of`]).
    fn unprepared<G>(
        graph: G,
        place_stats: Cow<'a, [PlaceStat]>,
        params: &Params,
    ) -> Result<Self, RegionsError>
    where
        G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable<NodeId = N> + GraphProp,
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
        let Some(&first) = present.first() else {
            return Err(RegionsError::Empty { what: "graph" });
        };
        params.validate()?;
        let dim = place_stats[first].mean.len();
        let mut kappas = vec![0.0; n];
        for &i in &present {
            let p = &place_stats[i];
            if p.mean.len() != dim {
                return Err(RegionsError::LengthMismatch {
                    what: "place mean (dimension of the first place)",
                    expected: dim,
                    got: p.mean.len(),
                });
            }
            kappas[i] = p.kappa;
        }
        check_kappas(&kappas)?;
        let ids = (0..n).map(|i| graph.from_index(i)).collect();
        Ok(Self {
            adj,
            ids,
            stats: place_stats,
            present,
            kappas,
            dim,
            params: *params,
            confidence: None,
        })
    }

    /// The one-shot [`query_detailed`]: prepares the index and answers one query, propagating
    /// the confidences (which do not depend on the query) while the places are scored (which does
    /// not depend on the propagation), on two rayon tasks.
    fn once(mut self, query_embedding: &[f32]) -> Result<QueryOutcome<N>, RegionsError> {
        let (adj, kappas, params) = (&self.adj, &self.kappas, &self.params);
        let (stats, dim) = (&*self.stats, self.dim);
        let (confidence, scored) = join(
            || confidence_of(adj, kappas, params),
            || score_places(adj, stats, kappas, dim, query_embedding),
        );
        self.confidence = confidence?;
        self.finish(scored?)
    }

    /// The settings the index was prepared with.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Number of places (nodes of the graph).
    pub fn len(&self) -> usize {
        self.present.len()
    }

    /// Whether the graph has no place (never: [`RegionIndex::new`] rejects an empty graph).
    pub fn is_empty(&self) -> bool {
        self.present.is_empty()
    }

    /// The regions of a query (see [`query`]).
    pub fn query(&self, query_embedding: &[f32]) -> Result<Vec<Region<N>>, RegionsError> {
        self.query_detailed(query_embedding).map(|o| o.regions)
    }

    /// [`RegionIndex::query`] with the intermediate scores and the split (see [`query_detailed`]).
    pub fn query_detailed(&self, query_embedding: &[f32]) -> Result<QueryOutcome<N>, RegionsError> {
        self.finish(self.score(query_embedding)?)
    }

    /// The raw scores `s_i = kappa_i c_i` and the cosines `c_i = <mu_i, q>` (holes hold 0).
    ///
    /// With the `rayon` feature the places are scored in chunks on rayon's pool: reading the
    /// means (`n d` floats, 20 MB for 10,000 places at d = 512) bounds the query, and two cores
    /// read them twice as fast as one. Each value is the same `f32` dot product either way.
    fn score(&self, query_embedding: &[f32]) -> Result<Scored, RegionsError> {
        score_places(
            &self.adj,
            &self.stats,
            &self.kappas,
            self.dim,
            query_embedding,
        )
    }

    /// Propagation, split and components of scored places.
    fn finish(&self, scored: Scored) -> Result<QueryOutcome<N>, RegionsError> {
        let (adj, params, n) = (&self.adj, &self.params, self.adj.bound());
        let Scored { scores, cosines } = scored;
        let kappas = &self.kappas;
        let (propagated, pk) = match (params.scoring, &self.confidence) {
            (Scoring::ConfidenceWeighted, Some(pk)) => {
                // Warm start x0 = (P kappa) c: exact where the cosines c are constant over a
                // component (P is linear: P (kappa c) = c P kappa), so only the cosines' variation
                // is left to propagate (on the bench graph 15 sweeps become 10).
                let start: Vec<f64> = pk.iter().zip(&cosines).map(|(k, c)| k * c).collect();
                let ps = propagate_from_adj(adj, &scores, kappas, &params.propagation, &start)?;
                (ps, Some(pk.as_slice()))
            }
            _ => (
                propagate_adj(adj, &scores, kappas, &params.propagation)?,
                None,
            ),
        };
        let (values, informed) = match (params.scoring, pk) {
            (Scoring::ConfidenceWeighted, Some(pk)) => {
                let informed: Vec<bool> = (0..n).map(|i| adj.present[i] && pk[i] > 0.0).collect();
                let v = (0..n)
                    .map(|i| {
                        if informed[i] {
                            propagated.values[i] / pk[i]
                        } else {
                            0.0
                        }
                    })
                    .collect();
                (v, informed)
            }
            _ => (propagated.values.clone(), adj.present.clone()),
        };
        check_finite("split values", &values)?;
        let mut data: Vec<f64> = (0..n).filter(|&i| informed[i]).map(|i| values[i]).collect();
        if data.is_empty() {
            // No observed place anywhere: nothing can be in region.
            return Ok(QueryOutcome {
                regions: Vec::new(),
                split: gmm_split_with(&[0.0], &params.gmm)?,
                scores,
                propagated,
                values,
                split_depth: 0,
            });
        }
        let (split, split_depth) = nested_split(&mut data, params)?;
        let in_region: Vec<bool> = (0..n)
            .map(|i| informed[i] && split.in_region(values[i]))
            .collect();
        let mut regions = Vec::new();
        for comp in components(adj, &in_region) {
            if comp.len() < params.min_size.max(1) {
                continue;
            }
            let k = comp.len() as f64;
            let score = comp.iter().map(|&i| values[i]).sum::<f64>() / k;
            let mut centroid = [0.0; 3];
            for &i in &comp {
                for (c, p) in centroid.iter_mut().zip(self.stats[i].position) {
                    *c += p;
                }
            }
            centroid.iter_mut().for_each(|c| *c /= k);
            check_finite("region centroid (place positions)", &centroid)?;
            regions.push(Region {
                places: comp.into_iter().map(|i| self.ids[i]).collect(),
                score,
                centroid,
            });
        }
        regions.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(QueryOutcome {
            regions,
            scores,
            propagated,
            values,
            split,
            split_depth,
        })
    }
}

/// The nested split of [`Params::max_region_fraction`]: returns the innermost split and the number
/// of fits. `data` is consumed (reduced to the upper values of each level).
fn nested_split(data: &mut Vec<f64>, params: &Params) -> Result<(Split, usize), RegionsError> {
    let total = data.len() as f64;
    let mut split = gmm_split_with(data, &params.gmm)?;
    let mut depth = 1;
    while depth < MAX_SPLIT_DEPTH {
        data.retain(|&x| split.in_region(x));
        // Stop when the upper component is small enough, or too small to split meaningfully.
        if (data.len() as f64) <= params.max_region_fraction * total
            || data.len() < 2 * params.min_size.max(2)
        {
            break;
        }
        let inner = gmm_split_with(data, &params.gmm)?;
        if inner.kind != crate::gmm::SplitKind::TwoComponents {
            break;
        }
        split = inner;
        depth += 1;
    }
    Ok((split, depth))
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
