//! A ROS1 node: master registration (XML-RPC), the slave API, and TCPROS publishers and
//! subscribers with TCP_NODELAY.
//!
//! The node re-registers all its topics when the master comes back after a restart
//! (it polls the master's `getPid`), and subscriber connections reconnect while the
//! publisher is still listed.

use std::collections::{BTreeSet, HashMap, HashSet, VecDeque};
use std::marker::PhantomData;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::tcp::OwnedWriteHalf;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, watch};
use tokio::task::JoinHandle;
use tracing::{debug, info, warn};

use super::http;
use super::net;
use super::tcpros;
use super::wire::{DecodeError, Time};
use super::xmlrpc::{self, RpcError, Value};
use crate::msgs::RosMessage;

/// How to start a node.
#[derive(Debug, Clone)]
pub struct NodeOptions {
    /// The node's ROS name (caller id), absolute, for example `/hummingbird/edge_mpc_controller`.
    pub name: String,
    /// `http://host:port/` of the master.
    pub master_uri: String,
    /// Host name or IP other nodes use to reach this one (from `ROS_IP` / `ROS_HOSTNAME`).
    pub advertise_host: String,
    /// Local address to listen on (the slave API and TCPROS).
    pub bind_ip: IpAddr,
    /// Timeout of one XML-RPC call.
    pub call_timeout: Duration,
    /// How often the master is checked for a restart (`getPid`).
    pub master_check_interval: Duration,
    /// How often the node asks the master again for its subscriptions' publishers (a
    /// `publisherUpdate` the master sent and this node never got would otherwise leave it
    /// unconnected) and, with `restore_peers`, who uses its topics. Every call costs the
    /// master (a Python process each) CPU: at 0.5 s, a controller's were most of its
    /// master's work at rest. A new TCPROS link makes the next check read who uses its
    /// topics anyway.
    pub refresh_interval: Duration,
    /// Register again when the master restarts. roscpp and rospy nodes do not; `false`
    /// behaves like them (a stand-in for a real UAV's nodes in tests).
    pub register_again: bool,
    /// When the master restarts, also register again the peers this node has a live
    /// link with, as the master had them (see [`super::peers`]).
    pub restore_peers: bool,
}

/// How often a node refreshes its publishers and peers by default.
pub const DEFAULT_REFRESH_INTERVAL: Duration = Duration::from_secs(5);

impl NodeOptions {
    /// Options for a node on loopback.
    pub fn loopback(name: &str, master_uri: &str) -> Self {
        Self {
            name: name.into(),
            master_uri: master_uri.into(),
            advertise_host: "127.0.0.1".into(),
            bind_ip: IpAddr::V4(std::net::Ipv4Addr::LOCALHOST),
            call_timeout: Duration::from_secs(2),
            master_check_interval: Duration::from_millis(500),
            refresh_interval: DEFAULT_REFRESH_INTERVAL,
            register_again: true,
            restore_peers: true,
        }
    }
}

/// A TCPROS connection of a topic, as seen from this node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkInfo {
    /// The peer's caller id (subscribers) or XML-RPC URI (publishers).
    pub peer: String,
    /// The peer's TCP address.
    pub addr: SocketAddr,
    /// Whether the peer asked for TCP_NODELAY in its connection header (inbound) or this node did (outbound).
    pub nodelay_requested: bool,
    /// TCP_NODELAY as read back from this node's socket (`getsockopt`).
    pub nodelay_on_socket: bool,
}

type Handler = Arc<dyn Fn(&[u8], Time) + Send + Sync>;

struct PubTopic {
    topic: String,
    msg_type: &'static str,
    md5: &'static str,
    definition: &'static str,
    /// Set TCP_NODELAY on every connection, requested or not.
    force_nodelay: bool,
    links: Mutex<Vec<PubLink>>,
    next_seq: AtomicU64,
}

struct PubLink {
    id: u64,
    info: LinkInfo,
    out: Arc<LinkOut>,
}

/// Largest number of messages queued for a slow subscriber; newer ones are dropped.
const LINK_QUEUE: usize = 32;

/// The sending side of one subscriber connection. A publisher writes straight into the
/// socket when nothing is queued (no task hand-off on the control loop's path); what the
/// socket does not take at once is queued for the connection's task.
struct LinkOut {
    wr: OwnedWriteHalf,
    /// Queued frames and how much of the first one was written.
    pending: Mutex<(VecDeque<Arc<Vec<u8>>>, usize)>,
    wake: Notify,
    closed: AtomicBool,
}

