"""Can the blind actor tell which feet are loaded? A probe that decides whether foot contacts belong in o_t.

The paper's actor sees proprioception only (o_t = omega, g, q, qd, a_{t-1}, over H = 5 frames); foot contacts are
privileged (the critic's eta). On beams and dense stones the policies stand with a foot over a gap. This runs a
policy from supine starts (the evaluation env, mean actions), records the actor's input, the observation history,
and the four foot contacts at every step of the worlds that are upright (g_z <= SuccessCfg.upright_gravity_z) and
still in their first episode, then fits probes history -> contact per foot on half the worlds and scores them on
the other half: a logistic regression and a small MLP. If the MLP's balanced accuracy is near 1, the contacts are
already in the actor's input and adding them to o_t gives it nothing new.

    python benchmarks/contact_probe.py go1_flat --terrain dense_stones beams --episodes 64
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.evaluate import evaluation_env_cfg, load_policy, run_episodes  # noqa: E402


def balanced_accuracy(pred: np.ndarray, y: np.ndarray) -> float:
    """Mean of the true-positive and true-negative rates (0.5 for a constant guess); NaN if one class is absent."""
    pos, neg = y == 1, y == 0
    if not pos.any() or not neg.any():
        return float("nan")
    return 0.5 * (float((pred[pos] == 1).mean()) + float((pred[neg] == 0).mean()))


def fit_probe(x_tr, y_tr, x_te, hidden: int, epochs: int, seed: int) -> np.ndarray:
    """Four sigmoid outputs (one per foot) from x; hidden 0 is a logistic regression. Returns the predictions on
    the fitted and on the scored steps."""
    torch.manual_seed(seed)
    d = x_tr.shape[1]
    net = (torch.nn.Linear(d, 4) if hidden == 0 else
           torch.nn.Sequential(torch.nn.Linear(d, hidden), torch.nn.ELU(), torch.nn.Linear(hidden, hidden),
                               torch.nn.ELU(), torch.nn.Linear(hidden, 4)))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    xt, yt = torch.as_tensor(x_tr), torch.as_tensor(y_tr)
    # class weights per foot, so a rarely-loaded foot is not fitted by a constant guess
    pos = yt.mean(0).clamp(1e-3, 1 - 1e-3)
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=(1 - pos) / pos)
    n = len(xt)
    for _ in range(epochs):
        perm = torch.randperm(n)
        for i in range(0, n, 512):
            b = perm[i:i + 512]
            opt.zero_grad()
            loss_fn(net(xt[b]), yt[b]).backward()
            opt.step()
    with torch.no_grad():
        return tuple((net(torch.as_tensor(v)) > 0).numpy().astype(np.int64) for v in (x_tr, x_te))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="a model_*.pt, a run folder, an export folder or a shipped policy's name")
    p.add_argument("--terrain", nargs="+", default=["dense_stones", "beams"])
    p.add_argument("--episodes", type=int, default=64, help="worlds per terrain")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--epochs", type=int, default=30)
    args = p.parse_args()
    ac, cfg = load_policy(args.policy, device=args.device)
    env = FallRecoveryEnv(evaluation_env_cfg(cfg.env, terrains=tuple(args.terrain), episodes=args.episodes,
                                             device=args.device, seed=args.seed))
    upright_gz = env.cfg.success.upright_gravity_z
    xs, ys, worlds = [], [], []

    def record(t, info, running):
        keep = (running & (info["gravity"][:, 2] <= upright_gz)).cpu().numpy()
        if keep.any():
            xs.append(info["obs_history"].cpu().numpy()[keep])
            ys.append((env.foot_contact.numpy()[keep] > 0).astype(np.float32))
            worlds.append(np.flatnonzero(keep))

    episodes = run_episodes(env, ac.act_inference, torque_world=None, on_step=record)
    x, y, w = np.concatenate(xs).astype(np.float32), np.concatenate(ys), np.concatenate(worlds)
    x = (x - x.mean(0)) / (x.std(0) + 1e-6)
    train = w % 2 == 0  # half the worlds fit the probe, the other half score it
    legs = env.spec.leg_names
    print(f"{args.policy}: terrains {', '.join(env.terrain.types)}, {env.num_envs} worlds, success "
          f"{int(episodes.success.sum())}; {len(y)} upright world-steps ({int(train.sum())} fit / "
          f"{int((~train).sum())} scored); input: the actor's {x.shape[1]}-number observation history")
    print(f"feet loaded in the scored steps, {' / '.join(legs)}: "
          + " / ".join(f"{v:.2f}" for v in y[~train].mean(0)))
    print("balanced accuracy per foot and the share of steps with all four right, on the fitted / scored worlds:")
    print("| probe | " + " | ".join(legs) + " | all four right |")
    print("|---|" + "---|" * (len(legs) + 1))
    y_tr, y_te = y[train].astype(np.int64), y[~train].astype(np.int64)
    for name, hidden in (("logistic regression", 0), ("MLP 2 x 256", 256)):
        p_tr, p_te = fit_probe(x[train], y[train], x[~train], hidden, args.epochs, args.seed)

        def cell(k, a=p_tr, b=p_te):
            return f"{balanced_accuracy(a[:, k], y_tr[:, k]):.2f} / {balanced_accuracy(b[:, k], y_te[:, k]):.2f}"

        exact = f"{(p_tr == y_tr).all(1).mean():.2f} / {(p_te == y_te).all(1).mean():.2f}"
        print(f"| {name} | " + " | ".join(cell(k) for k in range(4)) + f" | {exact} |")


if __name__ == "__main__":
    main()
