"""Perception from the scene camera's pixels: which SARL-Bench objects are where, and what is held.

One module for every part that perceives (ImageVLM, the :class:`~sarl_torchrl.transforms.perception.
PerceptionTransform` the VLA and the Q-function read): no simulator segmentation masks, actor ids or
poses, only the image (and its depth where the camera gives one), the camera's calibration
(:mod:`.camera`) and proprio.

- :func:`perceive`: RGB only (what a VLM is sent). Objects are found by colour and back-projected onto
  the table with the camera's geometry (see :class:`~sarl_torchrl.vlm.image.ImageVLM` for the rules).
- :func:`perceive_rgbd`: the same blobs, with the depth image turned into world points: the top face
  gives the position (with height: a stacked cube is where it is, not where its shadow on the table
  would be), the yaw (the top face's rectangle), the size; the held object is the movable one the
  closed fingers are at (proprio), the test the task's own grammar uses on the privileged rows.

Colours: SARL-Bench objects are flat-shaded palette colours, so every face of an object has its
palette hue and saturation exactly (lighting changes only the value); a pixel belongs to a colour
when its HSV hue/saturation match (gray/white: zero saturation and the value of a face that looks
up, which the white/gray robot links rarely have over an area).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..envs.tasks import objects as O
from ..vla.grammar import closed_on_something, held_object
from .camera import Calibration, Camera

#: Shapes that hold others (SceneVLM's own list).
RECEPTACLES = ("plate", "bin")

# Rendered hue/saturation of each palette colour (OpenCV HSV: H in [0, 180), S in [0, 255]): the
# palette's linear RGB, sRGB-encoded; the flat-shaded renderer keeps them on every face.
_SAT_TOL, _HUE_TOL = 10, 3
#: Values of zero-saturation faces that look up (palette gray/white under the top-face shading,
#: measured on SARL-Bench renders).
_TOP_VALUE = {"gray": 168, "white": 222}
#: Footprints (m^2 on the table) above which a blob is a receptacle, not a movable primitive.
_RECEPTACLE_AREA = 0.0045
#: Table-plane elongation above which a blob is a bar.
_BAR_ELONGATION = 2.2
#: Share of a movable blob's rim that must be robot pixels for it to count as held.
_HELD_RIM = 0.6
#: ... and the most of it below the blob (more: the arm is in front of it, not holding it).
_HELD_BELOW = 0.35
#: Fewest visible pixels (at 256 px) of a held object: the hand hides part of it, never most.
_HELD_MIN_PX = 60
#: Finger gap (m) above which what is held cannot be a SARL-Bench bar (30 mm thick; it closes to ~27 mm).
_BAR_GRASP_MAX = 0.032


def _palette_hs() -> dict[str, tuple[int, int]]:
    import cv2

    out = {}
    for name, rgba in O.COLOURS.items():
        lin = np.asarray(rgba[:3], dtype=np.float64)  # materials are linear RGB; the camera writes sRGB
        srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
        rgb = np.round(srgb * 255).astype(np.uint8).reshape(1, 1, 3)
        h, s, _ = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[0, 0]
        out[name] = (int(h), int(s))
    return out


@dataclass
class Detection:
    """One object as seen in the image."""

    colour: str
    shape: str
    pixels: int  # blob area in pixels
    centroid: tuple[float, float]  # (u, v) in pixels
    xy: tuple[float, float]  # back-projected position on the table (m)
    half: tuple[float, float, float]  # estimated half extents (m)
    mask: np.ndarray = field(repr=False)
    z: float | None = None  # centre height (m), from depth (None: RGB only)
    yaw: float = 0.0  # rotation about the vertical (rad), from depth

    @property
    def position(self) -> tuple[float, float, float]:
        """The centre (m); without depth, at the height a resting object of its shape has."""
        z = self.z if self.z is not None else (self.half[2] if self.shape in RECEPTACLES else 0.02)
        return (self.xy[0], self.xy[1], z)


def as_hwc(image) -> np.ndarray:
    """uint8 ``[H, W, 3]`` from a tensor/array ``[3, H, W]`` or ``[H, W, 3]``."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim != 3 or 3 not in (a.shape[0], a.shape[-1]):
        raise ValueError(f"ImageVLM needs one RGB image [3, H, W] or [H, W, 3], got shape {a.shape}")
    if a.shape[-1] != 3:
        a = np.moveaxis(a, 0, -1)
    if a.dtype != np.uint8:
        a = np.clip(a * 255 if a.max() <= 1.0 else a, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)


