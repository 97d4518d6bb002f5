//! NMEA 0183 output: picks which sentences each report yields (per-sentence
//! rates; no heading sentences while the heading is invalid; HDT only with a
//! known declination), and the sinks that carry them: a TCP server, a
//! serial port and a UDP sender.
//!
//! PTNTHTM (True North) carries the status letters, so it is sent whatever
//! the heading's state, the way the HMR3000 and TNT compasses do it: the
//! letters say what is wrong (C uncalibrated, L/P field or dip alarm, M/O
//! warning) and, while the heading is invalid (alarm, tilt out of range),
//! the heading field is left empty rather than carrying a wrong number.
//! Pitch, roll, dip and the horizontal field (`field_ut * cos(dip)`) are
//! always filled.
//!
//! A profile (`nmea.profile`) picks the sentences and rates a consumer
//! reads best (see [`NmeaProfile`]); "custom" takes them from
//! `[nmea.rate_hz]`.
//!
//! Every sink reads its own subscription of a broadcast of sentences, so a
//! slow client or a stalled serial line loses sentences (counted) and never
//! delays the encoder, the other sinks or the sensor loop. Sentence text is
//! made in one place, [`sentences`].

use std::io::Write;
use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::{broadcast, watch};

use crate::acquisition::Published;
use crate::core::Attitude;

use serde::{Deserialize, Serialize};

use super::linecast::LineServer;
use super::pacing::Decimator;
use crate::daemon::status::PublisherCounters;
use crate::daemon::status::SinkCounters;
use crate::diag::{finite_in, io_message, problem, Problem};
use crate::linein::BAUD_RATES;
use crate::shutdown::Shutdown;

/// The sentence types compassd sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SentenceKind {
    Hdg,
    Hdt,
    Ths,
    Hdm,
    Xdr,
    Rot,
    Ptnthtm,
}

impl SentenceKind {
    pub const ALL: [SentenceKind; 7] = [
        SentenceKind::Hdg,
        SentenceKind::Hdt,
        SentenceKind::Ths,
        SentenceKind::Hdm,
        SentenceKind::Xdr,
        SentenceKind::Rot,
        SentenceKind::Ptnthtm,
    ];
    pub fn name(self) -> &'static str {
        match self {
            SentenceKind::Hdg => "hdg",
            SentenceKind::Hdt => "hdt",
            SentenceKind::Ths => "ths",
            SentenceKind::Hdm => "hdm",
            SentenceKind::Xdr => "xdr",
            SentenceKind::Rot => "rot",
            SentenceKind::Ptnthtm => "ptnthtm",
        }
    }
    fn rate(self, r: &NmeaRates) -> f64 {
        match self {
            SentenceKind::Hdg => r.hdg,
            SentenceKind::Hdt => r.hdt,
            SentenceKind::Ths => r.ths,
            SentenceKind::Hdm => r.hdm,
            SentenceKind::Xdr => r.xdr,
            SentenceKind::Rot => r.rot,
            SentenceKind::Ptnthtm => r.ptnthtm,
        }
    }
}

/// How sentences are written (live-changeable by SIGHUP).
#[derive(Debug, Clone, PartialEq)]
pub struct NmeaSettings {
    pub talker: String,
    pub hdg_mode: HdgMode,
    pub xdr_pitch: String,
    pub xdr_roll: String,
    pub rates: NmeaRates,
    /// PTNTHTM carries the true heading (what True North defines and gpsd
    /// reads into its ATT, beside HDT) rather than the magnetic one.
    pub ptnthtm_true: bool,
}

impl NmeaSettings {
    pub fn from_config(n: &NmeaConfig) -> NmeaSettings {
        let (p, r) = n.xdr_pitch_roll();
        NmeaSettings {
            talker: n.talker.clone(),
            hdg_mode: n.hdg_mode,
            xdr_pitch: p.to_string(),
            xdr_roll: r.to_string(),
            rates: n.profile.rates().unwrap_or(n.rate_hz),
            ptnthtm_true: n.profile == NmeaProfile::Gpsd,
        }
    }
}

/// Whether a report may carry a sentence of this kind: heading sentences
/// (HDG, HDT, HDM, ROT) only while the heading is valid, HDT only with a
/// true heading, XDR only with a fresh tilt, ROT once it is known; PTNTHTM
/// always (it carries the status letters; see the module comment); THS
/// whenever the declination is known, in mode V while the heading is
/// invalid.
pub fn allowed(kind: SentenceKind, att: &Attitude) -> bool {
    match kind {
        SentenceKind::Ptnthtm => true,
        SentenceKind::Ths => att.heading_deg.is_some(),
        SentenceKind::Hdg | SentenceKind::Hdm => att.heading_valid(),
        SentenceKind::Hdt => att.heading_valid() && att.heading_deg.is_some(),
        SentenceKind::Rot => att.heading_valid() && att.rot_dpm.is_some(),
        SentenceKind::Xdr => !att.flags.tilt_stale,
    }
}

