//! `transitions`: one row per step of a noisy MPC rollout around an LGP solution, the
//! dataset D of paper §V-A (DESIGN.md §7); `rollouts`: one summary row per rollout;
//! `rollout_times`: its wall-clock times (apart, so that the other two are byte-identical
//! across runs and thread counts).
//!
//! `transitions` (rows of one rollout are consecutive and in step order):
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `split` | utf8 | the scene's split |
//! | `scene` | u32 | the scene's index within its split (its images: the `scenes` table) |
//! | `skeleton` | u32 | id in the `skeletons` table |
//! | `rollout` | u32 | rollout index for this scene × skeleton |
//! | `t` | u32 | step, 1-based (x_t is chosen; x_{t−1} is the noisy state) |
//! | `phase` | u32 | k, 0-based phase (action) of step t |
//! | `q_prev` | list<f64> (14) | q_{t−1}, noise included, left arm first |
//! | `s_prev` | f64 | s_{t−1}, the attachment parameter (m along the stick) |
//! | `dq` | list<f64> (14) | Δq** = q_t** − q_{t−1}, the one-step MPC's answer |
//! | `s` | f64 | s_t** |
//! | `v` | f64 | v** = V_{t+1}(x_t**), the KODP cost-to-go after the step (0 after the last) |
//! | `step_cost` | f64 | f_t(x_{t−1}, x_t**) |
//! | `control_weight` | f64 | R of the step: f_t's weight on ‖Δq‖² in force at step t |
//! | `z` | f64 | z* = exp(−V₁/cost_scale) of the path the rollouts start from (the refined LGP path; V₁ is the rollouts' `nominal_cost`) |
//! | `hess_v` | list<f64> (105) | q-block of ∇²V_{t+1} at x_t* (14 × 14, upper triangle) |
//! | `hess_f` | list<f64> (105) | q-block of ∇²_{q_t} f_t (upper triangle) |
//! | `active_row` | list<utf8> | the step's rows active in its last QP (every equality; the inequalities with a dual above 1e-7), by `lgp::rows` label |
//! | `active_dual` | list<f64> | their QP duals (an inequality's ≥ 0), one per label |
//! | `active_grad` | list<f64> (14 per label) | their gradients with respect to q_t at x_t**, row after row: ∇h∇hᵀ of H_t is built from these, weighted per row kind by the reader |
//! | `eq_violation` | f64 | largest \|h_eq\| of the step at x_t** |
//! | `ineq_violation` | f64 | largest inequality value at x_t**, 0 when all hold |
//! | `interior_violation` | f64 | largest interior-point collision row beyond its share inherited from the noisy x_{t−1} |
//! | `relaxed` | bool | a row of the step is violated beyond tolerance (1e-3) at x_t**: the QP's elastic relaxation gave it up |
//! | `qp_solved` | bool | clarabel solved the step's last QP |
//! | `converged` | bool | the last QP's step was taken whole, so that x_t** is its answer and the active rows' duals are its KKT multipliers |
//! | `sqp_iterations` | u32 | SQP iterations of the step |
//!
//! A symmetric 14 × 14 block is stored as its upper triangle, row by row: (0,0), (0,1) …
//! (0,13), (1,1) … (13,13); entry (i, j), i ≤ j, is at i·14 − i(i−1)/2 + (j − i).
//!
//! `rollouts`: one row per rollout, and one row (rollout 0, 0 steps) for a scene × skeleton
//! whose rollouts could not start. `split`, `scene`, `skeleton`, `rollout`, `steps` (u32),
//! `noise_std` (f64, rad), `final_touch_m` (‖touch point − goal‖ after the last step),
//! `max_eq_violation`, `max_ineq_violation`, `max_interior_violation` (f64, over the steps),
//! `completed` (bool: no failure, final touch ≤ 2 cm and no eq, ineq or interior row violated
//! by more than 1e-3), `max_deviation_rad` (largest |q_t − q*_t| from the nominal path),
//! `cost` (Σ f_t of the rollout), `nominal_cost` (Σ f_t of the refined LGP path: V₁),
//! `sqp_iterations` (u32, total), `failure` (utf8: "" or why the rollout failed, e.g.
//! `cost_to_go: not positive definite`, `qp: step 12 not solved`).
//!
//! `rollout_times`: `split`, `scene`, `skeleton`, `rollout`, `step_ms` (list<f64>, the wall
//! time of each one-step solve).

