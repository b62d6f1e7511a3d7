"""A property over the config space, reset options and actions (issue 19).

Every accepted input gives finite observations inside their space, and finite
rewards and infos, for a few steps, with no floating-point overflow, division by
zero or invalid operation on the way. Every refused one raises ``ValueError`` or
``TypeError`` whose message names the parameter given.

The strategies draw each numeric field's valid values across its documented
range (edges included, log-uniform between) and invalid ones (NaN, inf, past a
bound, below a floor, bools, strings, None, complex numbers, sequences), a few
fields at a time, over small fleets and short episodes.
"""

import math

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cascade_env.core.config import (
    DT_MAX_S,
    DT_MIN_S,
    LENGTH_MAX_M,
    LENGTH_MIN_M,
    MAX_STEPS_MAX,
    SPEED_MAX_M_S,
    SPEED_MIN_M_S,
    TURN_RATE_MAX_RAD_S,
    TURN_RATE_MIN_RAD_S,
    WEIGHT_MAX,
    CascadeFormationConfig,
)
from cascade_env.core.formations import FORMATIONS
from cascade_env.core.trajectories import TRAJECTORIES
from cascade_env.gym_env import CascadeFormationEnv

NOT_NUMBERS = [True, False, None, "1.0", 1 + 0j, [1.0], np.array([1.0, 2.0])]


def _log_uniform(low: float, high: float) -> st.SearchStrategy:
    return st.one_of(st.sampled_from([low, high]),
                     st.floats(math.log10(low), math.log10(high)).map(lambda e: min(max(10.0 ** e, low), high)))


def _number(low: float, high: float, floor: float | None = None, low_open: bool = True):
    """(valid, invalid) strategies of a float field accepted in (low, high] (from floor) or [low, high]."""
    least = floor if floor is not None else (low if not low_open else max(low, 1e-12))
    valid = _log_uniform(least, high) if least > 0 else st.one_of(st.just(0.0), _log_uniform(1e-12, high))
    bad = [math.nan, math.inf, -math.inf, -1.0, high * 10.0, 1e300, *NOT_NUMBERS]
    if low_open:
        bad.append(low)
    if floor is not None:
        bad += [floor / 10.0, 1e-300]
    return valid, st.sampled_from(bad)


def _pair():
    lows = st.floats(-LENGTH_MAX_M, LENGTH_MAX_M - 1.0)
    valid = lows.flatmap(lambda lo: st.tuples(st.just(lo), st.floats(lo + 1.0, LENGTH_MAX_M)))
    valid = st.one_of(valid, st.just((np.float32(-8.0), np.float32(0.0))), st.just((np.int64(-4), 4)))
    invalid = st.sampled_from([(1.0, 0.0), (0.0, 0.0), (math.nan, 1.0), (0.0, math.inf), (True, 2), "ab", None, 5.0,
                               (1.0, 2.0, 3.0), (1 + 0j, 2.0), ("-8", "0"), (-2e6, 0.0), (-1e300, 0.0)])
    return valid, invalid


def _integer(low: int, high: int, valid_high: int):
    bad = [low - 1, -1, high + 1, 10**12, 10**400, 2.5, float(low + 1), np.float64(low + 1), math.nan, *NOT_NUMBERS]
    return st.integers(low, valid_high), st.sampled_from(bad)


FOUR = [[-1.0, 1.0], [-1.0, -1.0], [-2.0, 1.0], [-2.0, -1.0]]
FIELDS = {
    "n_followers": _integer(1, 4096, 4),
    "max_steps": _integer(1, MAX_STEPS_MAX, 60),
    "n_neighbours": _integer(0, 64, 64),
    "render_size_px": _integer(16, 4096, 4096),
    "slot_spacing_m": _number(0.0, LENGTH_MAX_M),
    "leader_speed_m_s": _number(0.0, SPEED_MAX_M_S, SPEED_MIN_M_S),
    "dt_s": _number(0.0, DT_MAX_S, DT_MIN_S),
    "body_radius_m": _number(0.0, LENGTH_MAX_M, LENGTH_MIN_M),
    "clearance_radius_m": _number(0.0, LENGTH_MAX_M, LENGTH_MIN_M),
    "v_max_m_s": _number(0.0, SPEED_MAX_M_S, SPEED_MIN_M_S),
    "omega_max_rad_s": _number(0.0, TURN_RATE_MAX_RAD_S, TURN_RATE_MIN_RAD_S),
    "spawn_x_range_m": _pair(),
    "spawn_y_range_m": _pair(),
    "spawn_separation_m": (st.one_of(st.none(), _log_uniform(0.21, LENGTH_MAX_M)),
                           st.sampled_from([0.1, 0.2, -1.0, math.nan, 2e6, 1e300, True, "1"])),
    "formation_tolerance_m": _number(0.0, LENGTH_MAX_M),
    "formation_tolerance_rad": _number(0.0, math.pi),
    "obs_distance_scale_m": _number(0.0, LENGTH_MAX_M, LENGTH_MIN_M),
    "obs_fine_scale_m": _number(0.0, LENGTH_MAX_M, LENGTH_MIN_M),
    "reward_proximity_scale_m": _number(0.0, LENGTH_MAX_M, LENGTH_MIN_M),
    "reward_proximity_scale_rad": _number(0.0, LENGTH_MAX_M, LENGTH_MIN_M),
    "render_px_per_m": _number(0.0, 1e4, 1e-3),
    **{name: _number(0.0, WEIGHT_MAX, low_open=False) for name in (
        "reward_progress", "reward_proximity", "reward_formation_per_m", "reward_heading_per_rad",
        "reward_clearance", "reward_collision", "reward_effort", "reward_smoothness", "reward_in_formation")},
    "formation": (st.one_of(st.sampled_from(FORMATIONS),
                            st.floats(0.7, 1e5).map(lambda k: [[k * x, k * y] for x, y in FOUR])),
                  st.sampled_from(["blob", "", 3, None, [[0, 1], [2]], [["a", "b"]] * 4, {"a": 1},
                                   [[1 + 1j, 0]] + FOUR[1:], [[True, False]] + FOUR[1:], [[2e6, 0.0]] + FOUR[1:],
                                   [[math.nan, 0.0]] + FOUR[1:], np.array(FOUR)[None]])),
    "trajectory": (st.sampled_from(sorted(TRAJECTORIES)), st.sampled_from(["spiral", "", ["straight"], None, 3])),
    "slot_assignment": (st.sampled_from(["optimal", "least_squares", "index"]),
                        st.sampled_from(["random", None, 1, ["index"]])),
    "dtype": (st.sampled_from(["float64", "float32", np.float32]),
              st.sampled_from(["float16", "int32", None, 64, complex])),
    "observe_plan": (st.booleans(), st.sampled_from([1, 0, "True", None])),
    "team_reward": (st.booleans(), st.sampled_from([1.0, "no"])),
}


