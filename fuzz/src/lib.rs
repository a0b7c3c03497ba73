//! What the fuzz targets share: the checksum fix-up that lets mutants reach the parser
//! behind a pile's or checkpoint's trailer, and a scratch file for the loaders that read
//! a path.

use std::path::PathBuf;

/// `body` with the trailing FNV-1a sum that pile and checkpoint files end with.
pub fn summed(body: &[u8]) -> Vec<u8> {
    let mut v = body.to_vec();
    v.extend_from_slice(&heapflow::dem::codec::fnv1a(body).to_le_bytes());
    v
}

/// A file of this process for `bytes`, in /dev/shm where it exists (no disk traffic
/// per case), with extension `ext`.
pub fn scratch_file(bytes: &[u8], ext: &str) -> PathBuf {
    let dir = if std::path::Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let p = dir.join(format!("heapflow-fuzz-{}.{ext}", std::process::id()));
    std::fs::write(&p, bytes).expect("writing the fuzz scratch file");
    p
}
