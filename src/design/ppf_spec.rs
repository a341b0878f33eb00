//! The PPF choice as text: `auto`, `auto:kappa=K`, or `g=G,zeta=Z,wf=auto|HZ` (`kappa=K`
//! instead of `g=`): what `modalrt design --ppf` and the designer's requests take.

use super::{DEFAULT_KAPPA, Gain, PpfSpec};

/// Parses a PPF choice; the error names what is wrong.
pub fn parse_ppf(s: &str) -> Result<PpfSpec, String> {
    let s = s.trim();
    if s == "auto" {
        return Ok(PpfSpec::Auto {
            kappa: DEFAULT_KAPPA,
        });
    }
    if let Some(rest) = s.strip_prefix("auto:") {
        let k = rest
            .strip_prefix("kappa=")
            .and_then(|v| v.parse::<f64>().ok())
            .ok_or_else(|| format!("--ppf '{s}': expected auto:kappa=K"))?;
        return Ok(PpfSpec::Auto { kappa: k });
    }
    let (mut gain, mut zeta, mut wf) = (None, None, None);
    for kv in s.split(',') {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| format!("--ppf: '{kv}' is not key=value"))?;
        let num = || {
            v.trim()
                .parse::<f64>()
                .map_err(|_| format!("--ppf: '{v}' is not a number"))
        };
        match k.trim() {
            "g" => gain = Some(Gain::Absolute(num()?)),
            "kappa" => gain = Some(Gain::Kappa(num()?)),
            "zeta" => zeta = Some(num()?),
            "wf" if v.trim() == "auto" => wf = Some(None),
            "wf" => wf = Some(Some(num()?)),
            other => return Err(format!("--ppf: unknown key '{other}' (g, kappa, zeta, wf)")),
        }
    }
    Ok(PpfSpec::Manual {
        gain: gain.ok_or("--ppf needs g= or kappa=")?,
        zeta: zeta.ok_or("--ppf needs zeta=")?,
        wf_hz: wf.unwrap_or(None),
    })
}
