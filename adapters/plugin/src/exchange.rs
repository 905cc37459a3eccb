//! Lock-free hand-over between the plugin's I/O thread and the real-time loop.
//!
//! * [`TrajectoryExchange`]: a four-slot buffer (one slot for the writer, one in the middle, two
//!   for the reader: the active and the pending trajectory). Publishing and taking are a single
//!   atomic swap each, so both sides are wait-free; slots are preallocated at construction.
//! * [`StateMailbox`]: a seqlock for the latest measured robot state. The RT writer never waits;
//!   the I/O reader retries on a torn read.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use shm_types::limits::ARM_JOINTS;
use shm_types::SetpointTrajectory;

/// Bit marking the middle slot as holding data the reader has not taken yet.
const FRESH: u32 = 1 << 8;
const INDEX_MASK: u32 = 0xFF;

/// Slots: writer, middle, reader-active, reader-pending.
pub const SLOTS: usize = 4;

/// One trajectory slot: the trajectory and the decision it came from.
pub struct Slot {
    /// `header.seq` of the decision.
    pub decision_seq: u64,
    pub trajectory: SetpointTrajectory,
}

/// The four-slot buffer. Exactly one writer and one reader: the slot-index protocol below gives
/// each side exclusive ownership of the slots it holds.
pub struct TrajectoryExchange {
    slots: Box<[UnsafeCell<Slot>]>,
    /// Index of the middle slot, `| FRESH` when it holds an untaken trajectory.
    middle: AtomicU32,
}

// SAFETY: a slot is only accessed by the side that currently owns its index; ownership moves only
// through the atomic swap of `middle` (AcqRel), which orders the slot's contents with the hand-over.
unsafe impl Sync for TrajectoryExchange {}
unsafe impl Send for TrajectoryExchange {}

impl Default for TrajectoryExchange {
    fn default() -> Self {
        let slots = (0..SLOTS)
            .map(|_| {
                // SAFETY: all-zero is a valid `Slot` (plain integers and floats).
                UnsafeCell::new(unsafe { std::mem::zeroed::<Slot>() })
            })
            .collect::<Vec<_>>()
            .into_boxed_slice();
        Self {
            slots,
            middle: AtomicU32::new(1),
        }
    }
}

/// Writer side; owns one slot index. Initial ownership: writer 0, middle 1, reader 2 and 3.
pub struct ExchangeWriter {
    index: u32,
}

/// Reader side; owns two slot indices.
pub struct ExchangeReader {
    pub active: u32,
    pub pending: u32,
}

impl TrajectoryExchange {
    pub fn writer(&self) -> ExchangeWriter {
        ExchangeWriter { index: 0 }
    }

    pub fn reader(&self) -> ExchangeReader {
        ExchangeReader {
            active: 2,
            pending: 3,
        }
    }

    /// The writer's slot, to fill before [`Self::publish`].
    ///
    /// # Safety
    /// Only the (single) writer may call this, with its own `ExchangeWriter`.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn writer_slot(&self, w: &ExchangeWriter) -> &mut Slot {
        &mut *self.slots[w.index as usize].get()
    }

    /// Hands the writer's slot to the reader; a still-untaken older one comes back as the new
    /// writer slot (it is superseded: returns true then, for the writer to count it).
    pub fn publish(&self, w: &mut ExchangeWriter) -> bool {
        let old = self.middle.swap(w.index | FRESH, Ordering::AcqRel);
        w.index = old & INDEX_MASK;
        old & FRESH != 0
    }

    /// Takes a fresh trajectory into the reader's pending slot, if one was published. Wait-free.
    pub fn take(&self, r: &mut ExchangeReader) -> bool {
        if self.middle.load(Ordering::Acquire) & FRESH == 0 {
            return false;
        }
        let old = self.middle.swap(r.pending, Ordering::AcqRel);
        r.pending = old & INDEX_MASK;
        true
    }

    /// Undoes the [`Self::take`] just done: the taken trajectory's slot goes back to the middle
    /// (not fresh: the writer reuses it) and the reader's previous pending slot comes back, as
    /// long as the writer has not published since (then that slot is the writer's now and this
    /// returns false). For a loop that refuses what it took and keeps what it had. Wait-free:
    /// one compare-exchange, no retry.
    pub fn untake(&self, r: &mut ExchangeReader) -> bool {
        let previous = self.middle.load(Ordering::Acquire);
        if previous & FRESH != 0 {
            return false;
        }
        // Only a publish changes the middle from here, and it sets FRESH: no ABA.
        let swapped =
            self.middle
                .compare_exchange(previous, r.pending, Ordering::AcqRel, Ordering::Acquire);
        if swapped.is_err() {
            return false;
        }
        r.pending = previous & INDEX_MASK;
        true
    }

    /// A reader-owned slot.
    ///
    /// # Safety
    /// Only the (single) reader may call this, with an index it owns (`active` or `pending`).
    pub unsafe fn reader_slot(&self, index: u32) -> &Slot {
        &*self.slots[index as usize].get()
    }

    /// A reader-owned slot, to change (the loop moves its active trajectory onto a restarted time
    /// base).
    ///
    /// # Safety
    /// As [`Self::reader_slot`], and no reference from it may be alive.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn reader_slot_mut(&self, index: u32) -> &mut Slot {
        &mut *self.slots[index as usize].get()
    }
}

