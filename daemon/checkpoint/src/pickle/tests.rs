//! VM tests against CPython-written streams and hand-built hostile ones.
use super::*;
use crate::tensor::DType;

fn s(x: &str) -> Value {
    Value::Str(x.into())
}

/// `{'a': [1, -300, 2**40, -2**63, 1.5, True, False, None, 'é'], 't': (1, (2, 3), ()),
///   'b': b'xy', 'd': OrderedDict(k=0)}` as CPython's own pickler writes it.
fn expected() -> Value {
    Value::Dict(vec![
        (
            s("a"),
            Value::List(vec![
                Value::Int(1),
                Value::Int(-300),
                Value::Int(1 << 40),
                Value::Int(i64::MIN),
                Value::Float(1.5),
                Value::Bool(true),
                Value::Bool(false),
                Value::None,
                s("é"),
            ]),
        ),
        (
            s("t"),
            Value::Tuple(vec![
                Value::Int(1),
                Value::Tuple(vec![Value::Int(2), Value::Int(3)]),
                Value::Tuple(vec![]),
            ]),
        ),
        (s("b"), Value::Bytes(b"xy".to_vec())),
        (s("d"), Value::Dict(vec![(s("k"), Value::Int(0))])),
    ])
}

const CPYTHON_P2: &[u8] = b"\x80\x02\x7d\x71\x00\x28\x58\x01\x00\x00\x00\x61\x71\x01\x5d\x71\x02\x28\x4b\x01\x4a\xd4\xfe\xff\xff\x8a\x06\x00\x00\x00\x00\x00\x01\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x80\x47\x3f\xf8\x00\x00\x00\x00\x00\x00\x88\x89\x4e\x58\x02\x00\x00\x00\xc3\xa9\x71\x03\x65\x58\x01\x00\x00\x00\x74\x71\x04\x4b\x01\x4b\x02\x4b\x03\x86\x71\x05\x29\x87\x71\x06\x58\x01\x00\x00\x00\x62\x71\x07\x63\x5f\x63\x6f\x64\x65\x63\x73\x0a\x65\x6e\x63\x6f\x64\x65\x0a\x71\x08\x58\x02\x00\x00\x00\x78\x79\x71\x09\x58\x06\x00\x00\x00\x6c\x61\x74\x69\x6e\x31\x71\x0a\x86\x71\x0b\x52\x71\x0c\x58\x01\x00\x00\x00\x64\x71\x0d\x63\x63\x6f\x6c\x6c\x65\x63\x74\x69\x6f\x6e\x73\x0a\x4f\x72\x64\x65\x72\x65\x64\x44\x69\x63\x74\x0a\x71\x0e\x29\x52\x71\x0f\x58\x01\x00\x00\x00\x6b\x71\x10\x4b\x00\x73\x75\x2e";
const CPYTHON_P4: &[u8] = b"\x80\x04\x95\x7b\x00\x00\x00\x00\x00\x00\x00\x7d\x94\x28\x8c\x01\x61\x94\x5d\x94\x28\x4b\x01\x4a\xd4\xfe\xff\xff\x8a\x06\x00\x00\x00\x00\x00\x01\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x80\x47\x3f\xf8\x00\x00\x00\x00\x00\x00\x88\x89\x4e\x8c\x02\xc3\xa9\x94\x65\x8c\x01\x74\x94\x4b\x01\x4b\x02\x4b\x03\x86\x94\x29\x87\x94\x8c\x01\x62\x94\x43\x02\x78\x79\x94\x8c\x01\x64\x94\x8c\x0b\x63\x6f\x6c\x6c\x65\x63\x74\x69\x6f\x6e\x73\x94\x8c\x0b\x4f\x72\x64\x65\x72\x65\x64\x44\x69\x63\x74\x94\x93\x94\x29\x52\x94\x8c\x01\x6b\x94\x4b\x00\x73\x75\x2e";

#[test]
fn cpython_protocol_2_and_4_streams_decode() {
    assert_eq!(unpickle(CPYTHON_P2).unwrap(), expected());
    assert_eq!(unpickle(CPYTHON_P4).unwrap(), expected());
    let mut p5 = CPYTHON_P4.to_vec();
    p5[1] = 5;
    assert_eq!(unpickle(&p5).unwrap(), expected());
}

