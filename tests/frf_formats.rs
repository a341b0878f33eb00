//! FRD file formats: round trips, pyuff interchange and every malformed-file error.

use modalrt::frf::{self, Channel, Frd, ReadError, csv_io, frd::grid, uff58};
use modalrt::model::{BeamConfig, ModalModel};
use num_complex::Complex64;
use std::path::Path;

fn model_frd(freqs: Vec<f64>) -> Frd {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).unwrap();
    Frd::from_model(&model, freqs).unwrap()
}

fn max_rel_diff(a: &Frd, b: &Frd) -> f64 {
    let mut worst: f64 = 0.0;
    for k in 0..a.len() {
        for i in 0..a.ny() {
            for j in 0..a.nu() {
                let (x, y) = (a.get(k, i, j), b.get(k, i, j));
                worst = worst.max((x - y).norm() / y.norm().max(1e-300));
            }
        }
    }
    worst
}

#[test]
fn csv_round_trip_is_lossless_with_names_units_and_coherence() {
    let frd = model_frd(grid(1.0, 1000.0, 0.37));
    let n = frd.len() * frd.ny() * frd.nu();
    let coh: Vec<f64> = (0..n).map(|k| (k as f64 * 0.001).sin().abs()).collect();
    let frd = frd.with_coherence(coh).unwrap();
    let text = csv_io::to_string(&frd);
    assert!(
        text.lines()
            .nth(3)
            .unwrap()
            .starts_with("freq_hz,G1_1_re,G1_1_im,G1_2_re,")
    );
    let back = csv_io::parse(&text, "x.csv").unwrap();
    assert_eq!(back, frd, "bit-exact round trip");
    assert_eq!(back.outputs()[4], Channel::new("acc", "V"));
    assert_eq!(back.inputs()[4].name, "stack");
}

#[test]
fn uff_round_trip_even_and_uneven_abscissa() {
    // even: 1 + 0.05 k is exact in the E13.5 header fields
    let even = model_frd(grid(1.0, 600.0, 0.05));
    let text = uff58::to_string(&even);
    assert!(
        text.lines()
            .nth(8)
            .unwrap()
            .contains("         1  1.00000e+00  5.00000e-02")
    );
    let back = uff58::parse(&text, "x.uff").unwrap();
    assert_eq!(back.freqs_hz().len(), even.len());
    assert!(
        back.freqs_hz()
            .iter()
            .zip(even.freqs_hz())
            .all(|(a, b)| (a - b).abs() < 1e-9)
    );
    assert!(
        max_rel_diff(&back, &even) < 1e-10,
        "E20.11 carries 12 digits"
    );
    assert_eq!(back.outputs(), even.outputs());
    assert_eq!(back.inputs(), even.inputs());
    // uneven (log-spaced): abscissa per point at E13.5
    let freqs: Vec<f64> = (0..300).map(|k| 10f64.powf(k as f64 / 100.0)).collect();
    let uneven = model_frd(freqs);
    let text = uff58::to_string(&uneven);
    assert!(
        text.lines()
            .nth(8)
            .unwrap()
            .contains("         0  0.00000e+00")
    );
    let back = uff58::parse(&text, "x.uff").unwrap();
    for (a, b) in back.freqs_hz().iter().zip(uneven.freqs_hz()) {
        assert!((a / b - 1.0).abs() < 1e-5, "{a} vs {b}");
    }
    assert!(max_rel_diff(&back, &uneven) < 1e-10);
}

#[test]
fn reads_files_written_by_pyuff() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    for (name, n) in [("pyuff_even.uff", 19), ("pyuff_uneven.uff", 25)] {
        let frd = frf::read(&dir.join(name)).unwrap();
        assert_eq!((frd.len(), frd.ny(), frd.nu()), (n, 2, 3), "{name}");
        assert_eq!(frd.outputs()[1], Channel::new("y2", "V"));
        assert_eq!(frd.inputs()[2], Channel::new("u3", "N"));
        // data = (i + j·1j) x / (1 + j x), response node i, reference node j; the uneven file
        // stores x at E13.5, so the data were computed from the unrounded x
        let tol = if name.contains("uneven") { 2e-5 } else { 1e-9 };
        for k in 0..n {
            let x = frd.freqs_hz()[k];
            for i in 0..2 {
                for j in 0..3 {
                    let want =
                        Complex64::new((i + 1) as f64, (j + 1) as f64) * x / Complex64::new(1.0, x);
                    let got = frd.get(k, i, j);
                    assert!(
                        (got - want).norm() < tol * want.norm(),
                        "{name} k {k} ({i},{j})"
                    );
                }
            }
        }
    }
}

