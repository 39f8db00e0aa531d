"""The behaviour-learning options that the competent-agents screen measures, each on a fixed case against a direct
computation, and the `paper` preset left as published."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from tpc_core import behavior
from tpc_core.agent import Agent
from tpc_core.cli_config import flatten
from tpc_core.config import METHODS, MODEL_FREE, make_config, setting, to_dict
from tpc_core.nets import Actor, TruncatedNormal

#: The `paper` preset of every method as it was before these options existed (written by the commit before them).
PAPER_SNAPSHOT = Path(__file__).parent / "data" / "paper_preset.json"
NEW_FIELDS = {"env": {"jump_p", "obs"}, "model": {"actor_dist", "norm_act", "gru", "reward_head", "value_head"},
              "objective": {"kl_balance"},
              "behavior": {"return_norm", "return_norm_decay", "critic_ema", "critic_reg", "reset_every"},
              "train": {"frozen_model"}}


def test_the_paper_preset_is_unchanged_and_the_new_options_are_off_in_it():
    old = json.loads(PAPER_SNAPSHOT.read_text())
    assert set(old) == set(METHODS) - {"curl", "dbc"}  # the methods that existed then
    for method in old:
        new = json.loads(json.dumps(to_dict(make_config("paper", method))))
        new.pop("sac")  # the model-free baselines' section, added since (unused by these methods)
        for section, names in NEW_FIELDS.items():
            for name in names:
                new[section].pop(name)
        assert new == old[method], method
        cfg = make_config("paper", method)
        assert cfg.model.actor_dist == "tanh_normal" and cfg.behavior.return_norm == "none"
        assert cfg.behavior.critic_ema == 0 and cfg.behavior.critic_reg == 0 and cfg.objective.kl_balance == 0
        assert cfg.model.norm_act == "elu" and cfg.model.gru == "gru"
        assert cfg.model.reward_head == "gaussian" and cfg.model.value_head == "mse"


def test_each_cpu_preset_is_its_predecessor_with_the_screens_changes_and_nothing_else():
    """``cpu_v2`` is ``cpu_v1`` (the preset of every checkpoint before issue 41) with the changes the screen's first
    two stages kept; ``cpu`` is ``cpu_v2`` with DreamerV2's actor as it collects (the third stage's)."""
    from tpc_core.results.preset_curves import preset_changes

    for method in set(METHODS) - set(MODEL_FREE):
        v2, v3 = (flatten(to_dict(make_config(p, method))) for p in ("cpu_v2", "cpu"))
        assert v2["preset"] == "cpu_v2" and v3["preset"] == "cpu"
        assert {k: v2[k] for k in preset_changes(method, "cpu_v1", "cpu_v2")} == {
            "model.reward_head": "twohot", "model.value_head": "twohot",
            "model.norm_act": "ln_silu", "model.gru": "ln_gru", "behavior.critic_ema": 0.02,
            "behavior.critic_reg": 1.0, "train.eval_episodes": 5}, method
        old = preset_changes(method, "cpu_v2", "cpu")
        assert {k: v3[k] for k in old} == {
            "model.actor_dist": "trunc_normal", "behavior.collect": "sample", "behavior.expl_noise": 0.0}, method
        assert old["behavior.collect"] == "mode" and old["behavior.expl_noise"] == 0.3


def test_the_old_checkpoints_read_as_runs_of_the_preset_they_trained_on():
    """A shipped checkpoint whose card (version 4) says "cpu" reads as a ``cpu_v1`` run, the setting that
    sweeps/shipped.toml builds; one whose card (version 5) says "cpu" reads as a ``cpu_v2`` run, the setting its
    stored config holds (the competent preset's first confirmation runs)."""
    from tpc_core.card import CARD_VERSION
    from tpc_core.checkpoint import read_card
    from tpc_core.sweep_file import load_sweep

    root = Path(__file__).resolve().parent.parent
    runs = [r for r in load_sweep(root / "sweeps" / "shipped.toml").runs if r.replay is None]
    assert runs
    for run in runs:
        card = read_card(root / run.export)
        assert card.version == CARD_VERSION and card.preset == card.config["preset"] == run.config.preset == "cpu_v1"
        assert setting(card.config) == setting(to_dict(run.config)), run.name
    agents = [p for p in sorted((root / "checkpoints").rglob("*.safetensors")) if ".probe-" not in p.name]
    v2_runs = [p for p in agents if read_card(p).preset == "cpu_v2"]
    assert v2_runs  # the first confirmation runs (checkpoints/study)
    for path in v2_runs:
        card = read_card(path)
        assert card.config["preset"] == "cpu_v2"
        assert setting(card.config) == setting(to_dict(make_config("cpu_v2", card.method, **_as_changes(card)))), path


def _as_changes(card) -> dict:
    """The run-specific fields of a card's config (task, background, seed, reward weight) as make_config changes."""
    env, train = card.config["env"], card.config["train"]
    return {"env": {"task": env["task"], "background": env["background"]}, "train": {"seed": train["seed"]},
            "objective": {"scales": card.config["objective"]["scales"]}}


def test_truncated_normal_stays_in_bounds_integrates_to_one_and_has_the_closed_form_mean():
    loc, scale = torch.tensor([0.9, -0.3, 0.0]), torch.tensor([0.1, 2.0, 0.5])
    dist = TruncatedNormal(loc, scale)
    torch.manual_seed(0)
    x = dist.rsample((100_000,))
    assert x.min() >= -1 and x.max() <= 1
    grid = torch.linspace(-1, 1, 20_001)[:, None].expand(-1, 3)
    mass = dist.log_prob(grid).exp().mean(0) * 2  # the density's integral over [-1, 1]
    torch.testing.assert_close(mass, torch.ones(3), atol=2e-3, rtol=0)
    torch.testing.assert_close(x.mean(0), dist.mean, atol=1e-2, rtol=0)
    # against the untruncated density, renormalised: log N(x; mu, s) - log Z
    z = torch.special.ndtr((1 - loc) / scale) - torch.special.ndtr((-1 - loc) / scale)
    direct = torch.distributions.Normal(loc, scale).log_prob(torch.tensor([0.5, 0.5, 0.5])) - z.log()
    torch.testing.assert_close(dist.log_prob(torch.tensor([0.5, 0.5, 0.5])), direct)


def test_truncated_normal_samples_carry_gradients_to_mean_and_std():
    loc = torch.tensor([0.2], requires_grad=True)
    scale = torch.tensor([0.5], requires_grad=True)
    torch.manual_seed(0)
    TruncatedNormal(loc, scale).rsample((1000,)).mean().backward()
    assert loc.grad is not None and loc.grad.item() > 0.5  # moving the mean moves the samples
    assert scale.grad is not None and math.isfinite(scale.grad.item())


def test_the_truncated_actor_bounds_its_std_and_acts_at_its_mode():
    torch.manual_seed(0)
    actor = Actor(8, 2, 16, 1, kind="trunc_normal")
    with torch.no_grad():
        actor.net[-1].bias.copy_(torch.tensor([30.0, -30.0, 30.0, -30.0]))  # extreme pre-activations
    feat = torch.zeros(4, 8)
    mean, std = actor.params(feat)
    assert torch.all(std >= 0.1) and torch.all(std <= 2.1) and torch.all(mean.abs() <= 1)
    torch.testing.assert_close(actor.mode(feat), mean.clamp(-1, 1))
    assert actor(feat).rsample().shape == (4, 2) and actor(feat).log_prob(actor.mode(feat)).shape == (4,)
    with pytest.raises(ValueError, match="actor_dist must be one of"):
        Actor(8, 2, 16, 1, kind="beta")


def test_percentile_scale_is_the_ema_of_the_5_to_95_range_floored_at_one():
    norm = behavior.PercentileScale(decay=0.99)
    first = torch.arange(101, dtype=torch.float32)  # percentiles 5 and 95 are 5 and 95
    assert float(norm.update(first)) == pytest.approx(90.0)  # the first batch sets the EMA
    second = first * 2  # 10 and 190
    assert float(norm.update(second)) == pytest.approx(0.99 * 90 + 0.01 * 180)
    small = behavior.PercentileScale()
    assert float(small.update(torch.linspace(0, 0.5, 50))) == 1.0  # small returns are not scaled up


def test_return_normalisation_divides_the_actor_returns_by_the_scale(fake_batch):
    """On a fixed batch, the actor's gradient with return_norm = percentile (and no entropy) is the plain
    gradient divided by max(1, P95 - P5) of the same returns."""
    grads, scales = {}, {}
    for norm in ("none", "percentile"):
        cfg = make_config("debug", "tpc", behavior={"return_norm": norm, "actor_entropy": 0.0})
        torch.manual_seed(0)
        agent = Agent(cfg, 1, device="cpu")
        batch = fake_batch(cfg)
        torch.manual_seed(1)
        loss, _, out = agent.model_loss(batch)
        start = out.states.map(lambda x: x.detach().flatten(0, 1))
        torch.manual_seed(2)
        im = agent.imagine_returns(start)
        returns = im.returns
        if norm == "percentile":
            scale = agent.return_scale.update(returns)
            flat = returns.detach().flatten()
            expected = (torch.quantile(flat, 0.95) - torch.quantile(flat, 0.05)).clamp_min(1.0)
            torch.testing.assert_close(scale, expected)
            returns, scales[norm] = returns / scale, float(scale)
        behavior.actor_loss(returns).backward()
        grads[norm] = torch.cat([p.grad.flatten() for p in agent.actor.parameters()])
    torch.testing.assert_close(grads["percentile"] * scales["percentile"], grads["none"], rtol=1e-4, atol=1e-7)


def test_the_slow_critic_moves_toward_the_critic_at_its_rate():
    target, source = torch.nn.Linear(3, 1), torch.nn.Linear(3, 1)
    before = [p.clone() for p in target.parameters()]
    behavior.ema_update(target, source, 0.02)
    for t, b, s in zip(target.parameters(), before, source.parameters(), strict=True):
        torch.testing.assert_close(t, 0.98 * b + 0.02 * s)


def test_the_critic_regulariser_pulls_toward_the_slow_values():
    value, returns, slow = torch.tensor([[1.0], [2.0]]), torch.tensor([[1.0], [2.0]]), torch.tensor([[3.0], [2.0]])
    assert float(behavior.value_loss(value, returns)) == 0.0
    # 1/2 (1 - 3)^2 at the first step, summed over steps, mean over starts
    assert float(behavior.value_loss(value, returns, slow=slow, reg=1.0)) == pytest.approx(2.0)
    assert float(behavior.value_loss(value, returns, slow=slow, reg=0.5)) == pytest.approx(1.0)


def test_the_slow_critic_agent_updates_its_target_every_update_and_bootstraps_from_the_critic(fake_batch):
    cfg = make_config("debug", "tpc", behavior={"critic_ema": 0.5, "critic_reg": 1.0, "target_every": 2})
    torch.manual_seed(0)
    agent = Agent(cfg, 1, device="cpu")
    before = [p.clone() for p in agent.target_value.parameters()]
    agent.train_step(fake_batch(cfg))
    after = list(agent.target_value.parameters())
    value = list(agent.value.parameters())
    for a, b, v in zip(after, before, value, strict=True):  # the EMA moved half way to the updated critic
        torch.testing.assert_close(a, 0.5 * b + 0.5 * v)
    with pytest.raises(ValueError, match="critic_reg .* needs behavior.critic_ema > 0"):
        make_config("debug", "tpc", behavior={"critic_reg": 1.0})


def test_resetting_the_behaviour_learner_keeps_the_world_model_and_starts_the_rest_afresh(fake_batch):
    """``behavior.reset_every``'s reset: new actor, critic (a two-hot critic at zero logits again), target critic,
    return scale and optimisers; the world model, its optimiser's state and the update count are kept."""
    cfg = make_config("debug", "dreamer", model={"value_head": "twohot"}, behavior={"return_norm": "percentile"})
    torch.manual_seed(0)
    agent = Agent(cfg, 1, device="cpu")
    batch = fake_batch(cfg)
    for _ in range(2):
        agent.train_step(batch)
    wm = {k: v.clone() for k, v in agent.wm.state_dict().items()}
    actor = [q.clone() for q in agent.actor.parameters()]
    model_optim, updates = agent.optims["model"], agent.updates
    assert agent.optims["actor"].state and float(agent.return_scale.high - agent.return_scale.low) != 0
    agent.reset_behavior()
    assert all(torch.equal(v, agent.wm.state_dict()[k]) for k, v in wm.items())
    assert agent.optims["model"] is model_optim and model_optim.state and agent.updates == updates
    assert not agent.optims["actor"].state and not agent.optims["value"].state
    assert all(not torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters(), strict=True))
    assert not agent.value[-1].weight.any() and not agent.value[-1].bias.any()  # a flat prediction of 0 again
    assert all(torch.equal(a, b) for a, b in zip(agent.value.parameters(), agent.target_value.parameters(),
                                                  strict=True))
    assert float(agent.return_scale.high - agent.return_scale.low) == 0  # a new, unfilled EMA
    assert {id(q) for q in agent.optims["actor"].param_groups[0]["params"]} == {id(q) for q in agent.actor.parameters()}
    metrics = agent.train_step(batch)
    assert all(math.isfinite(v) for v in metrics.values()) and agent.optims["actor"].state
    with pytest.raises(ValueError, match="reset_every re-initialises the behaviour learner of a world model"):
        make_config("debug", "curl", behavior={"reset_every": 80})
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="behavior.reset_every must be an integer from 0"):
            make_config("debug", "tpc", behavior={"reset_every": bad})


