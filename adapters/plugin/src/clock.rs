//! The loop side's own time base: the instant `setpoint` commands, locked to the robot's ticks.
//!
//! The robot consumes one command per cycle on its own exact grid, but the caller's clock reading
//! (`weaver_plugin_now_ns()` in the callback) jitters by microseconds (network arrival,
//! scheduling), and a bad caller may pass a reading that runs backwards or is garbage. Taken at
//! face value, 2 µs of jitter at 1.96 rad/s already break the jerk limit on the robot's grid, and
//! one `u64::MAX` commands a trajectory's end. So the plugin keeps its own time `t`:
//!
//! * Each call advances `t` by whole periods: the rounded number of periods elapsed since the
//!   previous call (1 normally, 2–3 when the loop lost ticks: libfranka reports durations in
//!   whole milliseconds). A reading within half a period of `t` is the same tick again (a repeated
//!   call): `t` does not move.
//! * `t` follows the caller's clock only through a slow correction, a second-order phase-locked
//!   loop on the offset `reading − t` (low-passed, then proportional + integral): a steady drift
//!   between the robot's and the host's clock (hundreds of ppm) is learned as a rate, jitter is
//!   averaged out. With the gains below, ±5 µs of jitter and single spikes of 50 µs move the
//!   correction by a few ns per tick: the jerk they induce on the robot's grid is ~0.1 % of the
//!   Panda's limits at 1.96 rad/s (measured in `plugin_clock`), and a 200 ppm drift is
//!   acquired from zero within ~2 s with at most ~45 µs of offset on the way. Whatever the
//!   readings, one reading changes the per-tick correction by at most 13 ns
//!   (`KP·ALPHA·2·OFFSET_CLAMP_NS` = 12.5 ns, plus `KI·OFFSET_CLAMP_NS` = 0.4 ns of rate).
//! * `t` never runs backwards. A reading behind `t` by more than half a period, or more than
//!   `max_step_ns` ahead of it, is implausible: it is ignored and `t` free-runs one period, as an
//!   exact loop would (a single glitch, even `u64::MAX`, leaves the command stream untouched).
//!   When [`RESYNC_READINGS`] implausible readings in a row agree with each other (each one
//!   period after the last), the caller's clock really jumped: the time base restarts at the
//!   reading ([`ClockEvent::Resync`], with [`Tick::jump_ns`], the reading minus the time the old
//!   base reached; the loop side then continues the trajectory it executes on the new time and
//!   forgets the pending one, planned on the old).
//!
//! Offset from the caller's clock: 0 on an exact clock (then `t` is the reading, bit for bit); the
//! reading's jitter plus the tracking error otherwise (≤ ~45 µs while a 200 ppm drift is acquired,
//! ~1 µs locked); at most about half a period after a plausible reading. Activation times are
//! on the host's CLOCK_MONOTONIC, the daemon's clock, so they keep their meaning.
//!
//! Wait-free: a few float operations per call, no allocation.

/// Proportional gain on the low-passed offset [1/tick].
const KP: f64 = 4e-3;
/// Integral gain: rate learned per tick and ns of low-passed offset [1/tick²]
/// (critically damped with [`KP`]: `KI = (KP/2)²`; natural frequency 2e-3/tick, ~0.5 s).
const KI: f64 = 4e-6;
/// Low-pass on the raw offset before the loop (time constant 64 ticks).
const ALPHA: f64 = 1.0 / 64.0;
/// A reading's offset counts at most this much [ns]: a spike larger than any plausible jitter
/// moves the time base no more than one of this size.
const OFFSET_CLAMP_NS: f64 = 100_000.0;
/// Largest drift learned, as a fraction of the period (1000 ppm).
const RATE_MAX: f64 = 1e-3;
/// Implausible readings in a row, each one period after the last, that restart the time base.
pub(crate) const RESYNC_READINGS: u32 = 3;

