//! The designer's state directory: what a restarted designer needs to go on — the versions it
//! published (for rollback), the last identified FRD, the running job and its progress, and
//! the counters that must never go backwards (parameter versions; excitation ids, since the
//! loop never restarts a lapsed one).
//!
//! `state.toml` is written atomically (a temporary file, fsync, rename, fsync of the
//! directory), so a kill -9 leaves the old state or the new one, never half of either. A file
//! that cannot be read (damaged, too large, from another format) is moved aside to
//! `state.toml.corrupt` and the designer starts afresh with a one-line warning; the version
//! floor then comes from the loop (its active version), so versions still never go backwards.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The format written in `state.toml`.
pub const STATE_FORMAT: u32 = 1;
/// Largest state file read [bytes].
pub const MAX_STATE_BYTES: u64 = 1 << 20;
/// Most published versions remembered (the oldest are forgotten first).
pub const MAX_PUBLISHED: usize = 256;

/// What the designer is doing, for a restart to pick up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// Identifying through the running loop, segment by segment.
    Identify,
    /// Publishing a design and waiting for the loop's verdict.
    Apply,
    /// Measuring the result of an applied design.
    Verify,
}

/// The running job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// What it is.
    pub kind: JobKind,
    /// The request it serves (the CLI's id).
    pub request: u64,
    /// Segments complete (identification: one per excited actuator).
    pub segments_done: u32,
    /// Segments in all.
    pub segments: u32,
    /// The request's arguments, resolved (JSON), for a restarted designer to serve it again.
    #[serde(default)]
    pub args: String,
}

/// A parameter set the designer published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Published {
    /// Its version.
    pub version: u64,
    /// Its file in the state directory.
    pub file: String,
    /// Predicted stack → acc peak change per target mode [dB].
    pub predicted_db: Vec<f64>,
    /// Measured change after verification [dB] (empty: not verified).
    pub measured_db: Vec<f64>,
    /// Rolled back: never restored by a later rollback.
    #[serde(default)]
    pub bad: bool,
    /// Stack → acc peak per listed mode measured before the switch [dB] (for verifying after
    /// a restart).
    #[serde(default)]
    pub before_db: Vec<f64>,
}

/// The designer's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignerState {
    /// [`STATE_FORMAT`].
    pub format: u32,
    /// Highest parameter version published (the next is higher).
    pub last_version: u64,
    /// Highest excitation id used (the next is higher).
    pub last_excite_id: u64,
    /// The last identified FRD, a file in the state directory.
    pub last_frd: Option<String>,
    /// Published sets, oldest first.
    pub published: Vec<Published>,
    /// The running job.
    pub job: Option<Job>,
    /// Highest request id taken.
    #[serde(default)]
    pub last_request: u64,
    /// The ids of the newest requests taken, oldest first (at most [`RECENT_REQUESTS`]): a
    /// request replayed from the service's history is not served twice. A set, not a high-water
    /// mark, so that no id — u64::MAX included — can make the designer deaf.
    #[serde(default)]
    pub recent_requests: Vec<u64>,
}

/// Request ids remembered.
pub const RECENT_REQUESTS: usize = 64;
/// The largest request id (the state file is TOML, whose integers are i64; clients use the
/// wall clock in ns, about 1.8·10¹⁸ now).
pub const MAX_REQUEST_ID: u64 = i64::MAX as u64;

impl Default for DesignerState {
    fn default() -> Self {
        DesignerState {
            format: STATE_FORMAT,
            last_version: 0,
            last_excite_id: 0,
            last_frd: None,
            published: Vec::new(),
            job: None,
            last_request: 0,
            recent_requests: Vec::new(),
        }
    }
}

/// Why the state could not be saved.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct SaveError {
    /// The file.
    pub path: String,
    /// Why.
    pub source: std::io::Error,
}

fn file(dir: &Path) -> PathBuf {
    dir.join("state.toml")
}

impl DesignerState {
    /// The state in `dir` (a fresh one if there is none); a second value says why an
    /// unreadable file was set aside.
    pub fn load(dir: &Path) -> (DesignerState, Option<String>) {
        let path = file(dir);
        match read(&path) {
            Ok(None) => (DesignerState::default(), None),
            Ok(Some(mut s)) => {
                if s.recent_requests.is_empty() && s.last_request > 0 {
                    s.recent_requests.push(s.last_request); // a state of an older designer
                }
                (s, None)
            }
            Err(why) => {
                // a name not taken yet (a directory cannot replace a file of an earlier one)
                let aside = (0..10)
                    .map(|i| match i {
                        0 => dir.join("state.toml.corrupt"),
                        i => dir.join(format!("state.toml.corrupt.{i}")),
                    })
                    .find(|p| std::fs::symlink_metadata(p).is_err())
                    .unwrap_or_else(|| dir.join("state.toml.corrupt"));
                let _ = std::fs::rename(&path, &aside);
                let msg = format!(
                    "{}: {why}; starting with a fresh state (the old file is {})",
                    path.display(),
                    aside.display()
                );
                (DesignerState::default(), Some(msg))
            }
        }
    }

