//! Sequence tracking of the incoming streams: each publisher port numbers its messages, a new
//! port (a restarted encoder or policy) starts its own sequence, and batches must in addition be
//! stamped later than every batch accepted before, whichever port sent them.

use shm_types::header::SequenceTracker;
use shm_types::ValidationError;

/// How far a sequence number may lie ahead of its port's last accepted one: 2^32 (27 years of
/// frames at 5 Hz, 49 days of robot states at 1 kHz without one message getting through). A
/// larger jump (`u64::MAX`, an uninitialised or mis-cast counter) is refused and not recorded:
/// recorded, it made every later message of the port a regression until the port was replaced.
pub const MAX_SEQ_AHEAD: u64 = 1 << 32;

/// The sequence of one stream, restarted whenever a different publisher port sends.
#[derive(Debug, Default)]
pub struct PublisherSequence {
    tracker: SequenceTracker,
    /// Port of the last message seen (0 before the first).
    origin: u64,
    /// Sequence numbers skipped on a port since start (messages lost in the subscriber's
    /// buffer, or never sent).
    skipped: u64,
}

impl PublisherSequence {
    /// Accepts `seq` from publisher port `origin` if it is newer than the port's last one; a
    /// port other than the previous one starts a new sequence. A number more than one past the
    /// port's last counts the ones in between as skipped; one more than [`MAX_SEQ_AHEAD`] past
    /// it is refused ([`ValidationError::SequenceJump`]), and neither recorded nor counted.
    pub fn accept(&mut self, origin: u64, seq: u64) -> Result<(), ValidationError> {
        self.check(origin, seq)?;
        if origin != self.origin {
            self.origin = origin;
            self.tracker.reset();
        }
        let previous = self.tracker.last();
        self.tracker.accept(seq)?;
        if let Some(previous) = previous {
            self.skipped = self.skipped.saturating_add(seq - previous - 1);
        }
        Ok(())
    }

    /// Whether [`Self::accept`] would accept `seq` from `origin`, recording nothing (not even
    /// the new port): for a message whose other checks must pass before its seq is used up.
    pub fn check(&self, origin: u64, seq: u64) -> Result<(), ValidationError> {
        if origin != self.origin {
            return Ok(());
        }
        self.tracker.check(seq)?;
        match self.tracker.last() {
            Some(previous) if seq - previous > MAX_SEQ_AHEAD => {
                Err(ValidationError::SequenceJump {
                    previous,
                    found: seq,
                    max_ahead: MAX_SEQ_AHEAD,
                })
            }
            _ => Ok(()),
        }
    }

    /// Sequence numbers skipped on a port since start.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// The newest accepted `header.stamp_ns` over every publisher: a batch not newer is a replay
/// even from a fresh port (whose sequence starts again).
#[derive(Debug, Default)]
pub struct StampOrder {
    newest_ns: Option<u64>,
}

impl StampOrder {
    /// Accepts `stamp_ns` if it is later than every stamp accepted before, and records it.
    pub fn accept(&mut self, stamp_ns: u64) -> Result<(), ValidationError> {
        self.check(stamp_ns)?;
        self.newest_ns = Some(stamp_ns);
        Ok(())
    }

    /// The newest accepted stamp (`None` before the first).
    pub fn newest_ns(&self) -> Option<u64> {
        self.newest_ns
    }

    /// Whether [`StampOrder::accept`] would accept `stamp_ns`, recording nothing.
    pub fn check(&self, stamp_ns: u64) -> Result<(), ValidationError> {
        match self.newest_ns {
            Some(previous) if stamp_ns <= previous => Err(ValidationError::StaleStamp {
                previous_ns: previous,
                found_ns: stamp_ns,
            }),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_port_restarts_the_sequence_and_the_same_port_may_not_repeat() {
        let mut s = PublisherSequence::default();
        assert_eq!(s.accept(7, 5), Ok(()));
        assert!(matches!(
            s.accept(7, 5),
            Err(ValidationError::SequenceRegression {
                previous: 5,
                found: 5
            })
        ));
        assert_eq!(s.accept(8, 1), Ok(()));
        assert_eq!(s.accept(8, 2), Ok(()));
        assert_eq!(s.skipped(), 0, "a new port starts its own count");
    }

    #[test]
    fn numbers_skipped_on_a_port_are_counted() {
        let mut s = PublisherSequence::default();
        assert_eq!(s.accept(7, 1), Ok(()));
        assert_eq!(s.accept(7, 5), Ok(()));
        assert!(s.accept(7, 4).is_err());
        assert_eq!(s.accept(7, 6), Ok(()));
        assert_eq!(s.skipped(), 3);
        assert_eq!(s.accept(7, 6 + MAX_SEQ_AHEAD), Ok(()));
        assert_eq!(s.skipped(), 3 + MAX_SEQ_AHEAD - 1);
    }

    #[test]
    fn a_jump_beyond_the_window_is_refused_and_neither_recorded_nor_counted() {
        let mut s = PublisherSequence::default();
        assert_eq!(s.accept(7, 3), Ok(()));
        assert_eq!(
            s.accept(7, u64::MAX),
            Err(ValidationError::SequenceJump {
                previous: 3,
                found: u64::MAX,
                max_ahead: MAX_SEQ_AHEAD
            })
        );
        assert!(s.accept(7, 4 + MAX_SEQ_AHEAD).is_err());
        assert_eq!(s.accept(7, 4), Ok(()), "the port is not locked out");
        assert_eq!(s.skipped(), 0);
        // A regression is still reported as one.
        assert!(matches!(
            s.accept(7, 2),
            Err(ValidationError::SequenceRegression { .. })
        ));
        // A new port may start anywhere: it has no number to jump from.
        assert_eq!(s.accept(8, u64::MAX - 1), Ok(()));
    }

    #[test]
    fn a_stamp_not_later_than_the_newest_is_stale_and_not_recorded() {
        let mut o = StampOrder::default();
        assert_eq!(o.accept(100), Ok(()));
        assert!(matches!(
            o.accept(90),
            Err(ValidationError::StaleStamp {
                previous_ns: 100,
                found_ns: 90
            })
        ));
        assert_eq!(o.accept(101), Ok(()));
    }
}
