//! Measurement: y = C x = [theta, alpha], optionally quantized like an encoder, plus seeded
//! white Gaussian noise. Its only evolving state is the noise generator. [`SensorLanes`]: the
//! sensors of a pack of closed loops measuring in SIMD lanes, each exactly as its own sensor.

use crate::config::{validate, ConfigError};
use crate::plant::model::State;
use crate::rng::{Rng, RngLanes};
use crate::simd::PAD;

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
        if q > 0.0 {
            [quantized(x[0], q), quantized(x[1], q)]
        } else {
            [x[0], x[1]] // what `quantized` gives, without its division
        }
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

/// The sensors of a pack of closed loops (up to [`PAD`], each its own quantization, noise
/// levels and generator), measuring in SIMD lanes: lane j gives exactly [`Sensor::measure`]
/// of its sensor, with the same draws in the same order.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorLanes {
    quantization: [f64; PAD],
    /// The lanes that quantize (when none does, a measurement skips the divisions).
    quantizing: u32,
    noise_std: [[f64; PAD]; 2],
    /// The lanes whose channel c (theta, alpha) is noisy (a level of 0 draws nothing).
    noisy: [u32; 2],
    seeds: [u32; PAD],
    /// Lanes in use (the sensors given).
    len: usize,
    rng: RngLanes,
}

impl SensorLanes {
    /// Lane j holds `sensors[j]` as it now is (its generator where it has got to).
    pub fn new(sensors: &[&Sensor]) -> Self {
        assert!(sensors.len() <= PAD, "more than {PAD} sensors");
        let mut o = Self {
            quantization: [0.0; PAD],
            quantizing: 0,
            noise_std: [[0.0; PAD]; 2],
            noisy: [0; 2],
            seeds: [0; PAD],
            len: sensors.len(),
            rng: RngLanes::new(sensors.iter().map(|s| &s.rng)),
        };
        for (j, s) in sensors.iter().enumerate() {
            o.quantization[j] = s.config.quantization;
            if s.config.quantization > 0.0 {
                o.quantizing |= 1 << j;
            }
            o.seeds[j] = s.config.seed;
            for c in 0..2 {
                o.noise_std[c][j] = s.config.noise_std[c];
                if s.config.noise_std[c] > 0.0 {
                    o.noisy[c] |= 1 << j;
                }
            }
        }
        o
    }

    /// Every lane back to the first sample of its seeded noise sequence ([`Sensor::reset`]).
    pub fn reset(&mut self) {
        for j in 0..self.len {
            self.rng.set(j, &Rng::new(u64::from(self.seeds[j])));
        }
    }

    /// Lane j's noise generator, as it now is (e.g. for [`Sensor::set_rng`]).
    pub fn rng(&self, j: usize) -> Rng {
        self.rng.get(j)
    }

    /// [`Sensor::measure`] in every lane j < W whose bit is set in `lanes` (lanes in use:
    /// those [`SensorLanes::new`] was given): `y[0][j]`, `y[1][j]` from `theta[j]`, `alpha[j]`.
    /// The other lanes draw nothing and get their sensor's noiseless measurement (as if its
    /// noise levels were 0; an unused lane measures exactly): writing every lane, with no
    /// select on `lanes`, keeps LLVM from making the stores masked ones (slow on AMD's CPUs).
    #[inline(always)]
    pub fn measure<const W: usize>(
        &mut self,
        theta: &[f64; PAD],
        alpha: &[f64; PAD],
        lanes: u32,
        y: &mut [[f64; PAD]; 2],
    ) {
        // Per lane, theta's draw then alpha's, as in `draw_noise`.
        let [y_theta, y_alpha] = y;
        self.measure_channel::<W>(0, theta, lanes, y_theta);
        self.measure_channel::<W>(1, alpha, lanes, y_alpha);
    }

    /// [`SensorLanes::measure`] of channel c (0: theta, 1: alpha): the draws land in `y`,
    /// then become noise on the quantized angle.
    #[inline(always)]
    fn measure_channel<const W: usize>(
        &mut self,
        c: usize,
        angle: &[f64; PAD],
        lanes: u32,
        y: &mut [f64; PAD],
    ) {
        let mut q = [0.0; W];
        q.copy_from_slice(&angle[..W]);
        if self.quantizing != 0 {
            for (qj, step) in q.iter_mut().zip(&self.quantization) {
                *qj = quantized(*qj, *step);
            }
        }
        let noisy = lanes & self.noisy[c];
        if noisy != 0 {
            self.rng.normal::<W>(noisy, y);
        }
        for j in 0..W {
            let n = if (noisy >> j) & 1 == 1 {
                self.noise_std[c][j] * y[j]
            } else {
                0.0
            };
            y[j] = q[j] + n;
        }
    }
}

/// One angle as the encoder reports it: whole counts of `q` rad (`q` = 0: the angle itself).
#[inline(always)]
fn quantized(a: f64, q: f64) -> f64 {
    // Selects, not branches, so that it vectorizes over lanes (q = 0 discards a / 0).
    let rounded = round_half_away(a / q) * q;
    if q > 0.0 {
        rounded
    } else {
        a
    }
}

