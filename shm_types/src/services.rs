//! Service names, quality-of-service and the iceoryx2 `Config`, built the same way by every
//! process of the system.
//!
//! iceoryx2 otherwise looks its config up relative to the *working directory*, so two processes
//! started from different directories can silently end up in different domains. Every weaver
//! process therefore builds its `Config` here, from the domain name alone.

use core::fmt::Debug;
use core::sync::atomic::{AtomicU64, Ordering};
use core::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe as ps_factory};
use iceoryx2::service::Service;

/// Default domain of a deployment (`--domain` on every program overrides it).
pub const DEFAULT_DOMAIN: &str = "default";

/// Event id a publisher sends after writing a sample.
pub const EVENT_SAMPLE_READY: usize = 1;

/// Event id iceoryx2 emits when it cleans up a dead notifier (a peer process died).
pub const EVENT_NOTIFIER_DEAD: usize = 254;

/// Notifier ports a stream's wake-up event service admits at once.
pub const EVENT_MAX_NOTIFIERS: usize = 4;
/// Listener ports a stream's wake-up event service admits at once.
pub const EVENT_MAX_LISTENERS: usize = 4;
/// Nodes (processes) that may hold a stream's wake-up event service open at once.
pub const EVENT_MAX_NODES: usize = 10;

/// Quality of service of one data stream. The daemon and its peers open streams with these
/// values, so whoever comes first creates the service identically; an existing service created
/// with other values (iceoryx2 opens it whenever its limits are at least the requested ones) is
/// refused by [`WeaverIpc::data_service`] with a [`QosMismatch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamQos {
    /// Publisher ports the service admits at once.
    pub max_publishers: usize,
    /// Subscriber ports the service admits at once.
    pub max_subscribers: usize,
    /// Nodes (processes) that may hold the service open at once.
    pub max_nodes: usize,
    /// Samples buffered per subscriber; on overflow the oldest is dropped (never blocks).
    pub subscriber_buffer: usize,
    /// Samples a late-joining subscriber receives on connect.
    pub history: usize,
}

/// One data stream: a publish-subscribe service and its wake-up event service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Camera encoder → daemon (and tools): `LatentFrame`.
    Frames,
    /// Instruction source → daemon: `TaskEmbedding`.
    Task,
    /// Policy → daemon: `CandidateBatch`.
    Batches,
    /// Control plugin → daemon: `RobotState`.
    RobotState,
    /// Daemon → control plugin, policy, tools: `PlanDecision`.
    Decisions,
    /// Daemon → tools: `Status`.
    Status,
}

impl Stream {
    /// Every stream.
    pub const ALL: [Stream; 6] = [
        Self::Frames,
        Self::Task,
        Self::Batches,
        Self::RobotState,
        Self::Decisions,
        Self::Status,
    ];

    /// Last path element of the service name.
    pub fn suffix(self) -> &'static str {
        match self {
            Self::Frames => "frames",
            Self::Task => "task",
            Self::Batches => "batches",
            Self::RobotState => "robot_state",
            Self::Decisions => "decisions",
            Self::Status => "status",
        }
    }

    /// The stream's QoS.
    pub fn qos(self) -> StreamQos {
        // One publisher port per stream. iceoryx2 0.10's `Subscriber::receive` always reads its
        // lowest connection first, so of two publishers on one stream, one that keeps its queue
        // non-empty (a broken tool, a second policy instance) is the only one ever read: the
        // other's messages overflow unseen, uncounted. A second process is refused its port
        // instead ([`PublisherTaken`]). A restarted peer gets the port once its dead predecessor
        // is cleaned up: iceoryx2 does so when the new process creates its node
        // (`cleanup-dead-nodes-on-creation`), and [`WeaverIpc::publisher`] cleans again and
        // retries while the dead one is still listed.
        let base = StreamQos {
            max_publishers: 1,
            max_subscribers: 4,
            max_nodes: 10,
            subscriber_buffer: 1,
            history: 0,
        };
        match self {
            // Every committed frame matters to the context ring: buffer a few.
            Self::Frames => StreamQos {
                subscriber_buffer: 4,
                history: 1,
                ..base
            },
            // Latest-wins state a late joiner must still see.
            Self::Task | Self::RobotState | Self::Status => StreamQos { history: 1, ..base },
            // A stale batch after a restart must not be served: no history. The daemon answers
            // every batch, so a burst's worth must reach it.
            Self::Batches => StreamQos {
                subscriber_buffer: 16,
                ..base
            },
            // A burst's fallbacks go out back to back; a subscriber must not lose any. Only the
            // daemon may publish decisions: a second publisher (another process pretending to be
            // the planner) is refused, as on every stream.
            Self::Decisions => StreamQos {
                subscriber_buffer: 16,
                ..base
            },
        }
    }
}

