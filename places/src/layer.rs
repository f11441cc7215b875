//! The places layer: candidate tiles of all submaps, their spatial hash, and the places graph.

use std::collections::{BTreeSet, HashMap};

use nalgebra::{Matrix4, Point3, Unit, Vector3};
use petgraph::stable_graph::{NodeIndex, StableUnGraph};
use petgraph::visit::{EdgeRef, IntoEdgeReferences};
use serde::{Deserialize, Serialize};

use crate::plane::Plane;
use crate::tiles::{BlockedMap, LocalTile, Raster, tile_submap};
use crate::transform::{TileFrame, map_frame, validate};
use crate::{Params, Place, PlaceId, PlacesError, SubmapId, SubmapObservation, UpdateSummary};

/// The places graph: undirected, node weights [`Place`], edge weights the Euclidean distance between
/// the two centres (metres). Node indices stay valid while their place exists (`StableGraph`), so
/// petgraph algorithms (`dijkstra`, `connected_components`, BFS, ...) run on `&PlacesGraph` directly.
pub type PlacesGraph = StableUnGraph<Place, f64>;

/// One candidate tile (kept or pruned) of a submap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct TileRecord {
    pub local: LocalTile,
    pub world: TileFrame,
    pub node: Option<NodeIndex>,
}

/// One integrated submap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct SubmapRecord {
    pub id: SubmapId,
    pub world_from_submap: Matrix4<f64>,
    pub plane: Plane,
    pub scale: f64,
    pub tiles: Vec<TileRecord>,
    /// Obstacle evidence (submap frame) that edges must not cross.
    #[serde(default)]
    pub blocked: BlockedMap,
    /// `submap_from_world` (inverse of `world_from_submap`), for the blocked test.
    #[serde(skip)]
    pub submap_from_world: Option<Matrix4<f64>>,
    /// World-frame box holding every blocked cell ([`blocked_world_box`]); `None` when the submap
    /// has no obstacle evidence.
    #[serde(skip)]
    pub blocked_box: Option<WorldBox>,
}

/// An axis-aligned world box `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WorldBox {
    lo: Point3<f64>,
    hi: Point3<f64>,
}

impl WorldBox {
    fn contains(&self, p: &Point3<f64>) -> bool {
        self.within(p, 0.0)
    }

    /// Whether `p` lies within `margin` of the box along every axis.
    fn within(&self, p: &Point3<f64>, margin: f64) -> bool {
        (0..3).all(|k| p[k] >= self.lo[k] - margin && p[k] <= self.hi[k] + margin)
    }
}

/// The world box of a submap's blocked cells: each level's raster rectangle, over the height band
/// of the level (`(level -+ 1/2) level_spacing` along the normal), is a box in the submap frame; a
/// projective map whose `w` is positive at its eight corners keeps `w` positive inside (`w` is
/// affine), and maps it onto the convex hull of the mapped corners, so the corners' bounding box
/// holds every mapped point. Where `w` is not positive at a corner the box is unbounded (every
/// point is tested). `None` when no cell is blocked.
fn blocked_world_box(b: &BlockedMap, world_from_submap: &Matrix4<f64>) -> Option<WorldBox> {
    let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
    let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
    let mut any = false;
    for l in b.levels.iter().filter(|l| l.bits.iter().any(|&w| w != 0)) {
        any = true;
        for (ci, cj, ch) in (0..8).map(|k| (k & 1, (k >> 1) & 1, (k >> 2) & 1)) {
            let i = f64::from(l.i0) + if ci == 1 { f64::from(l.w) } else { 0.0 };
            let j = f64::from(l.j0) + if cj == 1 { f64::from(l.h) } else { 0.0 };
            let hh = (f64::from(l.level) + if ch == 1 { 0.5 } else { -0.5 }) * b.level_spacing;
            let x = b.origin + b.u * (i * b.cell) + b.v * (j * b.cell) + b.n * hh;
            let h = world_from_submap * x.to_homogeneous();
            let p = h.xyz() / h.w;
            if !(h.w > 0.0 && p.iter().all(|c| c.is_finite())) {
                return Some(WorldBox {
                    lo: Point3::from(Vector3::repeat(f64::NEG_INFINITY)),
                    hi: Point3::from(Vector3::repeat(f64::INFINITY)),
                });
            }
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    // Rounding of the mapped corners: pad by a relative 1e-9 (plus 1 nm).
    let pad = 1e-9 * (lo.coords.amax().max(hi.coords.amax())) + 1e-9;
    any.then(|| WorldBox {
        lo: lo - Vector3::repeat(pad),
        hi: hi + Vector3::repeat(pad),
    })
}

/// A candidate tile as seen from outside (for metrics and visualization).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateTile<'a> {
    /// Place id the tile has (or would have).
    pub id: PlaceId,
    /// World frame: centre, axes, normal. The footprint is `centre + a u + b v`, `|a|, |b| <= n / 2`.
    pub frame: &'a TileFrame,
    /// Whether the tile is a place (not pruned).
    pub kept: bool,
}

/// Packed tile reference `(submap order << 32) | tile index`; its order is the pruning priority.
type TileRef = u64;

fn pack(order: usize, tile: usize) -> TileRef {
    ((order as u64) << 32) | tile as u64
}
fn unpack(r: TileRef) -> (usize, usize) {
    ((r >> 32) as usize, (r & 0xffff_ffff) as usize)
}

/// A small multiplicative hasher for integer cell keys (SipHash is needlessly slow here; keys are not
/// attacker-controlled).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct CellHasher(u64);

impl std::hash::Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        // integer slices (the `[i64; 3]` keys) arrive here as bytes: mix them 8 at a time
        for chunk in bytes.chunks(8) {
            let mut b = [0u8; 8];
            b[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(b));
        }
    }
    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
    fn write_i64(&mut self, i: i64) {
        self.write_u64(i as u64);
    }
    fn write_usize(&mut self, i: usize) {
        self.write_u64(i as u64);
    }
}

