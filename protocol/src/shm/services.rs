//! The run's iceoryx2 services, and the ports the world publishes on.

use super::*;

pub type StateService =
    publish_subscribe::PortFactory<ipc::Service, [SnapshotEntry], SnapshotHeader>;

pub type AlphaService = publish_subscribe::PortFactory<ipc::Service, [ScaleBroadcast], AlphaHeader>;

pub type NearService = publish_subscribe::PortFactory<ipc::Service, [u32], NearHeader>;

pub type InputService = publish_subscribe::PortFactory<ipc::Service, Uplink, ()>;

pub type EventService = event::PortFactory<ipc::Service>;

/// The services of one run, opened or created with capacities derived from N.
pub struct Services {
    pub state: StateService,
    /// `<run>/world/state` as an event, notified once per tick for iceoryx2's own tools and
    /// bindings (the Python example); the run's processes wait on the run's bell instead
    /// ([`crate::wake::Bell`]). None for an agent, which never opens it.
    pub state_event: Option<EventService>,
    /// `<run>/world/near`: None for an agent, which finds its own list in the snapshot.
    pub near: Option<NearService>,
    pub alpha: AlphaService,
    /// `<run>/agent/input/<g>`, by group g ([`input_group`]); None for groups not opened.
    pub input: Vec<Option<InputService>>,
}

/// Robots per input service. A subscriber looks through its publishers' queues from the first
/// on every receive, so that one service for all N agents would cost the world O(N²) per tick
/// to collect N inputs; groups keep that O(N · INPUT_GROUP).
pub const INPUT_GROUP: usize = 32;

/// The number of input services for N robots.
pub fn input_groups(robots: usize) -> usize {
    robots.div_ceil(INPUT_GROUP).max(1)
}

/// The input service robot i publishes on.
pub fn input_group(robot: usize) -> usize {
    robot / INPUT_GROUP
}

/// The name of input service g under the run namespace.
pub fn input_name(group: usize) -> String {
    format!("{INPUT}/{group}")
}

/// Service names under the run namespace.
pub const STATE: &str = "world/state";

pub const NEAR: &str = "world/near";

pub const ALPHA: &str = "swarm/alpha";

/// What a viewer sees of a tick (only with the world's `--view-rate`; see [`ViewHeader`] and [`ViewEntry`]).
pub const VIEW: &str = "world/view";

/// Live parameter changes asked of a paced or real-time run (see [`TuneRequest`]).
pub const TUNE: &str = "world/tune";

/// The prefix of the input services, `agent/input/<g>`.
pub const INPUT: &str = "agent/input";

/// The run's publish-subscribe services: name, iceoryx2 type name of the payload and header.
pub const PUBSUB: &[(&str, &str, &str)] = &[
    (STATE, "[swarm::SnapshotEntry]", "swarm::SnapshotHeader"),
    (NEAR, "[u32]", "swarm::NearHeader"),
    (ALPHA, "[swarm::ScaleBroadcast]", "swarm::AlphaHeader"),
    (INPUT, "swarm::Uplink", "()"), // one service per group: agent/input/<g>
    (VIEW, "[swarm::ViewEntry]", "swarm::ViewHeader"),
    (TUNE, "swarm::TuneRequest", "()"),
];

/// The run's event services.
pub const EVENTS: &[&str] = &[STATE];

impl Services {
    /// Opens the run's services, creating them if this process comes first. Both sides pass
    /// the same N, so the capacities agree whoever creates them.
    pub fn open(node: &Node<ipc::Service>, run: &RunId, robots: usize) -> Result<Self, IpcError> {
        Self::build(node, run, robots, true, None)
    }

    /// What agent `robot` opens: its own input group, and no control service.
    pub fn open_for_agent(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
        robot: usize,
    ) -> Result<Self, IpcError> {
        Self::build(node, run, robots, true, Some(robot))
    }

    /// The input service robot i publishes on.
    pub fn input_of(&self, robot: usize) -> Result<&InputService, IpcError> {
        self.input
            .get(input_group(robot))
            .and_then(Option::as_ref)
            .ok_or_else(|| IpcError::NotOpened {
                what: format!("input service of robot {robot}"),
            })
    }

