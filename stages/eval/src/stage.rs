//! The `eval` stage's run, in the worker (the declaration is `eval_stage`): one block of a
//! split's scenes, its episodes run together (`crate::execute`) and written as the
//! `episodes` table, one MCAP file, and Rerun recordings of the first few.

use std::collections::BTreeMap;
use std::sync::Arc;

use dataset::{Dataset, DatasetConfig, Example, Sources};
use eval_stage::{Block, EvalConfig, MCAP_DIR, NAME};
use learn::predict::{Predictor, SkeletonPlan};
use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
};
use schemas::episodes::{EpisodeRow, NO_SKELETON};
use sim::mcap_log::{EpisodeInfo, McapLog, TraceStep};
use sim::physics::SimConfig;
use sim::replay::{Criteria, Outcome};
use tch::{Kind, Tensor};
use train_stage::TrainConfig;
use world::{DOF, Scene};

use crate::{Candidate, EpisodeSpec, ExecConfig};

/// The `eval` stage with its run (the worker registers this in place of the declaration).
pub struct Eval;

pub fn stage() -> Arc<dyn Stage> {
    Arc::new(Eval)
}

impl Stage for Eval {
    fn name(&self) -> &'static str {
        NAME
    }
    fn version(&self) -> u32 {
        eval_stage::Declaration.version()
    }
    fn params(&self) -> Vec<ParamSpec> {
        eval_stage::params()
    }
    fn inputs(&self) -> Vec<&'static str> {
        eval_stage::Declaration.inputs()
    }
    fn shard_inputs(&self) -> Vec<&'static str> {
        eval_stage::Declaration.shard_inputs()
    }
    fn uses_seed(&self) -> bool {
        true
    }
    fn needs_worker(&self) -> bool {
        true
    }
    fn shards(&self, config: &StageConfig, inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        eval_stage::Declaration.shards(config, inputs)
    }
    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        run(ctx)
    }
}

fn fail(e: impl std::fmt::Display) -> StageError {
    StageError::failed(NAME, e)
}

/// The training run's settings, as its artifact's manifest records them.
fn train_config(train: &pipeline::store::Artifact) -> Result<TrainConfig, StageError> {
    TrainConfig::from_config(&train.settings("train", &train_stage::params())).map_err(|e| {
        StageError::Input {
            artifact: "train".into(),
            message: format!("its manifest's settings: {e}"),
        }
    })
}

/// An episode's noise seed: its scene and skeleton (scene-level episodes: skeleton `NO_SKELETON`).
fn episode_seed(scene: u32, skeleton: u32) -> u64 {
    (u64::from(scene) << 32) | u64::from(skeleton)
}

/// What a row needs besides the outcome.
struct Meta {
    scene: u32,
    /// Of the skeleton executed last.
    example: Option<usize>,
    z: f64,
    switches: usize,
    restarts: usize,
}

