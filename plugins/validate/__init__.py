"""Sylva's stage checks, run by `sylva validate` after USD's own validators.

=====================  =========================================================
check                  passes when
=====================  =========================================================
fields                 every Sylva tree's density (and colour) field file exists
                       and loads, values finite and non-negative, grids agree
forest                 every SylvaForestAPI instancer's protoIndices index its
                       prototypes, array lengths agree, prototypes hold a tree
camera and sun         the stage has a UsdGeomCamera and a UsdLuxDistantLight
render settings        the settings prim exists, its camera and products and
                       their orderedVars are real prims of the right types
=====================  =========================================================

Example::

    from sylva.plugins import validate
    for problem in validate.validate(Usd.Stage.Open("forest.usda")):
        print(problem)
"""
from __future__ import annotations

from sylva.errors import InputError
from sylva.scene import scene_index
from sylva.tools.validation import Problem

NAME = "sylva-stage"


def _problem(path, message, severity="error"):
    return Problem(str(path), message, NAME, severity)


def check_fields(stage) -> list[Problem]:
    out = []
    for prim in scene_index.find_volume_trees(stage.GetPseudoRoot()):
        try:
            scene_index.read_tree_grids(prim)
        except InputError as exc:
            out.append(_problem(prim.GetPath(), str(exc)))
    return out


def check_forests(stage) -> list[Problem]:
    import numpy as np
    from pxr import Usd, UsdGeom

    out = []
    for prim in scene_index.all_prims(stage.GetPseudoRoot()):
        if not prim.HasAPI("SylvaForestAPI"):
            continue
        inst = UsdGeom.PointInstancer(prim)
        if not inst:
            out.append(_problem(prim.GetPath(), "SylvaForestAPI is applied to a "
                                f"{prim.GetTypeName() or 'typeless prim'}, not a PointInstancer"))
            continue
        protos = inst.GetPrototypesRel().GetTargets()
        # at the default time and at every authored sample of the instancer's arrays: what render reads
        times = {Usd.TimeCode.Default()}
        for attr in (inst.GetProtoIndicesAttr(), inst.GetPositionsAttr(), inst.GetOrientationsAttr(),
                     inst.GetScalesAttr()):
            times.update(Usd.TimeCode(t) for t in attr.GetTimeSamples())
        said = set()
        for tc in sorted(times, key=lambda t: (not t.IsDefault(), 0.0 if t.IsDefault() else t.GetValue())):
            at = "" if tc.IsDefault() else f" at time {tc.GetValue():g}"
            indices = inst.GetProtoIndicesAttr().Get(tc) or []
            positions = inst.GetPositionsAttr().Get(tc) or []
            found = []
            bad = [i for i, v in enumerate(indices) if not 0 <= v < len(protos)]
            if bad:
                found.append((inst.GetProtoIndicesAttr().GetPath(),
                              f"{len(bad)} indices out of range 0..{len(protos) - 1}{at} "
                              f"(first: instance {bad[0]} -> {indices[bad[0]]})"))
            if len(positions) != len(indices):
                found.append((inst.GetPositionsAttr().GetPath(),
                              f"{len(positions)} positions for {len(indices)} protoIndices{at}"))
            elif len(positions) and not np.all(np.isfinite(np.asarray(positions, np.float64))):
                found.append((inst.GetPositionsAttr().GetPath(), f"a non-finite position{at}"))
            for attr in (inst.GetOrientationsAttr(), inst.GetScalesAttr()):
                value = attr.Get(tc)
                if value is not None and len(value) not in (0, len(indices)):
                    found.append((attr.GetPath(), f"{len(value)} values for {len(indices)} instances{at}"))
                elif value is not None and len(value) and not np.all(np.isfinite(np.asarray(value, np.float64))):
                    found.append((attr.GetPath(), f"a non-finite value{at}"))
            if len(indices) and len(positions) == len(indices):
                try:
                    scene_index.instance_transforms(prim, tc, len(protos))
                except InputError as exc:
                    found.append((prim.GetPath(), str(exc).split(": ", 1)[-1]))
            for where, what in found:
                if (str(where), what.split(" at time")[0]) not in said:     # the first time a problem shows
                    said.add((str(where), what.split(" at time")[0]))
                    out.append(_problem(where, what))
        for target in protos:
            proto = stage.GetPrimAtPath(target)
            if not proto:
                out.append(_problem(inst.GetPrototypesRel().GetPath(), f"prototype {target} does not exist"))
            elif not scene_index.find_volume_trees(proto):
                out.append(_problem(target, "prototype holds no Volume with SylvaVolumeTreeAPI"))
    return out


