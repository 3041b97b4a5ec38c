//! `tampkit bench data`: data generation (scenes, skeletons, lgp, mpc) end to end through the
//! pipeline; wall time per stage, scenes per second and transitions per second.

use pipeline::CancelFlag;
use pipeline::exec::RunOptions;
use pipeline::run::RunRequest;

use crate::cli_common::{ExpArgs, print_record, project_version};

/// Runs the experiment's stages in a fresh temporary store (removed afterwards unless `keep`),
/// so that every data stage is computed, none cached.
pub(super) fn run(exp: ExpArgs, jobs: usize, keep: bool) -> u8 {
    let store = std::env::temp_dir().join(format!("tampkit-bench-data-{}", std::process::id()));
    let registry = catalog::registry();
    let req = RunRequest {
        experiment: exp.experiment.clone(),
        overrides: exp.overrides.clone(),
        store: store.clone(),
        options: RunOptions {
            jobs,
            force: Vec::new(),
            isolate: Vec::new(),
            worker_exe: None,
            project_version: project_version().to_string(),
            slurm: None,
            ..RunOptions::default()
        },
        out: None,
        sweep: None,
    };
    let progress = pipeline::progress::for_stderr();
    let result = pipeline::run::run(&registry, &req, progress.as_ref(), &CancelFlag::default());
    let code = match result {
        Ok(rec) => {
            print_record(&rec);
            let stage = |name: &str| rec.stages.iter().find(|s| s.stage == name);
            let wall: f64 = ["scenes", "skeletons", "lgp", "mpc"]
                .iter()
                .filter_map(|n| stage(n))
                .map(|s| s.wall_secs)
                .sum();
            let scenes = stage("scenes")
                .and_then(|s| s.rows.get("scenes"))
                .copied()
                .unwrap_or(0);
            let transitions = stage("mpc")
                .and_then(|s| s.rows.get("transitions"))
                .copied()
                .unwrap_or(0);
            println!(
                "data generation with {jobs} jobs: {scenes} scenes, {transitions} transitions in {wall:.1} s (scenes {:.1} s, lgp {:.1} s, mpc {:.1} s): {:.2} scenes/s, {:.0} transitions/s",
                stage("scenes").map_or(0.0, |s| s.wall_secs),
                stage("lgp").map_or(0.0, |s| s.wall_secs),
                stage("mpc").map_or(0.0, |s| s.wall_secs),
                scenes as f64 / wall,
                transitions as f64 / wall
            );
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            e.exit_code() as u8
        }
    };
    if keep {
        println!("store kept at {}", store.display());
    } else {
        let _ = std::fs::remove_dir_all(&store);
    }
    code
}
