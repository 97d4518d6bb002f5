//! The seed's error analysis as functions: what each error source costs in
//! heading, and the 1-sigma heading uncertainty published per sample.
//! Pure: no I/O.
//!
//! Field quantities share one unit per call (the seed speaks milligauss;
//! the live model uses microtesla); angles are in degrees at the boundary.

/// Ratio `Yh/Xh` change that corresponds to a heading change of `deg` near
/// a cardinal heading: `tan(deg)`. For 0.1 degree it is 1/573.
pub fn heading_step_ratio(deg: f64) -> f64 {
    deg.to_radians().tan()
}

/// Field resolution of an ADC of `bits` over a bipolar input range of
/// `+-range` (any field unit): `2 range / 2^bits`. 12 bits over +-800 mG
/// gives 0.39 mG.
pub fn adc_field_resolution(bits: u32, range: f64) -> f64 {
    2.0 * range / 2f64.powi(bits as i32)
}

/// Worst-case heading error (degrees) from a field error perpendicular to
/// the horizontal field `horizontal` (same unit): `atan(err / H)`.
pub fn heading_error_from_field_deg(field_error: f64, horizontal: f64) -> f64 {
    if horizontal <= 0.0 {
        return 180.0;
    }
    (field_error / horizontal).atan().to_degrees()
}

/// Root sum square.
pub fn rss(parts: &[f64]) -> f64 {
    parts.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// Heading error (degrees) from an unmatched offset drift of `coeff_pct_per_c`
/// percent of the field per degree Celsius over `delta_c` degrees:
/// `atan(coeff * dT)`. 0.01 %/degC over 50 degC gives 0.29 degree.
pub fn temperature_heading_error_deg(coeff_pct_per_c: f64, delta_c: f64) -> f64 {
    (coeff_pct_per_c / 100.0 * delta_c).atan().to_degrees()
}

/// Exact heading error (degrees) when the tilt used for compensation is off
/// by `pitch_err_deg`, `roll_err_deg`, for a level vehicle at `heading_deg`
/// in a field of inclination `dip_deg`.
pub fn tilt_heading_error_deg(
    dip_deg: f64,
    heading_deg: f64,
    pitch_err_deg: f64,
    roll_err_deg: f64,
) -> f64 {
    use super::heading::{heading_deg as hdg, tilt_compensate, wrap180};
    let h = heading_deg.to_radians();
    let dip = dip_deg.to_radians();
    // Level body: field (H cos h, -H sin h, H tan dip).
    let m = nalgebra::Vector3::new(h.cos(), -h.sin(), dip.tan());
    let (xh, yh) = tilt_compensate(&m, pitch_err_deg.to_radians(), roll_err_deg.to_radians());
    match hdg(xh, yh) {
        Some(got) => wrap180(got - heading_deg),
        None => 180.0,
    }
}

/// Small-angle 1-sigma heading error (degrees) from independent pitch and
/// roll errors: `tan(dip) * sqrt((s_pitch sin h)^2 + (s_roll cos h)^2)`.
pub fn tilt_heading_sigma_deg(
    dip_deg: f64,
    heading_deg: f64,
    pitch_sigma_deg: f64,
    roll_sigma_deg: f64,
) -> f64 {
    let h = heading_deg.to_radians();
    let t = dip_deg.to_radians().tan().abs();
    t * ((pitch_sigma_deg * h.sin()).powi(2) + (roll_sigma_deg * h.cos()).powi(2)).sqrt()
}

/// The seed's conclusion: error sources summed linearly (a worst case).
pub fn budget_sum(parts: &[f64]) -> f64 {
    parts.iter().sum()
}

/// Live inputs of the 1-sigma heading uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SigmaInputs {
    /// Horizontal field, microtesla.
    pub horizontal_ut: f64,
    /// Inclination, degrees.
    pub dip_deg: f64,
    /// Heading, degrees (tilt errors weigh by heading).
    pub heading_deg: f64,
    /// 1-sigma field error per axis from sensor noise, linearity, hysteresis,
    /// repeatability and quantization, microtesla.
    pub field_sigma_ut: f64,
    /// Calibration residual (RMS), microtesla; 0 when unknown.
    pub calibration_residual_ut: f64,
    /// 1-sigma pitch and roll errors, degrees.
    pub pitch_sigma_deg: f64,
    pub roll_sigma_deg: f64,
    /// Extra heading sigma from conditions (disturbance, dynamics), degrees.
    pub extra_deg: f64,
}

