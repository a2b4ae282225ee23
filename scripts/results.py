#!/usr/bin/env python3
"""Regenerates docs/results.md and docs/plots/*.svg from `recal simulate`.

Usage: python3 scripts/results.py BIN   (BIN: the recal binary, built --release)
Standard library only. Every number in the page comes from a seeded run
(seed 1) printed as JSON by the binary; the thesis' own figures are quoted
from its Tables 3.4-3.15 (seed/000_*.txt).
"""
import json
import math
import os
import subprocess
import sys

BIN = sys.argv[1] if len(sys.argv) > 1 else "target/release/recal"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = os.path.join(ROOT, "docs")
PLOTS = os.path.join(DOCS, "plots")
TRIALS = 1000
SEED = 1

# The thesis, one noisy run per setting: absolute errors of
# (Px, Py, Pz [mm], phi, theta, psi [rad]) and |P_true - P_est| [mm].
THESIS = {
    "internal": {  # Tables 3.6-3.9 (errors), 3.5 (position error)
        18: ([1.6591, 0.2816, 2.3560, 0.0914, 0.0164, 0.0908], 2.8950),
        10: ([0.5235, 0.8572, 2.2172, 0.0368, 0.0002, 0.0401], 2.4341),
        5: ([5.1225, 4.8864, 3.0788, 0.1472, 0.0118, 0.1303], 7.7198),
        3: ([0.4964, 0.3692, 0.1124, 0.0266, 0.0093, 0.0326], 0.6288),
    },
    "camera": {  # Tables 3.12-3.15, 3.11
        18: ([0.0919, 0.0346, 0.0535, 0.0027, 0.0004, 0.0026], 0.1118),
        10: ([0.0537, 0.0605, 0.2809, 0.0142, 0.0012, 0.0126], 0.2922),
        5: ([1.6758, 0.5503, 1.4058, 0.0551, 0.0056, 0.0541], 2.2555),
        3: ([0.7971, 1.0363, 0.2655, 0.0109, 0.0014, 0.0068], 1.3341),
    },
}
PARAMS = ["position_x", "position_y", "position_z", "phi", "theta", "psi"]
PNAMES = ["ΔP_x (abs, mm)", "ΔP_y (abs, mm)", "ΔP_z (abs, mm)", "Δφ (abs, rad)", "Δϑ (abs, rad)", "Δψ (abs, rad)"]
SUBSETS = [18, 10, 5, 3]


HAND_WRITTEN = "## Gross outliers: the robust estimator"


def sim(*flags):
    cmd = [BIN, "simulate", "--format", "json", "--trials", str(TRIALS),
           "--seed", str(SEED), "--samples"] + list(flags)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    r = json.loads(out)
    r["command"] = "recal simulate " + " ".join(cmd[2:])
    return r


def f(x, d=3):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if x != 0 and (abs(x) < 10 ** -(d - 1) or abs(x) >= 1e4):
        return f"{x:.{d - 1}e}"
    return f"{x:.{d}f}"


