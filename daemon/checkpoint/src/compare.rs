//! Max-absolute-error comparison of computed values against reference values (fixtures, oracles).
//!
//! The one implementation every fixture check and cross-check uses. `f64::max` drops NaN (`NaN.max(x)
//! == x`), so a fold over `|a − b|` with it lets a NaN output pass any tolerance; here a non-finite
//! value on either side, or a length mismatch, makes the error `+∞`, which fails every tolerance.

/// Running max |got − want| over compared pairs; a non-finite value poisons it to `+∞`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaxAbsError {
    max: f64,
    compared: usize,
}

impl Default for MaxAbsError {
    fn default() -> Self {
        Self::new()
    }
}

impl MaxAbsError {
    /// Nothing compared yet (error 0).
    pub const fn new() -> Self {
        Self {
            max: 0.0,
            compared: 0,
        }
    }

    /// Adds one pair.
    pub fn add(&mut self, got: f64, want: f64) {
        self.compared += 1;
        let e = if got.is_finite() && want.is_finite() {
            (got - want).abs()
        } else {
            f64::INFINITY
        };
        if e > self.max {
            self.max = e;
        }
    }

    /// Adds every pair of two slices; unequal lengths poison the error to `+∞`.
    pub fn add_slices<A: Copy + Into<f64>, B: Copy + Into<f64>>(&mut self, got: &[A], want: &[B]) {
        if got.len() != want.len() {
            self.max = f64::INFINITY;
        }
        for (g, w) in got.iter().zip(want) {
            self.add((*g).into(), (*w).into());
        }
    }

    /// Merges another running error into this one.
    pub fn merge(&mut self, other: MaxAbsError) {
        self.compared += other.compared;
        if other.max > self.max {
            self.max = other.max;
        }
    }

    /// The largest error so far (`+∞` after a non-finite value or a length mismatch).
    pub fn value(&self) -> f64 {
        self.max
    }

    /// Pairs compared.
    pub fn compared(&self) -> usize {
        self.compared
    }

    /// Within `tolerance`? Never true for a non-finite error.
    pub fn within(&self, tolerance: f64) -> bool {
        self.max <= tolerance
    }
}

/// max |got − want| over two slices: `+∞` if a value is non-finite or the lengths differ.
pub fn max_abs_error<A: Copy + Into<f64>, B: Copy + Into<f64>>(got: &[A], want: &[B]) -> f64 {
    let mut e = MaxAbsError::new();
    e.add_slices(got, want);
    e.value()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finite_values_give_the_largest_difference() {
        assert_eq!(max_abs_error(&[1.0f64, 2.0, 3.0], &[1.5f64, 2.0, 1.0]), 2.0);
        assert_eq!(max_abs_error::<f32, f32>(&[], &[]), 0.0);
    }

    #[test]
    fn a_non_finite_value_anywhere_fails_every_tolerance() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in 0..3 {
                let mut got = [1.0, 2.0, 3.0];
                got[at] = bad;
                let e = max_abs_error(&got, &[1.0, 2.0, 3.0]);
                assert_eq!(e, f64::INFINITY, "{bad} at {at} in got");
                let e = max_abs_error(&[1.0, 2.0, 3.0], &got);
                assert_eq!(e, f64::INFINITY, "{bad} at {at} in want");
                let mut running = MaxAbsError::new();
                running.add_slices(&got, &[1.0, 2.0, 3.0]);
                assert!(!running.within(1e30), "{bad} at {at}");
            }
        }
        // Both NaN is not "equal".
        assert_eq!(max_abs_error(&[f32::NAN], &[f32::NAN]), f64::INFINITY);
    }

    #[test]
    fn a_length_mismatch_is_infinite_and_counts_are_kept() {
        assert_eq!(max_abs_error(&[1.0f32, 2.0], &[1.0f32]), f64::INFINITY);
        let mut e = MaxAbsError::new();
        e.add_slices(&[1.0f32, 2.0], &[1.0f64, 2.5]);
        let mut other = MaxAbsError::new();
        other.add(0.0, 0.25);
        e.merge(other);
        assert_eq!((e.value(), e.compared()), (0.5, 3));
    }
}
