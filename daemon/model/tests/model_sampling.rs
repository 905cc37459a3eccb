//! Sampler behaviour beyond the fixtures: the shared-prefix KV cache is exact for other
//! shapes and schedules, seeded noise is reproducible, unused inputs do not leak in,
//! cancellation and bad inputs give typed errors.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use weaver_model::golden::{max_abs_diff, Fixture};
use weaver_model::sampler::GaussianRng;
use weaver_model::{
    imagine_and_score, imagine_in_groups, GroupControl, ModelError, NoiseSource, PlanInputs,
    PlanSettings, ScheduleKind, Workspace,
};

fn fixture() -> Fixture {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/fixtures/weaver-tiny-steer");
    Fixture::load(&dir).unwrap()
}

/// Candidate actions for `b` candidates and `h` frames, varied per candidate.
fn actions(b: usize, h: usize, na: usize) -> Vec<f32> {
    (0..b * h * na)
        .map(|i| ((i * 37 % 17) as f32 - 8.0) * 0.1)
        .collect()
}

fn run(
    fx: &Fixture,
    ws: &mut Workspace,
    inp: &PlanInputs<'_>,
    noise: NoiseSource<'_>,
    s: &PlanSettings,
) -> (usize, Vec<f32>, Vec<f32>, Vec<f32>) {
    let cancel = AtomicBool::new(false);
    let r = imagine_and_score(&fx.model, ws, inp, &noise, s, &cancel).unwrap();
    (
        r.best,
        ws.rollout_latents().to_vec(),
        ws.rollout_states().to_vec(),
        ws.advantages().to_vec(),
    )
}

#[test]
fn cached_and_uncached_sampling_agree_for_other_batches_horizons_and_schedules() {
    let fx = fixture();
    let na = fx.model.cfg.n_actions;
    let mut ws = Workspace::with_uncached(&fx.model, 3, 4);
    for (b, h, steps, stagger, schedule) in [
        (
            3,
            2,
            3,
            1,
            ScheduleKind::Sigmoid {
                steepness: 5.0,
                center: 0.5,
            },
        ),
        (1, 4, 2, 2, ScheduleKind::Power { power: 0.5 }),
        (2, 1, 4, 0, ScheduleKind::Cosine),
    ] {
        let acts = actions(b, h, na);
        let inp = PlanInputs {
            candidate_actions: &acts,
            ..fx.plan_inputs()
        };
        let mut s = PlanSettings {
            batch: b,
            horizon_frames: h,
            denoise_steps: steps,
            stagger_width: stagger,
            schedule,
            use_kv_cache: true,
            threads: 1,
        };
        let cached = run(&fx, &mut ws, &inp, NoiseSource::Seeded(3), &s);
        s.use_kv_cache = false;
        let uncached = run(&fx, &mut ws, &inp, NoiseSource::Seeded(3), &s);
        let d = max_abs_diff(&cached.1, &uncached.1).max(max_abs_diff(&cached.2, &uncached.2));
        assert!(d <= 1e-5, "B {b} h {h}: cached vs uncached {d}");
        assert!(max_abs_diff(&cached.3, &uncached.3) <= 1e-5);
        // The future frames were actually integrated away from the initial noise.
        let mut fresh = Workspace::new(&fx.model, b, h);
        let s0 = PlanSettings {
            denoise_steps: 1,
            stagger_width: 0,
            schedule: ScheduleKind::Linear,
            ..s
        };
        let one_step = run(
            &fx,
            &mut fresh,
            &inp,
            NoiseSource::Seeded(4),
            &PlanSettings {
                use_kv_cache: true,
                ..s0
            },
        );
        assert!(max_abs_diff(&one_step.1, &cached.1) > 1e-3);
    }
}

