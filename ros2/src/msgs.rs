//! The ROS 2 messages of the bridge, field for field as their `.msg` definitions (CDR encodes
//! the fields in order; fixed-size arrays without a length, sequences and strings with one).
//! Each type's ROS name is its [`RosType`].

use serde::{Deserialize, Serialize};

/// A message's ROS 2 package and name (`geometry_msgs`, `TwistStamped`).
pub trait RosType {
    /// The package.
    const PACKAGE: &'static str;
    /// The message name.
    const NAME: &'static str;
}

macro_rules! ros_type {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl RosType for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
        }
        impl ros2_client::Message for $t {}
    };
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, below 1e9.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When.
    pub stamp: Time,
    /// The frame.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// m/s.
    pub linear: Vector3,
    /// rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The twist.
    pub twist: Twist,
}
ros_type!(TwistStamped, "geometry_msgs", "TwistStamped");

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose` (its `Point` has the fields of a [`Vector3`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position (m).
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and the frame the pose is in.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}
ros_type!(PoseStamped, "geometry_msgs", "PoseStamped");

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation (m).
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Child in parent.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}
ros_type!(TfMessage, "tf2_msgs", "TFMessage");

/// `biotac_sensors/msg/BioTacData`: one BioTac of a hand.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BioTacData {
    /// The sensor's serial number.
    pub bt_serial: String,
    /// Its position on the hand.
    pub bt_position: u16,
    /// Temperature.
    pub tdc_data: u16,
    /// Heat flow.
    pub tac_data: u16,
    /// Static pressure.
    pub pdc_data: u16,
    /// Dynamic pressure (22 samples).
    pub pac_data: [u16; 22],
    /// The 19 electrodes (12-bit counts): what the servo reads.
    pub electrode_data: [u16; 19],
}

/// `biotac_sensors/msg/BioTacTime`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BioTacTime {
    /// When the frame began.
    pub frame_start_time: Time,
    /// When it ended.
    pub frame_end_time: Time,
    /// When in the frame the temperature was sampled (ns after its start).
    pub tdc_ns_offset: u32,
    /// The heat flow's offset (ns).
    pub tac_ns_offset: u32,
    /// The static pressure's offset (ns).
    pub pdc_ns_offset: u32,
    /// The dynamic pressure samples' offsets (ns).
    pub pac_ns_offset: [u32; 22],
    /// The electrodes' offsets (ns).
    pub electrode_ns_offset: [u32; 19],
}

/// `biotac_sensors/msg/BioTacHand`: every BioTac of a hand (Penn's `biotac_sensors`, its ROS 1
/// fields on ROS 2).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BioTacHand {
    /// Stamp and frame.
    pub header: Header,
    /// The hand.
    pub hand_id: String,
    /// One per BioTac.
    pub bt_data: Vec<BioTacData>,
    /// The frame's timing.
    pub bt_time: BioTacTime,
}
ros_type!(BioTacHand, "biotac_sensors", "BioTacHand");

/// `sr_robot_msgs/msg/Biotac`: one BioTac of the Shadow Hand.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Biotac {
    /// Dynamic pressure, first sample.
    pub pac0: i16,
    /// Dynamic pressure, second sample.
    pub pac1: i16,
    /// Static pressure.
    pub pdc: i16,
    /// Heat flow.
    pub tac: i16,
    /// Temperature.
    pub tdc: i16,
    /// The electrodes (19 on a BioTac; the servo reads 19).
    pub electrodes: Vec<i16>,
}

/// `sr_robot_msgs/msg/BiotacAll`: the five BioTacs of a Shadow Hand (`/rh/tactile`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BiotacAll {
    /// Stamp and frame.
    pub header: Header,
    /// Thumb, first, middle, ring, little finger.
    pub tactiles: [Biotac; 5],
}
ros_type!(BiotacAll, "sr_robot_msgs", "BiotacAll");

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp.
    pub header: Header,
    /// The joints' names.
    pub name: Vec<String>,
    /// Positions (rad or m).
    pub position: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
}
ros_type!(JointState, "sensor_msgs", "JointState");

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// The value.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// 0 OK, 1 WARN, 2 ERROR, 3 STALE.
    pub level: u8,
    /// What is reported on (`tactile_ros2: servo`).
    pub name: String,
    /// A human-readable summary.
    pub message: String,
    /// The hardware (the daemon's service prefix).
    pub hardware_id: String,
    /// The figures.
    pub values: Vec<KeyValue>,
}

/// `diagnostic_msgs/msg/DiagnosticArray` (on `/diagnostics`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Stamp.
    pub header: Header,
    /// One status per component.
    pub status: Vec<DiagnosticStatus>,
}
ros_type!(DiagnosticArray, "diagnostic_msgs", "DiagnosticArray");

/// `std_srvs/srv/SetBool` request.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SetBoolRequest {
    /// true: enable; false: disable.
    pub data: bool,
}
impl ros2_client::Message for SetBoolRequest {}

/// `std_srvs/srv/SetBool` and `std_srvs/srv/Trigger` response.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ServiceResponse {
    /// Whether the daemon did it.
    pub success: bool,
    /// The daemon's answer, or why it was not asked.
    pub message: String,
}
impl ros2_client::Message for ServiceResponse {}

/// `std_srvs/srv/Trigger` request: no fields (ROS 2 gives an empty message one byte,
/// `structure_needs_at_least_one_member`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerRequest {
    /// Always 0.
    pub structure_needs_at_least_one_member: u8,
}
impl ros2_client::Message for TriggerRequest {}
