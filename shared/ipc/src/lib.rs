//! iceoryx2 0.10 wiring for incline: one place that knows how the station's
//! processes meet in shared memory.
//!
//! * [`Station`]: the iceoryx2 `Config` (prefix, root path) that isolates a
//!   station or a test; children join it through [`PREFIX_ENV`].
//! * [`RawPublisher`] / [`RawSubscriber`], [`EstimatePublisher`] /
//!   [`EstimateSubscriber`]: typed ports built from
//!   `incline_layout::services`; publishers send then notify, subscribers
//!   own the listener and drain events and samples together.
//! * [`EventLoop`]: a WaitSet over the subscribers' listeners with deadlines,
//!   a cross-thread [`StopSignal`] and SIGINT/SIGTERM handling; no polling.
//! * [`heartbeat`]: the liveness report a process's loops give and its
//!   supervisor reads; [`log`]: the `tracing` subscriber of the station's
//!   processes (one line per event on stderr, with its fields).
//! * [`cleanup_dead_nodes`], [`cleanup_station`], [`station_files`]: removing
//!   what crashed processes and stopped stations leave behind.
//!
//! Ports are not `Send` (`ipc::Service`): create them on the thread that
//! uses them.
#![warn(missing_docs)]

pub mod cleanup;
pub mod clock;
pub mod event_loop;
pub mod heartbeat;
pub mod station;
pub mod stream;

pub use cleanup::{
    cleanup_dead_nodes, cleanup_station, is_domain_segment, station_files, CleanupError,
    DeadNodeReport, StationCleanupReport,
};
pub use clock::monotonic_ns;
pub use event_loop::{
    install_termination_handler, termination_requested, EventLoop, Flow, LoopError, LoopExit,
    PublisherEvent, StopHandle, StopSignal, StreamEvent,
};
pub use station::{
    NodeCreateError, Station, StationError, DEFAULT_ROOT_PATH, PREFIX_ENV, ROOT_ENV,
};
pub use stream::{
    DrainError, Drained, EstimatePublisher, EstimateSubscriber, PublishError, PublisherOpenError,
    RawPublisher, RawSubscriber, RecordedPublisher, RecordedSubscriber, ResumePublisher,
    ResumeSubscriber, ServiceOpenError, StreamPayload, StreamPublisher, StreamSubscriber,
    SubscriberOpenError,
};

/// The iceoryx2 node type every incline process uses.
pub type IpcNode = iceoryx2::node::Node<iceoryx2::service::ipc::Service>;