impl LinkOut {
    fn send(&self, frame: &Arc<Vec<u8>>) -> bool {
        if self.closed.load(Ordering::Acquire) {
            return false;
        }
        let mut p = lock(&self.pending);
        if p.0.is_empty() {
            match self.wr.try_write(frame) {
                Ok(n) if n == frame.len() => return true,
                Ok(n) => *p = (VecDeque::from([frame.clone()]), n),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => *p = (VecDeque::from([frame.clone()]), 0),
                Err(_) => {
                    self.closed.store(true, Ordering::Release);
                    drop(p);
                    self.wake.notify_one();
                    return false;
                }
            }
        } else if p.0.len() >= LINK_QUEUE {
            return false;
        } else {
            p.0.push_back(frame.clone());
        }
        drop(p);
        self.wake.notify_one();
        true
    }

    /// Writes out everything queued.
    async fn flush(&self) -> std::io::Result<()> {
        loop {
            let (frame, offset) = {
                let p = lock(&self.pending);
                match p.0.front() {
                    Some(f) => (f.clone(), p.1),
                    None => return Ok(()),
                }
            };
            self.wr.writable().await?;
            match self.wr.try_write(&frame[offset..]) {
                Ok(n) => {
                    let mut p = lock(&self.pending);
                    if offset + n == frame.len() {
                        p.0.pop_front();
                        p.1 = 0;
                    } else {
                        p.1 = offset + n;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) => return Err(e),
            }
        }
    }
}

struct SubTopic {
    topic: String,
    msg_type: &'static str,
    md5: &'static str,
    definition: &'static str,
    handler: Handler,
    /// Publisher URIs the master lists for the topic.
    wanted: Mutex<HashSet<String>>,
    /// Running connection tasks by publisher URI.
    connections: Mutex<HashMap<String, JoinHandle<()>>>,
    links: Mutex<HashMap<String, LinkInfo>>,
}

struct Inner {
    opts: NodeOptions,
    slave_uri: String,
    tcpros_port: u16,
    pubs: Mutex<HashMap<String, Arc<PubTopic>>>,
    subs: Mutex<HashMap<String, Arc<SubTopic>>>,
    registered: AtomicBool,
    /// Bumped by every advertise and subscribe after its topic is in `pubs` or `subs`: a
    /// registration of everything that saw it change registers again (see
    /// [`RosNode::register_settled`]).
    topics_added: AtomicU64,
    /// A TCPROS link came up since the peer book was last read.
    links_changed: AtomicBool,
    reregistrations: AtomicU64,
    /// Who uses this node's topics, while the master lives.
    peers: Mutex<super::peers::PeerBook>,
    /// Registrations made on peers' behalf after master restarts.
    peers_restored: AtomicU64,
    next_link: AtomicU64,
    shutdown_tx: watch::Sender<bool>,
    /// Set when the master (or `rosnode kill`) asked this node to shut down.
    kill_requested: watch::Sender<bool>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running ROS1 node. Cheap to clone.
#[derive(Clone)]
pub struct RosNode {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for RosNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosNode")
            .field("name", &self.inner.opts.name)
            .field("uri", &self.inner.slave_uri)
            .finish()
    }
}

/// A typed publisher.
pub struct Publisher<M> {
    node: RosNode,
    topic: Arc<PubTopic>,
    _m: PhantomData<fn(M)>,
}

impl<M> std::fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Publisher").field("topic", &self.topic.topic).finish()
    }
}

impl RosNode {
    /// Binds the slave API and TCPROS ports and starts watching the master. Registration
    /// happens in the background: [`RosNode::is_registered`] tells when it succeeded.
    pub async fn start(opts: NodeOptions) -> std::io::Result<Self> {
        let slave = TcpListener::bind((opts.bind_ip, 0)).await?;
        let tcpros = TcpListener::bind((opts.bind_ip, 0)).await?;
        let slave_uri = format!("http://{}:{}/", opts.advertise_host, slave.local_addr()?.port());
        let (shutdown_tx, _) = watch::channel(false);
        let (kill_requested, _) = watch::channel(false);
        let node = RosNode {
            inner: Arc::new(Inner {
                tcpros_port: tcpros.local_addr()?.port(),
                slave_uri,
                opts,
                pubs: Mutex::default(),
                subs: Mutex::default(),
                registered: AtomicBool::new(false),
                topics_added: AtomicU64::new(0),
                links_changed: AtomicBool::new(false),
                reregistrations: AtomicU64::new(0),
                peers: Mutex::default(),
                peers_restored: AtomicU64::new(0),
                next_link: AtomicU64::new(0),
                shutdown_tx,
                kill_requested,
                tasks: Mutex::default(),
            }),
        };
        let tasks = vec![
            tokio::spawn(node.clone().serve_slave_api(slave)),
            tokio::spawn(node.clone().serve_tcpros(tcpros)),
            tokio::spawn(node.clone().watch_master()),
        ];
        lock(&node.inner.tasks).extend(tasks);
        info!(node = %node.inner.opts.name, uri = %node.inner.slave_uri, master = %node.inner.opts.master_uri, "ROS node started");
        Ok(node)
    }

    /// The node's name.
    pub fn name(&self) -> &str {
        &self.inner.opts.name
    }

