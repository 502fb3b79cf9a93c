"""Authoring Sylva data in USD: tree assets, forests, shots, render settings.

Used by sample_stages/build.py and by tests that build stages in code. Stages
are Z-up, one world unit a metre. Every layer is written by USD's own save,
which writes to a temporary file and renames.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdVol, Vt

from sylva.io import files
from sylva.scene import fields, trees

RENDER_SETTINGS = "/Render/Settings"


def new_layer_stage(path: Path, default_prim: str | None = None) -> Usd.Stage:
    """A new stage whose root layer is written beside `path` under a temporary
    name (so relative references resolve as they will), for save_layer_stage."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = files.temporary(path)
    tmp.unlink()
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    if default_prim:
        stage.SetDefaultPrim(stage.DefinePrim(f"/{default_prim}", "Xform"))
    return stage


def save_layer_stage(stage: Usd.Stage, path: Path) -> Path:
    """Save a new_layer_stage and rename it to `path` (an interrupted write
    leaves the previous file, never a partial one)."""
    layer = stage.GetRootLayer()
    try:
        if not layer.Save():
            raise OSError(f"cannot write {path}")
        os.chmod(layer.realPath, 0o644)
        os.replace(layer.realPath, path)
    except BaseException:
        Path(layer.realPath).unlink(missing_ok=True)
        raise
    return Path(path)


def define_volume_tree(stage: Usd.Stage, path: str, field_file: str, bounds,
                       gamma: float = 4.0, fmt: str = "auto") -> UsdVol.Volume:
    """A Volume with SylvaVolumeTreeAPI whose density and colour fields read
    field_file: SylvaTextureAsset prims reading arrays 'density' and 'color'
    (.vti, .npz), or for a .vdb OpenVDBAsset prims reading grids 'density' and
    'Cd' through relationships field:density and field:Cd, as Houdini's USD
    export names them."""
    vol = UsdVol.Volume.Define(stage, path)
    prim = vol.GetPrim()
    prim.ApplyAPI("SylvaVolumeTreeAPI")
    prim.GetAttribute("sylva:gamma").Set(float(gamma))
    lo, hi = bounds
    vol.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    openvdb = fmt == "vdb" or (fmt == "auto" and str(field_file).lower().endswith(".vdb"))
    for name, role in (("density", "none"), ("color", "Color")):
        if openvdb:
            name = fields.VDB_NAMES.get(name, name)
            asset = UsdVol.OpenVDBAsset.Define(stage, f"{path}/{name}")
            asset.CreateFilePathAttr(Sdf.AssetPath(field_file))
            asset.CreateFieldNameAttr(name)
            asset.CreateFieldDataTypeAttr("float" if name == "density" else "float3")
            if role != "none":
                asset.CreateVectorDataRoleHintAttr(role)
            vol.CreateFieldRelationship(name, asset.GetPath())
            continue
        asset = stage.DefinePrim(f"{path}/{name}", "SylvaTextureAsset")
        asset.GetAttribute("filePath").Set(Sdf.AssetPath(field_file))
        asset.GetAttribute("fieldName").Set(name)
        asset.GetAttribute("format").Set(fmt)
        asset.GetAttribute("fieldDataType").Set("float" if name == "density" else "float3")
        if role != "none":
            asset.GetAttribute("vectorDataRoleHint").Set(role)
        vol.CreateFieldRelationship(name, asset.GetPath())
    return vol


def write_tree_asset(root: Path, name: str, spec: trees.TreeSpec, gamma: float = 4.0, fmt: str = "vti") -> Path:
    """assets/trees/<name>/: <name>.usda (component, payload), <name>.payload.usda, <name>.<fmt>."""
    return write_volume_asset(root, name, trees.generate(spec), spec.origin, (spec.spacing,) * 3, gamma,
                              {"sylva:species": spec.species, "sylva:seed": spec.seed}, fmt)


