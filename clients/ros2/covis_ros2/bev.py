"""covisd's `bev` grid as a nav_msgs/OccupancyGrid in base_link (REP 103), with the
camera-to-base extrinsic. Plain Python (no ROS, no numpy), unit-tested anywhere
(test/test_bev.py).

The `bev` event (docs/local-api.md, "The `bev` event") is a rows x columns grid of logits in
the model's frame (x right, y up, z back, the camera at the origin), row-major, row 0 the
forward edge and column 0 the left: cell (r, c) covers x in origin_m[0] + [c, c + 1) cell_m
and z in origin_m[1] + [r, r + 1) cell_m. An OccupancyGrid is `width` cells along its own x
and `height` along its own y, cell (i, j) at data[j * width + i] covering [i, i + 1) and
[j, j + 1) resolutions from `info.origin`, a pose in the header's frame.

**Layout.** The bridge lays the grid out on the camera's REP 103 axes (x forward = -z, y left
= -x, MODEL_TO_REP103 in frames.py): grid x along forward, grid y along left, so an
OccupancyGrid cell ahead of the robot is at +x and one to its left at +y, as every ROS map
is read. Cell (i, j) is the event's row `rows - 1 - i`, column `columns - 1 - j`; `width` is
the event's `rows`, `height` its `columns`, `resolution` its `cell_m`, and the grid's (0, 0)
corner is the model's (x, z) = (origin_m[0] + columns cell_m, origin_m[1] + rows cell_m), the
rear right corner: (-3, -3) m in the camera's REP 103 axes for covisd's 60 x 60 cells of
0.1 m.

**Plane.** The grid lies in the model's x-z plane: through the camera, spanned by its optical
axis and its left. `info.origin` carries that plane into base_link through the extrinsic
exactly as the poses go (frames.py): position R_e corner + t_e, orientation R_e. With a level
camera (roll = pitch = 0) the grid is parallel to base_link's x-y plane at the camera's height
t_e.z, centred on the camera at (t_e.x, t_e.y) and turned by its yaw (an OccupancyGrid's
origin may be any pose; a camera yawed 90 degrees left puts the grid's x along base_link's
+y); a rolled or pitched camera tilts it by as much, since the model's grid is in the camera's
frame (upstream's robots carry level cameras).

**Occupancy.** A logit l is log-odds (docs/local-api.md): the cell's value is
100 sigmoid(l) = 100 / (1 + exp(-l)) rounded to the nearest integer, 0 (certainly free) to
100 (certainly occupied), 50 at l = 0. -1 (unknown) is never used for a finite logit: the
model estimates every cell, seen or not (an unseen cell is its prior, not unknown); a NaN
logit (a broken model) is -1. The mapping is a search among the 100 logits where the rounded
value steps, (k + 1/2) / 100 for k = 0..99, so it is exact and needs no exp per cell.
"""

import bisect
import math
from array import array

from covisd_client import bev_grid
from covis_ros2.frames import (MODEL_TO_REP103, Extrinsic, apply, matrix_to_quaternion,
                               quaternion_to_matrix)

#: The logits where the rounded occupancy steps from k to k + 1 (k = 0..99).
OCCUPANCY_STEPS = tuple(math.log((k + 0.5) / (99.5 - k)) for k in range(100))

#: OccupancyGrid's value of a cell whose occupancy is unknown.
UNKNOWN = -1


def occupancy(logit):
    """A logit's OccupancyGrid value: round(100 sigmoid(logit)), -1 for NaN."""
    if logit != logit:  # NaN compares unequal to itself
        return UNKNOWN
    return bisect.bisect_right(OCCUPANCY_STEPS, logit)


class BaseGrid:
    """An OccupancyGrid's geometry and data in base_link: `width` cells along the grid's x
    (forward), `height` along its y (left), `resolution` metres per cell, `origin` (the
    position of cell (0, 0)'s outer corner) and `orientation` (quaternion XYZW: the grid's axes
    in base_link), `data` an array('b') of width * height values, row j (along y) after row
    j - 1."""

    def __init__(self, width, height, resolution, origin, orientation, data):
        self.width, self.height, self.resolution = width, height, resolution
        self.origin, self.orientation, self.data = origin, orientation, data

    def cell_centre(self, i, j):
        """The centre of cell (i, j) in base_link."""
        m = quaternion_to_matrix(self.orientation)
        local = ((i + 0.5) * self.resolution, (j + 0.5) * self.resolution, 0.0)
        return tuple(o + d for o, d in zip(self.origin, apply(m, local)))


def bev_to_grid(header, payload, extrinsic=None):
    """A `bev` event (its header and payload) as a BaseGrid in base_link. Raises ValueError on
    a payload that is not the header's rows x columns f32 grid, or a frame other than covisd's
    `robot`."""
    if header.get("frame") != "robot":
        raise ValueError(f"a bev grid in frame {header.get('frame')!r}, not 'robot'")
    rows = bev_grid(header, payload)
    e = extrinsic or Extrinsic()
    n_rows, n_columns, cell = header["rows"], header["columns"], float(header["cell_m"])
    x0, z0 = (float(v) for v in header["origin_m"])
    # Cell (i, j) is row n_rows - 1 - i, column n_columns - 1 - j: grid row j (fixed j, i
    # increasing) is the event's column n_columns - 1 - j read from its last row up.
    data = array("b", [occupancy(logit) for column in reversed(list(zip(*rows)))
                       for logit in reversed(column)])
    corner = apply(MODEL_TO_REP103, (x0 + n_columns * cell, 0.0, z0 + n_rows * cell))
    origin = tuple(v + t for v, t in zip(apply(e.rotation, corner), e.translation))
    return BaseGrid(n_rows, n_columns, cell, origin, matrix_to_quaternion(e.rotation), data)
