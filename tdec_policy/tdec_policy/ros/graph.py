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
"""

from __future__ import annotations

import argparse
import os
import signal
import time
from pathlib import Path

import yaml
from tqdm import tqdm

from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.plotting import plot_episode_returns
from tdec_policy.ros.graph_params import fleet_names, fleet_namespace, graph_parameters
from tdec_policy.ros.launching import ProcessGroup, acquire_domain
from tdec_policy.ros.monitor_node import Monitor
from tdec_sim.ros.plumbing import fleet_remaps


def run_graph(args: argparse.Namespace) -> int:
    """Start the graph, follow it until the world has run its episodes (or a stop), stop it, summarise."""
    out: Path = args.out.resolve()
    params = graph_parameters(args)  # first: settings the trainer or world refuses leave no run folder
    out.mkdir(parents=True, exist_ok=True)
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
    monitor = Monitor(out, args.namespace, fleets)
    where = f" in namespace /{args.namespace.strip('/')}" if args.namespace.strip("/") else ""
    several = f" in each of {args.fleets} fleets" if args.fleets > 1 else ""
    print(f"tdec graph: {args.scenario}, {args.agents} robots{several}{where}, {args.algo}, {args.episodes} episodes"
          f"{' per fleet' if several else ''}, ROS_DOMAIN_ID={lease.domain}, output in {out}")
    try:
        if not args.no_record:
            group.ros2_run("tdec_policy", "record", *ros_args, "-r", "__node:=recorder", name="recorder")
        trainer = group.ros2_run("tdec_policy", "trainer", *ros_args, name="trainer")
        for fleet in fleets:
            prefix = f"{fleet}-" if fleet else ""
            for rid in range(1, args.agents + 1):
                group.ros2_run("tdec_policy", "agent", "--id", str(rid), *fleet_args[fleet], name=f"{prefix}agent{rid}")
        worlds = [group.ros2_run("tdec_sim", "world", *fleet_args[fleet], name=f"{fleet}-world" if fleet else "world")
                  for fleet in fleets]
        bar = tqdm(total=args.episodes * len(fleets), unit="ep", desc="episodes", dynamic_ncols=True,
                   mininterval=1.0)
        while not stop_requested and any(world.poll() is None for world in worlds):
            monitor.spin(0.2)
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
                monitor.training is None or monitor.training.transitions < steps):
            monitor.spin(0.2)  # let the trainer learn from the last transitions before it is stopped
        monitor.spin(1.5)
        group.stop(trainer)
    finally:
        group.stop_all()
        monitor.close()
        lease.release()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return summarize(out, monitor, args)


def summarize(out: Path, monitor: Monitor, args: argparse.Namespace) -> int:
    episodes = monitor.episodes
    if not episodes:
        print("no episode finished")
        return 1
    png = out / "learning_curve.png"
    plot_episode_returns(out / "episodes.csv", png, f"{args.algo} on {args.scenario} over ROS 2 ({args.agents} robots)")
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
    checkpoint = out / "checkpoints" / "checkpoint.pt"
    if checkpoint.exists():
        greedy = evaluate_checkpoint(checkpoint.parent, episodes=20)
        tasks = ", ".join(f"{n} {r:.1f}" for n, r in zip(greedy["task_names"], greedy["task_returns"], strict=True))
        print(f"final policy without exploration (tdec eval, 20 episodes): return {greedy['mean_return']:.1f} "
              f"({tasks})")
    print(f"learning curve: {png}\ncheckpoint: {checkpoint}\n"
          f"bag: {out / 'bag'}\nlogs: {out / 'logs'}")
    return 0
