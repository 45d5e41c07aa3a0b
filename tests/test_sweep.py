"""Sweeps: local pool vs Dask, kill and resume, failures recorded, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from twin.sweep import SweepError, expand, load_sweep, rebuild_results, run_sweep

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def sweep_file(tmp_path, name="s", axes="", extra="", duration=15.0):
    text = f'''name = "{name}"
base = "{ROOT / 'scenarios' / 'cars-straight-entrance.toml'}"
methods = ["ghost_removal", "mmtunnel"]
{extra}
[[axis]]
key = "radar.placement"
values = ["entrance", "exit"]
[[axis]]
key = "seed"
values = [1, 2]
[[axis]]
key = "duration_s"
values = [{duration}]
{axes}
'''
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


@pytest.fixture(autouse=True)
def _plugins_on_path(monkeypatch):
    # spawned workers import the test plugins
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))


def _metrics(df):
    cols = [c for c in df.columns if c.split(".")[0] in ("f1", "precision", "recall", "mota",
                                                         "idf1", "occluded_recall")]
    return df.sort_values("id").reset_index(drop=True)[["id", *cols]]


def test_local_pool_and_dask_give_identical_results(tmp_path):
    spec = load_sweep(sweep_file(tmp_path))
    lines = {"local": [], "dask": []}
    local = run_sweep(spec, tmp_path / "local", workers=2, log=lines["local"].append)
    dask = run_sweep(spec, tmp_path / "dask", workers=2, dask_local=True,
                     log=lines["dask"].append)
    assert len(local) == 4 and (local["status"] == "ok").all()
    # the Dask dashboard's link is printed; every run line but the last
    # has the ETA
    link = next(ln for ln in lines["dask"] if ln.startswith("Dask dashboard: "))
    url = link.split(": ", 1)[1]
    assert url.startswith("http://127.0.0.1:") and url.endswith("/status")
    for out in lines.values():
        runs = [ln for ln in out if ln.startswith("[")]
        assert len(runs) == 4 and all(", ETA " in ln for ln in runs[:-1])
        assert ", ETA" not in runs[-1] and runs[-1].startswith("[4/4]")
    pd.testing.assert_frame_equal(_metrics(local), _metrics(dask))
    assert local["f1.mmtunnel"].notna().all()


def test_killed_sweep_resumes_and_runs_everything_once(tmp_path):
    path = sweep_file(tmp_path, name="kill", duration=40.0)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "sweep", str(path), "--out",
                             str(out), "--workers", "1", "--quiet"], cwd=ROOT,
                            start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("runs/*/result.json")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)          # Ctrl-C / a lost machine, mid-sweep
    proc.wait(timeout=30)
    done_before = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    assert 1 <= len(done_before) < 4
    df = run_sweep(load_sweep(path), out, workers=1, log=lambda *_: None)
    assert len(df) == 4 and df["id"].is_unique and (df["status"] == "ok").all()
    # the runs finished before the kill were not run again
    after = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    assert all(after[k] == v for k, v in done_before.items())
    assert not list(out.glob("runs/*/.*.tmp"))


def test_a_failing_run_is_recorded_and_the_others_finish(tmp_path):
    path = sweep_file(tmp_path, name="fail", axes='''[[axis]]
key = "detector.plugins"
values = [[], ["plugins:CrashingDetector"]]''')
    df = run_sweep(load_sweep(path), tmp_path / "out", workers=2, log=lambda *_: None)
    assert len(df) == 8
    failed = df[df["status"] == "failed"]
    assert len(failed) == 4 and (df["status"] == "ok").sum() == 4
    assert failed["error"].str.contains("RuntimeError: firmware fault").all()
    # rebuilding on demand gives the same table
    pd.testing.assert_frame_equal(rebuild_results(tmp_path / "out"), df)


@pytest.mark.parametrize("axes, match", [
    ('[[axis]]\nkey = "radar.placment"\nvalues = ["exit"]', r"unknown key 'placment' \(did you mean 'placement'"),
    ('[[axis]]\nkey = "radar.height_m"\nvalues = []', r"axis\[3\] \(radar.height_m\) is empty"),
    ('[[axis]]\nkey = "traffic.flow[3].per_hour"\nvalues = [100]', r"'flow' has no entry \[3\]"),
])
def test_bad_axes_are_named(tmp_path, axes, match):
    with pytest.raises(SweepError, match=match):
        expand(load_sweep(sweep_file(tmp_path, axes=axes)))


def test_unanswering_scheduler_fails_fast(tmp_path, monkeypatch):
    # fast = the client gives up after a bounded connect timeout (the time it takes
    # is measured in benchmarks/bench_fail_fast.py, not asserted here)
    import dask.distributed
    from dask.utils import parse_timedelta

    real, asked = dask.distributed.Client, []

    def client(*args, **kw):
        asked.append(kw.get("timeout"))
        return real(*args, **kw)
    monkeypatch.setattr(dask.distributed, "Client", client)
    spec = load_sweep(sweep_file(tmp_path))
    with pytest.raises(SweepError, match=r"scheduler tcp://127\.0\.0\.1:9 does not answer"):
        run_sweep(spec, tmp_path / "out", scheduler="tcp://127.0.0.1:9", log=lambda *_: None)
    assert len(asked) == 1 and asked[0] is not None and parse_timedelta(asked[0]) <= 10
    assert not (tmp_path / "out" / "results.parquet").exists()


def test_incompatible_results_folder_is_refused_and_kept(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"format_version": 0}))
    (out / "results.parquet").write_bytes(b"old results")
    with pytest.raises(SweepError, match=r"incompatible tunnel-twin sweep"):
        run_sweep(load_sweep(sweep_file(tmp_path)), out, log=lambda *_: None)
    assert (out / "results.parquet").read_bytes() == b"old results"
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(SweepError, match=r"not a sweep folder"):
        run_sweep(load_sweep(sweep_file(tmp_path)), other, log=lambda *_: None)


def test_report_has_cis_and_plain_differences(tmp_path):
    from twin.report import make_report

    spec = load_sweep(sweep_file(tmp_path))
    run_sweep(spec, tmp_path / "out", workers=2, log=lambda *_: None)
    md = make_report(tmp_path / "out").read_text()
    assert "## f1" in md and "±95%" in md and "seed spread" in md
    assert (tmp_path / "out" / "report" / "f1.png").stat().st_size > 5000
