//! `train_metrics`: one row per (epoch, split) of a training run, and the test split's row at
//! the kept (best) epoch; `train_times`: the wall-clock time of each epoch (apart, so that the
//! metrics are byte-identical between an interrupted and an uninterrupted run).
//!
//! `train_metrics`:
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `variant` | utf8 | `full`, `mse`, `no_adaptation` or `no_recurrent` |
//! | `seed` | u32 | the training run's seed (initialisation and epoch order) |
//! | `epoch` | u32 | 1-based epoch; for `test`, the kept epoch |
//! | `split` | utf8 | `train` (the epoch's batches, each loss before its update), `val` (after the epoch) or `test` (the kept epoch's model) |
//! | `examples` | u32 | scene × skeleton examples seen, feasible or not |
//! | `feasible` | u32 | of them LGP-feasible (z* > 0) |
//! | `trajectories` | u32 | MPC rollouts in L_Δq and L_v (not those with a v** below −0.01, a broken cost-to-go) |
//! | `transitions` | u32 | their steps |
//! | `loss` | f64 | L = L_Δq + w_z L_z + w_v L_v + L_end + w_scene L_scene, each part as below |
//! | `l_dq` | f64 | L_Δq summed over a trajectory's steps, mean over trajectories |
//! | `l_z` | f64 | (z − label)², mean over examples; the label is z* raised to 1/τ at the train setting `z_temperature` τ (`learn::model::z_label`) |
//! | `l_v` | f64 | L_v summed over a trajectory's steps, mean over trajectories |
//! | `l_end` | f64 | the rest rows' terms, weighted (an anchored ψ's w_target‖φ* − φ(q_end)‖²), mean over trajectories |
//! | `l_scene` | f64 | Ω's auxiliary scene loss ‖g − g*‖² (m², the train setting `w_scene`), unweighted, mean over examples of their images' mean; 0 without it |
//! | `true_feasible` | f64 | fraction of the feasible examples with z > β (NaN without any) |
//! | `true_infeasible` | f64 | fraction of the infeasible examples with z ≤ β (NaN without any) |
//! | `best` | bool | this row's epoch is the kept one (lowest validation loss) |
//!
//! `train_times`: `variant`, `seed`, `epoch` as above, `train_s` and `val_s` (f64, seconds).

use arrow::array::{BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field};

use crate::solutions::column;
use crate::transitions::{Cols, build};
use crate::{Result, SchemaDef};

pub const NAME: &str = "train_metrics";
/// 2: `l_end`. 3: `l_scene`.
pub const VERSION: u32 = 3;
pub const TIMES_NAME: &str = "train_times";
pub const TIMES_VERSION: u32 = 1;

/// One (epoch, split) of a training run.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsRow {
    pub variant: String,
    pub seed: u32,
    pub epoch: u32,
    pub split: String,
    pub examples: u32,
    pub feasible: u32,
    pub trajectories: u32,
    pub transitions: u32,
    pub loss: f64,
    pub l_dq: f64,
    pub l_z: f64,
    pub l_v: f64,
    pub l_end: f64,
    pub l_scene: f64,
    pub true_feasible: f64,
    pub true_infeasible: f64,
    pub best: bool,
}

/// The wall-clock time of one epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeRow {
    pub variant: String,
    pub seed: u32,
    pub epoch: u32,
    pub train_s: f64,
    pub val_s: f64,
}

const U32_COLUMNS: [&str; 5] = [
    "examples",
    "feasible",
    "trajectories",
    "transitions",
    "epoch",
];
const F64_COLUMNS: [&str; 8] = [
    "loss",
    "l_dq",
    "l_z",
    "l_v",
    "l_end",
    "l_scene",
    "true_feasible",
    "true_infeasible",
];

