"""Unit tests of the BEV grid conversion (covis_ros2/bev.py): no ROS needed.

    python3 -m unittest discover -s clients/ros2/test -p 'test_bev.py'
"""

import math
import os
import random
import struct
import sys
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from covisd_client import bev_cell_centre  # noqa: E402
from covis_ros2.bev import UNKNOWN, bev_to_grid, occupancy  # noqa: E402
from covis_ros2.frames import Extrinsic, apply  # noqa: E402

#: covisd's grid (docs/local-api.md, "The bev event").
HEADER = {"event": "bev", "frame": "robot", "rows": 60, "columns": 60, "cell_m": 0.1,
          "origin_m": [-3.0, -3.0], "dtype": "f32"}
FREE, OCCUPIED = -5.0, 5.0  # the oracle's logits of an unseen and a seen cell


def one_hot(header, row, column):
    """The payload of a grid free everywhere but cell (row, column)."""
    logits = [FREE] * (header["rows"] * header["columns"])
    logits[row * header["columns"] + column] = OCCUPIED
    return struct.pack(f"<{len(logits)}f", *logits)


def painted(grid):
    """The (i, j) of every cell above 50."""
    return [(k % grid.width, k // grid.width) for k, v in enumerate(grid.data) if v > 50]


def camera_point_in_base(header, row, column, extrinsic):
    """Where an event's cell centre is in base_link: the model frame's point (x, 0, z) through
    the model frame's axes and the camera's position in base_link (frames.Extrinsic)."""
    x, z = bev_cell_centre(header, row, column)
    return tuple(v + t for v, t in zip(apply(extrinsic.model_axes, (x, 0.0, z)),
                                       extrinsic.translation))


class GridTest(unittest.TestCase):
    def assert_near(self, got, want, tol=1e-9):
        self.assertEqual(len(got), len(want))
        for g, w in zip(got, want):
            self.assertAlmostEqual(g, w, delta=tol, msg=f"{got} vs {want}")

    def test_geometry_of_covisds_grid(self):
        g = bev_to_grid(HEADER, one_hot(HEADER, 0, 0))
        self.assertEqual((g.width, g.height, len(g.data)), (60, 60, 3600))
        self.assertAlmostEqual(g.resolution, 0.1)
        # The rear right corner, on base_link's axes.
        self.assert_near(g.origin, (-3.0, -3.0, 0.0))
        self.assert_near(g.orientation, (0.0, 0.0, 0.0, 1.0))

    def test_a_cell_ahead_is_plus_x_and_one_to_the_left_plus_y(self):
        # Row 0 is the forward edge: column 30's centre is x = 0.05 (right), z = -2.95.
        g = bev_to_grid(HEADER, one_hot(HEADER, 0, 30))
        self.assertEqual(painted(g), [(59, 29)])
        self.assert_near(g.cell_centre(59, 29), (2.95, -0.05, 0.0))
        # Column 0 is the left edge: row 29's centre is z = -0.05 (ahead), x = -2.95.
        g = bev_to_grid(HEADER, one_hot(HEADER, 29, 0))
        self.assertEqual(painted(g), [(30, 59)])
        self.assert_near(g.cell_centre(30, 59), (0.05, 2.95, 0.0))
        # The rear right cell is OccupancyGrid's first.
        g = bev_to_grid(HEADER, one_hot(HEADER, 59, 59))
        self.assertEqual(painted(g), [(0, 0)])
        self.assertGreater(g.data[0], 50)

    def test_every_cell_lands_where_the_event_puts_it(self):
        rng = random.Random(7)
        extrinsics = [Extrinsic(), Extrinsic((0.2, -0.1, 0.5), (0.0, 0.0, math.pi / 2)),
                      Extrinsic((0.3, 0.0, 1.2), (0.1, 0.4, -0.8))]
        for e in extrinsics:
            for _ in range(40):
                row, column = rng.randrange(60), rng.randrange(60)
                g = bev_to_grid(HEADER, one_hot(HEADER, row, column), e)
                [(i, j)] = painted(g)
                self.assert_near(g.cell_centre(i, j),
                                 camera_point_in_base(HEADER, row, column, e))

    def test_the_extrinsics_rotation_turns_and_tilts_the_grid(self):
        # A camera yawed 90 degrees left: the grid's x (the camera's forward) is base_link's +y.
        e = Extrinsic((0.2, -0.1, 0.5), (0.0, 0.0, math.pi / 2))
        g = bev_to_grid(HEADER, one_hot(HEADER, 0, 30), e)
        self.assert_near(g.cell_centre(*painted(g)[0]), (0.2 + 0.05, -0.1 + 2.95, 0.5))
        self.assert_near(g.origin, (0.2 + 3.0, -0.1 - 3.0, 0.5))
        s = math.sqrt(0.5)
        self.assert_near(g.orientation, (0.0, 0.0, s, s))
        # Pitched down 0.3 rad (REP 103: +pitch turns x towards -z): the grid dips ahead.
        e = Extrinsic((0.0, 0.0, 1.0), (0.0, 0.3, 0.0))
        g = bev_to_grid(HEADER, one_hot(HEADER, 0, 30), e)
        x, y, z = g.cell_centre(*painted(g)[0])
        self.assert_near((x, y, z), (2.95 * math.cos(0.3), -0.05, 1.0 - 2.95 * math.sin(0.3)))

    def test_a_grid_that_is_not_square(self):
        h = dict(HEADER, rows=2, columns=3, cell_m=0.25, origin_m=[-0.25, -0.5])
        g = bev_to_grid(h, one_hot(h, 0, 2))
        # width along forward (the event's rows), height along left (its columns).
        self.assertEqual((g.width, g.height, len(g.data)), (2, 3, 6))
        # The corner: model (x, z) = (-0.25 + 0.75, -0.5 + 0.5) = (0.5, 0): forward 0, left -0.5.
        self.assert_near(g.origin, (0.0, -0.5, 0.0))
        # Row 0 column 2: the front right cell, (i, j) = (1, 0).
        self.assertEqual(painted(g), [(1, 0)])
        self.assert_near(g.cell_centre(1, 0), camera_point_in_base(h, 0, 2, Extrinsic()))

    def test_occupancy_is_rounded_probability(self):
        self.assertEqual([occupancy(v) for v in (-math.inf, FREE, 0.0, OCCUPIED, math.inf)],
                         [0, 1, 50, 99, 100])
        self.assertEqual(occupancy(math.nan), UNKNOWN)
        for k in range(-4000, 4001):
            logit = k / 200 + 1e-7  # off the steps, where rounding is a tie
            want = round(100 / (1 + math.exp(-logit)))
            self.assertEqual(occupancy(logit), want, logit)
        nan = struct.pack("<f", math.nan)
        payload = one_hot(HEADER, 0, 0)
        g = bev_to_grid(HEADER, payload[:-4] + nan)  # row 59, column 59: grid cell (0, 0)
        self.assertEqual(g.data[0], UNKNOWN)
        self.assertNotIn(UNKNOWN, g.data[1:])

    def test_refuses_a_wrong_payload_or_frame(self):
        with self.assertRaises(ValueError):
            bev_to_grid(HEADER, one_hot(HEADER, 0, 0)[:-4])
        with self.assertRaises(ValueError):
            bev_to_grid(dict(HEADER, frame="map"), one_hot(HEADER, 0, 0))
        with self.assertRaises(ValueError):
            bev_to_grid(dict(HEADER, dtype="f16"), one_hot(HEADER, 0, 0))


if __name__ == "__main__":
    unittest.main()
