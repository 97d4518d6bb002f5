//! The magnetoresistive bridge, its amplifier and the ADC, per axis: field
//! in, integer counts out, in either strap state. Models the seed's sensor
//! errors physically: a fixed cubic non-linearity, hysteresis that builds up
//! with the direction of change since the last set/reset pulse, a random
//! error drawn at each pulse (repeatability), noise, offset and sensitivity
//! drift with temperature, and quantization. No I/O, no clock.

use rand::rngs::SmallRng;
use rand::Rng;
use rand_distr::StandardNormal;

use super::config::{AdcConfig, BridgeConfig, SimErrors};
use crate::core::sample::StrapState;

/// Microtesla per gauss.
pub const UT_PER_GAUSS: f64 = 100.0;

/// Bits of the ideal converter used when quantization is switched off.
pub const IDEAL_ADC_BITS: u32 = 31;

/// Peak of |x^3 - x| on [-1, 1] (at x = 1/sqrt 3): normalises the cubic.
const CUBIC_PEAK: f64 = 0.384_900_179_459_750_5; // 2 / (3 sqrt 3)

/// The ADC's conversion: volts per count and the code limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adc {
    pub lsb_v: f64,
    pub min_code: i64,
    pub max_code: i64,
    pub midscale_v: f64,
}

impl Adc {
    pub fn new(cfg: &AdcConfig, quantize: bool) -> Self {
        let bits = if quantize { cfg.bits } else { IDEAL_ADC_BITS };
        let codes = 2f64.powi(bits as i32);
        let lsb_v = 2.0 * cfg.range_v / codes;
        let (min_code, max_code) = if cfg.unipolar {
            (0, (1i64 << bits) - 1)
        } else {
            (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1)
        };
        Adc {
            lsb_v,
            min_code,
            max_code,
            midscale_v: cfg.midscale_v,
        }
    }

    /// Converts a voltage: rounds to the nearest code and saturates.
    pub fn convert(&self, v: f64) -> i32 {
        let code = (v / self.lsb_v).round();
        let code = if code.is_finite() { code as i64 } else { 0 };
        // The limits fit in i32 by construction (at most 31 bits).
        code.clamp(self.min_code, self.max_code) as i32
    }
}

/// One axis's magnetic memory since the last pulse.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct AxisMemory {
    /// Play-operator state of the hysteresis, gauss.
    play_g: f64,
    /// Random error drawn at the last pulse, gauss.
    repeat_g: f64,
}

/// The three-axis bridge with its strap state.
#[derive(Debug, Clone)]
pub struct Bridge {
    cfg: BridgeConfig,
    errors: SimErrors,
    adc: Adc,
    state: StrapState,
    memory: [AxisMemory; 3],
    pulsed: bool,
    fs_g: f64,
}

impl Bridge {
    pub fn new(cfg: &BridgeConfig, adc: &AdcConfig, errors: SimErrors) -> Self {
        Bridge {
            cfg: cfg.clone(),
            errors,
            adc: Adc::new(adc, errors.quantization),
            state: StrapState::Reset,
            memory: [AxisMemory::default(); 3],
            pulsed: false,
            fs_g: cfg.full_scale_mg / 1000.0,
        }
    }

    pub fn adc(&self) -> &Adc {
        &self.adc
    }

    pub fn strap_state(&self) -> StrapState {
        self.state
    }

    /// Nominal volts (at the ADC input) per microtesla, per axis, at the
    /// reference temperature.
    pub fn sensitivity_v_per_ut(&self) -> [f64; 3] {
        let c = &self.cfg;
        std::array::from_fn(|a| {
            c.sensitivity_mv_per_v_per_g[a] * c.bridge_v * c.amp_gain[a] / 1000.0 / UT_PER_GAUSS
        })
    }

    /// The fixed non-linearity of the transfer curve, gauss: an S-shaped
    /// cubic through zero and both ends of full scale, peak
    /// `linearity_pct_fs` of full scale at +-FS/sqrt(3), compressing beyond.
    pub fn linearity_g(&self, h_g: f64) -> f64 {
        let x = h_g / self.fs_g;
        -self.cfg.linearity_pct_fs / 100.0 * self.fs_g * (x * x * x - x) / CUBIC_PEAK
    }

