"""Procedural textures as numpy RGB arrays (uint8, H x W x 3).

Why: plain-colour geoms give a corner detector (FAST) nothing to hold on to, so walls,
floors and furniture carry patterns with strong local contrast (grout lines, mortar, grain,
motifs). Every texture is deterministic: it is seeded by its name, not by the run's seed,
so the home looks the same in every run.
"""

from __future__ import annotations

import zlib

import numpy as np

SIZE = 256  # texture edge in pixels (one texture tile)


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Value noise in [0, 1]: a coarse random grid, bilinearly upsampled (tileable)."""
    grid = rng.random((cells, cells))
    grid = np.concatenate([grid, grid[:1]], axis=0)
    grid = np.concatenate([grid, grid[:, :1]], axis=1)
    t = np.linspace(0, cells, size, endpoint=False)
    i = t.astype(int)
    f = t - i
    f = f * f * (3 - 2 * f)
    a = grid[i][:, i] * (1 - f)[None, :] + grid[i][:, i + 1] * f[None, :]
    b = grid[i + 1][:, i] * (1 - f)[None, :] + grid[i + 1][:, i + 1] * f[None, :]
    return a * (1 - f)[:, None] + b * f[:, None]


def _fbm(
    rng: np.random.Generator, size: int, octaves: tuple[int, ...] = (4, 8, 16, 32)
) -> np.ndarray:
    out = np.zeros((size, size))
    amp, total = 1.0, 0.0
    for c in octaves:
        out += amp * _smooth_noise(rng, size, c)
        total += amp
        amp *= 0.55
    return out / total


def _to_rgb(base: np.ndarray | tuple[int, int, int], shade: np.ndarray) -> np.ndarray:
    """base colour (3,) in 0..255 times a shade field (H, W) around 1."""
    img = np.asarray(base, float)[None, None, :] * shade[:, :, None]
    return np.clip(img, 0, 255).astype(np.uint8)


def wood(name: str = "wood", base=(150, 100, 60), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    y = np.arange(size)[:, None] / size
    warp = _fbm(rng, size, (2, 4, 8))
    rings = np.sin(2 * np.pi * (12 * y + 2.5 * warp))
    planks = (np.arange(size) // (size // 4))[None, :] * np.ones((size, 1))
    plank_shift = rng.random(4)[planks.astype(int)] * 0.25
    shade = 0.8 + 0.18 * rings + 0.3 * (plank_shift - 0.12)
    shade[:, (np.arange(size) % (size // 4)) < 3] = 0.35  # dark joints between planks
    return _to_rgb(base, shade)


def tiles(name: str = "tiles", base=(215, 215, 205), size: int = SIZE, n: int = 4) -> np.ndarray:
    rng = _rng(name)
    cell = size // n
    idx = np.arange(size) // cell
    tone = 0.8 + 0.25 * rng.random((n, n))
    shade = tone[idx[:, None], idx[None, :]] * (0.95 + 0.1 * _fbm(rng, size))
    grout = (np.arange(size) % cell) < 4
    shade[grout, :] = 0.45
    shade[:, grout] = 0.45
    # small dark inserts at the crossings (decorative tiles): corners for FAST
    ins = ((np.arange(size) + 8) % cell) < 18
    shade[np.ix_(ins, ins)] = 0.3
    return _to_rgb(base, shade)


def carpet(name: str = "carpet", base=(120, 60, 70), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    pattern = _fbm(rng, size, (8, 16, 64))
    x = np.arange(size)
    diamonds = (np.abs((x[:, None] % 64) - 32) + np.abs((x[None, :] % 64) - 32)) < 10
    shade = 0.7 + 0.5 * pattern + 0.35 * diamonds
    return _to_rgb(base, shade)


def plaster(name: str = "plaster", base=(225, 220, 200), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    shade = 0.75 + 0.3 * _fbm(rng, size, (4, 16, 64))
    # framed pictures / panels: dark rectangles give the wall strong corners
    for _ in range(8):
        x0, y0 = rng.integers(10, size - 80, 2)
        w, h = rng.integers(30, 70, 2)
        shade[y0 : y0 + h, x0 : x0 + w] = 0.3 + 0.4 * rng.random()
        shade[y0 + 4 : y0 + h - 4, x0 + 4 : x0 + w - 4] *= 1.8
    return _to_rgb(base, shade)


def brick(name: str = "brick", base=(170, 80, 55), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    rows, bw = 8, size // 4
    bh = size // rows
    y = np.arange(size)
    shade = np.empty((size, size))
    tone = 0.75 + 0.35 * rng.random((rows, 5))
    for r in range(rows):
        off = (bw // 2) * (r % 2)
        cols = ((np.arange(size) + off) // bw) % 5
        shade[r * bh : (r + 1) * bh, :] = tone[r, cols][None, :]
        joints = ((np.arange(size) + off) % bw) < 4
        shade[r * bh : (r + 1) * bh, joints] = 1.5  # light mortar
    shade[(y % bh) < 4, :] = 1.5
    shade *= 0.9 + 0.2 * _fbm(rng, size, (16, 64))
    return _to_rgb(base, shade)


def wallpaper(name: str = "wallpaper", base=(200, 190, 150), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    x = np.arange(size)
    stripes = ((x // 16) % 2)[None, :] * np.ones((size, 1))
    shade = 0.85 + 0.1 * stripes
    diamond = (np.abs((x[:, None] % 64) - 32) + np.abs((x[None, :] % 64) - 32)) < 12
    square = (np.abs((x[:, None] % 64) - 0) < 6) & (np.abs((x[None, :] % 64) - 0) < 6)
    square |= (np.abs((x[:, None] % 64) - 63) < 6) & (np.abs((x[None, :] % 64) - 63) < 6)
    shade = np.where(diamond, 0.45, shade)
    shade = np.where(square, 0.3, shade)  # small squares: corners for FAST
    shade *= 0.95 + 0.1 * _fbm(rng, size)
    return _to_rgb(base, shade)


def fabric(
    name: str = "fabric", base=(70, 90, 130), size: int = SIZE, weave: float = 0.25
) -> np.ndarray:
    """A woven cloth: fine warp/weft ridges plus patches (cushions)."""
    rng = _rng(name)
    x = np.arange(size)
    warp = np.sin(2 * np.pi * x / 8)[None, :]
    weft = np.sin(2 * np.pi * x / 8)[:, None]
    shade = 0.85 + weave * 0.5 * (warp * weft) + 0.2 * _fbm(rng, size, (2, 4))
    return _to_rgb(base, shade)


def marble(name: str = "marble", base=(230, 230, 225), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    x = np.arange(size)[None, :] / size
    veins = np.abs(np.sin(2 * np.pi * (3 * x + 4 * _fbm(rng, size, (2, 4, 8, 16)))))
    shade = 0.55 + 0.45 * veins**0.3
    return _to_rgb(base, shade)


def metal(name: str = "metal", base=(170, 175, 180), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    brushed = rng.random((size, 1)) * np.ones((1, size))
    shade = 0.8 + 0.15 * brushed + 0.1 * _fbm(rng, size)
    bolt = np.abs((np.arange(size) % 64) - 32) < 5
    shade[np.ix_(bolt, bolt)] = 0.4  # square bolt heads
    return _to_rgb(base, shade)


def plain(name: str = "plain", base=(200, 200, 200), size: int = SIZE) -> np.ndarray:
    rng = _rng(name)
    return _to_rgb(base, 0.95 + 0.1 * _fbm(rng, size))


SURFACES = {
    "wood": lambda: wood("wood"),
    "oak": lambda: wood("oak", base=(175, 130, 80)),
    "tiles": lambda: tiles("tiles"),
    "carpet": lambda: carpet("carpet"),
    "plaster": lambda: plaster("plaster"),
    "brick": lambda: brick("brick"),
    "wallpaper": lambda: wallpaper("wallpaper"),
    "fabric": lambda: fabric("fabric"),
    "marble": lambda: marble("marble"),
    "metal": lambda: metal("metal"),
    "plain": lambda: plain("plain"),
}


def surface(texture: str) -> np.ndarray:
    """The texture image of a scenario ``Texture`` name."""
    return SURFACES[texture]()


def flame(frame: int, size: int = 128) -> np.ndarray:
    """One flame image, RGBA: yellow-white core at the bottom, orange tongues, red tips, and
    transparent (alpha 0) around the flame. Row 0 is the top of the flame sheet.

    Each ``frame`` index gives different tongues, so switching among frames flickers."""
    rng = np.random.default_rng(1000 + frame)
    y = np.linspace(1.0, 0.0, size)[
        :, None
    ]  # height in the flame: 1 at row 0 (top), 0 at the bottom
    x = np.linspace(-1.0, 1.0, size)[None, :]
    turb = _fbm(rng, size, (4, 8, 16, 32))
    tongues = 0.5 + 0.5 * np.sin(
        2 * np.pi * (3 * x + rng.random()) + 4 * turb
    )  # flickering tongues
    # envelope: wide at the bottom, narrowing upwards, wobbling with noise
    width = 0.95 - 0.8 * y**0.9
    heat = np.clip(1.0 - np.abs(x + 0.35 * (turb - 0.5)) / np.maximum(width, 0.05), 0, 1)
    heat = heat * (1.05 - 0.7 * y) * (0.7 + 0.3 * tongues) + 0.4 * (turb - 0.5) * y
    heat = np.clip(heat, 0, 1)
    r = np.clip(150 + 200 * heat, 0, 255)
    g = np.clip(255 * (heat**1.3) * 1.15, 0, 255)
    b = np.clip(255 * np.clip(heat - 0.75, 0, 1) * 2.5, 0, 255)
    alpha = np.where(heat > 0.12, 255, 0)
    return np.stack([r, g, b, alpha], axis=-1).astype(np.uint8)


def red_cloth(size: int = SIZE) -> np.ndarray:
    """The red box (a cushion): smooth uniform red with a subtle fabric weave, no gradients."""
    x = np.arange(size)
    weave = np.sin(2 * np.pi * x / 6)[None, :] * np.sin(2 * np.pi * x / 6)[:, None]
    shade = 1.0 + 0.04 * weave
    return _to_rgb((190, 25, 30), shade)
