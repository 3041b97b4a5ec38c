//! The stage contract: what a stage declares and what the executor calls.
//!
//! A stage declares its config section ([`ParamSpec`]s), a code version, the artifacts it
//! reads and the artifacts it writes. Its work is split into shards; each shard is run with a
//! [`ShardCtx`] that holds the resolved config, the input artifacts and an empty directory to
//! write the shard's files into. The executor commits a shard only after it returns `Ok`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use crate::config::{ParamSpec, Value};
use crate::store::{Artifact, FileEntry};

/// A failure inside a stage.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A config combination the spec alone cannot rule out (e.g. box outside the table).
    #[error("[{stage}] {message}")]
    Config { stage: String, message: String },
    #[error("[{stage}] {message}")]
    Failed { stage: String, message: String },
    #[error("input {artifact}: {message}")]
    Input { artifact: String, message: String },
    #[error("cancelled")]
    Cancelled,
}

impl StageError {
    pub fn failed(stage: &str, e: impl std::fmt::Display) -> Self {
        StageError::Failed {
            stage: stage.into(),
            message: e.to_string(),
        }
    }
}

/// One unit of a stage's work. `id` names its files (`<id>.parquet` …) and must be unique
/// within the stage; `items` is what progress counts (scenes, solves, …).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardSpec {
    pub id: String,
    pub items: u64,
    /// Whatever the stage needs to know which part of the work this is.
    pub params: serde_json::Value,
}

/// What a finished shard reports.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ShardOutcome {
    /// Rows written per table, e.g. {"scenes": 16}.
    pub rows: BTreeMap<String, u64>,
}

/// A stage's resolved config section (defaults filled, validated), plus the experiment seed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageConfig {
    pub stage: String,
    pub values: BTreeMap<String, Value>,
    pub seed: u64,
}

impl StageConfig {
    fn get(&self, key: &str) -> Result<&Value, StageError> {
        self.values.get(key).ok_or_else(|| StageError::Config {
            stage: self.stage.clone(),
            message: format!("missing `{key}`"),
        })
    }
    fn mistyped(&self, key: &str, want: &str) -> StageError {
        StageError::Config {
            stage: self.stage.clone(),
            message: format!("`{key}` is not {want}"),
        }
    }
    pub fn int(&self, key: &str) -> Result<i64, StageError> {
        match self.get(key)? {
            Value::Int(i) => Ok(*i),
            _ => Err(self.mistyped(key, "an integer")),
        }
    }
    pub fn usize(&self, key: &str) -> Result<usize, StageError> {
        usize::try_from(self.int(key)?).map_err(|_| self.mistyped(key, "a non-negative integer"))
    }
    pub fn float(&self, key: &str) -> Result<f64, StageError> {
        match self.get(key)? {
            Value::Float(x) => Ok(*x),
            Value::Int(i) => Ok(*i as f64),
            _ => Err(self.mistyped(key, "a number")),
        }
    }
    pub fn range(&self, key: &str) -> Result<[f64; 2], StageError> {
        match self.get(key)? {
            Value::Range(r) => Ok(*r),
            _ => Err(self.mistyped(key, "a range")),
        }
    }
    pub fn str(&self, key: &str) -> Result<&str, StageError> {
        match self.get(key)? {
            Value::Str(s) => Ok(s),
            _ => Err(self.mistyped(key, "a string")),
        }
    }
    pub fn bool(&self, key: &str) -> Result<bool, StageError> {
        match self.get(key)? {
            Value::Bool(b) => Ok(*b),
            _ => Err(self.mistyped(key, "a boolean")),
        }
    }
}

/// The committed input artifacts of a stage, by artifact name.
#[derive(Debug, Clone, Default)]
pub struct Inputs {
    pub artifacts: BTreeMap<String, Artifact>,
}

impl Inputs {
    pub fn get(&self, name: &str) -> Result<&Artifact, StageError> {
        self.artifacts.get(name).ok_or_else(|| StageError::Input {
            artifact: name.into(),
            message: "not among this stage's inputs".into(),
        })
    }
}

