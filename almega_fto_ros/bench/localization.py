"""Cost of the contact localization per flagged state (core/estimation/localization.py).

One :meth:`~almega_fto_ros.core.estimation.localization.ContactLocalizer.localize` call per
flagged state: the wall time [ms] of ``calls`` calls, median and 99th percentile, on the 6-axis
Almega (its URDF collision primitives) and the Panda (its collision meshes), each call a
contact at a random exposed point of a random link from the third to the last, at a random
configuration within half the joint ranges, with the exact torque J_c^T F plus 0.2 N·m of
noise and the isolated joint one before the true link (so two or more bodies are searched, as
after an isolation that stops short of the contact). The surfaces' sampling (once, at
start-up) is timed beside it.
"""

import time
from typing import Callable, Dict, List

import numpy as np
import pinocchio as pin

from ..core.estimation.localization import ContactLocalizer
from .offline import bench_model

#: Target cost of one localization per flagged state [ms] (the node localizes at most at
#: ``localization.rate_hz``, 50 Hz: 10 ms is half a core's period there).
TARGET_LOCALIZATION_MS = 10.0
#: Models: name (as bench.offline.MODELS) -> label.
MODELS = {'almega16': '6-axis', 'panda': '7-axis (Panda)'}


def time_localization(calls: int = 200, seed: int = 0,
                      log: Callable[[str], None] = print) -> List[Dict[str, object]]:
    """Return one row per model: setup_s, median_ms, p99_ms, calls, target_ms."""
    rows = []
    for name, label in MODELS.items():
        model = bench_model(name)
        start = time.perf_counter()
        loc = ContactLocalizer(model)
        setup = time.perf_counter() - start
        rng = np.random.default_rng(seed)
        pm, pd = model.pin_model, model.pin_data
        times = []
        for _ in range(calls):
            q = rng.uniform(0.5 * model.position_lower, 0.5 * model.position_upper)
            j = int(rng.integers(2, model.n))
            s = loc.fine[j]
            k = int(rng.integers(len(s.points)))
            jid = pm.getJointId(model.joint_names[j])
            pin.computeJointJacobians(pm, pd, q)
            M = pd.oMi[jid]
            p, F = M.act(s.points[k]), -60.0 * (M.rotation @ s.normals[k])
            J = pin.getJointJacobian(pm, pd, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            tau = (J[:3] - pin.skew(p - M.translation) @ J[3:]).T @ F
            tau = tau + rng.normal(0.0, 0.2, model.n)
            t0 = time.perf_counter_ns()
            loc.localize(q, tau, j - 1)
            times.append(time.perf_counter_ns() - t0)
        ms = np.asarray(times) * 1e-6
        row = {'model': label, 'n': model.n, 'calls': calls, 'setup_s': setup,
               'median_ms': float(np.median(ms)), 'p99_ms': float(np.percentile(ms, 99)),
               'target_ms': TARGET_LOCALIZATION_MS}
        log(f"{label}: localization {row['median_ms']:.2f} ms (p99 {row['p99_ms']:.2f}), "
            f'surfaces {setup:.2f} s')
        rows.append(row)
    return rows
