"""Blender Cycles' side of benchmarks/peer_cycles.py: run by the peer environment's Python
(`.venv-peer/bin/python`, bpy 5.0.1), never imported by Sylva.

    .venv-peer/bin/python benchmarks/peer_cycles_blender.py SCENE.json --samples 1,4,16
        [--denoise off|on|both] --frames 1,2,3 --out DIR --timings OUT.json

SCENE.json is what peer_cycles.py exported from a stage (`export`): the trees as
OpenVDB files written by Sylva's VDB writer (grids `density` and `color`, in the
prototype's own space), every instance's prototype-to-world matrix, the ground
meshes as triangle arrays with their albedo, the DistantLights and the constant
dome, and the camera at each frame. The model mapped onto Cycles' nodes:

- extinction sigma_t = gamma * density and single-scattering albedo = colour:
  Volume Scatter (colour Cd, density gamma d: sigma_s = Cd gamma d) + Volume
  Absorption (colour Cd, density gamma d: sigma_a = (1 - Cd) gamma d), whose coefficients add to sigma_t = gamma d per channel with
  sigma_s / sigma_t = Cd; phase Henyey-Greenstein of the tree's anisotropy (0:
  isotropic);
- a DistantLight: a Sun lamp whose strength times colour is the irradiance (W/m^2
  in Cycles, on a plane facing the sun, as UsdLux's normalised irradiance), with the
  light's angular diameter;
- the dome: the world's background, radiance = its colour (strength 1);
- the ground: Diffuse BSDF of the mesh's display colour (Lambert, radiance = albedo
  E / pi, as Sylva shades it);
- single scattering, as Sylva's model: every bounce count 0, so a path is the camera
  ray, one scattering event (volume or surface) and the light's direct
  contribution through the transmittance;
- a box pixel filter one pixel wide (Sylva box-filters its sub-pixel rays), the
  Standard view transform, frames written as float OpenEXR, scene linear.

One process renders every point (sample count, denoised or not) of the frames,
with persistent data on, as a user rendering a shot would have it: a warm-up
render of the first frame at one sample takes Cycles' scene sync (volumes
loaded, BVH built; minutes for the sample forest's 128 volume objects), and
every later render reuses it. Each frame's render is timed on its own
(bpy.ops.render.render). The timings JSON holds the scene build, the warm-up,
every point's frames' seconds and the process's.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

T_START = time.perf_counter()

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix  # noqa: E402


def clear_scene():
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("cycles", default_set=True)      # the factory settings leave it off in bpy
    return bpy.context.scene


def empty_material(name: str):
    """A material with no nodes but its output: (material, node tree, output node)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    return mat, nt, nt.nodes.new("ShaderNodeOutputMaterial")


def tree_material(name: str, gamma: float, anisotropy: float):
    mat, nt, out = empty_material(name)
    dens = nt.nodes.new("ShaderNodeAttribute")
    dens.attribute_type = "GEOMETRY"
    dens.attribute_name = "density"
    col = nt.nodes.new("ShaderNodeAttribute")
    col.attribute_type = "GEOMETRY"
    col.attribute_name = "color"
    mul = nt.nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.inputs[1].default_value = float(gamma)
    nt.links.new(dens.outputs["Fac"], mul.inputs[0])
    scat = nt.nodes.new("ShaderNodeVolumeScatter")
    absorb = nt.nodes.new("ShaderNodeVolumeAbsorption")
    nt.links.new(col.outputs["Color"], scat.inputs["Color"])
    # Cycles' absorption coefficient is (1 - its colour) * density
    nt.links.new(col.outputs["Color"], absorb.inputs["Color"])
    nt.links.new(mul.outputs["Value"], scat.inputs["Density"])
    nt.links.new(mul.outputs["Value"], absorb.inputs["Density"])
    if "Anisotropy" in scat.inputs:
        scat.inputs["Anisotropy"].default_value = float(anisotropy)
    add = nt.nodes.new("ShaderNodeAddShader")
    nt.links.new(scat.outputs[0], add.inputs[0])
    nt.links.new(absorb.outputs[0], add.inputs[1])
    nt.links.new(add.outputs[0], out.inputs["Volume"])
    return mat


