"""Sweeps through a real Ray (never mocked), each inside a loopback-only network namespace: a debug sweep of 4
runs exports 4 checkpoints and is skipped when started again; a run killed mid-way resumes; two Ray nodes on this
machine both take runs; a bad sweep file is a clear error before anything runs."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tpc_core import checkpoint
from tpc_core.analysis.cache import checkpoint_hash
from tpc_core.sweep_file import SweepError, load_sweep

pytestmark = pytest.mark.slow
RAY = str(Path(sys.executable).with_name("ray"))
NETNS = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-r", "-n"]


RAY_PROCESS = (b"raylet", b"gcs_server", b"ray::", b"ray/_private", b"ray/dashboard", b"ray/autoscaler",
               b"default_worker.py", b"log_monitor.py")


def _ray_pids() -> set[int]:
    """PIDs of the Ray processes on this machine (raylet, GCS, workers, monitors), from /proc."""
    pids = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if any(k in cmdline for k in RAY_PROCESS):
                pids.add(int(entry.name))
    return pids


def _stop_started(before: set[int], timeout: float = 10) -> None:
    """SIGTERM, then SIGKILL, the Ray processes that are not in ``before``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        started = _ray_pids() - before
        for pid in started:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.time() + timeout
        while _ray_pids() - before and time.time() < deadline:
            time.sleep(0.2)


@pytest.fixture(autouse=True)
def _stop_ray():
    """The Ray processes a test started are stopped at its end, whatever happened; Ray processes that were
    running before it (a user's sweep on this machine) are left alone (``ray stop`` would stop those too).
    Yields the PIDs of those earlier processes."""
    before = _ray_pids()
    yield before
    _stop_started(before)


def _sweep_file(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    head = f'[sweep]\nruns_dir = "{tmp_path}/runs"\nexport_dir = "{tmp_path}/ck"\nthreads = 1\n\n'
    path = tmp_path / name
    path.write_text(head + body)
    return path


def _in_netns(script: str, timeout: int = 600) -> subprocess.CompletedProcess:
    """``script`` (sh) inside a new network namespace whose only interface is the loopback."""
    return subprocess.run([*NETNS, "sh", "-c", f"ip link set lo up; {script}"], capture_output=True, text=True,
                          timeout=timeout, cwd=Path(__file__).resolve().parent.parent)


GRID = """
[defaults]
preset = "debug"
steps = 120

[[grid]]
name = "{method}_s{seed}"
method = ["tpc", "spc"]
seed = [0, 1]
"""


def test_a_debug_sweep_of_four_runs_exports_four_checkpoints_and_is_skipped_when_run_again(tmp_path):
    path = _sweep_file(tmp_path, GRID)
    res = _in_netns(f"{sys.executable} -m tpc_core.sweep {path}")
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    assert "sweep s: 4 of 4 runs exported" in res.stdout
    for method in ("tpc", "spc"):
        for seed in (0, 1):
            card = checkpoint.read_card(tmp_path / "ck" / f"{method}_s{seed}.safetensors")
            assert (card.method, card.seed, card.env_steps) == (method, seed, 120)
            assert card.command.startswith("python -m tpc_core.train --preset debug --method " + method)
            assert (tmp_path / "runs" / f"{method}_s{seed}.log").is_file()
    # the live table (a snapshot per state change off a terminal): every run, its steps and its state
    assert "env steps" in res.stderr and "120/120" in res.stderr and "done" in res.stderr
    tick = time.time()
    again = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path)], capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0 and "nothing to do" in again.stderr and again.stderr.count("skipped") == 4
    assert again.stderr.count("120/120") == 4  # each skipped run's steps, from its exported card
    assert time.time() - tick < 60  # no Ray started, no run retrained


