"""Versioned, self-describing checkpoints in one safetensors file; loading never executes code.

Layout: tensors ``agent/<name>`` (weights), ``optim/<opt>/<param index>/<key>`` (Adam moments, for resume),
``rng/torch``; string metadata ``format``, ``version``, ``config``, ``card``, ``counters``, ``optim``,
``rng_numpy`` (JSON). A truncated, corrupt or mismatched file raises :class:`CheckpointError`.

What :func:`load` and :func:`verify` accept is exactly what :func:`save` writes: the metadata within its bounds
(:func:`tpc_core.files.check_metadata`), then every tensor checked against the architecture the stored config
describes (:func:`check_tensors`: the names, shapes and dtypes, float16 weights where the file says so, finite
values), before an agent is built.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file

from .agent import Agent
from .card import TrainingCard, from_metrics
from .config import MODEL_FREE, Config, from_dict, to_dict, validate
from .files import CheckpointError, atomic_path, read_safetensors
from .precision import RESOLVED, resolve, workload

FORMAT = "tpc-checkpoint"
VERSION = 1
MAX_ACTION_DIM = 64  # the largest DMC action space is 38 (humanoid_CMU); the project's tasks have <= 6


def library_versions() -> dict[str, str]:
    import mujoco

    versions = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
                "mujoco": mujoco.__version__}
    try:
        from importlib.metadata import version

        import dm_control  # noqa: F401

        versions["dm_control"] = version("dm-control")
    except Exception:  # pragma: no cover - informational only
        pass
    return versions


def save(path: str | os.PathLike, agent: Agent, card: TrainingCard | dict[str, Any],
         counters: dict[str, Any] | None = None, rng: np.random.Generator | None = None, optimizer: bool = True,
         half: bool = False) -> Path:
    """Write a checkpoint atomically. ``optimizer=False, half=True`` gives a compact, act-only file. A dict
    ``card`` gives the fields to set on a new card of the agent's config (:meth:`TrainingCard.for_config`).

    Raises ``ValueError`` (and writes nothing) when any weight is non-finite.
    """
    path = Path(path)
    card = card if isinstance(card, TrainingCard) else TrainingCard.for_config(agent.cfg, **card)
    tensors: dict[str, torch.Tensor] = {}
    for name, value in agent.state_dict().items():
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"refusing to write a non-finite checkpoint: {name} has NaN/Inf")
        value = value.detach().cpu().contiguous()
        tensors[f"agent/{name}"] = value.half() if half and value.is_floating_point() else value.clone()
    meta: dict[str, str] = {
        "format": FORMAT, "version": str(VERSION), "config": json.dumps(to_dict(agent.cfg)),
        "card": card.to_json(), "counters": json.dumps(counters or {}),
        "action_dim": str(agent.action_dim), "weights_dtype": "float16" if half else "float32",
    }
    if optimizer:
        groups = {}
        for oname, opt in agent.optims.items():
            sd = opt.state_dict()
            groups[oname] = sd["param_groups"]
            for idx, state in sd["state"].items():
                for key, value in state.items():
                    tensors[f"optim/{oname}/{idx}/{key}"] = torch.as_tensor(value).detach().cpu().contiguous()
        meta["optim"] = json.dumps(groups)
    tensors["rng/torch"] = torch.get_rng_state()
    if rng is not None:
        meta["rng_numpy"] = json.dumps(rng.bit_generator.state)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)
    return path


#: Adam's per-parameter state as ``torch.optim.Adam`` writes it: the moments have the parameter's shape.
ADAM_STATE = ("step", "exp_avg", "exp_avg_sq")
WEIGHT_DTYPES = {"float32": torch.float32, "float16": torch.float16}


def build(cfg: Config, action_dim: int, device: str | torch.device | None = None, precision: str | None = None
          ) -> Agent:
    """The agent of ``cfg``'s method: :class:`Agent` (a world model), or :class:`tpc_core.sac.SACAgent` for the
    model-free baselines (CURL, DBC)."""
    if cfg.objective.name in MODEL_FREE:
        from .sac import SACAgent

        return SACAgent(cfg, action_dim, device=device, precision=precision)
    return Agent(cfg, action_dim, device=device, precision=precision)


def _skeleton(cfg: Config, action_dim: int) -> Agent:
    """The agent ``cfg`` describes, on the meta device: the names and shapes of its tensors, nothing allocated."""
    with torch.device("meta"):
        return build(cfg, action_dim, device="meta", precision="fp32")


def expected_tensors(agent: Agent, weights_dtype: torch.dtype = torch.float32
                     ) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """Every tensor :func:`save` writes for ``agent``'s architecture (optimiser state aside;
    :func:`check_tensors`): name -> (shape, dtype)."""
    out = {f"agent/{k}": (tuple(v.shape), weights_dtype if v.is_floating_point() else v.dtype)
           for k, v in agent.state_dict().items()}
    out["rng/torch"] = (tuple(torch.get_rng_state().shape), torch.uint8)
    return out


def _param_shapes(agent: Agent) -> dict[str, list[tuple[int, ...]]]:
    """The parameter shapes of each optimiser, in its order (the index of ``optim/<opt>/<index>/<key>``)."""
    return {name: [tuple(p.shape) for g in opt.param_groups for p in g["params"]]
            for name, opt in agent.optims.items()}


def check_tensors(path: str | os.PathLike, cfg: Config, action_dim: int, meta: dict[str, str],
                  tensors: dict[str, torch.Tensor]) -> None:
    """A :class:`CheckpointError` naming the tensor unless ``tensors`` are what :func:`save` writes for ``cfg``:
    every weight of the architecture, of its shape, in the stored ``weights_dtype`` (float16 for an act-only
    export), finite; Adam state only of existing parameters, of their shapes, float32, finite; the RNG state."""
    dtype_name = meta.get("weights_dtype", "float32")
    if dtype_name not in WEIGHT_DTYPES:
        raise CheckpointError(f"{path}: weights_dtype must be one of {sorted(WEIGHT_DTYPES)}; got {dtype_name!r:.40}")
    skeleton = _skeleton(cfg, action_dim)  # the stored architecture's names and shapes, nothing allocated
    expected = expected_tensors(skeleton, WEIGHT_DTYPES[dtype_name])
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise CheckpointError(f"{path}: tensor {missing[0]} of the stored architecture is missing"
                              + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    shapes = _param_shapes(skeleton) if any(k.startswith("optim/") for k in tensors) else {}
    for name, value in tensors.items():
        if name in expected:
            shape, dtype = expected[name]
        elif name.startswith("optim/") and "optim" in meta:
            shape, dtype = _optim_slot(path, name, shapes), torch.float32
        else:
            raise CheckpointError(f"{path}: unexpected tensor {name!r:.80} (not part of the stored architecture)")
        if tuple(value.shape) != shape:
            raise CheckpointError(f"{path}: tensor {name} has shape {tuple(value.shape)}; the stored architecture "
                                  f"gives {shape}")
        if value.dtype != dtype:
            raise CheckpointError(f"{path}: tensor {name} is {value.dtype}; this project writes {dtype} there")
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise CheckpointError(f"{path}: tensor {name} has non-finite values (NaN or Inf)")


def _optim_slot(path: str | os.PathLike, name: str, shapes: dict[str, list[tuple[int, ...]]]) -> tuple[int, ...]:
    """The shape an ``optim/<opt>/<index>/<key>`` tensor must have, or a :class:`CheckpointError`."""
    parts = name.split("/")
    if len(parts) == 4 and parts[1] in shapes and parts[2].isdigit() and parts[3] in ADAM_STATE:
        index = int(parts[2])
        if index < len(shapes[parts[1]]):
            return () if parts[3] == "step" else shapes[parts[1]][index]
    raise CheckpointError(f"{path}: unexpected tensor {name!r:.80} (not an optimiser slot of the stored "
                          "architecture)")


def read(path: str | os.PathLike) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """Metadata and tensors of a checkpoint file, validated for format and version."""
    return read_safetensors(path, FORMAT, str(VERSION))


def _parse_card(path: str | os.PathLike, meta: dict[str, str]) -> TrainingCard:
    try:
        return TrainingCard.from_json(meta["card"])
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: the training card is missing or invalid: {e}") from e


def _checked(path: str | os.PathLike, meta: dict[str, str]) -> tuple[Config, TrainingCard, dict[str, Any], int]:
    """Config, card, counters and action size of a checkpoint's metadata, every one checked before anything is
    allocated: a crafted config must not take the machine's memory (:func:`tpc_core.config.validate`)."""
    try:
        cfg: Config = from_dict(json.loads(meta["config"]))
        counters = json.loads(meta["counters"])
        action_dim = int(meta["action_dim"])
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: checkpoint metadata is incomplete or from another version: {e}") from e
    if not isinstance(counters, dict) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in counters.values()):
        raise CheckpointError(f"{path}: the stored counters must be an object of numbers; got {counters!r:.80}")
    card = _parse_card(path, meta)
    try:
        validate(cfg)
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: the stored config is invalid: {e}") from None
    if not 1 <= action_dim <= MAX_ACTION_DIM:
        raise CheckpointError(f"{path}: the stored action_dim must be from 1 to {MAX_ACTION_DIM}; got {action_dim}")
    return cfg, card, counters, action_dim


