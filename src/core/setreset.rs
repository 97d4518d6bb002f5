//! Set/reset offset removal for magnetoresistive bridges, and the offset
//! tracker that watches the removed offset over time.
//!
//! After a SET pulse a bridge reads `Vset = S*H + Vos`, after a RESET pulse
//! `Vreset = -S*H + Vos`; so `H = (Vset - Vreset) / (2 S)` and
//! `Vos = (Vset + Vreset) / 2`. The offset holds the bridge and amplifier
//! offsets and their temperature drift; its trend is a health signal.
//! Pure: no I/O, time comes in as a parameter.

/// Field (in microtesla) and offset (in device units) of one axis from its
/// set and reset readings, with the sensitivity in device units per microtesla.
#[inline]
pub fn field_and_offset(set: f64, reset: f64, sensitivity_per_ut: f64) -> (f64, f64) {
    (
        (set - reset) / (2.0 * sensitivity_per_ut),
        (set + reset) / 2.0,
    )
}

/// Field of one axis from a single strap state, removing a known offset.
#[inline]
pub fn field_from_single(
    value: f64,
    reset_state: bool,
    offset: f64,
    sensitivity_per_ut: f64,
) -> f64 {
    let signed = value - offset;
    if reset_state {
        -signed / sensitivity_per_ut
    } else {
        signed / sensitivity_per_ut
    }
}

/// A jump of the offset beyond the threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetJump {
    pub axis: usize,
    /// Offset before and after, device units.
    pub from: f64,
    pub to: f64,
    pub t_s: f64,
}

/// Per-axis running estimate of the set/reset offset, its drift rate and
/// sudden jumps. The estimate is an exponential average with a time constant;
/// the drift rate is the exponentially weighted slope.
#[derive(Debug, Clone)]
pub struct OffsetTracker {
    tau_s: f64,
    jump_threshold: f64,
    estimate: Option<[f64; 3]>,
    rate_per_s: [f64; 3],
    last_t_s: f64,
    last_jump: Option<OffsetJump>,
    jumps: u64,
    updates: u64,
}

impl OffsetTracker {
    /// `tau_s`: averaging time constant; `jump_threshold`: a change of the
    /// offset between consecutive updates larger than this (device units) is a jump.
    pub fn new(tau_s: f64, jump_threshold: f64) -> Self {
        OffsetTracker {
            tau_s: tau_s.max(0.0),
            jump_threshold,
            estimate: None,
            rate_per_s: [0.0; 3],
            last_t_s: 0.0,
            last_jump: None,
            jumps: 0,
            updates: 0,
        }
    }

    /// Feeds a new measured offset; returns a jump if one happened. After a
    /// jump the estimate restarts at the new offset (the old one is wrong).
    pub fn update(&mut self, offset: [f64; 3], t_s: f64) -> Option<OffsetJump> {
        self.updates += 1;
        let Some(est) = self.estimate.as_mut() else {
            self.estimate = Some(offset);
            self.last_t_s = t_s;
            return None;
        };
        let dt = (t_s - self.last_t_s).max(0.0);
        self.last_t_s = t_s;
        let mut jump = None;
        for axis in 0..3 {
            if (offset[axis] - est[axis]).abs() > self.jump_threshold {
                jump = Some(OffsetJump {
                    axis,
                    from: est[axis],
                    to: offset[axis],
                    t_s,
                });
            }
        }
        if jump.is_some() {
            *est = offset;
            self.rate_per_s = [0.0; 3];
            self.jumps += 1;
            self.last_jump = jump;
            return jump;
        }
        let alpha = if self.tau_s > 0.0 {
            1.0 - (-dt / self.tau_s).exp()
        } else {
            1.0
        };
        for axis in 0..3 {
            let prev = est[axis];
            est[axis] += alpha * (offset[axis] - est[axis]);
            if dt > 0.0 {
                let inst = (est[axis] - prev) / dt;
                self.rate_per_s[axis] += alpha * (inst - self.rate_per_s[axis]);
            }
        }
        None
    }

    /// The current estimate (device units); `None` before the first update.
    pub fn estimate(&self) -> Option<[f64; 3]> {
        self.estimate
    }
    /// The smoothed drift rate, device units per second.
    pub fn rate_per_s(&self) -> [f64; 3] {
        self.rate_per_s
    }
    pub fn jumps(&self) -> u64 {
        self.jumps
    }
    pub fn last_jump(&self) -> Option<OffsetJump> {
        self.last_jump
    }
    pub fn updates(&self) -> u64 {
        self.updates
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_cancel_to_float_precision() {
        let s = 0.0115; // V per uT: 1.15 V/G amplifier
        for &h in &[-60.0, -12.5, 0.0, 3.3, 48.7] {
            for &vos in &[-0.010, 0.0025, 0.01125, 1.65] {
                let set = s * h + vos;
                let reset = -s * h + vos;
                let (f, o) = field_and_offset(set, reset, s);
                assert!((f - h).abs() < 1e-12, "{h} {vos}: {f}");
                assert!((o - vos).abs() < 1e-15);
                assert!((field_from_single(reset, true, vos, s) - h).abs() < 1e-12);
                assert!((field_from_single(set, false, vos, s) - h).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn drifting_offset_cancels_and_drift_rate_is_tracked() {
        // Bridge offset -3 mV drifting 20 uV/s (temperature), amplifier +1.2 mV.
        let s = 0.005; // 5 mV/G = 0.05 mV/uT... here in V per uT
        let mut tr = OffsetTracker::new(5.0, 0.01);
        let h = [18.0, -4.0, 42.0];
        for k in 0..2000 {
            let t = k as f64 * 0.1;
            let vos = -0.003 + 0.0012 + 20e-6 * t;
            let mut set = [0.0; 3];
            let mut reset = [0.0; 3];
            for a in 0..3 {
                set[a] = s * h[a] + vos;
                reset[a] = -s * h[a] + vos;
            }
            let mut off = [0.0; 3];
            for a in 0..3 {
                let (f, o) = field_and_offset(set[a], reset[a], s);
                assert!((f - h[a]).abs() < 1e-11);
                off[a] = o;
            }
            assert!(tr.update(off, t).is_none(), "no jump at {t}");
        }
        for a in 0..3 {
            assert!(
                (tr.rate_per_s()[a] - 20e-6).abs() < 1e-8,
                "{:?}",
                tr.rate_per_s()
            );
        }
        // Lag of an EMA on a ramp is rate * tau = 20e-6 * 5 = 1e-4 V.
        let est = tr.estimate().unwrap();
        let now_off = -0.0018 + 20e-6 * 199.9;
        assert!((now_off - est[0] - 1e-4).abs() < 1e-6);
    }

    #[test]
    fn sudden_offset_jump_is_reported() {
        let mut tr = OffsetTracker::new(2.0, 0.002);
        for k in 0..50 {
            assert!(tr.update([0.001, 0.002, -0.001], k as f64 * 0.1).is_none());
        }
        let j = tr.update([0.001, 0.0065, -0.001], 5.0).unwrap();
        assert_eq!(j.axis, 1);
        assert!((j.from - 0.002).abs() < 1e-12 && (j.to - 0.0065).abs() < 1e-12);
        assert_eq!(tr.jumps(), 1);
        assert_eq!(tr.estimate().unwrap()[1], 0.0065);
    }
}
