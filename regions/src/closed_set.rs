//! Closed-set room partition for a fixed vocabulary (paper Sec. IV-C, the HOV-SG adaptation).
//!
//! 1. Per category `c` with unit embedding `q_c`: scores `s_ic = kappa_i <mu_i, q_c>`, propagated
//!    exactly as in a region query ([`crate::propagate()`]), giving `x_ic`; under the default
//!    [`Scoring::ConfidenceWeighted`] divided by the propagated confidence `(P kappa)_i` (a
//!    kappa-weighted mean cosine, see [`Scoring`]; on the sim apartment with MiniLM labels the
//!    filled-floor precision/recall of seeds 0, 1, 2 go from 0.82/0.74, 0.89/0.78, 0.86/0.68
//!    with the literal `x = P s` to 0.80/0.80, 0.90/0.78, 0.85/0.77).
//! 2. Per-category normalization (z-score over the observed places, `kappa_i > 0`):
//!    `z_ic = (x_ic - mean_c) / std_c` (`z = 0` where `std_c = 0`), so that a category that
//!    attracts every embedding does not suppress the others.
//! 3. Each observed place takes `argmax_c z_ic`; places without observations (`kappa = 0`) take
//!    the label of the nearest labelled place by multi-source BFS on the graph (queue seeded in
//!    index order), so labels cover every place; a component with no observed place keeps its own
//!    `argmax_c z_ic`.
//! 4. Louvain ([`crate::louvain()`]) on the places graph with edge weights
//!    `w_ij = exp(-|z_i - z_j|^2 / (2 sigma^2))`, `sigma^2` = the median of `|z_i - z_j|^2` over
//!    the edges (weights 1 if that median is 0): adjacent places that score the categories alike are
//!    tightly bound.
//! 5. Each community is labelled by its best category: `argmax_c` of the mean `z_ic` over its
//!    observed places (over all its places if none is observed).
//! 6. Rooms = connected components of places with the same final label, so fragments of one room
//!    that Louvain split (it splits large uniform patches) and that got the same category are
//!    combined back (the paper: "combines a fragmented room with the same category back into one").
//! 7. Rooms with fewer than [`PartitionParams::min_room_size`] places are merged into the adjacent
//!    room they share the most edges with (pockets of a neighbour's label at room borders, which
//!    the camera-room labelling of views produces; a graph component with no neighbour stays).
//! 8. Optional, with the keyframes that observed each place ([`join_covisible_rooms`]): rooms of
//!    one category that share no graph edge but were seen from the same keyframes are joined
//!    (floor behind a bed or between furniture falls into its own graph component; a camera sees
//!    both parts, but not through a wall). On the demo's seed 1 this joins the two parts of a
//!    bedroom (57 + 18 places): room recall 0.827 -> 0.873, precision 0.948 -> 0.929 (two pure
//!    fragments fewer in the mean).
//! 9. Optional, with place positions, graph components and a line-of-sight test
//!    ([`join_visible_rooms`]): rooms of one category in different graph components are joined
//!    when two of their places at most 2.5 m apart see each other (no wall between them): floor
//!    cut off by furniture that the cameras saw only from its own side. On the demo (seeds 0 / 1
//!    / 2, after step 8) 1 / 1 / 2 joins: room recall 0.898 / 0.873 / 0.835 -> 0.910 / 0.913 /
//!    0.897, precision 0.935 / 0.929 / 0.928 -> 0.926 / 0.921 / 0.908.
//!
//! For the HOV-SG metrics, whose ground-truth rooms are dense wall-bounded floor masks, cover the
//! mask with [`crate::metrics::fill_floor`] (the paper's adaptation (b)): the places graph alone
//! covers only traversable floor, which caps recall at about 0.70 on the sim apartment even for a
//! partition that gives every place its true room (0.95 with the fill).

use std::collections::VecDeque;

use petgraph::visit::{
    GraphProp, IntoEdgeReferences, IntoNeighbors, IntoNodeIdentifiers, NodeIndexable,
};

use crate::csr::{Adjacency, WeightedAdjacency};
use crate::error::RegionsError;
use crate::louvain::louvain_adj;
use crate::propagate::{PropagationParams, check_kappas, dot, normalized_query, propagate_adj};
use crate::query::{PlaceStat, Scoring};

