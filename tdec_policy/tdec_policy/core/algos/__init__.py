"""Algorithm registry: every learner is built by name with ``make_algo(name, spec, config)``.

| name         | family                         | critics / Q per agent      | reward used          |
|--------------|--------------------------------|----------------------------|----------------------|
| madpg_tdec   | actor-critic (Algorithm 2)     | M sub-critics              | r_k per task         |
| madpg        | actor-critic                   | 1 critic                   | holistic R = sum r_k |
| maq_tdec     | joint-action Q (Algorithm 1)   | M sub-Q over |A|^N         | r_k per task         |
| maq          | joint-action Q (eq. 9)         | 1 Q over |A|^N             | holistic             |
| vdn_tdec     | additive agent-wise (VDN)      | M utilities, sum per task  | team sum_i r_k^i     |
| vdn          | additive agent-wise            | 1 utility                  | team holistic        |
| qmix_tdec    | monotonic mixing (QMIX)        | M utilities, M mixers      | team sum_i r_k^i     |
| qmix         | monotonic mixing               | 1 utility, 1 mixer         | team holistic        |
| distillation | task teachers -> student (KL)  | M teachers, 1 student      | r_k, then KL         |
| mappo_tdec   | on-policy PPO, shared networks | M value heads              | r_k per task         |
| mappo        | on-policy PPO, shared networks | 1 value head               | holistic R = sum r_k |
| eppo_tdec    | PPO on entities, any team size | 1 head per target (shared) | r_k per task         |
| eppo         | PPO on entities, any team size | 1 value head               | holistic R = sum r_k |

``maq``/``maq_tdec`` use exact Q-tables when ``config.tabular`` is set (simulation A). ``mappo(_tdec)`` and
``eppo(_tdec)`` are not in the paper (core/algos/ppo.py, core/algos/entity_ppo.py); the others are its algorithms
and baselines.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from tdec_policy.core.algos.actor_critic import ActorCritic
from tdec_policy.core.algos.base import Learner, LearnerFactory
from tdec_policy.core.algos.distillation import Distillation
from tdec_policy.core.algos.entity_ppo import EntityPPO
from tdec_policy.core.algos.entity_ppo import check_config as check_eppo
from tdec_policy.core.algos.ppo import MAPPO
from tdec_policy.core.algos.ppo import check_config as check_mappo
from tdec_policy.core.algos.value import AgentwiseQ, JointActionQ, TabularMAQ, ValueLearner
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.spec import EnvSpec


@dataclass(frozen=True)
class AlgoInfo:
    """A registered algorithm: how to build it, what it can do, and which hyper-parameters it reads."""

    build: LearnerFactory
    continuous_actions: bool  # acts with vectors in [-1, 1] (actor-critic) rather than action indices
    exports_actors: bool  # has per-robot actors that the ROS agent nodes run (so the ROS trainer can train it)
    tabular: bool  # offers the exact tabular form (``tabular=true``, simulation A)
    reads: frozenset[str]  # the AlgoConfig fields it uses; `--set` refuses the others
    on_policy: bool = False  # learns only from its current policy's transitions (the ROS trainer drops the others)
    check: Callable[[AlgoConfig], None] | None = None  # raises ValueError on a setting it cannot run with
    any_team: bool = False  # one model acts in teams of any size (its networks take any number of robots, targets)


def _actor_critic(holistic: bool) -> LearnerFactory:
    return lambda spec, cfg, seed: ActorCritic(spec, cfg, seed, holistic)


def _mappo(holistic: bool) -> LearnerFactory:
    return lambda spec, cfg, seed: MAPPO(spec, cfg, seed, holistic)


def _eppo(holistic: bool) -> LearnerFactory:
    return lambda spec, cfg, seed: EntityPPO(spec, cfg, seed, holistic)


def _maq(holistic: bool) -> LearnerFactory:
    return lambda spec, cfg, seed: (TabularMAQ if cfg.tabular else JointActionQ)(spec, cfg, seed, holistic)


def _agentwise(holistic: bool, mixer: bool) -> LearnerFactory:
    return lambda spec, cfg, seed: AgentwiseQ(spec, cfg, seed, holistic, mixer=mixer)


_MAQ_READS = JointActionQ.reads | TabularMAQ.reads
_QMIX_READS = AgentwiseQ.reads | {"mixer_embed"}
ALGORITHMS: dict[str, AlgoInfo] = {
    "madpg_tdec": AlgoInfo(_actor_critic(False), True, True, False, ActorCritic.reads),
    "madpg": AlgoInfo(_actor_critic(True), True, True, False, ActorCritic.reads),
    "maq_tdec": AlgoInfo(_maq(False), False, False, True, _MAQ_READS),
    "maq": AlgoInfo(_maq(True), False, False, True, _MAQ_READS),
    "vdn_tdec": AlgoInfo(_agentwise(False, False), False, False, False, AgentwiseQ.reads),
    "vdn": AlgoInfo(_agentwise(True, False), False, False, False, AgentwiseQ.reads),
    "qmix_tdec": AlgoInfo(_agentwise(False, True), False, False, False, _QMIX_READS),
    "qmix": AlgoInfo(_agentwise(True, True), False, False, False, _QMIX_READS),
    "distillation": AlgoInfo(Distillation, False, False, False, Distillation.reads),
    "mappo_tdec": AlgoInfo(_mappo(False), True, True, False, MAPPO.reads, on_policy=True, check=check_mappo),
    "mappo": AlgoInfo(_mappo(True), True, True, False, MAPPO.reads, on_policy=True, check=check_mappo),
    # exports_actors is False until the ROS trainer packs entity actors into ActorWeights (issue 40, point 4)
    "eppo_tdec": AlgoInfo(_eppo(False), True, False, False, EntityPPO.reads, on_policy=True, check=check_eppo,
                          any_team=True),
    "eppo": AlgoInfo(_eppo(True), True, False, False, EntityPPO.reads, on_policy=True, check=check_eppo,
                     any_team=True),
}
# The ROS trainer learns off-policy from the agents' messages; on-policy learners need the weights version
# and log-probability in them first (issue 23, point 4), so they train headless only for now.
ROS_TRAINABLE = tuple(name for name, info in ALGORITHMS.items() if info.exports_actors)


def algo_info(name: str) -> AlgoInfo:
    """The registry entry of ``name``, or a KeyError listing the algorithms."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise KeyError(f"unknown algorithm {name!r}; choose from {', '.join(ALGORITHMS)}") from None


