"""Traffic demand: scripted vehicles, stochastic flows and congestion events.

Two kinds of demand, both deterministic for a given seed:

* scripted vehicles (:class:`ScriptedVehicle`) for the paper's controlled
  scenarios: class, depart time, lane, speed, optional gap to a leader. They
  drive as test drivers do: no dawdling (sigma 0), exactly the asked speed.
* stochastic flows (:class:`Flow`): Poisson arrivals per class with an
  optional time profile, drawn with numpy from the seed.

Congestion is made by mechanisms SUMO really simulates, applied through
libsumo while it runs (:class:`SpeedLimit`, :class:`LaneClosure`,
:class:`StopAndGo`) or written into the routes (:class:`Incident`, a vehicle
that stops in a lane). Queues, shockwaves and stop-and-go then arise from
SUMO's car following, not from us.

Edges are ``approach`` (before the entrance portal), ``tunnel`` and
``departure`` (after the exit portal); lane 0 is the rightmost.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from .network import EDGES
from .spec import INF_ALLOWED, MAX_SPEED_MPS, TunnelSpec, nearest_name
from .vtypes import VEHICLE_CLASSES, vehicle_class, vtype_attributes

ROUTE_ID = "through"
#: Latest time of any departure, event or stop, and the longest stop, s: one day
#: (SUMO's default end; a run is at most 2 h, twin.scenario.MAX_DURATION_S). SUMO
#: keeps times as integer milliseconds: 1e300 s cannot run.
MAX_TIME_S = 86_400.0
#: Highest rate of a flow at its peak (per_hour x the profile's largest factor),
#: veh/h: 20000, about ten lanes at capacity (~2000 veh/h a lane); beyond it SUMO
#: only queues insertions (the backlog's memory grows) and the Poisson draw with it.
MAX_FLOW_PER_HOUR = 20_000.0


def _check(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise ValueError(f"{where}: {msg}")


def _check_class(vclass, where: str) -> None:
    """A known vehicle class; the did-you-mean hint is built only for an unknown one
    (building it for each of 100,000 valid vehicles was 80 % of validate())."""
    if vclass not in VEHICLE_CLASSES:
        raise ValueError(f"{where}: {_class_msg(vclass)}")


def _check_edge(edge: str, where: str) -> None:
    _check(edge in EDGES, where,
           f"edge must be one of {EDGES}, got {edge!r}{nearest_name(str(edge), EDGES)}")


def _check_time(value: float, where: str, name: str, minimum: float = 0.0) -> None:
    _check(isinstance(value, (int, float)) and math.isfinite(value) and value >= minimum,
           where, f"{name} must be a finite number >= {minimum}, got {value!r}")
    _check(value <= MAX_TIME_S, where,
           f"{name} must be <= {MAX_TIME_S:g} s (README \"Bounds\"), got {value!r}")


def _check_end(value: float, begin: float, where: str) -> None:
    """An event's end: after its begin, and inf ("never ends") or a bounded time."""
    _check(isinstance(value, (int, float)) and not math.isnan(value) and value > begin, where,
           f"end_s must be > begin_s, got {value!r}")
    if value != math.inf:
        _check_time(value, where, "end_s")


def _incident_overlaps(events) -> None:
    """ValueError naming two incidents whose stopped vehicles would stand on one stretch
    of one lane at one time: SUMO cannot insert the later one (it was dropped silently).
    A stopped vehicle takes [s_m - length - min_gap, s_m] from begin_s to
    begin_s + duration_s."""
    seen = []
    for i, e in enumerate(events):
        if not isinstance(e, Incident):
            continue
        c = vehicle_class(e.vclass)
        lo, hi, t0, t1 = e.s_m - c.length_m - c.min_gap_m, e.s_m, e.begin_s, e.begin_s + e.duration_s
        for j, (lane, lo2, hi2, u0, u1) in seen:
            if lane == e.lane and lo < hi2 and lo2 < hi and t0 < u1 and u0 < t1:
                raise ValueError(
                    f"traffic.event[{i}] (Incident) overlaps traffic.event[{j}] (Incident) in "
                    f"lane {e.lane}: both stand on stations {max(lo, lo2):.1f}-{min(hi, hi2):.1f} "
                    f"m during {max(t0, u0):g}-{min(t1, u1):g} s; allowed: incidents in one "
                    f"lane apart in time or by a vehicle length and its min gap")
        seen.append((i, (e.lane, lo, hi, t0, t1)))


