//! The training and evaluation data as typed examples (DESIGN.md §7–§8): one [`Example`] per
//! scene × skeleton, feasible or not, with its stable action ids, its labels (feasible, z*,
//! V₁*), its K action-object images and, for a feasible one, its MPC trajectories (q_{t−1},
//! Δq**, v**, the H_t blocks, the control weight, the phase and quality flags). Batches are
//! packed into contiguous f32 buffers ([`Batch::collate`]).
//!
//! Reading streams one shard (a block of scenes) at a time, optionally reading the next one
//! in a thread while the current one is consumed, so memory holds about two shards whatever
//! the number of shards. An epoch's order ([`Dataset::epoch`]) is a function of (seed, epoch)
//! alone: shards and the examples inside each are ordered by keys hashed from the seed, the
//! epoch and their ids, so it does not depend on threads or timing.
//!
//! This crate knows the store and the schemas only (no stage crate), so that learning and
//! evaluation link neither the solvers nor the recorders.

mod batch;
mod read;

pub use batch::Batch;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};

use pipeline::store::{Artifact, Lookup, Store};
use schemas::skeletons::{ActionId, SceneObject};

/// Channels of an action-object image: depth (m), then the masks of the action's (at most
/// two) objects, 0/1, the second all zero for a one-object action.
pub const CHANNELS: usize = 3;
/// Entries of [`Example::geometry`], table positions and offsets in metres: the goal (x, y);
/// the stick's centre (x, y) and its half axis at twice its yaw, (L/2)·(cos 2θ, sin 2θ), which
/// is the same whichever end is end 1; end 1 (x, y); end 2 (x, y).
pub const SCENE_GEOMETRY: usize = 10;

/// The objects whose masks an action's image shows, in its channels after the depth: the
/// action's own (§IV-A), and with `grasp_end1` a grasp's also end 1's. The planner's grasp
/// turns the hand's x towards end 1 (`lgp::terms::grasp`), which the stick's mask alone does
/// not show, so without it the grasp's orientation is a coin toss to Ω.
pub fn image_objects(action: ActionId, grasp_end1: bool) -> &'static [SceneObject] {
    use SceneObject::*;
    match action {
        ActionId::GraspL | ActionId::GraspR if grasp_end1 => &[Stick, StickEnd1],
        _ => action.objects(),
    }
}

