"""Where a B or C model's episodes fail: final distances to the targets and robot contacts, beside the controller.

    python results/experiments/learner_from_scratch/precision_vs_collisions.py \\
        results/experiments/learner_from_scratch/B/mappo_tdec/seed_1/best.pt \\
        [--episodes 300] [--hold-within 0.15 0.2] [--assigned-hold]

On the first ``--episodes`` test seeds of ``tdec eval``, the model (deterministic) and ``tdec reference``'s
assign-and-steer controller each: success rate, mean return (as ``tdec eval``), robot contacts per episode
(the ``collisions`` info,
summed over robots: each contact costs its robot -1 on every sub-task), and over episodes the largest
final distance from a target to its nearest robot (median and 90th percentile; success needs every one
<= 0.15 m at the last step), and the share of episodes whose every target ends within 0.2 m and 0.3 m (what
success would be if "covered" were that loose), and the share of episodes that end with an idle robot: one
that is nobody's nearest robot, because another is the nearest of two targets (an assignment failure, rather
than a robot short of its own target). How closely the robots follow the targets: each target's distance
to its nearest robot averaged over all steps (what eq. (37) charges), the step at which every target is
first covered (median over episodes that get there), and over the last ``TAIL`` steps the share of steps
with every target covered and the median speed of a target relative to its nearest robot (on C, whether
a covering robot moves with its target). Then the failed episodes of the model with their final distances.

``--hold-within D ...`` adds, for each D, the model with a hold: each robot takes the model's action except
when its nearest target is within D metres, and then the controller's steering law towards that target,
``kp (T - A) + kd (v_T - v)``, without its assignment. The model was not trained with the hold, so these rows
say what holding alone would buy at test time (issue 23's C limit), not what a learner does.

``--assigned-hold`` adds, for a residual model (``ppo_hold_radius`` > 0), the model with its hold aimed at the
robot's target in the controller's assignment (``ppo_hold_target=assigned``) instead of the one it was trained
with: what the assigned hold buys the trained learned part at test time.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from tdec_policy.core.nets import HoldTerm
from tdec_policy.core.reference import steer_policy
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_policy.core.steering import STEER_KD, STEER_KP
from tdec_policy.core.train import load_run
from tdec_sim.core.scenarios import COLLISIONS_KEY, REWARD_VECTOR_KEY, SUCCESS_KEY

LOOSER = (0.2, 0.3)  # metres: "every target within d" for d looser than success's robot radius (0.15)
TAIL = 10  # the last steps of an episode, over which tracking is measured


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--hold-within", type=float, nargs="*", default=[], metavar="D",
                   help="also the model with a hold within D metres of its nearest target (test time only)")
    p.add_argument("--assigned-hold", action="store_true",
                   help="also the residual model with its hold aimed at the assigned target (test time only)")
    args = p.parse_args()
    torch.set_num_threads(1)
    run, _ = load_run(args.model)
    env, learner = run.eval_runner.env, run.learner
    names = env.possible_agents
    steer = steer_policy(env.observation_layout())
    policies = {"model": lambda o: learner.act(o, explore=False),
                "steer": lambda o: np.stack([steer(i, o[i], np.random.default_rng(0)) for i in range(len(o))])}
    for within in args.hold_within:  # the residual policy's hold term, swapped in for the model's action
        term = HoldTerm.from_layout(env.observation_layout(), within, STEER_KP, STEER_KD)

        def held(o: np.ndarray, term: HoldTerm = term) -> np.ndarray:
            force, near = term.parts(o)
            return np.where(near[:, None], force, learner.act(o, explore=False))
        policies[f"model, hold within {within} m"] = held
    if args.assigned_hold:
        hold = getattr(learner, "hold", None)
        if hold is None:
            raise SystemExit("--assigned-hold needs a residual model (trained with ppo_hold_radius > 0)")
        radius, kp, kd = hold.spec[4:7]
        assigned = HoldTerm.from_layout(env.observation_layout(), radius, kp, kd, assigned=True)

        def reaimed(o: np.ndarray) -> np.ndarray:
            learner.hold = assigned
            try:
                return learner.act(o, explore=False)
            finally:
                learner.hold = hold
        policies[f"model, hold on the assigned target ({radius} m)"] = reaimed
    report: dict = {"model": args.model, "episodes": args.episodes}
    for label, act in policies.items():
        contacts, successes, worst, idle, failed, returns = [], [], [], [], [], []
        mean_distance, first_covered, tail_covered, tail_speed = [], [], [], []
        for j in range(args.episodes):
            obs, _ = env.reset(seed=TEST_SEED_BASE + j)
            count, step_distances, covered_at, total = 0, [], None, 0.0
            for t in range(env.max_steps):
                a = act(np.stack([obs[name] for name in names]))
                obs, _, _, _, infos = env.step({name: a[i] for i, name in enumerate(names)})
                count += sum(int(infos[name][COLLISIONS_KEY]) for name in names)
                total += sum(float(np.sum(infos[name][REWARD_VECTOR_KEY])) for name in names)
                snap = env.snapshot()
                distances = np.linalg.norm(snap.target_positions[:, None] - snap.robot_positions[None], axis=-1)
                step_distances.append(distances.min(1))
                if covered_at is None and bool(infos[names[0]][SUCCESS_KEY]):
                    covered_at = t + 1
                if t >= env.max_steps - TAIL:
                    tail_covered.append(bool(infos[names[0]][SUCCESS_KEY]))
                    relative = snap.target_velocities - snap.robot_velocities[distances.argmin(1)]
                    tail_speed.extend(np.linalg.norm(relative, axis=1).tolist())
            mean_distance.append(float(np.mean(step_distances)))
            if covered_at is not None:
                first_covered.append(covered_at)
            final, nearest = distances.min(1), distances.argmin(1)
            ok = all(bool(infos[name][SUCCESS_KEY]) for name in names)
            contacts.append(count)
            returns.append(total)
            successes.append(ok)
            worst.append(final.max())
            idle.append(len(set(nearest.tolist())) < len(nearest))
            if not ok and label == "model":
                failed.append({"seed": TEST_SEED_BASE + j, "final_distances": np.round(final, 3).tolist(),
                               "idle_robot": idle[-1]})
        report[label] = {"success_rate": float(np.mean(successes)), "mean_return": float(np.mean(returns)),
                         "contacts_per_episode": float(np.mean(contacts)),
                         "worst_final_distance_median": float(np.median(worst)),
                         "worst_final_distance_p90": float(np.percentile(worst, 90)),
                         **{f"within_{d}_m": float(np.mean(np.array(worst) <= d)) for d in LOOSER},
                         "idle_robot_at_end": float(np.mean(idle)),
                         "idle_robot_at_end_of_failures": float(np.mean(
                             [i for i, ok in zip(idle, successes, strict=True) if not ok] or [0.0])),
                         "mean_target_distance": float(np.mean(mean_distance)),
                         "first_all_covered_step_median": float(np.median(first_covered)) if first_covered else None,
                         "ever_all_covered": len(first_covered) / args.episodes,
                         f"all_covered_last_{TAIL}_steps": float(np.mean(tail_covered)),
                         f"relative_speed_last_{TAIL}_steps_median": float(np.median(tail_speed))}
        if label == "model":
            report["model_failures"] = failed
        print(label, json.dumps(report[label]))
    print(json.dumps(report))


if __name__ == "__main__":
    main()
