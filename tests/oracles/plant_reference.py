"""A frozen copy of the plant's former pure-Python step, the oracle its one source is checked against.

omni_sim.plant steps through one source, omni_sim._kernels.plant_step (compiled, or run by the
interpreter).  Until property tests cover the same ground, the tests keep comparing it with this
independent formulation of the same model (eq. 42-55, 80-83, the reversal model; plain float
arithmetic over lists instead of flat-array kernels).  Not part of the installed project.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from omni_model.state import RigidBodyState
from omni_sim.plant import PlantState


def reference_step(plant, state: RigidBodyState, rotor_speed_cmd: Sequence[float], dt: float,
                    disturbance: Sequence[float] | None = None) -> PlantState:
    """The former pure-Python step of ``plant`` (a Plant): what the compiled kernel was written after."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0.0 < dt <= 1.0):
        raise ValueError(f"dt = {dt!r} s; allowed range (0, 1] s")
    cmd = [float(c) for c in rotor_speed_cmd]
    if len(cmd) != plant.rotor_count:
        raise ValueError(f"rotor_speed_cmd has {len(cmd)} entries; allowed: {plant.rotor_count}")
    if not all(math.isfinite(c) for c in cmd):
        raise ValueError(f"rotor_speed_cmd = {cmd!r} is not finite; allowed range (-inf, inf) rad/s")
    columns = plant._columns
    if plant.faults:
        faulted, columns = plant._apply_faults(state, cmd)
        cmd = [float(c) for c in faulted]
    if not isinstance(state, PlantState) or state.rotor_speed_rad_s.size != plant.rotor_count \
            or len(state.motor_voltage_history_V) != plant._history_rows:
        state = plant._complete(state)
    fdx, fdy, fdz = plant._f_dist
    tdx, tdy, tdz = plant._t_dist
    if disturbance is not None:
        d = [float(x) for x in disturbance]
        if len(d) != 6 or not all(math.isfinite(x) for x in d):
            raise ValueError(f"disturbance = {disturbance!r}; allowed: 6 finite values (N, N m)")
        fdx += d[0]; fdy += d[1]; fdz += d[2]
        tdx += d[3]; tdy += d[4]; tdz += d[5]
    substeps = max(1, int(math.ceil(dt / plant._h_max - 1e-9)))
    h = dt / substeps

    px, py, pz = state.position_m.tolist()
    vx, vy, vz = state.velocity_m_s.tolist()
    q0, q1, q2, q3 = state.quaternion.tolist()
    wx, wy, wz = state.angular_velocity_rad_s.tolist()
    speeds = state.rotor_speed_rad_s.tolist()
    integral = state.motor_integral_rad.tolist()
    direction = state.rotor_direction.tolist()
    open_loop = state.rotor_open_loop.tolist()
    history = state.motor_voltage_history_V
    if isinstance(history, np.ndarray):
        history = tuple(tuple(row) for row in history.tolist())
    energy = state.energy_J
    ct = plant._ct
    cf = plant._cf
    spin = plant._spin
    inv_m = plant._inv_mass
    jx, jy, jz = plant._j
    ijx, ijy, ijz = plant._inv_j
    gz = plant._gz
    reaction = plant.params.rotor_reaction_torque

    for _ in range(substeps):
        old = speeds
        if plant._model == "motor":
            speeds, integral, direction, open_loop, history = _motor_substep(plant, 
                cmd, speeds, integral, direction, open_loop, history, h)
        elif plant._model == "perfect":
            speeds = cmd
        else:
            speeds = _first_order_substep(plant, cmd, speeds, h)
        # Wrench of the substep's mean speeds, rotor momentum and its change (eq. 54).
        fx = fy = fz = tx = ty = tz = 0.0
        hx = hy = hz = 0.0
        dhx = dhy = dhz = 0.0
        power = 0.0
        for w0, w1, (c0, c1, c2, c3, c4, c5), (s0, s1, s2) in zip(old, speeds, columns, spin):
            wm = 0.5 * (w0 + w1)
            a = wm if wm >= 0.0 else -wm
            f = cf * wm * a
            fx += f * c0; fy += f * c1; fz += f * c2
            tx += f * c3; ty += f * c4; tz += f * c5
            hx += wm * s0; hy += wm * s1; hz += wm * s2
            dw = w1 - w0
            dhx += dw * s0; dhy += dw * s1; dhz += dw * s2
            power += a * a * a
        energy += ct * power * h
        tx += tdx; ty += tdy; tz += tdz
        if reaction:
            inv_h = 1.0 / h
            tx -= dhx * inv_h; ty -= dhy * inv_h; tz -= dhz * inv_h
        fx *= inv_m; fy *= inv_m; fz *= inv_m
        ax_d = fdx * inv_m; ay_d = fdy * inv_m; az_d = fdz * inv_m + gz

        # RK4 on (p, v, q, w) with constant body force/torque and rotor momentum.
        def deriv(q0, q1, q2, q3, wx, wy, wz):
            # acceleration: R_bw(q) f/m + g (rotation of a vector by a quaternion, q may drift from unit)
            cx = 2.0 * (q2 * fz - q3 * fy)
            cy = 2.0 * (q3 * fx - q1 * fz)
            cz = 2.0 * (q1 * fy - q2 * fx)
            ax = fx + q0 * cx + (q2 * cz - q3 * cy) + ax_d
            ay = fy + q0 * cy + (q3 * cx - q1 * cz) + ay_d
            az = fz + q0 * cz + (q1 * cy - q2 * cx) + az_d
            # eq. 50: q' = 1/2 q (x) [0, w]
            dq0 = -0.5 * (q1 * wx + q2 * wy + q3 * wz)
            dq1 = 0.5 * (q0 * wx + q2 * wz - q3 * wy)
            dq2 = 0.5 * (q0 * wy + q3 * wx - q1 * wz)
            dq3 = 0.5 * (q0 * wz + q1 * wy - q2 * wx)
            # eq. 54 with diagonal J
            lx = jx * wx + hx
            ly = jy * wy + hy
            lz = jz * wz + hz
            dwx = (tx - (wy * lz - wz * ly)) * ijx
            dwy = (ty - (wz * lx - wx * lz)) * ijy
            dwz = (tz - (wx * ly - wy * lx)) * ijz
            return ax, ay, az, dq0, dq1, dq2, dq3, dwx, dwy, dwz

        hh = 0.5 * h
        a1x, a1y, a1z, d10, d11, d12, d13, e1x, e1y, e1z = deriv(q0, q1, q2, q3, wx, wy, wz)
        a2x, a2y, a2z, d20, d21, d22, d23, e2x, e2y, e2z = deriv(
            q0 + hh * d10, q1 + hh * d11, q2 + hh * d12, q3 + hh * d13, wx + hh * e1x, wy + hh * e1y, wz + hh * e1z)
        a3x, a3y, a3z, d30, d31, d32, d33, e3x, e3y, e3z = deriv(
            q0 + hh * d20, q1 + hh * d21, q2 + hh * d22, q3 + hh * d23, wx + hh * e2x, wy + hh * e2y, wz + hh * e2z)
        a4x, a4y, a4z, d40, d41, d42, d43, e4x, e4y, e4z = deriv(
            q0 + h * d30, q1 + h * d31, q2 + h * d32, q3 + h * d33, wx + h * e3x, wy + h * e3y, wz + h * e3z)
        h6 = h / 6.0
        # position: p' = v with v from the stages, exactly p += h v0 + h^2/6 (a1 + a2 + a3)
        hh6 = h * h6
        px += h * vx + hh6 * (a1x + a2x + a3x)
        py += h * vy + hh6 * (a1y + a2y + a3y)
        pz += h * vz + hh6 * (a1z + a2z + a3z)
        vx += h6 * (a1x + 2.0 * (a2x + a3x) + a4x)
        vy += h6 * (a1y + 2.0 * (a2y + a3y) + a4y)
        vz += h6 * (a1z + 2.0 * (a2z + a3z) + a4z)
        q0 += h6 * (d10 + 2.0 * (d20 + d30) + d40)
        q1 += h6 * (d11 + 2.0 * (d21 + d31) + d41)
        q2 += h6 * (d12 + 2.0 * (d22 + d32) + d42)
        q3 += h6 * (d13 + 2.0 * (d23 + d33) + d43)
        wx += h6 * (e1x + 2.0 * (e2x + e3x) + e4x)
        wy += h6 * (e1y + 2.0 * (e2y + e3y) + e4y)
        wz += h6 * (e1z + 2.0 * (e2z + e3z) + e4z)
        norm = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q0 *= norm; q1 *= norm; q2 *= norm; q3 *= norm
        if pz < 0.0:
            # The ground plane z = 0 (module docstring): an inelastic point contact at the body origin
            # that sticks (no sliding); above the ground this branch never runs.
            pz = 0.0
            if vz < 0.0:
                vz = 0.0
            vx = 0.0; vy = 0.0

    return PlantState(
        np.array((px, py, pz)), np.array((vx, vy, vz)), np.array((q0, q1, q2, q3)), np.array((wx, wy, wz)),
        np.array(speeds), np.array(integral), np.array(direction), np.array(open_loop, dtype=bool),
        np.array(history, dtype=float), state.time_s + dt, energy,
    )


