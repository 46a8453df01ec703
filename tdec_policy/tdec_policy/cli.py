"""The ``tdec`` command: train, eval, models, plot, render, export, reproduce, reference and bench (ROS-free), and graph
(``tdec_policy.ros``).

Each subcommand is registered by one function in :data:`SUBCOMMANDS` that adds its parser
and sets ``func``; a new subcommand (e.g. ``tdec graph``) is one more such function appended
to that list, nothing else changes.

Hyper-parameters: the paper's table for the scenario is the starting point
(:func:`tdec_policy.core.config.paper_defaults`), then ``--set key=value`` (repeatable), then
per-field flags (``--lr-actor 0.001``, one for every field of TrainConfig and AlgoConfig).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path

from tdec_policy.core.arguments import OneLineParser, count, json_object, refuse
from tdec_policy.core.config import (
    AlgoConfig,
    TrainConfig,
    apply_overrides,
    field_docs,
    paper_defaults,
    parse_assignments,
)
from tdec_policy.core.errors import UserError
from tdec_policy.core.reference import add_parser as _add_reference
from tdec_policy.core.reproduce import add_parser as _add_reproduce
from tdec_sim.core.errors import ScenarioError

# Flags with their own dedicated option; every other config field gets a generated --flag.
_DEDICATED = {"scenario", "algo", "episodes", "seed", "env", "num_agents"}


def parse_seeds(text: str) -> list[int]:
    """``"1-10"``, ``"1,3,5"`` or ``"1-3,7"`` to a list of (non-negative) seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            lo, hi = part.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        else:
            seeds.append(int(part))
    if not seeds:
        raise argparse.ArgumentTypeError(f"no seeds in {text!r}")
    return seeds


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train one or several seeds of an algorithm on a scenario")
    p.add_argument("--scenario", default="navigation", help="treasure_hunt, navigation or dynamic_targets")
    p.add_argument("--algo", default=None, help="algorithm (default: the scenario's paper algorithm)")
    p.add_argument("--episodes", type=count(1), default=None, help="training episodes (default: the paper's)")
    p.add_argument("--seed", type=count(0), default=1, help="seed of a single run (default 1)")
    p.add_argument("--seeds", type=parse_seeds, default=None, help="several seeds, e.g. 1-10, into OUT/seed_K")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue the run(s) in --out")
    p.add_argument("--stop-after", type=count(1), default=None, metavar="K",
                   help="stop after K episodes in this invocation (checkpointed; continue with --resume)")
    p.add_argument("--env", default="", help="user ParallelEnv factory 'module:callable' instead of --scenario")
    p.add_argument("--num-agents", type=count(0), default=0, help="number of robots (0: scenario default)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any hyper-parameter (repeatable)")
    docs = {**field_docs(TrainConfig), **field_docs(AlgoConfig)}
    group = p.add_argument_group("hyper-parameters (defaults: the paper's table for the scenario)")
    for f in [*fields(TrainConfig), *fields(AlgoConfig)]:
        if f.name in _DEDICATED:
            continue
        group.add_argument(f"--{f.name.replace('_', '-')}", dest=f"field_{f.name}", default=None,
                           metavar="V", help=docs.get(f.name, "").replace("%", "%%"))  # argparse formats help
    p.set_defaults(func=cmd_train)


def build_configs(args: argparse.Namespace) -> tuple[TrainConfig, AlgoConfig]:
    """Paper defaults for the scenario, then --set, then per-field flags, then dedicated flags.

    A learner hyper-parameter that the chosen algorithm does not read is refused, not ignored.
    """
    from tdec_policy.core.algos import check_config, check_reads

    train_cfg, algo_cfg = paper_defaults(args.scenario if not args.env else "")
    try:
        overrides = parse_assignments(args.overrides)
        overrides.update({key.removeprefix("field_"): value for key, value in vars(args).items()
                          if key.startswith("field_") and value is not None})
        train_cfg, algo_cfg = apply_overrides(train_cfg, algo_cfg, overrides)
        algo = args.algo or train_cfg.algo
        check_reads(algo, set(overrides) & {f.name for f in fields(AlgoConfig)})
        check_config(algo, algo_cfg)
    except (KeyError, ValueError) as exc:
        refuse(f"tdec train: {exc.args[0] if exc.args else exc}")
    train_cfg.scenario = args.scenario
    train_cfg.env = args.env
    train_cfg.num_agents = args.num_agents
    if args.env and "max_steps" not in overrides:
        train_cfg.max_steps = 0  # a user env ends its own episodes
    train_cfg.algo = algo
    if args.episodes is not None:
        train_cfg.episodes = args.episodes
    return train_cfg, algo_cfg


