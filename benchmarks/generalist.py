"""Benchmark: one learned policy for every team size, formation and leader path, held out.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/generalist.py [--out runs/generalist]
        [--train train-grid-all-turns] [--train-eval SET] [--held-out held-out-wide]
        [--extrapolation held-out-extrapolation] [--factors held-out-factors]
        [--encoder mlp|attention] [--encoder-width 64] [--n-neighbours K] [--design pure|residual]
        [--residual-scale 1.0] [--dart 0.0] [--iterations 4] [--episodes-per-iteration 256]
        [--epochs-per-iteration 2] [--beta-decay 0.5] [--net-arch 256,256] [--finetune-timesteps 6000000 ...]
        [--finetune-fleets 256] [--imitation-steps 0] [--init MODEL] [--value-warmup 0.3] [--smoothness 0.5]
        [--tolerance-margin 0.0] [--finetune-env FIELD=VALUE ...]
        [--action-filter 0.8] [--eval-episodes 20] [--redraw] [--observe-slot-motion] [--seed 0]
        [--slot-assignment least_squares|optimal|index] [--plan-error vr|slot] [--pop-observed always|until_slot]
        [--init-observation-change FIELD ...] [--train-precision float32|bfloat16]
        [--crowded-start-fraction 0.0] [--crowded-start-area-min 0.4] [--skip dagger dagger-tables finetune]

The whole pipeline, each stage timed:

1. DAgger on the training task set (one task mixture per iteration, each
   sub-batch labelled by its own vectorized expert), observing the cascade plan
   and not its own last action, as imitation needs. One sub-batch per cell, or
   with ``--redraw`` (always for ``train-families``, the procedural formations and
   paths) one per team size whose episodes re-draw their formation and path.
   ``--encoder attention`` reads the ``--n-neighbours`` nearest robots as a set
   (:class:`training.encoders.NeighbourAttentionExtractor`); ``--dart STD`` drives the
   expert's fleets with noisy actions, labelled with its clean ones;
   ``--design residual`` learns a bounded correction to the VR law
   (:mod:`training.residual`), a different design from the pure policy;
2. a PPO fine-tune of DAgger's last iterate on the same mixture, its reward's
   action-rate term (``reward_smoothness``) raised to ``--smoothness`` so that
   PPO does not buy speed with jerky control, and ``--tolerance-margin`` paying
   for room inside the 5 cm / 5 degree tolerance (``reward_tolerance_margin``),
   and with ``--imitation-steps`` the actor fitted after each update to the
   expert's actions on the near-contact states it visits (each cell's own expert);
   with several ``--finetune-timesteps``, one fine-tune after another, each
   from the last one's model, its hard starts probed again from that model's
   failures; the fine-tuned model's record then holds the deployment low-pass
   ``--action-filter`` (``u = alpha u_prev + (1 - alpha) pi(o)``,
   :class:`training.model_policy.ModelPolicy`), with which it is scored and shipped;
3. the per-cell tables (:func:`training.task_evaluation.evaluate_tasks`) of both
   learners and the expert on the same seeded episodes (seeds 50000+) of the
   training cells (``--train-eval``: the training set where it is the named grid,
   its named cells ``train-grid-all-turns`` for the families), the held-out cells,
   the extrapolation cells (N = 24) and one held-out factor at a time, as JSON and
   heat maps, and per-axis tables (:func:`training.task_evaluation.axis_table`) of
   the held-out ones.

``--train-precision bfloat16`` trains the policy's encoder and hidden layers in
bfloat16 (:mod:`training.precision`), its heads and saved models float32; with
``OMP_NUM_THREADS=2`` the updates use both cores.

Targets: on training cells >= 0.95 of the expert's success with collisions
<= 0.5 %; on held-out cells >= 0.90 of it with collisions <= 1 %; the fine-tune
faster to formation than the expert in >= 80 % of the cells; the shipped
policy's control TV <= 2x the expert's; the whole run within 60 minutes.
Prints each stage's wall time and samples and the targets met or short.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env import CascadeFormationConfig
from cascade_env.core import options
from cascade_env.core.config import PLAN_ERRORS, POP_OBSERVATIONS, SLOT_ASSIGNMENTS
from cascade_env.io import write_json_atomic
from training.dagger import train_dagger
from training.model_policy import check_action_filter_alpha, write_action_filter
from training.ppo import train_ppo
from training.precision import PRECISIONS
from training.settings import DAggerSettings, PPOSettings
from training.task_evaluation import (
    axis_table,
    draw_task_heatmap,
    evaluate_tasks,
    format_axis_table,
    format_task_table,
    write_task_table,
)
from training.tasks import held_out_factors_in, load_task_set, overlap

_DEFAULT_ASSIGNMENT = CascadeFormationConfig().slot_assignment  # the env's own default
#: What --finetune-env may set: the config's reward group, as declared.
_REWARD_FIELDS = [f.name for f in options.declared(CascadeFormationConfig) if f.metadata["group"] == "reward"]

#: PPO's settings' help, as declared (training.settings).
_PPO_HELP = {f.name: f.metadata["help"] for f in dataclasses.fields(PPOSettings)}
#: PPO's settings this script passes to every fine-tune stage, each a flag of its own.
_PPO_FLAGS = ("crowded_start_fraction", "crowded_start_area_min")

EVAL_SEED = 50_000  # the table's episodes: apart from training's and validation's seeds


def targets(table: dict, held_out: bool) -> dict[str, Any]:
    """The issue's targets on one table: success ratio and collision rate over its cells."""
    cells, overall = table["cells"], table["overall"]
    ratio = overall["mean_success"] / max(overall["mean_success_expert"], 1e-12)
    collision = overall["mean_collision"]
    # Over every cell: one where the policy never forms counts as not faster (the table's own
    # fraction_faster_to_formation counts only the cells where both form).
    faster = [c for c in cells if (c["vs_expert"]["time_to_formation"] or np.inf) < 1.0]
    tv = overall["mean_control_tv_vs_expert"]
    need_ratio, need_collision = (0.90, 0.01) if held_out else (0.95, 0.005)
    return {"success_vs_expert": ratio, "success_target": need_ratio, "success_met": ratio >= need_ratio,
            "collision_rate": collision, "collision_target": need_collision,
            "collision_met": collision <= need_collision,
            "faster_share": len(faster) / len(cells), "control_tv_vs_expert": tv,
            "tv_met": tv is not None and tv <= 2.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/generalist")
    parser.add_argument("--train", default="train-grid-all-turns",
                        help="the training task set (preset or file; train-families: the procedural families)")
    parser.add_argument("--train-eval", default=None,
                        help="the training cells scored (default: the training set, or train-grid-all-turns, the "
                             "families' named cells, where it has over 100 cells)")
    parser.add_argument("--held-out", default="held-out-wide", help="the held-out task set (preset or file)")
    parser.add_argument("--extrapolation", default="held-out-extrapolation",
                        help="cells reported past the held-out sizes (N = 24); 'none' to skip")
    parser.add_argument("--factors", default="held-out-factors",
                        help="one held-out factor at a time, reported; 'none' to skip")
    parser.add_argument("--encoder", default="mlp", choices=["mlp", "attention"])
    parser.add_argument("--encoder-width", type=int, default=64)
    parser.add_argument("--n-neighbours", type=int, default=None,
                        help="the nearest robots observed (the config's n_neighbours; default the env's)")
    parser.add_argument("--design", default="pure", choices=["pure", "residual"],
                        help="pure: the policy's action is the command; residual: a bounded correction to the VR law")
    parser.add_argument("--residual-scale", type=float, default=1.0)
    parser.add_argument("--dart", type=float, default=0.0,
                        help="DAgger's DART noise on the expert's driving actions (std, normalized units)")
    parser.add_argument("--tolerance-margin", type=float, default=0.0,
                        help="reward_tolerance_margin of the fine-tune's env (pays for room inside the tolerance)")
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--episodes-per-iteration", type=int, default=256,
                        help="DAgger's fleets per iteration, spread over the training cells")
    parser.add_argument("--epochs-per-iteration", type=int, default=2,
                        help="DAgger's passes over all its data at each iteration")
    parser.add_argument("--beta-decay", type=float, default=0.5,
                        help="DAgger: the expert drives a fleet with probability beta_decay ** iteration")
    parser.add_argument("--net-arch", default="256,256")
    parser.add_argument("--finetune-timesteps", type=int, nargs="+", default=[6_000_000], metavar="STEPS",
                        help="the fine-tune's agent-steps; several values: one fine-tune after another, each from "
                             "the last one's model with its hard starts probed again, the critic's warm-up in the "
                             "first only (stages finetune_1, ..., the last in finetune)")
    parser.add_argument("--finetune-lr", type=float, default=3e-5)
    parser.add_argument("--init", default=None, metavar="MODEL",
                        help="the model the fine-tune starts from (default: this run's DAgger's last iterate, "
                             "OUT/dagger/last.zip); another run's fine-tuned model continues its fine-tune")
    parser.add_argument("--value-warmup", type=float, default=None, metavar="FRACTION",
                        help="the fine-tune's steps spent on the critic alone (finetune_value_warmup_fraction; "
                             "default the settings', 0.3; 0 for a model whose critic is trained already)")
    parser.add_argument("--imitation-steps", type=int, default=0, metavar="STEPS",
                        help="the fine-tune's expert imitation: Adam steps after each PPO update fitting the actor to "
                             "the expert's actions on the near-contact states it visits (finetune_imitation_steps; "
                             "0: none)")
    parser.add_argument("--finetune-fleets", type=int, default=256,
                        help="the fine-tune's fleets, spread over the training cells")
    parser.add_argument("--smoothness", type=float, default=0.5,
                        help="reward_smoothness of the fine-tune's env (the env's default is 0.05)")
    parser.add_argument("--finetune-env", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="fields of the config's reward group for the fine-tune's env besides --smoothness "
                             f"(for example reward_in_formation=2.0 or team_reward=true): {_REWARD_FIELDS}")
    parser.add_argument("--action-filter", type=float, default=0.8,
                        help="the fine-tuned model's deployment low-pass coefficient in [0, 1) (0: none)")
    parser.add_argument("--eval-episodes", type=int, default=20, help="episodes per cell of the table")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--redraw", action="store_true",
                        help="batch the training cells of one team size together, each episode re-drawing its "
                             "formation and path (the task set's redraw), rather than one sub-batch per cell")
    parser.add_argument("--slot-assignment", default=_DEFAULT_ASSIGNMENT, choices=list(SLOT_ASSIGNMENTS),
                        help="the config's slot_assignment, in training and in every table (the expert's too)")
    parser.add_argument("--observe-slot-motion", action="store_true",
                        help="the policy also observes its slot reference's speed and turn rate (the config's "
                             "observe_slot_motion)")
    parser.add_argument("--plan-error", default=CascadeFormationConfig.plan_error, choices=list(PLAN_ERRORS),
                        help="what the plan's last two observed entries hold (the config's plan_error)")
    parser.add_argument("--pop-observed", default=CascadeFormationConfig.pop_observed, choices=list(POP_OBSERVATIONS),
                        help="when the plan's P.O.P entries are observed (the config's pop_observed)")
    parser.add_argument("--init-observation-change", nargs="*", default=[], metavar="FIELD",
                        help="observation fields (such as plan_error) the fine-tune changes from its --init "
                             "model's, the observation's size kept")
    parser.add_argument("--train-precision", default=DAggerSettings.defaults().train_precision,
                        choices=list(PRECISIONS),
                        help="the arithmetic of the policy's body while DAgger and PPO train (training.precision)")
    for name in _PPO_FLAGS:  # their help declared with the settings
        parser.add_argument("--" + name.replace("_", "-"), type=float, default=None,
                            help=f"the fine-tune's {name}: {_PPO_HELP[name]} (default the settings', "
                                 f"{getattr(PPOSettings.defaults(), name):g})")
    parser.add_argument("--skip", nargs="*", default=[], choices=["dagger", "dagger-tables", "finetune"],
                        help="stages not run: DAgger, the DAgger model's tables, the fine-tune")
    args = parser.parse_args()
    try:
        check_action_filter_alpha(args.action_filter, "--action-filter")
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    short = [n for n in args.finetune_timesteps if n < 1]
    if short:
        raise SystemExit(f"--finetune-timesteps: each stage's agent-steps must be an integer >= 1, got {short}")
    ppo_flags = {name: getattr(args, name) for name in _PPO_FLAGS if getattr(args, name) is not None}
    try:
        PPOSettings.defaults().replace(**ppo_flags)
    except ValueError as exc:
        raise SystemExit(f"the fine-tune's settings: {exc}") from None
    out = Path(args.out)
    train, held = load_task_set(args.train), load_task_set(args.held_out)
    train = dataclasses.replace(train, redraw=args.redraw or train.redraw)
    train_eval = load_task_set(args.train_eval or (args.train if len(train) <= 100 else "train-grid-all-turns"))
    reported = {name: load_task_set(spec) for name, spec in (("extrapolation", args.extrapolation),
                                                            ("factors", args.factors)) if spec != "none"}
    for name, other in (("held-out", held), *reported.items()):
        shared = overlap(train, other)
        if shared:
            raise SystemExit(f"the {name} set shares cells with the training set: {[c.name for c in shared]}")
    leaked = {k: v for k, v in held_out_factors_in(train).items() if v}
    if leaked:
        print(f"note: the training set holds held-out factors {leaked}", flush=True)
    net_arch = [int(w) for w in args.net_arch.split(",")]
    config = CascadeFormationConfig(observe_plan=True, observe_last_action=False,
                                    observe_slot_motion=args.observe_slot_motion,
                                    slot_assignment=args.slot_assignment, plan_error=args.plan_error,
                                    pop_observed=args.pop_observed)
    if args.n_neighbours is not None:
        config = config.replace(n_neighbours=args.n_neighbours)
    finetune_env = {"reward_smoothness": args.smoothness}
    if args.tolerance_margin:
        finetune_env["reward_tolerance_margin"] = args.tolerance_margin
    for item in args.finetune_env:
        key, sep, value = item.partition("=")
        if not sep or key not in _REWARD_FIELDS:
            raise SystemExit(f"--finetune-env: expected FIELD=VALUE with FIELD one of the config's reward group "
                             f"{_REWARD_FIELDS}, got {item!r}")
        finetune_env[key] = options.parse_value(options.field_type(CascadeFormationConfig, key), value)
    try:
        finetune_config = config.replace(**finetune_env)
    except ValueError as exc:
        raise SystemExit(f"--finetune-env: {exc}") from None
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"train": train.to_dict(), "held_out": held.to_dict(), "args": vars(args),
                               "stages": {}, "tables": {}}
    t_start = time.perf_counter()

    def stage(name: str, wall: float, info: dict) -> None:
        results["stages"][name] = {"wall_s": wall, **info}
        write_json_atomic(out / "results.json", results)
        print(f"[{name}] wall {wall:.0f} s  " + "  ".join(f"{k} {v}" for k, v in info.items()), flush=True)

    if "dagger" not in args.skip:
        t0 = time.perf_counter()
        # One validation episode a cell selects DAgger's best iterate; past 100 cells that costs more
        # than it tells (the fine-tune starts from the last iterate either way).
        dagger = train_dagger(config, out / "dagger", iterations=args.iterations, seed=args.seed,
                              eval_episodes=len(train) if len(train) <= 100 else 0, tasks=train,
                              net_arch=net_arch, episodes_per_iteration=args.episodes_per_iteration,
                              epochs_per_iteration=args.epochs_per_iteration, beta_decay=args.beta_decay,
                              encoder=args.encoder, encoder_width=args.encoder_width, action_noise_std=args.dart,
                              design=args.design, residual_scale=args.residual_scale,
                              train_precision=args.train_precision)
        stage("dagger", time.perf_counter() - t0, {"samples": dagger["samples"],
                                                    "selected_iteration": dagger["selected_iteration"]})
    if "finetune" not in args.skip:
        init = args.init or str(out / "dagger" / "last.zip")
        stages = args.finetune_timesteps
        for i, steps in enumerate(stages):
            name = "finetune" if i == len(stages) - 1 else f"finetune_{i + 1}"
            t0 = time.perf_counter()
            # The critic's warm-up and a changed observation are the first stage's: the later ones go
            # on from a model trained on these observations, its critic fitted.
            warmup = args.value_warmup if i == 0 else 0.0
            changed = tuple(args.init_observation_change) if i == 0 else ()
            tuned = train_ppo(finetune_config, out / name, steps, seed=args.seed, init=init,
                              **({} if warmup is None else {"finetune_value_warmup_fraction": warmup}),
                              **ppo_flags,
                              init_observation_change=changed, progress_bar=False, eval_episodes=0,
                              learning_rate=args.finetune_lr, tasks=train,
                              finetune_hard_start_probe_episodes=min(10 * len(train), 1000),
                              finetune_imitation_steps=args.imitation_steps, n_fleets=args.finetune_fleets,
                              train_precision=args.train_precision)
            write_action_filter(out / name / "model.zip", args.action_filter)
            init = str(out / name / "model.zip")
            stage(name, time.perf_counter() - t0, {"timesteps": tuned["timesteps"],
                                                   "hard_starts": tuned["hard_starts"],
                                                   "imitation_samples": tuned["imitation_samples"],
                                                   # the stage's own steps: "timesteps" counts on
                                                   # from its init model's
                                                   "agent_steps_per_s": round(steps / tuned["train_wall_s"])})
    summary = {}
    first: dict[str, dict] = {}  # the first table of each split, whose expert figures the next one reuses
    for learner in ("dagger", "finetune"):
        model = out / learner / "model.zip"
        if not model.exists() or (learner == "dagger" and "dagger-tables" in args.skip):
            continue
        splits = [("train", train_eval), ("held_out", held)] + list(reported.items())
        for split, task_set in splits:
            if learner == "dagger" and split not in ("train", "held_out"):
                continue  # the extrapolation and one-factor tables: of the shipped stage only
            t0 = time.perf_counter()
            table = evaluate_tasks(str(model), task_set, config, episodes=args.eval_episodes, seed=EVAL_SEED,
                                   label=f"{learner} ({args.design}, {args.encoder})", expert_from=first.get(split))
            first.setdefault(split, table)
            name = f"{learner}_{split}"
            write_task_table(table, out / f"{name}.json")
            draw_task_heatmap(table, out / f"{name}.png")
            print(format_task_table(table), flush=True)
            axes = axis_table(table)
            write_json_atomic(out / f"{name}_axes.json", axes)
            print(format_axis_table(axes), flush=True)
            summary[name] = targets(table, held_out=split != "train")
            results["tables"][name] = summary[name]
            stage(f"evaluate {name}", time.perf_counter() - t0, {"cells": len(task_set)})
    results["total_wall_s"] = time.perf_counter() - t_start
    write_json_atomic(out / "results.json", results)
    print(json.dumps(summary, indent=1))
    print(f"total wall {results['total_wall_s']:.0f} s (target 3600 s)")


if __name__ == "__main__":
    main()