/// The entries of [`Example::geometry`] that an action's image shows by its masks
/// ([`image_objects`]): the goal's for the goal; the centre and the doubled-angle axis for the
/// stick, whose mask does not say which end is end 1; one end's for a stick end, and both
/// ends' for the stick with end 1 (end 2 is the stick's other end). Elsewhere the image has
/// only the depth, where a 3 cm stick or a button is a few pixels high, so a label there
/// would ask the CNN to recall the training scenes rather than see them.
pub fn geometry_mask(action: ActionId, grasp_end1: bool) -> [bool; SCENE_GEOMETRY] {
    let objects = image_objects(action, grasp_end1);
    let mut m = [false; SCENE_GEOMETRY];
    for o in objects {
        let at: &[usize] = match o {
            SceneObject::Goal => &[0, 1],
            SceneObject::Stick => &[2, 3, 4, 5],
            SceneObject::StickEnd1 => &[6, 7],
            SceneObject::StickEnd2 => &[8, 9],
        };
        for &i in at {
            m[i] = true;
        }
    }
    if objects.contains(&SceneObject::Stick) && objects.contains(&SceneObject::StickEnd1) {
        m[8] = true;
        m[9] = true;
    }
    m
}
/// Joints of q.
pub const DOF: usize = 14;
/// Entries of a full 14 × 14 block.
pub const BLOCK: usize = DOF * DOF;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Store(#[from] pipeline::store::StoreError),
    #[error(transparent)]
    Schema(#[from] schemas::SchemaError),
    /// An artifact that is missing, incomplete or inconsistent with the others.
    #[error("{stage} artifact {dir}: {message}")]
    Artifact {
        stage: String,
        dir: PathBuf,
        message: String,
    },
}

pub type Result<T, E = DatasetError> = std::result::Result<T, E>;

fn artifact_err(a: &Artifact, message: String) -> DatasetError {
    DatasetError::Artifact {
        stage: a.manifest.stage.clone(),
        dir: a.dir.clone(),
        message,
    }
}

/// The artifacts a dataset reads.
#[derive(Debug, Clone)]
pub struct Sources {
    pub scenes: Artifact,
    pub skeletons: Artifact,
    pub lgp: Artifact,
    /// Absent for a dataset of labels and images only (evaluation).
    pub mpc: Option<Artifact>,
}

/// A complete artifact of `stage` with `key` (at whatever version its manifest states: the
/// tables' schema versions are checked when they are read).
fn complete(store: &Store, stage: &str, key: &str) -> Result<Artifact> {
    match store.lookup_any_version(stage, key) {
        Lookup::Complete(a) => Ok(a),
        Lookup::Missing => Err(DatasetError::Artifact {
            stage: stage.into(),
            dir: store.artifact_dir(stage, key),
            message: "not in the store (has the stage run?)".into(),
        }),
        Lookup::Corrupt(why) => Err(DatasetError::Artifact {
            stage: stage.into(),
            dir: store.artifact_dir(stage, key),
            message: why,
        }),
    }
}

/// The key of the input `name` that an artifact's manifest records.
fn input_key(a: &Artifact, name: &str) -> Result<String> {
    a.manifest
        .inputs
        .get(name)
        .cloned()
        .ok_or_else(|| artifact_err(a, format!("its manifest names no `{name}` input")))
}

impl Sources {
    /// An `mpc` artifact and the `scenes`, `skeletons` and `lgp` artifacts its manifest names.
    pub fn of_mpc(store: &Store, key: &str) -> Result<Sources> {
        let mpc = complete(store, "mpc", key)?;
        let (scenes, skeletons) = scenes_and_skeletons(store, &mpc)?;
        Ok(Sources {
            scenes,
            skeletons,
            lgp: complete(store, "lgp", &input_key(&mpc, "lgp")?)?,
            mpc: Some(mpc),
        })
    }

    /// An `lgp` artifact and its inputs: labels and images, no trajectories.
    pub fn of_lgp(store: &Store, key: &str) -> Result<Sources> {
        let lgp = complete(store, "lgp", key)?;
        let (scenes, skeletons) = scenes_and_skeletons(store, &lgp)?;
        Ok(Sources {
            scenes,
            skeletons,
            lgp,
            mpc: None,
        })
    }
}

/// The `scenes` and `skeletons` artifacts an artifact's manifest names as its inputs.
fn scenes_and_skeletons(store: &Store, a: &Artifact) -> Result<(Artifact, Artifact)> {
    Ok((
        complete(store, "scenes", &input_key(a, "scenes")?)?,
        complete(store, "skeletons", &input_key(a, "skeletons")?)?,
    ))
}

/// The weight of each row kind in ∇h∇hᵀ (H_t's constraint part): Σ_r w_kind(r) a_r a_rᵀ over
/// the step's active rows, a_r the row's gradient with respect to q_t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HWeights {
    pub equality: f32,
    pub limit: f32,
    pub grasp_bound: f32,
    pub collision: f32,
}

impl Default for HWeights {
    /// 1 for every kind: touch, grasp and collision rows are in metres, joint limits in
    /// radians, and the arm's reach (about 1 m) makes the two scales alike.
    fn default() -> Self {
        HWeights {
            equality: 1.0,
            limit: 1.0,
            grasp_bound: 1.0,
            collision: 1.0,
        }
    }
}

