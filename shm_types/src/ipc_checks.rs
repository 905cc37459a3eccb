//! What [`WeaverIpc`](crate::services::WeaverIpc) refuses when it opens a service or a port, as
//! typed errors: a service a peer created with other settings ([`QosMismatch`]) and a stream whose
//! one publisher port a live process already holds ([`PublisherTaken`]).

use crate::services::Stream;

/// An existing service whose QoS is not the stream's: a peer created it first with other values.
/// Data services: `max_publishers` and `history_size` must be equal (more publishers would admit
/// a second publisher; a history would hand a restarted daemon old batches), the buffers,
/// subscribers and nodes at least the stream's. Event services (see [`check_event_qos`]): the
/// notifier-dead event equal, no deadline and no notifier created/dropped events, notifiers,
/// listeners, nodes and the largest event id at least the stream's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QosMismatch {
    /// The stream; `None` for a wake-up service that belongs to no stream (the daemon's
    /// `compute_done`, see [`WeaverIpc::internal_event_service`](crate::services::WeaverIpc::internal_event_service)),
    /// which [`IpcSetupError::Qos`] names.
    pub stream: Option<Stream>,
    /// The iceoryx2 setting (`max_publishers`, `history_size`, …).
    pub field: &'static str,
    /// The stream's value (the least accepted for an "at least" field); [`QOS_NONE`] for a
    /// setting that must be absent.
    pub expected: usize,
    /// The opened service's value ([`QOS_NONE`]: not set).
    pub found: usize,
}

/// The value of an optional setting that is not set (an event id, a deadline) in [`QosMismatch`].
///
/// cbindgen:ignore
pub const QOS_NONE: usize = usize::MAX;

/// Settings that must match exactly; every other checked one must be at least the stream's.
///
/// cbindgen:ignore
const EXACT_FIELDS: [&str; 6] = [
    "max_publishers",
    "history_size",
    "notifier_dead_event",
    "notifier_created_event",
    "notifier_dropped_event",
    "deadline_ns",
];

/// `value` as [`QosMismatch`] shows it.
struct Shown(usize);

impl core::fmt::Display for Shown {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            QOS_NONE => write!(f, "none"),
            v => write!(f, "{v}"),
        }
    }
}

impl core::fmt::Display for QosMismatch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let must = if EXACT_FIELDS.contains(&self.field) {
            "exactly"
        } else {
            "at least"
        };
        match self.stream {
            Some(stream) => write!(f, "{stream:?} service")?,
            None => write!(f, "internal service")?,
        }
        write!(
            f,
            " was created by a peer with {} = {}, expected {must} {} (stop the peer that created it \
             with other settings, or remove the stale service)",
            self.field,
            Shown(self.found),
            Shown(self.expected)
        )
    }
}

impl std::error::Error for QosMismatch {}

/// Compares an opened data service's settings with `stream`'s QoS (see [`QosMismatch`]).
pub fn check_service_qos(
    stream: Stream,
    found: &iceoryx2::service::static_config::publish_subscribe::StaticConfig,
) -> Result<(), QosMismatch> {
    let qos = stream.qos();
    check(
        Some(stream),
        &[
            ("max_publishers", qos.max_publishers, found.max_publishers()),
            ("history_size", qos.history, found.history_size()),
        ],
        &[
            (
                "max_subscribers",
                qos.max_subscribers,
                found.max_subscribers(),
            ),
            ("max_nodes", qos.max_nodes, found.max_nodes()),
            (
                "subscriber_max_buffer_size",
                qos.subscriber_buffer,
                found.subscriber_max_buffer_size(),
            ),
        ],
    )
}

