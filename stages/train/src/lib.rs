//! The `train` stage's declaration: its config section, inputs and shards, with no libtorch.
//!
//! The `tampkit` binary plans with this half (through `catalog`), so that `status`, `runs` and
//! a cached `run` never load libtorch; the stage needs a worker, and `tampkit-worker`
//! registers `learn::train::stage()` in its place, which wraps this declaration and runs the
//! training. One stage instance is one training run: one (variant, seed), one shard.
//!
//! The settings, with their defaults (DESIGN.md §8, paper §V-B and §VI-A):
//! `variant`, `seed`, `epochs`, `batch` (trajectories per batch), `lr` (Adam), `beta` (the
//! feasibility threshold on z), the loss's `r`, `eta`, `gamma`, `w_z`, `w_v`, `v_delta`, `rest`, `anchored`,
//! `w_target`, `target_fit`, `idle_target`, `target_gain`, `target_rows`, `turn_lever` and `rigid_anchor` (an anchored ψ,
//! beside the paper), `w_scene` (Ω's auxiliary scene loss), `grasp_end1` (end 1 in a grasp's image),
//! `coords` (CoordConv), `keypoints` (spatial soft-argmax), `moments` (the masks' moments), `skip` (Ω's image path to ĉ), the
//! widths
//! `n_c`, `n_e`, `psi_hidden`, `gru_hidden`, `adapt_hidden`, `cnn_features`, and `device`
//! and `threads`. `threads` is part of the key: libtorch's CPU reductions split their work by
//! thread, so the thread count is part of what makes a checkpoint's bytes.

use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
};

pub const NAME: &str = "train";
/// Code version of the stage (bump when the same settings train differently).
/// 2: PyTorch's default initialisation (`learn::init`) instead of tch's.
/// 3: L_v is a Huber loss (`v_delta`).
/// 4: the kept epoch's validation loss includes the rest rows' terms (`l_end`).
/// 5: J's columns carried transposed through ψ (the same J, other float rounding).
/// 6: `target_rigid`'s stick carried in 3-D and closed on by the jaws (`learn::rigid`).
/// 7: `target_rigid`'s touch keeps the hand within reach of its shoulder.
pub const VERSION: u32 = 7;
pub const VARIANTS: [&str; 4] = ["full", "mse", "no_adaptation", "no_recurrent"];
pub const DEVICES: [&str; 2] = ["cpu", "cuda"];
pub const TARGET_FITS: [&str; 2] = ["end", "joint"];
pub const IDLE_TARGETS: [&str; 2] = ["end", "start"];
pub const TARGET_ROWS: [&str; 3] = ["tcp", "hand", "pose"];
pub const SCENE_INPUTS: [&str; 2] = ["step", "moments"];
/// The values of `lr_schedule`.
pub const LR_SCHEDULES: [&str; 2] = ["constant", "cosine"];

/// The files of a train artifact besides its tables: the kept (best-validation) epoch's
/// parameters, and the last epoch's.
pub const BEST_CHECKPOINT: &str = "checkpoints/best.safetensors";
pub const LAST_CHECKPOINT: &str = "checkpoints/last.safetensors";

/// A resolved `train` section.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    pub variant: String,
    pub seed: u32,
    pub epochs: usize,
    /// Trajectories per batch: examples are added to a batch until it holds this many
    /// (infeasible examples, which have none, ride along).
    pub batch: usize,
    pub lr: f64,
    /// `constant`, or `cosine`: epoch e of E trains at lr·½(1 + cos(π(e − 1)/E)).
    pub lr_schedule: String,
    pub beta: f64,
    /// τ of L_z's label z*^(1/τ) (`learn::model::z_label`).
    pub z_temperature: f64,
    pub r: f64,
    pub eta: f64,
    pub gamma: f64,
    pub w_z: f64,
    pub w_v: f64,
    pub v_delta: f64,
    pub rest: f64,
    pub anchored: bool,
    pub w_target: f64,
    pub target_fit: String,
    pub idle_target: String,
    pub target_gain: f64,
    pub target_rows: String,
    pub turn_lever: f64,
    pub rigid_anchor: bool,
    pub target_points: bool,
    pub affine_points: bool,
    pub target_action: bool,
    /// The target's one-hot is of the action and the hand holding the stick.
    pub target_holder: bool,
    pub scene_input: String,
    pub scene_fit: bool,
    /// φ*'s heads set per action by least squares before the first epoch
    /// (`learn::target_fit`), then trained.
    pub target_lsq: bool,
    /// A first grasp's residual counted across Ω's stick in that fit.
    pub target_lsq_across: bool,
    /// The target head's height rows held at that fit.
    pub target_hold_heights: bool,
    /// The affine point weights held at that fit.
    pub target_hold: bool,
    /// A touch with the held stick takes a rigid target, from the stick's points carried
    /// with the hands.
    pub target_rigid: bool,
    /// With it, a handover's grasping hand takes a rigid target on the stick where the
    /// holder's target puts it.
    pub target_rigid_handover: bool,
    /// With it, a first grasp's hand goes onto the stick nearest its TCP at the switch.
    pub target_rigid_grasp: bool,
    /// With it, a first grasp's target beyond the arm's reach slides along the stick to
    /// within it.
    pub target_rigid_reach: bool,
    /// With target_rigid_handover, a handover's holder and grasping hand kept within reach.
    pub target_rigid_reach_handover: bool,
    /// With both reaches, a grasp followed by a touch with the stick leaves the touch the
    /// lever it needs (c holds the next phase's action).
    pub target_rigid_lever: bool,
    /// With target_rigid_reach_handover, a handover's grasp follows the holder where φ has it.
    pub target_rigid_follow: bool,
    /// With target_rigid_lever, a first grasp before a handover and a touch keeps the other
    /// hand its lever (c holds the action after the next too).
    pub target_rigid_lever_ahead: bool,
    /// With target_rigid_reach_handover, a handover's holder keeps its hand's turn at the
    /// switch and only moves it.
    pub target_rigid_hold_turn: bool,
    /// With target_rigid_handover, a handover's grasp takes its target or the same grasp half
    /// a turn about the approach axis, whichever has its x axis nearer the hand's at the switch.
    pub target_rigid_half_turn: bool,
    /// With target_rigid_reach_handover, how far from its shoulder a handover's grasping hand
    /// may take the stick (m).
    pub target_handover_reach: f64,
    pub w_scene: f64,
    pub grasp_end1: bool,
    pub coords: bool,
    pub keypoints: bool,
    pub moments: bool,
    pub skip: bool,
    pub n_c: i64,
    pub n_e: i64,
    pub psi_hidden: i64,
    pub gru_hidden: i64,
    pub adapt_hidden: i64,
    pub cnn_features: i64,
    pub device: String,
    pub threads: i32,
}

