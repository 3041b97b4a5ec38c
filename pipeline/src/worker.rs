//! Running a shard in another process: the `tampkit-worker` protocol.
//!
//! The executor writes a [`WorkerTask`] (JSON) next to the stage's staging directory and
//! spawns `tampkit-worker shard TASK.json`. The worker opens the store, loads the input
//! artifacts by key, runs the shard with [`crate::exec::run_shard`] (the in-process code path)
//! and commits it; its exit status says whether it did. Stages that link libtorch always run
//! this way, so the `tampkit` binary itself never loads libtorch; a cluster backend would
//! submit the same command as a job.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde::{Deserialize, Serialize};

use crate::exec::worker_task;
use crate::plan::PlannedStage;
use crate::stage::{CancelFlag, Inputs, Registry, ShardSpec, StageConfig};
use crate::store::{Lookup, ShardRecord, Store};

/// Name of the worker binary.
pub const WORKER_BIN: &str = "tampkit-worker";

/// Everything a worker needs to run one shard.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WorkerTask {
    pub store: PathBuf,
    pub stage: String,
    pub version: u32,
    pub key: String,
    pub config: StageConfig,
    /// Input artifact name → (producing stage, key, version).
    pub inputs: BTreeMap<String, (String, String, u32)>,
    pub shard: ShardSpec,
    pub staging_dir: PathBuf,
    /// How long to wait for an input artifact that is not committed yet (seconds): a cluster
    /// job released by its dependency can start before the submitting process has assembled
    /// the upstream artifact from the shards its jobs committed.
    #[serde(default)]
    pub input_wait_s: u64,
}

