"""Pick and test every published sweep's best model again by the current code; runs and selections stay.

A change to what a model does at evaluation (issue 22: acting became bit-identical on every CPU,
so its last bits moved once) or to the rule that picks it (issue 26: success decides a pick only
where the selection trials tell the rates apart) leaves each sweep's training, its selection scores
and its cost as they are. For each ``<sweep>/<algo>/test.json`` whose pick is current (it was picked
over every finished run the sweep published), this picks again over those runs as ``tdec reproduce``
does, tests the pick over the same trials and test seeds when it moved (``--all``: every pick), then
rewrites the sweep's ``results.json`` and ``results.md`` from its files with the recorded cost (so
their text states the current rule), and prints old and new. A test of an earlier pick (a sweep still
under way) is left to its sweep. Each test writes its trial record, ``<algo>/test_trials.csv``
(tests/test_published_models.py replays a sample of it); a pick without one is tested to write it,
and its numbers must be the published ones.

    python scripts/retest_picks.py [--all] [results/paper/B results/paper/C ...]   # default: every results/*/
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from tdec_policy.core.reproduce import (
    TEST_TRIALS_CSV,
    Sweep,
    best_run,
    read_json,
    results,
    results_markdown,
    score_model,
    write_json,
    write_trials,
)
from tdec_policy.core.seeds import TEST_SEED_BASE

ROOT = Path(__file__).resolve().parent.parent


def retest(folder: Path, every: bool) -> list[str]:
    """Pick (and test) the sweep's models again; one line per published pick, old and new."""
    published, identity = read_json(folder / "results.json"), read_json(folder / "sweep.json")
    lines = []
    for algo, entry in published["algorithms"].items():
        test = read_json(folder / algo / "test.json")
        if test is None:
            continue
        old = f"seed {test['seed']} {test.get('file', 'best.pt'):<13} {_scores(test['result'])}"
        if not entry["best_model"]["current"]:
            lines.append(f"{folder.name:<20} {algo:<13} {old}  left: an earlier pick, for its sweep to test")
            continue
        sweep = Sweep(identity["sim"], [algo], len(entry["runs"]), identity["budget"], folder, identity["overrides"],
                      test["trials"], select_trials=test.get("select_trials", 0),
                      select_final=test.get("select_final", False))
        seed, best, file = best_run(sweep, algo)
        moved = (seed, file) != (test["seed"], test.get("file", "best.pt"))
        record = folder / algo / TEST_TRIALS_CSV
        if moved or every or not record.is_file():
            model = folder / algo / f"seed_{seed}" / file
            scored = score_model(model.read_bytes(), test["trials"], TEST_SEED_BASE, per_episode=True)
            write_trials(record, scored.pop("trials"))
            if moved or every:
                test.update({"seed": seed, "best": best, "file": file, **scored})
                write_json(folder / algo / "test.json", test)
            elif not _same(scored["result"], test["result"]):  # it must be the record of the published test
                raise SystemExit(f"{folder / algo}: the pick tests {_scores(scored['result'])} now, published "
                                 f"{_scores(test['result'])}; run with --all to publish the new test")
        new = f"seed {seed} {file:<13} {_scores(test['result'])}"
        lines.append(f"{folder.name:<20} {algo:<13} {old}  ->  {new}  {'MOVED' if moved else 'same pick'}")
    sweep = Sweep(identity["sim"], list(published["algorithms"]), 1, identity["budget"], folder,
                  identity["overrides"], published["test_trials"])
    res = results(sweep, published["cost"])  # the report from the folder's files: its text says the current rule
    write_json(folder / "results.json", res)
    (folder / "results.md").write_text(results_markdown(res))
    return lines


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """The same test, as tests/test_published_models.py compares them (acting is bit-identical on every CPU)."""
    return a["success_rate"] == b["success_rate"] and math.isclose(a["mean_return"], b["mean_return"], rel_tol=1e-9)


def _scores(result: dict[str, Any]) -> str:
    success = "-" if result["success_rate"] is None else f"{100 * result['success_rate']:.1f} %"
    return f"{success:>7} {result['mean_return']:>10.4f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*", type=Path, help="sweep folders (default: every sweep under results/)")
    parser.add_argument("--all", action="store_true", help="test every current pick again, not only moved ones")
    args = parser.parse_args(argv)
    folders = args.folders or sorted(p.parent for p in (ROOT / "results").rglob("results.json"))
    for folder in folders:
        for line in retest(folder, args.all):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