def check_reads(name: str, fields: set[str] | frozenset[str]) -> None:
    """Refuse hyper-parameters that algorithm ``name`` would silently ignore."""
    reads = algo_info(name).reads
    ignored = sorted(set(fields) - reads)
    if ignored:
        raise ValueError(f"{name} does not read {', '.join(ignored)}; it reads {', '.join(sorted(reads))}")


def check_config(name: str, config: AlgoConfig) -> None:
    """Refuse a setting that algorithm ``name`` cannot run with (ValueError), before anything is built."""
    check = algo_info(name).check
    if check is not None:
        check(config)


def make_algo(name: str, spec: EnvSpec, config: AlgoConfig, seed: int = 0) -> Learner:
    """Build the learner registered as ``name`` for an environment described by ``spec``."""
    learner = algo_info(name).build(spec, config, seed)
    learner.name = name
    return learner


__all__ = [
    "ALGORITHMS",
    "MAPPO",
    "ROS_TRAINABLE",
    "ActorCritic",
    "AgentwiseQ",
    "AlgoInfo",
    "Distillation",
    "EntityPPO",
    "JointActionQ",
    "Learner",
    "TabularMAQ",
    "ValueLearner",
    "algo_info",
    "check_config",
    "check_reads",
    "make_algo",
]
