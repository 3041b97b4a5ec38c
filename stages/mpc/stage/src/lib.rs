//! The `mpc` stage: noisy one-step MPC rollouts around every feasible LGP solution, written
//! as the `transitions` table (the training set D of paper §V-A) with the `rollouts` summary
//! and `rollout_times` beside it (`schemas::transitions`).
//!
//! One shard per `lgp` shard (a block of scenes of one split). For each feasible scene ×
//! skeleton: the stored solution is refined ([`mpc::kodp::refine`]), its cost-to-go computed
//! ([`mpc::kodp::cost_to_go`]), and `rollouts` rollouts run from x_0 with Gaussian noise of
//! `noise_std` on q before every step ([`mpc::onestep::rollout`]); each rollout's noise seed
//! derives from the scene's seed, the skeleton and the rollout index, so that the shards do
//! not depend on the thread count or on which shards a resumed run recomputes. The program
//! (weights, margins, T) is the one the `lgp` artifact was solved with: its manifest's config.
//! Rollout 0 of every feasible skeleton of the first `record` scenes of each split is written
//! as a Rerun recording `<shard>-<split>-<scene>-skNN.rrd`: the executed arms and stick beside
//! the nominal path (translucent, `world/nominal`) on a `step` timeline, and the cost-to-go
//! along time under `plots/`.

use std::collections::BTreeMap;

use lgp::nlp::{Problem, S, State};
use lgp::solver::{Solution, Status};
use lgp_stage::{LgpConfig, row_multipliers, row_path};
use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
    derive_seed,
};
use schemas::scenes::SceneRow;
use schemas::solutions::SolutionRow;
use schemas::transitions::{self as table, RolloutRow, RolloutTimeRow, TransitionRow, pack_sym};
use world::kinematics::{DOF, fk};

use mpc::kodp::{CostToGo, KodpConfig, RefineConfig, cost_to_go, refine};
use mpc::onestep::{MpcConfig, NominalStep, Rollout, Tail, rollout};

pub struct Mpc;

/// A rollout completes the skeleton when its final touch error is at most this (m) …
pub const COMPLETE_TOUCH_M: f64 = 0.02;
/// … and no equality, inequality or interior-point row of any step is violated by more than
/// this; a step that violates a row by more than this is `relaxed`.
pub const COMPLETE_VIOLATION: f64 = 1e-3;

/// The settings of a resolved `mpc` config.
#[derive(Debug, Clone)]
pub struct MpcStageConfig {
    pub rollouts: usize,
    pub noise_std: f64,
    pub mpc: MpcConfig,
    pub kodp: KodpConfig,
    pub refine: RefineConfig,
    /// The largest stationarity residual ([`CostToGo::tilt`]) a cost-to-go is built with
    /// before the solution is polished once more.
    pub max_tilt: f64,
    pub record: u32,
}

impl MpcStageConfig {
    pub fn from_config(c: &StageConfig) -> Result<Self, StageError> {
        Ok(Self {
            rollouts: c.usize("rollouts")?,
            noise_std: c.float("noise_std")?,
            mpc: MpcConfig {
                max_sqp: c.usize("max_sqp")?,
                tol: c.float("sqp_tol")?,
                trust: c.float("trust")?,
                gamma: c.float("qp_gamma")?,
                elastic: c.float("elastic")?,
                elastic_eq: c.float("elastic_eq")?,
                elastic_band: c.float("elastic_band")?,
            },
            kodp: KodpConfig {
                eta: c.float("eta")?,
                gamma: c.float("kodp_gamma")?,
                curvature: c.bool("kodp_curvature")?,
            },
            refine: RefineConfig {
                polishes: c.usize("refine_polishes")?,
                rounds: c.usize("refine_rounds")?,
                max_inner: c.usize("refine_inner")?,
            },
            max_tilt: c.float("refine_max_tilt")?,
            record: c.usize("record")? as u32,
        })
    }
}