def write_volume_asset(root: Path, name: str, grids: dict, origin, spacing, gamma: float = 4.0,
                       info: dict | None = None, fmt: str = "vti") -> Path:
    """<root>/<name>/: <name>.usda (a component with assetInfo and a payload),
    <name>.payload.usda (the Volume with SylvaVolumeTreeAPI) and <name>.<fmt>
    (vti, npz: arrays 'density' and 'color'; vdb: grids 'density' and 'Cd'; values
    on points from origin by spacing)."""
    folder = Path(root) / name
    fields.write_fields(folder / f"{name}.{fmt}", grids, origin, spacing)
    lo = np.asarray(origin, np.float64)
    hi = lo + (np.asarray(grids["density"].shape) - 1) * np.asarray(spacing, np.float64)

    payload = new_layer_stage(folder / f"{name}.payload.usda", name)
    define_volume_tree(payload, f"/{name}/volume", f"./{name}.{fmt}", (lo, hi), gamma)
    payload.WriteFallbackPrimTypes()
    save_layer_stage(payload, folder / f"{name}.payload.usda")

    asset = new_layer_stage(folder / f"{name}.usda", name)
    prim = asset.GetDefaultPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
    Usd.ModelAPI(prim).SetAssetInfo({
        "identifier": Sdf.AssetPath(f"./{name}.usda"), "name": name, "version": "1", **(info or {})})
    prim.GetPayloads().AddPayload(f"./{name}.payload.usda")
    UsdGeom.ModelAPI(prim).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    return save_layer_stage(asset, folder / f"{name}.usda")


def write_forest_layout(path: Path, prototypes: dict[str, str], positions, orientations_deg,
                        scales, proto_indices, **forest) -> Path:
    """A PointInstancer with SylvaForestAPI whose prototypes reference tree assets.

    prototypes maps a name to the asset file path relative to `path`.
    orientations_deg are rotations about +z, in degrees.
    """
    stage = new_layer_stage(Path(path))
    inst = UsdGeom.PointInstancer.Define(stage, "/Forest")
    stage.SetDefaultPrim(inst.GetPrim())
    Usd.ModelAPI(inst.GetPrim()).SetKind(Kind.Tokens.assembly)
    prim = inst.GetPrim()
    prim.ApplyAPI("SylvaForestAPI")
    for key, value in forest.items():
        prim.GetAttribute(f"sylva:forest:{key}").Set(value)
    protos = UsdGeom.Scope.Define(stage, "/Forest/Prototypes")
    targets = []
    for name, asset in prototypes.items():
        p = stage.DefinePrim(protos.GetPath().AppendChild(name), "Xform")
        p.GetReferences().AddReference(asset)
        targets.append(p.GetPath())
    inst.CreatePrototypesRel().SetTargets(targets)
    inst.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in positions]))
    quats = []
    for deg in orientations_deg:
        h = math.radians(float(deg)) / 2
        quats.append(Gf.Quath(math.cos(h), 0.0, 0.0, math.sin(h)))
    inst.CreateOrientationsAttr(Vt.QuathArray(quats))
    inst.CreateScalesAttr(Vt.Vec3fArray([Gf.Vec3f(float(s), float(s), float(s)) for s in scales]))
    inst.CreateProtoIndicesAttr(Vt.IntArray([int(i) for i in proto_indices]))
    return save_layer_stage(stage, Path(path))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> Gf.Matrix4d:
    """Camera-to-world matrix of a camera at eye looking at target (camera -Z forward, +Y up).

    Plain float arithmetic, not numpy's BLAS-backed norms, so the same inputs
    give the same bits on every machine (the committed sample is byte-compared)."""
    def unit(v):
        n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        return (v[0] / n, v[1] / n, v[2] / n)

    def cross(a, b):
        return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])

    eye, target, up = (tuple(float(c) for c in v) for v in (eye, target, up))
    back = unit((eye[0] - target[0], eye[1] - target[1], eye[2] - target[2]))
    if abs(back[0] * up[0] + back[1] * up[1] + back[2] * up[2]) > 0.999:
        up = (0.0, 1.0, 0.0)
    right = unit(cross(up, back))
    cam_up = cross(back, right)
    m = Gf.Matrix4d(1.0)
    for row, vec in enumerate((right, cam_up, back, eye)):
        m.SetRow(row, Gf.Vec4d(*vec, 1.0 if row == 3 else 0.0))
    return m


