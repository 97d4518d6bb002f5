//! compassctl: the client of compassd's Unix socket (get, watch, status,
//! calibrate) and the offline tools (replay, fit, deviation, model).
//! Readable text by default, `--json` for scripts. Exit status: 0 success,
//! 1 a reported error (a refused fit included), 2 a usage error.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use compassd::calib::CalMode;
use compassd::core::DeviationCurve;
use compassd::core::{CompassConfig, DeclinationSource};
use compassd::daemon::calibration::now_rfc3339;
use compassd::daemon::{backend, config, geo};
use compassd::offline;
use compassd::protocol::{
    Att, Cal, CalFit, CalRequest, ProfileInfo, Reply, Sim, Status, SwingPoint,
};
use compassd::{plot, recording, store};

/// The packaged socket path.
const DEFAULT_SOCKET: &str = "/run/compassd/compassd.sock";

/// Client and offline tools for compassd.
#[derive(Debug, Parser)]
#[command(name = "compassctl", version)]
struct Args {
    /// The daemon's socket. Default: $COMPASSD_SOCKET, else /run/compassd/compassd.sock.
    #[arg(long, value_name = "PATH", global = true)]
    socket: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// One current report.
    Get {
        #[arg(long)]
        json: bool,
    },
    /// Reports as they come, until interrupted.
    Watch {
        #[arg(long)]
        json: bool,
        /// At most this many reports per second.
        #[arg(long, value_name = "HZ")]
        rate: Option<f64>,
    },
    /// Sends one request line of the socket protocol as it is (see
    /// docs/interfaces.md) and prints the daemon's reply line.
    Request {
        /// The request, a JSON object, e.g. '{"cmd":"version"}'.
        json: String,
    },
    /// Health: sensors, outputs, counters, versions.
    Status {
        #[arg(long)]
        json: bool,
    },
    /// Runs the pipeline offline over a recording, one report per row.
    Replay {
        /// CSV recording (t,mx,my,mz[,ax,ay,az | ,pitch,roll][,gx_dps,gy_dps,gz_dps]),
        /// or a raw-event recording of `compassd --record` (replayed to the
        /// reports the daemon published).
        file: PathBuf,
        /// Daemon configuration supplying mounting, damping, declination, ...
        /// (for a raw-event recording: the one it was recorded with; default
        /// the built-in one, as compassd's)
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Calibration: a file from `compassctl fit --output` (or the
        /// daemon's calibration.toml), or TOML/JSON with offset_ut and matrix.
        #[arg(long, value_name = "CAL")]
        calibration: Option<PathBuf>,
        /// The field unit of a recording whose header names none: ut, gauss,
        /// mg (milligauss), nt, counts.
        #[arg(long, value_name = "UNIT")]
        unit: Option<recording::FieldUnit>,
        #[arg(long)]
        json: bool,
    },
    /// World Magnetic Model: declination, inclination, total and horizontal
    /// field and the components at a place and date.
    Model {
        /// Latitude, degrees, north positive.
        #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
        lat: f64,
        /// Longitude, degrees, east positive.
        #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
        lon: f64,
        /// Height above the WGS 84 ellipsoid, km.
        #[arg(
            long,
            value_name = "KM",
            default_value_t = 0.0,
            allow_negative_numbers = true
        )]
        alt_km: f64,
        /// YYYY-MM-DD. Default: today (UTC).
        #[arg(long, value_name = "YYYY-MM-DD", value_parser = compassd::declination::parse_date)]
        date: Option<time::Date>,
        #[arg(long)]
        json: bool,
    },
    /// Drives a calibration session in the daemon.
    Calibrate {
        /// JSON lines (the daemon's CAL reports) instead of text.
        #[arg(long, global = true)]
        json: bool,
        #[command(subcommand)]
        action: CalAction,
    },
    /// Fits a calibration from a recording, offline.
    Fit {
        /// CSV recording (t,mx,my,mz[,ax,ay,az | ,pitch,roll]).
        file: PathBuf,
        /// Daemon configuration supplying the mounting and calibration.gates.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// level (tilt-aware ellipse), 3d (ellipsoid) or sphere.
        #[arg(long, default_value = "3d", value_parser = offline::parse_fit_mode)]
        mode: CalMode,
        /// Write an accepted fit as a calibration file (calibration.file,
        /// replay --calibration).
        #[arg(long, value_name = "CAL")]
        output: Option<PathBuf>,
        /// Profile name inside the written file.
        #[arg(long, default_value = "default")]
        profile: String,
        /// Expected total field, microtesla (World Magnetic Model): judged
        /// by the gates, and a 3-D fit is scaled to it.
        #[arg(long, value_name = "UT")]
        expected_ut: Option<f64>,
        /// Where it was recorded: the expected field from the World Magnetic
        /// Model (today), unless --expected-ut gives it.
        #[arg(
            long,
            value_name = "DEG",
            allow_negative_numbers = true,
            requires = "lon"
        )]
        lat: Option<f64>,
        #[arg(
            long,
            value_name = "DEG",
            allow_negative_numbers = true,
            requires = "lat"
        )]
        lon: Option<f64>,
        /// The field unit of a recording whose header names none: ut, gauss,
        /// mg (milligauss), nt, counts. Without one, the numbers' unit is
        /// unknown: no field-strength gate, and the fit is scaled to the
        /// expected field.
        #[arg(long, value_name = "UNIT")]
        unit: Option<recording::FieldUnit>,
        /// The tilt from a separate accelerometer recording of the same run
        /// (t_s,x_g,y_g,z_g), interpolated onto the magnetometer's times.
        #[arg(long, value_name = "FILE")]
        accel: Option<PathBuf>,
        /// The accelerometer reads the gravity vector (-1 g on the axis
        /// pointing up), not the specific force (+1 g up).
        #[arg(long)]
        accel_gravity: bool,
        /// Sensor mounting of both sensors (e.g. x-forward,z-up), when no
        /// --config gives it.
        #[arg(long, value_name = "NAME", conflicts_with = "config")]
        mounting: Option<String>,
        /// Plot the raw and corrected points in the horizontal plane.
        #[arg(long, value_name = "FILE")]
        svg: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The deviation card: the table every 15 degrees, and an SVG plot.
    Deviation {
        /// A calibration file; default: the daemon's running profile.
        #[arg(long, value_name = "CAL")]
        calibration: Option<PathBuf>,
        /// Plot the fitted curve and the measured swing points.
        #[arg(long, value_name = "FILE")]
        svg: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
enum CalAction {
    /// Starts a session and follows its progress (Ctrl-C stops following;
    /// the session goes on until stop, commit or abort).
    Start {
        #[arg(long, value_parser = session_mode)]
        mode: CalMode,
        /// The profile a commit will write (e.g. motor-on).
        #[arg(long, default_value = "default")]
        profile: String,
        /// Return after the start instead of following.
        #[arg(long)]
        no_follow: bool,
    },
    /// Fits and judges what was collected.
    Stop,
    /// Saves the accepted fit as the profile, makes it active and applies it.
    Commit,
    /// Drops the session.
    Abort,
    /// The session now.
    Status,
    /// Takes the tilt at rest now as a position (tilt-flip: at a heading,
    /// then half a turn later on the same surface).
    Mark,
    /// A known magnetic heading now (swing and three-heading modes).
    Reference {
        #[arg(long, allow_hyphen_values = true, value_name = "DEG")]
        heading: f64,
    },
    /// The stored profiles with their age.
    Profiles,
    /// Makes a stored profile the active one and applies it.
    Activate { name: String },
    /// Saves the hard-iron offset that background tracking proposes into
    /// the running profile and applies it.
    AcceptProposal,
}

/// `calibrate start --mode`: a mode a session runs.
fn session_mode(text: &str) -> Result<CalMode, String> {
    CalMode::parse_among(text, &CalMode::SESSION, "mode")
}

/// A failure reported to the user: exit 1.
struct Failure(String);

impl<E: std::fmt::Display> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure(e.to_string())
    }
}

