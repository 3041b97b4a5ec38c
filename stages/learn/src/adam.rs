//! Adam (Kingma & Ba; PyTorch's `torch.optim.Adam` without weight decay) with its state as
//! named tensors, so that a training run can write it beside its parameters after every epoch
//! and a resumed run continues with the very same moments and step count.
//!
//! tch's `nn::Optimizer` keeps its state inside libtorch with no way to read or write it,
//! which is why this one exists; the update is PyTorch's, term for term:
//! m ← β₁m + (1 − β₁)g, v ← β₂v + (1 − β₂)g², θ ← θ − lr·(m/(1 − β₁ᵗ)) / (√(v/(1 − β₂ᵗ)) + ε).

use std::collections::BTreeMap;

use tch::{Kind, Tensor, nn::VarStore};

pub const BETA1: f64 = 0.9;
pub const BETA2: f64 = 0.999;
pub const EPS: f64 = 1e-8;

/// Name prefixes of the state's tensors in a checkpoint.
const M: &str = "adam.m.";
const V: &str = "adam.v.";
const STEP: &str = "adam.step";

pub struct Adam {
    pub lr: f64,
    /// Parameters by name (sorted, so the update order is fixed).
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    pub step: i64,
}

impl Adam {
    pub fn new(vs: &VarStore, lr: f64) -> Self {
        let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
        let params: Vec<(String, Tensor)> = vars.into_iter().collect();
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self {
            lr,
            params,
            m,
            v,
            step: 0,
        }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// Back-propagates `loss` and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.update();
    }

    /// One step from the gradients the parameters hold.
    pub fn update(&mut self) {
        self.step += 1;
        let t = self.step as f64;
        let (c1, c2) = (1.0 - BETA1.powf(t), 1.0 - BETA2.powf(t));
        tch::no_grad(|| {
            for (i, (_, p)) in self.params.iter_mut().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = self.m[i].g_mul_scalar_(BETA1).g_add_(&(&g * (1.0 - BETA1)));
                let _ = self.v[i]
                    .g_mul_scalar_(BETA2)
                    .g_add_(&(g.square() * (1.0 - BETA2)));
                let denom = (&self.v[i] / c2).sqrt() + EPS;
                let _ = p.g_sub_(&((&self.m[i] / &denom) * (self.lr / c1)));
            }
        });
    }

    /// The state as named tensors (moments under `adam.m.<param>`, `adam.v.<param>`, the step
    /// count as `adam.step`), to be written beside the parameters.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.params.len() + 1);
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((format!("{M}{name}"), self.m[i].shallow_clone()));
            out.push((format!("{V}{name}"), self.v[i].shallow_clone()));
        }
        out.push((STEP.to_string(), Tensor::from_slice(&[self.step])));
        out
    }

    /// Restores a state written by [`Adam::state`]; every parameter's moments must be there.
    pub fn load_state(&mut self, named: &BTreeMap<String, Tensor>) -> Result<(), String> {
        for (i, (name, p)) in self.params.iter().enumerate() {
            for (prefix, slot) in [(M, &mut self.m[i]), (V, &mut self.v[i])] {
                let key = format!("{prefix}{name}");
                let t = named
                    .get(&key)
                    .ok_or_else(|| format!("the optimiser state has no `{key}`"))?;
                if t.size() != p.size() {
                    return Err(format!(
                        "`{key}` has shape {:?}, the parameter {:?}",
                        t.size(),
                        p.size()
                    ));
                }
                tch::no_grad(|| slot.copy_(&t.to_kind(p.kind()).to_device(p.device())));
            }
        }
        let step = named
            .get(STEP)
            .ok_or_else(|| format!("the optimiser state has no `{STEP}`"))?;
        self.step = step.to_kind(Kind::Int64).int64_value(&[0]);
        Ok(())
    }
}
