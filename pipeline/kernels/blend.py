"""Per-pixel view blending of baked tiles (the `blend` impostor mode; numba, no pxr).

Instead of a view texture per tree and frame (paper 3.2), every camera ray
that meets a tree makes its own view of the tree from the baked tiles, as
octahedral impostors do:

0. the ray is met with the tree's bounding sphere, then with its density's
   support box in the tree's frame (tighter; t is the same on both rays);
1. a direction in the tree's frame (towards the viewer) gives the baked
   directions around it and their weights: three, barycentric in the half of
   the azimuth/elevation cell it falls in (`triangle`), the one nearest
   (`nearest`), or the cell's four
   corners, bilinear (the paper's a00..a11). The direction is the ray's own
   for a near tree (`per_ray`: its angular radius exceeds a fraction of a
   cell), else the tree's direction to the eye, chosen once per frame
   (instance_views);
2. for each of those views the ray is met with the plane through the tree's
   centre perpendicular to the view and the tile's opacity and depth are read
   there (the nearest texel, or bilinear); their opacity-weighted mean depth
   is where every view starts: the point on the ray at that depth, moved
   along the ray to the depth the view's tile holds there (parallax
   correction; `iterations` times), where colour and opacity are read
   (bilinear, at the mip level the instance's LOD asks for). A view whose own
   plane crossing misses the tree still finds it from the others' depth;
3. the views are blended with the weights into one layer per tree at the
   opacity-weighted depth, and the layers of all trees on the ray are
   composited front to back by that depth, with other trees' shadows (the
   sun cards' deep shadow map) on the part of each layer the sun lights and
   the other trees' cover of the sky (kernels/ambient, a grid per instance)
   on the part the dome lights.

A near tree thus gets each ray's own direction, not one per tree, and no
texture is made per frame. Tile convention (warp.py): texel (row, col) of a
tile W wide sits at right = (col + 0.5) / r * W - W / 2, up = W / 2 -
(row + 0.5) / r * W, and depth Z behind the plane through the centre (away
from the viewer); tiles are (r, r, NC) interleaved: premultiplied colour,
opacity, depth, and the part of the colour the dome lights (the bake's
tree lit by its dome alone), held as half floats (decoded through a table).
Angles are radians inside the kernel, lengths the
prototype's local units unless said (world units on the camera ray).

The method in the project's words: docs/method.md, section 3 (the blend mode) and 6a.
"""
from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np
from llvmlite import ir
from numba import prange, types
from numba.extending import intrinsic

from . import NJIT, NJIT_INLINE, NJIT_PARALLEL, NJIT_TILE, borrow, keep
from .camera import TILE, tile_count
from .deep import deep_add
from .impostor import HIDDEN_T, ground_light, local_light
from .shadowmap import lookup_map
from .trace import trace_tile

# render_blended's arguments, grouped (numba passes a named tuple as one value):
# per instance its prototype, world-to-local 3x4, bounding sphere, mip level, and
# the views it is drawn with (per_ray != 0: each ray's own; else views: instance_views)
# (and cover: the other trees' cover of its sky, a (nz, ny, nx) grid over its prototype's box, kernels/ambient)
Instances = namedtuple("Instances", "proto w2l centre radius level per_ray views cover")
# per prototype its density support box (local lo, hi), view grid, centre, window,
# and where its views' tiles are (node_slot from node_off, slot_basis)
Prototypes = namedtuple("Prototypes", "box grid centre window node_slot node_off slot_basis")
# weights: the views around a direction (WEIGHTS: 0 bilinear, 1 triangle, 2 nearest)
BlendOptions = namedtuple("BlendOptions", "iterations weights plane_nearest")
WEIGHTS = {"bilinear": 0, "triangle": 1, "nearest": 2}
NC = 8      # channels a stored texel (method/viewblend.CHANNELS): premultiplied r g b, opacity, depth, dome share r g b


