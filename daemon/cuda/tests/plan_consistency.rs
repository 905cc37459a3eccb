//! The launch plan is executable as written: every kernel's arguments match the C signature in
//! the kernel source (count and kind), and every buffer, weight and extent a kernel, GEMM or copy
//! touches exists in the buffer plan and fits in it. A wrong offset or a missing argument would
//! be a device fault or silent corruption on the GPU; here it is a test failure.

use weaver_cuda::buffers::BufferPlan;
use weaver_cuda::kernels::{KernelId, KERNELS_CU};
use weaver_cuda::launch::{Arg, DecisionShape, LaunchPlan, Op};
use weaver_cuda::{Maxima, ModelDims, Precision};

#[derive(Debug, PartialEq, Clone, Copy)]
enum Param {
    Ptr,
    Int,
    Long,
    Float,
    Double,
}

fn signature(base: &str) -> Vec<Param> {
    let key = format!("KNAME({base})(");
    let start = KERNELS_CU
        .find(&key)
        .unwrap_or_else(|| panic!("{key} not in source"))
        + key.len();
    let end = start + KERNELS_CU[start..].find(')').unwrap();
    KERNELS_CU[start..end]
        .split(',')
        .map(|p| {
            let p = p.trim();
            if p.contains('*') {
                Param::Ptr
            } else if p.starts_with("int ") {
                Param::Int
            } else if p.starts_with("long ") {
                Param::Long
            } else if p.starts_with("float ") {
                Param::Float
            } else if p.starts_with("double ") {
                Param::Double
            } else {
                panic!("unparsed parameter {p:?} of {base}")
            }
        })
        .collect()
}

fn kind(a: &Arg) -> Param {
    match a {
        Arg::Buf(..) | Arg::Null => Param::Ptr,
        Arg::I32(_) => Param::Int,
        Arg::I64(_) => Param::Long,
        Arg::F32(_) => Param::Float,
        Arg::F64(_) => Param::Double,
    }
}

fn tiny() -> ModelDims {
    ModelDims {
        width: 64,
        heads: 4,
        head_dim: 16,
        units: 5,
        encoder_units: 2,
        decoder_units: 2,
        ffn_hidden: 170,
        views: 2,
        patches: 60,
        features: 256,
        rope_grid: 32,
        n_states: 8,
        n_actions: 8,
        n_history: 2,
        n_memory: 6,
        head_hidden: 48,
        head_embed: 64,
        task_dim: 32,
        discount: 0.995,
    }
}

fn check(dims: &ModelDims, maxima: Maxima, shape: DecisionShape, precision: Precision) {
    let views = ["wrist_left", "exterior_1_left"];
    let names: Vec<String> = views.iter().map(|s| s.to_string()).collect();
    let bufs = BufferPlan::new(dims, maxima, precision, &views);
    let plan = LaunchPlan::new(dims, shape, precision, &names);
    let elems = |name: &str| -> usize {
        bufs.get(name)
            .unwrap_or_else(|| panic!("{name} is not in the buffer plan"))
            .elems
    };
    let mut kernels = 0;
    let mut gemms = 0;
    for phase in &plan.phases {
        for op in &phase.ops {
            match op {
                Op::Kernel(k) => {
                    kernels += 1;
                    let sig = signature(k.kernel.base_name());
                    let got: Vec<Param> = k.args.iter().map(kind).collect();
                    assert_eq!(got, sig, "{:?} ({})", k.kernel, k.note);
                    for a in &k.args {
                        if let Arg::Buf(name, off) = a {
                            assert!(*off < elems(name), "{name}+{off} in {}", k.note);
                        }
                    }
                    assert!(k.grid.0 >= 1 && k.block >= 1 && k.block <= 1024);
                }
                Op::Gemm(g) => {
                    gemms += 1;
                    let w = elems(&g.w);
                    assert_eq!(w, g.n * g.k, "weight {} is (n, k)", g.w);
                    let span = |o: &weaver_cuda::gemm::Operand, cols: usize| {
                        o.off + (g.batch - 1) * o.stride + (g.m - 1) * o.ld + cols
                    };
                    assert!(g.a.ld >= g.k && g.d.ld >= g.n, "{g:?}");
                    assert!(span(&g.a, g.k) <= elems(g.a.buf), "A of {g:?}");
                    assert!(span(&g.d, g.n) <= elems(g.d.buf), "D of {g:?}");
                    if g.batch > 1 {
                        // Items of a batched output never overlap.
                        assert!(g.d.stride >= (g.m - 1) * g.d.ld + g.n, "{g:?}");
                    }
                }
                Op::Copy {
                    src, dst, elems: n, ..
                } => {
                    assert!(src.1 + n <= elems(src.0), "{src:?} + {n}");
                    assert!(dst.1 + n <= elems(dst.0), "{dst:?} + {n}");
                }
            }
        }
    }
    assert!(kernels > 0 && gemms > 0);
    // Every kernel of the plan is one the module exports.
    for k in KernelId::ALL {
        let _ = signature(k.base_name());
    }
}

#[test]
fn every_argument_matches_its_kernel_signature_and_every_extent_fits() {
    let m = Maxima {
        batch: 8,
        horizon: 3,
        steps: 16,
        stagger: 1,
    };
    for precision in [Precision::F32, Precision::Bf16] {
        for batch in [1, 4, 8] {
            for (steps, stagger) in [(4, 0), (16, 1)] {
                let shape = DecisionShape {
                    batch,
                    horizon: 3,
                    steps,
                    stagger,
                };
                check(&ModelDims::released(), m, shape, precision);
                check(&tiny(), m, shape, precision);
            }
        }
    }
    // h = 1 and a planner horizon below the maximum use prefixes of the buffers.
    let small = DecisionShape {
        batch: 2,
        horizon: 1,
        steps: 2,
        stagger: 0,
    };
    check(&tiny(), m, small, Precision::F32);
}
