//! What `main` and the command modules share: the experiment arguments, the project version,
//! the default job count, the printed run record and an experiment's plan.

use std::path::PathBuf;

use clap::Args;
use pipeline::exec::Outcome;
use pipeline::registry::RunRecord;
use pipeline::run;

#[derive(Args, Clone)]
pub(crate) struct ExpArgs {
    /// Experiment file (TOML).
    pub(crate) experiment: PathBuf,
    /// Override a key: --set section.key=value (validated like the file).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) overrides: Vec<String>,
}

/// The package version and the git commit it was built from (`TAMPKIT_GIT`, set by build.rs),
/// for `--version` and run records.
pub(crate) fn project_version() -> &'static str {
    concat!(env!("CARGO_PKG_VERSION"), " (", env!("TAMPKIT_GIT"), ")")
}

/// `--jobs`, or one per core when it is not given.
pub(crate) fn jobs_or_cores(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    })
}

/// A run record as `run`, `show` and `bench data` print it: one line per stage.
pub(crate) fn print_record(rec: &RunRecord) {
    println!(
        "run {}  {}  {:.3} s  (store {})",
        rec.id,
        rec.shown_status(),
        rec.wall_secs.unwrap_or(0.0),
        rec.store.display()
    );
    println!(
        "{:<10} {:<22} {:<9} {:>9} {:>14}  rows",
        "stage", "key", "outcome", "wall", "shards"
    );
    for s in &rec.stages {
        let outcome = match s.outcome {
            Outcome::Cached => "cached",
            Outcome::Ran => "ran",
            Outcome::Failed => "FAILED",
            Outcome::Cancelled => "cancelled",
            Outcome::Skipped => "skipped",
        };
        let shards = if s.shards_resumed > 0 {
            format!(
                "{}/{} +{} resumed",
                s.shards_run, s.shards_total, s.shards_resumed
            )
        } else {
            format!("{}/{}", s.shards_run, s.shards_total)
        };
        let rows: Vec<String> = s.rows.iter().map(|(t, n)| format!("{t}={n}")).collect();
        println!(
            "{:<10} {:<22} {:<9} {:>7.2} s {:>14}  {}",
            s.stage,
            s.key,
            outcome,
            s.wall_secs,
            shards,
            rows.join(" ")
        );
        if let Some(r) = &s.recovered {
            println!("{:<10} recovered a corrupt artifact: {r}", "");
        }
        if let Some(e) = &s.error {
            println!("{:<10} {e}", "");
        }
    }
    if !rec.stages.is_empty() && rec.stages.iter().all(|s| s.outcome == Outcome::Cached) {
        println!("every stage is cached; nothing ran");
    }
}

/// The experiment's plan, or the exit code after printing why it has none.
pub(crate) fn plan_of(exp: &ExpArgs) -> Result<pipeline::plan::Plan, u8> {
    run::prepare(&catalog::registry(), &exp.experiment, &exp.overrides)
        .map(|(_, plan)| plan)
        .map_err(|e| {
            eprintln!("error: {e}");
            e.exit_code() as u8
        })
}

/// The overrides of each point of the experiment's sweep (one empty point without one);
/// every point's plan is checked, and a bad one is printed and gives the exit code.
pub(crate) fn sweep_points_of(exp: &ExpArgs) -> Result<Vec<Vec<String>>, u8> {
    let req = run::RunRequest {
        experiment: exp.experiment.clone(),
        overrides: exp.overrides.clone(),
        store: PathBuf::new(),
        options: Default::default(),
        out: None,
        sweep: None,
    };
    run::sweep_points(&catalog::registry(), &req).map_err(|e| {
        eprintln!("error: {e}");
        e.exit_code() as u8
    })
}

/// The complete artifact of `name` for the plan's key, and the stage's resolved settings.
pub(crate) fn complete_artifact(
    plan: &pipeline::plan::Plan,
    store: &pipeline::store::Store,
    name: &str,
) -> Result<(pipeline::store::Artifact, pipeline::StageConfig), String> {
    let s = plan
        .stages
        .iter()
        .find(|s| s.name() == name)
        .ok_or_else(|| format!("the experiment has no `{name}` stage"))?;
    match store.lookup(name, &s.key, s.stage.version()) {
        pipeline::store::Lookup::Complete(a) => Ok((a, s.config.clone())),
        _ => Err(format!(
            "stage `{name}` (key {}) is not complete in the store; run the experiment first",
            s.key
        )),
    }
}
