//! Staging: copying a pass's frames (latents, states, actions, flow times) into the workspace
//! buffers the network embeds. One loop for every pass: the cached prefix and future frames,
//! the uncached sequence and the fixture evaluation.

use super::PlanSettings;
use crate::config::ModelConfig;
use crate::sampler::schedule_tau;
use crate::workspace::Workspace;

/// Where the flow time τ of staged frames comes from.
#[derive(Clone, Copy)]
pub(super) enum FlowTime<'a> {
    /// τ = 1: clean context frames (memory, history).
    Clean,
    /// One given τ per frame.
    Given(&'a [f32]),
    /// Row `row` of the schedule of `settings`, frame i of the future at column i.
    Schedule {
        settings: &'a PlanSettings,
        row: usize,
    },
}

/// The staging buffers of a pass (frames the network embeds), split from the workspace so that
/// other workspace buffers (the rollout) can be the source.
pub(super) struct Staging<'a> {
    lat: &'a mut [f32],
    state: &'a mut [f32],
    action: &'a mut [f32],
    tau: &'a mut [f32],
    /// Latent floats per frame K·P·F, state and action widths n_s, n_a.
    kpf: usize,
    ns: usize,
    na: usize,
}

/// The workspace's staging buffers and, read-only, its rollout latents and states.
pub(super) fn staging<'a>(
    c: &ModelConfig,
    ws: &'a mut Workspace,
) -> (Staging<'a>, &'a [f32], &'a [f32]) {
    let staging = Staging {
        lat: &mut ws.st_lat,
        state: &mut ws.st_state,
        action: &mut ws.st_action,
        tau: &mut ws.st_tau,
        kpf: c.latent_per_frame(),
        ns: c.n_states,
        na: c.n_actions,
    };
    (staging, &ws.roll_lat, &ws.roll_state)
}

impl Staging<'_> {
    /// Stages `n` frames at slots `fi0 ..`: latents `[n][K·P·F]`, states `[n][n_s]`, actions
    /// `[n][n_a]` (`None`: zero, as for memory frames), flow times from `tau`. The one staging
    /// loop of every pass (cached prefix and future, uncached sequence, fixture evaluation).
    pub(super) fn frames(
        &mut self,
        fi0: usize,
        n: usize,
        latents: &[f32],
        states: &[f32],
        actions: Option<&[f32]>,
        tau: FlowTime<'_>,
    ) {
        let (kpf, ns, na) = (self.kpf, self.ns, self.na);
        for i in 0..n {
            let fi = fi0 + i;
            self.lat[fi * kpf..(fi + 1) * kpf].copy_from_slice(&latents[i * kpf..(i + 1) * kpf]);
            self.state[fi * ns..(fi + 1) * ns].copy_from_slice(&states[i * ns..(i + 1) * ns]);
            let action = &mut self.action[fi * na..(fi + 1) * na];
            match actions {
                Some(a) => action.copy_from_slice(&a[i * na..(i + 1) * na]),
                None => action.fill(0.0),
            }
            self.tau[fi] = match tau {
                FlowTime::Clean => 1.0,
                FlowTime::Given(t) => t[i],
                FlowTime::Schedule { settings: s, row } => {
                    schedule_tau(s.schedule, s.denoise_steps, s.stagger_width, row, i)
                }
            };
        }
    }
}
