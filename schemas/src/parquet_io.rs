//! Parquet writing and validated reading for any [`SchemaDef`].

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, ListArray};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use crate::{META_SCHEMA, META_VERSION, Result, SchemaError};

/// A named, versioned table layout.
#[derive(Debug, Clone)]
pub struct SchemaDef {
    pub name: &'static str,
    pub version: u32,
    pub fields: Vec<Field>,
    /// Further key-values that give the columns their meaning (written into the file and
    /// required to be equal on read), such as the row catalogue of `solutions`.
    pub metadata: Vec<(&'static str, String)>,
}

impl SchemaDef {
    /// The Arrow schema, with name and version in its metadata.
    pub fn arrow_schema(&self) -> SchemaRef {
        let meta: HashMap<String, String> = self.key_values().into_iter().collect();
        Arc::new(Schema::new_with_metadata(self.fields.clone(), meta))
    }

    /// A table without further metadata.
    pub fn new(name: &'static str, version: u32, fields: Vec<Field>) -> Self {
        Self {
            name,
            version,
            fields,
            metadata: Vec::new(),
        }
    }

    /// Name, version and the further metadata, as the file's key-values.
    fn key_values(&self) -> Vec<(String, String)> {
        let mut kv = vec![
            (META_SCHEMA.to_string(), self.name.to_string()),
            (META_VERSION.to_string(), self.version.to_string()),
        ];
        kv.extend(
            self.metadata
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone())),
        );
        kv
    }

    /// Checks that `schema` is this table at this version with exactly these columns.
    pub fn check(&self, path: &str, schema: &Schema) -> Result<()> {
        let meta = schema.metadata();
        let found = meta
            .get(META_SCHEMA)
            .cloned()
            .unwrap_or_else(|| "<none>".into());
        if found != self.name {
            return Err(SchemaError::WrongTable {
                path: path.into(),
                expected: self.name.into(),
                found,
            });
        }
        let version = meta
            .get(META_VERSION)
            .cloned()
            .unwrap_or_else(|| "<none>".into());
        if version != self.version.to_string() {
            return Err(SchemaError::WrongVersion {
                path: path.into(),
                table: self.name.into(),
                expected: self.version,
                found: version,
            });
        }
        for (key, want) in &self.metadata {
            let found = meta.get(*key).map(String::as_str).unwrap_or("<none>");
            if found != want {
                return Err(SchemaError::Metadata {
                    path: path.into(),
                    table: self.name.into(),
                    key: key.to_string(),
                    expected: want.clone(),
                    found: found.into(),
                });
            }
        }
        for want in &self.fields {
            let col = |message: String| SchemaError::Column {
                path: path.into(),
                column: want.name().clone(),
                message,
            };
            let got = schema
                .field_with_name(want.name())
                .map_err(|_| col("missing".into()))?;
            if got.data_type() != want.data_type() {
                return Err(col(format!(
                    "type {} where {} is expected",
                    got.data_type(),
                    want.data_type()
                )));
            }
            if got.is_nullable() && !want.is_nullable() {
                return Err(col("nullable where a non-null column is expected".into()));
            }
        }
        if schema.fields().len() != self.fields.len() {
            let extra: Vec<&str> = schema
                .fields()
                .iter()
                .map(|f| f.name().as_str())
                .filter(|n| !self.fields.iter().any(|w| w.name() == n))
                .collect();
            return Err(SchemaError::Column {
                path: path.into(),
                column: extra.join(", "),
                message: "not part of this schema version".into(),
            });
        }
        Ok(())
    }
}

/// Rows per Parquet row group unless a table asks otherwise.
pub const DEFAULT_ROW_GROUP_ROWS: usize = 64 * 1024;