    /// Writes the state atomically into `dir` (created if missing).
    pub fn save(&self, dir: &Path) -> Result<(), SaveError> {
        let text = toml::to_string(self).map_err(|e| SaveError {
            path: file(dir).display().to_string(),
            source: std::io::Error::other(e),
        })?;
        write_atomic(dir, "state.toml", &text)
    }

    /// Whether request `id` was taken already (a replay).
    pub fn taken(&self, id: u64) -> bool {
        self.recent_requests.contains(&id)
    }

    /// Request `id` is taken.
    pub fn take_request(&mut self, id: u64) {
        self.recent_requests.push(id);
        if self.recent_requests.len() > RECENT_REQUESTS {
            self.recent_requests.remove(0);
        }
        self.last_request = self.last_request.max(id);
    }

    /// The version for the next set: above every version this designer published and above
    /// `loop_version` (the loop's active or last seen version, the floor after a fresh start).
    pub fn next_version(&mut self, loop_version: u64) -> u64 {
        self.last_version = self.last_version.max(loop_version).saturating_add(1);
        self.last_version
    }

    /// A new excitation id (never one used before).
    pub fn next_excite_id(&mut self) -> u64 {
        self.last_excite_id = self.last_excite_id.saturating_add(1);
        self.last_excite_id
    }

    /// Remembers a published set (at most [`MAX_PUBLISHED`]).
    pub fn record(&mut self, p: Published) {
        self.last_version = self.last_version.max(p.version);
        self.published.push(p);
        let extra = self.published.len().saturating_sub(MAX_PUBLISHED);
        self.published.drain(..extra);
    }

    /// The published set `version`, if remembered.
    pub fn published_mut(&mut self, version: u64) -> Option<&mut Published> {
        self.published.iter_mut().find(|p| p.version == version)
    }

    /// The newest good set before the newest one (what a rollback restores).
    pub fn previous(&self) -> Option<&Published> {
        self.published.iter().rev().skip(1).find(|p| !p.bad)
    }
}

/// Writes `dir/name` atomically ([`crate::files::write_atomic`]), creating `dir`.
pub fn write_atomic(dir: &Path, name: &str, text: &str) -> Result<(), SaveError> {
    let path = dir.join(name);
    std::fs::create_dir_all(dir)
        .and_then(|()| crate::files::write_atomic(&path, text.as_bytes()))
        .map_err(|source| SaveError {
            path: path.display().to_string(),
            source,
        })
}

