"""Small stages built in code for renderer tests."""
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom

from sylva.scene import authoring, fields


def box_asset(tmp: Path, name="box", n=9, spacing=0.25, value=1.0, color=(0.5, 0.5, 0.5), density=None):
    d = np.full((n, n, n), value, np.float32) if density is None else density.astype(np.float32)
    c = np.broadcast_to(np.asarray(color, np.float32), d.shape + (3,)).copy()
    path = fields.write_fields(tmp / f"{name}.npz", {"density": d, "color": c}, (0, 0, 0), (spacing,) * 3)
    return path, d.shape


def stage_with_volumes(tmp: Path, volumes, eye, target, *, sun=(0.0, 0.0, 1.0), sun_intensity=1.0,
                       sky=(0, 0, 0), ground=False, res=(33, 33), focal=50.0, aperture=2.0, gamma=1.0,
                       ground_size=100.0):
    """volumes: list of (field file, xform 4x4 row-major Gf matrix or None)."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.Xform.Define(stage, "/World")
    for i, (path, dims, xf) in enumerate(volumes):
        lo = np.zeros(3)
        hi = (np.asarray(dims) - 1) * 0.25
        vol = authoring.define_volume_tree(stage, f"/World/V{i}", str(path), (lo, hi), gamma)
        if xf is not None:
            UsdGeom.Xformable(vol).AddTransformOp().Set(xf)
    if ground:
        from pxr import UsdGeom as G

        g = G.Mesh.Define(stage, "/World/Ground")
        h = ground_size / 2
        g.CreatePointsAttr([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)])
        g.CreateFaceVertexCountsAttr([4])
        g.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        g.CreateDisplayColorAttr([Gf.Vec3f(1, 1, 1)])
    from pxr import UsdLux

    s = UsdLux.DistantLight.Define(stage, "/Sun")
    s.CreateIntensityAttr(sun_intensity)
    s.CreateNormalizeAttr(True)      # the intensity is the irradiance
    to_sun = np.asarray(sun, float) / np.linalg.norm(sun)
    s.AddTransformOp().Set(authoring.look_at((0, 0, 0), -to_sun).SetTranslateOnly(Gf.Vec3d(0, 0, 0)))
    if any(sky):
        d = UsdLux.DomeLight.Define(stage, "/Sky")
        d.CreateColorAttr(Gf.Vec3f(*sky))
    authoring.define_camera(stage, "/Cam", {Usd.TimeCode.Default(): authoring.look_at(eye, target)},
                            focal_length=focal, horizontal_aperture=aperture, vertical_aperture=aperture)
    authoring.define_render_settings(stage, "/Cam", res, str(tmp / "out.####.exr"))
    return stage


def layer_over(path, out, edit):
    """out: a stage whose root layer sublayers the stage file `path` (its time
    range, up axis, units and render settings copied), edited by edit(stage)."""
    stage = Usd.Stage.CreateNew(str(out))
    src = Usd.Stage.Open(str(path))
    stage.GetRootLayer().subLayerPaths.append(str(path))
    for key in ("startTimeCode", "endTimeCode", "upAxis", "metersPerUnit", "renderSettingsPrimPath"):
        if src.GetRootLayer().pseudoRoot.HasInfo(key):
            stage.GetRootLayer().pseudoRoot.SetInfo(key, src.GetRootLayer().pseudoRoot.GetInfo(key))
    edit(stage)
    stage.GetRootLayer().Save()
    return out