fn params() -> Vec<ParamSpec> {
    let (m, k, r) = (
        MpcConfig::default(),
        KodpConfig::default(),
        RefineConfig::default(),
    );
    vec![
        ParamSpec::int(
            "rollouts",
            1,
            10_000,
            1,
            "noisy rollouts per feasible scene × skeleton (the stage exists to make them)",
        ),
        ParamSpec::float(
            "noise_std",
            0.0,
            1.0,
            0.03,
            "std of the Gaussian noise on q before every step (rad)",
        ),
        ParamSpec::int(
            "max_sqp",
            1,
            1000,
            m.max_sqp as i64,
            "SQP iterations of one step",
        ),
        ParamSpec::float(
            "sqp_tol",
            1e-12,
            1.0,
            m.tol,
            "SQP stops when the largest entry of a step is below this",
        ),
        ParamSpec::float(
            "trust",
            1e-4,
            10.0,
            m.trust,
            "box trust region of one QP step (rad, m)",
        ),
        ParamSpec::float(
            "qp_gamma",
            0.0,
            1.0,
            m.gamma,
            "added to the QP Hessian's diagonal",
        ),
        ParamSpec::float(
            "elastic",
            1.0,
            1e9,
            m.elastic,
            "cost per unit of an inequality's elastic relaxation",
        ),
        ParamSpec::float(
            "elastic_eq",
            1.0,
            1e12,
            m.elastic_eq,
            "cost per unit of an equality's elastic relaxation",
        ),
        ParamSpec::float(
            "elastic_band",
            0.0,
            1e9,
            m.elastic_band,
            "an inequality row gets an elastic relaxation when its value is above −this (the others are hard rows of the QP)",
        ),
        ParamSpec::float(
            "eta",
            0.0,
            1e9,
            k.eta,
            "KODP: penalty η on the linearised active constraints",
        ),
        ParamSpec::float(
            "kodp_gamma",
            0.0,
            1.0,
            k.gamma,
            "KODP: γ added to the δx_t block's diagonal",
        ),
        ParamSpec::boolean(
            "kodp_curvature",
            k.curvature,
            "KODP: the constraints' curvature Σλ∇²h in each step's Hessian (false: Gauss–Newton)",
        ),
        ParamSpec::int(
            "refine_polishes",
            0,
            100,
            r.polishes as i64,
            "augmented-Lagrangian polishes of an LGP solution before its cost-to-go (the first at μ = 1e3, the others at 1e5)",
        ),
        ParamSpec::int(
            "refine_rounds",
            1,
            1000,
            r.rounds as i64,
            "multiplier updates per polish",
        ),
        ParamSpec::int(
            "refine_inner",
            1,
            1000,
            r.max_inner as i64,
            "Gauss–Newton iterations per polish round",
        ),
        ParamSpec::float(
            "refine_max_tilt",
            0.0,
            1e9,
            1e-3,
            "a path whose stationarity residual (the cost-to-go's tilt) is above this is polished once more before its cost-to-go",
        ),
        ParamSpec::int(
            "record",
            0,
            1_000_000,
            1,
            "first scenes of each split whose rollouts (rollout 0, every feasible skeleton) are recorded",
        ),
    ]
}

pub fn stage() -> std::sync::Arc<dyn Stage> {
    std::sync::Arc::new(Mpc)
}

/// The seed of one rollout's noise.
pub fn rollout_seed(scene: &SceneRow, skeleton: u32, rollout: u32) -> u64 {
    derive_seed(
        scene.seed,
        &["mpc", &skeleton.to_string(), &rollout.to_string()],
    )
}

/// A feasible LGP row made ready for MPC: its problem, the refined solution and its cost-to-go.
pub struct Prepared {
    pub problem: Problem,
    pub solution: Solution,
    pub ctg: CostToGo,
    /// What each step's one-step problem takes from the path ([`NominalStep::all`]).
    pub steps: Vec<NominalStep>,
    /// z* = exp(−V₁/cost_scale) of the refined path, the one the rollouts start from.
    pub z: f64,
}

