//! Tests of the `lgp` stage's program on the default scene distribution and on hand-made
//! scenes, with recordings for a look in the viewer.

use lgp::nlp::{self, NlpConfig, Problem};
use lgp::solver;
use world::Scene;

fn problem(scene: Scene, index: usize) -> Problem {
    Problem::of_skeleton(scene, index, NlpConfig::default())
}

/// A stage's default config.
fn defaults(stage: &dyn pipeline::Stage) -> pipeline::StageConfig {
    pipeline::StageConfig {
        stage: stage.name().into(),
        values: stage
            .params()
            .into_iter()
            .map(|p| (p.key.to_string(), p.default))
            .collect(),
        seed: 0,
    }
}

fn lgp_defaults() -> crate::LgpConfig {
    crate::LgpConfig::from_config(&defaults(&crate::Lgp)).unwrap()
}

/// Every solution marked feasible on a whole split of the default scene distribution is
/// valid by an independent check: equalities ≤ 1e-3, final touch ≤ 5 mm, joint limits
/// (within the 1e-3 rad tolerance), and no collision deeper than 1 mm with the path checked
/// at four times finer interpolation.
#[test]
fn feasible_solutions_of_a_whole_split_are_valid_at_four_times_finer_interpolation() {
    let boxes = scenes::SceneBoxes::from_config(&defaults(&scenes::Scenes)).unwrap();
    let cfg = lgp_defaults();
    let skeletons = crate::skeletons::skeleton_rows(3);
    let (mut feasible, mut total) = (0, 0);
    let mut worst = (0.0f64, 0.0f64, 0.0f64, f64::INFINITY);
    let mut fine = f64::INFINITY;
    for i in 0..12 {
        let scene = scenes::sample_scene("val", 2, i, &boxes).unwrap();
        for sk in &skeletons {
            let p = crate::problem(&scene, sk, &cfg).unwrap();
            let s = solver::solve(&p, &cfg.solver, crate::solve_seed(&scene, sk.skeleton));
            total += 1;
            if s.status != solver::Status::Feasible {
                continue;
            }
            feasible += 1;
            let c = p.check_path(&s.path, 4);
            fine = fine.min(p.check_path(&s.path, 8).min_distance_m);
            let what = format!("val scene {i} skeleton {} ({:?})", sk.skeleton, sk.actions);
            assert!(
                c.eq_violation <= 1e-3,
                "{what}: equality violation {:e}",
                c.eq_violation
            );
            assert!(
                c.touch_distance_m <= 5e-3,
                "{what}: touch {} m",
                c.touch_distance_m
            );
            assert!(
                c.limit_excess_rad <= 1e-3,
                "{what}: joint limit exceeded by {} rad",
                c.limit_excess_rad
            );
            assert!(
                c.min_distance_m >= -1e-3,
                "{what}: penetration {} m at 4× interpolation at {:?}; step distance q: {:?}",
                -c.min_distance_m,
                c.closest,
                c.closest
                    .map(|(t, _, _, _)| (s.path[t - 1] - *p.prev(&s.path, t)).abs().max())
            );
            worst = (
                worst.0.max(c.eq_violation),
                worst.1.max(c.touch_distance_m),
                worst.2.max(c.limit_excess_rad),
                worst.3.min(c.min_distance_m),
            );
        }
    }
    println!(
        "{feasible}/{total} feasible; worst eq {:e}, touch {:e} m, limit excess {:e} rad, min distance {:e} m (at 8×: {fine:e} m)",
        worst.0, worst.1, worst.2, worst.3
    );
    assert!(feasible * 4 >= total, "only {feasible} of {total} feasible");
}

/// Writes a recording of a plausibility case beside the build, for a look in the viewer.
fn record(name: &str, p: &Problem, s: &solver::Solution) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../target/plausibility");
    std::fs::create_dir_all(&dir).unwrap();
    let title = format!("{name}: {} cost {:.4}", s.status.as_str(), s.cost);
    crate::record_solution(&dir.join(format!("{name}.rrd")), name, p, s, &title).unwrap();
}

