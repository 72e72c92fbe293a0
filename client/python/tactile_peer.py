#!/usr/bin/env python3
"""A Python peer of the tactile servo daemon `tactiled`, over iceoryx2 shared memory.

It uses nothing of the project but its wire contract, `ipc/README.md`: the payloads are
declared here as `ctypes` structures with the same type names, sizes and field offsets as the
Rust definitions (`ipc/src/lib.rs`), and the services are opened under the same names
(`<prefix>/servo/status`, `<prefix>/servo/control`). It needs python3 and PyPI's iceoryx2 at
the version the Rust side uses:

    python3 -m pip install iceoryx2==0.10.0

Commands (every one takes `--prefix P`, default `tactile`, and `--timeout SECONDS`, default 5):

    tactile_peer.py watch --count 10      # N statuses, one JSON object per line
    tactile_peer.py capture               # target = what the finger feels now (kind 1)
    tactile_peer.py latent -0.1 0.2 0.3   # target = a latent point (kind 3)

Exit codes: 0 done; 1 the daemon refused or failed the request; 2 no answer or no status
within the timeout; 3 the daemon is not running (no such service under the prefix); 4 the
service exists but does not match this program (another version of the wire contract), or
another iceoryx2 failure; 64 bad arguments; 130 interrupted (Ctrl-C, SIGTERM).

Like `tactilectl`, this program only *opens* services, it never creates them: a missing service
means the daemon is not running, and is reported at once.
"""

import argparse
import ctypes
import json
import math
import os
import re
import stat
import sys
import time

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_TIMEOUT = 2
EXIT_NOT_RUNNING = 3
EXIT_IPC = 4
EXIT_USAGE = 64
EXIT_INTERRUPTED = 130

PROG = "tactile_peer.py"


def fail(code, message):
    """Print `message` on stderr, prefixed with the program's name, and exit with `code`."""
    print(f"{PROG}: {message}", file=sys.stderr)
    sys.exit(code)


try:
    import iceoryx2 as iox2
except ImportError as exc:  # pragma: no cover - depends on the machine
    fail(
        EXIT_IPC,
        f"cannot import the Python package iceoryx2 ({exc}); install it with "
        "`python3 -m pip install iceoryx2==0.10.0` (the version the Rust side uses)",
    )

# ---------------------------------------------------------------------------------------------
# The wire contract (ipc/README.md). Little-endian, #[repr(C)], natural alignment, no implicit
# padding (every gap is an explicit `_reserved` field, written as zero). ctypes lays a
# Structure out like a C compiler does, so with the same field order and types it gives the
# same offsets as Rust's #[repr(C)]; the checks below make sure of it before anything is opened.
# ---------------------------------------------------------------------------------------------

u8, u32, u64, f64 = ctypes.c_uint8, ctypes.c_uint32, ctypes.c_uint64, ctypes.c_double

N_ELECTRODES = 19
PATH_CAPACITY = 256
MESSAGE_CAPACITY = 192


class ServoStatus(ctypes.Structure):
    """`tactile::ServoStatus`: published by the daemon once per cycle (100 Hz)."""

    _fields_ = [
        ("seq", u64),
        ("timestamp_ns", u64),
        ("sample_seq", u64),
        ("state", u32),  # ServoStateCode
        ("reason", u32),  # ServoReason
        ("latent", f64 * 3),
        ("target", f64 * 3),  # meaningful when has_target == 1
        ("latent_error", f64),  # NaN without a target
        ("pressure", f64),
        ("twist", f64 * 6),
        ("has_target", u8),
        ("enabled", u8),
        ("electrode_fault", u8),
        ("_reserved", u8),
        ("failed_electrodes", u32),
        ("cycles", u64),
        ("deadline_misses", u64),
        ("rejected_samples", u64),
        ("state_changes", u64),
        ("compute_ns", u64),
        ("latency_ns", u64),
        ("model_hash", u8 * 32),
    ]

    @staticmethod
    def type_name():
        # iceoryx2 compares this name (with size and alignment) to the Rust side's
        # #[type_name("tactile::ServoStatus")]; without it the Python class name is used and
        # opening the service fails with IncompatibleTypes.
        return "tactile::ServoStatus"


