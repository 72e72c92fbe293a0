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
/// to ROS 2 with the same fields).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RosTactileSection {
    /// The topic (`biotac_pub` in Penn's driver).
    pub topic: String,
    /// Which BioTac of the hand message (`bt_data[finger]`) is the servo's finger.
    #[schemars(range(min = 0, max = 15))]
    pub finger: u32,
}

impl Default for RosTactileSection {
    fn default() -> Self {
        Self {
            topic: "/biotac_pub".into(),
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
}

impl Default for RosPoseSection {
    fn default() -> Self {
        Self {
            source: PoseSource::Tf,
            topic: "/tf".into(),
            base_frame: "base_link".into(),
            tool_frame: "tool0".into(),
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
}

impl Default for RosTwistSection {
    fn default() -> Self {
        Self {
            topic: "/servo_node/delta_twist_cmds".into(),
            frame_id: String::new(),
            rate_hz: 100,
            watchdog_periods: 2,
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
        ] {
            c.require(key, ros_name(v, true), format!("{v:?}"), names);
        }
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
