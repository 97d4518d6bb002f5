//! NMEA 0183 sentences: the pure encoder for what compassd sends (HDG, HDT,
//! HDM, XDR pitch/roll, ROT, PTNTHTM), checksum verification for what it
//! receives (GPS and tilt-bridge lines), and the serial-link capacity check.
//!
//! Owns: framing (`$`, checksum, CRLF), field formatting (one decimal, E/W
//! letters, no `-0.0`, no `360.0`), the 82-character limit, and the HDG
//! interoperability choice of `docs/interop.md`.
//!
//! Must never: do I/O, read a clock, or know about the core's types. Plain
//! numbers come in, `String`s go out, so every publisher and test can use it.
//!
//! Written by hand because the `nmea` crate (used for GPS input in
//! [`crate::gps`]) only parses; no maintained crate encodes these sentences
//! with the formatting guarantees above.

use std::fmt::{self, Write as _};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Longest legal sentence, including `$` and the trailing CRLF (NMEA 0183
/// 3.01 section 5.3).
pub const MAX_SENTENCE_LEN: usize = 82;

/// Largest magnitude accepted for deviation, variation, pitch, roll and dip
/// (degrees). Larger values are errors, not sentences.
pub const MAX_ABS_ANGLE_DEG: f64 = 180.0;

/// Largest magnitude accepted for a rate of turn (degrees per minute), i.e.
/// about 167 degrees per second.
pub const MAX_ABS_ROT_DPM: f64 = 9999.9;

/// Largest horizontal field accepted in PTNTHTM (microtesla).
pub const MAX_HORIZONTAL_FIELD_UT: f64 = 9999.9;

/// Bits on the wire per byte for 8N1 framing (start + 8 data + stop).
pub const BITS_PER_BYTE_8N1: u32 = 10;

/// Everything that can go wrong while encoding or verifying a sentence.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NmeaError {
    /// A talker ID that is not two upper-case letters or digits.
    #[error(
        "invalid NMEA talker ID {0:?}: expected two upper-case letters or digits (e.g. \"HC\"), not starting with 'P' (reserved for proprietary sentences)"
    )]
    InvalidTalker(String),
    /// A value that is NaN or infinite.
    #[error("{sentence} {field} is not a finite number ({value})")]
    NonFinite {
        /// Sentence being encoded (e.g. "HDG").
        sentence: &'static str,
        /// Field name (e.g. "deviation").
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A value outside the range the sentence can carry.
    #[error("{sentence} {field} {value} is outside [-{limit}, {limit}]")]
    OutOfRange {
        /// Sentence being encoded.
        sentence: &'static str,
        /// Field name.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// The magnitude limit.
        limit: f64,
    },
    /// A text field that the sentence cannot carry.
    #[error("{sentence} {field} {value:?} is not 1-8 upper-case letters or digits")]
    InvalidField {
        /// Sentence being encoded.
        sentence: &'static str,
        /// Field name.
        field: &'static str,
        /// The offending text.
        value: String,
    },
    /// A status letter that PTNTHTM does not define.
    #[error("PTNTHTM {field} status {letter:?} is not one of C, L, M, N, O, P, V")]
    InvalidStatus {
        /// Which status field.
        field: &'static str,
        /// The offending letter.
        letter: char,
    },
    /// The framed sentence would exceed [`MAX_SENTENCE_LEN`].
    #[error("{sentence} sentence would be {len} characters, more than the NMEA limit of 82")]
    TooLong {
        /// Sentence being encoded.
        sentence: &'static str,
        /// Its framed length including `$` and CRLF.
        len: usize,
    },
    /// A received line that is empty after removing the line end.
    #[error("empty line")]
    Empty,
    /// A received line that does not start with `$` or `!`.
    #[error("line does not start with '$' or '!'")]
    NoStart,
    /// A received line with bytes outside printable ASCII.
    #[error("line contains a byte outside printable ASCII at position {position}")]
    NotPrintable {
        /// Byte offset of the first offending byte.
        position: usize,
    },
    /// A reserved character inside the sentence: usually two sentences run
    /// together, whose checksums can cancel out.
    #[error("reserved character {ch:?} inside the sentence at position {position}")]
    Reserved {
        /// The character (`$`, `!`, `*`, `\` or `~`).
        ch: char,
        /// Byte offset in the line.
        position: usize,
    },
    /// A received line without `*hh`.
    #[error("line has no '*' checksum")]
    NoChecksum,
    /// The two characters after `*` are not two hex digits, or text follows them.
    #[error("checksum field {0:?} is not two hex digits")]
    BadChecksumField(String),
    /// The checksum does not match the bytes.
    #[error("checksum mismatch: line says *{found:02X}, its bytes give *{computed:02X}")]
    ChecksumMismatch {
        /// Checksum written in the line.
        found: u8,
        /// Checksum of the bytes between the start and `*`.
        computed: u8,
    },
}

/// XOR of the bytes of `body`, which is the text between `$` (or `!`) and `*`.
pub fn checksum(body: &str) -> u8 {
    body.bytes().fold(0, |acc, b| acc ^ b)
}

