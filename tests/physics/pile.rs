//! Reference comparison of the settled pile: the paper's 2D scene, built and settled
//! from a random fill, must come to the paper's angle of repose (tan theta_c = 0.35 with
//! mu_m = 0.8, Sec. II B 2; LAMMPS on the same deck gives 0.32-0.34).

use heapflow::Scene;
use heapflow::Simulation;
use heapflow::dem::Dim2;
use heapflow::instruments::laser::fit_slope;
use heapflow::tier::core::{Quiet, Start};

#[test]
fn settled_paper_2d_pile_has_the_angle_of_repose() {
    let scene = Scene::from_file(&crate::common::launch_config("paper_2d.yaml")).unwrap();
    let sim = Simulation::<Dim2>::prepare(&scene, Start::Build, &mut Quiet).unwrap();
    let n = sim.world.grains.n_free();
    // LAMMPS keeps ~3,600 disks on the base from the same fill (peers/lammps/README).
    assert!((3000..4500).contains(&n), "{n} grains on the disk");
    let prof: Vec<(f64, f64)> = sim
        .smoothed_profile()
        .into_iter()
        .map(|(r, h)| (r * 1e3, h * 1e3))
        .collect();
    let slope = -fit_slope(&prof, 10.0, 30.0).unwrap();
    eprintln!(
        "settled: {n} grains, tan theta = {slope:.4}, settling {:?}",
        sim.settled
    );
    // The seeds of this scene scatter by about 5 % in repose (docs/tradeoff.md,
    // 18.0-19.0 deg); 0.03 in tan theta is that spread around the paper's 0.35, and
    // leaves out the 0.30 that docs/tradeoff.md calls far beyond it.
    assert!((slope - 0.35).abs() <= 0.03, "tan theta = {slope}");
}
