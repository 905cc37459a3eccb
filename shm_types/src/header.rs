//! The header every message starts with, and per-stream sequence tracking.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::ValidationError;
use crate::limits::{MAGIC, MAX_STAMP_AHEAD_NS, SCHEMA_VERSION};

/// Discriminates message types inside [`MessageHeader::kind`]; catches a peer that wrote one
/// message type into another's service.
#[repr(u16)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageKind {
    /// [`crate::LatentFrame`].
    LatentFrame = 1,
    /// [`crate::TaskEmbedding`].
    TaskEmbedding = 2,
    /// [`crate::CandidateBatch`].
    CandidateBatch = 3,
    /// [`crate::RobotState`].
    RobotState = 4,
    /// [`crate::PlanDecision`].
    PlanDecision = 5,
    /// [`crate::Status`].
    Status = 6,
}

/// Common header: 24 bytes, 8-byte aligned.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("weaver.MessageHeader.v1")]
pub struct MessageHeader {
    /// Always [`MAGIC`] ("WVR1").
    pub magic: u32,
    /// Always [`SCHEMA_VERSION`].
    pub schema_version: u16,
    /// [`MessageKind`] as `u16`.
    pub kind: u16,
    /// Per-publisher sequence number, strictly increasing from 1.
    pub seq: u64,
    /// Creation time of the content [ns, CLOCK_MONOTONIC] (capture time for frames).
    pub stamp_ns: u64,
}

impl MessageHeader {
    /// A valid header for a message of `kind`.
    pub fn new(kind: MessageKind, seq: u64, stamp_ns: u64) -> Self {
        Self {
            magic: MAGIC,
            schema_version: SCHEMA_VERSION,
            kind: kind as u16,
            seq,
            stamp_ns,
        }
    }

    /// Checks magic, schema version and kind.
    pub fn validate(&self, kind: MessageKind) -> Result<(), ValidationError> {
        if self.magic != MAGIC {
            return Err(ValidationError::BadMagic { found: self.magic });
        }
        if self.schema_version != SCHEMA_VERSION {
            return Err(ValidationError::UnknownVersion {
                found: self.schema_version,
            });
        }
        if self.kind != kind as u16 {
            return Err(ValidationError::WrongKind {
                expected: kind as u16,
                found: self.kind,
            });
        }
        Ok(())
    }

    /// Refuses a stamp more than [`MAX_STAMP_AHEAD_NS`] ahead of `now_ns` (a future stamp would
    /// make old content look fresh to every age check).
    pub fn validate_stamp(&self, now_ns: u64) -> Result<(), ValidationError> {
        if self.stamp_ns > now_ns.saturating_add(MAX_STAMP_AHEAD_NS) {
            return Err(ValidationError::StampInFuture {
                stamp_ns: self.stamp_ns,
                now_ns,
            });
        }
        Ok(())
    }

    /// Refuses a stamp more than `max_age_ns` before `now_ns` ([`validate_age`]).
    pub fn validate_age(&self, now_ns: u64, max_age_ns: u64) -> Result<(), ValidationError> {
        validate_age(self.stamp_ns, now_ns, max_age_ns)
    }
}

/// The receiver's age rule: content stamped `stamp_ns` is too old at `now_ns` once more than
/// `max_age_ns` lie between them (exactly `max_age_ns` is still accepted). One rule for a frame or
/// a robot state on receipt and for the newest one when a batch is planned from it.
pub fn validate_age(stamp_ns: u64, now_ns: u64, max_age_ns: u64) -> Result<(), ValidationError> {
    if now_ns.saturating_sub(stamp_ns) > max_age_ns {
        return Err(ValidationError::StampTooOld {
            stamp_ns,
            now_ns,
            max_age_ns,
        });
    }
    Ok(())
}

/// Tracks the last accepted sequence number of one stream and rejects regressions.
///
/// A restarted publisher starts again at 1; call [`SequenceTracker::reset`] when the peer is known
/// to have restarted (e.g. its node died).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceTracker {
    last: Option<u64>,
}

impl SequenceTracker {
    /// Accepts `seq` if it is greater than the previous accepted one.
    pub fn accept(&mut self, seq: u64) -> Result<(), ValidationError> {
        if let Some(previous) = self.last {
            if seq <= previous {
                return Err(ValidationError::SequenceRegression {
                    previous,
                    found: seq,
                });
            }
        }
        self.last = Some(seq);
        Ok(())
    }

    /// Checks without recording.
    pub fn check(&self, seq: u64) -> Result<(), ValidationError> {
        match self.last {
            Some(previous) if seq <= previous => Err(ValidationError::SequenceRegression {
                previous,
                found: seq,
            }),
            _ => Ok(()),
        }
    }

    /// Forgets the stream's history (publisher restarted).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Last accepted sequence number.
    pub fn last(&self) -> Option<u64> {
        self.last
    }
}
