"""Trainers run, BC learns, models save/reload/evaluate, evaluate agrees with rollout."""

import json

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from training.bc import bc_fit, train_bc
from training.cli import main
from training.dagger import train_dagger
from training.demonstrations import collect_expert
from training.evaluation import evaluate, evaluate_batched
from training.model_policy import ModelPolicy
from training.ppo import train_ppo
from training.sb3_models import load_model, make_model, make_vec_env

# Imitation needs the expert's plan observed, and does better without one's own last action.
SHORT = CascadeFormationConfig(max_steps=150, observe_plan=True, observe_last_action=False)
# Three followers spawned in 2.5 m x 2.5 m, on through collisions: near contact from the first steps.
CROWDED = SHORT.replace(n_followers=3, spawn_x_range_m=(-2.5, 0.0), spawn_y_range_m=(-1.25, 1.25),
                        terminate_on_collision=False)


@pytest.mark.slow
def test_imitation_without_the_plan_observed_warns(tmp_path):
    with pytest.warns(UserWarning, match="observe_plan"):
        train_bc(CascadeFormationConfig(max_steps=20), tmp_path / "bc", episodes=1, epochs=1, eval_episodes=0,
                 net_arch=[8])


def action_error(model, obs: np.ndarray, act: np.ndarray) -> float:
    """Mean squared error of the model's deterministic actions (clipped to [-1, 1]) to ``act``."""
    pred, _ = model.predict(obs, deterministic=True)
    return float(np.mean((np.clip(pred, -1, 1) - act) ** 2))


@pytest.mark.slow
def test_bc_lowers_action_error_on_held_out_expert_states():
    train_obs, train_act = collect_expert(SHORT, "shared", episodes=16, seed=0)
    test_obs, test_act = collect_expert(SHORT, "shared", episodes=3, seed=100)
    model = make_model(make_vec_env(SHORT, "shared", 1), seed=0, net_arch=[64, 64])
    before = action_error(model, test_obs, test_act)
    losses = bc_fit(model, train_obs, train_act, epochs=8, batch_size=512, learning_rate=3e-3)
    after = action_error(model, test_obs, test_act)
    assert losses[-1] < losses[0]
    assert after < 0.5 * before


@pytest.mark.slow
def test_each_trainer_runs_and_saves_a_ppo_model(tmp_path):
    from stable_baselines3 import PPO

    bc = train_bc(SHORT, tmp_path / "bc", episodes=2, epochs=2, eval_episodes=2, net_arch=[32, 32])
    dagger = train_dagger(SHORT, tmp_path / "dagger", iterations=2, episodes_per_iteration=2,
                          epochs_per_iteration=1, eval_episodes=2, net_arch=[32, 32])
    assert [row["iteration"] for row in dagger["curve"]] == [1, 2]
    assert dagger["curve"][0]["beta"] == 1.0 and abs(dagger["curve"][1]["beta"] - 0.8) < 1e-12
    ppo = train_ppo(SHORT, tmp_path / "ppo", 300, n_fleets=2, n_steps=32, batch_size=64, progress_bar=False,
                    eval_episodes=2, net_arch=[32, 32])
    assert ppo["timesteps"] >= 300
    assert (tmp_path / "ppo" / "progress.csv").exists() and any((tmp_path / "ppo").glob("events.out.tfevents*"))
    # PPO fine-tunes the DAgger model, and every result opens with PPO.load.
    tuned = train_ppo(SHORT, tmp_path / "tuned", 300, init=dagger["model"], n_fleets=2, n_steps=32, batch_size=64,
                      progress_bar=False, eval_episodes=2, finetune_hard_start_probe_episodes=40)
    for result in (bc, dagger, ppo, tuned):
        assert isinstance(PPO.load(result["model"], device="cpu"), PPO)
    # A fine-tune runs at its own, lower learning rate unless told otherwise, after a
    # warm-up of the critic alone (30 % of its steps).
    assert PPO.load(tuned["model"], device="cpu").learning_rate == 3e-5
    assert tuned["value_warmup_timesteps"] == 90 and ppo["value_warmup_timesteps"] == 0
    assert PPO.load(ppo["model"], device="cpu").learning_rate == 3e-4
    # Training episodes go on through collisions unless told otherwise; scores end them.
    assert ppo["train_terminate_on_collision"] is False and tuned["train_terminate_on_collision"] is False
    ended = train_ppo(SHORT, tmp_path / "ended", 64, n_fleets=2, n_steps=16, batch_size=32, progress_bar=False,
                      eval_episodes=0, net_arch=[16], train_through_collisions=False)
    assert ended["train_terminate_on_collision"] is True
    with pytest.raises(ValueError, match=r"finetune_value_warmup_fraction must be in \[0, 1\)"):
        train_ppo(SHORT, tmp_path / "bad", 64, init=dagger["model"], finetune_value_warmup_fraction=1.0)
    # The fine-tune replays the starts its model failed from (two DAgger iterates of
    # two episodes fail nearly all): a quarter of its training episodes start there.
    assert tuned["hard_starts"] > 0 and tuned["hard_start_fraction"] == 0.25
    assert ppo["hard_starts"] == 0 and ppo["hard_start_fraction"] == 0.0
    with pytest.raises(ValueError, match=r"finetune_hard_start_fraction must be in \[0, 1\]"):
        train_ppo(SHORT, tmp_path / "bad", 64, init=dagger["model"], finetune_hard_start_fraction=1.5)
    with pytest.raises(ValueError, match="finetune_hard_start_probe_episodes must be an integer >= 0"):
        train_ppo(SHORT, tmp_path / "bad", 64, init=dagger["model"], finetune_hard_start_probe_episodes=-1)


