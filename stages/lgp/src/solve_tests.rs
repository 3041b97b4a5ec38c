//! Tests of the program and the solver on whole problems.

use crate::logic::{self, Geometric};
use crate::nlp::{self, NlpConfig, Problem};
use crate::solver;
use world::Scene;

/// The program of skeleton `index` (of the 10) in `scene`.
pub fn problem(scene: Scene, index: usize) -> Problem {
    let d = logic::domain();
    let sk = &logic::skeletons(&d, 3)[index];
    let g: Vec<Geometric> = sk.actions.iter().map(|a| d[*a].geometric).collect();
    Problem::new(scene, nlp::phases(&g).unwrap(), NlpConfig::default())
}

/// A path near home with every joint and s moved, deterministic.
pub fn wiggled_path(p: &Problem, amplitude: f64) -> Vec<nlp::State> {
    (1..=p.steps())
        .map(|t| {
            let mut x = p.x0;
            for j in 0..nlp::NX {
                x[j] += amplitude * ((t * 31 + j * 7) as f64 * 0.37).sin();
            }
            x[nlp::S] = 0.05 * ((t as f64) * 0.3).cos();
            x
        })
        .collect()
}

/// Every constraint row of every step of every skeleton: its gradient with respect to
/// (x_{t−1}, x_t) against central differences, rows matched by id. Rows at a kink (the two
/// one-sided slopes disagree: a closest point switching features) are skipped and counted.
#[test]
fn every_constraint_row_gradient_matches_central_differences() {
    let scene = Scene::new([0.1, 0.45], [-0.05, 0.25], 0.6, 0.5);
    let (mut checked, mut kinks) = (0usize, 0usize);
    let mut worst: f64 = 0.0;
    for k in 0..10 {
        let mut p = problem(scene, k);
        p.cfg.cull_m = 0.5; // many collision rows
        p.cfg.steps_per_phase = 4;
        let path = wiggled_path(&p, 0.25);
        let eps = 1e-6;
        let mut sc = nlp::StepConstraints::default();
        let mut sp = nlp::StepConstraints::default();
        let mut sm = nlp::StepConstraints::default();
        for t in 1..=path.len() {
            let (xp, x) = (*p.prev(&path, t), path[t - 1]);
            p.constraints(t, &xp, &x, None, &mut sc);
            let rows: Vec<&nlp::Row> = sc.eq.iter().chain(sc.ineq.iter()).collect();
            for v in 0..2 * nlp::NX {
                if t == 1 && v < nlp::NX {
                    continue; // x_0 is fixed
                }
                let (mut xpp, mut xpm, mut xcp, mut xcm) = (xp, xp, x, x);
                if v < nlp::NX {
                    xpp[v] += eps;
                    xpm[v] -= eps;
                } else {
                    xcp[v - nlp::NX] += eps;
                    xcm[v - nlp::NX] -= eps;
                }
                p.constraints(t, &xpp, &xcp, None, &mut sp);
                p.constraints(t, &xpm, &xcm, None, &mut sm);
                let find = |s: &nlp::StepConstraints, eq: bool, id: u32| {
                    if eq { s.eq.iter().find(|r| r.id == id) } else { s.ineq.iter().find(|r| r.id == id) }.map(|r| r.value)
                };
                for (ri, row) in rows.iter().enumerate() {
                    let eq = ri < sc.eq.len();
                    let (Some(a), Some(b)) = (find(&sp, eq, row.id), find(&sm, eq, row.id)) else { continue };
                    let (fwd, bwd) = ((a - row.value) / eps, (row.value - b) / eps);
                    if (fwd - bwd).abs() > 1e-3 {
                        kinks += 1;
                        continue;
                    }
                    let fd = (a - b) / (2.0 * eps);
                    let an = row.grad[v];
                    if v < nlp::NX && !row.prev {
                        assert!(fd.abs() < 1e-6, "skeleton {k} step {t} row {}: prev=false but ∂/∂x_(t−1)[{v}] = {fd:e}", row.id);
                    }
                    let err = (fd - an).abs();
                    worst = worst.max(err);
                    assert!(err < 1e-5, "skeleton {k} step {t} row {} (eq {eq}) var {v}: analytic {an:e}, central {fd:e}", row.id);
                    checked += 1;
                }
            }
        }
    }
    println!("checked {checked} row × variable entries (largest error {worst:e}), skipped {kinks} at kinks");
    assert!(checked > 20_000, "only {checked} entries checked");
    assert!(kinks * 100 < checked, "{kinks} kinks of {checked}");
}

/// A stage's default config.
fn defaults(stage: &dyn pipeline::Stage) -> pipeline::StageConfig {
    pipeline::StageConfig { stage: stage.name().into(), values: stage.params().into_iter().map(|p| (p.key.to_string(), p.default)).collect(), seed: 0 }
}

