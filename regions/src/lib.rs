#![doc = include_str!("../README.md")]
#![warn(missing_docs)]
#![cfg_attr(test, allow(clippy::expect_used, clippy::unwrap_used))]

pub mod closed_set;
mod csr;
pub mod error;
pub mod gmm;
pub mod louvain;
pub mod metrics;
pub mod propagate;
pub mod query;

pub use closed_set::{
    Partition, PartitionParams, Room, closed_set_partition, join_covisible_rooms,
    join_visible_rooms,
};
pub use error::RegionsError;
pub use gmm::{GmmParams, Mixture, Split, SplitKind, gmm_split, gmm_split_with};
pub use louvain::{louvain, modularity};
pub use metrics::{RegionScores, region_precision_recall};
pub use propagate::{Propagated, PropagationParams, propagate, score};
pub use query::{
    Params, PlaceStat, QueryOutcome, Region, RegionIndex, Scoring, query, query_detailed,
};
