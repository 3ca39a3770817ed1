"""Pictures that explain a scene better than numbers: pyvista offscreen renders (PNG)."""

import os
from pathlib import Path

import numpy as np

from meshprep.infra.atomic import atomic_path

if not os.environ.get("DISPLAY"):
    # offscreen through EGL (Mesa): no X server needed, and none is tried
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _pv_mesh(mesh):
    import pyvista as pv

    faces = np.hstack([np.full((mesh.n_faces, 1), 3), mesh.faces]).ravel()
    poly = pv.PolyData(mesh.vertices, faces)
    if mesh.albedo is not None:
        from meshprep.runtime.evaluate import display

        poly.point_data["rgb"] = (display(mesh.albedo, 0.0) * 255).astype(np.uint8)  # linear albedo to sRGB
    return poly


def _save(plotter, path):
    with atomic_path(path) as tmp:
        png = Path(tmp).with_suffix(".png")
        plotter.screenshot(str(png))
        png.replace(tmp)
    plotter.close()
    return path


def _room_actors(plotter, scene, reach, opacity=0.9):
    import pyvista as pv

    box = pv.Box(bounds=(scene.room.min[0], scene.room.max[0], scene.room.min[1], scene.room.max[1],
                         scene.room.min[2], scene.room.max[2]))
    plotter.add_mesh(box, style="wireframe", color="red", line_width=3)
    c = scene.room.center
    colours = ["deepskyblue", "orange", "lime", "magenta"]
    for i, w in enumerate(scene.windows):
        corners = w.corners()
        quad = pv.PolyData(corners, np.array([4, 0, 1, 2, 3]))
        colour = colours[i % len(colours)]
        plotter.add_mesh(quad, color=colour, opacity=opacity)
        # the view frustum from the room's centre through the window
        far = c + (corners - c) * reach / np.linalg.norm(corners - c, axis=1, keepdims=True).mean()
        for a, b in zip(corners, far):
            plotter.add_mesh(pv.Line(c, b), color=colour, line_width=2)
        plotter.add_point_labels([w.center - min(1.5, w.height) * w.normal], [w.name], font_size=14, text_color=colour,
                                 shape_opacity=0.3, always_visible=True)


def scene_overview(path, scene, meshes, size=(1600, 1000), title=None):
    """Render ``meshes`` (list of Mesh) with the room box, its windows and their view
    frusta from the room's centre, from above the room's shoulder, to ``path`` (PNG)."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white", top="lightsteelblue")
    for m in meshes:
        poly = _pv_mesh(m)
        if "rgb" in poly.point_data:
            plotter.add_mesh(poly, scalars="rgb", rgb=True, smooth_shading=False)
        else:
            plotter.add_mesh(poly, color="tan")
    temple_center = np.array([0.0, 0.0, 6.0])
    reach = float(np.linalg.norm(temple_center - scene.room.center)) * 1.15
    _room_actors(plotter, scene, reach)
    c = scene.room.center
    away = (c - temple_center)
    away[2] = 0
    away /= np.linalg.norm(away)
    plotter.camera.position = tuple(c + away * 45 + np.array([0, 0, 38]))
    plotter.camera.focal_point = tuple((c + temple_center) / 2)
    plotter.camera.up = (0, 0, 1)
    plotter.camera.view_angle = 50
    if title:
        plotter.add_text(title, font_size=12, color="black")
    return _save(plotter, path)


def layout_picture(path, scene, mesh, size=(1400, 900)):
    """The model, the room box, its windows and their view frusta, seen from above and behind
    the room (framed on the model and the room whatever their size): where ``meshprep init``
    placed the viewer."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white", top="lightsteelblue")
    poly = _pv_mesh(mesh)
    if "rgb" in poly.point_data:
        plotter.add_mesh(poly, scalars="rgb", rgb=True, smooth_shading=False)
    else:
        plotter.add_mesh(poly, color="tan")
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    model_centre = 0.5 * (lo + hi)
    c = scene.room.center
    reach = float(np.linalg.norm(model_centre - c)) + 0.5 * float(np.linalg.norm(hi - lo))
    _room_actors(plotter, scene, reach, opacity=0.35)
    away = c - model_centre
    away[2] = 0
    away = away / max(float(np.linalg.norm(away)), 1e-12)
    span = max(reach, 1e-6)
    plotter.camera.position = tuple(c + away * 0.6 * span + np.array([0, 0, 0.7 * span]))
    plotter.camera.focal_point = tuple(0.5 * (c + model_centre))
    plotter.camera.up = (0, 0, 1)
    plotter.camera.view_angle = 55
    plotter.camera.clipping_range = (1e-3 * span, 10 * span)
    plotter.add_text("meshprep init: the model, the room box (red), the window and its view", font_size=11,
                     color="black")
    return _save(plotter, path)


