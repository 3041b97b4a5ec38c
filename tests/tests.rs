//! End-to-end tests of the `tampkit` binary: caching, overrides, kill and resume, errors,
//! store corruption, worker processes, and reading artifacts back with polars.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use pipeline::store::file_table;

const TAMPKIT: &str = env!("CARGO_BIN_EXE_tampkit");

fn worker_exe() -> PathBuf {
    Path::new(TAMPKIT).with_file_name("tampkit-worker")
}

struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Self {
        Self {
            dir: tempfile::tempdir().expect("tempdir"),
        }
    }
    fn path(&self, p: &str) -> PathBuf {
        self.dir.path().join(p)
    }
    fn store(&self) -> PathBuf {
        self.path("store")
    }
    /// Writes an experiment file and returns its path.
    fn experiment(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).expect("write experiment");
        p
    }
    fn tampkit(&self, args: &[&str]) -> Output {
        self.tampkit_in(&self.store(), args)
    }
    fn tampkit_in(&self, store: &Path, args: &[&str]) -> Output {
        Command::new(TAMPKIT)
            .args(args)
            .env("TAMPKIT_STORE", store)
            .env("TAMPKIT_WORKER", worker_exe())
            .env_remove("TAMPKIT_TEST_SHARD_DELAY_MS")
            .current_dir(self.dir.path())
            .output()
            .expect("run tampkit")
    }
}

fn text(o: &Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn ok(o: Output) -> String {
    assert!(o.status.success(), "tampkit failed: {}", text(&o));
    String::from_utf8_lossy(&o.stdout).to_string()
}

const SMALL: &str = "[experiment]\nseed = 1\n\n[scenes]\ntrain = 40\nval = 8\ntest = 8\nshard_size = 8\n\n[skeletons]\n";

/// The scenes artifact directories of a store (one per key).
fn artifact_dirs(store: &Path, stage: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(store.join(stage))
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Every file of an artifact directory, as its name in the manifest (`table/shard.parquet`).
fn artifact_files(dir: &Path) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let name = format!("{prefix}{}", e.file_name().to_string_lossy());
            if e.file_type().unwrap().is_dir() {
                walk(&e.path(), &format!("{name}/"), out);
            } else {
                out.push(name);
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, "", &mut out);
    out.sort();
    out
}

/// name → (length, fingerprint) of every Parquet file of an artifact. The manifest (timings)
/// and the Rerun recordings (side outputs with time-based chunk ids) are not compared.
fn data_files(dir: &Path) -> BTreeMap<String, (usize, u64)> {
    use std::hash::{Hash, Hasher};
    artifact_files(dir)
        .into_iter()
        // Solve and step times are wall clock, the one output that is not a function of the
        // inputs.
        .filter(|n| file_table(n).is_some_and(|t| !t.ends_with("_times")))
        .map(|n| {
            let bytes = std::fs::read(dir.join(&n)).unwrap();
            let mut h = std::collections::hash_map::DefaultHasher::new();
            bytes.hash(&mut h);
            (n, (bytes.len(), h.finish()))
        })
        .collect()
}

fn hidden_entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with('.'))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn second_run_is_all_cached_and_recorded() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    let first = ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    assert!(
        first.contains("scenes") && first.contains(" ran "),
        "{first}"
    );
    let second = ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    assert!(
        second.contains("every stage is cached; nothing ran"),
        "{second}"
    );
    let runs = ok(sb.tampkit(&["runs"]));
    assert_eq!(
        runs.lines().filter(|l| l.contains("succeeded")).count(),
        2,
        "{runs}"
    );
    let json = ok(sb.tampkit(&["show", "latest", "--json"]));
    let rec: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(rec["status"], "succeeded");
    assert_eq!(rec["stages"][0]["outcome"], "cached");
    assert_eq!(rec["stages"][0]["rows"]["scenes"], 56);
    assert_eq!(rec["stages"][1]["stage"], "skeletons");
    assert_eq!(rec["stages"][1]["rows"]["skeletons"], 10);
    assert_eq!(rec["experiment_hash"].as_str().unwrap().len(), 64);
    let status = ok(sb.tampkit(&["status", exp.to_str().unwrap()]));
    assert!(status.contains("cached"), "{status}");
    let filtered = ok(sb.tampkit(&["runs", "--experiment", "other"]));
    assert_eq!(filtered.lines().count(), 1, "only the header: {filtered}");
}

#[test]
fn an_override_changes_the_scenes_key_and_status_names_it() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    let keys = |o: &str| -> BTreeMap<String, String> {
        o.lines()
            .filter_map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                (f.len() >= 3 && (f[0] == "scenes" || f[0] == "skeletons"))
                    .then(|| (f[0].to_string(), f[1].to_string()))
            })
            .collect()
    };
    let before = keys(&ok(sb.tampkit(&["status", exp.to_str().unwrap()])));
    let status = ok(sb.tampkit(&["status", exp.to_str().unwrap(), "--set", "scenes.train=41"]));
    assert!(status.contains("stale: scenes.train: 40 → 41"), "{status}");
    assert!(
        status
            .lines()
            .any(|l| l.starts_with("skeletons") && l.ends_with("cached")),
        "{status}"
    );
    let after = keys(&status);
    assert_ne!(before["scenes"], after["scenes"]);
    assert_eq!(
        before["skeletons"], after["skeletons"],
        "an unrelated stage keeps its key"
    );
    let out = ok(sb.tampkit(&["run", exp.to_str().unwrap(), "--set", "scenes.train=41"]));
    assert!(
        out.lines()
            .any(|l| l.starts_with("scenes") && l.contains(" ran ")),
        "{out}"
    );
    assert!(
        out.lines()
            .any(|l| l.starts_with("skeletons") && l.contains(" cached ")),
        "{out}"
    );
    assert_eq!(artifact_dirs(&sb.store(), "scenes").len(), 2);
    let status = ok(sb.tampkit(&["status", exp.to_str().unwrap()]));
    assert!(
        status.contains("cached"),
        "the first key is still there: {status}"
    );
}

#[test]
fn jobs_do_not_change_the_bytes_nor_does_a_worker_process() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    let (s1, s2, s3) = (sb.path("j1"), sb.path("j2"), sb.path("iso"));
    ok(sb.tampkit_in(&s1, &["run", exp.to_str().unwrap(), "-j", "1"]));
    ok(sb.tampkit_in(&s2, &["run", exp.to_str().unwrap(), "-j", "2"]));
    ok(sb.tampkit_in(
        &s3,
        &[
            "run",
            exp.to_str().unwrap(),
            "-j",
            "2",
            "--isolate",
            "scenes",
        ],
    ));
    let a = data_files(&artifact_dirs(&s1, "scenes")[0]);
    assert_eq!(a.len(), 7, "5 train + 1 val + 1 test shards");
    assert_eq!(a, data_files(&artifact_dirs(&s2, "scenes")[0]));
    assert_eq!(a, data_files(&artifact_dirs(&s3, "scenes")[0]));
}

