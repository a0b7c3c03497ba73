//! The profile CSV reader (`heapflow analyze FILE.csv`).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = heapflow::analysis::io::parse_profile_csv(data, std::path::Path::new("fuzz.csv"), 1);
});