def cmd_train(args: argparse.Namespace) -> int:
    from tdec_policy.core.train import train

    train_cfg, algo_cfg = build_configs(args)
    seeds = args.seeds if args.seeds else [args.seed]
    results = []
    for seed in seeds:
        train_cfg.seed = seed
        out = Path(args.out) / f"seed_{seed}" if args.seeds else Path(args.out)
        res = train(train_cfg, algo_cfg, out, resume=args.resume, stop_after=args.stop_after)
        results.append({"seed": seed, "out": str(out), **res})
        print(json.dumps({"seed": seed, "out": str(out), "mean_return": res["mean_return"],
                          "success_rate": res["success_rate"], "episode": res["episode"]}))
    runs = f"{args.out}/seed_*" if args.seeds else args.out
    print(f"tdec train: the run is in {runs} (checkpoint.pt, evaluations); next: tdec eval {args.out} --episodes 50, "
          f"tdec plot {args.out} --out {Path(args.out) / 'curves.png'}", file=sys.stderr)  # stdout stays JSON lines
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a trained run deterministically; last line is JSON",
                       epilog="e.g. tdec eval results/published/A_treasure_hunt --episodes 1000 (a published model's "
                              "folder loads as its model; `tdec models` lists them)")
    p.add_argument("dir", help="run directory (or a directory of seed_* runs, pooled), checkpoint file, or a "
                   "published model's folder (results/published/NAME)")
    p.add_argument("--episodes", type=count(1), default=100, help="evaluation episodes per run")
    p.add_argument("--env-kwargs", type=json_object, default={},
                   help='JSON object of scenario arguments over the run\'s own, e.g. \'{"drive": "differential"}\' to '
                        'drive unicycles with a holonomic policy')
    p.set_defaults(func=cmd_eval)


def cmd_eval(args: argparse.Namespace) -> int:
    from tdec_policy.core.evaluate import evaluate_checkpoint, format_table

    result = evaluate_checkpoint(args.dir, args.episodes, env_kwargs=args.env_kwargs)
    print(format_table(result))
    summary = {k: v for k, v in result.items() if k != "runs"}
    print(json.dumps(summary))
    return 0


def _add_models(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="the published models (results/published/*/manifest.json): the one to load for "
                       "each world, its test, and how to deploy it")
    p.add_argument("--root", default=".", help="the repository root, which holds results/published (default: .)")
    p.add_argument("--json", action="store_true", help="print each manifest as one JSON line instead of the table")
    p.set_defaults(func=cmd_models)


def cmd_models(args: argparse.Namespace) -> int:
    from tdec_policy.core.algos import algo_info
    from tdec_policy.core.published import MANIFEST, PUBLISHED, published_models

    models = published_models(args.root)
    if not models:
        raise UserError(f"no {PUBLISHED}/*/{MANIFEST} under {Path(args.root).resolve()}: run it from the repository "
                        "root, or give --root")
    if args.json:
        for m in models:
            print(json.dumps(json.loads((m.folder / MANIFEST).read_text())))
        return 0
    rows = [("model (results/published/)", "world", "learner", "test: success, return (trials)", "actor", "file")]
    for m in models:
        success = "n/a" if m.test.success_rate is None else f"{100 * m.test.success_rate:.1f} %"
        rows.append((m.name, m.world, m.learner, f"{success}, {m.test.mean_return:.1f} ({m.test.trials:,})",
                     "yes" if algo_info(m.learner).exports_actors else "no", m.file))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=False)) + "  " + r[-1])
    print(f"\nA folder loads as its model: tdec eval {PUBLISHED}/{models[0].name} --episodes 1000; an actor deploys "
          f"with ros2 run tdec_policy deploy --id 1 --ros-args -p checkpoint:={PUBLISHED}/NAME (ids 1..robots).")
    return 0


