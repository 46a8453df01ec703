"""Headless world throughput: tdec's pymunk navigation versus mpe2's ``simple_spread_v3``.

Both run through the PettingZoo ``parallel_env`` ``step(dict)`` API with observations and
rewards computed, random actions pregenerated (so sampling is not timed), and resets included
whenever an episode ends. Time is this process's CPU time, so other load on a shared machine
does not distort the comparison (on an idle machine it equals wall-clock time).

For N > 3 the navigation room is enlarged to keep the robot density of the 3-robot, 2 m x 2 m
room (32 robots of radius 0.15 m cannot even be placed apart in it); MPE has no walls, so its
arena needs no such change. The world with walls (``obstacles``) runs at its defaults: a random
6 m x 6 m map per episode (its distance fields and scanner built at every reset, which is timed),
32 beams of 3.5 m.

Run: ``python -m tdec_sim.core.bench [--seconds 2] [--agents 3 8 32]``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from tdec_sim.core.scenarios import DynamicTargetsEnv, NavigationEnv, ObstacleEnv, TreasureHuntEnv

_POOL = 512  # distinct pregenerated joint actions, cycled


def steps_per_second(env: Any, sample: Callable[[np.random.Generator], dict], seconds: float) -> float:
    """Env steps per CPU second over about ``seconds``, resets included."""
    rng = np.random.default_rng(0)
    pool = [sample(rng) for _ in range(_POOL)]
    env.reset(seed=0)
    steps = 0
    start = time.process_time()
    deadline = start + seconds
    while True:
        for joint in pool:
            env.step(joint)
            steps += 1
            if not env.agents:
                env.reset()
        if time.process_time() >= deadline:
            return steps / (time.process_time() - start)


def _box_sampler(env: Any) -> Callable[[np.random.Generator], dict]:
    """Uniform joint actions inside each agent's Box action space, as float32 like space.sample()."""
    agents = list(env.possible_agents)
    spaces = [env.action_space(a) for a in agents]

    def sample(rng: np.random.Generator) -> dict:
        return {a: rng.uniform(s.low, s.high).astype(np.float32) for a, s in zip(agents, spaces, strict=True)}

    return sample


def _discrete_sampler(env: Any) -> Callable[[np.random.Generator], dict]:
    agents = list(env.possible_agents)
    sizes = [int(env.action_space(a).n) for a in agents]
    return lambda rng: {a: int(rng.integers(n)) for a, n in zip(agents, sizes, strict=True)}


def _mpe_env(n: int, max_steps: int) -> Any | None:
    """mpe2's simple_spread with continuous actions, or None when mpe2 is not installed."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    return simple_spread_v3.parallel_env(N=n, continuous_actions=True, max_cycles=max_steps)


def world_rates(seconds: float = 4.0, rounds: int = 4, obstacle_agents: Sequence[int] = (4, 8)) -> dict[str, Any]:
    """Steps/s of B (navigation, N = 3) and of the world with walls at each of ``obstacle_agents``, and
    their ratios to B: measured in ``rounds`` alternating blocks in one process, so that every world
    sees the same machine state, each world's best block counting (the blocks other load hit least)."""
    envs = {("navigation", 3): NavigationEnv(num_agents=3)}
    envs.update({("obstacles", n): ObstacleEnv(num_agents=n) for n in obstacle_agents})
    best = dict.fromkeys(envs, 0.0)
    for _ in range(rounds):
        for key, env in envs.items():
            best[key] = max(best[key], steps_per_second(env, _box_sampler(env), seconds / rounds))
    b = best[("navigation", 3)]
    return {"rows": [{"world": world, "N": n, "steps_per_s": rate, "ratio_to_b": rate / b}
                     for (world, n), rate in best.items()]}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timing budget per row")
    parser.add_argument("--agents", type=int, nargs="+", default=[3, 8, 32], help="navigation robot counts")
    args = parser.parse_args(argv)

    rows: list[tuple[str, int, float, float | None]] = []
    mpe_missing = False
    for n in args.agents:
        env = NavigationEnv(num_agents=n, half_extent=max(1.0, math.sqrt(n / 3.0)))
        ours = steps_per_second(env, _box_sampler(env), args.seconds)
        mpe = _mpe_env(n, env.max_steps)
        theirs = None
        if mpe is None:
            mpe_missing = True
        else:
            theirs = steps_per_second(mpe, _box_sampler(mpe), args.seconds)
            mpe.close()
        rows.append((f"navigation (half_extent {env.half_extent:.2f} m)", n, ours, theirs))
    for n in (4, 8):
        walls = ObstacleEnv(num_agents=n)
        rows.append(("obstacles (random maps, 32 beams)", n, steps_per_second(walls, _box_sampler(walls), args.seconds),
                     None))
    dyn = DynamicTargetsEnv()
    rows.append(("dynamic_targets", dyn.num_robots, steps_per_second(dyn, _box_sampler(dyn), args.seconds), None))
    hunt = TreasureHuntEnv()
    rows.append(("treasure_hunt", 2, steps_per_second(hunt, _discrete_sampler(hunt), args.seconds), None))

    print(f"{'world':<36} {'N':>3} {'tdec steps/s':>13} {'mpe2 steps/s':>13} {'tdec/mpe2':>10}")
    for name, n, ours, theirs in rows:
        mpe_col = f"{theirs:13.0f}" if theirs is not None else f"{'-':>13}"
        ratio = f"{ours / theirs:9.1f}x" if theirs is not None else f"{'-':>10}"
        print(f"{name:<36} {n:>3} {ours:13.0f} {mpe_col} {ratio}")
    if mpe_missing:
        print("mpe2 is not installed, so there is no MPE baseline: pip install mpe2 (see requirements.txt)")


if __name__ == "__main__":
    main()
