//! The energy policy against independent f64 computations: J against central differences of
//! ψ∘φ, Δq against a dense solve of eq. 4's quadratic, and the gradient of a Δq loss with
//! respect to a weight (which flows through the closed-form J) against finite differences.

use nalgebra::{DMatrix, DVector};
use tch::{Device, Kind, Tensor, nn};

use crate::energy::{Energy, EnergyConfig, GainRows, features, policy};

const R: f64 = 2.0;

fn network(seed: i64) -> (nn::VarStore, Energy) {
    network_with(seed, EnergyConfig::default())
}

/// ψ of `cfg` in f64, its parameters drawn after seeding libtorch with `seed`.
fn network_with(seed: i64, cfg: EnergyConfig) -> (nn::VarStore, Energy) {
    tch::manual_seed(seed);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let e = Energy::new(&(vs.root() / "psi"), cfg);
    vs.double();
    (vs, e)
}

/// Redraws every parameter of `vs`, in name order, from SplitMix64 seeded with `seed`:
/// uniform within ±1/√fan_in for weights (fan_in = the elements per output row), ±0.1 for
/// biases. The values depend on `seed` alone, whatever other threads draw meanwhile.
fn redraw(vs: &nn::VarStore, seed: u64) {
    let mut rng = world::rng::SplitMix64::new(seed);
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| {
        for (_, t) in vars {
            let size = t.size();
            let bound = match size.as_slice() {
                [] | [_] => 0.1,
                [rows, ..] => 1.0 / ((t.numel() as f64) / (*rows as f64)).sqrt(),
            };
            let values: Vec<f64> = (0..t.numel())
                .map(|_| bound * (2.0 * rng.uniform() - 1.0))
                .collect();
            let drawn = Tensor::from_slice(&values)
                .view(size.as_slice())
                .to_kind(t.kind());
            t.shallow_clone().copy_(&drawn);
        }
    });
}

/// Asserts that the closed-form J of `e` at (q, c) equals central differences of ψ∘φ.
fn assert_jacobian_is_central_differences(
    e: &Energy,
    q: &[f64; world::DOF],
    c: &Tensor,
    what: &str,
) {
    let (phi, dphi) = features(std::slice::from_ref(q), Kind::Double);
    let (_, dpsi) = e.forward_with_jacobian(&phi, c, &dphi);
    let j = to_matrix(&dpsi.squeeze_dim(0));
    let fd = jacobian_fd(e, q, c);
    let err = (&j - &fd).amax() / fd.amax();
    assert!(
        err < 1e-6,
        "{what}: J differs from central differences by {err:.2e} (relative)"
    );
}

/// A configuration inside the joint limits, different per `k`.
fn config(k: usize) -> [f64; world::DOF] {
    use world::kinematics::{Q_MAX, Q_MIN};
    std::array::from_fn(|j| {
        let (lo, hi) = (Q_MIN[j % 7], Q_MAX[j % 7]);
        0.5 * (lo + hi) + 0.3 * (hi - lo) * ((j * 7 + k * 3) as f64).sin()
    })
}

fn params(k: usize, n_c: i64) -> Tensor {
    let c: Vec<f64> = (0..n_c)
        .map(|i| ((i as usize * 5 + k) as f64).cos())
        .collect();
    Tensor::from_slice(&c).reshape([1, n_c])
}

fn psi_at(e: &Energy, q: &[f64; world::DOF], c: &Tensor) -> Vec<f64> {
    let (phi, _) = features(std::slice::from_ref(q), Kind::Double);
    let psi = tch::no_grad(|| e.forward(&phi, c));
    Vec::<f64>::try_from(psi.flatten(0, -1)).unwrap()
}

/// ∂(ψ∘φ)/∂q by central differences (ψ's outputs × 14).
fn jacobian_fd(e: &Energy, q: &[f64; world::DOF], c: &Tensor) -> DMatrix<f64> {
    const EPS: f64 = 1e-6;
    let n_e = e.outputs() as usize;
    let mut j = DMatrix::zeros(n_e, world::DOF);
    for k in 0..world::DOF {
        let (mut qp, mut qm) = (*q, *q);
        qp[k] += EPS;
        qm[k] -= EPS;
        let (p, m) = (psi_at(e, &qp, c), psi_at(e, &qm, c));
        for i in 0..n_e {
            j[(i, k)] = (p[i] - m[i]) / (2.0 * EPS);
        }
    }
    j
}

fn to_matrix(t: &Tensor) -> DMatrix<f64> {
    let s = t.size();
    let v = Vec::<f64>::try_from(t.flatten(0, -1)).unwrap();
    DMatrix::from_row_slice(s[s.len() - 2] as usize, s[s.len() - 1] as usize, &v)
}

/// Claimed: an anchored ψ vanishes at its target φ*(c) (its f part, with the pose rows), its
/// closed-form J equals central differences of ψ∘φ, and forward and forward_with_jacobian
/// give the same ψ; with a target gain κ its last rows are √κ times the two TCPs' offsets from
/// φ*'s (`GainRows::Tcp`), all of φ's (`GainRows::Hand`), or the hands' TCPs and directions
/// against φ*'s (`GainRows::Pose`), computed here from φ.
#[test]
fn an_anchored_psi_is_zero_at_its_target_and_keeps_the_jacobian() {
    let tcp: &[usize] = &[0, 1, 2, 9, 10, 11];
    let hand: Vec<usize> = (0..world::features::N_FEATURES).collect();
    let pose = GainRows::Pose { lever: 0.7 };
    for (gain, gain_rows, idx) in [
        (0.0, GainRows::Tcp, &[][..]),
        (4.0, GainRows::Tcp, tcp),
        (2.5, GainRows::Hand, &hand[..]),
        (1.5, pose, &hand[..]),
    ] {
        let cfg = EnergyConfig {
            anchored: true,
            target_gain: gain,
            gain_rows,
            ..EnergyConfig::default()
        };
        let (_vs, e) = network_with(4, cfg);
        let rows = idx.len() as i64;
        assert_eq!(e.outputs(), cfg.n_e + rows);
        for k in 0..3 {
            let (q, c) = (config(k), params(k, 64));
            let target = e.target(&c).expect("an anchored ψ has a target");
            // The pose rows hold the hands to φ*'s directions normalised, so they vanish at
            // φ* only where φ*'s points are a rigid hand's; f − f(φ*) vanishes there always.
            let at_target = tch::no_grad(|| e.forward(&target, &c));
            let zero_rows = if gain_rows == pose {
                cfg.n_e
            } else {
                e.outputs()
            };
            let at = at_target
                .narrow(1, 0, zero_rows)
                .abs()
                .max()
                .double_value(&[]);
            assert!(at < 1e-12, "κ = {gain}: ψ(φ*(c), c) = {at:.2e}, not 0");
            let (phi, dphi) = features(&[q], Kind::Double);
            let (psi, _) = e.forward_with_jacobian(&phi, &c, &dphi);
            let away = tch::no_grad(|| e.forward(&phi, &c));
            assert_eq!(away.size(), [1, e.outputs()]);
            assert!((&psi - &away).abs().max().double_value(&[]) < 1e-12);
            assert!(
                away.narrow(1, 0, cfg.n_e).abs().max().double_value(&[]) > 1e-3,
                "f − f(φ*) vanishes away from φ* too"
            );
            if gain > 0.0 {
                let (f, t) = (
                    Vec::<f64>::try_from(phi.flatten(0, -1)).unwrap(),
                    Vec::<f64>::try_from(target.flatten(0, -1)).unwrap(),
                );
                let got =
                    Vec::<f64>::try_from(away.narrow(1, cfg.n_e, rows).flatten(0, -1)).unwrap();
                let want_rows = if gain_rows == pose {
                    pose_rows_by_hand(&f, &t, 0.7)
                } else {
                    idx.iter().map(|&i| f[i] - t[i]).collect()
                };
                for ((g, &i), w) in got.iter().zip(idx).zip(want_rows) {
                    let want = gain.sqrt() * w;
                    assert!(
                        (g - want).abs() < 1e-12,
                        "{gain_rows:?}: gain row of φ {i}: {g} against {want}"
                    );
                }
            }
            assert_jacobian_is_central_differences(
                &e,
                &q,
                &c,
                &format!("κ = {gain}, {gain_rows:?}, configuration {k}"),
            );
        }
    }
}

/// Claimed: [`crate::energy::rigid_hands`] keeps a hand's features as they are (φ of a
/// configuration), and makes a free target's points a rigid hand's: the TCP stays, the
/// approach point 0.1 m and the finger point 0.05 m from it along orthogonal axes, the
/// approach axis the target's own. With `rigid_anchor` the whole ψ, f's offset and every kind
/// of gain row, vanishes at that rigid hand, a pose the hands can take, while without it the
/// pose rows do not.
#[test]
fn a_rigid_anchor_is_a_hands_pose_where_psi_vanishes() {
    use crate::energy::rigid_hands;
    let (phi, _) = features(&[config(1)], Kind::Double);
    let same = rigid_hands(&phi);
    assert!((&same - &phi).abs().max().double_value(&[]) < 1e-12);
    for (gain_rows, gain) in [
        (GainRows::Tcp, 1.0),
        (GainRows::Hand, 2.0),
        (GainRows::Pose { lever: 0.5 }, 1.5),
    ] {
        for rigid_anchor in [true, false] {
            let cfg = EnergyConfig {
                anchored: true,
                target_gain: gain,
                gain_rows,
                rigid_anchor,
                ..EnergyConfig::default()
            };
            let (_vs, e) = network_with(4, cfg);
            let c = params(2, 64);
            let free = e.target(&c).expect("an anchored ψ has a target");
            let hand = rigid_hands(&free);
            let v = |t: &Tensor, i: usize| -> [f64; 3] {
                std::array::from_fn(|k| t.double_value(&[0, (i + k) as i64]))
            };
            for arm in [0, 9] {
                let (t, a, f) = (v(&hand, arm), v(&hand, arm + 3), v(&hand, arm + 6));
                assert_eq!(t, v(&free, arm), "the TCP stays");
                let z: Vec<f64> = (0..3).map(|k| t[k] - a[k]).collect();
                let y: Vec<f64> = (0..3).map(|k| f[k] - t[k]).collect();
                let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
                assert!((dot(&z, &z).sqrt() - 0.1).abs() < 1e-12, "{z:?}");
                assert!((dot(&y, &y).sqrt() - 0.05).abs() < 1e-12, "{y:?}");
                assert!(dot(&z, &y).abs() < 1e-12, "{z:?} · {y:?}");
                let fz: Vec<f64> = (0..3).map(|k| t[k] - v(&free, arm + 3)[k]).collect();
                let cos = dot(&z, &fz) / (dot(&z, &z) * dot(&fz, &fz)).sqrt();
                assert!(
                    (cos - 1.0).abs() < 1e-12,
                    "the approach axis is the target's"
                );
            }
            let psi = tch::no_grad(|| e.forward(&hand, &c));
            let at = psi.abs().max().double_value(&[]);
            if rigid_anchor {
                assert!(at < 1e-12, "{gain_rows:?}: ψ at the rigid hand = {at:.2e}");
            } else {
                assert!(
                    at > 1e-6,
                    "{gain_rows:?}: ψ vanishes at the rigid hand unanchored"
                );
            }
        }
    }
}

