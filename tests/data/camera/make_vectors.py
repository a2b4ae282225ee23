#!/usr/bin/env python3
"""Golden vectors for recal's camera models (src/core/calib/camera/).

Writes, next to this file:

- pinhole.json: cv2.projectPoints for random cameras with 0, 4, 5, 8, 12
  and 14 distortion coefficients (thin prism and tilted sensor included),
  random poses and points; with each pixel, the exact normalised
  coordinates x/z, y/z of its point and cv2.undistortPointsIter's answer
  (a cross-check of the inverse), and whether the distortion map is
  one-to-one along the ray's radius (the inverse is asked only there);
- fisheye.json: cv2.fisheye.projectPoints likewise, with
  cv2.fisheye.undistortPoints as the cross-check;
- port.json: cameras behind flat ports (tilted, thick and zero-thickness,
  air/acrylic/water and other indices) with thesis, pinhole and fisheye
  lenses: the image of each point by an independent exact ray trace (a
  2-D root in the inside ray's normalised coordinates, found by a dense
  search then polished by scipy.optimize.least_squares, the lens applied
  by OpenCV), and the ray in the water of each pixel (traced forward
  through both planes by vector Snell);
- calibration_lsq.json: simulated camera calibrations (a distorting lens
  behind a tilted two-surface port, 80 samples of a marker held by the
  robot, 0.3 px noise, 20 parameters) and the solution of each by
  scipy.optimize.least_squares on an independent implementation of the
  same model (OpenCV's projection, the port by brentq on the 1-D root),
  for the accuracy comparison of the Rust estimator;
- gamma.json: scipy.special.gammaincc / scipy.stats.chi2.sf values and
  ln Q by mpmath (40 digits), far tails included, for the model check's
  p-value.

Run:  python3 -m venv /work/venv-vectors
      /work/venv-vectors/bin/pip install numpy scipy opencv-python-headless mpmath
      /work/venv-vectors/bin/python tests/data/camera/make_vectors.py
Seeded: the output is reproducible with the same library versions (they
are written into each file).
"""

import json
import os
import sys

import cv2
import mpmath
import numpy as np
import scipy
import scipy.optimize
import scipy.special
import scipy.stats

HERE = os.path.dirname(os.path.abspath(__file__))
RNG = np.random.default_rng(20240603)

VERSIONS = {
    "opencv": cv2.__version__,
    "numpy": np.__version__,
    "scipy": scipy.__version__,
    "mpmath": mpmath.__version__,
    "python": sys.version.split()[0],
}


def rodrigues(w):
    r, _ = cv2.Rodrigues(np.asarray(w, dtype=float).reshape(3, 1))
    return r


def quaternion(r):
    """[w, x, y, z] of a rotation matrix (w >= 0)."""
    q = np.empty(4)
    t = np.trace(r)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q[0] = 0.25 * s
        q[1] = (r[2, 1] - r[1, 2]) / s
        q[2] = (r[0, 2] - r[2, 0]) / s
        q[3] = (r[1, 0] - r[0, 1]) / s
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
        q[i + 1] = 0.25 * s
        q[0] = (r[k, j] - r[j, k]) / s
        q[j + 1] = (r[j, i] + r[i, j]) / s
        q[k + 1] = (r[k, i] + r[i, k]) / s
    if q[0] < 0:
        q = -q
    return q / np.linalg.norm(q)


def pose_json(r, t):
    return {"position": list(map(float, t)), "quaternion": list(map(float, quaternion(r)))}


def random_camera_pose():
    """A camera pose in E_b (base_from_camera) and OpenCV's rvec, tvec
    (camera_from_base)."""
    r_bc = rodrigues(RNG.uniform(-np.pi, np.pi, 3) * RNG.uniform(0, 1))
    p_bc = RNG.uniform(-500, 500, 3)
    r_cb = r_bc.T
    t_cb = -r_cb @ p_bc
    rvec, _ = cv2.Rodrigues(r_cb)
    return r_bc, p_bc, rvec.ravel(), t_cb


