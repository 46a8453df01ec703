"""MAPPO(-TDec): the update equals its readable reference, the exported actors are the policy's mean,
rollouts stay on-policy, a short run learns, and bad settings are refused in one line.

The reference comparison runs K consecutive updates on the same rollouts: one update shows little
(Adam's first step is lr * sign(g)), several must agree in networks, optimiser moments and the
running normalisers.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from tdec_policy.cli import main
from tdec_policy.core.algos import MAPPO, make_algo
from tdec_policy.core.config import AlgoConfig, paper_defaults
from tdec_policy.core.nets import HoldTerm, actor_from_state_dict
from tdec_policy.core.reference import steer_policy
from tdec_policy.core.rollout import evaluate
from tdec_policy.core.spec import EnvSpec
from tdec_policy.core.steering import STEER_KD, STEER_KP, assignment, observation_fields, steer_to
from tdec_policy.core.train import build_run, train
from tdec_sim.core.scenarios import make_env
from tdec_sim.core.scenarios.navigation import navigation_observations

N, M, ROLLOUT, EPISODE = 3, 2, 40, 10
# B's layout for N robots and M targets, so that the policy's egocentric order (the default) is exercised
LAYOUT = (("own_position", 2), ("own_velocity", 2), ("target_relative_positions", 2 * M),
          ("other_robot_relative_positions", 2 * (N - 1)))
D = sum(size for _, size in LAYOUT)
K = 3  # consecutive updates compared


def _spec() -> EnvSpec:
    return EnvSpec(agents=tuple(f"robot{i + 1}" for i in range(N)), obs_dim=D, num_tasks=M,
                   task_names=tuple(f"t{k}" for k in range(M)), continuous=True, act_dim=2, num_actions=0,
                   act_low=(-1.0, -1.0), act_high=(1.0, 1.0), obs_layout=LAYOUT)


def _learner(algo: str = "mappo_tdec", **overrides: object) -> MAPPO:
    torch.set_num_threads(1)
    cfg = AlgoConfig(ppo_rollout_steps=ROLLOUT, ppo_hidden_sizes=(8, 8), ppo_epochs=2, ppo_minibatches=3,
                     ppo_entropy=0.01, gamma=0.9, **overrides)  # type: ignore[arg-type]
    learner = make_algo(algo, _spec(), cfg, seed=0)
    assert isinstance(learner, MAPPO)
    return learner


def _feed_rollout(learner: MAPPO, seed: int) -> None:
    """ROLLOUT random transitions in episodes of EPISODE steps (cut by the time limit), one termination."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(N, D))
    for t in range(ROLLOUT):
        act = learner.act(obs, explore=True)
        next_obs = rng.normal(size=(N, D))
        terminated = np.full(N, float(t == 15), np.float32)
        if (t + 1) % EPISODE == 0 and not terminated.all():
            _, terminated = learner.cut_transition(next_obs, terminated)
        learner.add_transition(obs, act, rng.normal(size=(N, M)), next_obs, act, terminated)
        obs = next_obs