def _closures_leave_a_lane(events, lanes: int) -> None:
    """ValueError when lane closures shut every lane of an edge at one time: SUMO's
    vehicles then have no valid route and the run dies mid-way (FatalTraCIError)."""
    closures = [(i, e) for i, e in enumerate(events) if isinstance(e, LaneClosure)]
    for edge in dict.fromkeys(e.edge for _, e in closures):
        mine = [(i, e) for i, e in closures if e.edge == edge]
        for _, a in mine:                       # all lanes shut at some time = at a begin
            t = a.begin_s
            shut = [(i, e) for i, e in mine if e.begin_s <= t < e.end_s]
            if len({e.lane for _, e in shut}) >= lanes:
                which = ", ".join(f"traffic.event[{i}]" for i, _ in shut)
                raise ValueError(f"{which} (LaneClosure) close every lane of {edge!r} at "
                                 f"t = {t:g} s; allowed: at least one lane open at all times")


@dataclass(frozen=True)
class ScriptedVehicle:
    """One scripted vehicle.

    Attributes:
        vclass: a class of :data:`sumo_networks.vtypes.VEHICLE_CLASSES`.
        depart_s: simulation time of insertion, s (a follower takes its leader's).
        lane: lane index, 0 = rightmost.
        speed_mps: the speed it is inserted at and holds, m/s.
        leader: index (in the scripted list) of the vehicle it follows, or None.
        gap_m: bumper-to-bumper gap to the leader at insertion, m (needs leader).
        depart_pos_m: front-bumper position on the approach road at insertion, m;
            None puts a chain's head 10 m before the entrance portal.
        depart_station_m: instead, the front bumper's station at insertion, m
            (negative: on the approach road; positive: already inside the tunnel).
    """

    vclass: str
    depart_s: float = 0.0
    lane: int = 0
    speed_mps: float = 20.0
    leader: int | None = None
    gap_m: float | None = None
    depart_pos_m: float | None = None
    depart_station_m: float | None = None


@dataclass(frozen=True)
class Flow:
    """A stochastic flow of one class: Poisson arrivals at ``per_hour`` veh/h.

    Attributes:
        vclass: vehicle class.
        per_hour: mean rate, vehicles per hour.
        begin_s, end_s: the interval of arrivals, s (end None = the run's end).
        profile: optional ((t_s, factor), ...) breakpoints; the rate is
            per_hour * factor, linearly interpolated in t (constant outside).
    """

    vclass: str
    per_hour: float
    begin_s: float = 0.0
    end_s: float | None = field(default=None, metadata=INF_ALLOWED)
    profile: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class SpeedLimit:
    """A reduced-speed zone: ``edge``'s speed limit is ``speed_mps`` during
    [begin_s, end_s) (on ``departure`` it is a downstream bottleneck)."""

    edge: str
    speed_mps: float
    begin_s: float = 0.0
    end_s: float = field(default=math.inf, metadata=INF_ALLOWED)


@dataclass(frozen=True)
class LaneClosure:
    """A lane drop: lane ``lane`` of ``edge`` is closed to all traffic during
    [begin_s, end_s); traffic must merge."""

    edge: str
    lane: int
    begin_s: float = 0.0
    end_s: float = field(default=math.inf, metadata=INF_ALLOWED)


@dataclass(frozen=True)
class StopAndGo:
    """Stop-and-go: ``edge``'s speed limit alternates between ``low_mps`` (for
    ``duty`` of each period) and ``high_mps`` with period ``period_s`` during
    [begin_s, end_s); SUMO propagates the waves upstream."""

    edge: str
    low_mps: float
    high_mps: float
    period_s: float
    begin_s: float = 0.0
    end_s: float = field(default=math.inf, metadata=INF_ALLOWED)
    duty: float = 0.5


#: The simulation step, s: sumo_networks.simulation runs SUMO at it (STEP_LENGTH_S is
#: this); the departure-speed check looks at the steps around a depart on this grid.
DEPART_STEP_S = 0.1


