"""The scene index: the composed stage at a time code, read into plain records.

Nothing downstream of this module imports pxr. Field files are loaded once per
(file, array) and shared between every instance of a prototype.
"""
from __future__ import annotations

import hashlib
import math
import os
import sys
from dataclasses import replace

import numpy as np

from sylva.errors import InputError
from sylva.io import imageio
from sylva.kernels import dome as dome_kernels
from sylva.scene import local_lights, records

# the scene index reads trees through these (re-exported for the validators)
from sylva.scene.volume_trees import (  # noqa: F401
    find_volume_trees,
    load_field_asset,
    read_tree_grids,
)


def open_stage(path: str | os.PathLike, load_payloads: bool = True, strict: bool = True):
    """Open a stage file; a missing or unreadable file is an InputError naming it.

    strict: composition errors (a broken reference or payload, say) are an
    InputError naming the prim and the asset, so nothing renders a stage with
    holes in it. `sylva validate` opens leniently and reports them instead."""
    from pxr import Tf, Usd

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: stage file does not exist")
    load = Usd.Stage.LoadAll if load_payloads else Usd.Stage.LoadNone
    with usd_diagnostics() as said:
        try:
            stage = Usd.Stage.Open(path, load)
        except Tf.ErrorException as exc:
            raise InputError(f"{path}: cannot open stage: {_one_line(str(exc).strip().splitlines()[-1])}") from exc
    if stage is None:
        raise InputError(f"{path}: cannot open stage")
    errors = stage.GetCompositionErrors()
    if strict and errors:
        more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
        raise InputError(f"{path}: the stage does not compose: "
                         + "; ".join(_one_line(str(e)) for e in errors[:3]) + more)
    # USD's own lines about the composition errors are what validate reports (or what stopped the
    # job above); anything else it said is passed on as it was
    rest = [line for line in said() if "_ReportErrors" not in line]
    if rest:
        sys.stderr.write("\n".join(rest) + "\n")
    return stage


def _when(tc) -> str:
    """A time code as a message says it: 3, 2.5 or default."""
    return "default" if tc.IsDefault() else f"{tc.GetValue():g}"


def _one_line(text: str) -> str:
    """A USD diagnostic on one line, without its C++ location: "Error in 'f' at line n in
    file x.cpp : 'what'" becomes "what"."""
    import re

    text = " ".join(str(text).split())
    m = re.match(r"^Error in '.*' at line \d+ in file \S+ : '(.*)'$", text)
    return m.group(1) if m else text


class usd_diagnostics:
    """Catch what USD writes to the process's stderr (file descriptor 2) while
    a stage opens: its composition warnings are multi-line diagnostics that a
    one-line error says better. `with usd_diagnostics() as said:` then
    said() is the lines caught."""

    def __enter__(self):
        import tempfile

        sys.stderr.flush()
        self._file = tempfile.TemporaryFile(mode="w+b")
        try:
            self._saved = os.dup(2)
            os.dup2(self._file.fileno(), 2)
        except OSError:                # no descriptor 2 to borrow: let USD print
            self._saved = None
        self._lines: list[str] = []
        return lambda: self._lines

    def __exit__(self, *exc):
        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
        self._file.seek(0)
        self._lines = [line for line in self._file.read().decode("utf-8", "replace").splitlines() if line.strip()]
        self._file.close()
        return False


def _matrix(m) -> np.ndarray:
    """Gf.Matrix4d (row-vector convention) to a column-convention numpy 4x4."""
    return np.array(m, dtype=np.float64).T


def render_settings_prim(stage, path: str | None = None):
    """The UsdRenderSettings prim: `path`, the stage's renderSettingsPrimPath, or None."""
    from pxr import UsdRender

    path = path or stage.GetMetadata("renderSettingsPrimPath") or None
    if path:
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsA(UsdRender.Settings):
            raise InputError(f"{path}: not a UsdRenderSettings prim")
        return prim
    return None


