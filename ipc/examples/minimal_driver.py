#!/usr/bin/env python3
"""A minimal driver for `tactiled` in Python, on PyPI's iceoryx2 (0.10.0, the Rust crate's
version) and ctypes declarations of ipc/README.md, nothing else of the project: the same as
ipc/examples/minimal_driver.rs (docs/HARDWARE.md). Its "hardware" is a stand-in: 19 electrodes
reading a steady 3000 counts with a little noise, and an arm whose end effector integrates the
velocity commands it accepts. Replace `Hardware` with the real sensor and arm.

Every 10 ms: measure, publish the robot state and then the tactile sample (stamped with
CLOCK_MONOTONIC when measured, sequence numbers up by one), notify the sample's event, take the
newest twist command. The arm moves only on a command that is fresh (watchdog: none for 2
periods stops it), finite, of this protocol version (`_reserved` 0) and within its own speed
limits; steps in velocity are ramped, a stop never is.

    python3 ipc/examples/minimal_driver.py --prefix tactile --seconds 10

It opens the daemon's services (start tactiled first, or it waits for them) and prints what it
did when it ends (after --seconds, on Ctrl-C or SIGTERM).
"""
import argparse
import ctypes
import math
import os
import signal
import stat
import sys
import time

import iceoryx2 as iox2

u16, u32, u64, f64 = ctypes.c_uint16, ctypes.c_uint32, ctypes.c_uint64, ctypes.c_double
N_ELECTRODES, N_JOINTS = 19, 7
RATE_HZ = 100
MAX_LINEAR_SPEED, MAX_ANGULAR_SPEED = 0.05, 1.0
MAX_LINEAR_ACCEL, MAX_ANGULAR_ACCEL = 2.0, 50.0
WATCHDOG_PERIODS = 2


class TactileSample(ctypes.Structure):
    """`tactile::TactileSample`, 56 bytes."""
    _fields_ = [("seq", u64), ("timestamp_ns", u64), ("counts", u16 * N_ELECTRODES),
                ("_reserved", u16)]

    @staticmethod
    def type_name():
        return "tactile::TactileSample"


class RobotState(ctypes.Structure):
    """`tactile::RobotState`, 272 bytes."""
    _fields_ = [("seq", u64), ("timestamp_ns", u64), ("joint_positions", f64 * N_JOINTS),
                ("ee_position", f64 * 3), ("ee_rotation", f64 * 9),
                ("joint_velocities", f64 * N_JOINTS), ("ee_twist", f64 * 6)]

    @staticmethod
    def type_name():
        return "tactile::RobotState"


class TwistCommand(ctypes.Structure):
    """`tactile::TwistCommand`, 88 bytes."""
    _fields_ = [("seq", u64), ("timestamp_ns", u64), ("sample_seq", u64),
                ("sample_timestamp_ns", u64), ("twist", f64 * 6), ("state", u32),
                ("_reserved", u32)]

    @staticmethod
    def type_name():
        return "tactile::TwistCommand"


for cls, size in ((TactileSample, 56), (RobotState, 272), (TwistCommand, 88)):
    assert ctypes.sizeof(cls) == size, f"{cls.__name__} is {ctypes.sizeof(cls)} bytes, not {size}"


def now_ns():
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class Hardware:
    """The stand-in for the real sensor and arm."""

    def __init__(self):
        self.noise = 1
        self.position = [0.5, 0.0, 0.3]
        self.rotation = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]  # finger along x, pad down
        self.twist = [0.0] * 6

    def read_counts(self):
        out = []
        for _ in range(N_ELECTRODES):
            self.noise = (self.noise * 6364136223846793005 + 1) % (1 << 64)
            out.append(3000 + (self.noise >> 33) % 5 - 2)
        return out

    def step(self, dt):
        for i in range(3):
            self.position[i] += self.twist[i] * dt
        w = [v * dt for v in self.twist[3:]]
        r = self.rotation
        cols = [[r[c], r[3 + c], r[6 + c]] for c in range(3)]
        new = [[c[0] + w[1] * c[2] - w[2] * c[1], c[1] + w[2] * c[0] - w[0] * c[2],
                c[2] + w[0] * c[1] - w[1] * c[0]] for c in cols]
        rows = [[new[c][row] for c in range(3)] for row in range(3)]
        # Gram-Schmidt on the rows keeps it a rotation.
        x = unit(rows[0])
        k = sum(a * b for a, b in zip(x, rows[1]))
        y = unit([a - k * b for a, b in zip(rows[1], x)])
        z = [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]]
        self.rotation = x + y + z


def unit(v):
    n = math.sqrt(sum(a * a for a in v))
    return [a / n for a in v]


def norm3(v):
    return math.sqrt(sum(a * a for a in v))


def accept(hw, cmd, dt):
    """Take `cmd` if the arm may execute it; ramp towards it (a stop at once)."""
    t = list(cmd.twist)
    if cmd._reserved != 0 or not all(math.isfinite(v) for v in t) \
            or norm3(t[:3]) > MAX_LINEAR_SPEED or norm3(t[3:]) > MAX_ANGULAR_SPEED:
        return False
    if all(v == 0.0 for v in t):
        hw.twist = [0.0] * 6
        return True
    for lo, limit in ((0, MAX_LINEAR_ACCEL * dt), (3, MAX_ANGULAR_ACCEL * dt)):
        d = [t[i] - hw.twist[i] for i in range(lo, lo + 3)]
        n = norm3(d)
        s = limit / n if n > limit else 1.0
        for j in range(3):
            hw.twist[lo + j] += d[j] * s
    return True


