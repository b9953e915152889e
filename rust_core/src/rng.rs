//! A small seeded generator (xoshiro256++ seeded by SplitMix64) with Gaussian samples, so that
//! noisy runs are reproducible bit for bit in every layer.
//!
//! Gaussian samples come from a 256-layer ziggurat (Marsaglia and Tsang, 2000, in the form of
//! Doornik, 2005): one 64-bit draw, a table lookup and a compare for 99 % of samples, about ten
//! times cheaper than Box-Muller's log, sqrt and sin/cos, which dominated a noisy sensor's
//! cost in the vector environments.

use std::sync::OnceLock;

#[derive(Debug, Clone, PartialEq)]
pub struct Rng {
    s: [u64; 4],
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
        }
    }

    /// Slots in [`Rng::to_slots`]: the four state words as 32-bit halves.
    pub const SLOTS: usize = 8;

    /// The whole generator state as exactly representable f64 values (for checkpoints, e.g.
    /// FMU state slots); `from_slots` restores it bit for bit.
    pub fn to_slots(&self) -> [f64; Self::SLOTS] {
        let mut out = [0.0; Self::SLOTS];
        for (i, w) in self.s.iter().enumerate() {
            out[2 * i] = (w >> 32) as f64;
            out[2 * i + 1] = (w & 0xffff_ffff) as f64;
        }
        out
    }

    pub fn from_slots(slots: &[f64; Self::SLOTS]) -> Self {
        let s = std::array::from_fn(|i| {
            ((slots[2 * i] as u64) << 32) | (slots[2 * i + 1] as u64 & 0xffff_ffff)
        });
        Self { s }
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
        unit(self.next_u64())
    }

    /// Standard normal (ziggurat; see the module docs).
    pub fn normal(&mut self) -> f64 {
        let z = ziggurat();
        loop {
            let bits = self.next_u64();
            // The low 8 bits pick the layer; the top 53 (independent of them) make u in [-1, 1).
            let i = (bits & 0xff) as usize;
            let u = 2.0 * unit(bits) - 1.0;
            if u.abs() < z.ratio[i] {
                return u * z.x[i]; // inside layer i's rectangle
            }
            if i == 0 {
                return self.tail(u < 0.0);
            }
            // In the wedge between the rectangle and the density: accept under the curve.
            let x = u * z.x[i];
            let f0 = (-0.5 * (z.x[i] * z.x[i] - x * x)).exp();
            let f1 = (-0.5 * (z.x[i + 1] * z.x[i + 1] - x * x)).exp();
            if f1 + self.uniform() * (f0 - f1) < 1.0 {
                return x;
            }
        }
    }

    /// A sample beyond the ziggurat's base, |x| > R (Marsaglia's tail method).
    #[cold]
    fn tail(&mut self, negative: bool) -> f64 {
        loop {
            // 1 - uniform is in (0, 1]: the logs are finite.
            let x = (1.0 - self.uniform()).ln() / ZIG_R;
            let y = (1.0 - self.uniform()).ln();
            if -2.0 * y >= x * x {
                return if negative { x - ZIG_R } else { ZIG_R - x };
            }
        }
    }
}

/// The top 53 bits of a draw as a number in [0, 1).
#[inline]
fn unit(bits: u64) -> f64 {
    (bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Layers of the ziggurat.
const ZIG_LAYERS: usize = 256;
/// Where the base layer's tail starts, for 256 layers.
const ZIG_R: f64 = 3.654_152_885_361_009;
/// The area of each layer, (R φ(R) + P(X > R)) √(2π) for the unnormalized density exp(-x²/2).
const ZIG_V: f64 = 4.928_673_233_99e-3;

/// Layer edges x[i] (x[0] = V / f(R) is the base's equivalent width, x[1] = R, x[256] = 0) and
/// the rectangle ratios x[i+1] / x[i].
struct Ziggurat {
    x: [f64; ZIG_LAYERS + 1],
    ratio: [f64; ZIG_LAYERS],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLE: OnceLock<Ziggurat> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut x = [0.0; ZIG_LAYERS + 1];
        let mut f = (-0.5 * ZIG_R * ZIG_R).exp();
        x[0] = ZIG_V / f;
        x[1] = ZIG_R;
        for i in 2..ZIG_LAYERS {
            x[i] = (-2.0 * (ZIG_V / x[i - 1] + f).ln()).sqrt();
            f = (-0.5 * x[i] * x[i]).exp();
        }
        let ratio = std::array::from_fn(|i| x[i + 1] / x[i]);
        Ziggurat { x, ratio }
    })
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
    fn the_ziggurat_layers_close_at_the_top() {
        // With the right R and V, the last layer's area V ends exactly at the density's peak.
        let z = ziggurat();
        let top = z.x[ZIG_LAYERS - 1];
        let f = (-0.5 * top * top).exp();
        assert!((ZIG_V / top + f - 1.0).abs() < 1e-9, "{}", ZIG_V / top + f);
        assert!(z.x[1..].windows(2).all(|w| w[0] > w[1]) && z.x[ZIG_LAYERS] == 0.0);
    }

    #[test]
    fn normal_has_the_gaussian_distribution() {
        let mut a = Rng::new(42);
        let n = 2_000_000usize;
        let x: Vec<f64> = (0..n).map(|_| a.normal()).collect();
        let mean = x.iter().sum::<f64>() / n as f64;
        let m = |k: i32| x.iter().map(|v| (v - mean).powi(k)).sum::<f64>() / n as f64;
        let var = m(2);
        assert!(mean.abs() < 5.0 / (n as f64).sqrt(), "mean {mean}");
        assert!(
            (var - 1.0).abs() < 5.0 * (2.0 / n as f64).sqrt(),
            "variance {var}"
        );
        assert!(
            m(3).abs() < 5.0 * (15.0 / n as f64).sqrt(),
            "third moment {}",
            m(3)
        );
        assert!(
            (m(4) - 3.0).abs() < 5.0 * (96.0 / n as f64).sqrt(),
            "fourth {}",
            m(4)
        );
        // P(|X| < c) = erf(c / sqrt 2), inside the rectangles, across the wedges, at the base
        // layer's edge R and in the tail; each within 5 standard errors of the count.
        for (c, p) in [
            (0.5, 0.3829249225480262),
            (1.0, 0.6826894921370859),
            (1.5, 0.8663855974622838),
            (2.0, 0.9544997361036416),
            (2.5, 0.9875806693484477),
            (3.0, 0.9973002039367398),
            (ZIG_R, 0.9997419675123461),
            (4.0, 0.9999366575163338),
            (4.5, 0.9999932046537505),
        ] {
            let inside = x.iter().filter(|v| v.abs() < c).count() as f64 / n as f64;
            let se = (p * (1.0 - p) / n as f64).sqrt();
            assert!(
                (inside - p).abs() < 5.0 * se,
                "P(|X| < {c}) = {inside}, expected {p}"
            );
        }
        let below = x.iter().filter(|&&v| v < 0.0).count() as f64 / n as f64;
        assert!(
            (below - 0.5).abs() < 5.0 * (0.25 / n as f64).sqrt(),
            "P(X < 0) = {below}"
        );
    }

    #[test]
    fn normal_is_reproducible() {
        let (mut a, mut b) = (Rng::new(42), Rng::new(42));
        for _ in 0..100_000 {
            assert_eq!(a.normal().to_bits(), b.normal().to_bits());
        }
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
    }
}
