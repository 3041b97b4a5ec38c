//! KODP: the quadratic cost-to-go V_t(x_{t−1}) along an LGP solution (DESIGN.md §7, paper
//! eq. 9 and §V-B), backwards in time.
//!
//! At step t the local model is a quadratic in z = (δx_{t−1}, δx_t):
//!   ½ zᵀ (∇²f_t + 2η Σ_r a_r a_rᵀ) z + (∇f_t + Σ_r λ_r a_r)ᵀ z + ½ δx_tᵀ P_{t+1} δx_t + p_{t+1}ᵀ δx_t,
//! where f_t is the step's cost (quadratic, so its Hessian is exact), r runs over the step's
//! equality rows and its active inequality rows (multiplier > 0) with gradients a_r and
//! multipliers λ_r from the solver, and the η-penalty keeps the linearised constraints
//! (paper §V-B's η‖h‖²); γI regularises δx_t's block. Minimising over δx_t (a Schur
//! complement) leaves V_t as a quadratic in δx_{t−1}: value, gradient p_t, Hessian P_t.
//! V_{KT+1} = 0 before its tilt. The multipliers' term makes the model the Lagrangian's, whose
//! gradient along a stationary solution vanishes except towards the fixed x_{t−1}. A refined
//! solution is stationary only up to a residual; each V_{t+1} takes it as a linear tilt (see
//! [`cost_to_go`]), so that the path is the model's exact stationary point.

use lgp::nlp::{NX, Problem, State, StepConstraints};
use lgp::solver::{self, Multipliers, Solution, SolverConfig, Status};
use nalgebra::SMatrix;

pub type Block = SMatrix<f64, NX, NX>;

/// Regularisation of the cost-to-go (paper §V-B).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KodpConfig {
    /// Penalty on the linearised active constraints.
    pub eta: f64,
    /// Added to the diagonal of the δx_t block before the Schur complement.
    pub gamma: f64,
}

impl Default for KodpConfig {
    fn default() -> Self {
        Self {
            eta: 1e4,
            gamma: 1e-6,
        }
    }
}

/// V_t around the solution for t = 1..=KT+1 (index t − 1), as a function of x_{t−1}.
#[derive(Debug, Clone)]
pub struct CostToGo {
    /// V_t(x*_{t−1}) = Σ_{τ ≥ t} f_τ(x*).
    pub value: Vec<f64>,
    pub gradient: Vec<State>,
    pub hessian: Vec<Block>,
    /// The largest entry of the stationarity residuals taken into the gradients (see
    /// [`cost_to_go`]): how far the refined path is from an exact stationary point.
    pub tilt: f64,
}

impl CostToGo {
    /// The quadratic model's V_t at x*_{t−1} + δ.
    pub fn predict(&self, t: usize, delta: &State) -> f64 {
        let i = t - 1;
        self.value[i] + self.gradient[i].dot(delta) + 0.5 * delta.dot(&(self.hessian[i] * delta))
    }
}

/// How an LGP solution is tightened before its cost-to-go is taken ([`refine`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineConfig {
    /// Augmented-Lagrangian polishes at μ = 1e5, each from the previous one's multipliers.
    pub polishes: usize,
    /// Rounds (multiplier updates) per polish.
    pub rounds: usize,
    /// Gauss–Newton iterations per round.
    pub max_inner: usize,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            polishes: 1,
            rounds: 6,
            max_inner: 5,
        }
    }
}

