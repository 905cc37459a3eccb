//! Configuration and weight loading reject what the port cannot run, naming the offending keys
//! and tensors; bf16 weights are widened on load.

use std::collections::HashMap;
use std::path::PathBuf;

use safetensors::{serialize, Dtype, View};
use weaver_model::golden::read_tensors;
use weaver_model::{ConfigError, LoadError, ModelConfig, WeaverModel};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/weaver-tiny-steer")
}

fn yaml() -> String {
    std::fs::read_to_string(dir().join("config.yaml")).unwrap()
}

fn unsupported_field(text: &str) -> &'static str {
    match ModelConfig::from_yaml_str(text) {
        Err(ConfigError::Unsupported { field, .. }) => field,
        other => panic!("expected Unsupported, got {other:?}"),
    }
}

#[test]
fn fixture_config_resolves_to_the_documented_shapes() {
    let c = ModelConfig::from_yaml_str(&yaml()).unwrap();
    assert_eq!((c.width, c.n_heads, c.head_dim, c.n_units), (64, 4, 16, 5));
    assert_eq!(
        (c.patches, c.features, c.grid_rows, c.grid_cols, c.rope_grid),
        (60, 256, 6, 10, 32)
    );
    assert_eq!(
        (c.ffn_hidden, c.tokens_per_frame(), c.prefix_frames()),
        (170, 123, 8)
    );
    assert_eq!((c.sprint_encoder_units, c.sprint_decoder_units), (2, 2));
}

#[test]
fn released_width_gives_the_reference_ffn_hidden() {
    let text = yaml()
        .replace("n_embed: 64", "n_embed: 1536")
        .replace("n_heads: 4", "n_heads: 16");
    let c = ModelConfig::from_yaml_str(&text).unwrap();
    assert_eq!((c.head_dim, c.ffn_hidden), (96, 4096));
}

#[test]
fn unsupported_values_are_rejected_with_the_key_named() {
    assert_eq!(
        unsupported_field(&yaml().replace("n_spatial: 1", "n_spatial: 2")),
        "model.n_spatial"
    );
    // 64 / 32 = 2 is not divisible by 4: the 2-D RoPE cannot split the head into two
    // rotate-half axes.
    assert_eq!(
        unsupported_field(&yaml().replace("n_heads: 4", "n_heads: 32")),
        "model.n_heads"
    );
    assert_eq!(
        unsupported_field(&yaml().replace("n_heads: 4", "n_heads: 5")),
        "model.n_heads"
    );
    assert_eq!(
        unsupported_field(&yaml().replace("n_layers: 10", "n_layers: 9")),
        "model.n_layers"
    );
    assert_eq!(
        unsupported_field(&yaml().replace("pyramid_schedule: linear", "pyramid_schedule: zigzag")),
        "inference.pyramid_schedule"
    );
    assert_eq!(
        unsupported_field(&yaml().replace("spatial_size: 4", "spatial_size: 5")),
        "im_encoder.spatial_size"
    );
    assert_eq!(
        unsupported_field(&yaml().replace("loss_target: v-pred", "loss_target: x-pred")),
        "model.loss_target"
    );
    assert!(matches!(
        ModelConfig::from_yaml_str("model: {}"),
        Err(ConfigError::Parse(_))
    ));
}

