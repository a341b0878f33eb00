//! Checked command-line values shared by the CLI and the service mains: every number from an
//! option is finite and in its range before use (clap `value_parser`s).

/// A finite number > 0.
pub fn positive(s: &str) -> Result<f64, String> {
    in_range(s, f64::MIN_POSITIVE, f64::MAX)
}

/// A finite number ≥ 0.
pub fn non_negative(s: &str) -> Result<f64, String> {
    in_range(s, 0.0, f64::MAX)
}

/// A number in [0, 1).
pub fn fraction(s: &str) -> Result<f64, String> {
    let v = in_range(s, 0.0, 1.0)?;
    if v < 1.0 {
        Ok(v)
    } else {
        Err(format!("{s}: want a fraction below 1"))
    }
}

/// A frequency [Hz] ≥ 0, `inf` allowed (an open upper band edge).
pub fn band_edge(s: &str) -> Result<f64, String> {
    match s.trim() {
        "inf" | "Inf" | "infinity" => Ok(f64::INFINITY),
        _ => non_negative(s),
    }
}

fn in_range(s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("{s}: not a number"))?;
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(format!("{s}: want a finite number in [{lo}, {hi:e}]"))
    }
}

/// Parses the command line like `T::parse()`, except that a wrong option or value is one line
/// on stderr (clap's first line, with a pointer to `--help`) and exit code 1, as every other
/// refused input; `--help` and `--version` print as usual.
pub fn parse<T: clap::Parser>() -> T {
    use clap::error::ErrorKind;
    match T::try_parse() {
        Ok(a) => a,
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) =>
        {
            e.exit()
        }
        Err(e) => {
            crate::say!("{} (see --help)", one_line(&e.to_string()));
            std::process::exit(1)
        }
    }
}

/// The first line of a clap error.
fn one_line(text: &str) -> &str {
    text.lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("error: invalid arguments")
        .trim_end()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_nan_infinities_and_out_of_range() {
        assert_eq!(positive("2.5"), Ok(2.5));
        for bad in ["nan", "inf", "-inf", "0", "-1", "x", "1e309"] {
            assert!(positive(bad).is_err(), "{bad}");
        }
        assert_eq!(non_negative("0"), Ok(0.0));
        assert!(fraction("1").is_err() && fraction("-0.1").is_err() && fraction("nan").is_err());
        assert_eq!(fraction("0.5"), Ok(0.5));
        assert_eq!(band_edge("inf"), Ok(f64::INFINITY));
        assert!(band_edge("nan").is_err());
    }
}
