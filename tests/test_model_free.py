"""The model-free baselines (CURL, DBC): their losses on hand-made cases against a direct computation, the soft
target update, the crop, and a debug run of each that trains, saves, resumes and loads."""

from __future__ import annotations

import math

import pytest
import torch
from torch.nn import functional as F

from tpc_core import checkpoint, sac
from tpc_core.config import MODEL_FREE, make_config
from tpc_core.train import CHECKPOINT, train


def test_curl_logits_are_the_bilinear_scores_minus_the_row_max_with_the_diagonal_as_labels():
    q = torch.tensor([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    k = torch.tensor([[1.0, 1.0], [0.0, 1.0], [2.0, 0.0]])
    w = torch.tensor([[1.0, 0.5], [0.0, 1.0]])
    logits, labels = sac.curl_logits(q, k, w)
    direct = torch.tensor([[q[i] @ w @ k[j] for j in range(3)] for i in range(3)])
    torch.testing.assert_close(logits, direct - direct.max(1, keepdim=True).values)
    assert labels.tolist() == [0, 1, 2]
    # the loss is the cross-entropy of picking one's own key among the batch's keys
    expected = -torch.stack([torch.log_softmax(direct[i], 0)[i] for i in range(3)]).mean()
    torch.testing.assert_close(F.cross_entropy(logits, labels), expected)


def test_dbc_bisimulation_target_is_reward_distance_plus_discounted_w2_per_dimension():
    reward = torch.tensor([0.0, 1.0, 3.0])
    perm = torch.tensor([2, 0, 1])
    mu = torch.tensor([[0.0, 1.0], [1.0, 1.0], [3.0, -1.0]])
    sigma = torch.tensor([[1.0, 1.0], [2.0, 1.0], [1.0, 3.0]])
    target = sac.bisim_target(reward, perm, mu, sigma, discount=0.9)

    def smooth_l1(a, b):
        d = abs(a - b)
        return 0.5 * d * d if d < 1 else d - 0.5

    for i in range(3):
        j = int(perm[i])
        for d in range(2):
            w2 = math.sqrt((mu[i, d] - mu[j, d]) ** 2 + (sigma[i, d] - sigma[j, d]) ** 2)
            assert float(target[i, d]) == pytest.approx(smooth_l1(float(reward[i]), float(reward[j])) + 0.9 * w2)


def test_the_soft_target_update_moves_by_tau():
    target, source = torch.nn.Linear(4, 2), torch.nn.Linear(4, 2)
    before = [p.clone() for p in target.parameters()]
    sac.soft_update(target, source, 0.05)
    for t, b, s in zip(target.parameters(), before, source.parameters(), strict=True):
        torch.testing.assert_close(t, b + 0.05 * (s - b))


def test_the_crop_keeps_shapes_and_is_off_when_acting():
    x = torch.arange(2 * 9 * 64 * 64, dtype=torch.float32).reshape(2, 9, 64, 64)
    g = torch.Generator().manual_seed(0)
    crops = [sac.random_crop(x, 4, g) for _ in range(4)]
    assert all(c.shape == x.shape for c in crops)
    assert any(not torch.equal(c, x) for c in crops)  # shifted views of the frame
    assert torch.equal(sac.random_crop(x, 0), x)
    # each crop is the padded frame at one offset per sample: an interior window of the original survives
    c = crops[0]
    found = [any(torch.equal(c[n, :, 8:56, 8:56], x[n, :, 8 + dy:56 + dy, 8 + dx:56 + dx])
                 for dy in range(-4, 5) for dx in range(-4, 5)) for n in range(2)]
    assert all(found)
    torch.manual_seed(0)
    agent = sac.SACAgent(make_config("debug", "curl"), 1, device="cpu")
    obs = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    a1, state, feat = agent.act(obs)
    a2, _, _ = agent.act(obs)
    torch.testing.assert_close(a1, a2)  # acting is deterministic: no crop, the mode action
    assert state.shape == (2, agent.cfg.sac.frame_stack - 1, 64, 64, 3) and feat.shape == (2, 8)


@pytest.mark.parametrize("method", MODEL_FREE)
def test_a_debug_run_trains_saves_resumes_and_loads(tmp_path, method):
    out = tmp_path / method
    torch.set_num_threads(1)
    cfg = make_config("debug", method, train={"steps": 160})
    card = train(cfg, out, progress=False, tensorboard=False)
    assert card.env_steps == 160 and card.eval and card.method == method
    agent, card1, counters, _ = checkpoint.load(out / CHECKPOINT, resume=True)
    assert isinstance(agent, sac.SACAgent) and agent.updates > 0 and counters["updates"] == agent.updates
    card2 = train(make_config("debug", method, train={"steps": 240}), out, progress=False, tensorboard=False)
    assert card2.env_steps == 240 and len(card2.eval) >= len(card1.eval)
    resumed = checkpoint.load(out / CHECKPOINT, resume=True)[0]
    assert resumed.updates > agent.updates
    exported, _ = checkpoint.export(out / CHECKPOINT, tmp_path / f"{method}.safetensors")
    loaded = checkpoint.load_agent(exported)
    assert checkpoint.verify(exported).method == method
    obs = torch.randint(0, 256, (1, 64, 64, 3), dtype=torch.uint8)
    torch.testing.assert_close(loaded.act(obs)[0], resumed.act(obs)[0], atol=2e-2, rtol=0)


@pytest.mark.parametrize("method", MODEL_FREE)
def test_one_update_changes_the_encoder_and_keeps_every_number_finite(method, fake_batch):
    cfg = make_config("debug", method)
    torch.manual_seed(0)
    agent = sac.SACAgent(cfg, 1, device="cpu")
    batch = fake_batch(cfg)
    before = [p.clone() for p in agent.encoder.parameters()]
    metrics = agent.train_step(batch)
    assert all(math.isfinite(v) for v in metrics.values())
    assert set(cfg.objective.scales) <= {k[len("term/"):] for k in metrics if k.startswith("term/")}
    assert any(not torch.equal(a, b) for a, b in zip(agent.encoder.parameters(), before, strict=True))


def test_the_presets_carry_the_published_recipes():
    paper = make_config("paper", "dbc")
    assert paper.train.batch == 128 and paper.sac.critic_lr == paper.sac.actor_lr == paper.sac.encoder_lr == 1e-5
    assert paper.sac.critic_tau == paper.sac.encoder_tau == 0.005 and paper.sac.init_temperature == 0.1
    assert (paper.sac.log_std_min, paper.sac.log_std_max) == (-5.0, 2.0) and paper.sac.decoder_weight_decay == 1e-7
    assert paper.sac.actor_every == paper.sac.target_every == 2 and paper.env.action_repeat == 8
    curl = make_config("paper", "curl")
    assert curl.sac.critic_lr == 1e-3 and (curl.sac.critic_tau, curl.sac.encoder_tau) == (0.01, 0.05)
    assert curl.sac.log_std_min == -10.0 and curl.train.batch == 128
    # cpu: the same update ratio (one per agent step), the batch sized for 100k env steps in 90 min on 2 cores
    cpu = {m: make_config("cpu", m) for m in ("curl", "dbc")}
    assert (cpu["curl"].train.batch, cpu["dbc"].train.batch) == (32, 64)
    assert all(c.train.updates_per_episode == 125 and c.env.action_repeat == 8 for c in cpu.values())
    with pytest.raises(ValueError, match="must be sac.frame_stack \\+ 1"):
        make_config("cpu", "curl", train={"seq_len": 32})
    with pytest.raises(ValueError, match="sac.log_std_min .* must be below sac.log_std_max"):
        make_config("cpu", "dbc", sac={"log_std_min": -1.0, "log_std_max": -2.0})


def test_the_app_shows_a_model_free_agent_acting_its_features_and_says_why_it_cannot_imagine(tmp_path):
    """The encoder's features are the latent of Latents and Probes; Imagined vs real says why there is none."""
    import warnings

    import numpy as np

    from app import analysis_api as api
    from app import handlers as h
    from app.catalog import Catalog
    from app.handlers import AppContext
    from app.jobs import TrainJobs
    from app.session import Session

    torch.manual_seed(0)
    torch.set_num_threads(1)
    folder = tmp_path / "ck"
    for method in MODEL_FREE:
        agent = sac.SACAgent(make_config("debug", method), 1, device="cpu")
        checkpoint.save(folder / f"{method}_debug.safetensors", agent, {"method": method}, optimizer=False,
                        half=True)
    catalog = Catalog(folder, tmp_path / "runs")
    infos, problems = catalog.scan()
    assert sorted(i.method for i in infos) == sorted(MODEL_FREE) and problems == []
    ctx = AppContext(catalog, Session(catalog), TrainJobs(tmp_path / "runs", catalog), viewer=None)
    paths = sorted(i.path for i in infos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        outs = list(h.rollout(ctx, paths[0], "none", "train", 0, 4, 30))
        assert outs[-1][1].startswith("return **")
        study = ctx.session.latents(paths, "motion", "train", 0, 4)
        assert [m.method for m in study.methods] == ["curl", "dbc"]
        ep = ctx.session.episode(paths[0], "none", "train", 0, 4)
        lat = api.features(catalog.agent(paths[0]), ep.obs, ep.action)
        assert lat.code.shape == (5, 8) and lat.deter.shape == (5, 0) and np.array_equal(lat.feat(), lat.code)
        # the same features as acting computes, step by step
        state, acted = None, []
        for obs in ep.obs:
            _, state, feat = catalog.agent(paths[0]).act(torch.as_tensor(obs[None]), state)
            acted.append(feat[0].numpy())
        np.testing.assert_allclose(lat.code, np.stack(acted), rtol=1e-5, atol=1e-5)
        probes = ctx.session.probes(paths, "none", 0, 4)
        assert [r.method for r in probes.rows] == ["curl", "dbc"]
        status = h.imagine(ctx, paths, "none", "train", 0, 8, 0, 3)[-1]
    assert "model-free agent (CURL, DBC) learns no dynamics" in status