/// The pose rows of φ against the target t, by hand: per arm the TCP's offset, then the
/// approach and finger directions of φ (its points' offsets from its TCP over their 0.1 and
/// 0.05 m) less those of t normalised, times the lever.
fn pose_rows_by_hand(f: &[f64], t: &[f64], lever: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(18);
    for arm in 0..2 {
        let b = 9 * arm;
        for k in 0..3 {
            out.push(f[b + k] - t[b + k]);
        }
        for (point, dist) in [(3, 0.1), (6, 0.05)] {
            let d: Vec<f64> = (0..3).map(|k| t[b + point + k] - t[b + k]).collect();
            let n = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            for k in 0..3 {
                let mine = (f[b + point + k] - f[b + k]) / dist;
                out.push(lever * (mine - d[k] / n));
            }
        }
    }
    out
}

/// Claimed: with the target detached (the train stage's `target_fit = "end"`), neither f's
/// offset nor the target gain's rows carry a gradient to the target head, in ψ or in J; with
/// it attached they do.
#[test]
fn a_detached_target_gets_no_gradient_through_the_gain_rows() {
    for detach in [true, false] {
        let cfg = EnergyConfig {
            anchored: true,
            detach_target: detach,
            target_gain: 2.0,
            ..EnergyConfig::default()
        };
        let (vs, e) = network_with(6, cfg);
        let (q, c) = (config(1), params(1, 64));
        let (phi, dphi) = features(&[q], Kind::Double);
        let (psi, j) = e.forward_with_jacobian(&phi, &c, &dphi);
        (psi.square().sum(Kind::Double) + j.square().sum(Kind::Double)).backward();
        let vars = vs.variables();
        let g = vars["psi.target.weight"].grad();
        let norm = if g.defined() {
            g.abs().sum(Kind::Double).double_value(&[])
        } else {
            0.0
        };
        if detach {
            assert_eq!(norm, 0.0, "a detached target got a gradient");
        } else {
            assert!(norm > 1e-6, "an attached target got no gradient");
        }
    }
}

#[test]
fn the_closed_form_jacobian_is_that_of_psi_of_phi() {
    let (_vs, e) = network(1);
    for k in 0..4 {
        let (q, c) = (config(k), params(k, 64));
        assert_jacobian_is_central_differences(&e, &q, &c, &format!("configuration {k}"));
    }
}

#[test]
fn the_policy_is_the_minimiser_of_eq_4() {
    let (_vs, e) = network(2);
    for k in 0..4 {
        let (q, c) = (config(k), params(k, 64));
        let (phi, dphi) = features(&[q], Kind::Double);
        let (psi, j) = e.forward_with_jacobian(&phi, &c, &dphi);
        let dq = Vec::<f64>::try_from(policy(&psi, &j, R).flatten(0, -1)).unwrap();
        // Independently: J by central differences, the normal equations by a dense LU.
        let j = jacobian_fd(&e, &q, &c);
        let psi = DVector::from_vec(psi_at(&e, &q, &c));
        let m = DMatrix::identity(world::DOF, world::DOF) * R + j.transpose() * &j;
        let want = -m.lu().solve(&(j.transpose() * psi)).unwrap();
        let err = (DVector::from_vec(dq) - &want).amax() / want.amax();
        assert!(
            err < 1e-6,
            "configuration {k}: Δq differs from the dense argmin by {err:.2e} (relative)"
        );
    }
}

/// The minimiser of ½r‖d‖² + ½‖ψ + Jd‖² subject to side_i·d_i ≤ 0 for the joints with
/// `at_limit[i]` = side ≠ 0, by brute force: a dense LU solve (f64) with each subset of those
/// joints held at zero, the feasible solution of least cost.
fn constrained_argmin(psi: &Tensor, j: &Tensor, r: f64, at_limit: &[i8]) -> DVector<f64> {
    let (n_e, n) = (j.size()[1] as usize, j.size()[2] as usize);
    let jm = DMatrix::from_row_slice(n_e, n, &Vec::<f64>::try_from(j.flatten(0, -1)).unwrap());
    let psi = DVector::from_vec(Vec::<f64>::try_from(psi.flatten(0, -1)).unwrap());
    let cost =
        |d: &DVector<f64>| 0.5 * r * d.norm_squared() + 0.5 * (&psi + &jm * d).norm_squared();
    let limited: Vec<usize> = (0..n).filter(|&i| at_limit[i] != 0).collect();
    let mut best: Option<(f64, DVector<f64>)> = None;
    for mask in 0..(1u32 << limited.len()) {
        let mut m = DMatrix::identity(n, n) * r + jm.transpose() * &jm;
        let mut rhs = -(jm.transpose() * &psi);
        for (b, &h) in limited.iter().enumerate() {
            if mask & (1 << b) != 0 {
                m.row_mut(h).fill(0.0);
                m.column_mut(h).fill(0.0);
                m[(h, h)] = 1.0;
                rhs[h] = 0.0;
            }
        }
        let d = m.lu().solve(&rhs).unwrap();
        let feasible = limited
            .iter()
            .all(|&i| f64::from(at_limit[i]) * d[i] <= 1e-12);
        if feasible && best.as_ref().is_none_or(|(b, _)| cost(&d) < *b) {
            best = Some((cost(&d), d));
        }
    }
    best.expect("holding every limited joint is feasible").1
}

/// Claimed: with joints at their limits the step minimises eq. 4's quadratic within them:
/// `policy_within` equals [`constrained_argmin`] in eight configurations of a network with
/// six joints at a limit (four at the limit the free step moves them towards, two at the
/// other), in at least one of which a limit binds, and in a hand-made case whose free step
/// moves a joint that pushes out uphill, so that a joint must leave the active set again;
/// with no joint at a limit it is the free step.
#[test]
fn the_policy_within_the_limits_is_the_constrained_minimiser_of_eq_4() {
    use crate::energy::policy_within;
    let check = |psi: &Tensor, j: &Tensor, r: f64, at_limit: &[i8], what: &str| -> Vec<f64> {
        let got = policy_within(psi, j, r, &[at_limit.to_vec()]).flatten(0, -1);
        let got = DVector::from_vec(Vec::<f64>::try_from(got).unwrap());
        let want = constrained_argmin(psi, j, r, at_limit);
        let err = (&got - &want).amax() / want.amax();
        assert!(
            err < 1e-9,
            "{what}: Δq {got} differs from the constrained argmin {want} by {err:.2e}"
        );
        got.iter().copied().collect()
    };
    let (_vs, e) = network(2);
    let n = world::DOF;
    let mut binding = 0;
    for k in 0..8 {
        let (q, c) = (config(k), params(k, 64));
        let (phi, dphi) = features(&[q], Kind::Double);
        let (psi, j) = e.forward_with_jacobian(&phi, &c, &dphi);
        let free = Vec::<f64>::try_from(policy(&psi, &j, R).flatten(0, -1)).unwrap();
        let none =
            Vec::<f64>::try_from(policy_within(&psi, &j, R, &[vec![0; n]]).flatten(0, -1)).unwrap();
        assert_eq!(none, free, "configuration {k}: no joint at a limit");
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|a, b| free[*b].abs().total_cmp(&free[*a].abs()));
        let mut at_limit = vec![0i8; n];
        for (i, &jnt) in order[..6].iter().enumerate() {
            let towards = if free[jnt] > 0.0 { 1 } else { -1 };
            at_limit[jnt] = if i % 3 < 2 { towards } else { -towards };
        }
        let got = check(&psi, &j, R, &at_limit, &format!("configuration {k}"));
        if (0..n).any(|i| free[i] * f64::from(at_limit[i]) > 0.0 && got[i] == 0.0) {
            binding += 1;
        }
    }
    assert!(binding > 0, "no configuration had a binding limit");
    // Two coupled joints: the free step [−0.63, 0.20] pushes both out of the limits they sit
    // at, but with both held the quadratic falls as joint 1 moves inwards (∂/∂d₁ = 0.5 > 0 at
    // its upper limit): the answer holds joint 0 only, d = [0, −0.25].
    let j = Tensor::from_slice(&[1.3, 1.3, 0.5, -0.5]).reshape([1, 2, 2]);
    let psi = Tensor::from_slice(&[1.5 / 2.6, 0.5]).reshape([1, 2]);
    let got = check(&psi, &j, 0.1, &[-1, 1], "the coupled pair");
    assert!(got[0] == 0.0 && got[1] < -0.2, "the coupled pair: {got:?}");
}

#[test]
fn a_loss_on_the_policy_trains_the_weights_through_j() {
    let (vs, e) = network(3);
    let qs: Vec<_> = (0..3).map(config).collect();
    let c = Tensor::cat(&(0..3).map(|k| params(k, 64)).collect::<Vec<_>>(), 0);
    let (phi, dphi) = features(&qs, Kind::Double);
    let target = Tensor::full([3, world::DOF as i64], 0.01, (Kind::Double, Device::Cpu));
    let loss = |e: &Energy| {
        let (psi, j) = e.forward_with_jacobian(&phi, &c, &dphi);
        (policy(&psi, &j, R) - &target).square().sum(Kind::Double)
    };
    let l = loss(&e);
    l.backward();
    let vars = vs.variables();
    // A weight of the first layer (reaches Δq through ψ and through J) and of the output layer.
    for (name, idx) in [("psi.0.weight", [3i64, 5]), ("psi.4.weight", [7, 100])] {
        let w = &vars[name];
        let g = w.grad().double_value(&idx);
        const EPS: f64 = 1e-6;
        let at = |d: f64| {
            tch::no_grad(|| {
                let _ = w.get(idx[0]).get(idx[1]).f_add_(&Tensor::from(d)).unwrap();
            });
            let v = tch::no_grad(|| loss(&e).double_value(&[]));
            tch::no_grad(|| {
                let _ = w.get(idx[0]).get(idx[1]).f_sub_(&Tensor::from(d)).unwrap();
            });
            v
        };
        let fd = (at(EPS) - at(-EPS)) / (2.0 * EPS);
        let err = (g - fd).abs() / fd.abs().max(1e-12);
        assert!(
            err < 1e-5,
            "{name}{idx:?}: autograd {g:.6e}, central differences {fd:.6e}"
        );
    }
}

