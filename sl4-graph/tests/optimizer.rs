//! Optimizer tests: gtsam 4.3 peer comparisons on shared files, robust kernels, generic residuals,
//! incremental use, stopping reasons.

#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use nalgebra::{DMatrix, DVector, Vector3};
use sl4_graph::factor::{
    AutoFactor, BetweenFactor, Factor, FactorGraph, PriorFactor, Residual, ResidualKind,
};
use sl4_graph::init::{chain_initialization, linear_sync_sl4};
use sl4_graph::io::{GraphFile, read_graph};
use sl4_graph::lie::{LieGroup, SE3, SL4, Sim3, Variable};
use sl4_graph::linalg::{Real, c};
use sl4_graph::noise::{GaussianNoise, NoiseModel, RobustKernel};
use sl4_graph::problem::Problem;
use sl4_graph::values::{Key, Values};
use sl4_graph::{LmParams, Method, Optimizer, Termination};
use std::path::Path;

/// Target of the issue: our final error at most 0.1 % above gtsam's LM.
const REL_TOL: f64 = 1e-3;

fn gtsam_result(path: &Path) -> serde_json::Value {
    let out = common::run_peer("gtsam_optimize.py", &[path.to_str().expect("utf8 path")]);
    serde_json::from_str(out.trim()).expect("json from gtsam_optimize.py")
}

fn ours(path: &Path) -> (f64, f64, usize) {
    let problem = Problem::from_file(read_graph(path).expect("read")).expect("problem");
    let sol = Optimizer::default()
        .optimize(&problem.graph, problem.values.clone())
        .expect("optimize");
    assert!(sol.termination.converged(), "{:?}", sol.termination);
    (sol.initial_error, sol.final_error, sol.iterations)
}

fn compare_with_gtsam(path: &Path) {
    let g = gtsam_result(path);
    let (init, fin, iters) = ours(path);
    let g_init = g["initial_error"].as_f64().expect("initial_error");
    let g_fin = g["final_error"].as_f64().expect("final_error");
    eprintln!(
        "{}: ours initial {init} final {fin} ({iters} it); gtsam initial {g_init} final {g_fin}",
        path.display()
    );
    // same problem: identical initial error (up to the gtsam prior on the first pose)
    assert!(
        (init - g_init).abs() <= 1e-9 * g_init.max(1.0),
        "initial errors differ"
    );
    assert!(
        fin <= g_fin * (1.0 + REL_TOL),
        "final error {fin} > gtsam {g_fin} + 0.1%"
    );
}

#[test]
fn pose3example_matches_gtsam() {
    compare_with_gtsam(&common::gtsam_data().join("pose3example.txt"));
}

/// sphere2500 (2500 poses, 4949 edges) from the odometry chain: about 10 s in the dev profile.
#[test]
fn sphere2500_matches_gtsam() {
    compare_with_gtsam(&common::gtsam_data().join("sphere2500.txt"));
}

fn ring(n: usize, dir: &Path) -> std::path::PathBuf {
    let p = dir.join(format!("ring{n}.sl4"));
    common::run_peer(
        "make_sl4_ring.py",
        &[&n.to_string(), p.to_str().expect("utf8"), "--seed", "3"],
    );
    p
}

#[test]
fn sl4_rings_match_gtsam() {
    let dir = tempfile::tempdir().expect("tempdir");
    for n in [50, 500] {
        compare_with_gtsam(&ring(n, dir.path()));
    }
}

