//! The `train` stage's work (DESIGN.md §8, paper §VI-A): one training run of one variant and
//! seed over the `mpc` artifact's train split, validated after every epoch, the epoch with the
//! lowest validation loss kept and scored on the test split.
//!
//! Determinism: the parameters are drawn from libtorch's generator seeded from the run's seed;
//! every epoch's order is a hash of (seed, epoch, example), not a generator's state; Adam's
//! state is ours ([`crate::adam`]). After each epoch the run writes its parameters, Adam's
//! moments and its metrics so far into the shard's resume directory (write, then rename), so
//! a killed run resumes after its last complete epoch and ends with the same bytes as an
//! uninterrupted one (same thread count, CPU).
//!
//! Outputs (files of the shard): `checkpoints/best.safetensors`, `checkpoints/last.safetensors`
//! (parameters under their PyTorch-style names), `train_metrics/<run>.parquet`,
//! `train_times/<run>.parquet` and `recordings/<run>.rrd` (the curves on an `epoch` timeline).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use dataset::{Batch, Dataset, DatasetConfig, Example, Sources};
use pipeline::{
    Inputs as StageInputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig,
    StageError, derive_seed,
};
use schemas::training::{self as table, MetricsRow, TimeRow};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};
use train_stage::{BEST_CHECKPOINT, LAST_CHECKPOINT, NAME, TrainConfig};

use crate::adam::Adam;
use crate::adapt::AdaptConfig;
use crate::energy::{EnergyConfig, GainRows};
use crate::model::{Inputs, LossConfig, Losses, Model, ModelConfig, Variant};
use crate::reason::ReasonConfig;

/// The stage as the worker registers it: `train_stage`'s declaration, with the training.
pub struct Train;

pub fn stage() -> Arc<dyn Stage> {
    Arc::new(Train)
}

impl Stage for Train {
    fn name(&self) -> &'static str {
        NAME
    }
    fn version(&self) -> u32 {
        train_stage::VERSION
    }
    fn params(&self) -> Vec<ParamSpec> {
        train_stage::params()
    }
    fn inputs(&self) -> Vec<&'static str> {
        train_stage::Declaration.inputs()
    }
    fn shard_inputs(&self) -> Vec<&'static str> {
        train_stage::Declaration.shard_inputs()
    }
    fn needs_worker(&self) -> bool {
        true
    }
    fn shards(
        &self,
        config: &StageConfig,
        inputs: &StageInputs,
    ) -> Result<Vec<ShardSpec>, StageError> {
        train_stage::Declaration.shards(config, inputs)
    }
    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        run(ctx)
    }
}

fn fail(e: impl std::fmt::Display) -> StageError {
    StageError::failed(NAME, e)
}

/// The model's sizes from the settings.
pub fn model_config(c: &TrainConfig, image_size: i64) -> Result<ModelConfig, StageError> {
    let variant = Variant::parse(&c.variant)
        .ok_or_else(|| fail(format!("unknown variant `{}`", c.variant)))?;
    let mut m = ModelConfig::new(variant);
    m.image_size = image_size;
    m.reason = ReasonConfig {
        features: c.cnn_features,
        hidden: c.gru_hidden,
        n_c: c.n_c,
        coords: c.coords,
        keypoints: c.keypoints,
        moments: c.moments,
        skip: c.skip,
        geometry: c.w_scene > 0.0,
        points: c.target_points,
        scene_moments: c.scene_input == "moments",
        grasp_end1: c.grasp_end1,
        ..m.reason
    };
    m.adapt = AdaptConfig {
        n_c: c.n_c,
        hidden: c.adapt_hidden,
        ..m.adapt
    };
    m.energy = EnergyConfig {
        n_c: c.n_c,
        hidden: c.psi_hidden,
        n_e: c.n_e,
        anchored: c.anchored,
        detach_target: c.target_fit == "end",
        rigid_anchor: c.rigid_anchor,
        points: c.target_points,
        affine: c.affine_points,
        action: c.target_action,
        holder: c.target_holder,
        hold_heights: c.target_hold_heights,
        rigid_touch: c.target_rigid,
        rigid_handover: c.target_rigid_handover,
        rigid_grasp: c.target_rigid_grasp,
        rigid_reach: c.target_rigid_reach,
        rigid_reach_handover: c.target_rigid_reach_handover,
        rigid_lever: c.target_rigid_lever,
        rigid_follow: c.target_rigid_follow,
        rigid_lever_ahead: c.target_rigid_lever_ahead,
        rigid_hold_turn: c.target_rigid_hold_turn,
        rigid_half_turn: c.target_rigid_half_turn,
        handover_reach_m: c.target_handover_reach,
        target_gain: c.target_gain,
        gain_rows: match c.target_rows.as_str() {
            "hand" => GainRows::Hand,
            "pose" => GainRows::Pose {
                lever: c.turn_lever,
            },
            _ => GainRows::Tcp,
        },
        ..m.energy
    };
    Ok(m)
}