/// `$body*HH\r\n` with the checksum in upper-case hex.
pub fn frame(body: &str) -> String {
    let mut out = String::with_capacity(body.len() + 6);
    out.push('$');
    out.push_str(body);
    // Writing to a String cannot fail.
    let _ = write!(out, "*{:02X}\r\n", checksum(body));
    out
}

/// Checks a received line (with or without its CR/LF) and returns its body,
/// the text between `$`/`!` and `*`.
///
/// Does not enforce a length limit: receivers differ, so the caller decides
/// (see [`MAX_SENTENCE_LEN`]).
pub fn verify(line: &str) -> Result<&str, NmeaError> {
    let line = line.trim_end_matches(['\r', '\n']);
    if line.is_empty() {
        return Err(NmeaError::Empty);
    }
    if let Some(position) = line.bytes().position(|b| !(0x20..0x7f).contains(&b)) {
        return Err(NmeaError::NotPrintable { position });
    }
    let rest = match line.as_bytes()[0] {
        b'$' | b'!' => &line[1..],
        _ => return Err(NmeaError::NoStart),
    };
    let star = rest.rfind('*').ok_or(NmeaError::NoChecksum)?;
    let (body, tail) = (&rest[..star], &rest[star + 1..]);
    if let Some(position) = body.bytes().position(|b| b"$!*\\~".contains(&b)) {
        return Err(NmeaError::Reserved {
            ch: char::from(body.as_bytes()[position]),
            position: position + 1,
        });
    }
    if tail.len() != 2 || !tail.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(NmeaError::BadChecksumField(tail.to_string()));
    }
    let found =
        u8::from_str_radix(tail, 16).map_err(|_| NmeaError::BadChecksumField(tail.to_string()))?;
    let computed = checksum(body);
    if found != computed {
        return Err(NmeaError::ChecksumMismatch { found, computed });
    }
    Ok(body)
}

/// A two-character NMEA talker ID (`HC` magnetic compass, `HE` gyro, `HF`
/// fluxgate, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Talker([u8; 2]);

impl Talker {
    /// Magnetic compass, the default.
    pub const HC: Talker = Talker(*b"HC");

    /// Validates a talker ID: two upper-case letters or digits, not starting
    /// with `P` (which marks proprietary sentences).
    pub fn new(id: &str) -> Result<Talker, NmeaError> {
        let bytes = id.as_bytes();
        let ok = bytes.len() == 2
            && bytes
                .iter()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit())
            && bytes[0] != b'P';
        if ok {
            Ok(Talker([bytes[0], bytes[1]]))
        } else {
            Err(NmeaError::InvalidTalker(id.to_string()))
        }
    }

    /// The two characters.
    pub fn as_str(&self) -> &str {
        // Only ASCII upper-case letters and digits are ever stored.
        std::str::from_utf8(&self.0).unwrap_or("HC")
    }
}

impl Default for Talker {
    fn default() -> Self {
        Talker::HC
    }
}

impl fmt::Display for Talker {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Talker {
    type Err = NmeaError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Talker::new(s)
    }
}

impl TryFrom<String> for Talker {
    type Error = NmeaError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        Talker::new(&s)
    }
}

impl From<Talker> for String {
    fn from(t: Talker) -> String {
        t.as_str().to_string()
    }
}

/// Transducer names for pitch and roll in XDR.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum XdrNames {
    /// `PTCH` / `ROLL` (pypilot, Signal K, OpenCPN).
    #[default]
    PtchRoll,
    /// `PITCH` / `ROLL` (Honeywell HMR3000, TNT).
    PitchRoll,
    /// `HEEL` / `TRIM` (B&G), heel first as B&G sends it.
    HeelTrim,
}

/// Which HDG form to send (see `docs/interop.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HdgMode {
    /// Deviation-corrected (magnetic) heading in field 1, deviation fields
    /// empty: what OpenCPN, Signal K and gpsd read correctly.
    #[default]
    Interop,
    /// Sensor heading in field 1 plus the deviation, as NMEA defines HDG.
    Strict,
}

/// The three HDG values for a mode: (field 1 heading, deviation, variation),
/// degrees, east positive.
///
/// `Interop`: heading = compass + deviation (wrapped to [0, 360)), no
/// deviation. `Strict`: the compass heading and the deviation. Variation
/// passes through: it is sent only when known.
pub fn hdg_fields(
    mode: HdgMode,
    compass_heading_deg: f64,
    deviation_deg: f64,
    variation_deg: Option<f64>,
) -> (f64, Option<f64>, Option<f64>) {
    match mode {
        HdgMode::Interop => (
            (compass_heading_deg + deviation_deg).rem_euclid(360.0),
            None,
            variation_deg,
        ),
        HdgMode::Strict => (compass_heading_deg, Some(deviation_deg), variation_deg),
    }
}

fn finite(sentence: &'static str, field: &'static str, value: f64) -> Result<f64, NmeaError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(NmeaError::NonFinite {
            sentence,
            field,
            value,
        })
    }
}

