//! Plain f64 CPU references of the training ops (NHWC, like the kernels): forward and backward
//! of each, which the tests check against central finite differences and the WGSL kernels
//! against.
pub mod conv;
pub mod elementwise;
pub mod loss;
pub mod norm;
pub mod optim;
