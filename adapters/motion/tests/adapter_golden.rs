//! The action adapter against the reference: the fixture's 16 golden cases and the §7.3 vector.

mod common;

use std::path::PathBuf;

use weaver_motion::adapter::{
    ActionAdapter, AdapterBounds, AdapterError, AdapterMlp, AdapterOutput, ChunkView, NormStats,
    RawState, CHUNK_STEPS,
};
use weaver_motion::golden::{check_adapter_fixture, NORMALISED_TOLERANCE, PREDICTION_TOLERANCE};

fn weights() -> PathBuf {
    common::adapter_weights()
}

#[test]
fn fixture_matches_reference_within_tolerance() {
    let report = check_adapter_fixture(&common::adapter_fixture_dir(), &weights()).unwrap();
    println!("{report:?}");
    assert_eq!(report.cases, 16);
    assert!(
        report.future_joints_max_abs <= PREDICTION_TOLERANCE,
        "{report:?}"
    );
    assert!(
        report.future_gripper_max_abs <= PREDICTION_TOLERANCE,
        "{report:?}"
    );
    assert!(
        report.wm_actions_norm_max_abs <= NORMALISED_TOLERANCE,
        "{report:?}"
    );
    assert!(
        report.wm_states_norm_max_abs <= NORMALISED_TOLERANCE,
        "{report:?}"
    );
    assert!(report.passed());
}

/// `weaver-inference.md` §7.3: identity WM normalisation, 5-decimal reference values.
#[test]
fn reference_doc_golden_vector() {
    let mlp = AdapterMlp::load(&weights()).unwrap();
    let mut adapter =
        ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let state = RawState {
        q_rad: [
            0.0933692,
            0.07232527,
            -0.03192432,
            -2.17384338,
            -0.01927867,
            2.26411851,
            0.07160476,
        ],
        gripper: 0.1,
    };
    let mut chunk = [0.0f32; CHUNK_STEPS * 8];
    for k in 0..CHUNK_STEPS {
        chunk[k * 8] = 0.3;
        chunk[k * 8 + 3] = -0.2;
        chunk[k * 8 + 7] = if k < 8 { 0.0 } else { 0.9 };
    }
    let mut out = AdapterOutput::default();
    adapter
        .convert(
            ChunkView::new(&chunk, 1, CHUNK_STEPS, CHUNK_STEPS).unwrap(),
            &[state],
            &mut out,
        )
        .unwrap();
    let s1 = [
        0.11564, 0.07871, -0.03172, -2.19279, -0.02277, 2.27266, 0.07327, 0.07996,
    ];
    let s3 = [
        0.17061, 0.08300, -0.03917, -2.23979, -0.01995, 2.27276, 0.06659, 0.04590,
    ];
    let s5 = [
        0.22615, 0.08007, -0.04137, -2.28004, -0.01637, 2.27162, 0.07053, 0.40313,
    ];
    let a1 = [
        0.02227, 0.00638, 0.00020, -0.01895, -0.00349, 0.00855, 0.00166, -0.02004,
    ];
    let a5 = [
        0.02781, -0.00093, -0.00179, -0.02060, 0.00596, -0.00071, 0.00147, 0.19579,
    ];
    let states = out.candidate_states_norm(0);
    let actions = out.candidate_actions_norm(0);
    // 5-decimal rounding plus f32 storage of the normalised outputs.
    let tol = 5e-6 + 1e-6;
    for (frame, expected) in [(0, s1), (2, s3), (4, s5)] {
        for c in 0..8 {
            let got = states[frame * 8 + c] as f64;
            assert!(
                (got - expected[c]).abs() <= tol,
                "s{} [{c}]: {got} vs {}",
                frame + 1,
                expected[c]
            );
        }
    }
    for (frame, expected) in [(0, a1), (4, a5)] {
        for c in 0..8 {
            let got = actions[frame * 8 + c] as f64;
            assert!(
                (got - expected[c]).abs() <= tol,
                "a{} [{c}]: {got} vs {}",
                frame + 1,
                expected[c]
            );
        }
    }
}

