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

pub(super) fn run(threads: usize, steps: usize, rounds: u64) -> u8 {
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
        let bench = Timing {
            worker: &worker,
            config,
            batch: &batch,
            threads,
            steps,
        };
        if compare(&bench, what, rounds).is_none() {
            return 1;
        }
    }
    0
}

/// One configuration's timings: `config` (`defaults` or `paper`) on `threads` threads,
/// `steps` timed steps a run.
struct Timing<'a> {
    worker: &'a Path,
    config: &'a str,
    batch: &'a Path,
    threads: usize,
    steps: usize,
}

/// The two PyTorch runs, J in closed form and by double backward.
const MODES: [&str; 2] = ["closed", "double"];

impl Timing<'_> {
    /// tampkit's step times, the batch's transitions and the seconds to prepare its tensors;
    /// the worker writes the batch for the PyTorch script.
    fn tampkit(&self) -> Option<(Vec<f64>, f64, f64)> {
        let text = stdout_of(
            Command::new(self.worker)
                .args([
                    "bench-train",
                    self.config,
                    &self.threads.to_string(),
                    &self.steps.to_string(),
                ])
                .arg(self.batch),
            &format!("{} bench-train {}", self.worker.display(), self.config),
        )?;
        match (
            steps_of(&text),
            value_of(&text, "transitions"),
            value_of(&text, "prepare_s"),
        ) {
            (Some(s), Some(n), Some(p)) => Some((s, n, p)),
            _ => {
                eprintln!("error: unexpected bench-train output:\n{text}");
                None
            }
        }
    }

    /// PyTorch's step times on the batch with J by `mode`.
    fn pytorch(&self, mode: &str) -> Option<Vec<f64>> {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_train.py");
        let out = stdout_of(
            Command::new(python()).arg(&script).arg(self.batch).args([
                &self.threads.to_string(),
                &self.steps.to_string(),
                mode,
                self.config,
            ]),
            &format!(
                "{} {} {mode} {}",
                python().display(),
                script.display(),
                self.config
            ),
        )?;
        let steps = steps_of(&out);
        if steps.is_none() {
            eprintln!("error: {}: no step_s line", script.display());
        }
        steps
    }
}

/// Times `b` in `rounds` rounds of tampkit, then PyTorch with J in closed form, then by
/// double backward, and prints the medians over every round's steps and the range of the
/// rounds' speed-ups; None after printing why one of them could not run.
fn compare(b: &Timing, what: &str, rounds: u64) -> Option<()> {
    let (mut rust, mut py) = (Vec::new(), [Vec::new(), Vec::new()]);
    let mut ratios = [Vec::new(), Vec::new()];
    let (mut n, mut prepare) = (0.0, Vec::new());
    for _ in 0..rounds {
        let (mut r, tn, p) = b.tampkit()?;
        n = tn;
        prepare.push(p);
        let r_med = pct(&mut r, 0.5);
        rust.extend(r);
        for (i, mode) in MODES.iter().enumerate() {
            let mut s = b.pytorch(mode)?;
            ratios[i].push(pct(&mut s, 0.5) / r_med);
            py[i].extend(s);
        }
    }
    println!(
        "training step of the full model, {what}, design sizes, {n} transitions per batch (32 × K = 3 × T = 20), {} threads, {rounds} rounds of {} steps each after 3 warm-up:",
        b.threads, b.steps
    );
    let rust_med = pct(&mut rust, 0.5);
    println!(
        "  tampkit (closed-form J): median {:.1} ms, {:.0} transitions/s; preparing the batch's tensors {:.1} ms (once per batch, off the step)",
        rust_med * 1e3,
        n / rust_med,
        pct(&mut prepare, 0.5) * 1e3
    );
    for (i, mode) in MODES.iter().enumerate() {
        let m = pct(&mut py[i], 0.5);
        let lo = ratios[i].iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ratios[i].iter().copied().fold(0.0f64, f64::max);
        println!(
            "  PyTorch ({mode} J): median {:.1} ms, {:.0} transitions/s; tampkit is {:.2}× as fast ({lo:.2}–{hi:.2}× in the rounds)",
            m * 1e3,
            n / m,
            m / rust_med
        );
    }
    Some(())
}