@pytest.mark.slow
def test_gsde_trains_from_scratch_and_a_fine_tune_keeps_its_models_exploration(tmp_path):
    from stable_baselines3 import PPO

    from training.records import read_training_record

    small = dict(n_fleets=2, n_steps=32, batch_size=64, progress_bar=False, eval_episodes=0, net_arch=[16])
    sde = train_ppo(SHORT, tmp_path / "sde", 64, use_sde=True, sde_sample_freq=4, **small)
    plain = train_ppo(SHORT, tmp_path / "plain", 64, use_sde=False, **small)
    sde_model, plain_model = (PPO.load(r["model"], device="cpu") for r in (sde, plain))
    assert sde_model.use_sde and sde_model.sde_sample_freq == 4 and not plain_model.use_sde
    assert read_training_record(tmp_path / "sde" / "model.zip")[0]["settings"]["use_sde"] is True
    # The deployed (deterministic) action is the policy's mean: the same every call.
    obs = np.zeros((3, sde_model.observation_space.shape[0]), dtype=np.float32)
    assert np.array_equal(sde_model.predict(obs, deterministic=True)[0], sde_model.predict(obs, deterministic=True)[0])
    # A fine-tune keeps its model's exploration whatever the defaults say; asking for the other is refused.
    for result, own in ((sde, True), (plain, False)):
        tuned = train_ppo(SHORT, tmp_path / f"tuned_{own}", 64, init=result["model"], use_sde=own,
                          finetune_hard_start_probe_episodes=0, **{k: v for k, v in small.items() if k != "net_arch"})
        assert PPO.load(tuned["model"], device="cpu").use_sde is own
        with pytest.raises(ValueError, match=f"use_sde={not own}.*trained with use_sde={own}"):
            train_ppo(SHORT, tmp_path / "bad", 64, init=result["model"], use_sde=not own, **small)
    with pytest.raises(ValueError, match=r"sde_sample_freq must be an integer >= -1"):
        train_ppo(SHORT, tmp_path / "bad", 64, sde_sample_freq=-2, **small)


def test_hard_starts_are_the_starts_of_the_failed_episodes():
    from cascade_env import FormationTask
    from training.ppo import hard_starts

    cfg = CascadeFormationConfig(max_steps=40)
    # Random actions do not form in 2 s: every episode fails. The expert fails none of its two.
    starts = hard_starts("random", cfg, 3, seed=500)
    task = FormationTask(cfg, 3)
    task.reset(seeds=[500, 501, 502])
    np.testing.assert_array_equal(starts, task.fleet.follower_pose)
    assert hard_starts("expert", CascadeFormationConfig(max_steps=1200), 2, seed=500).shape == (0, 4, 3)