#[test]
fn linear_sync_sl4_is_close_to_gtsam_fast_sync() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = ring(500, dir.path());
    let GraphFile::Sl4(pg) = read_graph(&path).expect("read") else {
        panic!("not an SL4 file")
    };
    // the file's vertices are gtsam.fastSyncSL4's answer
    let graph = pg.factor_graph(ResidualKind::Chart, None).expect("graph");
    let gtsam_sync = graph.error(&pg.values()).expect("error");
    let mine = linear_sync_sl4(&pg.edges, 0, &pg.vertices[&0]).expect("sync");
    let mut v = Values::new();
    for (k, x) in mine {
        v.insert(Key::<SL4>::new(k), x);
    }
    let my_sync = graph.error(&v).expect("error");
    // chain composition for reference
    let chain = chain_initialization(&pg.edges, 0, pg.vertices[&0].clone()).expect("chain");
    let mut vc = Values::new();
    for (k, x) in chain {
        vc.insert(Key::<SL4>::new(k), x);
    }
    let chain_err = graph.error(&vc).expect("error");
    eprintln!("sync error: ours {my_sync}, gtsam fastSyncSL4 {gtsam_sync}, chain {chain_err}");
    assert!(
        my_sync <= 2.0 * gtsam_sync,
        "linear sync much worse than gtsam's"
    );
    assert!(my_sync < chain_err);
}

fn se3(w: [f64; 3], t: [f64; 3]) -> SE3 {
    SE3::exp(&DVector::from_column_slice(&[
        w[0], w[1], w[2], t[0], t[1], t[2],
    ]))
}

/// A small SE(3) loop with one wrong loop closure.
fn loop_with_outlier(robust: Option<RobustKernel>) -> (FactorGraph, Values, Vec<SE3>) {
    let n = 12;
    let step = se3(
        [0.0, 0.0, 2.0 * std::f64::consts::PI / n as f64],
        [1.0, 0.0, 0.0],
    );
    let truth: Vec<SE3> = (0..n)
        .scan(SE3::identity(), |x, _| {
            let out = x.clone();
            *x = x.compose(&step);
            Some(out)
        })
        .collect();
    let noise = GaussianNoise::isotropic(6, 0.05).expect("sigma");
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    for i in 0..n {
        let j = (i + 1) % n;
        let z = truth[i].between(&truth[j]);
        graph.add(
            BetweenFactor::new(Key::new(i as u64), Key::new(j as u64), z, noise.clone())
                .expect("f"),
        );
        values.insert(
            Key::<SE3>::new(i as u64),
            truth[i].oplus(&DVector::from_element(6, 0.02)),
        );
    }
    // outlier: claims nodes 0 and 6 coincide
    let model = NoiseModel {
        gaussian: noise,
        robust,
    };
    graph.add(
        BetweenFactor::new(Key::<SE3>::new(0), Key::new(6), SE3::identity(), model).expect("f"),
    );
    graph.fix(0);
    values.insert(Key::<SE3>::new(0), truth[0].clone());
    (graph, values, truth)
}

fn trajectory_error(v: &Values, truth: &[SE3]) -> f64 {
    truth
        .iter()
        .enumerate()
        .map(|(i, t)| {
            (v.get(Key::<SE3>::new(i as u64)).expect("v").translation - t.translation).norm()
        })
        .fold(0.0, f64::max)
}

#[test]
fn robust_kernels_reject_an_outlier_loop_closure() {
    let (g, v, truth) = loop_with_outlier(None);
    let plain = Optimizer::default().optimize(&g, v).expect("opt");
    let plain_err = trajectory_error(&plain.values, &truth);
    for k in [
        RobustKernel::Cauchy(1.0),
        RobustKernel::GemanMcClure(1.0),
        RobustKernel::Huber(1.0),
    ] {
        let (g, v, truth) = loop_with_outlier(Some(k));
        let sol = Optimizer::default().optimize(&g, v).expect("opt");
        let err = trajectory_error(&sol.values, &truth);
        eprintln!("{k:?}: max position error {err} (plain {plain_err})");
        assert!(err < plain_err, "{k:?} did not help");
        if !matches!(k, RobustKernel::Huber(_)) {
            // redescending kernels ignore the outlier almost entirely
            assert!(err < 0.1, "{k:?}: {err}");
        }
    }
}

