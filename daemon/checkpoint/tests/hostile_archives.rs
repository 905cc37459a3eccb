//! Archives crafted so that a reader trusting the zip directory or the pickle's storage claims
//! would allocate far more than the file holds, or read bytes under another dtype or root.

mod common;

use common::rawzip::{Local, RawZip};
use common::writer::{pickle, zip_of};
use weaver_checkpoint::archive::MAX_PICKLE_BYTES;
use weaver_checkpoint::tensor::{DType, StorageRef, TensorRef};
use weaver_checkpoint::{CheckpointError, TorchArchive, Value};

/// A view of the first `shape` elements of storage `key`, which claims `numel` elements.
fn view(key: &str, dtype: DType, numel: u64, shape: usize) -> Value {
    let storage = StorageRef {
        key: key.into(),
        dtype,
        numel,
        location: "cpu".into(),
    };
    Value::Tensor(TensorRef::new(storage, 0, vec![shape], vec![1]).unwrap())
}

fn state_dict(entries: Vec<(String, Value)>) -> Vec<u8> {
    pickle(&Value::Dict(
        entries
            .into_iter()
            .map(|(k, v)| (Value::Str(k), v))
            .collect(),
    ))
}

fn open_err(bytes: Vec<u8>) -> CheckpointError {
    match TorchArchive::from_bytes(bytes) {
        Ok(_) => panic!("archive unexpectedly opened"),
        Err(e) => e,
    }
}

// zip 2.6.1 bounds each member only by the archive length, so members may share bytes: here
// each local header lies inside the data of the one before it, and a 1 MiB file serves four
// 1 MiB storages (8 MiB served 2 GiB with 256 of them). Two views per storage kept each one
// cached until the end of the load.
#[test]
fn members_nested_in_each_other_are_refused_at_open() {
    const SIZE: u32 = 1 << 20;
    let entries = (0..4)
        .flat_map(|k| {
            (0..2).map(move |j| {
                let v = view(&k.to_string(), DType::U8, SIZE as u64, 1);
                (format!("t{k}_{j}"), v)
            })
        })
        .collect();
    let pkl = state_dict(entries);
    let mut z = RawZip::default();
    let mut central = vec![
        z.local("a/data.pkl", &pkl),
        z.local("a/byteorder", b"little"),
    ];
    let offsets: Vec<u32> = (0..4)
        .map(|k| z.header_only(&format!("a/data/{k}"), SIZE))
        .collect();
    z.bytes(&vec![0u8; SIZE as usize]);
    central.extend(offsets.iter().map(|&o| z.entry(o)));
    let bytes = z.finish(&central);
    assert!(bytes.len() < SIZE as usize + 4096);
    match open_err(bytes) {
        CheckpointError::Zip { detail } => {
            assert!(
                detail.contains("a/data/0") && detail.contains("a/data/1 ("),
                "{detail}"
            );
            assert!(detail.contains("overlap"), "{detail}");
        }
        e => panic!("expected a Zip error, got {e}"),
    }
}

// A central record that points at a local header under another name reads whatever member the
// writer put there: another storage, or the pickle itself. The reviewer's archive, K records
// naming one stored entry, is one of these.
#[test]
fn a_local_header_under_another_name_is_refused() {
    let pkl = state_dict(vec![("w".into(), view("0", DType::F32, 1, 1))]);
    let build = |local_name: &str| {
        let mut z = RawZip::default();
        let central = vec![
            z.local("a/data.pkl", &pkl),
            z.local("a/byteorder", b"little"),
            Local {
                name: "a/data/0".into(),
                ..z.local(local_name, &2.5f32.to_le_bytes())
            },
        ];
        z.finish(&central)
    };
    let mut honest = TorchArchive::from_bytes(build("a/data/0")).unwrap();
    assert_eq!(
        honest.state_dict(&[]).unwrap()[0].1.to_f32_vec().unwrap(),
        [2.5]
    );
    match open_err(build("a/data/9")) {
        CheckpointError::Zip { detail } => {
            assert!(
                detail.contains("a/data/0") && detail.contains("a/data/9"),
                "{detail}"
            )
        }
        e => panic!("expected a Zip error, got {e}"),
    }
    let mut z = RawZip::default();
    let shared = z.local("a/data/0", &[0u8; 4]);
    let mut central = vec![
        z.local("a/data.pkl", &pkl),
        z.local("a/byteorder", b"little"),
    ];
    central.extend((0..4).map(|k| Local {
        name: format!("a/data/{k}"),
        ..shared.clone()
    }));
    let e = open_err(z.finish(&central));
    assert!(
        e.to_string().contains("a local header named a/data/0"),
        "{e}"
    );
}

