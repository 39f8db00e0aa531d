"""``env.obs = state`` (issue 41's diagnosis: the same behaviour learner on the true state): the environment's
state vector, world models that read it through MLPs, training and resuming on it, and clear refusals where only
frames make sense (model-free methods, backgrounds, the analyses, the app)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tpc_core import checkpoint
from tpc_core.config import make_config
from tpc_core.envs import make_env
from tpc_core.envs.dmc import state_dim


def test_the_state_observation_is_the_tasks_own_state_vector():
    with make_env("cartpole_balance", obs="state", seed=3, action_repeat=2) as env:
        assert env.obs_shape == (state_dim("cartpole_balance"),) == (5,)
        first = env.reset()
        steps = [first] + [env.step(np.array([0.7])) for _ in range(4)]
        for step in steps:
            assert step.obs.dtype == np.float32 and step.obs.shape == (5,)
            assert step.mask.ndim == 2  # the frame is still rendered for its mask
        proprio = env.proprio(env.physics_state())  # position (cart x, cos, sin) and velocity, as dm_control
        np.testing.assert_allclose(steps[-1].obs, np.concatenate([proprio["position"], proprio["velocity"]]),
                                   rtol=1e-6, atol=1e-6)
    with make_env("cartpole_balance", seed=3, action_repeat=2) as pixels:  # the default is unchanged
        assert pixels.reset().obs.shape == (64, 64, 3)
    with pytest.raises(ValueError, match="unknown obs 'joints'"):
        make_env("cartpole_balance", obs="joints")


def test_state_observations_are_for_world_models_on_the_standard_background():
    with pytest.raises(ValueError, match="env.obs must be one of pixels, state"):
        make_config("debug", "tpc", env={"obs": "joints"})
    for method, env in (("curl", {}), ("dbc", {}), ("tpc", {"background": "video"})):
        with pytest.raises(ValueError, match="env.obs = state .* world-model methods on the standard background"):
            make_config("debug", method, env={"obs": "state", **env})


@pytest.mark.parametrize("method", ["tpc", "dreamer"])
def test_a_state_run_trains_resumes_and_acts_in_fp32(tmp_path, method):
    from tpc_core.train import CHECKPOINT, train

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = make_config("debug", method, env={"obs": "state"}, train={"precision": "bf16-conv"})
        train(cfg, tmp_path / "run", progress=False, tensorboard=False)
        first = checkpoint.read_card(tmp_path / "run" / CHECKPOINT)
        longer = make_config("debug", method, env={"obs": "state"},
                             train={"precision": "bf16-conv", "steps": cfg.train.steps + 80})
        train(longer, tmp_path / "run", progress=False, tensorboard=False)  # resumes from the folder
    finally:
        torch.set_num_threads(threads)
    card = checkpoint.read_card(tmp_path / "run" / CHECKPOINT)
    assert card.env_steps == first.env_steps + 80 and card.updates > first.updates
    assert card.precision == "fp32"  # MLPs only: a conv precision asked for does not apply
    agent = checkpoint.load_agent(tmp_path / "run" / CHECKPOINT)
    assert type(agent.wm.encoder).__name__ == "StateEncoder" and agent.cfg.env.obs == "state"
    action, state, _ = agent.act(torch.zeros(1, 5))
    again, _, _ = agent.act(torch.zeros(1, 5))
    assert action.shape == (1, 1) and torch.equal(action, again)  # the mode policy, deterministic


def test_the_analyses_and_the_app_refuse_a_state_agent_clearly(tmp_path):
    from app.catalog import AppError, Catalog
    from tpc_core.analysis.rollouts import collect_rollouts

    cfg = make_config("debug", "dreamer", env={"obs": "state"})
    agent = checkpoint.build(cfg, 1)
    with pytest.raises(ValueError, match="sees the task's state vector .* need a pixel agent"):
        collect_rollouts(agent, cfg.env, 1)
    folder = tmp_path / "checkpoints"
    checkpoint.save(folder / "state_dreamer.safetensors", agent,
                    {"method": "dreamer", "task": cfg.env.task, "background": "none", "seed": 0,
                     "config": {"env": {"obs": "state"}}}, optimizer=False)
    catalog = Catalog(folder)
    with pytest.raises(AppError, match="state_dreamer: trained on the task's state vector"):
        catalog.agent(catalog.checkpoints()[0].path)