def test_a_sweep_evaluates_each_final_policy_and_evaluates_again_what_is_missing(tmp_path):
    evals = tmp_path / "evaluation.json"
    path = _sweep_file(tmp_path, '[[run]]\nname = "r"\npreset = "debug"\nbackground = "random"\n')
    path.write_text(path.read_text().replace("[sweep]\n", f'[sweep]\nevaluate = 2\nevaluations = "{evals}"\n'))
    res = _in_netns(f"{sys.executable} -m tpc_core.sweep {path} --cpus 1")
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    export = tmp_path / "ck" / "r.safetensors"
    entry = json.loads(evals.read_text())[str(export)]
    assert entry["sha256"] == checkpoint_hash(export) and entry["episodes"] == 2
    assert set(entry["splits"]) == {"train", "test"} and entry["split"] == "test"  # random: both clip splits
    assert all(len(v["returns"]) == 2 for v in entry["splits"].values())
    assert "evaluated r: " in res.stderr and "evaluating the final policy" in (tmp_path / "runs" / "r.log").read_text()
    listed = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path), "--list"], capture_output=True,
                            text=True, timeout=60).stdout
    assert listed.startswith("done  r: ")
    # the evaluation lost (or made with fewer episodes): the next sweep evaluates it again, without training
    evals.write_text(json.dumps({str(export): {**entry, "episodes": 1}}))
    listed = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path), "--list"], capture_output=True,
                            text=True, timeout=60).stdout
    assert listed.startswith("exported, not evaluated  r: ")
    mtime = export.stat().st_mtime_ns
    res = _in_netns(f"{sys.executable} -m tpc_core.sweep {path} --cpus 1")
    assert res.returncode == 0 and "evaluated r: " in res.stderr, res.stdout + res.stderr[-3000:]
    again = json.loads(evals.read_text())[str(export)]
    assert again["episodes"] == 2 and again["splits"] == entry["splits"]  # the same seeds: the same returns
    assert export.stat().st_mtime_ns == mtime  # not retrained, not exported again
    bad = _sweep_file(tmp_path, '[[run]]\nname = "r"\npreset = "debug"\n', name="bad.toml")
    bad.write_text(bad.read_text().replace("[sweep]\n", "[sweep]\nevaluate = -1\n"))
    with pytest.raises(SweepError, match="evaluate must be a whole number of episodes >= 0"):
        load_sweep(bad)


def _log_span(log: Path) -> tuple[int, int]:
    """Seconds of the day at which a run's sweep log says its training started and exited."""
    stamps: dict[str, int] = {}
    for hh, mm, ss, kind in re.findall(r"^\[sweep (\d\d):(\d\d):(\d\d)\] (\$|exit)", log.read_text(), re.M):
        stamps.setdefault(kind, int(hh) * 3600 + int(mm) * 60 + int(ss))
    return stamps["$"], stamps["exit"]


def test_cpus_caps_the_local_ray_so_runs_train_one_after_another(tmp_path):
    path = _sweep_file(tmp_path, GRID.replace('["tpc", "spc"]', '["tpc"]'))
    res = _in_netns(f"{sys.executable} -m tpc_core.sweep {path} --cpus 1 --no-results")
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    assert "sweep s: 2 of 2 runs exported" in res.stdout
    (a_start, a_end), (b_start, b_end) = sorted(_log_span(tmp_path / "runs" / f"tpc_s{i}.log") for i in (0, 1))
    assert a_start <= a_end <= b_start <= b_end  # the second started after the first exited: never side by side
    for bad, message in ((["--cpus", "0"], "--cpus must be >= 1, got 0"),
                         (["--cpus", "1", "--threads", "2"], "takes 2 threads (Ray CPUs) but --cpus 1 offers fewer"),
                         (["--cpus", "1", "--address", "127.0.0.1:1"], "--cpus sizes the local Ray")):
        (tmp_path / "ck" / "tpc_s1.safetensors").unlink(missing_ok=True)  # so that a run is left to start
        res = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path), *bad], capture_output=True,
                             text=True, timeout=120)
        assert res.returncode == 2 and message in res.stderr, res.stderr[-2000:]


