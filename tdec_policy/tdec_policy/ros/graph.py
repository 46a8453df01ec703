"""`tdec graph`: the whole training graph -- world, N agents, trainer, recorder -- as OS processes.

Each node runs as its own process, started the way `ros2 run` resolves it, on a ROS_DOMAIN_ID
leased for this run alone. Progress comes from the world's EpisodeStats and the trainer's
TrainingStats. When the world has run its episodes, the trainer is given time to learn from the
last transitions, then every process is stopped with SIGINT (the trainer checkpoints, the
recorder closes its bag); Ctrl-C or SIGTERM take the same path, and children die with this
process even if it is killed. DIR receives ``params.yaml`` (every node's parameters, reusable with
``--params-file``), ``logs/``, ``checkpoints/checkpoint.pt``, ``bag/``, ``episodes.csv``,
``training.csv`` and ``learning_curve.png``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import signal
import time
from pathlib import Path

import yaml

from tdec_policy.ros.launching import ProcessGroup, acquire_domain


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("graph", help="run world, agents, trainer and recorder as a ROS 2 graph",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="navigation", choices=("navigation", "dynamic_targets"))
    p.add_argument("--agents", type=int, default=3, help="number of robots N")
    p.add_argument("--episodes", type=int, default=200, help="episodes the world runs")
    p.add_argument("--episode-length", type=int, default=0, help="steps per episode (0: the paper's 50)")
    p.add_argument("--algo", default="madpg_tdec", choices=("madpg_tdec", "madpg"))
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, required=True, help="run directory")
    p.add_argument("--no-record", action="store_true", help="do not record a bag")
    p.add_argument("--resume", action="store_true",
                   help="continue training from DIR/checkpoints (otherwise an earlier run's checkpoints and bag "
                        "are moved aside, with their time in the name)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="trainer hyper-parameter override, e.g. --set learning_starts=500 (repeatable)")
    p.set_defaults(func=run_graph)


def graph_parameters(args: argparse.Namespace) -> dict:
    """Every node's ROS parameters, keyed by node name as a params file wants them."""
    out = args.out.resolve()
    world = {"scenario": args.scenario, "num_agents": args.agents, "seed": args.seed, "mode": "lockstep",
             "max_episodes": args.episodes, "action_timeout": 2.0, "wait_for_agents": True, "odom_period": 0.02,
             "max_trainer_lag": 200,
             "min_observation_subscribers": 2 if args.no_record else 3,
             "min_reward_subscribers": 1 if args.no_record else 2,
             "min_stats_subscribers": 1 if args.no_record else 2}  # this process's monitor (and the recorder)
    if args.episode_length:
        world["episode_length"] = args.episode_length
    trainer = {"scenario": args.scenario, "num_agents": args.agents, "algo": args.algo, "seed": args.seed,
               "episodes": args.episodes, "checkpoint_dir": str(out / "checkpoints"), "resume": args.resume}
    trainer.update(trainer_overrides(args.set))
    params = {"world": {"ros__parameters": world}, "trainer": {"ros__parameters": trainer}}
    for rid in range(1, args.agents + 1):
        params[f"/robot{rid}/agent"] = {"ros__parameters": {
            "num_agents": args.agents, "explore": True, "seed": args.seed, "status_period": 30.0,
            # world, trainer, the recorder and the peers (which follow each other's actions): the bag misses nothing
            "min_action_subscribers": 2 + (0 if args.no_record else 1) + args.agents - 1}}
    if not args.no_record:
        params["recorder"] = {"ros__parameters": {"output": str(out / "bag")}}
    return params


