//! The GPU-independent plans against numbers derived by hand (doc §3.7 parameter table, §4.3 KV
//! cache size, §11 block cost) and against the fixtures' own weight files.

use weaver_cuda::buffers::{BufferKind, BufferPlan, DType};
use weaver_cuda::gemm::GemmShape;
use weaver_cuda::launch::{DecisionShape, Issue, LaunchPlan, Op, PhaseKind};
use weaver_cuda::weights::weight_specs;
use weaver_cuda::{Maxima, ModelDims, Precision};

const VIEWS: [&str; 2] = ["wrist_left", "exterior_1_left"];

fn fixtures() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures")
}

/// weaver-tiny-* (config.yaml): n_embed 64, 4 heads, 10 ST blocks, spatial_size 4 on 192×320
/// → 6×10 = 60 patches of 16·4² = 256 features, n_hidden 48, task vector 32 (from the weights).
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

/// weaver-bench's cpu-small: the tiny config at width 192 (ffn int(8/3·192) = 512).
fn cpu_small() -> ModelDims {
    ModelDims {
        width: 192,
        head_dim: 48,
        ffn_hidden: 512,
        head_embed: 192,
        ..tiny()
    }
}

fn safetensors_header(path: &std::path::Path) -> serde_json::Map<String, serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let v: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    v.as_object().unwrap().clone()
}

#[test]
fn weight_list_is_exactly_the_fixture_state_dict_less_the_unused_mask_token() {
    for fixture in ["weaver-tiny-steer", "weaver-tiny-pyramid"] {
        let header = safetensors_header(&fixtures().join(fixture).join("model.safetensors"));
        let mut file: Vec<(String, Vec<usize>)> = header
            .iter()
            .filter(|(k, _)| *k != "__metadata__" && *k != "wm.mask_token")
            .map(|(k, v)| {
                let shape = v["shape"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_u64().unwrap() as usize)
                    .collect();
                (k.clone(), shape)
            })
            .collect();
        let mut ours: Vec<(String, Vec<usize>)> = weight_specs(&tiny(), &VIEWS)
            .into_iter()
            .map(|w| (w.name, w.shape))
            .collect();
        file.sort();
        ours.sort();
        assert_eq!(ours.len(), 180, "{fixture}");
        assert_eq!(ours, file, "{fixture}");
    }
}

// Doc §3.7: FlowWM 914,936,320 parameters including the unused mask token (1536), rm and critic
// 6,899,713 each → 928,734,210 uploaded. Vectors (biases, norm weights) by hand: per ST block
// 4·1536 + 2·96 + 8192 = 14,528 (×32 = 464,896); fusion bias + ln_f 3,072; each projector set
// 2·1536 + 2·(512 + 1536) = 7,168 (×2); each head 2·1536 + 3·(512 + 1536) + 512 + 1 = 9,729 (×2)
// → 501,762 f32 vectors and 928,232,448 matrix elements.
#[test]
fn released_weights_take_1_86_gb_in_bf16_and_3_71_gb_in_f32() {
    let d = ModelDims::released();
    let m = Maxima {
        batch: 8,
        horizon: 3,
        steps: 16,
        stagger: 1,
    };
    let specs = weight_specs(&d, &VIEWS);
    let total: usize = specs.iter().map(|w| w.elems()).sum();
    assert_eq!(total, 928_734_210);
    let bf16 = BufferPlan::new(&d, m, Precision::Bf16, &VIEWS);
    assert_eq!(
        bf16.data_bytes(BufferKind::Weights),
        928_232_448 * 2 + 501_762 * 4
    );
    let f32 = BufferPlan::new(&d, m, Precision::F32, &VIEWS);
    assert_eq!(f32.data_bytes(BufferKind::Weights), 928_734_210 * 4);
    // Norm weights stay f32 in bf16 mode; Linear weights follow the precision.
    assert_eq!(bf16.get("wm.ln_f.weight").unwrap().dtype, DType::F32);
    assert_eq!(
        bf16.get("wm.self_attn_blocks.3.blocks.1.ffn.c_fc.weight")
            .unwrap()
            .dtype,
        DType::Bf16
    );
    // Padding to 256 B adds < 256 B per tensor.
    let padded = bf16.bytes(BufferKind::Weights);
    let raw = bf16.data_bytes(BufferKind::Weights);
    assert!(padded >= raw && padded < raw + 256 * specs.len());
}

