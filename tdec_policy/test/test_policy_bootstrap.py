"""The truncation rule has one home (``Learner.cut_transition``): the env loop and the ROS trainer both store it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from tdec_policy.core.algos import make_algo
from tdec_policy.core.assembler import Transition
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.rollout import EnvRunner, env_factory
from tdec_policy.core.shares import RolloutShares
from tdec_policy.core.spec import spec_from_env


def _learner(bootstrap_truncation: bool = True):
    env = env_factory("navigation", num_agents=2, max_steps=6)()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("navigation")
    cfg.learning_starts, cfg.hidden_sizes = 10**6, (8, 8)  # store only: the actors stay as built
    cfg.bootstrap_truncation = bootstrap_truncation
    return env, spec, make_algo("madpg_tdec", spec, cfg, seed=0)


def test_env_loop_stores_the_learners_bootstrap_actions_at_a_truncation() -> None:
    env, spec, learner = _learner()
    calls: list[np.ndarray] = []
    original = learner.bootstrap_actions

    def spy(next_obs: np.ndarray) -> np.ndarray:
        calls.append(next_obs.copy())
        return original(next_obs)

    learner.bootstrap_actions = spy  # type: ignore[method-assign]
    result = EnvRunner(env, spec, learner, 6).run_episode(5, explore=True, train=True)
    assert result.steps == 6 and len(calls) == 1, "one truncation, one bootstrap"
    last = (learner.buffer.pos - 1) % learner.buffer.capacity
    np.testing.assert_array_equal(learner.buffer.next_obs[last], calls[0])
    np.testing.assert_allclose(learner.buffer.next_act[last], learner.act(calls[0], explore=False), rtol=1e-6)
    # Earlier transitions keep the peers' actions as taken: the next transition's own actions.
    np.testing.assert_array_equal(learner.buffer.next_act[last - 1], learner.buffer.act[last])


def test_ros_trainer_stores_the_learners_bootstrap_actions_at_a_truncation() -> None:
    from tdec_policy.ros.trainer_node import TrainerNode

    _, spec, learner = _learner()
    n, d, m = spec.num_agents, spec.obs_dim, spec.num_tasks
    rng = np.random.default_rng(0)
    next_obs = rng.normal(size=(n, d)).astype(np.float32)
    published: list[object] = []
    node = SimpleNamespace(learner=learner, robot_ids=tuple(range(1, n + 1)), episodes_seen=0, episodes_planned=10,
                           on_policy=False, shares=RolloutShares(share=1, timeout=2.0),
                           guard=SimpleNamespace(publish=lambda pub, msg: published.append(msg)),
                           last_returns=np.zeros(m), _periodic=lambda: None)
    node._store = lambda t: TrainerNode._store(node, t)  # type: ignore[attr-defined]
    fleet = SimpleNamespace(name="", learned=0, progress_sent=0, progress_pub=object(), episodes_seen=0,
                            episode_returns={}, last_returns=np.zeros(m))
    cut = Transition(episode=0, step=49, obs=rng.normal(size=(n, d)).astype(np.float32),
                     act=np.zeros((n, spec.act_dim), np.float32), reward=np.zeros((n, m)), next_obs=next_obs,
                     next_act=None, terminated=False, done=True)
    TrainerNode._learn(node, fleet, [cut])  # type: ignore[arg-type]
    assert len(learner.buffer) == 1
    assert [msg.data for msg in published] == [1], "the episode's end reports the trainer's progress"
    np.testing.assert_allclose(learner.buffer.next_act[0], learner.bootstrap_actions(next_obs), rtol=1e-6)


def test_without_truncation_bootstrap_the_cut_is_stored_as_a_termination_by_both_paths() -> None:
    from tdec_policy.ros.trainer_node import TrainerNode

    for bootstrap in (True, False):
        env, spec, learner = _learner(bootstrap_truncation=bootstrap)
        EnvRunner(env, spec, learner, 6).run_episode(5, explore=True, train=True)
        flags = learner.buffer.terminated[: len(learner.buffer)]
        assert flags[:-1].sum() == 0 and bool(flags[-1].all()) == (not bootstrap)  # only the cut changes

        n, d, m = spec.num_agents, spec.obs_dim, spec.num_tasks
        node = SimpleNamespace(learner=learner, robot_ids=tuple(range(1, n + 1)), episodes_seen=0,
                               episodes_planned=10, on_policy=False, shares=RolloutShares(share=1, timeout=2.0),
                               guard=SimpleNamespace(publish=lambda pub, msg: None),
                               last_returns=np.zeros(m), _periodic=lambda: None)
        node._store = lambda t, node=node: TrainerNode._store(node, t)  # type: ignore[attr-defined]
        fleet = SimpleNamespace(name="", learned=0, progress_sent=0, progress_pub=object(), episodes_seen=0,
                                episode_returns={}, last_returns=np.zeros(m))
        zeros = np.zeros((n, d), np.float32)
        cut = Transition(episode=1, step=5, obs=zeros, act=np.zeros((n, spec.act_dim), np.float32),
                         reward=np.zeros((n, m)), next_obs=zeros, next_act=None,
                         terminated=False, done=True)
        TrainerNode._learn(node, fleet, [cut])  # type: ignore[arg-type]
        assert bool(learner.buffer.terminated[len(learner.buffer) - 1].all()) == (not bootstrap)
