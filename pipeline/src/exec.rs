//! The local executor: runs a plan's stages and shards on `-j N` threads.
//!
//! The calling thread owns the schedule: it activates a stage once its inputs are complete
//! (cached ones are skipped), queues the shards not yet committed, collects results and
//! finalizes a stage when its last shard is in. Pool threads run shards, in process or, for
//! stages that need it, in a `tampkit-worker` child process (see [`crate::worker`]). Shard
//! outputs depend only on (config, inputs, shard), so results do not depend on N.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::plan::{Plan, PlannedStage};
use crate::progress::Progress;
use crate::stage::{CancelFlag, Inputs, ShardCtx, ShardSpec, Stage, StageConfig, StageError};
use crate::store::{
    Artifact, Lookup, MANIFEST_FORMAT, Manifest, ShardRecord, Staging, Store, Timings,
};
use crate::time::utc_now;
use crate::worker::{self, WorkerTask};

/// Options of one run that do not enter any cache key.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub jobs: usize,
    /// Stages to recompute (with everything downstream of them).
    pub force: Vec<String>,
    /// (stage, key) pairs already recomputed under `force` by an earlier point of the same
    /// sweep: cached for the later points, not recomputed again.
    pub forced_done: Vec<(String, String)>,
    /// Stages to run in worker processes even if they could run in process.
    pub isolate: Vec<String>,
    /// The worker binary; default: `tampkit-worker` beside the current executable.
    pub worker_exe: Option<PathBuf>,
    pub project_version: String,
    /// Run every shard as a Slurm job (the worker's command) instead of here.
    pub slurm: Option<crate::slurm::SlurmOptions>,
}

/// How one stage of a run ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Cached,
    Ran,
    Failed,
    Cancelled,
    /// Not run because an upstream stage failed or the run was cancelled.
    Skipped,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StageReport {
    pub stage: String,
    pub key: String,
    pub outcome: Outcome,
    pub wall_secs: f64,
    pub shards_total: usize,
    pub shards_run: usize,
    pub shards_resumed: usize,
    pub rows: BTreeMap<String, u64>,
    /// Set if the cached artifact was corrupt and recomputed.
    pub recovered: Option<String>,
    pub error: Option<String>,
    /// Slurm job ids of the shards this run submitted (the Slurm backend).
    #[serde(default)]
    pub jobs: Vec<String>,
}

// A stage's state lives in one Vec entry per stage; boxing the artifact would buy nothing.
#[allow(clippy::large_enum_variant)]
enum State {
    Pending,
    Running(Box<Active>),
    Done(Artifact),
    Finished,
}

struct Active {
    /// Held until the stage is finished (see [`crate::store::StageLock`]).
    _lock: crate::store::StageLock,
    staging: Staging,
    order: Vec<String>,
    outstanding: usize,
    started: Instant,
    started_at: String,
    inputs: Arc<Inputs>,
    shards_run: usize,
    failed: Option<String>,
    /// The job array of its shards (the Slurm backend), which dependents wait on.
    array: Option<String>,
}

struct Task {
    stage: usize,
    planned: Arc<PlannedStage>,
    inputs: Arc<Inputs>,
    shard: ShardSpec,
    staging_dir: PathBuf,
    in_worker: bool,
}

struct TaskResult {
    stage: usize,
    shard: String,
    result: Result<ShardRecord, String>,
    /// Items the shard already reported while it ran ([`ShardCtx::progress`]).
    reported: u64,
    /// The Slurm job that ran it.
    job: Option<String>,
}