pub fn loss_config(c: &TrainConfig) -> LossConfig {
    LossConfig {
        r: c.r,
        eta: c.eta,
        gamma: c.gamma,
        w_z: c.w_z,
        w_v: c.w_v,
        v_delta: c.v_delta,
        rest: c.rest,
        w_target: c.w_target,
        idle_start: c.idle_target == "start",
        w_scene: c.w_scene,
        grasp_end1: c.grasp_end1,
        z_temperature: c.z_temperature,
        ..LossConfig::default()
    }
}

/// The device the settings of stage `stage` ask for, or why it cannot be had (the stage's
/// `device` setting named in the error).
pub fn device(stage: &str, name: &str) -> Result<Device, StageError> {
    let fail = |e: String| StageError::failed(stage, e);
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        "cuda" => Err(fail(format!(
            "{stage}.device = \"cuda\", but the linked libtorch sees no CUDA device ({} devices; a CPU-only PyTorch wheel in .venv, or no GPU on this machine); set {stage}.device = \"cpu\"",
            tch::Cuda::device_count()
        ))),
        other => Err(fail(format!("unknown device `{other}`"))),
    }
}

/// Sums over an epoch's batches, turned into a metrics row.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
struct Sums {
    examples: u64,
    feasible: u64,
    trajectories: u64,
    transitions: u64,
    /// Σ over batches of the batch's mean times its count (trajectories or examples).
    l_dq: f64,
    l_z: f64,
    l_v: f64,
    l_end: f64,
    /// Ω's auxiliary scene loss, times the batch's examples.
    #[serde(default)]
    l_scene: f64,
    true_feasible: u64,
    true_infeasible: u64,
}

impl Sums {
    fn add(&mut self, x: &Inputs, l: &Losses, beta: f64) {
        let n_ex = x.lengths.len() as u64;
        let n_traj = (x.n_traj - x.broken_trajectories) as u64;
        self.examples += n_ex;
        self.trajectories += n_traj;
        self.transitions += x.transitions as u64;
        self.l_dq += l.dq.double_value(&[]) * n_traj as f64;
        self.l_v += l.v.double_value(&[]) * n_traj as f64;
        self.l_end += l.end.double_value(&[]) * n_traj as f64;
        self.l_z += l.z.double_value(&[]) * n_ex as f64;
        self.l_scene += l.scene.double_value(&[]) * n_ex as f64;
        let z = Vec::<f64>::try_from(l.z_pred.to_kind(Kind::Double).to_device(Device::Cpu))
            .unwrap_or_default();
        let f = Vec::<f64>::try_from(x.feasible.to_kind(Kind::Double).to_device(Device::Cpu))
            .unwrap_or_default();
        for (z, f) in z.iter().zip(&f) {
            if *f > 0.5 {
                self.feasible += 1;
                self.true_feasible += u64::from(*z > beta);
            } else {
                self.true_infeasible += u64::from(*z <= beta);
            }
        }
    }

