//! The loop's side of the flight recorder: fixed-size `Copy` records pushed into two
//! pre-allocated wait-free rings; nothing here allocates, locks or waits.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use rtrb::Producer;
use tactile_core::servo::ServoParams;
use tactile_ipc::clock::monotonic_ns;
use tactile_ipc::{RobotState, TactileSample};

use crate::machine::{Answer, MachineSnapshot};
use crate::shared::{Cmd, CycleReport};

/// Capacity of the keyframe ring: keyframes are about 6 kB each, one a second by default; 32
/// cover a writer that stalls for 3 s at 1 kHz with the default spacing.
pub(super) const KEYFRAMES: usize = 32;

/// A command as recorded (a model by its hash only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CmdRecord {
    /// `SetTarget`.
    SetTarget([f64; 3]),
    /// `ClearTarget`.
    ClearTarget,
    /// `Enable(on)`.
    Enable(bool),
    /// `Calibrate(n)`.
    Calibrate(u32),
    /// `SwapModel` with this hash.
    SwapModel([u8; 32]),
    /// `Params`.
    Params(ServoParams),
}

impl CmdRecord {
    /// The record of `cmd`.
    pub fn of(cmd: &Cmd) -> Self {
        match cmd {
            Cmd::SetTarget(z) => Self::SetTarget([z.x, z.y, z.z]),
            Cmd::ClearTarget => Self::ClearTarget,
            Cmd::Enable(on) => Self::Enable(*on),
            Cmd::Calibrate(n) => Self::Calibrate(*n),
            Cmd::SwapModel(_, hash) => Self::SwapModel(*hash),
            Cmd::Params(p) => Self::Params(*p),
        }
    }
}

/// One record from the loop: fixed size, `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
#[expect(
    clippy::large_enum_variant,
    reason = "the ring's slots are fixed-size; boxing the cycle would allocate on the loop"
)]
pub enum Item {
    /// A cycle (a sample served, or a miss when `sample` is `None`).
    Cycle {
        /// Record number.
        n: u64,
        /// When the sample was taken by the loop, or the miss declared.
        time_ns: u64,
        /// The sample.
        sample: Option<TactileSample>,
        /// The robot state used.
        robot: Option<RobotState>,
        /// The twist command's sequence number.
        twist_seq: u64,
        /// The answer.
        answer: Answer,
        /// The report after the cycle.
        report: CycleReport,
    },
    /// A keyframe was taken: its state is in the keyframe ring under this number. (The marker
    /// keeps keyframes in order with the rest; the state travels in a ring of its own so that
    /// the slots of this one stay small.)
    Keyframe {
        /// Record number.
        n: u64,
    },
    /// A command the loop applied.
    Event {
        /// Record number.
        n: u64,
        /// When.
        time_ns: u64,
        /// What.
        cmd: CmdRecord,
    },
}

/// A keyframe from the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyItem {
    pub(super) n: u64,
    pub(super) time_ns: u64,
    pub(super) snap: MachineSnapshot,
}

/// The loop's end of the recorder. Every method is wait-free and allocation-free.
pub struct FlightTx {
    pub(super) items: Producer<Item>,
    pub(super) keyframes: Producer<KeyItem>,
    pub(super) n: u64,
    pub(super) keyframe_every: u64,
    pub(super) since_keyframe: u64,
    /// Set by the writer when it wants a keyframe now (a new file).
    pub(super) want_keyframe: Arc<AtomicBool>,
    /// Records dropped so far (read by the control thread).
    pub(super) dropped: Arc<AtomicU64>,
}

impl FlightTx {
    pub(super) fn number(&mut self) -> u64 {
        let n = self.n;
        self.n += 1;
        n
    }

    pub(super) fn push(&mut self, item: Item) {
        if self.items.push(item).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Before a turn: a keyframe of `machine` when one is due (the first turn, every
    /// `keyframe_every` cycles, or when the writer asks). A keyframe that does not fit (either
    /// ring full) is counted as dropped and stays due: the next turn tries again, so the replay
    /// resumes as soon as the writer has caught up.
    pub fn turn(&mut self, snapshot: impl FnOnce() -> MachineSnapshot) {
        // A plain load first: the writer's request is rare, and a swap is a locked instruction.
        let asked = self.want_keyframe.load(Ordering::Relaxed);
        if asked {
            self.want_keyframe.store(false, Ordering::Relaxed);
            self.since_keyframe = self.keyframe_every;
        }
        if self.since_keyframe < self.keyframe_every {
            return;
        }
        // The state and its marker go together or not at all (a state without its marker is a
        // keyframe lost); the loop is the rings' only producer, so free slots stay free.
        if self.keyframes.slots() == 0 || self.items.slots() == 0 {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.since_keyframe = 0;
        let n = self.number();
        let key = KeyItem {
            n,
            time_ns: monotonic_ns(),
            snap: snapshot(),
        };
        // The state first, then its marker: the writer sees the state when it sees the marker.
        if self.keyframes.push(key).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        } else {
            self.push(Item::Keyframe { n });
        }
    }

    /// A command, before the loop applies it.
    pub fn command(&mut self, cmd: &Cmd) {
        let n = self.number();
        self.push(Item::Event {
            n,
            time_ns: monotonic_ns(),
            cmd: CmdRecord::of(cmd),
        });
    }

    /// A cycle, after it was answered.
    pub fn cycle(
        &mut self,
        time_ns: u64,
        sample: Option<&TactileSample>,
        robot: Option<&RobotState>,
        twist_seq: u64,
        answer: &Answer,
        report: &CycleReport,
    ) {
        self.since_keyframe += 1;
        let n = self.number();
        self.push(Item::Cycle {
            n,
            time_ns,
            sample: sample.copied(),
            robot: robot.copied(),
            twist_seq,
            answer: *answer,
            report: *report,
        });
    }
}