class ControlRequest(ctypes.Structure):
    """`tactile::ControlRequest`: a request to the daemon's control service."""

    _fields_ = [
        ("request_id", u64),  # chosen by the client, echoed in the response
        ("kind", u32),  # ControlKind
        ("_reserved", u32),
        ("latent", f64 * 3),  # for kind 3 (set target by latent point)
        ("reading", f64 * N_ELECTRODES),  # for kind 2 (set target by reading)
        ("path", u8 * PATH_CAPACITY),  # for kind 8 (load model), UTF-8, NUL-padded
        ("place", f64 * 3),  # for kind 12 (set target by place): u m, v rad, pressure or NaN
    ]

    @staticmethod
    def type_name():
        return "tactile::ControlRequest"


class ControlResponse(ctypes.Structure):
    """`tactile::ControlResponse`: the daemon's answer to one ControlRequest."""

    _fields_ = [
        ("request_id", u64),
        ("kind", u32),
        ("status", u32),  # ControlStatus
        ("message", u8 * MESSAGE_CAPACITY),  # UTF-8, NUL-padded
        ("model_hash", u8 * 32),
        ("model_dynamics", u32),
        ("model_method", u32),
        ("model_step_samples", u32),
        ("_reserved", u32),
        ("model_beta", f64),
        ("model_contact_threshold", f64),
        ("model_latent_min", f64 * 3),
        ("model_latent_max", f64 * 3),
        ("target", f64 * 3),  # NaN when none
        ("cycles", u64),
        ("deadline_misses", u64),
        ("rejected_samples", u64),
        ("compute_ns", u64 * 4),
        ("latency_ns", u64 * 4),
    ]

    @staticmethod
    def type_name():
        return "tactile::ControlResponse"


def _pin_layout(cls, size, offsets):
    """Check `cls` against the table of ipc/README.md: size, alignment 8, every offset, and
    that the fields cover every byte (no implicit padding)."""
    assert ctypes.sizeof(cls) == size, f"sizeof({cls.__name__}) = {ctypes.sizeof(cls)}, not {size}"
    assert ctypes.alignment(cls) == 8, f"alignment of {cls.__name__} is not 8"
    assert [name for name, _ in cls._fields_] == list(offsets), f"{cls.__name__}: field order"
    for name, offset in offsets.items():
        got = getattr(cls, name).offset
        assert got == offset, f"offset of {cls.__name__}.{name} = {got}, not {offset}"
    covered = sum(ctypes.sizeof(t) for _, t in cls._fields_)
    assert covered == size, f"{cls.__name__} has {size - covered} bytes of implicit padding"


_pin_layout(ServoStatus, 232, {
    "seq": 0, "timestamp_ns": 8, "sample_seq": 16, "state": 24, "reason": 28, "latent": 32,
    "target": 56, "latent_error": 80, "pressure": 88, "twist": 96, "has_target": 144,
    "enabled": 145, "electrode_fault": 146, "_reserved": 147, "failed_electrodes": 148,
    "cycles": 152, "deadline_misses": 160,
    "rejected_samples": 168, "state_changes": 176, "compute_ns": 184, "latency_ns": 192,
    "model_hash": 200,
})
_pin_layout(ControlRequest, 472, {
    "request_id": 0, "kind": 8, "_reserved": 12, "latent": 16, "reading": 40, "path": 192,
    "place": 448,
})
_pin_layout(ControlResponse, 432, {
    "request_id": 0, "kind": 8, "status": 12, "message": 16, "model_hash": 208,
    "model_dynamics": 240, "model_method": 244, "model_step_samples": 248, "_reserved": 252,
    "model_beta": 256, "model_contact_threshold": 264, "model_latent_min": 272,
    "model_latent_max": 296, "target": 320, "cycles": 344, "deadline_misses": 352,
    "rejected_samples": 360, "compute_ns": 368, "latency_ns": 400,
})