def _camera(stage, time, camera_path, settings_prim, resolution):
    from pxr import Gf, UsdGeom, UsdRender

    width, height = 1280, 720
    if settings_prim is not None:
        res = UsdRender.Settings(settings_prim).GetResolutionAttr().Get(time)
        if res is not None:
            width, height = int(res[0]), int(res[1])
        if camera_path is None:
            targets = UsdRender.Settings(settings_prim).GetCameraRel().GetForwardedTargets()
            camera_path = str(targets[0]) if targets else None
    if resolution is not None:
        width, height = int(resolution[0]), int(resolution[1])
    if width <= 0 or height <= 0:
        raise InputError(f"resolution {width}x{height} must be positive")
    if camera_path is None:
        cams = [p for p in all_prims(stage.GetPseudoRoot()) if p.IsA(UsdGeom.Camera)]
        if not cams:
            raise InputError(f"{stage.GetRootLayer().identifier}: no camera on the stage "
                             "(add a UsdGeomCamera or pass --camera)")
        camera_path = str(cams[0].GetPath())
    prim = stage.GetPrimAtPath(camera_path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise InputError(f"{camera_path}: camera prim not found (or not a UsdGeomCamera)")
    gf = UsdGeom.Camera(prim).GetCamera(time)
    ortho = gf.projection == Gf.Camera.Orthographic
    h_ap, v_ap = float(gf.horizontalAperture), float(gf.verticalAperture)
    if ortho:   # orthographic apertures are in tenths of a world unit
        h_ap, v_ap = h_ap * Gf.Camera.APERTURE_UNIT, v_ap * Gf.Camera.APERTURE_UNIT
    if not all(math.isfinite(v) and v > 0 for v in (float(gf.focalLength), h_ap, v_ap)):
        raise InputError(f"{camera_path}: focalLength and apertures must be positive and finite "
                         f"(at time {_when(time)}: "
                         f"{float(gf.focalLength):g}, {h_ap:g}, {v_ap:g})")
    to_world = _matrix(gf.transform)
    if not (np.all(np.isfinite(to_world)) and abs(np.linalg.det(to_world[:3, :3])) > 1e-12):
        raise InputError(f"{camera_path}: its transform at time {_when(time)} is singular or not finite")
    # aspectRatioConformPolicy "expandAperture", UsdRender's default
    if h_ap / v_ap > width / height:
        v_ap = h_ap * height / width
    else:
        h_ap = v_ap * width / height
    clip = gf.clippingRange
    near, far = float(clip.min), float(clip.max)
    if not (math.isfinite(near) and near >= 0 and far > near):
        raise InputError(f"{camera_path}.clippingRange: ({near:g}, {far:g}) must be 0 <= near < far "
                         "(far may be inf)")
    return records.Camera(
        path=camera_path, to_world=to_world, focal_length=float(gf.focalLength),
        h_aperture=h_ap, v_aperture=v_ap,
        h_offset=float(gf.horizontalApertureOffset) * (Gf.Camera.APERTURE_UNIT if ortho else 1.0),
        v_offset=float(gf.verticalApertureOffset) * (Gf.Camera.APERTURE_UNIT if ortho else 1.0),
        near=near, far=far, width=width, height=height, orthographic=ortho)


def emission(light, time) -> np.ndarray:
    """UsdLux's scalar emission times colour: intensity * 2^exposure * color,
    times the blackbody colour of colorTemperature when it is enabled. A
    negative or non-finite value is an InputError naming the attribute."""
    where = light.GetPrim().GetPath()
    color = np.asarray(light.GetColorAttr().Get(time) or (1, 1, 1), dtype=np.float64)
    intensity = light.GetIntensityAttr().Get(time)
    exposure = light.GetExposureAttr().Get(time) or 0.0
    for name, value in (("inputs:color", color), ("inputs:intensity", 1.0 if intensity is None else intensity)):
        v = np.asarray(value, np.float64)
        if not (np.all(np.isfinite(v)) and np.all(v >= 0)):
            raise InputError(f"{where}.{name}: {np.round(v, 6).tolist()} must be finite and non-negative")
    if not (math.isfinite(float(exposure)) and float(exposure) < 1000):
        raise InputError(f"{where}.inputs:exposure: {exposure} must be finite")
    if light.GetEnableColorTemperatureAttr().Get(time):
        from pxr import UsdLux

        temp = light.GetColorTemperatureAttr().Get(time)
        temp = 6500.0 if temp is None else float(temp)
        if not (math.isfinite(temp) and temp > 0):
            raise InputError(f"{where}.inputs:colorTemperature: {temp} must be a positive number of kelvin "
                             "(UsdLux's blackbody holds it to 1000-10000)")
        color = color * np.asarray(UsdLux.BlackbodyTemperatureAsRgb(temp), np.float64)
    return color * (1.0 if intensity is None else float(intensity)) * 2.0 ** float(exposure)


def sun_irradiance(light, time) -> np.ndarray:
    """A DistantLight's irradiance on a plane facing it, as UsdLux defines it:
    with inputs:normalize the emission is the illuminance itself; otherwise it
    is the luminance of a disc of angular diameter inputs:angle, whose solid
    angle 2 pi (1 - cos(angle / 2)) turns it into irradiance (an angle of 0
    has no disc: the emission is then taken as the illuminance)."""
    e = emission(light, time)
    angle = light.GetAngleAttr().Get(time)
    angle = 0.53 if angle is None else float(angle)
    if not (math.isfinite(angle) and angle >= 0):
        raise InputError(f"{light.GetPrim().GetPath()}.inputs:angle: {angle} must be finite and non-negative")
    if light.GetNormalizeAttr().Get(time) or angle <= 0.0:
        return e
    return e * 2.0 * math.pi * (1.0 - math.cos(math.radians(min(angle, 360.0)) / 2.0))


_DOME_TEXTURES: dict = {}       # the last texture read: (file key) -> (pixels, their sha256), read once a shot
DOME_TEXTURE_ROWS = 1024        # a taller map is averaged down to this (the light sums filter far coarser)


def dome_radiance(light, time, xf_cache=None):
    """A DomeLight's radiance: (rgb, None) for a constant colour, or (its mean
    over the sphere, records.Dome) with an inputs:texture:file, a lat-long map
    (inputs:texture:format automatic or latlong) read with OpenImageIO, times
    the emission. The map's pole is the light's +Y (DomeLight, and DomeLight_1
    with poleAxis Y) or its +Z (poleAxis Z, or scene on a Z-up stage), turned by
    the light's world transform."""
    from pxr import UsdGeom, UsdLux

    rgb = emission(light, time)
    prim = light.GetPrim()
    where = prim.GetPath()
    tex = light.GetTextureFileAttr().Get(time)
    if tex is None or not tex.path:
        return rgb, None
    fmt = light.GetTextureFormatAttr().Get(time) or UsdLux.Tokens.automatic
    if fmt not in (UsdLux.Tokens.automatic, UsdLux.Tokens.latlong):
        raise InputError(f"{where}.inputs:texture:format: {fmt!r}: only latlong (or automatic with a 2:1 "
                         f"lat-long map) is read")
    path = tex.resolvedPath or ""
    if not path or not os.path.isfile(path):
        raise InputError(f"{where}.inputs:texture:file: {tex.path!r} not found")
    key_file = imageio.texture_key(path)
    img, digest = _DOME_TEXTURES.get(key_file, (None, ""))
    if img is None:
        pixels, names, _ = imageio.read_exr_pixels(path)
        if pixels.shape[1] != 2 * pixels.shape[0] or pixels.shape[0] < 2:
            raise InputError(f"{where}.inputs:texture:file: {tex.path!r} is {pixels.shape[1]}x{pixels.shape[0]}: "
                             f"a lat-long map is twice as wide as tall")
        img = pixels[..., :3] if pixels.shape[2] >= 3 else np.repeat(pixels[..., :1], 3, axis=2)
        if not (np.all(np.isfinite(img)) and np.all(img >= 0)):
            raise InputError(f"{where}.inputs:texture:file: {tex.path!r} has negative or non-finite pixels")
        img = dome_kernels.shrink(img, DOME_TEXTURE_ROWS)
        digest = hashlib.sha256(img.tobytes()).hexdigest()
        _DOME_TEXTURES.clear()
        _DOME_TEXTURES[key_file] = (img, digest)
    # the pole: +Y of the light, or +Z (a quarter turn about X takes +Y to +Z)
    pole_z = False
    if prim.IsA(UsdLux.DomeLight_1):
        axis = UsdLux.DomeLight_1(prim).GetPoleAxisAttr().Get(time) or "scene"
        pole_z = axis == "Z" or (axis == "scene" and UsdGeom.GetStageUpAxis(prim.GetStage()) == UsdGeom.Tokens.z)
    align = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]) if pole_z else np.eye(3)
    cache = xf_cache or UsdGeom.XformCache(time)
    m = _matrix(cache.GetLocalToWorldTransform(prim))[:3, :3]
    u, _, vt = np.linalg.svd(m)                       # the rotation of the light's transform (scale dropped)
    rot = u @ vt
    if not (np.all(np.isfinite(rot)) and abs(np.linalg.det(rot)) > 0.5):
        raise InputError(f"{where}: its transform gives no orientation (singular or non-finite)")
    frame = np.ascontiguousarray(align.T @ rot.T)
    radiance = np.ascontiguousarray(img * rgb.astype(np.float32), np.float32)
    h = hashlib.sha256(digest.encode())          # the pixels hashed once, when read
    h.update(np.asarray(rgb, np.float64).tobytes()), h.update(np.round(frame, 12).tobytes())
    return dome_kernels.mean_radiance(radiance), records.Dome(radiance, frame, h.hexdigest())


