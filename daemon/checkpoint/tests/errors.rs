//! Broken inputs, each built from a real file with exactly one defect, must be rejected with the
//! error kind that names that defect.

mod common;

use common::writer::{member, pickle, repack, zip_of};
use weaver_checkpoint::config::ReferenceConfig;
use weaver_checkpoint::convert::{convert_archive, ConvertOptions, OutDType};
use weaver_checkpoint::tensor::{DType, StorageRef, TensorRef};
use weaver_checkpoint::{CheckpointError, TorchArchive, Value};

const EMA: ConvertOptions = ConvertOptions {
    ema: true,
    dtype: OutDType::F32,
};

fn adapter() -> Vec<u8> {
    std::fs::read(common::adapter_pth()).unwrap()
}

fn steer() -> (Vec<u8>, ReferenceConfig) {
    let dir = common::fixture("weaver-tiny-steer");
    let cfg = ReferenceConfig::load(&dir.join("config.yaml")).unwrap();
    (std::fs::read(dir.join("checkpoint.pt")).unwrap(), cfg)
}

/// Unpickles the archive's data.pkl, lets `edit` change the tree, and re-packs it.
fn edit_tree(src: &[u8], pkl_name: &str, edit: impl Fn(&mut Value)) -> Vec<u8> {
    let ar = TorchArchive::from_bytes(src.to_vec()).unwrap();
    let mut root = ar.root().clone();
    edit(&mut root);
    let new_pkl = pickle(&root);
    repack(src, |n, b| {
        Some(if n == pkl_name { new_pkl.clone() } else { b })
    })
}

fn dict_mut<'a>(v: &'a mut Value, key: &str) -> &'a mut Value {
    let Value::Dict(d) = v else {
        panic!("not a dict")
    };
    &mut d
        .iter_mut()
        .find(|(k, _)| k.as_str() == Some(key))
        .unwrap()
        .1
}

fn open_err(bytes: Vec<u8>) -> CheckpointError {
    match TorchArchive::from_bytes(bytes) {
        Ok(_) => panic!("archive unexpectedly opened"),
        Err(e) => e,
    }
}

#[test]
fn truncated_archive_is_a_zip_error() {
    let full = adapter();
    for len in [
        0,
        1,
        21,
        4096,
        full.len() / 2,
        full.len() - 22,
        full.len() - 1,
    ] {
        let e = open_err(full[..len].to_vec());
        assert!(matches!(e, CheckpointError::Zip { .. }), "len {len}: {e}");
    }
}

#[test]
fn legacy_pickle_file_is_rejected_as_not_zip() {
    // torch < 1.6 wrote a bare pickle stream starting with a magic number.
    let e = open_err(b"\x80\x02\x8a\x0al\xfc\x9cF\xf9 j\xa8P\x19.".to_vec());
    assert!(matches!(e, CheckpointError::Zip { .. }));
    assert!(e.to_string().contains("legacy"), "{e}");
}

#[test]
fn missing_data_pkl_is_reported() {
    let bytes = repack(&adapter(), |n, b| (!n.ends_with("data.pkl")).then_some(b));
    assert!(matches!(open_err(bytes), CheckpointError::MissingDataPkl));
}

#[test]
fn storage_shorter_than_its_tensor_is_reported() {
    let bytes = repack(&adapter(), |n, b| {
        Some(if n == "model2_15_14/data/1" {
            b[..1000].to_vec()
        } else {
            b
        })
    });
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    let e = ar.state_dict(&[]).unwrap_err();
    match e {
        CheckpointError::StorageTooShort { key, have, need } => {
            assert_eq!((key.as_str(), have, need), ("1", 1000, 2048));
        }
        other => panic!("wrong error: {other}"),
    }
}

#[test]
fn view_beyond_declared_storage_is_rejected_while_unpickling() {
    // Claim net.0.bias's storage holds 100 elements: its (512,) view no longer fits.
    let bytes = edit_tree(&adapter(), "model2_15_14/data.pkl", |root| {
        let Value::Tensor(t) = dict_mut(root, "net.0.bias") else {
            panic!()
        };
        t.storage.numel = 100;
    });
    let e = open_err(bytes);
    assert!(matches!(e, CheckpointError::BadTensor { .. }), "{e}");
    assert!(e.to_string().contains("100 elements"), "{e}");
}

#[test]
fn unknown_global_is_named_not_called() {
    let pkl = member(&adapter(), "model2_15_14/data.pkl");
    for (module, name) in [("os", "system"), ("builtins", "eval"), ("torch", "load")] {
        let needle = b"collections\nOrderedDict\n";
        let pos = pkl.windows(needle.len()).position(|w| w == needle).unwrap();
        let mut evil = pkl[..pos].to_vec();
        evil.extend_from_slice(format!("{module}\n{name}\n").as_bytes());
        evil.extend_from_slice(&pkl[pos + needle.len()..]);
        let bytes = repack(&adapter(), |n, b| {
            Some(if n.ends_with("data.pkl") {
                evil.clone()
            } else {
                b
            })
        });
        match open_err(bytes) {
            CheckpointError::UnknownGlobal { module: m, name: n } => {
                assert_eq!((m.as_str(), n.as_str()), (module, name))
            }
            other => panic!("wrong error: {other}"),
        }
    }
}

