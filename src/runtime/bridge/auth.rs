//! Who may change a rig from outside: a credentials file (`user:secret` lines, readable by its
//! owner only) and **signed writes** — a parameter set or designer request travels as an
//! envelope carrying the user, a nonce (the sender's wall clock in ns) and an HMAC-SHA256 of
//! everything before it under the user's secret. The bridge checks the signature, that the
//! nonce is within [`NONCE_WINDOW_NS`] of its own clock and above the last one that user sent
//! (no replay), before anything reaches iceoryx2. The same file serves as Zenoh's user/password
//! dictionary when reads are authenticated too (`read_auth`). Pure: no IPC, no network.

use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::collections::HashMap;
use std::path::Path;

/// The first four bytes of a signed write.
pub const WRITE_MAGIC: [u8; 4] = *b"MRTW";
/// The envelope's version.
pub const WRITE_VERSION: u16 = 1;
/// Bytes before the record.
pub const ENVELOPE_HEADER: usize = 56;
/// Bytes of the signature after the record.
pub const MAC_BYTES: usize = 32;
/// Longest user name.
pub const USER_BYTES: usize = 32;
/// Shortest secret.
pub const MIN_SECRET: usize = 16;
/// A nonce further than this from the bridge's clock is refused [ns] (30 s).
pub const NONCE_WINDOW_NS: u64 = 30_000_000_000;
/// Largest credentials file [bytes].
pub const MAX_FILE_BYTES: u64 = 64 * 1024;

/// Why a credentials file was not taken.
#[derive(Debug, thiserror::Error)]
pub enum CredentialsError {
    /// It could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Others than its owner may read it.
    #[error("{path}: readable by others (mode {mode:o}): chmod 600 it")]
    Exposed {
        /// The file.
        path: String,
        /// Its mode.
        mode: u32,
    },
    /// A line is not `user:secret`, or the file is too big or empty.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong (never the secret).
        message: String,
    },
}

/// Users and their secrets.
#[derive(Clone, Default)]
pub struct Credentials {
    users: Vec<(String, Vec<u8>)>,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = self.users.iter().map(|(u, _)| u.as_str()).collect();
        write!(f, "Credentials {{ users: {names:?} }}")
    }
}

fn valid_user(u: &str) -> bool {
    !u.is_empty()
        && u.len() <= USER_BYTES
        && u.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b))
}

impl Credentials {
    /// Reads `path`: mode 600 (or stricter), at most [`MAX_FILE_BYTES`], one `user:secret` per
    /// line (`#` comments and blank lines skipped), users unique, secrets ≥ [`MIN_SECRET`].
    pub fn load(path: &Path) -> Result<Credentials, CredentialsError> {
        use std::os::unix::fs::PermissionsExt;
        let name = path.display().to_string();
        let io = |source| CredentialsError::Io {
            path: name.clone(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(io)?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(CredentialsError::Exposed { path: name, mode });
        }
        if meta.len() > MAX_FILE_BYTES {
            return Err(CredentialsError::Invalid {
                path: name,
                message: format!("{} bytes, at most {MAX_FILE_BYTES}", meta.len()),
            });
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        Credentials::parse(&text).map_err(|message| CredentialsError::Invalid {
            path: name,
            message,
        })
    }

    /// Parses `user:secret` lines.
    pub fn parse(text: &str) -> Result<Credentials, String> {
        let mut users: Vec<(String, Vec<u8>)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((u, s)) = line.split_once(':') else {
                return Err(format!("line {}: not user:secret", i + 1));
            };
            if !valid_user(u) {
                return Err(format!(
                    "line {}: a user is 1 … {USER_BYTES} of A–Z a–z 0–9 _ . -",
                    i + 1
                ));
            }
            if s.len() < MIN_SECRET {
                return Err(format!(
                    "line {}: the secret of '{u}' is shorter than {MIN_SECRET} characters",
                    i + 1
                ));
            }
            if users.iter().any(|(x, _)| x == u) {
                return Err(format!("line {}: user '{u}' twice", i + 1));
            }
            users.push((u.to_string(), s.as_bytes().to_vec()));
        }
        if users.is_empty() {
            return Err("no user:secret line".into());
        }
        Ok(Credentials { users })
    }

    /// The first user and secret (a client's file holds its own).
    pub fn first(&self) -> Option<(&str, &[u8])> {
        self.users.first().map(|(u, s)| (u.as_str(), s.as_slice()))
    }

    /// The user named `user`, if any (a client's `--user`).
    pub fn user(&self, user: &str) -> Option<(&str, &[u8])> {
        self.users
            .iter()
            .find(|(u, _)| u == user)
            .map(|(u, s)| (u.as_str(), s.as_slice()))
    }

    /// `user:secret` lines, nothing else: Zenoh's user/password dictionary.
    pub fn dictionary(&self) -> String {
        self.users
            .iter()
            .map(|(u, s)| format!("{u}:{}\n", String::from_utf8_lossy(s)))
            .collect()
    }

    /// How many users.
    pub fn len(&self) -> usize {
        self.users.len()
    }

    /// No users.
    pub fn is_empty(&self) -> bool {
        self.users.is_empty()
    }
}

fn mac(secret: &[u8], bytes: &[u8]) -> Hmac<Sha256> {
    let mut m = <Hmac<Sha256> as Mac>::new_from_slice(secret).expect("HMAC takes any key length");
    m.update(bytes);
    m
}

/// A signed write of `record` (of stream number `stream`) by `user`, with `nonce`.
pub fn sign(user: &str, secret: &[u8], stream: u16, nonce: u64, record: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(ENVELOPE_HEADER + record.len() + MAC_BYTES);
    out.extend_from_slice(&WRITE_MAGIC);
    out.extend_from_slice(&WRITE_VERSION.to_le_bytes());
    out.extend_from_slice(&stream.to_le_bytes());
    out.extend_from_slice(&(record.len() as u32).to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&nonce.to_le_bytes());
    let mut u = [0u8; USER_BYTES];
    let n = user.len().min(USER_BYTES);
    u[..n].copy_from_slice(&user.as_bytes()[..n]);
    out.extend_from_slice(&u);
    out.extend_from_slice(record);
    let tag = mac(secret, &out).finalize().into_bytes();
    out.extend_from_slice(&tag);
    out
}

/// Why a write was refused (each is counted on the bridge's status and logged as an event).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    /// Not an envelope, or its lengths do not add up.
    #[error("malformed write: {0}")]
    Malformed(String),
    /// The bridge has no credentials: it takes no writes.
    #[error("this bridge takes no writes (no credentials configured)")]
    NoWrites,
    /// An unknown user.
    #[error("unknown user '{0}'")]
    UnknownUser(String),
    /// The signature does not match.
    #[error("bad signature from '{0}'")]
    BadSignature(String),
    /// The nonce is too far from the bridge's clock.
    #[error("nonce of '{user}' is {off_s:.1} s from the bridge's clock (±30 s taken)")]
    Stale {
        /// The user.
        user: String,
        /// Its offset [s].
        off_s: f64,
    },
    /// The nonce is not above the user's last one.
    #[error("replayed write from '{0}' (nonce not above its last)")]
    Replay(String),
}

