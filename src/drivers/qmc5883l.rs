//! QST QMC5883L 3-axis magnetometer, I2C 0x0D, continuous mode.
//!
//! Owns the register map (data LSB first, X Y Z), the chip-ID check
//! (0x0D = 0xFF), the range setting and the scaling to microtesla. Must never
//! pass an overflowed sample (status OVL) on as a field, nor wait unboundedly.
//! The part has no usable set/reset: its samples go to the core in uT.
//!
//! The sensitivity (12000 LSB/G at 2 G, 3000 LSB/G at 8 G) is from memory of
//! the datasheet, not confirmed here: calibration scales it anyway.

use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

use super::{le_i16, Error, UT_PER_GAUSS};

/// The part's fixed I2C address.
pub const ADDRESS: u8 = 0x0D;

const REG_DATA_X_LSB: u8 = 0x00;
const REG_STATUS: u8 = 0x06;
const REG_CTRL1: u8 = 0x09;
const REG_SET_RESET_PERIOD: u8 = 0x0B;
const REG_CHIP_ID: u8 = 0x0D;

const CHIP_ID: u8 = 0xFF;
const STATUS_DRDY: u8 = 0x01;
const STATUS_OVL: u8 = 0x02;
const CTRL1_MODE_CONTINUOUS: u8 = 0x01;
const CTRL1_ODR_SHIFT: u8 = 2;
const CTRL1_OSR_SHIFT: u8 = 6;
// The datasheet's recommended SET/RESET period value.
const SET_RESET_PERIOD: u8 = 0x01;

const POLL_US: u32 = 1_000;
/// At the slowest output rate (10 Hz) a sample comes every 100 ms; give up
/// after 250 ms.
const MAX_POLLS: u32 = 250;

const DEVICE: &str = "QMC5883L";

/// Field range (CTRL1 bits 5:4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    /// +-2 G.
    G2,
    /// +-8 G.
    G8,
}

impl Range {
    fn bits(self) -> u8 {
        match self {
            Range::G2 => 0x00,
            Range::G8 => 0x10,
        }
    }

    /// Counts per gauss.
    pub fn lsb_per_gauss(self) -> f64 {
        match self {
            Range::G2 => 12_000.0,
            Range::G8 => 3_000.0,
        }
    }
}

/// Output data rate (CTRL1 bits 3:2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputRate {
    /// 10 Hz.
    Hz10,
    /// 50 Hz.
    Hz50,
    /// 100 Hz.
    Hz100,
    /// 200 Hz.
    Hz200,
}

/// Over-sampling ratio (CTRL1 bits 7:6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Oversampling {
    /// 512.
    Osr512,
    /// 256.
    Osr256,
    /// 128.
    Osr128,
    /// 64.
    Osr64,
}

/// QMC5883L driver.
#[derive(Debug)]
pub struct Qmc5883l<I2C, D> {
    i2c: I2C,
    delay: D,
    range: Range,
    rate: OutputRate,
    osr: Oversampling,
}

impl<I2C: I2c, D: DelayNs> Qmc5883l<I2C, D> {
    /// A driver at the fixed address. Touches no bus.
    pub fn new(i2c: I2C, delay: D, range: Range, rate: OutputRate, osr: Oversampling) -> Self {
        Qmc5883l {
            i2c,
            delay,
            range,
            rate,
            osr,
        }
    }

    /// Give the bus and delay back.
    pub fn destroy(self) -> (I2C, D) {
        (self.i2c, self.delay)
    }

    /// The CTRL1 value for this configuration (continuous mode).
    pub fn ctrl1(&self) -> u8 {
        ((self.osr as u8) << CTRL1_OSR_SHIFT)
            | self.range.bits()
            | ((self.rate as u8) << CTRL1_ODR_SHIFT)
            | CTRL1_MODE_CONTINUOUS
    }

    /// Check the chip ID, then start continuous measurement.
    pub fn init(&mut self) -> Result<(), Error<I2C::Error>> {
        let mut id = [0u8; 1];
        self.i2c
            .write_read(ADDRESS, &[REG_CHIP_ID], &mut id)
            .map_err(Error::Comm)?;
        if id[0] != CHIP_ID {
            return Err(Error::InvalidDevice {
                device: DEVICE,
                register: REG_CHIP_ID,
                expected: CHIP_ID,
                found: id[0],
            });
        }
        self.write_reg(REG_SET_RESET_PERIOD, SET_RESET_PERIOD)?;
        let ctrl1 = self.ctrl1();
        self.write_reg(REG_CTRL1, ctrl1)
    }

    /// The next sample in counts, `[X, Y, Z]`.
    pub fn measure_counts(&mut self) -> Result<[i16; 3], Error<I2C::Error>> {
        let mut polls = 0;
        loop {
            let mut status = [0u8; 1];
            self.i2c
                .write_read(ADDRESS, &[REG_STATUS], &mut status)
                .map_err(Error::Comm)?;
            if status[0] & STATUS_OVL != 0 {
                // Read the data anyway so the part clears DRDY and OVL.
                let mut b = [0u8; 6];
                self.i2c
                    .write_read(ADDRESS, &[REG_DATA_X_LSB], &mut b)
                    .map_err(Error::Comm)?;
                return Err(Error::Overflow {
                    device: DEVICE,
                    axis: "an",
                });
            }
            if status[0] & STATUS_DRDY != 0 {
                break;
            }
            if polls == MAX_POLLS {
                return Err(Error::Timeout {
                    device: DEVICE,
                    waited_us: POLL_US * MAX_POLLS,
                });
            }
            self.delay.delay_us(POLL_US);
            polls += 1;
        }
        let mut b = [0u8; 6];
        self.i2c
            .write_read(ADDRESS, &[REG_DATA_X_LSB], &mut b)
            .map_err(Error::Comm)?;
        Ok([le_i16(b[0], b[1]), le_i16(b[2], b[3]), le_i16(b[4], b[5])])
    }

    /// The next sample, microtesla, `[X, Y, Z]` in the part's frame.
    pub fn measure_ut(&mut self) -> Result<[f64; 3], Error<I2C::Error>> {
        let scale = UT_PER_GAUSS / self.range.lsb_per_gauss();
        Ok(self.measure_counts()?.map(|c| f64::from(c) * scale))
    }

    fn write_reg(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c.write(ADDRESS, &[reg, value]).map_err(Error::Comm)
    }
}
