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
//! | `image_width`, `image_height` | u32 | size of the images below |
//! | `depth_m` | list<f32> | depth along the optical axis (m), row-major, height × width |
//! | `mask_goal`, `mask_stick`, `mask_stick_end1`, `mask_stick_end2` | list<bool> | amodal object masks, row-major |
//!
//! Version 1 held the parameters only; version 2 adds the initial depth image and masks,
//! rendered with the arms at home (DESIGN.md §4). Lists (not fixed-size lists) of f32 and
//! bool keep the table readable by every Parquet reader without extra features (polars'
//! default build has no u8 type); Parquet bit-packs the masks.

use std::sync::Arc;

use arrow::array::{
    Array, BooleanArray, Float32Array, Float64Array, ListArray, RecordBatch, StringArray,
    UInt32Array, UInt64Array,
};
use arrow::datatypes::{DataType, Field};

use crate::parquet_io::list_array;
use crate::{Result, SchemaDef, SchemaError};

pub const NAME: &str = "scenes";
pub const VERSION: u32 = 2;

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
    pub images: SceneImages,
}

/// The initial view of a scene: depth (m) and amodal masks (0/1), row-major.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SceneImages {
    pub width: u32,
    pub height: u32,
    pub depth_m: Vec<f32>,
    pub goal: Vec<u8>,
    pub stick: Vec<u8>,
    pub stick_end1: Vec<u8>,
    pub stick_end2: Vec<u8>,
}

impl SceneImages {
    /// The mask of one object, row-major, 0/1.
    pub fn mask(&self, object: crate::skeletons::SceneObject) -> &[u8] {
        use crate::skeletons::SceneObject::*;
        match object {
            Goal => &self.goal,
            Stick => &self.stick,
            StickEnd1 => &self.stick_end1,
            StickEnd2 => &self.stick_end2,
        }
    }
}

const MASK_COLUMNS: [&str; 4] = [
    "mask_goal",
    "mask_stick",
    "mask_stick_end1",
    "mask_stick_end2",
];

fn list_of(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", item, false)))
}

const F64_COLUMNS: [&str; 6] = [
    "goal_x_m",
    "goal_y_m",
    "stick_x_m",
    "stick_y_m",
    "stick_yaw_rad",
    "stick_length_m",
];

/// The table definition.
pub fn schema() -> SchemaDef {
    let mut fields = vec![
        Field::new("split", DataType::Utf8, false),
        Field::new("scene", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
    ];
    fields.extend(
        F64_COLUMNS
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.push(Field::new("attempts", DataType::UInt32, false));
    fields.push(Field::new("image_width", DataType::UInt32, false));
    fields.push(Field::new("image_height", DataType::UInt32, false));
    fields.push(Field::new("depth_m", list_of(DataType::Float32), false));
    fields.extend(
        MASK_COLUMNS
            .iter()
            .map(|c| Field::new(*c, list_of(DataType::Boolean), false)),
    );
    SchemaDef::new(NAME, VERSION, fields)
}

/// Rows → one record batch in the table's layout.
pub fn to_batch(rows: &[SceneRow]) -> Result<RecordBatch> {
    let def = schema();
    let f = |get: fn(&SceneRow) -> f64| {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(get))) as Arc<dyn Array>
    };
    let columns: Vec<Arc<dyn Array>> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.split.as_str()),
        )),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.scene))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.seed))),
        f(|r| r.goal_x_m),
        f(|r| r.goal_y_m),
        f(|r| r.stick_x_m),
        f(|r| r.stick_y_m),
        f(|r| r.stick_yaw_rad),
        f(|r| r.stick_length_m),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.attempts),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.images.width),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.images.height),
        )),
        Arc::new(list_array(
            rows.iter().map(|r| r.images.depth_m.as_slice()),
            DataType::Float32,
            |v: Vec<f32>| Arc::new(Float32Array::from(v)),
        )),
    ];
    let masks: [fn(&SceneImages) -> &[u8]; 4] = [
        |i| &i.goal,
        |i| &i.stick,
        |i| &i.stick_end1,
        |i| &i.stick_end2,
    ];
    let mut columns = columns;
    for m in masks {
        columns.push(Arc::new(list_array(
            rows.iter().map(|r| m(&r.images)),
            DataType::Boolean,
            |v: Vec<u8>| {
                Arc::new(BooleanArray::from(
                    v.into_iter().map(|x| x != 0).collect::<Vec<bool>>(),
                ))
            },
        )));
    }
    RecordBatch::try_new(def.arrow_schema(), columns).map_err(|e| SchemaError::Build {
        table: NAME.into(),
        message: e.to_string(),
    })
}

