"""The per-frame USD layer of the emit stage: billboard and shadow-card quads.

Every instance gets its prims in every frame: a billboard (invisible when
culled), a shadow card facing the sun and a sky card facing up (the tree's
opacity seen from above, for the sky light of what lies below), so all frame layers share one prim hierarchy and stitch into value
clips; every value is a time sample at the frame.
"""
from __future__ import annotations

import numpy as np

from sylva import viewtex

ROOT = "/World/SylvaEmit"


def _material(stage, path: str, texture: str, frame):
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture), frame)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp", frame)
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp", frame)
    st = UsdShade.Shader.Define(stage, f"{path}/St")
    st.CreateIdAttr("UsdPrimvarReader_float2")
    st.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st", frame)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st.ConnectableAPI(), "result")
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    alpha = tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
    # the lighting is baked in: show the texture as emission, black diffuse
    surf.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.0, 0.0, 0.0), frame)
    surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(alpha)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat


def _quad(stage, path, corners, st, frame, material, api, values, visible=True, guide=False):
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr().Set(Vt.Vec3fArray([tuple(map(float, c)) for c in corners]), frame)
    mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray([4]), frame)
    mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray([0, 1, 2, 3]), frame)
    mesh.CreateExtentAttr().Set(Vt.Vec3fArray([tuple(map(float, np.min(corners, 0))),
                                               tuple(map(float, np.max(corners, 0)))]), frame)
    mesh.CreateDoubleSidedAttr(True)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray([tuple(map(float, x)) for x in st]), frame)
    mesh.CreateVisibilityAttr().Set(UsdGeom.Tokens.inherited if visible else UsdGeom.Tokens.invisible, frame)
    if guide:
        mesh.CreatePurposeAttr(UsdGeom.Tokens.guide)
    prim = mesh.GetPrim()
    prim.ApplyAPI(api)
    for name, value in values.items():
        prim.GetAttribute(name).Set(value, frame)
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)
    return mesh


def _st(rect):
    u0, v0, u1, v1 = rect   # image convention (v down); USD st has t up
    return [(u0, 1 - v1), (u1, 1 - v1), (u1, 1 - v0), (u0, 1 - v0)]


def write(context, frame, layer_path, atlas_path, entries, textures, places, width, height, digest):
    from pxr import Gf, Sdf, Usd, UsdGeom

    from sylva.bakecache import export_layer, sha256_file

    scene = context.scene
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, scene.meters_per_unit)
    t = Usd.TimeCode(frame)
    stage.SetDefaultPrim(stage.OverridePrim("/World"))
    UsdGeom.Xform.Define(stage, ROOT)
    for scope in ("Materials", "Billboards", "ShadowCards", "SkyCards"):
        UsdGeom.Scope.Define(stage, f"{ROOT}/{scope}")
    atlas_rel = f"./{atlas_path.name}"
    views = _material(stage, f"{ROOT}/Materials/Views", atlas_rel, t)
    shadow_mats, sky_mats = {}, {}
    for g in scene.prototypes:
        if g.asset not in shadow_mats:
            rel = _relpath(context.bakes[g.asset].shadow_path, layer_path.parent)
            shadow_mats[g.asset] = (_material(stage, f"{ROOT}/Materials/Shadow_{g.asset}", rel, t), rel)
            rel = _relpath(context.bakes[g.asset].sky_path, layer_path.parent)
            sky_mats[g.asset] = (_material(stage, f"{ROOT}/Materials/Sky_{g.asset}", rel, t), rel)
    for n, (p, m) in enumerate(zip(scene.instances.prototype, scene.instances.to_world)):
        g = scene.prototypes[p]
        bake = context.bakes[g.asset]
        lin = m[:3, :3]
        centre = lin @ bake.centre + m[:3, 3]
        half = bake.window / 2
        entry = entries[n]
        if entry is not None:
            _, key, az, el = entry
            frame_b = viewtex.view_frame(az, el)           # columns back, right, up (own frame)
            right, up, back = lin @ frame_b[:, 1] * half, lin @ frame_b[:, 2] * half, lin @ frame_b[:, 0]
            x, y = places[key]
            s = textures[key][3]
            rect = (x / width, y / height, (x + s) / width, (y + s) / height)
            res = s
        else:
            right, up, back = np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 1.0])
            rect, res = (0.0, 0.0, 0.0, 0.0), 0
        corners = [centre - right - up, centre + right - up, centre + right + up, centre - right + up]
        normal = back / (np.linalg.norm(back) or 1.0)
        _quad(stage, f"{ROOT}/Billboards/bb_{n:04d}", corners, _st(rect), t, views, "SylvaBillboardAPI", {
            "sylva:billboard:atlas": Sdf.AssetPath(atlas_rel),
            "sylva:billboard:uvRect": Gf.Vec4f(*rect),
            "sylva:billboard:instance": n,
            "sylva:billboard:center": Gf.Vec3f(*map(float, centre)),
            "sylva:billboard:normal": Gf.Vec3f(*map(float, normal)),
            "sylva:billboard:size": Gf.Vec2f(float(2 * np.linalg.norm(right)), float(2 * np.linalg.norm(up))),
            "sylva:billboard:resolution": int(res),
            "sylva:billboard:depthRange": Gf.Vec2f(-float(np.linalg.norm(right)), float(np.linalg.norm(right))),
        }, visible=entry is not None)
        local_sun = np.linalg.solve(lin, scene.sun.direction)
        k = bake.shadow_variant(local_sun / np.linalg.norm(local_sun))
        for scope, prefix, basis, rect, (mat, rel) in (
                ("ShadowCards", "sc", bake.shadow_bases[k], bake.shadow_rects[k], shadow_mats[g.asset]),
                ("SkyCards", "kc", bake.sky_basis, (0.0, 0.0, 1.0, 1.0), sky_mats[g.asset])):
            c_right, c_up = lin @ basis[0] * half, lin @ basis[1] * half   # rows right, up, back (own frame)
            card = [centre - c_right - c_up, centre + c_right - c_up, centre + c_right + c_up,
                    centre - c_right + c_up]
            _quad(stage, f"{ROOT}/{scope}/{prefix}_{n:04d}", card, _st(tuple(rect)), t, mat,
                  "SylvaShadowCardAPI", {
                      "sylva:shadowCard:texture": Sdf.AssetPath(rel),
                      "sylva:shadowCard:uvRect": Gf.Vec4f(*map(float, rect)),
                      "sylva:shadowCard:instance": n,
                      "sylva:shadowCard:center": Gf.Vec3f(*map(float, centre)),
                      "sylva:shadowCard:normal": Gf.Vec3f(*map(float, _unit(np.cross(c_right, c_up)))),
                      "sylva:shadowCard:size": Gf.Vec2f(float(2 * np.linalg.norm(c_right)),
                                                        float(2 * np.linalg.norm(c_up))),
                  }, guide=True)
    layer = stage.GetRootLayer()
    layer.startTimeCode = frame
    layer.endTimeCode = frame
    layer.customLayerData = {"sylva:emitHash": digest, "sylva:atlasSha256": sha256_file(atlas_path),
                             "sylva:frame": frame}
    export_layer(layer, layer_path)


def _relpath(target, start) -> str:
    import os

    return "./" + os.path.relpath(str(target), str(start)).replace(os.sep, "/")


def _unit(v):
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])
