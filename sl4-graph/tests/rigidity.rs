//! The shape prior on a chain of projective frames (`sl4_graph::rigidity`): with exact relative
//! measurements the chain is known up to one global SL(4) transform `G`; a full prior on the first
//! frame at its metric anchor leaves `G` with the first frame's distortion, while a similarity
//! prior plus shape factors on every frame average the independent distortions out.

#![allow(clippy::unwrap_used)]

use nalgebra::{DVector, Matrix3, Matrix4, Rotation3, Vector3};
use sl4_graph::{
    AutoFactor, BetweenFactor, FactorGraph, GaussianNoise, Key, LmParams, NoiseModel, PriorFactor,
    SL4, ShapeFactor, ShapeResidual, SimilarityPriorResidual, Values, between_noise, optimize,
};

/// xorshift64* uniform in [0, 1) and a Box-Muller normal.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

fn det1(m: Matrix4<f64>) -> Matrix4<f64> {
    m / m.determinant().powf(0.25)
}

/// A distortion `I + ε`: symmetric traceless linear block (entries ~ `affine`), projective row
/// (~ `projective`).
fn distortion(rng: &mut Rng, affine: f64, projective: f64) -> Matrix4<f64> {
    let mut e = Matrix3::from_fn(|_, _| rng.normal() * affine);
    e = (e + e.transpose()) * 0.5;
    e -= Matrix3::identity() * (e.trace() / 3.0);
    let mut d = Matrix4::identity();
    d.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(Matrix3::identity() + e));
    for k in 0..3 {
        d[(3, k)] = rng.normal() * projective;
    }
    det1(d)
}

/// The frames of a walk in the plane: metric poses `S_i` (yaw, position) and distorted frames
/// `X_i = S_i D_i` (world from frame).
fn chain(n: usize, rng: &mut Rng) -> (Vec<Matrix4<f64>>, Vec<Matrix4<f64>>) {
    let (mut s, mut x) = (Vec::new(), Vec::new());
    for i in 0..n {
        let a = i as f64 * 0.21;
        let mut m = Matrix4::identity();
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), a * 1.7);
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(4.0 * a.cos(), 3.0 * a.sin(), 0.9));
        s.push(m);
        x.push(m * distortion(rng, 0.01, 0.002));
    }
    (s, x)
}

/// The pipeline's gauge: a similarity prior on frame 0 at `anchor` and a shape factor (0.05 on
/// stretch and shear, 0.007 on the projective row) on each of the `n` frames.
fn add_similarity_anchor_and_shape_priors(graph: &mut FactorGraph, anchor: &SL4, n: usize) {
    graph.add(
        AutoFactor::new(
            &[Key::<SL4>::new(0)],
            SimilarityPriorResidual::new(anchor),
            GaussianNoise::isotropic(7, 1e-6).unwrap(),
        )
        .unwrap(),
    );
    let mut sig = [0.05; 9];
    sig[6..].fill(0.007);
    for i in 0..n {
        let key = Key::<SL4>::new(i as u64);
        graph.add(ShapeFactor::new(key, GaussianNoise::diagonal(&sig).unwrap()).unwrap());
    }
}

