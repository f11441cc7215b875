//! Foundation-model runtime (work in progress, issue 8).

pub mod probe;
