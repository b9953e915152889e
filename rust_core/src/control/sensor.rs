//! Measurement: y = C x = [theta, alpha], optionally quantized like an encoder, plus seeded
//! white Gaussian noise. Its only evolving state is the noise generator.

use crate::config::{validate, ConfigError};
use crate::plant::model::State;
use crate::rng::Rng;

crate::config! {
    /// The sensor of the paper's diagrams: y = C x = [theta, alpha], optionally quantized
    /// like an encoder, plus seeded white Gaussian noise.
    pub struct SensorConfig {
        /// Standard deviation of the white Gaussian noise on [theta, alpha] (the paper: of
        /// order 1e-2).
        noise_std: [f64; 2] = [0.0; 2] => "rad", NonNegative;
        /// Encoder resolution, rad per count (applied before the noise); 0 measures exactly.
        quantization: f64 = 0.0 => "rad", NonNegative;
        /// Seed of the noise generator (xoshiro256++): the same seed gives the same noise.
        seed: u32 = 1 => "", Range(0.0, 2147483647.0);
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    pub config: SensorConfig,
    rng: Rng,
}

impl Sensor {
    pub fn new(config: SensorConfig) -> Result<Self, ConfigError> {
        validate(&config)?;
        Ok(Self {
            rng: Rng::new(u64::from(config.seed)),
            config,
        })
    }

    /// Back to the first sample of the seeded noise sequence.
    pub fn reset(&mut self) {
        self.rng = Rng::new(u64::from(self.config.seed));
    }

    /// The noise generator (its state is the sensor's only evolving state).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Why `s` is not a noise generator state [`Rng::to_slots`] could have written, if it is
    /// not: eight whole numbers in [0, 2^32), not all zero (xoshiro's one dead state).
    pub fn check_rng_slots(s: &[f64; Rng::SLOTS]) -> Result<(), String> {
        let word_max = 4_294_967_295.0;
        if let Some(i) = s
            .iter()
            .position(|v| !(*v >= 0.0 && *v <= word_max && v.fract() == 0.0))
        {
            return Err(format!(
                "[{i}] must be a whole number in [0, 2^32) (half a generator word), got {}",
                crate::config::show(s[i])
            ));
        }
        if s.iter().all(|v| *v == 0.0) {
            return Err(
                " is all zeros, which no generator reaches (it would draw only zeros)".into(),
            );
        }
        Ok(())
    }

    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// The angles as the encoder reports them (quantized), before the noise.
    pub fn quantize(&self, x: &State) -> [f64; 2] {
        let q = self.config.quantization;
        let round = |a: f64| {
            if q > 0.0 {
                round_half_away(a / q) * q
            } else {
                a
            }
        };
        [round(x[0]), round(x[1])]
    }

    /// The next noise samples on [theta, alpha] (a level of 0 draws nothing).
    pub fn draw_noise(&mut self) -> [f64; 2] {
        let mut n = [0.0; 2];
        for (ni, s) in n.iter_mut().zip(self.config.noise_std) {
            if s > 0.0 {
                *ni = s * self.rng.normal();
            }
        }
        n
    }

    /// y = quantized angles + noise: one measurement (draws the next noise samples).
    pub fn measure(&mut self, x: &State) -> [f64; 2] {
        let q = self.quantize(x);
        let n = self.draw_noise();
        [q[0] + n[0], q[1] + n[1]]
    }
}

/// `f64::round` (halfway cases away from zero), bit for bit, without its libm call: x86-64's
/// baseline has no rounding instruction, and the call was a tenth of a quantizing sensor's
/// cost in the vector environments.
#[inline]
fn round_half_away(a: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let t = a.abs();
    if !(t < TWO_52) {
        return a; // already whole, or not finite
    }
    // Nearest whole number, halfway cases to even; t - r is exact, so a tie is seen exactly.
    let r = (t + TWO_52) - TWO_52;
    let r = if t - r == 0.5 { r + 1.0 } else { r };
    r.copysign(a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_half_away_is_f64_round() {
        let mut rng = Rng::new(3);
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            2.5,
            -2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            9e15,
            1e300,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
            2.0f64.powi(52) - 0.75,
        ];
        for _ in 0..200_000 {
            let scale = 10f64.powi((rng.next_u64() % 18) as i32 - 3);
            values.push((rng.uniform() - 0.5) * scale);
            // exact halves and their neighbours
            let h = (rng.next_u64() % 100_000) as f64 - 50_000.0 + 0.5;
            values.extend([h, h.next_up(), h.next_down()]);
        }
        for a in values {
            assert_eq!(round_half_away(a).to_bits(), a.round().to_bits(), "{a:e}");
        }
        assert!(round_half_away(f64::NAN).is_nan());
    }

    #[test]
    fn noiseless_is_exact_and_quantization_rounds() {
        let mut s = Sensor::new(SensorConfig::default()).unwrap();
        assert_eq!(s.measure(&State::new(0.3, -0.2, 1.0, 2.0)), [0.3, -0.2]);
        let mut s = Sensor::new(SensorConfig {
            quantization: 0.01,
            ..Default::default()
        })
        .unwrap();
        let y = s.measure(&State::new(0.304, -0.2049, 0.0, 0.0));
        assert!((y[0] - 0.30).abs() < 1e-12 && (y[1] + 0.20).abs() < 1e-12);
        assert!(Sensor::new(SensorConfig {
            noise_std: [-1.0, 0.0],
            ..Default::default()
        })
        .is_err());
    }

    #[test]
    fn noise_is_seeded() {
        let cfg = SensorConfig {
            noise_std: [0.01, 0.02],
            seed: 9,
            ..Default::default()
        };
        let (mut a, mut b) = (Sensor::new(cfg.clone()).unwrap(), Sensor::new(cfg).unwrap());
        let ya: Vec<_> = (0..100).map(|_| a.measure(&State::zeros())).collect();
        let yb: Vec<_> = (0..100).map(|_| b.measure(&State::zeros())).collect();
        assert_eq!(ya, yb);
        let var: f64 = ya.iter().map(|y| y[1] * y[1]).sum::<f64>() / 100.0;
        assert!(var.sqrt() > 0.01 && var.sqrt() < 0.03);
    }
}
