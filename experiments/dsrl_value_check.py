"""Are DSRL's critics right where the noise actor acts? Q^w and Q^A against Monte-Carlo returns.

    python experiments/dsrl_value_check.py --run runs/dsrl_v2/Circle15/seed_0 --episodes 30

Loads a run seed's last checkpoint and plays `--episodes` episodes (validation seeds, not training
ones) twice: with the steered policy (w ~ pi^w(s)) and with the unsteered base (w ~ N(0, I)). At
every step it records min_i Q^w_i(s, w) and min_i Q^A_i(s, pi_dp(s, w)) and, after the episode, the
discounted return G_t that actually followed (eq. (1) rewards, the run's gamma; a time-limit end adds
no bootstrap, so G_t of timeouts is a lower bound). If the critics are sound, Q ~ G for both policies;
if the actor exploits an error, Q^w (or Q^A) >> G for the steered policy only.

`--refit N` first runs N more critic updates (Q^A and Q^w, the actor and alpha frozen) on the run's
own replay buffer: if the errors shrink, the critics were under-trained (an update-budget limit); if
not, they cannot represent the outcome (a capacity or representation limit).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
import torch  # noqa: E402

from socnav_mj.algos.replay import ReplayBuffer, obs_to_torch  # noqa: E402
from socnav_mj.pipeline.adapt import CHECKPOINT_FORMAT, AdaptSettings, _make_env, load_agent  # noqa: E402
from socnav_mj.pipeline.common import load_checkpoint  # noqa: E402


def refit_critics(agent, run: Path, n_updates: int, n_slots: int) -> None:
    """n_updates DSRL steps with the actor's and alpha's learning rates set to 0 (critics only)."""
    state = load_checkpoint(run / "checkpoint.pt", CHECKPOINT_FORMAT)
    replay = ReplayBuffer(int(state["replay"]["capacity"]), n_slots)
    replay.load_state_dict(state["replay"])
    for opt in (agent.core.actor_optim, agent.core.alpha_optim):
        for group in opt.param_groups if opt is not None else []:
            group["lr"] = 0.0
    rng = np.random.default_rng(0)
    for _ in range(n_updates):
        agent.update(replay.sample(agent.cfg.batch_size, rng))


def play(env, agent, seed: int, steered: bool, gamma: float) -> dict[str, object]:
    obs, _ = env.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    qw, qa, rewards, norms = [], [], [], []
    info: dict = {}
    while True:
        o, _ = obs_to_torch(obs, agent.device)
        with torch.no_grad():
            if steered:
                w, _ = agent.actor.sample(o, agent.generator)
            else:
                w = torch.randn(1, agent.noise_dim, generator=gen)
            a = agent.base.decode(agent.base.encode(o), w)
            qw.append(torch.min(*agent.q_w(o, w)).item())
            qa.append(torch.min(*agent.q_a(o, a)).item())
        norms.append(w.norm().item())
        obs, r, term, trunc, info = env.step(a[0].numpy())
        rewards.append(float(r))
        if term or trunc:
            break
    g, ret = 0.0, []
    for r in reversed(rewards):
        g = r + gamma * g
        ret.append(g)
    ret.reverse()
    outcome = "success" if info.get("is_success") else "collision" if info.get("collision") else "timeout"
    return {"qw": np.array(qw), "qa": np.array(qa), "g": np.array(ret), "outcome": outcome,
            "norm": float(np.mean(norms))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run seed directory of socnav-mj adapt")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=500, help="validation seeds (training uses >= 10^6)")
    ap.add_argument("--out", type=Path, default=None, help="append the markdown rows here")
    ap.add_argument("--refit", type=int, default=0, help="critic-only updates on the run's replay first")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    config = json.loads((args.run / "config.json").read_text())
    settings = AdaptSettings(**config["settings"])
    gamma = float(config["method_config"]["gamma"])
    agent = load_agent(args.run)
    env = _make_env(settings)
    if args.refit:
        refit_critics(agent, args.run, args.refit, env.unwrapped.task.num_slots)
    lines = []
    for steered in (True, False):
        eps = [play(env, agent, args.first_seed + i, steered, gamma) for i in range(args.episodes)]
        qw = np.concatenate([e["qw"] for e in eps])
        qa = np.concatenate([e["qa"] for e in eps])
        g = np.concatenate([e["g"] for e in eps])
        succ = np.mean([e["outcome"] == "success" for e in eps])
        coll = np.mean([e["outcome"] == "collision" for e in eps])
        first = np.array([(e["qw"][0], e["qa"][0], e["g"][0]) for e in eps])
        last_c = [e["qa"][-1] for e in eps if e["outcome"] == "collision"]
        last_s = [e["qa"][-1] for e in eps if e["outcome"] == "success"]
        corr = np.corrcoef(qa, g)[0, 1]
        lines.append(
            f"| {args.run.parent.name} | {args.run.name} | {args.refit} | {'steered' if steered else 'base'} | {succ:.2f} | "
            f"{coll:.2f} | {np.mean([e['norm'] for e in eps]):.2f} | {qw.mean():+.3f} | {qa.mean():+.3f} | "
            f"{g.mean():+.3f} | {first[:, 0].mean():+.3f} / {first[:, 1].mean():+.3f} / {first[:, 2].mean():+.3f} | "
            f"{np.mean(last_c) if last_c else float('nan'):+.3f} / {np.mean(last_s) if last_s else float('nan'):+.3f} | "
            f"{corr:.2f} |"
        )
    env.close()
    header = ("| task | seed | refit updates | policy | success | collision | mean norm of w | Q^w (all steps) | Q^A | MC return G "
              "| at t=0: Q^w / Q^A / G | Q^A at the last step: collisions (G = -0.25) / successes (G = 1) "
              "| corr(Q^A, G) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    text = "\n".join(lines)
    print(header + "\n" + text)
    if args.out is not None:
        new = not args.out.exists()
        with args.out.open("a") as f:
            f.write((header + "\n" if new else "") + text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
