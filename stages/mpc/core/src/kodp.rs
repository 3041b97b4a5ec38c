//! KODP: the quadratic cost-to-go V_t(x_{t−1}) along an LGP solution (DESIGN.md §7, paper
//! eq. 9 and §V-B), backwards in time.
//!
//! At step t the local model is a quadratic in z = (δx_{t−1}, δx_t):
//!   ½ zᵀ (∇²f_t + Σ_r λ_r ∇²h_r + 2η Σ_r a_r a_rᵀ) z + (∇f_t + Σ_r λ_r a_r)ᵀ z
//!     + ½ δx_tᵀ P_{t+1} δx_t + p_{t+1}ᵀ δx_t,
//! where f_t is the step's cost (quadratic, so its Hessian is exact), r runs over the step's
//! equality rows and its active inequality rows (multiplier > 0) with gradients a_r and
//! multipliers λ_r from the solver, the rows' curvature makes the Hessian the Lagrangian's
//! ([`KodpConfig::curvature`]), and the η-penalty keeps the linearised constraints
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
    /// Adds the constraints' curvature Σ_r λ_r ∇²h_r (central differences of the rows'
    /// analytic gradients) to each step's Hessian, which makes it the Lagrangian's: the
    /// Gauss–Newton model alone misses the curvature of the kinematic rows, which decides the
    /// tail cost's change where their multipliers are large. A step where it leaves the δx_t
    /// block indefinite (a path far from stationary) takes the Gauss–Newton block.
    pub curvature: bool,
}

impl Default for KodpConfig {
    fn default() -> Self {
        Self {
            eta: 1e4,
            gamma: 1e-6,
            curvature: true,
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
    /// Steps whose constraint curvature left the δx_t block indefinite, so that they took the
    /// Gauss–Newton block ([`KodpConfig::curvature`]).
    pub gauss_newton_steps: usize,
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
    /// Augmented-Lagrangian polishes, each from the previous one's path and multipliers: the
    /// first at μ = [`FIRST_POLISH_MU`], the others at [`POLISH_MU`].
    pub polishes: usize,
    /// Rounds (multiplier updates) per polish.
    pub rounds: usize,
    /// Gauss–Newton iterations per round.
    pub max_inner: usize,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            polishes: 3,
            rounds: 6,
            max_inner: 50,
        }
    }
}

/// The first polish's penalty: moderate, so that the path can still move along the
/// constraints from the LGP's 1e-3 tolerance to the optimum …
pub const FIRST_POLISH_MU: f64 = 1e3;
/// … and the later ones', which meet the constraints to about 1e-8 with the multipliers that
/// make the Lagrangian stationary.
pub const POLISH_MU: f64 = 1e5;

/// Makes an LGP solution the point the cost-to-go linearises around: `polishes`
/// augmented-Lagrangian runs ([`RefineConfig`]; a restart resets the Levenberg–Marquardt
/// damping, which one long run lets grow until slow, cost-flat directions stop moving), then
/// the projection onto the constraints ([`solver::project`]): the LGP tolerance (1e-3) leaves
/// rows that the one-step MPC, which meets them exactly, would move centimetres off the path
/// to meet. A polish counts when it ends within the constraint tolerances, whether or not its
/// last inner loop converged. The stationarity that this leaves is the cost-to-go's tilt
/// ([`cost_to_go`]); the KODP checks ([`check_tail_predictions`]) need it small, since a path
/// off its optimum is not the point whose tail the quadratic model predicts.
pub fn refine(p: &Problem, s: &Solution, cfg: &SolverConfig, r: &RefineConfig) -> Solution {
    let mut s = s.clone();
    for k in 0..r.polishes {
        let mu = if k == 0 { FIRST_POLISH_MU } else { POLISH_MU };
        let polished = solver::polish(p, cfg, &s, mu, r.rounds, r.max_inner);
        if polished.eq_violation <= cfg.eq_tol && polished.ineq_violation <= cfg.ineq_tol {
            s = polished;
        }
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
    let mut gauss_newton_steps = 0;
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
        let mut weighted = Vec::new();
        for (r, l) in eq.chain(ineq) {
            g += r.grad * l;
            h += r.grad * r.grad.transpose() * (2.0 * cfg.eta);
            weighted.push((r.id, l));
        }
        // V_{t+1} acts on δx_t; a curvature that leaves the δx_t block or V_t itself
        // indefinite (the one-step QP needs ∇²V_t ⪰ 0) gives way to the Gauss–Newton block.
        let curved = cfg.curvature.then(|| {
            let hc = h + constraint_curvature(p, t, &xp, &x, &weighted);
            schur(&hc, &hessian[t], cfg.gamma)
                .filter(|pt| (pt + Block::identity() * cfg.gamma).cholesky().is_some())
        });
        hessian[i] = match curved.flatten() {
            Some(pt) => pt,
            None => {
                gauss_newton_steps += usize::from(cfg.curvature);
                schur(&h, &hessian[t], cfg.gamma)?
            }
        };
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
        // With gc = 0 the minimiser over δx_t is −K δx_{t−1} (see [`schur`]) and V_t(x*_{t−1})
        // is the tail's cost.
        gradient[i] = g.fixed_rows::<NX>(0).into_owned();
        value[i] = tail_cost;
    }
    Some(CostToGo {
        value,
        gradient,
        hessian,
        tilt,
        gauss_newton_steps,
    })
}

