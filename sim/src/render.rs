//! CPU ray caster: a binned-SAH BVH over the world's primitives, traced in `f32` with rayon.
//!
//! Per pixel one primary ray is cast through the pixel centre (integer-centre convention, see
//! [`Intrinsics`]). The first hit gives:
//! - **depth**: z-depth along the optical axis, `t` for the ray `(x, y, 1)` (metres); `f32::INFINITY`
//!   where the ray hits nothing (sky);
//! - **instance** / **class**: the hit object's ids (`0` = no object: structure or sky);
//! - **ground**: the hit is on a floor or terrain surface (floor under tables included);
//! - **traversable**: ground and [`World::is_traversable`] at the hit point;
//! - **room**: the room id of the floor surface hit (`0` for non-ground pixels and the terrain);
//! - **rgb**: procedural albedo (planks, tiles, bricks, noise, checkers: high-frequency detail so that
//!   optical flow finds corners) shaded by `albedo * (0.45 + 0.4 max(0, n.l) + 0.15 max(0, -n.d))`
//!   with a fixed key light `l` and a head light along the ray `d`.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use crate::camera::Intrinsics;
use crate::geometry::{Material, Primitive, Shape, Surface, Texture};
use crate::world::World;

const KIND_BOX: u8 = 0;
const KIND_CYL: u8 = 1;
const KIND_SPHERE: u8 = 2;
const T_MIN: f32 = 1e-4;

#[derive(Clone, Debug)]
struct RtPrim {
    kind: u8,
    aligned: bool,
    c: [f32; 3],
    /// Rows of `local_from_world` rotation.
    r: [[f32; 3]; 3],
    h: [f32; 3],
}

#[derive(Clone, Copy, Debug)]
struct PrimMeta {
    material: Material,
    instance: u32,
    class: u16,
    room: u16,
    ground: bool,
    src: u32,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    /// Leaf: first primitive; inner: index of the left child (right = left + 1).
    first: u32,
    /// Leaf: primitive count (> 0); inner: 0.
    count: u32,
}

/// A 4-wide BVH node: bounds of up to four children, stored lane-wise so the four slab tests
/// vectorize.
#[derive(Clone, Copy, Debug)]
struct Node4 {
    lo: [[f32; 4]; 3],
    hi: [[f32; 4]; 3],
    /// Inner child: index into `nodes`; leaf child: first primitive.
    child: [u32; 4],
    /// `0`: inner child; `> 0`: leaf with that many primitives; [`LANE_EMPTY`]: unused lane.
    count: [u32; 4],
}

const LANE_EMPTY: u32 = u32::MAX;

impl Node4 {
    const EMPTY: Node4 = Node4 {
        lo: [[0.0; 4]; 3],
        hi: [[0.0; 4]; 3],
        child: [0; 4],
        count: [LANE_EMPTY; 4],
    };
}

/// The render-ready scene (BVH + flattened primitives), built once per world.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    prims: Vec<RtPrim>,
    meta: Vec<PrimMeta>,
    nodes: Vec<Node4>,
}

/// Collapses a binary BVH into a 4-wide one (each node takes its children and, while fewer than
/// four, replaces the inner child of largest surface area by its two children).
fn collapse(bin: &[Node]) -> Vec<Node4> {
    let mut out = vec![Node4::EMPTY];
    let set_lane = |n: &mut Node4, lane: usize, b: &Node| {
        for a in 0..3 {
            n.lo[a][lane] = b.lo[a];
            n.hi[a][lane] = b.hi[a];
        }
    };
    if bin.is_empty() {
        return out;
    }
    if bin[0].count > 0 {
        set_lane(&mut out[0], 0, &bin[0]);
        out[0].child[0] = bin[0].first;
        out[0].count[0] = bin[0].count;
        return out;
    }
    let mut work = vec![(0usize, 0usize)];
    while let Some((b, o)) = work.pop() {
        let first = bin[b].first as usize;
        let mut kids = vec![first, first + 1];
        while kids.len() < 4 {
            let pick = kids
                .iter()
                .enumerate()
                .filter(|(_, k)| bin[**k].count == 0)
                .max_by(|x, y| {
                    half_area(&bin[*x.1].lo, &bin[*x.1].hi)
                        .total_cmp(&half_area(&bin[*y.1].lo, &bin[*y.1].hi))
                })
                .map(|(i, _)| i);
            let Some(i) = pick else { break };
            let k = kids.remove(i);
            let f = bin[k].first as usize;
            kids.push(f);
            kids.push(f + 1);
        }
        let mut node = Node4::EMPTY;
        for (lane, &k) in kids.iter().enumerate() {
            set_lane(&mut node, lane, &bin[k]);
            if bin[k].count > 0 {
                node.child[lane] = bin[k].first;
                node.count[lane] = bin[k].count;
            } else {
                let ni = out.len();
                out.push(Node4::EMPTY);
                node.child[lane] = ni as u32;
                node.count[lane] = 0;
                work.push((k, ni));
            }
        }
        out[o] = node;
    }
    out
}

