"""The trainer's alignment of per-robot streams into joint transitions, without ROS."""

from __future__ import annotations

import random

import numpy as np

from tdec_policy.core.assembler import ZERO_FILLED, TransitionAssembler

N, D, A, M = 2, 3, 2, 2


def episode_messages(episode: int, length: int, terminated: bool = False) -> list[tuple]:
    """The messages a lockstep world and its agents produce for one episode, in publication order."""
    msgs = []
    for t in range(length + 1):
        for r in (1, 2):
            msgs.append(("obs", r, episode, t, np.full(D, 10 * t + r, np.float32)))
        if t == length:
            break
        for r in (1, 2):
            msgs.append(("act", r, episode, t, np.full(A, t + r / 10, np.float32)))
        for r in (1, 2):
            done = t == length - 1
            msgs.append(("reward", r, episode, t, np.full(M, -t, np.float32), done, done and terminated))
    return msgs


def feed(assembler: TransitionAssembler, msgs: list[tuple]) -> list:
    out = []
    for kind, *args in msgs:
        out += getattr(assembler, f"add_{'observation' if kind == 'obs' else 'action' if kind == 'act' else kind}")(
            *args)
    return out


def test_in_order_streams_give_every_transition_with_the_peers_next_actions_as_taken() -> None:
    asm = TransitionAssembler(N, D, A, M)
    out = feed(asm, episode_messages(0, 4))
    assert [t.step for t in out] == [0, 1, 2, 3]
    first = out[0]
    np.testing.assert_array_equal(first.obs[:, 0], [1, 2])
    np.testing.assert_array_equal(first.next_obs[:, 0], [11, 12])
    np.testing.assert_allclose(first.next_act[:, 0], [1.1, 1.2], rtol=1e-6)
    last = out[-1]
    assert last.done and not last.terminated and last.next_act is None, "truncation: trainer bootstraps itself"
    assert (asm.missing, asm.misaligned, len(asm.slots)) == (0, 0, 0)


def test_a_terminated_episode_needs_no_next_action() -> None:
    out = feed(TransitionAssembler(N, D, A, M), episode_messages(0, 2, terminated=True))
    assert out[-1].terminated and np.all(out[-1].next_act == 0)


def test_arrival_order_across_topics_does_not_matter() -> None:
    msgs = episode_messages(0, 6) + episode_messages(1, 6)
    reference = {(t.episode, t.step): t for t in feed(TransitionAssembler(N, D, A, M), msgs)}
    random.Random(3).shuffle(msgs)
    asm = TransitionAssembler(N, D, A, M)
    shuffled = {(t.episode, t.step): t for t in feed(asm, msgs)}
    assert shuffled.keys() == reference.keys() and len(shuffled) == 12
    for key, t in reference.items():
        np.testing.assert_array_equal(shuffled[key].act, t.act)
        np.testing.assert_array_equal(shuffled[key].reward, t.reward)
    assert asm.missing == 0 and asm.misaligned == 0


def test_a_lost_reward_is_counted_missing_and_the_rest_still_assemble() -> None:
    # r_2 of robot 2 is lost: transition 2 lacks it, and transition 1 cannot confirm a_2 as taken.
    msgs = [m for m in episode_messages(0, 5) if not (m[0] == "reward" and m[1] == 2 and m[3] == 2)]
    asm = TransitionAssembler(N, D, A, M, max_lag=10)
    out = feed(asm, msgs + episode_messages(1, 5))
    assert sorted((t.episode, t.step) for t in out) == [(0, s) for s in (0, 3, 4)] + [(1, s) for s in range(5)]
    assert asm.missing == 2


def test_an_action_the_world_zero_filled_is_stored_as_zero_even_if_it_arrives_late() -> None:
    msgs = episode_messages(0, 3)
    late = next(m for m in msgs if m[0] == "act" and m[1] == 2 and m[3] == 1)
    msgs.remove(late)
    msgs = [(*m[:7], True) if m[0] == "reward" and m[1] == 2 and m[3] == 1 else m for m in msgs]
    asm = TransitionAssembler(N, D, A, M)
    out = feed(asm, msgs) + feed(asm, [late])
    by_step = {t.step: t for t in out}
    np.testing.assert_array_equal(by_step[1].act[1], [0.0, 0.0])
    np.testing.assert_array_equal(by_step[0].next_act[1], [0.0, 0.0])
    assert asm.misaligned == 1, "the late action is refused"
    assert asm.rejected == {"its step was already assembled or dropped": 1}


def test_each_transition_keeps_the_weights_version_and_log_probability_of_every_action() -> None:
    """What an on-policy trainer checks: which policy took each robot's action, and its density; a zero-filled
    action has version ZERO_FILLED and no log-probability."""
    msgs = [(*m, 10 * m[3] + m[1], -0.5 * m[1]) if m[0] == "act" else m for m in episode_messages(0, 3)]
    zero = next(m for m in msgs if m[0] == "act" and m[1] == 2 and m[3] == 2)
    msgs.remove(zero)
    msgs = [(*m[:7], True) if m[0] == "reward" and m[1] == 2 and m[3] == 2 else m for m in msgs]
    by_step = {t.step: t for t in feed(TransitionAssembler(N, D, A, M), msgs)}
    np.testing.assert_array_equal(by_step[1].policy_versions, [11, 12])
    np.testing.assert_array_equal(by_step[1].log_probs, [-0.5, -1.0])
    np.testing.assert_array_equal(by_step[2].policy_versions, [21, ZERO_FILLED])
    assert by_step[2].log_probs[0] == -0.5 and np.isnan(by_step[2].log_probs[1])


def test_repeats_wrong_sizes_and_unknown_robots_are_counted_misaligned_with_their_reason() -> None:
    heard: list[tuple[str, str]] = []
    asm = TransitionAssembler(N, D, A, M, on_reject=lambda reason, what: heard.append((reason, what)))
    feed(asm, episode_messages(0, 2))
    asm.add_action(1, 0, 0, np.zeros(A))  # step already assembled
    asm.add_observation(3, 0, 5, np.zeros(D))  # no robot 3
    asm.add_reward(1, 1, 0, np.zeros(M + 1), False, False)  # wrong size
    asm.add_observation(1, 1, 0, np.zeros(D))
    asm.add_observation(1, 1, 0, np.zeros(D))  # duplicate
    assert asm.misaligned == 4
    assert asm.rejected == {"its step was already assembled or dropped": 1, "unknown robot id": 1,
                            f"size ({M + 1},) instead of ({M},)": 1, "a repeat": 1}
    assert heard[0] == ("its step was already assembled or dropped", "act of robot 1 for episode 0, step 0")
    assert [what for _, what in heard[1:]] == ["obs of robot 3 for episode 0, step 5",
                                               "reward of robot 1 for episode 1, step 0",
                                               "obs of robot 1 for episode 1, step 0"]