/// Where the worker binary is: `$TAMPKIT_WORKER`, else beside the running executable.
pub fn locate_worker(explicit: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("TAMPKIT_WORKER") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe()
        .map_err(|e| format!("cannot locate the running executable: {e}"))?;
    let dir = exe
        .parent()
        .ok_or("the running executable has no directory")?;
    // Test binaries live in target/<profile>/deps; the worker one level up.
    for d in [dir, dir.parent().unwrap_or(dir)] {
        let p = d.join(WORKER_BIN);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(format!(
        "{WORKER_BIN} not found beside {} (build it with `make build`, or set TAMPKIT_WORKER)",
        exe.display()
    ))
}

/// Writes `task` as the task file of its shard in `staging_dir` (`.task-<shard>.json`).
pub fn write_task(staging_dir: &Path, task: &WorkerTask) -> Result<PathBuf, String> {
    let path = staging_dir.join(format!(".task-{}.json", task.shard.id));
    crate::store::write_json_atomic(&path, task).map_err(|e| e.to_string())?;
    Ok(path)
}

/// Where a worker commits shard `id`'s record (`shard-<id>/shard.json`).
pub fn record_path(staging_dir: &Path, id: &str) -> PathBuf {
    crate::store::Staging::shard_dir(staging_dir, id).join("shard.json")
}

/// The record a worker committed for shard `id`.
pub fn committed_record(staging_dir: &Path, id: &str) -> Result<ShardRecord, String> {
    let path = record_path(staging_dir, id);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// How many of a worker's last stderr lines (less progress) are kept for its error.
const KEPT_LINES: usize = 400;

/// What a failed worker said, from its stderr's last lines (less progress): its last `error:`
/// line, panic (with the panic's message, the line after it) or libtorch abort (`terminate
/// called …` with its `what():`), else its last line. A C++ exception from libtorch ends in a
/// backtrace whose last frame says nothing.
pub fn worker_error(lines: &[String]) -> String {
    let lines: Vec<&str> = lines
        .iter()
        .map(|l| l.trim())
        .filter(|l| !l.is_empty())
        .collect();
    let trace = |l: &str| {
        l.starts_with("stack backtrace:") || l.starts_with("note: ") || l.starts_with("frame #")
    };
    let next = |i: usize| lines.get(i + 1).filter(|l| !trace(l));
    let said = lines.iter().enumerate().rev().find_map(|(i, l)| {
        if l.starts_with("error:") {
            Some(l.to_string())
        } else if (l.starts_with("thread '") && l.contains("panicked at"))
            || l.starts_with("terminate called")
        {
            Some(match next(i) {
                Some(msg) => format!("{l} {msg}"),
                None => l.to_string(),
            })
        } else {
            None
        }
    });
    said.or_else(|| lines.last().map(|l| l.to_string()))
        .unwrap_or_default()
}

/// Runs one shard in a worker process and returns its committed record.
pub fn run_in_worker(
    store: &Store,
    plan: &crate::plan::Plan,
    p: &PlannedStage,
    shard: &ShardSpec,
    staging_dir: &Path,
    worker_exe: Option<&Path>,
    report: &(dyn Fn(u64, &str) + Sync),
) -> Result<ShardRecord, String> {
    let exe = locate_worker(worker_exe)?;
    let task_path = write_task(
        staging_dir,
        &worker_task(store, plan, p, shard, staging_dir),
    )?;
    let child = Command::new(&exe)
        .arg("shard")
        .arg(&task_path)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", exe.display()));
    let status = child.and_then(|mut child| {
        // The worker's progress lines go to `report`; the rest is kept for the error.
        let mut kept = std::collections::VecDeque::new();
        if let Some(stderr) = child.stderr.take() {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                match parse_progress(&line) {
                    Some((items, note)) => report(items, note),
                    None => {
                        if kept.len() == KEPT_LINES {
                            kept.pop_front();
                        }
                        kept.push_back(line);
                    }
                }
            }
        }
        let last = worker_error(kept.make_contiguous());
        child
            .wait()
            .map(|status| (status, last))
            .map_err(|e| format!("waiting for {}: {e}", exe.display()))
    });
    let _ = std::fs::remove_file(&task_path);
    let (status, last) = status?;
    if !status.success() {
        return Err(format!("{WORKER_BIN} exited with {status}: {last}"));
    }
    committed_record(staging_dir, &shard.id)
}

/// A progress line of the worker protocol: `tampkit-progress <items> <note>`.
const PROGRESS_PREFIX: &str = "tampkit-progress ";

fn parse_progress(line: &str) -> Option<(u64, &str)> {
    let rest = line.strip_prefix(PROGRESS_PREFIX)?;
    let (items, note) = rest.split_once(' ').unwrap_or((rest, ""));
    Some((items.parse().ok()?, note))
}

/// The worker side of [`crate::stage::ShardCtx::progress`]: one protocol line on stderr,
/// which [`run_in_worker`] hands to the run's progress display.
pub fn report_progress(items: u64, note: &str) {
    let note = note.replace('\n', " ");
    eprintln!("{PROGRESS_PREFIX}{items} {note}");
}

/// The worker side: reads a task file and runs its shard. Returns a message on failure.
pub fn serve_task(registry: &Registry, task_path: &Path) -> Result<ShardRecord, String> {
    let text =
        std::fs::read_to_string(task_path).map_err(|e| format!("{}: {e}", task_path.display()))?;
    let task: WorkerTask =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", task_path.display()))?;
    let stage = registry
        .get(&task.stage)
        .ok_or_else(|| format!("this worker has no stage `{}`", task.stage))?;
    if stage.version() != task.version {
        return Err(format!(
            "stage {} is version {} here, the task wants {}",
            task.stage,
            stage.version(),
            task.version
        ));
    }
    let store = Store::at(&task.store);
    let mut inputs = Inputs::default();
    let t0 = std::time::Instant::now();
    for (artifact, (stage_name, key, version)) in &task.inputs {
        let lookup = loop {
            match store.lookup(stage_name, key, *version) {
                Lookup::Missing if t0.elapsed().as_secs() < task.input_wait_s => {
                    std::thread::sleep(std::time::Duration::from_millis(250));
                }
                other => break other,
            }
        };
        match lookup {
            Lookup::Complete(a) => {
                inputs.artifacts.insert(artifact.clone(), a);
            }
            Lookup::Missing if task.input_wait_s > 0 => {
                return Err(format!(
                    "input {artifact} ({stage_name}/{key}) is not in the store {} s after this job started: the submitting `tampkit run` assembles it when its jobs have ended; is that process still running?",
                    task.input_wait_s
                ));
            }
            Lookup::Missing => {
                return Err(format!(
                    "input {artifact} ({stage_name}/{key}) is not in the store"
                ));
            }
            Lookup::Corrupt(why) => {
                return Err(format!(
                    "input {artifact} ({stage_name}/{key}) is corrupt: {why}"
                ));
            }
        }
    }
    let cancel = CancelFlag::default();
    crate::exec::run_shard(
        stage.as_ref(),
        &task.key,
        &task.config,
        &inputs,
        &task.shard,
        &task.staging_dir,
        &crate::exec::Signals {
            cancel: &cancel,
            report: &report_progress,
        },
    )
    .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::worker_error;

    /// Claimed: a failed worker's error is its `error:` line or its panic with the message,
    /// not the backtrace after it, and its last line where it said neither.
    #[test]
    fn a_workers_error_is_what_it_said_not_its_backtrace() {
        let lines = |t: &str| t.lines().map(String::from).collect::<Vec<_>>();
        let torch = "error: input train: x.safetensors: Internal torch error: a.bias: size 64 against 8\nException raised from infer_size_impl (most recent call first):\nframe #0: c10::Error::Error + 0x9\n\nframe #28: <unknown function> + 0x901321";
        assert_eq!(
            worker_error(&lines(torch)),
            "error: input train: x.safetensors: Internal torch error: a.bias: size 64 against 8"
        );
        let panic = "some log\nthread 'main' panicked at src/a.rs:3:5:\nindex out of bounds\nstack backtrace:\n   0: rust_begin_unwind";
        assert_eq!(
            worker_error(&lines(panic)),
            "thread 'main' panicked at src/a.rs:3:5: index out of bounds"
        );
        let abort = "terminate called after throwing an instance of 'c10::Error'\n  what():  shape mismatch\nException raised from f (most recent call first):\nframe #0: c10::Error + 0x9";
        assert_eq!(
            worker_error(&lines(abort)),
            "terminate called after throwing an instance of 'c10::Error' what():  shape mismatch"
        );
        let silent =
            "thread 'main' panicked at src/a.rs:3:5:\nstack backtrace:\n   0: rust_begin_unwind";
        assert_eq!(
            worker_error(&lines(silent)),
            "thread 'main' panicked at src/a.rs:3:5:"
        );
        assert_eq!(worker_error(&lines("one\ntwo\n\n")), "two");
        assert_eq!(worker_error(&[]), "");
    }
}