/// `f64::round` (halfway cases away from zero), bit for bit, without its libm call: x86-64's
/// baseline has no rounding instruction, and the call was a tenth of a quantizing sensor's
/// cost in the vector environments.
#[inline(always)]
fn round_half_away(a: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let t = a.abs();
    // Nearest whole number, halfway cases to even; t - r is exact, so a tie is seen exactly.
    let r = (t + TWO_52) - TWO_52;
    let r = if t - r == 0.5 { r + 1.0 } else { r };
    // Selects, not an early return, so that it vectorizes over lanes.
    if t < TWO_52 {
        r.copysign(a)
    } else {
        a // already whole, or not finite
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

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

    /// A pack of `n` sensors with distinct seeds, every mix of noise (both channels, one, none)
    /// and quantization on and off.
    fn mixed_sensors(n: usize) -> Vec<Sensor> {
        let mut r = Rng::new(77 + n as u64);
        (0..n)
            .map(|j| {
                let level =
                    |on: bool, r: &mut Rng| if on { 1e-4 + 1e-2 * r.uniform() } else { 0.0 };
                let kind = (j + n) % 4;
                let noise_std = [level(kind & 1 == 0, &mut r), level(kind & 2 == 0, &mut r)];
                let quantization = if (j / 4 + n).is_multiple_of(2) {
                    2.0 * PI / 4096.0
                } else {
                    0.0
                };
                let cfg = SensorConfig {
                    noise_std,
                    quantization,
                    seed: (1000 * n + j) as u32,
                };
                let mut s = Sensor::new(cfg).unwrap();
                // Not at the start of its sequence: the lanes take each generator as it is.
                for _ in 0..j {
                    s.measure(&State::zeros());
                }
                s
            })
            .collect()
    }

    /// [`SensorLanes::measure::<W>`] for some W (and compiled for some target).
    type MeasureLanes = fn(&mut SensorLanes, &[f64; PAD], &[f64; PAD], u32, &mut [[f64; PAD]; 2]);

    /// `steps` measurements by [`SensorLanes::measure::<W>`] of `n` sensors with random masks,
    /// each lane checked bit for bit against its own [`Sensor`].
    fn check_sensor_lanes<const W: usize>(n: usize, steps: usize, measure: MeasureLanes) {
        let mut scalar = mixed_sensors(n);
        let refs: Vec<&Sensor> = scalar.iter().collect();
        let mut lanes = SensorLanes::new(&refs);
        let mut r = Rng::new(5 + n as u64);
        let q = 2.0 * PI / 4096.0;
        let all = if n == 32 { u32::MAX } else { (1 << n) - 1 };
        let angle = |r: &mut Rng| match r.next_u64() % 8 {
            0 => -0.0,
            1 => 0.0,
            2 => ((r.next_u64() % 2000) as f64 - 1000.0 + 0.5) * q, // near a tie
            3 => (r.uniform() - 0.5) * 1e3,
            _ => (r.uniform() - 0.5) * 2.0 * PI,
        };
        for step in 0..steps {
            let lanes_on = match step % 64 {
                0 => all,
                1 => 0,
                _ => all & (r.next_u64() as u32 | (r.next_u64() >> 32) as u32),
            };
            let (mut theta, mut alpha) = ([0.0; PAD], [0.0; PAD]);
            for j in 0..PAD {
                theta[j] = angle(&mut r);
                alpha[j] = angle(&mut r);
            }
            let sentinel = f64::from_bits(0x7ff8_beef_0000_0000 | step as u64);
            let mut y = [[sentinel; PAD]; 2];
            measure(&mut lanes, &theta, &alpha, lanes_on, &mut y);
            for j in 0..PAD {
                let got = [y[0][j].to_bits(), y[1][j].to_bits()];
                let x = State::new(theta[j], alpha[j], 0.0, 0.0);
                let want = if j >= W {
                    [sentinel; 2]
                } else if j >= n {
                    [theta[j] + 0.0, alpha[j] + 0.0]
                } else if (lanes_on >> j) & 1 == 1 {
                    scalar[j].measure(&x)
                } else {
                    let mut noiseless = scalar[j].clone();
                    noiseless.config.noise_std = [0.0; 2];
                    noiseless.measure(&x)
                };
                assert_eq!(got, want.map(f64::to_bits), "n {n} lane {j} step {step}");
            }
        }
        for (j, s) in scalar.iter_mut().enumerate() {
            assert_eq!(&lanes.rng(j), s.rng(), "n {n} lane {j}");
            s.reset();
        }
        lanes.reset();
        for (j, s) in scalar.iter().enumerate() {
            assert_eq!(&lanes.rng(j), s.rng(), "reset: n {n} lane {j}");
        }
    }

    #[test]
    fn sensor_lanes_measure_what_their_sensors_measure() {
        for n in 1..=PAD {
            if n <= 8 {
                check_sensor_lanes::<8>(n, 2_000, |s, t, a, m, y| s.measure::<8>(t, a, m, y));
            }
            if n <= 24 {
                check_sensor_lanes::<24>(n, 2_000, |s, t, a, m, y| s.measure::<24>(t, a, m, y));
            }
            check_sensor_lanes::<PAD>(n, 2_000, |s, t, a, m, y| s.measure::<PAD>(t, a, m, y));
        }
        check_sensor_lanes::<PAD>(PAD, 100_000, |s, t, a, m, y| s.measure::<PAD>(t, a, m, y));
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn sensor_lanes_measure_the_same_compiled_for_avx2() {
        #[target_feature(enable = "avx2")]
        unsafe fn measure8(
            s: &mut SensorLanes,
            theta: &[f64; PAD],
            alpha: &[f64; PAD],
            lanes: u32,
            y: &mut [[f64; PAD]; 2],
        ) {
            s.measure::<8>(theta, alpha, lanes, y)
        }
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        for n in 1..=8 {
            // SAFETY: the CPU has AVX2 (checked above).
            check_sensor_lanes::<8>(n, 20_000, |s, t, a, m, y| unsafe {
                measure8(s, t, a, m, y)
            });
        }
    }
}
