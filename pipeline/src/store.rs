//! The content-addressed store: `<store>/<stage>/<key>/` holds a complete artifact.
//!
//! Layout:
//! - `<stage>/<key>/manifest.json` and the artifact's files: complete, never modified. Each
//!   table has its own folder, `<table>/<shard>.parquet`; recordings are in `recordings/`.
//! - `<stage>/.staging-<key>/shard-<id>/`: committed shards of a run in progress; each holds
//!   its files and a `shard.json` with their sizes and BLAKE3 hashes.
//! - `<stage>/.staging-<key>/.tmp-<id>/`: a shard being written; discarded on resume.
//! - `<stage>/.staging-<key>/.resume-<id>/`: a long shard's own intermediate state (a training
//!   run's epoch checkpoints), kept on resume, gone with the staging directory.
//! - `runs/<run-id>/run.json`: the run registry.
//!
//! A shard is committed by renaming its temporary directory; an artifact by hard-linking the
//! shards' files into a fresh directory, writing the manifest and renaming that directory to
//! `<key>`. A kill at any instant leaves either the old state or the new one.

use std::collections::{BTreeMap, HashSet};
use std::fs;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use serde::{Deserialize, Serialize};

use crate::config::Value;
use crate::time::utc_now;

/// Store-level failures (I/O with the path named).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store {path}: {message}")]
    Unusable { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    #[error("{path}: {message}")]
    Corrupt { path: PathBuf, message: String },
}

pub type Result<T, E = StoreError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub const MANIFEST_FORMAT: u32 = 1;

/// One file of an artifact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    pub name: String,
    pub shard: String,
    pub bytes: u64,
    pub blake3: String,
}

/// A committed shard, as recorded in `shard.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardRecord {
    pub id: String,
    pub items: u64,
    pub files: Vec<FileEntry>,
    pub rows: BTreeMap<String, u64>,
    pub wall_secs: f64,
}

/// `manifest.json` of a complete artifact.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub stage: String,
    pub version: u32,
    pub key: String,
    pub config: BTreeMap<String, Value>,
    pub seed: Option<u64>,
    /// Input artifact name → its key.
    pub inputs: BTreeMap<String, String>,
    pub files: Vec<FileEntry>,
    /// Rows per table, summed over shards.
    pub rows: BTreeMap<String, u64>,
    pub shards: usize,
    pub timings: Timings,
    pub project_version: String,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timings {
    pub started_at: String,
    pub completed_at: String,
    /// Wall time of the stage in the run that completed it.
    pub wall_secs: f64,
    /// Sum of shard compute times (over every run that contributed a shard).
    pub shard_secs_total: f64,
    pub shard_secs_median: f64,
}

/// A complete artifact on disk.
#[derive(Debug, Clone)]
pub struct Artifact {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

impl Artifact {
    /// The settings its stage ran with, as the manifest records them, for a stage whose
    /// settings are `params` now: a setting added since, out of the key at its default
    /// ([`crate::config::ParamSpec::unkeyed_at_default`]), is absent from an artifact written
    /// before it existed, and that artifact ran as its default does.
    pub fn settings(
        &self,
        stage: &str,
        params: &[crate::config::ParamSpec],
    ) -> crate::stage::StageConfig {
        let mut values = self.manifest.config.clone();
        for p in params.iter().filter(|p| !p.keyed_at_default) {
            values
                .entry(p.key.to_string())
                .or_insert_with(|| p.default.clone());
        }
        crate::stage::StageConfig {
            stage: stage.into(),
            values,
            seed: self.manifest.seed.unwrap_or(0),
        }
    }
}

/// The folder of an artifact that holds its recordings (`.rrd`).
pub const RECORDINGS: &str = "recordings";

/// The table a file of an artifact holds: every table has its own folder,
/// `<table>/<shard>.parquet`; None for a file that is no table (a recording).
pub fn file_table(name: &str) -> Option<&str> {
    let stem = name.strip_suffix(".parquet")?;
    stem.split_once('/').map(|(table, _)| table)
}

/// The name of shard `shard`'s file of `table` inside an artifact.
pub fn table_file_name(table: &str, shard: &str) -> String {
    format!("{table}/{shard}.parquet")
}

impl Artifact {
    /// The files whose names end with `suffix`, in manifest (shard) order.
    pub fn files_ending(&self, suffix: &str) -> Vec<&FileEntry> {
        self.manifest
            .files
            .iter()
            .filter(|f| f.name.ends_with(suffix))
            .collect()
    }

