//! `solutions`: one row per scene × skeleton, what the LGP trajectory optimiser found
//! (DESIGN.md §6). A numerical failure is a row with its status, never a missing row.
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `split` | utf8 | the scene's split |
//! | `scene` | u32 | the scene's index within its split |
//! | `skeleton` | u32 | id in the `skeletons` table |
//! | `length` | u32 | K, actions in the skeleton |
//! | `status` | utf8 | `feasible`, `infeasible` or `numerical_failure` |
//! | `feasible` | bool | status = feasible |
//! | `cost` | f64 | V_1 = Σ_t f_t of the returned path (V_1* when feasible) |
//! | `z` | f64 | z* = exp(−V_1*/scale) for feasible rows, 0 otherwise |
//! | `eq_violation` | f64 | largest \|h_eq\| over the path |
//! | `ineq_violation` | f64 | largest h_ineq over the path, 0 when every inequality holds |
//! | `touch_distance_m` | f64 | ‖TCP or stick end − goal‖ at the final step |
//! | `min_distance_m` | f64 | smallest signed collision distance over the path's steps (all pairs) |
//! | `iterations` | u32 | Gauss–Newton iterations, every initialisation tried |
//! | `init` | u32 | the initialisation that gave the row's path |
//! | `steps` | u32 | K·T |
//! | `q` | list<f64> | the path q_1..q_{KT}, row-major steps × 14 (left arm first) |
//! | `s` | list<f64> | the attachment parameter s_t per step (m along the stick from its centre) |
//! | `grasp_s` | list<f64> | per grasp action in the skeleton, its grasp parameter (m) |
//! | `multiplier_step` | list<u32> | step t (1-based) of each Lagrange multiplier at the path |
//! | `multiplier_row` | list<utf8> | its constraint row's label at that step (`lgp::rows`: `continuity`, `touch.x`, `grasp.eq3`, `limit.L.q4.upper`, `grasp.ineq1`, `collision.L.link3~stick`, `collision.L.palm~table@2` for interior point 2) |
//! | `multiplier` | list<f64> | its value (L = f + λᵀh_eq + κᵀh_ineq, κ ≥ 0; only non-zero inequality multipliers) |
//!
//! The file metadata `tampkit.row_catalogue` ([`META_ROW_CATALOGUE`]) describes the row layout
//! the labels were written with (the collision model's bodies in order, the row kinds); a
//! reader passes its own to [`schema`] and a file of another layout is an error, not
//! multipliers attached to other rows.
//!
//! Solve times (wall clock, not a function of the inputs) live in the sibling table
//! `solve_times` so that the solutions are byte-identical across runs and thread counts.

use std::sync::Arc;

use arrow::array::{
    Array, BooleanArray, Float64Array, ListArray, RecordBatch, StringArray, UInt32Array,
};
use arrow::datatypes::{DataType, Field};

use crate::parquet_io::list_array;
use crate::{Result, SchemaDef, SchemaError};

pub const NAME: &str = "solutions";
pub const VERSION: u32 = 3;
pub const TIMES_NAME: &str = "solve_times";
pub const TIMES_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq)]
pub struct SolutionRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub length: u32,
    pub status: String,
    pub feasible: bool,
    pub cost: f64,
    pub z: f64,
    pub eq_violation: f64,
    pub ineq_violation: f64,
    pub touch_distance_m: f64,
    pub min_distance_m: f64,
    pub iterations: u32,
    pub init: u32,
    pub steps: u32,
    pub q: Vec<f64>,
    pub s: Vec<f64>,
    pub grasp_s: Vec<f64>,
    pub multiplier_step: Vec<u32>,
    pub multiplier_row: Vec<String>,
    pub multiplier: Vec<f64>,
}

/// Wall-clock time of one solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveTimeRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub length: u32,
    pub solve_ms: f64,
}

const F64_COLUMNS: [&str; 6] = [
    "cost",
    "z",
    "eq_violation",
    "ineq_violation",
    "touch_distance_m",
    "min_distance_m",
];
const LIST_COLUMNS: [&str; 4] = ["q", "s", "grasp_s", "multiplier"];
/// Metadata key of the row catalogue (`lgp::rows::catalogue`) the labels were written with.
pub const META_ROW_CATALOGUE: &str = "tampkit.row_catalogue";

fn f64_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Float64, false)))
}

fn u32_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::UInt32, false)))
}

fn utf8_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Utf8, false)))
}

/// The table whose multiplier labels follow `row_catalogue` (`lgp::rows::catalogue()`).
pub fn schema(row_catalogue: &str) -> SchemaDef {
    SchemaDef {
        metadata: vec![(META_ROW_CATALOGUE, row_catalogue.to_string())],
        ..layout()
    }
}

