//! The set/reset strap and the acquisition sequence: line levels on mock pins,
//! and the order of line changes, waits and conversions in one shared log.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::io;
use std::rc::Rc;

use compassd::drivers::ads1x15::{Address, Ads1x15, DataRate16, Mux, Pga, Variant};
use compassd::drivers::sequence::{
    check_timing, cycle_timing, AdsBridge, BridgeAdc, BridgeSequence, CycleError,
};
use compassd::drivers::strap::{BridgeState, Edge, Level, Strap};
use compassd::drivers::Error;
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::{ErrorType, OutputPin};
use embedded_hal::i2c::{self, I2c, Operation};
use embedded_hal_mock::eh1::delay::{CheckedDelay, NoopDelay, Transaction as D};
use embedded_hal_mock::eh1::digital::{Mock as PinMock, State, Transaction as P};
use embedded_hal_mock::eh1::i2c::{Mock as I2cMock, Transaction as I};
use embedded_hal_mock::eh1::MockError;

type Log = Rc<RefCell<Vec<String>>>;

fn events(log: &Log) -> Vec<String> {
    log.borrow().clone()
}

/// A mock pin that also records its level changes in the shared log.
struct LoggedPin {
    name: &'static str,
    pin: PinMock,
    log: Log,
}

impl ErrorType for LoggedPin {
    type Error = MockError;
}

impl OutputPin for LoggedPin {
    fn set_low(&mut self) -> Result<(), MockError> {
        self.log.borrow_mut().push(format!("{} low", self.name));
        self.pin.set_low()
    }
    fn set_high(&mut self) -> Result<(), MockError> {
        self.log.borrow_mut().push(format!("{} high", self.name));
        self.pin.set_high()
    }
}

/// A delay that records each wait in the shared log.
struct LoggedDelay {
    name: &'static str,
    log: Log,
}

impl DelayNs for LoggedDelay {
    fn delay_ns(&mut self, ns: u32) {
        self.log
            .borrow_mut()
            .push(format!("{} wait {} us", self.name, ns / 1000));
    }
}

/// A mock I2C bus that records config writes and conversion reads.
struct LoggedI2c {
    bus: I2cMock,
    log: Log,
}

impl i2c::ErrorType for LoggedI2c {
    type Error = i2c::ErrorKind;
}

impl I2c for LoggedI2c {
    fn transaction(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), Self::Error> {
        match ops {
            [Operation::Write(w)] => {
                if w.len() == 3 && w[0] == 0x01 {
                    self.log
                        .borrow_mut()
                        .push(format!("config {:02X}{:02X}", w[1], w[2]));
                }
                self.bus.write(address, w)
            }
            [Operation::Write(w), Operation::Read(r)] => {
                if w == &[0x00] {
                    self.log.borrow_mut().push("read conversion".into());
                }
                self.bus.write_read(address, w, r)
            }
            _ => panic!("unexpected I2C operation shape"),
        }
    }
}

/// A bridge ADC that returns scripted volts and logs each conversion.
struct ScriptedAdc {
    volts: VecDeque<Result<f64, String>>,
    log: Log,
}

impl BridgeAdc for ScriptedAdc {
    type Error = String;
    fn convert_axis(&mut self, axis: usize) -> Result<f64, String> {
        self.log.borrow_mut().push(format!("convert {axis}"));
        self.volts
            .pop_front()
            .unwrap_or_else(|| Err("script exhausted".into()))
    }
    fn conversion_time_us(&self) -> u32 {
        4000
    }
}

