//! Symmetric positive-definite block-tridiagonal systems, the shape of the Gauss–Newton normal
//! equations when every cost and constraint depends on (x_{t−1}, x_t) only (DESIGN.md §6).
//!
//! The matrix has diagonal blocks D_t (n × n) and sub-diagonal blocks L_t = A_{t+1,t}
//! (n × n, t = 0..T−2). A block Cholesky factorisation costs O(T n³) instead of the O(T³ n³)
//! of a dense one.

use nalgebra::{DMatrix, DVector};

/// A symmetric block-tridiagonal matrix.
#[derive(Debug, Clone)]
pub struct BlockTridiagonal {
    pub n: usize,
    /// Diagonal blocks, T of them.
    pub diag: Vec<DMatrix<f64>>,
    /// `lower[t]` is the block at (t + 1, t); T − 1 of them.
    pub lower: Vec<DMatrix<f64>>,
}

/// The factor: lower block-bidiagonal L with L Lᵀ = A.
#[derive(Debug, Clone)]
pub struct BlockCholesky {
    diag: Vec<DMatrix<f64>>,
    lower: Vec<DMatrix<f64>>,
}

impl BlockTridiagonal {
    pub fn zeros(blocks: usize, n: usize) -> Self {
        Self { n, diag: vec![DMatrix::zeros(n, n); blocks], lower: vec![DMatrix::zeros(n, n); blocks.saturating_sub(1)] }
    }

    pub fn blocks(&self) -> usize {
        self.diag.len()
    }

    /// Adds λ to every diagonal entry (Levenberg–Marquardt damping).
    pub fn add_diagonal(&mut self, lambda: f64) {
        for d in &mut self.diag {
            for i in 0..self.n {
                d[(i, i)] += lambda;
            }
        }
    }

    /// The dense matrix (for tests and small problems).
    pub fn to_dense(&self) -> DMatrix<f64> {
        let (n, t) = (self.n, self.blocks());
        let mut a = DMatrix::zeros(n * t, n * t);
        for (k, d) in self.diag.iter().enumerate() {
            a.view_mut((k * n, k * n), (n, n)).copy_from(d);
        }
        for (k, l) in self.lower.iter().enumerate() {
            a.view_mut(((k + 1) * n, k * n), (n, n)).copy_from(l);
            a.view_mut((k * n, (k + 1) * n), (n, n)).copy_from(&l.transpose());
        }
        a
    }

    /// y = A x.
    pub fn mul(&self, x: &DVector<f64>) -> DVector<f64> {
        let n = self.n;
        let mut y = DVector::zeros(x.len());
        for (k, d) in self.diag.iter().enumerate() {
            let mut yk = y.rows_mut(k * n, n);
            yk += d * x.rows(k * n, n);
        }
        for (k, l) in self.lower.iter().enumerate() {
            let lo = l * x.rows(k * n, n);
            let up = l.transpose() * x.rows((k + 1) * n, n);
            let mut a = y.rows_mut((k + 1) * n, n);
            a += lo;
            let mut b = y.rows_mut(k * n, n);
            b += up;
        }
        y
    }

    /// Block Cholesky; `None` if a pivot block is not positive definite.
    pub fn cholesky(&self) -> Option<BlockCholesky> {
        let t = self.blocks();
        let mut diag: Vec<DMatrix<f64>> = Vec::with_capacity(t);
        let mut lower: Vec<DMatrix<f64>> = Vec::with_capacity(t.saturating_sub(1));
        for k in 0..t {
            let mut s = self.diag[k].clone();
            if k > 0 {
                let c: &DMatrix<f64> = &lower[k - 1];
                s -= c * c.transpose();
            }
            let lk = s.cholesky()?.l();
            if k + 1 < t {
                // C = A_{k+1,k} L_kᵀ⁻¹, i.e. solve L_k Cᵀ = A_{k+1,k}ᵀ.
                let ct = lk.solve_lower_triangular(&self.lower[k].transpose())?;
                lower.push(ct.transpose());
            }
            diag.push(lk);
        }
        Some(BlockCholesky { diag, lower })
    }
}

impl BlockCholesky {
    /// Solves A x = b.
    pub fn solve(&self, b: &DVector<f64>) -> Option<DVector<f64>> {
        let t = self.diag.len();
        let n = self.diag.first().map(|d| d.nrows()).unwrap_or(0);
        // Forward: L y = b.
        let mut y = DVector::zeros(b.len());
        for k in 0..t {
            let mut r = b.rows(k * n, n).into_owned();
            if k > 0 {
                r -= &self.lower[k - 1] * y.rows((k - 1) * n, n);
            }
            let yk = self.diag[k].solve_lower_triangular(&r)?;
            y.rows_mut(k * n, n).copy_from(&yk);
        }
        // Backward: Lᵀ x = y.
        let mut x = DVector::zeros(b.len());
        for k in (0..t).rev() {
            let mut r = y.rows(k * n, n).into_owned();
            if k + 1 < t {
                r -= self.lower[k].transpose() * x.rows((k + 1) * n, n);
            }
            let xk = self.diag[k].transpose().solve_upper_triangular(&r)?;
            x.rows_mut(k * n, n).copy_from(&xk);
        }
        Some(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random SPD block-tridiagonal matrix: JᵀJ + I for a banded J.
    fn random(blocks: usize, n: usize, seed: u64) -> BlockTridiagonal {
        let mut state = seed;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut a = BlockTridiagonal::zeros(blocks, n);
        // Each residual block depends on (x_{t−1}, x_t): J_t = [B_t, C_t].
        for t in 0..blocks {
            let c = DMatrix::from_fn(n, n, |_, _| next());
            a.diag[t] += c.transpose() * &c;
            if t > 0 {
                let b = DMatrix::from_fn(n, n, |_, _| next());
                a.diag[t - 1] += b.transpose() * &b;
                a.lower[t - 1] += c.transpose() * &b;
            }
        }
        a.add_diagonal(1e-3);
        a
    }

    #[test]
    fn block_cholesky_solves_like_a_dense_solve() {
        for (blocks, n) in [(1, 3), (2, 4), (20, 16), (60, 16)] {
            let a = random(blocks, n, 7 + blocks as u64);
            let b = DVector::from_fn(blocks * n, |i, _| (i as f64 * 0.37).sin());
            let x = a.cholesky().unwrap().solve(&b).unwrap();
            let dense = a.to_dense();
            let xd = dense.clone().cholesky().unwrap().solve(&b);
            let rel = (&x - &xd).norm() / xd.norm();
            assert!(rel < 1e-8, "{blocks}×{n}: relative difference {rel:e}");
            assert!((a.mul(&x) - &b).norm() < 1e-8 * b.norm().max(1.0), "residual");
            assert!((&dense * &x - a.mul(&x)).norm() < 1e-9, "mul agrees with the dense matrix");
        }
    }

    #[test]
    fn an_indefinite_matrix_is_reported() {
        let mut a = random(5, 3, 1);
        a.diag[2][(1, 1)] = -100.0;
        assert!(a.cholesky().is_none());
    }
}