/// Runs every stage of `plan`; never panics on a stage's failure, which is reported.
pub fn execute(
    plan: &Plan,
    store: &Store,
    opts: &RunOptions,
    cancel: &CancelFlag,
    progress: &dyn Progress,
) -> Vec<StageReport> {
    let n = plan.stages.len();
    let mut forced = vec![false; n];
    for f in &opts.force {
        for i in plan.downstream_of(f).unwrap_or_default() {
            let p = &plan.stages[i];
            forced[i] = !opts
                .forced_done
                .iter()
                .any(|(s, k)| s == p.name() && *k == p.key);
        }
    }
    let planned: Vec<Arc<PlannedStage>> = plan.stages.iter().cloned().map(Arc::new).collect();
    let mut states: Vec<State> = (0..n).map(|_| State::Pending).collect();
    let mut reports: Vec<StageReport> = plan
        .stages
        .iter()
        .map(|p| StageReport {
            stage: p.name().into(),
            key: p.key.clone(),
            outcome: Outcome::Skipped,
            wall_secs: 0.0,
            shards_total: 0,
            shards_run: 0,
            shards_resumed: 0,
            rows: BTreeMap::new(),
            recovered: None,
            error: None,
            jobs: Vec::new(),
        })
        .collect();

    let jobs = opts.jobs.max(1);
    let queue: Arc<Mutex<VecDeque<Task>>> = Arc::new(Mutex::new(VecDeque::new()));
    let (tx_work, rx_work) = mpsc::channel::<()>();
    let rx_work = Arc::new(Mutex::new(rx_work));
    let (tx_done, rx_done) = mpsc::channel::<TaskResult>();
    let worker_exe = opts.worker_exe.clone();

    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let queue = queue.clone();
            let rx_work = rx_work.clone();
            let tx_done = tx_done.clone();
            let store = store.clone();
            let worker_exe = worker_exe.clone();
            scope.spawn(move || {
                loop {
                    // One token per queued task; a closed channel ends the thread.
                    let token = rx_work.lock().map(|rx| rx.recv());
                    if !matches!(token, Ok(Ok(()))) {
                        return;
                    }
                    let Some(task) = queue.lock().ok().and_then(|mut q| q.pop_front()) else {
                        continue;
                    };
                    // A panicking stage must not take its pool thread (and the result the
                    // scheduler waits for) with it: it becomes a failed shard.
                    let name = task.planned.name();
                    let reported = std::sync::atomic::AtomicU64::new(0);
                    let report = |items: u64, note: &str| {
                        reported.fetch_add(items, std::sync::atomic::Ordering::Relaxed);
                        if items > 0 {
                            progress.shard_done(name, items);
                        }
                        if !note.is_empty() {
                            progress.shard_note(name, note);
                        }
                    };
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        if cancel.is_cancelled() {
                            Err("cancelled".to_string())
                        } else if task.in_worker {
                            worker::run_in_worker(
                                &store,
                                plan,
                                &task.planned,
                                &task.shard,
                                &task.staging_dir,
                                worker_exe.as_deref(),
                                &report,
                            )
                        } else {
                            let p = &task.planned;
                            run_shard(
                                p.stage.as_ref(),
                                &p.key,
                                &p.config,
                                &task.inputs,
                                &task.shard,
                                &task.staging_dir,
                                &Signals {
                                    cancel,
                                    report: &report,
                                },
                            )
                            .map_err(|e| e.to_string())
                        }
                    }))
                    .unwrap_or_else(|panic| {
                        let what = panic
                            .downcast_ref::<&str>()
                            .map(|s| s.to_string())
                            .or_else(|| panic.downcast_ref::<String>().cloned());
                        Err(format!(
                            "panicked: {}",
                            what.unwrap_or_else(|| "(no message)".into())
                        ))
                    });
                    let _ = tx_done.send(TaskResult {
                        stage: task.stage,
                        shard: task.shard.id.clone(),
                        result,
                        reported: reported.load(std::sync::atomic::Ordering::Relaxed),
                        job: None,
                    });
                }
            });
        }
        // The Slurm backend's array watchers report through this one.
        let tx_arrays = tx_done.clone();
        drop(tx_done);

        let mut in_flight = 0usize;
        loop {
            // Activate every pending stage whose inputs are all done.
            for i in 0..n {
                if !matches!(states[i], State::Pending) {
                    continue;
                }
                let deps: Vec<usize> = planned[i].inputs.values().copied().collect();
                if deps
                    .iter()
                    .any(|d| upstream_failed(&states[*d], &reports[*d]))
                {
                    states[i] = State::Finished; // upstream failed: stays Skipped
                    continue;
                }
                // Locally a stage starts once its inputs are complete. On Slurm it is submitted
                // once those its shard list reads are, and its jobs wait on the arrays of the
                // rest (`after`).
                let done = |d: &usize| matches!(states[*d], State::Done(_));
                let after: Vec<String> = deps
                    .iter()
                    .filter_map(|d| match &states[*d] {
                        State::Running(a) => a.array.clone(),
                        _ => None,
                    })
                    .collect();
                let ready = deps.iter().all(done)
                    || (opts.slurm.is_some()
                        && deps.iter().all(|d| {
                            done(d) || matches!(&states[*d], State::Running(a) if a.array.is_some())
                        })
                        && planned[i]
                            .stage
                            .shard_inputs()
                            .iter()
                            .all(|a| planned[i].inputs.get(*a).is_some_and(done)));
                if !ready {
                    continue;
                }
                if cancel.is_cancelled() {
                    states[i] = State::Finished;
                    continue;
                }
                let inputs = Inputs {
                    artifacts: planned[i]
                        .inputs
                        .iter()
                        .filter_map(|(a, d)| match &states[*d] {
                            State::Done(art) => Some((a.clone(), art.clone())),
                            _ => None,
                        })
                        .collect(),
                };
                let (state, shards) = activate(
                    &planned[i],
                    store,
                    inputs,
                    forced[i],
                    progress,
                    &mut reports[i],
                );
                states[i] = state;
                if let State::Running(active) = &mut states[i] {
                    let tasks = queued_tasks(i, &planned[i], active, shards, opts);
                    let k = tasks.len();
                    if let Some(sl) = opts.slurm.as_ref().filter(|_| k > 0) {
                        let shards: Vec<ShardSpec> = tasks.into_iter().map(|t| t.shard).collect();
                        match crate::slurm::submit_array(
                            store,
                            plan,
                            &planned[i],
                            &shards,
                            &active.staging.dir,
                            &after,
                            jobs,
                            worker_exe.as_deref(),
                            sl,
                        ) {
                            Ok(array) => {
                                progress.shard_note(
                                    planned[i].name(),
                                    &format!("Slurm job array {}", array.id),
                                );
                                active.array = Some(array.id.clone());
                                let tx = tx_arrays.clone();
                                scope.spawn(move || {
                                    crate::slurm::watch_array(
                                        &array,
                                        cancel,
                                        &mut |shard, job, result| {
                                            let _ = tx.send(TaskResult {
                                                stage: i,
                                                shard: shard.to_string(),
                                                result,
                                                reported: 0,
                                                job: Some(job),
                                            });
                                        },
                                    )
                                });
                                in_flight += k;
                            }
                            Err(e) => {
                                active.outstanding = 0;
                                active.failed = Some(format!("submitting its jobs: {e}"));
                            }
                        }
                    } else {
                        if let Ok(mut q) = queue.lock() {
                            q.extend(tasks);
                        }
                        for _ in 0..k {
                            let _ = tx_work.send(());
                        }
                        in_flight += k;
                    }
                }
                // A stage with nothing left to run (all resumed) finalizes at once.
                if let State::Running(active) = &states[i]
                    && active.outstanding == 0
                {
                    let s = std::mem::replace(&mut states[i], State::Finished);
                    states[i] =
                        finish(&planned[i], plan, store, s, opts, progress, &mut reports[i]);
                }
            }
            if in_flight == 0 {
                break;
            }
            let Ok(done) = rx_done.recv() else { break };
            in_flight -= 1;
            let i = done.stage;
            reports[i].jobs.extend(done.job.clone());
            if let State::Running(active) = &mut states[i] {
                active.outstanding -= 1;
                match done.result {
                    Ok(rec) => {
                        progress
                            .shard_done(planned[i].name(), rec.items.saturating_sub(done.reported));
                        active.shards_run += 1;
                        active.staging.committed.insert(rec.id.clone(), rec);
                    }
                    Err(e) => {
                        if active.failed.is_none() {
                            active.failed = Some(format!("shard {}: {e}", done.shard));
                        }
                    }
                }
                if active.outstanding == 0 {
                    let s = std::mem::replace(&mut states[i], State::Finished);
                    // Submitted before an input that then failed (or is failing: Slurm
                    // kills the jobs that depend on a failed one): its jobs never ran.
                    let failed_input = planned[i]
                        .inputs
                        .iter()
                        .find(|(_, d)| !matches!(states[**d], State::Done(_)));
                    states[i] = match failed_input {
                        Some((a, _)) => {
                            progress.stage_finished(planned[i].name(), false);
                            reports[i].error =
                                Some(format!("not run: its input `{a}` did not complete"));
                            State::Finished
                        }
                        None => {
                            finish(&planned[i], plan, store, s, opts, progress, &mut reports[i])
                        }
                    };
                    if !matches!(states[i], State::Done(_)) {
                        cancel_dependents(i, &planned, &states);
                    }
                }
            }
        }
        drop(tx_work); // ends the pool threads
    });
    // Stages never activated (cancelled or behind a failure) keep their initial `Skipped`.
    reports
}