#[test]
fn seeded_noise_gives_bit_identical_results_and_different_seeds_differ() {
    let fx = fixture();
    let s = fx.settings(true);
    let mut ws1 = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let mut ws2 = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let inp = fx.plan_inputs();
    let a = run(&fx, &mut ws1, &inp, NoiseSource::Seeded(99), &s);
    let b = run(&fx, &mut ws2, &inp, NoiseSource::Seeded(99), &s);
    let a2 = run(&fx, &mut ws1, &inp, NoiseSource::Seeded(99), &s);
    assert_eq!(a, b);
    assert_eq!(a, a2);
    let c = run(&fx, &mut ws1, &inp, NoiseSource::Seeded(100), &s);
    assert_ne!(a.1, c.1);
}

#[test]
fn placeholder_states_and_history_noise_slots_change_nothing() {
    // The reference overwrites the caller's future-state placeholders (`candidate_states`) with
    // noise and never reads the history slots of the noise tensors. Our API has no placeholder
    // input at all; perturbing the history slots of the explicit noise must leave every output
    // bit-identical, and the fixture's placeholders differ from the noise the sampler consumed.
    let fx = fixture();
    let c = &fx.model.cfg;
    let (kpf, ns, nh, t) = (
        c.latent_per_frame(),
        c.n_states,
        c.n_history,
        c.n_history + fx.horizon,
    );
    let s = fx.settings(true);
    let mut ws = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let (lat, st) = match fx.noise() {
        NoiseSource::Explicit { latents, states } => (latents.to_vec(), states.to_vec()),
        NoiseSource::Seeded(_) => unreachable!("fixture noise is explicit"),
    };
    let base = run(
        &fx,
        &mut ws,
        &fx.plan_inputs(),
        NoiseSource::Explicit {
            latents: &lat,
            states: &st,
        },
        &s,
    );
    let (mut lat2, mut st2) = (lat.clone(), st.clone());
    for b in 0..fx.batch {
        lat2[b * t * kpf..(b * t + nh) * kpf]
            .iter_mut()
            .for_each(|v| *v = 123.0);
        st2[b * t * ns..(b * t + nh) * ns]
            .iter_mut()
            .for_each(|v| *v = -7.0);
    }
    let perturbed = run(
        &fx,
        &mut ws,
        &fx.plan_inputs(),
        NoiseSource::Explicit {
            latents: &lat2,
            states: &st2,
        },
        &s,
    );
    assert_eq!(base, perturbed);
    let placeholders = &fx.inputs["candidate_states"].data;
    let future_noise: Vec<f32> = (0..fx.batch)
        .flat_map(|b| st[(b * t + nh) * ns..(b + 1) * t * ns].to_vec())
        .collect();
    assert!(
        max_abs_diff(placeholders, &future_noise) > 1e-3,
        "placeholders are not the consumed noise"
    );
}

#[test]
fn raised_cancel_flag_stops_the_call_with_cancelled() {
    let fx = fixture();
    let mut ws = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let cancel = AtomicBool::new(true);
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &fx.plan_inputs(),
        &NoiseSource::Seeded(1),
        &fx.settings(true),
        &cancel,
    );
    assert_eq!(r, Err(ModelError::Cancelled));
}

#[test]
fn wrong_lengths_nan_and_oversized_settings_are_typed_errors() {
    let fx = fixture();
    let mut ws = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let cancel = AtomicBool::new(false);
    let s = fx.settings(true);
    let short = vec![0.0; 3];
    let inp = PlanInputs {
        task: &short,
        ..fx.plan_inputs()
    };
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &inp,
        &NoiseSource::Seeded(1),
        &s,
        &cancel,
    );
    assert!(
        matches!(r, Err(ModelError::InputLength { what: "task", .. })),
        "{r:?}"
    );

    let mut bad = fx.inputs["history_actions"].data.clone();
    bad[5] = f32::NAN;
    let inp = PlanInputs {
        history_actions: &bad,
        ..fx.plan_inputs()
    };
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &inp,
        &NoiseSource::Seeded(1),
        &s,
        &cancel,
    );
    assert_eq!(
        r,
        Err(ModelError::NonFinite {
            what: "history_actions",
            index: 5
        })
    );

    let big = PlanSettings {
        batch: fx.batch + 1,
        ..s
    };
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &fx.plan_inputs(),
        &NoiseSource::Seeded(1),
        &big,
        &cancel,
    );
    assert!(
        matches!(r, Err(ModelError::Setting { what: "batch", .. })),
        "{r:?}"
    );

    let unc = PlanSettings {
        use_kv_cache: false,
        ..s
    };
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &fx.plan_inputs(),
        &NoiseSource::Seeded(1),
        &unc,
        &cancel,
    );
    assert!(
        matches!(r, Err(ModelError::Setting { .. })),
        "cached-only workspace refuses the uncached path"
    );
}

