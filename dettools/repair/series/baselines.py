"""Low-dimensional baselines: fill the missing samples of an angle series from the valid ones.

Every function takes (t_known, y_known, t_missing) in seconds and degrees and returns the
estimate at t_missing. `spline` and `fft` are the DET paper's; the others are what a careful
reviewer asks for, each tuned on the log's own valid samples (never on the truth).
"""

from __future__ import annotations

import warnings
from collections import OrderedDict

import numpy as np

# scipy's modules are imported where they are used: a repair with nothing to fill needs none of
# them (docs/performance.md, "Repair", has what their import costs)

# The variance (deg^2) of a tracked angle on a valid frame: ArUco's reading of a clean frame, as
# evidence.VARIANCE["raw"] (docs/repair.md). The noise models weigh a noisier observation (repair/evidence/readings.py) against it.
TRACK_VARIANCE = 0.027


def linear(t, y, tq):
    return np.interp(tq, t, y)


def spline(t, y, tq):
    """The paper's cubic spline: interpolating, C2, through every valid sample (not-a-knot ends)."""
    from scipy.interpolate import CubicSpline

    return CubicSpline(t, y)(tq)


# The smoothing's candidates (lambda of scipy's make_smoothing_spline, t in seconds), and at most
# how many valid samples, round the gaps, choose it (the hat matrix is GCV_SAMPLES^2).
GCV_LAMBDAS = np.logspace(-10, 4, 57)
GCV_SAMPLES = 600


