"""What the app computes, with no UI imports: rollouts, open-loop imagination, latents, probes.

A :class:`Session` is shared by every visitor. Its caches hold values that are pure functions of their
keys (checkpoint file and mtime, background, split, seed, steps), so one visitor never sees another's
choices, only the same answer sooner. Heavy work is lazy and memoised.

The numbers come from ``tpc_core.analysis`` through :mod:`app.analysis_api`.
"""

from __future__ import annotations

import dataclasses
import queue
import sys
import threading
import traceback
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app import analysis_api as api
from app.catalog import AppError, Catalog, CheckpointInfo, as_list, check_choice, check_int
from tpc_core.config import MODEL_FREE

MAX_STEPS = 500  # agent steps of one rollout (a whole cartpole episode at action repeat 2)
MAX_HORIZON = 50
OBSERVE = 5  # frames the model filters before imagining (as training sequences' warm-up)
MAX_SEED = 1_000_000
SPLITS = ("train", "test")
PROBE_SEEDS = (7_001, 7_002)  # episodes a probe is fitted on; views use other seeds
PROBE_FRAMES = 8  # columns of the reconstruction grid

Progress = Callable[[str], None]  # told what the session is doing now (shown in the page)


def backgrounds() -> tuple[str, ...]:
    """Every background a view may show: each name, and the dial at three settings (``dial@p``: jump
    probability p per step; plain ``dial`` is the checkpoint's own setting)."""
    from tpc_core.config import DIAL_SETTINGS
    from tpc_core.envs.backgrounds import BACKGROUNDS

    return (*BACKGROUNDS, *DIAL_SETTINGS)


@dataclass(frozen=True)
class Episode:
    """One recorded episode: T+1 observations (the reset one first) and what the agent did."""

    obs: np.ndarray  # (T+1, H, W, 3) uint8
    mask: np.ndarray  # (T+1, H, W) bool, True = agent pixels
    action: np.ndarray  # (T+1, A) in [-1, 1]; action[t] led to obs[t], action[0] = 0
    reward: np.ndarray  # (T+1,) reward[t] received on the step into obs[t], reward[0] = 0
    physics: np.ndarray  # (T+1, S) full physics states, for re-rendering with another background
    task: str
    background: str
    split: str
    seed: int

    @property
    def steps(self) -> int:
        return len(self.obs) - 1

    @property
    def ret(self) -> float:
        return float(self.reward.sum())


@dataclass(frozen=True)
class RolloutFrame:
    t: int
    obs: np.ndarray  # (H, W, 3) uint8
    total: float  # reward so far


