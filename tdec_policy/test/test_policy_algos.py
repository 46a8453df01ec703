"""Every algorithm runs a few hundred updates on every scenario it supports, with finite losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tdec_policy.core.algos import ALGORITHMS, make_algo
from tdec_policy.core.config import paper_defaults
from tdec_policy.core.rollout import EnvRunner, env_factory, episode_seed
from tdec_policy.core.spec import spec_from_env

CONTINUOUS_ONLY = {name for name, info in ALGORITHMS.items() if info.continuous_actions}
SCENARIOS = {"treasure_hunt": {}, "navigation": {"num_agents": 2}, "dynamic_targets": {"num_agents": 2}}
CASES = [(algo, scenario) for algo in ALGORITHMS for scenario in SCENARIOS
         if not (algo in CONTINUOUS_ONLY and scenario == "treasure_hunt")]


@pytest.mark.parametrize(("algo", "scenario"), CASES)
def test_few_hundred_updates_with_finite_losses(algo: str, scenario: str) -> None:
    torch.set_num_threads(1)
    env = env_factory(scenario, num_agents=SCENARIOS[scenario].get("num_agents", 0), max_steps=25)()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults(scenario)
    cfg.batch_size, cfg.learning_starts, cfg.hidden_sizes, cfg.target_update_interval = 16, 32, (16, 16), 50
    cfg.distill_fraction = 0.5
    cfg.ppo_rollout_steps = 25  # on-policy learners: one update per episode
    learner = make_algo(algo, spec, cfg, seed=3)
    assert learner.name == algo
    assert learner.num_tasks == (1 if algo in {"madpg", "maq", "vdn", "qmix", "mappo", "eppo"} else spec.num_tasks)
    runner = EnvRunner(env, spec, learner, 25)
    losses: list[float] = []
    episodes = 14
    for e in range(episodes):
        learner.begin_episode(e)
        learner.set_progress(e / episodes)
        runner.run_episode(episode_seed(3, e), explore=True, train=True)
        losses += list(learner.last_metrics.values())
    assert learner.updates >= (episodes if ALGORITHMS[algo].on_policy else 250)
    assert losses and np.all(np.isfinite(losses))
    breakdown = learner.loss_breakdown()
    assert all(np.isfinite(v).all() for v in breakdown.values())
    assert np.isfinite(runner.run_episode(99, explore=False, train=False).holistic_return)


def test_tabular_maq_runs_on_treasure_hunt() -> None:
    env = env_factory("treasure_hunt")()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("treasure_hunt")
    cfg.tabular = True
    learner = make_algo("maq_tdec", spec, cfg, seed=0)
    runner = EnvRunner(env, spec, learner, 20)
    for e in range(20):
        runner.run_episode(e, explore=True, train=True)
    # Every transition is applied at the step that completes it (a_{t+1} known): all but one per episode.
    assert learner.updates == learner.env_steps - 20 and not learner._queue
    assert np.isfinite(learner.table).all() and len(learner.rows) > 20


def test_value_learners_discretise_continuous_worlds_to_nine_actions() -> None:
    env = env_factory("navigation", num_agents=3)()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("navigation")
    for algo in ("vdn_tdec", "qmix", "maq"):
        learner = make_algo(algo, spec, cfg, seed=0)
        assert learner.num_actions == 9
    assert make_algo("maq_tdec", spec, cfg, seed=0).num_joint == 9**3
    with pytest.raises(ValueError, match="continuous"):
        make_algo("madpg_tdec", spec_from_env(env_factory("treasure_hunt")(), seed=0), cfg, seed=0)
    with pytest.raises(KeyError, match="unknown algorithm"):
        make_algo("dqn", spec, cfg)


@pytest.mark.parametrize("mode", ["same", "combinations"])
def test_distillation_phase_one_agents_follow_their_episode_teacher(mode: str) -> None:
    """Phase 1 acts greedily on each agent's teacher of the episode: one teacher for all ("same"),
    or every combination of the agents' teachers in turn ("combinations")."""
    env = env_factory("treasure_hunt")()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("treasure_hunt")
    cfg.distill_teachers, cfg.epsilon_init, cfg.epsilon_final = mode, 0.0, 0.0
    learner = make_algo("distillation", spec, cfg, seed=0)
    obs = np.random.default_rng(0).random((spec.num_agents, spec.obs_dim), dtype=np.float32)
    with torch.no_grad():
        q = learner.sub_q(learner.online["q"], torch.from_numpy(obs).unsqueeze(1))[:, :, 0]  # [N, M, A]
    m, n = spec.num_tasks, spec.num_agents
    seen = set()
    for e in range(m**n):
        learner.begin_episode(e)
        teachers = tuple(learner._teachers.tolist())
        seen.add(teachers)
        expected = [int(q[i, k].argmax()) for i, k in enumerate(teachers)]
        assert learner.act(obs, explore=True).tolist() == expected
    assert seen == ({(k,) * n for k in range(m)} if mode == "same" else
                    {(a, b) for a in range(m) for b in range(m)})