fn bounded(
    sentence: &'static str,
    field: &'static str,
    value: f64,
    limit: f64,
) -> Result<f64, NmeaError> {
    let value = finite(sentence, field, value)?;
    if value.abs() > limit {
        Err(NmeaError::OutOfRange {
            sentence,
            field,
            value,
            limit,
        })
    } else {
        Ok(value)
    }
}

/// Rounds to tenths, half away from zero, as an integer count of tenths.
fn tenths(value: f64) -> i64 {
    // Callers bound `value` (|v| <= 1e4 or wrapped headings), so the cast is exact.
    (value * 10.0).round() as i64
}

/// One decimal, never `-0.0`.
fn push_signed(out: &mut String, value: f64) {
    let t = tenths(value);
    if t < 0 {
        out.push('-');
    }
    let a = t.unsigned_abs();
    let _ = write!(out, "{}.{}", a / 10, a % 10);
}

/// A heading with one decimal in [0.0, 359.9]: 359.96 becomes `0.0`.
fn push_heading(out: &mut String, heading_deg: f64) {
    let t = tenths(heading_deg.rem_euclid(360.0)).rem_euclid(3600);
    let _ = write!(out, "{}.{}", t / 10, t % 10);
}

/// `magnitude,E` or `magnitude,W` (east positive), or `,` when unknown. A value
/// that rounds to zero is sent as `0.0,E`.
fn push_east_west(out: &mut String, value: Option<f64>) {
    match value {
        None => out.push(','),
        Some(v) => {
            let t = tenths(v);
            let a = t.unsigned_abs();
            let letter = if t < 0 { 'W' } else { 'E' };
            let _ = write!(out, "{}.{},{}", a / 10, a % 10, letter);
        }
    }
}

fn finish(sentence: &'static str, body: &str) -> Result<String, NmeaError> {
    let framed = frame(body);
    if framed.len() > MAX_SENTENCE_LEN {
        Err(NmeaError::TooLong {
            sentence,
            len: framed.len(),
        })
    } else {
        Ok(framed)
    }
}

fn start(talker: Talker, kind: &str) -> String {
    let mut body = String::with_capacity(48);
    body.push_str(talker.as_str());
    body.push_str(kind);
    body
}

/// `$--HDG,h.h,d.d,a,v.v,a*hh`: heading, deviation and variation in degrees
/// (east positive; `None` leaves the pair of fields empty). Use
/// [`hdg_fields`] to choose the interoperable or the strict form.
pub fn hdg(
    talker: Talker,
    heading_deg: f64,
    deviation_deg: Option<f64>,
    variation_deg: Option<f64>,
) -> Result<String, NmeaError> {
    const S: &str = "HDG";
    let heading_deg = finite(S, "heading", heading_deg)?;
    let deviation_deg = deviation_deg
        .map(|d| bounded(S, "deviation", d, MAX_ABS_ANGLE_DEG))
        .transpose()?;
    let variation_deg = variation_deg
        .map(|v| bounded(S, "variation", v, MAX_ABS_ANGLE_DEG))
        .transpose()?;
    let mut body = start(talker, "HDG,");
    push_heading(&mut body, heading_deg);
    body.push(',');
    push_east_west(&mut body, deviation_deg);
    body.push(',');
    push_east_west(&mut body, variation_deg);
    finish(S, &body)
}

/// `$--HDT,x.x,T*hh`: true heading.
pub fn hdt(talker: Talker, true_heading_deg: f64) -> Result<String, NmeaError> {
    let h = finite("HDT", "heading", true_heading_deg)?;
    let mut body = start(talker, "HDT,");
    push_heading(&mut body, h);
    body.push_str(",T");
    finish("HDT", &body)
}

/// `$--THS,x.x,A*hh`: true heading with its mode, A (autonomous) when
/// known, E (estimated, dead reckoning) when `estimated`: the heading is
/// held on the gyro while the field is disturbed (flag `gyro_hold`);
/// `$--THS,,V*hh` (not valid) when it is not known. OpenCPN reads THS in
/// mode A only, so it drops a held heading rather than show it as measured.
pub fn ths(
    talker: Talker,
    true_heading_deg: Option<f64>,
    estimated: bool,
) -> Result<String, NmeaError> {
    let mut body = start(talker, "THS,");
    match true_heading_deg {
        Some(h) => {
            let h = finite("THS", "heading", h)?;
            push_heading(&mut body, h);
            body.push_str(if estimated { ",E" } else { ",A" });
        }
        None => body.push_str(",V"),
    }
    finish("THS", &body)
}

/// `$--HDM,x.x,M*hh`: magnetic heading.
pub fn hdm(talker: Talker, magnetic_heading_deg: f64) -> Result<String, NmeaError> {
    let h = finite("HDM", "heading", magnetic_heading_deg)?;
    let mut body = start(talker, "HDM,");
    push_heading(&mut body, h);
    body.push_str(",M");
    finish("HDM", &body)
}