// Values that parse but give no usable model: a schedule without Euler steps or with NaN flow
// times, a discount outside (0, 1], a memory stride that sizes an unbounded ring, a prefix that
// leaves no row of the temporal RoPE table for an imagined frame.
#[test]
fn meaningless_schedule_discount_stride_and_prefix_values_are_rejected() {
    let power = |p: &str| {
        yaml()
            .replace("pyramid_schedule: linear", "pyramid_schedule: power")
            .replace(
                "pyramid_schedule_power: 0.5",
                &format!("pyramid_schedule_power: {p}"),
            )
    };
    for p in ["0", "-1.0", ".nan", ".inf"] {
        assert_eq!(
            unsupported_field(&power(p)),
            "inference.pyramid_schedule_power",
            "power {p}"
        );
    }
    ModelConfig::from_yaml_str(&power("2.0")).unwrap();
    let sigmoid = |k: &str, c: &str| {
        yaml()
            .replace("pyramid_schedule: linear", "pyramid_schedule: sigmoid")
            .replace(
                "pyramid_schedule_steepness: 5.0",
                &format!("pyramid_schedule_steepness: {k}"),
            )
            .replace(
                "pyramid_schedule_center: 0.5",
                &format!("pyramid_schedule_center: {c}"),
            )
    };
    assert_eq!(
        unsupported_field(&sigmoid("0.0", "0.5")),
        "inference.pyramid_schedule_steepness"
    );
    assert_eq!(
        unsupported_field(&sigmoid("5.0", ".nan")),
        "inference.pyramid_schedule_center"
    );
    ModelConfig::from_yaml_str(&sigmoid("-3.0", "0.2")).unwrap();
    // Values that pass as f64 but give 0/0 or τ ≡ 1 in the sampler's f32: a centre far outside
    // [0, 1], a nearly flat logistic, a power that rounds to 0 (all were accepted; the sigmoid
    // ones then failed the warm-up as "non-finite scores: check the weights").
    assert_eq!(
        unsupported_field(&sigmoid("5.0", "30.0")),
        "inference.pyramid_schedule_center"
    );
    assert_eq!(
        unsupported_field(&sigmoid("1.0e-9", "0.5")),
        "inference.pyramid_schedule_steepness"
    );
    assert_eq!(
        unsupported_field(&power("1.0e-50")),
        "inference.pyramid_schedule_power"
    );
    ModelConfig::from_yaml_str(&sigmoid("5.0", "1.5")).unwrap();
    for g in ["0.0", "1.5", "-0.5", ".nan"] {
        assert_eq!(
            unsupported_field(
                &yaml().replace("discount_factor: 0.995", &format!("discount_factor: {g}"))
            ),
            "model.discount_factor",
            "discount {g}"
        );
    }
    ModelConfig::from_yaml_str(&yaml().replace("discount_factor: 0.995", "discount_factor: 1.0"))
        .unwrap();
    // Without the key: the package config's 0.995, which the reference merges under every
    // checkpoint config (not its code's fallback 0.99, which that merge never lets it reach).
    let without: String = yaml()
        .lines()
        .filter(|l| !l.contains("discount_factor"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(without, yaml());
    assert_eq!(
        ModelConfig::from_yaml_str(&without).unwrap().discount,
        0.995
    );
    for t in ["0", "257", "100000000"] {
        assert_eq!(
            unsupported_field(&yaml().replace("t_memory: 5", &format!("t_memory: {t}"))),
            "t_memory",
            "t_memory {t}"
        );
    }
    // n_history 2: 253 memory frames leave one RoPE row for an imagined frame, 254 none.
    assert_eq!(
        unsupported_field(&yaml().replace("n_memory_frames: 6", "n_memory_frames: 254")),
        "n_memory_frames"
    );
    let c =
        ModelConfig::from_yaml_str(&yaml().replace("n_memory_frames: 6", "n_memory_frames: 253"))
            .unwrap();
    assert_eq!(c.prefix_frames(), 255);
}

fn write_variant(
    edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f32>)>),
    dtype: Dtype,
) -> Vec<u8> {
    let mut ts: Vec<(String, Vec<usize>, Vec<f32>)> =
        read_tensors(&dir().join("model.safetensors"))
            .unwrap()
            .into_iter()
            .map(|(n, t)| (n, t.shape, t.data))
            .collect();
    edit(&mut ts);
    struct T(Dtype, Vec<usize>, Vec<u8>);
    impl View for &T {
        fn dtype(&self) -> Dtype {
            self.0
        }
        fn shape(&self) -> &[usize] {
            &self.1
        }
        fn data(&self) -> std::borrow::Cow<'_, [u8]> {
            std::borrow::Cow::Borrowed(&self.2)
        }
        fn data_len(&self) -> usize {
            self.2.len()
        }
    }
    let owned: Vec<(String, T)> = ts
        .into_iter()
        .map(|(n, s, v)| {
            let bytes = match dtype {
                Dtype::BF16 => v
                    .iter()
                    .flat_map(|x| ((x.to_bits() >> 16) as u16).to_le_bytes())
                    .collect(),
                _ => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            };
            (n, T(dtype, s, bytes))
        })
        .collect();
    serialize(
        owned.iter().map(|(n, t)| (n.as_str(), t)),
        None::<HashMap<String, String>>,
    )
    .unwrap()
}

