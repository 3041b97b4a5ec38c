//! The `eval` stage's declaration: its config section, inputs and shards, with no libtorch.
//!
//! One stage instance is one (trained model, disturbance, mode): the `train` artifact's kept
//! checkpoint executed in the physics world on the scenes of one split (DESIGN.md §9, paper
//! §VI-B). The `tampkit` binary plans with this half (through `catalog`); `tampkit-worker`
//! registers `eval::stage::stage()` in its place, which runs the episodes.
//!
//! Shards are blocks of `shard_scenes` scenes inside each `scenes` shard of the split, so a
//! shard reads one file of each input and a killed evaluation resumes by the block.

use pipeline::config::Value;
use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
};
use serde_json::json;

pub const NAME: &str = "eval";
/// Code version of the stage (bump when the same settings give other episodes).
/// 2: a `predictions` table beside the episodes.
/// 3: convergence under disturbance over 20 steps below σ/4 (not 10 below σ/2).
/// 4: a missed grasp's failure says how far its target φ* was from the stick.
pub const VERSION: u32 = 4;
pub use schemas::episodes::MODES;
pub const SPLITS: [&str; 3] = ["train", "val", "test"];
pub const DEVICES: [&str; 2] = ["cpu", "cuda"];
/// The MCAP file of a shard: `mcap/<shard>.mcap`.
pub const MCAP_DIR: &str = "mcap";

/// A resolved `eval` section.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    pub mode: String,
    pub disturbance: f64,
    pub split: String,
    /// The first this many scenes of the split; 0 for all.
    pub scenes: usize,
    pub shard_scenes: usize,
    pub max_dq: f64,
    pub converged_dq: f64,
    pub phase_steps: usize,
    pub restarts: usize,
    /// The controller keeps a joint at its limit there (`learn::energy::policy_within`).
    pub joint_limits: bool,
    /// A handover's holder keeps its hand's turn at the switch in execution
    /// (`learn::rigid::hold_turn`), whatever the model was trained with.
    pub hold_turn: bool,
    /// How far from its shoulder a handover's grasping hand may take the stick in execution
    /// (m; `learn::energy::EnergyConfig::handover_reach_m`); 0 keeps the model's own
    /// (`train.target_handover_reach`).
    pub handover_reach: f64,
    /// A handover's grasp takes the nearer of its target's two half turns in execution
    /// (`learn::rigid::nearer_half_turn`), whatever the model was trained with.
    pub handover_half_turn: bool,
    pub grasp_reach: f64,
    pub goal_radius: f64,
    pub slip: f64,
    pub finger_opening: f64,
    pub jaws_align: bool,
    pub record: usize,
    pub mcap: bool,
    pub device: String,
    pub threads: i32,
}

impl EvalConfig {
    pub fn from_config(c: &StageConfig) -> Result<Self, StageError> {
        Ok(Self {
            mode: c.str("mode")?.to_string(),
            disturbance: c.float("disturbance")?,
            split: c.str("split")?.to_string(),
            scenes: c.usize("scenes")?,
            shard_scenes: c.usize("shard_scenes")?,
            max_dq: c.float("max_dq")?,
            converged_dq: c.float("converged_dq")?,
            phase_steps: c.usize("phase_steps")?,
            restarts: c.usize("restarts")?,
            joint_limits: c.bool("joint_limits")?,
            hold_turn: c.bool("hold_turn")?,
            handover_reach: c.float("handover_reach")?,
            handover_half_turn: c.bool("handover_half_turn")?,
            grasp_reach: c.float("grasp_reach")?,
            goal_radius: c.float("goal_radius")?,
            slip: c.float("slip")?,
            finger_opening: c.float("finger_opening")?,
            jaws_align: c.bool("jaws_align")?,
            record: c.usize("record")?,
            mcap: c.bool("mcap")?,
            device: c.str("device")?.to_string(),
            threads: c.int("threads")? as i32,
        })
    }
}

