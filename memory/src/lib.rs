#![doc = include_str!("../README.md")]
#![warn(missing_docs)]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod cloud;
pub mod error;
pub mod image;
mod io;
pub mod metrics;
pub mod models;
pub mod obb;
pub mod score;
pub mod store;

pub use error::{MemoryError, ModelError, Result};
pub use image::{FloatImage, Intrinsics, Mask, PixelCentre, RgbImage, ScoredMask};
pub use io::{read_png_depth, read_png_rgb};
pub use models::{ImageEncoder, Segmenter, TextEncoder};
pub use obb::{BoxFit, OrientedBox};
pub use store::{KeyframeId, KeyframeMeta, KeyframeStore, NewKeyframe, NodeId};
pub mod query;
pub mod text;
pub use query::{
    ObjectInstance, ObjectMemory, Observation, QueryConfig, QueryOutcome, QueryResult, QueryStats,
    frustum_sees, rank_candidates,
};
pub use text::{normalize_query, query_text};