// Doc §4.3: K and V of 16 units × 8 prefix frames × 483 tokens × 1536 = 94,961,664 elements each,
// batch 1 (shared by every candidate): 362.25 MiB in bf16 for both.
#[test]
fn released_kv_cache_is_batch_one_and_362_mib_in_bf16() {
    let d = ModelDims::released();
    for batch in [1, 8] {
        let m = Maxima {
            batch,
            horizon: 3,
            steps: 4,
            stagger: 0,
        };
        let p = BufferPlan::new(&d, m, Precision::Bf16, &VIEWS);
        assert_eq!(p.get("k_cache").unwrap().elems, 94_961_664);
        assert_eq!(p.bytes(BufferKind::KvCache), 379_846_656);
        assert_eq!(
            BufferPlan::new(&d, m, Precision::F32, &VIEWS).bytes(BufferKind::KvCache),
            759_693_312
        );
    }
}

// B_max 8, h_max 3 → the largest pass is the 24-frame future pass (> 8 prefix frames):
// 24 · 483 = 11,592 rows. x: 11,592 · 1536 · 4 B = 71,221,248 B; FFN pre-activation
// 11,592 · 8192 · 4 B = 379,846,656 B. Totals per kind summed by hand per buffer (256 B padded).
#[test]
fn released_activation_and_latent_budgets_at_b8_h3() {
    let d = ModelDims::released();
    let m = Maxima {
        batch: 8,
        horizon: 3,
        steps: 16,
        stagger: 1,
    };
    let p = BufferPlan::new(&d, m, Precision::Bf16, &VIEWS);
    assert_eq!(p.get("x").unwrap().bytes(), 71_221_248);
    assert_eq!(p.get("ffn").unwrap().bytes(), 379_846_656);
    assert_eq!(p.get("qkv_act").unwrap().bytes(), 11_592 * 4608 * 2);
    assert_eq!(p.bytes(BufferKind::Activations), 1_081_812_224);
    assert_eq!(p.bytes(BufferKind::Latents), 13_789_952);
    assert_eq!(p.bytes(BufferKind::Tables), 190_976);
    assert_eq!(p.bytes(BufferKind::PinnedHost), 3_938_048);
    let f = BufferPlan::new(&d, m, Precision::F32, &VIEWS);
    assert_eq!(f.bytes(BufferKind::Activations), 1_427_572_480);
    // Everything fits an 80 GB card with room: weights + activations + cache + rest.
    assert!(p.device_bytes() < 4 << 30, "{}", p.summary());
    assert!(f.device_bytes() < 7 << 30, "{}", f.summary());
}

// Tiny at B 8, h 3: 24 frames · 123 tokens = 2,952 rows; K/V 5 · 8 · 123 · 64 = 314,880 each.
#[test]
fn tiny_and_cpu_small_budgets() {
    let m = Maxima {
        batch: 8,
        horizon: 3,
        steps: 4,
        stagger: 0,
    };
    let p = BufferPlan::new(&tiny(), m, Precision::F32, &VIEWS);
    assert_eq!(p.get("x").unwrap().elems, 2_952 * 64);
    assert_eq!(p.get("k_cache").unwrap().elems, 314_880);
    assert_eq!(p.bytes(BufferKind::KvCache), 2_519_040);
    assert_eq!(p.bytes(BufferKind::Activations), 18_238_464);
    assert_eq!(p.bytes(BufferKind::Latents), 12_004_352);
    // cpu-small: 3× the width → 3× the cache; FFN 2·512 wide on 2,952 rows.
    let s = BufferPlan::new(&cpu_small(), m, Precision::F32, &VIEWS);
    assert_eq!(s.bytes(BufferKind::KvCache), 3 * 2_519_040);
    assert_eq!(s.get("ffn").unwrap().elems, 2_952 * 1024);
    // With B_max 1 the 8-frame prefix is the largest pass.
    let one = Maxima { batch: 1, ..m };
    let p1 = BufferPlan::new(&tiny(), one, Precision::F32, &VIEWS);
    assert_eq!(p1.get("x").unwrap().elems, 8 * 123 * 64);
}

fn released_plan(batch: usize, steps: usize, stagger: usize) -> LaunchPlan {
    let views: Vec<String> = VIEWS.iter().map(|s| s.to_string()).collect();
    LaunchPlan::new(
        &ModelDims::released(),
        DecisionShape {
            batch,
            horizon: 3,
            steps,
            stagger,
        },
        Precision::Bf16,
        &views,
    )
}