def define_camera(stage: Usd.Stage, path: str, keys: dict[float, Gf.Matrix4d], focal_length=35.0,
                  horizontal_aperture=36.0, vertical_aperture=20.25, clipping=(0.1, 10000.0)):
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateFocalLengthAttr(float(focal_length))
    cam.CreateHorizontalApertureAttr(float(horizontal_aperture))
    cam.CreateVerticalApertureAttr(float(vertical_aperture))
    cam.CreateClippingRangeAttr(Gf.Vec2f(*clipping))
    op = cam.AddTransformOp()
    for t, m in keys.items():
        op.Set(m, Usd.TimeCode(t))
    return cam


def sun_rotation(azimuth_deg: float, elevation_deg: float) -> Gf.Matrix4d:
    """Rotation whose -Z (the DistantLight's emission) points away from the sun."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    to_sun = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    return look_at((0, 0, 0), -to_sun).SetTranslateOnly(Gf.Vec3d(0, 0, 0))


def define_environment(stage: Usd.Stage, sun_azimuth=220.0, sun_elevation=35.0, sun_intensity=10.0,
                       sky_color=(0.55, 0.68, 0.88), ground_size=400.0,
                       ground_color=(0.28, 0.30, 0.16)):
    """Ground mesh (z = 0), the fixed sun (DistantLight, normalised: its
    intensity is the irradiance on a plane facing it) and the sky (a constant
    DomeLight: its colour is the radiance from every direction)."""
    UsdGeom.Xform.Define(stage, "/World")
    ground = UsdGeom.Mesh.Define(stage, "/World/Ground")
    h = ground_size / 2
    ground.CreatePointsAttr([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    ground.CreateNormalsAttr([(0, 0, 1)] * 4)
    ground.CreateExtentAttr([(-h, -h, 0), (h, h, 0)])
    ground.CreateDisplayColorAttr([Gf.Vec3f(*ground_color)])
    UsdGeom.Xform.Define(stage, "/Lights")
    sun = UsdLux.DistantLight.Define(stage, "/Lights/Sun")
    sun.CreateIntensityAttr(float(sun_intensity))
    sun.CreateColorAttr(Gf.Vec3f(1.0, 0.96, 0.88))
    sun.CreateAngleAttr(0.53)
    sun.CreateNormalizeAttr(True)
    sun.AddTransformOp().Set(sun_rotation(sun_azimuth, sun_elevation))
    sky = UsdLux.DomeLight.Define(stage, "/Lights/Sky")
    sky.CreateColorAttr(Gf.Vec3f(*sky_color))
    sky.CreateIntensityAttr(1.0)


def define_render_settings(stage: Usd.Stage, camera: str, resolution, product_name: str):
    """UsdRenderSettings with one EXR product of colour, alpha and depth vars."""
    UsdGeom.Scope.Define(stage, "/Render")
    settings = UsdRender.Settings.Define(stage, RENDER_SETTINGS)
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreateCameraRel().SetTargets([camera])
    product = UsdRender.Product.Define(stage, "/Render/Products/beauty")
    product.CreateProductNameAttr(product_name)
    product.CreateProductTypeAttr("raster")
    vars_ = []
    for name, dtype, source in (("color", "color3f", "color"), ("alpha", "float", "alpha"),
                                ("depth", "float", "depth")):
        var = UsdRender.Var.Define(stage, f"/Render/Vars/{name}")
        var.CreateDataTypeAttr(dtype)
        var.CreateSourceNameAttr(source)
        var.CreateSourceTypeAttr("raw")
        vars_.append(var.GetPath())
    product.CreateOrderedVarsRel().SetTargets(vars_)
    settings.CreateProductsRel().SetTargets([product.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", RENDER_SETTINGS)
    return settings
