"""The assign-and-steer controller (``tdec reference --policy steer``) on B at N = M = 2, 3, 5, 8, 12 with
``half_extent = sqrt(N / 3)`` (the paper's density kept), over ``tdec eval``'s first 1,000 test seeds: the yardstick
of issue 40's one model for any team size, measured on the same seeds as the models' tests.

    python scripts/any_team_reference.py --scenario navigation --sizes 2,3,5,8,12 --episodes 1000 \
        --out results/experiments/one_model_any_team/B_reference.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from tdec_policy.core.reference import evaluate_reference


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="navigation")
    p.add_argument("--policy", default="steer")
    p.add_argument("--sizes", default="2,3,5,8,12")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    out = json.loads(args.out.read_text()) if args.out.is_file() else {}
    for n in (int(v) for v in args.sizes.split(",")):
        key = f"{args.policy}_N{n}"
        if key in out:
            continue
        cpu = time.process_time()
        res = evaluate_reference(args.scenario, args.policy, args.episodes, num_agents=n,
                                 half_extent=round(math.sqrt(n / 3), 4))
        out[key] = {**res, "num_agents": n, "half_extent": round(math.sqrt(n / 3), 4),
                    "cpu_seconds": time.process_time() - cpu}
        print(f"{key}: success {100 * res['success_rate']:.1f} %, return {res['mean_return']:.1f}", flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