    /// Every input service opened, with its group.
    pub fn inputs(&self) -> impl Iterator<Item = (usize, &InputService)> {
        self.input
            .iter()
            .enumerate()
            .filter_map(|(g, s)| s.as_ref().map(|s| (g, s)))
    }

    /// The neighbour lists' service `world/near` (not opened by agents).
    pub fn near(&self) -> Result<&NearService, IpcError> {
        self.near.as_ref().ok_or_else(|| IpcError::NotOpened {
            what: format!("service {NEAR}"),
        })
    }

    /// The event service of `world/state` (not opened by agents).
    pub fn state_event(&self) -> Result<&EventService, IpcError> {
        self.state_event
            .as_ref()
            .ok_or_else(|| IpcError::NotOpened {
                what: format!("event service {STATE}"),
            })
    }

    /// Opens the services of a live run without ever creating them (for inspectors).
    pub fn open_existing(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
    ) -> Result<Self, IpcError> {
        Self::build(node, run, robots, false, None)
    }

    fn build(
        node: &Node<ipc::Service>,
        run: &RunId,
        robots: usize,
        create: bool,
        agent: Option<usize>,
    ) -> Result<Self, IpcError> {
        let nodes = robots + 1 + SPARE_PORTS;
        let state =
            world_slices::<SnapshotEntry, SnapshotHeader>(node, run, STATE, robots, 2, 2, create)?;
        // An agent finds its own list in the snapshot: opening the lists' service would cost
        // each agent's start-up as much as the α relay's (about 80 µs).
        let near = match agent {
            Some(_) => None,
            None => Some(world_slices::<u32, NearHeader>(
                node, run, NEAR, robots, 2, 2, create,
            )?),
        };
        let alpha =
            world_slices::<ScaleBroadcast, AlphaHeader>(node, run, ALPHA, robots, 4, 2, create)?;
        let group = |g: usize| -> Result<InputService, IpcError> {
            let name = input_name(g);
            let members = (robots - (g * INPUT_GROUP).min(robots)).min(INPUT_GROUP);
            let b = node
                .service_builder(&run.service_name(&name)?)
                .publish_subscribe::<Uplink>()
                .max_publishers(members + SPARE_PORTS)
                .max_subscribers(1 + SPARE_PORTS)
                .max_nodes(nodes)
                .history_size(0)
                .subscriber_max_buffer_size(4);
            let what = format!("service {run}/{name}");
            if create {
                b.open_or_create().map_err(iox(what))
            } else {
                b.open().map_err(iox(what))
            }
        };
        let input = (0..input_groups(robots))
            .map(|g| match agent {
                Some(i) if input_group(i) != g => Ok(None),
                _ => group(g).map(Some),
            })
            .collect::<Result<Vec<_>, _>>()?;
        // A notifier visits every listener slot of its service on every notification: the
        // event has room for a few outside listeners only.
        let state_event = if agent.is_some() {
            None
        } else {
            let b = node
                .service_builder(&run.service_name(STATE)?)
                .event()
                .event_id_max_value(EVENT_ID_MAX)
                .max_listeners(SPARE_PORTS)
                .max_notifiers(1 + SPARE_PORTS)
                .max_nodes(nodes);
            let what = format!("event service {run}/{STATE}");
            Some(if create {
                b.open_or_create().map_err(iox(what))?
            } else {
                b.open().map_err(iox(what))?
            })
        };
        Ok(Self {
            state,
            state_event,
            near,
            alpha,
            input,
        })
    }
}

/// How many nodes have `service` open.
pub fn nodes_on<P: PortFactory<Service = ipc::Service>>(service: &P) -> usize {
    let mut n = 0;
    let _ = service.nodes(|_| {
        n += 1;
        CallbackProgression::Continue
    });
    n
}

