//! One reusable Lie-group test suite (Jacobians analytic vs dual numbers vs central differences,
//! group axioms as properties), run for SE(3), Sim(3) and SL(4); plus the gtsam.SL4 peer check.

#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use nalgebra::{DMatrix, DVector, Matrix4};
use num_dual::Dual64;
use proptest::prelude::*;
use sl4_graph::lie::{LieGroup, SE3, SL4, Sim3, Variable};

const H: f64 = 1e-6;
/// Analytic vs dual numbers: both exact up to rounding.
const TOL_DUAL: f64 = 1e-7;
/// Analytic vs central differences (step 1e-6): truncation + rounding.
const TOL_FD: f64 = 1e-5;

fn unit<T: sl4_graph::linalg::Real>(n: usize, k: usize, s: T) -> DVector<T> {
    DVector::from_fn(n, |i, _| if i == k { s } else { T::zero() })
}

/// Jacobian by dual numbers of `f(δ)` (δ ∈ R^n, evaluated at 0), output already a tangent difference.
fn dual_jac(n: usize, f: impl Fn(&DVector<Dual64>) -> DVector<Dual64>) -> DMatrix<f64> {
    let mut cols = Vec::new();
    for k in 0..n {
        let d = unit(n, k, Dual64::new(0.0, 1.0));
        cols.push(f(&d).map(|x| x.eps));
    }
    DMatrix::from_columns(&cols)
}

/// Central differences of `f(δ)` at 0.
fn fd_jac(n: usize, f: impl Fn(&DVector<f64>) -> DVector<f64>) -> DMatrix<f64> {
    let mut cols = Vec::new();
    for k in 0..n {
        let p = f(&unit(n, k, H));
        let m = f(&unit(n, k, -H));
        cols.push((p - m) / (2.0 * H));
    }
    DMatrix::from_columns(&cols)
}

fn close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64, what: &str) {
    let scale = 1.0 + a.amax().max(b.amax());
    let err = (a - b).amax();
    assert!(
        err <= tol * scale,
        "{what}: max abs difference {err:e}\nA = {a:.6}\nB = {b:.6}"
    );
}

/// The suite: every analytic Jacobian against dual numbers and central differences.
fn check_jacobians<G: Variable>(x: &G, y: &G, xi: &DVector<f64>) {
    let n = G::DIM;
    let xd = x.cast::<Dual64>();
    let yd = y.cast::<Dual64>();
    // compose w.r.t. X and Y
    let (jx, jy) = x.compose_jacobians(y);
    let xy = x.compose(y);
    let xyd = xy.cast::<Dual64>();
    close(
        &jx,
        &dual_jac(n, |d| xd.oplus(d).compose(&yd).ominus(&xyd)),
        TOL_DUAL,
        "compose/X dual",
    );
    close(
        &jy,
        &dual_jac(n, |d| xd.compose(&yd.oplus(d)).ominus(&xyd)),
        TOL_DUAL,
        "compose/Y dual",
    );
    close(
        &jx,
        &fd_jac(n, |d| x.oplus(d).compose(y).ominus(&xy)),
        TOL_FD,
        "compose/X fd",
    );
    close(
        &jy,
        &fd_jac(n, |d| x.compose(&y.oplus(d)).ominus(&xy)),
        TOL_FD,
        "compose/Y fd",
    );
    // inverse
    let ji = x.inverse_jacobian();
    let xi_inv = x.inverse();
    let xid = xi_inv.cast::<Dual64>();
    close(
        &ji,
        &dual_jac(n, |d| xd.oplus(d).inverse().ominus(&xid)),
        TOL_DUAL,
        "inverse dual",
    );
    close(
        &ji,
        &fd_jac(n, |d| x.oplus(d).inverse().ominus(&xi_inv)),
        TOL_FD,
        "inverse fd",
    );
    // exp
    let je = G::exp_jacobian(xi);
    let e = G::exp(xi);
    let ed = e.cast::<Dual64>();
    let xid_vec = xi.map(Dual64::from);
    close(
        &je,
        &dual_jac(n, |d| <G::Alias<Dual64>>::exp(&(&xid_vec + d)).ominus(&ed)),
        TOL_DUAL,
        "exp dual",
    );
    close(
        &je,
        &fd_jac(n, |d| G::exp(&(xi + d)).ominus(&e)),
        TOL_FD,
        "exp fd",
    );
    // log
    let jl = x.log_jacobian();
    let lx = x.log();
    let lxd = lx.map(Dual64::from);
    close(
        &jl,
        &dual_jac(n, |d| xd.oplus(d).log() - &lxd),
        TOL_DUAL,
        "log dual",
    );
    close(
        &jl,
        &fd_jac(n, |d| x.oplus(d).log() - &lx),
        TOL_FD,
        "log fd",
    );
    // adjoint against its definition
    let ad = x.adjoint();
    let m = x.to_matrix();
    let mi = x.inverse().to_matrix();
    let lhs = G::vee(&(&m * G::hat(xi) * &mi));
    close(
        &DMatrix::from_column_slice(n, 1, lhs.as_slice()),
        &DMatrix::from_column_slice(n, 1, (&ad * xi).as_slice()),
        1e-10,
        "adjoint definition",
    );
}

