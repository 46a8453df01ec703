"""Rewrite every finished run under results/ as published models (issue 24), and print the bytes it saves.

A finished run (its checkpoint.pt has trained the run's ``episodes``) keeps what a user loads:
checkpoint.pt becomes the final model with every online network (the critics and teachers that
results/experiments/b_madpg_stall/critic_fit.py and
results/experiments/a_distillation_composition/sim_a_end_cells.py read), best.pt the acting networks only, both
without optimiser state, target networks, RNG streams or replay (:func:`tdec_policy.core.train.publish`,
which ``tdec train`` now runs itself when a run finishes). Unfinished runs keep their training
checkpoints so that they resume. Idempotent: a second run finds nothing to rewrite.

    python scripts/slim_results.py [results] [--dry-run]

Per world (A, B, C, from each run's summary.json) it prints the finished runs, the mean
bytes of a run's .pt files before and after, and the same compressed as git stores a blob (zlib),
which is what a run adds to every clone.
"""

from __future__ import annotations

import argparse
import json
import zlib
from collections import defaultdict
from pathlib import Path

import torch

from tdec_policy.core.checkpoint import CHECKPOINT_NAME, load_checkpoint
from tdec_policy.core.train import publish


def pt_bytes(run_dir: Path) -> tuple[int, int]:
    """(bytes, zlib-compressed bytes) of the run's .pt files."""
    files = [p.read_bytes() for p in sorted(run_dir.glob("*.pt"))]
    return sum(map(len, files)), sum(len(zlib.compress(data)) for data in files)


def finished(run_dir: Path) -> bool:
    ckpt = load_checkpoint(run_dir)
    return int(ckpt["progress"]["episode"]) >= int(ckpt["meta"]["train_config"]["episodes"])


def sim_of(run_dir: Path) -> str:
    """The world (A, B, C) of a sweep's run ``<sweep>/<algo>/seed_K``, from its summary.json."""
    summary = run_dir / "summary.json"
    return json.loads(summary.read_text())["sim"] if summary.is_file() else "?"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="?", default=str(Path(__file__).resolve().parent.parent / "results"))
    parser.add_argument("--dry-run", action="store_true", help="only list and measure, rewrite nothing")
    args = parser.parse_args()
    torch.set_num_threads(1)
    root = Path(args.results)
    per_world: dict[str, list[tuple[int, int, int, int]]] = defaultdict(list)
    total_before = total_after = 0
    unfinished, rewritten = [], 0
    for run_dir in sorted(p.parent for p in root.rglob(CHECKPOINT_NAME)):
        before = pt_bytes(run_dir)
        total_before += before[0]
        if not finished(run_dir):
            unfinished.append(run_dir.relative_to(root))
            total_after += before[0]
            continue
        if not args.dry_run and publish(run_dir):
            rewritten += 1
        after = pt_bytes(run_dir)
        total_after += after[0]
        per_world[sim_of(run_dir)].append((*before, *after))
    print(f"{rewritten} finished runs rewritten; unfinished (kept for resuming): "
          f"{', '.join(map(str, unfinished)) or 'none'}")
    print(f"{'world':<6}{'runs':>5}{'bytes/run before':>18}{'after':>10}{'ratio':>7}"
          f"{'zlib before':>13}{'after':>10}{'ratio':>7}")
    for world, rows in sorted(per_world.items()):
        b, bz, a, az = (sum(r[i] for r in rows) / len(rows) for i in range(4))
        print(f"{world:<6}{len(rows):>5}{b:>18,.0f}{a:>10,.0f}{a / b:>7.3f}{bz:>13,.0f}{az:>10,.0f}{az / bz:>7.3f}")
    print(f"results/**/*.pt: {total_before:,} bytes before, {total_after:,} after "
          f"({total_after / max(total_before, 1):.3f})")


if __name__ == "__main__":
    main()
