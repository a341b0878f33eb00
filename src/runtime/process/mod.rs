//! The processes of a rig, each a library type under a thin main in `services/`.

pub mod control_loop;
pub mod crio_emu;
pub mod designer;
pub mod io;
pub mod logger;
pub mod runner;

pub use runner::{Flow, Plan, Side, Task, run};

#[cfg(test)]
mod tests {
    use super::control_loop::LoopArgs;
    use super::crio_emu::EmulatorArgs;
    use super::designer::DesignerArgs;
    use super::io::IoArgs;
    use super::logger::LoggerArgs;
    use crate::log::RunId;
    use crate::log::writer::UsedDir;
    use crate::runtime::shared::args::{RigArgs, ToArgs, from_args};
    use std::path::PathBuf;

    /// `a` written as a command line and parsed back as the process's main parses it.
    fn round_trip<A>(a: A) -> Vec<std::ffi::OsString>
    where
        A: ToArgs + clap::FromArgMatches + PartialEq + std::fmt::Debug,
    {
        let line = a.to_args().expect("a command line");
        let back: A = from_args(&line).unwrap_or_else(|e| panic!("{line:?}: {e}"));
        assert_eq!(back, a, "{line:?}");
        line
    }

    fn common() -> RigArgs {
        RigArgs {
            config: PathBuf::from("configs/sim.toml"),
            rig: Some("r1".into()),
        }
    }

    #[test]
    fn every_process_options_round_trip_through_their_command_line() {
        let io = IoArgs {
            common: common(),
            seconds: Some(0.125),
            lockstep: true,
            disturbance: Some("multisine".into()),
            record: Some("rec.csv".into()),
            latency_dir: Some("run dir/with space".into()),
            crio_address: Some("127.0.0.1:0".into()),
        };
        let line = round_trip(io);
        assert_eq!(line[0], "configs/sim.toml", "the rig file first");
        assert!(line.iter().any(|a| a == "--lockstep"));
        round_trip(IoArgs {
            common: common(),
            ..IoArgs::default()
        });
        round_trip(LoopArgs {
            common: common(),
            params: Some("p.toml".into()),
            active_file: Some("a.toml".into()),
            lockstep: false,
            latency_dir: Some("d".into()),
        });
        let mut logger = LoggerArgs::new(common(), "logs".into());
        round_trip(logger.clone());
        logger.run_id = Some(RunId::new());
        logger.on_used_log_dir = UsedDir::New;
        (logger.rotate_mb, logger.rotate_s) = (3, 1.5e-3);
        (logger.chunk_rows, logger.poll_ms) = (7, 1000);
        logger.start_params = Some("start.toml".into());
        round_trip(logger);
        round_trip(DesignerArgs {
            common: common(),
            state_dir: Some("state".into()),
        });
        let mut emu: EmulatorArgs = from_args::<EmulatorArgs>(&[]).unwrap();
        let line = round_trip(emu.clone());
        // defaults are left out: the rig file's own emulator options follow without a clash
        assert!(line.is_empty(), "{line:?}");
        emu.rig = Some("r1".into());
        emu.beam = Some("beam.toml".into());
        (emu.drop, emu.delay_us, emu.seed) = (0.25, 10, 7);
        (emu.disconnect_at, emu.fault_at, emu.seq_jump_at) = (Some(1), Some(2), Some(3));
        (emu.rate_hz, emu.swap_inputs) = (Some(5000.0), Some("3,4".into()));
        (emu.accept_any, emu.extra_input, emu.silent_after_start) = (true, true, true);
        (emu.reject_after, emu.cpu, emu.priority) = (Some(2), Some(1), 60);
        round_trip(emu);
    }

    #[test]
    fn a_value_the_parser_refuses_is_refused_on_the_way_back() {
        // the supervisor writes only what the process accepts: a NaN has no command line
        let io = IoArgs {
            common: common(),
            seconds: Some(f64::NAN),
            ..IoArgs::default()
        };
        let line = io.to_args().unwrap();
        let back: IoArgs = from_args(&line).unwrap();
        assert_ne!(back.seconds.map(f64::is_nan), Some(true));
        let bad = LoggerArgs {
            rotate_mb: 0,
            ..LoggerArgs::new(common(), "logs".into())
        };
        assert!(from_args::<LoggerArgs>(&bad.to_args().unwrap()).is_err());
    }
}