/// Makes an LGP solution the point the cost-to-go linearises around: `polishes`
/// augmented-Lagrangian runs at μ = 1e5 from the solver's multipliers (one by default: it
/// makes the cost-to-go's predictions of the tail cost more accurate at the data's noise; a
/// restart resets μ and the Levenberg–Marquardt damping, which one long run lets grow until
/// slow, flat directions stop moving), then the projection onto the constraints
/// ([`solver::project`]): the LGP tolerance (1e-3) leaves rows that the one-step MPC, which
/// meets them exactly, would move centimetres off the path to meet. The stationarity that
/// this leaves is the cost-to-go's tilt ([`cost_to_go`]). ARCHITECTURE.md has the measurements.
pub fn refine(p: &Problem, s: &Solution, cfg: &SolverConfig, r: &RefineConfig) -> Solution {
    let mut s = s.clone();
    for _ in 0..r.polishes {
        // A polish that ends its rounds before it is feasible again is set aside.
        let polished = solver::polish(p, cfg, &s, 1e5, r.rounds, r.max_inner);
        if polished.status != Status::Feasible {
            break;
        }
        s = polished;
    }
    let (path, v) = solver::project(p, &s.path, &s.multipliers, PROJECT_ITERATIONS, PROJECT_TOL);
    let status = if v.eq <= cfg.eq_tol && v.ineq <= cfg.ineq_tol {
        Status::Feasible
    } else {
        Status::Infeasible
    };
    Solution {
        status,
        cost: p.path_cost(&path),
        eq_violation: v.eq,
        ineq_violation: v.ineq,
        path,
        ..s
    }
}

/// The refined path's constraints are met to this (the LGP's 1e-3 would leave the one-step
/// MPC, which meets them exactly, centimetres off the path along cost-flat directions) …
pub const PROJECT_TOL: f64 = 1e-9;
/// … within this many Gauss–Newton projection steps (evaluations).
pub const PROJECT_ITERATIONS: usize = 8;

/// The cost-to-go along `path` (x_1..x_{KT}) with the solver's `mult`.
pub fn cost_to_go(
    p: &Problem,
    path: &[State],
    mult: &Multipliers,
    cfg: &KodpConfig,
) -> Option<CostToGo> {
    let n = path.len();
    let mut value = vec![0.0; n + 1];
    let mut gradient = vec![State::zeros(); n + 1];
    let mut hessian = vec![Block::zeros(); n + 1];
    let mut tail_cost = 0.0;
    let mut tilt = 0.0f64;
    let mut sc = StepConstraints::default();
    for t in (1..=n).rev() {
        let i = t - 1;
        let (xp, x) = (*p.prev(path, t), path[i]);
        let f = p.step_cost(t, &xp, &x);
        let (mut h, mut g) = (f.hessian(), f.grad);
        tail_cost += f.value;
        p.constraints(t, &xp, &x, None, &mut sc);
        let eq = sc.eq.iter().map(|r| (r, mult.eq_of(i, r.id)));
        let ineq = sc
            .ineq
            .iter()
            .map(|r| (r, mult.ineq_of(i, r.id)))
            .filter(|(_, k)| *k > 0.0);
        for (r, l) in eq.chain(ineq) {
            g += r.grad * l;
            h += r.grad * r.grad.transpose() * (2.0 * cfg.eta);
        }
        // V_{t+1} acts on δx_t.
        let mut hcc: Block = h.fixed_view::<NX, NX>(NX, NX).into_owned() + hessian[t];
        for k in 0..NX {
            hcc[(k, k)] += cfg.gamma;
        }
        // gc is step t's stationarity residual at x*_t: ∇_{x_t}(f_t + λ_t·h_t) + ∇V_{t+1}. The
        // refined path is stationary only up to it, and where the path has cost-flat
        // directions (the arms' null space at a grasp, weighted by the homing cost alone) a
        // residual of 1e-4 moves the one-step MPC by centimetres, which its feedback never
        // takes back. So V_{t+1} takes the tilt −gcᵀ(x_t − x*_t): V is then the exact model of
        // the problem whose costs are tilted by the path's residuals, the refined path is its
        // stationary point (no feed-forward term: gc = 0), and the MPC has it as its fixed point.
        let residual: State = g.fixed_rows::<NX>(NX).into_owned() + gradient[t];
        tilt = tilt.max(residual.amax());
        gradient[t] -= residual;
        // With gc = 0 the minimiser over δx_t is −K δx_{t−1} and V_t(x*_{t−1}) is the tail's cost.
        let hpc: Block = h.fixed_view::<NX, NX>(0, NX).into_owned();
        let hpp: Block = h.fixed_view::<NX, NX>(0, 0).into_owned();
        let k_mat = hcc.cholesky()?.solve(&hpc.transpose());
        let pt = hpp - hpc * k_mat;
        hessian[i] = 0.5 * (pt + pt.transpose());
        gradient[i] = g.fixed_rows::<NX>(0).into_owned();
        value[i] = tail_cost;
    }
    Some(CostToGo {
        value,
        gradient,
        hessian,
        tilt,
    })
}

