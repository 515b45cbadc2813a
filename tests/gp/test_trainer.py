"""HyperparameterTrainer: synchronous rounds, thread stress, the one failure path, restart."""

from __future__ import annotations

import threading
import time
import warnings

import pytest
import torch

from torchgpvi.errors import InputValidationError, TrainerError
from torchgpvi.gp import GaussianProcess, HyperparameterTrainer, OnlineGP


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


def test_thread_stress_predictions_see_old_or_new_hyperparameters(gen):
    gp = sine_gp(gen)
    published: list[dict] = [{k: v.clone() for k, v in gp.gp.state_dict().items()}]
    lock = threading.Lock()

    offer = gp.offer_hyperparameters

    def recording_offer(state):
        with lock:
            published.append({k: v.clone() for k, v in state.items()})
        offer(state)

    gp.offer_hyperparameters = recording_offer

    tr = HyperparameterTrainer(gp, steps=5, lr=0.05)
    xq = torch.tensor([[0.3]], dtype=torch.float64)
    preds = []
    with tr:
        for i in range(5000):
            m, v = gp.predict(xq)
            preds.append((float(m[0]), float(v[0])))
            if i % 500 == 0:
                gp._version += 1  # make the trainer run another round
    stop_started = time.perf_counter()
    tr.stop()
    assert time.perf_counter() - stop_started < 1.0
    assert len(published) > 2, "the trainer never published"
    # every prediction equals the prediction under one of the published hyperparameter sets
    ref = GaussianProcess(gp.inputs, gp.targets, noise_floor=1e-6)
    candidates = []
    for state in published:
        ref.load_state_dict(state)
        with torch.no_grad():
            m, v = ref.predict(xq)
        candidates.append((float(m[0]), float(v[0])))
    cand = torch.tensor(candidates)
    p = torch.tensor(preds)
    assert torch.isfinite(p).all()
    dist = (p.unsqueeze(1) - cand.unsqueeze(0)).abs().amax(-1).amin(-1)
    assert float(dist.max()) < 1e-10


def _wait_failed(tr: HyperparameterTrainer) -> None:
    deadline = time.time() + 10
    while not tr.failed and time.time() < deadline:
        time.sleep(0.01)
    deadline = time.time() + 10
    while tr.running and time.time() < deadline:  # the thread ends right after storing it
        time.sleep(0.01)


def test_injected_failure_is_raised_once_and_stays_until_restart(gen):
    gp = sine_gp(gen, n=100)
    good = gp.hyperparameters()
    calls = {"n": 0}

    def faulty_fit(model, steps, lr):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("injected fault")
        return model.fit(steps=steps, lr=lr)

    tr = HyperparameterTrainer(gp, steps=20, fit_fn=faulty_fit)
    tr.start()
    _wait_failed(tr)
    assert tr.failed and not tr.running
    # the owner's model keeps working with the last good hyperparameters and says nothing:
    # reporting is the trainer's (poll), warning the trainer's owner's
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m, _ = gp.predict(torch.zeros(1, 1, dtype=torch.float64))
        gp.observe([0.123], 0.5)
    assert torch.isfinite(m).all()
    assert torch.equal(gp.hyperparameters().lengthscale, good.lengthscale)
    with pytest.raises(TrainerError, match="injected fault") as info:
        tr.poll()
    assert isinstance(info.value.__cause__, RuntimeError)
    tr.poll()  # raised once
    assert tr.failed, "failed stays True until restart()"
    # no silent restart: start() and step() on a failed trainer raise, and start nothing
    with pytest.raises(TrainerError, match="restart"):
        tr.start()
    with pytest.raises(TrainerError, match="restart"):
        tr.step()
    assert tr.failed and not tr.running and calls["n"] == 1
    tr.poll()  # still not raised again
    tr.restart()
    assert not tr.failed
    deadline = time.time() + 20
    while not tr.history and time.time() < deadline:
        time.sleep(0.01)
    tr.stop()
    assert tr.history, "restarted trainer never completed a round"
    gp.predict(torch.zeros(1, 1, dtype=torch.float64))
    assert not torch.equal(gp.hyperparameters().lengthscale, good.lengthscale)
    assert len(tr.errors) == 1


def test_restart_without_background_only_clears_the_failure(gen):
    gp = sine_gp(gen, n=40)

    def boom(model, steps, lr):
        raise ValueError("boom")

    tr = HyperparameterTrainer(gp, steps=5, fit_fn=boom)
    tr.start()
    _wait_failed(tr)
    assert tr.failed
    tr.restart(background=False)
    assert not tr.failed and not tr.running
    tr.fit_fn = lambda model, steps, lr: model.fit(steps=steps, lr=lr)
    assert tr.step().n == len(gp)  # a round on the whole support set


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
    assert not tr.failed and len(tr.errors) == 1
    tr.poll()  # a synchronous failure was raised by step(); poll has nothing to add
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


def test_context_manager_reraises_a_failure_on_exit(gen):
    gp = sine_gp(gen, n=30)

    def boom(model, steps, lr):
        raise ValueError("boom")

    with pytest.raises(TrainerError, match="boom"):
        with HyperparameterTrainer(gp, fit_fn=boom) as tr:
            _wait_failed(tr)
    assert tr.failed
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the model does not warn: one failure path
        gp.predict(torch.zeros(1, 1, dtype=torch.float64))


def test_stop_interrupts_a_long_round(gen):
    gp = sine_gp(gen, n=100)
    tr = HyperparameterTrainer(gp, steps=10**7)
    tr.start()
    time.sleep(0.3)
    t0 = time.perf_counter()
    tr.stop(timeout=5.0)
    assert time.perf_counter() - t0 < 2.0 and not tr.running
    assert not tr.history  # the interrupted round published nothing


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
    assert len(tr.errors) == 1 and not tr.failed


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