#[test]
fn capacitor_coupled_edges_and_state() {
    // Rising edge = SET; the line idles low.
    let mut pin = PinMock::new(&[
        P::set(State::High), // SET
        P::set(State::Low),  // RESET
        // RESET again: the line is already low, so it goes high first (a
        // SET edge) and then low.
        P::set(State::High),
        P::set(State::Low),
    ]);
    let mut delay = CheckedDelay::new(&[
        D::delay_us(50),
        D::delay_us(50),
        D::delay_us(50),
        D::delay_us(50),
    ]);
    let mut strap = Strap::capacitor_coupled(pin.clone(), Edge::Rising, Level::Low, delay.clone());
    assert_eq!(strap.state(), BridgeState::Unknown);
    strap.pulse_set().unwrap();
    assert_eq!(strap.state(), BridgeState::Set);
    strap.pulse_reset().unwrap();
    assert_eq!(strap.state(), BridgeState::Reset);
    strap.pulse_reset().unwrap();
    assert_eq!(strap.state(), BridgeState::Reset);
    assert_eq!(strap.pulse_us(), 0);
    pin.done();
    delay.done();
}

#[test]
fn capacitor_coupled_falling_set_edge_with_custom_settle() {
    // Falling edge = SET, line idles low: SET needs a rising (RESET) edge
    // first, then the falling one.
    let mut pin = PinMock::new(&[P::set(State::High), P::set(State::Low), P::set(State::High)]);
    let mut delay = CheckedDelay::new(&[D::delay_us(30), D::delay_us(30), D::delay_us(30)]);
    let mut strap = Strap::capacitor_coupled(pin.clone(), Edge::Falling, Level::Low, delay.clone())
        .with_settle_us(30);
    strap.pulse_set().unwrap();
    assert_eq!(strap.state(), BridgeState::Set);
    strap.pulse_reset().unwrap();
    assert_eq!(strap.state(), BridgeState::Reset);
    pin.done();
    delay.done();
}

#[test]
fn h_bridge_pulses_one_line_and_returns_it_to_idle() {
    let mut a = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let mut b = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let mut delay = CheckedDelay::new(&[
        D::delay_us(10), // a held high
        D::delay_us(50), // settle
        D::delay_us(10),
        D::delay_us(50),
    ]);
    let mut strap = Strap::h_bridge(a.clone(), b.clone(), 10, delay.clone());
    strap.pulse_set().unwrap();
    assert_eq!(strap.state(), BridgeState::Set);
    strap.pulse_reset().unwrap();
    assert_eq!(strap.state(), BridgeState::Reset);
    assert_eq!(strap.pulse_us(), 10);
    a.done();
    b.done();
    delay.done();
}

#[test]
fn a_failing_line_is_a_comm_error_and_the_state_becomes_unknown() {
    let err = MockError::Io(io::ErrorKind::BrokenPipe);
    let mut pin = PinMock::new(&[
        P::set(State::High),
        P::set(State::Low).with_error(err.clone()),
    ]);
    let mut strap =
        Strap::capacitor_coupled(pin.clone(), Edge::Rising, Level::Low, NoopDelay::new());
    strap.pulse_set().unwrap();
    assert_eq!(strap.pulse_reset(), Err(Error::Comm(err)));
    assert_eq!(strap.state(), BridgeState::Unknown);
    pin.done();
}

// ADS1115, +-0.256 V, 250 SPS, per-axis MUX against AIN3:
// OS=1 MUX PGA=101 MODE=1 DR=101 000 QUE=11.
// AIN0-AIN3 (001): 1001 1011 1010 0011 = 0x9BA3
// AIN1-AIN3 (010): 1010 1011 1010 0011 = 0xABA3
// AIN2-AIN3 (011): 1011 1011 1010 0011 = 0xBBA3
const CONFIGS: [[u8; 2]; 3] = [[0x9B, 0xA3], [0xAB, 0xA3], [0xBB, 0xA3]];
const LSB_V: f64 = 0.256 / 32768.0;

fn conversion(axis: usize, counts: i16) -> Vec<I> {
    let [hi, lo] = CONFIGS[axis];
    vec![
        I::write(0x48, vec![0x01, hi, lo]),
        I::write_read(0x48, vec![0x01], vec![hi, lo]),
        I::write_read(0x48, vec![0x00], counts.to_be_bytes().to_vec()),
    ]
}

