//! Vectors and matrices as stack arrays of const-generic size, a matrix as an array of its
//! columns (`m[col][row]`): the storage of the kernels below, which must not allocate and
//! whose sizes nalgebra's decompositions cannot state on stable Rust (see `control::place`).

/// u . v
pub(crate) fn dot<const N: usize>(u: &[f64; N], v: &[f64; N]) -> f64 {
    u.iter().zip(v).map(|(a, b)| a * b).sum()
}

/// The 2-norm of v.
pub(crate) fn nrm2<const N: usize>(v: &[f64; N]) -> f64 {
    dot(v, v).sqrt()
}

/// The Frobenius norm of a matrix of columns.
pub(crate) fn frob<const N: usize, const K: usize>(m: &[[f64; N]; K]) -> f64 {
    m.iter().flatten().map(|v| v * v).sum::<f64>().sqrt()
}