/// Per-sentence rate limiting by report time.
#[derive(Debug, Clone)]
pub struct SentencePicker {
    decimators: Vec<(SentenceKind, Decimator)>,
}

impl SentencePicker {
    pub fn new(rates: &NmeaRates, sensor_period_s: f64) -> SentencePicker {
        SentencePicker {
            decimators: SentenceKind::ALL
                .iter()
                .map(|k| (*k, Decimator::new(Some(k.rate(rates)), sensor_period_s)))
                .collect(),
        }
    }

    /// The kinds this report carries.
    pub fn pick(&mut self, att: &Attitude) -> Vec<SentenceKind> {
        let mut out = Vec::new();
        for (kind, d) in self.decimators.iter_mut() {
            if !d.disabled() && allowed(*kind, att) && d.pass(att.t_s) {
                out.push(*kind);
            }
        }
        out
    }
}

/// The sentences (each with checksum and CRLF) for one report and the kinds
/// picked for it. The one place sentence text is made.
pub fn sentences(att: &Attitude, cfg: &NmeaSettings, kinds: &[SentenceKind]) -> Vec<String> {
    encoder::sentences(att, cfg, kinds)
}

/// The HDG sentence's form (see docs/interop.md): the encoder's own type.
pub use crate::nmea::HdgMode;

/// `nmea.profile`: the sentences and rates for one kind of consumer
/// (docs/marine.md has the table of what each reads).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NmeaProfile {
    /// `[nmea.rate_hz]` as configured (the default, so that existing
    /// configurations keep their sentences).
    #[default]
    Custom,
    /// OpenCPN (and its dashboard): HDG 10 Hz (magnetic, deviation applied,
    /// variation when known), XDR pitch/roll 2 Hz, ROT 2 Hz.
    Opencpn,
    /// gpsd: HDT and PTNTHTM at 10 Hz, which gpsd 3.22 turns into ATT
    /// (heading, pitch, roll, dip, status letters); PTNTHTM then carries
    /// the true heading, as True North defines it, so both agree.
    Gpsd,
    /// Radar overlay (radar_pi, BR24radar_pi): HDT at 10 Hz, nothing else.
    Radar,
}

impl NmeaProfile {
    /// The profile's rates; `None` for "custom" (`[nmea.rate_hz]`).
    pub fn rates(self) -> Option<NmeaRates> {
        let none = NmeaRates {
            hdg: 0.0,
            hdt: 0.0,
            ths: 0.0,
            hdm: 0.0,
            xdr: 0.0,
            rot: 0.0,
            ptnthtm: 0.0,
        };
        match self {
            NmeaProfile::Custom => None,
            NmeaProfile::Opencpn => Some(NmeaRates {
                hdg: 10.0,
                xdr: 2.0,
                rot: 2.0,
                ..none
            }),
            NmeaProfile::Gpsd => Some(NmeaRates {
                hdt: 10.0,
                ptnthtm: 10.0,
                ..none
            }),
            NmeaProfile::Radar => Some(NmeaRates { hdt: 10.0, ..none }),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            NmeaProfile::Custom => "custom",
            NmeaProfile::Opencpn => "opencpn",
            NmeaProfile::Gpsd => "gpsd",
            NmeaProfile::Radar => "radar",
        }
    }
}

/// `[nmea.rate_hz]`: sentences per second, 0 disables.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NmeaRates {
    pub hdg: f64,
    pub hdt: f64,
    /// THS (true heading with its mode; V while the heading is invalid).
    pub ths: f64,
    pub hdm: f64,
    pub xdr: f64,
    pub rot: f64,
    /// PTNTHTM (True North heading, status letters, pitch, roll, dip, field).
    pub ptnthtm: f64,
}

impl Default for NmeaRates {
    /// Fits a 4800-baud link: 10*27 + 19 + 42 + 21 = 352 of 480 B/s.
    fn default() -> Self {
        NmeaRates {
            hdg: 10.0,
            hdt: 1.0,
            ths: 0.0,
            hdm: 0.0,
            xdr: 1.0,
            rot: 1.0,
            ptnthtm: 0.0,
        }
    }
}

impl NmeaRates {
    pub fn pairs(&self) -> [(&'static str, f64); 7] {
        [
            ("hdg", self.hdg),
            ("hdt", self.hdt),
            ("ths", self.ths),
            ("hdm", self.hdm),
            ("xdr", self.xdr),
            ("rot", self.rot),
            ("ptnthtm", self.ptnthtm),
        ]
    }
}

/// `[nmea.tcp]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NmeaTcpConfig {
    /// Listen address, e.g. "127.0.0.1:10110"; empty disables the server.
    pub listen: String,
    pub max_clients: usize,
}

