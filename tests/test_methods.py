"""Every method (TPC, its ablations, Dreamer, CVRL; CURL and DBC without a world model) through the same update
loop, CLI and checkpoints."""

from __future__ import annotations

import pytest
import torch

from tpc_core import load_agent
from tpc_core.agent import Agent
from tpc_core.config import METHODS, MODEL_FREE, make_config
from tpc_core.objectives import OBJECTIVES
from tpc_core.train import CHECKPOINT, train


def _has_grad(module_or_param) -> bool:
    params = [module_or_param] if isinstance(module_or_param, torch.nn.Parameter) else module_or_param.parameters()
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)


@pytest.mark.parametrize("method", sorted(m for m in METHODS if m not in MODEL_FREE))  # the world models
def test_objective_terms_shapes_and_gradients(method, fake_batch):
    torch.manual_seed(0)
    # free nats 0: below them Dreamer's clipped KL has (correctly) no gradient, which would hide the prior's
    cfg = make_config("debug", method, objective={"free_nats": 0.0})
    agent = Agent(cfg, 1, device="cpu")
    loss, terms, out = agent.model_loss(fake_batch(cfg))
    assert set(terms) == set(cfg.objective.scales)
    assert all(v.shape == () and torch.isfinite(v) for v in terms.values())
    b, t = cfg.train.batch, cfg.train.seq_len
    assert out.states.code.shape == (t, b, cfg.model.code_dim)
    assert out.states.deter.shape == (t, b, cfg.model.deter_dim)
    assert out.reward_mean.shape == (t, b)
    loss.backward()
    grads = [p.grad for p in agent.wm.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    wm = agent.wm
    assert _has_grad(wm.encoder) and _has_grad(wm.reward) and _has_grad(wm.rssm.prior_net)
    # each method carries only its own parts
    assert (wm.decoder is not None) == (cfg.objective.name == "dreamer")
    assert (wm.bilinear is not None) == (cfg.objective.name == "cvrl")
    if wm.decoder is not None:
        assert _has_grad(wm.decoder)
    if wm.bilinear is not None:
        assert _has_grad(wm.bilinear)
    posterior = "stochastic" if cfg.objective.name in ("dreamer", "cvrl") else "deterministic"
    assert wm.rssm.posterior == posterior


def test_scaled_out_terms_give_no_gradient(fake_batch):
    """SPC (tpc scale 0) and Unstable-TPC (spc scale 0) differ from TPC only in the weighted sum."""
    torch.manual_seed(0)
    for method, off in (("spc", "tpc"), ("unstable_tpc", "spc")):
        cfg = make_config("debug", method)
        agent = Agent(cfg, 1, device="cpu")
        loss, terms, _ = agent.model_loss(fake_batch(cfg))
        assert cfg.objective.scales[off] == 0.0 and torch.isfinite(terms[off])
        params = list(agent.wm.parameters())

        def grads(value: torch.Tensor, params: list[torch.nn.Parameter] = params) -> list[torch.Tensor | None]:
            return list(torch.autograd.grad(value, params, retain_graph=True, allow_unused=True))

        # the switched-off term would move the weights on its own ...
        assert any(g is not None and g.abs().sum() > 0 for g in grads(terms[off]))
        # ... but the loss's gradient is exactly that of the other terms: none of it reaches any parameter
        scales = cfg.objective.scales
        rest = -sum(scales[k] * v for k, v in terms.items() if k != off)
        for param, g, want in zip(params, grads(loss), grads(rest), strict=True):
            zero = torch.zeros_like(param)
            torch.testing.assert_close(zero if g is None else g, zero if want is None else want, rtol=0, atol=0)


def test_objectives_registry_covers_every_method():
    # the world models' objectives, and the model-free baselines' losses (tpc_core.sac)
    assert {m["name"] for m in METHODS.values()} == set(OBJECTIVES) | set(MODEL_FREE)


@pytest.mark.slow
def test_dreamer_decoder_fits_a_fixed_batch():
    """Two hundred updates of the Dreamer world model reconstruct a fixed batch far better than at start."""
    torch.manual_seed(0)
    cfg = make_config("debug", "dreamer", model={"depth": 8, "code_dim": 16, "deter_dim": 32, "hidden": 32},
                      train={"batch": 2, "seq_len": 4, "model_lr": 2e-3})
    agent = Agent(cfg, 1, device="cpu")
    # smooth, structured frames: a bright square at different places on a gradient
    obs = torch.zeros(2, 4, 64, 64, 3, dtype=torch.uint8)
    obs[..., 2] = torch.linspace(0, 200, 64).to(torch.uint8)[None, None, :, None]
    for i in range(2):
        for j in range(4):
            y, x = 8 + 7 * i, 8 + 7 * j
            obs[i, j, y:y + 12, x:x + 12] = 255
    batch = {"obs": obs, "action": torch.zeros(2, 4, 1), "reward": torch.zeros(2, 4)}

    def mse() -> float:
        with torch.no_grad():
            out = agent.wm(obs.transpose(0, 1), batch["action"].transpose(0, 1), batch["reward"].transpose(0, 1))
            return float(((out.decode(out.states.feat()) - out.image) ** 2).mean())

    image = obs.float() / 255 - 0.5
    mean_frame = float(((image - image.mean((0, 1))) ** 2).mean())  # what a decoder ignoring the latent gets
    start = mse()
    for _ in range(200):
        loss, _, _ = agent.model_loss(batch)
        agent._optimize("model", loss, list(agent.wm.parameters()))
    end = mse()
    assert end < 0.1 * start and end < 0.6 * mean_frame, (start, mean_frame, end)


@pytest.mark.slow
@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_trains_in_debug_preset_and_reloads(method, tmp_path):
    cfg = make_config("debug", method, train={"steps": 120})
    card = train(cfg, tmp_path / method, progress=False, tensorboard=False)
    assert card.method == method and card.objective == cfg.objective.name and card.updates > 0
    agent = load_agent(tmp_path / method / CHECKPOINT)
    assert agent.cfg.method == method and agent.cfg.objective == cfg.objective
    action, _, _ = agent.act(torch.zeros(1, 64, 64, 3, dtype=torch.uint8))
    assert action.shape == (1, 1) and torch.isfinite(action).all()
