"""The prototype behind issue 23's screens p01-p04: MAPPO(-TDec) over 16 envs stepped together, optionally
with the policy's inputs in egocentric order (targets and peers by distance), written in one file to try
settings before they went into core/algos/ppo.py (which now has the order as ``ppo_sort_inputs``).

    python results/experiments/learner_from_scratch/screens/proto_ppo.py NAME [--sort] [--tanh] [--std-final 0.05] \\
        [--cpu-min 12] [--out DIR]

Budget: process CPU time without the evaluations; every ``--eval-every`` CPU-min the policy mean is
tested on 100 test seeds of ``tdec eval`` (``--test`` at the end); the curve goes to ``DIR/NAME.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from tdec_policy.core.algos.ppo import RunningMoments
from tdec_policy.core.seeds import TEST_SEED_BASE
from tdec_sim.core.scenarios import REWARD_VECTOR_KEY, make_env

torch.set_num_threads(1)


def fields(layout):
    out, s = {}, 0
    for name, size in layout:
        out[name] = (s, s + size)
        s += size
    return out


class Canon:
    """Per robot: targets (with their velocities) sorted by distance to it, other robots sorted by distance."""

    def __init__(self, layout, n, m, sort: bool):
        f = fields(layout)
        self.f, self.n, self.m, self.sort = f, n, m, sort

    def __call__(self, obs: np.ndarray) -> np.ndarray:  # [B, D]
        if not self.sort:
            return obs
        f, m, n = self.f, self.m, self.n
        b = len(obs)
        rel = obs[:, slice(*f["target_relative_positions"])].reshape(b, m, 2)
        order = np.argsort(np.einsum("bkc,bkc->bk", rel, rel), axis=1, kind="stable")
        parts = [obs[:, 0:4], np.take_along_axis(rel, order[..., None], 1).reshape(b, 2 * m)]
        if "target_velocities" in f:
            tv = obs[:, slice(*f["target_velocities"])].reshape(b, m, 2)
            parts.append(np.take_along_axis(tv, order[..., None], 1).reshape(b, 2 * m))
        if n > 1:
            oth = obs[:, slice(*f["other_robot_relative_positions"])].reshape(b, n - 1, 2)
            o2 = np.argsort(np.einsum("bkc,bkc->bk", oth, oth), axis=1, kind="stable")
            parts.append(np.take_along_axis(oth, o2[..., None], 1).reshape(b, 2 * (n - 1)))
        return np.concatenate(parts, axis=1)


def mlp(sizes, act=nn.ReLU):
    layers = []
    for j in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[j], sizes[j + 1]))
        if j < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


def evaluate(scenario, policy_fn, episodes, kwargs):
    env = make_env(scenario, **kwargs)
    names = env.possible_agents
    rets, succ = [], []
    for j in range(episodes):
        obs, _ = env.reset(seed=TEST_SEED_BASE + j)
        total = 0.0
        while True:
            o = np.stack([obs[a] for a in names])
            act = policy_fn(o)
            obs, _, te, tr, info = env.step({a: act[i] for i, a in enumerate(names)})
            total += float(np.sum([info[a][REWARD_VECTOR_KEY] for a in names]))
            if all(te.values()) or all(tr.values()):
                break
        rets.append(total)
        succ.append(all(bool(info[a].get("success")) for a in names))
    return float(np.mean(succ)), float(np.mean(rets))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("name")
    p.add_argument("--scenario", default="navigation")
    p.add_argument("--holistic", action="store_true")
    p.add_argument("--sort", action="store_true")
    p.add_argument("--agent-id", action="store_true")
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=250, help="rollout length per env (joint steps)")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--gamma", type=float, default=0.95)
    p.add_argument("--lam", type=float, default=0.95)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--std-init", type=float, default=0.6)
    p.add_argument("--std-final", type=float, default=0.0, help=">0: a linear std schedule to this over the budget")
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--tanh", action="store_true", help="tanh hidden units (default ReLU, as tdec's Actor)")
    p.add_argument("--central", action="store_true")
    p.add_argument("--cpu-min", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eval-every", type=float, default=2.0, help="CPU-min between 100-episode evals")
    p.add_argument("--test", type=int, default=200)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "proto")  # beside p01-p05
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    torch.manual_seed(a.seed)
    envs = [make_env(a.scenario) for _ in range(a.envs)]
    e0 = envs[0]
    names = e0.possible_agents
    n, m = len(names), e0.num_tasks
    layout = e0.observation_layout()
    canon = Canon(layout, n, m, a.sort)
    d_raw = sum(s for _, s in layout)
    d_pol = canon(np.zeros((1, d_raw), np.float32)).shape[1]
    ids = np.eye(n, dtype=np.float32) if a.agent_id else np.zeros((n, 0), np.float32)
    heads = 1 if a.holistic else m
    hid = nn.Tanh if a.tanh else nn.ReLU
    actor = mlp([d_pol + ids.shape[1], a.hidden, a.hidden, 2], hid)
    critic_in = (n * d_raw if a.central else d_raw) + n
    critic = mlp([critic_in, a.hidden, a.hidden, heads], hid)
    log_std = nn.Parameter(torch.full((2,), float(np.log(a.std_init))))
    params = [*actor.parameters(), *critic.parameters()] + ([] if a.std_final > 0 else [log_std])
    opt = torch.optim.Adam(params, lr=a.lr, eps=1e-5)
    pol_norm, crit_norm, ret_norm = RunningMoments(d_pol), RunningMoments(d_raw), RunningMoments(heads)
    eye_n = np.eye(n, dtype=np.float32)

    def pol_in(raw):  # raw [B, N, D] -> [B*N, d]
        b = raw.shape[0]
        c = canon(raw.reshape(b * n, d_raw))
        x = ((c - pol_norm.mean) / pol_norm.std).astype(np.float32).reshape(b, n, -1)
        return np.concatenate([x, np.broadcast_to(ids, (b, n, ids.shape[1]))], axis=2).reshape(b * n, -1)

    def crit_in(raw):
        b = raw.shape[0]
        x = ((raw - crit_norm.mean) / crit_norm.std).astype(np.float32)
        if a.central:
            x = np.broadcast_to(x.reshape(b, 1, n * d_raw), (b, n, n * d_raw))
        return np.concatenate([x, np.broadcast_to(eye_n, (b, n, n))], axis=2).reshape(b * n, -1)

    resets = (e.reset(seed=int(rng.integers(1 << 31))) for e in envs)
    obs = np.stack([np.stack([o[k] for k in names]) for o, _ in resets])
    t0 = time.process_time()
    budget = a.cpu_min * 60
    curve, steps, next_eval, upd = [], 0, a.eval_every * 60, 0
    ep_rets, ep_succ, run_ret = [], [], np.zeros(a.envs)
    while True:
        used = time.process_time() - t0
        frac = min(1.0, used / budget)
        if a.std_final > 0:
            log_std.data.fill_(float(np.log(a.std_init) + frac * (np.log(a.std_final) - np.log(a.std_init))))
        T, E = a.steps, a.envs
        B_obs = np.zeros((T + 1, E, n, d_raw), np.float32)
        B_act = np.zeros((T, E, n, 2), np.float32)
        B_logp = np.zeros((T, E, n), np.float32)
        B_rew = np.zeros((T, E, n, m), np.float32)
        B_done = np.zeros((T, E), bool)  # episode ended after step t
        B_boot = np.zeros((T, E, n, d_raw), np.float32)  # final obs of truncated episodes
        pass
        for t in range(T):
            B_obs[t] = obs
            pol_norm.update(canon(obs.reshape(-1, d_raw)))
            crit_norm.update(obs.reshape(-1, d_raw))
            with torch.no_grad():
                mu = torch.tanh(actor(torch.from_numpy(pol_in(obs))))
                s = log_std.exp()
                act = mu + s * torch.randn_like(mu)
                logp = (-0.5 * ((act - mu) / s) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
            act_np = act.numpy().reshape(E, n, 2)
            B_act[t], B_logp[t] = act_np, logp.numpy().reshape(E, n)
            for j, e in enumerate(envs):
                o, _, te, tr, info = e.step({k: act_np[j, i] for i, k in enumerate(names)})
                on = np.stack([o[k] for k in names])
                B_rew[t, j] = np.stack([info[k][REWARD_VECTOR_KEY] for k in names])
                run_ret[j] += B_rew[t, j].sum()
                if all(tr.values()) or all(te.values()):
                    B_done[t, j] = True
                    B_boot[t, j] = on
                    ep_rets.append(run_ret[j])
                    ep_succ.append(all(bool(info[k].get("success")) for k in names))
                    run_ret[j] = 0
                    o, _ = e.reset(seed=int(rng.integers(1 << 31)))
                    on = np.stack([o[k] for k in names])
                obs[j] = on
            steps += E
        B_obs[T] = obs
        # values (all truncations: bootstrap from the final obs)
        with torch.no_grad():
            v = critic(torch.from_numpy(crit_in(B_obs.reshape(-1, n, d_raw)))).numpy().reshape(T + 1, E, n, heads)
            vb = critic(torch.from_numpy(crit_in(B_boot.reshape(-1, n, d_raw)))).numpy().reshape(T, E, n, heads)
        v = v * ret_norm.std + ret_norm.mean
        vb = vb * ret_norm.std + ret_norm.mean
        rew = B_rew.sum(-1, keepdims=True) if a.holistic else B_rew
        adv = np.zeros((T, E, n, heads), np.float32)
        last = np.zeros((E, n, heads), np.float32)
        for t in reversed(range(T)):
            nxt = np.where(B_done[t][:, None, None], vb[t], v[t + 1])
            delta = rew[t] + a.gamma * nxt - v[t]
            last = delta + a.gamma * a.lam * np.where(B_done[t][:, None, None], 0.0, last)
            adv[t] = last
        ret = adv + v[:T]
        ret_norm.update(ret.reshape(-1, heads))
        ret_n = (ret - ret_norm.mean) / ret_norm.std
        A = adv.sum(-1)
        A = (A - A.mean()) / (A.std() + 1e-8)
        X_p = torch.from_numpy(pol_in(B_obs[:T].reshape(-1, n, d_raw)))
        X_c = torch.from_numpy(crit_in(B_obs[:T].reshape(-1, n, d_raw)))
        ACT = torch.from_numpy(B_act.reshape(-1, 2))
        LP = torch.from_numpy(B_logp.reshape(-1))
        ADV = torch.from_numpy(A.reshape(-1).astype(np.float32))
        RET = torch.from_numpy(ret_n.reshape(-1, heads).astype(np.float32))
        N = len(LP)
        for _ in range(a.epochs):
            perm = torch.randperm(N)
            for mb in perm.chunk(a.minibatches):
                mu = torch.tanh(actor(X_p[mb]))
                lp = (-0.5 * ((ACT[mb] - mu) / log_std.exp()) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
                ratio = (lp - LP[mb]).exp()
                pl = -torch.min(ratio * ADV[mb], ratio.clamp(1 - a.clip, 1 + a.clip) * ADV[mb]).mean()
                vl = ((critic(X_c[mb]) - RET[mb]) ** 2).mean()
                opt.zero_grad()
                (pl + 0.5 * vl).backward()
                nn.utils.clip_grad_norm_(params, 0.5)
                opt.step()
        upd += 1
        used = time.process_time() - t0
        if used >= next_eval or used >= budget:
            def pf(o):
                with torch.no_grad():
                    return torch.tanh(actor(torch.from_numpy(pol_in(o[None])))).numpy()
            eval_t = time.process_time()
            k = a.test if used >= budget else 100
            sr, r = evaluate(a.scenario, pf, k, {})
            t0 += time.process_time() - eval_t  # evaluation is not training budget
            tr_s = float(np.mean(ep_succ[-200:])) if ep_succ else 0.0
            tr_r = float(np.mean(ep_rets[-200:])) if ep_rets else 0.0
            std_now = float(log_std.detach().exp()[0])
            curve.append({"cpu_min": used / 60, "env_steps": steps, "updates": upd, "std": std_now,
                          "train_success": tr_s, "train_return": tr_r, "test_success": sr, "test_return": r,
                          "test_episodes": k})
            print(json.dumps(curve[-1]), flush=True)
            next_eval += a.eval_every * 60
            if used >= budget:
                break
    summary = {"args": vars(a) | {"out": str(a.out)}, "curve": curve}
    (a.out / f"{a.name}.json").write_text(json.dumps(summary, indent=1))
    torch.save({"actor": actor.state_dict(), "pol_norm": [pol_norm.mean, pol_norm.var]}, a.out / f"{a.name}.pt")


if __name__ == "__main__":
    main()
