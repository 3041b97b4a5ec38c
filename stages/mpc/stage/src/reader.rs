//! Streaming reader of an `mpc` artifact for training: trajectories (every step of one
//! rollout, in step order) with their scene's images, reading only the requested columns and
//! one record batch at a time, so that memory holds one batch, one trajectory and one
//! scenes shard's images, never a whole transitions shard.

use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::sync::Arc;

use arrow::array::{Array, StringArray, UInt32Array};
use arrow::compute::concat_batches;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use pipeline::StageError;
use pipeline::store::{Artifact, FileEntry};
use schemas::RecordBatch;
use schemas::scenes::SceneImages;
use schemas::transitions as table;

/// Columns every projection reads: they delimit and check trajectories.
pub const KEY_COLUMNS: [&str; 5] = ["split", "scene", "skeleton", "rollout", "t"];

/// All steps of one rollout: `rows` holds the key columns and the requested ones.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub split: String,
    pub scene: u32,
    pub skeleton: u32,
    pub rollout: u32,
    pub rows: RecordBatch,
    pub images: Arc<SceneImages>,
}

type Key = (String, u32, u32, u32);

/// Iterates the trajectories of an `mpc` artifact, shard by shard in manifest order.
pub struct TrajectoryReader<'a> {
    transitions: &'a Artifact,
    scenes: &'a Artifact,
    files: Vec<FileEntry>,
    next_file: usize,
    columns: Vec<String>,
    batch_size: usize,
    reader: Option<ParquetRecordBatchReader>,
    file_name: String,
    images: HashMap<(String, u32), Arc<SceneImages>>,
    pending: Option<(Key, Vec<RecordBatch>)>,
    ready: VecDeque<Trajectory>,
}

fn input(artifact: &str, message: String) -> StageError {
    StageError::Input {
        artifact: artifact.into(),
        message,
    }
}

impl<'a> TrajectoryReader<'a> {
    /// `columns`: the transitions columns wanted besides [`KEY_COLUMNS`] (an unknown name is
    /// an error naming it); `batch_size`: rows per record batch read.
    pub fn open(
        transitions: &'a Artifact,
        scenes: &'a Artifact,
        columns: &[&str],
        batch_size: usize,
    ) -> Result<Self, StageError> {
        let def = table::schema();
        for c in columns {
            if !def.fields.iter().any(|f| f.name() == c) {
                let known: Vec<&str> = def.fields.iter().map(|f| f.name().as_str()).collect();
                return Err(input(
                    "mpc",
                    format!(
                        "no column `{c}` in `transitions` (columns: {})",
                        known.join(", ")
                    ),
                ));
            }
        }
        let mut wanted: Vec<String> = KEY_COLUMNS.iter().map(|c| c.to_string()).collect();
        wanted.extend(
            columns
                .iter()
                .map(|c| c.to_string())
                .filter(|c| !KEY_COLUMNS.contains(&c.as_str())),
        );
        let files = transitions
            .table_files(table::NAME)
            .into_iter()
            .cloned()
            .collect();
        Ok(TrajectoryReader {
            transitions,
            scenes,
            files,
            next_file: 0,
            columns: wanted,
            batch_size: batch_size.max(1),
            reader: None,
            file_name: String::new(),
            images: HashMap::new(),
            pending: None,
            ready: VecDeque::new(),
        })
    }

