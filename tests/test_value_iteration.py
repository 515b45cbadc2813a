"""The batched backup: the cached sweep path equals the plain one, step after step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchgpvi.envs import PaperPendulum
from torchgpvi.presets import pendulum_agent
from torchgpvi.testing import DTYPES, devices, tolerances


def _steps(agent, n: int) -> None:
    """``n`` acted and observed steps of the paper's pendulum from seed 0."""
    env = PaperPendulum()
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        a = agent.act(obs)
        nxt, _, _, _, _ = env.step(a)
        agent.observe(obs, a, nxt)
        obs = nxt


@pytest.mark.parametrize(
    "capacity, eviction", [(None, "oldest"), ((31, 10), "oldest"), ((31, 10), "informative")]
)
def test_cached_grid_and_backup_equal_the_uncached_computation_during_learning(capacity, eviction):
    agent = pendulum_agent(
        0,
        eviction_value=eviction,
        eviction_dynamics=eviction,
        background=False,
        value_points=30,
        n_actions=11,
        train_every=7,
        hyper_steps=5,
        capacity_value=capacity[0] if capacity else None,
        capacity_dynamics=capacity[1] if capacity else None,
    )
    env = PaperPendulum()
    obs, _ = env.reset(seed=0)
    qf = agent.q_function
    for t in range(40):
        a = agent.act(obs)
        nxt, _, _, _, _ = env.step(a)
        agent.observe(obs, a, nxt)  # adds, projections and hyperparameter rounds
        obs = nxt
        S, A = agent.value.inputs, agent.action_grid
        with torch.no_grad():
            cached = qf.sweep(A)
        with torch.enable_grad():  # the uncached path (it is what gradients go through)
            plain = qf.backup(S, A)
        assert torch.allclose(cached.q, plain.q.detach(), atol=1e-8, rtol=1e-10), t
    plan = qf.next_state._plan
    assert plan is not None and plan.reused + plan.extended > 0
    if capacity:
        assert agent.value.n_evicted > 0 and agent.dynamics.n_evicted > 0


def test_grid_builds_its_queries_anew_and_equals_the_plain_prediction():
    agent = pendulum_agent(0, background=False, value_points=10, n_actions=5)
    S, A = agent.value.inputs, agent.action_grid
    mu, var = agent.next_state.grid(S, A)
    mu2, var2 = agent.next_state(S.unsqueeze(1), A.unsqueeze(0))
    assert mu.shape == (10, 5, 2) and torch.allclose(mu, mu2) and torch.allclose(var, var2)
    assert agent.next_state._plan is None  # nothing kept for states that are not a support
    assert np.isfinite(mu.numpy()).all()


def test_support_grid_follows_the_value_gps_events_never_a_content_diff():
    """The support states' plan follows GP^v's change events: evictions and appends reuse it
    however many there were; other actions (another tensor, even if equal) or a reset (a
    reloaded state) rebuild it."""
    agent = pendulum_agent(0, background=False, value_points=12, n_actions=5, capacity_value=14)
    ns, value, A = agent.next_state, agent.value, agent.action_grid
    with torch.no_grad():
        ns.support_grid(value, A)
        plan = ns._plan
        g = torch.Generator().manual_seed(0)
        for _ in range(9):  # beyond the old limit of 4 dropped states per call
            value.add(torch.rand(1, 2, generator=g, dtype=torch.float64), torch.zeros(1, 1))
        mu, var = ns.support_grid(value, A)
        assert ns._plan is plan and plan.num_queries == 14 * A.shape[0]
        mu2, var2 = ns(value.inputs.unsqueeze(1), A.unsqueeze(0))
        assert torch.allclose(mu, mu2, atol=1e-10) and torch.allclose(var, var2, atol=1e-10)
        ns.support_grid(value, A.clone())  # equal actions, another tensor: identity decides
        assert ns._plan is not plan
        plan = ns._plan
        value.load_state_dict(value.state_dict())  # replaced wholesale: rebuilt
        ns.support_grid(value, A)
        assert ns._plan is not plan