impl HWeights {
    pub fn of(&self, kind: schemas::transitions::RowKind) -> f32 {
        use schemas::transitions::RowKind::*;
        match kind {
            Equality => self.equality,
            Limit => self.limit,
            GraspBound => self.grasp_bound,
            Collision => self.collision,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct DatasetConfig {
    /// Only the examples of this split (all splits when None).
    pub split: Option<String>,
    pub weights: HWeights,
    /// Read the next shard in a thread while the current one is consumed.
    pub prefetch: bool,
    /// Fill [`Example::lgp_q`] (the open-loop replay of LGP paths needs it; training not).
    pub lgp_paths: bool,
    /// A grasp's image shows end 1's mask beside the stick's ([`image_objects`]).
    pub grasp_end1: bool,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            split: None,
            weights: HWeights::default(),
            prefetch: true,
            lgp_paths: false,
            grasp_end1: true,
        }
    }
}

/// Bits of [`Trajectory::flags`].
pub mod flags {
    /// A row of the step is violated beyond tolerance (1e-3): the MPC relaxed it.
    pub const RELAXED: u8 = 1;
    /// clarabel did not solve the step's last QP.
    pub const QP_FAILED: u8 = 2;
    /// The last QP's step was cut short, so Δq** is not its answer.
    pub const NOT_CONVERGED: u8 = 4;
}

/// One MPC rollout of a feasible scene × skeleton: T steps, row-major buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub rollout: u32,
    /// The rollout completed the skeleton (`rollouts.completed`).
    pub completed: bool,
    /// Why it failed ("" when it did not).
    pub failure: String,
    /// 0-based phase k of each step.
    pub phase: Vec<u32>,
    /// T × 14: q_{t−1}, noise included.
    pub q_prev: Vec<f32>,
    /// T × 14: Δq** = q_t** − q_{t−1}.
    pub dq: Vec<f32>,
    /// v** = V_{t+1}(x_t**).
    pub v: Vec<f32>,
    pub step_cost: Vec<f32>,
    /// R of each step: f_t's weight on ‖Δq‖².
    pub control_weight: Vec<f32>,
    /// T × 196: ∇²_q f_t + ∇²_q V_{t+1}, full and symmetric.
    pub hess_cost: Vec<f32>,
    /// T × 196: Σ_r w_kind(r) ∇_q h_r ∇_q h_rᵀ over the step's active rows.
    pub hess_h: Vec<f32>,
    /// Per step, the bits of [`flags`].
    pub flags: Vec<u8>,
}

impl Trajectory {
    pub fn steps(&self) -> usize {
        self.phase.len()
    }
}

/// One scene × skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct Example {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    /// The K actions, by stable id.
    pub actions: Vec<ActionId>,
    /// LGP found the skeleton feasible.
    pub feasible: bool,
    /// z* = exp(−V₁*/cost_scale); 0 when infeasible.
    pub z_star: f64,
    /// V₁*: the cost of the path the trajectories start from (the refined LGP path, the
    /// rollouts' `nominal_cost`); the LGP's cost where there are no trajectories; +∞ when
    /// infeasible.
    pub v1_star: f64,
    /// K action-object images, CHANNELS × height × width each, shared by the examples of
    /// a scene.
    pub images: Vec<Arc<[f32]>>,
    pub width: u32,
    pub height: u32,
    /// Where the scene's objects are, world frame (m; [`SCENE_GEOMETRY`]'s entries): the label
    /// of Ω's auxiliary scene head, known at training time only (the executor sees the images
    /// alone).
    pub geometry: [f64; SCENE_GEOMETRY],
    /// Its MPC rollouts (empty when infeasible, without an `mpc` artifact, or when the
    /// rollouts could not start: then `mpc_failure` says why).
    pub trajectories: Vec<Trajectory>,
    pub mpc_failure: String,
    /// The LGP path q_1..q_{KT} (KT × 14, row-major) of a feasible skeleton when
    /// [`DatasetConfig::lgp_paths`] asks for it; empty otherwise.
    pub lgp_q: Vec<f64>,
}

impl Example {
    pub fn transitions(&self) -> usize {
        self.trajectories.iter().map(Trajectory::steps).sum()
    }
}

/// A skeleton as the dataset knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonInfo {
    pub skeleton: u32,
    pub actions: Vec<ActionId>,
}

/// What a reading thread needs: cheap to clone, Send.
#[derive(Debug, Clone)]
struct Reader {
    sources: Arc<Sources>,
    cfg: DatasetConfig,
    skeletons: Arc<BTreeMap<u32, SkeletonInfo>>,
}

/// A dataset over the artifacts of one run.
#[derive(Debug, Clone)]
pub struct Dataset {
    reader: Reader,
    shards: Vec<String>,
}

