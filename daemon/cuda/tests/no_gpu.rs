//! Feature `cuda` on a machine without the NVIDIA driver: a typed error, never a panic.
//! (`cargo test -p weaver-cuda --features cuda --test no_gpu`; not part of the default build.)
#![cfg(feature = "cuda")]

use weaver_cuda::runtime::{probe, CudaError, CudaPlanner, PlannerSetup};
use weaver_cuda::{Maxima, ModelDims, Precision};

#[test]
fn without_a_driver_probe_and_setup_fail_with_no_driver() {
    if weaver_cuda::runtime::driver_present() {
        eprintln!("*** libcuda is present here: this test is for machines without a driver ***");
        return;
    }
    let e = probe().unwrap_err();
    assert!(matches!(e, CudaError::NoDriver), "{e:?}");
    assert!(e.to_string().contains("libcuda"), "{e}");
    let setup = PlannerSetup {
        dims: ModelDims::released(),
        views: vec!["wrist_left".into(), "exterior_1_left".into()],
        maxima: Maxima {
            batch: 4,
            horizon: 3,
            steps: 4,
            stagger: 0,
        },
        precision: Precision::Bf16,
        rope_spatial: (vec![], vec![]),
        rope_temporal: (vec![], vec![]),
    };
    let e = CudaPlanner::new(setup, &|_| None).err().unwrap();
    assert!(matches!(e, CudaError::NoDriver), "{e:?}");
}
