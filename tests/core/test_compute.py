"""The compute backends: a stage on a Dask cluster writes byte-identical outputs to the local run.

The cluster is a `distributed.LocalCluster` of two worker processes on 127.0.0.1 that the test
starts and stops; the stages connect to it by address (``compute.scheduler_address``), as they
would to a lab's cluster, so every trial runs in a worker process the stage did not start.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml
from joblib import Parallel, delayed

from pipeline.core.compute import parallel_backend
from pipeline.core.errors import ComputeBackendError
from pipeline.core.params import ComputeParams
from pipeline.ingest import stage as ingest
from pipeline.simulate import stage as simulate
from tests.helpers.params import small_scene
from tests.helpers.repo import ROOT

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.xdist_group("dask")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as c:
        yield c


def _write_params(root: Path, compute: dict) -> None:
    params = small_scene(yaml.safe_load((ROOT / "params.yaml").read_text()))
    params["protocol"]["positions_per_task"] = 1
    params["protocol"]["repetitions"] = 1  # 3 trials, one per NESM log format
    params["sim"]["n_jobs"] = 2
    params["ingest"]["n_jobs"] = 2
    params["rerun"]["enabled"] = False
    params["compute"].update(compute)
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def _run_stages(root: Path) -> None:
    cwd = Path.cwd()
    os.chdir(root)
    try:
        for stage in (simulate, ingest):
            assert stage.main(["--params", "params.yaml"]) == 0
    finally:
        os.chdir(cwd)


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _metrics(path: Path) -> dict:
    metrics = json.loads(path.read_text())
    metrics.pop("wall_s", None)  # the only figure that depends on the machine
    return metrics


def _task_prefixes(dask_scheduler) -> list[str]:
    return list(dask_scheduler.task_prefixes)


def _pipeline_file() -> str:
    import pipeline

    return pipeline.__file__


def test_simulate_and_ingest_on_a_dask_cluster_match_the_local_run(tmp_path, cluster) -> None:
    client = distributed.Client(cluster)
    try:
        # The workers import this project's code, not another checkout's.
        assert set(client.run(_pipeline_file).values()) == {_pipeline_file()}
        assert all(a.startswith("tcp://127.0.0.1:") for a in client.scheduler_info()["workers"])
        local, dask = tmp_path / "local", tmp_path / "dask"
        local.mkdir()
        dask.mkdir()
        _write_params(local, {"backend": "local"})
        _write_params(dask, {"backend": "dask", "scheduler_address": cluster.scheduler_address})
        _run_stages(local)
        _run_stages(dask)
        # The trials ran on the cluster's workers (the stages' tasks reached its scheduler).
        prefixes = client.run_on_scheduler(_task_prefixes)
        assert any("_run_trial" in p for p in prefixes), prefixes
        assert any("process_trial" in p for p in prefixes), prefixes
    finally:
        client.close()
    a, b = _tree(local / "data"), _tree(dask / "data")
    assert len(a) > 15 and any(k.startswith("sim/nesm/") for k in a)
    assert any(k.startswith("interim/data/") for k in a)
    assert sorted(a) == sorted(b)
    different = [k for k in a if a[k] != b[k]]
    assert not different, f"files differ between the local and the Dask run: {different[:10]}"
    for name in ("simulate.json", "ingest.json", "ingest_quarantine.json"):
        assert _metrics(local / "reports" / name) == _metrics(dask / "reports" / name)


def _square(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def test_a_local_cluster_started_by_the_stage_binds_loopback_and_stops() -> None:
    compute = ComputeParams(backend="dask", n_workers=2)
    with parallel_backend(compute, n_jobs=1) as engine:
        assert "LocalCluster on 127.0.0.1" in engine and "2 worker(s)" in engine
        client = distributed.get_client()
        assert all(a.startswith("tcp://127.0.0.1:") for a in client.scheduler_info()["workers"])
        out = list(Parallel(return_as="generator")(delayed(_square)(i) for i in range(12)))
    assert [v for v, _ in out] == [i * i for i in range(12)]
    assert os.getpid() not in {pid for _, pid in out}  # ran in the workers
    assert client.status == "closed"


def test_local_backend_runs_n_jobs_processes() -> None:
    with parallel_backend(ComputeParams(), n_jobs=1) as engine:
        out = list(Parallel(return_as="generator")(delayed(_square)(i) for i in range(3)))
    assert engine == "local joblib, 1 process(es)"
    assert {pid for _, pid in out} == {os.getpid()}  # n_jobs 1: in this process


def test_an_unreachable_scheduler_is_a_project_error() -> None:
    compute = ComputeParams(backend="dask", scheduler_address="tcp://127.0.0.1:9",
                            connect_timeout_s=1.0)
    with pytest.raises(ComputeBackendError, match="cannot connect"):
        with parallel_backend(compute, n_jobs=1):
            pass


@pytest.mark.parametrize("bad", [{"backend": "local", "scheduler_address": "tcp://h:1"},
                                 {"backend": "dask", "scheduler_address": "h:8786"},
                                 {"backend": "ray"}])
def test_bad_compute_params_are_refused(bad) -> None:
    with pytest.raises(ValueError):
        ComputeParams(**bad)
