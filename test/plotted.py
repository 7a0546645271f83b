"""What the figures plot: the data of every line, captured as each figure is saved.

:func:`capture` replaces ``almega_fto_ros.cli.plotting._save`` for the duration of a test
(pytest's ``monkeypatch``) by a wrapper that records, per file name, each axes' lines as
``(label, x, y)`` arrays before the figure is saved as usual; the tests then compare what was
plotted with the run's own arrays instead of trusting the bytes of a PNG.
"""

from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

Line = Tuple[str, np.ndarray, np.ndarray]


def capture(monkeypatch) -> Dict[str, List[List[Line]]]:
    """Record what each figure plots: ``{file name: [[(label, x, y) per line] per axes]}``."""
    from almega_fto_ros.cli import plotting
    figures: Dict[str, List[List[Line]]] = {}
    save = plotting._save

    def recording_save(fig, path: Path) -> Path:
        figures[Path(path).name] = [
            [(line.get_label(), np.asarray(line.get_xdata(), dtype=float),
              np.asarray(line.get_ydata(), dtype=float)) for line in ax.get_lines()]
            for ax in fig.axes]
        return save(fig, path)

    monkeypatch.setattr(plotting, '_save', recording_save)
    return figures


def check_run_figures(figures: Dict[str, List[List[Line]]], t: np.ndarray, q_des: np.ndarray,
                      q: np.ndarray, tau: np.ndarray, tau_d: np.ndarray,
                      tau_hat: Dict[str, np.ndarray], atol: float) -> None:
    """Assert that Figures 3-5 and the disturbance figure plot these series, on ``t``: the
    tracking error [mrad], q_des and q [rad], the torques [N·m], and per joint tau_d and each
    estimate with its error [N·m] (``atol`` in the plotted unit)."""
    n = q.shape[1]

    def same(line: Line, y: np.ndarray) -> None:
        assert line[1].shape == t.shape and line[2].shape == y.shape, (line[0], line[2].shape)
        np.testing.assert_allclose(line[1], t, atol=1e-12)
        np.testing.assert_allclose(line[2], y, atol=atol, err_msg=line[0])

    assert len(figures['fig3_tracking_error.png']) == n
    for i, axes in enumerate(figures['fig3_tracking_error.png']):
        assert len(axes) == 1
        same(axes[0], (q_des[:, i] - q[:, i]) * 1e3)
    # one axes per joint in each per-joint figure (a figure with a joint missing, or its loop
    # over no axes at all, fails here)
    assert len(figures['fig4_desired_vs_real.png']) == n
    for i, axes in enumerate(figures['fig4_desired_vs_real.png']):
        assert [line[0] for line in axes] == ['q_des', 'q']
        same(axes[0], q_des[:, i])
        same(axes[1], q[:, i])
    assert len(figures['fig5_control_torques.png']) == n
    for i, axes in enumerate(figures['fig5_control_torques.png']):
        assert len(axes) == 1
        same(axes[0], tau[:, i])
    dist = figures['disturbance_estimates.png']
    assert len(dist) == 2 * n
    for i in range(n):
        values, errors = dist[2 * i], dist[2 * i + 1]
        assert [line[0] for line in values] == ['true'] + list(tau_hat)
        assert [line[0] for line in errors] == list(tau_hat)
        same(values[0], tau_d[:, i])
        for k, est in enumerate(tau_hat.values()):
            same(values[1 + k], est[:, i])
            same(errors[k], est[:, i] - tau_d[:, i])


def capture_points(monkeypatch) -> Dict[str, List[np.ndarray]]:
    """Record the scatter points of every figure saved with ``Figure.savefig``:
    ``{file name: [(k, 2) array of the (x, y) points of each axes]}``."""
    from matplotlib.figure import Figure
    figures: Dict[str, List[np.ndarray]] = {}
    savefig = Figure.savefig

    def recording_savefig(fig, path, *args, **kwargs):
        figures[Path(path).name] = [
            np.concatenate([np.asarray(c.get_offsets(), dtype=float).reshape(-1, 2)
                            for c in ax.collections] or [np.zeros((0, 2))])
            for ax in fig.axes]
        return savefig(fig, path, *args, **kwargs)

    monkeypatch.setattr(Figure, 'savefig', recording_savefig)
    return figures