@pytest.mark.slow
def test_central_view_trains_and_evaluates(tmp_path):
    result = train_bc(SHORT, tmp_path / "bc", episodes=2, epochs=1, eval_episodes=2, view="central",
                      net_arch=[32, 32])
    model = load_model(result["model"])
    from cascade_env.core.task import observation_layout

    assert ModelPolicy(model, SHORT, len(observation_layout(SHORT))).view == "central"
    assert result["evaluation"]["episodes"] == 2 and np.isfinite(result["evaluation"]["mean_return"])
    # The central model plays the same episodes one at a time as in the batch.
    single = evaluate(SHORT, result["model"], episodes=2, seed=3, batched=False)
    batched = evaluate(SHORT, result["model"], episodes=2, seed=3)
    for a, b in zip(single["episodes"], batched["episodes"], strict=True):
        assert a["success"] == b["success"] and a["length"] == b["length"]
        assert np.isclose(a["return"], b["return"], rtol=1e-5)


@pytest.mark.slow
def test_saved_model_reloads_and_evaluates_the_same_on_both_paths(tmp_path):
    result = train_bc(SHORT, tmp_path / "bc", episodes=2, epochs=2, eval_episodes=0, net_arch=[32, 32])
    single = evaluate(SHORT, result["model"], episodes=2, seed=3, batched=False)
    batched = evaluate_batched(SHORT, load_model(result["model"]), episodes=2, seed=3)
    routed = evaluate(SHORT, result["model"], episodes=2, seed=3)  # through the batch: the same figures
    for a, b, c in zip(single["episodes"], batched["episodes"], routed["episodes"]):
        assert a["success"] == b["success"] == c["success"] and a["length"] == b["length"] == c["length"]
        assert np.isclose(a["return"], b["return"], rtol=1e-5) and b["return"] == c["return"]
    assert routed["trajectory_episode0"].shape == single["trajectory_episode0"].shape
    np.testing.assert_allclose(routed["trajectory_episode0"], single["trajectory_episode0"], atol=1e-4)
    with pytest.raises(ValueError, match="batched=True: 'random' plays its episodes one at a time"):
        evaluate(SHORT, "random", episodes=1, batched=True)


@pytest.mark.slow
def test_a_model_trained_on_the_float32_core_runs_on_either(tmp_path, capsys):
    result = train_bc(SHORT.replace(dtype="float32"), tmp_path / "bc", episodes=2, epochs=2, eval_episodes=0,
                      net_arch=[32, 32])
    on_32 = evaluate(SHORT.replace(dtype="float32"), result["model"], episodes=2, seed=3)
    on_64 = evaluate(SHORT, result["model"], episodes=2, seed=3)
    assert [e["length"] for e in on_32["episodes"]] == [e["length"] for e in on_64["episodes"]]
    assert main(["rollout", "--policy", "expert", "--episodes", "1", "--max-steps", "50", "--dtype", "float32"]) == 0
    assert "expert" in capsys.readouterr().out


@pytest.mark.slow
def test_model_for_another_config_is_a_clear_error(tmp_path):
    result = train_bc(SHORT, tmp_path / "bc", episodes=1, epochs=1, eval_episodes=0, net_arch=[16])
    other = CascadeFormationConfig(max_steps=150, n_neighbours=2)
    with pytest.raises(ValueError, match="fit neither one follower"):
        evaluate(other, result["model"], episodes=1)


