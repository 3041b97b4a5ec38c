//! One `tampkit run`: validate everything, then execute and record.
//!
//! Every check that can fail on bad input (experiment file, overrides, plan, `--force`
//! names, store writability) happens before anything is written, so a bad invocation leaves
//! no trace; [`RunError::exit_code`] tells the binary what to return.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::exec::{Outcome, RunOptions, execute};
use crate::plan::{Plan, PlanError, load_experiment};
use crate::progress::Progress;
use crate::registry::{self, RunRecord, RunStatus};
use crate::stage::{CancelFlag, Registry};
use crate::store::Store;

/// What the user asked for.
#[derive(Debug, Clone)]
pub struct RunRequest {
    pub experiment: PathBuf,
    pub overrides: Vec<String>,
    pub store: PathBuf,
    pub options: RunOptions,
    pub out: Option<PathBuf>,
    /// Set for a point of a sweep ([`run_sweep`] fills it).
    pub sweep: Option<registry::SweepRef>,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad input: nothing was written.
    #[error("{0}")]
    Input(String),
    /// The run started and something failed; the record says what.
    #[error("{0}")]
    Failed(String),
    #[error("interrupted; committed shards are kept and the next run resumes from them")]
    Interrupted,
}

impl RunError {
    pub fn exit_code(&self) -> i32 {
        match self {
            RunError::Input(_) => 2,
            RunError::Failed(_) => 1,
            RunError::Interrupted => 130,
        }
    }
}

impl From<PlanError> for RunError {
    fn from(e: PlanError) -> Self {
        RunError::Input(e.to_string())
    }
}

/// Loads the experiment and builds its plan (no writes).
pub fn prepare(
    registry: &Registry,
    experiment: &Path,
    overrides: &[String],
) -> Result<(crate::config::Experiment, Plan), RunError> {
    let exp = load_experiment(registry, experiment, overrides)
        .map_err(|e| RunError::Input(e.to_string()))?;
    let plan = Plan::build(registry, &exp)?;
    Ok((exp, plan))
}

/// Runs the request to the end (or to Ctrl-C) and returns the saved run record.
pub fn run(
    registry: &Registry,
    req: &RunRequest,
    progress: &dyn Progress,
    cancel: &CancelFlag,
) -> Result<RunRecord, RunError> {
    let t0 = Instant::now();
    let (exp, plan) = prepare(registry, &req.experiment, &req.overrides)?;
    for f in &req.options.force {
        plan.downstream_of(f)?;
    }
    for s in &req.options.isolate {
        if plan.index(s).is_none() {
            return Err(RunError::Input(format!(
                "--isolate {s}: no such stage in this plan"
            )));
        }
    }
    let store = Store::open_writable(&req.store).map_err(|e| RunError::Input(e.to_string()))?;
    let mut rec = RunRecord {
        id: registry::new_run_id(),
        experiment: req.experiment.clone(),
        experiment_name: exp.name().to_string(),
        experiment_hash: exp.file_hash.clone(),
        overrides: req.overrides.clone(),
        project_version: req.options.project_version.clone(),
        store: req.store.clone(),
        jobs: req.options.jobs,
        forced: req.options.force.clone(),
        pid: std::process::id(),
        started_at: registry::now(),
        ended_at: None,
        wall_secs: None,
        status: RunStatus::Running,
        stages: Vec::new(),
        sweep: req.sweep.clone(),
    };
    registry::save(&store, &rec).map_err(|e| RunError::Input(e.to_string()))?;
    rec.stages = execute(&plan, &store, &req.options, cancel, progress);
    rec.ended_at = Some(registry::now());
    rec.wall_secs = Some(t0.elapsed().as_secs_f64());
    let failed: Vec<String> = rec
        .stages
        .iter()
        .filter(|s| s.outcome == Outcome::Failed)
        .map(|s| format!("{}: {}", s.stage, s.error.clone().unwrap_or_default()))
        .collect();
    rec.status = if cancel.is_cancelled() {
        RunStatus::Interrupted
    } else if !failed.is_empty() {
        RunStatus::Failed
    } else {
        RunStatus::Succeeded
    };
    registry::save(&store, &rec).map_err(|e| RunError::Failed(e.to_string()))?;
    if let (Some(out), RunStatus::Succeeded) = (&req.out, &rec.status) {
        materialize(&store, &plan, &rec, out).map_err(RunError::Failed)?;
    }
    match rec.status {
        RunStatus::Interrupted => Err(RunError::Interrupted),
        RunStatus::Failed => Err(RunError::Failed(format!(
            "run {} failed: {}",
            rec.id,
            failed.join("; ")
        ))),
        _ => Ok(rec),
    }
}

