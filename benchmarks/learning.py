"""Benchmark: learned policies against the expert, on fixed budgets.

    .venv/bin/python benchmarks/learning.py [--out runs/learning] [--ppo-timesteps 3000000]
        [--finetune-timesteps 2000000] [--finetune-lr 3e-5] [--eval-episodes 200] [--no-plan] [--last-action]
        [--seed S] [--skip bc dagger ppo finetune]

Trains BC (200 expert episodes), DAgger (10 iterations), PPO from scratch and PPO
fine-tuned from DAgger's last iterate on the default scenario. The imitation learners
(and the fine-tune, which starts from one) observe it the way imitation needs:
with the cascade plan (``observe_plan=True``; ``--no-plan`` drops it) and without
one's own last action (``observe_last_action=False``; ``--last-action`` keeps
it). PPO from scratch runs on the env's default config, as it comes. Scores each on the same seeded episodes as the
expert (success also at a 0.1 m tolerance), prints a table and writes
``results.json`` and learning curves (``curves_dagger.png``, ``curves_ppo.png``). Targets: BC >= 80 % of the
expert's success rate; DAgger >= 95 % of it with collision rate <= 1 %; PPO from
scratch >= 70 % success; PPO fine-tuned >= the expert's success with a shorter
mean time to formation.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

from cascade_env import CascadeFormationConfig
from cascade_env.io import write_json_atomic
from training.bc import train_bc
from training.dagger import train_dagger
from training.evaluation import evaluate_batched
from training.figures import plot_learning_curves
from training.ppo import train_ppo
from training.sb3_models import load_model

_RESULT_OF = {"bc": "bc", "dagger": "dagger", "ppo": "ppo", "finetune": "ppo_finetune"}


def _read_csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/learning")
    parser.add_argument("--ppo-timesteps", type=int, default=3_000_000)
    parser.add_argument("--finetune-timesteps", type=int, default=2_000_000,
                        help="the fine-tune's budget, its critic's warm-up included")
    parser.add_argument("--finetune-lr", type=float, default=3e-5,
                        help="PPO learning rate of the fine-tune (1e-4 lost the 0.05 m precision)")
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--no-plan", action="store_true", help="observe_plan=False")
    parser.add_argument("--last-action", action="store_true", help="observe_last_action=True")
    parser.add_argument("--skip", nargs="*", default=[], choices=list(_RESULT_OF),
                        help="stages not to run; their figures in OUT/results.json, if any, are kept")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    config = CascadeFormationConfig(observe_plan=not args.no_plan, observe_last_action=args.last_action)
    ppo_config = CascadeFormationConfig()
    eval_seed = 50_000  # held-out episodes, the same for every policy
    results: dict = {"config": {"observe_plan": config.observe_plan,
                                "observe_last_action": config.observe_last_action}, "policies": {}}
    # A partial run keeps the skipped learners' figures from the last run in OUT.
    previous, skipped = out / "results.json", {_RESULT_OF[stage] for stage in args.skip}
    kept = json.loads(previous.read_text())["policies"] if skipped and previous.exists() else {}

    def score(name: str, model_path: str | None, wall: float, extra: dict | None = None,
              on: CascadeFormationConfig = config) -> None:
        policy = "expert" if model_path is None else load_model(model_path)
        summary = evaluate_batched(on, policy, args.eval_episodes, seed=eval_seed, label=name)["summary"]
        loose = evaluate_batched(on.replace(formation_tolerance_m=0.1), policy, args.eval_episodes,
                                 seed=eval_seed)["summary"]
        results["policies"][name] = {**summary, "success_rate_at_0.1m": loose["success_rate"], "train_wall_s": wall,
                                     **(extra or {})}
        write_json_atomic(out / "results.json", results)
        print(f"{name:<14} success {summary['success_rate']:.3f} (at 0.1 m {loose['success_rate']:.3f})  "
              f"collision {summary['collision_rate']:.3f}  "
              f"t_form {summary['mean_time_to_formation_s']}  wall {wall:.0f} s", flush=True)

    score("expert", None, 0.0)
    results["policies"].update((name, row) for name, row in kept.items() if name in skipped)
    write_json_atomic(out / "results.json", results)
    if "bc" not in args.skip:
        t0 = time.perf_counter()
        bc = train_bc(config, out / "bc", episodes=200, seed=args.seed, eval_episodes=0)
        score("bc", bc["model"], time.perf_counter() - t0, {"samples": bc["samples"]})
    if "dagger" not in args.skip:
        t0 = time.perf_counter()
        # 100 validation episodes per iterate (seeds 10000+): model.zip is the best iterate.
        dagger = train_dagger(config, out / "dagger", iterations=10, seed=args.seed, eval_episodes=100)
        score("dagger", dagger["model"], time.perf_counter() - t0,
              {"samples": dagger["samples"], "selected_iteration": dagger["selected_iteration"]})
        rows = _read_csv(out / "dagger" / "curve.csv")
        plot_learning_curves({"success (100 validation episodes)": ([int(r["iteration"]) for r in rows],
                                                        [float(r["success_rate"]) for r in rows]),
                              "collision": ([int(r["iteration"]) for r in rows],
                                            [float(r["collision_rate"]) for r in rows])},
                             out / "curves_dagger.png", "DAgger iteration", "rate", "DAgger against the expert")
    curves = {}
    if "ppo" not in args.skip:
        t0 = time.perf_counter()
        # The env's own default config: PPO needs no plan, and observing its last action
        # makes the smoothness term of the reward a function of the observation.
        ppo = train_ppo(ppo_config, out / "ppo", args.ppo_timesteps, seed=args.seed, progress_bar=False,
                        eval_episodes=0)
        score("ppo", ppo["model"], time.perf_counter() - t0, {"timesteps": ppo["timesteps"]}, on=ppo_config)
    if "finetune" not in args.skip and (out / "dagger" / "last.zip").exists():
        t0 = time.perf_counter()
        # From DAgger's last iterate, not its best validated one: an early iterate, fitted
        # mostly on the expert's own states, can score best and still come apart under
        # PPO's exploration.
        tuned = train_ppo(config, out / "ppo_finetune", args.finetune_timesteps, seed=args.seed,
                          init=str(out / "dagger" / "last.zip"), progress_bar=False, eval_episodes=0,
                          learning_rate=args.finetune_lr)
        score("ppo_finetune", tuned["model"], time.perf_counter() - t0,
              {"timesteps": tuned["timesteps"], "hard_starts": tuned["hard_starts"]})
    for folder, label in (("ppo", "from scratch"), ("ppo_finetune", "fine-tuned from DAgger")):
        if (out / folder / "progress.csv").exists():
            rows = [r for r in _read_csv(out / folder / "progress.csv") if r.get("rollout/ep_rew_mean")]
            curves[label] = ([int(r["time/total_timesteps"]) for r in rows],
                             [float(r["rollout/ep_rew_mean"]) for r in rows])
    if curves:
        plot_learning_curves(curves, out / "curves_ppo.png", "SB3 timesteps (agent-steps)", "mean episode return",
                             "PPO, shared policy")
    expert = results["policies"]["expert"]
    print("\npolicy          success  vs expert  collision  t_form [s]  train wall [s]")
    for name, s in results["policies"].items():
        ratio = s["success_rate"] / expert["success_rate"] if expert["success_rate"] else float("nan")
        ttf = s["mean_time_to_formation_s"]
        print(f"{name:<14} {s['success_rate']:>8.3f} {ratio:>10.3f} {s['collision_rate']:>10.3f} "
              f"{'-' if ttf is None else f'{ttf:.1f}':>11} {s['train_wall_s']:>15.0f}")


if __name__ == "__main__":
    main()
