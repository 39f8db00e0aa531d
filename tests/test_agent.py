"""Behaviour learning, the RSSM, gradient routing and one training step of the agent, on fake batches."""

from __future__ import annotations

import math

import pytest
import torch

from tpc_core import behavior
from tpc_core.agent import Agent
from tpc_core.config import make_config
from tpc_core.rssm import RSSM


def _paper_v_lambda(reward, value, gamma, lam):
    """Paper eq. 8 by its definition: lambda-weighted n-step returns V_N^k, horizon L = len(value) - 1."""
    L = value.shape[0] - 1
    out = []
    for tau in range(L):
        def v_n(k, tau=tau):
            h = min(tau + k, L)
            return sum(gamma ** (n - tau) * reward[n] for n in range(tau, h)) + gamma ** (h - tau) * value[h]
        m = L - tau
        out.append((1 - lam) * sum(lam ** (n - 1) * v_n(n) for n in range(1, m)) + lam ** (m - 1) * v_n(m))
    return torch.stack(out)


def test_lambda_return_equals_paper_definition():
    g = torch.Generator().manual_seed(1)
    reward, value = torch.randn(15, 3, generator=g), torch.randn(15, 3, generator=g)
    ours = behavior.lambda_return(reward[:-1], value[1:], value[-1], 0.99, 0.95)
    torch.testing.assert_close(ours, _paper_v_lambda(reward, value, 0.99, 0.95))
    # lambda = 0 is the one-step TD target, lambda = 1 the discounted sum bootstrapped at the end
    torch.testing.assert_close(behavior.lambda_return(reward[:-1], value[1:], value[-1], 0.9, 0.0),
                               reward[:-1] + 0.9 * value[1:])


def test_dynamics_smoothing_noise_has_prior_std_and_no_gradient():
    torch.manual_seed(0)
    rssm = RSSM(code_dim=4, deter_dim=8, hidden=8, action_dim=1, embed_dim=6, smoothing=True)
    code = torch.randn(3, 4096, 4, requires_grad=True)
    states = rssm.observe(code, torch.zeros(3, 4096, 1))
    eps = states.feed - states.code
    torch.testing.assert_close(eps.std(1), states.prior_std.mean(1), atol=0.05, rtol=0.05)
    # sg(sigma^2): the noise scale carries no gradient into the prior network
    grads = torch.autograd.grad(states.feed.sum(), list(rssm.prior_net.parameters()), allow_unused=True)
    assert all(g is None for g in grads)
    off = RSSM(4, 8, 8, 1, 6, smoothing=False).observe(code, torch.zeros(3, 4096, 1))
    assert torch.equal(off.feed, off.code)


def _grads(module):
    return [p.grad for p in module.parameters()]


@pytest.mark.parametrize("method", ["tpc", "spc", "unstable_tpc", "tpc_no_smoothing", "tpc_separate_reward"])
def test_train_step_updates_and_logs_every_term(method, fake_batch):
    torch.manual_seed(0)
    cfg = make_config("debug", method)
    agent = Agent(cfg, 1, device="cpu")
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    metrics = agent.train_step(fake_batch(cfg))
    assert {f"term/{k}" for k in cfg.objective.scales} <= set(metrics)
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())
    changed = {k.split(".")[0] for k, v in agent.state_dict().items() if not torch.equal(v, before[k])}
    assert {"wm", "actor", "value"} <= changed
    assert agent.updates == 1 and agent.skipped_updates == 0


def test_actor_gradients_flow_through_dynamics_but_do_not_update_model(fake_batch):
    torch.manual_seed(0)
    cfg = make_config("debug", "tpc")
    agent = Agent(cfg, 1, device="cpu")
    _, _, out = agent.model_loss(fake_batch(cfg))
    start = out.states.map(lambda x: x.detach().flatten(0, 1))
    from tpc_core.agent import frozen

    with frozen(agent.wm, agent.value):
        returns = agent.imagine_returns(start).returns
        behavior.actor_loss(returns).backward()
    assert all(g is None for g in _grads(agent.wm))
    assert any(g is not None and g.abs().sum() > 0 for g in _grads(agent.actor))
    # the first action reaches the rewards only through the dynamics: its gradient must be non-zero
    first = []

    def policy(state):
        action = agent.actor(state.feat()).rsample()
        if not first:
            action.retain_grad()
            first.append(action)
        return action

    states, _ = agent.wm.rssm.imagine(start, policy, 3)
    agent.wm.reward_mean(states.feat()).sum().backward()
    assert first[0].grad.abs().sum() > 0


