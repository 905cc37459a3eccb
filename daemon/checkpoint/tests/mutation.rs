//! Deterministic mutation fuzzing over the real files: thousands of corrupted variants of the
//! adapter `.pth` and a fixture `checkpoint.pt` (raw bytes, re-packed pickles, truncations) must
//! all come back as `Result`s — never a panic, abort or runaway allocation.

mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};

use common::writer::{member, repack};
use weaver_checkpoint::convert::{convert_archive, ConvertOptions, OutDType};
use weaver_checkpoint::pickle::unpickle;
use weaver_checkpoint::TorchArchive;

/// splitmix64: a fixed, dependency-free generator so every run tests the same variants.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Opcode bytes and boundary integers: mutations that reach deeper than random noise.
const INTERESTING: &[u8] = b"\x80\x95.()0 12N\x88\x89KMJ\x8a\x8bGX\x8c\x8dBC\x8e)]}tld\x85\x86\x87aesuqr\x94hjc\x93QRb\xff\x00\x7f";
const BOUNDARY: &[u32] = &[
    0,
    1,
    0x7F,
    0xFF,
    0xFFFF,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
];

/// One random corruption of `src` restricted to `region` (start, len) for point edits.
fn mutate(src: &[u8], rng: &mut Rng, region: (usize, usize)) -> Vec<u8> {
    let mut m = src.to_vec();
    let at = |rng: &mut Rng| region.0 + rng.below(region.1);
    for _ in 0..=rng.below(3) {
        if m.is_empty() {
            break;
        }
        let len = m.len();
        match rng.below(7) {
            0 => {
                let i = at(rng).min(len - 1);
                m[i] = rng.next() as u8;
            }
            1 => {
                let i = at(rng).min(len - 1);
                m[i] = INTERESTING[rng.below(INTERESTING.len())];
            }
            2 => {
                let i = at(rng).min(len.saturating_sub(4));
                let v = BOUNDARY[rng.below(BOUNDARY.len())].to_le_bytes();
                let n = 4.min(len - i);
                m[i..i + n].copy_from_slice(&v[..n]);
            }
            3 => m.truncate(rng.below(len)),
            4 => {
                let i = at(rng).min(len - 1);
                let n = (1 + rng.below(16)).min(len - i);
                m.drain(i..i + n);
            }
            5 => {
                let i = at(rng).min(len);
                let b = rng.next() as u8;
                m.insert(i, b);
            }
            _ => {
                // Duplicate a short run elsewhere (repeats opcodes, memo indices, headers).
                let i = rng.below(len);
                let n = (1 + rng.below(32)).min(len - i);
                let chunk = m[i..i + n].to_vec();
                let j = at(rng).min(m.len());
                m.splice(j..j, chunk);
            }
        }
    }
    m
}

/// Runs `f`, turning a panic into a test failure that names the reproducing case.
fn no_panic<T>(what: &str, case: usize, f: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => v,
        Err(_) => panic!("{what}: case {case} panicked"),
    }
}

/// Opens and, if that works, fully converts an archive; returns whether everything succeeded.
fn open_and_convert(bytes: Vec<u8>, ema: bool) -> bool {
    let Ok(mut ar) = TorchArchive::from_bytes(bytes) else {
        return false;
    };
    let opts = ConvertOptions {
        ema,
        dtype: OutDType::BF16,
    };
    let a = ar.state_dict(&[]).is_ok();
    let b = convert_archive(&mut ar, None, &opts).is_ok();
    a && b
}