fn layout() -> SchemaDef {
    let mut fields = vec![
        Field::new("split", DataType::Utf8, false),
        Field::new("scene", DataType::UInt32, false),
        Field::new("skeleton", DataType::UInt32, false),
        Field::new("length", DataType::UInt32, false),
        Field::new("status", DataType::Utf8, false),
        Field::new("feasible", DataType::Boolean, false),
    ];
    fields.extend(
        F64_COLUMNS
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.extend(
        ["iterations", "init", "steps"]
            .iter()
            .map(|c| Field::new(*c, DataType::UInt32, false)),
    );
    fields.extend(
        LIST_COLUMNS[..3]
            .iter()
            .map(|c| Field::new(*c, f64_list(), false)),
    );
    fields.push(Field::new("multiplier_step", u32_list(), false));
    fields.push(Field::new("multiplier_row", utf8_list(), false));
    fields.push(Field::new(LIST_COLUMNS[3], f64_list(), false));
    SchemaDef::new(NAME, VERSION, fields)
}

pub fn times_schema() -> SchemaDef {
    SchemaDef {
        name: TIMES_NAME,
        version: TIMES_VERSION,
        fields: vec![
            Field::new("split", DataType::Utf8, false),
            Field::new("scene", DataType::UInt32, false),
            Field::new("skeleton", DataType::UInt32, false),
            Field::new("length", DataType::UInt32, false),
            Field::new("solve_ms", DataType::Float64, false),
        ],
        metadata: Vec::new(),
    }
}

fn build(def: &SchemaDef, columns: Vec<Arc<dyn Array>>) -> Result<RecordBatch> {
    RecordBatch::try_new(def.arrow_schema(), columns).map_err(|e| SchemaError::Build {
        table: def.name.into(),
        message: e.to_string(),
    })
}

pub fn to_batch(rows: &[SolutionRow]) -> Result<RecordBatch> {
    let u = |get: fn(&SolutionRow) -> u32| {
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(get))) as Arc<dyn Array>
    };
    let f = |get: fn(&SolutionRow) -> f64| {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(get))) as Arc<dyn Array>
    };
    let u32s = |get: fn(&SolutionRow) -> &[u32]| {
        Arc::new(list_array(
            rows.iter().map(get),
            DataType::UInt32,
            |v: Vec<u32>| Arc::new(UInt32Array::from(v)),
        )) as Arc<dyn Array>
    };
    let strs = |get: fn(&SolutionRow) -> &[String]| {
        Arc::new(list_array(
            rows.iter().map(get),
            DataType::Utf8,
            |v: Vec<String>| Arc::new(StringArray::from(v)),
        )) as Arc<dyn Array>
    };
    let l = |get: fn(&SolutionRow) -> &[f64]| {
        Arc::new(list_array(
            rows.iter().map(get),
            DataType::Float64,
            |v: Vec<f64>| Arc::new(Float64Array::from(v)),
        )) as Arc<dyn Array>
    };
    let columns: Vec<Arc<dyn Array>> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.split.as_str()),
        )),
        u(|r| r.scene),
        u(|r| r.skeleton),
        u(|r| r.length),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.status.as_str()),
        )),
        Arc::new(BooleanArray::from(
            rows.iter().map(|r| r.feasible).collect::<Vec<bool>>(),
        )),
        f(|r| r.cost),
        f(|r| r.z),
        f(|r| r.eq_violation),
        f(|r| r.ineq_violation),
        f(|r| r.touch_distance_m),
        f(|r| r.min_distance_m),
        u(|r| r.iterations),
        u(|r| r.init),
        u(|r| r.steps),
        l(|r| &r.q),
        l(|r| &r.s),
        l(|r| &r.grasp_s),
        u32s(|r| &r.multiplier_step),
        strs(|r| &r.multiplier_row),
        l(|r| &r.multiplier),
    ];
    build(&layout(), columns)
}

pub fn times_to_batch(rows: &[SolveTimeRow]) -> Result<RecordBatch> {
    let columns: Vec<Arc<dyn Array>> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.split.as_str()),
        )),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.scene))),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.skeleton),
        )),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.length))),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.solve_ms),
        )),
    ];
    build(&times_schema(), columns)
}

pub(crate) fn column<'a, A: Array + 'static>(
    batch: &'a RecordBatch,
    table: &str,
    name: &str,
) -> Result<&'a A> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<A>())
        .ok_or_else(|| SchemaError::Build {
            table: table.into(),
            message: format!("column `{name}` missing or mistyped"),
        })
}