#[test]
fn full_cycle_on_ads1115_interleaves_strap_edges_waits_and_conversions() {
    let log: Log = Rc::default();
    // Bridge outputs in counts: offset (set + reset) / 2 = [200, 100, 1000],
    // field (set - reset) / 2 = [1000, -500, 2000].
    let set = [1200i16, -400, 3000];
    let reset = [-800i16, 600, -1000];
    let mut script = Vec::new();
    for (axis, c) in set.iter().enumerate() {
        script.extend(conversion(axis, *c));
    }
    for (axis, c) in reset.iter().enumerate() {
        script.extend(conversion(axis, *c));
    }
    let mut bus = I2cMock::new(&script);
    let mut pin = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let adc = Ads1x15::new(
        LoggedI2c {
            bus: bus.clone(),
            log: log.clone(),
        },
        LoggedDelay {
            name: "adc",
            log: log.clone(),
        },
        Address::Gnd,
        Variant::Ads1115(DataRate16::Sps250),
        Pga::Fsr0_256V,
    );
    let bridge = AdsBridge::new(adc, [Mux::Ain0Ain3, Mux::Ain1Ain3, Mux::Ain2Ain3]);
    let strap = Strap::capacitor_coupled(
        LoggedPin {
            name: "strap",
            pin: pin.clone(),
            log: log.clone(),
        },
        Edge::Rising,
        Level::Low,
        LoggedDelay {
            name: "strap",
            log: log.clone(),
        },
    );
    let mut seq = BridgeSequence::new(bridge, strap);
    let (vset, vreset) = seq.full_cycle().unwrap();
    assert_eq!(vset, set.map(|c| f64::from(c) * LSB_V));
    assert_eq!(vreset, reset.map(|c| f64::from(c) * LSB_V));
    let offset: Vec<f64> = (0..3)
        .map(|i| (vset[i] + vreset[i]) / 2.0 / LSB_V)
        .collect();
    let field: Vec<f64> = (0..3)
        .map(|i| (vset[i] - vreset[i]) / 2.0 / LSB_V)
        .collect();
    for (got, want) in offset.iter().zip([200.0, 100.0, 1000.0]) {
        assert!((got - want).abs() < 1e-9, "offset {got} != {want}");
    }
    for (got, want) in field.iter().zip([1000.0, -500.0, 2000.0]) {
        assert!((got - want).abs() < 1e-9, "field {got} != {want}");
    }

    let conv = |cfg: &str| {
        vec![
            format!("config {cfg}"),
            "adc wait 4000 us".to_string(),
            "read conversion".to_string(),
        ]
    };
    let mut expected = vec!["strap high".to_string(), "strap wait 50 us".to_string()];
    for cfg in ["9BA3", "ABA3", "BBA3"] {
        expected.extend(conv(cfg));
    }
    expected.push("strap low".into());
    expected.push("strap wait 50 us".into());
    for cfg in ["9BA3", "ABA3", "BBA3"] {
        expected.extend(conv(cfg));
    }
    assert_eq!(events(&log), expected);
    assert_eq!(seq.strap().state(), BridgeState::Reset);
    bus.done();
    pin.done();
}

fn scripted(log: &Log, volts: &[f64]) -> ScriptedAdc {
    ScriptedAdc {
        volts: volts.iter().map(|v| Ok(*v)).collect(),
        log: log.clone(),
    }
}

fn h_bridge(log: &Log, a: &PinMock, b: &PinMock) -> Strap<LoggedPin, LoggedDelay> {
    Strap::h_bridge(
        LoggedPin {
            name: "a",
            pin: a.clone(),
            log: log.clone(),
        },
        LoggedPin {
            name: "b",
            pin: b.clone(),
            log: log.clone(),
        },
        2,
        LoggedDelay {
            name: "strap",
            log: log.clone(),
        },
    )
}