/// The lgp stage: one row per scene × skeleton, readable by polars, byte-identical with
/// -j 1 and -j 2, solve times beside it, recordings for the recorded scenes.
#[test]
fn lgp_solutions_are_identical_across_job_counts_and_complete() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "lgp.toml",
        "[experiment]\nseed = 4\n\n[scenes]\ntrain = 0\nval = 1\ntest = 2\nshard_size = 1\n\n[skeletons]\n\n[lgp]\nrecord = 1\n",
    );
    let (s1, s2) = (sb.path("j1"), sb.path("j2"));
    ok(sb.tampkit_in(&s1, &["run", exp.to_str().unwrap(), "-j", "1"]));
    ok(sb.tampkit_in(&s2, &["run", exp.to_str().unwrap(), "-j", "2"]));
    let dir = &artifact_dirs(&s1, "lgp")[0];
    let a = data_files(dir);
    assert_eq!(a.len(), 3, "one solutions file per scenes shard: {a:?}");
    assert_eq!(a, data_files(&artifact_dirs(&s2, "lgp")[0]));
    let files = artifact_files(dir);
    assert_eq!(
        files
            .iter()
            .filter(|f| file_table(f) == Some("solve_times"))
            .count(),
        3
    );
    let rrds: Vec<&String> = files.iter().filter(|f| f.ends_with(".rrd")).collect();
    assert!(
        rrds.iter().all(|f| f.starts_with("recordings/")),
        "{rrds:?}"
    );
    assert_eq!(
        rrds.len(),
        20,
        "every skeleton of scene 0 of val and test: {files:?}"
    );
    for f in rrds.iter().take(3) {
        let path = dir.join(f);
        let verify = Command::new(rerun_cli())
            .args(["rrd", "verify"])
            .arg(&path)
            .output()
            .expect("run rerun rrd verify");
        assert!(verify.status.success(), "{f}: {}", text(&verify));
        let print = Command::new(rerun_cli())
            .args(["rrd", "print", "-v"])
            .arg(&path)
            .output()
            .expect("run rerun rrd print");
        let listing = String::from_utf8_lossy(&print.stdout);
        for entity in [
            "/world/arms/left",
            "/world/arms/right",
            "/world/stick",
            "/world/goal",
            "/plots/cost",
            "/plots/eq_violation",
            "/plots/ineq_violation",
            "/solution",
        ] {
            assert!(
                listing.contains(entity),
                "{f}: no {entity} in the recording"
            );
        }
        let timelines = Command::new(rerun_cli())
            .args(["rrd", "print", "-vv"])
            .arg(&path)
            .output()
            .expect("run rerun rrd print -vv");
        let timelines = String::from_utf8_lossy(&timelines.stdout);
        assert!(
            timelines.contains("step") && timelines.contains("iteration"),
            "{f}: timelines step and iteration"
        );
    }
    let df = polars_read(dir, "solutions");
    assert_eq!(df.height(), 30, "3 scenes × 10 skeletons");
    for c in [
        "split",
        "scene",
        "skeleton",
        "length",
        "status",
        "feasible",
        "cost",
        "z",
        "eq_violation",
        "ineq_violation",
        "touch_distance_m",
        "min_distance_m",
        "iterations",
        "init",
        "steps",
        "q",
        "s",
        "grasp_s",
        "multiplier_step",
        "multiplier_row",
        "multiplier",
    ] {
        assert!(df.column(c).is_ok(), "column {c} missing");
    }
}

#[test]
fn a_killed_run_resumes_from_committed_shards_with_identical_bytes() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "kill.toml",
        "[scenes]\ntrain = 64\nval = 0\ntest = 0\nshard_size = 4\n",
    );
    let reference = sb.path("reference");
    ok(sb.tampkit_in(&reference, &["run", exp.to_str().unwrap()]));

    let store = sb.store();
    let mut child = spawn_slow_run(&store, &exp, "1", "150");
    wait_for_committed(&store, 3);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = committed(&store);
    assert!(
        (3..16).contains(&before),
        "killed mid-stage: {before} of 16 shards committed"
    );
    assert!(
        artifact_dirs(&store, "scenes").is_empty(),
        "no artifact before the stage completes"
    );

    let status = ok(sb.tampkit(&["status", exp.to_str().unwrap()]));
    assert!(status.contains("shards committed, will resume"), "{status}");
    let out = ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    assert!(out.contains(&format!("+{before} resumed")), "{out}");
    let dirs = artifact_dirs(&store, "scenes");
    assert_eq!(dirs.len(), 1);
    assert_eq!(
        data_files(&dirs[0]),
        data_files(&artifact_dirs(&reference, "scenes")[0])
    );
    assert!(
        hidden_entries(&store.join("scenes")).is_empty(),
        "partial directories left: {:?}",
        hidden_entries(&store.join("scenes"))
    );
    let runs = ok(sb.tampkit(&["runs"]));
    assert!(
        runs.contains("died"),
        "the killed run is shown as died: {runs}"
    );
}

/// The Parquet files of `dir` whose names pass `keep`, read by polars (eagerly, file by file,
/// then stacked: the tests need polars' Parquet reader, not its query engine).
fn polars_read(dir: &Path, table: &str) -> polars::prelude::DataFrame {
    use polars::prelude::*;
    // Every file of the table's folder, as a glob over it would take them.
    let dir = dir.join(table);
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    assert!(
        !names.is_empty() && names.iter().all(|n| n.ends_with(".parquet")),
        "{}: {names:?}",
        dir.display()
    );
    let mut frames = names.iter().map(|n| {
        ParquetReader::new(std::fs::File::open(dir.join(n)).unwrap())
            .finish()
            .unwrap()
    });
    let mut df = frames.next().unwrap();
    for f in frames {
        df.vstack_mut(&f).unwrap();
    }
    df
}

/// Starts `tampkit run` with every shard slowed down, so that a test can interrupt it.
fn spawn_slow_run(store: &Path, exp: &Path, jobs: &str, delay_ms: &str) -> std::process::Child {
    Command::new(TAMPKIT)
        .args(["run", exp.to_str().unwrap(), "-j", jobs])
        .env("TAMPKIT_STORE", store)
        .env("TAMPKIT_TEST_SHARD_DELAY_MS", delay_ms)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// Committed shards of the scenes stage's run in progress.
fn committed(store: &Path) -> usize {
    committed_in(store, "scenes")
}

/// Committed shards of `stage`'s run in progress.
fn committed_in(store: &Path, stage: &str) -> usize {
    std::fs::read_dir(store.join(stage))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".staging-"))
        .flat_map(|e| std::fs::read_dir(e.path()).into_iter().flatten().flatten())
        .filter(|e| e.file_name().to_string_lossy().starts_with("shard-"))
        .count()
}

