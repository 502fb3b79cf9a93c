"""The auto method (`--method auto`): per tree and frame the cheapest form whose
predicted error keeps the frame within the forest's error budget.

Forms, cheapest first: not drawn (a tree below a pixel), the impostor (blend
mode) at a quarter, a half or the whole of the LOD target (k = 2, 1, 0: the
mip level that target asks for, as `--lod-target` takes it), and the tree
volume-rendered by the reference kernel (render/volume.render_layers), its
samples composited with the impostors' texels by depth in the same pixels,
over the same ground (plugins/impostor render, `forms`).

The error model predicts a frame's mean FLIP against the reference from what
is known before rendering it:

    E = g (1 - C) + crowd sum_i c_i f(d_i, k_i, w_i)

c_i: the share of the screen the tree's bounding sphere's disc covers in
front of every nearer disc (owned_share); d_i: the camera's distance over the
tree's bounding radius; k_i: the LOD step; w_i: how far the view is from the
nearest baked direction, in cells of the bake's grid (view_offset); C = sum
c_i; g: the error rate of the pixels no disc covers (the ground under card
shadows and sky maps, the sky); f: the mean FLIP over a tree's disc,
f(d, k, w) = a_k + b d^-p + c w, v for the volume form, 1 for a tree not
drawn (FLIP is at most 1 a pixel); crowd: how much more a tree's pixels err
in a forest than a lone tree's (other trees' card shadows on it, trees seen
through its gaps), fitted on forest frames.
The constants are fitted by benchmarks/error_model.py from measured errors of
single trees and of forest frames against the reference (ERROR_MODEL, data in
the impostor plugin's folder), which also reports how well it predicts on
cases and frames it was not fitted on.

The choice starts every tree in its cheapest form and, while the predicted
error is over the budget, takes the step (to a finer level, or to the
volume) that removes the most predicted error per unit of predicted cost
(per pixel, measured with the fit: the impostor at each level against the
finest, the volume part's volume_cost). When even every tree
as a volume leaves the ground's error over the budget, the whole frame is the
reference (`reference`; a zero budget). A tree that was a volume in the frame
before has its impostor's predicted error counted HYSTERESIS times, so a tree
near the switch does not flicker between forms from frame to frame.

The method in the project's words: docs/method.md, section 9.
"""
from __future__ import annotations

import heapq
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sylva.errors import InputError

# the fit, beside the impostor plugin (package data of sylva.plugins)
ERROR_MODEL = Path(__file__).resolve().parents[1].parent / "plugins" / "impostor" / "error_model.json"


def model_path() -> Path:
    """The error model's file: in the impostor plugin's folder, wherever the package is installed."""
    import importlib.util

    spec = importlib.util.find_spec("sylva.plugins.impostor")
    return Path(spec.origin).parent / "error_model.json" if spec and spec.origin else ERROR_MODEL
LEVELS = 3            # the impostor at 2, 1 or 0 levels coarser than the LOD target
DEFAULT_BUDGET = 0.075 # sylva:forest:errorBudget's fallback (schemas/schema.usda)
HYSTERESIS = 1.25     # a volume tree's impostor error is counted this many times (it stays a volume)
SUB_PIXEL = 0.5       # a tree whose projected radius is below this many pixels may be left out

# states of a tree, cheapest first: not drawn, impostor k = 2, 1, 0 levels coarser, volume
CULL, VOLUME = 0, LEVELS + 1


@dataclass(frozen=True)
class ErrorModel:
    """f(d, k) = a[k] + b d^-p over a tree's disc; g over the other pixels; the
    volume's cost per pixel against the impostor's."""
    a: tuple            # per k = 0, 1, 2 levels coarser
    b: float
    p: float
    g: float
    volume_cost: float
    v: float = 0.0      # the volume part's mean FLIP over its disc (its dome the bake's grid, not the reference's)
    impostor_cost: tuple = (1.0, 1.0, 1.0)          # per k: the impostor's render time against k = 0
    c: float = 0.0      # per cell of the bake's direction grid the view is off its nearest baked direction
    crowd: float = 1.0  # a forest's tree pixels err this much more than a lone tree's (fitted on forest frames)
    fitted: dict = field(default_factory=dict)      # what it was fitted on, and how well it predicts

    @classmethod
    def load(cls, path: Path | None = None) -> "ErrorModel":
        path = model_path() if path is None else path
        try:
            data = json.loads(Path(path).read_text())
            return cls(tuple(float(v) for v in data["a"]), float(data["b"]), float(data["p"]), float(data["g"]),
                       float(data["volume_cost"]), float(data.get("v", 0.0)),
                       tuple(float(c) for c in data.get("impostor_cost", (1.0, 1.0, 1.0))),
                       float(data.get("c", 0.0)), float(data.get("crowd", 1.0)), dict(data.get("fitted", {})))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{path}: the auto method's error model does not read: {exc}") from exc

    def tree_error(self, d: np.ndarray, k, offset=0.0) -> np.ndarray:
        """Mean FLIP over the disc of trees at d bounding radii, k levels coarser, seen
        `offset` cells of the bake's direction grid off the nearest baked direction."""
        d = np.maximum(np.asarray(d, np.float64), 1.0)
        a = np.asarray(self.a, np.float64)[np.asarray(k, np.int64)]
        return np.minimum(1.0, a + self.b * d ** -self.p + self.c * np.asarray(offset, np.float64))


