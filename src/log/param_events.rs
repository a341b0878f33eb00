//! The event texts that carry a parameter set in a log, written by the logger and read back by
//! the exports (and by the Python reader, `python/modalrt/log.py`): a first line
//! `parameter set version V published (activate at S)` for a set seen on `…/params`, or
//! `parameter set version V loaded at start (activate at 0)` for the set the loop was started
//! with, then the set as TOML.

/// The event for a set published on the rig's params service.
pub fn published(version: u64, activate_at: u64, toml: &str) -> String {
    format!("parameter set version {version} published (activate at {activate_at})\n{toml}")
}

/// The event for the set the loop starts with (`modalrt up --params`), written once at the
/// start of a log.
pub fn loaded_at_start(version: u64, toml: &str) -> String {
    format!("parameter set version {version} loaded at start (activate at 0)\n{toml}")
}

/// The TOML of version `version` if `event` carries it.
pub fn set_toml(event: &str, version: u64) -> Option<&str> {
    let (head, toml) = event.split_once('\n')?;
    let rest = head.strip_prefix(&format!("parameter set version {version} "))?;
    (rest.starts_with("published") || rest.starts_with("loaded at start")).then_some(toml)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_kinds_give_their_toml_and_no_other_version_matches() {
        let p = published(12, 5000, "a = 1\n");
        let s = loaded_at_start(1, "b = 2");
        assert_eq!(set_toml(&p, 12), Some("a = 1\n"));
        assert_eq!(set_toml(&s, 1), Some("b = 2"));
        assert_eq!(set_toml(&p, 1), None);
        assert_eq!(set_toml(&p, 120), None);
        assert_eq!(set_toml("loop: active parameter version 12 ()", 12), None);
    }
}
