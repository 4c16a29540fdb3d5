"""CPU backend: numba kernels that rasterise each primitive over the pixels it can cover.

Per (environment, view) pair, in parallel: the ground and ceiling are solved analytically for every
pixel; then each primitive is moved into the view frame, its bounding sphere's cone is mapped to a pixel
rectangle by the view's camera model (:func:`_footprint`, the only model-specific step), and exact
ray-primitive intersection runs inside that rectangle only, keeping the nearest hit (a z-buffer). The
per-pixel test is branch-free and runs over contiguous runs of a row, so LLVM vectorises it (SIMD over
pixels): testing every pixel of a run is cheaper than a per-pixel early-out. Elongated primitives
(poles, bars, walls) that look big are covered by a few balls along their long axis instead of one, and
wide ERP footprints are cut row by row to the cone's longitude span.

Geometry is done in float64 from the shared float32 ray table, with numerically stable root formulas.
A camera inside a solid (primitive, below the ground, above the ceiling) sees distance 0 everywhere.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from fly360.render.common import PRIM_OFFSET, RigTables
from fly360.scene.primitives import SceneBatch

_MISS = 1.0e30
_EPS_PIX = 1.0e-3  # footprint margin in pixels (rounding of the float32 ray table)
_MARGIN = 2.0e-4  # radians added to every footprint angle: covers the fast arcsin/atan2 errors
_ROW_REFINE = 4  # ERP footprints at least this many columns wide get exact per-row spans
_MAX_SPLIT = 8  # most balls covering one elongated primitive
_FOOTPRINT_COST = 9.0  # set-up cost of one footprint, in pixel tests (measured)

KIND_SPHERE, KIND_CYLINDER, KIND_BOX = 0, 1, 2


@njit(cache=True, inline="always", error_model="numpy")
def _asin_fast(x: float) -> float:
    """arcsin with |error| < 7e-5 rad (Abramowitz & Stegun 4.4.45); footprints add ``_MARGIN`` for it."""
    a = min(abs(x), 1.0)
    r = 0.5 * math.pi - math.sqrt(1.0 - a) * (1.5707288 + a * (-0.2121144 + a * (0.0742610 - 0.0187293 * a)))
    return r if x >= 0.0 else -r


@njit(cache=True, inline="always", error_model="numpy")
def _atan2_fast(y: float, x: float) -> float:
    """atan2 with |error| < 2e-5 rad (odd minimax polynomial on [-1, 1] plus octant reduction)."""
    ax, ay = abs(x), abs(y)
    if ax == 0.0 and ay == 0.0:
        return 0.0
    z = min(ax, ay) / max(ax, ay)
    z2 = z * z
    p = 0.19354346 + z2 * (-0.11643287 + z2 * (0.05265332 - 0.01172120 * z2))
    r = z * (0.99997726 + z2 * (-0.33262347 + z2 * p))
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    return -r if y < 0.0 else r


@njit(cache=True, inline="always", error_model="numpy")
def _span(lo: float, hi: float, n: int) -> tuple[int, int]:
    """Pixel indices whose centres ``k + 0.5`` lie in ``[lo, hi]`` (continuous pixel coordinates), unclamped."""
    return math.ceil(lo - 0.5 - _EPS_PIX), math.floor(hi - 0.5 + _EPS_PIX)


@njit(cache=True, inline="always", error_model="numpy")
def _tan_range(t: float, s: float) -> tuple[float, float]:
    """``tan(a - b), tan(a + b)`` for ``tan(a) = t``, ``sin(b) = s`` (addition formula, no trig calls);
    a side that leaves (-pi/2, pi/2) is unbounded (clamped to +-1e6)."""
    if s >= 1.0:
        return -1.0e6, 1.0e6
    tb = s / math.sqrt(1.0 - s * s)
    den_lo, den_hi = 1.0 + t * tb, 1.0 - t * tb
    lo = (t - tb) / den_lo if den_lo > 1.0e-9 else -1.0e6
    hi = (t + tb) / den_hi if den_hi > 1.0e-9 else 1.0e6
    return max(lo, -1.0e6), min(hi, 1.0e6)


@njit(cache=True, error_model="numpy")
def _footprint(model, prm, h, w, cx, cy, cz, dist, radius):
    """Pixel rectangle ``(i0, i1, j0, j1)`` holding every pixel whose ray may meet the ball (centre ``c`` in
    the view frame, camera at the origin); conservative by ``_MARGIN`` radians. ERP columns may run outside
    ``[0, W)`` and wrap; empty if ``i0 > i1``. Few transcendental calls: this runs per primitive per view."""
    if dist <= radius:
        return 0, h - 1, 0, w - 1
    sa = radius / dist  # sine of the cone's angular radius
    alpha = _asin_fast(sa) + _MARGIN
    sa_m = min(1.0, sa + _MARGIN)  # sine of a slightly wider cone
    if model == 0:  # erp: latitude rows, longitude columns (with wrap)
        rho = math.sqrt(cx * cx + cy * cy)
        lat = _atan2_fast(cz, rho)
        lat_hi, lat_lo = lat + alpha, lat - alpha
        rows = h / math.pi
        i0, i1 = _span((0.5 * math.pi - lat_hi) * rows, (0.5 * math.pi - lat_lo) * rows, h)
        i0, i1 = max(0, i0), min(h - 1, i1)
        if lat_hi >= 0.5 * math.pi or lat_lo <= -0.5 * math.pi:  # the cone holds a pole: every longitude
            return i0, i1, 0, w - 1
        half = _asin_fast(min(1.0, sa_m * dist / rho)) + _MARGIN
        lon = _atan2_fast(cy, cx)
        cols = w / (2.0 * math.pi)
        j0, j1 = _span((math.pi - lon - half) * cols, (math.pi - lon + half) * cols, w)
        if j1 - j0 + 1 >= w:
            return i0, i1, 0, w - 1
        return i0, i1, j0, j1
    rho = math.sqrt(cy * cy + cz * cz)
    theta = _atan2_fast(rho, cx)  # angle of the centre from the optical axis
    if theta - alpha > prm[1]:  # entirely outside the view
        return 0, -1, 0, -1
    f = prm[0]
    if model == 1:  # pinhole: columns = azimuth about the view z axis, rows = azimuth about the view y axis
        if theta + alpha >= 0.5 * math.pi:  # the cone reaches behind the image plane
            return 0, h - 1, 0, w - 1
        # azimuth about z: tan = y/x, half width with sin = sin(alpha) / cos(elevation above the x-y plane)
        lo, hi = _tan_range(cy / cx, sa_m * dist / math.sqrt(cx * cx + cy * cy))
        j0, j1 = _span(0.5 * w - f * hi, 0.5 * w - f * lo, w)
        lo, hi = _tan_range(cz / cx, sa_m * dist / math.sqrt(cx * cx + cz * cz))
        i0, i1 = _span(0.5 * h - f * hi, 0.5 * h - f * lo, h)
        return max(0, i0), min(h - 1, i1), max(0, j0), min(w - 1, j1)
    # fisheye (equidistant): radius = f * angle from the axis, polar angle phi with (cos, sin) = (-y, -z) / rho
    r1 = f * min(theta + alpha, prm[1] + _MARGIN)
    cu, cv = 0.5 * w, 0.5 * h
    if theta - alpha <= 0.0 or theta + alpha >= math.pi:  # cone holds the axis or its opposite: a disc
        u0, u1, v0, v1 = cu - r1, cu + r1, cv - r1, cv + r1
    else:  # bounding box of the annular sector [r0, r1] x [phi - dphi, phi + dphi]
        r0 = f * (theta - alpha)
        cp, sp = -cy / rho, -cz / rho
        sd = min(1.0, sa_m * dist / rho)
        cd = math.sqrt(1.0 - sd * sd)
        u0, u1, v0, v1 = 1.0e30, -1.0e30, 1.0e30, -1.0e30
        for sign in (-1.0, 1.0):  # the sector's two edges, at both radii
            ce, se = cp * cd - sign * sp * sd, sp * cd + sign * cp * sd
            for r in (r0, r1):
                u0, u1 = min(u0, cu + r * ce), max(u1, cu + r * ce)
                v0, v1 = min(v0, cv + r * se), max(v1, cv + r * se)
        if cp >= cd:  # cardinal directions inside the angular range reach the outer radius
            u1 = max(u1, cu + r1)
        if -cp >= cd:
            u0 = min(u0, cu - r1)
        if sp >= cd:
            v1 = max(v1, cv + r1)
        if -sp >= cd:
            v0 = min(v0, cv - r1)
    j0, j1 = _span(u0, u1, w)
    i0, i1 = _span(v0, v1, h)
    return max(0, i0), min(h - 1, i1), max(0, j0), min(w - 1, j1)


@njit(cache=True, inline="always", error_model="numpy")
def _intersect(kind, q, dx, dy, dz):
    """Distance along the unit ray ``d`` from the origin to the primitive prepared in ``q`` (view frame);
    0 if the origin is inside, ``_MISS`` if it misses. Branch-free (selects only) so that the pixel loop of
    :func:`_scan` vectorises. Layout of ``q`` (set in the kernel): centre 0-2, bounding radius 3, centre
    distance 4, then sphere: 5 = |c|^2 - r^2; cylinder: axis 5-7, (origin - c).axis 8, its perpendicular
    part squared 9, r^2 10, half length 11, facing cap offset 12, inside flag 13; box: axes 5-13, (origin - c)
    along them 14-16, half extents 17-19."""
    if kind == KIND_SPHERE:
        b = dx * q[0] + dy * q[1] + dz * q[2]
        disc = b * b - q[5]
        t = q[5] / (b + math.sqrt(max(disc, 0.0)))
        t = t if (b > 0.0) & (disc >= 0.0) else _MISS
        return t if q[5] > 0.0 else 0.0  # q[5] <= 0: the camera is inside
    if kind == KIND_CYLINDER:
        wp, w2perp, r2, hl = q[8], q[9], q[10], q[11]
        cq = w2perp - r2
        dp = dx * q[5] + dy * q[6] + dz * q[7]
        dw = -(dx * q[0] + dy * q[1] + dz * q[2])
        a = 1.0 - dp * dp
        bq = dw - dp * wp
        disc = bq * bq - a * cq
        ts = cq / (-bq + math.sqrt(max(disc, 0.0)))  # side wall, entering root
        side = (cq > 0.0) & (bq < 0.0) & (disc >= 0.0) & (abs(wp + ts * dp) <= hl)
        best = ts if side else _MISS
        tc = q[12] / dp  # the cap facing the camera (q[12] = its offset along the axis, 0 if none faces it)
        cap = (q[12] != 0.0) & (tc > 0.0) & (tc < best) & (w2perp + 2.0 * tc * bq + tc * tc * a <= r2)
        t = tc if cap else best
        return t if q[13] == 0.0 else 0.0  # q[13] = 1: the camera is inside
    # box: slabs along its three axes
    tnear, tfar = -_MISS, _MISS
    for k in range(3):
        dk = dx * q[5 + 3 * k] + dy * q[6 + 3 * k] + dz * q[7 + 3 * k]
        dk = dk if abs(dk) >= 1.0e-12 else 1.0e-12
        ok, hk = q[14 + k], q[17 + k]
        inv = 1.0 / dk
        t1 = (-hk - ok) * inv
        t2 = (hk - ok) * inv
        tnear = max(tnear, min(t1, t2))
        tfar = min(tfar, max(t1, t2))
    return max(tnear, 0.0) if (tnear <= tfar) & (tfar > 0.0) else _MISS


@njit(cache=True, inline="always", error_model="numpy")
def _scan(kind, q, gid, dx, dy, dz, depth, ids, want_id, p0, p1):
    """Exact test of pixels ``p0 <= p < p1`` (one contiguous run of a row), keeping the nearest hit.

    Written so that LLVM vectorises it: ``q`` is a tuple (no aliasing with ``depth``), the arrays are
    sliced so the index starts at 0 (no negative-index wrap), the z-buffer update is a select."""
    n = p1 - p0
    if n <= 0:
        return
    sx, sy, sz, sd = dx[p0:p1], dy[p0:p1], dz[p0:p1], depth[p0:p1]
    si = ids[p0:p1] if want_id else ids[0:1]
    for p in range(n):
        t = _intersect(kind, q, sx[p], sy[p], sz[p])
        d0 = sd[p]
        hit = t < d0
        if want_id:
            si[p] = gid if hit else si[p]
        sd[p] = t if hit else d0


@njit(cache=True, inline="always", error_model="numpy")
def _scan_kind(kind, q, gid, dx, dy, dz, depth, ids, want_id, p0, p1):
    """:func:`_scan` compiled once per primitive kind (the literal kind folds the branches away)."""
    if kind == KIND_SPHERE:
        _scan(KIND_SPHERE, q, gid, dx, dy, dz, depth, ids, want_id, p0, p1)
    elif kind == KIND_CYLINDER:
        _scan(KIND_CYLINDER, q, gid, dx, dy, dz, depth, ids, want_id, p0, p1)
    else:
        _scan(KIND_BOX, q, gid, dx, dy, dz, depth, ids, want_id, p0, p1)


@njit(cache=True, inline="always", error_model="numpy")
def _to_view(m, px, py, pz, x, y, z):
    """World point -> view frame (``m`` is view-to-world, camera at ``p``)."""
    x, y, z = x - px, y - py, z - pz
    return (
        m[0, 0] * x + m[1, 0] * y + m[2, 0] * z,
        m[0, 1] * x + m[1, 1] * y + m[2, 1] * z,
        m[0, 2] * x + m[1, 2] * y + m[2, 2] * z,
    )


@njit(cache=True, inline="always", error_model="numpy")
def _axis_to_view(m, x, y, z):
    return (
        m[0, 0] * x + m[1, 0] * y + m[2, 0] * z,
        m[0, 1] * x + m[1, 1] * y + m[2, 1] * z,
        m[0, 2] * x + m[1, 2] * y + m[2, 2] * z,
    )


@njit(cache=True, inline="always", error_model="numpy")
def _set_center(q, c):
    q[0], q[1], q[2] = c
    q[4] = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])


@njit(cache=True, error_model="numpy")
def _raster_ball(kind, q, gid, fx, fy, fz, radius, dirs, depth, ids, want_id, model, prm, rows, h, w, max_range):
    """Exact test of primitive ``q`` over the footprint of one ball bounding (part of) it, z-buffered.

    ERP footprints wider than ``_ROW_REFINE`` columns are narrowed row by row to the cone's exact
    longitude span (``rows``: sine and cosine of each row's latitude)."""
    dist = math.sqrt(fx * fx + fy * fy + fz * fz)
    lower = dist - radius  # no point of the ball is nearer than this
    if lower >= max_range:
        return
    i0, i1, j0, j1 = _footprint(model, prm, h, w, fx, fy, fz, dist, radius)
    dx, dy, dz = dirs[0], dirs[1], dirs[2]
    qt = (
        q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9],
        q[10], q[11], q[12], q[13], q[14], q[15], q[16], q[17], q[18], q[19],
    )  # fmt: skip
    refine = model == 0 and _ROW_REFINE <= j1 - j0 < w - 1 and dist > radius
    if refine:  # pixel in the cone <=> sin(lat) sin(lat_c) + cos(lat) cos(lat_c) cos(dlon) >= cos(alpha)
        rho = math.sqrt(fx * fx + fy * fy)
        s_c, c_c = fz / dist, rho / dist
        sa_m = min(1.0, radius / dist + _MARGIN)
        ca_m = math.sqrt(1.0 - sa_m * sa_m)
        cols = w / (2.0 * math.pi)
        ccol = (math.pi - _atan2_fast(fy, fx)) * cols
    for i in range(i0, i1 + 1):
        row = i * w
        a, b = j0, j1
        if refine:
            c = (ca_m - rows[0, i] * s_c) / (rows[1, i] * c_c)  # cos of the largest longitude offset
            if c > 1.0:
                continue
            if c > -1.0:
                half = (0.5 * math.pi - _asin_fast(c) + _MARGIN) * cols
                a, b = _span(ccol - half, ccol + half, w)
                a, b = max(a, j0), min(b, j1)
        for part in range(-1, 2):  # ERP columns may wrap: the parts of [a, b] left of, inside, right of [0, W)
            lo, hi = max(a, part * w), min(b, part * w + w - 1)
            if lo <= hi:
                off = row - part * w
                _scan_kind(kind, qt, gid, dx, dy, dz, depth, ids, want_id, off + lo, off + hi + 1)


