//! `dropj-bus`: the only code in dropj that opens a Zenoh session.
//!
//! A service's `main` flattens [`BusArgs`] into its clap arguments, calls [`Bus::open`], and gets
//! typed publishers ([`Publisher`]), subscribers ([`Subscriber`]), request servers ([`Server`]) and
//! queries ([`Bus::query`]) for the message types of `dropj-protocol`. Opening the bus also
//! declares the process's presence (a Zenoh liveliness token at `dropj/<group>/<service>/<instance>`)
//! and serves its health ([`dropj_protocol::msg::ServiceStatus`]) at `<base>/status`.
//!
//! Transport defaults (see [`config`]): peer mode, **multicast scouting off**, explicit loopback
//! endpoints — a process group runs on one machine with no router; the launcher listens on the
//! group endpoint and every process connects to it and learns its peers by gossip.
//!
//! **Invariant:** a bad sample never ends a service. Samples that do not decode, have no dropj
//! envelope or speak another protocol version are logged (rate-limited), counted in [`Stats`] and
//! skipped; the subscriber keeps delivering the next valid message.
//!
//! This crate knows no service's domain logic.

pub use dropj_app as app;
pub mod config;
pub mod observer;
mod stats;

pub use config::{BusArgs, DEFAULT_GROUP_ENDPOINT};
pub use dropj_app::init_tracing;
pub use stats::Stats;

use dropj_protocol::keys::{NameError, ServiceAddr};
use dropj_protocol::msg::{Header, ServiceStatus, Time};
use dropj_protocol::topics::{Reliability, Topic};
use dropj_protocol::{
    DecodeError, EncodeError, Envelope, EnvelopeError, Message, PROTOCOL_VERSION,
};
use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;

/// What can go wrong on the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A group, service or instance name is not usable in a key expression.
    #[error(transparent)]
    Name(#[from] NameError),
    /// The Zenoh configuration is invalid (bad endpoint, unreadable file).
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// Zenoh refused an operation (e.g. a listen endpoint is taken).
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// A reply could not be decoded.
    #[error("reply from {key}: {source}")]
    Decode {
        /// Key of the reply.
        key: String,
        /// Why.
        source: DecodeError,
    },
    /// A reply's envelope is missing or of another version.
    #[error("reply from {key}: {source}")]
    Envelope {
        /// Key of the reply.
        key: String,
        /// Why.
        source: EnvelopeError,
    },
    /// The remote side answered with an error.
    #[error("{key} answered with an error: {message}")]
    Remote {
        /// Key of the queryable.
        key: String,
        /// Its error text.
        message: String,
    },
    /// No queryable answered in time.
    #[error("no reply from {key} within {timeout:?}: is the service running? (`dropj ps`)")]
    NoReply {
        /// Key queried.
        key: String,
        /// Timeout used.
        timeout: Duration,
    },
}

fn zerr(e: impl std::fmt::Display) -> BusError {
    BusError::Zenoh(e.to_string())
}

/// An open bus of one process.
pub struct Bus {
    session: zenoh::Session,
    addr: ServiceAddr,
    stats: Arc<Stats>,
    _token: zenoh::liveliness::LivelinessToken,
    _status: tokio::task::JoinHandle<()>,
}

impl Bus {
    /// Opens the session of service kind `service` with the endpoints and names in `args`,
    /// declares presence and serves status.
    pub async fn open(service: &str, args: &BusArgs) -> Result<Bus, BusError> {
        let instance = args.instance.clone().unwrap_or_else(|| service.to_string());
        let addr = ServiceAddr::new(&args.group, service, &instance)?;
        let config = args.zenoh_config()?;
        let session = zenoh::open(config).await.map_err(|e| {
            BusError::Zenoh(format!(
                "{e} (is a listen endpoint already taken? listen = {:?}; pick another with --listen)",
                args.listen
            ))
        })?;
        let token = session
            .liveliness()
            .declare_token(addr.liveliness())
            .await
            .map_err(zerr)?;
        let stats = Arc::new(Stats::new());
        let status = spawn_status(&session, &addr, stats.clone()).await?;
        spawn_lonely_warning(&session, args);
        tracing::debug!(key = %addr.base(), "bus open");
        Ok(Bus {
            session,
            addr,
            stats,
            _token: token,
            _status: status,
        })
    }

