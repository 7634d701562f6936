//! Training on the GPU: backward kernels of every layer CENet uses, the losses of the paper
//! (eq. 3–4) and the Adam optimiser. Forward ops of training are the inference ones of
//! [`crate::Recorder`] (plain convolutions, activations, adds, pools, resizes, concatenations)
//! plus training-mode normalisation; each backward op here takes what its forward op saw and
//! returns the gradient of its input, adding parameter gradients into caller-owned buffers
//! (`+=`, so the caller zeroes them once per step and may accumulate over chunks).
//!
//! Every kernel is deterministic (no atomics; fixed reduction orders), so a run is reproducible
//! bit for bit. Plain f64 references of every forward and backward live in
//! [`crate::grad_reference`]; the tests check those against central finite differences and the
//! kernels against them.
mod conv;
mod elementwise;
mod loss;
mod norm;
mod optim;

pub use norm::{BatchNorm, NormStats};
pub use optim::{AdamConfig, AdamState};
