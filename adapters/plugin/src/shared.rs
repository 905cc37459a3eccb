//! State shared by the plugin's real-time side and its I/O side: atomics and preallocated buffers
//! only, so both sides stay wait-free.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

use super::exchange::{StateMailbox, TrajectoryExchange};
use weaver_limits::safety::RefusalReason;

/// Indices of [`Shared::counters`].
pub(crate) mod counter {
    pub const RECEIVED: usize = 0;
    pub const REJECTED: usize = 1;
    pub const FORWARDED: usize = 2;
    pub const ACTIVATED: usize = 3;
    pub const REFUSED: usize = 4;
    pub const SUPERSEDED: usize = 5;
    pub const PUBLISHED: usize = 6;
    pub const NO_SETPOINTS: usize = 7;
    pub const CLOCK_GLITCHES: usize = 8;
    pub const CLOCK_RESYNCS: usize = 9;
    pub const CYCLES_SKIPPED: usize = 10;
    pub const LOOP_RATE_FAULTS: usize = 11;
    pub const STATES_REFUSED: usize = 12;
    pub const STATES_DQ_ZEROED: usize = 13;
    pub const COUNT: usize = 14;
}

/// Bits of the decision sequence kept next to the reason code in [`Shared::last_refusal`].
const SEQ_BITS: u32 = 56;
const SEQ_MASK: u64 = (1 << SEQ_BITS) - 1;

pub(crate) struct Shared {
    pub exchange: TrajectoryExchange,
    pub state: StateMailbox,
    pub stop: AtomicBool,
    /// When the last valid decision arrived [ns] (for the stale-hold status).
    pub last_decision_ns: AtomicU64,
    pub counters: [AtomicU64; counter::COUNT],
    /// Refusals per [`RefusalReason`] code (index 0 unused).
    pub refusals: [AtomicU64; RefusalReason::CODES],
    /// The last refusal, `code << 56 | seq` in one word so a reader never sees a torn pair.
    pub last_refusal: AtomicU64,
    /// `header.seq` of the decision being executed, 0 while holding.
    pub active_seq: AtomicU64,
    /// [`crate::StateFault`] code of the last report the I/O thread could not publish as is.
    pub last_state_fault: AtomicU32,
}

impl Default for Shared {
    fn default() -> Self {
        Self {
            exchange: TrajectoryExchange::default(),
            state: StateMailbox::default(),
            stop: AtomicBool::new(false),
            last_decision_ns: AtomicU64::new(0),
            counters: std::array::from_fn(|_| AtomicU64::new(0)),
            refusals: std::array::from_fn(|_| AtomicU64::new(0)),
            last_refusal: AtomicU64::new(0),
            active_seq: AtomicU64::new(0),
            last_state_fault: AtomicU32::new(0),
        }
    }
}

impl Shared {
    pub(crate) fn bump(&self, which: usize) {
        self.add(which, 1);
    }

    pub(crate) fn add(&self, which: usize, n: u64) {
        self.counters[which].fetch_add(n, Ordering::Relaxed);
    }

    pub(crate) fn count(&self, which: usize) -> u64 {
        self.counters[which].load(Ordering::Relaxed)
    }

    /// Counts a refusal of decision `seq` for `reason` and makes it the last one.
    pub(crate) fn refuse(&self, reason: RefusalReason, seq: u64) {
        self.refusals[reason as usize].fetch_add(1, Ordering::Relaxed);
        let packed = (u64::from(reason.code()) << SEQ_BITS) | (seq & SEQ_MASK);
        self.last_refusal.store(packed, Ordering::Relaxed);
    }

    /// The last refusal's reason and decision sequence (the low 56 bits of it).
    pub(crate) fn last_refusal(&self) -> Option<(RefusalReason, u64)> {
        let packed = self.last_refusal.load(Ordering::Relaxed);
        let reason = RefusalReason::from_code((packed >> SEQ_BITS) as u32)?;
        Some((reason, packed & SEQ_MASK))
    }

    /// Refusals per code (index 0 always 0).
    pub(crate) fn refusals_by_code(&self) -> [u64; RefusalReason::CODES] {
        std::array::from_fn(|i| self.refusals[i].load(Ordering::Relaxed))
    }
}