def trainer_overrides(items: list[str]) -> dict:
    """``KEY=VALUE`` hyper-parameter overrides typed like the AlgoConfig field (ROS parameters are typed)."""
    from tdec_policy.core.config import AlgoConfig, parse_value

    names = {f.name for f in dataclasses.fields(AlgoConfig)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in names:
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE with KEY one of {sorted(names)}")
        typed = parse_value(AlgoConfig, key, value)
        out[key] = list(typed) if isinstance(typed, tuple) else typed
    return out


class Monitor:
    """Follows /world/episode_stats and /trainer/stats from this process, into CSV files."""

    def __init__(self, out: Path) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from tdec_msgs.msg import EpisodeStats, TrainingStats
        from tdec_sim.ros.plumbing import STATS_QOS

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("graph_monitor", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.episodes: list = []
        self.training = None
        self._episodes_csv = open(out / "episodes.csv", "w", newline="")  # noqa: SIM115
        self._training_csv = open(out / "training.csv", "w", newline="")  # noqa: SIM115
        self._episode_writer: csv.writer | None = None
        self._training_writer = csv.writer(self._training_csv)
        self._training_writer.writerow(["wall_time", "updates", "transitions", "buffer_size", "update_to_data",
                                        "missing_transitions", "misaligned_messages", "actor_loss",
                                        "weights_version"])
        self.started = time.monotonic()
        self.node.create_subscription(EpisodeStats, "/world/episode_stats", self._on_episode, STATS_QOS)
        self.node.create_subscription(TrainingStats, "/trainer/stats", self._on_training, STATS_QOS)

    def _on_episode(self, msg) -> None:
        if self._episode_writer is None:
            self._episode_writer = csv.writer(self._episodes_csv)
            self._episode_writer.writerow(["episode", "steps", "holistic_return", *msg.task_names, "success",
                                           "collisions", "missing_actions", "rejected_actions"])
        self._episode_writer.writerow([msg.episode, msg.steps, msg.holistic_return, *msg.task_returns,
                                       int(msg.success), msg.collisions, msg.missing_actions, msg.rejected_actions])
        self._episodes_csv.flush()
        self.episodes.append(msg)

    def _on_training(self, msg) -> None:
        self.training = msg
        self._training_writer.writerow([round(time.monotonic() - self.started, 2), msg.updates, msg.transitions,
                                        msg.buffer_size, round(msg.update_to_data, 4), msg.missing_transitions,
                                        msg.misaligned_messages, msg.actor_loss, msg.weights_version])
        self._training_csv.flush()

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, deadline - time.monotonic())))

    def close(self) -> None:
        import rclpy

        self._episodes_csv.close()
        self._training_csv.close()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def plot_episodes(csv_path: Path, png_path: Path, title: str) -> None:
    """Per-task and holistic return per episode (summed over robots), smoothed, as the paper's figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    columns = list(rows[0])
    tasks = columns[3:columns.index("success")]
    episodes = np.array([int(r["episode"]) for r in rows])
    window = max(1, len(rows) // 20)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, names in ((axes[0], ["holistic_return"]), (axes[1], tasks)):
        for name in names:
            values = np.array([float(r[name]) for r in rows])
            smooth = np.convolve(values, np.ones(window) / window, mode="valid")
            ax.plot(episodes, values, alpha=0.2)
            ax.plot(episodes[window - 1:], smooth, label=name, color=ax.lines[-1].get_color())
        ax.set_xlabel("episode")
        ax.set_ylabel("return (sum over robots)")
        ax.legend()
        ax.grid(alpha=0.3)
    axes[0].set_title("holistic task")
    axes[1].set_title("sub-tasks")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def run_graph(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    out: Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    params = graph_parameters(args)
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
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    stop_requested = False

    def request_stop(signum: int, _frame: object) -> None:
        nonlocal stop_requested
        stop_requested = True

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    monitor = Monitor(out)
    print(f"tdec graph: {args.scenario}, {args.agents} robots, {args.algo}, {args.episodes} episodes, "
          f"ROS_DOMAIN_ID={lease.domain}, output in {out}")
    try:
        if not args.no_record:
            group.ros2_run("tdec_policy", "record", *ros_args, "-r", "__node:=recorder", name="recorder")
        trainer = group.ros2_run("tdec_policy", "trainer", *ros_args, name="trainer")
        for rid in range(1, args.agents + 1):
            group.ros2_run("tdec_policy", "agent", "--id", str(rid), *ros_args, name=f"agent{rid}")
        world = group.ros2_run("tdec_sim", "world", *ros_args, name="world")
        bar = tqdm(total=args.episodes, unit="ep", desc="episodes", dynamic_ncols=True, mininterval=1.0)
        while not stop_requested and world.poll() is None:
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
        if world.poll() not in (None, 0):
            raise RuntimeError(f"the world exited with code {world.returncode}; see {out / 'logs'}")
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
    plot_episodes(out / "episodes.csv", png, f"{args.algo} on {args.scenario} over ROS 2 ({args.agents} robots)")
    k = max(1, len(episodes) // 4)
    names = list(episodes[0].task_names)
    first = [sum(e.task_returns[i] for e in episodes[:k]) / k for i in range(len(names))]
    last = [sum(e.task_returns[i] for e in episodes[-k:]) / k for i in range(len(names))]
    print(f"\nper-task return (sum over robots, with exploration noise), mean of the first vs last {k} episodes:")
    for name, a, b in zip(names, first, last, strict=True):
        print(f"  {name:>10}: {a:9.1f} -> {b:9.1f}")
    t = monitor.training
    if t is not None:
        print(f"trainer: {t.updates} updates on {t.transitions} transitions (update-to-data {t.update_to_data:.2f}), "
              f"{t.missing_transitions} missing, {t.misaligned_messages} misaligned, weights v{t.weights_version}")
    checkpoint = out / "checkpoints" / "checkpoint.pt"
    if checkpoint.exists():
        from tdec_policy.core.evaluate import evaluate_checkpoint

        greedy = evaluate_checkpoint(checkpoint.parent, episodes=20)
        tasks = ", ".join(f"{n} {r:.1f}" for n, r in zip(greedy["task_names"], greedy["task_returns"], strict=True))
        print(f"final policy without exploration (tdec eval, 20 episodes): return {greedy['mean_return']:.1f} "
              f"({tasks})")
    print(f"learning curve: {png}\ncheckpoint: {checkpoint}\n"
          f"bag: {out / 'bag'}\nlogs: {out / 'logs'}")
    return 0