COINCIDENT_DEGREES = 0.25     # DistantLights this close in direction are one sun of their summed irradiance


def luminance(rgb) -> float:
    return float(np.dot(np.asarray(rgb, np.float64), (0.2126, 0.7152, 0.0722)))


def _linking_notes(prim, time) -> list[str]:
    """A note for each of a light's links Sylva does not honour: light linking
    and shadow linking (UsdLux's lightLink / shadowLink collections narrowed
    from their default of everything) and UsdLuxShadowAPI's controls. Every
    light lights and is shadowed by every tree and surface."""
    from pxr import UsdLux

    notes = []
    api = UsdLux.LightAPI(prim)
    for name, collection in (("light linking", api.GetLightLinkCollectionAPI()),
                             ("shadow linking", api.GetShadowLinkCollectionAPI())):
        expression = collection.GetMembershipExpressionAttr()
        narrowed = (collection.GetIncludeRootAttr().Get(time) is False or collection.GetIncludesRel().GetTargets()
                    or collection.GetExcludesRel().GetTargets() or (expression and expression.HasAuthoredValue()))
        if narrowed:
            notes.append(f"{prim.GetPath()}: {name} (collection:{collection.GetName()}) is not honoured: the light "
                         f"{'lights' if name == 'light linking' else 'is shadowed by'} every tree and surface")
    if prim.HasAPI(UsdLux.ShadowAPI):
        shadow = UsdLux.ShadowAPI(prim)
        authored = [a.GetName() for a in (shadow.GetShadowEnableAttr(), shadow.GetShadowColorAttr(),
                                          shadow.GetShadowDistanceAttr(), shadow.GetShadowFalloffAttr(),
                                          shadow.GetShadowFalloffGammaAttr()) if a and a.HasAuthoredValue()]
        if authored:
            notes.append(f"{prim.GetPath()}: {', '.join(authored)} (UsdLuxShadowAPI) not honoured: its shadows are "
                         "physical")
    return notes