/// `$--XDR,A,<pitch>,D,PTCH,A,<roll>,D,ROLL*hh` (or the other names): pitch +
/// bow up, roll + starboard down, degrees. `HeelTrim` sends roll as HEEL
/// first, then pitch as TRIM.
pub fn xdr_pitch_roll(
    talker: Talker,
    pitch_deg: f64,
    roll_deg: f64,
    names: XdrNames,
) -> Result<String, NmeaError> {
    const S: &str = "XDR";
    let pitch_deg = bounded(S, "pitch", pitch_deg, MAX_ABS_ANGLE_DEG)?;
    let roll_deg = bounded(S, "roll", roll_deg, MAX_ABS_ANGLE_DEG)?;
    let quads: [(f64, &str); 2] = match names {
        XdrNames::PtchRoll => [(pitch_deg, "PTCH"), (roll_deg, "ROLL")],
        XdrNames::PitchRoll => [(pitch_deg, "PITCH"), (roll_deg, "ROLL")],
        XdrNames::HeelTrim => [(roll_deg, "HEEL"), (pitch_deg, "TRIM")],
    };
    xdr_angles(talker, &quads)
}

/// Longest XDR transducer name the encoder sends.
pub const MAX_TRANSDUCER_NAME: usize = 8;

/// Whether `name` is an XDR transducer name the encoder sends: 1 to
/// [`MAX_TRANSDUCER_NAME`] upper-case letters or digits. The configuration
/// check uses this same rule, so a name it accepts is always sent.
pub fn is_transducer_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_TRANSDUCER_NAME
        && name
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit())
}

/// `$--XDR` with angle transducers (type `A`, unit `D`) of any names, in
/// the order given: `[(value_deg, name), ...]`. Names are 1-8 upper-case
/// letters or digits.
pub fn xdr_angles(talker: Talker, quads: &[(f64, &str)]) -> Result<String, NmeaError> {
    const S: &str = "XDR";
    let mut body = start(talker, "XDR");
    for (value, name) in quads {
        let value = bounded(S, "angle", *value, MAX_ABS_ANGLE_DEG)?;
        if !is_transducer_name(name) {
            return Err(NmeaError::InvalidField {
                sentence: S,
                field: "transducer name",
                value: name.to_string(),
            });
        }
        body.push_str(",A,");
        push_signed(&mut body, value);
        body.push_str(",D,");
        body.push_str(name);
    }
    finish(S, &body)
}

/// `$--ROT,x.x,A*hh`: rate of turn in degrees per minute, negative when the
/// bow turns to port; `A` valid, `V` invalid.
pub fn rot(talker: Talker, rate_dpm: f64, valid: bool) -> Result<String, NmeaError> {
    let r = bounded("ROT", "rate", rate_dpm, MAX_ABS_ROT_DPM)?;
    let mut body = start(talker, "ROT,");
    push_signed(&mut body, r);
    body.push_str(if valid { ",A" } else { ",V" });
    finish("ROT", &body)
}

fn status(field: &'static str, letter: char) -> Result<char, NmeaError> {
    if matches!(letter, 'C' | 'L' | 'M' | 'N' | 'O' | 'P' | 'V') {
        Ok(letter)
    } else {
        Err(NmeaError::InvalidStatus { field, letter })
    }
}

/// `$PTNTHTM,heading,mag_st,pitch,pitch_st,roll,roll_st,dip,horizontal_field*hh`
/// (True North Technologies, read by gpsd as an ATT report). Status letters:
/// C calibration alarm, L low alarm, M low warning, N normal, O high warning,
/// P high alarm, V voltage alarm. Angles in degrees, the horizontal field in
/// microtesla, all with one decimal.
#[allow(clippy::too_many_arguments)]
pub fn ptnthtm(
    heading_deg: f64,
    mag_st: char,
    pitch_deg: f64,
    pitch_st: char,
    roll_deg: f64,
    roll_st: char,
    dip_deg: f64,
    horizontal_field_ut: f64,
) -> Result<String, NmeaError> {
    const S: &str = "PTNTHTM";
    let heading_deg = finite(S, "heading", heading_deg)?;
    let mag_st = status("magnetometer", mag_st)?;
    let pitch_deg = bounded(S, "pitch", pitch_deg, MAX_ABS_ANGLE_DEG)?;
    let pitch_st = status("pitch", pitch_st)?;
    let roll_deg = bounded(S, "roll", roll_deg, MAX_ABS_ANGLE_DEG)?;
    let roll_st = status("roll", roll_st)?;
    let dip_deg = bounded(S, "dip", dip_deg, MAX_ABS_ANGLE_DEG)?;
    let h = bounded(
        S,
        "horizontal field",
        horizontal_field_ut,
        MAX_HORIZONTAL_FIELD_UT,
    )?;
    let mut body = String::from("PTNTHTM,");
    push_heading(&mut body, heading_deg);
    let _ = write!(body, ",{mag_st},");
    push_signed(&mut body, pitch_deg);
    let _ = write!(body, ",{pitch_st},");
    push_signed(&mut body, roll_deg);
    let _ = write!(body, ",{roll_st},");
    push_signed(&mut body, dip_deg);
    body.push(',');
    push_signed(&mut body, h);
    finish(S, &body)
}

