//! Key expressions, built by functions (never by strings scattered in services):
//! `dropj/<group>/<service>/<instance>/<topic>`.
//!
//! Names are lower-case ASCII letters, digits, `_` and `-`; this keeps keys free of Zenoh's
//! wildcard and verbatim characters (`*`, `$`, `#`, `?`, `@`, `/`).
//!
//! The recording convention lives here too: a key is recorded in MCAP under the topic
//! [`recording_topic`] (the key with a leading `/`, as ROS 2 names topics), so a bag written by
//! the recorder and one written by `dropj collect` name the same stream the same way.

/// First chunk of every dropj key expression.
pub const ROOT: &str = "dropj";

/// Why a name is not usable in a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{what} `{name}` is not a valid name: use lower-case letters, digits, `_` and `-` (1–64 chars)"
)]
pub struct NameError {
    /// Which part (group, service, instance, topic).
    pub what: &'static str,
    /// The offending name.
    pub name: String,
}

/// Checks one name chunk.
pub fn check_name(what: &'static str, name: &str) -> Result<(), NameError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(NameError {
            what,
            name: name.to_string(),
        })
    }
}

/// Where a process lives on the bus: its group, service kind and instance name.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ServiceAddr {
    /// Process group, e.g. `demo`.
    pub group: String,
    /// Service kind, e.g. `simulator`.
    pub service: String,
    /// Instance name, unique in the group, e.g. `sim0`.
    pub instance: String,
}

impl ServiceAddr {
    /// A checked address.
    pub fn new(group: &str, service: &str, instance: &str) -> Result<Self, NameError> {
        check_name("group", group)?;
        check_name("service", service)?;
        check_name("instance", instance)?;
        Ok(ServiceAddr {
            group: group.to_string(),
            service: service.to_string(),
            instance: instance.to_string(),
        })
    }

    /// `dropj/<group>/<service>/<instance>`.
    pub fn base(&self) -> String {
        format!("{ROOT}/{}/{}/{}", self.group, self.service, self.instance)
    }

    /// `dropj/<group>/<service>/<instance>/<topic>`.
    pub fn topic(&self, topic: &str) -> String {
        format!("{}/{}", self.base(), topic)
    }

    /// The liveliness token of this process: `dropj/<group>/<service>/<instance>`.
    pub fn liveliness(&self) -> String {
        self.base()
    }

    /// The status queryable of this process.
    pub fn status(&self) -> String {
        self.topic(STATUS_TOPIC)
    }

    /// The MCAP topic of this process's `topic` in a recording: `/dropj/<group>/<service>/<instance>/<topic>`.
    pub fn recording_topic(&self, topic: &str) -> String {
        recording_topic(&self.topic(topic))
    }

    /// Parses `dropj/<group>/<service>/<instance>[/...]`.
    pub fn parse(key: &str) -> Option<Self> {
        let mut it = key.split('/');
        if it.next()? != ROOT {
            return None;
        }
        let (g, s, i) = (it.next()?, it.next()?, it.next()?);
        Self::new(g, s, i).ok()
    }
}

/// Topic name of the status queryable every dropj process serves.
pub const STATUS_TOPIC: &str = "status";

/// `dropj/<group>/**`: everything of a group.
pub fn group_all(group: &str) -> String {
    format!("{ROOT}/{group}/**")
}

/// `dropj/<group>/*/*`: every liveliness token of a group.
pub fn group_liveliness(group: &str) -> String {
    format!("{ROOT}/{group}/*/*")
}

/// `dropj/*/*/*`: liveliness tokens of every group.
pub fn all_liveliness() -> String {
    format!("{ROOT}/*/*/*")
}

/// A key expression is not valid (Zenoh's rules: non-empty chunks separated by `/`, `*` and `**`
/// only as whole chunks or `$*` inside one, canonical form).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{pattern}` is not a valid key expression: {reason}")]
pub struct KeyExprError {
    /// The offending expression.
    pub pattern: String,
    /// Why, in Zenoh's words.
    pub reason: String,
}

