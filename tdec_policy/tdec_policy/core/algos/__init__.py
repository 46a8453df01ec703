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

``maq``/``maq_tdec`` use exact Q-tables when ``config.tabular`` is set (simulation A).
"""

from __future__ import annotations

from tdec_policy.core.algos.actor_critic import ActorCritic, madpg, madpg_tdec
from tdec_policy.core.algos.base import Learner, LearnerFactory
from tdec_policy.core.algos.distillation import Distillation, distillation
from tdec_policy.core.algos.value import AgentwiseQ, JointActionQ, TabularMAQ, ValueLearner
from tdec_policy.core.config import AlgoConfig
from tdec_policy.core.spec import EnvSpec


def _maq(holistic: bool, name: str) -> LearnerFactory:
    def build(spec: EnvSpec, cfg: AlgoConfig, seed: int) -> Learner:
        learner: Learner = (TabularMAQ if cfg.tabular else JointActionQ)(spec, cfg, seed, holistic)
        learner.name = name
        return learner

    return build


def _agentwise(holistic: bool, mixer: bool, name: str) -> LearnerFactory:
    def build(spec: EnvSpec, cfg: AlgoConfig, seed: int) -> Learner:
        learner = AgentwiseQ(spec, cfg, seed, holistic, mixer=mixer)
        learner.name = name
        return learner

    return build


ALGORITHMS: dict[str, LearnerFactory] = {
    "madpg_tdec": madpg_tdec,
    "madpg": madpg,
    "maq_tdec": _maq(False, "maq_tdec"),
    "maq": _maq(True, "maq"),
    "vdn_tdec": _agentwise(False, False, "vdn_tdec"),
    "vdn": _agentwise(True, False, "vdn"),
    "qmix_tdec": _agentwise(False, True, "qmix_tdec"),
    "qmix": _agentwise(True, True, "qmix"),
    "distillation": distillation,
}


def make_algo(name: str, spec: EnvSpec, config: AlgoConfig, seed: int = 0) -> Learner:
    """Build the learner registered as ``name`` for an environment described by ``spec``."""
    try:
        factory = ALGORITHMS[name]
    except KeyError:
        raise KeyError(f"unknown algorithm {name!r}; choose from {', '.join(ALGORITHMS)}") from None
    return factory(spec, config, seed)


__all__ = [
    "ALGORITHMS",
    "ActorCritic",
    "AgentwiseQ",
    "Distillation",
    "JointActionQ",
    "Learner",
    "TabularMAQ",
    "ValueLearner",
    "make_algo",
]
