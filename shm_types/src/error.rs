//! Typed validation errors: every rejection names the field it found wrong.

use core::fmt;

/// Why a message from shared memory was rejected. `field` is the message field's name as in the
/// Rust definition (and the C header), `index` the flat element index where relevant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValidationError {
    /// `header.magic` is not [`crate::limits::MAGIC`].
    BadMagic {
        /// The magic found.
        found: u32,
    },
    /// `header.schema_version` is not [`crate::limits::SCHEMA_VERSION`].
    UnknownVersion {
        /// The version found.
        found: u16,
    },
    /// `header.kind` does not match the message type.
    WrongKind {
        /// [`crate::MessageKind`] of the service's payload type.
        expected: u16,
        /// The kind found.
        found: u16,
    },
    /// A float field holds NaN or ±inf.
    NonFinite {
        /// Field name.
        field: &'static str,
        /// Flat index of the first non-finite element.
        index: usize,
    },
    /// A count field exceeds the fixed capacity.
    CountOverCapacity {
        /// Count field name.
        field: &'static str,
        /// The count found.
        count: u64,
        /// Its upper bound.
        capacity: u64,
    },
    /// A count field is zero where at least one element is required.
    CountZero {
        /// Count field name.
        field: &'static str,
    },
    /// A value is outside its documented range.
    OutOfRange {
        /// Field name.
        field: &'static str,
        /// Flat index of the offending element (0 for scalars).
        index: usize,
    },
    /// The layout in the message differs from the configured one.
    LayoutMismatch {
        /// Layout field name.
        field: &'static str,
        /// The configured value.
        expected: u64,
        /// The value found.
        found: u64,
    },
    /// The absolute deadline has already passed on receipt.
    DeadlineInPast {
        /// The message's deadline [ns, CLOCK_MONOTONIC].
        deadline_ns: u64,
        /// Receipt time [ns, CLOCK_MONOTONIC].
        now_ns: u64,
    },
    /// `header.stamp_ns` lies ahead of the receiver's clock by more than
    /// [`crate::limits::MAX_STAMP_AHEAD_NS`] (all processes share `CLOCK_MONOTONIC`).
    StampInFuture {
        /// The message's stamp [ns].
        stamp_ns: u64,
        /// Receipt time [ns].
        now_ns: u64,
    },
    /// `header.stamp_ns` lies further back than the receiver's configured age limit on receipt:
    /// content that can no longer be used (a frame older than the daemon's `max_frame_age`, a
    /// robot state older than its `max_robot_state_age`).
    StampTooOld {
        /// The message's stamp [ns].
        stamp_ns: u64,
        /// Receipt time [ns].
        now_ns: u64,
        /// The oldest accepted age on receipt [ns].
        max_age_ns: u64,
    },
    /// The deadline lies ahead, but closer than the receiver's configured margin: no answer
    /// can be planned by `deadline − margin` (the daemon's promise), so it is refused and
    /// answered at once, and a late answer is the sender's miss, not the receiver's.
    DeadlineTooClose {
        /// The message's deadline [ns, CLOCK_MONOTONIC].
        deadline_ns: u64,
        /// Receipt time [ns].
        now_ns: u64,
        /// The nearest accepted deadline, relative to receipt [ns].
        min_ahead_ns: u64,
    },
    /// The deadline lies further ahead than the receiver accepts (configured).
    DeadlineTooFar {
        /// The message's deadline [ns, CLOCK_MONOTONIC].
        deadline_ns: u64,
        /// Receipt time [ns].
        now_ns: u64,
        /// The furthest accepted deadline, relative to receipt [ns].
        max_ahead_ns: u64,
    },
    /// A sequence number is not greater than the previous one from this stream.
    SequenceRegression {
        /// Last accepted sequence number.
        previous: u64,
        /// The sequence number found.
        found: u64,
    },
    /// A sequence number lies further ahead of its publisher port's last accepted one than the
    /// receiver allows: a counter that jumped (uninitialised, mis-cast, `u64::MAX`). Recorded, it
    /// would make every later message of the port a regression; it is refused and not recorded.
    SequenceJump {
        /// Last accepted sequence number.
        previous: u64,
        /// The sequence number found.
        found: u64,
        /// The largest accepted step ahead.
        max_ahead: u64,
    },
    /// `header.stamp_ns` is not newer than the last accepted message of the stream (from any
    /// publisher): a replay or a stale resend.
    StaleStamp {
        /// Stamp of the last accepted message [ns].
        previous_ns: u64,
        /// The stamp found [ns].
        found_ns: u64,
    },
    /// A text field is not valid UTF-8.
    InvalidUtf8 {
        /// Text field name.
        field: &'static str,
    },
    /// An enum-coded integer has no defined meaning.
    UnknownEnumValue {
        /// Enum field name.
        field: &'static str,
        /// The value found.
        value: u32,
    },
}

