"""Stand-pose hold: can a randomized robot pass the stable-standing test at all?

Every world starts level in the stand pose (``spawn_upright``) on flat ground and holds q_stand with its
own PD controller (``actions_for_pose``: a constant action, no policy). Prints, per world sorted by total
mass, from step steps/4 until the first episode ends: the mean base height (also as a fraction of the
nominal standing height), g_z, feet in contact, trunk contact and speeds; then the longest stable stretch
and whether the success termination fired. This is the
check behind ``SuccessCfg.min_height_fraction``: a test that a held stand pose cannot pass is one that
no policy can be trained towards.

``--from-crouch FOLD RAMP`` asks the same of a crouching robot: it first holds the folded q_init (the
zero action) for FOLD steps, so that it sinks onto its folded legs, then moves its PD target in a straight
line to q_stand over RAMP steps and holds it. Statistics start once the ramp ends. It also prints the
per-step reward terms (the env's reward with Table I's full weights: no runner, so no penalty
curriculum) in three windows: the crouch (the last 20 folded steps), the ramp and settling (RAMP + 25
steps), and standing (from then until the first world succeeds, which resets it). If the robots stand
up this way and standing pays more than the crouch, a policy stuck crouching is an exploration problem,
not one of physics or reward.

    python benchmarks/stand_hold.py --randomization table2 --num-envs 24
    python benchmarks/stand_hold.py --randomization table2 --num-envs 24 --from-crouch 60 25 --steps 340
    python benchmarks/stand_hold.py --randomization payload --num-envs 8 --set env.success.min_height_fraction=0.8
"""

from __future__ import annotations

import argparse

