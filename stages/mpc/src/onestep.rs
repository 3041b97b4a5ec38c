//! The one-step MPC problem of paper eq. 8 and noisy rollouts with it (DESIGN.md §7):
//!   min_{x_t} f_t(x_{t−1}, x_t) + V_{t+1}(x_t)  s.t. the step's constraints h_t = 0, g_t ≤ 0,
//! with V_{t+1} the KODP quadratic around the LGP solution, solved by sequential quadratic
//! programming: each QP (the cost's exact Hessian plus ∇²V_{t+1}, the constraints linearised
//! at the iterate, a box trust region) is solved by clarabel; the iterate starts from the
//! previous step's motion applied to x_{t−1} (warm start) and stops when the step is below
//! `tol`.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use lgp::nlp::{Problem, State, StepConstraints, NX};
use world::DOF;

use crate::kodp::{Block, CostToGo};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcConfig {
    pub max_sqp: usize,
    /// SQP stops when the largest entry of a step is below this.
    pub tol: f64,
    /// Box trust region of one QP step.
    pub trust: f64,
    /// Added to the QP Hessian's diagonal.
    pub gamma: f64,
    /// Cost per unit of the elastic relaxation σ of the inequalities.
    pub elastic: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self { max_sqp: 25, tol: 1e-7, trust: 0.2, gamma: 1e-8, elastic: 1e3 }
    }
}

/// The result of one step.
#[derive(Debug, Clone)]
pub struct StepResult {
    pub x: State,
    pub sqp_iterations: u32,
    /// Largest |h| and max(0, g) of the step's constraints at x.
    pub eq_violation: f64,
    pub ineq_violation: f64,
    /// Largest violation of the step's interior collision points.
    pub interior_violation: f64,
    /// clarabel said the last QP was solved.
    pub qp_solved: bool,
}

/// The cost-to-go term of step t's objective: V_{t+1}(x) = v + pᵀ(x − x*_t) + ½(x − x*_t)ᵀP(x − x*_t).
pub struct Tail<'a> {
    pub x_star: &'a State,
    pub value: f64,
    pub gradient: &'a State,
    pub hessian: &'a Block,
}

impl<'a> Tail<'a> {
    /// V_{t+1} for step t (1-based) of a path with `ctg` (V_{N+1} = 0 at the end).
    pub fn of(ctg: &'a CostToGo, path: &'a [State], t: usize) -> Self {
        Tail { x_star: &path[t - 1], value: ctg.value[t], gradient: &ctg.gradient[t], hessian: &ctg.hessian[t] }
    }
    pub fn eval(&self, x: &State) -> f64 {
        let d = x - self.x_star;
        self.value + self.gradient.dot(&d) + 0.5 * d.dot(&(self.hessian * d))
    }
}

