//! Transport configuration: the flags every dropj process shares ([`BusArgs`]) and the Zenoh
//! configuration they produce.
//!
//! Why these defaults:
//! - **Peer mode, no router**: a process group on one machine needs nothing installed by hand.
//! - **Multicast scouting off**: many hosts (containers, VMs, this CI machine with its second
//!   interface) have no usable multicast, and scouting would join unrelated groups on a LAN.
//!   Processes find each other through explicit endpoints instead.
//! - **Explicit endpoints**: the launcher listens on the group endpoint
//!   ([`DEFAULT_GROUP_ENDPOINT`] unless the group file says otherwise); every process connects to
//!   it and listens on an ephemeral loopback port, and gossip tells peers about each other so they
//!   connect directly (in Zenoh 1.x peers do not relay for each other).
//! - For several hosts, pass `--zenoh-config deploy/zenoh-multihost.json5`, which makes every
//!   process a client of a `zenohd` router.

use crate::BusError;

/// The group endpoint that the launcher listens on and processes connect to by default.
pub const DEFAULT_GROUP_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// An ephemeral loopback listen endpoint (the OS picks the port).
pub const EPHEMERAL_LISTEN: &str = "tcp/127.0.0.1:0";

/// Bus flags shared by every dropj process. The launcher sets them through the environment.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Process group name (the second chunk of every key: dropj/<group>/...).
    #[arg(long, env = "DROPJ_GROUP", default_value = "default")]
    pub group: String,
    /// Instance name of this process, unique in its group (defaults to the service name).
    #[arg(long, env = "DROPJ_INSTANCE")]
    pub instance: Option<String>,
    /// Zenoh endpoints to connect to, e.g. tcp/127.0.0.1:7447 (comma-separated).
    #[arg(long, env = "DROPJ_CONNECT", value_delimiter = ',', default_value = DEFAULT_GROUP_ENDPOINT)]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (comma-separated; tcp/127.0.0.1:0 = any free loopback port).
    #[arg(long, env = "DROPJ_LISTEN", value_delimiter = ',', default_value = EPHEMERAL_LISTEN)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration file; replaces the embedded loopback defaults
    /// (see deploy/zenoh-multihost.json5).
    #[arg(long, env = "DROPJ_ZENOH_CONFIG")]
    pub zenoh_config: Option<std::path::PathBuf>,
}

impl BusArgs {
    /// Args for a process that connects to `connect` and listens on an ephemeral port.
    pub fn loopback(group: &str, instance: &str, connect: &str) -> Self {
        BusArgs {
            group: group.to_string(),
            instance: Some(instance.to_string()),
            connect: vec![connect.to_string()],
            listen: vec![EPHEMERAL_LISTEN.to_string()],
            zenoh_config: None,
        }
    }

    /// Every problem of these flags that would stop the bus from opening (a `--check-args` run
    /// reports them without opening anything): endpoints that are not `tcp/<host>:<port>` with a
    /// port in 1..=65535 (0 allowed for listening: any free port), a missing `--zenoh-config`.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut check = |flag: &str, e: &str, zero_ok: bool| {
            let e = e.trim();
            if e.is_empty() {
                return;
            }
            let port = e
                .strip_prefix("tcp/")
                .and_then(|a| a.rsplit_once(':'))
                .filter(|(host, _)| !host.is_empty())
                .map(|(_, p)| p.parse::<u16>());
            match port {
                Some(Ok(p)) if p > 0 || zero_ok => {}
                Some(_) => out.push(format!(
                    "{flag} `{e}`: the port must be a number in {}..=65535",
                    u8::from(!zero_ok)
                )),
                None => out.push(format!("{flag} `{e}` is not a tcp/<host>:<port> endpoint")),
            }
        };
        if self.zenoh_config.is_none() {
            for e in &self.listen {
                check("--listen", e, true);
            }
            for e in &self.connect {
                check("--connect", e, false);
            }
        }
        if let Some(path) = &self.zenoh_config
            && !path.is_file()
        {
            out.push(format!("--zenoh-config {}: no such file", path.display()));
        }
        if let Err(e) = dropj_protocol::keys::check_name("group", &self.group) {
            out.push(format!("--group: {e}"));
        }
        if let Some(i) = &self.instance
            && let Err(e) = dropj_protocol::keys::check_name("instance", i)
        {
            out.push(format!("--instance: {e}"));
        }
        out
    }

    /// The Zenoh configuration these args describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, BusError> {
        if let Some(path) = &self.zenoh_config {
            return zenoh::Config::from_file(path)
                .map_err(|e| BusError::Config(format!("{e} (file: {})", path.display())));
        }
        peer_config(&self.listen, &self.connect)
    }
}

/// A JSON array of the non-blank endpoints (quoted and escaped by serde_json).
fn json_list(items: &[String]) -> String {
    let endpoints: Vec<&str> = items
        .iter()
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .collect();
    serde_json::Value::from(endpoints).to_string()
}

/// The embedded default: peer mode, multicast scouting off, gossip on, explicit endpoints.
pub fn peer_config(listen: &[String], connect: &[String]) -> Result<zenoh::Config, BusError> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| BusError::Config(format!("{k} = {v}: {e}")))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "true")?;
    set(&mut c, "listen/endpoints", &json_list(listen))?;
    set(&mut c, "connect/endpoints", &json_list(connect))?;
    // Keep retrying a connect endpoint that is not up yet instead of failing the process: a
    // service may start before the launcher's group endpoint or its peers.
    set(&mut c, "connect/exit_on_failure", "false")?;
    set(&mut c, "listen/exit_on_failure", "true")?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_has_no_multicast_and_explicit_endpoints() {
        let args = BusArgs::loopback("g", "i", "tcp/127.0.0.1:7000");
        let c = args.zenoh_config().expect("config");
        let json = format!("{c}");
        assert!(json.contains("tcp/127.0.0.1:7000"), "{json}");
        assert!(peer_config(&["not an endpoint".into()], &[]).is_err());
        let value = |key: &str| c.get_json(key).expect(key);
        assert_eq!(value("scouting/multicast/enabled"), "false");
        assert_eq!(value("mode"), "\"peer\"");
        assert_eq!(value("connect/endpoints"), "[\"tcp/127.0.0.1:7000\"]");
    }

    #[test]
    fn problems_name_bad_endpoints_and_names() {
        let mut args = BusArgs::loopback("g", "i", "tcp/127.0.0.1:7000");
        assert_eq!(args.problems(), Vec::<String>::new());
        args.connect = vec!["tcp/127.0.0.1:99999".into(), "udp/x:1".into()];
        args.listen = vec!["tcp/127.0.0.1:0".into()];
        args.group = "Bad".into();
        let p = args.problems();
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(
            p[0].contains("99999") && p[0].contains("1..=65535"),
            "{p:?}"
        );
        assert!(p[1].contains("not a tcp/<host>:<port>"), "{p:?}");
        assert!(p[2].starts_with("--group"), "{p:?}");
    }

    #[test]
    fn endpoint_lists_are_json_escaped_and_skip_blanks() {
        let list = json_list(&[" tcp/a:1 ".into(), "".into(), "tcp/\"b\":2".into()]);
        assert_eq!(list, r#"["tcp/a:1","tcp/\"b\":2"]"#);
    }
}
