"""`tdec render`: one evaluation episode of a trained policy drawn as an animated GIF.

Left panel: the world from above (walls, targets, robots with their trails; a red ring marks a
robot that touched another robot or a wall during the step). In a world with walls (``obstacles``)
the map's walls are drawn as it has them, with robot 1's laser beams and, for the planner
(``tdec reference --policy plan --render``), each robot's planned path. Right panel: the team's
reward per sub-task at each step (sum over robots), so the decomposition can be read off while the
robots move. The episode is deterministic (no exploration) and uses the first of ``tdec eval``'s
test seeds unless told.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.train import load_run
from tdec_sim.core.scenarios.base import COLLISIONS_KEY, REWARD_VECTOR_KEY, WorldSnapshot


@dataclass
class EpisodeTrace:
    """What one rendered episode went through, step by step."""

    task_names: tuple[str, ...]
    snapshots: list[WorldSnapshot] = field(default_factory=list)
    task_rewards: list[np.ndarray] = field(default_factory=list)  # per step: [M], summed over robots
    collided: list[np.ndarray] = field(default_factory=list)  # per step: [N] bool
    success: bool | None = None
    grid_size: int | None = None  # simulation A: cells per side, drawn as grid lines
    beams: list[np.ndarray] = field(default_factory=list)  # per frame, walls' worlds: robot 1's beam ends [K, 2]
    paths: list[list[np.ndarray]] = field(default_factory=list)  # per frame, planners: each robot's path [L, 2]


def beam_ends(env: Any) -> np.ndarray | None:
    """Where robot 1's laser beams end ([K, 2] metres) in a world that scans (``obstacles``), else None."""
    scans = getattr(env, "laser_scans", None)
    if scans is None:
        return None
    ranges = scans().ranges[0]
    snap = env.snapshot()
    heading = 0.0 if snap.robot_headings is None else float(snap.robot_headings[0])
    angles = heading + env.world.scanner.angles
    return snap.robot_positions[0] + ranges[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def record_step(trace: EpisodeTrace, env: Any, agents: list[str], infos: dict[str, dict] | None,
                paths: Callable[[], list[np.ndarray]] | None = None) -> None:
    """Append the world as it is now to ``trace`` (with the step's rewards and contacts, after a step)."""
    trace.snapshots.append(env.snapshot())
    if infos is not None:
        trace.task_rewards.append(np.sum([infos[a][REWARD_VECTOR_KEY] for a in agents], axis=0))
        trace.collided.append(np.array([bool(infos[a].get(COLLISIONS_KEY, 0)) for a in agents]))
    ends = beam_ends(env)
    if ends is not None:
        trace.beams.append(ends)
    if paths is not None:
        trace.paths.append(paths())


def trace_episode(path: str | Path, seed: int = TEST_SEED_BASE,
                  env_kwargs: dict[str, Any] | None = None) -> EpisodeTrace:
    """Run one deterministic episode of the run or checkpoint at ``path`` and record its geometry and rewards;
    ``env_kwargs`` over the run's own scenario arguments pick another world, as ``tdec eval --env-kwargs`` (a model
    for any team: another team size)."""
    from tdec_policy.core.evaluate import run_dirs, with_env_kwargs

    run, _ = load_run(path, overrides=with_env_kwargs(run_dirs(path)[0], env_kwargs) if env_kwargs else None)
    runner = run.eval_runner.runner_for(seed)  # a mix of teams plays this seed's member
    env = runner.env
    trace = EpisodeTrace(tuple(runner.spec.task_names), grid_size=getattr(env, "grid_size", None))
    agents = runner.spec.agents

    def record(t: int, infos: dict[str, dict]) -> None:
        record_step(trace, env, agents, infos if t > 0 else None)

    result = runner.run_episode(seed, explore=False, train=False, on_step=record)
    trace.success = result.success
    return trace


def render_trace(trace: EpisodeTrace, out: str | Path, title: str = "", fps: int = 8, every: int = 1,
                 dpi: int = 100) -> Path:
    """Draw ``trace`` into an animated GIF at ``out``: every ``every``-th step (and the last), ``dpi`` dots per inch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle, Rectangle

    snaps = trace.snapshots
    rewards = np.array(trace.task_rewards)  # [T, M]
    steps = len(rewards)
    h = snaps[0].half_extent
    occupancy = snaps[0].occupancy
    limits = (-h * 1.05, h * 1.05, -h * 1.05, h * 1.05) if occupancy is None else occupancy.bounds
    if occupancy is not None:
        x0, y0, x1, y1 = limits
        limits = (x0, x1, y0, y1)
    fig, (world, panel) = plt.subplots(1, 2, figsize=(9.5, 4.4), gridspec_kw={"width_ratios": [1, 1.2]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    def draw(frame: int) -> None:
        world.clear()
        snap = snaps[frame]
        if snap.occupancy is None:
            world.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=2, color="0.4"))
        else:  # walls dark, unknown grey, free white, as map viewers draw a map
            shade = np.where(snap.occupancy.free, 1.0, np.where(snap.occupancy.cells < 0, 0.75, 0.25))
            x0, y0, x1, y1 = snap.occupancy.bounds
            world.imshow(shade, origin="lower", extent=(x0, x1, y0, y1), cmap="gray", vmin=0.0, vmax=1.0,
                         interpolation="nearest")
        if frame < len(trace.beams):
            ends = trace.beams[frame]
            beams = np.stack([np.broadcast_to(snap.robot_positions[0], ends.shape), ends], axis=1)
            world.add_collection(LineCollection(beams, colors="tab:red", linewidths=0.5, alpha=0.35))
        if frame < len(trace.paths):
            for i, line in enumerate(trace.paths[frame]):
                if len(line):
                    world.plot(line[:, 0], line[:, 1], color=colors[i % len(colors)], lw=0.8, ls="--", alpha=0.8)
        if trace.grid_size:
            for v in np.linspace(-h, h, trace.grid_size + 1)[1:-1]:
                world.axvline(v, color="0.85", lw=0.8)
                world.axhline(v, color="0.85", lw=0.8)
        for x, y in snap.target_positions:
            world.add_patch(Circle((x, y), snap.target_radius, facecolor="gold", edgecolor="black", alpha=0.6))
        trails = np.array([s.robot_positions for s in snaps[: frame + 1]])  # [t, N, 2]
        hit = trace.collided[frame - 1] if frame > 0 else np.zeros(len(snap.robot_positions), bool)
        for i, (x, y) in enumerate(snap.robot_positions):
            c = colors[i % len(colors)]
            world.plot(trails[:, i, 0], trails[:, i, 1], color=c, lw=1, alpha=0.7)
            world.add_patch(Circle((x, y), snap.robot_radius, color=c, alpha=0.85))
            if hit[i]:
                world.add_patch(Circle((x, y), snap.robot_radius * 1.3, fill=False, color="red", lw=2))
            world.text(x, y, str(i + 1), ha="center", va="center", color="white", fontsize=8)
        world.set_xlim(limits[0], limits[1])
        world.set_ylim(limits[2], limits[3])
        world.set_aspect("equal")
        world.set_title(f"step {frame}/{steps}" + ("" if trace.success is None or frame < steps
                                                   else f"  success: {trace.success}"))
        panel.clear()
        for k, name in enumerate(trace.task_names):
            panel.plot(np.arange(1, frame + 1), rewards[:frame, k], label=name, color=colors[k % len(colors)])
        panel.set_xlim(0, steps)
        low, high = float(rewards.min()), float(rewards.max())
        pad = 0.05 * (high - low) + 1e-6
        panel.set_ylim(low - pad, high + pad)
        panel.set_xlabel("step")
        panel.set_ylabel("team reward per sub-task (sum over robots)")
        panel.legend(fontsize=8, loc="lower right")
        panel.grid(alpha=0.3)
        if title:
            fig.suptitle(title)

    frames = sorted({*range(0, len(snaps), max(1, every)), len(snaps) - 1})
    animation = FuncAnimation(fig, draw, frames=frames, interval=1000 // fps)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    animation.save(out, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return out


def render(path: str | Path, out: str | Path, seed: int = TEST_SEED_BASE, fps: int = 8,
           env_kwargs: dict[str, Any] | None = None) -> Path:
    """Trace and draw one evaluation episode of the run or checkpoint at ``path`` (in another world: ``env_kwargs``)."""
    trace = trace_episode(path, seed, env_kwargs)
    total = float(np.sum(trace.task_rewards))
    return render_trace(trace, out, title=f"{Path(path).name}, seed {seed}: return {total:.1f} (sum over robots)",
                        fps=fps)


def trace_controller(env: Any, act: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]], seed: int,
                     paths: Callable[[], list[np.ndarray]] | None = None,
                     on_reset: Callable[[], None] | None = None) -> EpisodeTrace:
    """Run one episode of ``env`` from ``seed`` under ``act`` (observations to actions) and record it;
    ``paths`` adds a planner's paths to every frame."""
    agents = list(env.possible_agents)
    trace = EpisodeTrace(tuple(env.task_names))
    obs, _ = env.reset(seed=seed)
    if on_reset is not None:
        on_reset()
    record_step(trace, env, agents, None, paths)
    while True:
        obs, _, terminated, truncated, infos = env.step(act(obs))
        record_step(trace, env, agents, infos, paths)
        if all(terminated.values()) or all(truncated.values()):
            break
    trace.success = all(bool(infos[a].get("success")) for a in agents)
    return trace