def _add_plot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="learning curves (holistic and per task), mean and 95%% band over seeds")
    p.add_argument("dirs", nargs="+", help="run directories or directories of seed_* runs")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--title", default="", help="figure title")
    p.add_argument("--labels", default="", help="comma-separated curve names, one per directory (default: "
                   "the runs' algorithm)")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from tdec_policy.core.plotting import plot

    labels = [x.strip() for x in args.labels.split(",")] if args.labels else None
    if labels is not None and len(labels) != len(args.dirs):
        raise UserError(f"--labels names {len(labels)} curves for {len(args.dirs)} directories")
    print(plot(args.dirs, args.out, args.title, labels))
    return 0


def _add_render(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="draw one evaluation episode of a trained policy as an animated GIF")
    p.add_argument("path", help="run directory or checkpoint file (e.g. best.pt)")
    p.add_argument("--out", required=True, help="GIF file to write")
    p.add_argument("--seed", type=count(0), default=None, help="episode seed (default: the first `tdec eval` seed)")
    p.add_argument("--fps", type=count(1), default=8, help="frames (steps) per second")
    p.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    from tdec_policy.core.render import render
    from tdec_policy.core.seeds import TEST_SEED_BASE

    print(render(args.path, args.out, TEST_SEED_BASE if args.seed is None else args.seed, args.fps))
    return 0


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a model's actors as ONNX, with a JSON sidecar, for a robot's own stack",
                       description="Write every robot's actor of MODEL as one ONNX graph (observation and robot_id in, "
                                   "action out; normaliser, input order and hold term folded in) and, beside it, a "
                                   "JSON sidecar: the observation layout, the action bounds, the dynamics and the "
                                   "scenario settings it was trained on (tdec_policy.core.export).")
    p.add_argument("model", help="run directory, checkpoint file or published model folder of an actor learner "
                   "(madpg, madpg_tdec, mappo, mappo_tdec)")
    p.add_argument("--onnx", required=True, type=Path, help="the ONNX file to write; its sidecar goes beside it "
                   "(policy.onnx -> policy.json)")
    p.add_argument("--check", type=count(0), default=1000, metavar="N",
                   help="first hold onnxruntime to the numpy forward on N observations the policy records in its "
                        "scenario, within 1e-5 (0: skip; default 1000)")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    from tdec_policy.core.export import export_onnx, sidecar_path

    info = export_onnx(args.model, args.onnx, args.check)
    onnx_path = args.onnx.resolve()
    print(f"{info['algo']} on {info['scenario_settings']['scenario']}, {info['robots']} robots "
          f"({info['actor_type']} actor): {onnx_path}")
    print(f"sidecar (observation layout, action bounds, dynamics, scenario settings): {sidecar_path(onnx_path)}")
    if "check" in info:
        c = info["check"]
        print(f"checked: onnxruntime against the numpy forward on {c['observations']} recorded observations, "
              f"largest difference {c['max_abs_error']:.3g} (tolerance {c['tolerance']:g})")
    print(f"next: deploy --id 1 --ros-args -p checkpoint:={onnx_path} -p backend:=onnxruntime (ros2 run tdec_policy "
          "deploy on a full install); from C++: docs/robot_stack.md, 'ONNX for a C++ stack'")
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="update time madpg_tdec vs madpg, training steps/s, paper-B projection")
    p.add_argument("--only", action="append", default=None, help="run only these benchmarks (repeatable)")
    p.add_argument("--json", action="store_true", help="also print the raw results as JSON")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    """Compose the ROS-free figures (core.bench) and the graph's (ros.bench); ROS loads only if asked for."""
    from tdec_policy.core import bench as core_bench

    layers = [core_bench]
    if not args.only or not set(args.only) <= core_bench.BENCHMARKS.keys():
        from tdec_policy.ros import bench as ros_bench

        layers.append(ros_bench)
    benchmarks = {name: run for layer in layers for name, run in layer.BENCHMARKS.items()}
    names = args.only or list(benchmarks)
    unknown = [n for n in names if n not in benchmarks]
    if unknown:
        raise UserError(f"unknown benchmark(s) {unknown}; choose from {list(benchmarks)}")
    results = {name: benchmarks[name]() for name in names}
    print("\n".join(text for layer in layers if (text := layer.format_results(results))))
    if args.json:
        print(json.dumps(results))
    return 0