def random_matrix():
    f = RNG.uniform(300, 2000)
    fx = f * RNG.uniform(0.95, 1.05)
    fy = f * RNG.uniform(0.95, 1.05)
    cx = RNG.uniform(200, 800)
    cy = RNG.uniform(150, 600)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def random_distortion(n):
    d = np.zeros(14)
    d[0] = RNG.uniform(-0.4, 0.4)  # k1
    d[1] = RNG.uniform(-0.2, 0.2)  # k2
    d[2] = RNG.uniform(-0.005, 0.005)  # p1
    d[3] = RNG.uniform(-0.005, 0.005)  # p2
    d[4] = RNG.uniform(-0.05, 0.05)  # k3
    d[5:8] = RNG.uniform(-0.2, 0.2, 3)  # k4 k5 k6
    d[8:12] = RNG.uniform(-0.005, 0.005, 4)  # s1..s4
    d[12:14] = RNG.uniform(-0.05, 0.05, 2)  # tau_x tau_y
    return d[:n]


def distort_normalised(xy, d):
    """OpenCV's pinhole distortion of normalised points (before the tilt),
    written out for the monotonicity test."""
    k = np.zeros(14)
    k[: len(d)] = d
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    num = 1 + k[0] * r2 + k[1] * r2**2 + k[4] * r2**3
    den = 1 + k[5] * r2 + k[6] * r2**2 + k[7] * r2**3
    rho = num / den
    xd = x * rho + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x) + k[8] * r2 + k[9] * r2**2
    yd = y * rho + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y + k[10] * r2 + k[11] * r2**2
    return np.stack([xd, yd], axis=-1), rho, den


def one_to_one_along(xy, d):
    """Whether the distortion map has a positive Jacobian determinant (and
    positive ρ and denominator) on the segment from the centre to xy."""
    for s in np.linspace(0.0, 1.0, 65)[1:]:
        p = np.asarray(xy) * s
        h = 1e-7
        f0, rho, den = distort_normalised(p, d)
        if rho <= 0 or den <= 0:
            return False
        jx = (distort_normalised(p + [h, 0], d)[0] - distort_normalised(p - [h, 0], d)[0]) / (2 * h)
        jy = (distort_normalised(p + [0, h], d)[0] - distort_normalised(p - [0, h], d)[0]) / (2 * h)
        if jx[0] * jy[1] - jx[1] * jy[0] <= 0:
            return False
    return True


def points_in_view(r_bc, p_bc, count, max_tan):
    """Points in E_b in front of the camera within tan(angle) < max_tan."""
    pts = []
    while len(pts) < count:
        z = RNG.uniform(200, 3000)
        a, b = RNG.uniform(-max_tan, max_tan, 2)
        pc = np.array([a * z, b * z, z])
        pts.append(r_bc @ pc + p_bc)
    return np.array(pts)


