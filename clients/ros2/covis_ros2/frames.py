"""From covisd's model frame to REP 103, with the camera-to-base extrinsic. Plain Python (no
ROS, no numpy), so it is unit-tested anywhere (test/test_frames.py).

covisd's pose event (docs/models.md, "Frames") is peer j's *camera* in robot i's *camera* frame,
in the model's convention: X right, Y up, -Z forward (the camera looks along -Z); a peer 5 m
straight ahead is at (0, 0, -5), a peer turned 90 degrees to the left has R_ij = +90 degrees
about +Y. REP 103 body frames are X forward, Y left, Z up. So a vector in the model frame M
becomes, in a camera body frame L with REP 103 axes,

    v_L = MODEL_TO_REP103 v_M,   MODEL_TO_REP103 = [[0, 0, -1], [-1, 0, 0], [0, 1, 0]]

(forward = -z_M, left = -x_M, up = y_M; a proper rotation). The extrinsic is the camera's pose
in base_link (REP 103 axes, `camera_to_base`: translation t_e, rotation R_e), so the model frame
sits in base_link at A = (R_A = R_e MODEL_TO_REP103, t_e). Assuming the peer's camera is mounted
as this robot's (one team, one robot type), peer j's base in robot i's base is

    T_BiBj = A T_MiMj A^-1:   R' = R_A R R_A^T,   p' = R_A p + t_e - R' t_e.

Covariance goes through the same map to first order. With errors (dp, dth) of the model's
position and of its rotation (a rotation vector about robot i's frame axes: fixed axes, as
geometry_msgs/PoseWithCovariance defines its orientation covariance), dth' = R_A dth and
dp' = R_A dp + [R' t_e]x dth', so Sigma' = J Sigma J^T with
J = [[R_A, [R' t_e]x R_A], [0, R_A]].

Rotation variance. The model predicts one number, `rotation_var`: the variance of the chordal
distance d = min(|q - q*|, |q + q*|) between predicted and true unit quaternions (the distance
upstream's loss squares). Two unit quaternions whose rotations differ by an angle theta are
2 sin(theta / 4) apart, so d ~ theta / 2 and var(theta) ~ 4 rotation_var (rad^2). The model
says nothing about how that angle splits between axes, so each of roll, pitch and yaw gets the
whole angle's variance: an isotropic 4 rotation_var I, which bounds every split (for planar
robots the error is about yaw, where the bound is tight) and is unchanged by the frame
rotation R_A.
"""

import math

#: Model frame (X right, Y up, Z back) to REP 103 axes (X forward, Y left, Z up).
MODEL_TO_REP103 = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))

#: var(rotation angle, rad^2) per unit of the model's chordal `rotation_var` (d ~ theta / 2).
ANGLE_VAR_PER_CHORDAL_VAR = 4.0


def matmul(a, b):
    """3x3 times 3x3."""
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def transpose(a):
    """The transpose of a 3x3."""
    return tuple(tuple(a[j][i] for j in range(3)) for i in range(3))


def apply(a, v):
    """3x3 times a 3-vector."""
    return tuple(sum(a[i][k] * v[k] for k in range(3)) for i in range(3))


def skew(v):
    """[v]x, the cross-product matrix: skew(v) w = v x w."""
    x, y, z = v
    return ((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0))


def quaternion_to_matrix(q):
    """The rotation matrix of a unit quaternion XYZW (normalised first)."""
    n = math.sqrt(sum(c * c for c in q))
    x, y, z, w = (c / n for c in q)
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def matrix_to_quaternion(m):
    """The unit quaternion XYZW of a rotation matrix, w >= 0 (Shepperd's method)."""
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0:
        s = 2 * math.sqrt(1 + trace)
        q = ((m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, s / 4)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2 * math.sqrt(1 + m[0][0] - m[1][1] - m[2][2])
        q = (s / 4, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s)
    elif m[1][1] > m[2][2]:
        s = 2 * math.sqrt(1 + m[1][1] - m[0][0] - m[2][2])
        q = ((m[0][1] + m[1][0]) / s, s / 4, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s)
    else:
        s = 2 * math.sqrt(1 + m[2][2] - m[0][0] - m[1][1])
        q = ((m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, s / 4, (m[1][0] - m[0][1]) / s)
    n = math.sqrt(sum(c * c for c in q))
    sign = -1.0 if q[3] < 0 else 1.0
    return tuple(sign * c / n for c in q)


def rpy_to_matrix(roll, pitch, yaw):
    """REP 103's fixed-axis roll, pitch, yaw (about X, then Y, then Z): Rz Ry Rx."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def matrix_to_rpy(m):
    """Roll, pitch, yaw of a rotation matrix (the inverse of rpy_to_matrix)."""
    return (math.atan2(m[2][1], m[2][2]),
            math.atan2(-m[2][0], math.hypot(m[2][1], m[2][2])),
            math.atan2(m[1][0], m[0][0]))


class Extrinsic:
    """The camera's pose in base_link (REP 103 axes): translation (m) and roll, pitch, yaw
    (rad) of a frame whose X is the camera's optical axis and Z its up."""

    def __init__(self, translation=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)):
        self.translation = tuple(float(v) for v in translation)
        self.rotation = rpy_to_matrix(*rpy)
        #: R_A: the model frame's axes in base_link.
        self.model_axes = matmul(self.rotation, MODEL_TO_REP103)


class BasePose:
    """A peer's base in this robot's base (REP 103): position (m), quaternion XYZW, and the
    6x6 row-major covariance of (x, y, z, rotation about X, Y, Z) in m^2, m rad, rad^2."""

    def __init__(self, position, orientation, covariance):
        self.position = position
        self.orientation = orientation
        self.covariance = covariance


def model_to_base(position, rotation, position_var, rotation_var, extrinsic=None):
    """Converts one pose event's estimate (model frame, docs/models.md) into a BasePose."""
    e = extrinsic or Extrinsic()
    ra = e.model_axes
    r_base = matmul(matmul(ra, quaternion_to_matrix(rotation)), transpose(ra))
    r_t = apply(r_base, e.translation)
    rotated = apply(ra, position)
    p_base = tuple(rotated[k] + e.translation[k] - r_t[k] for k in range(3))

    # The model's covariance is diagonal: Sigma' = sum over a of sigma_a J[:, a] J[:, a]^T.
    angle_var = ANGLE_VAR_PER_CHORDAL_VAR * float(rotation_var)
    sigma = [float(v) for v in position_var] + [angle_var] * 3
    lever = matmul(skew(r_t), ra)
    jac = [list(ra[i]) + list(lever[i]) for i in range(3)] + [[0.0] * 3 + list(ra[i])
                                                             for i in range(3)]
    cov = [sum(jac[i][a] * sigma[a] * jac[j][a] for a in range(6))
           for i in range(6) for j in range(6)]
    return BasePose(p_base, matrix_to_quaternion(r_base), cov)


def frame_names(prefix, base_frame, peer_frame, peer):
    """(parent, child) TF frame ids for `peer` as seen by this robot: both carry this robot's
    prefix, so that eight robots publishing their estimates of one another never name the same
    child frame on /tf (a TF frame has one parent)."""
    return prefix + base_frame, prefix + peer_frame.format(peer=peer)
