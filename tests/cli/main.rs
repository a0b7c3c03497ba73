//! The `cli` test binary: heapflow's command line and the files a user hands it or gets
//! back, as a user meets them. `heapflow sim` end to end, `analyze`, `bench`,
//! `compare-tiers` and `tradeoff`; scene files and their errors; the figures; the
//! docs' CLI reference and the source's layer map.
//!
//! Each module was a test binary of its own; run one with a filter on its name, e.g.
//! `cargo test --release --test cli -- sim_e2e::`.

#[path = "../common/mod.rs"]
mod common;

mod analyze_cli;
mod architecture;
mod bench_cli;
mod campaign;
mod checkpoint_cli;
mod compare_tiers_cli;
mod docs_cli;
mod output_and_size_limits;
mod plots;
mod ranks;
mod scene_errors;
mod sim_e2e;
mod tradeoff_cli;
