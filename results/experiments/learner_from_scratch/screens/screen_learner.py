"""Screen one learner setting on a CPU-time budget: train, test final and best model, write a small summary.

    nice -n 10 python results/experiments/learner_from_scratch/screens/screen_learner.py NAME --algo mappo_tdec \\
        --cpu-min 5 [--set KEY=VALUE ...]

The run trains in slices of ``--slice`` episodes (``tdec train``'s resume, so an interrupted screen
started again continues where it stopped) until its process CPU time, summed over invocations, reaches
``--cpu-min``; the episode budget is only an upper bound (mappo has no schedule over it; a learner with
an exploration decay needs ``--episodes`` set to what the budget buys). Then the final and the best
model (best.pt, picked by the 10-trial evaluations) are each tested over ``--test`` episodes on the
test seeds of ``tdec eval``. The run directory (checkpoints, replay) goes under ``--runs``; the summary
(settings, CPU-min, env steps, success, return, the evaluation curve) to ``--out/NAME.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import torch

from tdec_policy.core.config import apply_overrides, paper_defaults, parse_assignments, to_dict
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.train import train


def table(out: Path) -> str:
    """The screens' table (markdown) from every summary in ``out``, also written as ``out/screens.csv``."""
    rows = [json.loads(f.read_text()) for f in sorted(out.glob("*.json"))]
    head = ["name", "algo", "overrides", "cpu_min", "env_steps", "final_success", "final_return", "best_success",
            "best_return", "best_episode"]
    lines = [[r["name"], r["algo"], " ".join(r["overrides"]) or "defaults", f"{r['cpu_min']:.2f}",
              f"{r['env_steps']:,}", f"{100 * r['final']['success_rate']:.1f}", f"{r['final']['mean_return']:.1f}",
              f"{100 * r['best']['success_rate']:.1f}", f"{r['best']['mean_return']:.1f}", str(r["best_episode"])]
             for r in rows]
    with (out / "screens.csv").open("w", newline="") as f:
        csv.writer(f).writerows([head, *lines])
    return "\n".join("| " + " | ".join(cells) + " |" for cells in [head, ["---"] * len(head), *lines])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", help="the screen's name, or 'table' to print the table of the finished screens")
    p.add_argument("--algo", default="mappo_tdec")
    p.add_argument("--scenario", default="navigation")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--cpu-min", type=float, default=5.0)
    p.add_argument("--episodes", type=int, default=1_000_000)
    p.add_argument("--slice", type=int, default=1000)
    p.add_argument("--test", type=int, default=200)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--runs", type=Path, default=Path("/work/screens23"))
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)  # beside s01-s06 and screens.csv
    args = p.parse_args()
    if args.name == "table":
        print(table(args.out))
        return
    torch.set_num_threads(1)
    run_dir = args.runs / args.name
    run_dir.mkdir(parents=True, exist_ok=True)
    spent_file = run_dir / "cpu_seconds.json"
    spent = json.loads(spent_file.read_text())["cpu_seconds"] if spent_file.exists() else 0.0
    train_cfg, algo_cfg = apply_overrides(*paper_defaults(args.scenario), parse_assignments(args.overrides))
    train_cfg.algo, train_cfg.seed, train_cfg.episodes = args.algo, args.seed, args.episodes
    train_cfg.eval_interval, train_cfg.checkpoint_interval = 500, args.slice
    train_cfg.progress = train_cfg.tensorboard = False
    result: dict = {}
    while spent < 60 * args.cpu_min:
        start = time.process_time()
        result = train(train_cfg, algo_cfg, run_dir, resume=(run_dir / "checkpoint.pt").exists(),
                       stop_after=args.slice)
        spent += time.process_time() - start
        spent_file.write_text(json.dumps({"cpu_seconds": spent, "episode": result["episode"],
                                          "env_steps": result["env_steps"]}))
        print(f"{args.name}: episode {result['episode']} steps {result['env_steps']} cpu {spent / 60:.2f} min "
              f"eval success {result['success_rate']} return {result['mean_return']:.1f}", flush=True)
        if result["episode"] >= args.episodes:
            break
    progress = json.loads(spent_file.read_text())
    tests = {kind: evaluate_checkpoint(run_dir / f"{kind}.pt", args.test, TEST_SEED_BASE)
             for kind in ("checkpoint", "best")}
    with (run_dir / "eval.csv").open() as f:
        curve = [{k: row[k] for k in ("episode", "env_steps", "success_rate", "mean_return") if k in row}
                 for row in csv.DictReader(f)]
    summary = {
        "name": args.name, "algo": args.algo, "scenario": args.scenario, "seed": args.seed,
        "overrides": args.overrides, "algo_config": to_dict(algo_cfg),
        "cpu_min": progress["cpu_seconds"] / 60, "episodes": progress["episode"], "env_steps": progress["env_steps"],
        "test_episodes": args.test,
        "final": {k: tests["checkpoint"][k] for k in ("success_rate", "mean_return", "std_return")},
        "best": {k: tests["best"][k] for k in ("success_rate", "mean_return", "std_return")},
        "best_episode": json.loads((run_dir / "best.json").read_text())["episode"],
        "eval_curve": curve, "host": os.uname().nodename,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: summary[k] for k in ("name", "cpu_min", "env_steps", "final", "best")}))


if __name__ == "__main__":
    main()
