//! The Python package (`python/`): its payload layout file equals the Rust types', its
//! iceoryx2 pin equals the crate's, and its own tests (`python/tests`, unittest) pass against
//! this build's binaries — live samples from a lockstep rig, logs, FRDs. Skipped with a message
//! where there is no `python3` with numpy.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn python_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python")
}

#[test]
fn the_layout_file_is_the_rust_types_layout() {
    let path = python_dir().join("modalrt/layout.json");
    let want = modalrt::ipc::layout::json();
    if std::env::var_os("MODALRT_BLESS").is_some() {
        std::fs::write(&path, &want).unwrap();
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        have == want,
        "{} differs from the Rust payloads: rewrite it with \
         `MODALRT_BLESS=1 cargo test --release --test python` and update python/modalrt/payload.py",
        path.display()
    );
}

/// The version in `"<package>==X"` of pyproject.toml.
fn pinned(package: &str) -> Option<String> {
    let text = std::fs::read_to_string(python_dir().join("pyproject.toml")).ok()?;
    let key = format!("\"{package}==");
    let at = text.find(&key)? + key.len();
    Some(text[at..].split('"').next()?.to_string())
}

/// The version of crate `name` in Cargo.lock.
fn locked(name: &str) -> String {
    let lock =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.lock")).unwrap();
    let key = format!("name = \"{name}\"\nversion = \"");
    let at = lock.find(&key).unwrap() + key.len();
    lock[at..].split('"').next().unwrap().to_string()
}

#[test]
fn the_python_package_pins_the_iceoryx2_of_the_rust_build() {
    assert_eq!(pinned("iceoryx2"), Some(locked("iceoryx2")));
}

#[test]
fn the_python_package_pins_the_zenoh_of_the_rust_build() {
    // the bridge's peers must speak the same Zenoh protocol
    assert_eq!(pinned("eclipse-zenoh"), Some(locked("zenoh")));
}

/// `python3` with numpy, or why not.
fn python() -> Result<(), String> {
    match Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
    {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Err(e) => Err(format!("no python3: {e}")),
    }
}

#[test]
fn the_python_packages_own_tests_pass_against_this_build() {
    if let Err(why) = python() {
        common::skip("the Python package's tests", &why);
        return;
    }
    let bin_dir = common::bin("modalrt").parent().unwrap().to_path_buf();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new("python3")
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(python_dir().join("tests"))
        .env("PYTHONPATH", python_dir())
        .env("MODALRT_BIN", &bin_dir)
        .env("MODALRT_CONFIGS", root.join("configs"))
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&o.stderr);
    for line in report.lines().filter(|l| l.contains("skipped")) {
        common::skip("a Python package test", line.trim());
    }
    assert!(o.status.success(), "python/tests failed:\n{report}");
    assert!(report.contains("\nOK"), "{report}");
}

#[test]
fn pip_installs_the_package_with_its_layout_file() {
    if let Err(why) = python() {
        common::skip("the pip install check", &why);
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // from a copy, so that the build's egg-info and build/ stay out of the repository
    let src = tmp.path().join("src");
    copy_dir(&python_dir(), &src);
    let target = tmp.path().join("site");
    let o = Command::new("python3")
        .args(["-m", "pip", "install", "-q", "--no-deps", "--target"])
        .arg(&target)
        .arg(&src)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    // the isolated build fetches setuptools from the index: no network, no check
    let offline = [
        "Could not find a version",
        "No matching distribution",
        "Failed to establish",
    ];
    if !o.status.success() && offline.iter().any(|m| err.contains(m)) {
        common::skip("the pip install check", err.trim());
        return;
    }
    assert!(o.status.success(), "pip install ./python failed: {err}");
    assert!(target.join("modalrt/layout.json").is_file());
    let o = Command::new("python3")
        .args([
            "-c",
            "import modalrt; print(modalrt.__file__, modalrt.payload.Sample.type_name())",
        ])
        .env("PYTHONPATH", &target)
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.starts_with(target.to_str().unwrap()), "{out}");
    assert!(out.trim_end().ends_with("modalrt::Sample_v1"), "{out}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let name = e.file_name();
        if name == "__pycache__" || name == "build" || name.to_string_lossy().ends_with(".egg-info")
        {
            continue;
        }
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(&name));
        } else {
            std::fs::copy(e.path(), to.join(&name)).unwrap();
        }
    }
}
