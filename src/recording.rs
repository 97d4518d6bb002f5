//! Recordings: CSV files with one header line per `docs/interfaces.md`
//! ("Recordings"), written by `compassd --record` and read by `compassctl
//! replay`, and the offline replay of a recording through the core.
//!
//! The reader accepts the header variants found in the wild (`t_s,x_gauss,
//! y_gauss,z_gauss`, `x,y,z`, `t,mx,my,mz,ax,ay,az`, ...), converts a field
//! whose unit is named in the header to microtesla, and reports errors with
//! the file and line. A small hand-written reader, because the format is a
//! header and numbers, and the errors must name the column and line.
//!
//! Also writes recordings without blocking the caller ([`BackgroundWriter`],
//! a calibration session's raw samples) and reads plain calibration files (`offset_ut`, `matrix` and optional
//! `residual_ut`, TOML or JSON: the core's `IronCorrection`) for the
//! offline tools.

use std::io::Write;
use std::path::Path;

use crate::core::{Attitude, Compass, CompassConfig, IronCorrection, MagSample, TiltSample};

/// Time step assumed for rows of a file without a time column, seconds.
pub const DEFAULT_ROW_PERIOD_S: f64 = 0.1;

/// One row of a recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub t_s: f64,
    /// The field, sensor frame, in microtesla when the header names a
    /// physical unit ([`FieldUnit::ut_per_unit`]), else in the file's own
    /// numbers (counts, or unknown).
    pub mag: [f64; 3],
    /// Accelerometer specific force, any unit, +1 g on the axis pointing up.
    pub accel: Option<[f64; 3]>,
    /// Angular rate, degrees per second, sensor frame under the
    /// accelerometer's mounting (`gx_dps,gy_dps,gz_dps`).
    pub gyro_dps: Option<[f64; 3]>,
    /// Euler pitch and roll, degrees.
    pub pitch_roll_deg: Option<(f64, f64)>,
    /// A known heading for a compass swing, degrees.
    pub heading_ref_deg: Option<f64>,
}

/// A parsed recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub rows: Vec<Row>,
    /// The field unit the header named, if any (none: unknown, not uT).
    pub mag_unit: Option<FieldUnit>,
    /// Header columns that were not understood and were ignored.
    pub ignored_columns: Vec<String>,
}

/// Why a recording or calibration file was refused.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{file}: {message}")]
    File { file: String, message: String },
    #[error("{file}:{line}: {message}")]
    Line {
        file: String,
        line: usize,
        message: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Time(f64),
    Mag(usize, f64),
    Accel(usize),
    Gyro(usize),
    Pitch,
    Roll,
    HeadingRef,
}

/// Splits `x_gauss` into ("x", Some("gauss")); only known unit suffixes split.
fn split_unit(name: &str) -> (&str, Option<&str>) {
    const UNITS: &[&str] = &[
        "s", "ms", "gauss", "ga", "mg", "ut", "nt", "g", "mps2", "deg", "counts", "dps",
    ];
    if let Some((base, unit)) = name.rsplit_once('_') {
        if UNITS.contains(&unit) && !base.is_empty() {
            return (base, Some(unit));
        }
    }
    (name, None)
}

/// The unit of a recording's field columns, from the header suffix
/// (`mx_ut`, `x_gauss`, `x_mg` for milligauss, `x_nt`, `x_counts`) or from
/// `--unit`. A plain `mx,my,mz` (or `x,y,z`) header names none: the unit is
/// unknown, not microtesla.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FieldUnit {
    /// Microtesla (`_ut`).
    Ut,
    /// Gauss (`_gauss`, `_ga`): 100 uT.
    Gauss,
    /// Milligauss (`_mg`): 0.1 uT.
    Mg,
    /// Nanotesla (`_nt`): 0.001 uT.
    Nt,
    /// Raw sensor counts (`_counts`): a unit, but not a physical one.
    Counts,
}

impl FieldUnit {
    /// Every unit, in the order messages list them.
    pub const ALL: [FieldUnit; 5] = [
        FieldUnit::Ut,
        FieldUnit::Gauss,
        FieldUnit::Mg,
        FieldUnit::Nt,
        FieldUnit::Counts,
    ];

    /// The suffix (and `--unit` spelling).
    pub fn as_str(self) -> &'static str {
        match self {
            FieldUnit::Ut => "ut",
            FieldUnit::Gauss => "gauss",
            FieldUnit::Mg => "mg",
            FieldUnit::Nt => "nt",
            FieldUnit::Counts => "counts",
        }
    }

    /// Microtesla per unit; `None` for counts, whose scale the file does
    /// not give.
    pub fn ut_per_unit(self) -> Option<f64> {
        match self {
            FieldUnit::Ut => Some(1.0),
            FieldUnit::Gauss => Some(100.0),
            FieldUnit::Mg => Some(0.1),
            FieldUnit::Nt => Some(0.001),
            FieldUnit::Counts => None,
        }
    }

    fn from_suffix(suffix: &str) -> Option<FieldUnit> {
        match suffix {
            "ga" => Some(FieldUnit::Gauss),
            s => FieldUnit::ALL.into_iter().find(|u| u.as_str() == s),
        }
    }
}