/// A service on which the world publishes slices to every agent (and inspectors): at most
/// `buffer` samples queued per subscriber, `borrowed` held at once.
pub(crate) fn world_slices<T, H>(
    node: &Node<ipc::Service>,
    run: &RunId,
    name: &str,
    robots: usize,
    buffer: usize,
    borrowed: usize,
    create: bool,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [T], H>, IpcError>
where
    T: std::fmt::Debug + IceoryxSend + ZeroCopySend,
    H: std::fmt::Debug + ZeroCopySend,
{
    let b = node
        .service_builder(&run.service_name(name)?)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .max_publishers(1 + SPARE_PORTS)
        .max_subscribers(robots + 1 + SPARE_PORTS)
        .max_nodes(robots + 1 + SPARE_PORTS)
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(borrowed);
    let what = format!("service {run}/{name}");
    if create {
        b.open_or_create().map_err(iox(what))
    } else {
        b.open().map_err(iox(what))
    }
}

/// A WaitSet that returns on SIGINT/SIGTERM, so that a waiting process can clean up (the
/// replay's pacing timer; the run's processes wait on [`crate::wake::Bell`]).
pub fn waitset() -> Result<WaitSet<ipc::Service>, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(iox("creating a waitset"))
}

pub type StatePublisher =
    iceoryx2::port::publisher::Publisher<ipc::Service, [SnapshotEntry], SnapshotHeader>;

pub type NearPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, [u32], NearHeader>;

pub type InputPublisher = iceoryx2::port::publisher::Publisher<ipc::Service, Uplink, ()>;

pub type AlphaPublisher =
    iceoryx2::port::publisher::Publisher<ipc::Service, [ScaleBroadcast], AlphaHeader>;

/// Words of neighbour lists the near publisher holds: twice the first tick's, and at least what
/// the "everyone" form needs.
pub(crate) fn near_capacity(robots: usize, near_words: usize) -> usize {
    near_words.max(2 * robots + 1)
}

/// The ports a world publishes with: snapshots, the α relay, and the notifier that wakes agents.
pub struct WorldPorts {
    pub state: StatePublisher,
    pub near: NearPublisher,
    /// Words the near publisher holds.
    pub near_capacity: usize,
    pub alpha: AlphaPublisher,
    pub notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

impl Services {
    /// A world's publishing ports, sized for N robots and, at first, `near_words` words of
    /// neighbour lists.
    pub fn world_ports(&self, robots: usize, near_words: usize) -> Result<WorldPorts, IpcError> {
        Ok(WorldPorts {
            state: self
                .state
                .publisher_builder()
                .initial_max_slice_len(robots)
                .create()
                .map_err(iox("state publisher"))?,
            // Fixed memory: a publisher that may grow its memory gives every subscriber's
            // connection room for all its possible segments (measured: 274 kB instead of 7 kB
            // per agent at N = 256, most of the start-up time at N = 1024, in zeroed pages).
            near: self
                .near()?
                .publisher_builder()
                .initial_max_slice_len(near_capacity(robots, near_words))
                .create()
                .map_err(iox("near publisher"))?,
            near_capacity: near_capacity(robots, near_words),
            alpha: self
                .alpha
                .publisher_builder()
                .initial_max_slice_len(robots)
                .create()
                .map_err(iox("alpha publisher"))?,
            notifier: self
                .state_event()?
                .notifier_builder()
                .create()
                .map_err(iox("state notifier"))?,
        })
    }
}

impl WorldPorts {
    /// Publishes the neighbour lists of tick `tick` (attempt `attempt`).
    /// Lists longer than the publisher's memory go out as "everyone is near everyone" (see
    /// [`NearHeader::reach`]).
    pub fn send_near(&self, near: &crate::Near, tick: u64, attempt: u32) -> Result<(), IpcError> {
        let fits = near.word_count() <= self.near_capacity;
        let n = near.robots();
        let (entries, reach, len) = if fits {
            (near.entries(), near.reach(), near.word_count())
        } else {
            (0, f64::INFINITY, n + 1 + near.down_count())
        };
        let mut batch = self
            .near
            .loan_slice_uninit(len)
            .map_err(iox("loaning neighbour lists"))?;
        *batch.user_header_mut() = NearHeader {
            tick,
            attempt,
            robots: n as u32,
            entries: entries as u32,
            down: near.down_count() as u32,
            reach,
        };
        let mut words: Box<dyn Iterator<Item = u32>> = if fits {
            Box::new(near.words())
        } else {
            Box::new(std::iter::repeat_n(0, n + 1).chain(near.view().down().iter().copied()))
        };
        batch
            .write_from_fn(|_| words.next().unwrap_or(0))
            .send()
            .map_err(iox("sending neighbour lists"))?;
        Ok(())
    }
}