    /// Applies a SET or RESET pulse with the field `h_g` present: the
    /// hysteresis memory restarts there, and a new random error is drawn.
    pub fn pulse(&mut self, state: StrapState, h_g: &[f64; 3], rng: &mut SmallRng) {
        let sigma_g = self.cfg.repeatability_pct_fs / 100.0 * self.fs_g;
        for (m, h) in self.memory.iter_mut().zip(h_g) {
            let z: f64 = rng.sample(StandardNormal);
            m.play_g = *h;
            m.repeat_g = z * sigma_g;
        }
        self.state = state;
        self.pulsed = true;
    }

    /// Reads the three axes in the present strap state, `temp_above_ref_c`
    /// above the reference temperature, with field `h_g` (gauss, sensor
    /// frame); `rng` supplies the
    /// noise (always drawn, so switching a source off leaves the others'
    /// random sequences unchanged).
    pub fn read(&mut self, h_g: &[f64; 3], temp_above_ref_c: f64, rng: &mut SmallRng) -> [i32; 3] {
        if !self.pulsed {
            // Power-up: the bridge sits in a reset state with no history.
            for (m, h) in self.memory.iter_mut().zip(h_g) {
                *m = AxisMemory {
                    play_g: *h,
                    repeat_g: 0.0,
                };
            }
            self.state = StrapState::Reset;
            self.pulsed = true;
        }
        let c = &self.cfg;
        let e = self.errors;
        let dt_c = if e.temperature { temp_above_ref_c } else { 0.0 };
        let sign = match self.state {
            StrapState::Set => 1.0,
            StrapState::Reset => -1.0,
        };
        let half_width_g = c.hysteresis_pct_fs / 100.0 * self.fs_g / 2.0;
        let noise_g = c.noise_ug * 1e-6;
        let mut out = [0i32; 3];
        for a in 0..3 {
            let h = h_g[a];
            let z: f64 = rng.sample(StandardNormal);
            // Hysteresis as a play operator of half-width w: the output
            // lags the field by up to w in the direction it moved since the
            // pulse (loop width 2w = hysteresis_pct_fs of full scale).
            let lin = if e.linearity {
                self.linearity_g(h)
            } else {
                0.0
            };
            let m = &mut self.memory[a];
            m.play_g = m.play_g.clamp(h - half_width_g, h + half_width_g);
            let hyst = if e.hysteresis { m.play_g - h } else { 0.0 };
            let rep = if e.repeatability { m.repeat_g } else { 0.0 };
            let noise = if e.noise { z * noise_g } else { 0.0 };
            let s0_mv_per_g = c.sensitivity_mv_per_v_per_g[a] * c.bridge_v;
            let tc = (c.sensitivity_tempco_ppm_per_c + c.sensitivity_tempco_mismatch_ppm_per_c[a])
                * 1e-6;
            let s_mv_per_g = s0_mv_per_g * (1.0 + tc * dt_c);
            // The strap flips the bridge's response to the field; offset,
            // the domain-state error and noise do not flip.
            let bridge_mv = sign * s_mv_per_g * (h + lin + hyst)
                + s0_mv_per_g * (rep + noise)
                + c.offset_mv[a]
                + c.offset_tempco_mv_per_c[a] * dt_c;
            let v = c.amp_gain[a] * bridge_mv / 1000.0 + self.adc.midscale_v;
            out[a] = self.adc.convert(v);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn quiet(errors: SimErrors) -> Bridge {
        Bridge::new(&BridgeConfig::default(), &AdcConfig::default(), errors)
    }

    #[test]
    fn default_chain_is_1_15_v_per_gauss_and_1_mv_per_count() {
        let b = quiet(SimErrors::default());
        assert_eq!(b.adc().lsb_v, 0.001);
        for s in b.sensitivity_v_per_ut() {
            assert!((s - 0.0115).abs() < 1e-15);
        }
        assert_eq!(b.adc().min_code, -2048);
        assert_eq!(b.adc().max_code, 2047);
        assert_eq!(b.adc().convert(10.0), 2047);
        assert_eq!(b.adc().convert(-0.0014), -1);
        assert_eq!(b.adc().convert(f64::NAN), 0);
    }

    #[test]
    fn linearity_peaks_at_0_05_pct_fs_and_vanishes_at_ends() {
        let b = quiet(SimErrors::default());
        let peak = b.linearity_g(0.4 / 3f64.sqrt());
        // 0.05 % of 400 mG = 0.2 mG.
        assert!((peak - 0.0002).abs() < 1e-12, "{peak}");
        assert!(b.linearity_g(0.4).abs() < 1e-15);
        assert!(b.linearity_g(0.0).abs() < 1e-15);
        assert!((b.linearity_g(-0.4 / 3f64.sqrt()) + 0.0002).abs() < 1e-12);
    }

    #[test]
    fn set_reset_removes_offset_and_its_drift_exactly() {
        let mut e = SimErrors::all(false);
        e.temperature = true;
        e.quantization = false;
        let mut b = quiet(e);
        let mut rng = SmallRng::seed_from_u64(3);
        let h = [0.21, -0.05, 0.43];
        let lsb = b.adc().lsb_v;
        let s = b.sensitivity_v_per_ut();
        for temp in [-5.0, 0.0, 30.0] {
            b.pulse(StrapState::Set, &h, &mut rng);
            let vs = b.read(&h, temp, &mut rng);
            b.pulse(StrapState::Reset, &h, &mut rng);
            let vr = b.read(&h, temp, &mut rng);
            for a in 0..3 {
                let f_ut = (vs[a] as f64 - vr[a] as f64) * lsb / (2.0 * s[a]);
                // Only the sensitivity tempco remains: -2700 +- 50 ppm/degC.
                let tc = [-2650e-6, -2750e-6, -2700e-6][a];
                let want = h[a] * UT_PER_GAUSS * (1.0 + tc * temp);
                assert!(
                    (f_ut - want).abs() < 1e-5,
                    "axis {a} at {temp}: {f_ut} vs {want}"
                );
            }
        }
    }

    #[test]
    fn hysteresis_follows_direction_since_last_pulse() {
        let mut e = SimErrors::all(false);
        e.hysteresis = true;
        e.quantization = false;
        let mut b = quiet(e);
        let mut rng = SmallRng::seed_from_u64(3);
        let s_v_per_g = b.sensitivity_v_per_ut()[0] * UT_PER_GAUSS;
        let lsb = b.adc().lsb_v;
        let off_v = -3.0 * 230.0 / 1000.0;
        let field = |c: [i32; 3]| (c[0] as f64 * lsb - off_v) / s_v_per_g;
        b.pulse(StrapState::Set, &[0.2, 0.0, 0.0], &mut rng);
        assert!((field(b.read(&[0.2, 0.0, 0.0], 0.0, &mut rng)) - 0.2).abs() < 1e-9);
        // Field rises by 1 mG: the output lags by the half-width 0.16 mG.
        let up = field(b.read(&[0.201, 0.0, 0.0], 0.0, &mut rng));
        assert!((up - (0.201 - 0.00016)).abs() < 1e-9, "{up}");
        // Back down 1 mG: now it lags the other way.
        let down = field(b.read(&[0.2, 0.0, 0.0], 0.0, &mut rng));
        assert!((down - (0.2 + 0.00016)).abs() < 1e-9, "{down}");
        // A new pulse forgets the history.
        b.pulse(StrapState::Set, &[0.2, 0.0, 0.0], &mut rng);
        assert!((field(b.read(&[0.2, 0.0, 0.0], 0.0, &mut rng)) - 0.2).abs() < 1e-9);
    }

    #[test]
    fn repeatability_is_drawn_per_pulse_with_the_seed_sigma() {
        let mut e = SimErrors::all(false);
        e.repeatability = true;
        e.quantization = false;
        let mut b = quiet(e);
        let mut rng = SmallRng::seed_from_u64(11);
        let s_v_per_g = b.sensitivity_v_per_ut()[1] * UT_PER_GAUSS;
        let lsb = b.adc().lsb_v;
        let off_v = 2.0 * 230.0 / 1000.0;
        let n = 4000;
        let mut sum2 = 0.0;
        for _ in 0..n {
            b.pulse(StrapState::Set, &[0.0; 3], &mut rng);
            let r1 = b.read(&[0.0; 3], 0.0, &mut rng)[1] as f64 * lsb - off_v;
            // Same pulse, same error: repeated readings agree.
            let r2 = b.read(&[0.0; 3], 0.0, &mut rng)[1] as f64 * lsb - off_v;
            assert_eq!(r1, r2);
            sum2 += (r1 / s_v_per_g).powi(2);
        }
        let sigma_mg = (sum2 / n as f64).sqrt() * 1000.0;
        // 0.08 % of 400 mG = 0.32 mG; 4000 draws: within 5 %.
        assert!((sigma_mg - 0.32).abs() < 0.016, "{sigma_mg}");
    }
}