@numba.njit(**NJIT_INLINE)
def _footprint(tile, x, y):
    """The four texels around (x, y) (texel coordinates of the whole tile) of
    a tile's stored rectangle, clamped to its edge texels: (first value, x
    stride, y stride, bilinear weights). tile: (offset, texels across the
    whole tile, x0, y0, w, h), the rectangle of w x h texels at (x0, y0) that
    holds every non-zero texel with a ring of zero texels around it (where it
    does not meet the tile's edge), so clamping to it reads what clamping to
    the whole tile would."""
    off, _, x0, y0, w, h = tile
    x = min(max(x, x0), x0 + w - 1.0)
    y = min(max(y, y0), y0 + h - 1.0)
    i = min(int(x), x0 + w - 2) if w > 1 else x0
    j = min(int(y), y0 + h - 2) if h > 1 else y0
    fx, fy = x - i, y - j
    sx = NC if w > 1 else 0
    sy = w * NC if h > 1 else 0
    return (off + ((j - y0) * w + (i - x0)) * NC, sx, sy, (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy)


@numba.njit(**NJIT_INLINE)
def _lerp(bits, lut, b, sx, sy, w00, w10, w01, w11):
    return w00 * lut[bits[b]] + w10 * lut[bits[b + sx]] + w01 * lut[bits[b + sy]] + w11 * lut[bits[b + sy + sx]]


@intrinsic
def _lerp8(typingctx, bits, b, sx, sy, w00, w10, w01, w11):
    """_lerp of the eight channels of a texel at once: the four texels at
    bits[b], bits[b + sx], bits[b + sy] and bits[b + sy + sx] (eight half
    floats each, NC) are each one vector load widened to float64 (F16C where
    the CPU has it), weighed and summed in _lerp's order, ((w00 t00 + w10 t10)
    + w01 t01) + w11 t11: the same values as eight _lerp calls through the
    half-float table, at a tenth of the loads. bits: C-contiguous uint16."""
    if not (isinstance(bits, types.Array) and bits.dtype == types.uint16 and bits.ndim == 1
            and bits.layout == "C"):
        return None
    ret = types.UniTuple(types.float64, NC)
    sig = ret(bits, b, sx, sy, w00, w10, w01, w11)

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        halves, doubles = ir.VectorType(ir.HalfType(), NC), ir.VectorType(ir.DoubleType(), NC)
        i32 = ir.IntType(32)
        base, dx, dy = (context.cast(builder, a, t, types.int64) for a, t in zip(args[1:4], signature.args[1:4]))
        offsets = (base, builder.add(base, dx), builder.add(base, dy), builder.add(builder.add(base, dy), dx))
        total = None
        for off, w, w_type in zip(offsets, args[4:], signature.args[4:]):
            texel = builder.load(builder.bitcast(builder.gep(data, [off]), halves.as_pointer()), align=2)
            weight = builder.insert_element(ir.Constant(doubles, ir.Undefined),
                                            context.cast(builder, w, w_type, types.float64), ir.Constant(i32, 0))
            weight = builder.shuffle_vector(weight, ir.Constant(doubles, ir.Undefined),
                                            ir.Constant(ir.VectorType(i32, NC), [0] * NC))
            term = builder.fmul(weight, builder.fpext(texel, doubles))
            total = term if total is None else builder.fadd(total, term)
        return context.make_tuple(builder, ret, [builder.extract_element(total, ir.Constant(i32, c))
                                                 for c in range(NC)])
    return sig, codegen


@numba.njit(**NJIT_INLINE)
def fetch(tex, tile, x, y):
    """Bilinear read of the channels of a tile (_footprint) at continuous
    texel coordinates (x right, y down, texel centres at integers), clamped to
    the edge texels; (cr, cg, cb, a, z, sr, sg, sb): s the colour's dome share.
    tex: (bits, lut), the tiles as half floats (uint16 bits) and the 65536
    float32 values they stand for (the table fetch_az reads; _lerp8 widens
    the bits itself)."""
    bits, lut = tex
    b, sx, sy, w00, w10, w01, w11 = _footprint(tile, x, y)
    return _lerp8(bits, b, sx, sy, w00, w10, w01, w11)


@numba.njit(**NJIT_INLINE)
def fetch_az(tex, tile, x, y):
    """fetch() of the opacity and depth alone: (a, z)."""
    bits, lut = tex
    b, sx, sy, w00, w10, w01, w11 = _footprint(tile, x, y)
    b += 3
    a = _lerp(bits, lut, b, sx, sy, w00, w10, w01, w11)
    z = _lerp(bits, lut, b + 1, sx, sy, w00, w10, w01, w11)
    return a, z


@numba.njit(**NJIT_INLINE)
def octahedral_nodes(vx, vy, vz, n):
    """The cell of unit direction v on an n x n octahedral grid
    (method/demand.Grid): (i0, j0, i1, j1, fa, fe), its corner nodes and v's
    offsets in it as fractions (view_nodes weighs them)."""
    s = abs(vx) + abs(vy) + abs(vz)
    x, y, z = vx / s, vy / s, vz / s
    if z < 0.0:
        x, y = (1.0 - abs(y)) * (1.0 if x >= 0.0 else -1.0), (1.0 - abs(x)) * (1.0 if y >= 0.0 else -1.0)
    m = n - 1
    gs, gt = (x + 1.0) * 0.5 * m, (y + 1.0) * 0.5 * m
    i0 = min(max(int(math.floor(gs)), 0), m - 1)
    j0 = min(max(int(math.floor(gt)), 0), m - 1)
    fa, fe = min(max(gs - i0, 0.0), 1.0), min(max(gt - j0, 0.0), 1.0)
    return i0, j0, i0 + 1, j0 + 1, fa, fe


@numba.njit(**NJIT_INLINE)
def view_nodes(vx, vy, vz, az_step, el_step, n_az, n_el, el_lo, el_hi, weights, octahedral=False):
    """The four baked directions around unit direction v (towards the viewer,
    tree frame) and their bilinear weights: (i0, j0, i1, j1, w00, w01, w10,
    w11, clamped). Steps and limits in degrees; the elevation is clamped into
    the baked rows [el_lo, el_hi]; azimuth wraps at 360. weights (WEIGHTS):
    0 the four bilinear ones; 1 three views (barycentric in the half of the
    cell v falls in; the fourth weight 0); 2 the one corner nearest v in the
    grid's coordinates (the largest bilinear weight; a tie to the next
    node), weight 1, returned as (i, j, i, j, 1, 0, 0, 0)."""
    if octahedral:
        i0, j0, i1, j1, fa, fe = octahedral_nodes(vx, vy, vz, n_az)
        clamped = False
    else:
        el = math.degrees(math.asin(min(1.0, max(-1.0, vz))))
        az = math.degrees(math.atan2(vy, vx)) if abs(vz) < 1.0 - 1e-12 else 0.0
        if az < 0.0:
            az += 360.0
        clamped = el < el_lo - 1e-9 or el > el_hi + 1e-9
        el = min(max(el, el_lo), el_hi)
        i0 = min(int(math.floor(az / az_step)), n_az - 1)
        j0 = min(max(int(math.floor((el + 90.0) / el_step)), 0), n_el - 2)
        da = min(max(az - i0 * az_step, 0.0), az_step)
        de = min(max(el - (-90.0 + j0 * el_step), 0.0), el_step)
        i1 = (i0 + 1) % n_az
        fa, fe = da / az_step, de / el_step
    if weights == 2:
        i, j = (i0 if fa < 0.5 else i1), (j0 if fe < 0.5 else j0 + 1)
        return i, j, i, j, 1.0, 0.0, 0.0, 0.0, clamped
    if weights == 0:
        return i0, j0, i1, j0 + 1, (1.0 - fa) * (1.0 - fe), (1.0 - fa) * fe, fa * (1.0 - fe), fa * fe, clamped
    # the cell's two triangles (split along its (i1, j0) - (i0, j1) diagonal):
    # barycentric weights of three views, continuous across the diagonal and
    # equal to the bilinear weights along the cell's edges
    if fa + fe <= 1.0:
        return i0, j0, i1, j0 + 1, 1.0 - fa - fe, fe, fa, 0.0, clamped
    return i0, j0, i1, j0 + 1, 0.0, 1.0 - fa, 1.0 - fe, fa + fe - 1.0, clamped


@numba.njit(**NJIT_INLINE)
def _project(basis, qx, qy, qz, lx, ly, lz):
    """The ray q + lam * l in a view's frame: (bq, bl, rq, rl, uq, ul), the
    back, right and up coordinates of q and of l."""
    return (qx * basis[0, 0] + qy * basis[0, 1] + qz * basis[0, 2], lx * basis[0, 0] + ly * basis[0, 1] + lz * basis[0, 2],
            qx * basis[1, 0] + qy * basis[1, 1] + qz * basis[1, 2], lx * basis[1, 0] + ly * basis[1, 1] + lz * basis[1, 2],
            qx * basis[2, 0] + qy * basis[2, 1] + qz * basis[2, 2], lx * basis[2, 0] + ly * basis[2, 1] + lz * basis[2, 2])


@numba.njit(**NJIT_INLINE)
def plane_sample(tex, tile, basis, width, qx, qy, qz, lx, ly, lz, nearest):
    """(opacity, depth) of a baked view where the ray crosses the plane
    through the tree's centre perpendicular to the view, bilinear or from the
    nearest texel; (0, 0) off the tile."""
    bq, bl, rq, rl, uq, ul = _project(basis, qx, qy, qz, lx, ly, lz)
    if bl > -1e-6:
        return 0.0, 0.0
    r = tile[1]
    lam = -bq / bl
    scale = r / width
    x = (rq + lam * rl) * scale + 0.5 * r - 0.5
    y = 0.5 * r - 0.5 - (uq + lam * ul) * scale
    if x < -0.5 or y < -0.5 or x > r - 0.5 or y > r - 0.5:
        return 0.0, 0.0
    if nearest:
        bits, lut = tex
        off, _, x0, y0, w, h = tile
        col, row = min(int(x + 0.5), r - 1) - x0, min(int(y + 0.5), r - 1) - y0
        if col < 0 or row < 0 or col >= w or row >= h:
            return 0.0, 0.0         # outside the stored rectangle: an empty texel
        b = off + (row * w + col) * NC + 3
        return lut[bits[b]], lut[bits[b + 1]]
    return fetch_az(tex, tile, x, y)


@numba.njit(**NJIT_INLINE)
def view_sample(tex, tile, basis, width, qx, qy, qz, lx, ly, lz, z0, iterations):
    """One baked view's sample along the local ray q + lam * l (q relative to
    the tree's centre): (lam, cr, cg, cb, a, sr, sg, sb), starting where the ray is at
    depth z0 behind the plane (the four views' estimate) and moved `iterations`
    times to the depth the tile holds there. basis rows: back, right, up."""
    bq, bl, rq, rl, uq, ul = _project(basis, qx, qy, qz, lx, ly, lz)
    if bl > -1e-6:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0      # the ray does not travel into this view's tile
    # depth behind the plane at lam: -(bq + lam * bl) = Z  =>  lam = -(bq + Z) / bl
    r = tile[1]
    lam = -(bq + z0) / bl
    scale = r / width
    x = (rq + lam * rl) * scale + 0.5 * r - 0.5
    y = 0.5 * r - 0.5 - (uq + lam * ul) * scale
    for _ in range(iterations):
        if x < -0.5 or y < -0.5 or x > r - 0.5 or y > r - 0.5:
            return lam, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        a, z = fetch_az(tex, tile, x, y)
        if a <= 1e-6:
            break              # nothing of the tree here: no depth to move to
        lam = -(bq + z) / bl
        x = (rq + lam * rl) * scale + 0.5 * r - 0.5
        y = 0.5 * r - 0.5 - (uq + lam * ul) * scale
    if x < -0.5 or y < -0.5 or x > r - 0.5 or y > r - 0.5:
        return lam, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    cr, cg, cb, a, z, sr, sg, sb = fetch(tex, tile, x, y)
    return lam, cr, cg, cb, a, sr, sg, sb


@numba.njit(**NJIT_INLINE)
def _view_level(s, level, slot_res):
    """Slot s's mip level `level`, or its coarsest level when its chain is
    shorter; 0 for no slot."""
    if s < 0:
        return 0
    lev = min(level, slot_res.shape[1] - 1)
    while slot_res[s, lev] <= 0:
        lev -= 1
    return lev


@numba.njit(**NJIT_INLINE)
def _tile(s, lev, slots):
    """The tile descriptor (_footprint) of slot s at level lev; slots:
    (slot_off, slot_res, slot_rect) of the packed tiles."""
    slot_off, slot_res, slot_rect = slots
    if s < 0:
        return 0, 0, 0, 0, 0, 0
    rect = slot_rect[s, lev]
    return slot_off[s, lev], slot_res[s, lev], rect[0], rect[1], rect[2], rect[3]


@numba.njit(**NJIT_INLINE)
def choose_views(vx, vy, vz, p, proto_grid, node_off, node_slot, weights):
    """The four baked views around unit direction v (tree frame, towards the
    viewer) of prototype p: (s0, s1, s2, s3, w0, w1, w2, w3, clamped), tile
    slots (-1 where the weight is 0 or the cell was not baked) and bilinear
    weights; clamped when v's elevation is beyond the baked rows or a view
    with weight was not baked (missing: the latter alone)."""
    g = proto_grid[p]
    n_az, n_el = int(g[2]), int(g[3])
    i0, j0, i1, j1, w0, w1, w2, w3, clamped = view_nodes(vx, vy, vz, g[0], g[1], n_az, n_el, g[4], g[5], weights,
                                                         g[6] > 0.0)
    base = node_off[p]
    s0 = node_slot[base + i0 * n_el + j0] if w0 > 0.0 else -1
    s1 = node_slot[base + i0 * n_el + j1] if w1 > 0.0 else -1
    s2 = node_slot[base + i1 * n_el + j0] if w2 > 0.0 else -1
    s3 = node_slot[base + i1 * n_el + j1] if w3 > 0.0 else -1
    missing = (w0 > 0.0 and s0 < 0) or (w1 > 0.0 and s1 < 0) or (w2 > 0.0 and s2 < 0) or (w3 > 0.0 and s3 < 0)
    return s0, s1, s2, s3, w0, w1, w2, w3, clamped or missing, missing


@numba.njit(**NJIT)
def instance_views(eye, inst_proto, inst_w2l, inst_level, proto_grid, proto_centre, node_off, node_slot,
                   slot_res, weights, views, clamped_out):
    """Each instance's four views from the direction of its centre to the eye
    (one set per tree, as the paper's view texture has), for the frame:
    views (N, 16) float64: slots, mip levels, texels across (as floats) and
    weights, four of each. clamped_out[inst] = 1 where a view fell
    outside what was baked. Perspective cameras only (an orthographic one has
    no eye: its rays choose their own views)."""
    for q in range(inst_proto.shape[0]):
        m = inst_w2l[q]
        p = inst_proto[q]
        qx = m[0, 0] * eye[0] + m[0, 1] * eye[1] + m[0, 2] * eye[2] + m[0, 3] - proto_centre[p, 0]
        qy = m[1, 0] * eye[0] + m[1, 1] * eye[1] + m[1, 2] * eye[2] + m[1, 3] - proto_centre[p, 1]
        qz = m[2, 0] * eye[0] + m[2, 1] * eye[1] + m[2, 2] * eye[2] + m[2, 3] - proto_centre[p, 2]
        inv = 1.0 / max(math.sqrt(qx * qx + qy * qy + qz * qz), 1e-300)
        s0, s1, s2, s3, w0, w1, w2, w3, clamped, _ = choose_views(qx * inv, qy * inv, qz * inv, p, proto_grid,
                                                                  node_off, node_slot, weights)
        if clamped:
            clamped_out[q] = 1
        k = 0
        for s, w in ((s0, w0), (s1, w1), (s2, w2), (s3, w3)):
            lev = _view_level(s, inst_level[q], slot_res)
            views[q, k], views[q, 4 + k], views[q, 8 + k] = s, lev, slot_res[s, lev] if s >= 0 else 0
            views[q, 12 + k] = w
            k += 1


@numba.njit(**NJIT_INLINE)
def _plane_part(tex, s, tile, w, slot_basis, width, qx, qy, qz, lx, ly, lz, nearest):
    """One view's share of step 1: (w a z, w a) where the ray crosses its plane."""
    if s < 0:
        return 0.0, 0.0
    pa, pz = plane_sample(tex, tile, slot_basis[s], width, qx, qy, qz, lx, ly, lz, nearest)
    return w * pa * pz, w * pa


@numba.njit(**NJIT_INLINE)
def _view_part(tex, s, tile, w, slot_basis, width, qx, qy, qz, lx, ly, lz, z0, iterations):
    """One view's share of step 2: (w, w cr, w cg, w cb, w a, w a lam, w dr, w dg, w db), d the dome's share."""
    if s < 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    lam, sr, sg, sb, sa, dr, dg, db = view_sample(tex, tile, slot_basis[s], width, qx, qy, qz, lx, ly, lz, z0,
                                                  iterations)
    return w, w * sr, w * sg, w * sb, w * sa, w * sa * lam, w * dr, w * dg, w * db


@numba.njit(**NJIT_INLINE)
def _pick(k, s0, s1, s2, s3, t0, t1, t2, t3, w0, w1, w2, w3):
    """View k's (slot, tile, weight) of the four."""
    if k == 0:
        return s0, t0, w0
    if k == 1:
        return s1, t1, w1
    if k == 2:
        return s2, t2, w2
    return s3, t3, w3


@numba.njit(**NJIT_INLINE)
def tree_layer(ox, oy, oz, dx, dy, dz, inst, p, level, inst_w2l, proto_centre, proto_window, proto_grid, node_off,
               node_slot, slot_basis, slots, tex, iterations, weights, plane_nearest,
               per_ray, views):
    """The blended layer of instance inst (prototype p) on the world ray:
    (t, cr, cg, cb, a, clamped, dr, dg, db); a = 0 when the ray meets nothing
    of it; d: the part of the colour its dome light makes.
    per_ray: the four views and weights from the ray's own direction (where
    the bake has them; else the tree's); else the instance's views for the
    frame (instance_views: one set per tree, as the paper's view texture
    has), each view still sampled along the ray with its parallax correction."""
    m = inst_w2l[inst]
    lx = m[0, 0] * dx + m[0, 1] * dy + m[0, 2] * dz
    ly = m[1, 0] * dx + m[1, 1] * dy + m[1, 2] * dz
    lz = m[2, 0] * dx + m[2, 1] * dy + m[2, 2] * dz
    qx = m[0, 0] * ox + m[0, 1] * oy + m[0, 2] * oz + m[0, 3] - proto_centre[p, 0]
    qy = m[1, 0] * ox + m[1, 1] * oy + m[1, 2] * oz + m[1, 3] - proto_centre[p, 1]
    qz = m[2, 0] * ox + m[2, 1] * oy + m[2, 2] * oz + m[2, 3] - proto_centre[p, 2]
    clamped = False
    if per_ray:
        inv = 1.0 / math.sqrt(lx * lx + ly * ly + lz * lz)
        s0, s1, s2, s3, w0, w1, w2, w3, clamped, missing = choose_views(-lx * inv, -ly * inv, -lz * inv, p,
                                                                        proto_grid, node_off, node_slot, weights)
        if missing:
            # a ray's own direction beyond what was baked (the bake follows
            # the trees' directions from the camera): this tree's direction instead
            inv = 1.0 / max(math.sqrt(qx * qx + qy * qy + qz * qz), 1e-300)
            s0, s1, s2, s3, w0, w1, w2, w3, clamped, _ = choose_views(qx * inv, qy * inv, qz * inv, p,
                                                                      proto_grid, node_off, node_slot, weights)
        slot_res = slots[1]
        k0, k1 = _view_level(s0, level, slot_res), _view_level(s1, level, slot_res)
        k2, k3 = _view_level(s2, level, slot_res), _view_level(s3, level, slot_res)
    else:
        v = views[inst]
        s0, s1, s2, s3 = int(v[0]), int(v[1]), int(v[2]), int(v[3])
        k0, k1, k2, k3 = int(v[4]), int(v[5]), int(v[6]), int(v[7])
        w0, w1, w2, w3 = v[12], v[13], v[14], v[15]
    t0, t1, t2, t3 = _tile(s0, k0, slots), _tile(s1, k1, slots), _tile(s2, k2, slots), _tile(s3, k3, slots)
    width = proto_window[p]
    # The four views go through a loop, not four inlined copies: unrolled, numba's parfor
    # passes on render_blended's body took 2.3x the compile (251 against 108 s, when the
    # body was still inside the prange loop, before _blend_tile); the loop ran 5% slower
    # (0.538 against 0.510 s, frame 1 of the forest at 1280x720 on one thread). Its sums
    # keep the unrolled order (view 0 + ((1 + 2) + 3)): the same pixels.
    # 1. where the ray crosses each view's centre plane: is the tree there, and
    #    at what depth (opacity-weighted over the views: the start of step 2)
    za, aa, ra, rb = 0.0, 0.0, 0.0, 0.0
    for k in range(4):
        s, t, w = _pick(k, s0, s1, s2, s3, t0, t1, t2, t3, w0, w1, w2, w3)
        pa, pb = _plane_part(tex, s, t, w, slot_basis, width, qx, qy, qz, lx, ly, lz, plane_nearest)
        if k == 0:
            za, aa = pa, pb
        else:
            ra += pa
            rb += pb
    za += ra
    aa += rb
    if aa <= 1e-6:
        return 0.0, 0.0, 0.0, 0.0, 0.0, clamped, 0.0, 0.0, 0.0     # no view sees the tree on its plane crossings
    z0 = za / aa
    # 2. each view from that depth, corrected by its own depth, then read
    wsum, cr, cg, cb, a, t_acc, dr, dg, db = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    e0, e1, e2, e3, e4, e5, e6, e7, e8 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for k in range(4):
        s, t, w = _pick(k, s0, s1, s2, s3, t0, t1, t2, t3, w0, w1, w2, w3)
        p0, p1, p2, p3, p4, p5, p6, p7, p8 = _view_part(tex, s, t, w, slot_basis, width, qx, qy, qz, lx, ly, lz, z0,
                                                        iterations)
        if k == 0:
            wsum, cr, cg, cb, a, t_acc, dr, dg, db = p0, p1, p2, p3, p4, p5, p6, p7, p8
        else:
            e0 += p0
            e1 += p1
            e2 += p2
            e3 += p3
            e4 += p4
            e5 += p5
            e6 += p6
            e7 += p7
            e8 += p8
    wsum += e0
    cr += e1
    cg += e2
    cb += e3
    a += e4
    t_acc += e5
    dr += e6
    dg += e7
    db += e8
    if wsum <= 0.0 or a <= 1e-6:
        return 0.0, 0.0, 0.0, 0.0, 0.0, clamped, 0.0, 0.0, 0.0
    return t_acc / a, cr / wsum, cg / wsum, cb / wsum, min(a / wsum, 1.0), clamped, dr / wsum, dg / wsum, db / wsum

@numba.njit(**NJIT_INLINE)
def cover_at(cover, inst, bx, m, px, py, pz):
    """Trilinear read of instance inst's cover grid (nz, ny, nx nodes spanning
    its prototype's box bx, lo xyz then hi xyz, the ends on the faces) at
    world point p; m: its world-to-local 3x4. Clamped to the box."""
    g = cover[inst]
    nz, ny, nx = g.shape[0], g.shape[1], g.shape[2]
    lx = m[0, 0] * px + m[0, 1] * py + m[0, 2] * pz + m[0, 3]
    ly = m[1, 0] * px + m[1, 1] * py + m[1, 2] * pz + m[1, 3]
    lz = m[2, 0] * px + m[2, 1] * py + m[2, 2] * pz + m[2, 3]
    u = min(max((lx - bx[0]) / max(bx[3] - bx[0], 1e-30), 0.0), 1.0) * (nx - 1)
    v = min(max((ly - bx[1]) / max(bx[4] - bx[1], 1e-30), 0.0), 1.0) * (ny - 1)
    w = min(max((lz - bx[2]) / max(bx[5] - bx[2], 1e-30), 0.0), 1.0) * (nz - 1)
    i, j, k = min(int(u), max(nx - 2, 0)), min(int(v), max(ny - 2, 0)), min(int(w), max(nz - 2, 0))
    fu, fv, fw = u - i, v - j, w - k
    i1, j1, k1 = min(i + 1, nx - 1), min(j + 1, ny - 1), min(k + 1, nz - 1)
    c00 = g[k, j, i] * (1 - fu) + g[k, j, i1] * fu
    c01 = g[k, j1, i] * (1 - fu) + g[k, j1, i1] * fu
    c10 = g[k1, j, i] * (1 - fu) + g[k1, j, i1] * fu
    c11 = g[k1, j1, i] * (1 - fu) + g[k1, j1, i1] * fu
    return (c00 * (1 - fv) + c01 * fv) * (1 - fw) + (c10 * (1 - fv) + c11 * fv) * fw


@numba.njit(**NJIT)
def bin_spheres(cam_to_world, ortho, focal, h_ap, v_ap, h_off, v_off, width, height, centre, radius, drawn):
    """Screen tiles (TILE x TILE pixels) each drawn sphere can cover: (tile_off
    (tiles + 1,), items), a tile's instances items[tile_off[t]:tile_off[t + 1]]
    nearest first (by the depth of the sphere's near side). Conservative: the
    image of the sphere's camera-space box (the convex hull of its corners'
    images); a sphere reaching behind the camera covers every tile."""
    ntx = (width + TILE - 1) // TILE
    nty = (height + TILE - 1) // TILE
    n = centre.shape[0]
    # world to camera: the inverse of a rigid (rotation + translation) camera transform
    rect = np.empty((n, 4), np.int64)
    key = np.empty(n)
    for q in range(n):
        rect[q, 0], rect[q, 1], rect[q, 2], rect[q, 3] = 1, 0, 1, 0
        key[q] = np.inf
        if not drawn[q]:
            continue
        px = centre[q, 0] - cam_to_world[0, 3]
        py = centre[q, 1] - cam_to_world[1, 3]
        pz = centre[q, 2] - cam_to_world[2, 3]
        cx = px * cam_to_world[0, 0] + py * cam_to_world[1, 0] + pz * cam_to_world[2, 0]
        cy = px * cam_to_world[0, 1] + py * cam_to_world[1, 1] + pz * cam_to_world[2, 1]
        cz = px * cam_to_world[0, 2] + py * cam_to_world[1, 2] + pz * cam_to_world[2, 2]
        r = radius[q]
        depth = -cz
        key[q] = depth - r
        if ortho:
            x0, x1, y0, y1 = cx - r, cx + r, cy - r, cy + r
        elif depth - r <= 1e-9:
            x0, x1, y0, y1 = -np.inf, np.inf, -np.inf, np.inf
        else:
            x0, x1, y0, y1 = np.inf, -np.inf, np.inf, -np.inf
            for sx in (-1.0, 1.0):
                for sd in (-1.0, 1.0):
                    d = depth + sd * r
                    x = (cx + sx * r) * focal / d
                    y = (cy + sx * r) * focal / d
                    x0, x1, y0, y1 = min(x0, x), max(x1, x), min(y0, y), max(y1, y)
        # image plane -> pixel: col = u W - 0.5 with fx = (2u - 1) h_ap / 2 + h_off (camera_ray); rows go down
        c0 = ((x0 - h_off) / (0.5 * h_ap) + 1.0) * 0.5 * width - 0.5
        c1 = ((x1 - h_off) / (0.5 * h_ap) + 1.0) * 0.5 * width - 0.5
        r0 = (1.0 - (y1 - v_off) / (0.5 * v_ap)) * 0.5 * height - 0.5
        r1 = (1.0 - (y0 - v_off) / (0.5 * v_ap)) * 0.5 * height - 0.5
        if c1 < -1.0 or r1 < -1.0 or c0 > width or r0 > height:
            continue
        rect[q, 0] = max(0, int(math.floor(max(c0, -1.0))) // TILE)
        rect[q, 1] = min(ntx - 1, int(math.ceil(min(c1, width + 1.0))) // TILE)
        rect[q, 2] = max(0, int(math.floor(max(r0, -1.0))) // TILE)
        rect[q, 3] = min(nty - 1, int(math.ceil(min(r1, height + 1.0))) // TILE)
    counts = np.zeros(ntx * nty + 1, np.int64)
    for q in range(n):
        for ty in range(rect[q, 2], rect[q, 3] + 1):
            for tx in range(rect[q, 0], rect[q, 1] + 1):
                counts[ty * ntx + tx + 1] += 1
    tile_off = np.cumsum(counts)
    items = np.empty(tile_off[-1], np.int64)
    fill = tile_off[:-1].copy()
    for q in np.argsort(key):
        for ty in range(rect[q, 2], rect[q, 3] + 1):
            for tx in range(rect[q, 0], rect[q, 1] + 1):
                t = ty * ntx + tx
                items[fill[t]] = q
                fill[t] += 1
    return tile_off, items


@numba.njit(**NJIT_INLINE)
def _blend_ray(scene, r, row, col, sub, ox, oy, oz, dx, dy, dz, cos_f, t_near, t_surf, tri):
    """The trees along one camera ray of render_blended (which see), in front of
    the surface at t_surf: trace.trace_tile's per-ray function."""
    first, last, instances, tile_items, prototypes, slots, tex, options, sun_map, texel_light, film, clamped_out, \
        layers, scratch = scene
    inst_proto, inst_w2l, inst_centre, inst_radius, inst_level, inst_per_ray, inst_views, inst_cover = instances
    proto_box, proto_grid, proto_centre, proto_window, node_slot, node_off, slot_basis = prototypes
    iterations, weights, plane_nearest = options
    # the local lights on the texels (camera.Lights), and the camera's kind and width
    g_shadow, l_trees, l_scale, l_base, ortho, width = texel_light
    deep_cap, deep_s, deep_n = film.deep_cap, film.deep_s, film.deep_n
    lay_off, lay_s = layers
    lay_on = lay_off.shape[0] > 0
    h_t0, order, pend = scratch
    nh = 0
    for h in range(first, last):     # the spheres the ray really meets, by entry
        q = tile_items[h]
        cx, cy, cz = inst_centre[q, 0] - ox, inst_centre[q, 1] - oy, inst_centre[q, 2] - oz
        b = cx * dx + cy * dy + cz * dz
        disc = b * b - (cx * cx + cy * cy + cz * cz) + inst_radius[q] * inst_radius[q]
        if disc <= 0.0:
            continue
        sq = math.sqrt(disc)
        t0, t1 = max(b - sq, t_near), min(b + sq, t_surf)
        if t0 > t1:
            continue
        # the density's support box in the prototype's frame (t is the
        # same on the local ray: the map is affine): tighter than the sphere
        m = inst_w2l[q]
        bx = proto_box[inst_proto[q]]
        for a in range(3):
            la = m[a, 0] * dx + m[a, 1] * dy + m[a, 2] * dz
            oa = m[a, 0] * ox + m[a, 1] * oy + m[a, 2] * oz + m[a, 3]
            if abs(la) < 1e-300:
                if oa < bx[a] or oa > bx[a + 3]:
                    t0 = np.inf
            else:
                ta, tb = (bx[a] - oa) / la, (bx[a + 3] - oa) / la
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
        if t0 > t1:
            continue
        h_t0[nh] = t0
        order[nh] = q
        j = nh
        while j > 0 and h_t0[j - 1] > h_t0[j]:
            h_t0[j - 1], h_t0[j] = h_t0[j], h_t0[j - 1]
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1
        nh += 1
    T = 1.0
    cr, cg, cb, za, zw = 0.0, 0.0, 0.0, 0.0, 0.0
    npend = 0
    if lay_on:      # the other pass's samples, sorted already, in front of the surface
        pq = row * width + col
        for j in range(lay_off[pq], lay_off[pq + 1]):
            t_a, t_b = lay_s[j, 4] / cos_f, lay_s[j, 5] / cos_f
            if lay_s[j, 3] <= 0.0 or t_a >= t_surf or t_b < t_near:
                continue
            pend[npend, 0], pend[npend, 1], pend[npend, 2] = t_a, lay_s[j, 0], lay_s[j, 1]
            pend[npend, 3], pend[npend, 4], pend[npend, 5] = lay_s[j, 2], lay_s[j, 3], -1.0
            pend[npend, 6], pend[npend, 7], pend[npend, 8], pend[npend, 9] = t_b, 0.0, 0.0, 0.0
            npend += 1
    for h in range(nh + 1):
        if h < nh:
            q = order[h]
            t, lr, lg, lb, la, clamped, sr, sg, sb = tree_layer(ox, oy, oz, dx, dy, dz, q, inst_proto[q], inst_level[q],
                                                    inst_w2l, proto_centre, proto_window, proto_grid,
                                                    node_off, node_slot, slot_basis, slots,
                                                    tex, iterations, weights, plane_nearest,
                                                    ortho or inst_per_ray[q] != 0,
                                                    inst_views)
            if clamped:
                clamped_out[q] = 1
            if la > 1e-6 and t_near <= t < t_surf:
                j = npend       # pending layers stay sorted by depth
                while j > 0 and pend[j - 1, 0] > t:
                    pend[j] = pend[j - 1]
                    j -= 1
                pend[j, 0], pend[j, 1], pend[j, 2], pend[j, 3], pend[j, 4] = t, lr, lg, lb, la
                pend[j, 5], pend[j, 6], pend[j, 7], pend[j, 8], pend[j, 9] = q, t, sr, sg, sb
                npend += 1
            nxt = h_t0[h + 1] if h + 1 < nh else np.inf
        else:
            nxt = np.inf
        # layers in front of every tree still to come are final
        done = 0
        while done < npend and pend[done, 0] <= nxt and T >= 1e-5:
            lr, lg, lb = pend[done, 1], pend[done, 2], pend[done, 3]
            if pend[done, 5] >= 0.0:
                # the sun's part under the other trees' cards, the dome's under their cover
                q = int(pend[done, 5])
                px, py, pz = ox + pend[done, 0] * dx, oy + pend[done, 0] * dy, oz + pend[done, 0] * dz
                ts = lookup_map(px, py, pz, q, sun_map)
                ks = cover_at(inst_cover, q, proto_box[inst_proto[q]], inst_w2l[q], px, py, pz) - ts
                er, eg, eb = 0.0, 0.0, 0.0
                if l_base > 0:
                    # the local lights: the texel's dome share (base 1) or sun part (2)
                    # scaled by their light here (scene/local_lights.ImpostorLights)
                    er, eg, eb = local_light(px, py, pz, 0.0, 0.0, 0.0, False, l_trees, g_shadow)
                    if l_base == 1:
                        er, eg, eb = er * pend[done, 7], eg * pend[done, 8], eb * pend[done, 9]
                    else:
                        er, eg, eb = (er * (lr - pend[done, 7]), eg * (lg - pend[done, 8]),
                                      eb * (lb - pend[done, 9]))
                    er, eg, eb = er * l_scale[0], eg * l_scale[1], eb * l_scale[2]
                lr = ts * lr + ks * pend[done, 7] + er
                lg = ts * lg + ks * pend[done, 8] + eg
                lb = ts * lb + ks * pend[done, 9] + eb
            cr += T * lr
            cg += T * lg
            cb += T * lb
            if deep_cap > 0:
                deep_add(deep_s, deep_n, r, col, deep_cap, pend[done, 0] * cos_f, pend[done, 6] * cos_f,
                         lr, lg, lb, pend[done, 4])
            za += T * pend[done, 4] * 0.5 * (pend[done, 0] + pend[done, 6]) * cos_f
            zw += T * pend[done, 4]
            T *= 1.0 - pend[done, 4]
            done += 1
        if done:
            for j in range(done, npend):
                pend[j - done] = pend[j]
            npend -= done
        if T < 1e-5:
            break
    return T, cr, cg, cb, za, zw, 0.0, 0.0, 0.0, tri, 0, False


@numba.njit(**NJIT_TILE)
def _blend_tile(tile, lay_cap, camera, instances, bins, prototypes, slots, tex, options, ground, sun_map, sky_map,
                lights, film, clamped_out, layers):
    """Screen tile `tile` of render_blended (its loop body, a function of its
    own: kernels/__init__ NJIT_TILE); lay_cap: the most layers a pixel has."""
    camera, instances, bins, prototypes, slots, tex = (borrow(camera), borrow(instances), borrow(bins),
                                                       borrow(prototypes), borrow(slots), borrow(tex))
    ground, sun_map, sky_map, lights, film, clamped_out, layers = (borrow(ground), borrow(sun_map), borrow(sky_map),
                                                                   borrow(lights), borrow(film), borrow(clamped_out),
                                                                   borrow(layers))
    tile_off, tile_items = bins
    first, last = tile_off[tile], tile_off[tile + 1]
    cap = max(1, last - first)
    # t, r, g, b, a, instance (-1: a layer, lit), t at the back, the dome's share of r, g, b
    own = (np.empty(cap), np.empty(cap, np.int64), np.empty((cap + lay_cap, 10)))
    texel_light = (ground.shadow_tris, lights.local_trees, lights.local_scale, lights.local_base, camera.ortho,
                   camera.width)
    trace_tile(tile, camera, 0, 1, HIDDEN_T, _blend_ray,
               (first, last, instances, tile_items, prototypes, slots, tex, options, sun_map, texel_light, film,
                clamped_out, layers, borrow(own)),
               ground_light, (sun_map, sky_map, lights.local_ground, ground.shadow_tris), ground, lights, film,
               np.empty((0, 0, 3)))     # no dome share of the colour kept
    keep(own)          # the scratch arrays, read borrowed once a ray, held to here


@numba.njit(**NJIT_PARALLEL)
def render_blended(camera, instances, bins, prototypes, slots, tex, options, ground, sun_map, sky_map, lights, film,
                   clamped_out, layers):
    """Render the trees by per-pixel view blending over the ground (impostor.Ground)
    and sky into the film's rgb (H, W, 3), alpha, depth (camera depth, +inf where
    nothing is hit). camera: camera.Camera; instances: Instances; bins: the
    frame's instances per screen tile (tile_off, tile_items: bin_spheres);
    prototypes: Prototypes; slots, tex: the packed view tiles ((slot_off,
    slot_res, slot_rect), (texels, half-float table)); options: BlendOptions;
    sun_map, sky_map: as render_impostors takes them; lights: camera.Lights.

    Instances (world units): bounding sphere centre and radius, world-to-local
    3x4, mip level (0 = the baked resolution); tile_off / tile_items: the
    frame's instances per screen tile (bin_spheres). inst_per_ray[inst]: the
    views from each ray's direction, else inst_views[inst] (instance_views).
    proto_box: each prototype's density support box, local (lo, hi).
    shadow_tris: the meshes that can shadow a surface (none when all meshes
    lie in one plane). Candidates are met with their sphere, then their box,
    taken by box entry, and
    layers are composited as soon as no later tree can come in front of them,
    so rays stop at the first opaque trees. clamped_out[inst] is set to 1
    when a view of it fell outside what was baked.

    layers: what another pass drew into the same pixels, composited with the
    trees by depth (the auto method's volume-rendered trees): (offsets (H W + 1)
    int64, samples (N, 6) float32: premultiplied r g b, alpha, camera depth of
    the front and the back, front to back per pixel in row order, lit already:
    no card shadows on them). Empty offsets: none.
    """
    lay_off = layers[0]
    lay_cap = 0                     # the most layers a pixel has (0: no layers)
    for q in range(lay_off.shape[0] - 1):
        lay_cap = max(lay_cap, lay_off[q + 1] - lay_off[q])
    for tile in prange(tile_count(camera.height, camera.width)):
        # int64 arguments: a literal 0 or the loop's index type would compile the tile twice
        _blend_tile(np.int64(tile), np.int64(lay_cap), camera, instances, bins, prototypes, slots, tex, options, ground,
                    sun_map, sky_map, lights, film, clamped_out, layers)
