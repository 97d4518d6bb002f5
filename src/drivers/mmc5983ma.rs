//! MEMSIC MMC5983MA 18-bit AMR magnetometer with built-in set/reset, I2C 0x30.
//!
//! Owns the product-ID check, the SET/RESET commands, the measurement
//! handshake (TM_M, then poll Meas_M_Done with a bound) and the 18-bit
//! assembly. Hands the core counts relative to the null (131072) for both
//! strap states, so the core's set/reset maths removes the offset exactly as
//! for an analog bridge. Must never wait unboundedly for a device.
//!
//! Written here because the `mmc5983ma` crate is async-only and assembles the
//! 18-bit values wrongly.

use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

use super::{Error, SetResetPair};

/// The part's fixed I2C address.
pub const ADDRESS: u8 = 0x30;

const REG_XOUT0: u8 = 0x00;
const REG_STATUS: u8 = 0x08;
const REG_CTRL0: u8 = 0x09;
const REG_PRODUCT_ID: u8 = 0x2F;

const PRODUCT_ID: u8 = 0x30;
const STATUS_MEAS_M_DONE: u8 = 0x01;
const CTRL0_TM_M: u8 = 0x01;
const CTRL0_SET: u8 = 0x08;
const CTRL0_RESET: u8 = 0x10;

/// Wait after a SET or RESET command, microseconds.
const STRAP_WAIT_US: u32 = 1_000;
/// Poll interval for Meas_M_Done, microseconds.
const POLL_US: u32 = 1_000;
/// Polls before giving up: a measurement takes 8 ms at the default 100 Hz
/// bandwidth, so 20 ms is more than twice that.
const MAX_POLLS: u32 = 20;

const DEVICE: &str = "MMC5983MA";

/// Null output (zero field), counts.
pub const NULL_COUNTS: f64 = 131_072.0;
/// Sensitivity, counts per gauss.
pub const COUNTS_PER_GAUSS: f64 = 16_384.0;
/// Sensitivity, counts per microtesla (the core's `sensitivity_per_ut` for
/// this part's set/reset samples).
pub const COUNTS_PER_UT: f64 = COUNTS_PER_GAUSS / super::UT_PER_GAUSS;

/// Assemble the three 18-bit outputs from registers 0x00-0x06 (`raw[0]` is
/// register 0x00): bits 17:2 in the MSB/LSB pair, bits 1:0 in register 0x06
/// (X in bits 7:6, Y in 5:4, Z in 3:2).
pub fn assemble_18bit(raw: &[u8; 7]) -> [u32; 3] {
    let low = raw[6];
    let axis = |msb: u8, lsb: u8, shift: u8| {
        (u32::from(msb) << 10) | (u32::from(lsb) << 2) | u32::from((low >> shift) & 0x03)
    };
    [
        axis(raw[0], raw[1], 6),
        axis(raw[2], raw[3], 4),
        axis(raw[4], raw[5], 2),
    ]
}

/// MMC5983MA driver.
#[derive(Debug)]
pub struct Mmc5983ma<I2C, D> {
    i2c: I2C,
    delay: D,
}

impl<I2C: I2c, D: DelayNs> Mmc5983ma<I2C, D> {
    /// A driver at the fixed address. Touches no bus.
    pub fn new(i2c: I2C, delay: D) -> Self {
        Mmc5983ma { i2c, delay }
    }

    /// Give the bus and delay back.
    pub fn destroy(self) -> (I2C, D) {
        (self.i2c, self.delay)
    }

    /// Check the product ID (register 0x2F must hold 0x30).
    pub fn check_id(&mut self) -> Result<(), Error<I2C::Error>> {
        let found = self.read_reg(REG_PRODUCT_ID)?;
        if found != PRODUCT_ID {
            return Err(Error::InvalidDevice {
                device: DEVICE,
                register: REG_PRODUCT_ID,
                expected: PRODUCT_ID,
                found,
            });
        }
        Ok(())
    }

    /// Magnetise the sensor in the SET direction and wait 1 ms.
    pub fn set(&mut self) -> Result<(), Error<I2C::Error>> {
        self.write_reg(REG_CTRL0, CTRL0_SET)?;
        self.delay.delay_us(STRAP_WAIT_US);
        Ok(())
    }

    /// Magnetise the sensor in the RESET direction and wait 1 ms.
    pub fn reset(&mut self) -> Result<(), Error<I2C::Error>> {
        self.write_reg(REG_CTRL0, CTRL0_RESET)?;
        self.delay.delay_us(STRAP_WAIT_US);
        Ok(())
    }

    /// One measurement: start it, poll Meas_M_Done (1 ms apart, 20 ms at
    /// most), read the 18-bit outputs in counts (0..=262143).
    pub fn measure_raw(&mut self) -> Result<[u32; 3], Error<I2C::Error>> {
        self.write_reg(REG_CTRL0, CTRL0_TM_M)?;
        let mut polls = 0;
        loop {
            self.delay.delay_us(POLL_US);
            polls += 1;
            if self.read_reg(REG_STATUS)? & STATUS_MEAS_M_DONE != 0 {
                break;
            }
            if polls == MAX_POLLS {
                return Err(Error::Timeout {
                    device: DEVICE,
                    waited_us: POLL_US * MAX_POLLS,
                });
            }
        }
        let mut raw = [0u8; 7];
        self.i2c
            .write_read(ADDRESS, &[REG_XOUT0], &mut raw)
            .map_err(Error::Comm)?;
        Ok(assemble_18bit(&raw))
    }

    /// One measurement in counts relative to the null (131072).
    pub fn measure_counts(&mut self) -> Result<[f64; 3], Error<I2C::Error>> {
        let raw = self.measure_raw()?;
        Ok(raw.map(|c| f64::from(c) - NULL_COUNTS))
    }

    /// SET, measure, RESET, measure: `(set, reset)` in counts relative to the
    /// null, for the core's set/reset maths (`offset = (set + reset) / 2`,
    /// `field = (set - reset) / 2`). Divide by 16384 for gauss.
    pub fn measure_set_reset(&mut self) -> Result<SetResetPair, Error<I2C::Error>> {
        self.set()?;
        let set = self.measure_counts()?;
        self.reset()?;
        let reset = self.measure_counts()?;
        Ok((set, reset))
    }

    fn read_reg(&mut self, reg: u8) -> Result<u8, Error<I2C::Error>> {
        let mut buf = [0u8; 1];
        self.i2c
            .write_read(ADDRESS, &[reg], &mut buf)
            .map_err(Error::Comm)?;
        Ok(buf[0])
    }

    fn write_reg(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c.write(ADDRESS, &[reg, value]).map_err(Error::Comm)
    }
}
