//! Typed ports for incline's streams: a [`StreamPublisher`] sends payloads
//! and announces them on the stream's event service; a [`StreamSubscriber`]
//! owns the matching `Listener`, so it can wait in a WaitSet, and drains the
//! events and the samples together.
//!
//! Why: iceoryx2 0.10 cannot attach a `Subscriber` to a WaitSet, only a
//! `Listener`; so every data service has an event service beside it, and the
//! pairing, the limits from `incline_layout::services` and the order of
//! operations (send, then notify; consume events, then receive) live here
//! once instead of in every process.

use core::fmt::Debug;

use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{
    ipc, EventId, FileDescriptor, FileDescriptorBased, Node, ServiceName, SynchronousMultiplexing,
    ZeroCopySend,
};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::service::service_name::ServiceNameError;
use incline_layout::services::{event_ids, service_names, NameError, ServiceNames, Stream};
use incline_layout::{Estimate, RawSample, Recorded, Resume};

/// A payload type that travels on one of incline's streams.
pub trait StreamPayload: Debug + Copy + ZeroCopySend + 'static {
    /// The stream (and so the service definition) of this payload.
    const STREAM: Stream;
}

impl StreamPayload for RawSample {
    const STREAM: Stream = Stream::Raw;
}

impl StreamPayload for Estimate {
    const STREAM: Stream = Stream::Estimate;
}

impl StreamPayload for Recorded {
    const STREAM: Stream = Stream::Recorded;
}

impl StreamPayload for Resume {
    const STREAM: Stream = Stream::Resume;
}

/// Publishes [`RawSample`]s of one sensor (acquisition).
pub type RawPublisher = StreamPublisher<RawSample>;
/// Receives [`RawSample`]s of one sensor (worker, recorder).
pub type RawSubscriber = StreamSubscriber<RawSample>;
/// Publishes [`Estimate`]s of one segment (worker).
pub type EstimatePublisher = StreamPublisher<Estimate>;
/// Receives [`Estimate`]s of one segment (publisher, recorder).
pub type EstimateSubscriber = StreamSubscriber<Estimate>;
/// Publishes [`Recorded`] progress of one segment (publisher).
pub type RecordedPublisher = StreamPublisher<Recorded>;
/// Receives [`Recorded`] progress of one segment (acquisition at full speed).
pub type RecordedSubscriber = StreamSubscriber<Recorded>;
/// Publishes a worker's [`Resume`] request (worker).
pub type ResumePublisher = StreamPublisher<Resume>;
/// Receives [`Resume`] requests of one segment (acquisition).
pub type ResumeSubscriber = StreamSubscriber<Resume>;