#[test]
fn short_chunk_is_padded_with_its_last_step() {
    let mlp = AdapterMlp::load(&weights()).unwrap();
    let mut adapter =
        ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let state = RawState {
        q_rad: [0.0, 0.0, 0.0, -2.0, 0.0, 2.0, 0.0],
        gripper: 0.5,
    };
    let mut full = [0.0f32; CHUNK_STEPS * 8];
    let row = [0.1f32, -0.2, 0.3, 0.0, 0.5, -0.1, 0.2, 1.0];
    for k in 0..CHUNK_STEPS {
        full[k * 8..k * 8 + 8].copy_from_slice(&row);
    }
    let (mut a, mut b) = (AdapterOutput::default(), AdapterOutput::default());
    adapter
        .convert(
            ChunkView::new(&full, 1, CHUNK_STEPS, CHUNK_STEPS).unwrap(),
            &[state],
            &mut a,
        )
        .unwrap();
    adapter
        .convert(
            ChunkView::new(&full[..8 * 4], 1, 4, 4).unwrap(),
            &[state],
            &mut b,
        )
        .unwrap();
    assert_eq!(a.future_joints_rad, b.future_joints_rad);
}

#[test]
fn malformed_weights_and_norm_stats_give_typed_errors() {
    let dir = std::env::temp_dir().join(format!("adapters_bad_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let garbage = dir.join("garbage.safetensors");
    std::fs::write(
        &garbage,
        b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}......",
    )
    .unwrap();
    assert!(matches!(
        AdapterMlp::load(&garbage),
        Err(AdapterError::MalformedWeights { .. })
    ));
    assert!(matches!(
        AdapterMlp::load(&dir.join("absent.pth")),
        Err(AdapterError::Io { .. })
    ));

    // A valid safetensors file lacking the last layer.
    let header = br#"{"net.0.weight":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header);
    bytes.extend_from_slice(&1.0f32.to_le_bytes());
    let partial = dir.join("partial.safetensors");
    std::fs::write(&partial, &bytes).unwrap();
    match AdapterMlp::load(&partial) {
        Err(AdapterError::TensorShape {
            name: "net.0.weight",
            expected,
            found,
        }) => {
            assert_eq!(expected, vec![512, 128]);
            assert_eq!(found, vec![1]);
        }
        other => panic!("expected shape error, got {other:?}"),
    }

    for (text, needle) in [
        ("{}", "norm_stats"),
        (
            r#"{"norm_stats":{"state":{"mean":[0,0],"std":[1,1]}}}"#,
            "norm_stats.state.mean",
        ),
        ("[1,", "not JSON"),
    ] {
        let path = dir.join("norm.json");
        std::fs::write(&path, text).unwrap();
        match NormStats::from_json_file(&path) {
            Err(AdapterError::MalformedNormStats { reason, .. }) => {
                assert!(reason.contains(needle), "{reason}")
            }
            other => panic!("expected norm stats error for {text}, got {other:?}"),
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn non_finite_input_is_rejected() {
    let mlp = AdapterMlp::load(&weights()).unwrap();
    let mut adapter =
        ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let mut chunk = [0.0f32; CHUNK_STEPS * 8];
    chunk[17] = f32::NAN;
    let state = RawState {
        q_rad: [0.0; 7],
        gripper: 0.0,
    };
    let mut out = AdapterOutput::default();
    let err = adapter
        .convert(
            ChunkView::new(&chunk, 1, CHUNK_STEPS, CHUNK_STEPS).unwrap(),
            &[state],
            &mut out,
        )
        .unwrap_err();
    assert!(
        matches!(
            err,
            AdapterError::NonFiniteInput {
                field: "chunks",
                index: 17
            }
        ),
        "{err:?}"
    );
}

/// A converted safetensors file (same tensors, same names) gives bit-identical results.
#[test]
fn converted_safetensors_weights_match_the_torch_checkpoint() {
    let mut archive = weaver_checkpoint::TorchArchive::open(weights()).unwrap();
    let tensors = archive.state_dict(&[]).unwrap();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(name, t)| {
            let view = safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                t.shape.clone(),
                &t.data,
            )
            .unwrap();
            (name.clone(), view)
        })
        .collect();
    let bytes = safetensors::tensor::serialize(views, None).unwrap();
    let path = std::env::temp_dir().join(format!("adapter_{}.safetensors", std::process::id()));
    std::fs::write(&path, bytes).unwrap();
    let from_torch = AdapterMlp::load(&weights()).unwrap();
    let from_st = AdapterMlp::load(&path).unwrap();
    std::fs::remove_file(&path).ok();
    let state = RawState {
        q_rad: [0.3, -0.2, 0.1, -2.2, 0.4, 2.1, -0.3],
        gripper: 0.7,
    };
    let chunk: Vec<f32> = (0..CHUNK_STEPS * 8)
        .map(|i| ((i * 37 % 17) as f32 / 8.0) - 1.0)
        .collect();
    let run = |mlp: AdapterMlp| {
        let mut a =
            ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
        let mut out = AdapterOutput::default();
        a.convert(
            ChunkView::new(&chunk, 1, CHUNK_STEPS, CHUNK_STEPS).unwrap(),
            &[state],
            &mut out,
        )
        .unwrap();
        out.future_joints_rad
    };
    assert_eq!(run(from_torch), run(from_st));
}

/// The check is not vacuous: norm stats that differ from the reference's fail it.
#[test]
fn fixture_check_detects_wrong_norm_stats() {
    let src = common::adapter_fixture_dir();
    let dir = std::env::temp_dir().join(format!("adapter_fixture_bad_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(
        src.join("adapter_golden.safetensors"),
        dir.join("adapter_golden.safetensors"),
    )
    .unwrap();
    let mut norm = NormStats::from_json_file(&src.join("norm_stats_relabel.json")).unwrap();
    norm.action_mean[2] += 0.01;
    let json = format!(
        r#"{{"norm_stats":{{"state":{{"mean":{:?},"std":{:?}}},"actions":{{"mean":{:?},"std":{:?}}}}}}}"#,
        norm.state_mean, norm.state_std, norm.action_mean, norm.action_std
    );
    std::fs::write(dir.join("norm_stats_relabel.json"), json).unwrap();
    let report = check_adapter_fixture(&dir, &weights()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        report.wm_actions_norm_max_abs > NORMALISED_TOLERANCE,
        "{report:?}"
    );
    assert!(
        report.future_joints_max_abs <= PREDICTION_TOLERANCE,
        "predictions do not use them"
    );
    assert!(!report.passed());
}

/// NaN is not "within tolerance": a fixture (or an output) with a NaN fails the check. A fold with
/// `f64::max` drops NaN and used to pass this.
#[test]
fn fixture_check_fails_on_a_nan() {
    let src = common::adapter_fixture_dir();
    let bytes = std::fs::read(src.join("adapter_golden.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    for poisoned in ["future_joints", "wm_actions_norm"] {
        let mut owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .map(|(name, t)| (name, t.dtype(), t.shape().to_vec(), t.data().to_vec()))
            .collect();
        let (_, _, _, data) = owned.iter_mut().find(|t| t.0 == poisoned).unwrap();
        data[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
            .iter()
            .map(|(name, dtype, shape, data)| {
                let view =
                    safetensors::tensor::TensorView::new(*dtype, shape.clone(), data).unwrap();
                (name.clone(), view)
            })
            .collect();
        let dir = std::env::temp_dir().join(format!(
            "adapter_fixture_nan_{poisoned}_{}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("adapter_golden.safetensors"),
            safetensors::tensor::serialize(views, None).unwrap(),
        )
        .unwrap();
        std::fs::copy(
            src.join("norm_stats_relabel.json"),
            dir.join("norm_stats_relabel.json"),
        )
        .unwrap();
        let report = check_adapter_fixture(&dir, &weights()).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        assert!(!report.passed(), "NaN in {poisoned} passed: {report:?}");
    }
}
