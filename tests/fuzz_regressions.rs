//! Every input a fuzz target in `fuzz/` ever crashed on (`fuzz/regressions/<target>/`), and
//! the seed corpora, replayed through the same checks (`modalrt::crio::checks`,
//! `modalrt::checks`).

use std::path::Path;

fn replay(dir: &str, check: fn(&[u8])) -> usize {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        check(&std::fs::read(&p).unwrap());
        n += 1;
    }
    n
}

#[test]
fn crio_frame_inputs_replay() {
    assert!(replay("fuzz/corpus/crio_frame", modalrt::crio::checks::frame) >= 8);
}

#[test]
fn crio_control_inputs_replay() {
    assert!(replay("fuzz/corpus/crio_control", modalrt::crio::checks::control) >= 6);
    // a FAULT whose text is not UTF-8 (was read lossily and did not write back): now refused
    assert_eq!(
        replay(
            "fuzz/regressions/crio_control",
            modalrt::crio::checks::control
        ),
        1
    );
}

/// The seeds (at least `seeds`) and every kept crash input of a parser's target.
fn replay_target(target: &str, check: fn(&[u8]), seeds: usize) {
    assert!(
        replay(&format!("fuzz/corpus/{target}"), check) >= seeds,
        "{target} seeds"
    );
    let kept = format!("fuzz/regressions/{target}");
    if Path::new(env!("CARGO_MANIFEST_DIR")).join(&kept).is_dir() {
        replay(&kept, check);
    }
}

#[test]
fn parser_inputs_replay() {
    use modalrt::checks;
    replay_target("frd_csv", checks::frd_csv, 4);
    replay_target("uff58", checks::uff58, 4);
    replay_target("beam_toml", checks::beam_toml, 2);
    replay_target("rig_toml", checks::rig_toml, 2);
    replay_target("param_set", checks::param_set, 2);
    replay_target("log_file", checks::log_file, 1);
}
