//! `tampkit bench dataset`: one shuffled epoch of the training data into contiguous batches.

use std::path::Path;
use std::time::Instant;

use dataset::{Batch, Dataset, DatasetConfig, Sources};
use pipeline::store::Store;

use crate::cli_common::{ExpArgs, plan_of};

/// This process's peak and current resident memory (MiB), from /proc/self/status.
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kib| kib / 1024.0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

/// CPU seconds of this process (user + system), from /proc/self/stat (in ticks of 1/100 s).
fn cpu_secs() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields 14 and 15 (utime, stime) after the command name's closing parenthesis.
    let after = stat.rsplit(')').next().unwrap_or_default();
    let f: Vec<f64> = after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    f.iter().sum::<f64>() / 100.0
}

pub(super) fn run(store: &Path, exp: &ExpArgs, split: &str, batch: usize, epochs: u64) -> u8 {
    let plan = match plan_of(exp) {
        Ok(p) => p,
        Err(code) => return code,
    };
    let Some(mpc) = plan.stages.iter().find(|s| s.name() == "mpc") else {
        eprintln!(
            "error: {}: the experiment has no [mpc] section, so no training data",
            exp.experiment.display()
        );
        return 2;
    };
    let sources = match Sources::of_mpc(&Store::at(store), &mpc.key) {
        Ok(s) => s,
        Err(e) => {
            eprintln!(
                "error: {e}\n  run `tampkit run {}` first",
                exp.experiment.display()
            );
            return 1;
        }
    };
    println!(
        "dataset benchmark: mpc artifact {} ({} shards), split {split}, batches of {batch} examples",
        mpc.key,
        sources.lgp.table_files(schemas::solutions::NAME).len()
    );
    println!(
        "  {:>8} {:>5} {:>9} {:>11} {:>8} {:>11} {:>14} {:>9} {:>9}",
        "prefetch",
        "epoch",
        "examples",
        "transitions",
        "wall s",
        "examples/s",
        "transitions/s",
        "cpu s",
        "peak MiB"
    );
    for prefetch in [false, true] {
        let cfg = DatasetConfig {
            split: Some(split.to_string()),
            prefetch,
            ..DatasetConfig::default()
        };
        let ds = match Dataset::open(sources.clone(), cfg) {
            Ok(d) => d,
            Err(e) => {
                eprintln!("error: {e}");
                return 1;
            }
        };
        for epoch in 0..epochs {
            let (t0, c0) = (Instant::now(), cpu_secs());
            let (mut examples, mut transitions, mut pending) = (0usize, 0usize, Vec::new());
            let mut checksum = 0.0f64;
            let mut collate = |pending: &mut Vec<dataset::Example>| {
                let b = Batch::collate(pending);
                examples += b.examples();
                transitions += b.transitions();
                checksum += f64::from(b.hess_h.last().copied().unwrap_or(0.0));
                pending.clear();
            };
            for ex in ds.epoch(7, epoch) {
                let ex = match ex {
                    Ok(x) => x,
                    Err(e) => {
                        eprintln!("error: {e}");
                        return 1;
                    }
                };
                pending.push(ex);
                if pending.len() == batch {
                    collate(&mut pending);
                }
            }
            if !pending.is_empty() {
                collate(&mut pending);
            }
            let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_secs() - c0);
            let (peak, _) = memory_mib();
            println!(
                "  {:>8} {:>5} {:>9} {:>11} {:>8.2} {:>11.0} {:>14.0} {:>9.2} {:>9.0}",
                if prefetch { "thread" } else { "none" },
                epoch,
                examples,
                transitions,
                wall,
                examples as f64 / wall,
                transitions as f64 / wall,
                cpu,
                peak
            );
            std::hint::black_box(checksum);
        }
    }
    let (peak, now) = memory_mib();
    println!("  memory: peak {peak:.0} MiB, resident now {now:.0} MiB");
    0
}
