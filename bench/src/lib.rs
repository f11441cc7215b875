//! # bench: measurements across the FOUND-IT-rs crates, against their peers and the paper
//!
//! - [`inputs`]: the shared, deterministic input builders of every bench and report case; the
//!   report writes the same inputs to files for the Python peers.
//! - [`measure`]: one function per case ([`measure::CASES`]), timed as a warm-up plus
//!   repetitions, each case in its own child process (`report measure ...`) so that its peak
//!   resident set (`VmHWM`) is its own.
//! - [`stats`]: medians and the log-log exponent `b` of `t ~ a n^b`.
//! - `benches/hot_paths.rs`: criterion benches of the hot paths on the same inputs.
//! - the `report` binary: `cargo run --release -p bench --bin report` runs every case and its
//!   peer alternately (ours, peer, ours, peer, ...), takes medians, computes ours/peer ratios,
//!   draws the scaling curves (`bench/peers/plot.py`, matplotlib), runs the demo for its
//!   per-submap timing and peak memory, and writes `BENCHMARKS.md` and `bench/report/*.png`.

pub mod inputs;
pub mod measure;
pub mod stats;

/// Peak resident set of this process in KiB (`VmHWM` of `/proc/self/status`); `None` where
/// the file is not available.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

#[cfg(test)]
mod tests {
    #[test]
    fn peak_rss_is_read() {
        let kib = super::peak_rss_kib().unwrap();
        assert!(kib > 100);
    }
}
