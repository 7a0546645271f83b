"""PNG figures of a run: the paper's Figures 3-7 and the estimate-vs-truth figure it lacks.

Uses matplotlib's Agg backend (no display needed). The same functions draw a ``simulate``
run and a run read back from a bag, from plain arrays.
"""

from pathlib import Path
from typing import Dict, List, Optional

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (backend first)
import numpy as np  # noqa: E402


def _joint_axes(n: int, title: str, rows: int = 1):
    fig, axes = plt.subplots(n * rows, 1, sharex=True, figsize=(9, 1.9 * n * rows + 0.8),
                             squeeze=False)
    fig.suptitle(title)
    return fig, axes[:, 0]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_series(out_dir, joint_names: List[str], t: np.ndarray, q_des: np.ndarray,
                q: np.ndarray, tau: np.ndarray, tau_d: np.ndarray,
                tau_hat: Dict[str, np.ndarray], collision: Optional[np.ndarray] = None,
                contact: Optional[np.ndarray] = None, state_true: Optional[np.ndarray] = None,
                state_hat: Optional[np.ndarray] = None, state_label: str = 'state',
                title: str = '') -> List[Path]:
    """Write the figures of one run into ``out_dir`` and return their paths.

    Args:
        out_dir: Directory (created if missing).
        joint_names: Joint labels.
        t: Sample times [s].
        q_des: Reference [rad].
        q: Joint positions [rad].
        tau: Applied torques [N·m].
        tau_d: True disturbance [N·m].
        tau_hat: Estimates per observer [N·m].
        collision: Latched collision flag.
        contact: Contact flag.
        state_true: The primary observer's observed quantity, true value (Fig. 6-7).
        state_hat: Its estimate.
        state_label: What that quantity is, with unit.
        title: Prefix of every figure title.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = len(joint_names)
    pre = f'{title}: ' if title else ''
    files = []

    fig, axes = _joint_axes(n, pre + 'Fig. 3: joint tracking error q_des - q')
    for i, ax in enumerate(axes):
        ax.plot(t, (q_des[:, i] - q[:, i]) * 1e3)
        ax.set_ylabel(f'{joint_names[i]}\n[mrad]')
    axes[-1].set_xlabel('t [s]')
    files.append(_save(fig, out / 'fig3_tracking_error.png'))

    fig, axes = _joint_axes(n, pre + 'Fig. 4: desired vs real joint position')
    for i, ax in enumerate(axes):
        ax.plot(t, q_des[:, i], label='q_des')
        ax.plot(t, q[:, i], '--', label='q')
        ax.set_ylabel(f'{joint_names[i]}\n[rad]')
    axes[0].legend(loc='upper right')
    axes[-1].set_xlabel('t [s]')
    files.append(_save(fig, out / 'fig4_desired_vs_real.png'))

    fig, axes = _joint_axes(n, pre + 'Fig. 5: control torques')
    for i, ax in enumerate(axes):
        ax.plot(t, tau[:, i])
        ax.set_ylabel(f'{joint_names[i]}\n[N·m]')
    axes[-1].set_xlabel('t [s]')
    files.append(_save(fig, out / 'fig5_control_torques.png'))

    if state_true is not None and state_hat is not None:
        fig, axes = _joint_axes(n, pre + f'Fig. 6: real vs estimated {state_label}')
        for i, ax in enumerate(axes):
            ax.plot(t, state_true[:, i], label='real')
            ax.plot(t, state_hat[:, i], '--', label='estimated')
            ax.set_ylabel(joint_names[i])
        axes[0].legend(loc='upper right')
        axes[-1].set_xlabel('t [s]')
        files.append(_save(fig, out / 'fig6_real_vs_estimated_state.png'))

        fig, axes = _joint_axes(n, pre + f'Fig. 7: deviation real - estimated {state_label}')
        for i, ax in enumerate(axes):
            ax.plot(t, state_true[:, i] - state_hat[:, i])
            ax.set_ylabel(joint_names[i])
        axes[-1].set_xlabel('t [s]')
        files.append(_save(fig, out / 'fig7_state_deviation.png'))

    fig, axes = _joint_axes(n, pre + 'disturbance: true vs estimated tau_d, and the error', 2)
    for i in range(n):
        ax, ax_e = axes[2 * i], axes[2 * i + 1]
        ax.plot(t, tau_d[:, i], 'k', lw=2.0, label='true')
        for name, est in tau_hat.items():
            ax.plot(t, est[:, i], '--', label=name)
            ax_e.plot(t, est[:, i] - tau_d[:, i], label=name)
        ax.set_ylabel(f'{joint_names[i]}\ntau_d [N·m]')
        ax_e.set_ylabel('error\n[N·m]')
        lim = max(np.nanpercentile(np.abs([e[:, i] - tau_d[:, i] for e in tau_hat.values()]),
                                   99), 1e-6) * 1.5 if tau_hat else 1.0
        ax_e.set_ylim(-lim, lim)
    axes[0].legend(loc='upper right', fontsize='small', ncol=len(tau_hat) + 1)
    axes[-1].set_xlabel('t [s]')
    files.append(_save(fig, out / 'disturbance_estimates.png'))

    if collision is not None:
        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(9, 4.5))
        fig.suptitle(pre + 'collision detection (primary observer)')
        primary = next(iter(tau_hat.values()))
        for i in range(n):
            ax1.plot(t, np.abs(primary[:, i]), label=f'|tau_hat| {joint_names[i]}')
        ax1.set_ylabel('[N·m]')
        ax1.legend(loc='upper right', fontsize='small')
        ax2.step(t, collision.astype(float), where='post', label='collision (latched)')
        if contact is not None:
            ax2.step(t, contact.astype(float) * 0.5, where='post', label='contact (x0.5)')
        ax2.set_ylim(-0.1, 1.1)
        ax2.set_xlabel('t [s]')
        ax2.legend(loc='upper right', fontsize='small')
        files.append(_save(fig, out / 'collision_flag.png'))
    return files


def plot_run(result, out_dir, title: str = '') -> List[Path]:
    """Write the figures of a :class:`~almega_fto_ros.core.closed_loop.RunResult`."""
    return plot_series(out_dir, result.joint_names, result.t, result.q_des, result.q_true,
                       result.tau, result.tau_d, result.tau_hat, result.collision,
                       result.contact, getattr(result, 'state_true', None),
                       getattr(result, 'state_hat', None),
                       getattr(result, 'state_label', 'state'), title)


def plot_contact(out_dir, t: np.ndarray, force: np.ndarray, title: str = '') -> Path:
    """Write ``contact_force.png``: the contact force magnitude |F| [N] against time [s]."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(9, 3))
    ax.plot(t, np.linalg.norm(force, axis=1))
    ax.set_xlabel('t [s]')
    ax.set_ylabel('|F| [N]')
    ax.set_title(f'{title}: contact force' if title else 'contact force')
    ax.grid(True)
    return _save(fig, out / 'contact_force.png')


def plot_contact_strategies(path, runs: Dict[str, tuple], limits: Dict[str, float],
                            title: str = '') -> Path:
    """Write one figure of |F| [N] vs t [s] per strategy (``runs``: name -> (t, force)),
    with the ISO/TS 15066 limits (``limits``: label -> force [N]) as horizontal lines."""
    fig, axes = plt.subplots(len(runs), 1, sharex=True, squeeze=False,
                             figsize=(9, 1.7 * len(runs) + 0.8))
    for ax, (name, (t, force)) in zip(axes[:, 0], runs.items()):
        ax.plot(t, np.linalg.norm(force, axis=1), label=name)
        for (label, value), style in zip(limits.items(), ('--', ':')):
            ax.axhline(value, color='k', linestyle=style, linewidth=0.8, label=label)
        ax.set_ylabel('|F| [N]')
        ax.legend(loc='upper right', fontsize=7)
        ax.grid(True)
    axes[-1, 0].set_xlabel('t [s]')
    fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, path)
