"""A site's floor plan: the image under the dashboard's map, read once when the site file
loads (Pillow) and served as PNG with its placement in the site frame.

A Nav2/ROS ``map.yaml`` (map_server's format: ``image``, ``resolution``, ``origin [x, y,
yaw]``, ``negate``, ``occupied_thresh``, ``free_thresh``, ``mode``) is shown as RViz shows an
occupancy grid: each pixel's occupancy ``p = (255 - v) / 255`` (``v / 255`` when
``negate``), occupied above ``occupied_thresh`` (black), free below ``free_thresh``
(white), unknown between (grey); ``mode: raw`` keeps the grey values as they are. A plain
``image`` (a drawing of the building) is shown as it is.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rfidloc.sites import FloorPlan

#: RViz's occupancy colours: occupied, unknown, free
OCCUPIED, UNKNOWN, FREE = 0, 205, 254
#: at most this many pixels (a 64-megapixel map would be 64 MB of RGBA in the browser)
MAX_PIXELS = 16_000_000


class FloorPlanError(ValueError):
    """A floor plan that cannot be read: one line naming the field and the file."""


@dataclass(frozen=True)
class FloorPlanImage:
    """The PNG and where it lies: ``origin`` (x, y, yaw) of its lower-left pixel corner."""

    png: bytes
    width_px: int
    height_px: int
    resolution_m: float
    origin: tuple[float, float, float]
    opacity: float


def _inside(base: Path, name: str, field: str) -> Path:
    """``name`` resolved against ``base``; refused when it leaves ``base`` (no ``..``)."""
    path = (base / name).resolve()
    if not path.is_relative_to(base.resolve()):
        raise FloorPlanError(f"floor_plan.{field}: {name!r} is outside the site file's folder")
    if not path.is_file():
        raise FloorPlanError(f"floor_plan.{field}: no file {name!r} beside the site file")
    return path


def _open(path: Path, field: str) -> Any:
    from PIL import Image, UnidentifiedImageError

    Image.MAX_IMAGE_PIXELS = MAX_PIXELS
    try:
        img = Image.open(path)
        img.load()
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as exc:
        raise FloorPlanError(f"floor_plan.{field}: {path.name}: not an image ({exc})") from None
    if img.width * img.height > MAX_PIXELS:
        raise FloorPlanError(
            f"floor_plan.{field}: {path.name}: {img.width}x{img.height} pixels, at most "
            f"{MAX_PIXELS:,}"
        )
    return img


def occupancy_grey(
    grey: np.ndarray[Any, np.dtype[np.uint8]],
    *,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> np.ndarray[Any, np.dtype[np.uint8]]:
    """map_server's trinary reading of a grey image, in RViz's colours."""
    v = grey.astype(np.float64) / 255.0
    p = v if negate else 1.0 - v
    out = np.full(grey.shape, UNKNOWN, dtype=np.uint8)
    out[p > occupied_thresh] = OCCUPIED
    out[p < free_thresh] = FREE
    return out


def _nav2(base: Path, name: str) -> tuple[Any, float, tuple[float, float, float]]:
    """The map.yaml's image (as RViz shows it), resolution and origin."""
    from PIL import Image

    path = _inside(base, name, "nav2_map")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise FloorPlanError(f"floor_plan.nav2_map: {name}: not YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise FloorPlanError(f"floor_plan.nav2_map: {name}: not a map.yaml mapping")
    try:
        image_name = str(doc["image"])
        resolution = float(doc["resolution"])
        ox, oy, oyaw = (float(v) for v in doc["origin"])
        negate = bool(int(doc.get("negate", 0)))
        occupied = float(doc.get("occupied_thresh", 0.65))
        free = float(doc.get("free_thresh", 0.196))
        mode = str(doc.get("mode", "trinary"))
    except (KeyError, TypeError, ValueError) as exc:
        raise FloorPlanError(
            f"floor_plan.nav2_map: {name}: needs image, resolution and origin [x, y, yaw] ({exc})"
        ) from None
    if not resolution > 0:
        raise FloorPlanError(f"floor_plan.nav2_map: {name}: resolution must be positive")
    img = _open(_inside(path.parent, image_name, "nav2_map image"), "nav2_map")
    grey = np.asarray(img.convert("L"), dtype=np.uint8)
    if mode != "raw":
        grey = occupancy_grey(grey, negate=negate, occupied_thresh=occupied, free_thresh=free)
    return Image.fromarray(grey, mode="L"), resolution, (ox, oy, oyaw)


def load_floor_plan(spec: FloorPlan, base: Path) -> FloorPlanImage:
    """Read the plan's image beside the site file in ``base``; :class:`FloorPlanError`
    names what is wrong."""
    if spec.nav2_map is not None:
        img, resolution, origin = _nav2(base, spec.nav2_map)
    else:
        assert spec.image is not None and spec.resolution_m is not None  # the model's rule
        img = _open(_inside(base, spec.image, "image"), "image")
        resolution, origin = spec.resolution_m, spec.origin
    out = io.BytesIO()
    img.save(out, format="PNG", optimize=False)
    return FloorPlanImage(out.getvalue(), img.width, img.height, resolution, origin, spec.opacity)