/// A small batch by hand: a feasible K = 2 skeleton with two trajectories (one of which never
/// reaches its second phase) and an infeasible K = 1 one; random images, SPD blocks.
fn synthetic_batch() -> dataset::Batch {
    use dataset::{BLOCK, CHANNELS, DOF};
    let side = 64usize;
    let mut b = dataset::Batch::default();
    let mut x = 0.37f64;
    let mut rnd = move || {
        x = (x * 7919.0 + 0.123).fract();
        x as f32
    };
    b.lengths = vec![2, 1];
    b.action_ids = vec![3, 4, 1];
    b.images = (0..3 * CHANNELS * side * side).map(|_| rnd()).collect();
    b.feasible = vec![1.0, 0.0];
    b.z_star = vec![0.6, 0.0];
    b.v1_star = vec![0.5, f32::INFINITY];
    b.geometry = (0..2 * dataset::SCENE_GEOMETRY)
        .map(|i| 0.1 * ((i * 7) % 11) as f32 - 0.5)
        .collect();
    b.trajectory_example = vec![0, 0];
    b.trajectory_steps = vec![5, 3];
    // The first completed its skeleton (two rest rows), the second did not (none).
    b.trajectory_completed = vec![true, false];
    b.phase = vec![0, 0, 0, 1, 1, 0, 0, 0];
    let n = b.phase.len();
    for t in 0..n {
        let q = config(t);
        b.q_prev.extend(q.iter().map(|v| *v as f32));
        b.dq.extend((0..DOF).map(|_| 0.02 * (rnd() - 0.5)));
        b.v.push(0.3 + 0.1 * rnd());
        b.control_weight.push(1.0);
        // A = MᵀM + I and B = g gᵀ: symmetric positive (semi)definite.
        let m: Vec<f32> = (0..BLOCK).map(|_| rnd() - 0.5).collect();
        let g: Vec<f32> = (0..DOF).map(|_| rnd() - 0.5).collect();
        for r in 0..DOF {
            for c in 0..DOF {
                let a: f32 = (0..DOF).map(|k| m[k * DOF + r] * m[k * DOF + c]).sum();
                b.hess_cost.push(a + if r == c { 1.0 } else { 0.0 });
                b.hess_h.push(g[r] * g[c]);
            }
        }
        b.flags.push(if t == 2 {
            dataset::flags::NOT_CONVERGED
        } else {
            0
        });
    }
    b
}

/// One part of the loss.
type Part = fn(&crate::model::Losses) -> &Tensor;

#[test]
fn every_loss_has_the_gradient_of_its_finite_differences() {
    use crate::model::{Inputs, LossConfig, Model, ModelConfig, Variant};
    let batch = synthetic_batch();
    // The paper's four variants, and `full` as the train stage's options build it: an
    // anchored ψ with a target gain whose target is fitted at the rest rows (idle arms at
    // p_k), Ω with coordinate channels, keypoints and the skip term.
    let mut cases: Vec<(ModelConfig, LossConfig)> = Variant::ALL
        .into_iter()
        .map(|v| (ModelConfig::new(v), LossConfig::default()))
        .collect();
    let mut options = ModelConfig::new(Variant::Full);
    options.energy.anchored = true;
    options.energy.target_gain = 3.0;
    options.reason.coords = true;
    options.reason.keypoints = true;
    options.reason.skip = true;
    options.reason.geometry = true;
    let with_options = LossConfig {
        w_target: 1.0,
        idle_start: true,
        w_scene: 0.7,
        ..LossConfig::default()
    };
    cases.push((options, with_options));
    // The same with the gain on all of φ's points, and on the hands' poses.
    let mut hand = options;
    hand.energy.gain_rows = GainRows::Hand;
    cases.push((hand, with_options));
    let mut pose = options;
    pose.energy.gain_rows = GainRows::Pose { lever: 0.4 };
    cases.push((pose, with_options));
    for (mc, lc) in cases {
        let variant = mc.variant;
        let has_scene = mc.reason.geometry;
        let mut m = Model::new(mc, Device::Cpu);
        m.vs.double();
        // Weights from this test's own generator, not libtorch's global one, which tests on
        // other threads draw from: with them, a central difference may straddle a ReLU's kink
        // on one run and not on the next. This also moves the adaptation's output layer off
        // its zero start, so that C's GRU has a gradient to check.
        redraw(&m.vs, 7);
        let x = Inputs::new(&batch, 64, &lc, Device::Cpu, Kind::Double);
        // The rest rows of the first trajectory's two completed phases are in the loss too.
        assert_eq!((x.transitions, x.rows), (8, 10));
        // A v** below the floor takes its whole trajectory (the second: rows 5..8) out of
        // L_Δq and L_v.
        let mut broken = batch.clone();
        broken.v[6] = -1.0;
        let xb = Inputs::new(&broken, 64, &lc, Device::Cpu, Kind::Double);
        assert_eq!((x.broken_trajectories, xb.broken_trajectories), (0, 1));
        let w = |x: &Inputs| Vec::<f64>::try_from(x.weight.narrow(0, 0, 8)).unwrap();
        let mut want = w(&x);
        assert!(want[5..].iter().any(|&v| v > 0.0));
        want[5..].fill(0.0);
        assert_eq!(w(&xb), want);
        let parts: [(&str, Part); 6] = [
            ("total", |l| &l.total),
            ("dq", |l| &l.dq),
            ("z", |l| &l.z),
            ("v", |l| &l.v),
            ("end", |l| &l.end),
            ("scene", |l| &l.scene),
        ];
        let vars = m.vs.variables();
        let mut names: Vec<&String> = vars
            .keys()
            .filter(|n| {
                [
                    "omega.cnn.0.weight",
                    "omega.gru.weight_hh_l0_reverse",
                    "omega.step.weight",
                    "omega.z_head.weight",
                    "omega.skip_head.weight",
                    "omega.geometry_head.weight",
                    "omega.v_head.bias",
                    "adapt.gru.weight_ih_l0",
                    "psi.2.weight",
                    "psi.target.weight",
                    "omega.cnn.2.weight",
                ]
                .contains(&n.as_str())
            })
            .collect();
        names.sort();
        assert!(
            names.len() >= 5,
            "{}: only {names:?} checked",
            variant.name()
        );
        for (part, of) in parts {
            if part == "scene" && !has_scene {
                // A constant 0 without the head: no graph to differentiate.
                continue;
            }
            for t in m.vs.trainable_variables() {
                let mut g = t.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            of(&m.losses(&x, &lc)).backward();
            for name in &names {
                let w = &vars[*name];
                let numel = w.numel() as i64;
                let flat = w.view([-1]);
                let i = (numel * 2) / 3;
                let g = w.grad().view([-1]).double_value(&[i]);
                const EPS: f64 = 1e-6;
                let at = |d: f64| {
                    tch::no_grad(|| {
                        let _ = flat.get(i).f_add_(&Tensor::from(d)).unwrap();
                    });
                    let v = tch::no_grad(|| of(&m.losses(&x, &lc)).double_value(&[]));
                    tch::no_grad(|| {
                        let _ = flat.get(i).f_sub_(&Tensor::from(d)).unwrap();
                    });
                    v
                };
                let fd = (at(EPS) - at(-EPS)) / (2.0 * EPS);
                let err = (g - fd).abs() / fd.abs().max(g.abs()).max(1e-8);
                assert!(
                    err < 1e-4 || (g - fd).abs() < 1e-9,
                    "{}: ∂L_{part}/∂{name}[{i}]: autograd {g:.6e}, central differences {fd:.6e}",
                    variant.name()
                );
            }
        }
    }
}

/// Claimed: Ω's scene loss is the mean over images of ‖g − g*‖² over the entries the image's
/// masks show, each image labelled with its own example's geometry: with the head's weights at
/// zero and its bias at the second example's geometry, only the first example's two images
/// miss, its grasp image by the difference of the two at the stick's centre and axis (and at
/// both ends where the grasp's image shows end 1), its touchStick(end 1) image at end 1 and
/// the goal.
#[test]
fn the_scene_loss_labels_each_image_with_its_examples_geometry() {
    use crate::model::{Inputs, LossConfig, Model, ModelConfig, Variant};
    let batch = synthetic_batch();
    let mut mc = ModelConfig::new(Variant::Full);
    mc.reason.geometry = true;
    let m = Model::new(mc, Device::Cpu);
    let g = dataset::SCENE_GEOMETRY;
    let vars = m.vs.variables();
    tch::no_grad(|| {
        let _ = vars["omega.geometry_head.weight"].shallow_clone().zero_();
        let bias = Tensor::from_slice(&batch.geometry[g..]);
        vars["omega.geometry_head.bias"]
            .shallow_clone()
            .copy_(&bias);
    });
    assert_eq!(
        batch.action_ids,
        [3, 4, 1],
        "grasp(R), touchStick(end 1); touch(R)"
    );
    let miss = |i: usize| f64::from(batch.geometry[g + i] - batch.geometry[i]).powi(2);
    // grasp: the stick's centre and axis (2..6), with end 1's mask also both ends (2..10);
    // touchStick(end 1): the goal and end 1.
    for (grasp_end1, grasp) in [(false, 2..6), (true, 2..10)] {
        let lc = LossConfig {
            grasp_end1,
            ..LossConfig::default()
        };
        let x = Inputs::new(&batch, 64, &lc, Device::Cpu, Kind::Float);
        let want: f64 =
            (grasp.map(miss).sum::<f64>() + [0, 1, 6, 7].map(miss).iter().sum::<f64>()) / 3.0;
        let got = tch::no_grad(|| m.losses(&x, &lc).scene.double_value(&[]));
        assert!(
            (got - want).abs() < 1e-6 * want,
            "grasp_end1 = {grasp_end1}: {got} against {want}"
        );
    }
    let lc = LossConfig::default();
    // Without the batch's geometry there is nothing to miss.
    let mut bare = batch.clone();
    bare.geometry.clear();
    let x = Inputs::new(&bare, 64, &lc, Device::Cpu, Kind::Float);
    assert!(x.geometry.is_none());
    assert_eq!(
        tch::no_grad(|| m.losses(&x, &lc).scene.double_value(&[])),
        0.0
    );
}

/// Claimed: [`crate::adam::Adam`] takes PyTorch's Adam steps (libtorch's `torch::optim::Adam`
/// through tch, the same defaults), and its state written out and read back into a fresh
/// optimiser continues the same trajectory of parameters bit for bit.
#[test]
fn adam_matches_libtorchs_and_resumes_from_its_state() {
    use tch::nn::OptimizerConfig;
    let make = || {
        let (vs, e) = network(11);
        (vs, e)
    };
    let q = config(2);
    let (phi, _) = features(std::slice::from_ref(&q), Kind::Double);
    let loss_of = |e: &Energy| e.forward(&phi, &params(1, 64)).square().sum(Kind::Double);
    let (vs_a, e_a) = make();
    let (vs_b, e_b) = make();
    // The same start by copy (the tests share libtorch's generator across threads).
    let same_start = |dst: &nn::VarStore| {
        tch::no_grad(|| {
            let va = vs_a.variables();
            for (name, mut p) in dst.variables() {
                p.copy_(&va[&name]);
            }
        })
    };
    same_start(&vs_b);
    let mut ours = crate::adam::Adam::new(&vs_a, 1e-2);
    let mut theirs = nn::Adam::default().build(&vs_b, 1e-2).unwrap();
    for _ in 0..5 {
        ours.backward_step(&loss_of(&e_a));
        theirs.backward_step(&loss_of(&e_b));
    }
    let vb = vs_b.variables();
    let mut worst = 0.0f64;
    for (name, a) in vs_a.variables() {
        let d = (&a - &vb[&name]).abs().max().double_value(&[]);
        worst = worst.max(d);
    }
    assert!(
        worst < 1e-12,
        "parameters differ from libtorch's Adam by {worst:e}"
    );

    // Resume: a second model continued from the first one's parameters and state.
    let state = ours.state();
    let (vs_c, e_c) = make();
    same_start(&vs_c);
    let mut resumed = crate::adam::Adam::new(&vs_c, 1e-2);
    let named: std::collections::BTreeMap<String, Tensor> =
        state.into_iter().map(|(n, t)| (n, t.copy())).collect();
    resumed.load_state(&named).unwrap();
    for _ in 0..3 {
        ours.backward_step(&loss_of(&e_a));
        resumed.backward_step(&loss_of(&e_c));
    }
    let vc = vs_c.variables();
    for (name, a) in vs_a.variables() {
        assert!(
            a.equal(&vc[&name]),
            "{name} differs after resuming from the state"
        );
    }
}

/// Claimed: the batched inference gives each skeleton and each episode what it gets alone —
/// Ω on two skeletons of different K in one call equals Ω on each, and Δq, E for three
/// episodes in one call equal three single calls (f64, to 1e-12).
#[test]
fn batched_inference_equals_one_at_a_time() {
    use crate::model::{Model, ModelConfig, Variant};
    use crate::predict::Predictor;
    tch::manual_seed(3);
    let mut model = Model::new(ModelConfig::new(Variant::Full), Device::Cpu);
    model.vs.double();
    let p = Predictor { model, r: R };
    let side = 64;
    let images = Tensor::rand([3, 3, side, side], (Kind::Double, Device::Cpu));
    let both = p.plan(&images, &[vec![3, 4], vec![1]]);
    let first = p.plan(&images.narrow(0, 0, 2), &[vec![3, 4]]);
    let second = p.plan(&images.narrow(0, 2, 1), &[vec![1]]);
    for (a, b) in [(&both[0], &first[0]), (&both[1], &second[0])] {
        let d = (&a.c_hat - &b.c_hat).abs().max().double_value(&[]);
        assert!(d < 1e-12, "ĉ differs by {d:e}");
        assert!((a.z - b.z).abs() < 1e-12);
        assert_eq!(a.v_bar.len(), b.v_bar.len());
        assert!(
            a.v_bar
                .iter()
                .zip(&b.v_bar)
                .all(|(x, y)| (x - y).abs() < 1e-12)
        );
    }
    let qs = [config(0), config(1), config(2)];
    let cs: Vec<Tensor> = (0..3)
        .map(|k| p.adapt(&both[0], &qs[..1 + k % 2]))
        .collect();
    let c = Tensor::stack(&cs, 0);
    let (dq, e) = p.step(&qs, &c);
    for i in 0..3 {
        let (dq1, e1) = p.step(&qs[i..=i], &cs[i].unsqueeze(0));
        let d = dq[i]
            .iter()
            .zip(&dq1[0])
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            d < 1e-12 && (e[i] - e1[0]).abs() < 1e-12,
            "episode {i}: Δq by {d:e}"
        );
    }
}