@pytest.mark.slow
def test_evaluate_command_matches_rollout_and_scores_against_the_expert(tmp_path, capsys):
    ev_json, ro_json = tmp_path / "ev.json", tmp_path / "ro.json"
    assert main(["evaluate", "--policy", "expert", "--episodes", "2", "--seed", "4", "--json", str(ev_json),
                 "--max-steps", "300", "--record", str(tmp_path / "rec")]) == 0
    assert main(["rollout", "--policy", "expert", "--episodes", "2", "--seed", "4", "--max-steps", "300",
                 "--json", str(ro_json)]) == 0
    ev, ro = json.loads(ev_json.read_text()), json.loads(ro_json.read_text())
    assert ev["episodes"] == ro["episodes"] and ev["summary"] == ro["summary"]
    assert abs(ev["normalized"]["return_vs_expert"] - 1.0) < 1e-9  # the expert scored against itself
    assert (tmp_path / "rec" / "episode_0.mp4").exists() and (tmp_path / "rec" / "trajectories.png").exists()
    assert "against the expert" in capsys.readouterr().out


def test_train_command_rejects_the_wrong_budget(capsys):
    assert main(["train", "bc", "--timesteps", "10"]) == 2
    assert "train bc takes --episodes" in capsys.readouterr().err


@pytest.mark.slow
def test_dagger_keeps_the_best_validated_iterate(tmp_path):
    import torch

    result = train_dagger(SHORT, tmp_path / "dagger", iterations=3, episodes_per_iteration=2,
                          epochs_per_iteration=1, eval_episodes=3, net_arch=[16])
    curve = result["curve"]
    scores = [(row["success_rate"], -row["collision_rate"]) for row in curve]
    assert result["selected_iteration"] == 1 + max(range(3), key=lambda i: (scores[i], -i))
    assert result["evaluation"] == curve[result["selected_iteration"] - 1]
    best, last = load_model(result["model"]), load_model(result["last_model"])
    same = all(torch.equal(a, b) for a, b in zip(best.policy.state_dict().values(), last.policy.state_dict().values()))
    assert same == (result["selected_iteration"] == 3)


@pytest.mark.slow
def test_bc_fit_weights_pull_the_fit_toward_heavier_samples():
    model = make_model(make_vec_env(SHORT, "shared", 1), seed=0, net_arch=[16])
    d = model.observation_space.shape[0]
    obs = np.zeros((400, d), dtype=np.float32)
    act = np.where(np.arange(400)[:, None] < 200, 0.5, -0.5).repeat(2, axis=1).astype(np.float32)
    weights = np.where(np.arange(400) < 200, 9.0, 1.0)
    bc_fit(model, obs, act, epochs=150, batch_size=400, learning_rate=1e-2, weights=weights)
    pred, _ = model.predict(obs[:1], deterministic=True)
    np.testing.assert_allclose(pred[0], [0.4, 0.4], atol=0.05)  # the weighted mean of the labels


@pytest.mark.slow
def test_dagger_learning_rate_decays_across_iterations(tmp_path, monkeypatch):
    import training.dagger as dagger

    rates = []
    real_fit = dagger.bc_fit

    def spy(model, obs, act, epochs, batch_size, learning_rate, *args, **kwargs):
        rates.append(learning_rate)
        return real_fit(model, obs, act, epochs, batch_size, learning_rate, *args, **kwargs)

    monkeypatch.setattr(dagger, "bc_fit", spy)
    train_dagger(SHORT, tmp_path / "dagger", iterations=3, episodes_per_iteration=1, epochs_per_iteration=1,
                 eval_episodes=0, net_arch=[8], learning_rate=1e-3, lr_decay=0.5)
    np.testing.assert_allclose(rates, [1e-3, 5e-4, 2.5e-4])


@pytest.mark.slow
def test_bc_fit_anneals_the_learning_rate_to_the_final_fraction(monkeypatch):
    import torch

    rates = []
    real_step = torch.optim.Adam.step

    def spy(self, *args, **kwargs):
        rates.append(self.param_groups[0]["lr"])
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", spy)
    model = make_model(make_vec_env(SHORT, "shared", 1), seed=0, net_arch=[8])
    d = model.observation_space.shape[0]
    obs, act = np.zeros((100, d), dtype=np.float32), np.zeros((100, 2), dtype=np.float32)
    bc_fit(model, obs, act, epochs=5, batch_size=10, learning_rate=1e-3, final_lr_fraction=0.01)
    assert len(rates) == 50
    np.testing.assert_allclose([rates[0], rates[-1]], [1e-3, 1e-5])
    assert all(a >= b for a, b in zip(rates, rates[1:]))
    with pytest.raises(ValueError, match="final_lr_fraction"):
        bc_fit(model, obs, act, epochs=1, batch_size=10, learning_rate=1e-3, final_lr_fraction=0.0)


