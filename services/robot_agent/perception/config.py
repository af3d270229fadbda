"""PerceptionConfig: every threshold of the camera pipeline in one frozen dataclass.

HSV values are OpenCV's 8-bit convention: hue 0..179 (degrees / 2), saturation and value
0..255. Units are in the field names; each default says why it is what it is. The agent's
service config can embed it (it is a plain dataclass the strict loader understands).
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.codec import check

HsvRange = tuple[int, int, int, int, int, int]  # h_min, h_max, s_min, s_max, v_min, v_max


@dataclass(frozen=True)
class PerceptionConfig:
    # --- colour masks (Algorithm 2, step 3 and 6) ------------------------------------------
    # Red wraps around hue 0: two ranges. Fire and red non-fire objects share this mask; the
    # texture analysis tells them apart. S>=180: the sim's brick wall (hue 13 deg) has S~173,
    # wood/oak floors ~140-155; the red cushion ~221 and flame red tips > 230.
    hsv_red_low: HsvRange = (0, 10, 180, 255, 70, 255)
    hsv_red_high: HsvRange = (168, 179, 180, 255, 70, 255)
    # Orange flame tongues (hue 22-44 degrees) belong to the fire blob; wood and oak have the
    # same hue, so only very saturated, bright orange counts.
    hsv_orange: HsvRange = (11, 21, 200, 255, 150, 255)
    # Plates: unsaturated and brighter than anything else white. The sim's lit plate renders
    # at V=255; kitchen tiles, plaster and marble stay below ~230.
    hsv_white: HsvRange = (0, 179, 0, 30, 240, 255)
    # Bottles: a strongly saturated blue (S ~227 in the sim); the blue-grey sofa fabric has
    # S ~118 and produced false bottles at S >= 90.
    hsv_blue: HsvRange = (95, 130, 170, 255, 40, 255)
    hsv_yellow: HsvRange = (22, 35, 110, 255, 110, 255)  # toys: saturated yellow
    # Floor objects of any other colour (issue #19: bottles and plates are not one hue). Each
    # band's blobs are judged by *shape* (a disc seen flat: plate; a rectangle: bottle), and
    # by their size on the floor (locate), never by which band they came from. The bands are
    # broad families, not catalogue colours; what each one must keep out is said.
    # Saturated cool colours (green through blue to navy): floors, walls and furniture
    # textures are S <= ~175 except the brick (hue 13, outside the band).
    hsv_cool: HsvRange = (35, 135, 140, 255, 35, 255)
    # Dark saturated browns/ambers (brown glass): wood and oak floors are S 140-155 at this
    # hue, brick S ~173 and brighter (V > 150).
    hsv_amber: HsvRange = (8, 25, 185, 255, 30, 140)
    # Pale warm (cream, ivory): plaster and marble are S <= ~30, wallpaper V ~200.
    hsv_pale: HsvRange = (8, 40, 38, 110, 222, 255)
    # Pastels (sky, sage): moderately saturated and bright; the blue-grey sofa fabric falls in
    # here too, but it is large and rectangular, which the shape tests refuse.
    hsv_pastel: HsvRange = (38, 120, 45, 140, 175, 255)
    # Warm earthen (terracotta): red-orange, less saturated than the red mask (S >= 180) and
    # brighter than carpet; brick shares it (walls are large boxes: refused by shape).
    hsv_earthen: HsvRange = (0, 12, 120, 179, 150, 255)
    # --- blobs --------------------------------------------------------------------------------
    min_area_px: int = 40  # smaller blobs are noise at 320x240 (a bottle at 3 m is ~60 px)
    max_area_frac: float = 0.35  # larger blobs are walls or floor, never a floor object
    morph_kernel_px: int = 3  # opening/closing kernel: removes speckle, fills texture holes
    # Red blobs thinner than this and 3x longer than wide are lines, not objects: a 0.4 m fire
    # at 4.5 m is ~24 px wide. (The sim's flame sheets show such lines along their edges.)
    red_min_width_px: int = 10
    red_close_px: int = 9  # the red mask is closed harder: flame tongues and gaps are one fire
    # --- texture analysis (fire vs red object) ------------------------------------------------
    # A flame mixes red, orange and yellow (hue spread) and is rough in brightness at the
    # pixel scale; a red box is one hue with smooth shading. Scores are ratios to these
    # reference values, averaged with the weights below; >= fire_min_score is fire.
    fire_ref_hue_std_deg: float = 8.0  # circular std of hue inside the blob, degrees
    fire_ref_roughness_v: float = 18.0  # mean |Laplacian(V)| inside the eroded blob, 8-bit units
    fire_ref_entropy_bits: float = 3.0  # Shannon entropy of V in 16 bins
    fire_ref_flicker_v: float = 20.0  # mean |V_t - V_t-1| of the matched blob, 8-bit units
    fire_weight_hue: float = 0.35  # weights of the four ratios (sum to 1)
    fire_weight_roughness: float = 0.35
    fire_weight_entropy: float = 0.15
    fire_weight_flicker: float = 0.15
    fire_min_score: float = 0.55  # decision threshold on the weighted score (0..1)
    # Flicker gate, on top of the score: a flame changes between frames, a rug, a lampshade, a
    # sweater or a flame poster does not. Flicker is the blob's mean |dV| left after motion
    # compensation (flicker_search_px). Sim renders, camera shaken by ~0.35 deg per frame
    # (tuning seeds 1-4, 11, 12): flames 9-17 at 1.2-2.2 m (embers 9-15), 3-11 at 3.2 m;
    # sweaters, rugs, shoes, the red box and cushion 0-7; the flame poster 7-11 (its texture
    # aliases; it is on a wall, and its floor point beyond the wall is dropped). Without a
    # previous frame a red blob is never fire.
    fire_min_flicker_v: float = 9.0
    # Colour gate: a flame mixes red, orange and yellow; a red thing is one hue, a rug two
    # close ones. Circular hue std inside the blob, sim renders (tuning seeds 1, 3, 12,
    # 1.2-3.2 m): flames 10-12 deg, sweaters 0-4, rugs 4-7, the red box 0-2 (the flame
    # poster 10-12: it is a picture of a flame; the floor filter keeps it out).
    fire_min_hue_std_deg: float = 8.5
    # Texture statistics need pixels: smaller red blobs are skipped (a 97 px piece of the red
    # cushion scored as fire; the fire at 4 m is 400-450 px; docs/experiments-robot_agent.md).
    fire_min_area_px: int = 200
    flicker_max_dt_s: float = 0.25  # only compare with a frame at most this old (10 Hz camera)
    # Flicker is the mean |dV| at the best of the offsets within this many pixels of the
    # centroid-matched shift: a static texture's misregistration (gait shake, a blob's
    # centroid moving by a pixel as its edge changes) is explained by an offset, a flame's
    # changing tongues by none (see fire_min_flicker_v for the measured values).
    flicker_search_px: int = 2
    flicker_max_pixels: int = 1500  # the offset search on at most this many pixels (cost)
    # --- shape analysis -----------------------------------------------------------------------
    # A disc fills its fitted ellipse (~1.0) and about pi/4 of its min-area rectangle; a lying
    # bottle (a rounded rectangle) fills ~0.85 of both, walls, doors and paper (boxes) ~1.0
    # of the rectangle.
    plate_min_ellipse_fill: float = 0.9  # blob area / fitted ellipse area
    plate_max_rect_fill: float = 0.84  # blob area / min-area rectangle area
    # A disc on the floor seen from 0.53 m height at 0.4-4 m is a flat ellipse (minor/major
    # <= ~0.8) with a near-horizontal major axis; a ball (a robot's head) is round.
    plate_max_aspect: float = 0.85
    plate_max_axis_tilt_deg: float = 30.0
    # A disc's outline is curved: approximated to within this share of its perimeter it keeps
    # >= plate_min_poly_vertices corners; a book or box top seen in perspective keeps 4-5.
    plate_poly_eps_frac: float = 0.02
    plate_min_poly_vertices: int = 6
    # ... judged only on blobs at least this many pixels across the minor axis: a far plate
    # (8 px high at 2.2 m) is a few pixel rows whose outline approximates to 4-5 corners.
    plate_poly_min_px: float = 12.0
    # A plate's top is flat, evenly lit (two-tone with a rim or centre): its two most common
    # V levels (of 16) hold >= this share of its pixels; a lying bottle's curved side spreads
    # V (sim renders: lying bottles 0.60-0.68, plates and bowls 0.70-1.0: a close call).
    plate_min_flat_frac: float = 0.69
    # A box (a book lying on the floor: its top and one or two sides) has straight edges and
    # corners: its convex hull fills almost all of the smallest quadrilateral around it
    # (cv2.approxPolyN with 4 sides). An ellipse fills pi/4 ~ 0.785 of its smallest
    # quadrilateral (sim renders: plates and bowls 0.69-0.84 at >= 12 px; the 0.22 x 0.16 m
    # book from 1-2 m 0.857-0.97: a close call at 1.6 m). A plate candidate filling more is a
    # box, not a disc. Judged on blobs at least plate_poly_min_px across, like the corner count.
    box_min_quad_fill: float = 0.85
    # ... and at any size: a plate candidate with at most box_max_poly_vertices corners whose
    # two most common V levels hold less than box_max_flat_frac of it is a box's lit top and
    # shaded side, not a disc's evenly lit top. Sim renders (tuning seeds 1-4, 11, 12, views
    # at 1.0-2.6 m that passed every other plate test): the book 6-7 corners, 0.69-0.80 flat
    # in 20 of 30 views (1.0 in most of the rest: top face only); plates and bowls 5-9
    # corners, 0.85-1.0 flat.
    box_max_poly_vertices: int = 7
    box_max_flat_frac: float = 0.84
    # A lying bottle is a cylinder, shaded across its axis; a book's top is a flat, evenly lit
    # face. A lying bottle candidate that is both box-like (quadrilateral fill >=
    # bottle_box_min_quad_fill) and flat (two V levels hold >= bottle_box_min_flat_frac of it)
    # is a box (sim renders: lying bottles <= 0.77 flat at >= 0.84 quad fill, one far one
    # 0.885 flat but 0.80 quad fill; the book 0.85-0.98 flat and 0.84-0.97 quad fill, its
    # lowest at 2.0-2.3 m: both thresholds sit close to the book's far views).
    bottle_box_min_quad_fill: float = 0.84
    bottle_box_min_flat_frac: float = 0.84
    bottle_min_elongation: float = 1.4  # long/short side of the min-area rectangle
    bottle_standing_max_tilt_deg: float = (
        30.0  # long axis within this of image vertical -> standing
    )
    # A bottle's silhouette is a rectangle (a lying one seen obliquely, a rounded
    # parallelogram, fills ~0.8-0.9 of its min-area rectangle): a blob filling less is a
    # cushion's or a bag's curved outline, a shoe's heel or texture. (Plates are tested first.)
    bottle_min_rect_fill: float = 0.75
    # Sizes on the floor (locate, from the contact distance): what a bottle and a plate can be.
    # Bottles 0.18-0.31 m long, 0.06-0.10 m thick; shoes are 0.28 m but 0.10 m high *and*
    # wide, cushions 0.34 m and 0.16 m high, books 0.22 x 0.04 (thin, refused by width).
    bottle_min_long_m: float = 0.12
    bottle_max_long_m: float = 0.40
    bottle_min_short_m: float = 0.045
    bottle_max_short_m: float = 0.12
    # Plates and bowls 0.17-0.30 m across; a rug is 1.4 m, a cushion face 0.34 m.
    plate_min_width_m: float = 0.12
    plate_max_width_m: float = 0.36
    # A disc on the floor seen from the camera height H at distance d is an ellipse of
    # minor/major ~ sin(depression) = H / hypot(d, H), plus what its side adds: at most this
    # height (m) over its width. A box (the 0.04 m thick book, whose top is 0.16 m deep) is
    # taller than that far away, where its 8-10 px outline no longer shows its corners (sim:
    # plates 1.0x, bowls up to 1.3x the disc's ratio at 2.2 m; the book 1.8-1.9x at 2.4-2.8 m).
    plate_max_side_height_m: float = 0.035
    # Camera height above the floor for the metres-per-pixel of those sizes (NAO's CameraTop
    # with the head pitched down; a few cm off changes a size by < 2 %).
    size_camera_height_m: float = 0.5
    # --- locating on the floor ----------------------------------------------------------------
    pixel_sigma_px: float = 2.0  # contact-point noise (blob edges, mask threshold)
    # Gait pitch oscillation the head angles do not report: half its amplitude (0.02 made the
    # located objects' NEES ~2x too small; docs/experiments-robot_agent.md).
    head_pitch_sigma_rad: float = 0.01
    head_yaw_sigma_rad: float = 0.01  # head yaw encoder and gait sway
    # Body roll (gait sway) rotates the image about its centre; not reported by the encoders.
    camera_roll_sigma_rad: float = 0.01
    max_locate_range_m: float = 4.5  # farther floor points are too uncertain to map
    # Contact point -> object centre along the viewing direction (the object's radius):
    # bottom-centre of a standing object is its front edge, not its centre.
    # The flame sheets' nearest lower corner is 0.14-0.2 m in front of the fire's centre.
    centre_offset_fire_m: float = 0.17
    centre_offset_bottle_m: float = 0.035  # bottle radius (standing or lying)
    centre_offset_other_m: float = 0.05
    # Height of the plane the contact pixel lies on. A flame's lowest bright pixels are where it
    # leaves its fuel (the sim's embers are 6 cm high and dark); a plate's ellipse is its top
    # face. Projecting them onto z = 0 instead pushes them ~h/(camera height - h) too far.
    contact_height_fire_m: float = 0.06
    contact_height_plate_m: float = 0.016
    # --- tracking -----------------------------------------------------------------------------
    track_gate_chi2: float = 13.8  # Mahalanobis gate, chi-square 2 dof at 99.9 %
    track_gate_max_m: float = 0.8  # never associate farther than this, whatever the covariance
    # ... except along a far detection's viewing ray: there the hard gate widens to the
    # observation's own chi-square extent (sqrt(track_gate_chi2) x its largest sigma), up to
    # this. At 4-4.5 m the floor point's range sigma is 0.3-0.45 m (gait pitch), and a red blob
    # located as fire (contact plane 6 cm up, 0.17 m offset) lands ~0.3 m nearer than the same
    # blob as red_object: with 0.8 m, a few fire-read frames of the red cushion opened their own
    # track 0.83 m from the cushion's and were announced as a fire (e2e run, #17).
    track_gate_ray_max_m: float = 1.6
    # Track covariance floor: detection biases the location model does not have (the contact
    # pixel is not exactly the footprint's front edge); the shared pose error is modelled.
    track_min_sigma_m: float = 0.05
    track_frame_min_sigma_m: float = 0.02  # floor of one frame's own (independent) noise
    track_confirm_observations: int = 2  # frames before a track is announced (one-frame noise)
    # A fire track is announced after this many fire frames (its majority class fire): a
    # static look-alike whose flicker passes fire_min_flicker_v in one frame of gait shake
    # rarely does so in three (seed-11 tuning run: 5 fire reports on the rug, the red box and
    # the sweater); a real flame passes in most frames near by, so it costs a few frames.
    fire_confirm_observations: int = 3
    track_confirm_window_s: float = 3.0  # ...within this time, else the tentative track is dropped
    track_confidence_half_obs: float = 3.0  # confidence = n / (n + this): 2 obs 0.4, 10 obs 0.77
    track_republish_s: float = 1.0  # re-publish a track with new evidence at most this often

    def __post_init__(self) -> None:
        for name in (
            "hsv_red_low",
            "hsv_red_high",
            "hsv_orange",
            "hsv_white",
            "hsv_blue",
            "hsv_yellow",
            "hsv_cool",
            "hsv_amber",
            "hsv_pale",
            "hsv_pastel",
            "hsv_earthen",
        ):
            h0, h1, s0, s1, v0, v1 = getattr(self, name)
            check(
                0 <= h0 <= h1 <= 179 and 0 <= s0 <= s1 <= 255 and 0 <= v0 <= v1 <= 255,
                name,
                "must be (h_min, h_max, s_min, s_max, v_min, v_max) within 0..179/255, min <= max",
            )
        check(self.min_area_px >= 1, "min_area_px", "must be >= 1")
        check(0.0 < self.max_area_frac <= 1.0, "max_area_frac", "must be within (0, 1]")
        w = (
            self.fire_weight_hue
            + self.fire_weight_roughness
            + self.fire_weight_entropy
            + self.fire_weight_flicker
        )
        check(abs(w - 1.0) < 1e-6, "fire_weight_hue", "the four fire weights must sum to 1")
        check(0.0 < self.fire_min_score < 1.0, "fire_min_score", "must be within (0, 1)")
        check(self.fire_min_flicker_v >= 0.0, "fire_min_flicker_v", "must be >= 0")
        check(self.fire_min_hue_std_deg >= 0.0, "fire_min_hue_std_deg", "must be >= 0")
        check(
            0 < self.bottle_min_long_m <= self.bottle_max_long_m
            and 0 < self.bottle_min_short_m <= self.bottle_max_short_m
            and 0 < self.plate_min_width_m <= self.plate_max_width_m,
            "bottle_min_long_m",
            "size bounds must be positive with min <= max",
        )
        check(
            self.pixel_sigma_px > 0 and self.head_pitch_sigma_rad >= 0,
            "pixel_sigma_px",
            "noise sigmas must be positive",
        )
        check(
            self.track_gate_chi2 > 0
            and self.track_gate_max_m > 0
            and self.track_gate_ray_max_m >= self.track_gate_max_m,
            "track_gate_chi2",
            "gates must be positive (and the ray gate >= track_gate_max_m)",
        )
        check(self.track_confirm_observations >= 1, "track_confirm_observations", "must be >= 1")
        check(
            self.fire_confirm_observations >= self.track_confirm_observations,
            "fire_confirm_observations",
            "must be >= track_confirm_observations",
        )
        check(self.flicker_search_px >= 0, "flicker_search_px", "must be >= 0")
        check(self.flicker_max_pixels >= 10, "flicker_max_pixels", "must be >= 10")
        check(
            self.track_min_sigma_m > 0 and self.track_frame_min_sigma_m > 0,
            "track_min_sigma_m",
            "must be > 0",
        )
        check(
            self.camera_roll_sigma_rad >= 0 and self.head_yaw_sigma_rad >= 0,
            "camera_roll_sigma_rad",
            "noise sigmas must be >= 0",
        )
