//! Analog Devices ADXL345 3-axis accelerometer as a tilt source, I2C.
//!
//! Owns the register map, the DEVID check (0xE5), full-resolution setup and
//! the scaling to g (3.9 mg/LSB), and the |g| sanity check shared by every
//! accelerometer tilt source. Must never treat a reading far from 1 g as a
//! tilt (a moving or vibrating platform): `gravity_check` refuses it.

use embedded_hal::i2c::I2c;

use super::{le_i16, Error};

/// I2C address, set by the SDO/ALT ADDRESS pin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Address {
    /// SDO/ALT ADDRESS low: 0x53.
    SdoLow,
    /// SDO/ALT ADDRESS high: 0x1D.
    SdoHigh,
}

impl Address {
    /// The 7-bit address.
    pub fn bits(self) -> u8 {
        match self {
            Address::SdoLow => 0x53,
            Address::SdoHigh => 0x1D,
        }
    }

    /// From a 7-bit address; `None` for anything but 0x53 and 0x1D.
    pub fn from_bits(addr: u8) -> Option<Self> {
        match addr {
            0x53 => Some(Address::SdoLow),
            0x1D => Some(Address::SdoHigh),
            _ => None,
        }
    }
}

const REG_DEVID: u8 = 0x00;
const REG_BW_RATE: u8 = 0x2C;
const REG_POWER_CTL: u8 = 0x2D;
const REG_DATA_FORMAT: u8 = 0x31;
const REG_DATAX0: u8 = 0x32;

const DEVID: u8 = 0xE5;
const POWER_CTL_MEASURE: u8 = 0x08;
const DATA_FORMAT_FULL_RES: u8 = 0x08;
/// Full resolution: 3.9 mg per count at every range.
pub const G_PER_LSB: f64 = 0.0039;

const DEVICE: &str = "ADXL345";

/// Measurement range (DATA_FORMAT bits 1:0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    /// +-2 g.
    G2,
    /// +-4 g.
    G4,
    /// +-8 g.
    G8,
    /// +-16 g.
    G16,
}

/// Output data rate (BW_RATE code).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputRate {
    /// 12.5 Hz.
    Hz12_5,
    /// 25 Hz.
    Hz25,
    /// 50 Hz.
    Hz50,
    /// 100 Hz (power-on default).
    Hz100,
    /// 200 Hz.
    Hz200,
}

impl OutputRate {
    fn code(self) -> u8 {
        match self {
            OutputRate::Hz12_5 => 0x07,
            OutputRate::Hz25 => 0x08,
            OutputRate::Hz50 => 0x09,
            OutputRate::Hz100 => 0x0A,
            OutputRate::Hz200 => 0x0B,
        }
    }
}

/// ADXL345 driver.
#[derive(Debug)]
pub struct Adxl345<I2C> {
    i2c: I2C,
    address: u8,
    range: Range,
    rate: OutputRate,
}

impl<I2C: I2c> Adxl345<I2C> {
    /// A driver at `address`. Touches no bus.
    pub fn new(i2c: I2C, address: Address, range: Range, rate: OutputRate) -> Self {
        Adxl345 {
            i2c,
            address: address.bits(),
            range,
            rate,
        }
    }

    /// Give the bus back.
    pub fn destroy(self) -> I2C {
        self.i2c
    }

    /// Check DEVID, then set full resolution, the range and rate, and start
    /// measuring.
    pub fn init(&mut self) -> Result<(), Error<I2C::Error>> {
        let mut id = [0u8; 1];
        self.i2c
            .write_read(self.address, &[REG_DEVID], &mut id)
            .map_err(Error::Comm)?;
        if id[0] != DEVID {
            return Err(Error::InvalidDevice {
                device: DEVICE,
                register: REG_DEVID,
                expected: DEVID,
                found: id[0],
            });
        }
        self.write_reg(REG_DATA_FORMAT, DATA_FORMAT_FULL_RES | self.range as u8)?;
        self.write_reg(REG_BW_RATE, self.rate.code())?;
        self.write_reg(REG_POWER_CTL, POWER_CTL_MEASURE)
    }

    /// The latest sample in counts, `[X, Y, Z]`.
    pub fn read_counts(&mut self) -> Result<[i16; 3], Error<I2C::Error>> {
        let mut b = [0u8; 6];
        self.i2c
            .write_read(self.address, &[REG_DATAX0], &mut b)
            .map_err(Error::Comm)?;
        Ok([le_i16(b[0], b[1]), le_i16(b[2], b[3]), le_i16(b[4], b[5])])
    }

    /// The latest sample in g, `[X, Y, Z]` in the part's frame.
    pub fn read_g(&mut self) -> Result<[f64; 3], Error<I2C::Error>> {
        Ok(self.read_counts()?.map(|c| f64::from(c) * G_PER_LSB))
    }

    fn write_reg(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(self.address, &[reg, value])
            .map_err(Error::Comm)
    }
}

/// An accelerometer reading too far from 1 g to be gravity alone.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "accelerometer reads |g| = {magnitude_g:.3} g, {deviation_g:.3} g from 1 g (tolerance {tolerance_g} g): the platform is accelerating, or the part is miscalibrated"
)]
pub struct GravityError {
    /// The measured magnitude, g.
    pub magnitude_g: f64,
    /// |magnitude - 1|, g.
    pub deviation_g: f64,
    /// The tolerance it exceeded, g.
    pub tolerance_g: f64,
}

/// Accept `g` (any accelerometer, in g) only if its magnitude is within
/// `tolerance_g` of 1 g.
pub fn gravity_check(g: [f64; 3], tolerance_g: f64) -> Result<(), GravityError> {
    let magnitude_g = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    let deviation_g = (magnitude_g - 1.0).abs();
    // A NaN magnitude fails this comparison and is refused.
    if deviation_g <= tolerance_g {
        Ok(())
    } else {
        Err(GravityError {
            magnitude_g,
            deviation_g,
            tolerance_g,
        })
    }
}