/// Row `i` of a list column as a vector.
fn list_row<A: Array + 'static, T>(
    list: &ListArray,
    i: usize,
    get: impl Fn(&A) -> Vec<T>,
) -> Option<Vec<T>> {
    let v = list.value(i);
    v.as_any().downcast_ref::<A>().map(get)
}

/// A validated batch → rows.
pub fn from_batch(batch: &RecordBatch) -> Result<Vec<SceneRow>> {
    let col = |name: &str| {
        batch
            .column_by_name(name)
            .ok_or_else(|| SchemaError::Build {
                table: NAME.into(),
                message: format!("column `{name}` missing"),
            })
    };
    let typed = |name: &str| SchemaError::Build {
        table: NAME.into(),
        message: format!("column `{name}` has the wrong type"),
    };
    let split = col("split")?
        .as_any()
        .downcast_ref::<StringArray>()
        .ok_or_else(|| typed("split"))?;
    let scene = col("scene")?
        .as_any()
        .downcast_ref::<UInt32Array>()
        .ok_or_else(|| typed("scene"))?;
    let seed = col("seed")?
        .as_any()
        .downcast_ref::<UInt64Array>()
        .ok_or_else(|| typed("seed"))?;
    let attempts = col("attempts")?
        .as_any()
        .downcast_ref::<UInt32Array>()
        .ok_or_else(|| typed("attempts"))?;
    let width = col("image_width")?
        .as_any()
        .downcast_ref::<UInt32Array>()
        .ok_or_else(|| typed("image_width"))?;
    let height = col("image_height")?
        .as_any()
        .downcast_ref::<UInt32Array>()
        .ok_or_else(|| typed("image_height"))?;
    let depth = col("depth_m")?
        .as_any()
        .downcast_ref::<ListArray>()
        .ok_or_else(|| typed("depth_m"))?;
    let mut masks = Vec::with_capacity(4);
    for name in MASK_COLUMNS {
        masks.push(
            col(name)?
                .as_any()
                .downcast_ref::<ListArray>()
                .ok_or_else(|| typed(name))?,
        );
    }
    let mut f64s = Vec::with_capacity(F64_COLUMNS.len());
    for name in F64_COLUMNS {
        f64s.push(
            col(name)?
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| typed(name))?,
        );
    }
    let mut out = Vec::with_capacity(batch.num_rows());
    for i in 0..batch.num_rows() {
        let f32s = |a: &Float32Array| a.values().to_vec();
        let u8s = |a: &BooleanArray| a.values().iter().map(u8::from).collect::<Vec<u8>>();
        let mask = |k: usize| list_row(masks[k], i, u8s).ok_or_else(|| typed(MASK_COLUMNS[k]));
        let images = SceneImages {
            width: width.value(i),
            height: height.value(i),
            depth_m: list_row(depth, i, f32s).ok_or_else(|| typed("depth_m"))?,
            goal: mask(0)?,
            stick: mask(1)?,
            stick_end1: mask(2)?,
            stick_end2: mask(3)?,
        };
        let pixels = images.width as usize * images.height as usize;
        if [
            images.depth_m.len(),
            images.goal.len(),
            images.stick.len(),
            images.stick_end1.len(),
            images.stick_end2.len(),
        ]
        .iter()
        .any(|n| *n != pixels)
        {
            return Err(SchemaError::Build {
                table: NAME.into(),
                message: format!(
                    "row {i}: image columns do not hold {} × {} pixels",
                    images.width, images.height
                ),
            });
        }
        out.push(SceneRow {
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
            images,
        });
    }
    Ok(out)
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
            images: SceneImages {
                width: 3,
                height: 2,
                depth_m: (0..6).map(|k| k as f32 * 0.5 + i as f32).collect(),
                goal: vec![0, 1, 0, 0, 0, 0],
                stick: vec![1, 1, 0, 0, 1, 1],
                stick_end1: vec![1, 0, 0, 0, 0, 0],
                stick_end2: vec![0, 0, 0, 0, 0, 1],
            },
        }
    }

    #[test]
    fn round_trip_through_parquet() {
        let dir = std::env::temp_dir().join(format!("tampkit-schemas-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.parquet");
        let rows: Vec<SceneRow> = (0..5).map(row).collect();
        write_batches(&path, &schema(), &[to_batch(&rows).unwrap()], 2).unwrap();
        let back: Vec<SceneRow> = read_batches(&path, &schema())
            .unwrap()
            .iter()
            .flat_map(|b| from_batch(b).unwrap())
            .collect();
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