def smoothing_spline(t, y, tq, var=None):
    """A cubic smoothing spline, its smoothing lambda chosen by generalised cross-validation on
    the valid samples (gcv_lambda). var: per-sample variance (deg^2, 0 for a valid frame) of
    observations that are noisier than the valid ones: lambda is chosen on the valid samples
    alone, as without them, and each sample is then weighted by TRACK_VARIANCE /
    (TRACK_VARIANCE + var)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    valid = np.ones(len(t), bool) if var is None else np.asarray(var, float) == 0
    lam = gcv_lambda(t[valid], y[valid], np.asarray(tq, float))
    w = None if var is None else TRACK_VARIANCE / (TRACK_VARIANCE + np.asarray(var, float))
    from scipy.interpolate import make_smoothing_spline

    return make_smoothing_spline(t, y, w=w, lam=lam)(tq)


def gcv_lambda(t, y, near=None) -> float:
    """The lambda of GCV_LAMBDAS with the least generalised cross-validation score
    n |y - H y|^2 / (n - tr H)^2 on (t, y) (H, the smoother's hat matrix, from one fit of the
    identity), refined between its neighbours. scipy's own choice (make_smoothing_spline with
    lam=None) searches (0, n) on a linear scale and can stop at a local minimum orders of
    magnitude too smooth on fast sines (docs/repair.md has the measurement). near: the times
    of the gaps; of a longer series, the GCV_SAMPLES samples nearest their middle choose."""
    from scipy.interpolate import make_smoothing_spline
    from scipy.optimize import minimize_scalar

    if len(t) > GCV_SAMPLES:
        mid = np.median(near) if near is not None and len(near) else np.median(t)
        keep = np.sort(np.argsort(np.abs(t - mid))[:GCV_SAMPLES])
        t, y = t[keep], y[keep]
    n, eye = len(t), np.eye(len(t))

    def score(log_lam: float) -> float:
        H = make_smoothing_spline(t, eye, lam=10.0**log_lam)(t)  # (n, n)
        r = y - H @ y
        return n * float(r @ r) / max(n - float(np.trace(H)), 1e-9) ** 2

    logs = np.log10(GCV_LAMBDAS)
    scores = [score(x) for x in logs]
    k = int(np.argmin(scores))
    lo, hi = logs[max(k - 1, 0)], logs[min(k + 1, len(logs) - 1)]
    best = minimize_scalar(score, bounds=(lo, hi), method="bounded", options={"xatol": 0.02})
    return float(10.0 ** (best.x if best.success and best.fun <= scores[k] else logs[k]))


def _band_limited(x0: np.ndarray, known: np.ndarray, bins: int, iterations: int) -> np.ndarray:
    """Gerchberg-Papoulis: keep the `bins` lowest frequencies, put the known samples back, repeat."""
    x = x0.copy()
    for _ in range(iterations):
        f = np.fft.rfft(x)
        f[bins:] = 0
        x = np.fft.irfft(f, len(x))
        x[known] = x0[known]
    return x


def fft(t, y, tq, bins: int | None = None, iterations: int = 1):
    """The paper's DFT/IDFT fill on the frame grid: the missing entries start at the mean of
    the valid ones, the spectrum is low-passed to `bins` frequencies and inverted, and the
    inverse fills the gap: one pass, as the paper describes it (method `fft`). With
    iterations > 1 the known samples are put back and this repeated (Gerchberg-Papoulis,
    method `fft-iterative`). bins=None: chosen by hiding blocks of valid samples as long as the
    gap and scoring the fill on them (the paper does not say how it filters)."""
    grid = np.concatenate([t, tq])
    order = np.argsort(grid)
    vals = np.concatenate([y, np.full(len(tq), np.mean(y))])[order]
    known = np.concatenate([np.ones(len(t), bool), np.zeros(len(tq), bool)])[order]
    if bins is None:
        bins = _choose_bins(vals, known, iterations)
    x = _band_limited(vals, known, bins, iterations)
    out = np.empty(len(grid))
    out[order] = x
    return out[len(t):]


def _choose_bins(vals, known, iterations, candidates=(2, 3, 4, 6, 8, 12, 16, 24)):
    n = len(vals)
    gap = int(np.count_nonzero(~known))
    idx = np.flatnonzero(known)
    trials = []
    for c in np.linspace(0.2, 0.8, 4):  # hide blocks of the same length elsewhere
        a = int(c * n) - gap // 2
        hide = np.zeros(n, bool)
        hide[max(a, 0) : max(a, 0) + max(gap, 3)] = True
        hide &= known
        if hide.sum() >= 3 and (known & ~hide).sum() > 4:
            trials.append(hide)
    if not trials or len(idx) < 8:
        return candidates[len(candidates) // 2]
    best, best_err = None, np.inf
    for b in candidates:
        if b >= n // 2:
            break
        err = 0.0
        for hide in trials:
            k2 = known & ~hide
            v = vals.copy()
            v[hide | ~known] = vals[k2].mean()
            x = _band_limited(v, k2, b, iterations)
            err += np.mean((x[hide] - vals[hide]) ** 2)
        if err < best_err:
            best, best_err = b, err
    return best


# the (q, r) grid the Kalman smoother's noise levels are chosen on (process noise q, deg^2 s^-5;
# measurement noise r, deg^2)
GRID_QR = [(q, r) for q in np.logspace(0, 6, 13) for r in (0.01, 0.05, 0.2, 0.5, 1.0, 2.0)]


def loglik(z: np.ndarray, extra: np.ndarray, dt: float, y0: float, grid: list[tuple[float, float]]) -> np.ndarray:
    """(G,) the log-likelihood of the measurements z under _rts's filter at each (q, r) of
    `grid`: the same predict and (Joseph-form) update as filterpy's KalmanFilter, run on all G
    filters at once (state x (G, 3), covariance P (G, 3, 3)), so the search costs one pass."""
    from filterpy.common import Q_discrete_white_noise

    q, r = (np.array(v, float) for v in zip(*grid))
    g = len(grid)
    F = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    Q = q[:, None, None] * Q_discrete_white_noise(3, dt, 1.0)[None]
    x = np.tile([y0, 0.0, 0.0], (g, 1))
    P = np.zeros((g, 3, 3))
    P[:, 0, 0], P[:, 1, 1], P[:, 2, 2] = np.maximum(r, 1.0), 1e3, 1e5
    ll = np.zeros(g)
    for v, e in zip(z, extra):
        x = x @ F.T
        P = F @ P @ F.T + Q
        if np.isnan(v):  # a gap: predict only
            continue
        R = r + e
        S = P[:, 0, 0] + R
        y = v - x[:, 0]
        K = P[:, :, 0] / S[:, None]  # (G, 3)
        x = x + K * y[:, None]
        A = np.eye(3)[None] - K[:, :, None] * np.array([1.0, 0.0, 0.0])[None, None, :]  # I - K H
        P = A @ P @ A.transpose(0, 2, 1) + R[:, None, None] * K[:, :, None] * K[:, None, :]
        ll += -0.5 * (np.log(2 * np.pi * S) + y * y / S)
    return ll


def _rts(z: np.ndarray, extra: np.ndarray, dt: float, y0: float) -> tuple[np.ndarray, np.ndarray]:
    """(the smoothed angle, its posterior variance) over a time grid of step dt: z the
    measurements (NaN: none), extra the variance each adds to r (0 for a valid frame). A
    constant-acceleration model whose process noise q and measurement noise r maximise the
    likelihood of the measurements (loglik over GRID_QR), then filterpy's filter and
    Rauch-Tung-Striebel smoother at those."""
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    q, r = GRID_QR[int(np.argmax(loglik(z, extra, dt, y0, GRID_QR)))]
    kf = KalmanFilter(dim_x=3, dim_z=1)  # state (theta, omega, alpha)
    kf.F = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    kf.H = np.array([[1.0, 0.0, 0.0]])
    kf.Q = Q_discrete_white_noise(3, dt, q)
    kf.R *= r
    kf.x = np.array([y0, 0.0, 0.0])
    kf.P = np.diag([max(r, 1.0), 1e3, 1e5])
    mus, covs = [], []
    for v, e in zip(z, extra):
        kf.predict()
        if not np.isnan(v):  # a gap: predict only
            kf.update(v, R=None if e == 0 else np.array([[r + e]]))
        mus.append(kf.x.copy())
        covs.append(kf.P.copy())
    x, P = kf.rts_smoother(np.array(mus), np.array(covs))[:2]
    return x[:, 0], P[:, 0, 0]


def kalman(t, y, tq, var=None, return_std=False):
    """Rauch-Tung-Striebel smoother (filterpy) over the frame grid (_rts). var: per-sample
    variance (deg^2) added to r for observations noisier than the valid ones; then tq may
    include observed times, where the smoothed angle is returned (not the observation).
    return_std: also the smoother's posterior standard deviation at tq."""
    new = tq if var is None else np.setdiff1d(tq, t)
    grid = np.concatenate([t, new])
    order = np.argsort(grid)
    z = np.concatenate([y, np.full(len(new), np.nan)])[order]
    extra = np.concatenate([np.zeros(len(t)) if var is None else np.asarray(var, float), np.zeros(len(new))])[order]
    dt = float(np.median(np.diff(grid[order]))) if len(grid) > 1 else 1 / 30
    theta, pv = _rts(z, extra, dt, float(y[0]))  # in grid order
    if var is not None:
        mean, sd = np.interp(tq, grid[order], theta), np.sqrt(np.interp(tq, grid[order], pv))
    else:
        mean, sd = np.empty(len(grid)), np.empty(len(grid))
        mean[order], sd[order] = theta, np.sqrt(pv)
        mean, sd = mean[len(t):], sd[len(t):]
    return (mean, sd) if return_std else mean


