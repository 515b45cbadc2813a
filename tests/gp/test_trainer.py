"""HyperparameterTrainer: synchronous and sliced rounds, the one failure path, no thread mode."""

from __future__ import annotations

import pytest
import torch

from torchgpvi.errors import InputValidationError, TrainerError
from torchgpvi.gp import HyperparameterTrainer, OnlineGP


def sine_gp(gen, n=200):
    gp = OnlineGP(1, nu=0.05, noise_floor=1e-6)
    for _ in range(n):
        x = torch.rand(1, generator=gen, dtype=torch.float64) * 6 - 3
        gp.observe(
            x, torch.sin(3 * x[0]) + 0.01 * torch.randn((), generator=gen, dtype=torch.float64)
        )
    return gp


def test_synchronous_step_improves_the_likelihood_and_is_reproducible():
    results = []
    for _ in range(2):
        gp = sine_gp(torch.Generator().manual_seed(3))
        before = float(gp.gp.mll())
        tr = HyperparameterTrainer(gp, steps=60, lr=0.05)
        rnd = tr.step()
        assert rnd is not None and rnd.n == len(gp)
        assert float(gp.gp.mll()) > before
        results.append(gp.hyperparameters())
    assert torch.equal(results[0].lengthscale, results[1].lengthscale)
    assert torch.equal(results[0].noise, results[1].noise)


def test_too_few_points_skip_the_round():
    gp = OnlineGP(1, nu=0.1)
    gp.observe([0.0], 1.0)
    assert HyperparameterTrainer(gp, min_points=3).step() is None


def test_a_failed_synchronous_step_raises_and_leaves_the_trainer_usable(gen):
    gp = sine_gp(gen, n=40)
    calls = {"n": 0}

    def once(model, steps, lr):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("first round fails")
        return model.fit(steps=steps, lr=lr)

    tr = HyperparameterTrainer(gp, steps=5, fit_fn=once)
    with pytest.raises(TrainerError, match="first round fails"):
        tr.step()
    assert len(tr.errors) == 1
    assert tr.step().n == len(gp)  # a round on the whole support set


def test_synchronous_failure_raises_and_keeps_hyperparameters(gen):
    gp = sine_gp(gen, n=50)
    good = gp.hyperparameters()

    def nan_fit(model, steps, lr):
        with torch.no_grad():
            model.kernel.raw_outputscale.fill_(float("nan"))
        return [float("nan")]

    with pytest.raises(TrainerError, match="non-finite"):
        HyperparameterTrainer(gp, fit_fn=nan_fit).step()
    assert torch.equal(gp.hyperparameters().outputscale, good.outputscale)


def test_per_output_noise_floors_survive_standardisation(gen):
    """Outputs of very different scale: each keeps its own noise, none is lifted to a floor
    inflated by the other's scale."""
    x = torch.rand(150, 1, generator=gen, dtype=torch.float64) * 6 - 3
    gp = OnlineGP(1, num_outputs=2, nu=0.0, noise_floor=1e-6)
    for xi in x:
        y = torch.stack([0.01 * torch.sin(xi[0]), 10 * torch.sin(xi[0])])
        gp.observe(xi, y + 1e-2 * torch.randn(2, generator=gen, dtype=torch.float64))
    tr = HyperparameterTrainer(gp, steps=200, lr=0.05)
    tr.step()
    tr.step()
    noise = gp.hyperparameters().noise
    assert noise[1] < 1e-2, noise  # true noise variance 1e-4; the inflated floor was 1.0


def test_min_noise_ratio_is_gone(gen):
    """Measured to lose (docs/experiments.md history): the setting was deleted."""
    with pytest.raises(TypeError, match="min_noise_ratio"):
        HyperparameterTrainer(sine_gp(gen, n=5), min_noise_ratio=0.01)  # type: ignore[call-arg]