def open_services(node, prefix, stop):
    """The driver's four ends, once tactiled has created the services."""
    def name(tail):
        return iox2.ServiceName.new(f"{prefix}/{tail}")
    while not stop[0]:
        try:
            samples = node.service_builder(name("tactile/sample")).publish_subscribe(
                TactileSample).open()
            wake = node.service_builder(name("tactile/sample")).event().open()
            states = node.service_builder(name("robot/state")).publish_subscribe(
                RobotState).open()
            twists = node.service_builder(name("robot/twist")).publish_subscribe(
                TwistCommand).open()
            return (samples.publisher_builder().create(), wake.notifier_builder().create(),
                    states.publisher_builder().create(), twists.subscriber_builder().create())
        except (iox2.PublishSubscribeOpenError, iox2.EventOpenError) as exc:
            if "DoesNotExist" not in repr(exc):
                sys.exit(f"minimal_driver.py: cannot open {prefix}'s services: {exc!r}")
            time.sleep(0.1)  # tactiled has not created them yet
    sys.exit(0)


def remove_unfinished_segments(grace_s=3.0):
    """Remove the empty, unreadable /dev/shm/iox2_* files of this user that a process killed
    while iceoryx2 created them left (untouched for grace_s): iceoryx2 0.10 would wait for them
    forever when it creates the node (ipc/README.md, "A segment left half made")."""
    deadline = time.monotonic() + grace_s
    while True:
        out_of_time, young = time.monotonic() >= deadline, False
        for name in os.listdir("/dev/shm"):
            path = os.path.join("/dev/shm", name)
            try:
                st = os.lstat(path)
                if (name.startswith("iox2_") and stat.S_ISREG(st.st_mode) and st.st_size == 0
                        and st.st_uid == os.geteuid() and not st.st_mode & 0o444):
                    if time.time() - max(st.st_mtime, st.st_ctime) < grace_s:
                        young = True
                    else:
                        os.unlink(path)
            except OSError:
                continue
        if not young or out_of_time:
            return
        time.sleep(0.01)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--prefix", default="tactile")
    ap.add_argument("--seconds", type=float)
    args = ap.parse_args()
    stop = [False]
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.__setitem__(0, True))
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    remove_unfinished_segments()
    node = (iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc))
    samples, wake, states, twists = open_services(node, args.prefix, stop)

    hw = Hardware()
    period_ns = 1_000_000_000 // RATE_HZ
    dt = period_ns * 1e-9
    start = now_ns()
    end = start + int(args.seconds * 1e9) if args.seconds else None
    tally = {"samples": 0, "commands": 0, "refused": 0, "watchdog stops": 0}
    last_fresh, held, k, slot = start, True, 0, 0
    last_stamp = None
    while not stop[0] and (end is None or now_ns() < end):
        wait = (start + slot * period_ns - now_ns()) * 1e-9
        if wait > 0:
            time.sleep(wait)
        elif -wait * 1e9 > period_ns / 2:
            # Woken more than half a period late (a loaded machine): skip the slots missed, so
            # that two samples are never closer than half a period (the daemon refuses those).
            slot = (now_ns() - start) // period_ns + 1
            continue
        slot += 1
        hw.step(dt)
        # Never two samples closer than half a period (the daemon refuses those as a burst): a
        # sample stamped late (the process preempted after waking) delays the next one.
        if last_stamp is not None:
            gap = (last_stamp + period_ns // 2 + 1 - now_ns()) * 1e-9
            if gap > 0:
                time.sleep(gap)
        t = now_ns()
        states.send_copy(RobotState(
            seq=k, timestamp_ns=t, joint_positions=(f64 * N_JOINTS)(),
            ee_position=(f64 * 3)(*hw.position), ee_rotation=(f64 * 9)(*hw.rotation),
            joint_velocities=(f64 * N_JOINTS)(), ee_twist=(f64 * 6)(*hw.twist)))
        last_stamp = now_ns()
        samples.send_copy(TactileSample(
            seq=k, timestamp_ns=last_stamp, counts=(u16 * N_ELECTRODES)(*hw.read_counts()),
            _reserved=0))
        wake.notify()
        tally["samples"] += 1
        newest = None
        while True:
            sample = twists.receive()
            if sample is None:
                break
            newest = TwistCommand.from_buffer_copy(sample.payload().contents)
        if newest is not None:
            tally["commands"] += 1
            if accept(hw, newest, dt):
                last_fresh, held = now_ns(), False
            else:
                tally["refused"] += 1
        if not held and now_ns() - last_fresh > WATCHDOG_PERIODS * period_ns:
            hw.twist = [0.0] * 6
            held = True
            tally["watchdog stops"] += 1
            print(f"minimal_driver.py: no fresh command for {WATCHDOG_PERIODS} periods: "
                  "arm stopped", file=sys.stderr, flush=True)
        if k % 128 == 0:
            samples.update_connections()
            states.update_connections()
        k += 1
    print("minimal_driver.py: " + ", ".join(f"{v} {n}" for n, v in tally.items()), flush=True)


if __name__ == "__main__":
    main()
