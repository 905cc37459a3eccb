//! A checkpoint of a model without memory (`n_memory_frames: 0`): the reference then builds no
//! `wm.mem_inp_prj` projectors, so they are absent from the state dict and from the EMA list, and
//! the parameter order (which pairs the unnamed EMA tensors with names) must skip them. Built from
//! the steer fixture's `checkpoint.pt` in the reference format (torch zip, same pickle layout) with
//! exactly those parameters removed, converted through `convert_file` as `weaver-convert` does.

mod common;

use common::writer::{pickle, repack};
use weaver_checkpoint::config::ReferenceConfig;
use weaver_checkpoint::convert::{convert_file, ConvertOptions, OutDType};
use weaver_checkpoint::{TorchArchive, Value};

const EMA: ConvertOptions = ConvertOptions {
    ema: true,
    dtype: OutDType::F32,
};

fn entries_mut(v: &mut Value) -> &mut Vec<(Value, Value)> {
    let Value::Dict(d) = v else {
        panic!("not a dict")
    };
    d
}

fn get_mut<'a>(v: &'a mut Value, key: &str) -> &'a mut Value {
    &mut entries_mut(v)
        .iter_mut()
        .find(|(k, _)| k.as_str() == Some(key))
        .unwrap_or_else(|| panic!("no {key}"))
        .1
}

#[test]
fn a_checkpoint_without_memory_converts_with_its_ema_paired_by_the_real_order() {
    let src = common::fixture("weaver-tiny-steer");
    let ck = std::fs::read(src.join("checkpoint.pt")).unwrap();
    let reference = convert_file(&src.join("checkpoint.pt"), &EMA).unwrap();

    // EMA list positions of the memory projectors: their places in `parameters()` order.
    let ar = TorchArchive::from_bytes(ck.clone()).unwrap();
    let mut root = ar.root().clone();
    let arch = ReferenceConfig::load(&src.join("config.yaml"))
        .unwrap()
        .arch()
        .unwrap();
    let memory_at: Vec<usize> = arch
        .trainable()
        .unwrap()
        .iter()
        .enumerate()
        .filter(|(_, p)| p.name.starts_with("wm.mem_inp_prj."))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(memory_at.len(), 12, "2 views × 2 + states 4 + actions 4");
    let model = entries_mut(get_mut(&mut root, "model"));
    let before = model.len();
    model.retain(|(k, _)| !k.as_str().is_some_and(|k| k.contains("mem_inp_prj.")));
    assert_eq!(model.len(), before - 12);
    let Value::List(shadow) = get_mut(get_mut(&mut root, "ema"), "shadow_params") else {
        panic!("shadow_params is not a list")
    };
    for &i in memory_at.iter().rev() {
        shadow.remove(i);
    }
    let pkl = pickle(&root);
    let bytes = repack(&ck, |n, b| {
        Some(if n.ends_with("data.pkl") {
            pkl.clone()
        } else {
            b
        })
    });

    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("memoryless-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let yaml = std::fs::read_to_string(src.join("config.yaml")).unwrap();
    assert!(yaml.contains("n_memory_frames: 6"));
    std::fs::write(
        dir.join("config.yaml"),
        yaml.replace("n_memory_frames: 6", "n_memory_frames: 0"),
    )
    .unwrap();
    std::fs::write(dir.join("checkpoint.pt"), bytes).unwrap();
    let conv = convert_file(&dir.join("checkpoint.pt"), &EMA);
    let _ = std::fs::remove_dir_all(&dir);
    let conv = conv.unwrap_or_else(|e| panic!("memory-less checkpoint refused: {e}"));

    // Same tensors minus the projectors, each with the EMA value the full checkpoint gives it:
    // a shifted pairing would hand `wm.out_prj.*` a projector's shadow.
    let expected: Vec<_> = reference
        .tensors
        .iter()
        .filter(|(n, _)| !n.starts_with("wm.mem_inp_prj."))
        .collect();
    assert_eq!(conv.tensors.len(), expected.len());
    for ((name, t), (want_name, want)) in conv.tensors.iter().zip(expected) {
        assert_eq!(name, want_name);
        assert_eq!(t.shape, want.shape, "{name}");
        assert!(
            t.data == want.data,
            "{name}: not the EMA tensor of that name"
        );
    }
}