def test_a_sliced_round_is_the_synchronous_round_bit_for_bit():
    """step_iter(7) yields between slices of 7 Adam steps; exhausted, it leaves exactly the
    hyperparameters step() leaves on an identical GP, and returns the same round."""
    a, b = (sine_gp(torch.Generator().manual_seed(5), n=60) for _ in range(2))
    ref = HyperparameterTrainer(a, steps=30, lr=0.05).step()
    tr = HyperparameterTrainer(b, steps=30, lr=0.05)
    gen = tr.step_iter(7)
    yields = 0
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            rnd = stop.value
            break
        yields += 1
        assert b.n_trained == 0  # nothing applied before the round ends
    assert yields == 4  # slices of 7, 7, 7, 7, 2 steps
    assert rnd is not None and (rnd.n, rnd.loss) == (ref.n, ref.loss)
    ha, hb = a.hyperparameters(), b.hyperparameters()
    for field in ("lengthscale", "outputscale", "noise"):
        assert torch.equal(getattr(ha, field), getattr(hb, field))
    assert b.n_trained == 1


def test_a_sliced_round_checks_its_slice_at_once_and_fails_like_step(gen):
    gp = sine_gp(gen, n=30)
    tr = HyperparameterTrainer(gp, steps=5)
    with pytest.raises(InputValidationError, match="slice_steps"):
        tr.step_iter(0)
    tr.fit_fn = lambda model, steps, lr: (_ for _ in ()).throw(RuntimeError("sliced fault"))
    good = gp.hyperparameters()
    with pytest.raises(TrainerError, match="sliced fault"):
        list(tr.step_iter(2))
    assert torch.equal(gp.hyperparameters().lengthscale, good.lengthscale)
    assert len(tr.errors) == 1


def test_lbfgs_reaches_the_optimum_of_a_long_adam_fit():
    """The quasi-Newton fit (17 function evaluations here) ends where 400 Adam steps at
    lr 0.1 end, on the same exact marginal likelihood."""
    adam, lbfgs = (sine_gp(torch.Generator().manual_seed(5), n=40).gp for _ in range(2))
    adam.fit(steps=400, lr=0.1)
    losses = lbfgs.fit(steps=50, lr=1.0, optimizer="lbfgs")
    assert len(losses) < 40
    assert float(lbfgs.mll()) == pytest.approx(float(adam.mll()), abs=1e-6)
    ha, hb = adam.hyperparameters(), lbfgs.hyperparameters()
    for field in ("lengthscale", "outputscale", "noise"):
        assert torch.allclose(getattr(ha, field), getattr(hb, field), rtol=5e-3)


def test_an_lbfgs_trainer_round_improves_the_likelihood_and_runs_as_one_slice():
    a, b = (sine_gp(torch.Generator().manual_seed(5), n=60) for _ in range(2))
    before = float(a.gp.mll())
    ref = HyperparameterTrainer(a, steps=30, optimizer="lbfgs").step()
    assert ref is not None and float(a.gp.mll()) > before
    gen = HyperparameterTrainer(b, steps=30, optimizer="lbfgs").step_iter(5)
    with pytest.raises(StopIteration) as stop:
        next(gen)  # an L-BFGS round is not sliced
    assert stop.value.value.loss == ref.loss
    assert torch.equal(a.hyperparameters().lengthscale, b.hyperparameters().lengthscale)


def test_a_bad_optimizer_is_refused_by_name(gen):
    gp = sine_gp(gen, n=10)
    with pytest.raises(InputValidationError, match="optimizer"):
        HyperparameterTrainer(gp, optimizer="sgd")
    with pytest.raises(InputValidationError, match="optimizer"):
        gp.gp.fit_iter(5, 0.1, optimizer="newton")


def test_the_thread_mode_is_gone(gen):
    """Background training is the learner process's (torchgpvi.learning): the trainer has no
    thread, and an OnlineGP takes a round's result at once (no offered set waits)."""
    tr = HyperparameterTrainer(sine_gp(gen, n=20), steps=3)
    for name in ("start", "stop", "restart", "poll", "running", "failed", "__enter__"):
        assert not hasattr(tr, name), name
    with pytest.raises(TypeError, match="interval"):
        HyperparameterTrainer(sine_gp(gen, n=5), interval=1.0)  # type: ignore[call-arg]
    gp = tr.target
    before = gp.hyperparameters().lengthscale.clone()
    assert tr.step() is not None and gp.n_trained == 1
    assert not torch.equal(gp.hyperparameters().lengthscale, before)
    assert not hasattr(gp, "offer_hyperparameters") and not hasattr(gp, "apply_offered")
