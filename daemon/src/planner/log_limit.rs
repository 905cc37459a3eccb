//! Rate-limited log lines from the I/O thread: its stderr write can block, and a condition that
//! flaps every cycle must not write a line per cycle. One limiter per kind of line.

/// Shortest interval between two log lines of one kind [ns].
pub const LOG_INTERVAL_NS: u64 = 1_000_000_000;

/// When a kind of line was last logged.
#[derive(Debug, Default, Clone, Copy)]
pub struct LogLimit {
    last_ns: Option<u64>,
}

impl LogLimit {
    /// Whether a line may be logged at `now_ns` (then it counts as logged).
    pub fn due(&mut self, now_ns: u64) -> bool {
        let due = self
            .last_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= LOG_INTERVAL_NS);
        if due {
            self.last_ns = Some(now_ns);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_interval() {
        let mut limit = LogLimit::default();
        assert!(limit.due(5));
        assert!(!limit.due(5 + LOG_INTERVAL_NS - 1));
        assert!(limit.due(5 + LOG_INTERVAL_NS));
        assert!(!limit.due(6 + LOG_INTERVAL_NS));
    }
}