def undistort_points(img, k, d):
    """OpenCV's iterative inverse, run to convergence (OpenCV 5 takes the
    criteria in undistortPoints, 4.x in undistortPointsIter)."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    src = img.reshape(-1, 1, 2)
    if hasattr(cv2, "undistortPointsIter"):
        out = cv2.undistortPointsIter(src, k, d, None, None, crit)
    else:
        out = cv2.undistortPoints(src, k, d, None, None, None, crit)
    return out.reshape(-1, 2)


def pinhole_cases():
    cases = []
    for n in [0, 4, 5, 8, 12, 14]:
        for _ in range(6):
            k = random_matrix()
            d = random_distortion(n)
            r_bc, p_bc, rvec, tvec = random_camera_pose()
            pts = points_in_view(r_bc, p_bc, 10, 0.8)
            # the optical axis itself, to hit r = 0
            pts = np.vstack([pts, r_bc @ np.array([0.0, 0.0, 900.0]) + p_bc])
            img, _ = cv2.projectPoints(pts, rvec, tvec, k, d if n else None)
            img = img.reshape(-1, 2)
            pc = (r_bc.T @ (pts - p_bc).T).T
            xy = pc[:, :2] / pc[:, 2:3]
            und = undistort_points(img, k, d if n else np.zeros(4))
            cases.append(
                {
                    "matrix": k.tolist(),
                    "distortion": list(map(float, d)),
                    "pose": pose_json(r_bc, p_bc),
                    "points": pts.tolist(),
                    "image": img.tolist(),
                    "normalised": xy.tolist(),
                    "opencv_undistorted": und.tolist(),
                    "one_to_one": [bool(one_to_one_along(p, d)) for p in xy],
                }
            )
    return cases


def fisheye_cases():
    cases = []
    for _ in range(24):
        k = random_matrix()
        d = np.array(
            [
                RNG.uniform(-0.1, 0.1),
                RNG.uniform(-0.05, 0.05),
                RNG.uniform(-0.01, 0.01),
                RNG.uniform(-0.005, 0.005),
            ]
        )
        r_bc, p_bc, rvec, tvec = random_camera_pose()
        pts = points_in_view(r_bc, p_bc, 10, 2.5)
        pts = np.vstack([pts, r_bc @ np.array([0.0, 0.0, 700.0]) + p_bc])
        img, _ = cv2.fisheye.projectPoints(
            pts.reshape(-1, 1, 3), rvec.reshape(3, 1), tvec.reshape(3, 1), k, d
        )
        img = img.reshape(-1, 2)
        pc = (r_bc.T @ (pts - p_bc).T).T
        xy = pc[:, :2] / pc[:, 2:3]
        und = cv2.fisheye.undistortPoints(
            img.reshape(-1, 1, 2),
            k,
            d,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15),
        ).reshape(-1, 2)
        cases.append(
            {
                "matrix": k.tolist(),
                "distortion": list(map(float, d)),
                "pose": pose_json(r_bc, p_bc),
                "points": pts.tolist(),
                "image": img.tolist(),
                "normalised": xy.tolist(),
                "opencv_undistorted": und.tolist(),
                "one_to_one": [bool(fisheye_one_to_one(p, d)) for p in xy],
            }
        )
    return cases


def fisheye_one_to_one(xy, d):
    """Whether θ_d(θ) increases on [0, θ] of the ray."""
    th = np.arctan(np.hypot(*xy))
    t = np.linspace(0.0, th, 400)
    t2 = t * t
    dtd = 1 + 3 * d[0] * t2 + 5 * d[1] * t2**2 + 7 * d[2] * t2**3 + 9 * d[3] * t2**4
    return bool(np.all(dtd > 0))


# ---------------------------------------------------------------- the port


def refract(v, n, mu):
    c = n @ v
    k = 1 - mu * mu * (1 - c * c)
    if k < 0:
        return None
    return mu * v + (np.sqrt(k) - mu * c) * n


def trace(port, d_in):
    """The ray in the water (origin on the outer plane, unit direction)."""
    n = np.asarray(port["normal"])
    d, t = port["distance"], port["thickness"]
    ri = port["refractive_index"]
    d_in = d_in / np.linalg.norm(d_in)
    p1 = d_in * d / (n @ d_in)
    if t > 0:
        dg = refract(d_in, n, ri["inside"] / ri["glass"])
        p2 = p1 + dg * t / (n @ dg)
        dw = refract(dg, n, ri["glass"] / ri["outside"])
    else:
        p2 = p1
        dw = refract(d_in, n, ri["inside"] / ri["outside"])
    return p2, dw / np.linalg.norm(dw)


def inside_ray_to(port, x):
    """The inside direction whose traced ray passes through x (camera
    coordinates): a 2-D root in (a, b) = the inside ray's x/z, y/z."""
    n = np.asarray(port["normal"])
    h = n @ x
    # two unit vectors spanning the plane perpendicular to n
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)

    def miss(ab):
        p2, dw = trace(port, np.array([ab[0], ab[1], 1.0]))
        lam = (h - n @ p2) / (n @ dw)
        y = p2 + lam * dw - x
        return np.array([y @ u, y @ w])

    # dense search around the point's own direction, then polish
    a0, b0 = x[0] / x[2], x[1] / x[2]
    best = None
    for s in np.linspace(0.3, 1.1, 33):
        for da in np.linspace(-0.02, 0.02, 5):
            for db in np.linspace(-0.02, 0.02, 5):
                ab = np.array([a0 * s + da, b0 * s + db])
                try:
                    m = np.linalg.norm(miss(ab))
                except (TypeError, FloatingPointError):
                    continue
                if np.isfinite(m) and (best is None or m < best[0]):
                    best = (m, ab)
    sol = scipy.optimize.least_squares(
        miss, best[1], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000
    )
    for _ in range(3):
        # a few Newton polishes with central differences
        j = np.empty((2, 2))
        for k in range(2):
            e = np.zeros(2)
            e[k] = 1e-7 * max(1.0, abs(sol.x[k]))
            j[:, k] = (miss(sol.x + e) - miss(sol.x - e)) / (2 * e[k])
        sol.x = sol.x - np.linalg.solve(j, miss(sol.x))
    res = np.linalg.norm(miss(sol.x))
    assert res < 1e-9, res
    d_in = np.array([sol.x[0], sol.x[1], 1.0])
    return d_in / np.linalg.norm(d_in), res


