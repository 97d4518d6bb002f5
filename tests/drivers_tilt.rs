//! Serial tilt bridge parsing and counts-to-angle calibration (both pure).

use compassd::drivers::tiltbridge::{
    jewell_poll_command, parse_generic, parse_jewell, verify_checksum, xor_checksum,
    GenericLineConfig, LineAssembler, LineError, Protocol, TiltDecoder, TiltReading,
    DEFAULT_MAX_LINE_BYTES,
};
use compassd::drivers::tiltcal::{
    AxisCalibration, AxisMap, Curve, ForwardAxis, InclinometerCal, TiltCalError,
};

// The Jewell reply quoted in the hardware notes, and the real line from
// pynmea2's tests (Y in microradians, X in degrees).
const JEWELL_DOC: &str = "$YXXDR,A,-00.920,D,N,A,-00.210,D,E,C,030.045,C,T-N1212*57";
const JEWELL_REAL: &str = "$YXXDR,A,-64.437,M,N,A,054.454,D,E,C,17.09,C,T-N1052*46";

#[test]
fn jewell_xdr_in_degrees() {
    let r = parse_jewell(JEWELL_DOC).unwrap();
    assert_eq!(r.y_deg, -0.920);
    assert_eq!(r.x_deg, -0.210);
    assert_eq!(r.temperature_c, Some(30.045));
    assert_eq!(r.serial.as_deref(), Some("N1212"));
}

#[test]
fn jewell_real_line_with_mixed_units() {
    let r = parse_jewell(JEWELL_REAL).unwrap();
    // -64.437 microradians = -0.0036919681 degrees.
    assert!(
        (r.y_deg - -0.003_691_968_144_484_486).abs() < 1e-15,
        "{}",
        r.y_deg
    );
    assert_eq!(r.x_deg, 54.454);
    assert_eq!(r.temperature_c, Some(17.09));
    assert_eq!(r.serial.as_deref(), Some("N1052"));
}

#[test]
fn jewell_bad_or_missing_checksum_is_refused() {
    let bad = JEWELL_DOC.replace("*57", "*58");
    assert_eq!(
        parse_jewell(&bad),
        Err(LineError::BadChecksum {
            found: 0x58,
            computed: 0x57
        })
    );
    // One changed digit in the body.
    let bad = JEWELL_DOC.replace("-00.920", "-00.921");
    assert!(matches!(
        parse_jewell(&bad),
        Err(LineError::BadChecksum { found: 0x57, .. })
    ));
    let none = JEWELL_DOC.trim_end_matches("*57");
    assert_eq!(parse_jewell(none), Err(LineError::MissingChecksum));
    assert_eq!(
        xor_checksum("YXXDR,A,-00.920,D,N,A,-00.210,D,E,C,030.045,C,T-N1212"),
        0x57
    );
}

#[test]
fn jewell_plain_so_format() {
    let r = parse_jewell("$1.5,-2.25,21.5,N1212").unwrap();
    assert_eq!((r.x_deg, r.y_deg), (1.5, -2.25));
    assert_eq!(r.temperature_c, Some(21.5));
    assert_eq!(r.serial.as_deref(), Some("N1212"));
    let r = parse_jewell("$-0.1,0.2").unwrap();
    assert_eq!((r.x_deg, r.y_deg, r.temperature_c), (-0.1, 0.2, None));
    assert!(matches!(
        parse_jewell("$abc,1,2,3"),
        Err(LineError::Garbage(_))
    ));
    assert!(matches!(
        parse_jewell("1.0,2.0"),
        Err(LineError::Garbage(_))
    ));
    assert!(matches!(
        parse_jewell("$1,2,3,4,5"),
        Err(LineError::Garbage(_))
    ));
}

#[test]
fn jewell_poll_command_bytes() {
    assert_eq!(jewell_poll_command(99, 0).unwrap(), b"*9900XY\r\n");
    assert_eq!(jewell_poll_command(12, 3).unwrap(), b"*1203XY\r\n");
    assert_eq!(jewell_poll_command(100, 0), None);
}

fn tlt_config(checksum: bool) -> GenericLineConfig {
    GenericLineConfig {
        separator: ',',
        prefix: "$TLT".into(),
        x_field: 1,
        y_field: 2,
        temperature_field: Some(3),
        checksum,
    }
}