def edge_speed_limit(events, posted_mps: float, edge: str, t: float) -> float:
    """The speed limit of ``edge`` during the simulation step starting at ``t``: the
    lowest of the SpeedLimit and StopAndGo phases active on it then, or the posted
    limit when none is (:func:`event_changes` samples it at every step)."""
    want = math.inf
    for e in events:
        if getattr(e, "edge", None) != edge or not (e.begin_s <= t < e.end_s):
            continue
        if isinstance(e, SpeedLimit):
            want = min(want, e.speed_mps)
        elif isinstance(e, StopAndGo):
            phase = ((t - e.begin_s) % e.period_s) / e.period_s
            want = min(want, e.low_mps if phase < e.duty else e.high_mps)
    return posted_mps if want == math.inf else want


def event_changes(events, posted_mps: float, n_steps: int,
                  step_s: float = DEPART_STEP_S) -> list[tuple[int, str, str, object]]:
    """Every change the speed and lane events make, in step order: (k, "speed", edge,
    limit m/s) and (k, "closed", lane id, bool), where step k starts at t = k * step_s.

    The one schedule of the congestion events: :func:`events_additional_xml` writes it
    as SUMO variable speed signs and lane-closing rerouters, the additional file the
    live run loads (:class:`~sumo_networks.simulation.Simulation`) and a run
    directory's ``sumo/events.add.xml`` keeps, so ``sumo -c run.sumocfg`` replays the
    same traffic. At step 0 every edge and lane an event names is set once (the limit
    then in force, the lane open or closed); later only the changes."""
    edges = list(dict.fromkeys(e.edge for e in events
                               if isinstance(e, (SpeedLimit, StopAndGo))))
    lanes = list(dict.fromkeys(f"{e.edge}_{e.lane}" for e in events
                               if isinstance(e, LaneClosure)))
    closures = [(f"{e.edge}_{e.lane}", e) for e in events if isinstance(e, LaneClosure)]
    state: dict[tuple[str, str], object] = {}
    out: list[tuple[int, str, str, object]] = []
    if not edges and not lanes:
        return out
    for k in range(n_steps):
        t = round(k * step_s, 9)        # the time Simulation.step has reached (same rounding)
        for edge in edges:
            want = edge_speed_limit(events, posted_mps, edge, t)
            if state.get(("speed", edge)) != want:
                state[("speed", edge)] = want
                out.append((k, "speed", edge, want))
        for lid in lanes:
            closed = any(e.begin_s <= t < e.end_s for i, e in closures if i == lid)
            if state.get(("closed", lid)) != closed:
                state[("closed", lid)] = closed
                out.append((k, "closed", lid, closed))
    return out


def events_additional_xml(changes, lanes_of_edge: dict[str, list[str]], step_s: float,
                          end_s: float) -> str:
    """A SUMO additional file holding :func:`event_changes`: one variableSpeedSign per
    edge (its lanes, one step per change) and one rerouter per closed lane (a
    closingLaneReroute disallowing all classes over each closed interval), times on
    the step grid. ``end_s``: when an interval still open at the end closes."""
    lines = ["<additional>"]
    speeds: dict[str, list[tuple[float, float]]] = {}
    closed: dict[str, list[list[float]]] = {}
    for k, kind, target, value in changes:
        t = round(k * step_s, 9)
        if kind == "speed":
            speeds.setdefault(target, []).append((t, value))
        elif value:
            closed.setdefault(target, []).append([t, end_s])
        elif closed.get(target):
            closed[target][-1][1] = t
    for edge, steps in speeds.items():
        lanes = " ".join(lanes_of_edge[edge])
        lines.append(f'    <variableSpeedSign id="vss_{edge}" lanes="{lanes}">')
        lines += [f'        <step time="{_xml_num(t)}" speed="{_xml_num(v)}"/>' for t, v in steps]
        lines.append("    </variableSpeedSign>")
    for lid, spans in closed.items():
        edge = lid.rsplit("_", 1)[0]
        lines.append(f'    <rerouter id="close_{lid}" edges="{edge}">')
        for t0, t1 in spans:
            lines.append(f'        <interval begin="{_xml_num(t0)}" end="{_xml_num(t1)}">')
            lines.append(f'            <closingLaneReroute id="{lid}" disallow="all"/>')
            lines.append("        </interval>")
        lines.append("    </rerouter>")
    lines.append("</additional>")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Incident:
    """A stopped vehicle: a ``vclass`` vehicle inserted at station ``s_m`` of the
    tunnel in ``lane`` at ``begin_s``, standing still for ``duration_s``."""

    lane: int
    s_m: float
    begin_s: float
    duration_s: float
    vclass: str = "car"


Event = SpeedLimit | LaneClosure | StopAndGo | Incident