pub fn params() -> Vec<ParamSpec> {
    vec![
        ParamSpec::choice(
            "mode",
            &MODES,
            "skeletons",
            "skeletons: every LGP-feasible skeleton of every scene (Table II); scene: the skeleton chosen by eq. 6 among those predicted feasible, re-chosen every step; restarts: scene, restarted from the initial configuration after a failure (the failed skeleton left out); switching: scene under Fig. 3's scripted disturbance (right arm held, left arm pulled towards the stick for the first 20 steps); open_loop: the LGP paths replayed (the simulator's check)",
        ),
        ParamSpec::float(
            "disturbance",
            0.0,
            1.0,
            0.0,
            "std (rad) of the Gaussian noise added to q before every step (paper: 0.03); 0 for none",
        ),
        ParamSpec::choice("split", &SPLITS, "test", "the scenes evaluated"),
        ParamSpec::int(
            "scenes",
            0,
            1_000_000,
            0,
            "evaluate the first this many scenes of the split; 0 for all",
        ),
        ParamSpec::int(
            "shard_scenes",
            1,
            100_000,
            25,
            "scenes per shard (a shard is a block inside one scenes shard)",
        ),
        ParamSpec::float(
            "max_dq",
            1e-6,
            10.0,
            0.1,
            "velocity limit: the largest |Δq_j| of a control step (rad)",
        ),
        ParamSpec::float(
            "converged_dq",
            1e-9,
            1.0,
            1e-3,
            "a phase's controller has converged when every |Δq_j| is below this; under disturbance, when every joint's mean motion over 20 steps is below the larger of this and disturbance/4",
        ),
        ParamSpec::int(
            "phase_steps",
            1,
            100_000,
            60,
            "time limit of a phase in control steps (the data's phases have 20)",
        ),
        ParamSpec::int(
            "restarts",
            0,
            100,
            3,
            "restarts from the initial configuration in mode restarts (paper: 3)",
        ),
        // Of the phases that missed with the rigid touch and handover, 80 of 187 ended with a
        // joint of the moving arm at a limit, where the executor clamps it and eq. 4's step
        // keeps pushing it there (issue 15's notes). Added after the eval artifacts of the
        // settings before it: out of the key at its default.
        ParamSpec::boolean(
            "joint_limits",
            false,
            "the controller knows the joint limits: a joint at a limit that eq. 4's step would take beyond it is held there and the other joints take the best step without it (the quadratic of eq. 4 minimised within the limits, learn::energy::policy_within); false is eq. 4's step, clamped at the limits by the executor",
        )
        .unkeyed_at_default(),
        // With the lever, 57 of the 127 failures were handovers, in 38 of them the holder's
        // arm (mostly its wrist) at a joint limit short of its target; trained with the rule
        // (train.target_rigid_hold_turn) the model's other phases got worse (issue 15's
        // notes). Out of the key at its default.
        ParamSpec::boolean(
            "hold_turn",
            false,
            "in execution a handover's holder keeps the turn of its hand at the switch and takes only its target's TCP, the grasp following the stick so carried (where φ's holder has it with target_rigid_follow; learn::rigid::hold_turn, the rule of train.target_rigid_hold_turn applied to a model trained with or without it); needs a model trained with train.target_rigid_reach_handover",
        )
        .unkeyed_at_default(),
        // The grasping hands of the handovers that failed mostly stalled 6–7 cm short of
        // targets 0.84–0.86 m from their shoulders (issue 15's notes). Out of the key at its
        // default.
        ParamSpec::float(
            "handover_reach",
            0.0,
            2.0,
            0.0,
            "in execution, how far from its shoulder a handover's grasping hand may take the stick (m; the rule of train.target_handover_reach applied to a model trained with train.target_rigid_reach_handover, whatever reach it was trained with); 0 keeps the model's own",
        )
        .unkeyed_at_default(),
        // Of the handovers that failed on the validation split with the reach above, 9 of 21
        // had the grasping arm's wrist at a joint limit (issue 15's notes). Out of the key at
        // its default.
        ParamSpec::boolean(
            "handover_half_turn",
            false,
            "in execution a handover's grasping hand takes its rule target or the same grasp half a turn about its approach axis, whichever has its x axis nearer the hand's at the switch (learn::rigid::nearer_half_turn, the rule of train.target_rigid_half_turn); needs a model trained with train.target_rigid_handover",
        )
        .unkeyed_at_default(),
        ParamSpec::float(
            "grasp_reach",
            1e-4,
            1.0,
            0.03,
            "a grasp closes only with the TCP this close to the stick's axis (m)",
        ),
        ParamSpec::float(
            "goal_radius",
            1e-4,
            10.0,
            0.10,
            "success: TCP or stick end this close to the goal at the end (m; paper: 0.1)",
        ),
        ParamSpec::float(
            "slip",
            1e-5,
            1.0,
            0.02,
            "a held stick may slip this far in the grasp and still count as held (m)",
        ),
        ParamSpec::float(
            "finger_opening",
            1e-4,
            10.0,
            0.08,
            "the hand's widest opening (m; a Panda's: 0.08): a grasp closes only where the stick's section along the fingers' closing axis, 2r/cos of their angle off across it, fits",
        ),
        // The executed grasps meet the stick with the fingers a median 42° off across it
        // (issue 15's notes); a round stick squeezed between two parallel pads turns into their
        // plane, so a weld at the angle of first contact holds it where no gripper would.
        ParamSpec::boolean(
            "jaws_align",
            true,
            "a closing grasp turns the stick into the fingers' plane about the grasp point (about the vertical for a stick lying on the table), as parallel pads squeezing a round stick do; false welds it at the angle the hand met it",
        ),
        ParamSpec::int(
            "record",
            0,
            100_000,
            2,
            "episodes per shard recorded for Rerun (arms, stick, Ṽ curves on sim_time)",
        ),
        ParamSpec::boolean(
            "mcap",
            true,
            "write every episode of a shard to mcap/<shard>.mcap",
        ),
        ParamSpec::choice(
            "device",
            &DEVICES,
            "cpu",
            "where the networks run; cuda fails with a clear error where libtorch sees no GPU",
        ),
        ParamSpec::int("threads", 1, 256, 1, "libtorch's CPU threads per shard"),
    ]
}

