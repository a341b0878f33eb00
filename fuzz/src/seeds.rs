//! Writes the seed corpora of the fuzz targets from modalrt's own encoders: valid sample and
//! command frames of several sizes and every control message (`corpus/<target>/`).

use modalrt::crio::calibration::Calibration;
use modalrt::crio::control::{Accept, Control, Hello, channel_map};
use modalrt::crio::frame::{CommandFrame, MAX_FRAME, SampleFrame};
use std::path::Path;

fn put(dir: &Path, name: &str, sel: u8, bytes: &[u8]) {
    std::fs::create_dir_all(dir).expect("corpus directory");
    let mut v = vec![sel];
    v.extend_from_slice(bytes);
    std::fs::write(dir.join(name), v).expect("seed file");
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    let frames = root.join("crio_frame");
    let mut b = [0u8; MAX_FRAME];
    for n in [1usize, 5, 9, 64] {
        let mut f = SampleFrame::new(7, n);
        f.seq = 42;
        f.reply_ns = 61_000;
        f.applied_ack = 41;
        f.counts[..n]
            .iter_mut()
            .enumerate()
            .for_each(|(i, c)| *c = i as i16 * 300 - 900);
        let len = f.encode(&mut b);
        put(&frames, &format!("sample{n}"), n as u8, &b[..len]);
        let mut c = CommandFrame::new(7, n);
        c.ack_seq = 42;
        let len = c.encode(&mut b);
        put(&frames, &format!("command{n}"), n as u8, &b[..len]);
    }
    let ctl = root.join("crio_control");
    let ai = Calibration::ai_12bit_10v();
    let ao = Calibration::ao_16bit_10v();
    let msgs = [
        Control::Hello(Hello {
            protocol: 1,
            lockstep: true,
            rate_hz: 10_000,
            n_ai: 5,
            n_ao: 5,
            udp_port: 40_000,
            layout_hash: 0x1234_5678_9abc_def0,
            client: "modalrt-io seed".into(),
        }),
        Control::Accept(Accept {
            session: 9,
            box_time_ns: 1,
            rate_hz: 10_000,
            udp_port: 40_001,
            watchdog_consecutive: 20,
            watchdog_late_permille: 50,
            watchdog_ramp: 50,
            watchdog_window: 1000,
            late_after_ns: 100_000,
            channels: channel_map(4, &ai, &ao),
        }),
        Control::Reject(3, "layout differs".into()),
        Control::Start(9, true),
        Control::Stop(9),
        Control::Fault(9, 1, 20, "watchdog".into()),
    ];
    for (i, m) in msgs.iter().enumerate() {
        let mut w = Vec::new();
        m.write(&mut w).expect("write");
        put(&ctl, &format!("msg{i}"), 0, &w);
    }
    println!("seeds in {}", root.display());
}
