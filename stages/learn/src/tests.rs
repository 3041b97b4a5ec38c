//! The energy policy against independent f64 computations: J against central differences of
//! ψ∘φ, Δq against a dense solve of eq. 4's quadratic, and the gradient of a Δq loss with
//! respect to a weight (which flows through the closed-form J) against finite differences.

use nalgebra::{DMatrix, DVector};
use tch::{Device, Kind, Tensor, nn};

use crate::energy::{Energy, EnergyConfig, features, policy};

const R: f64 = 2.0;

fn network(seed: i64) -> (nn::VarStore, Energy) {
    tch::manual_seed(seed);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let e = Energy::new(&(vs.root() / "psi"), EnergyConfig::default());
    vs.double();
    (vs, e)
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

/// ∂(ψ∘φ)/∂q by central differences (n_E × 14).
fn jacobian_fd(e: &Energy, q: &[f64; world::DOF], c: &Tensor) -> DMatrix<f64> {
    const EPS: f64 = 1e-6;
    let n_e = e.config().n_e as usize;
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

#[test]
fn the_closed_form_jacobian_is_that_of_psi_of_phi() {
    let (_vs, e) = network(1);
    for k in 0..4 {
        let (q, c) = (config(k), params(k, 64));
        let (phi, dphi) = features(&[q], Kind::Double);
        let (_, dpsi) = e.forward_with_jacobian(&phi, &c);
        let j = to_matrix(&dpsi.matmul(&dphi).squeeze_dim(0));
        let fd = jacobian_fd(&e, &q, &c);
        let err = (&j - &fd).amax() / fd.amax();
        assert!(
            err < 1e-6,
            "configuration {k}: J differs from central differences by {err:.2e} (relative)"
        );
    }
}

#[test]
fn the_policy_is_the_minimiser_of_eq_4() {
    let (_vs, e) = network(2);
    for k in 0..4 {
        let (q, c) = (config(k), params(k, 64));
        let (phi, dphi) = features(&[q], Kind::Double);
        let (psi, dpsi) = e.forward_with_jacobian(&phi, &c);
        let dq = Vec::<f64>::try_from(policy(&psi, &dpsi, &dphi, R).flatten(0, -1)).unwrap();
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

#[test]
fn a_loss_on_the_policy_trains_the_weights_through_j() {
    let (vs, e) = network(3);
    let qs: Vec<_> = (0..3).map(config).collect();
    let c = Tensor::cat(&(0..3).map(|k| params(k, 64)).collect::<Vec<_>>(), 0);
    let (phi, dphi) = features(&qs, Kind::Double);
    let target = Tensor::full([3, world::DOF as i64], 0.01, (Kind::Double, Device::Cpu));
    let loss = |e: &Energy| {
        let (psi, dpsi) = e.forward_with_jacobian(&phi, &c);
        (policy(&psi, &dpsi, &dphi, R) - &target)
            .square()
            .sum(Kind::Double)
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
