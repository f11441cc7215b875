#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod align;
pub mod error;
pub mod factor;
pub mod icp;
pub mod init;
pub mod io;
pub mod lie;
pub mod linalg;
pub mod noise;
pub mod optimizer;
pub mod problem;
pub mod rigidity;
pub mod sparse;
pub mod values;

pub use error::{Error, Result};
pub use factor::{
    AutoFactor, BetweenFactor, Factor, FactorGraph, PriorFactor, Residual, ResidualKind,
};
pub use lie::{LieGroup, SE3, SL4, Sim3, Variable};
pub use noise::{GaussianNoise, NoiseModel, RobustKernel};
pub use optimizer::{LmParams, Method, Optimizer, Solution, Termination, optimize};
pub use rigidity::{ShapeFactor, ShapeResidual, SimilarityPriorResidual, between_noise};
pub use values::{Key, Values};
