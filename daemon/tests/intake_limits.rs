//! The intake against values that pass the wire format but mean nothing: finite latents and task
//! embeddings far beyond what an encoder sends, sequence numbers jumping far ahead, enum codes
//! without a meaning, and a task stream that is replayed, reordered or stamped in the future.
//! Each is refused with its typed error, counted, and leaves the last good context in use.

mod safety_common;

use safety_common::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{DecisionReason, ValidationError};

const SECOND: u64 = 1_000_000_000;

// A finite 1e30 in a latent or the task embedding makes the model's f32 sums lose every O(1)
// contribution: every candidate scores the same and candidate 0 is reported as `best` (or the
// sums overflow to NaN and the model is blamed). Both are refused at intake instead.
#[test]
fn absurd_finite_latents_and_embeddings_are_refused_and_keep_the_old_context() {
    let mut h = Harness::new();
    h.context(2);
    let mut f = frame(3, now());
    f.latents[5] = 1e30;
    assert_eq!(
        h.planner.on_frame(&f, 1, now()),
        Err(ValidationError::OutOfRange {
            field: "latents",
            index: 5
        })
    );
    assert_eq!(h.planner.status().frames_rejected, 1);

    // A new instruction whose embedding is absurd: refused, the old instruction stays in use.
    let mut t = task();
    t.header = MessageHeader::new(MessageKind::TaskEmbedding, 2, now());
    t.instruction_id = INSTRUCTION + 1;
    t.embedding[0] = 1e30;
    assert_eq!(
        h.planner.on_task(&t),
        Err(ValidationError::OutOfRange {
            field: "embedding",
            index: 0
        })
    );
    let s = h.planner.status();
    assert_eq!((s.tasks_rejected, s.tasks_received), (1, 1));

    h.batch(&batch(1, 2, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
}
