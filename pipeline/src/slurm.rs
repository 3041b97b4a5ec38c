//! The Slurm backend (DESIGN.md §12): a stage's uncommitted shards become one job array,
//! each element running `tampkit-worker shard TASK.json`, the same worker and task file as a
//! local worker process, on a store every node mounts at the same path. A stage is submitted
//! as soon as the inputs its shard list reads ([`crate::Stage::shard_inputs`]) are complete,
//! with `--dependency=afterok` on the arrays of its other inputs; the submitting process
//! watches the arrays and assembles each artifact from the shards its jobs committed (a job
//! released early waits for that), so a rerun after a failure submits only the shards that
//! are missing.
//!
//! Client commands (`sbatch`, `scontrol`, `scancel`, `squeue`) come from PATH and read the
//! cluster's `SLURM_CONF` like any other client.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::exec::worker_task;
use crate::plan::{Plan, PlannedStage};
use crate::stage::{CancelFlag, ShardSpec};
use crate::store::{ShardRecord, Store};
use crate::worker::{committed_record, locate_worker, record_path};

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

/// Where job `job` (`<array>_<element>`) writes its output.
pub fn log_path(staging_dir: &Path, job: &str) -> PathBuf {
    staging_dir.join(format!(".slurm-{job}.log"))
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

/// One submitted job array: a stage's outstanding shards, element `i` running `shards[i]`.
#[derive(Debug, Clone)]
pub struct Array {
    pub id: String,
    pub shards: Vec<String>,
    pub staging_dir: PathBuf,
}

impl Array {
    /// The job id of element `i` as Slurm prints it (`<array>_<i>`).
    pub fn element(&self, i: usize) -> String {
        format!("{}_{i}", self.id)
    }
    fn log(&self, i: usize) -> PathBuf {
        log_path(&self.staging_dir, &self.element(i))
    }
}

/// Submits the shards of `p` (all uncommitted, at least one) as one job array of
/// `tampkit-worker shard TASK.json`, at most `throttle` elements running at once, held until
/// every job array in `after` has completed (`--dependency=afterok`, and killed by Slurm if
/// one of them fails: `--kill-on-invalid-dep=yes`). Task `i` is `<staging>/.array/<i>.json`.
#[allow(clippy::too_many_arguments)]
pub fn submit_array(
    store: &Store,
    plan: &Plan,
    p: &PlannedStage,
    shards: &[ShardSpec],
    staging_dir: &Path,
    after: &[String],
    throttle: usize,
    worker_exe: Option<&Path>,
    opts: &SlurmOptions,
) -> Result<Array, String> {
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
    let dir = staging_dir.join(".array");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    for (i, shard) in shards.iter().enumerate() {
        let mut task = worker_task(store, plan, p, shard, &staging_dir);
        task.store = abs(&task.store);
        if !after.is_empty() {
            task.input_wait_s = INPUT_WAIT_S;
        }
        crate::store::write_json_atomic(&dir.join(format!("{i}.json")), &task)
            .map_err(|e| e.to_string())?;
    }
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable")
        .arg(format!("--job-name={}", job_name(p.name(), &p.key)))
        .arg(format!(
            "--array=0-{}%{}",
            shards.len() - 1,
            throttle.max(1)
        ))
        .arg(format!(
            "--output={}",
            log_path(&staging_dir, "%A_%a").display()
        ))
        .arg(format!("--chdir={}", cwd.display()))
        .arg("--ntasks=1");
    if !after.is_empty() {
        cmd.arg(format!("--dependency=afterok:{}", after.join(":")))
            .arg("--kill-on-invalid-dep=yes");
    }
    if let Some(part) = &opts.partition {
        cmd.arg(format!("--partition={part}"));
    }
    if let Some(gres) = gpu_request(&p.config) {
        cmd.arg(gres);
    }
    cmd.args(&opts.extra);
    cmd.arg(format!(
        "--wrap=exec {} shard {}/\"$SLURM_ARRAY_TASK_ID\".json",
        quote(&exe),
        quote(&dir)
    ));
    let out = run_client(&mut cmd, "sbatch")?;
    let id = out.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        return Err(format!("sbatch printed no job id: {out}"));
    }
    Ok(Array {
        id,
        shards: shards.iter().map(|s| s.id.clone()).collect(),
        staging_dir,
    })
}

/// The `sbatch` option a stage's jobs need for a GPU: `--gres=gpu:1` when its `device`
/// setting is `cuda`, none otherwise (and for stages without a `device`).
fn gpu_request(config: &crate::stage::StageConfig) -> Option<&'static str> {
    match config.values.get("device") {
        Some(crate::config::Value::Str(d)) if d == "cuda" => Some("--gres=gpu:1"),
        _ => None,
    }
}

/// How long a job released by its dependencies waits for the submitting process to assemble
/// the upstream artifacts (seconds).
const INPUT_WAIT_S: u64 = 600;

