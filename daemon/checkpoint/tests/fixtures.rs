//! Converting the reference fixtures must reproduce, bit for bit, the safetensors files the
//! reference implementation exported by name (model.safetensors / ema.safetensors).

mod common;

use std::path::Path;

use common::writer::{pickle, repack};
use safetensors::SafeTensors;
use weaver_checkpoint::config::ReferenceConfig;
use weaver_checkpoint::convert::{
    convert_archive, convert_file, ConvertOptions, OutDType, SourceKind,
};
use weaver_checkpoint::{DType, TorchArchive, Value};

const F32: ConvertOptions = ConvertOptions {
    ema: false,
    dtype: OutDType::F32,
};
const EMA: ConvertOptions = ConvertOptions {
    ema: true,
    dtype: OutDType::F32,
};

/// Asserts the conversion holds exactly the tensors of `expected` (names, shapes, dtype, bytes).
fn assert_same_tensors(conv: &[(String, weaver_checkpoint::Tensor)], expected: &Path) {
    let bytes = std::fs::read(expected).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut want: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    want.sort();
    let mut got: Vec<String> = conv.iter().map(|(n, _)| n.clone()).collect();
    got.sort();
    assert_eq!(got, want, "tensor names differ from {}", expected.display());
    for (name, t) in conv {
        let e = st.tensor(name).unwrap();
        assert_eq!(e.dtype(), safetensors::Dtype::F32, "{name}");
        assert_eq!(t.dtype, DType::F32, "{name}");
        assert_eq!(t.shape, e.shape(), "{name} shape");
        assert!(
            t.data == e.data(),
            "{name}: bytes differ from {}",
            expected.display()
        );
    }
}

#[test]
fn checkpoint_converts_to_model_safetensors_exactly() {
    for fx in ["weaver-tiny-steer", "weaver-tiny-pyramid"] {
        let dir = common::fixture(fx);
        let conv = convert_file(&dir.join("checkpoint.pt"), &F32).unwrap();
        assert_eq!(conv.kind, SourceKind::TrainingCheckpoint);
        assert_same_tensors(&conv.tensors, &dir.join("model.safetensors"));
        // The one buffer in the fixture's state dict is derived by the model, never converted.
        assert_eq!(conv.dropped, vec!["wm._base_rope_ids".to_string()]);
    }
}

#[test]
fn checkpoint_with_ema_converts_to_ema_safetensors_exactly() {
    for fx in ["weaver-tiny-steer", "weaver-tiny-pyramid"] {
        let dir = common::fixture(fx);
        let conv = convert_file(&dir.join("checkpoint.pt"), &EMA).unwrap();
        assert!(conv.used_ema);
        assert_same_tensors(&conv.tensors, &dir.join("ema.safetensors"));
    }
}

#[test]
fn embedded_config_matches_the_fixture_metadata() {
    let dir = common::fixture("weaver-tiny-steer");
    let conv = convert_file(&dir.join("checkpoint.pt"), &F32).unwrap();
    let ours = conv.metadata().unwrap();
    let bytes = std::fs::read(dir.join("model.safetensors")).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let theirs = meta.metadata().as_ref().unwrap();
    assert_eq!(ours.get("config"), theirs.get("config"));
    assert_eq!(ours.get("format"), theirs.get("format"));
}

#[test]
fn written_file_round_trips_and_bf16_rounds_each_value() {
    let dir = common::fixture("weaver-tiny-pyramid");
    let out = std::env::temp_dir().join(format!(
        "weaver-ckpt-test-{}.safetensors",
        std::process::id()
    ));
    let conv = convert_file(
        &dir.join("checkpoint.pt"),
        &ConvertOptions {
            ema: false,
            dtype: OutDType::BF16,
        },
    )
    .unwrap();
    conv.write_safetensors(&out).unwrap();
    let written = std::fs::read(&out).unwrap();
    std::fs::remove_file(&out).ok();
    let st = SafeTensors::deserialize(&written).unwrap();
    let model = std::fs::read(dir.join("model.safetensors")).unwrap();
    let model = SafeTensors::deserialize(&model).unwrap();
    assert_eq!(st.len(), model.len());
    let w = st.tensor("wm.ln_f.weight").unwrap();
    assert_eq!(w.dtype(), safetensors::Dtype::BF16);
    let f = model.tensor("wm.ln_f.weight").unwrap();
    for (b, f) in w.data().chunks_exact(2).zip(f.data().chunks_exact(4)) {
        let bf = f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16);
        let fv = f32::from_le_bytes([f[0], f[1], f[2], f[3]]);
        // Must be the nearer of the two bf16 values bracketing the f32 (truncated and next up).
        let down = f32::from_bits(fv.to_bits() & 0xFFFF_0000);
        let up = f32::from_bits((fv.to_bits() & 0xFFFF_0000) + 0x1_0000);
        let best = (down - fv).abs().min((up - fv).abs());
        assert!(bf == down || bf == up, "{bf} does not bracket {fv}");
        assert!(
            (bf - fv).abs() <= best,
            "{bf} is not the nearest bf16 to {fv}"
        );
    }
}

