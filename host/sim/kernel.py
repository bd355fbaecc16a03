"""Compiled time-stepping of the robot's mechanics, servos and sensor chain (Numba, SI units throughout).

Why Numba: the mechanics is a sequential ODE with non-smooth friction, slack and contact states, so it
cannot be vectorised over time with NumPy; compiled to machine code it runs a 0.5 ms step in well under
a microsecond, which is what the >=1000x real-time target needs, with no C build step for users.

Model (one sub-segment per pair of neighbouring guide disks, all sizes fixed at compile time of the call):
  * the backbone is one or more segments of equal numbers of sub-segments; each tendon ends at the last disk of
    its segment (running through every sub-segment up to it), so a distal segment's tendons run through the proximal
    segment's guides: they bend it, rub along the whole path and shorten both segments (the coupling of
    multi-segment tendon robots, e.g. Rao et al., Front. Robot. AI 2021). One segment is the paper's robot,
    computed with exactly its arithmetic;
  * each sub-segment is a constant-curvature arc with a 2-D bending vector b_j (rad), driven by
    r * sum_i T_distal_i * d_i, resisted by a stiffening elastic moment, an elasto-plastic slider
    (directional hysteresis), a Maxwell viscoelastic branch (speed dependence, relaxation after stops)
    and damping; inertia is the diagonal of the mass matrix taken about each sub-segment's pivot;
  * each tendon has a proximal (servo side, where the gauge sits) and a distal (in-robot) elastic section
    joined at the guides by a capstan friction element with stick/slip and viscous slip; tension is
    never negative (slack); the backbone shortens quasi-statically under the sum of distal tensions;
  * servos: pulse read once per frame after a command delay, proportional position loop with deadband,
    load-dependent speed limit (stall at the holding torque), travel limits, gear backlash;
  * external loads (tip force, contacts with a tube or planes) and gravity enter as exact generalized
    forces (the closed-form derivative of the arc kinematics);
  * sensor: gain and offset errors, slow drift, white noise, ADC quantisation and the 255/256 filter,
    either sample by sample at 20 kHz ("exact") or, per control tick, with the filtered noise drawn
    from its exact distribution ("fast"); the deterministic part is identical in both;
  * bench effects, all off by default (P_BENCH = 0 skips them, so the default robot is bit-identical to
    the one without them): gauge temperature drift of offset and gain, tendon creep with a recoverable
    and a permanent part, servo pulse jitter, zero drift and a slowly varying backlash; the run-to-run
    friction spread needs no kernel support beyond per-tendon and per-sub-segment friction arrays.
    The slow variations are sums of sinusoids advanced by one rotation per control tick (`waves`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from host.sim.sensor import adc_code, filter_update

# Indices into the packed parameter vector (all SI). Built by host.sim.robot.pack_parameters.
(
    P_R, P_H, P_NS, P_EI_H, P_STIFFEN, P_KH, P_MHY, P_KV, P_TAU_V,
    P_KP, P_KD, P_UTAUT, P_MUS, P_MUK, P_WRAP0, P_F0, P_CSLIP,
    P_TRAVEL, P_FSTALL, P_V0, P_KPOS, P_DB, P_BL, P_DELAY, P_FRAME,
    P_DT, P_TICK, P_STEPS_PER_TICK, P_SAMPLES_PER_STEP, P_FILTER_A, P_ADC_MAX,
    P_GRAV_X, P_GRAV_Y, P_GRAV_Z, P_KC, P_CC, P_MU_WALL, P_RDISK,
    P_NOISE, P_EXACT, P_A_TICK, P_SD_TICK, P_RHO_DRIFT, P_SD_DRIFT,
    P_BENCH, P_FRIC_SPREAD, P_THERM_OFF, P_THERM_GAIN, P_JITTER, P_JITTER_COL, P_ZERO_DRIFT, P_PLAY_VAR,
    P_CREEP_J, P_CREEP_PERM, P_CREEP_RATE,
    N_PARAMS,
) = range(56)

# Columns of the per-tick standard-normal draws, for n tendons: filtered-noise innovation (n), drift innovation
# (n), then in exact mode one value per raw sample and cable (noise_samples_column(n) onwards).
# (servo jitter, when on, takes n more columns at the end of each row, P_JITTER_COL onwards)
NOISE_W = 0


@njit(cache=True)
def noise_drift_column(tendons: int) -> int:
    return tendons


@njit(cache=True)
def noise_samples_column(tendons: int) -> int:
    return 2 * tendons


# Rows of the slow-variation array `waves` (wave_rows(n), components, 5 = amplitude, cos and sin of the
# per-tick phase step, current cos and sin): gauge temperature, servo zero, servo play, n rows each.
WAVE_GAUGE = 0


@njit(cache=True)
def wave_rows(tendons: int) -> int:
    return 3 * tendons

# Per-sub-segment arrays packed alongside: inertia J_j and damping C_j, lumped disk masses.
MAX_SUB = 8
RING = 1024  # ticks of command history kept for the servo's command delay
GRAVITY_EVERY = 4  # steps between refreshes of the gravity load

# Obstacle rows: [kind, 11 parameters]
OBS_TUBE = 1.0  # entry_z, straight_len, bend_radius, bend_angle, bend_dir, inner_radius, second_radius, second_angle
OBS_PLANE = 2.0  # point xyz, normal xyz (normal points into the free side)
OBS_BAR = 3.0  # point xyz on the axis, unit axis xyz, radius
OBS_WIDTH = 12


@njit(cache=True, inline="always")
def _fk(b, hs, ns, stage_z, origins, rots, trig):
    """Disk origins (ns+1, 3) and frames (ns+1, 3, 3) of the constant-curvature chain; hs (ns,) are the
    sub-segments' lengths. trig (ns, 3) receives each bend's angle, sine and cosine (the sine and cosine only
    where the angle is at least 1e-4), which _generalized reuses rather than computing them again."""
    origins[0, 0] = 0.0
    origins[0, 1] = 0.0
    origins[0, 2] = stage_z
    for a in range(3):
        for c in range(3):
            rots[0, a, c] = 1.0 if a == c else 0.0
    for j in range(ns):
        bx = b[j, 0]
        by = b[j, 1]
        th2 = bx * bx + by * by
        th = math.sqrt(th2)
        trig[j, 0] = th
        if th < 1e-4:
            s1 = 1.0 - th2 / 6.0  # sin(th)/th
            c2 = 0.5 - th2 / 24.0  # (1-cos th)/th^2
        else:
            sin_th = math.sin(th)
            cos_th = math.cos(th)
            trig[j, 1] = sin_th
            trig[j, 2] = cos_th
            s1 = sin_th / th
            c2 = (1.0 - cos_th) / th2
        # local displacement of the arc end and rotation exp([w]x), w = (-by, bx, 0)
        h = hs[j]
        px = h * c2 * bx
        py = h * c2 * by
        pz = h * s1
        wx = -by
        wy = bx
        # R = I + s1 [w]x + c2 [w]x^2 with w_z = 0
        r00 = 1.0 - c2 * wy * wy
        r01 = c2 * wx * wy
        r02 = s1 * wy
        r10 = c2 * wx * wy
        r11 = 1.0 - c2 * wx * wx
        r12 = -s1 * wx
        r20 = -s1 * wy
        r21 = s1 * wx
        r22 = 1.0 - c2 * (wx * wx + wy * wy)
        for a in range(3):
            ra0 = rots[j, a, 0]
            ra1 = rots[j, a, 1]
            ra2 = rots[j, a, 2]
            origins[j + 1, a] = origins[j, a] + ra0 * px + ra1 * py + ra2 * pz
            rots[j + 1, a, 0] = ra0 * r00 + ra1 * r10 + ra2 * r20
            rots[j + 1, a, 1] = ra0 * r01 + ra1 * r11 + ra2 * r21
            rots[j + 1, a, 2] = ra0 * r02 + ra1 * r12 + ra2 * r22


@njit(cache=True)
def _tube_distance(x, y, z, ob, out_normal):
    """Distance of a point from the tube centreline (inf when below the mouth) and the outward normal. The centreline:
    a straight lead-in, a bend toward bend_dir, then (when second_angle > 0) a bend back the other way, an S, and
    a straight exit."""
    entry_z = ob[1]
    straight = ob[2]
    rb = ob[3]
    phi_end = ob[4]
    beta = ob[5]
    ex = math.cos(beta)
    ey = math.sin(beta)
    best = math.inf
    nx = 0.0
    ny = 0.0
    nz = 0.0
    z1 = entry_z + straight
    if z < entry_z:
        return math.inf
    if z <= z1:
        rho = math.sqrt(x * x + y * y)
        best = rho
        if rho > 1e-12:
            nx = x / rho
            ny = y / rho
    # arc: centre C = P1 + rb*e, points C + rb(-cos(phi) e + sin(phi) z)
    cx = rb * ex
    cy = rb * ey
    wx = x - cx
    wy = y - cy
    wz = z - z1
    wu = -(wx * ex + wy * ey)  # component along -e
    wn = -wx * ey + wy * ex  # out of the bend plane
    phi = math.atan2(wz, wu)
    if 0.0 <= phi <= phi_end:
        rr = math.sqrt(wu * wu + wz * wz)
        d = math.sqrt((rr - rb) ** 2 + wn * wn)
        if d < best:
            best = d
            # centreline point A
            ax = cx + rb * (-math.cos(phi) * ex)
            ay = cy + rb * (-math.cos(phi) * ey)
            az = z1 + rb * math.sin(phi)
            if d > 1e-12:
                nx = (x - ax) / d
                ny = (y - ay) / d
                nz = (z - az) / d
    # exit straight from A(phi_end) along t2
    ax = cx - rb * math.cos(phi_end) * ex
    ay = cy - rb * math.cos(phi_end) * ey
    az = z1 + rb * math.sin(phi_end)
    tx = math.sin(phi_end) * ex
    ty = math.sin(phi_end) * ey
    tz = math.cos(phi_end)
    psi_end = ob[8]
    if psi_end > 0.0:
        # the second bend, from A the other way: centre C2 = A - rb2 (cos(phi_end) e - sin(phi_end) z), points
        # C2 + rb2 (cos(al) e - sin(al) z), its tangent's angle al running from phi_end down to phi_end - psi_end
        rb2 = ob[7]
        c2x = ax - rb2 * math.cos(phi_end) * ex
        c2y = ay - rb2 * math.cos(phi_end) * ey
        c2z = az + rb2 * math.sin(phi_end)
        wx = x - c2x
        wy = y - c2y
        wz = z - c2z
        wu = wx * ex + wy * ey
        wn = -wx * ey + wy * ex
        al = math.atan2(-wz, wu)
        if phi_end - psi_end <= al <= phi_end:
            rr = math.sqrt(wu * wu + wz * wz)
            d = math.sqrt((rr - rb2) ** 2 + wn * wn)
            if d < best:
                best = d
                px = c2x + rb2 * math.cos(al) * ex
                py = c2y + rb2 * math.cos(al) * ey
                pz = c2z - rb2 * math.sin(al)
                if d > 1e-12:
                    nx = (x - px) / d
                    ny = (y - py) / d
                    nz = (z - pz) / d
        al = phi_end - psi_end  # the exit straight leaves from the second bend's end
        ax = c2x + rb2 * math.cos(al) * ex
        ay = c2y + rb2 * math.cos(al) * ey
        az = c2z - rb2 * math.sin(al)
        tx = math.sin(al) * ex
        ty = math.sin(al) * ey
        tz = math.cos(al)
    s = (x - ax) * tx + (y - ay) * ty + (z - az) * tz
    if s >= 0.0:
        qx = x - ax - s * tx
        qy = y - ay - s * ty
        qz = z - az - s * tz
        d = math.sqrt(qx * qx + qy * qy + qz * qz)
        if d < best:
            best = d
            if d > 1e-12:
                nx = qx / d
                ny = qy / d
                nz = qz / d
    out_normal[0] = nx
    out_normal[1] = ny
    out_normal[2] = nz
    return best


@njit(cache=True)
def _contact_forces(P, origins, prev_origins, anchors, ns, obstacles, n_obs, forces, dt, normal):
    """Adds penalty contact and wall friction forces on the moving disks to `forces`; returns total |normal|.

    Friction is an elastic-plastic anchor (a tangential spring limited at mu * F_n): unlike a regularised
    Coulomb law it stays stable for the few-gram disks at the explicit time step and it can stick.
    """
    kc = P[P_KC]
    cc = P[P_CC]
    mu = P[P_MU_WALL]
    rdisk = P[P_RDISK]
    total = 0.0
    for k in range(1, ns + 1):
        x = origins[k, 0]
        y = origins[k, 1]
        z = origins[k, 2]
        touching = False
        for o in range(n_obs):
            ob = obstacles[o]
            pen = 0.0
            if ob[0] == OBS_TUBE:
                d = _tube_distance(x, y, z, ob, normal)
                if d == math.inf:
                    continue
                pen = d + rdisk - ob[6]
                # force pushes back toward the centreline: direction -normal
                normal[0] = -normal[0]
                normal[1] = -normal[1]
                normal[2] = -normal[2]
            elif ob[0] == OBS_PLANE:
                normal[0] = ob[4]
                normal[1] = ob[5]
                normal[2] = ob[6]
                d = (x - ob[1]) * normal[0] + (y - ob[2]) * normal[1] + (z - ob[3]) * normal[2]
                pen = rdisk - d
            elif ob[0] == OBS_BAR:
                # the disk's centre from the nearest point of the axis: the force pushes it straight away
                dx, dy, dz = x - ob[1], y - ob[2], z - ob[3]
                s = dx * ob[4] + dy * ob[5] + dz * ob[6]
                dx -= s * ob[4]
                dy -= s * ob[5]
                dz -= s * ob[6]
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if d == 0.0:
                    continue
                normal[0] = dx / d
                normal[1] = dy / d
                normal[2] = dz / d
                pen = rdisk + ob[7] - d
            if pen <= 0.0:
                continue
            vn = ((x - prev_origins[k, 0]) * normal[0] + (y - prev_origins[k, 1]) * normal[1]
                  + (z - prev_origins[k, 2]) * normal[2]) / dt
            fn = kc * pen - cc * vn
            if fn <= 0.0:
                continue
            total += fn
            if anchors[k, 3] < 0.5:
                anchors[k, 0] = x
                anchors[k, 1] = y
                anchors[k, 2] = z
                anchors[k, 3] = 1.0
            touching = True
            ex = x - anchors[k, 0]
            ey = y - anchors[k, 1]
            ez = z - anchors[k, 2]
            en = ex * normal[0] + ey * normal[1] + ez * normal[2]
            ex -= en * normal[0]
            ey -= en * normal[1]
            ez -= en * normal[2]
            e = math.sqrt(ex * ex + ey * ey + ez * ez)
            limit = mu * fn / kc  # slip distance at which the spring force reaches mu * F_n
            if e > limit:
                shift = (e - limit) / e
                anchors[k, 0] += ex * shift
                anchors[k, 1] += ey * shift
                anchors[k, 2] += ez * shift
                ex -= ex * shift
                ey -= ey * shift
                ez -= ez * shift
            forces[k, 0] += fn * normal[0] - kc * ex
            forces[k, 1] += fn * normal[1] - kc * ey
            forces[k, 2] += fn * normal[2] - kc * ez
        if not touching:
            anchors[k, 3] = 0.0
    return total


@njit(cache=True, inline="always")
def _arc_functions(bx, by, t, st, ct):
    """f = sin(t)/t, g = (1-cos t)/t^2 and F = f'(t)/t, G = g'(t)/t for t = |b|, with series near 0; t, st and ct
    are |b| and its sine and cosine as _fk found them (read only where the series is not used)."""
    t2 = bx * bx + by * by
    if t2 < 1e-6:
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, -1.0 / 3.0 + t2 / 30.0, -1.0 / 12.0 + t2 / 180.0
    return st / t, (1.0 - ct) / t2, (t * ct - st) / (t2 * t), (t * st - 2.0 * (1.0 - ct)) / (t2 * t2)


@njit(cache=True, inline="always")
def _generalized(b, origins, rots, forces, hs, ns, q_ext, trig):
    """Exact generalized bending forces of point forces on the disks: Q_ja = sum_k F_k . dx_k/db_ja.

    x_k = O_j + R_j (p_j + R_loc_j y_k), with y_k the disk's position in frame j+1, so
    dx_k/db_ja = R_j (dp_j/db_a + dR_loc_j/db_a y_k). With w = (-by, bx, 0), W = [w]x, D_a = [dw/db_a]x:
    R_loc = I + f W + g W^2 and dR_loc/db_a = F b_a W + f D_a + G b_a W^2 + g (D_a W + W D_a),
    written out below as products with y. Returns the mean compressive axial load of the forces on the
    sub-segments (N), which shortens the backbone just as the tendon tensions do. origins, rots and trig are
    _fk's of the same b.
    """
    compression = 0.0
    for j in range(ns):
        bx = b[j, 0]
        by = b[j, 1]
        h = hs[j]
        t2 = bx * bx + by * by
        f, g, F, G = _arc_functions(bx, by, trig[j, 0], trig[j, 1], trig[j, 2])
        q0 = 0.0
        q1 = 0.0
        for k in range(j + 1, ns + 1):
            # force in the sub-segment's base frame, disk position in its end frame
            fl0 = rots[j, 0, 0] * forces[k, 0] + rots[j, 1, 0] * forces[k, 1] + rots[j, 2, 0] * forces[k, 2]
            fl1 = rots[j, 0, 1] * forces[k, 0] + rots[j, 1, 1] * forces[k, 1] + rots[j, 2, 1] * forces[k, 2]
            fl2 = rots[j, 0, 2] * forces[k, 0] + rots[j, 1, 2] * forces[k, 1] + rots[j, 2, 2] * forces[k, 2]
            compression -= fl2
            ex = origins[k, 0] - origins[j + 1, 0]
            ey = origins[k, 1] - origins[j + 1, 1]
            ez = origins[k, 2] - origins[j + 1, 2]
            y0 = rots[j + 1, 0, 0] * ex + rots[j + 1, 1, 0] * ey + rots[j + 1, 2, 0] * ez
            y1 = rots[j + 1, 0, 1] * ex + rots[j + 1, 1, 1] * ey + rots[j + 1, 2, 1] * ez
            y2 = rots[j + 1, 0, 2] * ex + rots[j + 1, 1, 2] * ey + rots[j + 1, 2, 2] * ez
            wy0 = bx * y2  # W y
            wy1 = by * y2
            wy2 = -bx * y0 - by * y1
            w2y0 = -bx * (bx * y0 + by * y1)  # W^2 y
            w2y1 = -by * (bx * y0 + by * y1)
            w2y2 = -t2 * y2
            # a = x: D y = (y2, 0, -y0), (D W + W D) y = (-2 bx y0 - by y1, -by y0, -2 bx y2); dp = h(g + G bx^2, G bx by, F bx)
            v0 = h * (g + G * bx * bx) + F * bx * wy0 + f * y2 + G * bx * w2y0 + g * (-2.0 * bx * y0 - by * y1)
            v1 = h * (G * bx * by) + F * bx * wy1 + G * bx * w2y1 + g * (-by * y0)
            v2 = h * (F * bx) + F * bx * wy2 - f * y0 + G * bx * w2y2 + g * (-2.0 * bx * y2)
            q0 += fl0 * v0 + fl1 * v1 + fl2 * v2
            # a = y: D y = (0, y2, -y1), (D W + W D) y = (-bx y1, -bx y0 - 2 by y1, -2 by y2); dp = h(G bx by, g + G by^2, F by)
            v0 = h * (G * bx * by) + F * by * wy0 + G * by * w2y0 + g * (-bx * y1)
            v1 = h * (g + G * by * by) + F * by * wy1 + f * y2 + G * by * w2y1 + g * (-bx * y0 - 2.0 * by * y1)
            v2 = h * (F * by) + F * by * wy2 - f * y1 + G * by * w2y2 + g * (-2.0 * by * y2)
            q1 += fl0 * v0 + fl1 * v1 + fl2 * v2
        q_ext[j, 0] = q0
        q_ext[j, 1] = q1
    return compression / ns


@njit(cache=True, inline="always")
def _capstan_ratio(mu, wrap, spread, fric_i, per_segment, seg):
    """(T_high - T_low) / (T_high + T_low) = tanh(mu wrap / 2) of a tendon with friction coefficient mu over `wrap`:
    with a per-tendon friction spread its own (scaled by fric_i); otherwise its segment's, taken once per step into
    per_segment[seg] (-1 there: not yet taken)."""
    if spread:
        return math.tanh(0.5 * mu * fric_i * wrap)
    if per_segment[seg] < 0.0:
        per_segment[seg] = math.tanh(0.5 * mu * wrap)
    return per_segment[seg]


@njit(cache=True, inline="always")
def _tensions(P, dirs, sub_seg, tendon_seg, seg_kax, b, ns, u, s, taut, k, f_axial, tp, td, ed_out, ep_out, a, deltas,
              mat, nt, nseg):
    """Tensions from wheel take-up u, slip s, bending b and external axial load; writes each segment's shortening
    into deltas. taut[k] is where each tendon goes taut: taut_position plus its creep elongation. Tendon i ends on
    segment tendon_seg[i], sub-segment j belongs to segment sub_seg[j]; seg_kax are the segments' axial stiffnesses,
    nt and nseg the counts; mat (nseg + 3, nseg) is work space for more than one segment."""
    r = P[P_R]
    kp = P[P_KP]
    kd = P[P_KD]
    if nseg == 1:
        for i in range(nt):
            path = 0.0
            for j in range(ns):
                path += b[j, 0] * dirs[i, 0] + b[j, 1] * dirs[i, 1]
            a[i] = s[i] - r * path
    else:  # the bend each tendon runs through, from the bends summed up to each segment's end
        sg = 0
        bx = 0.0
        by = 0.0
        for j in range(ns):
            bx += b[j, 0]
            by += b[j, 1]
            if j == ns - 1 or sub_seg[j + 1] != sg:  # the end of segment sg
                mat[nseg + 1, sg] = bx
                mat[nseg + 2, sg] = by
                sg += 1
        for i in range(nt):
            last = tendon_seg[i]
            a[i] = s[i] - r * (mat[nseg + 1, last] * dirs[i, 0] + mat[nseg + 2, last] * dirs[i, 1])
    if nseg == 1:
        kax = seg_kax[0]
        delta = f_axial / kax
        for _ in range(4):  # active-set solve of delta = (kd * sum(max(0, a_i - delta)) + f_axial) / kax
            n = 0
            acc = 0.0
            for i in range(nt):
                if a[i] > delta:
                    n += 1
                    acc += a[i]
            new = (kd * acc + f_axial) / (kax + n * kd)
            if new == delta:
                break
            delta = new
        deltas[0] = delta
    else:
        # segment sg carries every tendon through it: kax_sg delta_sg = f_axial + kd * sum(max(0, a_i - D_i)), where
        # D_i = sum of delta_q over the segments tendon i runs through. For a given set of taut tendons this is a
        # small symmetric positive definite system, solved directly; the set is then updated, as above.
        rhs = nseg  # row of mat holding the right-hand side (no views: each would cost a reference count)
        for sg in range(nseg):
            deltas[sg] = f_axial / seg_kax[sg]
        used = -1  # the taut set the deltas were solved for, one bit per tendon
        for _ in range(4):
            taut_set = 0
            for i in range(nt):
                path_short = 0.0
                for q in range(tendon_seg[i] + 1):
                    path_short += deltas[q]
                if a[i] > path_short:
                    taut_set |= 1 << i
            if taut_set == used:
                break
            used = taut_set
            for sg in range(nseg):
                for q in range(nseg):
                    mat[sg, q] = 0.0
                mat[sg, sg] = seg_kax[sg]
                mat[rhs, sg] = f_axial
            for i in range(nt):
                if taut_set & (1 << i):
                    last = tendon_seg[i]
                    for sg in range(last + 1):
                        mat[rhs, sg] += kd * a[i]
                        for q in range(last + 1):
                            mat[sg, q] += kd
            # Gaussian elimination (no pivoting needed: the matrix is symmetric positive definite)
            for c in range(nseg):
                for row in range(c + 1, nseg):
                    f = mat[row, c] / mat[c, c]
                    for q in range(c, nseg):
                        mat[row, q] -= f * mat[c, q]
                    mat[rhs, row] -= f * mat[rhs, c]
            for c in range(nseg - 1, -1, -1):
                acc = mat[rhs, c]
                for q in range(c + 1, nseg):
                    acc -= mat[c, q] * deltas[q]
                deltas[c] = acc / mat[c, c]
    for i in range(nt):
        ed = a[i]
        for q in range(tendon_seg[i] + 1):
            ed -= deltas[q]
        ep = u[i] - taut[k, i] - s[i]
        ed_out[i] = ed
        ep_out[i] = ep
        td[i] = kd * ed if ed > 0.0 else 0.0
        tp[i] = kp * ep if ep > 0.0 else 0.0


@njit(cache=True)
def run_block(
    P, dirs, tendon_seg, seg_kax, sub_seg, inertia, damping, masses,
    cables, stage, tip_force, obstacles, n_obs,
    n_inst, ext_active,
    b, v, ph, bv, motor, wheel, slip, stuck, tp_state, td_state,
    q_ext_all, f_axial_all, prev_origins, anchors, ring, clock, latched,
    y_det, y_exact, w_noise, drift, gain_true, offset_true,
    noise,
    out_adc, out_tp, out_tp_int, out_wheel, out_tip, out_contact,
    creep, creep_set, taut, waves, fric, mhy_seg,
    y_clean, out_clean, out_td, out_td_int, sizes,
):
    """Advance `len(cables)` control ticks. clock = [tick, step, next_frame_time, prev_stage, loads_seen].

    dirs (n, 2) are the n tendons' directions; tendon_seg, seg_kax and sub_seg as in _tensions. Per-tendon arrays below are (…, n) where they say 3.
    creep (n_inst, 3) is each tendon's total creep elongation (m), creep_set its permanent part and taut the
    take-up at which the tendon goes taut, taut_position + creep (the creep costs nothing when off); fric (3,)
    scales each tendon's guide friction and mhy_seg (ns,) is each sub-segment's hysteresis moment. y_clean (3,)
    is the same filter as y_det fed without drift and gauge temperature (and, in out_clean, without noise): the
    reading a perfect predictor of the commands' effect could give, for the noise floor. It feeds nothing else.
    out_td and out_td_int are the distal (in-robot) tensions of the robot and of its unloaded twin: their difference
    is the load's own tension in each cable, before the guides' friction passes it to the gauge."""
    ns = int(P[P_NS])
    h_rest = P[P_H]
    dt = P[P_DT]
    steps_per_tick = int(P[P_STEPS_PER_TICK])
    spp = int(P[P_SAMPLES_PER_STEP])
    a_f = P[P_FILTER_A]
    a_step = a_f ** spp
    adc_max = P[P_ADC_MAX]
    exact = P[P_EXACT] > 0.5
    r = P[P_R]
    ei_h = P[P_EI_H]
    stiff = P[P_STIFFEN]
    kh = P[P_KH]
    kv = P[P_KV]
    relax = 1.0 - math.exp(-dt / P[P_TAU_V])
    kp = P[P_KP]
    kd = P[P_KD]
    wrap0 = P[P_WRAP0]
    tmus = P[P_MUS]
    tmuk = P[P_MUK]
    f0s = P[P_F0]
    f0k = P[P_F0] * (tmuk / tmus if tmus > 0.0 else 1.0)
    cslip = P[P_CSLIP]
    gravity_on = (P[P_GRAV_X] != 0.0) or (P[P_GRAV_Y] != 0.0) or (P[P_GRAV_Z] != 0.0)
    bench = P[P_BENCH] > 0.5
    fric_spread = P[P_FRIC_SPREAD] > 0.5
    jitter_col = int(P[P_JITTER_COL])
    n_waves = waves.shape[1]
    # sizes = (one entry per cable, one per segment), tuples: their lengths are part of the compiled type, so each
    # cable and segment count gets its own machine code with the per-cable loops unrolled (a third faster)
    nt = len(sizes[0])
    nseg = len(sizes[1])
    noise_drift = noise_drift_column(nt)
    noise_samples = noise_samples_column(nt)
    n_rows = wave_rows(nt)
    wave_zero = nt
    wave_play = 2 * nt
    slow = np.zeros(n_rows)  # this tick's value of each slow variation (unit rms)
    backlash = np.full(nt, P[P_BL])
    jitter = np.zeros(nt)
    zero = np.zeros(nt)
    therm_off = np.zeros(nt)
    therm_gain = np.zeros(nt)
    deltas = np.zeros(nseg)  # each segment's shortening
    mat = np.zeros((nseg + 3, nseg))  # work space of its solve and the bends summed per segment
    seg_moment = np.zeros((nseg, 2))
    hs = np.full(ns, h_rest)  # each sub-segment's length under that shortening
    seg_subs = np.zeros(nseg)  # sub-segments per segment
    for j in range(ns):
        seg_subs[sub_seg[j]] += 1.0
    wrap_seg = np.zeros(nseg)  # wrap angle of a tendon ending on each segment
    cap_s_seg = np.zeros(nseg)
    cap_k_seg = np.zeros(nseg)

    origins = np.zeros((ns + 1, 3))
    rots = np.zeros((ns + 1, 3, 3))
    trig = np.zeros((ns, 3))
    forces = np.zeros((ns + 1, 3))
    ed = np.zeros(nt)
    ep = np.zeros(nt)
    scratch = np.zeros(nt)
    normal = np.zeros(3)
    hs_out = np.full(ns, h_rest)
    tick_period = P[P_TICK]

    n_ticks = cables.shape[0]
    for t_local in range(n_ticks):
        tick = int(clock[0])
        for i in range(nt):
            ring[tick % RING, i] = cables[t_local, i]
        stage_now = stage[t_local]
        stage_prev = clock[3]
        contact_total = 0.0
        if bench:
            for row in range(n_rows):
                acc = 0.0
                for c in range(n_waves):  # indexed in place: a row view would cost a reference count each
                    re = waves[row, c, 3]
                    im = waves[row, c, 4]
                    acc += waves[row, c, 0] * re
                    waves[row, c, 3] = re * waves[row, c, 1] - im * waves[row, c, 2]  # rotate to the next tick's phase
                    waves[row, c, 4] = re * waves[row, c, 2] + im * waves[row, c, 1]
                slow[row] = acc
            for i in range(nt):
                play = max(0.0, 1.0 + P[P_PLAY_VAR] * slow[wave_play + i])
                backlash[i] = P[P_BL] * play
                jitter[i] = P[P_JITTER] * play * noise[t_local, jitter_col + i] if jitter_col > 0 else 0.0
                zero[i] = P[P_ZERO_DRIFT] * slow[wave_zero + i]
                therm_off[i] = P[P_THERM_OFF] * slow[WAVE_GAUGE + i]
                therm_gain[i] = P[P_THERM_GAIN] * slow[WAVE_GAUGE + i]
        for st in range(steps_per_tick):
            stage_z = stage_prev + (stage_now - stage_prev) * (st + 1) / steps_per_tick
            step = int(clock[1])
            t = step * dt
            # the servo reads its pulse once per frame, seeing the command sent `delay` earlier
            if t >= clock[2] - 1e-12:
                idx = int(math.floor((t - P[P_DELAY]) / tick_period + 1e-9))
                if idx >= 0 and idx > tick - RING:
                    for i in range(nt):
                        latched[i] = ring[idx % RING, i]
                        if bench:  # the servo misreads the pulse (jitter) and its feedback zero wanders
                            latched[i] += jitter[i] + zero[i]
                clock[2] += P[P_FRAME]
            for k in range(n_inst):
                bk = b[k]
                # --- servos (position loop on the output wheel, deadband, speed and force limits, backlash)
                for i in range(nt):
                    err = latched[i] - wheel[k, i]
                    vel = P[P_KPOS] * err if abs(err) > 0.5 * P[P_DB] else 0.0
                    vpull = P[P_V0] * max(0.0, 1.0 - tp_state[k, i] / P[P_FSTALL])
                    if vel > vpull:
                        vel = vpull
                    if vel < -P[P_V0]:
                        vel = -P[P_V0]
                    m = motor[k, i] + vel * dt
                    m = min(max(m, 0.0), P[P_TRAVEL])
                    motor[k, i] = m
                    if tp_state[k, i] > 0.0:
                        wheel[k, i] = m
                    else:
                        wheel[k, i] = min(max(wheel[k, i], m), m + backlash[i])
                # --- tendon tensions and capstan friction at the guides
                _tensions(P, dirs, sub_seg, tendon_seg, seg_kax, bk, ns, wheel[k], slip[k], taut, k, f_axial_all[k],
                          tp_state[k], td_state[k], ed, ep, scratch, deltas, mat, nt, nseg)
                # a tendon wraps the base's redirection and every bend it runs through, up to its own segment's end
                wrap = wrap0
                sg = 0
                for j in range(ns):
                    wrap += math.sqrt(bk[j, 0] ** 2 + bk[j, 1] ** 2)
                    if j == ns - 1 or sub_seg[j + 1] != sg:
                        wrap_seg[sg] = wrap
                        # capstan: T_high/T_low = exp(mu*wrap)  <=>  (T_high-T_low)/(T_high+T_low) = tanh(mu*wrap/2);
                        # each ratio is taken when a tendon first needs it (-1: not yet): a sticking tendon needs only
                        # the static one, a slipping one only the kinetic one, and tanh is a large share of a step
                        cap_s_seg[sg] = -1.0
                        cap_k_seg[sg] = -1.0
                        sg += 1
                for i in range(nt):
                    tsum = tp_state[k, i] + td_state[k, i]
                    dT = tp_state[k, i] - td_state[k, i]
                    sgi = tendon_seg[i]
                    wrap = wrap_seg[sgi]
                    if fric_spread:  # this run's friction of tendon i
                        f0s_i = f0s * fric[i]
                        f0k_i = f0k * fric[i]
                    else:
                        f0s_i = f0s
                        f0k_i = f0k
                    if stuck[k, i] > 0.5:
                        cap_s = _capstan_ratio(tmus, wrap, fric_spread, fric[i], cap_s_seg, sgi)
                        if abs(dT) > cap_s * tsum + f0s_i:
                            stuck[k, i] = 0.0
                    if stuck[k, i] < 0.5:
                        fk = _capstan_ratio(tmuk, wrap, fric_spread, fric[i], cap_k_seg, sgi) * tsum + f0k_i
                        kk = (kp if ep[i] > 0.0 else 0.0) + (kd if ed[i] > 0.0 else 0.0)
                        excess = abs(dT) - fk
                        if excess <= 0.0 or kk == 0.0:
                            stuck[k, i] = 1.0
                        else:
                            slip[k, i] += math.copysign(excess / (kk + cslip / dt), dT)
                _tensions(P, dirs, sub_seg, tendon_seg, seg_kax, bk, ns, wheel[k], slip[k], taut, k, f_axial_all[k],
                          tp_state[k], td_state[k], ed, ep, scratch, deltas, mat, nt, nseg)
                for j in range(ns):
                    hs[j] = h_rest - deltas[sub_seg[j]] / seg_subs[sub_seg[j]]
                    if k == 0:
                        hs_out[j] = hs[j]
                # --- external and gravity generalized forces
                use_ext = ext_active and k == 0 and (n_obs > 0 or tip_force[t_local, 0] != 0.0
                                                     or tip_force[t_local, 1] != 0.0 or tip_force[t_local, 2] != 0.0)
                q_ext = q_ext_all[k]
                # gravity changes with the slow shape, so it is refreshed every GRAVITY_EVERY steps;
                # contacts and tip loads are evaluated every step
                if use_ext or (gravity_on and (step % GRAVITY_EVERY == 0 or (k == 0 and clock[4] > 0.5))):
                    _fk(bk, hs, ns, stage_z, origins, rots, trig)
                    for kk2 in range(ns + 1):
                        forces[kk2, 0] = masses[kk2] * P[P_GRAV_X]
                        forces[kk2, 1] = masses[kk2] * P[P_GRAV_Y]
                        forces[kk2, 2] = masses[kk2] * P[P_GRAV_Z]
                    if use_ext:
                        if clock[4] < 0.5:  # first step with loads: no stale velocity from old positions
                            for kk2 in range(ns + 1):
                                for a in range(3):
                                    prev_origins[kk2, a] = origins[kk2, a]
                            clock[4] = 1.0
                        forces[ns, 0] += tip_force[t_local, 0]
                        forces[ns, 1] += tip_force[t_local, 1]
                        forces[ns, 2] += tip_force[t_local, 2]
                        if n_obs > 0:
                            contact_total += _contact_forces(P, origins, prev_origins, anchors, ns, obstacles, n_obs, forces, dt, normal)
                        for kk2 in range(ns + 1):
                            for a in range(3):
                                prev_origins[kk2, a] = origins[kk2, a]
                    f_axial_all[k] = _generalized(bk, origins, rots, forces, hs, ns, q_ext, trig)
                elif not gravity_on:
                    f_axial_all[k] = 0.0
                    for j in range(ns):
                        q_ext[j, 0] = 0.0
                        q_ext[j, 1] = 0.0
                if k == 0 and not use_ext:
                    clock[4] = 0.0
                # --- backbone dynamics (symplectic Euler), hysteresis slider, Maxwell branch
                if nseg > 1:  # the tendons' moment on each segment's sub-segments: its own and all distal ones'
                    for sg in range(nseg):
                        seg_moment[sg, 0] = 0.0
                        seg_moment[sg, 1] = 0.0
                    for i in range(nt):
                        for a in range(2):
                            seg_moment[tendon_seg[i], a] += r * td_state[k, i] * dirs[i, a]
                    for sg in range(nseg - 2, -1, -1):
                        for a in range(2):
                            seg_moment[sg, a] += seg_moment[sg + 1, a]
                for j in range(ns):
                    bx = bk[j, 0]
                    by = bk[j, 1]
                    el = ei_h * (1.0 + stiff * (bx * bx + by * by))
                    for a in range(2):
                        q = q_ext[j, a] - el * bk[j, a] - kh * (bk[j, a] - ph[k, j, a]) \
                            - kv * (bk[j, a] - bv[k, j, a]) - damping[j] * v[k, j, a]
                        if nseg == 1:
                            for i in range(nt):
                                q += r * td_state[k, i] * dirs[i, a]
                        else:  # a tendon bends the sub-segments it runs through
                            q += seg_moment[sub_seg[j], a]
                        v[k, j, a] += dt * q / inertia[j]
                    for a in range(2):
                        bk[j, a] += dt * v[k, j, a]
                    mx = kh * (bk[j, 0] - ph[k, j, 0])
                    my = kh * (bk[j, 1] - ph[k, j, 1])
                    mm = math.sqrt(mx * mx + my * my)
                    if mm > mhy_seg[j]:
                        scale = mhy_seg[j] / (kh * mm)
                        ph[k, j, 0] = bk[j, 0] - mx * scale
                        ph[k, j, 1] = bk[j, 1] - my * scale
                    for a in range(2):
                        bv[k, j, a] += (bk[j, a] - bv[k, j, a]) * relax
            # --- sensor chain on the proximal tension of instance 0
            for i in range(nt):
                x = gain_true[i] * tp_state[0, i] + offset_true[i] + drift[i]
                if bench:  # the gauge's temperature moves its zero and its gain
                    x += gain_true[i] * therm_gain[i] * tp_state[0, i] + therm_off[i]
                if exact:
                    base = st * spp
                    yy = y_exact[i]
                    for sidx in range(spp):
                        code = adc_code(x + P[P_NOISE] * noise[t_local, noise_samples + nt * (base + sidx) + i], adc_max)
                        yy = filter_update(yy, code, a_f)
                    y_exact[i] = yy
                xc = min(max(x, 0.0), adc_max)
                y_det[i] = a_step * y_det[i] + (1.0 - a_step) * xc
                xk = min(max(gain_true[i] * tp_state[0, i] + offset_true[i], 0.0), adc_max)
                y_clean[i] = a_step * y_clean[i] + (1.0 - a_step) * xk
            clock[1] += 1.0
        # --- end of tick: noise of the filtered reading, drift, outputs
        for i in range(nt):
            if exact:
                out_adc[t_local, i] = y_exact[i]
            else:
                w_noise[i] = P[P_A_TICK] * w_noise[i] + P[P_SD_TICK] * noise[t_local, NOISE_W + i]
                out_adc[t_local, i] = y_det[i] + w_noise[i]
            drift[i] = P[P_RHO_DRIFT] * drift[i] + P[P_SD_DRIFT] * noise[t_local, noise_drift + i]
            out_tp[t_local, i] = tp_state[0, i]
            out_clean[t_local, i] = y_clean[i]
            out_tp_int[t_local, i] = tp_state[n_inst - 1, i]
            out_td[t_local, i] = td_state[0, i]
            out_td_int[t_local, i] = td_state[n_inst - 1, i]
            out_wheel[t_local, i] = wheel[0, i]
        if bench and P[P_CREEP_J] > 0.0:
            # creep relaxes toward J*T at the creep rate; the permanent part only ever grows (bedding-in)
            for k in range(n_inst):
                for i in range(nt):
                    target = P[P_CREEP_J] * tp_state[k, i]
                    perm = creep_set[k, i]
                    perm += max(0.0, P[P_CREEP_PERM] * target - perm) * P[P_CREEP_RATE]
                    rec = creep[k, i] - creep_set[k, i]
                    rec += ((1.0 - P[P_CREEP_PERM]) * target - rec) * P[P_CREEP_RATE]
                    creep_set[k, i] = perm
                    creep[k, i] = perm + rec
                    taut[k, i] = P[P_UTAUT] + creep[k, i]
        _fk(b[0], hs_out, ns, stage_now, origins, rots, trig)
        for a in range(3):
            out_tip[t_local, a] = origins[ns, a]
        out_contact[t_local] = contact_total / steps_per_tick
        clock[3] = stage_now
        clock[0] += 1.0
