//! Key expressions, built by functions (never by strings scattered in services):
//! `dropj/<group>/<service>/<instance>/<topic>`.
//!
//! Names are lower-case ASCII letters, digits, `_` and `-`; this keeps keys free of Zenoh's
//! wildcard and verbatim characters (`*`, `$`, `#`, `?`, `@`, `/`).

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
}
