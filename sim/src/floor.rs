//! Floor-plane ground truth: obstacle index, occupancy grids, traversable area, shortest paths.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use crate::geometry::{Footprint, Rect};
use crate::ids::RoomId;
use crate::world::World;

/// Uniform bucket grid over footprints (cell 0.5 m) so a point test looks at a few candidates only.
#[derive(Clone, Debug, Default)]
pub(crate) struct FootprintIndex {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    buckets: Vec<Vec<u32>>,
}

impl FootprintIndex {
    pub(crate) fn build(bounds: Rect, items: &[Footprint]) -> Self {
        let cell = 0.5;
        let nx = ((bounds.width() / cell).ceil() as usize).max(1);
        let ny = ((bounds.depth() / cell).ceil() as usize).max(1);
        let mut buckets = vec![Vec::new(); nx * ny];
        for (i, f) in items.iter().enumerate() {
            let b = f.bounds();
            let ix0 = (((b.x0 - bounds.x0) / cell).floor().max(0.0) as usize).min(nx - 1);
            let ix1 = (((b.x1 - bounds.x0) / cell).floor().max(0.0) as usize).min(nx - 1);
            let iy0 = (((b.y0 - bounds.y0) / cell).floor().max(0.0) as usize).min(ny - 1);
            let iy1 = (((b.y1 - bounds.y0) / cell).floor().max(0.0) as usize).min(ny - 1);
            for iy in iy0..=iy1 {
                for ix in ix0..=ix1 {
                    buckets[iy * nx + ix].push(i as u32);
                }
            }
        }
        FootprintIndex {
            x0: bounds.x0,
            y0: bounds.y0,
            cell,
            nx,
            ny,
            buckets,
        }
    }

    /// Whether `(x, y)` is inside any footprint.
    pub(crate) fn hits(&self, items: &[Footprint], x: f64, y: f64) -> bool {
        let fx = (x - self.x0) / self.cell;
        let fy = (y - self.y0) / self.cell;
        if !(fx >= 0.0 && fy >= 0.0) {
            return items.iter().any(|f| f.contains(x, y));
        }
        let (ix, iy) = (fx as usize, fy as usize);
        if ix >= self.nx || iy >= self.ny {
            return items.iter().any(|f| f.contains(x, y));
        }
        self.buckets[iy * self.nx + ix]
            .iter()
            .any(|&i| items[i as usize].contains(x, y))
    }
}

/// A square-cell grid over [`World::bounds`] sampling the ground truth at cell centres.
///
/// Cell `(i, j)` (column `i` along x, row `j` along y) has centre
/// `(origin.x + (i + 0.5) * resolution, origin.y + (j + 0.5) * resolution)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FloorGrid {
    /// Lower-left corner of cell (0, 0).
    pub origin: Point2<f64>,
    /// Cell side (m).
    pub resolution: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `traversable[j * width + i]`: [`World::is_traversable`] at the cell centre.
    pub traversable: Vec<bool>,
    /// `room[j * width + i]`: [`World::room_at`] at the cell centre.
    pub room: Vec<Option<RoomId>>,
}

impl FloorGrid {
    /// Centre of cell `(i, j)`.
    pub fn cell_center(&self, i: usize, j: usize) -> Point2<f64> {
        Point2::new(
            self.origin.x + (i as f64 + 0.5) * self.resolution,
            self.origin.y + (j as f64 + 0.5) * self.resolution,
        )
    }
    /// Cell containing `(x, y)`, if inside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let fx = (x - self.origin.x) / self.resolution;
        let fy = (y - self.origin.y) / self.resolution;
        if fx < 0.0 || fy < 0.0 || !fx.is_finite() || !fy.is_finite() {
            return None;
        }
        let (i, j) = (fx as usize, fy as usize);
        (i < self.width && j < self.height).then_some((i, j))
    }
    /// Traversable area (m^2) = traversable cells x resolution^2.
    pub fn traversable_area(&self) -> f64 {
        self.traversable.iter().filter(|&&t| t).count() as f64 * self.resolution * self.resolution
    }
    /// Centres of all traversable cells.
    pub fn traversable_points(&self) -> Vec<Point2<f64>> {
        let mut out = Vec::new();
        for j in 0..self.height {
            for i in 0..self.width {
                if self.traversable[j * self.width + i] {
                    out.push(self.cell_center(i, j));
                }
            }
        }
        out
    }

    /// Euclidean distance (m, chamfer approximation within 1%) from each cell centre to the nearest
    /// non-traversable cell centre; 0 on non-traversable cells.
    pub fn clearance(&self) -> Vec<f64> {
        let (w, h) = (self.width, self.height);
        let big = f64::INFINITY;
        let mut d: Vec<f64> = self
            .traversable
            .iter()
            .map(|&t| if t { big } else { 0.0 })
            .collect();
        // 5x5 chamfer mask (weights 1, sqrt2, sqrt5) in two raster passes.
        let s2 = std::f64::consts::SQRT_2;
        let s5 = 5f64.sqrt();
        let fwd: [(isize, isize, f64); 8] = [
            (-1, 0, 1.0),
            (-1, -1, s2),
            (0, -1, 1.0),
            (1, -1, s2),
            (-2, -1, s5),
            (-1, -2, s5),
            (1, -2, s5),
            (2, -1, s5),
        ];
        for pass in 0..2 {
            for jj in 0..h {
                for ii in 0..w {
                    let (i, j) = if pass == 0 {
                        (ii, jj)
                    } else {
                        (w - 1 - ii, h - 1 - jj)
                    };
                    let mut best = d[j * w + i];
                    if best == 0.0 {
                        continue;
                    }
                    for &(dx, dy, c) in &fwd {
                        let (dx, dy) = if pass == 0 { (dx, dy) } else { (-dx, -dy) };
                        let ni = i as isize + dx;
                        let nj = j as isize + dy;
                        let v = if ni < 0 || nj < 0 || ni >= w as isize || nj >= h as isize {
                            0.0
                        } else {
                            d[nj as usize * w + ni as usize]
                        };
                        best = best.min(v + c);
                    }
                    d[j * w + i] = best;
                }
            }
        }
        d.iter().map(|v| v * self.resolution).collect()
    }
}