#[test]
fn robust_weights_are_derivatives_of_the_losses() {
    for k in [
        RobustKernel::Cauchy(0.7),
        RobustKernel::GemanMcClure(1.3),
        RobustKernel::Huber(0.9),
    ] {
        for e in [0.1, 0.5, 1.0, 2.0, 5.0] {
            let h = 1e-6;
            let d = (k.loss(e + h) - k.loss(e - h)) / (2.0 * h);
            assert!((d / e - k.weight(e)).abs() < 1e-6, "{k:?} at {e}");
        }
    }
}

/// The SE(3) between residual written once, generic over the scalar.
struct GenericBetween(SE3);
impl Residual<SE3> for GenericBetween {
    fn dim(&self) -> usize {
        6
    }
    fn residual<T: Real>(&self, x: &[SE3<T>]) -> DVector<T> {
        let z: SE3<T> = self.0.cast();
        z.between(&x[0].between(&x[1])).log()
    }
}

/// A residual on SL(4) written once: the homogeneous image of a point.
struct PointResidual {
    p: nalgebra::Vector4<f64>,
    q: Vector3<f64>,
}
impl Residual<SL4> for PointResidual {
    fn dim(&self) -> usize {
        3
    }
    fn residual<T: Real>(&self, x: &[SL4<T>]) -> DVector<T> {
        let y = x[0].matrix() * self.p.map(c::<T>);
        DVector::from_fn(3, |i, _| y[i] / y[3] - c::<T>(self.q[i]))
    }
}

#[test]
fn generic_residual_matches_analytic_factor() {
    let noise = GaussianNoise::isotropic(6, 0.1).expect("sigma");
    let z = se3([0.1, -0.2, 0.3], [1.0, 2.0, -0.5]);
    let analytic =
        BetweenFactor::new(Key::<SE3>::new(1), Key::new(2), z.clone(), noise.clone()).expect("f");
    let auto =
        AutoFactor::new(&[Key::<SE3>::new(1), Key::new(2)], GenericBetween(z), noise).expect("f");
    let mut v = Values::new();
    v.insert(Key::new(1), se3([0.5, 0.1, -0.4], [0.3, 0.2, 0.1]));
    v.insert(Key::new(2), se3([0.7, -0.3, 0.2], [1.2, 2.5, -0.1]));
    let (r1, j1) = analytic.linearize(&v).expect("lin");
    let (r2, j2) = auto.linearize(&v).expect("lin");
    assert!((r1 - r2).amax() < 1e-12);
    for (a, b) in j1.iter().zip(&j2) {
        assert!((a - b).amax() < 1e-9, "{a} vs {b}");
    }
}

#[test]
fn generic_sl4_residual_recovers_a_homography() {
    let truth = SL4::exp(&DVector::from_fn(15, |i, _| {
        0.05 * ((i as f64) - 7.0) / 7.0
    }));
    let mut graph = FactorGraph::new();
    let noise = GaussianNoise::isotropic(3, 0.01).expect("sigma");
    for k in 0..12 {
        let f = k as f64;
        let p = nalgebra::Vector4::new((f * 0.7).sin(), (f * 1.3).cos(), 1.0 + 0.1 * f, 1.0);
        let y = truth.matrix() * p;
        let q = Vector3::new(y.x / y.w, y.y / y.w, y.z / y.w);
        graph.add(
            AutoFactor::new(&[Key::<SL4>::new(0)], PointResidual { p, q }, noise.clone())
                .expect("f"),
        );
    }
    let mut v = Values::new();
    v.insert(Key::<SL4>::new(0), SL4::identity());
    let sol = Optimizer::default().optimize(&graph, v).expect("opt");
    let est = sol.values.get(Key::<SL4>::new(0)).expect("value");
    assert!(sol.final_error < 1e-12, "{}", sol.final_error);
    assert!((est.matrix() - truth.matrix()).amax() < 1e-6);
}

