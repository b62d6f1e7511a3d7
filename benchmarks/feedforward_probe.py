"""Diagnostic: does a learned policy's slot error come from the feed-forward it cannot see?

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/feedforward_probe.py [--policy pretrained:generalist]
        [--n-followers 8] [--formation grid] [--trajectory circle] [--trajectory-scale 0.6] [--episodes 16]

Plays ``--episodes`` seeded episodes (seeds 50000+) of one cell with the model's
own (filtered) actions, then the same episodes with an oracle feed-forward added
to them: each follower's slot reference command minus the leader's
(``core.slot_reference``; the expert's feed-forward, what ``observe_slot_motion``
shows), in normalized units. Prints the followers' final distance to their slots
(mean, max, share within the 5 cm tolerance) and the share of fleets all within
it, for both. If the error came from the missing feed-forward alone, the oracle
would remove it.
"""

from __future__ import annotations

import argparse

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import FormationTask
from training.model_policy import ModelPolicy
from training.registry import model_config
from training.sb3_models import load_model
from training.tasks import TaskCell, config_for

EVAL_SEED = 50_000


def final_errors_m(model, config: CascadeFormationConfig, episodes: int, oracle: bool) -> np.ndarray:
    """Each follower's distance to its slot at the end of ``episodes`` seeded episodes, ``(episodes, N)`` m."""
    task = FormationTask(config, episodes)
    task.reset(seeds=list(range(EVAL_SEED, EVAL_SEED + episodes)))
    policy = ModelPolicy(model, config, task.obs_dim, task=task)
    reference, paths, fleet = task.scenario.slot_reference, task.scenario.paths, task.fleet
    for _ in range(config.max_steps):
        action = policy(task.observe().reshape(episodes, -1)).reshape(episodes, config.n_followers, 2)
        if oracle:
            # Indexed first: flat_index grows the tables to the step, and rows() then reads them.
            slot_now = reference.flat_index(fleet.slot_key.T, fleet.step_count)  # (N, B)
            leader_now = paths.flat_index(fleet.path_of, fleet.step_count)[None]  # (1, B)
            slot_v, slot_omega = reference.rows(task.dtype)[3:]
            leader_v, leader_omega = paths.rows(task.dtype)[1]
            dv = (slot_v.take(slot_now) - leader_v.take(leader_now)) / config.v_max_m_s
            domega = (slot_omega.take(slot_now) - leader_omega.take(leader_now)) / config.omega_max_rad_s
            action = action + np.stack((dv.T, domega.T), axis=-1)
        task.step(action)
    return task.pos_err_m.astype(np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="pretrained:generalist", help="a saved model or pretrained:NAME")
    parser.add_argument("--n-followers", type=int, default=8)
    parser.add_argument("--formation", default="grid")
    parser.add_argument("--trajectory", default="circle")
    parser.add_argument("--trajectory-scale", type=float, default=0.6,
                        help="the path's size factor (give 1 with --trajectory straight, which has none)")
    parser.add_argument("--episodes", type=int, default=16)
    args = parser.parse_args()
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    try:
        config = config_for(TaskCell(args.n_followers, args.formation, args.trajectory, scale=args.trajectory_scale),
                            model_config(args.policy))
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    model = load_model(args.policy)
    tolerance_m = config.formation_tolerance_m
    cell = f"N{config.n_followers}-{config.formation}-{config.trajectory} x{config.trajectory_scale:g}"
    print(f"{args.policy} on {cell}, {args.episodes} episodes (seeds {EVAL_SEED}+), "
          f"slot_assignment={config.slot_assignment!r}")
    for oracle in (False, True):
        error_cm = final_errors_m(model, config, args.episodes, oracle) * 100.0
        print(f"{'with the oracle feed-forward' if oracle else 'its own actions':30s} final slot error "
              f"mean {error_cm.mean():5.2f} cm, max {error_cm.max():5.2f} cm; followers within "
              f"{tolerance_m * 100:g} cm {np.mean(error_cm < tolerance_m * 100):.2f}, fleets all within "
              f"{np.mean((error_cm < tolerance_m * 100).all(axis=1)):.2f}", flush=True)


if __name__ == "__main__":
    main()
