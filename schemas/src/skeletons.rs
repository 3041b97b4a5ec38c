//! `skeletons`: the action sequences of the symbolic search (DESIGN.md §5), one row each.
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `skeleton` | u32 | id, in search order (by length, then domain order) |
//! | `length` | u32 | K, the number of actions |
//! | `actions` | list<utf8> | action names, e.g. `grasp(L)`, `touchStick(end1)` |
//! | `objects` | list<utf8> | per action, the objects it operates on joined by `+` (`stick_end1+goal`) |

use std::sync::Arc;

use arrow::array::{Array, ListArray, RecordBatch, StringArray, UInt32Array};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field};

use crate::{Result, SchemaDef, SchemaError};

pub const NAME: &str = "skeletons";
pub const VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonRow {
    pub skeleton: u32,
    pub actions: Vec<String>,
    pub objects: Vec<String>,
}

fn utf8_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Utf8, false)))
}

pub fn schema() -> SchemaDef {
    SchemaDef {
        name: NAME,
        version: VERSION,
        fields: vec![
            Field::new("skeleton", DataType::UInt32, false),
            Field::new("length", DataType::UInt32, false),
            Field::new("actions", utf8_list(), false),
            Field::new("objects", utf8_list(), false),
        ],
        metadata: Vec::new(),
    }
}

fn strings(rows: &[SkeletonRow], get: fn(&SkeletonRow) -> &Vec<String>) -> ListArray {
    let lengths: Vec<usize> = rows.iter().map(|r| get(r).len()).collect();
    let flat: Vec<&str> = rows
        .iter()
        .flat_map(|r| get(r).iter().map(String::as_str))
        .collect();
    let values = StringArray::from(flat);
    ListArray::new(
        Arc::new(Field::new("item", DataType::Utf8, false)),
        OffsetBuffer::from_lengths(lengths),
        Arc::new(values),
        None,
    )
}

pub fn to_batch(rows: &[SkeletonRow]) -> Result<RecordBatch> {
    let columns: Vec<Arc<dyn Array>> = vec![
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.skeleton),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.actions.len() as u32),
        )),
        Arc::new(strings(rows, |r| &r.actions)),
        Arc::new(strings(rows, |r| &r.objects)),
    ];
    RecordBatch::try_new(schema().arrow_schema(), columns).map_err(|e| SchemaError::Build {
        table: NAME.into(),
        message: e.to_string(),
    })
}

pub fn from_batch(batch: &RecordBatch) -> Result<Vec<SkeletonRow>> {
    let bad = |c: &str| SchemaError::Build {
        table: NAME.into(),
        message: format!("column `{c}` missing or mistyped"),
    };
    let id = batch
        .column_by_name("skeleton")
        .and_then(|c| c.as_any().downcast_ref::<UInt32Array>())
        .ok_or_else(|| bad("skeleton"))?;
    let list = |c: &str| {
        batch
            .column_by_name(c)
            .and_then(|a| a.as_any().downcast_ref::<ListArray>())
            .ok_or_else(|| bad(c))
    };
    let (actions, objects) = (list("actions")?, list("objects")?);
    let row_strings = |l: &ListArray, i: usize, c: &str| -> Result<Vec<String>> {
        let v = l.value(i);
        let s = v
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| bad(c))?;
        Ok((0..s.len()).map(|k| s.value(k).to_string()).collect())
    };
    (0..batch.num_rows())
        .map(|i| {
            Ok(SkeletonRow {
                skeleton: id.value(i),
                actions: row_strings(actions, i, "actions")?,
                objects: row_strings(objects, i, "objects")?,
            })
        })
        .collect()
}