/// 1-sigma heading uncertainty (degrees) from the live quantities, root sum
/// square of: field error over the horizontal field, calibration residual
/// over the horizontal field, tilt error times tan(dip), and extras.
/// Capped at 180.
pub fn heading_sigma_deg(i: &SigmaInputs) -> f64 {
    if i.horizontal_ut <= 0.0 || !i.horizontal_ut.is_finite() {
        return 180.0;
    }
    let field = (i.field_sigma_ut / i.horizontal_ut).to_degrees();
    let cal = (i.calibration_residual_ut / i.horizontal_ut).to_degrees();
    let tilt = tilt_heading_sigma_deg(
        i.dip_deg,
        i.heading_deg,
        i.pitch_sigma_deg,
        i.roll_sigma_deg,
    );
    rss(&[field, cal, tilt, i.extra_deg]).min(180.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tenth_of_a_degree_is_ratio_1_in_573() {
        assert_eq!((1.0 / heading_step_ratio(0.1)).round(), 573.0);
        // 9 bits resolve 1/512: not enough.
        assert!(1.0 / 512.0 > heading_step_ratio(0.1));
    }

    #[test]
    fn twelve_bits_over_800_mg_is_0_39_mg() {
        let r = adc_field_resolution(12, 800.0);
        assert!((r - 0.390625).abs() < 1e-12);
        assert_eq!(format!("{r:.2}"), "0.39");
    }

    #[test]
    fn sensor_error_table() {
        // Linearity 0.05 %FS, hysteresis and repeatability 0.08 %FS of 400 mG.
        let lin: f64 = 0.0005 * 400.0;
        let hys: f64 = 0.0008 * 400.0;
        let rep = 0.0008 * 400.0;
        assert!((lin - 0.2).abs() < 1e-12 && (hys - 0.32).abs() < 1e-12);
        assert_eq!(
            format!("{:.2}", heading_error_from_field_deg(lin, 200.0)),
            "0.06"
        );
        assert_eq!(
            format!("{:.2}", heading_error_from_field_deg(hys, 200.0)),
            "0.09"
        );
        let total = rss(&[lin, hys, rep]);
        assert_eq!(format!("{total:.2}"), "0.49");
        assert_eq!(
            format!("{:.2}", heading_error_from_field_deg(total, 200.0)),
            "0.14"
        );
        // The 85 uG noise adds little: the total with it is still 0.14 degree.
        // (Alone, 0.085 mG over 200 mG is 0.024 degree; the seed rounds the
        // noise line down to "< 0.01" assuming averaging in its 10 Hz band.)
        let with_noise = rss(&[0.085, lin, hys, rep]);
        assert_eq!(
            format!("{:.2}", heading_error_from_field_deg(with_noise, 200.0)),
            "0.14"
        );
        assert_eq!(
            format!("{:.3}", heading_error_from_field_deg(0.085, 200.0)),
            "0.024"
        );
    }

    #[test]
    fn temperature_0_01_pct_over_50_c_is_0_29_deg() {
        assert_eq!(
            format!("{:.2}", temperature_heading_error_deg(0.01, 50.0)),
            "0.29"
        );
    }

    #[test]
    fn pitch_error_0_3_at_dip_60_is_about_half_a_degree() {
        // Worst heading for a pitch error is east or west.
        let e = tilt_heading_error_deg(60.0, 90.0, 0.3, 0.0).abs();
        assert!((e - 0.52).abs() < 0.01, "{e}");
        // North: a pitch error does not move the heading.
        assert!(tilt_heading_error_deg(60.0, 0.0, 0.3, 0.0).abs() < 1e-9);
        // Roll error matters most at north.
        assert!((tilt_heading_error_deg(60.0, 0.0, 0.0, 0.3).abs() - 0.52).abs() < 0.01);
        let s = tilt_heading_sigma_deg(60.0, 90.0, 0.3, 0.3);
        assert!((s - 0.3 * 3f64.sqrt()).abs() < 1e-12);
        // Seed's budget sums to 0.98 degree.
        assert!((budget_sum(&[0.14, 0.29, 0.05, 0.50]) - 0.98).abs() < 1e-12);
    }

    #[test]
    fn sigma_grows_towards_the_pole() {
        let base = SigmaInputs {
            horizontal_ut: 20.0,
            dip_deg: 60.0,
            heading_deg: 45.0,
            field_sigma_ut: 0.05,
            calibration_residual_ut: 0.1,
            pitch_sigma_deg: 0.1,
            roll_sigma_deg: 0.1,
            extra_deg: 0.0,
        };
        let polar = SigmaInputs {
            horizontal_ut: 5.0,
            dip_deg: 84.0,
            ..base
        };
        assert!(heading_sigma_deg(&polar) > 4.0 * heading_sigma_deg(&base));
        assert_eq!(
            heading_sigma_deg(&SigmaInputs {
                horizontal_ut: 0.0,
                ..base
            }),
            180.0
        );
    }
}
