//! `tactile-ros2`'s configuration: the ROS 2 topics, frames and rates of the bridge.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{Check, Config, IpcSection};

/// `tactile-ros2`'s configuration file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Config {
    /// The iceoryx2 side: the prefix of the daemon's services.
    pub ipc: IpcSection,
    /// The ROS 2 node.
    pub node: RosNodeSection,
    /// The tactile topic the bridge reads.
    pub tactile: RosTactileSection,
    /// Where the arm's tool frame comes from.
    pub pose: RosPoseSection,
    /// The twist the bridge publishes for MoveIt Servo.
    pub twist: RosTwistSection,
    /// The arm's joints (`sensor_msgs/msg/JointState`), optional.
    pub joints: RosJointsSection,
    /// The enable, disable, calibrate and capture-target services.
    pub services: RosServicesSection,
    /// The servo's status as `diagnostic_msgs/msg/DiagnosticArray`.
    pub diagnostics: RosDiagnosticsSection,
    /// Quality of service of the topics.
    pub qos: RosQosSection,
}

/// Which tactile message the topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TactileMessage {
    /// `biotac_sensors/msg/BioTacHand` (Penn's `biotac_sensors`): `bt_data[finger]`.
    BiotacHand,
    /// `sr_robot_msgs/msg/BiotacAll` (the Shadow Hand, `/rh/tactile`): `tactiles[finger]`.
    BiotacAll,
}

/// The arm's joint states (`sensor_msgs/msg/JointState`): copied into the robot state's joint
/// positions and velocities (the daemon servoes in Cartesian terms; the flight recorder and
/// `tactile-train record` keep them).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RosJointsSection {
    /// The topic (`/joint_states`); empty: none.
    pub topic: String,
    /// The arm's joints in order, at most 7; empty: the message's first 7.
    pub names: Vec<String>,
}

/// How ROS 2 requests and replies are laid out on DDS, which depends on the caller's RMW.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ServiceMappingSetting {
    /// `rmw_fastrtps_cpp` (ROS 2's default RMW) and `rmw_connextdds`: the request's identity in
    /// the DDS sample, the payload alone.
    Enhanced,
    /// `rmw_cyclonedds_cpp`: a 16-byte request header before the payload.
    Cyclone,
}

/// The services, answered through the daemon's control service.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosServicesSection {
    /// Offer them.
    pub enabled: bool,
    /// Their namespace: `<namespace>/enable` (`std_srvs/srv/SetBool`: true enables, false
    /// disables), `<namespace>/calibrate` and `<namespace>/capture_target`
    /// (`std_srvs/srv/Trigger`). Empty: `/<node.name>`.
    pub namespace: String,
    /// The callers' RMW's layout: `enhanced` or `cyclone`.
    pub mapping: ServiceMappingSetting,
}

impl Default for RosServicesSection {
    fn default() -> Self {
        Self {
            enabled: true,
            namespace: String::new(),
            mapping: ServiceMappingSetting::Enhanced,
        }
    }
}

/// The servo's status on ROS 2.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosDiagnosticsSection {
    /// The topic (`/diagnostics`, where `rqt_robot_monitor` and the diagnostic aggregator
    /// look).
    pub topic: String,
    /// Statuses per second; 0: none.
    #[schemars(range(min = 0, max = 100), extend("unit" = "Hz"))]
    pub rate_hz: u32,
}

impl Default for RosDiagnosticsSection {
    fn default() -> Self {
        Self {
            topic: "/diagnostics".into(),
            rate_hz: 1,
        }
    }
}

/// DDS reliability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Best effort: matches best-effort and reliable peers; nothing resent.
    BestEffort,
    /// Reliable: a reader matches only reliable writers.
    Reliable,
}