/// Why the services of a stream could not be opened or created.
#[derive(Debug, thiserror::Error)]
pub enum ServiceOpenError {
    /// The sensor or segment key breaks the naming rules.
    #[error(transparent)]
    Key(#[from] NameError),
    /// iceoryx2 refused the service name (cannot happen for names made by
    /// `service_names`, kept for completeness).
    #[error("iceoryx2 refused service name {name:?}: {source:?}")]
    ServiceName {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        source: ServiceNameError,
    },
    /// The data service could not be opened or created: a process of another
    /// build created it with another payload type (`IncompatibleTypes`) or
    /// smaller limits, or it is left over from a crash during creation.
    #[error("data service {name:?}: {source:?}")]
    Data {
        /// The service name.
        name: String,
        /// iceoryx2's reason.
        source: PublishSubscribeOpenOrCreateError,
    },
    /// The event service could not be opened or created (same causes as
    /// [`ServiceOpenError::Data`]).
    #[error("event service {name:?}: {source:?}")]
    Event {
        /// The service name.
        name: String,
        /// iceoryx2's reason.
        source: EventOpenOrCreateError,
    },
}

/// Why a [`StreamPublisher`] could not be created.
#[derive(Debug, thiserror::Error)]
pub enum PublisherOpenError {
    /// The stream's services could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceOpenError),
    /// The service already has its maximum number of publishers, or the
    /// publisher's shared-memory data segment could not be created.
    #[error("publisher on {name:?}: {source:?}")]
    Publisher {
        /// The data service name.
        name: String,
        /// iceoryx2's reason.
        source: PublisherCreateError,
    },
    /// The event service already has its maximum number of notifiers.
    #[error("notifier on {name:?}: {source:?}")]
    Notifier {
        /// The event service name.
        name: String,
        /// iceoryx2's reason.
        source: NotifierCreateError,
    },
    /// Connecting to the existing subscribers failed (their shared memory
    /// could not be mapped).
    #[error("connecting publisher on {name:?}: {source:?}")]
    Connect {
        /// The data service name.
        name: String,
        /// iceoryx2's reason.
        source: ConnectionFailure,
    },
}

/// Why a [`StreamSubscriber`] could not be created.
#[derive(Debug, thiserror::Error)]
pub enum SubscriberOpenError {
    /// The stream's services could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceOpenError),
    /// The service already has its maximum number of subscribers, or the
    /// requested buffer exceeds the service's.
    #[error("subscriber on {name:?}: {source:?}")]
    Subscriber {
        /// The data service name.
        name: String,
        /// iceoryx2's reason.
        source: SubscriberCreateError,
    },
    /// The event service already has its maximum number of listeners, or the
    /// listener's socket could not be created under the root path.
    #[error("listener on {name:?}: {source:?}")]
    Listener {
        /// The event service name.
        name: String,
        /// iceoryx2's reason.
        source: ListenerCreateError,
    },
    /// Connecting to the existing publishers failed (their shared memory
    /// could not be mapped).
    #[error("connecting subscriber on {name:?}: {source:?}")]
    Connect {
        /// The data service name.
        name: String,
        /// iceoryx2's reason.
        source: ConnectionFailure,
    },
}

/// Why a payload could not be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// No shared-memory sample could be loaned (all loans in use, the data
    /// segment is full).
    #[error("loaning a sample: {0:?}")]
    Loan(LoanError),
    /// The sample was not delivered to every subscriber (a connection is
    /// broken or corrupted).
    #[error("sending a sample: {0:?}")]
    Send(SendError),
    /// The sample was sent, but the subscribers could not be notified; they
    /// receive it with the next notification or deadline wake-up.
    #[error("sample sent to {delivered} subscriber(s) but notifying failed: {source:?}")]
    Notify {
        /// Subscribers the sample reached.
        delivered: usize,
        /// iceoryx2's reason.
        source: NotifierNotifyError,
    },
}

/// Why draining a [`StreamSubscriber`] failed.
#[derive(Debug, thiserror::Error)]
pub enum DrainError {
    /// Reading the pending notifications failed.
    #[error("reading notifications on {name:?}: {source:?}")]
    Listen {
        /// The event service name.
        name: String,
        /// iceoryx2's reason.
        source: ListenerWaitError,
    },
    /// Receiving a sample failed (too many samples held, a publisher's
    /// memory could not be mapped).
    #[error("receiving on {name:?}: {source:?}")]
    Receive {
        /// The data service name.
        name: String,
        /// iceoryx2's reason.
        source: ReceiveError,
    },
}

/// What one [`StreamSubscriber::drain`] call found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drained {
    /// Payloads received and handed to the callback (a batch counts each).
    pub samples: usize,
    /// "Samples sent" notifications consumed (several sends may merge into
    /// one).
    pub sample_notifications: u64,
    /// Publishers that connected.
    pub publishers_connected: u64,
    /// Publishers that went away cleanly.
    pub publishers_disconnected: u64,
    /// Publishers whose process died (reported once its resources were
    /// cleaned up).
    pub publishers_died: u64,
}

struct Services<T: StreamPayload> {
    names: ServiceNames,
    data: publish_subscribe::PortFactory<ipc::Service, [T], ()>,
    event: event::PortFactory<ipc::Service>,
}