#[inline]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn mat_mul(r: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [dot(r[0], v), dot(r[1], v), dot(r[2], v)]
}
#[inline]
fn mat_t_mul(r: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

impl RtPrim {
    fn from_primitive(p: &Primitive) -> Self {
        let rot = p.world_from_local.rotation.to_rotation_matrix();
        let m = rot.matrix();
        let mut r = [[0f32; 3]; 3];
        let mut aligned = true;
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                // local_from_world = R^T: row i = column i of R.
                *v = m[(j, i)] as f32;
                let expect = if i == j { 1.0 } else { 0.0 };
                if (m[(j, i)] - expect).abs() > 1e-12 {
                    aligned = false;
                }
            }
        }
        let t = p.world_from_local.translation.vector;
        let (kind, mut h) = match p.shape {
            Shape::Cuboid { half_extents: h } => (KIND_BOX, [h.x as f32, h.y as f32, h.z as f32]),
            Shape::Cylinder {
                radius,
                half_height,
            } => (KIND_CYL, [radius as f32, radius as f32, half_height as f32]),
            Shape::Sphere { radius } => (KIND_SPHERE, [radius as f32; 3]),
        };
        if !aligned {
            // A box turned by multiples of 90 degrees is an axis-aligned box (|R| h), and a cylinder
            // whose axis stays vertical is symmetric under the yaw: both take the fast path.
            let signed_perm = (0..3).all(|i| {
                (0..3).all(|j| {
                    let v = m[(i, j)].abs();
                    v < 1e-12 || (v - 1.0).abs() < 1e-12
                })
            });
            if kind == KIND_BOX && signed_perm {
                let mut e = [0f32; 3];
                for (i, ei) in e.iter_mut().enumerate() {
                    *ei = (0..3).map(|j| m[(i, j)].abs() as f32 * h[j]).sum();
                }
                h = e;
                aligned = true;
            } else if kind == KIND_CYL && (m[(2, 2)] - 1.0).abs() < 1e-12 {
                aligned = true;
            }
        }
        RtPrim {
            kind,
            aligned: aligned || kind == KIND_SPHERE,
            c: [t.x as f32, t.y as f32, t.z as f32],
            r,
            h,
        }
    }

    #[inline]
    fn intersect(&self, o: [f32; 3], d: [f32; 3], tmax: f32) -> Option<f32> {
        let oc = sub(o, self.c);
        let (lo, ld) = if self.aligned {
            (oc, d)
        } else {
            (mat_mul(&self.r, oc), mat_mul(&self.r, d))
        };
        let t = match self.kind {
            KIND_BOX => {
                let mut t0 = f32::NEG_INFINITY;
                let mut t1 = f32::INFINITY;
                for a in 0..3 {
                    let inv = 1.0 / ld[a];
                    let ta = (-self.h[a] - lo[a]) * inv;
                    let tb = (self.h[a] - lo[a]) * inv;
                    let (ta, tb) = if ta <= tb { (ta, tb) } else { (tb, ta) };
                    if ta.is_nan() {
                        if lo[a].abs() > self.h[a] {
                            return None;
                        }
                        continue;
                    }
                    t0 = t0.max(ta);
                    t1 = t1.min(tb);
                }
                if t0 <= t1 { t0 } else { return None }
            }
            KIND_CYL => {
                let (r, hh) = (self.h[0], self.h[2]);
                let mut best = f32::INFINITY;
                let a = ld[0] * ld[0] + ld[1] * ld[1];
                if a > 0.0 {
                    let b = lo[0] * ld[0] + lo[1] * ld[1];
                    let c = lo[0] * lo[0] + lo[1] * lo[1] - r * r;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let z = lo[2] + t * ld[2];
                        if t > T_MIN && z.abs() <= hh {
                            best = t;
                        }
                    }
                }
                if ld[2] != 0.0 {
                    let s = if ld[2] < 0.0 { 1.0 } else { -1.0 };
                    let t = (s * hh - lo[2]) / ld[2];
                    let x = lo[0] + t * ld[0];
                    let y = lo[1] + t * ld[1];
                    if t > T_MIN && x * x + y * y <= r * r {
                        best = best.min(t);
                    }
                }
                best
            }
            _ => {
                let r = self.h[0];
                let a = dot(ld, ld);
                let b = dot(lo, ld);
                let c = dot(lo, lo) - r * r;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                (-b - disc.sqrt()) / a
            }
        };
        (t > T_MIN && t < tmax).then_some(t)
    }

    /// Outward unit normal (world) at a world point on the surface.
    fn normal(&self, p: [f32; 3]) -> [f32; 3] {
        let q = sub(p, self.c);
        let lq = if self.aligned { q } else { mat_mul(&self.r, q) };
        let ln = match self.kind {
            KIND_BOX => {
                // The face closest to the point.
                let mut best = 0;
                let mut bv = f32::INFINITY;
                for (a, (&h, &q)) in self.h.iter().zip(lq.iter()).enumerate() {
                    let v = (h - q.abs()).abs();
                    if v < bv {
                        bv = v;
                        best = a;
                    }
                }
                let mut n = [0.0; 3];
                n[best] = if lq[best] >= 0.0 { 1.0 } else { -1.0 };
                n
            }
            KIND_CYL => {
                let r = self.h[0];
                let hh = self.h[2];
                let side = (lq[0] * lq[0] + lq[1] * lq[1]).sqrt();
                if (lq[2].abs() - hh).abs() < (side - r).abs() {
                    [0.0, 0.0, lq[2].signum()]
                } else {
                    [lq[0] / side.max(1e-9), lq[1] / side.max(1e-9), 0.0]
                }
            }
            _ => {
                let l = dot(lq, lq).sqrt().max(1e-9);
                [lq[0] / l, lq[1] / l, lq[2] / l]
            }
        };
        if self.aligned {
            ln
        } else {
            mat_t_mul(&self.r, ln)
        }
    }

    fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        if self.kind == KIND_SPHERE {
            let r = self.h[0];
            return (
                [self.c[0] - r, self.c[1] - r, self.c[2] - r],
                [self.c[0] + r, self.c[1] + r, self.c[2] + r],
            );
        }
        if self.aligned {
            let h = self.h;
            return (
                [self.c[0] - h[0], self.c[1] - h[1], self.c[2] - h[2]],
                [self.c[0] + h[0], self.c[1] + h[1], self.c[2] + h[2]],
            );
        }
        // |R^T| h gives the half extents of the world AABB.
        let mut e = [0f32; 3];
        for (i, ei) in e.iter_mut().enumerate() {
            *ei = self.r[0][i].abs() * self.h[0]
                + self.r[1][i].abs() * self.h[1]
                + self.r[2][i].abs() * self.h[2];
        }
        (
            [self.c[0] - e[0], self.c[1] - e[1], self.c[2] - e[2]],
            [self.c[0] + e[0], self.c[1] + e[1], self.c[2] + e[2]],
        )
    }
}

