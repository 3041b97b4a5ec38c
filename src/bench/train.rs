//! `tampkit bench train`: transitions per second of a training step of the `full` model at
//! the design sizes (DESIGN.md §8), as the train stage's defaults build it and as the paper's
//! plain networks, timed in `tampkit-worker` (this binary does not link libtorch), next to
//! `scripts/bench_train.py` timing PyTorch on the same batch with J in closed form and by
//! double backward.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::pct;

/// The `.venv`'s python when there is one here, else the python3 on PATH.
fn python() -> PathBuf {
    let venv = Path::new(".venv/bin/python3");
    if venv.exists() {
        venv.to_path_buf()
    } else {
        PathBuf::from("python3")
    }
}

/// The `step_s` line of a benchmark's output, as seconds.
fn steps_of(stdout: &str) -> Option<Vec<f64>> {
    let line = stdout.lines().find(|l| l.starts_with("step_s "))?;
    line.split_whitespace()
        .skip(1)
        .map(|v| v.parse().ok())
        .collect()
}

fn value_of(stdout: &str, key: &str) -> Option<f64> {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(key)?.trim().parse().ok())
}

/// The standard output of `cmd` (`what` names it in errors), or None after printing why it
/// could not run or failed.
fn stdout_of(cmd: &mut Command, what: &str) -> Option<String> {
    match cmd.output() {
        Ok(o) if o.status.success() => Some(String::from_utf8_lossy(&o.stdout).into_owned()),
        Ok(o) => {
            eprintln!("error: {what}: {}", String::from_utf8_lossy(&o.stderr));
            None
        }
        Err(e) => {
            eprintln!("error: {what}: {e}");
            None
        }
    }
}

pub(super) fn run(threads: usize, steps: usize) -> u8 {
    let worker = match pipeline::worker::locate_worker(None) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            return 1;
        }
    };
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => {
            eprintln!("error: a temporary directory: {e}");
            return 1;
        }
    };
    for (config, what) in [
        (
            "defaults",
            "the train stage's defaults (anchored ψ with its target loss and target gain, CoordConv, the skip term)",
        ),
        (
            "paper",
            "the paper's networks (plain ψ, no coordinate channels)",
        ),
    ] {
        let batch = dir.path().join(format!("batch-{config}.safetensors"));
        if compare(&worker, config, what, &batch, threads, steps).is_none() {
            return 1;
        }
    }
    0
}

/// Times configuration `config` (`defaults` or `paper`) in the worker, then PyTorch on the
/// batch the worker wrote, J in closed form and by double backward; None after printing why
/// one of them could not run.
fn compare(
    worker: &Path,
    config: &str,
    what: &str,
    batch: &Path,
    threads: usize,
    steps: usize,
) -> Option<()> {
    let text = stdout_of(
        Command::new(worker)
            .args([
                "bench-train",
                config,
                &threads.to_string(),
                &steps.to_string(),
            ])
            .arg(batch),
        &format!("{} bench-train {config}", worker.display()),
    )?;
    let (Some(mut rust), Some(n), Some(prepare)) = (
        steps_of(&text),
        value_of(&text, "transitions"),
        value_of(&text, "prepare_s"),
    ) else {
        eprintln!("error: unexpected bench-train output:\n{text}");
        return None;
    };
    println!(
        "training step of the full model, {what}, design sizes, {n} transitions per batch (32 × K = 3 × T = 20), {threads} threads, {steps} steps after 3 warm-up:"
    );
    let rust_med = pct(&mut rust, 0.5);
    println!(
        "  tampkit (closed-form J): median {:.1} ms, {:.0} transitions/s; preparing the batch's tensors {:.1} ms (once per batch, off the step)",
        rust_med * 1e3,
        n / rust_med,
        prepare * 1e3
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_train.py");
    for mode in ["closed", "double"] {
        let out = stdout_of(
            Command::new(python()).arg(&script).arg(batch).args([
                &threads.to_string(),
                &steps.to_string(),
                mode,
                config,
            ]),
            &format!(
                "{} {} {mode} {config}",
                python().display(),
                script.display()
            ),
        )?;
        let Some(mut py) = steps_of(&out) else {
            eprintln!("error: {}: no step_s line", script.display());
            return None;
        };
        let m = pct(&mut py, 0.5);
        println!(
            "  PyTorch ({mode} J): median {:.1} ms, {:.0} transitions/s; tampkit is {:.2}× as fast",
            m * 1e3,
            n / m,
            m / rust_med
        );
    }
    Some(())
}