@dataclass(frozen=True)
class Demand:
    """All traffic of one run: scripted vehicles, flows and congestion events."""

    vehicles: tuple[ScriptedVehicle, ...] = ()
    flows: tuple[Flow, ...] = ()
    events: tuple[Event, ...] = field(default=())
    # s a lane change takes (SUMO's continuous lane change, simulation.py): by default
    # the published average, simulation.LANE_CHANGE_DURATION_S (5 s; issue 14); 0: SUMO's
    # instantaneous change (a jump of one lane width in one 0.1 s step)
    lane_change_duration_s: float = 5.0

    def __post_init__(self):
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        object.__setattr__(self, "flows", tuple(self.flows))
        object.__setattr__(self, "events", tuple(self.events))

    # -- validation ----------------------------------------------------------------

    def validate(self, spec: TunnelSpec) -> None:
        """ValueError naming the entry and field for anything ``spec`` cannot carry."""
        d = self.lane_change_duration_s
        _check(isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d)
               and 0 <= d <= 60.0, "traffic", f"lane_change_duration_s must be a number in "
               f"[0, 60] s, got {d!r}")
        for i, v in enumerate(self.vehicles):
            w = f"traffic.vehicle[{i}]"
            _check_class(v.vclass, w)
            _check_time(v.depart_s, w, "depart_s")
            _check(isinstance(v.lane, int) and 0 <= v.lane < spec.lanes, w,
                   f"lane must be an integer in [0, {spec.lanes - 1}], got {v.lane!r}")
            _check(isinstance(v.speed_mps, (int, float)) and 0 < v.speed_mps <= 50, w,
                   f"speed_mps must be in (0, 50], got {v.speed_mps!r}")
            if v.leader is not None:
                _check(isinstance(v.leader, int) and 0 <= v.leader < i, w,
                       f"leader must index an earlier vehicle (0..{i - 1}), got {v.leader!r}")
                _check(v.gap_m is not None and v.gap_m > 0, w,
                       f"gap_m must be > 0 when a leader is given, got {v.gap_m!r}")
                _check(v.depart_pos_m is None and v.depart_station_m is None, w,
                       "depart_pos_m / depart_station_m are set by the leader and gap_m")
            else:
                _check(v.gap_m is None, w, "gap_m needs a leader")
                _check(v.depart_pos_m is None or v.depart_station_m is None, w,
                       "give depart_pos_m or depart_station_m, not both")
                if v.depart_pos_m is not None:
                    _check(0 < v.depart_pos_m <= spec.approach_m, w,
                           f"depart_pos_m is a position on the approach road, allowed: (0, "
                           f"{spec.approach_m}], got {v.depart_pos_m!r} (use depart_station_m "
                           f"to start inside the tunnel)")
        self._check_depart_speeds(spec)
        for i, f in enumerate(self.flows):
            w = f"traffic.flow[{i}]"
            _check_class(f.vclass, w)
            _check(isinstance(f.per_hour, (int, float)) and 0 <= f.per_hour <= MAX_FLOW_PER_HOUR,
                   w, f"per_hour must be in [0, {MAX_FLOW_PER_HOUR:g}], got {f.per_hour!r}")
            _check_time(f.begin_s, w, "begin_s")
            if f.end_s is not None:
                _check_end(f.end_s, f.begin_s, w)
            _check(all(len(p) == 2 for p in f.profile), w, "profile entries are (t_s, factor)")
            _check(all(isinstance(x, (int, float)) and math.isfinite(x) for p in f.profile
                       for x in p), w, "profile times and factors must be finite numbers")
            ts = [p[0] for p in f.profile]
            _check(ts == sorted(ts), w, "profile times must be increasing")
            for t in ts:
                _check_time(t, w, "profile time", minimum=-MAX_TIME_S)
            _check(all(p[1] >= 0 for p in f.profile), w, "profile factors must be >= 0")
            peak = f.per_hour * max([1.0] + [p[1] for p in f.profile])
            _check(peak <= MAX_FLOW_PER_HOUR, w,
                   f"per_hour * the profile's largest factor = {peak:g} veh/h; allowed: <= "
                   f"{MAX_FLOW_PER_HOUR:g} (README \"Bounds\")")
        for i, e in enumerate(self.events):
            w = f"traffic.event[{i}] ({type(e).__name__})"
            if isinstance(e, Incident):
                _check(isinstance(e.lane, int) and 0 <= e.lane < spec.lanes, w,
                       f"lane must be an integer in [0, {spec.lanes - 1}], got {e.lane!r}")
                _check(0 < e.s_m < spec.length_m, w,
                       f"s_m must be inside the tunnel (0, {spec.length_m}), got {e.s_m!r}")
                _check_time(e.begin_s, w, "begin_s")
                _check(isinstance(e.duration_s, (int, float)) and e.duration_s > 0, w,
                       f"duration_s must be > 0, got {e.duration_s!r}")
                _check_time(e.duration_s, w, "duration_s")
                _check_class(e.vclass, w)
                continue
            _check_edge(e.edge, w)
            _check_time(e.begin_s, w, "begin_s")
            _check_end(e.end_s, e.begin_s, w)
            if isinstance(e, SpeedLimit):
                _check(isinstance(e.speed_mps, (int, float))
                       and 0 < e.speed_mps <= MAX_SPEED_MPS, w,
                       f"speed_mps must be in (0, {MAX_SPEED_MPS:g}], got {e.speed_mps!r}")
            elif isinstance(e, LaneClosure):
                _check(isinstance(e.lane, int) and 0 <= e.lane < spec.lanes, w,
                       f"lane must be an integer in [0, {spec.lanes - 1}], got {e.lane!r}")
                _check(spec.lanes > 1, w, "cannot close the only lane")
            elif isinstance(e, StopAndGo):
                _check(0 < e.low_mps < e.high_mps <= MAX_SPEED_MPS, w,
                       f"need 0 < low_mps < high_mps <= {MAX_SPEED_MPS:g}")
                _check(e.period_s > 0, w, f"period_s must be > 0, got {e.period_s!r}")
                _check_time(e.period_s, w, "period_s")
                _check(0 < e.duty < 1, w, f"duty must be in (0, 1), got {e.duty!r}")
            else:
                raise ValueError(f"{w}: unknown event type")
        _incident_overlaps(self.events)
        _closures_leave_a_lane(self.events, spec.lanes)
        # scripted chains must fit on the road
        for i, st in enumerate(scripted_depart_stations(self.vehicles, spec)):
            length = vehicle_class(self.vehicles[i].vclass).length_m
            lo, hi = -spec.approach_m + length, spec.length_m - 1.0
            ok = (lo <= st < 0) or (length <= st <= hi)   # whole vehicle on one edge
            _check(ok, f"traffic.vehicle[{i}]",
                   f"its front would start at station {st:.1f} m (approach position "
                   f"{st + spec.approach_m:.1f} m); allowed: stations [{lo:.1f}, 0) on the "
                   f"approach road or [{length}, {hi:.1f}] in the tunnel (shorten the chain "
                   f"or lengthen approach_m)")

    # -- route file ------------------------------------------------------------------

    def insertions(self, duration_s: float, seed: int) -> list[tuple[float, str, str]]:
        """The flows' insertions before ``duration_s``: (depart_s, vehicle_id, vclass),
        sorted; Poisson by thinning, drawn from numpy's PCG64 with ``seed``."""
        rng = np.random.default_rng(seed)
        out = []
        for k, f in enumerate(self.flows):
            end = duration_s if f.end_s is None else min(f.end_s, duration_s)
            times = _poisson_times(rng, f, end)
            out.extend((float(t), f"flow{k}.{i}", f.vclass) for i, t in enumerate(times))
        out.sort()
        return out

    def routes_xml(self, spec: TunnelSpec, duration_s: float, seed: int) -> str:
        """The SUMO route file: vTypes, the one route, every vehicle sorted by depart
        (:meth:`departures` gives the same vehicles in the same order)."""
        self.validate(spec)
        lines = ["<routes>"]
        for c in VEHICLE_CLASSES.values():
            lines.append(_vtype_line(vtype_attributes(c)))
        # scripted vehicles: one vType each, a test driver holding the asked speed
        for i, v in enumerate(self.vehicles):
            c = vehicle_class(v.vclass)
            min_gap, tau = c.min_gap_m, c.tau_s
            if v.gap_m is not None:
                # Krauss keeps an equilibrium gap of about minGap + speed * tau; make
                # it 0.9 * gap_m so the follower holds the asked gap at the asked speed.
                min_gap = min(min_gap, 0.4 * v.gap_m)
                tau = min(tau, 0.5 * v.gap_m / v.speed_mps)
            attrs = vtype_attributes(
                c, id=f"script{i}", maxSpeed=float(v.speed_mps), sigma=0.0, speedDev=0.0,
                minGap=float(min_gap), tau=float(max(tau, 0.05)))
            lines.append(_vtype_line(attrs))
        lines.append(f'    <route id="{ROUTE_ID}" edges="{" ".join(EDGES)}"/>')
        lines.append('    <route id="tunnel_on" edges="tunnel departure"/>')
        lines.extend(row[2] for row in self._rows(spec, duration_s, seed))
        lines.append("</routes>")
        return "\n".join(lines) + "\n"

    def departures(self, spec: TunnelSpec, duration_s: float,
                   seed: int) -> list[tuple[int, str]]:
        """Every vehicle of the route file, in its order: (depart_ms, vehicle_id), the
        depart in SUMO's integer milliseconds (:func:`sumo_time_ms` of the written
        attribute). Nondecreasing in depart_ms, so SUMO ignores none."""
        return [(key[0], vid) for key, vid, _ in self._rows(spec, duration_s, seed)]

    def _rows(self, spec: TunnelSpec, duration_s: float, seed: int):
        """(sort key, vehicle id, XML) of every vehicle, sorted by the key
        (depart_ms, kind, index): the depart exactly as SUMO reads it back - SUMO
        ignores a vehicle departing before the one above it, comparing integer
        milliseconds, not the step grid -, ties broken by kind (scripted, flow,
        incident) then by the vehicle's index as a number (script9 before script10):
        deterministic, and a chain's leader is loaded before its followers."""
        stations = scripted_depart_stations(self.vehicles, spec)
        rows: list[tuple[tuple[int, int, tuple[int, ...]], str, str]] = []
        for i, v in enumerate(self.vehicles):
            depart = _xml_num(self._chain_depart(i))
            st = stations[i]
            route, pos = (ROUTE_ID, st + spec.approach_m) if st < 0 else ("tunnel_on", st)
            rows.append(((sumo_time_ms(depart), 0, (i,)), f"script{i}",
                         f'    <vehicle id="script{i}" type="script{i}" '
                         f'route="{route}" depart="{depart}" departLane="{v.lane}" '
                         f'departPos="{_xml_num(pos)}" departSpeed="{_xml_num(v.speed_mps)}"/>'))
        for t, vid, vclass in self.insertions(duration_s, seed):
            depart = f"{t:.1f}"
            k, n = vid[len("flow"):].split(".")
            rows.append(((sumo_time_ms(depart), 1, (int(k), int(n))), vid,
                         f'    <vehicle id="{vid}" type="{vclass}" route="{ROUTE_ID}" '
                         f'depart="{depart}" departLane="free" departSpeed="max"/>'))
        for i, e in enumerate(self.events):
            if isinstance(e, Incident):
                depart = _xml_num(e.begin_s)
                rows.append(((sumo_time_ms(depart), 2, (i,)), f"incident{i}",
                             f'    <vehicle id="incident{i}" type="{e.vclass}" route="tunnel_on" '
                             f'depart="{depart}" departLane="{e.lane}" departPos="{_xml_num(e.s_m)}" '
                             f'departSpeed="0">\n'
                             f'        <stop lane="tunnel_{e.lane}" endPos="{_xml_num(e.s_m)}" '
                             f'duration="{_xml_num(e.duration_s)}"/>\n    </vehicle>'))
        rows.sort(key=lambda r: r[0])
        return rows

    def _check_depart_speeds(self, spec: TunnelSpec) -> None:
        """SUMO refuses (a fatal error, mid-run) to insert a vehicle whose departSpeed
        is above its departure lane's speed limit at that moment: check each scripted
        vehicle against the limit of its departure edge (approach, or the tunnel when it
        starts inside) in the two steps around its depart (events included)."""
        if not self.vehicles or any(v.leader is not None and not (
                isinstance(v.leader, int) and 0 <= v.leader < i)
                for i, v in enumerate(self.vehicles)):
            return                      # a bad leader is reported by the field checks
        stations = scripted_depart_stations(self.vehicles, spec)
        # only speed events matter, each only on its own edge: index them once
        by_edge = {edge: [e for e in self.events if isinstance(e, (SpeedLimit, StopAndGo))
                          and e.edge == edge] for edge in ("approach", "tunnel")}
        step = DEPART_STEP_S
        for i, v in enumerate(self.vehicles):
            edge = "approach" if stations[i] < 0 else "tunnel"
            if not by_edge[edge] and v.speed_mps <= spec.speed_limit_mps:
                continue                # the posted limit holds all the time
            d = self._chain_depart(i)
            t0 = math.floor(d / step + 1e-9) * step
            limit = min(edge_speed_limit(by_edge[edge], spec.speed_limit_mps, edge, t)
                        for t in (max(t0 - step, 0.0), t0, d))
            _check(v.speed_mps <= limit + 1e-9, f"traffic.vehicle[{i}]",
                   f"speed_mps = {v.speed_mps!r} is above the speed limit of its departure "
                   f"edge {edge!r} at its depart ({limit:g} m/s at {d:g} s): SUMO refuses "
                   f"to insert it; allowed: <= {limit:g}")

    def _chain_depart(self, i: int) -> float:
        v = self.vehicles[i]
        while v.leader is not None:
            v = self.vehicles[v.leader]
        return float(v.depart_s)

    def asked_per_hour(self) -> float:
        """Flow asked for by the stochastic flows (mean, ignoring profiles), veh/h."""
        return float(sum(f.per_hour for f in self.flows))


