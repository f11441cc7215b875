//! Graph files: g2o (`VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`, `FIX`), TORO 3D (`VERTEX3`, `EDGE3`, as in
//! gtsam's `sphere2500.txt`) and the SL(4) extension:
//!
//! ```text
//! VERTEX_SL4 id m00 m01 .. m33
//! EDGE_SL4 i j m00 .. m33 I11 I12 .. I1,15 I22 .. I15,15
//! ```
//!
//! (16 matrix entries row-major, then the 120 upper-triangle entries of the 15x15 information
//! matrix in gtsam's SL(4) coordinate order.) Information matrices are stored in this crate's
//! tangent order `[ω; v]` for SE(3): g2o files give `[t; q]` and are permuted on read and write
//! (as gtsam's `readG2o`); TORO `EDGE3` information is taken as it stands, which is how gtsam's
//! `load3D` reads it. Blank lines and `#` comments are skipped; anything else malformed is an
//! [`Error::Parse`] with its 1-based line number. Numbers are written with Rust's shortest
//! round-trip formatting, so a written file reads back to the same graph up to the normalizations
//! applied on reading (unit quaternions, SL(4) matrices divided by `det^{1/4}`: ~1e-16).

use crate::error::{Error, Result};
use crate::factor::{BetweenFactor, FactorGraph, ResidualKind};
use crate::lie::{SE3, SL4, Variable};
use crate::noise::{GaussianNoise, NoiseModel, RobustKernel};
use crate::values::{Key, Values};
use nalgebra::{DMatrix, Matrix3, Matrix4, Vector3};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// A relative measurement `measured ≈ X_from⁻¹ X_to` with its information matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Edge<G> {
    /// First node.
    pub from: u64,
    /// Second node.
    pub to: u64,
    /// The measurement.
    pub measured: G,
    /// Information matrix in the group's tangent order.
    pub information: DMatrix<f64>,
}

/// Vertices, edges and fixed ids of one pose graph.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseGraph<G> {
    /// Initial values by id (may be empty: TORO files without vertices).
    pub vertices: BTreeMap<u64, G>,
    /// Edges in file order.
    pub edges: Vec<Edge<G>>,
    /// Ids marked `FIX`.
    pub fixed: Vec<u64>,
}

impl<G> Default for PoseGraph<G> {
    fn default() -> Self {
        Self {
            vertices: BTreeMap::new(),
            edges: Vec::new(),
            fixed: Vec::new(),
        }
    }
}

impl<G: Variable> PoseGraph<G> {
    /// Between factors for all edges (chart or log residual), optionally robust.
    ///
    /// # Errors
    /// [`Error::Noise`] for an information matrix that is not positive definite.
    pub fn factor_graph(
        &self,
        kind: ResidualKind,
        robust: Option<RobustKernel>,
    ) -> Result<FactorGraph> {
        let mut g = FactorGraph::new();
        for e in &self.edges {
            let gauss = GaussianNoise::from_information(&e.information)?;
            let noise = NoiseModel {
                gaussian: gauss,
                robust,
            };
            g.add(BetweenFactor::with_kind(
                Key::new(e.from),
                Key::new(e.to),
                e.measured.clone(),
                noise,
                kind,
            )?);
        }
        for f in &self.fixed {
            g.fix(*f);
        }
        Ok(g)
    }
    /// The vertices as [`Values`].
    pub fn values(&self) -> Values {
        let mut v = Values::new();
        for (id, x) in &self.vertices {
            v.insert(Key::<G>::new(*id), x.clone());
        }
        v
    }
}

/// Which SE(3) syntax a file used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Se3Syntax {
    /// g2o `VERTEX_SE3:QUAT` / `EDGE_SE3:QUAT`.
    G2o,
    /// TORO `VERTEX3` / `EDGE3` (roll, pitch, yaw).
    Toro,
}

/// A parsed graph file.
#[derive(Clone, Debug, PartialEq)]
pub enum GraphFile {
    /// SE(3) pose graph.
    Se3 {
        /// Syntax it came in (and is written back in).
        syntax: Se3Syntax,
        /// The graph.
        graph: PoseGraph<SE3>,
    },
    /// SL(4) graph.
    Sl4(PoseGraph<SL4>),
}

impl GraphFile {
    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        match self {
            Self::Se3 { graph, .. } => graph.vertices.len(),
            Self::Sl4(g) => g.vertices.len(),
        }
    }
    /// Number of edges.
    pub fn num_edges(&self) -> usize {
        match self {
            Self::Se3 { graph, .. } => graph.edges.len(),
            Self::Sl4(g) => g.edges.len(),
        }
    }
}

const G2O_PERM: [usize; 6] = [3, 4, 5, 0, 1, 2];

fn perr(line: usize, message: impl Into<String>) -> Error {
    Error::Parse {
        line,
        message: message.into(),
    }
}