/// Claimed: every layer starts as PyTorch would start it — weights and biases uniform in
/// ±1/√fan_in (±1/√hidden for the GRUs), filling their bound (largest |w| above 0.9 of it),
/// except the adaptation network's output layer, which starts at zero.
#[test]
fn parameters_start_with_pytorchs_default_bounds() {
    use crate::model::{Model, ModelConfig, Variant};
    tch::manual_seed(1);
    let m = Model::new(ModelConfig::new(Variant::Full), Device::Cpu);
    let mut checked = 0;
    for (name, t) in m.vs.variables() {
        if name.starts_with("adapt.out") {
            assert_eq!(t.abs().max().double_value(&[]), 0.0, "{name}");
            continue;
        }
        let fan = if name.contains(".gru.") {
            if name.starts_with("omega") { 256 } else { 128 }
        } else {
            // A weight's fan-in is its size over its first dimension; a bias has its
            // weight's.
            let w = name.replace(".bias", ".weight");
            let size = m.vs.variables()[&w].size();
            size[1..].iter().product::<i64>()
        };
        let bound = 1.0 / (fan as f64).sqrt();
        let top = t.abs().max().double_value(&[]);
        assert!(
            top <= bound * (1.0 + 1e-6),
            "{name}: |w| up to {top}, bound {bound}"
        );
        if t.numel() >= 64 {
            assert!(
                top > 0.9 * bound,
                "{name}: |w| only up to {top}, bound {bound}"
            );
        }
        checked += 1;
    }
    assert!(checked > 20, "{checked} tensors checked");
}

/// Claimed: L_v's Huber loss is r² within δ, δ(2|r| − δ) beyond, continuous in value and
/// slope at |r| = δ, and the plain square for δ = ∞.
#[test]
fn huber_is_the_square_within_delta_and_linear_beyond() {
    let r = Tensor::from_slice(&[-3.0f64, -0.1, -0.05, 0.0, 0.02, 0.1, 0.1 + 1e-7, 2.5]);
    let got = Vec::<f64>::try_from(crate::model::huber(&r, 0.1)).unwrap();
    let want: Vec<f64> = Vec::<f64>::try_from(&r)
        .unwrap()
        .iter()
        .map(|&x: &f64| {
            if x.abs() <= 0.1 {
                x * x
            } else {
                0.1 * (2.0 * x.abs() - 0.1)
            }
        })
        .collect();
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-15, "huber {g} against {w}");
    }
    // Slope 2δ on both sides of the threshold.
    let slope = (want[6] - want[5]) / 1e-7;
    assert!((slope - 0.2).abs() < 1e-6, "slope at δ: {slope}");
    let sq = Vec::<f64>::try_from(crate::model::huber(&r, f64::INFINITY)).unwrap();
    let r2: Vec<f64> = Vec::<f64>::try_from(&r.square()).unwrap();
    assert_eq!(sq, r2);
}

/// Claimed: a phase moves its action's arm and the arm holding the stick (the last grasp
/// before it); with `idle_start` the target of an arm it does not move is that arm's half of
/// p_k (its features at the switch into the phase), and the moving arm's half, like every
/// target without it, is φ at the phase's end (the last step's q + Δq**).
#[test]
fn an_idle_arm_is_targeted_where_the_phase_found_it() {
    use crate::model::{Inputs, LossConfig, moving_arms};
    // touch(L) · touch(R) · grasp(L)-grasp(R)-touchStick(end1) · grasp(R)-touchStick(end2)
    assert_eq!(moving_arms(&[0], 0), [true, false]);
    assert_eq!(moving_arms(&[1], 0), [false, true]);
    assert_eq!(moving_arms(&[2, 3, 4], 0), [true, false]);
    assert_eq!(
        moving_arms(&[2, 3, 4], 1),
        [true, true],
        "a handover moves both"
    );
    assert_eq!(moving_arms(&[2, 3, 4], 2), [false, true]);
    assert_eq!(moving_arms(&[3, 5], 1), [false, true]);

    let batch = synthetic_batch();
    let end = |lc: &LossConfig| {
        let x = Inputs::new(&batch, 64, lc, Device::Cpu, Kind::Double);
        (to_matrix(&x.end_target), to_matrix(&x.p))
    };
    let (plain, p) = end(&LossConfig::default());
    let (idle, _) = end(&LossConfig {
        idle_start: true,
        ..LossConfig::default()
    });
    // The first trajectory (steps 0..5, phases 0 0 0 1 1) completed grasp(R) at step 2 and
    // touchStick(end1) at step 4; both phases move the right arm only.
    assert_eq!((plain.nrows(), plain.ncols()), (2, 18));
    let q_end = |t: usize| -> [f64; world::DOF] {
        std::array::from_fn(|j| {
            f64::from(batch.q_prev[t * world::DOF + j]) + f64::from(batch.dq[t * world::DOF + j])
        })
    };
    for (row, t) in [(0, 2), (1, 4)] {
        let (f, _) = crate::energy::features_row_major(&q_end(t));
        for i in 0..18 {
            assert!(
                (plain[(row, i)] - f[i]).abs() < 1e-6,
                "row {row}, feature {i}"
            );
            let want = if i < 9 { p[(row, i)] } else { f[i] };
            assert!(
                (idle[(row, i)] - want).abs() < 1e-6,
                "idle row {row}, feature {i}"
            );
        }
        assert!(
            (0..9).any(|i| (p[(row, i)] - f[i]).abs() > 1e-3),
            "the left arm moved in the data, so the two targets differ"
        );
    }
}

/// Claimed: with `EnergyConfig::points` each hand of φ*(c) is the linear head's plus a shift
/// in the table plane, Σ_j α_j(c)·P_j over the points c ends in, the same for the hand's three
/// points: with α set to t·end 1 + (1 − t)·end 2 for the left hand and the right TCP at the
/// switch for the right one, φ* is exactly that, and moving every point moves both hands by
/// as much. The points' weights start at zero (φ* is the plain head's), and J is still that
/// of ψ∘φ with the wider c.
#[test]
fn a_targets_hands_follow_the_scenes_points() {
    use crate::energy::SCENE_POINTS;
    let cfg = EnergyConfig {
        anchored: true,
        target_gain: 1.0,
        points: true,
        ..EnergyConfig::default()
    };
    let (vs, e) = network_with(6, cfg);
    assert_eq!(cfg.c_width(), cfg.n_c + 2 * SCENE_POINTS);
    let n_c = cfg.n_c;
    // goal, centre, end 1, end 2, left TCP, right TCP (x, y).
    let points = [
        0.6, -0.2, 0.45, 0.1, 0.62, 0.25, 0.28, -0.05, 0.3, 0.2, 0.31, -0.22,
    ];
    let with = |pts: &[f64]| {
        Tensor::cat(
            &[params(1, n_c), Tensor::from_slice(pts).reshape([1, 12])],
            1,
        )
    };
    let c = with(&points);
    let plain = Tensor::cat(
        &[
            params(1, n_c),
            Tensor::zeros([1, 12], (Kind::Double, Device::Cpu)),
        ],
        1,
    );
    let fresh = e.target(&c).unwrap();
    let d = (&fresh - e.target(&plain).unwrap())
        .abs()
        .max()
        .double_value(&[]);
    assert_eq!(d, 0.0, "fresh point weights moved φ* by {d:e}");
    let t = 0.3;
    let mut alpha = [0.0f64; 12];
    alpha[2] = t; // left hand: end 1
    alpha[3] = 1.0 - t; // end 2
    alpha[SCENE_POINTS as usize + 5] = 1.0; // right hand: its TCP at the switch
    tch::no_grad(|| {
        let vars = vs.variables();
        let _ = vars["psi.points.weight"].shallow_clone().zero_();
        vars["psi.points.bias"]
            .shallow_clone()
            .copy_(&Tensor::from_slice(&alpha));
    });
    let shifted = |pts: &[f64]| {
        Vec::<f64>::try_from((e.target(&with(pts)).unwrap() - &fresh).flatten(0, -1)).unwrap()
    };
    let got = shifted(&points);
    let left = [
        t * points[4] + (1.0 - t) * points[6],
        t * points[5] + (1.0 - t) * points[7],
    ];
    let right = [points[10], points[11]];
    for (i, g) in got.iter().enumerate() {
        let (hand, coord) = (i / 9, i % 3);
        let want = match coord {
            2 => 0.0,
            _ if hand == 0 => left[coord],
            _ => right[coord],
        };
        assert!(
            (g - want).abs() < 1e-12,
            "φ*[{i}] shifted by {g}, not {want}"
        );
    }
    let moved: Vec<f64> = points
        .iter()
        .enumerate()
        .map(|(i, p)| p + if i % 2 == 0 { 0.07 } else { -0.04 })
        .collect();
    for (i, (a, b)) in shifted(&moved).iter().zip(&got).enumerate() {
        let want = [0.07, -0.04, 0.0][i % 3];
        assert!(
            (a - b - want).abs() < 1e-12,
            "φ*[{i}] moved by {} with the scene, not {want}",
            a - b
        );
    }
    for k in 0..2 {
        assert_jacobian_is_central_differences(
            &e,
            &config(k),
            &c,
            &format!("points, configuration {k}"),
        );
    }
}