fn config() -> ModelConfig {
    ModelConfig::from_yaml_str(&yaml()).unwrap()
}

#[test]
fn missing_unexpected_and_mis_shaped_tensors_are_all_named() {
    let bytes = write_variant(
        |ts| {
            ts.retain(|(n, _, _)| n != "wm.ln_f.weight");
            ts.push(("wm.surprise".into(), vec![2], vec![0.0, 0.0]));
            let t = ts
                .iter_mut()
                .find(|(n, _, _)| n == "rm.net.out_prj.c_proj.bias")
                .unwrap();
            *t = (t.0.clone(), vec![2], vec![0.0, 0.0]);
        },
        Dtype::F32,
    );
    match WeaverModel::from_safetensors_bytes(config(), &bytes) {
        Err(LoadError::Mismatch {
            missing,
            unexpected,
            mis_shaped,
        }) => {
            assert_eq!(missing, vec!["wm.ln_f.weight".to_string()]);
            assert_eq!(unexpected, vec!["wm.surprise".to_string()]);
            assert_eq!(
                mis_shaped,
                vec![("rm.net.out_prj.c_proj.bias".to_string(), vec![1], vec![2])]
            );
        }
        other => panic!("expected Mismatch, got {other:?}"),
    }
}

#[test]
fn config_with_more_units_than_the_file_reports_the_missing_blocks() {
    let text = yaml().replace("n_layers: 10", "n_layers: 12");
    let cfg = ModelConfig::from_yaml_str(&text).unwrap();
    match WeaverModel::load(cfg, dir().join("model.safetensors")) {
        Err(LoadError::Mismatch { missing, .. }) => {
            assert_eq!(missing.len(), 22, "one unit = 2 blocks × 11 tensors");
            assert!(missing
                .iter()
                .all(|n| n.starts_with("wm.self_attn_blocks.5.")));
        }
        other => panic!("expected Mismatch, got {other:?}"),
    }
}

#[test]
fn bf16_weights_load_as_their_exact_f32_widening() {
    let bf16 =
        WeaverModel::from_safetensors_bytes(config(), &write_variant(|_| {}, Dtype::BF16)).unwrap();
    let truncated = write_variant(
        |ts| {
            ts.iter_mut().for_each(|(_, _, v)| {
                v.iter_mut()
                    .for_each(|x| *x = f32::from_bits(x.to_bits() & 0xffff_0000))
            })
        },
        Dtype::F32,
    );
    let f32m = WeaverModel::from_safetensors_bytes(config(), &truncated).unwrap();
    assert_eq!(bf16.model_id(), f32m.model_id());
    let full = WeaverModel::load(config(), dir().join("model.safetensors")).unwrap();
    assert_ne!(full.model_id(), f32m.model_id());
}

#[test]
fn a_missing_file_is_an_io_error_with_the_path() {
    match WeaverModel::load(config(), dir().join("nope.safetensors")) {
        Err(LoadError::Io { path, .. }) => assert!(path.ends_with("nope.safetensors")),
        other => panic!("expected Io, got {other:?}"),
    }
}