/// A goal beyond both arms' reach (1.2 m from either base; a Panda reaches about 0.85 m):
/// both direct touches are infeasible, while a goal in front of the left arm is touchable by
/// it.
#[test]
fn a_goal_beyond_both_arms_reach_makes_both_touches_infeasible() {
    let cfg = lgp_defaults();
    let far = Scene::new([0.0, 0.85], [0.3, 0.1], 0.3, 0.4);
    for (k, name) in [(0, "far_goal_touch_L"), (1, "far_goal_touch_R")] {
        let mut p = problem(far, k);
        p.cfg = cfg.nlp.clone();
        let s = solver::solve(&p, &cfg.solver, 5);
        record(name, &p, &s);
        assert_eq!(
            s.status,
            solver::Status::Infeasible,
            "{name}: {:?}",
            s.status
        );
        assert!(
            s.eq_violation > 0.1,
            "{name}: misses the goal by only {} m",
            s.eq_violation
        );
    }
    let near = Scene::new([-0.4, 0.3], [0.3, 0.1], 0.3, 0.4);
    let mut p = problem(near, 0);
    p.cfg = cfg.nlp.clone();
    let s = solver::solve(&p, &cfg.solver, 5);
    record("near_goal_touch_L", &p, &s);
    assert_eq!(s.status, solver::Status::Feasible);
}

/// A stick only the right arm reaches and a goal only the left arm reaches with the stick:
/// of the 10 skeletons only the handovers R → L are feasible, and at the handover both
/// grippers are on the stick, apart, with the first grasp placed where the left arm takes it.
#[test]
fn a_scene_that_needs_a_handover_places_the_first_grasp_for_the_second_arm() {
    let cfg = lgp_defaults();
    let scene = Scene::new([-0.95, 0.65], [0.75, 0.3], 0.0, 0.5);
    let mut feasible = Vec::new();
    for k in 0..10 {
        let mut p = problem(scene, k);
        p.cfg = cfg.nlp.clone();
        let s = solver::solve(&p, &cfg.solver, 11);
        if s.status == solver::Status::Feasible {
            feasible.push(k);
        }
        if k == 8 {
            record("handover_graspR_graspL_touchStick1", &p, &s);
            assert_eq!(s.status, solver::Status::Feasible);
            let t_len = p.cfg.steps_per_phase;
            let (s1, s2) = (s.path[t_len - 1][nlp::S], s.path[2 * t_len - 1][nlp::S]);
            // At the handover step both TCPs are on the stick, the left one at s2.
            let x = s.path[2 * t_len - 1];
            let q: [f64; 14] = std::array::from_fn(|j| x[j]);
            let robot = world::fk(&q);
            let stick = p.stick_at(2 * t_len, &s.path[2 * t_len - 2]);
            let pose = stick.pose(&robot, scene.stick_radius_m);
            let on_stick = |tcp: nalgebra::Vector3<f64>, s_m: f64| {
                (pose.pos + pose.rot.column(0) * s_m - tcp).norm()
            };
            assert!(
                on_stick(robot.arm(world::Arm::Right).tcp().pos, s1) < 2e-3,
                "right TCP left the stick: {} m, s1 {s1}, s {}, stick {stick:?}",
                on_stick(robot.arm(world::Arm::Right).tcp().pos, s1),
                s.path[2 * t_len - 2][nlp::S]
            );
            assert!(
                on_stick(robot.arm(world::Arm::Left).tcp().pos, s2) < 2e-3,
                "left TCP not on the stick"
            );
            assert!((s1 - s2).abs() > 0.05, "grasps {s1} and {s2} overlap");
            // The handover happens within the left arm's reach, moved there by the right arm.
            let base_l = nalgebra::Vector3::from(world::kinematics::BASE_M[0]);
            let handover_at = robot.arm(world::Arm::Left).tcp().pos;
            assert!(
                (handover_at - base_l).norm() < 0.95,
                "handover {:?} out of the left arm's reach",
                handover_at
            );
            let rest = nalgebra::Vector3::new(scene.stick_xy_m[0], scene.stick_xy_m[1], 0.0);
            assert!(
                (handover_at - base_l).norm() < (rest - base_l).norm() - 0.2,
                "the stick was not brought towards the left arm"
            );
        }
    }
    assert!(
        feasible.iter().all(|k| [8, 9].contains(k)) && feasible.contains(&8),
        "feasible skeletons {feasible:?}"
    );
}

