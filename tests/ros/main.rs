//! The `ros` test binary: everything that speaks DDS, each test inside its own
//! loopback-only network namespace (tests/common/netns.rs). heapflow's nodes judged by
//! Cyclone DDS and by a real ROS 2 Jazzy stack (rclpy on rmw_fastrtps_cpp,
//! `real_ros2`), `heapflow launch`'s bags, the Foxglove live view, and DDS delivery
//! regressions in process (those re-run this binary inside a namespace, filtered to the
//! one test).
//!
//! Each module was a test binary of its own; run one with a filter on its name, e.g.
//! `cargo test --release --test ros -- ros_peers::`.

#[path = "../common/mod.rs"]
mod common;

mod dds_delivery;
mod foxglove;
mod launch_bags;
mod params_real;
mod real_ros2;
mod ros_peers;
