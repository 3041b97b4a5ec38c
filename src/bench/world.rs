//! `tampkit bench world`: the world model's kinematics, collision distances and depth
//! rendering on one thread.

use std::hint::black_box;

use world::collision::CollisionWorld;
use world::kinematics::{all_jacobians, fk, q_home};

use super::pct;

/// Median over `batches` of the mean time per call within a batch of `per_batch` calls.
fn median_ns(batches: usize, per_batch: usize, mut f: impl FnMut(usize)) -> f64 {
    let mut v: Vec<f64> = (0..batches)
        .map(|b| {
            let t0 = std::time::Instant::now();
            for i in 0..per_batch {
                f(b * per_batch + i);
            }
            t0.elapsed().as_secs_f64() * 1e9 / per_batch as f64
        })
        .collect();
    pct(&mut v, 0.5)
}

pub(super) fn run(size: usize) -> u8 {
    let qs: Vec<[f64; 14]> = (0..64)
        .map(|k| {
            let mut q = q_home();
            for (j, x) in q.iter_mut().enumerate() {
                *x += 0.3 * ((k * 14 + j) as f64 * 0.7).sin();
            }
            q
        })
        .collect();
    let fk_ns = median_ns(101, 2000, |i| {
        let s = fk(black_box(&qs[i % qs.len()]));
        black_box(all_jacobians(&s));
    });
    let scene = world::Scene::new([0.3, 0.5], [-0.2, 0.25], 0.4, 0.5);
    let states: Vec<_> = qs.iter().map(fk).collect();
    let mut pairs = 0;
    let col_ns = median_ns(101, 500, |i| {
        let s = &states[i % states.len()];
        let d = CollisionWorld::new(&scene, s, scene.stick_resting()).distances(black_box(0.2));
        pairs = d.len();
        black_box(d);
    });
    let mut all_pairs = 0;
    let all_ns = median_ns(101, 200, |i| {
        let s = &states[i % states.len()];
        let d = CollisionWorld::new(&scene, s, scene.stick_resting())
            .distances(black_box(f64::INFINITY));
        all_pairs = d.len();
        black_box(d);
    });
    let camera = world::render::Camera::new(size, size);
    let home = fk(&q_home());
    let img_ns = median_ns(31, 10, |_| {
        black_box(world::render::render(
            &camera,
            black_box(&scene),
            &home,
            &scene.stick_resting(),
        ));
    });
    println!("world benchmarks (single thread, median):");
    println!(
        "  fk + all Jacobians, both arms      {:>10.3} µs",
        fk_ns / 1e3
    );
    println!(
        "  collision distances + gradients    {:>10.3} µs  ({pairs} pairs within 0.2 m)",
        col_ns / 1e3
    );
    println!(
        "  the same without culling            {:>10.3} µs  ({all_pairs} pairs)",
        all_ns / 1e3
    );
    println!(
        "  depth + 4 masks, {size} × {size}          {:>10.3} ms",
        img_ns / 1e6
    );
    0
}
