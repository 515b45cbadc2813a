"""The spectral radius rho of the greedy value backup, and the value guard's clips, with the GP
read-out (the paper's eq. 8) and the averaging read-out (``ValueConfig.form``), on the pendulum
and the blimp (issue 29).

* pendulum: the deterministic preset agent learns ``--episodes`` episodes per seed;
  after each episode ``backup_spectral_radius()``, the guard's clipped sweeps and divergences,
  and the greedy evaluation error (``sum phi^2``);
* blimp: Fig. 3's flight from scratch (``run_online_learning``, ``--duration`` s); rho of the
  learned checkpoint, the clipped sweeps over the flight, the steady-state error.

Writes ``--out`` (JSON). Every agent is deterministic (``background=False``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def pendulum(seed: int, form: str, episodes: int) -> dict:
    from torchgpvi.envs import PaperPendulum
    from torchgpvi.evaluation import pendulum_evaluator
    from torchgpvi.presets import pendulum_agent
    from torchgpvi.training import train

    agent = pendulum_agent(seed, background=False, value_form=form)
    rho, clipped, div = [], [], []

    def on_episode(rec) -> None:
        rho.append(agent.backup_spectral_radius())
        clipped.append(agent.guard.clipped_sweeps)
        div.append(agent.divergences)

    t0 = time.perf_counter()
    recs = train(
        PaperPendulum(),
        agent,
        episodes,
        evaluate=pendulum_evaluator,
        seed=seed,
        on_episode=on_episode,
    )
    return {
        "system": "pendulum",
        "seed": seed,
        "form": form,
        "rho_by_episode": rho,
        "clipped_sweeps_by_episode": clipped,
        "divergences_by_episode": div,
        "sweeps": agent.num_sweeps,
        "eval_error_by_episode": [r.eval_error for r in recs],
        "seconds": time.perf_counter() - t0,
    }


def blimp(seed: int, form: str, duration: float) -> dict:
    """Fig. 3's flight from scratch (as ``run_online_learning`` flies it: from rest at 0.6 m,
    epsilon-greedy, learning every step), then rho of the learned agent and a greedy run."""
    from torchgpvi.envs.blimp import Blimp
    from torchgpvi.evaluation import evaluate_blimp
    from torchgpvi.experiments.blimp_flight import fly
    from torchgpvi.presets import blimp_agent
    from torchgpvi.statistics import steady_state_error

    t0 = time.perf_counter()
    steps = int(round(duration / Blimp().params.dt))
    env = Blimp(max_steps=steps)
    agent = blimp_agent(seed, background=False, value_form=form)
    flight = fly(env, steps, agent=agent, seed=seed, start_h=0.6, tag="fig3")
    rho = agent.backup_spectral_radius()
    greedy = evaluate_blimp(lambda o: agent.act(o, explore=False), env, steps=240).error
    return {
        "system": "blimp",
        "seed": seed,
        "form": form,
        "rho_learned": rho,
        "value_target_max": float(agent.value.targets.max()),
        "clipped_sweeps": agent.guard.clipped_sweeps,
        "divergences": agent.divergences,
        "sweeps": agent.num_sweeps,
        "steady_state_error_m": steady_state_error(flight.time, flight.d, 60.0),
        "greedy_eval_error_m": float(greedy),
        "seconds": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("system", choices=["pendulum", "blimp"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--forms", nargs="+", default=["gp", "averager"])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    runs = []
    for form in a.forms:
        for seed in a.seeds:
            if a.system == "pendulum":
                r = pendulum(seed, form, a.episodes)
            else:
                r = blimp(seed, form, a.duration)
            runs.append(r)
            print(json.dumps({k: v for k, v in r.items() if "by_episode" not in k}), flush=True)
    out = {"system": a.system, "args": vars(a), "runs": runs}
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1, default=float)
    np.seterr()


if __name__ == "__main__":
    main()