    /// The Parquet files of one table (its folder), in manifest (shard) order.
    pub fn table_files(&self, table: &str) -> Vec<&FileEntry> {
        self.manifest
            .files
            .iter()
            .filter(|f| file_table(&f.name) == Some(table))
            .collect()
    }

    pub fn path(&self, file: &FileEntry) -> PathBuf {
        self.dir.join(&file.name)
    }

    /// Checks a file's size and BLAKE3 against the manifest (once per process and path).
    pub fn verify_file(&self, file: &FileEntry) -> Result<PathBuf> {
        static VERIFIED: OnceLock<Mutex<HashSet<PathBuf>>> = OnceLock::new();
        let path = self.path(file);
        let cache = VERIFIED.get_or_init(Default::default);
        if cache.lock().map(|c| c.contains(&path)).unwrap_or(false) {
            return Ok(path);
        }
        let (bytes, hash) = hash_file(&path)?;
        if bytes != file.bytes || hash != file.blake3 {
            return Err(StoreError::Corrupt {
                path,
                message: format!(
                    "content differs from the manifest ({bytes} bytes, expected {})",
                    file.bytes
                ),
            });
        }
        if let Ok(mut c) = cache.lock() {
            c.insert(path.clone());
        }
        Ok(path)
    }
}

/// BLAKE3 and length of a file.
pub fn hash_file(path: &Path) -> Result<(u64, String)> {
    let mut f = fs::File::open(path).map_err(io_err(path))?;
    let mut hasher = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf).map_err(io_err(path))?;
        if k == 0 {
            break;
        }
        hasher.update(&buf[..k]);
        n += k as u64;
    }
    Ok((n, hasher.finalize().to_hex().to_string()))
}

/// Writes JSON to `path` atomically (temporary file, fsync, rename).
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(value).map_err(|e| StoreError::Io {
        path: path.into(),
        source: e.into(),
    })?;
    {
        let mut f = fs::File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(text.as_bytes()).map_err(io_err(&tmp))?;
        f.write_all(b"\n").map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io_err(path))
}

fn sync_dir(dir: &Path) {
    // Durability of the rename; failure here (e.g. on odd filesystems) is not fatal.
    if let Ok(f) = fs::File::open(dir) {
        let _ = f.sync_all();
    }
}

/// What the store holds for one stage key.
// One lookup per stage and run: the size of the artifact variant costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Lookup {
    Complete(Artifact),
    Missing,
    /// A directory is there but cannot be trusted; the reason says why.
    Corrupt(String),
}

/// The store root.
#[derive(Debug, Clone)]
pub struct Store {
    pub root: PathBuf,
}

impl Store {
    /// A handle without touching the disk (for read-only commands).
    pub fn at(root: &Path) -> Self {
        Self {
            root: root.to_path_buf(),
        }
    }

    /// Creates the root if needed and proves it writable.
    pub fn open_writable(root: &Path) -> Result<Self> {
        let unusable = |message: String| StoreError::Unusable {
            path: root.to_path_buf(),
            message,
        };
        fs::create_dir_all(root).map_err(|e| unusable(format!("cannot create it: {e}")))?;
        let probe = root.join(format!(".probe-{}", std::process::id()));
        fs::write(&probe, b"").map_err(|e| unusable(format!("not writable: {e}")))?;
        let _ = fs::remove_file(&probe);
        Ok(Self::at(root))
    }