/// Claimed: with [`EnergyConfig::action`], φ*'s head reads the one-hot that c ends in: with
/// its weights zero but on action a's column, φ* is the bias plus that column for a phase of
/// a and the bias for another action; J still equals central differences.
#[test]
fn a_targets_head_reads_the_phases_action() {
    use crate::energy::ACTIONS;
    let cfg = EnergyConfig {
        anchored: true,
        target_gain: 1.0,
        action: true,
        ..EnergyConfig::default()
    };
    let (vs, e) = network_with(10, cfg);
    assert_eq!(cfg.c_width(), cfg.n_c + ACTIONS);
    let vars = vs.variables();
    let (w, bias) = (&vars["psi.target.weight"], &vars["psi.target.bias"]);
    assert_eq!(w.size(), [18, cfg.n_c + ACTIONS]);
    let column: Vec<f64> = (0..18).map(|i| 0.01 * i as f64 - 0.05).collect();
    tch::no_grad(|| {
        let _ = w.shallow_clone().zero_();
        w.narrow(1, cfg.n_c + 2, 1)
            .copy_(&Tensor::from_slice(&column).reshape([18, 1]));
    });
    let b = Vec::<f64>::try_from(bias).unwrap();
    let with = |action: usize| {
        let mut onehot = [0.0f64; ACTIONS as usize];
        onehot[action] = 1.0;
        Tensor::cat(
            &[
                params(3, cfg.n_c),
                Tensor::from_slice(&onehot).reshape([1, ACTIONS]),
            ],
            1,
        )
    };
    for action in [2usize, 4] {
        let t = Vec::<f64>::try_from(e.target(&with(action)).unwrap().flatten(0, -1)).unwrap();
        for i in 0..18 {
            let want = b[i] + if action == 2 { column[i] } else { 0.0 };
            assert!(
                (t[i] - want).abs() < 1e-12,
                "action {action}: φ*[{i}] is {}, not {want}",
                t[i]
            );
        }
    }
    for k in 0..2 {
        assert_jacobian_is_central_differences(
            &e,
            &config(k),
            &with(2),
            &format!("action, configuration {k}"),
        );
    }
}

/// Claimed: an affine target ([`EnergyConfig::affine`]) puts each hand's TCP in the plane at
/// its own TCP at the switch plus β·(P_j − P_own): with fresh weights at the hand's own TCP,
/// with β = (t on end 1, 1 − t on end 2) at t·end 1 + (1 − t)·end 2 and with β = 1 on the
/// goal at the goal, whatever the linear head says about the plane; the head's heights and
/// the hand's shape (each point's offset from its TCP) are kept; J equals central differences.
#[test]
fn an_affine_targets_hands_are_combinations_of_the_scenes_points() {
    use crate::energy::SCENE_POINTS;
    let cfg = EnergyConfig {
        anchored: true,
        target_gain: 1.0,
        points: true,
        affine: true,
        ..EnergyConfig::default()
    };
    let (vs, e) = network_with(9, cfg);
    let n_c = cfg.n_c;
    // goal, centre, end 1, end 2, left TCP, right TCP (x, y).
    let points = [
        0.6, -0.2, 0.45, 0.1, 0.62, 0.25, 0.28, -0.05, 0.3, 0.2, 0.31, -0.22,
    ];
    let own = params(2, n_c);
    let c = Tensor::cat(
        &[
            own.shallow_clone(),
            Tensor::from_slice(&points).reshape([1, 12]),
        ],
        1,
    );
    let vars = vs.variables();
    let head = || {
        Vec::<f64>::try_from(
            (own.matmul(&vars["psi.target.weight"].tr()) + &vars["psi.target.bias"]).flatten(0, -1),
        )
        .unwrap()
    };
    let target = || Vec::<f64>::try_from(e.target(&c).unwrap().flatten(0, -1)).unwrap();
    // Each hand's TCP (x, y) at `tcp`, the rest as the head's: z as it is, the other two
    // points at the head's offsets from its TCP.
    let check = |tcp: [[f64; 2]; 2], what: &str| {
        let (h, t) = (head(), target());
        for (i, got) in t.iter().enumerate() {
            let (hand, point, coord) = (i / 9, (i % 9) / 3, i % 3);
            let want = if coord == 2 {
                h[i]
            } else {
                tcp[hand][coord] + h[i] - h[9 * hand + coord]
            };
            assert!(
                (got - want).abs() < 1e-12,
                "{what}: φ*[{i}] (hand {hand}, point {point}) is {got}, not {want}"
            );
        }
    };
    check(
        [[points[8], points[9]], [points[10], points[11]]],
        "fresh weights",
    );
    let t = 0.3;
    let mut beta = [0.0f64; 12];
    beta[2] = t; // left hand: end 1
    beta[3] = 1.0 - t; // end 2
    beta[SCENE_POINTS as usize] = 1.0; // right hand: the goal
    tch::no_grad(|| {
        let _ = vars["psi.affine.weight"].shallow_clone().zero_();
        vars["psi.affine.bias"]
            .shallow_clone()
            .copy_(&Tensor::from_slice(&beta));
    });
    let on_axis = [
        [
            t * points[4] + (1.0 - t) * points[6],
            t * points[5] + (1.0 - t) * points[7],
        ],
        [points[0], points[1]],
    ];
    check(on_axis, "β on the ends and the goal");
    // The head's plane position does not reach the TCPs; its heights do.
    tch::no_grad(|| {
        let bias = &vars["psi.target.bias"];
        for i in [0, 1, 2, 9, 10] {
            let _ = bias.get(i).f_add_(&Tensor::from(0.2)).unwrap();
        }
    });
    check(on_axis, "the head's bias moved");
    for k in 0..2 {
        assert_jacobian_is_central_differences(
            &e,
            &config(k),
            &c,
            &format!("affine points, configuration {k}"),
        );
    }
}

/// Claimed: a skeleton's scene points are, per entry, the mean of the geometry head's readings
/// over its images whose masks show that entry (`dataset::geometry_mask`), 0 where none does,
/// on every one of its images' rows;
/// and the c that training computes for a trajectory's phase (`Model::parameters`, from the
/// batch's switches) is the c that inference computes from the same images and the switch
/// configurations (`Predictor::plan` and `adapt`), points and the phase's action included
/// (f64, to 1e-6: the batch holds p_k = φ(q) in f32); with `EnergyConfig::holder`, the
/// one-hot of the action and the hand holding the stick; with `EnergyConfig::rigid_lever`,
/// the next phase's action.
#[test]
fn the_scene_points_are_the_images_readings_and_reach_c_alike_in_training_and_inference() {
    scene_points_reach_c_alike(false, false, 0);
    scene_points_reach_c_alike(true, false, 0);
    scene_points_reach_c_alike(true, true, 0);
    scene_points_reach_c_alike(true, true, 1);
    scene_points_reach_c_alike(true, true, 2);
}

/// With `rigid`, c also holds φ at the switch and its stick points are carried
/// (`EnergyConfig::rigid_touch`); with `ahead` 1, the next phase's action before the phase's
/// one-hot (`EnergyConfig::rigid_lever`), with 2 the one after it too
/// (`EnergyConfig::rigid_lever_ahead`).
fn scene_points_reach_c_alike(holder: bool, rigid: bool, ahead: i64) {
    use crate::model::{Inputs, LossConfig, Model, ModelConfig, Variant};
    use crate::predict::Predictor;
    use schemas::skeletons::ActionId;
    let batch = synthetic_batch();
    let mut mc = ModelConfig::new(Variant::Full);
    mc.reason.geometry = true;
    mc.reason.points = true;
    mc.energy.anchored = true;
    mc.energy.points = true;
    mc.energy.action = true;
    mc.energy.holder = holder;
    mc.energy.rigid_touch = rigid;
    mc.energy.rigid_lever = ahead > 0;
    mc.energy.rigid_lever_ahead = ahead > 1;
    tch::manual_seed(8);
    let mut model = Model::new(mc, Device::Cpu);
    model.vs.double();
    let lc = LossConfig::default();
    let x = Inputs::new(&batch, 64, &lc, Device::Cpu, Kind::Double);
    let (om, c) = tch::no_grad(|| model.parameters(&x));
    // c ends in the phase's one-hot: trajectory 0's phases are grasp(R) (3) and
    // touchStick(end 1) (4), the second with the stick in the right hand (4 + 2·6 = 16).
    let width = mc.energy.phase_symbols();
    assert_eq!(width, if holder { 18 } else { 6 });
    let tail = |row: i64| {
        let t = Vec::<f64>::try_from(c.get(row).narrow(0, mc.energy.c_width() - width, width));
        let t = t.unwrap();
        assert_eq!(t.iter().sum::<f64>(), 1.0, "row {row}: {t:?}");
        t.iter().position(|&v| v == 1.0).unwrap()
    };
    assert_eq!(tail(0), 3);
    assert_eq!(tail(1), if holder { 16 } else { 4 });
    // The next phases': touchStick(end 1) after the grasp, none (6) after the touch, and
    // none after either two phases on.
    assert_eq!(mc.energy.next_blocks(), ahead);
    for (block, want) in [(4, 6), (6, 6)].iter().take(ahead as usize).enumerate() {
        let next = |row: i64| {
            let at =
                mc.energy.c_width() - width - crate::energy::NEXT_WIDTH * (ahead - block as i64);
            let t = Vec::<f64>::try_from(c.get(row).narrow(0, at, crate::energy::NEXT_WIDTH));
            let t = t.unwrap();
            assert_eq!(t.iter().sum::<f64>(), 1.0, "row {row}: {t:?}");
            t.iter().position(|&v| v == 1.0).unwrap()
        };
        assert_eq!((next(0), next(1)), *want, "block {block}");
    }
    let g = dataset::SCENE_GEOMETRY;
    let geometry = Vec::<f64>::try_from(om.geometry.as_ref().unwrap().flatten(0, -1)).unwrap();
    let points = Vec::<f64>::try_from(om.points.as_ref().unwrap().flatten(0, -1)).unwrap();
    let entries = [0usize, 1, 2, 3, 6, 7, 8, 9];
    let mut image = 0usize;
    for (ex, &k) in batch.lengths.iter().enumerate() {
        for (slot, &entry) in entries.iter().enumerate() {
            let (mut sum, mut n) = (0.0, 0.0);
            for i in image..image + k as usize {
                let a = ActionId::from_id(batch.action_ids[i] as u32).unwrap();
                if dataset::geometry_mask(a, true)[entry] {
                    sum += geometry[i * g + entry];
                    n += 1.0;
                }
            }
            let want = if n > 0.0 { sum / n } else { 0.0 };
            for i in image..image + k as usize {
                let got = points[i * 8 + slot];
                assert!(
                    (got - want).abs() < 1e-12,
                    "example {ex}, image {i}, entry {entry}: {got} against {want}"
                );
            }
        }
        image += k as usize;
    }
    // Example 0 (grasp(R), touchStick(end 1)): end 1 is read by both images, so its points
    // average two readings that differ.
    assert!((geometry[6] - geometry[g + 6]).abs() > 1e-6);
    assert_eq!(c.size()[1], mc.energy.c_width());
    let p = Predictor { model, r: R };
    let plans = p.plan(&x.images.narrow(0, 0, 2), &[vec![3, 4]]);
    // Trajectory 0 switches into phase 1 after its step 2 (the batch's phases 0, 0, 0, 1, 1).
    let q = |t: usize| -> [f64; world::DOF] {
        std::array::from_fn(|j| {
            f64::from(batch.q_prev[t * world::DOF + j]) + f64::from(batch.dq[t * world::DOF + j])
        })
    };
    let switches = [world::q_home(), q(2)];
    for phase in 0..2 {
        let want = c.get(phase as i64);
        let got = p.adapt(&plans[0], &switches[..=phase]);
        let d = (&got - &want).abs().max().double_value(&[]);
        assert!(
            d < 1e-6,
            "phase {phase}: inference's c differs from training's by {d:e}"
        );
    }
}

