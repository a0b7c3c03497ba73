//! Issue 16, items 4 and 6 as a user meets them: a scene too large for the machine is
//! refused at once, naming the key and the estimate (`--force` overrides), and `pile
//! --out` neither overwrites a pile without `--force`, nor touches a file beside it,
//! nor replaces a FIFO or a symlink.

use crate::common::{self, ScratchDir, heapflow_run};
use std::fs;
use std::time::Instant;

fn small_scene(dir: &std::path::Path, edit: &[(&str, &str)]) -> String {
    let mut text = common::SMALL_PILE_SCENE.to_string();
    for (from, to) in edit {
        assert!(text.contains(from), "{from}");
        text = text.replace(from, to);
    }
    let p = dir.join("scene.yaml");
    fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

#[test]
fn a_scene_larger_than_the_machine_is_refused_at_once_naming_the_key() {
    let work = ScratchDir::new("size_limit");
    let scene = small_scene(
        work.path(),
        &[
            ("dimension: 2", "dimension: 3"),
            ("radius_mm: 8.0", "radius_mm: 1000.0"),
        ],
    );
    let out = work.path().join("p.hfpile");
    let out = out.to_str().unwrap();
    let bag = work.path().join("bag");
    let bag = bag.to_str().unwrap();
    for args in [
        vec!["sim", &scene, "--out", bag, "--quiet"],
        vec!["pile", &scene, "--out", out, "--quiet"],
        vec!["bench", &scene, "--steps", "1"],
    ] {
        let t = Instant::now();
        let o = heapflow_run(&args);
        let wall = t.elapsed().as_secs_f64();
        assert_eq!(o.code(), Some(1), "{}", o.text());
        let err = o.stderr();
        for part in [
            "`base.radius_mm` = 1000 mm",
            "3D",
            "grains",
            "GB",
            "MemAvailable",
            "--force",
        ] {
            assert!(err.contains(part), "{part:?} missing: {err}");
        }
        assert!(wall < 1.0, "{args:?} took {wall:.2} s to refuse");
    }
    assert!(!work.path().join("bag").exists() && !work.path().join("p.hfpile").exists());
}

#[test]
fn pile_out_refuses_to_overwrite_and_leaves_other_files_alone() {
    let work = ScratchDir::new("pile_out");
    let d = work.path();
    let scene = small_scene(d, &[]);
    let out = d.join("p.hfpile");
    // The old pattern wrote p.tmp and renamed it over p.hfpile.
    fs::write(d.join("p.tmp"), "keep").unwrap();
    let pile = |extra: &[&str]| {
        let mut args = vec!["pile", &scene, "--out", out.to_str().unwrap(), "--quiet"];
        args.extend_from_slice(extra);
        heapflow_run(&args)
    };
    pile(&[]).expect_ok();
    let first = fs::read(&out).unwrap();
    let t = Instant::now();
    let err = pile(&[]).expect_err();
    assert!(
        err.contains("already exists") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(err.matches("p.hfpile").count(), 1, "the path once: {err}");
    assert!(
        t.elapsed().as_secs_f64() < 1.0,
        "refused only after settling"
    );
    assert_eq!(fs::read(&out).unwrap(), first);
    pile(&["--force"]).expect_ok();
    assert_eq!(fs::read_to_string(d.join("p.tmp")).unwrap(), "keep");
    let names: Vec<String> = fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 3, "a temporary file was left: {names:?}");

    // A FIFO and a symlink to /dev/null are never replaced, even with --force.
    let fifo = d.join("fifo");
    nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::S_IRWXU).unwrap();
    let link = d.join("null");
    std::os::unix::fs::symlink("/dev/null", &link).unwrap();
    for p in [&fifo, &link] {
        let o = heapflow_run(&[
            "pile",
            &scene,
            "--out",
            p.to_str().unwrap(),
            "--quiet",
            "--force",
        ]);
        let err = o.expect_err();
        assert!(err.contains("not a regular file"), "{err}");
    }
    use std::os::unix::fs::FileTypeExt;
    assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    assert_eq!(
        fs::read_link(&link).unwrap(),
        std::path::Path::new("/dev/null")
    );
}
