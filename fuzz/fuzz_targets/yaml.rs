//! The scene loader and the launch-file parser on arbitrary text.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let _ = heapflow::scene::Scene::from_yaml_str(&text, "fuzz.yaml");
    let _ =
        heapflow::ros::launch_file::LaunchFile::parse(&text, "fuzz.yaml", &std::env::temp_dir());
});