@pytest.mark.parametrize("change", [{"model": {"actor_dist": "trunc_normal"}},
                                    {"model": {"norm_act": "ln_silu", "gru": "ln_gru"}},
                                    {"objective": {"kl_balance": 0.8, "free_nats": 1.0}},
                                    {"model": {"reward_head": "twohot", "value_head": "twohot"}},
                                    {"behavior": {"return_norm": "percentile"}},
                                    {"behavior": {"critic_ema": 0.02, "critic_reg": 1.0}}])
def test_each_option_trains_saves_and_loads(tmp_path, fake_batch, change):
    from tpc_core import checkpoint

    cfg = make_config("debug", "dreamer", **change)
    torch.manual_seed(0)
    agent = Agent(cfg, 1, device="cpu")
    metrics = agent.train_step(fake_batch(cfg))
    assert all(math.isfinite(v) for v in metrics.values())
    path = checkpoint.save(tmp_path / "a.safetensors", agent, {}, optimizer=True)
    loaded = checkpoint.load(path, resume=True)[0]
    for k, v in agent.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    obs = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    torch.testing.assert_close(loaded.act(obs)[0], agent.act(obs)[0])


#: Every candidate at once, as a preset that keeps several of them would set them.
ALL_OPTIONS = {"model": {"actor_dist": "trunc_normal", "norm_act": "ln_silu", "gru": "ln_gru",
                         "reward_head": "twohot", "value_head": "twohot"},
               "behavior": {"return_norm": "percentile", "actor_entropy": 3e-4, "critic_ema": 0.02, "critic_reg": 1.0}}


