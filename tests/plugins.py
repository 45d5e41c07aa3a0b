"""Detector plugins for the suite tests (loaded as 'plugins:Class')."""

import numpy as np

import detector


class GhostRemovalPlugin:
    """A well-behaved plugin: the ghost_removal baseline behind the plugin hook."""

    def __init__(self, params):
        self.det = detector.make("ghost_removal", params)

    def process(self, points, t):
        return self.det.process(points, t)


class BrokenDetector:
    """Reports every track 20 m to the side: every detection a false positive."""

    def __init__(self):
        self.det = detector.make("ghost_removal")

    def process(self, points, t):
        tracks = self.det.process(points, t).tracks.copy()
        tracks["y"] += 20.0
        return tracks


class CrashingDetector:
    def process(self, points, t):
        raise RuntimeError("firmware fault")


class CrashesInTheRun:
    """Passes the check on test frames (t = 0, 0.1 s), then fails in the run."""

    def process(self, points, t):
        if t > 0.15:
            raise RuntimeError("firmware fault")
        return np.zeros(0, detector.TRACK_DTYPE)


class NoProcess:
    pass


def empty_tracks():
    return np.zeros(0, detector.TRACK_DTYPE)


# -- plugins that end their process (tests/test_sweep_reliability.py) ------------------
# Each does its deed on the first frame unless TUNNEL_TWIN_TEST_SPARE is set (a retry).

def _spared():
    import os

    return bool(os.environ.get("TUNNEL_TWIN_TEST_SPARE"))


class ExitThree(GhostRemovalPlugin):
    """os._exit(3): the process ends at once, no exception, no record."""

    def process(self, points, t):
        import os

        if not _spared():
            os._exit(3)
        return super().process(points, t)


class KillSelf(GhostRemovalPlugin):
    """SIGKILL of its own process, as an out-of-memory kill does."""

    def process(self, points, t):
        import os
        import signal

        if not _spared():
            os.kill(os.getpid(), signal.SIGKILL)
        return super().process(points, t)


class SysExit(GhostRemovalPlugin):
    """sys.exit(code) from inside the run; the code from TUNNEL_TWIN_TEST_EXIT ("0")."""

    def process(self, points, t):
        import os

        code = os.environ.get("TUNNEL_TWIN_TEST_EXIT", "0")
        raise SystemExit(int(code) if code.lstrip("-").isdigit() else code)


class RaiseGeneratorExit(GhostRemovalPlugin):
    def process(self, points, t):
        raise GeneratorExit


class CtrlC(GhostRemovalPlugin):
    """The user's Ctrl-C arriving while the plugin runs."""

    def process(self, points, t):
        raise KeyboardInterrupt


class RunMarker(GhostRemovalPlugin):
    """Appends one line per run started (the radar pose it was given) to the file
    named by TUNNEL_TWIN_TEST_MARKER: how often each run ran, across processes. The
    line is written at the run's second frame (t = 0.2 s): the plugin check's instance
    sees only its test frames at t = 0 and 0.1 s (twin.plugins.check_plugin). With
    TUNNEL_TWIN_TEST_SLOW (seconds), every frame after t = 6 s takes that long more:
    a run that is surely still going when its sweep is killed."""

    def __init__(self, params):
        import json

        super().__init__(params)
        self.line = json.dumps(params.radar.to_dict(), sort_keys=True) + "\n"

    def process(self, points, t):
        import os
        import time

        if self.line and t > 0.15:
            fd = os.open(os.environ["TUNNEL_TWIN_TEST_MARKER"],
                         os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, self.line.encode())
            finally:
                os.close(fd)
            self.line = None

        slow = float(os.environ.get("TUNNEL_TWIN_TEST_SLOW", "0"))
        if slow and t > 6.0:
            time.sleep(slow)
        return super().process(points, t)


# -- returns of every accepted kind, and bad ones (tests/test_plugin_hook.py) -----------

class DataFrameTracks(GhostRemovalPlugin):
    """ghost_removal's tracks as a pandas DataFrame (and its corrected points as one)."""

    def process(self, points, t):
        import pandas as pd

        res = self.det.process(points, t)

        class Out:
            tracks = pd.DataFrame({f: res.tracks[f] for f in ("track_id", "x", "y", "vx", "vy")})
            is_ghost = pd.Series(res.is_ghost)
            corrected = pd.DataFrame({"cx": res.corrected[:, 0], "cy": res.corrected[:, 1]})

        return Out()


class DictTracks(GhostRemovalPlugin):
    """ghost_removal's tracks as a dict of arrays (track_id, x, y only)."""

    def process(self, points, t):
        tr = self.det.process(points, t).tracks
        return {"track_id": tr["track_id"], "x": tr["x"], "y": tr["y"]}


class ReturnsText:
    def process(self, points, t):
        return "no tracks today"


class NoTrackId:
    def process(self, points, t):
        import pandas as pd

        return pd.DataFrame({"x": [1.0], "y": [2.0]})


class WrongGhostLength(GhostRemovalPlugin):
    def process(self, points, t):
        res = self.det.process(points, t)
        return detector.FrameResult(res.is_ghost[:-1] if len(points) else np.ones(1, bool),
                                    res.corrected, res.tracks)


class FailsOnEmpty:
    """Breaks on a frame without points (numpy's max of nothing), as empty frames come."""

    def process(self, points, t):
        top = points[:, 0].max()
        return np.zeros(0, detector.TRACK_DTYPE) if top < 0 else np.zeros(0, detector.TRACK_DTYPE)


class CallLog(GhostRemovalPlugin):
    """Records (instance number, t, number of points) of every call, class-wide."""

    calls: list = []
    made = 0

    def __init__(self, params):
        super().__init__(params)
        CallLog.made += 1
        self.k = CallLog.made

    def process(self, points, t):
        CallLog.calls.append((self.k, round(float(t), 6), len(points)))
        return super().process(points, t)


class EmptyFrameNoColumns(GhostRemovalPlugin):
    """pd.DataFrame(list of dicts): no columns at all on a frame without tracks."""

    def process(self, points, t):
        import pandas as pd

        tr = self.det.process(points, t).tracks
        return pd.DataFrame([{"track_id": int(r["track_id"]), "x": r["x"], "y": r["y"]}
                             for r in tr])


class HugeIds(GhostRemovalPlugin):
    """Track ids above 2^53 (a float64 would merge neighbours)."""

    def process(self, points, t):
        tr = self.det.process(points, t).tracks
        return {"track_id": tr["track_id"].astype(np.int64) + 2**60, "x": tr["x"],
                "y": tr["y"]}


class NanPosition:
    def process(self, points, t):
        return {"track_id": np.array([1]), "x": np.array([np.nan]), "y": np.array([0.0])}


class TwoDimensional:
    def process(self, points, t):
        return {"track_id": np.array([[1, 2]]), "x": np.array([[1.0, 2.0]]),
                "y": np.array([[0.0, 0.0]])}


class InitFails:
    def __init__(self, params):
        raise OSError("calibration file missing")

    def process(self, points, t):
        return []


class NoTracks:
    """Never reports a track: every vehicle-frame a miss."""

    def process(self, points, t):
        return np.zeros(0, detector.TRACK_DTYPE)
