//! Counts ↔ volts (`docs/crio-protocol.md` § 4): a b-bit converter spans lo … hi over
//! 2^b counts from −2^(b−1), count 0 at the middle of the range (NI's convention); the rig's
//! per-channel zero point and gain apply on top.

/// One channel's conversion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Converter bits (1…16).
    pub bits: u8,
    /// Volts at the most negative count.
    pub lo: f64,
    /// Volts at the (virtual) count one past the most positive.
    pub hi: f64,
    /// Gain applied after the zero point.
    pub gain: f64,
    /// Zero point [V] subtracted from the converter's reading.
    pub zero: f64,
}

impl Calibration {
    /// NI 9263-like: 16-bit, ±10 V, no zero point, gain 1.
    pub fn ao_16bit_10v() -> Self {
        Calibration {
            bits: 16,
            lo: -10.0,
            hi: 10.0,
            gain: 1.0,
            zero: 0.0,
        }
    }

    /// NI 9201-like: 12-bit, ±10 V.
    pub fn ai_12bit_10v() -> Self {
        Calibration {
            bits: 12,
            ..Self::ao_16bit_10v()
        }
    }

    /// Checks the values (finite, bits 1…16, hi > lo, gain ≠ 0).
    pub fn validate(&self) -> Result<(), String> {
        let finite = [self.lo, self.hi, self.gain, self.zero]
            .iter()
            .all(|v| v.is_finite());
        if !finite || !(1..=16).contains(&self.bits) || !(self.hi > self.lo) || self.gain == 0.0 {
            return Err(format!(
                "invalid calibration {self:?}: finite values, 1…16 bits, hi > lo, gain ≠ 0"
            ));
        }
        Ok(())
    }

    fn cmin(&self) -> i32 {
        -(1i32 << (self.bits - 1))
    }

    fn cmax(&self) -> i32 {
        (1i32 << (self.bits - 1)) - 1
    }

    fn lsb(&self) -> f64 {
        (self.hi - self.lo) / (1u32 << self.bits) as f64
    }

    /// The value of count 0: the middle of the range.
    fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }

    /// The physical value of a count (`mid + c · lsb`, which for a symmetric range is the
    /// simulator's ADC `round(v / lsb) · lsb` exactly).
    pub fn to_volts(&self, c: i16) -> f64 {
        let c = (c as i32).clamp(self.cmin(), self.cmax());
        let raw = self.mid() + c as f64 * self.lsb();
        self.gain * (raw - self.zero)
    }

    /// The count for a value: nearest, saturated (the flag says so). Non-finite → 0 V.
    pub fn to_counts(&self, v: f64) -> (i16, bool) {
        let v = if v.is_finite() { v } else { 0.0 };
        let raw = v / self.gain + self.zero;
        let c = ((raw - self.mid()) / self.lsb()).round();
        let clamped = c.clamp(self.cmin() as f64, self.cmax() as f64);
        (clamped as i16, clamped != c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ni_conventions_zero_is_mid_scale_and_values_saturate() {
        let ao = Calibration::ao_16bit_10v();
        assert_eq!(ao.to_volts(0), 0.0);
        assert_eq!(ao.to_volts(i16::MIN), -10.0);
        assert!((ao.to_volts(i16::MAX) - (10.0 - 20.0 / 65536.0)).abs() < 1e-12);
        assert_eq!(ao.to_counts(0.0), (0, false));
        assert_eq!(ao.to_counts(5.0), (16384, false));
        assert_eq!(ao.to_counts(12.0), (i16::MAX, true));
        assert_eq!(ao.to_counts(-12.0), (i16::MIN, true));
        assert_eq!(
            ao.to_counts(f64::NAN),
            (0, false),
            "NaN never reaches an output"
        );
        // the thesis export: 12-bit ±10 V counts such as 4600 exceed 12 bits — read as clipped
        let ai = Calibration::ai_12bit_10v();
        assert_eq!(ai.to_volts(2047), ai.to_volts(4600));
        assert!((ai.to_volts(-8) + 8.0 * 20.0 / 4096.0).abs() < 1e-12);
        // round trip within half an LSB, zero point and gain included
        let c = Calibration {
            zero: 0.013,
            gain: 2.0,
            ..ai
        };
        for v in [-9.0, -0.37, 0.0, 0.5, 7.25] {
            let (n, sat) = c.to_counts(v);
            assert!(
                !sat && (c.to_volts(n) - v).abs() <= 2.0 * 20.0 / 4096.0 / 2.0 + 1e-12,
                "{v}"
            );
        }
        assert!(Calibration { bits: 0, ..ai }.validate().is_err());
        assert!(Calibration { hi: f64::NAN, ..ai }.validate().is_err());
        assert!(ai.validate().is_ok());
    }
}
