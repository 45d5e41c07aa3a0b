"""Running SUMO through libsumo and reading vehicle states as one numpy array per step.

libsumo runs SUMO inside this process; only one simulation can exist per
process (use a process pool for parallel runs). SUMO's vehicle position is the
front bumper and its angle is the navigation angle (degrees clockwise from
north); :func:`navi_to_heading` is the one place that angle is converted, and
states carry the box centre.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import libsumo
import numpy as np
from libsumo import constants as tc

from . import geometry
from .demand import DEPART_STEP_S, Demand, Incident, event_changes, events_additional_xml
from .network import Network, sumo_binary, sumo_home
from .vtypes import VEHICLE_CLASSES

#: One row per vehicle per step. Box centre x, y in the tunnel frame (m), heading in
#: radians CCW from +x, speed m/s, accel m/s^2, box dimensions m, SUMO lane index,
#: road frame s, n of the box centre (m).
VEHICLE_STATE_DTYPE = np.dtype([
    ("id", "U32"), ("vclass", "U16"),
    ("x", "f8"), ("y", "f8"), ("heading", "f8"),
    ("speed", "f8"), ("accel", "f8"),
    ("length", "f8"), ("width", "f8"), ("height", "f8"),
    ("lane", "i2"), ("s", "f8"), ("n", "f8"),
])

STEP_LENGTH_S = DEPART_STEP_S      # 0.1 s (sumo_networks.demand)

#: the files of a saved run (Simulation(save_dir=...)): SUMO's inputs, the config that
#: replays them (``sumo -c run.sumocfg``) and SUMO's own FCD output of the run
NET_FILE, ROUTES_FILE, EVENTS_FILE = "network.net.xml", "routes.rou.xml", "events.add.xml"
CONFIG_FILE, FCD_FILE = "run.sumocfg", "fcd.xml.gz"
SUMO_FILES = (NET_FILE, ROUTES_FILE, EVENTS_FILE, CONFIG_FILE, FCD_FILE)

_WARNING_PATTERNS = {
    "teleports": re.compile(r"Teleporting vehicle", re.I),
    "collisions": re.compile(r"collision", re.I),
    "emergency_braking": re.compile(r"emergency braking", re.I),
}

#: SUMO's warning when it drops a vehicle of the route file (out of depart order)
_IGNORED = re.compile(r"sorted by departure time, ignoring '([^']*)'")

#: how many ids of not-departed scripted vehicles stats() lists (the count is exact)
LISTED_IDS = 20


def navi_to_heading(angle_deg):
    """SUMO navigation angle (degrees clockwise from north = +y) -> heading (radians
    counter-clockwise from +x, in (-pi, pi]). The only place this conversion lives."""
    h = np.radians(90.0 - np.asarray(angle_deg, dtype=float))
    return np.pi - np.mod(np.pi - h, 2 * np.pi)


def front_to_center(x_front, y_front, heading, length):
    """Box centre from SUMO's front-bumper position: front - length/2 along heading (m)."""
    half = np.asarray(length, dtype=float) / 2.0
    return (np.asarray(x_front) - half * np.cos(heading),
            np.asarray(y_front) - half * np.sin(heading))


#: Time a lane change takes, s, as published (Demand.lane_change_duration_s, its
#: default, sets it per scenario; 0 is SUMO's instantaneous change): SUMO's simple
#: continuous lane-change model (--lanechange.duration; 0 = SUMO's instantaneous change,
#: a jump of one lane width, 4.0-4.4 m, in one step). Toledo & Zohar, "Modeling Duration
#: of Lane Changes", Transportation Research Record 1999, 2007, summarise earlier studies
#: as "lane-changing durations are on average in the range of 5 to 6 s" (their own
#: trajectory models are in the same range): the lower end.
LANE_CHANGE_DURATION_S = 5.0
MAX_LANE_CHANGE_DURATION_S = 60.0


class SimulationError(RuntimeError):
    """SUMO could not be started or stepped."""


class VehicleLostError(SimulationError):
    """SUMO dropped a vehicle of the route file: it neither departed nor waits to."""