def _blobs(rgb: np.ndarray, calibration: Calibration | None = None):
    """Every palette-coloured object blob: (detections, robot pixels, pixels claimed by a blob, scale)."""
    import cv2

    h, w = rgb.shape[:2]
    scale = w / 256.0
    cam = Camera((h, w), calibration)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.int32)
    H, S, V = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    kernel = np.ones((3, 3), np.uint8)
    robot = _robot_mask(S)
    dets: list[Detection] = []
    claimed = np.zeros((h, w), bool)
    for colour, (hue, sat) in _palette_hs().items():
        grey = sat < 20
        if grey:  # gray / white: the exact value of an upward face, minus thin iso-value bands on the robot
            mask = (S <= 4) & (V == _TOP_VALUE[colour])
            mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, kernel)
        else:
            dh = np.abs(H - hue)
            dh = np.minimum(dh, 180 - dh)
            mask = ((dh <= _HUE_TOL) & (np.abs(S - sat) <= _SAT_TOL) & (V > 40)).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
        for comp in _components(mask, min_px=max(4, int(10 * scale * scale)), gap=max(2, int(round(4 * scale)))):
            d = _describe_blob(comp, colour, hsv, cam)
            if d is None:
                continue
            if grey and _on_robot(d, robot, scale):
                continue  # an upward-facing patch of the white/gray arm, not an object
            dets.append(d)
            claimed |= comp
    return dets, robot, claimed, scale


def perceive(image, gripper_m: float | None = None, calibration: Calibration | None = None) -> tuple[list[Detection], int | None]:
    """Objects in ``image`` (RGB only) and the index of the one in the gripper (see ImageVLM's
    docstring); ``gripper_m``: the gripper opening (m), None when only pixels are read; ``calibration``:
    the camera's (default: SARL-Bench's scene camera)."""
    dets, robot, claimed, scale = _blobs(as_hwc(image), calibration)
    if gripper_m is not None and not closed_on_something(gripper_m):
        return dets, None  # open, or closed on nothing: whatever the hand hangs over is not held
    held = _held(dets, robot & ~claimed, claimed, scale)
    if held is not None and gripper_m is not None and dets[held].shape == "bar" and gripper_m > _BAR_GRASP_MAX:
        d = dets[held]
        s = max(d.half[1], 0.02)  # at least a SARL-Bench cube's half side (objects.cube: 2 cm)
        dets[held] = Detection(d.colour, "cube", d.pixels, d.centroid, d.xy, (s, s, s), d.mask)
    return dets, held


def as_depth_m(depth) -> np.ndarray:
    """Depth ``[H, W]`` in metres from a camera's depth image (int16 millimetres, ManiSkill's; or
    float metres), ``[H, W]``, ``[H, W, 1]`` or ``[1, H, W]``."""
    a = depth.detach().cpu().numpy() if isinstance(depth, torch.Tensor) else np.asarray(depth)
    a = a.reshape(a.shape[-2:]) if a.ndim == 3 and a.shape[0] == 1 else a.reshape(a.shape[:2])
    return a.astype(np.float64) / 1000.0 if np.issubdtype(a.dtype, np.integer) else a.astype(np.float64)


def perceive_rgbd(image, depth, state=None, calibration: Calibration | None = None) -> tuple[list[Detection], int | None]:
    """Objects in an RGB-D frame, each with its world position, yaw and size from the depth
    (:func:`_in_3d`), and the index of the held one: with proprio ``state`` ``[8]`` (TCP position,
    quaternion, gripper opening), the movable object within 5 cm of the TCP when the fingers are
    closed on something (the grammar's ``held_object`` test), else None. ``calibration``: the camera's
    (default: SARL-Bench's scene camera)."""
    rgb = as_hwc(image)
    dep = as_depth_m(depth)
    if dep.shape != rgb.shape[:2]:
        raise ValueError(f"depth {dep.shape} and image {rgb.shape[:2]} differ in size")
    dets, _, _, _ = _blobs(rgb, calibration)
    cam = Camera(rgb.shape[:2], calibration)
    dets = [r for r in (_in_3d(d, dep, cam) for d in dets) if r is not None]
    held = None
    if state is not None and dets:  # the grammar's own test, on the perceived rows
        held = held_object(torch.as_tensor(state, dtype=torch.float32).reshape(-1), pseudo_rows(dets))
    return dets, held


#: Depth band (m) under a blob's highest points that counts as its top face.
_TOP_BAND = 0.006