def test_separate_reward_gives_no_reward_gradient_to_encoder(fake_batch):
    torch.manual_seed(0)
    cfg = make_config("debug", "tpc_separate_reward")
    agent = Agent(cfg, 1, device="cpu")
    _, terms, _ = agent.model_loss(fake_batch(cfg))
    terms["reward"].backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in agent.wm.encoder.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.wm.reward.parameters())
    agent.zero_grad()
    cfg2 = make_config("debug", "tpc")
    agent2 = Agent(cfg2, 1, device="cpu")
    _, terms2, _ = agent2.model_loss(fake_batch(cfg2))
    terms2["reward"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent2.wm.encoder.parameters())


def test_non_finite_loss_skips_update_with_warning(fake_batch):
    torch.manual_seed(0)
    cfg = make_config("debug", "tpc")
    agent = Agent(cfg, 1, device="cpu")
    batch = fake_batch(cfg)
    batch["reward"][0, 0] = float("nan")
    before = {k: v.clone() for k, v in agent.wm.state_dict().items()}
    with pytest.warns(RuntimeWarning, match="non-finite"):
        agent.train_step(batch)
    assert agent.skipped_updates == 1
    assert all(torch.equal(v, before[k]) for k, v in agent.wm.state_dict().items())


def test_act_returns_bounded_actions_and_recurrent_state():
    torch.manual_seed(0)
    agent = Agent(make_config("debug", "tpc"), 2, device="cpu")
    obs = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8)
    action, state, latent = agent.act(obs, explore=True)
    assert action.shape == (3, 2) and action.abs().max() <= 1
    assert torch.equal(state[1], action) and state[0] is latent  # the next call's (latent, action)
    assert latent.deter.shape == (3, agent.cfg.model.deter_dim)
    action2, _, latent2 = agent.act(obs, state, explore=False)
    action3, _, _ = agent.act(obs, state, explore=False)
    torch.testing.assert_close(action2, action3)  # the mode policy is deterministic
    _, _, fresh = agent.act(obs, explore=False)
    assert not torch.equal(latent2.deter, fresh.deter)  # the recurrent state carries the past


def test_acting_uses_clean_codes_unless_act_smoothing_asks_for_the_authors_noise():
    obs = torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8)
    for act_smoothing in (False, True):
        torch.manual_seed(0)
        agent = Agent(make_config("debug", "tpc", behavior={"act_smoothing": act_smoothing}), 2, device="cpu")
        _, state, first = agent.act(obs)
        _, _, latent = agent.act(obs, state)
        noise = latent.feed - latent.code  # what the actor sees beyond the encoder's code
        if act_smoothing:  # the prior std of the step, drawn afresh: N(0, sg(sigma_t^2)) per dimension
            assert noise.abs().min() > 0 and 0.3 < (noise / latent.prior_std).std() < 3
        else:
            assert torch.equal(latent.feed, latent.code) and torch.equal(first.feed, first.code)
    torch.manual_seed(0)  # no smoothing in the model (the ablation): nothing to add
    agent = Agent(make_config("debug", "tpc_no_smoothing", behavior={"act_smoothing": True}), 2, device="cpu")
    _, _, latent = agent.act(obs)
    assert torch.equal(latent.feed, latent.code)