fn socket_path(arg: &Option<PathBuf>) -> PathBuf {
    if let Some(p) = arg {
        return p.clone();
    }
    match std::env::var_os("COMPASSD_SOCKET") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => PathBuf::from(DEFAULT_SOCKET),
    }
}

struct Client {
    reader: BufReader<UnixStream>,
    writer: UnixStream,
    path: PathBuf,
}

impl Client {
    fn connect(path: &Path) -> Result<Client, Failure> {
        let s = UnixStream::connect(path).map_err(|e| {
            Failure(format!(
                "{}: cannot connect: {} (is compassd running? set --socket or COMPASSD_SOCKET)",
                path.display(),
                compassd::diag::io_message(&e)
            ))
        })?;
        let writer = s.try_clone()?;
        Ok(Client {
            reader: BufReader::new(s),
            writer,
            path: path.to_path_buf(),
        })
    }

    fn send(&mut self, req: serde_json::Value) -> Result<(), Failure> {
        let mut line = req.to_string();
        line.push('\n');
        self.writer.write_all(line.as_bytes()).map_err(|e| {
            Failure(format!(
                "{}: {}",
                self.path.display(),
                compassd::diag::io_message(&e)
            ))
        })
    }

    /// The next reply line, parsed; `None` at end of stream.
    fn next(&mut self) -> Result<Option<(String, serde_json::Value)>, Failure> {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).map_err(|e| {
            let why = match e.kind() {
                // A read timeout: the daemon accepted but never answered.
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
                    "no reply from compassd within the time limit (is it hung?)".to_string()
                }
                _ => compassd::diag::io_message(&e),
            };
            Failure(format!("{}: {why}", self.path.display()))
        })?;
        if n == 0 {
            return Ok(None);
        }
        let v: serde_json::Value = serde_json::from_str(line.trim_end())
            .map_err(|e| Failure(format!("bad reply from compassd: {e}")))?;
        Ok(Some((line.trim_end().to_string(), v)))
    }

    /// One reply; an `ERROR` reply becomes a failure.
    fn reply(&mut self) -> Result<(String, serde_json::Value), Failure> {
        let Some((line, v)) = self.next()? else {
            return Err(Failure("compassd closed the connection".into()));
        };
        if v["class"] == "ERROR" {
            return Err(Failure(format!(
                "compassd: {}",
                v["message"].as_str().unwrap_or("error")
            )));
        }
        Ok((line, v))
    }
}

fn opt(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(x) => format!("{x:.decimals$}"),
        None => "-".into(),
    }
}

fn att_text(a: &Att) -> String {
    let flags = if a.flags.is_empty() {
        String::new()
    } else {
        format!("  [{}]", a.flags.join(","))
    };
    format!(
        "#{} {}  heading {}T  mag {}M  pitch {:.2}  roll {:.2}  rot {}/min  \
         sigma {:.2}  field {:.2} uT  dip {:.2}  st {}{}{}{}",
        a.seq,
        a.time,
        opt(a.heading, 2),
        opt(a.mheading, 2),
        a.pitch,
        a.roll,
        opt(a.rot, 1),
        a.heading_sigma,
        a.field_ut,
        a.dip,
        a.mag_st,
        a.pitch_st,
        a.roll_st,
        flags
    )
}

fn sim_text(s: &Sim) -> String {
    format!(
        "#{} truth    heading {:.2}T  mag {:.2}M  pitch {:.2}  roll {:.2}",
        s.seq, s.heading, s.mheading, s.pitch, s.roll
    )
}