def test_distillation_refuses_an_unknown_teacher_schedule_or_match() -> None:
    env = env_factory("treasure_hunt")()
    _, cfg = paper_defaults("treasure_hunt")
    cfg.distill_teachers = "random"
    with pytest.raises(ValueError, match="distill_teachers must be one of"):
        make_algo("distillation", spec_from_env(env, seed=0), cfg, seed=0)
    _, cfg = paper_defaults("treasure_hunt")
    cfg.distill_match = "median"
    with pytest.raises(ValueError, match="distill_match must be one of"):
        make_algo("distillation", spec_from_env(env, seed=0), cfg, seed=0)


@pytest.mark.parametrize("match", ["mean", "driver", "max"])
def test_distillation_student_matches_the_teachers_its_mode_names(match: str) -> None:
    """Phase-1 rows are labelled with the teachers that drove them (through the transition stager);
    "driver" keeps that memory in phase 2 and distils each row from its driver, "mean" keeps adding
    rows and distils every row from the mean KL to all teachers, "max" from the KL to the softmax of
    the teachers' elementwise maximum."""
    torch.set_num_threads(1)
    env = env_factory("treasure_hunt")()
    spec = spec_from_env(env, seed=0)
    _, cfg = paper_defaults("treasure_hunt")
    cfg.batch_size, cfg.learning_starts, cfg.distill_fraction, cfg.distill_match = 32, 32, 0.5, match
    learner = make_algo("distillation", spec, cfg, seed=1)
    runner = EnvRunner(env, spec, learner, 20)
    episodes, steps = 8, 20
    teachers = []
    for e in range(episodes):
        learner.begin_episode(e)
        learner.set_progress(e / episodes)
        teachers.append(learner._teachers.tolist())
        runner.run_episode(episode_seed(1, e), explore=True, train=True)
    phase_one_rows = episodes // 2 * steps
    for e in range(episodes // 2):
        assert learner.drivers[e * steps:(e + 1) * steps].tolist() == [teachers[e]] * steps
    assert len(learner.buffer) == (phase_one_rows if match == "driver" else episodes * steps)
    assert (learner.drivers[phase_one_rows:] == -1).all()
    resumed = make_algo("distillation", spec, cfg, seed=1)
    resumed.load_state_dict(learner.state_dict(include_replay=True))  # replay.pt carries the labels
    assert (resumed.drivers == learner.drivers).all() and len(resumed.buffer) == len(learner.buffer)

    batch = learner.buffer.sample(64)
    with torch.no_grad():
        loss, per_task = learner._loss(batch)
        obs = batch.obs.transpose(0, 1)
        teacher = torch.softmax(learner.sub_q(learner.online["q"], obs) / cfg.distill_temperature, -1)
        log_student = torch.log_softmax(learner.online["student"](obs), -1)
        kl = (teacher * (teacher.clamp_min(1e-12).log() - log_student.unsqueeze(1))).sum(-1)  # [N, M, B]
        q_max = learner.sub_q(learner.online["q"], obs).amax(1)  # [N, B, A]
        composed = torch.softmax(q_max / cfg.distill_temperature, -1)
        kl_max = (composed * (composed.clamp_min(1e-12).log() - log_student)).sum(-1)  # [N, B]
    if match == "mean":
        expected = kl.mean(1).mean(-1).sum()
    elif match == "max":
        expected = kl_max.mean(-1).sum()
        assert not torch.allclose(expected, kl.mean(1).mean(-1).sum(), rtol=1e-3)  # the modes differ here
    else:
        driver = torch.from_numpy(learner.drivers[batch.slots].T)  # [N, B]
        expected = kl.gather(1, driver.unsqueeze(1)).squeeze(1).mean(-1).sum()
    assert torch.allclose(loss, expected, rtol=1e-5)
    assert per_task.shape == (spec.num_tasks,)
