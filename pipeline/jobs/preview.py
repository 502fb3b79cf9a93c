"""`sylva preview`: the stage in a pyvista window (or an off-screen image).

    sylva preview STAGE [--frame F] [--camera PRIM] [--screenshot PNG] [--view camera|overview]
                        [--impostors] [--res W H]

Each tree instance is a VTK volume (the smart volume mapper) of its own
prototype's grids: colour from the colour grid (display gamma), opacity
1 - exp(-gamma * density * spacing) per voxel at an opacity unit distance of
one voxel, so a ray's accumulated opacity is the tree's extinction (no
lighting). Meshes are drawn in their display colour; the sun is an arrow at
the forest's centre pointing at it. The `overview` adds the camera path over
the stage's frames and the frame's view frustum; the `camera` view looks
through the shot camera at the frame (so a screenshot shows the trees where a
render puts them). `--impostors` bakes and emits the frame (as `sylva emit`
does, under --bake-dir / --emit-dir) and shows its billboards with their view
textures instead of the volumes (and, in the overview, the shadow cards). In a window a slider steps through the frames.
Off screen (no display, or --screenshot) VTK renders through EGL or OSMesa,
whichever the installed VTK was built with.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

from sylva.errors import InputError
from sylva.io import framespec
from sylva.scene import scene_index
from sylva.tools import checks


def _rgba(grids) -> np.ndarray:
    """(N, 4) uint8 in VTK's point order (x fastest) of a prototype."""
    spacing = float(min(grids.spacing))
    alpha = 1.0 - np.exp(-grids.gamma * np.asarray(grids.density, np.float64) * spacing)
    rgb = np.clip(np.asarray(grids.color, np.float64), 0.0, 1.0) ** (1.0 / 2.2)
    out = np.concatenate([rgb, alpha[..., None]], axis=-1)
    return np.ascontiguousarray((np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(-1, 4, order="F"))


def _volume_data(grids):
    import pyvista as pv

    d = grids.density.shape
    img = pv.ImageData(dimensions=d, spacing=tuple(grids.spacing), origin=tuple(grids.origin))
    img.point_data["rgba"] = _rgba(grids)
    return img


def _mesh_data(mesh):
    import pyvista as pv

    tris = np.asarray(mesh.triangles, np.float64).reshape(-1, 3)
    faces = np.hstack([np.full((len(tris) // 3, 1), 3), np.arange(len(tris)).reshape(-1, 3)]).ravel()
    return pv.PolyData(tris, faces)


def _frustum(cam, distance: float):
    """Lines from the camera to the corners of its view at `distance`."""
    import pyvista as pv

    m = np.asarray(cam.to_world, np.float64)
    hx = cam.h_aperture / 2 / cam.focal_length * distance
    hy = cam.v_aperture / 2 / cam.focal_length * distance
    corners = [m[:3, :3] @ np.array([sx * hx, sy * hy, -distance]) + m[:3, 3]
               for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    pts = np.array([m[:3, 3], *corners])
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 2, 1, 2, 2, 2, 3, 2, 3, 4, 2, 4, 1]
    return pv.PolyData(pts, lines=np.array(lines))


def _plain(mesh):
    """A mesh without data arrays, so pyvista draws it in the colour given, not by its scalars."""
    mesh.clear_data()
    return mesh


def _forest_extent(scene):
    pts = []
    for k in range(len(scene.instances)):
        g = scene.prototypes[scene.instances.prototype[k]]
        lo, hi = g.local_box
        m = scene.instances.to_world[k]
        box = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pts.append((box @ m.T)[:, :3])
    if not pts:
        return np.zeros(3), 10.0
    pts = np.concatenate(pts)
    lo, hi = pts.min(0), pts.max(0)
    return 0.5 * (lo + hi), max(float(np.linalg.norm(hi - lo)) / 2, 1.0)


def _look_through(plotter, cam):
    m = np.asarray(cam.to_world, np.float64)
    eye, forward, up = m[:3, 3], -m[:3, 2], m[:3, 1]
    plotter.camera.position = tuple(eye)
    plotter.camera.focal_point = tuple(eye + forward * 10.0)
    plotter.camera.up = tuple(up)
    plotter.camera.view_angle = math.degrees(2 * math.atan(cam.v_aperture / 2 / cam.focal_length))
    plotter.camera.clipping_range = (max(cam.near, 1e-3), min(cam.far, 1e7))


def _impostor_quads(stage_path, frame, bake_dir, emit_dir, camera, resolution, settings):
    """Billboards and shadow cards of the frame, as `sylva emit` writes them."""
    from sylva.jobs import bake as bake_mod
    from sylva.jobs import emit as emit_mod

    stage = scene_index.open_stage(stage_path)
    path_frames = bake_mod.frames_of(stage, None)
    spec = ",".join(f"{f:g}" for f in sorted({*path_frames, frame}))
    bake_mod.bake(stage_path, spec, bake_dir=bake_dir, camera=camera, resolution=resolution, settings=settings,
                  out=lambda m: None, every_view=True)       # the preview draws every tree as an impostor
    _, clips = emit_mod.emit(stage_path, f"{frame:g}", bake_dir=bake_dir, emit_dir=emit_dir, camera=camera,
                             resolution=resolution, settings=settings, out=lambda m: None)
    st = emit_mod.open_with_bake(stage_path, bake_dir)
    st.GetSessionLayer().subLayerPaths.insert(0, str(clips))
    scene = scene_index.read_scene(st, frame, camera=camera, resolution=resolution, settings=settings)
    return scene.billboards, scene.shadow_cards


def _textured_quad(quad, textures: dict, exposure: np.ndarray):
    import pyvista as pv

    from sylva.io import imageio

    c, r, u = quad.centre, quad.right, quad.up
    pts = np.array([c - r + u, c + r + u, c + r - u, c - r - u])      # top left, clockwise
    poly = pv.PolyData(pts, faces=np.array([4, 0, 1, 2, 3]))
    poly.active_texture_coordinates = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)
    if quad.texture not in textures:
        chans, _ = imageio.read_exr(quad.texture)
        a = chans.get("A")
        rgb = np.stack([chans.get(k, a) for k in "RGB"], -1) if "R" in chans else np.zeros(a.shape + (3,))
        with np.errstate(divide="ignore", invalid="ignore"):
            straight = np.where(a[..., None] > 1e-4, rgb / np.maximum(a[..., None], 1e-4), 0.0)
        # radiance to the volumes' albedo display: a sunlit Lambert texel of albedo c shows c
        textures[quad.texture] = np.concatenate([np.clip(straight / exposure, 0, 1) ** (1 / 2.2), a[..., None]], -1)
    img = textures[quad.texture]
    h, w = img.shape[:2]
    u0, v0, u1, v1 = quad.uv_rect
    crop = img[int(round(v0 * h)):max(int(round(v1 * h)), int(round(v0 * h)) + 1),
               int(round(u0 * w)):max(int(round(u1 * w)), int(round(u0 * w)) + 1)]
    tex = pv.Texture((np.clip(crop, 0, 1) * 255).astype(np.uint8))     # pyvista takes row 0 as the top
    return poly, tex


def preview(stage_path, frame=None, *, camera=None, resolution=None, settings=None, screenshot=None,
            view="camera", impostors=False, bake_dir=None, emit_dir=None, off_screen=None, say=print):
    """Show (or, with screenshot, write) the stage at `frame`; returns the image (H, W, 3) uint8."""
    if view not in ("camera", "overview"):
        raise InputError(f"--view {view!r}: camera or overview")
    if screenshot is not None and Path(screenshot).suffix.lower() != ".png":
        raise InputError(f"--screenshot {screenshot}: a .png file")
    checks.resolution(resolution)
    if frame is not None and not math.isfinite(float(frame)):
        raise InputError(f"--frame {frame}: a finite time code")
    stage = scene_index.open_stage(stage_path)
    if frame is None:
        frame = stage.GetStartTimeCode() if stage.HasAuthoredTimeCodeRange() else 1.0
    frame = float(frame)
    scene = scene_index.read_scene(stage, frame, camera=camera, resolution=resolution, settings=settings)
    for note in scene.notes:       # e.g. a frame outside the stage's time range, a light it leaves out
        print(f"sylva preview: note: {note}", file=sys.stderr, flush=True)
    cam = scene.camera
    scale = min(1.0, 1280.0 / cam.width)
    size = (max(16, int(cam.width * scale)), max(16, int(cam.height * scale)))
    import pyvista as pv

    off = bool(screenshot) if off_screen is None else off_screen
    if not off and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise InputError("no display for a window: pass --screenshot PNG to render off screen")
    from vtkmodules.vtkCommonCore import vtkLogger

    level = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)    # VTK says when it falls back from X to EGL
    try:
        plotter = pv.Plotter(off_screen=off, window_size=size)
        if off:
            plotter.ren_win.Initialize()
    finally:
        vtkLogger.SetStderrVerbosity(level)
    plotter.set_background((0.55, 0.68, 0.88) if np.any(scene.sky > 0) else (0.0, 0.0, 0.0))
    data = {}
    for k in range(0 if impostors else len(scene.instances)):
        p = int(scene.instances.prototype[k])
        if p not in data:
            data[p] = _volume_data(scene.prototypes[p])
        vol = plotter.add_volume(data[p], scalars="rgba", mapper="smart", show_scalar_bar=False,
                                 opacity_unit_distance=float(min(scene.prototypes[p].spacing)),
                                 user_matrix=np.asarray(scene.instances.to_world[k], np.float64))
        opacity = vol.prop.GetScalarOpacity(0)
        opacity.RemoveAllPoints()
        opacity.AddPoint(0.0, 0.0)
        opacity.AddPoint(255.0, 1.0)
    for mesh in scene.meshes:
        plotter.add_mesh(_mesh_data(mesh), color=tuple(np.clip(mesh.color, 0, 1) ** (1 / 2.2)), lighting=False)
    centre, radius = _forest_extent(scene)
    arrow = pv.Arrow(start=tuple(centre + scene.sun.direction * radius * 0.6), direction=tuple(scene.sun.direction),
                     scale=radius * 0.3)
    plotter.add_mesh(arrow, color=(1.0, 0.85, 0.2), lighting=False)
    if impostors:
        out = Path(screenshot).resolve().parent if screenshot else Path(stage_path).resolve().parent
        quads = _impostor_quads(stage_path, frame, Path(bake_dir) if bake_dir else out / "bake",
                                Path(emit_dir) if emit_dir else out / "emit", camera, resolution, settings)
        textures = {}
        exposure = np.maximum(np.asarray(scene.sun.irradiance, np.float64) / np.pi + np.asarray(scene.sky), 1e-6)
        for q in quads[0]:
            poly, tex = _textured_quad(q, textures, exposure)
            plotter.add_mesh(poly, texture=tex, lighting=False)
        for q in quads[1] if view == "overview" else ():     # shadow cards face the sun, not the camera
            c, r, u = q.centre, q.right, q.up
            plotter.add_mesh(pv.PolyData(np.array([c - r + u, c + r + u, c + r - u, c - r - u]),
                                         faces=np.array([4, 0, 1, 2, 3])), color=(0.2, 0.2, 0.2), opacity=0.25,
                             style="wireframe")
    if view == "overview":
        frames = framespec.parse_frames(f"{stage.GetStartTimeCode():g}:{stage.GetEndTimeCode():g}") \
            if stage.HasAuthoredTimeCodeRange() else [frame]
        cams = scene_index.read_cameras(stage, frames, camera=camera, resolution=resolution, settings=settings)
        pts = np.array([c.position for c in cams])
        reach = max(radius, float(np.max(np.linalg.norm(pts - centre, axis=1))) if len(pts) else radius)
        if len(pts) > 1:
            plotter.add_mesh(_plain(pv.lines_from_points(pts).tube(radius=reach * 0.004)), color=(1.0, 1.0, 0.0),
                             lighting=False)
        plotter.add_mesh(_plain(_frustum(cam, radius * 0.5).tube(radius=reach * 0.003)), color=(1.0, 0.3, 0.3),
                         lighting=False, name="frustum")
        plotter.camera.focal_point = tuple(centre)
        plotter.camera.position = tuple(centre + np.array([1.0, -1.0, 0.8]) / np.linalg.norm([1, -1, 0.8]) * reach * 2.2)
        plotter.camera.up = (0.0, 0.0, 1.0)
        plotter.camera.view_angle = 30.0
        plotter.reset_camera_clipping_range()
    else:
        _look_through(plotter, cam)
    if not off and stage.HasAuthoredTimeCodeRange() and stage.GetEndTimeCode() > stage.GetStartTimeCode():
        def at(value):
            c = scene_index.read_cameras(stage, [float(round(value))], camera=camera, resolution=resolution,
                                         settings=settings)[0]
            if view == "camera":
                _look_through(plotter, c)
            else:
                plotter.add_mesh(_plain(_frustum(c, radius * 0.5).tube(radius=radius * 0.01)), color=(1.0, 0.3, 0.3),
                                 lighting=False, name="frustum")

        plotter.add_slider_widget(at, [stage.GetStartTimeCode(), stage.GetEndTimeCode()], value=frame,
                                  title="frame", fmt="%.0f")
    if screenshot:
        from sylva.io import imageio

        img = plotter.screenshot(None, return_img=True)[..., :3]
        imageio.write_png_pixels(screenshot, img)
        say(str(screenshot))
        plotter.close()
        return img
    plotter.show()
    return None
