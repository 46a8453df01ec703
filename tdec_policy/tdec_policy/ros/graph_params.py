"""Every node's parameters for a `tdec graph` run (and for the launch file): one table, written as params.yaml.

The nodes' defaults already train (agents explore with the trainer's noise, the world's flow control
holds it for a trainer on the graph); what is set here is the run's shape (scenario, robots, episodes,
seed, output paths) and the start-up counts that make the bag and episodes.csv hold step 0 too.
"""

from __future__ import annotations

import argparse

from tdec_policy.core.algos import check_reads
from tdec_policy.core.config import AlgoConfig, parse_assignments, typed_overrides
from tdec_policy.core.seeds import TEST_SEED_BASE

PICK_FLEET = "pick"  # `--pick-episodes`: the published pick's own world and agents, beside the training fleet


def node_key(namespace: str, name: str) -> str:
    """A params-file key for node ``name`` (``robot1/agent``) in ``namespace``: ``world`` matches only ``/world``."""
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else (name if "/" not in name else f"/{name}")


def fleet_names(fleets: int) -> list[str]:
    """The fleets of a `tdec graph --fleets K` run, relative to the run's namespace: [""] (the run's own) for one."""
    return [""] if fleets == 1 else [f"fleet{k}" for k in range(1, fleets + 1)]


def fleet_namespace(namespace: str, fleet: str) -> str:
    """Fleet ``fleet`` (relative) of a run in ``namespace``, as a namespace without slashes at its ends."""
    return "/".join(part for part in (namespace.strip("/"), fleet) if part)


def graph_parameters(args: argparse.Namespace) -> dict:
    """Every node's ROS parameters, keyed by node name (with the fleet namespace) as a params file wants them.

    With ``args.fleets`` K > 1, K fleets (world + agents) in ``<namespace>/fleet<k>``, fleet k on seed
    ``seed + k - 1``, each running ``episodes``; one trainer (seed ``seed``, exploration decaying over all
    K x ``episodes``) and the recorder stay in ``<namespace>`` and hear every fleet.
    """
    out = args.out.resolve()
    ns = getattr(args, "namespace", "")
    fleets = fleet_names(getattr(args, "fleets", 1))
    trainer = {"scenario": args.scenario, "num_agents": args.agents, "algo": args.algo, "seed": args.seed,
               "episodes": args.episodes * len(fleets), "checkpoint_dir": str(out / "checkpoints"),
               "resume": args.resume}
    if fleets != [""]:
        trainer["fleets"] = fleets
    trainer.update(trainer_overrides(args.algo, args.set))
    params = {node_key(ns, "trainer"): {"ros__parameters": trainer}}
    for index, fleet in enumerate(fleets):
        fleet_ns, seed = fleet_namespace(ns, fleet), args.seed + index
        world = {"scenario": args.scenario, "num_agents": args.agents, "seed": seed, "max_episodes": args.episodes,
                 "odom_period": 0.02,
                 "min_observation_subscribers": 2 if args.no_record else 3,
                 "min_reward_subscribers": 1 if args.no_record else 2,
                 "min_stats_subscribers": 1 if args.no_record else 2}  # this process's monitor (and the recorder)
        if args.episode_length:
            world["episode_length"] = args.episode_length
        params[node_key(fleet_ns, "world")] = {"ros__parameters": world}
        for rid in range(1, args.agents + 1):
            params[node_key(fleet_ns, f"robot{rid}/agent")] = {"ros__parameters": {
                "num_agents": args.agents, "seed": seed, "status_period": 30.0,
                # world, trainer, the recorder and the peers (which follow each other's actions): the bag misses nothing
                "min_action_subscribers": 2 + (0 if args.no_record else 1) + args.agents - 1}}
    if not args.no_record:
        params[node_key(ns, "recorder")] = {"ros__parameters": {"output": str(out / "bag")}}
    return params


def pick_parameters(args: argparse.Namespace, model: str) -> dict:
    """The published pick's fleet in ``<namespace>/pick``: a world on ``tdec eval``'s test seeds running
    ``args.pick_episodes`` episodes, and the stock agents acting from ``model``; no trainer listens to it."""
    ns = fleet_namespace(getattr(args, "namespace", ""), PICK_FLEET)
    world = {"scenario": args.scenario, "num_agents": args.agents, "seed": TEST_SEED_BASE, "seed_each_episode": True,
             "max_episodes": args.pick_episodes, "min_stats_subscribers": 1}  # this process's monitor
    params = {node_key(ns, "world"): {"ros__parameters": world}}  # the scenario's episodes, as its test has them
    for rid in range(1, args.agents + 1):
        params[node_key(ns, f"robot{rid}/agent")] = {"ros__parameters": {
            "num_agents": args.agents, "checkpoint": model, "status_period": 30.0,
            "min_action_subscribers": args.agents}}  # the world and the peers
    return params


def trainer_overrides(algo: str, items: list[str]) -> dict:
    """``--set KEY=VALUE`` items as typed trainer parameters (ROS parameters are typed; tuples become lists)."""
    typed = typed_overrides(AlgoConfig, parse_assignments(items))
    check_reads(algo, set(typed))
    return {key: list(v) if isinstance(v, tuple) else v for key, v in typed.items()}