/// Quality of service.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosQosSection {
    /// The readers of the tactile, pose and joint topics (best effort matches every writer;
    /// reliable only reliable ones).
    pub sensor_reliability: Reliability,
    /// Their history (messages kept between two passes of the bridge, 200 µs apart).
    #[schemars(range(min = 1, max = 100))]
    pub sensor_depth: u32,
    /// The twist's writer (reliable matches every reader; best effort only best-effort ones).
    pub twist_reliability: Reliability,
    /// Its history.
    #[schemars(range(min = 1, max = 100))]
    pub twist_depth: u32,
}

impl Default for RosQosSection {
    fn default() -> Self {
        Self {
            sensor_reliability: Reliability::BestEffort,
            sensor_depth: 10,
            twist_reliability: Reliability::Reliable,
            twist_depth: 1,
        }
    }
}

/// The bridge's ROS 2 node.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosNodeSection {
    /// The DDS domain (ROS_DOMAIN_ID).
    #[schemars(range(min = 0, max = 232))]
    pub domain_id: u16,
    /// The node's name.
    pub name: String,
    /// The node's namespace (`/` for none).
    pub namespace: String,
}

impl Default for RosNodeSection {
    fn default() -> Self {
        Self {
            domain_id: 0,
            name: "tactile_ros2".into(),
            namespace: "/".into(),
        }
    }
}

/// The tactile topic: `biotac_sensors/msg/BioTacHand` (Penn's `biotac_sensors` driver, ported
/// to ROS 2 with the same fields) or `sr_robot_msgs/msg/BiotacAll` (the Shadow Hand).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosTactileSection {
    /// The topic (`/biotac_pub` in Penn's driver, `/rh/tactile` on a Shadow Hand).
    pub topic: String,
    /// `biotac_hand` or `biotac_all`.
    pub message: TactileMessage,
    /// Which BioTac of the message (`bt_data[finger]`, `tactiles[finger]`) is the servo's
    /// finger.
    #[schemars(range(min = 0, max = 15))]
    pub finger: u32,
}

impl Default for RosTactileSection {
    fn default() -> Self {
        Self {
            topic: "/biotac_pub".into(),
            message: TactileMessage::BiotacHand,
            finger: 0,
        }
    }
}

/// Where the tool frame's pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// `tf2_msgs/msg/TFMessage` on `/tf`: the transform from `base_frame` to `tool_frame`
    /// (published directly, not chained).
    Tf,
    /// `geometry_msgs/msg/PoseStamped` on `topic`: the tool frame in `base_frame`.
    PoseStamped,
}

/// The arm's state.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosPoseSection {
    /// `tf` or `pose_stamped`.
    pub source: PoseSource,
    /// The topic (`/tf` for `tf`).
    pub topic: String,
    /// The arm's base frame (the twist's frame too, unless `twist.frame_id` says otherwise).
    pub base_frame: String,
    /// The finger's frame (the end effector of the servo).
    pub tool_frame: String,
    /// A `geometry_msgs/msg/TwistStamped` of the tool's executed twist in `base_frame` (an arm
    /// controller's state); empty: the twist is differenced from consecutive poses.
    pub twist_topic: String,
}

impl Default for RosPoseSection {
    fn default() -> Self {
        Self {
            source: PoseSource::Tf,
            topic: "/tf".into(),
            base_frame: "base_link".into(),
            tool_frame: "tool0".into(),
            twist_topic: String::new(),
        }
    }
}