def test_grid_drops_the_rows_of_informatively_removed_value_states():
    """An informative GP^v removes states anywhere: the plan drops their ``p`` rows each and
    stays the same object; results equal the plain computation."""
    agent = pendulum_agent(
        0,
        background=False,
        value_points=12,
        n_actions=5,
        capacity_value=12,
        eviction_value="informative",
    )
    ns, value, A = agent.next_state, agent.value, agent.action_grid
    assert value.eviction == "informative"
    g = torch.Generator().manual_seed(0)
    value.set_targets(torch.randn(12, 1, generator=g, dtype=torch.float64))
    with torch.no_grad():
        ns.support_grid(value, A)
        plan = ns._plan
        seen = []
        value.add_listener(seen.append)
        for step in range(6):
            m = 1 + step % 3
            x = torch.rand(m, 2, generator=g, dtype=torch.float64) * 4 - 2
            value.add(x, torch.randn(m, 1, generator=g, dtype=torch.float64))
            if step % 2:
                mu, var = ns.support_grid(value, A)
                mu2, var2 = ns(value.inputs.unsqueeze(1), A.unsqueeze(0))
                assert torch.allclose(mu, mu2, atol=1e-10) and torch.allclose(var, var2, atol=1e-10)
        assert ns._plan is plan and plan.num_queries == 12 * A.shape[0]
        assert any(c.kind == "remove" and c.indices != tuple(range(c.count)) for c in seen)


def test_q_function_uses_the_value_gps_one_output():
    agent = pendulum_agent(0, background=False, value_points=10, n_actions=5, value_form="gp")
    agent.value.set_targets(torch.linspace(-1, 1, 10, dtype=torch.float64).unsqueeze(-1))
    S, A = agent.value.inputs, agent.action_grid
    with torch.no_grad():
        res = agent.q_function.backup(S, A)
        mu, var = agent.next_state.grid(S, A)
        ev = agent.value.expected_mean(mu, var)  # m x p x 1
    assert res.q.shape == (10, 5) and res.values.shape == (10,)
    assert torch.allclose(res.q, res.expected_reward + agent.q_function.gamma * ev[..., 0])
    assert not hasattr(agent.q_function, "value_low")


@pytest.mark.parametrize("preset", ["pendulum", "blimp"])
def test_the_lean_act_path_equals_the_q_function_while_the_models_change(preset):
    """QFunction.at_state (act's grid argmax) against QFunction on the same models: periodic
    and plain states, an empty GP^d (fallback), new data, new hyperparameters, float32."""
    from torchgpvi.presets import blimp_agent

    make = pendulum_agent if preset == "pendulum" else blimp_agent
    agent = make(3, background=False, value_points=30, train_every=7, hyper_steps=5)
    lean = agent.q_function.at_state
    rng = np.random.default_rng(3)
    low, high = np.array(agent.config.state_low), np.array(agent.config.state_high)

    def check():
        grid = agent.action_grid
        for _ in range(4):
            s = torch.as_tensor(rng.uniform(low, high), dtype=agent.dtype)
            with torch.no_grad():
                ref = agent.q_function(s.unsqueeze(0), grid)[0]
                got = lean(s, grid)
            torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-9)
            assert int(got.argmax()) == int(ref.argmax())

    check()  # empty GP^d: the general path
    for t in range(25):  # data, projections, two hyperparameter rounds
        s = rng.uniform(low, high)
        a = rng.uniform(agent.config.actions.low, agent.config.actions.high)
        s1 = np.clip(s + rng.normal(0, 0.05, 2), low, high)
        agent.observe(s, a, s1)
        if t % 6 == 5:
            check()
    assert agent.dynamics.n_trained >= 1
    check()
    agent.to(torch.float32)
    check_dtype = agent.action_grid.dtype
    assert check_dtype == torch.float32
    s = torch.as_tensor(rng.uniform(low, high), dtype=torch.float32)
    with torch.no_grad():
        torch.testing.assert_close(
            lean(s, agent.action_grid), agent.q_function(s.unsqueeze(0), agent.action_grid)[0]
        )