@pytest.mark.parametrize("method", ["tpc", "dreamer"])
def test_every_option_at_once_trains_saves_and_resumes(tmp_path, fake_batch, method):
    """The candidates combined (each world-model objective keeps its own terms; Dreamer also with KL
    balancing): a few updates stay finite and a resumed agent continues exactly where the saved one was."""
    from tpc_core import checkpoint

    change = {**ALL_OPTIONS, "objective": {"kl_balance": 0.8, "free_nats": 1.0}} if method == "dreamer" else ALL_OPTIONS
    cfg = make_config("debug", method, **change)
    torch.manual_seed(0)
    agent = Agent(cfg, 1, device="cpu")
    batch = fake_batch(cfg)
    for _ in range(3):
        metrics = agent.train_step(batch)
        assert all(math.isfinite(v) for v in metrics.values()), metrics
    path = checkpoint.save(tmp_path / "a.safetensors", agent, {}, optimizer=True)
    loaded = checkpoint.load(path, resume=True)[0]
    torch.manual_seed(1)
    after = agent.train_step(batch)
    torch.manual_seed(1)
    assert loaded.train_step(batch) == pytest.approx(after, rel=1e-5, abs=1e-6)


def test_kl_balancing_keeps_the_value_and_splits_the_gradient_between_prior_and_posterior():
    from tpc_core.objectives import _kl
    from tpc_core.rssm import Latent

    def latent():
        g = torch.Generator().manual_seed(0)
        t = [torch.randn(3, 4, generator=g).requires_grad_() for _ in range(4)]
        pm, ps, qm, qs = t[0], t[1].exp(), t[2], t[3].exp()
        return Latent(torch.zeros(3, 2), qm, qm, pm, ps, qm, qs), t

    plain, balanced = latent(), latent()
    value = _kl(plain[0], free_nats=0.0)
    alpha = 0.8
    bal = _kl(balanced[0], free_nats=0.0, balance=alpha)
    torch.testing.assert_close(value, bal)  # the same number
    value.backward()
    bal.backward()
    for i, share in ((0, alpha), (2, 1 - alpha)):  # prior mean gets alpha of the gradient, posterior mean the rest
        torch.testing.assert_close(balanced[1][i].grad, share * plain[1][i].grad)
    # free nats clip each side as defined: below the threshold no gradient reaches either
    low, t = latent()
    assert float(_kl(low, free_nats=1e6, balance=alpha).detach()) == -1e6
    _kl(low, free_nats=1e6, balance=alpha).backward()
    assert all(x.grad is None or float(x.grad.abs().sum()) == 0 for x in t)


