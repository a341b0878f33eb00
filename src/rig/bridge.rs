//! The `[bridge]` table of a rig file: present, `modalrt up` starts `modalrt-bridge` (under
//! `supervise.bridge`, `restart` by default), which carries the rig over Zenoh to other
//! machines (docs/bridge.md).

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Most samples (and commands) in one block (`runtime::bridge::wire::MAX_RECORDS`).
pub const MAX_BLOCK: usize = 1000;

/// The Zenoh bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Zenoh endpoints it listens on (`tcp/<address>:<port>`); default loopback only.
    pub listen: Vec<String>,
    /// Samples (and commands) per Zenoh message, 1 … 1000.
    pub block: usize,
    /// Longest a partly filled block waits before it is sent [ms], 1 … 1000.
    pub flush_ms: u64,
    /// `user:secret` lines (mode 600), relative to the rig file: who may publish parameter sets
    /// and send designer requests. Absent: the bridge takes no writes.
    pub credentials: Option<PathBuf>,
    /// Remote peers must authenticate (Zenoh user/password, the same file) to read too.
    pub read_auth: bool,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            block: 100,
            flush_ms: 20,
            credentials: None,
            read_auth: false,
        }
    }
}

impl BridgeConfig {
    /// Checks the values (the credentials file itself is read when the bridge starts).
    pub fn validate(&self) -> Result<(), String> {
        if self.listen.is_empty() || self.listen.len() > 8 {
            return Err("bridge.listen: 1 … 8 endpoints".into());
        }
        for e in &self.listen {
            check_endpoint(e).map_err(|m| format!("bridge.listen: {m}"))?;
        }
        if !(1..=MAX_BLOCK).contains(&self.block) {
            return Err(format!("bridge.block = {}: 1 … 1000", self.block));
        }
        if !(1..=1000).contains(&self.flush_ms) {
            return Err(format!("bridge.flush_ms = {}: 1 … 1000", self.flush_ms));
        }
        if self.read_auth && self.credentials.is_none() {
            return Err("bridge.read_auth needs bridge.credentials".into());
        }
        Ok(())
    }
}

/// A Zenoh TCP endpoint `tcp/<ip or host>:<port>` (what the bridge listens on and a remote
/// client connects to).
pub fn check_endpoint(e: &str) -> Result<(), String> {
    let rest = e
        .strip_prefix("tcp/")
        .ok_or_else(|| format!("'{e}' is not tcp/<address>:<port>"))?;
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| format!("'{e}' has no :<port>"))?;
    let host_ok = !host.is_empty()
        && host.len() <= 253
        && host
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b".-[]:".contains(&b));
    if !host_ok {
        return Err(format!("'{e}': '{host}' is not an address"));
    }
    port.parse::<u16>()
        .map(|_| ())
        .map_err(|_| format!("'{e}': port '{port}' is not 0 … 65535"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_values_are_checked() {
        assert!(BridgeConfig::default().validate().is_ok());
        assert!(check_endpoint("tcp/10.0.0.5:7447").is_ok());
        assert!(check_endpoint("tcp/[::1]:7447").is_ok());
        for bad in [
            "udp/1.2.3.4:1",
            "tcp/1.2.3.4",
            "tcp/:1",
            "tcp/a b:1",
            "tcp/h:70000",
        ] {
            assert!(check_endpoint(bad).is_err(), "{bad}");
        }
        let c = BridgeConfig {
            block: 0,
            ..BridgeConfig::default()
        };
        assert!(c.validate().is_err());
        let c = BridgeConfig {
            read_auth: true,
            ..BridgeConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("credentials"));
    }
}