/// Decides what a ready stage needs: cached (done), or running with these shards.
fn activate(
    p: &PlannedStage,
    store: &Store,
    inputs: Inputs,
    forced: bool,
    progress: &dyn Progress,
    report: &mut StageReport,
) -> (State, Vec<ShardSpec>) {
    let name = p.name();
    // Another run computing this artifact (same stage, same key) finishes first; then it is
    // cached here, or its committed shards are resumed.
    let lock = match store.lock(name, &p.key, &|holder| {
        progress.message(&format!(
            "{name} ({}): waiting for the run that is computing it ({holder})",
            p.key
        ))
    }) {
        Ok(l) => l,
        Err(e) => return (fail(report, e.to_string()), Vec::new()),
    };
    store.sweep_trash(name);
    if !forced {
        match store.lookup(name, &p.key, p.stage.version()) {
            Lookup::Complete(art) => {
                // A kill between the artifact's rename and the staging cleanup leaves the
                // (fully used) staging directory behind; it holds nothing of value.
                let staging = store.staging_dir(name, &p.key);
                if staging.exists() {
                    let _ = std::fs::remove_dir_all(&staging);
                }
                report.outcome = Outcome::Cached;
                report.rows = art.manifest.rows.clone();
                report.shards_total = art.manifest.shards;
                progress.stage_cached(name, &p.key);
                return (State::Done(art), Vec::new());
            }
            Lookup::Corrupt(why) => {
                tracing::warn!(stage = name, key = %p.key, reason = %why, "cached artifact is corrupt; recomputing");
                progress.message(&format!(
                    "warning: {name} ({}) is corrupt: {why}; recomputing",
                    p.key
                ));
                report.recovered = Some(why);
                if let Err(e) = store.discard(name, &p.key) {
                    return (
                        fail(report, format!("cannot remove corrupt artifact: {e}")),
                        Vec::new(),
                    );
                }
            }
            Lookup::Missing => {}
        }
    }
    let fail_now = |report: &mut StageReport, e: String| (fail(report, e), Vec::new());
    let shards = match p.stage.shards(&p.config, &inputs) {
        Ok(s) => s,
        Err(e) => return fail_now(report, e.to_string()),
    };
    let mut ids = std::collections::BTreeSet::new();
    if let Some(dup) = shards.iter().find(|s| !ids.insert(s.id.as_str())) {
        return fail_now(report, format!("stage declared shard `{}` twice", dup.id));
    }
    let staging = match Staging::open(store, name, &p.key, forced) {
        Ok(s) => s,
        Err(e) => return fail_now(report, e.to_string()),
    };
    let resumed: Vec<&ShardSpec> = shards
        .iter()
        .filter(|s| staging.committed.contains_key(&s.id))
        .collect();
    let total_items: u64 = shards.iter().map(|s| s.items).sum();
    let resumed_items: u64 = resumed.iter().map(|s| s.items).sum();
    report.shards_total = shards.len();
    report.shards_resumed = resumed.len();
    progress.stage_started(name, &p.key, total_items, resumed_items, resumed.len());
    let outstanding = shards.len() - resumed.len();
    let order: Vec<String> = shards.iter().map(|s| s.id.clone()).collect();
    let active = Active {
        _lock: lock,
        staging,
        order,
        outstanding,
        started: Instant::now(),
        started_at: utc_now(),
        inputs: Arc::new(inputs),
        shards_run: 0,
        failed: None,
        array: None,
    };
    (State::Running(Box::new(active)), shards)
}