type CellMap<V> = HashMap<[i64; 3], V, std::hash::BuildHasherDefault<CellHasher>>;

/// Uniform-grid hash of tile centres (world).
#[derive(Debug, Clone, Default)]
pub(crate) struct SpatialHash {
    cell: f64,
    map: CellMap<Vec<TileRef>>,
}

impl SpatialHash {
    fn new(cell: f64) -> Self {
        SpatialHash {
            cell,
            map: CellMap::default(),
        }
    }
    fn key(&self, p: &Point3<f64>) -> [i64; 3] {
        [
            (p.x / self.cell).floor() as i64,
            (p.y / self.cell).floor() as i64,
            (p.z / self.cell).floor() as i64,
        ]
    }
    fn insert(&mut self, p: &Point3<f64>, r: TileRef) {
        let k = self.key(p);
        self.map.entry(k).or_default().push(r);
    }
    /// Inserts keeping each cell's references in ascending order, so a query visits them in an
    /// order that does not depend on the history of insertions and removals.
    fn insert_sorted(&mut self, p: &Point3<f64>, r: TileRef) {
        let k = self.key(p);
        let v = self.map.entry(k).or_default();
        let pos = v.partition_point(|&x| x < r);
        v.insert(pos, r);
    }
    /// Removes `r` keeping the order of the rest (the counterpart of [`SpatialHash::insert_sorted`]).
    fn remove_sorted(&mut self, p: &Point3<f64>, r: TileRef) {
        let k = self.key(p);
        if let Some(v) = self.map.get_mut(&k) {
            if let Ok(pos) = v.binary_search(&r) {
                v.remove(pos);
            }
            if v.is_empty() {
                self.map.remove(&k);
            }
        }
    }
    fn remove(&mut self, p: &Point3<f64>, r: TileRef) {
        let k = self.key(p);
        if let Some(v) = self.map.get_mut(&k) {
            if let Some(pos) = v.iter().position(|&x| x == r) {
                v.swap_remove(pos);
            }
            if v.is_empty() {
                self.map.remove(&k);
            }
        }
    }
    /// Every reference in the cells that intersect the cube of half-side `radius` around `p`.
    fn query(&self, p: &Point3<f64>, radius: f64, mut f: impl FnMut(TileRef)) {
        let lo = self.key(&(p - Vector3::repeat(radius)));
        let hi = self.key(&(p + Vector3::repeat(radius)));
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    if let Some(v) = self.map.get(&[x, y, z]) {
                        for &r in v {
                            f(r);
                        }
                    }
                }
            }
        }
    }
    /// Every reference in the cells within `radius` (cube) of any of `points`, each cell visited once:
    /// the touched cells are deduplicated and dilated axis by axis (a cube dilation is separable),
    /// which is much cheaper than one cube query per point when the points are clustered.
    fn query_many(&self, points: &[Point3<f64>], radius: f64, mut f: impl FnMut(TileRef)) {
        let r = (radius / self.cell).ceil().max(0.0) as i64;
        let mut cells: std::collections::HashSet<
            [i64; 3],
            std::hash::BuildHasherDefault<CellHasher>,
        > = points.iter().map(|p| self.key(p)).collect();
        for axis in 0..3 {
            let base: Vec<[i64; 3]> = cells.iter().copied().collect();
            for c in base {
                for k in 1..=r {
                    for sgn in [-1, 1] {
                        let mut d = c;
                        d[axis] += sgn * k;
                        cells.insert(d);
                    }
                }
            }
        }
        for c in cells {
            if let Some(v) = self.map.get(&c) {
                for &r in v {
                    f(r);
                }
            }
        }
    }

    fn collect(&self, p: &Point3<f64>, radius: f64) -> Vec<TileRef> {
        let mut out = Vec::new();
        self.query(p, radius, |r| out.push(r));
        out
    }
}