/// Factor Jacobians (chart and log residuals, priors) against central differences through each
/// group's retraction.
fn check_factor<G: Variable>(f: &dyn Factor, values: &Values) {
    let (r0, jacs) = f.linearize(values).expect("lin");
    for (a, key) in f.keys().iter().enumerate() {
        let x: &G = values.get_id(*key).expect("v");
        let mut num = DMatrix::zeros(r0.len(), G::DIM);
        for k in 0..G::DIM {
            let h = 1e-6;
            let mut d = vec![0.0; G::DIM];
            d[k] = h;
            let mut vp = values.clone();
            vp.insert(Key::<G>::new(*key), x.retract(&d));
            d[k] = -h;
            let mut vm = values.clone();
            vm.insert(Key::<G>::new(*key), x.retract(&d));
            let col = (f.residual(&vp).expect("r") - f.residual(&vm).expect("r")) / (2.0 * h);
            num.set_column(k, &col);
        }
        let err = (&jacs[a] - &num).amax();
        assert!(err < 1e-5 * (1.0 + num.amax()), "key {a}: {err}");
    }
}

fn factor_suite<G: Variable>(x: G, y: G, z: G) {
    let noise = GaussianNoise::isotropic(G::DIM, 0.1).expect("sigma");
    let mut v = Values::new();
    v.insert(Key::<G>::new(0), x);
    v.insert(Key::<G>::new(1), y);
    for kind in [ResidualKind::Chart, ResidualKind::Log] {
        let b = BetweenFactor::with_kind(
            Key::<G>::new(0),
            Key::new(1),
            z.clone(),
            noise.clone(),
            kind,
        )
        .expect("f");
        check_factor::<G>(&b, &v);
        let p =
            PriorFactor::with_kind(Key::<G>::new(1), z.clone(), noise.clone(), kind).expect("f");
        check_factor::<G>(&p, &v);
    }
}

#[test]
fn factor_jacobians_for_every_group() {
    let t =
        |n: usize, s: f64| DVector::from_fn(n, |i, _| s * (((i * 7 + 3) % 11) as f64 / 11.0 - 0.5));
    factor_suite(
        SE3::exp(&t(6, 1.0)),
        SE3::exp(&t(6, -0.7)),
        SE3::exp(&t(6, 0.4)),
    );
    factor_suite(
        Sim3::exp(&t(7, 1.0)),
        Sim3::exp(&t(7, -0.7)),
        Sim3::exp(&t(7, 0.4)),
    );
    factor_suite(
        SL4::exp(&t(15, 1.0)),
        SL4::exp(&t(15, -0.7)),
        SL4::exp(&t(15, 0.4)),
    );
}

#[test]
fn incremental_reoptimization_reuses_structure() {
    let (g, v, _) = loop_with_outlier(Some(RobustKernel::Cauchy(1.0)));
    let mut opt = Optimizer::default();
    let s1 = opt.optimize(&g, v).expect("opt");
    assert_eq!(opt.structure_builds, 1);
    // same graph again, warm-started: no rebuild
    let s2 = opt.optimize(&g, s1.values.clone()).expect("opt");
    assert_eq!(opt.structure_builds, 1);
    assert!(s2.final_error <= s1.final_error + 1e-12);
    // grow the graph: a new node and factor, re-optimize from the last values
    let mut g2 = g;
    let mut v2 = s2.values.clone();
    let last: SE3 = v2.get(Key::<SE3>::new(11)).expect("v").clone();
    let z = se3([0.0, 0.0, 0.1], [1.0, 0.0, 0.0]);
    v2.insert(Key::<SE3>::new(12), last.compose(&z));
    g2.add(
        BetweenFactor::new(
            Key::<SE3>::new(11),
            Key::new(12),
            z,
            GaussianNoise::isotropic(6, 0.05).expect("s"),
        )
        .expect("f"),
    );
    let s3 = opt.optimize(&g2, v2).expect("opt");
    assert_eq!(opt.structure_builds, 2);
    assert!(s3.termination.converged());
}