#[test]
fn mutated_pickles_never_panic() {
    let adapter = std::fs::read(common::adapter_pth()).unwrap();
    let ck = std::fs::read(common::fixture("weaver-tiny-steer").join("checkpoint.pt")).unwrap();
    let sources = [
        (
            "adapter data.pkl",
            member(&adapter, "model2_15_14/data.pkl"),
            20_000,
        ),
        (
            "checkpoint data.pkl",
            member(&ck, "checkpoint/data.pkl"),
            2_000,
        ),
    ];
    for (what, pkl, n) in sources {
        assert!(unpickle(&pkl).is_ok(), "{what} must parse unmodified");
        let mut rng = Rng(0x5eed_0001 ^ pkl.len() as u64);
        let mut rejected = 0;
        for case in 0..n {
            let m = mutate(&pkl, &mut rng, (0, pkl.len()));
            rejected += no_panic(what, case, || unpickle(&m).is_err()) as usize;
        }
        eprintln!("{what}: {rejected} of {n} mutations rejected");
        // Most corruptions must be caught; some (a changed float or digit) are legitimately valid.
        assert!(
            rejected > n / 2,
            "{what}: only {rejected} of {n} mutations rejected"
        );
    }
}

#[test]
fn repacked_archives_with_mutated_pickles_never_panic() {
    // Re-packing keeps the zip CRCs valid, so corrupted pickles reach tensor building and loading.
    let adapter = std::fs::read(common::adapter_pth()).unwrap();
    let pkl = member(&adapter, "model2_15_14/data.pkl");
    let mut rng = Rng(0x5eed_0002);
    let mut loaded = 0;
    for case in 0..600 {
        let m = mutate(&pkl, &mut rng, (0, pkl.len()));
        let bytes = repack(&adapter, |n, b| {
            Some(if n.ends_with("data.pkl") {
                m.clone()
            } else {
                b
            })
        });
        loaded += no_panic("repacked adapter", case, || open_and_convert(bytes, false)) as usize;
    }
    eprintln!("repacked adapter: {loaded} of 600 mutated pickles still converted");
    let ck = std::fs::read(common::fixture("weaver-tiny-pyramid").join("checkpoint.pt")).unwrap();
    let pkl = member(&ck, "checkpoint/data.pkl");
    for case in 0..150 {
        let m = mutate(&pkl, &mut rng, (0, pkl.len()));
        let bytes = repack(&ck, |n, b| {
            Some(if n.ends_with("data.pkl") {
                m.clone()
            } else {
                b
            })
        });
        no_panic("repacked checkpoint", case, || {
            open_and_convert(bytes, true)
        });
    }
}

#[test]
fn mutated_archive_bytes_never_panic_and_corruption_is_detected() {
    let adapter = std::fs::read(common::adapter_pth()).unwrap();
    let len = adapter.len();
    let mut rng = Rng(0x5eed_0003);
    // Zip structures live at the start (first local header + data.pkl) and the end (directory).
    let regions = [(0, 1024), (len - 2048, 2048), (0, len)];
    let mut accepted = 0;
    for case in 0..3_000 {
        let region = regions[case % regions.len()];
        let m = mutate(&adapter, &mut rng, region);
        let changed = m != adapter;
        let ok = no_panic("adapter bytes", case, || open_and_convert(m, false));
        accepted += (ok && changed) as usize;
    }
    eprintln!("raw adapter mutations: {accepted} of 3000 still loaded");
    // Data bytes are CRC-protected; only edits to unchecked header fields may still load.
    assert!(accepted < 600, "{accepted} corrupted archives loaded");
}

#[test]
fn truncated_archives_are_always_rejected() {
    for file in [
        common::adapter_pth(),
        common::fixture("weaver-tiny-steer").join("checkpoint.pt"),
    ] {
        let full = std::fs::read(&file).unwrap();
        let mut rng = Rng(0x5eed_0004 ^ full.len() as u64);
        let mut lens: Vec<usize> = (0..150).map(|_| rng.below(full.len())).collect();
        lens.extend([0, 1, 22, full.len() - 1, full.len() - 22, full.len() - 23]);
        for (case, &l) in lens.iter().enumerate() {
            let ok = no_panic("truncation", case, || {
                TorchArchive::from_bytes(full[..l].to_vec()).map(|mut ar| {
                    let model = ar.root().get("model").is_some();
                    ar.state_dict(if model { &["model"] } else { &[] }).is_ok()
                })
            });
            assert!(
                !matches!(ok, Ok(true)),
                "{}: truncated to {l} bytes still loaded",
                file.display()
            );
        }
    }
}