def test_expert_data_with_action_noise_keeps_the_experts_labels():
    clean_obs, clean_act = collect_expert(SHORT, "shared", episodes=2, seed=3)
    noisy_obs, noisy_act = collect_expert(SHORT, "shared", episodes=2, seed=3, action_noise_std=0.2)
    n_slots = 2 * SHORT.n_followers
    # The same starts and the same first labels; then the noise takes the fleets elsewhere.
    np.testing.assert_array_equal(noisy_obs[:n_slots], clean_obs[:n_slots])
    np.testing.assert_array_equal(noisy_act[:n_slots], clean_act[:n_slots])
    assert not np.allclose(noisy_obs[-n_slots:], clean_obs[-n_slots:])
    # Labels are the expert's clean actions: smooth from step to step, where labels
    # holding N(0, 0.2) noise would jump by ~0.2.
    per_slot = noisy_act.reshape(-1, n_slots, 2)
    assert np.median(np.abs(np.diff(per_slot, axis=0))) < 0.02
    with pytest.raises(ValueError, match="action_noise_std"):
        collect_expert(SHORT, "shared", episodes=1, seed=0, action_noise_std=-0.1)


@pytest.mark.slow
def test_dagger_collects_through_collisions_on_request(tmp_path, monkeypatch):
    import training.bc as bc
    import training.demonstrations as demonstrations

    seen = []
    real = demonstrations.make_vec_env

    def spy(config, view, n_fleets):
        seen.append(config.terminate_on_collision)
        return real(config, view, n_fleets)

    monkeypatch.setattr(bc, "make_vec_env", spy)  # the model's env
    monkeypatch.setattr(demonstrations, "make_vec_env", spy)  # the data fleets'
    for through in (True, False):
        seen.clear()
        train_dagger(SHORT, tmp_path / f"d{through}", iterations=2, episodes_per_iteration=1, epochs_per_iteration=1,
                     eval_episodes=0, net_arch=[8], collect_through_collisions=through)
        # The model's env (first) is the scored config; the data fleets follow the option.
        assert seen[0] is True and set(seen[1:]) == {not through}


def test_return_normalized_between_random_actions_and_the_expert():
    from training.evaluation import evaluate_batched, normalize_by_expert

    config = CascadeFormationConfig(max_steps=200)
    expert = evaluate_batched(config, "expert", 4, seed=9)["summary"]
    random = evaluate_batched(config, "random", 4, seed=9)["summary"]
    assert random == evaluate_batched(config, "random", 4, seed=9)["summary"]  # seeded
    assert expert["mean_return"] > random["mean_return"]
    assert normalize_by_expert(random, expert, random)["return_vs_expert"] == 0.0
    assert normalize_by_expert(expert, expert, random)["return_vs_expert"] == 1.0
    half = {**random, "mean_return": 0.5 * (expert["mean_return"] + random["mean_return"])}
    assert abs(normalize_by_expert(half, expert, random)["return_vs_expert"] - 0.5) < 1e-12
    assert normalize_by_expert(expert, random, expert)["return_vs_expert"] is None  # "expert" no better than random


@pytest.mark.slow
def test_fit_critic_moves_only_the_value_function(tmp_path):
    import torch

    from training.ppo import fit_critic

    model = make_model(make_vec_env(SHORT, "shared", 2), 0, [16, 16], n_steps=32, batch_size=64)
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    fit_critic(model, 64, n_epochs=3, learning_rate=1e-3)
    changed = {name for name, p in model.policy.named_parameters() if not torch.equal(p, before[name])}
    assert changed and all("value_net" in name for name in changed)
    assert all(p.requires_grad for p in model.policy.parameters())  # unfrozen again
    assert model.n_epochs == 10 and model.lr_schedule(1.0) == 3e-4  # its own settings back
    assert type(model).__name__ == "PPO"  # PPO's own train() again