pub fn from_batch(batch: &RecordBatch) -> Result<Vec<SolutionRow>> {
    let s = |n: &str| column::<StringArray>(batch, NAME, n);
    let u = |n: &str| column::<UInt32Array>(batch, NAME, n);
    let f = |n: &str| column::<Float64Array>(batch, NAME, n);
    let l = |n: &str| column::<ListArray>(batch, NAME, n);
    let (split, status) = (s("split")?, s("status")?);
    let (scene, skeleton, length, iterations, init, steps) = (
        u("scene")?,
        u("skeleton")?,
        u("length")?,
        u("iterations")?,
        u("init")?,
        u("steps")?,
    );
    let feasible = column::<BooleanArray>(batch, NAME, "feasible")?;
    let fs: Vec<&Float64Array> = F64_COLUMNS.iter().map(|c| f(c)).collect::<Result<_>>()?;
    let ls: Vec<&ListArray> = LIST_COLUMNS.iter().map(|c| l(c)).collect::<Result<_>>()?;
    let (steps_list, rows_list) = (l("multiplier_step")?, l("multiplier_row")?);
    let row_steps = |i: usize| -> Result<Vec<u32>> {
        let v = steps_list.value(i);
        v.as_any()
            .downcast_ref::<UInt32Array>()
            .map(|a| a.values().to_vec())
            .ok_or_else(|| SchemaError::Build {
                table: NAME.into(),
                message: "column `multiplier_step` items are not u32".into(),
            })
    };
    let row_labels = |i: usize| -> Result<Vec<String>> {
        let v = rows_list.value(i);
        v.as_any()
            .downcast_ref::<StringArray>()
            .map(|a| {
                a.iter()
                    .map(|s| s.unwrap_or_default().to_string())
                    .collect()
            })
            .ok_or_else(|| SchemaError::Build {
                table: NAME.into(),
                message: "column `multiplier_row` items are not utf8".into(),
            })
    };
    let row_list = |k: usize, i: usize| -> Result<Vec<f64>> {
        let v = ls[k].value(i);
        v.as_any()
            .downcast_ref::<Float64Array>()
            .map(|a| a.values().to_vec())
            .ok_or_else(|| SchemaError::Build {
                table: NAME.into(),
                message: format!("column `{}` items are not f64", LIST_COLUMNS[k]),
            })
    };
    (0..batch.num_rows())
        .map(|i| {
            Ok(SolutionRow {
                split: split.value(i).to_string(),
                scene: scene.value(i),
                skeleton: skeleton.value(i),
                length: length.value(i),
                status: status.value(i).to_string(),
                feasible: feasible.value(i),
                cost: fs[0].value(i),
                z: fs[1].value(i),
                eq_violation: fs[2].value(i),
                ineq_violation: fs[3].value(i),
                touch_distance_m: fs[4].value(i),
                min_distance_m: fs[5].value(i),
                iterations: iterations.value(i),
                init: init.value(i),
                steps: steps.value(i),
                q: row_list(0, i)?,
                s: row_list(1, i)?,
                grasp_s: row_list(2, i)?,
                multiplier_step: row_steps(i)?,
                multiplier_row: row_labels(i)?,
                multiplier: row_list(3, i)?,
            })
        })
        .collect()
}

pub fn times_from_batch(batch: &RecordBatch) -> Result<Vec<SolveTimeRow>> {
    let split = column::<StringArray>(batch, TIMES_NAME, "split")?;
    let u = |n: &str| column::<UInt32Array>(batch, TIMES_NAME, n);
    let (scene, skeleton, length) = (u("scene")?, u("skeleton")?, u("length")?);
    let ms = column::<Float64Array>(batch, TIMES_NAME, "solve_ms")?;
    Ok((0..batch.num_rows())
        .map(|i| SolveTimeRow {
            split: split.value(i).to_string(),
            scene: scene.value(i),
            skeleton: skeleton.value(i),
            length: length.value(i),
            solve_ms: ms.value(i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip() {
        let row = SolutionRow {
            split: "test".into(),
            scene: 3,
            skeleton: 7,
            length: 3,
            status: "feasible".into(),
            feasible: true,
            cost: 0.4,
            z: (-0.4f64).exp(),
            eq_violation: 1e-5,
            ineq_violation: -1e-3,
            touch_distance_m: 2e-4,
            min_distance_m: 0.006,
            iterations: 50,
            init: 0,
            steps: 2,
            q: (0..28).map(|i| i as f64 * 0.1).collect(),
            s: vec![0.0, 0.1],
            grasp_s: vec![0.1],
            multiplier_step: vec![1, 2],
            multiplier_row: vec!["continuity".into(), "collision.L.link3~stick".into()],
            multiplier: vec![0.5, 0.02],
        };
        let rows = vec![
            row.clone(),
            SolutionRow {
                status: "infeasible".into(),
                feasible: false,
                z: 0.0,
                grasp_s: vec![],
                ..row
            },
        ];
        assert_eq!(from_batch(&to_batch(&rows).unwrap()).unwrap(), rows);
        let t = vec![SolveTimeRow {
            split: "val".into(),
            scene: 1,
            skeleton: 2,
            length: 2,
            solve_ms: 3.5,
        }];
        assert_eq!(times_from_batch(&times_to_batch(&t).unwrap()).unwrap(), t);
    }
}