/// Service names of one domain: `weaver/<domain>/<stream>` and `…/<stream>/event`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    domain: String,
}

impl ServiceNames {
    /// Names for `domain`.
    pub fn new(domain: &str) -> Self {
        Self {
            domain: domain.to_string(),
        }
    }

    /// The data service name of `stream`.
    pub fn data(&self, stream: Stream) -> String {
        format!("weaver/{}/{}", self.domain, stream.suffix())
    }

    /// The event service name of `stream`.
    pub fn event(&self, stream: Stream) -> String {
        format!("weaver/{}/{}/event", self.domain, stream.suffix())
    }
}

pub use crate::ipc_checks::{
    check_event_qos, check_service_qos, IpcSetupError, PublisherTaken, QosMismatch,
};

fn setup_err(what: &str, e: impl Debug) -> IpcSetupError {
    IpcSetupError::Failed(format!("{what}: {e:?}"))
}

/// The one constructor of the iceoryx2 configuration and service names for a domain.
#[derive(Debug, Clone)]
pub struct WeaverIpc {
    /// Domain name (letters, digits, `-`, `_`).
    pub domain: String,
    /// The explicit iceoryx2 config (file prefix `weaver_<domain>_`); never looked up from CWD.
    pub config: Config,
    /// The services of this domain.
    pub names: ServiceNames,
}