fn wait_for_committed(store: &Path, n: usize) {
    let t0 = Instant::now();
    while committed(store) < n {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "fewer than {n} shards committed in 30 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// An artifact of `stage` in `store` (the first).
fn artifact_in(store: &Path, stage: &str) -> pipeline::store::Artifact {
    let d = artifact_dirs(store, stage)[0].clone();
    let manifest =
        serde_json::from_slice(&std::fs::read(d.join("manifest.json")).unwrap()).unwrap();
    pipeline::store::Artifact { dir: d, manifest }
}

/// Recomputes what every `transitions` row of the store's mpc artifact stores, from the
/// scene, the skeleton, the LGP solution and the stage's config, and returns the rows
/// checked: `hess_v` is the cost-to-go's block at the step, `hess_f` the step cost's, each
/// active row's gradient is the constraint's at (q_{t−1}, q_{t−1} + Δq**), and with the
/// stored duals they make x_t** stationary: ∇_q(f_t + V_{t+1}) + Σ_r dual_r ∇_q h_r = 0 to
/// 1e-3 of the objective's gradient on every converged step; at most 2 % are not converged.
fn recompute_stored_blocks(store: &Path) -> u64 {
    use schemas::transitions::pack_sym;
    let (scenes_art, sk_art, lgp_art, mpc_art) = (
        artifact_in(store, "scenes"),
        artifact_in(store, "skeletons"),
        artifact_in(store, "lgp"),
        artifact_in(store, "mpc"),
    );
    let scenes = scenes::read_scenes(&scenes_art).unwrap();
    let skeletons = lgp_stage::skeletons::read_skeletons(&sk_art).unwrap();
    let solutions = lgp_stage::read_solutions(&lgp_art).unwrap();
    let lgp_cfg = mpc_stage::lgp_config_of(&lgp_art).unwrap();
    let mpc_cfg = mpc_stage::MpcStageConfig::from_config(&pipeline::StageConfig {
        stage: "mpc".into(),
        values: mpc_art.manifest.config.clone(),
        seed: 0,
    })
    .unwrap();
    let mut prepared = BTreeMap::new();
    let (mut rows, mut not_converged) = (0u64, 0u64);
    for f in mpc_art.table_files("transitions") {
        let path = mpc_art.dir.join(&f.name);
        for b in schemas::read_batches(&path, &schemas::transitions::schema()).unwrap() {
            for row in schemas::transitions::from_batch(&b).unwrap() {
                let key = (row.split.clone(), row.scene, row.skeleton);
                let pre = prepared.entry(key.clone()).or_insert_with(|| {
                    let scene = scenes
                        .iter()
                        .find(|s| (s.split.as_str(), s.scene) == (key.0.as_str(), key.1))
                        .unwrap();
                    let sk = skeletons.iter().find(|s| s.skeleton == key.2).unwrap();
                    let sol = solutions
                        .iter()
                        .find(|r| {
                            (r.split.as_str(), r.scene, r.skeleton)
                                == (key.0.as_str(), key.1, key.2)
                        })
                        .unwrap();
                    mpc_stage::prepare(scene, sk, sol, &lgp_cfg, &mpc_cfg)
                        .unwrap()
                        .unwrap()
                });
                let at = format!(
                    "{} scene {} skeleton {} rollout {} t {}",
                    row.split, row.scene, row.skeleton, row.rollout, row.t
                );
                let t = row.t as usize;
                let p = &pre.problem;
                let mut xp = lgp::nlp::State::zeros();
                let mut x = lgp::nlp::State::zeros();
                for j in 0..14 {
                    xp[j] = row.q_prev[j];
                    x[j] = row.q_prev[j] + row.dq[j];
                }
                (xp[lgp::nlp::S], x[lgp::nlp::S]) = (row.s_prev, row.s);
                assert_eq!(
                    row.hess_v,
                    pack_sym(|a, b| pre.ctg.hessian[t][(a, b)]),
                    "{at}: hess_v"
                );
                let f = p.step_cost(t, &xp, &x);
                assert_eq!(
                    row.hess_f,
                    pack_sym(|a, b| if a == b { f.hess_cur() } else { 0.0 }),
                    "{at}: hess_f"
                );
                assert_eq!(
                    row.control_weight, f.velocity_weight,
                    "{at}: control_weight"
                );
                assert_eq!(row.active_grad.len(), 14 * row.active_row.len(), "{at}");
                assert_eq!(row.active_dual.len(), row.active_row.len(), "{at}");
                let mut sc = lgp::nlp::StepConstraints::default();
                p.constraints(t, &xp, &x, None, &mut sc);
                let tail = mpc::onestep::Tail::of(&pre.ctg, &pre.solution.path, t);
                let objective = f.grad_cur() + tail.gradient + tail.hessian * (x - tail.x_star);
                let mut residual: Vec<f64> = (0..14).map(|j| objective[j]).collect();
                for (k, label) in row.active_row.iter().enumerate() {
                    let id = lgp::rows::RowId::parse(label).unwrap();
                    let r = sc
                        .eq
                        .iter()
                        .chain(sc.ineq.iter())
                        .find(|r| r.id == id)
                        .unwrap_or_else(|| panic!("{at}: no row {label} at x_t**"));
                    for j in 0..14 {
                        let stored = row.active_grad[14 * k + j];
                        let g = r.grad[lgp::nlp::NX + j];
                        assert!(
                            (stored - g).abs() <= 1e-9 * (1.0 + g.abs()),
                            "{at}: {label} gradient {j}: stored {stored}, recomputed {g}"
                        );
                        residual[j] += row.active_dual[k] * g;
                    }
                }
                if row.converged && row.qp_solved {
                    // Relative to the largest term of the sum that should vanish; 1e-5 absolute
                    // (the SQP stops at steps below 1e-6, times the Hessian's scale).
                    let mut scale = (0..14).fold(0.0f64, |m, j| m.max(objective[j].abs()));
                    for (k, d) in row.active_dual.iter().enumerate() {
                        for j in 0..14 {
                            scale = scale.max((d * row.active_grad[14 * k + j]).abs());
                        }
                    }
                    let worst = residual.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    assert!(
                        worst <= 1e-3 * scale.max(1e-2),
                        "{at}: stationarity residual {worst:.1e} of {scale:.1e}"
                    );
                } else {
                    not_converged += 1;
                }
                assert_eq!(row.z, pre.z, "{at}: z of the refined path");
                rows += 1;
            }
        }
    }
    assert!(
        not_converged * 50 <= rows,
        "{not_converged} of {rows} steps not converged"
    );
    rows
}

/// The dataset over the store's mpc artifact serves every scene × skeleton once (infeasible
/// ones without trajectories), each feasible one with all its rollouts' steps, labels of the
/// path the trajectories start from (−ln z* = V₁*), images whose mask channels are the
/// action's objects, H blocks equal to their recomputation from the stored rows; an epoch is
/// a permutation that depends on (seed, epoch) only, not on the reading thread; the split
/// filter keeps one split; a missing artifact is an error naming it.
fn check_dataset(store: &Path, rollouts: usize, steps: u64) {
    use dataset::{BLOCK, Dataset, DatasetConfig, Sources};
    let st = pipeline::store::Store::at(store);
    let mpc_art = artifact_in(store, "mpc");
    let sources = Sources::of_mpc(&st, &mpc_art.manifest.key).unwrap();
    let ds = Dataset::open(sources.clone(), DatasetConfig::default()).unwrap();
    let all: Vec<dataset::Example> = ds.examples().map(Result::unwrap).collect();
    let scenes = scenes::read_scenes(&sources.scenes).unwrap();
    assert_eq!(all.len(), scenes.len() * 10, "every scene × skeleton once");
    assert!(
        all.iter().any(|e| !e.feasible),
        "infeasible pairs are served too"
    );
    assert!(
        all.iter()
            .filter(|e| !e.feasible)
            .all(|e| e.trajectories.is_empty() && e.z_star == 0.0)
    );
    let trajectories: usize = all.iter().map(|e| e.trajectories.len()).sum();
    let transitions: usize = all.iter().map(dataset::Example::transitions).sum();
    assert_eq!((trajectories, transitions as u64), (rollouts, steps));
    // The stored rows, to recompute from.
    let mut stored = BTreeMap::new();
    for f in mpc_art.table_files("transitions") {
        for b in schemas::read_batches(&mpc_art.dir.join(&f.name), &schemas::transitions::schema())
            .unwrap()
        {
            for r in schemas::transitions::from_batch(&b).unwrap() {
                stored.insert((r.split.clone(), r.scene, r.skeleton, r.rollout, r.t), r);
            }
        }
    }
    for e in &all {
        assert_eq!(e.images.len(), e.actions.len());
        for (img, a) in e.images.iter().zip(&e.actions) {
            let n = (e.width * e.height) as usize;
            assert_eq!(img.len(), dataset::CHANNELS * n);
            let scene = scenes
                .iter()
                .find(|s| (s.split.as_str(), s.scene) == (e.split.as_str(), e.scene))
                .unwrap();
            // The default dataset shows end 1 beside a grasp's stick (`grasp_end1`).
            let objects = dataset::image_objects(*a, DatasetConfig::default().grasp_end1);
            assert_eq!(
                objects.len(),
                if a.objects() == [schemas::skeletons::SceneObject::Stick] {
                    2
                } else {
                    a.objects().len()
                },
                "{a:?}: {objects:?}"
            );
            for (c, object) in objects.iter().enumerate() {
                let mask = scene.images.mask(*object);
                assert!(
                    img[(1 + c) * n..(2 + c) * n]
                        .iter()
                        .zip(mask)
                        .all(|(x, &m)| *x == f32::from(m)),
                    "{} scene {}: channel {} of {a:?}",
                    e.split,
                    e.scene,
                    1 + c
                );
            }
            if objects.len() == 1 {
                assert!(img[2 * n..].iter().all(|x| *x == 0.0));
            }
        }
        if let Some(tr) = e.trajectories.first() {
            assert!(
                (-(e.z_star.ln()) - e.v1_star).abs() <= 1e-9 * e.v1_star.max(1.0),
                "{} scene {} skeleton {}: z* {} and V1* {}",
                e.split,
                e.scene,
                e.skeleton,
                e.z_star,
                e.v1_star
            );
            for (t, step) in (1..=tr.steps()).zip(0..) {
                let r = &stored[&(e.split.clone(), e.scene, e.skeleton, tr.rollout, t as u32)];
                let mut hh = vec![0.0f64; BLOCK];
                for k in 0..r.active_row.len() {
                    let a = &r.active_grad[14 * k..14 * (k + 1)];
                    for i in 0..14 {
                        for j in 0..14 {
                            hh[i * 14 + j] += a[i] * a[j];
                        }
                    }
                }
                let (hv, hf) = (
                    schemas::transitions::unpack_sym(&r.hess_v),
                    schemas::transitions::unpack_sym(&r.hess_f),
                );
                for k in 0..BLOCK {
                    let (got_h, got_c) = (
                        tr.hess_h[step * BLOCK + k] as f64,
                        tr.hess_cost[step * BLOCK + k] as f64,
                    );
                    assert!(
                        (got_h - hh[k]).abs() <= 1e-5 * (1.0 + hh[k].abs()),
                        "t {t} hess_h[{k}]: {got_h} vs {}",
                        hh[k]
                    );
                    let want = hv[k] + hf[k];
                    assert!(
                        (got_c - want).abs() <= 1e-5 * (1.0 + want.abs()),
                        "t {t} hess_cost[{k}]: {got_c} vs {want}"
                    );
                }
                assert_eq!(tr.dq[step * 14], r.dq[0] as f32);
            }
        }
    }
    // Shuffled epochs: permutations, a function of (seed, epoch), the same with and without
    // the reading thread.
    let keys = |it: dataset::Epoch| -> Vec<(String, u32, u32)> {
        it.map(|e| e.unwrap())
            .map(|e| (e.split, e.scene, e.skeleton))
            .collect()
    };
    let inline = Dataset::open(
        sources.clone(),
        DatasetConfig {
            prefetch: false,
            ..DatasetConfig::default()
        },
    )
    .unwrap();
    let e0 = keys(ds.epoch(3, 0));
    assert_eq!(e0, keys(inline.epoch(3, 0)));
    assert_ne!(e0, keys(ds.epoch(3, 1)));
    let mut sorted = e0.clone();
    sorted.sort();
    let mut plain: Vec<_> = all
        .iter()
        .map(|e| (e.split.clone(), e.scene, e.skeleton))
        .collect();
    plain.sort();
    assert_eq!(sorted, plain);
    assert_ne!(
        e0,
        all.iter()
            .map(|e| (e.split.clone(), e.scene, e.skeleton))
            .collect::<Vec<_>>()
    );
    // The split filter.
    let test = Dataset::open(
        sources,
        DatasetConfig {
            split: Some("test".into()),
            ..DatasetConfig::default()
        },
    )
    .unwrap();
    let test: Vec<_> = test.examples().map(Result::unwrap).collect();
    assert_eq!(
        test.len(),
        scenes.iter().filter(|s| s.split == "test").count() * 10
    );
    assert!(test.iter().all(|e| e.split == "test"));
    let err = Sources::of_mpc(&st, "0123456789abcdef0123")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("mpc artifact") && err.contains("0123456789abcdef0123"),
        "{err}"
    );
}

/// The mpc stage end to end: a run killed with SIGKILL during mpc resumes and ends with
/// byte-identical shards; the transitions are read by polars, by pyarrow and by the training
/// reader (projected, streaming), their row count is the sum of the rollouts' lengths, and
/// every stored block and active row agrees with its independent recomputation.
#[test]
fn mpc_shards_resume_after_sigkill_read_everywhere_and_store_what_recomputes() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "mpc.toml",
        "[experiment]\nseed = 4\n\n[scenes]\ntrain = 2\nval = 0\ntest = 2\nshard_size = 1\n\n[skeletons]\n\n[lgp]\nrecord = 0\n\n[mpc]\nrecord = 1\n",
    );
    let reference = sb.path("reference");
    ok(sb.tampkit_in(&reference, &["run", exp.to_str().unwrap(), "-j", "2"]));

    let store = sb.store();
    let mut child = spawn_slow_run(&store, &exp, "1", "300");
    let t0 = Instant::now();
    while committed_in(&store, "mpc") < 1 {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no mpc shard committed in 120 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = committed_in(&store, "mpc");
    assert!(
        (1..4).contains(&before),
        "killed mid-stage: {before} of 4 mpc shards committed"
    );
    assert!(
        artifact_dirs(&store, "mpc").is_empty(),
        "no mpc artifact before the stage completes"
    );
    let out = ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    assert!(out.contains(&format!("+{before} resumed")), "{out}");
    let dir = artifact_dirs(&reference, "mpc")[0].clone();
    let files = data_files(&dir);
    assert_eq!(
        files.len(),
        8,
        "transitions and rollouts per shard: {files:?}"
    );
    assert_eq!(
        data_files(&artifact_dirs(&store, "mpc")[0]),
        files,
        "the resumed artifact's shards are byte-identical"
    );

    // polars: row count = Σ rollout lengths; the documented columns.
    let transitions = polars_read(&dir, "transitions");
    let rollouts = polars_read(&dir, "rollouts");
    let steps: u64 = rollouts
        .column("steps")
        .unwrap()
        .u32()
        .unwrap()
        .into_no_null_iter()
        .map(u64::from)
        .sum();
    assert!(rollouts.height() >= 8, "rollouts: {}", rollouts.height());
    assert_eq!(
        transitions.height() as u64,
        steps,
        "transition rows = Σ rollout lengths"
    );
    for c in [
        "split",
        "scene",
        "skeleton",
        "rollout",
        "t",
        "phase",
        "q_prev",
        "s_prev",
        "dq",
        "s",
        "v",
        "step_cost",
        "z",
        "control_weight",
        "hess_v",
        "hess_f",
        "active_row",
        "active_dual",
        "active_grad",
        "eq_violation",
        "ineq_violation",
        "interior_violation",
        "relaxed",
        "qp_solved",
        "converged",
        "sqp_iterations",
    ] {
        assert!(
            transitions.column(c).is_ok(),
            "transitions: column {c} missing"
        );
    }
    let completed = rollouts
        .column("completed")
        .unwrap()
        .bool()
        .unwrap()
        .num_trues();
    // The noisy rollouts complete their skeletons (about 98 % on the test split; 90 % leaves
    // room for two failures among these 21).
    assert!(
        completed * 10 >= 9 * rollouts.height(),
        "{completed}/{} rollouts completed, {steps} transitions",
        rollouts.height()
    );

    // pyarrow, from the .venv that `make test` installs.
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python3");
    // pyarrow reads a table's folder as one dataset.
    let script = "import glob,sys,pyarrow.parquet as pq\nd=sys.argv[1]\nt=pq.read_table(d+'/transitions').num_rows\nr=sum(pq.read_table(d+'/rollouts').column('steps').to_pylist())\nm=pq.read_metadata(glob.glob(d+'/transitions/*.parquet')[0]).metadata\nprint(t, r, m[b'tampkit.schema'].decode(), m[b'tampkit.schema_version'].decode())\n";
    let py = Command::new(&python)
        .args(["-c", script])
        .arg(&dir)
        .output()
        .expect("run the .venv python");
    assert!(py.status.success(), "pyarrow: {}", text(&py));
    assert_eq!(
        String::from_utf8_lossy(&py.stdout).trim(),
        format!("{steps} {steps} transitions 2")
    );

    // Every stored block and active row, recomputed independently from the problem.
    assert_eq!(recompute_stored_blocks(&reference), steps);

    // The dataset: every pair with its labels, images and trajectories.
    check_dataset(&reference, rollouts.height(), steps);

    // A recording per feasible skeleton of scene 0 of each split, with both arms sets.
    let rrds: Vec<PathBuf> = artifact_files(&dir)
        .into_iter()
        .filter(|n| n.starts_with("recordings/") && n.ends_with(".rrd"))
        .map(|n| dir.join(n))
        .collect();
    assert!(!rrds.is_empty());
    let print = Command::new(rerun_cli())
        .args(["rrd", "print", "-v"])
        .arg(&rrds[0])
        .output()
        .expect("run rerun rrd print");
    let listing = String::from_utf8_lossy(&print.stdout);
    for entity in [
        "/world/arms/left",
        "/world/nominal/arms/left",
        "/world/nominal/stick",
        "/plots/cost_to_go",
        "/plots/nominal_cost_to_go",
        "/rollout",
    ] {
        assert!(
            listing.contains(entity),
            "{}: no {entity} in the recording",
            rrds[0].display()
        );
    }
}

