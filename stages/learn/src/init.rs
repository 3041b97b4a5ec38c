//! PyTorch's default initialisation for every layer, written out: tch's defaults differ (its
//! linear, convolution and GRU weights are He-uniform with the ReLU gain, √6 times PyTorch's
//! bound, and its GRU and convolution biases start at zero), so a network here would start
//! elsewhere than its PyTorch re-implementation (`scripts/`) and the paper's. PyTorch: a
//! linear or convolution layer's weights and biases uniform in ±1/√fan_in (its
//! `kaiming_uniform_` with a = √5), a GRU's every weight and bias uniform in ±1/√hidden.

use tch::nn::{self, Init};

fn uniform(fan: i64) -> Init {
    let b = 1.0 / (fan.max(1) as f64).sqrt();
    Init::Uniform { lo: -b, up: b }
}

/// The parameters of `layer` (none for None), its weight then its bias: what a setting that
/// holds a fitted head hands to [`hold`].
pub fn linear_params(layer: Option<&nn::Linear>) -> Vec<tch::Tensor> {
    layer
        .into_iter()
        .flat_map(|l| {
            std::iter::once(l.ws.shallow_clone()).chain(l.bs.iter().map(tch::Tensor::shallow_clone))
        })
        .collect()
}

/// Takes `params` out of training: no gradient reaches them, so Adam leaves them as they are.
pub fn hold(params: Vec<tch::Tensor>) {
    for p in params {
        let _ = p.set_requires_grad(false);
    }
}

/// A linear layer's config for `fan_in` inputs.
pub fn linear(fan_in: i64) -> nn::LinearConfig {
    nn::LinearConfig {
        ws_init: uniform(fan_in),
        bs_init: Some(uniform(fan_in)),
        bias: true,
    }
}

/// A 2-D convolution's config: `in_channels` × `k` × `k` inputs per output.
pub fn conv(in_channels: i64, k: i64, stride: i64, padding: i64) -> nn::ConvConfig {
    nn::ConvConfig {
        stride,
        padding,
        ws_init: uniform(in_channels * k * k),
        bs_init: uniform(in_channels * k * k),
        ..Default::default()
    }
}

/// A GRU's config (batch first) of width `hidden`.
pub fn gru(hidden: i64, bidirectional: bool) -> nn::RNNConfig {
    nn::RNNConfig {
        bidirectional,
        batch_first: true,
        w_ih_init: uniform(hidden),
        w_hh_init: uniform(hidden),
        b_ih_init: Some(uniform(hidden)),
        b_hh_init: Some(uniform(hidden)),
        ..Default::default()
    }
}
