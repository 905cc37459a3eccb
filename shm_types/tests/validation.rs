//! One test per `ValidationError` variant the daemon's inputs' `validate()` can return (frames, tasks,
//! batches, headers; the control loop's messages are in `validation_control_loop.rs`), with the field and
//! index it must name, and the valid messages that must pass.

use shm_types::error::ValidationError as E;
use shm_types::limits::*;
use shm_types::*;

mod messages;
use messages::*;

#[test]
fn valid_messages_pass() {
    assert_eq!(frame().validate(), Ok(()));
    assert_eq!(task().validate(), Ok(()));
    assert_eq!(batch().validate(), Ok(()));
    assert_eq!(robot().validate(), Ok(()));
    assert_eq!(decision().validate(), Ok(()));
    assert_eq!(status().validate(), Ok(()));
}

#[test]
fn both_latent_layouts_fit_the_capacity() {
    let mut f = frame();
    f.tokens_per_view = 60;
    f.features_per_token = 256;
    f.latents[2 * 60 * 256 - 1] = 3.0;
    assert_eq!(f.validate(), Ok(()));
    assert_eq!(f.validate_layout(2, 60, 256), Ok(()));
    assert_eq!(f.view(1).len(), 15_360);
    assert_eq!(f.view(1)[15_359], 3.0);
}

// ---------------------------------------------------------------- header, for every message

/// Runs the three header checks through `validate()` of one message type.
macro_rules! header_errors {
    ($name:ident, $make:ident, $kind:expr) => {
        #[test]
        fn $name() {
            let mut m = $make();
            m.header.magic = 0x1234_5678;
            assert_eq!(m.validate(), Err(E::BadMagic { found: 0x1234_5678 }));

            let mut m = $make();
            m.header.schema_version = 2;
            assert_eq!(m.validate(), Err(E::UnknownVersion { found: 2 }));

            let mut m = $make();
            let other = if $kind == MessageKind::Status {
                MessageKind::LatentFrame
            } else {
                MessageKind::Status
            };
            m.header.kind = other as u16;
            assert_eq!(
                m.validate(),
                Err(E::WrongKind {
                    expected: $kind as u16,
                    found: other as u16
                })
            );
        }
    };
}

header_errors!(frame_header_errors, frame, MessageKind::LatentFrame);
header_errors!(task_header_errors, task, MessageKind::TaskEmbedding);
header_errors!(batch_header_errors, batch, MessageKind::CandidateBatch);
header_errors!(robot_header_errors, robot, MessageKind::RobotState);
header_errors!(decision_header_errors, decision, MessageKind::PlanDecision);
header_errors!(status_header_errors, status, MessageKind::Status);

#[test]
fn header_magic_is_ascii_wvr1() {
    let h = MessageHeader::new(MessageKind::RobotState, 3, 9);
    assert_eq!(&h.magic.to_le_bytes(), b"WVR1");
    assert_eq!((h.schema_version, h.kind, h.seq, h.stamp_ns), (1, 4, 3, 9));
}

// ---------------------------------------------------------------- LatentFrame

#[test]
fn frame_count_zero() {
    for field in ["n_views", "tokens_per_view", "features_per_token"] {
        let mut f = frame();
        match field {
            "n_views" => f.n_views = 0,
            "tokens_per_view" => f.tokens_per_view = 0,
            _ => f.features_per_token = 0,
        }
        assert_eq!(f.validate(), Err(E::CountZero { field }));
    }
}

#[test]
fn frame_count_over_capacity() {
    let mut f = frame();
    f.n_views = 3;
    assert_eq!(
        f.validate(),
        Err(E::CountOverCapacity {
            field: "n_views",
            count: 3,
            capacity: 2
        })
    );

    let mut f = frame();
    f.tokens_per_view = 241;
    assert_eq!(
        f.validate(),
        Err(E::CountOverCapacity {
            field: "tokens_per_view",
            count: 241,
            capacity: 240
        })
    );

    let mut f = frame();
    f.features_per_token = 257;
    assert_eq!(
        f.validate(),
        Err(E::CountOverCapacity {
            field: "features_per_token",
            count: 257,
            capacity: 256
        })
    );

    // Each count within its own bound, but together more than one view's capacity.
    let mut f = frame();
    f.tokens_per_view = 240;
    f.features_per_token = 256;
    assert_eq!(
        f.validate(),
        Err(E::CountOverCapacity {
            field: "tokens_per_view*features_per_token",
            count: 61_440,
            capacity: 15_360
        })
    );
}

