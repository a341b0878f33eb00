//! The processes' command lines and the checked values in them. Every process's options are
//! one `clap::Args` type (e.g. [`crate::runtime::process::io::IoArgs`]): its main parses it,
//! and the supervisor writes it with [`ToArgs::to_args`] — each flag is declared once, by the
//! type's field, and a renamed one fails the round-trip tests, not a rig. Every number from an
//! option is finite and in its range before use (clap `value_parser`s).

use std::ffi::OsString;
use std::path::PathBuf;

/// The rig file and `--rig`, which every process of a rig takes.
#[derive(Debug, Clone, PartialEq, Default, clap::Args, serde::Serialize)]
pub struct RigArgs {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    pub config: PathBuf,
    /// Override the rig name (service prefix modalrt/<rig>/…).
    #[arg(long)]
    pub rig: Option<String>,
}

impl RigArgs {
    /// The process `name` of this rig: [`Service::start`](crate::runtime::Service::start) with
    /// the rig file and its `--rig`.
    pub fn service(
        &self,
        name: &'static str,
    ) -> Result<crate::runtime::Service, crate::runtime::ServiceError> {
        crate::runtime::Service::start(name, &self.config, self.rig.as_deref())
    }
}

/// Why a process's options cannot be written as a command line.
#[derive(Debug, thiserror::Error)]
pub enum ToArgsError {
    /// A field has no form on a command line.
    #[error("option {0}: no command-line form for {1}")]
    Value(String, String),
    /// A field could not be serialised (a path that is not UTF-8).
    #[error("cannot write the options as a command line: {0}")]
    Serialise(#[from] serde_json::Error),
}

/// A process's options as the command line that parses back to them (flags from the fields'
/// clap declarations, values from their serialisation).
pub trait ToArgs: clap::Args + serde::Serialize {
    /// The arguments, positional ones first; a `false` flag and a `None` are left out.
    fn to_args(&self) -> Result<Vec<OsString>, ToArgsError> {
        let serde_json::Value::Object(fields) = serde_json::to_value(self)? else {
            return Err(ToArgsError::Value("*".into(), "a non-struct".into()));
        };
        let cmd = Self::augment_args(clap::Command::new("to_args"));
        let (mut positional, mut options) = (Vec::new(), Vec::new());
        for arg in cmd.get_arguments() {
            let id = arg.get_id().as_str();
            let bad = |what: &str| ToArgsError::Value(id.into(), what.into());
            let text = match fields.get(id) {
                None => return Err(bad("a field that is not serialised")),
                Some(serde_json::Value::Null) => continue,
                Some(serde_json::Value::Bool(b)) => {
                    if *b {
                        options.push(
                            format!(
                                "--{}",
                                arg.get_long().ok_or_else(|| bad("a flag without --"))?
                            )
                            .into(),
                        );
                    }
                    continue;
                }
                Some(serde_json::Value::Number(n)) => n.to_string(),
                Some(serde_json::Value::String(s)) => s.clone(),
                Some(_) => return Err(bad("a list or a table")),
            };
            if is_default(arg, &text) {
                continue; // the process's own default: a line that names only what differs
            }
            match arg.get_long() {
                Some(long) => options.extend([format!("--{long}").into(), text.into()]),
                None => positional.push(text.into()),
            }
        }
        positional.extend(options);
        Ok(positional)
    }
}

impl<T: clap::Args + serde::Serialize> ToArgs for T {}

/// Whether `text` is `arg`'s default value (as text, or as the same number: `0` and `0.0`).
fn is_default(arg: &clap::Arg, text: &str) -> bool {
    let [d] = arg.get_default_values() else {
        return false;
    };
    let d = d.to_string_lossy();
    d == text || matches!((d.parse::<f64>(), text.parse::<f64>()), (Ok(a), Ok(b)) if a == b)
}

/// Parses `args` (without a program name) as the options `T`: what a process's main does with
/// its command line, for the round-trip tests.
pub fn from_args<T: clap::Args + clap::FromArgMatches>(
    args: &[OsString],
) -> Result<T, clap::Error> {
    T::from_arg_matches(&matches::<T, _>(args)?)
}

/// The matches of `args` (without a program name) against the options `T` (for a caller that
/// asks which of them were given).
pub fn matches<T: clap::Args, A: Into<OsString> + Clone>(
    args: &[A],
) -> Result<clap::ArgMatches, clap::Error> {
    T::augment_args(clap::Command::new("from_args").no_binary_name(true))
        .try_get_matches_from(args.iter().cloned())
}

/// Serialises a `clap::ValueEnum` as its command-line name (for [`ToArgs`]).
pub fn value_enum<T: clap::ValueEnum, S: serde::Serializer>(
    v: &T,
    s: S,
) -> Result<S::Ok, S::Error> {
    match v.to_possible_value() {
        Some(p) => s.serialize_str(p.get_name()),
        None => Err(serde::ser::Error::custom(
            "a value with no command-line name",
        )),
    }
}

/// Serialises an optional value by its `Display` (for [`ToArgs`]).
pub fn display_opt<T: std::fmt::Display, S: serde::Serializer>(
    v: &Option<T>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => s.collect_str(v),
        None => s.serialize_none(),
    }
}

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

/// The first line of a clap error (with the arguments it lists on the next lines, if it ends
/// with a colon).
pub fn one_line(text: &str) -> String {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let first = lines
        .next()
        .unwrap_or("error: invalid arguments")
        .trim_end();
    if !first.ends_with(':') {
        return first.to_string();
    }
    // "the following required arguments were not provided:" — and which, on the next lines
    let which: Vec<&str> = lines
        .take_while(|l| l.starts_with(' '))
        .map(str::trim)
        .collect();
    format!("{first} {}", which.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clap_error_is_one_line_naming_what_it_lists() {
        let missing = "error: the following required arguments were not provided:\n  --with-floor\n  <DIR>\n\nUsage: x\n";
        assert_eq!(
            one_line(missing),
            "error: the following required arguments were not provided: --with-floor, <DIR>"
        );
        assert_eq!(
            one_line("\nerror: unexpected argument '--x' found\n\n  tip: …\n"),
            "error: unexpected argument '--x' found"
        );
    }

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