def _xml_num(x: float) -> str:
    """A number as the route file writes it: repr (exact, round-trips), except that a
    subnormal (below 2.2e-308) is written as 0.0 - SUMO's parser (strtod, ERANGE)
    rejects it ("Invalid departure time") and no quantity here is that small."""
    x = float(x)
    return repr(0.0 if 0 < abs(x) < sys.float_info.min else x)


def sumo_time_ms(text: str) -> int:
    """The integer milliseconds SUMO makes of a time attribute ``text`` (seconds):
    TIME2STEPS(x) = (long long)(x * 1000 + 0.5), away from zero for x < 0
    (src/utils/common/SUMOTime.h). SUMO's route loader compares departs in these
    units ("Route file should be sorted by departure time, ignoring ..." when one
    is below the last) and inserts a vehicle at the first step at or after it."""
    x = float(text)
    return int(x * 1000.0 + (0.5 if x >= 0 else -0.5))


def _class_msg(name: str) -> str:
    return (f"vclass must be one of {', '.join(VEHICLE_CLASSES)}, got "
            f"{name!r}{nearest_name(str(name), VEHICLE_CLASSES)}")


def _vtype_line(attrs: dict[str, str]) -> str:
    return "    <vType " + " ".join(f'{k}="{v}"' for k, v in attrs.items()) + "/>"


