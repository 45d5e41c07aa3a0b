"""What-if sweeps: a base scenario plus axes (:mod:`twin.sweep_spec`), run on local
worker processes or on Dask.

Each run is identified by a hash of its fully resolved scenario. A finished run's
metrics land atomically in DIR/runs/<id>/result.json as soon as it finishes (a
failed run in error.json); a restarted sweep skips both and runs only the rest.
DIR/results.parquet (one row per run: every axis value and every metric) is
rebuilt from those files at the end, and by ``rebuild_results`` on demand.

How a run can fail, and what is recorded (never does one run stop the others):

* it raises (anything but KeyboardInterrupt, SystemExit included): error.json holds
  the exception and its traceback;
* its process dies (os._exit, a segfault in libsumo, an out-of-memory SIGKILL): the
  parent knows which run each of its spawned workers holds, reaps the dead one,
  writes that run's error.json (``worker died: SIGKILL`` / ``worker died: exit code
  3``) and starts a fresh worker; on Dask the scheduler's KilledWorker becomes
  ``worker died: ...`` (a LocalCluster gives a run no second worker: allowed-failures
  0, as locally);
* the sweep itself is killed: local run processes die with it (PR_SET_PDEATHSIG),
  Dask's own workers watch their parent; a resume runs each missing run once.

``--retry-failed`` runs the failed runs again. A run writes nothing but its record:
metrics only (no tables), its temporary files (SUMO's route file) in
DIR/runs/<id>/.tmp, removed when the run ends, however it ends.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

import pandas as pd

from .progress import eta
from .scenario import from_dict
from .sweep_spec import (MAX_RUNS, SweepError, describe, expand, is_int, load_sweep,
                         run_id, set_key)

__all__ = ["MAX_RUNS", "MAX_WORKERS", "METRICS", "SweepError", "expand", "load_sweep",
           "rebuild_results", "run_id", "run_one", "run_sweep", "set_key"]

SWEEP_FORMAT_VERSION = 1
METRICS = ("precision", "recall", "f1", "occluded_recall", "occluded_recall_reachable",
           "ghost_in_box", "spatial_lag_m", "mota", "idf1", "frames_per_s")
#: --workers upper bound: every live worker is a process holding a libsumo simulation,
#: a radar and its detectors (about 270 MB each, issue 11), so 256 is already ~70 GB;
#: more belongs on a Dask cluster (--scheduler)
MAX_WORKERS = 256
#: the Dask scheduler addresses accepted: tcp:// or tls://, a host (or [IPv6]) and a port
_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


# -- one run (runs in a worker process) ---------------------------------------------------


#: each sweep run's resolved scenario, in its runs/<id>/ folder
SCENARIO_FILE = "scenario.toml"


def _write_record(d: Path, name: str, record: dict) -> None:
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".{name}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, indent=1, allow_nan=True))
    os.replace(tmp, d / name)


def run_one(run: dict, out_dir: str) -> dict:
    """Run one scenario and write its result (or its error) atomically; returns it.

    Metrics only: nothing but the record and the run's resolved scenario (runs/<id>/
    scenario.toml, the base with the run's axes applied: ``tunnel-twin run`` or
    ``compare`` re-runs it with its tables and plots) is written; the run's temporary
    files go to runs/<id>/.tmp, emptied first (a killed earlier attempt) and removed at
    the end. Every exception but KeyboardInterrupt (the user's Ctrl-C) is recorded:
    SystemExit and GeneratorExit from a plugin are a failed run, not a stopped sweep."""
    import tomli_w

    from .run import run as run_scenario

    d = Path(out_dir) / "runs" / run["id"]
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".{SCENARIO_FILE}.{os.getpid()}.tmp"
    tmp.write_text(tomli_w.dumps(run["scenario"]))
    os.replace(tmp, d / SCENARIO_FILE)
    scratch = d / ".tmp"
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir()
    old_tempdir, tempfile.tempdir = tempfile.tempdir, str(scratch)
    t0 = time.perf_counter()
    try:
        scn = from_dict(run["scenario"], source=f"run {run['id']}")
        summary = run_scenario(scn)
        record = {"id": run["id"], "status": "ok", "axes": run["axes"],
                  "seconds": time.perf_counter() - t0, "frames": summary["frames"],
                  "vehicle_frames_in_region": summary["truth_vehicle_frames_in_region"],
                  "methods": {m: {k: v.get(k) for k in METRICS + ("by_range", "by_count")}
                              for m, v in summary["methods"].items()}}
        name = "result.json"
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # recorded, never stops the sweep
        record = {"id": run["id"], "status": "failed", "axes": run["axes"],
                  "seconds": time.perf_counter() - t0,
                  "error": describe(exc), "traceback": traceback.format_exc()}
        name = "error.json"
    finally:
        tempfile.tempdir = old_tempdir
        shutil.rmtree(scratch, ignore_errors=True)
    _write_record(d, name, record)
    return record


def _die_with_parent(parent: int) -> None:
    """Make this process die when the sweep's process ``parent`` dies, even by SIGKILL.

    Linux: prctl(PR_SET_PDEATHSIG, SIGKILL): the kernel kills us at once, also while
    we are deep in libsumo's C code (a polling thread would wait for the GIL). Then
    getppid() is checked once: the parent may have died before the prctl. (The signal
    comes when the parent *thread* that started us ends: run_sweep's, which outlives
    its workers.) Elsewhere a daemon thread polls getppid() every second."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0:   # 1 = PR_SET_PDEATHSIG
                if os.getppid() != parent:
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="die-with-parent").start()