def test_actor_entropy_bonus_is_added_to_every_return_and_pulls_a_saturated_actor_back():
    returns, entropy = torch.randn(5, 7), torch.randn(5, 7)
    # 5 steps of return 1 and -log pi 2 at eta 0.1: each sequence's objective is 5 x 1.2
    ones = torch.ones(5, 7)
    torch.testing.assert_close(behavior.actor_loss(ones, None, 2 * ones, 0.1), torch.tensor(-6.0))
    assert torch.equal(behavior.actor_loss(returns, None, entropy, 0.0), behavior.actor_loss(returns))
    from tpc_core.nets import Actor

    torch.manual_seed(0)
    actor = Actor(6, 1, 16, 2, init_std=0.2)
    with torch.no_grad():  # saturate: pre-squash mean near 4.5 of 5, as in a stuck run
        actor.net[-1].bias[0] = 7.4
    feat = torch.randn(256, 6)
    before = actor.stats(feat)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    for _ in range(50):
        dist = actor(feat)
        loss = behavior.actor_loss(torch.zeros(1, 256), None, -dist.log_prob(dist.rsample())[None], 1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = actor.stats(feat)
    assert before["actor/mean_abs"] > 4.4 and before["actor/mode_abs"] > 0.999
    assert after["actor/mean_abs"] < 1.0 and after["actor/mode_abs"] < 0.9


def test_actor_diagnostics_report_the_executed_mode_for_each_distribution():
    """``actor/mode_abs`` is the |action| that :meth:`Actor.mode` executes: for the truncated Normal the mean
    itself (already in [-1, 1]), for the tanh Normal tanh of the pre-squash mean."""
    from tpc_core.nets import Actor

    torch.manual_seed(0)
    feat = torch.randn(64, 6)
    for kind in ("trunc_normal", "tanh_normal"):
        actor = Actor(6, 1, 16, 2, kind=kind)
        with torch.no_grad():  # saturated: the mean at its bound
            actor.net[-1].bias[0] = 40.0
        stats = actor.stats(feat)
        executed = actor.mode(feat).abs().mean().item()
        assert abs(stats["actor/mode_abs"] - executed) < 1e-6, kind
        assert executed > 0.99, kind


def test_train_step_with_entropy_bonus_logs_it(fake_batch):
    torch.manual_seed(0)
    cfg = make_config("debug", "tpc", behavior={"actor_entropy": 0.01})
    agent = Agent(cfg, 1, device="cpu")
    metrics = agent.train_step(fake_batch(cfg))
    assert {"actor/entropy", "actor/std", "actor/mean_abs", "reward/r2"} <= set(metrics)
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())
    assert "actor/entropy" not in Agent(make_config("debug", "tpc"), 1, device="cpu").train_step(fake_batch(cfg))


def test_preprocess_values_and_channels_last_layout():
    """[-0.5, 0.5] pixels as docs/MODEL.md gives them, laid out so the conv input needs no further copy."""
    from tpc_core.nets import ConvEncoder, preprocess

    obs = torch.randint(0, 256, (4, 3, 64, 64, 3), dtype=torch.uint8).transpose(0, 1)  # (T, B) view, as in a batch
    image = preprocess(obs)
    assert image.shape == (3, 4, 3, 64, 64)
    torch.testing.assert_close(image, obs.permute(0, 1, 4, 2, 3).float() / 255.0 - 0.5, rtol=0, atol=1e-7)
    flat = image.reshape(-1, 3, 64, 64)
    assert flat.data_ptr() == image.data_ptr() and flat.is_contiguous(memory_format=torch.channels_last)
    enc = ConvEncoder(depth=4)
    fp32 = enc(image)
    enc.channels_last = True
    torch.testing.assert_close(enc(image), fp32)  # the layout changes speed, not values
    # bf16 frames: exactly what autocast makes of the float ones, for every pixel value
    every = torch.arange(256, dtype=torch.uint8).reshape(1, 16, 16, 1).expand(1, 16, 16, 3)
    assert torch.equal(preprocess(every, torch.bfloat16), preprocess(every).to(torch.bfloat16))
    assert preprocess(obs, torch.bfloat16).reshape(-1, 3, 64, 64).is_contiguous(memory_format=torch.channels_last)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # so the bf16-conv encoder's codes do not change
        assert torch.equal(enc(preprocess(obs, torch.bfloat16)), enc(image))


