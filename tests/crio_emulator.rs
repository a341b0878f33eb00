//! The box emulator through the cRIO link protocol, driven by a minimal client built on the
//! codec: lockstep samples equal the in-process simulator's, quantised, bit for bit; every
//! dropped or corrupted frame is accounted for; a wrong layout is refused; a silent client
//! trips the box's watchdog. Loopback only; no timing is asserted.

use modalrt::crio::calibration::Calibration;
use modalrt::crio::control::{Control, Hello, channel_map, layout_hash};
use modalrt::crio::emulator::{self, EmulatorOptions, EmulatorReport, Faults, Offer};
use modalrt::crio::frame::{CommandFrame, MAX_FRAME, SampleFrame, status};
use modalrt::crio::session::SampleReceiver;
use modalrt::crio::watchdog::WatchdogSpec;
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::model::{BeamConfig, Simulator};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::thread::JoinHandle;
use std::time::Duration;

fn beam() -> BeamConfig {
    BeamConfig::from_toml_str(DEFAULT_BEAM_TOML, "beam").unwrap()
}

fn options(faults: Faults) -> EmulatorOptions {
    EmulatorOptions {
        beam: beam(),
        ai: Calibration {
            bits: 16,
            ..Calibration::ai_12bit_10v()
        },
        ao: Calibration::ao_16bit_10v(),
        watchdog: WatchdogSpec::default(),
        lockstep_timeout: Duration::from_millis(20),
        faults,
        offer: Offer::default(),
        max_sessions: Some(1),
    }
}

fn start(opts: EmulatorOptions) -> (SocketAddr, JoinHandle<EmulatorReport>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let h = std::thread::spawn(move || {
        let stop = Arc::new(AtomicBool::new(false));
        emulator::run(l, &opts, &stop).unwrap()
    });
    (addr, h)
}

struct Client {
    tcp: TcpStream,
    udp: UdpSocket,
    session: u64,
}

/// HELLO → ACCEPT → START, or the box's answer if it is not ACCEPT.
fn connect(addr: SocketAddr, lockstep: bool, hash: u64) -> Result<Client, Control> {
    let mut tcp = TcpStream::connect(addr).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    udp.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    Control::Hello(Hello {
        protocol: 1,
        lockstep,
        rate_hz: 10_000,
        n_ai: 5,
        n_ao: 5,
        udp_port: udp.local_addr().unwrap().port(),
        layout_hash: hash,
        client: "test".into(),
    })
    .write(&mut tcp)
    .unwrap();
    match Control::read(&mut tcp).unwrap() {
        Control::Accept(a) => {
            udp.connect(("127.0.0.1", a.udp_port)).unwrap();
            Control::Start(a.session, lockstep).write(&mut tcp).unwrap();
            Ok(Client {
                tcp,
                udp,
                session: a.session,
            })
        }
        other => Err(other),
    }
}

fn thesis_hash() -> u64 {
    let o = options(Faults::default());
    layout_hash(&channel_map(4, &o.ai, &o.ao))
}

/// Answers every accepted sample with a zero command until the box goes quiet; returns the
/// frames taken and the receiver's counters.
fn serve(c: &Client) -> (Vec<SampleFrame>, SampleReceiver) {
    let mut r = SampleReceiver::new(c.session, 5, 10_000);
    let mut frames = Vec::new();
    let mut b = [0u8; MAX_FRAME];
    let mut out = [0u8; MAX_FRAME];
    let mut cmd = CommandFrame::new(c.session, 5);
    while let Ok(n) = c.udp.recv(&mut b) {
        if let (_, Some(f)) = r.receive(&b[..n]) {
            cmd.ack_seq = f.seq;
            let len = cmd.encode(&mut out);
            c.udp.send(&out[..len]).unwrap();
            cmd.seq += 1;
            frames.push(f);
        }
    }
    (frames, r)
}

