"""`tdec graph`: the whole training graph -- world, N agents, trainer, recorder -- as OS processes.

Each node runs as its own process, started the way `ros2 run` resolves it, on a ROS_DOMAIN_ID
leased for this run alone. Progress comes from the world's EpisodeStats and the trainer's
TrainingStats. When the world has run its episodes, the trainer is given time to learn from the
last transitions, then every process is stopped with SIGINT (the trainer checkpoints, the
recorder closes its bag); Ctrl-C or SIGTERM take the same path, and children die with this
process even if it is killed. DIR receives ``params.yaml`` (every node's parameters, reusable with
``--params-file``), ``logs/``, ``checkpoints/checkpoint.pt``, ``bag/``, ``episodes.csv``,
``training.csv`` and ``learning_curve.png``.

``--fleets K`` starts K fleets (world + agents, each in ``fleet<k>`` on seed ``seed + k - 1``) and one
trainer that learns from all of them (its ``fleets`` parameter); the run ends when every world has
run its episodes.

``--pick-episodes N`` also starts the world's published pick as a fleet of its own (``pick``: a world on
``tdec eval``'s test seeds, the stock agents loading the pick, no trainer), beside the training fleet so
that their start-ups overlap, and scores its N episodes against the pick's published test on the same
seeds (``pick/episodes.csv``). The summary ends with the trained team beside the pick, the controller,
random actions and standing still on the same ``--test-episodes`` test seeds
(:mod:`tdec_policy.core.yardsticks`), whose returns the learning curve draws as reference lines.
``--view`` adds the ``view`` node: the graph served to Foxglove on ``--view-port``.
"""

from __future__ import annotations

import argparse
import os
import signal
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_share_directory
from tqdm import tqdm

from tdec_policy.core.plotting import plot_episode_returns
from tdec_policy.core.published import PublishedModel
from tdec_policy.core.reproduce import read_trials
from tdec_policy.core.yardsticks import (
    Score,
    format_side_by_side,
    published_pick,
    recorded_score,
    reference_scores,
    way_from_random_to_controller,
)
from tdec_policy.ros.graph_params import (
    PICK_FLEET,
    fleet_names,
    fleet_namespace,
    graph_parameters,
    node_key,
    pick_parameters,
)
from tdec_policy.ros.launching import ProcessGroup, acquire_domain
from tdec_policy.ros.monitor_node import Monitor
from tdec_sim.ros.plumbing import fleet_remaps

LAYOUT = "foxglove_layout.json"  # tdec_policy/config/: the Foxglove layout of B's graph