    fn row(&self, c: &TrainConfig, epoch: u32, split: &str) -> MetricsRow {
        let per = |s: f64, n: u64| if n == 0 { 0.0 } else { s / n as f64 };
        let rate = |k: u64, n: u64| {
            if n == 0 {
                f64::NAN
            } else {
                k as f64 / n as f64
            }
        };
        let (l_dq, l_z, l_v, l_end, l_scene) = (
            per(self.l_dq, self.trajectories),
            per(self.l_z, self.examples),
            per(self.l_v, self.trajectories),
            per(self.l_end, self.trajectories),
            per(self.l_scene, self.examples),
        );
        MetricsRow {
            variant: c.variant.clone(),
            seed: c.seed,
            epoch,
            split: split.into(),
            examples: self.examples as u32,
            feasible: self.feasible as u32,
            trajectories: self.trajectories as u32,
            transitions: self.transitions as u32,
            loss: l_dq + c.w_z * l_z + c.w_v * l_v + l_end + c.w_scene * l_scene,
            l_dq,
            l_z,
            l_v,
            l_end,
            l_scene,
            true_feasible: rate(self.true_feasible, self.feasible),
            true_infeasible: rate(self.true_infeasible, self.examples - self.feasible),
            best: false,
        }
    }
}

/// What the resume directory records after each complete epoch.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Progress {
    epoch: u32,
    best_epoch: u32,
    best_loss: f64,
    metrics: Vec<Row>,
    times: Vec<(u32, f64, f64)>,
}

/// A metrics row as JSON (the schema's row type is not serde).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Row {
    epoch: u32,
    split: String,
    sums: Sums,
}

const STATE: &str = "state.json";
const BEST: &str = "best.safetensors";

fn epoch_file(epoch: u32) -> String {
    format!("epoch-{epoch:05}.safetensors")
}

/// The examples of one split, in the dataset's order.
fn split_examples(
    sources: &Sources,
    split: &str,
    grasp_end1: bool,
) -> Result<Vec<Example>, StageError> {
    let ds = Dataset::open(
        sources.clone(),
        DatasetConfig {
            split: Some(split.into()),
            grasp_end1,
            ..DatasetConfig::default()
        },
    )
    .map_err(fail)?;
    ds.examples().collect::<Result<Vec<_>, _>>().map_err(fail)
}

