//! The checkpoint decoder (`sim --resume DIR`): the input is the file without its
//! checksum, which is added, so the parser is reached.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let b = heapflow_fuzz::summed(data);
    let _ = heapflow::io::checkpoint::decode(std::path::Path::new("fuzz.bin"), &b);
});