def _first_order_substep(plant, cmd: list[float], speeds: list[float], h: float) -> list[float]:
    """Seed 003 dcmd (speed) / td (thrust, eq. 2) first-order models, exact over h."""
    decay = math.exp(-h / plant.params.rotor_time_constant_s)
    w_max = plant._speed_max
    cf = plant._cf
    out = []
    for c, w in zip(cmd, speeds):
        c = max(-w_max, min(w_max, c))
        if plant._model == "dcmd":
            out.append(c + (w - c) * decay)
        else:
            f_cmd = cf * c * abs(c)
            f = f_cmd + (cf * w * abs(w) - f_cmd) * decay
            out.append(math.copysign(math.sqrt(abs(f) / cf), f))
    return out

def _motor_substep(plant, cmd: list[float], speeds: list[float], integral: list[float], direction: list[float],
                   open_loop: list[bool], history: tuple, h: float):
    """One firmware tick and motor integration for every rotor (eq. 47-49, 80-83, reversal model)."""
    cu2, cu1, cu0 = plant._cu
    gain = plant._gain_true
    w_lim = plant._w_lim
    a_rev = plant._a_rev
    inv_g = plant._controller.inverse_gain
    kp = plant._kp
    ki = plant._ki
    u_max = plant._controller.max_voltage_V
    # Fig. 10 delay: applied voltage = mix of the outputs `lag` and `lag + 1` ticks ago.
    delay_ticks = plant._delay / h
    lag = int(math.floor(delay_ticks + 1e-9))
    frac = delay_ticks - lag
    if lag + 1 > len(history):  # a substep far below the nominal one: clamp to the longest delay kept
        lag, frac = len(history) - 1, 1.0
    new_speeds: list[float] = []
    new_integral: list[float] = []
    new_direction: list[float] = []
    new_open: list[bool] = []
    outputs: list[float] = []
    for i in range(len(cmd)):
        c = cmd[i]
        d = direction[i]
        ol = open_loop[i]
        z = integral[i]
        s = d * speeds[i]  # speed in the commutation direction
        if s < 0.0 and not ol:
            d = -d
            s = -s
        c_dir = 1.0 if c > 0.0 else (-1.0 if c < 0.0 else 0.0)
        ramp = False
        u = 0.0
        if c_dir == 0.0:
            ol = False  # motor off: 0 V, spins down along eq. 47
            z = 0.0
            if s < 0.0:  # switched off while passing zero in the open-loop band
                d = -d
                s = -s
        elif ol or s < w_lim or (c_dir != d and s <= w_lim):
            # Open-loop band (or in it already): ramp towards the commanded direction.
            if c_dir != d:
                d = c_dir
                s = -s
            ramp = True
        elif c_dir != d:
            z = 0.0  # reversal requested above the band: brake with 0 V
        else:
            # eq. 81 inline (MotorController.voltage, the same law; a call per rotor costs too much here)
            target = -c if c < 0.0 else c
            if target < w_lim:
                target = w_lim
            e = target - s
            z_new = z + e * h
            u = inv_g * (kp * e + ki * z_new) + ((cu2 * s + cu1) * s + cu0)
            if u > u_max:
                u = u_max
                if e <= 0.0:
                    z = z_new
            elif u < 0.0:
                u = 0.0
                if e >= 0.0:
                    z = z_new
            else:
                z = z_new
        if ramp:
            # Open-loop commutation: constant acceleration towards the commanded direction.
            ol = True
            z = 0.0
            s += a_rev * h
            if s >= w_lim:  # the ramp ends at the threshold, closed loop from the next tick
                s = w_lim
                ol = False
            a = abs(s)
            u = (cu2 * a + cu1) * a + cu0  # the equivalent voltage, for the delay line on re-entry
            outputs.append(u)
        else:
            outputs.append(u)
            # Output u_{k-lag} = history[-lag] holds (1 - frac) of the substep, u_{k-lag-1} the rest.
            if lag:
                u_applied = (1.0 - frac) * history[-lag][i] + frac * history[-lag - 1][i]
            else:
                u_applied = (1.0 - frac) * u + frac * history[-1][i]
            # Heun on W' = G (u - u_bar(W)), stops at zero (0 V cannot reverse the motor).
            f0 = gain * (u_applied - ((cu2 * s + cu1) * s + cu0))
            s1 = s + h * f0
            if s1 < 0.0:
                s1 = 0.0
            f1 = gain * (u_applied - ((cu2 * s1 + cu1) * s1 + cu0))
            s = s + 0.5 * h * (f0 + f1)
            if s < 0.0:
                s = 0.0
        new_speeds.append(d * s)
        new_integral.append(z)
        new_direction.append(d)
        new_open.append(ol)
    # The current outputs join the delay line; with lag >= 1 they act from a later tick on.
    history = history[1:] + (tuple(outputs),)
    return new_speeds, new_integral, new_direction, new_open, history