/// What one reading did to the time base.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ClockEvent {
    /// The first reading since open or a reset: the time base starts there.
    Anchored,
    /// Advanced by whole periods, corrected slowly towards the reading.
    Followed,
    /// Within half a period of the plugin's time: the same tick again, nothing moved.
    SameTick,
    /// Implausible (behind by more than half a period, or too far ahead): ignored, free-ran one
    /// period.
    Glitch,
    /// The caller's clock jumped (several agreeing implausible readings): restarted at it.
    Resync,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct Tick {
    /// The plugin's time for this call [ns].
    pub t_ns: u64,
    pub event: ClockEvent,
    /// Loop periods this call advanced the time by (`Followed`: 1, or more after lost ticks;
    /// 0 for the other events).
    pub periods: u64,
    /// `Resync`: the new time minus the time the old base reached at this call (one period past
    /// the previous call's) [ns]; 0 for the other events.
    pub jump_ns: i128,
}

/// See the module documentation.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct LoopClock {
    anchored: bool,
    /// The plugin's time [ns] (integer part).
    t_ns: u64,
    /// Its fraction [ns], in [0, 1).
    frac_ns: f64,
    /// Learned drift: caller's ns per period beyond the nominal period.
    rate_ns: f64,
    /// Low-passed offset of the readings from the prediction [ns].
    offset_ns: f64,
    /// Implausible readings in a row that agree, and the latest one's offset from `t` [ns].
    jump_readings: u32,
    jump_offset_ns: i128,
}

impl LoopClock {
    /// Starts the time base again at the next reading (after a reset of the loop). The learned
    /// drift is kept: it belongs to the two clocks, not to the run.
    pub(crate) fn restart(&mut self) {
        self.anchored = false;
    }

    /// The plugin's time for a call whose caller read `now_ns`, on a loop of period `period_ns`
    /// where a step of more than `max_step_ns` ahead is implausible.
    pub(crate) fn tick(&mut self, now_ns: u64, period_ns: u64, max_step_ns: u64) -> Tick {
        let period = period_ns.max(1);
        if !self.anchored {
            self.anchor(now_ns);
            return self.at(ClockEvent::Anchored);
        }
        let diff = i128::from(now_ns) - i128::from(self.t_ns);
        if 2 * diff.abs() < i128::from(period) {
            return self.at(ClockEvent::SameTick);
        }
        if diff < 0 || diff > i128::from(max_step_ns) {
            return self.implausible(now_ns, period);
        }
        self.jump_readings = 0;
        let step = period as f64 + self.rate_ns;
        // diff ≥ period/2 here, so at least one period elapsed.
        let n = (diff as f64 / step).round().max(1.0);
        let predicted = self.frac_ns + n * step;
        let offset = (diff as f64 - predicted).clamp(-OFFSET_CLAMP_NS, OFFSET_CLAMP_NS);
        self.offset_ns += ALPHA * (offset - self.offset_ns);
        let rate_max = RATE_MAX * period as f64;
        self.rate_ns = (self.rate_ns + KI * self.offset_ns).clamp(-rate_max, rate_max);
        // n·(period − 1000 ppm) − KP·clamp > 0: the time always moves forward.
        self.advance(predicted + KP * self.offset_ns);
        Tick {
            periods: n as u64,
            ..self.at(ClockEvent::Followed)
        }
    }

    fn implausible(&mut self, now_ns: u64, period: u64) -> Tick {
        self.advance(self.frac_ns + period as f64 + self.rate_ns);
        let offset = i128::from(now_ns) - i128::from(self.t_ns);
        let agrees =
            self.jump_readings > 0 && 2 * (offset - self.jump_offset_ns).abs() < i128::from(period);
        self.jump_readings = if agrees { self.jump_readings + 1 } else { 1 };
        self.jump_offset_ns = offset;
        if self.jump_readings >= RESYNC_READINGS {
            let reached = self.t_ns;
            self.anchor(now_ns);
            return Tick {
                jump_ns: i128::from(now_ns) - i128::from(reached),
                ..self.at(ClockEvent::Resync)
            };
        }
        self.at(ClockEvent::Glitch)
    }