fn service_name(name: &str) -> Result<ServiceName, ServiceOpenError> {
    ServiceName::new(name).map_err(|source| ServiceOpenError::ServiceName {
        name: name.to_owned(),
        source,
    })
}

/// Opens (or creates) the data and event services of `T`'s stream for `key`
/// with exactly the limits of `incline_layout::services`.
fn open_services<T: StreamPayload>(
    node: &Node<ipc::Service>,
    key: &str,
) -> Result<Services<T>, ServiceOpenError> {
    let spec = T::STREAM.spec();
    let names = service_names(T::STREAM, key)?;
    let d = &spec.data;
    let data = node
        .service_builder(&service_name(&names.data)?)
        .publish_subscribe::<[T]>()
        .subscriber_max_buffer_size(d.subscriber_max_buffer_size)
        .history_size(d.history_size)
        .max_publishers(d.max_publishers)
        .max_subscribers(d.max_subscribers)
        .max_nodes(d.max_nodes)
        .subscriber_max_borrowed_samples(d.subscriber_max_borrowed_samples)
        .enable_safe_overflow(d.enable_safe_overflow)
        .open_or_create()
        .map_err(|source| ServiceOpenError::Data {
            name: names.data.clone(),
            source,
        })?;
    let e = &spec.event;
    let event = node
        .service_builder(&service_name(&names.event)?)
        .event()
        .max_notifiers(e.max_notifiers)
        .max_listeners(e.max_listeners)
        .max_nodes(e.max_nodes)
        .event_id_max_value(e.event_id_max_value)
        .notifier_created_event(EventId::new(event_ids::PUBLISHER_CREATED))
        .notifier_dropped_event(EventId::new(event_ids::PUBLISHER_DROPPED))
        .notifier_dead_event(EventId::new(event_ids::PUBLISHER_DEAD))
        .open_or_create()
        .map_err(|source| ServiceOpenError::Event {
            name: names.event.clone(),
            source,
        })?;
    tracing::debug!(data = %names.data, event = %names.event, "iceoryx2 services opened");
    Ok(Services { names, data, event })
}

/// Publishes one stream (`T`'s) of one sensor or segment: loans a sample in
/// shared memory, writes it in place, sends it, then notifies the stream's
/// event service.
///
/// Not `Send` (iceoryx2 `ipc::Service` ports are not): create it on the
/// thread that publishes.
pub struct StreamPublisher<T: StreamPayload> {
    key: String,
    // Ports first: fields drop in order, ports before their services.
    publisher: Publisher<ipc::Service, [T], ()>,
    max_slice_len: usize,
    notifier: Notifier<ipc::Service>,
    services: Services<T>,
}

impl<T: StreamPayload> Debug for StreamPublisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StreamPublisher")
            .field("stream", &T::STREAM)
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

impl<T: StreamPayload> StreamPublisher<T> {
    /// Opens (or creates) the services of `T`'s stream for `key` on `node`
    /// and creates the publisher and its notifier.
    pub fn open(node: &Node<ipc::Service>, key: &str) -> Result<Self, PublisherOpenError> {
        let services = open_services::<T>(node, key)?;
        let spec = T::STREAM.spec();
        let publisher = services
            .data
            .publisher_builder()
            .max_loaned_samples(spec.data.publisher_max_loaned_samples)
            .initial_max_slice_len(spec.data.max_slice_len)
            // Without safe overflow, a full subscriber is waited for.
            .backpressure_strategy(if spec.data.enable_safe_overflow {
                iceoryx2::prelude::BackpressureStrategy::DiscardData
            } else {
                iceoryx2::prelude::BackpressureStrategy::RetryUntilDelivered
            })
            .create()
            .map_err(|source| PublisherOpenError::Publisher {
                name: services.names.data.clone(),
                source,
            })?;
        let notifier = services
            .event
            .notifier_builder()
            .default_event_id(EventId::new(event_ids::SAMPLES))
            .create()
            .map_err(|source| PublisherOpenError::Notifier {
                name: services.names.event.clone(),
                source,
            })?;
        let connect = |source| PublisherOpenError::Connect {
            name: services.names.data.clone(),
            source,
        };
        publisher.update_connections().map_err(connect)?;
        notifier.update_connections().map_err(connect)?;
        Ok(Self {
            key: key.to_owned(),
            publisher,
            max_slice_len: spec.data.max_slice_len,
            notifier,
            services,
        })
    }