/// A checked key expression (wildcards allowed), matched against keys by Zenoh's own rules, so
/// that a recorder's `--exclude` or a player's `--topic` selects what a subscription would.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyPattern(zenoh_keyexpr::OwnedKeyExpr);

impl KeyPattern {
    /// Checks `pattern`.
    pub fn new(pattern: &str) -> Result<Self, KeyExprError> {
        zenoh_keyexpr::OwnedKeyExpr::new(pattern.to_string())
            .map(KeyPattern)
            .map_err(|e| KeyExprError {
                pattern: pattern.to_string(),
                reason: e.to_string(),
            })
    }

    /// Whether every key of `key` (a key or another expression) is matched by this one; an
    /// invalid `key` matches nothing.
    pub fn includes(&self, key: &str) -> bool {
        <&zenoh_keyexpr::keyexpr>::try_from(key).is_ok_and(|k| self.0.includes(k))
    }

    /// The expression.
    pub fn as_str(&self) -> &str {
        self.0.as_str()
    }
}

impl std::fmt::Display for KeyPattern {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The MCAP topic a key is recorded under: the key with a leading `/`
/// (`dropj/demo/simulator/sim0/obs` → `/dropj/demo/simulator/sim0/obs`).
pub fn recording_topic(key: &str) -> String {
    format!("/{key}")
}

/// The topic prefix, in a recording, of one process's topics, without checking the names:
/// `/dropj/<group>/<service>/<instance>` (for writers that name streams without a bus, such as
/// `dropj collect`).
pub fn recording_base(group: &str, service: &str, instance: &str) -> String {
    recording_topic(&format!("{ROOT}/{group}/{service}/{instance}"))
}

/// The key a recording topic was recorded from (the inverse of [`recording_topic`]); a topic
/// without the leading `/` is taken as the key itself.
pub fn key_of_recording_topic(topic: &str) -> &str {
    topic.strip_prefix('/').unwrap_or(topic)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_built_and_parsed() {
        let a = ServiceAddr::new("demo", "simulator", "sim0").expect("valid");
        assert_eq!(a.topic("obs"), "dropj/demo/simulator/sim0/obs");
        assert_eq!(ServiceAddr::parse("dropj/demo/simulator/sim0/obs"), Some(a));
        assert!(ServiceAddr::new("demo", "sim*", "x").is_err());
        assert!(ServiceAddr::new("Demo", "sim", "x").is_err());
        assert!(ServiceAddr::new("demo", "sim", "").is_err());
    }

    #[test]
    fn key_patterns_match_by_zenoh_rules() {
        let p = KeyPattern::new("dropj/*/simulator/**").expect("valid");
        assert!(p.includes("dropj/demo/simulator/sim0/obs"));
        assert!(p.includes("dropj/demo/simulator"));
        assert!(!p.includes("dropj/demo/recorder/r/state"));
        assert!(!p.includes("not a // key"));
        let sub = KeyPattern::new("dropj/demo/sim$*/x").expect("valid");
        assert!(sub.includes("dropj/demo/simulator/x"));
        for bad in ["", "a//b", "a/**/**", "a**b", "/a"] {
            let e = KeyPattern::new(bad).expect_err(bad);
            assert!(
                e.to_string().contains("is not a valid key expression"),
                "{e}"
            );
        }
    }

    #[test]
    fn recording_topics_are_keys_with_a_leading_slash() {
        let a = ServiceAddr::new("demo", "simulator", "sim0").expect("valid");
        assert_eq!(a.recording_topic("obs"), "/dropj/demo/simulator/sim0/obs");
        assert_eq!(
            format!("{}/obs", recording_base("demo", "simulator", "sim0")),
            a.recording_topic("obs")
        );
        assert_eq!(
            key_of_recording_topic(&a.recording_topic("obs")),
            a.topic("obs")
        );
        assert_eq!(key_of_recording_topic("dropj/x"), "dropj/x");
    }
}
