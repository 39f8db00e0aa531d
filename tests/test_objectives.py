"""Each objective term against a direct computation of its equation on small hand-made cases."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal

from tpc_core.config import ObjectiveConfig, make_config
from tpc_core.objectives import ModelOutput, gaussian_nce, info_nce, tpc
from tpc_core.rssm import Latent

T, B, D = 7, 4, 3


def _direct_nce(target, mean, std):
    """Paper eq. 4 written as loops: mean over (t, i) of log f_ii - log (1/K) sum_j f_ij."""
    total = 0.0
    for t in range(target.shape[0]):
        for i in range(target.shape[1]):
            scores = torch.stack([Normal(mean[t, j], std[t, j]).log_prob(target[t, i]).sum()
                                  for j in range(target.shape[1])])
            total += scores[i] - (torch.logsumexp(scores, 0) - math.log(len(scores)))
    return total / (target.shape[0] * target.shape[1])


def _case(seed=0):
    g = torch.Generator().manual_seed(seed)
    code = torch.randn(T, B, D, generator=g)
    prior_mean = code + 0.3 * torch.randn(T, B, D, generator=g)
    prior_std = 0.2 + torch.rand(T, B, D, generator=g)
    deter = torch.randn(T, B, 5, generator=g)
    states = Latent(deter, code, code, prior_mean, prior_std)
    reward = torch.randn(T, B, generator=g)
    reward_mean = reward + 0.5 * torch.randn(T, B, generator=g)
    out = ModelOutput(states, torch.zeros(T, B, 2), torch.zeros(T, B, 3, 2, 2), reward, reward_mean)
    return out


def test_info_nce_matches_log_mean_exp_form():
    scores = torch.randn(3, 5, 5)
    direct = torch.stack([torch.stack([scores[t, i, i] - torch.log(torch.exp(scores[t, i]).mean())
                                       for i in range(5)]) for t in range(3)])
    torch.testing.assert_close(info_nce(scores), direct)
    # a perfectly discriminating critic reaches the bound log K
    perfect = torch.full((5, 5), -1e4).fill_diagonal_(0.0)
    torch.testing.assert_close(info_nce(perfect), torch.full((5,), math.log(5)))


def test_gaussian_nce_against_loops():
    out = _case()
    s = out.states
    torch.testing.assert_close(gaussian_nce(s.code, s.prior_mean, s.prior_std).mean(),
                               _direct_nce(s.code, s.prior_mean, s.prior_std))


def test_batch_negatives_score_every_sequence_and_step():
    """objective.negatives = batch: eq. 4's bound over K = T*B candidates (all sequences at all steps)."""
    out = _case()
    s = out.states

    def flat(x):
        return x.reshape(1, T * B, D)

    want = _direct_nce(flat(s.code), flat(s.prior_mean), flat(s.prior_std))
    got = gaussian_nce(s.code, s.prior_mean, s.prior_std, negatives="batch")
    assert got.shape == (T, B)
    torch.testing.assert_close(got.mean(), want)
    # a scalar std (the spc critic) and the tpc() wiring both honour the option
    terms = tpc(out, ObjectiveConfig(target_noise=0.0, warmup=0, negatives="batch"))
    torch.testing.assert_close(terms["tpc"], want)
    torch.testing.assert_close(terms["spc"], _direct_nce(flat(s.code), flat(s.code), torch.full((1, T * B, D), 0.2)))
    with pytest.raises(ValueError, match="negatives"):
        gaussian_nce(s.code, s.prior_mean, s.prior_std, negatives="all")
    with pytest.raises(ValueError, match="objective.negatives"):
        make_config("debug", "tpc", objective={"negatives": "all"})


def test_tpc_terms_against_direct_computation():
    out = _case()
    s, w = out.states, 2
    cfg = ObjectiveConfig(target_noise=0.0, warmup=w, spc_std=0.2)
    terms = tpc(out, cfg)
    assert set(terms) == {"tpc", "consistency", "spc", "reward"}
    torch.testing.assert_close(terms["tpc"], _direct_nce(s.code[w:], s.prior_mean[w:], s.prior_std[w:]))
    cons = Normal(s.prior_mean[w:], s.prior_std[w:]).log_prob(s.code[w:]).sum(-1).mean()
    torch.testing.assert_close(terms["consistency"], cons)
    spc = _direct_nce(s.code, s.code, torch.full_like(s.code, 0.2))
    torch.testing.assert_close(terms["spc"], spc)
    rew = Normal(out.reward_mean, 1.0).log_prob(out.reward).mean()
    torch.testing.assert_close(terms["reward"], rew)