use std::sync::Arc;

use arrow::array::{
    Array, BooleanArray, Float64Array, ListArray, RecordBatch, StringArray, UInt32Array,
};
use arrow::datatypes::{DataType, Field};

use crate::parquet_io::list_array;
use crate::{Result, SchemaDef, SchemaError};

pub const NAME: &str = "transitions";
/// 2: `control_weight`; the active rows (`active_row`, `active_dual`, `active_grad`) from the
/// QP's duals instead of `hess_h`; `relaxed`, `qp_solved`, `converged`; z of the refined path.
pub const VERSION: u32 = 2;
pub const ROLLOUTS_NAME: &str = "rollouts";
/// 2: `failure`; `completed` includes interior violations.
pub const ROLLOUTS_VERSION: u32 = 2;
pub const TIMES_NAME: &str = "rollout_times";
pub const TIMES_VERSION: u32 = 1;

/// The kind of a constraint row, from its label (`lgp::rows`' written form, which
/// `active_row` stores): the learner weights ∇h∇hᵀ per kind, since the kinds differ in units
/// (metres of a touch or a collision, radians of a joint limit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RowKind {
    /// `continuity`, `touch.*`, `grasp.eq*`: the equalities.
    Equality,
    /// `limit.*`: a joint limit.
    Limit,
    /// `grasp.ineq*`: the grasp's bounds along the stick.
    GraspBound,
    /// `collision.*`: a collision pair at x_t or at an interior point.
    Collision,
}

impl RowKind {
    /// The kind of a row label; None for a label of none of the documented forms.
    pub fn of_label(label: &str) -> Option<RowKind> {
        let head = label.split('.').next().unwrap_or_default();
        match head {
            "continuity" | "touch" => Some(RowKind::Equality),
            "limit" => Some(RowKind::Limit),
            "collision" => Some(RowKind::Collision),
            "grasp" if label.starts_with("grasp.eq") => Some(RowKind::Equality),
            "grasp" if label.starts_with("grasp.ineq") => Some(RowKind::GraspBound),
            _ => None,
        }
    }
}

/// Joints of q.
pub const DOF: usize = 14;
/// Entries of a stored symmetric 14 × 14 block.
pub const SYM: usize = DOF * (DOF + 1) / 2;

/// Index of entry (i, j) of a symmetric block in its stored upper triangle: row i starts
/// after Σ_{r<i} (14 − r) = 14i − i(i−1)/2 entries.
pub fn sym_index(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    i * DOF - i * i.saturating_sub(1) / 2 + (j - i)
}

/// A symmetric block's upper triangle, row by row.
pub fn pack_sym(at: impl Fn(usize, usize) -> f64) -> Vec<f64> {
    let mut v = Vec::with_capacity(SYM);
    for i in 0..DOF {
        for j in i..DOF {
            v.push(at(i, j));
        }
    }
    v
}

/// The full row-major 14 × 14 block of a stored upper triangle.
pub fn unpack_sym(packed: &[f64]) -> Vec<f64> {
    let mut m = vec![0.0; DOF * DOF];
    let mut k = 0;
    for i in 0..DOF {
        for j in i..DOF {
            m[i * DOF + j] = packed[k];
            m[j * DOF + i] = packed[k];
            k += 1;
        }
    }
    m
}

#[derive(Debug, Clone, PartialEq)]
pub struct TransitionRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub rollout: u32,
    pub t: u32,
    pub phase: u32,
    pub q_prev: Vec<f64>,
    pub s_prev: f64,
    pub dq: Vec<f64>,
    pub s: f64,
    pub v: f64,
    pub step_cost: f64,
    pub control_weight: f64,
    pub z: f64,
    pub hess_v: Vec<f64>,
    pub hess_f: Vec<f64>,
    pub active_row: Vec<String>,
    pub active_dual: Vec<f64>,
    /// 14 per active row, row after row.
    pub active_grad: Vec<f64>,
    pub eq_violation: f64,
    pub ineq_violation: f64,
    pub interior_violation: f64,
    pub relaxed: bool,
    pub qp_solved: bool,
    pub converged: bool,
    pub sqp_iterations: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RolloutRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub rollout: u32,
    pub steps: u32,
    pub noise_std: f64,
    pub final_touch_m: f64,
    pub max_eq_violation: f64,
    pub max_ineq_violation: f64,
    pub max_interior_violation: f64,
    pub completed: bool,
    pub max_deviation_rad: f64,
    pub cost: f64,
    pub nominal_cost: f64,
    pub sqp_iterations: u32,
    pub failure: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RolloutTimeRow {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub rollout: u32,
    pub step_ms: Vec<f64>,
}