def random_port():
    tilt = RNG.uniform(0, 0.15) if RNG.uniform() < 0.7 else 0.0
    az = RNG.uniform(-np.pi, np.pi)
    n = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    kind = RNG.integers(0, 3)
    thickness = [0.0, RNG.uniform(3, 25), RNG.uniform(3, 25)][kind]
    glass = [1.49, 1.49, 1.77][kind] if RNG.uniform() < 0.8 else RNG.uniform(1.3, 1.9)
    outside = RNG.choice([1.333, 1.34, RNG.uniform(1.0, 1.6)])
    return {
        "normal": list(map(float, n)),
        "distance": float(RNG.uniform(2, 80)),
        "thickness": float(thickness),
        "refractive_index": {"inside": 1.0, "glass": float(glass), "outside": float(outside)},
    }


def lens_image(lens, d_in):
    """OpenCV's image of the direction d_in (camera coordinates)."""
    p = d_in.reshape(1, 3)
    k = np.array(lens["matrix"])
    if lens["model"] == "fisheye":
        img, _ = cv2.fisheye.projectPoints(
            p.reshape(1, 1, 3), np.zeros((3, 1)), np.zeros((3, 1)), k, np.array(lens["distortion"])
        )
    else:
        d = np.array(lens["distortion"]) if lens["distortion"] else None
        img, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k, d)
    return img.reshape(2)


def random_lens():
    kind = RNG.integers(0, 3)
    if kind == 0:
        f = RNG.uniform(4, 12)
        s = RNG.uniform(80, 150, 2)
        pp = RNG.uniform(200, 600, 2)
        return {
            "model": "thesis",
            "focal_length": float(f),
            "scale": list(map(float, s)),
            "principal_point": list(map(float, pp)),
            "matrix": [[f * s[0], 0, pp[0]], [0, f * s[1], pp[1]], [0, 0, 1.0]],
            "distortion": [],
        }
    if kind == 1:
        n = int(RNG.choice([0, 4, 5, 8, 12, 14]))
        d = random_distortion(n) * 0.5
        return {"model": "pinhole", "matrix": random_matrix().tolist(), "distortion": list(map(float, d))}
    d = [RNG.uniform(-0.05, 0.05), RNG.uniform(-0.02, 0.02), 0.0, 0.0]
    return {"model": "fisheye", "matrix": random_matrix().tolist(), "distortion": d}


