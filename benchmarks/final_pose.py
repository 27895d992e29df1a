"""Where does a policy leave the robot? The pose behind a success rate of zero.

Runs a checkpoint from the paper's supine starts (the evaluation env of ``afr-newton evaluate``: mean
actions, Table III's ``payload`` randomization unless told otherwise), one episode per world, and prints
every ``--every`` steps the percentiles over worlds of the base height (as a fraction of the robot's
nominal standing height), g_z, feet in contact, trunk contact and the squared joint distance to the stand
pose ||q - q_stand||^2, against each part of the stable-standing test (``SuccessCfg``). Worlds that
succeeded are reset by the env, so the table covers the first episode only until then; the last lines
give the mean joint offset q - q_stand per joint at the last step (policy order), the median base angular
speed about the world axes and about the base's own roll / pitch / yaw axes, each leg's share of the last
``--window`` steps in contact (and the commonest sets of legs in contact), and how many worlds failed each
part of the test there, how many rest a hip, thigh or calf on the terrain, and how far the unloaded feet of
the worlds standing tall hang above the terrain straight below them. On single gaps, beams and
stones, a table per level gives the successes and failures and where their feet are at the end: on the
floor, on feature tops (the terrain's ``feature_height``) or between the two (in a gap, against a side).

``--sample`` draws the actions as training does (the policy's std times its exploration noise, correlated
as ``PPOCfg.noise_correlation`` says) instead of the mean: how the policy fares under the noise that the
training success rate, and so the terrain curriculum, sees.

    python benchmarks/final_pose.py runs/go1_afr/model_1000.pt --terrain flat --episodes 32
    python benchmarks/final_pose.py runs/go1_afr/model_1000.pt --terrain flat --episodes 32 --sample
"""

from __future__ import annotations

import argparse

import numpy as np

from afr_newton import quiet_warp

quiet_warp()