/// The states of an array's elements from `squeue` (index → (state, reason)); finished
/// elements stay listed for the controller's MinJobAge.
fn element_states(id: &str) -> Result<BTreeMap<usize, (String, String)>, String> {
    let text = run_client(
        Command::new("squeue").args(["-h", "-r", "-t", "all", "-j", id, "-o", "%K|%T|%r"]),
        &format!("squeue -j {id}"),
    )?;
    Ok(text
        .lines()
        .filter_map(|l| {
            let mut f = l.trim().split('|');
            let index = f.next()?.parse().ok()?;
            let state = f.next()?.to_string();
            let reason = f.next().unwrap_or("").to_string();
            Some((index, (state, reason)))
        })
        .collect())
}

/// Told of one ended element: its shard, its job id, and its record or why there is none.
pub type ElementDone<'a> = dyn FnMut(&str, String, Result<ShardRecord, String>) + 'a;

/// Waits for every element of `array`, telling `done` each one's shard, job id and the
/// record its worker committed (or why there is none) as it ends. Cancels the array when
/// `cancel` is set; the cancelled elements then end with "cancelled".
pub fn watch_array(array: &Array, cancel: &CancelFlag, done: &mut ElementDone<'_>) {
    let mut open: Vec<usize> = (0..array.shards.len()).collect();
    let mut cancelled = false;
    let mut misses = 0;
    while !open.is_empty() {
        if cancel.is_cancelled() && !cancelled {
            cancelled = true;
            let _ = Command::new("scancel").arg(&array.id).output();
        }
        let states = match element_states(&array.id) {
            Ok(s) => s,
            Err(e) => {
                misses += 1;
                if misses >= 20 {
                    for i in open.drain(..) {
                        done(&array.shards[i], array.element(i), Err(e.clone()));
                    }
                }
                std::thread::sleep(Duration::from_millis(500));
                continue;
            }
        };
        misses = 0;
        open.retain(|&i| {
            let state = states.get(&i);
            let finished = match state {
                Some((s, _)) => FINISHED.iter().any(|f| s.starts_with(f)),
                // Purged from the controller: it ended long enough ago.
                None => true,
            };
            if !finished {
                return true;
            }
            let (state, reason) = state
                .cloned()
                .unwrap_or_else(|| ("ENDED".into(), String::new()));
            let shard = &array.shards[i];
            let result = if cancelled {
                Err("cancelled".to_string())
            } else if state == "COMPLETED" || record_path(&array.staging_dir, shard).exists() {
                committed_record(&array.staging_dir, shard)
            } else {
                Err(element_failure(array, i, &state, &reason))
            };
            if result.is_ok() {
                let _ = std::fs::remove_file(array.log(i));
            }
            done(shard, array.element(i), result);
            false
        });
        if !open.is_empty() {
            std::thread::sleep(Duration::from_millis(250));
        }
    }
    let _ = std::fs::remove_dir_all(array.staging_dir.join(".array"));
}

/// Why element `i` left no record: its state, exit code and the last line of its log.
fn element_failure(array: &Array, i: usize, state: &str, reason: &str) -> String {
    let job = array.element(i);
    let exit = job_exit(&job).unwrap_or_default();
    let log = array.log(i);
    let last = std::fs::read_to_string(&log)
        .ok()
        .and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_string)
        })
        .unwrap_or_default();
    let reason = if reason.is_empty() || reason == "None" {
        String::new()
    } else {
        format!(", {reason}")
    };
    format!(
        "Slurm job {job} ended {state} (exit {exit}{reason}): {last} (log: {})",
        log.display()
    )
}

/// The exit code of a job (`scontrol show job`), while the controller still holds it.
fn job_exit(id: &str) -> Option<String> {
    let text = run_client(
        Command::new("scontrol").args(["show", "job", "-o", id]),
        &format!("scontrol show job {id}"),
    )
    .ok()?;
    text.split_whitespace()
        .find_map(|f| f.strip_prefix("ExitCode="))
        .map(str::to_string)
}

/// Jobs of a stage (by job name) that the queue still holds: (id, state) pairs.
pub fn queued(stage: &str, key: &str) -> Result<Vec<(String, String)>, String> {
    let text = run_client(
        Command::new("squeue").args(["-h", "-r", "-n", &job_name(stage, key), "-o", "%i %T"]),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Value;
    use crate::stage::StageConfig;

    fn with_device(device: Option<&str>) -> StageConfig {
        StageConfig {
            stage: "train".into(),
            values: device
                .map(|d| ("device".to_string(), Value::Str(d.into())))
                .into_iter()
                .collect(),
            seed: 0,
        }
    }

    #[test]
    fn only_a_cuda_stage_asks_for_a_gpu() {
        assert_eq!(
            gpu_request(&with_device(Some("cuda"))),
            Some("--gres=gpu:1")
        );
        assert_eq!(gpu_request(&with_device(Some("cpu"))), None);
        assert_eq!(gpu_request(&with_device(None)), None);
    }
}