impl WeaverIpc {
    /// Configuration of `domain`. Domains are isolated from each other (own file prefix and own
    /// service names).
    pub fn new(domain: &str) -> Result<Self, IpcSetupError> {
        let valid = !domain.is_empty()
            && domain.len() <= 64
            && domain
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if !valid {
            return Err(IpcSetupError::Failed(format!(
                "domain {domain:?} must be 1..=64 of [A-Za-z0-9_-]"
            )));
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(format!("weaver_{domain}_").as_bytes())
            .map_err(|e| setup_err("prefix", e))?;
        Ok(Self {
            domain: domain.to_string(),
            config,
            names: ServiceNames::new(domain),
        })
    }

    /// The same domain under another iceoryx2 root directory (service, node and socket files;
    /// default `/tmp/iceoryx2/`). Every peer of a deployment must use the same root; the daemon
    /// takes it from `[ipc] root`. The root must be absolute: a relative one would resolve
    /// against each process's working directory, and peers started elsewhere would sit on a
    /// root of their own without any error.
    pub fn with_root(mut self, root: &std::path::Path) -> Result<Self, IpcSetupError> {
        if !root.is_absolute() {
            return Err(IpcSetupError::Failed(format!(
                "root {root:?} is not an absolute path"
            )));
        }
        let text = root
            .to_str()
            .ok_or_else(|| IpcSetupError::Failed(format!("root {root:?} is not UTF-8")))?;
        let mut text = text.to_string();
        if !text.ends_with('/') {
            text.push('/');
        }
        let path =
            iceoryx2::prelude::Path::new(text.as_bytes()).map_err(|e| setup_err("root path", e))?;
        self.config.global.set_root_path(&path);
        Ok(self)
    }

    /// A domain no other test or process uses: `t<pid>_<label>_<n>`, so tests run in parallel
    /// without crosstalk.
    pub fn unique_for_test(label: &str) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let label: String = label
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '_')
            .take(24)
            .collect();
        let domain = format!("t{}_{label}_{n}", std::process::id());
        Self::new(&domain).expect("generated test domain is valid")
    }

    /// Creates a node of this domain. Node creation also cleans up dead nodes of crashed peers.
    pub fn node<S: Service>(&self, name: &str) -> Result<Node<S>, IpcSetupError> {
        let node_name = NodeName::new(name).map_err(|e| setup_err("node name", e))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            // We install our own SIGINT/SIGTERM handling after the ports exist.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|e| setup_err("node", e))
    }

    /// Opens (or creates, with the stream's QoS) the data service of `stream` for payload `T`.
    /// An existing service whose settings differ from the stream's QoS (see [`QosMismatch`]) is
    /// refused: whoever created it first would otherwise set the real QoS silently.
    pub fn data_service<S: Service, T: Debug + ZeroCopySend>(
        &self,
        node: &Node<S>,
        stream: Stream,
    ) -> Result<ps_factory::PortFactory<S, T, ()>, IpcSetupError> {
        let name =
            ServiceName::new(&self.names.data(stream)).map_err(|e| setup_err("service name", e))?;
        let qos = stream.qos();
        let mut last_error = None;
        // A concurrent cleanup of a dead peer can make one attempt fail transiently.
        for _ in 0..20 {
            match node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .subscriber_max_buffer_size(qos.subscriber_buffer)
                .subscriber_max_borrowed_samples(1)
                .history_size(qos.history)
                .enable_safe_overflow(true)
                .open_or_create()
            {
                Ok(f) => {
                    return match check_service_qos(stream, f.static_config()) {
                        Ok(()) => Ok(f),
                        Err(mismatch) => Err(IpcSetupError::Qos {
                            service: self.names.data(stream),
                            mismatch,
                        }),
                    };
                }
                Err(e) => {
                    last_error = Some(format!("{e:?}"));
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        Err(IpcSetupError::Failed(format!(
            "data service {}: {}",
            self.names.data(stream),
            last_error.unwrap_or_default()
        )))
    }

    /// Opens (or creates) the wake-up event service of `stream`. An existing one with other
    /// settings (see [`check_event_qos`]) is refused, as a data service is.
    pub fn event_service<S: Service>(
        &self,
        node: &Node<S>,
        stream: Stream,
    ) -> Result<event_factory::PortFactory<S>, IpcSetupError> {
        Self::open_event_service(node, &self.names.event(stream), Some(stream))
    }

    /// Opens (or creates) a wake-up event service that belongs to no stream, `name` (the
    /// daemon's `compute_done`: its compute thread waking its I/O thread), with the streams'
    /// event settings, refused like [`Self::event_service`] when it exists with others: it lives
    /// in the same root, where any process may create any service name first.
    pub fn internal_event_service<S: Service>(
        &self,
        node: &Node<S>,
        name: &str,
    ) -> Result<event_factory::PortFactory<S>, IpcSetupError> {
        Self::open_event_service(node, name, None)
    }

    fn open_event_service<S: Service>(
        node: &Node<S>,
        service: &str,
        stream: Option<Stream>,
    ) -> Result<event_factory::PortFactory<S>, IpcSetupError> {
        let name = ServiceName::new(service).map_err(|e| setup_err("service name", e))?;
        let mut last_error = None;
        for _ in 0..20 {
            match node
                .service_builder(&name)
                .event()
                .max_notifiers(EVENT_MAX_NOTIFIERS)
                .max_listeners(EVENT_MAX_LISTENERS)
                .max_nodes(EVENT_MAX_NODES)
                .notifier_dead_event(EventId::new(EVENT_NOTIFIER_DEAD))
                .open_or_create()
            {
                Ok(f) => {
                    return match check_event_qos(stream, f.static_config()) {
                        Ok(()) => Ok(f),
                        Err(mismatch) => Err(IpcSetupError::Qos {
                            service: service.to_string(),
                            mismatch,
                        }),
                    };
                }
                Err(e) => {
                    last_error = Some(format!("{e:?}"));
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        Err(IpcSetupError::Failed(format!(
            "event service {service}: {}",
            last_error.unwrap_or_default()
        )))
    }

    // The ports every process opens, built one way: the stream's service (with its QoS) and one
    // port on it. Errors name the stream and the port.

    /// A publisher port on `stream`'s data service, for payload `T`. The stream admits one
    /// publisher: while another process holds it, the port is refused as
    /// [`IpcSetupError::PublisherTaken`], naming the holder. A holder that died (a crashed peer
    /// this one replaces) is cleaned up first; its cleanup may still be running in another process
    /// or its exit not yet be complete, so the port is asked for again for up to
    /// [`PUBLISHER_TAKEOVER_WAIT`].
    pub fn publisher<S: Service, T: Debug + ZeroCopySend>(
        &self,
        node: &Node<S>,
        stream: Stream,
    ) -> Result<Publisher<S, T, ()>, IpcSetupError> {
        let service = self.data_service::<S, T>(node, stream)?;
        let end = std::time::Instant::now() + PUBLISHER_TAKEOVER_WAIT;
        loop {
            match service.publisher_builder().create() {
                Ok(p) => return Ok(p),
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                    if std::time::Instant::now() >= end {
                        return Err(IpcSetupError::PublisherTaken(publisher_holder(
                            &service, stream,
                        )));
                    }
                    node.blocking_cleanup_dead_nodes(Duration::from_millis(50));
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(setup_err(&format!("{stream:?} publisher"), e)),
            }
        }
    }

    /// A subscriber port on `stream`'s data service, for payload `T`.
    pub fn subscriber<S: Service, T: Debug + ZeroCopySend>(
        &self,
        node: &Node<S>,
        stream: Stream,
    ) -> Result<Subscriber<S, T, ()>, IpcSetupError> {
        self.data_service::<S, T>(node, stream)?
            .subscriber_builder()
            .create()
            .map_err(|e| setup_err(&format!("{stream:?} subscriber"), e))
    }

    /// A notifier port on `stream`'s wake-up event service (signalled after each sample).
    pub fn notifier<S: Service>(
        &self,
        node: &Node<S>,
        stream: Stream,
    ) -> Result<Notifier<S>, IpcSetupError> {
        self.event_service(node, stream)?
            .notifier_builder()
            .create()
            .map_err(|e| setup_err(&format!("{stream:?} notifier"), e))
    }

    /// A listener port on `stream`'s wake-up event service.
    pub fn listener<S: Service>(
        &self,
        node: &Node<S>,
        stream: Stream,
    ) -> Result<Listener<S>, IpcSetupError> {
        self.event_service(node, stream)?
            .listener_builder()
            .create()
            .map_err(|e| setup_err(&format!("{stream:?} listener"), e))
    }
}

/// How long [`WeaverIpc::publisher`] keeps asking for a stream's port held by another process
/// before it refuses: long enough for a crashed predecessor's exit and cleanup to complete.
pub const PUBLISHER_TAKEOVER_WAIT: Duration = Duration::from_secs(1);

/// Who holds `stream`'s publisher port, as far as iceoryx2's records tell.
fn publisher_holder<S: Service, T: Debug + ZeroCopySend>(
    service: &ps_factory::PortFactory<S, T, ()>,
    stream: Stream,
) -> PublisherTaken {
    let mut holder = None;
    service.dynamic_config().list_publishers(|p| {
        holder = Some(p.node_id);
        CallbackProgression::Stop
    });
    let mut taken = PublisherTaken {
        stream,
        holder_pid: None,
        holder_node: None,
    };
    let Some(node_id) = holder else {
        return taken;
    };
    taken.holder_pid = node_id.pid::<S>().ok().map(|p| p.value());
    let _ = service.nodes(|state| {
        if let NodeState::Alive(view) = &state {
            if *view.id() == node_id {
                taken.holder_node = view.details().as_ref().map(|d| d.name().to_string());
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    taken
}

/// Now on `CLOCK_MONOTONIC` [ns]: the one clock of the system.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc_timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { clock_gettime(1, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[repr(C)]
struct libc_timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    fn clock_gettime(clock_id: i32, tp: *mut libc_timespec) -> i32;
}