/// Why a feasible LGP row could not be made ready for MPC: recorded in `rollouts`, and the
/// shard goes on.
pub const CTG_NOT_PD: &str = "cost_to_go: not positive definite";

/// Rebuilds a `solutions` row's problem and path, refines it and computes its cost-to-go.
/// Err(reason) when the cost-to-go's blocks are not positive definite ([`CTG_NOT_PD`]); an
/// Err of the outer Result is bad input (a row that does not fit its skeleton).
pub fn prepare(
    scene: &SceneRow,
    skeleton: &schemas::skeletons::SkeletonRow,
    row: &SolutionRow,
    lgp_cfg: &LgpConfig,
    cfg: &MpcStageConfig,
) -> Result<Result<Prepared, &'static str>, String> {
    let problem = lgp_stage::problem(scene, skeleton, lgp_cfg)?;
    let stored = Solution {
        status: Status::Feasible,
        init: row.init,
        path: row_path(row),
        cost: row.cost,
        eq_violation: row.eq_violation,
        ineq_violation: row.ineq_violation,
        iterations: row.iterations,
        evaluations: 0,
        history: Vec::new(),
        multipliers: row_multipliers(row)?,
    };
    // A refinement that loses feasibility falls back to the stored solution. Where the LGP's
    // multipliers leave the path far from stationary (a tilt above `max_tilt`), one more polish.
    let mut r = cfg.refine;
    loop {
        let refined = refine(&problem, &stored, &lgp_cfg.solver, &r);
        let solution = if refined.status == Status::Feasible {
            refined
        } else {
            stored.clone()
        };
        let Some(ctg) = cost_to_go(&problem, &solution.path, &solution.multipliers, &cfg.kodp)
        else {
            return Ok(Err(CTG_NOT_PD));
        };
        if ctg.tilt <= cfg.max_tilt || r.polishes > cfg.refine.polishes {
            let steps = NominalStep::all(&problem, &solution.path, &solution.multipliers);
            let z = (-problem.path_cost(&solution.path) / lgp_cfg.cost_scale).exp();
            return Ok(Ok(Prepared {
                problem,
                solution,
                ctg,
                steps,
                z,
            }));
        }
        r.polishes += 1;
    }
}

/// Whether a step violates one of its rows beyond tolerance.
pub fn relaxed(step: &mpc::onestep::StepResult) -> bool {
    step.eq_violation
        .max(step.ineq_violation)
        .max(step.interior_violation)
        > COMPLETE_VIOLATION
}

/// The transitions of one rollout.
pub fn transition_rows(
    scene: &SceneRow,
    skeleton: u32,
    index: u32,
    pre: &Prepared,
    r: &Rollout,
) -> Vec<TransitionRow> {
    let p = &pre.problem;
    let path = &pre.solution.path;
    r.steps
        .iter()
        .enumerate()
        .map(|(i, (xp, step))| {
            let t = i + 1;
            let x = &step.x;
            let tail = Tail::of(&pre.ctg, path, t);
            let hv = &pre.ctg.hessian[t];
            let f = p.step_cost(t, xp, x);
            TransitionRow {
                split: scene.split.clone(),
                scene: scene.scene,
                skeleton,
                rollout: index,
                t: t as u32,
                phase: p.phase_of(t) as u32,
                q_prev: xp.iter().take(DOF).copied().collect(),
                s_prev: xp[S],
                dq: (0..DOF).map(|j| x[j] - xp[j]).collect(),
                s: x[S],
                v: tail.eval(x),
                step_cost: f.value,
                control_weight: f.velocity_weight,
                z: pre.z,
                hess_v: pack_sym(|a, b| hv[(a, b)]),
                hess_f: pack_sym(|a, b| if a == b { f.hess_cur() } else { 0.0 }),
                active_row: step.active.iter().map(|a| a.id.label()).collect(),
                active_dual: step.active.iter().map(|a| a.dual).collect(),
                active_grad: step
                    .active
                    .iter()
                    .flat_map(|a| a.grad.iter().take(DOF).copied())
                    .collect(),
                eq_violation: step.eq_violation,
                ineq_violation: step.ineq_violation.max(0.0),
                interior_violation: step.interior_violation.max(0.0),
                relaxed: relaxed(step),
                qp_solved: step.qp_solved,
                converged: step.full_step,
                sqp_iterations: step.sqp_iterations,
            }
        })
        .collect()
}

