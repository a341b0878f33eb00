//! `--remote`: the options every command that talks to a running rig takes to do it through
//! the rig's bridge (docs/bridge.md) instead of shared memory on this host.

use modalrt::runtime::bridge::auth::Credentials;
use modalrt::runtime::bridge::remote::RemoteRig;
use std::path::PathBuf;

/// Where the rig is.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RemoteArgs {
    /// Talk to the rig through its bridge at this Zenoh endpoint (`tcp/<host>:<port>`, the
    /// rig file's `bridge.listen`) instead of shared memory on this host.
    #[arg(long, value_name = "ENDPOINT", value_parser = endpoint)]
    pub remote: Option<String>,
    /// `user:secret` file (mode 600) to sign writes with (parameter sets, designer
    /// requests) — a line of the bridge's `bridge.credentials`.
    #[arg(long, value_name = "FILE", requires = "remote")]
    pub credentials: Option<PathBuf>,
    /// Which user of --credentials (default: its first line).
    #[arg(long, requires = "credentials")]
    pub user: Option<String>,
    /// Also log in to the bridge with --credentials (a bridge whose reads are authenticated:
    /// `bridge.read_auth = true`).
    #[arg(long, requires = "credentials")]
    pub login: bool,
}

fn endpoint(s: &str) -> Result<String, String> {
    modalrt::rig::check_endpoint(s).map(|_| s.to_string())
}

impl RemoteArgs {
    /// The credentials, read and checked (`None` without --credentials).
    pub fn credentials(&self) -> Result<Option<Credentials>, Box<dyn std::error::Error>> {
        Ok(match &self.credentials {
            Some(p) => Some(Credentials::load(p)?),
            None => None,
        })
    }

    /// The credentials a write needs: an error naming the option when absent.
    pub fn signing(&self) -> Result<Credentials, Box<dyn std::error::Error>> {
        let c = self
            .credentials()?
            .ok_or("a write through the bridge is signed: give --credentials FILE (user:secret)")?;
        if let Some(u) = &self.user
            && c.user(u).is_none()
        {
            return Err(format!(
                "--user {u}: not in {}",
                self.credentials
                    .as_ref()
                    .map_or(String::new(), |p| p.display().to_string())
            )
            .into());
        }
        Ok(c)
    }

    /// The Zenoh user and password of --login (--user's line of --credentials, or its first).
    pub fn login(&self) -> Result<Option<(String, String)>, Box<dyn std::error::Error>> {
        let creds = if self.login {
            self.credentials()?
        } else {
            None
        };
        Ok(match (&creds, &self.user) {
            (Some(c), Some(u)) => c.user(u),
            (Some(c), None) => c.first(),
            _ => None,
        }
        .map(|(u, s)| (u.to_string(), String::from_utf8_lossy(s).into_owned())))
    }

    /// The session to rig `rig`'s bridge, when --remote is given.
    pub fn connect(&self, rig: &str) -> Result<Option<RemoteRig>, Box<dyn std::error::Error>> {
        let Some(e) = &self.remote else {
            return Ok(None);
        };
        let login = self.login()?;
        let login = login.as_ref().map(|(u, s)| (u.as_str(), s.as_str()));
        Ok(Some(RemoteRig::connect(e, rig, login)?))
    }
}