fn status_text(s: &Status) -> String {
    let mut out = String::new();
    let mut line = |l: String| {
        out.push_str(&l);
        out.push('\n');
    };
    line(format!(
        "compassd {} (protocol {}), up {:.0} s, config {}",
        s.release, s.proto, s.uptime_s, s.config
    ));
    line(format!(
        "sensors: {} at {} Hz; {} cycles, {} errors, {} overruns{}",
        s.sensors.backend,
        s.sensors.rate_hz,
        s.sensors.cycles,
        s.sensors.cycle_errors,
        s.sensors.overruns,
        s.sensors
            .last_error
            .as_ref()
            .map(|e| format!("; last error: {e}"))
            .unwrap_or_default()
    ));
    for d in &s.sensors.devices {
        line(format!(
            "  {} {}: {} (errors {}, reopen attempts {}{})",
            d.role,
            d.device,
            d.state,
            d.errors,
            d.reopen_attempts,
            d.last_good_s
                .map(|t| format!(", last good sample at {t:.1} s"))
                .unwrap_or_default()
        ));
        if !d.flags.is_empty() {
            line(format!("    flags: {}", d.flags.join(", ")));
        }
        if let Some(e) = d.last_error.as_ref().filter(|_| !d.flags.is_empty()) {
            line(format!("    last error: {e}"));
        }
        if let Some(detail) = &d.detail {
            line(format!("    {detail}"));
        }
    }
    line(format!(
        "core: {} magnetometer samples ({} rejected), {} tilt ({} rejected), {} reports, \
         {} offset refreshes, {} offset jumps",
        s.core.mag_samples,
        s.core.mag_rejected,
        s.core.tilt_samples,
        s.core.tilt_rejected,
        s.core.reports,
        s.core.offset_refreshes,
        s.core.offset_jumps
    ));
    for l in calibration_status_text(s) {
        line(l);
    }
    line(format!(
        "declination: {}",
        match (s.declination.deg, s.declination.source) {
            (Some(d), src) => format!("{d:.2} deg ({})", source_name(src)),
            (None, _) => "unknown (no true heading)".into(),
        }
    ));
    if let Some(p) = &s.declination.position {
        line(format!(
            "  model {} for {} at {:.5}, {:.5}, {:.3} km ({} position{}): expected field {} uT, dip {} deg",
            s.declination.model.as_deref().unwrap_or("-"),
            s.declination.model_date.as_deref().unwrap_or("-"),
            p.lat_deg,
            p.lon_deg,
            p.alt_km,
            p.origin,
            p.when.as_ref().map(|w| format!(" of {w}")).unwrap_or_default(),
            opt(s.declination.expected_total_ut, 2),
            opt(s.declination.expected_dip_deg, 2),
        ));
    }
    if let Some(g) = &s.gps {
        line(format!(
            "gps {}: {}, {}; {} sentences ({} without fix), {} unsupported, {} bad checksums, \
             {} garbage, {} too long",
            g.source,
            g.state,
            match (g.fix, g.fix_age_s) {
                (true, Some(a)) => format!("fix {a:.1} s old"),
                (false, Some(a)) => format!("no fix (last {a:.1} s ago)"),
                _ => "no fix yet".into(),
            },
            g.sentences,
            g.no_fix,
            g.unsupported,
            g.bad_checksum,
            g.garbage,
            g.too_long
        ));
    }
    if let Some(r) = &s.last_report {
        line(format!(
            "last report: #{} {:.2} s ago{}",
            r.seq,
            r.age_s,
            if r.flags.is_empty() {
                String::new()
            } else {
                format!(" [{}]", r.flags.join(","))
            }
        ));
    }
    let so = &s.outputs.socket;
    line(format!(
        "socket {}: {} of {} clients, {} watching, {} refused, {} reports dropped, {} bad requests",
        so.path, so.clients, so.max_clients, so.watchers, so.refused, so.dropped, so.bad_requests
    ));
    for n in &s.outputs.signalk {
        line(format!(
            "{} {}: {}, {} clients, {} deltas sent, {} dropped, {} refused, {} evicted, {} stalled, {} errors{}",
            n.kind,
            n.address,
            n.state,
            n.clients,
            n.sent,
            n.dropped,
            n.refused,
            n.evicted,
            n.stalled,
            n.errors,
            n.last_error
                .as_ref()
                .map(|e| format!("; last error: {e}"))
                .unwrap_or_default()
        ));
    }
    for n in &s.outputs.nmea {
        line(format!(
            "nmea {} {}: {}, {} clients, {} sent, {} dropped, {} errors, {} reopen attempts{}",
            n.kind,
            n.address,
            n.state,
            n.clients,
            n.sent,
            n.dropped,
            n.errors,
            n.reopen_attempts,
            n.last_error
                .as_ref()
                .map(|e| format!("; last error: {e}"))
                .unwrap_or_default()
        ));
    }
    for p in &s.outputs.publishers {
        line(format!(
            "publisher {}: {} received, {} dropped",
            p.name, p.received, p.dropped
        ));
    }
    out
}

fn source_name(s: DeclinationSource) -> &'static str {
    match s {
        DeclinationSource::None => "none",
        DeclinationSource::Fixed => "fixed",
        DeclinationSource::Model => "model",
        DeclinationSource::GpsModel => "model at the GPS fix",
        DeclinationSource::GpsRmc => "GPS receiver's RMC variation",
    }
}

/// Writes a line to stdout; false when stdout is gone (a closed pipe).
fn out(line: &str) -> bool {
    let mut o = std::io::stdout().lock();
    writeln!(o, "{line}").and_then(|_| o.flush()).is_ok()
}

fn get(path: &Path, json: bool) -> Result<(), Failure> {
    let mut c = Client::connect(path)?;
    c.writer.set_read_timeout(Some(Duration::from_secs(5)))?;
    c.reader
        .get_ref()
        .set_read_timeout(Some(Duration::from_secs(5)))?;
    c.send(serde_json::json!({"cmd": "poll"}))?;
    let (line, v) = c.reply()?;
    if json {
        out(&line);
    } else {
        let a: Att = serde_json::from_value(v)?;
        out(&att_text(&a));
    }
    Ok(())
}

fn watch(path: &Path, json: bool, rate: Option<f64>) -> Result<(), Failure> {
    let mut c = Client::connect(path)?;
    let mut req = serde_json::json!({"cmd": "watch", "enable": true});
    if let Some(r) = rate {
        req["rate_hz"] = serde_json::json!(r);
    }
    c.send(req)?;
    while let Some((line, v)) = c.next()? {
        let shown = if json {
            line
        } else {
            match v["class"].as_str() {
                Some("ATT") => att_text(&serde_json::from_value(v)?),
                Some("SIM") => sim_text(&serde_json::from_value(v)?),
                Some("ERROR") => {
                    return Err(Failure(format!(
                        "compassd: {}",
                        v["message"].as_str().unwrap_or("error")
                    )))
                }
                _ => line,
            }
        };
        if !out(&shown) {
            return Ok(());
        }
    }
    Err(Failure("compassd closed the connection".into()))
}

/// One raw request line and its reply line. The request must be one JSON
/// object; the daemon judges the rest and answers in words.
fn request(path: &Path, json: &str) -> Result<(), Failure> {
    let v: serde_json::Value =
        serde_json::from_str(json).map_err(|e| Failure(format!("request is not JSON: {e}")))?;
    if !v.is_object() {
        return Err(Failure(
            "request must be a JSON object like {\"cmd\":\"version\"}".into(),
        ));
    }
    let mut c = Client::connect(path)?;
    c.reader
        .get_ref()
        .set_read_timeout(Some(Duration::from_secs(5)))?;
    // A daemon at its client cap answers with an ERROR and closes at once,
    // perhaps before the request is written: read its line all the same.
    let sent = c.send(v);
    // The reply as it is, an ERROR too (the exit status says which).
    let Some((line, v)) = c.next().ok().flatten() else {
        sent?;
        return Err(Failure("compassd closed the connection".into()));
    };
    out(&line);
    if v["class"] == "ERROR" {
        return Err(Failure(format!(
            "compassd: {}",
            v["message"].as_str().unwrap_or("error")
        )));
    }
    Ok(())
}