/// Re-optimises the tail of solution `s` after step t − 1 from x_{t−1} = `start`, initialised
/// with the solution's tail and multipliers and polished to a tight stationary point; its
/// cost, or None when the re-optimisation ends infeasible.
pub fn reoptimised_tail_cost(
    p: &Problem,
    s: &Solution,
    cfg: &SolverConfig,
    t: usize,
    start: State,
) -> Option<f64> {
    let tail = p.tail(t - 1, start);
    let init = Solution {
        path: s.path[t - 1..].to_vec(),
        multipliers: s.multipliers.tail(t - 1),
        history: Vec::new(),
        ..s.clone()
    };
    let r = solver::polish(&tail, cfg, &init, 1e3, 6, 50);
    (r.status == Status::Feasible).then(|| tail.path_cost(&r.path))
}

/// One check of the cost-to-go against re-optimisation: the change of the tail cost V_t that
/// the quadratic model predicts for a perturbation δ of q_{t−1}, and the change found by
/// re-optimising the tail from x*_{t−1} + δ (both measured from the re-optimisation from
/// x*_{t−1}, so that the optimiser's own tolerance cancels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TailCheck {
    Compared {
        t: usize,
        predicted: f64,
        actual: f64,
    },
    /// A re-optimisation (from x*_{t−1} or from the perturbed state) ended infeasible.
    Failed { t: usize },
}

impl TailCheck {
    /// |predicted − actual| / |actual|; +∞ for a failed check, so that it counts against
    /// every percentile rather than dropping out.
    pub fn relative_error(&self) -> f64 {
        match *self {
            TailCheck::Compared {
                predicted, actual, ..
            } => (predicted - actual).abs() / actual.abs().max(1e-12),
            TailCheck::Failed { .. } => f64::INFINITY,
        }
    }
}

/// `n` checks of the cost-to-go `v` of solution `s`: each at a step t drawn uniformly from
/// 2..=N, with δq drawn like the MPC's noise (Gaussian, `noise_std` per joint; s unperturbed),
/// from `seed`.
pub fn check_tail_predictions(
    p: &Problem,
    s: &Solution,
    v: &CostToGo,
    cfg: &SolverConfig,
    noise_std: f64,
    n: usize,
    seed: u64,
) -> Vec<TailCheck> {
    let mut rng = world::rng::SplitMix64::new(seed);
    let steps = s.path.len();
    let mut base: Vec<Option<Option<f64>>> = vec![None; steps + 1];
    (0..n)
        .map(|_| {
            let t = 2 + ((rng.uniform() * (steps - 1) as f64) as usize).min(steps - 2);
            let start = s.path[t - 2];
            let b = *base[t].get_or_insert_with(|| reoptimised_tail_cost(p, s, cfg, t, start));
            let mut delta = State::zeros();
            for j in 0..world::DOF {
                delta[j] = noise_std * rng.gaussian();
            }
            let Some(b) = b else {
                return TailCheck::Failed { t };
            };
            match reoptimised_tail_cost(p, s, cfg, t, start + delta) {
                Some(actual) => TailCheck::Compared {
                    t,
                    predicted: v.predict(t, &delta) - v.predict(t, &State::zeros()),
                    actual: actual - b,
                },
                None => TailCheck::Failed { t },
            }
        })
        .collect()
}