    /// This process's address.
    pub fn addr(&self) -> &ServiceAddr {
        &self.addr
    }

    /// Counters of received, malformed and other-version messages.
    pub fn stats(&self) -> &Arc<Stats> {
        &self.stats
    }

    /// The raw Zenoh session, for tools that handle untyped samples (recorder, `dropj echo`).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// A publisher of `topic` under this process's own key.
    pub async fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<Publisher<M>, BusError> {
        self.publisher_at(&self.addr.topic(topic.name), topic.reliability)
            .await
    }

    /// A publisher at any key, with an explicit delivery rule.
    pub async fn publisher_at<M: Message>(
        &self,
        key: &str,
        reliability: Reliability,
    ) -> Result<Publisher<M>, BusError> {
        let cc = match reliability {
            Reliability::MustNotLose => CongestionControl::Block,
            Reliability::MayDrop => CongestionControl::Drop,
        };
        let inner = self
            .session
            .declare_publisher(key.to_string())
            .congestion_control(cc)
            .await
            .map_err(zerr)?;
        Ok(Publisher {
            inner,
            seq: AtomicU64::new(0),
            _msg: PhantomData,
        })
    }

    /// A typed subscriber on `key` (may contain wildcards).
    pub async fn subscribe<M: Message>(&self, key: &str) -> Result<Subscriber<M>, BusError> {
        let inner = self
            .session
            .declare_subscriber(key.to_string())
            .await
            .map_err(zerr)?;
        Ok(Subscriber {
            inner,
            stats: self.stats.clone(),
            _msg: PhantomData,
        })
    }

    /// Serves requests of type `Req` at `key`, answered with `Rep`.
    pub async fn serve<Req: Message, Rep: Message>(
        &self,
        key: &str,
    ) -> Result<Server<Req, Rep>, BusError> {
        let inner = self
            .session
            .declare_queryable(key.to_string())
            .await
            .map_err(zerr)?;
        Ok(Server {
            inner,
            stats: self.stats.clone(),
            seq: Arc::new(AtomicU64::new(0)),
            _msg: PhantomData,
        })
    }

    /// Sends `req` to the queryable at `key` and waits for its first reply.
    pub async fn query<Req: Message, Rep: Message>(
        &self,
        key: &str,
        req: &Req,
        timeout: Duration,
    ) -> Result<Rep, BusError> {
        query(&self.session, key, req, timeout).await
    }

    /// Closes the session (presence disappears at once for the others).
    pub async fn close(self) -> Result<(), BusError> {
        self._status.abort();
        drop(self._token);
        self.session.close().await.map_err(zerr)
    }
}

/// Sends `req` to the queryable at `key` on any session (for tools without a [`Bus`]).
pub async fn query<Req: Message, Rep: Message>(
    session: &zenoh::Session,
    key: &str,
    req: &Req,
    timeout: Duration,
) -> Result<Rep, BusError> {
    let payload = dropj_protocol::encode(req)?;
    let replies = session
        .get(key.to_string())
        .payload(payload)
        .attachment(Envelope::new(0).to_bytes().to_vec())
        .timeout(timeout)
        .await
        .map_err(zerr)?;
    let Ok(reply) = replies.recv_async().await else {
        return Err(BusError::NoReply {
            key: key.to_string(),
            timeout,
        });
    };
    match reply.into_result() {
        Ok(sample) => {
            let rkey = sample.key_expr().as_str().to_string();
            let att = sample
                .attachment()
                .map(|a| a.to_bytes().into_owned())
                .unwrap_or_default();
            Envelope::parse_checked(&att).map_err(|source| BusError::Envelope {
                key: rkey.clone(),
                source,
            })?;
            dropj_protocol::decode(&sample.payload().to_bytes())
                .map_err(|source| BusError::Decode { key: rkey, source })
        }
        Err(err) => Err(BusError::Remote {
            key: key.to_string(),
            message: String::from_utf8_lossy(&err.payload().to_bytes()).into_owned(),
        }),
    }
}

