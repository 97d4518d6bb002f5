//! Raw-event recordings: the versioned line format `compassd --record`
//! writes at the `SensorSource` boundary, its reader, and the replay of one
//! through the core that gives back the reports the daemon published (same
//! `seq`, values, flags and `time`). `docs/recordings.md` is the contract.
//!
//! Each line is one record, comma-separated, its kind first:
//! a header (`compassd-events,1` and `config,DIGEST,NAME`), the core's
//! start state (`sensitivity`, `iron`, `deviation`, `declination`,
//! `expected`, `damping` at time 0), then in the order they happened the
//! acquisition cycles (`cycle` and its events: `mag.*`, `tilt.*`, `gyro`,
//! `motion`, `truth`, or `error`), the changes sent to the core between
//! cycles (the same state kinds, and `gps` for a fix's speed and course),
//! and `lost,N` where the writer fell behind. Numbers are written with
//! Rust's shortest round-trip formatting, so a replay sees bit-identical
//! inputs.
//!
//! Pure: text in, values out. The file and the writer thread belong to the
//! shell (`daemon::record`). A hand-written format, because it is lines of
//! numbers whose exact round trip matters more than any schema, and every
//! error must name its line.
//!
//! `types` holds the values, `write` and `read` the two directions; this
//! module replays.

mod read;
mod types;
mod write;

pub use read::{parse, parse_bytes};
pub use types::{digest, is_raw_log, Header, RawLog, RawLogError, Start, MAGIC, VERSION};
pub use write::{end_line, header_text, write_record};

use crate::acquisition::apply_command;
use crate::acquisition::feed;
use crate::acquisition::wall_stamp;
use crate::acquisition::CycleRecord;
use crate::acquisition::Record;
use crate::acquisition::SensorEvent;
use crate::core::{Attitude, Compass, CompassConfig};
use crate::recording::Row;

/// One replayed report and its wall-clock time (UNIX seconds), as the
/// daemon stamped it.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    pub att: Attitude,
    pub unix_s: f64,
}

/// The core's configuration for replaying `log`: `cfg` (from the
/// configuration given) with the recording's start state.
pub fn replay_config(log: &RawLog, mut cfg: CompassConfig) -> CompassConfig {
    log.header.start.apply(&mut cfg);
    cfg
}

/// Runs a recording through the core as the sensor loop did: each change
/// applied where it happened, each cycle's events fed in order, each
/// report stamped with the cycle's wall clock. `cfg` is the configuration
/// with the start state already in it ([`replay_config`]).
pub fn replay(log: &RawLog, cfg: CompassConfig) -> Vec<Replayed> {
    let mut out = Vec::new();
    replay_each(log, cfg, |r| out.push(r));
    out
}

/// [`replay`] one report at a time, handed to `sink` as the core makes it
/// (nothing else is kept).
pub fn replay_each(log: &RawLog, cfg: CompassConfig, mut sink: impl FnMut(Replayed)) {
    run(log, cfg, |c, att| {
        sink(Replayed {
            unix_s: wall_stamp(c.wall_s, c.mono_s, att.t_s),
            att,
        })
    });
}

/// The replay loop: `sink` gets each report with the cycle that made it.
fn run(log: &RawLog, cfg: CompassConfig, mut sink: impl FnMut(&CycleRecord, Attitude)) {
    let mut compass = Compass::new(cfg);
    for r in &log.records {
        match r {
            Record::Command { t_s, command } => {
                apply_command(&mut compass, command.clone(), *t_s);
            }
            Record::Cycle(c) => {
                // Strap requests were acted on by the source when live.
                while compass.poll_action().is_some() {}
                if c.error.is_none() {
                    feed(&mut compass, c.events.clone(), |att, _| sink(c, att));
                }
            }
            Record::Lost(_) => {}
        }
    }
}