/// The sentence types compassd sends, for length and capacity arithmetic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SentenceKind {
    /// HDG in the given form, with variation present.
    Hdg(HdgMode),
    /// HDT.
    Hdt,
    /// THS.
    Ths,
    /// HDM.
    Hdm,
    /// XDR pitch and roll with the given names.
    Xdr(XdrNames),
    /// ROT.
    Rot,
    /// PTNTHTM.
    Ptnthtm,
}

impl SentenceKind {
    /// Short name for messages (`HDG`, `XDR`, ...).
    pub fn name(self) -> &'static str {
        match self {
            SentenceKind::Hdg(_) => "HDG",
            SentenceKind::Hdt => "HDT",
            SentenceKind::Ths => "THS",
            SentenceKind::Hdm => "HDM",
            SentenceKind::Xdr(_) => "XDR",
            SentenceKind::Rot => "ROT",
            SentenceKind::Ptnthtm => "PTNTHTM",
        }
    }
}

/// Worst-case framed length in bytes (including `$` and CRLF) of a sentence
/// of this kind, found by encoding the longest values the encoder accepts
/// (headings `359.9`, angles `-180.0`, ROT `-9999.9`). The talker does not
/// change the length.
pub fn sentence_bytes(kind: SentenceKind) -> usize {
    let t = Talker::HC;
    let a = -MAX_ABS_ANGLE_DEG;
    let encoded = match kind {
        SentenceKind::Hdg(mode) => {
            let (h, d, v) = hdg_fields(mode, 359.9, a, Some(a));
            // Interop sums compass and deviation: force the widest heading.
            let h = if mode == HdgMode::Interop { 359.9 } else { h };
            hdg(t, h, d, v)
        }
        SentenceKind::Hdt => hdt(t, 359.9),
        SentenceKind::Ths => ths(t, Some(359.9), false),
        SentenceKind::Hdm => hdm(t, 359.9),
        SentenceKind::Xdr(names) => xdr_pitch_roll(t, a, a, names),
        SentenceKind::Rot => rot(t, -MAX_ABS_ROT_DPM, true),
        SentenceKind::Ptnthtm => ptnthtm(359.9, 'N', a, 'N', a, 'N', a, MAX_HORIZONTAL_FIELD_UT),
    };
    // Every worst case is within the 82-character limit (checked in tests).
    encoded.map_or(MAX_SENTENCE_LEN, |s| s.len())
}

/// A serial link asked to carry more than it can.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CapacityError {
    /// Demand exceeds the link's bytes per second; the message shows the sum.
    #[error("{breakdown} = {demand} B/s > {baud} baud / {bits} bits = {capacity} B/s; lower a rate or raise the baud rate", demand = num(*.demand_bytes_per_s), capacity = num(*.capacity_bytes_per_s), bits = BITS_PER_BYTE_8N1)]
    Exceeded {
        /// `HDG 10 Hz x 26 B + XDR 5 Hz x 39 B`.
        breakdown: String,
        /// Sum of rate times length.
        demand_bytes_per_s: f64,
        /// The configured baud rate.
        baud: u32,
        /// `baud / 10`.
        capacity_bytes_per_s: f64,
    },
    /// A rate that is negative or not a number.
    #[error("{name} rate {rate_hz} Hz is not a finite, non-negative number")]
    BadRate {
        /// Sentence name.
        name: String,
        /// The rate.
        rate_hz: f64,
    },
    /// A baud rate of zero.
    #[error("baud rate 0 cannot carry any sentence")]
    ZeroBaud,
}

/// Numbers in messages: integers without a decimal point, others with at
/// most one decimal.
fn num(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round())
    } else {
        format!("{:.1}", v)
    }
}