/// Settings of the closed-set partition.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PartitionParams {
    /// Propagation of each category's scores.
    pub propagation: PropagationParams,
    /// Louvain resolution (default 1).
    pub resolution: f64,
    /// Louvain seed.
    pub seed: u64,
    /// What each category's normalization starts from (default
    /// [`Scoring::ConfidenceWeighted`], as in region queries; see [`Scoring`]).
    pub scoring: Scoring,
    /// Rooms (step 6) with fewer places than this are merged into the adjacent room they share
    /// the most graph edges with (step 7; default [`DEFAULT_MIN_ROOM_SIZE`], 0 or 1 = off).
    pub min_room_size: usize,
}

/// Default [`PartitionParams::min_room_size`]: 16 places of 0.5 m tiles, 4 m^2, about the
/// smallest room a floor plan has (a toilet, a closet); smaller same-label pockets are the views
/// into a neighbouring room that the camera-room labelling of keyframes leaves at room borders.
pub const DEFAULT_MIN_ROOM_SIZE: usize = 16;

impl Default for PartitionParams {
    fn default() -> Self {
        Self {
            propagation: PropagationParams::default(),
            resolution: 1.0,
            seed: 0,
            scoring: Scoring::default(),
            min_room_size: DEFAULT_MIN_ROOM_SIZE,
        }
    }
}

/// The closed-set partition. All per-place vectors are indexed by `to_index` (holes hold
/// [`crate::louvain::NO_COMMUNITY`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Partition {
    /// Final category of each place (its community's category).
    pub labels: Vec<usize>,
    /// Louvain community of each place.
    pub communities: Vec<usize>,
    /// Category of each community.
    pub community_category: Vec<usize>,
    /// Per-place best category after BFS fill (step 3), before Louvain.
    pub initial_labels: Vec<usize>,
    /// Normalized scores `z`, row-major `node_bound x categories`.
    pub normalized: Vec<f64>,
    /// The rooms (step 6), in order of their smallest place index.
    pub rooms: Vec<Room>,
}

/// One room of the partition.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Room {
    /// Its category (index into the vocabulary).
    pub category: usize,
    /// Its places (`to_index`, increasing).
    pub places: Vec<usize>,
}

