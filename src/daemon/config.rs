//! The daemon's configuration: the TOML schema with its defaults, loading
//! with `--set` overrides, and validation that reports every problem at
//! once, each naming its key (and its line in the file when it has one).
//!
//! Owns the schema and its checks; opens no device and binds nothing
//! (`--check`'s look at the system lives in [`check_system`]).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::diag::{io_message, line_of, problem, ConfigError, Problem};

/// The configuration, section by section. Unknown keys are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub daemon: DaemonConfig,
    pub socket: SocketConfig,
    pub sensors: SensorsConfig,
    pub core: CoreConfig,
    pub declination: DeclinationConfig,
    pub gps: GpsConfig,
    pub nmea: NmeaConfig,
    pub signalk: SignalkConfig,
    /// `[n2k]`: NMEA 2000 over SocketCAN (off unless an interface or a log is set).
    pub n2k: N2kConfig,
    pub calibration: super::calibration::CalibrationConfig,
    /// `[web]`: the web pages and their JSON endpoints (off by default).
    pub web: WebConfig,
    /// `[sim]`: the simulator's settings, read by the simulator backend
    /// (`sim.mag_rate_hz` is `sensors.rate_hz`).
    pub sim: SimConfig,
}

/// `[daemon]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    /// Where calibrations and the last position are kept.
    pub state_dir: PathBuf,
    /// Log filter in `tracing` syntax (`info`, `compassd=debug`); the
    /// `RUST_LOG` environment variable overrides it.
    pub log: String,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            state_dir: PathBuf::from("/var/lib/compassd"),
            log: "info".into(),
        }
    }
}

// Each section's type and checks live with the subsystem that uses it;
// this file assembles them.
use crate::core::CoreConfig;
use crate::declination::{self, DeclinationConfig, GpsConfig};
use crate::hardware::sensors::{self, SensorsConfig};
use crate::publish::n2k::N2kConfig;
use crate::publish::nmea0183::NmeaConfig;
use crate::publish::signalk::SignalkConfig;
use crate::publish::socket::{self, SocketConfig};
use crate::publish::web::WebConfig;
use crate::sim::SimConfig;

/// The configuration text and where it came from.
#[derive(Debug, Clone)]
pub struct ConfigSource {
    /// Shown in messages: the path, or a note that it is the built-in file.
    pub name: String,
    /// The file to re-read on SIGHUP; `None` for the built-in text.
    pub path: Option<PathBuf>,
    pub text: String,
}

impl ConfigSource {
    /// The configuration compiled into the binary: `config/sim.toml`.
    pub fn embedded() -> ConfigSource {
        ConfigSource {
            name: "config/sim.toml (built in)".into(),
            path: None,
            text: include_str!("../../config/sim.toml").to_string(),
        }
    }

    pub fn read(path: &Path) -> Result<ConfigSource, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            message: io_message(&e),
        })?;
        Ok(ConfigSource {
            name: path.display().to_string(),
            path: Some(path.to_path_buf()),
            text,
        })
    }

    /// Re-reads the file (for SIGHUP); the built-in text stays as it is.
    pub fn reread(&self) -> Result<ConfigSource, ConfigError> {
        match &self.path {
            Some(p) => ConfigSource::read(p),
            None => Ok(self.clone()),
        }
    }
}

/// A loaded configuration with what is needed to locate its keys.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub config: Config,
    pub source: ConfigSource,
    pub overrides: Vec<String>,
    /// Keys set by `--set`.
    pub overridden: BTreeSet<String>,
}

impl Loaded {
    /// Validates and returns the loaded configuration, or every problem.
    pub fn validated(self) -> Result<Loaded, ConfigError> {
        let problems = self.problems();
        if problems.is_empty() {
            Ok(self)
        } else {
            Err(ConfigError::Invalid(problems))
        }
    }

    /// Every problem, located in the file where possible.
    pub fn problems(&self) -> Vec<Problem> {
        let mut v = validate(&self.config);
        self.locate(&mut v);
        v
    }

    /// Fills in `file:line` (or `--set`) for problems.
    pub fn locate(&self, problems: &mut [Problem]) {
        let doc = toml_edit::ImDocument::parse(self.source.text.as_str()).ok();
        for p in problems.iter_mut() {
            if p.location.is_some() {
                continue;
            }
            if self.overridden.iter().any(|k| {
                p.key == *k
                    || p.key.starts_with(&format!("{k}."))
                    || k.starts_with(&format!("{}.", p.key))
            }) {
                p.location = Some("--set".into());
            } else if let Some(line) = doc
                .as_ref()
                .and_then(|d| key_line(d, &self.source.text, &p.key))
            {
                p.location = Some(format!("{}:{line}", self.source.name));
            }
        }
    }
}

