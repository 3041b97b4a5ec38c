//! The Slurm backend (DESIGN.md §12): every shard becomes a batch job running
//! `tampkit-worker shard TASK.json`, the same worker and task file as a local worker process,
//! on a store every node mounts at the same path. The submitting process schedules as it
//! does locally (a stage's shards are submitted once its inputs are complete, at most `-j`
//! jobs in flight) and assembles each artifact from the shards the jobs committed, so a
//! rerun after a failure submits only the shards that are missing.
//!
//! Client commands (`sbatch`, `scontrol`, `scancel`, `squeue`) come from PATH and read the
//! cluster's `SLURM_CONF` like any other client.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::exec::worker_task;
use crate::plan::PlannedStage;
use crate::stage::{CancelFlag, Inputs, ShardSpec};
use crate::store::{ShardRecord, Store};
use crate::worker::{committed_record, locate_worker, record_path, write_task};

/// How jobs are submitted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlurmOptions {
    /// `--partition`; the cluster's default when None.
    pub partition: Option<String>,
    /// More `sbatch` options, each passed as one argument (`--time=10`, `--mem=4G`, …).
    pub extra: Vec<String>,
}

/// The job name of a shard: `tampkit-<stage>-<key>`, so that `squeue` finds a stage's jobs.
pub fn job_name(stage: &str, key: &str) -> String {
    format!("tampkit-{stage}-{key}")
}

/// Where a shard's job writes its output.
pub fn log_path(staging_dir: &Path, shard: &str) -> PathBuf {
    staging_dir.join(format!(".slurm-{shard}.log"))
}

fn quote(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', "'\\''"))
}

fn run_client(cmd: &mut Command, what: &str) -> Result<String, String> {
    let out = cmd
        .output()
        .map_err(|e| format!("{what}: cannot run it ({e}); is the Slurm client installed?"))?;
    if !out.status.success() {
        return Err(format!(
            "{what} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The state of a job from `scontrol show job` (`PENDING`, `RUNNING`, `COMPLETED`,
/// `FAILED`, `CANCELLED`, …), and its exit code.
fn job_state(id: &str) -> Result<(String, String), String> {
    let text = run_client(
        Command::new("scontrol").args(["show", "job", "-o", id]),
        &format!("scontrol show job {id}"),
    )?;
    let field = |k: &str| {
        text.split_whitespace()
            .find_map(|f| f.strip_prefix(k))
            .unwrap_or("")
            .to_string()
    };
    Ok((field("JobState="), field("ExitCode=")))
}

const FINISHED: [&str; 8] = [
    "COMPLETED",
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "NODE_FAIL",
    "OUT_OF_MEMORY",
    "BOOT_FAIL",
    "DEADLINE",
];

/// Submits shard `shard` of `p` as a job, waits for it (cancelling it when `cancel` is set)
/// and returns the record the worker committed. `on_submit` is told the job id.
#[allow(clippy::too_many_arguments)]
pub fn run_in_slurm(
    store: &Store,
    p: &PlannedStage,
    inputs: &Inputs,
    shard: &ShardSpec,
    staging_dir: &Path,
    worker_exe: Option<&Path>,
    opts: &SlurmOptions,
    cancel: &CancelFlag,
    on_submit: &(dyn Fn(&str) + Sync),
) -> Result<ShardRecord, String> {
    let cwd = std::env::current_dir().map_err(|e| format!("the working directory: {e}"))?;
    let abs = |q: &Path| {
        if q.is_absolute() {
            q.to_path_buf()
        } else {
            cwd.join(q)
        }
    };
    let exe = abs(&locate_worker(worker_exe)?);
    let staging_dir = abs(staging_dir);
    let mut task = worker_task(store, p, inputs, shard, &staging_dir);
    task.store = abs(&task.store);
    let task_path = write_task(&staging_dir, &task)?;
    let log = log_path(&staging_dir, &shard.id);
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable")
        .arg(format!("--job-name={}", job_name(p.name(), &p.key)))
        .arg(format!("--output={}", log.display()))
        .arg(format!("--chdir={}", cwd.display()))
        .arg("--ntasks=1");
    if let Some(part) = &opts.partition {
        cmd.arg(format!("--partition={part}"));
    }
    if p.config
        .values
        .get("device")
        .is_some_and(|v| v.to_string() == "\"cuda\"")
    {
        cmd.arg("--gres=gpu:1");
    }
    cmd.args(&opts.extra);
    cmd.arg(format!(
        "--wrap=exec {} shard {}",
        quote(&exe),
        quote(&task_path)
    ));
    let out = run_client(&mut cmd, "sbatch")?;
    let id = out.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        return Err(format!("sbatch printed no job id: {out}"));
    }
    on_submit(&id);
    let mut cancelled = false;
    let (state, exit) = loop {
        if cancel.is_cancelled() && !cancelled {
            cancelled = true;
            let _ = Command::new("scancel").arg(&id).output();
        }
        let (state, exit) = job_state(&id)?;
        if FINISHED.iter().any(|s| state.starts_with(s)) {
            break (state, exit);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let _ = std::fs::remove_file(&task_path);
    if cancelled {
        return Err("cancelled".into());
    }
    if state != "COMPLETED" || !record_path(&staging_dir, &shard.id).exists() {
        let last = std::fs::read_to_string(&log)
            .ok()
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .map(str::to_string)
            })
            .unwrap_or_default();
        return Err(format!(
            "Slurm job {id} ended {state} (exit {exit}): {last} (log: {})",
            log.display()
        ));
    }
    let _ = std::fs::remove_file(&log);
    committed_record(&staging_dir, &shard.id)
}

/// Jobs of a stage (by job name) that the queue still holds: (id, state) pairs.
pub fn queued(stage: &str, key: &str) -> Result<Vec<(String, String)>, String> {
    let text = run_client(
        Command::new("squeue").args(["-h", "-n", &job_name(stage, key), "-o", "%i %T"]),
        "squeue",
    )?;
    Ok(text
        .lines()
        .filter_map(|l| {
            let (id, state) = l.trim().split_once(' ')?;
            Some((id.to_string(), state.to_string()))
        })
        .collect())
}
