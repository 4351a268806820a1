"""Camera rendering with OpenCV drawing calls on cached layers.

The table, tray, bag, buttons and resting objects change rarely, so they are drawn once into a
high-resolution top-down *static layer* (invalidated when an object is picked up or put down or a
button lights up). Per step the third-person view is a copy of the downscaled layer plus the gripper,
its shadow and a held object; the wrist view is one affine warp of the high-resolution layer around
the gripper plus the fingers. Inside the bag the wrist camera sees darkness.

Image convention: RGB uint8, H x W x 3. World: x to the right, y away from the robot, z up; the
table spans [-0.25, 0.25] m in x and y.
"""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_fuse.sim.audio import spectrogram
from lerobot_fuse.sim.objects import COLORS, ObjectSpec
from lerobot_fuse.sim.tasks import BAG_CENTER, BAG_RADIUS, BAG_RIM_HEIGHT, BUTTON_RADIUS, Scene

TABLE_HALF = 0.25
TABLE_RGB = (165, 140, 105)
TRAY_RGB = (200, 190, 170)
BAG_RGB = (95, 80, 62)
DARK_RGB = (10, 9, 8)
FINGER_RGB = (60, 60, 70)
GRIPPER_MAX_OPENING = 0.08  # metres between the fingers when fully open
HEIGHT_PARALLAX = 0.6  # how far up the third-person image a point moves per metre of height
SHIFT = 4  # OpenCV fixed-point sub-pixel bits
_SCALE = float(1 << SHIFT)
_STRIPES = ((210, 40, 40), (235, 215, 40), (40, 80, 210), (50, 170, 60))
_BLOB = np.array([1.0, 0.8, 1.1, 0.75, 1.0, 0.85, 1.15], np.float32)


def _pts(points: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(points) * _SCALE).astype(np.int32)


def draw_object(image: np.ndarray, spec: ObjectSpec, center: np.ndarray, px_per_m: float) -> None:
    """Draws `spec` into `image` in place, centred at pixel `center`, at `px_per_m` pixels per metre."""
    color = COLORS[spec.color]
    radius = spec.radius * px_per_m
    cx, cy = float(center[0]), float(center[1])
    c = (int(round(cx * _SCALE)), int(round(cy * _SCALE)))
    if spec.shape == "disc":
        cv2.circle(image, c, int(round(radius * _SCALE)), color, -1, cv2.LINE_AA, SHIFT)
        highlight = (c[0] - int(radius * 4), c[1] - int(radius * 4))  # fixed-point: a quarter radius
        cv2.circle(image, highlight, int(radius * 5), (255, 255, 255), -1, cv2.LINE_AA, SHIFT)
    elif spec.shape == "ellipse":
        axes = (int(round(radius * 1.3 * _SCALE)), int(round(radius * 0.8 * _SCALE)))
        cv2.ellipse(image, c, axes, 0, 0, 360, color, -1, cv2.LINE_AA, SHIFT)
    elif spec.shape == "box":
        half = np.array([radius, radius * 0.8])
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half + [cx, cy]
        cv2.fillConvexPoly(image, _pts(corners), color, cv2.LINE_AA, SHIFT)
    elif spec.shape == "rope":
        xs = np.linspace(-1.4, 1.4, 8) * radius
        ys = np.sin(np.linspace(0, 2 * np.pi, 8)) * radius * 0.4
        points = np.stack([xs + cx, ys + cy], axis=1)
        width = max(1, int(round(radius * 0.7)))
        for i in range(len(points) - 1):
            stripe = _STRIPES[i % len(_STRIPES)] if spec.color == "multicolored" else color
            p, q = _pts(points[i]), _pts(points[i + 1])
            cv2.line(image, tuple(map(int, p)), tuple(map(int, q)), stripe, width, cv2.LINE_AA, SHIFT)
    elif spec.shape == "blob":
        angles = np.linspace(0, 2 * np.pi, len(_BLOB), endpoint=False)
        points = np.stack([np.cos(angles), np.sin(angles)], axis=1) * (radius * _BLOB)[:, None] + [cx, cy]
        cv2.fillPoly(image, [_pts(points)], color, cv2.LINE_AA, SHIFT)
    elif spec.shape == "keys":
        ring = max(1, int(radius * 0.25))
        cv2.circle(image, c, int(round(radius * 0.5 * _SCALE)), color, ring, cv2.LINE_AA, SHIFT)
        shaft = np.array([[0.3, -0.15], [1.3, -0.15], [1.3, 0.15], [0.3, 0.15]]) * radius + [cx, cy]
        cv2.fillConvexPoly(image, _pts(shaft), color, cv2.LINE_AA, SHIFT)