fn int_of(v: Option<&Value>) -> Option<usize> {
    match v {
        Some(Value::Int(i)) if *i >= 0 => Some(*i as usize),
        _ => None,
    }
}

/// The blocks of the split: (scenes shard id, first scene, end scene) in shard order, from
/// the `scenes` artifact's settings (each of its shards holds `shard_size` scenes of a split).
pub fn blocks(
    c: &EvalConfig,
    scenes: &pipeline::store::Artifact,
) -> Result<Vec<(String, usize, usize)>, StageError> {
    let cfg = &scenes.manifest.config;
    let bad = |what: &str| StageError::Input {
        artifact: "scenes".into(),
        message: format!("its manifest has no integer `{what}` setting"),
    };
    let n = int_of(cfg.get(c.split.as_str())).ok_or_else(|| bad(&c.split))?;
    let size = int_of(cfg.get("shard_size"))
        .ok_or_else(|| bad("shard_size"))?
        .max(1);
    let n = if c.scenes > 0 { n.min(c.scenes) } else { n };
    let mut out = Vec::new();
    let mut first = 0;
    while first < n {
        let shard = format!("{}-{:05}", c.split, first / size);
        let shard_end = ((first / size) + 1) * size;
        let end = (first + c.shard_scenes).min(shard_end).min(n);
        out.push((shard, first, end));
        first = end;
    }
    Ok(out)
}

/// What one shard evaluates.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    /// The `scenes` (and `lgp`) shard holding the scenes.
    pub shard: String,
    pub first: u32,
    pub end: u32,
}

impl Block {
    pub fn of(spec: &ShardSpec) -> Result<Self, StageError> {
        let p = &spec.params;
        let bad = || StageError::failed(NAME, format!("shard {}: malformed params {p}", spec.id));
        Ok(Self {
            shard: p["shard"].as_str().ok_or_else(bad)?.to_string(),
            first: p["first"].as_u64().ok_or_else(bad)? as u32,
            end: p["end"].as_u64().ok_or_else(bad)? as u32,
        })
    }
}

/// The declaration the `tampkit` binary plans with; its shards run only in the worker.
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
        vec!["scenes", "skeletons", "lgp", "train"]
    }
    fn shard_inputs(&self) -> Vec<&'static str> {
        vec!["scenes"]
    }
    fn uses_seed(&self) -> bool {
        true
    }
    fn needs_worker(&self) -> bool {
        true
    }
    fn shards(&self, config: &StageConfig, inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        let c = EvalConfig::from_config(config)?;
        Ok(blocks(&c, inputs.get("scenes")?)?
            .into_iter()
            .map(|(shard, first, end)| ShardSpec {
                id: format!("{shard}-{first:05}"),
                items: (end - first) as u64,
                params: json!({"shard": shard, "first": first, "end": end}),
            })
            .collect())
    }
    fn run_shard(&self, _ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        Err(StageError::failed(
            NAME,
            "the eval stage links libtorch and runs in tampkit-worker only; this binary has its declaration",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: blocks cover the split's scenes once each, in order, never across a scenes
    /// shard, and `scenes` cuts the split short.
    #[test]
    fn blocks_cover_the_split_within_scene_shards() {
        let mut config = std::collections::BTreeMap::new();
        config.insert("test".to_string(), Value::Int(230));
        config.insert("shard_size".to_string(), Value::Int(100));
        let art = pipeline::store::Artifact {
            dir: "/nowhere".into(),
            manifest: pipeline::store::Manifest {
                format: 1,
                stage: "scenes".into(),
                version: 1,
                key: "k".into(),
                config,
                seed: None,
                inputs: Default::default(),
                files: vec![],
                rows: Default::default(),
                shards: 3,
                timings: Default::default(),
                project_version: String::new(),
            },
        };
        let mut c = EvalConfig {
            mode: "skeletons".into(),
            disturbance: 0.0,
            split: "test".into(),
            scenes: 0,
            shard_scenes: 40,
            max_dq: 0.1,
            converged_dq: 1e-3,
            phase_steps: 60,
            restarts: 3,
            joint_limits: false,
            hold_turn: false,
            handover_reach: 0.0,
            handover_half_turn: false,
            grasp_reach: 0.03,
            goal_radius: 0.1,
            slip: 0.02,
            finger_opening: 0.08,
            jaws_align: true,
            record: 0,
            mcap: true,
            device: "cpu".into(),
            threads: 1,
        };
        let b = blocks(&c, &art).unwrap();
        let want: Vec<(String, usize, usize)> = [
            ("test-00000", 0, 40),
            ("test-00000", 40, 80),
            ("test-00000", 80, 100),
            ("test-00001", 100, 140),
            ("test-00001", 140, 180),
            ("test-00001", 180, 200),
            ("test-00002", 200, 230),
        ]
        .iter()
        .map(|(s, a, b)| (s.to_string(), *a, *b))
        .collect();
        assert_eq!(b, want);
        c.scenes = 50;
        assert_eq!(blocks(&c, &art).unwrap().last().unwrap().2, 50);
        c.split = "val".into();
        assert!(blocks(&c, &art).unwrap_err().to_string().contains("`val`"));
    }
}
