//! The LGP trajectory optimiser (DESIGN.md §6): an augmented Lagrangian over the program of
//! [`crate::nlp`], whose inner problems are solved by Gauss–Newton steps with
//! Levenberg–Marquardt damping on the block-tridiagonal normal equations ([`crate::banded`])
//! and a backtracking (Armijo) line search.
//!
//! Merit of the inner problem (PHR form, every term a square, so Gauss–Newton applies):
//!   Φ(x) = Σ_t f_t + Σ_eq μ (h + λ/2μ)² + Σ_ineq μ max(0, g + κ/2μ)²,
//! with the updates λ ← λ + 2μh, κ ← max(0, κ + 2μg) and μ ← μ·factor after each inner
//! solve. Multipliers are kept per step and per row ([`RowId`]: a collision pair keeps its row
//! while it comes and goes with the cull distance). Several initialisations are tried in order, each
//! deterministic; the first one that ends feasible is the solution (otherwise the one with the
//! smallest violation is reported, as infeasible).

use crate::banded::BlockTridiagonal;
use crate::nlp::{NX, Problem, State, StepConstraints, StepCost};
use crate::rows::RowId;
use world::kinematics::{DOF, q_limits};
use world::rng::SplitMix64;

/// Solver settings (the `lgp` stage's config).
#[derive(Debug, Clone, PartialEq)]
pub struct SolverConfig {
    /// Initialisations of the path tried in order: 0 = the keyframes interpolated; i ≥ 1 =
    /// home plus seeded noise.
    pub inits: usize,
    /// Initialisations of the keyframe problem (cheap: K steps): 0 = home, i ≥ 1 = noise.
    pub keyframe_inits: usize,
    pub init_noise_rad: f64,
    pub max_outer: usize,
    pub max_inner: usize,
    pub mu0: f64,
    pub mu_factor: f64,
    /// Feasible: every equality within eq_tol and every inequality ≤ ineq_tol.
    pub eq_tol: f64,
    pub ineq_tol: f64,
    /// Inner convergence: the step's largest entry below this, or
    pub step_tol: f64,
    /// the merit's relative decrease in one step below this.
    pub decrease_tol: f64,
    /// Largest entry of one Gauss–Newton step (rad or m).
    pub max_step: f64,
    /// From this outer iteration on, an initialisation ends (infeasible) when an outer
    /// iteration leaves more than `stall_ratio` of the previous violation while that is above
    /// 10 × tolerance.
    pub stall_after: usize,
    pub stall_ratio: f64,
    /// Further initialisations are tried only while the best violation so far is below this:
    /// restarts help with local minima near feasibility, not with a goal far out of reach.
    pub restart_below: f64,
    /// Which feasible path of the initialisations is the solution.
    pub select: Select,
}

/// Which feasible path of a problem's initialisations the solver reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Select {
    /// The first initialisation that ends feasible (the others are not tried).
    First,
    /// The cheapest of every initialisation that ends feasible (all are tried).
    Cheapest,
}

impl Select {
    pub const NAMES: [&'static str; 2] = ["first", "cheapest"];

    pub fn parse(s: &str) -> Option<Select> {
        match s {
            "first" => Some(Select::First),
            "cheapest" => Some(Select::Cheapest),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Select::First => "first",
            Select::Cheapest => "cheapest",
        }
    }
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            inits: 6,
            keyframe_inits: 128,
            init_noise_rad: 0.5,
            max_outer: 10,
            max_inner: 20,
            mu0: 10.0,
            mu_factor: 5.0,
            eq_tol: 1e-3,
            ineq_tol: 1e-3,
            step_tol: 1e-5,
            decrease_tol: 1e-4,
            max_step: 0.5,
            stall_after: 3,
            stall_ratio: 0.8,
            restart_below: 0.05,
            select: Select::Cheapest,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Every constraint within tolerance after convergence.
    Feasible,
    /// The solver ended with a violated constraint (from every initialisation).
    Infeasible,
    /// A non-finite value or an unfactorisable system even with heavy damping.
    Numerical,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Feasible => "feasible",
            Status::Infeasible => "infeasible",
            Status::Numerical => "numerical_failure",
        }
    }
}

