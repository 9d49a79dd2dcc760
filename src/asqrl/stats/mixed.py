"""Linear mixed models with a random intercept, as HRI papers report them (lme4, lmerTest, emmeans).

The model is ``y ~ factor + covariates + factor_covariates + (1 | group)``, the
covariates numeric and the factor covariates categorical nuisance terms (treatment
coding, the first of the sorted levels as reference, as R's ``factor()``): y = Xβ + Zb + ε with
b ~ N(0, σ_b² I) (one intercept per group) and ε ~ N(0, σ² I), fitted by REML.
Writing λ = σ_b²/σ² and V = σ²H, H is block diagonal by group with blocks
I + λ11ᵀ, so its inverse and determinant are closed forms; σ² is profiled out
(σ̂² = rᵀH⁻¹r / (n − p)) and the REML criterion is minimised over λ ≥ 0 alone.

Inference follows lmerTest and emmeans:

* the covariance of the variance parameters, lmerTest's (θ, σ) with θ = σ_b/σ, is
  twice the inverse of the Hessian of the REML deviance −2·ℓ_R (central differences,
  Richardson-extrapolated, on the closed-form deviance);
* a linear function Lβ has variance v = L C Lᵀ with C = (XᵀV⁻¹X)⁻¹, and
  Satterthwaite's degrees of freedom ν = 2v² / (∇vᵀ A ∇v), ∇v the gradient of v in
  the variance parameters;
* the type-III F test of the factor takes the q rows of L that set its coefficients
  to zero, F = (Lβ)ᵀ(LCLᵀ)⁻¹(Lβ)/q, and its denominator df from the q
  one-dimensional Satterthwaite dfs ν_m of the eigen-directions of LCLᵀ, by
  lmerTest's rule: with q = 1, ν; if all ν_m agree to 1e-8, their mean; else if
  any ν_m ≤ 2, 2; else E = Σ ν_m/(ν_m − 2) and ddf = 2E/(E − q);
* estimated marginal means at every factor level, numeric covariates at their mean
  and factor covariates averaged over their levels with equal weights (emmeans'
  default), and all pairwise contrasts (first minus second, in level order), each
  with its own Satterthwaite df, Tukey-adjusted through the studentized range at that df.

Degrees of freedom do not depend on how the variance parameters are written at an
interior optimum, but they do at the boundary (σ̂_b² = 0, a singular fit): there
v does not change with θ to first order, so in lmerTest's (θ, σ) the group variance
drops out and ν is the residual df n − p, as lmerTest reports. Working in (θ, σ)
makes this engine agree with lmerTest there too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from ..errors import AsqError


@dataclass(frozen=True)
class Design:
    """The data of a random-intercept model: y (n,), X (n, p) with column names, group labels (n,)."""

    y: np.ndarray
    X: np.ndarray
    columns: tuple[str, ...]
    groups: np.ndarray  # integer codes 0..g-1
    levels: tuple[str, ...]  # the factor's levels, in order
    factor_columns: tuple[int, ...]  # columns of X that are the factor's (treatment coding)
    covariate_means: dict
    grid_base: np.ndarray  # the reference grid's row at the first level: covariates at their mean,
    # each factor covariate's dummy columns 1/L (equal weights over its L levels)


def _sorted_levels(values: list[str]) -> tuple[str, ...]:
    """The distinct values sorted as R's ``factor()`` sorts a CSV column: numerically if all are numbers."""
    distinct = set(values)
    try:
        return tuple(sorted(distinct, key=float))
    except ValueError:
        return tuple(sorted(distinct))