@dataclass
class Forms:
    """Per instance (N,): impostor (uint8, drawn as an impostor), coarser (mip
    levels coarser than the LOD target), volume (bool); the frame's predicted
    mean FLIP; reference: the whole frame is the reference's."""
    impostor: np.ndarray
    coarser: np.ndarray
    volume: np.ndarray
    predicted: float
    reference: bool = False
    volume_settings: dict = field(default_factory=dict)
    state: np.ndarray | None = None
    visible: np.ndarray | None = None

    def counts(self) -> dict:
        return {"auto_volume": int(self.volume.sum()), "auto_impostor": int(self.impostor.sum()),
                "auto_culled": int(((self.state == CULL) & self.visible).sum()) if self.state is not None else 0,
                "auto_predicted": float(self.predicted), "auto_reference": bool(self.reference)}


def visible_spheres(cam, centre, radius) -> np.ndarray:
    """Bounding spheres in the view frustum (method/demand.py)."""
    from sylva.method.demand import frustum_visible

    return frustum_visible(cam, np.asarray(centre, np.float64).reshape(-1, 3), np.asarray(radius, np.float64))


def project(cam, centre) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sphere centres on the image: (x, y in pixels, y up from the bottom edge;
    distance from the eye; in front of the eye)."""
    centre = np.asarray(centre, np.float64).reshape(-1, 3)
    w2c = np.linalg.inv(cam.to_world)
    p = centre @ w2c[:3, :3].T + w2c[:3, 3]
    W, H = cam.width, cam.height
    if cam.orthographic:
        px = W / cam.h_aperture
        x = (p[:, 0] - cam.h_offset) * px + 0.5 * W
        y = (p[:, 1] - cam.v_offset) * px + 0.5 * H
        infront = np.ones(len(p), bool)
    else:
        depth = np.maximum(-p[:, 2], 1e-9)
        x = (p[:, 0] / depth * cam.focal_length - cam.h_offset) / cam.h_aperture * W + 0.5 * W
        y = (p[:, 1] / depth * cam.focal_length - cam.v_offset) / cam.h_aperture * W + 0.5 * H
        infront = -p[:, 2] > 0
    return x, y, np.linalg.norm(p, axis=1), infront


def footprint(cam, centre: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(share of the screen each bounding sphere's disc covers, its radius in
    pixels, distance over radius) for a camera record; a sphere around the eye
    covers the screen."""
    radius = np.asarray(radius, np.float64).reshape(-1)
    x, y, dist, infront = project(cam, centre)
    d = dist / np.maximum(radius, 1e-12)
    W, H = cam.width, cam.height
    if cam.orthographic:
        r_px = radius * (W / cam.h_aperture)
    else:
        r_px = cam.focal_length / cam.h_aperture * W * radius / np.sqrt(np.maximum(dist ** 2 - radius ** 2, 1e-18))
    # the disc's square clipped to the screen, times pi / 4
    wx = np.clip(x + r_px, 0, W) - np.clip(x - r_px, 0, W)
    wy = np.clip(y + r_px, 0, H) - np.clip(y - r_px, 0, H)
    share = np.where(infront, wx * wy * (math.pi / 4) / (W * H), 0.0)
    around = dist <= radius
    share = np.where(around, 1.0, np.minimum(share, 1.0))
    r_px = np.where(around, np.inf, r_px)
    return share, r_px, d


