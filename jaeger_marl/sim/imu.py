"""The IMU's readings at the state a policy step ends in.

``mujoco.rollout`` records each substep's sensors as ``mj_step`` computes them: in its forward
pass, before integrating, so the last record describes the state one substep earlier than the
state itself. The gyro and velocimeter follow from that final state directly (the free joint's
velocities), which keeps the observation's base velocities at the same instant as its joints.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def velocimeter(quat, lin_vel_world, ang_vel, site_pos, out):
    """Linear velocity of the IMU site in the base frame, as MuJoCo's velocimeter reads it:
    R^T v + omega x r, for base orientation ``quat`` (wxyz), base-origin velocity ``lin_vel_world``
    (world frame), angular velocity ``ang_vel`` (base frame) and site offset ``site_pos`` (base
    frame), one row per world; written into ``out``."""
    rx, ry, rz = site_pos[0], site_pos[1], site_pos[2]
    for w in range(quat.shape[0]):
        qw, qx, qy, qz = quat[w, 0], quat[w, 1], quat[w, 2], quat[w, 3]
        vx, vy, vz = lin_vel_world[w, 0], lin_vel_world[w, 1], lin_vel_world[w, 2]
        ox, oy, oz = ang_vel[w, 0], ang_vel[w, 1], ang_vel[w, 2]
        # R^T v, R the rotation of the unit quaternion (columns of R dotted with v)
        out[w, 0] = ((1 - 2 * (qy * qy + qz * qz)) * vx + 2 * (qx * qy + qw * qz) * vy
                     + 2 * (qx * qz - qw * qy) * vz + oy * rz - oz * ry)
        out[w, 1] = (2 * (qx * qy - qw * qz) * vx + (1 - 2 * (qx * qx + qz * qz)) * vy
                     + 2 * (qy * qz + qw * qx) * vz + oz * rx - ox * rz)
        out[w, 2] = (2 * (qx * qz + qw * qy) * vx + 2 * (qy * qz - qw * qx) * vy
                     + (1 - 2 * (qx * qx + qy * qy)) * vz + ox * ry - oy * rx)