/// The state file, if there is one; why it cannot be used otherwise.
fn read(path: &Path) -> Result<Option<DesignerState>, String> {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e.to_string()),
    };
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    if meta.len() > MAX_STATE_BYTES {
        return Err(format!(
            "{} bytes, more than a state file holds ({MAX_STATE_BYTES})",
            meta.len()
        ));
    }
    // read at most that far whatever the metadata said (a file can grow under us)
    let text = crate::model::config::read_text(path, MAX_STATE_BYTES).map_err(|e| e.to_string())?;
    let s: DesignerState =
        toml::from_str(&text).map_err(|e| crate::model::config::toml_error(&e, &text))?;
    if s.format != STATE_FORMAT {
        return Err(format!(
            "format {} (this designer writes {STATE_FORMAT})",
            s.format
        ));
    }
    if s.published.len() > MAX_PUBLISHED {
        return Err(format!(
            "{} published sets (at most {MAX_PUBLISHED})",
            s.published.len()
        ));
    }
    Ok(Some(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn published(v: u64) -> Published {
        Published {
            version: v,
            file: format!("set-{v}.toml"),
            predicted_db: vec![-26.1],
            measured_db: vec![],
            bad: false,
            before_db: vec![],
        }
    }

    #[test]
    fn state_round_trips_and_a_restart_goes_on() {
        let d = tempfile::tempdir().unwrap();
        let (mut s, warn) = DesignerState::load(d.path());
        assert_eq!((s.clone(), warn), (DesignerState::default(), None));
        assert_eq!(s.next_version(0), 1);
        s.record(published(1));
        assert_eq!(s.next_version(0), 2);
        s.record(published(2));
        assert_eq!(s.next_excite_id(), 1);
        s.job = Some(Job {
            kind: JobKind::Identify,
            request: 9,
            segments_done: 2,
            segments: 4,
            args: r#"{"seconds":8}"#.into(),
        });
        s.last_frd = Some("frd-1.csv".into());
        s.save(d.path()).unwrap();
        assert!(
            !d.path().join(".state.toml.tmp").exists(),
            "renamed into place"
        );
        let (mut again, warn) = DesignerState::load(d.path());
        assert_eq!((&again, warn), (&s, None));
        assert_eq!(
            again.previous().map(|p| p.version),
            Some(1),
            "rollback target"
        );
        again.published[0].bad = true;
        assert_eq!(
            again.previous(),
            None,
            "a rolled-back set is never restored"
        );
        assert_eq!(again.next_version(0), 3, "never backwards");
        assert_eq!(again.next_excite_id(), 2, "excitation ids never reused");
    }

    #[test]
    fn a_corrupt_state_is_set_aside_with_one_line_and_versions_still_go_up() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(
            d.path().join("state.toml"),
            "format = 1\nlast_version = \"x\"\n",
        )
        .unwrap();
        let (mut s, warn) = DesignerState::load(d.path());
        let warn = warn.expect("a warning");
        assert!(
            warn.contains("state.toml: line 2:")
                && warn.contains("fresh state")
                && !warn.contains('\n'),
            "{warn}"
        );
        assert!(
            d.path().join("state.toml.corrupt").exists(),
            "kept for a look"
        );
        assert_eq!(s, DesignerState::default());
        assert_eq!(s.next_version(17), 18, "the loop's version is the floor");
        // other damage: wrong format, oversized, binary
        for bad in [
            b"format = 2\nlast_version = 1\nlast_excite_id = 0\npublished = []\n".to_vec(),
            vec![b'#'; MAX_STATE_BYTES as usize + 1],
            vec![0xff, 0xfe, 0x00, 0x01],
        ] {
            std::fs::write(d.path().join("state.toml"), bad).unwrap();
            let (s, warn) = DesignerState::load(d.path());
            assert!(warn.is_some() && s == DesignerState::default());
        }
    }

    #[test]
    fn a_state_that_is_a_device_or_a_directory_is_set_aside_at_once() {
        let t = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink("/dev/zero", t.path().join("state.toml")).unwrap();
        let start = std::time::Instant::now();
        let (s, w) = DesignerState::load(t.path());
        assert!(w.unwrap().contains("not a regular file"));
        assert!(
            start.elapsed() < std::time::Duration::from_secs(5),
            "never read /dev/zero"
        );
        assert_eq!(s.last_version, 0);
        s.save(t.path()).unwrap();
        // a directory where the state was, and a `.corrupt` from before: set aside under a
        // new name, and the designer can save again
        std::fs::remove_file(t.path().join("state.toml")).unwrap();
        std::fs::create_dir_all(t.path().join("state.toml/x")).unwrap();
        let (s, w) = DesignerState::load(t.path());
        assert!(w.unwrap().contains("state.toml.corrupt.1"));
        s.save(t.path()).unwrap();
    }

    #[test]
    fn any_request_id_is_one_more_id_and_a_replay_is_known() {
        let t = tempfile::tempdir().unwrap();
        let mut s = DesignerState::default();
        for id in [5, MAX_REQUEST_ID, 3] {
            assert!(!s.taken(id));
            s.take_request(id);
        }
        assert!(
            s.taken(MAX_REQUEST_ID) && s.taken(3) && !s.taken(4),
            "not a high-water mark"
        );
        s.save(t.path()).unwrap();
        let (back, w) = DesignerState::load(t.path());
        assert!(w.is_none() && back.taken(5) && back.taken(MAX_REQUEST_ID));
        for id in 10..10 + RECENT_REQUESTS as u64 {
            s.take_request(id);
        }
        assert!(!s.taken(5), "only the newest {RECENT_REQUESTS} are kept");
    }

    #[test]
    fn a_leftover_temporary_file_is_not_the_state() {
        let d = tempfile::tempdir().unwrap();
        let mut s = DesignerState::default();
        s.next_version(4);
        s.save(d.path()).unwrap();
        // a kill -9 between writing the temporary file and the rename
        std::fs::write(
            d.path().join("state.toml.tmp"),
            "format = 1\nlast_version = 99",
        )
        .unwrap();
        let (again, warn) = DesignerState::load(d.path());
        assert_eq!((again.last_version, warn), (5, None));
    }

    #[test]
    fn only_the_newest_published_sets_are_kept() {
        let mut s = DesignerState::default();
        for v in 1..=(MAX_PUBLISHED as u64 + 10) {
            s.record(published(v));
        }
        assert_eq!(s.published.len(), MAX_PUBLISHED);
        assert_eq!(s.published[0].version, 11);
        assert_eq!(s.last_version, MAX_PUBLISHED as u64 + 10);
    }
}