fn status(path: &Path, json: bool) -> Result<(), Failure> {
    let mut c = Client::connect(path)?;
    c.reader
        .get_ref()
        .set_read_timeout(Some(Duration::from_secs(5)))?;
    c.send(serde_json::json!({"cmd": "status"}))?;
    let (line, v) = c.reply()?;
    if json {
        out(&line);
    } else {
        let r: Reply = serde_json::from_value(v)?;
        let Reply::Status(s) = r else {
            return Err(Failure(
                "compassd answered status with another report".into(),
            ));
        };
        print!("{}", status_text(&s));
    }
    Ok(())
}

fn replay(
    file: &Path,
    config_file: Option<&Path>,
    calibration: Option<&Path>,
    unit: Option<recording::FieldUnit>,
    json: bool,
) -> Result<(), Failure> {
    let name = file.display().to_string();
    let text = std::fs::read_to_string(file).map_err(|e| {
        Failure(format!(
            "{name}: cannot read: {}",
            compassd::diag::io_message(&e)
        ))
    })?;
    let raw = compassd::rawlog::is_raw_log(&text);
    // A raw-event recording is replayed as the daemon ran: without
    // --config, with the daemon's own default (the built-in configuration).
    let source = match config_file {
        Some(p) => Some(config::ConfigSource::read(p)?),
        None if raw => Some(config::ConfigSource::embedded()),
        None => None,
    };
    let mut cfg = match source {
        Some(src) => {
            let loaded =
                config::load_validated(src, &[]).map_err(|e| Failure(e.lines().join("\n")))?;
            backend::compass_config(&loaded.config).map_err(|p| Failure(p.to_string()))?
        }
        None => CompassConfig::default(),
    };
    let log = if raw {
        let log = compassd::rawlog::parse(&name, &text)?;
        cfg = compassd::rawlog::replay_config(&log, cfg);
        let here = compassd::rawlog::digest(&cfg);
        if here != log.header.digest && calibration.is_none() {
            eprintln!(
                "compassctl: {name}: recorded with another core configuration ({}, digest {}; \
                 this one {here}): the reports may differ",
                log.header.config_name, log.header.digest
            );
        }
        if log.cut_short || !log.ended {
            eprintln!(
                "compassctl: {name}: the recording {} (compassd did not stop cleanly): \
                 it replays up to where it ends",
                if log.cut_short {
                    "ends in the middle of a line"
                } else {
                    "has no end line"
                }
            );
        }
        if log.lost() > 0 {
            eprintln!(
                "compassctl: {name}: {} records were lost while recording (the writer fell \
                 behind): the replay is not exact",
                log.lost()
            );
        }
        Some(log)
    } else {
        None
    };
    if let Some(cal) = calibration {
        let c = offline::load_calibration_any(cal).map_err(Failure)?;
        cfg.iron = Some(c.iron);
        if let Some(d) = c.deviation {
            cfg.deviation = d;
        }
    }
    // Each report is printed as the core makes it, and the file's text is
    // gone once parsed: a replay holds the parsed rows, not every report.
    let mut open = true;
    let mut emit = |att: Att| {
        if open {
            let line = if json {
                Reply::Att(att).to_line().trim_end().to_string()
            } else {
                att_text(&att)
            };
            open = out(&line);
        }
        open
    };
    match log {
        Some(log) => {
            drop(text);
            compassd::rawlog::replay_each(&log, cfg, |r| {
                emit(Att::from_attitude(&r.att, r.unix_s));
            });
        }
        None => {
            let parsed = recording::parse(&name, &text);
            drop(text);
            let mut rec = parsed?;
            if let Some(u) = unit {
                rec = rec
                    .with_unit(u)
                    .map_err(|e| Failure(format!("{name}: {e}")))?;
            }
            if !rec.field_in_ut() {
                eprintln!(
                    "compassctl: {name}: the field's unit is {}: its numbers are taken as uT (--unit names it)",
                    rec.mag_unit.map_or("not named", |u| u.as_str())
                );
            }
            recording::replay_each(&rec.rows, cfg, |a| emit(Att::from_attitude(&a, a.t_s)));
        }
    }
    Ok(())
}