def test_prepare_computes_the_action_grid_before_the_call():
    """prepare() (run in the tick's slack after an adoption) leaves nothing for the next call
    to compute: the call reuses GP^d's factor's ActionGrid and gives the QFunction's values."""
    agent = pendulum_agent(0, background=False, value_points=20, n_actions=7)
    rng = np.random.default_rng(0)
    for _ in range(8):
        s = rng.uniform([-3.0, -5.0], [3.0, 5.0])
        agent.observe(s, rng.uniform(-5.0, 5.0, 1), s + rng.normal(0, 0.1, 2))
    qf, grid = agent.q_function, agent.action_grid
    qf.prepare(grid)
    pre = agent.dynamics.factor().action_grid(grid)
    s = torch.tensor([0.3, -1.0], dtype=torch.float64)
    with torch.no_grad():
        got = qf.at_state(s, grid)
        ref = qf(s.unsqueeze(0), grid)[0]
    assert agent.dynamics.factor().action_grid(grid) is pre  # nothing rebuilt
    assert agent.dynamics.factor().action_grid(grid.clone()) is not pre  # keyed by identity
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-9)


def test_truncated_sweep_is_within_its_bound_of_the_full_sum_while_the_models_change():
    """The sweep with ``value_truncation`` (the default) against the full eq. 8 sum, step after
    step of learning: Q within ``gamma x tol x sf2 x ||alpha||_1`` and 1e-6 relative; the images
    are cut where GP^v's angle lengthscale allows it and kept where it does not."""
    agent = pendulum_agent(0, background=False, value_points=40, n_actions=7, train_every=5)
    qf, value = agent.q_function, agent.value
    tol = agent.config.value.truncation
    assert tol == 1e-10 and qf.truncation == tol
    env = PaperPendulum()
    obs, _ = env.reset(seed=0)
    seen = set()
    for t in range(30):
        a = agent.act(obs)
        nxt, _, _, _, _ = env.step(a)
        agent.observe(obs, a, nxt)
        obs = nxt
        fv = value.gp.factor()
        for ell_angle in (0.3, float(fv.lengthscale[0, 0]), 2.0):
            ell = fv.lengthscale.clone()
            ell[0, 0] = ell_angle
            value.gp.set_hyperparameters(lengthscale=ell)
            S, A = value.inputs, agent.action_grid
            with torch.no_grad():
                cut = qf.backup(S, A)
                var = qf.next_state.support_grid(value, A)[1]
                M = qf.value_images(S, A, var)
                qf.truncation = 0.0
                full = qf.backup(S, A)
                qf.truncation = tol
            c = value.gp.factor()
            bound = agent.config.gamma * tol * c.outputscale * c.alpha.abs().sum()
            assert (cut.q - full.q).abs().max() <= bound, (t, ell_angle)
            assert ((cut.q - full.q).abs() <= 1e-6 * full.q.abs()).all()
            expect = c.images_needed(tuple(var.reshape(-1, 2).amax(0).tolist()), tol)
            assert M == expect
            seen.add(M)
    assert seen == {0, 1}


def test_truncation_rereads_the_variance_when_the_dynamics_change():
    """The largest next-state variance is cached while GP^d only projects and re-read after
    its factorisation changes: a GP^d that becomes uncertain brings the images back (the
    rule decides on the sweep's actual variances, not on a stale bound)."""
    agent = pendulum_agent(0, background=False, value_points=20, n_actions=5)
    qf, value, dyn = agent.q_function, agent.value, agent.dynamics
    g = torch.Generator().manual_seed(1)
    X = torch.rand(30, 3, generator=g, dtype=torch.float64) * 2 - 1
    dyn.gp.set_train_data(X, 0.1 * torch.randn(30, 2, generator=g, dtype=torch.float64))
    value.set_targets(-torch.rand(20, 1, generator=g, dtype=torch.float64) * 100)
    ell = value.gp.factor().lengthscale.clone()
    ell[0, 0] = 0.3
    value.gp.set_hyperparameters(lengthscale=ell)
    hd = dyn.gp.factor()
    small = torch.full_like(hd.noise, 1e-4)
    dyn.gp.set_hyperparameters(outputscale=10 * small, noise=small)  # var <= 1.1e-3
    S, A = value.inputs, agent.action_grid
    with torch.no_grad():
        qf.backup(S, A)
        assert qf.value_images(S, A, qf.next_state.support_grid(value, A)[1]) == 0
        key = qf._var_key
        dyn.gp.set_targets(dyn.gp.targets * 1.01)  # a projection: same factorisation
        qf.backup(S, A)
        assert qf._var_key is key
        dyn.gp.set_hyperparameters(noise=torch.full_like(hd.noise, 4.0))  # uncertain GP^d
        qf.backup(S, A)
        assert qf._var_key is not key
        var = qf.next_state.support_grid(value, A)[1]
        assert var[..., 0].max() > 4.0
        assert qf.value_images(S, A, var) == 1