/// Optimizes the chain (betweens exact with sigma 0.002, far tighter than the shape prior's 0.05,
/// plus loops every 10 frames) from the first frame's metric
/// anchor `S_0` (the pipeline treats the first frame as metric); returns the shape error of the
/// world, `|ShapeResidual(G)|` with `G = X̂_i X_i⁻¹`, and its spread over the frames.
fn world_shape_error(shape_prior: bool, seed: u64) -> (f64, f64) {
    let mut rng = Rng(seed);
    let n = 100;
    let (s, x) = chain(n, &mut rng);
    let key = |i: usize| Key::<SL4>::new(i as u64);
    let mut graph = FactorGraph::default();
    let between = |i: usize, j: usize| {
        let z = SL4::from_matrix(det1(x[i].try_inverse().unwrap() * x[j])).unwrap();
        BetweenFactor::new(
            key(i),
            key(j),
            z,
            NoiseModel::gaussian(GaussianNoise::isotropic(15, 0.002).unwrap()),
        )
        .unwrap()
    };
    for i in 1..n {
        graph.add(between(i - 1, i));
        if i >= 10 && i % 10 == 0 {
            graph.add(between(i - 10, i));
        }
    }
    let anchor = SL4::from_matrix(det1(s[0])).unwrap();
    if shape_prior {
        add_similarity_anchor_and_shape_priors(&mut graph, &anchor, n);
    } else {
        graph.add(
            PriorFactor::new(
                key(0),
                anchor.clone(),
                GaussianNoise::isotropic(15, 1e-6).unwrap(),
            )
            .unwrap(),
        );
    }
    // initial values: the chain composed from the anchor (as the pipeline builds it)
    let mut values = Values::new();
    let g0 = anchor.matrix() * x[0].try_inverse().unwrap();
    for (i, xi) in x.iter().enumerate() {
        values.insert(key(i), SL4::from_matrix(det1(g0 * xi)).unwrap());
    }
    let sol = optimize(
        &graph,
        values,
        LmParams {
            max_iterations: 50,
            ..LmParams::default()
        },
    )
    .unwrap();
    let errs: Vec<DVector<f64>> = (0..n)
        .map(|i| {
            let xh = sol.values.get(key(i)).unwrap().matrix().clone_owned();
            ShapeResidual::of(&det1(xh * x[i].try_inverse().unwrap()))
        })
        .collect();
    let mean = errs.iter().map(|e| e.norm()).sum::<f64>() / n as f64;
    let spread = errs
        .iter()
        .map(|e| (e - &errs[0]).norm())
        .fold(0.0f64, f64::max);
    (mean, spread)
}

#[test]
fn shape_priors_average_the_frames_distortions_instead_of_keeping_the_first() {
    let mut ratios = Vec::new();
    for seed in [1u64, 2, 3, 4, 5] {
        let (full, spread_full) = world_shape_error(false, seed * 7919);
        let (shaped, spread_shaped) = world_shape_error(true, seed * 7919);
        // exact betweens: with the full prior the estimate is the truth up to one global
        // transform; the shape priors bend the chain a little (each frame is pulled towards a
        // similarity against its betweens)
        assert!(spread_full < 1e-6, "{spread_full}");
        assert!(spread_shaped < 0.6 * full, "{spread_shaped} vs {full}");
        ratios.push(shaped / full);
        eprintln!("seed {seed}: world shape error {full:.4} (first frame's) -> {shaped:.4}");
    }
    // 100 independent distortions: about 1/10 of one on average (measured 0.12 to 0.20 of the
    // first frame's); asserted below 1/3 per seed
    for r in &ratios {
        assert!(*r < 1.0 / 3.0, "{ratios:?}");
    }
}

/// `hat ξ` split by matrix algebra (not through the basis): similarity part (antisymmetric linear
/// block, translation column, isotropic scale `diag(s, s, s, -3s)`) and shape part (symmetric
/// traceless linear block, projective row); returns their squared Frobenius norms.
fn similarity_and_shape_norms(m: &Matrix4<f64>) -> (f64, f64) {
    let a = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rot = (a - a.transpose()) * 0.5;
    let iso = a.trace() / 3.0;
    let sym = (a + a.transpose()) * 0.5 - Matrix3::identity() * iso;
    let (t, p) = (m.fixed_view::<3, 1>(0, 3), m.fixed_view::<1, 3>(3, 0));
    let scale = 3.0 * iso * iso + m[(3, 3)] * m[(3, 3)];
    (
        rot.norm_squared() + t.norm_squared() + scale,
        sym.norm_squared() + p.norm_squared(),
    )
}

