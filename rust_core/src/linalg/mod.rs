//! Small dense kernels on fixed-size matrices, one factorization a file: the matrix
//! exponential and the zero-order-hold discretization (nalgebra matrices), and, on stack
//! arrays of columns for the pole placement, Householder QR and Gaussian elimination.

mod columns;
mod expm;
mod qr;
mod solve;

pub(crate) use columns::{dot, frob, nrm2};
pub use expm::{discretize_zoh, expm};
pub(crate) use qr::{complement, pivoted_qr, PivotedQr};
pub(crate) use solve::{cond1, invert, solve_rows};
