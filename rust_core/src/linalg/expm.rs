//! The matrix exponential and the exact zero-order-hold discretization built on it.

use nalgebra::SMatrix;

/// Matrix exponential by scaling and squaring with a degree-18 Taylor series: exact to
/// rounding for the small, well-scaled matrices of a 1 ms discretization.
pub fn expm<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    let norm = a.abs().row_sum().max(); // infinity norm
    let mut squarings = 0u32;
    if norm > 0.5 {
        squarings = (norm / 0.5).log2().ceil().max(0.0) as u32;
    }
    let scaled = a / 2f64.powi(squarings as i32);
    let mut term = SMatrix::<f64, N, N>::identity();
    let mut sum = term;
    for k in 1..=18 {
        term = term * scaled / k as f64;
        sum += term;
    }
    for _ in 0..squarings {
        sum = sum * sum;
    }
    sum
}

/// Exact zero-order-hold discretization of x_dot = A x + B u over h: (Phi, Gamma).
pub fn discretize_zoh<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    h: f64,
) -> (SMatrix<f64, N, N>, SMatrix<f64, N, M>) {
    // Gamma = integral_0^h e^{A s} ds B, from the series of phi1(A h) = sum (A h)^k / (k+1)!,
    // with scaling and squaring on the pair (e^{Ah}, phi1).
    let norm = (a * h).abs().row_sum().max();
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as u32
    } else {
        0
    };
    let hs = h / 2f64.powi(squarings as i32);
    let x = a * hs;
    let mut term = SMatrix::<f64, N, N>::identity();
    let mut phi1 = term; // sum x^k/(k+1)!
    let mut e = term; // sum x^k/k!
    for k in 1..=18 {
        term = term * x / k as f64;
        e += term;
        phi1 += term / (k + 1) as f64;
    }
    // integral over [0, hs] is hs * phi1; doubling: I(2s) = I(s) + e^{A s} I(s).
    let mut integral = phi1 * hs;
    for _ in 0..squarings {
        integral = integral + e * integral;
        e = e * e;
    }
    (e, integral * b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    #[test]
    fn expm_of_rotation_generator() {
        let a = Matrix2::new(0.0, -3.0, 3.0, 0.0);
        let e = expm(&a);
        let want = Matrix2::new(3f64.cos(), -(3f64.sin()), 3f64.sin(), 3f64.cos());
        assert!((e - want).amax() < 1e-13);
    }

    #[test]
    fn zoh_matches_scalar_formula_and_large_steps() {
        let a = Matrix2::new(-2.0, 0.0, 0.0, 0.5);
        let b = Vector2::new(1.0, 1.0);
        for &h in &[1e-3, 0.3, 5.0] {
            let (phi, gamma) = discretize_zoh(&a, &b, h);
            assert!((phi[(0, 0)] - (-2.0 * h).exp()).abs() < 1e-12 * (-2.0 * h).exp().max(1e-300));
            let g0 = (1.0 - (-2.0 * h).exp()) / 2.0;
            let g1 = ((0.5 * h).exp() - 1.0) / 0.5;
            assert!((gamma[0] - g0).abs() < 1e-13 * g0.max(1.0));
            assert!((gamma[1] - g1).abs() < 1e-12 * g1.max(1.0));
        }
    }
}
