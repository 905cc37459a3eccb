//! `PlanLayout::check` at each boundary: the last valid value passes, one step beyond fails and the
//! error names the field. Every planner buffer is sized from a checked layout, so a boundary that
//! slips lets a configuration through that overruns a wire capacity.

use shm_types::limits::{
    MAX_CANDIDATES, MAX_LATENT_ELEMENTS_PER_VIEW, MAX_TASK_EMBEDDING, MAX_VIEWS,
};
use weaver_decision::layout::{PlanLayout, ADAPTER_FRAMES, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};

/// The tiny model's layout (`tools/assets/weaver-tiny-steer/config.yaml`).
fn tiny() -> PlanLayout {
    PlanLayout {
        views: 2,
        tokens_per_view: 60,
        features_per_token: 256,
        memory_frames: 6,
        memory_stride: 5,
        history_frames: 2,
        horizon_frames: 3,
        task_dim: 32,
        max_candidates: 8,
    }
}

fn assert_refused(layout: PlanLayout, names: &str) {
    let err = layout
        .check()
        .expect_err(&format!("{names} out of range passed: {layout:?}"));
    assert!(err.contains(names), "error should name {names}: {err}");
}

#[test]
fn the_tiny_layout_passes() {
    assert_eq!(tiny().check(), Ok(()));
}

#[test]
fn each_field_passes_at_its_limits_and_fails_one_beyond() {
    // (field name in the error, set to a value, valid?)
    type Edit = fn(&mut PlanLayout, usize);
    let cases: [(&str, Edit, usize, usize); 7] = [
        ("views", |l, v| l.views = v, 1, MAX_VIEWS),
        (
            "history_frames",
            |l, v| l.history_frames = v,
            1,
            MAX_HISTORY_FRAMES,
        ),
        (
            "horizon_frames",
            |l, v| l.horizon_frames = v,
            1,
            ADAPTER_FRAMES,
        ),
        ("task_dim", |l, v| l.task_dim = v, 1, MAX_TASK_EMBEDDING),
        (
            "max_candidates",
            |l, v| l.max_candidates = v,
            1,
            MAX_CANDIDATES,
        ),
        (
            "memory frames/stride",
            |l, v| l.memory_frames = v,
            1,
            MAX_MEMORY_FRAMES,
        ),
        (
            "memory frames/stride",
            |l, v| l.memory_stride = v,
            1,
            usize::MAX,
        ),
    ];
    for (name, edit, lo, hi) in cases {
        for ok in [lo, hi] {
            let mut l = tiny();
            edit(&mut l, ok);
            assert_eq!(l.check(), Ok(()), "{name} = {ok} must pass");
        }
        let mut l = tiny();
        edit(&mut l, lo - 1);
        assert_refused(l, name);
        if hi < usize::MAX {
            let mut l = tiny();
            edit(&mut l, hi + 1);
            assert_refused(l, name);
        }
    }
}

#[test]
fn latents_per_view_are_bounded_by_the_product() {
    let name = "tokens_per_view * features_per_token";
    let mut l = tiny();
    (l.tokens_per_view, l.features_per_token) = (MAX_LATENT_ELEMENTS_PER_VIEW, 1);
    assert_eq!(l.check(), Ok(()));
    (l.tokens_per_view, l.features_per_token) = (MAX_LATENT_ELEMENTS_PER_VIEW / 2, 2);
    assert_eq!(l.check(), Ok(()));
    (l.tokens_per_view, l.features_per_token) = (MAX_LATENT_ELEMENTS_PER_VIEW + 1, 1);
    assert_refused(l, name);
    // An empty view is no layout either.
    (l.tokens_per_view, l.features_per_token) = (0, 256);
    assert_refused(l, name);
    (l.tokens_per_view, l.features_per_token) = (60, 0);
    assert_refused(l, name);
    // A product that overflows usize is out of range, not a wrapped small number.
    (l.tokens_per_view, l.features_per_token) = (usize::MAX / 2 + 1, 2);
    assert_refused(l, name);
    // One element over, split across both factors (60 × 256 = 15 360 is the tiny layout).
    (l.tokens_per_view, l.features_per_token) = (61, 256);
    assert_refused(l, name);
}
