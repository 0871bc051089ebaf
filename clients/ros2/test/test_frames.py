"""Unit tests of the frame conversion (covis_ros2/frames.py): no ROS needed.

    python3 -m unittest discover -s clients/ros2/test -p 'test_frames.py'
"""

import math
import os
import sys
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from covis_ros2.frames import (  # noqa: E402
    Extrinsic, apply, frame_names, matmul, matrix_to_quaternion, matrix_to_rpy,
    model_to_base, quaternion_to_matrix, rpy_to_matrix, transpose)

IDENTITY = (0.0, 0.0, 0.0, 1.0)
S45 = math.sqrt(0.5)


def about_y(angle):
    """Quaternion XYZW of a rotation about +Y (the model's up): a heading change."""
    return (0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2))


def rotation_vector(m):
    """The rotation vector (axis * angle) of a rotation matrix near the identity."""
    angle = math.acos(max(-1.0, min(1.0, (m[0][0] + m[1][1] + m[2][2] - 1) / 2)))
    if angle < 1e-12:
        return (0.0, 0.0, 0.0)
    k = angle / (2 * math.sin(angle))
    return (k * (m[2][1] - m[1][2]), k * (m[0][2] - m[2][0]), k * (m[1][0] - m[0][1]))


def exp_rotation(v):
    """The rotation matrix of rotation vector v."""
    angle = math.sqrt(sum(c * c for c in v))
    if angle == 0:
        return rpy_to_matrix(0, 0, 0)
    axis = [c / angle for c in v]
    s = math.sin(angle / 2)
    return quaternion_to_matrix((axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2)))


