//! The `lgp` stage: every scene × skeleton solved by the trajectory optimiser, written as the
//! `solutions` table (`schemas::solutions`), with wall-clock solve times beside it.
//!
//! One shard per `scenes` shard file (a block of scenes of one split), every skeleton for
//! each scene. The initialisations' seeds derive from the scene's own seed and the skeleton,
//! so a row depends on nothing but its scene, its skeleton and the config: not on the thread
//! count, nor on which shards a resumed run recomputes. A sample of solutions (every skeleton
//! of the first `record` scenes of each split) is written as Rerun recordings
//! `<shard>-<split>-<scene>-sk<k>.rrd`: the arms, stick and goal along the path on a `step`
//! timeline and the solver's cost and violations on an `iteration` timeline under `plots/`.
//! The `skeletons` stage ([`skeletons`]) writes the action sequences it reads.

pub mod skeletons;
#[cfg(test)]
mod tests;

use std::time::Instant;

use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
    derive_seed,
};
use schemas::scenes::SceneRow;
use schemas::skeletons::{ActionId, SkeletonRow};
use schemas::solutions::{self as table, SolutionRow, SolveTimeRow};
use world::kinematics::{DOF, fk};

use lgp::logic::{self, Geometric};
use lgp::nlp::{self, NlpConfig, PhaseEnd, Problem, S, State};
use lgp::rows::{self, RowId};
use lgp::solver::{self, Select, Solution, SolverConfig, Status};

pub struct Lgp;

/// The program and solver settings of a resolved `lgp` config.
#[derive(Debug, Clone)]
pub struct LgpConfig {
    pub nlp: NlpConfig,
    pub solver: SolverConfig,
    pub cost_scale: f64,
}

impl LgpConfig {
    pub fn from_config(c: &StageConfig) -> Result<Self, StageError> {
        Ok(Self {
            nlp: NlpConfig {
                steps_per_phase: c.usize("steps_per_phase")?,
                control_weight: c.float("control_weight")?,
                rest_weight: c.float("rest_weight")?,
                home_weight: c.float("home_weight")?,
                collision_margin_m: c.float("collision_margin")?,
                cull_m: c.float("collision_cull")?,
                grasp_margin_m: c.float("grasp_margin")?,
                collision_substeps: c.usize("collision_substeps")?,
            },
            solver: SolverConfig {
                inits: c.usize("inits")?,
                keyframe_inits: c.usize("keyframe_inits")?,
                init_noise_rad: c.float("init_noise")?,
                max_outer: c.usize("max_outer")?,
                max_inner: c.usize("max_inner")?,
                mu0: c.float("mu0")?,
                mu_factor: c.float("mu_factor")?,
                eq_tol: c.float("eq_tol")?,
                ineq_tol: c.float("ineq_tol")?,
                step_tol: c.float("step_tol")?,
                decrease_tol: c.float("decrease_tol")?,
                max_step: c.float("max_step")?,
                stall_after: c.usize("stall_after")?,
                stall_ratio: c.float("stall_ratio")?,
                restart_below: c.float("restart_below")?,
                select: {
                    let name = c.str("select")?;
                    Select::parse(name).ok_or_else(|| StageError::Config {
                        stage: "lgp".into(),
                        message: format!("select = `{name}`: not one of {:?}", Select::NAMES),
                    })?
                },
            },
            cost_scale: c.float("cost_scale")?,
        })
    }
}

