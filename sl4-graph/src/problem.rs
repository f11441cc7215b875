//! A graph file turned into an optimization problem with g2o's conventions.

use crate::error::Result;
use crate::factor::{FactorGraph, ResidualKind};
use crate::init::chain_initialization;
use crate::io::{GraphFile, PoseGraph};
use crate::lie::{SE3, SL4, Variable};
use crate::values::Key;
use crate::values::Values;

/// A factor graph, its initial values and the file it came from.
pub struct Problem {
    /// Between factors (and fixed ids).
    pub graph: FactorGraph,
    /// Initial values.
    pub values: Values,
    /// The source file.
    pub file: GraphFile,
}

fn build<G: Variable>(pg: &mut PoseGraph<G>, kind: ResidualKind) -> Result<(FactorGraph, Values)> {
    if pg.vertices.is_empty() {
        // no vertices (gtsam's sphere2500.txt): compose the odometry from the smallest id
        if let Some(root) = pg.edges.iter().flat_map(|e| [e.from, e.to]).min() {
            pg.vertices = chain_initialization(&pg.edges, root, G::identity())?;
        }
    }
    let mut graph = pg.factor_graph(kind, None)?;
    if let (true, Some(first)) = (pg.fixed.is_empty(), pg.vertices.keys().next()) {
        graph.fix(*first);
    }
    Ok((graph, pg.values()))
}

impl Problem {
    /// Builds the problem with the groups' chart residuals (gtsam's `BetweenFactor`): the first
    /// vertex is held fixed unless the file marks `FIX` ids; a file without vertices is
    /// initialized by [`chain_initialization`] from its smallest id at the identity.
    ///
    /// # Errors
    /// Invalid information matrices, unreachable nodes.
    pub fn from_file(file: GraphFile) -> Result<Self> {
        Self::with_kind(file, ResidualKind::Chart)
    }
    /// As [`Problem::from_file`] with a chosen residual kind.
    ///
    /// # Errors
    /// Invalid information matrices, unreachable nodes.
    pub fn with_kind(mut file: GraphFile, kind: ResidualKind) -> Result<Self> {
        let (graph, values) = match &mut file {
            GraphFile::Se3 { graph, .. } => build(graph, kind)?,
            GraphFile::Sl4(g) => build(g, kind)?,
        };
        Ok(Self {
            graph,
            values,
            file,
        })
    }
    /// Replaces the initial values by a linear synchronization ([`crate::init::linear_sync_se3`]
    /// or [`crate::init::linear_sync_sl4`]) rooted at the first fixed id (its current value kept).
    ///
    /// # Errors
    /// Solver failures; for SL(4) a solved matrix with `det <= 0`.
    pub fn initialize_by_sync(&mut self) -> Result<()> {
        let root = self
            .graph
            .fixed()
            .iter()
            .next()
            .copied()
            .or_else(|| self.values.ids().next())
            .ok_or(crate::Error::NotEnoughData("no vertices".into()))?;
        let mut values = Values::new();
        match &self.file {
            GraphFile::Se3 { graph, .. } => {
                let r: SE3 = self.values.get_id::<SE3>(root)?.clone();
                for (k, x) in crate::init::linear_sync_se3(&graph.edges, root, &r)? {
                    values.insert(Key::<SE3>::new(k), x);
                }
            }
            GraphFile::Sl4(graph) => {
                let r: SL4 = self.values.get_id::<SL4>(root)?.clone();
                for (k, x) in crate::init::linear_sync_sl4(&graph.edges, root, &r)? {
                    values.insert(Key::<SL4>::new(k), x);
                }
            }
        }
        self.values = values;
        Ok(())
    }

    /// The file with its vertices replaced by `values` (for `--out`).
    pub fn file_with_values(&self, values: &Values) -> GraphFile {
        let mut f = self.file.clone();
        match &mut f {
            GraphFile::Se3 { graph, .. } => graph.vertices = values.collect(),
            GraphFile::Sl4(g) => g.vertices = values.collect(),
        }
        f
    }
}
