"""Cost of the contact localization per flagged state (core/estimation/localization.py).

One :meth:`~almega_fto_ros.core.estimation.localization.ContactLocalizer.localize` call per
flagged state: the wall time [ms] of ``calls`` calls, median and 99th percentile, on the 6-axis
Almega (its URDF collision primitives) and the Panda (its collision meshes), each call a
contact at a random exposed point of a random link from the third to the last, at a random
configuration within half the joint ranges, with the exact torque J_c^T F plus 0.2 N·m of
noise and the isolated joint one before the true link (so two or more bodies are searched, as
after an isolation that stops short of the contact). Per call the CPU time of the process
(``time.process_time_ns``: on a shared machine the wall time also counts the waits for a
core; the target is on the CPU time) and the wall time. The surfaces' sampling (once, at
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
    """Return one row per model: setup_s, median_ms / p99_ms (wall), cpu_median_ms /
    cpu_p99_ms, calls, target_ms."""
    rows = []
    for name, label in MODELS.items():
        model = bench_model(name)
        start = time.perf_counter()
        loc = ContactLocalizer(model)
        setup = time.perf_counter() - start
        rng = np.random.default_rng(seed)
        pm, pd = model.pin_model, model.pin_data
        times, cpu = [], []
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
            c0, t0 = time.process_time_ns(), time.perf_counter_ns()
            loc.localize(q, tau, j - 1)
            times.append(time.perf_counter_ns() - t0)
            cpu.append(time.process_time_ns() - c0)
        ms, cpu_ms = np.asarray(times) * 1e-6, np.asarray(cpu) * 1e-6
        row = {'model': label, 'n': model.n, 'calls': calls, 'setup_s': setup,
               'median_ms': float(np.median(ms)), 'p99_ms': float(np.percentile(ms, 99)),
               'cpu_median_ms': float(np.median(cpu_ms)),
               'cpu_p99_ms': float(np.percentile(cpu_ms, 99)),
               'target_ms': TARGET_LOCALIZATION_MS}
        log(f"{label}: localization CPU {row['cpu_median_ms']:.2f} ms (p99 "
            f"{row['cpu_p99_ms']:.2f}), wall {row['median_ms']:.2f} ms, surfaces "
            f'{setup:.2f} s')
        rows.append(row)
    return rows