impl Default for NmeaTcpConfig {
    fn default() -> Self {
        NmeaTcpConfig {
            listen: String::new(),
            max_clients: 16,
        }
    }
}

/// `[nmea.serial]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NmeaSerialConfig {
    /// Serial device, e.g. "/dev/ttyUSB0"; empty disables it.
    pub path: String,
    pub baud: u32,
}

impl Default for NmeaSerialConfig {
    fn default() -> Self {
        NmeaSerialConfig {
            path: String::new(),
            baud: 4800,
        }
    }
}

/// `[nmea.udp]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct NmeaUdpConfig {
    /// Destination "host:port"; empty disables it.
    pub target: String,
}

/// `[nmea]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NmeaConfig {
    /// Which sentences at which rates: a consumer's profile, or "custom"
    /// for `rate_hz`.
    pub profile: NmeaProfile,
    /// Two-letter talker ID: HC magnetic compass.
    pub talker: String,
    pub hdg_mode: HdgMode,
    /// Transducer names of pitch and roll in XDR.
    pub xdr_names: Vec<String>,
    pub rate_hz: NmeaRates,
    pub tcp: NmeaTcpConfig,
    pub serial: NmeaSerialConfig,
    pub udp: NmeaUdpConfig,
}

impl Default for NmeaConfig {
    fn default() -> Self {
        NmeaConfig {
            profile: NmeaProfile::Custom,
            talker: "HC".into(),
            hdg_mode: HdgMode::Interop,
            xdr_names: vec!["PTCH".into(), "ROLL".into()],
            rate_hz: NmeaRates::default(),
            tcp: NmeaTcpConfig::default(),
            serial: NmeaSerialConfig::default(),
            udp: NmeaUdpConfig::default(),
        }
    }
}