/// An anchored ψ whose target is an affine combination of the scene's points with heads that
/// read the phase's one-hot (of the action, and the stick's holder with `holder`): what the
/// target fit sets.
fn affine_action_target(holder: bool) -> EnergyConfig {
    EnergyConfig {
        anchored: true,
        target_gain: 1.0,
        points: true,
        affine: true,
        action: true,
        holder,
        ..EnergyConfig::default()
    }
}

/// Claimed: the least-squares fit of φ*'s heads ([`crate::target_fit`]) recovers an affine
/// target whose heads are constant per action: planted heads (c-dependent weights at zero)
/// give the phase ends; a fresh network fitted to them in two batches, with uneven weights,
/// gives the same φ* on every row to 1 mm (the ridge's bias: points half a metre apart
/// against its 1 cm), for every action it saw.
#[test]
fn a_fitted_target_recovers_planted_affine_weights_per_action() {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    let cfg = affine_action_target(false);
    let n_c = cfg.n_c;
    let (vs, planted) = network_with(4, cfg);
    redraw(&vs, 11);
    // Larger weights than the draw's ±1/√fan_in, so that hands move by tens of centimetres.
    tch::no_grad(|| {
        for name in ["psi.target.weight", "psi.affine.weight"] {
            let w = &vs.variables()[name];
            let _ = w.narrow(1, 0, n_c).zero_();
            let _ = w.narrow(1, n_c, ACTIONS).g_mul_scalar_(8.0);
        }
    });
    let actions = [0i64, 2, 3, 4];
    let per = 30;
    let mut rng = world::rng::SplitMix64::new(5);
    let mut rows = Vec::new();
    let mut ids = Vec::new();
    for &a in &actions {
        for _ in 0..per {
            let mut row: Vec<f64> = (0..n_c).map(|_| 2.0 * rng.uniform() - 1.0).collect();
            row.extend((0..2 * SCENE_POINTS).map(|_| rng.uniform() - 0.5));
            row.extend((0..ACTIONS).map(|j| if j == a { 1.0 } else { 0.0 }));
            rows.push(row);
            ids.push(a);
        }
    }
    let n = rows.len() as i64;
    let c = Tensor::from_slice(&rows.concat()).reshape([n, cfg.c_width()]);
    let ids = Tensor::from_slice(&ids);
    let want = tch::no_grad(|| planted.target(&c).unwrap());
    let w = Tensor::from_slice(&(0..n).map(|_| 0.2 + rng.uniform()).collect::<Vec<_>>());

    let (_, fresh) = network_with(6, cfg);
    let before = tch::no_grad(|| {
        (fresh.target(&c).unwrap() - &want)
            .abs()
            .max()
            .double_value(&[])
    });
    assert!(
        before > 0.05,
        "the fresh target is already {before} from the planted one"
    );
    let mut fit = crate::target_fit::TargetFit::default();
    let half = n / 2;
    for (at, len) in [(0, half), (half, n - half)] {
        fresh.accumulate_target_fit(
            &mut fit,
            &c.narrow(0, at, len),
            &want.narrow(0, at, len),
            &w.narrow(0, at, len),
            &ids.narrow(0, at, len),
        );
    }
    assert_eq!(fresh.set_target_heads(&fit), actions.len());
    let got = tch::no_grad(|| fresh.target(&c).unwrap());
    let diff = (&got - &want).abs().max().double_value(&[]);
    eprintln!("the fitted target is up to {diff:.2e} m from the planted one");
    assert!(
        diff < 1e-3,
        "the fitted target is up to {diff} m from the planted one (fresh: {before})"
    );
}

/// Claimed: a phase's symbol with the holder ([`crate::model::phase_symbol`]) is its action
/// plus six times the hand that the skeleton's last grasp before it closed (1 left, 2
/// right), and the action alone without the holder or before any grasp.
#[test]
fn a_phases_symbol_says_which_hand_holds_the_stick() {
    use crate::model::phase_symbol;
    let symbols = |a: &[i64], holder| {
        (0..a.len())
            .map(|k| phase_symbol(a, k, holder))
            .collect::<Vec<_>>()
    };
    // grasp(L)-grasp(R)-touchStick(end1): the handover's grasp with the stick in the left
    // hand, the touch with it in the right.
    assert_eq!(symbols(&[2, 3, 4], true), [2, 3 + 6, 4 + 12]);
    assert_eq!(symbols(&[3, 2, 5], true), [3, 2 + 12, 5 + 6]);
    assert_eq!(symbols(&[2, 5], true), [2, 5 + 6]);
    assert_eq!(symbols(&[1], true), [1]);
    assert_eq!(symbols(&[2, 3, 4], false), [2, 3, 4]);
}

/// Claimed: with [`crate::target_fit::TargetFit::across`], a first grasp's fitted target lies
/// on the stick as c's points hold it wherever along it the phases ended (to 1 mm), where the
/// fit to every residual trades the along-stick error for one across it (more than 1 cm off
/// the stick for some phase here); the other hand, which stays where it was, stays in both.
#[test]
fn a_first_grasps_fit_across_the_stick_keeps_its_target_on_it() {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    let cfg = affine_action_target(true);
    let (n_c, symbols) = (cfg.n_c, cfg.phase_symbols());
    let mut rng = world::rng::SplitMix64::new(9);
    let n = 80;
    let (mut rows, mut want) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let mut row: Vec<f64> = (0..n_c).map(|_| 2.0 * rng.uniform() - 1.0).collect();
        // goal, centre, end 1, end 2, left TCP, right TCP: the stick anywhere within ±0.4 m.
        let pts: Vec<[f64; 2]> = (0..SCENE_POINTS)
            .map(|_| [0.8 * rng.uniform() - 0.4, 0.8 * rng.uniform() - 0.4])
            .collect();
        let centre = [(pts[2][0] + pts[3][0]) / 2.0, (pts[2][1] + pts[3][1]) / 2.0];
        let pts: Vec<[f64; 2]> = pts
            .iter()
            .enumerate()
            .map(|(j, p)| if j == 1 { centre } else { *p })
            .collect();
        row.extend(pts.iter().flatten());
        row.extend((0..symbols).map(|j| if j == 2 { 1.0 } else { 0.0 }));
        rows.push(row);
        // The left hand grasps somewhere along the stick; the right one stays.
        let t = 0.2 + 0.6 * rng.uniform();
        let mut phi = vec![0.05; 18];
        for k in 0..2 {
            phi[k] = pts[3][k] + t * (pts[2][k] - pts[3][k]);
            phi[9 + k] = pts[5][k];
        }
        want.extend(phi);
    }
    let c = Tensor::from_slice(&rows.concat()).reshape([n, cfg.c_width()]);
    let want = Tensor::from_slice(&want).reshape([n, 18]);
    let w = Tensor::ones([n], (Kind::Double, Device::Cpu));
    let ids = Tensor::from_slice(&vec![2i64; n as usize]);
    assert!(ACTIONS == 6 && symbols == 18);
    let fitted = |across: bool| {
        let (_, e) = network_with(12, cfg);
        let mut fit = crate::target_fit::TargetFit::new(across);
        e.accumulate_target_fit(&mut fit, &c, &want, &w, &ids);
        assert_eq!(e.set_target_heads(&fit), 1);
        let t = tch::no_grad(|| e.target(&c).unwrap());
        let (t, c) = (
            Vec::<f64>::try_from(t.flatten(0, -1)).unwrap(),
            Vec::<f64>::try_from(c.flatten(0, -1)).unwrap(),
        );
        let width = cfg.c_width() as usize;
        let (mut off_stick, mut off_stay) = (0.0f64, 0.0f64);
        for i in 0..n as usize {
            let p = |j: usize| {
                nalgebra::Vector2::new(
                    c[i * width + n_c as usize + 2 * j],
                    c[i * width + n_c as usize + 2 * j + 1],
                )
            };
            let (e1, e2) = (p(2), p(3));
            let tcp = nalgebra::Vector2::new(t[i * 18], t[i * 18 + 1]);
            let u = (e1 - e2).normalize();
            let r = tcp - e2;
            off_stick = off_stick.max((r - u * r.dot(&u)).norm());
            off_stay =
                off_stay.max((nalgebra::Vector2::new(t[i * 18 + 9], t[i * 18 + 10]) - p(5)).norm());
        }
        (off_stick, off_stay)
    };
    let (across, stay) = fitted(true);
    let (every, stay_every) = fitted(false);
    eprintln!("off the stick: {across:.2e} m across, {every:.3} m fitted to every residual");
    assert!(
        across < 1e-3,
        "the first grasp's target is up to {across} m off the stick"
    );
    assert!(
        every > 0.01,
        "fitted to every residual, the target is only {every} m off the stick"
    );
    assert!(
        stay < 1e-3 && stay_every < 1e-3,
        "the right hand moved {stay} / {stay_every} m"
    );
}

/// Claimed: with `hold_heights` the target is the same as without, and a loss on it moves
/// none of the target head's height rows (their gradient is zero) while its other rows get
/// one; without it the height rows get one too.
#[test]
fn held_heights_take_no_gradient() {
    let mut cfg = EnergyConfig {
        anchored: true,
        target_gain: 1.0,
        action: true,
        ..EnergyConfig::default()
    };
    let c = Tensor::randn([4, cfg.c_width()], (Kind::Double, Device::Cpu));
    let grads = |cfg: EnergyConfig| {
        // Drawn by `redraw`: the two networks must be the same, whatever other tests draw
        // from libtorch's global generator meanwhile.
        let (vs, e) = network_with(13, cfg);
        redraw(&vs, 13);
        let t = e.target(&c).unwrap();
        t.square().sum(Kind::Double).backward();
        let g = vs.variables()["psi.target.weight"].grad();
        let rows: Vec<f64> = (0..18)
            .map(|i| g.get(i).abs().max().double_value(&[]))
            .collect();
        (
            Vec::<f64>::try_from(t.detach().flatten(0, -1)).unwrap(),
            rows,
        )
    };
    let (free, free_rows) = grads(cfg);
    cfg.hold_heights = true;
    let (held, held_rows) = grads(cfg);
    assert_eq!(free, held, "holding the heights changed the target");
    for i in 0..18 {
        let (f, h) = (free_rows[i], held_rows[i]);
        assert!(f > 1e-6, "row {i}: no gradient without the hold");
        if i % 3 == 2 {
            assert_eq!(h, 0.0, "height row {i} got a gradient of {h}");
        } else {
            assert!((h - f).abs() < 1e-12, "row {i}: {h} held against {f} free");
        }
    }
}

