"""Policy encoders of one follower's observation: the flat MLP, or attention over its neighbours.

A shared policy's input is one follower's observation (its layout is
:func:`~cascade_env.core.task.observation_layout`): ego entries (slot errors,
the leader's command, optionally the last action), then ``n_neighbours`` (K)
blocks of :data:`~cascade_env.core.task.NEIGHBOUR_FEATURES` for the K nearest
robots, nearest first (padding blocks all zero, ``present = 0``), then the
optional plan and slot-motion entries.

SB3's ``MlpPolicy`` reads the flat vector (encoder ``"mlp"``): what it learns of
one neighbour is tied to that neighbour's rank and to K.
:class:`NeighbourAttentionExtractor` (encoder ``"attention"``) reads the
neighbours as a set: one MLP embeds every neighbour block alike, and
attention pooling with the ego embedding as query, plus a masked mean or max
pool, summarizes them, so its features do not depend on the neighbours' order,
and its parameters not on K (any K in ``[0, 64]``).

SB3 pickles a model's ``policy_kwargs`` into its zip, so the extractor takes
plain ints, floats and strings (:func:`encoder_kwargs` derives them from the
config), and ``PPO.load`` rebuilds it from them.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import NEIGHBOUR_FEATURES, observation_layout

from .settings import ENCODERS

__all__ = ["ENCODERS", "POOLS", "NeighbourAttentionExtractor", "encoder_kwargs", "default_heads"]

#: The set pools beside the attention pooling: masked mean or masked max of the neighbour embeddings.
POOLS = ("mean", "max")
_MAX_NEIGHBOURS = 64


def default_heads(width: int) -> int:
    """The attention heads for ``width``: 4 where they divide it, else 2, else 1."""
    return math.gcd(int(width), 4)


def _int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        span = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be an integer {span}, got {value!r}")
    return int(value)


def _positive(name: str, value: Any) -> float:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


class NeighbourAttentionExtractor(BaseFeaturesExtractor):
    """Features of one follower's observation that depend neither on its neighbours' order nor on K.

    The observation ``(D,)`` is split into the neighbour blocks, entries
    ``[neighbour_start, neighbour_start + n_neighbours * neighbour_features)``
    seen as ``(K, F)``, and the ego entries (all the others, in order: those
    before the blocks, then those after). Then

    * ego entries -> MLP (two layers of ``width``, ReLU) -> ego embedding ``e``;
    * each neighbour block -> one shared MLP (two layers of ``width``, ReLU) -> ``h_k``;
    * a neighbour is *seen* where its ``present`` entry is above 0.5 and, with
      ``sensing_radius_m``, its distance is at most that radius: the distance is
      ``hypot(dx, dy) * distance_scale_m``, m, as the observation holds the offsets
      divided by ``obs_distance_scale_m`` (and clipped to +-10 of it);
    * attention pooling: ``n_heads`` heads, the query from ``e``, keys and values
      from the seen ``h_k``, softmax over the seen neighbours only, then a linear
      output layer -> ``a`` (``width``);
    * a set pool of the seen ``h_k`` (``pool``: their mean or their elementwise
      max) -> ``p`` (``width``).

    Features: ``concat(e, a, p)``, ``features_dim = 3 * width``. Where no
    neighbour is seen (K = 0, all padding, all out of range) ``a`` and ``p`` are
    zero, never NaN. Sums and maxima over the neighbours do not depend on their
    order, so permuting the blocks changes the features only by float rounding;
    an unseen block's entries do not reach the features at all, so padding blocks
    change nothing. The parameters do not depend on K: the same weights read any K
    up to 64.

    Args:
        observation_space: one follower's observation space, ``Box`` of shape ``(D,)``.
        neighbour_start: index of the first neighbour block's first entry.
        n_neighbours: K, the neighbour blocks, in ``[0, 64]``.
        neighbour_features: F, the entries of one block (``len(NEIGHBOUR_FEATURES)``).
        present_index, dx_index, dy_index: positions of ``present``, ``dx``, ``dy`` in a block.
        width: the embeddings' width (>= 1).
        n_heads: attention heads, dividing ``width``.
        pool: ``"mean"`` or ``"max"``.
        sensing_radius_m: the largest distance seen, m (> 0), or ``None`` for all.
        distance_scale_m: the config's ``obs_distance_scale_m``, m (> 0): what the offsets were divided by.
    """

    def __init__(self, observation_space: gym.spaces.Box, neighbour_start: int, n_neighbours: int,
                 neighbour_features: int = len(NEIGHBOUR_FEATURES), present_index: int = 0, dx_index: int = 1,
                 dy_index: int = 2, width: int = 64, n_heads: int = 4, pool: str = "mean",
                 sensing_radius_m: float | None = None, distance_scale_m: float = 1.0) -> None:
        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 1:
            raise ValueError(f"observation_space must be one follower's flat Box (D,), got shape {shape}")
        dim = int(shape[0])
        width = _int("width", width, 1)
        n_heads = _int("n_heads", n_heads, 1)
        if width % n_heads:
            raise ValueError(f"n_heads must divide width ({width}), got {n_heads}")
        k = _int("n_neighbours", n_neighbours, 0, _MAX_NEIGHBOURS)
        f = _int("neighbour_features", neighbour_features, 1)
        start = _int("neighbour_start", neighbour_start, 0)
        if start + k * f > dim:
            raise ValueError(f"neighbour blocks [{start}, {start + k * f}) (neighbour_start={start}, n_neighbours={k}, "
                             f"neighbour_features={f}) do not fit the observation of {dim} entries")
        for name, value in (("present_index", present_index), ("dx_index", dx_index), ("dy_index", dy_index)):
            _int(name, value, 0, f - 1)
        if pool not in POOLS:
            raise ValueError(f"pool must be one of {list(POOLS)}, got {pool!r}")
        radius = None if sensing_radius_m is None else _positive("sensing_radius_m", sensing_radius_m)
        scale = _positive("distance_scale_m", distance_scale_m)
        super().__init__(observation_space, features_dim=3 * width)
        self.dim, self.start, self.k, self.f = dim, start, k, f
        self.stop = start + k * f
        self.present_index, self.dx_index, self.dy_index = int(present_index), int(dx_index), int(dy_index)
        self.width, self.n_heads, self.head_dim = width, n_heads, width // n_heads
        self.pool = pool
        self.sensing_radius_m, self.distance_scale_m = radius, scale
        ego_dim = dim - k * f
        self.ego_net = nn.Sequential(nn.Linear(ego_dim, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.neighbour_net = nn.Sequential(nn.Linear(f, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.query = nn.Linear(width, width)
        self.key = nn.Linear(width, width, bias=False)  # a bias adds the same score to every neighbour
        self.value = nn.Linear(width, width)
        self.attention_out = nn.Linear(width, width)

    def seen(self, blocks: torch.Tensor) -> torch.Tensor:
        """``(B, K)`` which neighbours are seen: present and, with a sensing radius, within it."""
        mask = blocks[..., self.present_index] > 0.5
        if self.sensing_radius_m is not None:
            distance_m = torch.hypot(blocks[..., self.dx_index], blocks[..., self.dy_index]) * self.distance_scale_m
            mask = mask & (distance_m <= self.sensing_radius_m)
        return mask

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(B, D)`` observations -> ``(B, 3 width)`` features ``concat(e, a, p)``."""
        obs = observations.reshape(-1, self.dim)
        b = obs.shape[0]
        ego = torch.cat([obs[:, :self.start], obs[:, self.stop:]], dim=1)
        e = self.ego_net(ego)
        if self.k == 0:
            return torch.cat([e, e.new_zeros(b, 2 * self.width)], dim=1)
        blocks = obs[:, self.start:self.stop].reshape(b, self.k, self.f)
        mask = self.seen(blocks)  # (B, K)
        # An unseen block is zeroed before its embedding: whatever it holds, it reaches nothing.
        h = self.neighbour_net(blocks.masked_fill(~mask.unsqueeze(-1), 0.0))  # (B, K, W)
        heads, d, w = self.n_heads, self.head_dim, self.width
        # Multi-head attention, softmax_k(q_h . K_h h_k / sqrt(d)) weighting V_h h_k per head h, with
        # the projections moved off the K neighbours: q_h . K_h h_k = (K_h^T q_h) . h_k, and
        # sum_k w_hk V_h h_k = V_h sum_k w_hk h_k (plus V's bias, as the weights sum to 1): two
        # (W x W) products per row instead of 2 K, the same function.
        q = self.query(e).reshape(b, heads, d)
        qk = torch.einsum("bhd,hdw->bhw", q, self.key.weight.reshape(heads, d, w))
        scores = torch.einsum("bhw,bkw->bhk", qk, h) * (1.0 / math.sqrt(d))  # (B, H, K)
        # An unseen neighbour's score is the float's lowest, its weight then exactly 0 beside a seen
        # one; a row with none seen softmaxes to uniform, and the mask makes those weights 0 (no NaN,
        # where -inf everywhere would give 0 / 0).
        m = mask.unsqueeze(1)
        scores = scores.masked_fill(~m, torch.finfo(scores.dtype).min)
        weights = torch.softmax(scores, dim=-1) * m
        mixed = torch.einsum("bhk,bkw->bhw", weights, h)  # (B, H, W)
        values = torch.einsum("bhw,hdw->bhd", mixed, self.value.weight.reshape(heads, d, w)).reshape(b, w)
        count = mask.sum(dim=1, keepdim=True)  # (B, 1)
        none_seen = count == 0
        a = self.attention_out(values + self.value.bias)
        a = a.masked_fill(none_seen, 0.0)  # not the layers' biases: as K = 0 gives
        if self.pool == "mean":
            p = h.masked_fill(~mask.unsqueeze(-1), 0.0).sum(dim=1) / count.clamp(min=1)
        else:
            p = h.masked_fill(~mask.unsqueeze(-1), -math.inf).amax(dim=1)
            p = p.masked_fill(none_seen, 0.0)
        return torch.cat([e, a, p], dim=1)