# Enumerations are u32 on the wire (ipc/README.md, "Conventions").
STATE_NAMES = {0: "idle", 1: "servoing", 2: "no_contact", 3: "target_reached", 4: "fault"}
REASONS = {
    0: "none", 1: "no model loaded", 2: "calibrating offsets", 3: "tactile sample deadline missed",
    4: "robot state missing or stale", 5: "R_e is not a rotation", 6: "non-finite input",
    7: "inverse dynamics has no solution", 8: "inverse dynamics does not fit the model",
    9: "disabled", 10: "no target", 11: "sample refused",
    12: "control thread not answering: servoing disabled by the loop",
    13: "electrode failed: servoing without it", 14: "offsets re-tared off contact",
}
KIND_SET_TARGET_CAPTURE = 1
KIND_SET_TARGET_LATENT = 3
KIND_NAMES = {
    1: "set_target_capture", 2: "set_target_reading", 3: "set_target_latent", 4: "clear_target",
    5: "enable", 6: "disable", 7: "calibrate", 8: "load_model", 9: "model_info", 10: "stats",
    11: "record_dump", 12: "set_target_place", 13: "model_rollback",
}
STATUS_OK, STATUS_REFUSED, STATUS_ERROR = 0, 1, 2
STATUS_NAMES = {0: "ok", 1: "refused", 2: "error"}

# The shape of the status service (ipc/README.md, "Shapes"; `tactile_ipc::services::SERVO_STATUS`:
# buffer up to 256, one publisher, 16 subscribers). Declaring them when opening makes iceoryx2
# check that the existing service provides at least this much (and the same overflow
# behaviour); a mismatch is an error naming the setting, never a silent difference.
STATUS_HISTORY = 0
STATUS_BUFFER = 16
STATUS_MAX_PUBLISHERS = 1
STATUS_MAX_SUBSCRIBERS = 16


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------

def hex_hash(arr):
    """A 32-byte hash as lower-case hex; None when all zero (no model loaded)."""
    b = bytes(arr)
    return None if not any(b) else b.hex()


def finite_or_none(values):
    """A list of floats, with None (JSON null) for NaN or infinities."""
    return [v if math.isfinite(v) else None for v in values]


def text(arr):
    """A fixed NUL-padded UTF-8 byte array as a str (up to the first NUL)."""
    return bytes(arr).split(b"\0", 1)[0].decode("utf-8", errors="replace")


_PREFIX_RE = re.compile(r"[A-Za-z0-9_.\-/]{1,64}")


def check_prefix(prefix):
    """The rules of `tactile_ipc::ServiceNames::new`, so a bad prefix is a usage error."""
    if not _PREFIX_RE.fullmatch(prefix) or prefix.startswith("/") or prefix.endswith("/") \
            or "//" in prefix:
        fail(EXIT_USAGE, f"--prefix {prefix!r} is invalid: use 1 to 64 characters from "
             "A-Z a-z 0-9 _ - . /, not starting or ending with '/'")
    return prefix


def service_name(name):
    try:
        return iox2.ServiceName.new(name)
    except iox2.SemanticStringError as exc:
        fail(EXIT_USAGE, f"service name {name!r} is invalid ({exc.args[0]}); check --prefix")


def error_code(exc):
    """iceoryx2's Python exceptions carry the Rust enum variant as their only argument."""
    return str(exc.args[0]) if exc.args else type(exc).__name__


def not_running(prefix, service):
    fail(EXIT_NOT_RUNNING,
         f"tactiled is not running: there is no service {service}; start tactiled with "
         f"[ipc] prefix = \"{prefix}\", or pass the daemon's prefix with --prefix "
         f"(now \"{prefix}\")")


def declared(*types):
    return ", ".join(f"{t.type_name()} ({ctypes.sizeof(t)} bytes, alignment "
                     f"{ctypes.alignment(t)})" for t in types)


def incompatible(service, why, what):
    fail(EXIT_IPC,
         f"cannot open {service} ({why}); the service exists but with other payload types or "
         f"settings than this program declares ({what}): another version of the wire contract "
         "may use this prefix (compare ipc/README.md with the daemon's version)")


def remove_unfinished_segments(grace_s=3.0):
    """Remove what a process killed while iceoryx2 created a segment left: an empty
    `/dev/shm/iox2_*` file of this user that nobody may read, untouched for `grace_s`.
    iceoryx2 0.10 waits for such a file forever when it creates a node or opens the service
    (ipc/README.md, "A segment left half made"); a younger one is waited for, at most `grace_s`.
    """
    deadline = time.monotonic() + grace_s
    while True:
        out_of_time = time.monotonic() >= deadline
        young = False
        try:
            names = os.listdir("/dev/shm")
        except OSError:
            return
        for name in names:
            path = os.path.join("/dev/shm", name)
            try:
                st = os.lstat(path)
            except OSError:
                continue
            if (not name.startswith("iox2_") or not stat.S_ISREG(st.st_mode) or st.st_size
                    or st.st_uid != os.geteuid() or st.st_mode & 0o444):
                continue
            if time.time() - max(st.st_mtime, st.st_ctime) < grace_s:
                young = True
                continue
            try:
                os.unlink(path)
            except OSError:
                pass
        if not young or out_of_time:
            return
        time.sleep(0.01)