/// The traversable places layer (paper Sec. III-C). See the crate docs for the method.
#[derive(Debug, Clone)]
pub struct PlacesLayer {
    pub(crate) params: Params,
    pub(crate) submaps: Vec<SubmapRecord>,
    pub(crate) order: HashMap<SubmapId, usize>,
    pub(crate) graph: PlacesGraph,
    /// Centres of every candidate tile (kept and pruned): edge support, pruning cascades.
    pub(crate) hash: SpatialHash,
    /// Centres of the kept tiles only (references sorted per cell): pruning tests, edge forming and
    /// nearest-place queries only look at places, and most candidates of overlapping submaps are
    /// pruned.
    pub(crate) kept: SpatialHash,
}

impl PlacesLayer {
    /// An empty layer.
    ///
    /// # Errors
    /// [`PlacesError::InvalidParams`] when `params` fails [`Params::validate`].
    pub fn new(params: Params) -> Result<Self, PlacesError> {
        params.validate()?;
        let cell = params.edge_factor * params.tile_size;
        Ok(PlacesLayer {
            params,
            submaps: Vec::new(),
            order: HashMap::new(),
            graph: PlacesGraph::default(),
            hash: SpatialHash::new(cell),
            kept: SpatialHash::new(cell),
        })
    }

    /// The settings.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The places graph (see [`PlacesGraph`]).
    pub fn graph(&self) -> &PlacesGraph {
        &self.graph
    }

    /// A compact copy of the graph (`petgraph::graph::UnGraph`, node indices `0..len`), for petgraph
    /// algorithms that need `NodeCompactIndexable` (e.g. `connected_components`), which a `StableGraph`
    /// does not implement. Node `i` of the copy is the `i`-th node of [`PlacesLayer::graph`] in index
    /// order; its weight carries the [`PlaceId`].
    pub fn compact_graph(&self) -> petgraph::graph::UnGraph<Place, f64> {
        let mut g = petgraph::graph::UnGraph::with_capacity(
            self.graph.node_count(),
            self.graph.edge_count(),
        );
        let mut map = HashMap::with_capacity(self.graph.node_count());
        for n in self.graph.node_indices() {
            map.insert(n, g.add_node(self.graph[n].clone()));
        }
        for e in self.graph.edge_references() {
            g.add_edge(map[&e.source()], map[&e.target()], *e.weight());
        }
        g
    }

    /// The connected component of every graph node, indexed by node index (`node_bound()` long):
    /// components are numbered from 0 in the order of their smallest node index; indices of
    /// removed nodes hold `usize::MAX`.
    pub fn components(&self) -> Vec<usize> {
        use petgraph::visit::NodeIndexable;
        let n = self.graph.node_bound();
        let mut uf = petgraph::unionfind::UnionFind::<usize>::new(n);
        for e in self.graph.edge_references() {
            uf.union(e.source().index(), e.target().index());
        }
        let mut label = vec![usize::MAX; n];
        let mut of_root: HashMap<usize, usize> = HashMap::new();
        for v in self.graph.node_indices() {
            let next = of_root.len();
            label[v.index()] = *of_root.entry(uf.find(v.index())).or_insert(next);
        }
        label
    }

    /// Whether the floor segment between world points `a` and `b` crosses no wall: no submap saw
    /// obstacle evidence at `(wall_min_height, overhang_max]` above the floor over a point of it
    /// ([`Params::wall_min_height`]; low furniture does not count). Each submap's end points are
    /// mapped into its frame (a projective map takes segments to segments) and the segment is
    /// sampled every half cell there, as the edge test samples the overhang evidence. Meant for
    /// points on the floor, such as place centres (the level of a sample is its height above the
    /// submap's ground plane). Non-finite points see nothing.
    pub fn line_of_sight(&self, a: &Point3<f64>, b: &Point3<f64>) -> bool {
        if !(a
            .coords
            .iter()
            .chain(b.coords.iter())
            .all(|c| c.is_finite()))
        {
            return false;
        }
        let (lo, hi) = (a.inf(b), a.sup(b));
        !self.submaps.iter().enumerate().any(|(o, s)| {
            // the wall cells lie inside the submap's obstacle box
            s.blocked_box
                .is_some_and(|bx| (0..3).all(|k| hi[k] >= bx.lo[k] && lo[k] <= bx.hi[k]))
                && self.segment_hits(o, Raster::Wall, a, b)
        })
    }

    /// Number of places (graph nodes).
    pub fn len(&self) -> usize {
        self.graph.node_count()
    }