def port_cases():
    cases = []
    for _ in range(40):
        port = random_port()
        lens = random_lens()
        r_bc, p_bc, _, _ = random_camera_pose()
        n = np.asarray(port["normal"])
        outer = port["distance"] + port["thickness"]
        points, image, rays_origin, rays_direction, residual = [], [], [], [], []
        while len(points) < 8:
            # a point beyond the outer surface, within ~40° of the axis
            z = RNG.uniform(outer + 1.0, 3000) if RNG.uniform() < 0.8 else RNG.uniform(outer + 0.5, outer + 30)
            a, b = RNG.uniform(-0.7, 0.7, 2)
            pc = np.array([a * z, b * z, z])
            if n @ pc <= outer + 1e-3:
                continue
            d_in, res = inside_ray_to(port, pc)
            if lens["model"] == "pinhole" and lens["distortion"]:
                xy = d_in[:2] / d_in[2]
                if not one_to_one_along(xy, lens["distortion"]):
                    continue
            uv = lens_image(lens, d_in)
            o, dw = trace(port, d_in)
            points.append((r_bc @ pc + p_bc).tolist())
            image.append(uv.tolist())
            rays_origin.append((r_bc @ o + p_bc).tolist())
            rays_direction.append((r_bc @ dw).tolist())
            residual.append(float(res))
        cases.append(
            {
                "lens": lens,
                "port": port,
                "pose": pose_json(r_bc, p_bc),
                "points": points,
                "image": image,
                "ray_origin": rays_origin,
                "ray_direction": rays_direction,
                "trace_residual_mm": residual,
            }
        )
    return cases


def q_mp(a, x):
    """Q(a, x) to 40 digits by mpmath."""
    mpmath.mp.dps = 40
    return mpmath.gammainc(mpmath.mpf(a), mpmath.mpf(x), mpmath.inf, regularized=True)


def ln_q_mp(a, x):
    """ln Q(a, x) by mpmath (finite where Q underflows a double)."""
    return float(mpmath.log(q_mp(a, x)))


def gamma_cases():
    """Q(a, x) and ln Q by mpmath (the reference), tails included, with
    scipy.special.gammaincc's Q and scipy.stats.chi2.sf beside them."""
    out = []
    for a in [0.5, 1.0, 1.5, 2.5, 5.0, 10.0, 17.0, 50.0, 150.0, 500.0, 2000.0]:
        for rel in [0.01, 0.2, 0.6, 0.9, 1.0, 1.1, 1.5, 2.0, 3.0, 5.0, 8.0, 40.0]:
            x = a * rel
            q = float(scipy.special.gammaincc(a, x))
            out.append(
                {"a": a, "x": x, "q_scipy": q, "q": float(q_mp(a, x)), "log_q": ln_q_mp(a, x)}
            )
    chi = []
    for dof in [1, 2, 3, 7, 12, 30, 94, 194, 500]:
        for rel in [0.1, 0.5, 0.9, 1.0, 1.2, 1.6, 2.5, 4.0, 10.0, 100.0]:
            x = dof * rel
            p = float(scipy.stats.chi2.sf(x, dof))
            chi.append(
                {
                    "chi2": x,
                    "dof": dof,
                    "p_scipy": p,
                    "p": float(q_mp(dof / 2, x / 2)),
                    "log_p": ln_q_mp(dof / 2, x / 2),
                }
            )
    return {"gammaincc": out, "chi2_sf": chi}


# ------------------------------------------------- the calibration vs scipy


class NotVisible(Exception):
    """A point not beyond the port's outer surface."""


def inside_direction_1d(port, x):
    """The inside direction to x by the 1-D root in the inside angle
    (scipy.optimize.brentq on the bracket [0, θ_max))."""
    n = np.asarray(port["normal"])
    d, t = port["distance"], port["thickness"]
    ri = port["refractive_index"]
    kg, kw = ri["inside"] / ri["glass"], ri["inside"] / ri["outside"]
    h = n @ x
    if h <= d + t:
        raise NotVisible()
    xp = x - h * n
    rho = np.linalg.norm(xp)
    if rho == 0:
        return n.copy()
    e = xp / rho
    lw = h - d - t

    def term(k, s):
        return k * s / np.sqrt(1 - k * k * s * s)

    def f(th):
        s = np.sin(th)
        return d * np.tan(th) + (t * term(kg, s) if t > 0 else 0.0) + lw * term(kw, s) - rho

    hi = np.pi / 2
    for k, active in [(kg, t > 0), (kw, True)]:
        if active and k > 1:
            hi = min(hi, np.arcsin(1 / k))
    hi = hi * (1 - 1e-15)
    th = scipy.optimize.brentq(f, 0.0, hi, xtol=1e-300, rtol=8.9e-16, maxiter=500)
    return np.sin(th) * e + np.cos(th) * n