def owned_share(cam, centre, radius, visible, columns: int = 160) -> np.ndarray:
    """Per instance the share of the screen its disc covers in front of every
    nearer disc: the discs rasterised nearest first on a coarse grid
    (`columns` cells across), each cell counted once, so trees that overlap
    on screen are not counted twice (a forest's discs overlap a great deal).
    A bounding sphere around the eye (no disc) gets the cells every disc left."""
    centre = np.asarray(centre, np.float64).reshape(-1, 3)
    radius = np.asarray(radius, np.float64).reshape(-1)
    n = len(radius)
    out = np.zeros(n)
    W, H = cam.width, cam.height
    cols = max(1, min(columns, W))
    rows = max(1, int(round(cols * H / W)))
    sx, sy = W / cols, H / rows
    x, y_up, dist, _ = project(cam, centre)
    y = H - y_up                                  # rows grow downwards
    _, r_px, _ = footprint(cam, centre, radius)
    free = np.ones((rows, cols), bool)
    cx = (np.arange(cols) + 0.5) * sx
    cy = (np.arange(rows) + 0.5) * sy
    around = ~np.isfinite(r_px)
    # a sphere around the eye has no disc: it is rasterised after every disc and
    # takes the cells they leave free, else it would claim the whole screen and
    # leave the trees it does not hide no share at all
    for i in np.lexsort((dist, around)):
        if not visible[i]:
            continue
        if around[i]:
            out[i] = free.sum()
            free[:] = False
            break
        c0, c1 = np.searchsorted(cx, [x[i] - r_px[i], x[i] + r_px[i]])
        r0, r1 = np.searchsorted(cy, [y[i] - r_px[i], y[i] + r_px[i]])
        if c0 >= c1 or r0 >= r1:
            continue
        inside = ((cx[None, c0:c1] - x[i]) ** 2 + (cy[r0:r1, None] - y[i]) ** 2) <= r_px[i] ** 2
        take = inside & free[r0:r1, c0:c1]
        out[i] = take.sum()
        free[r0:r1, c0:c1] &= ~take
    return out / (rows * cols)


def view_offset(w2l, centre, eye, steps) -> np.ndarray:
    """Per instance how far its view direction is from the nearest baked
    direction, in cells of its azimuth/elevation grid (0 on a node; at most
    0.71, a cell's middle): w2l (N, 3, 4) or (N, 4, 4) world to local, the
    instances' centres, the eye, steps (N, 2) azimuth and elevation steps in
    degrees (elevations from -90, azimuths from 0)."""
    w2l = np.asarray(w2l, np.float64)
    v = np.einsum("nij,nj->ni", w2l[:, :3, :3], np.asarray(eye, np.float64)[None] - np.asarray(centre))
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    el = np.degrees(np.arcsin(np.clip(v[:, 2], -1.0, 1.0)))
    az = np.degrees(np.arctan2(v[:, 1], v[:, 0])) % 360.0
    steps = np.asarray(steps, np.float64).reshape(-1, 2)
    fa = (az / steps[:, 0]) % 1.0
    fe = ((el + 90.0) / steps[:, 1]) % 1.0
    wa, we = np.minimum(fa, 1.0 - fa), np.minimum(fe, 1.0 - fe)
    return np.sqrt(wa * wa + we * we)


def choose(model: ErrorModel, cam, centre, radius, visible, inside, budget: float,
           previous: np.ndarray | None = None, volume_settings: dict | None = None, offset=None) -> Forms:
    """The forms of a frame's instances (Forms). visible: in the view frustum;
    inside: the camera inside the tree's box (only the volume can draw it);
    previous: the states of the frame before (hysteresis), or None; offset:
    view_offset per instance (None: 0)."""
    n = len(visible)
    visible = np.asarray(visible, bool)
    _, r_px, d = footprint(cam, centre, radius)
    share = owned_share(cam, centre, radius, visible)
    offset = np.zeros(n) if offset is None else np.asarray(offset, np.float64)
    # the error of each state, per instance
    err = np.zeros((n, LEVELS + 2))
    err[:, CULL] = share
    for s in range(1, LEVELS + 1):
        err[:, s] = share * model.crowd * model.tree_error(d, LEVELS - s, offset)
    err[:, VOLUME] = share * model.v
    if previous is not None and len(previous) == n:
        was = previous == VOLUME
        err[was, 1:VOLUME] *= HYSTERESIS
    cost = np.zeros((n, LEVELS + 2))
    for s in range(1, LEVELS + 1):
        cost[:, s] = share * model.impostor_cost[LEVELS - s]
    cost[:, VOLUME] = share * model.volume_cost
    # where each tree starts: left out when invisible or below a pixel, the volume when the
    # camera is inside it (no impostor can stand for it), else the coarsest impostor
    state = np.full(n, 1, np.int64)
    state[(r_px < SUB_PIXEL) | ~visible] = CULL
    state[inside & visible] = VOLUME
    total = float(np.minimum(share.sum(), 1.0))
    ground = model.g * (1.0 - total)
    predicted = ground + float(err[np.arange(n), state].sum())
    heap = []

    def push(i):
        s = state[i]
        best, best_to = 0.0, -1
        for t in range(s + 1, VOLUME + 1):
            gain = err[i, s] - err[i, t]
            dc = max(cost[i, t] - cost[i, s], 1e-12)
            if gain > 0 and gain / dc > best:
                best, best_to = gain / dc, t
        if best_to >= 0:
            heapq.heappush(heap, (-best, i, s, best_to))

    if budget < math.inf:
        for i in np.flatnonzero(visible & (state < VOLUME)):
            push(int(i))
    while predicted > budget and heap:
        _, i, s, t = heapq.heappop(heap)
        if state[i] != s:
            continue
        predicted -= err[i, s] - err[i, t]
        state[i] = t
        push(i)
    reference = predicted > budget + 1e-12 or budget <= 0.0
    volume = state == VOLUME
    impostor = (state >= 1) & (state <= LEVELS)
    coarser = np.where(impostor, LEVELS - state, 0).astype(np.int64)
    return Forms(impostor.astype(np.uint8), coarser, volume, max(predicted, 0.0), bool(reference),
                 dict(volume_settings or {}), state, np.asarray(visible, bool))


