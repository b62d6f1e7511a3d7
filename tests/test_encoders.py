"""The policy's encoders: the flat MLP as before, and attention over the neighbours, invariant to their order and K."""

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cascade_env import CascadeFormationConfig
from cascade_env.core.task import NEIGHBOUR_FEATURES, observation_layout
from training.encoders import NeighbourAttentionExtractor, encoder_kwargs
from training.records import RECORD_ATTRIBUTE, read_training_record
from training.sb3_models import load_model, make_model, make_vec_env, save_model

# Imitation needs the expert's plan observed; K = 8 neighbours, more than the 4 other robots: padding blocks.
CONFIG = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=True, n_neighbours=8)
F = len(NEIGHBOUR_FEATURES)
PRESENT, DX, DY = (NEIGHBOUR_FEATURES.index(name) for name in ("present", "dx", "dy"))


def _attention_model(config=CONFIG, width=16, seed=0):
    return make_model(make_vec_env(config, "shared", 1), seed, [32, 32], encoder="attention", encoder_width=width,
                      config=config)


def _blocks(config):
    """The observation's neighbour entries: (first index, K)."""
    return observation_layout(config).index("neighbour0_present"), config.n_neighbours


def _random_obs(config, rows, seed, present_fraction=0.7):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(rows, len(observation_layout(config)))).astype(np.float32)
    start, k = _blocks(config)
    blocks = obs[:, start:start + k * F].reshape(rows, k, F)
    blocks[..., PRESENT] = rng.random((rows, k)) < present_fraction
    return obs


def _features(model, obs):
    with torch.no_grad():
        return model.policy.extract_features(torch.as_tensor(obs), model.policy.features_extractor)


MODEL = None


def _model():
    global MODEL
    if MODEL is None:
        MODEL = _attention_model()
    return MODEL


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), order=st.permutations(range(CONFIG.n_neighbours)))
def test_permuting_the_neighbour_blocks_changes_neither_features_nor_actions(seed, order):
    model = _model()
    obs = _random_obs(CONFIG, 16, seed)
    start, k = _blocks(CONFIG)
    permuted = obs.copy()
    permuted[:, start:start + k * F] = obs[:, start:start + k * F].reshape(16, k, F)[:, list(order)].reshape(16, -1)
    np.testing.assert_allclose(_features(model, permuted), _features(model, obs), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.predict(permuted, deterministic=True)[0],
                               model.predict(obs, deterministic=True)[0], rtol=1e-5, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), junk=st.floats(-1e6, 1e6, allow_nan=False, width=32))
def test_absent_neighbours_do_not_reach_the_output_whatever_they_hold(seed, junk):
    model = _model()
    obs = _random_obs(CONFIG, 16, seed, present_fraction=0.5)
    start, k = _blocks(CONFIG)
    changed = obs.copy()
    blocks = changed[:, start:start + k * F].reshape(16, k, F)
    absent = blocks[..., PRESENT] == 0.0
    rest = [i for i in range(F) if i != PRESENT]
    noise = np.random.default_rng(seed + 1).normal(size=blocks.shape).astype(np.float32) * junk
    blocks[..., rest] = np.where(absent[..., None], noise[..., rest], blocks[..., rest])
    assert torch.equal(_features(model, changed), _features(model, obs))
    np.testing.assert_array_equal(model.predict(changed, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])


