//! Explicit SIMD over f64 lanes: the lane types ([`lanes`]: portable `wide` vectors and pairs
//! or triples of any lane type), one file per instruction set (`avx2`, `avx512`: selected
//! at run time by their users), the plant's sin/cos on lanes and f64 with its error bound ([`trig`]), and the
//! arithmetic and stage sin/cos the model is written over, for f64 and lanes alike ([`real`]).

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
pub mod lanes;
pub mod real;
pub mod trig;

pub use lanes::{set_bits, Col, Lane, Pair, Tri, PAD};
pub use trig::{
    sin_cos, sin_cos_lanes, sin_cos_slice, Trig, SIMD_TRIG_MAX_ARG, TRIG_ABS_BOUND, TRIG_REL_BOUND,
};