class Memo:
    """A small thread-safe LRU memo; concurrent requests for one key compute it once."""

    def __init__(self, size: int):
        self.size = size
        self._data: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        self._pending: dict[Hashable, threading.Lock] = {}

    def get(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                return self._data[key]
            key_lock = self._pending.setdefault(key, threading.Lock())
        with key_lock:
            try:
                with self._lock:
                    if key in self._data:
                        return self._data[key]
                value = compute()
                self.put(key, value)
                return value
            finally:  # also when compute() fails: a failing key must not stay behind (but only our own lock:
                with self._lock:  # a later one may already wait under this key)
                    if self._pending.get(key) is key_lock:
                        del self._pending[key]

    def put(self, key: Hashable, value: Any) -> None:
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self.size:
                self._data.popitem(last=False)


class _Stopped(Exception):
    pass


def _env_config(info: CheckpointInfo, agent: Any, steps: int) -> Any:
    """The checkpoint's env config for an episode of ``steps`` agent steps: its video folder if it exists here,
    else the bundled natural corpus (whatever clip set the checkpoint trained on), so every checkpoint is shown
    on the same train and test clips."""
    import dataclasses

    e = agent.cfg.env
    video_dir = e.video_dir if e.video_dir and Path(e.video_dir).exists() else None
    return dataclasses.replace(e, task=info.task, video_dir=video_dir, clips="natural",
                               episode_steps=steps * e.action_repeat)


def _env_for(info: CheckpointInfo, agent: Any, background: str, split: str, seed: int, steps: int) -> Any:
    from tpc_core.rollout import env_from_config

    e = _env_config(info, agent, steps)
    try:
        return env_from_config(e, background, split, seed)
    except (ValueError, RuntimeError, OSError) as err:
        raise AppError(f"cannot build the {info.task} environment with background {background!r}: {err}") from err


def record_episode(agent: Any, env: Any, on_frame: Callable[[RolloutFrame], None] | None = None,
                   stop: threading.Event | None = None) -> dict[str, np.ndarray]:
    """Run the agent's mode policy for one episode of ``env``, recording physics states too."""
    from tpc_core.rollout import run_episode

    def on_step(t: int, obs: np.ndarray, ret: float) -> None:
        if stop is not None and stop.is_set():
            raise _Stopped
        if on_frame:
            on_frame(RolloutFrame(t, obs, ret))

    episode, _ = run_episode(env, agent, explore=False, physics=True, on_step=on_step)
    return episode


class Session:
    """The app's computations over a :class:`Catalog`; one instance serves every visitor."""

    def __init__(self, catalog: Catalog):
        self.catalog = catalog
        self._episodes = Memo(24)
        self._frames = Memo(12)
        self._probes = Memo(12)

    # ------------------------------------------------------------------------------ validation
    def check_rollout_args(self, path: Any, background: Any, split: Any, seed: Any, steps: Any
                           ) -> tuple[CheckpointInfo, str, str, int, int]:
        info = self.catalog.info(path)
        return (info, check_choice(background, backgrounds(), "background"), check_choice(split, SPLITS, "split"),
                check_int(seed, 0, MAX_SEED, "seed"), check_int(steps, 1, MAX_STEPS, "steps"))

    def episode_steps(self, path: str) -> int:
        """Agent steps of a whole episode of this checkpoint's environment, capped at MAX_STEPS."""
        e = self.catalog.agent(path).cfg.env
        return max(1, min(MAX_STEPS, e.episode_steps // e.action_repeat))

    # ------------------------------------------------------------------------------ rollouts
    def _episode_key(self, info: CheckpointInfo, background: str, split: str, seed: int, steps: int) -> tuple:
        return (info.path, Path(info.path).stat().st_mtime_ns, background, split, seed, steps)

    def episode(self, path: Any, background: Any, split: Any, seed: Any, steps: Any) -> Episode:
        """The checkpoint's policy run once (memoised; a rollout streamed in the page fills the same memo)."""
        info, background, split, seed, steps = self.check_rollout_args(path, background, split, seed, steps)
        agent = self.catalog.agent(info.path)

        def compute() -> Episode:
            env = _env_for(info, agent, background, split, seed, steps)
            try:
                data = record_episode(agent, env)
            finally:
                env.close()
            return Episode(**data, task=info.task, background=background, split=split, seed=seed)

        return self._episodes.get(self._episode_key(info, background, split, seed, steps), compute)

    def stream_rollout(self, path: Any, background: Any, split: Any, seed: Any, steps: Any
                       ) -> Iterator[RolloutFrame | Episode]:
        """Frames as the policy acts, then the :class:`Episode`.

        The episode runs in its own thread (its GL context never changes threads) and waits for the consumer
        (a queue of 4 frames), so the page sees frames while the agent acts; closing the iterator stops it.
        """
        info, background, split, seed, steps = self.check_rollout_args(path, background, split, seed, steps)
        agent = self.catalog.agent(info.path)
        key = self._episode_key(info, background, split, seed, steps)
        frames: queue.Queue = queue.Queue(maxsize=4)
        stop = threading.Event()

        def put(item: Any) -> None:
            while not stop.is_set():
                try:
                    frames.put(item, timeout=0.2)
                    return
                except queue.Full:
                    continue
            raise _Stopped

        def work() -> None:
            try:
                env = _env_for(info, agent, background, split, seed, steps)
                try:
                    data = record_episode(agent, env, put, stop)
                finally:
                    env.close()
                episode = Episode(**data, task=info.task, background=background, split=split, seed=seed)
                self._episodes.put(key, episode)
                put(episode)
            except _Stopped:
                pass
            except Exception as e:  # noqa: BLE001 - shown to the visitor, traceback to the operator's log
                if not isinstance(e, AppError):
                    traceback.print_exc(file=sys.stderr)
                    e = AppError(f"the rollout failed: {type(e).__name__}: {e}")
                try:
                    put(e)
                except _Stopped:
                    pass

        thread = threading.Thread(target=work, name="tpc-rollout", daemon=True)
        thread.start()
        try:
            while True:
                try:
                    item = frames.get(timeout=120)
                except queue.Empty:
                    raise AppError("the rollout stalled (no frame for 2 minutes)") from None
                if isinstance(item, Exception):
                    raise item
                yield item
                if isinstance(item, Episode):
                    return
        finally:
            stop.set()

    def rendered(self, episode: Episode, info: CheckpointInfo, background: str) -> np.ndarray:
        """The episode's physics states rendered again with another background (T+1, H, W, 3)."""
        if background == episode.background:
            return episode.obs
        agent = self.catalog.agent(info.path)

        def compute() -> np.ndarray:  # the CLI's re-rendering (tpc_core.analysis.rollouts.rerender)
            from tpc_core.analysis.rollouts import rerender

            try:
                frames, _ = rerender(_env_config(info, agent, episode.steps), np.asarray(episode.physics)[None],
                                     background, episode.split, episode.seed)
            except (ValueError, RuntimeError, OSError) as err:
                raise AppError(f"cannot render {info.task} with background {background!r}: {err}") from err
            return frames[0]

        key = (info.path, episode.task, episode.background, episode.split, episode.seed, episode.steps, background)
        return self._frames.get(key, compute)

    # ------------------------------------------------------------------------------ studies
    def probe(self, path: str, background: str, progress: Progress | None = None) -> Any:
        """A probe decoder for this checkpoint: the one shipped beside it, else fitted on its own whole
        episodes with ``background`` (train clips), once per checkpoint and background whatever a view's
        episode length (a visitor changing the steps does not refit it)."""
        info = self.catalog.info(path)
        agent = self.catalog.agent(path)

        def compute() -> Any:
            saved = api.load_saved_probe(info.path, background, agent)
            if saved is not None:
                return saved
            _say(progress, f"collecting episodes for the {info.method} probe")
            steps = self.episode_steps(path)
            episodes = [self.episode(path, background, "train", s, steps) for s in PROBE_SEEDS]
            _say(progress, f"fitting the {info.method} probe decoder")
            loss = "balanced" if background in api.BALANCED_PROBE_BACKGROUNDS else "mse"
            return api.fit_probe(agent, [e.obs for e in episodes], [e.action for e in episodes],
                                 [e.mask for e in episodes], loss)

        key = (info.path, Path(info.path).stat().st_mtime_ns, background)
        return self._probes.get(key, compute)

    def imagination(self, paths: Any, background: Any, split: Any, seed: Any, steps: Any, start: Any,
                    horizon: Any, progress: Progress | None = None) -> list[api.Imagination]:
        """Open loop from ``start`` for up to 3 checkpoints of one task on the same episode (driven by the first
        checkpoint's policy): real vs imagined frames through each probe (and Dreamer's own decoder), latent
        and reward errors; one :class:`~app.analysis_api.Imagination` per checkpoint."""
        infos = self.catalog.infos(as_list(paths))
        driver, background, split, seed, steps = self.check_rollout_args(infos[0].path, background, split, seed,
                                                                          steps)
        _same_task(infos)
        model_free = [i.name for i in infos if i.method in MODEL_FREE]
        if model_free:
            raise AppError(f"{', '.join(model_free)}: a model-free agent (CURL, DBC) learns no dynamics, so it has "
                           "nothing to imagine with: its policy acts on the encoder's features of the frames it "
                           "sees. The Latents and Probes tabs show what those features keep")
        if steps + 1 - OBSERVE < 1:
            raise AppError(f"the episode needs at least {OBSERVE} steps: {OBSERVE} frames to observe, then at least "
                           f"one to imagine (got {steps})")
        horizon = check_int(horizon, 1, min(MAX_HORIZON, steps + 1 - OBSERVE), "horizon")
        start = check_int(start, 0, steps + 1 - OBSERVE - horizon,
                          f"start step (observing {OBSERVE} and imagining {horizon} of {steps + 1} frames)")
        _say(progress, "running the policy")
        episode = self.episode(driver.path, background, split, seed, steps)
        out = []
        for info in infos:
            probe = self.probe(info.path, background, progress)
            _say(progress, f"imagining with {info.method}")
            out.append(api.imagine(self.catalog.agent(info.path), probe, episode.obs, episode.action,
                                   episode.reward, start, OBSERVE, horizon, info.method, info.label))
        return out

    def latents(self, paths: Sequence[Any], background: Any, split: Any, seed: Any, steps: Any,
                progress: Progress | None = None) -> api.LatentStudy:
        """Codes of each checkpoint on the same physics trajectory (driven by the first checkpoint's
        policy) rendered without and with ``background``; PCA per method, and how far the codes move."""
        infos = self.catalog.infos(paths)
        driver, background, split, seed, steps = self.check_rollout_args(infos[0].path, background, split, seed,
                                                                          steps)
        _same_task(infos)
        _say(progress, "running the policy")
        episode = self.episode(driver.path, "none", split, seed, steps)
        _say(progress, f"rendering the same states with background {background}")
        moved = self.rendered(episode, driver, background)
        agents = [self.catalog.agent(i.path) for i in infos]
        _say(progress, "filtering the frames through each world model")
        return api.latent_study([i.method for i in infos], [i.label for i in infos], agents, episode.obs, moved,
                                episode.action, episode.reward, background)

    def probes(self, paths: Sequence[Any], background: Any, seed: Any, steps: Any,
               progress: Progress | None = None) -> api.ProbeStudy:
        """Reconstructions of one held-out episode (test clips) by each checkpoint's probe, with errors on
        the agent's pixels (foreground) and on the rest (background)."""
        infos = self.catalog.infos(paths)
        driver, background, split, seed, steps = self.check_rollout_args(infos[0].path, background, "test", seed,
                                                                          steps)
        _same_task(infos)
        probes = [self.probe(i.path, background, progress) for i in infos]
        policy = self._probe_policy(probes[0], driver)
        _say(progress, "running the policy on held-out clips")
        if policy is None:  # the first checkpoint's own policy under the background studied
            episode = self.episode(driver.path, background, split, seed, steps)
            obs = episode.obs
        else:  # the frames the shipped probe was fitted and scored on: that policy's, rendered again
            driver = policy
            episode = self.episode(driver.path, "none", split, seed, steps)
            obs = self.rendered(episode, driver, background)
        agents = [self.catalog.agent(i.path) for i in infos]
        _say(progress, "reconstructing")
        study = api.probe_study([i.method for i in infos], [i.label for i in infos], agents, probes, obs,
                                episode.mask, episode.action, PROBE_FRAMES)
        return dataclasses.replace(study, driver=driver.label, rerendered=policy is not None and background != "none")

    def _probe_policy(self, probe: Any, first: CheckpointInfo) -> CheckpointInfo | None:
        """The listed checkpoint (of ``first``'s task; top level first) whose episodes a shipped probe was
        fitted on: scripts/fit_probes.py records a competent policy's episodes on the standard background,
        rendered again under the studied one, so the agent is in view; None for probes fitted in the page."""
        name = getattr(probe, "policy", None)
        if not name:
            return None
        matches = [i for i in self.catalog.checkpoints() if Path(i.path).name == name and i.task == first.task]
        return min(matches, key=lambda i: (i.name.count("/"), i.name), default=None)


def _say(progress: Progress | None, what: str) -> None:
    if progress is not None:
        progress(what)


def _same_task(infos: Sequence[CheckpointInfo]) -> None:
    tasks = {i.task for i in infos}
    if len(tasks) > 1:
        raise AppError(f"compare checkpoints of one task (got {', '.join(sorted(tasks))})")

