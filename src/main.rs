//! `tampkit`: runs experiments (declarative pipelines), reports their status and lists runs.
//!
//! This binary never links libtorch (it starts in milliseconds); stages that need it run in
//! `tampkit-worker` processes. Exit codes: 0 success, 1 a stage failed, 2 bad input (nothing
//! written), 130 interrupted.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod bench;
use pipeline::exec::{Outcome, RunOptions};
use pipeline::plan::StageState;
use pipeline::registry::{self, RunRecord};
use pipeline::run::{self, RunError, RunRequest};
use pipeline::store::Store;
use pipeline::CancelFlag;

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

#[derive(Args)]
pub(crate) struct ExpArgs {
    /// Experiment file (TOML).
    experiment: PathBuf,
    /// Override a key: --set section.key=value (validated like the file).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

/// The sampled scenes of `bench lgp` and `bench mpc`.
#[derive(Args)]
pub(crate) struct SampleArgs {
    /// Scenes (from index `--from` of the split).
    #[arg(long, default_value_t = 20)]
    scenes: u32,
    #[arg(long, default_value = "test", value_parser = ["train", "val", "test"])]
    split: String,
    /// Index of the first scene.
    #[arg(long, default_value_t = 0)]
    from: u32,
    /// Also print one line per solve (lgp) or rollout (mpc).
    #[arg(long)]
    each: bool,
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
        what: Bench,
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
    /// Show one run (id, unique id prefix, or `latest`).
    Show {
        run: String,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// The world model on one thread: FK with all Jacobians, collision distances with
    /// gradients, one depth image with its masks.
    World {
        /// Image size (square).
        #[arg(long, default_value_t = 64)]
        size: usize,
    },
    /// The LGP solver on one thread: every skeleton on the first N scenes of a split of the
    /// experiment's scene distribution (sampled, not rendered); medians per skeleton length
    /// and the feasible fraction per length.
    Lgp {
        #[command(flatten)]
        exp: ExpArgs,
        #[command(flatten)]
        sample: SampleArgs,
    },
    /// The MPC on one thread: every feasible skeleton of N sampled scenes solved by LGP, then
    /// refined, its cost-to-go computed and `mpc.rollouts` noisy rollouts run with the
    /// experiment's `[mpc]` settings; medians of the one-step solve, of the preparation and of
    /// a rollout, and the fraction of rollouts that complete their skeleton.
    Mpc {
        #[command(flatten)]
        exp: ExpArgs,
        #[command(flatten)]
        sample: SampleArgs,
        /// A second configuration (mpc.KEY=VALUE, repeatable) run on the same pairs, the two
        /// interleaved in one process; both summaries are printed.
        #[arg(long, value_name = "KEY=VALUE")]
        against: Vec<String>,
    },
    /// Data generation end to end: the experiment's scenes, skeletons, lgp and mpc stages run
    /// in a fresh temporary store with `--jobs` threads; wall time per stage, scenes per
    /// second and transitions per second.
    Data {
        #[command(flatten)]
        exp: ExpArgs,
        #[arg(short, long)]
        jobs: Option<usize>,
        /// Keep the temporary store (its path is printed).
        #[arg(long)]
        keep: bool,
    },
    /// Wall time of a whole `tampkit run` process whose stages are all cached.
    CachedRun {
        experiment: PathBuf,
        /// Repetitions.
        #[arg(short, long, default_value_t = 30)]
        n: usize,
    },
}

fn project_version() -> &'static str {
    concat!(env!("CARGO_PKG_VERSION"), " (", env!("TAMPKIT_GIT"), ")")
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn,tampkit=info,pipeline=info",
        1 => "info",
        _ => "debug",
    };
    pipeline::init_logging(cli.log_format == "json", level);
    let store_root = cli.store.clone().unwrap_or_else(|| PathBuf::from(".tampkit"));
    let code = match cli.command {
        Command::Run { exp, jobs, force, isolate, out, dry_run } => {
            if dry_run {
                status(&exp, &store_root)
            } else {
                let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
                run_cmd(exp, &store_root, jobs, force, isolate, out)
            }
        }
        Command::Status { exp } => status(&exp, &store_root),
        Command::Runs { experiment, limit } => runs(&store_root, experiment.as_deref(), limit),
        Command::Show { run, json } => show(&store_root, &run, json),
        Command::CheckLgp { exp, substeps } => check_lgp(&store_root, &exp, substeps),
        Command::Bench { what: Bench::CachedRun { experiment, n } } => bench_cached_run(&store_root, &experiment, n),
        Command::Bench { what: Bench::World { size } } => bench_world(size),
        Command::Bench { what: Bench::Lgp { exp, sample } } => bench_lgp(&exp, &sample),
        Command::Bench { what: Bench::Mpc { exp, sample, against } } => bench::mpc(&exp, &sample, &against),
        Command::Bench { what: Bench::Data { exp, jobs, keep } } => {
            let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
            bench::data(exp, jobs, keep)
        }
    };
    ExitCode::from(code)
}