#[test]
fn generic_line_with_checksum() {
    let cfg = tlt_config(true);
    // XOR of "TLT,33234,26055,21.5" is 0x79.
    let r = parse_generic("$TLT,33234,26055,21.5*79", &cfg).unwrap();
    assert_eq!(
        (r.x_counts, r.y_counts, r.temperature_c),
        (33234.0, 26055.0, Some(21.5))
    );
    assert!(matches!(
        parse_generic("$TLT,33234,26055,21.5*78", &cfg),
        Err(LineError::BadChecksum {
            found: 0x78,
            computed: 0x79
        })
    ));
    assert_eq!(
        parse_generic("$TLT,33234,26055,21.5", &cfg),
        Err(LineError::MissingChecksum)
    );
    assert!(matches!(
        parse_generic("$XYZ,1,2,3*00", &cfg),
        Err(LineError::Garbage(_))
    ));
    // A missing field is garbage, not a panic.
    assert!(matches!(
        parse_generic("$TLT,40379,33234*40", &cfg),
        Err(LineError::Garbage(m)) if m.contains("field 3")
    ));
}

#[test]
fn generic_line_other_separator_no_checksum_no_temperature() {
    let cfg = GenericLineConfig {
        separator: ';',
        prefix: String::new(),
        x_field: 2,
        y_field: 0,
        temperature_field: None,
        checksum: false,
    };
    let r = parse_generic("-12;junk;4095.5", &cfg).unwrap();
    assert_eq!(
        (r.x_counts, r.y_counts, r.temperature_c),
        (4095.5, -12.0, None)
    );
    assert!(matches!(
        parse_generic("1;2", &cfg),
        Err(LineError::Garbage(_))
    ));
    assert!(matches!(
        parse_generic("1;2;inf", &cfg),
        Err(LineError::Garbage(_))
    ));
}

#[test]
fn generic_config_from_toml_rejects_unknown_keys() {
    let cfg: GenericLineConfig =
        toml::from_str("separator = ';'\nx_field = 1\ny_field = 2\nchecksum = true\n").unwrap();
    assert_eq!(cfg.separator, ';');
    assert_eq!(cfg.temperature_field, None);
    assert!(
        toml::from_str::<GenericLineConfig>("x_field = 1\ny_field = 2\nz_field = 3\n").is_err()
    );
}

#[test]
fn verify_checksum_leaves_lines_without_one_alone_when_optional() {
    assert_eq!(verify_checksum("$A,1", false), Ok("A,1"));
    assert_eq!(
        verify_checksum("$A,1*XY", false),
        Err(LineError::MissingChecksum)
    );
}

#[test]
fn assembler_frames_partial_lines_and_every_line_ending() {
    let mut a = LineAssembler::default();
    let mut out = Vec::new();
    a.push(b"$1.0,2", &mut out);
    assert!(out.is_empty());
    a.push(b".0\r\n$3,4\n\n\r$5,6\r", &mut out);
    assert_eq!(out, vec!["$1.0,2.0", "$3,4", "$5,6"]);
    assert_eq!(a.counters().lines, 3);
}

#[test]
fn assembler_drops_a_1_mb_line_with_bounded_memory() {
    let mut a = LineAssembler::new(DEFAULT_MAX_LINE_BYTES);
    let mut out = Vec::new();
    let chunk = vec![b'7'; 4096];
    for _ in 0..256 {
        a.push(&chunk, &mut out);
        assert!(a.buffer_capacity() <= 2 * DEFAULT_MAX_LINE_BYTES);
    }
    assert!(out.is_empty());
    a.push(b"\n$1,2\n", &mut out);
    assert_eq!(out, vec!["$1,2"]);
    let c = a.counters();
    assert_eq!((c.too_long, c.lines), (1, 2));
    // Exactly the limit is kept; one more byte is not.
    let mut b = LineAssembler::new(4);
    let mut out = Vec::new();
    b.push(b"abcd\nabcde\n", &mut out);
    assert_eq!(out, vec!["abcd"]);
    assert_eq!(b.counters().too_long, 1);
}

#[test]
fn assembler_drops_non_utf8() {
    let mut a = LineAssembler::default();
    let mut out = Vec::new();
    a.push(b"\xFF\xFE\x00garbage\n$1,2\n", &mut out);
    assert_eq!(out, vec!["$1,2"]);
    assert_eq!(a.counters().not_utf8, 1);
}

#[test]
fn decoder_counts_every_kind_of_dropped_line() {
    let mut d = TiltDecoder::new(Protocol::Jewell, 128);
    let mut stream = Vec::new();
    stream.extend_from_slice(JEWELL_DOC.as_bytes());
    stream.extend_from_slice(b"\r\n");
    stream.extend_from_slice(JEWELL_DOC.replace("*57", "*00").as_bytes());
    stream.extend_from_slice(b"\r\nhello world\r\n\xC3\x28\r\n");
    stream.extend_from_slice(&[b'x'; 500]);
    stream.extend_from_slice(b"\r\n$0.5,-0.25,20.0,N9\r\n");
    stream.extend_from_slice(&JEWELL_REAL.as_bytes()[..20]);
    let readings = d.push(&stream);
    assert_eq!(readings.len(), 2);
    match &readings[1] {
        TiltReading::Angles(r) => assert_eq!((r.x_deg, r.y_deg), (0.5, -0.25)),
        other => panic!("{other:?}"),
    }
    // The rest of the partial line arrives later.
    let readings = d.push(&JEWELL_REAL.as_bytes()[20..]);
    assert!(readings.is_empty());
    let readings = d.push(b"\r\n");
    assert_eq!(readings.len(), 1);
    let c = d.counters();
    assert_eq!(c.readings, 3);
    assert_eq!(c.bad_checksum, 1);
    assert_eq!(c.garbage, 1);
    assert_eq!(c.not_utf8, 1);
    assert_eq!(c.too_long, 1);
    assert_eq!(c.lines, 7);
}