def calib_model(x, samples, lens_n, port_fixed):
    """Residuals (px) of the calibration model at parameters x =
    [rotation vector of R_bc (3), P_bc (3), fx, fy, cx, cy, distortion
    (lens_n), port distance, n_x, n_y, marker (3)]."""
    r_bc = rodrigues(x[0:3])
    p_bc = x[3:6]
    fx, fy, cx, cy = x[6:10]
    dist = x[10 : 10 + lens_n]
    i = 10 + lens_n
    nx, ny = x[i + 1], x[i + 2]
    if not (x[i] > 0 and nx * nx + ny * ny < 1 and fx > 0 and fy > 0):
        # outside the parameters' domain: a residual no step will keep
        return np.full(2 * len(samples), 1e6)
    nz = np.sqrt(1 - nx * nx - ny * ny)
    port = dict(port_fixed, distance=x[i], normal=[nx, ny, nz])
    m = x[i + 3 : i + 6]
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    out = np.empty(2 * len(samples))
    for j, (r_t, p_t, uv) in enumerate(samples):
        pb = r_t @ m + p_t
        pc = r_bc.T @ (pb - p_bc)
        d_in = inside_direction_1d(port, pc)
        img, _ = cv2.projectPoints(d_in.reshape(1, 3), np.zeros(3), np.zeros(3), k, dist)
        out[2 * j : 2 * j + 2] = img.reshape(2) - uv
    return out


def calib_residuals(x, samples, lens_n, port_fixed):
    """calib_model for the solver: a point not beyond the window is a
    residual no step will keep."""
    try:
        return calib_model(x, samples, lens_n, port_fixed)
    except NotVisible:
        return np.full(2 * len(samples), 1e6)