fn grow(lo: &mut [f32; 3], hi: &mut [f32; 3], b: &([f32; 3], [f32; 3])) {
    for a in 0..3 {
        lo[a] = lo[a].min(b.0[a]);
        hi[a] = hi[a].max(b.1[a]);
    }
}

fn half_area(lo: &[f32; 3], hi: &[f32; 3]) -> f32 {
    let d = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    if d[0] < 0.0 {
        return 0.0;
    }
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

/// Everything the renderer reports about one ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Ray parameter of the hit (`origin + t * dir`).
    pub t: f64,
    /// Index into `world.primitives()`.
    pub primitive: usize,
}

const EMPTY: [f32; 3] = [f32::INFINITY, f32::INFINITY, f32::INFINITY];
const NEG_EMPTY: [f32; 3] = [f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];

impl Scene {
    /// Builds the BVH (binned surface-area heuristic, 12 bins, leaves of at most 2 primitives).
    pub(crate) fn build(
        world_prims: &[Primitive],
        meta_of: impl Fn(usize) -> (u32, u16, u16, bool),
    ) -> Scene {
        let rt: Vec<RtPrim> = world_prims.iter().map(RtPrim::from_primitive).collect();
        let bounds: Vec<_> = rt.iter().map(RtPrim::bounds).collect();
        let cent: Vec<[f32; 3]> = bounds
            .iter()
            .map(|(l, h)| {
                [
                    (l[0] + h[0]) * 0.5,
                    (l[1] + h[1]) * 0.5,
                    (l[2] + h[2]) * 0.5,
                ]
            })
            .collect();
        let mut idx: Vec<u32> = (0..rt.len() as u32).collect();
        let mut nodes = vec![Node {
            lo: EMPTY,
            hi: NEG_EMPTY,
            first: 0,
            count: 0,
        }];
        if !idx.is_empty() {
            // Iterative build with an explicit stack of (node, start, end).
            let mut stack = vec![(0usize, 0usize, idx.len())];
            while let Some((ni, s, e)) = stack.pop() {
                let (mut lo, mut hi) = (EMPTY, NEG_EMPTY);
                let (mut clo, mut chi) = (EMPTY, NEG_EMPTY);
                for &i in &idx[s..e] {
                    grow(&mut lo, &mut hi, &bounds[i as usize]);
                    grow(&mut clo, &mut chi, &(cent[i as usize], cent[i as usize]));
                }
                nodes[ni].lo = lo;
                nodes[ni].hi = hi;
                let n = e - s;
                let make_leaf = |nodes: &mut Vec<Node>| {
                    nodes[ni].first = s as u32;
                    nodes[ni].count = n as u32;
                };
                if n <= 2 {
                    make_leaf(&mut nodes);
                    continue;
                }
                // Binned SAH over the axis of largest centroid spread.
                const BINS: usize = 12;
                let mut best = (f32::INFINITY, 0usize, 0usize);
                for axis in 0..3 {
                    let ext = chi[axis] - clo[axis];
                    if ext <= 1e-9 {
                        continue;
                    }
                    let mut bl = [(EMPTY, NEG_EMPTY); BINS];
                    let mut bc = [0usize; BINS];
                    let bin_of =
                        |c: f32| (((c - clo[axis]) / ext * BINS as f32) as usize).min(BINS - 1);
                    for &i in &idx[s..e] {
                        let b = bin_of(cent[i as usize][axis]);
                        bc[b] += 1;
                        let (l, h) = &mut bl[b];
                        grow(l, h, &bounds[i as usize]);
                    }
                    for split in 1..BINS {
                        let (mut l0, mut h0, mut n0) = (EMPTY, NEG_EMPTY, 0);
                        let (mut l1, mut h1, mut n1) = (EMPTY, NEG_EMPTY, 0);
                        for b in 0..split {
                            grow(&mut l0, &mut h0, &bl[b]);
                            n0 += bc[b];
                        }
                        for b in split..BINS {
                            grow(&mut l1, &mut h1, &bl[b]);
                            n1 += bc[b];
                        }
                        if n0 == 0 || n1 == 0 {
                            continue;
                        }
                        let cost =
                            half_area(&l0, &h0) * n0 as f32 + half_area(&l1, &h1) * n1 as f32;
                        if cost < best.0 {
                            best = (cost, axis, split);
                        }
                    }
                }
                let leaf_cost = half_area(&lo, &hi) * n as f32;
                if !best.0.is_finite() {
                    // All centroids coincide: split the index range in the middle (or stop).
                    if n <= 4 {
                        make_leaf(&mut nodes);
                    } else {
                        let mid = s + n / 2;
                        let l = nodes.len();
                        nodes[ni].first = l as u32;
                        nodes[ni].count = 0;
                        let blank = Node {
                            lo: EMPTY,
                            hi: NEG_EMPTY,
                            first: 0,
                            count: 0,
                        };
                        nodes.push(blank);
                        nodes.push(blank);
                        stack.push((l, s, mid));
                        stack.push((l + 1, mid, e));
                    }
                    continue;
                }
                if n <= 4 && best.0 >= leaf_cost {
                    make_leaf(&mut nodes);
                    continue;
                }
                let (_, axis, split) = best;
                let ext = chi[axis] - clo[axis];
                let bin_of =
                    |c: f32| (((c - clo[axis]) / ext * BINS as f32) as usize).min(BINS - 1);
                // Partition idx[s..e] by bin < split.
                let slice = &mut idx[s..e];
                let mut left = 0;
                for k in 0..slice.len() {
                    if bin_of(cent[slice[k] as usize][axis]) < split {
                        slice.swap(k, left);
                        left += 1;
                    }
                }
                let mid = s + left;
                let l = nodes.len();
                nodes[ni].first = l as u32;
                nodes[ni].count = 0;
                let blank = Node {
                    lo: EMPTY,
                    hi: NEG_EMPTY,
                    first: 0,
                    count: 0,
                };
                nodes.push(blank);
                nodes.push(blank);
                stack.push((l, s, mid));
                stack.push((l + 1, mid, e));
            }
        }
        let prims = idx.iter().map(|&i| rt[i as usize].clone()).collect();
        let meta = idx
            .iter()
            .map(|&i| {
                let (instance, class, room, ground) = meta_of(i as usize);
                PrimMeta {
                    material: world_prims[i as usize].material,
                    instance,
                    class,
                    room,
                    ground,
                    src: i,
                }
            })
            .collect();
        Scene {
            prims,
            meta,
            nodes: collapse(&nodes),
        }
    }

