"""Ray: a real two-node cluster (``ray.cluster_utils.Cluster``: a head and a second node, each its
own GCS / raylet processes, one CPU each) reached by address -- the dataset of datasets/ci.toml
is byte-identical to the in-process one, rendered in Ray worker processes; a worker SIGKILLed
mid-task is retried; a killed driver resumes; ``deglare score`` gives the in-process results --
and unreachable addresses fail with one line within a bounded time (no cluster needed)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import generate_and_kill_after_first_frame

from simgen.cli import main
from simgen.dataset.generate import generate
from simgen.dataset.parallel import FAULT_ENV, RayUnavailable

REPO = Path(__file__).resolve().parent.parent
CI = REPO / "datasets" / "ci.toml"


@pytest.fixture(scope="module")
def cluster():
    """A head node and a second node (one CPU each), as separate processes; stopped after."""
    import ray
    from ray.cluster_utils import Cluster

    # the nodes' worker processes import this tree (in CI the package is installed anyway)
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    try:
        yield c
    finally:
        ray.shutdown()
        c.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------------------------
# unreachable addresses (no cluster)


def test_closed_port_errors_at_once_and_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RayUnavailable, match="unreachable.*--fallback-local"):
        generate(CI, out, address=f"127.0.0.1:{_free_port()}", connect_timeout_s=5,
                 progress=False)
    assert not out.exists()  # nothing half-made: a plain re-run works


def test_silent_address_gives_one_line_error_within_the_timeout(tmp_path):
    """A port that accepts TCP connections but never answers (no GCS behind it): the CLI gives
    up after --connect-timeout with one ``error:`` line and exit status 2."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        addr = f"127.0.0.1:{srv.getsockname()[1]}"
        proc = subprocess.run(
            [sys.executable, "-m", "simgen.cli", "generate", str(CI), "--out",
             str(tmp_path / "out"), "--address", addr, "--connect-timeout", "3",
             "--no-progress"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and addr in errors[0] and "3 s" in errors[0], proc.stderr


def test_fallback_local_only_when_asked(ci, tmp_path, capsys):
    addr = f"127.0.0.1:{_free_port()}"
    assert main(["generate", str(CI), "--out", str(tmp_path / "a"), "--address", addr,
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: Ray cluster at ") and addr in err[0]
    res = generate(CI, tmp_path / "b", address=addr, fallback_local=True, progress=False)
    assert res.executor == "in-process"
    assert "warning:" in capsys.readouterr().err
    assert (tmp_path / "b" / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()


# --------------------------------------------------------------------------------------------
# on the cluster


@pytest.mark.slow
def test_cluster_run_is_byte_identical_and_runs_in_ray_workers(ci, cluster, tmp_path):
    out = tmp_path / "cluster"
    res = generate(CI, out, address=cluster.address, progress=False)
    assert res.executor == "ray" and res.address == cluster.address
    assert res.worker_pids and os.getpid() not in res.worker_pids, res.worker_pids
    assert set(res.nodes) <= {n["NodeID"] for n in _nodes(cluster)}
    assert main(["verify", str(out)]) == 0
    assert (out / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()
    assert not list(out.glob(".simgen-ray-probe-*"))  # the storage probe is gone


def _nodes(cluster):
    import ray

    ray.init(address=cluster.address, log_to_driver=False, configure_logging=False)
    try:
        return [n for n in ray.nodes() if n["Alive"]]
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_worker_killed_mid_task_is_retried(ci, cluster, tmp_path, monkeypatch):
    """The first frame task SIGKILLs its own worker process right after writing its first
    capture files (``SIMGEN_RAY_FAULT``); Ray re-runs the task and the dataset completes,
    verifies and equals the in-process one."""
    marker = tmp_path / "killed.pid"
    monkeypatch.setenv(FAULT_ENV, f"kill-once:{marker}")
    out = tmp_path / "out"
    res = generate(CI, out, address=cluster.address, progress=False)
    killed = int(marker.read_text())
    assert killed != os.getpid() and killed not in res.worker_pids
    assert res.executor == "ray" and res.rendered == res.frames
    assert main(["verify", str(out)]) == 0
    assert (out / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()


@pytest.mark.slow
def test_killed_driver_resumes_on_the_cluster(ci, cluster, tmp_path, capsys):
    out = tmp_path / "killed"
    env = dict(os.environ, RAY_ADDRESS=cluster.address)  # the address from the environment
    generate_and_kill_after_first_frame(CI, out, env)
    assert not (out / "manifest.json").exists()
    time.sleep(1.0)  # Ray ends the dead driver's tasks
    capsys.readouterr()
    assert main(["generate", str(CI), "--out", str(out), "--resume", "--address",
                 cluster.address, "--no-progress", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["executor"] == "ray" and summary["resumed"] >= 1, summary
    assert main(["verify", str(out)]) == 0
    assert (out / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()


def _without_timings(path: Path) -> str:
    """results.json with its wall-clock fields (``time_ms``, ``timing_ms``) blanked, re-dumped."""
    def norm(o):
        if isinstance(o, dict):
            return {k: (None if k in ("time_ms", "timing_ms") else norm(v)) for k, v in o.items()}
        if isinstance(o, list):
            return [norm(v) for v in o]
        return o

    return json.dumps(norm(json.loads(path.read_text())), sort_keys=False)


@pytest.mark.slow
def test_score_on_the_cluster_equals_in_process(ci, cluster, tmp_path):
    from deglare.parallel import RayScorer
    from deglare.report import write_report
    from deglare.scoring import score_dataset

    kw = dict(methods=["wiener"], cameras=["ids_ui3860cp"], exposures={0, 4})
    local = score_dataset(ci, **kw)
    ray_ex = RayScorer(address=cluster.address, dataset={
        "root": str(ci), "cameras": kw["cameras"], "tfs": None, "exposures": kw["exposures"]})
    remote = score_dataset(ci, **kw, executor=ray_ex)
    assert ray_ex.executor == "ray" and ray_ex.pids and os.getpid() not in ray_ex.pids
    assert len(remote.rows) == len(local.rows) > 0
    a = write_report(local, tmp_path / "local", figures=False)["json"]
    b = write_report(remote, tmp_path / "ray", figures=False)["json"]
    assert _without_timings(a) == _without_timings(b)
    # wall-clock times live in timing.json: results.json itself is the same byte for byte
    assert Path(a).read_bytes() == Path(b).read_bytes()
    shutil.rmtree(tmp_path / "local")


def test_storage_probe_names_the_node_that_cannot_see_out(tmp_path):
    """check_shared_storage with a stand-in for the ``ray`` module whose second node mounts
    something else at the path of --out: the run stops up front, naming that node."""
    from simgen.dataset import parallel
    from simgen.errors import InputError

    elsewhere = tmp_path / "node2-view"
    elsewhere.mkdir()

    class Task:
        def __init__(self, fn, node=None):
            self.fn, self.node = fn, node

        def options(self, scheduling_strategy):
            return Task(self.fn, scheduling_strategy.node_id)

        def remote(self, path):
            if self.node == "bb" * 28:  # node b sees another directory at that path
                path = str(elsewhere / Path(path).name)
            return self.fn(path)

    class FakeRay:
        import ray.exceptions as exceptions

        @staticmethod
        def nodes():
            return [{"NodeID": n * 56, "Alive": True, "Resources": {"CPU": 1.0},
                     "NodeManagerAddress": f"10.0.0.{i}"} for i, n in enumerate("ab", 1)]

        @staticmethod
        def remote(**kwargs):
            return lambda fn: Task(fn)

        @staticmethod
        def get(values, timeout=None):
            return values

    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match=r"not visible at the same path from Ray node 10\.0\.0\.2"
                                         r".*cannot read the probe file"):
        parallel.check_shared_storage(FakeRay, out)
    assert not list(out.iterdir())  # the probe file is removed
    assert parallel.check_shared_storage(
        type("OneNode", (FakeRay,), {"nodes": staticmethod(lambda: FakeRay.nodes()[:1])}),
        out) == 1
