//! The learning stage's libtorch side (DESIGN.md §8): the networks Ω (`reason`), C
//! (`adapt`), ψ and the policy of eq. 4 (`energy`), the model and its loss per variant
//! (`model`), a held stick as a rigid body (`rigid`), Adam with a state that can be saved (`adam`), the `train` stage's training run
//! (`train`), inference for the evaluation (`predict`), the training benchmark (`bench`) and
//! the runtime probe that proves the toolchain (PyTorch wheel in `.venv`, rpath to its
//! `lib/`). Everything here links libtorch, so it only ever runs inside `tampkit-worker` (and
//! the tests), never in the `tampkit` binary.

pub mod adam;
pub mod adapt;
pub mod bench;
pub mod energy;
pub mod init;
pub mod model;
pub mod predict;
pub mod reason;
pub mod rigid;
pub mod target_fit;
#[cfg(test)]
mod tests;
pub mod train;

use tch::{Device, Kind, Tensor};

/// A tensor's values as f64 on the CPU, flattened, without its graph.
pub(crate) fn to_f64(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(
        t.detach()
            .to_kind(Kind::Double)
            .to_device(Device::Cpu)
            .flatten(0, -1),
    )
    .expect("a tensor of numbers")
}

/// What the linked libtorch can do on this machine.
#[derive(Debug, Clone, PartialEq)]
pub struct TorchInfo {
    pub cuda_available: bool,
    pub cuda_devices: i64,
    /// Result of the probe computation (see [`probe`]); 30.0 when libtorch works.
    pub probe: f64,
}

/// Runs a small autograd computation: for x = [1, 2, 3], y = Σ x² + x·W·x with W = I,
/// ∂y/∂x = 4x, and the probe returns Σ ∂y/∂x = 24 plus y = 28 minus 22 = 30 — a value that only
/// comes out if matmul, reduction and backward all work.
pub fn probe(device: Device) -> Result<f64, tch::TchError> {
    let x = Tensor::f_from_slice(&[1.0f64, 2.0, 3.0])?
        .to_device(device)
        .set_requires_grad(true);
    let w = Tensor::f_eye(3, (Kind::Double, device))?;
    let y = x.f_square()?.f_sum(Kind::Double)? + x.f_matmul(&w)?.f_dot(&x)?;
    y.f_backward()?;
    let grad = x.grad().f_sum(Kind::Double)?.f_double_value(&[])?;
    Ok(grad + y.f_double_value(&[])? - 22.0)
}

pub fn torch_info() -> Result<TorchInfo, tch::TchError> {
    Ok(TorchInfo {
        cuda_available: tch::Cuda::is_available(),
        cuda_devices: tch::Cuda::device_count(),
        probe: probe(Device::Cpu)?,
    })
}

#[cfg(test)]
mod probe_tests {
    #[test]
    fn libtorch_autograd_runs() {
        let v = super::probe(tch::Device::Cpu).unwrap();
        assert!((v - 30.0).abs() < 1e-12, "probe gave {v}");
    }
}