impl Dataset {
    /// Opens the artifacts: reads the skeletons and lists the shards (those of the `lgp`
    /// artifact; an `mpc` artifact must have the same).
    pub fn open(sources: Sources, cfg: DatasetConfig) -> Result<Dataset> {
        let skeletons = read::skeletons(&sources.skeletons)?;
        let shards: Vec<String> = sources
            .lgp
            .table_files(schemas::solutions::NAME)
            .iter()
            .map(|f| f.shard.clone())
            .collect();
        if let Some(mpc) = &sources.mpc {
            let theirs: Vec<String> = mpc
                .table_files(schemas::transitions::NAME)
                .iter()
                .map(|f| f.shard.clone())
                .collect();
            if theirs != shards {
                return Err(artifact_err(
                    mpc,
                    format!(
                        "its shards {theirs:?} are not the lgp artifact's {shards:?} (the two come from different runs)"
                    ),
                ));
            }
        }
        Ok(Dataset {
            reader: Reader {
                sources: Arc::new(sources),
                cfg,
                skeletons: Arc::new(skeletons),
            },
            shards,
        })
    }

    pub fn shards(&self) -> &[String] {
        &self.shards
    }

    pub fn skeletons(&self) -> &BTreeMap<u32, SkeletonInfo> {
        &self.reader.skeletons
    }

    /// The examples of one shard in (split, scene, skeleton) order, the split filter applied.
    pub fn read_shard(&self, shard: &str) -> Result<Vec<Example>> {
        self.reader.shard(shard)
    }

    /// Every example once, in shard and (scene, skeleton) order.
    pub fn examples(&self) -> Epoch {
        self.iterate(self.shards.clone(), None)
    }

    /// One epoch of shuffled examples: shards ordered by a key hashed from (seed, epoch,
    /// shard), the examples of each by a key hashed from (seed, epoch, split, scene,
    /// skeleton). The same (seed, epoch) gives the same order, on any machine and thread
    /// count; memory holds about two shards.
    pub fn epoch(&self, seed: u64, epoch: u64) -> Epoch {
        let e = epoch.to_string();
        let mut shards = self.shards.clone();
        shards.sort_by_key(|s| pipeline::derive_seed(seed, &["epoch", &e, "shard", s]));
        self.iterate(shards, Some((seed, epoch)))
    }

    fn iterate(&self, order: Vec<String>, shuffle: Option<(u64, u64)>) -> Epoch {
        let reader = self.reader.clone();
        let load = move |shard: &str| -> Result<Vec<Example>> {
            let mut ex = reader.shard(shard)?;
            if let Some((seed, epoch)) = shuffle {
                let e = epoch.to_string();
                ex.sort_by_cached_key(|x| {
                    pipeline::derive_seed(
                        seed,
                        &[
                            "epoch",
                            &e,
                            &x.split,
                            &x.scene.to_string(),
                            &x.skeleton.to_string(),
                        ],
                    )
                });
            }
            Ok(ex)
        };
        let source = if self.reader.cfg.prefetch {
            // One shard ahead: the thread blocks on the channel while a shard waits.
            let (tx, rx) = sync_channel(1);
            std::thread::spawn(move || {
                for s in &order {
                    let r = load(s);
                    let failed = r.is_err();
                    if tx.send(r).is_err() || failed {
                        return;
                    }
                }
            });
            Source::Thread(rx)
        } else {
            Source::Inline {
                order: order.into_iter(),
                load: Box::new(load),
            }
        };
        Epoch {
            source,
            current: Vec::new().into_iter(),
            done: false,
        }
    }
}

/// Reads one shard's examples, in the epoch's order.
type LoadShard = dyn Fn(&str) -> Result<Vec<Example>> + Send;

enum Source {
    Thread(Receiver<Result<Vec<Example>>>),
    Inline {
        order: std::vec::IntoIter<String>,
        load: Box<LoadShard>,
    },
}

/// An iteration over examples, shard by shard; an error ends it.
pub struct Epoch {
    source: Source,
    current: std::vec::IntoIter<Example>,
    done: bool,
}

impl Iterator for Epoch {
    type Item = Result<Example>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(x) = self.current.next() {
                return Some(Ok(x));
            }
            if self.done {
                return None;
            }
            let next = match &mut self.source {
                Source::Thread(rx) => rx.recv().ok(),
                Source::Inline { order, load } => order.next().map(|s| load(&s)),
            };
            match next {
                None => {
                    self.done = true;
                    return None;
                }
                Some(Ok(ex)) => self.current = ex.into_iter(),
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
