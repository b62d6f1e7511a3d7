"""One episode-statistics path: rollout's evaluate, the batched evaluator and a Recording agree."""

import numpy as np
import pytest

from baselines.strategies import make_strategy
from cascade_env import CascadeFormationConfig
from cascade_env.core.metrics import METRIC_NAMES, SUMMARY_NAMES, episode_metrics, episode_rows, summarize
from cascade_env.core.recording import simulate
from cascade_env.core.task import FormationTask
from training.evaluation import evaluate, evaluate_batched

# Episodes that run their full length on every path: a Recording does not stop at a collision.
# Each platoon re-ordered by index (v0's assignment): VR alone collides in one of these episodes.
CONFIG = CascadeFormationConfig(max_steps=400, terminate_on_collision=False, slot_assignment="optimal")
SEED, EPISODES = 20, 3


def _recorded(policy: str) -> list[dict]:
    """The evaluators' seeded episodes, simulated and measured from the Recording."""
    task = FormationTask(CONFIG, EPISODES)
    task.reset(seeds=[SEED + i for i in range(EPISODES)])
    strategy = {"expert": "cascade"}.get(policy, policy)
    rec = simulate(CONFIG, make_strategy(strategy, CONFIG), task.fleet.follower_pose.copy(),
                   slot_of=task.fleet.slot_of.copy())
    return episode_rows(episode_metrics(rec))


def _assert_same(a: dict, b: dict, skip: tuple[str, ...] = ()) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if k in skip:
            continue
        if isinstance(a[k], float) and isinstance(b[k], float):
            assert np.isclose(a[k], b[k], rtol=1e-6, atol=1e-9), (k, a[k], b[k])
        else:
            assert a[k] == b[k], (k, a[k], b[k])


@pytest.mark.parametrize("policy, measured", [("expert", "formation_rate"), ("vr", "collision_rate")])
def test_evaluate_batched_evaluate_and_the_recording_agree(policy, measured):
    single = evaluate(CONFIG, policy, episodes=EPISODES, seed=SEED, batched=False)
    batched = evaluate_batched(CONFIG, policy, episodes=EPISODES, seed=SEED)
    recorded = _recorded(policy)
    for one, many, rec in zip(single["episodes"], batched["episodes"], recorded):
        _assert_same(one, many)
        assert set(one) == {"episode", "seed", *METRIC_NAMES}
        figures = {k: v for k, v in one.items() if k in METRIC_NAMES}
        _assert_same(figures, rec, skip=("return",))
        assert rec["return"] is None  # a Recording has no rewards
    summaries = single["summary"], batched["summary"], summarize(recorded)
    assert all(tuple(s) == SUMMARY_NAMES for s in summaries)
    _assert_same(summaries[0], summaries[1])
    _assert_same(summaries[0], summaries[2], skip=("mean_return",))
    assert summaries[2]["mean_return"] is None
    # The episodes measure something: the expert's reach the formation, one of VR-only's collides.
    assert summaries[0][measured] > 0


def test_summarize_takes_rows_or_columns_alike_and_marks_what_is_missing():
    columns = {
        "success": np.array([True, False]), "collision": np.array([False, True]),
        "time_to_formation_s": np.array([3.0, np.nan]), "final_formation_error_m": np.array([0.1, 0.3]),
        "control_total_variation": np.array([2.0, 4.0]), "clearance_detections": np.array([1, 2]),
        "min_pair_distance_m": np.array([0.5, 0.2]),
    }
    rows = episode_rows(columns)
    assert rows[1]["time_to_formation_s"] is None and rows[0]["return"] is None
    by_rows, by_columns = summarize(rows), summarize(columns)
    assert by_rows == by_columns
    assert by_rows["formation_rate"] == 0.5 and by_rows["mean_time_to_formation_s"] == 3.0
    assert by_rows["mean_final_formation_error_m"] == pytest.approx(0.2) and by_rows["min_pair_distance_m"] == 0.2
    assert by_rows["mean_return"] is None and by_rows["mean_avoidance_switches"] is None
    rows[0]["avoidance_switches"], rows[1]["avoidance_switches"] = 2, None  # one episode without modes
    assert summarize(rows)["mean_avoidance_switches"] is None


def test_evaluate_batched_takes_a_policy_function_and_checks_its_actions():
    """Any callable of the observations (B, N, D) (a TorchRL policy's wrapper, say) is scored like a model."""
    seen = []

    def stand_still(observation):
        seen.append(observation.shape)
        return np.zeros(observation.shape[:2] + (2,))

    config = CONFIG.replace(max_steps=30)
    result = evaluate_batched(config, stand_still, episodes=2, seed=SEED)
    assert result["policy"] == "stand_still" and seen[0][:2] == (2, config.n_followers)
    assert result["summary"]["success_rate"] == 0.0 and np.isfinite(result["summary"]["mean_return"])
    assert all(row["path_length_m"] == 0.0 for row in result["episodes"])  # no follower moved
    with pytest.raises(ValueError, match=r"shape \(2, 4, 2\).*got shape \(2, 4\)"):
        evaluate_batched(config, lambda obs: np.zeros(obs.shape[:2]), episodes=2, seed=SEED)
    with pytest.raises(ValueError, match="NaN or inf"):
        evaluate_batched(config, lambda obs: np.full(obs.shape[:2] + (2,), np.nan), episodes=2, seed=SEED)
    with pytest.raises(ValueError, match="action_filter_alpha"):
        evaluate_batched(config, stand_still, episodes=2, seed=SEED, action_filter_alpha=0.5)
