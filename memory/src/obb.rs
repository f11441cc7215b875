//! Oriented boxes: PCA and tight minimal-volume fits, containment, and the exact volume of the
//! intersection of two boxes (hence their volumetric IoU).

use nalgebra::{Matrix3, Point2, Point3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

/// An oriented box: `world_from_box = [rotation | center]`, full side lengths `extents`
/// (Clio's and open3d's `extent` convention: full lengths, not half).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OrientedBox {
    /// Centre in world coordinates.
    pub center: Point3<f64>,
    /// Rotation whose columns are the box axes in world coordinates (det +1).
    pub rotation: Matrix3<f64>,
    /// Full side lengths along the three axes.
    pub extents: Vector3<f64>,
}

/// A tilted box replaces the gravity-aligned one only below this volume ratio (our choice).
pub const GRAVITY_PRIOR: f64 = 0.9;

/// How to fit a box to a point cloud.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub enum BoxFit {
    /// Axes = principal axes of the covariance (VGGT-SLAM's box).
    Pca,
    /// The tightest box among: the gravity-aligned box (vertical = world up, footprint = the
    /// minimum-area rectangle of the points projected on the ground plane: rotating calipers over
    /// the 2-D convex hull, exact for a fixed vertical; among near-ties the rectangle whose sides
    /// carry the most points, see [`SUPPORT_SLACK`]), and the tilted candidates (the PCA box and
    /// the caliper box about the principal axis nearest the vertical). A tilted candidate wins only when its volume
    /// is below [`GRAVITY_PRIOR`] times the gravity-aligned one.
    #[default]
    MinVolume,
}

impl OrientedBox {
    /// Axis-aligned box from centre and full extents.
    pub fn axis_aligned(center: Point3<f64>, extents: Vector3<f64>) -> Self {
        Self {
            center,
            rotation: Matrix3::identity(),
            extents,
        }
    }

    /// The same box with its axes permuted and signed so that the rotation is the closest to the
    /// identity (largest trace) among the 24 equivalent `(rotation, extents)` pairs: extent `k` is
    /// then the size along (roughly) world axis `k`. Clio's containment quirk ignores the
    /// rotation, so this choice matters for its strict recall.
    pub fn canonical(&self) -> Self {
        const PERMS: [[usize; 3]; 6] = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let mut best = *self;
        let mut best_trace = f64::NEG_INFINITY;
        for p in PERMS {
            for signs in 0..8u32 {
                let s = |k: usize| if signs & (1 << k) != 0 { -1.0 } else { 1.0 };
                let r = Matrix3::from_columns(&[
                    self.rotation.column(p[0]) * s(0),
                    self.rotation.column(p[1]) * s(1),
                    self.rotation.column(p[2]) * s(2),
                ]);
                if r.determinant() < 0.0 {
                    continue;
                }
                let t = r.trace();
                if t > best_trace + 1e-12 {
                    best_trace = t;
                    best = Self {
                        center: self.center,
                        rotation: r,
                        extents: Vector3::new(
                            self.extents[p[0]],
                            self.extents[p[1]],
                            self.extents[p[2]],
                        ),
                    };
                }
            }
        }
        best
    }

    /// Volume `e_x e_y e_z`.
    pub fn volume(&self) -> f64 {
        self.extents.x * self.extents.y * self.extents.z
    }

