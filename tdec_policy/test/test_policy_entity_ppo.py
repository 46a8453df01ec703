"""EPPO(-TDec): one policy and one set of values for teams of any size (issue 40).

Properties, not learning outcomes: the deployed forward gives the same bits under other CPUs' kernels and
agrees with torch's; entities are read in any order and padding changes nothing; the TDec critic has one
value per target for any number of targets; a mixed-team rollout updates once with every team; a model
saved at one size loads, evaluates and deploys at another; bad settings are refused in one line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tdec_policy.cli import main
from tdec_policy.core.algos import EntityPPO, make_algo
from tdec_policy.core.config import AlgoConfig, apply_overrides, paper_defaults
from tdec_policy.core.entity_nets import (
    EntityActor,
    EntityCritic,
    EntityLayout,
    EntityPolicy,
    entity_inputs,
    exp_fixed_order,
    load_team_actor,
    policy_arrays,
    policy_mean_numpy,
    sum_fixed_order,
)
from tdec_policy.core.rollout import MixedRunner
from tdec_policy.core.spec import spec_from_env
from tdec_policy.core.train import build_run, load_run, train
from tdec_sim.core.scenarios import make_env

SMALL = {"eppo_width": "8", "eppo_heads": "2", "eppo_key_dim": "4", "ppo_hidden_sizes": "16,16",
         "ppo_rollout_steps": "60", "ppo_epochs": "2", "ppo_minibatches": "2"}


def _team(n: int) -> dict:
    return {"num_agents": n, "half_extent": round(math.sqrt(n / 3), 4)}


def _observations(scenario: str, n: int, steps: int = 4, seed: int = 3) -> tuple[np.ndarray, list]:
    """A few steps of real observations [steps * N, D] of a world of N robots, and its layout."""
    env = make_env(scenario, **(_team(n) if scenario != "obstacles" else {"num_agents": n}))
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = [np.stack(list(obs.values()))]
    for _ in range(steps - 1):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
        rows.append(np.stack(list(obs.values())))
    return np.concatenate(rows).astype(np.float32), env.observation_layout()


def _policy(kind: tuple[int, int, int], seed: int = 0, form: str = "choice") -> EntityPolicy:
    torch.manual_seed(seed)
    return EntityPolicy(kind, 2, 16, (32, 32), 2, 8, form).eval()


def test_fixed_order_exp_is_within_two_ulp_of_exp_and_sum_is_a_sum() -> None:
    x = np.linspace(-80.0, 10.0, 300_001, dtype=np.float32)
    y = exp_fixed_order(x)
    exact = np.exp(x.astype(np.float64))
    assert y.dtype == np.float32 and np.all(y > 0)
    assert np.all(np.abs(y - exact) <= 2 * np.spacing(exact.astype(np.float32)))
    assert exp_fixed_order(np.zeros(1))[0] == 1.0 and exp_fixed_order(np.float32([-1e4]))[0] == exp_fixed_order(
        np.float32([-80.0]))[0]
    v = np.random.default_rng(0).standard_normal((3, 7, 5)).astype(np.float32)
    np.testing.assert_allclose(sum_fixed_order(v, 1), v.astype(np.float64).sum(1), rtol=1e-5, atol=1e-6)
    assert sum_fixed_order(np.zeros((2, 0, 3), np.float32), 1).shape == (2, 3)


@pytest.mark.parametrize("form", ["choice", "pool", "pick"])
@pytest.mark.parametrize("scenario,n", [("navigation", 2), ("navigation", 5), ("navigation", 12),
                                        ("dynamic_targets", 4), ("obstacles", 8)])
def test_the_fixed_order_forward_is_the_torch_policy_to_float32_rounding(scenario: str, n: int, form: str) -> None:
    obs, layout = _observations(scenario, n)
    view = EntityLayout.from_layout(layout)
    policy = _policy(view.kind(), form=form)
    x = entity_inputs(view, obs)
    with torch.no_grad():
        expected = policy(x.torch()).numpy()
    fixed = policy_mean_numpy(policy_arrays(policy), x, 2, 8)
    fast = policy_mean_numpy(policy_arrays(policy), x, 2, 8, fast=True)
    np.testing.assert_allclose(fixed, expected, atol=1e-5)
    np.testing.assert_allclose(fast, expected, atol=1e-5)


# Weights from numpy's generator, not torch's (torch's uniform_ moves under another ATen capability).
ACT_ELSEWHERE = """
import sys, math, numpy as np, torch
from tdec_policy.core.entity_nets import EntityActor, EntityLayout, EntityPolicy, actor_config
from tdec_sim.core.scenarios import make_env
env = make_env("navigation", num_agents=8, half_extent=round(math.sqrt(8 / 3), 4))
obs, _ = env.reset(seed=11)
layout = env.observation_layout()
view = EntityLayout.from_layout(layout)
rng = np.random.default_rng(7)
policy = EntityPolicy(view.kind(), 2, 16, (32, 32), 2, 8)
state = {f"policy.{k}": torch.from_numpy(rng.uniform(-0.4, 0.4, tuple(v.shape)).astype(np.float32))
         for k, v in policy.state_dict().items()}