@njit(cache=True, error_model="numpy")
def _raster(kind, q, gid, ax, ay, az, half_len, cross, dirs, depth, ids, want_id, model, prm, rows, h, w, max_range):
    """Rasterise primitive ``q`` whose extent is a segment (unit axis ``a``, half length ``half_len``, about
    the centre ``q[0:3]``) thickened by ``cross``. Elongated primitives that look big are covered by up to
    ``_MAX_SPLIT`` balls along the segment instead of one: far fewer pixels to test for poles and bars."""
    radius = math.sqrt(cross * cross + half_len * half_len)
    if q[4] - radius >= max_range:
        return
    k = 1
    if half_len > cross:
        if q[4] <= radius:
            k = _MAX_SPLIT
        else:  # balance footprint set-up cost against pixels tested (area ~ pi (r / (dist * pixel angle))^2)
            area = math.pi / (q[4] * prm[2]) ** 2
            best = _FOOTPRINT_COST + area * radius * radius
            for n in range(2, _MAX_SPLIT + 1):
                cost = n * (_FOOTPRINT_COST + area * (cross * cross + (half_len / n) ** 2))
                if cost < best:
                    best, k = cost, n
    seg = half_len / k
    r = math.sqrt(cross * cross + seg * seg)
    for s in range(k):
        off = (2 * s + 1 - k) * seg
        fx, fy, fz = q[0] + ax * off, q[1] + ay * off, q[2] + az * off
        _raster_ball(kind, q, gid, fx, fy, fz, r, dirs, depth, ids, want_id, model, prm, rows, h, w, max_range)


