"""Screen a setting of the demo's learner: 8 seeds, each scored at several budgets on the demo's 50 test episodes.

    nice -n 5 python results/experiments/demo_budget/screen.py NAME --algo mappo_tdec --seeds 1-8 \\
        --budgets 200,300,400,500 [--set KEY=VALUE ...]

The learner starts from the ROS trainer's defaults (``online_defaults``: the paper's table with
``ppo_rollout_steps=500``), then ``--set``; TrainConfig fields (``train_env_kwargs``) go to the run. Each
seed trains as ``tdec train`` does (the same episode seeds, ``Learner.begin_episode``/``set_progress``)
to the largest budget; at each budget the policy is scored without exploration on ``tdec eval``'s test
seeds (TEST_SEED_BASE + j, j < 50: the demo table's episodes), as ``tdec eval RUN --episodes 50`` scores a
run stopped there (mappo and eppo have no schedule over the budget, so a 300-episode run is this run at 300).
Results go to ``NAME.json`` beside this file; ``table`` prints every screen's table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from tdec_policy.core.config import AlgoConfig, TrainConfig, apply_overrides, online_defaults, parse_assignments
from tdec_policy.core.rollout import episode_seed, evaluate
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.train import build_run

HERE = Path(__file__).resolve().parent
TARGET = -199.3  # a third of the way from random actions (-262.7) to the controller (-72.4), issue 41


def seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def screen_seed(train_cfg: TrainConfig, algo_cfg: AlgoConfig, budgets: list[int], test: int) -> dict:
    torch.set_num_threads(1)
    run = build_run(train_cfg, algo_cfg)
    learner, out = run.learner, {}
    start = time.process_time()
    for e in range(max(budgets)):
        learner.begin_episode(e)
        learner.set_progress(e / train_cfg.episodes)
        run.runner.run_episode(episode_seed(train_cfg.seed, e), explore=True, train=True)
        if e + 1 in budgets:
            cpu = time.process_time() - start
            stats = evaluate(run.eval_runner, test, seed_base=TEST_SEED_BASE)
            out[str(e + 1)] = {
                "mean_return": round(stats["mean_return"], 1),
                "success_rate": stats["success_rate"],
                "train_cpu_s": round(cpu, 1),
                "updates": learner.updates,
            }
    return out


def table() -> str:
    lines = [
        "| screen | settings | budget | seeds 1-8 (50 test episodes each) | mean | worst | seeds >= -199.3 "
        "| train CPU s/seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in sorted(HERE.glob("*.json")):
        r = json.loads(f.read_text())
        for budget in r["budgets"]:
            vals = [
                r["seeds"][s][str(budget)]["mean_return"]
                for s in sorted(r["seeds"], key=int)
                if str(budget) in r["seeds"][s]
            ]
            cpu = np.mean(
                [r["seeds"][s][str(budget)]["train_cpu_s"] for s in r["seeds"] if str(budget) in r["seeds"][s]]
            )
            lines.append(
                f"| {r['name']} | {r['algo']} {' '.join(r['overrides']) or 'defaults'} | {budget} | "
                f"{', '.join(f'{v:.1f}' for v in vals)} | {np.mean(vals):.1f} | {min(vals):.1f} | "
                f"{sum(v >= TARGET for v in vals)}/{len(vals)} | {cpu:.0f} |"
            )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name")
    p.add_argument("--algo", default="mappo_tdec")
    p.add_argument("--seeds", type=seeds, default=seeds("1-8"))
    p.add_argument("--budgets", default="200,300,400,500")
    p.add_argument("--test", type=int, default=50)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    if args.name == "table":
        print(table())
        return
    budgets = sorted(int(b) for b in args.budgets.split(","))
    train_cfg, algo_cfg = online_defaults("navigation")
    train_cfg, algo_cfg = apply_overrides(train_cfg, algo_cfg, parse_assignments(args.overrides))
    train_cfg = dataclasses.replace(train_cfg, algo=args.algo, episodes=max(budgets), progress=False, tensorboard=False)
    path = HERE / f"{args.name}.json"
    record = (
        json.loads(path.read_text())
        if path.exists()
        else {
            "name": args.name,
            "algo": args.algo,
            "overrides": args.overrides,
            "budgets": budgets,
            "test_episodes": args.test,
            "command": f"nice -n 5 python results/experiments/demo_budget/screen.py {args.name} --algo {args.algo} "
            f"--budgets {args.budgets} " + " ".join(f"--set '{o}'" for o in args.overrides),
            "seeds": {},
        }
    )
    for seed in args.seeds:
        if str(seed) in record["seeds"]:
            continue
        t0 = time.time()
        record["seeds"][str(seed)] = screen_seed(
            dataclasses.replace(train_cfg, seed=seed), algo_cfg, budgets, args.test
        )
        path.write_text(json.dumps(record, indent=1))
        print(
            args.name,
            "seed",
            seed,
            {b: v["mean_return"] for b, v in record["seeds"][str(seed)].items()},
            f"{time.time() - t0:.0f} s wall",
            flush=True,
        )


if __name__ == "__main__":
    main()