class Simulation:
    """One libsumo simulation of a network and a demand at 0.1 s steps.

    Use as a context manager; :meth:`step` advances one step and returns the
    vehicle states (:data:`VEHICLE_STATE_DTYPE`). :meth:`stats` reports SUMO's
    warnings that matter (teleports, collisions, emergency braking), the
    insertion backlog and the flow achieved next to the flow asked for.
    """

    _active: "Simulation | None" = None  # libsumo: one instance per process

    def __init__(self, network: Network, demand: Demand, seed: int, duration_s: float,
                 step_length: float = STEP_LENGTH_S, reader: str = "getters",
                 lane_change_duration_s: float | None = None, save_dir: Path | None = None):
        if not (isinstance(seed, int) and 0 <= seed < 2**31):
            raise ValueError(f"seed must be an integer in [0, 2^31), got {seed!r}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be a finite number > 0, got {duration_s!r}")
        if reader not in ("getters", "subscriptions"):
            raise ValueError(f"reader must be 'getters' or 'subscriptions', got {reader!r}")
        if lane_change_duration_s is None:          # the demand's (the scenario's)
            lane_change_duration_s = demand.lane_change_duration_s
        if not (isinstance(lane_change_duration_s, (int, float))
                and not isinstance(lane_change_duration_s, bool)
                and 0 <= lane_change_duration_s <= MAX_LANE_CHANGE_DURATION_S):
            raise ValueError(f"lane_change_duration_s must be a number in [0, "
                             f"{MAX_LANE_CHANGE_DURATION_S:g}] s, got {lane_change_duration_s!r}")
        self.lane_change_duration_s = float(lane_change_duration_s)
        demand.validate(network.spec)
        self.network, self.demand, self.seed = network, demand, seed
        self.duration_s, self.step_length, self.reader = float(duration_s), step_length, reader
        self.spec = network.spec
        # a run directory's sumo/ folder: SUMO's inputs, the .sumocfg and its FCD output
        self.save_dir = None if save_dir is None else Path(save_dir)
        self._workdir: Path | None = None
        self._started = False
        self.time = 0.0
        self._dims: dict[str, tuple[str, float, float, float]] = {}
        self._counters = dict(teleports=0, collisions=0, emergency_stops=0, departed=0,
                              arrived=0, max_pending=0, entered_tunnel=0)
        self._entered: set[str] = set()
        self._departed_ids: set[str] = set()
        self._final_pending: tuple[str, ...] = ()
        self._log_text = ""
        # the congestion events' changes, step by step, up to SUMO's --end: SUMO applies
        # them from the additional file (variable speed signs, lane-closing rerouters)
        n_steps = int(math.ceil((self.duration_s + 1.0) / step_length - 1e-9)) + 1
        self._changes = event_changes(demand.events, network.spec.speed_limit_mps, n_steps,
                                      step_length)
        # every scheduled insertion (flows, scripted, incidents), to compare with what ran
        self._scheduled = np.sort(np.array(
            [d for d, _, _ in demand.insertions(self.duration_s, seed)]
            + [demand._chain_depart(i) for i in range(len(demand.vehicles))]
            + [e.begin_s for e in demand.events if isinstance(e, Incident)], dtype=float))
        # every vehicle of the route file, (depart in SUMO's ms, id), in file order
        self._departures = demand.departures(self.spec, self.duration_s, seed)

    # -- lifecycle -----------------------------------------------------------------

    def start(self) -> "Simulation":
        if Simulation._active is not None or libsumo.simulation.isLoaded():
            raise SimulationError(
                "a libsumo simulation is already running in this process; libsumo allows "
                "only one per process: close() it first, or run simulations in separate "
                "processes (a process pool)")
        self._workdir = Path(tempfile.mkdtemp(prefix="tunnel-twin-sumo-"))
        self._errlog = self._workdir / "sumo-errors.log"
        try:
            files = self.write_inputs(self.save_dir or self._workdir)
            args = ["sumo", *self.options(files)]
            if self.save_dir is not None:
                self._save_configuration(args, files)
                args += ["--fcd-output", str(self.save_dir / FCD_FILE)]
            args += ["--error-log", str(self._errlog)]
            os.environ.setdefault("SUMO_HOME", str(sumo_home()))
            libsumo.start(args)
        except Exception as exc:  # libsumo raises its own TraCIException/FatalTraCIError
            if libsumo.simulation.isLoaded():   # a failed load stays loaded: close it, or
                libsumo.close()                 # every later start in the process fails
            log = self._errlog.read_text() if self._errlog.exists() else ""
            shutil.rmtree(self._workdir, ignore_errors=True)
            raise SimulationError(f"SUMO failed to start: {exc}\n{log}") from exc
        Simulation._active = self
        self._started = True
        return self

    def write_inputs(self, folder: Path) -> dict[str, Path]:
        """SUMO's input files of this run in ``folder``: the route file, the additional
        file of the congestion events (variable speed signs, lane closures) and, when
        the folder is not the network's own, a copy of the network."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        files = {"net": self.network.net_file, "routes": folder / ROUTES_FILE,
                 "additional": folder / EVENTS_FILE}
        files["routes"].write_text(self.demand.routes_xml(self.spec, self.duration_s, self.seed))
        lanes = {e: [f"{e}_{i}" for i in range(n)] for e, n in self._lanes_per_edge().items()}
        files["additional"].write_text(events_additional_xml(
            self._changes, lanes, self.step_length, self.duration_s + 1.0))
        if self.save_dir is not None:
            files["net"] = folder / NET_FILE
            shutil.copyfile(self.network.net_file, files["net"])
        return files

    def options(self, files: dict[str, Path]) -> list[str]:
        """SUMO's options of this run (without the binary's name): the ones saved in a
        run directory's .sumocfg, so ``sumo -c`` on it replays the same traffic."""
        args = [
            "-n", str(files["net"]), "-r", str(files["routes"]),
            "--step-length", repr(self.step_length), "--seed", str(self.seed),
            "--begin", "0", "--end", repr(self.duration_s + 1.0),
            "--no-step-log", "true", "--duration-log.disable", "true",
            "--collision.action", "warn", "--collision.mingap-factor", "0",
            "--time-to-teleport", "600",
            "-a", str(files["additional"]),     # the congestion events (event_changes)
        ]
        if self.lane_change_duration_s > 0:      # SUMO's simple continuous lane change
            args += ["--lanechange.duration", repr(self.lane_change_duration_s)]
        return args

    def _save_configuration(self, args: list[str], files: dict[str, Path]) -> None:
        """SUMO writes the .sumocfg itself (--save-configuration), paths relative to it."""
        cfg = Path(files["routes"]).parent / CONFIG_FILE
        cmd = [str(sumo_binary("sumo")), *args[1:], "--save-configuration", str(cfg),
               "--save-configuration.relative", "true"]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0 or not cfg.exists():
            raise SimulationError(f"sumo could not save its configuration: "
                                  f"{(res.stderr or res.stdout).strip()}")

    def _lanes_per_edge(self) -> dict[str, int]:
        import sumolib

        net = sumolib.net.readNet(str(self.network.net_file))
        return {e.getID(): e.getLaneNumber() for e in net.getEdges()}

    def close(self) -> None:
        """Close SUMO. Its message log is read after closing: SUMO flushes it only
        then, so the warning counts of :meth:`stats` are final only after close."""
        if not self._started:
            return
        try:
            try:
                self._final_pending = tuple(libsumo.simulation.getPendingVehicles())
            finally:
                libsumo.close()      # even if SUMO can no longer answer
        finally:
            self._started = False
            Simulation._active = None
            self._log_text = self._read_log()
            self._warnings = self._count_warnings()
            if self._workdir is not None:
                shutil.rmtree(self._workdir, ignore_errors=True)

    def __enter__(self) -> "Simulation":
        return self.start()

    def __exit__(self, exc_type, *exc) -> None:
        self.close()
        if exc_type is None:
            self.check_nothing_lost()

    # -- stepping ------------------------------------------------------------------

    def step(self) -> np.ndarray:
        """Advance one step; the states of all vehicles on the road after it."""
        if not self._started:
            raise SimulationError("simulation not started (use 'with Simulation(...) as sim')")
        sim = libsumo.simulation
        libsumo.simulationStep()
        self.time = round(self.time + self.step_length, 9)
        c = self._counters
        c["teleports"] += sim.getStartingTeleportNumber()
        c["collisions"] += sim.getCollidingVehiclesNumber()
        c["emergency_stops"] += sim.getEmergencyStoppingVehiclesNumber()
        c["departed"] += sim.getDepartedNumber()
        self._departed_ids.update(sim.getDepartedIDList())
        c["arrived"] += sim.getArrivedNumber()
        c["max_pending"] = max(c["max_pending"], len(sim.getPendingVehicles()))
        if self.reader == "subscriptions":
            for vid in sim.getDepartedIDList():
                libsumo.vehicle.subscribe(vid, self._SUBSCRIBED)
        states = self._read_states()
        if states.size:
            new = states["id"][states["s"] >= 0]
            for vid in new:
                if vid not in self._entered:
                    self._entered.add(vid)
                    c["entered_tunnel"] += 1
        return states

    def run(self):
        """Yield (t, states) for every step until duration_s."""
        n = int(round(self.duration_s / self.step_length))
        for _ in range(n):
            states = self.step()
            yield self.time, states

    # -- reading states ------------------------------------------------------------

    _SUBSCRIBED = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION,
                   tc.VAR_LANE_INDEX)

    def _dimensions(self, vid: str) -> tuple[str, float, float, float]:
        d = self._dims.get(vid)
        if d is None:
            v = libsumo.vehicle
            tid = v.getTypeID(vid)
            vclass = tid if tid in VEHICLE_CLASSES else self._script_class(vid, tid)
            d = (vclass, v.getLength(vid), v.getWidth(vid), v.getHeight(vid))
            self._dims[vid] = d
        return d

    def _script_class(self, vid: str, tid: str) -> str:
        if tid.startswith("script"):
            return self.demand.vehicles[int(tid[len("script"):])].vclass
        return libsumo.vehicle.getParameter(vid, "vclass") or tid

    def _read_states(self) -> np.ndarray:
        v = libsumo.vehicle
        ids = v.getIDList()
        out = np.zeros(len(ids), dtype=VEHICLE_STATE_DTYPE)
        if not ids:
            return out
        xf = np.zeros(len(ids))
        yf = np.zeros(len(ids))
        ang = np.zeros(len(ids))
        if self.reader == "getters":
            for i, vid in enumerate(ids):
                xf[i], yf[i] = v.getPosition(vid)
                ang[i] = v.getAngle(vid)
                out["speed"][i] = v.getSpeed(vid)
                out["accel"][i] = v.getAcceleration(vid)
                out["lane"][i] = v.getLaneIndex(vid)
        else:
            res = v.getAllSubscriptionResults()
            for i, vid in enumerate(ids):
                r = res[vid]
                xf[i], yf[i] = r[tc.VAR_POSITION]
                ang[i] = r[tc.VAR_ANGLE]
                out["speed"][i] = r[tc.VAR_SPEED]
                out["accel"][i] = r[tc.VAR_ACCELERATION]
                out["lane"][i] = r[tc.VAR_LANE_INDEX]
        dims = [self._dimensions(vid) for vid in ids]
        out["id"] = ids
        out["vclass"] = [d[0] for d in dims]
        out["length"] = [d[1] for d in dims]
        out["width"] = [d[2] for d in dims]
        out["height"] = [d[3] for d in dims]
        heading = navi_to_heading(ang)
        out["heading"] = heading
        out["x"], out["y"] = front_to_center(xf, yf, heading, out["length"])
        out["s"], out["n"] = geometry.tunnel_to_road(self.spec, out["x"], out["y"])
        return out

    # -- statistics --------------------------------------------------------------------

    def _read_log(self) -> str:
        log = getattr(self, "_errlog", None)
        return log.read_text(errors="replace") if log is not None and log.exists() else ""

    def _count_warnings(self) -> dict[str, int]:
        text = self._read_log() if self._started else self._log_text
        lines = [ln for ln in text.splitlines() if ln.startswith("Warning")]
        return {k: sum(bool(p.search(ln)) for ln in lines) for k, p in _WARNING_PATTERNS.items()}

    # -- every vehicle departs or is reported ---------------------------------------------

    def _due(self) -> list[str]:
        """Ids of the route file's vehicles whose insertion step has run: SUMO tries a
        vehicle at the first step at or after its depart (ceil to the step grid) and
        the steps run so far are 0, dt, ..., time - dt."""
        step = round(self.step_length * 1000)
        last = round(self.time * 1000) - step
        return [vid for ms, vid in self._departures if -(-ms // step) * step <= last]

    def not_departed(self) -> tuple[list[str], list[str]]:
        """(pending, lost): the due vehicles that have not departed, split into those
        SUMO still waits to insert (its pending list) and those it dropped."""
        if self._started:
            pending = set(libsumo.simulation.getPendingVehicles())
        else:
            pending = set(self._final_pending)
        waiting, lost = [], []
        for vid in self._due():
            if vid not in self._departed_ids:
                (waiting if vid in pending else lost).append(vid)
        return waiting, lost

    def check_nothing_lost(self) -> None:
        """VehicleLostError (one line, naming the first vehicle and SUMO's reason) if
        SUMO dropped any vehicle of the route file: the run would silently lack it.
        ``with Simulation(...)`` calls it on a clean exit, after close()."""
        _, lost = self.not_departed()
        ignored = _IGNORED.findall(self._log_text)
        if not lost and not ignored:
            return
        ids = list(dict.fromkeys(lost + ignored))
        first = ids[0]
        why = ("SUMO ignored it: its route file was not sorted by depart" if first in ignored
               else "SUMO neither inserted it nor keeps it waiting")
        more = f" (and {len(ids) - 1} more: {', '.join(ids[1:4])}{', ...' if len(ids) > 4 else ''})" \
            if len(ids) > 1 else ""
        raise VehicleLostError(f"vehicle {first!r}{self._where(first)} never departed: "
                               f"{why}{more}")

    def _where(self, vid: str) -> str:
        ms = dict((v, m) for m, v in self._departures).get(vid)
        at = f", depart {ms / 1000:g} s" if ms is not None else ""
        if vid.startswith("script"):
            return f" (traffic.vehicle[{vid[len('script'):]}]{at})"
        if vid.startswith("incident"):
            return f" (traffic.event[{vid[len('incident'):]}]{at})"
        return f" ({at[2:]})" if at else ""

    def stats(self) -> dict:
        """Counters so far: SUMO's teleports/collisions/emergency stops (from the API),
        warning lines by kind (``warnings_*``, from SUMO's message log), the insertion
        backlog, and the flow asked for next to the flow achieved, veh/h over the time
        simulated: ``flow_asked_per_hour`` (insertions scheduled so far),
        ``flow_inserted_per_hour`` (SUMO managed to insert) and
        ``flow_achieved_per_hour`` (entered the tunnel). SUMO silently delays
        insertions it cannot make; the gap is the backlog.

        SUMO writes its message log only when it closes, so ``warnings_*`` are final
        (and ``warnings_teleports`` equals ``teleports``) only after :meth:`close`;
        before, they count what SUMO has flushed (usually nothing).

        Every scripted vehicle (and incident vehicle) whose depart step has run either
        departed or is counted in ``scripted_not_departed`` (still waiting to be
        inserted at the end), its first :data:`LISTED_IDS` ids in
        ``scripted_not_departed_ids``; ``lost_vehicles`` counts the vehicles SUMO
        dropped (never nonzero in a run that ended cleanly: :meth:`check_nothing_lost`
        raises)."""
        warnings = self._count_warnings() if self._started else getattr(self, "_warnings", {})
        hours = max(self.time, self.step_length) / 3600.0
        c = dict(self._counters)
        c.update({f"warnings_{k}": v for k, v in warnings.items()})
        c["pending"] = len(libsumo.simulation.getPendingVehicles()) if self._started else 0
        asked = int(np.searchsorted(self._scheduled, self.time + 1e-9, side="right"))
        c["asked_vehicles"] = asked
        c["flow_nominal_per_hour"] = self.demand.asked_per_hour()
        c["flow_asked_per_hour"] = asked / hours
        c["flow_inserted_per_hour"] = c["departed"] / hours
        c["flow_achieved_per_hour"] = c["entered_tunnel"] / hours
        c["time_s"] = self.time
        waiting, lost = self.not_departed()
        scripted = [v for v in waiting + lost if not v.startswith("flow")]
        c["scripted_not_departed"] = len(scripted)
        c["scripted_not_departed_ids"] = scripted[:LISTED_IDS]
        c["lost_vehicles"] = len(lost)
        return c
