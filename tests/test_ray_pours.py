"""Evaluation pours on a Ray cluster (``--backend ray``, ``envs/ray_pours.py``).

One cluster for the whole file: two raylets on this host (``ray start --head`` and ``ray start
--address``, one CPU each: two "nodes", two workers), in a temporary folder of its own, so that
it is found and stopped by its own processes without touching any other Ray. Checked against
MuJoCo C on this process's threads (``backend="cpu"``): the same pours state for state, a
worker killed mid-batch costs a retry and not the batch, a run started with ``cpu`` resumes
on Ray to equal results, and a cluster lost mid-run stops the run with one line and
``--resume`` continues it.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from bpromp_jax import experiment, progress  # noqa: E402
from envs import datasets  # noqa: E402
from envs.pouring import PouringEnv  # noqa: E402
from envs.ray_pours import ClusterLost  # noqa: E402
from envs.task import PouringTaskOptions  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes_of(folder: str) -> list[int]:
    """Pids of the processes whose command line names ``folder`` (the cluster's own)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if folder.encode() in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _pouring_workers(folder: str) -> list[int]:
    """Pids of the cluster's workers that are pouring a chunk now (their raylet's children)."""
    own = set(_processes_of(folder))
    busy = []
    for pid in _processes_of("ray::_pour_chunk"):
        try:
            parent = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if parent in own:
            busy.append(pid)
    return busy


def _kill_cluster(folder: str) -> None:
    for pid in _processes_of(folder):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.fixture(scope="module")
def cluster():
    """The address of a 2-raylet cluster on this host (1 CPU each)."""
    folder = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths
    port = _free_port()
    # Ray's token authentication, with this cluster's own token (never the user's ~/.ray)
    token = Path(folder) / "auth_token"
    token.write_text(secrets.token_hex(32))
    settings = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token)}
    # a driver whose cluster is gone gives up after 5 s instead of Ray's 60 s
    settings["RAY_gcs_rpc_server_reconnect_timeout_s"] = "5"
    saved = {k: os.environ.get(k) for k in settings}
    os.environ.update(settings)  # this process and the run's watchdog child join with it
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    head = [RAY, "start", "--head", f"--port={port}", "--num-cpus=1", f"--temp-dir={folder}"]
    head += ["--include-dashboard=false", "--disable-usage-stats"]
    subprocess.run(head, check=True, capture_output=True, env=env, timeout=120)
    address = f"127.0.0.1:{port}"
    join = [RAY, "start", f"--address={address}", "--num-cpus=1"]
    subprocess.run(join, check=True, capture_output=True, env=env, timeout=120)
    try:
        yield address, folder
    finally:
        if ray.is_initialized():
            ray.shutdown()
        _kill_cluster(folder)
        shutil.rmtree(folder, ignore_errors=True)
        for k, v in saved.items():
            os.environ.pop(k) if v is None else os.environ.update({k: v})


def _database_pours(n: int, start: int = 40):
    db = np.load(datasets.path_for("1d", None))
    return db["contexts"][start : start + n], db["trajectories"][start : start + n]


def test_ray_pours_equal_cpu_pours_and_survive_a_killed_worker(cluster):
    address, folder = cluster
    ray.init(address=address, include_dashboard=False, log_to_driver=False)
    alive = [n for n in ray.nodes() if n["Alive"]]
    assert len(alive) == 2 and ray.cluster_resources()["CPU"] == 2  # two raylets, two workers
    cpu = PouringEnv("1d", "cpu", physics="faster")
    on_ray = PouringEnv("1d", "ray", physics="faster", ray_address=address, ray_chunk=1)
    c, tr = _database_pours(4)
    expected = cpu.rollout(c, tr, record_every=60)
    reported = []
    with progress.reporting(reported.append):
        got = on_ray.rollout(c, tr, record_every=60)
    np.testing.assert_array_equal(got.qpos, expected.qpos)  # state for state
    np.testing.assert_array_equal(got.in_mug, expected.in_mug)
    np.testing.assert_array_equal(got.spilled, expected.spilled)
    assert reported == [1, 1, 1, 1]  # one report per chunk that came back
    # both nodes took chunks: a task pinned to each node runs there
    nodes = {n["NodeID"] for n in alive}
    probe = ray.remote(num_cpus=1)(lambda: ray.get_runtime_context().get_node_id())
    ran = {ray.get(probe.options(scheduling_strategy=_on(n)).remote()) for n in nodes}
    assert ran == nodes

    # a worker killed while it pours: its chunk is retried, the batch comes back whole
    c, tr = _database_pours(4, start=60)  # one chunk per pour: two on each worker
    expected = cpu.rollout(c, tr)
    result = {}
    thread = threading.Thread(target=lambda: result.update(r=on_ray.rollout(c, tr)))
    thread.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline:
        busy = _pouring_workers(folder)
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            killed = busy[0]
        time.sleep(0.2)
    thread.join(timeout=300)
    assert killed is not None, "no worker was seen pouring"
    np.testing.assert_array_equal(result["r"].in_mug, expected.in_mug)

    # the demonstrator on the cluster: its batch on one worker, the demonstrations of cpu
    from envs.demonstrator import demonstrate

    lo, hi = cpu.context_bounds.T
    asked = lo + (hi - lo) * np.array([[0.35], [0.8]])
    local, remote = (demonstrate(e, asked, seed=3) for e in (cpu, on_ray))
    np.testing.assert_array_equal(remote.trajectories, local.trajectories)
    np.testing.assert_array_equal(remote.in_mug, local.in_mug)
    ray.shutdown()