/// Consecutive runs of `order` holding at least `batch` trajectories each (the last may hold
/// fewer); infeasible examples, which have none, ride along with their neighbours.
pub fn batches(examples: &[Example], order: &[usize], batch: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    let mut traj = 0usize;
    for &i in order {
        cur.push(i);
        traj += examples[i].trajectories.len();
        if traj >= batch {
            out.push(std::mem::take(&mut cur));
            traj = 0;
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Epoch `epoch`'s order of the train examples: sorted by a hash of (seed, epoch, split,
/// scene, skeleton).
pub fn epoch_order(examples: &[Example], seed: u32, epoch: u32) -> Vec<usize> {
    let (s, e) = (u64::from(seed), epoch.to_string());
    let mut order: Vec<usize> = (0..examples.len()).collect();
    order.sort_by_cached_key(|&i| {
        let x = &examples[i];
        derive_seed(
            s,
            &[
                "train-epoch",
                &e,
                &x.split,
                &x.scene.to_string(),
                &x.skeleton.to_string(),
            ],
        )
    });
    order
}

/// Adam's rate in `epoch` (1-based) of `cfg.lr_schedule`: `cosine` goes from lr in the first
/// epoch to lr·½(1 + cos(π(E − 1)/E)) in the last, E = `cfg.epochs`; `constant` is lr. A
/// function of the epoch alone, so a resumed run trains at the rates of an uninterrupted one.
pub fn epoch_lr(cfg: &TrainConfig, epoch: u32) -> f64 {
    if cfg.lr_schedule == "cosine" {
        let t = f64::from(epoch.saturating_sub(1)) / cfg.epochs as f64;
        cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    } else {
        cfg.lr
    }
}

/// Everything one training run holds.
struct Run<'a> {
    cfg: TrainConfig,
    lc: LossConfig,
    model: Model,
    adam: Adam,
    device: Device,
    image_size: i64,
    ctx: &'a ShardCtx<'a>,
}

impl Run<'_> {
    fn inputs(&self, examples: &[Example], idx: &[usize]) -> Inputs {
        let picked: Vec<Example> = idx.iter().map(|&i| examples[i].clone()).collect();
        let b = Batch::collate(&picked);
        Inputs::new(&b, self.image_size, &self.lc, self.device, Kind::Float)
    }

    /// One epoch of updates; the sums of each batch's losses before its update.
    fn train_epoch(
        &mut self,
        examples: &[Example],
        epoch: u32,
        run_start: (Instant, u32),
    ) -> Result<Sums, StageError> {
        self.adam.lr = epoch_lr(&self.cfg, epoch);
        let order = epoch_order(examples, self.cfg.seed, epoch);
        let bs = batches(examples, &order, self.cfg.batch);
        let mut sums = Sums::default();
        let t0 = Instant::now();
        let mut last_note = Instant::now();
        for (b, idx) in bs.iter().enumerate() {
            self.ctx.cancel.check()?;
            let x = self.inputs(examples, idx);
            let l = self.model.losses(&x, &self.lc);
            self.adam.backward_step(&l.total);
            let loss = l.total.double_value(&[]);
            if !loss.is_finite() {
                return Err(fail(format!(
                    "epoch {epoch}, batch {}: the loss is {loss} (lr = {} too large?)",
                    b + 1,
                    self.adam.lr
                )));
            }
            sums.add(&x, &l, self.cfg.beta);
            if last_note.elapsed().as_secs_f64() >= 1.0 || b + 1 == bs.len() {
                last_note = Instant::now();
                let per_batch = t0.elapsed().as_secs_f64() / (b + 1) as f64;
                let epoch_eta = per_batch * (bs.len() - b - 1) as f64;
                let (started, first) = run_start;
                let done = f64::from(epoch - first) + (b + 1) as f64 / bs.len() as f64;
                let run_eta = started.elapsed().as_secs_f64() / done
                    * (f64::from(self.cfg.epochs as u32 - first + 1) - done);
                self.ctx.progress(
                    0,
                    &format!(
                        "{}: epoch {epoch}/{} batch {}/{} loss {loss:.4} · epoch ETA {} · run ETA {}",
                        self.cfg.run_id(),
                        self.cfg.epochs,
                        b + 1,
                        bs.len(),
                        clock(epoch_eta),
                        clock(run_eta)
                    ),
                );
            }
        }
        Ok(sums)
    }

    /// The losses over `examples` in their order, without updates.
    /// Sets the moments' scene head to its least-squares fit on `examples`' images
    /// ([`crate::reason::Reason::set_scene_head`]), in the examples' order.
    fn fit_scene_head(&self, examples: &[Example]) -> Result<(), StageError> {
        let mut fit = crate::reason::SceneFit::default();
        self.in_order(examples, |x| {
            let (want, _) = x.geometry.as_ref().ok_or_else(|| {
                fail("train.scene_fit fits the scene head to the scenes' geometry, which the training examples lack")
            })?;
            self.model
                .reason()
                .accumulate_scene_fit(&mut fit, &x.images, &x.action_ids, want);
            Ok(())
        })?;
        let symbols = self.model.reason().set_scene_head(&fit);
        let images: usize = fit.per_symbol.values().map(|(_, _, n)| n).sum();
        self.ctx.progress(
            0,
            &format!(
                "{}: the scene head fitted by least squares on {images} training images of {symbols} action symbols",
                self.cfg.run_id()
            ),
        );
        Ok(())
    }

    /// Sets φ*'s heads to their least-squares fit on `examples`' phase ends
    /// ([`crate::target_fit`]), in the examples' order.
    fn fit_target_heads(&self, examples: &[Example]) -> Result<(), StageError> {
        let mut fit = crate::target_fit::TargetFit::new(self.cfg.target_lsq_across);
        self.in_order(examples, |x| {
            self.model.accumulate_target_fit(&mut fit, &x);
            Ok(())
        })?;
        let groups = self.model.energy().set_target_heads(&fit);
        self.ctx.progress(
            0,
            &format!(
                "{}: φ*'s heads fitted by least squares on the training phases' ends, {groups} phase symbols",
                self.cfg.run_id()
            ),
        );
        Ok(())
    }

    fn evaluate(&self, examples: &[Example]) -> Result<Sums, StageError> {
        let mut sums = Sums::default();
        self.in_order(examples, |x| {
            let l = tch::no_grad(|| self.model.losses(&x, &self.lc));
            sums.add(&x, &l, self.cfg.beta);
            Ok(())
        })?;
        Ok(sums)
    }

    /// `each` on `examples`' batches in the examples' order, cancellable between batches.
    fn in_order(
        &self,
        examples: &[Example],
        mut each: impl FnMut(Inputs) -> Result<(), StageError>,
    ) -> Result<(), StageError> {
        let order: Vec<usize> = (0..examples.len()).collect();
        for idx in batches(examples, &order, self.cfg.batch) {
            self.ctx.cancel.check()?;
            each(self.inputs(examples, &idx))?;
        }
        Ok(())
    }

    /// Parameters and Adam's state as one safetensors file, names sorted.
    fn save_state(&self, path: &Path) -> Result<(), StageError> {
        let mut named: Vec<(String, Tensor)> = params_sorted(&self.model);
        named.extend(self.adam.state());
        write_atomic(path, &named)
    }

    fn load_state(&mut self, path: &Path) -> Result<(), StageError> {
        let named = read_named(path)?;
        copy_params(&self.model, &named)?;
        self.adam
            .load_state(&named)
            .map_err(|e| fail(format!("{}: {e}", path.display())))
    }
}

/// `h:mm:ss` or `m:ss`.
fn clock(secs: f64) -> String {
    if !secs.is_finite() {
        return "?".into();
    }
    let s = secs.round() as u64;
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

fn params_sorted(model: &Model) -> Vec<(String, Tensor)> {
    let vars: BTreeMap<String, Tensor> = model.vs.variables().into_iter().collect();
    vars.into_iter().collect()
}

/// Writes named tensors as safetensors through a temporary file and a rename.
fn write_atomic(path: &Path, named: &[(String, Tensor)]) -> Result<(), StageError> {
    let tmp = path.with_extension("tmp");
    let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
    Tensor::write_safetensors(&refs, &tmp).map_err(|e| fail(format!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, path).map_err(|e| fail(format!("{}: {e}", path.display())))
}

fn read_named(path: &Path) -> Result<BTreeMap<String, Tensor>, StageError> {
    Ok(Tensor::read_safetensors(path)
        .map_err(|e| fail(format!("{}: {e}", path.display())))?
        .into_iter()
        .collect())
}

/// Copies `named`'s tensors into the model's parameters of the same names (every parameter
/// must be there with its shape).
fn copy_params(model: &Model, named: &BTreeMap<String, Tensor>) -> Result<(), StageError> {
    for (name, mut p) in model.vs.variables() {
        let t = named
            .get(&name)
            .ok_or_else(|| fail(format!("the checkpoint has no `{name}`")))?;
        if t.size() != p.size() {
            return Err(fail(format!(
                "`{name}` has shape {:?} in the checkpoint, {:?} in the model",
                t.size(),
                p.size()
            )));
        }
        tch::no_grad(|| p.copy_(&t.to_device(p.device())));
    }
    Ok(())
}

fn run(ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
    let cfg = TrainConfig::from_config(ctx.config)?;
    let device = device(NAME, &cfg.device)?;
    tch::set_num_threads(cfg.threads);
    let sources = Sources {
        scenes: ctx.inputs.get("scenes")?.clone(),
        skeletons: ctx.inputs.get("skeletons")?.clone(),
        lgp: ctx.inputs.get("lgp")?.clone(),
        mpc: Some(ctx.inputs.get("mpc")?.clone()),
    };
    let train = split_examples(&sources, "train", cfg.grasp_end1)?;
    let val = split_examples(&sources, "val", cfg.grasp_end1)?;
    let test = split_examples(&sources, "test", cfg.grasp_end1)?;
    if train.is_empty() || val.is_empty() {
        return Err(fail(format!(
            "training needs examples of the train and val splits; the data has {} and {} (scenes.train, scenes.val)",
            train.len(),
            val.len()
        )));
    }
    let image_size = i64::from(train[0].width);
    if train[0].height != train[0].width {
        return Err(fail(format!(
            "the action-object images are {} × {}; the CNN takes square ones",
            train[0].width, train[0].height
        )));
    }
    tch::manual_seed(derive_seed(u64::from(cfg.seed), &["train-init"]) as i64 & i64::MAX);
    let model = Model::new(model_config(&cfg, image_size)?, device);
    let adam = Adam::new(&model.vs, cfg.lr);
    let mut run = Run {
        lc: loss_config(&cfg),
        cfg,
        model,
        adam,
        device,
        image_size,
        ctx,
    };

    // Resume after the last complete epoch, if a killed run left one.
    let resume = ctx.resume_dir()?;
    let state_path = resume.join(STATE);
    // A fitted scene head is fitted once, before the first epoch, and then held: Adam's
    // steps of about lr per weight would walk it off the least-squares optimum.
    if run.cfg.scene_fit {
        if !state_path.exists() {
            run.fit_scene_head(&train)?;
        }
        crate::init::hold(run.model.reason().scene_head_params());
    }
    // After the scene head's fit: an affine target's weights multiply the points it reads.
    if run.cfg.target_lsq && !state_path.exists() {
        run.fit_target_heads(&train)?;
    }
    // Held, each phase's target is a fixed affine combination of the scene's points: Adam's
    // noisy steps on the weights that read C's output would move it off the stick.
    if run.cfg.target_hold {
        crate::init::hold(run.model.energy().point_weight_params());
    }
    let mut state = if state_path.exists() {
        let text = std::fs::read_to_string(&state_path)
            .map_err(|e| fail(format!("{}: {e}", state_path.display())))?;
        let st: Progress = serde_json::from_str(&text)
            .map_err(|e| fail(format!("{}: {e}", state_path.display())))?;
        run.load_state(&resume.join(epoch_file(st.epoch)))?;
        ctx.progress(
            u64::from(st.epoch),
            &format!("{}: resumed after epoch {}", run.cfg.run_id(), st.epoch),
        );
        st
    } else {
        Progress {
            epoch: 0,
            best_epoch: 0,
            best_loss: f64::INFINITY,
            metrics: Vec::new(),
            times: Vec::new(),
        }
    };

    let first = state.epoch + 1;
    let started = Instant::now();
    for epoch in first..=run.cfg.epochs as u32 {
        let t0 = Instant::now();
        let sums = run.train_epoch(&train, epoch, (started, first))?;
        let train_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let v = run.evaluate(&val)?;
        let val_s = t1.elapsed().as_secs_f64();
        let val_loss = v.row(&run.cfg, epoch, "val").loss;
        if !val_loss.is_finite() {
            return Err(fail(format!(
                "epoch {epoch}: the validation loss is {val_loss}"
            )));
        }
        state.metrics.push(Row {
            epoch,
            split: "train".into(),
            sums,
        });
        state.metrics.push(Row {
            epoch,
            split: "val".into(),
            sums: v,
        });
        state.times.push((epoch, train_s, val_s));
        if val_loss < state.best_loss {
            state.best_loss = val_loss;
            state.best_epoch = epoch;
            write_atomic(&resume.join(BEST), &params_sorted(&run.model))?;
        }
        let prev = state.epoch;
        state.epoch = epoch;
        run.save_state(&resume.join(epoch_file(epoch)))?;
        pipeline::store::write_json_atomic(&state_path, &state).map_err(fail)?;
        if prev > 0 {
            let _ = std::fs::remove_file(resume.join(epoch_file(prev)));
        }
        ctx.progress(
            1,
            &format!(
                "{}: epoch {epoch}/{} val loss {val_loss:.4} (best {:.4} at epoch {})",
                run.cfg.run_id(),
                run.cfg.epochs,
                state.best_loss,
                state.best_epoch
            ),
        );
    }

    // The outputs: the last and the kept epoch's parameters, the test split at the kept epoch.
    let ckpt_dir = ctx.out_dir.join("checkpoints");
    std::fs::create_dir_all(&ckpt_dir).map_err(|e| fail(format!("{}: {e}", ckpt_dir.display())))?;
    write_atomic(
        &ctx.out_dir.join(LAST_CHECKPOINT),
        &params_sorted(&run.model),
    )?;
    let best = read_named(&resume.join(BEST))?;
    copy_params(&run.model, &best)?;
    write_atomic(
        &ctx.out_dir.join(BEST_CHECKPOINT),
        &params_sorted(&run.model),
    )?;
    let mut rows: Vec<MetricsRow> = state
        .metrics
        .iter()
        .map(|r| r.sums.row(&run.cfg, r.epoch, &r.split))
        .collect();
    if !test.is_empty() {
        rows.push(run.evaluate(&test)?.row(&run.cfg, state.best_epoch, "test"));
    }
    for r in &mut rows {
        r.best = r.epoch == state.best_epoch;
    }
    let times: Vec<TimeRow> = state
        .times
        .iter()
        .map(|&(epoch, train_s, val_s)| TimeRow {
            variant: run.cfg.variant.clone(),
            seed: run.cfg.seed,
            epoch,
            train_s,
            val_s,
        })
        .collect();
    record_curves(ctx, &run.cfg, &rows)?;
    let m = table::to_batch(&rows).map_err(fail)?;
    let t = table::times_to_batch(&times).map_err(fail)?;
    ctx.write_tables(&[(&table::schema(), &m), (&table::times_schema(), &t)])
}

/// The learning curves as a Rerun recording: every loss part and both feasibility rates per
/// split on an `epoch` timeline, the test split's numbers at the kept epoch.
fn record_curves(
    ctx: &ShardCtx<'_>,
    cfg: &TrainConfig,
    rows: &[MetricsRow],
) -> Result<PathBuf, StageError> {
    let id = cfg.run_id();
    let path = ctx.recording_path(&id)?;
    let rec = viz::Recording::create("tampkit-train", &format!("{}-{id}", ctx.key), &path)
        .map_err(fail)?;
    let best = rows.iter().find(|r| r.best).map_or(0, |r| r.epoch);
    rec.log_text(
        "summary",
        &format!(
            "train {id}: {} epochs, kept epoch {best} (lowest validation loss)",
            cfg.epochs
        ),
    )
    .map_err(fail)?;
    for r in rows {
        rec.stream.set_time_sequence("epoch", i64::from(r.epoch));
        for (name, value) in [
            ("loss", r.loss),
            ("l_dq", r.l_dq),
            ("l_z", r.l_z),
            ("l_v", r.l_v),
            ("l_end", r.l_end),
            ("true_feasible", r.true_feasible),
            ("true_infeasible", r.true_infeasible),
        ] {
            if value.is_finite() {
                rec.log_scalar(&format!("plots/{name}/{}", r.split), value)
                    .map_err(fail)?;
            }
        }
    }
    rec.finish().map_err(fail)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: the cosine schedule trains epoch 1 at lr and then falls every epoch, to
    /// lr·½(1 + cos(π(E − 1)/E)) in the last; the constant one keeps lr.
    #[test]
    fn the_cosine_schedule_falls_from_lr_every_epoch() {
        use pipeline::Value;
        let cfg = |schedule: &str| {
            config_with(&[
                ("lr_schedule", Value::Str(schedule.into())),
                ("epochs", Value::Int(15)),
                ("lr", Value::Float(2e-3)),
            ])
        };
        let (cos, flat) = (cfg("cosine"), cfg("constant"));
        let rates: Vec<f64> = (1..=15).map(|e| epoch_lr(&cos, e)).collect();
        assert_eq!(rates[0], 2e-3);
        assert!(rates.windows(2).all(|w| w[1] < w[0]), "{rates:?}");
        let last = 2e-3 * 0.5 * (1.0 + (std::f64::consts::PI * 14.0 / 15.0).cos());
        assert!(
            (rates[14] - last).abs() < 1e-15 && rates[14] > 0.0,
            "{rates:?}"
        );
        assert!((1..=15).all(|e| epoch_lr(&flat, e) == 2e-3));
    }

    /// Claimed: the stage's `z_temperature` setting reaches the loss (a dropped field would
    /// leave LossConfig's default 1).
    #[test]
    fn the_z_temperature_setting_reaches_the_loss() {
        let cfg = config_with(&[("z_temperature", pipeline::Value::Float(2.5))]);
        assert_eq!(loss_config(&cfg).z_temperature, 2.5);
    }

    /// The train stage's config from its defaults with `set` in their place, as the stage
    /// reads it.
    fn config_with(set: &[(&str, pipeline::Value)]) -> TrainConfig {
        let mut values: std::collections::BTreeMap<String, pipeline::Value> = train_stage::params()
            .into_iter()
            .map(|p| (p.key.to_string(), p.default))
            .collect();
        for (k, v) in set {
            values.insert((*k).into(), v.clone());
        }
        TrainConfig::from_config(&StageConfig {
            stage: NAME.into(),
            values,
            seed: 0,
        })
        .unwrap()
    }
}