/// A verified write: who, which stream, the record's bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Verified<'a> {
    /// The signer.
    pub user: String,
    /// The stream number.
    pub stream: u16,
    /// The record.
    pub record: &'a [u8],
}

/// The bridge's side: credentials and each user's last nonce.
#[derive(Debug, Default)]
pub struct Verifier {
    creds: Option<Credentials>,
    last: HashMap<String, u64>,
}

impl Verifier {
    /// A verifier over `creds` (none: every write refused).
    pub fn new(creds: Option<Credentials>) -> Self {
        Verifier {
            creds,
            last: HashMap::new(),
        }
    }

    /// Checks `bytes`, an envelope whose record must be `record_size` bytes, at bridge time
    /// `now_ns` (wall clock); on success the user's nonce is remembered.
    pub fn verify<'a>(
        &mut self,
        bytes: &'a [u8],
        record_size: usize,
        now_ns: u64,
    ) -> Result<Verified<'a>, Refused> {
        let creds = self.creds.as_ref().ok_or(Refused::NoWrites)?;
        let (user, stream, nonce, record) = parse(bytes, record_size)?;
        let (_, secret) = creds
            .user(&user)
            .ok_or_else(|| Refused::UnknownUser(user.clone()))?;
        let body = &bytes[..bytes.len() - MAC_BYTES];
        mac(secret, body)
            .verify_slice(&bytes[bytes.len() - MAC_BYTES..])
            .map_err(|_| Refused::BadSignature(user.clone()))?;
        if nonce.abs_diff(now_ns) > NONCE_WINDOW_NS {
            let off_s = (nonce as f64 - now_ns as f64) * 1e-9;
            return Err(Refused::Stale { user, off_s });
        }
        if self.last.get(&user).is_some_and(|&l| nonce <= l) {
            return Err(Refused::Replay(user));
        }
        self.last.insert(user.clone(), nonce);
        Ok(Verified {
            user,
            stream,
            record,
        })
    }
}