    /// The sensor or segment key.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The names of the data and event services.
    pub fn service_names(&self) -> &ServiceNames {
        &self.services.names
    }

    /// Writes `value` into a loaned shared-memory sample (a batch of one),
    /// sends it and notifies the listeners. Returns how many subscribers
    /// received it.
    pub fn publish(&self, value: T) -> Result<usize, PublishError> {
        self.publish_with(value, |_| {})
    }

    /// Like [`StreamPublisher::publish`], but lets `fill` finish the sample in
    /// place right before it is sent (e.g. to stamp `acq_send_ns`). The
    /// sample starts as `initial`.
    pub fn publish_with(
        &self,
        initial: T,
        fill: impl FnOnce(&mut T),
    ) -> Result<usize, PublishError> {
        let delivered = self.send_with(initial, fill)?;
        self.notify(delivered)
    }

    /// Like [`StreamPublisher::publish_with`] but without the notification:
    /// for bursts, followed by one [`StreamPublisher::notify_subscribers`]
    /// (a notification is a system call; subscribers drain everything on
    /// each wake, so one per burst loses nothing).
    pub fn send_with(&self, initial: T, fill: impl FnOnce(&mut T)) -> Result<usize, PublishError> {
        let sample = self
            .publisher
            .loan_slice_uninit(1)
            .map_err(PublishError::Loan)?;
        let mut sample = sample.write_from_fn(|_| initial);
        if let Some(p) = sample.payload_mut().first_mut() {
            fill(p);
        }
        sample.send().map_err(PublishError::Send)
    }

    /// Sends `values` in batches of at most [`StreamPublisher::max_batch`]
    /// payloads (one shared-memory sample each), letting `fill` finish each
    /// payload in place right before its batch is sent; without a
    /// notification (follow with [`StreamPublisher::notify_subscribers`]).
    /// Subscribers see the payloads one by one, in order, exactly as if each
    /// had been sent alone. Returns how many subscribers received the last
    /// batch (0 for no values).
    pub fn send_batch(
        &self,
        values: &[T],
        mut fill: impl FnMut(&mut T),
    ) -> Result<usize, PublishError> {
        let mut delivered = 0;
        for chunk in values.chunks(self.max_slice_len.max(1)) {
            let sample = self
                .publisher
                .loan_slice_uninit(chunk.len())
                .map_err(PublishError::Loan)?;
            let mut sample = sample.write_from_slice(chunk);
            for p in sample.payload_mut().iter_mut() {
                fill(p);
            }
            delivered = sample.send().map_err(PublishError::Send)?;
        }
        Ok(delivered)
    }

    /// Payloads one shared-memory sample carries at most (the stream's
    /// `max_slice_len`).
    pub fn max_batch(&self) -> usize {
        self.max_slice_len
    }

    /// Wake the subscribers for what [`StreamPublisher::send_with`] sent.
    pub fn notify_subscribers(&self) -> Result<(), PublishError> {
        self.notify(0).map(|_| ())
    }

    fn notify(&self, delivered: usize) -> Result<usize, PublishError> {
        self.notifier
            .notify()
            .map_err(|source| PublishError::Notify { delivered, source })?;
        Ok(delivered)
    }

    /// Connects subscribers that appeared since the last send (sending does
    /// this too) and delivers their history.
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        self.publisher.update_connections()?;
        self.notifier.update_connections()
    }

    /// Subscribers the stream's service lists (alive or not yet cleaned
    /// up): a send that reaches none of them while some are listed did not
    /// connect.
    pub fn listed_subscribers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.services.data.dynamic_config().number_of_subscribers()
    }
}