def _worker(conn, out_dir: str, parent: int) -> None:
    """A local worker process (spawned): bound to the parent, Ctrl-C left to the parent
    (which stops every worker). Runs what the parent sends, one at a time, saying
    ("start", id) before and ("done", id) after each; None or a closed pipe ends it."""
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            run = conn.recv()
        except (EOFError, OSError):
            return
        if run is None:
            return
        conn.send(("start", run["id"]))
        run_one(run, out_dir)
        conn.send(("done", run["id"]))


def _death(code: int | None) -> str:
    """'worker died: SIGKILL' / 'worker died: exit code 3' from a process's exit code."""
    if code is not None and code < 0:
        try:
            return f"worker died: {signal.Signals(-code).name}"
        except ValueError:
            return f"worker died: signal {-code}"
    if code == 0:
        return "worker died: exit code 0 without writing the run's result"
    return f"worker died: exit code {code}"


def _record_death(run: dict, out: Path, cause: str, seconds: float, **extra) -> dict:
    d = out / "runs" / run["id"]
    shutil.rmtree(d / ".tmp", ignore_errors=True)
    record = {"id": run["id"], "status": "failed", "axes": run["axes"], "seconds": seconds,
              "error": cause, "traceback": None, **extra}
    _write_record(d, "error.json", record)
    return record


def _start_attempt(out: Path, run: dict) -> None:
    """Forget a failed earlier attempt (``--retry-failed``): a record in the run's folder
    after the attempt is then the attempt's own."""
    d = out / "runs" / run["id"]
    (d / "error.json").unlink(missing_ok=True)
    shutil.rmtree(d / ".tmp", ignore_errors=True)


def _read_record(out: Path, run: dict) -> dict | None:
    d = out / "runs" / run["id"]
    for name in ("result.json", "error.json"):
        if (d / name).exists():
            return json.loads((d / name).read_text())
    return None


# -- the sweep --------------------------------------------------------------------------