def _in_3d(d: Detection, depth: np.ndarray, cam: Camera) -> Detection | None:
    """``d`` with its position (centre, m), yaw (rad) and half extents from its pixels' world points.

    The top face (the points within ``_TOP_BAND`` of the highest) is the part an overhead camera
    sees whole: its rectangle gives a cube's or bar's centre, yaw and width; the centre's height is
    the top minus half the object's height. A ball's top is its apex and its width its diameter; a
    plate or bin is its footprint (the smallest enclosing circle / rectangle of all its points).
    """
    import cv2

    vs, us = np.nonzero(d.mask)
    dm = depth[vs, us]
    ok = (dm > 0) & np.isfinite(dm)
    if ok.sum() < 4:
        return None
    p = cam.to_world(np.c_[us[ok], vs[ok]], dm[ok])
    p = p[p[:, 2] > -0.01]  # a blob's edge pixel can carry the floor's depth behind the table
    if len(p) < 4:
        return None
    top = float(np.percentile(p[:, 2], 95))
    yaw, shape = 0.0, d.shape
    if shape in ("cube", "bar"):
        face = p[p[:, 2] > top - _TOP_BAND][:, :2].astype(np.float32)
        (cx, cy), (a, b), ang = cv2.minAreaRect(face if len(face) >= 3 else p[:, :2].astype(np.float32))
        long, short = max(a, b), min(a, b)
        if shape == "bar" and long < 0.06:
            shape = "cube"  # a cube the fingers cut in two looks long in the image, not in 3D
        yaw = np.deg2rad(ang if a >= b else ang + 90.0)
        if shape == "cube":
            s = (a + b) / 4
            half = (s, s, s)
            yaw = float(np.mod(yaw, np.pi / 2))
        else:
            half = (long / 2, short / 2, short / 2)
            yaw = float(np.mod(yaw, np.pi))
        z = top - half[2]
    elif shape == "ball":
        (_, _), (a, b), _ = cv2.minAreaRect(p[:, :2].astype(np.float32))
        r = max(a, b) / 2
        cap = p[p[:, 2] > top - 0.004]
        cx, cy = cap[:, 0].mean(), cap[:, 1].mean()
        half, z = (r, r, r), top - r
    elif shape == "plate":
        (cx, cy), r = cv2.minEnclosingCircle(p[:, :2].astype(np.float32))
        half, z = (r, r, top / 2), top / 2
    else:  # bin
        (cx, cy), (a, b), ang = cv2.minAreaRect(p[:, :2].astype(np.float32))
        s = max(a, b) / 2
        half, z = (s, s, top / 2), top / 2
        yaw = float(np.mod(np.deg2rad(ang), np.pi / 2))
    half = tuple(float(h) for h in half)
    return Detection(d.colour, shape, d.pixels, d.centroid, (float(cx), float(cy)), half, d.mask, z=float(z), yaw=float(yaw))


def _robot_mask(S: np.ndarray) -> np.ndarray:
    """Colourless pixels connected to the image's top edge: the arm comes in from its base there."""
    import cv2

    low = (S <= 12).astype(np.uint8)
    n, lab = cv2.connectedComponents(low)
    top = np.unique(lab[0][low[0] > 0])
    return np.isin(lab, top[top > 0]) & (low > 0)


def _rim(mask: np.ndarray, scale: float) -> np.ndarray:
    import cv2

    k = max(3, int(round(3 * scale)))
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * k + 1, 2 * k + 1), np.uint8)).astype(bool) & ~mask


def _on_robot(d: "Detection", robot: np.ndarray, scale: float) -> bool:
    """A colourless blob (nearly) enclosed by the arm, or too thin for a SARL-Bench bar, is part of the arm."""
    rim = _rim(d.mask, scale)
    frac = float(robot[rim].mean()) if rim.any() else 1.0
    if d.shape == "bar":
        return 2 * d.half[1] < 0.026  # the held bar is covered by the hand, but as wide as a bar
    return frac >= 0.85 or (d.shape in ("cube", "ball") and frac > 0.5)


def _components(mask: np.ndarray, min_px: int, gap: int) -> list[np.ndarray]:
    """Connected blobs of one colour; fragments closer than ``gap`` px (an object cut by a
    finger or the arm) are one blob."""
    import cv2

    grown = cv2.dilate(mask, np.ones((2 * gap + 1, 2 * gap + 1), np.uint8))
    n, lab = cv2.connectedComponents(grown)
    out = []
    for k in range(1, n):
        comp = (lab == k) & (mask > 0)
        if comp.sum() >= min_px:
            out.append(comp)
    return out