impl std::fmt::Display for FieldUnit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for FieldUnit {
    type Err = String;
    /// `--unit`: one of the suffixes (`ga` is read as gauss).
    fn from_str(s: &str) -> Result<Self, String> {
        FieldUnit::from_suffix(&s.trim().to_ascii_lowercase()).ok_or_else(|| {
            let known: Vec<&str> = FieldUnit::ALL.iter().map(|u| u.as_str()).collect();
            format!("unknown field unit \"{s}\"; known: {}", known.join(", "))
        })
    }
}

/// Microtesla per unit of a field column: 1 for no suffix and for counts
/// (the numbers are kept as they are), `None` for a suffix that is not a
/// field unit.
fn field_scale(unit: Option<&str>) -> Option<f64> {
    match unit {
        None => Some(1.0),
        Some(u) => FieldUnit::from_suffix(u).map(|u| u.ut_per_unit().unwrap_or(1.0)),
    }
}

fn role_of(column: &str) -> Option<Role> {
    let lower = column.trim().to_ascii_lowercase();
    let (base, unit) = split_unit(&lower);
    let axis = |c: char| match c {
        'x' => Some(0),
        'y' => Some(1),
        'z' => Some(2),
        _ => None,
    };
    match base {
        "t" | "time" | "timestamp" => {
            return match unit {
                None | Some("s") => Some(Role::Time(1.0)),
                Some("ms") => Some(Role::Time(0.001)),
                _ => None,
            }
        }
        "pitch" => return Some(Role::Pitch),
        "roll" => return Some(Role::Roll),
        "heading_ref" => return Some(Role::HeadingRef),
        _ => {}
    }
    // A bare axis is the magnetometer unless its unit is gravity.
    if base.len() == 1 {
        let a = axis(base.chars().next()?)?;
        return if unit == Some("g") || unit == Some("mps2") {
            Some(Role::Accel(a))
        } else {
            Some(Role::Mag(a, field_scale(unit)?))
        };
    }
    let last = base.chars().last()?;
    // Cut at the last character's own boundary: a header may hold any
    // UTF-8, not only ASCII.
    let stem = base[..base.len() - last.len_utf8()].trim_end_matches('_');
    let a = axis(last)?;
    match stem {
        "m" | "mag" => Some(Role::Mag(a, field_scale(unit)?)),
        "a" | "acc" | "accel" => Some(Role::Accel(a)),
        // Angular rate in degrees per second only (a rad/s column is not
        // taken for one).
        "g" | "gyr" | "gyro" if unit.is_none() || unit == Some("dps") => Some(Role::Gyro(a)),
        _ => None,
    }
}

impl Recording {
    /// The recording with its field in `unit` (`--unit`): the numbers of a
    /// header that names no unit are converted to microtesla (counts are
    /// kept); a header that names another unit is an error, naming both.
    pub fn with_unit(mut self, unit: FieldUnit) -> Result<Recording, String> {
        match self.mag_unit {
            Some(u) if u == unit => Ok(self),
            Some(u) => Err(format!(
                "the header names the field unit {u}, --unit says {unit}"
            )),
            None => {
                let k = unit.ut_per_unit().unwrap_or(1.0);
                for r in &mut self.rows {
                    r.mag = r.mag.map(|v| v * k);
                }
                self.mag_unit = Some(unit);
                Ok(self)
            }
        }
    }

    /// Whether the field is in microtesla (a physical unit was named).
    pub fn field_in_ut(&self) -> bool {
        self.mag_unit.and_then(FieldUnit::ut_per_unit).is_some()
    }
}

/// Reads a recording from a file.
pub fn read_file(path: &Path) -> Result<Recording, RecordingError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| RecordingError::File {
        file: name.clone(),
        message: format!("cannot read: {}", crate::diag::io_message(&e)),
    })?;
    parse(&name, &text)
}

