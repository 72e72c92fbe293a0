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

`--message biotac_all` publishes a `sr_robot_msgs/msg/BiotacAll` instead (the second BioTac's
electrodes as above; the bad message's E5 reads -3), and every message number a
`sensor_msgs/msg/JointState` of j1..j7 on `--joints-topic` (positions 0.1 i, velocities 0.01 i)
and a `TwistStamped` of the tool's executed twist on `--tool-twist-topic` (0.004 m/s along x,
-0.2 rad/s about z).

`--call /tactile_ros2/enable [--data false]` (std_srvs/srv/SetBool) or `--call
/tactile_ros2/calibrate` (std_srvs/srv/Trigger) calls a service once and prints the reply as JSON
({"success": ..., "message": ...}); `--diagnostics --after T` prints the first
`diagnostic_msgs/msg/DiagnosticArray` on /diagnostics stamped after T (Unix s) as a JSON list.

With `--sim-prefix P` it is the robot of a closed loop instead: the simulator (`tactile-sim run
--prefix P`) is its sensor and arm. Each of the simulator's tactile samples (iceoryx2, PyPI
iceoryx2 0.10.0, the payloads of ipc/README.md) goes out as a BioTacHand (BioTac `--finger` of
`--fingers`, the others reading 3000), stamped with the system clock when sent, each robot state
before it as the tool frame (`--pose-source tf`: a TFMessage on `--pose-topic` from `base_link`
to `tool0`; `pose`: a PoseStamped); every TwistStamped received goes back to the simulator as a
TwistCommand. It runs until `--seconds` or SIGTERM, then prints one JSON object: the messages
carried, the latency from a hand message's stamp to the first twist with that stamp (ms: p50,
p99, p99.9), and how the twists ended (`last_moving_repeats`: how many times the last non-zero
twist came again after its first arrival; `zero_after_ms`: from that first arrival to the zero
twist after it).
"""

import argparse
import json
import math
import os
import signal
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


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: t.sequence[TransformStamped] = field(default_factory=list)


@dataclass
class Biotac(IdlStruct, typename="sr_robot_msgs::msg::dds_::Biotac_"):
    pac0: t.int16 = 0
    pac1: t.int16 = 0
    pdc: t.int16 = 0
    tac: t.int16 = 0
    tdc: t.int16 = 0
    electrodes: t.sequence[t.int16] = field(default_factory=list)


@dataclass
class BiotacAll(IdlStruct, typename="sr_robot_msgs::msg::dds_::BiotacAll_"):
    header: Header = field(default_factory=Header)
    tactiles: t.array[Biotac, 5] = field(default_factory=lambda: [Biotac() for _ in range(5)])


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: t.sequence[str] = field(default_factory=list)
    position: t.sequence[t.float64] = field(default_factory=list)
    velocity: t.sequence[t.float64] = field(default_factory=list)
    effort: t.sequence[t.float64] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: t.sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: t.sequence[DiagnosticStatus] = field(default_factory=list)


# std_srvs on DDS as rmw_fastrtps_cpp lays them out (the bridge's `services.mapping =
# "enhanced"`, its default): the request and reply structures alone, on rq/<name>Request and
# rr/<name>Reply.
@dataclass
class SetBool_Request(IdlStruct, typename="std_srvs::srv::dds_::SetBool_Request_"):
    data: bool = False


@dataclass
class SetBool_Response(IdlStruct, typename="std_srvs::srv::dds_::SetBool_Response_"):
    success: bool = False
    message: str = ""


@dataclass
class Trigger_Request(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Request_"):
    structure_needs_at_least_one_member: t.uint8 = 0


@dataclass
class Trigger_Response(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Response_"):
    success: bool = False
    message: str = ""


def dds_name(topic):
    return "rt/" + topic.lstrip("/")


def now():
    ns = time.time_ns()
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def synthetic(args, dp, hands, poses, twists):
    """The robot of the message test: made-up readings, a fixed pose and joints."""
    joints = DataWriter(dp, Topic(dp, dds_name(args.joints_topic), JointState),
                        Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(10)))
    tool_twists = DataWriter(dp, Topic(dp, dds_name(args.tool_twist_topic), TwistStamped),
                             Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(10)))
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < args.seconds:
        finger = [1000 + k % 10 + i for i in range(19)]
        if k == args.bad_at:
            finger[4] = 5000 if args.message == "biotac_hand" else -3
        joints.write(JointState(header=Header(stamp=now()),
                                name=[f"j{i + 1}" for i in range(7)],
                                position=[0.1 * (i + 1) for i in range(7)],
                                velocity=[0.01 * (i + 1) for i in range(7)]))
        tool_twists.write(TwistStamped(header=Header(stamp=now(), frame_id="base_link"),
                                       twist=Twist(linear=Vector3(x=0.004),
                                                   angular=Vector3(z=-0.2))))
        poses.write(PoseStamped(header=Header(stamp=now(), frame_id="base_link"),
                                pose=Pose(position=Point(x=0.5, y=0.0, z=0.3),
                                          orientation=Quaternion(x=1.0, y=0.0, z=0.0, w=0.0))))
        if args.message == "biotac_hand":
            hands.write(BioTacHand(header=Header(stamp=now(), frame_id="hand"), hand_id="rh",
                                   bt_data=[BioTacData(bt_serial="A",
                                                       electrode_data=[3000] * 19),
                                            BioTacData(bt_serial="B", bt_position=1,
                                                       electrode_data=finger)]))
        else:
            tactiles = [Biotac(electrodes=[3000] * 19) for _ in range(5)]
            tactiles[1] = Biotac(pdc=2000, electrodes=finger)
            hands.write(BiotacAll(header=Header(stamp=now(), frame_id="rh_palm"),
                                  tactiles=tactiles))
        for s in twists.take(100):
            print(json.dumps({"frame": s.header.frame_id, "sec": s.header.stamp.sec,
                              "nanosec": s.header.stamp.nanosec,
                              "linear": [s.twist.linear.x, s.twist.linear.y, s.twist.linear.z],
                              "angular": [s.twist.angular.x, s.twist.angular.y,
                                          s.twist.angular.z]}), flush=True)
        k += 1
        time.sleep(max(0.0, start + k * 0.01 - time.monotonic()))
    print(json.dumps({"published": k}), flush=True)


def wire_contract():
    """The simulator's side of the closed loop: the payloads of ipc/README.md in ctypes and the
    clean-up before a node, from ipc/examples/minimal_driver.py (a driver's declarations; this
    robot is the daemon's counterpart on the same services)."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                                    "ipc", "examples"))
    import minimal_driver
    return minimal_driver


def quaternion(r):
    """The unit quaternion of row-major rotation matrix `r` (Shepperd's method)."""
    m = [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]]
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = ((m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        q = (0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s)
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        q = ((m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        q = ((m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s)
    n = math.sqrt(sum(c * c for c in q))
    return Quaternion(x=q[0] / n, y=q[1] / n, z=q[2] / n, w=q[3] / n)


def percentile(sorted_values, p):
    if not sorted_values:
        return None
    return sorted_values[min(len(sorted_values) - 1, int(p / 100.0 * len(sorted_values)))]


def closed_loop(args, dp, hands, poses, twists):
    """The simulator under --sim-prefix as the robot behind ROS 2."""
    try:
        import iceoryx2 as iox2
    except ImportError as exc:
        sys.exit(f"cyclone_robot.py: cannot import iceoryx2 ({exc}); "
                 "python3 -m pip install iceoryx2==0.10.0")
    wire = wire_contract()
    TactileSample, RobotState, TwistCommand = wire.TactileSample, wire.RobotState, wire.TwistCommand
    f64 = wire.f64
    stop = [False]
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.__setitem__(0, True))
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    wire.remove_unfinished_segments()
    node = (iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc))

    def name(tail):
        return iox2.ServiceName.new(f"{args.sim_prefix}/{tail}")
    deadline = time.monotonic() + 30
    while True:
        try:
            samples = node.service_builder(name("tactile/sample")).publish_subscribe(
                TactileSample).open().subscriber_builder().create()
            states = node.service_builder(name("robot/state")).publish_subscribe(
                RobotState).open().subscriber_builder().create()
            commands = node.service_builder(name("robot/twist")).publish_subscribe(
                TwistCommand).open().publisher_builder().create()
            wake = node.service_builder(name("robot/twist")).event().open() \
                .notifier_builder().create()
            break
        except (iox2.PublishSubscribeOpenError, iox2.EventOpenError) as exc:
            if "DoesNotExist" not in repr(exc) or time.monotonic() > deadline:
                sys.exit(f"cyclone_robot.py: cannot open the simulator's services under "
                         f"{args.sim_prefix!r}: {exc!r}")
            time.sleep(0.1)
    print(f"cyclone_robot.py: carrying {args.sim_prefix!r} onto ROS 2 domain {args.domain}",
          file=sys.stderr, flush=True)
    start = time.monotonic()
    sent = {}  # header stamp -> monotonic ns when the hand message went out
    latencies, received = [], []  # received: (monotonic ns, stamp, moving)
    tally = {"hands": 0, "poses": 0, "twists": 0, "commands": 0}
    seq, last_sample = 0, None
    while not stop[0] and (args.seconds <= 0 or time.monotonic() - start < args.seconds):
        busy = False
        while True:
            st = states.receive()
            if st is None:
                break
            busy = True
            r = RobotState.from_buffer_copy(st.payload().contents)
            stamp = now()
            p = r.ee_position
            q = quaternion(list(r.ee_rotation))
            if args.pose_source == "tf":
                poses.write(TFMessage(transforms=[TransformStamped(
                    header=Header(stamp=stamp, frame_id="base_link"), child_frame_id="tool0",
                    transform=Transform(translation=Vector3(x=p[0], y=p[1], z=p[2]),
                                        rotation=q))]))
            else:
                poses.write(PoseStamped(header=Header(stamp=stamp, frame_id="base_link"),
                                        pose=Pose(position=Point(x=p[0], y=p[1], z=p[2]),
                                                  orientation=q)))
            tally["poses"] += 1
        while True:
            smp = samples.receive()
            if smp is None:
                break
            busy = True
            last_sample = TactileSample.from_buffer_copy(smp.payload().contents)
            bts = [BioTacData(bt_serial=f"S{i}", bt_position=i, electrode_data=[3000] * 19)
                   for i in range(args.fingers)]
            bts[args.finger].electrode_data = list(last_sample.counts)
            stamp = now()
            hands.write(BioTacHand(header=Header(stamp=stamp, frame_id="hand"), hand_id="rh",
                                   bt_data=bts))
            sent[(stamp.sec, stamp.nanosec)] = time.monotonic_ns()
            tally["hands"] += 1
        for tw in twists.take(100):
            busy = True
            arrived = time.monotonic_ns()
            key = (tw.header.stamp.sec, tw.header.stamp.nanosec)
            at = sent.pop(key, None)
            if at is not None:
                latencies.append((arrived - at) * 1e-6)
            v = [tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z,
                 tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z]
            received.append((arrived, key, any(c != 0.0 for c in v)))
            tally["twists"] += 1
            ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
            commands.send_copy(TwistCommand(
                seq=seq, timestamp_ns=ns,
                sample_seq=last_sample.seq if last_sample else 0,
                sample_timestamp_ns=last_sample.timestamp_ns if last_sample else 0,
                twist=(f64 * 6)(*v), state=2, _reserved=0))
            wake.notify()
            seq += 1
            tally["commands"] += 1
        if len(sent) > 1000:  # stamps no twist answered
            for k in sorted(sent)[:500]:
                del sent[k]
        if seq % 128 == 0:
            commands.update_connections()
        if not busy:
            time.sleep(0.0003)
    latencies.sort()
    out = dict(tally)
    out["latency_ms"] = {"n": len(latencies), "p50": percentile(latencies, 50),
                         "p99": percentile(latencies, 99), "p99.9": percentile(latencies, 99.9)}
    last = max((i for i, r in enumerate(received) if r[2]), default=None)
    if last is not None:
        key = received[last][1]
        first = min(i for i, r in enumerate(received) if r[1] == key)
        out["last_moving_repeats"] = sum(1 for r in received[first:last + 1] if r[1] == key) - 1
        if last + 1 < len(received):
            out["zero_after_ms"] = (received[last + 1][0] - received[first][0]) * 1e-6
            out["zeros_after"] = len(received) - last - 1
    print(json.dumps(out), flush=True)


def call(args, dp):
    """One service call (`--call NAME`, `--data` for SetBool); prints the reply as JSON."""
    name = args.call.lstrip("/")
    setbool = name.endswith("/enable")
    req_t, resp_t = ((SetBool_Request, SetBool_Response) if setbool
                     else (Trigger_Request, Trigger_Response))
    reliable = Qos(Policy.Reliability.Reliable(1_000_000_000), Policy.History.KeepLast(10))
    writer = DataWriter(dp, Topic(dp, f"rq/{name}Request", req_t), reliable)
    reader = DataReader(dp, Topic(dp, f"rr/{name}Reply", resp_t), reliable)
    deadline = time.monotonic() + args.seconds
    # Discovery first: the server's reader and writer matched, as a ROS client waits for the
    # service to be available.
    while (writer.get_matched_subscriptions() == [] or reader.get_matched_publications() == []):
        if time.monotonic() > deadline:
            sys.exit(f"cyclone_robot.py: no server of {args.call} within {args.seconds} s")
        time.sleep(0.05)
    writer.write(req_t(data=args.data == "true") if setbool else req_t())
    while time.monotonic() < deadline:
        for r in reader.take(10):
            print(json.dumps({"success": bool(r.success), "message": r.message}), flush=True)
            return
        time.sleep(0.01)
    sys.exit(f"cyclone_robot.py: no reply from {args.call} within {args.seconds} s")


def diagnostics(args, dp):
    """The first DiagnosticArray on /diagnostics with a stamp after `--after` (Unix s)."""
    reader = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray),
                        Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(10)))
    deadline = time.monotonic() + args.seconds
    while time.monotonic() < deadline:
        for d in reader.take(10):
            if d.header.stamp.sec + d.header.stamp.nanosec * 1e-9 < args.after:
                continue
            print(json.dumps([{"level": s.level, "name": s.name, "message": s.message,
                               "hardware_id": s.hardware_id,
                               "values": {kv.key: kv.value for kv in s.values}}
                              for s in d.status]), flush=True)
            return
        time.sleep(0.01)
    sys.exit(f"cyclone_robot.py: no diagnostics within {args.seconds} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--tactile-topic", default="/biotac_pub")
    ap.add_argument("--pose-topic", default="/tool_pose")
    ap.add_argument("--twist-topic", default="/servo_node/delta_twist_cmds")
    ap.add_argument("--bad-at", type=int, default=-1)
    ap.add_argument("--sim-prefix", help="carry this simulator's streams (the closed loop)")
    ap.add_argument("--pose-source", choices=["tf", "pose"], default="pose")
    ap.add_argument("--fingers", type=int, default=1)
    ap.add_argument("--finger", type=int, default=0)
    ap.add_argument("--message", choices=["biotac_hand", "biotac_all"], default="biotac_hand")
    ap.add_argument("--joints-topic", default="/joint_states")
    ap.add_argument("--tool-twist-topic", default="/tool_twist")
    ap.add_argument("--call", metavar="SERVICE", help="call this service once (e.g. "
                    "/tactile_ros2/enable) and print the reply")
    ap.add_argument("--data", choices=["true", "false"], default="true")
    ap.add_argument("--diagnostics", action="store_true",
                    help="print the first DiagnosticArray stamped after --after")
    ap.add_argument("--after", type=float, default=0.0)
    args = ap.parse_args()
    if not 0 <= args.finger < args.fingers:
        ap.error("--finger must be below --fingers")
    dp = DomainParticipant(args.domain)
    if args.call:
        return call(args, dp)
    if args.diagnostics:
        return diagnostics(args, dp)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(10))
    hand_type = BiotacAll if args.message == "biotac_all" else BioTacHand
    hands = DataWriter(dp, Topic(dp, dds_name(args.tactile_topic), hand_type), best_effort)
    pose_type = TFMessage if args.pose_source == "tf" and args.sim_prefix else PoseStamped
    poses = DataWriter(dp, Topic(dp, dds_name(args.pose_topic), pose_type), best_effort)
    twists = DataReader(dp, Topic(dp, dds_name(args.twist_topic), TwistStamped),
                        Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(100)))
    if args.sim_prefix:
        closed_loop(args, dp, hands, poses, twists)
    else:
        synthetic(args, dp, hands, poses, twists)


if __name__ == "__main__":
    main()