fn run(ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
    let cfg = EvalConfig::from_config(ctx.config)?;
    let block = Block::of(ctx.shard)?;
    let open_loop = cfg.mode == "open_loop";
    let train = ctx.inputs.get("train")?;
    let tcfg = train_config(train)?;
    let scenes_art = ctx.inputs.get("scenes")?;
    let sources = Sources {
        scenes: scenes_art.clone(),
        skeletons: ctx.inputs.get("skeletons")?.clone(),
        lgp: ctx.inputs.get("lgp")?.clone(),
        mpc: None,
    };
    let ds = Dataset::open(
        sources,
        DatasetConfig {
            split: Some(cfg.split.clone()),
            prefetch: false,
            lgp_paths: open_loop,
            grasp_end1: tcfg.grasp_end1,
            ..DatasetConfig::default()
        },
    )
    .map_err(fail)?;
    let examples: Vec<Example> = ds
        .read_shard(&block.shard)
        .map_err(fail)?
        .into_iter()
        .filter(|e| (block.first..block.end).contains(&e.scene))
        .collect();
    let scene_rows = pipeline::stage::read_shard_table(
        scenes_art,
        &block.shard,
        &schemas::scenes::schema(),
        schemas::scenes::from_batch,
    )?;
    let worlds: BTreeMap<u32, Scene> = scene_rows
        .iter()
        .filter(|r| r.split == cfg.split && (block.first..block.end).contains(&r.scene))
        .map(|r| (r.scene, scenes::world_scene(r)))
        .collect();
    let mut by_scene: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, e) in examples.iter().enumerate() {
        by_scene.entry(e.scene).or_default().push(i);
    }
    for s in block.first..block.end {
        if !worlds.contains_key(&s) || !by_scene.contains_key(&s) {
            return Err(StageError::Input {
                artifact: "scenes".into(),
                message: format!(
                    "{} scene {s} of shard {} has no scene row or no skeletons",
                    cfg.split, block.shard
                ),
            });
        }
    }
    let crit = Criteria {
        grasp_reach_m: cfg.grasp_reach,
        goal_m: cfg.goal_radius,
        slip_m: cfg.slip,
        finger_opening_m: cfg.finger_opening,
    };
    let sim_cfg = SimConfig {
        jaws_align: cfg.jaws_align,
        ..SimConfig::default()
    };
    let (variant, train_seed) = if open_loop {
        ("lgp".to_string(), 0)
    } else {
        (tcfg.variant.clone(), tcfg.seed)
    };
    let ctx_progress = |n: u64, note: &str| ctx.progress(n, note);
    // Ω's outputs on every skeleton (learnt modes only).
    let mut predictions: Vec<schemas::episodes::PredictionRow> = Vec::new();
    let results: Vec<(Meta, Outcome, Vec<TraceStep>)> = if open_loop {
        replay_all(ctx, &cfg, &examples, &worlds, sim_cfg, &crit)?
    } else {
        tch::set_num_threads(cfg.threads);
        let dev = learn::train::device(NAME, &cfg.device)?;
        let image_size = i64::from(examples[0].width);
        let mut model_cfg = learn::train::model_config(&tcfg, image_size)?;
        // Rules of execution on a target the model was trained with: (on, what it does, the
        // train setting it needs, whether the model has it).
        let e = model_cfg.energy;
        let reach = format!(
            "eval.handover_reach = {} sets how far a handover's grasp may reach on the rule",
            cfg.handover_reach
        );
        let rules = [
            (
                cfg.hold_turn,
                "eval.hold_turn = true keeps a handover holder's turn on the holder target",
                "target_rigid_reach_handover",
                e.rigid_reach_handover,
            ),
            (
                cfg.handover_reach > 0.0,
                &reach,
                "target_rigid_reach_handover",
                e.rigid_reach_handover,
            ),
            (
                cfg.handover_half_turn,
                "eval.handover_half_turn = true turns a handover's grasp on the rigid target",
                "target_rigid_handover",
                e.rigid_handover,
            ),
        ];
        if let Some((_, what, rule, _)) = rules.iter().find(|(on, _, _, has)| *on && !*has) {
            return Err(StageError::Input {
                artifact: "train".into(),
                message: format!("{what} of train.{rule}, and this model was trained without it"),
            });
        }
        model_cfg.energy.rigid_hold_turn |= cfg.hold_turn;
        model_cfg.energy.rigid_half_turn |= cfg.handover_half_turn;
        if cfg.handover_reach > 0.0 {
            model_cfg.energy.handover_reach_m = cfg.handover_reach;
        }
        let ckpt = train
            .manifest
            .files
            .iter()
            .find(|f| f.name == train_stage::BEST_CHECKPOINT)
            .ok_or_else(|| StageError::Input {
                artifact: "train".into(),
                message: format!("no {}", train_stage::BEST_CHECKPOINT),
            })?;
        let path = pipeline::stage::verified_input(train, ckpt)?;
        let pred =
            Predictor::load(model_cfg, &path, tcfg.r, dev).map_err(|e| StageError::Input {
                artifact: "train".into(),
                message: format!("{}: {e}", path.display()),
            })?;
        // Ω once per scene, on every skeleton of it.
        let mut plans: Vec<Option<SkeletonPlan>> = (0..examples.len()).map(|_| None).collect();
        for idx in by_scene.values() {
            let imgs: Vec<Tensor> = idx
                .iter()
                .flat_map(|&i| {
                    let e = &examples[i];
                    e.images.iter().map(move |im| {
                        Tensor::from_slice(im).reshape([
                            dataset::CHANNELS as i64,
                            i64::from(e.height),
                            i64::from(e.width),
                        ])
                    })
                })
                .collect();
            let ids: Vec<Vec<i64>> = idx
                .iter()
                .map(|&i| {
                    examples[i]
                        .actions
                        .iter()
                        .map(|a| i64::from(a.id()))
                        .collect()
                })
                .collect();
            let images = Tensor::stack(&imgs, 0).to_kind(Kind::Float);
            for (&i, p) in idx.iter().zip(pred.plan(&images, &ids)) {
                plans[i] = Some(p);
            }
        }
        for (e, p) in examples.iter().zip(&plans) {
            let p = p.as_ref().expect("a plan per example");
            predictions.push(schemas::episodes::PredictionRow {
                split: e.split.clone(),
                scene: e.scene,
                skeleton: e.skeleton,
                length: e.actions.len() as u32,
                lgp_feasible: e.feasible,
                lgp_cost: e.v1_star,
                // The label the model's z was trained towards.
                z_star: learn::model::z_label(e.z_star, tcfg.z_temperature),
                z: p.z,
                v_bar: p.v_bar[0],
                beta: tcfg.beta,
            });
        }
        ctx.cancel.check()?;
        // The episodes: one per LGP-feasible skeleton, or one per scene over the skeletons
        // predicted feasible.
        let scene_level = cfg.mode != "skeletons";
        let mut groups: Vec<(u32, Vec<usize>)> = Vec::new();
        for (&s, idx) in &by_scene {
            if scene_level {
                let cands = idx
                    .iter()
                    .copied()
                    .filter(|&i| plans[i].as_ref().is_some_and(|p| p.z > tcfg.beta))
                    .collect();
                groups.push((s, cands));
            } else {
                groups.extend(
                    idx.iter()
                        .filter(|&&i| examples[i].feasible)
                        .map(|&i| (s, vec![i])),
                );
            }
        }
        let recs = recordings(
            ctx,
            &cfg,
            groups.iter().map(|(s, g)| {
                let k = g
                    .first()
                    .filter(|_| !scene_level)
                    .map(|&i| examples[i].skeleton);
                episode_id(&cfg, *s, k)
            }),
        )?;
        let specs: Vec<EpisodeSpec<'_>> = groups
            .iter()
            .enumerate()
            .map(|(n, (s, g))| EpisodeSpec {
                scene: worlds[s],
                candidates: g
                    .iter()
                    .map(|&i| Candidate {
                        skeleton: examples[i].skeleton,
                        actions: examples[i].actions.clone(),
                        plan: plans[i].as_ref().expect("a plan"),
                    })
                    .collect(),
                seed: episode_seed(
                    *s,
                    if scene_level {
                        NO_SKELETON
                    } else {
                        examples[g[0]].skeleton
                    },
                ),
                rec: recs.get(n).and_then(Option::as_ref),
            })
            .collect();
        let exec = ExecConfig {
            max_dq_rad: cfg.max_dq,
            converged_dq_rad: cfg.converged_dq,
            phase_steps: cfg.phase_steps,
            noise_std: cfg.disturbance,
            seed: ctx.config.seed,
            restarts: if cfg.mode == "restarts" {
                cfg.restarts
            } else {
                0
            },
            joint_limits: cfg.joint_limits,
            trace: cfg.mcap,
            script: (cfg.mode == "switching").then(crate::Script::fig3),
        };
        ctx_progress(0, &format!("{} episodes", specs.len()));
        let out = crate::execute(&pred, &specs, &exec, sim_cfg, &crit);
        drop(specs);
        for (n, rec) in recs.into_iter().enumerate() {
            if let Some(rec) = rec {
                let o = &out[n].outcome;
                rec.log_text("outcome", &format!("{o:?}"))
                    .and_then(|()| rec.finish())
                    .map_err(fail)?;
            }
        }
        groups
            .iter()
            .zip(out)
            .map(|((s, g), r)| {
                let example = r.chosen.map(|c| g[c]);
                (
                    Meta {
                        scene: *s,
                        example,
                        z: example
                            .and_then(|i| plans[i].as_ref())
                            .map_or(f64::NAN, |p| p.z),
                        switches: r.switches,
                        restarts: r.restarts,
                    },
                    r.outcome,
                    r.trace,
                )
            })
            .collect()
    };
    ctx.cancel.check()?;
    let rows: Vec<EpisodeRow> = results
        .iter()
        .map(|(m, o, _)| {
            let e = m.example.map(|i| &examples[i]);
            EpisodeRow {
                split: cfg.split.clone(),
                scene: m.scene,
                skeleton: e.map_or(NO_SKELETON, |e| e.skeleton),
                length: e.map_or(0, |e| e.actions.len() as u32),
                actions: e.map_or_else(String::new, |e| crate::joined(&e.actions)),
                lgp_feasible: e.is_some_and(|e| e.feasible),
                variant: variant.clone(),
                train_seed,
                disturbance: cfg.disturbance,
                mode: cfg.mode.clone(),
                success: o.success,
                final_distance_m: o.final_distance_m,
                phases_completed: o.phases_completed as u32,
                steps: o.steps as u32,
                switches: m.switches as u32,
                restarts: m.restarts as u32,
                z: m.z,
                goal_pressed: o.goal_pressed,
                failure: o.failure.clone(),
            }
        })
        .collect();
    if cfg.mcap {
        let dir = ctx.out_dir.join(MCAP_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| fail(format!("{}: {e}", dir.display())))?;
        let mut log = McapLog::create(&dir.join(format!("{}.mcap", ctx.shard.id)), sim_cfg.dt)
            .map_err(fail)?;
        for ((m, o, trace), row) in results.iter().zip(&rows) {
            let w = &worlds[&m.scene];
            let g = w.goal();
            let info = EpisodeInfo {
                id: episode_id(
                    &cfg,
                    m.scene,
                    (cfg.mode == "skeletons" || open_loop).then_some(row.skeleton),
                ),
                split: cfg.split.clone(),
                scene: m.scene,
                mode: cfg.mode.clone(),
                variant: variant.clone(),
                disturbance: cfg.disturbance,
                goal: [g.x, g.y, g.z],
                stick_length_m: w.stick_length_m,
            };
            log.episode(&info, trace, o).map_err(fail)?;
        }
        log.finish().map_err(fail)?;
    }
    let batch = schemas::episodes::to_batch(&rows).map_err(fail)?;
    if predictions.is_empty() {
        return ctx.write_table(&schemas::episodes::schema(), batch);
    }
    let pb = schemas::episodes::predictions_to_batch(&predictions).map_err(fail)?;
    ctx.write_tables(&[
        (&schemas::episodes::schema(), &batch),
        (&schemas::episodes::predictions_schema(), &pb),
    ])
}

