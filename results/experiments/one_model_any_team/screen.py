"""Screen a learner for teams of any size: train one run in chunks and, after each, score its deterministic policy
at several team sizes on screening seeds (40,000,000 + j: neither the training evaluations', the selection's nor
the test's), so the learning curve at every N comes with the CPU time it cost. Resumable: run the same command
again to continue (the run resumes from its checkpoint, scored chunks are kept).

    python results/experiments/one_model_any_team/screen.py --algo eppo_tdec \
        --out results/experiments/one_model_any_team/screens/s01 --scenario navigation --mix 2,3,4,5,6,8 \
        --sizes 2,3,5,8,12 --chunk 1000 --episodes 20000 --trials 50 \
        --set 'train_env_kwargs={"collision_penalty": -0.25}'

Writes OUT/run/ (the run) and OUT/screen.csv (one row per chunk and size) and OUT/screen.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import torch

from tdec_policy.core.config import apply_overrides, paper_defaults, parse_assignments
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.train import train

SCREEN_SEED_BASE = 40_000_000


def team(scenario: str, n: int) -> dict:
    """N robots (and N targets) at the paper's density: half_extent = sqrt(N / 3) on B (its 3 robots in +-1 m),
    sqrt(N / 4) on C (its 4); the walls world's maps are its own."""
    if scenario in ("navigation", "dynamic_targets"):
        return {"num_agents": n, "half_extent": round(math.sqrt(n / (3 if scenario == "navigation" else 4)), 4)}
    return {"num_agents": n}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--algo", default="eppo_tdec")
    p.add_argument("--scenario", default="navigation")
    p.add_argument("--mix", default="2,3,4,5,6,8", help="team sizes trained on (repeat a size to weight it)")
    p.add_argument("--sizes", default="2,3,5,8,12", help="team sizes scored after each chunk")
    p.add_argument("--chunk", type=int, default=1000, help="episodes per chunk")
    p.add_argument("--episodes", type=int, default=20000, help="the run's episodes (its schedule)")
    p.add_argument("--stop-at", type=int, default=0, help="stop after this many episodes (0: --episodes)")
    p.add_argument("--trials", type=int, default=50, help="screening episodes per size and chunk")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    args = p.parse_args()
    torch.set_num_threads(1)
    overrides = parse_assignments(args.overrides)
    mix = [team(args.scenario, int(n)) for n in args.mix.split(",")]
    overrides.setdefault("env_mix", json.dumps(mix))
    train_cfg, algo_cfg = apply_overrides(*paper_defaults(args.scenario), overrides)
    train_cfg.scenario, train_cfg.algo, train_cfg.seed, train_cfg.episodes = args.scenario, args.algo, args.seed, \
        args.episodes
    train_cfg.progress = train_cfg.tensorboard = False
    run_dir = args.out / "run"
    args.out.mkdir(parents=True, exist_ok=True)
    log_file = args.out / "screen.json"
    log = json.loads(log_file.read_text()) if log_file.is_file() else {"command": vars(args) | {"out": str(args.out)},
                                                                       "chunks": []}
    done = log["chunks"][-1]["episode"] if log["chunks"] else 0
    stop = args.stop_at or args.episodes
    while done < stop:
        cpu = time.process_time()
        result = train(train_cfg, algo_cfg, run_dir, resume=done > 0, stop_after=min(args.chunk, stop - done))
        train_cpu = time.process_time() - cpu
        done = result["episode"]
        row = {"episode": done, "env_steps": result["env_steps"], "train_cpu_seconds": train_cpu, "sizes": {}}
        cpu = time.process_time()
        for n in (int(v) for v in args.sizes.split(",")):
            res = evaluate_checkpoint(run_dir, args.trials, seed_base=SCREEN_SEED_BASE,
                                      env_kwargs=team(args.scenario, n))
            row["sizes"][n] = {"success_rate": res["success_rate"], "mean_return": res["mean_return"]}
        row["score_cpu_seconds"] = time.process_time() - cpu
        log["chunks"].append(row)
        log_file.write_text(json.dumps(log, indent=1) + "\n")
        write_csv(args.out / "screen.csv", log)
        total = sum(c["train_cpu_seconds"] for c in log["chunks"]) / 60
        print(f"episode {done} ({result['env_steps']} steps, {total:.1f} train CPU-min): " + ", ".join(
            f"N={n} {100 * s['success_rate']:.0f} % {s['mean_return']:.1f}" for n, s in row["sizes"].items()),
            flush=True)


def write_csv(path: Path, log: dict) -> None:
    """screen.json's chunks as one row per chunk and size, with the training CPU-minutes so far."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "env_steps", "train_cpu_minutes", "size", "success_rate", "mean_return"])
        total = 0.0
        for c in log["chunks"]:
            total += c["train_cpu_seconds"] / 60
            for n, s in c["sizes"].items():
                w.writerow([c["episode"], c["env_steps"], f"{total:.2f}", n, s["success_rate"],
                            f"{s['mean_return']:.2f}"])


if __name__ == "__main__":
    main()
