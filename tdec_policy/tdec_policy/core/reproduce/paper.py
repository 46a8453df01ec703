"""The paper's reference results that a sweep is compared with: Table II, the claims of its text, the budget."""

from __future__ import annotations

SIMS = {"A": "treasure_hunt", "B": "navigation", "C": "dynamic_targets", "O": "obstacles"}  # O: not the paper's

# Table II of the paper ("Success rate for simulation A with the best performance"): success rate
# in % over 1,000 trials of the best model of 15 runs per algorithm.
PAPER_SUCCESS_A = {
    "maq_tdec": 98.4, "maq": 96.4, "vdn_tdec": 99.4, "vdn": 99.2, "qmix_tdec": 99.9, "qmix": 99.0,
    "distillation": 90.1,
}

# The paper gives no numbers for B and C (Figs. 7-8 and 10-11 are plots); its text orders the
# algorithms. Each claim (better, worse) is about the best models' average return over 1,000 trials.
PAPER_CLAIMS = {
    # Sec. VI-B, text after Fig. 8: "the proposed MADPG-TDec algorithm outperforms the MADPG, VDN, and
    # QMIX ... both of VDN-TDec and QMIX-TDec achieve significant improvement of the performance and even
    # outperform MADPG-TDec" (Distillation is not shown on B and C).
    "B": [("madpg_tdec", "madpg"), ("madpg_tdec", "vdn"), ("madpg_tdec", "qmix"), ("vdn_tdec", "madpg_tdec"),
          ("qmix_tdec", "madpg_tdec"), ("vdn_tdec", "vdn"), ("qmix_tdec", "qmix")],
    # Sec. VI-C, text after Fig. 10: "the MADPG-TDec algorithm gets the best performance compared with
    # others, and all the task decomposition-based approaches get a significant improvement of the
    # performance compared with the corresponding baselines".
    "C": [("madpg_tdec", "madpg"), ("madpg_tdec", "vdn_tdec"), ("madpg_tdec", "vdn"), ("madpg_tdec", "qmix_tdec"),
          ("madpg_tdec", "qmix"), ("vdn_tdec", "vdn"), ("qmix_tdec", "qmix")],
}

# Table II: every TDec variant above its baseline, and MAQ-TDec above Distillation (98.4 vs 90.1).
PAPER_CLAIMS["A"] = [("maq_tdec", "maq"), ("vdn_tdec", "vdn"), ("qmix_tdec", "qmix"), ("maq_tdec", "distillation")]

# O, the walls world (issue 39), is not the paper's; its claim is the paper's idea on issue 40's learner for any team:
# the TDec form (a value per target) beats its holistic twin (one value on the summed reward).
PAPER_CLAIMS["O"] = [("eppo_tdec", "eppo")]

# Sec. VI-C, text after Fig. 10: MADPG "stops learning after 2,000 episodes" while MADPG-TDec goes on.
PAPER_STALLS = {"C": [("madpg", 2000)]}

PAPER_RANKING = {  # the same, as tiers (best first) for the table
    "B": [["vdn_tdec", "qmix_tdec"], ["madpg_tdec"], ["madpg", "vdn", "qmix"]],
    "C": [["madpg_tdec"], ["vdn_tdec", "qmix_tdec", "madpg", "vdn", "qmix"]],
}

PAPER_RUNS = 15

TEST_TRIALS = 1000

SELECT_TRIALS = 1000  # 1,000 trials tell 97 % from 99 % (standard error about 0.5 points); 4-20 s a model here