#[test]
fn frame_non_finite_names_field_and_index() {
    let mut f = frame();
    f.state[3] = f32::NAN;
    assert_eq!(
        f.validate(),
        Err(E::NonFinite {
            field: "state",
            index: 3
        })
    );

    // View 1, token 2, feature 5 of the 240 × 64 layout: 15 360 + 2·64 + 5.
    let mut f = frame();
    f.view_mut(1)[2 * 64 + 5] = f32::INFINITY;
    assert_eq!(
        f.validate(),
        Err(E::NonFinite {
            field: "latents",
            index: 15_493
        })
    );

    let mut f = frame();
    f.latents[0] = f32::NEG_INFINITY;
    assert_eq!(
        f.validate(),
        Err(E::NonFinite {
            field: "latents",
            index: 0
        })
    );
}

#[test]
fn frame_unused_latents_are_not_inspected() {
    let mut f = frame();
    f.n_views = 1;
    f.latents[15_360] = f32::NAN; // first element of the (absent) second view
    f.latents[MAX_LATENT_ELEMENTS - 1] = f32::NAN;
    assert_eq!(f.validate(), Ok(()));
}

#[test]
fn frame_layout_mismatch() {
    let f = frame();
    assert_eq!(f.validate_layout(2, 240, 64), Ok(()));
    assert_eq!(
        f.validate_layout(1, 240, 64),
        Err(E::LayoutMismatch {
            field: "n_views",
            expected: 1,
            found: 2
        })
    );
    assert_eq!(
        f.validate_layout(2, 60, 64),
        Err(E::LayoutMismatch {
            field: "tokens_per_view",
            expected: 60,
            found: 240
        })
    );
    assert_eq!(
        f.validate_layout(2, 240, 256),
        Err(E::LayoutMismatch {
            field: "features_per_token",
            expected: 256,
            found: 64
        })
    );
}

// ---------------------------------------------------------------- TaskEmbedding

#[test]
fn task_text_is_decoded() {
    assert_eq!(task().text(), "put the marker in the cup — schnell");
    assert_eq!(task().embedding().len(), 768);
}

#[test]
fn task_empty_text_is_allowed() {
    let mut t = task();
    t.text_len = 0;
    assert_eq!(t.validate(), Ok(()));
    assert_eq!(t.text(), "");
}

#[test]
fn task_text_over_capacity() {
    let mut t = task();
    t.text_len = 257;
    assert_eq!(
        t.validate(),
        Err(E::CountOverCapacity {
            field: "text_len",
            count: 257,
            capacity: 256
        })
    );
}

#[test]
fn task_invalid_utf8() {
    let mut t = task();
    t.text[4] = 0xFF;
    assert_eq!(t.validate(), Err(E::InvalidUtf8 { field: "text" }));
    // A multi-byte character cut by text_len ("—" is 3 bytes at 26..29).
    let mut t = task();
    t.text_len = 27;
    assert_eq!(t.validate(), Err(E::InvalidUtf8 { field: "text" }));
}

#[test]
fn task_embedding_counts() {
    let mut t = task();
    t.embedding_len = 0;
    assert_eq!(
        t.validate(),
        Err(E::CountZero {
            field: "embedding_len"
        })
    );
    let mut t = task();
    t.embedding_len = 1025;
    assert_eq!(
        t.validate(),
        Err(E::CountOverCapacity {
            field: "embedding_len",
            count: 1025,
            capacity: 1024
        })
    );
}

#[test]
fn task_embedding_non_finite() {
    let mut t = task();
    t.embedding[5] = f32::NAN;
    assert_eq!(
        t.validate(),
        Err(E::NonFinite {
            field: "embedding",
            index: 5
        })
    );
    let mut t = task();
    t.embedding[768] = f32::NAN; // past embedding_len
    assert_eq!(t.validate(), Ok(()));
}

// ---------------------------------------------------------------- CandidateBatch

#[test]
fn batch_counts() {
    let mut b = batch();
    b.n_candidates = 0;
    assert_eq!(
        b.validate(),
        Err(E::CountZero {
            field: "n_candidates"
        })
    );
    let mut b = batch();
    b.n_candidates = 17;
    assert_eq!(
        b.validate(),
        Err(E::CountOverCapacity {
            field: "n_candidates",
            count: 17,
            capacity: 16
        })
    );
    let mut b = batch();
    b.n_steps = 0;
    assert_eq!(b.validate(), Err(E::CountZero { field: "n_steps" }));
    let mut b = batch();
    b.n_steps = 33;
    assert_eq!(
        b.validate(),
        Err(E::CountOverCapacity {
            field: "n_steps",
            count: 33,
            capacity: 32
        })
    );
}

#[test]
fn batch_full_capacity_is_valid() {
    let mut b = batch();
    b.n_candidates = 16;
    b.n_steps = 32;
    b.chunks.fill(0.25);
    assert_eq!(b.validate(), Ok(()));
}

#[test]
fn batch_non_finite_reports_flat_index() {
    // Candidate 2, step 3, gripper channel 7: (2·32 + 3)·8 + 7 = 543.
    let mut b = batch();
    b.step_mut(2, 3)[7] = f32::NAN;
    assert_eq!(
        b.validate(),
        Err(E::NonFinite {
            field: "chunks",
            index: 543
        })
    );
    assert!(b.chunks[543].is_nan());
}

