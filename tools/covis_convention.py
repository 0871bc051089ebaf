"""The frame convention of covis, and the adapter that maps upstream CoViS-Net's onto it.

covis (docs/models.md): pose(x_i, x_j) gives peer j in robot i's frame,
    p_ij = R_i^-1 (p_j - p_i),   R_ij = R_i^-1 R_j.

Upstream (train/train.py, loss_function): msg(x_i, x_j) is trained with x_i the sink and x_j the
source of a graph edge, against the labels
    pos = R_src^-1 (p_src - p_sink),   rot = q_src * q_sink^-1   (roma, XYZW)
i.e. msg(a, b) = (R_b^-1 (p_b - p_a), R_b R_a^-1).

So covis's pose(x_i = own, x_j = peer) = adapt(msg(peer, own)), where adapt negates the position
(R_i^-1 (p_i - p_j) = -p_ij) and conjugates the quaternion (R_i R_j^-1 is the inverse of
R_i^-1 R_j for rotations about one axis, which is what planar robots have; for general 3-D
rotations the two differ). Conjugating q = (x, y, z, w) to (-x, -y, -z, w) is the similarity
A -> D A D with D = diag(-1, -1, -1, 1) on the symmetric matrix whose smallest-eigenvalue
eigenvector is q, which flips exactly the entries A[3,0], A[3,1], A[3,2]: raw[9], raw[12],
raw[14] in the column-by-column lower-triangle order. Everything else is unchanged, and the
variances (raw[3:6], raw[16]) are invariant under the swap.
"""

RAW_LEN = 17

#: Index of A[row][col] (row >= col) in raw[6:16] + 6.
LOWER_INDEX = {rc: 6 + k for k, rc in enumerate((r, c) for c in range(4) for r in range(c, 4))}

#: Multiply upstream's raw output of msg(peer, own) by this to get covis's raw for (own, peer).
UPSTREAM_TO_COVIS_RAW_SIGN = [
    -1.0 if k in (0, 1, 2, LOWER_INDEX[(3, 0)], LOWER_INDEX[(3, 1)], LOWER_INDEX[(3, 2)]) else 1.0
    for k in range(RAW_LEN)
]

#: Upstream's first argument (the sink) is covis's second (the peer), and vice versa.
UPSTREAM_ARGUMENTS_SWAPPED = True