#[test]
fn between_noise_weighs_the_similarity_and_the_shape_part_of_a_residual_apart() {
    let mut rng = Rng(77);
    let (ss, sh) = (0.05, 0.002);
    let noise = between_noise(ss, sh).unwrap();
    for _ in 0..50 {
        let mut m = Matrix4::from_fn(|_, _| rng.normal());
        m -= Matrix4::identity() * (m.trace() / 4.0);
        let (nsim, nshape) = similarity_and_shape_norms(&m);
        // the split is orthogonal: the parts' norms add up to the whole
        assert!((nsim + nshape - m.norm_squared()).abs() < 1e-9 * m.norm_squared());
        let r = DVector::from_column_slice(SL4::<f64>::vee4(&m).as_slice());
        let want = nsim / (ss * ss) + nshape / (sh * sh);
        let got = noise.whiten(&r).norm_squared();
        assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
    }
    // equal sigmas: the isotropic model
    let iso = between_noise(0.05, 0.05).unwrap().information();
    let want = GaussianNoise::isotropic(15, 0.05).unwrap().information();
    assert!((&iso - &want).norm() < 1e-6 * want.norm());
    assert!(between_noise(0.0, 0.1).is_err());
    assert!(between_noise(0.1, f64::NAN).is_err());
}

/// A chain of distorted frames whose between measurements carry similarity noise (the drift of a
/// geometric model's poses: 4 mrad, 1 cm, 0.2 % scale) but exact relative shape, optimized with
/// a similarity prior on the first frame and shape priors on all (the pipeline's graph) and
/// `noise` on every between; returns the mean over frames of the world's local shape error
/// `|ShapeResidual(X̂_i X_i⁻¹)|`.
fn local_shape_error(noise: &GaussianNoise, seed: u64) -> f64 {
    let mut rng = Rng(seed);
    let n = 60;
    let (s, x) = chain(n, &mut rng);
    let key = |i: usize| Key::<SL4>::new(i as u64);
    let mut graph = FactorGraph::default();
    let between = |i: usize, j: usize, rng: &mut Rng| {
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let r = Rotation3::new(axis * 0.004 / 3f64.sqrt());
        let mut drift = Matrix4::identity();
        drift
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r.matrix() * (1.0 + 0.002 * rng.normal())));
        for k in 0..3 {
            drift[(k, 3)] = 0.01 * rng.normal();
        }
        let z = SL4::from_matrix(det1(x[i].try_inverse().unwrap() * x[j] * drift)).unwrap();
        BetweenFactor::new(key(i), key(j), z, NoiseModel::gaussian(noise.clone())).unwrap()
    };
    for i in 1..n {
        let f = between(i - 1, i, &mut rng);
        graph.add(f);
    }
    let anchor = SL4::from_matrix(det1(s[0])).unwrap();
    add_similarity_anchor_and_shape_priors(&mut graph, &anchor, n);
    let mut values = Values::new();
    let g0 = anchor.matrix() * x[0].try_inverse().unwrap();
    for (i, xi) in x.iter().enumerate() {
        values.insert(key(i), SL4::from_matrix(det1(g0 * xi)).unwrap());
    }
    let params = LmParams {
        max_iterations: 50,
        ..LmParams::default()
    };
    let sol = optimize(&graph, values, params).unwrap();
    (0..n)
        .map(|i| {
            let xh = sol.values.get(key(i)).unwrap().matrix().clone_owned();
            ShapeResidual::of(&det1(xh * x[i].try_inverse().unwrap())).norm()
        })
        .sum::<f64>()
        / n as f64
}

#[test]
fn a_tight_shape_sigma_on_the_betweens_keeps_the_chains_measured_shapes() {
    for seed in [11u64, 12, 13] {
        let iso = local_shape_error(&GaussianNoise::isotropic(15, 0.05).unwrap(), seed);
        let split = local_shape_error(&between_noise(0.05, 0.002).unwrap(), seed);
        eprintln!("seed {seed}: local shape error {iso:.5} (isotropic 0.05) -> {split:.5} (split)");
        // isotropic: each frame's shape prior pulls it towards a similarity against the chain, so
        // frames keep a part of their own 1 % distortion; split: only the world's common shape
        // is left, the mean of 60 distortions (about 1/8 of one)
        assert!(split < 0.5 * iso, "{split} vs {iso}");
    }
}