def test_rows_without_neighbours_give_finite_features_as_k_zero_does():
    model = _model()
    obs = _random_obs(CONFIG, 8, 0, present_fraction=0.0)
    features = _features(model, obs)
    width = 16
    assert features.shape == (8, 3 * width) and torch.isfinite(features).all()
    assert torch.equal(features[:, width:], torch.zeros(8, 2 * width))  # no attention, no pool
    # The same ego entries with K = 0: the same features, from the same weights.
    k0 = CONFIG.replace(n_neighbours=0)
    bare = _attention_model(k0)
    bare.policy.load_state_dict(model.policy.state_dict())
    start, k = _blocks(CONFIG)
    ego = np.concatenate([obs[:, :start], obs[:, start + k * F:]], axis=1)
    assert torch.equal(_features(bare, ego), features)
    # Gradients stay finite through the all-masked softmax.
    x = torch.as_tensor(obs).requires_grad_(True)
    model.policy.features_extractor(x).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_the_attention_pooling_is_multi_head_attention_of_the_ego_over_the_seen_neighbours():
    extractor = _model().policy.features_extractor
    obs = torch.as_tensor(_random_obs(CONFIG, 32, 9, present_fraction=0.6))
    start, k = _blocks(CONFIG)
    with torch.no_grad():
        ego = torch.cat([obs[:, :start], obs[:, start + k * F:]], dim=1)
        blocks = obs[:, start:start + k * F].reshape(32, k, F)
        seen = blocks[..., PRESENT] > 0.5
        e, h = extractor.ego_net(ego), extractor.neighbour_net(blocks)
        heads, d = extractor.n_heads, extractor.head_dim
        q = extractor.query(e).reshape(32, heads, 1, d)
        keys = extractor.key(h).reshape(32, k, heads, d).transpose(1, 2)
        values = extractor.value(h).reshape(32, k, heads, d).transpose(1, 2)
        scores = (q @ keys.transpose(-1, -2)) / d ** 0.5  # (B, H, 1, K), textbook
        weights = torch.softmax(scores.masked_fill(~seen[:, None, None, :], -torch.inf), dim=-1)
        attended = extractor.attention_out((weights @ values).reshape(32, -1))
        pooled = (h * seen[..., None]).sum(1) / seen.sum(1, keepdim=True)
        any_seen = seen.any(1, keepdim=True)
        expected = torch.cat([e, torch.where(any_seen, attended, 0.0), torch.where(any_seen, pooled, 0.0)], dim=1)
        np.testing.assert_allclose(extractor(obs), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("pool", ["mean", "max"])
def test_the_sensing_radius_masks_far_neighbours(pool):
    scale = CONFIG.obs_distance_scale_m
    kwargs = encoder_kwargs(CONFIG, "attention", 16, pool=pool, sensing_radius_m=2.0)["features_extractor_kwargs"]
    space = make_vec_env(CONFIG, "shared", 1).observation_space
    torch.manual_seed(0)
    extractor = NeighbourAttentionExtractor(space, **kwargs)
    obs = _random_obs(CONFIG, 4, 3, present_fraction=1.0)
    start, k = _blocks(CONFIG)
    blocks = obs[:, start:start + k * F].reshape(4, k, F)
    blocks[:, :, DX], blocks[:, :, DY] = 1.0 / scale, 1.0 / scale  # all at 1.41 m, seen
    blocks[:, 5, DX], blocks[:, 5, DY] = 1.6 / scale, 1.3 / scale  # 2.06 m: beyond the radius
    with torch.no_grad():
        seen = extractor(torch.as_tensor(obs))
        far_absent = obs.copy()
        far_absent[:, start + 5 * F + PRESENT] = 0.0
        assert torch.equal(extractor(torch.as_tensor(far_absent)), seen)
        moved = obs.copy()  # a far one's other entries reach nothing
        moved[:, start + 5 * F + DX + 2:start + 6 * F] = 7.0
        assert torch.equal(extractor(torch.as_tensor(moved)), seen)
        near = obs.copy()  # brought inside the radius, it is seen
        near[:, start + 5 * F + DX] = 1.2 / scale
        assert not torch.allclose(extractor(torch.as_tensor(near)), seen)
        unlimited = NeighbourAttentionExtractor(space, **{**kwargs, "sensing_radius_m": None})
        unlimited.load_state_dict(extractor.state_dict())
        assert not torch.allclose(unlimited(torch.as_tensor(obs)), seen)


@pytest.mark.parametrize("k", [0, 1, 3, 16, 64])
def test_any_number_of_neighbours_builds_and_acts_with_the_same_weights(k):
    n = 64 if k == 64 else 4
    config = CONFIG.replace(n_neighbours=k, n_followers=n)
    model = _attention_model(config)
    venv = make_vec_env(config, "shared", 2)
    obs = venv.reset()
    assert obs.shape == (2 * n, len(observation_layout(config)))
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (2 * n, 2) and np.isfinite(actions).all()
    if k == 64:  # 64 followers see all 64 others (the leader and 63 followers): no padding
        start, _ = _blocks(config)
        assert (obs[:, start + PRESENT:start + k * F:F] == 1.0).all()
    # The parameters do not depend on K: K = 3's weights load as they are.
    shapes = {name: p.shape for name, p in model.policy.state_dict().items()}
    assert shapes == {name: p.shape for name, p in _model().policy.state_dict().items()}


def test_more_neighbour_slots_of_padding_change_nothing():
    """K = 8 with five padding blocks reads as K = 3 with the same three neighbours, with the same weights."""
    small = CONFIG.replace(n_neighbours=3)
    model, wide = _attention_model(small), _model()
    wide_obs = _random_obs(CONFIG, 16, 4, present_fraction=1.0)
    start, k = _blocks(CONFIG)
    wide_obs[:, start + 3 * F:start + k * F] = 0.0  # blocks 3..7: padding
    small_obs = np.concatenate([wide_obs[:, :start + 3 * F], wide_obs[:, start + k * F:]], axis=1)
    model.policy.load_state_dict(wide.policy.state_dict())
    # Equal but for float rounding: the sums over K run in other blocks.
    np.testing.assert_allclose(_features(model, small_obs), _features(wide, wide_obs), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.predict(small_obs, deterministic=True)[0],
                               wide.predict(wide_obs, deterministic=True)[0], rtol=1e-5, atol=1e-6)


def test_mlp_builds_todays_network_bitwise():
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import FlattenExtractor

    venv = make_vec_env(CONFIG, "shared", 1)
    model = make_model(venv, 0, [32, 32], encoder="mlp", config=CONFIG)
    before = PPO("MlpPolicy", venv, seed=0, device="cpu", verbose=0,
                 policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[32, 32]), log_std_init=-1.0))
    assert type(model.policy) is type(before.policy) and model.policy_kwargs == before.policy_kwargs
    assert isinstance(model.policy.features_extractor, FlattenExtractor)
    ours, theirs = model.policy.state_dict(), before.policy.state_dict()
    assert list(ours) == list(theirs) and all(torch.equal(ours[name], theirs[name]) for name in ours)
    assert make_model(venv, 0, [32, 32]).policy_kwargs == before.policy_kwargs  # the default


