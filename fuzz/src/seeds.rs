//! Writes the seed corpora of the fuzz targets (`corpus/<target>/`) from modalrt's own
//! encoders and files: sample and command frames of several sizes, every control message, the
//! model FRD as CSV and UFF-58 (and the pyuff fixtures), the beam and rig files of `configs/`,
//! parameter sets designed from the model, and small logs with rows, a gap and an event.

use modalrt::crio::calibration::Calibration;
use modalrt::crio::control::{Accept, Control, Hello, channel_map};
use modalrt::crio::frame::{CommandFrame, MAX_FRAME, SampleFrame};
use modalrt::design::DesignOptions;
use modalrt::frf::{Frd, csv_io, frd::grid, uff58};
use modalrt::log::writer::RunInfo;
use modalrt::log::{LogWriter, Rotation, Row};
use modalrt::model::config::BeamConfig;
use modalrt::model::modal::ModalModel;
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
    frds(&root);
    tomls(&root);
    params(&root);
    logs(&root);
    println!("seeds in {}", root.display());
}

fn model_frd(step_hz: f64) -> Frd {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).expect("model");
    Frd::from_model(&model, grid(5.0, 500.0, step_hz)).expect("model FRD")
}

fn frds(root: &Path) {
    let project = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for (i, step) in [250.0, 40.0].into_iter().enumerate() {
        let frd = model_frd(step);
        let with_c = frd.clone().with_coherence(vec![0.95; frd.len() * frd.ny() * frd.nu()]);
        let with_c = with_c.expect("coherence");
        put_raw(&root.join("frd_csv"), &format!("model{i}"), csv_io::to_string(&frd).as_bytes());
        let name = format!("coherence{i}");
        put_raw(&root.join("frd_csv"), &name, csv_io::to_string(&with_c).as_bytes());
        put_raw(&root.join("uff58"), &format!("model{i}"), uff58::to_string(&frd).as_bytes());
    }
    for f in ["pyuff_even.uff", "pyuff_uneven.uff"] {
        let b = std::fs::read(project.join("tests/data").join(f)).expect("fixture");
        put_raw(&root.join("uff58"), f, &b);
    }
}

fn tomls(root: &Path) {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let beam = std::fs::read_to_string(configs.join("beam.toml")).expect("beam.toml");
    put_raw(&root.join("beam_toml"), "beam", beam.as_bytes());
    let coarse = beam.replacen("elements = ", "elements = 12 # ", 1);
    put_raw(&root.join("beam_toml"), "coarse", coarse.as_bytes());
    for f in ["sim.toml", "crio.toml"] {
        let b = std::fs::read(configs.join(f)).expect("rig file");
        put_raw(&root.join("rig_toml"), f, &b);
    }
}

fn params(root: &Path) {
    let frd = model_frd(0.5);
    for (name, targets) in [("mode3", vec![2]), ("modes23", vec![1, 2])] {
        let opts = DesignOptions {
            targets,
            ..Default::default()
        };
        let out = modalrt::design::design(&frd, &opts).expect("design");
        let mut b = out.params.to_toml().expect("a designed set as TOML").into_bytes();
        b.push(0); // sensor bytes follow the set
        b.extend((0..=255u8).step_by(7));
        put_raw(&root.join("param_set"), name, &b);
    }
}

fn logs(root: &Path) {
    let dir = std::env::temp_dir().join(format!("modalrt-seeds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = RunInfo::new("seed", 10_000.0);
    let (mut w, _) = LogWriter::open(&dir, run, Rotation::default()).expect("log");
    let rows: Vec<Row> = (0..6u64)
        .map(|k| Row {
            seq: k,
            t_sample_ns: k * 100_000,
            flags: 0,
            has_command: k % 2 == 0,
            param_version: 1,
            t_cmd_rx_ns: k,
            t_cmd_tx_ns: k + 1,
            act: vec![0.1 * k as f64; 4],
            stack: 0.5,
            sensors: vec![-0.2; 4],
            acc: 1.0,
            modal_y: if k < 3 { vec![] } else { vec![0.3] },
            modal_u: if k < 3 { vec![] } else { vec![-0.3] },
            commands: true,
            loop_cycle: k,
            cmd: vec![0.2 * k as f64; 4],
            exc: vec![0.0; 4],
            kernel: None,
        })
        .collect();
    w.write_rows(&rows).expect("rows");
    w.write_gap(6, 10).expect("gap");
    w.write_event(16, "params: v1 active").expect("event");
    w.close().expect("close");
    let b = std::fs::read(w.current_path()).expect("log file");
    put_raw(&root.join("log_file"), "small", &b);
    let _ = std::fs::remove_dir_all(&dir);
}

fn put_raw(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).expect("corpus directory");
    std::fs::write(dir.join(name), bytes).expect("seed file");
}