def _rate_factor(profile, t: np.ndarray) -> np.ndarray:
    if not profile:
        return np.ones_like(t)
    ts = np.array([p[0] for p in profile], dtype=float)
    fs = np.array([p[1] for p in profile], dtype=float)
    return np.interp(t, ts, fs)


def _poisson_times(rng: np.random.Generator, f: Flow, end_s: float) -> np.ndarray:
    """Arrival times of a (possibly time-varying) Poisson process by thinning."""
    if f.per_hour <= 0 or end_s <= f.begin_s:
        return np.zeros(0)
    fmax = max([1.0] + [p[1] for p in f.profile]) if f.profile else 1.0
    lam = f.per_hour / 3600.0 * fmax
    span = end_s - f.begin_s
    n = rng.poisson(lam * span)
    t = np.sort(f.begin_s + rng.uniform(0.0, span, n))
    keep = rng.uniform(0.0, 1.0, n) < _rate_factor(f.profile, t) / fmax
    # SUMO inserts on the step grid; round to it here so the file says what runs
    return np.round(t[keep], 1)


def scripted_depart_stations(vehicles: Iterable[ScriptedVehicle], spec: TunnelSpec) -> list[float]:
    """Station of each scripted vehicle's front bumper at insertion, m (negative on
    the approach road). A chain's head defaults to 10 m before the entrance portal;
    a follower starts its gap behind its leader's rear bumper."""
    vehicles = list(vehicles)
    st: list[float] = []
    for v in vehicles:
        if v.leader is None or not (0 <= v.leader < len(st)):
            if v.depart_station_m is not None:
                st.append(float(v.depart_station_m))
            elif v.depart_pos_m is not None:
                st.append(float(v.depart_pos_m) - spec.approach_m)
            else:
                st.append(-10.0)
        else:
            lead = vehicles[v.leader]
            st.append(st[v.leader] - vehicle_class(lead.vclass).length_m - float(v.gap_m or 0))
    return st


