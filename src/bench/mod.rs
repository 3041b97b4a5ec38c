//! `tampkit bench`: the world model, the LGP solver and the MPC on one thread, data
//! generation end to end, reading the training data, a training step (in the worker), and a
//! whole cached `tampkit run`; with
//! the helpers they share
//! (sampled scenes, one LGP solve per pair, percentiles).

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};

use crate::cli_common::{ExpArgs, jobs_or_cores, plan_of};

// In this file `lgp` and `mpc` name these submodules; the crates are `::lgp` and `::mpc`.
mod cached_run;
mod data;
mod dataset;
mod lgp;
mod mpc;
mod sim;
mod train;
mod world;

#[derive(Subcommand)]
pub(crate) enum Bench {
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
        /// A second configuration (lgp.KEY=VALUE, repeatable) solved on the same pairs, the
        /// two interleaved in one process; both tables and how they differ are printed.
        #[arg(long, value_name = "KEY=VALUE")]
        against: Vec<String>,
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
        /// Also check the cost-to-go: N perturbations of q_{t−1} per feasible pair and noise
        /// level, the predicted change of the tail cost against re-optimising the tail.
        #[arg(long, value_name = "N", default_value_t = 0)]
        kodp: usize,
        /// Noise levels (std per joint, rad) of the `--kodp` perturbations.
        #[arg(long, value_name = "STD", default_values_t = [0.03, 0.01])]
        kodp_noise: Vec<f64>,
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
    /// Reading the experiment's training data (its `mpc` artifact, which must be in the
    /// store): one shuffled epoch of a split, every example's images and H blocks packed into
    /// contiguous f32 batches; examples/s, transitions/s and peak memory, with the next shard
    /// read in a thread and without.
    Dataset {
        #[command(flatten)]
        exp: ExpArgs,
        #[arg(long, default_value = "train", value_parser = ["train", "val", "test"])]
        split: String,
        /// Examples per batch.
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// Epochs read per mode (the first includes hashing every file once).
        #[arg(long, default_value_t = 2)]
        epochs: u64,
    },
    /// A training step of the `full` model at the design sizes, as the train stage's defaults
    /// build it and as the paper's plain networks, in `tampkit-worker`, next to PyTorch on the
    /// same batch (`scripts/bench_train.py`, the `.venv`'s python): medians, transitions per
    /// second and the rounds' range of speed-ups.
    Train {
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Timed steps (after 3 warm-up steps).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// Rounds of the three timings (tampkit, PyTorch closed form, PyTorch double
        /// backward), one after the other in each round, so that a change in the machine's
        /// speed during the benchmark reaches all three alike.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
        rounds: u64,
    },
    /// The executor of the eval stage: policy steps per second of a design-size model with
    /// one physics world per episode, episodes batched, in `--jobs` worker processes at once;
    /// medians, and the projected time of 4,700 episodes.
    Sim {
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// Episodes in all (split between the jobs).
        #[arg(long, default_value_t = 250)]
        episodes: usize,
        #[arg(long, default_value_t = 20)]
        phase_steps: usize,
        #[arg(long, default_value_t = 3)]
        repeats: usize,
    },
    /// Wall time of a whole `tampkit run` process whose stages are all cached.
    CachedRun {
        experiment: PathBuf,
        /// Repetitions.
        #[arg(short, long, default_value_t = 30)]
        n: usize,
    },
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

/// Runs one benchmark; `store` is the store that `bench cached-run` runs against.
pub(crate) fn run(what: Bench, store: &Path) -> u8 {
    match what {
        Bench::World { size } => world::run(size),
        Bench::Lgp {
            exp,
            sample,
            against,
        } => lgp::run(&exp, &sample, &against),
        Bench::Mpc {
            exp,
            sample,
            against,
            kodp,
            kodp_noise,
        } => {
            let checks = mpc::KodpChecks {
                per_pair: kodp,
                noise: if kodp == 0 { Vec::new() } else { kodp_noise },
            };
            mpc::run(&exp, &sample, &against, &checks)
        }
        Bench::Data { exp, jobs, keep } => data::run(exp, jobs_or_cores(jobs), keep),
        Bench::Dataset {
            exp,
            split,
            batch,
            epochs,
        } => dataset::run(store, &exp, &split, batch, epochs),
        Bench::Train {
            threads,
            steps,
            rounds,
        } => train::run(threads, steps, rounds),
        Bench::Sim {
            jobs,
            episodes,
            phase_steps,
            repeats,
        } => sim::run(jobs, episodes, phase_steps, repeats),
        Bench::CachedRun { experiment, n } => cached_run::run(store, &experiment, n),
    }
}

use ::world::stats::percentile as pct;

/// The experiment of a benchmark's `--against` arm: its overrides after `against`, each of
/// which must be a key of `section` (`why` says why only those); Err is the exit code after
/// printing the offending one.
fn against_exp(exp: &ExpArgs, against: &[String], section: &str, why: &str) -> Result<ExpArgs, u8> {
    let prefix = format!("{section}.");
    if let Some(bad) = against.iter().find(|o| !o.starts_with(&prefix)) {
        eprintln!("error: --against {bad}: only {section}.* keys can differ{why}");
        return Err(2);
    }
    Ok(ExpArgs {
        experiment: exp.experiment.clone(),
        overrides: exp.overrides.iter().chain(against).cloned().collect(),
    })
}

/// The scenes, skeletons and LGP settings of an experiment for the single-thread benchmarks:
/// scenes `from..from + n` of `split` sampled from its distribution (not rendered).
fn sampled_problems(
    exp: &ExpArgs,
    from: u32,
    n: u32,
    split: &str,
) -> Result<
    (
        pipeline::plan::Plan,
        lgp_stage::LgpConfig,
        Vec<schemas::skeletons::SkeletonRow>,
        Vec<schemas::scenes::SceneRow>,
    ),
    u8,
> {
    let plan = plan_of(exp)?;
    let config = |name: &str| plan.index(name).map(|i| plan.stages[i].config.clone());
    let (Some(sc), Some(lc), Some(kc)) = (config("scenes"), config("lgp"), config("skeletons"))
    else {
        eprintln!(
            "error: {}: the experiment needs [scenes], [skeletons] and [lgp] sections for this benchmark",
            exp.experiment.display()
        );
        return Err(2);
    };
    let prepared = (|| -> Result<_, pipeline::StageError> {
        let boxes = scenes::SceneBoxes::from_config(&sc)?;
        let seed = sc.int(&format!("{split}_seed"))? as u64;
        let cfg = lgp_stage::LgpConfig::from_config(&lc)?;
        let skeletons = lgp_stage::skeletons::skeleton_rows(kc.usize("max_length")?);
        let rows = (from..from + n)
            .map(|i| scenes::sample_scene(split, seed, i, &boxes))
            .collect::<Result<Vec<_>, _>>()?;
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
fn solve_pair(
    scene: &schemas::scenes::SceneRow,
    sk: &schemas::skeletons::SkeletonRow,
    cfg: &lgp_stage::LgpConfig,
) -> Result<(::lgp::nlp::Problem, ::lgp::solver::Solution, f64), u8> {
    let p = lgp_stage::problem(scene, sk, cfg).map_err(|e| {
        eprintln!("error: {e}");
        2u8
    })?;
    let t0 = std::time::Instant::now();
    let sol = ::lgp::solver::solve(&p, &cfg.solver, lgp_stage::solve_seed(scene, sk.skeleton));
    Ok((p, sol, t0.elapsed().as_secs_f64() * 1e3))
}