def window_view(path, scene, meshes, window_index=0, eye=None, size=(512, 384)):
    """What the room sees through one window from ``eye`` (the room's centre by default):
    a pinhole camera at the eye aimed at the window's centre, covering its angle."""
    import pyvista as pv

    w = scene.windows[window_index]
    eye = scene.room.center if eye is None else np.asarray(eye, float)
    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white", top="skyblue")
    for m in meshes:
        poly = _pv_mesh(m)
        plotter.add_mesh(poly, scalars="rgb", rgb=True) if "rgb" in poly.point_data else plotter.add_mesh(poly)
    plotter.camera.position = tuple(eye)
    plotter.camera.focal_point = tuple(w.center)
    plotter.camera.up = tuple(np.asarray(w.v) / w.height)
    d = float(np.linalg.norm(w.center - eye))
    plotter.camera.view_angle = float(np.degrees(2 * np.arctan(0.5 * w.height / d)))
    plotter.camera.clipping_range = (0.05, 2000)
    return _save(plotter, path)


def sky_contact_sheet(path, images, labels, columns=8, exposure_stops=-8.0):
    """Tone-mapped thumbnails of a day of sky probes in one PNG (fixed exposure, so the
    day's brightening and dimming shows; the sun disc clips)."""
    import imagecodecs

    from meshprep.runtime.evaluate import display

    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    sheet = np.full((rows * (h + 4) + 4, columns * (w + 4) + 4, 3), 255, np.uint8)
    for k, image in enumerate(images):
        r, c = divmod(k, columns)
        y0, x0 = 4 + r * (h + 4), 4 + c * (w + 4)
        sheet[y0:y0 + h, x0:x0 + w] = (display(image, exposure_stops) * 255 + 0.5).astype(np.uint8)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(imagecodecs.png_encode(sheet))
    return path


