//! End-to-end tests of the `weaver-convert` binary on the reference files: exact reproduction of
//! the fixtures' exported safetensors, the config copy, and a clear non-zero exit for each defect.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use safetensors::SafeTensors;
use sha2::{Digest, Sha256};

fn shared() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|a| a.join("shared"))
        .find(|p| p.join("fixtures").is_dir())
        .expect("shared/fixtures not found beside the repository")
}

fn fixture(name: &str) -> PathBuf {
    shared().join("fixtures").join(name)
}

fn adapter() -> PathBuf {
    shared().join("weights/weaver-action-adapter/model2_15_14.pth")
}

/// A fresh scratch directory per test (tests run in parallel).
fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("weaver-convert-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn convert(input: &Path, output: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weaver-convert"))
        .arg(input)
        .arg("-o")
        .arg(output)
        .args(extra)
        .output()
        .unwrap()
}

fn assert_same_tensors(got: &Path, want: &Path) {
    let (g, w) = (std::fs::read(got).unwrap(), std::fs::read(want).unwrap());
    let (g, w) = (
        SafeTensors::deserialize(&g).unwrap(),
        SafeTensors::deserialize(&w).unwrap(),
    );
    let mut gn = g.names();
    let mut wn = w.names();
    gn.sort();
    wn.sort();
    assert_eq!(gn, wn);
    for n in wn {
        let (a, b) = (g.tensor(n).unwrap(), w.tensor(n).unwrap());
        assert_eq!(a.dtype(), b.dtype(), "{n}");
        assert_eq!(a.shape(), b.shape(), "{n}");
        assert!(a.data() == b.data(), "{n}: bytes differ");
    }
}

