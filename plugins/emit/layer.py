"""The per-frame USD layer of the emit stage: billboard and shadow-card quads.

Every instance gets its prims in every frame: a billboard (invisible when
culled), a shadow card facing the sun and a sky card facing up (the tree's
opacity seen from above, for the sky light of what lies below), so all frame layers share one prim hierarchy and stitch into value
clips; every value is a time sample at the frame.
"""
from __future__ import annotations

import numpy as np

from .clips import ROOT  # the clip set's prim: frame layers and the stitch agree on it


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


def _schema_types(api: str) -> dict:
    """Attribute name -> Sdf value type name of an applied API schema's properties."""
    from pxr import Usd

    if api not in _SCHEMA_TYPES:
        d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(api)
        _SCHEMA_TYPES[api] = {n: d.GetAttributeDefinition(n).GetTypeName() for n in d.GetPropertyNames()
                              if d.GetAttributeDefinition(n)}
    return _SCHEMA_TYPES[api]


_SCHEMA_TYPES: dict = {}


def _quad(layer, parent, name, corners, st, frame, material, api, values, visible=True, guide=False):
    """A Mesh quad authored straight into the layer's specs (Sdf, not Usd: one
    frame has ~400 of them and the Usd API's per-call composition dominated the
    emit). The specs are what UsdGeom.Mesh, PrimvarsAPI and
    MaterialBindingAPI.Bind author: every value a time sample at frame."""
    from pxr import Sdf, UsdGeom, Vt

    T = Sdf.ValueTypeNames
    prim = Sdf.PrimSpec(parent, name, Sdf.SpecifierDef, "Mesh")
    prim.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=[api, "MaterialBindingAPI"]))

    def attr(attr_name, type_name, value=None, uniform=False):
        spec = Sdf.AttributeSpec(prim, attr_name, type_name,
                                 Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying)
        if uniform:
            spec.default = value
        elif value is not None:
            layer.SetTimeSample(spec.path, frame, value)
        return spec

    pts = np.asarray(corners, np.float32)
    attr("points", T.Point3fArray, Vt.Vec3fArray.FromNumpy(pts))
    attr("faceVertexCounts", T.IntArray, Vt.IntArray([4]))
    attr("faceVertexIndices", T.IntArray, Vt.IntArray([0, 1, 2, 3]))
    attr("extent", T.Float3Array, Vt.Vec3fArray.FromNumpy(np.stack([pts.min(0), pts.max(0)])))
    attr("doubleSided", T.Bool, True, uniform=True)
    attr("primvars:st", T.TexCoord2fArray, Vt.Vec2fArray.FromNumpy(np.asarray(st, np.float32))).SetInfo(
        "interpolation", UsdGeom.Tokens.vertex)
    attr("visibility", T.Token, UsdGeom.Tokens.inherited if visible else UsdGeom.Tokens.invisible)
    if guide:
        attr("purpose", T.Token, UsdGeom.Tokens.guide, uniform=True)
    types = _schema_types(api)
    for attr_name, value in values.items():
        attr(attr_name, types[attr_name], value)
    rel = Sdf.RelationshipSpec(prim, "material:binding", custom=False)
    rel.targetPathList.explicitItems = [material]
    return prim


def _st(rect):
    u0, v0, u1, v1 = rect   # image convention (v down); USD st has t up
    return [(u0, 1 - v1), (u1, 1 - v1), (u1, 1 - v0), (u0, 1 - v0)]


def write(context, frame, layer_path, atlas_path, quads, digest, atlas_written=lambda: None):
    """Author the frame layer from the frame's quads (emit.frame_quads) and save
    it to layer_path; atlas_written() is called (and its errors raised) before
    the atlas's hash is taken."""
    from pxr import Gf, Sdf, Usd, UsdGeom

    from sylva.io.bakecache import export_layer, sha256_file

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
    views = _material(stage, f"{ROOT}/Materials/Views", atlas_rel, t).GetPath()
    mats = {}
    for g in scene.prototypes:
        if (g.asset, "shadow") not in mats:
            for kind, path, prefix in (("shadow", context.bakes[g.asset].shadow_path, "Shadow"),
                                       ("sky", context.bakes[g.asset].sky_path, "Sky")):
                rel = _relpath(path, layer_path.parent)
                mats[(g.asset, kind)] = (_material(stage, f"{ROOT}/Materials/{prefix}_{g.asset}", rel, t).GetPath(),
                                         rel)
    layer = stage.GetRootLayer()
    parents = {scope: layer.GetPrimAtPath(f"{ROOT}/{scope}") for scope in ("Billboards", "ShadowCards", "SkyCards")}
    with Sdf.ChangeBlock():
        for q in quads:
            n = q.instance
            if q.kind == "billboard":
                r_len, u_len = (float(np.linalg.norm(v)) for v in (q.right, q.up))
                _quad(layer, parents["Billboards"], f"bb_{n:04d}", q.corners, _st(q.rect), frame, views,
                      "SylvaBillboardAPI", {
                          "sylva:billboard:atlas": Sdf.AssetPath(atlas_rel),
                          "sylva:billboard:uvRect": Gf.Vec4f(*q.rect),
                          "sylva:billboard:instance": n,
                          "sylva:billboard:center": Gf.Vec3f(*map(float, q.centre)),
                          "sylva:billboard:normal": Gf.Vec3f(*map(float, q.normal)),
                          "sylva:billboard:size": Gf.Vec2f(2 * r_len, 2 * u_len),
                          "sylva:billboard:resolution": int(q.resolution),
                          "sylva:billboard:depthRange": Gf.Vec2f(-r_len, r_len),
                      }, visible=q.visible)
                continue
            scope, prefix = ("ShadowCards", "sc") if q.kind == "shadow" else ("SkyCards", "kc")
            mat, rel = mats[(scene.prototypes[scene.instances.prototype[n]].asset, q.kind)]
            _quad(layer, parents[scope], f"{prefix}_{n:04d}", q.corners, _st(q.rect), frame, mat,
                  "SylvaShadowCardAPI", {
                      "sylva:shadowCard:texture": Sdf.AssetPath(rel),
                      "sylva:shadowCard:uvRect": Gf.Vec4f(*map(float, q.rect)),
                      "sylva:shadowCard:instance": n,
                      "sylva:shadowCard:center": Gf.Vec3f(*map(float, q.centre)),
                      "sylva:shadowCard:normal": Gf.Vec3f(*map(float, q.normal)),
                      "sylva:shadowCard:size": Gf.Vec2f(float(2 * np.linalg.norm(q.right)),
                                                        float(2 * np.linalg.norm(q.up))),
                  }, guide=True)
    layer.startTimeCode = frame
    layer.endTimeCode = frame
    atlas_written()
    layer.customLayerData = {"sylva:emitHash": digest, "sylva:atlasSha256": sha256_file(atlas_path),
                             "sylva:frame": frame}
    export_layer(layer, layer_path)


def _relpath(target, start) -> str:
    import os

    return "./" + os.path.relpath(str(target), str(start)).replace(os.sep, "/")