def run_graph(args: argparse.Namespace) -> int:
    """Start the graph, follow it until the world has run its episodes (or a stop), stop it, summarise."""
    out: Path = args.out.resolve()
    params = graph_parameters(args)  # first: settings the trainer or world refuses leave no run folder
    out.mkdir(parents=True, exist_ok=True)
    pick = published_pick(args.scenario, args.agents, os.environ.get("TDEC_ROOT", ".")) if args.pick_episodes else None
    if args.pick_episodes and pick is None:
        print(f"no published model drives {args.agents} robots on {args.scenario}: --pick-episodes skipped "
              "(`tdec models` lists them)")
    if pick is not None:
        params.update(pick_parameters(args, str(pick.folder.resolve())))
    if args.view:
        params[node_key(args.namespace, "view")] = {"ros__parameters": {"port": args.view_port}}
    for earlier in (out / "bag", *(() if args.resume else (out / "checkpoints",))):
        if earlier.exists():  # never overwrite an earlier run's data
            stamp = time.strftime("%Y%m%d_%H%M%S", time.localtime(earlier.stat().st_mtime))
            earlier.rename(out / f"{earlier.name}_{stamp}")
    params_file = out / "params.yaml"
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))
    lease = acquire_domain()
    env = {**os.environ, "ROS_DOMAIN_ID": str(lease.domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    group = ProcessGroup(out / "logs", env=env)
    fleets = fleet_names(args.fleets)
    ros_args = ["--ros-args", "--params-file", str(params_file), *fleet_remaps(args.namespace)]
    fleet_args = {fleet: ["--ros-args", "--params-file", str(params_file),
                          *fleet_remaps(fleet_namespace(args.namespace, fleet))] for fleet in fleets}
    stop_requested = False

    def request_stop(signum: int, _frame: object) -> None:
        nonlocal stop_requested
        stop_requested = True

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    background = ThreadPoolExecutor(max_workers=1)
    monitor = Monitor(out, args.namespace, fleets)
    pick_ns = fleet_namespace(args.namespace, PICK_FLEET)
    if pick is not None:
        (out / PICK_FLEET).mkdir(exist_ok=True)
        pick_monitor = Monitor(out / PICK_FLEET, pick_ns)
    where = f" in namespace /{args.namespace.strip('/')}" if args.namespace.strip("/") else ""
    several = f" in each of {args.fleets} fleets" if args.fleets > 1 else ""
    print(f"tdec graph: {args.scenario}, {args.agents} robots{several}{where}, {args.algo}, {args.episodes} episodes"
          f"{' per fleet' if several else ''}, ROS_DOMAIN_ID={lease.domain}, output in {out}")
    if pick is not None:
        print(f"published pick: {pick.name} ({pick.learner}), {args.pick_episodes} test episodes on its own fleet "
              f"/{pick_ns} (agents loading {pick.folder}), beside the training")
    try:
        if pick is not None:
            pick_args = ["--ros-args", "--params-file", str(params_file), *fleet_remaps(pick_ns)]
            pick_agents = [group.ros2_run("tdec_policy", "agent", "--id", str(rid), *pick_args, name=f"pick-agent{rid}")
                           for rid in range(1, args.agents + 1)]
            pick_world = group.ros2_run("tdec_sim", "world", *pick_args, name="pick-world")
        if args.view:
            group.ros2_run("tdec_policy", "view", *ros_args, name="view")
            layout = Path(get_package_share_directory("tdec_policy")) / "config" / LAYOUT
            print(f"live view: ws://localhost:{args.view_port} (Foxglove: Open connection > Foxglove WebSocket; "
                  f"layout: import {layout})")
        if not args.no_record:
            group.ros2_run("tdec_policy", "record", *ros_args, "-r", "__node:=recorder", name="recorder")
        trainer = group.ros2_run("tdec_policy", "trainer", *ros_args, name="trainer")
        for fleet in fleets:
            prefix = f"{fleet}-" if fleet else ""
            for rid in range(1, args.agents + 1):
                group.ros2_run("tdec_policy", "agent", "--id", str(rid), *fleet_args[fleet], name=f"{prefix}agent{rid}")
        worlds = [group.ros2_run("tdec_sim", "world", *fleet_args[fleet], name=f"{fleet}-world" if fleet else "world")
                  for fleet in fleets]
        # The yardsticks need no training: score them while the graph trains, not after it.
        references = background.submit(reference_scores, args.scenario, args.agents, args.test_episodes)
        bar = tqdm(total=args.episodes * len(fleets), unit="ep", desc="episodes", dynamic_ncols=True,
                   mininterval=1.0)
        while not stop_requested and any(world.poll() is None for world in worlds):
            monitor.spin(0.2)
            if pick is not None:
                pick_monitor.spin(0.02)
                if pick_agents and pick_world.poll() is not None:  # its episodes are done: free the cores
                    for agent in pick_agents:
                        group.stop(agent)
                    pick_agents = []
            if len(monitor.episodes) > bar.n:
                bar.update(len(monitor.episodes) - bar.n)
                last = monitor.episodes[-1]
                bar.set_postfix_str(" ".join(f"{n}={r:.0f}" for n, r in zip(last.task_names, last.task_returns,
                                                                            strict=True))
                                    + (f" upd={monitor.training.updates}" if monitor.training else ""))
            crashed = [name for name, proc, _ in group.procs if proc.poll() not in (None, 0)]
            if crashed:
                raise RuntimeError(f"{', '.join(crashed)} exited with an error; see {out / 'logs'}")
        bar.close()
        for world in worlds:
            if world.poll() not in (None, 0):
                raise RuntimeError(f"a world exited with code {world.returncode}; see {out / 'logs'}")
        steps = sum(e.steps for e in monitor.episodes)
        deadline = time.monotonic() + 120
        while not stop_requested and time.monotonic() < deadline and (
                monitor.training is None or monitor.training.transitions < steps
                or (pick is not None and pick_world.poll() is None)):  # and the pick's episodes end
            monitor.spin(0.2)  # let the trainer learn from the last transitions before it is stopped
            if pick is not None:
                pick_monitor.spin(0.02)
        monitor.spin(1.5)
        if pick is not None:
            pick_monitor.spin(0.2)
        group.stop(trainer)
    finally:
        group.stop_all()
        monitor.close()
        if pick is not None:
            pick_monitor.close()
        background.shutdown(wait=False)
        lease.release()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return summarize(out, monitor, args, references, (pick, pick_monitor.episodes) if pick is not None else None)


def pick_summary(pick: PublishedModel, episodes: list) -> str:
    """The pick's episodes on the graph against its published test on the same seeds."""
    trials = {t["seed"]: t for t in read_trials(pick.record_path)}
    mine = [trials[pick.test.seed_base + e.episode] for e in episodes]
    covered = sum(bool(e.success) for e in episodes)
    return (f"published pick {pick.name} on the graph (the stock agents loading it), {len(episodes)} test episodes: "
            f"every target covered in {covered} of {len(episodes)}, mean return "
            f"{sum(e.holistic_return for e in episodes) / max(1, len(episodes)):.1f}; its published test on the same "
            f"seeds: {sum(bool(t['success']) for t in mine)} of {len(mine)}, "
            f"{sum(t['return'] for t in mine) / max(1, len(mine)):.1f}")


def summarize(out: Path, monitor: Monitor, args: argparse.Namespace, yardsticks: Future,
              picked: tuple[PublishedModel, list] | None = None) -> int:
    from tdec_policy.core.evaluate import evaluate_checkpoint

    episodes = monitor.episodes
    if not episodes:
        print("no episode finished")
        return 1
    checkpoint = out / "checkpoints" / "checkpoint.pt"
    greedy = evaluate_checkpoint(checkpoint.parent, episodes=args.test_episodes) if checkpoint.exists() else None
    references = yardsticks.result()
    scores = [] if greedy is None else [Score(f"trained here ({args.algo}, {len(episodes)} episodes)",
                                              f"tdec eval {checkpoint.parent} --episodes {args.test_episodes}",
                                              greedy["success_rate"], greedy["mean_return"], args.test_episodes)]
    if picked is not None:
        scores.append(recorded_score(picked[0], args.test_episodes))
    png = out / "learning_curve.png"
    plot_episode_returns(out / "episodes.csv", png, f"{args.algo} on {args.scenario} over ROS 2 ({args.agents} robots)",
                         [(f"{s.label}, test seeds", s.mean_return) for s in references])
    k = max(1, len(episodes) // 4)
    names = list(episodes[0].task_names)
    first = [sum(e.task_returns[i] for e in episodes[:k]) / k for i in range(len(names))]
    last = [sum(e.task_returns[i] for e in episodes[-k:]) / k for i in range(len(names))]
    print(f"\nper-task return (sum over robots, with exploration noise), mean of the first vs last {k} episodes:")
    for name, a, b in zip(names, first, last, strict=True):
        print(f"  {name:>10}: {a:9.1f} -> {b:9.1f}")
    t = monitor.training
    if t is not None:
        dropped = (f", {t.off_policy_dropped} not taken by the current policy (on-policy: dropped)"
                   if t.off_policy_dropped else "")
        print(f"trainer: {t.updates} updates on {t.transitions} transitions (update-to-data {t.update_to_data:.2f}), "
              f"{t.missing_transitions} missing, {t.misaligned_messages} misaligned{dropped}, "
              f"weights v{t.weights_version}")
    for fleet, f in monitor.fleet_training.items():
        dropped = f", {f.off_policy_dropped} dropped (on-policy)" if f.off_policy_dropped else ""
        print(f"  {fleet}: {f.transitions} transitions, {f.missing_transitions} missing, "
              f"{f.misaligned_messages} misaligned{dropped}, weights v{f.weights_version}")
    if greedy is not None:
        tasks = ", ".join(f"{n} {r:.1f}" for n, r in zip(greedy["task_names"], greedy["task_returns"], strict=True))
        print(f"final policy without exploration (tdec eval, {args.test_episodes} episodes): return "
              f"{greedy['mean_return']:.1f} ({tasks})")
    if picked is not None:
        print(pick_summary(*picked))
    print(f"learning curve: {png}{' (the controller, random actions and standing still as lines)' * bool(references)}\n"
          f"checkpoint: {checkpoint} (tdec eval {checkpoint.parent})\n"
          + ("" if args.no_record else f"bag: {out / 'bag'}\n") + f"logs: {out / 'logs'}")
    if scores and references:
        print(f"\nwithout exploration, on the same {args.test_episodes} test episodes (tdec eval's seeds):")
        print(format_side_by_side([*scores, *references]))
        way = way_from_random_to_controller(scores[0], references)
        print(f"the trained team is {100 * way:.0f} % of the way from random actions to the controller")
    return 0
