//! The topic names, the QoS every topic is offered with, and the bag's scene key: one
//! place for what the bag writer, the nodes and the player agree on.

use crate::io::bag::Qos;

/// Laser profiler scans.
pub const PROFILE: &str = "/profile";
/// The same scans as sensor_msgs/PointCloud2 (`profiler.points`).
pub const PROFILE_POINTS: &str = "/profile/points";
/// Base vibration state.
pub const VIBRATION: &str = "/vibration";
/// Simulated time.
pub const CLOCK: &str = "/clock";
/// Grain positions and velocities.
pub const GRAINS: &str = "/grains";
/// Flow estimates of the analysis node.
pub const FLOW: &str = "/flow";
/// NDT model fits (heapflow_analysis).
pub const NDT_FIT: &str = "/ndt_fit";
/// Time-averaged internal velocity profiles of the DEM pile.
pub const VELOCITY_PROFILE: &str = "/velocity_profile";
/// Shear band fits (Eq. 18, 19) of the analysis node.
pub const SHEAR_BAND: &str = "/shear_band";

/// The bag `custom_data` key under which `heapflow sim` stores the scene it ran, in
/// [`Scene::to_yaml`] form, so that offline analysis knows the geometry (2D planar or
/// 3D axisymmetric), the disk radius and the grain size without the scene file.
pub const SCENE_CUSTOM_DATA_KEY: &str = "heapflow_scene";

/// QoS every heapflow topic is offered with: reliable, volatile, keep-last 10, which
/// `ros2 topic echo` and `ros2 bag record` match with their defaults.
pub const TOPIC_QOS: Qos = Qos::reliable_volatile(10);