/// Everything a decision exposes, as raw bits (so NaN and −0 compare exactly too).
fn bits(r: &(usize, Vec<f32>, Vec<f32>, Vec<f32>), ws: &Workspace) -> (usize, Vec<Vec<u32>>) {
    let to_bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    (
        r.0,
        vec![
            to_bits(&r.1),
            to_bits(&r.2),
            to_bits(&r.3),
            to_bits(ws.rewards()),
            to_bits(ws.values()),
        ],
    )
}

#[test]
fn decisions_are_bit_identical_at_one_two_and_four_threads() {
    let fx = fixture();
    let na = fx.model.cfg.n_actions;
    // B 3, h 2: tiles, attention tasks and candidates divide unevenly among 2 and 4 threads.
    let (b, h) = (3, 2);
    let acts = actions(b, h, na);
    let inp = PlanInputs {
        candidate_actions: &acts,
        ..fx.plan_inputs()
    };
    let mut ws = Workspace::new(&fx.model, b, h);
    let base = PlanSettings {
        batch: b,
        horizon_frames: h,
        ..fx.settings(true)
    };
    let reference = {
        let r = run(&fx, &mut ws, &inp, NoiseSource::Seeded(11), &base);
        bits(&r, &ws)
    };
    for threads in [2, 4, 1, 0] {
        let s = PlanSettings { threads, ..base };
        let r = run(&fx, &mut ws, &inp, NoiseSource::Seeded(11), &s);
        assert_eq!(bits(&r, &ws), reference, "threads = {threads}");
    }
    // The candidates really differ, so equal bits are not a degenerate constant.
    let adv = ws.advantages();
    assert!(adv[0] != adv[1] || adv[1] != adv[2]);
}

#[test]
fn threads_zero_means_one_per_core() {
    let fx = fixture();
    let mut ws = Workspace::new(&fx.model, 1, 1);
    ws.set_threads(0);
    let cores = std::thread::available_parallelism().unwrap().get();
    assert_eq!(ws.threads(), cores);
    ws.set_threads(3);
    assert_eq!(ws.threads(), 3);
}

#[test]
fn the_portable_avx2_and_avx512_kernels_give_the_same_decision() {
    use weaver_model::simd::{cap_level, detected, Level};
    let fx = fixture();
    let mut ws = Workspace::new(&fx.model, fx.batch, fx.horizon);
    let s = PlanSettings {
        threads: 2,
        ..fx.settings(true)
    };
    let mut decisions = Vec::new();
    for level in [Level::Portable, Level::Avx2, Level::Avx512] {
        if level > detected() {
            eprintln!("{level:?} not on this CPU: not compared");
            continue;
        }
        cap_level(level);
        let d = run(&fx, &mut ws, &fx.plan_inputs(), NoiseSource::Seeded(5), &s);
        decisions.push((level, bits(&d, &ws)));
    }
    cap_level(Level::Avx512);
    let (_, portable) = &decisions[0];
    for (level, d) in &decisions[1..] {
        assert_eq!(d, portable, "{level:?} differs from the portable path");
    }
}