def read_card(path: str | os.PathLike) -> TrainingCard:
    """The training card (cheap: no tensors are read), once the file's metadata has passed every check of
    :func:`load` but the weights' (so a listing already names a crafted or broken file)."""
    return _checked_metadata(path)[1]


def _read_checked(path: str | os.PathLike) -> tuple[dict[str, str], dict[str, torch.Tensor], Config,
                                                  TrainingCard, dict[str, Any], int]:
    """Metadata, tensors, config, card, counters and action size of a file that passed every check: the
    metadata's (:func:`_checked`) and every tensor's (:func:`check_tensors`)."""
    meta, tensors = read(path)
    cfg, card, counters, action_dim = _checked(path, meta)
    check_tensors(path, cfg, action_dim, meta, tensors)
    return meta, tensors, cfg, card, counters, action_dim


def verify(path: str | os.PathLike) -> TrainingCard:
    """The training card of a file that passes every check of :func:`load` (metadata and every tensor), without
    building an agent; the app's listing calls it, so a crafted or broken file is listed as skipped with the
    reason."""
    return _read_checked(path)[3]


def _checked_metadata(path: str | os.PathLike) -> tuple[Config, TrainingCard, dict[str, Any], int]:
    """:func:`_checked` of the file's metadata alone (no tensors are read)."""
    return _checked(path, read_safetensors(path, FORMAT, tensors=False)[0])


