"""The on-policy trainer's rollout shares, headless: when it updates, waits, or only grants again."""

from __future__ import annotations

from tdec_policy.core.shares import RolloutShares, Verdict


def test_the_update_waits_for_every_share_and_goes_once_each_is_in():
    shares = RolloutShares(share=3, timeout=2.0)
    for fleet in ("a", "b"):
        shares.grant(fleet, now=0.0)
    for _ in range(3):
        shares.took("a", by_current_policy=True)
    assert shares.decide(["a", "b"], now=0.5, store_full=False, collected=True).verdict is Verdict.WAIT
    for _ in range(2):
        shares.took("b", by_current_policy=True)
    assert shares.share_done("b"), "a share's last transition comes only after the update"
    shares.close("b")
    decision = shares.decide(["a", "b"], now=0.6, store_full=False, collected=True)
    assert (decision.verdict, decision.pending) == (Verdict.UPDATE, ())
    assert shares.of("a").short_updates == shares.of("b").short_updates == 0


def test_a_silent_fleet_is_waited_for_only_share_timeout_seconds_and_its_short_updates_are_counted():
    shares = RolloutShares(share=5, timeout=2.0)
    shares.grant("a", 0.0)
    shares.grant("b", 0.0)
    shares.close("a")
    shares.heard("b", 1.0)
    assert shares.decide(["a", "b"], now=2.9, store_full=False, collected=True).verdict is Verdict.WAIT
    decision = shares.decide(["a", "b"], now=3.1, store_full=False, collected=True)
    assert (decision.verdict, decision.pending) == (Verdict.UPDATE, ("b",))
    assert shares.of("b").short_updates == 1 and shares.of("a").short_updates == 0


def test_a_full_store_cannot_wait_and_nothing_collected_only_grants_again():
    shares = RolloutShares(share=5, timeout=2.0)
    shares.grant("a", 0.0)
    assert shares.decide(["a"], now=0.1, store_full=True, collected=True).verdict is Verdict.UPDATE
    shares.grant("a", 1.0)
    decision = shares.decide(["a"], now=5.0, store_full=False, collected=False)
    assert (decision.verdict, decision.pending) == (Verdict.REGRANT, ("a",))
    assert shares.of("a").short_updates == 1, "a regrant is no update: only the full store's update counted"


def test_a_step_of_the_previous_share_does_not_count_against_the_new_one():
    shares = RolloutShares(share=4, timeout=2.0)
    shares.grant("a", 0.0)
    shares.took("a", by_current_policy=False)  # in flight during the update: dropped, not counted
    assert shares.of("a").left == 4
    shares.took("a", by_current_policy=True)
    assert shares.of("a").left == 3