@njit(cache=True, error_model="numpy")
def _planes(dirs, depth, ids, want_id, ux, uy, uz, hg, hc, max_range):
    """Ground (``hg`` = camera height above it) and ceiling (``hc`` = its height above the camera) for
    every pixel; ``(ux, uy, uz)`` is world up in the view frame. Branch-free so it vectorises."""
    dx, dy, dz = dirs[0], dirs[1], dirs[2]
    if hg <= 0.0 or hc <= 0.0:  # camera inside the ground or the ceiling
        depth[:] = 0.0
        if want_id:
            ids[:] = 0 if hg <= 0.0 else 1
        return
    for p in range(depth.shape[0]):
        up = dx[p] * ux + dy[p] * uy + dz[p] * uz
        tg = hg / -up if up < 0.0 else _MISS
        tc = hc / up if up > 0.0 else _MISS
        t = min(min(tg, tc), max_range)
        depth[p] = t
        if want_id:
            ids[p] = -1 if t >= max_range else (0 if up < 0.0 else 1)


@njit(cache=True, inline="always", error_model="numpy")
def _slot(n, ns_b, nc_b, ns, nc):
    """The n-th primitive of an environment (its spheres, cylinders, boxes in turn): index within its kind's
    padded array and index ``g`` in the batch's padded order (spheres, then cylinders, then boxes)."""
    if n < ns_b:
        return n, n
    if n < ns_b + nc_b:
        return n - ns_b, ns + n - ns_b
    return n - ns_b - nc_b, ns + nc + n - ns_b - nc_b