def _check_dir(out: Path, spec: dict) -> None:
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out} is a file; give a folder (new, or an earlier sweep's)")
    meta = out / "sweep.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise SweepError(f"{out}: sweep.json is not readable; not overwriting it") from None
        if not isinstance(old, dict) or old.get("format_version") != SWEEP_FORMAT_VERSION:
            version = old.get("format_version") if isinstance(old, dict) else None
            raise SweepError(f"{out} was written by an incompatible tunnel-twin sweep (format "
                             f"{version!r}, this one writes "
                             f"{SWEEP_FORMAT_VERSION}); use a new folder")
    elif out.exists() and any(out.iterdir()):
        raise SweepError(f"{out} exists and is not a sweep folder; use a new folder")


def _check_options(workers, scheduler) -> None:
    if not (is_int(workers) and 1 <= workers <= MAX_WORKERS):
        raise SweepError(f"--workers must be an integer in 1..{MAX_WORKERS}, got {workers!r}")
    if scheduler is not None:
        m = _ADDRESS.match(scheduler) if isinstance(scheduler, str) else None
        if m is None or not 1 <= int(m.group(3)) <= 65535:
            raise SweepError(f"--scheduler {scheduler!r} is not a Dask scheduler address "
                             f"tcp://host:port (or tls://host:port)")


def run_sweep(spec: dict, out_dir: str | Path, workers: int = 1, scheduler: str | None = None,
              dask_local: bool = False, retry_failed: bool = False, log=print) -> pd.DataFrame:
    """Run every run of ``spec`` not yet done into ``out_dir``; returns the results
    table. Executors: one spawned process per run, at most ``workers`` at a time
    (default), a Dask LocalCluster (``dask_local``), or the Dask scheduler at
    ``scheduler``. A run that fails (raises, or kills its process) is recorded in its
    error.json and the others go on; the table's ``status`` says which."""
    _check_options(workers, scheduler)
    runs = expand(spec)
    out = Path(out_dir)
    _check_dir(out, spec)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"--out {out} cannot be created: {exc.strerror or exc}") from None
    meta = {"format_version": SWEEP_FORMAT_VERSION, "name": spec.get("name", "sweep"),
            "source": spec.get("_source"), "runs": [{"id": r["id"], "axes": r["axes"]}
                                                    for r in runs]}
    tmp = out / ".sweep.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1, default=str))
    os.replace(tmp, out / "sweep.json")
    todo = []
    for r in runs:
        d = out / "runs" / r["id"]
        if (d / "result.json").exists():
            continue
        if (d / "error.json").exists() and not retry_failed:
            continue
        todo.append(r)
    log(f"{len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to run")
    t0 = time.perf_counter()
    if todo:
        if scheduler or dask_local:
            _run_dask(todo, out, workers, scheduler, log)
        else:
            _run_local(todo, out, workers, log)
    log(f"done in {time.perf_counter() - t0:.1f} s")
    return rebuild_results(out)


def _report(rec: dict, k: int, n: int, log, t0: float) -> None:
    """One line per finished run: the count done, the run, and the ETA of the sweep at
    the mean time per run so far (``t0``: when its first run started)."""
    status = "ok" if rec["status"] == "ok" else f"FAILED ({rec['error']})"
    left = f", ETA {eta(time.perf_counter() - t0, k, n)}" if k < n else ""
    log(f"[{k}/{n}] {rec['id']} {rec['axes']} {status} {rec['seconds']:.1f} s{left}")


class _Slot:
    """One local worker process, its end of the pipe and the run it was given."""

    def __init__(self, ctx, out: Path):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, str(out), os.getpid()),
                                name="tunnel-twin-sweep-worker")
        self.proc.start()
        child.close()
        self.run, self.started, self.ran_any, self.t0 = None, False, False, 0.0

    def give(self, run: dict) -> bool:
        """Send ``run``; False if the worker is gone (then it has no run)."""
        self.run, self.started, self.t0 = run, False, time.perf_counter()
        try:
            self.conn.send(run)
        except OSError:
            self.run = None
            return False
        return True

    def reap(self) -> None:
        self.proc.join()
        self.conn.close()

    def stop(self, kill: bool) -> None:
        if not kill:
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.proc.join(timeout=30)
        if self.proc.exitcode is None:
            self.proc.kill()
        self.reap()


#: a sweep gives up when this many worker processes in a row die before their first run
#: (the program cannot be imported under spawn, say): the runs would be retried forever
STARTUP_DEATHS = 3