def calibration_cases():
    """Simulated calibrations (0.3 px noise) solved by
    scipy.optimize.least_squares (Levenberg–Marquardt, finite-difference
    Jacobian, x_scale='jac') from a start near the truth. Cases 0-3: the
    marker 0.25-0.75 m from the camera, every parameter refined (20,
    the port's distance and normal included: at this range the window's
    offset is observable); cases 4-5: 0.9-1.7 m away, the port given (17
    parameters: there its distance is not observable, std ~100 mm)."""
    cases = []
    sigma = 0.3
    for c in range(6):
        close = c < 4
        rng = np.random.default_rng(500 + c)
        centre = np.array([0.0, 0.0, 300.0])
        half = np.array([150.0, 150.0, 200.0]) if close else np.array([250.0, 250.0, 200.0])
        marker = np.array([10.0, -20.0, 80.0])
        lens_n = 4
        dist = np.array([-0.18, 0.06, 0.0008, -0.0005]) * rng.uniform(0.5, 1.5)
        k = np.array([[820.0, 0, 645.0], [0, 815.0, 470.0], [0, 0, 1]]) + np.diag([rng.uniform(-20, 20)] * 2 + [0])
        tilt = rng.uniform(0, 0.05)
        port_fixed = {
            "thickness": float(rng.uniform(5, 12)),
            "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333},
        }
        d_port = float(rng.uniform(15, 40))
        normal = [0.0, float(np.sin(tilt)), float(np.cos(tilt))]
        # the camera looking at the centre
        direction = rng.normal(size=3)
        direction[2] = abs(direction[2]) + 0.5
        direction /= np.linalg.norm(direction)
        eye = centre + direction * (rng.uniform(420, 500) if close else rng.uniform(1200, 1500))
        z = (centre - eye) / np.linalg.norm(centre - eye)
        helper = np.array([0, 0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0, 0])
        xa = np.cross(helper, z)
        xa /= np.linalg.norm(xa)
        r_bc = np.column_stack([xa, np.cross(z, xa), z])
        rvec = cv2.Rodrigues(r_bc)[0].ravel()
        truth = np.concatenate(
            [rvec, eye, [k[0, 0], k[1, 1], k[0, 2], k[1, 2]], dist, [d_port, normal[0], normal[1]], marker]
        )
        samples = []
        while len(samples) < 80:
            p = centre + rng.uniform(-1, 1, 3) * half
            r_t = rodrigues(rng.uniform(-0.7, 0.7, 3))
            try:
                uv = calib_model(truth, [(r_t, p, np.zeros(2))], lens_n, port_fixed)
            except NotVisible:
                continue
            if not (20 < uv[0] < 1260 and 20 < uv[1] < 940):
                continue
            noisy = uv + rng.normal(0, sigma, 2)
            samples.append((r_t, p, noisy))
        start = truth.copy()
        start[0:3] += rng.normal(0, 0.01, 3)
        start[3:6] += rng.normal(0, 10, 3)
        start[6:10] = [800, 800, 640, 480]
        start[10:14] = 0.0
        if close:
            start[14] += 5.0
            start[15:17] = 0.0
        start[17:20] += [3, -2, 4]
        free = np.ones(20, dtype=bool)
        if not close:
            free[14:17] = False

        def fun(y):
            x = start.copy()
            x[free] = y
            return calib_residuals(x, samples, lens_n, port_fixed)

        sol = scipy.optimize.least_squares(
            fun, start[free], method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=40000
        )
        xs = start.copy()
        xs[free] = sol.x
        res = sol.fun.reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
        cases.append(
            {
                "sigma": sigma,
                "refine": ["pose", "matrix", "distortion", "port", "marker"]
                if close
                else ["pose", "matrix", "distortion", "marker"],
                "truth": {
                    "pose": pose_json(rodrigues(truth[0:3]), truth[3:6]),
                    "matrix": k.tolist(),
                    "distortion": list(map(float, dist)),
                    "port": dict(port_fixed, distance=d_port, normal=normal),
                    "marker": marker.tolist(),
                },
                "start": {
                    "matrix": [[800.0, 0, 640.0], [0, 800.0, 480.0], [0, 0, 1.0]],
                    "distortion": [0.0] * lens_n,
                    "port": dict(port_fixed, distance=float(start[14]), normal=[float(start[15]), float(start[16]), float(np.sqrt(1 - start[15] ** 2 - start[16] ** 2))]),
                    "marker": list(map(float, start[17:20])),
                },
                "samples": [
                    {"tool_pose": pose_json(r_t, p), "image": list(map(float, uv))}
                    for r_t, p, uv in samples
                ],
                "scipy": {
                    "status": int(sol.status),
                    "nfev": int(sol.nfev),
                    "residual_rms": rms,
                    "pose": pose_json(rodrigues(xs[0:3]), xs[3:6]),
                    "position_error": float(np.linalg.norm(xs[3:6] - truth[3:6])),
                    "parameters": list(map(float, xs[6:])),
                },
            }
        )
        print(
            "calibration case", c, sol.status, sol.nfev, rms, cases[-1]["scipy"]["position_error"], flush=True
        )
    return cases


def write(name, cases):
    path = os.path.join(HERE, name)
    with open(path, "w") as f:
        json.dump(
            {"generator": "make_vectors.py", "versions": VERSIONS, "cases": cases},
            f,
            indent=1,
            allow_nan=False,
        )
        f.write("\n")
    print(name, len(cases) if isinstance(cases, list) else "")


if __name__ == "__main__":
    np.seterr(all="raise")
    write("pinhole.json", pinhole_cases())
    write("fisheye.json", fisheye_cases())
    write("port.json", port_cases())
    write("gamma.json", gamma_cases())
    write("calibration_lsq.json", calibration_cases())
