//! `tactile-ros2`: the servo on ROS 2. On the iceoryx2 side a driver (`docs/HARDWARE.md`): it
//! publishes `TactileSample` and `RobotState` and takes `TwistCommand`; on the ROS 2 side a node
//! that reads a BioTac hand message and the arm's tool frame and publishes
//! `geometry_msgs/msg/TwistStamped` for MoveIt Servo.
//!
//! **Why `ros2-client`.** It is a ROS 2 client in pure Rust over RustDDS: no ROS installation,
//! no C toolchain, and it speaks ROS 2's DDS wire form (`rt/` topic names,
//! `pkg::msg::dds_::Type_` type names, CDR bodies), so any ROS 2 node on the machine or the
//! network talks to it. `r2r` and `rclrs` bind the C `rcl` and need a sourced ROS 2 to build;
//! `ros2_rust`-generated messages need the ROS build tools. The messages here are serde types
//! laid out field for field as the `.msg` files ([`msgs`]); the test speaks to the bridge with
//! an independent DDS (Eclipse Cyclone DDS's Python binding).
//!
//! - [`msgs`]: the ROS 2 messages the bridge reads and writes;
//! - [`convert`]: ROS messages to the wire contract's and back, with the checks that refuse a
//!   malformed or out-of-range message;
//! - [`bridge`]: the loop;
//! - [`services`]: enable, disable, calibrate and capture-target as ROS 2 services, and the
//!   servo's status as diagnostics, on a thread beside the loop.
// Functions stay under 80 lines or say why (`#[allow(clippy::too_many_lines, reason = ...)]`);
// tests may read as one long scenario.
#![cfg_attr(not(test), warn(clippy::too_many_lines))]

pub mod bridge;
pub mod convert;
pub mod msgs;
pub mod services;