def _lights(stage, time, xf_cache):
    """The stage's light as the renderers take it: (sun, other suns, sky, dome, local lights, notes).

    DistantLights that share a direction (within COINCIDENT_DEGREES) are one
    sun of their summed irradiance, exactly; of the directions, the brightest
    (first on a tie) is the key sun (the one the impostors' shadow cards face)
    and the others follow, brightest first, each a records.Sun with the paths
    of its lights (a method that cannot render them says so). Constant
    DomeLights sum exactly (into a textured dome's map when there is one); a
    second textured dome is a note. Visible lights of other kinds (sphere,
    rect, disk, cylinder, mesh lights) are notes. Invisible lights emit
    nothing."""
    from pxr import UsdGeom, UsdLux

    prims = [p for p in all_prims(stage.GetPseudoRoot())
             if p.HasAPI(UsdLux.LightAPI) or p.IsA(UsdLux.DistantLight) or p.IsA(UsdLux.DomeLight)
             or p.IsA(UsdLux.DomeLight_1)]
    prims = [p for p in prims if UsdGeom.Imageable(p).ComputeVisibility(time) != UsdGeom.Tokens.invisible]
    suns = [p for p in prims if p.IsA(UsdLux.DistantLight)]
    if not suns:
        raise InputError(f"{stage.GetRootLayer().identifier}: no UsdLuxDistantLight (the sun) on the stage")
    notes = []
    groups = []         # [direction, summed irradiance, [paths]] per direction
    for prim in suns:
        m = _matrix(xf_cache.GetLocalToWorldTransform(prim))
        to_sun = m[:3, :3] @ np.array([0.0, 0.0, 1.0])   # the light shines along its -Z
        if not (np.all(np.isfinite(to_sun)) and np.linalg.norm(to_sun) > 1e-12):
            raise InputError(f"{prim.GetPath()}: its transform gives no direction (singular or non-finite)")
        to_sun = to_sun / np.linalg.norm(to_sun)
        irr = sun_irradiance(UsdLux.DistantLight(prim), time)
        if groups and not np.any(irr > 0):
            continue                                   # a light with no emission changes nothing
        for g in groups:
            if math.degrees(math.acos(max(-1.0, min(1.0, float(g[0] @ to_sun))))) <= COINCIDENT_DEGREES:
                g[1] = g[1] + irr
                g[2].append(str(prim.GetPath()))
                break
        else:
            groups.append([to_sun, irr, [str(prim.GetPath())]])
    lit = [g for g in groups if np.any(g[1] > 0)] or groups[:1]
    key = max(lit, key=lambda g: luminance(g[1]))     # max keeps the first of equals
    if len(key[2]) > 1:
        notes.append(f"DistantLights {', '.join(key[2])} share one direction (within {COINCIDENT_DEGREES:g} "
                     "degrees): rendered as one sun of their summed irradiance")
    sun = records.Sun(direction=key[0], irradiance=key[1], paths=tuple(key[2]))
    others = tuple(records.Sun(direction=g[0], irradiance=g[1], paths=tuple(g[2]))
                   for g in sorted((g for g in lit if g is not key), key=lambda g: -luminance(g[1])))
    for g in lit:
        if g is not key and len(g[2]) > 1:
            notes.append(f"DistantLights {', '.join(g[2])} share one direction (within {COINCIDENT_DEGREES:g} "
                         "degrees): rendered as one light of their summed irradiance")
    domes = [p for p in prims if p.IsA(UsdLux.DomeLight) or p.IsA(UsdLux.DomeLight_1)]
    sky, dome, constant, kept = np.zeros(3), None, np.zeros(3), None
    for prim in domes:
        rgb, tex = dome_radiance(UsdLux.DomeLight(prim), time, xf_cache)
        if tex is None:
            constant = constant + rgb
        elif dome is None:
            sky, dome, kept = rgb, tex, prim.GetPath()
        else:
            notes.append(f"DomeLight {prim.GetPath()} is not rendered: Sylva renders one textured dome "
                         f"({kept}), with the constant ones added to it")
    if dome is not None and np.any(constant > 0):
        radiance = np.ascontiguousarray(dome.texture + constant.astype(np.float32), np.float32)
        h = hashlib.sha256(dome.key.encode())
        h.update(np.asarray(constant, np.float64).tobytes())
        sky, dome = dome_kernels.mean_radiance(radiance), records.Dome(radiance, dome.frame, h.hexdigest())
    elif dome is None:
        sky = constant
    for prim in prims:
        if np.any(emission(UsdLux.LightAPI(prim), time) > 0):
            notes.extend(_linking_notes(prim, time))
    local = []
    for prim in prims:
        if prim.IsA(UsdLux.DistantLight) or prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1):
            continue
        light = UsdLux.LightAPI(prim)
        if not np.any(emission(light, time) > 0):
            continue
        if local_lights.kind_of(prim) is not None:
            local.append(local_lights.read(prim, time, xf_cache, emission, _matrix))
            notes.extend(local_lights.notes(prim, time))
        else:
            notes.append(f"{prim.GetTypeName() or 'light'} {prim.GetPath()} is not rendered: Sylva renders "
                         f"Distant and Dome lights, and {local_lights.names()}")
    return sun, others, sky, dome, tuple(local), notes