def _describe_blob(comp: np.ndarray, colour: str, hsv: np.ndarray, cam: Camera) -> Detection | None:
    import cv2

    vs, us = np.nonzero(comp)
    pts = np.c_[us, vs].astype(np.float32)
    hull = cv2.convexHull(pts).reshape(-1, 2)
    table = cam.to_table(hull, 0.0).astype(np.float32)
    area = float(cv2.contourArea(table))
    (_, _), (a, b), _ = cv2.minAreaRect(table)
    long, short = max(a, b), max(min(a, b), 1e-4)
    elong = long / short
    values = hsv[..., 2][comp]
    hist = np.bincount(values)
    counts = np.sort(hist)[::-1]
    flat = float(counts[:3].sum()) / max(len(values), 1)  # flat faces: few exact values
    # The largest flat face (the top, seen from above): long and thin for a bar, square for a cube,
    # also when fingers hide part of the object.
    top = comp & (hsv[..., 2] == int(np.argmax(hist)))
    tv, tu = np.nonzero(top)
    top_elong = 1.0
    if len(tu) >= 3:
        (_, _), (ta, tb), _ = cv2.minAreaRect(cam.to_table(np.c_[tu, tv], 0.0).astype(np.float32))
        top_elong = max(ta, tb) / max(min(ta, tb), 1e-4)
    if elong > _BAR_ELONGATION and top_elong > _BAR_ELONGATION and long >= 0.06 and short <= 0.05 and area < 2 * _RECEPTACLE_AREA:
        shape = "bar"
    elif area > _RECEPTACLE_AREA:
        # A bin is square and made of floor and walls (several shades); a plate is a round flat top.
        fill = area / max(a * b, 1e-9)
        shape = "bin" if fill > 0.88 or float(counts[0]) / len(values) < 0.8 else "plate"
    elif area < 0.0004:
        return None  # a speck: nothing SARL-Bench has is this small when visible
    else:
        shape = "cube" if flat > 0.6 else "ball"
    z = {"cube": 0.02, "ball": 0.02, "bar": 0.015, "plate": O.PLATE_HALF_THICKNESS, "bin": O.BIN_WALL_HEIGHT / 2}[shape]
    centre = cam.to_table(np.array([[us.mean(), vs.mean()]]), z)[0]
    if shape in RECEPTACLES:  # footprint from its outline (projected at its own height)
        fp = cam.to_table(hull, 2 * z if shape == "bin" else z).astype(np.float32)
        rarea = float(cv2.contourArea(fp))
        r = float(np.sqrt(rarea / np.pi)) if shape == "plate" else float(np.sqrt(rarea)) / 2
        centre = fp.mean(0) if shape == "bin" else centre
        half = (r, r, z)
    elif shape == "bar":
        half = (long / 2, short / 2, short / 2)
    else:
        s = float(np.sqrt(area)) / 2 * 0.8  # the silhouette includes visible sides
        half = (s, s, s)
    return Detection(
        colour, shape, int(comp.sum()), (float(us.mean()), float(vs.mean())), (float(centre[0]), float(centre[1])), half, comp
    )


def _held(dets: list[Detection], robot: np.ndarray, claimed: np.ndarray, scale: float) -> int | None:
    """The movable blob hanging under the hand: the arm covers its rim above it (hand, fingers)
    and not below it (an object the arm passes in front of is covered from below instead)."""
    best, best_score = None, 0.0
    rows = np.arange(robot.shape[0])[:, None]
    for i, d in enumerate(dets):
        if d.shape not in O.MOVABLE_SHAPES or d.pixels < _HELD_MIN_PX * scale * scale:
            continue  # a sliver of an object behind the arm is not what it holds
        rim = _rim(d.mask, scale) & ~claimed
        v = d.centroid[1]
        above, below = rim & (rows < v), rim & (rows > v)
        if not above.any():
            continue
        up = float(robot[above].mean())
        # A colourless object's own side faces join the arm's pixels below it: only "above" counts.
        colourless = len(set(O.COLOURS[d.colour][:3])) == 1
        down = float(robot[below].mean()) if below.any() and not colourless else 0.0
        if up >= _HELD_RIM and down <= _HELD_BELOW and up - down > best_score:
            best, best_score = i, up - down
    return best


def pseudo_rows(dets: list[Detection]) -> torch.Tensor:
    """The object-row format ``[N, 12]`` (:mod:`sarl_torchrl.envs.tasks.objects`) of what was seen."""
    rows = [
        [
            *d.position,
            float(np.cos(d.yaw / 2)),
            0.0,
            0.0,
            float(np.sin(d.yaw / 2)),
            *d.half,
            float(O.COLOUR_NAMES.index(d.colour)),
            float(O.SHAPES.index(d.shape)),
        ]
        for d in dets
    ]
    return torch.tensor(rows, dtype=torch.float32).reshape(-1, O.OBJECT_FEATURES)