/// The twist out.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosTwistSection {
    /// The topic MoveIt Servo reads (`command_in_type: speed_units`).
    pub topic: String,
    /// The frame id of the twist (the daemon's twists are in the arm's base frame); empty: the
    /// pose's `base_frame`.
    pub frame_id: String,
    /// Twists published per second (the newest command, or zero when it is stale).
    #[schemars(range(min = 1, max = 1000), extend("unit" = "Hz"))]
    pub rate_hz: u32,
    /// Periods of `rate_hz` without a new command from the daemon before the twist is zero.
    #[schemars(range(min = 1, max = 100))]
    pub watchdog_periods: u32,
    /// The arm's linear speed limit: a command above it is refused (zero twist instead).
    #[schemars(range(min = 0.001, max = 10.0), extend("unit" = "m/s"))]
    pub max_linear_speed: f64,
    /// The arm's angular speed limit.
    #[schemars(range(min = 0.01, max = 100.0), extend("unit" = "rad/s"))]
    pub max_angular_speed: f64,
    /// A step in linear velocity is ramped within this (a stop never is).
    #[schemars(range(min = 0.01, max = 1000.0), extend("unit" = "m/s^2"))]
    pub max_linear_accel: f64,
    /// A step in angular velocity is ramped within this.
    #[schemars(range(min = 0.1, max = 10000.0), extend("unit" = "rad/s^2"))]
    pub max_angular_accel: f64,
}

impl Default for RosTwistSection {
    fn default() -> Self {
        Self {
            topic: "/servo_node/delta_twist_cmds".into(),
            frame_id: String::new(),
            rate_hz: 100,
            watchdog_periods: 2,
            max_linear_speed: 0.05,
            max_angular_speed: 1.0,
            max_linear_accel: 2.0,
            max_angular_accel: 50.0,
        }
    }
}

/// A ROS 2 name: `/`-separated tokens of letters, digits and `_`, not starting with a digit.
fn ros_name(s: &str, absolute_allowed: bool) -> bool {
    let body = if absolute_allowed {
        s.strip_prefix('/').unwrap_or(s)
    } else {
        s
    };
    !body.is_empty()
        && body.split('/').all(|t| {
            !t.is_empty()
                && !t.starts_with(|c: char| c.is_ascii_digit())
                && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

impl Config for Ros2Config {
    const PROCESS: &'static str = "ros2";

    fn check(&self, c: &mut Check) {
        self.ipc.check(c);
        let names = "/-separated letters, digits and _, each part not starting with a digit";
        for (key, v) in [
            ("tactile.topic", &self.tactile.topic),
            ("pose.topic", &self.pose.topic),
            ("twist.topic", &self.twist.topic),
            ("diagnostics.topic", &self.diagnostics.topic),
        ] {
            c.require(key, ros_name(v, true), format!("{v:?}"), names);
        }
        for (key, v) in [
            ("joints.topic", &self.joints.topic),
            ("pose.twist_topic", &self.pose.twist_topic),
            ("services.namespace", &self.services.namespace),
        ] {
            c.require(
                key,
                v.is_empty() || ros_name(v, true),
                format!("{v:?}"),
                "empty, or a ROS 2 name",
            );
        }
        c.require(
            "joints.names",
            self.joints.names.len() <= 7,
            format!("{} names", self.joints.names.len()),
            "at most 7 (the robot state's joints)",
        );
        c.require(
            "tactile.finger",
            self.tactile.message == TactileMessage::BiotacHand || self.tactile.finger < 5,
            self.tactile.finger.to_string(),
            "0 to 4 (a BiotacAll has five)",
        );
        c.require(
            "node.name",
            ros_name(&self.node.name, false) && !self.node.name.contains('/'),
            format!("{:?}", self.node.name),
            "letters, digits and _, not starting with a digit",
        );
        c.require(
            "node.namespace",
            self.node.namespace == "/" || ros_name(&self.node.namespace, true),
            format!("{:?}", self.node.namespace),
            "/ or a ROS 2 name",
        );
        for (key, v) in [
            ("pose.base_frame", &self.pose.base_frame),
            ("pose.tool_frame", &self.pose.tool_frame),
        ] {
            c.require(key, !v.is_empty(), format!("{v:?}"), "a frame name");
        }
        c.require(
            "pose.tool_frame",
            self.pose.tool_frame != self.pose.base_frame,
            format!("{:?}", self.pose.tool_frame),
            "another frame than pose.base_frame",
        );
    }
}