#[test]
fn ctrl_c_stops_cleanly_and_the_next_run_resumes() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "int.toml",
        "[scenes]\ntrain = 48\nval = 0\ntest = 0\nshard_size = 4\n",
    );
    let reference = sb.path("reference");
    ok(sb.tampkit_in(&reference, &["run", exp.to_str().unwrap()]));
    let store = sb.store();
    let child = spawn_slow_run(&store, &exp, "2", "200");
    wait_for_committed(&store, 2);
    // SAFETY: plain kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", text(&out));
    let n = committed(&store);
    assert!((2..12).contains(&n), "{n} of 12 shards committed");
    let rec: serde_json::Value =
        serde_json::from_str(&ok(sb.tampkit(&["show", "latest", "--json"]))).unwrap();
    assert_eq!(rec["status"], "interrupted");
    assert_eq!(rec["stages"][0]["outcome"], "cancelled");
    let again = ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    assert!(again.contains(&format!("+{n} resumed")), "{again}");
    assert_eq!(
        data_files(&artifact_dirs(&store, "scenes")[0]),
        data_files(&artifact_dirs(&reference, "scenes")[0])
    );
}

fn assert_bad_input(sb: &Sandbox, args: &[&str], needles: &[&str]) {
    let o = sb.tampkit(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}: {err}");
    }
    assert!(!sb.store().exists(), "bad input wrote to the store");
}