/// The points of the request's sweep, each its overrides after the request's own (one point
/// of no extra overrides without a sweep). Every point's plan is built here, so that a bad
/// value anywhere in the grid is refused before anything runs.
pub fn sweep_points(registry: &Registry, req: &RunRequest) -> Result<Vec<Vec<String>>, RunError> {
    let (exp, _) = prepare(registry, &req.experiment, &req.overrides)?;
    let points = exp.sweep_points();
    for p in &points {
        let mut o = req.overrides.clone();
        o.extend(p.iter().cloned());
        prepare(registry, &req.experiment, &o)?;
    }
    Ok(points)
}

/// Runs every point of the request's sweep in turn (stages the points share run once, the
/// later points find them cached), each recorded as its own run with its place in the sweep
/// (`sweep-<id>`); stops at the first point that fails or is interrupted.
pub fn run_sweep(
    registry: &Registry,
    req: &RunRequest,
    progress: &dyn Progress,
    cancel: &CancelFlag,
) -> Result<Vec<RunRecord>, RunError> {
    let points = sweep_points(registry, req)?;
    if points.len() == 1 && points[0].is_empty() {
        return run(registry, req, progress, cancel).map(|r| vec![r]);
    }
    let id = format!("sweep-{}", registry::new_run_id());
    let mut out: Vec<RunRecord> = Vec::new();
    let mut forced_done: Vec<(String, String)> = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let mut r = req.clone();
        r.options.forced_done.clone_from(&forced_done);
        r.overrides.extend(p.iter().cloned());
        // `--out DIR`: each point's links under DIR/point-<n>/.
        r.out = req.out.as_ref().map(|o| o.join(format!("point-{}", i + 1)));
        r.sweep = Some(registry::SweepRef {
            id: id.clone(),
            point: i,
            points: points.len(),
            overrides: p.clone(),
        });
        let rec = run(registry, &r, progress, cancel)?;
        // A stage forced once is forced once: the next points find it cached.
        for s in rec.stages.iter().filter(|s| s.outcome == Outcome::Ran) {
            forced_done.push((s.stage.clone(), s.key.clone()));
        }
        out.push(rec);
    }
    Ok(out)
}

/// `--out DIR`: `DIR/<stage>/` holds links to the artifact's files, `DIR/run.json` the record.
pub fn materialize(store: &Store, plan: &Plan, rec: &RunRecord, out: &Path) -> Result<(), String> {
    let err =
        |p: &Path, e: std::io::Error| format!("--out {}: {}: {e}", out.display(), p.display());
    std::fs::create_dir_all(out).map_err(|e| err(out, e))?;
    for p in &plan.stages {
        let src =
            std::fs::canonicalize(store.artifact_dir(p.name(), &p.key)).map_err(|e| err(out, e))?;
        let dst = out.join(p.name());
        if dst.symlink_metadata().is_ok() {
            std::fs::remove_dir_all(&dst)
                .or_else(|_| std::fs::remove_file(&dst))
                .map_err(|e| err(&dst, e))?;
        }
        std::fs::create_dir_all(&dst).map_err(|e| err(&dst, e))?;
        for entry in std::fs::read_dir(&src).map_err(|e| err(&src, e))?.flatten() {
            let link = dst.join(entry.file_name());
            std::os::unix::fs::symlink(entry.path(), &link).map_err(|e| err(&link, e))?;
        }
    }
    crate::store::write_json_atomic(&out.join("run.json"), rec).map_err(|e| e.to_string())
}