/// The id of an episode: `<split>-<scene>-sk<skeleton>` for one skeleton's, `<split>-<scene>`
/// for a scene-level one.
fn episode_id(cfg: &EvalConfig, scene: u32, skeleton: Option<u32>) -> String {
    match skeleton {
        Some(k) => format!("{}-{scene:05}-sk{k:02}", cfg.split),
        None => format!("{}-{scene:05}", cfg.split),
    }
}

/// Recordings of the first `cfg.record` episodes.
fn recordings(
    ctx: &ShardCtx<'_>,
    cfg: &EvalConfig,
    ids: impl Iterator<Item = String>,
) -> Result<Vec<Option<viz::Recording>>, StageError> {
    ids.take(cfg.record)
        .map(|id| {
            let path = ctx.recording_path(&id)?;
            viz::Recording::create("tampkit-eval", &format!("{}-{id}", ctx.key), &path)
                .map(Some)
                .map_err(fail)
        })
        .collect()
}

/// The open-loop replay of every LGP-feasible skeleton's path.
fn replay_all(
    ctx: &ShardCtx<'_>,
    cfg: &EvalConfig,
    examples: &[Example],
    worlds: &BTreeMap<u32, Scene>,
    sim_cfg: SimConfig,
    crit: &Criteria,
) -> Result<Vec<(Meta, Outcome, Vec<TraceStep>)>, StageError> {
    let feasible: Vec<usize> = (0..examples.len())
        .filter(|&i| examples[i].feasible)
        .collect();
    let recs = recordings(
        ctx,
        cfg,
        feasible
            .iter()
            .map(|&i| episode_id(cfg, examples[i].scene, Some(examples[i].skeleton))),
    )?;
    let q0 = world::q_home();
    let mut out = Vec::with_capacity(feasible.len());
    for (n, &i) in feasible.iter().enumerate() {
        ctx.cancel.check()?;
        let e = &examples[i];
        let path: Vec<[f64; DOF]> = e
            .lgp_q
            .chunks_exact(DOF)
            .map(|c| c.try_into().expect("DOF values"))
            .collect();
        let rec = recs.get(n).and_then(Option::as_ref);
        let (o, trace) = sim::replay::replay_traced(
            &worlds[&e.scene],
            &e.actions,
            &q0,
            &path,
            sim_cfg,
            crit,
            rec,
            cfg.mcap.then_some(e.skeleton),
        )
        .map_err(fail)?;
        if let Some(rec) = rec {
            rec.log_text("outcome", &format!("{o:?}")).map_err(fail)?;
        }
        out.push((
            Meta {
                scene: e.scene,
                example: Some(i),
                z: f64::NAN,
                switches: 0,
                restarts: 0,
            },
            o,
            trace,
        ));
    }
    for rec in recs.into_iter().flatten() {
        rec.finish().map_err(fail)?;
    }
    Ok(out)
}