#[test]
fn launch_plan_phases_graphs_and_counts() {
    let p = released_plan(4, 4, 0);
    let kinds: Vec<PhaseKind> = p.phases.iter().map(|p| p.kind).collect();
    use PhaseKind::*;
    assert_eq!(kinds, vec![Upload, Init, Prefix, Step, Heads, Download]);
    assert_eq!(p.phase(Upload).issue, Issue::Direct);
    assert_eq!(p.phase(Prefix).issue, Issue::Graph);
    assert_eq!(p.phase(Step).issue, Issue::Graph);
    assert_eq!(p.phase(Step).replays, 4);
    assert_eq!(released_plan(4, 4, 1).phase(Step).replays, 6);
    // Per ST block 9 ops (norm, qkv, QK-norm+RoPE, attention, out, norm, fc, SwiGLU, proj);
    // 32 blocks + x_enc copy + fusion (concat, GEMM) = 291 trunk ops.
    // Step: stage 1 + embed (2 view GEMMs + 2 × MLP(GEMM, GELU, GEMM) + time token) 9 + trunk
    // 291 + decode (ln_f, 2 views, state) 4 + Euler + step advance = 307.
    assert_eq!(p.phase(Step).ops.len(), 307);
    // Prefix: step reset + stage + embed for both projector sets (2 × 8 + 1) + trunk = 310.
    assert_eq!(p.phase(Prefix).ops.len(), 310);
    let (all, graphed) = p.launch_counts();
    assert_eq!(
        all - graphed,
        8 + 3,
        "only the pinned copies (8 inputs, 3 outputs) are issued directly"
    );
    // The temporal blocks of the prefix write the cache, those of the steps only read it.
    let notes = |k| {
        p.phase(k)
            .ops
            .iter()
            .filter_map(|o| match o {
                Op::Kernel(l) if l.note.contains("K/V → cache") => Some(()),
                _ => None,
            })
            .count()
    };
    assert_eq!(notes(Prefix), 16);
    assert_eq!(notes(Step), 0);
}

// Doc §11: 56.62 MFLOP per token row per ST block in the trunk GEMMs (2·D·3D + 2·D² + 2·D·2hid +
// 2·hid·D = 56,623,104 at D 1536, hid 4096). B 4, h 3: 12 · 483 = 5,796 rows per step.
#[test]
fn gemm_flops_and_dominant_shape_match_the_hand_count() {
    let p = released_plan(4, 4, 0);
    let step_trunk: f64 = p
        .phase(PhaseKind::Step)
        .ops
        .iter()
        .filter_map(|o| match o {
            Op::Gemm(g) if g.w.starts_with("wm.self_attn_blocks.") => Some(g.flops()),
            _ => None,
        })
        .sum();
    assert_eq!(step_trunk, 5_796.0 * 32.0 * 56_623_104.0);
    let shapes = p.gemm_shapes();
    // FFN input projection (B·h·N × D)·(D × 2·hidden), as the CPU's cost::dominant_gemm.
    assert_eq!(
        shapes[0].shape,
        GemmShape {
            m: 5_796,
            n: 8_192,
            k: 1_536,
            batch: 1
        }
    );
    assert_eq!(shapes[0].launches, 4 * 32);
    // Total GEMM work: the prefix (8 frames, 3,864 rows) once plus four steps; the trunk
    // dominates: > 0.95 of all GEMM FLOP are trunk + fusion.
    let total = p.gemm_flops();
    let prefix_trunk = 3_864.0 * 32.0 * 56_623_104.0;
    let fusion = (3_864.0 + 4.0 * 5_796.0) * 2.0 * 3_072.0 * 1_536.0;
    let trunk = prefix_trunk + 4.0 * step_trunk + fusion;
    assert!(trunk / total > 0.95 && trunk < total, "{trunk} / {total}");
}

#[test]
fn maxima_and_dims_are_validated() {
    let d = ModelDims::released();
    assert!(d.validate().is_ok());
    assert!(tiny().validate().is_ok());
    let bad = ModelDims {
        head_dim: 160,
        heads: 8,
        width: 1280,
        ..d.clone()
    };
    assert!(bad.validate().is_err(), "d_h > 128 is refused");
    let m = Maxima {
        batch: 1,
        horizon: 249,
        steps: 4,
        stagger: 0,
    };
    assert!(m.validate(&d).is_err(), "8 + 249 > 256 temporal positions");
    assert!(Maxima { horizon: 248, ..m }.validate(&d).is_ok());
    assert!(Maxima { batch: 0, ..m }.validate(&d).is_err());
    assert_eq!(Precision::parse("bf16").unwrap(), Precision::Bf16);
    assert!(Precision::parse("fp8").is_err());
}