/// Loads a configuration: parses the text (errors give the line), applies
/// `--set KEY=VALUE` overrides in order, and deserialises. Does not validate.
pub fn load(source: ConfigSource, overrides: &[String]) -> Result<Loaded, ConfigError> {
    let config: Config = toml::from_str(&source.text).map_err(|e| parse_error(&source, &e))?;
    let mut overridden = BTreeSet::new();
    if overrides.is_empty() {
        return Ok(Loaded {
            config,
            source,
            overrides: Vec::new(),
            overridden,
        });
    }
    // The text parsed as a Config, so it parses as a table.
    let mut table: toml::Table =
        toml::from_str(&source.text).map_err(|e| parse_error(&source, &e))?;
    let mut config = config;
    for spec in overrides {
        let (key, value) = apply_override(&mut table, spec)?;
        match toml::Value::Table(table.clone()).try_into::<Config>() {
            Ok(c) => config = c,
            Err(first) => {
                // A value that parsed as TOML but does not fit may have been
                // meant as a string ("--set nmea.talker=12").
                let raw = spec.split_once('=').map(|(_, v)| v).unwrap_or("");
                let retried = if !matches!(value, toml::Value::String(_)) {
                    set_path(&mut table, &key, toml::Value::String(raw.to_string()))
                        .ok()
                        .and_then(|_| toml::Value::Table(table.clone()).try_into::<Config>().ok())
                } else {
                    None
                };
                match retried {
                    Some(c) => config = c,
                    None => {
                        return Err(ConfigError::Override {
                            spec: spec.clone(),
                            message: first.message().trim().to_string(),
                        })
                    }
                }
            }
        }
        overridden.insert(key);
    }
    Ok(Loaded {
        config,
        source,
        overrides: overrides.to_vec(),
        overridden,
    })
}

/// Loads and validates in one step.
pub fn load_validated(source: ConfigSource, overrides: &[String]) -> Result<Loaded, ConfigError> {
    load(source, overrides)?.validated()
}

fn parse_error(source: &ConfigSource, e: &toml::de::Error) -> ConfigError {
    let message = e.message().trim().replace('\n', " ");
    let span = e.span();
    let mut line = span
        .as_ref()
        .map(|s| line_of(&source.text, s.start))
        .unwrap_or(1);
    let doc = toml_edit::ImDocument::parse(source.text.as_str()).ok();
    let mut key = None;
    if let (Some(s), Some(doc)) = (span, doc.as_ref()) {
        key = key_at(doc.as_table(), s.start, "");
        // An error inside a tagged table (`[sensors.mag]` chosen by `chip`,
        // a `[[sim.scenario]]` leg) comes with the table's span only: name
        // the key the message points at when the table has it.
        if let Some(k) = key.clone() {
            // An array of tables reports at its first element: look in each.
            let candidates: Vec<String> = match k.strip_suffix(']').and_then(|p| p.rsplit_once('['))
            {
                Some((array, _)) => (0..array_len(doc.as_table(), array))
                    .map(|i| format!("{array}[{i}]"))
                    .collect(),
                None => vec![k.clone()],
            };
            let found: Vec<(String, usize)> = candidates
                .iter()
                .filter_map(|c| child_named_by(doc, &source.text, c, &message))
                .collect();
            match found.as_slice() {
                [(child, child_line)] => {
                    key = Some(child.clone());
                    line = *child_line;
                }
                _ if candidates.len() > 1 => {
                    // Not known which element: name the array.
                    key = k.rsplit_once('[').map(|(array, _)| array.to_string());
                }
                _ => {}
            }
        }
    }
    ConfigError::Parse {
        file: source.name.clone(),
        line,
        key,
        message,
    }
}

/// `name[3]` as `("name", Some(3))`; a plain name as `(name, None)`.
fn split_index(part: &str) -> (&str, Option<usize>) {
    match part.strip_suffix(']').and_then(|p| p.split_once('[')) {
        Some((name, i)) => match i.parse() {
            Ok(i) => (name, Some(i)),
            Err(_) => (part, None),
        },
        None => (part, None),
    }
}

/// How many tables the array of tables at a dotted key holds.
fn array_len(doc: &toml_edit::Table, dotted: &str) -> usize {
    let (parent, last) = match dotted.rsplit_once('.') {
        Some((p, l)) => (table_at(doc, p), l),
        None => (Some(doc), dotted),
    };
    parent
        .and_then(|t| t.get(last))
        .and_then(|i| i.as_array_of_tables())
        .map_or(0, |a| a.len())
}

/// The table at a dotted key (`sim.scenario[2]` for an array of tables).
fn table_at<'a>(doc: &'a toml_edit::Table, dotted: &str) -> Option<&'a toml_edit::Table> {
    let mut table = doc;
    for part in dotted.split('.') {
        let (name, index) = split_index(part);
        let item = table.get(name)?;
        table = match (item, index) {
            (toml_edit::Item::ArrayOfTables(a), Some(i)) => a.get(i)?,
            (item, None) => item.as_table()?,
            _ => return None,
        };
    }
    Some(table)
}

