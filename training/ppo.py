"""PPO (stable-baselines3) on the batched views of the formation task.

``view="shared"`` trains one policy for all followers (parameter sharing: every
(fleet, follower) pair is an SB3 slot, so SB3 timesteps are agent-steps);
``view="central"`` trains the centralized ``CascadeFormation-v1`` policy (SB3
timesteps are env steps). Logs go to ``out/`` as CSV (``progress.csv``) and
TensorBoard (``out/tb``), checkpoints to ``out/checkpoints``.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig

from .precision import training_precision
from .records import (
    OBSERVATION_FIELDS,
    attach_training_record,
    check_model_config,
    recorded_observation,
    training_record,
)
from .registry import model_record
from .sb3_models import atomic_checkpoint_callback, load_model, make_model, make_vec_env, save_run
from .settings import PPOSettings
from .tasks import TaskSet, configs_for, fleet_counts, group_config, mixture_for, split_count, variant_groups

__all__ = ["train_ppo", "fit_critic", "hard_starts"]

_PPO_KEYS = ("learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range", "ent_coef",
             "vf_coef", "max_grad_norm", "use_sde", "sde_sample_freq")


def train_ppo(config: CascadeFormationConfig, out: str | Path, timesteps: int, seed: int = 0, init: str | None = None,
              progress_bar: bool = True, eval_episodes: int = 50, settings: PPOSettings | None = None,
              tasks: TaskSet | None = None, design: str | None = None, residual_scale: float = 1.0,
              init_observation_change: Sequence[str] = (), **overrides: Any) -> dict:
    """Train (or, with ``init``, fine-tune) PPO for ``timesteps``; saves ``out/model.zip``.

    ``settings`` (default: ``hyperparameters.json``'s) with ``overrides``, any
    field of :class:`~training.settings.PPOSettings` as a keyword: an unknown name
    or a value out of range raises ``ValueError`` naming it. The model, its
    checkpoints and ``out/training.json`` carry ``config`` and the settings
    (:func:`~training.records.training_record`), so ``evaluate`` and ``rollout``
    use them; a fine-tune's ``init`` must have been trained on the same
    observations (checked against its record where it has one), but for the
    observation fields named in ``init_observation_change``: a fine-tune that
    changes what some entries hold, the observation's size kept (its record
    says which, and their values in ``init``'s record).

    A fine-tune runs at ``finetune_learning_rate`` unless ``learning_rate`` is
    given, after :func:`fit_critic` has spent ``finetune_value_warmup_fraction``
    of ``timesteps`` on the value function alone. Before that it runs the
    starting model on ``finetune_hard_start_probe_episodes`` episodes (seeds from
    :data:`HARD_START_PROBE_SEED`) and starts ``finetune_hard_start_fraction`` of
    its training episodes from those it failed (:func:`hard_starts`; the probe's
    time counts in ``train_wall_s``). With ``finetune_imitation_steps`` > 0 it
    also fits the actor, after each PPO update, to the expert's actions on the
    near-contact states its rollouts visit
    (:class:`~training.expert_imitation.ExpertImitation`). With
    ``train_through_collisions`` (the default) training episodes do not end at a
    collision; the evaluation's do, as ``config`` says.

    ``tasks`` (a :class:`~training.tasks.TaskSet`) trains on all its cells at
    once, ``config`` their base: the ``n_fleets`` fleets are spread over the
    cells, or a redraw set's sub-batches (:func:`~training.tasks.fleet_counts`), in one task mixture, each
    cell's sub-batch with its own staggered first episodes and, for a
    fine-tune, its own hard starts (the probe's episodes spread over the cells
    too); the validation's ``eval_episodes`` are spread likewise, and the
    record holds the set. The expert imitation of a fine-tune
    (``finetune_imitation_steps`` > 0) asks each cell's (or sub-batch's) own expert.

    ``design="residual"`` (:mod:`training.residual`) learns a correction, bounded by
    ``residual_scale``, to the VR law, starting from exactly zero; a fine-tune keeps
    its model's design (``design`` ``None``: the model's record's; from scratch, ``pure``).
    """
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from .residual import (
        DESIGNS,
        ResidualVecEnv,
        check_residual_scale,
        design_entries,
        record_design,
        zero_correction,
    )

    if isinstance(timesteps, bool) or not isinstance(timesteps, int) or timesteps < 1:
        raise ValueError(f"timesteps must be an integer >= 1, got {timesteps!r}")
    if isinstance(init_observation_change, str) or not all(isinstance(n, str) for n in init_observation_change):
        raise ValueError("init_observation_change must be a sequence of observation field names (such as "
                         f"('plan_error',)), got {init_observation_change!r}")
    unknown = sorted(set(init_observation_change) - set(OBSERVATION_FIELDS))
    if unknown:
        raise ValueError(f"init_observation_change: {unknown} are not observation fields; they are "
                         f"{list(OBSERVATION_FIELDS)}")
    if init_observation_change and init is None:
        raise ValueError(f"init_observation_change={list(init_observation_change)} changes what a model to "
                         "fine-tune observed: give init")
    hp = (settings or PPOSettings.defaults()).replace(**overrides)
    configs = [config] if tasks is None else configs_for(tasks, config, None if init is not None else hp.view)
    if design is not None and design not in DESIGNS:
        raise ValueError(f"design must be one of {list(DESIGNS)} (or None: a fine-tune's model's own), got {design!r}")
    if design == "residual":
        residual_scale = check_residual_scale(residual_scale)

    def _residual(view_env):
        # A residual design steps corrections to the VR law (decided below for a fine-tune).
        return ResidualVecEnv(view_env, residual_scale) if design == "residual" else view_env

    out = Path(out)
    ppo_kwargs = {k: getattr(hp, k) for k in _PPO_KEYS}
    if init is not None and "learning_rate" not in overrides:
        # A fine-tune starts from a policy precise to centimetres; at the from-scratch
        # rate PPO's first updates undo that precision.
        ppo_kwargs["learning_rate"] = hp.finetune_learning_rate
    # Training episodes go on through collisions (each step of overlap still costs
    # reward_collision): the near misses and the formation after them are the states
    # PPO learns least of when a collision ends the episode. Scores use ``config``.
    train_config = config.replace(terminate_on_collision=False) if hp.train_through_collisions else config
    hard_fraction, probe_episodes = hp.finetune_hard_start_fraction, hp.finetune_hard_start_probe_episodes
    steps, batch = hp.finetune_imitation_steps, hp.finetune_imitation_batch_size
    hard = None
    t0 = time.perf_counter()
    imitation = None
    if init is not None:
        # The saved model decides the view (shared or central) by its observation shape.
        from cascade_env.core.task import observation_layout

        from .sb3_models import model_view

        found = model_record(init)
        if found is not None:
            check_model_config(found[0], config, f"the model to fine-tune ({found[1]})", init_observation_change)
            trained = recorded_observation(found[0], found[1])
            changed = {name: trained[name] for name in init_observation_change}
        elif init_observation_change:
            raise ValueError(f"init_observation_change={list(init_observation_change)}: the model to fine-tune "
                             f"({init}) has no training record to say what it observed")
        probe = load_model(init)
        own_design, own_scale = record_design(found[0] if found is not None else None)
        if design is not None and design != own_design:
            raise ValueError(f"design={design!r}, but the model to fine-tune ({init}) is a {own_design} design: a "
                             "fine-tune keeps its model's design; leave design out")
        design, residual_scale = own_design, own_scale
        view = model_view(probe, configs[0], len(observation_layout(config)))
        if init_observation_change and found[0].get("observation_dim") != len(observation_layout(config)):
            raise ValueError(f"init_observation_change={list(init_observation_change)}: the model to fine-tune "
                             f"({init}) observes {found[0].get('observation_dim')} entries, this config "
                             f"{len(observation_layout(config))}: a change of what entries hold must keep their number")
        if "view" in overrides and overrides["view"] != view:
            raise ValueError(f"view={overrides['view']!r}, but the model to fine-tune ({init}) is a {view} policy: "
                             "a fine-tune keeps its model's view; leave view out")
        own_sde = kept_exploration(probe, overrides.get("use_sde"), init)
        hp = hp.replace(view=view, use_sde=own_sde, **_model_encoder(probe))
        ppo_kwargs["use_sde"] = own_sde
        if tasks is not None:
            configs_for(tasks, config, view)  # a central model: one team size
        pools = None
        if hard_fraction and probe_episodes:
            # The starting model's failures are rare: a fine-tune sees a handful, too few
            # to learn from, unless it replays them
            # (training.episode_starts.StartPool).
            counts = [probe_episodes] if tasks is None else split_count(probe_episodes, len(tasks))
            if tasks is None:
                pools = [hard_starts(probe, configs[0], counts[0])]
            else:  # each cell's own starts, a redraw group's cells probed as one batch
                groups = variant_groups(tasks)
                pools = [np.empty((0, c.n_followers, 3)) for c in configs]
                for group in groups:
                    found = hard_starts_of_cells(probe, [configs[i] for i in group], group_config(
                        [tasks.cells[i] for i in group], config), [counts[i] for i in group])
                    for i, starts in zip(group, found):
                        pools[i] = starts
                if tasks.redraw:  # one pool per sub-batch: its cells' starts
                    pools = [np.concatenate([pools[i] for i in group]) for group in groups]
            hard = sum(len(p) for p in pools)
        venv = VecMonitor(_residual(_training_view(train_config, view, hp, tasks, pools, hard_fraction)))
        # PPO.load applies these over the saved settings before building the model.
        model = load_model(init, venv, **ppo_kwargs)
        model.set_random_seed(seed)  # PPO.load leaves torch's, numpy's and the env's seeds as they were
    else:
        view = hp.view
        venv = VecMonitor(_residual(_training_view(train_config, view, hp, tasks)))
        model = make_model(venv, seed, list(hp.net_arch), hp.log_std_init, encoder=hp.encoder,
                           encoder_width=hp.encoder_width, config=configs[0], **ppo_kwargs)
        if design == "residual":
            zero_correction(model)
    if design == "residual" and steps and init is not None:
        raise ValueError(f"finetune_imitation_steps={steps}: the fine-tune's expert imitation fits whole actions, "
                         "and a residual model's are corrections; set it to 0")
    record = training_record("ppo", config, hp, tasks=tasks, seed=seed, timesteps=timesteps,
                             init=None if init is None else str(init),
                             **({"init_observation_change": changed} if init_observation_change else {}),
                             **design_entries(design or "pure", residual_scale))
    attach_training_record(model, record)  # in the model and every checkpoint
    out.mkdir(parents=True, exist_ok=True)
    # SB3's logs (progress.csv, the TensorBoard events) go to a hidden folder of this run, published with
    # the model and its record (save_run): an interrupted run leaves the previous run's set as it was.
    with _staged_logs(out) as logs:
        model.set_logger(configure(str(logs), ["csv", "tensorboard"]))
        callbacks = [atomic_checkpoint_callback(save_freq=max(hp.checkpoint_every_steps // venv.num_envs, 1),
                                                save_path=out / "checkpoints", name_prefix="ppo")]
        if init is not None and steps:
            from .expert_imitation import ExpertImitation

            imitation = ExpertImitation(train_config, steps, batch, hp.finetune_imitation_learning_rate, seed)
            callbacks.append(imitation)
        callback = CallbackList(callbacks)
        warmup = int(hp.finetune_value_warmup_fraction * timesteps) if init is not None else 0
        with training_precision(model.policy, hp.train_precision):  # rollouts and updates alike
            if warmup:
                fit_critic(model, warmup, hp.finetune_value_warmup_epochs, hp.finetune_value_warmup_learning_rate,
                           callback=callback, progress_bar=progress_bar)
            model.learn(total_timesteps=timesteps - warmup, callback=callback, progress_bar=progress_bar,
                        reset_num_timesteps=init is None and not warmup)
        wall = time.perf_counter() - t0
        model.logger.close()
        save_run(out, model, record, logs=logs)  # the model, its record and its logs: whole or not at all
        result = {"view": view, "timesteps": int(model.num_timesteps), "value_warmup_timesteps": warmup,
                  "train_wall_s": wall, "model": str(out / "model.zip"),
                  "train_terminate_on_collision": train_config.terminate_on_collision,
                  "hard_starts": 0 if hard is None else hard,
                  "hard_start_fraction": hard_fraction if hard else 0.0,
                  "imitation_samples": 0 if imitation is None else imitation.samples}
        if tasks is not None:
            result["tasks"] = tasks.name
        if eval_episodes:
            if tasks is None:
                from .evaluation import evaluate_batched

                result["evaluation"] = evaluate_batched(config, model, eval_episodes, seed=10_000 + seed)["summary"]
            else:
                from .task_evaluation import validation_summary

                result["evaluation"] = validation_summary(model, tasks, config, eval_episodes, 10_000 + seed)
        return result


def kept_exploration(model, asked: bool | None, init: str | Path) -> bool:
    """A fine-tune's ``use_sde``: its model's own, as gSDE changes the policy's parameters (its exploration weights).

    ``asked``: the ``use_sde`` the settings were given, ``None`` where none; the other
    than the model's raises ValueError naming it.
    """
    own = bool(getattr(model, "use_sde", False))
    if asked is not None and asked != own:
        raise ValueError(f"use_sde={asked!r}, but the model to fine-tune ({init}) was trained with use_sde={own}: a "
                         "fine-tune keeps its model's exploration; leave use_sde out")
    return own


@contextmanager
def _staged_logs(out: Path) -> Iterator[Path]:
    """A hidden folder in ``out`` for a run's logs until they are published; removed whatever happens."""
    logs = Path(tempfile.mkdtemp(prefix=".logs.", suffix=".tmp", dir=out))
    try:
        yield logs
    finally:
        shutil.rmtree(logs, ignore_errors=True)