    /// The node's slave API URI.
    pub fn uri(&self) -> &str {
        &self.inner.slave_uri
    }

    /// Whether every topic is registered with a reachable master.
    pub fn is_registered(&self) -> bool {
        self.inner.registered.load(Ordering::SeqCst)
    }

    /// How often the node registered again after the master restarted.
    pub fn reregistrations(&self) -> u64 {
        self.inner.reregistrations.load(Ordering::Relaxed)
    }

    /// Registrations this node made again on its peers' behalf after master restarts.
    pub fn peer_registrations_restored(&self) -> u64 {
        self.inner.peers_restored.load(Ordering::Relaxed)
    }

    /// Resolves when the master or `rosnode kill` asked the node to shut down.
    pub fn kill_requested(&self) -> watch::Receiver<bool> {
        self.inner.kill_requested.subscribe()
    }

    fn shutting_down(&self) -> bool {
        *self.inner.shutdown_tx.borrow()
    }

    /// Advertises a topic. With `force_nodelay`, TCP_NODELAY is set on every connection,
    /// otherwise only where the subscriber asks for it.
    pub async fn advertise<M: RosMessage>(&self, topic: &str, force_nodelay: bool) -> Publisher<M> {
        let t = Arc::new(PubTopic {
            topic: topic.into(),
            msg_type: M::TYPE,
            md5: M::MD5,
            definition: M::DEFINITION,
            force_nodelay,
            links: Mutex::default(),
            next_seq: AtomicU64::new(0),
        });
        lock(&self.inner.pubs).insert(topic.into(), t.clone());
        self.inner.topics_added.fetch_add(1, Ordering::SeqCst);
        if self.is_registered()
            && let Err(e) = self.register_publisher(&t).await
        {
            warn!(topic, error = %e, "registering publisher failed; will retry");
            self.inner.registered.store(false, Ordering::Release);
        }
        Publisher {
            node: self.clone(),
            topic: t,
            _m: PhantomData,
        }
    }

    /// Subscribes to a topic. The handler gets each message (or why it did not decode)
    /// and the time its last byte arrived; it runs on the connection's task, so it must be quick.
    pub async fn subscribe<M: RosMessage>(
        &self,
        topic: &str,
        handler: impl Fn(Result<M, DecodeError>, Time) + Send + Sync + 'static,
    ) {
        let raw: Handler = Arc::new(move |bytes: &[u8], t: Time| handler(M::from_bytes(bytes), t));
        self.subscribe_raw(topic, (M::TYPE, M::MD5, M::DEFINITION), raw).await;
    }