def ecdf_svg(path, title, xlabel, series, vlines=(), logx=False):
    """series: [(label, colour, values)], vlines: [(label, colour, x)]."""
    w, h, ml, mr, mt, mb = 640, 360, 60, 160, 30, 45
    allv = [v for _, _, vs in series for v in vs] + [x for _, _, x in vlines]
    allv = [v for v in allv if v > 0 or not logx]
    lo, hi = (min(allv), max(allv)) if allv else (0, 1)
    if logx:
        lo, hi = math.log10(lo), math.log10(hi)
    else:
        lo = 0.0
    hi = hi + (hi - lo) * 0.02 + 1e-12

    def sx(v):
        v = math.log10(v) if logx else v
        return ml + (v - lo) / (hi - lo) * (w - ml - mr)

    def sy(p):
        return h - mb - p * (h - mt - mb)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
             f'font-family="sans-serif" font-size="11">',
             f'<rect width="{w}" height="{h}" fill="white"/>',
             f'<text x="{ml}" y="18" font-size="13">{title}</text>',
             f'<line x1="{ml}" y1="{sy(0)}" x2="{w - mr}" y2="{sy(0)}" stroke="black"/>',
             f'<line x1="{ml}" y1="{sy(0)}" x2="{ml}" y2="{sy(1)}" stroke="black"/>']
    for p in [0, 0.25, 0.5, 0.75, 0.95, 1.0]:
        parts.append(f'<line x1="{ml - 4}" y1="{sy(p):.1f}" x2="{w - mr}" y2="{sy(p):.1f}" '
                     f'stroke="#ddd"/><text x="{ml - 8}" y="{sy(p) + 4:.1f}" '
                     f'text-anchor="end">{p:g}</text>')
    for k in range(6):
        v = lo + (hi - lo) * k / 5
        lab = f"{10 ** v:.3g}" if logx else f"{v:.3g}"
        x = ml + k / 5 * (w - ml - mr)
        parts.append(f'<line x1="{x:.1f}" y1="{sy(0)}" x2="{x:.1f}" y2="{sy(0) + 4}" '
                     f'stroke="black"/><text x="{x:.1f}" y="{sy(0) + 16}" '
                     f'text-anchor="middle">{lab}</text>')
    parts.append(f'<text x="{(ml + w - mr) / 2}" y="{h - 8}" text-anchor="middle">{xlabel}</text>')
    parts.append(f'<text x="14" y="{(mt + h - mb) / 2}" transform="rotate(-90 14 '
                 f'{(mt + h - mb) / 2})" text-anchor="middle">fraction of trials ≤ x</text>')
    ly = mt + 10
    for label, colour, vs in series:
        vs = sorted(v for v in vs if v > 0 or not logx)
        if not vs:
            continue
        n = len(vs)
        pts = " ".join(f"{sx(v):.1f},{sy((i + 1) / n):.1f}" for i, v in enumerate(vs))
        parts.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.6" points="{pts}"/>')
        parts.append(f'<line x1="{w - mr + 10}" y1="{ly}" x2="{w - mr + 30}" y2="{ly}" '
                     f'stroke="{colour}" stroke-width="2"/><text x="{w - mr + 34}" y="{ly + 4}">{label}</text>')
        ly += 16
    for label, colour, x in vlines:
        if logx and x <= 0:
            continue
        parts.append(f'<line x1="{sx(x):.1f}" y1="{sy(0)}" x2="{sx(x):.1f}" y2="{sy(1)}" '
                     f'stroke="{colour}" stroke-dasharray="4,3"/>')
        parts.append(f'<line x1="{w - mr + 10}" y1="{ly}" x2="{w - mr + 30}" y2="{ly}" '
                     f'stroke="{colour}" stroke-dasharray="4,3"/><text x="{w - mr + 34}" y="{ly + 4}">{label}</text>')
        ly += 16
    parts.append("</svg>")
    with open(path, "w") as fh:
        fh.write("\n".join(parts) + "\n")


