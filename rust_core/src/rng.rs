//! A small seeded generator (xoshiro256++ seeded by SplitMix64) with Gaussian samples, so that
//! noisy runs are reproducible bit for bit on every platform and in every layer.

#[derive(Debug, Clone, PartialEq)]
pub struct Rng {
    s: [u64; 4],
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
            spare: None,
        }
    }

    /// Slots in [`Rng::to_slots`]: the four state words as 32-bit halves, the spare flag and
    /// the spare sample.
    pub const SLOTS: usize = 10;

    /// The whole generator state as exactly representable f64 values (for checkpoints, e.g.
    /// FMU state slots); `from_slots` restores it bit for bit.
    pub fn to_slots(&self) -> [f64; Self::SLOTS] {
        let mut out = [0.0; Self::SLOTS];
        for (i, w) in self.s.iter().enumerate() {
            out[2 * i] = (w >> 32) as f64;
            out[2 * i + 1] = (w & 0xffff_ffff) as f64;
        }
        out[8] = f64::from(u8::from(self.spare.is_some()));
        out[9] = self.spare.unwrap_or(0.0);
        out
    }

    pub fn from_slots(slots: &[f64; Self::SLOTS]) -> Self {
        let s = std::array::from_fn(|i| {
            ((slots[2 * i] as u64) << 32) | (slots[2 * i + 1] as u64 & 0xffff_ffff)
        });
        Self {
            s,
            spare: (slots[8] != 0.0).then_some(slots[9]),
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = (s[0].wrapping_add(s[3])).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box-Muller, polar-free form; the second sample is kept).
    pub fn normal(&mut self) -> f64 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_round_trip() {
        let mut a = Rng::new(5);
        a.normal();
        let mut b = Rng::from_slots(&a.to_slots());
        assert_eq!(a, b);
        assert_eq!(a.normal().to_bits(), b.normal().to_bits());
        assert_eq!(a.next_u64(), b.next_u64());
    }

    #[test]
    fn normal_moments_and_reproducibility() {
        let mut a = Rng::new(42);
        let mut b = Rng::new(42);
        let n = 200_000;
        let (mut m, mut v) = (0.0, 0.0);
        for _ in 0..n {
            let x = a.normal();
            assert_eq!(x, b.normal());
            m += x;
            v += x * x;
        }
        m /= n as f64;
        v = v / n as f64 - m * m;
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01, "{m} {v}");
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
    }
}