/// How long a process may run without a single peer before it says so.
pub const NO_PEER_WARNING_AFTER: Duration = Duration::from_secs(5);

/// The warning a process alone on the bus prints, naming where it tried to connect.
fn no_peer_warning(args: &BusArgs) -> String {
    format!(
        "no peer after {} s: nothing answered at {} (connect endpoints). Start the group with \
         `dropj up <group.toml>`, or pass --listen <endpoint> so that clients can connect here",
        NO_PEER_WARNING_AFTER.as_secs(),
        args.connect.join(", ")
    )
}

/// Warns loudly once when no peer or router is connected [`NO_PEER_WARNING_AFTER`] after opening:
/// a service started on its own must not look like it is serving anyone.
fn spawn_lonely_warning(session: &zenoh::Session, args: &BusArgs) {
    let session = session.clone();
    let warning = no_peer_warning(args);
    tokio::spawn(async move {
        tokio::time::sleep(NO_PEER_WARNING_AFTER).await;
        let peers = session.info().peers_zid().await.count();
        let routers = session.info().routers_zid().await.count();
        if peers + routers == 0 && !session.is_closed() {
            tracing::warn!("{warning}");
        }
    });
}

async fn spawn_status(
    session: &zenoh::Session,
    addr: &ServiceAddr,
    stats: Arc<Stats>,
) -> Result<tokio::task::JoinHandle<()>, BusError> {
    let queryable = session
        .declare_queryable(addr.status())
        .await
        .map_err(zerr)?;
    let addr = addr.clone();
    let started = Instant::now();
    Ok(tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let status = ServiceStatus {
                header: Header {
                    stamp: Time::now(),
                    frame_id: String::new(),
                },
                service: addr.service.clone(),
                instance: addr.instance.clone(),
                pid: std::process::id(),
                protocol_version: PROTOCOL_VERSION,
                uptime_secs: started.elapsed().as_secs_f64(),
                received: stats.received(),
                malformed: stats.malformed(),
                version_mismatch: stats.version_mismatch(),
            };
            match dropj_protocol::encode(&status) {
                Ok(bytes) => {
                    // Reply on our own concrete key: replies to a wildcard query on the query's
                    // key would be consolidated into one.
                    let res = query
                        .reply(addr.status(), bytes)
                        .attachment(Envelope::new(0).to_bytes().to_vec())
                        .await;
                    if let Err(e) = res {
                        tracing::debug!("status reply failed: {e}");
                    }
                }
                Err(e) => tracing::error!("cannot encode status: {e}"),
            }
        }
    }))
}

/// A typed publisher; numbers its samples (the envelope's sequence number).
pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    seq: AtomicU64,
    _msg: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    /// Encodes and publishes `msg`.
    pub async fn put(&self, msg: &M) -> Result<(), BusError> {
        let bytes = dropj_protocol::encode(msg)?;
        self.put_encoded(bytes).await
    }

    /// Publishes bytes that are already a CDR-encoded `M` (e.g. replayed from a bag).
    pub async fn put_encoded(&self, bytes: Vec<u8>) -> Result<(), BusError> {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        self.inner
            .put(bytes)
            .attachment(Envelope::new(seq).to_bytes().to_vec())
            .await
            .map_err(zerr)
    }

    /// The key this publisher writes to.
    pub fn key(&self) -> &str {
        self.inner.key_expr().as_str()
    }
}

/// A message received by a [`Subscriber`].
#[derive(Debug, Clone)]
pub struct Received<M> {
    /// The decoded message.
    pub msg: M,
    /// The key it was published on.
    pub key: String,
    /// The publisher's sequence number.
    pub seq: u64,
}

/// A typed subscriber; skips (and counts) samples that are not valid `M`.
pub struct Subscriber<M> {
    inner: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    stats: Arc<Stats>,
    _msg: PhantomData<fn() -> M>,
}

