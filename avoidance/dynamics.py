"""Compiled dynamics and RK4 prediction kernels (numba).

Every model's state starts with position p (3, m) and velocity v (3, m/s), in the heading frame
of the filter (ENU axes rotated by the vehicle's yaw, eq. 4.6). A dynamics kernel has the
signature ``f(x, u, params, dx_out)`` and writes dx/dt into ``dx_out``.
"""

from __future__ import annotations

import math
import types
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from avoidance.jit import FASTMATH, compile_tagged, kernel_stamp, kernel_tag, stable_uuids


@njit(cache=True, fastmath=FASTMATH)
def ardrone_f(x: np.ndarray, u: np.ndarray, prm: np.ndarray, dx: np.ndarray) -> None:
    """Eq. 4.1-4.4 with the thrust held against gravity: x = (p, v, r, w), u = (vz, roll, pitch).
    prm[7:10]: a constant acceleration of the air and the model's error (heading frame, m/s^2;
    zero but for a filter told it: SafetyFilter.set_disturbance)."""
    kdrag = prm[0]
    kp1 = prm[1]
    kp2 = prm[2]
    kd = prm[3]
    kp3 = prm[4]
    g = prm[5]
    rx = x[6]
    ry = x[7]
    rz = x[8]
    th2 = rx * rx + ry * ry + rz * rz
    # Rodrigues: third column of exp([r]); a = sin(th)/th, b = (1-cos(th))/th^2, by their
    # series below 0.7 rad (error under 1e-9, and 3 times cheaper than sin and cos)
    if th2 < 0.5:
        a = 1.0 - th2 / 6.0 * (1.0 - th2 / 20.0 * (1.0 - th2 / 42.0 * (1.0 - th2 / 72.0)))
        b = 0.5 - th2 / 24.0 * (1.0 - th2 / 30.0 * (1.0 - th2 / 56.0 * (1.0 - th2 / 90.0)))
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    c0 = a * ry + b * rz * rx
    c1 = -a * rx + b * rz * ry
    c2 = 1.0 - b * (rx * rx + ry * ry)
    # eq. 4.2 with thrust g + k_p1 (u1 - vz) (the printed form lacks the gravity term); with
    # tilt compensation (prm[6] = 1) it is divided by cos(tilt), as the AR.Drone holds height
    thrust = g + kp1 * (u[0] - x[5])
    if prm[6] > 0.0:
        thrust /= max(c2, 0.5)
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = -kdrag * x[3] + thrust * c0 + prm[7]
    dx[4] = -kdrag * x[4] + thrust * c1 + prm[8]
    dx[5] = -kdrag * x[5] + thrust * c2 - g + prm[9]
    dx[6] = x[9]  # eq. 4.3
    dx[7] = x[10]
    dx[8] = x[11]
    dx[9] = kp2 * (u[1] - rx) - kd * x[9]  # eq. 4.4
    dx[10] = kp2 * (u[2] - ry) - kd * x[10]
    dx[11] = -kp3 * x[11]


# ArduPilot's CORNER_ACCELERATION_RATIO (AP_Math/control.cpp shape_vel_accel_xy): the share
# of the acceleration limit kept for the part of the correction across the commanded velocity
CORNER_ACCEL_RATIO = 1.0 / math.sqrt(2.0)
# below this commanded horizontal speed (m/s) the ArduCopter shaping fades into the plain
# clip it uses for a zero command, so the path stays continuous in the input
CORNER_FADE_M_S = 0.2


