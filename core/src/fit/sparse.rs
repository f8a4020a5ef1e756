//! Sparse symmetric positive definite systems: a factor-once, solve-many Cholesky over
//! `faer`'s sparse `LLᵀ` (it picks a supernodal or simplicial factorization and a
//! fill-reducing ordering), and the texel grid graph whose Laplacian the fitter's smooth
//! problems are built from — the Laplace solve of the initial geometry (paper Sec. 6.1)
//! and the "large steps" system `(I + λL) x = u` of the height refinement (Nicolet et al.
//! 2021).
//!
//! Matrices come in as triplets `(row, column, value)` of the *full* symmetric matrix
//! (both triangles, duplicates summed), the natural output of assembling per-edge and
//! per-texel terms; they are checked (indices in range, finite values, symmetric) before
//! factoring, so a malformed system is an error, not a wrong answer.

use super::FitError;
use faer::linalg::solvers::SolveCore;
use faer::sparse::linalg::solvers::Llt;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, MatMut, Side};

/// Relative tolerance of the symmetry check: `|a_ij − a_ji| ≤ tol · max(|a_ij|, |a_ji|)`.
const SYMMETRY_TOL: f64 = 1e-12;

/// A sparse SPD matrix factored as `LLᵀ`, ready to solve any number of right-hand sides.
#[derive(Debug, Clone)]
pub struct SpdSolver {
    n: usize,
    llt: Llt<usize, f64>,
}

impl SpdSolver {
    /// Factors the `n × n` symmetric matrix given by `triplets` (both triangles,
    /// duplicates summed). [`FitError::Solve`] if an index is out of range, a value is not
    /// finite, the triplets are not symmetric, or the factorization meets a non-positive
    /// pivot. There is no rank test: a positive *semi*-definite matrix (a bare Laplacian)
    /// may factor with a round-off-sized last pivot, so callers add the diagonal term that
    /// makes their system definite.
    pub fn factor(n: usize, triplets: &[(usize, usize, f64)]) -> Result<SpdSolver, FitError> {
        if n == 0 {
            return Err(FitError::Solve("empty system (0 unknowns)".into()));
        }
        for &(r, c, v) in triplets {
            if r >= n || c >= n {
                return Err(FitError::Solve(format!(
                    "entry ({r}, {c}) is outside the {n} × {n} matrix"
                )));
            }
            if !v.is_finite() {
                return Err(FitError::Solve(format!("entry ({r}, {c}) is {v}")));
            }
        }
        let merged = merge(triplets);
        check_symmetric(&merged)?;
        let lower: Vec<Triplet<usize, usize, f64>> = merged
            .iter()
            .filter(|&&(r, c, _)| r >= c)
            .map(|&(r, c, v)| Triplet::new(r, c, v))
            .collect();
        let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &lower)
            .map_err(|e| FitError::Solve(format!("assembling the matrix: {e:?}")))?;
        let llt = a.sp_cholesky(Side::Lower).map_err(|e| {
            FitError::Solve(format!(
                "the {n} × {n} matrix is not positive definite ({e:?})"
            ))
        })?;
        Ok(SpdSolver { n, llt })
    }

    /// Number of unknowns.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Overwrites `rhs` (length [`SpdSolver::n`]) with the solution `x` of `A x = rhs`.
    pub fn solve_in_place(&self, rhs: &mut [f64]) -> Result<(), FitError> {
        if rhs.len() != self.n {
            return Err(FitError::Solve(format!(
                "right-hand side has {} entries, the system {}",
                rhs.len(),
                self.n
            )));
        }
        let n = self.n;
        let m = MatMut::from_column_major_slice_mut(rhs, n, 1);
        self.llt.solve_in_place_with_conj(Conj::No, m);
        if rhs.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(FitError::Solve("the solution is not finite".into()))
        }
    }
}

