//! Criterion benches of the vmf crate (filled in below).

fn main() {}