struct Tokens<'a> {
    it: std::str::SplitWhitespace<'a>,
    line: usize,
    tag: &'a str,
}

impl Tokens<'_> {
    fn f(&mut self) -> Result<f64> {
        let t = self
            .it
            .next()
            .ok_or_else(|| perr(self.line, format!("{}: too few values", self.tag)))?;
        let v: f64 = t
            .parse()
            .map_err(|_| perr(self.line, format!("{}: `{t}` is not a number", self.tag)))?;
        if !v.is_finite() {
            return Err(perr(self.line, format!("{}: non-finite value", self.tag)));
        }
        Ok(v)
    }
    fn id(&mut self) -> Result<u64> {
        let t = self
            .it
            .next()
            .ok_or_else(|| perr(self.line, format!("{}: missing id", self.tag)))?;
        t.parse()
            .map_err(|_| perr(self.line, format!("{}: `{t}` is not an id", self.tag)))
    }
    fn fs<const N: usize>(&mut self) -> Result<[f64; N]> {
        let mut out = [0.0; N];
        for o in &mut out {
            *o = self.f()?;
        }
        Ok(out)
    }
    fn upper(&mut self, n: usize) -> Result<DMatrix<f64>> {
        let mut m = DMatrix::zeros(n, n);
        for i in 0..n {
            for j in i..n {
                let v = self.f()?;
                m[(i, j)] = v;
                m[(j, i)] = v;
            }
        }
        Ok(m)
    }
    fn end(&mut self) -> Result<()> {
        if self.it.next().is_some() {
            return Err(perr(self.line, format!("{}: too many values", self.tag)));
        }
        Ok(())
    }
}

/// `R = Rz(yaw) Ry(pitch) Rx(roll)` (gtsam `Rot3::Ypr`).
pub fn rotation_from_rpy(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    rz * ry * rx
}

/// Inverse of [`rotation_from_rpy`].
pub fn rpy_from_rotation(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    (roll, pitch, yaw)
}

fn permute(m: &DMatrix<f64>, perm: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| m[(perm[i], perm[j])])
}

/// Parses a graph file's text (format from its content).
///
/// # Errors
/// [`Error::Parse`] with the line number for a malformed line or mixed SE(3)/SL(4) content,
/// [`Error::UnknownFormat`] if there are no vertices or edges.
pub fn parse_graph(text: &str) -> Result<GraphFile> {
    let mut se3 = PoseGraph::<SE3>::default();
    let mut sl4 = PoseGraph::<SL4>::default();
    let mut syntax: Option<Se3Syntax> = None;
    let mut is_sl4 = false;
    let mut fixed = Vec::new();
    for (ln, raw) in text.lines().enumerate() {
        let line = ln + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let mut it = content.split_whitespace();
        let tag = it.next().unwrap_or("");
        let mut t = Tokens { it, line, tag };
        let mut want_se3 = |s: Se3Syntax| -> Result<()> {
            if is_sl4 {
                return Err(perr(line, "SE(3) line in an SL(4) file"));
            }
            if syntax.is_none() {
                syntax = Some(s);
            }
            Ok(())
        };
        match tag {
            "VERTEX_SE3:QUAT" => {
                want_se3(Se3Syntax::G2o)?;
                let id = t.id()?;
                let [x, y, z, qx, qy, qz, qw] = t.fs::<7>()?;
                t.end()?;
                se3.vertices.insert(
                    id,
                    SE3::from_quaternion(Vector3::new(x, y, z), qx, qy, qz, qw),
                );
            }
            "EDGE_SE3:QUAT" => {
                want_se3(Se3Syntax::G2o)?;
                let (from, to) = (t.id()?, t.id()?);
                let [x, y, z, qx, qy, qz, qw] = t.fs::<7>()?;
                let info = t.upper(6)?;
                t.end()?;
                se3.edges.push(Edge {
                    from,
                    to,
                    measured: SE3::from_quaternion(Vector3::new(x, y, z), qx, qy, qz, qw),
                    information: permute(&info, &G2O_PERM),
                });
            }
            "VERTEX3" => {
                want_se3(Se3Syntax::Toro)?;
                let id = t.id()?;
                let [x, y, z, r, p, yw] = t.fs::<6>()?;
                t.end()?;
                se3.vertices.insert(
                    id,
                    SE3::new(rotation_from_rpy(r, p, yw), Vector3::new(x, y, z)),
                );
            }
            "EDGE3" => {
                want_se3(Se3Syntax::Toro)?;
                let (from, to) = (t.id()?, t.id()?);
                let [x, y, z, r, p, yw] = t.fs::<6>()?;
                let info = t.upper(6)?;
                t.end()?;
                se3.edges.push(Edge {
                    from,
                    to,
                    measured: SE3::new(rotation_from_rpy(r, p, yw), Vector3::new(x, y, z)),
                    information: info,
                });
            }
            "VERTEX_SL4" | "EDGE_SL4" => {
                if syntax.is_some() {
                    return Err(perr(line, "SL(4) line in an SE(3) file"));
                }
                is_sl4 = true;
                let edge = tag == "EDGE_SL4";
                let ids = if edge {
                    (t.id()?, t.id()?)
                } else {
                    let id = t.id()?;
                    (id, id)
                };
                let m = Matrix4::from_row_slice(&t.fs::<16>()?);
                let x = SL4::from_matrix(m).map_err(|e| perr(line, format!("{tag}: {e}")))?;
                if edge {
                    let info = t.upper(15)?;
                    t.end()?;
                    sl4.edges.push(Edge {
                        from: ids.0,
                        to: ids.1,
                        measured: x,
                        information: info,
                    });
                } else {
                    t.end()?;
                    sl4.vertices.insert(ids.0, x);
                }
            }
            "FIX" => {
                let id = t.id()?;
                t.end()?;
                fixed.push(id);
            }
            other => return Err(perr(line, format!("unknown tag `{other}`"))),
        }
    }
    if is_sl4 {
        sl4.fixed = fixed;
        Ok(GraphFile::Sl4(sl4))
    } else if let Some(syntax) = syntax {
        se3.fixed = fixed;
        Ok(GraphFile::Se3 { syntax, graph: se3 })
    } else {
        Err(Error::UnknownFormat)
    }
}

