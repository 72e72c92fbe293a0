#!/usr/bin/env python3
"""A "ROS 2 robot" for tactile-ros2, written with an independent DDS: Eclipse Cyclone DDS's
Python binding (PyPI `cyclonedds`), speaking the ROS 2 topics by their DDS names (`rt/` prefix,
`pkg::msg::dds_::Type_` type names). It needs no ROS installation:

    python3 -m pip install cyclonedds==11.0.1

It publishes, at 100 Hz for `--seconds`, a `biotac_sensors/msg/BioTacHand` of two BioTacs on
`--tactile-topic` (the second one's electrodes read 1000 + k % 10 + i, i the electrode) and a
`geometry_msgs/msg/PoseStamped` of the tool frame on `--pose-topic`; message number
`--bad-at` has electrode E5 at 5000 (not a 12-bit count: the bridge must refuse it). It prints
every `geometry_msgs/msg/TwistStamped` it receives on `--twist-topic` as one JSON object per
line: {"frame": ..., "sec": ..., "nanosec": ..., "linear": [...], "angular": [...]}.
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass, field

try:
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.idl import IdlStruct
    import cyclonedds.idl.types as t
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
except ImportError as exc:  # pragma: no cover - depends on the machine
    print(f"cyclone_robot.py: cannot import cyclonedds ({exc}); "
          "install it with `python3 -m pip install cyclonedds==11.0.1`", file=sys.stderr)
    sys.exit(4)


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class BioTacData(IdlStruct, typename="biotac_sensors::msg::dds_::BioTacData_"):
    bt_serial: str = ""
    bt_position: t.uint16 = 0
    tdc_data: t.uint16 = 0
    tac_data: t.uint16 = 0
    pdc_data: t.uint16 = 0
    pac_data: t.array[t.uint16, 22] = field(default_factory=lambda: [0] * 22)
    electrode_data: t.array[t.uint16, 19] = field(default_factory=lambda: [0] * 19)


@dataclass
class BioTacTime(IdlStruct, typename="biotac_sensors::msg::dds_::BioTacTime_"):
    frame_start_time: Time = field(default_factory=Time)
    frame_end_time: Time = field(default_factory=Time)
    tdc_ns_offset: t.uint32 = 0
    tac_ns_offset: t.uint32 = 0
    pdc_ns_offset: t.uint32 = 0
    pac_ns_offset: t.array[t.uint32, 22] = field(default_factory=lambda: [0] * 22)
    electrode_ns_offset: t.array[t.uint32, 19] = field(default_factory=lambda: [0] * 19)


@dataclass
class BioTacHand(IdlStruct, typename="biotac_sensors::msg::dds_::BioTacHand_"):
    header: Header = field(default_factory=Header)
    hand_id: str = ""
    bt_data: t.sequence[BioTacData] = field(default_factory=list)
    bt_time: BioTacTime = field(default_factory=BioTacTime)


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


def dds_name(topic):
    return "rt/" + topic.lstrip("/")


def now():
    ns = time.time_ns()
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--tactile-topic", default="/biotac_pub")
    ap.add_argument("--pose-topic", default="/tool_pose")
    ap.add_argument("--twist-topic", default="/servo_node/delta_twist_cmds")
    ap.add_argument("--bad-at", type=int, default=-1)
    args = ap.parse_args()
    dp = DomainParticipant(args.domain)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(10))
    hands = DataWriter(dp, Topic(dp, dds_name(args.tactile_topic), BioTacHand), best_effort)
    poses = DataWriter(dp, Topic(dp, dds_name(args.pose_topic), PoseStamped), best_effort)
    twists = DataReader(dp, Topic(dp, dds_name(args.twist_topic), TwistStamped),
                        Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(100)))
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < args.seconds:
        finger = [1000 + k % 10 + i for i in range(19)]
        if k == args.bad_at:
            finger[4] = 5000
        hand = BioTacHand(header=Header(stamp=now(), frame_id="hand"), hand_id="rh",
                          bt_data=[BioTacData(bt_serial="A", electrode_data=[3000] * 19),
                                   BioTacData(bt_serial="B", bt_position=1,
                                              electrode_data=finger)])
        poses.write(PoseStamped(header=Header(stamp=now(), frame_id="base_link"),
                                pose=Pose(position=Point(x=0.5, y=0.0, z=0.3),
                                          orientation=Quaternion(x=1.0, y=0.0, z=0.0, w=0.0))))
        hands.write(hand)
        for s in twists.take(100):
            print(json.dumps({"frame": s.header.frame_id, "sec": s.header.stamp.sec,
                              "nanosec": s.header.stamp.nanosec,
                              "linear": [s.twist.linear.x, s.twist.linear.y, s.twist.linear.z],
                              "angular": [s.twist.angular.x, s.twist.angular.y,
                                          s.twist.angular.z]}), flush=True)
        k += 1
        time.sleep(max(0.0, start + k * 0.01 - time.monotonic()))
    print(json.dumps({"published": k}), flush=True)


if __name__ == "__main__":
    main()