def _on(node_id):
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    return NodeAffinitySchedulingStrategy(node_id, soft=False)


#: the smallest pouring run: one repetition, 2 test contexts, 1 demonstration of the
#: demonstrator at each, Random at 2 and 3 demonstrations
RUN = experiment.ExperimentConfig(
    strategies=("random",),
    n_repetitions=1,
    n_initial=2,
    n_iterations=1,
    predictions=("mixture_mean",),
    eval_at=(2, 3),
)


def _options(out: Path, **kw) -> PouringTaskOptions:
    return PouringTaskOptions(
        task="1d",
        n_repetitions=1,
        physics="faster",
        test_contexts=2,
        reference_demos=1,
        reference_path=str(out / "reference.npz"),
        **kw,
    )


def test_a_run_resumes_on_ray_to_equal_results_and_a_lost_cluster_stops_it(cluster, tmp_path):
    """A run poured with cpu up to its first checkpoint ends on Ray with the results of an
    all-cpu run: the same run, its cluster lost mid-evaluation (in its watchdog's child),
    stopped in one line at that checkpoint and resumed on cpu."""
    address, folder = cluster
    first = tmp_path / "cpu"
    experiment.run(RUN, _options(first), first, progress=False, stop_after=1)
    resumed, lost = tmp_path / "resumed", tmp_path / "lost"
    shutil.copytree(first, resumed)
    shutil.copytree(first, lost)
    on_ray = _options(resumed, backend="ray", ray_address=address)
    experiment.run(RUN, on_ray, resumed, resume=True, progress=False)
    ray.shutdown()  # this process leaves the cluster before it is lost below

    # the cluster lost while the run pours on it (in its watchdog's child process)
    errors = []

    def pour():
        try:
            experiment.run(
                RUN,
                _options(lost, backend="ray", ray_address=address),
                lost,
                resume=True,
                progress=False,
                stall_timeout=120,
            )
        except Exception as e:
            errors.append(e)

    thread = threading.Thread(target=pour)
    thread.start()
    deadline = time.monotonic() + 240
    while not _pouring_workers(folder) and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _pouring_workers(folder), ("the run never poured on the cluster", errors)
    _kill_cluster(folder)
    thread.join(timeout=600)
    lost_types = (experiment.RunProcessEnded, ClusterLost)
    assert len(errors) == 1 and isinstance(errors[0], lost_types), errors
    assert "--resume" in str(errors[0]) and "\n" not in str(errors[0])
    assert int(np.load(lost / "checkpoint.npz")["completed"]) == 1  # the one before it stands
    experiment.run(RUN, _options(lost), lost, resume=True, progress=False)  # on cpu
    all_cpu = experiment.load_results(lost / experiment.RESULTS)
    ended_on_ray = experiment.load_results(resumed / experiment.RESULTS)
    assert np.isfinite(all_cpu["cost"]).all()
    np.testing.assert_array_equal(ended_on_ray["cost"], all_cpu["cost"])
    np.testing.assert_array_equal(ended_on_ray["next_context"], all_cpu["next_context"])


def test_cpu_pours_report_their_chunks_with_the_same_numbers():
    """While a progress sink listens, MuJoCo C pours in chunks of PROGRESS_CHUNK per thread
    and reports each; the pours are those of one batch."""
    env = PouringEnv("1d", "cpu", physics="faster", nthread=1)
    c, tr = _database_pours(6)
    whole = env.rollout(c, tr)
    reported = []
    with progress.reporting(reported.append):
        chunked = env.rollout(c, tr)
    assert reported == [4, 2]
    np.testing.assert_array_equal(chunked.in_mug, whole.in_mug)
    np.testing.assert_array_equal(chunked.in_pitcher, whole.in_pitcher)


def test_without_ray_the_backend_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    with pytest.raises(RuntimeError, match=r'pip install -e "\.\[ray\]"'):
        PouringEnv("1d", "ray")
    with pytest.raises(ValueError, match=r"backend 'ray'.*pip install"):
        PouringTaskOptions(task="1d", backend="ray").check()
    with pytest.raises(ValueError, match="ray_address needs backend 'ray'"):
        PouringTaskOptions(task="1d", ray_address="auto").check()


def test_a_cluster_that_cannot_be_joined_stops_the_task_before_any_pour():
    """The pouring task joins its cluster when it is built, and an address nobody answers at
    is refused in one line before Ray is asked to join it (Ray's join waits for it without end,
    or ends the process): a run stops before the demonstrator's first pour."""
    from envs.task import pouring_task

    if ray.is_initialized():
        ray.shutdown()
    with pytest.raises(ClusterLost, match=r"cannot join the Ray cluster at 127\.0\.0\.1:1") as err:
        pouring_task("1d", backend="ray", ray_address="127.0.0.1:1", physics="faster")
    assert "\n" not in str(err.value) and "--resume" in str(err.value)
    assert not ray.is_initialized()