/// The stage's parameters, with the program's and solver's defaults.
pub fn params() -> Vec<ParamSpec> {
    let (n, s) = (NlpConfig::default(), SolverConfig::default());
    vec![
        ParamSpec::int(
            "steps_per_phase",
            2,
            200,
            n.steps_per_phase as i64,
            "T, steps per phase (dt = 0.1 s)",
        ),
        ParamSpec::float(
            "control_weight",
            1e-6,
            1e6,
            n.control_weight,
            "weight of ‖q_t − q_{t−1}‖² (R = weight · I)",
        ),
        ParamSpec::float(
            "rest_weight",
            1.0,
            1e6,
            n.rest_weight,
            "factor on the control weight at a phase's last step (coming to rest)",
        ),
        ParamSpec::float(
            "home_weight",
            0.0,
            1e3,
            n.home_weight,
            "weight of ‖q_t − q_home‖²",
        ),
        ParamSpec::float(
            "collision_margin",
            0.0,
            0.1,
            n.collision_margin_m,
            "required clearance between bodies (m)",
        ),
        ParamSpec::float(
            "collision_cull",
            0.0,
            1.0,
            n.cull_m,
            "pairs farther apart are not constraints at a step (m)",
        ),
        ParamSpec::int(
            "collision_substeps",
            0,
            16,
            n.collision_substeps as i64,
            "interior points per step whose collisions are constraints too",
        ),
        ParamSpec::float(
            "grasp_margin",
            0.0,
            0.5,
            n.grasp_margin_m,
            "a grasp keeps this far from the stick's ends (m)",
        ),
        ParamSpec::int(
            "inits",
            1,
            64,
            s.inits as i64,
            "initialisations of the path tried in order until one is feasible (0: the keyframes)",
        ),
        ParamSpec::int(
            "keyframe_inits",
            1,
            4096,
            s.keyframe_inits as i64,
            "initialisations of the keyframe problem tried until one is feasible",
        ),
        ParamSpec::float(
            "init_noise",
            0.0,
            3.0,
            s.init_noise_rad,
            "std of the seeded noise on q_home of initialisations ≥ 1 (rad)",
        ),
        ParamSpec::int(
            "max_outer",
            1,
            100,
            s.max_outer as i64,
            "augmented-Lagrangian iterations",
        ),
        ParamSpec::int(
            "max_inner",
            1,
            1000,
            s.max_inner as i64,
            "Gauss–Newton iterations per augmented-Lagrangian iteration",
        ),
        ParamSpec::float("mu0", 1e-6, 1e9, s.mu0, "initial penalty μ"),
        ParamSpec::float(
            "mu_factor",
            1.0,
            1e3,
            s.mu_factor,
            "μ's growth per augmented-Lagrangian iteration",
        ),
        ParamSpec::float(
            "eq_tol",
            1e-9,
            1.0,
            s.eq_tol,
            "feasible: every |h_eq| ≤ this",
        ),
        ParamSpec::float(
            "ineq_tol",
            1e-9,
            1.0,
            s.ineq_tol,
            "feasible: every h_ineq ≤ this",
        ),
        ParamSpec::float(
            "step_tol",
            1e-12,
            1.0,
            s.step_tol,
            "inner convergence: largest step entry",
        ),
        ParamSpec::float(
            "decrease_tol",
            0.0,
            1.0,
            s.decrease_tol,
            "inner convergence: the merit's relative decrease in one step",
        ),
        ParamSpec::float(
            "max_step",
            1e-4,
            10.0,
            s.max_step,
            "largest entry of one Gauss–Newton step",
        ),
        ParamSpec::int(
            "stall_after",
            1,
            100,
            s.stall_after as i64,
            "from this outer iteration on, a stalled initialisation ends",
        ),
        ParamSpec::float(
            "stall_ratio",
            0.0,
            1.0,
            s.stall_ratio,
            "stalled: an outer iteration keeps more than this fraction of the violation",
        ),
        ParamSpec::float(
            "restart_below",
            0.0,
            1e3,
            s.restart_below,
            "further initialisations only while the best violation is below this",
        ),
        ParamSpec::choice(
            "select",
            &Select::NAMES,
            s.select.name(),
            "the reported path: the first feasible initialisation, or the cheapest feasible of all",
        ),
        ParamSpec::float("cost_scale", 1e-6, 1e6, 1.0, "z* = exp(−V_1*/cost_scale)"),
        ParamSpec::int(
            "record",
            0,
            1_000_000,
            1,
            "first scenes of each split whose solutions (all skeletons) are recorded",
        ),
    ]
}

pub fn stage() -> std::sync::Arc<dyn Stage> {
    std::sync::Arc::new(Lgp)
}

/// The geometric meaning of a skeleton row's actions, by name in the logic domain.
pub fn skeleton_actions(row: &SkeletonRow) -> Result<Vec<Geometric>, String> {
    let d = logic::domain();
    row.actions
        .iter()
        .map(|name| {
            d.iter()
                .find(|a| a.name == name)
                .map(|a| a.geometric)
                .ok_or_else(|| format!("skeleton {}: unknown action `{name}`", row.skeleton))
        })
        .collect()
}