/// Latest measured state, as written by [`StateMailbox::write`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MeasuredState {
    pub q_rad: [f64; ARM_JOINTS],
    pub dq_rad_s: [f64; ARM_JOINTS],
    pub gripper: f64,
    /// The gripper the loop commanded at the time of the report.
    pub commanded_gripper: f64,
    /// The joints the loop commanded (or holds) at the time of the report [rad]; NaN with
    /// nothing to command.
    pub commanded_q: [f64; ARM_JOINTS],
    pub stamp_ns: u64,
    /// Plugin status at the time of the report.
    pub status: u32,
}

const STATE_WORDS: usize = 3 * ARM_JOINTS + 4;

/// Seqlock of one [`MeasuredState`] in atomics (no `unsafe`): odd sequence = write in progress.
pub struct StateMailbox {
    seq: AtomicU64,
    words: [AtomicU64; STATE_WORDS],
}

impl Default for StateMailbox {
    fn default() -> Self {
        Self {
            seq: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

impl StateMailbox {
    /// Single writer (the RT loop); never waits.
    pub fn write(&self, s: &MeasuredState) {
        let seq = self.seq.load(Ordering::Relaxed);
        self.seq.store(seq + 1, Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        for j in 0..ARM_JOINTS {
            self.words[j].store(s.q_rad[j].to_bits(), Ordering::Relaxed);
            self.words[ARM_JOINTS + j].store(s.dq_rad_s[j].to_bits(), Ordering::Relaxed);
        }
        self.words[2 * ARM_JOINTS].store(s.gripper.to_bits(), Ordering::Relaxed);
        self.words[2 * ARM_JOINTS + 1].store(s.stamp_ns, Ordering::Relaxed);
        self.words[2 * ARM_JOINTS + 2].store(s.status as u64, Ordering::Relaxed);
        self.words[2 * ARM_JOINTS + 3].store(s.commanded_gripper.to_bits(), Ordering::Relaxed);
        for j in 0..ARM_JOINTS {
            let word = &self.words[2 * ARM_JOINTS + 4 + j];
            word.store(s.commanded_q[j].to_bits(), Ordering::Relaxed);
        }
        self.seq.store(seq + 2, Ordering::Release);
    }

    /// The latest complete state and its write count (0 = never written); `None` while a write is
    /// in progress (retry later).
    pub fn read(&self) -> Option<(u64, MeasuredState)> {
        let before = self.seq.load(Ordering::Acquire);
        if before % 2 == 1 {
            return None;
        }
        let mut s = MeasuredState::default();
        for j in 0..ARM_JOINTS {
            s.q_rad[j] = f64::from_bits(self.words[j].load(Ordering::Relaxed));
            s.dq_rad_s[j] = f64::from_bits(self.words[ARM_JOINTS + j].load(Ordering::Relaxed));
        }
        s.gripper = f64::from_bits(self.words[2 * ARM_JOINTS].load(Ordering::Relaxed));
        s.stamp_ns = self.words[2 * ARM_JOINTS + 1].load(Ordering::Relaxed);
        s.status = self.words[2 * ARM_JOINTS + 2].load(Ordering::Relaxed) as u32;
        s.commanded_gripper =
            f64::from_bits(self.words[2 * ARM_JOINTS + 3].load(Ordering::Relaxed));
        for j in 0..ARM_JOINTS {
            let word = &self.words[2 * ARM_JOINTS + 4 + j];
            s.commanded_q[j] = f64::from_bits(word.load(Ordering::Relaxed));
        }
        std::sync::atomic::fence(Ordering::Acquire);
        (self.seq.load(Ordering::Relaxed) == before).then_some((before / 2, s))
    }
}