/// Writes `batches` (already in `def`'s layout) to `path` as one zstd Parquet file.
pub fn write_batches(
    path: &Path,
    def: &SchemaDef,
    batches: &[RecordBatch],
    row_group_rows: usize,
) -> Result<()> {
    let p = path.display().to_string();
    let schema = def.arrow_schema();
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(3).map_err(|e| pq_err(&p, e))?,
        ))
        .set_max_row_group_row_count(Some(row_group_rows.max(1)))
        .set_key_value_metadata(Some(
            def.key_values()
                .into_iter()
                .map(|(k, v)| KeyValue::new(k, v))
                .collect(),
        ))
        .build();
    let file = File::create(path).map_err(|source| SchemaError::Io {
        path: p.clone(),
        source,
    })?;
    let mut writer =
        ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(|e| pq_err(&p, e))?;
    for batch in batches {
        let batch =
            RecordBatch::try_new(schema.clone(), batch.columns().to_vec()).map_err(|e| {
                SchemaError::Build {
                    table: def.name.into(),
                    message: e.to_string(),
                }
            })?;
        writer.write(&batch).map_err(|e| pq_err(&p, e))?;
    }
    let file = writer.into_inner().map_err(|e| pq_err(&p, e))?;
    file.sync_all()
        .map_err(|source| SchemaError::Io { path: p, source })?;
    Ok(())
}

/// Reads a whole file after checking that it holds `def`'s table at `def`'s version.
pub fn read_batches(path: &Path, def: &SchemaDef) -> Result<Vec<RecordBatch>> {
    let (p, builder) = open(path)?;
    def.check(&p, builder.schema())?;
    let reader = builder.build().map_err(|e| pq_err(&p, e))?;
    reader.map(|b| b.map_err(|e| pq_err(&p, e))).collect()
}

/// A file's reader builder, with its path as errors name it.
fn open(path: &Path) -> Result<(String, ParquetRecordBatchReaderBuilder<File>)> {
    let p = path.display().to_string();
    let file = File::open(path).map_err(|source| SchemaError::Io {
        path: p.clone(),
        source,
    })?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| pq_err(&p, e))?;
    Ok((p, builder))
}

/// Reads the columns `columns` of a file (one record batch per `batch_rows` rows) after
/// checking that it holds `def`'s table at `def`'s version with all of `def`'s columns; an
/// unknown name in `columns` is an error naming it.
pub fn read_columns(
    path: &Path,
    def: &SchemaDef,
    columns: &[&str],
    batch_rows: usize,
) -> Result<Vec<RecordBatch>> {
    if let Some(bad) = columns
        .iter()
        .find(|c| !def.fields.iter().any(|f| f.name() == *c))
    {
        return Err(SchemaError::Column {
            path: path.display().to_string(),
            column: bad.to_string(),
            message: format!("not a column of `{}`", def.name),
        });
    }
    let (p, builder) = open(path)?;
    def.check(&p, builder.schema())?;
    let roots: Vec<usize> = columns
        .iter()
        .filter_map(|c| builder.schema().index_of(c).ok())
        .collect();
    let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder
        .with_projection(mask)
        .with_batch_size(batch_rows.max(1))
        .build()
        .map_err(|e| pq_err(&p, e))?;
    reader.map(|b| b.map_err(|e| pq_err(&p, e))).collect()
}

/// A file's Parquet key-value metadata entry `key`, if any.
pub fn file_metadata(path: &Path, key: &str) -> Result<Option<String>> {
    let (_, builder) = open(path)?;
    Ok(builder.schema().metadata().get(key).cloned())
}

fn pq_err(path: &str, e: impl std::fmt::Display) -> SchemaError {
    SchemaError::Parquet {
        path: path.into(),
        message: e.to_string(),
    }
}

/// Concatenates per-row slices into one list column.
pub fn list_array<'a, T: Clone + 'a>(
    items: impl Iterator<Item = &'a [T]>,
    item_type: DataType,
    values: impl Fn(Vec<T>) -> Arc<dyn Array>,
) -> ListArray {
    let mut lengths = Vec::new();
    let mut flat = Vec::new();
    for it in items {
        lengths.push(it.len());
        flat.extend_from_slice(it);
    }
    ListArray::new(
        Arc::new(Field::new("item", item_type, false)),
        OffsetBuffer::from_lengths(lengths),
        values(flat),
        None,
    )
}