fn run_cmd(exp: ExpArgs, store: &Path, jobs: usize, force: Vec<String>, isolate: Vec<String>, out: Option<PathBuf>) -> u8 {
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
        options: RunOptions { jobs, force, isolate, worker_exe: None, project_version: project_version().to_string() },
        out: out.clone(),
    };
    let progress = pipeline::progress::for_stderr();
    match run::run(&registry, &req, progress.as_ref(), &cancel) {
        Ok(rec) => {
            print_record(&rec);
            if let Some(out) = out {
                println!("outputs: {}/<stage>/ (links into {}), {}/run.json", out.display(), store.display(), out.display());
            }
            0
        }
        Err(e) => {
            if !matches!(e, RunError::Input(_)) {
                if let Ok(rec) = registry::find(&Store::at(store), "latest") {
                    print_record(&rec);
                }
            }
            eprintln!("error: {e}");
            e.exit_code() as u8
        }
    }
}

fn print_record(rec: &RunRecord) {
    println!("run {}  {}  {:.3} s  (store {})", rec.id, rec.shown_status(), rec.wall_secs.unwrap_or(0.0), rec.store.display());
    println!("{:<10} {:<22} {:<9} {:>9} {:>14}  rows", "stage", "key", "outcome", "wall", "shards");
    for s in &rec.stages {
        let outcome = match s.outcome {
            Outcome::Cached => "cached",
            Outcome::Ran => "ran",
            Outcome::Failed => "FAILED",
            Outcome::Cancelled => "cancelled",
            Outcome::Skipped => "skipped",
        };
        let shards = if s.shards_resumed > 0 {
            format!("{}/{} +{} resumed", s.shards_run, s.shards_total, s.shards_resumed)
        } else {
            format!("{}/{}", s.shards_run, s.shards_total)
        };
        let rows: Vec<String> = s.rows.iter().map(|(t, n)| format!("{t}={n}")).collect();
        println!("{:<10} {:<22} {:<9} {:>7.2} s {:>14}  {}", s.stage, s.key, outcome, s.wall_secs, shards, rows.join(" "));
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
    run::prepare(&catalog::registry(), &exp.experiment, &exp.overrides).map(|(_, plan)| plan).map_err(|e| {
        eprintln!("error: {e}");
        e.exit_code() as u8
    })
}

fn status(exp: &ExpArgs, store: &Path) -> u8 {
    let plan = match plan_of(exp) {
        Ok(p) => p,
        Err(code) => return code,
    };
    for s in pipeline::plan::status(&plan, &Store::at(store)) {
        let partial = if s.committed_shards > 0 { format!(" ({} shards committed, will resume)", s.committed_shards) } else { String::new() };
        match s.state {
            StageState::Cached => println!("{:<10} {:<22} cached", s.name, s.key),
            StageState::Missing => println!("{:<10} {:<22} missing{partial}", s.name, s.key),
            StageState::Corrupt(why) => println!("{:<10} {:<22} corrupt: {why} (will recompute)", s.name, s.key),
            StageState::Stale(reasons) => println!("{:<10} {:<22} stale: {}{partial}", s.name, s.key, reasons.join("; ")),
        }
    }
    0
}

fn runs(store: &Path, experiment: Option<&str>, limit: usize) -> u8 {
    let all = registry::list(&Store::at(store));
    let matches = |r: &RunRecord| match experiment {
        None => true,
        Some(e) => r.experiment_name == e || r.experiment == Path::new(e) || r.experiment.file_stem().is_some_and(|s| s == e),
    };
    println!("{:<26} {:<11} {:<20} {:>9}  stages (ran/cached)", "run", "status", "started", "wall");
    for r in all.iter().filter(|r| matches(r)).take(limit) {
        let ran = r.stages.iter().filter(|s| s.outcome == Outcome::Ran).count();
        let cached = r.stages.iter().filter(|s| s.outcome == Outcome::Cached).count();
        println!(
            "{:<26} {:<11} {:<20} {:>7.2} s  {ran}/{cached}  {}{}",
            r.id,
            r.shown_status(),
            r.started_at,
            r.wall_secs.unwrap_or(0.0),
            r.experiment.display(),
            if r.overrides.is_empty() { String::new() } else { format!(" --set {}", r.overrides.join(" --set ")) }
        );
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
                println!("experiment {} ({}), file hash {}", rec.experiment.display(), rec.experiment_name, &rec.experiment_hash[..16.min(rec.experiment_hash.len())]);
                if !rec.overrides.is_empty() {
                    println!("overrides  {}", rec.overrides.join(", "));
                }
                println!("version    {}", rec.project_version);
                println!("started    {}  ended {}  jobs {}", rec.started_at, rec.ended_at.as_deref().unwrap_or("-"), rec.jobs);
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

fn bench_cached_run(store: &Path, experiment: &Path, n: usize) -> u8 {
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
    ms.sort_by(f64::total_cmp);
    println!(
        "cached `tampkit run {}`: median {:.1} ms, min {:.1} ms, max {:.1} ms over {} runs",
        experiment.display(),
        ms[ms.len() / 2],
        ms[0],
        ms[ms.len() - 1],
        ms.len()
    );
    0
}

/// Median over `batches` of the mean time per call within a batch of `per_batch` calls.
fn median_ns(batches: usize, per_batch: usize, mut f: impl FnMut(usize)) -> f64 {
    let mut v: Vec<f64> = (0..batches)
        .map(|b| {
            let t0 = std::time::Instant::now();
            for i in 0..per_batch {
                f(b * per_batch + i);
            }
            t0.elapsed().as_secs_f64() * 1e9 / per_batch as f64
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench_world(size: usize) -> u8 {
    use std::hint::black_box;
    use world::collision::CollisionWorld;
    use world::kinematics::{all_jacobians, fk, q_home};
    let qs: Vec<[f64; 14]> = (0..64)
        .map(|k| {
            let mut q = q_home();
            for (j, x) in q.iter_mut().enumerate() {
                *x += 0.3 * ((k * 14 + j) as f64 * 0.7).sin();
            }
            q
        })
        .collect();
    let fk_ns = median_ns(101, 2000, |i| {
        let s = fk(black_box(&qs[i % qs.len()]));
        black_box(all_jacobians(&s));
    });
    let scene = world::Scene::new([0.3, 0.5], [-0.2, 0.25], 0.4, 0.5);
    let states: Vec<_> = qs.iter().map(fk).collect();
    let mut pairs = 0;
    let col_ns = median_ns(101, 500, |i| {
        let s = &states[i % states.len()];
        let d = CollisionWorld::new(&scene, s, scene.stick_resting()).distances(black_box(0.2));
        pairs = d.len();
        black_box(d);
    });
    let mut all_pairs = 0;
    let all_ns = median_ns(101, 200, |i| {
        let s = &states[i % states.len()];
        let d = CollisionWorld::new(&scene, s, scene.stick_resting()).distances(black_box(f64::INFINITY));
        all_pairs = d.len();
        black_box(d);
    });
    let camera = world::render::Camera::new(size, size);
    let home = fk(&q_home());
    let img_ns = median_ns(31, 10, |_| {
        black_box(world::render::render(&camera, black_box(&scene), &home, &scene.stick_resting()));
    });
    println!("world benchmarks (single thread, median):");
    println!("  fk + all Jacobians, both arms      {:>10.3} µs", fk_ns / 1e3);
    println!("  collision distances + gradients    {:>10.3} µs  ({pairs} pairs within 0.2 m)", col_ns / 1e3);
    println!("  the same without culling            {:>10.3} µs  ({all_pairs} pairs)", all_ns / 1e3);
    println!("  depth + 4 masks, {size} × {size}          {:>10.3} ms", img_ns / 1e6);
    0
}

/// The scenes, skeletons and LGP settings of an experiment for the single-thread benchmarks:
/// scenes `from..from + n` of `split` sampled from its distribution (not rendered).
pub(crate) fn sampled_problems(exp: &ExpArgs, from: u32, n: u32, split: &str) -> Result<(pipeline::plan::Plan, lgp::stage::LgpConfig, Vec<schemas::skeletons::SkeletonRow>, Vec<schemas::scenes::SceneRow>), u8> {
    let plan = plan_of(exp)?;
    let config = |name: &str| plan.index(name).map(|i| plan.stages[i].config.clone());
    let (Some(sc), Some(lc), Some(kc)) = (config("scenes"), config("lgp"), config("skeletons")) else {
        eprintln!("error: {}: the experiment needs [scenes], [skeletons] and [lgp] sections for this benchmark", exp.experiment.display());
        return Err(2);
    };
    let prepared = (|| -> Result<_, pipeline::StageError> {
        let boxes = scenes::SceneBoxes::from_config(&sc)?;
        let seed = sc.int(&format!("{split}_seed"))? as u64;
        let cfg = lgp::stage::LgpConfig::from_config(&lc)?;
        let skeletons = lgp::skeleton_rows(kc.usize("max_length")?);
        let rows = (from..from + n).map(|i| scenes::sample_scene(split, seed, i, &boxes)).collect::<Result<Vec<_>, _>>()?;
        Ok((cfg, skeletons, rows))
    })();
    match prepared {
        Ok((cfg, skeletons, rows)) => Ok((plan, cfg, skeletons, rows)),
        Err(e) => {
            eprintln!("error: {e}");
            Err(2)
        }
    }
}

/// LGP-solves one scene × skeleton pair of a benchmark: its problem, the solution and the
/// solve's wall time (ms); Err is the exit code after printing why.
pub(crate) fn solve_pair(scene: &schemas::scenes::SceneRow, sk: &schemas::skeletons::SkeletonRow, cfg: &lgp::stage::LgpConfig) -> Result<(lgp::nlp::Problem, lgp::solver::Solution, f64), u8> {
    let p = lgp::stage::problem(scene, sk, cfg).map_err(|e| {
        eprintln!("error: {e}");
        2u8
    })?;
    let t0 = std::time::Instant::now();
    let sol = lgp::solver::solve(&p, &cfg.solver, lgp::stage::solve_seed(scene, sk.skeleton));
    Ok((p, sol, t0.elapsed().as_secs_f64() * 1e3))
}

fn bench_lgp(exp: &ExpArgs, sample: &SampleArgs) -> u8 {
    let SampleArgs { scenes: n, ref split, from, each } = *sample;
    let (_, cfg, skeletons, rows) = match sampled_problems(exp, from, n, split) {
        Ok(v) => v,
        Err(code) => return code,
    };
    // Per length: times (ms), feasible count, iterations.
    let mut by_k: std::collections::BTreeMap<usize, (Vec<f64>, usize, Vec<u32>, Vec<u32>)> = Default::default();
    for scene in &rows {
        for sk in &skeletons {
            let (p, sol, ms) = match solve_pair(scene, sk, &cfg) {
                Ok(v) => v,
                Err(code) => return code,
            };
            let e = by_k.entry(sk.actions.len()).or_default();
            e.0.push(ms);
            e.1 += usize::from(sol.status == lgp::solver::Status::Feasible);
            e.2.push(sol.iterations);
            e.3.push(sol.evaluations);
            if each {
                let fine = p.check_path(&sol.path, 8).min_distance_m;
                println!(
                    "  scene {:>4} [{:.3} {:.3} {:.3} {:.3} {:.3} {:.3}] sk {:>2} {:<40} {:<17} init {} it {:>4} cost {:>8.4} eq {:.1e} ineq {:.1e} {:>8.2} ms  min d at 8× {fine:+.4} m",
                    scene.scene,
                    scene.goal_x_m,
                    scene.goal_y_m,
                    scene.stick_x_m,
                    scene.stick_y_m,
                    scene.stick_yaw_rad,
                    scene.stick_length_m,
                    sk.skeleton,
                    sk.actions.join(" "),
                    sol.status.as_str(),
                    sol.init,
                    sol.iterations,
                    sol.cost,
                    sol.eq_violation,
                    sol.ineq_violation,
                    ms
                );
            }
        }
    }
    println!("lgp benchmark: {n} {split} scenes from {from} × {} skeletons, single thread, T = {}:", skeletons.len(), cfg.nlp.steps_per_phase);
    println!("  {:>3} {:>7} {:>10} {:>12} {:>12} {:>12} {:>10} {:>10}", "K", "solves", "feasible", "median ms", "p90 ms", "max ms", "median it", "median ev");
    let pct = |v: &[f64], q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    for (k, (mut t, feas, mut it, mut ev)) in by_k {
        t.sort_by(f64::total_cmp);
        it.sort();
        ev.sort();
        println!(
            "  {k:>3} {:>7} {:>9.1}% {:>12.2} {:>12.2} {:>12.2} {:>10} {:>10}",
            t.len(),
            100.0 * feas as f64 / t.len() as f64,
            pct(&t, 0.5),
            pct(&t, 0.9),
            pct(&t, 1.0),
            it[it.len() / 2],
            ev[ev.len() / 2]
        );
    }
    0
}

fn check_lgp(store: &Path, exp: &ExpArgs, substeps: usize) -> u8 {
    let plan = match plan_of(exp) {
        Ok(p) => p,
        Err(code) => return code,
    };
    let store = Store::at(store);
    let artifact = |name: &str| -> Result<(pipeline::store::Artifact, pipeline::StageConfig), String> {
        let s = plan.stages.iter().find(|s| s.name() == name).ok_or_else(|| format!("the experiment has no `{name}` stage"))?;
        match store.lookup(name, &s.key, s.stage.version()) {
            pipeline::store::Lookup::Complete(a) => Ok((a, s.config.clone())),
            _ => Err(format!("stage `{name}` (key {}) is not complete in the store; run the experiment first", s.key)),
        }
    };
    let result = (|| -> Result<(usize, usize, Vec<String>, [f64; 4]), String> {
        let (lgp_art, lgp_cfg) = artifact("lgp")?;
        let (scenes_art, _) = artifact("scenes")?;
        let (sk_art, _) = artifact("skeletons")?;
        let cfg = lgp::stage::LgpConfig::from_config(&lgp_cfg).map_err(|e| e.to_string())?;
        let scenes = scenes::read_scenes(&scenes_art).map_err(|e| e.to_string())?;
        let skeletons = lgp::read_skeletons(&sk_art).map_err(|e| e.to_string())?;
        let rows = lgp::stage::read_solutions(&lgp_art).map_err(|e| e.to_string())?;
        let by_scene: std::collections::HashMap<(String, u32), &schemas::scenes::SceneRow> = scenes.iter().map(|s| ((s.split.clone(), s.scene), s)).collect();
        let (mut feasible, mut failed) = (0, Vec::new());
        let mut worst = [0.0f64, 0.0, 0.0, f64::INFINITY];
        for r in &rows {
            if !r.feasible {
                continue;
            }
            feasible += 1;
            let scene = by_scene.get(&(r.split.clone(), r.scene)).ok_or_else(|| format!("{} scene {} not in the scenes artifact", r.split, r.scene))?;
            let sk = skeletons.iter().find(|s| s.skeleton == r.skeleton).ok_or_else(|| format!("skeleton {} not in the skeletons artifact", r.skeleton))?;
            let p = lgp::stage::problem(scene, sk, &cfg)?;
            let c = p.check_path(&lgp::stage::row_path(r), substeps);
            worst = [worst[0].max(c.eq_violation), worst[1].max(c.touch_distance_m), worst[2].max(c.limit_excess_rad), worst[3].min(c.min_distance_m)];
            if c.eq_violation > 1e-3 || c.touch_distance_m > 5e-3 || c.limit_excess_rad > 1e-3 || c.min_distance_m < -1e-3 {
                failed.push(format!("{} scene {} skeleton {}: {c:?}", r.split, r.scene, r.skeleton));
            }
        }
        Ok((rows.len(), feasible, failed, worst))
    })();
    match result {
        Ok((n, feasible, failed, w)) => {
            println!("{feasible} feasible of {n} solutions checked at {substeps}× interpolation, all pairs:");
            println!("  largest equality violation  {:.3e}   (limit 1e-3)", w[0]);
            println!("  largest final touch distance {:.3e} m (limit 5e-3)", w[1]);
            println!("  largest joint-limit excess  {:.3e} rad (limit 1e-3)", w[2]);
            println!("  smallest collision distance {:.3e} m (limit −1e-3)", w[3]);
            for f in &failed {
                println!("  FAILED {f}");
            }
            println!("{} failed", failed.len());
            u8::from(!failed.is_empty())
        }
        Err(e) => {
            eprintln!("error: {e}");
            2
        }
    }
}