/// Parses recording text; `name` is used in errors.
pub fn parse(name: &str, text: &str) -> Result<Recording, RecordingError> {
    let file_err = |message: String| RecordingError::File {
        file: name.to_string(),
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((header_line, header)) = lines.next() else {
        return Err(file_err(
            "empty: expected a header line like t,mx,my,mz".into(),
        ));
    };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut roles = Vec::with_capacity(columns.len());
    let mut ignored = Vec::new();
    let mut mag_unit = None;
    let mut mag_columns = 0;
    for c in &columns {
        let r = role_of(c);
        if r.is_none() {
            ignored.push(c.to_string());
        }
        if let Some(Role::Mag(..)) = r {
            let lower = c.trim().to_ascii_lowercase();
            let unit = split_unit(&lower).1.and_then(FieldUnit::from_suffix);
            if mag_columns > 0 && unit != mag_unit {
                return Err(RecordingError::Line {
                    file: name.to_string(),
                    line: header_line,
                    message: format!("header {header:?}: the field columns name different units"),
                });
            }
            mag_unit = unit;
            mag_columns += 1;
        }
        roles.push(r);
    }
    let has = |pred: &dyn Fn(&Role) -> bool| roles.iter().flatten().filter(|r| pred(r)).count();
    for a in 0..3 {
        let n = has(&|r| matches!(r, Role::Mag(i, _) if *i == a));
        if n != 1 {
            return Err(RecordingError::Line {
                file: name.to_string(),
                line: header_line,
                message: format!(
                    "header {header:?}: expected one magnetometer column per axis \
                     (mx,my,mz or x,y,z, optionally with a unit such as x_gauss)"
                ),
            });
        }
    }
    let accel_cols = has(&|r| matches!(r, Role::Accel(_)));
    if accel_cols != 0 && accel_cols != 3 {
        return Err(RecordingError::Line {
            file: name.to_string(),
            line: header_line,
            message: format!("header {header:?}: accelerometer columns need all of ax,ay,az"),
        });
    }
    let gyro_cols = has(&|r| matches!(r, Role::Gyro(_)));
    if gyro_cols != 0 && gyro_cols != 3 {
        return Err(RecordingError::Line {
            file: name.to_string(),
            line: header_line,
            message: format!("header {header:?}: gyro columns need all of gx_dps,gy_dps,gz_dps"),
        });
    }
    let pitch_roll = (has(&|r| *r == Role::Pitch), has(&|r| *r == Role::Roll));
    if pitch_roll.0 != pitch_roll.1 {
        return Err(RecordingError::Line {
            file: name.to_string(),
            line: header_line,
            message: format!("header {header:?}: pitch and roll come together"),
        });
    }

    let mut rows = Vec::new();
    for (line, l) in lines {
        let fields: Vec<&str> = l.split(',').map(str::trim).collect();
        if fields.len() != columns.len() {
            return Err(RecordingError::Line {
                file: name.to_string(),
                line,
                message: format!(
                    "expected {} fields ({header}), found {}",
                    columns.len(),
                    fields.len()
                ),
            });
        }
        let mut row = Row {
            t_s: rows.len() as f64 * DEFAULT_ROW_PERIOD_S,
            mag: [0.0; 3],
            accel: None,
            gyro_dps: None,
            pitch_roll_deg: None,
            heading_ref_deg: None,
        };
        let mut accel = [0.0; 3];
        let mut gyro = [0.0; 3];
        let (mut pitch, mut roll) = (0.0, 0.0);
        for ((field, role), column) in fields.iter().zip(&roles).zip(&columns) {
            let Some(role) = role else { continue };
            let v: f64 = match field.parse::<f64>() {
                Ok(v) if v.is_finite() => v,
                _ => {
                    return Err(RecordingError::Line {
                        file: name.to_string(),
                        line,
                        message: format!("column {column}: {field:?} is not a number"),
                    })
                }
            };
            match *role {
                Role::Time(scale) => row.t_s = v * scale,
                Role::Mag(a, scale) => row.mag[a] = v * scale,
                Role::Accel(a) => accel[a] = v,
                Role::Gyro(a) => gyro[a] = v,
                Role::Pitch => pitch = v,
                Role::Roll => roll = v,
                Role::HeadingRef => row.heading_ref_deg = Some(v),
            }
        }
        if accel_cols == 3 {
            row.accel = Some(accel);
        }
        if gyro_cols == 3 {
            row.gyro_dps = Some(gyro);
        }
        if pitch_roll.0 > 0 {
            row.pitch_roll_deg = Some((pitch, roll));
        }
        rows.push(row);
    }
    Ok(Recording {
        rows,
        mag_unit,
        ignored_columns: ignored,
    })
}

/// Runs rows through the core: the same pipeline as the daemon, one report
/// per row. Gyro rates (`gx_dps,gy_dps,gz_dps`) go in first when present,
/// which makes the core gyro-aided; tilt comes from `ax,ay,az` when present,
/// else from `pitch,roll`; without either the core assumes level and flags
/// `tilt_stale`.
pub fn replay(rows: &[Row], cfg: CompassConfig) -> Vec<Attitude> {
    let mut out = Vec::with_capacity(rows.len());
    replay_each(rows, cfg, |a| {
        out.push(a);
        true
    });
    out
}

/// [`replay`] one report at a time: `sink` gets each report as the core
/// makes it and returns false to stop. Nothing but the core's own state is
/// kept, so a long recording replays in the memory of its rows.
pub fn replay_each(rows: &[Row], cfg: CompassConfig, mut sink: impl FnMut(Attitude) -> bool) {
    let mut compass = Compass::new(cfg);
    for r in rows {
        if let Some(g) = r.gyro_dps {
            compass.handle_gyro(g, r.t_s);
        }
        if let Some(a) = r.accel {
            compass.handle_tilt(TiltSample::Accel(a), r.t_s);
        } else if let Some((pitch_deg, roll_deg)) = r.pitch_roll_deg {
            compass.handle_tilt(
                TiltSample::Euler {
                    pitch_deg,
                    roll_deg,
                },
                r.t_s,
            );
        }
        compass.handle_mag(MagSample::FieldUt(r.mag), r.t_s);
        while let Some(a) = compass.poll_report() {
            if !sink(a) {
                return;
            }
        }
        // Strap requests mean nothing offline.
        while compass.poll_action().is_some() {}
    }
}

/// Writes recordings: `t,mx_ut,my_ut,mz_ut,pitch,roll` with the core's field after
/// set/reset and mounting (body frame, microtesla, before calibration) and
/// its tilt, and with [`Writer::with_gyro`] the angular rate
/// `gx_dps,gy_dps,gz_dps` in the same body frame. Replay such a file with
/// the identity mounting.
pub struct Writer<W: Write> {
    out: W,
    gyro: bool,
}

/// The header the writer emits.
pub const WRITER_HEADER: &str = "t,mx_ut,my_ut,mz_ut,pitch,roll";
/// The header of a writer with gyro columns.
pub const WRITER_HEADER_GYRO: &str = "t,mx_ut,my_ut,mz_ut,pitch,roll,gx_dps,gy_dps,gz_dps";

impl<W: Write> Writer<W> {
    pub fn new(mut out: W) -> std::io::Result<Writer<W>> {
        writeln!(out, "{WRITER_HEADER}")?;
        Ok(Writer { out, gyro: false })
    }

    /// A writer whose rows carry the angular rate too.
    pub fn with_gyro(mut out: W) -> std::io::Result<Writer<W>> {
        writeln!(out, "{WRITER_HEADER_GYRO}")?;
        Ok(Writer { out, gyro: true })
    }

    pub fn write(&mut self, a: &Attitude) -> std::io::Result<()> {
        self.write_row(a, None)
    }

    /// One row; `gyro_dps` is the body-frame rate, required by a writer
    /// [`with_gyro`](Writer::with_gyro) and ignored by one without.
    pub fn write_row(&mut self, a: &Attitude, gyro_dps: Option<[f64; 3]>) -> std::io::Result<()> {
        // Refused before anything is written: no half rows.
        let gyro = match (self.gyro, gyro_dps) {
            (false, _) => None,
            (true, Some(g)) => Some(g),
            (true, None) => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    "a recording with gyro columns needs a rate in every row",
                ))
            }
        };
        let [x, y, z] = a.raw_body_ut;
        write!(
            self.out,
            "{:.6},{x:.4},{y:.4},{z:.4},{:.4},{:.4}",
            a.t_s, a.pitch_deg, a.roll_deg
        )?;
        if let Some([gx, gy, gz]) = gyro {
            write!(self.out, ",{gx:.4},{gy:.4},{gz:.4}")?;
        }
        writeln!(self.out)
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

