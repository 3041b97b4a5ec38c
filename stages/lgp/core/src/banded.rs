//! Symmetric positive-definite block-tridiagonal systems, the shape of the Gauss–Newton normal
//! equations when every cost and constraint depends on (x_{t−1}, x_t) only (DESIGN.md §6).
//!
//! The matrix has diagonal blocks D_t (N × N) and sub-diagonal blocks L_t = A_{t+1,t}
//! (t = 0..T−2). A block Cholesky factorisation costs O(T N³) instead of the O(T³ N³) of a
//! dense one. Blocks are fixed-size (`SMatrix`), so the solver's inner loop allocates
//! nothing per block.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

/// A symmetric block-tridiagonal matrix.
#[derive(Debug, Clone)]
pub struct BlockTridiagonal<const N: usize> {
    /// Diagonal blocks, T of them.
    pub diag: Vec<SMatrix<f64, N, N>>,
    /// `lower[t]` is the block at (t + 1, t); T − 1 of them.
    pub lower: Vec<SMatrix<f64, N, N>>,
}

/// The factor: lower block-bidiagonal L with L Lᵀ = A.
#[derive(Debug, Clone)]
pub struct BlockCholesky<const N: usize> {
    diag: Vec<SMatrix<f64, N, N>>,
    lower: Vec<SMatrix<f64, N, N>>,
}

impl<const N: usize> BlockTridiagonal<N> {
    pub fn zeros(blocks: usize) -> Self {
        Self {
            diag: vec![SMatrix::zeros(); blocks],
            lower: vec![SMatrix::zeros(); blocks.saturating_sub(1)],
        }
    }

    pub fn blocks(&self) -> usize {
        self.diag.len()
    }

    /// Sets every block to zero, keeping the allocation.
    pub fn clear(&mut self) {
        self.diag.iter_mut().for_each(|d| d.fill(0.0));
        self.lower.iter_mut().for_each(|d| d.fill(0.0));
    }

    /// Adds λ to every diagonal entry (Levenberg–Marquardt damping).
    pub fn add_diagonal(&mut self, lambda: f64) {
        for d in &mut self.diag {
            for i in 0..N {
                d[(i, i)] += lambda;
            }
        }
    }

    /// The dense matrix (for tests and small problems).
    pub fn to_dense(&self) -> DMatrix<f64> {
        let t = self.blocks();
        let mut a = DMatrix::zeros(N * t, N * t);
        for (k, d) in self.diag.iter().enumerate() {
            a.view_mut((k * N, k * N), (N, N)).copy_from(d);
        }
        for (k, l) in self.lower.iter().enumerate() {
            a.view_mut(((k + 1) * N, k * N), (N, N)).copy_from(l);
            a.view_mut((k * N, (k + 1) * N), (N, N))
                .copy_from(&l.transpose());
        }
        a
    }

    /// y = A x.
    pub fn mul(&self, x: &[SVector<f64, N>]) -> Vec<SVector<f64, N>> {
        let mut y: Vec<SVector<f64, N>> = self.diag.iter().zip(x).map(|(d, xk)| d * xk).collect();
        for (k, l) in self.lower.iter().enumerate() {
            y[k + 1] += l * x[k];
            y[k] += l.transpose() * x[k + 1];
        }
        y
    }

    /// Block Cholesky; `None` if a pivot block is not positive definite.
    pub fn cholesky(&self) -> Option<BlockCholesky<N>> {
        self.cholesky_damped(0.0)
    }

    /// Block Cholesky of A + λI (without forming it).
    pub fn cholesky_damped(&self, lambda: f64) -> Option<BlockCholesky<N>> {
        let t = self.blocks();
        let mut diag: Vec<SMatrix<f64, N, N>> = Vec::with_capacity(t);
        let mut lower: Vec<SMatrix<f64, N, N>> = Vec::with_capacity(t.saturating_sub(1));
        for k in 0..t {
            let mut s = self.diag[k];
            for i in 0..N {
                s[(i, i)] += lambda;
            }
            if k > 0 {
                let c = &lower[k - 1];
                s -= c * c.transpose();
            }
            let lk = s.cholesky()?.l();
            if k + 1 < t {
                // C = A_{k+1,k} L_k⁻ᵀ, with L_k⁻¹ formed once (a static matrix product is
                // faster than N triangular solves).
                let inv = lower_inverse(&lk)?;
                lower.push(self.lower[k] * inv.transpose());
            }
            diag.push(lk);
        }
        Some(BlockCholesky { diag, lower })
    }
}

