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

    /// Makes the refusal of decision `seq` for `reason` the last one, then counts it. The daemon
    /// takes a decision for refused when the count rose and the last refusal names it, so a
    /// reader that sees the count must see this refusal (or a later one) named: the name is
    /// stored first and the count released after it, and [`Self::refusals_by_code`] acquires
    /// (read the counts before the name). Counted first, a report could carry the new count with
    /// the previous name, and the daemon never saw that decision refused.
    pub(crate) fn refuse(&self, reason: RefusalReason, seq: u64) {
        let packed = (u64::from(reason.code()) << SEQ_BITS) | (seq & SEQ_MASK);
        self.last_refusal.store(packed, Ordering::Relaxed);
        self.refusals[reason as usize].fetch_add(1, Ordering::Release);
    }

    /// The last refusal's reason and decision sequence (the low 56 bits of it).
    pub(crate) fn last_refusal(&self) -> Option<(RefusalReason, u64)> {
        let packed = self.last_refusal.load(Ordering::Relaxed);
        let reason = RefusalReason::from_code((packed >> SEQ_BITS) as u32)?;
        Some((reason, packed & SEQ_MASK))
    }

    /// Refusals per code (index 0 always 0); read before [`Self::last_refusal`] (see
    /// [`Self::refuse`]).
    pub(crate) fn refusals_by_code(&self) -> [u64; RefusalReason::CODES] {
        std::array::from_fn(|i| self.refusals[i].load(Ordering::Acquire))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The loop refuses decision k as the k-th refusal while another thread reads the feedback
    /// pair the way the I/O thread builds a `RobotState`: a count of k must come with a name of
    /// decision k or later. Probabilistic (the interleaving must hit the window), so many rounds.
    #[test]
    fn a_reader_that_sees_a_refusal_counted_sees_it_named() {
        let shared = std::sync::Arc::new(Shared::default());
        const N: u64 = 300_000;
        let writer = {
            let shared = shared.clone();
            std::thread::spawn(move || {
                for seq in 1..=N {
                    shared.refuse(RefusalReason::Late, seq);
                }
            })
        };
        let mut torn = 0u64;
        loop {
            let count: u64 = shared.refusals_by_code().iter().sum();
            let named = shared.last_refusal().map_or(0, |(_, seq)| seq);
            if named < count {
                torn += 1;
            }
            if count == N {
                break;
            }
        }
        writer.join().unwrap();
        assert_eq!(
            torn, 0,
            "reports whose count was ahead of the refusal they named"
        );
    }
}