state |= {"entity_actor": actor_config(view.kind(), 2, 16, (32, 32), 2, 8, False), "entity_layout": view.as_tensor()}
x = np.stack(list(obs.values())).astype(np.float32)
x = np.concatenate([x, x * 1.7, x * 0.3])  # larger and smaller offsets too
sys.stdout.write(EntityActor(state).act(x).tobytes().hex())
"""


def _act_under(kernels: dict[str, str]) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}
    return subprocess.run([sys.executable, "-c", ACT_ELSEWHERE], capture_output=True, text=True, check=True,
                          env={**env, **kernels}).stdout


@pytest.fixture(scope="module")
def default_kernels_actions() -> str:
    return _act_under({})


@pytest.mark.cross_cpu
@pytest.mark.parametrize("kernels", [{"OPENBLAS_CORETYPE": "Prescott"}, {"OPENBLAS_CORETYPE": "Haswell"},
                                     {"OPENBLAS_CORETYPE": "Zen"}, {"NPY_DISABLE_CPU_FEATURES": "X86_V3"}],
                         ids=lambda k: next(iter(k.values())))
def test_the_deployed_entity_actor_gives_the_same_bits_under_another_cpus_kernels(
        kernels: dict[str, str], default_kernels_actions: str) -> None:
    """Its softmax, sums, products and tanh never reach BLAS, np.exp or np.tanh (which move under these)."""
    if "NPY_DISABLE_CPU_FEATURES" in kernels and not np._core._multiarray_umath.__cpu_features__.get("AVX2"):
        pytest.skip("this CPU has no X86_V3 loops to disable")
    if kernels.get("OPENBLAS_CORETYPE") in ("Haswell", "Zen") and " avx2" not in Path("/proc/cpuinfo").read_text():
        pytest.skip("this CPU cannot run AVX2 kernels")
    assert len(default_kernels_actions) == 8 * 3 * 2 * 4 * 2 and _act_under(kernels) == default_kernels_actions


def test_targets_and_peers_in_any_order_give_the_same_action() -> None:
    obs, layout = _observations("dynamic_targets", 5)
    view = EntityLayout.from_layout(layout)
    w = policy_arrays(_policy(view.kind()))
    t0, m = view.targets
    v0, (p0, p) = view.target_velocities, view.peers
    perm_t, perm_p = np.random.default_rng(1).permutation(m), np.random.default_rng(2).permutation(p)
    shuffled = obs.copy()
    for start, count, perm in ((t0, m, perm_t), (v0, m, perm_t), (p0, p, perm_p)):
        pairs = obs[:, start:start + 2 * count].reshape(-1, count, 2)
        shuffled[:, start:start + 2 * count] = pairs[:, perm].reshape(-1, 2 * count)
    a = policy_mean_numpy(w, entity_inputs(view, obs), 2, 8)
    b = policy_mean_numpy(w, entity_inputs(view, shuffled), 2, 8)
    np.testing.assert_allclose(a, b, atol=2e-6)  # the sums' order moves, so the last bits may


def test_padded_masked_records_change_nothing() -> None:
    """A layout with masks (the obstacles world's padded nearest-k records): padding is not an entity."""
    obs, layout = _observations("navigation", 3)
    view = EntityLayout.from_layout(layout)
    pad = 2
    masked = [("own_velocity", 2), ("target_relative_positions", 2 * (3 + pad)), ("target_mask", 3 + pad),
              ("other_robot_relative_positions", 2 * (2 + pad)), ("peer_mask", 2 + pad)]
    t0, p0 = view.targets[0], view.peers[0]
    rows = len(obs)
    garbage = np.random.default_rng(0).normal(size=(rows, 2 * pad)).astype(np.float32) * 5
    x = np.concatenate([obs[:, 2:4], obs[:, t0:t0 + 6], garbage, np.ones((rows, 3)), np.zeros((rows, pad)),
                        obs[:, p0:p0 + 4], garbage, np.ones((rows, 2)), np.zeros((rows, pad))], axis=1)
    padded = EntityLayout.from_layout(masked)
    assert padded.kind() == view.kind()
    w = policy_arrays(_policy(view.kind()))
    np.testing.assert_allclose(policy_mean_numpy(w, entity_inputs(padded, x), 2, 8),
                               policy_mean_numpy(w, entity_inputs(view, obs), 2, 8), atol=2e-6)


def test_relation_features_count_the_peers_nearer_to_each_target() -> None:
    layout = [("own_position", 2), ("own_velocity", 2), ("target_relative_positions", 4),
              ("other_robot_relative_positions", 4)]
    # me at 0; targets at (1, 0) and (0, 2); peers at (1.2, 0) and (3, 3)
    obs = np.float32([[0, 0, 0, 0, 1, 0, 0, 2, 1.2, 0, 3, 3]])
    x = entity_inputs(EntityLayout.from_layout(layout), obs)
    np.testing.assert_allclose(x.targets[0, :, 2], [1.0, 2.0])  # my distance
    np.testing.assert_allclose(x.targets[0, :, 3], [0.2, math.hypot(1.2, 2)], rtol=1e-6)  # the nearest peer's
    np.testing.assert_array_equal(x.targets[0, :, 4], [1, 0])  # peers nearer than me
    np.testing.assert_allclose(x.peers[0, :, 3], [0.2, math.hypot(3, 1)], rtol=1e-6)  # each peer's nearest target


@pytest.mark.parametrize("m", [1, 3, 8])
def test_the_tdec_critic_values_each_target_with_one_shared_head_for_any_number(m: int) -> None:
    obs, layout = _observations("navigation", m)
    view = EntityLayout.from_layout(layout)
    torch.manual_seed(0)
    tdec = EntityCritic(view.kind(), 8, (16, 16), 2, 4, per_target=True, others=0)
    twin = EntityCritic(view.kind(), 8, (16, 16), 2, 4, per_target=False, others=1)
    x = entity_inputs(view, obs).torch()
    assert tdec(x).shape == (len(obs), m) and twin(x).shape == (len(obs), 1)
    if m > 1:  # the values follow their targets: swap two targets, their values swap
        swapped = obs.copy()
        t0 = view.targets[0]
        swapped[:, t0:t0 + 4] = obs[:, [t0 + 2, t0 + 3, t0, t0 + 1]]
        v, w = tdec(x).detach(), tdec(entity_inputs(view, swapped).torch()).detach()
        torch.testing.assert_close(w[:, [1, 0, *range(2, m)]], v, atol=2e-6, rtol=0)


def _mixed_run(tmp_path: Path, algo: str = "eppo_tdec", sizes: tuple[int, ...] = (2, 3), episodes: int = 6,
               **extra: str):
    overrides = {**SMALL, "env_mix": json.dumps([_team(n) for n in sizes]), "max_steps": "10", "eval_interval": "3",
                 "eval_episodes": "2", **extra}
    train_cfg, algo_cfg = apply_overrides(*paper_defaults("navigation"), overrides)
    train_cfg.algo, train_cfg.episodes, train_cfg.progress, train_cfg.tensorboard = algo, episodes, False, False
    return train_cfg, algo_cfg


def test_a_mixed_team_rollout_updates_once_with_every_team_and_sums_task_kinds(tmp_path: Path) -> None:
    train_cfg, algo_cfg = _mixed_run(tmp_path)
    run = build_run(train_cfg, algo_cfg)
    assert isinstance(run.runner, MixedRunner) and run.runner.task_names == ("target",)
    learner = run.learner
    assert isinstance(learner, EntityPPO)
    seen = []
    original = learner.update

    def update() -> dict:
        seen.append(sorted(learner._groups))
        return original()

    learner.update = update  # type: ignore[method-assign]
    seeds = range(10, 16)  # 6 episodes of 10 steps: the rollout of 60 steps ends with the last
    sizes = [run.runner.runner_for(s).spec.num_agents for s in seeds]
    results = [run.runner.run_episode(s, explore=True, train=True) for s in seeds]
    assert sizes == [2, 3] * 3 and all(len(r.task_returns) == 1 for r in results)
    assert seen and seen[0] == [(2, 10), (3, 14)]  # (robots, observation size): both teams in one update
    assert learner.updates == 1 and learner._stored == 0


def test_a_resumed_mixed_run_continues_as_one_run(tmp_path: Path) -> None:
    train_cfg, algo_cfg = _mixed_run(tmp_path)
    train(train_cfg, algo_cfg, tmp_path / "once")
    train(train_cfg, algo_cfg, tmp_path / "twice", stop_after=3)  # stops with half a rollout stored
    train(train_cfg, algo_cfg, tmp_path / "twice", resume=True)
    rows = [(tmp_path / d / "eval.csv").read_text().splitlines() for d in ("once", "twice")]
    assert [r.split(",")[:2] + r.split(",")[3:] for r in rows[0]] == [r.split(",")[:2] + r.split(",")[3:]
                                                                      for r in rows[1]]


def test_one_model_loads_evaluates_and_deploys_at_another_team_size(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    train_cfg, algo_cfg = _mixed_run(tmp_path)
    train(train_cfg, algo_cfg, tmp_path / "run")
    best = tmp_path / "run" / "best.pt"
    assert best.stat().st_size < 200_000  # an acting-only published model
    assert main(["eval", str(best), "--episodes", "2", "--env-kwargs", json.dumps(_team(5))]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["task_names"] == [f"target{k}" for k in range(1, 6)] and len(result["task_returns"]) == 5
    run, _ = load_run(best, overrides=None)
    env = make_env("navigation", **_team(5))
    actor = load_team_actor(best, env.observation_layout())
    same = load_team_actor(best, num_agents=5, env_kwargs={"half_extent": _team(5)["half_extent"]})
    obs, _ = env.reset(seed=4)
    x = np.stack(list(obs.values()))
    learner = run.learner
    learner.bind_team(spec_from_env(make_env("navigation", **_team(5))))
    np.testing.assert_array_equal(actor.act(x), learner.act(x, explore=False))
    np.testing.assert_array_equal(same.act(x[2]), actor.act(x)[2])
    assert actor.obs_dim == x.shape[1] and isinstance(actor.for_layout(_observations("navigation", 2)[1]),
                                                        EntityActor)
    from tdec_policy.core.render import trace_episode

    trace = trace_episode(best, seed=7, env_kwargs=_team(4))  # tdec render's episode, in a team of 4
    assert trace.snapshots[0].robot_positions.shape == (4, 2) and len(trace.task_names) == 4
    from tdec_policy.core.nets import load_actor

    with pytest.raises(ValueError, match="load_team_actor"):  # the plain loader says which one to use
        load_actor(best, 1)
    assert load_team_actor(best).obs_dim == spec_from_env(make_env("navigation", **_team(2))).obs_dim  # as saved


def test_the_holistic_twin_has_one_value_and_trains_on_a_mix(tmp_path: Path) -> None:
    train_cfg, algo_cfg = _mixed_run(tmp_path, algo="eppo", episodes=3)
    out = train(train_cfg, algo_cfg, tmp_path / "twin")
    run, _ = load_run(tmp_path / "twin" / "checkpoint.pt")
    assert out["episode"] == 3 and run.learner.critic.others == 1 and not run.learner.critic.per_target


@pytest.mark.parametrize("setting,named", [("eppo_width=9", "eppo_width"), ("eppo_key_dim=0", "eppo_key_dim"),
                                           ("env_mix=[1]", "env_mix")])
def test_a_bad_setting_exits_2_with_one_line(setting: str, named: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "eppo_tdec", "--episodes", "1", "--out", str(tmp_path), "--set", setting])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2 and len(err.splitlines()) == 1 and named in err, err


def test_a_mix_of_teams_needs_a_learner_for_any_team_and_a_world_with_targets(tmp_path: Path) -> None:
    train_cfg, algo_cfg = _mixed_run(tmp_path, algo="mappo_tdec")
    with pytest.raises(ValueError, match="eppo"):
        build_run(train_cfg, algo_cfg)
    spec = dataclasses.replace(spec_from_env(make_env("navigation")), obs_layout=(("own_velocity", 2), ("cells", 12)))
    with pytest.raises(ValueError, match="unknown blocks"):
        make_algo("eppo_tdec", spec, AlgoConfig())
    spec = dataclasses.replace(spec, obs_layout=(("own_velocity", 2), ("own_position", 12)))
    with pytest.raises(ValueError, match="neither target_relative_positions nor nearest_targets"):
        make_algo("eppo", spec, AlgoConfig())


def test_on_the_obstacles_world_tdec_needs_every_targets_record_and_the_policy_never_reads_them(tmp_path: Path) -> None:
    plain = spec_from_env(make_env("obstacles", num_agents=2))
    with pytest.raises(ValueError, match="critic_records"):
        make_algo("eppo_tdec", plain, AlgoConfig())
    make_algo("eppo", plain, AlgoConfig())  # the twin's one value needs no matching
    env = make_env("obstacles", num_agents=3, critic_records=True)
    learner = make_algo("eppo_tdec", spec_from_env(env), AlgoConfig(eppo_width=8, ppo_hidden_sizes=(16, 16)))
    assert learner.critic_view.targets[1] == 3 and learner.view.targets[1] == 4  # every target; the nearest 4
    obs, _ = env.reset(seed=1)
    x = np.stack(list(obs.values()))
    scrambled = x.copy()
    scrambled[:, -21:] = np.random.default_rng(0).normal(size=(3, 21))  # the values' block only
    acted = learner.act(x, explore=False)
    np.testing.assert_array_equal(acted, learner.act(scrambled, explore=False))
    learner.bind_team(spec_from_env(make_env("obstacles", num_agents=3)))  # an evaluation world without the block
    np.testing.assert_array_equal(learner.act(x[:, :-21], explore=False), acted)


def test_the_choice_policy_is_a_mixture_whose_mode_it_acts_with_and_whose_density_ppo_uses() -> None:
    obs, layout = _observations("navigation", 3)
    view = EntityLayout.from_layout(layout)
    policy = _policy(view.kind())
    x = entity_inputs(view, obs).torch()
    log_std = torch.tensor([-0.7, -0.4])
    act = torch.from_numpy(np.random.default_rng(0).uniform(-1, 1, (len(obs), 2)).astype(np.float32))
    with torch.no_grad():
        log_weights, means = policy.components(x)
        assert log_weights.shape == (len(obs), 4) and means.shape == (len(obs), 4, 2)  # 3 targets and none
        density = sum(log_weights[:, k].exp() * torch.distributions.Normal(means[:, k], log_std.exp()).log_prob(
            act).sum(-1).exp() for k in range(4))
        torch.testing.assert_close(policy.log_prob(x, act, log_std), density.log(), rtol=1e-5, atol=1e-6)
        mode = means[torch.arange(len(obs)), log_weights.argmax(-1)]
        torch.testing.assert_close(policy(x), mode)
    drawn = [policy_mean_numpy(policy_arrays(policy), entity_inputs(view, obs[:1]), 2, 8, fast=True,
                               rng=np.random.default_rng(s)) for s in range(300)]  # sampled components' means
    picks = [int(np.argmin(np.abs(means[0].numpy() - d[0]).sum(-1))) for d in drawn]
    np.testing.assert_allclose(np.bincount(picks, minlength=4) / 300, log_weights[0].exp().numpy(), atol=0.09)