/// Partition the places graph into rooms of a fixed vocabulary (see the module docs).
pub fn closed_set_partition<G>(
    graph: G,
    place_stats: &[PlaceStat],
    categories: &[Vec<f32>],
    params: &PartitionParams,
) -> Result<Partition, RegionsError>
where
    G: IntoNodeIdentifiers + IntoNeighbors + IntoEdgeReferences + NodeIndexable + GraphProp,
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
    if categories.is_empty() {
        return Err(RegionsError::Empty { what: "categories" });
    }
    let present: Vec<usize> = (0..n).filter(|&i| adj.present[i]).collect();
    if present.is_empty() {
        return Err(RegionsError::Empty { what: "graph" });
    }
    let dim = categories[0].len();
    let queries = categories
        .iter()
        .map(|q| normalized_query(q, dim))
        .collect::<Result<Vec<_>, _>>()?;
    let mut kappas = vec![0.0; n];
    for &i in &present {
        if place_stats[i].mean.len() != dim {
            return Err(RegionsError::LengthMismatch {
                what: "place mean (category dimension)",
                expected: dim,
                got: place_stats[i].mean.len(),
            });
        }
        kappas[i] = place_stats[i].kappa;
    }
    check_kappas(&kappas)?;
    let k = categories.len();
    let observed: Vec<bool> = (0..n).map(|i| adj.present[i] && kappas[i] > 0.0).collect();
    let any_observed = observed.iter().any(|&o| o);
    // Steps 1-2.
    let mut z = vec![0.0; n * k];
    let pk = match params.scoring {
        Scoring::Kappa => None,
        Scoring::ConfidenceWeighted => {
            Some(propagate_adj(&adj, &kappas, &kappas, &params.propagation)?.values)
        }
    };
    for (c, q) in queries.iter().enumerate() {
        let mut s = vec![0.0; n];
        for &i in &present {
            s[i] = kappas[i] * f64::from(dot(&place_stats[i].mean, q));
        }
        let mut x = propagate_adj(&adj, &s, &kappas, &params.propagation)?.values;
        if let Some(pk) = &pk {
            for &i in &present {
                x[i] = if pk[i] > 0.0 { x[i] / pk[i] } else { 0.0 };
            }
        }
        let basis: Vec<usize> = present
            .iter()
            .copied()
            .filter(|&i| observed[i] || !any_observed)
            .collect();
        let mean = basis.iter().map(|&i| x[i]).sum::<f64>() / basis.len() as f64;
        let var = basis.iter().map(|&i| (x[i] - mean).powi(2)).sum::<f64>() / basis.len() as f64;
        let sd = var.sqrt();
        for &i in &present {
            z[i * k + c] = if sd > 0.0 { (x[i] - mean) / sd } else { 0.0 };
        }
    }
    let argmax = |row: &[f64]| {
        row.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .map_or(0, |(c, _)| c)
    };
    // Step 3.
    const NONE: usize = usize::MAX;
    let mut initial = vec![NONE; n];
    let mut queue = VecDeque::new();
    for &i in &present {
        if observed[i] {
            initial[i] = argmax(&z[i * k..(i + 1) * k]);
            queue.push_back(i);
        }
    }
    while let Some(i) = queue.pop_front() {
        for &j in adj.neighbors(i) {
            if adj.present[j] && initial[j] == NONE {
                initial[j] = initial[i];
                queue.push_back(j);
            }
        }
    }
    for &i in &present {
        if initial[i] == NONE {
            initial[i] = argmax(&z[i * k..(i + 1) * k]);
        }
    }
    // Step 4.
    let mut edges = Vec::new();
    for &i in &present {
        for &j in adj.neighbors(i) {
            if j > i {
                let d2: f64 = (0..k).map(|c| (z[i * k + c] - z[j * k + c]).powi(2)).sum();
                edges.push((i, j, d2));
            }
        }
    }
    let sigma2 = crate::propagate::median(edges.iter().map(|e| e.2).collect());
    for e in edges.iter_mut() {
        e.2 = if sigma2 > 0.0 {
            (-e.2 / (2.0 * sigma2)).exp()
        } else {
            1.0
        };
    }
    let wadj = WeightedAdjacency::from_edges(adj.present.clone(), &edges, vec![0.0; n]);
    crate::error::check_non_negative("resolution", params.resolution)?;
    let communities = louvain_adj(&wadj, params.resolution, params.seed);
    // Step 5.
    let ncomm = present
        .iter()
        .map(|&i| communities[i] + 1)
        .max()
        .unwrap_or(0);
    let mut sums = vec![0.0; ncomm * k];
    let mut counts = vec![0usize; ncomm];
    let mut sums_all = vec![0.0; ncomm * k];
    for &i in &present {
        let c = communities[i];
        for cat in 0..k {
            sums_all[c * k + cat] += z[i * k + cat];
            if observed[i] {
                sums[c * k + cat] += z[i * k + cat];
            }
        }
        counts[c] += usize::from(observed[i]);
    }
    let community_category: Vec<usize> = (0..ncomm)
        .map(|c| {
            let row = if counts[c] > 0 {
                &sums[c * k..(c + 1) * k]
            } else {
                &sums_all[c * k..(c + 1) * k]
            };
            argmax(row)
        })
        .collect();
    let labels: Vec<usize> = (0..n)
        .map(|i| {
            if adj.present[i] {
                community_category[communities[i]]
            } else {
                NONE
            }
        })
        .collect();
    // Step 6.
    let mut rooms = Vec::new();
    let mut seen = vec![false; n];
    for &s in &present {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        let mut stack = vec![s];
        let mut places = Vec::new();
        while let Some(i) = stack.pop() {
            places.push(i);
            for &j in adj.neighbors(i) {
                if adj.present[j] && !seen[j] && labels[j] == labels[s] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        places.sort_unstable();
        rooms.push(Room {
            category: labels[s],
            places,
        });
    }
    // Step 7.
    let mut labels = labels;
    let rooms = absorb_small_rooms(&adj, rooms, &mut labels, params.min_room_size);
    Ok(Partition {
        rooms,
        labels,
        communities,
        community_category,
        initial_labels: initial,
        normalized: z,
    })
}

/// Step 7: merge each room smaller than `min_size` into the adjacent room it shares the most edges
/// with (ties: the larger room, then the lower index), smallest rooms first, until none is left or
/// a small room has no neighbour (an isolated graph component stays as it is). The merged places
/// take the receiving room's category. Rooms keep the order of their smallest place index.
fn absorb_small_rooms(
    adj: &Adjacency,
    mut rooms: Vec<Room>,
    labels: &mut [usize],
    min_size: usize,
) -> Vec<Room> {
    const NONE: usize = usize::MAX;
    let n = adj.bound();
    let mut room_of = vec![NONE; n];
    for (r, room) in rooms.iter().enumerate() {
        for &i in &room.places {
            room_of[i] = r;
        }
    }
    let mut alive: Vec<bool> = rooms.iter().map(|r| !r.places.is_empty()).collect();
    let mut stuck = vec![false; rooms.len()];
    loop {
        let small = (0..rooms.len())
            .filter(|&r| alive[r] && !stuck[r] && rooms[r].places.len() < min_size)
            .min_by_key(|&r| (rooms[r].places.len(), r));
        let Some(r) = small else { break };
        let mut shared: std::collections::BTreeMap<usize, usize> = Default::default();
        for &i in &rooms[r].places {
            for &j in adj.neighbors(i) {
                let o = room_of[j];
                if o != NONE && o != r {
                    *shared.entry(o).or_default() += 1;
                }
            }
        }
        let Some(target) = shared
            .iter()
            .max_by(|a, b| {
                a.1.cmp(b.1)
                    .then(rooms[*a.0].places.len().cmp(&rooms[*b.0].places.len()))
                    .then(b.0.cmp(a.0))
            })
            .map(|(&o, _)| o)
        else {
            stuck[r] = true;
            continue;
        };
        let moved = std::mem::take(&mut rooms[r].places);
        let cat = rooms[target].category;
        for &i in &moved {
            room_of[i] = target;
            labels[i] = cat;
        }
        rooms[target].places.extend(moved);
        rooms[target].places.sort_unstable();
        alive[r] = false;
    }
    let mut out: Vec<Room> = rooms.into_iter().filter(|r| !r.places.is_empty()).collect();
    out.sort_by_key(|r| r.places[0]);
    out
}

/// Default `min_shared` of [`join_covisible_rooms`]: half of the smaller room's views.
pub const DEFAULT_COVISIBLE_SHARE: f64 = 0.5;

/// Step 8 (optional, needs the views of each place): joins rooms of one category that share no
/// graph edge but are seen from the same keyframes. Returns the number of joins.
///
/// Two rooms of one category are never adjacent after step 6, yet a room's floor can fall apart
/// into graph components: floor behind a bed or between furniture that no tile can reach. One
/// camera sees both parts, whereas it cannot see through a wall into another room. Rooms `A` and
/// `B` of one category are joined when the keyframes that observed them, `K_A` and `K_B` (unions
/// of their places' views), satisfy `|K_A n K_B| >= min_shared * min(|K_A|, |K_B|)`. Joins
/// chain (union-find), so a room can collect several fragments. Two rooms of one category that a
/// camera sees together through doors only share the few views from the door, a small part of
/// either room's views.
///
/// `views[i]` lists the keyframes (any ids) that observed place `i` (`to_index`, as the
/// partition). Rooms keep the order of their smallest place index; the place labels do not change.
///
/// # Errors
/// [`RegionsError::LengthMismatch`] when `views` is shorter than the partition's place range;
/// [`RegionsError::InvalidParameter`] when `min_shared` is not in `(0, 1]`.
pub fn join_covisible_rooms(
    partition: &mut Partition,
    views: &[Vec<u64>],
    min_shared: f64,
) -> Result<usize, RegionsError> {
    if !(min_shared > 0.0 && min_shared <= 1.0) {
        return Err(RegionsError::InvalidParameter {
            name: "min_shared",
            value: min_shared,
            why: "must be in (0, 1]",
        });
    }
    let needed = place_bound(partition);
    if views.len() < needed {
        return Err(RegionsError::LengthMismatch {
            what: "views",
            expected: needed,
            got: views.len(),
        });
    }
    let sets: Vec<std::collections::BTreeSet<u64>> = partition
        .rooms
        .iter()
        .map(|r| {
            r.places
                .iter()
                .flat_map(|&i| views[i].iter().copied())
                .collect()
        })
        .collect();
    let m = partition.rooms.len();
    let mut parent: Vec<usize> = (0..m).collect();
    let mut joins = 0;
    for a in 0..m {
        for b in a + 1..m {
            if partition.rooms[a].category != partition.rooms[b].category {
                continue;
            }
            let small = sets[a].len().min(sets[b].len());
            if small == 0 {
                continue;
            }
            let shared = sets[a].intersection(&sets[b]).count();
            if shared as f64 >= min_shared * small as f64 && union(&mut parent, a, b) {
                joins += 1;
            }
        }
    }
    if joins > 0 {
        merge_rooms(partition, &mut parent);
    }
    Ok(joins)
}

/// One past the largest place index of the partition's rooms (0 without places).
fn place_bound(partition: &Partition) -> usize {
    partition
        .rooms
        .iter()
        .flat_map(|r| r.places.iter())
        .max()
        .map_or(0, |&i| i + 1)
}

/// Union-find root of `x`, with path halving.
fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// Joins union `a` and `b` (the smaller root wins); whether they were apart.
fn union(parent: &mut [usize], a: usize, b: usize) -> bool {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra == rb {
        return false;
    }
    parent[ra.max(rb)] = ra.min(rb);
    true
}

/// Replaces the rooms by the unions of `parent` (each with its root's category), places sorted,
/// rooms in the order of their smallest place.
fn merge_rooms(partition: &mut Partition, parent: &mut [usize]) {
    let m = partition.rooms.len();
    let mut merged: Vec<Room> = Vec::new();
    let mut slot = vec![usize::MAX; m];
    for r in 0..m {
        let root = find(parent, r);
        if slot[root] == usize::MAX {
            slot[root] = merged.len();
            merged.push(Room {
                category: partition.rooms[root].category,
                places: Vec::new(),
            });
        }
        merged[slot[root]]
            .places
            .extend_from_slice(&partition.rooms[r].places);
    }
    for room in &mut merged {
        room.places.sort_unstable();
    }
    merged.sort_by_key(|r| r.places.first().copied().unwrap_or(usize::MAX));
    partition.rooms = merged;
}

/// Default `max_gap` of [`join_visible_rooms`]: 2.5 m, the width of a double bed (1.6 m to 2 m)
/// plus a tile on each side.
pub const DEFAULT_VISIBLE_GAP: f64 = 2.5;

/// Place pairs [`join_visible_rooms`] asks `sees` about per pair of rooms, nearest first.
const VISIBLE_TRIES: usize = 32;

/// Step 9 (optional, needs place positions, graph components and a line-of-sight test): joins
/// rooms of one category that lie in *different components* of the places graph when a place of
/// one and a place of the other, at most `max_gap` apart, see each other (`sees(i, j)`, e.g.
/// `places::PlacesLayer::line_of_sight` between their centres: no wall between them). Returns
/// the number of joins.
///
/// Floor cut off by furniture (a bed across a room, the floor between a bed and the wall) forms
/// its own graph components, and the cameras that saw it may have seen nothing else of the room
/// ([`join_covisible_rooms`] then cannot join it); across the furniture, the two floors see each
/// other. Rooms of one component (two bedrooms off one corridor) never end up in one room: the
/// graph already tells them apart, so a join needs the two sides' components to be disjoint,
/// counting the rooms each side already joined. Up to 32 pairs per pair of rooms are tried,
/// nearest first. Joins chain (union-find).
///
/// `positions[i]` and `components[i]` are the centre and the graph component of place `i`
/// (`to_index`, as the partition).
///
/// # Errors
/// [`RegionsError::LengthMismatch`] when `positions` or `components` is shorter than the
/// partition's place range; [`RegionsError::InvalidParameter`] when `max_gap` is not finite and
/// positive.
pub fn join_visible_rooms(
    partition: &mut Partition,
    positions: &[[f64; 3]],
    components: &[usize],
    max_gap: f64,
    mut sees: impl FnMut(usize, usize) -> bool,
) -> Result<usize, RegionsError> {
    crate::error::check_positive("max_gap", max_gap)?;
    let needed = place_bound(partition);
    for (what, got) in [
        ("positions", positions.len()),
        ("components", components.len()),
    ] {
        if got < needed {
            return Err(RegionsError::LengthMismatch {
                what,
                expected: needed,
                got,
            });
        }
    }
    // the components of each union, kept at its root
    let mut comps: Vec<std::collections::BTreeSet<usize>> = partition
        .rooms
        .iter()
        .map(|r| r.places.iter().map(|&i| components[i]).collect())
        .collect();
    let m = partition.rooms.len();
    let mut parent: Vec<usize> = (0..m).collect();
    let g2 = max_gap * max_gap;
    let mut joins = 0;
    for a in 0..m {
        for b in a + 1..m {
            let (room_a, room_b) = (&partition.rooms[a], &partition.rooms[b]);
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if room_a.category != room_b.category || ra == rb || !comps[ra].is_disjoint(&comps[rb])
            {
                continue;
            }
            let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
            for &i in &room_a.places {
                for &j in &room_b.places {
                    let (p, q) = (positions[i], positions[j]);
                    let d2 = (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
                    if d2 <= g2 {
                        pairs.push((d2, i, j));
                    }
                }
            }
            pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
            if pairs
                .iter()
                .take(VISIBLE_TRIES)
                .any(|&(_, i, j)| sees(i, j))
                && union(&mut parent, a, b)
            {
                let (keep, gone) = (ra.min(rb), ra.max(rb));
                let moved = std::mem::take(&mut comps[gone]);
                comps[keep].extend(moved);
                joins += 1;
            }
        }
    }
    if joins > 0 {
        merge_rooms(partition, &mut parent);
    }
    Ok(joins)
}
