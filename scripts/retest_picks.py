"""Test every published pick again with the current acting code; runs, selections and costs stay.

A change to what a model does at evaluation (issue 22: acting became bit-identical on every CPU,
so its last bits moved once) leaves each sweep's training, its picks and its cost as they are but
dates each pick's 1,000-trial test. This re-runs each ``<sweep>/<algo>/test.json`` exactly as
``tdec reproduce`` does (the same model, trials and test seeds), then rewrites the sweep's
``results.json`` and ``results.md`` from its files with the recorded cost, and prints old and new.

    python scripts/retest_picks.py [results/B results/C ...]   # default: every results/*/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tdec_policy.core.evaluate import TEST_SEED_BASE
from tdec_policy.core.reproduce import Sweep, read_json, results, results_markdown, score_model, write_json

ROOT = Path(__file__).resolve().parent.parent


def retest(folder: Path) -> list[str]:
    """Re-test the sweep's picks; one line per pick: old and new success rate and mean return."""
    published, identity = read_json(folder / "results.json"), read_json(folder / "sweep.json")
    sweep = Sweep(identity["sim"], list(published["algorithms"]), 1, identity["budget"], folder,
                  identity["overrides"], published["test_trials"])
    lines = []
    for algo in published["algorithms"]:
        test = read_json(folder / algo / "test.json")
        if test is None:
            continue
        model = folder / algo / f"seed_{test['seed']}" / test.get("file", "best.pt")
        old = test["result"]
        test.update(score_model(model.read_bytes(), test["trials"], TEST_SEED_BASE))
        write_json(folder / algo / "test.json", test)
        new = test["result"]
        same = (old["success_rate"], old["mean_return"]) == (new["success_rate"], new["mean_return"])
        lines.append(f"{folder.name:<20} {algo:<13} {old['success_rate']!s:>6} {old['mean_return']:>11.4f}  ->  "
                     f"{new['success_rate']!s:>6} {new['mean_return']:>11.4f}  {'same' if same else 'CHANGED'}")
    res = results(sweep, published["cost"])
    write_json(folder / "results.json", res)
    (folder / "results.md").write_text(results_markdown(res))
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, help="sweep folders (default: every results/*/)")
    args = parser.parse_args(argv)
    folders = args.folders or sorted(p.parent for p in (ROOT / "results").glob("*/results.json"))
    for folder in folders:
        for line in retest(folder):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
