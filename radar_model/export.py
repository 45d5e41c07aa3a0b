"""Export one frame's scene - tunnel facets, vehicle boxes, rays of the detected
paths - as GLB or PLY with trimesh, for any 3D viewer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .radar import Radar, RadarFrame


def frame_scene(radar: Radar, vehicles: np.ndarray, frame: RadarFrame,
                s_range: tuple[float, float] | None = None):
    """A trimesh.Scene: the tunnel (facets over ``s_range``, default all), one box per
    vehicle, and a polyline radar -> (specular point ->) scattering centre per
    detected path of ``frame`` (clutter has no path)."""
    import trimesh

    scene = trimesh.Scene()
    fac = radar.facets
    mesh = fac.to_trimesh()
    if s_range is not None:
        lo, hi = s_range
        seg_mid = 0.5 * (fac.seg_start_s[:-1] + fac.seg_start_s[1:])
        keep_facet = (seg_mid[fac.segment] >= lo) & (seg_mid[fac.segment] <= hi)
        mesh.update_faces(keep_facet[mesh.face_attributes["facet"]])
        mesh.remove_unreferenced_vertices()
    mesh.visual.face_colors = [180, 180, 190, 90]
    scene.add_geometry(mesh, geom_name="tunnel")
    for v in vehicles:
        box = trimesh.creation.box(extents=(v["length"], v["width"], v["height"]))
        T = trimesh.transformations.rotation_matrix(float(v["heading"]), [0, 0, 1])
        T[:3, 3] = [v["x"], v["y"], v["height"] / 2]
        box.apply_transform(T)
        box.visual.face_colors = [200, 60, 40, 255]
        scene.add_geometry(box, geom_name=f"vehicle {v['id']}")
    pts = frame.points[frame.points["order"] > 0]
    if len(pts):
        r = radar.xyz
        s = np.stack([pts["sx"], pts["sy"], pts["sz"]], axis=1)
        q = np.stack([pts["qx"], pts["qy"], pts["qz"]], axis=1)
        has_q = np.isfinite(q[:, 0])
        segs = [np.stack([np.broadcast_to(r, s[~has_q].shape), s[~has_q]], axis=1)]
        if has_q.any():
            segs.append(np.stack([np.broadcast_to(r, q[has_q].shape), q[has_q]], axis=1))
            segs.append(np.stack([q[has_q], s[has_q]], axis=1))
        path = trimesh.load_path(np.concatenate(segs))
        scene.add_geometry(path, geom_name="rays")
    return scene


def export_frame(path: str | Path, radar: Radar, vehicles: np.ndarray, frame: RadarFrame,
                 s_range: tuple[float, float] | None = None) -> Path:
    """Write the frame's scene to ``path`` (.glb or .ply, by suffix), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".ply"):
        raise ValueError(f"export path must end in .glb or .ply, got {path.name!r}")
    scene = frame_scene(radar, vehicles, frame, s_range)
    if suffix == ".ply":  # PLY holds one mesh: the tunnel and the boxes
        import trimesh
        meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
        data = trimesh.util.concatenate(meshes).export(file_type="ply")
    else:
        data = scene.export(file_type="glb")
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path
