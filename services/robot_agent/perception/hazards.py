"""Hazard detection on one camera image (the reference paper's Algorithm 2).

RGB -> HSV -> colour masks (red/orange, white, blue, yellow) -> contours -> per-blob analysis:

* red/orange blobs: texture analysis decides *fire* or *red_object*. A flame mixes hues
  (red, orange, yellow core) and is rough in brightness at the pixel scale, and it changes
  from frame to frame; a red box or cushion is one hue with smooth shading and is static.
  Four measurements, each a ratio to a reference value (PerceptionConfig.fire_ref_*):
  circular hue std, mean |Laplacian(V)| (roughness), V entropy, and flicker (mean |dV|
  against the previous frame at the blob's motion-compensated position). Their weighted,
  saturated mean is the fire score.
  A red blob is fire only if it also flickers (``fire_min_flicker_v``): a red-orange rug, a lit
  lampshade, a red sweater or a flame poster can score high on texture but never change.
* object blobs of any colour family (white, cool, amber, pale, pastel, earthen masks: broad
  families, not the catalogue's colours) are judged by shape: a plate is a disc on the floor,
  an ellipse in the image: the blob must fill its fitted ellipse and must *not* fill its
  minimum-area rectangle (walls, doors, paper are boxes); otherwise a bottle is an elongated
  rectangle (its min-area rectangle's long axis says standing or lying). Their size on the
  floor is checked where they are located (perception.locate.size_fits).
* yellow blobs: toys (for placement validation; never a hazard by themselves).

Each Detection carries the pixel where the object touches the floor (contact_px), which
:func:`perception.locate.locate` projects onto the floor with the camera pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from .config import HsvRange, PerceptionConfig
from .edges import FloorColours

DetectionKind = Literal["fire", "red_object", "bottle", "plate", "toy"]


@dataclass(frozen=True)
class Detection:
    kind: DetectionKind
    bbox: tuple[int, int, int, int]  # x, y, w, h in pixels
    contact_px: tuple[float, float]  # (u, v): where the object meets the floor
    area_px: float  # contour area
    score: float  # 0..1: fire score for red blobs, shape fit for the others
    shape: str = ""  # "standing" / "lying" (bottles), "ellipse" (plates), "blob"
    ellipse: tuple[tuple[float, float], tuple[float, float], float] | None = None  # cv2.fitEllipse
    texture: dict[str, float] = field(default_factory=dict)  # red blobs: the four measurements
    centre_offset_m: float = 0.0  # contact point -> object centre along the view direction
    contact_height_m: float = 0.0  # the contact pixel lies on the plane z = this (metres)
    rect_px: tuple[float, float] = (0.0, 0.0)  # min-area rectangle (long, short) side, pixels


def _mask(hsv: np.ndarray, r: HsvRange) -> np.ndarray:
    h0, h1, s0, s1, v0, v1 = r
    return cv2.inRange(hsv, (h0, s0, v0), (h1, s1, v1))


def _circular_std_deg(hue: np.ndarray) -> float:
    """Circular standard deviation of OpenCV hues (0..179), in degrees."""
    if hue.size == 0:
        return 0.0
    ang = hue.astype(np.float32) * (np.pi / 90.0)
    c, s = float(np.mean(np.cos(ang))), float(np.mean(np.sin(ang)))
    r = min(1.0, math.hypot(c, s))
    return math.degrees(math.sqrt(max(0.0, -2.0 * math.log(max(r, 1e-9)))))


def _entropy_bits(values: np.ndarray, bins: int = 16) -> float:
    if values.size == 0:
        return 0.0
    hist = np.bincount((values.astype(np.int32) * bins) >> 8, minlength=bins).astype(np.float64)
    p = hist[hist > 0] / values.size
    return float(-(p * np.log2(p)).sum())


@dataclass
class _RedBlob:
    centroid: tuple[float, float]
    bbox: tuple[int, int, int, int]


class HazardDetector:
    """Stateful only for flicker: it remembers the previous frame's V channel and red blobs."""

    def __init__(self, cfg: PerceptionConfig | None = None):
        self.cfg = cfg or PerceptionConfig()
        k = self.cfg.morph_kernel_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        rk = self.cfg.red_close_px
        self._red_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (rk, rk))
        self._prev_v: np.ndarray | None = None
        self._prev_t: float = -math.inf
        self._prev_red: list[_RedBlob] = []
        self._v: np.ndarray = np.zeros((1, 1), np.uint8)  # this frame's V (plate flatness)
        # The floor's colours over the last frames, for floor_boundary(floor=...): kept here
        # because this is the agent's per-camera image state (the detector sees every frame).
        self.floor = FloorColours()

    # -- public ------------------------------------------------------------------------------
    def detect(self, rgb: np.ndarray, t_s: float) -> list[Detection]:
        cfg = self.cfg
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        v = hsv[:, :, 2]
        self._v = v
        max_area = cfg.max_area_frac * rgb.shape[0] * rgb.shape[1]
        prev_ok = self._prev_v is not None and 0.0 < t_s - self._prev_t <= cfg.flicker_max_dt_s
        dets: list[Detection] = []
        red_now: list[_RedBlob] = []

        red = (
            _mask(hsv, cfg.hsv_red_low) | _mask(hsv, cfg.hsv_red_high) | _mask(hsv, cfg.hsv_orange)
        )
        for cnt, area in self._blobs(red, max_area, cfg.fire_min_area_px, self._red_kernel):
            (_, _), (rw, rh), _ = cv2.minAreaRect(cnt)
            if min(rw, rh) < cfg.red_min_width_px and max(rw, rh) > 3 * min(rw, rh):
                continue  # a thin red line (a lit edge, a stripe): neither a flame nor an object
            det, blob = self._red_blob(cnt, area, hsv, v, prev_ok)
            dets.append(det)
            red_now.append(blob)
        # Red blobs with a flame's texture (flickering or not yet): their yellow core is not a
        # toy and their dark embers are not a brown bottle.
        fires = [d.bbox for d in dets if d.score >= cfg.fire_min_score]

        taken: list[tuple[int, int, int, int]] = []
        bands = [
            _mask(hsv, b)
            for b in (
                cfg.hsv_white,
                cfg.hsv_blue,
                cfg.hsv_cool,
                cfg.hsv_amber,
                cfg.hsv_pale,
                cfg.hsv_pastel,
                cfg.hsv_earthen,
            )
        ]
        # One union mask: a plate with a rim or centre of another colour family is one disc
        # only there. (Each band on its own as well found two touching objects of different
        # colours but doubled the detector's cost: benchmarks/perception.py detect p50 7 ->
        # 14 ms.)
        union = bands[0].copy()
        for b in bands[1:]:
            union |= b
        for mask in (union,):
            for cnt, area in self._blobs(mask, max_area, cfg.min_area_px):
                bx, by, bw, bh = cv2.boundingRect(cnt)
                box = (bx, by, bw, bh)
                if any(_overlap(box, t) > 0.5 for t in taken):
                    continue  # the same object through two overlapping bands
                if any(_overlap(box, f) > 0.3 for f in fires):
                    continue  # a fire's embers or core
                # The plate test is strict (a disc fills its ellipse, ~0.95-1.0, and pi/4 of
                # its rectangle; a lying bottle ~0.85 of both): what fails it may be a bottle.
                p = self._plate(cnt, area, rgb.shape)
                d = p if isinstance(p, Detection) else None
                if p is None:
                    d = self._bottle(cnt, area)
                if d is not None:
                    dets.append(d)
                    taken.append(box)
        for cnt, area in self._blobs(_mask(hsv, cfg.hsv_yellow), max_area, cfg.min_area_px):
            x, y, w, h = cv2.boundingRect(cnt)
            if any(_overlap((x, y, w, h), f) > 0.3 for f in fires):
                continue  # a flame's yellow core, not a toy
            dets.append(
                Detection(
                    "toy",
                    (x, y, w, h),
                    (x + w / 2.0, float(y + h)),
                    area,
                    1.0,
                    "blob",
                    centre_offset_m=cfg.centre_offset_other_m,
                )
            )

        self._prev_v, self._prev_t, self._prev_red = v.copy(), t_s, red_now
        return dets

    # -- blobs -------------------------------------------------------------------------------
    def _blobs(self, mask: np.ndarray, max_area: float, min_area: float, close=None):
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel if close is None else close)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for cnt in contours:
            area = cv2.contourArea(cnt)
            if min_area <= area <= max_area:
                yield cnt, float(area)

    def texture_metrics(
        self, cnt: np.ndarray, hsv: np.ndarray, prev_shift: tuple[int, int] | None
    ) -> dict[str, float]:
        """The four fire measurements inside one contour (see the module docstring)."""
        x, y, w, h = cv2.boundingRect(cnt)
        roi = hsv[y : y + h, x : x + w]
        filled = np.zeros((h, w), np.uint8)
        cv2.drawContours(filled, [cnt - np.array([x, y])], -1, 255, thickness=cv2.FILLED)
        inner = cv2.erode(filled, self._kernel, iterations=1)
        if not inner.any():
            inner = filled
        sel = inner > 0
        colourful = sel & (roi[:, :, 1] >= 60)  # hue is meaningless on grey pixels
        v_roi = roi[:, :, 2]
        lap = cv2.Laplacian(v_roi, cv2.CV_16S, ksize=1)
        m = {
            "hue_std_deg": _circular_std_deg(roi[:, :, 0][colourful]),
            "roughness_v": float(np.abs(lap[sel]).mean()),
            "entropy_bits": _entropy_bits(v_roi[sel]),
            "flicker_v": -1.0,  # unknown (no previous frame)
        }
        if prev_shift is not None and self._prev_v is not None:
            m["flicker_v"] = self._aligned_flicker(v_roi, sel, x - prev_shift[0], y - prev_shift[1])
        return m

    def _aligned_flicker(self, v_roi: np.ndarray, sel: np.ndarray, px: int, py: int) -> float:
        """Mean |V_t - V_t-1| of the blob's pixels ``sel`` left after motion compensation
        (-1: its previous position is out of view): the best whole-pixel offset within
        ``flicker_search_px`` of the centroid-matched position (px, py) of the blob's box in
        the previous frame, then a sub-pixel shift and a brightness offset fitted by least
        squares on the previous frame's gradient (one Lucas-Kanade step).

        A static texture (a rug's stripes, a sweater's knit, a poster's flames) seen through a
        shaking camera differs from the previous frame only by its misregistration, which the
        shift explains: what is left is sensor noise. A flame's tongues change in place, so no
        shift explains them (issue #19: temporal change is what look-alikes lack)."""
        assert self._prev_v is not None
        # The previous frame padded by replication: a blob at the image border (a fire close
        # by fills the bottom rows) still has a search window.
        pad = _FLICKER_PAD_PX
        prev = cv2.copyMakeBorder(self._prev_v, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        r = self.cfg.flicker_search_px
        h, w = sel.shape
        # The search window in the padded frame, one more pixel for the gradient.
        y0, x0 = py - r - 1 + pad, px - r - 1 + pad
        if (
            y0 < 0
            or x0 < 0
            or y0 + h + 2 * r + 2 > prev.shape[0]
            or x0 + w + 2 * r + 2 > prev.shape[1]
        ):
            return -1.0
        win = prev[y0 : y0 + h + 2 * r + 2, x0 : x0 + w + 2 * r + 2].astype(np.float32)
        now = v_roi.astype(np.float32)
        mask = sel.astype(np.float32)
        # Sum of squared differences over the blob at every offset, in one call.
        ssd = cv2.matchTemplate(win[1:-1, 1:-1], now, cv2.TM_SQDIFF, mask=mask)
        oy, ox = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
        ys, xs = np.nonzero(sel)
        step = max(1, len(ys) // self.cfg.flicker_max_pixels)  # cost bound on large blobs
        ys, xs = ys[::step], xs[::step]
        qy, qx = ys + oy + 1, xs + ox + 1  # the matched pixels in ``win``
        d = now[ys, xs] - win[qy, qx]
        gx = 0.5 * (win[qy, qx + 1] - win[qy, qx - 1])
        gy = 0.5 * (win[qy + 1, qx] - win[qy - 1, qx])
        a = np.stack([gx, gy, np.ones_like(gx)], axis=1)
        u, *_ = np.linalg.lstsq(a, d, rcond=None)
        if abs(u[0]) > 1.0 or abs(u[1]) > 1.0:
            return float(np.abs(d).mean())  # not a sub-pixel shift: the linear model fails
        return float(np.abs(d - a @ u).mean())

    def fire_score(self, m: dict[str, float]) -> float:
        """Weighted mean of the measurements' ratios to their references, each capped at 1.
        Without a previous frame the flicker weight is spread over the other three."""
        c = self.cfg
        parts = [
            (c.fire_weight_hue, m["hue_std_deg"] / c.fire_ref_hue_std_deg),
            (c.fire_weight_roughness, m["roughness_v"] / c.fire_ref_roughness_v),
            (c.fire_weight_entropy, m["entropy_bits"] / c.fire_ref_entropy_bits),
        ]
        if m["flicker_v"] >= 0.0:
            parts.append((c.fire_weight_flicker, m["flicker_v"] / c.fire_ref_flicker_v))
        wsum = sum(w for w, _ in parts)
        return float(sum(w * min(1.0, r) for w, r in parts) / wsum)

    def _red_blob(self, cnt, area, hsv, v, prev_ok) -> tuple[Detection, _RedBlob]:
        cfg = self.cfg
        x, y, w, h = cv2.boundingRect(cnt)
        mom = cv2.moments(cnt)
        cen = (
            (mom["m10"] / mom["m00"], mom["m01"] / mom["m00"])
            if mom["m00"]
            else (x + w / 2, y + h / 2)
        )
        shift = None
        if prev_ok and self._prev_red:
            best = max(self._prev_red, key=lambda b: _overlap((x, y, w, h), b.bbox))
            if _overlap((x, y, w, h), best.bbox) > 0.3:
                shift = (
                    int(round(cen[0] - best.centroid[0])),
                    int(round(cen[1] - best.centroid[1])),
                )
        m = self.texture_metrics(cnt, hsv, shift)
        score = self.fire_score(m)
        fire = (
            score >= cfg.fire_min_score
            and m["flicker_v"] >= cfg.fire_min_flicker_v
            and m["hue_std_deg"] >= cfg.fire_min_hue_std_deg
        )
        det = Detection(
            "fire" if fire else "red_object",
            (x, y, w, h),
            (x + w / 2.0, float(y + h)),
            area,
            score,
            "blob",
            texture=m,
            centre_offset_m=cfg.centre_offset_fire_m if fire else cfg.centre_offset_other_m,
            contact_height_m=cfg.contact_height_fire_m if fire else 0.0,
        )
        return det, _RedBlob(cen, (x, y, w, h))

    def _plate(self, cnt, area, shape) -> Detection | object | None:
        """A plate Detection, None (not a plate: may be a bottle) or _BOX (a box: neither)."""
        cfg = self.cfg
        x, y, w, h = cv2.boundingRect(cnt)
        if len(cnt) < 5 or x <= 0 or y <= 0 or x + w >= shape[1] or y + h >= shape[0]:
            return None  # cut by the image border: the ellipse test cannot be trusted
        (ex, ey), (ea, eb), eang = cv2.fitEllipse(cnt)
        # fitEllipse: axes (ea, eb) with ea along the direction eang (degrees from image x).
        major_deg = eang if ea >= eb else eang + 90.0
        tilt = abs(((major_deg + 90.0) % 180.0) - 90.0)
        aspect = min(ea, eb) / max(ea, eb, 1e-6)
        if aspect > cfg.plate_max_aspect or tilt > cfg.plate_max_axis_tilt_deg:
            return None
        ell_area = math.pi * ea * eb / 4.0
        (_, _), (rw, rh), _ = cv2.minAreaRect(cnt)
        ell_fill = area / ell_area if ell_area > 0 else 0.0
        rect_fill = area / (rw * rh) if rw * rh > 0 else 1.0
        if ell_fill < cfg.plate_min_ellipse_fill or rect_fill > cfg.plate_max_rect_fill:
            return None
        poly = cv2.approxPolyDP(cnt, cfg.plate_poly_eps_frac * cv2.arcLength(cnt, True), True)
        if min(ea, eb) >= cfg.plate_poly_min_px and len(poly) < cfg.plate_min_poly_vertices:
            return None  # a few straight sides: a box seen in perspective (a book), not a disc
        if min(ea, eb) >= cfg.plate_poly_min_px and _quad_fill(cnt) >= cfg.box_min_quad_fill:
            return None  # straight edges and corners: a box lying on the floor, not a disc
        flat = self._flat_frac(cnt, x, y, w, h)
        if flat < cfg.plate_min_flat_frac:
            return None  # shaded across: a curved surface (a lying bottle), not a flat top
        if len(poly) <= cfg.box_max_poly_vertices and flat < cfg.box_max_flat_frac:
            # Few corners and two faces lit differently: a box's top and side. Not a bottle
            # either (an elongated box passes the bottle test).
            return _BOX
        # A flat disc: its centre on the floor projects near the ellipse centre.
        score = float(min(1.0, ell_fill) * min(1.0, (1.0 - rect_fill) / (1.0 - math.pi / 4)))
        return Detection(
            "plate",
            (x, y, w, h),
            (float(ex), float(ey)),
            area,
            score,
            "ellipse",
            ellipse=((float(ex), float(ey)), (float(ea), float(eb)), float(eang)),
            contact_height_m=cfg.contact_height_plate_m,
            rect_px=(float(max(ea, eb)), float(min(ea, eb))),
        )

    def _flat_frac(self, cnt, x: int, y: int, w: int, h: int) -> float:
        """Share of the (eroded) blob's pixels in its two most common V levels (of 16)."""
        filled = np.zeros((h, w), np.uint8)
        cv2.drawContours(filled, [cnt - np.array([x, y])], -1, 255, thickness=cv2.FILLED)
        inner = cv2.erode(filled, self._kernel)
        v = self._v[y : y + h, x : x + w][(inner if inner.any() else filled) > 0]
        if v.size < 10:
            return 1.0
        hist = np.bincount(v >> 4, minlength=16)
        return float(np.sort(hist)[-2:].sum() / v.size)

    def _bottle(self, cnt, area) -> Detection | None:
        cfg = self.cfg
        x, y, w, h = cv2.boundingRect(cnt)
        (rx, ry), (rw, rh), ang = cv2.minAreaRect(cnt)
        long_side, short_side = max(rw, rh), max(1e-6, min(rw, rh))
        elong = long_side / short_side
        if elong < cfg.bottle_min_elongation or area / (rw * rh + 1e-6) < cfg.bottle_min_rect_fill:
            return None  # not an elongated rectangle: not a bottle (a cushion, a bag, a patch)
        # Angle of the long axis from the image x axis, folded to [0, 90].
        axis_deg = ang if rw >= rh else ang + 90.0
        tilt_from_vertical = abs(90.0 - (axis_deg % 180.0))
        standing = (
            elong >= cfg.bottle_min_elongation
            and tilt_from_vertical <= cfg.bottle_standing_max_tilt_deg
        )
        if (
            not standing
            and _quad_fill(cnt) >= cfg.bottle_box_min_quad_fill
            and self._flat_frac(cnt, x, y, w, h) >= cfg.bottle_box_min_flat_frac
        ):
            return None  # a straight-edged box with a flat, evenly lit top (a book)
        if standing:
            contact = (x + w / 2.0, float(y + h))  # the base: bottom-centre
        else:
            # Lying: the silhouette's lowest pixel below the centre touches the floor on the
            # near side of the bottle, one radius in front of its axis.
            # (The filled silhouette, not the contour's vertices: CHAIN_APPROX_SIMPLE keeps
            # only the ends of straight runs, so a vertex at column rx often does not exist.)
            filled = np.zeros((h, w), np.uint8)
            cv2.drawContours(filled, [cnt - np.array([x, y])], -1, 255, thickness=cv2.FILLED)
            col = np.nonzero(filled[:, min(w - 1, max(0, int(rx) - x))])[0]
            v_low = float(y + col.max() + 1) if len(col) else float(ry)
            contact = (float(rx), v_low)
        score = float(min(1.0, elong / cfg.bottle_min_elongation))
        return Detection(
            "bottle",
            (x, y, w, h),
            contact,
            area,
            score,
            "standing" if standing else "lying",
            centre_offset_m=cfg.centre_offset_bottle_m,
            rect_px=(float(long_side), float(short_side)),
        )


_BOX = object()  # _plate's answer for a box lying on the floor (neither plate nor bottle)

# Padding of the previous frame for the flicker search (> flicker_search_px + 1; a blob whose
# matched position lies farther out of view has no flicker measurement in that frame).
_FLICKER_PAD_PX = 16


def _quad_fill(cnt: np.ndarray) -> float:
    """Convex hull area / area of the smallest quadrilateral around it: ~1 for a box's
    silhouette (straight edges, corners), pi/4 for an ellipse."""
    hull = cv2.convexHull(cnt)
    quad = cv2.approxPolyN(hull, 4)
    qa = cv2.contourArea(quad)
    return float(cv2.contourArea(hull) / qa) if qa > 0 else 0.0


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """Intersection over the smaller box's area (containment counts fully)."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    iw = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    ih = max(0, min(ay + ah, by + bh) - max(ay, by))
    small = min(aw * ah, bw * bh)
    return iw * ih / small if small > 0 else 0.0