#[test]
fn big_endian_archive_is_refused() {
    let bytes = repack(&adapter(), |n, b| {
        Some(if n.ends_with("/byteorder") {
            b"big".to_vec()
        } else {
            b
        })
    });
    assert!(matches!(open_err(bytes), CheckpointError::ByteOrder(o) if o == "big"));
}

#[test]
fn ema_list_one_short_is_refused() {
    let (ck, cfg) = steer();
    let bytes = edit_tree(&ck, "checkpoint/data.pkl", |root| {
        let Value::List(l) = dict_mut(dict_mut(root, "ema"), "shadow_params") else {
            panic!()
        };
        l.pop();
    });
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    let e = convert_archive(&mut ar, Some(cfg), &EMA).unwrap_err();
    assert!(matches!(e, CheckpointError::EmaMismatch(_)), "{e}");
    assert!(e.to_string().contains("180 shadow tensors"), "{e}");
}

#[test]
fn ema_shape_mismatch_is_refused() {
    let (ck, cfg) = steer();
    // Entries 1 (qkv (192,64)) and 2 (out_proj (64,64)) swapped: same count, wrong shapes.
    let bytes = edit_tree(&ck, "checkpoint/data.pkl", |root| {
        let Value::List(l) = dict_mut(dict_mut(root, "ema"), "shadow_params") else {
            panic!()
        };
        l.swap(1, 2);
    });
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    let e = convert_archive(&mut ar, Some(cfg), &EMA).unwrap_err();
    assert!(matches!(e, CheckpointError::EmaMismatch(_)), "{e}");
    assert!(
        e.to_string()
            .contains("shadow_params[1] has shape [64, 64]"),
        "{e}"
    );
}

#[test]
fn config_that_disagrees_with_the_weights_is_refused() {
    let (ck, cfg) = steer();
    let text = serde_yaml::to_string(&cfg.yaml)
        .unwrap()
        .replace("n_layers: 10", "n_layers: 8");
    let cfg8 = ReferenceConfig::parse(&text).unwrap();
    let mut ar = TorchArchive::from_bytes(ck.clone()).unwrap();
    let e = convert_archive(&mut ar, Some(cfg8), &EMA).unwrap_err();
    assert!(matches!(e, CheckpointError::Structure(_)), "{e}");
    let text = serde_yaml::to_string(&cfg.yaml)
        .unwrap()
        .replace("n_embed: 64", "n_embed: 96");
    let mut ar = TorchArchive::from_bytes(ck).unwrap();
    let e =
        convert_archive(&mut ar, Some(ReferenceConfig::parse(&text).unwrap()), &EMA).unwrap_err();
    assert!(
        e.to_string().contains("wm.mask_token has shape [1, 1, 64]"),
        "{e}"
    );
}

fn le_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn strided_views_and_half_storages_are_materialised() {
    let st = |key: &str, dtype, numel| StorageRef {
        key: key.into(),
        dtype,
        numel,
        location: "cpu".into(),
    };
    let t = |s: StorageRef, off, shape: Vec<usize>, stride: Vec<u64>| {
        Value::Tensor(TensorRef::new(s, off, shape, stride).unwrap())
    };
    // Storage 0 is the row-major 2x3 matrix [[1,2,3],[4,5,6]] plus a trailing 7.
    let root = Value::Dict(vec![
        (
            Value::Str("transposed".into()),
            t(st("0", DType::F32, 7), 0, vec![3, 2], vec![1, 3]),
        ),
        (
            Value::Str("row1".into()),
            t(st("0", DType::F32, 7), 3, vec![3], vec![1]),
        ),
        (
            Value::Str("broadcast".into()),
            t(st("0", DType::F32, 7), 6, vec![2, 2], vec![0, 0]),
        ),
        (
            Value::Str("half".into()),
            t(st("1", DType::F16, 2), 0, vec![2], vec![1]),
        ),
        (
            Value::Str("bf16".into()),
            t(st("2", DType::BF16, 2), 0, vec![2], vec![1]),
        ),
    ]);
    let pkl = pickle(&root);
    let s0 = le_f32(&[1., 2., 3., 4., 5., 6., 7.]);
    let s1: Vec<u8> = [0x3C00u16, 0xC000]
        .iter()
        .flat_map(|h| h.to_le_bytes())
        .collect();
    let s2: Vec<u8> = [0x3F80u16, 0xC0A0]
        .iter()
        .flat_map(|h| h.to_le_bytes())
        .collect();
    let bytes = zip_of(&[
        ("crafted/data.pkl", &pkl),
        ("crafted/byteorder", b"little"),
        ("crafted/data/0", &s0),
        ("crafted/data/1", &s1),
        ("crafted/data/2", &s2),
    ]);
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    assert_eq!(ar.archive_name(), "crafted");
    let sd = ar.state_dict(&[]).unwrap();
    let vals: Vec<(String, Vec<usize>, Vec<f32>)> = sd
        .into_iter()
        .map(|(n, t)| (n, t.shape.clone(), t.to_f32_vec().unwrap()))
        .collect();
    assert_eq!(
        vals[0],
        (
            "transposed".into(),
            vec![3, 2],
            vec![1., 4., 2., 5., 3., 6.]
        )
    );
    assert_eq!(vals[1], ("row1".into(), vec![3], vec![4., 5., 6.]));
    assert_eq!(
        vals[2],
        ("broadcast".into(), vec![2, 2], vec![7., 7., 7., 7.])
    );
    assert_eq!(vals[3], ("half".into(), vec![2], vec![1.0, -2.0]));
    assert_eq!(vals[4], ("bf16".into(), vec![2], vec![1.0, -5.0]));
}

