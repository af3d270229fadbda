"""The appearance catalogue: what each generated object looks like, drawn per object.

The generator (services/sim/generator.py, apartment.py) calls :func:`appearance` for every
object it places and writes the result into the scenario's ``[[objects]]`` (``variant``,
``rgb``, ``rgb2``, ``scale``, ``alpha``, ``pattern``, ``intensity``, ``lying``); the world
builder (services/sim/world.py) renders those fields. Nothing here is read by an agent: the
detector must find a green lying bottle or a terracotta bowl from pixels alone.

Entries (documented in scenarios/README.md):

* bottles: green, brown, clear (translucent), blue glass; 0.8-1.4x the classic size;
  standing or lying;
* plates (0.8-1.25x) and bowls in white, cream, sky blue, sage, terracotta or navy, plain
  or with a rim or centre of a second colour;
* fires: embers (low glow), a small flame, a larger blaze;
* clutter, never a hazard: a shoe, a bag, a cushion of any colour;
* hard negatives for fire (red/orange, static): a red-orange patterned rug, an orange or
  red lampshade lit from inside (a floor lamp), a red sweater on the floor, a flame poster
  on a wall.

Textures of the hard negatives are procedural numpy images built here (deterministic).
"""

from __future__ import annotations

from typing import Any

import numpy as np

Rgb = tuple[float, float, float]

BOTTLE_GLASS: dict[str, tuple[Rgb, float]] = {  # colour, alpha
    "green": ((0.12, 0.45, 0.15), 1.0),
    "brown": ((0.42, 0.22, 0.07), 1.0),
    "clear": ((0.80, 0.88, 0.90), 0.45),
    "blue": ((0.10, 0.30, 0.90), 1.0),
}
PLATE_COLOURS: dict[str, Rgb] = {
    "white": (0.96, 0.96, 0.94),
    "cream": (0.93, 0.88, 0.74),
    "sky": (0.62, 0.78, 0.92),
    "sage": (0.62, 0.74, 0.58),
    "terracotta": (0.78, 0.42, 0.28),
    "navy": (0.16, 0.22, 0.45),
}
PLATE_PATTERNS = ("plain", "rim", "centre")
FIRES: dict[str, tuple[float, float]] = {  # variant: (scale of the 0.4 m base, intensity)
    "embers": (0.8, 0.35),
    "small": (0.8, 0.8),
    "blaze": (1.4, 1.6),
}
LAMPSHADE_COLOURS: dict[str, Rgb] = {"orange": (0.95, 0.5, 0.12), "red": (0.85, 0.15, 0.1)}
CLUTTER_KINDS = ("shoe", "bag", "cushion")
HARD_NEGATIVES = ("rug", "lampshade", "sweater", "poster")


def _r(x: float) -> float:
    return round(float(x), 3)


def _rgb(c) -> Rgb:
    return (_r(c[0]), _r(c[1]), _r(c[2]))


def any_colour(rng: np.random.Generator) -> Rgb:
    """A random saturated-or-not colour (clutter: anything a home holds, red included)."""
    hsv = (rng.uniform(0, 1), rng.uniform(0.1, 0.9), rng.uniform(0.25, 0.9))
    h, s, v = hsv
    k = np.array([5.0, 3.0, 1.0])
    rgb = v - v * s * np.clip(np.minimum((k + h * 6) % 6, 4 - (k + h * 6) % 6), 0, 1)
    return _rgb(rgb)


