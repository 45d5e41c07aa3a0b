"""An example detector plugin (README "Writing a scenario": plugins).

A plugin is any class with ``process(points, t)``: points is (n, 3) x, y, v_d in the
tunnel frame (m, m/s), t the frame's time (s); it returns the frame's confirmed
tracks. This one is the paper's ghost-removal baseline with the twin's tracker
(detector.make("ghost_removal")), returning its tracks as a pandas DataFrame and its
per-point ghost labels: replace the body of ``process`` with your own algorithm.

The twin imports it from the scenario's folder (``plugins = ["my_detector:MyDetector"]``
in plugin-only.toml beside it); ``tunnel-twin detect --plugin my_detector:MyDetector``
finds it in the working directory.
"""

import pandas as pd

import detector


class MyDetector:
    def __init__(self, params):
        # params: detector.DetectorParams (the tunnel, the radar pose, the algorithm's
        # parameters); a constructor without arguments is fine too
        self.det = detector.make("ghost_removal", params)

    def process(self, points, t):
        res = self.det.process(points, t)
        tracks = pd.DataFrame({k: res.tracks[k] for k in ("track_id", "x", "y", "vx", "vy")})

        class Result:                    # tracks, and optionally per-point labels
            pass

        out = Result()
        out.tracks = tracks
        out.is_ghost = res.is_ghost       # (n,) bool, optional
        return out