def test_a_run_killed_mid_way_resumes_when_the_sweep_is_restarted(tmp_path):
    path = _sweep_file(tmp_path, '[[run]]\nname = "long"\npreset = "debug"\nsteps = 600\n')
    metrics = tmp_path / "runs" / "long" / "metrics.jsonl"
    log = (tmp_path / "sweep.log").open("w")  # a file, not a pipe nobody reads
    proc = subprocess.Popen([*NETNS, "sh", "-c", f'ip link set lo up; exec {sys.executable} -m tpc_core.sweep {path}'],
                            stdout=log, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline:
            ck = tmp_path / "runs" / "long" / "checkpoint.safetensors"
            if ck.exists() and checkpoint.read_card(ck).env_steps >= 160:
                break
            time.sleep(1)
        else:
            pytest.fail("the run never wrote a checkpoint")
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    stopped_at = checkpoint.read_card(tmp_path / "runs" / "long" / "checkpoint.safetensors").env_steps
    assert 160 <= stopped_at < 600 and not (tmp_path / "ck" / "long.safetensors").exists()
    time.sleep(3)  # the killed training process is gone with its Ray worker: nothing writes any more
    size = metrics.stat().st_size
    time.sleep(3)
    assert metrics.stat().st_size == size
    listed = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path), "--list"], capture_output=True,
                            text=True, timeout=60).stdout
    logged = int(re.search(r"^started (\d+)/600  long: ", listed, re.M).group(1))  # how far, before resuming
    assert logged >= stopped_at
    res = _in_netns(f"{sys.executable} -m tpc_core.sweep {path}")
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    assert checkpoint.read_card(tmp_path / "ck" / "long.safetensors").env_steps == 600
    starts = [json.loads(x) for x in metrics.read_text().splitlines() if '"event": "start"' in x]
    assert len(starts) == 2 and starts[0]["env_steps"] == 0 and starts[1]["env_steps"] >= stopped_at


WM_RUN = """
[[run]]
name = "tpc_random_wm"
preset = "debug"
background = "random"
replay = { policy = "tpc_s0", episodes = 2, random_episodes = 1, updates = 3 }
"""