/// ∇²V_t from step t's Hessian `h` over (δx_{t−1}, δx_t) and ∇²V_{t+1} = `next`: the Schur
/// complement H_pp − H_pc (H_cc + ∇²V_{t+1} + γI)⁻¹ H_cp of minimising over δx_t; None when
/// the δx_t block is not positive definite.
fn schur(h: &SMatrix<f64, { 2 * NX }, { 2 * NX }>, next: &Block, gamma: f64) -> Option<Block> {
    let mut hcc: Block = h.fixed_view::<NX, NX>(NX, NX).into_owned() + next;
    for k in 0..NX {
        hcc[(k, k)] += gamma;
    }
    let hpc: Block = h.fixed_view::<NX, NX>(0, NX).into_owned();
    let hpp: Block = h.fixed_view::<NX, NX>(0, 0).into_owned();
    let pt = hpp - hpc * hcc.cholesky()?.solve(&hpc.transpose());
    Some(0.5 * (pt + pt.transpose()))
}

/// Σ_r λ_r ∇²h_r(x_{t−1}, x_t) over the rows `weighted` (id, λ) by central differences of
/// their analytic gradients; a row missing at a displaced point (a collision pair culled
/// there) contributes nothing to that column.
fn constraint_curvature(
    p: &Problem,
    t: usize,
    xp: &State,
    x: &State,
    weighted: &[(lgp::rows::RowId, f64)],
) -> SMatrix<f64, { 2 * NX }, { 2 * NX }> {
    const EPS: f64 = 1e-5;
    let mut out = SMatrix::<f64, { 2 * NX }, { 2 * NX }>::zeros();
    let mut sc = StepConstraints::default();
    let mut weighted_grad = |xp: &State, x: &State| {
        p.constraints(t, xp, x, None, &mut sc);
        let mut g = lgp::nlp::Grad2::zeros();
        for &(id, l) in weighted {
            if let Some(r) = sc.eq.iter().chain(&sc.ineq).find(|r| r.id == id) {
                g += r.grad * l;
            }
        }
        g
    };
    for k in 0..2 * NX {
        let (mut xp1, mut x1, mut xp2, mut x2) = (*xp, *x, *xp, *x);
        if k < NX {
            xp1[k] += EPS;
            xp2[k] -= EPS;
        } else {
            x1[k - NX] += EPS;
            x2[k - NX] -= EPS;
        }
        let col = (weighted_grad(&xp1, &x1) - weighted_grad(&xp2, &x2)) / (2.0 * EPS);
        out.set_column(k, &col);
    }
    0.5 * (out + out.transpose())
}

/// Polishes of a re-optimised tail ([`reoptimised_tail_cost`]).
const REOPT_POLISHES: usize = 3;

/// Re-optimises the tail of solution `s` after step t − 1 from x_{t−1} = `start`, initialised
/// with the solution's tail and multipliers, polished to a tight stationary point and projected
/// onto its constraints as tightly as the refined path; its cost, or None when the
/// re-optimisation ends infeasible.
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
    // Restarted polishes: one long run's growing damping stalls the cost-flat directions
    // (see [`refine`]), which leaves the tail a little above its optimum, most from a
    // perturbed start.
    let mut r = solver::polish(&tail, cfg, &init, 1e3, 6, 50);
    if r.status != Status::Feasible {
        return None;
    }
    for _ in 1..REOPT_POLISHES {
        let again = solver::polish(&tail, cfg, &r, 1e3, 6, 50);
        if again.status != Status::Feasible {
            break;
        }
        r = again;
    }
    // Onto the constraints as tightly as the refined path itself: at the solver's tolerance
    // a residual violation h moves the cost by about λ·h, the size of the changes compared.
    let (path, v) = solver::project(
        &tail,
        &r.path,
        &r.multipliers,
        PROJECT_ITERATIONS,
        PROJECT_TOL,
    );
    (v.eq <= cfg.eq_tol && v.ineq <= cfg.ineq_tol).then(|| tail.path_cost(&path))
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
        /// The re-optimised tail cost from x*_{t−1}: the value the changes are changes of.
        tail: f64,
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

    /// |predicted − actual| / V_t(x*_{t−1}): the error as a fraction of the value that L_v
    /// regresses; +∞ for a failed check.
    pub fn error_of_value(&self) -> f64 {
        match *self {
            TailCheck::Compared {
                predicted,
                actual,
                tail,
                ..
            } => (predicted - actual).abs() / tail.abs().max(1e-12),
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
                    tail: b,
                },
                None => TailCheck::Failed { t },
            }
        })
        .collect()
}
