"""The bundled natural-video corpus: source-disjoint splits, real colour clips, rebuilt when damaged, the same
clips on every machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from tpc_core.envs import corpus, video

MANIFEST = Path(__file__).resolve().parents[1] / "assets" / "corpus" / "manifest.json"
TOLERANCE = 0.02  # fingerprint units (grey levels); one-level rounding differences move them by ~1e-4


@pytest.fixture(scope="module")
def built() -> dict[str, np.ndarray]:
    """Every clip, built into the test session's private cache (tests/conftest.py) unless already there."""
    return {spec.name: np.asarray(frames) for split in corpus.SPLITS
            for spec, frames in corpus.load_corpus(split, 64, progress=False)}


def test_manifest_splits_share_no_source() -> None:
    data = json.loads(MANIFEST.read_text())
    split_of = {s["key"]: s["split"] for s in data["sources"]}
    train = {k for c in data["clips"] if c["split"] == "train" for k in c["sources"]}
    test = {k for c in data["clips"] if c["split"] == "test" for k in c["sources"]}
    assert train and test and train.isdisjoint(test)
    assert all(split_of[k] == c["split"] for c in data["clips"] for k in c["sources"])
    assert len(data["clips"]) >= 60
    origins = {k.split("/")[0] for k in split_of}
    assert len(origins) >= 4, origins
    assert all(s["origin"] and s["licence"] for s in data["sources"])
    corpus.check_disjoint()


def test_a_clip_mixing_splits_is_refused() -> None:
    bad = corpus.ClipSpec("mixed", "test", ("skimage/chelsea.png", "skimage/astronaut.png"), "parallax", 10)
    with pytest.raises(ValueError, match="astronaut"):
        corpus.check_disjoint((*corpus.CLIPS, bad))


def test_manifest_lists_the_code_s_corpus() -> None:
    data = json.loads(MANIFEST.read_text())
    assert data["version"] == corpus.VERSION
    assert [(c["name"], c["split"], tuple(c["sources"]), c["recipe"], c["frames"]) for c in data["clips"]] == [
        (c.name, c.split, c.sources, c.recipe, c.frames) for s in corpus.SPLITS for c in corpus.CLIPS if c.split == s]
    assert [s["key"] for s in data["sources"]] == [s.key for s in corpus.SOURCES]


def test_every_clip_decodes_in_colour_and_moves(built: dict[str, np.ndarray]) -> None:
    assert set(built) == {c.name for c in corpus.CLIPS}
    for name, frames in built.items():
        assert frames.dtype == np.uint8 and frames.shape[1:] == (64, 64, 3), name
        assert len(frames) >= 30, name
        x = frames.astype(np.int16)
        chroma = np.abs(x[..., 0] - x[..., 1]).mean() + np.abs(x[..., 1] - x[..., 2]).mean()
        assert chroma > 4, f"{name} is not in colour ({chroma:.1f})"
        assert np.abs(np.diff(x[::5], axis=0)).mean() > 0.5, f"{name} does not move"


def test_a_fresh_build_matches_the_manifest(built: dict[str, np.ndarray]) -> None:
    """Generation depends on the clip's name only: this machine builds what the manifest's machine built."""
    expected = {c["name"]: c["fingerprint"] for c in json.loads(MANIFEST.read_text())["clips"]}
    for name, frames in built.items():
        assert np.allclose(corpus.fingerprint(frames), expected[name], atol=TOLERANCE), name


def test_another_cpu_builds_the_same_clips(built: dict[str, np.ndarray], tmp_path: Path) -> None:
    """numpy and OpenCV without their AVX/AVX-512 kernels (as on an older CPU) give the same clips, up to
    a few pixels one or two grey levels apart."""
    names = ["astronaut-orbit", "coffee-pan", "chelsea-handheld", "flower-parallax", "clouds-0", "foliage-1",
             "bikes-scene1-left"]
    code = ("import sys, numpy as np\nfrom tpc_core.envs import corpus\n"
            "specs = {c.name: c for c in corpus.CLIPS}\n"
            f"for n in {names!r}:\n    np.save(sys.argv[1] + '/' + n + '.npy', corpus.build_clip(specs[n], 64))\n")
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512CD AVX512_SKX",
           "OPENCV_CPU_DISABLE": "AVX2,FMA3,AVX", "OPENCV_LOG_LEVEL": "ERROR"}
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, env=env, timeout=300)
    for name in names:
        other = np.load(tmp_path / f"{name}.npy")
        assert other.shape == built[name].shape
        assert np.abs(other.astype(np.int16) - built[name]).max() <= 2, name
        assert (other != built[name]).mean() < 1e-3, name
        assert np.allclose(corpus.fingerprint(other), corpus.fingerprint(built[name]), atol=TOLERANCE), name


def test_missing_or_corrupt_clips_are_rebuilt(built: dict[str, np.ndarray], tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TPC_CACHE_DIR", str(tmp_path))
    folder = corpus.corpus_dir(64)
    folder.mkdir(parents=True)
    specs = [c for c in corpus.CLIPS if c.split == "test"]
    for spec in specs:  # a complete cache, from the module's build
        np.save(folder / f"{spec.name}.npy", built[spec.name])
    (folder / "carphone.npy").unlink()
    (folder / "chelsea-pan.npy").write_bytes((folder / "chelsea-pan.npy").read_bytes()[:5000])
    np.save(folder / "gravel-orbit.npy", built["gravel-orbit"][:10])
    rebuilt = []
    real = corpus.build_clip
    monkeypatch.setattr(corpus, "build_clip", lambda spec, size: rebuilt.append(spec.name) or real(spec, size))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clips = dict((s.name, f) for s, f in corpus.load_corpus("test", 64, progress=False))
    messages = " ".join(str(w.message) for w in caught)
    assert "chelsea-pan.npy" in messages and "gravel-orbit.npy" in messages
    assert sorted(rebuilt) == ["carphone", "chelsea-pan", "gravel-orbit"]
    for name in rebuilt:
        assert np.allclose(corpus.fingerprint(clips[name]), corpus.fingerprint(built[name]), atol=TOLERANCE)
    assert not np.asarray(clips["carphone"]).flags.writeable


def test_a_missing_source_package_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(video.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(FileNotFoundError, match="scikit-learn"):
        corpus.read_photo("sklearn/china.jpg", 64)


def test_backgrounds_use_the_corpus_by_default(built: dict[str, np.ndarray]) -> None:
    from tpc_core.envs.backgrounds import VideoBackground

    test = VideoBackground(64, split="test")
    assert {c.name for c in test.clips} == {f"natural:{c.name}" for c in corpus.CLIPS if c.split == "test"}
    legacy = VideoBackground(64, split="test", clips="legacy")
    assert all(not c.name.startswith("natural:") for c in legacy.clips)