def design(table: dict[str, list], outcome: str, group: str, factor: str, covariates: tuple[str, ...] = (),
           levels: tuple[str, ...] | None = None, factor_covariates: tuple[str, ...] = ()) -> Design:
    """Build the design from a column table; every problem is one AsqError line.

    ``covariates`` enter as numbers, ``factor_covariates`` as categorical nuisance terms (treatment coding,
    reference the first sorted level).
    """
    for name in (outcome, group, factor, *covariates, *factor_covariates):
        if name not in table:
            raise AsqError(f"the table has no column {name!r} (it has {', '.join(table)})")
    if factor in factor_covariates:
        raise AsqError(f"the factor {factor!r} cannot also be a factor covariate")
    both = sorted(set(covariates) & set(factor_covariates))
    if both:
        raise AsqError(f"{', '.join(both)} cannot be both a numeric and a factor covariate")
    n = len(table[outcome])
    try:
        y = np.array([float(v) for v in table[outcome]])
    except ValueError:
        raise AsqError(f"the outcome {outcome!r} must be numeric") from None
    covs = []
    for c in covariates:
        try:
            covs.append(np.array([float(v) for v in table[c]]))
        except ValueError:
            raise AsqError(f"the covariate {c!r} must be numeric") from None
    if not np.all(np.isfinite(y)) or any(not np.all(np.isfinite(c)) for c in covs):
        raise AsqError("the outcome and covariates must be finite numbers (no NA)")
    f = [str(v) for v in table[factor]]
    order = tuple(dict.fromkeys(f)) if levels is None else tuple(levels)
    unknown = sorted(set(f) - set(order))
    if unknown:
        raise AsqError(f"the levels given do not name the factor's level(s) {', '.join(unknown)}")
    order = tuple(lvl for lvl in order if lvl in set(f))
    if len(order) < 2:
        raise AsqError(f"the factor {factor!r} has one level; a test needs at least two")
    g_labels = [str(v) for v in table[group]]
    g_levels = tuple(dict.fromkeys(g_labels))
    if len(g_levels) < 2:
        raise AsqError(f"the grouping {group!r} has one group; a random intercept needs at least two")
    if np.ptp(y) == 0:
        raise AsqError(f"the outcome {outcome!r} is constant")
    columns = ["(Intercept)"] + [f"{factor}{lvl}" for lvl in order[1:]] + list(covariates)
    blocks = [np.ones((n, 1)), np.array(f)[:, None] == np.array(order[1:])[None, :], np.array(covs).reshape(-1, n).T]
    base = [np.ones(1), np.zeros(len(order) - 1), np.array([c.mean() for c in covs])]
    for c in factor_covariates:
        values = np.array([str(v) for v in table[c]])
        if np.any(values == ""):
            raise AsqError(f"the factor covariate {c!r} has empty values (NA)")
        c_levels = _sorted_levels(list(values))
        columns += [f"{c}{lvl}" for lvl in c_levels[1:]]
        blocks.append(values[:, None] == np.array(c_levels[1:])[None, :])
        base.append(np.full(len(c_levels) - 1, 1.0 / len(c_levels)))
    X = np.hstack(blocks).astype(float)
    if np.linalg.matrix_rank(X) < X.shape[1]:
        raise AsqError("the fixed effects cannot all be estimated (a covariate is constant or collinear)")
    if n - X.shape[1] < 1:
        raise AsqError("too few observations for the fixed effects")
    return Design(y, X, tuple(columns), np.array([g_levels.index(v) for v in g_labels]), order,
                  tuple(range(1, len(order))), {c: float(v.mean()) for c, v in zip(covariates, covs)},
                  np.concatenate(base))


HESSIAN_TOL = 1e-8  # lmerTest's tolerance on the Hessian's eigenvalues
EQUAL_NU_TOL = 1e-8  # lmerTest's tolerance under which the eigen-directions' dfs count as equal


def f_denominator_df(nu: np.ndarray | list[float]) -> float:
    """lmerTest's denominator df of a q-df F test from its eigen-directions' Satterthwaite dfs ν.

    One ν: ν. All ν equal (consecutive differences below :data:`EQUAL_NU_TOL`): their mean.
    Any ν ≤ 2 (where ν/(ν − 2), the F's moment match, breaks down): 2.
    Otherwise E = Σ ν/(ν − 2) and ddf = 2E/(E − q).
    """
    nu = np.asarray(nu, dtype=float)
    if nu.size == 1:
        return float(nu[0])
    if np.all(np.abs(np.diff(nu)) < EQUAL_NU_TOL):
        return float(nu.mean())
    if np.any(nu <= 2):
        return 2.0
    E = float(np.sum(nu / (nu - 2)))
    return 2 * E / (E - nu.size)


def _positive_inverse(h: np.ndarray) -> np.ndarray:
    """The Moore–Penrose inverse of a symmetric matrix over its eigenvalues above :data:`HESSIAN_TOL`,
    as lmerTest inverts the deviance's Hessian (a flat direction at a singular fit adds nothing)."""
    values, vectors = np.linalg.eigh((h + h.T) / 2)
    keep = values > HESSIAN_TOL
    return (vectors[:, keep] / values[keep]) @ vectors[:, keep].T