const KEY_COLUMNS: [&str; 4] = ["split", "scene", "skeleton", "rollout"];
const ROLLOUT_F64: [&str; 8] = [
    "noise_std",
    "final_touch_m",
    "max_eq_violation",
    "max_ineq_violation",
    "max_interior_violation",
    "max_deviation_rad",
    "cost",
    "nominal_cost",
];

fn f64_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Float64, false)))
}

fn utf8_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Utf8, false)))
}

fn key_fields() -> Vec<Field> {
    KEY_COLUMNS
        .iter()
        .map(|c| {
            Field::new(
                *c,
                if *c == "split" {
                    DataType::Utf8
                } else {
                    DataType::UInt32
                },
                false,
            )
        })
        .collect()
}

/// The columns of `transitions` after the key columns, in order, with their types.
fn transition_columns() -> Vec<(&'static str, DataType)> {
    use DataType::{Boolean, Float64, UInt32};
    vec![
        ("t", UInt32),
        ("phase", UInt32),
        ("q_prev", f64_list()),
        ("s_prev", Float64),
        ("dq", f64_list()),
        ("s", Float64),
        ("v", Float64),
        ("step_cost", Float64),
        ("control_weight", Float64),
        ("z", Float64),
        ("hess_v", f64_list()),
        ("hess_f", f64_list()),
        ("active_row", utf8_list()),
        ("active_dual", f64_list()),
        ("active_grad", f64_list()),
        ("eq_violation", Float64),
        ("ineq_violation", Float64),
        ("interior_violation", Float64),
        ("relaxed", Boolean),
        ("qp_solved", Boolean),
        ("converged", Boolean),
        ("sqp_iterations", UInt32),
    ]
}

pub fn schema() -> SchemaDef {
    let mut fields = key_fields();
    fields.extend(
        transition_columns()
            .into_iter()
            .map(|(n, t)| Field::new(n, t, false)),
    );
    SchemaDef::new(NAME, VERSION, fields)
}

