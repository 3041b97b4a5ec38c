//! The batch layout on hand-made examples; the reading itself is tested end to end on real
//! artifacts in `tests/tests.rs` (`the_dataset_serves_every_pair_…`).

use std::sync::Arc;

use schemas::skeletons::ActionId;

use crate::{BLOCK, Batch, DOF, Example, Trajectory};

fn trajectory(steps: usize, base: f32) -> Trajectory {
    Trajectory {
        rollout: 0,
        completed: true,
        failure: String::new(),
        phase: vec![0; steps],
        q_prev: (0..steps * DOF).map(|i| base + i as f32).collect(),
        dq: vec![base; steps * DOF],
        v: vec![base; steps],
        step_cost: vec![0.0; steps],
        control_weight: vec![1.0; steps],
        hess_cost: vec![base; steps * BLOCK],
        hess_h: vec![-base; steps * BLOCK],
        flags: vec![0; steps],
    }
}

fn example(scene: u32, actions: Vec<ActionId>, trajectories: Vec<Trajectory>) -> Example {
    let image: Arc<[f32]> = vec![scene as f32; crate::CHANNELS * 4].into();
    Example {
        split: "train".into(),
        scene,
        skeleton: 0,
        images: vec![image; actions.len()],
        actions,
        feasible: !trajectories.is_empty(),
        z_star: 0.5,
        v1_star: 0.7,
        width: 2,
        height: 2,
        geometry: std::array::from_fn(|i| f64::from(scene) + 0.1 * i as f64),
        trajectories,
        mpc_failure: String::new(),
        lgp_q: Vec::new(),
    }
}

/// Examples, their images and their transitions are laid end to end in batch order, and each
/// trajectory knows its example.
#[test]
fn collate_lays_examples_and_transitions_end_to_end() {
    let a = example(1, vec![ActionId::TouchL], vec![trajectory(3, 10.0)]);
    let b = example(
        2,
        vec![ActionId::GraspL, ActionId::TouchStickEnd2],
        vec![trajectory(2, 20.0), trajectory(1, 30.0)],
    );
    let c = example(3, vec![ActionId::TouchR], Vec::new());
    let batch = Batch::collate(&[a, b, c]);
    assert_eq!(batch.examples(), 3);
    assert_eq!(batch.lengths, [1, 2, 1]);
    assert_eq!(batch.action_ids, [0, 2, 5, 1]);
    assert_eq!(batch.images.len(), 4 * crate::CHANNELS * 4);
    assert_eq!(
        batch.images[crate::CHANNELS * 4],
        2.0,
        "example 2's first image"
    );
    assert_eq!(batch.trajectory_example, [0, 1, 1]);
    assert_eq!(batch.trajectory_steps, [3, 2, 1]);
    assert_eq!(batch.transitions(), 6);
    assert_eq!(batch.q_prev.len(), 6 * DOF);
    assert_eq!(
        batch.q_prev[3 * DOF],
        20.0,
        "trajectory 2 starts at transition 3"
    );
    assert_eq!(
        batch.hess_h[5 * BLOCK],
        -30.0,
        "trajectory 3's block is the last"
    );
    assert_eq!(batch.feasible, [1.0, 1.0, 0.0]);
    assert_eq!(batch.geometry.len(), 3 * crate::SCENE_GEOMETRY);
    assert_eq!(
        batch.geometry[crate::SCENE_GEOMETRY],
        2.0,
        "example b's first entry"
    );
    assert!((batch.geometry[3 * crate::SCENE_GEOMETRY - 1] - 3.9).abs() < 1e-6);
}

/// Claimed: a scene's geometry label is its goal, its stick's centre and half axis at twice
/// the yaw, then end 1 at +L/2 along the yaw and end 2 at −L/2 (a stick along +y, so a swapped
/// sine and cosine, an undoubled angle or a swapped pair of ends fails).
#[test]
fn the_geometry_label_is_the_goal_and_the_sticks_ends() {
    let row = schemas::scenes::SceneRow {
        split: "train".into(),
        scene: 0,
        seed: 0,
        goal_x_m: -0.3,
        goal_y_m: 0.7,
        stick_x_m: 0.2,
        stick_y_m: 0.5,
        stick_yaw_rad: std::f64::consts::FRAC_PI_2,
        stick_length_m: 0.6,
        attempts: 1,
        images: Default::default(),
    };
    let g = crate::read::geometry(&row);
    // At yaw π/2 the doubled angle is π: the half axis 0.3 points along −x.
    let want = [-0.3, 0.7, 0.2, 0.5, -0.3, 0.0, 0.2, 0.8, 0.2, 0.2];
    for (a, b) in g.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{g:?} against {want:?}");
    }
}

/// Claimed: with `grasp_end1` a grasp's image holds the depth, the stick's mask and end 1's
/// mask, and its scene label covers the stick and both ends but not the goal; without it the
/// image is the paper's (the stick's mask, a zero third channel) and the label leaves the ends
/// out. A touchStick's image is the same either way. Each mask is a different single pixel, so
/// a swapped or missing channel fails.
#[test]
fn a_grasps_image_shows_end_1_beside_the_stick() {
    let images = schemas::scenes::SceneImages {
        width: 2,
        height: 2,
        depth_m: vec![1.0, 1.5, 2.0, 2.5],
        goal: vec![1, 0, 0, 0],
        stick: vec![0, 1, 0, 0],
        stick_end1: vec![0, 0, 1, 0],
        stick_end2: vec![0, 0, 0, 1],
    };
    let with = crate::read::action_image(&images, ActionId::GraspR, true);
    assert_eq!(
        &with[..],
        &[1.0, 1.5, 2.0, 2.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    );
    let paper = crate::read::action_image(&images, ActionId::GraspL, false);
    assert_eq!(&paper[4..], &[0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    for flag in [true, false] {
        let touch = crate::read::action_image(&images, ActionId::TouchStickEnd2, flag);
        assert_eq!(&touch[4..], &[0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    }
    let shown = |a, flag| -> Vec<usize> {
        let m = crate::geometry_mask(a, flag);
        (0..crate::SCENE_GEOMETRY).filter(|&i| m[i]).collect()
    };
    assert_eq!(shown(ActionId::GraspL, true), vec![2, 3, 4, 5, 6, 7, 8, 9]);
    assert_eq!(shown(ActionId::GraspL, false), vec![2, 3, 4, 5]);
    assert_eq!(shown(ActionId::TouchStickEnd1, true), vec![0, 1, 6, 7]);
    assert_eq!(shown(ActionId::TouchR, true), vec![0, 1]);
}
