"""Deep shadow maps of shadow cards against the exact walk over the cards."""
import numpy as np

from sylva.kernels import bvh, shadowmap
from sylva.kernels.bvh import STACK
from sylva.kernels.impostor import Quads, Textures, card_transmittance


def _cards(rng, n, sun):
    """n cards facing the sun at random places, heights and sizes, one texture
    of smooth random opacity each (16 x 16), packed as the delegate packs them."""
    sun = sun / np.linalg.norm(sun)
    side = np.cross([0.0, 0.0, 1.0], sun)
    side /= np.linalg.norm(side)
    lift = np.cross(sun, side)
    centre = np.column_stack([rng.uniform(-10, 10, n), rng.uniform(-10, 10, n), rng.uniform(3, 8, n)])
    size = rng.uniform(1.5, 3.0, n)
    right, up = side * size[:, None], lift * size[:, None]
    normal = np.tile(sun, (n, 1))
    yy, xx = np.mgrid[0:16, 0:16]
    textures = [np.clip(0.5 + 0.6 * np.sin(xx / rng.uniform(2, 4)) * np.cos(yy / rng.uniform(2, 4)), 0, 1)
                for _ in range(n)]
    tex = np.concatenate([t.ravel() for t in textures]).astype(np.float32)
    tex_off = np.arange(n, dtype=np.int64) * 256
    w = np.full(n, 16, np.int64)
    rect = np.tile([0.0, 0.0, 1.0, 1.0], (n, 1))
    inst = np.arange(n, dtype=np.int64) % max(1, n // 2)      # two cards per instance
    return (centre, right, up, normal, rect, np.arange(n, dtype=np.int64), inst), (tex, tex_off, w, w, np.ones(n, np.int64))


def _exact(p, skip, sun, cards, tex_args):
    centre, right, up, normal, rect, tex_id, inst = cards
    corners = [centre + a * right + b * up for a in (-1, 1) for b in (-1, 1)]
    lo, hi = np.minimum.reduce(corners) - 1e-4, np.maximum.reduce(corners) + 1e-4
    tree = bvh.build(lo, hi)
    hits, stack = np.empty(64, np.int32), np.empty(STACK, np.int32)
    return card_transmittance(*p, *sun, skip, Quads(centre, right, up, normal, rect, tex_id, inst), Textures(*tex_args),
                              tree, hits, stack)


def test_the_map_matches_the_exact_card_walk():
    rng = np.random.default_rng(3)
    sun = np.array([-0.5, 0.3, 0.8])
    sun /= np.linalg.norm(sun)
    cards, tex_args = _cards(rng, 12, sun)
    texel = 0.5 * float(np.min(2 * np.linalg.norm(cards[1], axis=1) / 16))   # half a card texel
    m = shadowmap.build(sun, *cards, *tex_args, texel)
    pts = np.column_stack([rng.uniform(-14, 14, 3000), rng.uniform(-14, 14, 3000), rng.uniform(0, 9, 3000)])
    skips = rng.integers(-1, 6, len(pts))
    got = np.array([shadowmap.lookup(*p, int(k), *m) for p, k in zip(pts, skips)])
    want = np.array([_exact(p, int(k), sun, cards, tex_args) for p, k in zip(pts, skips)])
    err = np.abs(got - want)
    assert (want < 0.95).sum() > 300                     # many points lie in a shadow
    assert err.mean() < 0.01 and np.quantile(err, 0.9) < 0.02, (err.mean(), np.quantile(err, 0.9))


def test_cards_above_and_own_cards_only():
    """A point shadows from cards nearer the light only; an instance's own cards
    are left out on request; nothing outside the footprint; no cards at all is 1."""
    sun = np.array([0.0, 0.0, 1.0])
    centre = np.array([[0.0, 0.0, 5.0]])
    right, up = np.array([[2.0, 0.0, 0.0]]), np.array([[0.0, 2.0, 0.0]])
    cards = (centre, right, up, np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0, 1.0]]),
             np.zeros(1, np.int64), np.array([7], np.int64))
    tex_args = (np.full(16, 0.75, np.float32), np.zeros(1, np.int64), np.array([4]), np.array([4]), np.ones(1, np.int64))
    m = shadowmap.build(sun, *cards, *tex_args, 0.25)
    assert abs(shadowmap.lookup(0.3, -0.2, 0.0, -1, *m) - 0.25) < 1e-6     # below the card: 1 - 0.75
    assert shadowmap.lookup(0.3, -0.2, 6.0, -1, *m) == 1.0                 # above it
    assert shadowmap.lookup(0.3, -0.2, 0.0, 7, *m) == 1.0                  # its own instance's card
    assert shadowmap.lookup(9.0, 9.0, 0.0, -1, *m) == 1.0                  # beside it
    empty = tuple(a[:0] for a in cards)
    e = shadowmap.build(sun, *empty, *tex_args, 0.25)
    assert shadowmap.lookup(0.0, 0.0, 0.0, -1, *e) == 1.0