@st.composite
def overrides(draw, invalid: bool) -> dict:
    """A few fields with valid values, one of them invalid if ``invalid``."""
    names = draw(st.lists(st.sampled_from(sorted(FIELDS)), min_size=1, max_size=3, unique=True))
    return {name: draw(FIELDS[name][1 if invalid and i == 0 else 0]) for i, name in enumerate(names)}


def _options(draw, env, valid: bool) -> object:
    """Reset options: none or sampled poses, or (not ``valid``) poses or options of a wrong kind."""
    kind = draw(st.sampled_from(["none", "sampled"] if valid else ["far", "nan", "shape", "strings", "not a dict"]))
    if kind == "none":
        return None
    if kind == "not a dict":
        return [1, 2]
    poses = env.task.scenario.sample_initial_poses(np.random.default_rng(draw(st.integers(0, 99))), 1)[0]
    if kind == "far":
        poses[0, 0] = draw(st.sampled_from([2e6, -1e300]))
    elif kind == "nan":
        poses[-1, 2] = math.nan
    elif kind == "shape":
        poses = poses[:, :2]
    elif kind == "strings":
        poses = poses.astype(str)
    return {"initial_poses": poses}


def _action(draw, space, valid: bool) -> object:
    """An action: uniform in the box, far past it (clipped), float32 or ints; or (not ``valid``) a wrong one."""
    a = np.random.default_rng(draw(st.integers(0, 99))).uniform(-1.0, 1.0, space.shape)
    if valid:
        return draw(st.sampled_from([a, a * 1e300, a.astype(np.float32), np.sign(a).astype(np.int64)]))
    return draw(st.sampled_from([np.full(space.shape, math.nan), None, a[:-1], a.astype(str), {"a": 1}]))


def _names_one(exc: BaseException, names) -> bool:
    text = str(exc).lower()
    return any(name.lower() in text for name in names)


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["none", "none", "config", "options", "action"]), st.data())
def test_accepted_inputs_give_finite_results_and_refused_ones_name_the_parameter(fault, data):
    values = data.draw(overrides(fault == "config"))
    kwargs = {"n_followers": data.draw(st.integers(1, 4)), "max_steps": data.draw(st.integers(1, 60)), **values}
    with np.errstate(over="raise", divide="raise", invalid="raise"):
        try:
            config = CascadeFormationConfig(**kwargs)
        except (ValueError, TypeError) as exc:  # an invalid value, or valid ones that do not go together
            assert _names_one(exc, kwargs), f"{kwargs}: {exc}"
            event(f"config refused ({'an invalid value' if fault == 'config' else 'valid values'})")
            return
        assert fault != "config", f"accepted invalid values {values}"
        env = CascadeFormationEnv(config=config)
        options = _options(data.draw, env, fault != "options")
        try:
            obs, info = env.reset(seed=data.draw(st.integers(0, 2**32)), options=options)
        except (ValueError, TypeError) as exc:
            assert fault == "options" and _names_one(exc, ("initial_poses", "options")), f"{options}: {exc}"
            event("reset options refused")
            return
        assert fault != "options", f"accepted reset options {options}"
        assert env.observation_space.contains(obs) and np.all(np.isfinite(obs))
        for step in range(3):
            action = _action(data.draw, env.action_space, not (fault == "action" and step == 2))
            try:
                obs, reward, terminated, truncated, info = env.step(action)
            except (ValueError, TypeError) as exc:
                assert fault == "action" and _names_one(exc, ("action",)), f"{action!r}: {exc}"
                event("action refused")
                return
            assert obs.dtype == np.float32 and np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
            assert np.isfinite(reward)
            for key, value in info.items():
                if isinstance(value, (float, int, np.number, np.ndarray)):
                    assert np.all(np.isfinite(value)), f"info[{key!r}] = {value!r}"
            if terminated or truncated:
                event("episode ended")
                break
        else:
            assert fault != "action", f"accepted action {action!r}"
        event("stepped")
        env.close()
