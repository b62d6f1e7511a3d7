"""Training in bfloat16: the policy's body computes in it within the block, its heads and saved models stay float32."""

import numpy as np
import pytest
import torch

from cascade_env import CascadeFormationConfig
from training.precision import PRECISIONS, training_precision
from training.sb3_models import load_model, make_model, make_vec_env
from training.settings import settings_for

CONFIG = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=False, n_neighbours=4)


def _model(encoder="attention", view="shared", seed=0):
    venv = make_vec_env(CONFIG, view, 1)
    return make_model(venv, seed, [32, 32], encoder=encoder, encoder_width=16, config=CONFIG)


def _obs(model, rows=256, seed=0):
    rng = np.random.default_rng(seed)
    return torch.as_tensor(np.clip(rng.normal(size=(rows, *model.observation_space.shape)), -1, 1),
                           dtype=torch.float32)


def _heads(policy, obs):
    with torch.no_grad():
        dist = policy.get_distribution(obs)
        return dist.distribution.mean, policy.predict_values(obs)


@pytest.mark.parametrize("encoder, view", [("attention", "shared"), ("mlp", "shared"), ("mlp", "central")])
def test_bfloat16_runs_the_body_in_it_and_hands_float32_to_the_heads_within_the_block_only(encoder, view):
    model = _model(encoder, view)
    policy, obs = model.policy, _obs(model)
    classes = {name: type(getattr(policy, name)) for name in ("features_extractor", "mlp_extractor")}
    keys = list(policy.state_dict())
    mean32, value32 = _heads(policy, obs)
    with training_precision(policy, "bfloat16"):
        assert all(type(getattr(policy, n)) is not c and isinstance(getattr(policy, n), c)
                   for n, c in classes.items())
        mean16, value16 = _heads(policy, obs)
        with torch.no_grad():
            latent_pi, latent_vf = policy.mlp_extractor(policy.extract_features(obs))
        assert list(policy.state_dict()) == keys  # a checkpoint saved meanwhile is the same file
    assert mean16.dtype == value16.dtype == latent_pi.dtype == latent_vf.dtype == torch.float32
    # bfloat16 keeps 8 bits of mantissa: the outputs move by rounding, not more.
    assert 0 < float((mean16 - mean32).abs().max()) < 0.05
    assert float((value16 - value32).abs().max()) < 0.05
    assert {n: type(getattr(policy, n)) for n in classes} == classes
    mean_after, value_after = _heads(policy, obs)
    assert torch.equal(mean_after, mean32) and torch.equal(value_after, value32)


def test_float32_changes_nothing_and_the_classes_come_back_when_the_block_fails():
    model = _model()
    policy = model.policy
    classes = (type(policy.features_extractor), type(policy.mlp_extractor))
    with training_precision(policy, "float32"):
        assert (type(policy.features_extractor), type(policy.mlp_extractor)) == classes
    with pytest.raises(RuntimeError, match="inside"), training_precision(policy, "bfloat16"):
        raise RuntimeError("inside")
    assert (type(policy.features_extractor), type(policy.mlp_extractor)) == classes


@pytest.mark.parametrize("bad", ["float16", "bf16", None, 16])
def test_an_unknown_precision_is_refused_naming_the_setting_and_its_choices(bad):
    with pytest.raises(ValueError, match=r"train_precision must be one of \['float32', 'bfloat16'\]"):
        with training_precision(_model().policy, bad):
            pass
    for algo in ("ppo", "bc", "dagger"):
        with pytest.raises(ValueError, match="train_precision"):
            settings_for(algo, train_precision=bad)


def test_every_learner_defaults_to_float32():
    assert PRECISIONS[0] == "float32"
    assert {settings_for(algo).train_precision for algo in ("ppo", "bc", "dagger")} == {"float32"}


def test_a_bfloat16_fit_learns_the_labels():
    from training.bc import bc_fit

    model = _model()
    obs = _obs(model, rows=2048).numpy()
    act = np.tanh(obs[:, :2] + 0.5 * obs[:, 2:4]).astype(np.float32)  # a smooth function of the observation
    losses = bc_fit(model, obs, act, epochs=30, batch_size=256, learning_rate=3e-3, precision="bfloat16")
    assert losses[-1] < losses[0] - 1.0
    mean, _ = _heads(model.policy, torch.as_tensor(obs))
    assert float(np.abs(mean.numpy() - act).mean()) < 0.1
    assert type(model.policy.mlp_extractor).__name__ == "MlpExtractor"  # the fit's classes restored


@pytest.mark.slow
def test_ppo_and_dagger_train_in_bfloat16_record_it_and_save_a_plain_float32_model(tmp_path):
    from training.dagger import train_dagger
    from training.ppo import train_ppo
    from training.records import read_training_record

    dagger = train_dagger(CONFIG, tmp_path / "dagger", iterations=1, episodes_per_iteration=1, eval_episodes=0,
                          net_arch=[16], encoder="attention", encoder_width=8, train_precision="bfloat16")
    tuned = train_ppo(CONFIG, tmp_path / "ppo", 256, init=dagger["model"], n_fleets=2, n_steps=32, batch_size=64,
                      progress_bar=False, eval_episodes=0, finetune_hard_start_probe_episodes=0,
                      finetune_value_warmup_fraction=0.5, train_precision="bfloat16")
    for path in (dagger["model"], tuned["model"]):
        record, _ = read_training_record(path)
        assert record["settings"]["train_precision"] == "bfloat16"
        loaded = load_model(path)
        assert type(loaded.policy.mlp_extractor).__name__ == "MlpExtractor"
        assert all(p.dtype == torch.float32 for p in loaded.policy.parameters())
    before = load_model(dagger["model"]).policy.state_dict()
    after = load_model(tuned["model"]).policy.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)  # PPO's updates moved the weights
