//! `episodes`: one row per episode the `eval` stage ran in the physics world (paper §VI-B,
//! DESIGN.md §9): a learnt model's controllers (or the LGP path, open loop) carrying out a
//! skeleton, or a whole scene with the skeleton chosen as it goes (eq. 6).
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `split` | utf8 | the scenes' split |
//! | `scene` | u32 | scene index within the split |
//! | `skeleton` | u32 | the skeleton executed last (in scene modes, the one chosen at the end); `u32::MAX` when none was predicted feasible |
//! | `length` | u32 | its K (0 when none) |
//! | `actions` | utf8 | its actions by their logic names, `-`-joined (`grasp(R)-touchStick(end2)`; empty when none) |
//! | `lgp_feasible` | bool | LGP found that skeleton feasible |
//! | `variant` | utf8 | the model's variant (`lgp` for the open-loop replay of LGP paths) |
//! | `train_seed` | u32 | the training run's seed (0 for `lgp`) |
//! | `disturbance` | f64 | std (rad) of the noise added to q before every step; 0 for none |
//! | `mode` | utf8 | `skeletons` (every LGP-feasible skeleton, Table II), `scene` (eq. 6), `restarts` (eq. 6, restarted on failure), `switching` (eq. 6 under Fig. 3's scripted disturbance), `open_loop` (LGP paths) |
//! | `success` | bool | every action completed and the final distance below the goal radius |
//! | `final_distance_m` | f64 | TCP or stick end to the goal at the end; NaN when the last phase was not reached |
//! | `phases_completed` | u32 | phases of the last attempt completed |
//! | `steps` | u32 | control periods over all attempts |
//! | `switches` | u32 | times the chosen skeleton changed (scene modes) |
//! | `restarts` | u32 | restarts from the initial configuration used |
//! | `z` | f64 | Ω's predicted feasibility of the skeleton executed (NaN for `lgp`) |
//! | `goal_pressed` | bool | the goal button's sensor saw something in the last phase |
//! | `failure` | utf8 | why the last attempt failed; empty on success |

//!
//! `predictions` (its sibling): Ω's outputs on every skeleton of every evaluated scene, the
//! feasibility classifier and ranking of Table I, beside LGP's labels.
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `split`, `scene`, `skeleton`, `length` | utf8, u32, u32, u32 | which skeleton of which scene |
//! | `lgp_feasible` | bool | LGP found it feasible |
//! | `lgp_cost` | f64 | LGP's V₁* (+∞ when infeasible) |
//! | `z_star` | f64 | the label the model was trained towards: the data's z* raised to 1/τ at train.z_temperature τ (0 when infeasible) |
//! | `z` | f64 | Ω's predicted z |
//! | `v_bar` | f64 | Ω's v̄₁ (the first phase's cost-to-go offset) |
//! | `beta` | f64 | the training run's feasibility threshold: predicted feasible when z > beta |

use arrow::array::{BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field};

use crate::transitions::{Cols, Columns, build};
use crate::{Result, SchemaDef};

pub const NAME: &str = "episodes";
pub const VERSION: u32 = 1;

/// The modes of the `eval` stage, in the order of DESIGN.md §9.
pub const MODES: [&str; 5] = ["skeletons", "scene", "restarts", "switching", "open_loop"];

/// `skeleton` of an episode in which no skeleton was chosen.
pub const NO_SKELETON: u32 = u32::MAX;

#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub length: u32,
    pub actions: String,
    pub lgp_feasible: bool,
    pub variant: String,
    pub train_seed: u32,
    pub disturbance: f64,
    pub mode: String,
    pub success: bool,
    pub final_distance_m: f64,
    pub phases_completed: u32,
    pub steps: u32,
    pub switches: u32,
    pub restarts: u32,
    pub z: f64,
    pub goal_pressed: bool,
    pub failure: String,
}