/// φ*(c) of `e` (flattened) and the gradient of Σφ*² w.r.t. the target head's bias, the
/// gradients of `vs` zeroed after.
fn target_and_bias_grad(vs: &nn::VarStore, e: &Energy, c: &Tensor) -> (Vec<f64>, Vec<f64>) {
    let t = e.target(c).unwrap();
    t.square().sum(Kind::Double).backward();
    let g = vs.variables()["psi.target.bias"].grad();
    let out = (
        Vec::<f64>::try_from(t.detach().flatten(0, -1)).unwrap(),
        Vec::<f64>::try_from(g.flatten(0, -1)).unwrap(),
    );
    for (_, v) in vs.variables() {
        if v.grad().defined() {
            let _ = v.grad().zero_();
        }
    }
    out
}

/// Claimed: with `rigid_touch` a touch with the held stick takes, for the holding hand,
/// `rigid::touch_target` of c's goal, end, and φ at the switch, and that hand's rows get no
/// gradient; its other hand, and every row of another phase symbol (a touch with the stick
/// still on the table, a handover), keep the heads' target and its gradient. With
/// `rigid_handover` as well, the handover's grasping hand takes `rigid::handover_target` of
/// the holder's switch pose, the holder's heads' target and c's ends, and nothing else changes.
#[test]
fn a_touch_with_the_held_stick_takes_the_rigid_target_for_its_holder() {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    use schemas::skeletons::ActionId;
    let mut cfg = affine_action_target(true);
    cfg.rigid_touch = true;
    let (vs, e) = network_with(17, cfg);
    redraw(&vs, 3);
    let n_c = cfg.n_c as usize;
    // Rows: touchStick(end 2) held by the right hand, touchStick(end 1) held by the left,
    // touchStick(end 1) with nobody holding, grasp(R) with the left holding (a handover).
    let symbols = [
        ActionId::TouchStickEnd2.id() as i64 + 2 * ACTIONS,
        ActionId::TouchStickEnd1.id() as i64 + ACTIONS,
        ActionId::TouchStickEnd1.id() as i64,
        ActionId::GraspR.id() as i64 + ACTIONS,
    ];
    let mut rng = world::rng::SplitMix64::new(9);
    let home = world::features::phi(&world::kinematics::fk(&world::q_home())).0;
    let mut rows = Vec::new();
    for &s in &symbols {
        let mut row: Vec<f64> = (0..n_c).map(|_| 2.0 * rng.uniform() - 1.0).collect();
        row.extend((0..2 * SCENE_POINTS).map(|_| rng.uniform() - 0.5));
        row.extend(home.iter().map(|v| v + 0.05 * (rng.uniform() - 0.5)));
        // The carried stick's ends in 3-D.
        row.extend((0..6).map(|_| rng.uniform() - 0.5));
        row.extend((0..3 * ACTIONS).map(|j| if j == s { 1.0 } else { 0.0 }));
        rows.extend(row);
    }
    let c = Tensor::from_slice(&rows).reshape([4, cfg.c_width()]);
    // The same rows without φ at the switch and the ends, as c is without `rigid_touch`.
    let at_switch = n_c as i64 + 2 * SCENE_POINTS;
    let c_plain = Tensor::cat(
        &[
            c.narrow(1, 0, at_switch),
            c.narrow(1, at_switch + crate::energy::RIGID_WIDTH, 3 * ACTIONS),
        ],
        1,
    );
    let target =
        |e: &Energy| target_and_bias_grad(&vs, e, if e.cfg.rigid_touch { &c } else { &c_plain });
    let (rigid, _) = target(&e);
    let mut plain_cfg = e;
    plain_cfg.cfg.rigid_touch = false;
    let (plain, _) = target(&plain_cfg);
    let width = cfg.c_width() as usize;
    let at = |r: usize, j: usize| rows[r * width + j];
    // Row r's carried end e (0: end 1) in 3-D.
    let end3 = |r: usize, e: usize| -> [f64; 3] {
        std::array::from_fn(|i| rows[r * width + n_c + 2 * SCENE_POINTS as usize + 18 + 3 * e + i])
    };
    for (r, holder, end) in [
        (0usize, Some(1usize), 1usize),
        (1, Some(0), 0),
        (2, None, 0),
        (3, None, 0),
    ] {
        for hand in 0..2 {
            let got = &rigid[r * 18 + 9 * hand..][..9];
            let want: Vec<f64> = if holder == Some(hand) {
                let sw = n_c + 2 * SCENE_POINTS as usize + 9 * hand;
                let p = n_c;
                crate::rigid::touch_target(
                    &rows[r * width + sw..][..9],
                    hand,
                    end3(r, end),
                    [at(r, p), at(r, p + 1), world::scene::GOAL_HEIGHT_M],
                    crate::rigid::TOUCH_TURN_LEVER_M,
                )
                .to_vec()
            } else {
                plain[r * 18 + 9 * hand..][..9].to_vec()
            };
            for i in 0..9 {
                assert!(
                    (got[i] - want[i]).abs() < 1e-12,
                    "row {r}, hand {hand}, entry {i}: {} against {}",
                    got[i],
                    want[i]
                );
            }
        }
    }
    // The base head's bias on the left TCP's height (entry 2: the affine shift is in the
    // plane) gets the gradient of Σt² from the rows that still read it, 2·Σ t[r, 2] over rows
    // 0, 2 and 3, and none from row 1, whose left hand is rigid.
    plain_cfg.cfg.rigid_touch = true;
    let (_, g) = target(&plain_cfg);
    let want: f64 = [0usize, 2, 3]
        .iter()
        .map(|&r| 2.0 * rigid[r * 18 + 2])
        .sum();
    let share = 2.0 * plain[18 + 2];
    assert!(
        (g[2] - want).abs() < 1e-9 && share.abs() > 1e-3,
        "bias gradient {} against {want} (row 1 would add {share})",
        g[2]
    );
    plain_cfg.cfg.rigid_handover = true;
    let (handover, _) = target(&plain_cfg);
    let sw = n_c + 2 * SCENE_POINTS as usize;
    let want = crate::rigid::handover_target(
        &rows[3 * width + sw..][..9],
        &plain[3 * 18..][..9],
        [end3(3, 0), end3(3, 1)],
    );
    for i in 0..18 * 4 {
        let w = if i >= 3 * 18 + 9 {
            want[i - 3 * 18 - 9]
        } else {
            rigid[i]
        };
        assert!(
            (handover[i] - w).abs() < 1e-12,
            "entry {i} with the handover rigid: {} against {w}",
            handover[i]
        );
    }
    assert!((handover[3 * 18 + 9] - rigid[3 * 18 + 9]).abs() > 1e-3);
}

/// The rules a handover's targets build on: the rigid touch and handover, both reaches.
fn handover_reaches() -> EnergyConfig {
    let mut cfg = affine_action_target(true);
    cfg.rigid_touch = true;
    cfg.rigid_handover = true;
    cfg.rigid_reach = true;
    cfg.rigid_reach_handover = true;
    cfg
}

/// A row of c for phase symbol `symbol`: C's outputs in ±1 and the scene's points near the
/// table's centre from `rng`, φ at the switch `sw`, and the stick in the left hand at the
/// switch, along y through its TCP.
fn row_with_the_stick_in_the_left_hand(
    rng: &mut world::rng::SplitMix64,
    n_c: usize,
    sw: &[f64],
    symbol: i64,
) -> Vec<f64> {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    let mut row: Vec<f64> = (0..n_c).map(|_| 2.0 * rng.uniform() - 1.0).collect();
    row.extend((0..2 * SCENE_POINTS).map(|_| 0.3 * (rng.uniform() - 0.5)));
    row.extend(sw);
    let tcp = [sw[0], sw[1], sw[2]];
    row.extend([tcp[0], tcp[1] + 0.1, tcp[2], tcp[0], tcp[1] - 0.4, tcp[2]]);
    row.extend((0..3 * ACTIONS).map(|j| if j == symbol { 1.0 } else { 0.0 }));
    row
}

/// Claimed: with `rigid_follow` a handover's grasping hand takes `rigid::handover_within_reach`
/// with the holder's rows of φ in place of the holder's target, so that its target moves with
/// φ's holder and with nothing else, and the holder keeps its own target (the heads' kept
/// within reach); without φ (`Energy::target`) the grasp is the holder's target's, as
/// without `rigid_follow`; and ψ's anchor is the one at the φ it is evaluated at.
#[test]
fn a_handovers_grasp_follows_the_holder_where_phi_has_it() {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    use schemas::skeletons::ActionId;
    let mut cfg = handover_reaches();
    cfg.rigid_follow = true;
    let (vs, e) = network_with(17, cfg);
    redraw(&vs, 3);
    let n_c = cfg.n_c as usize;
    let mut rng = world::rng::SplitMix64::new(11);
    let q = |k: usize, by: f64| {
        let mut q = world::q_home();
        q[k] += by;
        q[7 + k] -= by;
        q
    };
    let qs = [q(1, 0.0), q(1, 0.2), q(3, -0.3)];
    let (phi, _) = crate::energy::features(&qs, Kind::Double);
    let sw = Vec::<f64>::try_from(phi.get(0)).unwrap();
    // One handover row, grasp(R) with the left hand holding, φ at the switch qs[0]'s.
    let symbol = ActionId::GraspR.id() as i64 + ACTIONS;
    let row = row_with_the_stick_in_the_left_hand(&mut rng, n_c, &sw, symbol);
    let c = Tensor::from_slice(&row)
        .reshape([1, cfg.c_width()])
        .repeat([3, 1]);
    let ends: crate::rigid::StickEnds = std::array::from_fn(|k| {
        std::array::from_fn(|i| row[n_c + 2 * SCENE_POINTS as usize + 18 + 3 * k + i])
    });
    let of = |t: &Tensor| Vec::<f64>::try_from(t.flatten(0, -1)).unwrap();
    let (at_phi, plain) = tch::no_grad(|| {
        (
            of(&e.target_at(&phi, &c).unwrap()),
            of(&e.target(&c).unwrap()),
        )
    });
    let phis = of(&phi);
    for r in 0..3 {
        let holder = &phis[r * 18..][..9];
        let want = crate::rigid::handover_within_reach(&sw, holder, ends, 1, cfg.handover_reach_m);
        let hold = &plain[r * 18..][..9];
        let without = crate::rigid::handover_within_reach(&sw, hold, ends, 1, cfg.handover_reach_m);
        for i in 0..9 {
            assert!(
                (at_phi[r * 18 + 9 + i] - want[i]).abs() < 1e-12,
                "φ {r}: the grasp's entry {i}: {} against {}",
                at_phi[r * 18 + 9 + i],
                want[i]
            );
            assert!(
                (plain[r * 18 + 9 + i] - without[i]).abs() < 1e-12,
                "no φ: entry {i}"
            );
            assert_eq!(
                at_phi[r * 18 + i],
                plain[r * 18 + i],
                "φ {r}: the holder's entry {i}"
            );
        }
    }
    // The grasp moves as φ's holder does.
    let moved = (0..9)
        .map(|i| (at_phi[18 + 9 + i] - at_phi[9 + i]).abs())
        .fold(0.0, f64::max);
    assert!(moved > 0.01, "the grasp moved {moved} m with the holder");
    // ψ is anchored at the target at its φ: with the grasp following the holder it differs
    // from ψ without at each φ here, none of which has the holder at its target.
    let psi = tch::no_grad(|| e.forward(&phi, &c));
    let mut still = e;
    still.cfg.rigid_follow = false;
    let psi0 = tch::no_grad(|| still.forward(&phi, &c));
    let d = of(&(&psi - &psi0).abs().amax(1, false));
    assert!(
        d.iter().all(|&d| d > 1e-6),
        "ψ with and without following: {d:?}"
    );
}