@pytest.mark.slow
def test_the_critic_warm_up_is_ppos_update_with_the_actor_frozen():
    import torch
    from stable_baselines3 import PPO

    from training import ppo

    def warmed(train_critic, **learn_kwargs):
        model = make_model(make_vec_env(SHORT, "shared", 2), 0, [16, 16], n_steps=32, batch_size=48)
        model.set_random_seed(0)
        saved = ppo.fit_critic.__globals__["_train_critic"]
        ppo.fit_critic.__globals__["_train_critic"] = train_critic
        try:
            ppo.fit_critic(model, 128, n_epochs=3, learning_rate=1e-3, **learn_kwargs)
        finally:
            ppo.fit_critic.__globals__["_train_critic"] = saved
        return model.policy.state_dict()

    through_ppo, critic_only = warmed(PPO.train), warmed(ppo._train_critic)
    assert all(torch.equal(through_ppo[k], critic_only[k]) for k in through_ppo)


@pytest.mark.slow
def test_a_checkpoint_taken_during_the_critic_warm_up_saves_and_loads(tmp_path):
    from training.ppo import fit_critic
    from training.sb3_models import atomic_checkpoint_callback

    model = make_model(make_vec_env(SHORT, "shared", 2), 0, [16, 16], n_steps=32, batch_size=64)
    fit_critic(model, 128, n_epochs=1, learning_rate=1e-3,
               callback=atomic_checkpoint_callback(32, tmp_path, "warm"))
    saved = sorted(tmp_path.glob("warm_*.zip"))
    assert saved and type(model).__name__ == "PPO"
    assert type(load_model(saved[-1])).__name__ == "PPO"


@pytest.mark.slow
def test_fine_tune_follows_its_seed(tmp_path):
    import torch

    bc = train_bc(SHORT, tmp_path / "bc", episodes=1, epochs=1, eval_episodes=0, net_arch=[16])
    kw = dict(init=bc["model"], n_fleets=2, n_steps=16, batch_size=32, progress_bar=False, eval_episodes=0)
    runs = [train_ppo(SHORT, tmp_path / f"ft{i}", 64, seed=seed, **kw) for i, seed in enumerate((3, 3, 4))]
    params = [load_model(r["model"]).policy.state_dict() for r in runs]
    assert all(torch.equal(params[0][k], params[1][k]) for k in params[0])
    assert not all(torch.equal(params[0][k], params[2][k]) for k in params[0])