    pub fn stage_dir(&self, stage: &str) -> PathBuf {
        self.root.join(stage)
    }
    pub fn artifact_dir(&self, stage: &str, key: &str) -> PathBuf {
        self.stage_dir(stage).join(key)
    }
    pub fn staging_dir(&self, stage: &str, key: &str) -> PathBuf {
        self.stage_dir(stage).join(format!(".staging-{key}"))
    }
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join("runs")
    }

    /// Looks for a complete artifact, checking the manifest and every file's size.
    pub fn lookup(&self, stage: &str, key: &str, version: u32) -> Lookup {
        let dir = self.artifact_dir(stage, key);
        let path = dir.join("manifest.json");
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return if dir.exists() {
                    Lookup::Corrupt("manifest.json missing".into())
                } else {
                    Lookup::Missing
                };
            }
            Err(e) => return Lookup::Corrupt(format!("manifest.json unreadable: {e}")),
        };
        let manifest: Manifest = match serde_json::from_str(&text) {
            Ok(m) => m,
            Err(e) => return Lookup::Corrupt(format!("manifest.json does not parse: {e}")),
        };
        if manifest.format != MANIFEST_FORMAT
            || manifest.stage != stage
            || manifest.key != key
            || manifest.version != version
        {
            return Lookup::Corrupt(format!(
                "manifest.json describes {} v{} key {} (format {})",
                manifest.stage, manifest.version, manifest.key, manifest.format
            ));
        }
        for f in &manifest.files {
            match fs::metadata(dir.join(&f.name)) {
                Ok(m) if m.len() == f.bytes => {}
                Ok(m) => {
                    return Lookup::Corrupt(format!(
                        "{} has {} bytes, manifest says {}",
                        f.name,
                        m.len(),
                        f.bytes
                    ));
                }
                Err(_) => return Lookup::Corrupt(format!("{} is missing", f.name)),
            }
        }
        Lookup::Complete(Artifact { dir, manifest })
    }

    /// [`Store::lookup`] at whatever version the artifact's manifest states, for readers
    /// that check the versions of the tables they read instead (the dataset).
    pub fn lookup_any_version(&self, stage: &str, key: &str) -> Lookup {
        let path = self.artifact_dir(stage, key).join("manifest.json");
        let version = fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<Manifest>(&t).ok())
            .map(|m| m.version);
        match version {
            Some(v) => self.lookup(stage, key, v),
            // lookup says why: missing, unreadable or unparsable.
            None => self.lookup(stage, key, 0),
        }
    }

    /// Removes an artifact directory (corrupt or forced), by renaming it out of the way first
    /// so that a kill half-way never leaves a half-deleted `<key>`.
    pub fn discard(&self, stage: &str, key: &str) -> Result<()> {
        let dir = self.artifact_dir(stage, key);
        if !dir.exists() {
            return Ok(());
        }
        let trash = self
            .stage_dir(stage)
            .join(format!(".trash-{key}-{}", std::process::id()));
        fs::rename(&dir, &trash).map_err(io_err(&dir))?;
        match fs::remove_dir_all(&trash) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(io_err(&trash)(e)),
            _ => Ok(()),
        }
    }

    /// All complete manifests of a stage (for `status` reasons), newest first.
    pub fn manifests(&self, stage: &str) -> Vec<Manifest> {
        let mut out: Vec<Manifest> = fs::read_dir(self.stage_dir(stage))
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
            .filter_map(|e| fs::read_to_string(e.path().join("manifest.json")).ok())
            .filter_map(|t| serde_json::from_str::<Manifest>(&t).ok())
            .collect();
        out.sort_by(|a, b| b.timings.completed_at.cmp(&a.timings.completed_at));
        out
    }

    /// Removes leftovers of killed runs that hold nothing worth keeping (`.trash-*`).
    pub fn sweep_trash(&self, stage: &str) {
        for e in fs::read_dir(self.stage_dir(stage))
            .into_iter()
            .flatten()
            .flatten()
        {
            let name = e.file_name().to_string_lossy().to_string();
            // `.trash-<key>-<pid>`: a live process is still removing its own.
            let alive = name
                .rsplit('-')
                .next()
                .and_then(|p| p.parse::<u32>().ok())
                .is_some_and(|p| {
                    p != std::process::id() && Path::new(&format!("/proc/{p}")).exists()
                });
            if name.starts_with(".trash-") && !alive {
                let _ = fs::remove_dir_all(e.path());
            }
        }
    }
}

/// The folder of the per-artifact lock files ([`StageLock`]); they stay, empty of meaning
/// while nobody holds them (removing one while another run waits on it would let a third
/// take a second lock on a new file).
pub const LOCKS: &str = ".locks";

/// The exclusive right to compute one artifact (stage and key) in this store: an advisory
/// lock (`flock`, which Linux's NFS client maps onto the server's byte-range locks) on
/// `<store>/.locks/<stage>-<key>`, held from the cache lookup until the artifact is committed
/// or the stage has failed. The kernel releases it when its process dies, however it dies,
/// so a dead run's lock never blocks the next one; the file only says who holds it.
#[derive(Debug)]
pub struct StageLock {
    _file: fs::File,
}

