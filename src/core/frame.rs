//! Frames and mounting: the rotation that takes a sensor's own axes to the
//! vehicle's forward-right-down body frame.
//!
//! The body frame is right-handed: X to the bow, Y to starboard, Z down. A
//! mounting is one of the 24 axis-aligned orientations, named by where two of
//! the sensor's axes point (`"x-forward,z-down"`), followed by small trim
//! angles for the residual misalignment. Pure: no I/O.

use nalgebra::{Matrix3, Rotation3, Vector3};
use std::fmt;
use thiserror::Error;

/// A body-frame direction that a sensor axis can point along.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyDirection {
    Forward,
    Aft,
    Right,
    Left,
    Down,
    Up,
}

impl BodyDirection {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "forward" | "bow" | "front" => BodyDirection::Forward,
            "aft" | "backward" | "back" | "stern" => BodyDirection::Aft,
            "right" | "starboard" => BodyDirection::Right,
            "left" | "port" => BodyDirection::Left,
            "down" => BodyDirection::Down,
            "up" => BodyDirection::Up,
            _ => return None,
        })
    }

    fn unit(self) -> Vector3<f64> {
        match self {
            BodyDirection::Forward => Vector3::x(),
            BodyDirection::Aft => -Vector3::x(),
            BodyDirection::Right => Vector3::y(),
            BodyDirection::Left => -Vector3::y(),
            BodyDirection::Down => Vector3::z(),
            BodyDirection::Up => -Vector3::z(),
        }
    }
}

/// Why a mounting description was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MountingError {
    #[error("mounting {0:?}: expected two clauses like \"x-forward,z-down\"")]
    Shape(String),
    #[error("mounting {text:?}: {clause:?} is not AXIS-DIRECTION (axis x, y or z, optionally with a leading '-'; direction forward, aft, right, left, down or up)")]
    Clause { text: String, clause: String },
    #[error("mounting {0:?}: both clauses name the same sensor axis")]
    SameAxis(String),
    #[error("mounting {0:?}: the two directions are not perpendicular")]
    NotPerpendicular(String),
    #[error("mounting trim {name} = {value_deg} deg is outside +-{limit_deg} deg; use the axis-aligned orientation for large rotations")]
    TrimTooLarge {
        name: &'static str,
        value_deg: f64,
        limit_deg: f64,
    },
}

/// Largest trim angle accepted: trims are for residual misalignment.
pub const MAX_TRIM_DEG: f64 = 45.0;

/// A sensor-to-body rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mounting {
    rotation: Rotation3<f64>,
    name: &'static str,
}

impl Default for Mounting {
    fn default() -> Self {
        Mounting::identity()
    }
}

impl fmt::Display for Mounting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.name)
    }
}

fn parse_clause(
    text: &str,
    clause: &str,
) -> Result<(Vector3<f64>, usize, BodyDirection), MountingError> {
    let bad = || MountingError::Clause {
        text: text.to_string(),
        clause: clause.to_string(),
    };
    let c = clause.trim().to_ascii_lowercase();
    let (sign, rest) = match c.strip_prefix('-') {
        Some(r) => (-1.0, r),
        None => (1.0, c.strip_prefix('+').unwrap_or(&c)),
    };
    let (axis, dir) = rest.split_once('-').ok_or_else(bad)?;
    let idx = match axis {
        "x" => 0,
        "y" => 1,
        "z" => 2,
        _ => return Err(bad()),
    };
    let dir = BodyDirection::parse(dir).ok_or_else(bad)?;
    let mut e = Vector3::zeros();
    e[idx] = sign;
    Ok((e, idx, dir))
}

impl Mounting {
    /// Sensor axes equal to body axes (`x-forward,z-down`).
    pub fn identity() -> Self {
        Mounting {
            rotation: Rotation3::identity(),
            name: "x-forward,z-down",
        }
    }

    /// Parses `"AXIS-DIRECTION,AXIS-DIRECTION"`, e.g. `"x-forward,z-down"`,
    /// `"y-forward,z-up"`, `"-x-forward,z-up"`. The third axis follows from
    /// right-handedness.
    pub fn from_name(text: &str) -> Result<Self, MountingError> {
        let parts: Vec<&str> = text.split(',').collect();
        if parts.len() != 2 {
            return Err(MountingError::Shape(text.to_string()));
        }
        let (ea, ia, da) = parse_clause(text, parts[0])?;
        let (eb, ib, db) = parse_clause(text, parts[1])?;
        if ia == ib {
            return Err(MountingError::SameAxis(text.to_string()));
        }
        let (ua, ub) = (da.unit(), db.unit());
        if ua.dot(&ub).abs() > 0.5 {
            return Err(MountingError::NotPerpendicular(text.to_string()));
        }
        // R e_a = u_a, R e_b = u_b, R (e_a x e_b) = u_a x u_b.
        let s = Matrix3::from_columns(&[ea, eb, ea.cross(&eb)]);
        let b = Matrix3::from_columns(&[ua, ub, ua.cross(&ub)]);
        let m = b * s.transpose();
        Ok(Mounting {
            rotation: Rotation3::from_matrix_unchecked(m),
            name: "custom",
        })
    }

