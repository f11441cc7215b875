//! # foundit: the FOUND-IT reference pipeline
//!
//! The thin composition of the toolkit's crates into the system of the paper: a source of submaps
//! (the simulator with its oracles, a posed RGB-D dataset, or ONNX models on images) feeds
//! [`pipeline::Mapper`], which chains submaps on SL(4) (`sl4_graph`), keeps the keyframe visual memory
//! (`memory`), builds the places graph (`places`) and per-place vMF statistics (`vmf`), and answers
//! object, region (`regions`) and path queries at any time. The `foundit` binary wraps it.
#![warn(missing_docs)]

pub mod align;
pub mod commands;
pub mod config;
pub mod dataset;
pub mod demo;
pub mod export;
pub mod geometry;
pub mod io;
pub mod labels;
pub mod onnx;
pub mod pipeline;
pub mod scene;
pub mod sim_source;
pub mod sim_tasks;
pub mod source;

pub use config::Config;
pub use pipeline::{Anchoring, Mapper, PipelineError};