fn model(
    lat: f64,
    lon: f64,
    alt_km: f64,
    date: Option<time::Date>,
    json: bool,
) -> Result<(), Failure> {
    // The one clock read: "today" is the caller's business, not the model's.
    let date = date.unwrap_or_else(geo::system_date);
    let r = compassd::declination::model_report(lat, lon, alt_km, date)?;
    if json {
        out(&serde_json::to_string(&r)?);
    } else {
        print!("{}", r.text());
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Calibration
// ---------------------------------------------------------------------------

fn age_text(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else if s < 2.0 * 86400.0 {
        format!("{:.1} h", s / 3600.0)
    } else {
        format!("{:.1} days", s / 86400.0)
    }
}

fn calibration_status_text(s: &Status) -> Vec<String> {
    let c = &s.calibration;
    let mut out = Vec::new();
    let what = match c.source.as_str() {
        "profile" | "file" => {
            let mut details: Vec<String> = c.mode.iter().cloned().collect();
            if let Some(a) = c.age_s {
                details.push(format!("{} old", age_text(a)));
            }
            if c.deviation {
                details.push("deviation curve applied".into());
            }
            format!(
                "{} \"{}\"{}",
                if c.source == "file" {
                    "file profile"
                } else {
                    "profile"
                },
                c.profile.as_deref().unwrap_or(""),
                if details.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", details.join(", "))
                }
            )
        }
        "sim" => "the simulator's start calibration".into(),
        _ => "none (uncalibrated)".into(),
    };
    out.push(format!("calibration: {what}; store {}", c.store));
    if let Some(p) = &c.problem {
        out.push(format!("  problem: {p}"));
    }
    if let Some(sess) = &c.session {
        out.push(format!("  session: {}", cal_line(sess)));
    }
    if let Some(t) = &c.tracking {
        let mut line = format!(
            "  hard-iron tracking: {}, window {:.0}/{:.0} s; {} windows: {} accepted, {} refused",
            t.state, t.elapsed_s, t.window_s, t.windows, t.accepted, t.refused
        );
        if let Some(ch) = t.last_change_ut {
            line.push_str(&format!("; last change {ch:.2} uT"));
        }
        if let Some(r) = &t.last_reason {
            line.push_str(&format!("; last refusal: {r}"));
        }
        out.push(line);
    }
    if let Some(p) = &c.proposal {
        let o = p.offset_ut;
        out.push(format!(
            "  PROPOSED hard iron for \"{}\": [{:.2}, {:.2}, {:.2}] uT, a change of {:.2} uT ({}): compassctl calibrate accept-proposal",
            p.profile,
            o[0],
            o[1],
            o[2],
            p.change_ut,
            p.when
        ));
    }
    out
}

fn opt_num(v: Option<f64>, decimals: usize, unit: &str) -> String {
    match v {
        Some(x) => format!("{x:.decimals$}{unit}"),
        None => "-".into(),
    }
}

/// One line for a progress or status report.
fn cal_line(c: &Cal) -> String {
    let mut s = format!(
        "[{:>6.1} s] {} {} \"{}\": {} points",
        c.elapsed_s.unwrap_or(0.0),
        c.state,
        c.mode.as_deref().unwrap_or("?"),
        c.profile.as_deref().unwrap_or(""),
        c.points.unwrap_or(0)
    );
    if c.references.unwrap_or(0) > 0 || matches!(c.mode.as_deref(), Some("swing" | "three-heading"))
    {
        s.push_str(&format!(", {} references", c.references.unwrap_or(0)));
    }
    s.push_str(&format!(
        ", coverage {}, gap {}, fit error {}, field {}",
        opt_num(c.coverage_pct, 0, " %"),
        opt_num(c.largest_gap_deg, 0, " deg"),
        opt_num(c.fit_error_pct, 2, " %"),
        opt_num(c.field_ut, 1, " uT")
    ));
    if c.lost.unwrap_or(0) > 0 {
        s.push_str(&format!(", {} lost", c.lost.unwrap_or(0)));
    }
    match c.ready {
        Some(true) => s.push_str("  READY: stop to fit"),
        Some(false) if !c.reasons.is_empty() => {
            s.push_str(&format!("  not yet: {}", c.reasons.join("; ")))
        }
        _ => {}
    }
    s
}

fn fit_lines(f: &CalFit) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(o) = f.offset_ut {
        out.push(format!(
            "  offset (uT):      {:>9.3} {:>9.3} {:>9.3}",
            o[0], o[1], o[2]
        ));
    }
    if let Some(m) = f.matrix {
        for (i, r) in m.iter().enumerate() {
            out.push(format!(
                "  {}{:>9.5} {:>9.5} {:>9.5}",
                if i == 0 {
                    "soft iron matrix: "
                } else {
                    "                  "
                },
                r[0],
                r[1],
                r[2]
            ));
        }
    }
    let mut fig = Vec::new();
    if let Some(v) = f.field_ut {
        fig.push(format!(
            "field {v:.2} uT{}",
            f.expected_field_ut
                .map(|e| format!(" (expected {e:.2})"))
                .unwrap_or_default()
        ));
    }
    if let Some(v) = f.corrected_field_ut {
        fig.push(format!("corrected field {v:.2} uT"));
    }
    if let Some(v) = f.residual_pct {
        fig.push(format!(
            "residual {v:.2} %{}",
            f.residual_ut
                .map(|u| format!(" ({u:.3} uT)"))
                .unwrap_or_default()
        ));
    }
    if let Some(v) = f.residual_deg {
        fig.push(format!("residual {v:.2} deg"));
    }
    if !fig.is_empty() {
        out.push(format!("  {}", fig.join(", ")));
    }
    let mut cov = vec![format!("{} points", f.points)];
    if f.rejected_outliers > 0 {
        cov.push(format!("{} outliers left out", f.rejected_outliers));
    }
    if let Some(v) = f.coverage_pct {
        cov.push(format!("heading coverage {v:.0} %"));
    }
    if let Some(v) = f.largest_gap_deg {
        cov.push(format!("largest gap {v:.0} deg"));
    }
    if let Some(v) = f.sphere_coverage_pct {
        cov.push(format!("sphere coverage {v:.0} %"));
    }
    if let Some(v) = f.dip_deg {
        cov.push(format!(
            "dip {v:.1}{} deg",
            f.dip_std_deg
                .map(|s| format!(" +- {s:.1}"))
                .unwrap_or_default()
        ));
    }
    if let Some(v) = f.turn_rate_deg_s {
        cov.push(format!("turn rate {v:.1} deg/s"));
    }
    out.push(format!("  {}", cov.join(", ")));
    if let Some(d) = f.deviation_deg {
        out.push(format!(
            "  deviation A {:+.2}  B {:+.2}  C {:+.2}  D {:+.2}  E {:+.2} deg",
            d[0], d[1], d[2], d[3], d[4]
        ));
    }
    out
}

fn profiles_lines(c: &Cal) -> Vec<String> {
    let mut out = Vec::new();
    let list = c.profiles.as_deref().unwrap_or(&[]);
    if list.is_empty() {
        out.push("no stored calibration profiles".into());
    }
    for p in list {
        out.push(format!(
            "{} {:<20} {:<13} {:>10} old  {:>5} points  field {:>6.2} uT  residual {:.3} uT{}",
            if p.active { "*" } else { " " },
            p.name,
            p.mode,
            p.age_s.map(age_text).unwrap_or_else(|| "?".into()),
            p.points,
            p.field_ut,
            p.residual_ut,
            if p.deviation_deg.is_some() {
                "  +deviation"
            } else {
                ""
            }
        ));
    }
    if let Some(r) = &c.running {
        if !r.active {
            out.push(format!(
                "running: \"{}\" (not the store's active profile)",
                r.name
            ));
        }
    }
    if let Some(m) = &c.message {
        out.push(m.clone());
    }
    out
}

/// The text of a `CAL` report.
/// The tilt procedures' figures, when the report has them.
fn tilt_lines(c: &Cal) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(t) = &c.tilt {
        if let (Some(s), Some(a)) = (t.spread_deg, t.allowed_spread_deg) {
            out.push(format!(
                "  at rest: {} readings over {:.1} s, spread {:.3} deg (rest allows {:.3}), noise {:.4} deg{}",
                t.samples,
                t.duration_s.unwrap_or(0.0),
                s,
                a,
                t.noise_deg.unwrap_or(0.0),
                t.gyro_rms_dps
                    .map(|g| format!(", gyro {g:.2} deg/s"))
                    .unwrap_or_default()
            ));
        }
        if let (Some(p), Some(r)) = (t.trim_pitch_deg, t.trim_roll_deg) {
            out.push(format!("  trim: pitch {p:+.3} deg, roll {r:+.3} deg"));
        }
        for (i, p) in t.positions.iter().enumerate() {
            out.push(format!(
                "  position {}: forward {:+.3} deg, side {:+.3} deg at heading {:.1}",
                i + 1,
                p.axis_deg[0],
                p.axis_deg[1],
                p.heading_deg
            ));
        }
        if let Some(f) = &t.flip {
            out.push(format!(
                "  zero offsets: forward {:+.3} deg, side {:+.3} deg; slope {:+.2} / {:+.2} deg; turn {:+.1} deg off 180 (offset error {:.3} deg)",
                f.offset_deg[0], f.offset_deg[1], f.slope_deg[0], f.slope_deg[1], f.turn_error_deg, f.offset_error_deg
            ));
        }
        if let Some(n) = t.orientations {
            out.push(format!(
                "  orientations at rest: {n}{}",
                t.coverage_pct
                    .map(|c| format!(", sphere coverage {c:.0} %"))
                    .unwrap_or_default()
            ));
        }
        if let Some(a) = &t.accel {
            let o = a.correction.offset;
            out.push(format!(
                "  accelerometer: offset [{:.4}, {:.4}, {:.4}], scale [{:.4}, {:.4}, {:.4}] per g, residual {:.5} g (max {:.5}){}",
                o[0], o[1], o[2], a.scale[0], a.scale[1], a.scale[2], a.residual_g, a.max_residual_g,
                if a.cross_axis { ", with cross-axis terms" } else { "" }
            ));
        }
    }
    out
}

