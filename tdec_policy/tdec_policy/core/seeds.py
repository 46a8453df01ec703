"""The seed ranges of every evaluation, in one place below the learners, the trainer and the evaluator.

Each range starts far from the others, so training evaluations, a sweep's model selection and the
test of ``tdec eval`` never share an episode.
"""

from __future__ import annotations

EVAL_SEED_BASE = 10_000_000  # evaluation episodes during training use seeds EVAL_SEED_BASE + j in every run
TEST_SEED_BASE = 20_000_000  # `tdec eval` seeds: disjoint from the evaluation seeds used in training
# `tdec reproduce` picks the best model on these (disjoint from both), so its test stays unbiased.
SELECT_SEED_BASE = 30_000_000