/// A recording written on its own thread (file writes block): [`push`]
/// never waits; when the writer falls behind by more than the queue, rows
/// are left out.
///
/// [`push`]: BackgroundWriter::push
pub struct BackgroundWriter {
    tx: Option<std::sync::mpsc::SyncSender<Attitude>>,
    path: std::path::PathBuf,
}

impl BackgroundWriter {
    /// Creates `path` (never replacing a file) with the [`Writer`] header
    /// and starts the writer thread; `what` names the recording in logs.
    pub fn create(
        path: std::path::PathBuf,
        what: &str,
        queue_rows: usize,
    ) -> Result<BackgroundWriter, String> {
        let io = crate::diag::io_message;
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| format!("{}: cannot create: {}", path.display(), io(&e)))?;
        let mut writer = Writer::new(std::io::BufWriter::new(file))
            .map_err(|e| format!("{}: {}", path.display(), io(&e)))?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Attitude>(queue_rows);
        let shown = path.display().to_string();
        let what = what.to_string();
        std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                for a in rx {
                    if let Err(e) = writer.write(&a) {
                        tracing::error!("{shown}: {what} stopped: {}", io(&e));
                        return;
                    }
                }
                if let Err(e) = writer.flush() {
                    tracing::error!("{shown}: {}", io(&e));
                }
            })
            .map_err(|e| format!("recorder thread: {}", io(&e)))?;
        Ok(BackgroundWriter { tx: Some(tx), path })
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queues one report; a full queue leaves it out, a stopped writer
    /// ends the recording.
    pub fn push(&mut self, a: &Attitude) {
        if let Some(tx) = &self.tx {
            match tx.try_send(a.clone()) {
                Ok(()) | Err(std::sync::mpsc::TrySendError::Full(_)) => {}
                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => self.tx = None,
            }
        }
    }
}