/// Dense column-major matrix → CSC, dropping exact zeros; `upper` keeps the upper triangle.
fn csc(rows: usize, cols: usize, at: impl Fn(usize, usize) -> f64, upper: bool) -> CscMatrix<f64> {
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
    for j in 0..cols {
        for i in 0..rows {
            if upper && i > j {
                break;
            }
            let v = at(i, j);
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// Solves step t from `x_prev`, starting at `x_init`.
pub fn one_step(p: &Problem, t: usize, x_prev: &State, x_init: &State, tail: &Tail<'_>, cfg: &MpcConfig) -> StepResult {
    let mut x = *x_init;
    let mut sc = StepConstraints::default();
    let settings = DefaultSettingsBuilder::default().verbose(false).max_iter(100).build().expect("clarabel settings");
    let w = p.velocity_weight(t);
    let wh = p.cfg.home_weight;
    let mut iterations = 0;
    let mut qp_solved = true;
    for _ in 0..cfg.max_sqp {
        iterations += 1;
        // The objective's gradient and Hessian at x (the cost is quadratic in x_t).
        let mut hess: Block = *tail.hessian;
        let mut grad: State = tail.gradient + tail.hessian * (x - tail.x_star);
        for j in 0..DOF {
            hess[(j, j)] += 2.0 * (w + wh);
            grad[j] += 2.0 * w * (x[j] - x_prev[j]) + 2.0 * wh * (x[j] - p.home[j]);
        }
        for k in 0..NX {
            hess[(k, k)] += cfg.gamma;
        }
        p.constraints(t, x_prev, &x, None, &mut sc);
        // Variables (δ, σ): σ ≥ 0 relaxes every inequality (elastic mode, cost ρσ), so that a
        // noisy x_{t−1} that itself violates a constraint (a collision at an interior point
        // next to it) still gives a solvable QP. Rows: equalities (zero cone), then
        // inequalities − σ, σ ≥ 0 and the trust box (non-negative cone).
        let (ne, ni) = (sc.eq.len(), sc.ineq.len());
        let nv = NX + 1;
        let m = ne + ni + 1 + 2 * NX;
        let row = |r: usize, c: usize| -> f64 {
            if r < ne {
                if c < NX { sc.eq[r].grad[NX + c] } else { 0.0 }
            } else if r < ne + ni {
                if c < NX { sc.ineq[r - ne].grad[NX + c] } else { -1.0 }
            } else if r == ne + ni {
                if c == NX { -1.0 } else { 0.0 }
            } else {
                let k = r - ne - ni - 1;
                if c < NX && k % NX == c { if k < NX { 1.0 } else { -1.0 } } else { 0.0 }
            }
        };
        let a = csc(m, nv, row, false);
        let mut b = Vec::with_capacity(m);
        b.extend(sc.eq.iter().map(|r| -r.value));
        b.extend(sc.ineq.iter().map(|r| -r.value));
        b.push(0.0);
        b.extend(std::iter::repeat_n(cfg.trust, 2 * NX));
        let pm = csc(nv, nv, |i, j| if i < NX && j < NX { hess[(i, j)] } else { 0.0 }, true);
        let mut q: Vec<f64> = grad.iter().copied().collect();
        q.push(cfg.elastic);
        let cones = [SupportedConeT::ZeroConeT(ne), SupportedConeT::NonnegativeConeT(ni + 1 + 2 * NX)];
        let Ok(mut solver) = DefaultSolver::new(&pm, &q, &a, &b, &cones, settings.clone()) else {
            qp_solved = false;
            break;
        };
        solver.solve();
        qp_solved = matches!(solver.solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved);
        if !qp_solved {
            break;
        }
        let delta = State::from_iterator(solver.solution.x.iter().take(NX).copied());
        // Backtracking on the ℓ1 merit f + V + ρ(Σ|h| + Σ max(0, g)) so that conflicting
        // linearisations cannot make the iteration cycle.
        let merit = |x: &State, sc: &mut StepConstraints| {
            p.constraints(t, x_prev, x, None, sc);
            let viol: f64 = sc.eq.iter().map(|r| r.value.abs()).sum::<f64>() + sc.ineq.iter().map(|r| r.value.max(0.0)).sum::<f64>();
            p.cost(t, x_prev, x) + tail.eval(x) + cfg.elastic * viol
        };
        let m0 = merit(&x, &mut sc);
        let mut alpha = 1.0;
        let mut moved = false;
        for _ in 0..10 {
            let trial = x + delta * alpha;
            if merit(&trial, &mut sc) <= m0 - 1e-12 {
                x = trial;
                moved = true;
                break;
            }
            alpha *= 0.5;
        }
        if !moved || (delta * alpha).amax() < cfg.tol {
            break;
        }
    }
    p.constraints(t, x_prev, &x, None, &mut sc);
    let eq_violation = sc.eq.iter().fold(0.0f64, |m, r| m.max(r.value.abs()));
    // Interior collision points of the step are reported apart: the one next to a noisy
    // x_{t−1} inherits its collisions, which no choice of x_t undoes.
    let ineq_violation = sc.ineq.iter().filter(|r| r.id < lgp::nlp::ID_COLLISION_MID).fold(0.0f64, |m, r| m.max(r.value));
    let interior_violation = sc.ineq.iter().filter(|r| r.id >= lgp::nlp::ID_COLLISION_MID).fold(0.0f64, |m, r| m.max(r.value));
    StepResult { x, sqp_iterations: iterations, eq_violation, ineq_violation, interior_violation, qp_solved }
}

/// One rollout: from x_0, Gaussian noise of `noise_std` on q before every step, then the
/// one-step problem. `x_prev` of step t is the noisy state.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// (noisy x_{t−1}, x_t) per step.
    pub steps: Vec<(State, StepResult)>,
    pub final_touch_m: f64,
    pub max_violation: f64,
}

/// A small deterministic Gaussian generator (SplitMix64 + Box–Muller).
pub struct Noise(u64);

impl Noise {
    pub fn new(seed: u64) -> Self {
        Noise(seed)
    }
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

pub fn rollout(p: &Problem, path: &[State], ctg: &CostToGo, noise_std: f64, seed: u64, cfg: &MpcConfig) -> Rollout {
    let mut noise = Noise::new(seed);
    let mut x = p.x0;
    let mut steps = Vec::with_capacity(path.len());
    let mut max_violation = 0.0f64;
    let mut sc = StepConstraints::default();
    let mut final_touch_m = f64::NAN;
    for t in 1..=path.len() {
        let mut xp = x;
        if noise_std > 0.0 {
            for j in 0..DOF {
                xp[j] += noise_std * noise.gaussian();
            }
        }
        // Warm start: the nominal motion of this step applied to the (noisy) state.
        let nominal = path[t - 1] - p.prev(path, t);
        let init = xp + nominal;
        let r = one_step(p, t, &xp, &init, &Tail::of(ctg, path, t), cfg);
        max_violation = max_violation.max(r.eq_violation).max(r.ineq_violation);
        if t == path.len() {
            p.constraints(t, &xp, &r.x, None, &mut sc);
            final_touch_m = sc.touch_distance_m.unwrap_or(f64::NAN);
        }
        x = r.x;
        steps.push((xp, r));
    }
    Rollout { steps, final_touch_m, max_violation }
}