#[test]
fn bad_inputs_are_exit_2_with_a_clear_message_and_write_nothing() {
    let sb = Sandbox::new();
    let unknown = sb.experiment("unknown.toml", "[scenes]\ntrain = 4\nshard_sise = 2\n");
    assert_bad_input(
        &sb,
        &["run", unknown.to_str().unwrap()],
        &[
            "unknown.toml:3",
            "scenes.shard_sise",
            "allowed keys",
            "shard_size",
        ],
    );
    let typed = sb.experiment("typed.toml", "[scenes]\ntrain = \"four\"\n");
    assert_bad_input(
        &sb,
        &["run", typed.to_str().unwrap()],
        &[
            "typed.toml:2",
            "scenes.train",
            "must be an integer",
            "0 ≤ train ≤ 10000000",
        ],
    );
    let range = sb.experiment("range.toml", "[scenes]\ngoal_x = [-2.0, 0.5]\n");
    assert_bad_input(
        &sb,
        &["run", range.to_str().unwrap()],
        &[
            "range.toml:2",
            "scenes.goal_x",
            "out of range",
            "-1.15 ≤ lo ≤ hi ≤ 1.15",
        ],
    );
    let no_rollouts = sb.experiment(
        "no_rollouts.toml",
        "[scenes]\ntrain = 2\n\n[mpc]\nrollouts = 0\n",
    );
    assert_bad_input(
        &sb,
        &["run", no_rollouts.to_str().unwrap()],
        &[
            "no_rollouts.toml:5",
            "mpc.rollouts",
            "out of range",
            "1 ≤ rollouts",
        ],
    );
    assert_bad_input(
        &sb,
        &["run", "missing.toml"],
        &["missing.toml", "not found"],
    );
    let good = sb.experiment("good.toml", SMALL);
    assert_bad_input(
        &sb,
        &["run", good.to_str().unwrap(), "--set", "scenes.test=-1"],
        &["--set scenes.test=-1", "out of range"],
    );
    assert_bad_input(
        &sb,
        &["run", good.to_str().unwrap(), "--force", "lgp"],
        &["unknown stage `lgp`", "--force"],
    );

    let file = sb.path("a-file");
    std::fs::write(&file, "not a directory").unwrap();
    let store = file.join("store");
    let o = sb.tampkit_in(&store, &["run", good.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("cannot create it"),
        "{}",
        text(&o)
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "not a directory");
}

#[test]
fn a_corrupt_manifest_or_truncated_parquet_is_recomputed_with_a_warning() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    let dir = artifact_dirs(&sb.store(), "scenes").remove(0);
    let good = data_files(&dir);

    std::fs::write(dir.join("manifest.json"), "{ \"format\": 1, \"stage\": ").unwrap();
    let o = sb.tampkit(&["run", exp.to_str().unwrap()]);
    let all = text(&o);
    assert!(
        o.status.success()
            && all.contains("corrupt")
            && all.contains("manifest.json does not parse"),
        "{all}"
    );
    assert!(all.contains(" ran "), "{all}");
    assert_eq!(data_files(&dir), good);

    let victim = dir.join("scenes/train-00002.parquet");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let o = sb.tampkit(&["run", exp.to_str().unwrap()]);
    let all = text(&o);
    assert!(
        o.status.success()
            && all.contains("scenes/train-00002.parquet has")
            && all.contains("recovered"),
        "{all}"
    );
    assert_eq!(data_files(&dir), good);
    assert!(ok(sb.tampkit(&["run", exp.to_str().unwrap()])).contains("every stage is cached"));
}

#[test]
fn force_recomputes_and_out_links_the_artifacts() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    let out_dir = sb.path("out");
    let out = ok(sb.tampkit(&[
        "run",
        exp.to_str().unwrap(),
        "--force",
        "scenes",
        "--out",
        out_dir.to_str().unwrap(),
    ]));
    assert!(out.contains(" ran ") && out.contains("outputs:"), "{out}");
    // The table's folder is linked, so a glob over it reads the table.
    let link = out_dir.join("scenes").join("scenes");
    assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
    assert!(
        std::fs::metadata(link.join("test-00000.parquet"))
            .unwrap()
            .len()
            > 0
    );
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["forced"][0], "scenes");
}

/// Claimed: `--force STAGE` on a sweep recomputes each of the stage's artifacts once: a stage
/// every point shares (scenes) runs in the first point and is cached in the next, while a
/// stage on the sweep's axis (skeletons) runs in every point, each point having its own key.
#[test]
fn force_on_a_sweep_recomputes_a_shared_stage_once() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "sweep.toml",
        &format!("{SMALL}\n[sweep]\nskeletons.max_length = [1, 2]\n"),
    );
    ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    ok(sb.tampkit(&[
        "run",
        exp.to_str().unwrap(),
        "--force",
        "scenes",
        "--force",
        "skeletons",
    ]));
    let mut recs = pipeline::registry::list(&pipeline::store::Store::at(&sb.store()));
    recs.retain(|r| !r.forced.is_empty());
    recs.sort_by_key(|r| r.sweep.as_ref().map(|s| s.point));
    let outcome = |r: &pipeline::registry::RunRecord, stage: &str| {
        r.stages
            .iter()
            .find(|s| s.stage == stage)
            .unwrap()
            .outcome
            .clone()
    };
    use pipeline::exec::Outcome::{Cached, Ran};
    let got: Vec<_> = recs
        .iter()
        .map(|r| (outcome(r, "scenes"), outcome(r, "skeletons")))
        .collect();
    assert_eq!(got, [(Ran, Ran), (Cached, Ran)]);
}

