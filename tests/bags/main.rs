//! The `bags` test binary: heapflow's bags read by third-party readers, and the offline
//! analysis's side of recorded data: its inputs (profile CSVs, bags) and its estimators
//! on synthetic piles with known answers.
//!
//! Each module was a test binary of its own; run one with a filter on its name, e.g.
//! `cargo test --release --test bags -- analysis_synthetic::`.

#[path = "../common/mod.rs"]
mod common;

mod analysis_io;
mod analysis_synthetic;
mod bag_readers;
mod damaged_bags;
mod fuzz_inputs;
mod killed_bag;
mod profile_points;