fn cal_text(c: &Cal) -> Vec<String> {
    let mut out = Vec::new();
    if c.tilt.is_some() {
        match c.event.as_str() {
            "progress" | "status" | "mark" => {
                if let Some(m) = c.message.as_ref().filter(|_| c.event == "mark") {
                    out.push(m.clone());
                }
                out.push(format!(
                    "{} {}: {} readings, {} positions, {}",
                    c.mode.as_deref().unwrap_or("?"),
                    c.state,
                    c.received.unwrap_or(0),
                    c.references.unwrap_or(0),
                    if c.ready == Some(true) {
                        "ready (stop to fit)".to_string()
                    } else {
                        format!("not ready: {}", c.reasons.join("; "))
                    }
                ));
                out.extend(tilt_lines(c));
                return out;
            }
            "stopped" | "committed" => {
                out.push(format!(
                    "{} calibration {}",
                    c.mode.as_deref().unwrap_or("?"),
                    c.verdict.as_deref().unwrap_or(&c.event)
                ));
                for r in &c.reasons {
                    out.push(format!("  - {r}"));
                }
                out.extend(tilt_lines(c));
                if let Some(m) = &c.message {
                    out.push(m.clone());
                }
                return out;
            }
            _ => {}
        }
    }
    match c.event.as_str() {
        "progress" | "status" if c.state != "idle" => {
            out.push(cal_line(c));
            if c.state == "accepted" {
                if let Some(f) = &c.fit {
                    out.extend(fit_lines(f));
                }
                out.push("accepted fit waiting: commit or abort".into());
            }
        }
        "started" if c.profile.is_none() => {
            out.push(format!(
                "calibration started: {}",
                c.mode.as_deref().unwrap_or("?")
            ));
            if let Some(m) = &c.message {
                out.push(m.clone());
            }
        }
        "started" => {
            out.push(format!(
                "calibration started: {} for profile \"{}\"{}",
                c.mode.as_deref().unwrap_or("?"),
                c.profile.as_deref().unwrap_or(""),
                c.record
                    .as_ref()
                    .map(|r| format!(", recording {r}"))
                    .unwrap_or_default()
            ));
            if let Some(m) = &c.message {
                out.push(m.clone());
            }
        }
        "reference" => {
            if let Some(r) = &c.reference {
                out.push(format!(
                    "reference {:.1} deg: compass read {:.1}, deviation {:+.1} deg",
                    r.known_deg, r.compass_deg, r.deviation_deg
                ));
            }
            out.push(cal_line(c));
        }
        "stopped" => {
            let verdict = c.verdict.as_deref().unwrap_or("?");
            out.push(format!(
                "{} calibration {verdict}",
                c.mode.as_deref().unwrap_or("?")
            ));
            for r in &c.reasons {
                out.push(format!("  - {r}"));
            }
            if let Some(f) = &c.fit {
                out.extend(fit_lines(f));
            }
            if let Some(m) = &c.message {
                out.push(m.clone());
            }
        }
        "profiles" | "activated" => {
            if let Some(p) = &c.profile {
                out.push(format!("activated profile \"{p}\""));
            }
            out.extend(profiles_lines(c));
        }
        _ => {
            if let Some(m) = &c.message {
                out.push(m.clone());
            } else {
                out.push(format!("{} ({})", c.event, c.state));
            }
        }
    }
    out
}

fn print_cal(line: &str, c: &Cal, json: bool) -> bool {
    if json {
        out(line)
    } else {
        cal_text(c).iter().all(|l| out(l))
    }
}

fn as_cal(v: serde_json::Value) -> Result<Cal, Failure> {
    match serde_json::from_value::<Reply>(v)? {
        Reply::Cal(c) => Ok(*c),
        other => Err(Failure(format!(
            "compassd answered with another report: {other:?}"
        ))),
    }
}

fn calibrate(path: &Path, action: &CalAction, json: bool) -> Result<(), Failure> {
    let (req, follow) = match action {
        CalAction::Start {
            mode,
            profile,
            no_follow,
        } => (
            CalRequest::Start {
                mode: *mode,
                profile: Some(profile.clone()),
            },
            !*no_follow,
        ),
        CalAction::Stop => (CalRequest::Stop, false),
        CalAction::Commit => (CalRequest::Commit, false),
        CalAction::Abort => (CalRequest::Abort, false),
        CalAction::Status => (CalRequest::Status, false),
        CalAction::Mark => (CalRequest::Mark, false),
        CalAction::Reference { heading } => (
            CalRequest::Reference {
                heading_deg: *heading,
            },
            false,
        ),
        CalAction::Profiles => (CalRequest::Profiles, false),
        CalAction::Activate { name } => (
            CalRequest::Activate {
                profile: name.clone(),
            },
            false,
        ),
        CalAction::AcceptProposal => (CalRequest::AcceptProposal, false),
    };
    let mut c = Client::connect(path)?;
    // A stop may fit thousands of points: allow for it, but not for ever.
    c.reader
        .get_ref()
        .set_read_timeout(Some(Duration::from_secs(30)))?;
    c.send(req.to_json())?;
    let (line, v) = c.reply()?;
    let cal = as_cal(v)?;
    if !print_cal(&line, &cal, json) {
        return Ok(());
    }
    if cal.event == "stopped" && cal.verdict.as_deref() == Some("refused") {
        return Err(Failure(
            "calibration refused (see the reasons above)".into(),
        ));
    }
    if !follow {
        return Ok(());
    }
    if !json {
        out("following progress; Ctrl-C stops following (the session goes on: calibrate stop, commit or abort)");
    }
    c.reader.get_ref().set_read_timeout(None)?;
    while let Some((line, v)) = c.next()? {
        if v["class"] == "ERROR" {
            return Err(Failure(format!(
                "compassd: {}",
                v["message"].as_str().unwrap_or("error")
            )));
        }
        let Ok(cal) = as_cal(v) else { continue };
        if !print_cal(&line, &cal, json) {
            return Ok(());
        }
        match (cal.event.as_str(), cal.verdict.as_deref()) {
            ("stopped", Some("accepted")) => {
                if !json {
                    out("commit with: compassctl calibrate commit");
                }
                return Ok(());
            }
            ("committed", _) | ("aborted", _) => return Ok(()),
            _ => {}
        }
    }
    Err(Failure("compassd closed the connection".into()))
}

