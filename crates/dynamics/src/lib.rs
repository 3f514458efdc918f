//! Crazyflie 2.x simulator with the physics of gym-pybullet-drones.

mod config;
mod floor;
mod math;
mod params;
mod state;
mod world;

pub use config::{FloorParams, Physics, SimConfig, SimConfigError, FLOOR_RIM_SEGMENTS};
pub use math::{euler_from_quat, quat_from_matrix, quat_from_rpy, reported_quat, rotation_matrix};
pub use params::{DroneParams, GND_EFF_H_CLIP, HOVER_RPM, MAX_RPM, MAX_THRUST};
pub use state::DroneState;
pub use world::{World, BULLET_DAMPING, BULLET_MAX_COORDINATE_VELOCITY};