impl ValidationError {
    /// Stable short code, used as a counter label in status and logs.
    pub fn code(&self) -> &'static str {
        match self {
            Self::BadMagic { .. } => "bad_magic",
            Self::UnknownVersion { .. } => "unknown_version",
            Self::WrongKind { .. } => "wrong_kind",
            Self::NonFinite { .. } => "non_finite",
            Self::CountOverCapacity { .. } => "count_over_capacity",
            Self::CountZero { .. } => "count_zero",
            Self::OutOfRange { .. } => "out_of_range",
            Self::LayoutMismatch { .. } => "layout_mismatch",
            Self::DeadlineInPast { .. } => "deadline_in_past",
            Self::StampInFuture { .. } => "stamp_in_future",
            Self::StampTooOld { .. } => "stamp_too_old",
            Self::DeadlineTooClose { .. } => "deadline_too_close",
            Self::DeadlineTooFar { .. } => "deadline_too_far",
            Self::SequenceRegression { .. } => "sequence_regression",
            Self::SequenceJump { .. } => "sequence_jump",
            Self::StaleStamp { .. } => "stale_stamp",
            Self::InvalidUtf8 { .. } => "invalid_utf8",
            Self::UnknownEnumValue { .. } => "unknown_enum_value",
        }
    }
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadMagic { found } => write!(f, "header.magic: bad magic {found:#010x}"),
            Self::UnknownVersion { found } => {
                write!(f, "header.schema_version: unknown schema version {found}")
            }
            Self::WrongKind { expected, found } => {
                write!(
                    f,
                    "header.kind: expected message kind {expected}, found {found}"
                )
            }
            Self::NonFinite { field, index } => {
                write!(f, "{field}[{index}]: non-finite value")
            }
            Self::CountOverCapacity {
                field,
                count,
                capacity,
            } => {
                write!(f, "{field}: count {count} exceeds capacity {capacity}")
            }
            Self::CountZero { field } => write!(f, "{field}: must be at least 1"),
            Self::OutOfRange { field, index } => write!(f, "{field}[{index}]: value out of range"),
            Self::LayoutMismatch {
                field,
                expected,
                found,
            } => {
                write!(f, "{field}: expected {expected}, found {found}")
            }
            Self::DeadlineInPast {
                deadline_ns,
                now_ns,
            } => write!(
                f,
                "deadline_ns: deadline {deadline_ns} ns already passed (now {now_ns} ns)"
            ),
            Self::StampInFuture { stamp_ns, now_ns } => write!(
                f,
                "header.stamp_ns: stamp {stamp_ns} ns lies in the future (now {now_ns} ns)"
            ),
            Self::StampTooOld {
                stamp_ns,
                now_ns,
                max_age_ns,
            } => write!(
                f,
                "header.stamp_ns: stamp {stamp_ns} ns is more than {max_age_ns} ns old (now {now_ns} ns)"
            ),
            Self::DeadlineTooClose {
                deadline_ns,
                now_ns,
                min_ahead_ns,
            } => write!(
                f,
                "deadline_ns: deadline {deadline_ns} ns is less than {min_ahead_ns} ns ahead (now {now_ns} ns)"
            ),
            Self::DeadlineTooFar {
                deadline_ns,
                now_ns,
                max_ahead_ns,
            } => write!(
                f,
                "deadline_ns: deadline {deadline_ns} ns is more than {max_ahead_ns} ns ahead (now {now_ns} ns)"
            ),
            Self::SequenceRegression { previous, found } => write!(
                f,
                "header.seq: sequence regression (previous {previous}, found {found})"
            ),
            Self::SequenceJump {
                previous,
                found,
                max_ahead,
            } => write!(
                f,
                "header.seq: sequence jumps more than {max_ahead} ahead (previous {previous}, found {found})"
            ),
            Self::StaleStamp {
                previous_ns,
                found_ns,
            } => write!(
                f,
                "header.stamp_ns: stamp {found_ns} ns is not newer than the last accepted {previous_ns} ns"
            ),
            Self::InvalidUtf8 { field } => write!(f, "{field}: not valid UTF-8"),
            Self::UnknownEnumValue { field, value } => {
                write!(f, "{field}: unknown value {value}")
            }
        }
    }
}

impl std::error::Error for ValidationError {}

/// Returns the first non-finite element of `values` as a [`ValidationError::NonFinite`].
pub fn check_finite(field: &'static str, values: &[f32]) -> Result<(), ValidationError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ValidationError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Returns the first element of `values` that is non-finite ([`ValidationError::NonFinite`]) or
/// larger in magnitude than `max_abs` ([`ValidationError::OutOfRange`]), in one pass.
pub fn check_finite_bounded(
    field: &'static str,
    values: &[f32],
    max_abs: f32,
) -> Result<(), ValidationError> {
    match values.iter().position(|v| v.is_nan() || v.abs() > max_abs) {
        Some(index) if !values[index].is_finite() => {
            Err(ValidationError::NonFinite { field, index })
        }
        Some(index) => Err(ValidationError::OutOfRange { field, index }),
        None => Ok(()),
    }
}

/// Same as [`check_finite`] for `f64` fields.
pub fn check_finite_f64(field: &'static str, values: &[f64]) -> Result<(), ValidationError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ValidationError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Checks `1 <= count <= capacity`.
pub fn check_count(
    field: &'static str,
    count: u32,
    capacity: usize,
) -> Result<(), ValidationError> {
    if count == 0 {
        return Err(ValidationError::CountZero { field });
    }
    if count as usize > capacity {
        return Err(ValidationError::CountOverCapacity {
            field,
            count: count as u64,
            capacity: capacity as u64,
        });
    }
    Ok(())
}