/// For an error reported at a table: the one key of that table the message
/// names (``unknown field `x` ``) or whose value it quotes
/// (``invalid type: integer `5` ``), with its line.
fn child_named_by(
    doc: &toml_edit::ImDocument<&str>,
    text: &str,
    table_key: &str,
    message: &str,
) -> Option<(String, usize)> {
    let table = table_at(doc.as_table(), table_key)?;
    let quoted = |after: &str| -> Option<String> {
        let rest = &message[message.find(after)? + after.len()..];
        let open = rest.find(['`', '"'])?;
        let close_char = rest[open..].chars().next()?;
        let body = &rest[open + 1..];
        Some(body[..body.find(close_char)?].to_string())
    };
    let found: Vec<&str> = if let Some(name) = quoted("unknown field ") {
        table
            .iter()
            .filter(|(k, _)| *k == name)
            .map(|(k, _)| k)
            .collect()
    } else if let Some(shown) = quoted("invalid type: ") {
        table
            .iter()
            .filter(|(_, item)| {
                item.as_value().is_some_and(|v| match v {
                    toml_edit::Value::String(s) => *s.value() == shown,
                    toml_edit::Value::Integer(i) => i.value().to_string() == shown,
                    toml_edit::Value::Float(f) => shown.parse::<f64>().ok() == Some(*f.value()),
                    toml_edit::Value::Boolean(b) => b.value().to_string() == shown,
                    _ => false,
                })
            })
            .map(|(k, _)| k)
            .collect()
    } else {
        vec![]
    };
    match found.as_slice() {
        [one] => {
            let span = table.key(one).and_then(|k| k.span())?;
            Some((format!("{table_key}.{one}"), line_of(text, span.start)))
        }
        _ => None,
    }
}

/// The dotted key whose key or value span holds `offset`, deepest first;
/// else the table whose header holds it. Tables in an array are named by
/// their index (`sim.scenario[2].kind`).
fn key_at(table: &toml_edit::Table, offset: usize, prefix: &str) -> Option<String> {
    for (k, item) in table.iter() {
        let path = if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        };
        if let Some(t) = item.as_table() {
            if let Some(found) = key_at(t, offset, &path) {
                return Some(found);
            }
        }
        if let Some(a) = item.as_array_of_tables() {
            for (i, t) in a.iter().enumerate() {
                if let Some(found) = key_at(t, offset, &format!("{path}[{i}]")) {
                    return Some(found);
                }
            }
        }
        let key_span = table.key(k).and_then(|key| key.span());
        let in_key = key_span.is_some_and(|s| s.contains(&offset));
        let in_value = item.as_value().and_then(|v| v.span()).is_some_and(|s| {
            // Include the end so an error at the end of a value still names it.
            s.start <= offset && offset <= s.end
        });
        if in_key || in_value {
            return Some(path);
        }
    }
    if !prefix.is_empty() && table.span().is_some_and(|s| s.contains(&offset)) {
        return Some(prefix.to_string());
    }
    None
}

/// The line of a dotted key in the file (`sim.scenario[2].duration_s`,
/// `sim.bridge.amp_gain[1]`), or of the nearest table or array element
/// that holds it when the key itself is absent (a default that fails
/// validation with its neighbours).
fn key_line(doc: &toml_edit::ImDocument<&str>, text: &str, dotted: &str) -> Option<usize> {
    let mut table = doc.as_table();
    let parts: Vec<&str> = dotted.split('.').collect();
    let mut last_span = None;
    for (i, part) in parts.iter().enumerate() {
        let (name, index) = split_index(part);
        let key_span = table.key(name).and_then(|k| k.span());
        let Some(item) = table.get(name) else {
            break;
        };
        if let Some(s) = key_span.or_else(|| item.as_table().and_then(|t| t.span())) {
            last_span = Some(s);
        }
        let next = match (item, index) {
            (toml_edit::Item::ArrayOfTables(a), Some(n)) => {
                let Some(t) = a.get(n) else { break };
                if let Some(s) = t.span() {
                    last_span = Some(s);
                }
                Some(t)
            }
            (item, Some(n)) => {
                if let Some(s) = item
                    .as_array()
                    .and_then(|a| a.get(n))
                    .and_then(|v| v.span())
                {
                    last_span = Some(s);
                }
                None
            }
            (item, None) => item.as_table(),
        };
        if i + 1 < parts.len() {
            match next {
                Some(t) => table = t,
                None => break,
            }
        }
    }
    last_span.map(|s| line_of(text, s.start))
}

/// Parses `KEY=VALUE` and sets it in the table. The value is read as a TOML
/// value (number, boolean, array, quoted string) and otherwise taken as a
/// string. Returns the key and the value set.
fn apply_override(
    table: &mut toml::Table,
    spec: &str,
) -> Result<(String, toml::Value), ConfigError> {
    let bad = |message: String| ConfigError::Override {
        spec: spec.to_string(),
        message,
    };
    let Some((key, raw)) = spec.split_once('=') else {
        return Err(bad(
            "expected KEY=VALUE, e.g. socket.path=/tmp/c.sock".into()
        ));
    };
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
        return Err(bad(format!("{key:?} is not a dotted key like socket.path")));
    }
    let value = parse_value(raw);
    set_path(table, key, value.clone()).map_err(bad)?;
    Ok((key.to_string(), value))
}

fn parse_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