def _add_graph(sub: argparse._SubParsersAction) -> None:
    from tdec_policy.core.algos import ROS_TRAINABLE

    p = sub.add_parser("graph", help="run world, agents, trainer and recorder as a ROS 2 graph",
                       description="Start world, N agents, trainer and recorder as ROS 2 processes on a leased "
                                   "ROS_DOMAIN_ID, follow the run, stop it cleanly and summarise it "
                                   "(tdec_policy.ros.graph).")
    p.add_argument("--scenario", default="navigation", choices=("navigation", "dynamic_targets"))
    p.add_argument("--agents", type=count(1), default=3, help="number of robots N")
    p.add_argument("--episodes", type=count(1), default=200, help="episodes the world runs")
    p.add_argument("--episode-length", type=count(0), default=0, help="steps per episode (0: the paper's 50)")
    p.add_argument("--algo", default="madpg_tdec", choices=ROS_TRAINABLE)
    p.add_argument("--seed", type=count(0), default=1)
    p.add_argument("--out", type=Path, required=True, help="run directory")
    p.add_argument("--no-record", action="store_true", help="do not record a bag")
    p.add_argument("--resume", action="store_true",
                   help="continue training from DIR/checkpoints (otherwise an earlier run's checkpoints and bag "
                        "are moved aside, with their time in the name)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="trainer hyper-parameter override, e.g. --set learning_starts=500 (repeatable)")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="run the fleet in namespace NS (/NS/world, /NS/robot<i>/agent, ...; /clock, /tf and "
                        "/tf_static become /NS/clock, ...)")
    p.add_argument("--fleets", type=count(1), default=1, metavar="K",
                   help="K fleets (world + agents each, in NS/fleet1..K, seeds SEED..SEED+K-1, each running "
                        "--episodes) and one trainer learning from all of them")
    p.add_argument("--pick-episodes", type=count(0), default=0, metavar="N",
                   help="also let this world's published pick drive its own fleet (NS/pick, the stock agents "
                        "loading it) for N test episodes beside the training, scored against its published test")
    p.add_argument("--test-episodes", type=count(1), default=20, metavar="N",
                   help="test episodes of the closing table: the trained team beside the published pick, the "
                        "controller, random actions and standing still, on the same seeds (default 20)")
    p.add_argument("--view", action="store_true", help="serve the graph live to Foxglove (the view node)")
    p.add_argument("--view-port", type=count(1), default=8765, metavar="PORT",
                   help="the view's WebSocket port (default 8765, Foxglove's)")
    p.set_defaults(func=_run_graph)


def _run_graph(args: argparse.Namespace) -> int:
    from tdec_policy.ros.graph import run_graph

    try:
        return run_graph(args)
    except KeyError as exc:
        raise UserError(exc.args[0] if exc.args else str(exc)) from None


# Subcommand registry: append a function here to add a subcommand.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_train, _add_eval, _add_models, _add_plot, _add_render, _add_export, _add_bench, _add_graph, _add_reproduce,
    _add_reference]


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="tdec", description="Task-decomposed multi-agent RL (tdec)")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tdec`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, ScenarioError) as exc:  # a user's path, file, module or world: one line, exit 2
        print(f"tdec {args.command}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