    /// The 8 corners; corner `i` takes `+e_k/2` along axis `k` when bit `k` of `i` is set.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let h = self.extents * 0.5;
        std::array::from_fn(|i| {
            let s = Vector3::new(
                if i & 1 != 0 { h.x } else { -h.x },
                if i & 2 != 0 { h.y } else { -h.y },
                if i & 4 != 0 { h.z } else { -h.z },
            );
            self.center + self.rotation * s
        })
    }

    /// Whether `p` lies in the (closed) box.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let l = self.rotation.transpose() * (p - self.center);
        (0..3).all(|k| l[k].abs() <= 0.5 * self.extents[k])
    }

    /// The 6 half-spaces `n . x <= d` (outward unit normals).
    pub fn halfspaces(&self) -> [(Vector3<f64>, f64); 6] {
        std::array::from_fn(|i| {
            let k = i / 2;
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            let n: Vector3<f64> = self.rotation.column(k) * sign;
            (n, n.dot(&self.center.coords) + 0.5 * self.extents[k])
        })
    }

    /// Exact volume of the intersection with `other` (a convex polytope).
    ///
    /// Its vertices are the corners of each box inside the other and the crossings of each box's
    /// 12 edges with the other's 6 face planes; each of the 12 (deduplicated) planes bounds a face
    /// formed by the vertices on it, and `V = 1/3 sum_f (d_f - n_f . r) A_f` (divergence theorem about
    /// a reference point `r`).
    pub fn intersection_volume(&self, other: &OrientedBox) -> f64 {
        if !(self.volume() > 0.0 && other.volume() > 0.0) {
            return 0.0;
        }
        // quick reject by bounding spheres
        let ra = 0.5 * self.extents.norm();
        let rb = 0.5 * other.extents.norm();
        if (self.center - other.center).norm() > ra + rb {
            return 0.0;
        }
        let scale = self.extents.amax().max(other.extents.amax());
        let tol = 1e-9 * scale;
        let ha = self.halfspaces();
        let hb = other.halfspaces();
        let inside = |p: &Point3<f64>, hs: &[(Vector3<f64>, f64); 6]| {
            hs.iter().all(|(n, d)| n.dot(&p.coords) <= d + tol)
        };
        let ca = self.corners();
        let cb = other.corners();
        let mut verts: Vec<Point3<f64>> = Vec::with_capacity(64);
        let push = |p: Point3<f64>, verts: &mut Vec<Point3<f64>>| {
            if !verts.iter().any(|q| (q - p).norm() <= 10.0 * tol) {
                verts.push(p);
            }
        };
        for p in &ca {
            if inside(p, &hb) {
                push(*p, &mut verts);
            }
        }
        for p in &cb {
            if inside(p, &ha) {
                push(*p, &mut verts);
            }
        }
        for (corners, planes, own) in [(&ca, &hb, &ha), (&cb, &ha, &hb)] {
            for i in 0..8usize {
                for bit in [1usize, 2, 4] {
                    let j = i | bit;
                    if j == i {
                        continue;
                    }
                    let (p, q) = (corners[i], corners[j]);
                    for (n, d) in planes.iter() {
                        let fp = n.dot(&p.coords) - d;
                        let fq = n.dot(&q.coords) - d;
                        if (fp < 0.0) == (fq < 0.0) || fp == fq {
                            continue;
                        }
                        let t = fp / (fp - fq);
                        let x = p + (q - p) * t;
                        if inside(&x, planes) && inside(&x, own) {
                            push(x, &mut verts);
                        }
                    }
                }
            }
        }
        if verts.len() < 4 {
            return 0.0;
        }
        let r = verts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / verts.len() as f64;
        // faces: the vertices on each of the 12 planes; (nearly) coincident planes of the two
        // boxes carry the same vertex set and must count once
        let mut faces: Vec<(Vector3<f64>, f64, Vec<usize>)> = Vec::with_capacity(12);
        for (n, d) in ha.iter().chain(hb.iter()) {
            let idx: Vec<usize> = (0..verts.len())
                .filter(|&i| (n.dot(&verts[i].coords) - d).abs() <= 100.0 * tol)
                .collect();
            if idx.len() >= 3 {
                faces.push((*n, *d, idx));
            }
        }
        let subset = |a: &[usize], b: &[usize]| a.iter().all(|i| b.contains(i));
        let mut vol = 0.0;
        let mut on: Vec<Point2<f64>> = Vec::with_capacity(16);
        for (fi, (n, d, idx)) in faces.iter().enumerate() {
            let duplicate = faces.iter().enumerate().any(|(fj, (m, _, jdx))| {
                fj != fi
                    && m.dot(n) > 1.0 - 1e-6
                    && subset(idx, jdx)
                    && (idx.len() < jdx.len() || fj < fi)
            });
            if duplicate {
                continue;
            }
            let (t1, t2) = plane_basis(n);
            on.clear();
            on.extend(
                idx.iter()
                    .map(|&i| Point2::new(t1.dot(&verts[i].coords), t2.dot(&verts[i].coords))),
            );
            let area = polygon_area_unordered(&mut on);
            vol += (d - n.dot(&r)) * area;
        }
        (vol / 3.0).max(0.0)
    }

    /// Volumetric IoU `|A n B| / (|A| + |B| - |A n B|)` (0 when both are empty).
    pub fn iou(&self, other: &OrientedBox) -> f64 {
        let inter = self.intersection_volume(other);
        let union = self.volume() + other.volume() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }

    /// Box from points by [`BoxFit`]; `up` is the world vertical (used by [`BoxFit::MinVolume`]).
    /// Returns `None` for an empty cloud.
    pub fn fit(points: &[Point3<f64>], fit: BoxFit, up: &Vector3<f64>) -> Option<Self> {
        let pca = Self::fit_pca(points)?;
        match fit {
            BoxFit::Pca => Some(pca),
            BoxFit::MinVolume => {
                // the gravity-aligned box is the reference; a tilted candidate must be clearly
                // smaller to replace it (single views give L-shaped clouds whose hull is a
                // triangle: tilted and upright boxes then tie)
                let mut best = Self::fit_with_vertical(points, up).unwrap_or(pca);
                let mut best_tilted: Option<Self> = None;
                // tilted candidates: the PCA box and the calipers about the principal axis
                // nearest the vertical (when it is not the vertical itself)
                let k = (0..3)
                    .max_by(|&a, &b| {
                        let da = pca.rotation.column(a).dot(up).abs();
                        let db = pca.rotation.column(b).dot(up).abs();
                        da.total_cmp(&db)
                    })
                    .unwrap_or(2);
                let axis = pca.rotation.column(k).into_owned();
                let aligned = axis.dot(up).abs() >= (1.0 - 1e-9) * up.norm();
                let tilted = std::iter::once(pca).chain(
                    (!aligned)
                        .then(|| Self::fit_with_vertical(points, &axis))
                        .flatten(),
                );
                for b in tilted {
                    if best_tilted.is_none_or(|t| b.volume() < t.volume()) {
                        best_tilted = Some(b);
                    }
                }
                if let Some(t) = best_tilted
                    && t.volume() < GRAVITY_PRIOR * best.volume()
                {
                    best = t;
                }
                Some(best)
            }
        }
    }

    /// PCA box: axes = eigenvectors of the covariance, extents = spread of the projections.
    pub fn fit_pca(points: &[Point3<f64>]) -> Option<Self> {
        if points.is_empty() {
            return None;
        }
        let n = points.len() as f64;
        let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
        let mut cov = Matrix3::zeros();
        for p in points {
            let d = p.coords - mean;
            cov += d * d.transpose();
        }
        cov /= n;
        let eig = SymmetricEigen::new(cov);
        // order axes by decreasing variance, right-handed
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut r = Matrix3::from_columns(&[
            eig.eigenvectors.column(idx[0]).into_owned(),
            eig.eigenvectors.column(idx[1]).into_owned(),
            eig.eigenvectors.column(idx[2]).into_owned(),
        ]);
        if r.determinant() < 0.0 {
            let c = -r.column(2);
            r.set_column(2, &c);
        }
        Some(Self::fit_in_frame(points, r))
    }

    /// Tightest box with one axis fixed to `vertical` (rotating calipers on the projected hull;
    /// among rectangles within [`SUPPORT_SLACK`] of the minimum area, the best supported one).
    pub fn fit_with_vertical(points: &[Point3<f64>], vertical: &Vector3<f64>) -> Option<Self> {
        let a = vertical.try_normalize(1e-12)?;
        if points.is_empty() {
            return None;
        }
        let (b1, b2) = plane_basis(&a);
        let p2: Vec<Point2<f64>> = points
            .iter()
            .map(|p| Point2::new(b1.dot(&p.coords), b2.dot(&p.coords)))
            .collect();
        let hull = convex_hull_2d(p2.clone());
        let dir = supported_rectangle(&hull, &p2, SUPPORT_SLACK);
        let e1 = b1 * dir.x + b2 * dir.y;
        let e2 = a.cross(&e1);
        let r = Matrix3::from_columns(&[e1, e2, a]);
        Some(Self::fit_in_frame(points, r))
    }

    /// Box with the given axes (columns of `r`) that tightly contains `points`.
    fn fit_in_frame(points: &[Point3<f64>], r: Matrix3<f64>) -> Self {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        let rt = r.transpose();
        for p in points {
            let l = rt * p.coords;
            lo = lo.inf(&l);
            hi = hi.sup(&l);
        }
        let mid = (lo + hi) * 0.5;
        Self {
            center: Point3::from(r * mid),
            rotation: r,
            extents: hi - lo,
        }
        .canonical()
    }

    /// The box with each interval shrunk by the share of the points' spread that noise of
    /// covariance `noise` (world frame) explains. Along box axis `a` the projections
    /// `l_i = a . p_i` have mean `m` and variance `V`, the noise variance is `N = a^T noise a`, and
    /// the interval `[lo, hi]` becomes `[m + r (lo - m), m + r (hi - m)]` with
    /// `r = sqrt(max(0, 1 - N / V))`: a spread the noise explains entirely collapses to the mean
    /// (which averages the noise out), one much larger than the noise stays (`r ~ 1`). For
    /// points uniform on `[-w/2, w/2]` plus Gaussian noise of variance `N`, `V = w^2 / 12 + N`, so
    /// `r` is the ratio of the noise-free to the observed standard deviation. Unchanged for an
    /// empty cloud or a non-finite `noise`.
    pub fn shrink_by_noise(&self, points: &[Point3<f64>], noise: &Matrix3<f64>) -> Self {
        if points.is_empty() || !noise.iter().all(|x| x.is_finite()) {
            return *self;
        }
        let n = points.len() as f64;
        let mut out = *self;
        for k in 0..3 {
            let a = self.rotation.column(k).into_owned();
            let c = a.dot(&self.center.coords);
            let (mut s, mut ss) = (0.0f64, 0.0f64);
            for p in points {
                let l = a.dot(&p.coords) - c;
                s += l;
                ss += l * l;
            }
            let m = s / n;
            let v = (ss / n - m * m).max(0.0);
            let nv = (a.transpose() * noise * a)[0].max(0.0);
            if !(v > 0.0 && nv > 0.0) {
                continue;
            }
            let r = (1.0 - nv / v).max(0.0).sqrt();
            let (lo, hi) = (-0.5 * self.extents[k], 0.5 * self.extents[k]);
            let (lo, hi) = (m + r * (lo - m), m + r * (hi - m));
            out.center += a * (0.5 * (lo + hi));
            out.extents[k] = hi - lo;
        }
        out
    }

    /// Applies a world-to-world transform given as a point map to the box's corners and refits a
    /// box to them (exact for rigid motions; a tight approximation under Sim(3)/SL(4)).
    pub fn refit_from_corners(
        &self,
        map: impl Fn(&Point3<f64>) -> Option<Point3<f64>>,
    ) -> Option<Self> {
        let pts: Vec<Point3<f64>> = self.corners().iter().filter_map(map).collect();
        if pts.len() < 8 {
            return None;
        }
        Self::fit_pca(&pts)
    }
}