fn reshaped(name: &str, shape: Vec<usize>, values: Vec<f32>) -> Vec<u8> {
    write_variant(
        |ts| {
            let t = ts.iter_mut().find(|(n, _, _)| n == name).unwrap();
            (t.1, t.2) = (shape, values);
        },
        Dtype::F32,
    )
}

fn mis_shaped_names(bytes: &[u8]) -> Vec<(String, Vec<usize>)> {
    match WeaverModel::from_safetensors_bytes(config(), bytes) {
        Err(LoadError::Mismatch { mis_shaped, .. }) => mis_shaped
            .into_iter()
            .map(|(name, _, found)| (name, found))
            .collect(),
        other => panic!("expected Mismatch, got {other:?}"),
    }
}

// The heads' embedding and task widths are read off tensor shapes. safetensors accepts a
// rank-0 tensor (1 element) and a zero-element one of any size, so neither may index a shape
// blindly nor set a width: [2^40, 0] would make every other head tensor 2^40 rows.
#[test]
fn head_widths_come_only_from_well_formed_matrices() {
    let states = "rm.net.inp_prj.states.c_proj.weight";
    let found = mis_shaped_names(&reshaped(states, vec![], vec![0.0]));
    assert_eq!(found, vec![(states.to_string(), vec![])]);
    let found = mis_shaped_names(&reshaped(states, vec![1 << 40, 0], vec![]));
    assert_eq!(found, vec![(states.to_string(), vec![1 << 40, 0])]);
    let task = "critic.net.inp_prj.task.c_fc.weight";
    let found = mis_shaped_names(&reshaped(task, vec![0, 1 << 50], vec![]));
    assert!(
        found.contains(&(task.to_string(), vec![0, 1 << 50])),
        "{found:?}"
    );
}

// Widths, depths and counts size the weight list, the RoPE tables and every workspace buffer,
// so each has a bound (well above the released model) and sums are checked: 10^12 layers made
// the loader format 10^13 names, a 2^20 width asked for a 12 TiB qkv buffer, an overflowing
// SPRINT sum panicked in debug builds and wrapped to "fits" in release.
#[test]
fn widths_depths_and_counts_beyond_the_port_limits_are_rejected() {
    let cases = [
        ("n_layers: 10", "n_layers: 1000000000000", "model.n_layers"),
        ("n_layers: 10", "n_layers: 130", "model.n_layers"),
        ("n_embed: 64", "n_embed: 1048576", "model.n_embed"),
        (
            "n_embed: 64",
            "n_embed: 4611686018427387904",
            "model.n_embed",
        ),
        ("n_hidden: 48", "n_hidden: 0", "model.n_hidden"),
        ("n_hidden: 48", "n_hidden: 1000000", "model.n_hidden"),
        ("n_states: 8", "n_states: 0", "dataset.n_states"),
        ("n_states: 8", "n_states: 100000", "dataset.n_states"),
        ("n_actions: 8", "n_actions: 0", "dataset.n_actions"),
        ("n_actions: 8", "n_actions: 100000", "dataset.n_actions"),
        ("val_steps: 4", "val_steps: 65537", "model.val_steps"),
        (
            "pyramid_stagger_width: 0",
            "pyramid_stagger_width: 1099511627776",
            "inference.pyramid_stagger_width",
        ),
        (
            "sprint_decoder_blocks: 2",
            "sprint_decoder_blocks: 18446744073709551615",
            "model.sprint_encoder_blocks",
        ),
        (
            "  - exterior_1_left\n",
            "  - exterior_1_left\n  - a\n  - b\n  - c\n  - d\n  - e\n  - f\n  - g\n",
            "dataset.img_keys",
        ),
    ];
    for (from, to, field) in cases {
        let text = yaml().replace(from, to);
        assert_ne!(text, yaml(), "{from} not in the fixture config");
        assert_eq!(unsupported_field(&text), field, "{to}");
    }
    // The limits leave the released architecture (and more) loadable.
    let big = yaml()
        .replace("n_embed: 64", "n_embed: 8192")
        .replace("n_heads: 4", "n_heads: 64")
        .replace("n_layers: 10", "n_layers: 128")
        .replace("n_hidden: 48", "n_hidden: 8192");
    ModelConfig::from_yaml_str(&big).unwrap();
}