/// A skeleton row's actions by their stable ids.
pub fn skeleton_action_ids(row: &SkeletonRow) -> Result<Vec<ActionId>, String> {
    row.action_ids
        .iter()
        .map(|&a| {
            ActionId::from_id(a)
                .ok_or_else(|| format!("skeleton {}: unknown action id {a}", row.skeleton))
        })
        .collect()
}

/// The problem of one scene and skeleton.
pub fn problem(
    scene: &SceneRow,
    skeleton: &SkeletonRow,
    cfg: &LgpConfig,
) -> Result<Problem, String> {
    let phases = nlp::phases(&skeleton_actions(skeleton)?)?;
    Ok(Problem::new(
        scenes::world_scene(scene),
        phases,
        cfg.nlp.clone(),
    ))
}

/// The seed of a scene × skeleton's initialisations.
pub fn solve_seed(scene: &SceneRow, skeleton: u32) -> u64 {
    derive_seed(scene.seed, &["lgp", &skeleton.to_string()])
}

/// The report of a solved path: final touch distance and smallest collision distance (all
/// pairs, uncull'd) over its steps.
pub fn path_report(p: &Problem, path: &[State]) -> (f64, f64) {
    let mut sc = nlp::StepConstraints::default();
    let mut touch = f64::NAN;
    let mut min_d = f64::INFINITY;
    for t in 1..=path.len() {
        p.constraints(
            t,
            p.prev(path, t),
            &path[t - 1],
            Some(f64::INFINITY),
            &mut sc,
        );
        min_d = min_d.min(sc.min_distance_m);
        if t == path.len() {
            touch = sc.touch_distance_m.unwrap_or(f64::NAN);
        }
    }
    (touch, min_d)
}

/// The grasp parameters of a path: s at the end of every grasp phase.
pub fn grasp_params(p: &Problem, path: &[State]) -> Vec<f64> {
    let t_len = p.cfg.steps_per_phase;
    p.phases
        .iter()
        .enumerate()
        .filter(|(_, ph)| matches!(ph.end, PhaseEnd::Grasp { .. }))
        .map(|(k, _)| path[(k + 1) * t_len - 1][S])
        .collect()
}

/// One solution as a table row.
pub fn solution_row(
    scene: &SceneRow,
    skeleton: &SkeletonRow,
    p: &Problem,
    s: &Solution,
    cost_scale: f64,
) -> SolutionRow {
    let (touch, min_d) = path_report(p, &s.path);
    let feasible = s.status == Status::Feasible;
    let flat = flatten_multipliers(&s.multipliers);
    SolutionRow {
        split: scene.split.clone(),
        scene: scene.scene,
        skeleton: skeleton.skeleton,
        length: skeleton.actions.len() as u32,
        status: s.status.as_str().to_string(),
        feasible,
        cost: s.cost,
        z: if feasible {
            (-s.cost / cost_scale).exp()
        } else {
            0.0
        },
        eq_violation: s.eq_violation,
        ineq_violation: s.ineq_violation,
        touch_distance_m: touch,
        min_distance_m: min_d,
        iterations: s.iterations,
        init: s.init,
        steps: s.path.len() as u32,
        q: s.path
            .iter()
            .flat_map(|x| x.iter().take(DOF).copied())
            .collect(),
        s: s.path.iter().map(|x| x[S]).collect(),
        grasp_s: grasp_params(p, &s.path),
        multiplier_step: flat.iter().map(|m| m.0).collect(),
        multiplier_row: flat.iter().map(|m| m.1.label()).collect(),
        multiplier: flat.iter().map(|m| m.2).collect(),
    }
}

/// Multipliers as (step, row, value), by step, equalities before inequalities, each by row.
pub fn flatten_multipliers(m: &solver::Multipliers) -> Vec<(u32, RowId, f64)> {
    let mut out = Vec::new();
    for (i, (eq, ineq)) in m.eq.iter().zip(&m.ineq).enumerate() {
        out.extend(eq.iter().chain(ineq).map(|(id, v)| (i as u32 + 1, *id, *v)));
    }
    out
}