/// One Gauss–Newton iteration (after its line search), for the plots of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct IterRecord {
    pub init: u32,
    pub outer: u32,
    pub cost: f64,
    pub eq_violation: f64,
    pub ineq_violation: f64,
    pub mu: f64,
}

/// What the solver found.
#[derive(Debug, Clone)]
pub struct Solution {
    pub status: Status,
    /// Which initialisation gave it.
    pub init: u32,
    /// x_1..x_{KT}.
    pub path: Vec<State>,
    pub cost: f64,
    pub eq_violation: f64,
    pub ineq_violation: f64,
    /// Gauss–Newton iterations over every initialisation tried.
    pub iterations: u32,
    /// Merit evaluations (passes over the path) over every initialisation tried.
    pub evaluations: u32,
    pub history: Vec<IterRecord>,
    /// Lagrange multipliers at the returned path, per step (index t − 1), sorted by row:
    /// equalities (L = f + λᵀh_eq) and inequalities (κ ≥ 0, non-zero only where active). The
    /// first-order estimates λ + 2μh and max(0, κ + 2μg) of the last penalty; empty for a
    /// skeleton whose keyframes were infeasible.
    pub multipliers: Multipliers,
}

/// Per-step multipliers, sorted by row.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Multipliers {
    pub eq: Vec<Vec<(RowId, f64)>>,
    pub ineq: Vec<Vec<(RowId, f64)>>,
}

impl Multipliers {
    /// The multiplier of equality row `id` at step index i (t − 1); 0 if it has none.
    pub fn eq_of(&self, i: usize, id: RowId) -> f64 {
        lookup(&self.eq[i], id)
    }
    /// The multiplier of inequality row `id` at step index i; 0 where inactive.
    pub fn ineq_of(&self, i: usize, id: RowId) -> f64 {
        lookup(&self.ineq[i], id)
    }
    /// The multipliers of steps `from..` (a tail problem's).
    pub fn tail(&self, from: usize) -> Multipliers {
        Multipliers {
            eq: self.eq[from..].to_vec(),
            ineq: self.ineq[from..].to_vec(),
        }
    }
}

fn lookup(v: &[(RowId, f64)], id: RowId) -> f64 {
    v.binary_search_by_key(&id, |e| e.0)
        .map(|i| v[i].1)
        .unwrap_or(0.0)
}

/// Normal equations of the inner problem: JᵀJ and Jᵀρ.
struct Normal {
    h: BlockTridiagonal<NX>,
    g: Vec<State>,
}

impl Normal {
    fn new(n: usize) -> Self {
        Self {
            h: BlockTridiagonal::zeros(n),
            g: vec![State::zeros(); n],
        }
    }
    fn clear(&mut self) {
        self.h.clear();
        self.g.iter_mut().for_each(|v| v.fill(0.0));
    }
    /// The step cost's Gauss–Newton terms: half its (exact) Hessian and gradient, as the merit
    /// counts f_t once and each residual ρ as ρ²; i = t − 1.
    fn add_cost(&mut self, i: usize, f: &StepCost) {
        for j in 0..DOF {
            self.h.diag[i][(j, j)] += 0.5 * f.hess_cur();
            self.g[i][j] += 0.5 * f.grad[NX + j];
            if i > 0 {
                self.h.diag[i - 1][(j, j)] += 0.5 * f.hess_prev();
                self.h.lower[i - 1][(j, j)] += 0.5 * f.hess_cross();
                self.g[i - 1][j] += 0.5 * f.grad[j];
            }
        }
    }
    /// A residual ρ with gradient (a, b) with respect to (x_{t−1}, x_t); i = t − 1.
    fn add_row(
        &mut self,
        i: usize,
        rho: f64,
        grad: &nalgebra::SVector<f64, { 2 * NX }>,
        prev: bool,
    ) {
        let b = grad.fixed_rows::<NX>(NX);
        self.h.diag[i] += b * b.transpose();
        self.g[i] += b * rho;
        if prev && i > 0 {
            let a = grad.fixed_rows::<NX>(0);
            self.h.diag[i - 1] += a * a.transpose();
            self.h.lower[i - 1] += b * a.transpose();
            self.g[i - 1] += a * rho;
        }
    }
}

