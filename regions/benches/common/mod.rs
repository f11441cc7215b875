//! Shared input builders for the benches, the tests and `scripts/compare_peers.py`
//! (`tests/peers/fixtures.py` is the same generator in Python, bit for bit).
#![allow(dead_code)]

use petgraph::graph::UnGraph;
use regions::PlaceStat;

/// SplitMix64: a tiny generator that Python reproduces exactly.
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// Next 64-bit value.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1) with 53 bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }
    /// Standard normal (Box-Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A places-like graph: `side x side` tiles of 1 m on a grid, jittered by up to +-0.2 m, edges
/// between 8-neighbours closer than 1.5 m, weight `1 / distance`. Node `r * side + c`.
/// Rooms: blocks of `room x room` tiles; edges crossing a room boundary are dropped except one
/// door per boundary segment (at its middle), when `walls` is true.
pub fn places_like_graph(
    side: usize,
    room: usize,
    walls: bool,
    seed: u64,
) -> (UnGraph<[f64; 3], f64>, Vec<usize>) {
    let mut rng = SplitMix64(seed);
    let mut g = UnGraph::<[f64; 3], f64>::with_capacity(side * side, 4 * side * side);
    let mut room_of = Vec::with_capacity(side * side);
    for r in 0..side {
        for c in 0..side {
            let jx = (rng.uniform() - 0.5) * 0.4;
            let jy = (rng.uniform() - 0.5) * 0.4;
            g.add_node([c as f64 + jx, r as f64 + jy, 0.0]);
            room_of.push((r / room) * side.div_ceil(room) + c / room);
        }
    }
    let door = room / 2;
    for r in 0..side {
        for c in 0..side {
            let i = r * side + c;
            for (dr, dc) in [(0i64, 1i64), (1, -1), (1, 0), (1, 1)] {
                let (r2, c2) = (r as i64 + dr, c as i64 + dc);
                if r2 < 0 || c2 < 0 || r2 >= side as i64 || c2 >= side as i64 {
                    continue;
                }
                let j = r2 as usize * side + c2 as usize;
                let (a, b) = (
                    g[petgraph::graph::NodeIndex::new(i)],
                    g[petgraph::graph::NodeIndex::new(j)],
                );
                let d2 = (a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]);
                if d2 >= 2.25 {
                    continue;
                }
                if walls && room_of[i] != room_of[j] {
                    // a door: straight edges through the middle of the shared wall only
                    let straight = dr == 0 || dc == 0;
                    let at_door = if dr == 0 {
                        r % room == door
                    } else {
                        c % room == door
                    };
                    if !(straight && at_door) {
                        continue;
                    }
                }
                g.add_edge(
                    petgraph::graph::NodeIndex::new(i),
                    petgraph::graph::NodeIndex::new(j),
                    1.0 / d2.sqrt(),
                );
            }
        }
    }
    (g, room_of)
}

/// Unit direction of category `c` in `dim` dimensions: a fixed pseudo-random unit vector.
pub fn category_direction(c: usize, dim: usize) -> Vec<f32> {
    let mut rng = SplitMix64(0xC0FFEE + c as u64);
    let v: Vec<f64> = (0..dim).map(|_| rng.normal()).collect();
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.iter().map(|x| (x / n) as f32).collect()
}

/// Place statistics for a places-like graph: each place's mean is its room category's direction
/// plus noise (`noise` per-coordinate std relative to 1/sqrt(dim)), renormalized; kappa in [5, 50).
/// Room `r` has category `room_category[r]`.
pub fn place_stats(
    g: &UnGraph<[f64; 3], f64>,
    room_of: &[usize],
    room_category: &[usize],
    dim: usize,
    noise: f64,
    seed: u64,
) -> Vec<PlaceStat> {
    let dirs: Vec<Vec<f32>> = (0..=room_category.iter().copied().max().unwrap_or(0))
        .map(|c| category_direction(c, dim))
        .collect();
    let mut rng = SplitMix64(seed);
    let s = noise / (dim as f64).sqrt();
    g.node_indices()
        .map(|n| {
            let d = &dirs[room_category[room_of[n.index()]]];
            let v: Vec<f64> = d.iter().map(|&x| f64::from(x) + s * rng.normal()).collect();
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            let kappa = 5.0 + 45.0 * rng.uniform();
            PlaceStat::new(v.iter().map(|x| (x / norm) as f32).collect(), kappa, g[n])
        })
        .collect()
}

/// Deterministic bimodal 1-D data (the GMM fixture): `n0` draws of N(0, 1) and `n1` of N(4, 0.5^2).
pub fn bimodal(n0: usize, n1: usize, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix64(seed);
    let mut v: Vec<f64> = (0..n0).map(|_| rng.normal()).collect();
    v.extend((0..n1).map(|_| 4.0 + 0.5 * rng.normal()));
    v
}