impl<const N: usize> BlockCholesky<N> {
    /// Solves A x = b.
    pub fn solve(&self, b: &[SVector<f64, N>]) -> Option<Vec<SVector<f64, N>>> {
        let t = self.diag.len();
        // Forward: L y = b.
        let mut y: Vec<SVector<f64, N>> = Vec::with_capacity(t);
        for k in 0..t {
            let mut r = b[k];
            if k > 0 {
                r -= self.lower[k - 1] * y[k - 1];
            }
            y.push(self.diag[k].solve_lower_triangular(&r)?);
        }
        // Backward: Lᵀ x = y.
        let mut x = vec![SVector::<f64, N>::zeros(); t];
        for k in (0..t).rev() {
            let mut r = y[k];
            if k + 1 < t {
                r -= self.lower[k].transpose() * x[k + 1];
            }
            x[k] = self.diag[k].tr_solve_lower_triangular(&r)?;
        }
        Some(x)
    }
}

/// The inverse of a lower-triangular matrix (forward substitution on the identity).
fn lower_inverse<const N: usize>(l: &SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>> {
    let mut inv = SMatrix::<f64, N, N>::zeros();
    for j in 0..N {
        let d = l[(j, j)];
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        inv[(j, j)] = 1.0 / d;
        for i in j + 1..N {
            let mut acc = 0.0;
            for k in j..i {
                acc += l[(i, k)] * inv[(k, j)];
            }
            inv[(i, j)] = -acc / l[(i, i)];
        }
    }
    Some(inv)
}

/// Stacks block vectors into one dense vector (tests, reports).
pub fn flatten<const N: usize>(x: &[SVector<f64, N>]) -> DVector<f64> {
    DVector::from_iterator(N * x.len(), x.iter().flat_map(|v| v.iter().copied()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        }
    }

    /// A random SPD block-tridiagonal matrix: JᵀJ + εI for a banded J.
    fn random<const N: usize>(blocks: usize, seed: u64) -> BlockTridiagonal<N> {
        let mut next = rng(seed);
        let mut a = BlockTridiagonal::<N>::zeros(blocks);
        // Each residual block depends on (x_{t−1}, x_t): J_t = [B_t, C_t].
        for t in 0..blocks {
            let c = SMatrix::<f64, N, N>::from_fn(|_, _| next());
            a.diag[t] += c.transpose() * c;
            if t > 0 {
                let b = SMatrix::<f64, N, N>::from_fn(|_, _| next());
                a.diag[t - 1] += b.transpose() * b;
                a.lower[t - 1] += c.transpose() * b;
            }
        }
        a.add_diagonal(1e-3);
        a
    }

    fn check<const N: usize>(blocks: usize) {
        let a = random::<N>(blocks, 7 + blocks as u64);
        let b: Vec<SVector<f64, N>> = (0..blocks)
            .map(|k| SVector::from_fn(|i, _| ((k * N + i) as f64 * 0.37).sin()))
            .collect();
        let x = a.cholesky().unwrap().solve(&b).unwrap();
        let (xf, bf) = (flatten(&x), flatten(&b));
        let dense = a.to_dense();
        let xd = dense.clone().cholesky().unwrap().solve(&bf);
        let rel = (&xf - &xd).norm() / xd.norm();
        assert!(rel < 1e-8, "{blocks}×{N}: relative difference {rel:e}");
        assert!(
            (flatten(&a.mul(&x)) - &bf).norm() < 1e-8 * bf.norm().max(1.0),
            "residual"
        );
        assert!(
            (&dense * &xf - flatten(&a.mul(&x))).norm() < 1e-9,
            "mul agrees with the dense matrix"
        );
    }

    #[test]
    fn block_cholesky_solves_like_a_dense_solve() {
        check::<3>(1);
        check::<4>(2);
        check::<15>(20);
        check::<16>(60);
    }

    #[test]
    fn an_indefinite_matrix_is_reported() {
        let mut a = random::<3>(5, 1);
        a.diag[2][(1, 1)] = -100.0;
        assert!(a.cholesky().is_none());
    }
}
