//! Designer benchmarks: all four targets from a 5 × 5, 20 000-point FRD.
//!
//! `cargo run --release -p modalrt-bench --bin bench-design [-- --json]`

use modalrt::design::shapes::ShapeMethod;
use modalrt::design::{DesignOptions, design};
use modalrt::frf::{Frd, frd::grid};
use modalrt::model::{BeamConfig, ModalModel, SimConfig, Simulator};
use modalrt_bench::{machine, time};
use serde_json::json;
use std::hint::black_box;

fn main() {
    let json_out = std::env::args().any(|a| a == "--json");
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).expect("rig");
    let sim = Simulator::new(&model, &SimConfig::ideal(10_000.0)).expect("sim");
    let freqs = grid(1.0, 1000.95, 0.05);
    assert_eq!(freqs.len(), 20_000);
    let frd = Frd::from_simulator(&sim, &model, freqs).expect("frd");
    let modes = model.frequencies_hz()[..4].to_vec();
    // one design call with four targets (four parallel modal channels), as `--target` × 4
    let run = |method: ShapeMethod, perf: Option<(usize, usize)>| {
        let o = DesignOptions {
            modes_hz: Some(modes.clone()),
            targets: vec![0, 1, 2, 3],
            method,
            perf,
            ..Default::default()
        };
        black_box(design(&frd, &o).expect("design"));
    };
    let svd = time(21, 1, || run(ShapeMethod::Svd, None));
    let thesis = time(5, 1, || run(ShapeMethod::Thesis { seed: 1 }, None));
    let predicted = time(5, 1, || run(ShapeMethod::Svd, Some((4, 4))));
    let r = json!({
        "machine": machine::describe(),
        "four_targets_svd": svd,
        "four_targets_thesis": thesis,
        "four_targets_svd_with_prediction": predicted,
    });
    if json_out {
        println!("{}", serde_json::to_string_pretty(&r).expect("json"));
        return;
    }
    println!("machine: {}", r["machine"]);
    println!(
        "4 targets, svd (blend + PPF + isolation report): median {:.2} ms (goal ≤ 5 ms)",
        svd.median_ns / 1e6
    );
    println!(
        "4 targets, thesis (seeded multi-start Nelder–Mead): median {:.2} ms",
        thesis.median_ns / 1e6
    );
    println!(
        "4 targets, svd + closed-loop prediction on 20 000 points: median {:.2} ms",
        predicted.median_ns / 1e6
    );
}