/// Everything a shard run sees.
pub struct ShardCtx<'a> {
    /// The stage's cache key (names recordings and other side outputs).
    pub key: &'a str,
    pub config: &'a StageConfig,
    pub inputs: &'a Inputs,
    pub shard: &'a ShardSpec,
    /// An empty directory; the shard's files go here and nowhere else.
    pub out_dir: &'a Path,
    pub cancel: &'a CancelFlag,
    /// Where [`ShardCtx::progress`] goes: the run's progress display in process, the
    /// worker protocol on stderr in `tampkit-worker`.
    pub report: &'a (dyn Fn(u64, &str) + Sync),
}

impl ShardCtx<'_> {
    fn io(&self, path: &Path, e: std::io::Error) -> StageError {
        StageError::failed(&self.config.stage, format!("{}: {e}", path.display()))
    }

    /// This shard's file of `table`: `<out_dir>/<table>/<shard id>.parquet`, its folder
    /// created. One folder per table, so that a glob over a folder reads one table.
    pub fn table_path(&self, table: &str) -> Result<PathBuf, StageError> {
        let dir = self.out_dir.join(table);
        std::fs::create_dir_all(&dir).map_err(|e| self.io(&dir, e))?;
        Ok(dir.join(format!("{}.parquet", self.shard.id)))
    }

    /// Reports progress inside a long shard: `items` more of the shard's items are done (the
    /// executor counts the rest when the shard commits) and `note` says where it stands
    /// (shown beside the stage's bar).
    pub fn progress(&self, items: u64, note: &str) {
        (self.report)(items, note)
    }

    /// A directory private to this shard that survives a killed run: `<staging>/.resume-<id>/`
    /// beside the shard's temporary directory. A long shard (a training run) keeps its
    /// intermediate state here (epoch checkpoints) and picks it up when the run is resumed;
    /// the executor never reads it, and it goes with the staging directory once the stage's
    /// artifact is complete. Its content must be written atomically by the stage (write, then
    /// rename), because a kill can come at any instant.
    pub fn resume_dir(&self) -> Result<PathBuf, StageError> {
        let staging = self.out_dir.parent().ok_or_else(|| {
            StageError::failed(&self.config.stage, "the shard's directory has no parent")
        })?;
        let dir = staging.join(format!(".resume-{}", self.shard.id));
        std::fs::create_dir_all(&dir).map_err(|e| self.io(&dir, e))?;
        Ok(dir)
    }

    /// A recording of this shard: `<out_dir>/recordings/<name>.rrd`, its folder created.
    pub fn recording_path(&self, name: &str) -> Result<PathBuf, StageError> {
        let dir = self.out_dir.join(crate::store::RECORDINGS);
        std::fs::create_dir_all(&dir).map_err(|e| self.io(&dir, e))?;
        Ok(dir.join(format!("{name}.rrd")))
    }

    /// Writes one batch per table as this shard's file of that table (the folder the
    /// schema's name gives) and reports the rows of each under the table's name.
    pub fn write_tables(
        &self,
        tables: &[(&schemas::SchemaDef, &schemas::RecordBatch)],
    ) -> Result<ShardOutcome, StageError> {
        let mut rows = BTreeMap::new();
        for (def, batch) in tables {
            schemas::write_batches(
                &self.table_path(def.name)?,
                def,
                std::slice::from_ref(*batch),
                schemas::parquet_io::DEFAULT_ROW_GROUP_ROWS,
            )
            .map_err(|e| StageError::failed(&self.config.stage, e))?;
            rows.insert(def.name.to_string(), batch.num_rows() as u64);
        }
        Ok(ShardOutcome { rows })
    }

    /// [`ShardCtx::write_tables`] of one table.
    pub fn write_table(
        &self,
        def: &schemas::SchemaDef,
        batch: schemas::RecordBatch,
    ) -> Result<ShardOutcome, StageError> {
        self.write_tables(&[(def, &batch)])
    }
}

/// Set on Ctrl-C; long shards poll it between items.
#[derive(Debug, Clone, Default)]
pub struct CancelFlag(Arc<AtomicBool>);

impl CancelFlag {
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst)
    }
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
    pub fn check(&self) -> Result<(), StageError> {
        if self.is_cancelled() {
            Err(StageError::Cancelled)
        } else {
            Ok(())
        }
    }
}