@njit(cache=True, fastmath=FASTMATH)
def velocity_f(x: np.ndarray, u: np.ndarray, prm: np.ndarray, dx: np.ndarray) -> None:
    """First-order velocity tracking: dv/dt = (u - v)/T, its norm clipped to a_max; plus
    prm[2:5], a constant acceleration of the air and the model's error (heading frame, m/s^2,
    not limited by the loop's a_max; zero but for a filter told it).

    prm[5] = 1 (VelocityParams.shaping "arducopter"): the horizontal and vertical loops are
    apart, as ArduCopter's position controller has them (shape_vel_accel_xy, _z): vertically
    the correction is clipped to prm[6]; horizontally, once the correction saturates, its
    size follows the square-root controller (gain 1/T, jerk a_max/T) and the limit is shared
    as ArduCopter shares it: the part across the commanded velocity keeps up to a_max/sqrt(2)
    and the part along it what is left. So a vehicle told to reverse at speed first kills
    the velocity across the new command, faster than a plain clip would (a wall it slid
    along comes nearer: README, "Braking across the command")."""
    inv_t = 1.0 / prm[0]
    amax = prm[1]
    a0 = (u[0] - x[3]) * inv_t
    a1 = (u[1] - x[4]) * inv_t
    a2 = (u[2] - x[5]) * inv_t
    if prm[5] < 0.5:
        n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if n > amax:
            s = amax / n
            a0 *= s
            a1 *= s
            a2 *= s
    else:
        amax_z = prm[6]
        if a2 > amax_z:
            a2 = amax_z
        elif a2 < -amax_z:
            a2 = -amax_z
        nh = math.sqrt(a0 * a0 + a1 * a1)
        if nh > amax:
            # the square-root controller's size for this velocity error
            err = nh * prm[0]
            m = math.sqrt(2.0 * amax * inv_t * (err - 0.5 * amax * prm[0]))
            r0 = a0 * (m / nh)
            r1 = a1 * (m / nh)
            # the plain clip (ArduCopter's for a zero command)
            c0 = a0 * (amax / nh)
            c1 = a1 * (amax / nh)
            nu = math.sqrt(u[0] * u[0] + u[1] * u[1])
            w = nu / CORNER_FADE_M_S
            if w > 1.0:
                w = 1.0
            k0 = c0
            k1 = c1
            if nu > 0.0:
                e0 = u[0] / nu
                e1 = u[1] / nu
                along = e0 * r0 + e1 * r1
                x0 = r0 - e0 * along
                x1 = r1 - e1 * along
                cross2 = x0 * x0 + x1 * x1
                if along * along > cross2:
                    lim = CORNER_ACCEL_RATIO * amax
                    if cross2 > lim * lim:
                        f = lim / math.sqrt(cross2)
                        x0 *= f
                        x1 *= f
                        cross2 = lim * lim
                    top = math.sqrt(max(amax * amax - cross2, 0.0))
                    if along > top:
                        along = top
                    elif along < -top:
                        along = -top
                    k0 = x0 + e0 * along
                    k1 = x1 + e1 * along
            a0 = w * k0 + (1.0 - w) * c0
            a1 = w * k1 + (1.0 - w) * c1
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = a0 + prm[2]
    dx[4] = a1 + prm[3]
    dx[5] = a2 + prm[4]


_INTEGRATORS: dict[str, Integrators] = {}


def integrators_for(f: Any, n_x: int | None = None) -> Integrators:
    """The RK4 integrators compiled for the dynamics kernel f (made once per kernel and state
    size). n_x: the model's number of states, when its class knows it (the integration is
    then compiled for that size, about twice as fast); None: read from each call's state."""
    tag = kernel_tag(f) + (f"_n{n_x}" if n_x else "")
    if tag not in _INTEGRATORS:
        _INTEGRATORS[tag] = _make_integrators(f, tag, n_x or 0)
    return _INTEGRATORS[tag]


