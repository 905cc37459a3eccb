//! The gripper channel: a first-order rate limiter towards the commanded closedness.
//!
//! The gripper is not part of the arm's jerk-limited motion (libfranka drives it through a
//! separate, blocking API), so it only needs a bounded rate: the channel moves towards each step's
//! target by at most `max_rate · period` per sample. Like the joints it ends every trajectory at
//! rest (`SetpointGenerator`'s gripper fill stops it where it is one sample before the end when
//! its ramp does not fit).

/// Rate limiter state for one trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperRateLimiter {
    /// Current closedness [0, 1].
    pub value: f64,
    /// Largest change per sample (max rate [1/s] × period [s]).
    pub max_step: f64,
}

impl GripperRateLimiter {
    /// Starts at `value` (clamped to [0, 1]; NaN → 0).
    pub fn new(value: f64, max_rate_per_s: f64, period_s: f64) -> Self {
        let value = if value.is_nan() {
            0.0
        } else {
            value.clamp(0.0, 1.0)
        };
        Self {
            value,
            max_step: (max_rate_per_s * period_s).max(0.0),
        }
    }

    /// Advances one sample towards `target`; returns (closedness, rate [1/s] over the sample).
    pub fn step(&mut self, target: f64, period_s: f64) -> (f64, f64) {
        let target = target.clamp(0.0, 1.0);
        let delta = (target - self.value).clamp(-self.max_step, self.max_step);
        self.value += delta;
        (self.value, delta / period_s)
    }

    /// True once the value equals `target`.
    pub fn settled(&self, target: f64) -> bool {
        (self.value - target.clamp(0.0, 1.0)).abs() <= 1e-12
    }
}
