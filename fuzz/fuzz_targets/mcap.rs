//! The bag reader on a lone MCAP file (`analyze`, `play`, `bag`): opened, and every
//! message read.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = heapflow_fuzz::scratch_file(data, "mcap");
    if let Ok(r) = heapflow::io::bag::BagReader::open_quiet(&path) {
        for m in r.messages() {
            if m.is_err() {
                break;
            }
        }
    }
});
