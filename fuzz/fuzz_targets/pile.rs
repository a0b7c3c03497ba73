//! The pile loader (`--pile FILE`), 2D, for the small test scene's fingerprint: the
//! input is the file without its checksum, which is added, so the parser is reached.
#![no_main]
use heapflow::dem::dim::Dim2;
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

const SCENE: &str = include_str!("../../tests/common/small_pile.yaml");

fuzz_target!(|data: &[u8]| {
    static FP: OnceLock<Vec<(String, String)>> = OnceLock::new();
    let fp = FP.get_or_init(|| {
        let scene = heapflow::scene::Scene::from_yaml_str(SCENE, "small_pile.yaml").unwrap();
        heapflow::tier::dem::pile_fingerprint(&scene)
    });
    let path = heapflow_fuzz::scratch_file(&heapflow_fuzz::summed(data), "hfpile");
    let _ = heapflow::dem::snapshot::load::<Dim2>(&path, fp);
});
