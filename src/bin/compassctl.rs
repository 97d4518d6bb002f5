//! compassctl: the client of compassd's Unix socket (get, watch, status)
//! and the offline tools (replay, model). Readable text by default, `--json` for
//! scripts. Exit status: 0 success, 1 a reported error, 2 a usage error.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use compassd::core::{CompassConfig, DeclinationSource};
use compassd::daemon::{backend, config, geo};
use compassd::protocol::{Att, Reply, Sim, Status};
use compassd::recording;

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
    /// Health: sensors, outputs, counters, versions.
    Status {
        #[arg(long)]
        json: bool,
    },
    /// Runs the pipeline offline over a recording, one report per row.
    Replay {
        /// CSV recording (t,mx,my,mz[,ax,ay,az | ,pitch,roll]).
        file: PathBuf,
        /// Daemon configuration supplying mounting, damping, declination, ...
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Hard/soft-iron calibration: TOML or JSON with offset_ut and matrix.
        #[arg(long, value_name = "CAL")]
        calibration: Option<PathBuf>,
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
        #[arg(long, value_name = "YYYY-MM-DD", value_parser = geo::parse_date)]
        date: Option<time::Date>,
        #[arg(long)]
        json: bool,
    },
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
                config::io_message(&e)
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
                config::io_message(&e)
            ))
        })
    }

    /// The next reply line, parsed; `None` at end of stream.
    fn next(&mut self) -> Result<Option<(String, serde_json::Value)>, Failure> {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).map_err(|e| {
            Failure(format!(
                "{}: {}",
                self.path.display(),
                config::io_message(&e)
            ))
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
    line(format!(
        "calibration: {}",
        if s.calibrated {
            "active"
        } else {
            "none (uncalibrated)"
        }
    ));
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
    json: bool,
) -> Result<(), Failure> {
    let mut cfg = match config_file {
        Some(p) => {
            let loaded = config::load_validated(config::ConfigSource::read(p)?, &[])
                .map_err(|e| Failure(e.lines().join("\n")))?;
            backend::compass_config(&loaded.config).map_err(|p| Failure(p.to_string()))?
        }
        None => CompassConfig::default(),
    };
    if let Some(cal) = calibration {
        cfg.iron = Some(recording::load_calibration(cal)?);
    }
    let rec = recording::read_file(file)?;
    for a in recording::replay(&rec.rows, cfg) {
        let att = Att::from_attitude(&a, a.t_s);
        let line = if json {
            Reply::Att(att).to_line().trim_end().to_string()
        } else {
            att_text(&att)
        };
        if !out(&line) {
            break;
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
    let r = geo::model_report(lat, lon, alt_km, date)?;
    if json {
        out(&serde_json::to_string(&r)?);
    } else {
        print!("{}", r.text());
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
        Command::Replay {
            file,
            config,
            calibration,
            json,
        } => replay(file, config.as_deref(), calibration.as_deref(), *json),
        Command::Model {
            lat,
            lon,
            alt_km,
            date,
            json,
        } => model(*lat, *lon, *alt_km, *date, *json),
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
