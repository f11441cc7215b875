//! Initial values: chain composition along odometry, and linear synchronization.

use crate::error::{Error, Result};
use crate::io::Edge;
use crate::lie::{LieGroup, SE3, SL4, Variable, so3};
use crate::sparse::BlockPattern;
use nalgebra::{DMatrix, Matrix3, Matrix4, Vector3};
use std::collections::{BTreeMap, HashMap, VecDeque};

/// Composes measurements along a spanning tree from `root`: `X_to = X_from · Z` (or
/// `X_from = X_to · Z⁻¹` when walking an edge backwards). Odometry edges (ids differing by one)
/// are preferred over loop closures (0-1 breadth-first search), so a ring is initialized by
/// its odometry chain as gtsam users usually do.
///
/// # Errors
/// [`Error::Unreachable`] for a node the edges do not connect to the root.
pub fn chain_initialization<G: Variable>(
    edges: &[Edge<G>],
    root: u64,
    root_value: G,
) -> Result<BTreeMap<u64, G>> {
    let mut adj: HashMap<u64, Vec<(usize, bool)>> = HashMap::new();
    for (k, e) in edges.iter().enumerate() {
        adj.entry(e.from).or_default().push((k, true));
        adj.entry(e.to).or_default().push((k, false));
    }
    let mut dist: HashMap<u64, usize> = HashMap::new();
    let mut parent: HashMap<u64, (usize, bool)> = HashMap::new();
    let mut out = BTreeMap::new();
    let mut dq = VecDeque::new();
    dist.insert(root, 0);
    dq.push_back(root);
    while let Some(u) = dq.pop_front() {
        if out.contains_key(&u) {
            continue;
        }
        let value = match parent.get(&u) {
            None => root_value.clone(),
            Some(&(k, forward)) => {
                let e = &edges[k];
                if forward {
                    out.get(&e.from)
                        .map(|x: &G| x.compose(&e.measured))
                        .ok_or(Error::Unreachable(u))?
                } else {
                    out.get(&e.to)
                        .map(|x: &G| x.compose(&e.measured.inverse()))
                        .ok_or(Error::Unreachable(u))?
                }
            }
        };
        out.insert(u, value);
        let du = dist[&u];
        for &(k, forward) in adj.get(&u).map(Vec::as_slice).unwrap_or(&[]) {
            let e = &edges[k];
            let v = if forward { e.to } else { e.from };
            if out.contains_key(&v) {
                continue;
            }
            let w = usize::from(e.from.abs_diff(e.to) != 1);
            let dv = du + w;
            if dist.get(&v).is_none_or(|&d| dv < d) {
                dist.insert(v, dv);
                parent.insert(v, (k, forward));
                if w == 0 {
                    dq.push_front(v);
                } else {
                    dq.push_back(v);
                }
            }
        }
    }
    for e in edges {
        for id in [e.from, e.to] {
            if !out.contains_key(&id) {
                return Err(Error::Unreachable(id));
            }
        }
    }
    Ok(out)
}

/// Linear least squares for matrices `X_i` (n×n) with `X_i Z_ij ≈ X_j` for every edge and
/// `X_root` given (rows decouple, so it is one sparse SPD system with n right-hand sides).
///
/// # Errors
/// Unreachable nodes (singular system) and solver failures.
pub fn linear_matrix_sync(
    n: usize,
    edges: &[(u64, u64, DMatrix<f64>)],
    root: u64,
    root_value: &DMatrix<f64>,
) -> Result<BTreeMap<u64, DMatrix<f64>>> {
    let mut ids: Vec<u64> = edges.iter().flat_map(|e| [e.0, e.1]).collect();
    ids.sort_unstable();
    ids.dedup();
    let unknown: Vec<u64> = ids.iter().copied().filter(|&i| i != root).collect();
    let index: HashMap<u64, usize> = unknown.iter().enumerate().map(|(k, i)| (*i, k)).collect();
    let pairs = edges
        .iter()
        .filter_map(|(a, b, _)| Some((*index.get(a)?, *index.get(b)?)));
    let pattern = BlockPattern::new(&vec![n; unknown.len()], pairs)?;
    let mut h = vec![0.0; pattern.nnz()];
    let total = pattern.n;
    // rhs column r holds row r of the unknowns (as column vectors u = xᵀ)
    let mut rhs = vec![0.0; total * n];
    let id = DMatrix::<f64>::identity(n, n);
    for (a, b, z) in edges {
        // residual: Zᵀ u_a − u_b ; d/du_a = Zᵀ, d/du_b = −I
        let ja = z.transpose();
        let ia = index.get(a).copied();
        let ib = index.get(b).copied();
        if let Some(i) = ia {
            pattern.add_block(&mut h, i, i, &(z * z.transpose()));
        }
        if let Some(j) = ib {
            pattern.add_block(&mut h, j, j, &id);
        }
        if let (Some(i), Some(j)) = (ia, ib) {
            pattern.add_block(&mut h, i, j, &(-z));
        }
        // known parts move to the right-hand side: −Jᵀ (known residual)
        for r in 0..n {
            let known: nalgebra::DVector<f64> = match (ia, ib) {
                (None, Some(_)) => &ja * root_value.row(r).transpose(),
                (Some(_), None) => -root_value.row(r).transpose(),
                _ => continue,
            };
            if let Some(i) = ia {
                let g = z * &known; // Jaᵀ = Z
                for k in 0..n {
                    rhs[r * total + pattern.offsets[i] + k] -= g[k];
                }
            }
            if let Some(j) = ib {
                for k in 0..n {
                    rhs[r * total + pattern.offsets[j] + k] += known[k];
                }
            }
        }
    }
    pattern.solve_in_place(&h, &mut rhs, n)?;
    let mut out = BTreeMap::new();
    out.insert(root, root_value.clone());
    for (k, idv) in unknown.iter().enumerate() {
        let off = pattern.offsets[k];
        let m = DMatrix::from_fn(n, n, |r, c| rhs[r * total + off + c]);
        out.insert(*idv, m);
    }
    Ok(out)
}