impl<M: Message> Subscriber<M> {
    /// The next valid message, or `None` when the session closed.
    pub async fn recv(&self) -> Option<Received<M>> {
        loop {
            let sample = self.inner.recv_async().await.ok()?;
            let key = sample.key_expr().as_str();
            let att = sample.attachment().map(|a| a.to_bytes());
            match check_sample::<M>(
                &self.stats,
                key,
                att.as_deref(),
                &sample.payload().to_bytes(),
            ) {
                Ok((msg, seq)) => {
                    return Some(Received {
                        msg,
                        key: key.to_string(),
                        seq,
                    });
                }
                Err(_) => continue,
            }
        }
    }
}

/// Why a sample was dropped, in words for the side that sent it.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Rejection {
    /// The sender speaks another protocol version.
    Version { ours: u16, theirs: u16 },
    /// No envelope, or a body that does not decode.
    Malformed(String),
}

impl Rejection {
    /// The text for a requester whose query was refused: which side must upgrade.
    fn for_requester(&self, type_name: &str, key: &str) -> String {
        match self {
            Rejection::Version { ours, theirs } => {
                let upgrade = if theirs > ours {
                    "upgrade the server"
                } else {
                    "upgrade the requester"
                };
                format!(
                    "{key} refused the request: the requester speaks dropj protocol v{theirs}, \
                     the server v{ours}: {upgrade}"
                )
            }
            Rejection::Malformed(why) => {
                format!("{key} refused the request: it is not a valid {type_name}: {why}")
            }
        }
    }
}

/// Validates the envelope and decodes a payload, counting and logging failures.
fn check_sample<M: Message>(
    stats: &Stats,
    key: &str,
    attachment: Option<&[u8]>,
    payload: &[u8],
) -> Result<(M, u64), Rejection> {
    let env = match Envelope::parse_checked(attachment.unwrap_or(&[])) {
        Ok(env) => env,
        Err(e @ EnvelopeError::VersionMismatch { ours, theirs }) => {
            stats.count_version_mismatch(|n| tracing::warn!(%key, dropped = n, "{e}"));
            return Err(Rejection::Version { ours, theirs });
        }
        Err(e) => {
            stats.count_malformed(|n| tracing::warn!(%key, dropped = n, "dropped sample: {e}"));
            return Err(Rejection::Malformed(e.to_string()));
        }
    };
    match dropj_protocol::decode::<M>(payload) {
        Ok(msg) => {
            stats.count_received();
            Ok((msg, env.seq))
        }
        Err(e) => {
            stats.count_malformed(|n| tracing::warn!(%key, dropped = n, "dropped sample: {e}"));
            Err(Rejection::Malformed(e.to_string()))
        }
    }
}

/// A typed request server (Zenoh queryable).
pub struct Server<Req, Rep> {
    inner: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    stats: Arc<Stats>,
    seq: Arc<AtomicU64>,
    _msg: PhantomData<fn(Req) -> Rep>,
}

/// One request taken from a [`Server`]; answer it with [`Incoming::reply`] or
/// [`Incoming::reply_err`].
pub struct Incoming<Req, Rep> {
    /// The decoded request.
    pub req: Req,
    query: zenoh::query::Query,
    seq: Arc<AtomicU64>,
    _rep: PhantomData<fn(Rep)>,
}

impl<Req: Message, Rep: Message> Server<Req, Rep> {
    /// The next valid request. Malformed requests are counted and answered with an error.
    pub async fn next(&self) -> Option<Incoming<Req, Rep>> {
        loop {
            let query = self.inner.recv_async().await.ok()?;
            let key = query.key_expr().as_str().to_string();
            let att = query.attachment().map(|a| a.to_bytes().into_owned());
            let payload = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            match check_sample::<Req>(&self.stats, &key, att.as_deref(), &payload) {
                Ok((req, _)) => {
                    return Some(Incoming {
                        req,
                        query,
                        seq: self.seq.clone(),
                        _rep: PhantomData,
                    });
                }
                Err(rejection) => {
                    let why = rejection.for_requester(Req::TYPE_NAME, &key);
                    if let Err(e) = query.reply_err(why).await {
                        tracing::debug!("error reply failed: {e}");
                    }
                }
            }
        }
    }
}