/// Asserts that an error message names each of `parts`.
fn assert_names(err: &str, parts: &[&str]) {
    for part in parts {
        assert!(
            err.contains(part),
            "the error does not name `{part}`: {err}"
        );
    }
}

/// An artifact holding one `solutions` file, as the store would hand it to a reader.
/// The path of shard `shard`'s solutions file under `dir` (its folder created).
fn solutions_path(dir: &std::path::Path, shard: &str) -> std::path::PathBuf {
    let name = pipeline::store::table_file_name(schemas::solutions::NAME, shard);
    let path = dir.join(name);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    path
}

/// An `lgp` artifact in `dir` made of shard `shard`'s solutions file.
fn artifact_with(dir: &std::path::Path, shard: &str) -> pipeline::store::Artifact {
    let name = pipeline::store::table_file_name(schemas::solutions::NAME, shard);
    let (bytes, blake3) = pipeline::store::hash_file(&dir.join(&name)).unwrap();
    let file = pipeline::store::FileEntry {
        name,
        shard: shard.into(),
        bytes,
        blake3,
    };
    let manifest = pipeline::store::Manifest {
        format: pipeline::store::MANIFEST_FORMAT,
        stage: "lgp".into(),
        version: 4,
        key: "test".into(),
        config: Default::default(),
        seed: None,
        inputs: Default::default(),
        files: vec![file],
        rows: Default::default(),
        shards: 1,
        timings: Default::default(),
        project_version: "test".into(),
    };
    pipeline::store::Artifact {
        dir: dir.to_path_buf(),
        manifest,
    }
}

/// Multipliers travel through the `solutions` table by label and come back as the solver's
/// rows; a file written by a build whose capsule list had another order (and nothing else
/// changed) is refused with a message naming the file and the row catalogue, rather than
/// read against this build's rows.
#[test]
fn solutions_of_another_capsule_order_are_refused() {
    let boxes = scenes::SceneBoxes::from_config(&defaults(&scenes::Scenes)).unwrap();
    let cfg = lgp_defaults();
    let scene = scenes::sample_scene("val", 2, 0, &boxes).unwrap();
    let skeletons = crate::skeletons::skeleton_rows(3);
    let solved = skeletons.iter().find_map(|sk| {
        let p = crate::problem(&scene, sk, &cfg).unwrap();
        let s = solver::solve(&p, &cfg.solver, crate::solve_seed(&scene, sk.skeleton));
        (s.status == solver::Status::Feasible)
            .then(|| crate::solution_row(&scene, sk, &p, &s, cfg.cost_scale))
            .map(|row| (row, s))
    });
    let (row, solution) = solved.expect("a feasible skeleton in val scene 0");
    assert!(
        row.multiplier_row
            .iter()
            .any(|l| l.starts_with("collision.")),
        "no collision multiplier to test with: {:?}",
        row.multiplier_row
    );
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, catalogue: &str| {
        let def = schemas::solutions::schema(catalogue);
        let batch = schemas::solutions::to_batch(std::slice::from_ref(&row)).unwrap();
        schemas::write_batches(&solutions_path(dir.path(), name), &def, &[batch], 1024).unwrap();
    };
    write("val-00000", &lgp::rows::catalogue());
    let read = crate::read_solutions(&artifact_with(dir.path(), "val-00000")).unwrap();
    assert_eq!(
        crate::row_multipliers(&read[0]).unwrap(),
        solution.multipliers
    );

    let mut reordered = world::collision::ARM_CAPSULES.map(|c| c.name);
    reordered.swap(3, 4);
    write("old-00000", &lgp::rows::catalogue_of(&reordered));
    let err = crate::read_solutions(&artifact_with(dir.path(), "old-00000"))
        .unwrap_err()
        .to_string();
    assert_names(
        &err,
        &[
            "solutions/old-00000.parquet",
            "tampkit.row_catalogue",
            "L.link4 L.link3",
            "L.link3 L.link4",
        ],
    );
}

