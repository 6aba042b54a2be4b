"""repair/series/gp_lml.py: the objective equals scikit-learn's log marginal likelihood and gradient, and
the search on it finds scikit-learn's hyperparameters."""

import warnings

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

from dettools.repair.series import baselines, gp_lml


def _series(n=120, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 4, n))
    return t, 20 * np.sin(2 * np.pi * 0.7 * t) + 5 * t + rng.normal(0, 0.5, n)


def _kernel(kind, t, y):  # baselines.gp's kernel of that kind for (t, y)
    return baselines.gp_kernels(t, y)[["matern", "qp"].index(kind)]


@pytest.mark.parametrize("kind", ["matern", "qp"])
def test_objective_is_sklearns(kind):
    t, y = _series()
    kern = _kernel(kind, t, y)
    assert gp_lml.kind_of(kern) == kind
    ref = GaussianProcessRegressor(kern, normalize_y=True, optimizer=None).fit(t[:, None], y)
    obj = gp_lml.Objective(kind, t, y)
    rng = np.random.default_rng(1)
    for _ in range(5):
        theta = kern.theta + rng.normal(0, 0.7, len(kern.theta))
        lml, grad = ref.log_marginal_likelihood(theta, eval_gradient=True)
        f, g = obj(theta)
        assert -f == pytest.approx(lml, rel=1e-9, abs=1e-9)
        np.testing.assert_allclose(-g, grad, rtol=1e-7, atol=1e-7 * np.abs(grad).max())


@pytest.mark.parametrize("kind", ["matern", "qp"])
def test_search_finds_sklearns_hyperparameters(kind):
    t, y = _series(seed=2)
    fits = []
    for opt in ("fmin_l_bfgs_b", gp_lml.optimizer(_kernel(kind, t, y), t, y)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fits.append(GaussianProcessRegressor(_kernel(kind, t, y), normalize_y=True, optimizer=opt).fit(t[:, None], y))
    np.testing.assert_allclose(fits[1].kernel_.theta, fits[0].kernel_.theta, atol=1e-4)
    assert fits[1].log_marginal_likelihood_value_ == pytest.approx(fits[0].log_marginal_likelihood_value_, rel=1e-7)
    tq = np.linspace(0, 4, 9)[:, None]
    np.testing.assert_allclose(fits[1].predict(tq), fits[0].predict(tq), atol=1e-3)


def test_singular_kernel_is_refused_not_raised():
    # two samples at one time, a variance that swamps the jitter: K is singular in floating point, and the search must step away from it
    t, y = np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0, 0.0])
    f, g = gp_lml.Objective("matern", t, y)(np.log([1e13, 1.0, 1e-300]))
    assert f == np.inf and not np.any(g)


def test_other_kernels_keep_sklearns_own_search():
    t, y = _series()
    assert gp_lml.optimizer(RBF(1.0) + WhiteKernel(0.1), t, y) == "fmin_l_bfgs_b"
    assert gp_lml.kind_of(ConstantKernel(1.0) * Matern(1.0, nu=1.5) + WhiteKernel(0.1)) is None
    assert gp_lml.kind_of(ConstantKernel(1.0, "fixed") * Matern(1.0, nu=2.5) + WhiteKernel(0.1)) is None


def test_every_blas_library_is_on_one_thread_from_the_first_fit():
    """baselines.gp loads scikit-learn (and SciPy's OpenBLAS) before it limits BLAS to one
    thread (threadpoolctl limits only the libraries loaded when it is entered): in a fresh
    process that has not loaded SciPy, no BLAS library is loaded during the first fit, and
    every one loaded is on one thread in it."""
    import json
    import subprocess
    import sys

    code = """
import json, sys
import numpy as np
from threadpoolctl import threadpool_info
from dettools.repair.series import baselines as b
assert 'scipy.linalg' not in sys.modules
blas = lambda: {i['filepath']: i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'}
seen = {}
real = b._gp
def spy(*a):
    seen['in'] = blas()
    return real(*a)
b._gp = spy
t = np.arange(40) / 30.0
b.gp(t, np.sin(t), t[:3])
seen['after'] = sorted(blas())
print(json.dumps(seen))
"""
    seen = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert sorted(seen["in"]) == seen["after"]  # nothing loaded inside the limit
    assert set(seen["in"].values()) == {1}