/// The envelope's fields, lengths checked before anything is read past the header.
fn parse(bytes: &[u8], record_size: usize) -> Result<(String, u16, u64, &[u8]), Refused> {
    let bad = |m: String| Refused::Malformed(m);
    if bytes.len() < ENVELOPE_HEADER + MAC_BYTES || bytes[0..4] != WRITE_MAGIC {
        return Err(bad(format!("{} bytes, no envelope", bytes.len())));
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != WRITE_VERSION {
        return Err(bad(format!("envelope version {version}")));
    }
    let stream = u16::from_le_bytes([bytes[6], bytes[7]]);
    let size = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    if size != record_size || bytes.len() != ENVELOPE_HEADER + size + MAC_BYTES {
        return Err(bad(format!(
            "record of {size} bytes in {} bytes; {record_size} expected",
            bytes.len()
        )));
    }
    let nonce = u64::from_le_bytes(bytes[16..24].try_into().unwrap_or([0; 8]));
    let u = &bytes[24..24 + USER_BYTES];
    let n = u.iter().position(|&b| b == 0).unwrap_or(USER_BYTES);
    let user = std::str::from_utf8(&u[..n])
        .ok()
        .filter(|s| valid_user(s))
        .ok_or_else(|| bad("user name not valid".into()))?;
    let record = &bytes[ENVELOPE_HEADER..ENVELOPE_HEADER + size];
    Ok((user.to_string(), stream, nonce, record))
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_800_000_000_000_000_000;

    fn verifier() -> Verifier {
        let c = Credentials::parse("# lab\nalice:correct-horse-battery\nbob:0123456789abcdef\n")
            .unwrap();
        Verifier::new(Some(c))
    }

    #[test]
    fn a_signed_write_passes_once_and_every_tampering_is_refused() {
        let mut v = verifier();
        let rec = [7u8; 40];
        let w = sign("alice", b"correct-horse-battery", 4, NOW, &rec);
        assert_eq!(w.len(), ENVELOPE_HEADER + 40 + MAC_BYTES);
        let ok = v.verify(&w, 40, NOW + 1_000_000_000).unwrap();
        assert_eq!(
            (ok.user.as_str(), ok.stream, ok.record),
            ("alice", 4, &rec[..])
        );
        assert_eq!(
            v.verify(&w, 40, NOW),
            Err(Refused::Replay("alice".into())),
            "the same write again"
        );
        let mut flipped = sign("alice", b"correct-horse-battery", 4, NOW + 5, &rec);
        flipped[ENVELOPE_HEADER + 3] ^= 1;
        assert_eq!(
            v.verify(&flipped, 40, NOW),
            Err(Refused::BadSignature("alice".into()))
        );
        let wrong_key = sign("bob", b"not-bobs-secret-at-all", 4, NOW + 6, &rec);
        assert_eq!(
            v.verify(&wrong_key, 40, NOW),
            Err(Refused::BadSignature("bob".into()))
        );
        let eve = sign("eve", b"0123456789abcdef", 4, NOW + 7, &rec);
        assert_eq!(
            v.verify(&eve, 40, NOW),
            Err(Refused::UnknownUser("eve".into()))
        );
        let old = sign("bob", b"0123456789abcdef", 4, NOW - 31_000_000_000, &rec);
        assert!(matches!(
            v.verify(&old, 40, NOW),
            Err(Refused::Stale { .. })
        ));
        let bob = sign("bob", b"0123456789abcdef", 4, NOW + 8, &rec);
        assert!(
            v.verify(&bob, 40, NOW).is_ok(),
            "each user has its own nonces"
        );
    }

    #[test]
    fn lengths_are_checked_before_the_record_is_touched() {
        let mut v = verifier();
        let w = sign("alice", b"correct-horse-battery", 4, NOW, &[1u8; 40]);
        assert!(matches!(v.verify(&w, 41, NOW), Err(Refused::Malformed(_))));
        assert!(matches!(
            v.verify(&w[..60], 40, NOW),
            Err(Refused::Malformed(_))
        ));
        let mut big = w.clone();
        big[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            v.verify(&big, 40, NOW),
            Err(Refused::Malformed(_))
        ));
        assert!(matches!(
            v.verify(b"MRTW", 40, NOW),
            Err(Refused::Malformed(_))
        ));
        let mut none = Verifier::new(None);
        assert_eq!(none.verify(&w, 40, NOW), Err(Refused::NoWrites));
    }

    #[test]
    fn credentials_files_are_checked() {
        assert!(
            Credentials::parse("alice:short").is_err(),
            "secret too short"
        );
        assert!(
            Credentials::parse("al ice:0123456789abcdef").is_err(),
            "user"
        );
        assert!(Credentials::parse("a:0123456789abcdef\na:0123456789abcdefg").is_err());
        assert!(Credentials::parse("# nothing\n").is_err());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("creds");
        std::fs::write(&p, "alice:0123456789abcdef\n").unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Credentials::load(&p).unwrap_err().to_string();
        assert!(e.contains("chmod 600") && e.contains("creds"), "{e}");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        let c = Credentials::load(&p).unwrap();
        assert_eq!(c.first().map(|(u, _)| u), Some("alice"));
        assert!(
            !format!("{c:?}").contains("0123"),
            "Debug never shows a secret"
        );
    }
}