#[test]
fn imagining_in_groups_scores_each_candidate_exactly_as_one_batch_does() {
    let fx = fixture();
    let na = fx.model.cfg.n_actions;
    let (b, h) = (5, 2);
    let acts = actions(b, h, na);
    let inp = PlanInputs {
        candidate_actions: &acts,
        ..fx.plan_inputs()
    };
    let mut ws = Workspace::new(&fx.model, b, h);
    let s = PlanSettings {
        batch: b,
        horizon_frames: h,
        threads: 2,
        ..fx.settings(true)
    };
    let cancel = AtomicBool::new(false);
    let noise = NoiseSource::Seeded(21);
    let whole = imagine_and_score(&fx.model, &mut ws, &inp, &noise, &s, &cancel).unwrap();
    let whole_adv = ws.advantages().to_vec();
    let whole_lat = ws.rollout_latents().to_vec();
    for group in [1, 2, 3] {
        let mut seen = Vec::new();
        let r = imagine_in_groups(
            &fx.model,
            &mut ws,
            &inp,
            &noise,
            &s,
            group,
            &cancel,
            &mut |n| {
                seen.push(n);
                GroupControl::Continue
            },
        )
        .unwrap();
        assert_eq!((r.best, r.scored), (whole.best, b), "group {group}");
        assert_eq!(ws.advantages(), &whole_adv[..], "group {group}");
        assert_eq!(ws.rollout_latents(), &whole_lat[..], "group {group}");
        let mut want = vec![0];
        want.extend((1..).map(|k| k * group).take_while(|&n| n < b));
        assert_eq!(seen, want, "group {group}: after_group calls");
    }
    // Stopping after the first group publishes the best of the two scored, same numbers.
    let r = imagine_in_groups(&fx.model, &mut ws, &inp, &noise, &s, 2, &cancel, &mut |n| {
        if n == 0 {
            GroupControl::Continue
        } else {
            GroupControl::Stop
        }
    })
    .unwrap();
    assert_eq!(r.scored, 2);
    assert_eq!(ws.advantages(), &whole_adv[..2]);
    let best_of_two = if whole_adv[1] > whole_adv[0] { 1 } else { 0 };
    assert_eq!(r.best, best_of_two);
}

#[test]
fn model_and_workspace_can_move_to_the_compute_thread() {
    fn assert_send<T: Send>() {}
    fn assert_sync<T: Sync>() {}
    assert_send::<weaver_model::WeaverModel>();
    assert_sync::<weaver_model::WeaverModel>();
    assert_send::<Workspace>();
}