#[test]
fn polars_reads_the_scenes_artifact_with_the_documented_columns() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    let dir = artifact_dirs(&sb.store(), "scenes").remove(0);
    let df = polars_read(&dir, "scenes");
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(
        names,
        [
            "split",
            "scene",
            "seed",
            "goal_x_m",
            "goal_y_m",
            "stick_x_m",
            "stick_y_m",
            "stick_yaw_rad",
            "stick_length_m",
            "attempts",
            "image_width",
            "image_height",
            "depth_m",
            "mask_goal",
            "mask_stick",
            "mask_stick_end1",
            "mask_stick_end2"
        ]
    );
    let depth = df.column("depth_m").unwrap().list().unwrap();
    assert!(
        (0..depth.len()).all(|i| depth.get_as_series(i).map(|s| s.len()) == Some(64 * 64)),
        "every depth image has 64 × 64 pixels"
    );
    for m in [
        "mask_goal",
        "mask_stick",
        "mask_stick_end1",
        "mask_stick_end2",
    ] {
        let l = df.column(m).unwrap().list().unwrap();
        assert!(
            (0..l.len()).all(|i| l.get_as_series(i).map(|s| s.len()) == Some(64 * 64)),
            "{m}"
        );
    }
    let stick = df.column("mask_stick").unwrap().list().unwrap();
    let stick_pixels: Vec<usize> = (0..stick.len())
        .map(|i| {
            stick
                .get_as_series(i)
                .unwrap()
                .bool()
                .unwrap()
                .sum()
                .unwrap_or(0) as usize
        })
        .collect();
    assert!(
        stick_pixels.iter().all(|n| *n > 0),
        "every stick is seen by the camera: {stick_pixels:?}"
    );
    let goal = df.column("mask_goal").unwrap().list().unwrap();
    let goal_pixels: Vec<usize> = (0..goal.len())
        .map(|i| {
            goal.get_as_series(i)
                .unwrap()
                .bool()
                .unwrap()
                .sum()
                .unwrap_or(0) as usize
        })
        .collect();
    assert!(
        goal_pixels.iter().all(|n| *n > 0),
        "every goal is seen by the camera: {goal_pixels:?}"
    );
    assert_eq!(df.height(), 56);
    let mut per_split: BTreeMap<String, usize> = BTreeMap::new();
    let split = df.column("split").unwrap();
    for i in 0..df.height() {
        *per_split
            .entry(split.get(i).unwrap().str_value().to_string())
            .or_default() += 1;
    }
    assert_eq!(
        per_split.into_iter().collect::<Vec<_>>(),
        [
            ("test".to_string(), 8),
            ("train".to_string(), 40),
            ("val".to_string(), 8)
        ]
    );
    let x = df.column("goal_x_m").unwrap().f64().unwrap();
    assert!(x.into_no_null_iter().all(|v| (-0.9..=0.9).contains(&v)));
}

#[test]
fn the_worker_links_libtorch_and_runs_it() {
    let o = Command::new(worker_exe())
        .arg("info")
        .output()
        .expect("run tampkit-worker");
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("libtorch probe: 30"), "{out}");
}

/// The `rerun` CLI of the rerun-sdk wheel that `make` installs into .venv (Rerun 0.36.3).
fn rerun_cli() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/rerun")
}

#[test]
fn scene_recordings_are_decoded_by_rerun_itself_with_the_expected_entities() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "rec.toml",
        "[scenes]\ntrain = 12\nval = 2\ntest = 0\nshard_size = 4\nrecord = 3\n",
    );
    ok(sb.tampkit(&["run", exp.to_str().unwrap()]));
    let dir = artifact_dirs(&sb.store(), "scenes").remove(0);
    let rrds: Vec<String> = artifact_files(&dir)
        .into_iter()
        .filter(|n| n.ends_with(".rrd"))
        .collect();
    // train scenes 0, 4, 8 (every 4th of 12) fall in shards 0, 1, 2; val has both scenes in shard 0.
    assert_eq!(
        rrds,
        [
            "recordings/train-00000.rrd",
            "recordings/train-00001.rrd",
            "recordings/train-00002.rrd",
            "recordings/val-00000.rrd"
        ]
    );
    for f in &rrds {
        let path = dir.join(f);
        let verify = Command::new(rerun_cli())
            .args(["rrd", "verify"])
            .arg(&path)
            .output()
            .expect("run rerun rrd verify");
        assert!(verify.status.success(), "{f}: {}", text(&verify));
        let print = Command::new(rerun_cli())
            .args(["rrd", "print", "-v"])
            .arg(&path)
            .output()
            .expect("run rerun rrd print");
        assert!(print.status.success(), "{f}: {}", text(&print));
        let listing = String::from_utf8_lossy(&print.stdout);
        for entity in [
            "/world/table",
            "/world/arms/left",
            "/world/arms/right",
            "/world/stick",
            "/world/goal",
            "/world/camera",
            "/world/camera/depth",
            "/world/camera/mask_goal",
            "/world/camera/mask_stick_end2",
        ] {
            assert!(listing.contains(entity), "{f} lacks {entity}:\n{listing}");
        }
    }
}

/// A pair whose cost-to-go cannot be built (η = γ = 0 leaves the attachment coordinate's
/// block singular) is a `rollouts` row with its reason, not an aborted shard: the run
/// succeeds, every feasible pair has exactly that row and no transitions, and the dataset
/// serves those pairs as feasible, without trajectories, with the reason.
#[test]
fn a_cost_to_go_that_fails_is_a_row_and_the_shard_goes_on() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "fail.toml",
        "[experiment]\nseed = 4\n\n[scenes]\ntrain = 1\nval = 0\ntest = 1\nshard_size = 1\n\n[skeletons]\n\n[lgp]\nrecord = 0\n\n[mpc]\nrecord = 0\neta = 0.0\nkodp_gamma = 0.0\n",
    );
    ok(sb.tampkit(&["run", exp.to_str().unwrap(), "-j", "2"]));
    let store = sb.store();
    let (lgp_art, mpc_art) = (artifact_in(&store, "lgp"), artifact_in(&store, "mpc"));
    let feasible: Vec<(String, u32, u32)> = lgp_stage::read_solutions(&lgp_art)
        .unwrap()
        .into_iter()
        .filter(|r| r.feasible)
        .map(|r| (r.split, r.scene, r.skeleton))
        .collect();
    assert!(!feasible.is_empty());
    let mut rows = Vec::new();
    for f in mpc_art.table_files("rollouts") {
        for b in schemas::read_batches(
            &mpc_art.dir.join(&f.name),
            &schemas::transitions::rollouts_schema(),
        )
        .unwrap()
        {
            rows.extend(schemas::transitions::rollouts_from_batch(&b).unwrap());
        }
    }
    let keys: Vec<(String, u32, u32)> = rows
        .iter()
        .map(|r| (r.split.clone(), r.scene, r.skeleton))
        .collect();
    assert_eq!(keys, feasible, "one row per feasible pair");
    for r in &rows {
        assert_eq!((r.steps, r.completed), (0, false));
        assert_eq!(r.failure, mpc_stage::CTG_NOT_PD);
    }
    assert_eq!(mpc_art.manifest.rows.get("transitions"), Some(&0));
    let sources =
        dataset::Sources::of_mpc(&pipeline::store::Store::at(&store), &mpc_art.manifest.key)
            .unwrap();
    let ds = dataset::Dataset::open(sources, dataset::DatasetConfig::default()).unwrap();
    let served: Vec<dataset::Example> = ds.examples().map(Result::unwrap).collect();
    let failed: Vec<&dataset::Example> = served.iter().filter(|e| e.feasible).collect();
    assert_eq!(failed.len(), feasible.len());
    assert!(failed.iter().all(|e| e.trajectories.is_empty()
        && e.mpc_failure == mpc_stage::CTG_NOT_PD
        && e.z_star > 0.0));
}

