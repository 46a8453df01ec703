"""One model for any team (issue 40): a model's test at every team size and map, beside the hand-written yardstick
on the same test seeds (``tdec eval``'s first 1,000, seeds 20,000,000 + j).

    python results/experiments/one_model_any_team/team_tests.py --world B --model PATH --out FILE.json
    python results/experiments/one_model_any_team/team_tests.py --world B --policy steer --out FILE.json

Worlds: B (``navigation``, N = M = 2, 3, 5, 8, 12 with half_extent = sqrt(N / 3), the paper's density), C
(``dynamic_targets``, N = 4, 6, 8 with half_extent = sqrt(N / 4): C's 4 robots in +-1 m), O (``obstacles``,
N = 2, 4, 8 on random maps and on the shipped maps, which no training run sees). A model is scored by ``tdec
eval``'s own function (its team chosen with ``--env-kwargs``), a yardstick by ``tdec reference``'s. Each (team,
map) entry is written to ``--out`` as it finishes with its CPU seconds; entries already there are skipped,
so a stopped run continues.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
SHIPPED_MAPS = {"warehouse": "tdec_sim/maps/warehouse.yaml", "rooms": "tdec_sim/maps/rooms.yaml"}


def teams(world: str, sizes: list[int] | None) -> list[tuple[str, dict]]:
    """(name, scenario arguments) of every team the world is tested with."""
    if world in ("B", "C"):  # each world's own density: B's 3 robots in +-1 m, C's 4
        default, per = ([2, 3, 5, 8, 12], 3) if world == "B" else ([4, 6, 8], 4)
        return [(f"N{n}", {"num_agents": n, "half_extent": round(math.sqrt(n / per), 4)}) for n in sizes or default]
    out = []
    for n in sizes or [2, 4, 8]:
        out.append((f"random_N{n}", {"num_agents": n}))
        out += [(f"{name}_N{n}", {"num_agents": n, "map": str(ROOT / path)}) for name, path in SHIPPED_MAPS.items()]
    return out


SCENARIOS = {"B": "navigation", "C": "dynamic_targets", "O": "obstacles"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--world", choices=sorted(SCENARIOS), required=True)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", help="a checkpoint (best.pt, checkpoint.pt) of a learner for any team")
    who.add_argument("--policy", help="a `tdec reference` policy (steer, plan, random)")
    p.add_argument("--sizes", default="", help="team sizes (default: the world's)")
    p.add_argument("--only", default="", help="comma-separated entry names (e.g. random_N4,warehouse_N4)")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    sizes = [int(v) for v in args.sizes.split(",")] if args.sizes else None
    out = json.loads(args.out.read_text()) if args.out.is_file() else {}
    out.setdefault("_about", {"world": args.world, "model": args.model, "policy": args.policy,
                              "episodes": args.episodes, "seeds": "20,000,000 + j"})
    for name, kwargs in teams(args.world, sizes):
        if name in out or (args.only and name not in args.only.split(",")):
            continue
        cpu = time.process_time()
        if args.model:
            from tdec_policy.core.evaluate import evaluate_checkpoint

            res = evaluate_checkpoint(args.model, args.episodes, env_kwargs=kwargs)
            res.pop("runs", None)
        else:
            from tdec_policy.core.reference import evaluate_reference

            res = evaluate_reference(SCENARIOS[args.world], args.policy, args.episodes, **kwargs)
        out[name] = {"env_kwargs": {k: (Path(v).relative_to(ROOT).as_posix() if k == "map" else v)
                                    for k, v in kwargs.items()},
                     "success_rate": res["success_rate"], "mean_return": res["mean_return"],
                     "std_return": res["std_return"], "cpu_seconds": round(time.process_time() - cpu, 1)}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1) + "\n")
        print(f"{name}: success {100 * res['success_rate']:.1f} %, return {res['mean_return']:.1f}", flush=True)


if __name__ == "__main__":
    main()
