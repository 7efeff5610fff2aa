"""ImageVLM: the offline stand-in for a real VLM that sees only pixels (and the gripper reading).

:class:`~sarl_torchrl.vlm.scripted.SceneVLM` reads privileged object rows; a real VLM (Gemini...)
gets the rendered image and the request text only. ImageVLM is the honest offline version of the
latter: it never reads the object rows. It perceives the scene from the image with OpenCV, writes
what it sees as pseudo object rows in SceneVLM's format (plus what it sees in the gripper), and
then proposes and selects with SceneVLM's vocabulary and scoring, so the two differ only in what
they perceive. Of the proprio it reads one number, the gripper opening (``gripper_reading``), the
line of text :class:`~sarl_torchrl.vlm.chat.ChatVLM` puts in each request: pixels alone cannot tell
an open hand hanging over a cube from a grasp (``docs/results/image_vlm/held_errors.json``: 19
false holds in 120 states, every one with the fingers 70-80 mm apart).

Perception (SARL-Bench scene camera "global", any square size; 256x256 by default):

- **colours**: SARL-Bench objects are flat-shaded palette colours, so every face of an object has
  its palette hue and saturation exactly (lighting changes only the value); a pixel belongs to a
  colour when its HSV hue/saturation match (gray/white: zero saturation and the value of a face
  that looks up, which the white/gray robot links rarely have over an area);
- **where**: blobs are back-projected onto the table with the fixed camera's geometry (its pose
  and field of view, no scene state), which gives metric footprints and positions;
  image left is -y, image right is +y (the convention SceneVLM's "left"/"right" use);
- **shapes**: long and thin -> bar; footprint larger than any movable primitive -> receptacle,
  square -> bin, round -> plate; otherwise ball when its shading is smooth, cube when it is made of
  flat faces;
- **in the gripper**: the movable blob mostly surrounded by robot pixels (gray/white/black,
  no palette colour), i.e. occluded by the hand and fingers; with the gripper reading, only when
  the fingers are closed on something (SceneVLM's own test); a held "bar" with the fingers
  wider apart than a bar's 30 mm is a cube cut by the fingers; fingers closed on something with
  no blob under the hand (the gray bar against the gray hand) is an object held but not seen:
  places are plausible, picks not, as with a seen one;
- **on/in a receptacle**: the blob's table position falls inside the receptacle's footprint
  (SceneVLM's own ``_resting_on`` on the pseudo rows).

Weak where pixels are: objects hidden behind the arm are missed, a hand hovering just above a
cube looks like a grasp, stacked cubes get table positions off by their height. Images much
smaller than 256 px make cubes a few pixels wide; below ~128 px detection degrades quickly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..envs.tasks import objects as O
from ..vla.grammar import closed_on_something
from .base import Scene, Turn, gripper_reading_m
from .scripted import RECEPTACLES, SceneVLM

#: Vertical field of view of SARL-Bench's "global" camera (tasks/base.py builds it with 60 degrees).
CAMERA_FOVY = np.deg2rad(60.0)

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


@dataclass
class PerceivedScene(Scene):
    """Pseudo object rows built from pixels, what it saw in the gripper, and the detections."""

    held: int | None = None
    detections: list[Detection] = field(default_factory=list)
    closed_on_something: bool = False  # the gripper reading says the fingers hold something


class Camera:
    """Pinhole model of the fixed scene camera: pixel <-> table-plane point (no scene state)."""

    def __init__(self, size: tuple[int, int]):
        from ..envs.tasks.base import GLOBAL_CAMERA_POSE

        pose = GLOBAL_CAMERA_POSE.raw_pose.reshape(-1).double().numpy()
        self.eye = pose[:3]
        w, x, y, z = pose[3:]
        rot = np.array(
            [  # columns: the camera's forward, left, up (SAPIEN) in the world
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        fwd, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
        self.R = np.stack([-left, -up, fwd])  # world -> OpenCV camera (x right, y down, z forward)
        h, wid = size
        f = (h / 2) / np.tan(CAMERA_FOVY / 2)
        self.K = np.array([[f, 0, wid / 2], [0, f, h / 2], [0, 0, 1.0]])
        self.Kinv = np.linalg.inv(self.K)

    def to_table(self, uv: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Points ``[M, 2]`` (u, v) -> their xy on the horizontal plane at height ``z``."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2) + 0.5  # pixel centres
        rays = (self.R.T @ (self.Kinv @ np.c_[uv, np.ones(len(uv))].T)).T
        t = (z - self.eye[2]) / rays[:, 2]
        return (self.eye[None] + t[:, None] * rays)[:, :2]

    def to_image(self, p: np.ndarray) -> np.ndarray:
        """World points ``[M, 3]`` -> (u, v)."""
        c = self.R @ (np.asarray(p, dtype=np.float64).reshape(-1, 3) - self.eye).T
        q = self.K @ c
        return (q[:2] / q[2]).T - 0.5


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


def perceive(image, gripper_m: float | None = None) -> tuple[list[Detection], int | None]:
    """Objects in ``image`` and the index of the one in the gripper (see the module docstring);
    ``gripper_m``: the gripper opening (m), None when only pixels are read."""
    import cv2

    rgb = as_hwc(image)
    h, w = rgb.shape[:2]
    scale = w / 256.0
    cam = Camera((h, w))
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
    if gripper_m is not None and not closed_on_something(gripper_m):
        return dets, None  # open, or closed on nothing: whatever the hand hangs over is not held
    held = _held(dets, robot & ~claimed, claimed, scale)
    if held is not None and gripper_m is not None and dets[held].shape == "bar" and gripper_m > _BAR_GRASP_MAX:
        d = dets[held]
        s = max(d.half[1], 0.02)  # at least a SARL-Bench cube's half side (objects.cube: 2 cm)
        dets[held] = Detection(d.colour, "cube", d.pixels, d.centroid, d.xy, (s, s, s), d.mask)
    return dets, held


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
    """SceneVLM's object-row format ``[N, 12]`` for what was seen."""
    rows = []
    for d in dets:
        z = d.half[2] if d.shape in RECEPTACLES else 0.02
        rows.append(
            [
                d.xy[0],
                d.xy[1],
                z,
                1.0,
                0.0,
                0.0,
                0.0,
                *d.half,
                float(O.COLOUR_NAMES.index(d.colour)),
                float(O.SHAPES.index(d.shape)),
            ]
        )
    return torch.tensor(rows, dtype=torch.float32).reshape(-1, O.OBJECT_FEATURES)