/// Keeps the newest `keep` recordings `<prefix>*.csv` in `dir` (their
/// names sort by time) and removes the older ones.
pub fn prune(dir: &Path, prefix: &str, keep: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut names: Vec<String> = entries
        .flatten()
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter(|n| n.starts_with(prefix) && n.ends_with(".csv"))
        .collect();
    names.sort();
    let excess = names.len().saturating_sub(keep);
    for n in names.iter().take(excess) {
        let _ = std::fs::remove_file(dir.join(n));
    }
}

/// Parses a plain calibration (`offset_ut` + `matrix`, optional
/// `residual_ut`): JSON when it starts with `{`, TOML otherwise. Files are
/// read by [`crate::offline::load_calibration_any`], which also takes the
/// store's format. Parses calibration text; `name` is used in errors.
pub fn parse_calibration(name: &str, text: &str) -> Result<IronCorrection, RecordingError> {
    let cal: IronCorrection = if text.trim_start().starts_with('{') {
        serde_json::from_str(text).map_err(|e| RecordingError::Line {
            file: name.to_string(),
            line: e.line(),
            message: e.to_string(),
        })?
    } else {
        toml::from_str(text).map_err(|e| RecordingError::Line {
            file: name.to_string(),
            line: e
                .span()
                .map(|s| crate::diag::line_of(text, s.start))
                .unwrap_or(1),
            message: e.message().trim().to_string(),
        })?
    };
    if !cal.is_finite() {
        return Err(RecordingError::File {
            file: name.to_string(),
            message: "offset_ut and matrix must be finite numbers".into(),
        });
    }
    Ok(cal)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/mag");

    #[test]
    fn prune_keeps_the_newest_recordings_of_the_prefix_only() {
        let dir = tempfile::tempdir().unwrap(); // ok: test
        let names = [
            "calibration-20260101T000000Z-level.csv",
            "calibration-20260102T000000Z-3d.csv",
            "calibration-20260103T000000Z-swing.csv",
            "calibration.toml",
            "other-20250101.csv",
        ];
        for n in names {
            std::fs::write(dir.path().join(n), "t,mx,my,mz\n").unwrap(); // ok: test
        }
        prune(dir.path(), "calibration-", 2);
        let mut left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap() // ok: test
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, &names[1..]);
    }

    #[test]
    fn a_background_recording_reads_back_and_never_replaces_a_file() {
        let dir = tempfile::tempdir().unwrap(); // ok: test
        let path = dir.path().join("rec.csv");
        let mut w = BackgroundWriter::create(path.clone(), "test recording", 16).unwrap(); // ok: test
        assert_eq!(w.path(), path);
        let mut a = crate::core::Attitude {
            seq: 0,
            t_s: 0.5,
            heading_deg: None,
            mheading_deg: 0.0,
            compass_heading_deg: 0.0,
            pitch_deg: 1.5,
            roll_deg: -2.0,
            declination_deg: None,
            declination_source: Default::default(),
            deviation_deg: 0.0,
            rot_dpm: None,
            heading_sigma_deg: 0.0,
            field_ut: 0.0,
            dip_deg: 0.0,
            field_body_ut: [0.0; 3],
            raw_body_ut: [20.0, -3.0, 45.0],
            mag_st: Default::default(),
            pitch_st: Default::default(),
            roll_st: Default::default(),
            flags: Default::default(),
            tilt_input: Default::default(),
        };
        w.push(&a);
        a.t_s = 0.6;
        w.push(&a);
        drop(w);
        // The writer thread ends when the queue's sender is dropped.
        let mut rec = None;
        for _ in 0..200 {
            let r = read_file(&path).ok().filter(|r| r.rows.len() == 2);
            if r.is_some() {
                rec = r;
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let rec = rec.expect("two rows written"); // ok: test
        assert_eq!(rec.rows[1].t_s, 0.6);
        assert_eq!(rec.rows[0].mag, [20.0, -3.0, 45.0]);
        assert_eq!(rec.rows[0].pitch_roll_deg, Some((1.5, -2.0)));
        let again = BackgroundWriter::create(path, "test recording", 16);
        assert!(again.err().is_some_and(|e| e.contains("cannot create")));
    }

    #[test]
    fn header_variants_map_to_roles() {
        let r = parse("a.csv", "t_s,x_gauss,y_gauss,z_gauss\n0.5,0.2,-0.1,0.4\n").unwrap();
        assert_eq!(r.rows.len(), 1);
        assert_eq!(r.rows[0].t_s, 0.5);
        assert_eq!(r.rows[0].mag, [20.0, -10.0, 40.0]);
        assert_eq!(r.mag_unit, Some(FieldUnit::Gauss));
        let r = parse("b.csv", "x,y,z\n1,2,3\n4,5,6\n").unwrap();
        assert_eq!(r.rows[1].t_s, DEFAULT_ROW_PERIOD_S);
        assert_eq!(r.rows[1].mag, [4.0, 5.0, 6.0]);
        let r = parse(
            "c.csv",
            "t,mx,my,mz,ax,ay,az,heading_ref,note\n1,10,20,30,0,0,1,90,x\n",
        )
        .unwrap();
        assert_eq!(r.rows[0].accel, Some([0.0, 0.0, 1.0]));
        assert_eq!(r.rows[0].heading_ref_deg, Some(90.0));
        assert_eq!(r.ignored_columns, vec!["note".to_string()]);
        let r = parse("d.csv", "t,mx,my,mz,pitch,roll\n0,1,2,3,4.5,-6\n").unwrap();
        assert_eq!(r.rows[0].pitch_roll_deg, Some((4.5, -6.0)));
    }

    /// Each field unit suffix: the microtesla it gives for one number, and
    /// the unit it reports; a plain header is unit-unknown.
    #[test]
    fn each_field_unit_suffix_converts_to_microtesla() {
        for (header, unit, ut) in [
            ("t,mx_ut,my_ut,mz_ut", Some(FieldUnit::Ut), 2.5),
            ("t,x_gauss,y_gauss,z_gauss", Some(FieldUnit::Gauss), 250.0),
            ("t,mx_ga,my_ga,mz_ga", Some(FieldUnit::Gauss), 250.0),
            ("t,mx_mg,my_mg,mz_mg", Some(FieldUnit::Mg), 0.25),
            ("t,mx_nt,my_nt,mz_nt", Some(FieldUnit::Nt), 0.0025),
            (
                "t,mx_counts,my_counts,mz_counts",
                Some(FieldUnit::Counts),
                2.5,
            ),
            ("t,mx,my,mz", None, 2.5),
            ("x,y,z", None, 2.5),
        ] {
            let text = if header.starts_with('t') {
                format!("{header}\n0,2.5,-2.5,2.5\n")
            } else {
                format!("{header}\n2.5,-2.5,2.5\n")
            };
            let r = parse("u.csv", &text).unwrap(); // ok: test
            assert_eq!(r.mag_unit, unit, "{header}");
            assert_eq!(r.rows[0].mag, [ut, -ut, ut], "{header}");
            let physical = unit.is_some_and(|u| u != FieldUnit::Counts);
            assert_eq!(r.field_in_ut(), physical, "{header}");
        }
        // --unit on a plain header converts; on a header that names another
        // unit it is an error naming both.
        let plain = parse("p.csv", "t,mx,my,mz\n0,0.5,0,-0.25\n").unwrap(); // ok: test
        let g = plain.clone().with_unit(FieldUnit::Gauss).unwrap(); // ok: test
        assert_eq!(g.rows[0].mag, [50.0, 0.0, -25.0]);
        assert!(g.field_in_ut());
        let c = plain.with_unit(FieldUnit::Counts).unwrap(); // ok: test
        assert_eq!((c.rows[0].mag[0], c.field_in_ut()), (0.5, false));
        let e = g.with_unit(FieldUnit::Ut).unwrap_err(); // ok: test
        assert_eq!(e, "the header names the field unit gauss, --unit says ut");
        assert_eq!("MG".parse::<FieldUnit>(), Ok(FieldUnit::Mg));
        assert_eq!(
            "tesla".parse::<FieldUnit>().unwrap_err(), // ok: test
            "unknown field unit \"tesla\"; known: ut, gauss, mg, nt, counts"
        );
        let e = parse("m.csv", "t,mx_ut,my_gauss,mz_ut\n").unwrap_err(); // ok: test
        assert!(e.to_string().contains("different units"), "{e}");
    }

    #[test]
    fn errors_name_file_and_line() {
        let e = parse("a.csv", "t,mx,my,mz\n0,1,2,3\n\n0.1,1,2\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "a.csv:4: expected 4 fields (t,mx,my,mz), found 3"
        );
        let e = parse("a.csv", "t,mx,my,mz\n0,1,x2,3\n").unwrap_err();
        assert_eq!(e.to_string(), "a.csv:2: column my: \"x2\" is not a number");
        let e = parse("acc.csv", "t_s,x_g,y_g,z_g\n0,0,0,-1\n").unwrap_err();
        assert!(e.to_string().starts_with("acc.csv:1: header"), "{e}");
        assert!(parse("e.csv", "")
            .unwrap_err()
            .to_string()
            .starts_with("e.csv: empty"));
    }

    #[test]
    fn writer_output_reads_back() {
        let a = Attitude {
            seq: 1,
            t_s: 1.25,
            heading_deg: None,
            mheading_deg: 10.0,
            compass_heading_deg: 10.0,
            pitch_deg: 2.5,
            roll_deg: -1.0,
            declination_deg: None,
            declination_source: Default::default(),
            deviation_deg: 0.0,
            rot_dpm: None,
            heading_sigma_deg: 0.1,
            field_ut: 50.0,
            dip_deg: 65.0,
            field_body_ut: [0.0; 3],
            raw_body_ut: [21.1309, -3.0, 45.3154],
            mag_st: Default::default(),
            pitch_st: Default::default(),
            roll_st: Default::default(),
            flags: Default::default(),
            tilt_input: Default::default(),
        };
        let mut w = Writer::new(Vec::new()).unwrap();
        w.write(&a).unwrap();
        let text = String::from_utf8(w.into_inner()).unwrap();
        assert_eq!(
            text,
            "t,mx_ut,my_ut,mz_ut,pitch,roll\n1.250000,21.1309,-3.0000,45.3154,2.5000,-1.0000\n"
        );
        let r = parse("w.csv", &text).unwrap();
        assert_eq!(r.rows[0].mag, a.raw_body_ut);
        assert_eq!(r.rows[0].pitch_roll_deg, Some((2.5, -1.0)));
    }

    #[test]
    fn gyro_columns_are_written_and_read_back() {
        let mut a = attitude_at(2.0);
        a.raw_body_ut = [20.5, -1.25, 44.0];
        let mut w = Writer::with_gyro(Vec::new()).unwrap();
        w.write_row(&a, Some([0.5, -1.0, 6.25])).unwrap();
        let e = w.write_row(&a, None).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput);
        let text = String::from_utf8(w.into_inner()).unwrap();
        assert_eq!(
            text,
            "t,mx_ut,my_ut,mz_ut,pitch,roll,gx_dps,gy_dps,gz_dps\n\
             2.000000,20.5000,-1.2500,44.0000,0.0000,0.0000,0.5000,-1.0000,6.2500\n"
        );
        let r = parse("g.csv", &text).unwrap();
        assert_eq!(r.rows[0].gyro_dps, Some([0.5, -1.0, 6.25]));
        assert_eq!(r.rows[0].mag, [20.5, -1.25, 44.0]);
        assert!(r.ignored_columns.is_empty());
        // Without gyro columns a rate is left out.
        let mut w = Writer::new(Vec::new()).unwrap();
        w.write_row(&a, Some([1.0; 3])).unwrap();
        let text = String::from_utf8(w.into_inner()).unwrap();
        assert_eq!(parse("n.csv", &text).unwrap().rows[0].gyro_dps, None);
    }

    fn attitude_at(t_s: f64) -> Attitude {
        Attitude {
            seq: 1,
            t_s,
            heading_deg: None,
            mheading_deg: 0.0,
            compass_heading_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            declination_deg: None,
            declination_source: Default::default(),
            deviation_deg: 0.0,
            rot_dpm: None,
            heading_sigma_deg: 0.0,
            field_ut: 0.0,
            dip_deg: 0.0,
            field_body_ut: [0.0; 3],
            raw_body_ut: [0.0; 3],
            mag_st: Default::default(),
            pitch_st: Default::default(),
            roll_st: Default::default(),
            flags: Default::default(),
            tilt_input: Default::default(),
        }
    }

    #[test]
    fn replay_of_a_level_turn_gives_known_headings() {
        // Level, 50 uT at dip 65: heading h has body field (H cos h, -H sin h, Z).
        let (h, z) = (
            50.0 * 65f64.to_radians().cos(),
            50.0 * 65f64.to_radians().sin(),
        );
        let rows: Vec<Row> = (0..8)
            .map(|k| {
                let hd = (k as f64 * 45.0).to_radians();
                Row {
                    t_s: k as f64,
                    mag: [h * hd.cos(), -h * hd.sin(), z],
                    accel: Some([0.0, 0.0, -1.0]),
                    gyro_dps: None,
                    pitch_roll_deg: None,
                    heading_ref_deg: None,
                }
            })
            .collect();
        let out = replay(&rows, CompassConfig::default());
        assert_eq!(out.len(), 8);
        for (k, a) in out.iter().enumerate() {
            let err = Compass::heading_error(a.mheading_deg, k as f64 * 45.0);
            assert!(err.abs() < 1e-9, "row {k}: {}", a.mheading_deg);
            assert!(!a.flags.tilt_stale);
            assert!((a.dip_deg - 65.0).abs() < 1e-9);
        }
    }

    #[test]
    fn real_recordings_parse_in_place() {
        if !Path::new(DATA).is_dir() {
            assert!(
                std::env::var_os("CI").is_none(),
                "../shared/data is missing, and CI is set: real-data tests must run"
            );
            eprintln!("skipping: ../shared/data not found");
            return;
        }
        let r = read_file(&Path::new(DATA).join("full-sphere-mag.csv")).unwrap();
        assert_eq!(r.rows.len(), 8190);
        assert_eq!(r.rows[0].t_s, 0.012559);
        // 0.241284 gauss = 24.1284 uT.
        assert!((r.rows[0].mag[0] - 24.1284).abs() < 1e-9);
        let r = read_file(&Path::new(DATA).join("mpu9250-mag3_raw.csv")).unwrap();
        assert_eq!(r.rows.len(), 541);
        assert_eq!(r.rows[0].mag, [9996.0, -9059.0, 5700.0]);
        let e = read_file(&Path::new(DATA).join("full-sphere-accel.csv")).unwrap_err();
        assert!(
            e.to_string().contains("full-sphere-accel.csv:1: header"),
            "{e}"
        );
    }

    #[test]
    fn calibration_files_in_toml_and_json() {
        let t = "offset_ut = [1.0, 2.0, 3.0]\nmatrix = [[1.1, 0, 0], [0, 0.9, 0], [0, 0, 1]]\n";
        let c = parse_calibration("c.toml", t).unwrap();
        assert_eq!(c.offset_ut, [1.0, 2.0, 3.0]);
        assert_eq!(c.matrix[0][0], 1.1);
        assert_eq!(c.matrix[1][1], 0.9);
        let j =
            r#"{"offset_ut":[1,2,3],"matrix":[[1,0.05,0],[0.05,1,0],[0,0,1]],"residual_ut":0.2}"#;
        let c = parse_calibration("c.json", j).unwrap();
        assert_eq!(c.matrix[0][1], 0.05);
        assert_eq!(c.residual_ut, 0.2);
        let e = parse_calibration("c.toml", "offset_ut = [1, 2]\nmatrix = 3\n").unwrap_err();
        assert!(e.to_string().starts_with("c.toml:1: "), "{e}");
    }

    #[test]
    fn broad_columns_give_gyro_accel_and_field_and_the_rest_is_ignored() {
        let text = "t_s,ax_mps2,ay_mps2,az_mps2,gx_dps,gy_dps,gz_dps,mx_ut,my_ut,mz_ut,qw,qx,qy,qz,movement\n\
                    0.0035,0.1,0.2,9.8,1.5,-2.5,3.5,0.4,16.1,-42.7,,,,,0\n";
        let r = parse("broad.csv", text).unwrap();
        assert_eq!(r.rows.len(), 1);
        let row = r.rows[0];
        assert_eq!(row.t_s, 0.0035);
        assert_eq!(row.accel, Some([0.1, 0.2, 9.8]));
        assert_eq!(row.gyro_dps, Some([1.5, -2.5, 3.5]));
        assert_eq!(row.mag, [0.4, 16.1, -42.7]);
        assert_eq!(r.ignored_columns, ["qw", "qx", "qy", "qz", "movement"]);
        let e = parse("g.csv", "t,mx,my,mz,gx_dps,gy_dps\n").unwrap_err();
        assert!(e.to_string().contains("gyro columns need all of"), "{e}");
        // A rate in rad/s is not taken for degrees per second.
        let r = parse(
            "r.csv",
            "t,mx,my,mz,gx_rads,gy_rads,gz_rads\n0,1,2,3,4,5,6\n",
        )
        .unwrap();
        assert_eq!(r.rows[0].gyro_dps, None);
    }

    #[test]
    fn a_header_with_non_ascii_names_is_read_not_a_panic() {
        // Found by tests/parsers_never_panic.rs: a column name ending in a
        // multi-byte character was cut inside it.
        let r = parse("u.csv", "t,mx,my,mz,temp_\u{b0}C,g\u{e9}\n0,1,2,3,20,5\n");
        assert!(r.is_ok(), "{r:?}");
    }
}