/// Receives one stream (`T`'s) of one sensor or segment, and owns the
/// `Listener` of its event service so that it can wait in a WaitSet
/// ([`crate::EventLoop`], or attach it yourself: it implements
/// `SynchronousMultiplexing`).
///
/// Not `Send` (iceoryx2 `ipc::Service` ports are not).
pub struct StreamSubscriber<T: StreamPayload> {
    key: String,
    subscriber: Subscriber<ipc::Service, [T], ()>,
    listener: Listener<ipc::Service>,
    services: Services<T>,
}

impl<T: StreamPayload> Debug for StreamSubscriber<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StreamSubscriber")
            .field("stream", &T::STREAM)
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

impl<T: StreamPayload> StreamSubscriber<T> {
    /// Opens (or creates) the services of `T`'s stream for `key` on `node`
    /// and creates the listener and the subscriber (buffer: the service's
    /// maximum).
    pub fn open(node: &Node<ipc::Service>, key: &str) -> Result<Self, SubscriberOpenError> {
        let services = open_services::<T>(node, key)?;
        let spec = T::STREAM.spec();
        // The listener first: a notification sent between the two creations
        // then still wakes us for the sample.
        let listener = services
            .event
            .listener_builder()
            .create()
            .map_err(|source| SubscriberOpenError::Listener {
                name: services.names.event.clone(),
                source,
            })?;
        let subscriber = services
            .data
            .subscriber_builder()
            .buffer_size(spec.data.subscriber_max_buffer_size)
            .create()
            .map_err(|source| SubscriberOpenError::Subscriber {
                name: services.names.data.clone(),
                source,
            })?;
        subscriber
            .update_connections()
            .map_err(|source| SubscriberOpenError::Connect {
                name: services.names.data.clone(),
                source,
            })?;
        Ok(Self {
            key: key.to_owned(),
            subscriber,
            listener,
            services,
        })
    }

    /// The sensor or segment key.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The names of the data and event services.
    pub fn service_names(&self) -> &ServiceNames {
        &self.services.names
    }

    /// The listener of the stream's event service (to attach to a WaitSet).
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consumes every pending notification, then receives every queued
    /// sample and hands each to `on_sample`, oldest first.
    ///
    /// Notifications first: a sample sent after the receive loop ends comes
    /// with a notification that is still pending for the next wake-up, so no
    /// sample waits for a later one.
    pub fn drain(&self, mut on_sample: impl FnMut(&T)) -> Result<Drained, DrainError> {
        let mut drained = Drained::default();
        self.listener
            .try_wait(|activation| {
                let count = activation.count;
                match activation.id.as_value() {
                    event_ids::SAMPLES => drained.sample_notifications += count,
                    event_ids::PUBLISHER_CREATED => drained.publishers_connected += count,
                    event_ids::PUBLISHER_DROPPED => drained.publishers_disconnected += count,
                    event_ids::PUBLISHER_DEAD => drained.publishers_died += count,
                    other => tracing::debug!(
                        event_id = other,
                        service = %self.services.names.event,
                        "ignoring unknown event id"
                    ),
                }
            })
            .map_err(|source| DrainError::Listen {
                name: self.services.names.event.clone(),
                source,
            })?;
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(|source| DrainError::Receive {
                    name: self.services.names.data.clone(),
                    source,
                })?;
            let Some(sample) = sample else { break };
            for p in sample.payload() {
                on_sample(p);
            }
            drained.samples += sample.payload().len();
        }
        Ok(drained)
    }

    /// Connects publishers that appeared since the last receive (receiving
    /// does this too).
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        self.subscriber.update_connections()
    }
}

impl<T: StreamPayload> FileDescriptorBased for StreamSubscriber<T> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: StreamPayload> SynchronousMultiplexing for StreamSubscriber<T> {}