    fn anchor(&mut self, now_ns: u64) {
        self.anchored = true;
        self.t_ns = now_ns;
        self.frac_ns = 0.0;
        self.offset_ns = 0.0;
        self.jump_readings = 0;
    }

    /// Moves the time to `t + by_ns` (`by_ns` includes the current fraction; > 0).
    fn advance(&mut self, by_ns: f64) {
        let whole = by_ns.floor();
        self.frac_ns = by_ns - whole;
        self.t_ns = self.t_ns.saturating_add(whole as u64);
    }

    fn at(&self, event: ClockEvent) -> Tick {
        Tick {
            t_ns: self.t_ns,
            event,
            periods: 0,
            jump_ns: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;
    const MAX_STEP: u64 = 1_000_000_000;
    const T0: u64 = 1_000_000 * P;

    fn clock_at(t0: u64) -> LoopClock {
        let mut c = LoopClock::default();
        assert_eq!(c.tick(t0, P, MAX_STEP).event, ClockEvent::Anchored);
        c
    }

    /// Tiny deterministic generator (xorshift), uniform in [-1, 1).
    struct Noise(u64);
    impl Noise {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    #[test]
    fn an_exact_clock_is_followed_bit_for_bit() {
        let mut c = clock_at(T0);
        for k in 1..5_000u64 {
            // Lost ticks too: 1, 2 or 3 periods per call.
            let now = T0 + k * P + (k / 7) * P + (k / 11) * P;
            let tick = c.tick(now, P, MAX_STEP);
            assert_eq!((tick.t_ns, tick.event), (now, ClockEvent::Followed));
        }
    }

    #[test]
    fn a_repeated_call_is_the_same_tick() {
        let mut c = clock_at(T0);
        for now in [T0, T0 + 400_000, T0 - 400_000] {
            let tick = c.tick(now, P, MAX_STEP);
            assert_eq!((tick.t_ns, tick.event), (T0, ClockEvent::SameTick));
        }
    }

    #[test]
    fn lost_ticks_advance_by_the_rounded_periods() {
        let mut c = clock_at(T0);
        // 2.3 and 2.7 periods: 2 and 3 (the remainder goes to the slow correction).
        let t = c.tick(T0 + 2_300_000, P, MAX_STEP).t_ns;
        assert!((T0 + 2 * P..T0 + 2 * P + 1_000).contains(&t), "{t}");
        let t2 = c.tick(T0 + 2_300_000 + 2_700_000, P, MAX_STEP).t_ns;
        assert!((t + 3 * P..t + 3 * P + 2_000).contains(&t2), "{t2}");
    }

    #[test]
    fn jitter_moves_the_time_by_a_few_ns_per_tick_and_drift_is_followed() {
        for drift_ppm in [-200.0, 0.0, 200.0] {
            let mut noise = Noise(0x9E37_79B9_7F4A_7C15);
            let host = |k: u64| T0 as f64 + k as f64 * P as f64 * (1.0 + drift_ppm * 1e-6);
            let mut c = clock_at(T0);
            let mut ts = vec![T0 as i64];
            let (mut worst_offset, mut worst_offset_locked): (f64, f64) = (0.0, 0.0);
            for k in 1..20_000u64 {
                let spike = if k % 97 == 0 { 50_000.0 } else { 0.0 };
                let read = host(k) + 5_000.0 * noise.next() + spike;
                let tick = c.tick(read as u64, P, MAX_STEP);
                assert_eq!(tick.event, ClockEvent::Followed);
                ts.push(tick.t_ns as i64);
                let offset = (tick.t_ns as f64 - host(k)).abs();
                worst_offset = worst_offset.max(offset);
                if k > 10_000 {
                    worst_offset_locked = worst_offset_locked.max(offset);
                }
            }
            let d3 = ts
                .windows(4)
                .map(|w| (w[3] - 3 * w[2] + 3 * w[1] - w[0]).abs())
                .max()
                .unwrap();
            // The correction's third difference [ns] is the induced jerk per rad/s of speed.
            println!(
                "{drift_ppm} ppm: third difference ≤ {d3} ns, offset ≤ {worst_offset:.0} ns \
                 (≤ {worst_offset_locked:.0} ns after 10 s)"
            );
            assert!(d3 <= 16, "{drift_ppm} ppm: third difference {d3} ns");
            // Acquiring the drift from zero (the first ~2 s), then locked.
            assert!(
                worst_offset < 50_000.0,
                "{drift_ppm} ppm: offset {worst_offset} ns"
            );
            assert!(
                worst_offset_locked < 2_000.0,
                "{drift_ppm} ppm: offset {worst_offset_locked} ns"
            );
        }
    }

    #[test]
    fn a_glitch_free_runs_and_a_persistent_jump_restarts() {
        let mut c = clock_at(T0);
        let t1 = c.tick(T0 + P, P, MAX_STEP).t_ns;
        // Garbage, behind, far ahead: each ignored, the time runs on by one period.
        for (k, bad) in [u64::MAX, T0, T0 + 5 * MAX_STEP].into_iter().enumerate() {
            let tick = c.tick(bad, P, MAX_STEP);
            assert_eq!(
                (tick.t_ns, tick.event),
                (t1 + (k as u64 + 1) * P, ClockEvent::Glitch)
            );
        }
        let t = c.tick(T0 + 5 * P, P, MAX_STEP);
        assert_eq!((t.t_ns, t.event), (T0 + 5 * P, ClockEvent::Followed));
        // The clock really jumped 10 s ahead: two glitches, then restarted at the third.
        let jumped = T0 + 10 * MAX_STEP;
        for k in 0..RESYNC_READINGS as u64 {
            let tick = c.tick(jumped + k * P, P, MAX_STEP);
            if k + 1 < RESYNC_READINGS as u64 {
                assert_eq!(tick.event, ClockEvent::Glitch);
                assert_eq!(tick.t_ns, T0 + (6 + k) * P);
            } else {
                assert_eq!(
                    (tick.t_ns, tick.event),
                    (jumped + k * P, ClockEvent::Resync)
                );
                // The old base would have reached T0 + (6 + k)·P: the jump is from there.
                let reached = T0 + (6 + k) * P;
                assert_eq!(
                    tick.jump_ns,
                    i128::from(jumped + k * P) - i128::from(reached)
                );
            }
        }
        let tick = c.tick(jumped + RESYNC_READINGS as u64 * P, P, MAX_STEP);
        assert_eq!(tick.event, ClockEvent::Followed);
        // And one that jumped back.
        let back = T0;
        let before = c
            .tick(jumped + (RESYNC_READINGS as u64 + 1) * P, P, MAX_STEP)
            .t_ns;
        let mut last = None;
        for k in 0..RESYNC_READINGS as u64 {
            last = Some(c.tick(back + k * P, P, MAX_STEP));
        }
        let last = last.unwrap();
        assert_eq!(last.event, ClockEvent::Resync);
        let reached = before + u64::from(RESYNC_READINGS) * P;
        assert_eq!(last.jump_ns, i128::from(back + 2 * P) - i128::from(reached));
        assert!(last.jump_ns < 0);
        assert_eq!(c.tick(back + 3 * P, P, MAX_STEP).t_ns, back + 3 * P);
    }

    #[test]
    fn a_restart_anchors_at_the_next_reading() {
        let mut c = clock_at(T0);
        c.tick(T0 + P, P, MAX_STEP);
        c.restart();
        let tick = c.tick(T0 + 500 * P + 123, P, MAX_STEP);
        assert_eq!(
            (tick.t_ns, tick.event),
            (T0 + 500 * P + 123, ClockEvent::Anchored)
        );
    }
}
