//! The run registry: `<store>/runs/<run-id>/run.json`, one record per `tampkit run`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::exec::StageReport;
use crate::store::{Store, StoreError, write_json_atomic};
use crate::time::{compact_now, rfc3339, unix_now};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    Running,
    Succeeded,
    Failed,
    Interrupted,
}

/// What a run did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunRecord {
    pub id: String,
    pub experiment: PathBuf,
    pub experiment_name: String,
    /// BLAKE3 of the experiment file's bytes.
    pub experiment_hash: String,
    pub overrides: Vec<String>,
    pub project_version: String,
    pub store: PathBuf,
    pub jobs: usize,
    pub forced: Vec<String>,
    pub pid: u32,
    pub started_at: String,
    pub ended_at: Option<String>,
    pub wall_secs: Option<f64>,
    pub status: RunStatus,
    pub stages: Vec<StageReport>,
    /// The sweep this run is a point of; None for a run of one point.
    #[serde(default)]
    pub sweep: Option<SweepRef>,
}

/// A run's place in a sweep: the sweep's id (the first point's run id), this point's index
/// and overrides, and the number of points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRef {
    pub id: String,
    pub point: usize,
    pub points: usize,
    pub overrides: Vec<String>,
}

impl RunRecord {
    /// `running` records whose process is gone died without a word (SIGKILL, power loss).
    pub fn shown_status(&self) -> &'static str {
        match self.status {
            RunStatus::Running if !pid_alive(self.pid) => "died",
            RunStatus::Running => "running",
            RunStatus::Succeeded => "succeeded",
            RunStatus::Failed => "failed",
            RunStatus::Interrupted => "interrupted",
        }
    }
}

fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// A fresh run id: UTC time to the millisecond (so ids sort by start) plus a short suffix
/// from the pid and the clock, so that concurrent runs do not collide.
pub fn new_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let h = blake3::hash(format!("{}-{nanos}", std::process::id()).as_bytes());
    format!("{}-{}", compact_now(), &h.to_hex()[..4])
}

pub fn now() -> String {
    rfc3339(unix_now())
}

pub fn record_path(store: &Store, id: &str) -> PathBuf {
    store.runs_dir().join(id).join("run.json")
}

/// Writes (or rewrites) a run's record atomically.
pub fn save(store: &Store, rec: &RunRecord) -> Result<(), StoreError> {
    let path = record_path(store, &rec.id);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(crate::store::io_err(dir))?;
    }
    write_json_atomic(&path, rec)
}

/// All runs, newest first; unreadable records are skipped with a warning.
pub fn list(store: &Store) -> Vec<RunRecord> {
    let mut runs: Vec<RunRecord> = std::fs::read_dir(store.runs_dir())
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let p = e.path().join("run.json");
            let text = std::fs::read_to_string(&p).ok()?;
            match serde_json::from_str(&text) {
                Ok(r) => Some(r),
                Err(err) => {
                    tracing::warn!(path = %p.display(), error = %err, "unreadable run record");
                    None
                }
            }
        })
        .collect();
    runs.sort_by(|a: &RunRecord, b: &RunRecord| b.id.cmp(&a.id));
    runs
}

/// Finds a run by id or unique id prefix (`latest` is the newest).
pub fn find(store: &Store, id: &str) -> Result<RunRecord, String> {
    let runs = list(store);
    if id == "latest" {
        return runs
            .into_iter()
            .next()
            .ok_or_else(|| "no runs recorded in this store".to_string());
    }
    let hits: Vec<RunRecord> = runs.into_iter().filter(|r| r.id.starts_with(id)).collect();
    match hits.len() {
        0 => Err(format!("no run `{id}` in {}", store.runs_dir().display())),
        1 => Ok(hits.into_iter().next().expect("one hit")),
        n => Err(format!("`{id}` matches {n} runs; give more of the id")),
    }
}