impl<Req: Message, Rep: Message> Incoming<Req, Rep> {
    /// Answers with `rep`.
    pub async fn reply(self, rep: &Rep) -> Result<(), BusError> {
        let bytes = dropj_protocol::encode(rep)?;
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        self.query
            .reply(self.query.key_expr().clone(), bytes)
            .attachment(Envelope::new(seq).to_bytes().to_vec())
            .await
            .map_err(zerr)
    }

    /// Answers with an error text (the requester gets [`BusError::Remote`]).
    pub async fn reply_err(self, message: &str) -> Result<(), BusError> {
        self.query
            .reply_err(message.to_string())
            .await
            .map_err(zerr)
    }
}

/// Asks the status queryable of every live process of `group` (or of all groups with `None`).
pub async fn status_of_all(
    session: &zenoh::Session,
    group: Option<&str>,
    timeout: Duration,
) -> Result<Vec<ServiceStatus>, BusError> {
    let key = match group {
        Some(g) => format!("dropj/{g}/*/*/status"),
        None => "dropj/*/*/*/status".to_string(),
    };
    let replies = session
        .get(key)
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .attachment(Envelope::new(0).to_bytes().to_vec())
        .timeout(timeout)
        .await
        .map_err(zerr)?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Ok(st) = dropj_protocol::decode::<ServiceStatus>(&sample.payload().to_bytes())
        {
            out.push(st);
        }
    }
    out.sort_by(|a, b| (&a.service, &a.instance).cmp(&(&b.service, &b.instance)));
    Ok(out)
}

/// Lists the live processes (liveliness tokens) of `group`, or of every group with `None`.
pub async fn alive(
    session: &zenoh::Session,
    group: Option<&str>,
    timeout: Duration,
) -> Result<Vec<ServiceAddr>, BusError> {
    let key = match group {
        Some(g) => dropj_protocol::keys::group_liveliness(g),
        None => dropj_protocol::keys::all_liveliness(),
    };
    let replies = session
        .liveliness()
        .get(key)
        .timeout(timeout)
        .await
        .map_err(zerr)?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Some(addr) = ServiceAddr::parse(sample.key_expr().as_str())
        {
            out.push(addr);
        }
    }
    out.sort_by(|a, b| {
        (&a.group, &a.service, &a.instance).cmp(&(&b.group, &b.service, &b.instance))
    });
    out.dedup();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_protocol::msg::CarAction;

    #[test]
    fn no_peer_warning_names_the_endpoints_and_the_fix() {
        let args = BusArgs::loopback("g", "i", "tcp/127.0.0.1:7447");
        let text = no_peer_warning(&args);
        assert!(text.contains("tcp/127.0.0.1:7447"), "{text}");
        assert!(
            text.contains("dropj up") && text.contains("--listen"),
            "{text}"
        );
    }

    #[test]
    fn bad_samples_are_counted_not_fatal() {
        let stats = Stats::new();
        let good = dropj_protocol::encode(&CarAction {
            steer: 0.5,
            gas: 1.0,
            brake: 0.0,
        })
        .expect("encode");
        let env = Envelope::new(3).to_bytes();
        assert!(check_sample::<CarAction>(&stats, "k", Some(&env), &good).is_ok());
        assert!(check_sample::<CarAction>(&stats, "k", Some(&env), &[1, 2, 3]).is_err());
        let missing = check_sample::<CarAction>(&stats, "k", None, &good).expect_err("no envelope");
        let text = missing.for_requester(CarAction::TYPE_NAME, "dropj/g/sim/0/step");
        assert!(text.contains("no dropj envelope"), "{text}");
        let other = Envelope {
            version: PROTOCOL_VERSION + 1,
            seq: 0,
        }
        .to_bytes();
        let newer = check_sample::<CarAction>(&stats, "k", Some(&other), &good).expect_err("newer");
        let text = newer.for_requester(CarAction::TYPE_NAME, "dropj/g/sim/0/step");
        assert!(text.ends_with("upgrade the server"), "{text}");
        let older = Rejection::Version { ours: 3, theirs: 2 };
        assert!(
            older
                .for_requester("T", "k")
                .ends_with("upgrade the requester")
        );
        assert_eq!(
            (
                stats.received(),
                stats.malformed(),
                stats.version_mismatch()
            ),
            (1, 2, 1)
        );
    }
}
