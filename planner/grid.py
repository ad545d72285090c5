"""Occupancy grids: loading maps, world <-> cell transforms, inflation, clearance, coarsening.

Conventions (ROS map_server): ``occ`` is a ``(rows, cols)`` bool array, True = blocked, row 0 is
the *top* row of the image. ``origin = (x, y, yaw)`` is the world pose of the lower-left corner
of the lower-left cell; world y grows upwards, so it grows as the row index falls. Cells are
addressed as ``(col, row)``, which is MovingAI's ``(x, y)``. Lengths are metres unless a name
says ``cells``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError
from numba import njit, prange

from planner.errors import ConfigError

#: Half the diagonal of a unit cell: the farthest a point of a cell lies from its centre.
HALF_CELL_DIAGONAL = math.sqrt(0.5)
_FAR_CELLS = float(2 ** 52)  # (cell indices of points further off than this are clipped to it: far outside every map, exactly)

#: MovingAI terrain letters (https://movingai.com/benchmarks/formats.html): passable for a ground
#: robot are '.', 'G' and 'S'; '@', 'O', 'T' and 'W' are not.
_MOVINGAI_FREE = frozenset(".GS")
_MOVINGAI_BLOCKED = frozenset("@OTW")

_ROS_KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}


@dataclass(frozen=True, eq=False)
class Grid:
    """An immutable occupancy grid.

    occ: Shape (rows, cols), bool, True = blocked, row 0 = top row of the image.
    resolution: metres per cell (> 0).
    origin: (x, y, yaw) world pose in metres / radians of the lower-left corner of the map.
    source: where the grid came from, used in error messages.
    """

    occ: np.ndarray
    resolution: float = 1.0
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = field(default="<array>", compare=False)
    _derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def derived(self, key, make):
        """What ``make()`` computes from this (immutable) grid, made once and kept with it for
        the grid's lifetime: the search's padded cells, smoothing frames, search workspaces."""
        hit = self._derived.get(key)
        if hit is None:
            hit = self._derived.setdefault(key, make())
        return hit

    def __post_init__(self) -> None:
        occ = np.array(self.occ, dtype=bool, copy=True)
        if occ.ndim != 2 or occ.shape[0] == 0 or occ.shape[1] == 0:
            raise ConfigError(f"{self.source}: occupancy must be a non-empty 2-D array, got shape {occ.shape}")
        occ.flags.writeable = False
        res = float(self.resolution)
        if not math.isfinite(res) or res <= 0.0:
            raise ConfigError(f"{self.source}: resolution must be a positive number of metres, got {self.resolution!r}")
        origin = tuple(float(v) for v in self.origin)
        if len(origin) == 2:
            origin = (*origin, 0.0)
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise ConfigError(f"{self.source}: origin must be [x, y] or [x, y, yaw], got {self.origin!r}")
        object.__setattr__(self, "occ", occ)
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "origin", origin)

    @classmethod
    def from_array(cls, occ, resolution: float = 1.0, origin=(0.0, 0.0), source: str = "<array>") -> Grid:
        """A grid from a bool array (True = blocked, row 0 = top row)."""
        return cls(np.asarray(occ, dtype=bool), resolution, tuple(origin), source)

    # --- shape -------------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        return self.occ.shape[0]

    @property
    def cols(self) -> int:
        return self.occ.shape[1]

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) in metres."""
        return self.cols * self.resolution, self.rows * self.resolution

    @property
    def world_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) in world metres: the box around the map's four corners."""
        w, h = self.size_m
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        xs = [ox + c * u - s * v for u, v in ((0, 0), (w, 0), (0, h), (w, h))]
        ys = [oy + s * u + c * v for u, v in ((0, 0), (w, 0), (0, h), (w, h))]
        return min(xs), min(ys), max(xs), max(ys)

    def in_bounds(self, col: int, row: int) -> bool:
        return 0 <= col < self.cols and 0 <= row < self.rows

    def is_free(self, col: int, row: int) -> bool:
        return self.in_bounds(col, row) and not self.occ[row, col]

    # --- transforms --------------------------------------------------------------------------
    def world_to_cell(self, x, y):
        """World (x, y) in metres -> (col, row) of the cell containing it (ints, or int arrays).

        Points outside the map give indices outside ``[0, cols) x [0, rows)``; check with
        ``in_bounds``.
        """
        ox, oy, yaw = self.origin
        dx, dy = np.asarray(x, dtype=float) - ox, np.asarray(y, dtype=float) - oy
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        with np.errstate(over="ignore", invalid="ignore"):  # (a point beyond any map, 1e308 m off: far outside, not a warning)
            col = np.clip(np.floor(lx / self.resolution), -_FAR_CELLS, _FAR_CELLS).astype(np.int64)
            row = self.rows - 1 - np.clip(np.floor(ly / self.resolution), -_FAR_CELLS, _FAR_CELLS).astype(np.int64)
        if col.ndim == 0:
            return int(col), int(row)
        return col, row

    def cell_to_world(self, col, row):
        """(col, row) -> world (x, y) in metres of the cell's centre (floats, or float arrays)."""
        ox, oy, yaw = self.origin
        lx = (np.asarray(col, dtype=float) + 0.5) * self.resolution
        ly = (self.rows - np.asarray(row, dtype=float) - 0.5) * self.resolution
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = ox + c * lx - s * ly, oy + s * lx + c * ly
        if np.ndim(x) == 0:
            return float(x), float(y)
        return x, y

    # --- derived grids -----------------------------------------------------------------------
    @cached_property
    def clearance_m(self) -> np.ndarray:
        """Shape (rows, cols), metres: a lower bound on the distance from each cell centre to the
        nearest point of a blocked cell or of the map edge (0 on blocked cells).

        clearance = max(0, d - 1/sqrt(2)) * resolution, d = Euclidean distance in cells between
        cell centres (the exact EDT, ``_squared_edt``); every point of a blocked cell lies within
        1/sqrt(2) cells of its centre, so the bound is conservative. Outside the map counts as
        blocked.
        """
        out = _clearance(_squared_edt(np.pad(self.occ, 1, constant_values=True)), self.occ, HALF_CELL_DIAGONAL, self.resolution)
        out.flags.writeable = False
        return out

    def with_clearance(self, clearance_m: np.ndarray) -> Grid:
        """This grid with ``clearance_m`` (Shape (rows, cols), float64, metres) given rather than
        computed: one that ``clearance_m`` made earlier for the same occupancy, kept by a caller
        that checked it is (the site's cache). Returns the grid itself."""
        arr = np.asarray(clearance_m)
        if arr.shape != self.occ.shape or arr.dtype != np.float64:
            raise ConfigError(f"{self.source}: a clearance of {arr.dtype} {arr.shape} given for a grid of {self.occ.shape}")
        if "clearance_m" not in self.__dict__:  # (where functools.cached_property keeps it)
            arr = arr.view()
            arr.flags.writeable = False
            self.__dict__["clearance_m"] = arr
        return self

    def inflate(self, radius_m: float) -> Grid:
        """The grid with every cell whose clearance is below ``radius_m`` blocked."""
        radius_m = float(radius_m)
        if not math.isfinite(radius_m) or radius_m < 0.0:
            raise ConfigError(f"{self.source}: inflation radius must be >= 0 m, got {radius_m!r}")
        if radius_m == 0.0:
            return self
        return Grid(self.occ | (self.clearance_m < radius_m), self.resolution, self.origin, self.source)

    def coarsen(self, planning_resolution: float, blocked_if: str = "any") -> Grid:
        """A grid at ``planning_resolution`` metres per cell (an integer multiple of this grid's).

        blocked_if="any" (conservative, for planning): a coarse cell is blocked if any source cell
        under it is, or if it hangs over the map edge. "all" (optimistic, for estimates): blocked
        only if every source cell under it is; it keeps every connection of the fine grid.
        The lower-left corner (the origin) stays where it is."""
        if blocked_if not in ("any", "all"):
            raise ConfigError(f"{self.source}: blocked_if must be 'any' or 'all', got {blocked_if!r}")
        k_float = float(planning_resolution) / self.resolution
        k = int(round(k_float))
        if k < 1 or abs(k_float - k) > 1e-6:
            raise ConfigError(
                f"{self.source}: planning_resolution {planning_resolution} m must be an integer multiple "
                f"of the map resolution {self.resolution} m"
            )
        if k == 1:
            return self
        rows_c, cols_c = -(-self.rows // k), -(-self.cols // k)
        padded = np.ones((rows_c * k, cols_c * k), dtype=bool)
        padded[rows_c * k - self.rows :, : self.cols] = self.occ  # pad at the top and the right
        blocks = padded.reshape(rows_c, k, cols_c, k)
        coarse = blocks.any(axis=(1, 3)) if blocked_if == "any" else blocks.all(axis=(1, 3))
        return Grid(coarse, self.resolution * k, self.origin, self.source)

    @cached_property
    def digest(self) -> str:
        """SHA-256 over shape, resolution, origin and occupancy: identifies the map in records."""
        h = hashlib.sha256()
        h.update(np.array(self.occ.shape, dtype="<i8").tobytes())
        h.update(np.array([self.resolution, *self.origin], dtype="<f8").tobytes())
        h.update(np.packbits(self.occ).tobytes())
        return h.hexdigest()


# --- loading -----------------------------------------------------------------------------------
def load_map(path, unknown: str = "blocked") -> Grid:
    """Load a ROS map_server YAML map (image PGM/PNG) or a MovingAI ``.map`` file.

    unknown: "blocked" (default) or "free": what ROS-map cells between the thresholds become.
    Raises ConfigError naming the file and the problem.
    """
    path = Path(path)
    if unknown not in ("blocked", "free"):
        raise ConfigError(f"{path}: unknown must be 'blocked' or 'free', got {unknown!r}")
    if not path.is_file():
        raise ConfigError(f"{path}: map file not found")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return _load_ros(path, unknown == "free")
    if suffix == ".map":
        return _load_movingai(path)
    raise ConfigError(f"{path}: unsupported map type {suffix!r} (expected a ROS .yaml or a MovingAI .map)")


def _load_movingai(path: Path) -> Grid:
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a MovingAI map (non-ASCII byte at offset {exc.start})") from None
    header: dict[str, str] = {}
    i = 0
    while i < len(lines) and lines[i].strip() != "map":
        parts = lines[i].split()
        if len(parts) != 2 or parts[0] not in ("type", "height", "width"):
            raise ConfigError(f"{path}:{i + 1}: bad MovingAI header line {lines[i]!r} (expected type/height/width, then 'map')")
        header[parts[0]] = parts[1]
        i += 1
    if i == len(lines):
        raise ConfigError(f"{path}: MovingAI header has no 'map' line")
    for key in ("type", "height", "width"):
        if key not in header:
            raise ConfigError(f"{path}: MovingAI header lacks {key!r}")
    try:
        rows, cols = int(header["height"]), int(header["width"])
    except ValueError:
        raise ConfigError(f"{path}: MovingAI height/width must be integers, got {header['height']!r}/{header['width']!r}") from None
    if rows <= 0 or cols <= 0:
        raise ConfigError(f"{path}: MovingAI height and width must be positive, got {rows} x {cols}")
    body = lines[i + 1 :]
    while body and not body[-1].strip():
        body.pop()
    if len(body) != rows:
        raise ConfigError(f"{path}: header says height {rows} but the map has {len(body)} rows")
    occ = np.empty((rows, cols), dtype=bool)
    for r, line in enumerate(body):
        if len(line) != cols:
            raise ConfigError(f"{path}:{i + 2 + r}: row {r} has {len(line)} cells, header says width {cols}")
        bad = set(line) - _MOVINGAI_FREE - _MOVINGAI_BLOCKED
        if bad:
            raise ConfigError(f"{path}:{i + 2 + r}: unknown terrain character(s) {sorted(bad)!r}")
        occ[r] = [ch in _MOVINGAI_BLOCKED for ch in line]
    return Grid(occ, 1.0, (0.0, 0.0, 0.0), str(path))


def _number(path: Path, meta: dict, key: str, default=None) -> float:
    value = meta.get(key, default)
    if value is None:
        raise ConfigError(f"{path}: missing key {key!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{path}: {key} must be a number, got {value!r}")
    return float(value)


def _load_ros(path: Path, unknown_free: bool) -> Grid:
    try:
        meta = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"{path}: a ROS map YAML must be a mapping with image, resolution, origin")
    extra = set(meta) - _ROS_KEYS
    if extra:
        raise ConfigError(f"{path}: unknown key(s) {sorted(extra)} (allowed: {sorted(_ROS_KEYS)})")
    image = meta.get("image")
    if not isinstance(image, str) or not image:
        raise ConfigError(f"{path}: missing key 'image' (the PGM/PNG file of the map)")
    resolution = _number(path, meta, "resolution")
    if resolution <= 0.0:
        raise ConfigError(f"{path}: resolution must be > 0 m/cell, got {resolution}")
    origin = meta.get("origin")
    if (
        not isinstance(origin, list)
        or len(origin) not in (2, 3)
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)
    ):
        raise ConfigError(f"{path}: origin must be [x, y, yaw] in metres/radians, got {origin!r}")
    occupied = _number(path, meta, "occupied_thresh", 0.65)
    free = _number(path, meta, "free_thresh", 0.196)
    for key, value in (("occupied_thresh", occupied), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"{path}: {key} must be within [0, 1], got {value}")
    if free >= occupied:
        raise ConfigError(f"{path}: free_thresh ({free}) must be below occupied_thresh ({occupied})")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise ConfigError(f"{path}: negate must be 0 or 1, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise ConfigError(f"{path}: mode must be trinary, scale or raw, got {mode!r}")

    image_path = (path.parent / image) if not Path(image).is_absolute() else Path(image)
    if not image_path.is_file():
        raise ConfigError(f"{path}: image {image!r} not found (looked for {image_path})")
    try:
        with Image.open(image_path) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                pixels = np.asarray(im, dtype=np.float64) / 257.0  # 16-bit -> 0..255
            elif im.mode in ("L", "1", "P"):
                pixels = np.asarray(im.convert("L"))  # (uint8: classified through a table of its 256 values)
            else:  # ROS averages the colour channels
                pixels = np.asarray(im.convert("RGB"), dtype=np.float64).mean(axis=2)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot read image {image_path}: {exc}") from None

    def classify(v):
        if mode == "raw":
            blocked = v >= occupied * 100.0
            unknown = (v > 100.0) | ((v > free * 100.0) & ~blocked)
            blocked &= v <= 100.0
        else:
            p = v / 255.0 if negate else (255.0 - v) / 255.0
            blocked = p > occupied
            unknown = ~blocked & ~(p < free)
        return blocked if unknown_free else blocked | unknown

    if pixels.dtype == np.uint8:
        blocked = classify(np.arange(256, dtype=np.float64))[pixels]
    else:
        blocked = classify(pixels)
    return Grid(blocked, resolution, tuple(float(v) for v in origin), str(path))


def save_ros_map(grid: Grid, yaml_path, image_name: str | None = None) -> Path:
    """Write ``grid`` as a ROS map_server map: a binary PGM (0 = blocked, 254 = free) beside a
    YAML file. Returns the YAML path. Written to temporary names first, then renamed, so a
    failure leaves no half-written map."""
    yaml_path = Path(yaml_path)
    image_name = image_name or yaml_path.with_suffix(".pgm").name
    image_path = yaml_path.parent / image_name
    pixels = np.where(grid.occ, 0, 254).astype(np.uint8)
    meta = {
        "image": image_name,
        "mode": "trinary",
        "resolution": grid.resolution,
        "origin": list(grid.origin),
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    tmp_img, tmp_yaml = image_path.with_name(image_path.name + ".tmp"), yaml_path.with_name(yaml_path.name + ".tmp")
    try:
        Image.fromarray(pixels, mode="L").save(tmp_img, format="PPM")
        tmp_yaml.write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
        tmp_img.replace(image_path)
        tmp_yaml.replace(yaml_path)
    finally:
        tmp_img.unlink(missing_ok=True)
        tmp_yaml.unlink(missing_ok=True)
    return yaml_path


@njit(cache=True, parallel=True)
def _squared_edt(blocked):
    """Squared Euclidean distance in cells from each cell centre to the nearest blocked cell's
    (exact: integers), by Felzenszwalb and Huttenlocher's two passes, the rows and the columns
    in parallel; every row and column must hold a blocked cell (pad the border). The same
    numbers as scipy's ``distance_transform_edt`` squared (tested), 3x faster on two cores."""
    rows, cols = blocked.shape
    big = float(rows * rows + cols * cols)
    f = np.empty((rows, cols))
    width = 64  # columns swept together, row by row (memory in order, not one column at a time)
    for b in prange((cols + width - 1) // width):  # along each column: the distance to the nearest blocked cell
        c0 = b * width
        c1 = min(cols, c0 + width)
        d = np.full(c1 - c0, big)
        for r in range(rows):
            for c in range(c0, c1):
                if blocked[r, c]:
                    d[c - c0] = 0.0
                elif d[c - c0] < big:
                    d[c - c0] += 1.0
                f[r, c] = d[c - c0]
        d[:] = big
        for r in range(rows - 1, -1, -1):
            for c in range(c0, c1):
                if blocked[r, c]:
                    d[c - c0] = 0.0
                elif d[c - c0] < big:
                    d[c - c0] += 1.0
                if d[c - c0] < f[r, c]:
                    f[r, c] = d[c - c0]
    out = np.empty((rows, cols))
    for r in prange(rows):  # along each row: the lower envelope of the parabolas f + (c - k)^2
        g = np.empty(cols)
        for c in range(cols):
            g[c] = f[r, c] * f[r, c] if f[r, c] < big else big * big
        v = np.empty(cols, dtype=np.int64)
        z = np.empty(cols + 1)
        k = 0
        v[0] = 0
        z[0] = -np.inf
        z[1] = np.inf
        for q in range(1, cols):
            s = ((g[q] + q * q) - (g[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
            while s <= z[k]:
                k -= 1
                s = ((g[q] + q * q) - (g[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
            k += 1
            v[k] = q
            z[k] = s
            z[k + 1] = np.inf
        k = 0
        for c in range(cols):
            while z[k + 1] < c:
                k += 1
            out[r, c] = (c - v[k]) * (c - v[k]) + g[v[k]]
    return out


@njit(cache=True, parallel=True)
def _clearance(d2, occ, half, resolution):
    """max(0, sqrt(d2) - half) * resolution inside the one-cell border of ``d2``, 0 on ``occ``."""
    rows, cols = occ.shape
    out = np.empty((rows, cols))
    for r in prange(rows):
        for c in range(cols):
            out[r, c] = 0.0 if occ[r, c] else max(math.sqrt(d2[r + 1, c + 1]) - half, 0.0) * resolution
    return out