fn set_path(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').map(str::trim).collect();
    let mut t = table;
    for (i, part) in parts.iter().enumerate() {
        let so_far = parts[..=i].join(".");
        if i + 1 == parts.len() {
            if let Some(toml::Value::Table(_)) = t.get(*part) {
                if !matches!(value, toml::Value::Table(_)) {
                    return Err(format!("{so_far} is a table; set one of its keys"));
                }
            }
            t.insert(part.to_string(), value);
            return Ok(());
        }
        let entry = t
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(inner) => t = inner,
            other => return Err(format!("{so_far} is a {}, not a table", other.type_str())),
        }
    }
    Ok(())
}

/// A tracing filter (`daemon.log`, `RUST_LOG`). Refuses anything but
/// ASCII first: a filter only names targets, fields and levels, and
/// tracing-subscriber 0.3's directive parser panics on a multi-byte
/// character at some positions (found by the `config` fuzz target).
///
/// Span field values (`[span{field=value}]`) must be plain words: the
/// parser compiles each into a regular expression, and a value such as
/// 60 dots took it 165 s and 500 MB (also the fuzz target's find).
pub fn log_filter(text: &str) -> Result<tracing_subscriber::EnvFilter, String> {
    const MAX_LEN: usize = 512;
    if let Some(c) = text.chars().find(|c| !c.is_ascii()) {
        return Err(format!(
            "{c:?} is not ASCII (a filter names targets and levels, e.g. \"info\" or \"compassd=debug\")"
        ));
    }
    if text.len() > MAX_LEN {
        return Err(format!("{} characters, more than {MAX_LEN}", text.len()));
    }
    let mut depth = 0usize;
    for c in text.chars() {
        match c {
            '{' => depth += 1,
            '}' => depth = depth.saturating_sub(1),
            c if depth > 0 && !(c.is_ascii_alphanumeric() || "_-=, ".contains(c)) => {
                return Err(format!(
                    "{c:?} in a span field filter: field values are plain words (letters, digits, _ and -)"
                ));
            }
            _ => {}
        }
    }
    tracing_subscriber::EnvFilter::try_new(text).map_err(|e| e.to_string())
}

/// Every problem in a configuration, each naming its key. Does not look at
/// the system (devices, groups): see [`check_system`].
pub fn validate(c: &Config) -> Vec<Problem> {
    let mut out = Vec::new();

    if c.daemon.state_dir.as_os_str().is_empty() {
        out.push(problem("daemon.state_dir", "must not be empty"));
    }
    out.extend(super::calibration::validate(&c.calibration));
    if let Err(e) = log_filter(&c.daemon.log) {
        out.push(problem(
            "daemon.log",
            format!("{:?} is not a log filter: {e}", c.daemon.log),
        ));
    }

    out.extend(c.socket.validate());
    out.extend(c.sensors.validate());
    out.extend(c.core.validate());
    out.extend(declination::validate(&c.declination, &c.gps));
    out.extend(c.nmea.validate());
    out.extend(c.signalk.validate());
    out.extend(c.n2k.validate());
    out.extend(c.web.validate());

    out.extend(sensors::check(&c.sensors, &c.core.mounting, &c.sim));
    out
}

/// A TCP listen address that cannot be bound now (`--check`); nothing for
/// an empty one, or one that `validate` already names as unresolvable.
fn check_bind(key: &str, listen: &str) -> Option<Problem> {
    use std::net::ToSocketAddrs;
    if listen.is_empty() {
        return None;
    }
    let addrs = listen.to_socket_addrs().ok()?;
    let mut last = None;
    for a in addrs {
        match std::net::TcpListener::bind(a) {
            Ok(_) => return None,
            Err(e) => last = Some(io_message(&e)),
        }
    }
    Some(problem(
        key,
        format!(
            "{listen}: cannot bind: {}",
            last.unwrap_or_else(|| "no address".into())
        ),
    ))
}

/// What `--check` adds to [`validate`]: the groups exist, the socket's
/// directory exists, the devices named exist.
pub fn check_system(c: &Config) -> Vec<Problem> {
    let mut out = sensors::check_devices(&c.sensors);
    out.extend(declination::check_system(&c.gps));
    out.extend(super::calibration::check_system(&c.calibration));
    out.extend(c.web.check_system());
    for (key, g) in [
        ("socket.group", &c.socket.group),
        ("socket.admin_group", &c.socket.admin_group),
    ] {
        if let Some(name) = g {
            match socket::group_gid(name) {
                Ok(Some(_)) => {}
                Ok(None) => out.push(problem(key, format!("no such group {name:?}"))),
                Err(e) => out.push(problem(key, format!("cannot look up group {name:?}: {e}"))),
            }
        }
    }
    if let Some(dir) = c.socket.path.parent() {
        if !dir.as_os_str().is_empty() && !dir.is_dir() {
            out.push(problem(
                "socket.path",
                format!(
                    "{}: directory {} does not exist",
                    c.socket.path.display(),
                    dir.display()
                ),
            ));
        }
    }
    let iface = &c.n2k.interface;
    if !iface.is_empty() && !Path::new("/sys/class/net").join(iface).exists() {
        out.push(problem(
            "n2k.interface",
            format!("{iface}: no such network interface (the daemon retries until it appears)"),
        ));
    }
    if !c.nmea.serial.path.is_empty() && !Path::new(&c.nmea.serial.path).exists() {
        out.push(problem(
            "nmea.serial.path",
            format!("{}: no such device", c.nmea.serial.path),
        ));
    } else if !c.nmea.serial.path.is_empty() {
        out.extend(check_tty("nmea.serial.path", &c.nmea.serial.path));
    }
    if !c.gps.serial.is_empty() && Path::new(&c.gps.serial).exists() {
        out.extend(check_tty("gps.serial", &c.gps.serial));
    }
    out.extend(check_start(c));
    out
}