/// Claimed (issue 15): the physics world carries out the LGP's feasible paths open loop
/// (`tampkit check-sim` succeeds on at least 98 % of a test split's), and the replay is a
/// real check: the same paths in scenes whose stick lies 15 cm to the side of its axis fail
/// at their first grasp, with the reason (the touch-only paths, which never use the stick,
/// still succeed: the replay's verdict comes from the grasp, not from the scene changing).
#[test]
fn lgp_paths_replay_in_physics_and_fail_when_the_stick_is_elsewhere() {
    let sb = Sandbox::new();
    let exp = sb.experiment(
        "sim.toml",
        "[experiment]\nseed = 5\n\n[scenes]\ntrain = 0\nval = 0\ntest = 4\nshard_size = 4\n\n[skeletons]\n\n[lgp]\nrecord = 0\n",
    );
    ok(sb.tampkit(&["run", exp.to_str().unwrap(), "-j", "2"]));
    let rec = sb.path("replays");
    let out = ok(sb.tampkit(&[
        "check-sim",
        exp.to_str().unwrap(),
        "--split",
        "test",
        "--record",
        rec.to_str().unwrap(),
        "--count",
        "2",
    ]));
    // The replays' recordings decode with Rerun's own CLI, on a sim_time timeline.
    let rrds: Vec<PathBuf> = std::fs::read_dir(&rec)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(rrds.len(), 2, "{rrds:?}");
    for f in &rrds {
        let print = Command::new(rerun_cli())
            .args(["rrd", "print", "-vv"])
            .arg(f)
            .output()
            .unwrap();
        assert!(print.status.success(), "{}", text(&print));
        let listing = String::from_utf8_lossy(&print.stdout);
        for needle in [
            "/world/arms/left",
            "/world/stick",
            "/plots/goal_distance",
            "sim_time",
        ] {
            assert!(listing.contains(needle), "no {needle} in {}", f.display());
        }
    }
    let first = out.lines().next().unwrap_or_default();
    let (ok_n, n): (usize, usize) = {
        let w: Vec<&str> = first.split_whitespace().collect();
        (w[0].parse().unwrap(), w[2].parse().unwrap())
    };
    assert!(n >= 10, "only {n} feasible paths: {out}");
    assert!(ok_n as f64 >= 0.98 * n as f64, "{out}");

    let lgp = artifact_in(&sb.store(), "lgp");
    let rows = lgp_stage::read_solutions(&lgp).unwrap();
    let scenes = scenes::read_scenes(&artifact_in(&sb.store(), "scenes")).unwrap();
    let skeletons =
        lgp_stage::skeletons::read_skeletons(&artifact_in(&sb.store(), "skeletons")).unwrap();
    let (mut grasping, mut touching) = (0, 0);
    for r in rows.iter().filter(|r| r.feasible) {
        let s = scenes.iter().find(|s| s.scene == r.scene).unwrap();
        let sk = skeletons.iter().find(|k| k.skeleton == r.skeleton).unwrap();
        let actions = lgp_stage::skeleton_action_ids(sk).unwrap();
        // Across the stick's axis (a shift along it would keep the TCP on the axis).
        let (sin, cos) = s.stick_yaw_rad.sin_cos();
        let mut moved = s.clone();
        moved.stick_x_m -= 0.15 * sin;
        moved.stick_y_m += 0.15 * cos;
        let moved = scenes::world_scene(&moved);
        let path = lgp_stage::row_q(r);
        let o = sim::replay::replay(
            &moved,
            &actions,
            &world::q_home(),
            &path,
            sim::physics::SimConfig::default(),
            &sim::replay::Criteria::default(),
            None,
        )
        .unwrap();
        if actions.len() == 1 {
            touching += 1;
            assert!(o.success, "{:?}: {}", sk.actions, o.failure);
        } else {
            grasping += 1;
            assert!(!o.success, "{:?} grasped a stick 15 cm away", sk.actions);
            assert!(
                o.failure.contains("phase 1") && o.failure.contains("stick's axis"),
                "{:?}: {}",
                sk.actions,
                o.failure
            );
        }
    }
    assert!(
        grasping > 0 && touching > 0,
        "{grasping} grasping, {touching} touching paths"
    );
}

/// Claimed (issue 17): runs started at the same moment on one store — four of the same
/// experiment and one with another `--set` that shares its upstream stage — all succeed,
/// their artifacts are byte-identical to a lone run's, every shard is computed by exactly
/// one of them (the others wait and find it cached), and nothing is left in a staging area.
#[test]
fn concurrent_runs_on_one_store_compute_each_shard_once() {
    let sb = Sandbox::new();
    let exp = sb.experiment("small.toml", SMALL);
    let lone = sb.path("lone");
    ok(sb.tampkit_in(&lone, &["run", exp.to_str().unwrap()]));
    let store = sb.store();
    let mut children: Vec<std::process::Child> = (0..4)
        .map(|_| spawn_slow_run(&store, &exp, "2", "30"))
        .collect();
    children.push(
        Command::new(TAMPKIT)
            .args([
                "run",
                exp.to_str().unwrap(),
                "-j",
                "2",
                "--set",
                "skeletons.max_length=2",
            ])
            .env("TAMPKIT_STORE", &store)
            .env("TAMPKIT_TEST_SHARD_DELAY_MS", "30")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    for c in children {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "a concurrent run failed: {}",
            text(&out)
        );
    }
    for stage in ["scenes", "skeletons"] {
        let alone = artifact_dirs(&lone, stage);
        assert_eq!(alone.len(), 1);
        let key = alone[0].file_name().unwrap().to_owned();
        let shared = store.join(stage).join(&key);
        assert_eq!(
            data_files(&shared),
            data_files(&alone[0]),
            "{stage}: the concurrent runs' artifact differs from a lone run's"
        );
        assert!(
            hidden_entries(&store.join(stage)).is_empty(),
            "{stage}: {:?}",
            hidden_entries(&store.join(stage))
        );
    }
    // Every shard of every artifact was computed by one run.
    let mut shards_run: BTreeMap<(String, String), (usize, usize)> = BTreeMap::new();
    for rec in pipeline::registry::list(&pipeline::store::Store::at(&store)) {
        for s in &rec.stages {
            let e = shards_run
                .entry((s.stage.clone(), s.key.clone()))
                .or_default();
            e.0 += s.shards_run;
            e.1 = e.1.max(s.shards_total);
        }
    }
    assert_eq!(shards_run.len(), 3, "{shards_run:?}");
    for ((stage, key), (run, total)) in &shards_run {
        assert_eq!(
            run, total,
            "{stage} {key}: {run} shards computed for {total}"
        );
    }
}

/// A one-node Slurm cluster under a temporary directory (`scripts/slurm_cluster.sh`),
/// stopped when dropped.
struct Cluster {
    dir: tempfile::TempDir,
}

impl Cluster {
    fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm_cluster.sh");
        let out = Command::new(&script)
            .arg("start")
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "the test cluster did not start (munge, slurmctld, slurmd, slurm-client installed? `make test` installs them): {}",
            text(&out)
        );
        Cluster { dir }
    }
    fn conf(&self) -> PathBuf {
        self.dir.path().join("slurm.conf")
    }
    fn client(&self, args: &[&str]) -> String {
        let out = Command::new(args[0])
            .args(&args[1..])
            .env("SLURM_CONF", self.conf())
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).to_string()
    }
    /// The id of a running job named `name` (an array element: `<array>_<i>`), polled every
    /// 50 ms; fails the test after `timeout`.
    fn running_job(&self, name: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            let q = self.client(&["squeue", "-h", "-n", name, "-t", "RUNNING", "-o", "%i"]);
            if let Some(id) = q.split_whitespace().next() {
                return id.to_string();
            }
            assert!(
                t0.elapsed() < timeout,
                "no job {name} running after {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm_cluster.sh");
        let _ = Command::new(&script)
            .arg("stop")
            .arg(self.dir.path())
            .output();
    }
}

/// The data stages of a small experiment (scenes, skeletons up to K = 2, lgp, one noisy
/// rollout each), the smoke experiment's data half at a quarter of its size.
const DATA: &str = "[experiment]\nseed = 2\n\n[scenes]\ntrain = 4\nval = 2\ntest = 2\nshard_size = 2\n\n[skeletons]\nmax_length = 2\n\n[lgp]\nrecord = 0\n\n[mpc]\nrollouts = 1\nrecord = 0\n";