/// A pipeline stage.
pub trait Stage: Send + Sync {
    /// Stage name; also its config section and its store directory.
    fn name(&self) -> &'static str;
    /// Code version: bump it when the stage's output for the same config changes.
    fn version(&self) -> u32;
    /// The config section.
    fn params(&self) -> Vec<ParamSpec>;
    /// Names of the artifacts this stage reads.
    fn inputs(&self) -> Vec<&'static str>;
    /// The inputs [`Stage::shards`] reads to list the shards (by default all of them). A
    /// cluster backend submits a stage's jobs as soon as these are complete, with job
    /// dependencies on the rest, whose jobs are then still running.
    fn shard_inputs(&self) -> Vec<&'static str> {
        self.inputs()
    }
    /// Names of the artifacts this stage writes (one artifact per stage so far: its name).
    fn outputs(&self) -> Vec<&'static str> {
        vec![self.name()]
    }
    /// Whether the experiment seed is part of this stage's key.
    fn uses_seed(&self) -> bool {
        false
    }
    /// Whether the stage must run in a `tampkit-worker` process (stages that link libtorch).
    fn needs_worker(&self) -> bool {
        false
    }
    /// Cross-key checks the per-key spec cannot express; errors here are bad input.
    fn validate(&self, _config: &StageConfig) -> Result<(), StageError> {
        Ok(())
    }
    /// The shards of the work, from the config and the inputs. Must be cheap and deterministic.
    fn shards(&self, config: &StageConfig, inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError>;
    /// Runs one shard, writing its files under `ctx.out_dir`.
    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError>;
}

/// The stages one binary knows, in registration order.
#[derive(Clone, Default)]
pub struct Registry {
    stages: Vec<Arc<dyn Stage>>,
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn register(&mut self, stage: Arc<dyn Stage>) -> &mut Self {
        self.stages.retain(|s| s.name() != stage.name());
        self.stages.push(stage);
        self
    }
    pub fn get(&self, name: &str) -> Option<&Arc<dyn Stage>> {
        self.stages.iter().find(|s| s.name() == name)
    }
    pub fn stages(&self) -> &[Arc<dyn Stage>] {
        &self.stages
    }
}

/// Finds a file of an input artifact by name, checking its content hash first.
pub fn verified_input(artifact: &Artifact, file: &FileEntry) -> Result<PathBuf, StageError> {
    artifact.verify_file(file).map_err(|e| StageError::Input {
        artifact: artifact.manifest.stage.clone(),
        message: e.to_string(),
    })
}

/// Reads every row of an input artifact's table (the files of the folder `def.name`): each
/// file hash-checked against the manifest, schema-checked against `def`, decoded by
/// `decode`, in manifest order.
pub fn read_table<T>(
    artifact: &Artifact,
    def: &schemas::SchemaDef,
    decode: impl Fn(&schemas::RecordBatch) -> schemas::Result<Vec<T>>,
) -> Result<Vec<T>, StageError> {
    let mut out = Vec::new();
    for f in artifact.table_files(def.name) {
        out.extend(read_file(artifact, &f.name, def, &decode)?);
    }
    Ok(out)
}

/// Reads the rows of shard `shard`'s file of the table `def.name` in an input artifact,
/// hash- and schema-checked.
pub fn read_shard_table<T>(
    artifact: &Artifact,
    shard: &str,
    def: &schemas::SchemaDef,
    decode: impl Fn(&schemas::RecordBatch) -> schemas::Result<Vec<T>>,
) -> Result<Vec<T>, StageError> {
    read_file(
        artifact,
        &crate::store::table_file_name(def.name, shard),
        def,
        decode,
    )
}

/// Reads the rows of the one file `name` of an input artifact, hash- and schema-checked.
pub fn read_file<T>(
    artifact: &Artifact,
    name: &str,
    def: &schemas::SchemaDef,
    decode: impl Fn(&schemas::RecordBatch) -> schemas::Result<Vec<T>>,
) -> Result<Vec<T>, StageError> {
    let stage = &artifact.manifest.stage;
    let err = |message: String| StageError::Input {
        artifact: stage.clone(),
        message,
    };
    let file = artifact
        .manifest
        .files
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| err(format!("no file `{name}` in the {stage} artifact")))?;
    let path = verified_input(artifact, file)?;
    let mut out = Vec::new();
    for b in schemas::read_batches(&path, def).map_err(|e| err(e.to_string()))? {
        out.extend(decode(&b).map_err(|e| err(e.to_string()))?);
    }
    Ok(out)
}
