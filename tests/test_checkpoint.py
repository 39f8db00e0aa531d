"""Checkpoints: round trip, safety (no code execution), clear errors for corrupt or mismatched files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from tpc_core import checkpoint
from tpc_core.agent import Agent
from tpc_core.checkpoint import CheckpointError
from tpc_core.config import make_config, to_dict


def _agent(method="tpc"):
    torch.manual_seed(0)
    return Agent(make_config("debug", method), 1, device="cpu")


def _step(agent):
    cfg = agent.cfg
    b = {"obs": torch.randint(0, 256, (cfg.train.batch, cfg.train.seq_len, 64, 64, 3), dtype=torch.uint8),
         "action": torch.zeros(cfg.train.batch, cfg.train.seq_len, 1), "reward": torch.ones(cfg.train.batch,
                                                                                           cfg.train.seq_len)}
    agent.train_step(b)


def test_round_trip_restores_weights_optimiser_and_rng(tmp_path):
    agent = _agent()
    _step(agent)
    rng = np.random.default_rng(5)
    rng.random(3)
    path = checkpoint.save(tmp_path / "a.safetensors", agent, {"task": "x"}, {"updates": 1}, rng)
    loaded, card, counters, rng2 = checkpoint.load(path, resume=True)
    assert card.task == "x" and card.config == to_dict(agent.cfg) and counters == {"updates": 1} and loaded.updates == 1
    for k, v in agent.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    a, b = agent.optims["model"].state_dict(), loaded.optims["model"].state_dict()
    for idx in a["state"]:
        for key in a["state"][idx]:
            assert torch.equal(torch.as_tensor(a["state"][idx][key]), torch.as_tensor(b["state"][idx][key]))
    assert rng.random() == rng2.random()
    # both continue identically
    torch.manual_seed(1)
    _step(agent)
    torch.manual_seed(1)
    _step(loaded)
    for k, v in agent.state_dict().items():
        torch.testing.assert_close(v, loaded.state_dict()[k])


def test_compact_export_acts_like_the_original(tmp_path):
    agent = _agent()
    _step(agent)
    path = checkpoint.save(tmp_path / "small.safetensors", agent, {}, optimizer=False, half=True)
    full = checkpoint.save(tmp_path / "full.safetensors", agent, {})
    assert path.stat().st_size < 0.4 * full.stat().st_size
    small = checkpoint.load_agent(path)
    obs = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    torch.testing.assert_close(small.act(obs)[0], agent.act(obs)[0], atol=2e-2, rtol=0)
    with pytest.raises(CheckpointError, match="cannot resume"):
        checkpoint.load(path, resume=True)


def test_non_finite_weights_are_never_written(tmp_path):
    agent = _agent()
    with torch.no_grad():
        next(agent.wm.parameters())[0].fill_(float("nan"))
    with pytest.raises(ValueError, match="non-finite"):
        checkpoint.save(tmp_path / "bad.safetensors", agent, {})
    assert not (tmp_path / "bad.safetensors").exists()


def test_truncated_and_garbage_files_get_a_clear_error(tmp_path):
    path = checkpoint.save(tmp_path / "a.safetensors", _agent(), {})
    data = path.read_bytes()
    (tmp_path / "trunc.safetensors").write_bytes(data[: len(data) // 2])
    (tmp_path / "garbage.safetensors").write_bytes(b"\x00\x01 not a checkpoint" * 10)
    for name in ("trunc", "garbage"):
        with pytest.raises(CheckpointError, match="truncated or corrupt"):
            checkpoint.load_agent(tmp_path / f"{name}.safetensors")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        checkpoint.load_agent(tmp_path / "missing.safetensors")


def test_pickle_files_are_refused_without_running_them(tmp_path):
    class Boom:
        def __reduce__(self):
            return (exec, ("open('" + str(tmp_path / "pwned") + "', 'w').write('x')",))

    path = tmp_path / "evil.safetensors"
    torch.save({"x": Boom()}, path)
    with pytest.raises(CheckpointError):
        checkpoint.load_agent(path)
    assert not (tmp_path / "pwned").exists()


def test_foreign_and_mismatched_files(tmp_path):
    save_file({"x": torch.zeros(2)}, str(tmp_path / "other.safetensors"), metadata={"format": "something"})
    with pytest.raises(CheckpointError, match="not a tpc-checkpoint"):
        checkpoint.load_agent(tmp_path / "other.safetensors")
    path = checkpoint.save(tmp_path / "a.safetensors", _agent(), {})
    meta, tensors = checkpoint.read(path)
    cfg = json.loads(meta["config"])
    cfg["model"]["units"] = 32  # weights no longer fit the stored config
    save_file(tensors, str(tmp_path / "mismatch.safetensors"), metadata={**meta, "config": json.dumps(cfg)})
    with pytest.raises(CheckpointError, match=r"tensor agent/\S+ has shape .*the stored architecture gives"):
        checkpoint.load_agent(tmp_path / "mismatch.safetensors")
    save_file(tensors, str(tmp_path / "v99.safetensors"), metadata={**meta, "version": "99"})
    with pytest.raises(CheckpointError, match="version 99"):
        checkpoint.load_agent(tmp_path / "v99.safetensors")
    cfg = json.loads(meta["config"])
    cfg["model"]["bogus"] = 1
    save_file(tensors, str(tmp_path / "field.safetensors"), metadata={**meta, "config": json.dumps(cfg)})
    with pytest.raises(CheckpointError, match="bogus"):
        checkpoint.load_agent(tmp_path / "field.safetensors")


@pytest.mark.parametrize("change, field", [
    ({"model": {"depth": 100_000, "deter_dim": 10**6}}, "model.deter_dim"),
    ({"model": {"depth": 100_000}}, "model.depth"),
    ({"objective": {"name": "not_an_objective"}}, "objective.name"),
    ({"train": {"precision": "bf16conv"}}, "train.precision"),
    ({"env": {"task": "humanoid_run"}}, "env.task"),
    ({"model": {"units": -5}}, "model.units"),
    ({"behavior": {"gamma": float("nan")}}, "behavior.gamma"),
    ({"objective": {"scales": {"tpc": 1.0}}}, "objective.scales"),
])
def test_a_crafted_config_is_a_checkpoint_error_naming_the_field_before_anything_is_built(tmp_path, monkeypatch,
                                                                                          change, field):
    path = checkpoint.save(tmp_path / "a.safetensors", _agent(), {})
    meta, tensors = checkpoint.read(path)
    cfg = json.loads(meta["config"])
    for section, values in change.items():
        cfg[section].update(values)
    crafted = tmp_path / "crafted.safetensors"
    save_file(tensors, str(crafted), metadata={**meta, "config": json.dumps(cfg)})

    def never(*args, **kwargs):
        raise AssertionError("an agent was built from an invalid config")

    monkeypatch.setattr(checkpoint, "Agent", never)
    with pytest.raises(CheckpointError, match=field.replace(".", r"\.")):
        checkpoint.load_agent(crafted)


def test_a_crafted_action_dim_is_a_checkpoint_error(tmp_path):
    path = checkpoint.save(tmp_path / "a.safetensors", _agent(), {})
    meta, tensors = checkpoint.read(path)
    for bad in ("-3", "100000"):
        save_file(tensors, str(tmp_path / "ad.safetensors"), metadata={**meta, "action_dim": bad})
        with pytest.raises(CheckpointError, match=f"action_dim must be from 1 to 64; got {bad}"):
            checkpoint.load_agent(tmp_path / "ad.safetensors")


def _export(tmp_path, optimizer=False):
    agent = _agent()
    _step(agent)
    path = checkpoint.save(tmp_path / "a.safetensors", agent, {}, optimizer=optimizer, half=not optimizer)
    return checkpoint.read(path)


def _crafted(tmp_path, meta, tensors):
    path = tmp_path / "crafted.safetensors"
    save_file(tensors, str(path), metadata=meta)
    return path


@pytest.fixture
def no_agent_built(monkeypatch):
    """Fails a test in which :func:`checkpoint.load` builds an agent (other than the shapes-only skeleton on the
    meta device) before refusing the file."""
    real = checkpoint.Agent

    def guarded(cfg, action_dim, device=None, **kw):
        if torch.device(device or "cpu").type != "meta":
            raise AssertionError("an agent was built before the file was refused")
        return real(cfg, action_dim, device=device, **kw)

    monkeypatch.setattr(checkpoint, "Agent", guarded)


def _first(tensors, prefix="agent/"):
    return next(k for k, v in tensors.items() if k.startswith(prefix) and v.dim() == 2)


def test_a_non_finite_weight_is_refused_naming_the_tensor(tmp_path, no_agent_built):
    meta, tensors = _export(tmp_path)
    name = _first(tensors)
    for bad in (float("nan"), float("inf")):
        tensors[name] = tensors[name].clone()
        tensors[name][0, 0] = bad
        with pytest.raises(CheckpointError, match=f"tensor {name} has non-finite values"):
            checkpoint.load_agent(_crafted(tmp_path, meta, tensors))
        with pytest.raises(CheckpointError, match=f"tensor {name} has non-finite"):
            checkpoint.verify(tmp_path / "crafted.safetensors")


def test_a_weight_of_another_dtype_than_the_file_says_is_refused(tmp_path, no_agent_built):
    meta, tensors = _export(tmp_path)  # an act-only export: float16 weights
    name = _first(tensors)
    with pytest.raises(CheckpointError, match=f"tensor {name} is torch.float32; this project writes torch.float16"):
        checkpoint.load_agent(_crafted(tmp_path, meta, {**tensors, name: tensors[name].float()}))
    with pytest.raises(CheckpointError, match="is torch.float16; this project writes torch.float32"):
        checkpoint.load_agent(_crafted(tmp_path, {**meta, "weights_dtype": "float32"}, tensors))
    with pytest.raises(CheckpointError, match="weights_dtype must be one of"):
        checkpoint.load_agent(_crafted(tmp_path, {**meta, "weights_dtype": "int8"}, tensors))
    rng = tensors["rng/torch"]
    with pytest.raises(CheckpointError, match="tensor rng/torch is torch.int32"):
        checkpoint.load_agent(_crafted(tmp_path, meta, {**tensors, "rng/torch": rng.int()}))


def test_missing_extra_and_misshapen_tensors_are_refused_by_name(tmp_path, no_agent_built):
    meta, tensors = _export(tmp_path)
    name = _first(tensors)
    rest = {k: v for k, v in tensors.items() if k != name}
    with pytest.raises(CheckpointError, match=f"tensor {name} of the stored architecture is missing"):
        checkpoint.load_agent(_crafted(tmp_path, meta, rest))
    with pytest.raises(CheckpointError, match="unexpected tensor 'agent/backdoor.weight'"):
        checkpoint.load_agent(_crafted(tmp_path, meta, {**tensors, "agent/backdoor.weight": torch.zeros(2).half()}))
    with pytest.raises(CheckpointError, match=f"tensor {name} has shape"):
        checkpoint.load_agent(_crafted(tmp_path, meta, {**tensors, name: tensors[name][:1].clone()}))


def test_optimiser_state_is_checked_against_the_parameters(tmp_path, no_agent_built):
    meta, tensors = _export(tmp_path, optimizer=True)
    assert checkpoint.verify(_crafted(tmp_path, meta, tensors)).method == "tpc"
    moment = next(k for k in tensors if k.startswith("optim/model/") and k.endswith("/exp_avg"))
    with pytest.raises(CheckpointError, match=f"tensor {moment} has shape"):
        checkpoint.load(_crafted(tmp_path, meta, {**tensors, moment: torch.zeros(3)}), resume=True)
    with pytest.raises(CheckpointError, match=f"tensor {moment} has non-finite"):
        checkpoint.load(_crafted(tmp_path, meta, {**tensors, moment: tensors[moment] * float("inf")}), resume=True)
    for bad in ("optim/model/9999/exp_avg", "optim/nothing/0/exp_avg", "optim/model/0/evil"):
        with pytest.raises(CheckpointError, match=f"unexpected tensor '{bad}'"):
            checkpoint.load(_crafted(tmp_path, meta, {**tensors, bad: torch.zeros(())}), resume=True)


@pytest.mark.parametrize("field", ["card", "config", "counters"])
def test_metadata_nested_too_deep_is_refused_before_it_is_parsed(tmp_path, field, no_agent_built):
    meta, tensors = _export(tmp_path)
    deep = "[" * 100_000 + "]" * 100_000  # json.loads would raise RecursionError
    path = _crafted(tmp_path, {**meta, field: deep}, tensors)
    with pytest.raises(CheckpointError, match=f"metadata field '{field}' nests 100000 deep"):
        checkpoint.load_agent(path)
    with pytest.raises(CheckpointError, match="nests"):
        checkpoint.read_card(path)


def test_oversized_metadata_and_header_are_refused(tmp_path):
    from tpc_core import files

    meta, tensors = _export(tmp_path)
    path = _crafted(tmp_path, {**meta, "card": "x" * (files.MAX_METADATA_BYTES + 1)}, tensors)
    with pytest.raises(CheckpointError, match="exceeds the .*-byte bound .*'card'"):
        checkpoint.read_card(path)
    data = bytearray(path.read_bytes())
    data[:8] = (files.MAX_HEADER_BYTES + 1).to_bytes(8, "little")
    (tmp_path / "header.safetensors").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="a header of .* bytes exceeds"):
        checkpoint.load_agent(tmp_path / "header.safetensors")


def test_the_config_lists_agree_with_the_envs_and_objectives():
    from tpc_core.config import BACKGROUND_NAMES, MODEL_FREE, OBJECTIVE_NAMES, OBJECTIVE_TERMS, make_config
    from tpc_core.envs import BACKGROUNDS
    from tpc_core.objectives import OBJECTIVES

    assert tuple(BACKGROUNDS) == BACKGROUND_NAMES and (*OBJECTIVES, *MODEL_FREE) == OBJECTIVE_NAMES
    for method in ("tpc", "dreamer", "cvrl", "curl", "dbc"):
        assert set(make_config("debug", method).objective.scales) == OBJECTIVE_TERMS[method]


def test_training_card_round_trip_and_cards_of_version_1():
    from tpc_core.card import CARD_VERSION, Evaluation, TrainingCard
    from tpc_core.config import make_config

    card = TrainingCard.for_config(make_config("debug", "tpc"), eval=[Evaluation(80, 12.5, 1.5, [11.0, 14.0])],
                                   precision="fp32", env_steps=80)
    again = TrainingCard.from_json(card.to_json())
    assert again == card and again.version == CARD_VERSION and again.last_eval.returns == [11.0, 14.0]
    assert card.task == "cartpole_balance" and card.eval_split == "train" and not card.world_model_only
    v1 = {k: v for k, v in card.to_dict().items() if k not in ("version", "world_model_only", "precision")}
    assert not TrainingCard.from_dict(v1).world_model_only
    wm = TrainingCard.from_dict({**v1, "replay_provenance": {"rendered_with": "random"}})
    assert wm.world_model_only and wm.version == CARD_VERSION  # the marker of version 1 becomes the field
    with pytest.raises(ValueError, match="unknown training card fields: \\['bogus'\\]"):
        TrainingCard.from_dict({**v1, "bogus": 1})
    with pytest.raises(ValueError, match="newer"):
        TrainingCard.from_dict({**v1, "version": CARD_VERSION + 1})
    # a card of before version 5 named the first cpu preset "cpu": it reads as cpu_v1, card and config alike
    cpu = TrainingCard.for_config(make_config("cpu", "tpc")).to_dict()
    v4 = TrainingCard.from_dict({**cpu, "version": 4})
    assert v4.preset == v4.config["preset"] == "cpu_v1" and v4.config["model"] == cpu["config"]["model"]
    assert TrainingCard.from_dict(cpu).preset == "cpu" and cpu["config"]["preset"] == "cpu"


def test_every_shipped_checkpoint_passes_every_check_of_loading():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "checkpoints"
    files = [p for p in root.rglob("*.safetensors") if ".probe-" not in p.name]
    cards = {p.name: checkpoint.verify(p) for p in files}  # every tensor checked, as the app's listing does
    assert len(cards) >= 18 and all(c.env_steps > 0 and c.config for c in cards.values())
    assert sorted(n for n, c in cards.items() if c.world_model_only) == [
        f"{m}_cartpole_random_wm_s0.safetensors" for m in ("dreamer", "spc", "tpc")]


def test_every_shipped_checkpoint_acts_as_it_did_before_the_behaviour_options():
    """The stored actions (``scripts/action_refs.py --write``, run with the code of the commit before the
    competent-agents options) against this code's: each shipped checkpoint's mode policy on the same frames."""
    import importlib.util
    from pathlib import Path

    from tpc_core.analysis.cache import checkpoint_hash

    script = Path(__file__).resolve().parent.parent / "scripts" / "action_refs.py"
    spec = importlib.util.spec_from_file_location("action_refs", script)
    refs_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(refs_mod)
    refs = json.loads(refs_mod.REFS.read_text())
    files = refs_mod.shipped()
    missing = [refs_mod.key(p) for p in files if refs.get(refs_mod.key(p), {}).get("sha256") != checkpoint_hash(p)]
    assert not missing, f"no stored actions for {missing}: run python scripts/action_refs.py --write"
    for path in files:
        stored = np.array(refs[refs_mod.key(path)]["actions"])
        got = np.array(refs_mod.actions(path))
        assert got.shape == stored.shape and np.abs(got - stored).max() <= refs_mod.TOLERANCE, path.name
        assert np.abs(stored).max() > 0  # an agent that acts, not zeros