/// What the start itself would meet, tried without side effects: the
/// socket path is not a regular file, the NMEA TCP address binds (free and
/// on this host), and the state directory can be written.
fn check_start(c: &Config) -> Vec<Problem> {
    let mut out = Vec::new();
    if let Ok(m) = std::fs::symlink_metadata(&c.socket.path) {
        use std::os::unix::fs::FileTypeExt;
        if !m.file_type().is_socket() {
            out.push(problem(
                "socket.path",
                format!("{}: exists and is not a socket", c.socket.path.display()),
            ));
        }
    }
    out.extend(check_bind("nmea.tcp.listen", &c.nmea.tcp.listen));
    out.extend(check_bind("signalk.tcp.listen", &c.signalk.tcp.listen));
    let dir = &c.daemon.state_dir;
    if dir.is_dir() {
        let probe = dir.join(format!(".compassd-check-{}", std::process::id()));
        match std::fs::File::create(&probe) {
            Ok(_) => {
                let _ = std::fs::remove_file(&probe);
            }
            Err(e) => out.push(problem(
                "daemon.state_dir",
                format!("{}: cannot write: {}", dir.display(), io_message(&e)),
            )),
        }
    } else if dir.exists() {
        out.push(problem(
            "daemon.state_dir",
            format!("{}: exists and is not a directory", dir.display()),
        ));
    }
    out
}

/// A serial port must be a terminal: `/dev/null` or a file is not. Opened
/// without waiting for a carrier and without becoming its controlling tty.
fn check_tty(key: &str, path: &str) -> Vec<Problem> {
    use std::os::fd::AsRawFd;
    use std::os::unix::fs::OpenOptionsExt;
    let f = match std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
    {
        Ok(f) => f,
        Err(e) => {
            return vec![problem(
                key,
                format!("{path}: cannot open: {}", io_message(&e)),
            )]
        }
    };
    // SAFETY: isatty on a descriptor this function owns.
    if unsafe { libc::isatty(f.as_raw_fd()) } == 1 {
        Vec::new()
    } else {
        vec![problem(
            key,
            format!("{path}: not a serial port (not a terminal)"),
        )]
    }
}

/// Keys whose values differ between two configurations (dotted, sorted).
pub fn changed_keys(old: &Config, new: &Config) -> Vec<String> {
    let a = toml::Value::try_from(old).unwrap_or(toml::Value::Table(Default::default()));
    let b = toml::Value::try_from(new).unwrap_or(toml::Value::Table(Default::default()));
    let mut out = Vec::new();
    diff("", &a, &b, &mut out);
    out.sort();
    out
}