impl World {
    /// Samples traversability and rooms on a grid of cell side `resolution` (m) over [`World::bounds`].
    pub fn floor_grid(&self, resolution: f64) -> FloorGrid {
        let res = if resolution.is_finite() && resolution > 1e-3 {
            resolution
        } else {
            0.05
        };
        let b = self.bounds;
        let width = ((b.width() / res).ceil() as usize).max(1);
        let height = ((b.depth() / res).ceil() as usize).max(1);
        let mut traversable = vec![false; width * height];
        let mut room = vec![None; width * height];
        for j in 0..height {
            let y = b.y0 + (j as f64 + 0.5) * res;
            for i in 0..width {
                let x = b.x0 + (i as f64 + 0.5) * res;
                traversable[j * width + i] = self.is_traversable(x, y);
                room[j * width + i] = self.room_at(x, y);
            }
        }
        FloorGrid {
            origin: Point2::new(b.x0, b.y0),
            resolution: res,
            width,
            height,
            traversable,
            room,
        }
    }

    /// Traversable floor area (m^2), estimated on a 2 cm grid.
    pub fn traversable_area(&self) -> f64 {
        self.floor_grid(0.02).traversable_area()
    }

    /// Length (m) of the shortest collision-free path between two floor points for a point robot
    /// (radius 0) on the ground-truth occupancy grid of cell side `resolution`.
    ///
    /// The path is any-angle (Theta* with exact line-of-sight over grid cells), so the grid adds no
    /// direction bias: the length is within about `2 * resolution` of the true shortest path in the
    /// free space the grid represents. The end points are joined to their cell centres by straight
    /// segments. `None` when an end point is not traversable or no path exists.
    pub fn shortest_floor_path(
        &self,
        a: Point2<f64>,
        b: Point2<f64>,
        resolution: f64,
    ) -> Option<f64> {
        let grid = self.floor_grid(resolution);
        shortest_path_on_grid(&grid.traversable, grid.width, grid.height, &grid, a, b)
            .map(|p| polyline_length(&p))
    }
}