/// Violations of a path.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Violations {
    pub eq: f64,
    pub ineq: f64,
}

struct Evaluator<'a> {
    problem: &'a Problem,
    sc: StepConstraints,
    evaluations: u32,
}

/// Φ with the path's cost and violations, from one pass.
#[derive(Debug, Clone, Copy)]
struct Merit {
    phi: f64,
    cost: f64,
    eq: f64,
    ineq: f64,
}

impl<'a> Evaluator<'a> {
    /// Φ at `path` with penalty μ, with the path's cost and largest violations; fills
    /// `normal` when given. With `update = Some(μ_old)` the multipliers are first updated
    /// step by step from the rows at `path` (λ ← λ + 2μ_old h, κ ← max(0, κ + 2μ_old g)),
    /// so that an outer iteration's update and the next inner problem's first build take one
    /// pass over the path.
    fn merit(
        &mut self,
        path: &[State],
        mult: &mut Multipliers,
        mu: f64,
        update: Option<f64>,
        mut normal: Option<&mut Normal>,
    ) -> Merit {
        let p = self.problem;
        self.evaluations += 1;
        if let Some(n) = normal.as_deref_mut() {
            n.clear();
        }
        let sq = mu.sqrt();
        let mut phi = 0.0;
        let (mut cost, mut veq, mut vineq) = (0.0, 0.0f64, 0.0f64);
        for t in 1..=path.len() {
            let (xp, x) = (*p.prev(path, t), path[t - 1]);
            let i = t - 1;
            let f = p.step_cost(t, &xp, &x);
            cost += f.value;
            phi += f.value;
            if let Some(n) = normal.as_deref_mut() {
                n.add_cost(i, &f);
            }
            p.constraints_with(t, &xp, &x, None, normal.is_some(), &mut self.sc);
            if let Some(mu_old) = update {
                update_step(&self.sc, mult, i, mu_old);
            }
            for row in &self.sc.eq {
                veq = veq.max(row.value.abs());
                let l = lookup(&mult.eq[i], row.id);
                let rho = sq * (row.value + l / (2.0 * mu));
                phi += rho * rho;
                if let Some(n) = normal.as_deref_mut() {
                    n.add_row(i, rho, &(row.grad * sq), row.prev);
                }
            }
            for row in &self.sc.ineq {
                vineq = vineq.max(row.value);
                let k = lookup(&mult.ineq[i], row.id);
                let v = row.value + k / (2.0 * mu);
                if v > 0.0 {
                    let rho = sq * v;
                    phi += rho * rho;
                    if let Some(n) = normal.as_deref_mut() {
                        n.add_row(i, rho, &(row.grad * sq), row.prev);
                    }
                }
            }
        }
        Merit {
            phi,
            cost,
            eq: veq,
            ineq: vineq,
        }
    }
}

/// The multiplier update of step i from its rows.
fn update_step(sc: &StepConstraints, m: &mut Multipliers, i: usize, mu: f64) {
    let mut eq: Vec<(RowId, f64)> = sc
        .eq
        .iter()
        .map(|r| (r.id, lookup(&m.eq[i], r.id) + 2.0 * mu * r.value))
        .collect();
    eq.sort_by_key(|e| e.0);
    let mut ineq: Vec<(RowId, f64)> = sc
        .ineq
        .iter()
        .map(|r| {
            (
                r.id,
                (lookup(&m.ineq[i], r.id) + 2.0 * mu * r.value).max(0.0),
            )
        })
        .filter(|e| e.1 > 0.0)
        .collect();
    ineq.sort_by_key(|e| e.0);
    ineq.dedup_by_key(|e| e.0);
    m.eq[i] = eq;
    m.ineq[i] = ineq;
}

