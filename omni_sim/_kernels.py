"""The plant's integration step (omni_sim.plant), its one source: compiled by numba, or run by the
interpreter where numba is missing.

Rigid body eq. 50-55 with the rotors' momentum, rotor thrust/drag eq. 42/44 through the wrench
map eq. 15, motors eq. 47-49 with the 1 kHz firmware eq. 80-83 and the reversal model, the
Fig. 10 delay line.  Written operation for operation like the former list-based Python step
(kept as a frozen oracle in tests/oracles/plant_reference.py), so both agree bit for bit.
Why compiled: interpreted, one 1 ms substep costs ~35 us of interpreter overhead on 3-vectors;
compiled, a whole call (several substeps) costs about as much as the Python call around it.

State layout of the flat float64 vector ``y`` (``layout(n, rows)`` gives the offsets):

    p (3) | v (3) | q (4) | w (3) | speed (n) | integral (n) | direction (n) | history (rows x n) | energy (1)

``open_loop`` is a separate bool array (n,).  The plant's ``PlantState`` fields are views of
these buffers, so a state the kernel produced goes back in without copying.

Constants ``c`` (float64), see ``C_*`` below; ``cols`` (n, 6) the efficacy-scaled columns of
the wrench map; ``spin`` (n, 3) J_rot h_i n_i.

numba is optional: :func:`load` returns None (and the plant warns once and runs these functions
uncompiled) when it cannot be imported or ``OMNI_SIM_NO_NUMBA=1`` is set.  ``cache=True``: the machine code
is stored in ``__pycache__`` so a fresh process only loads it (~0.1 s instead of ~5 s compiling).
"""

from __future__ import annotations

import math

import numpy as np

from omni_model.jit import KernelLoader

# numba is imported by load() only (the first Plant), so importing omni_sim.plant stays cheap
# for the commands and nodes that never step a plant.

MODEL_MOTOR, MODEL_PERFECT, MODEL_DCMD, MODEL_TD = 0, 1, 2, 3

# indices into the constants vector
C_H_MAX, C_INV_M, C_JX, C_JY, C_JZ, C_IJX, C_IJY, C_IJZ, C_GZ, C_CF, C_CT, C_SPEED_MAX = range(12)
C_GAIN, C_CU2, C_CU1, C_CU0, C_W_LIM, C_A_REV, C_DELAY, C_INV_G, C_KP, C_KI, C_U_MAX = range(12, 23)
C_REACTION, C_TAU_ROTOR, C_FDX, C_FDY, C_FDZ, C_TDX, C_TDY, C_TDZ = range(23, 31)
C_SIZE = 31

# status codes of the kernel
OK, BAD_COMMAND = 0, 1


def layout(n: int, rows: int) -> dict[str, int]:
    """Offsets of the fields in ``y`` for ``n`` rotors and a delay line of ``rows`` rows."""
    speed = 13
    integral = speed + n
    direction = integral + n
    history = direction + n
    energy = history + rows * n
    return {"speed": speed, "integral": integral, "direction": direction, "history": history,
            "energy": energy, "size": energy + 1}