/// Triplets sorted by `(row, column)` with duplicates summed.
fn merge(triplets: &[(usize, usize, f64)]) -> Vec<(usize, usize, f64)> {
    let mut t = triplets.to_vec();
    t.sort_unstable_by_key(|&(r, c, _)| (r, c));
    let mut out: Vec<(usize, usize, f64)> = Vec::with_capacity(t.len());
    for (r, c, v) in t {
        match out.last_mut() {
            Some(last) if last.0 == r && last.1 == c => last.2 += v,
            _ => out.push((r, c, v)),
        }
    }
    out
}

/// Checks that the strictly lower and strictly upper entries mirror each other (exact
/// zeros may be missing on either side).
fn check_symmetric(merged: &[(usize, usize, f64)]) -> Result<(), FitError> {
    let mut lower: Vec<(usize, usize, f64)> = merged
        .iter()
        .filter(|&&(r, c, v)| r > c && v != 0.0)
        .map(|&(r, c, v)| (c, r, v))
        .collect();
    let upper: Vec<(usize, usize, f64)> = merged
        .iter()
        .filter(|&&(r, c, v)| r < c && v != 0.0)
        .copied()
        .collect();
    lower.sort_unstable_by_key(|&(r, c, _)| (r, c));
    let asym = |r: usize, c: usize| {
        FitError::Solve(format!(
            "the matrix is not symmetric: entries ({r}, {c}) and ({c}, {r}) differ"
        ))
    };
    if lower.len() != upper.len() {
        // Find a witness for the message.
        for &(r, c, _) in &upper {
            if lower
                .binary_search_by_key(&(r, c), |&(a, b, _)| (a, b))
                .is_err()
            {
                return Err(asym(r, c));
            }
        }
        for &(r, c, _) in &lower {
            if upper
                .binary_search_by_key(&(r, c), |&(a, b, _)| (a, b))
                .is_err()
            {
                return Err(asym(r, c));
            }
        }
        return Err(FitError::Solve("the matrix is not symmetric".into()));
    }
    for (&(r, c, v), &(r2, c2, v2)) in upper.iter().zip(&lower) {
        if (r, c) != (r2, c2) {
            return Err(asym(r.min(r2), c.min(c2)));
        }
        if (v - v2).abs() > SYMMETRY_TOL * v.abs().max(v2.abs()) {
            return Err(asym(r, c));
        }
    }
    Ok(())
}

/// The 4-neighbour graph of a texel grid restricted to its *active* texels, with a
/// numbering of the active texels as unknowns `0..len()` (row-major order).
#[derive(Debug, Clone, PartialEq)]
pub struct GridGraph {
    pub width: usize,
    pub height: usize,
    /// Unknown number of each texel (`j · width + i`), `None` where inactive.
    index: Vec<Option<u32>>,
    /// Texel of each unknown.
    texels: Vec<u32>,
}

impl GridGraph {
    /// The graph of the texels where `active` (row-major, `width · height` entries) is
    /// true; texels beyond the end of `active` are inactive, extra entries are ignored.
    pub fn new(width: usize, height: usize, active: &[bool]) -> Self {
        let n = width * height;
        let mut index = vec![None; n];
        let mut texels = Vec::new();
        for (t, slot) in index.iter_mut().enumerate() {
            if active.get(t).copied().unwrap_or(false) {
                *slot = Some(texels.len() as u32);
                texels.push(t as u32);
            }
        }
        GridGraph {
            width,
            height,
            index,
            texels,
        }
    }

    /// The graph of every texel of the grid.
    pub fn full(width: usize, height: usize) -> Self {
        Self::new(width, height, &vec![true; width * height])
    }

    /// Number of unknowns (active texels).
    pub fn len(&self) -> usize {
        self.texels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.texels.is_empty()
    }

    /// The unknown of texel `texel` (`j · width + i`), `None` if inactive or outside.
    pub fn unknown(&self, texel: usize) -> Option<usize> {
        self.index.get(texel).copied().flatten().map(|k| k as usize)
    }