#[test]
fn ema_on_a_plain_state_dict_is_refused() {
    let mut ar = TorchArchive::from_bytes(adapter()).unwrap();
    let e = convert_archive(&mut ar, None, &EMA).unwrap_err();
    assert!(matches!(e, CheckpointError::EmaMismatch(_)), "{e}");
}

// Each view below is a legal broadcast of one 4-byte storage (16 MiB, under the per-view cap),
// but eight of them are 128 MiB from a 2 KB archive: the cap holds for the sum, before any
// storage is read. The same pickle with 16384 names of 64 MiB asked the adapter loader for 1 TiB.
#[test]
fn expanded_views_are_capped_in_total_not_only_per_view() {
    let storage = StorageRef {
        key: "0".into(),
        dtype: DType::F32,
        numel: 1,
        location: "cpu".into(),
    };
    let view = TensorRef::new(storage, 0, vec![1 << 22], vec![0]).unwrap();
    let root = Value::Dict(
        (0..8)
            .map(|i| (Value::Str(format!("k{i}")), Value::Tensor(view.clone())))
            .collect(),
    );
    let pkl = pickle(&root);
    let one = le_f32(&[1.0]);
    let bytes = zip_of(&[("crafted/data.pkl", &pkl), ("crafted/data/0", &one)]);
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    match ar.state_dict(&[]) {
        Err(CheckpointError::BadTensor { detail, .. }) => {
            assert!(
                detail.contains("would materialise 134217728 bytes"),
                "{detail}"
            )
        }
        Err(e) => panic!("expected BadTensor, got {e}"),
        Ok(sd) => panic!("{} views materialised", sd.len()),
    }
    // Within the cap the same views still load (a broadcast is legal).
    let sd = ar.state_dict_filtered(&[], |n| n == "k0").unwrap();
    assert_eq!(sd[0].1.data.len(), 16 << 20);
}

/// Every member of a zip held in memory, in order.
fn members(src: &[u8]) -> Vec<(String, Vec<u8>)> {
    let z = zip::ZipArchive::new(std::io::Cursor::new(src)).unwrap();
    let names: Vec<String> = z.file_names().map(str::to_string).collect();
    names
        .into_iter()
        .map(|n| {
            let b = member(src, &n);
            (n, b)
        })
        .collect()
}

/// Renames every occurrence of `from` (local and central headers) to `to`, of the same length.
fn rename_all(mut zip: Vec<u8>, from: &str, to: &str) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    let (f, t) = (from.as_bytes(), to.as_bytes());
    let mut at = 0;
    while let Some(i) = zip[at..].windows(f.len()).position(|w| w == f) {
        zip[at + i..at + i + f.len()].copy_from_slice(t);
        at += i + f.len();
    }
    zip
}

// zip 2.6.1 indexes members by name and keeps the last of two with one name, silently: the
// archive then read another data.pkl or storage than a tool that takes the first.
#[test]
fn duplicate_member_names_are_refused_naming_the_member() {
    let src = adapter();
    let all = members(&src);
    let pkl = all
        .iter()
        .find(|(n, _)| n.ends_with("/data.pkl"))
        .unwrap()
        .0
        .clone();
    let storage = pkl.replace("data.pkl", "data/0");
    assert!(all.iter().any(|(n, _)| *n == storage), "{storage}");
    let empty_dict = pickle(&Value::Dict(Vec::new()));
    for (name, twin, bytes) in [
        (&pkl, pkl.replace("data.pkl", "data.pkZ"), empty_dict),
        (
            &storage,
            storage.replace("data/0", "data/Z"),
            member(&src, &storage),
        ),
    ] {
        let mut with_twin: Vec<(&str, &[u8])> = all
            .iter()
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .collect();
        with_twin.push((&twin, &bytes));
        let z = zip_of(&with_twin);
        // A twin under its own name is harmless.
        TorchArchive::from_bytes(z.clone()).unwrap();
        match open_err(rename_all(z, &twin, name)) {
            CheckpointError::DuplicateName { name: found, .. } => assert_eq!(&found, name),
            e => panic!("{name}: expected DuplicateName, got {e}"),
        }
    }
}