def _mesh_record(prim, time, xf_cache):
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    points = mesh.GetPointsAttr().Get(time)
    counts = mesh.GetFaceVertexCountsAttr().Get(time)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time)
    if not points or not counts or not indices:
        return None
    pts = np.asarray(points, dtype=np.float64)
    idx = np.asarray(indices)
    if idx.max() >= len(pts) or idx.min() < 0 or np.sum(counts) != len(idx) or min(counts) < 3:
        raise InputError(f"{prim.GetPath()}.faceVertexIndices: indices do not match points/counts (an index "
                         f"outside 0..{len(pts) - 1}, or faces of fewer than 3 vertices, or counts that do not "
                         "add up to the indices)")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{prim.GetPath()}.points: not finite (NaN or inf) at time {_when(time)}")
    m = _matrix(xf_cache.GetLocalToWorldTransform(prim))
    world = pts @ m[:3, :3].T + m[:3, 3]
    tris, start = [], 0
    for c in counts:
        face = idx[start:start + c]
        for k in range(1, c - 1):
            tris.append((world[face[0]], world[face[k]], world[face[k + 1]]))
        start += c
    color = mesh.GetDisplayColorAttr().Get(time)
    rgb = np.asarray(color[0] if color else (0.5, 0.5, 0.5), dtype=np.float64)
    return records.Mesh(str(prim.GetPath()), np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3), rgb)


def read_scene(stage, time: float, *, camera: str | None = None, resolution=None,
               settings: str | None = None) -> records.Scene:
    """The stage at `time` as records: camera, sun, sky, meshes, tree instances."""
    from pxr import Usd, UsdGeom

    tc = Usd.TimeCode(time)
    settings_prim = render_settings_prim(stage, settings)
    cam = _camera(stage, tc, camera, settings_prim, resolution)
    xf_cache = UsdGeom.XformCache(tc)
    sun, other_suns, sky, dome, local, light_notes = _lights(stage, tc, xf_cache)
    meshes, protos, proto_index, billboards, cards = [], [], {}, [], []
    inst_proto, inst_xf, inst_paths = [], [], []

    def prototype(vol_prim, root=None):
        key = tree_key(vol_prim)
        if key not in proto_index:
            proto_index[key] = len(protos)
            grids = read_tree_grids(vol_prim, tc)
            # the tree's asset root: the prototype, else the enclosing model, else the volume itself
            model = root if root is not None else (enclosing_model(vol_prim) or vol_prim)
            name = Usd.ModelAPI(model).GetAssetName() or model.GetName()
            protos.append(replace(grids, root=str(model.GetPath()), asset=str(name), bake=_bake_record(model, tc)))
        idx = proto_index[key]
        # a rotated OpenVDB grid's frame goes into every instance's transform, so
        # everything downstream sees a grid axis-aligned in its prototype's space
        frame = protos[idx].frame
        return idx, (np.eye(4) if frame is None else frame)

    def other(prim, img):
        if prim.IsA(UsdGeom.Mesh) and prim.HasAPI("SylvaBillboardAPI"):
            billboards.append(_quad(prim, tc, xf_cache, "billboard", "atlas"))
        elif prim.IsA(UsdGeom.Mesh) and prim.HasAPI("SylvaShadowCardAPI"):
            cards.append(_quad(prim, tc, xf_cache, "shadowCard", "texture"))
        elif prim.IsA(UsdGeom.Mesh):
            if img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                return
            if local_lights.kind_of(prim) is not None:
                return          # a light's own surface (a mesh light): it emits, as a light, and is not drawn
            rec = _mesh_record(prim, tc, xf_cache)
            if rec is not None:
                meshes.append(rec)

    _walk(stage, tc, xf_cache, prototype, inst_proto, inst_xf, inst_paths, other)
    notes = list(light_notes)
    if stage.HasAuthoredTimeCodeRange() and not stage.GetStartTimeCode() <= time <= stage.GetEndTimeCode():
        notes.append(f"frame {time:g} lies outside the stage's time range {stage.GetStartTimeCode():g}-"
                     f"{stage.GetEndTimeCode():g}: animated values hold at their nearest sample")
    up = 2 if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else 1
    if dome is not None and dome.frame[1, up] < 0.999:
        # the map's pole (its +Y) in the world: frame is world -> map, so row 1
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(dome.frame[1, up])))))
        notes.append(f"the dome's texture has its pole {tilt:.0f} degrees from the stage's up axis (UsdLux: "
                     "a DomeLight's pole is its +Y; DomeLight_1 poleAxis \"scene\" follows the stage): "
                     "rendered as authored")
    for n, light in enumerate((sun, *other_suns)):
        if light.direction[up] < 0 and np.any(light.irradiance > 0):
            which = "the sun" if n == 0 else f"DistantLight {', '.join(light.paths)}"
            notes.append(f"{which} is {math.degrees(math.asin(min(1.0, -light.direction[up]))):.1f} degrees below "
                         "the horizon: rendered as authored (the ground gets no sun, the trees only the sun "
                         "that no geometry blocks, and the sky light)")
    instances = records.Instances(
        prototype=np.asarray(inst_proto, dtype=np.int32),
        to_world=np.asarray(inst_xf, dtype=np.float64).reshape(-1, 4, 4), paths=tuple(inst_paths))
    return records.Scene(time=float(time), camera=cam, sun=sun, other_suns=other_suns, local_lights=local, sky=sky,
                         dome=dome,
                         meshes=tuple(meshes),
                         prototypes=tuple(protos), instances=instances,
                         products=_products(stage, settings_prim),
                         settings_path=str(settings_prim.GetPath()) if settings_prim else "",
                         forest=_forest_settings(stage),
                         billboards=tuple(billboards), shadow_cards=tuple(cards),
                         meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)), notes=tuple(notes))