def test_exact_policy_evaluation_is_the_limit_of_backups_with_fixed_actions():
    """On a contracting backup (the scenario's GP^v) the solve equals the fixed point that
    repeated fixed-action backups reach, and that fixed point is one: backing it up again
    returns it."""
    from torchgpvi.errors import InputValidationError
    from torchgpvi.testing import scenario_agent

    agent, _ = scenario_agent(40, 60, 11)
    qf, value = agent.q_function, agent.value
    S = value.inputs
    with torch.no_grad():
        actions = qf.backup(S, agent.action_grid).actions
        pe = qf.evaluate_policy(actions)
        assert bool(pe.contraction) and 0 < float(pe.radius) < 1
        y = value.targets[:, 0].clone()
        for _ in range(3000):  # plain iteration of the same linear backup
            value.set_targets(y.unsqueeze(-1))
            y = qf(S, actions)[0]
        assert torch.allclose(y, pe.values, rtol=1e-8, atol=1e-8)
        value.set_targets(pe.values.unsqueeze(-1))
        again = qf(S, actions)[0]
        assert torch.allclose(again, pe.values, rtol=1e-9, atol=1e-9)
    with pytest.raises(InputValidationError, match="actions"):
        qf.evaluate_policy(actions[:5])


def test_repeated_backups_keep_the_linear_map_and_equal_the_eq8_sum_while_the_models_change():
    """The second repeated backup on unchanged models keeps ``W`` and ``I_R``; every later one is
    ``I_R + gamma W alpha``: the same Q as the plain eq. 8 sum (grad mode, computed afresh),
    for new targets too. Any model change (GP^d add or projection, GP^v add or eviction,
    hyperparameter rounds) makes the next backup compute the sum again."""
    agent = pendulum_agent(
        0,
        background=False,
        value_points=30,
        n_actions=11,
        train_every=7,
        hyper_steps=5,
        capacity_value=33,
        capacity_dynamics=12,
    )
    env = PaperPendulum()
    obs, _ = env.reset(seed=0)
    qf = agent.q_function
    gen = torch.Generator().manual_seed(0)
    for t in range(30):
        a = agent.act(obs)
        nxt, _, _, _, _ = env.step(a)
        agent.observe(obs, a, nxt)  # one sweep: the models changed, no W is built
        obs = nxt
        S, A = agent.value.inputs, agent.action_grid
        hits = qf.operator_hits
        for k in range(4):
            y = agent.value.targets * (1.0 + 0.1 * torch.rand(len(S), 1, generator=gen))
            agent.value.set_targets(y)  # new targets keep the factor's L: the map holds
            with torch.no_grad():
                kept = qf.sweep(A, repeated=True)
            with torch.enable_grad():
                plain = qf.backup(S, A)
            assert torch.allclose(kept.q, plain.q.detach(), atol=1e-9, rtol=1e-11), (t, k)
        # after observe's sweep: backup 1 built W, 2-4 used it; where observe ran a
        # hyperparameter round after its sweep, backup 1 saw new models, 2 built W, 3-4 used it
        assert qf.operator_hits == hits + (2 if agent.num_steps % 7 == 0 else 3), t
        with torch.no_grad():  # sweeps not marked repeated never build W
            qf.sweep(A)
        h = qf.operator_hits  # (that one used the W kept above)
        agent.value.set_targets(agent.value.targets)
        with torch.no_grad():
            for _ in range(3):
                qf.sweep(A)
        assert qf.operator_hits == h + 3  # W survives new targets
    assert agent.value.n_evicted > 0 and agent.dynamics.n_evicted > 0