pub fn rollouts_schema() -> SchemaDef {
    let mut fields = key_fields();
    fields.push(Field::new("steps", DataType::UInt32, false));
    fields.extend(
        ROLLOUT_F64[..5]
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.push(Field::new("completed", DataType::Boolean, false));
    fields.extend(
        ROLLOUT_F64[5..]
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.push(Field::new("sqp_iterations", DataType::UInt32, false));
    fields.push(Field::new("failure", DataType::Utf8, false));
    SchemaDef::new(ROLLOUTS_NAME, ROLLOUTS_VERSION, fields)
}

pub fn times_schema() -> SchemaDef {
    let mut fields = key_fields();
    fields.push(Field::new("step_ms", f64_list(), false));
    SchemaDef::new(TIMES_NAME, TIMES_VERSION, fields)
}

pub(crate) fn build(def: &SchemaDef, columns: Vec<Arc<dyn Array>>) -> Result<RecordBatch> {
    RecordBatch::try_new(def.arrow_schema(), columns).map_err(|e| SchemaError::Build {
        table: def.name.into(),
        message: e.to_string(),
    })
}

/// Column builders over rows of one type.
pub(crate) struct Cols<'a, R>(pub(crate) &'a [R]);

impl<'a, R> Cols<'a, R> {
    pub(crate) fn str(&self, get: fn(&R) -> &str) -> Arc<dyn Array> {
        Arc::new(StringArray::from_iter_values(self.0.iter().map(get)))
    }
    pub(crate) fn u32(&self, get: fn(&R) -> u32) -> Arc<dyn Array> {
        Arc::new(UInt32Array::from_iter_values(self.0.iter().map(get)))
    }
    pub(crate) fn f64(&self, get: fn(&R) -> f64) -> Arc<dyn Array> {
        Arc::new(Float64Array::from_iter_values(self.0.iter().map(get)))
    }
    pub(crate) fn bool(&self, get: fn(&R) -> bool) -> Arc<dyn Array> {
        Arc::new(BooleanArray::from(
            self.0.iter().map(get).collect::<Vec<bool>>(),
        ))
    }
    pub(crate) fn list(&self, get: fn(&R) -> &[f64]) -> Arc<dyn Array> {
        Arc::new(list_array(
            self.0.iter().map(get),
            DataType::Float64,
            |v: Vec<f64>| Arc::new(Float64Array::from(v)),
        ))
    }
    pub(crate) fn strs(&self, get: fn(&R) -> &[String]) -> Arc<dyn Array> {
        Arc::new(list_array(
            self.0.iter().map(get),
            DataType::Utf8,
            |v: Vec<String>| Arc::new(StringArray::from(v)),
        ))
    }
}

pub fn to_batch(rows: &[TransitionRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    let columns = vec![
        c.str(|r| &r.split),
        c.u32(|r| r.scene),
        c.u32(|r| r.skeleton),
        c.u32(|r| r.rollout),
        c.u32(|r| r.t),
        c.u32(|r| r.phase),
        c.list(|r| &r.q_prev),
        c.f64(|r| r.s_prev),
        c.list(|r| &r.dq),
        c.f64(|r| r.s),
        c.f64(|r| r.v),
        c.f64(|r| r.step_cost),
        c.f64(|r| r.control_weight),
        c.f64(|r| r.z),
        c.list(|r| &r.hess_v),
        c.list(|r| &r.hess_f),
        c.strs(|r| &r.active_row),
        c.list(|r| &r.active_dual),
        c.list(|r| &r.active_grad),
        c.f64(|r| r.eq_violation),
        c.f64(|r| r.ineq_violation),
        c.f64(|r| r.interior_violation),
        c.bool(|r| r.relaxed),
        c.bool(|r| r.qp_solved),
        c.bool(|r| r.converged),
        c.u32(|r| r.sqp_iterations),
    ];
    build(&schema(), columns)
}

pub fn rollouts_to_batch(rows: &[RolloutRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    let columns = vec![
        c.str(|r| &r.split),
        c.u32(|r| r.scene),
        c.u32(|r| r.skeleton),
        c.u32(|r| r.rollout),
        c.u32(|r| r.steps),
        c.f64(|r| r.noise_std),
        c.f64(|r| r.final_touch_m),
        c.f64(|r| r.max_eq_violation),
        c.f64(|r| r.max_ineq_violation),
        c.f64(|r| r.max_interior_violation),
        c.bool(|r| r.completed),
        c.f64(|r| r.max_deviation_rad),
        c.f64(|r| r.cost),
        c.f64(|r| r.nominal_cost),
        c.u32(|r| r.sqp_iterations),
        c.str(|r| &r.failure),
    ];
    build(&rollouts_schema(), columns)
}

pub fn times_to_batch(rows: &[RolloutTimeRow]) -> Result<RecordBatch> {
    let c = Cols(rows);
    let columns = vec![
        c.str(|r| &r.split),
        c.u32(|r| r.scene),
        c.u32(|r| r.skeleton),
        c.u32(|r| r.rollout),
        c.list(|r| &r.step_ms),
    ];
    build(&times_schema(), columns)
}

/// Typed access to a batch's columns by name.
pub struct Columns<'a> {
    batch: &'a RecordBatch,
    table: &'static str,
}

impl<'a> Columns<'a> {
    pub fn new(batch: &'a RecordBatch, table: &'static str) -> Self {
        Columns { batch, table }
    }
    fn get<A: Array + 'static>(&self, name: &str) -> Result<&'a A> {
        self.batch
            .column_by_name(name)
            .and_then(|c| c.as_any().downcast_ref::<A>())
            .ok_or_else(|| SchemaError::Build {
                table: self.table.into(),
                message: format!("column `{name}` missing or mistyped"),
            })
    }
    pub fn str(&self, name: &str) -> Result<&'a StringArray> {
        self.get(name)
    }
    pub fn u32(&self, name: &str) -> Result<&'a UInt32Array> {
        self.get(name)
    }
    pub fn f64(&self, name: &str) -> Result<&'a Float64Array> {
        self.get(name)
    }
    pub fn bool(&self, name: &str) -> Result<&'a BooleanArray> {
        self.get(name)
    }
    /// A list<f64> column as (flat values, offsets).
    pub fn list(&self, name: &str) -> Result<(&'a [f64], &'a [i32])> {
        let l: &ListArray = self.get(name)?;
        let values = l
            .values()
            .as_any()
            .downcast_ref::<Float64Array>()
            .ok_or_else(|| SchemaError::Build {
                table: self.table.into(),
                message: format!("column `{name}` items are not f64"),
            })?;
        Ok((values.values(), l.offsets().as_ref()))
    }
}