    async fn subscribe_raw(
        &self,
        topic: &str,
        (msg_type, md5, definition): (&'static str, &'static str, &'static str),
        handler: Handler,
    ) {
        let t = Arc::new(SubTopic {
            topic: topic.into(),
            msg_type,
            md5,
            definition,
            handler,
            wanted: Mutex::default(),
            connections: Mutex::default(),
            links: Mutex::default(),
        });
        lock(&self.inner.subs).insert(topic.into(), t.clone());
        self.inner.topics_added.fetch_add(1, Ordering::SeqCst);
        if self.is_registered()
            && let Err(e) = self.register_subscriber(&t).await
        {
            warn!(topic, error = %e, "registering subscriber failed; will retry");
            self.inner.registered.store(false, Ordering::Release);
        }
    }

    /// Every TCPROS connection: (topic, `in` or `out`, link).
    pub fn connections(&self) -> Vec<(String, &'static str, LinkInfo)> {
        let mut out = vec![];
        for t in lock(&self.inner.subs).values() {
            out.extend(lock(&t.links).values().map(|l| (t.topic.clone(), "in", l.clone())));
        }
        for t in lock(&self.inner.pubs).values() {
            out.extend(lock(&t.links).iter().map(|l| (t.topic.clone(), "out", l.info.clone())));
        }
        out
    }

    /// Whether a subscription is connected to every publisher the master lists for its
    /// topic, other than this node (`false` for a topic it does not subscribe).
    pub fn subscription_settled(&self, topic: &str) -> bool {
        let subs = lock(&self.inner.subs);
        let Some(t) = subs.get(topic) else {
            return false;
        };
        let links = lock(&t.links);
        let me = self.uri().trim_end_matches('/');
        lock(&t.wanted)
            .iter()
            .filter(|u| u.trim_end_matches('/') != me)
            .all(|u| links.contains_key(u))
    }

    /// TCPROS connections of a subscribed topic.
    pub fn subscriber_links(&self, topic: &str) -> Vec<LinkInfo> {
        let subs = lock(&self.inner.subs);
        subs.get(topic)
            .map(|t| lock(&t.links).values().cloned().collect())
            .unwrap_or_default()
    }

    async fn master_call(&self, method: &str, params: &[Value]) -> Result<Value, RpcError> {
        xmlrpc::ros_call(
            &self.inner.opts.master_uri,
            method,
            params,
            self.inner.opts.call_timeout,
        )
        .await
    }

    async fn register_publisher(&self, t: &PubTopic) -> Result<(), RpcError> {
        let me = self.inner.opts.name.as_str();
        self.master_call(
            "registerPublisher",
            &[me.into(), t.topic.as_str().into(), t.msg_type.into(), self.uri().into()],
        )
        .await
        .map(drop)
    }

    async fn register_subscriber(&self, t: &Arc<SubTopic>) -> Result<(), RpcError> {
        let me = self.inner.opts.name.as_str();
        let publishers = self
            .master_call(
                "registerSubscriber",
                &[me.into(), t.topic.as_str().into(), t.msg_type.into(), self.uri().into()],
            )
            .await?;
        self.update_publishers(t, &publishers);
        Ok(())
    }

    async fn register_all(&self) -> Result<(), RpcError> {
        let pubs: Vec<_> = lock(&self.inner.pubs).values().cloned().collect();
        let subs: Vec<_> = lock(&self.inner.subs).values().cloned().collect();
        for t in &pubs {
            self.register_publisher(t).await?;
        }
        for t in &subs {
            self.register_subscriber(t).await?;
        }
        Ok(())
    }

    /// Registers every topic and marks the node registered, again until no topic was
    /// added meanwhile. An advertise or subscribe that finds the node not registered
    /// leaves its topic to this; one that came after the snapshot of the topics but
    /// before the node was marked would otherwise never be registered: its publisher
    /// unknown to every subscriber, or its subscriber never told of a publisher, for as
    /// long as the master lives. Either the advertise sees the mark (and registers its
    /// topic itself) or this sees its count (all `SeqCst`).
    async fn register_settled(&self) -> Result<(), RpcError> {
        loop {
            let before = self.inner.topics_added.load(Ordering::SeqCst);
            self.register_all().await?;
            self.inner.registered.store(true, Ordering::SeqCst);
            if self.inner.topics_added.load(Ordering::SeqCst) == before {
                return Ok(());
            }
        }
    }

    /// Polls the master; registers everything when it (re)appears.
    async fn watch_master(self) {
        let mut shutdown = self.inner.shutdown_tx.subscribe();
        let mut last_pid: Option<i32> = None;
        let mut first = true;
        let mut last_refresh = Instant::now();
        loop {
            let me = self.inner.opts.name.clone();
            match self.master_call("getPid", &[me.into()]).await {
                Ok(pid) => {
                    let pid = pid.as_int();
                    if !first && pid != last_pid && !self.inner.opts.register_again {
                        // As roscpp and rospy: registered once, with the master that was.
                        warn!(master = %self.inner.opts.master_uri, "the master restarted: not registering again");
                        last_pid = pid;
                        self.inner.registered.store(true, Ordering::SeqCst);
                    } else if !self.is_registered() || pid != last_pid {
                        if !first && self.inner.opts.restore_peers {
                            // Before this node's own subscriptions, so that the publishers
                            // they are linked to are listed to them again.
                            self.restore_peers().await;
                        }
                        match self.register_settled().await {
                            Ok(()) => {
                                if !first {
                                    self.inner.reregistrations.fetch_add(1, Ordering::Relaxed);
                                    info!(master = %self.inner.opts.master_uri, "registered again with the master");
                                } else {
                                    info!(master = %self.inner.opts.master_uri, "registered with the master");
                                }
                                first = false;
                                last_pid = pid;
                                last_refresh = Instant::now();
                            }
                            Err(e) => warn!(error = %e, "registering with the master failed"),
                        }
                    } else {
                        // The master tells subscribers about new publishers by calling
                        // publisherUpdate on them; a lost call would leave a subscriber
                        // unconnected for good. Asking again (registerSubscriber is
                        // idempotent) heals that within one refresh interval.
                        let due = last_refresh.elapsed() >= self.inner.opts.refresh_interval;
                        let linked = self.inner.links_changed.swap(false, Ordering::AcqRel);
                        if due && self.inner.opts.register_again {
                            self.refresh_publishers().await;
                        }
                        if (due || linked) && self.inner.opts.restore_peers {
                            self.refresh_peer_book().await;
                        }
                        if due {
                            last_refresh = Instant::now();
                        }
                    }
                }
                Err(e) => {
                    if self.inner.registered.swap(false, Ordering::AcqRel) {
                        warn!(error = %e, "lost the ROS master");
                    } else {
                        debug!(error = %e, "ROS master not reachable");
                    }
                }
            }
            tokio::select! {
                _ = tokio::time::sleep(self.inner.opts.master_check_interval) => {}
                _ = shutdown.changed() => return,
            }
        }
    }

    /// This node's topics, with their types.
    fn topics(&self) -> BTreeSet<String> {
        let mut topics: BTreeSet<String> = lock(&self.inner.pubs).keys().cloned().collect();
        topics.extend(lock(&self.inner.subs).keys().cloned());
        topics
    }

    /// Reads who uses this node's topics from the master, and the URIs of new names.
    async fn refresh_peer_book(&self) {
        let me: Value = self.inner.opts.name.as_str().into();
        let topics = self.topics();
        let state = match self.master_call("getSystemState", std::slice::from_ref(&me)).await {
            Ok(s) => s,
            Err(e) => return debug!(error = %e, "getSystemState failed"),
        };
        let unknown = {
            let mut book = lock(&self.inner.peers);
            book.update_from_system_state(&state, &topics);
            book.unknown()
        };
        for name in unknown {
            match self
                .master_call("lookupNode", &[me.clone(), name.as_str().into()])
                .await
            {
                Ok(uri) => {
                    if let Some(uri) = uri.as_str() {
                        lock(&self.inner.peers).uris.insert(name, uri.to_owned());
                    }
                }
                Err(e) => debug!(node = %name, error = %e, "lookupNode failed"),
            }
        }
    }

    /// Registers again, on their behalf, the peers this node still has a live link with.
    async fn restore_peers(&self) {
        let in_links: Vec<(String, String, String)> = lock(&self.inner.subs)
            .values()
            .flat_map(|t| {
                lock(&t.links)
                    .keys()
                    .map(|uri| (t.topic.clone(), t.msg_type.to_owned(), uri.clone()))
                    .collect::<Vec<_>>()
            })
            .collect();
        let out_links: Vec<(String, String, String)> = lock(&self.inner.pubs)
            .values()
            .flat_map(|t| {
                lock(&t.links)
                    .iter()
                    .map(|l| (t.topic.clone(), t.msg_type.to_owned(), l.info.peer.clone()))
                    .collect::<Vec<_>>()
            })
            .collect();
        let todo = {
            let book = lock(&self.inner.peers);
            super::peers::restorations(&book, &self.inner.opts.name, &in_links, &out_links)
        };
        for r in todo {
            let params = [
                r.caller_id.as_str().into(),
                r.topic.as_str().into(),
                r.msg_type.as_str().into(),
                r.caller_api.as_str().into(),
            ];
            match self.master_call(r.method, &params).await {
                Ok(_) => {
                    self.inner.peers_restored.fetch_add(1, Ordering::Relaxed);
                    info!(peer = %r.caller_id, topic = %r.topic, how = r.method, "registered a peer again with the restarted master");
                }
                Err(e) => warn!(peer = %r.caller_id, topic = %r.topic, error = %e, "could not register a peer again"),
            }
        }
    }

    /// Re-reads the publishers of every subscribed topic from the master.
    async fn refresh_publishers(&self) {
        let subs: Vec<_> = lock(&self.inner.subs).values().cloned().collect();
        for t in &subs {
            if let Err(e) = self.register_subscriber(t).await {
                debug!(topic = %t.topic, error = %e, "refreshing the publishers failed");
            }
        }
    }

    /// Makes the subscriber's connections follow the master's list of publishers.
    fn update_publishers(&self, t: &Arc<SubTopic>, publishers: &Value) {
        let uris: HashSet<String> = publishers
            .as_array()
            .unwrap_or_default()
            .iter()
            .filter_map(|v| v.as_str().map(str::to_owned))
            .collect();
        let previous = std::mem::replace(&mut *lock(&t.wanted), uris.clone());
        if previous != uris {
            debug!(topic = %t.topic, publishers = ?uris, "the master lists these publishers");
        }
        let mut conns = lock(&t.connections);
        // A connection to a publisher the master no longer lists is kept until it closes:
        // after a master restart the UAV's publishers are still there but unlisted.
        conns.retain(|_, task| !task.is_finished());
        for uri in uris {
            if !conns.contains_key(&uri) && !self.shutting_down() {
                let task = tokio::spawn(self.clone().follow_publisher(t.clone(), uri.clone()));
                conns.insert(uri, task);
            }
        }
    }

    /// Keeps a connection to one publisher while the master lists it.
    async fn follow_publisher(self, t: Arc<SubTopic>, uri: String) {
        let mut shutdown = self.inner.shutdown_tx.subscribe();
        loop {
            if self.shutting_down() || !lock(&t.wanted).contains(&uri) {
                lock(&t.connections).remove(&uri);
                return;
            }
            match self.connect_publisher(&t, &uri).await {
                Ok(()) => debug!(topic = %t.topic, publisher = %uri, "publisher closed the connection"),
                Err(e) => debug!(topic = %t.topic, publisher = %uri, error = %e, "connection to publisher failed"),
            }
            lock(&t.links).remove(&uri);
            tokio::select! {
                _ = tokio::time::sleep(Duration::from_millis(250)) => {}
                _ = shutdown.changed() => return,
            }
        }
    }

    async fn connect_publisher(&self, t: &SubTopic, uri: &str) -> anyhow::Result<()> {
        let me = self.inner.opts.name.as_str();
        let protocols = Value::Array(vec![Value::Array(vec!["TCPROS".into()])]);
        let answer = xmlrpc::ros_call(
            uri,
            "requestTopic",
            &[me.into(), t.topic.as_str().into(), protocols],
            self.inner.opts.call_timeout,
        )
        .await?;
        let parts = answer.as_array().unwrap_or_default();
        let (Some("TCPROS"), Some(host), Some(port)) = (
            parts.first().and_then(Value::as_str),
            parts.get(1).and_then(Value::as_str),
            parts.get(2).and_then(Value::as_int),
        ) else {
            anyhow::bail!("publisher offered no TCPROS: {answer:?}");
        };
        let addr = net::resolve(host, u16::try_from(port)?).await?;
        // A connect that never completes (a dropped SYN) would hold this publisher's task
        // forever, and the task is what retries: bound it like every other call.
        let mut stream = tokio::time::timeout(self.inner.opts.call_timeout, TcpStream::connect(addr))
            .await
            .map_err(|_| {
                anyhow::anyhow!(
                    "no TCPROS connection to {addr} within {:?}",
                    self.inner.opts.call_timeout
                )
            })??;
        stream.set_nodelay(true)?;
        let header = tcpros::encode_header(&[
            ("message_definition", t.definition),
            ("callerid", me),
            ("topic", &t.topic),
            ("md5sum", t.md5),
            ("type", t.msg_type),
            ("tcp_nodelay", "1"),
        ]);
        stream.write_all(&header).await?;
        let reply = tokio::time::timeout(self.inner.opts.call_timeout, tcpros::read_header(&mut stream)).await??;
        if let Some(e) = reply.get("error") {
            anyhow::bail!("publisher refused: {e}");
        }
        let info = LinkInfo {
            peer: uri.into(),
            addr,
            nodelay_requested: true,
            nodelay_on_socket: stream.nodelay()?,
        };
        lock(&t.links).insert(uri.into(), info);
        self.inner.links_changed.store(true, Ordering::Release);
        debug!(topic = %t.topic, publisher = %uri, "connected to publisher");
        let mut reader = BufReader::with_capacity(1 << 16, stream);
        let mut buf = Vec::with_capacity(1024);
        let mut shutdown = self.inner.shutdown_tx.subscribe();
        loop {
            tokio::select! {
                r = tcpros::read_frame(&mut reader, &mut buf, tcpros::MAX_MESSAGE) => match r {
                    Ok(()) => (t.handler)(&buf, Time::now()),
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
                    Err(e) => return Err(e.into()),
                },
                _ = shutdown.changed() => return Ok(()),
            }
        }
    }

    async fn serve_tcpros(self, listener: TcpListener) {
        let mut shutdown = self.inner.shutdown_tx.subscribe();
        loop {
            let (stream, addr) = tokio::select! {
                r = listener.accept() => match r {
                    Ok(s) => s,
                    Err(e) => { warn!(error = %e, "TCPROS accept failed"); continue; }
                },
                _ = shutdown.changed() => return,
            };
            let node = self.clone();
            tokio::spawn(async move {
                if let Err(e) = node.serve_subscriber(stream, addr).await {
                    debug!(peer = %addr, error = %e, "subscriber connection ended");
                }
            });
        }
    }

    async fn serve_subscriber(self, mut stream: TcpStream, addr: SocketAddr) -> anyhow::Result<()> {
        let header = tokio::time::timeout(self.inner.opts.call_timeout, tcpros::read_header(&mut stream)).await??;
        let get = |k: &str| header.get(k).map(String::as_str).unwrap_or("");
        let topic = lock(&self.inner.pubs).get(get("topic")).cloned();
        let refuse = |msg: String| tcpros::encode_header(&[("error", &msg)]);
        let Some(t) = topic else {
            stream
                .write_all(&refuse(format!(
                    "{} does not publish {}",
                    self.inner.opts.name,
                    get("topic")
                )))
                .await?;
            anyhow::bail!("subscriber asked for unknown topic {}", get("topic"));
        };
        let md5 = get("md5sum");
        if md5 != "*" && md5 != t.md5 {
            let msg = format!(
                "md5sum mismatch on {}: {} is {}, subscriber wants {md5} ({})",
                t.topic,
                t.msg_type,
                t.md5,
                get("type")
            );
            stream.write_all(&refuse(msg.clone())).await?;
            anyhow::bail!(msg);
        }
        let requested = get("tcp_nodelay") == "1";
        if requested || t.force_nodelay {
            stream.set_nodelay(true)?;
        }
        let me = self.inner.opts.name.as_str();
        let reply = tcpros::encode_header(&[
            ("callerid", me),
            ("topic", &t.topic),
            ("type", t.msg_type),
            ("md5sum", t.md5),
            ("message_definition", t.definition),
            ("latching", "0"),
        ]);
        stream.write_all(&reply).await?;
        let info = LinkInfo {
            peer: get("callerid").into(),
            addr,
            nodelay_requested: requested,
            nodelay_on_socket: stream.nodelay()?,
        };
        let id = self.inner.next_link.fetch_add(1, Ordering::Relaxed);
        let (mut rd, wr) = stream.into_split();
        let out = Arc::new(LinkOut {
            wr,
            pending: Mutex::new((VecDeque::new(), 0)),
            wake: Notify::new(),
            closed: AtomicBool::new(false),
        });
        lock(&t.links).push(PubLink {
            id,
            info,
            out: out.clone(),
        });
        self.inner.links_changed.store(true, Ordering::Release);
        let mut shutdown = self.inner.shutdown_tx.subscribe();
        let mut scratch = [0u8; 256];
        let result = loop {
            tokio::select! {
                _ = out.wake.notified() => {
                    if out.closed.load(Ordering::Acquire) {
                        break Ok(());
                    }
                    if let Err(e) = out.flush().await {
                        break Err(e.into());
                    }
                }
                // A subscriber sends nothing after its header: a read returns only at close.
                r = rd.read(&mut scratch) => match r {
                    Ok(0) | Err(_) => break Ok(()),
                    Ok(_) => {}
                },
                _ = shutdown.changed() => {
                    // Messages published before the shutdown still go out.
                    let _ = tokio::time::timeout(Duration::from_millis(200), out.flush()).await;
                    break Ok(());
                }
            }
        };
        out.closed.store(true, Ordering::Release);
        lock(&t.links).retain(|l| l.id != id);
        result
    }

    /// The slave API: XML-RPC over HTTP on any path (roscpp's and rospy's clients post
    /// to `/` or `/RPC2`), requests up to [`http::MAX_REQUEST`] bytes.
    async fn serve_slave_api(self, listener: TcpListener) {
        use axum::extract::{DefaultBodyLimit, State};
        use axum::http::{Method, StatusCode, header};
        use axum::response::IntoResponse;

        async fn handle(
            State(node): State<RosNode>,
            method: Method,
            body: axum::body::Bytes,
        ) -> axum::response::Response {
            if method != Method::POST {
                return (StatusCode::METHOD_NOT_ALLOWED, "XML-RPC takes POST\n").into_response();
            }
            let response = match xmlrpc::parse_call(&String::from_utf8_lossy(&body)) {
                Ok((name, params)) => xmlrpc::method_response(&node.slave_method(&name, &params)),
                Err(e) => xmlrpc::fault_response(&e.to_string()),
            };
            ([(header::CONTENT_TYPE, "text/xml")], response).into_response()
        }

        let mut shutdown = self.inner.shutdown_tx.subscribe();
        let router = axum::Router::new()
            .fallback(handle)
            .layer(DefaultBodyLimit::max(http::MAX_REQUEST))
            .with_state(self.clone());
        http::serve(listener, router, async move {
            let _ = shutdown.changed().await;
        })
        .await;
    }

    fn topic_list<T>(map: &Mutex<HashMap<String, Arc<T>>>, ty: impl Fn(&T) -> &'static str) -> Value {
        Value::Array(
            lock(map)
                .iter()
                .map(|(k, t)| Value::Array(vec![k.as_str().into(), ty(t).into()]))
                .collect(),
        )
    }

    fn slave_method(&self, method: &str, params: &[Value]) -> Value {
        let ok = |v: Value| Value::Array(vec![Value::Int(1), "".into(), v]);
        let fail = |m: String| Value::Array(vec![Value::Int(-1), m.into(), Value::Int(0)]);
        let str_param = |i: usize| params.get(i).and_then(Value::as_str).unwrap_or("");
        match method {
            "getPid" => ok(Value::Int(std::process::id() as i32)),
            "getMasterUri" => ok(self.inner.opts.master_uri.as_str().into()),
            "getPublications" => ok(Self::topic_list(&self.inner.pubs, |t| t.msg_type)),
            "getSubscriptions" => ok(Self::topic_list(&self.inner.subs, |t| t.msg_type)),
            "getBusStats" => ok(Value::Array(vec![
                Value::Array(vec![]),
                Value::Array(vec![]),
                Value::Array(vec![]),
            ])),
            "getBusInfo" => ok(self.bus_info()),
            "paramUpdate" => ok(Value::Int(0)),
            "shutdown" => {
                info!(
                    by = str_param(0),
                    reason = str_param(1),
                    "shutdown requested over the slave API"
                );
                self.inner.kill_requested.send_replace(true);
                ok(Value::Int(0))
            }
            "publisherUpdate" => {
                let topic = str_param(1);
                let sub = lock(&self.inner.subs).get(topic).cloned();
                match (sub, params.get(2)) {
                    (Some(t), Some(list)) => {
                        self.update_publishers(&t, list);
                        ok(Value::Int(0))
                    }
                    _ => fail(format!("not subscribed to {topic}")),
                }
            }
            "requestTopic" => {
                let topic = str_param(1);
                let tcpros = params
                    .get(2)
                    .and_then(Value::as_array)
                    .unwrap_or_default()
                    .iter()
                    .any(|p| p.as_array().and_then(|a| a.first()).and_then(Value::as_str) == Some("TCPROS"));
                if !lock(&self.inner.pubs).contains_key(topic) {
                    fail(format!("not a publisher of {topic}"))
                } else if !tcpros {
                    fail("only TCPROS is supported".into())
                } else {
                    ok(Value::Array(vec![
                        "TCPROS".into(),
                        self.inner.opts.advertise_host.as_str().into(),
                        Value::Int(i32::from(self.inner.tcpros_port)),
                    ]))
                }
            }
            other => fail(format!("method {other} is not supported")),
        }
    }

    fn bus_info(&self) -> Value {
        let mut rows = vec![];
        for t in lock(&self.inner.pubs).values() {
            for l in lock(&t.links).iter() {
                rows.push(Value::Array(vec![
                    Value::Int(l.id as i32),
                    l.info.peer.as_str().into(),
                    "o".into(),
                    "TCPROS".into(),
                    t.topic.as_str().into(),
                    Value::Bool(true),
                ]));
            }
        }
        for t in lock(&self.inner.subs).values() {
            for (i, l) in lock(&t.links).values().enumerate() {
                rows.push(Value::Array(vec![
                    Value::Int(i as i32),
                    l.peer.as_str().into(),
                    "i".into(),
                    "TCPROS".into(),
                    t.topic.as_str().into(),
                    Value::Bool(true),
                ]));
            }
        }
        Value::Array(rows)
    }

    /// Stops every connection and unregisters every topic from the master.
    pub async fn shutdown(&self) {
        self.inner.shutdown_tx.send_replace(true);
        let me = self.inner.opts.name.clone();
        let uri = self.uri().to_owned();
        let pubs: Vec<String> = lock(&self.inner.pubs).keys().cloned().collect();
        let subs: Vec<String> = lock(&self.inner.subs).keys().cloned().collect();
        let mut calls = vec![];
        for (method, topics) in [("unregisterPublisher", pubs), ("unregisterSubscriber", subs)] {
            for topic in topics {
                let (me, uri, master, timeout) = (
                    me.clone(),
                    uri.clone(),
                    self.inner.opts.master_uri.clone(),
                    self.inner.opts.call_timeout.min(Duration::from_millis(1500)),
                );
                calls.push(tokio::spawn(async move {
                    if let Err(e) = xmlrpc::ros_call(
                        &master,
                        method,
                        &[me.into(), topic.as_str().into(), uri.into()],
                        timeout,
                    )
                    .await
                    {
                        warn!(topic, error = %e, "{method} failed");
                    }
                }));
            }
        }
        for c in calls {
            let _ = c.await;
        }
        for t in lock(&self.inner.tasks).drain(..) {
            t.abort();
        }
        for t in lock(&self.inner.subs).values() {
            lock(&t.connections).drain().for_each(|(_, task)| task.abort());
        }
        for t in lock(&self.inner.pubs).values() {
            lock(&t.links).clear();
        }
        self.inner.registered.store(false, Ordering::Release);
        info!(node = %self.inner.opts.name, "ROS node shut down and unregistered");
    }
}

impl<M: RosMessage> Publisher<M> {
    /// Sends a message to every connected subscriber; returns how many took it.
    /// A subscriber whose queue is full misses this message (the control loop never waits).
    pub fn publish(&self, msg: &M) -> usize {
        self.publish_bytes(&msg.to_bytes())
    }

    /// Sends an already serialised message (tests use it to send malformed bytes).
    pub fn publish_bytes(&self, body: &[u8]) -> usize {
        if self.node.shutting_down() {
            return 0;
        }
        let frame = Arc::new(tcpros::frame(body));
        let links: Vec<Arc<LinkOut>> = lock(&self.topic.links).iter().map(|l| l.out.clone()).collect();
        links.iter().filter(|l| l.send(&frame)).count()
    }

    /// The next `header.seq` of this topic (counting from 0).
    pub fn next_seq(&self) -> u32 {
        self.topic.next_seq.fetch_add(1, Ordering::Relaxed) as u32
    }

    /// Makes `seq` the next `header.seq` (a controller taking command continues the
    /// sequence of the one before it).
    pub fn set_next_seq(&self, seq: u32) {
        self.topic.next_seq.store(u64::from(seq), Ordering::Relaxed);
    }

    /// The subscribers connected now.
    pub fn links(&self) -> Vec<LinkInfo> {
        lock(&self.topic.links).iter().map(|l| l.info.clone()).collect()
    }

    /// The topic's name.
    pub fn topic(&self) -> &str {
        &self.topic.topic
    }
}
