//! The one-step MPC problem of paper eq. 8 and noisy rollouts with it (DESIGN.md §7):
//!   min_{x_t} f_t(x_{t−1}, x_t) + V_{t+1}(x_t)  s.t. the step's constraints h_t = 0, g_t ≤ 0,
//! with V_{t+1} the KODP quadratic around the LGP solution, solved by sequential quadratic
//! programming: each QP (the cost's exact Hessian plus ∇²V_{t+1}, the constraints linearised
//! at the iterate, a box trust region) is solved by clarabel; the iterate starts from the
//! previous step's motion applied to x_{t−1} (warm start) and stops when the step is below
//! `tol`, or after a full step that only linear rows bind (that QP was exact: most steps
//! inside a phase take one QP).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use lgp::nlp::{NX, Problem, State, StepConstraints};
use lgp::rows::RowId;
use lgp::solver::Multipliers;
use world::DOF;
use world::collision::Body;
use world::rng::SplitMix64;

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
    /// Cost per unit of the elastic relaxation of the equalities (touch, grasp, attachment).
    pub elastic_eq: f64,
    /// An inequality row has an elastic σ in the QP when its value at the iterate is above
    /// −this (violated or nearly active); the others are hard rows (see [`ElasticQp`]). The
    /// default, 1e9, relaxes every row.
    pub elastic_band: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            max_sqp: 60,
            tol: 1e-6,
            trust: 0.2,
            gamma: 1e-8,
            elastic: 1e3,
            elastic_eq: 1e5,
            elastic_band: 1e9,
        }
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
    /// The step's rows active in the last solved QP (see [`ActiveRow`]): every equality,
    /// and the inequalities whose dual is above [`DUAL_ACTIVE`].
    pub active: Vec<ActiveRow>,
    /// The largest elastic relaxation σ of that QP (0 when no linearised row was relaxed).
    pub max_relaxation: f64,
    /// The last QP's step was taken whole (what the merit cut off is below the SQP
    /// tolerance), so that x_t** is its solution and `active` its KKT multipliers.
    pub full_step: bool,
}

/// A row active in the step's last QP: its id, its dual in clarabel's sign convention
/// (stationarity of the QP: Hδ + g + Σ_r dual_r a_r + box duals = 0; an inequality's dual is
/// ≥ 0), and its gradient with respect to x_t at the step's answer x_t**.
#[derive(Debug, Clone, PartialEq)]
pub struct ActiveRow {
    pub id: RowId,
    pub dual: f64,
    pub grad: State,
}

/// An inequality counts as active in a QP when its dual is above this (an interior-point
/// solver leaves inactive rows' duals at its tolerance, about 1e-9 here).
pub const DUAL_ACTIVE: f64 = 1e-7;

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
        Tail {
            x_star: &path[t - 1],
            value: ctg.value[t],
            gradient: &ctg.gradient[t],
            hessian: &ctg.hessian[t],
        }
    }
    pub fn eval(&self, x: &State) -> f64 {
        let d = x - self.x_star;
        self.value + self.gradient.dot(&d) + 0.5 * d.dot(&(self.hessian * d))
    }
}

