#!/usr/bin/env python3
"""Test vectors for recal's β kinematics and robot calibration (issue 32).

An implementation independent of recal's Rust: plain 4x4 products of the
elementary transforms, in both DH conventions with Hayati's β,

    standard  A_i = Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β)
    modified  A_i = Rx(α) Tx(a) Ry(β) Rz(θ) Tz(d)

(θ = q + offset for revolute joints, d = q + offset for prismatic ones), and
the geometric Jacobian from the frame just before each joint's variable
factor. Where roboticstoolbox-python is installed, every FK pose and
Jacobian is also computed by its ETS (the same factor sequence as an
elementary transform sequence) and must agree to 1e-9.

Outputs (beside this file):
- fk_vectors.json: random chains (both conventions, revolute and prismatic
  joints, β on some joints, base and tool) with poses and Jacobians;
- kinematic_standard.json, kinematic_modified.json: a KUKA-like 6R arm
  (axes 2 and 3 parallel, β on the joint between them) whose true geometry
  differs from nominal in every parameter class; noise-free samples and
  validation samples measured by an instrument in its own frame;
- kinematic_noisy.json: the standard arm with 0.02 mm instrument noise, and
  the fit of a generic solver (scipy.optimize.least_squares, numerically
  differentiated) over the identifiable parameters listed in the file, with
  its validation RMS and that of the nominal joints (base and tool fitted).

Run:  python3 make_vectors.py   (numpy, scipy; roboticstoolbox-python optional)
"""

import json
import math
import os

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

try:
    import roboticstoolbox as rtb
    from roboticstoolbox import ET
    from spatialmath import SE3
except ImportError:  # pragma: no cover
    rtb = None

HERE = os.path.dirname(os.path.abspath(__file__))


def rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def ry(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def tx(v):
    m = np.eye(4)
    m[0, 3] = v
    return m


def tz(v):
    m = np.eye(4)
    m[2, 3] = v
    return m


def factors(conv, j, q):
    """The elementary factors of A_i as (matrix, is_joint_variable)."""
    rev = j["type"] == "revolute"
    theta = q + j.get("offset", 0.0) if rev else j.get("theta", 0.0)
    d = j.get("d", 0.0) if rev else q + j.get("offset", 0.0)
    beta = j.get("beta")
    if conv == "standard":
        out = [(rz(theta), rev), (tz(d), not rev), (tx(j["a"]), False), (rx(j["alpha"]), False)]
        if beta is not None:
            out.append((ry(beta), False))
    else:
        out = [(rx(j["alpha"]), False), (tx(j["a"]), False)]
        if beta is not None:
            out.append((ry(beta), False))
        out += [(rz(theta), rev), (tz(d), not rev)]
    return out


def fk_and_jacobian(robot, q):
    """Tool pose (4x4) and geometric Jacobian (6 x n, [v; ω] in the base
    frame, for the tool origin)."""
    t = np.array(robot["base"], dtype=float)
    axes = []
    for j, qi in zip(robot["joints"], q):
        for m, var in factors(robot["convention"], j, qi):
            if var:
                axes.append((t[:3, 2].copy(), t[:3, 3].copy(), j["type"]))
            t = t @ m
    t = t @ np.array(robot["tool"], dtype=float)
    p = t[:3, 3]
    jac = np.zeros((6, len(q)))
    for i, (z, o, kind) in enumerate(axes):
        if kind == "revolute":
            jac[:3, i] = np.cross(z, p - o)
            jac[3:, i] = z
        else:
            jac[:3, i] = z
    return t, jac


def rtb_fk_and_jacobian(robot, q):
    """The same with roboticstoolbox's ETS: base ⊕ factors ⊕ tool; the joint
    variables are q + offset (the ETS has no offsets)."""
    ets = ET.SE3(SE3(np.array(robot["base"], dtype=float), check=False))
    qv = []
    for j, qi in zip(robot["joints"], q):
        rev = j["type"] == "revolute"
        a, al, beta = j["a"], j["alpha"], j.get("beta")
        if robot["convention"] == "standard":
            ets = ets * (ET.Rz() if rev else ET.Rz(j.get("theta", 0.0)))
            ets = ets * (ET.tz(j.get("d", 0.0)) if rev else ET.tz())
            ets = ets * ET.tx(a) * ET.Rx(al)
            if beta is not None:
                ets = ets * ET.Ry(beta)
        else:
            ets = ets * ET.Rx(al) * ET.tx(a)
            if beta is not None:
                ets = ets * ET.Ry(beta)
            ets = ets * (ET.Rz() if rev else ET.Rz(j.get("theta", 0.0)))
            ets = ets * (ET.tz(j.get("d", 0.0)) if rev else ET.tz())
        qv.append(qi + j.get("offset", 0.0))
    ets = ets * ET.SE3(SE3(np.array(robot["tool"], dtype=float), check=False))
    return np.array(ets.fkine(qv).A), np.array(ets.jacob0(qv))


def pose_matrix(rotvec, t):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t
    return m


def random_robot(rng, conv, n):
    joints = []
    for _ in range(n):
        j = {
            "type": "prismatic" if rng.random() < 0.3 else "revolute",
            "a": float(rng.uniform(-300, 300)),
            "alpha": float(rng.uniform(-3, 3)),
            "offset": float(rng.uniform(-1, 1)),
        }
        if j["type"] == "revolute":
            j["d"] = float(rng.uniform(-300, 300))
        else:
            j["theta"] = float(rng.uniform(-3, 3))
        if rng.random() < 0.5:
            j["beta"] = float(rng.uniform(-0.5, 0.5))
        joints.append(j)
    base = pose_matrix(rng.uniform(-1, 1, 3), rng.uniform(-200, 200, 3))
    tool = pose_matrix(rng.uniform(-1, 1, 3), rng.uniform(-100, 100, 3))
    return {
        "convention": conv,
        "joints": joints,
        "base": base.tolist(),
        "tool": tool.tolist(),
    }


def fk_cases(rng):
    cases = []
    checked_rtb = 0
    for k in range(16):
        conv = "standard" if k % 2 == 0 else "modified"
        robot = random_robot(rng, conv, 6 if k < 12 else int(rng.integers(1, 8)))
        samples = []
        for _ in range(4):
            q = rng.uniform(-3, 3, len(robot["joints"]))
            for i, j in enumerate(robot["joints"]):
                if j["type"] == "prismatic":
                    q[i] *= 100.0
            t, jac = fk_and_jacobian(robot, q)
            if rtb is not None:
                t2, jac2 = rtb_fk_and_jacobian(robot, q)
                assert np.abs(t - t2).max() < 1e-9, (t, t2)
                assert np.abs(jac - jac2).max() < 1e-9, (jac, jac2)
                checked_rtb += 1
            samples.append({"joints": q.tolist(), "pose": t.tolist(), "jacobian": jac.tolist()})
        cases.append({"robot": robot, "samples": samples})
    return cases, checked_rtb


# ---------------------------------------------------------------- calibration

DEG = math.pi / 180.0
LIMITS = [(-170, 170), (-150, -10), (-110, 150), (-185, 185), (-120, 120), (-350, 350)]


def kuka_like(conv):
    """A KUKA-like 6R arm; axes 2 and 3 parallel with a β on the joint
    between them; the wrist axes meet; the tool point 180 mm out of the
    flange and 60 mm off its axis."""
    h = math.pi / 2
    if conv == "standard":
        rows = [  # a, alpha, d, beta
            (260.0, -h, 675.0, None),
            (680.0, 0.0, 0.0, 0.0),
            (35.0, h, 0.0, None),
            (0.0, -h, 670.0, None),
            (0.0, h, 0.0, None),
            (0.0, 0.0, 115.0, None),
        ]
    else:
        rows = [  # alpha_{i-1}, a_{i-1}, d_i, beta
            (0.0, 0.0, 675.0, None),
            (260.0, -h, 0.0, None),
            (680.0, 0.0, 0.0, 0.0),
            (35.0, h, 670.0, None),
            (0.0, -h, 0.0, None),
            (0.0, h, 115.0, None),
        ]
    joints = []
    for (a, al, d, beta), (lo, hi) in zip(rows, LIMITS):
        j = {"type": "revolute", "a": a, "alpha": al, "d": d, "offset": 0.0,
             "limits": [lo * DEG, hi * DEG]}
        if beta is not None:
            j["beta"] = beta
        joints.append(j)
    return {
        "convention": conv,
        "joints": joints,
        "base": np.eye(4).tolist(),
        "tool": pose_matrix([0, 0, 0], [60.0, 0.0, 180.0]).tolist(),
    }


def joint_names(robot):
    """The parameter list of recal (Chain::identification_parameters):
    a, alpha, d | theta, offset, [beta] per joint."""
    out = []
    for i, j in enumerate(robot["joints"]):
        fixed = "d" if j["type"] == "revolute" else "theta"
        for f in ["a", "alpha", fixed, "offset"] + (["beta"] if "beta" in j else []):
            out.append((i, f))
    return out


def perturbed(robot, rng):
    """The true robot: every joint parameter off by 0.1-0.5 mm or
    0.2-1 mrad (β by 0.8 mrad), in the robot's own base frame."""
    truth = json.loads(json.dumps(robot))
    for j in truth["joints"]:
        for f in ("a", "d"):
            j[f] = j.get(f, 0.0) + float(rng.choice([-1, 1]) * rng.uniform(0.1, 0.5))
        for f in ("alpha", "offset"):
            j[f] = j.get(f, 0.0) + float(rng.choice([-1, 1]) * rng.uniform(2e-4, 1e-3))
        if "beta" in j:
            j["beta"] += 8e-4
    return truth


INSTRUMENT_FROM_BASE = pose_matrix([0.15, -0.1, 2.2], [2400.0, -900.0, 350.0])
TRUE_TOOL = [60.7, -0.4, 180.9]


def measure(truth, q):
    """Where the instrument sees the tool point of the true robot."""
    robot = dict(truth)
    robot["base"] = INSTRUMENT_FROM_BASE.tolist()
    robot["tool"] = pose_matrix([0, 0, 0], TRUE_TOOL).tolist()
    return fk_and_jacobian(robot, q)[0][:3, 3]


def configurations(rng, n):
    lo = np.array([l for l, _ in LIMITS]) * DEG
    hi = np.array([h for _, h in LIMITS]) * DEG
    return [rng.uniform(lo, hi) for _ in range(n)]


def unpack(robot, names, x, base0, tool0):
    """A robot from a parameter vector over `names` (others as in robot,
    base0 [rotvec, t], tool0 [t])."""
    r = json.loads(json.dumps(robot))
    bw, bt, tt = np.array(base0[0], float), np.array(base0[1], float), np.array(tool0, float)
    for name, v in zip(names, x):
        if name.startswith("joints["):
            i = int(name[7:name.index("]")])
            r["joints"][i][name.split(".")[1]] = float(v)
        elif name.startswith("base.position."):
            bt["xyz".index(name[-1])] = v
        elif name.startswith("base.rotation."):
            bw["xyz".index(name[-1])] = v
        elif name.startswith("tool.position."):
            tt["xyz".index(name[-1])] = v
    r["base"] = pose_matrix(bw, bt).tolist()
    r["tool"] = pose_matrix([0, 0, 0], tt).tolist()
    return r


def value_of(robot, name, base0, tool0):
    if name.startswith("joints["):
        i = int(name[7:name.index("]")])
        return robot["joints"][i].get(name.split(".")[1], 0.0)
    k = "xyz".index(name[-1])
    if name.startswith("base.position."):
        return base0[1][k]
    if name.startswith("base.rotation."):
        return base0[0][k]
    return tool0[k]


def kabsch(model_pts, measured):
    """Rotation vector and translation of the rigid map model → measured."""
    a, b = np.array(model_pts), np.array(measured)
    ca, cb = a.mean(0), b.mean(0)
    h = (a - ca).T @ (b - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    return Rotation.from_matrix(r).as_rotvec(), cb - r @ ca


def positions(robot, qs):
    return np.array([fk_and_jacobian(robot, q)[0][:3, 3] for q in qs])


def generic_fit(robot, names, qs, measured):
    """scipy least squares over `names`, numerically differentiated, from
    the nominal joints with the base from Kabsch and the nominal tool."""
    tool0 = list(np.array(robot["tool"])[:3, 3])
    bw, bt = kabsch(positions(robot, qs), measured)
    base0 = (list(bw), list(bt))
    x0 = np.array([value_of(robot, n, base0, tool0) for n in names])
    meas = np.array(measured)

    def res(x):
        return (positions(unpack(robot, names, x, base0, tool0), qs) - meas).ravel()

    sol = least_squares(res, x0, method="lm", x_scale="jac", ftol=1e-15, xtol=1e-15,
                        gtol=1e-15, max_nfev=20000)
    return unpack(robot, names, sol.x, base0, tool0), dict(zip(names, sol.x.tolist())), sol


def rms(a, b):
    return float(np.sqrt(np.mean(np.sum((np.array(a) - np.array(b)) ** 2, axis=1))))


def unidentifiable(conv):
    """The parameters recal must find unidentifiable for kuka_like(conv),
    by the model's structure (derived by hand, see docs/kinematic.md)."""
    if conv == "standard":
        # the base absorbs d1, θ1; the pair of axes 2-3 with β has one
        # parameter too many (d3 is dropped); the tool point absorbs a6,
        # α6, d6 and θ6
        return ["joints[0].d", "joints[0].offset", "joints[2].d",
                "joints[5].a", "joints[5].alpha", "joints[5].d", "joints[5].offset"]
    # modified: the base absorbs α0, a0, θ1, d1; d3 as above; the tool
    # point absorbs d6 and θ6
    return ["joints[0].a", "joints[0].alpha", "joints[0].d", "joints[0].offset",
            "joints[2].d", "joints[5].d", "joints[5].offset"]


def calibration_case(rng, conv, noise, n_samples, n_validation, with_generic):
    nominal = kuka_like(conv)
    truth = perturbed(nominal, rng)
    qs = configurations(rng, n_samples)
    qv = configurations(rng, n_validation)
    true_s = [measure(truth, q) for q in qs]
    true_v = [measure(truth, q) for q in qv]
    meas_s = [p + rng.normal(0, noise, 3) if noise > 0 else p for p in true_s]
    meas_v = [p + rng.normal(0, noise, 3) if noise > 0 else p for p in true_v]
    dropped = unidentifiable(conv)
    names = [f"joints[{i}].{f}" for i, f in joint_names(nominal)]
    names += [f"base.{k}.{a}" for k in ("position", "rotation") for a in "xyz"]
    names += [f"tool.position.{a}" for a in "xyz"]
    identified = [n for n in names if n not in dropped]
    out = {
        "nominal": nominal,
        "truth": truth,
        "instrument_from_base": INSTRUMENT_FROM_BASE.tolist(),
        "true_tool": TRUE_TOOL,
        "noise_mm": noise,
        "samples": [{"joints": q.tolist(), "position": m.tolist(), "true_position": t.tolist()}
                    for q, m, t in zip(qs, meas_s, true_s)],
        "validation": [{"joints": q.tolist(), "position": m.tolist(), "true_position": t.tolist()}
                       for q, m, t in zip(qv, meas_v, true_v)],
        "unidentifiable": dropped,
        "identified": identified,
    }
    if with_generic:
        fitted, params, sol = generic_fit(nominal, identified, qs, meas_s)
        nominal_fit, _, _ = generic_fit(
            nominal, [n for n in identified if not n.startswith("joints[")], qs, meas_s)
        out["generic"] = {
            "solver": "scipy.optimize.least_squares(method='lm', x_scale='jac', 2-point "
                      "differences, ftol=xtol=gtol=1e-15)",
            "nfev": int(sol.nfev),
            "parameters": params,
            "sample_rms": rms(positions(fitted, qs), meas_s),
            "validation_rms": rms(positions(fitted, qv), meas_v),
            "validation_rms_true": rms(positions(fitted, qv), true_v),
        }
        out["nominal_fit"] = {
            "sample_rms": rms(positions(nominal_fit, qs), meas_s),
            "validation_rms": rms(positions(nominal_fit, qv), meas_v),
            "validation_rms_true": rms(positions(nominal_fit, qv), true_v),
        }
    return out


def write(name, obj):
    with open(os.path.join(HERE, name), "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")


def main():
    rng = np.random.default_rng(20261232)
    cases, checked = fk_cases(rng)
    write("fk_vectors.json", {
        "generator": "make_vectors.py: numpy 4x4 products"
                     + (f"; roboticstoolbox-python {rtb.__version__} ETS agrees to 1e-9 on "
                        f"{checked} samples" if rtb is not None else ""),
        "cases": cases,
    })
    write("kinematic_standard.json", calibration_case(rng, "standard", 0.0, 50, 30, False))
    write("kinematic_modified.json", calibration_case(rng, "modified", 0.0, 50, 30, False))
    write("kinematic_noisy.json", calibration_case(rng, "standard", 0.02, 100, 50, True))
    print("fk cases", len(cases), "rtb-checked samples", checked)


if __name__ == "__main__":
    main()