#[test]
fn lockstep_samples_are_the_simulators_quantised_bit_for_bit() {
    const N: u64 = 3000;
    let (addr, box_) = start(options(Faults {
        disconnect_at: Some(N),
        ..Faults::default()
    }));
    let c = connect(addr, true, thesis_hash()).unwrap();
    let (frames, r) = serve(&c);
    let rep = box_.join().unwrap();
    assert_eq!(frames.len() as u64, N, "{:?}", r.stats);
    assert_eq!((rep.samples, rep.sessions, r.stats.lost), (N, 1, 0));
    // the same beam, seed and (zero) inputs in-process, quantised by the same calibration
    let mut b = beam();
    b.sim.adc_bits = 0;
    let mut sim = Simulator::from_config(&b).unwrap();
    let ai = options(Faults::default()).ai;
    let (u, mut y) = (vec![0.0; 5], vec![0.0; 5]);
    for f in &frames {
        sim.measure(&u, &mut y);
        sim.advance();
        let want: Vec<i16> = y.iter().map(|v| ai.to_counts(*v).0).collect();
        assert_eq!(&f.counts[..5], &want[..], "sample {}", f.seq);
        assert!(f.status & status::LOCKSTEP != 0 && f.status & status::WATCHDOG == 0);
        assert_eq!(f.applied_ack, if f.seq == 0 { u64::MAX } else { f.seq - 1 });
    }
    assert!(
        frames.iter().any(|f| f.counts[4] != 0),
        "the accelerometer sees the noise"
    );
}

#[test]
fn every_dropped_or_corrupted_frame_is_accounted_for() {
    const N: u64 = 4000;
    let faults = Faults {
        drop: 0.01,
        corrupt: 0.01,
        duplicate: 0.01,
        reorder: 0.01,
        seed: 7,
        disconnect_at: Some(N),
        ..Faults::default()
    };
    let (addr, box_) = start(options(faults));
    let c = connect(addr, true, thesis_hash()).unwrap();
    let (frames, r) = serve(&c);
    let rep = box_.join().unwrap();
    let s = r.stats;
    let last = frames.last().unwrap().seq;
    assert_eq!(
        s.accepted + s.lost,
        last + 1,
        "taken + lost = the seq range seen: {s:?}"
    );
    assert_eq!(
        s.bad_crc, rep.corrupted,
        "every corrupted frame is caught by its CRC"
    );
    assert!(rep.dropped > 10 && rep.corrupted > 10, "{rep:?}");
    // what never arrived or failed its CRC is exactly what the box dropped or corrupted
    // (frames after the last one seen cannot be counted by the client)
    let unseen_at_end = N - 1 - last;
    assert_eq!(
        s.lost + unseen_at_end,
        rep.dropped + rep.corrupted + s.stale,
        "{s:?} {rep:?}"
    );
    assert!(
        s.duplicate > 10 && s.stale > 10,
        "duplicates and reordering are seen: {s:?}"
    );
}

#[test]
fn a_wrong_layout_is_rejected_with_its_reason() {
    let (addr2, box2) = start(options(Faults::default()));
    match connect(addr2, true, thesis_hash() ^ 1) {
        Err(Control::Reject(code, why)) => {
            assert!(code == 3 && why.contains("layout"), "{code} {why}")
        }
        other => panic!("{:?}", other.map(|_| ())),
    }
    // the box serves the next client
    let c = connect(addr2, true, thesis_hash()).unwrap();
    drop(c);
    let rep = box2.join().unwrap();
    assert_eq!((rep.rejected, rep.sessions), (1, 1));
}

#[test]
fn a_silent_client_trips_the_boxs_watchdog() {
    let (addr, box_) = start(options(Faults {
        disconnect_at: Some(200),
        ..Faults::default()
    }));
    let mut c = connect(addr, false, thesis_hash()).unwrap();
    // never answer: after 20 ticks the box ramps to zero, flags every frame and reports it
    let mut b = [0u8; MAX_FRAME];
    let mut r = SampleReceiver::new(c.session, 5, 10_000);
    let mut flagged = 0;
    while let Ok(n) = c.udp.recv(&mut b) {
        if let (_, Some(f)) = r.receive(&b[..n]) {
            flagged += (f.status & status::WATCHDOG != 0) as u32;
        }
    }
    match Control::read(&mut c.tcp).unwrap() {
        Control::Fault(s, code, seq, text) => {
            assert_eq!((s, code), (c.session, 1));
            assert_eq!(
                seq, 20,
                "the 20th tick without an answer (sample 0 needs none)"
            );
            assert!(text.contains("watchdog"));
        }
        other => panic!("{other:?}"),
    }
    assert!(flagged >= 150, "{flagged}");
    assert_eq!(box_.join().unwrap().trips, 1);
}