/// Claimed (issue 17): the same experiment run through a one-node Slurm cluster (every stage a
/// job array of `tampkit-worker shard`) gives artifacts byte-identical to the local
/// backend's, one job per shard recorded in the run; an array element cancelled mid-run
/// (`scancel`) fails the run with that job's log named, and the rerun submits only the
/// shards that are missing.
#[test]
fn slurm_runs_give_the_local_bytes_and_resume_after_a_cancelled_job() {
    let cluster = Cluster::start();
    let sb = Sandbox::new();
    let exp = sb.experiment("data.toml", DATA);
    let local = sb.path("local");
    ok(sb.tampkit_in(&local, &["run", exp.to_str().unwrap()]));
    let run_slurm = |store: &Path, delay: &str| {
        Command::new(TAMPKIT)
            .args([
                "run",
                exp.to_str().unwrap(),
                "--backend",
                "slurm",
                "-j",
                "4",
            ])
            .env("TAMPKIT_STORE", store)
            .env("TAMPKIT_WORKER", worker_exe())
            .env("SLURM_CONF", cluster.conf())
            .env("TAMPKIT_TEST_SHARD_DELAY_MS", delay)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let remote = sb.path("remote");
    let out = run_slurm(&remote, "0").wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    for stage in ["scenes", "skeletons", "lgp", "mpc"] {
        let (a, b) = (artifact_dirs(&local, stage), artifact_dirs(&remote, stage));
        assert_eq!(a.len(), 1);
        assert_eq!(
            data_files(&a[0]),
            data_files(&b[0]),
            "{stage}: the Slurm run's artifact differs from the local one's"
        );
    }
    let rec = pipeline::registry::find(&pipeline::store::Store::at(&remote), "latest").unwrap();
    for s in &rec.stages {
        assert_eq!(s.jobs.len(), s.shards_run, "{}: {:?}", s.stage, s.jobs);
        assert!(s.shards_run > 0, "{}", s.stage);
    }

    // Again in a fresh store, every shard slow; one running scenes job cancelled. The delay
    // leaves the cancel seconds to land: `squeue` and `scancel` each take up to a second or
    // so on a loaded two-core machine, and at 1.5 s the job sometimes finished first.
    let store = sb.path("again");
    let child = run_slurm(&store, "6000");
    let scenes_key = artifact_dirs(&local, "scenes")[0]
        .file_name()
        .unwrap()
        .to_string_lossy()
        .to_string();
    let victim = cluster.running_job(
        &format!("tampkit-scenes-{scenes_key}"),
        Duration::from_secs(60),
    );
    cluster.client(&["scancel", &victim]);
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("Slurm job {victim} ended CANCELLED"))
            && stderr.contains(".slurm-"),
        "the error does not name the cancelled job and its log: {stderr}"
    );
    let out = run_slurm(&store, "0").wait_with_output().unwrap();
    assert!(out.status.success(), "the rerun failed: {}", text(&out));
    let rec = pipeline::registry::find(&pipeline::store::Store::at(&store), "latest").unwrap();
    let scenes = rec.stages.iter().find(|s| s.stage == "scenes").unwrap();
    assert!(
        scenes.shards_resumed > 0
            && scenes.shards_run + scenes.shards_resumed == scenes.shards_total,
        "the rerun resubmitted committed shards: {scenes:?}"
    );
    assert_eq!(scenes.jobs.len(), scenes.shards_run);
    assert_eq!(
        data_files(&artifact_dirs(&store, "scenes")[0]),
        data_files(&artifact_dirs(&local, "scenes")[0])
    );
}

/// The smoke experiment at a fifth of its scenes, one epoch, and its sweep's two
/// `skeletons` points (without and with disturbance): every stage, train and eval included.
const SMOKE_SMALL: [&str; 12] = [
    "--set",
    "scenes.train=8",
    "--set",
    "scenes.val=2",
    "--set",
    "scenes.test=2",
    "--set",
    "scenes.shard_size=4",
    "--set",
    "train.epochs=1",
    "--set",
    "eval.mode=skeletons",
];

/// Claimed (issue 17): the smoke experiment file run through the one-node cluster gives every
/// stage's tables byte-identical to the local backend's, the libtorch stages (train, eval)
/// included; and a stage is submitted before its inputs are complete, with job dependencies
/// on their arrays (train starts while mpc's jobs still run, every shard slowed down).
#[test]
fn the_smoke_experiment_through_slurm_gives_the_local_tables_with_stages_chained_by_dependencies() {
    let cluster = Cluster::start();
    let sb = Sandbox::new();
    let exp = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/smoke.toml");
    let exp = exp.to_str().unwrap();
    let local = sb.path("local");
    let mut args = vec!["run", exp];
    args.extend(SMOKE_SMALL);
    ok(sb.tampkit_in(&local, &args));
    let remote = sb.path("remote");
    args.extend(["--backend", "slurm", "-j", "4"]);
    let out = Command::new(TAMPKIT)
        .args(&args)
        .env("TAMPKIT_STORE", &remote)
        .env("TAMPKIT_WORKER", worker_exe())
        .env("SLURM_CONF", cluster.conf())
        .env("TAMPKIT_TEST_SHARD_DELAY_MS", "1000")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    for stage in ["scenes", "skeletons", "lgp", "mpc", "train", "eval"] {
        let (a, b) = (artifact_dirs(&local, stage), artifact_dirs(&remote, stage));
        let want = if stage == "eval" { 2 } else { 1 };
        assert_eq!((a.len(), b.len()), (want, want), "{stage}");
        for (a, b) in a.iter().zip(&b) {
            assert_eq!(a.file_name(), b.file_name(), "{stage}: another key");
            let files = data_files(a);
            assert!(!files.is_empty(), "{stage}: no tables");
            assert_eq!(
                files,
                data_files(b),
                "{stage}: the Slurm run's tables differ from the local ones"
            );
        }
    }
    let timing = |stage: &str, field: &str| {
        let path = artifact_dirs(&remote, stage)[0].join("manifest.json");
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        m["timings"][field].as_str().unwrap().to_string()
    };
    let (mpc_done, train_start) = (timing("mpc", "completed_at"), timing("train", "started_at"));
    assert!(
        train_start < mpc_done,
        "train was submitted at {train_start} only after mpc completed at {mpc_done}: no job dependency"
    );

    // Again in a fresh store, one point: an mpc job cancelled while train's array (and
    // eval's behind it) waits on mpc's. The run fails naming that job, the dependents are
    // reported as not run, and nothing is left in the queue.
    let store = sb.path("again");
    let mpc_key = artifact_dirs(&local, "mpc")[0]
        .file_name()
        .unwrap()
        .to_string_lossy()
        .to_string();
    let mut args = args.clone();
    args.extend(["--set", "eval.disturbance=0.0"]);
    let child = Command::new(TAMPKIT)
        .args(&args)
        .env("TAMPKIT_STORE", &store)
        .env("TAMPKIT_WORKER", worker_exe())
        .env("SLURM_CONF", cluster.conf())
        .env("TAMPKIT_TEST_SHARD_DELAY_MS", "3000")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let victim = cluster.running_job(&format!("tampkit-mpc-{mpc_key}"), Duration::from_secs(120));
    cluster.client(&["scancel", &victim]);
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains(&format!("Slurm job {victim} ended CANCELLED")),
        "{}",
        text(&out)
    );
    let rec = pipeline::registry::find(&pipeline::store::Store::at(&store), "latest").unwrap();
    for stage in ["train", "eval"] {
        let s = rec.stages.iter().find(|s| s.stage == stage).unwrap();
        assert!(
            s.outcome == pipeline::exec::Outcome::Skipped
                && s.error
                    .as_deref()
                    .is_some_and(|e| e.contains("did not complete"))
                && !s.jobs.is_empty(),
            "{stage} was not submitted early and then reported as not run: {s:?}"
        );
    }
    let left = cluster.client(&["squeue", "-h", "-o", "%i %j %T"]);
    assert!(left.trim().is_empty(), "jobs left in the queue: {left}");
}