#[test]
fn h_bridge_cycle_then_reset_only_reads_without_pulsing() {
    let log: Log = Rc::default();
    let mut a = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let mut b = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let adc = scripted(&log, &[1.0, 2.0, 3.0, -1.0, -2.0, -3.0, -1.5, -2.5, -3.5]);
    let mut seq = BridgeSequence::new(adc, h_bridge(&log, &a, &b));
    assert_eq!(
        seq.full_cycle().unwrap(),
        ([1.0, 2.0, 3.0], [-1.0, -2.0, -3.0])
    );
    assert_eq!(seq.reset_only().unwrap(), [-1.5, -2.5, -3.5]);
    let expected: Vec<String> = [
        "a high",
        "strap wait 2 us",
        "a low",
        "strap wait 50 us",
        "convert 0",
        "convert 1",
        "convert 2",
        "b high",
        "strap wait 2 us",
        "b low",
        "strap wait 50 us",
        "convert 0",
        "convert 1",
        "convert 2",
        // reset-only: the reset state persists, no pulse.
        "convert 0",
        "convert 1",
        "convert 2",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    assert_eq!(events(&log), expected);
    a.done();
    b.done();
}

#[test]
fn reset_only_from_an_unknown_state_pulses_reset_first() {
    let log: Log = Rc::default();
    let mut a = PinMock::new(&[]);
    let mut b = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let mut seq = BridgeSequence::new(scripted(&log, &[0.1, 0.2, 0.3]), h_bridge(&log, &a, &b));
    assert_eq!(seq.reset_only().unwrap(), [0.1, 0.2, 0.3]);
    assert_eq!(
        events(&log)[..4],
        ["b high", "strap wait 2 us", "b low", "strap wait 50 us"]
    );
    a.done();
    b.done();
}

#[test]
fn a_strap_failure_stops_the_cycle_before_any_conversion() {
    let log: Log = Rc::default();
    let err = MockError::Io(io::ErrorKind::NotConnected);
    let mut a = PinMock::new(&[P::set(State::High).with_error(err.clone())]);
    let mut b = PinMock::new(&[]);
    let mut seq = BridgeSequence::new(scripted(&log, &[]), h_bridge(&log, &a, &b));
    match seq.full_cycle() {
        Err(CycleError::Strap(Error::Comm(e))) => assert_eq!(e, err),
        other => panic!("expected a strap error, got {other:?}"),
    }
    assert_eq!(events(&log), vec!["a high".to_string()]);
    assert_eq!(seq.strap().state(), BridgeState::Unknown);
    a.done();
    b.done();
}

#[test]
fn an_adc_failure_names_the_axis_and_the_strap_state() {
    let log: Log = Rc::default();
    let mut a = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let mut b = PinMock::new(&[P::set(State::High), P::set(State::Low)]);
    let adc = ScriptedAdc {
        volts: [
            Ok(1.0),
            Ok(2.0),
            Ok(3.0),
            Ok(-1.0),
            Err("bus NACK".to_string()),
        ]
        .into_iter()
        .collect(),
        log: log.clone(),
    };
    let mut seq = BridgeSequence::new(adc, h_bridge(&log, &a, &b));
    let err = seq.full_cycle().unwrap_err();
    assert_eq!(
        err.to_string(),
        "bridge axis Y conversion (Reset state): bus NACK"
    );
    a.done();
    b.done();
}

#[test]
fn cycle_timing_adds_pulses_settles_and_six_conversions() {
    // 250 SPS (4000 us), 50 us settle, capacitor-coupled (no held pulse).
    let t = cycle_timing(4000, 50, 0, 0);
    assert_eq!(t.set_to_reset_us, 12_050);
    assert_eq!(t.cycle_us, 24_100);
    assert_eq!(t.reset_only_us, 12_000);
    // H-bridge 2 us pulses and 300 us of bus time per conversion.
    let t = cycle_timing(4000, 50, 2, 300);
    assert_eq!(t.set_to_reset_us, 2 + 50 + 3 * 4300);
    assert_eq!(t.cycle_us, 2 * (2 + 50 + 3 * 4300));
}

#[test]
fn check_timing_accepts_a_config_that_fits() {
    let t = cycle_timing(4000, 50, 0, 0);
    assert_eq!(check_timing(&t, 40.0), Ok(()));
    // 128 SPS: 7813 us per conversion, 46.978 ms per cycle: 20 Hz fits.
    let t = cycle_timing(7813, 50, 0, 0);
    assert_eq!(t.cycle_us, 46_978);
    assert_eq!(check_timing(&t, 20.0), Ok(()));
}

#[test]
fn check_timing_refuses_an_unreachable_rate_saying_by_how_much() {
    let t = cycle_timing(4000, 50, 0, 0);
    let msg = check_timing(&t, 50.0).unwrap_err();
    assert_eq!(
        msg,
        "output rate 50 Hz leaves 20.000 ms per sample but a full set/reset cycle takes 24.100 ms, 4.100 ms too long (at most 41.49 Hz)"
    );
    assert!(check_timing(&t, 0.0).is_err());
    assert!(check_timing(&t, f64::NAN).is_err());
}

#[test]
fn check_timing_refuses_a_set_to_reset_interval_over_50_ms() {
    // 32 SPS: 31250 us per conversion; 50 + 3 * 31250 = 93.800 ms.
    let t = cycle_timing(31_250, 50, 0, 0);
    let msg = check_timing(&t, 1.0).unwrap_err();
    assert_eq!(
        msg,
        "set-to-reset interval is 93.800 ms (31250 us per conversion), over the 50 ms limit by 43.800 ms: use a faster data rate"
    );
    // 64 SPS: 50 + 3 * 15625 = 46.925 ms is within the limit.
    assert_eq!(check_timing(&cycle_timing(15_625, 50, 0, 0), 10.0), Ok(()));
}

#[test]
fn check_timing_refuses_a_settle_time_under_td() {
    let msg = check_timing(&cycle_timing(4000, 10, 0, 0), 10.0).unwrap_err();
    assert_eq!(
        msg,
        "settle time after a strap pulse is 10 us, under the 20 us minimum by 10 us"
    );
}

#[test]
fn sequence_timing_comes_from_the_driver_data_rate() {
    let adc = Ads1x15::new(
        I2cMock::new(&[]),
        NoopDelay::new(),
        Address::Gnd,
        Variant::Ads1115(DataRate16::Sps860),
        Pga::Fsr2_048V,
    );
    let bridge = AdsBridge::new(adc, [Mux::Ain0Gnd, Mux::Ain1Gnd, Mux::Ain2Gnd]);
    assert_eq!(bridge.conversion_time_us(), 1163);
    let strap = Strap::capacitor_coupled(
        PinMock::new(&[]),
        Edge::Rising,
        Level::Low,
        NoopDelay::new(),
    );
    let seq = BridgeSequence::new(bridge, strap);
    let t = seq.timing(0);
    assert_eq!(t.set_to_reset_us, 50 + 3 * 1163);
    assert_eq!(t.cycle_us, 2 * (50 + 3 * 1163));
    let (bridge, strap) = seq.destroy();
    let (mut bus, _) = bridge.destroy().destroy();
    bus.done();
    let (kind, _) = strap.destroy();
    if let compassd::drivers::strap::StrapKind::CapacitorCoupled { mut pin, .. } = kind {
        pin.done();
    }
}

#[test]
fn h_bridge_retries_returning_a_line_to_idle_once() {
    let err = MockError::Io(io::ErrorKind::Interrupted);
    let mut a = PinMock::new(&[
        P::set(State::High),
        P::set(State::Low).with_error(err.clone()),
        P::set(State::Low),
        // Second pulse: both attempts fail.
        P::set(State::High),
        P::set(State::Low).with_error(err.clone()),
        P::set(State::Low).with_error(err.clone()),
    ]);
    let mut b = PinMock::new(&[]);
    let mut strap = Strap::h_bridge(a.clone(), b.clone(), 2, NoopDelay::new());
    assert_eq!(strap.pulse_set(), Ok(()));
    assert_eq!(strap.state(), BridgeState::Set);
    assert_eq!(strap.pulse_set(), Err(Error::Comm(err)));
    assert_eq!(strap.state(), BridgeState::Unknown);
    a.done();
    b.done();
}
