//! Valid messages of every kind, shared by the validation tests: each test changes one field
//! and names what `validate()` must say.

#![allow(dead_code)] // each test binary uses some of them

use shm_types::wire::WireMessage;
use shm_types::*;

/// Two views in the 240 × 64 layout, every used value finite.
pub fn frame() -> Box<LatentFrame> {
    let mut f = LatentFrame::boxed_zeroed();
    f.header = MessageHeader::new(MessageKind::LatentFrame, 1, 1_000);
    f.n_views = 2;
    f.tokens_per_view = 240;
    f.features_per_token = 64;
    f.state = [0.1, -0.2, 0.3, -2.0, 0.0, 1.5, 0.7, 1.0];
    for (i, v) in f.latents[..2 * 240 * 64].iter_mut().enumerate() {
        *v = (i % 97) as f32 * 0.01 - 0.5;
    }
    f
}

pub fn task() -> Box<TaskEmbedding> {
    let mut t = TaskEmbedding::boxed_zeroed();
    t.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, 1_000);
    t.instruction_id = 7;
    let text = "put the marker in the cup — schnell".as_bytes();
    t.text[..text.len()].copy_from_slice(text);
    t.text_len = text.len() as u32;
    t.embedding_len = 768;
    for (i, v) in t.embedding[..768].iter_mut().enumerate() {
        *v = i as f32 / 768.0;
    }
    t
}

pub fn batch() -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    b.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 1_000);
    b.frame_seq = 1;
    b.deadline_ns = 2_000_000;
    b.instruction_id = 7;
    b.n_candidates = 4;
    b.n_steps = 15;
    for c in 0..4 {
        for s in 0..15 {
            b.step_mut(c, s)
                .copy_from_slice(&[0.1, -0.1, 0.2, 0.0, 0.0, 0.3, -0.3, 1.0]);
        }
    }
    b
}

pub fn robot() -> Box<RobotState> {
    let mut r = RobotState::boxed_zeroed();
    r.header = MessageHeader::new(MessageKind::RobotState, 1, 1_000);
    r.q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    r.dq = [0.01; 7];
    r.gripper = 0.5;
    r.commanded_q = r.q;
    r
}

pub fn decision() -> Box<PlanDecision> {
    let mut d = PlanDecision::boxed_zeroed();
    d.header = MessageHeader::new(MessageKind::PlanDecision, 1, 1_000);
    d.batch_seq = 1;
    d.n_candidates = 4;
    d.evaluated_candidates = 4;
    d.chosen_index = 3;
    d.reason = DecisionReason::Best as u32;
    d.advantages[..4].copy_from_slice(&[0.0, 0.1, -0.2, 0.4]);
    d.trajectory.activation_ns = 5_000_000;
    d.trajectory.period_ns = 1_000_000;
    d.trajectory.n_samples = 1024;
    for (i, (p, v)) in d
        .trajectory
        .positions
        .iter_mut()
        .zip(d.trajectory.velocities.iter_mut())
        .enumerate()
    {
        *p = (i % 8) as f64 * 0.1;
        *v = 0.0;
    }
    d
}

pub fn status() -> Box<Status> {
    let mut s = Status::boxed_zeroed();
    s.header = MessageHeader::new(MessageKind::Status, 1, 1_000);
    s.state = DaemonState::Ready as u32;
    s
}