import numpy as np

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.config import TerrainCfg, TrainCfg, apply_override, randomization_preset  # noqa: E402
from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.kernels.rewards import REWARD_TERMS  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="go1")
    p.add_argument("--randomization", default="table2", choices=["table2", "payload", "none"])
    p.add_argument("--num-envs", type=int, default=24)
    p.add_argument("--steps", type=int, default=250, help="policy steps (the test needs hold_steps = 100 of them)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--from-crouch", nargs=2, type=int, default=None, metavar=("FOLD", "RAMP"),
                   help="hold q_init for FOLD steps (the robot sinks onto its folded legs), then ramp the PD target "
                        "to q_stand over RAMP steps")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    args = p.parse_args()
    cfg = TrainCfg()
    cfg.env.robot, cfg.env.num_envs, cfg.env.device, cfg.env.seed = args.robot, args.num_envs, args.device, args.seed
    cfg.env.terrain = TerrainCfg(types=("flat",))
    cfg.env.randomization = randomization_preset(args.randomization)
    cfg.env.spawn_upright = True
    for s in args.overrides:
        apply_override(cfg, s)
    env = FallRecoveryEnv(cfg.env)
    env.reset()
    q_init, q_stand = np.asarray(env.spec.q_init), np.asarray(env.spec.q_stand)
    fold, ramp = args.from_crouch if args.from_crouch is not None else (0, 0)
    settle_end = fold + ramp + 25
    if args.from_crouch is not None and (
            fold < 20 or ramp < 1 or settle_end + env.cfg.success.hold_steps > min(args.steps, env.cfg.episode_length)):
        raise SystemExit(f"--from-crouch {fold} {ramp}: needs FOLD >= 20, RAMP >= 1 and FOLD + RAMP + 25 + hold_steps "
                         f"({env.cfg.success.hold_steps}) <= min(--steps, episode length) = "
                         f"{min(args.steps, env.cfg.episode_length)}; shorten them or raise --steps")
    phases = ({"crouch": (fold - 20, fold), "ramp and settle": (fold, settle_end), "standing": (settle_end, args.steps)}
              if args.from_crouch is not None else {})
    phase_sums = {k: np.zeros(len(REWARD_TERMS) + 1) for k in phases}
    phase_steps = dict.fromkeys(phases, 0)
    any_success = False
    m = env.info["masses"].cpu().numpy().copy()  # this episode's trunk (with payload), hip, thigh, calf [kg]
    n, settle = env.num_envs, (fold + ramp if args.from_crouch is not None else args.steps // 4)
    sums, count = np.zeros((6, n)), np.zeros(n)
    longest = np.zeros(n, dtype=int)
    running = np.ones(n, dtype=bool)  # statistics of the first episode only (a success resets the world)
    succeeded = np.zeros(n, dtype=bool)
    for t in range(args.steps):
        frac = float(np.clip((t - fold + 1) / max(ramp, 1), 0.0, 1.0))
        # the PD target from q_init towards q_stand; recomputed each step for the "current" action reference
        _, _, reward, done, info = env.step(env.actions_for_pose(q_init + frac * (q_stand - q_init)))
        done, success = done.cpu().numpy(), info["successes"].cpu().numpy()
        for k, (a, b) in phases.items():
            if a <= t < b and not any_success:
                phase_sums[k] += np.append(info["reward_terms"].cpu().numpy().mean(axis=0), float(reward.mean()))
                phase_steps[k] += 1
        any_success |= bool(success.any())
        take = running & ~done & (t >= settle)
        rows = (info["stance_height"].cpu().numpy(), info["gravity"][:, 2].cpu().numpy(),
                env.foot_contact.numpy().sum(axis=1), env.trunk_contact.numpy(),
                np.linalg.norm(env.base_lin_vel.numpy(), axis=1), np.linalg.norm(env.base_ang_vel.numpy(), axis=1))
        for k, x in enumerate(rows):
            sums[k] += np.where(take, x, 0.0)
        count += take
        longest = np.where(running, np.maximum(longest, info["stand_count"].cpu().numpy()), longest)
        succeeded |= running & success
        running &= ~done
    longest = np.where(succeeded, env.cfg.success.hold_steps, longest)  # the success step resets the count
    h, g, f, tc, v, w_ = sums / np.maximum(count, 1)  # a world that succeeded within steps/4 has none (0)
    total = m[:, 0] + 4.0 * m[:, 1:].sum(axis=1)
    sc, nominal = env.cfg.success, env.spec.nominal_height
    start = f"held q_init for {fold} steps, ramped to q_stand over {ramp}, then " if args.from_crouch else ""
    print(f"{args.robot}, {args.randomization} randomization, {env.num_envs} worlds, {args.steps} steps, "
          f"{start}holding q_stand; "
          f"test: g_z <= {sc.max_gravity_z}, height >= {sc.min_height_fraction} x {nominal:.3f} m, "
          f">= {sc.min_feet_in_contact} feet, trunk free, still, {sc.hold_steps} steps")
    print("| total mass [kg] | trunk [kg] | thigh [kg] | base height [m] | x nominal | g_z | feet in contact | "
          "trunk contact | speed [m/s] | angular speed [rad/s] | longest stable stretch [steps] | success |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for w in np.argsort(total):
        print(f"| {total[w]:.1f} | {m[w, 0]:.1f} | {m[w, 2]:.2f} | {h[w]:.3f} | {h[w] / nominal:.2f} | {g[w]:.3f} | "
              f"{f[w]:.1f} | {tc[w]:.1f} | {v[w]:.3f} | {w_[w]:.3f} | {longest[w]} | "
              f"{'yes' if succeeded[w] else 'no'} |")
    print(f"success: {int(succeeded.sum())} of {n} worlds")
    if args.from_crouch is not None:
        print(f"\nper-step reward, mean over worlds (k_c = {env.penalty_scale:.3f} on the curriculum terms):")
        print("| term | " + " | ".join(f"{k} (steps {a}-{min(b, a + phase_steps[k]) - 1})"
                                       for k, (a, b) in phases.items()) + " |")
        print("|---|" + "---|" * len(phases))
        for j, name in enumerate((*REWARD_TERMS, "total")):
            print(f"| {name} | " + " | ".join(f"{phase_sums[k][j] / max(phase_steps[k], 1):+.5f}"
                                              for k in phases) + " |")


if __name__ == "__main__":
    main()