def test_tpc_target_noise_is_fixed_std_on_the_code_in_both_infonce_terms(monkeypatch):
    """With the noise draw fixed to +1, the targets of the tpc and spc terms are exactly code + target_noise,
    scored against the prior and against the code (eq. 4 and the spc term by their loops)."""
    out = _case()
    s = out.states
    monkeypatch.setattr(torch, "randn_like", torch.ones_like)
    terms = tpc(out, ObjectiveConfig(target_noise=0.2, warmup=0))
    torch.testing.assert_close(terms["tpc"], _direct_nce(s.code + 0.2, s.prior_mean, s.prior_std))
    torch.testing.assert_close(terms["spc"], _direct_nce(s.code + 0.2, s.code, torch.full_like(s.code, 0.2)))
    clean = tpc(out, ObjectiveConfig(target_noise=0.0, warmup=0))
    torch.testing.assert_close(clean["tpc"], _direct_nce(s.code, s.prior_mean, s.prior_std))


def test_center_norm_is_an_explicit_extra():
    out = _case()
    assert "center_norm" not in tpc(out, ObjectiveConfig())
    # codes whose mean over (t, i) is (3, 0, 0): the term is -||mean||^2 = -9
    code = torch.zeros(T, B, D)
    code[..., 0] = 3.0
    code[..., 1] = torch.tensor([1.0, -1.0, 2.0, -2.0])  # zero mean over the batch
    s = out.states
    shifted = ModelOutput(Latent(s.deter, code, code, s.prior_mean, s.prior_std), out.embed, out.image,
                          out.reward, out.reward_mean)
    torch.testing.assert_close(tpc(shifted, ObjectiveConfig(center_norm=0.01))["center_norm"], torch.tensor(-9.0))
    centred = ModelOutput(Latent(s.deter, code - code.mean((0, 1)), code, s.prior_mean, s.prior_std), out.embed,
                          out.image, out.reward, out.reward_mean)
    torch.testing.assert_close(tpc(centred, ObjectiveConfig(center_norm=0.01))["center_norm"], torch.tensor(0.0))


def test_tpc_and_spc_gradients_reach_code_and_prior():
    out = _case()
    s = out.states
    for t in (s.code, s.prior_mean, s.prior_std):
        t.requires_grad_(True)
    terms = tpc(out, ObjectiveConfig(warmup=0))
    g_code, g_mean, g_std = torch.autograd.grad(terms["tpc"], [s.code, s.prior_mean, s.prior_std])
    assert g_code.abs().sum() > 0 and g_mean.abs().sum() > 0 and g_std.abs().sum() > 0
    # SPC never looks at the dynamics: no gradient into the prior
    g = torch.autograd.grad(terms["spc"], [s.prior_mean, s.code], allow_unused=True)
    assert g[0] is None and g[1].abs().sum() > 0


def test_methods_differ_only_in_scales_and_flags():
    tpc_cfg = make_config("debug", "tpc").objective
    spc_cfg = make_config("debug", "spc").objective
    assert spc_cfg.name == tpc_cfg.name == "tpc"
    assert spc_cfg.scales == {**tpc_cfg.scales, "tpc": 0.0}
    assert make_config("debug", "unstable_tpc").objective.scales["spc"] == 0.0
    assert make_config("debug", "tpc_no_smoothing").objective.smoothing is False
    assert make_config("debug", "tpc_separate_reward").objective.reward_grad_to_encoder is False
    defaults = make_config("paper", "tpc").objective.scales
    assert defaults == {"tpc": 1.0, "consistency": 0.1, "spc": 1.0, "reward": 1.0}


@pytest.mark.parametrize("bad", ["nope"])
def test_unknown_method_lists_valid(bad):
    with pytest.raises(ValueError, match="valid: tpc"):
        make_config("debug", bad)
