//! The shape prior on a chain of projective frames (`sl4_graph::rigidity`): with exact relative
//! measurements the chain is known up to one global SL(4) transform `G`; a full prior on the first
//! frame at its metric anchor leaves `G` with the first frame's distortion, while a similarity
//! prior plus shape factors on every frame average the independent distortions out.

#![allow(clippy::unwrap_used)]

use nalgebra::{DVector, Matrix3, Matrix4, Rotation3, Vector3};
use sl4_graph::{
    AutoFactor, BetweenFactor, FactorGraph, GaussianNoise, Key, LmParams, NoiseModel, PriorFactor,
    SL4, ShapeFactor, ShapeResidual, SimilarityPriorResidual, Values, optimize,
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
        graph.add(
            AutoFactor::new(
                &[key(0)],
                SimilarityPriorResidual::new(&anchor),
                GaussianNoise::isotropic(7, 1e-6).unwrap(),
            )
            .unwrap(),
        );
        let mut sig = [0.05; 9];
        sig[6..].fill(0.007);
        for i in 0..n {
            graph.add(ShapeFactor::new(key(i), GaussianNoise::diagonal(&sig).unwrap()).unwrap());
        }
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
