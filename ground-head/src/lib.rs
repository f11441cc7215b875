#![doc = include_str!("../README.md")]

mod config;
mod error;
mod grad;
mod infer;
mod model;
mod train;

pub use config::{HeadConfig, UpsampleMode};
pub use error::{GroundHeadError, Result};
pub use model::{
    CONFIG_METADATA_KEY, FORMAT_METADATA_KEY, FORMAT_TAG, GroundHead, ParamSpec, param_specs,
    upsample2x, write_atomic,
};
pub use train::{
    EpochStats, GroundMask, IouCounts, Sample, TrainConfig, TrainOutcome, evaluate, loss, train,
};