def tree_key(prim) -> str:
    """What identifies a volume tree's grids: what makes them, not where the
    tree stands. The asset name of its model and every authored value of the
    volume and of its field prims (the files resolved), so one asset
    referenced twice without `instanceable` is one prototype (one read, one
    bake, as every instance of an instanceable asset is), and the same asset
    with an override or another variant (other values) a prototype of its own."""
    import hashlib

    from pxr import Sdf, Usd, UsdVol

    target = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
    model = enclosing_model(prim) or prim
    h = hashlib.sha256((Usd.ModelAPI(model).GetAssetName() or model.GetName()).encode())
    parts = [target] + [prim.GetStage().GetPrimAtPath(p) for _, p in sorted(UsdVol.Volume(prim).GetFieldPaths().items())]
    for part in parts:
        if not part:
            continue
        for attr in sorted(part.GetAuthoredAttributes(), key=lambda a: a.GetName()):
            value = attr.Get(Usd.TimeCode.EarliestTime())
            if isinstance(value, Sdf.AssetPath):
                value = value.resolvedPath or value.path
            h.update(f"{attr.GetName()}={value!r};".encode())
        h.update(b"|")
    return h.hexdigest()


def all_prims(root):
    """Every active, loaded, defined prim under root, into native instances
    (instanceable prims' children are instance proxies: a stage's default
    traversal stops at the instance)."""
    from pxr import Usd

    return Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))


def _walk(stage, tc, xf_cache, prototype, inst_proto, inst_xf, inst_paths, other=None):
    """The stage's visible prims at tc, into native instances: tree instances
    (instancers and loose volume trees) appended to inst_*, every other prim
    to other(prim, imageable)."""
    from pxr import UsdGeom

    it = iter(all_prims(stage.GetPseudoRoot()))
    for prim in it:
        img = UsdGeom.Imageable(prim)
        if img and img.ComputeVisibility(tc) == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()
            _instancer(prim, tc, xf_cache, prototype, inst_proto, inst_xf, inst_paths)
        elif prim.GetTypeName() == "Volume" and prim.HasAPI("SylvaVolumeTreeAPI"):
            idx, frame = prototype(prim)
            inst_proto.append(idx)
            inst_xf.append(_matrix(xf_cache.GetLocalToWorldTransform(prim)) @ frame)
            inst_paths.append(str(prim.GetPath()))
        elif other is not None:
            other(prim, img)


MAX_NESTING = 8     # instancers inside instancers' prototypes, deepest


def instance_transforms(prim, tc, n_prototypes: int):
    """A PointInstancer's (protoIndices, instance transforms, instance numbers) at
    tc, checked, of the instances it draws: those its invisibleIds (at tc) and
    its inactive ids leave out are not returned. The instance numbers are the
    kept instances' places in protoIndices (for their paths)."""
    from pxr import UsdGeom

    inst = UsdGeom.PointInstancer(prim)
    indices = inst.GetProtoIndicesAttr().Get(tc) or []
    bad = [i for i in indices if not 0 <= i < n_prototypes]
    if bad:
        raise InputError(f"{prim.GetPath()}.protoIndices: index {bad[0]} out of range "
                         f"0..{n_prototypes - 1}")
    # USD's mask (empty when nothing is masked); ComputeInstanceTransformsAtTime
    # leaves the masked instances out of its result
    mask = inst.ComputeMaskAtTime(tc)
    kept = np.flatnonzero(np.asarray(mask, bool)) if len(mask) else np.arange(len(indices))
    xforms = inst.ComputeInstanceTransformsAtTime(tc, tc)
    if len(mask) not in (0, len(indices)) or len(xforms) != len(kept):
        raise InputError(f"{prim.GetPath()}: positions/orientations/scales do not match protoIndices")
    indices = [indices[int(k)] for k in kept]
    if len(xforms):
        m = np.asarray(xforms, np.float64).reshape(-1, 4, 4)
        det = np.linalg.det(m[:, :3, :3]) if np.all(np.isfinite(m)) else None
        bad = np.flatnonzero(~np.isfinite(m).all(axis=(1, 2))) if det is None else np.flatnonzero(np.abs(det) < 1e-18)
        if len(bad):
            raise InputError(f"{prim.GetPath()}: instance {int(kept[bad[0]])} at time {_when(tc)} has "
                             + ("a non-finite position, orientation or scale" if det is None else
                                "a zero scale (its transform is singular)")
                             + f" ({len(bad)} instance(s) in all)")
    return indices, xforms, kept