# -- the paper's controlled scenarios (mmTunnel Section 3.1) -------------------------


def cars(n: int = 2, speed_mps: float = 60 / 3.6, headway_s: float = 4.0) -> tuple[ScriptedVehicle, ...]:
    """*Cars*: one or two cars, one per lane when two, the second ``headway_s`` later."""
    if n not in (1, 2):
        raise ValueError(f"cars: n must be 1 or 2, got {n!r}")
    return tuple(ScriptedVehicle("car", depart_s=i * headway_s, lane=i % 2, speed_mps=speed_mps)
                 for i in range(n))


def trucks(n: int = 3, speed_mps: float = 50 / 3.6, headway_s: float = 5.0) -> tuple[ScriptedVehicle, ...]:
    """*Trucks*: one to three trucks (box truck, tractor-trailer, flatbed), right lane
    first, ``headway_s`` apart."""
    if not 1 <= n <= 3:
        raise ValueError(f"trucks: n must be 1, 2 or 3, got {n!r}")
    kinds = ("box_truck", "tractor_trailer", "flatbed")
    return tuple(ScriptedVehicle(kinds[i], depart_s=i * headway_s, lane=(0, 1, 0)[i],
                                 speed_mps=speed_mps) for i in range(n))


def congestion(speed_mps: float = 8 / 3.6, gap_m: float = 1.5, lane: int = 0) -> tuple[ScriptedVehicle, ...]:
    """*Congestion*: two cars in one lane under 2 m apart below 10 km/h."""
    return (ScriptedVehicle("car", lane=lane, speed_mps=speed_mps),
            ScriptedVehicle("car", lane=lane, speed_mps=speed_mps, leader=0, gap_m=gap_m))