pub fn schema() -> SchemaDef {
    let mut fields = vec![
        Field::new("variant", DataType::Utf8, false),
        Field::new("seed", DataType::UInt32, false),
        Field::new("epoch", DataType::UInt32, false),
        Field::new("split", DataType::Utf8, false),
    ];
    fields.extend(
        U32_COLUMNS[..4]
            .iter()
            .map(|c| Field::new(*c, DataType::UInt32, false)),
    );
    fields.extend(
        F64_COLUMNS
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.push(Field::new("best", DataType::Boolean, false));
    SchemaDef::new(NAME, VERSION, fields)
}

pub fn times_schema() -> SchemaDef {
    SchemaDef::new(
        TIMES_NAME,
        TIMES_VERSION,
        vec![
            Field::new("variant", DataType::Utf8, false),
            Field::new("seed", DataType::UInt32, false),
            Field::new("epoch", DataType::UInt32, false),
            Field::new("train_s", DataType::Float64, false),
            Field::new("val_s", DataType::Float64, false),
        ],
    )
}

pub fn to_batch(rows: &[MetricsRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    let columns = vec![
        c.str(|r| &r.variant),
        c.u32(|r| r.seed),
        c.u32(|r| r.epoch),
        c.str(|r| &r.split),
        c.u32(|r| r.examples),
        c.u32(|r| r.feasible),
        c.u32(|r| r.trajectories),
        c.u32(|r| r.transitions),
        c.f64(|r| r.loss),
        c.f64(|r| r.l_dq),
        c.f64(|r| r.l_z),
        c.f64(|r| r.l_v),
        c.f64(|r| r.l_end),
        c.f64(|r| r.l_scene),
        c.f64(|r| r.true_feasible),
        c.f64(|r| r.true_infeasible),
        c.bool(|r| r.best),
    ];
    build(&schema(), columns)
}

pub fn times_to_batch(rows: &[TimeRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    let columns = vec![
        c.str(|r| &r.variant),
        c.u32(|r| r.seed),
        c.u32(|r| r.epoch),
        c.f64(|r| r.train_s),
        c.f64(|r| r.val_s),
    ];
    build(&times_schema(), columns)
}

pub fn from_batch(batch: &RecordBatch) -> Result<Vec<MetricsRow>> {
    let s = |n: &str| column::<StringArray>(batch, NAME, n);
    let u = |n: &str| column::<UInt32Array>(batch, NAME, n);
    let f = |n: &str| column::<Float64Array>(batch, NAME, n);
    let (variant, split) = (s("variant")?, s("split")?);
    let (seed, epoch) = (u("seed")?, u("epoch")?);
    let us: Vec<&UInt32Array> = U32_COLUMNS[..4]
        .iter()
        .map(|n| u(n))
        .collect::<Result<_>>()?;
    let fs: Vec<&Float64Array> = F64_COLUMNS.iter().map(|n| f(n)).collect::<Result<_>>()?;
    let best = column::<BooleanArray>(batch, NAME, "best")?;
    Ok((0..batch.num_rows())
        .map(|i| MetricsRow {
            variant: variant.value(i).to_string(),
            seed: seed.value(i),
            epoch: epoch.value(i),
            split: split.value(i).to_string(),
            examples: us[0].value(i),
            feasible: us[1].value(i),
            trajectories: us[2].value(i),
            transitions: us[3].value(i),
            loss: fs[0].value(i),
            l_dq: fs[1].value(i),
            l_z: fs[2].value(i),
            l_v: fs[3].value(i),
            l_end: fs[4].value(i),
            l_scene: fs[5].value(i),
            true_feasible: fs[6].value(i),
            true_infeasible: fs[7].value(i),
            best: best.value(i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: a metrics row survives its Arrow batch unchanged (a NaN rate stays NaN), and
    /// the batch's schema is refused as the times table.
    #[test]
    fn metrics_round_trip() {
        let row = MetricsRow {
            variant: "full".into(),
            seed: 7,
            epoch: 3,
            split: "val".into(),
            examples: 40,
            feasible: 17,
            trajectories: 102,
            transitions: 4080,
            loss: 1.25,
            l_dq: 0.5,
            l_z: 0.125,
            l_v: 0.625,
            l_end: 0.0625,
            l_scene: 0.03125,
            true_feasible: 0.9375,
            true_infeasible: f64::NAN,
            best: true,
        };
        let b = to_batch(std::slice::from_ref(&row)).unwrap();
        let back = from_batch(&b).unwrap();
        assert_eq!(back.len(), 1);
        assert!(back[0].true_infeasible.is_nan());
        let clean = |r: &MetricsRow| MetricsRow {
            true_infeasible: 0.0,
            ..r.clone()
        };
        assert_eq!(clean(&back[0]), clean(&row));
        assert!(schema().check("m", &b.schema()).is_ok());
        assert!(times_schema().check("m", &b.schema()).is_err());
        let t = vec![TimeRow {
            variant: "mse".into(),
            seed: 1,
            epoch: 2,
            train_s: 3.5,
            val_s: 0.25,
        }];
        assert!(
            times_schema()
                .check("t", &times_to_batch(&t).unwrap().schema())
                .is_ok()
        );
    }
}