/// Claimed: with `rigid_hold_turn` a handover's holder takes the TCP of its target without the
/// rule (the heads' kept within reach) with the hand turned as at the switch (each point's
/// offset from the TCP φ's at the switch), and the grasping hand takes
/// `rigid::handover_within_reach` of that target; a touch with the held stick and a first
/// grasp keep theirs.
#[test]
fn a_handovers_holder_keeps_the_turn_of_its_hand_at_the_switch() {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    use schemas::skeletons::ActionId;
    let mut cfg = handover_reaches();
    cfg.rigid_hold_turn = true;
    let (vs, e) = network_with(17, cfg);
    redraw(&vs, 5);
    let n_c = cfg.n_c as usize;
    let mut rng = world::rng::SplitMix64::new(13);
    let mut q = world::q_home();
    q[5] += 0.4;
    q[7 + 3] -= 0.3;
    let (phi, _) = crate::energy::features(&[q], Kind::Double);
    let sw = Vec::<f64>::try_from(phi.get(0)).unwrap();
    // Rows: grasp(R) with the left hand holding (a handover), touchStick(end 2) held left, a
    // first grasp(L); φ at the switch q's, the stick along y through the left TCP.
    let symbols = [
        ActionId::GraspR.id() as i64 + ACTIONS,
        ActionId::TouchStickEnd2.id() as i64 + ACTIONS,
        ActionId::GraspL.id() as i64,
    ];
    let rows: Vec<f64> = symbols
        .iter()
        .flat_map(|&s| row_with_the_stick_in_the_left_hand(&mut rng, n_c, &sw, s))
        .collect();
    let c = Tensor::from_slice(&rows).reshape([3, cfg.c_width()]);
    let ends: crate::rigid::StickEnds = std::array::from_fn(|k| {
        std::array::from_fn(|i| rows[n_c + 2 * SCENE_POINTS as usize + 18 + 3 * k + i])
    });
    let of = |t: &Tensor| Vec::<f64>::try_from(t.flatten(0, -1)).unwrap();
    let turned = tch::no_grad(|| of(&e.target(&c).unwrap()));
    let mut free = e;
    free.cfg.rigid_hold_turn = false;
    let plain = tch::no_grad(|| of(&free.target(&c).unwrap()));
    // The holder: the TCP of its target without the rule, the switch's shape.
    let shape = |h: &[f64]| -> Vec<f64> { (0..9).map(|i| h[i] - h[i % 3]).collect() };
    for i in 0..9 {
        let want = if i < 3 {
            plain[i]
        } else {
            sw[i] - sw[i % 3] + plain[i % 3]
        };
        assert!(
            (turned[i] - want).abs() < 1e-12,
            "the holder's entry {i}: {} against {want}",
            turned[i]
        );
    }
    let off = shape(&plain[..9])
        .iter()
        .zip(shape(&sw[..9]))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        off > 1e-3,
        "the heads' hand is turned as at the switch already ({off}): the case shows nothing"
    );
    // The grasp: on the stick the turned holder carries.
    let want =
        crate::rigid::handover_within_reach(&sw[..9], &turned[..9], ends, 1, cfg.handover_reach_m);
    for i in 0..9 {
        assert!(
            (turned[9 + i] - want[i]).abs() < 1e-12,
            "the grasp's entry {i}: {} against {}",
            turned[9 + i],
            want[i]
        );
    }
    // The touch and the first grasp: unchanged.
    assert_eq!(turned[18..], plain[18..], "a touch or a first grasp moved");
}

/// Claimed: with `rigid_reach` a first grasp's target beyond its arm's reach is the heads'
/// slid along c's carried stick by `rigid::within_reach`, and the heads keep their gradient
/// through it (a detached offset: the base head's bias on a TCP's height gets 2·Σ t over every
/// row, as without the reach); a first grasp within reach and a touch keep the heads' target.
#[test]
fn a_first_grasp_beyond_reach_slides_along_the_stick_and_keeps_the_heads_gradient() {
    use crate::energy::{ACTIONS, SCENE_POINTS};
    use schemas::skeletons::ActionId;
    let mut cfg = affine_action_target(true);
    cfg.rigid_touch = true;
    let (vs, mut e) = network_with(17, cfg);
    redraw(&vs, 3);
    let n_c = cfg.n_c as usize;
    // First grasps by each hand (nobody holding), twice, and a touch with the stick on the
    // table.
    let symbols = [
        ActionId::GraspR.id() as i64,
        ActionId::GraspL.id() as i64,
        ActionId::GraspR.id() as i64,
        ActionId::GraspL.id() as i64,
        ActionId::TouchStickEnd1.id() as i64,
    ];
    let mut rng = world::rng::SplitMix64::new(9);
    let home = world::features::phi(&world::kinematics::fk(&world::q_home())).0;
    let mut rows = Vec::new();
    for &s in &symbols {
        rows.extend((0..n_c).map(|_| 2.0 * rng.uniform() - 1.0));
        rows.extend((0..2 * SCENE_POINTS).map(|_| 2.0 * rng.uniform() - 1.0));
        rows.extend(home.iter().map(|v| v + 0.05 * (rng.uniform() - 0.5)));
        rows.extend([0.0; 6]);
        rows.extend((0..3 * ACTIONS).map(|j| if j == s { 1.0 } else { 0.0 }));
    }
    let width = cfg.c_width() as usize;
    let k = symbols.len();
    let target = |e: &Energy, rows: &[f64]| {
        target_and_bias_grad(
            &vs,
            e,
            &Tensor::from_slice(rows).reshape([k as i64, cfg.c_width()]),
        )
    };
    let (plain, _) = target(&e, &rows);
    // Each row's carried stick: 1.2 m long through the heads' TCP of the row's grasping hand
    // (the right for the touch), pointing at that arm's shoulder.
    for r in 0..k {
        let hand = usize::from(r % 2 == 0);
        let tcp = &plain[r * 18 + 9 * hand..][..3];
        let sh = crate::rigid::shoulder(hand);
        let d = (tcp[0] - sh[0]).hypot(tcp[1] - sh[1]);
        let u = [(tcp[0] - sh[0]) / d, (tcp[1] - sh[1]) / d];
        let at = r * width + n_c + 2 * SCENE_POINTS as usize + 18;
        for (e, s) in [(0, 0.6), (1, -0.6)] {
            rows[at + 3 * e] = tcp[0] + s * u[0];
            rows[at + 3 * e + 1] = tcp[1] + s * u[1];
            rows[at + 3 * e + 2] = world::scene::STICK_RADIUS_M;
        }
    }
    let (_, plain_grad) = target(&e, &rows);
    e.cfg.rigid_reach = true;
    let (reach, grad) = target(&e, &rows);
    let mut slid = 0;
    for r in 0..k {
        let end = |e: usize| -> [f64; 3] {
            let at = r * width + n_c + 2 * SCENE_POINTS as usize + 18 + 3 * e;
            std::array::from_fn(|i| rows[at + i])
        };
        for hand in 0..2 {
            let heads = &plain[r * 18 + 9 * hand..][..9];
            let grasping = r < 4 && hand == usize::from(r % 2 == 0);
            let want: Vec<f64> = if grasping {
                crate::rigid::within_reach(heads, hand, [end(0), end(1)]).to_vec()
            } else {
                heads.to_vec()
            };
            let got = &reach[r * 18 + 9 * hand..][..9];
            for i in 0..9 {
                assert!(
                    (got[i] - want[i]).abs() < 1e-12,
                    "row {r}, hand {hand}, entry {i}: {} against {}",
                    got[i],
                    want[i]
                );
            }
            if (got[0] - heads[0]).hypot(got[1] - heads[1]) > 0.01 {
                slid += 1;
            }
        }
    }
    assert!(
        (1..4).contains(&slid),
        "{slid} of the 4 first grasps slid: the case needs targets beyond reach and within it"
    );
    for i in [2, 11] {
        let want: f64 = (0..k).map(|r| 2.0 * reach[r * 18 + i]).sum();
        assert!(
            (grad[i] - want).abs() < 1e-9 && (grad[i] - plain_grad[i]).abs() < 1e-9,
            "bias {i}: gradient {} against 2·Σt = {want} (without the reach {})",
            grad[i],
            plain_grad[i]
        );
    }
}

/// Claimed: at `z_temperature` τ, L_z trains z towards exp(−V₁/τ) for a feasible skeleton whose
/// data label is z* = exp(−V₁), and towards 0 for an infeasible one; τ = 1 is the data's z*.
#[test]
fn l_z_trains_z_towards_the_tempered_label() {
    use crate::model::{Inputs, LossConfig, Model, ModelConfig, Variant, z_label};
    let mut batch = synthetic_batch();
    let v1 = 1.3f64;
    batch.z_star = vec![(-v1).exp() as f32, 0.0];
    tch::manual_seed(3);
    let model = Model::new(ModelConfig::new(Variant::Full), Device::Cpu);
    for tau in [1.0, 2.0, 3.0] {
        let lc = LossConfig {
            z_temperature: tau,
            ..LossConfig::default()
        };
        let x = Inputs::new(&batch, 64, &lc, Device::Cpu, Kind::Float);
        let l = model.losses(&x, &lc);
        let z: Vec<f64> = Vec::<f64>::try_from(l.z_pred.to_kind(Kind::Double)).unwrap();
        let label = [(-v1 / tau).exp(), 0.0];
        assert!((z_label(f64::from(batch.z_star[0]), tau) - label[0]).abs() < 1e-6);
        let want = ((z[0] - label[0]).powi(2) + (z[1] - label[1]).powi(2)) / 2.0;
        let got = l.z.double_value(&[]);
        assert!(
            (got - want).abs() < 1e-5 * want.max(1e-3),
            "τ {tau}: L_z {got} against {want} for the label {label:?} and z {z:?}"
        );
    }
}