class FramesTest(unittest.TestCase):
    def assert_close(self, got, want, tol=1e-9):
        self.assertEqual(len(got), len(want))
        for g, w in zip(got, want):
            self.assertAlmostEqual(g, w, delta=tol, msg=f"{got} vs {want}")

    def test_peer_straight_ahead_is_plus_x(self):
        p = model_to_base((0.0, 0.0, -5.0), IDENTITY, (0.1, 0.2, 0.3), 0.01)
        self.assert_close(p.position, (5.0, 0.0, 0.0))
        self.assert_close(p.orientation, IDENTITY)

    def test_peer_to_the_left_is_plus_y(self):
        # The model's X is to the right: a peer 3 m to the left is at x = -3.
        p = model_to_base((-3.0, 0.0, 0.0), IDENTITY, (0.1, 0.1, 0.1), 0.01)
        self.assert_close(p.position, (0.0, 3.0, 0.0))

    def test_peer_above_is_plus_z(self):
        p = model_to_base((0.0, 2.0, 0.0), IDENTITY, (0.1, 0.1, 0.1), 0.01)
        self.assert_close(p.position, (0.0, 0.0, 2.0))

    def test_turned_left_about_model_up_is_plus_yaw(self):
        for angle in (math.pi / 2, -math.pi / 3, 0.3, 3.0):
            p = model_to_base((0.0, 0.0, -5.0), about_y(angle), (0.1, 0.1, 0.1), 0.01)
            roll, pitch, yaw = matrix_to_rpy(quaternion_to_matrix(p.orientation))
            self.assert_close((roll, pitch, yaw), (0.0, 0.0, angle))
        p = model_to_base((0.0, 0.0, -5.0), about_y(math.pi / 2), (0.1, 0.1, 0.1), 0.01)
        self.assert_close(p.orientation, (0.0, 0.0, S45, S45))

    def test_variances_follow_the_axes_and_rotation_variance_is_four_times_chordal(self):
        # Model (x right, y up, z back) variances land on (forward, left, up) = (z, x, y).
        p = model_to_base((0.0, 0.0, -5.0), IDENTITY, (0.1, 0.2, 0.3), 0.01)
        diagonal = [p.covariance[i * 6 + i] for i in range(6)]
        self.assert_close(diagonal, (0.3, 0.1, 0.2, 0.04, 0.04, 0.04))
        off = [p.covariance[i * 6 + j] for i in range(6) for j in range(6) if i != j]
        self.assert_close(off, [0.0] * 30)

    def test_camera_offset_with_a_turned_peer(self):
        # Camera 0.2 m ahead of and 0.5 m above base_link; peer's camera 5 m ahead, turned
        # 90 degrees left. Its base sits 0.2 m behind its camera, along its own heading: -y.
        e = Extrinsic((0.2, 0.0, 0.5))
        p = model_to_base((0.0, 0.0, -5.0), about_y(math.pi / 2), (0.1, 0.1, 0.1), 0.01, e)
        self.assert_close(p.position, (5.2, -0.2, 0.0))
        self.assert_close(p.orientation, (0.0, 0.0, S45, S45))
        # Not turned: the offsets cancel.
        p = model_to_base((0.0, 0.0, -5.0), IDENTITY, (0.1, 0.1, 0.1), 0.01, e)
        self.assert_close(p.position, (5.0, 0.0, 0.0))

    def test_camera_looking_left(self):
        e = Extrinsic((0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2))
        p = model_to_base((0.0, 0.0, -5.0), IDENTITY, (0.1, 0.2, 0.3), 0.01, e)
        self.assert_close(p.position, (0.0, 5.0, 0.0))
        diagonal = [p.covariance[i * 6 + i] for i in range(3)]
        self.assert_close(diagonal, (0.1, 0.3, 0.2))  # the camera's forward is base +y

    def test_covariance_is_the_first_order_propagation(self):
        """Sigma' = J Sigma J^T with J from finite differences of the pose map itself."""
        e = Extrinsic((0.3, -0.1, 0.4), (0.05, -0.2, 0.7))
        position, rotation = (0.7, 0.1, -4.0), matrix_to_quaternion(exp_rotation((0.1, 0.9, -0.2)))
        var = (0.02, 0.05, 0.09)
        rot_var = 0.003
        base = model_to_base(position, rotation, var, rot_var, e)
        r0 = quaternion_to_matrix(base.orientation)
        h = 1e-6
        columns = []
        for k in range(6):
            dp = [0.0] * 3
            dth = [0.0] * 3
            (dp if k < 3 else dth)[k % 3] = h
            moved_p = tuple(position[i] + dp[i] for i in range(3))
            moved_r = matrix_to_quaternion(matmul(exp_rotation(dth), quaternion_to_matrix(rotation)))
            moved = model_to_base(moved_p, moved_r, var, rot_var, e)
            d_pos = [(moved.position[i] - base.position[i]) / h for i in range(3)]
            d_rot = rotation_vector(matmul(quaternion_to_matrix(moved.orientation), transpose(r0)))
            columns.append(d_pos + [c / h for c in d_rot])
        sigma = list(var) + [4 * rot_var] * 3
        for i in range(6):
            for j in range(6):
                want = sum(columns[a][i] * sigma[a] * columns[a][j] for a in range(6))
                self.assertAlmostEqual(base.covariance[i * 6 + j], want, delta=1e-6,
                                       msg=f"covariance[{i}][{j}]")
        # Symmetric, and the orientation block stays isotropic.
        for i in range(6):
            for j in range(6):
                self.assertAlmostEqual(base.covariance[i * 6 + j], base.covariance[j * 6 + i])
        self.assert_close([base.covariance[i * 6 + i] for i in range(3, 6)], [4 * rot_var] * 3)

    def test_rotations_round_trip(self):
        for rpy in ((0.1, -0.2, 0.3), (0.0, 0.0, 3.1), (-1.0, 1.2, -2.5)):
            m = rpy_to_matrix(*rpy)
            self.assert_close(matrix_to_rpy(m), rpy)
            q = matrix_to_quaternion(m)
            self.assertGreaterEqual(q[3], 0.0)
            back = quaternion_to_matrix(q)
            for i in range(3):
                self.assert_close(back[i], m[i])
        self.assert_close(apply(rpy_to_matrix(0, 0, math.pi / 2), (1, 0, 0)), (0, 1, 0))

    def test_frame_names_carry_the_robot_prefix(self):
        self.assertEqual(frame_names("robot1/", "base_link", "covis_peer_{peer}", 7),
                         ("robot1/base_link", "robot1/covis_peer_7"))
        a = frame_names("robot1/", "base_link", "covis_peer_{peer}", 3)
        b = frame_names("robot2/", "base_link", "covis_peer_{peer}", 3)
        self.assertNotEqual(a[1], b[1])


if __name__ == "__main__":
    unittest.main(verbosity=2)