struct FitArgs<'a> {
    file: &'a Path,
    config: Option<&'a Path>,
    mode: CalMode,
    output: Option<&'a Path>,
    profile: &'a str,
    expected_ut: Option<f64>,
    position: Option<(f64, f64)>,
    unit: Option<recording::FieldUnit>,
    accel: Option<&'a Path>,
    accel_gravity: bool,
    mounting: Option<&'a str>,
    svg: Option<&'a Path>,
    json: bool,
}

fn write_text(path: &Path, text: &str) -> Result<(), Failure> {
    std::fs::write(path, text).map_err(|e| {
        Failure(format!(
            "{}: cannot write: {}",
            path.display(),
            compassd::diag::io_message(&e)
        ))
    })
}

fn fit(a: &FitArgs) -> Result<(), Failure> {
    let name = a.file.display().to_string();
    let text = std::fs::read_to_string(a.file).map_err(|e| {
        Failure(format!(
            "{name}: cannot read: {}",
            compassd::diag::io_message(&e)
        ))
    })?;
    let raw = compassd::rawlog::is_raw_log(&text);
    // A raw-event recording is run through the core first, as the daemon
    // ran it (the built-in configuration without --config).
    let source = match a.config {
        Some(p) => Some(config::ConfigSource::read(p)?),
        None if raw => Some(config::ConfigSource::embedded()),
        None => None,
    };
    let loaded = source
        .map(|s| config::load_validated(s, &[]).map_err(|e| Failure(e.lines().join("\n"))))
        .transpose()?;
    let (mut mag_mounting, mut accel_mounting, gates, core) = match &loaded {
        Some(loaded) => {
            let c = &loaded.config;
            (
                c.core.mounting()?,
                c.core.accel_mounting()?,
                compassd::daemon::calibration::gates(&c.calibration)?,
                backend::compass_config(c).map_err(|p| Failure(p.to_string()))?,
            )
        }
        None => {
            let m = match a.mounting {
                Some(n) => compassd::core::Mounting::from_name(n)
                    .map_err(|e| Failure(format!("--mounting: {e}")))?,
                None => compassd::core::Mounting::identity(),
            };
            let core = CompassConfig {
                mag_mounting: m,
                accel_mounting: m,
                ..CompassConfig::default()
            };
            (m, m, compassd::calib::Gates::default(), core)
        }
    };
    store::check_profile_name(a.profile)?;
    let mut rec = if raw {
        let log = compassd::rawlog::parse(&name, &text)?;
        let cfg = core.clone();
        // The rows are in the body frame already.
        mag_mounting = compassd::core::Mounting::identity();
        accel_mounting = compassd::core::Mounting::identity();
        recording::Recording {
            rows: compassd::rawlog::to_rows(&log, compassd::rawlog::replay_config(&log, cfg)),
            mag_unit: Some(recording::FieldUnit::Ut),
            ignored_columns: Vec::new(),
        }
    } else {
        recording::parse(&name, &text)?
    };
    // The rows hold what the fit needs; the text is not kept beside them.
    drop(text);
    if let Some(u) = a.unit {
        rec = rec
            .with_unit(u)
            .map_err(|e| Failure(format!("{name}: {e}")))?;
    }
    let mut input = offline::input_from_recording(&name, &rec, &mag_mounting, &accel_mounting)?;
    // With a gyro, the tilt of the daemon's gyro-aided filter (a raw-event
    // recording's rows carry the tilt the core had already).
    if !raw {
        if let Some(t) = offline::gyro_aided_tilt(&rec, core) {
            input.tilt = Some(t);
        }
    }
    if let Some(acc) = a.accel {
        let acc_name = acc.display().to_string();
        let text = std::fs::read_to_string(acc).map_err(|e| {
            Failure(format!(
                "{acc_name}: cannot read: {}",
                compassd::diag::io_message(&e)
            ))
        })?;
        let samples = offline::parse_accel(&acc_name, &text)?;
        let times: Vec<f64> = rec.rows.iter().map(|r| r.t_s).collect();
        input.tilt = Some(offline::tilt_from_accel(
            &acc_name,
            &times,
            &samples,
            &accel_mounting,
            a.accel_gravity,
        )?);
    }
    // The expected field: given, else the model at the given position.
    let expected_ut = match (a.expected_ut, a.position) {
        (Some(e), _) => Some(e),
        (None, Some((lat, lon))) => {
            let r = compassd::declination::model_report(lat, lon, 0.0, geo::system_date())?;
            Some(r.total_nt / 1000.0)
        }
        (None, None) => None,
    };
    let f = offline::fit(&input, a.mode, &gates, expected_ut)?;
    let desc = CalFit::describe(
        &f.fitted,
        &f.quality,
        Some(&f.applied),
        Some(f.corrected_field_ut),
    );
    let (verdict, reasons) = match &f.verdict {
        compassd::calib::Verdict::Accepted => ("accepted", Vec::new()),
        compassd::calib::Verdict::Refused(r) => {
            ("refused", r.iter().map(|r| r.to_string()).collect())
        }
    };
    let mut written = None;
    if let Some(out_path) = a.output {
        if let Some(p) = offline::profile(&f, &now_rfc3339(), &name) {
            let file = store::CalibrationFile::single(a.profile, p);
            store::write_calibration_file(out_path, &file)?;
            written = Some(out_path.display().to_string());
        }
    }
    if let Some(svg) = a.svg {
        let raw = offline::horizontal_points(&input, None);
        let corrected = offline::horizontal_points(&input, Some(&f.applied));
        let title = format!(
            "{} ({} fit): raw and corrected, horizontal plane",
            a.file.file_name().and_then(|n| n.to_str()).unwrap_or(""),
            a.mode
        );
        write_text(svg, &plot::field_plane(&title, &raw, &corrected))?;
    }
    if a.json {
        let v = serde_json::json!({
            "class": "FIT",
            "file": name,
            "unit": rec.mag_unit,
            "unit_known": input.unit_known,
            "scaled_to_ut": f.scaled_to_ut,
            "noise_pct": f.quality.noise_pct,
            "rows": rec.rows.len(),
            "tilt": input.tilt.is_some(),
            "mode": a.mode.to_string(),
            "verdict": verdict,
            "reasons": reasons,
            "fit": desc,
            "output": written,
        });
        out(&v.to_string());
    } else {
        let unit = match rec.mag_unit {
            Some(u) if input.unit_known => format!(" ({u}, converted to uT)"),
            Some(u) => format!(" ({u}: no field-strength gate)"),
            None => " (unit unknown: no field-strength gate; --unit names it)".into(),
        };
        out(&format!(
            "{name}: {} rows{unit}{}, {} fit {verdict}",
            rec.rows.len(),
            if input.tilt.is_some() {
                ", with tilt"
            } else {
                ""
            },
            a.mode
        ));
        for r in &reasons {
            out(&format!("  - {r}"));
        }
        // Figures of numbers of an unknown unit, unscaled, are in those
        // numbers, not in microtesla.
        let in_numbers = !input.unit_known && f.scaled_to_ut.is_none();
        for l in fit_lines(&desc) {
            if in_numbers {
                out(&l.replace("(uT)", "(file units)").replace(" uT", " units"));
            } else {
                out(&l);
            }
        }
        if let Some(n) = f.quality.noise_pct {
            out(&format!(
                "  measurement noise {n:.2} % of the field (residual allowed: {:.2} %)",
                gates.max_residual_pct.hypot(n)
            ));
        }
        match (f.scaled_to_ut, input.unit_known, f.verdict.is_accepted()) {
            (Some(e), false, _) => out(&format!(
                "  scaled to the expected field {e:.2} uT: the calibration maps this file's numbers to uT"
            )),
            (None, false, true) => out(
                "  not scaled (no expected field: --expected-ut or --lat/--lon): the calibration keeps this file's numbers",
            ),
            _ => true,
        };
        if let Some(w) = &written {
            out(&format!("wrote {w} (profile \"{}\")", a.profile));
        }
    }
    if verdict == "refused" {
        let mut msg = "fit refused".to_string();
        if a.output.is_some() {
            msg.push_str("; no calibration file written");
        }
        return Err(Failure(msg));
    }
    Ok(())
}