def test_the_kept_map_is_dropped_when_hyperparameters_change_and_never_kept_past_its_limit():
    from torchgpvi.testing import scenario_agent

    agent, _ = scenario_agent(20, 30, 7, value_form="gp")  # every GP^v parameter moves V
    qf, S, A = agent.q_function, agent.value.inputs, agent.action_grid
    with torch.no_grad():
        for _ in range(5):  # plain sweeps: no W
            qf.sweep(A)
        assert qf.operator_hits == 0
        for _ in range(2):  # the second repeated one builds W
            qf.sweep(A, repeated=True)
        h0 = qf.operator_hits
        before = qf.sweep(A, repeated=True)
        assert qf.operator_hits == h0 + 1
        for gp in (agent.value.gp, agent.dynamics.gp):  # an in-place hyperparameter step
            p = next(iter(gp.parameters()))
            p.add_(0.3)
            changed = qf.sweep(A, repeated=True)
            assert qf.operator_hits == h0 + 1 and not torch.allclose(changed.q, before.q)
            with torch.enable_grad():
                plain = qf.backup(S, A)
            assert torch.allclose(changed.q, plain.q.detach(), atol=1e-9, rtol=1e-11)
            before = changed
    # a new truncation: W sums other images
    agent2 = pendulum_agent(0, background=False, value_points=30, n_actions=5)
    _steps(agent2, 3)
    q2, S2, A2 = agent2.q_function, agent2.value.inputs, agent2.action_grid
    q2.truncation = 0.5  # keeps fewer images than the full sum wherever it can
    with torch.no_grad():
        for _ in range(3):
            q2.sweep(A2, repeated=True)  # keeps W (fewer images)
        h = q2.operator_hits
        assert h > 0
        q2.truncation = 0.0
        full = q2.sweep(A2, repeated=True).q
    assert q2.operator_hits == h
    with torch.enable_grad():
        plain = q2.backup(S2, A2).q.detach()
    assert torch.allclose(full, plain, atol=1e-9, rtol=1e-11)
    small = type(qf)(qf.next_state, qf.value, qf.reward, qf.gamma, cache_limit=S.shape[0])
    with torch.no_grad():
        for _ in range(4):
            small.sweep(A, repeated=True)
    assert small.operator_hits == 0