impl NmeaConfig {
    /// Every problem with `[nmea]`, each naming its key.
    pub fn validate(&self) -> Vec<Problem> {
        let mut out = Vec::new();
        if self.talker.len() != 2 || !self.talker.bytes().all(|b| b.is_ascii_uppercase()) {
            out.push(problem(
                "nmea.talker",
                format!(
                    "{:?} is not a two-letter talker ID like \"HC\"",
                    self.talker
                ),
            ));
        }
        if self.xdr_names.len() != 2 {
            out.push(problem(
                "nmea.xdr_names",
                format!(
                    "expected two names (pitch, roll), e.g. [\"PTCH\", \"ROLL\"]; got {}",
                    self.xdr_names.len()
                ),
            ));
        }
        for name in &self.xdr_names {
            if !crate::nmea::is_transducer_name(name) {
                out.push(problem(
                    "nmea.xdr_names",
                    format!(
                        "{name:?} is not a transducer name (1-{} upper-case letters or digits)",
                        crate::nmea::MAX_TRANSDUCER_NAME
                    ),
                ));
            }
        }
        if self.profile != NmeaProfile::Custom && self.rate_hz != NmeaRates::default() {
            out.push(problem(
                "nmea.rate_hz",
                format!(
                    "applies only with nmea.profile = \"custom\"; the {:?} profile sets its own \
                     rates (remove [nmea.rate_hz], or set nmea.profile = \"custom\")",
                    self.profile.name()
                ),
            ));
        }
        for (k, r) in self.rate_hz.pairs() {
            finite_in(
                &mut out,
                &format!("nmea.rate_hz.{k}"),
                r,
                0.0,
                50.0,
                true,
                " Hz",
            );
        }
        if !self.tcp.listen.is_empty() {
            if let Err(e) = self.tcp.listen.to_socket_addrs() {
                out.push(problem(
                    "nmea.tcp.listen",
                    format!(
                        "{:?} is not an address like \"127.0.0.1:10110\": {}",
                        self.tcp.listen,
                        io_message(&e)
                    ),
                ));
            }
        }
        if self.tcp.max_clients == 0 || self.tcp.max_clients > 1024 {
            out.push(problem(
                "nmea.tcp.max_clients",
                format!("{} is outside [1, 1024]", self.tcp.max_clients),
            ));
        }
        if !BAUD_RATES.contains(&self.serial.baud) {
            out.push(problem(
                "nmea.serial.baud",
                format!(
                    "{} is not one of {}",
                    self.serial.baud,
                    BAUD_RATES
                        .iter()
                        .map(|b| b.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        } else if !self.serial.path.is_empty() {
            if let Err(msg) = serial_capacity_check(self) {
                out.push(problem("nmea.rate_hz", msg));
            }
        }
        if !self.udp.target.is_empty() {
            if let Err(e) = self.udp.target.to_socket_addrs() {
                out.push(problem(
                    "nmea.udp.target",
                    format!(
                        "{:?} is not an address like \"192.168.1.255:10110\": {}",
                        self.udp.target,
                        io_message(&e)
                    ),
                ));
            }
        }
        out
    }

    /// Names of pitch and roll in XDR (the defaults when the list is short).
    pub fn xdr_pitch_roll(&self) -> (&str, &str) {
        (
            self.xdr_names.first().map(|s| s.as_str()).unwrap_or("PTCH"),
            self.xdr_names.get(1).map(|s| s.as_str()).unwrap_or("ROLL"),
        )
    }
}

/// Refuses sentence rates that a serial link at `nmea.serial.baud` cannot
/// carry (10 bits per byte on the wire), with the arithmetic.
pub fn serial_capacity_check(n: &NmeaConfig) -> Result<(), String> {
    let s = NmeaSettings::from_config(n);
    let capacity = f64::from(n.serial.baud) / 10.0;
    let mut terms = Vec::new();
    let mut total = 0.0;
    for kind in SentenceKind::ALL {
        let r = kind.rate(&s.rates);
        if r > 0.0 {
            let len = encoder::worst_case_bytes(kind, &s);
            total += r * len as f64;
            terms.push(format!("{r} x {len} ({})", kind.name()));
        }
    }
    if total <= capacity {
        return Ok(());
    }
    Err(format!(
        "sentences need {} = {total:.0} B/s, more than {} baud carries ({capacity:.0} B/s); \
         lower nmea.rate_hz or raise nmea.serial.baud",
        terms.join(" + "),
        n.serial.baud
    ))
}

/// The daemon's sentences through the project's one encoder, `crate::nmea`.
mod encoder {
    use super::{NmeaSettings, SentenceKind};
    use crate::core::Attitude;
    use crate::nmea::{self, Talker};

    pub fn sentences(att: &Attitude, cfg: &NmeaSettings, kinds: &[SentenceKind]) -> Vec<String> {
        // The talker is validated with the configuration; HC is the fallback
        // that can never be wrong.
        let t = Talker::new(&cfg.talker).unwrap_or(Talker::HC);
        let mut out = Vec::with_capacity(kinds.len());
        for kind in kinds {
            let s = match kind {
                SentenceKind::Hdg => {
                    // The damped magnetic heading; strict form takes the
                    // deviation back out of it.
                    let var = att.declination_deg;
                    match cfg.hdg_mode {
                        nmea::HdgMode::Interop => nmea::hdg(t, att.mheading_deg, None, var),
                        nmea::HdgMode::Strict => nmea::hdg(
                            t,
                            crate::core::heading::wrap360(att.mheading_deg - att.deviation_deg),
                            Some(att.deviation_deg),
                            var,
                        ),
                    }
                }
                SentenceKind::Hdt => match att.heading_deg {
                    Some(h) => nmea::hdt(t, h),
                    None => continue,
                },
                SentenceKind::Ths => {
                    if att.heading_deg.is_none() {
                        continue;
                    }
                    nmea::ths(
                        t,
                        att.heading_deg.filter(|_| att.heading_valid()),
                        att.flags.gyro_hold,
                    )
                }
                SentenceKind::Hdm => nmea::hdm(t, att.mheading_deg),
                SentenceKind::Xdr => nmea::xdr_angles(
                    t,
                    &[
                        (att.pitch_deg.clamp(-90.0, 90.0), cfg.xdr_pitch.as_str()),
                        (att.roll_deg.clamp(-180.0, 180.0), cfg.xdr_roll.as_str()),
                    ],
                ),
                SentenceKind::Rot => match att.rot_dpm {
                    Some(r) => nmea::rot(
                        t,
                        r.clamp(-nmea::MAX_ABS_ROT_DPM, nmea::MAX_ABS_ROT_DPM),
                        true,
                    ),
                    None => continue,
                },
                SentenceKind::Ptnthtm => ptnthtm(att, cfg.ptnthtm_true),
            };
            // A value the sentence cannot carry is dropped, never sent wrong.
            if let Ok(s) = s {
                out.push(s);
            }
        }
        out
    }

    /// PTNTHTM from a report: the magnetic heading, or with `true_heading`
    /// the true one (empty while invalid or, for true, unknown), the status
    /// letters, pitch and roll, dip and the horizontal field.
    fn ptnthtm(att: &Attitude, true_heading: bool) -> Result<String, nmea::NmeaError> {
        let dip = att.dip_deg.clamp(-90.0, 90.0);
        let heading = if true_heading {
            att.heading_deg
        } else {
            Some(att.mheading_deg)
        }
        .filter(|_| att.heading_valid());
        let s = nmea::ptnthtm(
            heading.unwrap_or(0.0),
            att.mag_st.as_char(),
            att.pitch_deg.clamp(-90.0, 90.0),
            att.pitch_st.as_char(),
            att.roll_deg.clamp(-180.0, 180.0),
            att.roll_st.as_char(),
            dip,
            att.field_ut * dip.to_radians().cos(),
        )?;
        if heading.is_some() {
            return Ok(s);
        }
        // The encoder has no empty heading: take its validated fields and
        // blank the first one.
        let body = nmea::verify(&s)?;
        match body
            .split_once(',')
            .and_then(|(_, rest)| rest.split_once(','))
        {
            Some((_, rest)) => Ok(nmea::frame(&format!("PTNTHTM,,{rest}"))),
            None => Err(nmea::NmeaError::NoChecksum),
        }
    }

    /// The longest sentence of a kind, CRLF included.
    pub fn worst_case_bytes(kind: SentenceKind, cfg: &NmeaSettings) -> usize {
        match kind {
            SentenceKind::Hdg => nmea::sentence_bytes(nmea::SentenceKind::Hdg(cfg.hdg_mode)),
            SentenceKind::Hdt => nmea::sentence_bytes(nmea::SentenceKind::Hdt),
            SentenceKind::Ths => nmea::sentence_bytes(nmea::SentenceKind::Ths),
            SentenceKind::Hdm => nmea::sentence_bytes(nmea::SentenceKind::Hdm),
            SentenceKind::Rot => nmea::sentence_bytes(nmea::SentenceKind::Rot),
            SentenceKind::Ptnthtm => nmea::ptnthtm(
                359.9,
                'N',
                -90.0,
                'N',
                -180.0,
                'N',
                -90.0,
                nmea::MAX_HORIZONTAL_FIELD_UT,
            )
            .map_or(nmea::MAX_SENTENCE_LEN, |s| s.len()),
            SentenceKind::Xdr => nmea::xdr_angles(
                Talker::HC,
                &[
                    (-90.0, cfg.xdr_pitch.as_str()),
                    (-180.0, cfg.xdr_roll.as_str()),
                ],
            )
            .map_or(nmea::MAX_SENTENCE_LEN, |s| s.len()),
        }
    }
}

/// The encoder task: turns reports into sentences for the sinks.
pub async fn run_encoder(
    mut reports: broadcast::Receiver<Arc<Published>>,
    mut settings: watch::Receiver<NmeaSettings>,
    sensor_period_s: f64,
    out: broadcast::Sender<Arc<str>>,
    counters: Arc<PublisherCounters>,
    mut shutdown: Shutdown,
) {
    let mut current = settings.borrow_and_update().clone();
    let mut picker = SentencePicker::new(&current.rates, sensor_period_s);
    loop {
        tokio::select! {
            _ = shutdown.recv() => return,
            changed = settings.changed() => {
                if changed.is_err() {
                    continue;
                }
                current = settings.borrow_and_update().clone();
                picker = SentencePicker::new(&current.rates, sensor_period_s);
            }
            r = reports.recv() => match r {
                Ok(p) => {
                    counters.received.fetch_add(1, Ordering::Relaxed);
                    let kinds = picker.pick(&p.att);
                    for s in sentences(&p.att, &current, &kinds) {
                        // No sink subscribed is fine.
                        let _ = out.send(Arc::from(s));
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    counters.dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
        }
    }
}

/// The NMEA TCP server: every client gets every sentence; a client that
/// does not keep up loses sentences; over `max_clients` the longest-connected
/// client of the busiest address makes room (see [`super::linecast`]).
pub async fn tcp_server(
    listener: TcpListener,
    max_clients: usize,
    sentences: broadcast::Sender<Arc<str>>,
    stats: Arc<SinkCounters>,
    shutdown: Shutdown,
) {
    LineServer {
        label: "NMEA TCP",
        max_clients,
        greeting: None,
    }
    .serve(listener, sentences, stats, shutdown)
    .await;
}

/// Sends sentences as UDP datagrams, one per sentence.
pub async fn udp_sender(
    socket: UdpSocket,
    target: SocketAddr,
    mut rx: broadcast::Receiver<Arc<str>>,
    stats: Arc<SinkCounters>,
    mut shutdown: Shutdown,
) {
    loop {
        let m = tokio::select! {
            _ = shutdown.recv() => return,
            m = rx.recv() => m,
        };
        match m {
            Ok(s) => match socket.send_to(s.as_bytes(), target).await {
                Ok(_) => {
                    stats.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => stats.set_error(format!("send to {target}: {}", io_message(&e))),
            },
            Err(broadcast::error::RecvError::Lagged(k)) => {
                stats.dropped.fetch_add(k, Ordering::Relaxed);
            }
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

/// Opens the serial output port.
pub fn open_serial(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>, String> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(500))
        .open()
        .map_err(|e| e.to_string())
}

/// The serial sink: blocking writes on its own thread. A port that fails is
/// closed and reopened with backoff (1 s doubling to 30 s); sentences that
/// arrive meanwhile are dropped and counted. Ends when the sentence
/// broadcast closes or `stop` is set.
pub fn spawn_serial(
    port: Box<dyn serialport::SerialPort>,
    path: String,
    baud: u32,
    rx: broadcast::Receiver<Arc<str>>,
    stats: Arc<SinkCounters>,
    stop: Shutdown,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("nmea-serial".into())
        .spawn(move || serial_loop(Some(port), &path, baud, rx, &stats, &stop))
}

fn serial_loop(
    mut port: Option<Box<dyn serialport::SerialPort>>,
    path: &str,
    baud: u32,
    mut rx: broadcast::Receiver<Arc<str>>,
    stats: &SinkCounters,
    stop: &Shutdown,
) {
    let mut backoff = Duration::from_secs(1);
    loop {
        if stop.is_shutdown() {
            return;
        }
        let mut p = match port.take() {
            Some(p) => p,
            None => match open_serial(path, baud) {
                Ok(p) => {
                    tracing::info!(path, "NMEA serial port reopened");
                    stats.set_state("ok");
                    backoff = Duration::from_secs(1);
                    p
                }
                Err(e) => {
                    stats.reopen_attempts.fetch_add(1, Ordering::Relaxed);
                    stats.set_error(format!("open {path}: {e}"));
                    // Sleep in small steps so that a stop is noticed, and
                    // count what arrives meanwhile as dropped.
                    let mut waited = Duration::ZERO;
                    while waited < backoff && !stop.is_shutdown() {
                        std::thread::sleep(Duration::from_millis(50));
                        waited += Duration::from_millis(50);
                        loop {
                            match rx.try_recv() {
                                Ok(_) => {
                                    stats.dropped.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(broadcast::error::TryRecvError::Lagged(k)) => {
                                    stats.dropped.fetch_add(k, Ordering::Relaxed);
                                }
                                Err(broadcast::error::TryRecvError::Empty) => break,
                                Err(broadcast::error::TryRecvError::Closed) => return,
                            }
                        }
                    }
                    backoff = (backoff * 2).min(Duration::from_secs(30));
                    continue;
                }
            },
        };
        loop {
            if stop.is_shutdown() {
                return;
            }
            match rx.blocking_recv() {
                Ok(s) => match p.write_all(s.as_bytes()) {
                    Ok(()) => {
                        stats.sent.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                        // The line is not draining (flow control): lose it.
                        stats.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => {
                        tracing::warn!(
                            path,
                            "NMEA serial port failed: {}; reopening",
                            io_message(&e)
                        );
                        stats.set_state("reopening");
                        stats.set_error(format!("write {path}: {}", io_message(&e)));
                        break;
                    }
                },
                Err(broadcast::error::RecvError::Lagged(k)) => {
                    stats.dropped.fetch_add(k, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::{DeclinationSource, Flags, StatusLetter};

    fn att() -> Attitude {
        Attitude {
            seq: 1,
            t_s: 0.0,
            heading_deg: Some(87.94),
            mheading_deg: 100.54,
            compass_heading_deg: 98.5,
            pitch_deg: 1.53,
            roll_deg: -2.04,
            declination_deg: Some(-12.6),
            declination_source: DeclinationSource::Fixed,
            deviation_deg: 2.04,
            rot_dpm: Some(-12.04),
            heading_sigma_deg: 0.4,
            field_ut: 48.7,
            dip_deg: 66.1,
            field_body_ut: [0.0; 3],
            raw_body_ut: [0.0; 3],
            mag_st: StatusLetter::N,
            pitch_st: StatusLetter::N,
            roll_st: StatusLetter::N,
            flags: Flags::default(),
            tilt_input: Default::default(),
        }
    }

    fn settings() -> NmeaSettings {
        NmeaSettings::from_config(&NmeaConfig::default())
    }

    #[test]
    fn sentences_have_the_contract_form() {
        let s = sentences(&att(), &settings(), &SentenceKind::ALL);
        assert_eq!(
            s,
            vec![
                "$HCHDG,100.5,,,12.6,W*0A\r\n",
                "$HCHDT,87.9,T*1F\r\n",
                "$HCTHS,87.9,A*1D\r\n",
                "$HCHDM,100.5,M*2D\r\n",
                "$HCXDR,A,1.5,D,PTCH,A,-2.0,D,ROLL*7C\r\n",
                "$HCROT,-12.0,A*33\r\n",
                // 48.7 uT at dip 66.1: 48.7 cos(66.1 deg) = 19.73 uT horizontal.
                "$PTNTHTM,100.5,N,1.5,N,-2.0,N,66.1,19.7*0E\r\n",
            ]
        );
        let mut strict = settings();
        strict.hdg_mode = HdgMode::Strict;
        strict.talker = "HE".into();
        let s = sentences(&att(), &strict, &[SentenceKind::Hdg]);
        assert_eq!(s, vec!["$HEHDG,98.5,2.0,E,12.6,W*55\r\n"]);
    }

    #[test]
    fn unknown_fields_are_empty_and_headings_wrap() {
        let mut a = att();
        a.declination_deg = None;
        a.heading_deg = None;
        a.mheading_deg = 359.96;
        let s = sentences(
            &a,
            &settings(),
            &[SentenceKind::Hdg, SentenceKind::Hdt, SentenceKind::Hdm],
        );
        assert_eq!(s.len(), 2);
        assert!(s[0].starts_with("$HCHDG,0.0,,,,*"), "{}", s[0]);
        assert!(s[1].starts_with("$HCHDM,0.0,M*"), "{}", s[1]);
    }

    #[test]
    fn no_heading_sentences_while_invalid() {
        let mut a = att();
        a.flags.heading_invalid = true;
        let mut p = SentencePicker::new(
            &NmeaRates {
                hdm: 1.0,
                ..NmeaRates::default()
            },
            0.1,
        );
        assert_eq!(p.pick(&a), vec![SentenceKind::Xdr]);
        a.flags.heading_invalid = false;
        a.flags.tilt_stale = true;
        a.heading_deg = None;
        a.t_s = 5.0;
        assert_eq!(
            p.pick(&a),
            vec![SentenceKind::Hdg, SentenceKind::Hdm, SentenceKind::Rot]
        );
    }

    #[test]
    fn ptnthtm_carries_the_alarm_letters_and_no_heading_at_alarm() {
        let mut a = att();
        a.mag_st = StatusLetter::P;
        a.flags.magnetic_disturbance = true;
        a.flags.heading_invalid = true;
        let mut p = SentencePicker::new(
            &NmeaRates {
                ptnthtm: 1.0,
                ..NmeaRates::default()
            },
            0.1,
        );
        // At alarm only XDR and PTNTHTM go out.
        let kinds = p.pick(&a);
        assert_eq!(kinds, vec![SentenceKind::Xdr, SentenceKind::Ptnthtm]);
        let s = sentences(&a, &settings(), &[SentenceKind::Ptnthtm]);
        // Checksum: XOR of "PTNTHTM,,P,1.5,N,-2.0,N,66.1,19.7" is 0x3A.
        assert_eq!(s, vec!["$PTNTHTM,,P,1.5,N,-2.0,N,66.1,19.7*3A\r\n"]);
        let body = "PTNTHTM,,P,1.5,N,-2.0,N,66.1,19.7";
        assert_eq!(body.bytes().fold(0u8, |x, b| x ^ b), 0x3A);
        // A warning keeps the heading, with its letter; uncalibrated is C.
        a.mag_st = StatusLetter::O;
        a.flags.heading_invalid = false;
        a.roll_st = StatusLetter::C;
        let s = sentences(&a, &settings(), &[SentenceKind::Ptnthtm]);
        assert!(
            s[0].starts_with("$PTNTHTM,100.5,O,1.5,N,-2.0,C,66.1,19.7*"),
            "{}",
            s[0]
        );
    }

    /// The kinds a profile picks over 10 s of 10 Hz reports, with counts.
    fn picked(profile: NmeaProfile, a: &Attitude) -> Vec<(SentenceKind, usize)> {
        let cfg = NmeaConfig {
            profile,
            ..NmeaConfig::default()
        };
        let s = NmeaSettings::from_config(&cfg);
        let mut p = SentencePicker::new(&s.rates, 0.1);
        let mut counts: Vec<(SentenceKind, usize)> = Vec::new();
        for k in 0..100 {
            let mut a = a.clone();
            a.t_s = k as f64 * 0.1;
            for kind in p.pick(&a) {
                match counts.iter_mut().find(|(x, _)| *x == kind) {
                    Some((_, n)) => *n += 1,
                    None => counts.push((kind, 1)),
                }
            }
        }
        counts
    }

    #[test]
    fn each_profile_sends_what_its_consumer_reads() {
        use SentenceKind::*;
        assert_eq!(
            picked(NmeaProfile::Custom, &att()),
            vec![(Hdg, 100), (Hdt, 10), (Xdr, 10), (Rot, 10)]
        );
        assert_eq!(
            picked(NmeaProfile::Opencpn, &att()),
            vec![(Hdg, 100), (Xdr, 20), (Rot, 20)]
        );
        assert_eq!(
            picked(NmeaProfile::Gpsd, &att()),
            vec![(Hdt, 100), (Ptnthtm, 100)]
        );
        assert_eq!(picked(NmeaProfile::Radar, &att()), vec![(Hdt, 100)]);
        // Without a declination the radar gets nothing (no true heading),
        // gpsd only PTNTHTM, with its heading empty.
        let mut a = att();
        a.heading_deg = None;
        a.declination_deg = None;
        assert_eq!(picked(NmeaProfile::Radar, &a), vec![]);
        assert_eq!(picked(NmeaProfile::Gpsd, &a), vec![(Ptnthtm, 100)]);
    }

    #[test]
    fn the_gpsd_profile_puts_the_true_heading_in_ptnthtm() {
        let gpsd = NmeaSettings::from_config(&NmeaConfig {
            profile: NmeaProfile::Gpsd,
            ..NmeaConfig::default()
        });
        let s = sentences(&att(), &gpsd, &[SentenceKind::Hdt, SentenceKind::Ptnthtm]);
        assert_eq!(
            s,
            vec![
                "$HCHDT,87.9,T*1F\r\n",
                "$PTNTHTM,87.9,N,1.5,N,-2.0,N,66.1,19.7*3C\r\n"
            ]
        );
        // True heading unknown: the field is empty, not the magnetic one.
        let mut a = att();
        a.heading_deg = None;
        let s = sentences(&a, &gpsd, &[SentenceKind::Ptnthtm]);
        assert_eq!(s, vec!["$PTNTHTM,,N,1.5,N,-2.0,N,66.1,19.7*24\r\n"]);
        // THS: mode V while the heading is invalid.
        let mut a = att();
        a.flags.heading_invalid = true;
        let s = sentences(&a, &settings(), &[SentenceKind::Ths]);
        assert_eq!(s, vec!["$HCTHS,,V*12\r\n"]);
    }

    #[test]
    fn a_profile_refuses_rates_of_its_own() {
        let mut c = NmeaConfig {
            profile: NmeaProfile::Radar,
            ..NmeaConfig::default()
        };
        assert!(c.validate().is_empty());
        c.rate_hz.hdt = 5.0;
        let p = c.validate();
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].key, "nmea.rate_hz");
        assert!(
            p[0].message
                .contains("the \"radar\" profile sets its own rates"),
            "{}",
            p[0].message
        );
        // The gpsd profile at 10 Hz is more than 4800 baud carries.
        let c = NmeaConfig {
            profile: NmeaProfile::Gpsd,
            serial: NmeaSerialConfig {
                path: "/dev/ttyS0".into(),
                baud: 4800,
            },
            ..NmeaConfig::default()
        };
        let p = c.validate();
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(p[0].message.contains("(ptnthtm)"), "{}", p[0].message);
        // 9600 baud carries it; the opencpn profile fits 4800 (396 of 480 B/s).
        let mut c = c;
        c.serial.baud = 9600;
        assert!(c.validate().is_empty());
        c.profile = NmeaProfile::Opencpn;
        c.serial.baud = 4800;
        assert!(c.validate().is_empty());
        let s = NmeaSettings::from_config(&c);
        let bytes: f64 = SentenceKind::ALL
            .iter()
            .map(|k| k.rate(&s.rates) * encoder::worst_case_bytes(*k, &s) as f64)
            .sum();
        assert_eq!(bytes, 396.0);
    }

    #[test]
    fn worst_case_lengths_are_real_lengths() {
        let s = settings();
        let mut a = att();
        a.mheading_deg = 359.9;
        a.compass_heading_deg = 359.9;
        a.heading_deg = Some(359.9);
        a.declination_deg = Some(-180.0);
        a.deviation_deg = -180.0;
        a.pitch_deg = -90.0;
        a.roll_deg = -180.0;
        a.rot_dpm = Some(-1e6);
        // PTNTHTM's widest dip and horizontal field (14141.9 cos 45 = 9999.86).
        a.dip_deg = -45.0;
        a.field_ut = 14141.9;
        for mode in [HdgMode::Interop, HdgMode::Strict] {
            let cfg = NmeaSettings {
                hdg_mode: mode,
                ..s.clone()
            };
            for kind in SentenceKind::ALL {
                let text = &sentences(&a, &cfg, &[kind])[0];
                assert_eq!(text.len(), encoder::worst_case_bytes(kind, &cfg), "{text}");
                assert!(text.len() <= 82);
            }
        }
    }
}
