"""Pixel environments with real MuJoCo rendering: shapes, seeding, compositing, episodes, errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tpc_core.envs import BACKGROUNDS, TASKS, PixelEnv, Step, make_env, render_with_background
from tpc_core.envs.backgrounds import color_key_mask

FAST = {"episode_steps": 20}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TPC_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "tpc-cache"))


def rollout(env: PixelEnv, actions: np.ndarray) -> list[Step]:
    steps = [env.reset()]
    for action in actions:
        steps.append(env.step(action))
    return steps


def actions_for(env: PixelEnv, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(env.action_low, env.action_high, size=(n, env.action_dim))


@pytest.mark.parametrize("task", list(TASKS))
def test_shapes_and_dtypes(task: str) -> None:
    with make_env(task, episode_steps=4) as env:
        assert env.obs_shape == (64, 64, 3) and env.task == task and env.background == "none"
        assert env.action_low.dtype == env.action_high.dtype == np.float32
        assert env.action_low.shape == env.action_high.shape == (env.action_dim,)
        step = env.reset()
        assert step.first and not step.last and step.reward == 0.0
        assert step.obs.shape == (64, 64, 3) and step.obs.dtype == np.uint8
        assert step.mask.shape == (64, 64) and step.mask.dtype == bool
        assert 0 < step.mask.mean() < 0.5  # the agent is in view, the sky and floor are not agent
        step = env.step(env.action_high * 10)  # clipped, not an error: the same step as the bound itself
        assert isinstance(step.reward, float) and not step.first
        with make_env(task, episode_steps=4) as twin:
            twin.reset()
            bound = twin.step(env.action_high)
            assert np.array_equal(bound.obs, step.obs) and bound.reward == step.reward
            np.testing.assert_array_equal(twin.physics_state(), env.physics_state())


def test_same_seed_gives_identical_episodes() -> None:
    envs = [make_env("cartpole_swingup", "video", seed=3, **FAST) for _ in range(2)]
    other = make_env("cartpole_swingup", "video", seed=4, **FAST)
    actions = actions_for(envs[0], 10)
    for _ in range(2):  # episode k of both envs matches
        a, b, c = (rollout(e, actions) for e in (*envs, other))
        assert all(np.array_equal(x.obs, y.obs) and x.reward == y.reward for x, y in zip(a, b, strict=True))
        assert not np.array_equal(a[0].obs, c[0].obs)
    for env in (*envs, other):
        env.close()


def test_composite_keeps_agent_pixels_and_shows_the_clip() -> None:
    with make_env("cheetah_run", "video", seed=1, **FAST) as env:
        steps = rollout(env, actions_for(env, 5))
        state, t = env.physics_state(), 5
        plain = env.render_state(state, "none")
        obs, mask = steps[-1].obs, steps[-1].mask
        assert np.array_equal(plain.mask, mask)
        assert np.array_equal(obs[mask], plain.obs[mask])
        assert np.array_equal(obs[~mask], env.source.frame(t)[~mask])
        again = env.render_state(state, t=t)  # re-render the stored state with the episode's own clip
        assert np.array_equal(again.obs, obs)
        for name in ("random", "motion"):  # same physical state under other backgrounds
            frame = render_with_background(env, state, name, t)
            assert np.array_equal(frame.obs[mask], plain.obs[mask])
            assert not np.array_equal(frame.obs[~mask], obs[~mask])
    # the re-renders leave the episode unharmed: its next step is that of a twin that rendered nothing extra
    with make_env("cheetah_run", "video", seed=1, **FAST) as env, \
            make_env("cheetah_run", "video", seed=1, **FAST) as twin:
        actions = actions_for(env, 5)
        rollout(env, actions), rollout(twin, actions)
        state = env.physics_state()
        env.render_state(state, "none"), env.render_state(state, t=5)
        render_with_background(env, state, "random", 5)
        a, b = env.step(np.zeros(env.action_dim)), twin.step(np.zeros(twin.action_dim))
        assert np.array_equal(a.obs, b.obs) and a.reward == b.reward


def test_stored_states_re_render_after_the_next_reset() -> None:
    with make_env("walker_run", "random", seed=2, **FAST) as env:
        steps, states = [env.reset()], [env.physics_state()]
        for action in actions_for(env, 3):
            steps.append(env.step(action))
            states.append(env.physics_state())
        source = env.source.snapshot()  # keeps this episode's draws
        env.reset()  # a new episode redraws env.source, not the snapshot
        for t, (state, step) in enumerate(zip(states, steps, strict=True)):
            assert np.array_equal(env.render_state(state, source, t).obs, step.obs)
        assert not np.array_equal(env.render_state(states[3], t=3).obs, steps[3].obs)


def test_random_background_changes_every_step() -> None:
    with make_env("pendulum_swingup", "random", seed=0, **FAST) as env:
        steps = rollout(env, np.zeros((6, env.action_dim)))
        for a, b in zip(steps, steps[1:], strict=False):
            keep = ~a.mask & ~b.mask
            assert not np.array_equal(a.obs[keep], b.obs[keep])


def test_motion_background_is_a_fixed_shift() -> None:
    with make_env("cartpole_balance", "motion", seed=0, **FAST) as env:
        steps = rollout(env, np.zeros((4, env.action_dim)))
        velocity = env.source.velocity
        for t, b in enumerate(steps[1:]):
            shifted = np.roll(env.source.frame(t), velocity, axis=(0, 1))
            assert np.array_equal(b.obs[~b.mask], shifted[~b.mask])


def test_reward_is_summed_over_action_repeats() -> None:
    from dm_control import suite

    with make_env("cartpole_swingup", action_repeat=3, episode_steps=30) as env:
        env.reset()
        dm = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
        dm.reset()
        with dm.physics.reset_context():
            dm.physics.set_state(env.physics.get_state())
        for action in actions_for(env, 5):
            expected = sum(dm.step(action).reward for _ in range(3))
            assert env.step(action).reward == pytest.approx(expected, abs=1e-12)


def test_last_flag_at_episode_end() -> None:
    with make_env("hopper_hop", episode_steps=20, action_repeat=2) as env:
        steps = rollout(env, np.zeros((10, env.action_dim)))
        assert [s.last for s in steps] == [False] * 10 + [True]
        assert [s.first for s in steps] == [True] + [False] * 10
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(env.action_dim))
        assert env.reset().first


def test_color_key_mode_reproduces_the_published_mask() -> None:
    with make_env("walker_run", "video", mask_mode="color_key", **FAST) as env:
        step = env.reset()
        plain = env.render_state(env.physics_state(), "none")
        assert np.array_equal(step.mask, color_key_mask(plain.obs))
        assert np.array_equal(step.obs[step.mask], plain.obs[step.mask])


def test_shadows_option_is_bit_identical_to_dm_control() -> None:
    with make_env("cartpole_swingup", shadows=True, **FAST) as env:
        step = env.reset()
        reference = env.physics.render(64, 64, camera_id=0)
        env.physics.free()
        assert np.array_equal(step.obs, reference)


def test_the_cart_at_its_rails_stop_is_out_of_dm_controls_frame() -> None:
    """cartpole's slider stops at +-1.8 and camera 0 (the benchmark's, rendered bit-identically above) sees about
    +-1.66: at the stop only the rails are foreground, under the quarter of the centred frame's foreground that
    scripts/diagnose_reward.py counts as out of frame."""
    with make_env("cartpole_swingup", **FAST) as env:
        env.reset()
        counts = {}
        for x in (0.0, 1.8, -1.8):
            with env.physics.reset_context():
                env.physics.named.data.qpos["slider"] = x
            counts[x] = int(env.render_state(env.physics_state(), "none").mask.sum())
    assert counts[1.8] < 0.25 * counts[0.0] and counts[-1.8] < 0.25 * counts[0.0] and counts[0.0] > 40


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"task": "cartpole_swing"}, "cartpole_swingup, cheetah_run"),
    ({"background": "noise"}, "none, video, random, motion"),
    ({"split": "validation"}, "train, test"),
    ({"mask_mode": "alpha"}, "segmentation, color_key"),
    ({"episode_steps": 21}, "multiple of action_repeat"),
])
def test_bad_arguments(kwargs: dict, match: str) -> None:
    args = {"task": "cartpole_swingup", "background": "none", **kwargs}
    with pytest.raises(ValueError, match=match):
        make_env(args.pop("task"), args.pop("background"), **args)


def write_video(path: Path, fourcc: str = "mp4v") -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (40, 30))
    for i in range(6):
        frame = np.full((30, 40, 3), (30, 140, 60), np.uint8)
        frame[5 * i : 5 * i + 5] = 250
        writer.write(frame)
    writer.release()
    return path


def test_video_dir_missing(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nowhere"):
        make_env("cartpole_swingup", "video", video_dir=str(tmp_path / "nowhere"))


def test_video_dir_empty(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("no videos here")
    with pytest.raises(ValueError, match=str(tmp_path)):
        make_env("cartpole_swingup", "video", video_dir=str(tmp_path))


def test_video_dir_only_unreadable(tmp_path: Path) -> None:
    (tmp_path / "a.mp4").write_bytes(b"not a video" * 20)
    (tmp_path / "b.avi").write_bytes(b"")
    with pytest.raises(ValueError, match=str(tmp_path)):
        make_env("cartpole_swingup", "random", video_dir=str(tmp_path))


def test_video_dir_warns_about_unreadable_files(tmp_path: Path) -> None:
    write_video(tmp_path / "good1.mp4")
    write_video(tmp_path / "good2.avi", fourcc="MJPG")
    (tmp_path / "bad.mp4").write_bytes(b"garbage" * 30)
    with pytest.warns(UserWarning, match="bad.mp4"):
        env = make_env("cartpole_swingup", "video", video_dir=str(tmp_path), **FAST)
    with env:
        step = env.reset()
        assert env.source.clip.name == "good1.mp4"  # sorted: good1 -> train, good2 (last) -> test
        assert np.array_equal(step.obs[~step.mask], env.source.frame(0)[~step.mask])
    with pytest.warns(UserWarning, match="bad.mp4"):
        test_env = make_env("cartpole_swingup", "video", split="test", video_dir=str(tmp_path), **FAST)
    with test_env:
        assert [c.name for c in test_env.source.clips] == ["good2.avi"]


def test_backgrounds_registry_is_complete() -> None:
    assert set(BACKGROUNDS) == {"none", "video", "random", "motion", "dial"}
    assert len(TASKS) == 7 and TASKS["cup_catch"] == ("ball_in_cup", "catch")


def test_proprio_is_the_task_observation_of_a_stored_state() -> None:
    with make_env("cartpole_swingup", "none", seed=3, **FAST) as env:
        rollout(env, actions_for(env, 6))
        state = env.physics_state()
        direct = {k: np.asarray(v).reshape(-1) for k, v in env._dm.task.get_observation(env.physics).items()}
        got = env.proprio(state)
        assert list(got) == ["position", "velocity"] and got["position"].shape == (3,)
        for key in direct:
            np.testing.assert_allclose(got[key], direct[key])
        angle = np.arctan2(got["position"][2], got["position"][1])  # cos and sin of the pole's hinge
        assert np.isclose(np.cos(angle - env.physics.named.data.qpos["hinge_1"]), 1.0)
        before = env.physics_state()
        after_step = env.step(np.ones(env.action_dim))  # the episode goes on untouched
        assert not np.allclose(env.proprio(env.physics_state())["position"], got["position"])
        np.testing.assert_allclose(env.proprio(before)["velocity"], got["velocity"])
        assert after_step.obs.shape == env.obs_shape
        with pytest.raises(ValueError, match="state has shape"):
            env.proprio(state[:-1])


@pytest.mark.parametrize("jump_p", [0.0, 1.0])
def test_the_dial_background_composites_with_the_exact_mask(jump_p) -> None:
    with make_env("cartpole_swingup", "dial", seed=4, jump_p=jump_p, **FAST) as env:
        steps = rollout(env, actions_for(env, 4))
        state, t = env.physics_state(), 4
        plain = env.render_state(state, "none")
        obs, mask = steps[-1].obs, steps[-1].mask
        assert np.array_equal(plain.mask, mask) and mask.any() and (~mask).any()
        assert np.array_equal(obs[mask], plain.obs[mask])
        assert np.array_equal(obs[~mask], env.source.frame(t)[~mask])
        assert env.source.jump_p == jump_p
    with pytest.raises(ValueError, match="jump_p"):
        make_env("cartpole_swingup", "dial", jump_p=-1, **FAST)


def test_a_dial_setting_renders_a_stored_state_at_its_own_jump_probability() -> None:
    with make_env("cartpole_swingup", "dial@0", seed=5, **FAST) as env:
        assert env.background == "dial" and env.setting == "dial@0" and env.source.jump_p == 0.0
        steps = rollout(env, actions_for(env, 3))
        state = env.physics_state()
        smooth = render_with_background(env, state, "dial@0", 3)
        jumpy = render_with_background(env, state, "dial@1", 3)
        assert np.array_equal(smooth.mask, steps[-1].mask) and np.array_equal(jumpy.mask, steps[-1].mask)
        assert env._alt_sources["dial@1"].jump_p == 1.0 and env._alt_sources["dial@0"].jump_p == 0.0