    /// The texel (`j · width + i`) of unknown `k` (`k < len()`).
    pub fn texel(&self, k: usize) -> usize {
        self.texels[k] as usize
    }

    /// Each edge `(a, b)`, `a < b`, between 4-neighbouring active texels, as unknowns.
    pub fn edges(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::with_capacity(2 * self.len());
        for (k, &t) in self.texels.iter().enumerate() {
            let t = t as usize;
            let (i, j) = (t % self.width, t / self.width);
            if i + 1 < self.width {
                if let Some(b) = self.unknown(t + 1) {
                    out.push((k, b));
                }
            }
            if j + 1 < self.height {
                if let Some(b) = self.unknown(t + self.width) {
                    out.push((k, b));
                }
            }
        }
        out
    }

    /// The combinatorial graph Laplacian `L` over the active texels (degree on the
    /// diagonal, −1 per edge, both triangles), as triplets for [`SpdSolver::factor`].
    /// Every unknown gets a diagonal entry (0 for an isolated texel), so adding `I`,
    /// a weighted diagonal, or `λ`·these triplets keeps the pattern complete. `L` is only
    /// positive *semi*-definite: add a diagonal term before factoring.
    pub fn laplacian_triplets(&self) -> Vec<(usize, usize, f64)> {
        let edges = self.edges();
        let mut degree = vec![0.0f64; self.len()];
        let mut out = Vec::with_capacity(self.len() + 2 * edges.len());
        for &(a, b) in &edges {
            degree[a] += 1.0;
            degree[b] += 1.0;
            out.push((a, b, -1.0));
            out.push((b, a, -1.0));
        }
        out.extend(degree.iter().enumerate().map(|(k, &d)| (k, k, d)));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense Cholesky solve (reference).
    fn dense_solve(n: usize, t: &[(usize, usize, f64)], b: &[f64]) -> Vec<f64> {
        let mut a = vec![0.0; n * n];
        for &(r, c, v) in t {
            a[r * n + c] += v;
        }
        // Gaussian elimination without pivoting (SPD).
        let mut x = b.to_vec();
        for k in 0..n {
            for r in k + 1..n {
                let f = a[r * n + k] / a[k * n + k];
                for c in k..n {
                    a[r * n + c] -= f * a[k * n + c];
                }
                x[r] -= f * x[k];
            }
        }
        for k in (0..n).rev() {
            let mut s = x[k];
            for c in k + 1..n {
                s -= a[k * n + c] * x[c];
            }
            x[k] = s / a[k * n + k];
        }
        x
    }

    #[test]
    fn screened_laplacian_matches_dense_reference() {
        // An irregular active set on a 7 × 6 grid; (I + 0.7 L) with duplicates in the
        // triplets (the identity given as two halves).
        let (w, h) = (7, 6);
        let active: Vec<bool> = (0..w * h).map(|t| (t * 7 + 3) % 5 != 0).collect();
        let g = GridGraph::new(w, h, &active);
        assert_eq!(g.len(), active.iter().filter(|&&a| a).count());
        let mut t: Vec<_> = g
            .laplacian_triplets()
            .into_iter()
            .map(|(r, c, v)| (r, c, 0.7 * v))
            .collect();
        for k in 0..g.len() {
            t.push((k, k, 0.5));
            t.push((k, k, 0.5));
        }
        let b: Vec<f64> = (0..g.len()).map(|k| ((k * 13) % 7) as f64 - 3.0).collect();
        let s = SpdSolver::factor(g.len(), &t).unwrap();
        assert_eq!(s.n(), g.len());
        let mut x = b.clone();
        s.solve_in_place(&mut x).unwrap();
        let x_ref = dense_solve(g.len(), &t, &b);
        for (a, r) in x.iter().zip(&x_ref) {
            assert!((a - r).abs() < 1e-10, "{a} vs {r}");
        }
        // Solve many: a second right-hand side on the same factor.
        let mut y = vec![1.0; g.len()];
        s.solve_in_place(&mut y).unwrap();
        let y_ref = dense_solve(g.len(), &t, &vec![1.0; g.len()]);
        // (I + λL) 1 = 1.
        for (a, r) in y.iter().zip(&y_ref) {
            assert!((a - 1.0).abs() < 1e-10 && (r - 1.0).abs() < 1e-10);
        }
        // Index round trip.
        for k in 0..g.len() {
            assert_eq!(g.unknown(g.texel(k)), Some(k));
        }
        assert_eq!(g.unknown(w * h + 3), None);
    }

    /// Laplace's equation with Dirichlet values on the grid's border reproduces a linear
    /// function exactly (a linear function is discretely harmonic on the 5-point stencil).
    #[test]
    fn laplace_with_dirichlet_border_is_exact_for_linear_functions() {
        let (w, h) = (23, 17);
        let f = |i: usize, j: usize| 0.3 * i as f64 - 1.7 * j as f64 + 4.0;
        let border = |i: usize, j: usize| i == 0 || j == 0 || i + 1 == w || j + 1 == h;
        let g = GridGraph::full(w, h);
        // Eliminate the border unknowns: L_II x_I = −L_IB x_B.
        let interior: Vec<bool> = (0..w * h).map(|t| !border(t % w, t / w)).collect();
        let gi = GridGraph::new(w, h, &interior);
        let mut t = Vec::new();
        let mut rhs = vec![0.0; gi.len()];
        for (r, c, v) in g.laplacian_triplets() {
            let (tr, tc) = (g.texel(r), g.texel(c));
            match (gi.unknown(tr), gi.unknown(tc)) {
                (Some(a), Some(b)) => t.push((a, b, v)),
                (Some(a), None) => rhs[a] -= v * f(tc % w, tc / w),
                _ => {}
            }
        }
        let s = SpdSolver::factor(gi.len(), &t).unwrap();
        s.solve_in_place(&mut rhs).unwrap();
        for (k, x) in rhs.iter().enumerate() {
            let tx = gi.texel(k);
            assert!((x - f(tx % w, tx / w)).abs() < 1e-9);
        }
    }

    #[test]
    fn bad_systems_are_errors() {
        let not_pd = [(0, 0, 1.0), (1, 1, 1.0), (0, 1, 2.0), (1, 0, 2.0)];
        let e = SpdSolver::factor(2, &not_pd).unwrap_err();
        assert!(e.to_string().contains("positive definite"), "{e}");
        let asym = [(0, 0, 2.0), (1, 1, 2.0), (0, 1, 1.0), (1, 0, 0.5)];
        let e = SpdSolver::factor(2, &asym).unwrap_err();
        assert!(e.to_string().contains("not symmetric"), "{e}");
        let one_sided = [(0, 0, 2.0), (1, 1, 2.0), (0, 1, 1.0)];
        assert!(SpdSolver::factor(2, &one_sided).is_err());
        let e = SpdSolver::factor(2, &[(0, 0, 1.0), (2, 2, 1.0)]).unwrap_err();
        assert!(e.to_string().contains("outside"), "{e}");
        assert!(SpdSolver::factor(1, &[(0, 0, f64::NAN)]).is_err());
        assert!(SpdSolver::factor(0, &[]).is_err());
        // Missing diagonal = zero pivot.
        assert!(SpdSolver::factor(2, &[(0, 0, 1.0)]).is_err());
        let s = SpdSolver::factor(2, &[(0, 0, 2.0), (1, 1, 4.0)]).unwrap();
        assert!(s.solve_in_place(&mut [1.0]).is_err());
        let mut x = [2.0, 2.0];
        s.solve_in_place(&mut x).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-14 && (x[1] - 0.5).abs() < 1e-14);
    }
}