def _make_integrators(f: Any, tag: str, n_fixed: int = 0) -> Integrators:
    """RK4 integrators compiled for one dynamics kernel f.

    The kernel is bound at compile time: passing a jitted function as an argument instead
    costs about 40 microseconds of dispatch per call, ten times the integration itself. It is
    inlined into the integration (numba's inline="always" on its Python function), and with
    the state size n_fixed known (> 0) the loops have constant bounds: LLVM then keeps the
    state in registers across the kernel's four calls a step. A velocity vehicle's 140-step
    path took 23 us before, 10 us so (the AR.Drone's 21 us, 13 us); the arithmetic is the
    same, operation for operation, so the paths are too, bit for bit.
    """
    stamp = kernel_stamp(f)
    stable_uuids(stamp, f)
    # the kernel's inlined twin: its UUID (pickled into the cache key of the closures that
    # call it) carries the kernel's stamp, so an edited kernel is compiled anew
    py = getattr(f, "py_func", f)
    twin = types.FunctionType(
        py.__code__, py.__globals__, py.__name__, py.__defaults__, py.__closure__
    )
    twin.__qualname__ = f"{tag}.kernel"  # (a UUID of its own: not the kernel's)
    fi = njit(inline="always", fastmath=FASTMATH)(twin)
    stable_uuids(stamp, fi)

    def rk4_into(x0, u, prm, dt, n_steps, pos, vel):
        """Integrate with RK4 and write p, v at every step into pos/vel (n_steps+1, 3)."""
        n = x0.shape[0] if n_fixed == 0 else n_fixed
        if x0.shape[0] != n:
            raise ValueError("rk4: the state has not the model's number of states")
        buf = np.empty((6, n))
        x = buf[0]
        k1 = buf[1]
        k2 = buf[2]
        k3 = buf[3]
        k4 = buf[4]
        xt = buf[5]
        for i in range(n):
            x[i] = x0[i]
        for j in range(3):
            pos[0, j] = x[j]
            vel[0, j] = x[3 + j]
        for s in range(n_steps):
            fi(x, u, prm, k1)
            for i in range(n):
                xt[i] = x[i] + 0.5 * dt * k1[i]
            fi(xt, u, prm, k2)
            for i in range(n):
                xt[i] = x[i] + 0.5 * dt * k2[i]
            fi(xt, u, prm, k3)
            for i in range(n):
                xt[i] = x[i] + dt * k3[i]
            fi(xt, u, prm, k4)
            for i in range(n):
                x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            for j in range(3):
                pos[s + 1, j] = x[j]
                vel[s + 1, j] = x[3 + j]
        return x.copy()

    rk4_into = compile_tagged(rk4_into, tag, stamp, fast=True)

    def gradients_into(x0, u, prm, dt, k_max, h, pos, vel, gp, gv):
        """Forward-difference sensitivities of p and v to each input at steps 0..k_max, given
        the nominal path pos, vel of input u, written into gp, gv (>= k_max+1, 3, m):
        gp[k] = d p(t_k) / d u and gv[k] = d v(t_k) / d u (eq. 3.7, numerical
        differentiation). The paths are integrated forward, so the steps up to k_max come out
        the same whatever the path's length."""
        m = u.shape[0]
        pp = np.empty((k_max + 1, 3))
        vp = np.empty((k_max + 1, 3))
        up = u.copy()
        for j in range(m):
            up[j] = u[j] + h[j]
            rk4_into(x0, up, prm, dt, k_max, pp, vp)
            up[j] = u[j]
            inv = 1.0 / h[j]
            for k in range(k_max + 1):
                for i in range(3):
                    gp[k, i, j] = (pp[k, i] - pos[k, i]) * inv
                    gv[k, i, j] = (vp[k, i] - vel[k, i]) * inv

    gradients_into = compile_tagged(gradients_into, tag, stamp)

    def gradients(x0, u, prm, dt, n_steps, h, pos, vel):
        """gradients_into for every step: gp (K+1, 3, m), gv (K+1, 3, m), with K = n_steps."""
        m = u.shape[0]
        gp = np.empty((n_steps + 1, 3, m))
        gv = np.empty((n_steps + 1, 3, m))
        gradients_into(x0, u, prm, dt, n_steps, h, pos, vel, gp, gv)
        return gp, gv

    gradients = compile_tagged(gradients, tag, stamp)

    def sensitivity(x0, u, prm, dt, n_steps, h):
        """Nominal path and its sensitivities: pos (K+1,3), vel (K+1,3), gp, gv (K+1,3,m)."""
        pos = np.empty((n_steps + 1, 3))
        vel = np.empty((n_steps + 1, 3))
        rk4_into(x0, u, prm, dt, n_steps, pos, vel)
        gp, gv = gradients(x0, u, prm, dt, n_steps, h, pos, vel)
        return pos, vel, gp, gv

    sensitivity = compile_tagged(sensitivity, tag, stamp)

    def path(x0, u, prm, dt, n_steps):
        """Nominal path only: pos (K+1,3), vel (K+1,3)."""
        pos = np.empty((n_steps + 1, 3))
        vel = np.empty((n_steps + 1, 3))
        rk4_into(x0, u, prm, dt, n_steps, pos, vel)
        return pos, vel

    path = compile_tagged(path, tag, stamp)

    def advance(x0, u, prm, dt, n_steps):
        """The state after n_steps RK4 steps of dt (n_x,)."""
        pos = np.empty((n_steps + 1, 3))
        vel = np.empty((n_steps + 1, 3))
        return rk4_into(x0, u, prm, dt, n_steps, pos, vel)

    advance = compile_tagged(advance, tag, stamp)
    return Integrators(sensitivity, gradients, path, advance, rk4_into, gradients_into, tag, stamp)


class Integrators(NamedTuple):
    """The compiled RK4 integrators of one dynamics kernel (see _make_integrators)."""

    sensitivity: Any
    gradients: Any
    path: Any
    advance: Any
    rk4_into: Any
    gradients_into: Any
    tag: str  # kernel_tag of the dynamics kernel: part of every closure's name
    stamp: str  # kernel_stamp of its source file: part of every closure's UUID