def occlusion(radar_at: str = "entrance", gap_m: float = 5.0, speed_mps: float = 50 / 3.6,
              lane: int = 0, truck: str = "box_truck") -> tuple[ScriptedVehicle, ...]:
    """*Occlusion*: a truck and a car in the same lane, the car ahead of the truck as
    seen from the radar (so the truck hides it), ``gap_m`` bumper to bumper.

    With the radar at the entrance (traffic moving away) the car leads; at the exit
    (traffic approaching) the car follows the truck.
    """
    if radar_at == "entrance":
        return (ScriptedVehicle("car", lane=lane, speed_mps=speed_mps),
                ScriptedVehicle(truck, lane=lane, speed_mps=speed_mps, leader=0, gap_m=gap_m))
    if radar_at == "exit":
        return (ScriptedVehicle(truck, lane=lane, speed_mps=speed_mps),
                ScriptedVehicle("car", lane=lane, speed_mps=speed_mps, leader=0, gap_m=gap_m))
    raise ValueError(f"occlusion: radar_at must be 'entrance' or 'exit', got {radar_at!r}")


#: The paper's public-tunnel class mix (mmTunnel Section 4.2), vehicles per hour.
PUBLIC_MIX_PER_HOUR = {"car": 448.0, "flatbed": 59.0, "box_truck": 82.0}


def public_flows(scale: float = 1.0, begin_s: float = 0.0) -> tuple[Flow, ...]:
    """Flows with the paper's public-tunnel class mix (448 cars, 59 flatbeds, 82 box
    trucks in an hour), scaled by ``scale``."""
    return tuple(Flow(c, r * scale, begin_s=begin_s) for c, r in PUBLIC_MIX_PER_HOUR.items())


def public_dense(scale: float = 2.5, bottleneck_mps: float = 5.0, close_lane: bool = True,
                 episodes: tuple[tuple[float, float], ...] = ((30.0, math.inf),)) -> Demand:
    """Dense public-tunnel traffic: the paper's class mix at ``scale`` times its rate
    (2.5 x 589 = 1473 veh/h asked), with congestion episodes made by a downstream
    bottleneck: during each (begin_s, end_s) the departure road's limit drops to
    ``bottleneck_mps`` and (``close_lane``) its left lane closes, so traffic merges
    near the exit and a queue backs up into the sensed stretch."""
    events: list[Event] = []
    for b, e in episodes:
        events.append(SpeedLimit("departure", bottleneck_mps, b, e))
        if close_lane:
            events.append(LaneClosure("departure", 1, b, e))
    return Demand(flows=public_flows(scale), events=tuple(events))