def plant_step(y, open_loop, cmd, c, cols, spin, model, rows, dt, energy, y_out, open_out):  # pragma: no cover (compiled)
    """Advance ``y`` (and ``energy``, J) by ``dt`` into ``y_out`` / ``open_out``; returns OK or BAD_COMMAND.

    ``y``'s energy slot is ignored on input (the caller's ``energy`` counts) and set on output.
    """
    n = cmd.shape[0]
    for i in range(n):
        if not math.isfinite(cmd[i]):
            return BAD_COMMAND
    o_speed = 13
    o_int = o_speed + n
    o_dir = o_int + n
    o_hist = o_dir + n
    o_energy = o_hist + rows * n
    for k in range(y.shape[0]):
        y_out[k] = y[k]
    for i in range(n):
        open_out[i] = open_loop[i]

    h_max = c[C_H_MAX]
    substeps = max(1, int(math.ceil(dt / h_max - 1e-9)))
    h = dt / substeps
    inv_m = c[C_INV_M]
    jx = c[C_JX]; jy = c[C_JY]; jz = c[C_JZ]
    ijx = c[C_IJX]; ijy = c[C_IJY]; ijz = c[C_IJZ]
    gz = c[C_GZ]
    cf = c[C_CF]
    ct = c[C_CT]
    fdx = c[C_FDX]; fdy = c[C_FDY]; fdz = c[C_FDZ]
    tdx = c[C_TDX]; tdy = c[C_TDY]; tdz = c[C_TDZ]
    reaction = c[C_REACTION] != 0.0

    px = y[0]; py = y[1]; pz = y[2]
    vx = y[3]; vy = y[4]; vz = y[5]
    q0 = y[6]; q1 = y[7]; q2 = y[8]; q3 = y[9]
    wx = y[10]; wy = y[11]; wz = y[12]

    old = np.empty(n)
    new = np.empty(n)
    outputs = np.empty(n)
    for i in range(n):
        new[i] = y[o_speed + i]

    # first-order models (seed 003): exact decay over a substep
    decay = 0.0
    if model == MODEL_DCMD or model == MODEL_TD:
        decay = math.exp(-h / c[C_TAU_ROTOR])
    # Fig. 10 delay: applied voltage = mix of the outputs `lag` and `lag + 1` ticks ago (as the reference)
    delay_ticks = c[C_DELAY] / h
    lag = int(math.floor(delay_ticks + 1e-9))
    frac = delay_ticks - lag
    if lag + 1 > rows:
        lag = rows - 1
        frac = 1.0

    for _ in range(substeps):
        for i in range(n):
            old[i] = new[i]
        if model == MODEL_MOTOR:
            _motor_substep(cmd, new, y_out, open_out, outputs, c, n, rows, o_int, o_dir, o_hist, lag, frac, h)
        elif model == MODEL_PERFECT:
            for i in range(n):
                new[i] = cmd[i]
        else:
            w_max = c[C_SPEED_MAX]
            for i in range(n):
                cc = max(-w_max, min(w_max, cmd[i]))
                w = new[i]
                if model == MODEL_DCMD:
                    new[i] = cc + (w - cc) * decay
                else:
                    f_cmd = cf * cc * abs(cc)
                    f = f_cmd + (cf * w * abs(w) - f_cmd) * decay
                    new[i] = math.copysign(math.sqrt(abs(f) / cf), f)

        # wrench of the substep's mean speeds, rotor momentum and its change (eq. 54)
        fx = 0.0; fy = 0.0; fz = 0.0; tx = 0.0; ty = 0.0; tz = 0.0
        hx = 0.0; hy = 0.0; hz = 0.0
        dhx = 0.0; dhy = 0.0; dhz = 0.0
        power = 0.0
        for i in range(n):
            w0 = old[i]
            w1 = new[i]
            wm = 0.5 * (w0 + w1)
            a = wm if wm >= 0.0 else -wm
            f = cf * wm * a
            fx += f * cols[i, 0]; fy += f * cols[i, 1]; fz += f * cols[i, 2]
            tx += f * cols[i, 3]; ty += f * cols[i, 4]; tz += f * cols[i, 5]
            s0 = spin[i, 0]; s1 = spin[i, 1]; s2 = spin[i, 2]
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

        # RK4 on (p, v, q, w) with constant body force/torque and rotor momentum
        hh = 0.5 * h
        a1x, a1y, a1z, d10, d11, d12, d13, e1x, e1y, e1z = _deriv(
            q0, q1, q2, q3, wx, wy, wz, fx, fy, fz, ax_d, ay_d, az_d, tx, ty, tz, hx, hy, hz, jx, jy, jz, ijx, ijy, ijz)
        a2x, a2y, a2z, d20, d21, d22, d23, e2x, e2y, e2z = _deriv(
            q0 + hh * d10, q1 + hh * d11, q2 + hh * d12, q3 + hh * d13, wx + hh * e1x, wy + hh * e1y, wz + hh * e1z,
            fx, fy, fz, ax_d, ay_d, az_d, tx, ty, tz, hx, hy, hz, jx, jy, jz, ijx, ijy, ijz)
        a3x, a3y, a3z, d30, d31, d32, d33, e3x, e3y, e3z = _deriv(
            q0 + hh * d20, q1 + hh * d21, q2 + hh * d22, q3 + hh * d23, wx + hh * e2x, wy + hh * e2y, wz + hh * e2z,
            fx, fy, fz, ax_d, ay_d, az_d, tx, ty, tz, hx, hy, hz, jx, jy, jz, ijx, ijy, ijz)
        a4x, a4y, a4z, d40, d41, d42, d43, e4x, e4y, e4z = _deriv(
            q0 + h * d30, q1 + h * d31, q2 + h * d32, q3 + h * d33, wx + h * e3x, wy + h * e3y, wz + h * e3z,
            fx, fy, fz, ax_d, ay_d, az_d, tx, ty, tz, hx, hy, hz, jx, jy, jz, ijx, ijy, ijz)
        h6 = h / 6.0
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

    y_out[0] = px; y_out[1] = py; y_out[2] = pz
    y_out[3] = vx; y_out[4] = vy; y_out[5] = vz
    y_out[6] = q0; y_out[7] = q1; y_out[8] = q2; y_out[9] = q3
    y_out[10] = wx; y_out[11] = wy; y_out[12] = wz
    for i in range(n):
        y_out[o_speed + i] = new[i]
    y_out[o_energy] = energy
    return OK


