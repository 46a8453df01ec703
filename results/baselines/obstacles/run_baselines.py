"""The obstacles world's published baselines: `tdec reference` over 1,000 test episodes per (policy, map, N).

One evaluation at a time (each is one process on one core), each written whole to
``results/baselines/obstacles/<policy>_<map>_n<N>.json`` with its exact command; files already there
are skipped, so a stopped run resumes where it was. After each, ``README.md`` there is rewritten
from every file present, and with ``--commit`` both are committed (only those two paths).

Run: ``python results/baselines/obstacles/run_baselines.py [--commit] [--episodes 1000] [--last-first]``
(or ``--table`` to only rewrite the README from the files present).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
OUT = ROOT / "results" / "baselines" / "obstacles"
MAPS = {"random": None, "warehouse": "tdec_sim/maps/warehouse.yaml", "rooms": "tdec_sim/maps/rooms.yaml"}
TEAMS = (2, 4, 8)
POLICIES = ("plan", "steer", "random")  # the comparison first, the floor last


def result_path(policy: str, where: str, n: int) -> Path:
    return OUT / f"{policy}_{where}_n{n}.json"


def command(policy: str, where: str, n: int, episodes: int) -> list[str]:
    cmd = ["tdec", "reference", "--scenario", "obstacles", "--policy", policy, "--episodes", str(episodes),
           "--num-agents", str(n)]
    if MAPS[where]:
        cmd += ["--env-kwargs", json.dumps({"map": MAPS[where]})]
    return [*cmd, "--out", str(result_path(policy, where, n).relative_to(ROOT))]


def write_table() -> Path:
    """README.md: success and mean return of every finished evaluation, a row per map and team size."""
    lines = [
        "# Baselines on O, the world with walls (`obstacles`)",
        "",
        "`tdec reference --scenario obstacles` over the 1,000 test episodes of `tdec eval` (seeds",
        "`TEST_SEED_BASE + j`), robots = targets = N, 200 steps per episode: success (every target covered at",
        "the last step) and mean return (sum over robots and sub-tasks, as `tdec eval`), and contact onsets",
        "per episode (robots and walls). `plan`: Hungarian assignment on free-space path lengths, paths down",
        "distance fields whose walls are inflated 0.05 m beyond the robot radius, one robot for two targets",
        "closer than it can cover apart, ORCA between robots (pyrvo); `steer`: the assign-and-steer controller",
        "of B and C, blind to walls; `random`: uniform actions. Random maps: a new 6 m x 6 m map per episode from",
        "its seed;",
        "`warehouse` and `rooms`: the maps in `tdec_sim/maps/`. Each cell's JSON beside this file holds its",
        "exact command; `python results/baselines/obstacles/run_baselines.py` reruns whatever is missing.",
        "",
        "| map | N | plan: success, return | steer: success, return | random: success, return "
        "| contacts plan / steer |",
        "|---|---|---|---|---|---|",
    ]
    for where in MAPS:
        for n in TEAMS:
            cells, contacts = [], []
            for policy in POLICIES:
                path = result_path(policy, where, n)
                if path.is_file():
                    r = json.loads(path.read_text())
                    cells.append(f"{100 * r['success_rate']:.1f} %, {r['mean_return']:.1f}".replace("-", "−"))
                    contacts.append(f"{r['contacts_per_episode']:.1f}")
                else:
                    cells.append("(not yet run)")
                    contacts.append("–")
            lines.append(f"| {where} | {n} | {' | '.join(cells)} | {contacts[0]} / {contacts[1]} |")
    lines += [
        "",
        "Contacts count the onsets the reward charges (−1 on every sub-task of the robot). `plan` and `steer`",
        "read the world's state as a robot with the map and localisation has it (every robot's pose, the map,",
        "the distance fields: `tdec_policy/core/planner.py`); a learned team sees only its own observation",
        "(scan, velocity, heading, the nearest targets and peers).",
        "",
        "![plan on the warehouse](plan_warehouse.gif)",
        "",
        "`plan_warehouse.gif`: the planner with 4 robots on the warehouse, the first 60 steps of test seed",
        "20000003 (robot 1's beams in red, the robots' trails, each one's planned path dashed; the right panel",
        "is the team's reward per sub-task):",
        "`tdec reference --scenario obstacles --policy plan --num-agents 4 --env-kwargs",
        '\'{"map": "tdec_sim/maps/warehouse.yaml", "max_steps": 60}\' --seed 20000003 --every 2 --dpi 70',
        "--render results/baselines/obstacles/plan_warehouse.gif`.",
    ]
    readme = OUT / "README.md"
    OUT.mkdir(parents=True, exist_ok=True)
    readme.write_text("\n".join(lines) + "\n")
    return readme


def commit(paths: list[Path], message: str) -> None:
    """Commit exactly ``paths``, waiting out another session's index lock."""
    names = [str(p.relative_to(ROOT)) for p in paths]
    for _ in range(60):
        added = subprocess.run(["git", "add", *names], cwd=ROOT, capture_output=True, text=True)
        if added.returncode == 0:
            done = subprocess.run(["git", "commit", "-q", "-m", message, "--", *names], cwd=ROOT,
                                  capture_output=True, text=True)
            if done.returncode == 0 or "nothing to commit" in done.stdout + done.stderr:
                return
        time.sleep(1.0)
    print(f"could not commit {names}; commit them by hand", file=sys.stderr)


def commit_result(path: Path) -> None:
    """Commit one finished evaluation and the README rewritten with it."""
    r = json.loads(path.read_text())
    policy, where, n = path.stem.rsplit("_", 2)
    commit([path, write_table()], f"baselines/obstacles: {policy} on {where}, N = {n[1:]}: "
                                  f"{100 * r['success_rate']:.1f} % success, return {r['mean_return']:.1f} "
                                  f"over {r['episodes']} test episodes")


def uncommitted_results() -> list[Path]:
    """Finished evaluations that git does not hold yet (a run stopped between writing and committing)."""
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all", "--", str(OUT)], cwd=ROOT,
                            capture_output=True, text=True).stdout.splitlines()
    return [ROOT / line[3:] for line in status if line[3:].endswith(".json")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--commit", action="store_true", help="commit each finished file and the README")
    parser.add_argument("--table", action="store_true", help="only rewrite README.md from the files present")
    parser.add_argument("--last-first", action="store_true",
                        help="take the cells in reverse order: a second driver on the other core meets the first")
    args = parser.parse_args()
    if args.table:
        print(write_table())
        return
    if args.commit:
        for path in uncommitted_results():
            commit_result(path)
    # plan beside steer on every map at each team size, smallest first; the floor last
    order = [(p, w, n) for n in TEAMS for w in MAPS for p in POLICIES[:2]] + \
        [(POLICIES[2], w, n) for n in TEAMS for w in MAPS]
    for policy, where, n in reversed(order) if args.last_first else order:
        path = result_path(policy, where, n)
        if path.is_file():
            continue
        cmd = command(policy, where, n, args.episodes)
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        if args.commit:
            commit_result(path)
        else:
            write_table()


if __name__ == "__main__":
    main()