def _model_encoder(model) -> dict[str, Any]:
    """The ``encoder`` and ``encoder_width`` settings of a built model: what a fine-tune of it records."""
    kwargs = getattr(model, "policy_kwargs", None) or {}
    extractor = kwargs.get("features_extractor_class")
    if extractor is not None and extractor.__name__ == "NeighbourAttentionExtractor":
        return {"encoder": "attention", "encoder_width": int(kwargs["features_extractor_kwargs"]["width"])}
    return {"encoder": "mlp"}


def _training_view(train_config: CascadeFormationConfig, view: str, hp: PPOSettings, tasks: TaskSet | None,
                   pools: list[np.ndarray] | None = None, pool_fraction: float = 0.0):
    """PPO's batched view: ``config``'s (``make_vec_env``), or the task mixture of ``tasks`` on it.

    ``pools`` (one per task; the one of ``config`` without tasks) are the hard
    starts, each replayed in ``pool_fraction`` of its task's autoresets where it is not empty.
    """
    def pool_of(k: int) -> tuple[np.ndarray | None, float]:
        pool = None if pools is None or not len(pools[k]) else pools[k]
        return pool, (pool_fraction if pool is not None else 0.0)

    if tasks is None:
        pool, fraction = pool_of(0)
        return make_vec_env(train_config, view, hp.n_fleets, hp.stagger_first_episodes, start_pool=pool,
                            start_pool_fraction=fraction, crowded_start_fraction=hp.crowded_start_fraction,
                            crowded_start_area_min=hp.crowded_start_area_min)
    from .episode_starts import training_episode_hooks

    def hooks(k: int, _config: CascadeFormationConfig):
        pool, fraction = pool_of(k)
        return training_episode_hooks(hp.stagger_first_episodes, pool, fraction, hp.crowded_start_fraction,
                                      hp.crowded_start_area_min)

    return mixture_for(tasks, train_config, fleet_counts(tasks, hp.n_fleets), view, episode_hooks=hooks)


