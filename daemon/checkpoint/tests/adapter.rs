//! The released action-adapter weights (`model2_15_14.pth`, reference §7.3) read as six f32
//! tensors. The digests below were recorded with Python's own `zipfile` reading the raw storage
//! members (an implementation independent of this crate); the statistics come from the reference
//! document's table, so neither check is derived from the code under test.

mod common;

use sha2::{Digest, Sha256};
use weaver_checkpoint::convert::{convert_archive, ConvertOptions, OutDType, SourceKind};
use weaver_checkpoint::{DType, TorchArchive};

const FILE_SHA256: &str = "33891aa45f022a37b6a05bd89bba9543fd3bc65afd2617fc0fc0b4dd9c32a925";

struct Expected {
    name: &'static str,
    shape: &'static [usize],
    sha256: &'static str,
    /// (mean, std) as printed in reference §7.3 (two significant digits).
    stats: (f64, f64),
    /// First and last element, exactly (Python `struct.unpack('<f')` of the raw member, as f64).
    first_last: (f64, f64),
}

const EXPECTED: [Expected; 6] = [
    Expected {
        name: "net.0.weight",
        shape: &[512, 128],
        sha256: "ea94fada59fd7e6ceb82575b15527a61b163206100f87111f562edaf3bc766a3",
        stats: (2.2e-4, 0.0539),
        first_last: (-0.06900377571582794, -0.021825267001986504),
    },
    Expected {
        name: "net.0.bias",
        shape: &[512],
        sha256: "a4559c54519fad5917f46ca0b917d4036b7d0188f7d0895a3969978d6e3d2e4c",
        stats: (2.5e-3, 0.0607),
        first_last: (-0.06740952283143997, -0.029020659625530243),
    },
    Expected {
        name: "net.2.weight",
        shape: &[512, 512],
        sha256: "af0b1496a8c2539bc2a309700f1a14286de2bffeacd5b728c193ce798dc42a65",
        stats: (-6.8e-4, 0.0289),
        first_last: (-0.003102380083873868, -0.03322140872478485),
    },
    Expected {
        name: "net.2.bias",
        shape: &[512],
        sha256: "4c0c37e57b68a588fd070f169ecfe6ab968106fb16716f2e5ba34b0e9668e3f8",
        stats: (9.0e-4, 0.0341),
        first_last: (0.010953282937407494, 0.00691220024600625),
    },
    Expected {
        name: "net.4.weight",
        shape: &[120, 512],
        sha256: "04112295e60f914edf5b46917025ccb3f7e21b723719879af1aad2c50c9c71e0",
        stats: (3.4e-4, 0.0347),
        first_last: (-0.002182092983275652, 0.0006383875152096152),
    },
    Expected {
        name: "net.4.bias",
        shape: &[120],
        sha256: "e7c8447f0c5bb9d8b4ec1c312a46ed68edd4c2f8ac4dfe5d986174b0c206ddb9",
        stats: (-9.2e-3, 0.0253),
        first_last: (-0.013430544175207615, -0.02231326326727867),
    },
];

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Tolerance of a value printed with two significant digits: half a unit in the last place.
fn half_ulp_2sig(x: f64) -> f64 {
    let e = x.abs().log10().floor();
    0.5 * 10f64.powf(e - 1.0) * 1.0001
}

#[test]
fn adapter_pth_is_the_released_file() {
    let bytes = std::fs::read(common::adapter_pth()).unwrap();
    assert_eq!(hex(&Sha256::digest(&bytes)), FILE_SHA256);
}

#[test]
fn adapter_state_dict_has_six_documented_f32_tensors() {
    let mut ar = TorchArchive::open(common::adapter_pth()).unwrap();
    assert_eq!(ar.archive_name(), "model2_15_14");
    let sd = ar.state_dict(&[]).unwrap();
    assert_eq!(sd.len(), 6);
    let mut total = 0;
    for ((name, t), e) in sd.iter().zip(&EXPECTED) {
        assert_eq!(name, e.name);
        assert_eq!(t.dtype, DType::F32, "{name}");
        assert_eq!(t.shape, e.shape, "{name}");
        assert_eq!(hex(&Sha256::digest(&t.data)), e.sha256, "{name} bytes");
        let v = t.to_f32_vec().unwrap();
        assert_eq!(
            (v[0] as f64, v[v.len() - 1] as f64),
            e.first_last,
            "{name} first/last"
        );
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let std = (v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!(
            (mean - e.stats.0).abs() <= half_ulp_2sig(e.stats.0),
            "{name} mean {mean}"
        );
        // The table gives std to three digits for some rows; two-digit tolerance covers both.
        assert!(
            (std - e.stats.1).abs() <= half_ulp_2sig(e.stats.1),
            "{name} std {std}"
        );
        total += t.numel();
    }
    assert_eq!(total, 390_264);
}

#[test]
fn adapter_converts_whole_as_a_plain_state_dict() {
    let mut ar = TorchArchive::open(common::adapter_pth()).unwrap();
    let opts = ConvertOptions {
        ema: false,
        dtype: OutDType::F32,
    };
    let conv = convert_archive(&mut ar, None, &opts).unwrap();
    assert_eq!(conv.kind, SourceKind::StateDict);
    assert!(conv.dropped.is_empty());
    let names: Vec<&str> = conv.tensors.iter().map(|(n, _)| n.as_str()).collect();
    let want: Vec<&str> = EXPECTED.iter().map(|e| e.name).collect();
    assert_eq!(names, want);
    for ((_, t), e) in conv.tensors.iter().zip(&EXPECTED) {
        assert_eq!(hex(&Sha256::digest(&t.data)), e.sha256);
    }
}