// Image size, patch pooling and the frame prefix size the RoPE tables and the context before
// any weight is read: a 2^61 spatial_size overflowed 8 · s (release: a division by zero), a
// 32 000 000-pixel side asked the spatial RoPE table for 64 TB, and a u64::MAX memory count
// overflowed the prefix sum.
#[test]
fn image_pooling_and_prefix_values_are_checked_before_anything_is_sized() {
    let image = |rows: &str, cols: &str| {
        yaml().replace("  - 192\n  - 320", &format!("  - {rows}\n  - {cols}"))
    };
    let cases = [
        (
            yaml().replace("spatial_size: 4", "spatial_size: 2305843009213693952"),
            "im_encoder.spatial_size",
        ),
        (
            yaml().replace("spatial_size: 4", "spatial_size: 0"),
            "im_encoder.spatial_size",
        ),
        (
            image("0", "0").replace("spatial_size: 4", "spatial_size: 1073741824"),
            "dataset.image_size",
        ),
        (image("32000000", "32000000"), "dataset.image_size"),
        (image("0", "0"), "dataset.image_size"),
        (image("0", "320"), "dataset.image_size"),
        // 8192 / 32 = 256 per side: 65 536 patches, within the side limit, beyond the count.
        (image("8192", "8192"), "dataset.image_size"),
        (
            yaml().replace(
                "n_memory_frames: 6",
                "n_memory_frames: 18446744073709551615",
            ),
            "n_memory_frames",
        ),
        (
            yaml().replace("n_history: 2", "n_history: 18446744073709551615"),
            "n_memory_frames",
        ),
    ];
    for (text, field) in cases {
        assert_ne!(text, yaml());
        assert_eq!(unsupported_field(&text), field);
    }
    // The largest patch grid and latent per view that the limits allow still resolve.
    let c = ModelConfig::from_yaml_str(&image("2048", "2048")).unwrap();
    assert_eq!((c.patches, c.patches * c.features), (4096, 1 << 20));
}

// safetensors 0.8.0 sums the last data offset and the header size unchecked: eight contiguous
// 2^61 − 1-byte tensors ending at 2^64 − 8 (a 900-byte file, no data) overflowed that sum,
// a panic in test and debug builds.
#[test]
fn data_offsets_past_the_file_are_a_format_error() {
    let size = (1u64 << 61) - 1;
    let entries: Vec<String> = (0..8)
        .map(|i| {
            format!(
                "\"t{i}\":{{\"dtype\":\"U8\",\"shape\":[{size}],\"data_offsets\":[{},{}]}}",
                i * size,
                (i + 1) * size
            )
        })
        .collect();
    let header = format!("{{{}}}", entries.join(","));
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend(header.as_bytes());
    match WeaverModel::from_safetensors_bytes(config(), &bytes) {
        Err(LoadError::Format(reason)) => assert!(reason.contains("data_offsets"), "{reason}"),
        other => panic!("expected Format, got {other:?}"),
    }
}