/// The `rollouts` row of a scene × skeleton whose rollouts could not start.
pub fn failed_rollout_row(
    scene: &SceneRow,
    skeleton: u32,
    noise_std: f64,
    nominal_cost: f64,
    failure: &str,
) -> RolloutRow {
    RolloutRow {
        split: scene.split.clone(),
        scene: scene.scene,
        skeleton,
        rollout: 0,
        steps: 0,
        noise_std,
        final_touch_m: f64::NAN,
        max_eq_violation: f64::NAN,
        max_ineq_violation: f64::NAN,
        max_interior_violation: f64::NAN,
        completed: false,
        max_deviation_rad: f64::NAN,
        cost: f64::NAN,
        nominal_cost,
        sqp_iterations: 0,
        failure: failure.to_string(),
    }
}

/// The summary row of one rollout.
pub fn rollout_row(
    scene: &SceneRow,
    skeleton: u32,
    index: u32,
    noise_std: f64,
    pre: &Prepared,
    r: &Rollout,
) -> RolloutRow {
    let p = &pre.problem;
    let fold = |get: fn(&mpc::onestep::StepResult) -> f64| {
        r.steps.iter().fold(0.0f64, |m, (_, s)| m.max(get(s)))
    };
    let (eq, ineq, interior) = (
        fold(|s| s.eq_violation),
        fold(|s| s.ineq_violation),
        fold(|s| s.interior_violation),
    );
    let executed: Vec<State> = r.steps.iter().map(|(_, s)| s.x).collect();
    let deviation = executed
        .iter()
        .zip(&pre.solution.path)
        .map(|(x, n)| (x - n).rows(0, DOF).amax())
        .fold(0.0, f64::max);
    // The executed cost: each step from the noisy state it started from.
    let cost: f64 = r
        .steps
        .iter()
        .enumerate()
        .map(|(i, (xp, s))| p.cost(i + 1, xp, &s.x))
        .sum();
    // The first step whose QP clarabel could not solve fails the rollout.
    let failure = r
        .steps
        .iter()
        .position(|(_, s)| !s.qp_solved)
        .map_or(String::new(), |i| format!("qp: step {} not solved", i + 1));
    RolloutRow {
        split: scene.split.clone(),
        scene: scene.scene,
        skeleton,
        rollout: index,
        steps: r.steps.len() as u32,
        noise_std,
        final_touch_m: r.final_touch_m,
        max_eq_violation: eq,
        max_ineq_violation: ineq,
        max_interior_violation: interior,
        completed: failure.is_empty()
            && r.final_touch_m <= COMPLETE_TOUCH_M
            && eq <= COMPLETE_VIOLATION
            && ineq <= COMPLETE_VIOLATION
            && interior <= COMPLETE_VIOLATION,
        max_deviation_rad: deviation,
        cost,
        nominal_cost: p.path_cost(&pre.solution.path),
        sqp_iterations: r.steps.iter().map(|(_, s)| s.sqp_iterations).sum(),
        failure,
    }
}

