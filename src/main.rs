//! `tampkit`: runs experiments (declarative pipelines), reports their status and lists runs.
//!
//! This binary never links libtorch (it starts in milliseconds); stages that need it run in
//! `tampkit-worker` processes. Exit codes: 0 success, 1 a stage failed, 2 bad input (nothing
//! written), 130 interrupted.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod bench;
mod check_lgp;
mod check_sim;
mod cli_common;
mod report;

use cli_common::{ExpArgs, jobs_or_cores, plan_of, print_record, project_version};
use pipeline::CancelFlag;
use pipeline::exec::{Outcome, RunOptions};
use pipeline::plan::StageState;
use pipeline::registry::{self, RunRecord};
use pipeline::run::{self, RunError, RunRequest};
use pipeline::store::Store;

#[derive(Parser)]
#[command(name = "tampkit", version = project_version(), about = "Learned TAMP experiments: data, training, evaluation, reports")]
struct Cli {
    /// Store directory [default: .tampkit]
    #[arg(long, global = true, env = "TAMPKIT_STORE")]
    store: Option<PathBuf>,
    /// Log format on stderr.
    #[arg(long, global = true, default_value = "text", value_parser = ["text", "json"])]
    log_format: String,
    /// More log output (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run an experiment: compute every stage that is not cached.
    Run {
        #[command(flatten)]
        exp: ExpArgs,
        /// Parallel jobs (threads) [default: number of cores]
        #[arg(short, long)]
        jobs: Option<usize>,
        /// Recompute STAGE and everything that depends on it.
        #[arg(long, value_name = "STAGE")]
        force: Vec<String>,
        /// Run STAGE's shards in tampkit-worker processes.
        #[arg(long, value_name = "STAGE")]
        isolate: Vec<String>,
        /// Link the run's artifacts under DIR/<stage>/ and write DIR/run.json.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Only say what would run (same as `tampkit status`).
        #[arg(long)]
        dry_run: bool,
        /// Where shards run: here (`local`), or each as a Slurm job of `tampkit-worker
        /// shard` (`slurm`: the store must be on a path every node mounts the same way).
        #[arg(long, default_value = "local", value_parser = ["local", "slurm"])]
        backend: String,
        /// Slurm partition (the cluster's default if not given).
        #[arg(long)]
        partition: Option<String>,
        /// More `sbatch` options, one per flag: --slurm-opt=--time=30 --slurm-opt=--mem=8G.
        #[arg(long = "slurm-opt", value_name = "OPT", allow_hyphen_values = true)]
        slurm_opt: Vec<String>,
    },
    /// Say for each stage: cached, stale (and why) or missing. Runs nothing.
    Status {
        #[command(flatten)]
        exp: ExpArgs,
    },
    /// List runs, newest first.
    Runs {
        /// Only runs of this experiment (name or file path).
        #[arg(long, short)]
        experiment: Option<String>,
        /// At most this many.
        #[arg(long, short = 'n', default_value_t = 20)]
        limit: usize,
    },
    /// Benchmarks, printed as medians.
    Bench {
        #[command(subcommand)]
        what: bench::Bench,
    },
    /// Re-checks every feasible LGP solution of an experiment's `lgp` artifact independently:
    /// equalities, final touch, joint limits, and collisions over all pairs with the path
    /// interpolated `--substeps` times finer. Exit 1 if any fails.
    CheckLgp {
        #[command(flatten)]
        exp: ExpArgs,
        #[arg(long, default_value_t = 4)]
        substeps: usize,
    },
    /// Replays every feasible LGP path of a split open loop in the physics world (rapier):
    /// the arms driven along the path, grasps welded at the grasp phases' ends, the touch
    /// measured at the end. Lists the failures with their reason; exit 1 if fewer than
    /// `--min-success` succeed
    CheckSim {
        #[command(flatten)]
        exp: ExpArgs,
        #[arg(long, default_value = "test")]
        split: String,
        #[arg(long, default_value_t = 0.98)]
        min_success: f64,
        /// Write the first N replays as Rerun recordings into DIR (`--record DIR --count N`)
        #[arg(long)]
        record: Option<PathBuf>,
        #[arg(long, default_value_t = 10)]
        count: usize,
    },
    /// The paper's tables from an experiment's (or a run's, or a sweep's) eval and train
    /// artifacts, beside the paper's numbers: printed, and written as Markdown, CSV and HTML
    /// under <store>/report/<key>/.
    Report {
        /// An experiment file, a run id (or prefix, or `latest`) or a sweep id.
        what: String,
    },
    /// Two reports side by side (experiment files, run or sweep ids), with B − A per cell,
    /// marked where it exceeds the seeds' spread.
    Compare { a: String, b: String },
    /// Show one run (id, unique id prefix, or `latest`).
    Show {
        run: String,
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn,tampkit=info,pipeline=info",
        1 => "info",
        _ => "debug",
    };
    pipeline::init_logging(cli.log_format == "json", level);
    let store_root = cli
        .store
        .clone()
        .unwrap_or_else(|| PathBuf::from(".tampkit"));
    let code = match cli.command {
        Command::Run {
            exp,
            jobs,
            force,
            isolate,
            out,
            dry_run,
            backend,
            partition,
            slurm_opt,
        } => {
            let slurm = (backend == "slurm").then_some(pipeline::slurm::SlurmOptions {
                partition,
                extra: slurm_opt,
            });
            if dry_run {
                status(&exp, &store_root)
            } else {
                run_cmd(
                    exp,
                    &store_root,
                    jobs_or_cores(jobs),
                    force,
                    isolate,
                    out,
                    slurm,
                )
            }
        }
        Command::Status { exp } => status(&exp, &store_root),
        Command::Runs { experiment, limit } => runs(&store_root, experiment.as_deref(), limit),
        Command::Show { run, json } => show(&store_root, &run, json),
        Command::Report { what } => report::report(&store_root, &what),
        Command::Compare { a, b } => report::compare(&store_root, &a, &b),
        Command::CheckLgp { exp, substeps } => check_lgp::run(&store_root, &exp, substeps),
        Command::CheckSim {
            exp,
            split,
            min_success,
            record,
            count,
        } => check_sim::run(
            &store_root,
            &exp,
            &split,
            min_success,
            record.as_deref().map(|d| (d, count)),
        ),
        Command::Bench { what } => bench::run(what, &store_root),
    };
    ExitCode::from(code)
}