    /// Closest hit along `o + t d` with `T_MIN < t < tmax`: (t, index into self.prims).
    #[inline]
    fn trace(&self, o: [f32; 3], d: [f32; 3], tmax: f32) -> Option<(f32, usize)> {
        if self.prims.is_empty() {
            return None;
        }
        let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        let oi = [o[0] * inv[0], o[1] * inv[1], o[2] * inv[2]];
        let mut best_t = tmax;
        let mut best_i = usize::MAX;
        let mut stack_node = [0u32; 96];
        let mut stack_t = [0f32; 96];
        let mut sp = 0usize;
        let mut node = 0usize;
        loop {
            let n = &self.nodes[node];
            // Four slab tests, lane-wise (t = lo * inv - o * inv).
            let mut t0 = [0f32; 4];
            let mut t1 = [best_t; 4];
            for a in 0..3 {
                for l in 0..4 {
                    let x0 = n.lo[a][l] * inv[a] - oi[a];
                    let x1 = n.hi[a][l] * inv[a] - oi[a];
                    t0[l] = fmax(t0[l], fmin(x0, x1));
                    t1[l] = fmin(t1[l], fmax(x0, x1));
                }
            }
            // Hit lanes sorted by entry distance (insertion sort of at most 4).
            let mut hits = [(0f32, 0usize); 4];
            let mut nh = 0;
            for l in 0..4 {
                if n.count[l] != LANE_EMPTY && t0[l] <= t1[l] {
                    let mut j = nh;
                    while j > 0 && hits[j - 1].0 > t0[l] {
                        hits[j] = hits[j - 1];
                        j -= 1;
                    }
                    hits[j] = (t0[l], l);
                    nh += 1;
                }
            }
            // Leaves now (near to far), inner children onto the stack (far first).
            for &(t, l) in &hits[..nh] {
                let c = n.count[l];
                if c > 0 && t <= best_t {
                    let f = n.child[l] as usize;
                    for k in f..f + c as usize {
                        if let Some(tk) = self.prims[k].intersect(o, d, best_t) {
                            best_t = tk;
                            best_i = k;
                        }
                    }
                }
            }
            for &(t, l) in hits[..nh].iter().rev() {
                if n.count[l] == 0 && t <= best_t && sp < stack_node.len() {
                    stack_node[sp] = n.child[l];
                    stack_t[sp] = t;
                    sp += 1;
                }
            }
            // Next node: the nearest pending one still in front of the best hit.
            let mut next = None;
            while sp > 0 {
                sp -= 1;
                if stack_t[sp] <= best_t {
                    next = Some(stack_node[sp] as usize);
                    break;
                }
            }
            match next {
                Some(nx) => node = nx,
                None => break,
            }
        }
        (best_i != usize::MAX).then_some((best_t, best_i))
    }
}