@njit(cache=True, parallel=True, error_model="numpy")
def _render_kernel(
    dirs, scale, needs_scale, mounts, models, params, rows, h, w,
    pos, rot,
    s_c, s_r, s_n,
    c_c, c_r, c_h, c_a, c_n,
    b_c, b_h, b_y, b_n,
    ground_z, has_ground, ceil_z, has_ceil,
    max_range, out, ids, want_id,
):  # fmt: skip
    nb, nv = out.shape[0], out.shape[1]
    ns, nc = s_r.shape[1], c_r.shape[1]
    for k in prange(nb * nv):
        b = k // nv
        v = k - b * nv
        m = np.empty((3, 3))  # view -> world = body-to-world @ view-to-body
        for r in range(3):
            for c in range(3):
                m[r, c] = (
                    rot[b, r, 0] * mounts[v, 0, c] + rot[b, r, 1] * mounts[v, 1, c] + rot[b, r, 2] * mounts[v, 2, c]
                )
        px, py, pz = pos[b, 0], pos[b, 1], pos[b, 2]
        depth = out[b, v]
        idv = ids[b, v] if want_id else ids[0, 0]
        d = dirs[v]
        hg = pz - ground_z[b] if has_ground[b] else _MISS
        hc = ceil_z[b] - pz if has_ceil[b] else _MISS
        _planes(d, depth, idv, want_id, m[2, 0], m[2, 1], m[2, 2], hg, hc, max_range)
        q = np.empty(20)
        model, prm = models[v], params[v]
        for n in range(s_n[b] + c_n[b] + b_n[b]):
            i, g = _slot(n, s_n[b], c_n[b], ns, nc)
            gid = PRIM_OFFSET + g
            if g < ns:
                _set_center(q, _to_view(m, px, py, pz, s_c[b, i, 0], s_c[b, i, 1], s_c[b, i, 2]))
                r = s_r[b, i]
                q[3] = r
                q[5] = q[4] * q[4] - r * r
                kind, ax, ay, az, hl, cross = KIND_SPHERE, 0.0, 0.0, 1.0, 0.0, r
            elif g < ns + nc:
                _set_center(q, _to_view(m, px, py, pz, c_c[b, i, 0], c_c[b, i, 1], c_c[b, i, 2]))
                r, hl, a = c_r[b, i], c_h[b, i], c_a[b, i]
                q[3] = math.sqrt(r * r + hl * hl)
                q[5], q[6], q[7] = m[a, 0], m[a, 1], m[a, 2]  # world axis a in the view frame
                wp = -(q[0] * q[5] + q[1] * q[6] + q[2] * q[7])  # (origin - centre) . axis
                q[8], q[9], q[10], q[11] = wp, q[4] * q[4] - wp * wp, r * r, hl
                q[12] = ((hl if wp > 0.0 else -hl) - wp) if abs(wp) > hl else 0.0  # axial offset of the facing cap
                q[13] = 1.0 if q[9] <= q[10] and abs(wp) <= hl else 0.0  # the camera is inside
                kind, ax, ay, az, cross = KIND_CYLINDER, q[5], q[6], q[7], r
            else:
                _set_center(q, _to_view(m, px, py, pz, b_c[b, i, 0], b_c[b, i, 1], b_c[b, i, 2]))
                hx, hy, hz = b_h[b, i, 0], b_h[b, i, 1], b_h[b, i, 2]
                q[3] = math.sqrt(hx * hx + hy * hy + hz * hz)
                cy, sy = math.cos(b_y[b, i]), math.sin(b_y[b, i])
                q[5], q[6], q[7] = _axis_to_view(m, cy, sy, 0.0)
                q[8], q[9], q[10] = _axis_to_view(m, -sy, cy, 0.0)
                q[11], q[12], q[13] = m[2, 0], m[2, 1], m[2, 2]
                for e in range(3):  # (origin - centre) . axis, half extent
                    q[14 + e] = -(q[0] * q[5 + 3 * e] + q[1] * q[6 + 3 * e] + q[2] * q[7 + 3 * e])
                q[17], q[18], q[19] = hx, hy, hz
                e = 0 if hx >= hy and hx >= hz else (1 if hy >= hz else 2)  # split along the longest side
                hl = q[17 + e]
                cross = math.sqrt(max(q[3] * q[3] - hl * hl, 0.0))
                kind, ax, ay, az = KIND_BOX, q[5 + 3 * e], q[6 + 3 * e], q[7 + 3 * e]
            _raster(kind, q, gid, ax, ay, az, hl, cross, d, depth, idv, want_id, model, prm, rows, h, w, max_range)
        if needs_scale[v]:  # planar depth / outside the image circle; misses keep the max range
            sv = scale[v]
            for p in range(depth.shape[0]):
                depth[p] = depth[p] * sv[p] if depth[p] < max_range or sv[p] == 0.0 else max_range