# Probe episodes for hard starts are seeded from here: apart from the validation
# (10000 + seed) and the benchmarks' held-out (50000+) episodes.
HARD_START_PROBE_SEED = 100_000


def hard_starts(policy: Any, config: CascadeFormationConfig, episodes: int,
                seed: int = HARD_START_PROBE_SEED) -> np.ndarray:
    """Initial follower poses ``(k, N, 3)`` of the episodes ``policy`` fails.

    Runs ``episodes`` episodes of ``config`` seeded ``seed + i`` (as
    :func:`~training.evaluation.evaluate_batched` does) and returns the starts
    of those not ending in success (a collision, or not in formation at the
    end), as ``FormationTask.reset(initial_poses=...)`` takes them.
    """

    from .evaluation import evaluate_batched

    return _failed_starts(config, evaluate_batched(config, policy, episodes, seed=seed)["episodes"])


def hard_starts_of_cells(policy: Any, configs: list[CascadeFormationConfig], batch_config: CascadeFormationConfig,
                         episodes: list[int], seed: int = HARD_START_PROBE_SEED) -> list[np.ndarray]:
    """:func:`hard_starts` of every config, ``episodes[k]`` of config ``k``, the configs probed as one batch.

    ``batch_config`` draws the configs (a redraw group's cells) as its variants
    (``training.tasks.group_config``); they run as one batch
    (:func:`~training.evaluation.evaluate_cells_batched`: the same episodes as one
    by one, to its rounding), a cell of 0 episodes giving no starts. One batch
    steps as many envs as all the cells, where one by one steps a few envs for
    every cell's episode length.
    """
    if len(configs) == 1:
        return [hard_starts(policy, configs[0], episodes[0], seed)]
    from .evaluation import evaluate_cells_batched

    starts = [np.empty((0, c.n_followers, 3)) for c in configs]
    probed = [k for k, n in enumerate(episodes) if n > 0]
    if probed:
        results = evaluate_cells_batched([configs[k] for k in probed], batch_config, policy,
                                         [episodes[k] for k in probed], seed)
        for k, result in zip(probed, results):
            starts[k] = _failed_starts(configs[k], result["episodes"])
    return starts