#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}
#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// One rendered frame. All buffers are row-major, index `v * width + u`.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// RGB, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// z-depth along the optical axis (m); `f32::INFINITY` where nothing is hit.
    pub depth: Vec<f32>,
    /// Instance id of the hit object (`0`: none).
    pub instance: Vec<u32>,
    /// Class id of the hit object (`0`: none).
    pub class: Vec<u16>,
    /// The hit is on a floor or terrain surface.
    pub ground: Vec<bool>,
    /// Ground and traversable at the hit point.
    pub traversable: Vec<bool>,
    /// Room id of the floor surface hit (`0`: not ground or terrain outside rooms).
    pub room: Vec<u16>,
}

impl Frame {
    /// Buffer index of pixel `(u, v)`.
    pub fn index(&self, u: u32, v: u32) -> usize {
        v as usize * self.width as usize + u as usize
    }
    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }
    /// Whether the frame has no pixels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Clone, Copy, Default)]
struct Px {
    rgb: [u8; 3],
    flags: u8,
    depth: f32,
    instance: u32,
    class: u16,
    room: u16,
}

/// Renders `world` from `world_from_camera` with `intrinsics` (see the module docs for the channels).
pub fn render(world: &World, intrinsics: &Intrinsics, world_from_camera: &Isometry3<f64>) -> Frame {
    let w = intrinsics.width as usize;
    let h = intrinsics.height as usize;
    let rot = world_from_camera.rotation.to_rotation_matrix();
    let m = rot.matrix();
    let r: [[f32; 3]; 3] = [
        [m[(0, 0)] as f32, m[(0, 1)] as f32, m[(0, 2)] as f32],
        [m[(1, 0)] as f32, m[(1, 1)] as f32, m[(1, 2)] as f32],
        [m[(2, 0)] as f32, m[(2, 1)] as f32, m[(2, 2)] as f32],
    ];
    let t = world_from_camera.translation.vector;
    let o = [t.x as f32, t.y as f32, t.z as f32];
    let (fx, fy, cx, cy) = (
        intrinsics.fx as f32,
        intrinsics.fy as f32,
        intrinsics.cx as f32,
        intrinsics.cy as f32,
    );
    let scene = &world.scene;
    let px: Vec<Px> = (0..w * h)
        .into_par_iter()
        .with_min_len(512)
        .map(|i| {
            let u = (i % w) as f32;
            let v = (i / w) as f32;
            let dc = [(u - cx) / fx, (v - cy) / fy, 1.0];
            let d = mat_mul(&r, dc);
            shade_ray(world, scene, o, d)
        })
        .collect();
    let n = w * h;
    let mut f = Frame {
        width: intrinsics.width,
        height: intrinsics.height,
        rgb: Vec::with_capacity(3 * n),
        depth: Vec::with_capacity(n),
        instance: Vec::with_capacity(n),
        class: Vec::with_capacity(n),
        ground: Vec::with_capacity(n),
        traversable: Vec::with_capacity(n),
        room: Vec::with_capacity(n),
    };
    for p in &px {
        f.rgb.extend_from_slice(&p.rgb);
        f.depth.push(p.depth);
        f.instance.push(p.instance);
        f.class.push(p.class);
        f.ground.push(p.flags & 1 != 0);
        f.traversable.push(p.flags & 2 != 0);
        f.room.push(p.room);
    }
    f
}

