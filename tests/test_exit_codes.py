"""One exit code and one line on stderr per failure class (twin.cli.EXIT_*), seen from
the shell as a user's CI sees it: the installed ``tunnel-twin`` command in a subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomli_w

from twin import cli

TESTS = Path(__file__).parent
SMALL = {
    "name": "small", "seed": 1, "duration_s": 3.0,
    "tunnel": {"preset": "straight"},
    "radar": {"placement": "entrance"},
    "traffic": {"vehicle": [{"vclass": "car", "lane": 0, "speed_mps": 15.0,
                             "depart_station_m": 60.0}]},
}


def tunnel_twin(*args, cwd, env=None, **kw):
    """The installed CLI (its console script's interpreter) with tests/ importable
    for the plugins."""
    e = dict(os.environ, PYTHONPATH=str(TESTS)) | (env or {})
    return subprocess.run([sys.executable, "-m", "twin.cli", *map(str, args)], cwd=cwd,
                          env=e, capture_output=True, text=True, timeout=300, **kw)


def scenario(tmp_path, **patch) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(SMALL | patch))
    return p


def test_bad_input_is_exit_2_with_one_line_and_no_output_folder(tmp_path):
    r = tunnel_twin("run", tmp_path / "missing.toml", "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == cli.EXIT_BAD_INPUT == 2
    assert r.stderr.strip().count("\n") == 0 and "missing.toml" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_a_crash_after_start_is_exit_3_one_line_and_the_traceback_on_request(tmp_path):
    p = scenario(tmp_path, detector={"methods": [], "plugins": ["plugins:CrashesInTheRun"]})
    r = tunnel_twin("run", p, "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == cli.EXIT_CRASHED == 3
    line = r.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert "crashed: RuntimeError: firmware fault" in line and cli.DEBUG_ENV in line
    assert not (tmp_path / "o").exists()
    r = tunnel_twin("run", p, "--out", tmp_path / "o", cwd=tmp_path,
                    env={cli.DEBUG_ENV: "1"})
    assert r.returncode == 1 and "Traceback" in r.stderr and "firmware fault" in r.stderr


def test_a_failed_check_is_exit_1(tmp_path):
    folder = tmp_path / "suite"
    folder.mkdir()
    (folder / "s.toml").write_text(tomli_w.dumps(
        SMALL | {"detector": {"methods": ["raw", "ghost_removal"]},
                 "expect": {"f1_max": {"ghost_removal": -0.5}}}))
    r = tunnel_twin("suite", folder, "--quiet", cwd=tmp_path)
    assert r.returncode == cli.EXIT_CHECKS_FAILED == 1, r.stderr
    assert "0 passed, 1 failed" in r.stdout


def _as_from_a_shell() -> None:
    """The child starts with Ctrl-C deliverable and at its default, as a shell starts a
    command. Found: in a pytest-xdist worker SIGINT is now and then not deliverable
    (the worker's own os.kill(SIGINT) did not raise, and a child inherited it and ran to
    its end), which a child inherits across exec; not the CLI's doing."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_is_exit_130_one_line_and_nothing_half_written(tmp_path):
    p = scenario(tmp_path, duration_s=600.0,
                 traffic={"flow": [{"vclass": "car", "per_hour": 1500.0}]})
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "run", str(p), "--out", str(out)],
                            cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(TESTS)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_as_from_a_shell)
    deadline = time.monotonic() + 120
    # wait until the run is under way: its staging folder exists inside --out
    while time.monotonic() < deadline and not any(out.glob(".writing-*")):
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == cli.EXIT_INTERRUPTED == 130
    assert err.strip().count("\n") == 0 and "interrupted" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("argv, needle", [
    (["sweep", "--out", "x"], "give SWEEP.toml"),
    (["demo", "--duration", "0"], "--duration must be > 0"),
])
def test_option_errors_keep_their_message_for_callers_of_main(argv, needle, tmp_path,
                                                              monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match=needle) as info:
        cli.main(argv)
    assert info.value.code == cli.EXIT_BAD_INPUT