def diffuse_material(name: str, color):
    mat, nt, out = empty_material(name)
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*map(float, color), 1.0)
    bsdf.inputs["Roughness"].default_value = 0.0
    nt.links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def build(scene_json: dict, samples: int, denoise: bool, threads: int):
    scene = clear_scene()
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device = "CPU"
    cy.samples = int(samples)
    cy.use_adaptive_sampling = False
    cy.use_denoising = bool(denoise)
    if denoise:
        cy.denoiser = "OPENIMAGEDENOISE"
    for attr in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                 "volume_bounces", "transparent_max_bounces"):
        setattr(cy, attr, 0)
    cy.caustics_reflective = False
    cy.caustics_refractive = False
    cy.pixel_filter_type = "BOX"
    cy.filter_width = 1.0
    cy.seed = 0
    scene.render.threads_mode = "FIXED" if threads else "AUTO"
    if threads:
        scene.render.threads = int(threads)
    w, h = scene_json["resolution"]
    scene.render.resolution_x, scene.render.resolution_y = int(w), int(h)
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.exr_codec = "ZIP"
    scene.render.image_settings.color_mode = "RGBA"
    # keep the synced scene (volumes loaded, BVH) from render to render, as a user rendering a
    # shot would: without it every frame syncs the whole forest again
    scene.render.use_persistent_data = True
    scene.render.use_compositing = False
    scene.render.use_sequencer = False

    world = bpy.data.worlds.new("dome")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*map(float, scene_json["dome"]["radiance"]), 1.0)
    bg.inputs["Strength"].default_value = 1.0
    scene.world = world

    for k, sun in enumerate(scene_json["suns"]):
        e = np.asarray(sun["irradiance"], np.float64)
        strength = float(e.max())
        if strength <= 0:
            continue
        lamp = bpy.data.lights.new(f"sun{k}", type="SUN")
        lamp.energy = strength
        lamp.color = tuple(float(v) for v in e / strength)
        lamp.angle = math.radians(float(sun["angle_degrees"]))
        obj = bpy.data.objects.new(f"sun{k}", lamp)
        # a sun lamp shines along its local -Z: its +Z towards the sun
        z = np.asarray(sun["direction"], np.float64)
        z /= np.linalg.norm(z)
        ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
        x = np.cross(ref, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
        obj.matrix_world = Matrix(m.tolist())
        scene.collection.objects.link(obj)

    for k, mesh in enumerate(scene_json["meshes"]):
        tris = np.load(mesh["triangles"])
        verts = tris.reshape(-1, 3)
        faces = np.arange(len(verts)).reshape(-1, 3)
        me = bpy.data.meshes.new(f"mesh{k}")
        me.from_pydata(verts.tolist(), [], faces.tolist())
        me.update()
        me.materials.append(diffuse_material(f"ground{k}", mesh["color"]))
        obj = bpy.data.objects.new(f"mesh{k}", me)
        scene.collection.objects.link(obj)

    volumes = []
    for k, proto in enumerate(scene_json["prototypes"]):
        vol = bpy.data.volumes.new(f"tree{k}")
        vol.filepath = proto["vdb"]
        vol.materials.append(tree_material(f"tree{k}", proto["gamma"], proto["anisotropy"]))
        volumes.append(vol)
    for k, inst in enumerate(scene_json["instances"]):
        obj = bpy.data.objects.new(f"inst{k}", volumes[inst["prototype"]])
        obj.matrix_world = Matrix(inst["matrix"])
        scene.collection.objects.link(obj)

    cam = bpy.data.cameras.new("camera")
    cam_obj = bpy.data.objects.new("camera", cam)
    scene.collection.objects.link(cam_obj)
    scene.camera = cam_obj
    return scene, cam_obj


def place_camera(scene, cam_obj, c: dict) -> None:
    cam = cam_obj.data
    cam.type = "ORTHO" if c.get("orthographic") else "PERSP"
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = float(c["h_aperture"])
    cam.sensor_height = float(c["v_aperture"])
    cam.lens = float(c["focal_length"])
    # Blender's shift is in units of the larger image side
    side = float(c["h_aperture"]) if scene.render.resolution_x >= scene.render.resolution_y else float(c["v_aperture"])
    cam.shift_x = float(c["h_offset"]) / side
    cam.shift_y = float(c["v_offset"]) / side
    cam.clip_start = max(1e-4, float(c["near"]))
    cam.clip_end = float(c["far"])
    cam_obj.matrix_world = Matrix(c["to_world"])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--samples", required=True, help="samples a pixel, comma-separated: a point each")
    ap.add_argument("--denoise", choices=["off", "on", "both"], default="off",
                    help="OpenImageDenoise on each point's frames, or each point both ways")
    ap.add_argument("--frames", required=True, help="comma-separated frames of the scene file")
    ap.add_argument("--out", required=True, help="folder: a sub-folder of frames per point")
    ap.add_argument("--timings", required=True)
    ap.add_argument("--threads", type=int, default=0, help="render threads (default: every core)")
    ap.add_argument("--step-rate", type=float, default=1.0, help="Cycles' volume step rate (default 1)")
    args = ap.parse_args()
    data = json.loads(Path(args.scene).read_text())
    cams = {f"{c['frame']:g}": c for c in data["cameras"]}
    frames = [f for f in args.frames.split(",") if f]
    missing = [f for f in frames if f"{float(f):g}" not in cams]
    if missing:
        print(f"peer_cycles_blender: frames {missing} are not in {args.scene}", file=sys.stderr)
        return 2
    modes = {"off": (False,), "on": (True,), "both": (False, True)}[args.denoise]
    points = [(int(n), d) for n in args.samples.split(",") if n for d in modes]
    t0 = time.perf_counter()
    scene, cam_obj = build(data, points[0][0], points[0][1], args.threads)
    scene.cycles.volume_step_rate = float(args.step_rate)
    build_seconds = time.perf_counter() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # a warm-up frame at one sample: Cycles' scene sync (volumes loaded, BVH built), which the
    # persistent data then keeps for every later render, lands in it, not in a measured frame
    place_camera(scene, cam_obj, cams[f"{float(frames[0]):g}"])
    scene.cycles.samples, scene.cycles.use_denoising = 1, False
    scene.render.filepath = str(out / "warm.exr")
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    warm_seconds = time.perf_counter() - t
    (out / "warm.exr").unlink(missing_ok=True)
    print(f"cycles: scene sync (one-sample warm-up) {warm_seconds:.1f} s", flush=True)
    results = []
    for n, denoise in points:
        scene.cycles.samples, scene.cycles.use_denoising = n, denoise
        if denoise:
            scene.cycles.denoiser = "OPENIMAGEDENOISE"
        folder = out / f"{n}{'d' if denoise else ''}"
        folder.mkdir(parents=True, exist_ok=True)
        rows = []
        for f in frames:
            place_camera(scene, cam_obj, cams[f"{float(f):g}"])
            path = folder / f"cycles.{int(round(float(f))):04d}.exr"
            scene.render.filepath = str(path)
            t = time.perf_counter()
            bpy.ops.render.render(write_still=True)
            rows.append({"frame": float(f), "seconds": time.perf_counter() - t, "file": str(path)})
            print(f"cycles: {n} spp{' denoised' if denoise else ''}, frame {float(f):g}: {rows[-1]['seconds']:.2f} s",
                  flush=True)
        results.append({"samples": n, "denoise": denoise, "frames": rows})
    Path(args.timings).write_text(json.dumps({
        "import_seconds": t0 - T_START, "build_seconds": build_seconds, "warm_seconds": warm_seconds,
        "points": results, "process_seconds": time.perf_counter() - T_START, "blender": bpy.app.version_string,
        "step_rate": args.step_rate}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