#[test]
fn batch_unused_steps_and_candidates_are_not_inspected() {
    let mut b = batch();
    b.step_mut(1, 15)[0] = f32::NAN; // step past n_steps
    b.step_mut(4, 0)[0] = f32::NAN; // candidate past n_candidates
    assert_eq!(b.validate(), Ok(()));
}

#[test]
fn batch_deadline_in_past() {
    let b = batch();
    assert_eq!(b.validate_deadline(1_999_999), Ok(()));
    assert_eq!(
        b.validate_deadline(2_000_000),
        Err(E::DeadlineInPast {
            deadline_ns: 2_000_000,
            now_ns: 2_000_000
        })
    );
    assert_eq!(
        b.validate_deadline(5_000_000),
        Err(E::DeadlineInPast {
            deadline_ns: 2_000_000,
            now_ns: 5_000_000
        })
    );
}

// ---------------------------------------------------------------- SequenceTracker

#[test]
fn sequence_regression() {
    let mut t = SequenceTracker::default();
    assert_eq!(t.accept(1), Ok(()));
    assert_eq!(t.accept(2), Ok(()));
    assert_eq!(t.accept(5), Ok(())); // gaps are fine: samples may be dropped on overflow
    assert_eq!(
        t.accept(5),
        Err(E::SequenceRegression {
            previous: 5,
            found: 5
        })
    );
    assert_eq!(
        t.accept(3),
        Err(E::SequenceRegression {
            previous: 5,
            found: 3
        })
    );
    assert_eq!(t.last(), Some(5));
    assert_eq!(t.check(6), Ok(()));
    assert_eq!(
        t.check(4),
        Err(E::SequenceRegression {
            previous: 5,
            found: 4
        })
    );
    assert_eq!(t.last(), Some(5), "check does not record");
    t.reset();
    assert_eq!(
        t.accept(1),
        Ok(()),
        "a restarted publisher starts again at 1"
    );
}

// ---------------------------------------------------------------- error reporting

#[test]
fn errors_name_their_field_in_display_and_have_distinct_codes() {
    let all = [
        (E::BadMagic { found: 1 }, "header.magic"),
        (E::UnknownVersion { found: 2 }, "header.schema_version"),
        (
            E::WrongKind {
                expected: 1,
                found: 2,
            },
            "header.kind",
        ),
        (
            E::NonFinite {
                field: "latents",
                index: 9,
            },
            "latents[9]",
        ),
        (
            E::CountOverCapacity {
                field: "n_steps",
                count: 33,
                capacity: 32,
            },
            "n_steps",
        ),
        (E::CountZero { field: "n_views" }, "n_views"),
        (
            E::OutOfRange {
                field: "chosen_index",
                index: 0,
            },
            "chosen_index[0]",
        ),
        (
            E::LayoutMismatch {
                field: "tokens_per_view",
                expected: 60,
                found: 240,
            },
            "tokens_per_view",
        ),
        (
            E::DeadlineInPast {
                deadline_ns: 1,
                now_ns: 2,
            },
            "deadline_ns",
        ),
        (
            E::StampTooOld {
                stamp_ns: 1,
                now_ns: 5_000_000_000,
                max_age_ns: 2_000_000_000,
            },
            "header.stamp_ns",
        ),
        (
            E::SequenceRegression {
                previous: 5,
                found: 3,
            },
            "header.seq",
        ),
        (
            E::SequenceJump {
                previous: 5,
                found: u64::MAX,
                max_ahead: 1 << 32,
            },
            "header.seq",
        ),
        (E::InvalidUtf8 { field: "text" }, "text"),
        (
            E::UnknownEnumValue {
                field: "reason",
                value: 9,
            },
            "reason",
        ),
    ];
    let mut codes: Vec<&str> = all.iter().map(|(e, _)| e.code()).collect();
    for (error, field) in &all {
        assert!(
            error.to_string().starts_with(field),
            "{error} should start with {field}"
        );
    }
    codes.sort_unstable();
    codes.dedup();
    assert_eq!(codes.len(), all.len());
}

// A relative root resolves against each process's working directory: peers started elsewhere
// would each sit on a root of their own, with no error anywhere.
#[test]
fn an_iceoryx2_root_must_be_absolute() {
    let ipc = shm_types::services::WeaverIpc::new("default").unwrap();
    let err = ipc
        .clone()
        .with_root(std::path::Path::new("run/weaver/iceoryx2"))
        .unwrap_err();
    assert!(err.to_string().contains("absolute"), "{err}");
    assert!(ipc
        .with_root(std::path::Path::new("/run/weaver/iceoryx2"))
        .is_ok());
}