def render_cpu(
    scenes: SceneBatch,
    tables: RigTables,
    position: np.ndarray,
    rotation: np.ndarray,
    max_range: float,
    want_id: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Stored depth ``(B, V, H*W)`` float32 and, if ``want_id``, hit ids ``(B, V, H*W)`` int32."""
    s = {name: np.ascontiguousarray(getattr(scenes, name).detach().cpu().numpy()) for name in _SCENE_FIELDS}
    bsz, nv = position.shape[0], tables.dirs.shape[0]
    npix = tables.height * tables.width
    out = np.empty((bsz, nv, npix), np.float32)
    ids = np.empty((bsz, nv, npix) if want_id else (1, 1, 1), np.int32)
    _render_kernel(
        tables.dirs_soa, tables.scale, tables.needs_scale, tables.mounts, tables.models, tables.params, tables.rows,
        tables.height, tables.width,
        np.ascontiguousarray(position, np.float64), np.ascontiguousarray(rotation, np.float64),
        s["sphere_center"], s["sphere_radius"], s["sphere_count"],
        s["cylinder_center"], s["cylinder_radius"], s["cylinder_half_length"], s["cylinder_axis"], s["cylinder_count"],
        s["box_center"], s["box_half_extents"], s["box_yaw"], s["box_count"],
        s["ground_z"], s["has_ground"], s["ceiling_z"], s["has_ceiling"],
        float(max_range), out, ids, want_id,
    )  # fmt: skip
    return out, (ids if want_id else None)


_SCENE_FIELDS = (
    "sphere_center", "sphere_radius", "sphere_count",
    "cylinder_center", "cylinder_radius", "cylinder_half_length", "cylinder_axis", "cylinder_count",
    "box_center", "box_half_extents", "box_yaw", "box_count",
    "ground_z", "has_ground", "ceiling_z", "has_ceiling",
)  # fmt: skip