/// The tasks for the shards of an activated stage that are not committed yet.
fn queued_tasks(
    i: usize,
    p: &Arc<PlannedStage>,
    active: &Active,
    shards: Vec<ShardSpec>,
    opts: &RunOptions,
) -> Vec<Task> {
    let in_worker = p.stage.needs_worker() || opts.isolate.iter().any(|s| s == p.name());
    shards
        .into_iter()
        .filter(|s| !active.staging.committed.contains_key(&s.id))
        .map(|shard| Task {
            stage: i,
            planned: p.clone(),
            inputs: active.inputs.clone(),
            shard,
            staging_dir: active.staging.dir.clone(),
            in_worker,
        })
        .collect()
}

/// Whether a stage ended without its artifact (failed, cancelled or skipped).
fn upstream_failed(state: &State, report: &StageReport) -> bool {
    matches!(state, State::Finished) && !matches!(report.outcome, Outcome::Cached | Outcome::Ran)
}

/// Cancels the job arrays of the submitted stages that read stage `i`'s artifact, which will
/// not come (Slurm kills the dependents of a failed job itself, not those of a failed
/// assembly). Their elements then come back as failed and the stages as not run.
fn cancel_dependents(i: usize, planned: &[Arc<PlannedStage>], states: &[State]) {
    for (j, p) in planned.iter().enumerate() {
        if let State::Running(a) = &states[j]
            && let Some(id) = &a.array
            && p.inputs.values().any(|d| *d == i)
        {
            let _ = std::process::Command::new("scancel").arg(id).output();
        }
    }
}

fn fail(report: &mut StageReport, e: String) -> State {
    tracing::error!(stage = %report.stage, error = %e, "stage failed");
    report.outcome = Outcome::Failed;
    report.error = Some(e);
    State::Finished
}