from afr_newton.env import FallRecoveryEnv  # noqa: E402
from afr_newton.evaluate import evaluation_env_cfg, load_policy, run_episodes  # noqa: E402
from afr_newton.exploration import exploration_noise  # noqa: E402
from afr_newton.runner import noise_correlation_of_checkpoint  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--terrain", nargs="+", default=["flat"])
    p.add_argument("--episodes", type=int, default=32, help="worlds per terrain")
    p.add_argument("--randomization", default="payload", choices=["table2", "payload", "none"])
    p.add_argument("--robot", default=None, help="zero-shot transfer: run the policy on another robot")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--every", type=int, default=50, help="print every this many steps")
    p.add_argument("--sample", action="store_true", help="sample actions with the training noise instead of the mean")
    p.add_argument("--window", type=int, default=100, help="steps before the last over which foot contacts are shared")
    args = p.parse_args()
    if args.every < 1 or args.episodes < 1 or args.window < 1:
        raise SystemExit(f"--every, --episodes and --window must be >= 1, got {args.every}, {args.episodes} "
                         f"and {args.window}")
    ac, cfg = load_policy(args.checkpoint, device=args.device)
    env = FallRecoveryEnv(evaluation_env_cfg(cfg.env, terrains=tuple(args.terrain), episodes=args.episodes,
                                             robot=args.robot, device=args.device, seed=args.seed,
                                             randomization=args.randomization))
    sc, spec = env.cfg.success, env.spec
    q_stand, q_init = np.asarray(spec.q_stand), np.asarray(spec.q_init)
    n = env.num_envs
    policy, actions = ac.act_inference, "mean actions"
    if args.sample:
        beta = noise_correlation_of_checkpoint(args.checkpoint)  # the training noise's, at its iteration
        noise = exploration_noise(n, env.num_actions, beta, env.torch_device)

        def policy(hist):
            return ac.sample(hist, noise.step()).actions

        actions = f"sampled actions (noise correlation {beta})"
    print(f"{args.checkpoint}: {env.cfg.robot}, terrains {', '.join(env.terrain.types)}, {n} worlds, supine starts, "
          f"{actions}; percentiles 10 / 50 / 90 over the worlds still in their first episode")
    print(f"test: height above the feet >= {sc.min_height_fraction} x nominal ({spec.nominal_height:.3f} m), "
          f"g_z <= {sc.max_gravity_z}, >= {sc.min_feet_in_contact} feet, trunk free, speed < {sc.max_lin_speed} m/s, "
          f"angular speed < {sc.max_ang_speed} rad/s, for {sc.hold_steps} steps")
    print("| step | worlds | height x nominal | g_z | feet in contact | trunk contact (share) | "
          "||q - q_stand||^2 [rad^2] |")
    print("|---|---|---|---|---|---|---|")
    last_step = env.max_episode_length - 2  # the step before the time-out resets every world
    pose = {}  # the last snapshot printed
    window_start = max(0, last_step + 1 - args.window)
    window_feet = []  # (n, 4) foot contacts of every world at each step of the window
    last_foot_z = np.zeros((n, 4))  # each world's foot heights at its last step in its first episode

    def pct(x):
        return " / ".join(f"{v:.2f}" for v in np.percentile(x, [10, 50, 90]))

    def snapshot(t, info, running):
        r = running.cpu().numpy()
        if not r.any():  # every world has finished its first episode (run_episodes stops here)
            print(f"| {t + 1} | 0 | | | | | |")
            pose.clear()
            return
        feet = env.foot_contact.numpy()  # (n, 4), 1 where a foot touches
        if t >= window_start:
            window_feet.append(feet > 0)
        last_foot_z[r] = env.foot_pos.numpy()[r][:, :, 2]  # a success's: the step before the one it succeeded on
        if (t + 1) % args.every and t != last_step:
            return
        pose["h"] = info["stance_height"].cpu().numpy()[r] / spec.nominal_height
        pose["gz"] = info["gravity"][:, 2].cpu().numpy()[r]
        pose["feet"] = feet.sum(axis=1)[r]
        pose["trunk"] = env.trunk_contact.numpy()[r]
        pose["legs"] = env.leg_contact.numpy()[r]
        pose["foot_xyz"] = env.foot_pos.numpy()[r]  # (worlds, 4, 3) foot sphere centres, world frame
        pose["foot_on"] = feet[r] > 0
        pose["v"] = np.linalg.norm(env.base_lin_vel.numpy()[r], axis=1)
        pose["w_xyz"] = env.base_ang_vel.numpy()[r]  # world frame
        pose["w"] = np.linalg.norm(pose["w_xyz"], axis=1)
        pose["w_base"] = env.obs.numpy()[r, 0:3] / env.cfg.obs_scales.ang_vel  # o_t holds omega_b * scale
        pose["running"] = r
        pose["q"] = env.obs.numpy()[r, 6:18] / env.cfg.obs_scales.dof_pos + q_init  # o_t holds (q - q_init) * scale
        d2 = ((pose["q"] - q_stand) ** 2).sum(axis=1)
        print(f"| {t + 1} | {int(r.sum())} | {pct(pose['h'])} | {pct(pose['gz'])} | {pct(pose['feet'])} | "
              f"{pose['trunk'].mean():.2f} | {pct(d2)} |")

    episodes = run_episodes(env, policy, torque_world=None, max_steps=last_step + 1, on_step=snapshot)
    rt = episodes.recovery_time[episodes.success]
    print(f"success: {int(episodes.success.sum())} of {n}"
          + (f", recovery time {np.mean(rt):.2f} s" if len(rt) else ""))
    if pose:
        print("mean q - q_stand at the last step [rad]:", np.round((pose["q"] - q_stand).mean(axis=0), 2).tolist())
        print("median |base angular velocity| at the last step, world x / y / z [rad/s]:",
              " / ".join(f"{v:.2f}" for v in np.median(np.abs(pose["w_xyz"]), axis=0)))
        print("median |base angular velocity| at the last step, base roll / pitch / yaw [rad/s]:",
              " / ".join(f"{v:.2f}" for v in np.median(np.abs(pose["w_base"]), axis=0)))
        legs = spec.leg_names
        feet = np.stack(window_feet)[:, pose["running"]]  # (steps, worlds still in their first episode, 4)
        print(f"foot contact share over steps {window_start + 1}-{last_step + 1} of those worlds, "
              f"{' / '.join(legs)}: " + " / ".join(f"{v:.2f}" for v in feet.mean(axis=(0, 1))))
        sets, counts = np.unique(feet.reshape(-1, 4), axis=0, return_counts=True)
        order = np.argsort(-counts)[:4]
        print("commonest sets of legs in contact there (share of world-steps):",
              ", ".join(f"{'+'.join(lg for lg, on in zip(legs, sets[k], strict=True) if on) or 'none'} "
                        f"{counts[k] / counts.sum():.2f}" for k in order))
        fails = {"height": pose["h"] < sc.min_height_fraction, "g_z": pose["gz"] > sc.max_gravity_z,
                 "feet": pose["feet"] < sc.min_feet_in_contact, "trunk": pose["trunk"] != 0,
                 "speed": pose["v"] >= sc.max_lin_speed, "angular speed": pose["w"] >= sc.max_ang_speed}
        print(f"worlds with a hip, thigh or calf on the terrain at the last step: {int(pose['legs'].sum())} of "
              f"{len(pose['legs'])} ({int((pose['legs'][fails['feet']] > 0).sum())} of the {int(fails['feet'].sum())} "
              "that fail the feet)")
        print("worlds failing each part of the test at the last step:",
              ", ".join(f"{k} {int(v.sum())} of {len(pose['h'])}" for k, v in fails.items()))
        tall = (pose["h"] >= sc.min_height_fraction)[:, None]
        off = ~pose["foot_on"] & tall  # unloaded feet of tall stances: how far would each have to reach?
        if off.any():
            xyz = pose["foot_xyz"].reshape(-1, 3)
            gap = (xyz[:, 2] - env.scene.foot_radius - env.terrain.surface_height(xyz[:, :2])).reshape(off.shape)
            print(f"unloaded feet of the worlds standing tall at the last step: {int(off.sum())}; their gap to the "
                  f"terrain below [m], percentiles 10 / 50 / 90: {pct(gap[off])} (loaded feet: median "
                  f"{np.median(gap[pose['foot_on'] & tall]):.3f}); within 3 cm: {(gap[off] < 0.03).mean():.2f}, "
                  f"over 10 cm: {(gap[off] > 0.10).mean():.2f}")
        type_of = env.info["terrain_types"].cpu().numpy()
        for k, name in enumerate(env.terrain.types):
            on_it = type_of == k
            if name in FEATURE_TERRAINS and np.unique(episodes.levels[on_it]).size > 1:
                print(f"{name}:")
                foot_table(episodes, pose, last_foot_z, env.cfg.terrain.feature_height, on_it)