impl<'a> Columns<'a> {
    /// A list<utf8> column as (its items, offsets).
    pub fn str_list(&self, name: &str) -> Result<(&'a StringArray, &'a [i32])> {
        let l: &ListArray = self.get(name)?;
        let values = l
            .values()
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| SchemaError::Build {
                table: self.table.into(),
                message: format!("column `{name}` items are not utf8"),
            })?;
        Ok((values, l.offsets().as_ref()))
    }
}

fn slice<'a>(l: (&'a [f64], &'a [i32]), i: usize) -> &'a [f64] {
    &l.0[l.1[i] as usize..l.1[i + 1] as usize]
}

pub fn from_batch(batch: &RecordBatch) -> Result<Vec<TransitionRow>> {
    let c = Columns::new(batch, NAME);
    let (split, scene, skeleton, rollout, t, phase, sqp) = (
        c.str("split")?,
        c.u32("scene")?,
        c.u32("skeleton")?,
        c.u32("rollout")?,
        c.u32("t")?,
        c.u32("phase")?,
        c.u32("sqp_iterations")?,
    );
    let l = |n: &str| c.list(n);
    let (q_prev, dq, hess_v, hess_f, active_dual, active_grad) = (
        l("q_prev")?,
        l("dq")?,
        l("hess_v")?,
        l("hess_f")?,
        l("active_dual")?,
        l("active_grad")?,
    );
    let f = |n: &str| c.f64(n);
    let (s_prev, s, v, step_cost, control_weight, z) = (
        f("s_prev")?,
        f("s")?,
        f("v")?,
        f("step_cost")?,
        f("control_weight")?,
        f("z")?,
    );
    let (eq, ineq, interior) = (
        f("eq_violation")?,
        f("ineq_violation")?,
        f("interior_violation")?,
    );
    let (relaxed, qp_solved, converged) = (
        c.bool("relaxed")?,
        c.bool("qp_solved")?,
        c.bool("converged")?,
    );
    let (labels, label_offsets) = c.str_list("active_row")?;
    Ok((0..batch.num_rows())
        .map(|i| TransitionRow {
            split: split.value(i).to_string(),
            scene: scene.value(i),
            skeleton: skeleton.value(i),
            rollout: rollout.value(i),
            t: t.value(i),
            phase: phase.value(i),
            q_prev: slice(q_prev, i).to_vec(),
            s_prev: s_prev.value(i),
            dq: slice(dq, i).to_vec(),
            s: s.value(i),
            v: v.value(i),
            step_cost: step_cost.value(i),
            control_weight: control_weight.value(i),
            z: z.value(i),
            hess_v: slice(hess_v, i).to_vec(),
            hess_f: slice(hess_f, i).to_vec(),
            active_row: (label_offsets[i] as usize..label_offsets[i + 1] as usize)
                .map(|k| labels.value(k).to_string())
                .collect(),
            active_dual: slice(active_dual, i).to_vec(),
            active_grad: slice(active_grad, i).to_vec(),
            eq_violation: eq.value(i),
            ineq_violation: ineq.value(i),
            interior_violation: interior.value(i),
            relaxed: relaxed.value(i),
            qp_solved: qp_solved.value(i),
            converged: converged.value(i),
            sqp_iterations: sqp.value(i),
        })
        .collect())
}

