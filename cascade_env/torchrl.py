"""A native TorchRL env: B fleets as one batched ``EnvBase`` over :class:`~cascade_env.core.task.FormationTask`.

    from cascade_env.torchrl import make_env

    env = make_env(num_envs=256, n_followers=4, seed=0)  # any CascadeFormationConfig field as a keyword
    data = env.rollout(100, break_when_any_done=False)      # batch_size [256, 100]

What TorchRL's ``VmasEnv`` is for VMAS: one env of ``batch_size=[B]`` whose
followers are one agent group, ``"follower"`` (VMAS's ``"agents"``), stepped by
whole-array numpy with no Python loop over envs or agents. TorchRL (``torch``,
``torchrl``, ``tensordict``; the ``test`` extra) is imported by this module only:
``import cascade_env`` does not need it.

Keys, for ``B`` envs of ``N`` followers with observations of ``D`` entries
(:func:`~cascade_env.core.task.observation_layout`) and ``S = 6 (N + 1) + 3``:

* ``("follower", "observation")`` ``(B, N, D)`` float32 in ``[-10, 10]``: each follower's own.
* ``("follower", "action")`` ``(B, N, 2)`` float32 in ``[-1, 1]``: ``(v, omega)`` over
  ``(v_max_m_s, omega_max_rad_s)``; out of range is clipped, NaN or inf refused (ValueError).
* ``("follower", "reward")`` ``(B, N, 1)`` float32: the task's per-follower reward
  (computed in the config's dtype, then cast).
* ``("follower", "done" | "terminated" | "truncated")`` ``(B, N, 1)`` bool: the fleet's
  flags, the same for every follower (a fleet's episode ends as a whole).
* ``("follower", "info", key)`` ``(B, N, 1)``: the infos asked for (``info_keys``).
* ``"state"`` ``(B, S)`` float32: the global state for centralized critics
  (:meth:`~cascade_env.core.task.FormationTask.state`).
* ``"done"``, ``"terminated"``, ``"truncated"`` ``(B, 1)`` bool: ``truncated`` at the
  config's ``max_steps``, ``terminated`` on a body collision when ``terminate_on_collision``.

Infos are the keys of :meth:`FormationTask.step_info` (per follower:
``formation_error_m``, ``heading_error_rad``, ``in_formation``,
``clearance_contacts``, ``body_collision``) and :meth:`FormationTask.episode_info`
(fleet-wide, repeated for every follower: ``time_s``, ``mean_formation_error_m``,
``min_pair_distance_m``, ``collided``, ``success``, ``formation_reached``,
``time_to_formation_s``, and ``variant`` for a config with variants), with the
gym env's meaning and units (:class:`~cascade_env.gym_env.CascadeFormationEnv`).
Floats are float32, flags bool, counts int64. They sit beside the group's
``"observation"``, not in it, as ``VmasEnv`` has them: a BenchMARL task drops
``"info"`` from the observation spec and logs it.

Episodes end per env; TorchRL's rollouts and collectors reset the ended ones
through the ``"_reset"`` mask, which this env serves as one partial reset of the
batched task. ``set_seed(s)`` (or ``make_env(seed=s)``) makes env ``i``'s next
episode start from seed ``s + i``, as ``CascadeFormation-v1``'s vector env and
``reset(seed=s + i)`` of the single env; later episodes continue each env's
generator, so a seeded run is reproducible whatever resets it takes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .core.config import CascadeFormationConfig
from .core.task import OBS_CLIP, FormationTask
from .single import check_keywords, check_seed
from .vector import check_batched_action

__all__ = ["CascadeFormationTorchRLEnv", "make_env", "DEFAULT_INFO_KEYS", "GROUP"]

GROUP = "follower"
DEFAULT_INFO_KEYS: tuple[str, ...] = ("formation_error_m", "in_formation", "collided", "success")


def _info_catalogue(task: FormationTask) -> tuple[dict[str, np.dtype], dict[str, np.dtype]]:
    """Every info key the task reports, with its numpy dtype: ``(per_follower, fleet_wide)``.

    Read from the task itself (on an empty selection of envs), so that the keys and
    types are the core's whatever its config (``variant`` only with variants).
    """
    none = np.arange(0)
    per = {k: v.dtype for k, v in task.step_info(none).items()}
    fleet = {k: v.dtype for k, v in task.episode_info(none).items()}
    return per, fleet


def _torch_dtype(dtype: np.dtype) -> torch.dtype:
    """The tensor type an info of numpy ``dtype`` is stored as: float32, bool or int64."""
    if dtype.kind == "b":
        return torch.bool
    if dtype.kind in "iu":
        return torch.int64
    return torch.float32


def _check_info_keys(info_keys: Any, valid: Sequence[str]) -> tuple[str, ...]:
    """``info_keys`` as a tuple of known keys: ``"all"``, one key's name, or a sequence of names."""
    if isinstance(info_keys, str):
        info_keys = tuple(valid) if info_keys == "all" else (info_keys,)
    if info_keys is None:
        info_keys = ()
    if not isinstance(info_keys, (list, tuple)) or not all(isinstance(k, str) for k in info_keys):
        raise ValueError(f"info_keys must be 'all' or a sequence of info key names among {list(valid)}, "
                         f"got {info_keys!r}")
    unknown = [k for k in info_keys if k not in valid]
    if unknown:
        raise ValueError(f"info_keys: unknown info key {unknown[0]!r}; the valid keys (for this config) are "
                         f"{list(valid)}")
    return tuple(dict.fromkeys(info_keys))  # in the given order, once each