class ImageVLM(SceneVLM):
    """SceneVLM's proposer over what it sees in the image, never over ``scene``.

    Args:
        noise: sampling temperature over plausibility scores (0 = deterministic top-n).
        seed: seed of its own generator (it never touches global RNGs).
        primitives: offer motion/gripper primitives and "reset to home".
        image_resolution: the square image a run renders for it (``vlm.image_resolution``);
            perception is tuned on 256x256 renders of the "global" camera.
        gripper_reading: read the gripper opening (``scene.state[7]``, what a request's text
            carries) to tell a grasp from an open hand; false: pixels only.
    """

    needs_image = True
    #: Call k draws from ``call_seed(seed, k)``: served by ``sarl serve-vlm`` (which reseeds from each
    #: request's seed) it answers a ChatVLM run exactly as it answers in-process.
    seeds_per_call = True
    #: Share of pixels that must change between two views for the scene to count as moved.
    MOVED_PIXELS = 0.002

    def __init__(
        self,
        noise: float = 0.3,
        seed: int = 0,
        primitives: bool = True,
        image_resolution: tuple[int, int] | list[int] = (256, 256),
        gripper_reading: bool = True,
    ):
        super().__init__(noise=noise, seed=seed, primitives=primitives)
        self.seed = int(seed)
        self.gripper_reading = bool(gripper_reading)
        self.image_resolution = tuple(int(x) for x in image_resolution)  # what the run renders for it

    def state_dict(self) -> dict:
        return {**super().state_dict(), "seed": self.seed}  # with the call count, what the next call draws from

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.seed = int(state.get("seed", self.seed))

    def reseed(self, seed: int) -> None:
        """Draw from ``seed`` from now on (``sarl serve-vlm`` answers each request from its seed)."""
        self.rng = np.random.default_rng(int(seed))

    def perceive(self, image, gripper_m: float | None = None) -> PerceivedScene:
        """What it sees: pseudo object rows, the held row and the detections (``gripper_m``: the
        gripper reading, m, or None)."""
        if image is None:
            raise ValueError(
                "ImageVLM perceives the scene from the rendered image only and got image=None: "
                "render it (outer_policy.obs=pixels, or the VLM-image rendering of the VLA "
                "transform) and pass image="
            )
        dets, held = perceive(image, gripper_m)
        closed = gripper_m is not None and closed_on_something(gripper_m)
        return PerceivedScene(
            objects=pseudo_rows(dets), state=torch.zeros(8), held=held, detections=dets, closed_on_something=closed
        )

    def _perceive(self, image, scene):
        # Of ``scene`` only the gripper reading, what a real VLM's request text carries; never the object rows.
        return self.perceive(image, gripper_reading_m(scene) if self.gripper_reading else None)

    def _held(self, scene):
        return scene.held

    def _holding(self, scene):
        return scene.held is not None or scene.closed_on_something

    def _moved(self, first: Turn, image, scene):
        if first.image is None or image is None:
            return None
        a, b = as_hwc(first.image), as_hwc(image)
        if a.shape != b.shape:
            return True
        changed = (np.abs(a.astype(np.int16) - b.astype(np.int16)).max(-1) > 12).mean()
        return bool(changed > self.MOVED_PIXELS)