impl Store {
    /// The lock of (`stage`, `key`), waiting for a run that holds it; `waiting` is told who
    /// that is before the wait.
    pub fn lock(&self, stage: &str, key: &str, waiting: &dyn Fn(&str)) -> Result<StageLock> {
        let dir = self.root.join(LOCKS);
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let path = dir.join(format!("{stage}-{key}"));
        let mut file = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io_err(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                waiting(holder.trim());
                file.lock().map_err(io_err(&path))?;
            }
            Err(fs::TryLockError::Error(e)) => return Err(io_err(&path)(e)),
        }
        let host = fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let me = format!(
            "pid {} on {} since {}",
            std::process::id(),
            host.trim(),
            utc_now()
        );
        file.set_len(0).map_err(io_err(&path))?;
        file.write_all(me.as_bytes()).map_err(io_err(&path))?;
        Ok(StageLock { _file: file })
    }
}

/// A stage's work in progress: committed shards survive kills.
#[derive(Debug)]
pub struct Staging {
    pub dir: PathBuf,
    pub committed: BTreeMap<String, ShardRecord>,
}

impl Staging {
    /// Opens (or creates) the staging directory, drops uncommitted shard directories and any
    /// committed shard whose files no longer match their record.
    pub fn open(store: &Store, stage: &str, key: &str, fresh: bool) -> Result<Self> {
        let dir = store.staging_dir(stage, key);
        if fresh && dir.exists() {
            fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        }
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let mut committed = BTreeMap::new();
        for e in fs::read_dir(&dir).map_err(io_err(&dir))?.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if name.starts_with(".tmp-") || name == ".final" {
                fs::remove_dir_all(e.path()).map_err(io_err(&e.path()))?;
            } else if let Some(id) = name.strip_prefix("shard-") {
                match read_shard(&e.path()) {
                    Ok(rec) if rec.id == id => {
                        committed.insert(rec.id.clone(), rec);
                    }
                    Ok(_) | Err(_) => {
                        tracing::warn!(shard = %name, dir = %dir.display(), "committed shard does not verify; recomputing it");
                        fs::remove_dir_all(e.path()).map_err(io_err(&e.path()))?;
                    }
                }
            }
        }
        Ok(Self { dir, committed })
    }

    /// Where committed shard `id` lives in the staging directory `dir`.
    pub fn shard_dir(dir: &Path, id: &str) -> PathBuf {
        dir.join(format!("shard-{id}"))
    }

    /// A fresh, empty directory for shard `id` to write into.
    pub fn begin_shard(dir: &Path, id: &str) -> Result<PathBuf> {
        let tmp = dir.join(format!(".tmp-{id}"));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
        }
        fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
        Ok(tmp)
    }

    /// Hashes what the shard wrote, records it and commits the shard by rename.
    pub fn commit_shard(
        dir: &Path,
        id: &str,
        items: u64,
        rows: BTreeMap<String, u64>,
        wall_secs: f64,
    ) -> Result<ShardRecord> {
        let tmp = dir.join(format!(".tmp-{id}"));
        let mut names = Vec::new();
        list_files(&tmp, "", &mut names)?;
        names.sort();
        let mut files = Vec::with_capacity(names.len());
        for name in names {
            let (bytes, blake3) = hash_file(&tmp.join(&name))?;
            files.push(FileEntry {
                name,
                shard: id.to_string(),
                bytes,
                blake3,
            });
        }
        let rec = ShardRecord {
            id: id.to_string(),
            items,
            files,
            rows,
            wall_secs,
        };
        write_json_atomic(&tmp.join("shard.json"), &rec)?;
        sync_dir(&tmp);
        let done = Self::shard_dir(dir, id);
        fs::rename(&tmp, &done).map_err(io_err(&done))?;
        sync_dir(dir);
        Ok(rec)
    }

    /// Assembles the committed shards into `<stage>/<key>/`, replacing what was there.
    pub fn finalize(
        self,
        store: &Store,
        mut manifest: Manifest,
        order: &[String],
    ) -> Result<Artifact> {
        let final_tmp = self.dir.join(".final");
        if final_tmp.exists() {
            fs::remove_dir_all(&final_tmp).map_err(io_err(&final_tmp))?;
        }
        fs::create_dir_all(&final_tmp).map_err(io_err(&final_tmp))?;
        let mut files = Vec::new();
        let mut rows: BTreeMap<String, u64> = BTreeMap::new();
        let mut secs = Vec::new();
        for id in order {
            let rec = self.committed.get(id).ok_or_else(|| StoreError::Corrupt {
                path: self.dir.clone(),
                message: format!("shard {id} is not committed"),
            })?;
            let shard_dir = Self::shard_dir(&self.dir, id);
            for f in &rec.files {
                let dst = final_tmp.join(&f.name);
                if let Some(parent) = dst.parent() {
                    fs::create_dir_all(parent).map_err(io_err(parent))?;
                }
                fs::hard_link(shard_dir.join(&f.name), &dst)
                    .or_else(|_| fs::copy(shard_dir.join(&f.name), &dst).map(|_| ()))
                    .map_err(io_err(&dst))?;
                files.push(f.clone());
            }
            for (t, n) in &rec.rows {
                *rows.entry(t.clone()).or_default() += n;
            }
            secs.push(rec.wall_secs);
        }
        secs.sort_by(f64::total_cmp);
        manifest.files = files;
        manifest.rows = rows;
        manifest.shards = order.len();
        manifest.timings.shard_secs_total = secs.iter().sum();
        manifest.timings.shard_secs_median = secs.get(secs.len() / 2).copied().unwrap_or(0.0);
        manifest.timings.completed_at = utc_now();
        write_json_atomic(&final_tmp.join("manifest.json"), &manifest)?;
        sync_dir(&final_tmp);
        let dst = store.artifact_dir(&manifest.stage, &manifest.key);
        store.discard(&manifest.stage, &manifest.key)?;
        fs::rename(&final_tmp, &dst).map_err(io_err(&dst))?;
        sync_dir(&store.stage_dir(&manifest.stage));
        fs::remove_dir_all(&self.dir).map_err(io_err(&self.dir))?;
        Ok(Artifact { dir: dst, manifest })
    }
}