def _step(t) -> float:
    """The median sample spacing (s) of `t`, in any order and with repeated times ignored; 1/30
    where there is no spacing to take."""
    d = np.diff(np.unique(t))
    return float(np.median(d)) if len(d) else 1 / 30


def period(t, y) -> float:
    """The period (s) of the strongest oscillation in the valid samples: the highest peak of the
    Lomb-Scargle periodogram (scipy), on a grid of 2000 frequencies from half a cycle per span to
    the Nyquist rate. Unlike an FFT of the samples interpolated onto the frame grid, its
    resolution is not 1/span (0.2 Hz on a 5 s log, so a 0.9 Hz turn read as 1.0 Hz), and gaps
    are not filled with a straight line first. At least 4 dt; at most 2 span (the lowest
    frequency searched)."""
    from scipy.signal import lombscargle

    span = float(t.max() - t.min()) or 1.0
    dt = _step(t)
    f = np.linspace(0.5 / span, 0.5 / dt, 2000)  # Hz
    power = lombscargle(t, y - np.mean(y), 2 * np.pi * f)
    return float(np.clip(1.0 / f[int(np.argmax(power))], 4 * dt, 4 * span))


def gp(t, y, tq, restarts: int = 0, seed: int = 0, var=None, return_std=False):
    """Gaussian process (scikit-learn) with hyperparameters fitted on the valid samples: a
    Matern 5/2 kernel, and a quasi-periodic kernel (periodic x RBF) whose period starts at the
    Lomb-Scargle peak of the valid samples (`period`); the one with the higher log marginal
    likelihood fills. restarts: random restarts of each hyperparameter search beyond that
    start (none by default: docs/repair.md, "Speed and the defaults", says why). var: per-sample
    variance (deg^2) beyond a valid sample's (0 for a valid one): the kernel is chosen and
    fitted on the valid samples alone, as without them, and the noisier observations then
    condition it with their variance on the diagonal (in the regressor's normalised units).
    return_std: also the posterior predictive standard deviation at tq (the fitted white noise
    included)."""
    # scikit-learn (and with it SciPy's OpenBLAS) loaded before the limit: threadpoolctl limits
    # the libraries loaded when it is entered, and one loaded inside runs on every core
    from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: F401
    from threadpoolctl import threadpool_limits

    # one BLAS thread: the fits' matrices are small (at most a few hundred samples), and on 2
    # cores shared with torch's threads OpenBLAS's own spin for every Cholesky (docs/performance.md)
    with threadpool_limits(1, user_api="blas"):
        return _gp(t, y, tq, restarts, seed, var, return_std)


