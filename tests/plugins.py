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


class NoProcess:
    pass


def empty_tracks():
    return np.zeros(0, detector.TRACK_DTYPE)