// A NaN or an infinity in a weight was loaded: only the daemon's warm-up caught it, through
// the advantages of one synthetic input, and without the tensor's name.
#[test]
fn non_finite_weights_are_refused_at_load_naming_the_tensor() {
    let cases = [
        ("critic.net.out_prj.c_proj.bias", 0, f32::NAN, Dtype::F32),
        ("wm.ln_f.weight", 3, f32::INFINITY, Dtype::F32),
        (
            "wm.self_attn_blocks.4.blocks.1.attn.qkv_proj.weight",
            17,
            f32::NEG_INFINITY,
            Dtype::BF16,
        ),
    ];
    for (tensor, at, value, dtype) in cases {
        let edit = |ts: &mut Vec<(String, Vec<usize>, Vec<f32>)>| {
            let t = ts.iter_mut().find(|(n, _, _)| n == tensor).unwrap();
            t.2[at] = value;
        };
        let bytes = write_variant(edit, dtype);
        match WeaverModel::from_safetensors_bytes(config(), &bytes) {
            Err(LoadError::NonFinite { name, index, .. }) => {
                assert_eq!((name.as_str(), index), (tensor, at))
            }
            other => panic!("{tensor}: expected NonFinite, got {:?}", other.map(|_| ())),
        }
        // The converter's path (already widened tensors) is checked the same way.
        let mut ts: Vec<(String, Vec<usize>, Vec<f32>)> =
            read_tensors(&dir().join("model.safetensors"))
                .unwrap()
                .into_iter()
                .map(|(n, t)| (n, t.shape, t.data))
                .collect();
        edit(&mut ts);
        match weaver_model::weights::TensorSet::from_f32_tensors(ts) {
            Err(LoadError::NonFinite { name, index, .. }) => {
                assert_eq!((name.as_str(), index), (tensor, at))
            }
            other => panic!("{tensor}: expected NonFinite, got {:?}", other.map(|_| ())),
        }
    }
    // Finite extremes load: the check is finiteness, not magnitude.
    let bytes = write_variant(
        |ts| {
            let t = ts
                .iter_mut()
                .find(|(n, _, _)| n == "wm.ln_f.weight")
                .unwrap();
            t.2[0] = f32::MAX;
        },
        Dtype::F32,
    );
    WeaverModel::from_safetensors_bytes(config(), &bytes).unwrap();
}

/// weaver-bench hands its random weights to the PyTorch reference port as a file: the tensors
/// `random_tensors` lists must be exactly the reference's (names and shapes of the fixture file,
/// which the reference wrote), and loading them must give the model `TensorSet::random` builds.
#[test]
fn random_tensors_are_the_reference_names_and_rebuild_the_random_model() {
    use std::sync::atomic::AtomicBool;
    use weaver_model::weights::TensorSet;
    use weaver_model::{imagine_and_score, NoiseSource, PlanInputs, PlanSettings, Workspace};

    let c = ModelConfig::from_yaml_str(&yaml()).unwrap();
    let listed = TensorSet::random_tensors(7, 32, &c).unwrap();
    let file = read_tensors(&dir().join("model.safetensors")).unwrap();
    let mut want: Vec<(String, Vec<usize>)> = file
        .iter()
        .map(|(n, t)| (n.clone(), t.shape.clone()))
        .collect();
    let mut got: Vec<(String, Vec<usize>)> = listed
        .iter()
        .map(|(n, s, _)| (n.clone(), s.clone()))
        .collect();
    want.sort();
    got.sort();
    assert_eq!(got, want);

    let synth = WeaverModel::from_tensor_set(c.clone(), TensorSet::random(7, 32)).unwrap();
    let loaded =
        WeaverModel::from_tensor_set(c.clone(), TensorSet::from_f32_tensors(listed).unwrap())
            .unwrap();
    let wave = |n: usize, f: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * f).sin()).collect() };
    let (b, h) = (3, 2);
    let kpf = c.latent_per_frame();
    let (ml, ms) = (
        wave(c.n_memory * kpf, 0.3),
        wave(c.n_memory * c.n_states, 0.1),
    );
    let (hl, hs) = (
        wave(c.n_history * kpf, 0.2),
        wave(c.n_history * c.n_states, 0.4),
    );
    let ha = wave(c.n_history * c.n_actions, 0.7);
    let (task, cand) = (wave(32, 0.5), wave(b * h * c.n_actions, 0.9));
    let inputs = PlanInputs {
        memory_latents: &ml,
        memory_states: &ms,
        history_latents: &hl,
        history_states: &hs,
        history_actions: &ha,
        task: &task,
        candidate_actions: &cand,
        last_history_actions: None,
    };
    let s = PlanSettings::from_config(&c, b, h);
    let cancel = AtomicBool::new(false);
    let mut advantages = Vec::new();
    for model in [&synth, &loaded] {
        let mut ws = Workspace::new(model, b, h);
        imagine_and_score(
            model,
            &mut ws,
            &inputs,
            &NoiseSource::Seeded(1),
            &s,
            &cancel,
        )
        .unwrap();
        advantages.push(ws.advantages().to_vec());
    }
    assert!(advantages[0].iter().all(|a| a.is_finite()));
    assert_eq!(
        advantages[0]
            .iter()
            .map(|a| a.to_bits())
            .collect::<Vec<_>>(),
        advantages[1]
            .iter()
            .map(|a| a.to_bits())
            .collect::<Vec<_>>()
    );
}