#[test]
fn parameter_wrapping_a_tensor_yields_the_tensor() {
    let p = b"\x80\x02ctorch._utils\n_rebuild_parameter\n(ctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagectorch\nHalfStorage\nX\x01\x00\x00\x007X\x03\x00\x00\x00cpuK\x04tQK\x00K\x04\x85K\x01\x85\x89ccollections\nOrderedDict\n)RtR\x88ccollections\nOrderedDict\n)RtR.";
    let Value::Tensor(t) = unpickle(p).unwrap() else {
        panic!("not a tensor")
    };
    assert_eq!(
        (&*t.storage.key, t.dtype(), t.storage.numel),
        ("7", DType::F16, 4)
    );
    assert_eq!(
        (t.shape.as_slice(), t.stride.as_slice()),
        (&[4usize][..], &[1u64][..])
    );
}

#[test]
fn repeated_keys_are_refused_not_replaced() {
    // CPython's loader keeps the last value of a repeated key; a dict pickled by Python never
    // repeats one, so a stream that does was crafted, and a repeated state-dict name would
    // silently replace a tensor.
    let cases: &[(&[u8], &str)] = &[
        (
            b"\x80\x02}(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00bK\x02X\x01\x00\x00\x00aK\x03u.",
            "a",
        ),
        (
            b"\x80\x02}X\x01\x00\x00\x00kK\x01sX\x01\x00\x00\x00kK\x02s.",
            "k",
        ),
        (b"\x80\x02(K\x07K\x01K\x07K\x02d.", "7"),
    ];
    for (p, key) in cases {
        match unpickle(p) {
            Err(CheckpointError::DuplicateName { name, .. }) => assert_eq!(name, *key),
            other => panic!("{key}: expected DuplicateName, got {other:?}"),
        }
    }
    // Distinct keys keep their insertion order.
    let p = b"\x80\x02}(X\x01\x00\x00\x00bK\x01X\x01\x00\x00\x00aK\x02K\x07K\x03u.";
    assert_eq!(
        unpickle(p).unwrap(),
        Value::Dict(vec![
            (s("b"), Value::Int(1)),
            (s("a"), Value::Int(2)),
            (Value::Int(7), Value::Int(3))
        ])
    );
}

#[test]
fn memo_refers_to_the_same_object() {
    // d = {}; memo it; fill it afterwards; the later BINGET must see the filled dict.
    let p = b"\x80\x02](}q\x00h\x00X\x01\x00\x00\x00kK\x01se.";
    let v = unpickle(p).unwrap();
    let d = Value::Dict(vec![(s("k"), Value::Int(1))]);
    assert_eq!(v, Value::List(vec![d.clone(), d]));
}

#[test]
fn hostile_streams_are_errors() {
    let cases: &[(&[u8], &str)] = &[
        (b"\x80\x02]q\x00h\x00a.", "nesting"), // list containing itself
        (b"\x80\x02\xff", "opcode 0xff"),      // unknown opcode
        (b"\x80\x02K\x01", "before STOP"),     // no STOP
        (b"\x80\x02.", "underflow"),           // empty stack
        (b"\x80\x02h\x05.", "never stored"),   // undefined memo
        (b"\x80\x02X\xff\xff\xff\x7f", "exceeds the stream"), // length past the end
        (b"\x80\x02))R.", "not an allow-listed global"), // calling a tuple
        (b"\x80\x02ctorch\nFloatStorage\n)R.", "storage class"),
        (b"\x80\x02cbuiltins\nexec\n.", "builtins.exec"),
        (b"\x80\x02(K\x01K\x02(0t.", "underflow"), // POP through a MARK
        (b"\x80\x06.", "protocol 6"),
        (
            b"\x80\x02\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x00\x01.",
            "64 bits",
        ),
    ];
    for (p, want) in cases {
        let e = unpickle(p).unwrap_err().to_string();
        assert!(e.contains(want), "{p:?}: {e}");
    }
}

#[test]
fn shared_subtrees_cannot_explode() {
    // Each level is a list holding the previous level twice: 2^40 nodes if copied naively.
    let mut p = b"\x80\x02]q\x00".to_vec();
    for _ in 0..40 {
        p.extend_from_slice(b"(h\x00h\x00lq\x00");
    }
    p.push(b'.');
    let e = unpickle(&p).unwrap_err().to_string();
    assert!(e.contains("too large"), "{e}");
}