class CascadeFormationTorchRLEnv(EnvBase):
    """``num_envs`` formation episodes as one TorchRL env of ``batch_size=[num_envs]``; see the module's table.

    Args:
        num_envs: number of fleets ``B`` stepped together, an integer >= 1.
        config: a :class:`~cascade_env.core.config.CascadeFormationConfig`; its fields
            may also (or instead) be given as keywords.
        device: where the output tensors live (the simulation runs in numpy on the CPU).
        info_keys: the infos to report under ``("follower", "info")``: a sequence of
            key names, ``"all"``, or ``()`` for none.
        seed: seeds the first episodes (env ``i`` from ``seed + i``); ``None`` unseeded.
        **kwargs: :class:`CascadeFormationConfig` fields (``n_followers=8``,
            ``dtype="float32"``); the config refuses bad values, and a name that is no
            field raises ``TypeError`` naming the accepted keywords.

    Attributes:
        task: the batched :class:`~cascade_env.core.task.FormationTask`.
        config: its config.
        group_map: ``{"follower": ["follower_0", ...]}``, as TorchRL's multi-agent envs have it.
        info_keys: the infos reported, in order.
    """

    def __init__(self, num_envs: int = 1, config: CascadeFormationConfig | None = None, *,
                 device: torch.device | str = "cpu", info_keys: Sequence[str] | str = DEFAULT_INFO_KEYS,
                 seed: int | None = None, **kwargs: Any) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, (bool, np.bool_)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1 (fleets stepped together), got {num_envs!r}")
        check_keywords("make_env", kwargs, ("num_envs", "config", "device", "info_keys", "seed"))
        seed = check_seed(seed)
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        self.num_envs = b = int(num_envs)
        self.task = FormationTask(self.config, b)
        per, fleet = _info_catalogue(self.task)
        self.info_keys = _check_info_keys(info_keys, list(per) + list(fleet))
        self._per_follower_infos = tuple(k for k in self.info_keys if k in per)
        self._fleet_infos = tuple(k for k in self.info_keys if k in fleet)
        super().__init__(device=device, batch_size=torch.Size([b]))
        n = self.config.n_followers
        self.n_agents = n
        self.agent_names = [f"{GROUP}_{j}" for j in range(n)]
        self.group_map = {GROUP: list(self.agent_names)}
        self._make_specs({**per, **fleet})
        self._next_seeds = np.full(b, None, dtype=object)  # per env: the seed of its next episode, if set
        self._seeds_pending = False
        self.is_closed = False
        if seed is not None:
            self.set_seed(seed)

    # -- specs -----------------------------------------------------------------------
    def _make_specs(self, info_dtypes: dict[str, np.dtype]) -> None:
        b, n, d = self.num_envs, self.n_agents, self.task.obs_dim
        dev = self.device
        group = Composite(
            observation=Bounded(-OBS_CLIP, OBS_CLIP, shape=(b, n, d), dtype=torch.float32, device=dev),
            shape=(b, n), device=dev)
        if self.info_keys:
            infos = {}
            for key in self.info_keys:
                dtype = _torch_dtype(info_dtypes[key])
                infos[key] = (Categorical(2, shape=(b, n, 1), dtype=torch.bool, device=dev) if dtype == torch.bool
                              else Unbounded(shape=(b, n, 1), dtype=dtype, device=dev))
            group["info"] = Composite(infos, shape=(b, n), device=dev)
        self.full_observation_spec = Composite(
            {GROUP: group,
             "state": Bounded(-OBS_CLIP, OBS_CLIP, shape=(b, self.task.state_dim), dtype=torch.float32, device=dev)},
            shape=(b,), device=dev)
        self.full_action_spec = Composite(
            {GROUP: Composite(action=Bounded(-1.0, 1.0, shape=(b, n, 2), dtype=torch.float32, device=dev),
                              shape=(b, n), device=dev)},
            shape=(b,), device=dev)
        self.full_reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev),
                              shape=(b, n), device=dev)},
            shape=(b,), device=dev)

        def flags(shape: tuple[int, ...]) -> dict[str, Categorical]:
            return {k: Categorical(2, shape=shape, dtype=torch.bool, device=dev)
                    for k in ("done", "terminated", "truncated")}

        self.full_done_spec = Composite(
            {**flags((b, 1)), GROUP: Composite(flags((b, n, 1)), shape=(b, n), device=dev)},
            shape=(b,), device=dev)

    # -- EnvBase ---------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Env ``i``'s next episode starts from ``seed + i``; ``None`` lets every env's generator run on."""
        seed = check_seed(seed)
        if seed is None:
            self._next_seeds[:] = None
            self._seeds_pending = False
            return
        self._next_seeds[:] = np.arange(seed, seed + self.num_envs).astype(object)
        self._seeds_pending = True

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        # The envs to reset: the root mask (B, 1) or the group's (B, N, 1), whichever TorchRL passed;
        # all without either.
        mask = None
        if tensordict is not None:
            root = tensordict.get("_reset", None)
            if root is not None:
                mask = root.reshape(self.num_envs)
            in_group = tensordict.get((GROUP, "_reset"), None)
            if in_group is not None:
                group_mask = in_group.reshape(self.num_envs, -1).any(-1)
                mask = group_mask if mask is None else mask | group_mask
        if mask is None:
            ids = np.arange(self.num_envs)
        else:
            ids = np.flatnonzero(mask.cpu().numpy())
        if len(ids):
            seeds = None
            if self._seeds_pending:
                seeds = self._next_seeds[ids].tolist()
                self._next_seeds[ids] = None
                self._seeds_pending = any(s is not None for s in self._next_seeds)
            self.task.reset(ids, seeds=seeds)
        not_done = np.zeros(self.num_envs, dtype=bool)
        return self._output(None, not_done, not_done)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        shape = (self.num_envs, self.n_agents, 2)
        act = check_batched_action(action.detach().cpu().numpy(), shape, what=f"('{GROUP}', 'action')",
                                   dtype=self.task.dtype)
        reward, terminated, truncated = self.task.step(act)
        return self._output(reward, terminated, truncated)

    def _output(self, reward: np.ndarray | None, terminated: np.ndarray, truncated: np.ndarray) -> TensorDict:
        """The tensordict of the task's state now: observations, state, infos, flags (and the reward after a step)."""
        b, n, dev = self.num_envs, self.n_agents, self.device
        obs = self.task.observe()
        if not obs.flags.owndata:  # a view of the task's kept buffer (one env of one follower): copy it
            obs = obs.copy()
        done = terminated | truncated
        flags = {"done": done, "terminated": terminated, "truncated": truncated}
        group: dict[str, Any] = {"observation": torch.from_numpy(obs)}
        for key, value in flags.items():
            group[key] = torch.from_numpy(np.repeat(value[:, None, None], n, axis=1))
        if reward is not None:
            group["reward"] = torch.from_numpy(reward.astype(np.float32)[..., None])
        if self.info_keys:
            group["info"] = TensorDict(self._infos(), batch_size=(b, n), device=dev)
        source: dict[str, Any] = {key: torch.from_numpy(value[:, None].copy()) for key, value in flags.items()}
        source[GROUP] = TensorDict(group, batch_size=(b, n), device=dev)
        source["state"] = torch.from_numpy(self.task.state())
        return TensorDict(source, batch_size=self.batch_size, device=dev)

    def _infos(self) -> dict[str, torch.Tensor]:
        """The infos asked for, each ``(B, N, 1)``: per-follower ones as they are, fleet-wide ones repeated."""
        every = slice(None)
        n = self.n_agents
        out: dict[str, torch.Tensor] = {}
        values = {}
        if self._per_follower_infos:
            values.update(self.task.step_info(every))
        if self._fleet_infos:
            fleet = self.task.episode_info(every)
            values.update({k: np.repeat(fleet[k][:, None], n, axis=1) for k in self._fleet_infos})
        for key in self.info_keys:
            value = values[key]
            if value.dtype.kind == "f":
                value = value.astype(np.float32)
            elif value.dtype.kind in "iu" and value.dtype != np.int64:
                value = value.astype(np.int64)
            out[key] = torch.from_numpy(np.ascontiguousarray(value)[..., None])
        return out

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(num_envs={self.num_envs}, n_agents={self.n_agents}, "
                f"obs_dim={self.task.obs_dim}, dtype={self.config.dtype!r}, device={self.device}, "
                f"info_keys={list(self.info_keys)})")


def make_env(num_envs: int = 1, device: torch.device | str = "cpu",
             info_keys: Sequence[str] | str = DEFAULT_INFO_KEYS, seed: int | None = None,
             config: CascadeFormationConfig | None = None, **config_fields: Any) -> CascadeFormationTorchRLEnv:
    """The native TorchRL env of ``num_envs`` fleets (:class:`CascadeFormationTorchRLEnv`).

    ``info_keys``: the infos under ``("follower", "info")`` (default
    :data:`DEFAULT_INFO_KEYS`; ``"all"`` or ``()``); ``seed``: env ``i`` starts from
    ``seed + i``; ``config`` and/or any :class:`CascadeFormationConfig` field as a
    keyword (``n_followers=8, dtype="float32"``).
    """
    return CascadeFormationTorchRLEnv(num_envs, config, device=device, info_keys=info_keys, seed=seed,
                                      **config_fields)