/// Orthonormal `(t1, t2)` spanning the plane normal to unit `n`.
fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = n.cross(&helper).normalize();
    let t2 = n.cross(&t1);
    (t1, t2)
}

/// Area of a convex polygon given as an unordered vertex set (sorted by angle about the centroid).
fn polygon_area_unordered(pts: &mut [Point2<f64>]) -> f64 {
    let c = pts
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords)
        / pts.len() as f64;
    pts.sort_by(|p, q| {
        let ap = (p.y - c.y).atan2(p.x - c.x);
        let aq = (q.y - c.y).atan2(q.x - c.x);
        ap.total_cmp(&aq)
    });
    let mut a = 0.0;
    for i in 0..pts.len() {
        let p = pts[i];
        let q = pts[(i + 1) % pts.len()];
        a += p.x * q.y - q.x * p.y;
    }
    0.5 * a.abs()
}

/// Convex hull (Andrew's monotone chain), counter-clockwise from the lowest `(x, y)`, without
/// collinear points. Points strictly inside the octagon of the extreme points in the eight
/// directions `±x`, `±y`, `±(x + y)`, `±(x - y)` are dropped first (Akl and Toussaint): they are
/// not hull vertices, and on the clouds of a detection (thousands of points, a hull of tens)
/// they are most of them, so the sort runs on few. The hull is the same as without the filter.
pub fn convex_hull_2d(mut pts: Vec<Point2<f64>>) -> Vec<Point2<f64>> {
    if pts.len() > 16 {
        discard_octagon_interior(&mut pts);
    }
    monotone_chain(pts)
}