def test_layernorm_gru_keeps_its_state_at_first_and_the_options_keep_the_default_names():
    from tpc_core.nets import LayerNormGRUCell

    torch.manual_seed(0)
    cell = LayerNormGRUCell(4, 6)
    x, h = torch.randn(5, 4), torch.randn(5, 6)
    out = cell(x, h)
    assert out.shape == (5, 6) and torch.all(out.abs() <= torch.maximum(h.abs(), torch.ones(())) + 1e-6)
    # update bias -1: at the start the new state stays nearer the old one than the candidate
    assert float((out - h).abs().mean().detach()) < float(h.abs().mean())
    plain = set(Agent(make_config("debug", "tpc"), 1, device="cpu").state_dict())
    ln = set(Agent(make_config("debug", "tpc", model={"norm_act": "ln_silu", "gru": "ln_gru"}), 1,
                   device="cpu").state_dict())
    assert "wm.rssm.prior_net.2.weight" in plain and "wm.rssm.gru.weight_ih" in plain  # as shipped files hold
    assert "wm.rssm.gru.norm.weight" in ln and "wm.rssm.prior_net.1.weight" in ln  # the LayerNorm after Linear


def test_symlog_two_hot_round_trips_and_its_log_prob_peaks_at_the_target():
    from tpc_core import twohot

    y = torch.tensor([-1000.0, -3.7, -0.2, 0.0, 0.05, 1.0, 12.5, 400.0])
    torch.testing.assert_close(twohot.symexp(twohot.symlog(y)), y, rtol=1e-5, atol=1e-6)
    target = twohot.encode(y)
    assert target.shape == (8, twohot.BINS)
    torch.testing.assert_close(target.sum(-1), torch.ones(8))
    assert int((target > 0).sum(-1).max()) <= 2  # two neighbouring bins at most
    # the expected bin of the two-hot is symlog(y) itself: decoding its (log) weights gives y back
    torch.testing.assert_close(twohot.decode(torch.log(target + 1e-30)), y, rtol=1e-4, atol=1e-4)
    # a head whose softmax is the target scores best on it
    best = twohot.log_prob(torch.log(target + 1e-30), y)
    flat = twohot.log_prob(torch.zeros(8, twohot.BINS), y)
    assert torch.all(best > flat)
    assert float(twohot.decode(torch.zeros(1, twohot.BINS))) == pytest.approx(0.0, abs=1e-5)  # zero-init: 0


def test_the_two_hot_heads_start_flat_and_their_loss_is_the_cross_entropy(fake_batch):
    from tpc_core import twohot

    cfg = make_config("debug", "tpc", model={"reward_head": "twohot", "value_head": "twohot"})
    torch.manual_seed(0)
    agent = Agent(cfg, 1, device="cpu")
    feat = torch.randn(5, agent.wm.rssm.feat_dim)
    torch.testing.assert_close(agent.wm.reward_mean(feat), torch.zeros(5), atol=1e-5, rtol=0)
    batch = fake_batch(cfg)
    _, terms, out = agent.model_loss(batch)
    expected = twohot.log_prob(out.reward_logits, out.reward).mean()
    torch.testing.assert_close(terms["reward"], expected)
    logits, returns = torch.zeros(3, 4, twohot.BINS), torch.full((3, 4), 2.0)
    loss = behavior.twohot_value_loss(logits, returns)
    torch.testing.assert_close(loss, -twohot.log_prob(logits, returns).sum(0).mean())
