//! Studies: commands that run scenes and report on them. `heapflow analyze`
//! ([`analyze`]), `bench` ([`bench`]), `tradeoff` ([`tradeoff`]) and `compare-tiers`
//! ([`compare_tiers`]), `campaign` ([`campaign`]), with their shared measurements ([`common`]), the one output
//! writer ([`report`]), the figures ([`plots`]) and a campaign's figures pooled over
//! seeds ([`pooled`]).

pub mod analyze;
pub mod bench;
pub mod campaign;
pub mod common;
pub mod compare_tiers;
pub mod plots;
pub mod pooled;
pub mod report;
pub mod tradeoff;