/// The files under `dir` (recursively) as paths relative to it, `/`-separated, after `prefix`.
fn list_files(dir: &Path, prefix: &str, out: &mut Vec<String>) -> Result<()> {
    for e in fs::read_dir(dir).map_err(io_err(dir))?.flatten() {
        let name = format!("{prefix}{}", e.file_name().to_string_lossy());
        if e.file_type().map_err(io_err(&e.path()))?.is_dir() {
            list_files(&e.path(), &format!("{name}/"), out)?;
        } else {
            out.push(name);
        }
    }
    Ok(())
}

fn read_shard(dir: &Path) -> Result<ShardRecord> {
    let path = dir.join("shard.json");
    let text = fs::read_to_string(&path).map_err(io_err(&path))?;
    let rec: ShardRecord = serde_json::from_str(&text).map_err(|e| StoreError::Corrupt {
        path: path.clone(),
        message: e.to_string(),
    })?;
    for f in &rec.files {
        let (bytes, hash) = hash_file(&dir.join(&f.name))?;
        if bytes != f.bytes || hash != f.blake3 {
            return Err(StoreError::Corrupt {
                path: dir.join(&f.name),
                message: "differs from shard.json".into(),
            });
        }
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: an artifact's settings fill in the default of a setting added since it was
    /// written when that setting is out of the key at its default, and only then: a missing
    /// keyed setting stays missing (so that reading it fails), and a recorded value is kept.
    #[test]
    fn an_artifacts_settings_take_the_default_of_a_setting_added_since() {
        use crate::config::ParamSpec;
        let mut config = BTreeMap::new();
        config.insert("n".to_string(), Value::Int(4));
        config.insert("recorded".to_string(), Value::Bool(true));
        let art = Artifact {
            dir: PathBuf::new(),
            manifest: Manifest {
                format: 1,
                stage: "a".into(),
                version: 1,
                key: "k".into(),
                config,
                seed: Some(3),
                inputs: BTreeMap::new(),
                files: Vec::new(),
                rows: BTreeMap::new(),
                shards: 1,
                timings: Timings::default(),
                project_version: String::new(),
            },
        };
        let params = [
            ParamSpec::int("n", 0, 10, 1, "n"),
            ParamSpec::boolean("added", false, "added later").unkeyed_at_default(),
            ParamSpec::boolean("recorded", false, "recorded").unkeyed_at_default(),
            ParamSpec::boolean("keyed", false, "keyed"),
        ];
        let c = art.settings("a", &params);
        assert_eq!(c.values.get("added"), Some(&Value::Bool(false)));
        assert_eq!(c.values.get("recorded"), Some(&Value::Bool(true)));
        assert_eq!(c.values.get("n"), Some(&Value::Int(4)));
        assert_eq!(c.values.get("keyed"), None);
        assert_eq!((c.stage.as_str(), c.seed), ("a", 3));
    }
}