fn diff(prefix: &str, a: &toml::Value, b: &toml::Value, out: &mut Vec<String>) {
    match (a, b) {
        (toml::Value::Table(ta), toml::Value::Table(tb)) => {
            let keys: BTreeSet<&String> = ta.keys().chain(tb.keys()).collect();
            for k in keys {
                let path = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (ta.get(k), tb.get(k)) {
                    (Some(x), Some(y)) => diff(&path, x, y, out),
                    _ => out.push(path),
                }
            }
        }
        _ => {
            if a != b {
                out.push(prefix.to_string());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::{OffsetRefresh, OffsetSchedule};

    fn src(text: &str) -> ConfigSource {
        ConfigSource {
            name: "test.toml".into(),
            path: None,
            text: text.into(),
        }
    }

    #[test]
    fn a_log_filter_with_a_multibyte_character_is_refused_not_a_panic() {
        // The `config` fuzz target's find: tracing-subscriber's directive
        // parser slices inside the character and panics.
        let log = "\t\t\t2%\\\u{fc12}2%p\\a=0.\u{fc06}1%py d";
        let e = log_filter(log).expect_err("refused"); // ok: test
        assert!(e.contains("is not ASCII"), "{e}");
        let text = format!("[daemon]\nlog = {log:?}\n");
        let problems = match load_validated(src(&text), &[]) {
            Ok(_) => panic!("accepted {text:?}"),
            Err(e) => e.lines().join("\n"),
        };
        assert!(problems.contains("daemon.log"), "{problems}");
        assert!(log_filter("compassd=debug,info").is_ok());
        assert!(log_filter("[calibration{mode=level}]=debug").is_ok());
        // A field value the parser would compile into a huge automaton.
        let slow = format!("[k{{m=et{}C}}]", ".".repeat(60));
        let e = log_filter(&slow).expect_err("refused"); // ok: test
        assert!(e.contains("plain words"), "{e}");
        assert!(log_filter(&"a".repeat(600)).is_err());
    }

    #[test]
    fn embedded_config_is_valid_and_runs_as_a_user() {
        let l = load_validated(ConfigSource::embedded(), &[]).unwrap(); // ok: test
        assert_eq!(l.config.socket.path, PathBuf::from("/tmp/compassd.sock"));
        assert_eq!(l.config.nmea.tcp.listen, "127.0.0.1:10110");
        assert_eq!(l.config.sensors.backend, "sim");
        assert!(l.config.sim.publish_truth);
    }

    #[test]
    fn defaults_apply_to_an_empty_file() {
        let l = load_validated(src(""), &[]).unwrap(); // ok: test
        let c = l.config;
        assert_eq!(c.socket.max_clients, 64);
        assert_eq!(c.socket.max_line_bytes, 4096);
        assert_eq!(c.socket.mode_bits(), Some(0o660));
        assert_eq!(c.nmea.talker, "HC");
        assert_eq!(c.nmea.serial.baud, 4800);
        assert_eq!(c.nmea.rate_hz.hdg, 10.0);
        assert_eq!(c.nmea.tcp.listen, "");
        assert_eq!(c.declination.fixed_deg, None);
    }

    #[test]
    fn unknown_key_names_key_and_line() {
        let text = "[socket]\npath = \"/tmp/x.sock\"\n\n[nmea]\ntalker = \"HC\"\nfoo = 1\n";
        let e = load(src(text), &[]).unwrap_err();
        let s = e.to_string();
        assert!(
            s.starts_with("test.toml:6: nmea.foo: unknown field `foo`, expected one of"),
            "{s}"
        );
        assert_eq!(e.lines().len(), 1);
    }

    #[test]
    fn wrong_type_and_syntax_give_the_line() {
        let e = load(src("[sensors]\n\nrate_hz = \"fast\"\n"), &[]).unwrap_err();
        let s = e.to_string();
        assert!(
            s.starts_with("test.toml:3: sensors.rate_hz: invalid type"),
            "{s}"
        );
        let e = load(src("[core]\ndamping_s = 1\n[core\n"), &[]).unwrap_err();
        assert!(e.to_string().starts_with("test.toml:3: "), "{e}");
        let e = load(src("[bogus]\nx = 1\n"), &[]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("test.toml:1: bogus: unknown field `bogus`"),
            "{e}"
        );
    }

    #[test]
    fn overrides_set_values_with_types() {
        let sets = [
            "socket.path=/tmp/c.sock".to_string(),
            "declination.fixed_deg=-12.5".to_string(),
            "nmea.tcp.listen=127.0.0.1:0".to_string(),
            "nmea.rate_hz.xdr=2".to_string(),
            "sim.publish_truth=true".to_string(),
            "nmea.talker=\"HE\"".to_string(),
        ];
        let l = load_validated(src(""), &sets).unwrap(); // ok: test
        assert_eq!(l.config.socket.path, PathBuf::from("/tmp/c.sock"));
        assert_eq!(l.config.declination.fixed_deg, Some(-12.5));
        assert_eq!(l.config.nmea.tcp.listen, "127.0.0.1:0");
        assert_eq!(l.config.nmea.rate_hz.xdr, 2.0);
        assert_eq!(l.config.nmea.talker, "HE");
        assert!(l.overridden.contains("socket.path"));
    }

    #[test]
    fn override_that_parses_as_a_number_falls_back_to_a_string() {
        let l = load(src(""), &["daemon.log=1".to_string()]).unwrap(); // ok: test
        assert_eq!(l.config.daemon.log, "1");
    }

    #[test]
    fn bad_overrides_name_the_key() {
        let e = load(src(""), &["socket.pth=/x".to_string()]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("--set socket.pth=/x: unknown field `pth`"),
            "{e}"
        );
        let e = load(
            src("[socket]\nmode = \"0600\"\n"),
            &["socket=3".to_string()],
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "--set socket=3: socket is a table; set one of its keys"
        );
        let e = load(src(""), &["socket=3".to_string()]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--set socket=3: invalid type: integer `3`, expected struct SocketConfig"
        );
        let e = load(src(""), &["socket.path.x=3".to_string()]).unwrap_err();
        assert!(e.to_string().starts_with("--set socket.path.x=3: "), "{e}");
        let e = load(src(""), &["sensors.rate_hz=fast".to_string()]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("--set sensors.rate_hz=fast: invalid type: string"),
            "{e}"
        );
        let e = load(src(""), &["novalue".to_string()]).unwrap_err();
        assert!(e.to_string().contains("expected KEY=VALUE"), "{e}");
    }

    #[test]
    fn validation_reports_every_problem_with_its_line() {
        let text = "\
[socket]
mode = \"0999\"
max_clients = 0

[core]
mounting = \"x-forward,x-down\"
damping_s = -1

[nmea]
talker = \"hc\"
";
        let l = load(src(text), &["sensors.backend=ouija".to_string()]).unwrap(); // ok: test
        let lines: Vec<String> = l.problems().iter().map(|p| p.to_string()).collect();
        assert_eq!(lines.len(), 6, "{lines:#?}");
        assert_eq!(
            lines[0],
            "test.toml:2: socket.mode: \"0999\" is not an octal file mode like \"0660\""
        );
        assert_eq!(
            lines[1],
            "test.toml:3: socket.max_clients: 0 is outside [1, 4096]"
        );
        assert_eq!(
            lines[2],
            "--set: sensors.backend: unknown backend \"ouija\"; known: sim, hardware"
        );
        assert!(
            lines[3].starts_with("test.toml:6: core.mounting: "),
            "{}",
            lines[3]
        );
        assert_eq!(
            lines[4],
            "test.toml:7: core.damping_s: -1 is outside [0, 600] s"
        );
        assert_eq!(
            lines[5],
            "test.toml:10: nmea.talker: \"hc\" is not a two-letter talker ID like \"HC\""
        );
    }

    #[test]
    fn serial_rates_beyond_the_link_are_refused_with_the_arithmetic() {
        let sets = [
            "nmea.serial.path=/dev/ttyS0".to_string(),
            "nmea.rate_hz.hdg=10".to_string(),
            "nmea.rate_hz.xdr=10".to_string(),
        ];
        let l = load(src(""), &sets).unwrap(); // ok: test
        let p = l.problems();
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].key, "nmea.rate_hz");
        assert_eq!(
            p[0].message,
            "sentences need 10 x 27 (hdg) + 1 x 19 (hdt) + 10 x 42 (xdr) + 1 x 21 (rot) = 730 B/s, \
             more than 4800 baud carries (480 B/s); lower nmea.rate_hz or raise nmea.serial.baud"
        );
        let mut sets = sets.to_vec();
        sets.push("nmea.serial.baud=38400".into());
        assert!(load_validated(src(""), &sets).is_ok());
    }

    #[test]
    fn offset_refresh_forms() {
        let l = load(src("[core]\noffset_refresh = { every_n = 10 }\n"), &[]).unwrap(); // ok: test
        assert_eq!(l.config.core.offset_refresh, OffsetRefresh::EveryN(10));
        let l = load(src("[core]\noffset_refresh = { every_s = 2.5 }\n"), &[]).unwrap(); // ok: test
        assert_eq!(
            l.config.core.offset_refresh.schedule(),
            OffsetSchedule::EverySeconds(2.5)
        );
        let l = load(src("[core]\noffset_refresh = \"every_sample\"\n"), &[]).unwrap(); // ok: test
        assert_eq!(l.config.core.offset_refresh, OffsetRefresh::EverySample);
        let e = load(src("[core]\noffset_refresh = \"weekly\"\n"), &[]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("test.toml:2: core.offset_refresh: "),
            "{e}"
        );
    }

    #[test]
    fn changed_keys_lists_leaves() {
        let a = Config::default();
        let mut b = a.clone();
        b.core.damping_s = 2.0;
        b.declination.fixed_deg = Some(3.0);
        b.nmea.tcp.listen = "127.0.0.1:1".into();
        assert_eq!(
            changed_keys(&a, &b),
            vec!["core.damping_s", "declination.fixed_deg", "nmea.tcp.listen"]
        );
        assert!(changed_keys(&a, &a).is_empty());
    }

    #[test]
    fn sim_and_sensors_problems_name_their_line() {
        let text = "\
[sensors]
backend = \"sim\"

[sim]
seed = 2

[sim.bridge]
amp_gain = [230.0, 0.0, 230.0]

[[sim.scenario]]
kind = \"steady\"
duration_s = 10.0

[[sim.scenario]]
kind = \"turn\"
rate_dps = 3.0
";
        let l = load(src(text), &[]).unwrap(); // ok: test
        let lines: Vec<String> = l.problems().iter().map(|p| p.to_string()).collect();
        assert_eq!(
            lines,
            [
                "test.toml:14: sim.scenario[1].duration_s: a turn needs exactly one of duration_s and angle_deg",
                "test.toml:8: sim.bridge.amp_gain[1]: must be > 0 (got 0)"
            ]
        );
        let fixed = text.replace("0.0, 230.0", "230.0, 230.0");
        let l = load(src(&fixed), &[]).unwrap(); // ok: test
        let lines: Vec<String> = l.problems().iter().map(|p| p.to_string()).collect();
        assert_eq!(
            lines,
            ["test.toml:14: sim.scenario[1].duration_s: a turn needs exactly one of duration_s and angle_deg"]
        );
        let e = load(src(&format!("{fixed}speed = 3\n")), &[]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("test.toml:17: sim.scenario[1].speed: unknown field `speed`"),
            "{e}"
        );
        let e = load(
            src("[sensors.mag]\nchip = \"hmc5883l\"\nrange_gauss = true\n"),
            &[],
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "test.toml:3: sensors.mag.range_gauss: invalid type: boolean `true`, expected f64"
        );
        let l = load(
            src("[sensors]\nbackend = \"hardware\"\n[sensors.mag]\nchip = \"hmc5883l\"\nrange_gauss = 3.0\n"),
            &[],
        )
        .unwrap(); // ok: test
        let lines: Vec<String> = l.problems().iter().map(|p| p.to_string()).collect();
        assert_eq!(
            lines,
            ["test.toml:5: sensors.mag.range_gauss: 3: the HMC5883L has 0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6 or 8.1"]
        );
    }

    #[test]
    fn hardware_tables_are_required_only_by_the_hardware_backend() {
        let l = load_validated(src("[sensors]\nbackend = \"sim\"\n"), &[]);
        assert!(l.is_ok());
        let l = load(src("[sensors]\nbackend = \"hardware\"\n"), &[]).unwrap(); // ok: test
        let lines: Vec<String> = l.problems().iter().map(|p| p.to_string()).collect();
        assert_eq!(
            lines,
            ["test.toml:1: sensors.mag: the hardware backend needs a [sensors.mag] table (see config/examples/)"]
        );
    }

    #[test]
    fn sim_rate_is_the_sensors_rate() {
        let l = load_validated(
            src("[sensors]\nrate_hz = 20.0\n[sim]\nmag_rate_hz = 5.0\n"),
            &[],
        )
        .unwrap(); // ok: test
        let sc =
            sensors::sim_config(&l.config.sensors, &l.config.core.mounting, &l.config.sim).unwrap(); // ok: test
        assert_eq!(sc.mag_rate_hz, 20.0);
    }

    #[test]
    fn every_sensor_mounting_defaults_to_core_mounting() {
        let text = "[core]\nmounting = \"x-forward,z-up\"\n";
        let l = load_validated(src(text), &[]).unwrap(); // ok: test
        let c = &l.config;
        assert_eq!(c.core.accel_mounting, None);
        let cc = super::super::backend::compass_config(c).unwrap(); // ok: test
        assert_eq!(cc.accel_mounting, cc.mag_mounting);
        let sc = sensors::sim_config(&c.sensors, &c.core.mounting, &c.sim).unwrap(); // ok: test
        assert_eq!(sc.mounting.as_deref(), Some("x-forward,z-up"));
        // Their own keys win.
        let text = format!(
            "{text}accel_mounting = \"x-forward,z-down\"\n[sim]\nmounting = \"y-forward,z-up\"\n"
        );
        let l = load_validated(src(&text), &[]).unwrap(); // ok: test
        let c = &l.config;
        let cc = super::super::backend::compass_config(c).unwrap(); // ok: test
        assert_eq!(
            Some(cc.accel_mounting),
            crate::core::Mounting::from_name("x-forward,z-down").ok()
        );
        let sc = sensors::sim_config(&c.sensors, &c.core.mounting, &c.sim).unwrap(); // ok: test
        assert_eq!(sc.mounting.as_deref(), Some("y-forward,z-up"));
        // A bad core.mounting is reported once, at its own key.
        let l = load(src("[core]\nmounting = \"x-forward,x-up\"\n"), &[]).unwrap(); // ok: test
        let keys: Vec<String> = l.problems().into_iter().map(|p| p.key).collect();
        assert_eq!(keys, ["core.mounting"]);
    }

    #[test]
    fn changed_keys_reach_into_sim_and_sensors_tables() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/config");
        let mut files = vec![format!("{dir}/sim.toml"), format!("{dir}/compassd.toml")];
        let examples = std::fs::read_dir(format!("{dir}/examples")).unwrap(); // ok: test
        for e in examples {
            files.push(e.unwrap().path().display().to_string()); // ok: test
        }
        for f in &files {
            let l = load(ConfigSource::read(Path::new(f)).unwrap(), &[]).unwrap(); // ok: test
                                                                                   // SIGHUP diffs the serialised form: it must exist for every file.
            assert!(toml::Value::try_from(&l.config).is_ok(), "{f}");
            assert!(changed_keys(&l.config, &l.config.clone()).is_empty(), "{f}");
        }
        let base = load(src(&std::fs::read_to_string(&files[0]).unwrap()), &[]).unwrap(); // ok: test
        let sets = [
            "sim.seed=7".to_string(),
            "sim.bridge.noise_ug=10.0".to_string(),
        ];
        let new = load(src(&std::fs::read_to_string(&files[0]).unwrap()), &sets).unwrap(); // ok: test
        assert_eq!(
            changed_keys(&base.config, &new.config),
            ["sim.bridge.noise_ug", "sim.seed"]
        );
        let hw = format!("{dir}/examples/hmc1022-ads1115-tufftilt.toml");
        let text = std::fs::read_to_string(&hw).unwrap(); // ok: test
        let a = load(src(&text), &[]).unwrap(); // ok: test
        let b = load(src(&text), &["sensors.mag.i2c=/dev/i2c-2".to_string()]).unwrap(); // ok: test
        assert_eq!(changed_keys(&a.config, &b.config), ["sensors.mag.i2c"]);
    }

    #[test]
    fn check_system_names_missing_devices_and_groups() {
        let mut c = Config::default();
        c.socket.path = "/nonexistent-dir/c.sock".into();
        c.socket.group = Some("no-such-group-xyz".into());
        c.nmea.serial.path = "/dev/ttyNOPE9".into();
        let p: Vec<String> = check_system(&c).iter().map(|p| p.to_string()).collect();
        assert_eq!(
            p,
            vec![
                "socket.group: no such group \"no-such-group-xyz\"".to_string(),
                "socket.path: /nonexistent-dir/c.sock: directory /nonexistent-dir does not exist"
                    .to_string(),
                "nmea.serial.path: /dev/ttyNOPE9: no such device".to_string(),
            ]
        );
    }
}
