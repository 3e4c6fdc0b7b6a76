//! An [`Observer`]: a session for tools that watch a process group without being one of its
//! services — the launcher (`dropj up` listens on the group endpoint and waits for liveliness)
//! and the inspectors (`dropj ps`, `dropj topics`, `dropj echo`). It declares no presence and
//! serves no status, so it never shows up in `dropj ps`; it can list who is alive, ask every
//! process for its [`ServiceStatus`], and subscribe to raw samples of any key expression
//! (payload and envelope as they travel, for tools that decode by type name).
//!
//! Like [`crate::Bus`], it is opened with the transport defaults of [`crate::config`] (peer mode,
//! multicast scouting off, explicit endpoints): with this module the launcher needs no Zenoh
//! dependency of its own.

use crate::{BusError, zerr};
use dropj_protocol::keys::ServiceAddr;
use dropj_protocol::msg::ServiceStatus;
use dropj_protocol::{Envelope, EnvelopeError};
use std::time::{Duration, Instant};

/// A session that watches a group without joining it as a service.
pub struct Observer {
    session: zenoh::Session,
}

impl Observer {
    /// Listens on `endpoint` (the group endpoint every process of a group connects to) and
    /// connects nowhere: the session `dropj up` holds while its group runs.
    pub async fn listen(endpoint: &str) -> Result<Observer, BusError> {
        let config = crate::config::peer_config(&[endpoint.to_string()], &[])?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| BusError::Zenoh(format!("cannot listen on {endpoint}: {e}")))?;
        Ok(Observer { session })
    }

    /// Connects to `connect` (a group endpoint) from an ephemeral loopback port and waits until
    /// gossip has connected it to the group's peers (see [`Observer::settle`]).
    pub async fn connect(connect: &[String]) -> Result<Observer, BusError> {
        let config =
            crate::config::peer_config(&[crate::config::EPHEMERAL_LISTEN.to_string()], connect)?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| BusError::Zenoh(format!("cannot open the bus: {e}")))?;
        let observer = Observer { session };
        observer.settle().await;
        Ok(observer)
    }

    /// Waits until gossip has connected this session to the group's peers: peers do not answer
    /// queries for each other, so a query right after opening would reach only the endpoint's
    /// owner. Returns once the peer count has been non-zero and unchanged for 300 ms, or after
    /// 2 s.
    pub async fn settle(&self) {
        let start = Instant::now();
        let (mut last, mut stable_since) = (0usize, Instant::now());
        while start.elapsed() < Duration::from_secs(2) {
            let n = self.session.info().peers_zid().await.count();
            if n != last {
                (last, stable_since) = (n, Instant::now());
            } else if n > 0 && stable_since.elapsed() >= Duration::from_millis(300) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The live processes (liveliness tokens) of `group`, or of every group with `None`.
    pub async fn alive(
        &self,
        group: Option<&str>,
        timeout: Duration,
    ) -> Result<Vec<ServiceAddr>, BusError> {
        crate::alive(&self.session, group, timeout).await
    }

    /// The status of every live process of `group` (or of all groups), sorted by service and
    /// instance.
    pub async fn status_of_all(
        &self,
        group: Option<&str>,
        timeout: Duration,
    ) -> Result<Vec<ServiceStatus>, BusError> {
        crate::status_of_all(&self.session, group, timeout).await
    }

    /// Every sample published on `key` (wildcards allowed), undecoded.
    pub async fn subscribe_raw(&self, key: &str) -> Result<RawSubscriber, BusError> {
        let inner = self
            .session
            .declare_subscriber(key.to_string())
            .await
            .map_err(|e| BusError::Zenoh(format!("subscribing to {key}: {e}")))?;
        Ok(RawSubscriber { inner })
    }

    /// Closes the session.
    pub async fn close(self) -> Result<(), BusError> {
        self.session.close().await.map_err(zerr)
    }
}

/// One sample as it travelled: key, CDR payload and attachment (the dropj envelope, if any).
#[derive(Debug, Clone)]
pub struct RawSample {
    /// The key it was published on.
    pub key: String,
    /// The payload bytes (CDR for dropj messages).
    pub payload: Vec<u8>,
    /// The attachment bytes, if the sample had one.
    pub attachment: Option<Vec<u8>>,
}

impl RawSample {
    /// The dropj envelope (version and sequence number), without checking the version.
    pub fn envelope(&self) -> Result<Envelope, EnvelopeError> {
        Envelope::parse(self.attachment.as_deref().unwrap_or(&[]))
    }
}

/// A subscriber that hands out samples undecoded (see [`Observer::subscribe_raw`]).
pub struct RawSubscriber {
    inner: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl RawSubscriber {
    /// The next sample, or `None` once the session closed.
    pub async fn recv(&self) -> Option<RawSample> {
        let sample = self.inner.recv_async().await.ok()?;
        Some(RawSample {
            key: sample.key_expr().as_str().to_string(),
            payload: sample.payload().to_bytes().into_owned(),
            attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
        })
    }
}