    /// Opens the next transitions file (schema-checked, projected) and its scenes shard's images.
    fn open_next(&mut self) -> Result<bool, StageError> {
        let Some(f) = self.files.get(self.next_file).cloned() else {
            return Ok(false);
        };
        self.next_file += 1;
        let path = pipeline::stage::verified_input(self.transitions, &f)?;
        let p = path.display().to_string();
        let file = File::open(&path).map_err(|e| input("mpc", format!("{p}: {e}")))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| input("mpc", format!("{p}: {e}")))?;
        table::schema()
            .check(&p, builder.schema())
            .map_err(|e| input("mpc", e.to_string()))?;
        let roots: Vec<usize> = self
            .columns
            .iter()
            .filter_map(|c| builder.schema().index_of(c).ok())
            .collect();
        let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
        self.reader = Some(
            builder
                .with_projection(mask)
                .with_batch_size(self.batch_size)
                .build()
                .map_err(|e| input("mpc", format!("{p}: {e}")))?,
        );
        // The scenes shard of the same name: only its images are kept.
        let scenes = pipeline::stage::read_shard_table(
            self.scenes,
            &f.shard,
            &schemas::scenes::schema(),
            schemas::scenes::from_batch,
        )?;
        self.images = scenes
            .into_iter()
            .map(|row| ((row.split, row.scene), Arc::new(row.images)))
            .collect();
        self.file_name = f.name;
        Ok(true)
    }

    /// Ends the pending trajectory: concatenates its pieces, checks t = 1, 2, …, finds its images.
    fn flush(&mut self) -> Result<(), StageError> {
        let Some((key, parts)) = self.pending.take() else {
            return Ok(());
        };
        let rows =
            concat_batches(&parts[0].schema(), &parts).map_err(|e| input("mpc", e.to_string()))?;
        let t = rows
            .column_by_name("t")
            .and_then(|c| c.as_any().downcast_ref::<UInt32Array>())
            .ok_or_else(|| input("mpc", "column `t` missing".into()))?;
        if let Some(bad) = (0..t.len()).find(|&i| t.value(i) as usize != i + 1) {
            return Err(input(
                "mpc",
                format!(
                    "{}: {} scene {} skeleton {} rollout {}: step {} is at position {} (rows of a rollout must be consecutive)",
                    self.file_name,
                    key.0,
                    key.1,
                    key.2,
                    key.3,
                    t.value(bad),
                    bad + 1
                ),
            ));
        }
        let images = self
            .images
            .get(&(key.0.clone(), key.1))
            .cloned()
            .ok_or_else(|| {
                input(
                    "scenes",
                    format!(
                        "{}: no {} scene {} for its transitions",
                        self.file_name, key.0, key.1
                    ),
                )
            })?;
        self.ready.push_back(Trajectory {
            split: key.0,
            scene: key.1,
            skeleton: key.2,
            rollout: key.3,
            rows,
            images,
        });
        Ok(())
    }

    /// Splits a batch at changes of (split, scene, skeleton, rollout).
    fn take_batch(&mut self, b: RecordBatch) -> Result<(), StageError> {
        let col = |n: &str| {
            b.column_by_name(n)
                .ok_or_else(|| input("mpc", format!("column `{n}` missing")))
        };
        let split = col("split")?
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or_else(|| input("mpc", "`split` is not utf8".into()))?
            .clone();
        let u = |n: &str| -> Result<UInt32Array, StageError> {
            col(n)?
                .as_any()
                .downcast_ref::<UInt32Array>()
                .cloned()
                .ok_or_else(|| input("mpc", format!("`{n}` is not u32")))
        };
        let (scene, skeleton, rollout) = (u("scene")?, u("skeleton")?, u("rollout")?);
        let key_at = |i: usize| -> Key {
            (
                split.value(i).to_string(),
                scene.value(i),
                skeleton.value(i),
                rollout.value(i),
            )
        };
        let mut start = 0;
        while start < b.num_rows() {
            let key = key_at(start);
            let mut end = start + 1;
            while end < b.num_rows()
                && split.value(end) == key.0
                && scene.value(end) == key.1
                && skeleton.value(end) == key.2
                && rollout.value(end) == key.3
            {
                end += 1;
            }
            let piece = b.slice(start, end - start);
            match &mut self.pending {
                Some((k, parts)) if *k == key => parts.push(piece),
                _ => {
                    self.flush()?;
                    self.pending = Some((key, vec![piece]));
                }
            }
            start = end;
        }
        Ok(())
    }
}

impl Iterator for TrajectoryReader<'_> {
    type Item = Result<Trajectory, StageError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(t) = self.ready.pop_front() {
                return Some(Ok(t));
            }
            let step = match self.reader.as_mut().map(|r| r.next()) {
                Some(Some(Ok(b))) => self.take_batch(b),
                Some(Some(Err(e))) => Err(input("mpc", format!("{}: {e}", self.file_name))),
                // A file's end ends its last trajectory (rollouts never span shards).
                Some(None) => {
                    self.reader = None;
                    self.flush()
                }
                None => match self.open_next() {
                    Ok(true) => Ok(()),
                    Ok(false) => return None,
                    Err(e) => Err(e),
                },
            };
            if let Err(e) = step {
                // An error ends the iteration.
                self.files.clear();
                self.reader = None;
                self.pending = None;
                return Some(Err(e));
            }
        }
    }
}
