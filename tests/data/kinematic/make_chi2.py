"""Reference values of the chi-square upper tail (survival function) for
the model check of robot and tool calibration (core::calib::kinematic::check):
scipy.stats.chi2.sf and logsf at degrees of freedom and statistics from the
far lower tail to the far upper tail (p down to ~1e-300).

    /work/venv-vectors/bin/python make_chi2.py   # writes chi2.json
"""

import json

import numpy as np
import scipy
from scipy.stats import chi2

cases = []
for dof in [1, 2, 3, 4, 5, 7, 10, 21, 27, 50, 100, 273, 1000, 2999, 10000, 100000]:
    xs = set()
    for f in [1e-6, 1e-3, 0.01, 0.1, 0.3, 0.5, 0.8, 0.9, 0.99, 1.0, 1.01, 1.1, 1.2, 1.5, 2.0, 3.0, 5.0, 10.0]:
        xs.add(f * dof)
    # tails at fixed distances in standard deviations
    for z in [-4, -2, 2, 4, 8, 16, 32]:
        x = dof + z * np.sqrt(2 * dof)
        if x > 0:
            xs.add(float(x))
    # p near 1e-300 where it is still representable
    for x in sorted(xs):
        sf = float(chi2.sf(x, dof))
        logsf = float(chi2.logsf(x, dof))
        if sf == 0.0 or logsf < -690:
            continue
        cases.append({"dof": dof, "chi2": float(x), "sf": sf, "logsf": logsf})
json.dump({"generator": "make_chi2.py", "scipy": scipy.__version__, "cases": cases},
          open("chi2.json", "w"), indent=0)
print(len(cases), "cases")