#[test]
fn decoder_generic_protocol_gives_counts() {
    let mut d = TiltDecoder::new(Protocol::Generic(tlt_config(true)), 64);
    let r = d.push(b"$TLT,33234,26055,21.5*79\n");
    assert_eq!(
        r,
        vec![TiltReading::Counts(
            compassd::drivers::tiltbridge::CountsReading {
                x_counts: 33234.0,
                y_counts: 26055.0,
                temperature_c: Some(21.5)
            }
        )]
    );
    assert!(d.push(b"$TLT,1,2,3*00\n").is_empty());
    assert!(matches!(
        d.last_error(),
        Some(LineError::BadChecksum { .. })
    ));
}

// ---- calibration ----

fn fredericks_x() -> Curve {
    // Fredericks AN 1005 dual-axis +-20 deg example, X axis.
    Curve::linear_from_readings(26055.0, 33234.0, 40379.0, 20.0).unwrap()
}

#[test]
fn linear_from_fredericks_readings_gives_358_1_counts_per_degree() {
    let curve = fredericks_x();
    match curve {
        Curve::Linear {
            zero_counts,
            counts_per_deg,
        } => {
            assert_eq!(zero_counts, 33234.0);
            assert!((counts_per_deg - 358.1).abs() < 1e-12, "{counts_per_deg}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(curve.angle_deg('X', 33234.0), Ok(0.0));
    // The sensor is not symmetric: +L reads 19.95 deg and -L -20.05 deg.
    let plus = curve.angle_deg('X', 40379.0).unwrap();
    let minus = curve.angle_deg('X', 26055.0).unwrap();
    assert!((plus - 19.952_527_227_031_553).abs() < 1e-9, "{plus}");
    assert!((minus - -20.047_472_772_968_444).abs() < 1e-9, "{minus}");
    assert!(Curve::linear_from_readings(1.0, 1.0, 1.0, 20.0).is_err());
    assert!(Curve::linear_from_readings(1.0, 2.0, 3.0, 0.0).is_err());
}

#[test]
fn table_interpolates_piecewise_and_refuses_outside_it() {
    let curve = Curve::Table {
        points: vec![[26055.0, -20.0], [33234.0, 0.0], [40379.0, 20.0]],
    };
    curve.validate().unwrap();
    assert_eq!(curve.angle_deg('X', 40379.0), Ok(20.0));
    assert_eq!(curve.angle_deg('X', 26055.0), Ok(-20.0));
    assert_eq!(curve.angle_deg('X', 36806.5), Ok(10.0));
    assert_eq!(curve.angle_deg('X', 29644.5), Ok(-10.0));
    assert_eq!(
        curve.angle_deg('Y', 41000.0),
        Err(TiltCalError::OutsideTable {
            axis: 'Y',
            counts: 41000.0,
            min: 26055.0,
            max: 40379.0
        })
    );
    // Decreasing angles are fine; non-monotonic ones are not.
    assert!(Curve::Table {
        points: vec![[0.0, 5.0], [10.0, -5.0]]
    }
    .validate()
    .is_ok());
    assert!(Curve::Table {
        points: vec![[0.0, 0.0], [10.0, 5.0], [20.0, 4.0]]
    }
    .validate()
    .is_err());
    assert!(Curve::Table {
        points: vec![[10.0, 0.0], [0.0, 5.0]]
    }
    .validate()
    .is_err());
    // A one-point table (unvalidated) gives an error, not a panic.
    let one = Curve::Table {
        points: vec![[10.0, 1.0]],
    };
    assert!(one.validate().is_err());
    assert!(one.angle_deg('X', 10.0).is_err());
}

#[test]
fn polynomial_curve() {
    let curve = Curve::Polynomial {
        zero_counts: 33234.0,
        coeffs: vec![0.1, 1.0 / 358.1, 0.0, 1e-9],
    };
    curve.validate().unwrap();
    // x = 1000: 0.1 + 1000/358.1 + 1e-9 * 1e9.
    let a = curve.angle_deg('X', 34234.0).unwrap();
    assert!(
        (a - (0.1 + 2.792_516_056_967_327 + 1.0)).abs() < 1e-12,
        "{a}"
    );
    assert!(Curve::Polynomial {
        zero_counts: 0.0,
        coeffs: vec![1.0]
    }
    .validate()
    .is_err());
}

fn linear_axis(beta0: Option<f64>) -> AxisCalibration {
    AxisCalibration {
        curve: Curve::Linear {
            zero_counts: 33234.0,
            counts_per_deg: 358.1,
        },
        range_deg: 45.0,
        cross_axis_beta0_deg: beta0,
    }
}

#[test]
fn cross_axis_correction_restores_the_scale_lost_to_the_other_axis_tilt() {
    let cal = InclinometerCal {
        x: linear_axis(Some(4.0)),
        y: linear_axis(None),
        map: AxisMap::default(),
    };
    // True X = 10 deg, Y = 30 deg: X's scale is k0 cos(30 - 4) instead of
    // k0 cos(0 - 4), a ratio of 0.900988809756194.
    let x_counts = 33234.0 + 10.0 * 358.1 * 0.900_988_809_756_194;
    let y_counts = 33234.0 + 30.0 * 358.1;
    let a = cal.angles(x_counts, y_counts).unwrap();
    assert!((a.forward_deg - 10.0).abs() < 1e-9, "{}", a.forward_deg);
    assert!((a.side_deg - 30.0).abs() < 1e-9, "{}", a.side_deg);
    // Without correction X would read 9.0099 deg.
    let plain = InclinometerCal {
        x: linear_axis(None),
        ..cal.clone()
    };
    let a = plain.angles(x_counts, y_counts).unwrap();
    assert!((a.forward_deg - 9.009_888_097_561_94).abs() < 1e-9);
    // At beta = 0 the correction is none.
    assert_eq!(cal.x.cross_axis_factor(0.0), 1.0);
}

#[test]
fn cross_axis_correction_on_both_axes_converges() {
    let cal = InclinometerCal {
        x: linear_axis(Some(4.0)),
        y: linear_axis(Some(4.0)),
        map: AxisMap::default(),
    };
    let k = |beta: f64| (beta - 4.0_f64).to_radians().cos() / 4.0_f64.to_radians().cos();
    let (x_true, y_true) = (-25.0, 35.0);
    let x_counts = 33234.0 + x_true * 358.1 * k(y_true);
    let y_counts = 33234.0 + y_true * 358.1 * k(x_true);
    let a = cal.angles(x_counts, y_counts).unwrap();
    assert!((a.forward_deg - x_true).abs() < 1e-9, "{}", a.forward_deg);
    assert!((a.side_deg - y_true).abs() < 1e-9, "{}", a.side_deg);
}

#[test]
fn readings_outside_the_range_are_flagged_not_used() {
    let mut cal = InclinometerCal {
        x: linear_axis(None),
        y: linear_axis(None),
        map: AxisMap::default(),
    };
    cal.x.range_deg = 15.0;
    assert_eq!(
        cal.angles(33234.0 + 20.0 * 358.1, 33234.0),
        Err(TiltCalError::OutOfRange {
            axis: 'X',
            angle_deg: 20.0,
            range_deg: 15.0
        })
    );
    assert!(cal.angles(33234.0 + 14.0 * 358.1, 33234.0).is_ok());
    assert_eq!(
        cal.angles(f64::NAN, 0.0),
        Err(TiltCalError::NotFinite { axis: 'X' })
    );
    assert!(cal.from_sensor_angles(1.0, 46.0).is_err());
}

#[test]
fn axis_map_picks_forward_and_signs() {
    let cal = InclinometerCal {
        x: linear_axis(None),
        y: linear_axis(None),
        map: AxisMap {
            forward: ForwardAxis::Y,
            invert_forward: false,
            invert_side: true,
        },
    };
    // X = 5 deg, Y = -2 deg: forward is Y, side is -X.
    let a = cal.from_sensor_angles(5.0, -2.0).unwrap();
    assert_eq!((a.forward_deg, a.side_deg), (-2.0, -5.0));
}

#[test]
fn calibration_from_toml() {
    let cal: InclinometerCal = toml::from_str(
        r#"
        [x]
        range_deg = 20.0
        cross_axis_beta0_deg = 4.0
        curve = { kind = "linear", zero_counts = 33234.0, counts_per_deg = 358.1 }
        [y]
        range_deg = 20.0
        curve = { kind = "table", points = [[26055.0, -20.0], [33234.0, 0.0], [40379.0, 20.0]] }
        [map]
        forward = "x"
        "#,
    )
    .unwrap();
    cal.validate().unwrap();
    let a = cal.angles(33234.0, 36806.5).unwrap();
    assert_eq!(a.side_deg, 10.0);
    assert!(toml::from_str::<InclinometerCal>("[x]\nrange_deg = 1\nbogus = 2\n").is_err());
}
