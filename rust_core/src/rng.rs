//! A small seeded generator (xoshiro256++ seeded by SplitMix64) with Gaussian samples, so that
//! noisy runs are reproducible bit for bit in every layer.
//!
//! Gaussian samples come from a 256-layer ziggurat (Marsaglia and Tsang, 2000, in the form of
//! Doornik, 2005): one 64-bit draw, a table lookup and a compare for 98.5 % of samples, about
//! ten times cheaper than Box-Muller's log, sqrt and sin/cos, which dominated a noisy sensor's
//! cost in the vector environments.
//!
//! [`RngLanes`] holds the generators of a pack of closed loops side by side and draws in all
//! of them at once in SIMD lanes, each lane exactly its own generator's sequence.

use crate::simd::{set_bits, PAD};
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
        let (result, next) = xoshiro_step(self.s);
        self.s = next;
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        unit(self.next_u64())
    }

    /// Standard normal (ziggurat; see the module docs).
    pub fn normal(&mut self) -> f64 {
        let z = ziggurat();
        let bits = self.next_u64();
        let (i, u) = layer(bits);
        if u.abs() < z.ratio[i] {
            return u * z.x[i]; // inside layer i's rectangle
        }
        self.normal_rejected(bits)
    }

    /// The rest of a [`Rng::normal`] draw whose first `bits` fell outside their layer's
    /// rectangle (1.5 % of draws; the loop's head tests them again and fails): the tail or the
    /// wedge, then fresh draws until one is accepted. [`RngLanes::normal`] finishes its lanes'
    /// rejected draws here too.
    #[cold]
    #[inline(never)]
    fn normal_rejected(&mut self, mut bits: u64) -> f64 {
        let z = ziggurat();
        loop {
            let (i, u) = layer(bits);
            if u.abs() < z.ratio[i] {
                return u * z.x[i];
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
            bits = self.next_u64();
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

/// The generators of up to [`PAD`] lanes (e.g. the sensors of a pack of closed loops), their
/// states structure-of-arrays so that a draw in every lane runs in SIMD lanes: lane j draws
/// exactly what its own [`Rng`] would, and is left in exactly that generator's state.
#[derive(Debug, Clone, PartialEq)]
pub struct RngLanes {
    /// `s[k][j]`: state word k of lane j's generator.
    s: [[u64; PAD]; 4],
}

impl RngLanes {
    /// Lane j holds the j-th generator (at most [`PAD`]); the lanes after them hold xoshiro's
    /// dead all-zero state (they are never meant to draw).
    pub fn new<'a>(rngs: impl IntoIterator<Item = &'a Rng>) -> Self {
        let mut s = [[0; PAD]; 4];
        for (j, rng) in rngs.into_iter().enumerate() {
            assert!(j < PAD, "more than {PAD} generators");
            for (k, w) in rng.s.iter().enumerate() {
                s[k][j] = *w;
            }
        }
        Self { s }
    }

    /// Lane j's generator, as it now is.
    #[inline]
    pub fn get(&self, j: usize) -> Rng {
        Rng {
            s: std::array::from_fn(|k| self.s[k][j]),
        }
    }

    /// Puts `rng` in lane j.
    #[inline]
    pub fn set(&mut self, j: usize, rng: &Rng) {
        for (k, w) in rng.s.iter().enumerate() {
            self.s[k][j] = *w;
        }
    }

    /// [`Rng::normal`] in every lane j < W whose bit is set in `lanes`, into `out[j]`; the
    /// generators of the other lanes are left as they are, their `out[j]` overwritten with a
    /// value of no meaning. The first draw and its rectangle test (98.5 % of draws accept
    /// there) run over all W lanes branch-free; a lane whose draw was rejected finishes it
    /// with the scalar code.
    #[inline(always)]
    pub fn normal<const W: usize>(&mut self, lanes: u32, out: &mut [f64; PAD]) {
        // Every lane on, the common case, has its own copy of the loop, without the selects
        // that keep the off lanes' states: LLVM makes them masked stores, slow on AMD's CPUs.
        if lanes == u32::MAX >> (32 - W) {
            self.normal_in::<W, true>(lanes, out)
        } else {
            self.normal_in::<W, false>(lanes, out)
        }
    }

    /// [`RngLanes::normal`], every lane on if `ALL`.
    #[inline(always)]
    fn normal_in<const W: usize, const ALL: bool>(&mut self, lanes: u32, out: &mut [f64; PAD]) {
        const { assert!(W >= 1 && W <= PAD) };
        let z = ziggurat();
        let mut bits = [0u64; W];
        // The lanes whose draw was rejected.
        let mut slow = 0u32;
        // No closures: they would not inherit the caller's target features.
        for j in 0..W {
            let on = ALL || (lanes >> j) & 1 == 1;
            let old = [self.s[0][j], self.s[1][j], self.s[2][j], self.s[3][j]];
            let (b, next) = xoshiro_step(old);
            for k in 0..4 {
                self.s[k][j] = if on { next[k] } else { old[k] };
            }
            let (i, u) = layer(b);
            let (ratio, x) = (z.ratio[i], z.x[i]);
            out[j] = u * x; // a rejected draw's is replaced below
            bits[j] = b;
            slow |= u32::from(on & !(u.abs() < ratio)) << j;
        }
        for j in set_bits(slow) {
            let mut rng = self.get(j);
            out[j] = rng.normal_rejected(bits[j]);
            self.set(j, &rng);
        }
    }
}

/// One xoshiro256++ step: the output of state `s` and the state after it.
#[inline(always)]
fn xoshiro_step(s: [u64; 4]) -> (u64, [u64; 4]) {
    let [mut s0, mut s1, mut s2, mut s3] = s;
    let result = (s0.wrapping_add(s3)).rotate_left(23).wrapping_add(s0);
    let t = s1 << 17;
    s2 ^= s0;
    s3 ^= s1;
    s1 ^= s2;
    s0 ^= s3;
    s2 ^= t;
    s3 = s3.rotate_left(45);
    (result, [s0, s1, s2, s3])
}

/// The top 53 bits of a draw as a number in [0, 1).
#[inline(always)]
fn unit(bits: u64) -> f64 {
    // `(bits >> 11) as f64`, exactly (as LLVM converts an unsigned integer): without AVX-512
    // an integer-to-double conversion does not vectorize, these bit operations and two exact
    // subtractions do. With m = bits >> 11 = hi 2^32 + lo: 2^84 + hi 2^32 less 2^84 + 2^52 is
    // hi 2^32 - 2^52, an integer below 2^53 in magnitude; adding 2^52 + lo gives m < 2^53.
    const TWO_52: u64 = 0x4330_0000_0000_0000; // 2^52 as a double
    const TWO_84: u64 = 0x4530_0000_0000_0000; // 2^84
    const TWO_84_52: u64 = 0x4530_0000_0010_0000; // 2^84 + 2^52
    let m = bits >> 11;
    let hi = f64::from_bits(TWO_84 | (m >> 32)) - f64::from_bits(TWO_84_52);
    let lo = f64::from_bits(TWO_52 | (m & 0xffff_ffff));
    (hi + lo) * (1.0 / (1u64 << 53) as f64)
}

/// A normal draw's layer and abscissa: the low 8 bits pick the layer, the top 53
/// (independent of them) make u in [-1, 1).
#[inline(always)]
fn layer(bits: u64) -> (usize, f64) {
    ((bits & 0xff) as usize, 2.0 * unit(bits) - 1.0)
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

    #[test]
    fn unit_is_the_plain_conversion() {
        let mut a = Rng::new(8);
        let edges = [
            0,
            1,
            (1 << 11) - 1,
            1 << 11,
            1 << 43,
            (1 << 43) - 1,
            u64::MAX,
            1 << 63,
        ];
        for b in edges
            .into_iter()
            .chain((0..1_000_000).map(|_| a.next_u64()))
        {
            let plain = (b >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
            assert_eq!(unit(b).to_bits(), plain.to_bits(), "{b:#x}");
        }
    }

    /// How lane j's next [`Rng::normal`] leaves the fast path: 0 inside the rectangle, 1 in the
    /// tail (layer 0), 2 in a wedge.
    fn path(rng: &Rng) -> usize {
        let (i, u) = layer(rng.clone().next_u64());
        if u.abs() < ziggurat().ratio[i] {
            0
        } else if i == 0 {
            1
        } else {
            2
        }
    }

    /// `steps` draws of [`RngLanes::normal::<W>`] over `n` lanes with random masks, each lane
    /// checked bit for bit against its own [`Rng`]; returns how many draws took each path.
    fn check_lanes<const W: usize>(
        n: usize,
        steps: usize,
        draw: fn(&mut RngLanes, u32, &mut [f64; PAD]),
    ) -> [usize; 3] {
        let mut masks = Rng::new(1000 + n as u64);
        let mut scalar: Vec<Rng> = (0..n)
            .map(|j| Rng::new(((W * PAD + n) * PAD + j) as u64))
            .collect();
        let mut lanes = RngLanes::new(&scalar);
        let all = if n == 32 { u32::MAX } else { (1 << n) - 1 };
        let mut paths = [0; 3];
        for step in 0..steps {
            let lanes_on = match step % 64 {
                0 => all,
                1 => 0,
                // each lane on with probability 3/4
                _ => all & (masks.next_u64() as u32 | (masks.next_u64() >> 32) as u32),
            };
            let sentinel = f64::from_bits(0x7ff8_dead_0000_0000 | step as u64);
            let mut out = [sentinel; PAD];
            draw(&mut lanes, lanes_on, &mut out);
            for (j, rng) in scalar.iter_mut().enumerate() {
                if (lanes_on >> j) & 1 == 1 {
                    paths[path(rng)] += 1;
                    let want = rng.normal();
                    assert_eq!(
                        out[j].to_bits(),
                        want.to_bits(),
                        "n {n} lane {j} step {step}"
                    );
                }
            }
            assert!(out[W..].iter().all(|v| v.to_bits() == sentinel.to_bits()));
            if step % 97 == 0 {
                // The lanes that did not draw did not move.
                assert!(
                    (0..n).all(|j| lanes.get(j) == scalar[j]),
                    "n {n} step {step}"
                );
            }
        }
        for (j, rng) in scalar.iter().enumerate() {
            assert_eq!(&lanes.get(j), rng, "n {n} lane {j}");
        }
        assert!(
            (n..PAD).all(|j| lanes.get(j).s == [0; 4]),
            "a spare lane moved"
        );
        paths
    }

    #[test]
    fn lanes_draw_what_their_generators_draw() {
        // Every lane count on every pack width it fits (the portable, AVX2, AVX-512 and widest).
        for n in 1..=PAD {
            if n <= 4 {
                check_lanes::<4>(n, 3_000, |l, m, o| l.normal::<4>(m, o));
            }
            if n <= 8 {
                check_lanes::<8>(n, 3_000, |l, m, o| l.normal::<8>(m, o));
            }
            if n <= 24 {
                check_lanes::<24>(n, 3_000, |l, m, o| l.normal::<24>(m, o));
            }
            check_lanes::<PAD>(n, 3_000, |l, m, o| l.normal::<PAD>(m, o));
        }
        // Long sequences (about 200 000 draws a lane), with the rejected draws counted: the
        // tail and the wedges both occur (about 0.03 % and 1.5 % of draws).
        let [fast, tail, wedge] = check_lanes::<PAD>(PAD, 270_000, |l, m, o| l.normal::<PAD>(m, o));
        assert!(tail > 500 && wedge > 30_000, "{fast} {tail} {wedge}");
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn lanes_draw_the_same_compiled_for_avx2() {
        #[target_feature(enable = "avx2")]
        unsafe fn draw8(l: &mut RngLanes, lanes: u32, out: &mut [f64; PAD]) {
            l.normal::<8>(lanes, out)
        }
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        for n in 1..=8 {
            // SAFETY: the CPU has AVX2 (checked above).
            check_lanes::<8>(n, 20_000, |l, m, o| unsafe { draw8(l, m, o) });
        }
    }

    #[test]
    fn lanes_read_back_and_set() {
        let rngs = [Rng::new(3), Rng::new(4)];
        let mut lanes = RngLanes::new(&rngs);
        assert_eq!(
            (lanes.get(0), lanes.get(1)),
            (rngs[0].clone(), rngs[1].clone())
        );
        let mut b = Rng::new(5);
        b.normal();
        lanes.set(1, &b);
        let mut out = [0.0; PAD];
        lanes.normal::<4>(0b10, &mut out);
        assert_eq!(out[1].to_bits(), b.normal().to_bits());
        assert_eq!((lanes.get(0), lanes.get(1)), (rngs[0].clone(), b));
    }
}