/// Length of a polyline.
pub fn polyline_length(p: &[Point2<f64>]) -> f64 {
    p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

#[derive(Copy, Clone, PartialEq)]
struct HeapItem {
    f: f64,
    idx: usize,
}
impl Eq for HeapItem {}
impl Ord for HeapItem {
    fn cmp(&self, o: &Self) -> Ordering {
        o.f.total_cmp(&self.f).then_with(|| o.idx.cmp(&self.idx))
    }
}
impl PartialOrd for HeapItem {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// Whether the straight segment between two cell centres crosses only free cells (supercover walk).
fn line_of_sight(free: &[bool], w: usize, a: (usize, usize), b: (usize, usize)) -> bool {
    let (mut x, mut y) = (a.0 as i64, a.1 as i64);
    let (x1, y1) = (b.0 as i64, b.1 as i64);
    let dx = (x1 - x).abs();
    let dy = (y1 - y).abs();
    let sx = if x1 > x { 1 } else { -1 };
    let sy = if y1 > y { 1 } else { -1 };
    // Walk cell by cell: compare the crossing times of the next vertical and horizontal grid lines.
    let mut ix = 0i64;
    let mut iy = 0i64;
    while ix < dx || iy < dy {
        let cmp = (1 + 2 * ix) * dy - (1 + 2 * iy) * dx;
        if cmp == 0 {
            // Passes exactly through a corner: both side cells must be free.
            if !free[(y as usize) * w + (x + sx) as usize]
                || !free[((y + sy) as usize) * w + x as usize]
            {
                return false;
            }
            x += sx;
            y += sy;
            ix += 1;
            iy += 1;
        } else if cmp < 0 {
            x += sx;
            ix += 1;
        } else {
            y += sy;
            iy += 1;
        }
        if !free[(y as usize) * w + x as usize] {
            return false;
        }
    }
    true
}

/// Theta* on a boolean grid; returns the polyline from `a` to `b` (through cell centres).
pub(crate) fn shortest_path_on_grid(
    free: &[bool],
    w: usize,
    h: usize,
    grid: &FloorGrid,
    a: Point2<f64>,
    b: Point2<f64>,
) -> Option<Vec<Point2<f64>>> {
    let ca = grid.cell_of(a.x, a.y)?;
    let cb = grid.cell_of(b.x, b.y)?;
    let ia = ca.1 * w + ca.0;
    let ib = cb.1 * w + cb.0;
    if !free[ia] || !free[ib] {
        return None;
    }
    let res = grid.resolution;
    let center = |i: usize| grid.cell_center(i % w, i / w);
    let dist = |i: usize, j: usize| (center(i) - center(j)).norm();
    let mut g = vec![f64::INFINITY; w * h];
    let mut parent = vec![usize::MAX; w * h];
    let mut closed = vec![false; w * h];
    let mut heap = BinaryHeap::new();
    g[ia] = 0.0;
    parent[ia] = ia;
    heap.push(HeapItem {
        f: dist(ia, ib),
        idx: ia,
    });
    while let Some(HeapItem { idx, .. }) = heap.pop() {
        if closed[idx] {
            continue;
        }
        closed[idx] = true;
        if idx == ib {
            break;
        }
        let (x, y) = ((idx % w) as i64, (idx / w) as i64);
        for dy in -1..=1i64 {
            for dx in -1..=1i64 {
                if dx == 0 && dy == 0 {
                    continue;
                }
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let n = ny as usize * w + nx as usize;
                if !free[n] || closed[n] {
                    continue;
                }
                if dx != 0 && dy != 0 {
                    // No corner cutting.
                    if !free[y as usize * w + nx as usize] || !free[ny as usize * w + x as usize] {
                        continue;
                    }
                }
                let p = parent[idx];
                let (cand, par) = if line_of_sight(free, w, (p % w, p / w), (n % w, n / w)) {
                    (g[p] + dist(p, n), p)
                } else {
                    (g[idx] + dist(idx, n), idx)
                };
                if cand < g[n] {
                    g[n] = cand;
                    parent[n] = par;
                    heap.push(HeapItem {
                        f: cand + dist(n, ib),
                        idx: n,
                    });
                }
            }
        }
    }
    if !g[ib].is_finite() {
        return None;
    }
    let mut cells = vec![ib];
    let mut c = ib;
    while c != ia {
        c = parent[c];
        cells.push(c);
    }
    cells.reverse();
    let _ = res;
    let mut pts = Vec::with_capacity(cells.len() + 2);
    pts.push(a);
    pts.extend(cells.iter().map(|&i| center(i)));
    pts.push(b);
    Some(pts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_of_sight_blocks_on_obstacles_and_corners() {
        let w = 5;
        let mut free = vec![true; 25];
        assert!(line_of_sight(&free, w, (0, 0), (4, 4)));
        free[2 * w + 2] = false;
        assert!(!line_of_sight(&free, w, (0, 0), (4, 4)));
        assert!(line_of_sight(&free, w, (0, 0), (4, 0)));
        // Exactly through a corner between two blocked cells: blocked.
        let mut f2 = vec![true; 4];
        f2[1] = false;
        f2[2] = false;
        assert!(!line_of_sight(&f2, 2, (0, 0), (1, 1)));
    }

    #[test]
    fn theta_star_is_any_angle_on_an_empty_grid() {
        let g = FloorGrid {
            origin: Point2::new(0.0, 0.0),
            resolution: 0.1,
            width: 100,
            height: 60,
            traversable: vec![true; 6000],
            room: vec![None; 6000],
        };
        let a = Point2::new(0.05, 0.05);
        let b = Point2::new(9.05, 3.05);
        let p = shortest_path_on_grid(&g.traversable, g.width, g.height, &g, a, b).unwrap();
        assert!((polyline_length(&p) - (b - a).norm()).abs() < 1e-9);
        let c = g.clearance();
        assert!((c[30 * 100 + 50] - 3.05).abs() < 0.05);
    }
}
