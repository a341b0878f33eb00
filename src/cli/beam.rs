//! `modalrt beam …`

use super::ConfigArg;
use clap::Subcommand;
use modalrt::model::ModalModel;

#[derive(Debug, Subcommand)]
pub enum BeamCmd {
    /// Natural frequencies, damping and modal gains of the beam model.
    Modes {
        #[command(flatten)]
        config: ConfigArg,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: BeamCmd) -> Result<(), Box<dyn std::error::Error>> {
    match cmd {
        BeamCmd::Modes { config, json } => {
            let cfg = config.load()?;
            let m = ModalModel::from_config(&cfg)?;
            let f = m.frequencies_hz();
            // output gain of mode i on output o: displacement-type or acceleration-type
            let out_gain = |o: usize, i: usize| m.c_pos[(o, i)] + m.c_acc[(o, i)];
            if json {
                let v = serde_json::json!({
                    "frequencies_hz": f,
                    "damping": m.zeta,
                    "inputs": m.inputs.iter().map(|c| &c.name).collect::<Vec<_>>(),
                    "outputs": m.outputs.iter().map(|c| &c.name).collect::<Vec<_>>(),
                    "input_gains": (0..m.n_modes()).map(|i| m.b.row(i).iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>(),
                    "output_gains": (0..m.n_modes()).map(|i| (0..m.n_outputs()).map(|o| out_gain(o, i)).collect::<Vec<_>>()).collect::<Vec<_>>(),
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
                return Ok(());
            }
            println!(
                "Beam model: {} modes, {} inputs, {} outputs (mass-normalised modal gains)",
                m.n_modes(),
                m.n_inputs(),
                m.n_outputs()
            );
            print!("{:>4} {:>10} {:>7} |", "mode", "f [Hz]", "zeta");
            for c in &m.inputs {
                print!(" {:>10}", format!("b:{}", c.name));
            }
            print!(" |");
            for c in &m.outputs {
                print!(" {:>10}", format!("c:{}", c.name));
            }
            println!();
            for i in 0..m.n_modes() {
                print!("{:>4} {:>10.3} {:>7.4} |", i + 1, f[i], m.zeta[i]);
                for u in 0..m.n_inputs() {
                    print!(" {:>10.3e}", m.b[(i, u)]);
                }
                print!(" |");
                for o in 0..m.n_outputs() {
                    print!(" {:>10.3e}", out_gain(o, i));
                }
                println!();
            }
            Ok(())
        }
    }
}