    /// Adds trim angles (degrees): the sensor's residual attitude relative to
    /// the axis-aligned orientation, as yaw (clockwise from above), pitch
    /// (nose up) and roll (starboard down), applied Z-Y-X.
    pub fn with_trim(
        self,
        yaw_deg: f64,
        pitch_deg: f64,
        roll_deg: f64,
    ) -> Result<Self, MountingError> {
        for (name, v) in [("yaw", yaw_deg), ("pitch", pitch_deg), ("roll", roll_deg)] {
            if !v.is_finite() || v.abs() > MAX_TRIM_DEG {
                return Err(MountingError::TrimTooLarge {
                    name,
                    value_deg: v,
                    limit_deg: MAX_TRIM_DEG,
                });
            }
        }
        let trim = Rotation3::from_euler_angles(
            roll_deg.to_radians(),
            pitch_deg.to_radians(),
            yaw_deg.to_radians(),
        );
        Ok(Mounting {
            rotation: trim * self.rotation,
            name: self.name,
        })
    }

    /// The rotation matrix: `body = R * sensor`.
    pub fn matrix(&self) -> Matrix3<f64> {
        *self.rotation.matrix()
    }

    /// Rotates a sensor-frame vector into the body frame.
    #[inline]
    pub fn to_body(&self, v_sensor: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v_sensor
    }

    /// All 24 axis-aligned orientations, by name: which signed sensor axis
    /// points forward (6 choices) and which points down (4 choices).
    pub fn all_names() -> Vec<String> {
        let mut out = Vec::new();
        for fwd in ["x", "-x", "y", "-y", "z", "-z"] {
            for down_axis in ["x", "y", "z"] {
                if fwd.trim_start_matches('-') == down_axis {
                    continue;
                }
                for sign in ["", "-"] {
                    out.push(format!("{fwd}-forward,{sign}{down_axis}-down"));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn identity_name_is_identity() {
        let m = Mounting::from_name("x-forward,z-down").unwrap();
        assert!((m.matrix() - Matrix3::identity()).norm() < 1e-15);
    }

    #[test]
    fn z_up_sensor_flips_y_and_z() {
        // A Z-up, X-forward sensor (the seed's frame) has Y to port.
        let m = Mounting::from_name("x-forward,z-up").unwrap();
        assert!(close(
            &m.to_body(&Vector3::new(1.0, 2.0, 3.0)),
            &Vector3::new(1.0, -2.0, -3.0)
        ));
    }

    #[test]
    fn y_forward_x_right() {
        let m = Mounting::from_name("y-forward,x-right").unwrap();
        // third: sensor z = y cross x -> forward cross right = down? e_y x e_x = -e_z -> u_f x u_r = down
        // so sensor -z is down: sensor z is up.
        assert!(close(
            &m.to_body(&Vector3::new(0.0, 1.0, 0.0)),
            &Vector3::new(1.0, 0.0, 0.0)
        ));
        assert!(close(
            &m.to_body(&Vector3::new(1.0, 0.0, 0.0)),
            &Vector3::new(0.0, 1.0, 0.0)
        ));
        assert!(close(
            &m.to_body(&Vector3::new(0.0, 0.0, 1.0)),
            &Vector3::new(0.0, 0.0, -1.0)
        ));
    }

    #[test]
    fn all_24_orientations_are_distinct_proper_rotations() {
        let names = Mounting::all_names();
        assert_eq!(names.len(), 24);
        let mats: Vec<Matrix3<f64>> = names
            .iter()
            .map(|n| Mounting::from_name(n).unwrap().matrix())
            .collect();
        for (i, m) in mats.iter().enumerate() {
            assert!((m.determinant() - 1.0).abs() < 1e-12, "{}", names[i]);
            assert!((m * m.transpose() - Matrix3::identity()).norm() < 1e-12);
            for (j, o) in mats.iter().enumerate() {
                if i != j {
                    assert!((m - o).norm() > 0.5, "{} == {}", names[i], names[j]);
                }
            }
        }
    }

    #[test]
    fn invalid_orientations_are_errors() {
        assert!(matches!(
            Mounting::from_name("x-forward"),
            Err(MountingError::Shape(_))
        ));
        assert!(matches!(
            Mounting::from_name("x-forward,x-down"),
            Err(MountingError::SameAxis(_))
        ));
        assert!(matches!(
            Mounting::from_name("x-forward,z-aft"),
            Err(MountingError::NotPerpendicular(_))
        ));
        assert!(matches!(
            Mounting::from_name("w-forward,z-down"),
            Err(MountingError::Clause { .. })
        ));
        assert!(matches!(
            Mounting::from_name("x-sideways,z-down"),
            Err(MountingError::Clause { .. })
        ));
        let e = Mounting::identity().with_trim(50.0, 0.0, 0.0).unwrap_err();
        assert!(e.to_string().contains("yaw = 50"));
        assert!(Mounting::identity().with_trim(f64::NAN, 0.0, 0.0).is_err());
    }

    #[test]
    fn yaw_trim_turns_sensor_x_to_starboard() {
        let m = Mounting::identity().with_trim(5.0, 0.0, 0.0).unwrap();
        let v = m.to_body(&Vector3::x());
        assert!((v.y.atan2(v.x).to_degrees() - 5.0).abs() < 1e-12);
        let p = Mounting::identity().with_trim(0.0, 3.0, 0.0).unwrap();
        let v = p.to_body(&Vector3::x());
        // nose up: sensor x points up, i.e. negative body z
        assert!(((-v.z).asin().to_degrees() - 3.0).abs() < 1e-12);
    }
}
