"""Multi-target tracking (mmTunnel Section 2.5.2): constant-velocity Kalman filters,
Euclidean cost, global-nearest-neighbour assignment, 3 hits to confirm, 5 misses
to drop.

The filters of all tracks are stepped together as arrays (state x = (x, y, vx,
vy), tunnel frame). The equations are filterpy's KalmanFilter (the tests check
this batch against ``filterpy.kalman.KalmanFilter`` to 1e-12):

    predict:  x = F x,  P = F P F' + Q
    update:   S = H P H' + R,  K = P H' S^-1,  x = x + K (z - H x),
              P = (I - K H) P (I - K H)' + K R K'      (Joseph form)

Output: a track is reported once it has been matched in ``confirm_hits``
consecutive frames. While a confirmed track coasts (no match this frame) it is
still reported, at its predicted position, until its ``max_misses``-th
consecutive miss deletes it (set ``output_coasting=False`` to report only
tracks matched in this frame).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment

TRACK_DTYPE = np.dtype([("track_id", "i8"), ("x", "f8"), ("y", "f8"), ("vx", "f8"),
                        ("vy", "f8"), ("coasting", "?")])

_H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
_I4 = np.eye(4)
_LARGE = 1e6  # cost of a gated pair: finite, so scipy still finds a full assignment


def cv_matrices(dt: float, accel_noise: float):
    """F and Q of the constant-velocity model for step dt (s), filterpy's Q (cached:
    radar frames come at a fixed rate). Read-only arrays."""
    return _cv_matrices(round(float(dt), 12), float(accel_noise))


def white_noise_q(dt: float, var: float) -> np.ndarray:
    """filterpy.common.Q_discrete_white_noise(dim=2, dt, var), the same expression (the
    tests check it equal to filterpy's bit for bit); filterpy itself is not imported,
    its import pulls in scipy.stats, ~0.6 s of every ``tunnel-twin detect``."""
    return np.array([[.25 * dt**4, .5 * dt**3],
                     [.5 * dt**3, dt**2]]) * var


@lru_cache(maxsize=32)
def _cv_matrices(dt: float, accel_noise: float):
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    q = white_noise_q(dt, accel_noise**2)
    Q = np.zeros((4, 4))
    Q[np.ix_([0, 2], [0, 2])] = q
    Q[np.ix_([1, 3], [1, 3])] = q
    F.setflags(write=False)
    Q.setflags(write=False)
    return F, Q


def tracks_of(ids: np.ndarray, states: np.ndarray, coasting: np.ndarray) -> np.ndarray:
    """TRACK_DTYPE rows of track ids, states (x, y, vx, vy) and coasting flags."""
    out = np.zeros(len(ids), TRACK_DTYPE)
    out["track_id"] = ids
    out["x"], out["y"] = states[:, 0], states[:, 1]
    out["vx"], out["vy"] = states[:, 2], states[:, 3]
    out["coasting"] = coasting
    return out


class Tracker:
    """GNN tracker over cluster centres. ``step(centres, t)`` returns confirmed tracks."""

    def __init__(self, gate_m: float = 8.0, confirm_hits: int = 3, max_misses: int = 5,
                 accel_noise: float = 3.0, meas_noise_m: float = 1.0,
                 output_coasting: bool = True, init_speed_var: float = 100.0):
        self.gate, self.confirm, self.max_misses = gate_m, confirm_hits, max_misses
        self.accel_noise, self.r = accel_noise, meas_noise_m**2
        self.output_coasting = output_coasting
        self.init_speed_var = init_speed_var
        self._R = np.eye(2) * self.r
        self.x = np.zeros((0, 4))
        self.P = np.zeros((0, 4, 4))
        self.ids = np.zeros(0, np.int64)
        self.hits = np.zeros(0, int)        # consecutive matches
        self.misses = np.zeros(0, int)      # consecutive misses
        self.confirmed = np.zeros(0, bool)
        self.t: float | None = None
        self._next_id = 1

    def predict(self, t: float) -> np.ndarray:
        """Predicted positions (n, 2) of all tracks at time t (does not change state)."""
        if self.t is None or len(self.x) == 0:
            return self.x[:, :2].copy()
        F, _ = cv_matrices(t - self.t, self.accel_noise)
        return (self.x @ F.T)[:, :2]

    def step(self, centres: np.ndarray, t: float) -> np.ndarray:
        """Advance to time t with the cluster centres (k, 2); confirmed tracks out."""
        return tracks_of(*self.advance(centres, t))

    def advance(self, centres: np.ndarray, t: float):
        """:meth:`step` without building its output: the confirmed tracks' ids (m,),
        states (m, 4) x, y, vx, vy and whether each coasts (m,) (tracks_of joins
        many frames' at once)."""
        self._predict_to(t)
        n, k = len(self.x), len(centres)
        matched_t = np.zeros(n, bool)
        matched_c = np.zeros(k, bool)
        if n and k:
            rows, cols = self._associate(centres, self.gate)
            self._update(rows, centres[cols])
            matched_t[rows] = True
            matched_c[cols] = True
        self.hits = np.where(matched_t, self.hits + 1, 0)
        self.misses = np.where(matched_t, 0, self.misses + 1)
        self.confirmed |= self.hits >= self.confirm
        keep = self.misses < self.max_misses
        if not keep.all():
            self._keep(keep)
        new = centres[~matched_c]
        if len(new):
            self._spawn(new)
        show = self.confirmed & ((self.misses == 0) | self.output_coasting)
        if show.all():
            # no copies needed: ids, x and misses are replaced, never written into, by
            # later steps (predict makes a new x before _update writes into it)
            return self.ids, self.x, self.misses > 0
        return self.ids[show], self.x[show], self.misses[show] > 0

    def _associate(self, z: np.ndarray, gate):
        """GNN: the (track, measurement) pairs of the least total Euclidean distance
        among pairs within ``gate`` (m; a scalar, or one per measurement)."""
        cost = np.hypot(self.x[:, None, 0] - z[None, :, 0], self.x[:, None, 1] - z[None, :, 1])
        gated = cost > np.broadcast_to(gate, (len(z),))[None, :]
        rows, cols = linear_sum_assignment(np.where(gated, _LARGE, cost))
        ok = ~gated[rows, cols]
        return rows[ok], cols[ok]

    def _predict_to(self, t: float) -> None:
        """Step every track to time t: x = F x, P = F P F' + Q."""
        if self.t is not None and len(self.x):
            F, Q = cv_matrices(t - self.t, self.accel_noise)
            self.x = self.x @ F.T
            self.P = F @ self.P @ F.T + Q
        self.t = t

    def _update(self, rows: np.ndarray, z: np.ndarray) -> None:
        every = len(rows) == len(self.x)       # rows is then 0..n-1 (sorted, unique)
        x, P = (self.x, self.P) if every else (self.x[rows], self.P[rows])
        R = self._R
        # S = H P H' + R: H picks rows and columns 0, 1, a copy exact for finite P
        S = P[:, :2, :2] + R                               # S = H P H' + R
        K = P @ _H.T @ np.linalg.inv(S)                     # K = P H' S^-1
        y = z - x[:, :2]                                    # innovation z - H x
        x_new = x + np.einsum("nij,nj->ni", K, y)
        IKH = _I4 - K @ _H
        # P = (I-KH) P (I-KH)' + K R K'
        P_new = IKH @ P @ np.transpose(IKH, (0, 2, 1)) + K @ R @ np.transpose(K, (0, 2, 1))
        if every:
            self.x, self.P = x_new, P_new
        else:
            self.x[rows], self.P[rows] = x_new, P_new

    def _keep(self, keep: np.ndarray) -> None:
        for name in ("x", "P", "ids", "hits", "misses", "confirmed"):
            setattr(self, name, getattr(self, name)[keep])

    def _spawn(self, z: np.ndarray) -> None:
        m = len(z)
        x = np.zeros((m, 4))
        x[:, :2] = z
        P = np.zeros((m, 4, 4))
        P[:, 0, 0] = P[:, 1, 1] = self.r
        P[:, 2, 2] = P[:, 3, 3] = self.init_speed_var
        self.x = np.vstack([self.x, x])
        self.P = np.concatenate([self.P, P])
        self.ids = np.concatenate([self.ids, np.arange(self._next_id, self._next_id + m)])
        self._next_id += m
        self.hits = np.concatenate([self.hits, np.ones(m, int)])
        self.misses = np.concatenate([self.misses, np.zeros(m, int)])
        self.confirmed = np.concatenate([self.confirmed, np.zeros(m, bool)])
        self.confirmed[-m:] = self.confirm <= 1