/// A box serving up to `sessions` sessions on a free port, with `offer`.
fn start_offering(
    offer: Offer,
    sessions: u32,
    samples: u64,
) -> (SocketAddr, JoinHandle<EmulatorReport>) {
    let mut o = options(Faults {
        disconnect_at: Some(samples),
        ..Faults::default()
    });
    o.offer = offer;
    o.max_sessions = Some(sessions);
    start(o)
}

#[test]
fn a_client_that_resets_after_hello_or_drips_its_hello_never_ends_the_box() {
    use std::io::Write;
    let (addr, box_) = start_offering(Offer::default(), 1, 500);
    // HELLO, then a TCP reset (SO_LINGER 0) before the box can answer
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut tcp = TcpStream::connect(addr).unwrap();
    let hello = Control::Hello(Hello {
        protocol: 1,
        lockstep: true,
        rate_hz: 10_000,
        n_ai: 5,
        n_ao: 5,
        udp_port: udp.local_addr().unwrap().port(),
        layout_hash: thesis_hash(),
        client: "reset".into(),
    });
    tcp.write_all(&hello.encode()).unwrap();
    socket_linger_zero(&tcp);
    drop(tcp);
    // one byte every 300 ms: the box drops it after its 2 s HELLO deadline
    let mut drip = TcpStream::connect(addr).unwrap();
    let bytes = hello.encode();
    let t = std::thread::spawn(move || {
        for b in bytes.iter().take(12) {
            if drip.write_all(&[*b]).is_err() {
                return true; // closed by the box
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        false
    });
    // the next honest client gets its session
    let c = connect(addr, true, thesis_hash()).expect("a session after the hostile clients");
    let (frames, _) = serve(&c);
    assert_eq!(frames.len(), 500);
    assert!(t.join().unwrap(), "the dripping client was cut off");
    let rep = box_.join().unwrap();
    assert_eq!(rep.sessions, 1);
    assert!(rep.dropped_connections >= 2, "{rep:?}");
}

fn socket_linger_zero(tcp: &TcpStream) {
    use std::os::fd::AsRawFd;
    let l = libc::linger {
        l_onoff: 1,
        l_linger: 0,
    };
    // SAFETY: setsockopt on a live socket with a valid linger struct.
    unsafe {
        libc::setsockopt(
            tcp.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_LINGER,
            (&l as *const libc::linger).cast(),
            std::mem::size_of::<libc::linger>() as libc::socklen_t,
        );
    }
}

#[test]
fn a_second_client_during_a_session_is_refused_as_busy_and_a_stray_byte_stalls_nothing() {
    use std::io::Write;
    let (addr, box_) = start_offering(Offer::default(), 1, 3000);
    let mut c = connect(addr, true, thesis_hash()).unwrap();
    // the first byte of a control message: the box must wait for the rest without blocking
    c.tcp.write_all(b"M").unwrap();
    let second = std::thread::spawn(move || connect(addr, true, thesis_hash()).err());
    let (frames, r) = serve(&c);
    assert_eq!(
        frames.len(),
        3000,
        "the session ran to its end past two looks at its connection: {:?}",
        r.stats
    );
    match second.join().unwrap() {
        Some(Control::Reject(4, why)) => assert!(why.contains("busy"), "{why}"),
        other => panic!("the second client got {other:?}"),
    }
    let rep = box_.join().unwrap();
    assert_eq!((rep.sessions, rep.busy), (1, 1));
}
