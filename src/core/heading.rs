//! Tilt compensation and heading: the seed's equations 2 and 3 in the
//! forward-right-down body frame, plus the angle helpers every later stage
//! uses (wrap to [0, 360), signed differences). Pure: no I/O.

use nalgebra::Vector3;

/// Horizontal components of the field after rotating a body-frame vector
/// onto the local horizontal plane (seed equation 2, FRD form):
/// `Xh = X cos(pitch) + Y sin(roll) sin(pitch) + Z cos(roll) sin(pitch)`,
/// `Yh = Y cos(roll) - Z sin(roll)`.
#[inline]
pub fn tilt_compensate(m_body: &Vector3<f64>, pitch_rad: f64, roll_rad: f64) -> (f64, f64) {
    let (sp, cp) = pitch_rad.sin_cos();
    let (sr, cr) = roll_rad.sin_cos();
    let xh = m_body.x * cp + m_body.y * sr * sp + m_body.z * cr * sp;
    let yh = m_body.y * cr - m_body.z * sr;
    (xh, yh)
}

/// The vertical component of the levelled field (positive down): completes
/// the rotation of [`tilt_compensate`], used for the dip.
#[inline]
pub fn levelled_down(m_body: &Vector3<f64>, pitch_rad: f64, roll_rad: f64) -> f64 {
    let (sp, cp) = pitch_rad.sin_cos();
    let (sr, cr) = roll_rad.sin_cos();
    -m_body.x * sp + m_body.y * sr * cp + m_body.z * cr * cp
}

/// Maps any angle in degrees to [0, 360), never returning -0.0 or 360.0.
#[inline]
pub fn wrap360(deg: f64) -> f64 {
    let mut h = deg.rem_euclid(360.0);
    if h >= 360.0 {
        h -= 360.0;
    }
    // rem_euclid can return -0.0 for -0.0 input; adding 0.0 normalises it.
    h + 0.0
}

/// Signed smallest difference `a - b` in degrees, in [-180, 180).
#[inline]
pub fn wrap180(deg: f64) -> f64 {
    let d = (deg + 180.0).rem_euclid(360.0) - 180.0;
    d + 0.0
}