/// The multipliers of a row, per step; an error names the solution and what is wrong: a label
/// that is no row of this build, a step outside the path, or a row given twice at one step.
pub fn row_multipliers(row: &SolutionRow) -> Result<solver::Multipliers, String> {
    let n = row.steps as usize;
    let what = || {
        format!(
            "{} scene {} skeleton {}",
            row.split, row.scene, row.skeleton
        )
    };
    if row.multiplier_step.len() != row.multiplier_row.len()
        || row.multiplier_row.len() != row.multiplier.len()
    {
        return Err(format!(
            "{}: multiplier columns of different lengths (steps {}, rows {}, values {})",
            what(),
            row.multiplier_step.len(),
            row.multiplier_row.len(),
            row.multiplier.len()
        ));
    }
    let mut m = solver::Multipliers {
        eq: vec![Vec::new(); n],
        ineq: vec![Vec::new(); n],
    };
    for ((t, label), v) in row
        .multiplier_step
        .iter()
        .zip(&row.multiplier_row)
        .zip(&row.multiplier)
    {
        let id = RowId::parse(label).map_err(|e| format!("{}: {e}", what()))?;
        let i = (*t as usize)
            .checked_sub(1)
            .filter(|i| *i < n)
            .ok_or_else(|| {
                format!(
                    "{}: multiplier of `{label}` at step {t}, the path has steps 1..={n}",
                    what()
                )
            })?;
        if id.is_equality() {
            m.eq[i].push((id, *v))
        } else {
            m.ineq[i].push((id, *v))
        }
    }
    for (i, v) in m.eq.iter_mut().chain(m.ineq.iter_mut()).enumerate() {
        v.sort_by_key(|e| e.0);
        if let Some(w) = v.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(format!(
                "{}: two multipliers of `{}` at step {}",
                what(),
                w[0].0,
                i % n + 1
            ));
        }
    }
    Ok(m)
}

/// The path of a row as the arms' configurations q₁..q_{KT}.
pub fn row_q(row: &SolutionRow) -> Vec<[f64; DOF]> {
    row.q
        .chunks_exact(DOF)
        .map(|c| c.try_into().expect("DOF values"))
        .collect()
}

/// The path of a row, as states.
pub fn row_path(row: &SolutionRow) -> Vec<State> {
    (0..row.steps as usize)
        .map(|t| {
            let mut x = State::zeros();
            x.rows_mut(0, DOF)
                .copy_from_slice(&row.q[t * DOF..(t + 1) * DOF]);
            x[S] = row.s[t];
            x
        })
        .collect()
}

/// Writes one solution's recording.
pub fn record_solution(
    path: &std::path::Path,
    id: &str,
    p: &Problem,
    s: &Solution,
    title: &str,
) -> Result<(), viz::VizError> {
    let rec = viz::Recording::create("tampkit_lgp", id, path)?;
    rec.log_static_world()?;
    rec.log_text("solution", title)?;
    for t in 0..=s.path.len() {
        rec.stream.set_time_sequence("step", t as i64);
        let x = if t == 0 { p.x0 } else { s.path[t - 1] };
        let q: [f64; DOF] = std::array::from_fn(|j| x[j]);
        let robot = fk(&q);
        // At step t the stick hangs as the phase of t says (step 0: resting).
        let stick = if t == 0 {
            p.scene.stick_resting()
        } else {
            p.stick_at(t, p.prev(&s.path, t))
        };
        rec.log_scene(&p.scene, &robot, &stick)?;
    }
    for (i, h) in s.history.iter().enumerate() {
        rec.stream.set_time_sequence("iteration", i as i64);
        rec.log_scalar("plots/cost", h.cost)?;
        rec.log_scalar("plots/eq_violation", h.eq_violation)?;
        rec.log_scalar("plots/ineq_violation", h.ineq_violation.max(0.0))?;
    }
    rec.finish()
}