class Interrupted(Exception):
    """Ctrl-C or SIGTERM arrived (iceoryx2's node reports it from `wait`)."""


def make_node():
    # HandleTerminationRequests: iceoryx2 catches SIGINT and SIGTERM, and Node.wait() reports
    # them, so the loops below end cleanly and the ports are released (a process killed in the
    # middle leaves stale files that the next daemon start cleans up anyway).
    remove_unfinished_segments()
    try:
        return (iox2.NodeBuilder.new()
                .name(iox2.NodeName.new("tactile_peer.py"))
                .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
                .create(iox2.ServiceType.Ipc))
    except iox2.NodeCreationFailure as exc:
        fail(EXIT_IPC, f"cannot create an iceoryx2 node ({error_code(exc)}); is /dev/shm "
             "writable?")


def nap(node, seconds):
    """Sleep, or raise Interrupted on Ctrl-C / SIGTERM."""
    try:
        node.wait(iox2.Duration.from_secs_f64(seconds))
    except iox2.NodeWaitFailure as exc:
        raise Interrupted(error_code(exc)) from None


# ---------------------------------------------------------------------------------------------
# watch: the status stream
# ---------------------------------------------------------------------------------------------

def open_status(node, prefix):
    name = f"{prefix}/servo/status"
    try:
        service = (node.service_builder(service_name(name))
                   .publish_subscribe(ServoStatus)
                   .history_size(STATUS_HISTORY)
                   .subscriber_max_buffer_size(STATUS_BUFFER)
                   .enable_safe_overflow(True)
                   .max_publishers(STATUS_MAX_PUBLISHERS)
                   .max_subscribers(STATUS_MAX_SUBSCRIBERS)
                   .open())  # open, never create: a missing service means no daemon
    except iox2.PublishSubscribeOpenError as exc:
        if error_code(exc) == "DoesNotExist":
            not_running(prefix, name)
        incompatible(name, error_code(exc),
                     f"{declared(ServoStatus)}; history {STATUS_HISTORY}, buffer {STATUS_BUFFER}, "
                     f"safe overflow, {STATUS_MAX_PUBLISHERS} publisher, "
                     f"{STATUS_MAX_SUBSCRIBERS} subscribers")
    try:
        return name, service, service.subscriber_builder().create()
    except iox2.SubscriberCreateError as exc:
        fail(EXIT_IPC, f"cannot subscribe to {name} ({error_code(exc)}); too many subscribers?")


def status_json(s):
    return {
        "seq": s.seq,
        "timestamp_ns": s.timestamp_ns,
        "sample_seq": s.sample_seq,
        "state": STATE_NAMES.get(s.state, f"unknown_{s.state}"),
        "state_code": s.state,
        "reason": s.reason,
        "reason_text": REASONS.get(s.reason, "unknown"),
        "latent": finite_or_none(s.latent),
        # The wire's target is meaningful only when has_target is 1 (the daemon writes NaN).
        "target": finite_or_none(s.target) if s.has_target else None,
        "latent_error": finite_or_none([s.latent_error])[0],
        "pressure": s.pressure,
        "twist": list(s.twist),
        "has_target": s.has_target,  # 0 or 1, as on the wire
        "enabled": s.enabled,
        "cycles": s.cycles,
        "deadline_misses": s.deadline_misses,
        "rejected_samples": s.rejected_samples,
        "model_hash": hex_hash(s.model_hash),
        # Bit i set: electrode i + 1 failed (ipc/README.md, ServoStatus).
        "failed_electrodes": [i + 1 for i in range(N_ELECTRODES) if s.failed_electrodes >> i & 1],
        "electrode_fault": s.electrode_fault,
    }


