"""The frame models' noise scheduler against hand-computed values: the cosine schedule's beta_l
and abar_l (Nichol and Dhariwal 2021, s = 0.008), the timesteps a chain of `steps` samples on,
one reverse step worked by hand, and the order it must be used in."""

from __future__ import annotations

import math

import pytest
import torch

from dettools.repair.frames.diffusion.scheduler import Scheduler, ancestral


def abar(l: int, L: int, s: float = 0.008) -> float:
    """abar_l = f(l) / f(0), f(t) = cos(((t / L) + s) / (1 + s) * pi / 2)^2."""
    f = lambda t: math.cos((t / L + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    return f(l) / f(0)


def test_beta_and_abar_match_the_cosine_schedule():
    sch = Scheduler(100)
    for l in (1, 2, 50, 99):
        want_beta = 1 - abar(l, 100) / abar(l - 1, 100)
        assert sch.beta[l - 1].item() == pytest.approx(want_beta, rel=1e-5)
        assert sch.abar[l - 1].item() == pytest.approx(abar(l, 100), rel=1e-4, abs=1e-7)
    assert sch.beta[0].item() == pytest.approx(6.3128e-4, rel=1e-3)  # beta_1, by hand: 1 - f(1) / f(0)
    assert sch.beta[-1].item() == pytest.approx(0.999)  # beta_L: abar_L is 0, clamped
    assert sch.abar[49].item() == pytest.approx(0.4938, abs=1e-4)  # abar_50 = cos(0.5079 pi / 2)^2 / f(0): about half the signal


def test_add_noise_is_sqrt_abar_z0_plus_sqrt_one_minus_abar_eps():
    sch = Scheduler(10)
    z0, eps = torch.full((2, 3), 2.0), torch.full((2, 3), -1.0)
    got = sch.add_noise(z0, torch.tensor([1, 5]), eps)
    for b, l in enumerate((1, 5)):
        a = abar(l, 10)
        assert got[b, 0].item() == pytest.approx(2 * math.sqrt(a) - math.sqrt(1 - a), abs=1e-5)


def test_timesteps_are_an_even_subsequence_down_to_one():
    sch = Scheduler(100)
    sch.set_timesteps(10)
    assert sch.timesteps.tolist() == [100, 89, 78, 67, 56, 45, 34, 23, 12, 1]
    sch.set_timesteps(10, strength=0.5)  # SDEdit: from l_0 = 50, 5 steps of linspace(50, 1, 5) rounded
    assert sch.timesteps.tolist() == [50, 38, 26, 13, 1]
    sch.set_timesteps(1)
    assert sch.timesteps.tolist() == [100]


def test_one_step_by_hand():
    """From l = 100 to l' = 89 (10 steps of 100) with zero noise: z^l' = sqrt(abar_l') z0 +
    sqrt(1 - abar_l' - sigma^2) eps, eps = (x - sqrt(abar_l) z0) / sqrt(1 - abar_l),
    sigma^2 = (1 - abar_l') / (1 - abar_l) * (1 - abar_l / abar_l')."""
    sch = Scheduler(100)
    sch.set_timesteps(10)
    a_t, a_s = sch.abar[99].item(), sch.abar[88].item()  # abar_100 (beta clamped), abar_89
    z0, x = torch.tensor([0.5]), torch.tensor([1.5])
    eps = (1.5 - math.sqrt(a_t) * 0.5) / math.sqrt(1 - a_t)
    sigma2 = (1 - a_s) / (1 - a_t) * (1 - a_t / a_s)
    want = math.sqrt(a_s) * 0.5 + math.sqrt(1 - a_s - sigma2) * eps
    out = sch.step(z0, 100, x, noise=torch.zeros(1))
    assert out.prev_sample.item() == pytest.approx(want, rel=1e-3)  # float32 against float64
    assert torch.equal(out.pred_original_sample, z0)
    assert a_s == pytest.approx(abar(89, 100), rel=1e-4)


def test_the_last_step_returns_the_prediction():
    sch = Scheduler(10)
    sch.set_timesteps(2)
    ls = sch.timesteps.tolist()
    assert ls == [10, 1]
    sch.step(torch.zeros(1), 10, torch.ones(1), noise=torch.zeros(1))
    z0 = torch.tensor([0.25])
    assert torch.equal(sch.step(z0, 1, torch.ones(1)).prev_sample, z0)


def test_steps_out_of_order_are_refused():
    sch = Scheduler(10)
    with pytest.raises(RuntimeError, match="before set_timesteps"):
        sch.step(torch.zeros(1), 10, torch.zeros(1))
    sch.set_timesteps(2)
    with pytest.raises(RuntimeError, match="expected 10"):
        sch.step(torch.zeros(1), 1, torch.zeros(1))
    sch.step(torch.zeros(1), 10, torch.zeros(1), noise=torch.zeros(1))
    sch.step(torch.zeros(1), 1, torch.zeros(1))
    with pytest.raises(RuntimeError, match="after the last"):
        sch.step(torch.zeros(1), 1, torch.zeros(1))


def test_ancestral_keeps_the_known_values_and_a_perfect_denoiser_gives_the_truth():
    truth = torch.linspace(-1, 1, 12)[None].repeat(3, 1)  # (B, T)
    gap = torch.zeros(3, 12, dtype=torch.bool)
    gap[:, 4:8] = True
    known = torch.where(gap, torch.full_like(truth, 9.0), truth)
    out = ancestral(lambda x, l: truth, known, gap, Scheduler(20), 5, torch.Generator().manual_seed(0))
    assert torch.equal(out[~gap], known[~gap]) and torch.allclose(out[gap], truth[gap])