/// The upper triangle of the δ-block `h` as an nv × nv CSC matrix (σ's columns empty).
fn csc_upper(nv: usize, h: &Block) -> CscMatrix<f64> {
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
    for j in 0..nv {
        for i in 0..=j.min(NX - 1) {
            if j < NX && h[(i, j)] != 0.0 {
                rowval.push(i);
                nzval.push(h[(i, j)]);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(nv, nv, colptr, rowval, nzval)
}

/// The elastic (ℓ1) QP in clarabel's form: min ½δᵀHδ + gᵀδ + ρ Σσ_i + ρ_h Σ(σ⁺_e + σ⁻_e)
/// s.t. A·(δ, σ) + s = b, s ∈ K. Variables: δ (NX), σ_i ≥ 0 per inequality within
/// `elastic_band` of active (by default every one), σ⁺_e, σ⁻_e ≥ 0 per equality. Rows: the
/// equalities a_e·δ − σ⁺_e + σ⁻_e = −h_e (zero cone), then (non-negative cone) the
/// inequalities a_i·δ [− σ_i] ≤ −g_i, σ ≥ 0, and the trust box |δ| ≤ trust. δ = 0 with σ = the
/// violations is feasible, so the QP is feasible whatever the linearisation (a noisy x_{t−1}
/// never makes it fail) as long as every violated row has its σ; a row the iterate meets
/// needs none for that, and keeping it hard leaves the step a descent direction of the ℓ1
/// merit. A narrow band makes a smaller QP but lets a satisfied row's linearisation block the
/// step that other rows need, and fewer rollouts complete (`tampkit bench mpc --against
/// mpc.elastic_band=…` compares).
struct ElasticQp {
    /// Variables: NX + σ's.
    nv: usize,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    q: Vec<f64>,
    cones: [SupportedConeT<f64>; 2],
}

impl ElasticQp {
    fn new(sc: &StepConstraints, grad: &State, trust: f64, cfg: &MpcConfig) -> Self {
        let (ne, ni) = (sc.eq.len(), sc.ineq.len());
        let elastic: Vec<usize> = (0..ni)
            .filter(|&i| sc.ineq[i].value > -cfg.elastic_band)
            .collect();
        let ns = elastic.len();
        let nv = NX + ns + 2 * ne;
        let m = ne + ni + ns + 2 * ne + 2 * NX;
        let (box_hi, box_lo) = (ne + ni + ns + 2 * ne, ne + ni + ns + 2 * ne + NX);
        let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
        let mut put = |r: usize, v: f64, rowval: &mut Vec<usize>| {
            rowval.push(r);
            nzval.push(v);
        };
        for j in 0..NX {
            for (r, row) in sc
                .eq
                .iter()
                .enumerate()
                .chain(sc.ineq.iter().enumerate().map(|(i, row)| (ne + i, row)))
            {
                let v = row.grad[NX + j];
                if v != 0.0 {
                    put(r, v, &mut rowval);
                }
            }
            put(box_hi + j, 1.0, &mut rowval);
            put(box_lo + j, -1.0, &mut rowval);
            colptr.push(rowval.len());
        }
        for (k, &i) in elastic.iter().enumerate() {
            put(ne + i, -1.0, &mut rowval);
            put(ne + ni + k, -1.0, &mut rowval);
            colptr.push(rowval.len());
        }
        for (sign, first) in [(-1.0, ne + ni + ns), (1.0, ne + ni + ns + ne)] {
            for e in 0..ne {
                put(e, sign, &mut rowval);
                put(first + e, -1.0, &mut rowval);
                colptr.push(rowval.len());
            }
        }
        let a = CscMatrix::new(m, nv, colptr, rowval, nzval);
        let mut b = Vec::with_capacity(m);
        b.extend(sc.eq.iter().map(|r| -r.value));
        b.extend(sc.ineq.iter().map(|r| -r.value));
        b.extend(std::iter::repeat_n(0.0, ns + 2 * ne));
        b.extend(std::iter::repeat_n(trust, 2 * NX));
        let mut q: Vec<f64> = grad.iter().copied().collect();
        q.extend(std::iter::repeat_n(cfg.elastic, ns));
        q.extend(std::iter::repeat_n(cfg.elastic_eq, 2 * ne));
        let cones = [
            SupportedConeT::ZeroConeT(ne),
            SupportedConeT::NonnegativeConeT(ni + ns + 2 * ne + 2 * NX),
        ];
        ElasticQp { nv, a, b, q, cones }
    }
}

/// A collision row's body pair.
type Pair = (Body, Body);

/// The collision penetration, max(0, margin − d), per body pair at x_{t−1} under step t's
/// mode: (pair, penetration).
fn penetrations(p: &Problem, t: usize, x: &State) -> Vec<(Pair, f64)> {
    let mut sc = StepConstraints::default();
    p.constraints_with(t, x, x, None, false, &mut sc);
    sc.ineq
        .iter()
        .filter(|r| r.value > 0.0)
        .filter_map(|r| Some((r.id.pair_at_step()?, r.value)))
        .collect()
}

/// What step t's one-step problem takes from the nominal path; a function of the path and its
/// multipliers alone, computed once per solution (with its cost-to-go, `mpc_stage::prepare`).
#[derive(Debug, Clone, Default)]
pub struct NominalStep {
    /// The penetrations of the nominal x*_{t−1} (which may itself sit at d < margin: a stick
    /// resting on the table at the step that lifts it).
    penetrations: Vec<(Pair, f64)>,
    /// See [`nominal_slack`].
    slack: Vec<(RowId, f64)>,
}

impl NominalStep {
    /// Step t's, with the solution's multipliers `mult`.
    pub fn of(p: &Problem, path: &[State], mult: &Multipliers, t: usize) -> Self {
        let (xp, x) = (p.prev(path, t), &path[t - 1]);
        NominalStep {
            penetrations: penetrations(p, t, xp),
            slack: nominal_slack(p, t, xp, x, mult),
        }
    }
    /// Every step's of a path.
    pub fn all(p: &Problem, path: &[State], mult: &Multipliers) -> Vec<Self> {
        (1..=path.len())
            .map(|t| NominalStep::of(p, path, mult, t))
            .collect()
    }
}

/// The collision penetration per body pair that the noise added to x_{t−1} over the nominal
/// x*_{t−1}: (pair, extra penetration).
fn inherited_penetrations(
    p: &Problem,
    t: usize,
    x_prev: &State,
    nominal: &NominalStep,
) -> Vec<(Pair, f64)> {
    let mut noisy = penetrations(p, t, x_prev);
    for (pair, pen) in &mut noisy {
        *pen -= nominal
            .penetrations
            .iter()
            .find(|(q, _)| q == pair)
            .map_or(0.0, |n| n.1);
    }
    noisy.retain(|(_, pen)| *pen > 0.0);
    noisy
}

/// The rows the nominal step (x*_{t−1}, x*_t) does not meet as the cost-to-go has them, with
/// their values: the rows it violates, and the inequalities with a multiplier (active in the
/// cost-to-go, whose tilt counts on their force) that it leaves inactive. The refined path
/// meets its rows to 1e-9 wherever they can be met; what is left is a row the path cannot
/// meet and the LGP accepted within its tolerance (1e-3): the interior points of the step
/// that lifts the stick, next to the grasp where it rests on the table closer than the
/// stick–table margin, a grasp equality the projection's steps could not take further without
/// breaking that row, or two interior points of one step the projection cannot bring to zero
/// together. The one-step problem holds such a row at the nominal's own level, so that the
/// nominal is a KKT point of it with the cost-to-go's multipliers: a violated row is loosened
/// to it, an inactive one with a multiplier tightened to it (otherwise its share of the tilt
/// pushes the step along the row's flat side, 1e-3 rad at a grasp).
fn nominal_slack(
    p: &Problem,
    t: usize,
    x_prev_star: &State,
    x_star: &State,
    mult: &Multipliers,
) -> Vec<(RowId, f64)> {
    let mut sc = StepConstraints::default();
    p.constraints_with(t, x_prev_star, x_star, None, false, &mut sc);
    let eq = sc
        .eq
        .iter()
        .filter(|r| r.value != 0.0)
        .map(|r| (r.id, r.value));
    let held =
        |r: &&lgp::nlp::Row| r.value > 0.0 || (r.value != 0.0 && mult.ineq_of(t - 1, r.id) > 0.0);
    sc.ineq
        .iter()
        .filter(held)
        .map(|r| (r.id, r.value))
        .chain(eq)
        .collect()
}

/// Adds `sign` × the nominal slack to the rows it names.
fn shift_by_slack(sc: &mut StepConstraints, nominal: &[(RowId, f64)], sign: f64) {
    if nominal.is_empty() {
        return;
    }
    for r in sc.eq.iter_mut().chain(sc.ineq.iter_mut()) {
        if let Some(&(_, v)) = nominal.iter().find(|(q, _)| *q == r.id) {
            r.value += sign * v;
        }
    }
}

/// The step's constraints at x with every interior collision row shifted by the share of
/// x_{t−1}'s own penetration of that pair that the straight joint-space interpolation carries
/// to it (weight w on x_{t−1}): noise that put a finger 2 cm into the stick leaves the interior
/// points next to x_{t−1} inside it whatever x_t is, and no x_t may be asked to undo that. The
/// rows then bound the penetration the step adds.
/// `grad`: whether the rows' gradients are wanted (not for merit evaluations).
/// `nominal`: the rows that the nominal step (x*_{t−1}, x*_t) does not meet as the cost-to-go
/// has them (violated, or inactive with a multiplier), with their values there (see
/// [`nominal_slack`]); they are held to that level.
#[allow(clippy::too_many_arguments)] // the step's states, its two shifts and the output buffer
fn step_constraints(
    p: &Problem,
    t: usize,
    x_prev: &State,
    x: &State,
    inherited: &[(Pair, f64)],
    nominal: &[(RowId, f64)],
    grad: bool,
    sc: &mut StepConstraints,
) {
    p.constraints_with(t, x_prev, x, None, grad, sc);
    shift_by_slack(sc, nominal, -1.0);
    if inherited.is_empty() {
        return;
    }
    let n = p.cfg.collision_substeps as f64;
    for r in sc.ineq.iter_mut() {
        let Some((pair, k)) = r.id.interior_pair() else {
            continue;
        };
        if let Some(&(_, pen)) = inherited.iter().find(|(q, _)| *q == pair) {
            r.value -= (1.0 - k as f64 / (n + 1.0)) * pen;
        }
    }
}

/// A nonlinear row counts as inactive in the QP when its linearisation at δ is below −this.
const EXACT_MARGIN: f64 = 1e-9;

/// Solves step t from `x_prev`, starting at `x_init`.
pub fn one_step(
    p: &Problem,
    t: usize,
    x_prev: &State,
    x_init: &State,
    tail: &Tail<'_>,
    nominal_step: &NominalStep,
    cfg: &MpcConfig,
) -> StepResult {
    let mut x = *x_init;
    let mut sc = StepConstraints::default();
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .build()
        .expect("clarabel settings");
    let mut iterations = 0;
    let mut qp_solved = true;
    let mut trust = cfg.trust;
    let inherited = inherited_penetrations(p, t, x_prev, nominal_step);
    let nominal = &nominal_step.slack;
    // The last solved QP's active rows (by id, with their duals) and largest relaxation.
    let mut duals: Vec<(RowId, f64)> = Vec::new();
    let mut max_relaxation = 0.0f64;
    let mut full_step = false;
    for _ in 0..cfg.max_sqp {
        iterations += 1;
        // The objective's gradient and Hessian at x (the cost is quadratic in x_t).
        let f = p.step_cost(t, x_prev, &x);
        let mut hess: Block = *tail.hessian;
        let grad: State = tail.gradient + tail.hessian * (x - tail.x_star) + f.grad_cur();
        for j in 0..DOF {
            hess[(j, j)] += f.hess_cur();
        }
        for k in 0..NX {
            hess[(k, k)] += cfg.gamma;
        }
        step_constraints(p, t, x_prev, &x, &inherited, nominal, true, &mut sc);
        let qp = ElasticQp::new(&sc, &grad, trust, cfg);
        let pm = csc_upper(qp.nv, &hess);
        let Ok(mut solver) =
            DefaultSolver::new(&pm, &qp.q, &qp.a, &qp.b, &qp.cones, settings.clone())
        else {
            qp_solved = false;
            break;
        };
        solver.solve();
        qp_solved = matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        );
        if !qp_solved {
            break;
        }
        let delta = State::from_iterator(solver.solution.x.iter().take(NX).copied());
        let z = &solver.solution.z;
        duals.clear();
        duals.extend(sc.eq.iter().enumerate().map(|(e, r)| (r.id, z[e])));
        duals.extend(
            sc.ineq
                .iter()
                .enumerate()
                .filter(|&(i, _)| z[sc.eq.len() + i] > DUAL_ACTIVE)
                .map(|(i, r)| (r.id, z[sc.eq.len() + i])),
        );
        max_relaxation = solver.solution.x[NX..]
            .iter()
            .fold(0.0f64, |m, v| m.max(*v));
        // Whether the QP's solution is the step's exact minimiser: its nonlinear rows all
        // strictly inactive at δ and without a dual (an interior-point solver gives a row a
        // dual of 1e-2 at a slack of 1e-9: such a row binds, and its curvature moves the
        // answer), nothing relaxed, the trust box not reached (the stop below).
        let exact = sc.eq.iter().all(|r| r.id.is_linear())
            && sc.ineq.iter().enumerate().all(|(i, r)| {
                r.id.is_linear()
                    || (r.value + r.grad.fixed_rows::<NX>(NX).dot(&delta) < -EXACT_MARGIN
                        && z[sc.eq.len() + i] <= DUAL_ACTIVE)
            })
            && solver.solution.x[NX..].iter().all(|s| *s <= 1e-10)
            && delta.amax() < 0.999 * trust;
        // Backtracking on the ℓ1 merit f + V + ρ_h Σ|h| + ρ Σ max(0, g), the QP's own elastic
        // weights (its multipliers are bounded by them, so the merit is exact), so that
        // conflicting linearisations cannot make the iteration cycle.
        let merit_of = |x: &State, sc: &StepConstraints| {
            let eq: f64 = sc.eq.iter().map(|r| r.value.abs()).sum();
            let ineq: f64 = sc.ineq.iter().map(|r| r.value.max(0.0)).sum();
            p.cost(t, x_prev, x) + tail.eval(x) + cfg.elastic_eq * eq + cfg.elastic * ineq
        };
        // At x from the rows the QP was built from; trial points without gradients.
        let m0 = merit_of(&x, &sc);
        let merit = |x: &State, sc: &mut StepConstraints| {
            step_constraints(p, t, x_prev, x, &inherited, nominal, false, sc);
            merit_of(x, sc)
        };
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
        // What of the QP's step was not taken; below the SQP tolerance it counts as taken.
        let left = if moved { 1.0 - alpha } else { 1.0 };
        full_step = left * delta.amax() < cfg.tol;
        if !moved {
            // The linearisation is poor this far out: a smaller trust region.
            trust = 0.25 * delta.amax().min(trust);
            if trust < cfg.tol {
                break;
            }
            continue;
        }
        if (delta * alpha).amax() < cfg.tol {
            break;
        }
        // A full step of an exact QP that leaves the nonlinear rows inactive at the new point
        // (`sc` holds its rows) is the solution: the cost is quadratic and the QP has its exact
        // Hessian, so the point is a KKT point of the step with the linear rows' multipliers.
        // Another QP would only confirm it (most steps inside a phase end here, after one).
        if exact && alpha == 1.0 && sc.ineq.iter().all(|r| r.id.is_linear() || r.value < 0.0) {
            break;
        }
    }
    // Reported against the rows themselves, not the nominal's slack; the gradients at x for
    // the active rows.
    step_constraints(p, t, x_prev, &x, &inherited, &[], true, &mut sc);
    let active = duals
        .iter()
        .filter_map(|&(id, dual)| {
            let row = sc.eq.iter().chain(sc.ineq.iter()).find(|r| r.id == id)?;
            Some(ActiveRow {
                id,
                dual,
                grad: row.grad.fixed_rows::<NX>(NX).into_owned(),
            })
        })
        .collect();
    let eq_violation = sc.eq.iter().fold(0.0f64, |m, r| m.max(r.value.abs()));
    // Interior collision points of the step are reported apart (beyond their inherited share).
    let ineq_violation = sc
        .ineq
        .iter()
        .filter(|r| r.id.interior_pair().is_none())
        .fold(0.0f64, |m, r| m.max(r.value));
    let interior_violation = sc
        .ineq
        .iter()
        .filter(|r| r.id.interior_pair().is_some())
        .fold(0.0f64, |m, r| m.max(r.value));
    StepResult {
        x,
        sqp_iterations: iterations,
        eq_violation,
        ineq_violation,
        interior_violation,
        qp_solved,
        active,
        max_relaxation,
        full_step,
    }
}

/// One rollout: from x_0, Gaussian noise of `noise_std` on q before every step, then the
/// one-step problem. `x_prev` of step t is the noisy state.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// (noisy x_{t−1}, x_t) per step.
    pub steps: Vec<(State, StepResult)>,
    /// Wall time of each one-step solve (ms).
    pub step_ms: Vec<f64>,
    pub final_touch_m: f64,
    pub max_violation: f64,
}

/// `nominal_steps`: [`NominalStep::all`] of the path.
pub fn rollout(
    p: &Problem,
    path: &[State],
    ctg: &CostToGo,
    nominal_steps: &[NominalStep],
    noise_std: f64,
    seed: u64,
    cfg: &MpcConfig,
) -> Rollout {
    let mut noise = SplitMix64::new(seed);
    let mut x = p.x0;
    let mut steps = Vec::with_capacity(path.len());
    let mut step_ms = Vec::with_capacity(path.len());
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
        let started = std::time::Instant::now();
        let r = one_step(
            p,
            t,
            &xp,
            &init,
            &Tail::of(ctg, path, t),
            &nominal_steps[t - 1],
            cfg,
        );
        step_ms.push(started.elapsed().as_secs_f64() * 1e3);
        max_violation = max_violation.max(r.eq_violation).max(r.ineq_violation);
        if t == path.len() {
            p.constraints(t, &xp, &r.x, None, &mut sc);
            final_touch_m = sc.touch_distance_m.unwrap_or(f64::NAN);
        }
        x = r.x;
        steps.push((xp, r));
    }
    Rollout {
        steps,
        step_ms,
        final_touch_m,
        max_violation,
    }
}