/// ∇_x of the Lagrangian Σ_t f_t + λᵀh + κᵀg at `path` (all variables x_1..x_N), and ∇f
/// alone, for stationarity checks of the multipliers.
pub fn lagrangian_gradient(
    problem: &Problem,
    path: &[State],
    mult: &Multipliers,
) -> (Vec<State>, Vec<State>) {
    let n = path.len();
    let mut gl = vec![State::zeros(); n];
    let mut gf = vec![State::zeros(); n];
    let mut sc = StepConstraints::default();
    for t in 1..=n {
        let i = t - 1;
        let (xp, x) = (*problem.prev(path, t), path[i]);
        let f = problem.step_cost(t, &xp, &x);
        gf[i] += f.grad_cur();
        if i > 0 {
            gf[i - 1] += f.grad.fixed_rows::<NX>(0);
        }
        problem.constraints(t, &xp, &x, None, &mut sc);
        let rows = sc
            .eq
            .iter()
            .map(|r| (r, lookup(&mult.eq[i], r.id)))
            .chain(sc.ineq.iter().map(|r| (r, lookup(&mult.ineq[i], r.id))));
        for (r, l) in rows {
            if l == 0.0 {
                continue;
            }
            gl[i] += r.grad.fixed_rows::<NX>(NX) * l;
            if i > 0 {
                gl[i - 1] += r.grad.fixed_rows::<NX>(0) * l;
            }
        }
    }
    for (a, b) in gl.iter_mut().zip(&gf) {
        *a += b;
    }
    (gl, gf)
}

