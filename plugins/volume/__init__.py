"""The reference render delegate (`--method volume`): the ground truth.

The frame comes from the reference renderer (sylva.render.volume, a library the
bake and the impostor delegates use too): every volume-tree instance
ray-marched in world space, all trees on a ray together, over the stage's
meshes and sky, light in UsdLux units, the light made once per forest and sun
for what a frame can see and kept across a job's frames (the job's cache).

The delegate contract (sylva/delegate.py): SETTINGS (`sylva plugins volume`
prints them; `--quality` picks a preset), check, and render (a frame from
scene records, which the render job calls through a delegate.FrameSession).

The method in the project's words: docs/method.md.
"""
from sylva.render.volume import DEFAULTS, QUALITY, SETTINGS, WARM, check, render  # noqa: F401