def appearance(rng: np.random.Generator, kind: str) -> dict[str, Any]:
    """The catalogue fields of one object of ``kind`` (keyword arguments of SceneObject)."""
    if kind == "bottle":
        glass = str(rng.choice(list(BOTTLE_GLASS)))
        rgb, alpha = BOTTLE_GLASS[glass]
        return {
            "variant": glass,
            "rgb": rgb,
            "alpha": alpha,
            "scale": _r(rng.uniform(0.8, 1.4)),
            "lying": bool(rng.random() < 0.35),
        }
    if kind == "plate":
        shape = "bowl" if rng.random() < 0.35 else "plate"
        names = list(PLATE_COLOURS)
        c1 = str(rng.choice(names))
        c2 = str(rng.choice([n for n in names if n != c1]))
        return {
            "variant": shape,
            "rgb": PLATE_COLOURS[c1],
            "rgb2": PLATE_COLOURS[c2],
            "pattern": str(rng.choice(PLATE_PATTERNS)),
            "scale": _r(rng.uniform(0.8, 1.25)) if shape == "plate" else 1.0,
        }
    if kind == "fire":
        variant = str(rng.choice(list(FIRES)))
        scale, intensity = FIRES[variant]
        return {"variant": variant, "scale": scale, "intensity": intensity}
    if kind in ("shoe", "bag", "cushion"):
        return {"variant": kind, "rgb": any_colour(rng), "scale": _r(rng.uniform(0.85, 1.2))}
    if kind == "lampshade":
        c = str(rng.choice(list(LAMPSHADE_COLOURS)))
        return {"variant": c, "rgb": LAMPSHADE_COLOURS[c]}
    if kind == "rug":
        return {"variant": "red-orange", "pattern": str(rng.choice(["stripes", "diamonds"]))}
    if kind == "sweater":
        red = (rng.uniform(0.7, 0.9), rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.15))
        return {"variant": "red", "rgb": _rgb(red)}
    if kind == "poster":
        return {"variant": "flames"}
    return {}


# --- textures (RGB uint8) ----------------------------------------------------------------------
def rug_texture(pattern: str, size: int = 128) -> np.ndarray:
    """A red-orange rug: saturated red field, orange and cream bands or diamonds, a fringe of
    texture (a woven pile): as red and orange as a flame, but it never changes."""
    rng = np.random.default_rng(7 if pattern == "stripes" else 8)
    y, x = np.mgrid[0:size, 0:size] / size
    red, orange, cream = (
        np.array([180, 30, 25]),
        np.array([225, 110, 30]),
        np.array([230, 200, 150]),
    )
    img = np.broadcast_to(red, (size, size, 3)).astype(np.float64).copy()
    if pattern == "stripes":
        band = (np.floor(x * 8) % 3).astype(int)
        img[band == 1] = orange
        img[(band == 2) & ((y * 16) % 2 < 1)] = cream
    else:
        d = np.abs((x * 4) % 1 - 0.5) + np.abs((y * 4) % 1 - 0.5)
        img[d < 0.3] = orange
        img[d < 0.12] = cream
    img *= 0.9 + 0.2 * rng.random((size, size, 1))  # pile
    return np.clip(img, 0, 255).astype(np.uint8)


def knit_texture(rgb: Rgb, size: int = 64) -> np.ndarray:
    """A knitted sweater: the colour with a fine rib and soft folds."""
    y, x = np.mgrid[0:size, 0:size]
    rib = 0.92 + 0.08 * np.sin(2 * np.pi * x / 4)
    folds = 0.85 + 0.15 * np.sin(2 * np.pi * (x + 2 * y) / size)
    shade = (rib * folds)[..., None]
    return np.clip(np.array(rgb) * 255 * shade, 0, 255).astype(np.uint8)


def poster_texture(flame_rgba: np.ndarray) -> np.ndarray:
    """A poster of a fire: one flame frame on a dark red-brown background, with a pale
    border (a picture, so it never flickers)."""
    rgb = flame_rgba[:, :, :3].astype(np.float64)
    a = flame_rgba[:, :, 3:4].astype(np.float64) / 255.0
    bg = np.array([60, 20, 10], np.float64)
    img = rgb * a + bg * (1 - a)
    b = max(2, img.shape[0] // 16)
    img[:b], img[-b:], img[:, :b], img[:, -b:] = 235, 235, 235, 235
    return img.astype(np.uint8)