def cmd_watch(args):
    node = make_node()
    name, service, sub = open_status(node, args.prefix)
    printed = 0
    last = time.monotonic()
    while printed < args.count:
        sample = sub.receive()
        if sample is None:
            if time.monotonic() - last > args.timeout:
                if service.dynamic_config.number_of_publishers == 0:
                    # Another subscriber (tactilectl, a test) can keep the service alive.
                    why = ("the service exists but has no publisher: tactiled is not running "
                           "under this prefix")
                else:
                    why = ("tactiled publishes one status per tactile sample: is the driver or "
                           "tactile-sim running with the same prefix?")
                fail(EXIT_TIMEOUT, f"no status on {name} within {args.timeout:g} s; {why}")
            nap(node, 0.002)
            continue
        # Copy the payload out of shared memory, then give the sample back at once: a
        # subscriber may hold only a few samples (iceoryx2's subscriber_max_borrowed_samples).
        status = ServoStatus.from_buffer_copy(sample.payload().contents)
        sample.delete()
        print(json.dumps(status_json(status)), flush=True)
        printed += 1
        last = time.monotonic()
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# capture / latent: one request to the control service
# ---------------------------------------------------------------------------------------------

def open_control(node, prefix):
    name = f"{prefix}/servo/control"
    try:
        # The daemon creates this service with one server and 16 clients (ipc/README.md,
        # "Shapes"); only the request and response types are declared here, which must match.
        service = (node.service_builder(service_name(name))
                   .request_response(ControlRequest, ControlResponse)
                   .open())
    except iox2.RequestResponseOpenError as exc:
        if error_code(exc) == "DoesNotExist":
            not_running(prefix, name)
        incompatible(name, error_code(exc),
                     f"request {declared(ControlRequest)}, response {declared(ControlResponse)}")
    try:
        return name, service.client_builder().create()
    except iox2.ClientCreateError as exc:
        fail(EXIT_IPC, f"cannot create a client of {name} ({error_code(exc)}); too many clients?")


def exchange(node, name, client, request, timeout):
    """Send `request`, wait up to `timeout` s for its response; None on timeout (with why)."""
    deadline = time.monotonic() + timeout
    pending = client.send_copy(request)
    # A request sent while no server is attached reaches nobody (iceoryx2 still reports the
    # send as done), and cannot have been carried out: sending it again is safe. A request
    # that a server did receive is sent exactly once.
    while pending.number_of_server_connections == 0:
        if time.monotonic() >= deadline:
            return None, ("the service exists but no server is attached (tactiled may be "
                          "starting, or stopped without cleaning up)")
        pending.delete()
        nap(node, 0.02)
        pending = client.send_copy(request)
    while True:
        response = pending.receive()
        if response is not None:
            answer = ControlResponse.from_buffer_copy(response.payload().contents)
            response.delete()
            pending.delete()
            return answer, None
        if time.monotonic() >= deadline:
            why = "" if pending.is_connected else "tactiled dropped the request without answering"
            return None, why
        nap(node, 0.001)


DYNAMICS_NAMES = {1: "NL", 2: "LL"}
METHOD_NAMES = {1: "NJ", 2: "LL", 3: "NG"}


def response_json(r):
    """The fields of a ControlResponse, as tactilectl --json names them (a subset)."""
    model = None
    if r.model_dynamics or r.model_method or any(r.model_hash):  # all zero: no model loaded
        model = {
            "hash": hex_hash(r.model_hash),
            "dynamics": DYNAMICS_NAMES.get(r.model_dynamics, f"unknown_{r.model_dynamics}"),
            "method": METHOD_NAMES.get(r.model_method, f"unknown_{r.model_method}"),
            "contact_threshold": r.model_contact_threshold,
            "latent_min": list(r.model_latent_min),
            "latent_max": list(r.model_latent_max),
        }
    return {
        "request_id": r.request_id,
        "kind": KIND_NAMES.get(r.kind, f"unknown_{r.kind}"),
        "kind_code": r.kind,
        "status": STATUS_NAMES.get(r.status, f"unknown_{r.status}"),
        "status_code": r.status,
        "message": text(r.message),
        # The daemon's target after the request; NaN on the wire when there is none.
        "target": list(r.target) if all(math.isfinite(v) for v in r.target) else None,
        "model": model,
    }