#: ``precision`` of :func:`load` meaning "the precision the run trained in" (:func:`run_precision`).
RUN = "run"


def _asked_precision(precision: str | None, resume: bool, card: TrainingCard, cfg: Config) -> str:
    """The ``train.precision`` value :func:`load` builds the agent with for its ``precision`` argument."""
    if precision is None:
        precision = RUN if resume else "auto"
    return run_precision(card, cfg) if precision == RUN else precision


def planned_precision(path: str | os.PathLike, precision: str = RUN,
                      device: str | torch.device = "cpu") -> str:
    """The resolved precision :func:`load` builds ``path``'s agent in for ``precision`` on ``device``, read from
    the file's metadata only (no weights)."""
    cfg, card = _checked_metadata(path)[:2]
    return resolve(_asked_precision(precision, False, card, cfg), device, workload(cfg))


def run_precision(card: TrainingCard, cfg: Config) -> str:
    """The precision a run trained in: the card's resolved one, else its config's (files written before
    ``auto`` existed hold a resolved name there)."""
    stored = card.precision or cfg.train.precision
    return stored if stored in RESOLVED else "auto"


def load(path: str | os.PathLike, device: str | torch.device | None = None, resume: bool = False,
         precision: str | None = None) -> tuple[Agent, TrainingCard, dict[str, Any], np.random.Generator | None]:
    """Rebuild the agent from a checkpoint: ``(agent, card, counters, numpy rng)``.

    ``resume=True`` also restores optimiser moments and RNG states (needs a file saved with optimizer=True).
    ``precision`` (tpc_core.precision, or ``"run"``: the one the run trained in): default the run's own when
    resuming, else ``auto`` (the fastest on this machine: analysis and acting need not run in the precision a
    run trained in; evaluations that are reported do, :mod:`tpc_core.results.evaluation`).
    """
    meta, tensors, cfg, card, counters, action_dim = _read_checked(path)
    agent = build(cfg, action_dim, device=device, precision=_asked_precision(precision, resume, card, cfg))
    weights = {k[len("agent/"):]: v.float() if v.is_floating_point() else v
               for k, v in tensors.items() if k.startswith("agent/")}
    try:
        agent.load_state_dict(weights, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not match the stored config: {e}") from e
    agent.updates = int(counters.get("updates", 0))
    agent.skipped_updates = int(counters.get("skipped_updates", 0))
    rng = None
    if resume:
        if "optim" not in meta:
            raise CheckpointError(f"{path}: has no optimiser state (an act-only export); cannot resume")
        groups = json.loads(meta["optim"])
        for oname, opt in agent.optims.items():
            state: dict[int, dict[str, torch.Tensor]] = {}
            prefix = f"optim/{oname}/"
            for key, value in tensors.items():
                if key.startswith(prefix):
                    idx, name = key[len(prefix):].split("/")
                    state.setdefault(int(idx), {})[name] = value
            opt.load_state_dict({"state": state, "param_groups": groups[oname]})
        torch.set_rng_state(tensors["rng/torch"])
        if "rng_numpy" in meta:
            rng = np.random.default_rng()
            rng.bit_generator.state = json.loads(meta["rng_numpy"])
    return agent, card, counters, rng


def export(source: str | os.PathLike, target: str | os.PathLike, exported_from: str | None = None
           ) -> tuple[Path, TrainingCard]:
    """A run's checkpoint as a compact, act-only file (float16 weights, no optimiser state) whose card names
    ``exported_from`` (default: ``source``). A card without a training history (written by code before card
    version 3) takes it from the ``metrics.jsonl`` beside ``source``, where there is one, and so do the machines
    it trained on (card version 4)."""
    agent, card, counters, _ = load(source)
    card.exported_from = str(source) if exported_from is None else exported_from
    metrics = Path(source).parent / "metrics.jsonl"
    history, machines = from_metrics(metrics)
    card.history = card.history if card.history is not None else history
    card.machines = card.machines if card.machines is not None else machines
    return save(target, agent, card, counters, optimizer=False, half=True), card


def load_frozen_model(agent: Agent, path: str | os.PathLike) -> None:
    """Copy the world model of the checkpoint at ``path`` into ``agent`` (``train.frozen_model``), after every
    check of loading: the same method and task, and the same world-model tensors (names and shapes), else a
    :class:`CheckpointError` that says what differs."""
    source = load_agent(path, device=agent.device)
    if not hasattr(source, "wm"):
        raise CheckpointError(f"{path}: a {source.cfg.method} checkpoint has no world model to freeze")
    if (source.cfg.method, source.cfg.env.task) != (agent.cfg.method, agent.cfg.env.task):
        raise CheckpointError(f"{path}: a {source.cfg.method} model of {source.cfg.env.task}; this run is "
                              f"{agent.cfg.method} on {agent.cfg.env.task}")
    mine, theirs = agent.wm.state_dict(), source.wm.state_dict()
    differ = sorted(k for k in set(mine) | set(theirs)
                    if k not in mine or k not in theirs or mine[k].shape != theirs[k].shape)
    if differ:
        raise CheckpointError(f"{path}: its world model differs from this run's in {len(differ)} tensor(s), e.g. "
                              f"{', '.join(differ[:3])} (the model fields that shape the world model must match)")
    agent.wm.load_state_dict({k: v.to(mine[k].dtype) for k, v in theirs.items()})


def load_agent(path: str | os.PathLike, device: str | torch.device | None = "cpu",
               precision: str | None = None) -> Agent:
    """An agent ready to act (:meth:`Agent.act`) and to imagine (:meth:`Agent.imagine_returns`), in
    ``precision`` (as :func:`load`; default ``auto``)."""
    agent, card, _, _ = load(path, device=device, precision=precision)
    agent.card = card  # a TrainingCard
    return agent.eval()
