//! Values that are finite but outside what the fields mean: latents and task embeddings beyond
//! their magnitude bound (the model's f32 arithmetic would tie or overflow on them), enum codes
//! without a meaning, and padding that is not zero. Each is refused with the field and index it
//! names, in the same pass as the finiteness check.

use shm_types::error::ValidationError as E;
use shm_types::limits::*;

mod messages;
use messages::*;

#[test]
fn latents_beyond_their_bound_are_out_of_range_at_their_flat_index() {
    // The bound itself passes, on either sign.
    let mut f = frame();
    f.latents[7] = MAX_LATENT_ABS;
    f.latents[8] = -MAX_LATENT_ABS;
    assert_eq!(f.validate(), Ok(()));

    // View 1, token 2, feature 5: 15 360 + 2·64 + 5.
    for bad in [1e30, -1e30, f32::MAX, MAX_LATENT_ABS * 1.001] {
        let mut f = frame();
        f.view_mut(1)[2 * 64 + 5] = bad;
        assert_eq!(
            f.validate(),
            Err(E::OutOfRange {
                field: "latents",
                index: 15_493
            }),
            "{bad}"
        );
    }

    // One pass: the first offending element is named, whichever rule it breaks.
    let mut f = frame();
    f.latents[3] = 1e30;
    f.latents[4] = f32::NAN;
    assert_eq!(
        f.validate(),
        Err(E::OutOfRange {
            field: "latents",
            index: 3
        })
    );
    let mut f = frame();
    f.latents[3] = f32::NAN;
    f.latents[4] = 1e30;
    assert_eq!(
        f.validate(),
        Err(E::NonFinite {
            field: "latents",
            index: 3
        })
    );

    // Unused elements are not inspected.
    let mut f = frame();
    f.n_views = 1;
    f.latents[15_360] = 1e30;
    assert_eq!(f.validate(), Ok(()));
}

#[test]
fn task_embeddings_beyond_their_bound_are_out_of_range_at_their_index() {
    let mut t = task();
    t.embedding[1] = -MAX_TASK_EMBEDDING_ABS;
    assert_eq!(t.validate(), Ok(()));
    let mut t = task();
    t.embedding[0] = 1e30;
    assert_eq!(
        t.validate(),
        Err(E::OutOfRange {
            field: "embedding",
            index: 0
        })
    );
    let mut t = task();
    t.embedding[767] = -1e5;
    assert_eq!(
        t.validate(),
        Err(E::OutOfRange {
            field: "embedding",
            index: 767
        })
    );
    let mut t = task();
    t.embedding[768] = 1e30; // past embedding_len
    assert_eq!(t.validate(), Ok(()));
}

/// The f32 tensor `name` of a safetensors file (little-endian data after a JSON header).
fn fixture_tensor(path: &std::path::Path, name: &str) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let entry = &header[name];
    assert_eq!(entry["dtype"], "F32", "{name}");
    let start = entry["data_offsets"][0].as_u64().unwrap() as usize;
    let end = entry["data_offsets"][1].as_u64().unwrap() as usize;
    bytes[8 + n + start..8 + n + end]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

// The bounds are generous: every frame and task vector of the reference fixtures (scaled VAE
// latents ≈ N(0, 1), largest |x| below 5; task vectors below 2) passes, and so would the same
// data 1000 times larger.
#[test]
fn the_reference_fixtures_inputs_pass_with_a_wide_margin() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures");
    for model in ["weaver-tiny-steer", "weaver-tiny-pyramid"] {
        let inputs = root.join(model).join("inputs.safetensors");
        for (slot, frames) in [("context", 2), ("memory", 6)] {
            let views = [
                fixture_tensor(&inputs, &format!("{slot}.wrist_left")),
                fixture_tensor(&inputs, &format!("{slot}.exterior_1_left")),
            ];
            let per_frame = 60 * 256;
            for k in 0..frames {
                let mut f = frame();
                f.tokens_per_view = 60;
                f.features_per_token = 256;
                for (v, view) in views.iter().enumerate() {
                    for (dst, src) in f
                        .view_mut(v)
                        .iter_mut()
                        .zip(&view[k * per_frame..(k + 1) * per_frame])
                    {
                        *dst = 1_000.0 * src;
                    }
                }
                assert_eq!(f.validate(), Ok(()), "{model} {slot} frame {k} (x1000)");
            }
        }
        let embedding = fixture_tensor(&inputs, "task");
        let mut t = task();
        t.embedding_len = embedding.len() as u32;
        for (dst, src) in t.embedding.iter_mut().zip(&embedding) {
            *dst = 1_000.0 * src;
        }
        assert_eq!(t.validate(), Ok(()), "{model} task (x1000)");
    }
}

// The codes a plugin writes (weaver_plugin.h): status 0 ..= 4, refusal 0 (none) ..= 14.
#[test]
fn robot_state_codes_outside_their_enums_are_unknown_values() {
    for status in 0..PLUGIN_STATUS_CODES {
        for code in [0, 1, REFUSAL_CODES - 1] {
            let mut r = robot();
            r.plugin_status = status;
            r.last_refusal_code = code;
            assert_eq!(r.validate(), Ok(()), "status {status} code {code}");
        }
    }
    for value in [PLUGIN_STATUS_CODES, u32::MAX] {
        let mut r = robot();
        r.plugin_status = value;
        assert_eq!(
            r.validate(),
            Err(E::UnknownEnumValue {
                field: "plugin_status",
                value
            })
        );
    }
    for value in [REFUSAL_CODES, 0xdead_beef] {
        let mut r = robot();
        r.last_refusal_code = value;
        assert_eq!(
            r.validate(),
            Err(E::UnknownEnumValue {
                field: "last_refusal_code",
                value
            })
        );
    }
}

#[test]
fn a_frame_whose_padding_is_not_zero_is_refused() {
    let mut f = frame();
    f._pad0 = 1;
    assert_eq!(
        f.validate(),
        Err(E::OutOfRange {
            field: "_pad0",
            index: 0
        })
    );
}

// `dq` was only checked for being finite: 1e300, or a joint velocity in deg/s (150 for a Panda
// joint at its 2.61 rad/s limit), went into the log and the re-plan record as a measurement. A
// magnitude beyond MAX_MEASURED_JOINT_VELOCITY_RAD_S is refused, naming the joint; the Panda's
// limits (and a real measurement's overshoot of them) stay well inside it.
#[test]
fn a_measured_joint_velocity_beyond_its_bound_is_out_of_range() {
    for (j, bad) in [
        (0, 1e300),
        (4, -150.0),
        (6, MAX_MEASURED_JOINT_VELOCITY_RAD_S * 1.0001),
    ] {
        let mut r = robot();
        r.dq[j] = bad;
        assert_eq!(
            r.validate(),
            Err(E::OutOfRange {
                field: "dq",
                index: j
            }),
            "{bad}"
        );
    }
    let mut r = robot();
    r.dq[3] = f64::NAN;
    assert_eq!(
        r.validate(),
        Err(E::NonFinite {
            field: "dq",
            index: 3
        })
    );
    let mut r = robot();
    r.dq = [
        -MAX_MEASURED_JOINT_VELOCITY_RAD_S,
        2.61,
        -2.61,
        3.0,
        0.0,
        5.0,
        MAX_MEASURED_JOINT_VELOCITY_RAD_S,
    ];
    assert_eq!(r.validate(), Ok(()));
}
