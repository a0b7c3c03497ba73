//! The CDR decoders of every heapflow message: the first byte picks the type, the rest
//! is the serialized payload (encapsulation header included).
#![no_main]
use heapflow::io::cdr::from_slice;
use heapflow::io::msgs::{
    Clock, FlowEstimate, NdtFit, PointCloud2, ProfileScan, ShearBand, VelocityProfile,
    VibrationState,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&which, b)) = data.split_first() else {
        return;
    };
    let _ = match which % 8 {
        0 => from_slice::<ProfileScan>(b).is_ok(),
        1 => from_slice::<VibrationState>(b).is_ok(),
        2 => from_slice::<Clock>(b).is_ok(),
        3 => from_slice::<FlowEstimate>(b).is_ok(),
        4 => from_slice::<NdtFit>(b).is_ok(),
        5 => from_slice::<VelocityProfile>(b).is_ok(),
        6 => from_slice::<ShearBand>(b).is_ok(),
        _ => from_slice::<PointCloud2>(b).is_ok(),
    };
});