class RandomIntercept:
    """The REML fit of a :class:`Design`, and the inference on it."""

    def __init__(self, d: Design) -> None:
        self.d = d
        self.n, self.p = d.X.shape
        self.sizes = np.bincount(d.groups)
        self.lam = self._fit_lambda()
        self.sigma2 = self._profile(self.lam)[1]
        if not self.sigma2 > 1e-14 * max(float(np.var(d.y)), 1e-300):
            raise AsqError("the factor and covariates explain the outcome exactly (no residual "
                           "variance), so the model's tests are undefined")
        self.tau2 = self.lam * self.sigma2  # σ_b²
        self.beta, self.C = self._beta_cov(self.tau2, self.sigma2)
        # inference in lmerTest's variance parameters: θ = σ_b/σ (the relative standard deviation) and σ
        self.varpar = np.array([np.sqrt(self.lam), np.sqrt(self.sigma2)])
        self.A = 2.0 * _positive_inverse(self._hessian())

    # --- H = I + λ ZZᵀ by blocks ---------------------------------------------------------------------
    def _hinv_dot(self, lam: float, M: np.ndarray) -> np.ndarray:
        """H⁻¹M, blockwise: (I − λ/(1+λ n_g) 11ᵀ) per group."""
        sums = np.zeros((len(self.sizes),) + M.shape[1:])
        np.add.at(sums, self.d.groups, M)
        shrink = lam / (1.0 + lam * self.sizes)
        return M - (shrink[:, None] * sums)[self.d.groups] if M.ndim == 2 else M - (shrink * sums)[self.d.groups]

    def _profile(self, lam: float) -> tuple[float, float]:
        """REML deviance at λ with σ² profiled out, and that σ²."""
        X, y = self.d.X, self.d.y
        hx, hy = self._hinv_dot(lam, X), self._hinv_dot(lam, y)
        xhx = X.T @ hx
        beta = np.linalg.solve(xhx, X.T @ hy)
        r = y - X @ beta
        sigma2 = float(r @ self._hinv_dot(lam, r)) / (self.n - self.p)
        logdet_h = float(np.sum(np.log1p(lam * self.sizes)))
        logdet_x = float(np.linalg.slogdet(xhx)[1])
        with np.errstate(divide="ignore"):  # σ² = 0 (an exact fit): −∞, and the fit is refused after the search
            deviance = (self.n - self.p) * (1.0 + np.log(2 * np.pi * sigma2)) + logdet_h + logdet_x
        return deviance, sigma2

    def _fit_lambda(self) -> float:
        """argmin over λ ≥ 0 of the profiled REML deviance (a bracketed search on log λ, then the boundary)."""
        f = lambda s: self._profile(np.exp(s))[0]  # noqa: E731
        res = optimize.minimize_scalar(f, bounds=(-30.0, 15.0), method="bounded",
                                       options={"xatol": 1e-12, "maxiter": 2000})
        lam = float(np.exp(res.x))
        if self._profile(0.0)[0] <= self._profile(lam)[0]:
            return 0.0
        # polish with Newton steps on log λ (the bounded search stops near 1e-8 in log λ)
        s = np.log(lam)
        for _ in range(20):
            h = 1e-4
            f0, fp, fm = f(s), f(s + h), f(s - h)
            g, c = (fp - fm) / (2 * h), (fp - 2 * f0 + fm) / h**2
            if c <= 0:
                break
            step = -g / c
            s += step
            if abs(step) < 1e-13:
                break
        return float(np.exp(s))

    # --- β and its covariance for given variance parameters ---------------------------------------------
    def _beta_cov(self, tau2: float, sigma2: float) -> tuple[np.ndarray, np.ndarray]:
        lam = tau2 / sigma2
        X, y = self.d.X, self.d.y
        xhx = X.T @ self._hinv_dot(lam, X)
        beta = np.linalg.solve(xhx, X.T @ self._hinv_dot(lam, y))
        return beta, sigma2 * np.linalg.inv(xhx)

    def _deviance(self, tau2: float, sigma2: float) -> float:
        """REML deviance −2ℓ_R at (σ_b², σ²), not profiled."""
        lam = tau2 / sigma2
        X, y = self.d.X, self.d.y
        xhx = X.T @ self._hinv_dot(lam, X)
        beta = np.linalg.solve(xhx, X.T @ self._hinv_dot(lam, y))
        r = y - X @ beta
        quad = float(r @ self._hinv_dot(lam, r)) / sigma2
        logdet_v = self.n * np.log(sigma2) + float(np.sum(np.log1p(lam * self.sizes)))
        logdet_x = float(np.linalg.slogdet(xhx / sigma2)[1])
        return (self.n - self.p) * np.log(2 * np.pi) + logdet_v + logdet_x + quad

    def _at(self, varpar: np.ndarray) -> tuple[float, float]:
        """(σ_b², σ²) of lmerTest's variance parameters (θ, σ)."""
        theta, sigma = varpar
        return float(theta**2 * sigma**2), float(sigma**2)

    def _steps(self) -> np.ndarray:
        return 1e-3 * np.maximum(np.abs(self.varpar), 1e-2 * self.varpar[1])

    def _hessian(self) -> np.ndarray:
        """Hessian of the REML deviance in (θ, σ): central differences, Richardson-extrapolated.

        At θ = 0 (a singular fit) the deviance is even in θ, so the central
        differences are those lmerTest takes there too.
        """
        x0 = self.varpar

        def hess(h: np.ndarray) -> np.ndarray:
            out = np.empty((2, 2))
            for i in range(2):
                for j in range(2):
                    ei, ej = np.eye(2)[i] * h[i], np.eye(2)[j] * h[j]
                    f = [self._deviance(*self._at(x0 + a * ei + b * ej)) for a, b in ((1, 1), (1, -1), (-1, 1),
                                                                                      (-1, -1))]
                    out[i, j] = (f[0] - f[1] - f[2] + f[3]) / (4 * h[i] * h[j])
            return out

        h = self._steps()
        return (4 * hess(h / 2) - hess(h)) / 3

    # --- inference -------------------------------------------------------------------------------------
    def _grad_var(self, L: np.ndarray) -> np.ndarray:
        """Gradient of L C Lᵀ in (θ, σ): central differences, Richardson-extrapolated."""
        x0, steps = self.varpar, self._steps()
        out = np.empty(2)
        for i in range(2):
            def d(h):
                e = np.eye(2)[i] * h
                up = L @ self._beta_cov(*self._at(x0 + e))[1] @ L
                down = L @ self._beta_cov(*self._at(x0 - e))[1] @ L
                return (up - down) / (2 * h)
            out[i] = (4 * d(steps[i] / 2) - d(steps[i])) / 3
        return out

    def satterthwaite(self, L: np.ndarray) -> tuple[float, float, float]:
        """Estimate, standard error and Satterthwaite df of the linear function Lβ."""
        L = np.asarray(L, dtype=float)
        v = float(L @ self.C @ L)
        g = self._grad_var(L)
        df = 2 * v**2 / float(g @ self.A @ g)
        return float(L @ self.beta), float(np.sqrt(v)), df

    def anova(self) -> dict:
        """lmerTest's type-III F test of the factor, Satterthwaite denominator df.

        ``nu`` are the Satterthwaite dfs of LCLᵀ's eigen-directions, largest eigenvalue first (as R's
        ``eigen``), from which :func:`f_denominator_df` takes the denominator df.
        """
        cols = list(self.d.factor_columns)
        L = np.zeros((len(cols), self.p))
        L[np.arange(len(cols)), cols] = 1.0
        q = len(cols)
        lcl = L @ self.C @ L.T
        est = L @ self.beta
        F = float(est @ np.linalg.solve(lcl, est)) / q
        vectors = np.linalg.eigh(lcl)[1][:, ::-1]
        nus = [self.satterthwaite(vectors[:, m] @ L)[2] for m in range(q)]
        ddf = f_denominator_df(nus)
        return {"F": F, "num_df": float(q), "den_df": ddf, "p": float(stats.f.sf(F, q, ddf)), "nu": nus}

    def grid_row(self, level: str) -> np.ndarray:
        """The row of the reference grid for one level: that level, numeric covariates at their mean,
        factor covariates averaged over their levels with equal weights."""
        x = self.d.grid_base.copy()
        if level != self.d.levels[0]:
            x[self.d.factor_columns[self.d.levels.index(level) - 1]] = 1.0
        return x

    def emmeans(self) -> list[dict]:
        out = []
        for level in self.d.levels:
            est, se, df = self.satterthwaite(self.grid_row(level))
            out.append({"level": level, "emmean": est, "se": se, "df": df})
        return out

    def contrasts(self) -> list[dict]:
        levels = self.d.levels
        k = len(levels)
        out = []
        for i in range(k):
            for j in range(i + 1, k):
                est, se, df = self.satterthwaite(self.grid_row(levels[i]) - self.grid_row(levels[j]))
                t = est / se
                p = float(stats.studentized_range.sf(abs(t) * np.sqrt(2), k, df))
                out.append({"contrast": f"{levels[i]} - {levels[j]}", "estimate": est, "se": se, "df": df, "t": t,
                            "p": min(1.0, p)})
        return out


def fit_lmm(table: dict[str, list], outcome: str, group: str = "participant", factor: str = "condition",
            covariates: tuple[str, ...] = ("position",), levels: tuple[str, ...] | None = None,
            factor_covariates: tuple[str, ...] = ()) -> dict:
    """Fit ``outcome ~ factor + covariates + factor_covariates + (1 | group)`` by REML; the result in the
    shape of ``--json``."""
    d = design(table, outcome, group, factor, covariates, levels, factor_covariates)
    m = RandomIntercept(d)
    return {"outcome": outcome, "n": int(m.n), "groups": int(len(m.sizes)),
            "variance": {"group": float(m.tau2), "residual": float(m.sigma2)},
            "anova": m.anova(), "emmeans": m.emmeans(), "contrasts": m.contrasts()}
