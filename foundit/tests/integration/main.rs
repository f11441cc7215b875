//! foundit's integration tests, one test binary (`cargo test -p foundit --test integration`): each
//! module was its own binary, and each binary links the whole toolkit (with `--features rerun`, the
//! rerun SDK too), so one binary saves several hundred MB of disk and a link per module.
//! Select a module with a filter: `cargo test -p foundit --test integration export::`.

mod commands;
mod common;
mod datasets;
mod export;
mod keyframes;
mod loops;
mod onnx_models;
mod pipeline;
mod refine;