def _placed(root, tc, xf_cache, prototype, depth: int = 0):
    """The volume trees a PointInstancer prototype draws: (prototype index,
    the tree grid's matrix in the prototype root's space) each, into native
    instances and nested instancers (each of their instances times what their
    own prototypes draw)."""
    from pxr import UsdGeom

    if depth > MAX_NESTING:
        raise InputError(f"{root.GetPath()}: PointInstancers nested more than {MAX_NESTING} deep")
    stage = root.GetStage()
    root_inv = np.linalg.inv(_matrix(xf_cache.GetLocalToWorldTransform(root)))
    out = []
    it = iter(all_prims(root))
    for prim in it:
        if prim != root and prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()
            targets = UsdGeom.PointInstancer(prim).GetPrototypesRel().GetForwardedTargets()
            inner = [_placed(stage.GetPrimAtPath(t), tc, xf_cache, prototype, depth + 1)
                     if stage.GetPrimAtPath(t) else [] for t in targets]
            indices, xforms, _ = instance_transforms(prim, tc, len(targets))
            parent = root_inv @ _matrix(xf_cache.GetLocalToWorldTransform(prim))
            for pi, xf in zip(indices, xforms):
                m = parent @ _matrix(xf)
                out.extend((proto, m @ rel) for proto, rel in inner[pi])
        elif prim.GetTypeName() == "Volume" and prim.HasAPI("SylvaVolumeTreeAPI"):
            idx, frame = prototype(prim, root)
            out.append((idx, root_inv @ _matrix(xf_cache.GetLocalToWorldTransform(prim)) @ frame))
    return out


def _instancer(prim, tc, xf_cache, prototype, inst_proto, inst_xf, inst_paths):
    from pxr import UsdGeom

    inst = UsdGeom.PointInstancer(prim)
    targets = inst.GetPrototypesRel().GetForwardedTargets()
    stage = prim.GetStage()
    # (prototype index, tree relative to the prototype root) per prototype, nested instancers expanded
    per_proto = [_placed(stage.GetPrimAtPath(t), tc, xf_cache, prototype) if stage.GetPrimAtPath(t) else []
                 for t in targets]
    indices, xforms, kept = instance_transforms(prim, tc, len(targets))
    parent = _matrix(xf_cache.GetLocalToWorldTransform(prim))
    for i, pi, xf in zip(kept, indices, xforms):
        inst_m = parent @ _matrix(xf)
        for proto, rel in per_proto[pi]:
            inst_proto.append(proto)
            inst_xf.append(inst_m @ rel)
            inst_paths.append(f"{prim.GetPath()}[{i}]")


def _bake_record(prim, tc):
    """The SylvaBakeCacheAPI values on a prototype root, or None when not baked."""
    if not prim.HasAPI("SylvaBakeCacheAPI"):
        return None
    get = lambda n: prim.GetAttribute(f"sylva:bake:{n}").Get(tc)  # noqa: E731
    atlas, shadow = get("atlas"), get("shadow")
    return {"atlas": atlas.resolvedPath if atlas else "", "shadow": shadow.resolvedPath if shadow else "",
            "contentHash": get("contentHash") or "", "resolution": get("resolution"),
            "sunAtlases": tuple(a.resolvedPath or a.path for a in (get("sunAtlases") or ()))}


def _quad(prim, tc, xf_cache, api, tex_attr) -> records.Quad:
    """A billboard or shadow card mesh (4 points, corners (-1,-1) (1,-1) (1,1) (-1,1))."""
    from pxr import UsdGeom

    pts = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(tc), np.float64)
    if pts.shape != (4, 3):
        raise InputError(f"{prim.GetPath()}.points: a Sylva {api} is a quad of 4 points, got {len(pts)}")
    m = _matrix(xf_cache.GetLocalToWorldTransform(prim))
    w = pts @ m[:3, :3].T + m[:3, 3]
    right, up = (w[1] - w[0]) / 2, (w[3] - w[0]) / 2
    get = lambda n: prim.GetAttribute(f"sylva:{api}:{n}").Get(tc)  # noqa: E731
    tex = get(tex_attr)
    if tex is None or not tex.resolvedPath:
        raise InputError(f"{prim.GetPath()}.sylva:{api}:{tex_attr}: texture "
                         f"{tex.path if tex else '(none)'!r} not found")
    normal = np.cross(right, up)
    normal /= np.linalg.norm(normal)
    return records.Quad(instance=int(get("instance")), centre=w.mean(axis=0), right=right, up=up,
                        normal=normal, uv_rect=np.asarray(get("uvRect"), np.float64),
                        texture=tex.resolvedPath, depth_scale=float(np.linalg.norm(right)))


def enclosing_model(prim):
    """The nearest ancestor-or-self with a kind (the tree's asset root), else None."""
    from pxr import Usd

    while prim and not prim.IsPseudoRoot():
        if Usd.ModelAPI(prim).GetKind():
            return prim
        prim = prim.GetParent()
    return None


