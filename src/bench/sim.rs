//! `tampkit bench sim`: policy steps per second of the executor (DESIGN.md §9) — the networks
//! of a design-size model and one rapier world per episode, episodes batched — timed in
//! `tampkit-worker` processes (this binary does not link libtorch), `--jobs` of them at once
//! as the eval stage runs its shards; and the time that projects for the 4,700 episodes of
//! 1,000 test scenes.

use std::process::{Command, Stdio};
use std::time::Instant;

use super::pct;

/// Episodes of the paper's evaluation: every feasible skeleton of 1,000 test scenes.
const PAPER_EPISODES: f64 = 4_700.0;

fn values(text: &str, key: &str) -> Option<Vec<f64>> {
    let line = text.lines().find_map(|l| l.strip_prefix(key))?;
    line.split_whitespace().map(|v| v.parse().ok()).collect()
}

pub(super) fn run(jobs: usize, episodes: usize, phase_steps: usize, repeats: usize) -> u8 {
    let worker = match pipeline::worker::locate_worker(None) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            return 1;
        }
    };
    let per_job = episodes.div_ceil(jobs.max(1));
    let t0 = Instant::now();
    let children: Result<Vec<_>, _> = (0..jobs)
        .map(|_| {
            Command::new(&worker)
                .args([
                    "bench-sim",
                    "1",
                    &per_job.to_string(),
                    &phase_steps.to_string(),
                    &repeats.to_string(),
                ])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
        })
        .collect();
    let children = match children {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {}: {e}", worker.display());
            return 1;
        }
    };
    let mut outs = Vec::new();
    for c in children {
        match c.wait_with_output() {
            Ok(o) if o.status.success() => {
                outs.push(String::from_utf8_lossy(&o.stdout).into_owned())
            }
            Ok(o) => {
                eprintln!(
                    "error: {} bench-sim: {}",
                    worker.display(),
                    String::from_utf8_lossy(&o.stderr)
                );
                return 1;
            }
            Err(e) => {
                eprintln!("error: {}: {e}", worker.display());
                return 1;
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let mut total_steps = 0.0;
    let (mut exec, mut net, mut phys) = (Vec::new(), Vec::new(), Vec::new());
    for text in &outs {
        let (Some(steps), Some(mut e), Some(mut n), Some(mut p)) = (
            values(text, "steps "),
            values(text, "execute_s "),
            values(text, "network_s "),
            values(text, "physics_s "),
        ) else {
            eprintln!("error: unexpected bench-sim output:\n{text}");
            return 1;
        };
        total_steps += steps[0];
        exec.push(pct(&mut e, 0.5));
        net.push(steps[0] / pct(&mut n, 0.5));
        phys.push(steps[0] / pct(&mut p, 0.5));
    }
    // The jobs ran side by side: the slowest one's median is the wall time of the batch.
    let slowest = exec.iter().copied().fold(0.0, f64::max);
    let rate = total_steps / slowest;
    let per_episode = total_steps / (per_job * jobs) as f64;
    println!(
        "executor: {} episodes (K = 1, 2, 3 in turn, {phase_steps} steps per phase), {jobs} job(s) of one thread, median of {repeats}:",
        per_job * jobs
    );
    println!(
        "  {rate:.0} policy steps/s (network + physics, {:.0} steps in {slowest:.2} s)",
        total_steps
    );
    println!(
        "  per job: networks alone {:.0} steps/s, physics alone {:.0} steps/s",
        pct(&mut net, 0.5),
        pct(&mut phys, 0.5)
    );
    for steps in [20.0, 60.0] {
        let t = PAPER_EPISODES * per_episode / f64::from(phase_steps as u32) * steps / rate;
        println!(
            "  projected: {PAPER_EPISODES:.0} episodes of this K mix at {steps:.0} steps per phase: {t:.0} s ({:.1} min; target 10 min)",
            t / 60.0
        );
    }
    println!("  (whole command {wall:.1} s)");
    0
}