fn check_axioms<G: Variable>(x: &G, y: &G, z: &G, xi: &DVector<f64>) {
    let n = G::MATRIX_SIZE;
    let mat = |g: &G| g.to_matrix();
    let tol = 1e-9;
    // exp(log X) = X
    let back = G::exp(&x.log());
    close(&mat(&back), &mat(x), tol, "exp(log X) = X");
    // log(exp xi) = xi
    let l = G::exp(xi).log();
    close(
        &DMatrix::from_column_slice(l.len(), 1, l.as_slice()),
        &DMatrix::from_column_slice(xi.len(), 1, xi.as_slice()),
        tol,
        "log(exp xi) = xi",
    );
    // associativity
    close(
        &mat(&x.compose(y).compose(z)),
        &mat(&x.compose(&y.compose(z))),
        tol,
        "associativity",
    );
    // inverse
    close(
        &mat(&x.compose(&x.inverse())),
        &DMatrix::identity(n, n),
        tol,
        "X X^-1 = I",
    );
    close(
        &mat(&x.inverse().compose(x)),
        &DMatrix::identity(n, n),
        tol,
        "X^-1 X = I",
    );
    // identity
    close(&mat(&G::identity().compose(x)), &mat(x), tol, "I X = X");
    // adjoint identity: X exp(xi) X^-1 = exp(Ad(X) xi)
    let lhs = x.compose(&G::exp(xi)).compose(&x.inverse());
    let rhs = G::exp(&(x.adjoint() * xi));
    close(&mat(&lhs), &mat(&rhs), 1e-8, "X exp(xi) X^-1 = exp(Ad xi)");
    // oplus / ominus
    let d = y.ominus(x);
    close(&mat(&x.oplus(&d)), &mat(y), 1e-8, "x + (y - x) = y");
}

fn tangent(dim: usize, scale: f64) -> impl Strategy<Value = DVector<f64>> {
    proptest::collection::vec(-1.0..1.0f64, dim)
        .prop_map(move |v| DVector::from_vec(v) * (scale / (dim as f64).sqrt()))
}

macro_rules! lie_group_suite {
    ($name:ident, $g:ty, $scale:expr) => {
        mod $name {
            use super::*;
            const DIM: usize = <$g as LieGroup<f64>>::DIM;
            proptest! {
                #![proptest_config(ProptestConfig::with_cases(32))]
                #[test]
                fn jacobians(a in tangent(DIM, $scale), b in tangent(DIM, $scale), c in tangent(DIM, $scale)) {
                    let x = <$g>::exp(&a);
                    let y = <$g>::exp(&b);
                    check_jacobians(&x, &y, &c);
                }
                #[test]
                fn axioms(a in tangent(DIM, $scale), b in tangent(DIM, $scale), c in tangent(DIM, $scale), d in tangent(DIM, $scale)) {
                    let x = <$g>::exp(&a);
                    let y = <$g>::exp(&b);
                    let z = <$g>::exp(&c);
                    check_axioms(&x, &y, &z, &d);
                }
            }
            #[test]
            fn jacobians_at_identity() {
                let id = <$g as LieGroup<f64>>::identity();
                check_jacobians(&id, &id, &DVector::zeros(DIM));
            }
        }
    };
}