@pytest.mark.slow
@pytest.mark.parametrize("view", ["shared", "central"])
def test_expert_imitation_labels_the_visited_near_contact_states_with_the_expert(view):
    """Replaying the rollout's actions on a fresh env, a fresh expert asked once per step gives the kept labels."""
    from baselines.policies import expert_policy
    from training.demonstrations import near_contact
    from training.expert_imitation import ExpertImitation

    cfg = CROWDED
    venv = make_vec_env(cfg, view, 4)
    model = make_model(venv, seed=0, net_arch=[16], n_steps=64, batch_size=64, n_epochs=1)
    imitation = ExpertImitation(cfg, steps=4, batch_size=32, learning_rate=1e-3, seed=0)
    model.learn(64, callback=imitation)  # one rollout: the buffer holds every step it kept from
    # PPO's update left the buffer flattened env-major: back to (step, env, ...).
    buffer = model.rollout_buffer
    seen_obs = buffer.observations.reshape(venv.num_envs, 64, -1).swapaxes(0, 1)
    taken = buffer.actions.reshape(venv.num_envs, 64, -1).swapaxes(0, 1)
    replay = make_vec_env(cfg, view, 4)
    replay.seed(0)
    obs = replay.reset()
    expert = expert_policy(replay)
    kept_obs, kept_act = [], []
    for t in range(64):
        np.testing.assert_array_equal(obs, seen_obs[t])
        labels = expert.actions().reshape(replay.num_envs, -1).astype(np.float32)
        rows = obs.reshape(-1, obs.shape[-1] // (1 if view == "shared" else cfg.n_followers))
        near = near_contact(cfg, rows).reshape(len(obs), -1).any(axis=1)
        kept_obs.append(obs[near])
        kept_act.append(labels[near])
        obs, *_ = replay.step(np.clip(taken[t], -1.0, 1.0))
    kept_obs, kept_act = np.concatenate(kept_obs), np.concatenate(kept_act)
    assert imitation.samples == len(kept_obs) > 0
    np.testing.assert_array_equal(imitation._obs[:imitation.samples], kept_obs)
    np.testing.assert_array_equal(imitation._act[:imitation.samples], kept_act)


@pytest.mark.slow
def test_expert_imitation_fits_the_actor_only_and_not_while_it_is_frozen():
    import torch

    from training.expert_imitation import ExpertImitation
    from training.ppo import fit_critic

    cfg = CROWDED
    model = make_model(make_vec_env(cfg, "shared", 4), seed=0, net_arch=[16], n_steps=32, batch_size=64, n_epochs=1)
    imitation = ExpertImitation(cfg, steps=50, batch_size=64, learning_rate=3e-3, seed=0)

    def state():
        return {k: v.clone() for k, v in model.policy.state_dict().items()}

    def mse():
        n = imitation.samples
        with torch.no_grad():
            mean = model.policy.get_distribution(torch.as_tensor(imitation._obs[:n])).distribution.mean
        return float(torch.mean((mean - torch.as_tensor(imitation._act[:n])) ** 2))

    before = state()
    fit_critic(model, 96, n_epochs=1, learning_rate=1e-3, callback=imitation)  # 3 rollouts, actor frozen
    after_warmup = state()
    actor = [k for k in before if k.startswith(("mlp_extractor.policy_net", "action_net"))]
    assert imitation.samples > 0 and all(torch.equal(before[k], after_warmup[k]) for k in actor)
    error = mse()
    model.learn(64, callback=imitation, reset_num_timesteps=False)  # two rollouts, two PPO updates
    assert mse() < error
    # log_std is PPO's alone: an imitation fit moves the actor, not the exploration or the critic.
    snapshot = state()
    imitation._fit()
    moved = state()
    assert any(not torch.equal(snapshot[k], moved[k]) for k in actor)
    assert all(torch.equal(snapshot[k], moved[k]) for k in moved if k not in actor)


@pytest.mark.slow
def test_fine_tune_with_expert_imitation_reports_its_samples_and_checks_its_settings(tmp_path):
    dagger = train_dagger(CROWDED, tmp_path / "dagger", iterations=1, episodes_per_iteration=2,
                          epochs_per_iteration=1, eval_episodes=0, net_arch=[16])
    common = dict(init=dagger["model"], n_fleets=4, n_steps=32, batch_size=64, progress_bar=False, eval_episodes=0,
                  finetune_hard_start_probe_episodes=0)
    tuned = train_ppo(CROWDED, tmp_path / "tuned", 256, finetune_imitation_steps=2, **common)
    plain = train_ppo(CROWDED, tmp_path / "plain", 256, finetune_imitation_steps=0, **common)
    assert tuned["imitation_samples"] > 0 and plain["imitation_samples"] == 0
    for bad, message in [({"finetune_imitation_steps": -1}, "finetune_imitation_steps must be an integer >= 0"),
                         ({"finetune_imitation_steps": 1.5}, "finetune_imitation_steps must be an integer >= 0"),
                         ({"finetune_imitation_batch_size": 0},
                          "finetune_imitation_batch_size must be an integer >= 1"),
                         ({"finetune_imitation_learning_rate": float("nan")},
                          "finetune_imitation_learning_rate must be a finite number > 0")]:
        with pytest.raises(ValueError, match=message):
            train_ppo(CROWDED, tmp_path / "bad", 64, **{**common, **bad})
