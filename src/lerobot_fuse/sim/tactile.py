"""DIGIT-like tactile images rendered from contact.

A DIGIT sensor films an illuminated gel from behind; contact deforms the gel and the three coloured
lights turn the surface slope into colour. Here each material has a fixed height map (its texture,
the same in every episode, so it can be learned), precomputed once into a colour *shading* image from
its slopes. A contact adds that shading, masked by a Gaussian contact patch whose centre follows where
the object touches the finger and whose size and strength follow how hard the gripper squeezes. With
no contact the frame is exactly the sensor's background.
"""

from __future__ import annotations

import numpy as np

from lerobot_fuse.sim.objects import MATERIAL_NAMES, MATERIALS


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates in [-1, 1] of a `size` x `size` grid (rows, cols)."""
    axis = np.linspace(-1.0, 1.0, size, dtype=np.float32)
    return np.meshgrid(axis, axis, indexing="ij")


def material_height_map(material: str, size: int) -> np.ndarray:
    """The height map (`size` x `size`, float32, roughly in [-1, 1]) of one material's surface texture.

    The map covers twice the sensor's field of view so that a contact can slide over it. Random parts
    come from a generator seeded by the material's index: the texture is the same in every episode.
    """
    if material not in MATERIALS:
        raise ValueError(
            f"material_height_map: 'material' must be one of {list(MATERIALS)}, found {material!r}"
        )
    rng = np.random.default_rng(1000 + MATERIAL_NAMES.index(material))
    rows, cols = _grid(size)
    scale = size / 32.0  # patterns are designed in units of a 32-pixel field, scaled with resolution
    if material == "squishy":  # one broad smooth dome
        height = np.exp(-(rows**2 + cols**2) * 3.0)
    elif material == "rubbery":  # dome with a raised rim
        radius = np.sqrt(rows**2 + cols**2)
        height = 0.6 * np.exp(-(radius**2) * 4.0) + np.exp(-(((radius - 0.45) / 0.08) ** 2))
    elif material == "crinkly":  # sharp creases at random angles
        height = np.zeros_like(rows)
        for _ in range(7):
            angle, offset = rng.uniform(0, np.pi), rng.uniform(-0.8, 0.8)
            dist = np.abs(rows * np.cos(angle) + cols * np.sin(angle) - offset)
            height += np.clip(1.0 - dist * 12.0, 0.0, None)
    elif material == "corded":  # parallel diagonal ridges
        height = np.sin((rows + cols) * np.pi * 6.0 * scale / 2.0)
    elif material == "slick":  # tiny very smooth dome
        height = np.exp(-(rows**2 + cols**2) * 12.0)
    elif material == "spiky":  # grid of sharp cones
        period = 0.25
        cell_r = (rows / period) % 1.0 - 0.5
        cell_c = (cols / period) % 1.0 - 0.5
        height = np.clip(1.0 - np.sqrt(cell_r**2 + cell_c**2) * 3.0, 0.0, None)
    elif material == "fibrous":  # fine cross-hatched fibres
        height = 0.5 * np.sin(rows * 40.0 * scale) * np.sin(cols * 9.0) + 0.5 * np.sin(cols * 40.0 * scale)
        height += 0.3 * rng.standard_normal(rows.shape).astype(np.float32)
    elif material == "wooden":  # flat face with a hard edge and faint wavy grain
        face = ((np.abs(rows) < 0.55) & (np.abs(cols) < 0.55)).astype(np.float32)
        height = face * (1.0 + 0.25 * np.sin(rows * 25.0 * scale + 2.0 * np.sin(cols * 3.0)))
    elif material == "soft":  # broad low irregular bumps
        height = np.zeros_like(rows)
        for _ in range(5):
            centre = rng.uniform(-0.7, 0.7, 2)
            height += 0.5 * np.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) * 6.0)
    elif material == "spongey":  # flat with round pocks
        height = np.ones_like(rows)
        for _ in range(40):
            centre = rng.uniform(-1.0, 1.0, 2)
            height -= np.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / 0.004)
    elif material == "metallic":  # a few thin straight sharp edges (key teeth)
        height = np.zeros_like(rows)
        for _ in range(3):
            angle, offset = rng.uniform(0, np.pi), rng.uniform(-0.5, 0.5)
            phase = (rows * np.cos(angle) + cols * np.sin(angle) - offset) * 10.0
            height += np.clip(1.0 - np.abs(phase - np.round(phase)) * 6.0, 0, None) * (np.abs(phase) < 2.5)
    else:  # pragma: no cover - MATERIALS and this function are kept in step by the tests
        raise AssertionError(material)
    return height.astype(np.float32)


def shading_from_height(height: np.ndarray) -> np.ndarray:
    """Turns a height map into a DIGIT-style colour shading (H x W x 3 float32, signed intensity).

    The red and green lights see the two slope directions, blue sees the indentation depth.
    """
    slope_r, slope_c = np.gradient(height)
    size = height.shape[0]
    slope_r, slope_c = slope_r * size / 8.0, slope_c * size / 8.0
    shading = np.stack([slope_c, slope_r, 0.6 * height - 0.4 * (slope_r + slope_c)], axis=-1)
    return (shading * 70.0).astype(np.float32)


def sensor_background(height: int, width: int, side: int, jitter: np.ndarray | None = None) -> np.ndarray:
    """The no-contact frame of one DIGIT sensor (H x W x 3 uint8).

    Args:
        height: Image height.
        width: Image width.
        side: 0 for the left finger, 1 for the right one (their lights differ slightly).
        jitter: Optional per-episode illumination offset (3 values, intensity units).
    """
    rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
    cols = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :]
    base = np.empty((height, width, 3), np.float32)
    base[..., 0] = 70 + 40 * cols + 10 * side
    base[..., 1] = 110 + 50 * rows - 10 * side
    base[..., 2] = 150 - 30 * rows + 20 * cols
    # The gel's marker dots, a fixed grid.
    step_r, step_c = max(4, height // 6), max(4, width // 6)
    base[step_r // 2 :: step_r, step_c // 2 :: step_c] -= 45
    if jitter is not None:
        base += np.asarray(jitter, np.float32)[None, None, :]
    return np.clip(base, 0, 255).astype(np.uint8)


class TactileRenderer:
    """Renders the two finger sensors' images from a contact description.

    The shading images of all materials are precomputed at construction, so rendering a contact is a
    window slice, one outer product for the Gaussian patch and one fused multiply-add per sensor.

    Args:
        height: Tactile image height in pixels.
        width: Tactile image width in pixels.
    """

    def __init__(self, height: int, width: int) -> None:
        if height < 8 or width < 8:
            raise ValueError(f"TactileRenderer: image size must be at least 8x8, found {height}x{width}")
        self.height, self.width = height, width
        size = 2 * max(height, width)
        self._shading = {m: shading_from_height(material_height_map(m, size)) for m in MATERIAL_NAMES}
        self._rows = np.linspace(-1.0, 1.0, height, dtype=np.float32)
        self._cols = np.linspace(-1.0, 1.0, width, dtype=np.float32)
        self.backgrounds = (sensor_background(height, width, 0), sensor_background(height, width, 1))
        self._backgrounds_float = tuple(b.astype(np.float32) for b in self.backgrounds)

    def set_backgrounds(self, jitter_left: np.ndarray, jitter_right: np.ndarray) -> None:
        """Sets this episode's no-contact frames (a per-episode illumination offset for each sensor)."""
        self.backgrounds = (
            sensor_background(self.height, self.width, 0, jitter_left),
            sensor_background(self.height, self.width, 1, jitter_right),
        )
        self._backgrounds_float = tuple(b.astype(np.float32) for b in self.backgrounds)

    def render(
        self, material: str | None, force: float, offset_u: float = 0.0, offset_v: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Renders the left and right sensor images.

        Args:
            material: The touched object's material, or None for no contact.
            force: Normalised squeeze strength in [0, 1]; 0 means no contact.
            offset_u: Where along the finger's width the object touches, in [-1, 1].
            offset_v: Where along the finger's length the object touches, in [-1, 1].

        Returns:
            Two H x W x 3 uint8 images; exact copies of the backgrounds when there is no contact.
        """
        if material is None or force <= 0.0:
            return self.backgrounds[0].copy(), self.backgrounds[1].copy()
        shading = self._shading[material]
        stiffness = MATERIALS[material]["stiffness"]
        # Softer materials spread over a larger area at a lower peak.
        sigma = 0.25 + 0.45 * np.sqrt(force) * (1.3 - stiffness)
        gain = 0.35 + 0.65 * force * (0.5 + 0.5 * stiffness)
        images = []
        for side in (0, 1):
            u = offset_u if side == 0 else -offset_u  # the right finger sees the object mirrored
            centre_r, centre_c = float(np.clip(offset_v, -1, 1)) * 0.5, float(np.clip(u, -1, 1)) * 0.5
            patch = (
                np.exp(-(((self._rows - centre_r) / sigma) ** 2))[:, None]
                * np.exp(-(((self._cols - centre_c) / sigma) ** 2))[None, :]
            )
            # The texture is fixed to the object's surface, so it slides with the contact point.
            top = int(round((0.5 - centre_r * 0.5) * self.height))
            left = int(round((0.5 - centre_c * 0.5) * self.width))
            window = shading[top : top + self.height, left : left + self.width]
            if side == 1:
                window = window[:, ::-1]
            image = self._backgrounds_float[side] + (gain * patch)[..., None] * window
            images.append(np.clip(image, 0, 255).astype(np.uint8))
        return images[0], images[1]