# the volume part's settings (render/volume): the dome from the per-voxel grid, as the bake
# lights the impostors, so a tree looks the same in both forms (the converged dome sums cost
# about 9x the camera pass: benchmarks/reference.py)
VOLUME_SETTINGS = {"sky_shadows": "grid"}


@dataclass
class Request:
    """What the impostor delegate needs to choose a frame's forms: the budget
    (sylva:forest:errorBudget), the error model, the volume part's settings
    (render/volume), and the states of the frame before (kept by the shot)."""
    budget: float
    model: ErrorModel
    volume_settings: dict = field(default_factory=lambda: dict(VOLUME_SETTINGS))
    previous: np.ndarray | None = None

    def choose(self, cam, centre, radius, visible, inside, offset=None) -> Forms:
        forms = choose(self.model, cam, centre, radius, visible, inside, self.budget, self.previous,
                       self.volume_settings, offset)
        self.previous = forms.state
        return forms


def check_budget(value, where: str) -> float:
    try:
        b = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where} {value!r}: the predicted mean FLIP a frame may have, a number >= 0") from None
    if not b >= 0:
        raise InputError(f"{where} {value!r}: the predicted mean FLIP a frame may have, a number >= 0 (inf: any)")
    return b


def plan(first, cameras, budget: float, model: ErrorModel, grid, instances=None) -> list[np.ndarray]:
    """What a bake for the auto method must hold: per camera record of the
    shot, per instance the finest LOD step any render of the shot can draw it
    at as an impostor (k levels coarser than the target, 0..LEVELS-1), -1
    where it is never an impostor (left out, a volume, or the whole frame the
    reference's). The forms are chosen as a render chooses them, in two
    ways: the shot in order (the hysteresis carried from frame to frame, as
    one render of the whole shot) and every frame afresh (a chunk of the shot
    starting there, as a farm renders it); a frame's tree that either asks
    to be an impostor is baked. Chunks starting elsewhere can still differ:
    the delegate draws a tree whose views were not baked as a volume.

    first: the first frame's scene (records.Scene); grid: the bake's
    direction grid (demand.Grid); instances: per camera the trees at its
    time (None: the first scene's)."""
    from dataclasses import replace

    from sylva.method.viewblend import instance_spheres

    per_camera = [first.instances] * len(cameras) if instances is None else list(instances)
    geometry = {}
    lo = np.array([g.local_box[0] for g in first.prototypes]).reshape(-1, 3)
    hi = np.array([g.local_box[1] for g in first.prototypes]).reshape(-1, 3)
    out, previous = [], None
    for cam, inst in zip(cameras, per_camera):
        if id(inst) not in geometry:
            _, centre, radius = instance_spheres(replace(first, instances=inst))
            w2l = np.linalg.inv(np.asarray(inst.to_world, np.float64)) if len(radius) else np.zeros((0, 4, 4))
            proto = np.asarray(inst.prototype, np.int64)
            geometry[id(inst)] = (centre, radius, w2l, proto)
        centre, radius, w2l, proto = geometry[id(inst)]
        n = len(radius)
        eye = np.asarray(cam.position, np.float64)
        visible = visible_spheres(cam, centre, radius)
        local_eye = np.einsum("nij,j->ni", w2l[:, :3, :3], eye) + w2l[:, :3, 3] if n else np.zeros((0, 3))
        inside = np.all((local_eye >= lo[proto]) & (local_eye <= hi[proto]), axis=1) & (not cam.orthographic)
        if grid.octahedral:
            offset = np.full(n, 0.25)           # as the delegate counts it: a mean offset
        else:
            offset = view_offset(w2l, centre, eye, np.tile([grid.az_step, grid.el_step], (n, 1)))
        in_order = choose(model, cam, centre, radius, visible, inside, budget, previous, None, offset)
        runs = [in_order]
        if previous is not None:             # a chunk starting at this frame
            runs.append(choose(model, cam, centre, radius, visible, inside, budget, None, None, offset))
        previous = in_order.state
        finest = np.full(n, -1, np.int64)
        for forms in runs:
            if forms.reference:
                continue
            drawn = forms.impostor != 0
            finest = np.where(drawn & ((finest < 0) | (forms.coarser < finest)), forms.coarser, finest)
        out.append(finest)
    return out