/// The initial path of initialisation `init`.
pub fn initial_path(problem: &Problem, cfg: &SolverConfig, seed: u64, init: usize) -> Vec<State> {
    let mut x = problem.x0;
    if init > 0 {
        let (lo, hi) = q_limits();
        let mut rng = SplitMix64::new(seed ^ (init as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
        for j in 0..DOF {
            x[j] = (x[j] + cfg.init_noise_rad * rng.gaussian()).clamp(lo[j] + 1e-3, hi[j] - 1e-3);
        }
    }
    vec![x; problem.steps()]
}

/// Solves the program as LGP does, through its sequence bound: first the keyframes alone
/// (one step per phase: the phase-end configurations with every constraint that holds there,
/// costs between consecutive keyframes), which is a relaxation of the path problem. If no
/// initialisation finds feasible keyframes the skeleton is infeasible without solving the
/// path; otherwise initialisation 0 of the path is the keyframes interpolated (linearly in q;
/// s held within each mode), and further initialisations are home plus seeded noise.
pub fn solve(problem: &Problem, cfg: &SolverConfig, seed: u64) -> Solution {
    let kp = problem.keyframe_problem();
    // The keyframes only initialise the path: the first feasible ones will do.
    let kcfg = SolverConfig {
        inits: cfg.keyframe_inits,
        select: Select::First,
        ..cfg.clone()
    };
    let key = solve_restarts(
        &kp,
        &kcfg,
        |init| initial_path(&kp, cfg, seed, init),
        f64::INFINITY,
    );
    let keyframes: Vec<State> = key.path.clone();
    let interpolated = problem.interpolate_keyframes(&keyframes);
    if key.status != Status::Feasible {
        // Report the keyframe solution's path on the full problem.
        let mut ev = Evaluator {
            problem,
            sc: StepConstraints::default(),
            evaluations: 0,
        };
        let mut mult = Multipliers {
            eq: vec![Vec::new(); interpolated.len()],
            ineq: vec![Vec::new(); interpolated.len()],
        };
        let m = ev.merit(&interpolated, &mut mult, 1.0, None, None);
        return Solution {
            status: key.status,
            init: key.init,
            path: interpolated,
            cost: m.cost,
            eq_violation: m.eq,
            ineq_violation: m.ineq,
            iterations: key.iterations,
            evaluations: key.evaluations + 1,
            history: key.history,
            multipliers: Multipliers::default(),
        };
    }
    let mut s = solve_restarts(
        problem,
        cfg,
        |init| {
            if init == 0 {
                interpolated.clone()
            } else {
                initial_path(problem, cfg, seed, init)
            }
        },
        cfg.restart_below,
    );
    s.iterations += key.iterations;
    s.evaluations += key.evaluations;
    s
}

/// Runs initialisations in order while the best violation so far is below `restart_below`,
/// until one is feasible (`Select::First`) or through all of them (`Select::Cheapest`);
/// returns the best solution (feasible first, then by violation, feasible ones by cost).
fn solve_restarts(
    problem: &Problem,
    cfg: &SolverConfig,
    init_path: impl Fn(usize) -> Vec<State>,
    restart_below: f64,
) -> Solution {
    let mut best: Option<Solution> = None;
    let (mut iterations, mut evaluations) = (0, 0);
    for init in 0..cfg.inits.max(1) {
        let mut s = solve_from(problem, cfg, init_path(init), init as u32);
        iterations += s.iterations;
        evaluations += s.evaluations;
        s.iterations = iterations;
        s.evaluations = evaluations;
        let better = match &best {
            None => true,
            Some(b) => rank(&s) < rank(b),
        };
        let done = s.status == Status::Feasible && cfg.select == Select::First;
        if better {
            best = Some(s);
        } else if let Some(b) = best.as_mut() {
            b.iterations = iterations;
            b.evaluations = evaluations;
        }
        let closest = best
            .as_ref()
            .map_or(f64::INFINITY, |b| b.eq_violation.max(b.ineq_violation));
        // A NaN violation counts as far from feasible.
        let near = closest < restart_below;
        if done || !near {
            break;
        }
    }
    best.expect("at least one initialisation")
}

/// Orders solutions: feasible first (among them by cost alone: every one is within
/// tolerance), then by violation, then by cost.
fn rank(s: &Solution) -> (u8, f64, f64) {
    let status = match s.status {
        Status::Feasible => 0,
        Status::Infeasible => 1,
        Status::Numerical => 2,
    };
    let v = if s.status == Status::Feasible {
        0.0
    } else {
        s.eq_violation.max(s.ineq_violation)
    };
    (
        status,
        if v.is_finite() { v } else { f64::MAX },
        if s.cost.is_finite() { s.cost } else { f64::MAX },
    )
}

/// Runs the augmented Lagrangian from one initial path.
pub fn solve_from(problem: &Problem, cfg: &SolverConfig, path: Vec<State>, init: u32) -> Solution {
    let n = path.len();
    solve_from_with(
        problem,
        cfg,
        path,
        init,
        Multipliers {
            eq: vec![Vec::new(); n],
            ineq: vec![Vec::new(); n],
        },
        cfg.mu0,
    )
}

/// Refines a solution to a tight stationary point, from its path and multipliers: the same
/// augmented Lagrangian with inner loops run until a full step lowers Φ by less than 1e-10
/// relatively (or `max_inner` iterations), at penalty `mu`, for at most `rounds` outer iterations. The LGP stage stops as
/// soon as a solution is feasible; the cost-to-go needs multipliers that make the
/// Lagrangian stationary.
pub fn polish(
    problem: &Problem,
    cfg: &SolverConfig,
    s: &Solution,
    mu: f64,
    rounds: usize,
    max_inner: usize,
) -> Solution {
    let tight = SolverConfig {
        decrease_tol: 1e-10,
        step_tol: 1e-10,
        max_outer: rounds,
        max_inner,
        ..cfg.clone()
    };
    let mut out = solve_from_with(
        problem,
        &tight,
        s.path.clone(),
        s.init,
        s.multipliers.clone(),
        mu,
    );
    out.iterations += s.iterations;
    out.evaluations += s.evaluations;
    out
}

/// Gauss–Newton projection of a path onto its constraints, for a cost-to-go that needs the
/// path feasible to far below the solver's tolerance: the rows held at zero are the
/// equalities, the violated inequalities and the inequalities with a positive multiplier in
/// `mult` (complementarity). Each iteration takes the damped least-change step
/// (JᵀJ + λI) δ = −Jᵀc of the banded normal equations; a step that does not lower the sum of
/// squares of the held rows, or that leaves the largest equality or inequality violation
/// worse than the given path's, is undone and λ grows (Levenberg–Marquardt). Stops when the largest
/// held row is below `tol` or after `iterations` steps; returns the best path and its
/// violations.
pub fn project(
    problem: &Problem,
    path: &[State],
    mult: &Multipliers,
    iterations: usize,
    tol: f64,
) -> (Vec<State>, Violations) {
    let n = path.len();
    let mut sc = StepConstraints::default();
    let mut evaluate = |path: &[State], normal: &mut Normal| {
        normal.clear();
        let (mut held, mut squares, mut v) = (0.0f64, 0.0, Violations::default());
        for t in 1..=n {
            let i = t - 1;
            let (xp, x) = (*problem.prev(path, t), path[i]);
            problem.constraints(t, &xp, &x, None, &mut sc);
            for r in &sc.eq {
                v.eq = v.eq.max(r.value.abs());
                squares += r.value * r.value;
                normal.add_row(i, r.value, &r.grad, r.prev);
            }
            for r in &sc.ineq {
                v.ineq = v.ineq.max(r.value);
                if r.value > 0.0 || lookup(&mult.ineq[i], r.id) > 0.0 {
                    held = held.max(r.value.abs());
                    squares += r.value * r.value;
                    normal.add_row(i, r.value, &r.grad, r.prev);
                }
            }
        }
        (held.max(v.eq), squares, v)
    };
    let (mut best, mut normal, mut trial_normal) = (path.to_vec(), Normal::new(n), Normal::new(n));
    let (mut held, mut squares, mut v) = evaluate(&best, &mut normal);
    let v0 = v;
    let mut lambda = 1e-6;
    for _ in 0..iterations {
        if held < tol {
            break;
        }
        let Some(delta) = normal
            .h
            .cholesky_damped(lambda)
            .and_then(|c| c.solve(&normal.g))
        else {
            break;
        };
        let trial: Vec<State> = best.iter().zip(&delta).map(|(x, d)| x - d).collect();
        let (h, sq, tv) = evaluate(&trial, &mut trial_normal);
        // Gauss–Newton's own measure, the sum of squares of the held rows (rows that cannot
        // all be met leave their least-squares compromise), and neither kind of row worse
        // than the path came: a compromise that trades the equalities for the inequalities
        // is no projection.
        if sq < squares && tv.eq <= v0.eq.max(tol) && tv.ineq <= v0.ineq.max(tol) {
            (best, held, squares, v) = (trial, h, sq, tv);
            std::mem::swap(&mut normal, &mut trial_normal);
            lambda = (lambda * 0.1).max(1e-9);
        } else {
            lambda *= 100.0;
        }
    }
    (best, v)
}

fn solve_from_with(
    problem: &Problem,
    cfg: &SolverConfig,
    mut path: Vec<State>,
    init: u32,
    mult0: Multipliers,
    mu0: f64,
) -> Solution {
    let n = path.len();
    let mut ev = Evaluator {
        problem,
        sc: StepConstraints::default(),
        evaluations: 0,
    };
    let mut mult = mult0;
    let mut mu = mu0;
    let mut history = Vec::new();
    let mut iterations = 0u32;
    let mut status = Status::Infeasible;
    let mut normal = Normal::new(n);
    let mut trial_normal = Normal::new(n);
    let mut trial = path.clone();
    let mut last = Violations {
        eq: f64::INFINITY,
        ineq: f64::INFINITY,
    };
    let mut lambda = 1e-3;
    let mut current = ev.merit(&path, &mut mult, mu, None, Some(&mut normal));
    'outer: for outer in 0..cfg.max_outer {
        let mut phi = current.phi;
        let mut inner = 0u32;
        let mut converged = false;
        while (inner as usize) < cfg.max_inner {
            inner += 1;
            iterations += 1;
            // Damped Gauss–Newton step: (JᵀJ + λI) δ = −Jᵀρ.
            let mut step = None;
            for _ in 0..8 {
                if let Some(delta) = normal
                    .h
                    .cholesky_damped(lambda)
                    .and_then(|c| c.solve(&normal.g))
                {
                    step = Some(delta);
                    break;
                }
                lambda *= 10.0;
            }
            let Some(mut delta) = step else {
                status = Status::Numerical;
                break 'outer;
            };
            let largest = delta
                .iter()
                .flat_map(|d| d.iter())
                .fold(0.0f64, |m, v| m.max(v.abs()));
            if !largest.is_finite() {
                status = Status::Numerical;
                break 'outer;
            }
            let scale = if largest > cfg.max_step {
                cfg.max_step / largest
            } else {
                1.0
            };
            let mut slope = 0.0;
            for (d, g) in delta.iter_mut().zip(&normal.g) {
                *d *= -scale;
                slope += 2.0 * g.dot(d);
            }
            // Backtracking line search on Φ (Armijo); the full step also rebuilds.
            let mut alpha = 1.0;
            let mut accepted = false;
            for attempt in 0..12 {
                for (tr, (x, d)) in trial.iter_mut().zip(path.iter().zip(&delta)) {
                    *tr = x + d * alpha;
                }
                let build = if attempt == 0 {
                    Some(&mut trial_normal)
                } else {
                    None
                };
                let built = build.is_some();
                let m = ev.merit(&trial, &mut mult, mu, None, build);
                let phi_new = m.phi;
                if phi_new.is_finite() && phi_new <= phi + 1e-4 * alpha * slope {
                    let decrease = phi - phi_new;
                    std::mem::swap(&mut path, &mut trial);
                    if built {
                        std::mem::swap(&mut normal, &mut trial_normal);
                    } else {
                        ev.merit(&path, &mut mult, mu, None, Some(&mut normal));
                    }
                    current = m;
                    phi = phi_new;
                    accepted = true;
                    history.push(IterRecord {
                        init,
                        outer: outer as u32,
                        cost: m.cost,
                        eq_violation: m.eq,
                        ineq_violation: m.ineq,
                        mu,
                    });
                    // A full, lightly damped step that barely lowers Φ is at a stationary
                    // point; a tiny step because of heavy damping or backtracking is not.
                    let stationary = attempt == 0 && decrease < cfg.decrease_tol * phi.abs();
                    lambda = if attempt == 0 {
                        (lambda / 3.0).max(1e-9)
                    } else {
                        lambda * 3.0
                    };
                    if alpha * largest * scale < cfg.step_tol || stationary {
                        converged = true;
                    }
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted {
                // No decrease along the damped direction: a (local) minimum of Φ to the
                // line search's resolution, or a direction spoilt by too little damping.
                lambda *= 10.0;
                if lambda > 1e6 {
                    converged = true;
                }
            }
            if converged {
                break;
            }
        }
        let v = Violations {
            eq: current.eq,
            ineq: current.ineq,
        };
        let cost = current.cost;
        if !(v.eq.is_finite() && v.ineq.is_finite() && cost.is_finite()) {
            status = Status::Numerical;
            break;
        }
        if v.eq <= cfg.eq_tol && v.ineq <= cfg.ineq_tol && converged {
            status = Status::Feasible;
            break;
        }
        // Stagnation far from feasibility: the constraints cannot be met from here.
        let worst = v.eq.max(v.ineq);
        if outer >= cfg.stall_after
            && worst > 10.0 * cfg.eq_tol.max(cfg.ineq_tol)
            && worst > cfg.stall_ratio * last.eq.max(last.ineq)
        {
            break;
        }
        // The penalty grows only when the multipliers alone did not halve the violation.
        let mu_old = mu;
        if worst > 0.5 * last.eq.max(last.ineq) {
            mu *= cfg.mu_factor;
        }
        current = ev.merit(&path, &mut mult, mu, Some(mu_old), Some(&mut normal));
        last = v;
        lambda = lambda.max(1e-3);
    }
    let v = Violations {
        eq: current.eq,
        ineq: current.ineq,
    };
    // The multipliers' first-order update at the final path and penalty.
    let mut multipliers = mult.clone();
    ev.merit(&path, &mut multipliers, mu, Some(mu), None);
    Solution {
        status,
        init,
        multipliers,
        cost: problem.path_cost(&path),
        eq_violation: v.eq,
        ineq_violation: v.ineq,
        path,
        iterations,
        evaluations: ev.evaluations,
        history,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve_tests::{problem, wiggled_path};
    use world::Scene;

    /// The exported multipliers nearly make the Lagrangian stationary at feasible solutions
    /// (‖∇f + Σλ∇h + Σκ∇g‖∞ below half of ‖∇f‖∞ for every feasible skeleton of a scene, a
    /// twentieth at the median), and polished from them, to 1 % of ‖∇f‖∞.
    #[test]
    fn exported_multipliers_make_the_lagrangian_stationary() {
        let scene = Scene::new([-0.3, 0.45], [0.25, 0.3], 0.4, 0.45);
        let mut checked = 0;
        // ‖∇L‖∞ / ‖∇f‖∞ with the multipliers the solver exports (before any polish).
        let mut exported = Vec::new();
        for k in 0..10 {
            let p = problem(scene, k);
            let s = solve(&p, &SolverConfig::default(), 3);
            if s.status != Status::Feasible {
                continue;
            }
            checked += 1;
            let norm = |v: &[State]| {
                v.iter()
                    .flat_map(|x| x.iter())
                    .fold(0.0f64, |m, a| m.max(a.abs()))
            };
            let (gl, gf) = lagrangian_gradient(&p, &s.path, &s.multipliers);
            let (l0, f0) = (norm(&gl), norm(&gf));
            // The solver stops as soon as the path is feasible, so the exported multipliers
            // leave a residual; they must still account for most of the cost's gradient
            // (zero or wrong-signed multipliers leave all of it, a ratio of 1 or more).
            assert!(
                l0 < 0.5 * f0,
                "skeleton {k}: exported multipliers leave ∇L {l0:e} against ∇f {f0:e}"
            );
            exported.push(l0 / f0);
            // The LGP solver stops as soon as it is feasible; polished, the multipliers make
            // the Lagrangian stationary.
            let polished = polish(&p, &SolverConfig::default(), &s, 1e3, 3, 50);
            assert_eq!(
                polished.status,
                Status::Feasible,
                "skeleton {k}: polishing lost feasibility"
            );
            let (gl, gf) = lagrangian_gradient(&p, &polished.path, &polished.multipliers);
            let (l, f) = (norm(&gl), norm(&gf));
            println!(
                "skeleton {k}: |∇L| {l0:.2e} → {l:.2e} polished, |∇f| {f0:.2e} → {f:.2e}, cost {:.5} → {:.5}",
                s.cost, polished.cost
            );
            assert!(
                l < 1e-2 * f,
                "skeleton {k}: ∇L {l:e} against ∇f {f:e} after polishing"
            );
        }
        assert!(checked >= 3, "only {checked} feasible skeletons");
        let median = world::stats::percentile(&mut exported, 0.5);
        assert!(
            median < 0.05,
            "median ‖∇L‖/‖∇f‖ of the exported multipliers {median}"
        );
    }

    /// The normal equations' gradient Jᵀρ is half the merit's gradient: checked against
    /// central differences of Φ over the whole path (costs, AL rows, multipliers), for every
    /// skeleton.
    #[test]
    fn the_merit_gradient_matches_central_differences() {
        let scene = Scene::new([0.1, 0.45], [-0.05, 0.25], 0.6, 0.5);
        for k in 0..10 {
            let mut p = problem(scene, k);
            p.cfg.steps_per_phase = 3;
            let path = wiggled_path(&p, 0.2);
            let n = path.len();
            let mut ev = Evaluator {
                problem: &p,
                sc: StepConstraints::default(),
                evaluations: 0,
            };
            // Multipliers from one update at the wiggled path, so that they are non-zero.
            let mut mult = Multipliers {
                eq: vec![Vec::new(); n],
                ineq: vec![Vec::new(); n],
            };
            ev.merit(&path, &mut mult, 3.0, Some(3.0), None);
            let mu = 7.0;
            let mut normal = Normal::new(n);
            ev.merit(&path, &mut mult, mu, None, Some(&mut normal));
            let eps = 1e-6;
            let mut worst: f64 = 0.0;
            for i in 0..n {
                for v in 0..NX {
                    let (mut a, mut b) = (path.clone(), path.clone());
                    a[i][v] += eps;
                    b[i][v] -= eps;
                    let fd = (ev.merit(&a, &mut mult, mu, None, None).phi
                        - ev.merit(&b, &mut mult, mu, None, None).phi)
                        / (2.0 * eps);
                    let an = 2.0 * normal.g[i][v];
                    let err = (fd - an).abs() / (1.0 + an.abs());
                    worst = worst.max(err);
                }
            }
            assert!(
                worst < 1e-4,
                "skeleton {k}: largest relative gradient error {worst:e}"
            );
        }
    }
}