def test_an_unknown_encoder_or_one_without_its_view_is_refused_naming_the_setting(tmp_path):
    from training.bc import train_bc
    from training.settings import settings_for

    venv = make_vec_env(CONFIG, "shared", 1)
    with pytest.raises(ValueError, match=r"encoder must be one of \['mlp', 'attention'\], got 'transformer'"):
        make_model(venv, 0, [8], encoder="transformer", config=CONFIG)
    with pytest.raises(ValueError, match="encoder must be one of"):
        train_bc(CONFIG, tmp_path / "bc", episodes=1, epochs=1, eval_episodes=0, encoder="transformer")
    with pytest.raises(ValueError, match="encoder_width must be an integer >= 1"):
        settings_for("dagger", encoder_width=0)
    with pytest.raises(ValueError, match="encoder='attention' needs the config"):
        make_model(venv, 0, [8], encoder="attention")
    with pytest.raises(ValueError, match="encoder='attention' reads one follower's observation"):
        make_model(make_vec_env(CONFIG, "central", 1), 0, [8], encoder="attention", config=CONFIG)
    for algo in ("ppo", "bc", "dagger"):
        with pytest.raises(ValueError, match="encoder='attention' .*needs view='shared'"):
            settings_for(algo, encoder="attention", view="central")
    assert not any(tmp_path.iterdir())  # refused before any output


@pytest.mark.slow
def test_a_bc_model_with_attention_saves_loads_and_acts_the_same(tmp_path, monkeypatch):
    import training.bc
    from training.bc import train_bc

    trained, fit = [], training.bc.bc_fit

    def keep(model, *args, **kwargs):  # the fit as it is, keeping the model it trains
        trained.append(model)
        return fit(model, *args, **kwargs)

    monkeypatch.setattr(training.bc, "bc_fit", keep)
    result = train_bc(CONFIG, tmp_path / "bc", episodes=1, epochs=1, eval_episodes=0, net_arch=[16],
                      encoder="attention", encoder_width=8)
    loaded = load_model(result["model"])
    assert isinstance(loaded.policy.features_extractor, NeighbourAttentionExtractor)
    assert loaded.policy.features_extractor.width == 8 and loaded.policy.features_extractor.n_heads == 4
    obs = _random_obs(CONFIG, 64, 5)
    (model,) = trained
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    # Saved again, it loads and acts the same: the encoder's arguments travel in the zip.
    save_model(loaded, tmp_path / "copy.zip")
    np.testing.assert_array_equal(load_model(tmp_path / "copy.zip").predict(obs, deterministic=True)[0],
                                  loaded.predict(obs, deterministic=True)[0])
    record, _ = read_training_record(result["model"])
    assert record["settings"]["encoder"] == "attention" and record["settings"]["encoder_width"] == 8
    assert getattr(loaded, RECORD_ATTRIBUTE)["settings"]["encoder"] == "attention"
    beside = json.loads((tmp_path / "bc" / "training.json").read_text())
    assert beside["settings"]["encoder"] == "attention"


@pytest.mark.slow
def test_dagger_and_ppo_train_an_attention_policy(tmp_path):
    from training.dagger import train_dagger
    from training.ppo import train_ppo

    dagger = train_dagger(CONFIG, tmp_path / "dagger", iterations=1, episodes_per_iteration=1,
                          epochs_per_iteration=1, eval_episodes=0, net_arch=[16], encoder="attention",
                          encoder_width=8)
    ppo = train_ppo(CONFIG, tmp_path / "ppo", 64, n_fleets=1, n_steps=16, batch_size=32, n_epochs=1,
                    progress_bar=False, eval_episodes=0, net_arch=[16], encoder="attention", encoder_width=8)
    for result in (dagger, ppo):
        model = load_model(result["model"])
        assert isinstance(model.policy.features_extractor, NeighbourAttentionExtractor)
        assert read_training_record(result["model"])[0]["settings"]["encoder"] == "attention"


def test_the_command_line_takes_the_encoder_as_a_setting_and_refuses_others(run_cli, monkeypatch):
    import training.bc

    def refuse(*args, **kwargs):
        raise AssertionError("the command started its work before checking its arguments")

    monkeypatch.setattr(training.bc, "train_bc", refuse)
    status, _, err = run_cli(["train", "bc", "--set", "encoder=transformer"])
    assert status != 0 and any("encoder must be one of ['mlp', 'attention']" in line for line in err)
    status, _, err = run_cli(["train", "bc", "--view", "central", "--set", "encoder=attention"])
    assert status != 0 and any("needs view='shared'" in line for line in err)