/// A recording as plain CSV rows ([`crate::recording::Writer`]'s columns),
/// one per report: the core's field after set/reset and mounting (body
/// frame, microtesla, before calibration), its pitch and roll, and the
/// cycle's last gyro rate turned into the body frame. Fit or replay them
/// with the identity mounting. `cfg` as for [`replay`].
pub fn to_rows(log: &RawLog, cfg: CompassConfig) -> Vec<Row> {
    let gyro_mounting = cfg.accel_mounting;
    let mut rows = Vec::new();
    run(log, cfg, |c, att| {
        let gyro = c.events.iter().rev().find_map(|(_, e)| match e {
            SensorEvent::Gyro(g) => {
                let b = gyro_mounting.to_body(&nalgebra::Vector3::from(*g));
                Some([b.x, b.y, b.z])
            }
            _ => None,
        });
        rows.push(Row {
            t_s: att.t_s,
            mag: att.raw_body_ut,
            accel: None,
            gyro_dps: gyro,
            pitch_roll_deg: Some((att.pitch_deg, att.roll_deg)),
            heading_ref_deg: None,
        })
    });
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acquisition::{CoreCommand, Truth};
    use crate::core::sample::StrapState;
    use crate::core::{
        DeclinationSource, ExpectedField, IronCorrection, MagSample, MotionAid, TiltSample,
    };

    fn cycle(now: f64, events: Vec<(f64, SensorEvent)>) -> Record {
        Record::Cycle(CycleRecord {
            now_s: now,
            wall_s: 1_797_000_000.0 + now + 0.000_123,
            mono_s: now + 0.000_123,
            events,
            error: None,
        })
    }

    fn sample_log_text() -> (String, CompassConfig) {
        let mut cfg = CompassConfig {
            sensitivity_per_ut: [0.0123, 0.0121, 0.0125],
            iron: Some(IronCorrection {
                offset_ut: [1.5, -2.25, 0.1],
                matrix: [[1.01, 0.02, 0.0], [0.02, 0.99, 0.0], [0.0, 0.0, 1.0]],
                residual_ut: 0.3,
            }),
            declination: Some((-0.7345678901234567, DeclinationSource::Model)),
            expected_field: Some(ExpectedField {
                total_ut: 48.9,
                dip_deg: 66.1,
            }),
            ..CompassConfig::default()
        };
        cfg.deviation.coeffs_deg = [0.1, 0.2, -0.3, 0.0, 1e-17];
        let mut text = header_text("sim.toml, with a comma", &cfg);
        let records = vec![
            cycle(
                0.0,
                vec![
                    (
                        0.0,
                        SensorEvent::Motion(MotionAid {
                            sog_mps: 6.0 * 1852.0 / 3600.0,
                            cog_deg: None,
                        }),
                    ),
                    (
                        0.0,
                        SensorEvent::Tilt(TiltSample::Inclinometer {
                            forward_deg: 1.25,
                            side_deg: -0.1,
                        }),
                    ),
                    (
                        0.0,
                        SensorEvent::Truth(Truth {
                            heading_deg: 44.0,
                            mheading_deg: 45.0,
                            pitch_deg: 0.0,
                            roll_deg: 1.0,
                        }),
                    ),
                    (
                        0.0,
                        SensorEvent::Mag(MagSample::SetReset {
                            set: [0.3, -0.01, 0.5],
                            reset: [-0.29, 0.02, -0.49],
                        }),
                    ),
                ],
            ),
            Record::Command {
                t_s: 0.05,
                command: CoreCommand::SetDeclination(Some((1.0, DeclinationSource::GpsModel))),
            },
            Record::Command {
                t_s: 0.06,
                command: CoreCommand::Motion(MotionAid {
                    sog_mps: 2.0,
                    cog_deg: Some(350.5),
                }),
            },
            Record::Lost(3),
            cycle(
                0.1,
                vec![
                    (0.1, SensorEvent::Gyro([0.1, -0.2, 3.0])),
                    (0.1, SensorEvent::Tilt(TiltSample::Accel([0.0, 0.1, -0.98]))),
                    (
                        0.1,
                        SensorEvent::Mag(MagSample::Single {
                            state: StrapState::Reset,
                            value: [0.1, 0.2, 0.3],
                        }),
                    ),
                ],
            ),
            Record::Cycle(CycleRecord {
                now_s: 0.2,
                wall_s: 1.0,
                mono_s: 0.2,
                events: vec![],
                error: Some("mag: i2c timeout, again".into()),
            }),
            cycle(
                0.3,
                vec![(0.3, SensorEvent::Mag(MagSample::FieldUt([20.0, 0.0, 45.0])))],
            ),
            Record::Command {
                t_s: 0.35,
                command: CoreCommand::SetIron(None),
            },
        ];
        for r in &records {
            write_record(&mut text, r);
        }
        text.push_str(&end_line(4, 3));
        (text, cfg)
    }

    #[test]
    fn a_written_recording_reads_back_bit_for_bit() {
        let (text, cfg) = sample_log_text();
        assert!(is_raw_log(&text));
        let log = parse("r.events", &text).unwrap();
        assert_eq!(log.header.version, 1);
        assert_eq!(log.header.digest, digest(&cfg));
        assert_eq!(log.header.config_name, "sim.toml, with a comma");
        assert_eq!(log.header.start, Start::of(&cfg));
        assert_eq!(log.cycles(), 4);
        assert_eq!(log.lost(), 3);
        // Writing what was read gives the same text.
        let mut again = header_text("sim.toml, with a comma", &cfg);
        for r in &log.records {
            write_record(&mut again, r);
        }
        again.push_str(&end_line(4, 3));
        assert_eq!(again, text);
        let Record::Cycle(c) = &log.records[5] else {
            panic!("{:?}", log.records[5])
        };
        assert_eq!(c.error.as_deref(), Some("mag: i2c timeout, again"));
        assert!(
            text.contains("\ndeclination,0,-0.7345678901234567,model\n"),
            "{text}"
        );
        assert!(text.contains("\nmotion,0,3.0866666666666664,\n"), "{text}");
    }

    #[test]
    fn a_replay_applies_the_start_state_and_stamps_the_wall_clock() {
        let (text, cfg) = sample_log_text();
        let log = parse("r.events", &text).unwrap();
        let rcfg = replay_config(&log, CompassConfig::default());
        assert_eq!(digest(&rcfg), digest(&cfg));
        let out = replay(&log, rcfg);
        // Three cycles with a magnetometer sample, one failed.
        assert_eq!(out.iter().map(|r| r.att.seq).collect::<Vec<_>>(), [1, 2, 3]);
        // Stamped with the wall clock less the report's age at the read.
        assert_eq!(out[0].unix_s, (1_797_000_000.0 + 0.000_123) - 0.000_123);
        assert_eq!(out[0].att.declination_deg, Some(-0.7345678901234567));
        assert_eq!(out[1].att.declination_deg, Some(1.0));
        assert!(!out[1].att.flags.uncalibrated);
        // The last change came after the last cycle: no report saw it.
        assert!(!out[2].att.flags.uncalibrated);
    }

    #[test]
    fn rows_for_a_fit_hold_the_body_field_tilt_and_gyro() {
        let (text, _) = sample_log_text();
        let log = parse("r.events", &text).unwrap();
        let cfg = replay_config(&log, CompassConfig::default());
        let reports = replay(&log, cfg.clone());
        let rows = to_rows(&log, cfg);
        assert_eq!(rows.len(), reports.len());
        for (row, r) in rows.iter().zip(&reports) {
            assert_eq!(row.mag, r.att.raw_body_ut);
            assert_eq!(row.pitch_roll_deg, Some((r.att.pitch_deg, r.att.roll_deg)));
        }
        // The second cycle had a gyro sample (identity mounting).
        assert_eq!(rows[0].gyro_dps, None);
        assert_eq!(rows[1].gyro_dps, Some([0.1, -0.2, 3.0]));
        // The last report's field came in microtesla.
        assert_eq!(rows[2].mag, [20.0, 0.0, 45.0]);
    }

    #[test]
    fn a_recording_cut_off_mid_line_reads_up_to_its_last_whole_line() {
        let (text, _) = sample_log_text();
        let log = parse("r", &text).unwrap();
        assert!(log.ended && !log.cut_short);
        // Cut in the middle of the last mag.ut line, before the end line.
        let at = text.find("mag.ut,0.3,20,").unwrap() + "mag.ut,0.3,20,".len();
        let cut = parse("r", &text[..at]).unwrap();
        assert!(!cut.ended && cut.cut_short);
        assert_eq!(cut.cycles(), 4);
        let Record::Cycle(c) = &cut.records[cut.records.len() - 1] else {
            panic!("{:?}", cut.records.last())
        };
        assert!(c.events.is_empty(), "the half line is left out");
        // Even a last line that parses is left out without its newline
        // (a number may have lost digits); only the end line may lack it.
        let at4 = text.find("mag.ut,0.3,20,0,4").unwrap() + "mag.ut,0.3,20,0,4".len();
        let cut = parse("r", &text[..at4]).unwrap();
        assert!(cut.cut_short);
        let whole = parse("r", text.trim_end()).unwrap();
        assert!(whole.ended && !whole.cut_short);
        // A bad line with its newline is still an error.
        let e = parse("r", &format!("{}\n", &text[..at])).unwrap_err();
        assert!(e.message.starts_with("mag.ut: expected 4 fields"), "{e}");
    }

    #[test]
    fn errors_name_the_line() {
        let (text, _) = sample_log_text();
        let e = parse("r", "t,mx,my,mz\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "r:1: not a raw-event recording: expected compassd-events,1"
        );
        let e = parse("r", "compassd-events,2\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "r:1: format version 2: this compassd reads version 1"
        );
        let bad = text.replacen("tilt.accel,0.1,0,0.1,-0.98", "tilt.accel,0.1,0,x,-0.98", 1);
        let e = parse("r", &bad).unwrap_err();
        assert!(
            e.to_string()
                .ends_with(": tilt.accel field 3: \"x\" is not a number"),
            "{e}"
        );
        let line = bad.lines().position(|l| l.contains(",x,")).unwrap() + 1;
        assert_eq!(e.line, line);
        let e = parse("r", &text.replacen("gyro,", "gyrox,", 1)).unwrap_err();
        assert!(
            e.message.starts_with("unknown record kind \"gyrox\""),
            "{e}"
        );
        let e = parse("r", &text.replacen("damping,0,0\n", "", 1)).unwrap_err();
        assert_eq!(e.message, "the start state lacks its damping line");
        let e = parse_bytes("r", b"compassd-events,1\n\xff\n").unwrap_err();
        assert_eq!((e.line, e.message.as_str()), (2, "not UTF-8 text"));
    }

    #[test]
    fn a_tilt_calibration_change_reads_back_exactly() {
        use crate::core::{AccelCorrection, TiltCorrection};
        let (text, _) = sample_log_text();
        for c in [
            TiltCorrection {
                zero_offset_deg: [0.05, -0.04],
                trim_pitch_deg: 0.125,
                ..TiltCorrection::default()
            },
            TiltCorrection {
                accel: Some(AccelCorrection {
                    offset: [327.25, -246.0, 491.5],
                    matrix: [[6.1e-5, 1e-7, 0.0], [1e-7, 6.2e-5, 0.0], [0.0, 0.0, 6.0e-5]],
                    residual_g: 0.0004,
                }),
                ..TiltCorrection::default()
            },
        ] {
            let mut line = String::new();
            write_record(
                &mut line,
                &Record::Command {
                    t_s: 0.4,
                    command: CoreCommand::SetTilt(Box::new(c)),
                },
            );
            let end = text.rfind("end,").unwrap(); // ok: test
            let with = format!("{}{line}{}", &text[..end], &text[end..]);
            let log = parse("r.events", &with).unwrap(); // ok: test
            let got = log.records.iter().find_map(|r| match r {
                Record::Command {
                    command: CoreCommand::SetTilt(t),
                    ..
                } => Some(**t),
                _ => None,
            });
            assert_eq!(got, Some(c), "{line}");
        }
        // In force at start: a start line, read back into the start state.
        let cfg = CompassConfig {
            tilt: TiltCorrection {
                zero_offset_deg: [0.05, -0.04],
                trim_roll_deg: 0.5,
                ..TiltCorrection::default()
            },
            ..CompassConfig::default()
        };
        let with = format!("{}{}", header_text("sim.toml", &cfg), end_line(0, 0));
        assert!(with.contains("\ntilt,0,0.05,-0.04,0,0.5\n"), "{with}");
        let log = parse("r.events", &with).unwrap(); // ok: test
        assert_eq!(log.header.start.tilt, cfg.tilt);
        assert_eq!(replay_config(&log, CompassConfig::default()).tilt, cfg.tilt);
        let (text, _) = sample_log_text();
        assert!(!text.contains("\ntilt,"), "no tilt line without one");
    }
}