def _assert_same_state(a: MAPPO, b: MAPPO) -> None:
    sa, sb = a.state_dict()["modules"], b.state_dict()["modules"]
    for net in ("actor", "critic"):
        for key in sa[net]:
            torch.testing.assert_close(sa[net][key], sb[net][key], rtol=1e-5, atol=1e-6, msg=f"{net} {key}")
    torch.testing.assert_close(sa["log_std"], sb["log_std"], rtol=1e-5, atol=1e-6)
    assert sa["opt"]["steps"] == sb["opt"]["steps"]
    torch.testing.assert_close(sa["opt"]["exp_avg"], sb["opt"]["exp_avg"], rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(sa["opt"]["exp_avg_sq"], sb["opt"]["exp_avg_sq"], rtol=1e-4, atol=1e-9)
    for norm in ("obs_norm", "actor_norm", "value_norm"):
        torch.testing.assert_close(sa[norm]["mean"], sb[norm]["mean"], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(sa[norm]["var"], sb[norm]["var"], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(("algo", "central", "hold", "aim"), [
    ("mappo_tdec", False, 0.0, "nearest"), ("mappo_tdec", True, 0.0, "nearest"), ("mappo", False, 0.0, "nearest"),
    ("mappo", True, 0.0, "nearest"), ("mappo_tdec", False, 1.0, "nearest"), ("mappo_tdec", False, 1.0, "assigned")])
def test_fused_update_equals_the_reference_over_consecutive_updates(algo: str, central: bool, hold: float,
                                                                    aim: str) -> None:
    """``hold`` 1.0: a residual policy, whose hold term acts on about a third of these random observations."""
    settings = {"ppo_central_value": central, "ppo_hold_radius": hold, "ppo_hold_target": aim}
    fused, reference = _learner(algo, **settings), _learner(algo, update_impl="reference", **settings)
    for k in range(K):
        _feed_rollout(fused, k)
        _feed_rollout(reference, k)
        got, want = fused.update(), reference.update()
        assert got == pytest.approx(want, rel=1e-4, abs=1e-6)
    assert fused.updates == 0 and fused.state_dict()["modules"]["opt"]["steps"] == K * 2 * 3
    for key, value in fused.loss_breakdown().items():
        np.testing.assert_allclose(value, reference.loss_breakdown()[key], rtol=1e-4, atol=1e-6)
    _assert_same_state(fused, reference)


def test_tdec_form_has_one_value_head_per_task_and_the_twin_one() -> None:
    assert _learner("mappo_tdec").critic[-1].out_features == M
    assert _learner("mappo").critic[-1].out_features == 1


def test_exported_actor_is_the_deterministic_policy_with_normaliser_and_id_folded_in() -> None:
    learner = _learner()
    for k in range(2):  # the observation statistics move away from (0, 1)
        _feed_rollout(learner, k)
        learner.update()
    assert np.abs(learner.obs_norm.mean).max() > 0.01
    obs = np.random.default_rng(7).normal(size=(N, D)).astype(np.float32)
    x, _ = learner._inputs(torch.from_numpy(obs)[None])
    with torch.no_grad():
        mean = torch.tanh(learner.actor(x[0])).numpy()
    np.testing.assert_allclose(learner.act(obs, explore=False), mean, rtol=1e-4, atol=1e-5)
    for i, state in enumerate(learner.export_actors()):
        np.testing.assert_allclose(actor_from_state_dict(state).act(obs[i]), mean[i], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(("aim", "radius"), [("nearest", 0.3), ("assigned", 0.3), ("assigned", 100.0)])
def test_the_hold_term_is_the_reference_steering_law_towards_its_target_within_its_radius(aim: str,
                                                                                       radius: float) -> None:
    """C's observations along two random episodes, against a per-robot loop over ``tdec reference``'s own law
    towards the nearest target, or the robot's target in the reference's assignment (Hungarian method); at a
    radius beyond the arena the assigned hold is the assign-and-steer controller itself."""
    env = make_env("dynamic_targets")
    layout = env.observation_layout()
    hold = HoldTerm.from_layout(layout, radius, STEER_KP, STEER_KD, assigned=aim == "assigned")
    controller = steer_policy(layout)
    rng = np.random.default_rng(2)
    held = free = not_nearest = 0
    for seed in (11, 12):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            batch = np.stack([obs[a] for a in env.possible_agents]).astype(np.float32)
            got = hold(batch)
            for i, robot_obs in enumerate(batch):
                f = observation_fields(layout, robot_obs.astype(np.float64))
                distances = np.linalg.norm(f["target_relative_positions"], axis=-1)
                k = int(distances.argmin() if aim == "nearest" else assignment(i, robot_obs.astype(np.float64),
                                                                                  layout)[i])
                within = distances[k] < radius
                held, free, not_nearest = held + within, free + (not within), not_nearest + (k != distances.argmin())
                np.testing.assert_allclose(got[i], steer_to(f, k) if within else np.zeros(2), rtol=1e-5, atol=1e-6)
                if radius > 10:
                    np.testing.assert_allclose(got[i], controller(i, robot_obs, rng), rtol=1e-5, atol=1e-6)
            obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
    assert held > 0 and (free > 0 or radius > 10)  # the comparison covered held and free robots
    assert (not_nearest > 0) == (aim == "assigned")  # and assigned targets that are not the nearest


def test_an_assigned_hold_leaves_the_robot_without_a_target_free_and_refuses_too_many_assignments() -> None:
    """3 robots and 2 targets (this file's layout): the robot the assignment leaves out is not held."""
    hold = HoldTerm.from_layout(LAYOUT, 10.0, STEER_KP, STEER_KD, assigned=True)
    obs = np.zeros((2, D), np.float32)
    # targets 1 m and 2 m ahead; robot A has two peers sitting on them, robot B one peer on the far target
    obs[:, 4:8] = [1.0, 0.0, 2.0, 0.0]
    obs[0, 8:12] = [1.0, 0.0, 2.0, 0.0]
    obs[1, 8:12] = [2.0, 0.0, -5.0, 0.0]
    _, within = hold.parts(obs)
    assert within.tolist() == [False, True]
    np.testing.assert_allclose(hold(obs), [[0.0, 0.0], [1.0, 0.0]])  # B takes the near target, clipped kp * 1 m
    big = [("own_velocity", 2), ("target_relative_positions", 16), ("other_robot_relative_positions", 14)]
    with pytest.raises(ValueError, match="40320, over 5040; hold the nearest target instead"):
        HoldTerm.from_layout(big, 0.15, STEER_KP, STEER_KD, assigned=True)
    with pytest.raises(ValueError, match="ppo_hold_target must be one of"):
        _learner(ppo_hold_radius=0.15, ppo_hold_target="closest")


def test_a_residual_policy_acts_and_exports_the_learned_mean_plus_the_hold_clipped() -> None:
    learner = _learner(ppo_hold_radius=1.0)
    _feed_rollout(learner, 0)
    learner.update()
    obs = np.random.default_rng(7).normal(size=(N, D)).astype(np.float32)
    x, _ = learner._inputs(torch.from_numpy(obs)[None])
    with torch.no_grad():
        learned = torch.tanh(learner.actor(x[0])).numpy()
    base = learner.hold(obs)
    assert np.abs(base).sum(-1).min() == 0 and np.abs(base).sum(-1).max() > 0  # held and free robots
    want = np.clip(learned + base, -1.0, 1.0)
    np.testing.assert_allclose(learner.act(obs, explore=False), want, rtol=1e-4, atol=1e-5)
    for i, state in enumerate(learner.export_actors()):
        actor = actor_from_state_dict(state)
        np.testing.assert_allclose(actor.act(obs[i]), want[i], rtol=1e-4, atol=1e-5)
        with torch.no_grad():
            np.testing.assert_allclose(actor(torch.from_numpy(obs[i])).numpy(), want[i], rtol=1e-4, atol=1e-5)


def test_a_hold_needs_targets_and_an_own_velocity_and_says_how_to_turn_it_off(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    command = ["train", "--env", "policy_tiny_env:make", "--algo", "mappo_tdec", "--episodes", "2",
               "--set", "ppo_sort_inputs=false", "--set", "ppo_hold_radius=0.15", "--out", str(tmp_path)]
    assert main(command) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ppo_hold_radius=0" in err, err
    with pytest.raises(ValueError, match="ppo_hold_radius must be >= 0"):
        _learner(ppo_hold_radius=-0.1)


def test_update_waits_for_a_full_rollout_and_its_episode_end_then_drops_the_rollout() -> None:
    learner = _learner()
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(N, D))
    for t in range(ROLLOUT + 5):  # one episode longer than the rollout
        act = learner.act(obs, explore=True)
        terminated = np.zeros(N, np.float32)
        if t == ROLLOUT + 4:
            _, terminated = learner.cut_transition(obs, terminated)
        learner.add_transition(obs, act, rng.normal(size=(N, M)), obs, act, terminated)
        assert learner.train_step() == {} or t == ROLLOUT + 4
    assert learner.updates == 1 and len(learner.buffer) == 0 and learner.env_steps == ROLLOUT + 5


def test_checkpoint_restores_the_policy_normalisers_and_the_unfinished_rollout() -> None:
    learner = _learner()
    _feed_rollout(learner, 0)
    learner.update()
    for t in range(7):
        learner.add_transition(np.full((N, D), t), np.zeros((N, 2)), np.ones((N, M)), np.zeros((N, D)),
                               np.zeros((N, 2)), np.zeros(N))
    copy = _learner()
    copy.load_state_dict(learner.state_dict(include_replay=True))
    obs = np.ones((N, D), np.float32)
    np.testing.assert_array_equal(copy.act(obs, explore=False), learner.act(obs, explore=False))
    assert len(copy.buffer) == 7
    _feed_rollout(learner, 1)
    _feed_rollout(copy, 1)
    assert copy.update() == learner.update()


@pytest.mark.cross_cpu
def test_a_short_run_improves_on_the_untrained_policy_on_two_robot_navigation(tmp_path: Path) -> None:
    """200 episodes (20 updates) on 3 seeds; measured: +10.6 to +17.0 % of the untrained return (mean +14 %)."""
    gains = []
    for seed in (1, 2, 3):
        t, a = paper_defaults("navigation")
        t.algo, t.num_agents, t.episodes, t.seed = "mappo_tdec", 2, 200, seed
        t.eval_interval, t.eval_episodes, t.progress, t.tensorboard = 0, 20, False, False
        a.ppo_rollout_steps = 500
        untrained = evaluate(build_run(t, a).eval_runner, 20)["mean_return"]  # same seeds, same initial networks
        trained = train(t, a, tmp_path / f"seed_{seed}")["mean_return"]
        gains.append((trained - untrained) / abs(untrained))
    assert min(gains) > 0.05 and np.mean(gains) > 0.08, gains


@pytest.mark.parametrize(("setting", "named"), [("ppo_clip=1.5", "ppo_clip"), ("ppo_rollout_steps=0",
                                                 "ppo_rollout_steps"), ("update_impl=fast", "update_impl"),
                                                ("lr_actor=0.1", "lr_actor"),
                                                ("train_env_kwargs=[1]", "train_env_kwargs"),
                                                ("env_kwargs={bad", "env_kwargs")])
def test_a_bad_setting_exits_2_with_one_line(setting: str, named: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "mappo_tdec", "--episodes", "1", "--out", str(tmp_path), "--set", setting])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2 and len(err.splitlines()) == 1 and named in err, err
    assert not (tmp_path / "checkpoint.pt").exists()


def test_reproduce_refuses_a_bad_setting_with_exit_2_in_one_line(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sweep"
    assert main(["reproduce", "--sim", "B", "--algos", "mappo_tdec", "--runs", "1", "--budget", "0.005",
                 "--workers", "0", "--out", str(out), "--set", "train_env_kwargs=[1]"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "train_env_kwargs must be a JSON object" in err, err
    assert not out.exists()


def test_the_egocentric_policy_needs_a_layout_with_targets_and_says_how_to_turn_it_off() -> None:
    spec = dataclasses.replace(_spec(), obs_layout=())
    with pytest.raises(ValueError, match="ppo_sort_inputs=false"):
        make_algo("mappo_tdec", spec, AlgoConfig(), seed=0)
    assert make_algo("mappo_tdec", spec, AlgoConfig(ppo_sort_inputs=False), seed=0).order is None


def test_a_user_world_without_targets_exits_2_in_one_line_and_trains_with_the_order_off(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    command = ["train", "--env", "policy_tiny_env:make", "--algo", "mappo_tdec", "--episodes", "2",
               "--set", "ppo_rollout_steps=20"]
    assert main([*command, "--out", str(tmp_path / "refused")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ppo_sort_inputs=false" in err, err
    assert main([*command, "--set", "ppo_sort_inputs=false", "--out", str(tmp_path / "plain")]) == 0


def test_a_reordered_world_gets_the_same_actions_from_the_egocentric_policy() -> None:
    """Reversing the world's target list and swapping robots 2 and 3 changes no robot's input (ids off: an id
    would tell the swapped robots apart)."""
    learner = _learner(ppo_agent_id=False)
    _feed_rollout(learner, 0)
    learner.update()
    rng = np.random.default_rng(3)
    robots, targets = rng.uniform(-1, 1, (N, 2)), rng.uniform(-1, 1, (M, 2))
    velocities = rng.normal(size=(N, 2))

    def observe(robot_pos: np.ndarray, target_pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return navigation_observations(robot_pos, vel, target_pos)

    obs = observe(robots, targets, velocities)
    swapped = observe(robots[[0, 2, 1]], targets[::-1], velocities[[0, 2, 1]])
    got, want = learner.act(swapped, explore=False), learner.act(obs, explore=False)
    np.testing.assert_array_equal(got, want[[0, 2, 1]])
    unsorted = _learner(ppo_sort_inputs=False, ppo_agent_id=False)
    assert not np.array_equal(unsorted.act(swapped, explore=False)[0], unsorted.act(obs, explore=False)[0])


def test_log_prob_is_the_density_of_the_gaussian_the_agents_sample_from() -> None:
    """The ROS trainer compares it with the agents' Action.log_prob: Normal(policy mean, std), summed over dims."""
    learner = _learner()
    _feed_rollout(learner, seed=3)
    learner.update()  # normalisers and weights away from their initial values
    obs = np.random.default_rng(4).normal(size=(N, D)).astype(np.float32)
    act = learner.act(obs, explore=True)
    mean = torch.from_numpy(learner.act(obs, explore=False)).double()
    expected = torch.distributions.Normal(mean, torch.from_numpy(learner.std).double()).log_prob(
        torch.from_numpy(act).double()).sum(-1)
    np.testing.assert_allclose(learner.log_prob(obs, act), expected.numpy(), rtol=1e-6, atol=1e-6)


def test_a_gap_in_the_rollout_stops_gae_there() -> None:
    """The ROS trainer's dropped transitions leave a gap: the transition before it bootstraps from its own V(s')."""
    learner = _learner()
    rng = np.random.default_rng(5)
    for t in range(6):
        obs, act = rng.normal(size=(N, D)), rng.normal(size=(N, 2))
        learner.add_transition(obs, act, rng.normal(size=(N, M)), rng.normal(size=(N, D)), act, np.zeros(N, np.float32))
        if t == 2:
            learner.break_rollout()
    done = learner._rollout()["done"][:, 0].tolist()
    assert done == [0.0, 0.0, 1.0, 0.0, 0.0, 1.0], "a cut after the gap's last transition and at the rollout's end"


def test_reproduce_dry_run_estimates_mappo_over_whole_rollouts(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from tdec_policy.core import reproduce

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    calibrated: list[int] = []
    real = reproduce.cost.calibrate
    monkeypatch.setattr(reproduce.cost, "calibrate",
                        lambda t, a, **kw: calibrated.append(a.ppo_rollout_steps) or real(t, a))
    assert reproduce.on_policy_cycle(*paper_defaults("navigation")) == 0  # madpg_tdec updates every step
    args = ["reproduce", "--sim", "B", "--algos", "mappo_tdec", "--runs", "1", "--budget", "0.005", "--test-trials",
            "10", "--select-trials", "0", "--workers", "0", "--set", "ppo_rollout_steps=200", "--dry-run"]
    assert main([*args, "--out", str(tmp_path / "sweep")]) == 0
    text = capsys.readouterr().out
    # 100 episodes x 50 steps, 1 evaluation x 10 trials x 50 steps, 10 test trials x 50 steps
    assert "total: 6,000 environment steps, estimated" in text and calibrated == [200]
    row = next(line for line in text.splitlines() if line.startswith("mappo_tdec"))
    act_ms, learn_ms = (float(x) for x in row.split()[-3:-1])
    assert learn_ms > act_ms > 0  # the updates are in the learning cost
    assert not (tmp_path / "sweep" / "mappo_tdec").exists()