/// Removes the points strictly inside the convex polygon of the extreme points in eight
/// directions (in the direction's angular order, that is counter-clockwise). "Strictly" with a
/// margin of `1e-12` of the polygon's extent, so that rounding never drops a point on its
/// boundary.
fn discard_octagon_interior(pts: &mut Vec<Point2<f64>>) {
    let dirs: [(f64, f64); 8] = [
        (1.0, 0.0),
        (1.0, 1.0),
        (0.0, 1.0),
        (-1.0, 1.0),
        (-1.0, 0.0),
        (-1.0, -1.0),
        (0.0, -1.0),
        (1.0, -1.0),
    ];
    let mut ext = [pts[0]; 8];
    let mut best = [f64::NEG_INFINITY; 8];
    for p in pts.iter() {
        for (k, &(a, b)) in dirs.iter().enumerate() {
            let s = a * p.x + b * p.y;
            if s > best[k] {
                best[k] = s;
                ext[k] = *p;
            }
        }
    }
    let mut poly: Vec<Point2<f64>> = Vec::with_capacity(8);
    for p in ext {
        if poly.last() != Some(&p) {
            poly.push(p);
        }
    }
    while poly.len() > 1 && poly.first() == poly.last() {
        poly.pop();
    }
    if poly.len() < 3 {
        return;
    }
    let extent = (best[0] + best[4]).max(best[2] + best[6]);
    if !(extent > 0.0 && extent.is_finite()) {
        return;
    }
    // the polygon runs counter-clockwise: p is strictly inside iff it lies left of every edge
    // `a -> b` by more than the margin, `cross(b - a, p - a) > margin`
    let edges: Vec<(Point2<f64>, nalgebra::Vector2<f64>, f64)> = (0..poly.len())
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
            let e = b - a;
            (a, e, 1e-12 * e.norm() * extent)
        })
        .collect();
    pts.retain(|p| {
        !edges.iter().all(|(a, e, margin)| {
            let d = p - a;
            e.x * d.y - e.y * d.x > *margin
        })
    });
}