/// Linear SL(4) synchronization in the spirit of gtsam's `fastSyncSL4`: solve
/// `X_i Z_ij ≈ X_j` (unweighted) for all 4x4 matrices with the root fixed, then normalize each by
/// `det^{1/4}`.
///
/// # Errors
/// [`Error::NonPositiveDeterminant`] if a solved matrix has `det <= 0` (use
/// [`chain_initialization`] then), and the errors of [`linear_matrix_sync`].
pub fn linear_sync_sl4(
    edges: &[Edge<SL4>],
    root: u64,
    root_value: &SL4,
) -> Result<BTreeMap<u64, SL4>> {
    let e: Vec<(u64, u64, DMatrix<f64>)> = edges
        .iter()
        .map(|e| (e.from, e.to, e.measured.to_matrix()))
        .collect();
    let sol = linear_matrix_sync(4, &e, root, &root_value.to_matrix())?;
    sol.into_iter()
        .map(|(k, m)| {
            Ok((
                k,
                SL4::from_matrix(Matrix4::from_column_slice(m.as_slice()))?,
            ))
        })
        .collect()
}

/// Linear SE(3) synchronization (like gtsam's `fastSyncPose3`'s rotation step): rotations from
/// `R_i Z_ij ≈ R_j` projected onto SO(3), then translations from `t_j − t_i ≈ R_i t_ij` by linear
/// least squares.
///
/// # Errors
/// Those of [`linear_matrix_sync`].
pub fn linear_sync_se3(
    edges: &[Edge<SE3>],
    root: u64,
    root_value: &SE3,
) -> Result<BTreeMap<u64, SE3>> {
    let e: Vec<(u64, u64, DMatrix<f64>)> = edges
        .iter()
        .map(|e| {
            (
                e.from,
                e.to,
                DMatrix::from_column_slice(3, 3, e.measured.rotation.as_slice()),
            )
        })
        .collect();
    let r0 = DMatrix::from_column_slice(3, 3, root_value.rotation.as_slice());
    let rots: BTreeMap<u64, Matrix3<f64>> = linear_matrix_sync(3, &e, root, &r0)?
        .into_iter()
        .map(|(k, m)| (k, so3::project(&Matrix3::from_column_slice(m.as_slice()))))
        .collect();
    // translations: Laplacian system
    let unknown: Vec<u64> = rots.keys().copied().filter(|&k| k != root).collect();
    let index: HashMap<u64, usize> = unknown.iter().enumerate().map(|(k, i)| (*i, k)).collect();
    let pairs = edges
        .iter()
        .filter_map(|e| Some((*index.get(&e.from)?, *index.get(&e.to)?)));
    let pattern = BlockPattern::new(&vec![1; unknown.len()], pairs)?;
    let mut h = vec![0.0; pattern.nnz()];
    let total = pattern.n;
    let mut rhs = vec![0.0; total * 3];
    let one = DMatrix::from_element(1, 1, 1.0);
    let mone = DMatrix::from_element(1, 1, -1.0);
    for e in edges {
        let d: Vector3<f64> = rots[&e.from] * e.measured.translation; // t_to − t_from
        let ia = index.get(&e.from).copied();
        let ib = index.get(&e.to).copied();
        let mut known = d;
        if ia.is_none() {
            known += root_value.translation;
        }
        if ib.is_none() {
            known -= root_value.translation;
        }
        if let Some(i) = ia {
            pattern.add_block(&mut h, i, i, &one);
            for c in 0..3 {
                rhs[c * total + i] -= known[c];
            }
        }
        if let Some(j) = ib {
            pattern.add_block(&mut h, j, j, &one);
            for c in 0..3 {
                rhs[c * total + j] += known[c];
            }
        }
        if let (Some(i), Some(j)) = (ia, ib) {
            pattern.add_block(&mut h, i, j, &mone);
        }
    }
    pattern.solve_in_place(&h, &mut rhs, 3)?;
    let mut out = BTreeMap::new();
    for (k, r) in rots {
        let t = match index.get(&k) {
            Some(&i) => Vector3::new(rhs[i], rhs[total + i], rhs[2 * total + i]),
            None => root_value.translation,
        };
        out.insert(k, SE3::new(r, t));
    }
    Ok(out)
}