def _deriv(q0, q1, q2, q3, wx, wy, wz, fx, fy, fz, ax_d, ay_d, az_d, tx, ty, tz, hx, hy, hz,
           jx, jy, jz, ijx, ijy, ijz):  # pragma: no cover (compiled)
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


def _motor_substep(cmd, speeds, y, open_loop, outputs, c, n, rows, o_int, o_dir, o_hist, lag, frac,
                   h):  # pragma: no cover (compiled)
    """One firmware tick and motor integration for every rotor, in place (Plant._motor_substep)."""
    cu2 = c[C_CU2]; cu1 = c[C_CU1]; cu0 = c[C_CU0]
    gain = c[C_GAIN]
    w_lim = c[C_W_LIM]
    a_rev = c[C_A_REV]
    inv_g = c[C_INV_G]
    kp = c[C_KP]
    ki = c[C_KI]
    u_max = c[C_U_MAX]
    last = o_hist + (rows - 1) * n  # newest row
    for i in range(n):
        cc = cmd[i]
        d = y[o_dir + i]
        ol = open_loop[i]
        z = y[o_int + i]
        s = d * speeds[i]  # speed in the commutation direction
        if s < 0.0 and not ol:
            d = -d
            s = -s
        c_dir = 1.0 if cc > 0.0 else (-1.0 if cc < 0.0 else 0.0)
        ramp = False
        u = 0.0
        if c_dir == 0.0:
            ol = False  # motor off: 0 V, spins down along eq. 47
            z = 0.0
            if s < 0.0:
                d = -d
                s = -s
        elif ol or s < w_lim or (c_dir != d and s <= w_lim):
            if c_dir != d:  # open-loop band: ramp towards the commanded direction
                d = c_dir
                s = -s
            ramp = True
        elif c_dir != d:
            z = 0.0  # reversal requested above the band: brake with 0 V
        else:
            target = -cc if cc < 0.0 else cc  # eq. 81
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
            ol = True
            z = 0.0
            s += a_rev * h
            if s >= w_lim:
                s = w_lim
                ol = False
            a = abs(s)
            u = (cu2 * a + cu1) * a + cu0  # the equivalent voltage, for the delay line on re-entry
            outputs[i] = u
        else:
            outputs[i] = u
            if lag:
                u_applied = (1.0 - frac) * y[last - (lag - 1) * n + i] + frac * y[last - lag * n + i]
            else:
                u_applied = (1.0 - frac) * u + frac * y[last + i]
            # Heun on W' = G (u - u_bar(W)), stops at zero (0 V cannot reverse the motor)
            f0 = gain * (u_applied - ((cu2 * s + cu1) * s + cu0))
            s1 = s + h * f0
            if s1 < 0.0:
                s1 = 0.0
            f1 = gain * (u_applied - ((cu2 * s1 + cu1) * s1 + cu0))
            s = s + 0.5 * h * (f0 + f1)
            if s < 0.0:
                s = 0.0
        speeds[i] = d * s
        y[o_int + i] = z
        y[o_dir + i] = d
        open_loop[i] = ol
    # the current outputs join the delay line (oldest row dropped)
    for k in range(o_hist, last):
        y[k] = y[k + n]
    for i in range(n):
        y[last + i] = outputs[i]


_JITTED = ("_deriv", "_motor_substep", "plant_step")


def warm_up() -> None:
    """Compile (or load from the cache) by stepping a dummy 1-rotor state through every model."""
    n, rows = 1, 3
    size = layout(n, rows)["size"]
    y = np.zeros(size)
    y[6] = 1.0
    c = np.zeros(C_SIZE)
    c[C_H_MAX] = 1e-3
    c[C_TAU_ROTOR] = 0.1
    c[C_CF] = 1e-6
    cols = np.zeros((n, 6))
    spin = np.zeros((n, 3))
    kernel = globals()["plant_step"]
    for model in (MODEL_MOTOR, MODEL_PERFECT, MODEL_DCMD, MODEL_TD):
        kernel(y, np.zeros(n, dtype=np.bool_), np.ones(n), c, cols, spin, model, rows, 2e-3, 0.0,
                   np.empty(size), np.empty(n, dtype=np.bool_))


# The first load() compiles (or loads from the cache) and steps a dummy state through every model, so
# compile errors surface there and the first real step is not slow; None (LOADER.error says why) if
# numba is unavailable or OMNI_SIM_NO_NUMBA=1.
LOADER = KernelLoader(globals(), _JITTED, "plant_step", "OMNI_SIM_NO_NUMBA", "plant", warm_up)
load = LOADER.load