def main():
    os.makedirs(PLOTS, exist_ok=True)
    colours = {18: "#1f77b4", 10: "#ff7f0e", 5: "#2ca02c", 3: "#d62728"}
    runs = {}
    for method, flags in [
        ("internal", ["--method", "internal", "--noise", "thesis"]),
        ("camera-depth", ["--method", "camera-depth", "--noise", "thesis"]),
        ("camera-depth-image-only", ["--method", "camera-depth", "--noise", "none",
                                     "--image-noise", "thesis"]),
        ("camera", ["--method", "camera", "--noise", "thesis"]),
    ]:
        for n in SUBSETS:
            runs[(method, n)] = sim(*flags, "--points", str(n))
    eff = {}
    for n in [18, 10, 5]:
        for est in ["least-squares", "weighted"]:
            eff[("internal", n, est)] = sim("--noise", "gaussian:0.003", "--points", str(n),
                                            "--estimator", est)
    for n in [18, 10]:
        for est in ["least-squares", "weighted"]:
            eff[("camera", n, est)] = sim("--method", "camera", "--noise", "gaussian:0.003",
                                          "--image-noise", "gaussian:0.5", "--points", str(n),
                                          "--estimator", est)
    bias = {}
    for n in [18, 10]:
        for label, flags in [("as the thesis", []), ("known mean subtracted", ["--known-mean"]),
                             ("known mean, weighted", ["--known-mean", "--estimator", "weighted"])]:
            bias[(n, label)] = sim("--noise", "thesis", "--points", str(n), *flags)

    # plots
    for method, title in [("internal", "Internal sensors, thesis noise: |P_est − P_true|"),
                          ("camera-depth", "Camera (thesis' lifting), thesis noise: |P_est − P_true|"),
                          ("camera", "Camera (PnP), thesis noise: |P_est − P_true|")]:
        series = [(f"N = {n}", colours[n], runs[(method, n)]["samples"]["position"])
                  for n in SUBSETS if runs[(method, n)].get("samples")]
        th = "camera" if method.startswith("camera") else "internal"
        vl = [(f"thesis N = {n}", colours[n], THESIS[th][n][1]) for n in SUBSETS if n != 3]
        ecdf_svg(os.path.join(PLOTS, f"{method}_position.svg"), title,
                 "position error [mm] (log scale)", series, vl, logx=True)
    for n in [18, 10]:
        series = []
        for method, col in [("internal", "#1f77b4"), ("camera-depth", "#ff7f0e"),
                            ("camera-depth-image-only", "#9467bd"), ("camera", "#2ca02c")]:
            series.append((method, col, runs[(method, n)]["samples"]["position"]))
        ecdf_svg(os.path.join(PLOTS, f"internal_vs_camera_N{n}.svg"),
                 f"Internal vs camera, thesis noise, N = {n}", "position error [mm] (log scale)",
                 series, [("thesis internal", "#1f77b4", THESIS["internal"][n][1]),
                          ("thesis camera", "#ff7f0e", THESIS["camera"][n][1])], logx=True)
    for n in [18, 10]:
        ls, wt = eff[("internal", n, "least-squares")], eff[("internal", n, "weighted")]
        ecdf_svg(os.path.join(PLOTS, f"efficiency_N{n}.svg"),
                 f"gaussian:0.003, N = {n}: unweighted vs weighted (ML)", "position error [mm]",
                 [("least squares", "#d62728", ls["samples"]["position"]),
                  ("weighted ML", "#1f77b4", wt["samples"]["position"])],
                 [("CRLB sqrt(tr C_pp)", "black", wt["crlb"]["position"])])

    L = []
    w = L.append
    w("# recal simulate: results\n")
    w("Generated by `scripts/results.sh` (do not edit by hand) up to the section on gross "
      "outliers; that section and those after it are written by hand, each with its own "
      "commands, and the script keeps them. Every generated recal figure is "
      f"a seeded Monte Carlo of {TRIALS} trials (`--seed {SEED}`); rerunning the script gives "
      "the same numbers. Lengths in mm, angles in rad. The thesis' figures are one noisy run "
      "each (Tables 3.4–3.15 of the 2005 thesis); recal reports distributions over the trials "
      "the estimator accepted (RMS, median, 95th percentile).\n")
    w("Setting: the Zebra Zero, the 18-point grid of Table 3.2 as printed, T_bb1 of Table 3.3, "
      "the noise-free joint readings of `data/zebra_zero.json`; thesis noise = "
      "(2π/600)·U[0,1) rad on every joint of both frames and U[0,1) px on image points. "
      "`camera-depth` is the thesis' camera method (3.27–3.30: both frames' touched points "
      "projected, image noise added, lifted back with their known depth, then method 1); "
      "`camera` is perspective-n-point with the camera's pose in E_b known (SPEC §5).\n")

    w("## Position error |P_true − P_est| (Tables 3.5 and 3.11)\n")
    w("| N | thesis internal | recal internal median / p95 / RMS | thesis camera | "
      "recal camera-depth median / RMS | camera-depth, image noise only, median / RMS | "
      "recal PnP median / RMS (failed trials) |")
    w("|---|---|---|---|---|---|---|")
    for n in SUBSETS:
        ri, rc, ro, rp = (runs[(m, n)] for m in ["internal", "camera-depth",
                                                  "camera-depth-image-only", "camera"])

        def cell(r, full=False):
            if r["degenerate"]:
                return f"degenerate ({r['rejected_trials']}/{r['trials']} trials refused)"
            e = r["errors"]["position"]
            s = f"{f(e['median'])} / {f(e['p95'])} / {f(e['rms'])}" if full else \
                f"{f(e['median'])} / {f(e['rms'])}"
            if r["failed_trials"]:
                s += f" ({r['failed_trials']} failed)"
            return s
        w(f"| {n} | {f(THESIS['internal'][n][1], 4)} | {cell(ri, True)} | "
          f"{f(THESIS['camera'][n][1], 4)} | {cell(rc)} | {cell(ro)} | {cell(rp)} |")
    w("")
    w("![internal](plots/internal_position.svg)\n")
    w("![camera-depth](plots/camera-depth_position.svg)\n")
    w("![camera PnP](plots/camera_position.svg)\n")
    w("![internal vs camera N=18](plots/internal_vs_camera_N18.svg)\n")
    w("![internal vs camera N=10](plots/internal_vs_camera_N10.svg)\n")

    for th, method, tables in [("internal", "internal", "3.4, 3.6–3.9"),
                               ("camera", "camera-depth", "3.12–3.15"),
                               ("camera", "camera-depth-image-only", "3.12–3.15")]:
        w(f"## Per-parameter errors, {method} (Tables {tables})\n")
        w("Thesis: absolute error of its single run. recal: median and 95th percentile of the "
          "absolute error over the trials.\n")
        w("| parameter | " + " | ".join(f"N={n} thesis | N={n} recal median (p95)" for n in SUBSETS) + " |")
        w("|---|" + "---|---|" * len(SUBSETS))
        for k, (p, name) in enumerate(zip(PARAMS, PNAMES)):
            row = [name]
            for n in SUBSETS:
                r = runs[(method, n)]
                row.append(f(THESIS[th][n][0][k], 4))
                if r["degenerate"]:
                    row.append("degenerate")
                else:
                    e = r["errors"][p]
                    row.append(f"{f(e['median'])} ({f(e['p95'])})")
            w("| " + " | ".join(row) + " |")
        r18 = runs[(method, 18)]["errors"]
        w(f"\nRotation angle of R_estᵀ R_true at N = 18: median {f(r18['rotation']['median'])} rad, "
          f"RMS {f(r18['rotation']['rms'])} rad; error at the grid points (RMS over the grid): "
          f"median {f(r18['grid']['median'])} mm.\n")

    w("## The efficient estimator and the Cramér–Rao bound\n")
    w("Gaussian joint noise σ = 0.003 rad on every joint (`--noise gaussian:0.003`). The bound "
      "is sqrt(tr) of the position / rotation-vector blocks of (Σ J_iᵀ (Σ_λi + R Σ_ci Rᵀ)⁻¹ J_i)⁻¹ "
      "at the truth, Σ = J_p Σ_θ J_pᵀ. Both estimators see the same noise draws. "
      "Sampling error of an RMS over 1000 trials ≈ 2%.\n")
    w("| method | N | estimator | position RMS | CRLB position | ratio | rotation RMS | CRLB rotation | ratio | grid RMS (median) |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for key in sorted(eff, key=lambda k: (k[0], -k[1], k[2])):
        r = eff[key]
        b = r["crlb"]
        e = r["efficiency"]
        w(f"| {key[0]}{' (image gaussian:0.5 px)' if key[0] == 'camera' else ''} | {key[1]} | {key[2]} | "
          f"{f(r['position_rms'])} | {f(b['position'])} | {e[0]:.3f} | {f(r['rotation_rms'])} | "
          f"{f(b['rotation'])} | {e[1]:.3f} | {f(r['errors']['grid']['median'])} |"
          + (f" ({r['failed_trials']} failed)" if r['failed_trials'] else ""))
    w("")
    w("![efficiency N=18](plots/efficiency_N18.svg)\n")
    w("![efficiency N=10](plots/efficiency_N10.svg)\n")

    w("## The bias of U[0,1) noise, and a known mean\n")
    w("Thesis noise, internal sensors. `--known-mean` subtracts the noise's mean "
      "(π/600 rad) from every joint reading before estimating. The CRLB column is the bound "
      "for Gaussian noise of the same variance ((2π/600)²/12).\n")
    w("| N | readings | bias of P (mm) | norm of bias (mm) | position RMS | rotation RMS | CRLB position | CRLB rotation |")
    w("|---|---|---|---|---|---|---|---|")
    for (n, label), r in bias.items():
        b = r["errors"]["position_bias"]
        w(f"| {n} | {label} | [{b[0]:.3f}, {b[1]:.3f}, {b[2]:.3f}] | {math.sqrt(sum(x * x for x in b)):.3f} | "
          f"{f(r['position_rms'])} | {f(r['rotation_rms'])} | {f(r['crlb']['position'])} | "
          f"{f(r['crlb']['rotation'])} |")
    w("")

    ri = runs[("internal", 18)]["errors"]
    w("## Reading\n")
    w("- **One run is not a statistic.** The thesis' single-run position errors (2.90, 2.43, "
      "7.72 mm for N = 18, 10, 5, internal) are single draws; its non-monotone ordering in N "
      "(N = 10 better than 18, N = 3 best of all) is what single draws do. Its N = 18 and "
      "N = 5 values lie in the upper tail of recal's distributions (near the 95th percentile), "
      "N = 10 within them.")
    w(f"- **ZYZ angles near ϑ ≈ 0.** The true ϑ = 0.1233 is close to the Euler singularity, "
      f"where φ and ψ trade off: their individual errors are large (median |Δφ| "
      f"{f(ri['phi']['median'])}, |Δψ| {f(ri['psi']['median'])} rad at N = 18) while the rotation "
      f"itself is well determined (median angle {f(ri['rotation']['median'])} rad) and φ + ψ "
      "barely moves. Tables 3.6–3.9 show the same pattern (Δφ ≈ −Δψ). It is an artefact of the "
      "parameterisation, not of the estimate; recal solves on SO(3) and reports the rotation angle.")
    w("- **N = 3 is collinear.** λ1–λ3 lie on one line (x–y slope 80°, z = 379.4), so the "
      "rotation about that line is unobservable; recal refuses the subset (and the estimator "
      "refuses almost every noisy trial). The thesis' small N = 3 error (0.63 mm) is luck of one "
      "draw on an ill-posed problem, not accuracy.")
    w("- **U[0,1) is biased.** MATLAB's `rand` has mean ½, so every joint reading carries a "
      "systematic offset of π/600 rad. Its effect on each point differs (it goes through the "
      "arm), so it does not cancel between the frames and biases T_bb1 (table above). "
      "Subtracting the known mean removes the bias (within Monte Carlo error), lowers the RMS, "
      "and the weighted estimator then reaches the Gaussian-equivalent bound.")
    w("- **Unweighted least squares is not efficient.** Encoder noise reaches each point "
      "through the arm (J_p Σ_θ J_pᵀ, different per point and direction); ignoring it costs "
      "12–16% in RMS here. The weighted ML estimator is at the bound.")
    w("- **Camera.** The thesis' camera figures (0.11 mm at N = 18) are far below what its "
      "stated noise allows when joint noise is present in both frames; they are consistent "
      "with image noise only (column 'image noise only', and its per-parameter table). "
      "PnP (the estimator a real camera allows) is much less accurate on this set-up: the "
      "camera is 1 m away, so depth is poorly observed (CRLB 3.6 mm at N = 18 for 0.5 px), and "
      "the U[0,1) image noise adds a 0.5 px bias. At N = 10 (nine coplanar points and one "
      "off the plane) a start from a single closed form can end in a wrong minimum "
      "(an earlier version that refined one start did so in a few trials, 50 mm wide); the "
      "PnP estimator now refines the mirror (depth-reversed) pose of its best solution on "
      "every call and tries its fallback starts when the fit is poor. Failed "
      "trials (the estimator returned an error) are counted, never turned into numbers.")
    w("")
    w("Commands (each with `--format json --trials 1000 --seed 1 --samples`):\n")
    w("```")
    for r in list(runs.values()) + list(eff.values()) + list(bias.values()):
        w(r["command"])
    w("```")
    # The sections from HAND_WRITTEN on are measured and written by hand
    # (outliers, the service's camera noise model); they are kept as they are.
    path = os.path.join(DOCS, "results.md")
    kept = ""
    if os.path.exists(path):
        with open(path) as fh:
            old = fh.read()
        at = old.find(HAND_WRITTEN)
        if at >= 0:
            kept = "\n" + old[at:]
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n" + kept)


if __name__ == "__main__":
    main()
