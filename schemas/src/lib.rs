//! The Arrow schemas of every tampkit artifact, with typed writers and readers.
//!
//! Every table that crosses a stage boundary is described here and nowhere else: a
//! [`SchemaDef`] names the table, carries its version and builds its Arrow schema; files are
//! written as Parquet (zstd) with the name and version in both the Arrow schema metadata and
//! the Parquet key-value metadata, so that polars, pyarrow and DuckDB users see them too.
//! Reading checks the name, the version and every column's type before any row is used.
//!
//! Tables so far: [`scenes`] (scene parameters and initial images per split), [`skeletons`]
//! (the symbolic search's action sequences), [`solutions`] (the LGP optimiser's result per
//! scene × skeleton, with its sibling `solve_times`), [`transitions`] (the noisy MPC rollouts'
//! steps with their Hessians, with the siblings `rollouts` and `rollout_times`), [`training`]
//! (a training run's per-epoch metrics, with its sibling `train_times`), [`episodes`] (the
//! evaluation's episodes in the physics world).

pub mod episodes;
pub mod parquet_io;
pub mod scenes;
pub mod skeletons;
pub mod solutions;
pub mod training;
pub mod transitions;

pub use arrow::record_batch::RecordBatch;
pub use parquet_io::{SchemaDef, read_batches, write_batches};

/// Metadata key holding the table name.
pub const META_SCHEMA: &str = "tampkit.schema";
/// Metadata key holding the table's schema version.
pub const META_VERSION: &str = "tampkit.schema_version";

/// Everything that can go wrong writing or reading an artifact table.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a readable Parquet file: {message}")]
    Parquet { path: String, message: String },
    #[error("{path}: table is `{found}`, expected `{expected}`")]
    WrongTable {
        path: String,
        expected: String,
        found: String,
    },
    #[error(
        "{path}: table `{table}` has schema version {found}, this build reads version {expected}"
    )]
    WrongVersion {
        path: String,
        table: String,
        expected: u32,
        found: String,
    },
    #[error(
        "{path}: table `{table}` was written with {key} = \"{found}\", this build reads \"{expected}\" (its columns would be read with another meaning; recompute the artifact)"
    )]
    Metadata {
        path: String,
        table: String,
        key: String,
        expected: String,
        found: String,
    },
    #[error("{path}: column `{column}`: {message}")]
    Column {
        path: String,
        column: String,
        message: String,
    },
    #[error("{table}: {message}")]
    Build { table: String, message: String },
}

pub type Result<T, E = SchemaError> = std::result::Result<T, E>;