/// Reads and parses a graph file.
///
/// # Errors
/// I/O errors and those of [`parse_graph`].
pub fn read_graph(path: impl AsRef<Path>) -> Result<GraphFile> {
    parse_graph(&std::fs::read_to_string(path)?)
}

fn push_upper(s: &mut String, m: &DMatrix<f64>) {
    for i in 0..m.nrows() {
        for j in i..m.ncols() {
            let _ = write!(s, " {}", m[(i, j)]);
        }
    }
}

/// Formats a graph in its own syntax.
pub fn format_graph(file: &GraphFile) -> String {
    let mut s = String::new();
    match file {
        GraphFile::Se3 { syntax, graph } => {
            for (id, x) in &graph.vertices {
                let t = x.translation;
                match syntax {
                    Se3Syntax::G2o => {
                        let q = x.quaternion();
                        let _ = writeln!(
                            s,
                            "VERTEX_SE3:QUAT {id} {} {} {} {} {} {} {}",
                            t.x, t.y, t.z, q[0], q[1], q[2], q[3]
                        );
                    }
                    Se3Syntax::Toro => {
                        let (r, p, y) = rpy_from_rotation(&x.rotation);
                        let _ = writeln!(s, "VERTEX3 {id} {} {} {} {r} {p} {y}", t.x, t.y, t.z);
                    }
                }
            }
            for e in &graph.edges {
                let t = e.measured.translation;
                match syntax {
                    Se3Syntax::G2o => {
                        let q = e.measured.quaternion();
                        let _ = write!(
                            s,
                            "EDGE_SE3:QUAT {} {} {} {} {} {} {} {} {}",
                            e.from, e.to, t.x, t.y, t.z, q[0], q[1], q[2], q[3]
                        );
                        // ours [w; v] -> file [t; q]: the permutation is its own inverse
                        push_upper(&mut s, &permute(&e.information, &G2O_PERM));
                    }
                    Se3Syntax::Toro => {
                        let (r, p, y) = rpy_from_rotation(&e.measured.rotation);
                        let _ = write!(
                            s,
                            "EDGE3 {} {} {} {} {} {r} {p} {y}",
                            e.from, e.to, t.x, t.y, t.z
                        );
                        push_upper(&mut s, &e.information);
                    }
                }
                s.push('\n');
            }
            for f in &graph.fixed {
                let _ = writeln!(s, "FIX {f}");
            }
        }
        GraphFile::Sl4(graph) => {
            let mat = |s: &mut String, m: &Matrix4<f64>| {
                for i in 0..4 {
                    for j in 0..4 {
                        let _ = write!(s, " {}", m[(i, j)]);
                    }
                }
            };
            for (id, x) in &graph.vertices {
                let _ = write!(s, "VERTEX_SL4 {id}");
                mat(&mut s, x.matrix());
                s.push('\n');
            }
            for e in &graph.edges {
                let _ = write!(s, "EDGE_SL4 {} {}", e.from, e.to);
                mat(&mut s, e.measured.matrix());
                push_upper(&mut s, &e.information);
                s.push('\n');
            }
            for f in &graph.fixed {
                let _ = writeln!(s, "FIX {f}");
            }
        }
    }
    s
}

/// Writes a graph file.
///
/// # Errors
/// I/O errors.
pub fn write_graph(path: impl AsRef<Path>, file: &GraphFile) -> Result<()> {
    std::fs::write(path, format_graph(file))?;
    Ok(())
}