fn run_cmd(
    exp: ExpArgs,
    store: &Path,
    jobs: usize,
    force: Vec<String>,
    isolate: Vec<String>,
    out: Option<PathBuf>,
    slurm: Option<pipeline::slurm::SlurmOptions>,
) -> u8 {
    let registry = catalog::registry();
    let cancel = CancelFlag::default();
    {
        let cancel = cancel.clone();
        let _ = ctrlc::set_handler(move || {
            if cancel.is_cancelled() {
                eprintln!("second interrupt: exiting now");
                std::process::exit(130);
            }
            eprintln!("interrupt: finishing the shards in flight (Ctrl-C again to exit now)");
            cancel.cancel();
        });
    }
    let req = RunRequest {
        experiment: exp.experiment,
        overrides: exp.overrides,
        store: store.to_path_buf(),
        options: RunOptions {
            jobs,
            force,
            isolate,
            worker_exe: None,
            project_version: project_version().to_string(),
            slurm,
            ..RunOptions::default()
        },
        out: out.clone(),
        sweep: None,
    };
    let progress = pipeline::progress::for_stderr();
    match run::run_sweep(&registry, &req, progress.as_ref(), &cancel) {
        Ok(recs) => {
            for rec in &recs {
                if let Some(sw) = &rec.sweep {
                    println!(
                        "point {}/{} of {}: {}",
                        sw.point + 1,
                        sw.points,
                        sw.id,
                        sw.overrides.join(", ")
                    );
                }
                print_record(rec);
            }
            if let Some(out) = out {
                println!(
                    "outputs: {}/<stage>/ (links into {}), {}/run.json",
                    out.display(),
                    store.display(),
                    out.display()
                );
            }
            0
        }
        Err(e) => {
            if !matches!(e, RunError::Input(_))
                && let Ok(rec) = registry::find(&Store::at(store), "latest")
            {
                print_record(&rec);
            }
            eprintln!("error: {e}");
            e.exit_code() as u8
        }
    }
}

fn status(exp: &ExpArgs, store: &Path) -> u8 {
    let points = match cli_common::sweep_points_of(exp) {
        Ok(p) => p,
        Err(code) => return code,
    };
    let sweep = !(points.len() == 1 && points[0].is_empty());
    let mut shown: std::collections::BTreeSet<(String, String)> = Default::default();
    for (i, p) in points.iter().enumerate() {
        let mut e = exp.clone();
        e.overrides.extend(p.iter().cloned());
        let plan = match plan_of(&e) {
            Ok(p) => p,
            Err(code) => return code,
        };
        if sweep {
            println!("point {}/{}: {}", i + 1, points.len(), p.join(", "));
        }
        // In a sweep each stage instance is listed once, at the first point that has it.
        status_of(&plan, store, &mut shown, sweep);
    }
    0
}