@pytest.mark.parametrize("negatives", ["step", "batch"])
def test_infonce_terms_are_logged_beside_their_log_k_bound(negatives, fake_batch):
    """``bound/<term>`` = log K of each InfoNCE term (K = B at one step, (T - warmup) * B or T * B over the
    batch), and every estimate stays at or below it."""
    from tpc_core.agent import nce_bounds

    cfg = make_config("debug", "tpc", objective={"negatives": negatives})
    metrics = Agent(cfg, 1, device="cpu").train_step(fake_batch(cfg))
    t, b, w = cfg.train.seq_len, cfg.train.batch, cfg.objective.warmup
    expected = ({"tpc": b, "spc": b} if negatives == "step" else {"tpc": (t - w) * b, "spc": t * b})
    for term, k in expected.items():
        assert metrics[f"bound/{term}"] == pytest.approx(math.log(k))
        assert metrics[f"term/{term}"] <= metrics[f"bound/{term}"] + 1e-6
    assert nce_bounds(make_config("debug", "dreamer").objective, t, b) == {}


def test_mode_from_samples_is_the_likeliest_draw_and_differs_from_tanh_mean_at_a_wide_std():
    """behavior.mode = samples (the authors' and Dreamer's mode): the draw of highest squashed density. At the
    initial std of 5 that density peaks near +-1, so it lies far from tanh(mean), the median."""
    from tpc_core.nets import Actor

    torch.manual_seed(0)
    actor = Actor(6, 2, 16, 2, init_std=5.0)
    feat = torch.randn(8, 6)
    tanh_mode = actor.mode(feat, "tanh")
    torch.manual_seed(1)
    sampled = actor.mode(feat, "samples", samples=200)
    assert sampled.shape == tanh_mode.shape == (8, 2) and sampled.abs().max() <= 1
    # no other of the same 200 draws is likelier
    torch.manual_seed(1)
    dist = actor(feat)
    draws = dist.sample((200,))
    lp = dist.log_prob(draws)
    same = (draws == sampled).all(-1)  # (200, 8): which draws the chosen action is
    assert same.any(0).all()
    chosen = torch.where(same, lp, torch.full_like(lp, -math.inf)).max(0).values
    torch.testing.assert_close(chosen, lp.max(0).values)
    assert (sampled.abs() > 0.9).all() and (tanh_mode.abs() < 0.9).all()
    with pytest.raises(ValueError, match="tanh or samples"):
        actor.mode(feat, "median")


def test_imagination_starts_from_the_configured_number_of_posterior_states(fake_batch, monkeypatch):
    cfg = make_config("debug", "tpc", behavior={"start_states": 5})  # of the batch's 4 x 8 = 32
    agent = Agent(cfg, 1, device="cpu")
    seen = []
    real = agent.imagine_returns
    monkeypatch.setattr(agent, "imagine_returns", lambda start: seen.append(start.deter.shape) or real(start))
    agent.train_step(fake_batch(cfg))
    assert seen == [torch.Size([5, cfg.model.deter_dim])]
    # the paper preset: 2,500 of its 250 x 50 batch, as the authors' code (the paper is silent)
    assert make_config("paper", "tpc").behavior.start_states == 2500 == 50 * 50


def test_behavior_mode_is_validated_and_the_paper_preset_uses_samples():
    assert make_config("cpu", "tpc").behavior.mode == "tanh"
    assert make_config("paper", "tpc").behavior.mode == "samples"
    with pytest.raises(ValueError, match="behavior.mode must be one of tanh, samples"):
        make_config("debug", "tpc", behavior={"mode": "median"})
    agent = Agent(make_config("debug", "tpc", behavior={"mode": "samples"}), 2, device="cpu")
    action, _, _ = agent.act(torch.randint(0, 256, (3, 64, 64, 3), dtype=torch.uint8))
    assert action.shape == (3, 2) and action.abs().max() <= 1