/// Writes one rollout's recording: executed beside nominal, the cost-to-go along time.
pub fn record_rollout(
    path: &std::path::Path,
    id: &str,
    pre: &Prepared,
    r: &Rollout,
    title: &str,
) -> Result<(), viz::VizError> {
    let p = &pre.problem;
    let nominal = &pre.solution.path;
    let rec = viz::Recording::create("tampkit_mpc", id, path)?;
    rec.log_static_world()?;
    rec.log_text("rollout", title)?;
    let robot_of = |x: &State| fk(&std::array::from_fn(|j| x[j]));
    for t in 0..=r.steps.len() {
        rec.stream.set_time_sequence("step", t as i64);
        let (x, xn) = if t == 0 {
            (p.x0, p.x0)
        } else {
            (r.steps[t - 1].1.x, nominal[t - 1])
        };
        let stick = if t == 0 {
            p.scene.stick_resting()
        } else {
            p.stick_at(t, &r.steps[t - 1].0)
        };
        let stick_n = if t == 0 {
            p.scene.stick_resting()
        } else {
            p.stick_at(t, p.prev(nominal, t))
        };
        rec.log_scene(&p.scene, &robot_of(&x), &stick)?;
        rec.log_ghost("nominal", &p.scene, &robot_of(&xn), &stick_n)?;
        if t >= 1 {
            let (xp, step) = &r.steps[t - 1];
            rec.log_scalar(
                "plots/cost_to_go",
                Tail::of(&pre.ctg, nominal, t).eval(&step.x),
            )?;
            rec.log_scalar("plots/nominal_cost_to_go", pre.ctg.value[t])?;
            rec.log_scalar("plots/step_cost", p.cost(t, xp, &step.x))?;
            rec.log_scalar("plots/deviation_rad", (step.x - xn).rows(0, DOF).amax())?;
            rec.log_scalar(
                "plots/violation",
                step.eq_violation.max(step.ineq_violation),
            )?;
        }
    }
    rec.finish()
}

/// The `lgp` artifact's program and solver settings (from its manifest).
pub fn lgp_config_of(artifact: &pipeline::store::Artifact) -> Result<LgpConfig, StageError> {
    LgpConfig::from_config(&artifact.settings("lgp", &lgp_stage::params())).map_err(|e| {
        StageError::Input {
            artifact: "lgp".into(),
            message: format!("its manifest's config: {e}"),
        }
    })
}