/// A label that names no row of this build (a renamed capsule) is an error naming the
/// artifact's file, the solution and the label.
#[test]
fn a_label_of_no_row_is_an_error_naming_the_file() {
    let boxes = scenes::SceneBoxes::from_config(&defaults(&scenes::Scenes)).unwrap();
    let scene = scenes::sample_scene("val", 2, 0, &boxes).unwrap();
    let sk = &crate::skeletons::skeleton_rows(3)[0];
    let cfg = lgp_defaults();
    let p = crate::problem(&scene, sk, &cfg).unwrap();
    let s = solver::solve(&p, &cfg.solver, 1);
    let mut row = crate::solution_row(&scene, sk, &p, &s, cfg.cost_scale);
    row.multiplier_step = vec![1];
    row.multiplier_row = vec!["collision.L.link3b~stick".into()];
    row.multiplier = vec![0.5];
    let dir = tempfile::tempdir().unwrap();
    let batch = schemas::solutions::to_batch(std::slice::from_ref(&row)).unwrap();
    schemas::write_batches(
        &solutions_path(dir.path(), "val-00000"),
        &schemas::solutions::schema(&lgp::rows::catalogue()),
        &[batch],
        1024,
    )
    .unwrap();
    let err = crate::read_solutions(&artifact_with(dir.path(), "val-00000"))
        .unwrap_err()
        .to_string();
    assert_names(
        &err,
        &[
            "solutions/val-00000.parquet",
            "val scene 0 skeleton 0",
            "collision.L.link3b~stick",
            "no body `L.link3b`",
        ],
    );
}

/// The dataset weights ∇h∇hᵀ per row kind from the labels alone
/// (`schemas::transitions::RowKind`): every row of this build's kinds maps to its kind.
#[test]
fn every_row_label_has_its_kind() {
    use lgp::rows::RowId;
    use schemas::transitions::RowKind;
    let mut rows = vec![RowId::Continuity];
    rows.extend((0..3).map(|axis| RowId::Touch { axis }));
    rows.extend((0..lgp::rows::GRASP_EQ as u8).map(|k| RowId::Grasp { k }));
    rows.extend((0..lgp::rows::GRASP_INEQ as u8).map(|k| RowId::GraspBound { k }));
    rows.extend((0..14).map(|joint| RowId::JointUpper { joint }));
    rows.extend((0..14).map(|joint| RowId::JointLower { joint }));
    for l in [
        "collision.L.link3~stick",
        "collision.stick~table@2",
        "collision.L.palm~R.link5b@7",
    ] {
        rows.push(RowId::parse(l).unwrap());
    }
    for r in rows {
        let want = match r {
            RowId::Continuity | RowId::Touch { .. } | RowId::Grasp { .. } => RowKind::Equality,
            RowId::JointUpper { .. } | RowId::JointLower { .. } => RowKind::Limit,
            RowId::GraspBound { .. } => RowKind::GraspBound,
            RowId::Collision { .. } => RowKind::Collision,
        };
        assert_eq!(RowKind::of_label(&r.label()), Some(want), "{}", r.label());
        assert_eq!(want == RowKind::Equality, r.is_equality(), "{}", r.label());
    }
    assert_eq!(RowKind::of_label("contact.x"), None);
}