/// Magnetic heading in degrees [0, 360) from the horizontal components
/// (seed equation 3, all quadrants): `atan2(-Yh, Xh)`. `None` when both
/// components are zero (no horizontal field: heading undefined).
#[inline]
pub fn heading_deg(xh: f64, yh: f64) -> Option<f64> {
    if xh == 0.0 && yh == 0.0 || !xh.is_finite() || !yh.is_finite() {
        return None;
    }
    Some(wrap360((-yh).atan2(xh).to_degrees()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The seed's equation 2 transcribed literally, in its own Z-up frame
    /// (theta = roll, phi = pitch).
    fn seed_eq2_zup(x: f64, y: f64, z: f64, phi: f64, theta: f64) -> (f64, f64) {
        let xh = x * phi.cos() + y * theta.sin() * phi.sin() - z * theta.cos() * phi.sin();
        let yh = y * theta.cos() + z * theta.sin();
        (xh, yh)
    }

    /// The seed's equation 3 transcribed literally (with the minus sign the
    /// Chinese text drops in the Xh > 0, Yh < 0 case).
    fn seed_eq3(xh: f64, yh: f64) -> f64 {
        let a = (yh / xh).atan().to_degrees();
        if xh < 0.0 {
            180.0 - a
        } else if xh > 0.0 && yh < 0.0 {
            -a
        } else if xh > 0.0 && yh > 0.0 {
            360.0 - a
        } else if xh == 0.0 && yh < 0.0 {
            90.0
        } else {
            270.0
        }
    }

    #[test]
    fn seed_equation_2_zup_agrees_with_frd() {
        for &(x, y, z) in &[(20.0, -5.0, 40.0), (-13.0, 7.5, -30.0), (0.1, 0.2, 0.3)] {
            for &(p, r) in &[(0.3, -0.2), (-0.7, 1.1), (0.0, 0.0), (1.2, -2.5)] {
                let (a, b) = seed_eq2_zup(x, y, z, p, r);
                // FRD: same X, the seed's Y (right) equal, Z down = -Z up.
                let (c, d) = tilt_compensate(&Vector3::new(x, y, -z), p, r);
                assert!((a - c).abs() < 1e-12 && (b - d).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn five_quadrant_cases_of_equation_3() {
        // Xh < 0
        assert!((heading_deg(-1.0, 1.0).unwrap() - 225.0).abs() < 1e-12);
        assert!((seed_eq3(-1.0, 1.0) - 225.0).abs() < 1e-12);
        assert!((heading_deg(-1.0, -1.0).unwrap() - 135.0).abs() < 1e-12);
        // Xh > 0, Yh < 0
        assert!((heading_deg(1.0, -1.0).unwrap() - 45.0).abs() < 1e-12);
        assert!((seed_eq3(1.0, -1.0) - 45.0).abs() < 1e-12);
        // Xh > 0, Yh > 0
        assert!((heading_deg(1.0, 1.0).unwrap() - 315.0).abs() < 1e-12);
        assert!((seed_eq3(1.0, 1.0) - 315.0).abs() < 1e-12);
        // Xh = 0
        assert_eq!(heading_deg(0.0, -1.0), Some(90.0));
        assert_eq!(seed_eq3(0.0, -1.0), 90.0);
        assert_eq!(heading_deg(0.0, 1.0), Some(270.0));
        assert_eq!(seed_eq3(0.0, 1.0), 270.0);
        assert_eq!(heading_deg(0.0, 0.0), None);
        assert_eq!(heading_deg(f64::NAN, 1.0), None);
        // Due north exactly.
        assert_eq!(heading_deg(1.0, 0.0), Some(0.0));
        assert_eq!(heading_deg(1.0, -0.0), Some(0.0));
    }

    #[test]
    fn wrap_never_gives_negative_zero_or_360() {
        for v in [
            -0.0,
            0.0,
            360.0,
            -360.0,
            720.0,
            -1e-18,
            359.999_999_999_999_94,
        ] {
            let w = wrap360(v);
            assert!((0.0..360.0).contains(&w), "{v} -> {w}");
            assert!(!(w == 0.0 && w.is_sign_negative()), "{v} -> -0.0");
        }
        assert_eq!(wrap360(-90.0), 270.0);
        assert_eq!(wrap180(359.0 - 1.0), -2.0);
        assert_eq!(wrap180(1.0 - 359.0), 2.0);
        assert_eq!(wrap180(180.0), -180.0);
    }

    /// Field of dip `dip` (down positive) seen from a body at heading, pitch,
    /// roll (Z-Y-X Euler, FRD/NED).
    pub(crate) fn body_field(
        h: f64,
        dip: f64,
        heading: f64,
        pitch: f64,
        roll: f64,
    ) -> Vector3<f64> {
        let ned = Vector3::new(h, 0.0, h * dip.tan());
        let r = nalgebra::Rotation3::from_euler_angles(roll, pitch, heading);
        r.inverse() * ned
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn exact_tilt_recovers_true_heading(
            heading in 0.0f64..360.0,
            pitch in -85.0f64..85.0,
            roll in -180.0f64..180.0,
            dip in -85.0f64..85.0,
        ) {
            let m = body_field(20.0, dip.to_radians(), heading.to_radians(), pitch.to_radians(), roll.to_radians());
            let (xh, yh) = tilt_compensate(&m, pitch.to_radians(), roll.to_radians());
            let got = heading_deg(xh, yh).unwrap();
            prop_assert!(wrap180(got - heading).abs() < 1e-9, "got {} want {}", got, heading);
            prop_assert!((0.0..360.0).contains(&got));
            let down = levelled_down(&m, pitch.to_radians(), roll.to_radians());
            prop_assert!((down.atan2(xh.hypot(yh)).to_degrees() - dip).abs() < 1e-9);
        }
    }
}