def buffers_picture(path, buffers, size=(1400, 900)):
    """Every buffer in its own colour, from above at an angle."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")
    rng = np.random.default_rng(7)
    for k, b in enumerate(buffers):
        plotter.add_mesh(_pv_mesh(type(b.mesh)(b.mesh.vertices, b.mesh.faces)), color=rng.random(3))
    plotter.add_text(f"{len(buffers)} buffers", font_size=12, color="black")
    # aim where most buffers are (a large ground would otherwise fill the view)
    centres = np.array([b.mesh.vertices.mean(axis=0) for b in buffers])
    focus = np.median(centres, axis=0)
    spread = float(np.percentile(np.linalg.norm(centres - focus, axis=1), 50)) + 1e-6
    eye = focus + np.array([-1.0, -1.2, 0.9]) * 3.5 * spread
    plotter.camera_position = [tuple(eye), tuple(focus), (0.0, 0.0, 1.0)]
    return _save(plotter, path)


def split_picture(path, fine, labels, report, size=(1400, 900)):
    """The subdivided filler ``fine`` coloured by what became of each face (``labels``)."""
    import pyvista as pv

    max_edge = report["max_edge_m"]
    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")
    poly = _pv_mesh(type(fine)(fine.vertices, fine.faces))
    names = ["kept", "on the scan", "inside the scan", "intersecting"]
    colours = np.array([[60, 140, 230], [190, 190, 190], [240, 150, 40], [225, 40, 40]], np.uint8)
    poly.cell_data["rgb"] = colours[labels]
    plotter.add_mesh(poly, scalars="rgb", rgb=True, preference="cell")
    plotter.add_legend([[f"{n} ({int((labels == k).sum())})", colours[k] / 255] for k, n in enumerate(names)],
                       bcolor="white", face="rectangle", size=(0.22, 0.16))
    plotter.add_text(f"split: {report['input_triangles']} -> {report['output_triangles']} triangles, "
                     f"max edge {max_edge:.3g} m", font_size=10, color="black")
    plotter.camera_position = "iso"
    plotter.reset_camera()
    return _save(plotter, path)


def lod_picture(path, scene, out_mesh, report, size=(1600, 1000)):
    """The simplified scene as a wireframe coloured by band, with the room."""
    import pyvista as pv

    from meshprep.lod.bands import face_room_distance

    dist = face_room_distance(out_mesh, scene.room)
    limits = np.array([b["distance_m"][0] for b in report["bands"]] + [np.inf])
    band = np.clip(np.searchsorted(limits, dist, side="right") - 1, 0, len(limits) - 2)
    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")
    poly = _pv_mesh(type(out_mesh)(out_mesh.vertices, out_mesh.faces))
    poly.cell_data["band"] = band
    plotter.add_mesh(poly, scalars="band", cmap="viridis", show_edges=True, edge_color="#333333",
                     line_width=0.3, scalar_bar_args={"title": "band"})
    _room_actors(plotter, scene, 80.0)
    rows = [f"band {b['band']} {b['distance_m'][0]:.0f}-{b['distance_m'][1]:.0f} m: {b['triangles_in']:,} -> "
            f"{b['triangles_out']:,}, Hausdorff {b.get('hausdorff_m', float('nan')) * 100:.2f} cm"
            for b in report["bands"]]
    plotter.add_text("\n".join([f"lod: {report['input_triangles']:,} -> {report['output_triangles']:,} triangles"] + rows),
                     font_size=9, color="black")
    c = scene.room.center
    plotter.camera.position = tuple(c + np.array([-30.0, 30.0, 45.0]))
    plotter.camera.focal_point = (0.0, 0.0, 5.0)
    plotter.camera.up = (0, 0, 1)
    return _save(plotter, path)


#: colours of kept faces and of each cull pass's removals
CULL_COLOURS = {"kept": (200, 200, 200), "backface": (70, 110, 230), "shaft": (240, 160, 40), "occluded": (225, 45, 45)}


def cull_picture(path, scene, mesh, result, size=(2400, 820)):
    """Three panels: the faces coloured by the pass that removed them seen from behind the
    room, the same from above, and a heat map of how often sampling rays hit each face."""
    import pyvista as pv

    from meshprep.cull import PASSES

    names = ["kept"] + list(PASSES)
    colours = np.array([CULL_COLOURS[n] for n in names], np.uint8)
    label = result.removed_by.astype(np.int64) + 1  # 0 kept
    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, shape=(1, 3), window_size=list(size), border=False)
    c = scene.room.center
    # aim at what the room sees (a large ground would otherwise pull the view away)
    kept_centroids = mesh.triangles()[result.kept].mean(axis=1) if result.kept.any() else mesh.vertices
    focus = np.median(kept_centroids, axis=0)
    reach = float(np.linalg.norm(focus - c))
    toward = focus - c
    toward[2] = 0
    toward /= max(np.linalg.norm(toward), 1e-9)
    base = _pv_mesh(type(mesh)(mesh.vertices, mesh.faces))
    counts = {n: int((label == k).sum()) for k, n in enumerate(names)}
    for col, (title, camera) in enumerate([
            ("from behind the room", [tuple(c - toward * 0.25 * reach + np.array([0, 0, 0.12 * reach])),
                                      tuple(c + toward * reach), (0, 0, 1)]),
            ("from above", None)]):
        plotter.subplot(0, col)
        plotter.set_background("white")
        poly = base.copy()
        poly.cell_data["rgb"] = colours[label]
        plotter.add_mesh(poly, scalars="rgb", rgb=True, preference="cell")
        _room_actors(plotter, scene, 0.6 * reach)
        if camera is None:  # straight down on what the room sees, and the room, a tenth of their span around
            lo = np.minimum(np.percentile(kept_centroids, 1, axis=0), scene.room.min)
            hi = np.maximum(np.percentile(kept_centroids, 99, axis=0), scene.room.max)
            margin = 0.1 * max(float(np.max(hi - lo)), 1e-6)  # was 2 m: a 0.66 m object was a speck
            lo, hi = lo - margin, hi + margin
            plotter.view_xy()
            plotter.reset_camera(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
        else:
            plotter.camera_position = camera
            plotter.camera.view_angle = 60
        plotter.add_text(title, font_size=10, color="black")
        if col == 0:
            words = {"kept": "kept (grey)", "backface": "back-facing (blue)", "shaft": "outside the shafts (orange)",
                     "occluded": "occluded (red)"}
            plotter.add_text("\n".join(f"{words[n]}: {counts[n]:,}" for n in names), position="upper_right",
                             font_size=9, color="black")
    plotter.subplot(0, 2)
    plotter.set_background("white")
    kept_mesh, face_src, _ = mesh.submesh(result.kept)
    heat = _pv_mesh(type(mesh)(kept_mesh.vertices, kept_mesh.faces))
    heat.cell_data["log10 hits"] = np.log10(1.0 + result.hits[face_src])
    plotter.add_mesh(heat, scalars="log10 hits", cmap="inferno", preference="cell",
                     scalar_bar_args={"title": "log10(1 + rays that hit the face)", "color": "black"})
    _room_actors(plotter, scene, 0.6 * reach)
    plotter.camera_position = [tuple(c - toward * 0.25 * reach + np.array([0, 0, 0.12 * reach])),
                               tuple(c + toward * reach), (0, 0, 1)]
    plotter.camera.view_angle = 60
    r = result.report
    plotter.add_text(f"kept faces by sampling hits ({r['sampling']['rays']:,} rays; ring +{r['ring']['added']:,})",
                     font_size=10, color="black")
    return _save(plotter, path)
