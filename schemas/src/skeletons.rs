//! `skeletons`: the action sequences of the symbolic search (DESIGN.md §5), one row each.
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `skeleton` | u32 | id, in search order (by length, then domain order) |
//! | `length` | u32 | K, the number of actions |
//! | `actions` | list<utf8> | action names, e.g. `grasp(L)`, `touchStick(end1)` |
//! | `objects` | list<utf8> | per action, the objects it operates on joined by `+` (`stick_end1+goal`) |
//! | `action_ids` | list<u32> | per action, its stable id ([`ActionId`]): what a learner reads instead of names |
//!
//! Version 2 adds `action_ids`.

use std::sync::Arc;

use arrow::array::{Array, ListArray, RecordBatch, StringArray, UInt32Array};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field};

use crate::{Result, SchemaDef, SchemaError};

pub const NAME: &str = "skeletons";
pub const VERSION: u32 = 2;

#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonRow {
    pub skeleton: u32,
    pub actions: Vec<String>,
    pub objects: Vec<String>,
    pub action_ids: Vec<u32>,
}

/// An object of a scene that has a mask in its initial image (`scenes` table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SceneObject {
    Goal,
    Stick,
    StickEnd1,
    StickEnd2,
}

impl SceneObject {
    /// The name the `objects` column uses.
    pub fn name(self) -> &'static str {
        match self {
            SceneObject::Goal => "goal",
            SceneObject::Stick => "stick",
            SceneObject::StickEnd1 => "stick_end1",
            SceneObject::StickEnd2 => "stick_end2",
        }
    }
}

/// The actions of the domain with stable ids: the id is what the table stores and what a
/// network's one-hot encodes, so a renamed action keeps its id. New actions take new ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ActionId {
    TouchL = 0,
    TouchR = 1,
    GraspL = 2,
    GraspR = 3,
    TouchStickEnd1 = 4,
    TouchStickEnd2 = 5,
}

impl ActionId {
    pub const ALL: [ActionId; 6] = [
        ActionId::TouchL,
        ActionId::TouchR,
        ActionId::GraspL,
        ActionId::GraspR,
        ActionId::TouchStickEnd1,
        ActionId::TouchStickEnd2,
    ];
    /// Number of action symbols (the one-hot's width).
    pub const COUNT: usize = 6;

    pub fn id(self) -> u32 {
        self as u32
    }
    pub fn from_id(id: u32) -> Option<ActionId> {
        ActionId::ALL.get(id as usize).copied()
    }
    /// The logic domain's name of the action.
    pub fn name(self) -> &'static str {
        match self {
            ActionId::TouchL => "touch(L)",
            ActionId::TouchR => "touch(R)",
            ActionId::GraspL => "grasp(L)",
            ActionId::GraspR => "grasp(R)",
            ActionId::TouchStickEnd1 => "touchStick(end1)",
            ActionId::TouchStickEnd2 => "touchStick(end2)",
        }
    }
    pub fn of_name(name: &str) -> Option<ActionId> {
        ActionId::ALL.into_iter().find(|a| a.name() == name)
    }
    /// The (at most two) objects the action operates on: the mask channels of its
    /// action-object image (paper §IV-A), in order.
    pub fn objects(self) -> &'static [SceneObject] {
        use SceneObject::*;
        match self {
            ActionId::TouchL | ActionId::TouchR => &[Goal],
            ActionId::GraspL | ActionId::GraspR => &[Stick],
            ActionId::TouchStickEnd1 => &[StickEnd1, Goal],
            ActionId::TouchStickEnd2 => &[StickEnd2, Goal],
        }
    }
}

fn u32_list() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::UInt32, false)))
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
            Field::new("action_ids", u32_list(), false),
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
        Arc::new(crate::parquet_io::list_array(
            rows.iter().map(|r| r.action_ids.as_slice()),
            DataType::UInt32,
            |v: Vec<u32>| Arc::new(UInt32Array::from(v)),
        )),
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
    let (actions, objects, ids) = (list("actions")?, list("objects")?, list("action_ids")?);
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
                action_ids: ids
                    .value(i)
                    .as_any()
                    .downcast_ref::<UInt32Array>()
                    .ok_or_else(|| bad("action_ids"))?
                    .values()
                    .to_vec(),
            })
        })
        .collect()
}