/// Checks that sentences at their rates fit a serial link at `baud` with
/// 8N1 framing (10 bits per byte). `rates` holds (name, rate in Hz, bytes
/// per sentence); entries with a zero rate are not sent and do not count.
pub fn serial_capacity_check(baud: u32, rates: &[(&str, f64, usize)]) -> Result<(), CapacityError> {
    if baud == 0 {
        return Err(CapacityError::ZeroBaud);
    }
    let mut demand = 0.0;
    let mut parts = Vec::new();
    for &(name, rate_hz, len) in rates {
        if !rate_hz.is_finite() || rate_hz < 0.0 {
            return Err(CapacityError::BadRate {
                name: name.to_string(),
                rate_hz,
            });
        }
        if rate_hz == 0.0 {
            continue;
        }
        demand += rate_hz * len as f64;
        parts.push(format!("{name} {} Hz x {len} B", num(rate_hz)));
    }
    let capacity = f64::from(baud) / f64::from(BITS_PER_BYTE_8N1);
    if demand > capacity {
        Err(CapacityError::Exceeded {
            breakdown: parts.join(" + "),
            demand_bytes_per_s: demand,
            baud,
            capacity_bytes_per_s: capacity,
        })
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn talker(s: &str) -> Talker {
        match Talker::new(s) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        }
    }

    fn ok(r: Result<String, NmeaError>) -> String {
        match r {
            Ok(s) => {
                assert!(s.len() <= MAX_SENTENCE_LEN, "{s:?} is {} long", s.len());
                assert!(s.ends_with("\r\n"));
                assert!(verify(&s).is_ok(), "{s:?} does not verify");
                s
            }
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn real_hdg_lines_regenerate_byte_exactly() {
        // Honeywell HMR3000: sensor 271.1, deviation 10.7 E, variation 12.2 W.
        assert_eq!(
            ok(hdg(talker("HC"), 271.1, Some(10.7), Some(-12.2))),
            "$HCHDG,271.1,10.7,E,12.2,W*52\r\n"
        );
        // B&G: no deviation, variation 1.3 E.
        assert_eq!(
            ok(hdg(talker("SD"), 229.8, None, Some(1.3))),
            "$SDHDG,229.8,,,1.3,E*36\r\n"
        );
    }

    #[test]
    fn checksum_is_xor_between_dollar_and_star() {
        assert_eq!(checksum("HCHDG,271.1,10.7,E,12.2,W"), 0x52);
        assert_eq!(checksum(""), 0);
        assert_eq!(checksum("A"), 0x41);
        assert_eq!(checksum("AA"), 0);
        assert_eq!(frame("HEHDT,4.0,T"), "$HEHDT,4.0,T*2B\r\n");
        // Upper-case hex digits.
        assert_eq!(frame("APHDM,218.634,M"), "$APHDM,218.634,M*39\r\n");
        assert_eq!(checksum("GPHDT,,T"), 0x1B);
    }

    #[test]
    fn verify_accepts_good_lines_and_names_each_fault() {
        assert_eq!(verify("$HEHDT,4.0,T*2B\r\n"), Ok("HEHDT,4.0,T"));
        assert_eq!(verify("$HEHDT,4.0,T*2B"), Ok("HEHDT,4.0,T"));
        assert_eq!(verify("$HEHDT,4.0,T*2b"), Ok("HEHDT,4.0,T"));
        assert_eq!(
            verify("!AIVDO,1,1,,B,13`kvwO005wJnb0Lfo:@7P8F05`L,0*5B"),
            Ok("AIVDO,1,1,,B,13`kvwO005wJnb0Lfo:@7P8F05`L,0")
        );
        assert_eq!(
            verify("$HEHDT,4.1,T*2B"),
            Err(NmeaError::ChecksumMismatch {
                found: 0x2B,
                computed: 0x2A
            })
        );
        assert_eq!(verify("\r\n"), Err(NmeaError::Empty));
        assert_eq!(verify("HEHDT,4.0,T*2B"), Err(NmeaError::NoStart));
        assert_eq!(verify("$HEHDT,4.0,T"), Err(NmeaError::NoChecksum));
        assert_eq!(
            verify("$HEHDT,4.0,T*2G"),
            Err(NmeaError::BadChecksumField("2G".into()))
        );
        assert_eq!(
            verify("$HEHDT,4.0,T*2B1"),
            Err(NmeaError::BadChecksumField("2B1".into()))
        );
        // Two sentences run together: the checksums cancel, the `$` gives it away.
        assert_eq!(
            verify("$HEHDT,4.0,T*2B$HEHDT,4.0,T*2B$HEHDT,4.0,T*2B"),
            Err(NmeaError::Reserved {
                ch: '*',
                position: 12
            })
        );
        assert_eq!(
            verify("$HEHDT,4\u{0}.0,T*2B"),
            Err(NmeaError::NotPrintable { position: 8 })
        );
        assert_eq!(
            verify("$HEHDT,4é,T*2B"),
            Err(NmeaError::NotPrintable { position: 8 })
        );
    }

    #[test]
    fn talker_is_validated() {
        assert_eq!(talker("HE").as_str(), "HE");
        assert_eq!(talker("A1").to_string(), "A1");
        assert_eq!(Talker::default(), Talker::HC);
        for bad in ["", "H", "HCX", "hc", "H-", "PG", "É"] {
            assert_eq!(
                Talker::new(bad),
                Err(NmeaError::InvalidTalker(bad.into())),
                "{bad:?}"
            );
        }
        let parsed: Result<Talker, _> = serde_json::from_str("\"HF\"");
        assert_eq!(parsed.ok(), Some(talker("HF")));
        assert!(serde_json::from_str::<Talker>("\"hf\"").is_err());
    }

    #[test]
    fn east_positive_west_negative_magnitudes_unsigned() {
        assert_eq!(
            ok(hdg(Talker::HC, 10.0, Some(-2.5), Some(3.25))),
            frame("HCHDG,10.0,2.5,W,3.3,E")
        );
        assert_eq!(
            ok(hdg(Talker::HC, 10.0, Some(0.0), None)),
            frame("HCHDG,10.0,0.0,E,,")
        );
        // -0.04 rounds to zero: no W, no minus sign.
        assert_eq!(
            ok(hdg(Talker::HC, 10.0, Some(-0.04), Some(-0.0))),
            frame("HCHDG,10.0,0.0,E,0.0,E")
        );
        assert_eq!(
            ok(hdg(Talker::HC, 10.0, None, None)),
            frame("HCHDG,10.0,,,,")
        );
    }

    #[test]
    fn headings_round_into_0_to_359_9() {
        let h = |deg: f64| ok(hdt(Talker::HC, deg));
        assert_eq!(h(359.96), frame("HCHDT,0.0,T"));
        assert_eq!(h(359.94), frame("HCHDT,359.9,T"));
        assert_eq!(h(360.0), frame("HCHDT,0.0,T"));
        assert_eq!(h(-0.0), frame("HCHDT,0.0,T"));
        assert_eq!(h(-0.04), frame("HCHDT,0.0,T"));
        assert_eq!(h(-1.0), frame("HCHDT,359.0,T"));
        assert_eq!(h(725.25), frame("HCHDT,5.3,T"));
        assert_eq!(h(0.05), frame("HCHDT,0.1,T"));
        assert_eq!(
            ok(hdm(Talker::HC, 359.99)),
            "$HCHDM,0.0,M*".to_string() + &format!("{:02X}\r\n", checksum("HCHDM,0.0,M"))
        );
        assert!(hdt(Talker::HC, f64::NAN).is_err());
        assert!(hdt(Talker::HC, f64::INFINITY).is_err());
    }

    #[test]
    fn signed_fields_never_print_negative_zero() {
        assert_eq!(ok(rot(Talker::HC, -0.04, true)), frame("HCROT,0.0,A"));
        assert_eq!(ok(rot(Talker::HC, -0.05, true)), frame("HCROT,-0.1,A"));
        assert_eq!(ok(rot(Talker::HC, -12.34, true)), frame("HCROT,-12.3,A"));
        assert_eq!(ok(rot(Talker::HC, 12.0, false)), frame("HCROT,12.0,V"));
        assert_eq!(
            ok(xdr_pitch_roll(Talker::HC, -0.01, 0.0, XdrNames::PtchRoll)),
            frame("HCXDR,A,0.0,D,PTCH,A,0.0,D,ROLL")
        );
    }

    #[test]
    fn xdr_names() {
        assert_eq!(
            ok(xdr_pitch_roll(Talker::HC, 1.5, -2.0, XdrNames::PtchRoll)),
            frame("HCXDR,A,1.5,D,PTCH,A,-2.0,D,ROLL")
        );
        assert_eq!(
            ok(xdr_pitch_roll(Talker::HC, 1.5, -2.0, XdrNames::PitchRoll)),
            frame("HCXDR,A,1.5,D,PITCH,A,-2.0,D,ROLL")
        );
        assert_eq!(
            ok(xdr_pitch_roll(Talker::HC, 1.5, -2.0, XdrNames::HeelTrim)),
            frame("HCXDR,A,-2.0,D,HEEL,A,1.5,D,TRIM")
        );
        assert_eq!(
            xdr_pitch_roll(Talker::HC, 180.1, 0.0, XdrNames::PtchRoll),
            Err(NmeaError::OutOfRange {
                sentence: "XDR",
                field: "pitch",
                value: 180.1,
                limit: 180.0
            })
        );
    }

    #[test]
    fn ptnthtm_layout_and_status_letters() {
        assert_eq!(
            ok(ptnthtm(142.23, 'N', 1.69, 'N', -0.43, 'M', 66.1, 24.54)),
            frame("PTNTHTM,142.2,N,1.7,N,-0.4,M,66.1,24.5")
        );
        assert_eq!(
            ptnthtm(0.0, 'X', 0.0, 'N', 0.0, 'N', 0.0, 0.0),
            Err(NmeaError::InvalidStatus {
                field: "magnetometer",
                letter: 'X'
            })
        );
    }

    #[test]
    fn hdg_fields_interop_and_strict() {
        // Compass 355 with 10 E deviation: magnetic 5.
        assert_eq!(
            hdg_fields(HdgMode::Interop, 355.0, 10.0, Some(-12.2)),
            (5.0, None, Some(-12.2))
        );
        assert_eq!(
            hdg_fields(HdgMode::Strict, 355.0, 10.0, None),
            (355.0, Some(10.0), None)
        );
        assert_eq!(
            hdg_fields(HdgMode::Interop, 3.0, -5.0, None),
            (358.0, None, None)
        );
        // The HMR3000 line in interop form: 271.1 + 10.7 = 281.8 magnetic.
        let (h, d, v) = hdg_fields(HdgMode::Interop, 271.1, 10.7, Some(-12.2));
        assert_eq!(ok(hdg(Talker::HC, h, d, v)), frame("HCHDG,281.8,,,12.2,W"));
    }

    #[test]
    fn ths_has_mode_a_when_known_and_v_when_not() {
        assert_eq!(
            ok(ths(Talker::HC, Some(87.94), false)),
            "$HCTHS,87.9,A*1D\r\n"
        );
        assert_eq!(
            ok(ths(Talker::HC, Some(359.96), false)),
            "$HCTHS,0.0,A*2B\r\n"
        );
        assert_eq!(ok(ths(Talker::HC, None, false)), "$HCTHS,,V*12\r\n");
        assert_eq!(ok(ths(Talker::HC, None, true)), "$HCTHS,,V*12\r\n");
        assert!(ths(Talker::HC, Some(f64::NAN), false).is_err());
        // Held on the gyro: mode E; the checksum differs from A's by A ^ E.
        assert_eq!(
            ok(ths(Talker::HC, Some(87.94), true)),
            format!("$HCTHS,87.9,E*{:02X}\r\n", 0x1D ^ (b'A' ^ b'E'))
        );
    }

    #[test]
    fn worst_case_lengths() {
        // The longest sentence of each kind, written out.
        let cases = [
            (
                SentenceKind::Hdg(HdgMode::Strict),
                "$HCHDG,359.9,180.0,W,180.0,W*hh\r\n",
            ),
            (
                SentenceKind::Hdg(HdgMode::Interop),
                "$HCHDG,359.9,,,180.0,W*hh\r\n",
            ),
            (SentenceKind::Hdt, "$HCHDT,359.9,T*hh\r\n"),
            (SentenceKind::Ths, "$HCTHS,359.9,A*hh\r\n"),
            (SentenceKind::Hdm, "$HCHDM,359.9,M*hh\r\n"),
            (
                SentenceKind::Xdr(XdrNames::PtchRoll),
                "$HCXDR,A,-180.0,D,PTCH,A,-180.0,D,ROLL*hh\r\n",
            ),
            (
                SentenceKind::Xdr(XdrNames::PitchRoll),
                "$HCXDR,A,-180.0,D,PITCH,A,-180.0,D,ROLL*hh\r\n",
            ),
            (
                SentenceKind::Xdr(XdrNames::HeelTrim),
                "$HCXDR,A,-180.0,D,HEEL,A,-180.0,D,TRIM*hh\r\n",
            ),
            (SentenceKind::Rot, "$HCROT,-9999.9,A*hh\r\n"),
            (
                SentenceKind::Ptnthtm,
                "$PTNTHTM,359.9,N,-180.0,N,-180.0,N,-180.0,9999.9*hh\r\n",
            ),
        ];
        for (kind, longest) in cases {
            assert_eq!(sentence_bytes(kind), longest.len(), "{}", kind.name());
        }
        assert_eq!(sentence_bytes(SentenceKind::Hdg(HdgMode::Strict)), 33);
        assert_eq!(sentence_bytes(SentenceKind::Xdr(XdrNames::PtchRoll)), 43);
        let all = [
            SentenceKind::Hdg(HdgMode::Strict),
            SentenceKind::Hdg(HdgMode::Interop),
            SentenceKind::Hdt,
            SentenceKind::Hdm,
            SentenceKind::Xdr(XdrNames::PtchRoll),
            SentenceKind::Xdr(XdrNames::PitchRoll),
            SentenceKind::Xdr(XdrNames::HeelTrim),
            SentenceKind::Rot,
            SentenceKind::Ptnthtm,
        ];
        for k in all {
            assert!(sentence_bytes(k) <= MAX_SENTENCE_LEN, "{}", k.name());
        }
    }

    #[test]
    fn capacity_check_shows_the_arithmetic() {
        let err = serial_capacity_check(4800, &[("HDG", 10.0, 26), ("XDR", 6.0, 39)]);
        assert_eq!(
            err.map_err(|e| e.to_string()),
            Err("HDG 10 Hz x 26 B + XDR 6 Hz x 39 B = 494 B/s > 4800 baud / 10 bits = 480 B/s; lower a rate or raise the baud rate"
                .to_string())
        );
        // interop.md: HDG at 10 Hz uses 260 B/s, XDR at 1-2 Hz then fits.
        assert_eq!(
            serial_capacity_check(4800, &[("HDG", 10.0, 26), ("XDR", 2.0, 39)]),
            Ok(())
        );
        // Exactly full is allowed.
        assert_eq!(serial_capacity_check(4800, &[("HDG", 10.0, 48)]), Ok(()));
        assert!(serial_capacity_check(4800, &[("HDG", 10.0, 49)]).is_err());
        // Zero rates are not sent.
        assert_eq!(
            serial_capacity_check(4800, &[("HDG", 10.0, 26), ("ROT", 0.0, 22)]),
            Ok(())
        );
        assert_eq!(
            serial_capacity_check(4800, &[("HDG", 20.0, 24), ("XDR", 0.5, 39)])
                .map_err(|e| e.to_string()),
            Err("HDG 20 Hz x 24 B + XDR 0.5 Hz x 39 B = 499.5 B/s > 4800 baud / 10 bits = 480 B/s; lower a rate or raise the baud rate".to_string())
        );
        assert!(serial_capacity_check(38400, &[("HDG", 20.0, 34), ("XDR", 20.0, 44)]).is_ok());
        assert_eq!(serial_capacity_check(0, &[]), Err(CapacityError::ZeroBaud));
        assert!(matches!(
            serial_capacity_check(4800, &[("HDG", f64::NAN, 26)]),
            Err(CapacityError::BadRate { .. })
        ));
    }
}
