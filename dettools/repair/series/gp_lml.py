"""The log marginal likelihood of baselines.gp's two kernels and its gradient, for the
hyperparameter search: the same objective as scikit-learn's GaussianProcessRegressor, computed
from the pairwise distances once and the upper triangle only.

scikit-learn evaluates a kernel through its composite objects on the full n x n matrix, with an
(n, n, p) gradient stack, at every step of the search; here the distances r_ij are computed once
per fit, and each step evaluates the n(n-1)/2 distinct pairs (docs/repair.md, "The GP's
hyperparameter search", has what it saves and how close the two objectives are). The model, the
prediction and the choice between the kernels stay scikit-learn's: `optimizer` is the
regressor's `optimizer=` callable.

theta, as scikit-learn orders and log-transforms it:
    "matern": log [C, l, w]          C * Matern52(r / l) + w * I
    "qp":     log [C, l_p, p, L, w]  C * exp(-2 sin^2(pi r / p) / l_p^2) * exp(-r^2 / 2L^2) + w * I
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, cholesky
from scipy.linalg.lapack import dpotri

ALPHA = 1e-10  # GaussianProcessRegressor's default jitter on the diagonal, as the regressor adds it
SQRT5 = np.sqrt(5.0)


def _matern(theta: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float, list]:
    """(the off-diagonal kernel values k_ij, the diagonal value, the gradient: per theta entry
    (off-diagonal values or None, diagonal value)) of C * Matern52 + w * I at distances r."""
    C, l, w = np.exp(theta)
    u = SQRT5 * r / l
    e = np.exp(-u)
    m = (1.0 + u + u * u / 3.0) * e
    k = C * m
    dl = C * (u * u / 3.0) * (1.0 + u) * e  # d k / d log l
    return k, C + w, [(k, C), (dl, 0.0), (None, w)]


def _qp(theta: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float, list]:
    """As _matern, for C * ExpSineSquared(l_p, p) * RBF(L) + w * I."""
    C, lp, p, L, w = np.exp(theta)
    arg = np.pi * r / p
    s, c = np.sin(arg), np.cos(arg)
    k = C * np.exp(-2.0 * (s / lp) ** 2 - 0.5 * (r / L) ** 2)
    g_lp = 4.0 / lp**2 * s * s * k  # d k / d log l_p
    g_p = 4.0 / lp**2 * arg * c * s * k  # d k / d log p
    g_L = (r / L) ** 2 * k  # d k / d log L
    return k, C + w, [(k, C), (g_lp, 0.0), (g_p, 0.0), (g_L, 0.0), (None, w)]


KERNELS = {"matern": _matern, "qp": _qp}


class Objective:
    """-log p(y | t, theta) and its gradient, for kernel `kind` on samples (t, y), y normalised
    as the regressor's normalize_y does (mean 0, standard deviation 1 where it is not 0)."""

    def __init__(self, kind: str, t: np.ndarray, y: np.ndarray):
        t, y = np.asarray(t, float), np.asarray(y, float)
        sd = np.std(y)
        self.y = (y - np.mean(y)) / (sd if sd != 0 else 1.0)
        self.n = len(t)
        self.iu = np.triu_indices(self.n, 1)  # pair (i, j), i < j, in the distances' order
        self.r = np.abs(t[self.iu[0]] - t[self.iu[1]])  # (n(n-1)/2,)
        self.kernel = KERNELS[kind]

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        n, iu = self.n, self.iu
        k, diag, grads = self.kernel(np.asarray(theta, float), self.r)
        K = np.empty((n, n))
        K[iu] = k
        K.T[iu] = k
        K[np.diag_indices(n)] = diag + ALPHA
        try:
            Lc = cholesky(K, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return np.inf, np.zeros(len(theta))
        a = cho_solve((Lc, True), self.y, check_finite=False)  # K^-1 y, (n,)
        lml = -0.5 * self.y @ a - np.log(np.diag(Lc)).sum() - n / 2 * np.log(2 * np.pi)
        inv, info = dpotri(Lc, lower=1)  # K^-1, its lower triangle
        if info != 0:
            return np.inf, np.zeros(len(theta))
        # W = a a^T - K^-1; d lml / d theta_k = 0.5 * sum_ij W_ij dK_ij (W, dK symmetric)
        w_off = a[iu[0]] * a[iu[1]] - inv[iu[1], iu[0]]
        w_tr = float(a @ a - np.trace(inv))
        grad = np.array([0.5 * (d * w_tr + (0.0 if g is None else 2.0 * (w_off @ g))) for g, d in grads])
        return -lml, -grad


def kind_of(kernel) -> str | None:
    """KERNELS' name for a scikit-learn kernel of one of their two forms (as baselines.gp_kernels
    builds them: every hyperparameter free and scalar), None for any other."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, ExpSineSquared, Matern, Product, Sum, WhiteKernel

    if not (isinstance(kernel, Sum) and type(kernel.k2) is WhiteKernel and isinstance(kernel.k1, Product)):
        return None
    if any(h.fixed or h.n_elements != 1 for h in kernel.hyperparameters):
        return None
    left, right = kernel.k1.k1, kernel.k1.k2
    if type(left) is ConstantKernel and type(right) is Matern and right.nu == 2.5:
        return "matern"
    if isinstance(left, Product) and type(left.k1) is ConstantKernel and type(left.k2) is ExpSineSquared and type(right) is RBF:
        return "qp"
    return None


def optimizer(kernel, t: np.ndarray, y: np.ndarray):
    """GaussianProcessRegressor's optimizer= for `kernel` fitted on (t, y) with normalize_y=True:
    L-BFGS-B from the regressor's start within its bounds, as its default ("fmin_l_bfgs_b"), on
    Objective instead of the regressor's own evaluation; that default itself for a kernel of
    another form (kind_of)."""
    from scipy.optimize import minimize

    kind = kind_of(kernel)
    if kind is None:
        return "fmin_l_bfgs_b"
    obj = Objective(kind, t, y)

    def run(_obj_func, initial_theta, bounds):
        res = minimize(obj, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds)
        return res.x, res.fun

    return run