def _products(stage, settings_prim):
    from pxr import UsdRender

    if settings_prim is None:
        return ()
    out = []
    for target in UsdRender.Settings(settings_prim).GetProductsRel().GetForwardedTargets():
        product = UsdRender.Product(stage.GetPrimAtPath(target))
        if not product:
            raise InputError(f"{settings_prim.GetPath()}.products: {target} is not a RenderProduct")
        vars_ = []
        for var in product.GetOrderedVarsRel().GetForwardedTargets():
            rv = UsdRender.Var(stage.GetPrimAtPath(var))
            if not rv:
                raise InputError(f"{target}.orderedVars: {var} is not a RenderVar")
            vars_.append(str(rv.GetSourceNameAttr().Get() or var.name))
        out.append(records.RenderProduct(str(product.GetProductNameAttr().Get() or target.name),
                                         tuple(vars_), str(target)))
    return tuple(out)


def forest_settings(stage) -> dict:
    """SylvaForestAPI values of the stage's first forest (short names), with the schema's fallbacks."""
    return _forest_settings(stage)


def _forest_settings(stage) -> dict:
    """SylvaForestAPI values of the first forest (short names), with the schema's fallbacks."""
    for prim in stage.Traverse():
        if prim.HasAPI("SylvaForestAPI"):
            return {name.split(":")[-1]: prim.GetAttribute(name).Get()
                    for name in prim.GetPropertyNames() if name.startswith("sylva:forest:")}
    return {}


def forest_method(stage) -> str:
    """sylva:forest:method of the first forest; impostor when the stage has none."""
    for prim in stage.Traverse():
        if prim.HasAPI("SylvaForestAPI"):
            return str(prim.GetAttribute("sylva:forest:method").Get() or "impostor")
    return "impostor"


def read_instances(stage, time: float, prototypes) -> records.Instances:
    """The tree instances at `time` alone, no grid read: for a forest whose
    instancer or trees move. prototypes: the scene's (read_scene at another
    time), whose indices and grid frames the instances take; a tree that is
    not among them is an error naming it."""
    from pxr import Usd, UsdGeom

    tc = Usd.TimeCode(time)
    xf_cache = UsdGeom.XformCache(tc)
    known = {}
    for k, g in enumerate(prototypes):
        prim = stage.GetPrimAtPath(g.prim)
        known[tree_key(prim) if prim else g.prim] = (k, np.eye(4) if g.frame is None else g.frame)
    inst_proto, inst_xf, inst_paths = [], [], []

    def prototype(vol_prim, root=None):
        key = tree_key(vol_prim)
        if key not in known:
            raise InputError(f"{key}: a tree at time {time:g} that the first frame does not have (a forest "
                             "may move its trees, not add prototypes)")
        return known[key]

    _walk(stage, tc, xf_cache, prototype, inst_proto, inst_xf, inst_paths)
    return records.Instances(prototype=np.asarray(inst_proto, dtype=np.int32),
                             to_world=np.asarray(inst_xf, dtype=np.float64).reshape(-1, 4, 4),
                             paths=tuple(inst_paths))


def check_instances(stage, frames, prototypes) -> None:
    """Read the tree instances at every frame when an instancer or a tree
    moves, so a bad value at any one of them (an index past the prototypes, a
    NaN position, a zero scale) stops the job before its first frame is
    written. prototypes: the first frame's (read_scene)."""
    from pxr import UsdGeom, UsdLux

    moving = False
    for prim in all_prims(stage.GetPseudoRoot()):
        if (prim.IsA(UsdGeom.PointInstancer) or prim.HasAPI("SylvaVolumeTreeAPI")
                or prim.IsA(UsdGeom.Xformable)) and any(a.ValueMightBeTimeVarying() for a in prim.GetAttributes()):
            if prim.IsA(UsdGeom.Camera) or prim.HasAPI(UsdLux.LightAPI):
                continue
            moving = True
            break
    if moving:
        for f in frames:
            read_instances(stage, f, prototypes)


def time_varying_prims(stage) -> set[str]:
    """Paths of the prims with an attribute that may change over time (time
    samples or value clips), payloads loaded: what a renderer of several frames
    must read again per frame; the rest it can read once."""
    out = set()
    for prim in stage.Traverse():
        if any(a.ValueMightBeTimeVarying() for a in prim.GetAttributes()):
            out.add(str(prim.GetPath()))
    return out


def read_cameras(stage, frames, *, camera: str | None = None, resolution=None, settings: str | None = None):
    """Only the camera record at each frame (for demand analysis over a frame range)."""
    from pxr import Usd

    settings_prim = render_settings_prim(stage, settings)
    return [_camera(stage, Usd.TimeCode(f), camera, settings_prim, resolution) for f in frames]


def camera_sample_times(stage, frames, camera_path: str | None = None, settings: str | None = None):
    """The frames plus every authored transform sample of the camera between them."""
    from pxr import UsdGeom

    lo, hi = min(frames), max(frames)
    settings_prim = render_settings_prim(stage, settings)
    cam = _camera(stage, _tc(lo), camera_path, settings_prim, None)
    times = set(float(f) for f in frames)
    prim = stage.GetPrimAtPath(cam.path)
    while prim and not prim.IsPseudoRoot():
        for op in UsdGeom.Xformable(prim).GetOrderedXformOps() if UsdGeom.Xformable(prim) else []:
            times.update(t for t in op.GetTimeSamples() if lo <= t <= hi)
        prim = prim.GetParent()
    return sorted(times)


def _tc(t):
    from pxr import Usd

    return Usd.TimeCode(t)