class SceneRenderer:
    """Renders the third-person ("primary") and wrist camera images of a scene.

    Args:
        height: Camera image height.
        width: Camera image width.
        supersample: Resolution factor of the cached static layer (the wrist camera zooms into it).
    """

    def __init__(self, height: int, width: int, supersample: int = 4) -> None:
        if height < 16 or width < 16:
            raise ValueError(f"SceneRenderer: camera size must be at least 16x16, found {height}x{width}")
        self.height, self.width = height, width
        self.hi_height, self.hi_width = height * supersample, width * supersample
        self._static_hi: np.ndarray | None = None
        self._static: np.ndarray | None = None

    def world_to_pixel(self, xy: np.ndarray, height: float, width: float, z: float = 0.0) -> np.ndarray:
        """Pixel coordinates (col, row) of world point (x, y, z) in a top-down image of that size."""
        col = (xy[0] + TABLE_HALF) / (2 * TABLE_HALF) * width
        row = (TABLE_HALF - xy[1] - z * HEIGHT_PARALLAX) / (2 * TABLE_HALF) * height
        return np.array([col, row], np.float32)

    def _wrist_px_per_m(self, z: float) -> float:
        # The wrist camera looks straight down from the fingertips: higher up, it sees more table.
        return self.width / (2 * (0.04 + 0.5 * max(z, 0.0)))

    def _wrist_to_static(self, ee_position: np.ndarray, yaw: float) -> np.ndarray:
        """The 2x3 affine map from wrist pixels to high-resolution static-layer pixels."""
        x, y, z = (float(v) for v in ee_position)
        scale = (self.hi_width / (2 * TABLE_HALF)) / self._wrist_px_per_m(z)
        cos, sin = np.cos(yaw), np.sin(yaw)
        centre_hi = self.world_to_pixel(np.array([x, y]), self.hi_height, self.hi_width)
        linear = scale * np.array([[cos, -sin], [sin, cos]], np.float64)
        offset = centre_hi - linear @ np.array([self.width / 2, self.height / 2])
        return np.concatenate([linear, offset[:, None]], axis=1)

    def wrist_pixel(self, xy: np.ndarray, ee_position: np.ndarray, yaw: float) -> np.ndarray:
        """Pixel coordinates (col, row) of table point `xy` (z = 0) in the wrist image.

        The result may lie outside the image (the point is then out of view).
        """
        matrix = self._wrist_to_static(ee_position, yaw)
        static = self.world_to_pixel(np.asarray(xy), self.hi_height, self.hi_width)
        return np.linalg.solve(matrix[:, :2], static - matrix[:, 2]).astype(np.float32)

    def invalidate(self) -> None:
        """Marks the static layer stale (an object or button changed)."""
        self._static_hi = None

    def _build_static(self, scene: Scene, held: int | None, lit: set[int]) -> None:
        hi = np.empty((self.hi_height, self.hi_width, 3), np.uint8)
        hi[:] = TABLE_RGB
        px_per_m = self.hi_width / (2 * TABLE_HALF)
        if scene.task == "tabletop":
            low = self.world_to_pixel(np.array([-0.21, 0.16]), self.hi_height, self.hi_width)
            high = self.world_to_pixel(np.array([0.21, -0.19]), self.hi_height, self.hi_width)
            cv2.rectangle(hi, tuple(map(int, low)), tuple(map(int, high)), TRAY_RGB, -1)
        for i, button in enumerate(scene.buttons):
            centre = self.world_to_pixel(button.position, self.hi_height, self.hi_width)
            c = tuple(int(v) for v in _pts(centre))
            rgb = np.array(COLORS[button.color])
            rgb = np.clip(rgb * 0.55 + 115, 0, 255) if i in lit else rgb
            cv2.circle(
                hi, c, int(BUTTON_RADIUS * 1.25 * px_per_m * _SCALE), (70, 70, 75), -1, cv2.LINE_AA, SHIFT
            )
            face = tuple(int(v) for v in rgb)
            cv2.circle(hi, c, int(BUTTON_RADIUS * px_per_m * _SCALE), face, -1, cv2.LINE_AA, SHIFT)
        for i, placed in enumerate(scene.objects):
            if i == held or placed.in_bag:
                continue
            centre = self.world_to_pixel(placed.position[:2], self.hi_height, self.hi_width)
            draw_object(hi, placed.spec, centre, px_per_m)
        if scene.has_bag:
            centre = tuple(
                int(v) for v in _pts(self.world_to_pixel(BAG_CENTER, self.hi_height, self.hi_width))
            )
            cv2.circle(
                hi, centre, int(BAG_RADIUS * 1.15 * px_per_m * _SCALE), BAG_RGB, -1, cv2.LINE_AA, SHIFT
            )
            cv2.circle(
                hi, centre, int(BAG_RADIUS * 0.9 * px_per_m * _SCALE), (70, 58, 45), -1, cv2.LINE_AA, SHIFT
            )
        self._static_hi = hi
        self._static = cv2.resize(hi, (self.width, self.height), interpolation=cv2.INTER_AREA)

    def _draw_fingers(
        self, image: np.ndarray, centre: np.ndarray, yaw: float, opening: float, px_per_m: float, rgb: tuple
    ) -> None:
        half_gap = 0.5 * (0.012 + opening * GRIPPER_MAX_OPENING) * px_per_m
        finger = np.array([[-0.008, -0.018], [0.008, -0.018], [0.008, 0.018], [-0.008, 0.018]]) * px_per_m
        cos, sin = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[cos, -sin], [sin, cos]], np.float32)
        for side in (-1.0, 1.0):
            corners = (finger + [side * (half_gap + 0.008 * px_per_m), 0.0]) @ rotation.T + centre
            cv2.fillConvexPoly(image, _pts(corners), rgb, cv2.LINE_AA, SHIFT)

    def render(
        self,
        scene: Scene,
        ee_position: np.ndarray,
        yaw: float,
        opening: float,
        held: int | None,
        lit: set[int],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Renders (primary, wrist) images for the current state.

        Args:
            scene: The scene.
            ee_position: End-effector (fingertip) position x, y, z in metres.
            yaw: Gripper yaw in radians.
            opening: Gripper opening in [0, 1].
            held: Index of the held object, or None.
            lit: Indices of buttons currently lit (pressed).
        """
        if self._static_hi is None:
            self._build_static(scene, held, lit)
        primary = self._static.copy()
        px_per_m = self.width / (2 * TABLE_HALF)
        x, y, z = (float(v) for v in ee_position)
        shadow = self.world_to_pixel(np.array([x, y]), self.height, self.width)
        axes = (int(0.03 * px_per_m * _SCALE), int(0.018 * px_per_m * _SCALE))
        shadow_px = tuple(int(v) for v in _pts(shadow))
        cv2.ellipse(primary, shadow_px, axes, 0, 0, 360, (90, 78, 60), -1, cv2.LINE_AA, SHIFT)
        grip = self.world_to_pixel(np.array([x, y]), self.height, self.width, z)
        in_bag_footprint = scene.has_bag and np.hypot(x - BAG_CENTER[0], y - BAG_CENTER[1]) < BAG_RADIUS
        # A held object still below the bag's rim is hidden by the bag, like the ones resting in it.
        held_hidden = (
            held is not None
            and in_bag_footprint
            and scene.objects[held].position[2] + scene.objects[held].spec.height < BAG_RIM_HEIGHT
        )
        if held is not None and not held_hidden:
            draw_object(primary, scene.objects[held].spec, grip, px_per_m)
        self._draw_fingers(primary, grip, yaw, opening, px_per_m, FINGER_RGB)

        wrist_px_per_m = self._wrist_px_per_m(z)
        inside_bag = in_bag_footprint and z < BAG_RIM_HEIGHT
        if inside_bag:
            wrist = np.empty((self.height, self.width, 3), np.uint8)
            wrist[:] = DARK_RGB
            finger_rgb = (22, 22, 26)
        else:
            wrist = cv2.warpAffine(
                self._static_hi,
                self._wrist_to_static(ee_position, yaw),
                (self.width, self.height),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(40, 40, 40),
            )
            finger_rgb = FINGER_RGB
        centre = np.array([self.width / 2, self.height / 2], np.float32)
        if held is not None and not inside_bag:
            draw_object(wrist, scene.objects[held].spec, centre, wrist_px_per_m)
        self._draw_fingers(
            wrist, centre + [0, self.height * 0.3], 0.0, opening, self.width / 0.16, finger_rgb
        )
        return primary, wrist


def _to_uint8_colormap(values: np.ndarray) -> np.ndarray:
    scaled = np.clip(values / max(float(values.max()), 1e-6) * 255, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(scaled, cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB)


def compose_frame(observation: dict, instruction: str, tile: int = 128) -> np.ndarray:
    """One picture of every sensor: cameras, tactile images and the audio spectrogram, with the text.

    Args:
        observation: An environment observation (with or without tactile and audio keys).
        instruction: Text written under the picture.
        tile: Side of each tile in pixels.

    Returns:
        An RGB uint8 image.
    """

    def fit(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image, (tile, tile), interpolation=cv2.INTER_NEAREST)

    tiles = [fit(observation["pixels"]["primary"]), fit(observation["pixels"]["wrist"])]
    labels = ["primary", "wrist"]
    if "tactile_left" in observation:
        tiles += [fit(observation["tactile_left"]), fit(observation["tactile_right"])]
        labels += ["tactile L", "tactile R"]
    if "audio_waveform" in observation:
        spec = spectrogram(observation["audio_waveform"])[::-1]
        tiles.append(cv2.resize(_to_uint8_colormap(spec), (tile, tile), interpolation=cv2.INTER_LINEAR))
        labels.append("audio 1 s")
    row = np.concatenate(tiles, axis=1)
    for i, label in enumerate(labels):
        cv2.putText(
            row, label, (i * tile + 3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA
        )
    caption = np.full((22, row.shape[1], 3), 25, np.uint8)
    cv2.putText(
        caption, instruction[:120], (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (240, 240, 240), 1, cv2.LINE_AA
    )
    return np.concatenate([row, caption], axis=0)
