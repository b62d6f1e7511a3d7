"""Benchmark: where a PPO fine-tune of the generalist spends its time, in float32 and bfloat16, on 1 and 2 threads.

    .venv/bin/python benchmarks/learner_speed.py [--fleets 256] [--repeats 3] [--threads 1 2]

The generalist's model (attention over K = 8 neighbours, hidden layers 256,
256, the plan observed) on the task mixture of ``train-families`` with
``--fleets`` fleets, as ``benchmarks/generalist.py`` fine-tunes it. For each
thread count and each :data:`training.precision.PRECISIONS`, in one process:
one rollout of PPO's ``n_steps`` (the env stepping, the policy acting) and one
PPO update over it (``n_epochs`` passes of minibatches: forward, backward,
Adam), each timed ``--repeats`` times. Prints the medians, agent-steps a second
of a rollout plus its update (what bounds a fine-tune), and each row's ratio to
float32 on one thread.

Run it alone: on a shared machine the rows move with the other load.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from cascade_env import CascadeFormationConfig
from training.precision import PRECISIONS, training_precision
from training.sb3_models import make_model
from training.settings import PPOSettings
from training.tasks import fleet_counts, load_task_set, mixture_for


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fleets", type=int, default=256, help="fleets stepped side by side (the fine-tune's)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch's intra-op thread counts")
    args = parser.parse_args()
    if args.fleets < 1 or args.repeats < 1 or min(args.threads) < 1:
        raise SystemExit("--fleets, --repeats and --threads must be integers >= 1")
    from stable_baselines3.common.vec_env import VecMonitor

    tasks = load_task_set("train-families")
    config = CascadeFormationConfig(observe_plan=True, observe_last_action=False, n_neighbours=8,
                                    pop_observed="until_slot", terminate_on_collision=False)
    hp = PPOSettings.defaults()
    venv = VecMonitor(mixture_for(tasks, config, fleet_counts(tasks, args.fleets), "shared"))
    model = make_model(venv, 0, [256, 256], encoder="attention", encoder_width=64, config=config,
                       n_steps=hp.n_steps, batch_size=hp.batch_size, n_epochs=hp.n_epochs,
                       learning_rate=hp.finetune_learning_rate)
    _, callback = model._setup_learn(total_timesteps=10 ** 9, callback=None)  # as PPO.learn starts
    samples = model.n_steps * venv.num_envs
    print(f"one rollout: {samples} agent-steps ({venv.num_envs} followers over {args.fleets} fleets x "
          f"{model.n_steps} steps); update: {model.n_epochs} epochs of minibatches of {model.batch_size}")
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        for precision in PRECISIONS:
            collect, update = [], []
            with training_precision(model.policy, precision):
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    model.collect_rollouts(venv, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
                    t1 = time.perf_counter()
                    model.train()
                    collect.append(t1 - t0)
                    update.append(time.perf_counter() - t1)
            c, u = statistics.median(collect), statistics.median(update)
            rows.append((threads, precision, c, u, samples / (c + u)))
    base = rows[0][4]
    print(f"{'threads':>7} {'precision':>9} {'rollout [s]':>11} {'update [s]':>10} {'agent-steps/s':>13} "
          f"{'x first row':>11}")
    for threads, precision, c, u, rate in rows:
        print(f"{threads:>7} {precision:>9} {c:>11.2f} {u:>10.2f} {rate:>13.0f} {rate / base:>11.2f}")


if __name__ == "__main__":
    main()