def request(args, kind, latent=None):
    node = make_node()
    name, client = open_control(node, args.prefix)
    req = ControlRequest()  # ctypes zero-fills: every other field and _reserved are zero
    # Distinct ids per process and request (as tactilectl does), so the daemon's log tells
    # requests apart.
    req.request_id = (os.getpid() << 32) + 1
    req.kind = kind
    if latent is not None:
        req.latent[:] = latent
    answer, why = exchange(node, name, client, req, args.timeout)
    if answer is None:
        fail(EXIT_TIMEOUT, f"no answer from tactiled within {args.timeout:g} s on {name}; "
             + (why or "the daemon received the request but did not answer: is it overloaded? "
                "(try a longer --timeout; its log says more)"))
    if answer.request_id != req.request_id or answer.kind != kind:
        fail(EXIT_IPC, f"the answer on {name} is for request {answer.request_id} kind "
             f"{answer.kind}, not {req.request_id} kind {kind}: another version of the wire "
             "contract?")
    out = response_json(answer)
    print(json.dumps(out), flush=True)
    if answer.status != STATUS_OK:
        print(f"{PROG}: tactiled {out['status']} {out['kind']}: {out['message']}",
              file=sys.stderr)
        return EXIT_REFUSED
    return EXIT_OK


def cmd_capture(args):
    return request(args, KIND_SET_TARGET_CAPTURE)


def cmd_latent(args):
    point = [args.x, args.y, args.z]
    if not all(math.isfinite(v) for v in point):
        fail(EXIT_USAGE, f"latent point {point} is not finite")
    return request(args, KIND_SET_TARGET_LATENT, point)


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------

class Parser(argparse.ArgumentParser):
    """argparse, but usage errors exit with 64 (2 means a timeout here), and negative numbers in
    exponent notation (`-1e-3`) are values, not options (argparse knows only `-1` and `-0.5`)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")

    def error(self, message):
        self.print_usage(sys.stderr)
        fail(EXIT_USAGE, message)


def positive_seconds(value):
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number of seconds") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be a positive number of seconds")
    return v


def add_common(parser, defaults):
    """--prefix and --timeout; accepted before and after the command. The subcommands' copies
    default to SUPPRESS, so they do not overwrite a value given before the command."""
    parser.add_argument("--prefix", type=check_prefix,
                        default="tactile" if defaults else argparse.SUPPRESS,
                        help="service name prefix: the daemon's [ipc] prefix (default tactile)")
    parser.add_argument("--timeout", type=positive_seconds, metavar="SECONDS",
                        default=5.0 if defaults else argparse.SUPPRESS,
                        help="how long to wait for an answer or a status (default 5)")


def parse_args(argv):
    p = Parser(prog=PROG,
               description="Watch tactiled's status and set its target, from Python, over "
                           "iceoryx2 (the wire contract of ipc/README.md).",
               epilog="exit codes: 0 done, 1 refused or failed, 2 timeout, 3 tactiled not "
                      "running, 4 incompatible service or iceoryx2 failure, 64 bad arguments")
    add_common(p, defaults=True)
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    w = sub.add_parser("watch", help="print N statuses, one JSON line each")
    w.add_argument("--count", type=int, default=10, metavar="N",
                   help="how many statuses to print (default 10)")
    w.set_defaults(run=cmd_watch)
    c = sub.add_parser("capture", help="target = what the finger feels now (ControlKind 1)")
    c.set_defaults(run=cmd_capture)
    lat = sub.add_parser("latent", help="target = the latent point X Y Z (ControlKind 3)")
    for axis in ("x", "y", "z"):
        lat.add_argument(axis, type=float, metavar=axis.upper())
    lat.set_defaults(run=cmd_latent)
    for s in (w, c, lat):
        add_common(s, defaults=False)
    args = p.parse_args(argv)
    if args.command == "watch" and args.count < 1:
        p.error("--count must be at least 1")
    return args


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    # iceoryx2's own log: errors only, unless IOX2_LOG_LEVEL says otherwise (as tactilectl).
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    try:
        return args.run(args)
    except (Interrupted, KeyboardInterrupt):
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # `... | head`: the reader went away, which is not an error of ours. Point stdout at
        # /dev/null so Python's flush at exit does not complain again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except (iox2.ReceiveError, iox2.RequestSendError, iox2.LoanError) as exc:
        fail(EXIT_IPC, f"iceoryx2 failed while talking to tactiled ({type(exc).__name__}: "
             f"{error_code(exc)})")


if __name__ == "__main__":
    sys.exit(main())