def _run_local(todo, out: Path, workers: int, log) -> None:
    """``workers`` spawned worker processes (libsumo allows one simulation per
    process; spawn inherits no libsumo state), each running one run after the other.
    A worker that dies is reaped: its run (if it had started it) gets error.json with
    the exit code or signal, an unstarted one goes back to the queue, and a fresh
    worker takes its place. Runs on the other workers go on untouched."""
    import multiprocessing
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")
    t_start = time.perf_counter()
    pending = list(todo)
    slots: list[_Slot] = []
    done = 0
    startup_deaths = 0

    def feed(slot: _Slot) -> _Slot:
        """Give ``slot`` the next run (a worker found dead is replaced): the slot in use."""
        while pending:
            r = pending.pop(0)
            _start_attempt(out, r)
            if slot.give(r):
                return slot
            pending.insert(0, r)
            slot.reap()
            slots[slots.index(slot)] = slot = _Slot(ctx, out)
        return slot

    def finish(r: dict, rec: dict) -> None:
        nonlocal done
        shutil.rmtree(out / "runs" / r["id"] / ".tmp", ignore_errors=True)
        done += 1
        _report(rec, done, len(todo), log, t_start)

    try:
        slots.extend(_Slot(ctx, out) for _ in range(min(workers, len(todo))))
        for slot in list(slots):
            feed(slot)
        while any(s.run is not None for s in slots):
            busy = [s for s in slots if s.run is not None]
            ready = set(wait([s.conn for s in busy] + [s.proc.sentinel for s in busy]))
            for slot in busy:
                if slot.conn not in ready and slot.proc.sentinel not in ready:
                    continue
                try:
                    while slot.run is not None and slot.conn.poll():
                        kind, _ = slot.conn.recv()
                        if kind == "start":
                            slot.started = slot.ran_any = True
                            startup_deaths = 0
                            continue
                        r, slot.run = slot.run, None      # done: its record is written
                        finish(r, _read_record(out, r) or _record_death(
                            r, out, "worker reported the run done but wrote no record",
                            time.perf_counter() - slot.t0))
                        slot = feed(slot)
                    if slot.proc.is_alive():
                        continue
                except (EOFError, OSError):
                    pass
                slot.reap()                                # the worker died
                r, slot.run = slot.run, None
                if r is not None:
                    rec = _read_record(out, r)             # kept if it died after writing it
                    if rec is None and not slot.started:   # never began: not an attempt
                        pending.insert(0, r)
                        startup_deaths += not slot.ran_any
                        if startup_deaths >= STARTUP_DEATHS:
                            raise SweepError(
                                f"{STARTUP_DEATHS} sweep worker processes died before their "
                                f"first run ({_death(slot.proc.exitcode)}); can the program "
                                f"be imported under spawn (an if __name__ == '__main__': "
                                f"guard)?")
                    else:
                        finish(r, rec or _record_death(r, out, _death(slot.proc.exitcode),
                                                       time.perf_counter() - slot.t0,
                                                       exitcode=slot.proc.exitcode))
                if pending:
                    slots[slots.index(slot)] = new = _Slot(ctx, out)
                    feed(new)
                else:
                    slots.remove(slot)
    finally:                              # Ctrl-C or an error of the parent: stop every run
        for slot in slots:
            slot.stop(kill=slot.run is not None)
            if slot.run is not None:
                shutil.rmtree(out / "runs" / slot.run["id"] / ".tmp", ignore_errors=True)