fn deviation(
    path: &Path,
    calibration: Option<&Path>,
    svg: Option<&Path>,
    json: bool,
) -> Result<(), Failure> {
    let (source, coeffs, points): (String, Option<[f64; 5]>, Vec<SwingPoint>) = match calibration {
        Some(f) => {
            let c = offline::load_calibration_any(f).map_err(Failure)?;
            match c.profile {
                Some((n, p)) => (
                    format!("{} profile \"{n}\"", f.display()),
                    p.deviation.map(|d| d.coeffs_deg),
                    p.swing,
                ),
                None => (f.display().to_string(), None, Vec::new()),
            }
        }
        None => {
            let mut c = Client::connect(path)?;
            c.reader
                .get_ref()
                .set_read_timeout(Some(Duration::from_secs(5)))?;
            c.send(CalRequest::Profiles.to_json())?;
            let (_, v) = c.reply()?;
            let cal = as_cal(v)?;
            let running: Option<ProfileInfo> = cal.running.clone();
            match running {
                Some(p) => (
                    format!("the daemon's profile \"{}\"", p.name),
                    p.deviation_deg,
                    p.swing,
                ),
                None => {
                    return Err(Failure(
                        "the daemon runs no stored calibration profile (calibrate profiles)".into(),
                    ))
                }
            }
        }
    };
    let curve = DeviationCurve {
        coeffs_deg: coeffs.unwrap_or_default(),
    };
    let table = curve.table(15.0);
    let measured: Vec<(f64, f64)> = points
        .iter()
        .map(|p| {
            let d = (p.known_deg - p.compass_deg).rem_euclid(360.0);
            (p.compass_deg, if d > 180.0 { d - 360.0 } else { d })
        })
        .collect();
    if let Some(svg) = svg {
        let title = format!("Deviation card: {source}");
        write_text(svg, &plot::deviation_card(&title, &curve, &measured))?;
    }
    if json {
        let rows: Vec<serde_json::Value> = table
            .iter()
            .map(|(h, d)| serde_json::json!({"compass_deg": h, "deviation_deg": (d * 100.0).round() / 100.0}))
            .collect();
        out(&serde_json::json!({
            "class": "DEVIATION",
            "source": source,
            "coeffs_deg": coeffs,
            "table": rows,
            "points": points,
        })
        .to_string());
        return Ok(());
    }
    out(&format!("Deviation card: {source}"));
    match coeffs {
        Some(c) => out(&format!(
            "d = {:+.2} {:+.2} sin h {:+.2} cos h {:+.2} sin 2h {:+.2} cos 2h (deg, east +)",
            c[0], c[1], c[2], c[3], c[4]
        )),
        None => out("no deviation curve (a compass swing makes one: calibrate start --mode swing); the table is zero"),
    };
    out("compass  deviation  magnetic");
    for (h, d) in &table {
        let m = (h + d).rem_euclid(360.0);
        out(&format!(
            "  {h:03.0}     {:>5.1} {}     {m:05.1}",
            d.abs(),
            if *d < 0.0 { "W" } else { "E" }
        ));
    }
    if !measured.is_empty() {
        out(&format!("{} measured points", measured.len()));
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    let path = socket_path(&args.socket);
    let r = match &args.command {
        Command::Get { json } => get(&path, *json),
        Command::Watch { json, rate } => watch(&path, *json, *rate),
        Command::Status { json } => status(&path, *json),
        Command::Request { json } => request(&path, json),
        Command::Replay {
            file,
            config,
            calibration,
            unit,
            json,
        } => replay(
            file,
            config.as_deref(),
            calibration.as_deref(),
            *unit,
            *json,
        ),
        Command::Model {
            lat,
            lon,
            alt_km,
            date,
            json,
        } => model(*lat, *lon, *alt_km, *date, *json),
        Command::Calibrate { json, action } => calibrate(&path, action, *json),
        Command::Fit {
            file,
            config,
            mode,
            output,
            profile,
            expected_ut,
            lat,
            lon,
            unit,
            accel,
            accel_gravity,
            mounting,
            svg,
            json,
        } => fit(&FitArgs {
            file,
            config: config.as_deref(),
            mode: *mode,
            output: output.as_deref(),
            profile,
            expected_ut: *expected_ut,
            position: lat.zip(*lon),
            unit: *unit,
            accel: accel.as_deref(),
            accel_gravity: *accel_gravity,
            mounting: mounting.as_deref(),
            svg: svg.as_deref(),
            json: *json,
        }),
        Command::Deviation {
            calibration,
            svg,
            json,
        } => deviation(&path, calibration.as_deref(), svg.as_deref(), *json),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure(msg)) => {
            for l in msg.lines() {
                eprintln!("compassctl: {l}");
            }
            ExitCode::FAILURE
        }
    }
}