def test_repeated_sweeps_reach_the_fixed_point_of_the_greedy_backup():
    """On a contracting backup (the scenario's GP^v) repeated sweeps end where the targets are
    their own greedy backup: the exact evaluation (a linear solve) of the greedy policy at the
    end gives the same values."""
    from torchgpvi.testing import scenario_agent

    # no clamp (a linear fixed point); gamma 0.9: a contraction with margin (at 0.995 the radius
    # is 0.998 and the greedy actions keep switching)
    agent, _ = scenario_agent(40, 60, 11, value_bounds=False, gamma=0.9, value_form="gp")
    agent.value.set_targets(torch.zeros(40, 1, dtype=torch.float64))
    n = 0
    while n < 5000:
        before = agent.value.targets.clone()
        agent.sweep(repeated=True)
        n += 1
        if float((agent.value.targets - before).abs().max()) <= 1e-12:
            break
    assert 1 < n < 5000
    qf = agent.q_function
    with torch.no_grad():
        greedy = qf.sweep(agent.action_grid)
        pe = qf.evaluate_policy(greedy.actions)
    y = agent.value.targets[:, 0]
    assert bool(pe.contraction) and qf.operator_hits > 0
    assert torch.allclose(greedy.values, y, rtol=1e-10, atol=1e-9)
    assert torch.allclose(pe.values, y, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize(
    "key, value",
    [
        ("sweep_tolerance", 1e-3),
        ("sweep_limit", 10),
        ("sweep_guard", False),
        ("exploration_bonus", 1.0),
        ("backup", "gradient"),
        ("coarse_points", 3),
        ("value_cutoff", 1e-10),
    ],
)
def test_the_settings_that_lost_are_gone(key, value):
    """Their own measurements showed they lose (docs/history.md): the settings were deleted,
    and the agent's methods that served them too."""
    from torchgpvi.errors import InputValidationError

    with pytest.raises(InputValidationError, match=key):
        pendulum_agent(0, background=False, **{key: value})
    agent = pendulum_agent(0, background=False, value_points=5)
    for name in ("converge_values", "sweep_to_tolerance", "coarse_grid", "grid_greedy"):
        assert not hasattr(agent, name), name
    assert not hasattr(agent.q_function, "backup_gradient")


def test_a_saved_configuration_with_a_removed_setting_loads_only_at_its_old_default():
    from torchgpvi.config import AgentConfig
    from torchgpvi.errors import InputValidationError

    cfg = pendulum_agent(0, background=False).config
    data = cfg.to_dict()
    old = {**data, "sweep_tolerance": 0.0, "exploration_bonus": 0.0}
    old["actions"] = {**data["actions"], "backup": "grid", "coarse_points": 5}
    old["value"] = {**data["value"], "cutoff": 0.0}
    assert AgentConfig.from_dict(old) == cfg
    with pytest.raises(InputValidationError, match="actions.backup: this setting was removed"):
        AgentConfig.from_dict({**old, "actions": {**old["actions"], "backup": "gradient"}})
    with pytest.raises(InputValidationError, match="sweep_tolerance"):
        AgentConfig.from_dict({**old, "sweep_tolerance": 1e-3})


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: str(t).removeprefix("torch."))
def test_the_backup_act_and_policy_evaluation_in_every_dtype_and_device(dtype, device):
    """One scenario (same support sets, hyperparameters and targets) built at each dtype and
    device: the cached backup equals the uncached one and the float64 CPU one to the dtype's
    accuracy, act's grid argmax equals Q's, and every result stays in the dtype and on the
    device."""
    from torchgpvi.testing import scenario_agent

    agent, _ = scenario_agent(30, 40, 7, dtype=dtype, device=device)
    ref, _ = scenario_agent(30, 40, 7)
    qf, S, A = agent.q_function, agent.value.inputs, agent.action_grid
    tol = tolerances(dtype, loose=True)
    with torch.no_grad():
        cached = qf.sweep(A)
        mine = (cached.q, cached.values, cached.actions)
        assert all(x.dtype == dtype and x.device.type == device for x in mine)
        want = ref.q_function.backup(ref.value.inputs, ref.action_grid)
    with torch.enable_grad():
        plain = qf.backup(S, A)
    scale = float(want.q.abs().max())
    torch.testing.assert_close(cached.q, plain.q.detach(), rtol=0, atol=tol.rtol * scale)
    err = (cached.q.cpu().double() - want.q).abs().max()
    assert float(err) <= (1e-3 if dtype == torch.float32 else 1e-9) * scale
    lean = qf.at_state
    with torch.no_grad():
        for s in S[:5]:
            got, q = lean(s, A), qf(s.unsqueeze(0), A)[0]
            assert got.dtype == dtype and got.device.type == device
            torch.testing.assert_close(got.reshape(q.shape), q, rtol=0, atol=tol.rtol * scale)
        pe = qf.evaluate_policy(cached.actions)
        assert pe.values.dtype == dtype and pe.values.device.type == device
        pe64 = ref.q_function.evaluate_policy(want.actions)
    if torch.equal(cached.actions.cpu().double(), want.actions):  # the same greedy policy
        rel = (pe.values.cpu().double() - pe64.values).abs().max() / pe64.values.abs().max()
        assert float(rel) <= (1e-2 if dtype == torch.float32 else 1e-8)
    a = agent.act(S[0].cpu().numpy(), explore=False)
    assert a.dtype == np.dtype(str(dtype).removeprefix("torch.")) and a.shape == (1,)
