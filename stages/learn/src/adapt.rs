//! The adaptation network C (paper §IV-C, eq. 7): c_k = C(ĉ_{1:k}, p_{1:k}), a recurrent
//! filter over the phases with p_k = φ(q) at the switch into phase k (p_1 = φ(q_0)).
//!
//! A unidirectional GRU reads [ĉ_k, p_k] and c_k = ĉ_k + W h_k: the filter corrects Ω's
//! prediction by what the switches observed, and starts near ĉ (W is initialised at zero),
//! so that early training is that of `no_adaptation` and the correction is learnt on top.

use tch::Tensor;
use tch::nn::{self, RNN};

use crate::reason::by_length;

/// Sizes of C.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AdaptConfig {
    pub n_c: i64,
    /// Observation p_k's size (φ's).
    pub n_p: i64,
    pub hidden: i64,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        Self {
            n_c: 64,
            n_p: world::features::N_FEATURES as i64,
            hidden: 128,
        }
    }
}

#[derive(Debug)]
pub struct Adapt {
    gru: nn::GRU,
    out: nn::Linear,
}

impl Adapt {
    pub fn new(p: &nn::Path, cfg: AdaptConfig) -> Self {
        let gru = nn::gru(
            p / "gru",
            cfg.n_c + cfg.n_p,
            cfg.hidden,
            crate::init::gru(cfg.hidden, false),
        );
        let out = nn::linear(
            p / "out",
            cfg.hidden,
            cfg.n_c,
            nn::LinearConfig {
                ws_init: nn::Init::Const(0.0),
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        );
        Self { gru, out }
    }

    /// c for sequences of phases: `c_hat` and `p` are ΣK × n_c and ΣK × n_p, sequence after
    /// sequence, sequence s holding lengths[s] phases; → ΣK × n_c.
    pub fn forward(&self, c_hat: &Tensor, p: &Tensor, lengths: &[i64]) -> Tensor {
        let x = Tensor::cat(&[c_hat, p], 1);
        let h = by_length(&x, lengths, |xs| self.gru.seq(xs).0);
        c_hat + h.apply(&self.out)
    }
}