/// Casts one ray through the renderer's BVH (`f32` precision). `dir` need not be unit length; `t` is
/// in units of `dir`.
pub fn cast_ray(world: &World, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<RayHit> {
    let o = [origin.x as f32, origin.y as f32, origin.z as f32];
    let d = [dir.x as f32, dir.y as f32, dir.z as f32];
    world.scene.trace(o, d, f32::INFINITY).map(|(t, i)| RayHit {
        t: t as f64,
        primitive: world.scene.meta[i].src as usize,
    })
}

/// The instance id seen at pixel `(u, v)` (0 for none), tracing that pixel's ray only.
pub fn instance_at_pixel(
    world: &World,
    intrinsics: &Intrinsics,
    world_from_camera: &Isometry3<f64>,
    u: u32,
    v: u32,
) -> u32 {
    let dir = world_from_camera.rotation * intrinsics.ray(u as f64, v as f64);
    let o = world_from_camera.translation.vector;
    let o = [o.x as f32, o.y as f32, o.z as f32];
    let d = [dir.x as f32, dir.y as f32, dir.z as f32];
    match world.scene.trace(o, d, f32::INFINITY) {
        Some((_, i)) => world.scene.meta[i].instance,
        None => 0,
    }
}

fn shade_ray(world: &World, scene: &Scene, o: [f32; 3], d: [f32; 3]) -> Px {
    match scene.trace(o, d, f32::INFINITY) {
        None => {
            let len = dot(d, d).sqrt();
            let up = (d[2] / len).clamp(-1.0, 1.0);
            let s = 0.5 + 0.5 * up;
            let c = [
                (200.0 - 90.0 * s) as u8,
                (220.0 - 60.0 * s) as u8,
                (240.0 - 10.0 * s) as u8,
            ];
            Px {
                rgb: c,
                flags: 0,
                depth: f32::INFINITY,
                instance: 0,
                class: 0,
                room: 0,
            }
        }
        Some((t, k)) => {
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let n = scene.prims[k].normal(p);
            let meta = &scene.meta[k];
            let alb = albedo(meta.material, p, n, meta.instance);
            const L: [f32; 3] = [0.3563, 0.5345, 0.7660];
            let len = dot(d, d).sqrt();
            let head = (-dot(n, d) / len).max(0.0);
            let s = 0.45 + 0.4 * dot(n, L).max(0.0) + 0.15 * head;
            let rgb = [
                (alb[0] * s * 255.0).clamp(0.0, 255.0) as u8,
                (alb[1] * s * 255.0).clamp(0.0, 255.0) as u8,
                (alb[2] * s * 255.0).clamp(0.0, 255.0) as u8,
            ];
            let mut flags = 0u8;
            if meta.ground {
                flags |= 1;
                if meta.room != 0 && world.is_traversable(p[0] as f64, p[1] as f64) {
                    flags |= 2;
                }
            }
            Px {
                rgb,
                flags,
                depth: t,
                instance: meta.instance,
                class: meta.class,
                room: if meta.ground { meta.room } else { 0 },
            }
        }
    }
}

#[inline]
fn hash2(i: i32, j: i32, seed: u32) -> f32 {
    let mut h = (i as u32).wrapping_mul(0x8da6_b343)
        ^ (j as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[inline]
fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let xf = x.floor();
    let yf = y.floor();
    let (i, j) = (xf as i32, yf as i32);
    let (fx, fy) = (x - xf, y - yf);
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let a = hash2(i, j, seed);
    let b = hash2(i + 1, j, seed);
    let c = hash2(i, j + 1, seed);
    let d = hash2(i + 1, j + 1, seed);
    let ab = a + (b - a) * sx;
    let cd = c + (d - c) * sx;
    ab + (cd - ab) * sy
}

#[inline]
fn fract(x: f32) -> f32 {
    x - x.floor()
}

/// Procedural albedo in [0, 1]^3.
fn albedo(mat: Material, p: [f32; 3], n: [f32; 3], instance: u32) -> [f32; 3] {
    let base = [
        mat.color[0] as f32 / 255.0,
        mat.color[1] as f32 / 255.0,
        mat.color[2] as f32 / 255.0,
    ];
    let (ax, ay, az) = (n[0].abs(), n[1].abs(), n[2].abs());
    // Planar coordinates: u horizontal along the surface, v the other in-plane axis.
    let (u, v) = if az >= ax && az >= ay {
        (p[0], p[1])
    } else if ax >= ay {
        (p[1], p[2])
    } else {
        (p[0], p[2])
    };
    let seed = instance.wrapping_mul(7919).wrapping_add(mat.texture as u32);
    let k: f32 = match mat.texture {
        Texture::Noise => {
            0.72 + 0.2 * value_noise(u * 5.0, v * 5.0, seed)
                + 0.16 * value_noise(u * 23.0, v * 23.0, seed + 1)
        }
        Texture::Planks => {
            let row = (v / 0.15).floor();
            let off = hash2(row as i32, 0, 11) * 1.2;
            let col = ((u + off) / 1.2).floor();
            let seam = fract(v / 0.15) < 0.05 || fract((u + off) / 1.2) < 0.008;
            if seam {
                0.35
            } else {
                0.7 + 0.3 * hash2(row as i32, col as i32, 12)
                    + 0.1 * value_noise(u * 3.0, v * 60.0, 13)
                    - 0.05
            }
        }
        Texture::Tiles | Texture::SmallTiles => {
            let s = if mat.texture == Texture::Tiles {
                0.3
            } else {
                0.15
            };
            let (fu, fv) = (fract(u / s), fract(v / s));
            let g = 0.012 / s;
            if fu < g || fv < g {
                0.55
            } else {
                let (i, j) = ((u / s).floor() as i32, (v / s).floor() as i32);
                let alt = if (i + j) & 1 == 0 { 1.0 } else { 0.8 };
                alt * (0.9 + 0.1 * hash2(i, j, 21))
            }
        }
        Texture::Paving => {
            let row = (v / 0.5).floor();
            let off = if (row as i32) & 1 == 0 { 0.0 } else { 0.25 };
            let col = ((u + off) / 0.5).floor();
            if fract(v / 0.5) < 0.04 || fract((u + off) / 0.5) < 0.04 {
                0.45
            } else {
                0.65 + 0.35 * hash2(row as i32, col as i32, 31)
                    + 0.1 * value_noise(u * 30.0, v * 30.0, 32)
            }
        }
        Texture::Grass => {
            0.55 + 0.35 * value_noise(u * 25.0, v * 25.0, 41)
                + 0.2 * value_noise(u * 2.0, v * 2.0, 42)
        }
        Texture::Brick => {
            let row = (v / 0.08).floor();
            let off = if (row as i32) & 1 == 0 { 0.0 } else { 0.125 };
            let col = ((u + off) / 0.25).floor();
            if fract(v / 0.08) < 0.12 || fract((u + off) / 0.25) < 0.04 {
                1.3
            } else {
                0.75 + 0.3 * hash2(row as i32, col as i32, 51)
            }
        }
        Texture::Asphalt => {
            let line = fract(u / 2.7) < 0.04 && fract(v / 6.0) < 0.8;
            if line {
                3.0
            } else {
                0.7 + 0.3 * value_noise(u * 40.0, v * 40.0, 61)
                    + 0.1 * value_noise(u * 3.0, v * 3.0, 62)
            }
        }
        Texture::Checker => {
            let (i, j) = ((u / 0.05).floor() as i32, (v / 0.05).floor() as i32);
            if (i + j) & 1 == 0 { 1.0 } else { 0.65 }
        }
        Texture::Stripes => {
            let s = if fract(u / 0.2) < 0.5 { 1.0 } else { 0.82 };
            s * (0.9 + 0.1 * value_noise(u * 20.0, v * 20.0, 71))
        }
        Texture::Wood => {
            0.8 + 0.15 * (u * 70.0 + 8.0 * value_noise(u * 2.0, v * 6.0, seed)).sin()
                + 0.1 * value_noise(u * 15.0, v * 15.0, seed + 3)
        }
        Texture::Fabric => {
            let (i, j) = ((u / 0.012).floor() as i32, (v / 0.012).floor() as i32);
            let weave = if (i + j) & 1 == 0 { 1.0 } else { 0.88 };
            weave * (0.8 + 0.25 * value_noise(u * 8.0, v * 8.0, seed))
        }
    };
    [
        (base[0] * k).min(1.0),
        (base[1] * k).min(1.0),
        (base[2] * k).min(1.0),
    ]
}

/// Per-primitive labels the renderer needs: (instance, class, room, ground).
pub(crate) fn primitive_labels(
    surface: Surface,
    class_of: impl Fn(u32) -> u16,
) -> (u32, u16, u16, bool) {
    match surface {
        Surface::Object(id) => (id.0, class_of(id.0), 0, false),
        Surface::Floor(room) => (0, 0, room.map(|r| r.0).unwrap_or(0), true),
        Surface::Wall | Surface::Ceiling | Surface::Scenery => (0, 0, 0, false),
    }
}