def _run_dask(todo, out: Path, workers: int, scheduler: str | None, log) -> None:
    """At most one run per worker thread is submitted at a time, so a dying worker
    takes no innocent queued run with it; its run's KilledWorker is recorded as a
    death. A LocalCluster gives no second chance (allowed_failures=0, like the local
    executor: ``--retry-failed`` does); a remote scheduler keeps its own setting."""
    from dask.distributed import Client, KilledWorker, LocalCluster, as_completed

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"Dask scheduler {scheduler} does not answer: {exc}") from None
    else:
        # the dashboard on a free port (distributed serves it with bokeh, a dependency)
        cluster = LocalCluster(n_workers=min(workers, len(todo)), threads_per_worker=1,
                               processes=True, dashboard_address=DASHBOARD_ADDRESS,
                               scheduler_kwargs={"allowed_failures": 0})
        client = Client(cluster)
    link = _dashboard_link(client)
    log(f"Dask dashboard: {link}" if link else
        "Dask dashboard: none (the scheduler serves none; bokeh installed there?)")
    t_start = time.perf_counter()
    try:
        window = max(1, sum(client.nthreads().values()))
        pending = list(todo)
        live: dict = {}
        queue = as_completed()

        def submit():
            r = pending.pop(0)
            _start_attempt(out, r)
            f = client.submit(run_one, r, str(out), key=f"run-{r['id']}", pure=False)
            live[f.key] = (r, time.perf_counter())
            queue.add(f)

        while pending and len(live) < window:
            submit()
        for k, f in enumerate(queue, 1):
            r, t0 = live.pop(f.key)
            try:
                rec = f.result()
            except KilledWorker as exc:
                rec = _record_death(r, out, f"worker died: Dask KilledWorker ({exc})",
                                    time.perf_counter() - t0)
            except Exception as exc:  # e.g. the run could not reach its worker: recorded
                rec = _record_death(r, out, describe(exc), time.perf_counter() - t0)
            _report(rec, k, len(todo), log, t_start)
            if pending:
                submit()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


#: the LocalCluster's dashboard: any free port on this machine (":0"), printed at start
DASHBOARD_ADDRESS = "127.0.0.1:0"


def _dashboard_link(client) -> str | None:
    """The scheduler's dashboard address, or None when it serves none."""
    try:
        info = client.scheduler_info()
        port = info.get("services", {}).get("dashboard")
    except Exception:  # an old or odd scheduler: no link, the sweep goes on
        return None
    return client.dashboard_link if port else None


_RUN_ID = re.compile(r"[0-9a-f]{16}")


def rebuild_results(out_dir: str | Path) -> pd.DataFrame:
    """results.parquet from the per-run files: one row per run, the axis values
    (``axis.<key>``) and every metric (``<metric>.<method>``). Written atomically."""
    out = Path(out_dir)
    if not out.is_dir():
        raise SweepError(f"{out} is not a folder (a sweep's --out folder)")
    if not (out / "sweep.json").is_file():
        raise SweepError(f"{out} is not a sweep folder (no sweep.json)")
    try:
        meta = json.loads((out / "sweep.json").read_text())
        runs = meta["runs"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        raise SweepError(f"{out}: sweep.json is not readable (not a tunnel-twin sweep's)") \
            from None
    rows = []
    for r in runs:
        # ids are run_id()'s 16 hex digits: anything else (a hand-edited sweep.json)
        # would name a folder outside runs/
        if not (isinstance(r, dict) and isinstance(r.get("id"), str)
                and _RUN_ID.fullmatch(r["id"]) and isinstance(r.get("axes"), dict)):
            raise SweepError(f"{out}: sweep.json lists a run that is not a tunnel-twin "
                             f"sweep's ({str(r)[:60]}); rebuild refuses it")
        d = out / "runs" / r["id"]
        row = {"id": r["id"], **{f"axis.{k}": v for k, v in r["axes"].items()}}
        if (d / "result.json").exists():
            rec = json.loads((d / "result.json").read_text())
            row.update(status="ok", seconds=rec["seconds"], frames=rec["frames"],
                       vehicle_frames_in_region=rec["vehicle_frames_in_region"])
            for m, v in rec["methods"].items():
                for k in METRICS:
                    x = v.get(k)
                    row[f"{k}.{m}"] = math.nan if x is None else x
        elif (d / "error.json").exists():
            rec = json.loads((d / "error.json").read_text())
            row.update(status="failed", error=rec["error"], seconds=rec["seconds"])
        else:
            row.update(status="missing")
        rows.append(row)
    df = pd.DataFrame(rows)
    tmp = out / ".results.parquet.tmp"
    df.to_parquet(tmp, index=False)
    os.replace(tmp, out / "results.parquet")
    return df