// The views are tiny, so the cap on what they materialise passed; the storages they read are
// what the load holds, and their declared sizes are known before any member is read.
#[test]
fn storages_declared_larger_than_the_archive_are_refused_before_reading() {
    let pkl = state_dict(vec![
        ("a".into(), view("0", DType::F32, 1, 1)),
        ("b".into(), view("1", DType::F32, 1 << 40, 1)),
    ]);
    let one = 1f32.to_le_bytes();
    let bytes = zip_of(&[("c/data.pkl", &pkl), ("c/data/0", &one), ("c/data/1", &one)]);
    let len = bytes.len();
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    let mut loaded = 0;
    let e = ar
        .state_dict_observed(&[], |_| true, &mut |_| loaded += 1)
        .unwrap_err();
    match e {
        CheckpointError::BadTensor { detail, .. } => {
            assert!(
                detail.contains(&format!("{}", (1u64 << 42) + 4))
                    && detail.contains(&format!("{len}-byte archive")),
                "{detail}"
            )
        }
        e => panic!("expected BadTensor, got {e}"),
    }
    assert_eq!(
        loaded, 0,
        "a tensor was loaded before the storages were checked"
    );
}

// torch refuses to save two views of one storage as different types; accepting them read the
// same 8 bytes as two floats and as eight bytes.
#[test]
fn a_storage_shared_by_views_of_different_dtypes_is_refused() {
    let pkl = state_dict(vec![
        ("w".into(), view("0", DType::F32, 2, 2)),
        ("idx".into(), view("0", DType::U8, 8, 8)),
    ]);
    let data: Vec<u8> = [1.0f32, -2.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let bytes = zip_of(&[
        ("c/data.pkl", &pkl),
        ("c/byteorder", b"little"),
        ("c/data/0", &data),
    ]);
    let mut ar = TorchArchive::from_bytes(bytes).unwrap();
    match ar.state_dict(&[]) {
        Err(CheckpointError::BadTensor { context, detail }) => {
            assert_eq!(context, "storage 0");
            assert!(detail.contains("F32") && detail.contains("U8"), "{detail}");
        }
        Err(e) => panic!("expected BadTensor, got {e}"),
        Ok(sd) => panic!("{} views of mixed dtypes loaded", sd.len()),
    }
}

// torch reads the folder of the first member; the reader took the shortest folder name. With two
// roots the two disagree, so neither is chosen.
#[test]
fn two_data_pkl_roots_are_refused() {
    let p1 = state_dict(Vec::new());
    let p2 = pickle(&Value::Dict(vec![(Value::Str("a".into()), Value::Int(2))]));
    let bytes = zip_of(&[
        ("longname/data.pkl", &p1),
        ("longname/byteorder", b"little"),
        ("b/data.pkl", &p2),
        ("b/byteorder", b"little"),
    ]);
    match open_err(bytes) {
        CheckpointError::MultipleDataPkl { first, second } => {
            assert_eq!((first.as_str(), second.as_str()), ("longname/", "b/"))
        }
        e => panic!("expected MultipleDataPkl, got {e}"),
    }
}

// The VM holds up to 160 bytes per stream byte (one arena node per one-byte opcode): 3.8 MiB of
// `}` took 440 MiB. The stream is capped before it is read; a valid pickle padded past the cap
// shows the check does not depend on what the stream holds.
#[test]
fn a_data_pkl_over_the_cap_is_refused_before_unpickling() {
    let mut pkl = pickle(&Value::Dict(Vec::new()));
    pkl.resize(MAX_PICKLE_BYTES as usize + 1, b'N');
    let bytes = zip_of(&[("c/data.pkl", &pkl), ("c/byteorder", b"little")]);
    match open_err(bytes) {
        CheckpointError::TooLarge { what, size, limit } => {
            assert_eq!(what, "c/data.pkl");
            assert_eq!((size, limit), (MAX_PICKLE_BYTES + 1, MAX_PICKLE_BYTES));
        }
        e => panic!("expected TooLarge, got {e}"),
    }
    pkl.truncate(MAX_PICKLE_BYTES as usize);
    let at_cap = zip_of(&[("c/data.pkl", &pkl), ("c/byteorder", b"little")]);
    TorchArchive::from_bytes(at_cap).unwrap();
}