pub fn rollouts_from_batch(batch: &RecordBatch) -> Result<Vec<RolloutRow>> {
    let c = Columns::new(batch, ROLLOUTS_NAME);
    let (split, scene, skeleton, rollout, steps, sqp) = (
        c.str("split")?,
        c.u32("scene")?,
        c.u32("skeleton")?,
        c.u32("rollout")?,
        c.u32("steps")?,
        c.u32("sqp_iterations")?,
    );
    let fs: Vec<&Float64Array> = ROLLOUT_F64
        .iter()
        .map(|n| c.f64(n))
        .collect::<Result<_>>()?;
    let completed = c.bool("completed")?;
    let failure = c.str("failure")?;
    Ok((0..batch.num_rows())
        .map(|i| RolloutRow {
            split: split.value(i).to_string(),
            scene: scene.value(i),
            skeleton: skeleton.value(i),
            rollout: rollout.value(i),
            steps: steps.value(i),
            noise_std: fs[0].value(i),
            final_touch_m: fs[1].value(i),
            max_eq_violation: fs[2].value(i),
            max_ineq_violation: fs[3].value(i),
            max_interior_violation: fs[4].value(i),
            completed: completed.value(i),
            max_deviation_rad: fs[5].value(i),
            cost: fs[6].value(i),
            nominal_cost: fs[7].value(i),
            sqp_iterations: sqp.value(i),
            failure: failure.value(i).to_string(),
        })
        .collect())
}

pub fn times_from_batch(batch: &RecordBatch) -> Result<Vec<RolloutTimeRow>> {
    let c = Columns::new(batch, TIMES_NAME);
    let (split, scene, skeleton, rollout) = (
        c.str("split")?,
        c.u32("scene")?,
        c.u32("skeleton")?,
        c.u32("rollout")?,
    );
    let ms = c.list("step_ms")?;
    Ok((0..batch.num_rows())
        .map(|i| RolloutTimeRow {
            split: split.value(i).to_string(),
            scene: scene.value(i),
            skeleton: skeleton.value(i),
            rollout: rollout.value(i),
            step_ms: slice(ms, i).to_vec(),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetric_blocks_pack_and_unpack() {
        let m = |i: usize, j: usize| (i.min(j) * 100 + i.max(j)) as f64;
        let p = pack_sym(m);
        assert_eq!(p.len(), SYM);
        for i in 0..DOF {
            for j in 0..DOF {
                assert_eq!(p[sym_index(i, j)], m(i, j), "({i}, {j})");
                assert_eq!(unpack_sym(&p)[i * DOF + j], m(i, j));
            }
        }
    }

    #[test]
    fn rows_round_trip() {
        let row = TransitionRow {
            split: "train".into(),
            scene: 3,
            skeleton: 7,
            rollout: 0,
            t: 5,
            phase: 0,
            q_prev: (0..14).map(|i| i as f64 * 0.1).collect(),
            s_prev: 0.1,
            dq: vec![0.01; 14],
            s: 0.1,
            v: 0.3,
            step_cost: 0.01,
            control_weight: 1.0,
            z: 0.7,
            hess_v: (0..SYM).map(|i| i as f64).collect(),
            hess_f: vec![0.02; SYM],
            active_row: vec!["touch.x".into(), "collision.L.link3~stick".into()],
            active_dual: vec![-0.5, 0.25],
            active_grad: (0..28).map(|i| i as f64 / 28.0).collect(),
            eq_violation: 1e-9,
            ineq_violation: 0.0,
            interior_violation: 0.0,
            relaxed: false,
            qp_solved: true,
            converged: true,
            sqp_iterations: 3,
        };
        let rows = vec![
            row.clone(),
            TransitionRow {
                t: 6,
                active_row: Vec::new(),
                active_dual: Vec::new(),
                active_grad: Vec::new(),
                relaxed: true,
                ..row
            },
        ];
        assert_eq!(from_batch(&to_batch(&rows).unwrap()).unwrap(), rows);
        let r = RolloutRow {
            split: "val".into(),
            scene: 1,
            skeleton: 2,
            rollout: 0,
            steps: 40,
            noise_std: 0.03,
            final_touch_m: 1e-4,
            max_eq_violation: 1e-8,
            max_ineq_violation: 0.0,
            max_interior_violation: 1e-3,
            completed: true,
            max_deviation_rad: 0.05,
            cost: 0.5,
            nominal_cost: 0.4,
            sqp_iterations: 120,
            failure: "qp: step 3 not solved".into(),
        };
        assert_eq!(
            rollouts_from_batch(&rollouts_to_batch(std::slice::from_ref(&r)).unwrap()).unwrap(),
            vec![r]
        );
        let t = vec![RolloutTimeRow {
            split: "val".into(),
            scene: 1,
            skeleton: 2,
            rollout: 0,
            step_ms: vec![0.5, 0.7],
        }];
        assert_eq!(times_from_batch(&times_to_batch(&t).unwrap()).unwrap(), t);
    }
}