pub fn schema() -> SchemaDef {
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    SchemaDef::new(
        NAME,
        VERSION,
        vec![
            f("split", DataType::Utf8),
            f("scene", DataType::UInt32),
            f("skeleton", DataType::UInt32),
            f("length", DataType::UInt32),
            f("actions", DataType::Utf8),
            f("lgp_feasible", DataType::Boolean),
            f("variant", DataType::Utf8),
            f("train_seed", DataType::UInt32),
            f("disturbance", DataType::Float64),
            f("mode", DataType::Utf8),
            f("success", DataType::Boolean),
            f("final_distance_m", DataType::Float64),
            f("phases_completed", DataType::UInt32),
            f("steps", DataType::UInt32),
            f("switches", DataType::UInt32),
            f("restarts", DataType::UInt32),
            f("z", DataType::Float64),
            f("goal_pressed", DataType::Boolean),
            f("failure", DataType::Utf8),
        ],
    )
}

pub fn to_batch(rows: &[EpisodeRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    build(
        &schema(),
        vec![
            c.str(|r| &r.split),
            c.u32(|r| r.scene),
            c.u32(|r| r.skeleton),
            c.u32(|r| r.length),
            c.str(|r| &r.actions),
            c.bool(|r| r.lgp_feasible),
            c.str(|r| &r.variant),
            c.u32(|r| r.train_seed),
            c.f64(|r| r.disturbance),
            c.str(|r| &r.mode),
            c.bool(|r| r.success),
            c.f64(|r| r.final_distance_m),
            c.u32(|r| r.phases_completed),
            c.u32(|r| r.steps),
            c.u32(|r| r.switches),
            c.u32(|r| r.restarts),
            c.f64(|r| r.z),
            c.bool(|r| r.goal_pressed),
            c.str(|r| &r.failure),
        ],
    )
}

pub fn from_batch(batch: &RecordBatch) -> Result<Vec<EpisodeRow>> {
    let c = Columns::new(batch, NAME);
    let s = |n: &str| c.str(n);
    let u = |n: &str| c.u32(n);
    let f = |n: &str| c.f64(n);
    let b = |n: &str| c.bool(n);
    let (split, actions, variant, mode, failure): (
        &StringArray,
        &StringArray,
        &StringArray,
        &StringArray,
        &StringArray,
    ) = (
        s("split")?,
        s("actions")?,
        s("variant")?,
        s("mode")?,
        s("failure")?,
    );
    let us: Vec<&UInt32Array> = [
        "scene",
        "skeleton",
        "length",
        "train_seed",
        "phases_completed",
        "steps",
        "switches",
        "restarts",
    ]
    .iter()
    .map(|n| u(n))
    .collect::<Result<_>>()?;
    let fs: Vec<&Float64Array> = ["disturbance", "final_distance_m", "z"]
        .iter()
        .map(|n| f(n))
        .collect::<Result<_>>()?;
    let bs: Vec<&BooleanArray> = ["lgp_feasible", "success", "goal_pressed"]
        .iter()
        .map(|n| b(n))
        .collect::<Result<_>>()?;
    Ok((0..batch.num_rows())
        .map(|i| EpisodeRow {
            split: split.value(i).to_string(),
            scene: us[0].value(i),
            skeleton: us[1].value(i),
            length: us[2].value(i),
            actions: actions.value(i).to_string(),
            lgp_feasible: bs[0].value(i),
            variant: variant.value(i).to_string(),
            train_seed: us[3].value(i),
            disturbance: fs[0].value(i),
            mode: mode.value(i).to_string(),
            success: bs[1].value(i),
            final_distance_m: fs[1].value(i),
            phases_completed: us[4].value(i),
            steps: us[5].value(i),
            switches: us[6].value(i),
            restarts: us[7].value(i),
            z: fs[2].value(i),
            goal_pressed: bs[2].value(i),
            failure: failure.value(i).to_string(),
        })
        .collect())
}

pub const PREDICTIONS_NAME: &str = "predictions";
pub const PREDICTIONS_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq)]
pub struct PredictionRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub length: u32,
    pub lgp_feasible: bool,
    pub lgp_cost: f64,
    pub z_star: f64,
    pub z: f64,
    pub v_bar: f64,
    pub beta: f64,
}

