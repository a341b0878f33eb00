//! Every input a fuzz target in `fuzz/` ever crashed on (`fuzz/regressions/<target>/`), and
//! the seed corpora, replayed through the same checks (`modalrt::crio::checks`).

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
