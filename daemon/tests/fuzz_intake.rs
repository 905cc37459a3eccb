//! Seeded mutation fuzzer: bytes of valid messages are flipped, overwritten and replaced by
//! special floats, then fed to every message validator and through the planner's whole intake
//! and decision path. Nothing may panic; every batch gets exactly one decision; every published
//! decision passes `PlanDecision::validate`; a batch that failed validation never yields a
//! model choice.

mod safety_common;

use safety_common::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, DecisionReason, LatentFrame, PlanDecision, RobotState, Status, TaskEmbedding,
};

/// SplitMix64: small, seeded, reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

const SPECIALS: [f32; 8] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    1e30,
    -1e30,
    1.0000001,
    -0.0,
    f32::MIN_POSITIVE,
];

/// Mutates `msg` in place: 1..=6 edits, biased towards the first `hot` bytes (header, counts)
/// and the first `used` bytes (the valid payload), sometimes writing a special float.
fn mutate<T: WireMessage>(msg: &mut T, rng: &mut Rng, hot: usize, used: usize) {
    let size = core::mem::size_of::<T>();
    let mut bytes = msg.as_bytes().to_vec();
    for _ in 0..1 + rng.below(6) {
        let at = match rng.below(4) {
            0 => rng.below(hot.min(size)),
            1 | 2 => rng.below(used.min(size)),
            _ => rng.below(size),
        };
        match rng.below(4) {
            0 => bytes[at] ^= 1 << rng.below(8),
            1 => bytes[at] = rng.next() as u8,
            2 => {
                let at = at & !3;
                if at + 4 <= size {
                    let v = SPECIALS[rng.below(SPECIALS.len())];
                    bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
            _ => {
                let at = at & !7;
                if at + 8 <= size {
                    let v = match rng.below(3) {
                        0 => u64::MAX,
                        1 => 0,
                        _ => rng.next(),
                    };
                    bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    msg.copy_from_bytes(&bytes).expect("same size");
}

#[test]
fn every_validator_survives_mutated_messages() {
    let mut rng = Rng(0x5EED_F022);
    let mut rejected = [0usize; 6];
    const N: usize = 4_000;
    let base_frame = frame(1, now());
    let mut f = LatentFrame::boxed_zeroed();
    for _ in 0..N {
        *f = *base_frame;
        mutate(&mut *f, &mut rng, 64, 64 + 8 * 8 * 4);
        let l = layout();
        if f.validate()
            .and_then(|_| f.validate_layout(l.views, l.tokens_per_view, l.features_per_token))
            .and_then(|_| f.header.validate_stamp(now()))
            .is_err()
        {
            rejected[0] += 1;
        }
    }
    let base_task = task();
    let mut t = TaskEmbedding::boxed_zeroed();
    for _ in 0..N {
        *t = *base_task;
        mutate(&mut *t, &mut rng, 48, 48 + 256 + 16);
        rejected[1] += t.validate().is_err() as usize;
        let _ = t.text();
        let _ = t.embedding();
    }
    let base_robot = robot_state(1);
    let mut r = RobotState::boxed_zeroed();
    for _ in 0..N {
        *r = *base_robot;
        mutate(&mut *r, &mut rng, 32, 152);
        rejected[2] += r.validate().is_err() as usize;
    }
    let base_batch = batch(1, 1, 4, 1_000_000_000);
    let mut b = CandidateBatch::boxed_zeroed();
    for _ in 0..N {
        *b = *base_batch;
        mutate(&mut *b, &mut rng, 56, 56 + 4 * 32 * 8 * 4);
        let n = now();
        rejected[3] += b
            .validate()
            .and_then(|_| b.header.validate_stamp(n))
            .and_then(|_| b.validate_deadline_window(n, 10_000_000_000))
            .is_err() as usize;
    }
    let mut base_decision = PlanDecision::boxed_zeroed();
    base_decision.header = MessageHeader::new(MessageKind::PlanDecision, 1, now());
    base_decision.n_candidates = 2;
    base_decision.evaluated_candidates = 2;
    base_decision.trajectory.n_samples = 3;
    base_decision.trajectory.period_ns = 1_000_000;
    base_decision.validate().unwrap();
    let mut d = PlanDecision::boxed_zeroed();
    for _ in 0..N {
        *d = *base_decision;
        mutate(&mut *d, &mut rng, 200, 200 + 24 + 3 * 64);
        rejected[4] += d.validate().is_err() as usize;
        let _ = d.reason();
    }
    let mut base_status = Status::boxed_zeroed();
    base_status.header = MessageHeader::new(MessageKind::Status, 1, now());
    base_status.validate().unwrap();
    let mut s = Status::boxed_zeroed();
    for _ in 0..N {
        *s = *base_status;
        mutate(&mut *s, &mut rng, 32, core::mem::size_of::<Status>());
        rejected[5] += s.validate().is_err() as usize;
    }
    // The mutations reach the checks (a fuzzer that only produced valid messages tests nothing),
    // and not everything is rejected (some edits hit unused bytes or stay in range).
    for (k, r) in rejected.iter().enumerate() {
        assert!(*r > N / 20 && *r < N, "message {k}: {r} of {N} rejected");
    }
}

#[test]
fn the_decision_path_survives_mutated_inputs_and_answers_every_batch_once() {
    let mut rng = Rng(0xF0CC_AC1A);
    let mut h = Harness::new();
    h.context(3);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    let mut f = LatentFrame::boxed_zeroed();
    let mut t = TaskEmbedding::boxed_zeroed();
    let mut r = RobotState::boxed_zeroed();
    let mut b = CandidateBatch::boxed_zeroed();
    let (mut frame_seq, mut batch_seq, mut batches, mut invalid) = (3u64, 0u64, 0usize, 0usize);
    let mut invalid_seqs = std::collections::HashSet::new();
    for round in 0..1_500 {
        match rng.below(6) {
            0 => {
                frame_seq += 1;
                *f = *frame(frame_seq, now());
                if rng.below(2) == 0 {
                    mutate(&mut *f, &mut rng, 64, 64 + 8 * 8 * 4);
                }
                let _ = h.planner.on_frame(&f, 1 + rng.below(2) as u64, now());
            }
            1 => {
                *t = *task();
                mutate(&mut *t, &mut rng, 48, 300);
                let _ = h.planner.on_task(&t, now());
                // Keep the right task most of the time so batches reach the model.
                let _ = h.planner.on_task(&task(), now());
            }
            2 => {
                *r = *robot_state(round);
                mutate(&mut *r, &mut rng, 32, 152);
                let _ = h.planner.on_robot_state(&r, 1, now());
            }
            _ => {
                batch_seq += 1;
                *b = *batch(batch_seq, frame_seq, 1 + rng.below(4), 2_000_000_000);
                if rng.below(3) != 0 {
                    mutate(&mut *b, &mut rng, 56, 56 + 4 * 32 * 8 * 4);
                }
                let seq = b.header.seq;
                let before = h.sink.decisions.len();
                batches += 1;
                if h.batch(&b, 1 + rng.below(2) as u64).is_err() {
                    invalid += 1;
                    invalid_seqs.insert((before, seq));
                }
                // Let the cycle finish so decisions are attributable one by one.
                h.until_decisions(before + 1);
            }
        }
        h.set_script(match rng.below(10) {
            0 => Script::NaN,
            1 => Script::Panic,
            _ => Script::Score,
        });
    }
    // Drain whatever is still in flight.
    h.until_decisions(batches);
    assert_eq!(
        h.sink.decisions.len(),
        batches,
        "exactly one decision per batch"
    );
    for (i, d) in h.sink.decisions.iter().enumerate() {
        d.validate()
            .unwrap_or_else(|e| panic!("decision {i} does not validate: {e}"));
        if invalid_seqs.contains(&(i, d.batch_seq)) {
            assert!(
                !d.reason().unwrap().is_model_choice(),
                "an invalid batch produced {:?}",
                d.reason()
            );
        }
    }
    assert!(
        invalid > batches / 10,
        "{invalid} of {batches} batches invalid"
    );
    let by_reason = h.planner.status().decisions_by_reason;
    assert!(
        by_reason[DecisionReason::Best as usize] > 0,
        "{by_reason:?}"
    );
}