/// Closes a running stage whose shards are all back: fails it or finalizes its artifact.
fn finish(
    p: &PlannedStage,
    plan: &Plan,
    store: &Store,
    state: State,
    opts: &RunOptions,
    progress: &dyn Progress,
    report: &mut StageReport,
) -> State {
    let State::Running(active) = state else {
        return state;
    };
    let active = *active;
    report.shards_run = active.shards_run;
    report.wall_secs = active.started.elapsed().as_secs_f64();
    if let Some(e) = active.failed {
        let cancelled = e.ends_with("cancelled");
        progress.stage_finished(p.name(), false);
        if cancelled {
            report.outcome = Outcome::Cancelled;
            report.error = Some("cancelled; committed shards are kept for the next run".into());
            return State::Finished;
        }
        return fail(report, e);
    }
    let manifest = Manifest {
        format: MANIFEST_FORMAT,
        stage: p.name().into(),
        version: p.stage.version(),
        key: p.key.clone(),
        config: p.config.values.clone(),
        seed: p.stage.uses_seed().then_some(p.config.seed),
        inputs: p.input_keys(plan),
        files: Vec::new(),
        rows: BTreeMap::new(),
        shards: 0,
        timings: Timings {
            started_at: active.started_at.clone(),
            wall_secs: report.wall_secs,
            ..Default::default()
        },
        project_version: opts.project_version.clone(),
    };
    match active.staging.finalize(store, manifest, &active.order) {
        Ok(art) => {
            report.outcome = Outcome::Ran;
            report.rows = art.manifest.rows.clone();
            progress.stage_finished(p.name(), true);
            State::Done(art)
        }
        Err(e) => {
            progress.stage_finished(p.name(), false);
            fail(report, format!("finalizing: {e}"))
        }
    }
}

/// What a running shard listens to and talks to: the run's cancel flag, and where its
/// progress reports go ([`ShardCtx::progress`]).
#[derive(Clone, Copy)]
pub struct Signals<'a> {
    pub cancel: &'a CancelFlag,
    pub report: &'a (dyn Fn(u64, &str) + Sync),
}

/// Runs one shard in this process and commits it. The same function runs inside
/// `tampkit-worker`, so both paths write identical bytes.
pub fn run_shard(
    stage: &dyn Stage,
    key: &str,
    config: &StageConfig,
    inputs: &Inputs,
    shard: &ShardSpec,
    staging_dir: &std::path::Path,
    signals: &Signals<'_>,
) -> Result<ShardRecord, StageError> {
    let Signals { cancel, report } = *signals;
    let t0 = Instant::now();
    let out_dir = Staging::begin_shard(staging_dir, &shard.id)
        .map_err(|e| StageError::failed(stage.name(), e))?;
    let ctx = ShardCtx {
        key,
        config,
        inputs,
        shard,
        out_dir: &out_dir,
        cancel,
        report,
    };
    let outcome = match stage.run_shard(&ctx) {
        Ok(o) => o,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&out_dir);
            return Err(e);
        }
    };
    test_delay();
    cancel.check()?;
    Staging::commit_shard(
        staging_dir,
        &shard.id,
        shard.items,
        outcome.rows,
        t0.elapsed().as_secs_f64(),
    )
    .map_err(|e| StageError::failed(stage.name(), e))
}

/// `TAMPKIT_TEST_SHARD_DELAY_MS` slows every shard down before it commits, so that tests
/// can kill a run in the middle of a real stage. It changes no output.
fn test_delay() {
    if let Some(ms) = std::env::var("TAMPKIT_TEST_SHARD_DELAY_MS")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    {
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
}

/// Builds the worker task for a shard. Its inputs are named by (stage, key, version) from
/// the plan, so a task can be written before its inputs are complete (a cluster backend).
pub fn worker_task(
    store: &Store,
    plan: &Plan,
    p: &PlannedStage,
    shard: &ShardSpec,
    staging_dir: &std::path::Path,
) -> WorkerTask {
    WorkerTask {
        store: store.root.clone(),
        stage: p.name().into(),
        version: p.stage.version(),
        key: p.key.clone(),
        config: p.config.clone(),
        inputs: p
            .inputs
            .iter()
            .map(|(a, i)| {
                let up = &plan.stages[*i];
                (
                    a.clone(),
                    (up.name().to_string(), up.key.clone(), up.stage.version()),
                )
            })
            .collect(),
        shard: shard.clone(),
        staging_dir: staging_dir.to_path_buf(),
        input_wait_s: 0,
    }
}
