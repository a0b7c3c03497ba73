//! A build without the cargo feature `mpi` started as one of several mpirun ranks must
//! refuse (each rank would simulate the whole pile and write the same bag), and name the
//! build that can. The launcher is told by its environment, as OpenMPI sets it.

#[cfg(not(feature = "mpi"))]
#[test]
fn a_build_without_mpi_refuses_to_be_one_of_several_ranks() {
    use crate::common::{heapflow_command, run};
    let dir = crate::common::ScratchDir::new("ranks-refusal");
    let bag = dir.path().join("bag");
    let r = run(heapflow_command(&["sim", "--duration", "0.01", "--out"])
        .arg(&bag)
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .env("OMPI_COMM_WORLD_RANK", "0"));
    let err = r.expect_err();
    assert!(
        err.contains("built without MPI support: cargo build --features mpi"),
        "{err}"
    );
    assert!(!bag.exists(), "a refused rank wrote {}", bag.display());
    // One rank (mpirun -np 1) is an ordinary run.
    let one = run(
        heapflow_command(&["sim", "--duration", "0.002", "--quiet", "--out"])
            .arg(&bag)
            .env("OMPI_COMM_WORLD_SIZE", "1"),
    );
    one.expect_ok();
}