fn lgp_defaults() -> crate::stage::LgpConfig {
    crate::stage::LgpConfig::from_config(&defaults(&crate::stage::Lgp)).unwrap()
}

/// Every solution marked feasible on a whole split of the default scene distribution is
/// valid by an independent check: equalities ≤ 1e-3, final touch ≤ 5 mm, joint limits
/// (within the 1e-3 rad tolerance), and no collision deeper than 1 mm with the path checked
/// at four times finer interpolation.
#[test]
fn feasible_solutions_of_a_whole_split_are_valid_at_four_times_finer_interpolation() {
    let boxes = scenes::SceneBoxes::from_config(&defaults(&scenes::Scenes)).unwrap();
    let cfg = lgp_defaults();
    let skeletons = crate::skeleton_rows(3);
    let (mut feasible, mut total) = (0, 0);
    let mut worst = (0.0f64, 0.0f64, 0.0f64, f64::INFINITY);
    let mut fine = f64::INFINITY;
    for i in 0..12 {
        let scene = scenes::sample_scene("val", 2, i, &boxes).unwrap();
        for sk in &skeletons {
            let p = crate::stage::problem(&scene, sk, &cfg).unwrap();
            let s = solver::solve(&p, &cfg.solver, crate::stage::solve_seed(&scene, sk.skeleton));
            total += 1;
            if s.status != solver::Status::Feasible {
                continue;
            }
            feasible += 1;
            let c = p.check_path(&s.path, 4);
            fine = fine.min(p.check_path(&s.path, 8).min_distance_m);
            let what = format!("val scene {i} skeleton {} ({:?})", sk.skeleton, sk.actions);
            assert!(c.eq_violation <= 1e-3, "{what}: equality violation {:e}", c.eq_violation);
            assert!(c.touch_distance_m <= 5e-3, "{what}: touch {} m", c.touch_distance_m);
            assert!(c.limit_excess_rad <= 1e-3, "{what}: joint limit exceeded by {} rad", c.limit_excess_rad);
            assert!(c.min_distance_m >= -1e-3, "{what}: penetration {} m at 4× interpolation at {:?}; step distance q: {:?}", -c.min_distance_m, c.closest, c.closest.map(|(t, _, _, _)| (s.path[t - 1] - *p.prev(&s.path, t)).abs().max()));
            worst = (worst.0.max(c.eq_violation), worst.1.max(c.touch_distance_m), worst.2.max(c.limit_excess_rad), worst.3.min(c.min_distance_m));
        }
    }
    println!("{feasible}/{total} feasible; worst eq {:e}, touch {:e} m, limit excess {:e} rad, min distance {:e} m (at 8×: {fine:e} m)", worst.0, worst.1, worst.2, worst.3);
    assert!(feasible * 4 >= total, "only {feasible} of {total} feasible");
}

/// Writes a recording of a plausibility case beside the build, for a look in the viewer.
fn record(name: &str, p: &Problem, s: &solver::Solution) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/plausibility");
    std::fs::create_dir_all(&dir).unwrap();
    let title = format!("{name}: {} cost {:.4}", s.status.as_str(), s.cost);
    crate::stage::record_solution(&dir.join(format!("{name}.rrd")), name, p, s, &title).unwrap();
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
        assert_eq!(s.status, solver::Status::Infeasible, "{name}: {:?}", s.status);
        assert!(s.eq_violation > 0.1, "{name}: misses the goal by only {} m", s.eq_violation);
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
            let on_stick = |tcp: nalgebra::Vector3<f64>, s_m: f64| (pose.pos + pose.rot.column(0) * s_m - tcp).norm();
            assert!(on_stick(robot.arm(world::Arm::Right).tcp().pos, s1) < 2e-3, "right TCP left the stick: {} m, s1 {s1}, s {}, stick {stick:?}", on_stick(robot.arm(world::Arm::Right).tcp().pos, s1), s.path[2 * t_len - 2][nlp::S]);
            assert!(on_stick(robot.arm(world::Arm::Left).tcp().pos, s2) < 2e-3, "left TCP not on the stick");
            assert!((s1 - s2).abs() > 0.05, "grasps {s1} and {s2} overlap");
            // The handover happens within the left arm's reach, moved there by the right arm.
            let base_l = nalgebra::Vector3::from(world::kinematics::BASE_M[0]);
            let handover_at = robot.arm(world::Arm::Left).tcp().pos;
            assert!((handover_at - base_l).norm() < 0.95, "handover {:?} out of the left arm's reach", handover_at);
            let rest = nalgebra::Vector3::new(scene.stick_xy_m[0], scene.stick_xy_m[1], 0.0);
            assert!((handover_at - base_l).norm() < (rest - base_l).norm() - 0.2, "the stick was not brought towards the left arm");
        }
    }
    assert!(feasible.iter().all(|k| [8, 9].contains(k)) && feasible.contains(&8), "feasible skeletons {feasible:?}");
}
