//! Flow sampler pieces: the pyramid schedule matrix (doc §5.2), the seeded Gaussian generator,
//! and the masked Euler update.

use super::config::ScheduleKind;
use super::simd::multiversion;

/// Schedule rows R = S + w·(h − 1) + 1; evaluations per chunk = R − 1.
pub fn schedule_rows(steps: usize, stagger: usize, horizon: usize) -> usize {
    steps + stagger * horizon.saturating_sub(1) + 1
}

/// τ of future frame `i` at schedule row `m` (`_build_pyramid_schedule`), in f32 as the reference.
/// u = clamp(1 − (m − w·i)/S, 0, 1); τ = shape(u).
pub fn schedule_tau(kind: ScheduleKind, steps: usize, stagger: usize, m: usize, i: usize) -> f32 {
    let s = steps as f32;
    let u = (1.0 - (m as f32 - (stagger * i) as f32) / s).clamp(0.0, 1.0);
    tau_of_u(kind, u)
}

/// The schedule's shape: τ at u ∈ [0, 1] (u = 1 the first row, pure noise; u = 0 clean), in f32.
pub fn tau_of_u(kind: ScheduleKind, u: f32) -> f32 {
    match kind {
        ScheduleKind::Linear => 1.0 - u,
        ScheduleKind::Cosine => (u * std::f32::consts::FRAC_PI_2).cos(),
        ScheduleKind::Power { power } => (1.0 - u).powf(power as f32),
        ScheduleKind::Sigmoid { steepness, center } => {
            let (k, c) = (steepness as f32, center as f32);
            let sig = |z: f32| 1.0 / (1.0 + (-z).exp());
            let lo = sig(-k * c);
            let hi = sig(k * (1.0 - c));
            1.0 - (sig(k * (u - c)) - lo) / (hi - lo)
        }
    }
}

/// Fill `out` [rows][horizon] with the schedule matrix.
pub fn schedule_matrix(
    out: &mut [f32],
    kind: ScheduleKind,
    steps: usize,
    stagger: usize,
    horizon: usize,
) {
    let rows = schedule_rows(steps, stagger, horizon);
    for m in 0..rows {
        for i in 0..horizon {
            out[m * horizon + i] = schedule_tau(kind, steps, stagger, m, i);
        }
    }
}

/// Deterministic standard-normal source: xoshiro256++ seeded through splitmix64, Box–Muller.
/// Same seed → same integer stream on every platform; the normals also use `f64` ln/sin/cos of
/// the platform libm (not correctly rounded: another libm may differ in the last bit, which the
/// cast to f32 hides almost always), so the sequence is exact on the same libm.
#[derive(Debug, Clone)]
pub struct GaussianRng {
    s: [u64; 4],
    spare: Option<f64>,
}

impl GaussianRng {
    /// Seed the state.
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
            spare: None,
        }
    }

    fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = (s[0].wrapping_add(s[3])).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Uniform in (0, 1], 53 bits.
    fn uniform_open0(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) * (1.0 / (1u64 << 53) as f64)
    }

    /// One N(0, 1) draw.
    pub fn normal(&mut self) -> f32 {
        if let Some(v) = self.spare.take() {
            return v as f32;
        }
        let u1 = self.uniform_open0();
        let u2 = self.uniform_open0();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f64::consts::TAU * u2;
        self.spare = Some(r * a.sin());
        (r * a.cos()) as f32
    }

    /// Fill a slice with N(0, 1) draws, in order.
    pub fn fill(&mut self, out: &mut [f32]) {
        for v in out {
            *v = self.normal();
        }
    }
}

multiversion! {
    /// x ← x + v·Δ (one Euler step of the flow ODE for one frame).
    pub fn euler(x: &mut [f32], v: &[f32], dtau: f32) {
        for (xi, vi) in x.iter_mut().zip(v) {
            *xi += vi * dtau;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_1_SQRT_2;

    fn row_w0(kind: ScheduleKind) -> Vec<f32> {
        (0..5).map(|m| schedule_tau(kind, 4, 0, m, 0)).collect()
    }

    fn close(got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 2e-6, "{got:?} vs {want:?}");
        }
    }

    // Doc §5.2 table, S = 4, w = 0.
    #[test]
    fn lockstep_rows_match_the_reference_table() {
        close(&row_w0(ScheduleKind::Linear), &[0.0, 0.25, 0.5, 0.75, 1.0]);
        close(
            &row_w0(ScheduleKind::Cosine),
            &[0.0, 0.382683, FRAC_1_SQRT_2, 0.923880, 1.0],
        );
        close(
            &row_w0(ScheduleKind::Power { power: 0.5 }),
            &[0.0, 0.5, FRAC_1_SQRT_2, 0.866025, 1.0],
        );
        close(
            &row_w0(ScheduleKind::Sigmoid {
                steepness: 5.0,
                center: 0.5,
            }),
            &[0.0, 0.173105, 0.5, 0.826895, 1.0],
        );
    }

    // Doc §5.2 table, linear, S = 4, w = 1, h = 3: rows 0…6.
    #[test]
    fn staggered_linear_matrix_matches_the_reference_table() {
        assert_eq!(schedule_rows(4, 1, 3), 7);
        let mut m = [0.0f32; 21];
        schedule_matrix(&mut m, ScheduleKind::Linear, 4, 1, 3);
        let want = [
            0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.5, 0.25, 0.0, 0.75, 0.5, 0.25, 1.0, 0.75, 0.5, 1.0,
            1.0, 0.75, 1.0, 1.0, 1.0,
        ];
        close(&m, &want);
    }

    // Doc §5.2: evaluations per chunk = S + w·(h − 1), not the README's S + h·w.
    #[test]
    fn evaluation_count_is_steps_plus_stagger_times_horizon_minus_one() {
        assert_eq!(schedule_rows(4, 0, 3) - 1, 4);
        assert_eq!(schedule_rows(45, 1, 5) - 1, 49);
        assert_eq!(schedule_rows(27, 1, 5) - 1, 31);
    }

    #[test]
    fn seeded_generator_is_reproducible_and_standard() {
        let mut a = GaussianRng::new(7);
        let mut b = GaussianRng::new(7);
        let xs: Vec<f32> = (0..20_000).map(|_| a.normal()).collect();
        let ys: Vec<f32> = (0..20_000).map(|_| b.normal()).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().map(|&v| v as f64).sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "mean {mean} var {var}"
        );
        assert_ne!(GaussianRng::new(8).normal(), GaussianRng::new(7).normal());
    }
}
