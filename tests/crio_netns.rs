//! The cRIO link over a real network hop: the emulated box runs in its own network namespace
//! behind a veth pair, with random loss both ways (nftables in that namespace, counted) and
//! 200 µs of delay (`tc netem` where the kernel has it, else the box delays its frames), and io
//! reaches it by address like a real box (`emulator = false`). Lockstep, so the outcome is
//! exact: every frame the wire drops towards io is a gap in the log, nothing else is. Needs
//! root, iproute2 and nftables; otherwise skipped with a message. Cleans up after itself.

mod common;

use common::{Reap, bin, rig_pids};
use modalrt::model::config::DEFAULT_BEAM_TOML;
use std::process::{Command, Stdio};

/// A namespace `mrt<pid>` holding one end of a veth pair; deleted (with the pair) on drop.
struct Hop {
    ns: String,
    host_if: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Runs `prog args` in the namespace `ns`.
fn in_ns(ns: &str, prog: &str, args: &[&str]) -> Result<String, String> {
    let out = Command::new("ip")
        .args(["netns", "exec", ns, prog])
        .args(args)
        .output()
        .map_err(|e| format!("{prog}: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "{prog} {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// The nftables ruleset of the box's namespace: `loss_permille` of the UDP datagrams dropped
/// in each direction, counted.
const LOSS_RULES: &str = "table inet hop {
  counter to_io {}
  counter to_box {}
  chain out { type filter hook output priority 0; meta l4proto udp numgen random mod 1000 < LOSS counter name to_io drop; }
  chain in { type filter hook input priority 0; meta l4proto udp numgen random mod 1000 < LOSS counter name to_box drop; }
}";

impl Hop {
    /// 10.213.(pid % 250).1 on the host, .2 in the namespace; random loss (nftables, in the
    /// namespace only) and, where the kernel has netem, `delay_us` on both ends. Returns the
    /// box's address and whether netem delays.
    fn new(loss_permille: u32, delay_us: u32) -> Result<(Hop, String, bool), String> {
        let id = std::process::id();
        let hop = Hop {
            ns: format!("mrt{id}"),
            host_if: format!("mrta{id}"),
        };
        let peer = format!("mrtb{id}");
        let net = format!("10.213.{}", id % 250);
        ip(&["netns", "add", &hop.ns])?;
        ip(&[
            "link",
            "add",
            &hop.host_if,
            "type",
            "veth",
            "peer",
            "name",
            &peer,
        ])?;
        ip(&["link", "set", &peer, "netns", &hop.ns])?;
        ip(&["addr", "add", &format!("{net}.1/30"), "dev", &hop.host_if])?;
        ip(&["link", "set", &hop.host_if, "up"])?;
        let ns = hop.ns.clone();
        in_ns(
            &ns,
            "ip",
            &["addr", "add", &format!("{net}.2/30"), "dev", &peer],
        )?;
        in_ns(&ns, "ip", &["link", "set", &peer, "up"])?;
        in_ns(&ns, "ip", &["link", "set", "lo", "up"])?;
        let rules = LOSS_RULES.replace("LOSS", &loss_permille.to_string());
        let file = std::env::temp_dir().join(format!("mrt-hop-{id}.nft"));
        std::fs::write(&file, rules).map_err(|e| e.to_string())?;
        let loaded = in_ns(&ns, "nft", &["-f", file.to_str().unwrap()]);
        let _ = std::fs::remove_file(&file);
        loaded?;
        let d = format!("{delay_us}us");
        let netem = |dev: &str, in_box: bool| {
            let a = ["qdisc", "add", "dev", dev, "root", "netem", "delay", &d];
            if in_box {
                in_ns(&ns, "tc", &a).is_ok()
            } else {
                Command::new("tc")
                    .args(a)
                    .status()
                    .is_ok_and(|s| s.success())
            }
        };
        let delayed = netem(&hop.host_if, false) && netem(&peer, true);
        Ok((hop, format!("{net}.2"), delayed))
    }

    /// The datagrams dropped so far (to io, to the box).
    fn dropped(&self) -> (u64, u64) {
        let count = |name: &str| {
            in_ns(&self.ns, "nft", &["list", "counter", "inet", "hop", name])
                .ok()
                .and_then(|t| {
                    let (_, rest) = t.split_once("packets ")?;
                    rest.split_whitespace().next()?.parse().ok()
                })
                .unwrap_or(u64::MAX)
        };
        (count("to_io"), count("to_box"))
    }
}

impl Drop for Hop {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", &self.host_if]);
        let _ = ip(&["netns", "del", &self.ns]);
    }
}

#[test]
fn the_link_over_a_lossy_delayed_hop_accounts_for_every_lost_frame() {
    // SAFETY: geteuid has no preconditions
    if unsafe { libc::geteuid() } != 0 {
        common::skip("crio_netns", "network namespaces need root");
        return;
    }
    let (hop, box_ip, netem) = match Hop::new(10, 200) {
        Ok(h) => h,
        Err(e) => {
            common::skip("crio_netns", &format!("cannot build the hop ({e})"));
            return;
        }
    };
    // without netem in the kernel, the box delays its own frames instead
    let delay: &[&str] = if netem { &[] } else { &["--delay-us", "200"] };
    eprintln!(
        "hop to {box_ip}: 1 % loss each way, 200 µs delay by {}",
        if netem { "netem" } else { "the box" }
    );
    let dir = tempfile::tempdir().unwrap();
    let rig = format!("n{}-hop", std::process::id());
    let address = format!("{box_ip}:47800");
    let emu = Reap(
        Command::new("ip")
            .args(["netns", "exec", &hop.ns])
            .arg(bin("modalrt-crio-emu"))
            .args(["--listen", &address, "--lockstep-timeout-ms", "20"])
            .args(delay)
            .args(["--rig", &rig])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    std::fs::write(dir.path().join("beam.toml"), DEFAULT_BEAM_TOML).unwrap();
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        format!(
            "rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n[io]\n\
             backend = {{ kind = \"crio\", address = \"{address}\", emulator = false }}\n\
             lockstep_timeout_ms = 2000\n"
        ),
    )
    .unwrap();
    let log = dir.path().join("log");
    let up = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&cfg)
        .args(["--lockstep", "--seconds", "0.3", "--log-dir"])
        .arg(&log)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&up.stderr).into_owned();
    assert!(up.status.success(), "{err}");
    drop(emu); // SIGTERM, reaped
    assert!(rig_pids(&rig).is_empty());
    let v = modalrt::log::LogReader::open(&log).unwrap().verify();
    let gap_samples: u64 = v.gaps.iter().map(|g| g.1).sum();
    eprintln!(
        "over the hop: {} samples, {} gaps covering {gap_samples}",
        v.samples,
        v.gaps.len()
    );
    assert_eq!(v.samples, 3000, "io published its 3000 samples: {err}");
    // a frame lost before the first one io took shifts the log's start, not a gap
    let unseen_at_start = v.first_seq.unwrap();
    let lost = gap_samples + unseen_at_start;
    assert_eq!(v.samples + lost, v.last_seq.unwrap() + 1, "{v:?}");
    // io's own count of frames lost on the wire is the log's gaps, one by one
    let io_line = err
        .lines()
        .find(|l| l.starts_with("modalrt-io: cRIO link: 1 sessions"))
        .unwrap_or_else(|| panic!("no link summary: {err}"));
    assert!(
        io_line.contains(&format!("3000 samples, {lost} lost, 0 skipped")),
        "{io_line}"
    );
    assert!(io_line.contains("0 malformed"), "{io_line}");
    // what the wire dropped towards io is what io lost (the box may send a few more after
    // io's last sample, into the drop rule, before it sees the connection close)
    let (to_io, to_box) = hop.dropped();
    eprintln!("the hop dropped {to_io} frames to io and {to_box} to the box");
    assert!(
        lost >= 5 && to_box >= 5,
        "1 % loss on 3000 frames loses some each way: {io_line}"
    );
    assert!(
        (lost..=lost + 3).contains(&to_io),
        "{to_io} dropped on the wire vs {lost} lost"
    );
}
