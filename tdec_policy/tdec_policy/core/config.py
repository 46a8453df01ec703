"""Hyper-parameters: one dataclass for the run, one for the learner, paper defaults per simulation.

Each field is documented by the string below it (CleanRL style); the CLI turns every field into
``--field-name`` and also accepts ``--set field=value``. Defaults are the paper's Table I
(simulation A, treasure_hunt), Table III (B, navigation) and Table IV (C, dynamic_targets);
fields the paper does not give are ours and say so.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import json
import textwrap
import typing
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace


@dataclass
class TrainConfig:
    """The training run: environment, budget, seeding, evaluation and logging."""

    scenario: str = "navigation"
    """tdec scenario name (treasure_hunt, navigation, dynamic_targets); ignored when env is set"""
    env: str = ""
    """a user ParallelEnv factory as "module:callable" (called with num_agents= if given)"""
    env_kwargs: str = ""
    """extra constructor arguments of the env as a JSON object, e.g. '{"terminate_on_success": false}'"""
    train_env_kwargs: str = ""
    """constructor arguments of the training env alone, merged over env_kwargs (a JSON object): shapes what the
    learner trains on, while its evaluations, the pick, the test and `tdec eval` keep env_kwargs' reward,
    e.g. '{"collision_penalty": -0.25}'"""
    env_mix: str = ""
    """a mix of teams (a JSON list of objects, each merged over env_kwargs, and over train_env_kwargs in
    training): every episode, training's and the evaluations', runs in member seed % len(list), e.g.
    '[{"num_agents": 2, "half_extent": 0.8165}, {"num_agents": 5, "half_extent": 1.291}]' (learners that take any
    team size: eppo, eppo_tdec); "" for one team. The per-task columns then sum each kind of sub-task"""
    algo: str = "madpg_tdec"
    """learner name, see `tdec_policy.core.algos.ALGORITHMS`"""
    episodes: int = 20_000
    """number of training episodes N_e"""
    max_steps: int = 50
    """max trajectory length T: an episode is truncated after this many steps"""
    num_agents: int = 0
    """number of robots N passed to the scenario (0: the scenario's default)"""
    seed: int = 1
    """seed of every random stream of the run (networks, exploration, replay, env episodes)"""
    eval_interval: int = 100
    """evaluate the deterministic policy every this many episodes (0: never)"""
    eval_episodes: int = 10
    """episodes per evaluation, with fixed seeds so that evaluations are comparable"""
    checkpoint_interval: int = 1000
    """write checkpoint.pt every this many episodes (and always at the end)"""
    save_replay: bool = True
    """also save the replay buffer so that --resume continues bit-for-bit"""
    num_threads: int = 1
    """torch intra-op threads; 1 is fastest for these small networks (see `tdec bench`)"""
    tensorboard: bool = True
    """write TensorBoard event files next to the CSV logs"""
    progress: bool = True
    """show a tqdm progress bar"""


@dataclass
class AlgoConfig:
    """Learner hyper-parameters shared by all algorithms (each reads the ones it uses)."""

    gamma: float = 0.95
    """discount factor gamma"""
    lr: float = 1e-3
    """learning rate alpha of value-based learners (maq, vdn, qmix, distillation)"""
    lr_actor: float = 1e-2
    """actor learning rate alpha_a (madpg, madpg_tdec)"""
    lr_critic: float = 1e-3
    """critic learning rate alpha_c (madpg, madpg_tdec)"""
    tau: float = 1e-3
    """soft target-update factor tau (madpg, madpg_tdec)"""
    batch_size: int = 64
    """mini-batch size N_batch"""
    buffer_size: int = 100_000
    """replay buffer capacity"""
    hidden_sizes: tuple[int, ...] = (32, 32)
    """hidden layer widths of every network (two ReLU layers in the paper)"""
    sigma_init: float = 0.3
    """initial std of the Gaussian exploration noise (the paper's "exploration variance")"""
    sigma_final: float = 0.05
    """final exploration std after the decay (ours: the paper does not give it)"""
    epsilon_init: float = 0.1
    """initial epsilon of epsilon-greedy (the paper's "initialized greedy rate")"""
    epsilon_final: float = 0.01
    """final epsilon after the decay (ours)"""
    explore_decay_fraction: float = 0.5
    """fraction of the run's episodes over which sigma/epsilon decay linearly (ours)"""
    learning_starts: int = 1000
    """transitions collected before the first update (ours; at least one batch is needed)"""
    bootstrap_truncation: bool = True
    """bootstrap the critic targets at a time-limit cut (True: the limit is not part of the task); False
    treats the cut like a termination, bounding every value by the episode's remaining reward (ours)"""
    utd: float = 1.0
    """update-to-data ratio: gradient updates per environment step (Algorithms 1-2 use 1)"""
    target_update_interval: int = 200
    """C of Algorithm 1: updates between hard target-network copies (value-based; ours)"""
    update_impl: str = "fused"
    """madpg/madpg_tdec update code: "fused" (hand-written backward into flat buffers, FlatAdam; the fast
    one) or "reference" (eqs. 30-33 written plainly with autograd and torch.optim.Adam; slower, same numbers);
    mappo/mappo_tdec: "fused" (GAE of every robot and task at once) or "reference" (loops, same numbers)"""
    peer_next_actions: str = "policy"
    """madpg/madpg_tdec: the peers' next actions a'_-i in the critic targets (eq. 33): "policy" = each peer's
    target actor on its own next observation, pi_j'(s'_j) (the paper's "calculated by their own actors", as
    MADDPG); "replay" = the actions the peers took at t+1, as stored in the replay"""
    holistic_critics: int = 1
    """madpg: critics per agent, each regressing R / K, whose sum the actor ascends (1: the paper's one
    critic of R). K = M is madpg_tdec's networks and value scale without the decomposition: an ablation
    that tells what the sub-critics' rewards bring from what their number brings (ours)"""
    actor_preact_penalty: float = 0.0
    """madpg/madpg_tdec: add c * mean(pre-tanh actor output^2) to the actor loss (MADDPG's reference code uses
    1e-3); it pulls saturated actors back to where tanh has a gradient (ours; 0: the paper's plain eq. 30)"""
    clip_targets: bool = False
    """value-based learners: clip every TD target to the range of discounted returns the rewards seen so far
    allow, [min(r_min, 0), max(r_max, 0)] / (1 - gamma) (ours; a no-op at the exact fixed point)"""
    max_grad_norm: float = 0.0
    """clip each update's gradient norm to this (0: no clipping, as in the paper)"""
    tabular: bool = False
    """maq/maq_tdec: exact Q-tables over state_index(agent) instead of the MLP (simulation A)"""
    team_reward: bool = False
    """maq/maq_tdec: learn every agent's sub-Q on the team task reward sum_j r_k^j (Remark 1's shared
    cooperative reward) instead of the agent's own r_k^i"""
    tabular_lr: float = 1.0
    """step size alpha of the tabular update (eqs. 9 and 12; ours: 1 suits simulation A's deterministic grid)"""
    tabular_init: float = 40.0
    """initial value of every tabular sub-Q entry; optimistic values drive systematic exploration (ours: 40 on
    A, where zero tables are pessimistic, rewards reaching +4 per step and task)"""
    mixer_embed: int = 32
    """hidden width of the QMIX mixing network (Rashid et al.)"""
    distill_fraction: float = 0.5
    """distillation: fraction of episodes spent learning the task-specific teachers (phase 1)"""
    distill_temperature: float = 0.01
    """distillation: softmax temperature of the teachers' Q values (Rusu et al. use 0.01)"""
    distill_teachers: str = "combinations"
    """distillation, phase 1: which teacher drives each agent in episode e: "combinations" = agent i
    follows teacher (e // M^i) mod M, so every combination of the agents' teachers comes in turn;
    "same" = every agent follows teacher e mod M (ours; the paper says only that the tasks are learned
    individually; on A "same" teachers never see the agents split the targets and split them in at most
    43 % of episodes, "combinations" teachers in 84-97 %: docs/experiments/sim_a_distillation.md)"""
    distill_match: str = "mean"
    """distillation, phase 2: which teacher the student matches on a replayed state: "mean" = the mean
    KL to all M teachers on every replayed state (Rusu et al.'s multi-task distillation); "driver" = the
    KL to the teacher that drove the agent in that transition's episode, and the student learns only from
    the phase-1 memory, which phase 2 no longer overwrites (Omidshafiei et al.'s task-specific memories).
    On A "driver" is worse: best models 26.2 and 37.1 % against 54.7 and 71.7 % for "mean" on seeds 1-2;
    "max" = the KL to softmax(max_k Q_k / T), the teachers composed by their maximum, the composition
    of value functions for "solve any one sub-task" (Van Niekerk et al., 2019), which an agent's
    reward on A is: A's default (pick 97.8 % against 70.2 % for "mean", 5 runs each;
    docs/experiments/sim_a_distillation.md)"""

    # ---- mappo / mappo_tdec (not in the paper; core/algos/ppo.py). Their own fields, so that the paper's
    # presets above stay the paper's and a mappo run's defaults are mappo's on every scenario.
    gae_lambda: float = 0.95
    """mappo: lambda of the generalised advantage estimate, per robot and sub-task (Schulman et al.)"""
    ppo_lr: float = 5e-4
    """mappo: Adam step size of the shared policy and value networks"""
    ppo_rollout_steps: int = 4000
    """mappo: joint env steps per update (the update waits for the episode that crosses it to end)"""
    ppo_epochs: int = 10
    """mappo: passes over each rollout"""
    ppo_minibatches: int = 4
    """mappo: mini-batches per pass (over the rollout's steps x robots samples)"""
    ppo_clip: float = 0.2
    """mappo: PPO's probability-ratio clip epsilon"""
    ppo_entropy: float = 0.0
    """mappo: weight of the policy-entropy bonus"""
    ppo_max_grad_norm: float = 0.5
    """mappo: clip each mini-batch's gradient norm to this (0: no clipping)"""
    ppo_hidden_sizes: tuple[int, ...] = (64, 64)
    """mappo: hidden widths of the policy and of the value network"""
    ppo_log_std_init: float = -0.5
    """mappo: initial log std of the Gaussian policy (learned, state-independent)"""
    ppo_agent_id: bool = True
    """mappo: the shared networks also see a one-hot of the robot id (folded into the exported actors)"""
    ppo_central_value: bool = False
    """mappo: the value network sees every robot's observation (centralised critic) instead of its own"""
    ppo_sort_inputs: bool = True
    """mappo: the policy sees the targets and the other robots in order of their distance to the robot
    (nets.EgocentricOrder; the value heads keep the world's order, one per target); needs B's or C's layout"""
    ppo_obs_norm: bool = True
    """mappo: normalise observations by running mean and std (folded into the exported actors)"""
    ppo_value_norm: bool = True
    """mappo: each value head regresses returns normalised by its own running mean and std"""
    ppo_hold_radius: float = 0.0
    """mappo: > 0 makes the policy residual: it acts with clip(tanh(mlp(x)) + hold, -1, 1), where hold is
    `tdec reference`'s PD law towards the robot's nearest target when that target is nearer than this many
    metres, else 0 (nets.HoldTerm, also in the exported actors); 0: a plain policy. Needs B's or C's layout"""
    ppo_hold_target: str = "nearest"
    """mappo: the residual policy's hold aims at the robot's "nearest" target, or at its target in the
    least-total-distance "assigned" robot-to-target assignment (tdec reference's), rebuilt from its own
    observation, so that two robots near one target do not both hold on it"""

    # ---- eppo / eppo_tdec (not in the paper; core/algos/entity_ppo.py, issue 40): entity networks for a team of
    # any size. They also read the mappo fields above but the egocentric order, the id, the hold and obs_norm.
    eppo_width: int = 32
    """eppo: width of each entity kind's encoder (self, targets, peers: two ReLU layers each)"""
    eppo_heads: int = 2
    """eppo: attention heads pooling the targets and the peers (each pools its slice of the embeddings)"""
    eppo_key_dim: int = 16
    """eppo: query and key size of each attention head"""
    eppo_own_position: bool = False
    """eppo: the robot's own position is an input (off: the arena's walls move with its size, unseen)"""
    eppo_policy: str = "pool"
    """eppo: "pool": the policy's mean is an MLP on the robot's pooled context; "choice": a mixture of one Gaussian
    per target (and one for none), each component's weight and mean learned from [context, that target] (the
    policy picks a target and steers to it; acting deterministically, the most probable component's mean);
    "pick": the pool's MLP also reads the embedding of the target its attention weighs most (no blur between
    targets where the robot stops)"""


def paper_defaults(scenario: str) -> tuple[TrainConfig, AlgoConfig]:
    """Defaults of the paper's table for ``scenario`` (Table III for unknown/user environments)."""
    if scenario == "treasure_hunt":  # Table I, simulation A
        return (
            TrainConfig(scenario=scenario, algo="maq_tdec", episodes=25_000, max_steps=20, eval_interval=50),
            AlgoConfig(
                gamma=0.99,
                lr=1e-3,
                batch_size=64,
                buffer_size=100_000,
                epsilon_init=0.1,
                # Ours, measured (docs/experiments/sim_a_maq.md): decaying epsilon to 0.01 narrows the
                # replay onto the held states and the sub-Qs run away (final model 0 % at 25k episodes);
                # holding the paper's initial greedy rate for the whole run keeps the final model solved.
                epsilon_final=0.1,
                # Ours, measured (docs/experiments/sim_a_maq.md): with epsilon held at 0.1 the values
                # still run away (seed 2 at episode ~13,500); projecting the targets onto the return
                # range the rewards allow stops the held states' self-loops from inflating them.
                clip_targets=True,
                # Ours, measured (docs/experiments/sim_a_distillation.md): an agent's reward here is the
                # same on either target, a disjunction of the two sub-tasks, whose composed values are the
                # teachers' maximum; distilling that instead of the mean KL to the teachers lifts the
                # runs' late success from 6.6 % to 79.7 % and the pick from 70.2 % to 97.8 % (5 runs each).
                distill_match="max",
                hidden_sizes=(16, 16),
                team_reward=True,  # Remark 1: cooperative agents share one reward (see team_reward)
            ),
        )
    if scenario == "obstacles":  # not in the paper (issue 39): B's Table III in the world's 200-step episodes
        # Ours: 5,000 episodes of 200 steps are B's budget of 1,000,000 steps, so "budget 1" costs what it costs on B.
        train_cfg, algo_cfg = paper_defaults("navigation")
        return (dataclasses.replace(train_cfg, scenario=scenario, episodes=5_000, max_steps=200), algo_cfg)
    if scenario == "dynamic_targets":  # Table IV, simulation C
        return (
            TrainConfig(scenario=scenario, episodes=35_000, max_steps=50),
            AlgoConfig(
                gamma=0.95,
                lr=1e-3,
                lr_critic=1e-3,
                lr_actor=1e-3,
                tau=1e-3,
                batch_size=256,
                buffer_size=200_000,
                sigma_init=0.2,
                hidden_sizes=(64, 64),
                clip_targets=True,  # ours, as on B (value-based learners only; see below)
            ),
        )
    # Table III, simulation B (also the starting point for users' own environments).
    return (
        TrainConfig(scenario=scenario, episodes=20_000, max_steps=50),
        AlgoConfig(
            gamma=0.95,
            lr=1e-3,
            lr_critic=1e-3,
            lr_actor=1e-2,
            tau=1e-3,
            batch_size=64,
            buffer_size=100_000,
            sigma_init=0.3,
            hidden_sizes=(32, 32),
            # Ours, measured (results/experiments/b_value_target_clip/no_clip/ against results/paper/B/,
            # docs/experiments/b_value_target_clip.md): without it QMIX's
            # and QMIX-TDec's TD targets on B reach 15-119 and 1,021-1,787 times the largest return the
            # rewards allow and both end below random actions (late return -367.6 and -382.6, 2 runs each);
            # with it no run's raw targets pass 0.48 of that bound and qmix_tdec reaches -152.6 (5 runs).
            # The paper is silent; it is a no-op at the fixed point. madpg(_tdec) ignore it.
            clip_targets=True,
        ),
    )


# The ROS trainer learns online, on a graph someone is watching: its defaults are the paper's table but
# for tau and the warm-up, which the paper tunes for 20,000-episode runs, and mappo's rollout (4,000 joint
# steps, 80 episodes of B, for 1M-step runs; 500 updates every 10 episodes). Measured headless on B
# (madpg_tdec, `tdec train --episodes 100`, seeds 1-12; the last 25 episodes' per-task training returns
# above the first 25's on every task): the paper's tau 1e-3 and 1,000 warm-up transitions 2 of 6 seeds,
# tau 1e-2 with 500 9 of 12, tau 1e-3 with 250 7 of 12, tau 1e-2 with 250 12 of 12. mappo_tdec with
# ppo_rollout_steps 500, the same 100 episodes and seeds: the summed return 12 of 12 (smallest rise 7.7),
# every task 8 of 12.
# `tdec train` and `tdec reproduce` keep the paper's values.
ONLINE_OVERRIDES: dict[str, object] = {"tau": 1e-2, "learning_starts": 250, "ppo_rollout_steps": 500}


def online_defaults(scenario: str) -> tuple[TrainConfig, AlgoConfig]:
    """The ROS trainer's defaults: :func:`paper_defaults` with ``ONLINE_OVERRIDES``."""
    train_cfg, algo_cfg = paper_defaults(scenario)
    return train_cfg, replace(algo_cfg, **ONLINE_OVERRIDES)


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each dataclass field, for ``--help`` texts."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = nxt.value.value.strip()
    return docs


def parse_value(cls: type, name: str, text: str) -> object:
    """Convert the CLI text ``text`` to the declared type of field ``name`` of ``cls``."""
    hints = typing.get_type_hints(cls)
    if name not in hints:
        raise KeyError(name)
    kind = hints[name]
    if kind is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{name}: expected a boolean, got {text!r}")
    if kind is int:
        return int(float(text)) if "e" in text.lower() else int(text)
    if kind is float:
        return float(text)
    if typing.get_origin(kind) is tuple:
        parts = [p for p in text.replace(" ", "").split(",") if p]
        return tuple(int(p) for p in parts)
    return text


def parse_assignments(items: Iterable[str]) -> dict[str, str]:
    """``KEY=VALUE`` items (``--set``, repeatable) as ``{key: value}``; keys may use dashes for underscores."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"expected KEY=VALUE, got {item!r}")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


def typed_overrides(cls: type, overrides: dict[str, str]) -> dict[str, object]:
    """``overrides`` (field name -> text) typed like the fields of ``cls``; an unknown field is a KeyError."""
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise KeyError(f"unknown hyper-parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    typed = {}
    for name, text in overrides.items():
        try:
            typed[name] = parse_value(cls, name, text)
        except ValueError as err:  # int("fast"): say which setting, and what it takes
            message = str(err)
            raise ValueError(message if message.startswith(f"{name}:") else
                             f"{name}: {message} (it takes {typing.get_type_hints(cls)[name]})") from None
    return typed


# The exact tabular form (tabular=true, simulation A) learns with settings of its own where the overrides set
# none (ours, measured: 100 % over 1,000 trials in 6,000 episodes; test_policy_treasure_hunt.py runs them).
# With the neural learners' gamma 0.99 and epsilon 0.1 (and alpha 0.1, zero tables) it scored 0 % (issue 24).
TABULAR_DEFAULTS = {"gamma": "0.95", "epsilon_init": "0.3", "epsilon_final": "0.3"}


def json_object(name: str, text: str) -> dict[str, typing.Any]:
    """``text`` read as a JSON object ("" is an empty one); anything else is a ValueError naming ``name``."""
    try:
        value = json.loads(text) if text else {}
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name} must be a JSON object, got {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be a JSON object, got {text!r}")
    return value


def json_objects(name: str, text: str) -> list[dict[str, typing.Any]]:
    """``text`` read as a non-empty JSON list of objects ("" is an empty list); anything else is a ValueError."""
    try:
        value = json.loads(text) if text else []
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name} must be a JSON list of objects, got {text!r} ({exc})") from None
    if not isinstance(value, list) or (text and not value) or not all(isinstance(v, dict) for v in value):
        raise ValueError(f"{name} must be a non-empty JSON list of objects, got {text!r}")
    return value


def apply_overrides(
    train: TrainConfig, algo: AlgoConfig, overrides: dict[str, str]
) -> tuple[TrainConfig, AlgoConfig]:
    """Return copies with ``overrides`` (field name -> CLI text) applied to whichever config owns the field;
    ``tabular=true`` brings :data:`TABULAR_DEFAULTS` for the fields the overrides leave alone."""
    train_fields = {f.name for f in fields(TrainConfig)}
    algo_fields = {f.name for f in fields(AlgoConfig)}
    unknown = sorted({k.replace("-", "_") for k in overrides} - train_fields - algo_fields)
    if unknown:
        known = ", ".join(sorted(train_fields | algo_fields))
        raise KeyError(f"unknown hyper-parameter(s) {', '.join(unknown)}; known: {known}")
    named = {k.replace("-", "_"): v for k, v in overrides.items()}
    if "tabular" in named and parse_value(AlgoConfig, "tabular", named["tabular"]):
        named = {**TABULAR_DEFAULTS, **named}
    t_changes = typed_overrides(TrainConfig, {k: v for k, v in named.items() if k in train_fields})
    for name in ("env_kwargs", "train_env_kwargs"):  # refused here, in one line, not by the env's constructor
        json_object(name, str(t_changes.get(name, "")))
    json_objects("env_mix", str(t_changes.get("env_mix", "")))
    a_changes = typed_overrides(AlgoConfig, {k: v for k, v in named.items() if k in algo_fields})
    return replace(train, **t_changes), replace(algo, **a_changes)


def to_dict(cfg: object) -> dict:
    """A config as JSON-able primitives (tuples become lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}  # type: ignore[arg-type]


def from_dict(cls: type, d: dict) -> typing.Any:
    """Rebuild a config saved by :func:`to_dict`, ignoring fields this version does not know."""
    known = {f.name: f for f in fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for k, v in d.items():
        if k in known:
            kwargs[k] = tuple(v) if typing.get_origin(hints[k]) is tuple else v
    return cls(**kwargs)


__all__ = [
    "AlgoConfig",
    "TrainConfig",
    "apply_overrides",
    "field_docs",
    "from_dict",
    "paper_defaults",
    "parse_assignments",
    "parse_value",
    "to_dict",
    "typed_overrides",
]