/// Andrew's monotone chain on all of `pts`.
fn monotone_chain(mut pts: Vec<Point2<f64>>) -> Vec<Point2<f64>> {
    pts.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(2 * pts.len());
    for p in pts.iter() {
        while hull.len() >= 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    let lower = hull.len() + 1;
    for p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    hull.pop();
    hull
}

/// [`OrientedBox::fit_with_vertical`] takes, among the rectangles within this fraction of the
/// minimum area, the one whose sides carry the most points (our choice: 0.1). A single view of a
/// piece of furniture shows two faces: its footprint is an L whose hull is a right triangle, and
/// the rectangle along the hypotenuse ties in area with the one along the faces; the faces are
/// the object's axes (as the sim's ground-truth boxes, and Clio's, are).
pub const SUPPORT_SLACK: f64 = 0.1;

/// Direction of the enclosing rectangle (one side collinear with a hull edge, as in
/// [`min_area_rectangle`]) that, among those with area `<= (1 + slack) * min`, has the most of
/// `points` within 3 % of its larger side from one of its sides (ties: smaller area). At most
/// 2048 points (a regular subsample) are counted.
pub fn supported_rectangle(
    hull: &[Point2<f64>],
    points: &[Point2<f64>],
    slack: f64,
) -> nalgebra::Vector2<f64> {
    let x = nalgebra::Vector2::x();
    if hull.len() < 3 {
        return min_area_rectangle(hull).0;
    }
    // (u, lo_u, hi_u, lo_v, hi_v, area) per hull edge
    let mut rects = Vec::with_capacity(hull.len());
    for i in 0..hull.len() {
        let d = hull[(i + 1) % hull.len()] - hull[i];
        let Some(u) = d.try_normalize(1e-300) else {
            continue;
        };
        let v = nalgebra::Vector2::new(-u.y, u.x);
        let (mut lu, mut hu, mut lv, mut hv) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in hull {
            let (a, b) = (u.dot(&p.coords), v.dot(&p.coords));
            lu = lu.min(a);
            hu = hu.max(a);
            lv = lv.min(b);
            hv = hv.max(b);
        }
        rects.push((u, lu, hu, lv, hv, (hu - lu) * (hv - lv)));
    }
    let Some(min) = rects.iter().map(|r| r.5).min_by(f64::total_cmp) else {
        return x;
    };
    let step = points.len().div_ceil(2048).max(1);
    let (xs, ys): (Vec<f64>, Vec<f64>) = points.iter().step_by(step).map(|p| (p.x, p.y)).unzip();
    let mut best: Option<(usize, f64, nalgebra::Vector2<f64>)> = None;
    for &(u, lu, hu, lv, hv, area) in &rects {
        if area > (1.0 + slack) * min {
            continue;
        }
        let v = nalgebra::Vector2::new(-u.y, u.x);
        let eps = 0.03 * (hu - lu).max(hv - lv);
        // branch-free on coordinate arrays, which vectorizes (a point near a side is a coin
        // flip for a branch predictor)
        let (ux, uy, vx, vy) = (u.x, u.y, v.x, v.y);
        let support: u64 = xs
            .iter()
            .zip(&ys)
            .map(|(&x, &y)| {
                let (a, b) = (ux * x + uy * y, vx * x + vy * y);
                u64::from(
                    ((a - lu).abs() <= eps)
                        | ((hu - a).abs() <= eps)
                        | ((b - lv).abs() <= eps)
                        | ((hv - b).abs() <= eps),
                )
            })
            .sum();
        let support = support as usize;
        let better = match best {
            None => true,
            Some((s, ar, _)) => support > s || (support == s && area < ar),
        };
        if better {
            best = Some((support, area, u));
        }
    }
    best.map_or(x, |b| b.2)
}

/// Minimum-area enclosing rectangle of a convex polygon (rotating calipers: one side is collinear
/// with a hull edge). Returns the unit direction of that side and the area.
pub fn min_area_rectangle(hull: &[Point2<f64>]) -> (nalgebra::Vector2<f64>, f64) {
    let x = nalgebra::Vector2::x();
    if hull.len() < 2 {
        return (x, 0.0);
    }
    if hull.len() == 2 {
        let d = hull[1] - hull[0];
        return (d.try_normalize(1e-300).unwrap_or(x), 0.0);
    }
    let mut best = (x, f64::INFINITY);
    for i in 0..hull.len() {
        let d = hull[(i + 1) % hull.len()] - hull[i];
        let Some(u) = d.try_normalize(1e-300) else {
            continue;
        };
        let v = nalgebra::Vector2::new(-u.y, u.x);
        let (mut lo_u, mut hi_u, mut lo_v, mut hi_v) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in hull {
            let a = u.dot(&p.coords);
            let b = v.dot(&p.coords);
            lo_u = lo_u.min(a);
            hi_u = hi_u.max(a);
            lo_v = lo_v.min(b);
            hi_v = hi_v.max(b);
        }
        let area = (hi_u - lo_u) * (hi_v - lo_v);
        if area < best.1 {
            best = (u, area);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::{convex_hull_2d, monotone_chain};
    use nalgebra::Point2;

    /// The octagon filter changes no hull: equal vertex for vertex to the monotone chain on all
    /// points, on discs, squares with points along their sides (collinear with the octagon's
    /// edges), grids with duplicates, a segment, thin slivers and a rotated rectangle's outline.
    #[test]
    fn octagon_filter_keeps_the_hull() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut clouds: Vec<Vec<Point2<f64>>> = Vec::new();
        for n in [17usize, 40, 300, 3000] {
            // disc
            clouds.push(
                (0..n)
                    .map(|_| {
                        let (r, t) = (rnd() + 0.5, 6.3 * rnd());
                        Point2::new(r.sqrt() * t.cos(), r.sqrt() * t.sin())
                    })
                    .collect(),
            );
            // square with a quarter of the points on its sides
            clouds.push(
                (0..n)
                    .map(|i| match i % 8 {
                        0 => Point2::new(-0.5, rnd()),
                        1 => Point2::new(rnd(), 0.5),
                        _ => Point2::new(rnd(), rnd()),
                    })
                    .collect(),
            );
            // integer grid with duplicates (ties in every extreme direction)
            clouds.push(
                (0..n)
                    .map(|_| Point2::new((10.0 * rnd()).round(), (10.0 * rnd()).round()))
                    .collect(),
            );
            // a segment, and a sliver 1e-9 wide
            clouds.push(
                (0..n)
                    .map(|_| {
                        let x = rnd();
                        Point2::new(x, 2.0 * x)
                    })
                    .collect(),
            );
            clouds.push(
                (0..n)
                    .map(|_| {
                        let x = rnd();
                        Point2::new(x, 0.3 * x + 1e-9 * rnd())
                    })
                    .collect(),
            );
            // a rotated rectangle's outline plus its inside, far from the origin
            clouds.push(
                (0..n)
                    .map(|i| {
                        let (a, b) = if i % 2 == 0 {
                            (rnd(), 0.2 * rnd())
                        } else {
                            (0.5f64.copysign(rnd()), 0.2 * rnd())
                        };
                        let t = 0.7f64;
                        Point2::new(
                            1e3 + t.cos() * a - t.sin() * b,
                            -2e3 + t.sin() * a + t.cos() * b,
                        )
                    })
                    .collect(),
            );
        }
        for (k, c) in clouds.into_iter().enumerate() {
            assert_eq!(convex_hull_2d(c.clone()), monotone_chain(c), "cloud {k}");
        }
    }
}