#[test]
fn giving_up_returns_best_values_and_reason() {
    let path = common::gtsam_data().join("pose3example.txt");
    let problem = Problem::from_file(read_graph(&path).expect("read")).expect("problem");
    let params = LmParams {
        max_iterations: 1,
        ..LmParams::default()
    };
    let sol = Optimizer::new(params)
        .optimize(&problem.graph, problem.values.clone())
        .expect("opt");
    assert_eq!(sol.termination, Termination::MaxIterations);
    assert!(!sol.termination.converged());
    assert!(sol.final_error < sol.initial_error);
    assert!((problem.graph.error(&sol.values).expect("e") - sol.final_error).abs() < 1e-9);
    // a factor on a variable without a value is an input error
    let mut g = FactorGraph::new();
    g.add(
        PriorFactor::new(
            Key::<SE3>::new(99),
            SE3::identity(),
            GaussianNoise::isotropic(6, 1.0).expect("s"),
        )
        .expect("f"),
    );
    assert!(Optimizer::default().optimize(&g, Values::new()).is_err());
}

#[test]
fn gauss_newton_reaches_the_same_minimum() {
    let path = common::gtsam_data().join("pose3example.txt");
    let problem = Problem::from_file(read_graph(&path).expect("read")).expect("problem");
    let lm = Optimizer::default()
        .optimize(&problem.graph, problem.values.clone())
        .expect("lm");
    let params = LmParams {
        method: Method::GaussNewton,
        ..LmParams::default()
    };
    let gn = Optimizer::new(params)
        .optimize(&problem.graph, problem.values.clone())
        .expect("gn");
    assert!(gn.termination.converged(), "{:?}", gn.termination);
    assert!((gn.final_error - lm.final_error).abs() <= 1e-6 * lm.final_error);
}

#[test]
fn noise_models_whiten_consistently() {
    let info = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.0, 1.0, 3.0, 0.5, 0.0, 0.5, 2.0]);
    let g = GaussianNoise::from_information(&info).expect("spd");
    assert!((g.information() - &info).amax() < 1e-12);
    let r = DVector::from_column_slice(&[0.3, -0.2, 0.7]);
    let e = NoiseModel::gaussian(g).error(&r);
    assert!((e - 0.5 * (r.transpose() * &info * &r)[0]).abs() < 1e-12);
    assert!(GaussianNoise::diagonal(&[1.0, 0.0]).is_err());
    assert!(
        GaussianNoise::from_information(&DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]))
            .is_err()
    );
}

#[test]
fn sync_initialization_converges_on_sphere2500() {
    let path = common::gtsam_data().join("sphere2500.txt");
    let mut problem = Problem::from_file(read_graph(&path).expect("read")).expect("problem");
    let chain_error = problem.graph.error(&problem.values).expect("e");
    problem.initialize_by_sync().expect("sync");
    let sync_error = problem.graph.error(&problem.values).expect("e");
    eprintln!("sphere2500 initial error: chain {chain_error}, linear sync {sync_error}");
    assert!(sync_error < chain_error);
    let sol = Optimizer::default()
        .optimize(&problem.graph, problem.values.clone())
        .expect("opt");
    eprintln!(
        "from sync: final {} in {} iterations",
        sol.final_error, sol.iterations
    );
    assert!(sol.final_error < 1133.02 * (1.0 + REL_TOL));
}

#[cfg(feature = "serde")]
#[test]
fn groups_serialize() {
    let x = SL4::exp(&DVector::from_element(15, 0.1));
    let s = serde_json::to_string(&x).expect("ser");
    let y: SL4 = serde_json::from_str(&s).expect("de");
    // serde_json's default float parsing may differ in the last bit
    assert!((x.matrix() - y.matrix()).amax() < 1e-15);
}