@pytest.mark.parametrize("command", ["run", "compare"])
def test_a_plugins_sys_exit_is_a_crash_of_the_run_never_the_commands_exit_status(
        tmp_path, command):
    # found in review: sys.exit(0) inside a plugin's process() made `run` exit 0 with
    # nothing written (a CI would pass); an import-time sys.exit(0) did the same
    p = scenario(tmp_path, detector={"methods": [], "plugins": ["plugins:SysExit"]})
    r = tunnel_twin(command, p, "--out", tmp_path / "o", cwd=tmp_path,
                    env={"TUNNEL_TWIN_TEST_EXIT": "0"})
    assert r.returncode == cli.EXIT_CRASHED, r.stderr
    line = r.stderr.strip()
    assert "\n" not in line and "plugin SysExit: SystemExit: sys.exit(0) inside the run" in line
    assert not (tmp_path / "o").exists()
    p = scenario(tmp_path, detector={"methods": [], "plugins": ["plugin_exits_on_import:Never"]})
    r = tunnel_twin(command, p, "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == cli.EXIT_BAD_INPUT, r.stderr
    assert "cannot be loaded: importing it called sys.exit(0)" in r.stderr
    assert r.stderr.strip().count("\n") == 0 and not (tmp_path / "o").exists()


def test_a_ctrl_c_wrapped_by_compiled_code_is_still_an_interrupt(monkeypatch, capsys):
    """Found: a SIGINT falling inside a numba kernel comes back as "SystemError: ...
    returned a result with an exception set" with the KeyboardInterrupt as its cause; the
    CLI reads the chain and exits 130 with its one line, not 3 (a crash)."""
    def wrapped(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("CPUDispatcher(<function placement>) returned a result with an "
                              "exception set") from ki

    def plain(args):
        raise SystemError("a real one")

    monkeypatch.setattr(cli, "cmd_model", wrapped)
    monkeypatch.setattr(cli, "build_parser", _parser_calling(wrapped))
    with pytest.raises(SystemExit) as e:
        cli.main(["model", "straight"])
    assert e.value.code == cli.EXIT_INTERRUPTED == 130
    monkeypatch.setattr(cli, "build_parser", _parser_calling(plain))
    with pytest.raises(SystemExit) as e:
        cli.main(["model", "straight"])
    assert e.value.code == cli.EXIT_CRASHED
    assert cli._interrupted(ValueError("x")) is False


def _parser_calling(func):
    real = cli.build_parser

    def build():
        p = real()
        p.set_defaults(func=func)
        for action in p._subparsers._group_actions:
            for sub in action.choices.values():
                sub.set_defaults(func=func)
        return p
    return build


def test_a_ctrl_c_that_compiled_code_swallowed_still_stops_the_run(tmp_path):
    """The CLI's Ctrl-C handler leaves twin.run.INTERRUPTED set as well as raising; the
    loop checks it every frame, so a KeyboardInterrupt that did not get out (a numba
    kernel's SystemError a suite records) still ends the next run before its first
    frame, landing nothing."""
    from twin import run as run_mod
    from twin.scenario import load

    # Ctrl-C deliverable and at Python's default, as in the CLI's own process
    # (_as_from_a_shell: the test worker's is not always)
    old_mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    old_handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    restore = cli._sticky_ctrl_c()
    try:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)                      # the handler runs here
        assert run_mod.INTERRUPTED.is_set()      # as if the exception had been lost
        with pytest.raises(KeyboardInterrupt):
            run_mod.run(load(scenario(tmp_path)), tmp_path / "o")
        assert not (tmp_path / "o" / "summary.json").exists()
    finally:
        restore()
    assert not run_mod.INTERRUPTED.is_set()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    signal.signal(signal.SIGINT, old_handler)
    signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