impl TrainConfig {
    /// `learn::rigid::REACH_M`, `target_handover_reach`'s default (this crate declares the
    /// stage without linking libtorch).
    pub const RIGID_REACH_M: f64 = 0.85;

    pub fn from_config(c: &StageConfig) -> Result<Self, StageError> {
        let cfg = Self {
            variant: c.str("variant")?.to_string(),
            seed: c.int("seed")? as u32,
            epochs: c.usize("epochs")?,
            batch: c.usize("batch")?,
            lr: c.float("lr")?,
            lr_schedule: c.str("lr_schedule")?.to_string(),
            beta: c.float("beta")?,
            z_temperature: c.float("z_temperature")?,
            r: c.float("r")?,
            eta: c.float("eta")?,
            gamma: c.float("gamma")?,
            w_z: c.float("w_z")?,
            w_v: c.float("w_v")?,
            v_delta: c.float("v_delta")?,
            rest: c.float("rest")?,
            anchored: c.bool("anchored")?,
            w_target: c.float("w_target")?,
            target_fit: c.str("target_fit")?.to_string(),
            idle_target: c.str("idle_target")?.to_string(),
            target_gain: c.float("target_gain")?,
            target_rows: c.str("target_rows")?.to_string(),
            turn_lever: c.float("turn_lever")?,
            rigid_anchor: c.bool("rigid_anchor")?,
            target_points: c.bool("target_points")?,
            affine_points: c.bool("affine_points")?,
            target_action: c.bool("target_action")?,
            target_holder: c.bool("target_holder")?,
            scene_input: c.str("scene_input")?.to_string(),
            scene_fit: c.bool("scene_fit")?,
            target_lsq: c.bool("target_lsq")?,
            target_hold: c.bool("target_hold")?,
            target_rigid: c.bool("target_rigid")?,
            target_rigid_handover: c.bool("target_rigid_handover")?,
            target_rigid_grasp: c.bool("target_rigid_grasp")?,
            target_rigid_reach: c.bool("target_rigid_reach")?,
            target_rigid_reach_handover: c.bool("target_rigid_reach_handover")?,
            target_rigid_lever: c.bool("target_rigid_lever")?,
            target_rigid_follow: c.bool("target_rigid_follow")?,
            target_rigid_lever_ahead: c.bool("target_rigid_lever_ahead")?,
            target_rigid_hold_turn: c.bool("target_rigid_hold_turn")?,
            target_rigid_half_turn: c.bool("target_rigid_half_turn")?,
            target_handover_reach: c.float("target_handover_reach")?,
            target_hold_heights: c.bool("target_hold_heights")?,
            target_lsq_across: c.bool("target_lsq_across")?,
            w_scene: c.float("w_scene")?,
            grasp_end1: c.bool("grasp_end1")?,
            coords: c.bool("coords")?,
            keypoints: c.bool("keypoints")?,
            moments: c.bool("moments")?,
            skip: c.bool("skip")?,
            n_c: c.int("n_c")?,
            n_e: c.int("n_e")?,
            psi_hidden: c.int("psi_hidden")?,
            gru_hidden: c.int("gru_hidden")?,
            adapt_hidden: c.int("adapt_hidden")?,
            cnn_features: c.int("cnn_features")?,
            device: c.str("device")?.to_string(),
            threads: c.int("threads")? as i32,
        };
        if cfg.target_gain > 0.0 && !cfg.anchored {
            return Err(StageError::failed(
                NAME,
                format!(
                    "train.target_gain = {} pulls towards an anchored ψ's target, but train.anchored = false: set anchored = true or target_gain = 0",
                    cfg.target_gain
                ),
            ));
        }
        if cfg.target_points && (!cfg.anchored || cfg.w_scene == 0.0) {
            return Err(StageError::failed(
                NAME,
                format!(
                    "train.target_points = true moves an anchored ψ's target with the scene's points that Ω's geometry head reads, but train.anchored = {} and train.w_scene = {}: it needs anchored = true and w_scene > 0",
                    cfg.anchored, cfg.w_scene
                ),
            ));
        }
        if cfg.scene_input == "moments" && !cfg.moments {
            return Err(StageError::failed(
                NAME,
                "train.scene_input = \"moments\" reads the masks' moments, but train.moments = false: set moments = true or scene_input = \"step\"",
            ));
        }
        if cfg.target_lsq && (!cfg.anchored || (cfg.target_points && !cfg.affine_points)) {
            return Err(StageError::failed(
                NAME,
                format!(
                    "train.target_lsq = true fits an anchored ψ's target heads by least squares, which needs anchored = true and, with target_points, affine_points = true (the point weights of a plain translation are not fitted); here anchored = {}, target_points = {}, affine_points = {}",
                    cfg.anchored, cfg.target_points, cfg.affine_points
                ),
            ));
        }
        if cfg.target_handover_reach != TrainConfig::RIGID_REACH_M
            && !cfg.target_rigid_reach_handover
        {
            return Err(StageError::failed(
                NAME,
                format!(
                    "train.target_handover_reach = {} sets how far a handover's grasp may reach on the rule of train.target_rigid_reach_handover; here train.target_rigid_reach_handover = false",
                    cfg.target_handover_reach
                ),
            ));
        }
        // Each setting that builds on others: the setting, whether it is on, what it does, and
        // what it needs.
        let requirements: &[Requirement] = &[
            (
                "target_action",
                cfg.target_action,
                "gives an anchored ψ's target the phase's action",
                &[("anchored", cfg.anchored)],
            ),
            (
                "target_holder",
                cfg.target_holder,
                "widens the target's action one-hot by the hand that holds the stick",
                &[("target_action", cfg.target_action)],
            ),
            (
                "affine_points",
                cfg.affine_points,
                "places each hand at an affine combination of the scene's points",
                &[("target_points", cfg.target_points)],
            ),
            (
                "target_lsq_across",
                cfg.target_lsq_across,
                "counts a first grasp's residual across Ω's stick in the target heads' fit (target_holder tells a first grasp from a handover)",
                &[
                    ("target_lsq", cfg.target_lsq),
                    ("affine_points", cfg.affine_points),
                    ("target_holder", cfg.target_holder),
                ],
            ),
            (
                "target_hold_heights",
                cfg.target_hold_heights,
                "holds the target's heights at their least-squares fit per phase symbol",
                &[
                    ("target_lsq", cfg.target_lsq),
                    ("target_action", cfg.target_action),
                ],
            ),
            (
                "target_rigid",
                cfg.target_rigid,
                "gives a touch with the held stick a rigid target from the scene's points and the hand holding the stick",
                &[
                    ("anchored", cfg.anchored),
                    ("target_points", cfg.target_points),
                    ("target_holder", cfg.target_holder),
                ],
            ),
            (
                "target_rigid_handover",
                cfg.target_rigid_handover,
                "puts a handover's grasping hand on the stick where the holder's target carries it, from the points and the switch's φ that target_rigid gives c",
                &[("target_rigid", cfg.target_rigid)],
            ),
            (
                "target_rigid_grasp",
                cfg.target_rigid_grasp,
                "puts a first grasp's hand on the stick nearest its TCP at the switch, from the points and the switch's φ that target_rigid gives c",
                &[("target_rigid", cfg.target_rigid)],
            ),
            (
                "target_rigid_reach",
                cfg.target_rigid_reach,
                "slides a first grasp's target along the stick to within the arm's reach, from the stick's ends that target_rigid gives c",
                &[("target_rigid", cfg.target_rigid)],
            ),
            (
                "target_rigid_reach_handover",
                cfg.target_rigid_reach_handover,
                "keeps a handover's hands within reach, on the rigid handover target",
                &[("target_rigid_handover", cfg.target_rigid_handover)],
            ),
            (
                "target_rigid_lever",
                cfg.target_rigid_lever,
                "slides a grasp along the stick from where the two reaches put it",
                &[
                    ("target_rigid_reach", cfg.target_rigid_reach),
                    (
                        "target_rigid_reach_handover",
                        cfg.target_rigid_reach_handover,
                    ),
                ],
            ),
            (
                "target_rigid_lever_ahead",
                cfg.target_rigid_lever_ahead,
                "keeps a touch's lever two phases ahead, by the lever's rule",
                &[("target_rigid_lever", cfg.target_rigid_lever)],
            ),
            (
                "target_rigid_follow",
                cfg.target_rigid_follow,
                "puts a handover's grasp on the stick where the holder holds it now, by the handover reach's rule",
                &[(
                    "target_rigid_reach_handover",
                    cfg.target_rigid_reach_handover,
                )],
            ),
            (
                "target_rigid_hold_turn",
                cfg.target_rigid_hold_turn,
                "keeps a handover's holder's turn on the holder target of the handover reach",
                &[(
                    "target_rigid_reach_handover",
                    cfg.target_rigid_reach_handover,
                )],
            ),
            (
                "target_rigid_half_turn",
                cfg.target_rigid_half_turn,
                "turns a handover's grasp by half a turn where that is nearer, on the rigid handover target",
                &[("target_rigid_handover", cfg.target_rigid_handover)],
            ),
            (
                "target_hold",
                cfg.target_hold,
                "holds the affine point weights at their least-squares fit",
                &[
                    ("target_lsq", cfg.target_lsq),
                    ("affine_points", cfg.affine_points),
                ],
            ),
        ];
        for &(key, on, what, needs) in requirements {
            requires(key, on, what, needs)?;
        }
        if cfg.scene_fit && cfg.scene_input != "moments" {
            return Err(StageError::failed(
                NAME,
                format!(
                    "train.scene_fit = true solves for a scene head linear in the masks' moments, but train.scene_input = \"{}\": set scene_input = \"moments\"",
                    cfg.scene_input
                ),
            ));
        }
        Ok(cfg)
    }

