//! `scenes`: the sampled 6-D scene parameters of DESIGN.md §4, one row per scene.
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `split` | utf8 | `train`, `val` or `test` |
//! | `scene` | u32 | index of the scene within its split |
//! | `seed` | u64 | the scene's own seed (derived from the split seed and `scene`) |
//! | `goal_x_m`, `goal_y_m` | f64 | goal point on the table, world frame |
//! | `stick_x_m`, `stick_y_m` | f64 | stick centre on the table, world frame |
//! | `stick_yaw_rad` | f64 | stick yaw about world z; end 1 lies along +x of the stick frame |
//! | `stick_length_m` | f64 | stick length |
//! | `attempts` | u32 | draws needed to satisfy the scene's placement rules (≥ 1) |
//!
//! Version 1 holds the parameters only; depth images and masks arrive in version 2.

use std::sync::Arc;

use arrow::array::{Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use arrow::datatypes::{DataType, Field};

use crate::{Result, SchemaDef, SchemaError};

pub const NAME: &str = "scenes";
pub const VERSION: u32 = 1;

/// One sampled scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneRow {
    pub split: String,
    pub scene: u32,
    pub seed: u64,
    pub goal_x_m: f64,
    pub goal_y_m: f64,
    pub stick_x_m: f64,
    pub stick_y_m: f64,
    pub stick_yaw_rad: f64,
    pub stick_length_m: f64,
    pub attempts: u32,
}

const F64_COLUMNS: [&str; 6] = ["goal_x_m", "goal_y_m", "stick_x_m", "stick_y_m", "stick_yaw_rad", "stick_length_m"];

/// The table definition.
pub fn schema() -> SchemaDef {
    let mut fields = vec![
        Field::new("split", DataType::Utf8, false),
        Field::new("scene", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
    ];
    fields.extend(F64_COLUMNS.iter().map(|c| Field::new(*c, DataType::Float64, false)));
    fields.push(Field::new("attempts", DataType::UInt32, false));
    SchemaDef { name: NAME, version: VERSION, fields }
}

/// Rows → one record batch in the table's layout.
pub fn to_batch(rows: &[SceneRow]) -> Result<RecordBatch> {
    let def = schema();
    let f = |get: fn(&SceneRow) -> f64| Arc::new(Float64Array::from_iter_values(rows.iter().map(get))) as Arc<dyn Array>;
    let columns: Vec<Arc<dyn Array>> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.split.as_str()))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.scene))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.seed))),
        f(|r| r.goal_x_m),
        f(|r| r.goal_y_m),
        f(|r| r.stick_x_m),
        f(|r| r.stick_y_m),
        f(|r| r.stick_yaw_rad),
        f(|r| r.stick_length_m),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.attempts))),
    ];
    RecordBatch::try_new(def.arrow_schema(), columns)
        .map_err(|e| SchemaError::Build { table: NAME.into(), message: e.to_string() })
}

/// A validated batch → rows.
pub fn from_batch(batch: &RecordBatch) -> Result<Vec<SceneRow>> {
    let col = |name: &str| {
        batch.column_by_name(name).ok_or_else(|| SchemaError::Build {
            table: NAME.into(),
            message: format!("column `{name}` missing"),
        })
    };
    let typed = |name: &str| SchemaError::Build { table: NAME.into(), message: format!("column `{name}` has the wrong type") };
    let split = col("split")?.as_any().downcast_ref::<StringArray>().ok_or_else(|| typed("split"))?;
    let scene = col("scene")?.as_any().downcast_ref::<UInt32Array>().ok_or_else(|| typed("scene"))?;
    let seed = col("seed")?.as_any().downcast_ref::<UInt64Array>().ok_or_else(|| typed("seed"))?;
    let attempts = col("attempts")?.as_any().downcast_ref::<UInt32Array>().ok_or_else(|| typed("attempts"))?;
    let mut f64s = Vec::with_capacity(F64_COLUMNS.len());
    for name in F64_COLUMNS {
        f64s.push(col(name)?.as_any().downcast_ref::<Float64Array>().ok_or_else(|| typed(name))?);
    }
    Ok((0..batch.num_rows())
        .map(|i| SceneRow {
            split: split.value(i).to_string(),
            scene: scene.value(i),
            seed: seed.value(i),
            goal_x_m: f64s[0].value(i),
            goal_y_m: f64s[1].value(i),
            stick_x_m: f64s[2].value(i),
            stick_y_m: f64s[3].value(i),
            stick_yaw_rad: f64s[4].value(i),
            stick_length_m: f64s[5].value(i),
            attempts: attempts.value(i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{read_batches, write_batches};

    fn row(i: u32) -> SceneRow {
        SceneRow {
            split: "train".into(),
            scene: i,
            seed: 17 + i as u64,
            goal_x_m: 0.1 * i as f64,
            goal_y_m: 0.5,
            stick_x_m: -0.2,
            stick_y_m: 0.3,
            stick_yaw_rad: 1.0,
            stick_length_m: 0.4,
            attempts: 1,
        }
    }

    #[test]
    fn round_trip_through_parquet() {
        let dir = std::env::temp_dir().join(format!("tampkit-schemas-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.parquet");
        let rows: Vec<SceneRow> = (0..5).map(row).collect();
        write_batches(&path, &schema(), &[to_batch(&rows).unwrap()], 2).unwrap();
        let back: Vec<SceneRow> =
            read_batches(&path, &schema()).unwrap().iter().flat_map(|b| from_batch(b).unwrap()).collect();
        assert_eq!(back, rows);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn other_version_is_rejected() {
        let dir = std::env::temp_dir().join(format!("tampkit-schemas-v-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.parquet");
        let mut old = schema();
        old.version = 0;
        let batch = to_batch(&[row(0)]).unwrap();
        write_batches(&path, &old, &[batch], 8).unwrap();
        let err = read_batches(&path, &schema()).unwrap_err();
        assert!(matches!(err, SchemaError::WrongVersion { .. }), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