def _failed_starts(config: CascadeFormationConfig, rows: list[dict]) -> np.ndarray:
    """The initial follower poses ``(k, N, 3)`` of the evaluated episodes ``rows`` that did not succeed."""
    from cascade_env.core.task import FormationTask

    failed = [row["seed"] for row in rows if not row["success"]]
    if not failed:
        return np.empty((0, config.n_followers, 3))
    # The failed episodes' starts, drawn again the way the evaluation drew them.
    task = FormationTask(config, len(failed))
    task.reset(seeds=failed)
    return task.fleet.follower_pose.copy()


def fit_critic(model, timesteps: int, n_epochs: int, learning_rate: float, **learn_kwargs: Any) -> None:
    """Run PPO for ``timesteps`` with every parameter but the value function's frozen.

    A model from behaviour cloning or DAgger has a fitted actor and an untrained
    critic; PPO's advantages from that critic are noise, and its first updates
    move the imitation's policy for the worse; after this warm-up the critic
    explains the returns and PPO improves the policy. The rollouts are the imitation
    policy's own, so they count as training steps. ``n_epochs`` and
    ``learning_rate`` apply to the warm-up only.

    Each update is PPO's own (:meth:`PPO.train`'s minibatches, loss, gradient
    clipping and optimizer step) with the actor frozen, where only the value term
    of the loss has a gradient; so it computes that term alone
    (:func:`_train_critic`): the critic's forward and backward, not the actor's,
    for the same step.
    """
    policy = model.policy
    critic = {id(p) for p in [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]}
    frozen = [p for p in policy.parameters() if id(p) not in critic and p.requires_grad]
    saved_epochs, saved_schedule = model.n_epochs, model.lr_schedule
    for p in frozen:
        p.requires_grad_(False)
    model.n_epochs, model.lr_schedule = int(n_epochs), lambda _progress: float(learning_rate)
    # For the warm-up, the model's class is one whose train() is _train_critic: an instance
    # attribute would be saved (and fail to pickle) with any checkpoint taken meanwhile.
    algo = type(model)
    model.__class__ = type(f"{algo.__name__}CriticWarmUp", (algo,), {"train": _train_critic})
    try:
        model.learn(total_timesteps=timesteps, reset_num_timesteps=False, **learn_kwargs)
    finally:
        model.__class__ = algo
        for p in frozen:
            p.requires_grad_(True)
        model.n_epochs, model.lr_schedule = saved_epochs, saved_schedule


