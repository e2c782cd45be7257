//! Learning-rate schedules of the 3DGS trainer.

/// 3DGS's `get_expon_lr_func`: log-linear interpolation from `lr_init` to `lr_final` over
/// `max_steps`, with an optional delayed warm-up (`delay_steps`, `delay_mult`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExponentialLr {
    pub lr_init: f64,
    pub lr_final: f64,
    pub max_steps: u32,
    pub delay_steps: u32,
    pub delay_mult: f64,
}

impl ExponentialLr {
    pub fn new(lr_init: f64, lr_final: f64, max_steps: u32) -> Self {
        Self { lr_init, lr_final, max_steps, delay_steps: 0, delay_mult: 1.0 }
    }

    /// Learning rate at `step` (0-based); 0 when both ends are 0.
    pub fn at(&self, step: u32) -> f64 {
        if self.lr_init == 0.0 && self.lr_final == 0.0 {
            return 0.0;
        }
        let delay = if self.delay_steps > 0 {
            let t = (f64::from(step) / f64::from(self.delay_steps)).clamp(0.0, 1.0);
            self.delay_mult + (1.0 - self.delay_mult) * (0.5 * std::f64::consts::PI * t).sin()
        } else {
            1.0
        };
        let t = (f64::from(step) / f64::from(self.max_steps.max(1))).clamp(0.0, 1.0);
        let log_lerp = (self.lr_init.ln() * (1.0 - t) + self.lr_final.ln() * t).exp();
        delay * log_lerp
    }
}

#[cfg(test)]
mod tests {
    use super::ExponentialLr;

    #[test]
    fn exponential_schedule_endpoints_and_midpoint() {
        let s = ExponentialLr::new(1.6e-4, 1.6e-6, 30_000);
        assert!((s.at(0) - 1.6e-4).abs() < 1e-15);
        assert!((s.at(30_000) - 1.6e-6).abs() < 1e-15);
        assert!((s.at(60_000) - 1.6e-6).abs() < 1e-15, "clamped after the end");
        assert!((s.at(15_000) - 1.6e-5).abs() < 1e-12, "geometric mean halfway");
        let d = ExponentialLr { delay_steps: 100, delay_mult: 0.01, ..s };
        assert!((d.at(0) - 0.01 * 1.6e-4).abs() < 1e-15);
    }
}