def test_two_ray_nodes_on_this_machine_both_take_runs(tmp_path, free_port, _stop_ray):
    """Also: a world-model-only run waits for the policy run whose episodes it trains on; the policies are
    evaluated on the node that trained them, the world model (no policy) is not."""
    path = _sweep_file(tmp_path, GRID.replace('seed = [0, 1]', 'seed = [0]') + WM_RUN)
    evals = tmp_path / "evaluation.json"
    path.write_text(path.read_text().replace("[sweep]\n", f'[sweep]\nevaluate = 1\nevaluations = "{evals}"\n'))
    port = free_port()
    head = Path(tempfile.mkdtemp(prefix="rn1-", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
    second = Path(tempfile.mkdtemp(prefix="rn2-", dir="/tmp"))  # each node its own, none a user's /tmp/ray
    # every process of this test cluster in one auth mode (Ray >= 2.59 turns token auth on for a head that finds
    # a token file, which an earlier local Ray may have written); nothing but the loopback reaches it here
    script = ("export RAY_AUTH_MODE=disabled; "
              f"{RAY} start --head --port={port} --num-cpus=1 --include-dashboard=false --disable-usage-stats "
              f"--temp-dir={head} && "
              f"{RAY} start --address=127.0.0.1:{port} --num-cpus=1 --temp-dir={second} --disable-usage-stats && "
              f"{sys.executable} -m tpc_core.sweep {path} --address 127.0.0.1:{port}")  # the fixture stops the nodes
    try:
        res = _in_netns(script)
    finally:
        _stop_started(_stop_ray, timeout=20)
        shutil.rmtree(head, ignore_errors=True)
        shutil.rmtree(second, ignore_errors=True)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    nodes = {line.split("(node ")[1].split()[0] for line in res.stderr.splitlines() if line.startswith("done ")}
    assert len(nodes) == 2, res.stderr[-3000:]
    assert {p.name for p in (tmp_path / "ck").iterdir()} == {"tpc_s0.safetensors", "spc_s0.safetensors",
                                                              "tpc_random_wm.safetensors"}
    order = [line.split()[1] for line in res.stderr.splitlines() if line.startswith("done ")]
    assert order.index("tpc_s0") < order.index("tpc_random_wm")
    # trained on the shared episodes (2 policy + 1 random, re-rendered under the random background), model only
    wm = checkpoint.read_card(tmp_path / "ck" / "tpc_random_wm.safetensors")
    prov = wm.replay_provenance
    assert prov["rendered_with"] == "random" and prov["acted_on"] == "none" and len(prov["returns"]) == 3
    assert wm.background == "random" and wm.updates == 3 and wm.env_steps == 4 * 40
    assert set(json.loads(evals.read_text())) == {str(tmp_path / "ck" / f"{m}_s0.safetensors") for m in ("tpc", "spc")}


@pytest.mark.parametrize("body, message", [
    ('[[run]]\nname = "a"\n"model.dept" = 8\n', "unknown field 'model.dept'"),
    ('[[run]]\nname = "a"\ndepth = 8\n', "unknown field 'depth' (did you mean 'model.depth'?)"),
    ('[[run]]\nname = "a"\nmethod = "tpcc"\n', "unknown method 'tpcc'"),
    ('[[run]]\nname = "a"\ntask = "cartpole_swingupp"\n', "unknown task 'cartpole_swingupp'"),
    ('[[run]]\nname = "a"\nbackground = "videos"\n', "unknown background 'videos'"),
    ('[[run]]\nname = "a"\n"train.precision" = "bf16"\n', "train.precision must be one of"),
    ('[[run]]\nname = "a"\n"model.depth" = "deep"\n', "model.depth must be a int"),
    ('[[run]]\nname = "a"\n[[run]]\nname = "a"\n', "run names used twice: a"),
    ('[[grid]]\nname = "{method}_{lr}"\nmethod = ["tpc"]\n', "uses {lr}, which this run does not set"),
    ('[[run]]\nname = "a"\nreplay = { policy = "x", episode = 3 }\n', "unknown replay fields ['episode']"),
    ('[sweeps]\n', "unknown tables ['sweeps']"),
    ("", "no runs"),
])
def test_a_bad_sweep_file_is_a_clear_error_naming_the_field_before_anything_runs(tmp_path, body, message):
    path = tmp_path / "bad.toml"
    path.write_text(f'[sweep]\nruns_dir = "{tmp_path}/runs"\n' + body if not body.startswith("[sweep") else body)
    with pytest.raises(SweepError, match=None) as err:
        load_sweep(path)
    assert message in str(err.value) and str(path) in str(err.value)
    assert not (tmp_path / "runs").exists()


def test_threads_on_the_command_line_replace_the_files_for_every_run(tmp_path):
    path = _sweep_file(tmp_path, GRID + '\n[[run]]\nname = "wide"\nmethod = "tpc"\nthreads = 3\n')
    assert {r.name: r.threads for r in load_sweep(path).runs}["wide"] == 3
    runs = load_sweep(path, threads=2).runs
    assert len(runs) == 5 and all(r.threads == 2 and r.config.train.threads == 2 for r in runs)
    assert all(" ".join(r.args).count("--train.threads 2") == 1 for r in runs)
    with pytest.raises(SweepError, match="threads must be an integer from 1 to 256, got 0"):
        load_sweep(path, threads=0)


def test_the_cli_reports_a_bad_sweep_file_and_unknown_runs(tmp_path):
    path = _sweep_file(tmp_path, '[[run]]\nname = "a"\nmethod = "dremer"\n')
    res = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2 and "unknown method 'dremer'" in res.stderr
    path = _sweep_file(tmp_path, GRID)
    res = subprocess.run([sys.executable, "-m", "tpc_core.sweep", str(path), "--only", "zzz"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "unknown runs ['zzz']" in res.stderr
    assert not (tmp_path / "runs").exists()


def test_the_shipped_sweep_files_are_valid_and_name_the_shipped_set():
    root = Path(__file__).resolve().parent.parent
    shipped = load_sweep(root / "sweeps" / "shipped.toml")
    names = {r.name for r in shipped.runs}
    on_disk = {p.stem for p in (root / "checkpoints").glob("*.safetensors") if ".probe-" not in p.name}
    assert names == on_disk
    wm = [r for r in shipped.runs if r.replay is not None]
    assert len(wm) == 3 and all(r.after == ("tpc_cartpole_none_s0",) for r in wm)
    for path in sorted((root / "sweeps").glob("*.toml")):
        assert load_sweep(path).runs, path
    assert shutil.which("unshare"), "the sweep tests run Ray inside `unshare -n` (util-linux)"


def test_runs_start_in_file_order_then_each_grid_with_its_first_list_slowest(tmp_path):
    body = GRID + '\n[[run]]\nname = "b"\nmethod = "dreamer"\n\n[[run]]\nname = "a"\nmethod = "tpc"\n'
    assert [r.name for r in load_sweep(_sweep_file(tmp_path, body)).runs] == \
        ["b", "a", "tpc_s0", "tpc_s1", "spc_s0", "spc_s1"]
    # the shipped studies start what their claims need first, so a sweep cut short has already given each one run
    root = Path(__file__).resolve().parent.parent
    runs = load_sweep(root / "sweeps" / "random_online.toml").runs  # every method's seed 0 before any seed 1
    first_second_seed = min(i for i, r in enumerate(runs) if r.config.train.seed > 0)
    assert {r.config.method for r in runs[:first_second_seed]} == {r.config.method for r in runs}
    runs = load_sweep(root / "sweeps" / "video_natural.toml").runs  # claim (b)'s pairs at one weight, seed by seed
    assert [(r.config.method, r.config.train.seed, r.config.objective.scales["reward"]) for r in runs[:6]] == \
        [(m, seed, 1000.0) for seed in (0, 1, 2) for m in ("tpc", "dreamer")]


def test_a_skipped_runs_steps_come_from_its_card_and_an_unreadable_export_shows_none(debug_checkpoints, tmp_path):
    from tpc_core.sweep import _exported_steps

    made = debug_checkpoints(tmp_path, ("tpc",))
    assert _exported_steps(made["tpc"]) == checkpoint.read_card(made["tpc"]).env_steps > 0
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    assert _exported_steps(broken) is None


def test_results_regenerate_over_the_whole_checkpoints_folder_when_a_sweep_exports_into_a_sub_folder(
        debug_checkpoints, tmp_path):
    from tpc_core.sweep import regenerate_results, results_folder

    top = tmp_path / "checkpoints"
    debug_checkpoints(top, ("tpc",))
    debug_checkpoints(top / "random_online", ("dreamer",))
    page = tmp_path / "RESULTS.md"
    page.write_text("# r\n<!-- results:begin -->\nSTALE\n<!-- results:end -->\n<!-- claims:begin -->\nSTALE\n"
                    "<!-- claims:end -->\n")
    path = _sweep_file(tmp_path, '[[run]]\nname = "x"\npreset = "debug"\n')
    path.write_text(path.read_text().replace(f'"{tmp_path}/ck"', f'"{top}/random_online"')
                    .replace("[sweep]\n", f'[sweep]\nresults = "{page}"\nevaluations = "{tmp_path}/e.json"\n'))
    sweep = load_sweep(path)
    assert results_folder(sweep.export_dir) == top and results_folder(str(tmp_path / "ck")) == tmp_path / "ck"
    log = io.StringIO()
    regenerate_results(sweep, log)
    assert log.getvalue().count("regenerated") == 2, log.getvalue()
    text = page.read_text()
    assert "| `debug_tpc.safetensors` |" in text and "| `random_online/debug_dreamer.safetensors` |" in text
    assert "STALE" not in text and "| (a) standard: TPC within 20% of Dreamer |" in text


def test_the_live_table_extrapolates_each_running_runs_time_left_from_the_steps_it_saw(tmp_path):
    from tpc_core.sweep import Table

    path = _sweep_file(tmp_path, GRID)
    specs = load_sweep(path).runs  # debug preset: 120 env steps each
    table = Table(specs, stream=io.StringIO())
    a, b = specs[0].name, specs[1].name
    assert table.eta(a) == "-"  # queued
    table.update(a, {"state": "running", "env_steps": 0}, now=1000.0)
    table.update(a, {"state": "running", "env_steps": 0}, now=1030.0)  # no new steps: no rate yet
    assert table.eta(a) == "-"
    table.update(a, {"state": "running", "env_steps": 30}, now=1060.0)  # 30 steps in the 60 s since first seen
    assert table.eta(a) == "3m"  # 90 steps left at 0.5 steps/s
    table.update(a, {"state": "running", "env_steps": 30}, now=1090.0)  # a stale report changes nothing
    assert table.eta(a) == "3m"
    table.update(b, {"state": "running", "env_steps": 20}, now=0.0)  # resumed at 20: the rate counts from there
    table.update(b, {"state": "running", "env_steps": 21}, now=3600.0)
    assert table.eta(b) == "99h00m"
    table.update(a, {"state": "done"})
    assert table.eta(a) == "-" and " eta " in table.render().splitlines()[0]
    assert table.render().splitlines()[2].split()[-1] == "99h00m"  # b's row ends with its time left


def test_the_retraining_sweep_names_every_run_of_the_study_set():
    """sweeps/retrain.toml (issue 42): the set every claim reads, on the cpu preset at 100k env steps, each final
    policy evaluated over 10 episodes, the competent preset's confirmation (TPC and Dreamer, 3 seeds) first."""
    from tpc_core.sweep_file import load_sweep

    sweep = load_sweep(Path(__file__).resolve().parent.parent / "sweeps" / "retrain.toml")
    got = sorted((r.config.method, r.config.env.task, r.config.env.background,
                  float(r.config.objective.scales.get("reward", 1.0)), r.config.train.seed) for r in sweep.runs)
    want = []
    for method, seeds in (("tpc", 3), ("dreamer", 3), ("spc", 1)):
        want += [(method, "cartpole_swingup", "none", 1.0, s) for s in range(seeds)]
    for method, scale, seeds in (("tpc", 1000.0, 3), ("dreamer", 1000.0, 3), ("dreamer", 1.0, 3), ("spc", 1000.0, 1)):
        want += [(method, "cartpole_swingup", "video", scale, s) for s in range(seeds)]
    for method, seeds in (("tpc", 3), ("dreamer", 3), ("spc", 1), ("tpc_separate_reward", 1)):
        want += [(method, "cartpole_swingup", "random", 1.0, s) for s in range(seeds)]
    want += [(m, "cheetah_run", "video", 100.0, 0) for m in ("tpc", "dreamer")]
    assert got == sorted(want)
    assert all(r.config.preset == "cpu" and r.config.train.steps == 100_000 for r in sweep.runs)
    assert sweep.evaluate == 10 and len({r.name for r in sweep.runs}) == len(sweep.runs)
    first = [(r.config.method, r.config.env.background) for r in sweep.runs[:6]]
    assert first == [("tpc", "none"), ("dreamer", "none")] * 3


def test_the_confirmation_runs_are_the_retraining_sweeps_own():
    """sweeps/competent_confirm.toml shares its folders with sweeps/retrain.toml: every run named in both trains
    the same config (what resuming a run folder checks), so that a run finished by one counts in the other."""
    from tpc_core.sweep_file import load_sweep

    sweeps = Path(__file__).resolve().parent.parent / "sweeps"
    confirm, retrain = load_sweep(sweeps / "competent_confirm.toml"), load_sweep(sweeps / "retrain.toml")
    assert (confirm.runs_dir, confirm.export_dir) == (retrain.runs_dir, retrain.export_dir)
    theirs = {r.name: r for r in retrain.runs}
    shared = [r for r in confirm.runs if r.name in theirs]
    assert len(shared) == 7 and [r.name for r in confirm.runs if r.name not in theirs] == ["tpc_cheetah_none_s0"]
    for run in shared:
        assert run.config == theirs[run.name].config and run.out == theirs[run.name].out, run.name


def test_the_second_screen_stage_shares_its_baseline_with_the_first():
    """sweeps/competent_screen_v2.toml screens on the preset of the first kept change (cpu_v1 with two-hot heads)
    against the first stage's twohot_* runs: the same folders and, value for value, the same settings, so those
    runs resume or count in either file; its candidates differ from that baseline in their own changes only."""
    from tpc_core.cli_config import flatten
    from tpc_core.config import setting, to_dict
    from tpc_core.sweep_file import load_sweep

    sweeps = Path(__file__).resolve().parent.parent / "sweeps"
    first, second = load_sweep(sweeps / "competent_screen.toml"), load_sweep(sweeps / "competent_screen_v2.toml")
    assert (first.runs_dir, first.export_dir) == (second.runs_dir, second.export_dir)
    theirs = {r.name: r for r in first.runs}
    base = {r.name: r for r in second.runs if r.name.startswith("twohot_")}
    assert sorted(base) == sorted(f"twohot_{m}_s{s}" for m in ("tpc", "dreamer") for s in (0, 1))
    for name, run in base.items():
        assert theirs[name].config.preset == run.config.preset == "cpu_v1"
        assert run.config.model.reward_head == run.config.model.value_head == "twohot"
        assert setting(to_dict(run.config)) == setting(to_dict(theirs[name].config)) and run.out == theirs[name].out
    assert not set(theirs) & (set(r.name for r in second.runs) - set(base))  # no candidate run in both files
    for run in second.runs:
        if run.name in base:
            continue
        ref = base[f"twohot_{run.config.method}_s{run.config.train.seed}"].config
        a, b = flatten(setting(to_dict(run.config))), flatten(setting(to_dict(ref)))
        changed = {k for k in a if a[k] != b[k]}
        assert changed and changed <= {"train.batch", "train.seq_len", "train.updates_per_episode",
                                       "train.pretrain_updates", "behavior.start_states"}, run.name