def check_camera_and_sun(stage) -> list[Problem]:
    from pxr import UsdGeom, UsdLux

    prims = list(scene_index.all_prims(stage.GetPseudoRoot()))
    out = []
    if not any(p.IsA(UsdGeom.Camera) for p in prims):
        out.append(_problem("/", "no UsdGeomCamera on the stage: nothing to render from"))
    if not any(p.IsA(UsdLux.DistantLight) for p in prims):
        out.append(_problem("/", "no UsdLuxDistantLight on the stage: the method needs a fixed sun"))
    return out


def check_render_settings(stage) -> list[Problem]:
    from pxr import UsdGeom, UsdRender

    out = []
    path = stage.GetMetadata("renderSettingsPrimPath")
    settings_prims = [p for p in scene_index.all_prims(stage.GetPseudoRoot()) if p.IsA(UsdRender.Settings)]
    if path:
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsA(UsdRender.Settings):
            out.append(_problem("/", f"renderSettingsPrimPath {path} is not a RenderSettings prim"))
    for prim in settings_prims:
        settings = UsdRender.Settings(prim)
        for target in settings.GetCameraRel().GetForwardedTargets():
            cam = stage.GetPrimAtPath(target)
            if not cam or not cam.IsA(UsdGeom.Camera):
                out.append(_problem(settings.GetCameraRel().GetPath(), f"camera {target} is not a Camera prim"))
        for target in settings.GetProductsRel().GetForwardedTargets():
            product = stage.GetPrimAtPath(target)
            if not product or not product.IsA(UsdRender.Product):
                out.append(_problem(settings.GetProductsRel().GetPath(), f"product {target} is not a RenderProduct"))
                continue
            rel = UsdRender.Product(product).GetOrderedVarsRel()
            for var in rel.GetForwardedTargets():
                vprim = stage.GetPrimAtPath(var)
                if not vprim or not vprim.IsA(UsdRender.Var):
                    out.append(_problem(rel.GetPath(), f"render var {var} is not a RenderVar"))
        res = settings.GetResolutionAttr().Get()
        if res is not None and (res[0] <= 0 or res[1] <= 0):
            out.append(_problem(settings.GetResolutionAttr().GetPath(), f"resolution {tuple(res)} must be positive"))
    return out


def check_light_and_camera_values(stage) -> list[Problem]:
    """Lights' emission (intensity, colour, exposure, angle) and cameras'
    clipping ranges, at the default time and at every authored sample."""
    from pxr import Usd, UsdGeom, UsdLux

    out = []
    for prim in scene_index.all_prims(stage.GetPseudoRoot()):
        times = {Usd.TimeCode.Default()}
        for attr in prim.GetAttributes():
            times.update(Usd.TimeCode(t) for t in attr.GetTimeSamples())
        for tc in sorted(times, key=lambda t: (not t.IsDefault(), t.GetValue() if not t.IsDefault() else 0)):
            try:
                if prim.IsA(UsdLux.DistantLight):
                    scene_index.sun_irradiance(UsdLux.DistantLight(prim), tc)
                elif prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
                    scene_index.dome_radiance(UsdLux.DomeLight(prim), tc)
                elif prim.IsA(UsdGeom.Camera):
                    clip = UsdGeom.Camera(prim).GetClippingRangeAttr().Get(tc)
                    if clip is not None and not (0 <= clip[0] < clip[1]):
                        raise InputError(f"{prim.GetPath()}.clippingRange: ({clip[0]:g}, {clip[1]:g}) must be "
                                         "0 <= near < far")
            except InputError as exc:
                out.append(_problem(prim.GetPath(), str(exc)))
                break
    return out


def check_names(stage) -> list[Problem]:
    """Names that become paths: tree asset names (bake folders) and render
    product names (no '..')."""
    from pxr import Usd, UsdRender

    from sylva.io import files
    from sylva.tools import checks

    out, seen = [], set()
    for vol in scene_index.find_volume_trees(stage.GetPseudoRoot()):
        model = scene_index.enclosing_model(vol) or vol
        if model.GetPath() in seen:
            continue
        seen.add(model.GetPath())
        name = Usd.ModelAPI(model).GetAssetName() or model.GetName()
        try:
            files.check_name(str(name), f"{model.GetPath()} assetInfo name")
        except InputError as exc:
            out.append(_problem(model.GetPath(), str(exc)))
    for prim in scene_index.all_prims(stage.GetPseudoRoot()):
        if prim.IsA(UsdRender.Product):
            name = UsdRender.Product(prim).GetProductNameAttr().Get()
            if name:
                try:
                    checks.product_name(str(name), str(prim.GetPath()))
                except InputError as exc:
                    out.append(_problem(prim.GetPath(), str(exc)))
    return out


CHECKS = (check_fields, check_forests, check_camera_and_sun, check_render_settings, check_light_and_camera_values,
          check_names)


def validate(stage) -> list[Problem]:
    """Every Sylva check on a composed stage."""
    problems = []
    for check in CHECKS:
        problems.extend(check(stage))
    return problems
