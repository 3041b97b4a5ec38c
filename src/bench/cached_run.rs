//! `tampkit bench cached-run`: the wall time of a whole `tampkit run` process (start-up,
//! planning, cache lookups, the run record) when every stage is cached.

use std::path::Path;

use super::pct;

pub(super) fn run(store: &Path, experiment: &Path, n: usize) -> u8 {
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: {e}");
            return 1;
        }
    };
    let once = || {
        std::process::Command::new(&exe)
            .arg("run")
            .arg(experiment)
            .env("TAMPKIT_STORE", store)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
    };
    // The first run computes whatever is missing; it is not timed.
    match once() {
        Ok(s) if s.success() => {}
        other => {
            eprintln!("error: the warm-up run failed: {other:?}");
            return 1;
        }
    }
    let mut ms: Vec<f64> = Vec::with_capacity(n);
    for _ in 0..n.max(1) {
        let t0 = std::time::Instant::now();
        if !once().is_ok_and(|s| s.success()) {
            eprintln!("error: a timed run failed");
            return 1;
        }
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "cached `tampkit run {}`: median {:.1} ms, min {:.1} ms, max {:.1} ms over {} runs",
        experiment.display(),
        pct(&mut ms, 0.5),
        pct(&mut ms, 0.0),
        pct(&mut ms, 1.0),
        ms.len()
    );
    0
}