def _gp(t, y, tq, restarts: int, seed: int, var, return_std: bool):
    if var is None:
        return _gp_fit(t, y, restarts, seed).predict(np.asarray(tq)[:, None], return_std=return_std)
    from sklearn.gaussian_process import GaussianProcessRegressor

    var = np.asarray(var, float)
    valid = var == 0
    g = _gp_fit(t[valid], y[valid], restarts, seed)
    # the fitted kernel is in the units of the valid samples normalised (normalize_y): so are all
    mu, sd = float(np.mean(y[valid])), float(np.std(y[valid])) or 1.0
    cond = GaussianProcessRegressor(g.kernel_, alpha=1e-10 + var / sd**2, optimizer=None)
    cond.fit(t[:, None], (y - mu) / sd)
    if return_std:
        m, s = cond.predict(np.asarray(tq)[:, None], return_std=True)
        return m * sd + mu, s * sd
    return cond.predict(np.asarray(tq)[:, None]) * sd + mu


# the most samples gp's hyperparameters are fitted on: more are thinned to every k-th (k the
# smallest that leaves at most this many), and the fitted kernel then conditions on all of them.
# A 5 s log (150 frames) is fitted whole; a fit's cost grows about cubically with its samples
# (docs/repair.md, "The GP on long logs", has the measurements)
FIT_SAMPLES = 150


# the last fits _gp_fit made, by their samples, within FITS_BYTES (a fit conditioned on n
# samples holds an n x n Cholesky factor): a log's intervals of one length share their
# self-validation stretches (bands/validate.py), so the interval of each kind fits the same
# valid samples round each stretch again, and a fit is a deterministic function of its samples
FITS: OrderedDict[tuple, tuple[object, int]] = OrderedDict()
FITS_BYTES = 64 << 20


