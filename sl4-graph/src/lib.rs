//! # sl4-graph
//!
//! Lie groups SL(4), SE(3), Sim(3), a sparse factor-graph optimizer (Levenberg-Marquardt and
//! Gauss-Newton on faer's sparse Cholesky), submap alignment estimators after VGGT-SLAM, and
//! g2o / TORO / SL(4) graph file I/O.
#![warn(missing_docs)]

pub mod error;
pub mod lie;
pub mod linalg;

pub use error::{Error, Result};
pub use lie::{LieGroup, SE3, SL4, Sim3, Variable};
pub mod factor;
pub mod noise;
pub mod values;

pub use factor::{
    AutoFactor, BetweenFactor, Factor, FactorGraph, PriorFactor, Residual, ResidualKind,
};
pub use noise::{GaussianNoise, NoiseModel, RobustKernel};
pub use values::{Key, Values};
pub mod optimizer;
pub mod sparse;
pub use optimizer::{LmParams, Method, Optimizer, Solution, Termination, optimize};
pub mod align;
pub mod init;
pub mod io;
pub mod problem;