FEATURE_TERRAINS = ("single_gaps", "beams", "sparse_stones", "dense_stones")  # tops at feature_height, a floor
FLOOR_Z = 0.10  # m: a foot centre below this is on the floor
TOP_BAND = 0.08  # m: a foot centre above feature_height - this is on a feature top


def foot_table(episodes, pose, foot_z, feature_height: float, terrain: np.ndarray) -> None:
    """Per level of one terrain (``terrain``: its worlds): successes and failures, where their feet are at the
    end (floor / feature tops / between, shares of feet), and how many failures rest a leg link on the
    terrain. Failures are the worlds still in their first episode at the last step."""
    running = pose["running"]  # worlds still in their first episode at the last step: the failures
    legs = np.zeros(len(running))
    legs[running] = pose["legs"]

    def where(z):
        if not z.size:
            return "-"
        floor, top = z < FLOOR_Z, z > feature_height - TOP_BAND
        return f"{floor.mean():.2f} / {top.mean():.2f} / {(~floor & ~top).mean():.2f}"

    print(f"per level, where the feet are at the end (share of feet on the floor z < {FLOOR_Z} m / on tops z > "
          f"{feature_height - TOP_BAND:.2f} m / between); failures: worlds still in their first episode")
    print("| level | worlds | successes | their feet floor / tops / between | failures | their feet | "
          "failures with a leg link on the terrain |")
    print("|---|---|---|---|---|---|---|")
    for lv in np.unique(episodes.levels[terrain]):
        sel = terrain & (episodes.levels == lv)
        ok, failed = sel & episodes.success, sel & running
        print(f"| {lv} | {int(sel.sum())} | {int(ok.sum())} | {where(foot_z[ok])} | {int(failed.sum())} | "
              f"{where(foot_z[failed])} | {int(legs[failed].sum())} |")


if __name__ == "__main__":
    main()
