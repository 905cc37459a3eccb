//! `weaver-golden` as a user runs it: exit status 0 and a PASS line on the shipped fixtures.

use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures")
}

fn run(dir: &str) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_weaver-golden"))
        .arg(fixtures().join(dir))
        .output()
        .expect("weaver-golden runs");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[test]
fn weaver_golden_passes_on_the_steer_fixture() {
    let (ok, text) = run("weaver-tiny-steer");
    assert!(
        ok && text.contains("PASS") && text.contains("best 2 (expected 2) ok"),
        "{text}"
    );
}

#[test]
fn weaver_golden_passes_on_the_pyramid_fixture() {
    let (ok, text) = run("weaver-tiny-pyramid");
    assert!(
        ok && text.contains("PASS") && text.contains("best 1 (expected 1) ok"),
        "{text}"
    );
}

#[test]
fn weaver_golden_dispatches_adapter_fixtures_to_the_adapter_check() {
    let (ok, text) = run("adapter");
    assert!(
        ok && text.contains("adapter fixture") && text.contains("PASS"),
        "{text}"
    );
}

#[test]
fn weaver_golden_fails_with_status_2_on_a_folder_that_is_not_a_fixture() {
    let out = Command::new(env!("CARGO_BIN_EXE_weaver-golden"))
        .arg(std::env::temp_dir().join("weaver-golden-no-such-dir"))
        .output()
        .expect("weaver-golden runs");
    assert_eq!(out.status.code(), Some(2));
}

/// The reference adapter fixture's cases repeated to `cases` rows (all [16, …] tensors), written as
/// a fixture folder in the same format; `poison` adds 0.1 rad to one expected joint of that row.
fn adapter_fixture_of(cases: usize, poison: Option<usize>) -> PathBuf {
    let src = fixtures().join("adapter");
    let bytes = std::fs::read(src.join("adapter_golden.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, t) in st.tensors() {
        assert_eq!(t.dtype(), safetensors::Dtype::F32);
        let shape = t.shape().to_vec();
        if shape.len() < 2 {
            owned.push((name, shape, t.data().to_vec()));
            continue;
        }
        let row = t.data().len() / shape[0];
        let mut data: Vec<u8> = (0..cases)
            .flat_map(|i| {
                let r = i % shape[0];
                t.data()[r * row..(r + 1) * row].to_vec()
            })
            .collect();
        if name == "future_joints" {
            if let Some(p) = poison {
                let at = p * row;
                let v = f32::from_le_bytes(data[at..at + 4].try_into().unwrap()) + 0.1;
                data[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
        let mut shape = shape;
        shape[0] = cases;
        owned.push((name, shape, data));
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(n, s, d)| {
            let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                .unwrap();
            (n.clone(), v)
        })
        .collect();
    let dir = std::env::temp_dir().join(format!(
        "weaver-golden-adapter-{cases}-{poison:?}-{}",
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
    dir
}

fn run_adapter(dir: &std::path::Path) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_weaver-golden"))
        .arg(dir)
        .arg("--adapter-weights")
        .arg(fixtures().join("../weights/weaver-action-adapter/model2_15_14.pth"))
        .output()
        .expect("weaver-golden runs");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code(), text)
}

/// An adapter fixture with more cases than one adapter batch (16) is checked whole, in batches:
/// it passes, and a wrong expected value in a row past the first batch fails it.
#[test]
fn weaver_golden_checks_adapter_fixtures_of_any_size() {
    let dir = adapter_fixture_of(37, None);
    let (code, text) = run_adapter(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("37 cases") && text.contains("PASS"), "{text}");

    let dir = adapter_fixture_of(37, Some(35));
    let (code, text) = run_adapter(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    assert_ne!(code, Some(0), "a wrong row 35 passed: {text}");
    assert!(!text.contains("PASS"), "{text}");
}
