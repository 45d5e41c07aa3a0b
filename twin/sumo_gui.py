"""SUMO's own view of a run: the radar and its sensing region as sumo-gui shapes, a
view settings file, and sumo-gui on the run directory's ``sumo/run.sumocfg``.

A run directory's ``sumo/`` folder (:data:`twin.rundir.SUMO_DIR`) holds SUMO's inputs
of the run, the .sumocfg SUMO saved from the run's own options and SUMO's FCD output
(sumo_networks.simulation). This module adds two files that only the GUI reads, so
``sumo -c run.sumocfg`` stays exactly the run's configuration:

- ``radar.add.xml``: a POI at the radar and a translucent polygon over its sensing
  region (stations ``near..far`` from the radar along the road, the tunnel's floor
  width), in the tunnel frame = SUMO's network frame;
- ``view.xml``: sumo-gui's view settings, centred on the sensing region, with a delay
  that plays 0.1 s steps at about real time.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from xml.sax.saxutils import quoteattr
from pathlib import Path

import numpy as np

from sumo_networks.network import sumo_binary, sumo_home
from sumo_networks.simulation import CONFIG_FILE, EVENTS_FILE, NET_FILE

from .rundir import SUMO_DIR, Region

RADAR_FILE, VIEW_FILE = "radar.add.xml", "view.xml"

#: sumo-gui's delay between steps, ms: 100 ms per 0.1 s step plays at about real time
GUI_DELAY_MS = 100


class GuiError(RuntimeError):
    """sumo-gui cannot be started here: one line saying why and what to do instead."""


def _shape(xy: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in xy)


def region_polygon(scn) -> np.ndarray:
    """The sensing region's footprint, (k, 2) tunnel-frame x, y, m: its stations (clipped
    to the tunnel, as the in-region rule has them) across the tunnel floor's width
    (twin.rundir.Region.footprint)."""
    half = scn.tunnel.floor_half_width_m
    return Region.of_scenario(scn).footprint(-half, half, num=60)


def radar_additional_xml(scn) -> str:
    """radar.add.xml: the radar (a POI, type "radar") and its sensing region (a polygon)."""
    pose = scn.radar_pose
    poly = region_polygon(scn)
    near, far = scn.algorithm.sensing_m
    return "\n".join([
        "<additional>",
        f'    <poly id="sensing_region" type="sensing region {near:g}-{far:g} m" '
        f'color="0,120,255,60" fill="1" layer="1" shape="{_shape(poly)}"/>',
        f'    <poi id="radar" type="radar, height {pose.z:.2f} m, yaw {pose.yaw:.3f} rad" '
        f'color="0,60,255" layer="10" x="{pose.x:.2f}" y="{pose.y:.2f}" width="4" height="4"/>',
        "</additional>", ""])


def view_xml(scn, net_file: Path) -> str:
    """view.xml: the viewport over the radar and its sensing region (their bounding
    box's centre, a zoom that shows it and a margin), the standard scheme, the delay."""
    import sumolib

    pose = scn.radar_pose
    box = np.vstack([region_polygon(scn), [[pose.x, pose.y]]])     # the region and the radar
    lo, hi = box.min(axis=0), box.max(axis=0)
    cx, cy = (lo + hi) / 2
    # sumo-gui's zoom is in percent of the view that shows the whole network: the
    # network's extent over the region's (plus 15 %), along the longer axis
    (x0, y0), (x1, y1) = sumolib.net.readNet(str(net_file)).getBBoxXY()
    zoom = 100.0 * max(x1 - x0, y1 - y0) / (1.15 * max(hi[0] - lo[0], hi[1] - lo[1]))
    lines = ["<viewsettings>",
             '    <scheme name="standard"/>',
             f'    <viewport x="{cx:.2f}" y="{cy:.2f}" zoom="{zoom:.1f}"/>',
             f'    <delay value="{GUI_DELAY_MS}"/>',
             "</viewsettings>", ""]
    return "\n".join(lines)


def write_gui_files(scn, folder: Path) -> None:
    """radar.add.xml and view.xml into a run's ``sumo/`` folder."""
    folder = Path(folder)
    (folder / RADAR_FILE).write_text(radar_additional_xml(scn))
    (folder / VIEW_FILE).write_text(view_xml(scn, folder / NET_FILE))


def sumo_folder(run_dir: Path) -> Path:
    """The ``sumo/`` folder of a run directory; GuiError (one line) when it has none."""
    folder = Path(run_dir) / SUMO_DIR
    if not (Path(run_dir) / "summary.json").exists():
        raise GuiError(f"{run_dir} is not a complete run directory (no summary.json)")
    if not (folder / CONFIG_FILE).exists():
        raise GuiError(f"{run_dir} has no {SUMO_DIR}/{CONFIG_FILE} (not a run directory of "
                       f"tunnel-twin run, or written before SUMO's files were kept)")
    return folder


def gui_command(run_dir: Path, settings: Path | None = None, quit_at_end: bool = False
                ) -> list[str]:
    """sumo-gui on the run's .sumocfg, with the radar shapes and the view settings."""
    folder = sumo_folder(run_dir)
    cmd = [str(sumo_binary("sumo-gui")), "-c", str(folder / CONFIG_FILE),
           "--window-size", "1600,700",
           "--additional-files", f"{folder / EVENTS_FILE},{folder / RADAR_FILE}",
           "--gui-settings-file", str(settings or folder / VIEW_FILE)]
    if quit_at_end:
        cmd += ["--start", "true", "--quit-on-end", "true"]
    return cmd


def check_display() -> None:
    """GuiError (one line) when no display is there for sumo-gui to open on (Linux)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise GuiError("--gui needs a display and DISPLAY is not set: run without --gui "
                       "and open sumo/run.sumocfg where there is one (tunnel-twin gui "
                       "RUN_DIR), or under a virtual one: xvfb-run tunnel-twin gui RUN_DIR "
                       "--snapshot view.png")


def open_gui(run_dir: Path, snapshot: Path | None = None, at_s: float | None = None) -> int:
    """Run sumo-gui on a run directory until it is closed; with ``snapshot``, start
    the simulation, save the view at ``at_s`` s to that file and quit at the end.
    Returns sumo-gui's exit status."""
    check_display()
    folder = sumo_folder(run_dir)
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(sumo_home()))
    if snapshot is None:
        return subprocess.run(gui_command(run_dir), env=env, check=False).returncode
    with tempfile.TemporaryDirectory() as tmp:   # the run's view, plus the snapshot
        settings = Path(tmp) / VIEW_FILE
        shot = (f'    <snapshot file={quoteattr(str(Path(snapshot).resolve()))} '
                f'time="{at_s or 0.0:g}"/>\n')
        settings.write_text((folder / VIEW_FILE).read_text()
                            .replace("</viewsettings>", shot + "</viewsettings>"))
        res = subprocess.run(gui_command(run_dir, settings, quit_at_end=True), env=env,
                             check=False, capture_output=True, text=True)
    if res.returncode != 0 or not Path(snapshot).exists():
        raise GuiError(f"sumo-gui did not save {snapshot} (exit {res.returncode}): "
                       f"{' '.join((res.stderr or res.stdout).split())[:300]}")
    return 0


__all__ = ["GuiError", "check_display", "gui_command", "open_gui", "radar_additional_xml",
           "region_polygon", "view_xml", "write_gui_files"]