#[test]
fn shared_large_strings_cannot_explode() {
    // A list of 1024 memo references to one 1 MiB string: 3 arena nodes, 1 GiB if each
    // reference were copied out unpaid.
    let l = 1 << 20;
    let mut p = b"\x80\x02X".to_vec();
    p.extend((l as u32).to_le_bytes());
    p.extend(std::iter::repeat_n(b'a', l));
    p.extend(b"q\x000](");
    for _ in 0..1024 {
        p.extend(b"h\x00");
    }
    p.extend(b"e.");
    match unpickle(&p) {
        Err(e) => assert!(e.to_string().contains("too large"), "{e}"),
        Ok(_) => panic!("1024 copies of a 1 MiB string accepted"),
    }
    // A few copies of a shared string are what real streams hold, and stay accepted.
    let mut few = p[..p.len() - 2 - 2 * 1024].to_vec();
    few.extend(b"h\x00h\x00e.");
    assert_eq!(
        unpickle(&few).unwrap().as_list().map(<[Value]>::len),
        Some(2)
    );
}

/// A memoised `l`-byte string, then `m` times a new dict keyed by it and `m` times a persistent
/// id whose storage key and location are it; the value is `None`.
fn repeated_large_keys(l: usize, m: usize) -> Vec<u8> {
    let mut p = b"\x80\x02X".to_vec();
    p.extend((l as u32).to_le_bytes());
    p.extend(std::iter::repeat_n(b'k', l));
    p.extend(b"q\x010");
    p.extend(b"X\x07\x00\x00\x00storageq\x020ctorch\nFloatStorage\nq\x030");
    for _ in 0..m {
        p.extend(b"}h\x01Ns0");
    }
    for _ in 0..m {
        p.extend(b"(h\x02h\x03h\x01h\x01K\x01tQ0");
    }
    p.extend(b"N.");
    p
}

// Each SETITEM cloned and hashed its key, and each persistent id cloned its key and location:
// 4 stream bytes per reference to a 2 MiB string made a 4 MiB file cost about 10^12 bytes of
// copying. The VM's work must stay linear in the stream.
#[test]
fn repeated_references_to_a_large_key_cost_linear_work() {
    let (l, m) = (64 << 10, 1024);
    let p = repeated_large_keys(l, m);
    let (value, work) = unpickle_with_work(&p);
    assert_eq!(value.unwrap(), Value::None);
    assert!(
        work <= 3 * p.len(),
        "{work} bytes of work for a {}-byte stream",
        p.len()
    );
    // The shared key still reads back in full where the tree keeps it.
    let p = b"\x80\x02X\x03\x00\x00\x00keyq\x01](}h\x01Ns}h\x01K\x02se.";
    let d = |v| Value::Dict(vec![(s("key"), v)]);
    assert_eq!(
        unpickle(p).unwrap(),
        Value::List(vec![d(Value::None), d(Value::Int(2))])
    );
}

// A byte string cannot be shared with its text: each _codecs.encode of a memoised 64 KiB string
// copies it again, 8 stream bytes per copy. The VM refuses once its work passes the stream's
// budget rather than running a quadratic stream to its end.
#[test]
fn work_that_memo_references_cannot_share_is_capped() {
    let encode_many = |l: usize, m: usize| {
        let mut p = b"\x80\x02c_codecs\nencode\nq\x020X".to_vec();
        p.extend((l as u32).to_le_bytes());
        p.extend(std::iter::repeat_n(b'k', l));
        p.extend(b"q\x010X\x06\x00\x00\x00latin1q\x030");
        for _ in 0..m {
            p.extend(b"h\x02h\x01h\x03\x86R0");
        }
        p.extend(b"N.");
        p
    };
    match unpickle(&encode_many(64 << 10, 1024)) {
        Err(CheckpointError::Pickle { detail, .. }) => assert!(detail.contains("work"), "{detail}"),
        other => panic!("expected a work error, got {other:?}"),
    }
    assert_eq!(unpickle(&encode_many(64 << 10, 2)).unwrap(), Value::None);
}