def _train_critic(model) -> None:
    """:meth:`PPO.train` with the actor frozen: the value loss's update alone, on the same minibatches.

    With every actor parameter frozen, PPO's loss ``policy + ent_coef entropy +
    vf_coef value`` has a gradient in its value term only, so this is the same
    update: the same minibatches (the rollout buffer's ``get``, drawing the same
    permutation), ``vf_coef`` times the mean squared error to the returns, the
    gradient norm clipped to ``max_grad_norm`` and the optimizer's step. Not for a
    clipped value function (``clip_range_vf``), which the fine-tune does not use.
    """
    import torch as th
    from stable_baselines3.common.utils import explained_variance
    from torch.nn import functional as F

    if model.clip_range_vf is not None:
        raise ValueError("the critic warm-up takes an unclipped value function (clip_range_vf=None)")
    policy = model.policy
    policy.set_training_mode(True)
    model._update_learning_rate(policy.optimizer)
    value_losses = []
    for _ in range(model.n_epochs):
        for data in model.rollout_buffer.get(model.batch_size):
            values = policy.predict_values(data.observations).flatten()
            value_loss = F.mse_loss(data.returns, values)
            value_losses.append(value_loss.item())
            policy.optimizer.zero_grad()
            (model.vf_coef * value_loss).backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
            policy.optimizer.step()
        model._n_updates += 1
    buffer = model.rollout_buffer
    model.logger.record("train/value_loss", float(np.mean(value_losses)))
    model.logger.record("train/explained_variance",
                        float(explained_variance(buffer.values.flatten(), buffer.returns.flatten())))
    model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