#[test]
fn checkpoint_object_tree_exposes_training_state() {
    let mut ar =
        TorchArchive::open(common::fixture("weaver-tiny-steer").join("checkpoint.pt")).unwrap();
    assert_eq!(ar.archive_name(), "checkpoint");
    let root = ar.root();
    assert_eq!(root.get("step").and_then(|v| v.as_int()), Some(0));
    let ema = root.get("ema").unwrap();
    assert_eq!(ema.get("decay").and_then(|v| v.as_float()), Some(0.9999));
    assert_eq!(
        ema.get("update_after_step").and_then(|v| v.as_int()),
        Some(100)
    );
    assert_eq!(
        ema.get("use_ema_warmup").and_then(|v| v.as_bool()),
        Some(true)
    );
    assert_eq!(
        root.get("optimizer")
            .and_then(|v| v.as_dict())
            .map(|d| d.len()),
        Some(0)
    );
    let shadow = ar.tensor_list(&["ema", "shadow_params"]).unwrap();
    assert_eq!(shadow.len(), 181);
    assert_eq!(shadow[0].shape, vec![1, 1, 64]);
    let rope = ar
        .state_dict_filtered(&["model"], |n| n == "wm._base_rope_ids")
        .unwrap();
    assert_eq!(rope[0].1.dtype, DType::I64);
    // [0..60) for each of the two views (reference §10.3: ids restart per view).
    let ids: Vec<i64> = rope[0]
        .1
        .data
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let want: Vec<i64> = (0..60).chain(0..60).collect();
    assert_eq!(ids, want);
}

/// The released checkpoints also carry the frozen encoders, more buffers, a DDP `module.` prefix
/// and a filled AdamW state; none of that may change the converted tensors.
#[test]
fn full_checkpoint_layout_converts_to_the_same_tensors() {
    let dir = common::fixture("weaver-tiny-steer");
    let src = std::fs::read(dir.join("checkpoint.pt")).unwrap();
    let ar = TorchArchive::from_bytes(src.clone()).unwrap();
    let mut root = ar.root().clone();
    let Value::Dict(top) = &mut root else {
        panic!()
    };
    let model = &mut top
        .iter_mut()
        .find(|(k, _)| k.as_str() == Some("model"))
        .unwrap()
        .1;
    let Value::Dict(entries) = model else {
        panic!()
    };
    let f32_ref = entries[0].1.clone(); // wm.mask_token's storage
    let i64_ref = entries[1].1.clone(); // wm._base_rope_ids' storage
    for (k, _) in entries.iter_mut() {
        if let Value::Str(n) = k {
            *n = format!("module.{n}");
        }
    }
    let s = |x: &str| Value::Str(x.into());
    entries.insert(0, (s("im_encoder.mean"), f32_ref.clone()));
    entries.insert(
        1,
        (s("im_encoder.vae.encoder.conv_in.weight"), f32_ref.clone()),
    );
    entries.insert(
        2,
        (
            s("task_encoder.text_encoder.text_model.embeddings.position_ids"),
            i64_ref.clone(),
        ),
    );
    entries.push((
        s("module.wm.self_attn_blocks.0.blocks.1._temporal_ids"),
        i64_ref,
    ));
    let adam = Value::Dict(vec![
        (
            s("state"),
            Value::Dict(vec![(
                Value::Int(0),
                Value::Dict(vec![(s("step"), f32_ref.clone()), (s("exp_avg"), f32_ref)]),
            )]),
        ),
        (
            s("param_groups"),
            Value::List(vec![Value::Dict(vec![
                (s("lr"), Value::Float(1e-4)),
                (
                    s("betas"),
                    Value::Tuple(vec![Value::Float(0.9), Value::Float(0.999)]),
                ),
                (s("foreach"), Value::None),
                (s("params"), Value::List((0..181).map(Value::Int).collect())),
            ])]),
        ),
    ]);
    top.iter_mut()
        .find(|(k, _)| k.as_str() == Some("optimizer"))
        .unwrap()
        .1 = adam;
    let pkl = pickle(&root);
    let bytes = repack(&src, |n, b| {
        Some(if n.ends_with("data.pkl") {
            pkl.clone()
        } else {
            b
        })
    });
    let cfg = ReferenceConfig::load(&dir.join("config.yaml")).unwrap();
    for (opts, want) in [(F32, "model.safetensors"), (EMA, "ema.safetensors")] {
        let mut ar = TorchArchive::from_bytes(bytes.clone()).unwrap();
        let conv = convert_archive(&mut ar, Some(cfg.clone()), &opts).unwrap();
        assert_same_tensors(&conv.tensors, &dir.join(want));
        assert_eq!(conv.dropped.len(), 5, "{:?}", conv.dropped);
        assert!(
            conv.summary().contains("im_encoder (2), task_encoder (1)"),
            "{}",
            conv.summary()
        );
    }
}