/// Compares an opened event (wake-up) service's settings with the ones every weaver process
/// creates it with (see [`QosMismatch`]). iceoryx2 verifies on open only the settings the builder
/// set: a deadline set by whoever created the service makes every notify fail with
/// `MissedDeadline` after that much silence, and notifier created/dropped events wake every
/// listener for nothing.
pub fn check_event_qos(
    stream: Option<Stream>,
    found: &iceoryx2::service::static_config::event::StaticConfig,
) -> Result<(), QosMismatch> {
    use crate::services::{
        EVENT_MAX_LISTENERS, EVENT_MAX_NODES, EVENT_MAX_NOTIFIERS, EVENT_NOTIFIER_DEAD,
        EVENT_SAMPLE_READY,
    };
    let id = |e: Option<iceoryx2::prelude::EventId>| e.map_or(QOS_NONE, |e| e.as_value());
    let deadline_ns = found.deadline().map_or(QOS_NONE, |d| {
        usize::try_from(d.as_nanos()).unwrap_or(QOS_NONE - 1)
    });
    check(
        stream,
        &[
            (
                "notifier_dead_event",
                EVENT_NOTIFIER_DEAD,
                id(found.notifier_dead_event()),
            ),
            (
                "notifier_created_event",
                QOS_NONE,
                id(found.notifier_created_event()),
            ),
            (
                "notifier_dropped_event",
                QOS_NONE,
                id(found.notifier_dropped_event()),
            ),
            ("deadline_ns", QOS_NONE, deadline_ns),
        ],
        &[
            ("max_notifiers", EVENT_MAX_NOTIFIERS, found.max_notifiers()),
            ("max_listeners", EVENT_MAX_LISTENERS, found.max_listeners()),
            ("max_nodes", EVENT_MAX_NODES, found.max_nodes()),
            (
                "event_id_max_value",
                EVENT_SAMPLE_READY.max(EVENT_NOTIFIER_DEAD),
                found.event_id_max_value(),
            ),
        ],
    )
}

fn check(
    stream: Option<Stream>,
    exact: &[(&'static str, usize, usize)],
    at_least: &[(&'static str, usize, usize)],
) -> Result<(), QosMismatch> {
    let mismatch = |&(field, expected, found): &(&'static str, usize, usize)| QosMismatch {
        stream,
        field,
        expected,
        found,
    };
    if let Some(m) = exact.iter().find(|(_, e, f)| e != f) {
        return Err(mismatch(m));
    }
    if let Some(m) = at_least.iter().find(|(_, e, f)| f < e) {
        return Err(mismatch(m));
    }
    Ok(())
}

/// The stream's one publisher port is held by another process that is alive (a dead one is
/// cleaned up first). Every stream admits one publisher: iceoryx2 0.10's subscriber always reads
/// its lowest connection first, so a second publisher that kept its queue full (a broken tool, a
/// second policy instance) was the only one the daemon ever read, and the first one's messages
/// were lost without a trace. The second process is refused instead, and told who holds the port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PublisherTaken {
    /// The stream.
    pub stream: Stream,
    /// Process id of the holder, as iceoryx2 recorded it (None if it could not be read).
    pub holder_pid: Option<i32>,
    /// Node name of the holder (None if it could not be read).
    pub holder_node: Option<String>,
}

impl core::fmt::Display for PublisherTaken {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{:?} stream already has its one publisher (pid ",
            self.stream
        )?;
        match self.holder_pid {
            Some(pid) => write!(f, "{pid}")?,
            None => write!(f, "unknown")?,
        }
        if let Some(node) = &self.holder_node {
            write!(f, ", node {node:?}")?;
        }
        write!(
            f,
            "): each stream admits one publisher process; stop the other one (a crashed one is \
             cleaned up when the next process opens the stream)"
        )
    }
}

impl std::error::Error for PublisherTaken {}

/// Error while setting up the shared iceoryx2 configuration, a stream or a port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IpcSetupError {
    /// iceoryx2 refused a step (config, node, service or port); the text names it.
    Failed(String),
    /// An existing service was created by a peer with other settings.
    Qos {
        /// The service name.
        service: String,
        /// What differs.
        mismatch: QosMismatch,
    },
    /// Another live process holds the stream's one publisher port.
    PublisherTaken(PublisherTaken),
}

impl core::fmt::Display for IpcSetupError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Failed(what) => write!(f, "iceoryx2 setup: {what}"),
            Self::Qos { service, mismatch } => {
                write!(f, "iceoryx2 setup: service {service}: {mismatch}")
            }
            Self::PublisherTaken(taken) => write!(f, "iceoryx2 setup: {taken}"),
        }
    }
}

impl std::error::Error for IpcSetupError {}