def encoder_kwargs(config: CascadeFormationConfig, encoder: str, width: int = 64, n_heads: int | None = None,
                   pool: str = "mean", sensing_radius_m: float | None = None) -> dict[str, Any]:
    """The ``policy_kwargs`` entries that give a shared policy of ``config``'s observations ``encoder``.

    ``"mlp"``: none (SB3's ``MlpPolicy`` on the flat vector, as before).
    ``"attention"``: ``features_extractor_class`` :class:`NeighbourAttentionExtractor`
    and its ``features_extractor_kwargs``, the neighbour blocks' place found in
    :func:`~cascade_env.core.task.observation_layout`, ``n_heads`` (default
    :func:`default_heads` of ``width``), ``pool``, ``sensing_radius_m`` (m, or
    ``None``) and the config's ``obs_distance_scale_m``. An unknown ``encoder``
    raises ValueError naming it.
    """
    if encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {list(ENCODERS)}, got {encoder!r}")
    if encoder == "mlp":
        return {}
    width = _int("encoder_width", width, 1)
    k = config.n_neighbours
    # Where the blocks are, or would be with K = 1: after the ego entries that come first.
    start = observation_layout(config if k else config.replace(n_neighbours=1)).index("neighbour0_present")
    kwargs = dict(neighbour_start=start, n_neighbours=k, neighbour_features=len(NEIGHBOUR_FEATURES),
                  present_index=NEIGHBOUR_FEATURES.index("present"), dx_index=NEIGHBOUR_FEATURES.index("dx"),
                  dy_index=NEIGHBOUR_FEATURES.index("dy"), width=width,
                  n_heads=default_heads(width) if n_heads is None else n_heads, pool=pool,
                  sensing_radius_m=None if sensing_radius_m is None else float(sensing_radius_m),
                  distance_scale_m=float(config.obs_distance_scale_m))
    return {"features_extractor_class": NeighbourAttentionExtractor, "features_extractor_kwargs": kwargs}