impl Stage for Lgp {
    fn name(&self) -> &'static str {
        "lgp"
    }
    /// 4: one folder per table (`solutions/`, `solve_times/`), recordings in `recordings/`;
    /// joint 6 in [0.5, 3.0]; the cheapest of 6 path and up to 128 keyframe initialisations.
    fn version(&self) -> u32 {
        4
    }
    fn params(&self) -> Vec<ParamSpec> {
        params()
    }
    fn inputs(&self) -> Vec<&'static str> {
        vec!["scenes", "skeletons"]
    }
    fn shard_inputs(&self) -> Vec<&'static str> {
        vec!["scenes"]
    }
    fn shards(&self, _config: &StageConfig, inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        let scenes = inputs.get("scenes")?;
        Ok(scenes
            .table_files(schemas::scenes::NAME)
            .iter()
            .map(|f| ShardSpec {
                id: f.shard.clone(),
                items: 1,
                params: serde_json::json!({}),
            })
            .collect())
    }
    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        let cfg = LgpConfig::from_config(ctx.config)?;
        let record = ctx.config.usize("record")? as u32;
        let skeletons = skeletons::read_skeletons(ctx.inputs.get("skeletons")?)?;
        let scenes_art = ctx.inputs.get("scenes")?;
        let scenes = pipeline::stage::read_shard_table(
            scenes_art,
            &ctx.shard.id,
            &schemas::scenes::schema(),
            schemas::scenes::from_batch,
        )?;
        let mut rows = Vec::with_capacity(scenes.len() * skeletons.len());
        let mut times = Vec::with_capacity(rows.capacity());
        for scene in &scenes {
            for sk in &skeletons {
                ctx.cancel.check()?;
                let p = problem(scene, sk, &cfg).map_err(|e| StageError::Input {
                    artifact: "skeletons".into(),
                    message: e,
                })?;
                let t0 = Instant::now();
                let sol = solver::solve(&p, &cfg.solver, solve_seed(scene, sk.skeleton));
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let row = solution_row(scene, sk, &p, &sol, cfg.cost_scale);
                if scene.scene < record {
                    let file = ctx.recording_path(&format!(
                        "{}-{}-{:05}-sk{:02}",
                        ctx.shard.id, scene.split, scene.scene, sk.skeleton
                    ))?;
                    let title = format!(
                        "{} scene {} · skeleton {} [{}] · {} · cost {:.4} · eq {:.1e} · touch {:.1} mm",
                        scene.split,
                        scene.scene,
                        sk.skeleton,
                        sk.actions.join(", "),
                        row.status,
                        row.cost,
                        row.eq_violation,
                        row.touch_distance_m * 1e3
                    );
                    let id = format!(
                        "lgp-{}-{}-{}-{}",
                        ctx.key, scene.split, scene.scene, sk.skeleton
                    );
                    record_solution(&file, &id, &p, &sol, &title)
                        .map_err(|e| StageError::failed("lgp", e))?;
                }
                times.push(SolveTimeRow {
                    split: scene.split.clone(),
                    scene: scene.scene,
                    skeleton: sk.skeleton,
                    length: row.length,
                    solve_ms: ms,
                });
                rows.push(row);
            }
        }
        let fail = |e: schemas::SchemaError| StageError::failed("lgp", e);
        ctx.write_tables(&[
            (
                &table::schema(&rows::catalogue()),
                &table::to_batch(&rows).map_err(fail)?,
            ),
            (
                &table::times_schema(),
                &table::times_to_batch(&times).map_err(fail)?,
            ),
        ])
    }
}

/// Reads every solution of an `lgp` artifact, in shard order (see [`read_solutions_file`]).
pub fn read_solutions(
    artifact: &pipeline::store::Artifact,
) -> Result<Vec<SolutionRow>, StageError> {
    let mut out = Vec::new();
    for f in artifact.table_files(table::NAME) {
        out.extend(read_solutions_file(artifact, &f.shard)?);
    }
    Ok(out)
}

/// Reads shard `shard`'s `solutions` file of an `lgp` artifact: hash-checked, schema-checked,
/// written with this build's row catalogue, and every multiplier's label one of this build's
/// rows.
pub fn read_solutions_file(
    artifact: &pipeline::store::Artifact,
    shard: &str,
) -> Result<Vec<SolutionRow>, StageError> {
    let name = pipeline::store::table_file_name(table::NAME, shard);
    let solutions = pipeline::stage::read_file(
        artifact,
        &name,
        &table::schema(&rows::catalogue()),
        table::from_batch,
    )?;
    for r in &solutions {
        row_multipliers(r).map_err(|e| StageError::Input {
            artifact: artifact.manifest.stage.clone(),
            message: format!("{}: {e}", artifact.dir.join(&name).display()),
        })?;
    }
    Ok(solutions)
}