#[test]
fn fixtures_convert_to_their_exported_model_and_ema_files() {
    for fx in ["weaver-tiny-steer", "weaver-tiny-pyramid"] {
        let dir = fixture(fx);
        let out = scratch(fx);
        let model = out.join("model.safetensors");
        let r = convert(&dir.join("checkpoint.pt"), &model, &[]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        assert_same_tensors(&model, &dir.join("model.safetensors"));
        let stdout = String::from_utf8_lossy(&r.stdout);
        assert!(stdout.contains("tensors: 181"), "{stdout}");
        assert!(stdout.contains("parameters: 874154"), "{stdout}");
        // config.yaml copied beside the output and embedded exactly as the fixture embeds it.
        assert_eq!(
            std::fs::read(out.join("config.yaml")).unwrap(),
            std::fs::read(dir.join("config.yaml")).unwrap()
        );
        let ours = std::fs::read(&model).unwrap();
        let theirs = std::fs::read(dir.join("model.safetensors")).unwrap();
        let meta = |b: &[u8]| {
            let (_, m) = SafeTensors::read_metadata(b).unwrap();
            m.metadata().as_ref().unwrap().get("config").cloned()
        };
        assert_eq!(meta(&ours), meta(&theirs));

        let ema = out.join("ema.safetensors");
        let r = convert(&dir.join("checkpoint.pt"), &ema, &["--ema"]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        assert_same_tensors(&ema, &dir.join("ema.safetensors"));
        std::fs::remove_dir_all(&out).ok();
    }
}

#[test]
fn progress_is_shown_per_tensor_read_when_asked_for() {
    // A multi-GB checkpoint takes minutes to read: the count advances per tensor (first and last
    // line; lines in between are rate-limited to one per second), on stderr only.
    let dir = fixture("weaver-tiny-steer");
    let out = scratch("progress");
    let run = |progress: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_weaver-convert"));
        cmd.arg(dir.join("checkpoint.pt"))
            .arg("-o")
            .arg(out.join("model.safetensors"))
            .env_remove("WEAVER_PROGRESS");
        if let Some(p) = progress {
            cmd.env("WEAVER_PROGRESS", p);
        }
        cmd.output().unwrap()
    };
    let r = run(Some("1"));
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let err = String::from_utf8_lossy(&r.stderr);
    let reading: Vec<&str> = err.lines().filter(|l| l.contains(" tensors (")).collect();
    assert!(reading.len() >= 2, "{err}");
    assert!(reading[0].contains(": 1/181 tensors (1 %"), "{err}");
    assert!(
        reading.last().unwrap().contains(": 181/181 tensors (100 %"),
        "{err}"
    );
    assert!(reading[0].contains("weaver-convert: reading "), "{err}");
    assert!(
        err.contains("1/1 files (100 %"),
        "the write is shown too: {err}"
    );
    assert!(!String::from_utf8_lossy(&r.stdout).contains(" tensors ("));
    // Not asked for and not a terminal: nothing.
    let r = run(None);
    assert!(r.status.success());
    assert!(!String::from_utf8_lossy(&r.stderr).contains("tensors ("));
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn adapter_converts_to_six_f32_tensors_with_recorded_digests() {
    // Digests of the raw storages as read by Python's zipfile (independent of our reader).
    let want: [(&str, &[usize], &str); 6] = [
        (
            "net.0.weight",
            &[512, 128],
            "ea94fada59fd7e6ceb82575b15527a61b163206100f87111f562edaf3bc766a3",
        ),
        (
            "net.0.bias",
            &[512],
            "a4559c54519fad5917f46ca0b917d4036b7d0188f7d0895a3969978d6e3d2e4c",
        ),
        (
            "net.2.weight",
            &[512, 512],
            "af0b1496a8c2539bc2a309700f1a14286de2bffeacd5b728c193ce798dc42a65",
        ),
        (
            "net.2.bias",
            &[512],
            "4c0c37e57b68a588fd070f169ecfe6ab968106fb16716f2e5ba34b0e9668e3f8",
        ),
        (
            "net.4.weight",
            &[120, 512],
            "04112295e60f914edf5b46917025ccb3f7e21b723719879af1aad2c50c9c71e0",
        ),
        (
            "net.4.bias",
            &[120],
            "e7c8447f0c5bb9d8b4ec1c312a46ed68edd4c2f8ac4dfe5d986174b0c206ddb9",
        ),
    ];
    let out = scratch("adapter");
    let path = out.join("adapter.safetensors");
    let r = convert(&adapter(), &path, &[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        !out.join("config.yaml").exists(),
        "no config beside the adapter to copy"
    );
    let bytes = std::fs::read(&path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.len(), 6);
    for (name, shape, sha) in want {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32);
        assert_eq!(t.shape(), shape);
        let hex: String = Sha256::digest(t.data())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(hex, sha, "{name}");
    }
    std::fs::remove_dir_all(&out).ok();
}

/// CRC-32 (IEEE), so same-length edits inside a stored member keep the archive's checksums valid
/// and the defect under test is the one reported.
fn crc32(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn find(h: &[u8], needle: &[u8], from: usize) -> Option<usize> {
    h[from..]
        .windows(needle.len())
        .position(|w| w == needle)
        .map(|p| p + from)
}

fn u16le(b: &[u8], at: usize) -> usize {
    u16::from_le_bytes([b[at], b[at + 1]]) as usize
}

/// Applies a same-length edit to one stored member and fixes every CRC copy. torch sets the
/// data-descriptor flag, so sizes come from the central directory and the CRC sits in the
/// directory entry and in the descriptor after the data.
fn patch_member(zip: &mut [u8], name: &str, edit: impl Fn(&mut [u8])) {
    let mut pos = 0;
    let central = loop {
        let p = find(zip, b"PK\x01\x02", pos).expect("member not in the directory");
        let n = u16le(zip, p + 28);
        if &zip[p + 46..p + 46 + n] == name.as_bytes() {
            break p;
        }
        pos = p + 4;
    };
    let u32at =
        |z: &[u8], at: usize| u32::from_le_bytes(z[at..at + 4].try_into().unwrap()) as usize;
    let size = u32at(zip, central + 20);
    let local = u32at(zip, central + 42);
    assert_eq!(&zip[local..local + 4], b"PK\x03\x04");
    let start = local + 30 + u16le(zip, local + 26) + u16le(zip, local + 28);
    edit(&mut zip[start..start + size]);
    let crc = crc32(&zip[start..start + size]).to_le_bytes();
    zip[central + 16..central + 20].copy_from_slice(&crc);
    if u32at(zip, local + 14) != 0 {
        zip[local + 14..local + 18].copy_from_slice(&crc);
    }
    let end = start + size;
    if zip[end..end + 4] == *b"PK\x07\x08" {
        zip[end + 4..end + 8].copy_from_slice(&crc);
    }
}

fn replace_once(data: &mut [u8], from: &[u8], to: &[u8], after: usize) {
    assert_eq!(from.len(), to.len());
    let p = find(data, from, after).expect("pattern not found");
    data[p..p + from.len()].copy_from_slice(to);
}

/// Runs the converter on crafted bytes and returns its stderr, asserting a clean failure.
fn expect_failure(tag: &str, bytes: &[u8], extra: &[&str]) -> String {
    let dir = scratch(tag);
    let input = dir.join("input.pt");
    std::fs::write(&input, bytes).unwrap();
    let out = dir.join("out.safetensors");
    let r = convert(&input, &out, extra);
    let stderr = String::from_utf8_lossy(&r.stderr).into_owned();
    assert_eq!(r.status.code(), Some(1), "{tag}: {stderr}");
    assert!(!stderr.contains("panicked"), "{tag}: {stderr}");
    assert!(!out.exists(), "{tag}: output written despite the error");
    std::fs::remove_dir_all(&dir).ok();
    stderr
}

#[test]
fn each_defect_exits_non_zero_with_a_message_naming_it() {
    let pth = std::fs::read(adapter()).unwrap();

    let e = expect_failure("truncated", &pth[..pth.len() / 3], &[]);
    assert!(e.contains("not a valid torch zip archive"), "{e}");

    // Rename the member in both the local header and the directory (names are not checksummed).
    let mut renamed = pth.clone();
    let (from, to) = (b"model2_15_14/data.pkl", b"model2_15_14/data.pkx");
    while let Some(p) = find(&renamed, from, 0) {
        renamed[p..p + from.len()].copy_from_slice(to);
    }
    let e = expect_failure("no-pkl", &renamed, &[]);
    assert!(e.contains("no data.pkl"), "{e}");

    let mut evil = pth.clone();
    patch_member(&mut evil, "model2_15_14/data.pkl", |pkl| {
        replace_once(
            pkl,
            b"collections\nOrderedDict\n",
            b"subprocess\ncheck_output\n",
            0,
        )
    });
    let e = expect_failure("global", &evil, &[]);
    assert!(
        e.contains("subprocess.check_output") && e.contains("not allowed"),
        "{e}"
    );

    // Storage "1" (net.0.bias) now claims 1024 elements; its member holds 512.
    let mut short = pth.clone();
    patch_member(&mut short, "model2_15_14/data.pkl", |pkl| {
        let key = find(pkl, b"X\x01\x00\x00\x001", 0).unwrap();
        replace_once(pkl, b"M\x00\x02t", b"M\x00\x04t", key)
    });
    let e = expect_failure("short", &short, &[]);
    assert!(
        e.contains("storage 1 holds 2048 bytes but the tensor needs 4096"),
        "{e}"
    );

    let e = expect_failure("ema-plain", &pth, &["--ema"]);
    assert!(e.contains("plain state dict"), "{e}");

    // shadow_params[1] (storage 183, (192, 64)) re-declared as (64, 192): same bytes, wrong shape.
    let mut ck = std::fs::read(fixture("weaver-tiny-steer").join("checkpoint.pt")).unwrap();
    patch_member(&mut ck, "checkpoint/data.pkl", |pkl| {
        let key = find(pkl, b"X\x03\x00\x00\x00183", 0).unwrap();
        replace_once(pkl, b"K\xc0K@\x86", b"K@K\xc0\x86", key);
        replace_once(pkl, b"K@K\x01\x86", b"K\xc0K\x01\x86", key);
    });
    let dir = scratch("ema-shape");
    let input = dir.join("checkpoint.pt");
    std::fs::write(&input, &ck).unwrap();
    std::fs::copy(
        fixture("weaver-tiny-steer").join("config.yaml"),
        dir.join("config.yaml"),
    )
    .unwrap();
    let r = convert(&input, &dir.join("out.safetensors"), &["--ema"]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{e}");
    assert!(e.contains("shadow_params[1] has shape [64, 192]"), "{e}");
    // Without --ema the same file is fine: the defect is only in the EMA list.
    let r = convert(&input, &dir.join("out.safetensors"), &[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    std::fs::remove_dir_all(&dir).ok();

    let e = expect_failure("missing", b"", &[]);
    assert!(e.contains("not a valid torch zip archive"), "{e}");
}

#[test]
fn unreadable_input_path_is_an_error_not_a_panic() {
    let dir = scratch("nofile");
    let r = convert(&dir.join("absent.pt"), &dir.join("o.safetensors"), &[]);
    let e = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1));
    assert!(e.contains("cannot read") && e.contains("absent.pt"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
