//! The catalogue of stages: one place that registers every stage, shared by the `tampkit`
//! binary and `tampkit-worker` so that both see the same plan. Stages whose implementation
//! links libtorch are declared here by their light half (`train_stage`); the worker swaps in
//! the heavy half (`learn::train::stage()` and `eval::stage::stage()`, registered by
//! `tampkit-worker`).

use pipeline::Registry;

/// Every stage, in data-flow order.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    r.register(scenes::stage());
    r.register(lgp_stage::skeletons::stage());
    r.register(lgp_stage::stage());
    r.register(mpc_stage::stage());
    r.register(train_stage::declaration());
    r.register(eval_stage::declaration());
    r
}