/// Per-candidate last history actions (the training action slots): the batched call shares the
/// prefix up to the newest frame and runs that frame once per candidate, and must give every
/// candidate exactly what a batch-1 call with that candidate's history gives (the old path),
/// in any group size; the uncached oracle agrees.
#[test]
fn per_candidate_last_history_actions_match_one_call_per_candidate() {
    let fx = fixture();
    let c = &fx.model.cfg;
    let (na, nh, kpf, ns) = (c.n_actions, c.n_history, c.latent_per_frame(), c.n_states);
    let (b, h) = (3, 2);
    let t = nh + h;
    let acts = actions(b, h, na);
    let last: Vec<f32> = (0..b * na)
        .map(|i| ((i * 13 % 7) as f32 - 3.0) * 0.2)
        .collect();
    let shared = fx.plan_inputs();
    let inp = PlanInputs {
        candidate_actions: &acts,
        last_history_actions: Some(&last),
        ..shared
    };
    let mut ws = Workspace::with_uncached(&fx.model, b, h).with_candidate_tails(&fx.model);
    let s = PlanSettings {
        batch: b,
        horizon_frames: h,
        threads: 2,
        ..fx.settings(true)
    };
    let batched = run(&fx, &mut ws, &inp, NoiseSource::Seeded(5), &s);
    let (rewards, values) = (ws.rewards().to_vec(), ws.values().to_vec());

    // The seeded call's x₀, per candidate and future frame: latents, then the state.
    let (mut noise_lat, mut noise_st) = (vec![0.0f32; b * t * kpf], vec![0.0f32; b * t * ns]);
    let mut rng = GaussianRng::new(5);
    for bi in 0..b {
        for i in nh..t {
            let f = bi * t + i;
            rng.fill(&mut noise_lat[f * kpf..(f + 1) * kpf]);
            rng.fill(&mut noise_st[f * ns..(f + 1) * ns]);
        }
    }
    let mut one_ws = Workspace::new(&fx.model, 1, h);
    let to_bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    for bi in 0..b {
        let mut history = shared.history_actions.to_vec();
        history[(nh - 1) * na..].copy_from_slice(&last[bi * na..(bi + 1) * na]);
        let one_inp = PlanInputs {
            history_actions: &history,
            candidate_actions: &acts[bi * h * na..(bi + 1) * h * na],
            ..shared
        };
        let noise = NoiseSource::Explicit {
            latents: &noise_lat[bi * t * kpf..(bi + 1) * t * kpf],
            states: &noise_st[bi * t * ns..(bi + 1) * t * ns],
        };
        let one = run(
            &fx,
            &mut one_ws,
            &one_inp,
            noise,
            &PlanSettings { batch: 1, ..s },
        );
        assert_eq!(
            to_bits(&one.1),
            to_bits(&batched.1[bi * t * kpf..(bi + 1) * t * kpf]),
            "candidate {bi}: latents"
        );
        assert_eq!(
            to_bits(&one.2),
            to_bits(&batched.2[bi * t * ns..(bi + 1) * t * ns]),
            "candidate {bi}: states"
        );
        assert_eq!(
            one.3[0].to_bits(),
            batched.3[bi].to_bits(),
            "candidate {bi}"
        );
        assert_eq!(
            to_bits(one_ws.rewards()),
            to_bits(&rewards[bi * t..(bi + 1) * t])
        );
        assert_eq!(
            to_bits(one_ws.values()),
            to_bits(&values[bi * t..(bi + 1) * t])
        );
    }
    // The last history action matters (else the equalities above prove nothing about it).
    let without = run(
        &fx,
        &mut ws,
        &PlanInputs {
            last_history_actions: None,
            ..inp
        },
        NoiseSource::Seeded(5),
        &s,
    );
    assert_ne!(to_bits(&without.3), to_bits(&batched.3));

    let cancel = AtomicBool::new(false);
    // A workspace sized without the candidate tails refuses the call with a typed error.
    let mut plain = Workspace::new(&fx.model, b, h);
    let r = imagine_and_score(
        &fx.model,
        &mut plain,
        &inp,
        &NoiseSource::Seeded(5),
        &s,
        &cancel,
    );
    assert!(
        matches!(r, Err(ModelError::Setting { what, .. }) if what.starts_with("last_history_actions")),
        "{r:?}"
    );
    // A row short, or a non-finite action: typed errors before any pass runs.
    let short = &last[..(b - 1) * na];
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &PlanInputs {
            last_history_actions: Some(short),
            ..inp
        },
        &NoiseSource::Seeded(5),
        &s,
        &cancel,
    );
    assert!(
        matches!(
            r,
            Err(ModelError::InputLength {
                what: "last_history_actions",
                ..
            })
        ),
        "{r:?}"
    );
    let mut nan = last.clone();
    nan[na + 2] = f32::NAN;
    let r = imagine_and_score(
        &fx.model,
        &mut ws,
        &PlanInputs {
            last_history_actions: Some(&nan),
            ..inp
        },
        &NoiseSource::Seeded(5),
        &s,
        &cancel,
    );
    assert_eq!(
        r.map(|_| ()),
        Err(ModelError::NonFinite {
            what: "last_history_actions",
            index: na + 2
        })
    );
    for group in [1, 2] {
        imagine_in_groups(
            &fx.model,
            &mut ws,
            &inp,
            &NoiseSource::Seeded(5),
            &s,
            group,
            &cancel,
            &mut |_| GroupControl::Continue,
        )
        .unwrap();
        assert_eq!(
            to_bits(ws.advantages()),
            to_bits(&batched.3),
            "group {group}"
        );
    }
    let uncached = run(
        &fx,
        &mut ws,
        &inp,
        NoiseSource::Seeded(5),
        &PlanSettings {
            use_kv_cache: false,
            ..s
        },
    );
    let d = max_abs_diff(&uncached.1, &batched.1).max(max_abs_diff(&uncached.3, &batched.3));
    assert!(d <= 1e-5, "cached vs uncached {d}");
}