fn csv_err(text: &str) -> String {
    match csv_io::parse(text, "bad.csv") {
        Err(e @ ReadError::Parse { .. }) => e.to_string(),
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn malformed_csv_files_name_file_and_line() {
    let good = "freq_hz,G1_1_re,G1_1_im\n1,0.5,0.1\n2,0.4,0.2\n";
    assert!(csv_io::parse(good, "ok.csv").is_ok());
    let cases = [
        (
            "freq_hz,G1_1_re,G1_1_im\n1,0.5,0.1\n2,0.4\n",
            "bad.csv:3:",
            "2 fields",
        ),
        ("freq_hz,G1_1_re,G1_1_im\n1,0.5,NaN\n", "bad.csv:2:", "NaN"),
        (
            "freq_hz,G1_1_re,G1_1_im\n1,0.5,inf\n",
            "bad.csv:2:",
            "not allowed",
        ),
        (
            "freq_hz,G1_1_re,G1_1_im\n2,0.5,0.1\n1,0.4,0.2\n",
            "bad.csv:3:",
            "strictly increasing",
        ),
        (
            "freq_hz,G1_1_re,G1_1_im\n1,0.5,0.1\n1,0.4,0.2\n",
            "bad.csv:3:",
            "strictly increasing",
        ),
        (
            "freq_hz,G1_1_re,G1_1_im,G2_2_re,G2_2_im\n1,1,1,1,1\n",
            "bad.csv:1:",
            "missing pair G1_2",
        ),
        (
            "freq_hz,G1_1_re\n1,0.5\n",
            "bad.csv:1:",
            "missing pair G1_1",
        ),
        (
            "freq_hz,G1_1_re,G1_1_im,volts\n1,1,1,1\n",
            "bad.csv:1:",
            "unknown column 'volts'",
        ),
        (
            "freq_hz,G1_1_re,G1_1_im\n1,abc,0.1\n",
            "bad.csv:2:",
            "'abc' is not a number",
        ),
        ("freq_hz,G1_1_re,G1_1_im\n", "bad.csv:1:", "no data rows"),
        (
            "# outputs: a [V]; b [V]\nfreq_hz,G1_1_re,G1_1_im\n1,1,1\n",
            "bad.csv",
            "names 2 channels",
        ),
        ("", "bad.csv: ", "no header"),
    ];
    for (text, loc, what) in cases {
        let e = csv_err(text);
        assert!(
            e.starts_with(loc) && e.contains(what),
            "got '{e}', want '{loc}…{what}'"
        );
    }
}

fn uff_err(text: &str) -> String {
    uff58::parse(text, "bad.uff").unwrap_err().to_string()
}

#[test]
fn malformed_uff_files_name_file_and_line() {
    let frd = Frd::new(
        vec![1.0, 2.0, 3.0],
        vec![Channel::new("y1", "V"), Channel::new("y2", "V")],
        vec![Channel::new("u1", "V")],
        (0..6)
            .map(|k| Complex64::new(k as f64 + 1.0, -0.5))
            .collect(),
    )
    .unwrap();
    let good = uff58::to_string(&frd);
    assert_eq!(uff58::parse(&good, "ok.uff").unwrap(), frd);
    let lines: Vec<&str> = good.lines().collect();
    // the first record spans lines 1..=16: delimiter, type, 11 header records, 2 data lines
    // (3 complex points = 6 values at 4 per line), delimiter
    let truncated = lines[..13].join("\n");
    assert!(
        uff_err(&truncated).contains("not closed"),
        "{}",
        uff_err(&truncated)
    );
    let short_data = good.replacen(lines[13], "   1.00000000000e+00", 1);
    let e = uff_err(&short_data);
    assert!(e.contains("bad.uff:") && e.contains("found"), "{e}");
    let nan = good.replacen("-5.00000000000e-01", "                 NaN", 1);
    assert!(uff_err(&nan).contains("NaN"), "{}", uff_err(&nan));
    let only_first: String = lines[..16].join("\n");
    // a real gap: drop the last (output 2, input 2) record of a 2 × 2 file
    let frd22 = Frd::new(
        vec![1.0, 2.0],
        vec![Channel::new("y1", ""), Channel::new("y2", "")],
        vec![Channel::new("u1", ""), Channel::new("u2", "")],
        (0..8).map(|k| Complex64::new(k as f64, 1.0)).collect(),
    )
    .unwrap();
    let t22 = uff58::to_string(&frd22);
    let recs: Vec<&str> = t22.split_inclusive("    -1\n").collect();
    // split_inclusive yields (start delimiter, body + end delimiter) per record
    let without_last: String = recs[..recs.len() - 2].concat();
    let e = uff_err(&without_last);
    assert!(e.contains("missing pair"), "{e}");
    let dup: String = format!("{}{}", t22, recs[..2].concat());
    assert!(uff_err(&dup).contains("duplicate"), "{}", uff_err(&dup));
    let not_frf = only_first.replacen("    4         1", "    1         1", 1);
    assert!(
        uff_err(&not_frf).contains("not a frequency response"),
        "{}",
        uff_err(&not_frf)
    );
    let bin = good.replacen("    58", "    58b", 1);
    assert!(uff_err(&bin).contains("58b"));
    // a 58b file as bytes (pyuff binary=1: an ASCII header, then raw doubles) and stray
    // non-UTF-8 bytes: read per line, never "stream did not contain valid UTF-8"
    let dir = tempfile::tempdir().unwrap();
    let mut raw = good.replacen("    58", "    58b", 1).into_bytes();
    raw.extend_from_slice(&[0xff, 0xfe, 0x00, 0x9c, b'\n']);
    let f = dir.path().join("binary.uff");
    std::fs::write(&f, &raw).unwrap();
    let e = frf::read(&f).unwrap_err().to_string();
    assert!(e.contains("58b") && e.contains("binary.uff"), "{e}");
    let latin1 = good.replace("y1", "y\u{0}");
    // µ in Latin-1 (one byte 0xB5), not UTF-8
    let bytes: Vec<u8> = latin1
        .bytes()
        .map(|b| if b == 0 { 0xb5 } else { b })
        .collect();
    let f = dir.path().join("latin1.uff");
    std::fs::write(&f, &bytes).unwrap();
    let frd = frf::read(&f).unwrap();
    assert_eq!(
        frd.outputs()[0].name,
        "y\u{b5}",
        "the Latin-1 byte decodes as µ"
    );
    assert!(uff_err("    -1\n   151\nheader\n    -1\n").contains("no dataset 58"));
    let e = frf::read(Path::new("/tmp/does-not-exist.uff"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/tmp/does-not-exist.uff"), "{e}");
    let e = frf::read(Path::new("x.mat")).unwrap_err().to_string();
    assert!(e.contains("unknown FRD format"));
}

#[test]
fn frd_construction_rejects_bad_data() {
    let ch = |n: &str| vec![Channel::new(n, "")];
    let c = Complex64::new(1.0, 0.0);
    assert!(Frd::new(vec![1.0, 2.0], ch("y"), ch("u"), vec![c]).is_err());
    assert!(Frd::new(vec![2.0, 1.0], ch("y"), ch("u"), vec![c, c]).is_err());
    assert!(Frd::new(vec![-1.0, 1.0], ch("y"), ch("u"), vec![c, c]).is_err());
    assert!(
        Frd::new(
            vec![1.0, 2.0],
            ch("y"),
            ch("u"),
            vec![c, Complex64::new(f64::NAN, 0.0)]
        )
        .is_err()
    );
    let f = Frd::new(vec![1.0, 2.0, 3.0], ch("y"), ch("u"), vec![c, c, c]).unwrap();
    assert_eq!(f.nearest(2.4), 1);
    assert_eq!(f.nearest(2.6), 2);
    assert_eq!(f.nearest(-5.0), 0);
    assert!(f.select(&[1], &[0]).is_err());
}

#[test]
fn sizes_claimed_by_a_header_are_checked_before_anything_is_allocated() {
    // a CSV column index that would make a 10¹²-entry matrix (the 16 TB allocation) or
    // overflow an index
    for idx in ["1000000_1000000", "4294967296_1", "3037000500_3037000500"] {
        let text = format!("freq_hz,G{idx}_re,G{idx}_im\n1,0.5,0.1\n");
        let e = csv_err(&text);
        assert!(e.contains("bad.csv:1:") && e.contains("at most 64"), "{e}");
    }
    // a UFF-58 record announcing 10¹² points
    let frd = Frd::new(
        vec![1.0, 2.0, 3.0],
        vec![Channel::new("y1", "V")],
        vec![Channel::new("u1", "V")],
        (0..3).map(|k| Complex64::new(k as f64, 0.5)).collect(),
    )
    .unwrap();
    let good = uff58::to_string(&frd);
    let rec7 = good
        .lines()
        .find(|l| {
            let t: Vec<&str> = l.split_whitespace().collect();
            t.len() >= 5
                && ["2", "4", "5", "6"].contains(&t[0])
                && t[1] == "3"
                && ["0", "1"].contains(&t[2])
        })
        .expect("the data-form record");
    for claim in ["1000000000000", "5000000000000000000"] {
        let bad = good.replacen(
            rec7,
            &rec7.replacen("         3", &format!(" {claim:>9}"), 1),
            1,
        );
        let e = uff_err(&bad);
        assert!(e.contains("at most 10000000 per record"), "{claim}: {e}");
    }
}