fn status_of(
    plan: &pipeline::plan::Plan,
    store: &Path,
    shown: &mut std::collections::BTreeSet<(String, String)>,
    sweep: bool,
) {
    // With a Slurm cluster configured (SLURM_CONF), the queue's jobs of each stage.
    let slurm = std::env::var_os("SLURM_CONF").is_some();
    for s in pipeline::plan::status(plan, &Store::at(store)) {
        if !shown.insert((s.name.to_string(), s.key.clone())) {
            println!("  {:<10} {:<22} (shared, above)", s.name, s.key);
            continue;
        }
        if slurm {
            match pipeline::slurm::queued(&s.name, &s.key) {
                Ok(jobs) if !jobs.is_empty() => {
                    let mut by: std::collections::BTreeMap<&str, usize> = Default::default();
                    for (_, st) in &jobs {
                        *by.entry(st.as_str()).or_default() += 1;
                    }
                    let text: Vec<String> = by.iter().map(|(k, n)| format!("{n} {k}")).collect();
                    println!("{:<10} {:<22} slurm: {}", s.name, s.key, text.join(", "));
                }
                Ok(_) => {}
                Err(e) => println!("{:<10} {:<22} slurm: {e}", s.name, s.key),
            }
        }
        let pad = if sweep { "  " } else { "" };
        print!("{pad}");
        let partial = if s.committed_shards > 0 {
            format!(" ({} shards committed, will resume)", s.committed_shards)
        } else {
            String::new()
        };
        match s.state {
            StageState::Cached => println!("{:<10} {:<22} cached", s.name, s.key),
            StageState::Missing => println!("{:<10} {:<22} missing{partial}", s.name, s.key),
            StageState::Corrupt(why) => println!(
                "{:<10} {:<22} corrupt: {why} (will recompute)",
                s.name, s.key
            ),
            StageState::Stale(reasons) => println!(
                "{:<10} {:<22} stale: {}{partial}",
                s.name,
                s.key,
                reasons.join("; ")
            ),
        }
    }
}

fn runs(store: &Path, experiment: Option<&str>, limit: usize) -> u8 {
    let all = registry::list(&Store::at(store));
    let matches = |r: &RunRecord| match experiment {
        None => true,
        Some(e) => {
            r.experiment_name == e
                || r.experiment == Path::new(e)
                || r.experiment.file_stem().is_some_and(|s| s == e)
        }
    };
    println!(
        "{:<26} {:<11} {:<20} {:>9}  stages (ran/cached)",
        "run", "status", "started", "wall"
    );
    // A sweep is one entry (at its newest point), its points below it.
    let mut seen = std::collections::BTreeSet::new();
    let line = |r: &RunRecord, indent: &str| {
        let ran = r
            .stages
            .iter()
            .filter(|s| s.outcome == Outcome::Ran)
            .count();
        let cached = r
            .stages
            .iter()
            .filter(|s| s.outcome == Outcome::Cached)
            .count();
        println!(
            "{indent}{:<w$} {:<11} {:<20} {:>7.2} s  {ran}/{cached}  {}{}",
            r.id,
            r.shown_status(),
            r.started_at,
            r.wall_secs.unwrap_or(0.0),
            r.experiment.display(),
            if r.overrides.is_empty() {
                String::new()
            } else {
                format!(" --set {}", r.overrides.join(" --set "))
            },
            w = 26 - indent.len()
        );
    };
    for r in all.iter().filter(|r| matches(r)).take(limit) {
        let Some(sw) = &r.sweep else {
            line(r, "");
            continue;
        };
        if !seen.insert(sw.id.clone()) {
            continue;
        }
        let mut points: Vec<&RunRecord> = all
            .iter()
            .filter(|p| p.sweep.as_ref().is_some_and(|q| q.id == sw.id))
            .collect();
        points.sort_by_key(|p| p.sweep.as_ref().map(|q| q.point));
        let ok = points
            .iter()
            .filter(|p| p.shown_status() == "succeeded")
            .count();
        let wall: f64 = points.iter().filter_map(|p| p.wall_secs).sum();
        println!(
            "{:<26} {:<11} {:<20} {:>7.2} s  {ok} of {} points succeeded  {}",
            sw.id,
            "sweep",
            points.first().map_or("", |p| p.started_at.as_str()),
            wall,
            sw.points,
            r.experiment.display()
        );
        for p in points {
            line(p, "  ");
        }
    }
    0
}

fn show(store: &Path, id: &str, json: bool) -> u8 {
    match registry::find(&Store::at(store), id) {
        Ok(rec) => {
            if json {
                match serde_json::to_string_pretty(&rec) {
                    Ok(t) => println!("{t}"),
                    Err(e) => {
                        eprintln!("error: {e}");
                        return 1;
                    }
                }
            } else {
                println!(
                    "experiment {} ({}), file hash {}",
                    rec.experiment.display(),
                    rec.experiment_name,
                    &rec.experiment_hash[..16.min(rec.experiment_hash.len())]
                );
                if !rec.overrides.is_empty() {
                    println!("overrides  {}", rec.overrides.join(", "));
                }
                println!("version    {}", rec.project_version);
                println!(
                    "started    {}  ended {}  jobs {}",
                    rec.started_at,
                    rec.ended_at.as_deref().unwrap_or("-"),
                    rec.jobs
                );
                print_record(&rec);
            }
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            2
        }
    }
}
