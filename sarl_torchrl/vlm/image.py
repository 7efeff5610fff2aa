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

from ..perception.camera import CAMERA_FOVY, Camera
from ..perception.detect import Detection, as_hwc, perceive, pseudo_rows
from ..vla.grammar import closed_on_something
from .base import Scene, Turn, gripper_reading_m
from .scripted import SceneVLM

__all__ = ["CAMERA_FOVY", "Camera", "Detection", "ImageVLM", "PerceivedScene", "as_hwc", "perceive", "pseudo_rows"]


@dataclass
class PerceivedScene(Scene):
    """Pseudo object rows built from pixels, what it saw in the gripper, and the detections."""

    held: int | None = None
    detections: list[Detection] = field(default_factory=list)
    closed_on_something: bool = False  # the gripper reading says the fingers hold something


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
    reads_objects = False  # what it perceives comes from the image (sarl_torchrl.perception), never Scene.objects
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