    /// The settings' documented defaults (what a `[train]` section without keys gives).
    pub fn defaults() -> Self {
        let values = params()
            .into_iter()
            .map(|p| (p.key.to_string(), p.default))
            .collect();
        Self::from_config(&StageConfig {
            stage: NAME.into(),
            values,
            seed: 0,
        })
        .expect("every train setting has a default of its type")
    }

    /// The run's one shard id: `<variant>-s<seed>`.
    pub fn run_id(&self) -> String {
        format!("{}-s{}", self.variant, self.seed)
    }
}

/// A setting that builds on others: its key, whether it is on, what it does, and the settings
/// it needs with whether each is on ([`requires`]).
type Requirement<'a> = (&'a str, bool, &'a str, &'a [(&'a str, bool)]);

/// An error where setting `key` is on (`on`) without every setting of `needs` (name, value)
/// on: it says what `key` does (`what`), what it needs and what each of those is here.
fn requires(key: &str, on: bool, what: &str, needs: &[(&str, bool)]) -> Result<(), StageError> {
    if !on || needs.iter().all(|(_, v)| *v) {
        return Ok(());
    }
    let names: Vec<String> = needs.iter().map(|(n, _)| format!("{n} = true")).collect();
    let here: Vec<String> = needs
        .iter()
        .map(|(n, v)| format!("train.{n} = {v}"))
        .collect();
    Err(StageError::failed(
        NAME,
        format!(
            "train.{key} = true {what}, which needs {}; here {}",
            names.join(" and "),
            here.join(", ")
        ),
    ))
}

pub fn params() -> Vec<ParamSpec> {
    vec![
        ParamSpec::choice(
            "variant",
            &VARIANTS,
            "full",
            "the network and loss (Table II): full, mse (identity for H_t), no_adaptation (c_k = ĉ_k), no_recurrent (Ω without the bidirectional GRU)",
        ),
        ParamSpec::int(
            "seed",
            0,
            i64::from(i32::MAX),
            0,
            "the run's seed: the initial parameters and every epoch's order",
        ),
        ParamSpec::int(
            "epochs",
            1,
            10_000,
            10,
            "epochs over the train split (paper: 100); the epoch with the lowest validation loss is kept",
        ),
        ParamSpec::int(
            "batch",
            1,
            4096,
            32,
            "MPC trajectories per batch (DESIGN.md §8: 32)",
        ),
        ParamSpec::float("lr", 1e-7, 1.0, 1e-3, "Adam's learning rate"),
        // At a constant rate the validation accuracies swing by 2–5 points from epoch to
        // epoch to the last (issue 14's notes). Out of the key at its default.
        ParamSpec::choice(
            "lr_schedule",
            &LR_SCHEDULES,
            "constant",
            "Adam's rate over the epochs: `constant`, lr throughout; `cosine`, epoch e of E at lr·½(1 + cos(π(e − 1)/E)), lr in the first and about lr·π²/(4E²) in the last (learn::train::epoch_lr)",
        )
        .unkeyed_at_default(),
        // At z_temperature 1, z regresses z* = exp(−V₁) of feasible skeletons and 0 of
        // infeasible ones, so where the network is unsure it predicts about
        // P(feasible)·E[z* | feasible] (≈ 0.65 on the medium data): 0.25 splits such cases near
        // even odds, and it is below z* of 99 % of the feasible skeletons (0.5 would be below
        // 83 %).
        ParamSpec::float(
            "beta",
            1e-6,
            1.0,
            0.25,
            "feasibility threshold: a skeleton is predicted feasible when z > beta",
        ),
        // Costly feasible skeletons have labels near the infeasible ones' 0 and near β, and
        // Table I's misses are mostly such skeletons (issue 14's notes). Out of the key at its
        // default, the paper's label.
        ParamSpec::float(
            "z_temperature",
            0.01,
            100.0,
            1.0,
            "τ of L_z's label for a feasible skeleton: the data's z* = exp(−V₁) raised to 1/τ, exp(−V₁/τ) (1: the paper's label); infeasible ones keep 0, and z > beta still classifies",
        )
        .unkeyed_at_default(),
        ParamSpec::float(
            "r",
            1e-9,
            1e6,
            2.0,
            "R = r·I of the policy (eq. 4); the data's control cost w‖Δq‖² is ½ΔqᵀRΔq with r = 2w",
        ),
        ParamSpec::float(
            "eta",
            0.0,
            1e6,
            1.0,
            "weight of the constraints' block ∇h∇hᵀ in H_t, each block scaled by its largest eigenvalue along the trajectory",
        ),
        ParamSpec::float("gamma", 0.0, 1e6, 0.01, "γ·I in H_t"),
        ParamSpec::float("w_z", 0.0, 1e6, 1.0, "weight of L_z (feasibility)"),
        // 0.001: L_v's residuals are O(0.1) a step against L_Δq's O(1e-3), and a time-invariant
        // E cannot have both the slope of the time-varying v** and the one the policy needs,
        // so a larger weight holds L_Δq up (in the overfitting check and on the medium data)
        // and Ω's z at the constant prediction (issue 14's notes).
        ParamSpec::float("w_v", 0.0, 1e6, 0.001, "weight of L_v (cost-to-go)"),
        ParamSpec::float(
            "v_delta",
            1e-9,
            1e12,
            0.1,
            "L_v's Huber threshold δ on the residual v̄ + E − v**: squared below, linear above",
        ),
        ParamSpec::float(
            "rest",
            0.0,
            1e6,
            1.0,
            "weight of L_Δq's rest rows (Δq = 0 where a trajectory completed a phase: the phase's controller must converge there); 0 leaves them out",
        ),
        // The paper's ψ is a plain MLP; trained on the data's constant-speed phases, its energy
        // has no minimum where a phase ends, and the controller drifts through the goal
        // (issue 14's notes). Anchoring fixes E's zero at a learnt target φ*(c), w_target pulls
        // φ* to the phases' end features, and `end` keeps L_Δq from moving it (the physics
        // evaluation's numbers for each are in issue 14's notes).
        ParamSpec::boolean(
            "anchored",
            true,
            "ψ(φ, c) = f(φ, c) − f(φ*(c), c) with φ*(c) a linear head on c, so that E_c has its zero (the controller's fixed point) at φ*; false (with target_gain = 0) is the paper's plain MLP",
        ),
        ParamSpec::float(
            "w_target",
            0.0,
            1e6,
            1.0,
            "weight of ‖φ*(c_k) − φ(q_end)‖² at the rest rows (anchored ψ only): the fixed point at the features where the phase's trajectories end",
        ),
        ParamSpec::choice(
            "target_fit",
            &TARGET_FITS,
            "end",
            "what trains an anchored ψ's target φ*(c): `end`, only the w_target term at the phases' ends (φ* detached in ψ); `joint`, L_Δq as well",
        ),
        // The noisy rollouts leave an arm that the phase's action does not move drifting with
        // the noise (its Δq** is almost zero), so its end features are noise that no image
        // predicts; `start` fits φ* for such an arm to where it was at the switch instead,
        // which with a target gain also holds the arm there.
        ParamSpec::choice(
            "idle_target",
            &IDLE_TARGETS,
            "start",
            "the w_target term's target for an arm the phase does not move (neither the action's arm nor the one holding the stick): `end`, its features where the phase ended, like the moving arms'; `start`, its features at the switch into the phase",
        ),
        // An anchored ψ's E is zero at φ*, but a φ* whose three points are not a rigid hand's
        // cannot be reached, and the controller settles where f's metric puts the compromise,
        // centimetres from φ*'s TCP (issue 15's notes); κ > 0 makes the TCPs' distance from the
        // target's a term of E of its own. At 1 the Gauss–Newton step closes about a tenth of
        // a TCP's remaining distance per step near the target (R = 2·I, ‖∂x/∂q‖ ≈ 0.5 m/rad).
        ParamSpec::float(
            "target_gain",
            0.0,
            1e6,
            1.0,
            "κ of an anchored ψ: ψ gains the rows √κ·(x − x*) of both arms' TCPs x and the target φ*'s TCPs x*, a bowl of curvature κ in E at the target's TCPs; 0 leaves them out",
        ),
        ParamSpec::choice(
            "target_rows",
            &TARGET_ROWS,
            "tcp",
            "which points of φ the target gain pulls to φ*'s: `tcp`, the two TCPs (6 rows); `hand`, all three points of both hands (18 rows); `pose`, each hand's TCP and its approach and finger directions against φ*'s normalised, times turn_lever (18 rows)",
        ),
        // φ's second and third points are 10 and 5 cm from the TCP, so with R = 2·I the
        // Gauss–Newton step turns a hand by a few thousandths of a radian a step towards a
        // target's: the executed grasps keep the wrist within about 25° of home, whatever the
        // stick's yaw (issue 15's notes).
        ParamSpec::float(
            "turn_lever",
            1e-6,
            1e3,
            0.5,
            "with target_rows = pose: the lever (m) of the direction rows, so that a hand's turn weighs as the motion of a point this far from the TCP",
        ),
        // φ* is a free linear head whose three points per hand are not a rigid hand's, so E's
        // zero cannot be reached: the executed grasps came within 3.5 cm of the stick's axis
        // and then drifted away at a few mrad a step, never at rest (issue 15's notes).
        ParamSpec::boolean(
            "rigid_anchor",
            false,
            "an anchored ψ's anchor is φ* made a rigid hand's (learn::energy::rigid_hands: the TCP, the approach axis, the finger axis orthogonalised against it), for f's offset and the target gain's rows, so that E's zero is a pose the hands can take",
        ),
        // The learnt grasps' targets missed the stick's axis by a median 4–5 cm (reach 3 cm)
        // while the scene head read the stick far better: a free linear head on c must
        // regress where the scene is, and the point on the axis along with it (issue 15's
        // notes).
        ParamSpec::boolean(
            "target_points",
            false,
            "an anchored ψ's target φ*(c) moves with the scene's points: each hand is translated in the table plane by a learnt combination (weights linear in c) of the goal, the stick's centre and ends as Ω's geometry head reads them, and both TCPs at the switch (learn::energy::EnergyConfig::points); needs w_scene > 0",
        ),
        // With free weights α and the free head beside them, the learnt α stayed below 0.08:
        // the head kept placing the hands by regressing the scene (issue 15's notes).
        ParamSpec::boolean(
            "affine_points",
            false,
            "with target_points: each hand's TCP in the table plane is an affine combination of the scene's points, its own TCP at the switch plus learnt weights (linear in c, starting at zero) times each point's offset from it; the linear head on c gives only heights and the hand's turn (learn::energy::EnergyConfig::affine)",
        ),
        // The learnt grasp targets stood a median 2.5 cm above the stick's axis on the
        // training scenes themselves, whose grasps all end at one height (issue 15's notes).
        ParamSpec::boolean(
            "target_action",
            false,
            "c ends in the one-hot of the phase's action, and an anchored ψ's target heads read it beside C's output (learn::energy::EnergyConfig::action): per-action biases of the target",
        ),
        // A grasp's target is on the stick as Ω saw it for a first grasp and beside the other
        // hand for a handover; one bias per action mixed them (issue 15's notes).
        ParamSpec::boolean(
            "target_holder",
            false,
            "with target_action: the one-hot is of the phase's action and the hand that holds the stick as the phase begins, none, left or right (learn::model::phase_symbol), 18 entries",
        ),
        // The scene head on the step's input fitted the training scenes three times closer
        // than the validation scenes, while a least-squares quadratic in the masks' moments
        // places the stick's centre and ends to a fraction of a pixel (issue 15's notes).
        ParamSpec::choice(
            "scene_input",
            &SCENE_INPUTS,
            "step",
            "what Ω's scene head reads: `step`, the GRU's input (the CNN's features, the moments when on, the one-hot); `moments`, the masks' moments and their pairwise products alone (needs moments = true)",
        ),
        // Adam had not converged the moments' head in 15 epochs (its quadratic columns are
        // nearly collinear) at 4–5× the least-squares floor (issue 15's notes).
        ParamSpec::boolean(
            "scene_fit",
            false,
            "with scene_input = \"moments\": the scene head is set, before the first epoch, to the least-squares fit of its loss on the training split's images (learn::reason::Reason::set_scene_head), and then held",
        ),
        // Adam moves each weight about lr per step: an affine grasp target's weights, from
        // 0, had summed to 0.7 over the stick's points after 15 epochs (issue 15's notes).
        ParamSpec::boolean(
            "target_lsq",
            false,
            "an anchored ψ's target heads are set, before the first epoch (after scene_fit), to the least-squares fit of the target loss per action with the weights on C's output at zero (learn::target_fit), then trained; with target_points it needs affine_points",
        ),
        // With the scenes' true points, a constant weight per symbol fitted to every residual
        // sums to 0.8 over the stick for a first grasp (issue 15's notes).
        ParamSpec::boolean(
            "target_lsq_across",
            false,
            "with target_lsq, affine_points and target_holder: the fit counts a first grasp's grasping hand's residual across Ω's stick fully and along it at 1% (learn::target_fit::ALONG_WEIGHT), so that its target lies on the stick wherever along it the planner grasped",
        ),
        // With the point weights held, a first grasp's remaining misses were its height:
        // p10/p50/p90 −5.0/−1.9/+3.8 cm from the axis (issue 15's notes).
        ParamSpec::boolean(
            "target_hold_heights",
            false,
            "with target_lsq and target_action: the target head's height rows stay at their fit, the mean height of each point per phase symbol at the phases' ends (learn::energy::EnergyConfig::hold_heights)",
        ),
        // Of K2's grasped episodes in the physics evaluation, 180 of 183 missed the goal with
        // the affine target; the planner turns the held stick p50 38° (issue 15's notes).
        ParamSpec::boolean(
            "target_rigid",
            false,
            "with anchored, target_points and target_holder: the stick's points in c are carried with the hand holding it (learn::rigid::carry), and a touch with the held stick takes for that hand the rigid target of learn::rigid::touch_target (its pose at the switch turned about the vertical and moved so that the stick's end is at the goal; no parameters) in place of the heads'",
        ),
        // Of K3's first grasps that closed, 183 of 193 then missed the handover, Ω's ends p50
        // 36 cm from the stick the holder had moved (issue 15's notes).
        ParamSpec::boolean(
            "target_rigid_handover",
            false,
            "with target_rigid: a handover's grasping hand takes the rigid target of learn::rigid::handover_target, on the stick where the holder's target carries it (near the end on the far side from the holder, approaching from above), in place of the heads'",
        ),
        // Of the first grasps that missed with the rigid touch and handover, φ*'s TCP was p50
        // 0.94 m from the arm's shoulder; the LGP's grasps lie p50 4 cm from the point of the
        // axis nearest the hand (issue 15's notes).
        ParamSpec::boolean(
            "target_rigid_grasp",
            false,
            "with target_rigid: a first grasp's hand takes the heads' target moved in the plane onto the point of the stick's axis nearest its TCP at the switch (learn::rigid::first_grasp_target)",
        ),
        // Of the first grasps that missed with the rigid touch and handover, φ*'s TCP was p50
        // 0.99 m from the arm's shoulder, where the arm stalled p50 7 cm short of it (issue
        // 15's notes). Added after the train artifacts of the settings before it: out of the
        // key at its default.
        ParamSpec::boolean(
            "target_rigid_reach",
            false,
            "with target_rigid: a first grasp's target farther than learn::rigid::REACH_M (0.85 m) from the arm's shoulder slides along the stick to the nearest place within it (learn::rigid::within_reach); the heads still train through it",
        )
        .unkeyed_at_default(),
        // With the first grasp's reach, 78 of the 170 missed phases were handovers: the
        // grasping arm's φ* p50 0.9 m from its shoulder, some of the holders stalled short of
        // theirs (issue 15's notes). Added after the train artifacts of the settings before
        // it: out of the key at its default.
        ParamSpec::boolean(
            "target_rigid_reach_handover",
            false,
            "with target_rigid_handover: a handover's holder target farther than learn::rigid::REACH_M from its shoulder moves towards it (learn::rigid::hold_within_reach), and the grasping hand's target slides along the stick towards the holder to within its own arm's reach, no nearer the holder than learn::rigid::HANDOVER_GAP_M (learn::rigid::handover_within_reach)",
        )
        .unkeyed_at_default(),
        // With both reaches, 57 of the 74 touches that failed had φ* beyond REACH_M: the
        // grasp before left too short a lever for any turn of the stick to bring the hand
        // within reach (issue 15's notes). Out of the key at its default.
        ParamSpec::boolean(
            "target_rigid_lever",
            false,
            "with target_rigid_reach and target_rigid_reach_handover: c holds the next phase's action, and a grasp (first or handover) followed by a touch with the stick slides along it until the lever to the touched end is at least learn::rigid::least_lever (the goal's distance from the arm's shoulder less its reach, and LEVER_MARGIN_M = 0.05 m), within the arm's reach (learn::rigid::first_grasp_with_lever, learn::rigid::handover_with_lever)",
        )
        .unkeyed_at_default(),
        // With both reaches, 54 of the 152 failures were handovers: the grasping hand reached
        // its target in 25 of them, the holder its own in 13, so the stick was not where the
        // rule put the grasp (issue 15's notes). Out of the key at its default.
        ParamSpec::boolean(
            "target_rigid_follow",
            false,
            "with target_rigid_reach_handover: a handover's grasping hand takes the stick where the holder holds it in the current φ, not where the holder's target will put it (the rule's target detached, so ψ's target depends on φ and J is as for a target of c)",
        )
        .unkeyed_at_default(),
        // With the lever, 37 of the 127 failures were touches after a handover, φ* of half
        // of them beyond REACH_M: the first grasp left the other hand too short a lever
        // (issue 15's notes). Out of the key at its default.
        ParamSpec::boolean(
            "target_rigid_lever_ahead",
            false,
            "with target_rigid_lever: c also holds the action after the next, and a first grasp followed by a handover and a touch with the stick keeps the touched end at least the other arm's learn::rigid::least_lever and HANDOVER_GAP_M away where the other hand will grasp between them (learn::rigid::first_grasp_before_handover)",
        )
        .unkeyed_at_default(),
        // With the lever, 57 of the 127 failures were handovers, and in 38 of them the
        // holder's arm (mostly its wrist) ended at a joint limit short of its target, in 32
        // its last step at the velocity limit (issue 15's notes). Out of the key at its
        // default.
        ParamSpec::boolean(
            "target_rigid_hold_turn",
            false,
            "with target_rigid_reach_handover: a handover's holder keeps the turn of its hand at the switch and takes only the TCP of its target (kept within reach), so the hand and the stick only translate (learn::rigid::hold_turn); the grasping hand's rule follows the stick so carried (with target_rigid_follow it takes the stick where φ's holder has it)",
        )
        .unkeyed_at_default(),
        // With the holder's turn kept in execution, 17 of the 37 handovers that failed had
        // the grasping hand's target at REACH_M from its shoulder and the hand stalled 6-7 cm
        // short of it (issue 15's notes). Out of the key at its default.
        ParamSpec::float(
            "target_handover_reach",
            0.3,
            1.2,
            TrainConfig::RIGID_REACH_M,
            "with target_rigid_reach_handover: how far from its shoulder (m) a handover's grasping hand may take the stick (learn::rigid::handover_within_reach); 0.85 is learn::rigid::REACH_M, the other rules' reach",
        )
        .unkeyed_at_default(),
        // With the handover's reach in execution, 9 of the 21 handovers that failed on the
        // validation split had the grasping arm's wrist at a joint limit (issue 15's notes).
        // Out of the key at its default.
        ParamSpec::boolean(
            "target_rigid_half_turn",
            false,
            "with target_rigid_handover: a handover's grasping hand takes its rule target or the same grasp half a turn about its approach axis, whichever has its x axis nearer the hand's at the switch (learn::rigid::nearer_half_turn; the jaws close the same either way)",
        )
        .unkeyed_at_default(),
        // After the fit, 15 epochs of Adam left a first grasp's weights summing to 0.77 over
        // the stick's points (issue 15's notes).
        ParamSpec::boolean(
            "target_hold",
            false,
            "with target_lsq and affine_points: the affine point weights are held at their fit (each phase's target a fixed affine combination of the scene's points per phase symbol); the base head, which gives the heights and the hand's turn, still trains",
        ),
        // The target φ* reads the image through Ω; only the few rest rows of each trajectory
        // supervise it, and the CNN fits the training scenes' targets without learning where
        // the stick lies (issue 15's notes). The scene's geometry is a label of every image;
        // at 10 its loss (m²) weighs about as much as the target loss while Ω learns it.
        ParamSpec::float(
            "w_scene",
            0.0,
            1e6,
            10.0,
            "weight of Ω's auxiliary scene loss: a linear head on each image's CNN features regresses where the objects its masks show lie on the table (dataset::SCENE_GEOMETRY: goal, stick centre and axis, ends; m², mean over images); 0 leaves the head out",
        ),
        // The planner's grasp turns the hand's x towards end 1, and the paper's grasp image
        // (the stick's mask) does not say which end that is: the learnt grasps' yaw was then
        // uncorrelated with the stick's (issue 15's notes).
        ParamSpec::boolean(
            "grasp_end1",
            true,
            "a grasp's image shows end 1's mask in its second channel beside the stick's, since the planner's grasp turns the hand's x towards end 1 (dataset::image_objects); false: the paper's image, the stick's mask alone",
        ),
        ParamSpec::boolean(
            "coords",
            true,
            "two pixel-coordinate channels beside each image in Ω's CNN (CoordConv), for reading positions off the image",
        ),
        ParamSpec::boolean(
            "keypoints",
            false,
            "spatial soft-argmax keypoints beside Ω's CNN features: the expected pixel position of each channel of its second convolution",
        ),
        // The CNN reads the stick's position to about a pixel (3.5 cm on the table) on the
        // scenes it was not trained on, and a grasp closes within 3 cm of the axis; the
        // masks' centroids locate it to a fraction of a pixel (issue 15's notes).
        ParamSpec::boolean(
            "moments",
            false,
            "the masks' moments beside Ω's CNN features: each mask channel's presence, centroid, spreads and correlation at full resolution, and a learnt tanh layer of 64 on them (reason::mask_moments)",
        ),
        // The target φ*(c) reads c, which reads Ω's GRU; where the image alone says where the
        // stick is, the GRU's gates stand between it and the target (issue 15's notes).
        ParamSpec::boolean(
            "skip",
            true,
            "ĉ_k gains a linear term in the GRU's input at step k (the CNN's features of image k, with its keypoints when on, and the action's one-hot), a path from the image to c beside the recurrence",
        ),
        ParamSpec::int("n_c", 1, 4096, 64, "size of the controller parameters c_k"),
        ParamSpec::int(
            "n_e",
            1,
            4096,
            32,
            "output size n_E of ψ's MLP (ψ has six more rows with a target gain)",
        ),
        ParamSpec::int("psi_hidden", 1, 8192, 256, "width of ψ's two hidden layers"),
        ParamSpec::int(
            "gru_hidden",
            1,
            8192,
            256,
            "width of Ω's bidirectional GRU, per direction",
        ),
        ParamSpec::int("adapt_hidden", 1, 8192, 128, "width of C's GRU"),
        ParamSpec::int(
            "cnn_features",
            1,
            8192,
            128,
            "features of Ω's CNN per action-object image",
        ),
        ParamSpec::choice(
            "device",
            &DEVICES,
            "cpu",
            "where to train; cuda fails with a clear error where libtorch sees no GPU",
        ),
        ParamSpec::int(
            "threads",
            1,
            256,
            1,
            "libtorch's CPU threads (part of the key: the same seed and thread count give the same bytes)",
        ),
    ]
}

/// The declaration the `tampkit` binary plans with; its shard runs only in the worker.
pub struct Declaration;

pub fn declaration() -> std::sync::Arc<dyn Stage> {
    std::sync::Arc::new(Declaration)
}

impl Stage for Declaration {
    fn name(&self) -> &'static str {
        NAME
    }
    fn version(&self) -> u32 {
        VERSION
    }
    fn params(&self) -> Vec<ParamSpec> {
        params()
    }
    fn inputs(&self) -> Vec<&'static str> {
        vec!["scenes", "skeletons", "lgp", "mpc"]
    }
    fn shard_inputs(&self) -> Vec<&'static str> {
        vec![]
    }
    fn needs_worker(&self) -> bool {
        true
    }
    fn shards(&self, config: &StageConfig, _inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        let c = TrainConfig::from_config(config)?;
        Ok(vec![ShardSpec {
            id: c.run_id(),
            items: c.epochs as u64,
            params: serde_json::Value::Null,
        }])
    }
    fn run_shard(&self, _ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        Err(StageError::failed(
            NAME,
            "the train stage links libtorch and runs in tampkit-worker only; this binary has its declaration",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(sets: &[(&str, pipeline::Value)]) -> StageConfig {
        let mut values: std::collections::BTreeMap<String, pipeline::Value> = params()
            .into_iter()
            .map(|p| (p.key.to_string(), p.default))
            .collect();
        for (k, v) in sets {
            values.insert(k.to_string(), v.clone());
        }
        StageConfig {
            stage: NAME.into(),
            values,
            seed: 0,
        }
    }

    /// Claimed: a target gain without an anchored ψ (which has no target to pull towards) is
    /// refused with an error that names both settings; with one it is accepted.
    #[test]
    fn a_target_gain_needs_an_anchored_psi() {
        use pipeline::Value::{Bool, Float};
        let err = TrainConfig::from_config(&config(&[
            ("target_gain", Float(1.0)),
            ("anchored", Bool(false)),
        ]))
        .expect_err("target_gain without anchored");
        let text = err.to_string();
        assert!(
            text.contains("train.target_gain = 1") && text.contains("train.anchored = false"),
            "{text}"
        );
        let ok = TrainConfig::from_config(&config(&[("target_gain", Float(1.0))])).unwrap();
        assert_eq!((ok.target_gain, ok.anchored), (1.0, true));
    }

    /// Claimed: a target that follows the scene's points is refused without the geometry
    /// head that reads them (w_scene = 0) or without an anchored ψ, and a scene head on the
    /// moments without them, each naming the settings; with what they need they are accepted.
    #[test]
    fn target_points_need_the_geometry_head_and_an_anchored_psi() {
        use pipeline::Value::{Bool, Float};
        let points = ("target_points", Bool(true));
        for (sets, named) in [
            (
                vec![points.clone(), ("w_scene", Float(0.0))],
                "train.w_scene = 0",
            ),
            (
                vec![
                    points.clone(),
                    ("anchored", Bool(false)),
                    ("target_gain", Float(0.0)),
                ],
                "train.anchored = false",
            ),
        ] {
            let err = TrainConfig::from_config(&config(&sets)).expect_err(named);
            let text = err.to_string();
            assert!(
                text.contains("train.target_points") && text.contains(named),
                "{text}"
            );
        }
        assert!(
            TrainConfig::from_config(&config(std::slice::from_ref(&points)))
                .unwrap()
                .target_points
        );
        // The action's one-hot is for an anchored ψ's target.
        let err = TrainConfig::from_config(&config(&[
            ("target_action", Bool(true)),
            ("anchored", Bool(false)),
            ("target_gain", Float(0.0)),
        ]))
        .expect_err("an action for no target");
        assert!(err.to_string().contains("train.anchored = false"), "{err}");
        // The holder widens the action's one-hot.
        let err = TrainConfig::from_config(&config(&[("target_holder", Bool(true))]))
            .expect_err("a holder without the action");
        assert!(
            err.to_string().contains("train.target_action = false"),
            "{err}"
        );
        // Affine points need the points.
        let affine = ("affine_points", Bool(true));
        let err = TrainConfig::from_config(&config(std::slice::from_ref(&affine)))
            .expect_err("affine without points");
        assert!(
            err.to_string().contains("train.target_points = false"),
            "{err}"
        );
        assert!(
            TrainConfig::from_config(&config(&[affine.clone(), points.clone()]))
                .unwrap()
                .affine_points
        );
        // A scene head on the moments needs the moments.
        let on = ("scene_input", pipeline::Value::Str("moments".into()));
        let err =
            TrainConfig::from_config(&config(std::slice::from_ref(&on))).expect_err("no moments");
        assert!(err.to_string().contains("train.moments = false"), "{err}");
        let ok = TrainConfig::from_config(&config(&[on, ("moments", Bool(true))])).unwrap();
        assert_eq!(ok.scene_input, "moments");
        // Fitting the scene head needs the head on the moments.
        let fit = ("scene_fit", Bool(true));
        let err = TrainConfig::from_config(&config(std::slice::from_ref(&fit)))
            .expect_err("a fit without the moments' head");
        assert!(
            err.to_string().contains("train.scene_input = \"step\""),
            "{err}"
        );
        // The target fit needs a target, and solves only the affine point weights.
        let lsq = ("target_lsq", Bool(true));
        let unanchored = [
            lsq.clone(),
            ("anchored", Bool(false)),
            ("target_gain", Float(0.0)),
        ];
        let err = TrainConfig::from_config(&config(&unanchored))
            .expect_err("a target fit without an anchored ψ");
        assert!(err.to_string().contains("anchored = false"), "{err}");
        let anchored = ("anchored", Bool(true));
        let plain = [lsq.clone(), anchored.clone(), points.clone()];
        let err = TrainConfig::from_config(&config(&plain)).expect_err("plain point weights");
        assert!(err.to_string().contains("affine_points = false"), "{err}");
        let ok = [
            lsq.clone(),
            anchored.clone(),
            points.clone(),
            affine.clone(),
        ];
        assert!(TrainConfig::from_config(&config(&ok)).unwrap().target_lsq);
        // `flag` on `base` is refused with an error naming `missing`, and taken once `fixes`
        // are set as well.
        let needs = |base: &[(&str, pipeline::Value)],
                     flag: &str,
                     missing: &str,
                     fixes: &[(&str, pipeline::Value)]| {
            let mut sets = base.to_vec();
            sets.push((flag, Bool(true)));
            let err = TrainConfig::from_config(&config(&sets)).expect_err(flag);
            assert!(err.to_string().contains(missing), "{flag}: {err}");
            sets.extend_from_slice(fixes);
            TrainConfig::from_config(&config(&sets)).unwrap()
        };
        // Holding the weights needs their fit.
        let unfitted = [anchored.clone(), points.clone(), affine];
        assert!(needs(&unfitted, "target_hold", "target_lsq = false", &[lsq]).target_hold);
        // Holding the heights needs their fit per phase symbol.
        let action = ("target_action", Bool(true));
        let heights = needs(
            &ok,
            "target_hold_heights",
            "target_action = false",
            std::slice::from_ref(&action),
        );
        assert!(heights.target_hold_heights);
        // Counting a first grasp across the stick needs to know which grasps are first.
        let holder = ("target_holder", Bool(true));
        let across = needs(
            &ok,
            "target_lsq_across",
            "target_holder = false",
            &[action, holder],
        );
        assert!(across.target_lsq_across);
        // A rigid touch needs to know which hand holds the stick.
        let rigid = needs(
            &[anchored.clone(), points.clone()],
            "target_rigid",
            "target_holder = false",
            &[("target_action", Bool(true)), ("target_holder", Bool(true))],
        );
        assert!(rigid.target_rigid);
        // Both read what target_rigid gives c.
        let rigid_base = [
            anchored.clone(),
            points.clone(),
            ("target_action", Bool(true)),
            ("target_holder", Bool(true)),
        ];
        let on = [("target_rigid", Bool(true))];
        let handover = needs(
            &rigid_base,
            "target_rigid_handover",
            "target_rigid = false",
            &on,
        );
        assert!(handover.target_rigid_handover);
        let grasp = needs(
            &rigid_base,
            "target_rigid_grasp",
            "target_rigid = false",
            &on,
        );
        assert!(grasp.target_rigid_grasp);
        let reach = needs(
            &rigid_base,
            "target_rigid_reach",
            "target_rigid = false",
            &on,
        );
        assert!(reach.target_rigid_reach);
        let reach_handover = needs(
            &rigid_base,
            "target_rigid_reach_handover",
            "target_rigid_handover = false",
            &[
                ("target_rigid", Bool(true)),
                ("target_rigid_handover", Bool(true)),
            ],
        );
        assert!(reach_handover.target_rigid_reach_handover);
        let reaches = [
            ("target_rigid", Bool(true)),
            ("target_rigid_handover", Bool(true)),
            ("target_rigid_reach", Bool(true)),
            ("target_rigid_reach_handover", Bool(true)),
        ];
        let mut lever = None;
        for missing in ["target_rigid_reach", "target_rigid_reach_handover"] {
            let mut base = rigid_base.to_vec();
            base.extend(reaches.iter().filter(|(k, _)| *k != missing).cloned());
            lever = Some(needs(
                &base,
                "target_rigid_lever",
                &format!("{missing} = false"),
                &[(missing, Bool(true))],
            ));
        }
        let lever = lever.unwrap();
        let mut follow = rigid_base.to_vec();
        follow.extend_from_slice(&reaches[..2]);
        let follow = needs(
            &follow,
            "target_rigid_follow",
            "target_rigid_reach_handover = false",
            &[("target_rigid_reach_handover", Bool(true))],
        );
        assert!(follow.target_rigid_follow);
        let mut turn = rigid_base.to_vec();
        turn.extend_from_slice(&reaches[..2]);
        let turn = needs(
            &turn,
            "target_rigid_hold_turn",
            "target_rigid_reach_handover = false",
            &[("target_rigid_reach_handover", Bool(true))],
        );
        assert!(turn.target_rigid_hold_turn);
        let half = needs(
            &rigid_base,
            "target_rigid_half_turn",
            "target_rigid_handover = false",
            &reaches[..2],
        );
        assert!(half.target_rigid_half_turn);
        // A handover's reach set without the handover's reach rule does nothing: refused.
        let mut reach = rigid_base.to_vec();
        reach.push(("target_handover_reach", Float(0.8)));
        let err = TrainConfig::from_config(&config(&reach)).expect_err("a reach for no rule");
        assert!(
            err.to_string()
                .contains("target_rigid_reach_handover = false"),
            "{err}"
        );
        reach.extend_from_slice(&reaches[..2]);
        reach.push(("target_rigid_reach_handover", Bool(true)));
        assert_eq!(
            TrainConfig::from_config(&config(&reach))
                .unwrap()
                .target_handover_reach,
            0.8
        );
        let mut with_lever = rigid_base.to_vec();
        with_lever.extend_from_slice(&reaches);
        let ahead = needs(
            &with_lever,
            "target_rigid_lever_ahead",
            "target_rigid_lever = false",
            &[("target_rigid_lever", Bool(true))],
        );
        assert!(ahead.target_rigid_lever_ahead);
        assert!(lever.target_rigid_lever);
    }
}