const PRED_F64: [&str; 5] = ["lgp_cost", "z_star", "z", "v_bar", "beta"];

pub fn predictions_schema() -> SchemaDef {
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    let mut fields = vec![
        f("split", DataType::Utf8),
        f("scene", DataType::UInt32),
        f("skeleton", DataType::UInt32),
        f("length", DataType::UInt32),
        f("lgp_feasible", DataType::Boolean),
    ];
    fields.extend(PRED_F64.iter().map(|n| f(n, DataType::Float64)));
    SchemaDef::new(PREDICTIONS_NAME, PREDICTIONS_VERSION, fields)
}

pub fn predictions_to_batch(rows: &[PredictionRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    build(
        &predictions_schema(),
        vec![
            c.str(|r| &r.split),
            c.u32(|r| r.scene),
            c.u32(|r| r.skeleton),
            c.u32(|r| r.length),
            c.bool(|r| r.lgp_feasible),
            c.f64(|r| r.lgp_cost),
            c.f64(|r| r.z_star),
            c.f64(|r| r.z),
            c.f64(|r| r.v_bar),
            c.f64(|r| r.beta),
        ],
    )
}

pub fn predictions_from_batch(batch: &RecordBatch) -> Result<Vec<PredictionRow>> {
    let c = Columns::new(batch, PREDICTIONS_NAME);
    let split = c.str("split")?;
    let us: Vec<&UInt32Array> = ["scene", "skeleton", "length"]
        .iter()
        .map(|n| c.u32(n))
        .collect::<Result<_>>()?;
    let fs: Vec<&Float64Array> = PRED_F64.iter().map(|n| c.f64(n)).collect::<Result<_>>()?;
    let feasible = c.bool("lgp_feasible")?;
    Ok((0..batch.num_rows())
        .map(|i| PredictionRow {
            split: split.value(i).to_string(),
            scene: us[0].value(i),
            skeleton: us[1].value(i),
            length: us[2].value(i),
            lgp_feasible: feasible.value(i),
            lgp_cost: fs[0].value(i),
            z_star: fs[1].value(i),
            z: fs[2].value(i),
            v_bar: fs[3].value(i),
            beta: fs[4].value(i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: an episode row and a prediction row survive their Arrow batches (NaN distance
    /// and an infinite cost included), and each schema refuses a batch of another table.
    #[test]
    fn episodes_round_trip() {
        let row = EpisodeRow {
            split: "test".into(),
            scene: 4,
            skeleton: 7,
            length: 2,
            actions: "graspR-touchS2".into(),
            lgp_feasible: true,
            variant: "full".into(),
            train_seed: 1,
            disturbance: 0.03,
            mode: "scene".into(),
            success: false,
            final_distance_m: f64::NAN,
            phases_completed: 1,
            steps: 93,
            switches: 2,
            restarts: 1,
            z: 0.75,
            goal_pressed: false,
            failure: "phase 2 (touchS2): 0.2 m".into(),
        };
        let b = to_batch(std::slice::from_ref(&row)).unwrap();
        assert!(schema().check("e", &b.schema()).is_ok());
        let back = from_batch(&b).unwrap();
        assert!(back[0].final_distance_m.is_nan());
        let clean = |r: &EpisodeRow| EpisodeRow {
            final_distance_m: 0.0,
            ..r.clone()
        };
        assert_eq!(clean(&back[0]), clean(&row));
        let other = crate::training::times_to_batch(&[]).unwrap();
        assert!(schema().check("e", &other.schema()).is_err());
        let p = PredictionRow {
            split: "test".into(),
            scene: 1,
            skeleton: 3,
            length: 2,
            lgp_feasible: false,
            lgp_cost: f64::INFINITY,
            z_star: 0.0,
            z: 0.125,
            v_bar: 0.5,
            beta: 0.25,
        };
        let pb = predictions_to_batch(std::slice::from_ref(&p)).unwrap();
        assert_eq!(predictions_from_batch(&pb).unwrap(), vec![p]);
        assert!(predictions_schema().check("p", &b.schema()).is_err());
    }
}