    /// Whether the layer has no places.
    pub fn is_empty(&self) -> bool {
        self.graph.node_count() == 0
    }

    /// Graph node of a place, if it exists (is not pruned).
    pub fn node(&self, id: PlaceId) -> Option<NodeIndex> {
        let &o = self.order.get(&id.submap)?;
        self.submaps[o].tiles.get(id.tile as usize)?.node
    }

    /// The place with this id, if it exists.
    pub fn place(&self, id: PlaceId) -> Option<&Place> {
        self.node(id).and_then(|n| self.graph.node_weight(n))
    }

    /// All places.
    pub fn places(&self) -> impl Iterator<Item = &Place> {
        self.graph.node_weights()
    }

    /// Submap ids in integration order.
    pub fn submap_ids(&self) -> impl Iterator<Item = SubmapId> + '_ {
        self.submaps.iter().map(|s| s.id)
    }

    /// The current `world_from_submap` of a submap.
    pub fn world_from_submap(&self, id: SubmapId) -> Option<&Matrix4<f64>> {
        self.order
            .get(&id)
            .map(|&o| &self.submaps[o].world_from_submap)
    }

    /// The ground plane fitted for a submap (submap frame, normal pointing up).
    pub fn ground_plane(&self, id: SubmapId) -> Option<&Plane> {
        self.order.get(&id).map(|&o| &self.submaps[o].plane)
    }

    /// The world frames of one submap's candidate tiles (kept and pruned); `None` for an
    /// unknown submap.
    pub fn submap_tile_frames(&self, id: SubmapId) -> Option<impl Iterator<Item = &TileFrame>> {
        let &o = self.order.get(&id)?;
        Some(self.submaps[o].tiles.iter().map(|t| &t.world))
    }

    /// Every candidate tile (kept and pruned) of every submap, in priority order.
    pub fn candidate_tiles(&self) -> impl Iterator<Item = CandidateTile<'_>> {
        self.submaps.iter().flat_map(|s| {
            s.tiles.iter().enumerate().map(move |(i, t)| CandidateTile {
                id: PlaceId {
                    submap: s.id,
                    tile: i as u32,
                },
                frame: &t.world,
                kept: t.node.is_some(),
            })
        })
    }

    /// Tiles the submap's ground points, filters them, merges them with earlier submaps' tiles and
    /// forms edges. The layer is unchanged when an error is returned.
    ///
    /// # Errors
    /// [`PlacesError::DuplicateSubmap`], [`PlacesError::InvalidTransform`], the plane-fit errors
    /// (degenerate ground) and [`PlacesError::NonFinitePoint`].
    pub fn integrate_submap(
        &mut self,
        id: SubmapId,
        obs: &SubmapObservation<'_>,
    ) -> Result<UpdateSummary, PlacesError> {
        if self.order.contains_key(&id) {
            return Err(PlacesError::DuplicateSubmap(id));
        }
        if self.submaps.len() >= u32::MAX as usize {
            return Err(PlacesError::InvalidParams {
                name: "submaps",
                reason: "too many submaps".into(),
            });
        }
        validate(&obs.world_from_submap, id)?;
        let tiling = tile_submap(id, obs, &self.params)?;
        let mut tiles = Vec::with_capacity(tiling.tiles.len());
        for local in tiling.tiles {
            let world = map_frame(&obs.world_from_submap, &local.frame).ok_or_else(|| {
                PlacesError::InvalidTransform {
                    submap: id,
                    reason: "maps a tile to infinity".into(),
                }
            })?;
            tiles.push(TileRecord {
                local,
                world,
                node: None,
            });
        }
        let order = self.submaps.len();
        let n_tiles = tiles.len();
        let mut changed = Vec::with_capacity(n_tiles);
        let mut touched = Vec::with_capacity(n_tiles);
        for (i, t) in tiles.iter().enumerate() {
            let r = pack(order, i);
            self.hash.insert(&t.world.centre, r);
            changed.push(r);
            touched.push(t.world.centre);
        }
        let blocked_box = blocked_world_box(&tiling.blocked, &obs.world_from_submap);
        self.submaps.push(SubmapRecord {
            id,
            world_from_submap: obs.world_from_submap,
            plane: tiling.plane,
            scale: tiling.scale,
            tiles,
            blocked: tiling.blocked,
            submap_from_world: obs.world_from_submap.try_inverse(),
            blocked_box,
        });
        self.order.insert(id, order);
        // Earlier places under the new submap's obstacle evidence lose their status.
        let mut vetoed = Vec::new();
        if self.params.cross_submap_blocking && blocked_box.is_some() {
            for (o, s) in self.submaps[..order].iter().enumerate() {
                for (i, t) in s.tiles.iter().enumerate() {
                    if t.node.is_some() && self.blocked_near(order, &t.world) {
                        vetoed.push(pack(o, i));
                    }
                }
            }
        }
        let mut summary = self.reconcile(&changed, &vetoed, &[], &touched);
        summary.tiles = n_tiles;
        Ok(summary)
    }

    /// Applies new `world_from_submap` transforms (e.g. after a pose-graph optimization): the submaps'
    /// tiles move rigidly (projectively) with them, pruning is re-evaluated near the old and new tile
    /// positions, and edges are re-formed there; the rest of the graph is untouched. The result equals
    /// a layer built from scratch with the new transforms. All updates are validated before any is
    /// applied.
    ///
    /// # Errors
    /// [`PlacesError::UnknownSubmap`], [`PlacesError::InvalidTransform`].
    pub fn update_transforms<I>(&mut self, updates: I) -> Result<UpdateSummary, PlacesError>
    where
        I: IntoIterator<Item = (SubmapId, Matrix4<f64>)>,
    {
        let mut staged: Vec<(usize, Matrix4<f64>, Vec<TileFrame>)> = Vec::new();
        for (id, h) in updates {
            let &o = self.order.get(&id).ok_or(PlacesError::UnknownSubmap(id))?;
            validate(&h, id)?;
            let frames = self.submaps[o]
                .tiles
                .iter()
                .map(|t| {
                    map_frame(&h, &t.local.frame).ok_or_else(|| PlacesError::InvalidTransform {
                        submap: id,
                        reason: "maps a tile to infinity".into(),
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            staged.retain(|(so, _, _)| *so != o);
            staged.push((o, h, frames));
        }
        let mut changed = Vec::new();
        let mut touched = Vec::new();
        // Boxes of the moved submaps' obstacle evidence, before and after: tiles of other submaps
        // inside them may change status (see `Params::cross_submap_blocking`).
        let mut boxes = Vec::new();
        for (o, h, frames) in staged {
            boxes.extend(self.submaps[o].blocked_box);
            self.submaps[o].blocked_box = blocked_world_box(&self.submaps[o].blocked, &h);
            boxes.extend(self.submaps[o].blocked_box);
            self.submaps[o].world_from_submap = h;
            self.submaps[o].submap_from_world = h.try_inverse();
            for (i, f) in frames.into_iter().enumerate() {
                let r = pack(o, i);
                let old = self.submaps[o].tiles[i].world.centre;
                self.hash.remove(&old, r);
                self.hash.insert(&f.centre, r);
                if self.submaps[o].tiles[i].node.is_some() {
                    self.kept.remove_sorted(&old, r);
                    self.kept.insert_sorted(&f.centre, r);
                }
                touched.push(old);
                touched.push(f.centre);
                self.submaps[o].tiles[i].world = f;
                changed.push(r);
            }
        }
        let mut under = Vec::new();
        // a tile is re-checked when its probe disc (within the radius of its centre) meets a box
        let radius = self.params.cross_submap_radius;
        if self.params.cross_submap_blocking && !boxes.is_empty() {
            let moved: BTreeSet<TileRef> = changed.iter().copied().collect();
            for (o, s) in self.submaps.iter().enumerate() {
                for (i, t) in s.tiles.iter().enumerate() {
                    let r = pack(o, i);
                    if !moved.contains(&r)
                        && boxes.iter().any(|b| b.within(&t.world.centre, radius))
                    {
                        under.push(r);
                    }
                }
            }
        }
        let n = changed.len();
        let mut summary = self.reconcile(&changed, &under, &touched, &touched);
        summary.tiles = n;
        Ok(summary)
    }

    fn tile(&self, r: TileRef) -> &TileRecord {
        let (o, i) = unpack(r);
        &self.submaps[o].tiles[i]
    }

    fn place_of(&self, r: TileRef) -> Place {
        let (o, i) = unpack(r);
        let s = &self.submaps[o];
        let t = &s.tiles[i];
        Place {
            id: PlaceId {
                submap: s.id,
                tile: i as u32,
            },
            centre: t.world.centre,
            normal: t.world.normal,
            keyframes: t.local.keyframes.clone(),
            submap: s.id,
        }
    }

    fn overlap_radius(&self) -> f64 {
        self.params.tile_size * std::f64::consts::SQRT_2 + self.params.step_height
    }
    fn support_radius(&self) -> f64 {
        let p = &self.params;
        (0.5 + p.support_tolerance) * p.tile_size * std::f64::consts::SQRT_2 + p.step_height
    }
    fn edge_radius(&self) -> f64 {
        self.params.edge_factor * self.params.tile_size
    }

    /// Whether `t` survives pruning ([`Self::keeps_by_overlap`]) and no other submap saw an
    /// obstacle over its centre ([`Self::blocked_elsewhere`]).
    fn keeps(&self, t: TileRef) -> bool {
        self.keeps_by_overlap(t) && !self.blocked_elsewhere(t)
    }

    /// Whether the centre of tile `t`, or a point within [`Params::cross_submap_radius`] of it,
    /// lies over a blocked cell of a submap other than its own ([`Params::cross_submap_blocking`]).
    fn blocked_elsewhere(&self, t: TileRef) -> bool {
        if !self.params.cross_submap_blocking {
            return false;
        }
        let own = unpack(t).0;
        let f = &self.tile(t).world;
        (0..self.submaps.len()).any(|o| o != own && self.blocked_near(o, f))
    }

    /// The points a cross-submap blocking test probes for tile frame `f`: its centre and eight
    /// points on the circle of radius [`Params::cross_submap_radius`] around it in its plane.
    fn probes(&self, f: &TileFrame) -> impl Iterator<Item = Point3<f64>> {
        let r = self.params.cross_submap_radius;
        let (c, u, v) = (f.centre, f.u.into_inner(), f.v.into_inner());
        let ring = (0..if r > 0.0 { 8 } else { 0 }).map(move |k| {
            let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
            c + r * (a.cos() * u + a.sin() * v)
        });
        std::iter::once(c).chain(ring)
    }

    /// Whether a probe of tile frame `f` ([`Self::probes`]) lies over a blocked cell of submap `o`.
    /// The probes lie within the radius of the centre along every axis, so a submap whose evidence
    /// box misses the centre by more than that is passed over without them.
    fn blocked_near(&self, o: usize, f: &TileFrame) -> bool {
        let r = self.params.cross_submap_radius;
        self.submaps[o]
            .blocked_box
            .is_some_and(|b| b.within(&f.centre, r))
            && self.probes(f).any(|p| self.blocked_in(o, &p))
    }

    /// Whether the world point `p` lies over a blocked cell of submap `o`.
    fn blocked_in(&self, o: usize, p: &Point3<f64>) -> bool {
        let s = &self.submaps[o];
        if !s.blocked_box.is_some_and(|b| b.contains(p)) {
            return false;
        }
        let Some(inv) = s.submap_from_world else {
            return false;
        };
        let h = inv * p.to_homogeneous();
        h.w > 0.0 && s.blocked.blocked(&Point3::from(h.xyz() / h.w))
    }

    /// Whether at most `overlap_max` of the area of `t` is covered by the union of the earlier kept
    /// tiles of earlier submaps on its level (area measured on an 8 x 8 grid of sample points of the
    /// tile). A submap's own tiles were placed together and never prune each other.
    fn keeps_by_overlap(&self, t: TileRef) -> bool {
        let me = self.tile(t).world;
        let n = self.params.tile_size;
        let max = self.params.overlap_max;
        let mut others: Vec<&TileFrame> = Vec::new();
        let mut keep = true;
        self.kept.query(&me.centre, self.overlap_radius(), |r| {
            if keep && r < t && (r >> 32) != (t >> 32) {
                let other = &self.tile(r).world;
                if same_level(other, &me, self.params.step_height) {
                    let ov = overlap(other, &me, n);
                    if ov > max {
                        keep = false;
                    } else if ov > 0.0 {
                        others.push(other);
                    }
                }
            }
        });
        if !keep || others.is_empty() {
            return keep;
        }
        const K: usize = 8;
        let allowed = (max * (K * K) as f64).floor() as usize;
        let half = 0.5 * n;
        // The verdict depends only on how many samples are covered, so the scan stops as soon as
        // it is decided either way (more than `allowed` covered, or more than `K^2 - allowed - 1`
        // uncovered), and the tile that covered the last sample is tried first (neighbouring
        // samples are mostly covered by the same tile).
        let (mut covered, mut uncovered) = (0usize, 0usize);
        for i in 0..K {
            for j in 0..K {
                let a = ((i as f64 + 0.5) / K as f64 - 0.5) * n;
                let b = ((j as f64 + 0.5) / K as f64 - 0.5) * n;
                let p = me.centre + me.u.into_inner() * a + me.v.into_inner() * b;
                let hit = others.iter().position(|o| {
                    let q = p - o.centre;
                    q.dot(&o.u).abs() <= half && q.dot(&o.v).abs() <= half
                });
                if let Some(k) = hit {
                    others.swap(0, k);
                    covered += 1;
                    if covered > allowed {
                        return false;
                    }
                } else {
                    uncovered += 1;
                    if uncovered >= K * K - allowed {
                        return true;
                    }
                }
            }
        }
        true
    }

    /// Edge criterion (symmetric in `a`, `b`).
    /// Whether the segment between two tiles' centres crosses a blocked cell of submap `o`
    /// ([`Self::segment_hits`] on the overhang rasters).
    fn crosses_blocked(&self, o: usize, ta: &TileFrame, tb: &TileFrame) -> bool {
        self.segment_hits(o, Raster::Overhang, &ta.centre, &tb.centre)
    }

    /// Whether the world segment `[a, b]` crosses a cell of submap `o`'s `which` rasters. A
    /// projective map takes segments to segments, so only the end points are mapped; the segment
    /// is then sampled in the submap frame ([`BlockedMap::segment_hits`]). False where an end
    /// point maps to infinity or behind (`w <= 0`), or the transform is singular.
    fn segment_hits(&self, o: usize, which: Raster, a: &Point3<f64>, b: &Point3<f64>) -> bool {
        let s = &self.submaps[o];
        if s.blocked.raster(which).is_empty() {
            return false;
        }
        let inv = match s.submap_from_world {
            Some(m) => m,
            None => match s.world_from_submap.try_inverse() {
                Some(m) => m,
                None => return false,
            },
        };
        let map = |x: &Point3<f64>| {
            let h = inv * x.to_homogeneous();
            (h.w > 0.0).then(|| Point3::from(h.xyz() / h.w))
        };
        let (Some(pa), Some(pb)) = (map(a), map(b)) else {
            return false;
        };
        s.blocked.segment_hits(which, &pa, &pb)
    }

    fn edge_length(&self, a: &TileFrame, b: &TileFrame) -> Option<f64> {
        let d = (b.centre - a.centre).norm();
        if d.is_nan() || d >= self.edge_radius() || !same_level(a, b, self.params.step_height) {
            return None;
        }
        for t in [0.375, 0.5, 0.625] {
            let p = a.centre + (b.centre - a.centre) * t;
            // most sample points lie in one of the two end tiles: test those before the hash
            if !(self.covers(a, &p) || self.covers(b, &p) || self.supported(&p)) {
                return None;
            }
        }
        Some(d)
    }

    /// Whether the (tolerance-enlarged) footprint of `f` holds `p`, within a step of its height.
    fn covers(&self, f: &TileFrame, p: &Point3<f64>) -> bool {
        let half = (0.5 + self.params.support_tolerance) * self.params.tile_size;
        let q = p - f.centre;
        q.dot(&f.u).abs() <= half
            && q.dot(&f.v).abs() <= half
            && q.dot(&f.normal).abs() < self.params.step_height
    }

    fn supported(&self, p: &Point3<f64>) -> bool {
        let mut found = false;
        self.hash.query(p, self.support_radius(), |r| {
            if !found && self.covers(&self.tile(r).world, p) {
                found = true;
            }
        });
        found
    }

    /// Re-evaluates pruning status (`changed`, `recheck` and tiles near `status_touched`, cascading
    /// in priority order) and re-forms edges of changed tiles and of kept tiles near `edge_touched`.
    fn reconcile(
        &mut self,
        changed: &[TileRef],
        recheck: &[TileRef],
        status_touched: &[Point3<f64>],
        edge_touched: &[Point3<f64>],
    ) -> UpdateSummary {
        let ro = self.overlap_radius();
        let mut dirty: BTreeSet<TileRef> = changed.iter().chain(recheck).copied().collect();
        self.hash.query_many(status_touched, ro, |r| {
            dirty.insert(r);
        });
        let changed_set: BTreeSet<TileRef> = changed.iter().copied().collect();
        let mut edge_dirty: BTreeSet<TileRef> = BTreeSet::new();
        let mut status_checked = 0;
        while let Some(t) = dirty.pop_first() {
            status_checked += 1;
            let keep = self.keeps(t);
            let was = self.tile(t).node.is_some();
            let (o, i) = unpack(t);
            if keep != was {
                let c = self.tile(t).world.centre;
                if keep {
                    let place = self.place_of(t);
                    let n = self.graph.add_node(place);
                    self.submaps[o].tiles[i].node = Some(n);
                    self.kept.insert_sorted(&c, t);
                    edge_dirty.insert(t);
                } else if let Some(n) = self.submaps[o].tiles[i].node.take() {
                    self.graph.remove_node(n);
                    self.kept.remove_sorted(&c, t);
                }
                let c = self.tile(t).world.centre;
                for r in self.hash.collect(&c, ro) {
                    if r > t {
                        dirty.insert(r);
                    }
                }
            } else if keep && changed_set.contains(&t) {
                let place = self.place_of(t);
                if let Some(w) = self
                    .tile(t)
                    .node
                    .and_then(|n| self.graph.node_weight_mut(n))
                {
                    *w = place;
                }
                edge_dirty.insert(t);
            }
        }
        let rt = self.support_radius() + 0.625 * self.edge_radius();
        self.kept.query_many(edge_touched, rt, |r| {
            edge_dirty.insert(r);
        });
        // Drop every edge of the dirty tiles, then re-form them.
        for &t in &edge_dirty {
            if let Some(n) = self.tile(t).node {
                let edges: Vec<_> = self.graph.edges(n).map(|e| e.id()).collect();
                for e in edges {
                    self.graph.remove_edge(e);
                }
            }
        }
        let re = self.edge_radius();
        let mut new_edges = Vec::new();
        for &t in &edge_dirty {
            let Some(na) = self.tile(t).node else {
                continue;
            };
            let a = self.tile(t).world;
            self.kept.query(&a.centre, re, |r| {
                if r == t || (r < t && edge_dirty.contains(&r)) {
                    return;
                }
                let rb = self.tile(r);
                if let Some(nb) = rb.node
                    && let Some(d) = self.edge_length(&a, &rb.world)
                    && !self.crosses_blocked(unpack(t).0, &a, &rb.world)
                    && (unpack(r).0 == unpack(t).0
                        || !self.crosses_blocked(unpack(r).0, &a, &rb.world))
                {
                    new_edges.push((na, nb, d));
                }
            });
        }
        for (a, b, d) in new_edges {
            self.graph.add_edge(a, b, d);
        }
        UpdateSummary {
            tiles: changed.len(),
            status_checked,
            edges_reformed: edge_dirty.len(),
            places: self.graph.node_count(),
            edges: self.graph.edge_count(),
        }
    }

    /// Rebuilds the spatial hash from the records (after loading).
    pub(crate) fn rebuild_hash(&mut self) {
        for s in &mut self.submaps {
            s.submap_from_world = s.world_from_submap.try_inverse();
            s.blocked.build_index();
            s.blocked_box = blocked_world_box(&s.blocked, &s.world_from_submap);
        }
        let cell = self.params.edge_factor * self.params.tile_size;
        let mut hash = SpatialHash::new(cell);
        let mut kept = SpatialHash::new(cell);
        for (o, s) in self.submaps.iter().enumerate() {
            for (i, t) in s.tiles.iter().enumerate() {
                // references ascend, so plain pushes keep the kept hash's cells sorted
                hash.insert(&t.world.centre, pack(o, i));
                if t.node.is_some() {
                    kept.insert(&t.world.centre, pack(o, i));
                }
            }
        }
        self.hash = hash;
        self.kept = kept;
    }

    /// The place whose centre is nearest to `p` (Euclidean), or `None` for an empty layer.
    pub fn nearest_place(&self, p: &Point3<f64>) -> Option<PlaceId> {
        // Search growing cubes in the hash first; fall back to a scan.
        let mut radius = self.edge_radius();
        loop {
            let cells_per_side = 2.0 * radius / self.kept.cell + 2.0;
            if cells_per_side.powi(3) > self.kept.map.len() as f64 {
                break;
            }
            let mut best: Option<(f64, PlaceId)> = None;
            self.kept.query(p, radius, |r| {
                let t = self.tile(r);
                if let Some(n) = t.node {
                    let d = (t.world.centre - p).norm();
                    if d <= radius
                        && best
                            .is_none_or(|(bd, bid)| d < bd || (d == bd && self.graph[n].id < bid))
                    {
                        best = Some((d, self.graph[n].id));
                    }
                }
            });
            if let Some((_, id)) = best {
                return Some(id);
            }
            radius *= 2.0;
        }
        self.graph
            .node_weights()
            .map(|w| ((w.centre - p).norm(), w.id))
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
            .map(|(_, id)| id)
    }
}

/// Whether two tiles are on one level: `|(c_b - c_a) . n_bar| < step`, `n_bar` the mean normal.
fn same_level(a: &TileFrame, b: &TileFrame, step: f64) -> bool {
    // flip one normal if they disagree in sign, so the mean is well defined (symmetric in a, b)
    let sign = if a.normal.dot(&b.normal) < 0.0 {
        -1.0
    } else {
        1.0
    };
    let nbar = Unit::try_new(a.normal.into_inner() + sign * b.normal.into_inner(), 1e-9);
    match nbar {
        Some(nb) => (b.centre - a.centre).dot(&nb).abs() < step,
        None => false,
    }
}

/// Area fraction of tile `b` overlapping tile `a`, with `b` taken as axis-aligned in `a`'s frame:
/// `max(0, 1 - |du| / n) max(0, 1 - |dv| / n)` for the offset `(du, dv)` of `b` in `a`'s axes (exact
/// for tiles of equal orientation, an approximation otherwise).
fn overlap(a: &TileFrame, b: &TileFrame, n: f64) -> f64 {
    let d = b.centre - a.centre;
    let du = d.dot(&a.u).abs();
    let dv = d.dot(&a.v).abs();
    (1.0 - du / n).max(0.0) * (1.0 - dv / n).max(0.0)
}
