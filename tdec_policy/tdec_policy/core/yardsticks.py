"""What a trained team is read against, on the same test episodes without exploration: the world's published
pick, the hand-written controller, uniform random actions and standing still.

A return means little alone (is −220 good on B?); beside the controller's and the two floors' on the same
seeds it does. ``tdec graph`` prints them side by side after training and draws the references into its
learning curve.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tdec_policy.core.algos import algo_info
from tdec_policy.core.checkpoint import is_better
from tdec_policy.core.published import PUBLISHED, PublishedModel, published_models
from tdec_policy.core.reference import REFERENCE_SCENARIOS, evaluate_reference
from tdec_policy.core.reproduce import read_trials

# (policy of `tdec reference`, label): the controller first, then the floors.
REFERENCES = (("steer", "controller"), ("random", "random actions"), ("still", "standing still"))


@dataclass(frozen=True)
class Score:
    """One team's test: success rate (None where the world reports none) and mean return over ``episodes``."""

    label: str
    source: str  # how to get the same number: the model or the command
    success_rate: float | None
    mean_return: float
    episodes: int


def recorded_score(model: PublishedModel, episodes: int) -> Score:
    """A published model's score over the first ``episodes`` of its test, from its trial record: what ``tdec eval``
    gives on those seeds, bit for bit (``tests/test_published_models.py`` replays the record)."""
    trials = read_trials(model.record_path)[:episodes]
    flags = [t["success"] for t in trials]
    return Score(f"published pick ({model.name}, {model.learner})",
                 f"tdec eval {PUBLISHED}/{model.name} --episodes {episodes}",
                 None if None in flags else sum(flags) / len(flags), sum(t["return"] for t in trials) / len(trials),
                 len(trials))


def reference_scores(scenario: str, num_agents: int, episodes: int) -> list[Score]:
    """The controller and the two floors on the test seeds (empty for a world without robots and targets)."""
    if scenario not in REFERENCE_SCENARIOS:
        return []
    scores = []
    for policy, label in REFERENCES:
        result = evaluate_reference(scenario, policy, episodes, num_agents=num_agents)
        scores.append(Score(label, f"tdec reference --scenario {scenario} --policy {policy} --episodes {episodes}",
                            result["success_rate"], result["mean_return"], episodes))
    return scores


def published_pick(scenario: str, robots: int, root: str | Path = ".") -> PublishedModel | None:
    """The best published actor for this world (success, then return, over its test), or None if there is none."""
    candidates = [m for m in published_models(root)
                  if m.scenario == scenario and m.robots == robots and algo_info(m.learner).exports_actors]
    best = None
    for model in candidates:
        test = {"success_rate": model.test.success_rate, "mean_return": model.test.mean_return}
        if best is None or is_better(test, {"success_rate": best.test.success_rate,
                                            "mean_return": best.test.mean_return}):
            best = model
    return best


def way_from_random_to_controller(score: Score, references: list[Score]) -> float | None:
    """How far ``score``'s return is from random actions' (0) to the controller's (1), on the same seeds."""
    by_label = {s.label: s.mean_return for s in references}
    if "controller" not in by_label or "random actions" not in by_label:
        return None
    return (score.mean_return - by_label["random actions"]) / (by_label["controller"] - by_label["random actions"])


def format_side_by_side(scores: list[Score]) -> str:
    """The scores as one table, in the order given."""
    width = max(len(s.label) for s in scores)
    lines = [f"  {'team':<{width}}  {'success':>8}  {'return':>8}  same number by"]
    for s in scores:
        success = "n/a" if s.success_rate is None else f"{100 * s.success_rate:.0f} %"
        lines.append(f"  {s.label:<{width}}  {success:>8}  {s.mean_return:8.1f}  {s.source}")
    return "\n".join(lines)
