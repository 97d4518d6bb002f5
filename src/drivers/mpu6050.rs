//! InvenSense MPU-6050 accelerometer (its gyro unused) as a tilt source, I2C.
//!
//! Owns the WHO_AM_I check, waking the part, the accelerometer range and the
//! scaling to g. Must never treat its reading as tilt without
//! `adxl345::gravity_check` (shared by every accelerometer source).

use embedded_hal::i2c::I2c;

use super::{be_i16, Error};

const REG_ACCEL_CONFIG: u8 = 0x1C;
const REG_ACCEL_XOUT_H: u8 = 0x3B;
const REG_PWR_MGMT_1: u8 = 0x6B;
const REG_WHO_AM_I: u8 = 0x75;

const WHO_AM_I: u8 = 0x68;
const PWR_MGMT_1_WAKE: u8 = 0x00;
const AFS_SEL_SHIFT: u8 = 3;

const DEVICE: &str = "MPU-6050";

/// I2C address, set by the AD0 pin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Address {
    /// AD0 low: 0x68.
    Ad0Low,
    /// AD0 high: 0x69.
    Ad0High,
}

impl Address {
    /// The 7-bit address.
    pub fn bits(self) -> u8 {
        match self {
            Address::Ad0Low => 0x68,
            Address::Ad0High => 0x69,
        }
    }
}

/// Accelerometer range (ACCEL_CONFIG AFS_SEL, bits 4:3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Range {
    /// +-2 g, 16384 LSB/g.
    G2,
    /// +-4 g, 8192 LSB/g.
    G4,
    /// +-8 g, 4096 LSB/g.
    G8,
    /// +-16 g, 2048 LSB/g.
    G16,
}

impl Range {
    /// Counts per g.
    pub fn lsb_per_g(self) -> f64 {
        match self {
            Range::G2 => 16_384.0,
            Range::G4 => 8_192.0,
            Range::G8 => 4_096.0,
            Range::G16 => 2_048.0,
        }
    }
}

/// MPU-6050 accelerometer driver.
#[derive(Debug)]
pub struct Mpu6050<I2C> {
    i2c: I2C,
    address: u8,
    range: Range,
}

impl<I2C: I2c> Mpu6050<I2C> {
    /// A driver at `address`. Touches no bus.
    pub fn new(i2c: I2C, address: Address, range: Range) -> Self {
        Mpu6050 {
            i2c,
            address: address.bits(),
            range,
        }
    }

    /// Give the bus back.
    pub fn destroy(self) -> I2C {
        self.i2c
    }

    /// Check WHO_AM_I (0x68), wake the part, set the range.
    pub fn init(&mut self) -> Result<(), Error<I2C::Error>> {
        let mut id = [0u8; 1];
        self.i2c
            .write_read(self.address, &[REG_WHO_AM_I], &mut id)
            .map_err(Error::Comm)?;
        if id[0] != WHO_AM_I {
            return Err(Error::InvalidDevice {
                device: DEVICE,
                register: REG_WHO_AM_I,
                expected: WHO_AM_I,
                found: id[0],
            });
        }
        self.write_reg(REG_PWR_MGMT_1, PWR_MGMT_1_WAKE)?;
        self.write_reg(REG_ACCEL_CONFIG, (self.range as u8) << AFS_SEL_SHIFT)
    }

    /// The latest sample in counts, `[X, Y, Z]`.
    pub fn read_counts(&mut self) -> Result<[i16; 3], Error<I2C::Error>> {
        let mut b = [0u8; 6];
        self.i2c
            .write_read(self.address, &[REG_ACCEL_XOUT_H], &mut b)
            .map_err(Error::Comm)?;
        Ok([be_i16(b[0], b[1]), be_i16(b[2], b[3]), be_i16(b[4], b[5])])
    }

    /// The latest sample in g, `[X, Y, Z]` in the part's frame.
    pub fn read_g(&mut self) -> Result<[f64; 3], Error<I2C::Error>> {
        let scale = 1.0 / self.range.lsb_per_g();
        Ok(self.read_counts()?.map(|c| f64::from(c) * scale))
    }

    fn write_reg(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(self.address, &[reg, value])
            .map_err(Error::Comm)
    }
}