impl Stage for Mpc {
    fn name(&self) -> &'static str {
        "mpc"
    }
    /// 2: refined paths projected onto their constraints, the cost-to-go tilted by their
    /// stationarity residual, rows the nominal cannot meet held at its level.
    /// 3: inactive rows with a multiplier held at the nominal's level too.
    /// 4: one folder per table (`transitions/`, `rollouts/`, `rollout_times/`), recordings in
    /// `recordings/`; transitions v2 (active rows from the QP's duals, flags, z of the refined
    /// path), rollouts v2 (failures as rows, interior violations in `completed`).
    /// 5: a refinement polish counts by its violation, not by its inner loop's convergence
    /// (the same settings refine differently); KODP with the rows' curvature.
    fn version(&self) -> u32 {
        5
    }
    fn params(&self) -> Vec<ParamSpec> {
        params()
    }
    fn inputs(&self) -> Vec<&'static str> {
        vec!["scenes", "skeletons", "lgp"]
    }
    fn shard_inputs(&self) -> Vec<&'static str> {
        vec!["lgp"]
    }
    fn shards(&self, _config: &StageConfig, inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        let lgp = inputs.get("lgp")?;
        Ok(lgp
            .table_files(schemas::solutions::NAME)
            .iter()
            .map(|f| ShardSpec {
                id: f.shard.clone(),
                items: 1,
                params: serde_json::json!({}),
            })
            .collect())
    }
    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        let cfg = MpcStageConfig::from_config(ctx.config)?;
        let lgp_art = ctx.inputs.get("lgp")?;
        let lgp_cfg = lgp_config_of(lgp_art)?;
        let skeletons = lgp_stage::skeletons::read_skeletons(ctx.inputs.get("skeletons")?)?;
        let name = ctx.shard.id.as_str();
        let solutions = lgp_stage::read_solutions_file(lgp_art, name)?;
        // The scenes shard of the same id holds these solutions' scenes.
        let scenes = pipeline::stage::read_shard_table(
            ctx.inputs.get("scenes")?,
            name,
            &schemas::scenes::schema(),
            schemas::scenes::from_batch,
        )?;
        let scene_of: BTreeMap<(&str, u32), &SceneRow> = scenes
            .iter()
            .map(|s| ((s.split.as_str(), s.scene), s))
            .collect();
        let (mut transitions, mut summaries, mut times) = (Vec::new(), Vec::new(), Vec::new());
        for row in solutions.iter().filter(|r| r.feasible) {
            ctx.cancel.check()?;
            let scene = *scene_of
                .get(&(row.split.as_str(), row.scene))
                .ok_or_else(|| StageError::Input {
                    artifact: "scenes".into(),
                    message: format!(
                        "scenes shard `{name}` has no {} scene {} (solved in the lgp artifact)",
                        row.split, row.scene
                    ),
                })?;
            let sk = skeletons
                .iter()
                .find(|s| s.skeleton == row.skeleton)
                .ok_or_else(|| StageError::Input {
                    artifact: "skeletons".into(),
                    message: format!("no skeleton {}", row.skeleton),
                })?;
            let pre = prepare(scene, sk, row, &lgp_cfg, &cfg).map_err(|e| StageError::Input {
                artifact: "lgp".into(),
                message: format!("shard `{name}`: {e}"),
            })?;
            let pre = match pre {
                Ok(pre) => pre,
                Err(reason) => {
                    summaries.push(failed_rollout_row(
                        scene,
                        row.skeleton,
                        cfg.noise_std,
                        row.cost,
                        reason,
                    ));
                    continue;
                }
            };
            for k in 0..cfg.rollouts as u32 {
                let r = rollout(
                    &pre.problem,
                    &pre.solution.path,
                    &pre.ctg,
                    &pre.steps,
                    cfg.noise_std,
                    rollout_seed(scene, row.skeleton, k),
                    &cfg.mpc,
                );
                let summary = rollout_row(scene, row.skeleton, k, cfg.noise_std, &pre, &r);
                if k == 0 && scene.scene < cfg.record {
                    let file = ctx.recording_path(&format!(
                        "{}-{}-{:05}-sk{:02}",
                        ctx.shard.id, scene.split, scene.scene, row.skeleton
                    ))?;
                    let title = format!(
                        "{} scene {} · skeleton {} [{}] · noise {} rad · {} · final touch {:.1} mm · largest violation {:.1e} · deviation {:.3} rad",
                        scene.split,
                        scene.scene,
                        row.skeleton,
                        sk.actions.join(", "),
                        cfg.noise_std,
                        if summary.completed {
                            "completed"
                        } else {
                            "NOT completed"
                        },
                        summary.final_touch_m * 1e3,
                        summary.max_eq_violation.max(summary.max_ineq_violation),
                        summary.max_deviation_rad
                    );
                    let id = format!(
                        "mpc-{}-{}-{}-{}",
                        ctx.key, scene.split, scene.scene, row.skeleton
                    );
                    record_rollout(&file, &id, &pre, &r, &title)
                        .map_err(|e| StageError::failed("mpc", e))?;
                }
                transitions.extend(transition_rows(scene, row.skeleton, k, &pre, &r));
                times.push(RolloutTimeRow {
                    split: scene.split.clone(),
                    scene: scene.scene,
                    skeleton: row.skeleton,
                    rollout: k,
                    step_ms: r.step_ms.clone(),
                });
                summaries.push(summary);
            }
        }
        let fail = |e: schemas::SchemaError| StageError::failed("mpc", e);
        ctx.write_tables(&[
            (
                &table::schema(),
                &table::to_batch(&transitions).map_err(fail)?,
            ),
            (
                &table::rollouts_schema(),
                &table::rollouts_to_batch(&summaries).map_err(fail)?,
            ),
            (
                &table::times_schema(),
                &table::times_to_batch(&times).map_err(fail)?,
            ),
        ])
    }
}