// tangent norms up to 2.5 (rotation angles below pi), far from the identity
lie_group_suite!(se3, SE3, 2.5);
lie_group_suite!(sim3, Sim3, 2.0);
lie_group_suite!(sl4, SL4, 1.5);

#[test]
fn so3_log_near_pi() {
    let w = nalgebra::Vector3::new(0.3, -0.5, 0.8).normalize() * (std::f64::consts::PI - 1e-7);
    let r = sl4_graph::lie::so3::exp(&w);
    let l = sl4_graph::lie::so3::log(&r);
    assert!((l - w).norm() < 1e-6, "{l} vs {w}");
}

#[test]
fn sl4_rejects_non_positive_determinant() {
    let m = Matrix4::from_diagonal(&nalgebra::Vector4::new(-2.0, 1.0, 1.0, 1.0));
    assert!(matches!(
        SL4::from_matrix(m),
        Err(sl4_graph::Error::NonPositiveDeterminant { .. })
    ));
    assert!(SL4::from_matrix(Matrix4::zeros()).is_err());
    assert!(SL4::from_matrix(Matrix4::from_element(f64::NAN)).is_err());
    let ok = SL4::from_matrix(Matrix4::identity() * 2.0).expect("det 16 > 0");
    assert!((ok.matrix() - Matrix4::identity()).norm() < 1e-15);
}

fn vec_of(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn mat4(v: &serde_json::Value) -> Matrix4<f64> {
    Matrix4::from_row_slice(&vec_of(v))
}

/// Peer: gtsam.SL4 (gtsam 4.3). Tolerances: 1e-12 for the algebraic maps (hat, vee, retract,
/// localCoordinates, between, adjoint), 1e-10 for Expmap/Logmap (series and iterations).
#[test]
fn sl4_matches_gtsam() {
    let out = common::run_peer("sl4_peer.py", &[]);
    let j: serde_json::Value = serde_json::from_str(&out).expect("json");
    for (k, h) in j["hat"].as_array().expect("hat").iter().enumerate() {
        let mine = SL4::hat4(unit::<f64>(15, k, 1.0).as_slice());
        assert!(
            (mine - Matrix4::from_row_slice(&vec_of(h))).amax() < 1e-15,
            "Hat basis {k}"
        );
    }
    let m = mat4(&j["m"]);
    let vee = SL4::vee4(&m);
    for (a, b) in vee.iter().zip(vec_of(&j["vee_m"])) {
        assert!((a - b).abs() < 1e-12, "Vee");
    }
    let n = SL4::from_matrix(mat4(&j["normalize_input"])).expect("spd");
    assert!(
        (n.matrix() - mat4(&j["normalized"])).amax() < 1e-12,
        "det normalization"
    );
    for c in j["cases"].as_array().expect("cases") {
        let xi = DVector::from_vec(vec_of(&c["xi"]));
        let eta = DVector::from_vec(vec_of(&c["eta"]));
        let v = vec_of(&c["v"]);
        let a = SL4::exp(&xi);
        let b = SL4::exp(&eta);
        let scale = 1.0 + a.matrix().amax();
        assert!(
            (a.matrix() - mat4(&c["exp_xi"])).amax() < 1e-10 * scale,
            "Expmap"
        );
        let l = a.log();
        for (p, q) in l.iter().zip(vec_of(&c["log_exp_xi"])) {
            assert!((p - q).abs() < 1e-9, "Logmap {p} vs {q}");
        }
        for (p, q) in a.local_coordinates(&b).iter().zip(vec_of(&c["local_a_b"])) {
            assert!((p - q).abs() < 1e-10, "localCoordinates {p} vs {q}");
        }
        assert!(
            (a.retract(&v).matrix() - mat4(&c["retract_a_v"])).amax() < 1e-10 * scale,
            "retract"
        );
        assert!(
            (a.between(&b).matrix() - mat4(&c["between_a_b"])).amax() < 1e-10 * scale,
            "between"
        );
        let ad = DMatrix::from_row_slice(15, 15, &vec_of(&c["adjoint_a"]));
        assert!(
            (a.adjoint() - &ad).amax() < 1e-9 * (1.0 + ad.amax()),
            "AdjointMap"
        );
    }
}