// The reference planner forces img_keys = [wrist_left, exterior_1_left]: the heads concatenate
// the views in that order, and a config listing them the other way round passed every rollout
// tensor of the fixture while its rewards, values and advantages were wrong (0.25, 0.30, 0.14).
#[test]
fn the_reference_views_in_the_other_order_are_refused() {
    let text = yaml();
    let swapped = text.replace(
        "  - wrist_left\n  - exterior_1_left",
        "  - exterior_1_left\n  - wrist_left",
    );
    assert_ne!(swapped, text);
    assert_eq!(unsupported_field(&swapped), "dataset.img_keys");
    // Views of another dataset keep their order.
    let other = text.replace(
        "  - wrist_left\n  - exterior_1_left",
        "  - cam_b\n  - cam_a",
    );
    assert_ne!(other, text);
    assert_eq!(
        ModelConfig::from_yaml_str(&other).unwrap().views,
        ["cam_b", "cam_a"]
    );
}

// YAML merge keys (`<<: *anchor`) are applied: serde_yaml 0.9 does not, so a discount given
// through a merge was dropped and the default 0.995 used.
#[test]
fn yaml_merge_keys_are_applied() {
    let text = yaml();
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("discount_factor:"))
        .map(str::to_string);
    let base = ModelConfig::from_yaml_str(&text).unwrap();
    let merged = match line {
        // The fixture sets it inside `model:`: move it into an anchored mapping merged there.
        Some(l) => format!(
            "common: &common\n  discount_factor: 0.5\n{}",
            text.replace(
                &l,
                &format!("{}<<: *common", &l[..l.len() - l.trim_start().len()])
            )
        ),
        None => format!(
            "common: &common\n  discount_factor: 0.5\n{}",
            text.replacen("model:\n", "model:\n  <<: *common\n", 1)
        ),
    };
    let c = ModelConfig::from_yaml_str(&merged).unwrap();
    assert_eq!(c.discount, 0.5, "{merged}");
    assert_ne!(base.discount, 0.5);
}

// A daemon before the namespace rule logged a config nested under `defaults:` with its planner
// settings written beside it (top-level `model: {val_steps}`, `inference:`), and planned with
// the nested values: replay reads such a logged file as it did, where the rule refuses it.
#[test]
fn a_logged_config_of_an_earlier_daemon_replays_as_it_was_read() {
    let nested: String = yaml()
        .replace("val_steps: 4", "val_steps: 16")
        .lines()
        .map(|l| format!("  {l}\n"))
        .collect();
    let logged = format!(
        "model:\n  val_steps: 4\ninference:\n  pyramid_stagger_width: 0\ndefaults:\n{nested}"
    );
    assert!(matches!(
        ModelConfig::from_yaml_str(&logged),
        Err(ConfigError::Layout(_))
    ));
    let c = ModelConfig::from_logged_yaml_str(&logged).unwrap();
    assert_eq!(
        c.val_steps, 16,
        "the nested value the earlier daemon planned with"
    );
    // A file the rule reads is read the same way by both.
    assert_eq!(
        ModelConfig::from_logged_yaml_str(&yaml()).unwrap(),
        ModelConfig::from_yaml_str(&yaml()).unwrap()
    );
}
