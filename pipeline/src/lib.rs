//! tampkit's engine: experiment config, the stage contract, the plan, the store, the
//! executor, the run registry and progress.
//!
//! Data flow: an experiment file is loaded into a validated [`config::Experiment`] against the
//! sections a [`stage::Registry`] declares; [`plan::Plan::build`] turns it into a DAG of stages
//! with cache keys; [`run::run`] checks the [`store::Store`] for each key and lets
//! [`exec::execute`] compute what is missing, shard by shard; every run leaves a
//! [`registry::RunRecord`]. This crate knows no concrete stage.

// Config and plan errors carry the file, line, key and allowed range they report; they are
// built once per bad input, never on a hot path, so their size is not worth a Box.
#![allow(clippy::result_large_err)]

pub mod config;
pub mod exec;
pub mod plan;
pub mod progress;
pub mod registry;
pub mod run;
pub mod slurm;
pub mod stage;
pub mod store;
pub mod time;
pub mod worker;

pub use config::{ParamSpec, Value};
pub use stage::{
    CancelFlag, Inputs, Registry, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
};

/// A seed derived from a parent seed and a path of labels, stable across platforms and
/// releases: the first 8 bytes of BLAKE3 over the parent and the labels.
pub fn derive_seed(parent: u64, labels: &[&str]) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(&parent.to_le_bytes());
    for l in labels {
        h.update(&(l.len() as u64).to_le_bytes());
        h.update(l.as_bytes());
    }
    let bytes = h.finalize();
    let mut out = [0u8; 8];
    out.copy_from_slice(&bytes.as_bytes()[..8]);
    u64::from_le_bytes(out)
}

/// Installs the log subscriber: human-readable lines or JSON objects on stderr.
/// `RUST_LOG` overrides `default_level`.
pub fn init_logging(json: bool, default_level: &str) {
    use tracing_subscriber::EnvFilter;
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_level));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(ansi);
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.compact().try_init()
    };
}

#[cfg(test)]
mod tests {
    #[test]
    fn derived_seeds_are_stable_and_distinct() {
        let a = super::derive_seed(1, &["train", "7"]);
        assert_eq!(a, super::derive_seed(1, &["train", "7"]));
        assert_ne!(a, super::derive_seed(1, &["train", "8"]));
        assert_ne!(a, super::derive_seed(2, &["train", "7"]));
        assert_ne!(
            super::derive_seed(1, &["ab", "c"]),
            super::derive_seed(1, &["a", "bc"])
        );
    }
}