def _gp_fit(t, y, restarts: int, seed: int):
    """The better (log marginal likelihood) of gp's two kernels, fitted on (t, y) thinned to at
    most FIT_SAMPLES samples, conditioned on all of (t, y); the same regressor again for the
    same samples (FITS; callers only predict from it)."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    key = tuple((a.dtype.str, a.shape, np.ascontiguousarray(a).tobytes()) for a in (np.asarray(t), np.asarray(y))) + (restarts, seed)
    if key in FITS:
        FITS.move_to_end(key)
        return FITS[key][0]
    k = -(-len(t) // FIT_SAMPLES)
    g = _gp_kernels(t[::k], y[::k], restarts, seed)
    g = g if k == 1 else GaussianProcessRegressor(g.kernel_, normalize_y=True, optimizer=None).fit(t[:, None], y)
    FITS[key] = (g, 8 * len(t) ** 2)
    while sum(b for _, b in FITS.values()) > FITS_BYTES:
        FITS.popitem(last=False)
    return g


def gp_kernels(t, y) -> list:
    """gp's two kernels for samples (t, y), at their starting hyperparameters and bounds: Matern
    5/2, and quasi-periodic from the Lomb-Scargle period (each with a scale and white noise)."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, ExpSineSquared, Matern, WhiteKernel

    span = float(t.max() - t.min()) or 1.0
    dt = _step(t)
    return [
        ConstantKernel(100.0, (1e-2, 1e5)) * Matern(span / 5, (dt, 10 * span), nu=2.5) + WhiteKernel(0.1, (1e-4, 10.0)),
        ConstantKernel(100.0, (1e-2, 1e5)) * ExpSineSquared(1.0, period(t, y), (0.05, 20.0), (2 * dt, 10 * span)) * RBF(span, (span / 10, 100 * span))
        + WhiteKernel(0.1, (1e-4, 10.0)),
    ]


def _gp_kernels(t, y, restarts: int, seed: int):
    """The better (log marginal likelihood) of gp's two kernels, fitted on (t, y)."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor

    from dettools.repair.series import gp_lml

    best = None
    for kern in gp_kernels(t, y):  # the search on gp_lml's evaluation of the regressor's objective
        g = GaussianProcessRegressor(kern, normalize_y=True, optimizer=gp_lml.optimizer(kern, t, y), n_restarts_optimizer=restarts, random_state=seed)
        with warnings.catch_warnings():  # hyperparameters at a bound are a fit, not an error
            warnings.simplefilter("ignore", ConvergenceWarning)
            g.fit(t[:, None], y)
        lml = g.log_marginal_likelihood_value_
        if best is None or lml > best[0]:
            best = (lml, g)
    return best[1]


# the baselines with a noise model: they take a per-sample variance (var=) for noisy observations
# (the others take a sample as exact: of a noisy observation, only one of variance at most
# KNOT_VARIANCE deg^2: the raw, gain, partial and median-partial readings of repair/evidence/readings.py,
# not the edge or median ones nor a reading through impulse noise)
KNOT_VARIANCE = 0.2
NOISE_MODELS = {"smoothing-spline": smoothing_spline, "kalman": kalman, "gp": gp}

# every angle baseline by its --method name, in registry.ANGLE_METHODS's order (tests/test_repair.py checks)
METHODS = {
    "linear": linear,
    "spline": spline,
    "fft": fft,
    "fft-iterative": lambda t, y, tq: fft(t, y, tq, iterations=50),
    "smoothing-spline": smoothing_spline,
    "kalman": kalman,
    "gp": gp,
}


# the baselines with a posterior spread of their own (return_std=): the calibrated band's scale
SPREAD = {"kalman": kalman, "gp": gp}


def fill(method: str, t, y, tq, var=None) -> np.ndarray:
    """The baseline `method`'s fill at tq of the samples (t, y). var: each sample's variance
    beyond a valid frame's (0 there; None: every sample valid); a baseline with a noise model
    weighs the samples by it, the others take the samples of variance at most KNOT_VARIANCE as
    knots."""
    return fill_spread(method, t, y, tq, var)[0]


def fill_spread(method: str, t, y, tq, var=None) -> tuple[np.ndarray, np.ndarray | None]:
    """(fill, the method's own standard deviation at tq, deg, or None where it has none): as
    `fill`, with SPREAD's posterior standard deviation."""
    noisy = var is not None and np.any(np.asarray(var) > 0)
    if method in SPREAD:
        return SPREAD[method](t, y, tq, var=var if noisy else None, return_std=True)
    if not noisy:
        return METHODS[method](t, y, tq), None
    if method in NOISE_MODELS:
        return NOISE_MODELS[method](t, y, tq, var=var), None
    knot = knots(var)
    return METHODS[method](np.asarray(t)[knot], np.asarray(y)[knot], tq), None


def knots(var) -> np.ndarray:
    """(n,) bool: the observations a method with no noise model takes as exact (its knots), those
    of variance (deg^2) at most KNOT_VARIANCE."""
    return np.asarray(var) <= KNOT_VARIANCE
