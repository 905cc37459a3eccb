//! The NVRTC kernel sources compile to sm_90 PTX (clang's CUDA front end standing in for NVRTC,
//! with the built-ins NVRTC provides spelled out in `CLANG_CHECK_PRELUDE`), warning-free, and
//! export every kernel of the launch plan in both precisions. This checks syntax, types and
//! the exported names only: nothing here runs a kernel.
//!
//! Needs clang ≥ 16 (sm_90); tools/test.sh installs clang-19. Skipped with a loud message when
//! no clang is found, except under CI (CI=true), where that is a failure.

use std::process::Command;

use weaver_cuda::kernels::{source, KernelId, CLANG_CHECK_PRELUDE};
use weaver_cuda::Precision;

fn find_clang() -> Option<String> {
    for c in ["clang-19", "clang-18", "clang-17", "clang-16", "clang"] {
        let ok = Command::new(c)
            .arg("--version")
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if ok {
            return Some(c.to_string());
        }
    }
    None
}

#[test]
fn kernel_sources_compile_to_ptx() {
    let Some(clang) = find_clang() else {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("clang not found under CI: tools/test.sh must install clang-19");
        }
        eprintln!(
            "\n*** SKIPPED kernel_sources_compile_to_ptx: no clang (apt-get install clang-19) ***\n"
        );
        return;
    };
    let dir = std::env::temp_dir().join(format!("weaver-cuda-ptx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for precision in [Precision::F32, Precision::Bf16] {
        let cu = dir.join(format!("weaver_{}.cu", precision.suffix()));
        let ptx = dir.join(format!("weaver_{}.ptx", precision.suffix()));
        std::fs::write(&cu, format!("{CLANG_CHECK_PRELUDE}{}", source(precision))).unwrap();
        let out = Command::new(&clang)
            .args([
                "-x",
                "cuda",
                "--cuda-device-only",
                "-nocudainc",
                "-nocudalib",
            ])
            .args(["--cuda-gpu-arch=sm_90", "-Xclang", "-target-feature"])
            .args(["-Xclang", "+ptx80", "-O2", "-Wall", "-S", "-o"])
            .arg(&ptx)
            .arg(&cu)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "{clang} failed on {precision:?}:\n{stderr}"
        );
        assert!(
            !stderr.contains("warning"),
            "{precision:?} warnings:\n{stderr}"
        );
        let text = std::fs::read_to_string(&ptx).unwrap();
        for k in KernelId::ALL {
            let entry = format!(".entry {}(", k.symbol(precision));
            assert!(text.contains(&entry), "{entry} missing from the PTX");
        }
        // The other precision's names are not in this unit.
        let other = match precision {
            Precision::F32 => Precision::Bf16,
            Precision::Bf16 => Precision::F32,
        };
        assert!(!text.contains(&KernelId::RmsNorm.symbol(other)));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
