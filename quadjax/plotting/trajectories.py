"""Paper-style figures (Figs. 3-8 and a 3D trajectory) for a simulation dataset.

Figures are built as standalone :class:`matplotlib.figure.Figure` objects
rendered with the Agg canvas, so plotting never touches pyplot's global state
or the user's backend and works headless and from threads.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..simulation.divergence import DIVERGENCE_REASONS

DPI = 120
GRID_FIGSIZE = (12.0, 6.5)
SQUARE_FIGSIZE = (10.0, 7.0)
LEGEND_KWARGS = {"loc": "upper right", "fontsize": "small", "framealpha": 0.8}

# Mathtext symbol and unit of each quantity, keyed by dataset coordinate label.
STATE_SYMBOLS = {
    "x": ("x", "m"),
    "y": ("y", "m"),
    "z": ("z", "m"),
    "vx": ("v_x", "m/s"),
    "vy": ("v_y", "m/s"),
    "vz": ("v_z", "m/s"),
    "phi": (r"\phi", "rad"),
    "theta": (r"\theta", "rad"),
    "psi": (r"\psi", "rad"),
    "phi_dot": (r"\dot{\phi}", "rad/s"),
    "theta_dot": (r"\dot{\theta}", "rad/s"),
    "psi_dot": (r"\dot{\psi}", "rad/s"),
}
INPUT_SYMBOLS = {
    "T": ("T", "N"),
    "tau_phi": (r"\tau_\phi", "N m"),
    "tau_theta": (r"\tau_\theta", "N m"),
    "tau_psi": (r"\tau_\psi", "N m"),
}
# sigma_xi = e''' + l3 e'' + l2 e' + l1 e (m/s^3), sigma_psi = e_psi' + l4 e_psi (rad/s).
SURFACE_SYMBOLS = {
    "x": (r"\sigma_x", "m/s³"),
    "y": (r"\sigma_y", "m/s³"),
    "z": (r"\sigma_z", "m/s³"),
    "psi": (r"\sigma_\psi", "rad/s"),
}
POSITION_ATTITUDE = ["x", "y", "z", "phi", "theta", "psi"]
VELOCITIES = ["vx", "vy", "vz", "phi_dot", "theta_dot", "psi_dot"]
POSITIONS = ["x", "y", "z"]
ATTITUDE = ["phi", "theta", "psi"]


def plot_paper_figures(
    ds: xr.Dataset, out_dir: str | Path, *, title: str | None = None
) -> list[Path]:
    """Write the paper's Figs. 3-8 and a 3D trajectory as PNGs into ``out_dir``.

    **Arguments:** ``ds``, one trajectory: :func:`quadjax.run`'s dataset, or one trajectory of
    a sweep's kept trajectories (``quadjax.open_results(out, trajectories=True).isel(...)``);
    ``out_dir``; ``title``, prefixed to each figure's title.

    **Returns:** the written paths in figure order; ``fig7b_rotor_speeds.png`` follows Fig. 7
    only when the dataset has ``rotor_speed``.
    """
    ds = one_trajectory(ds)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure_builders = [
        ("fig3_position_attitude.png", partial(_position_attitude_figure, ds, title)),
        ("fig4_velocities.png", partial(_velocities_figure, ds, title)),
        (
            "fig5_estimation_error_position_attitude.png",
            partial(
                _estimation_error_figure,
                ds,
                POSITION_ATTITUDE,
                title,
                "estimation error of position and attitude",
            ),
        ),
        (
            "fig6_estimation_error_velocities.png",
            partial(
                _estimation_error_figure, ds, VELOCITIES, title, "estimation error of velocities"
            ),
        ),
        ("fig7_control_inputs.png", partial(_control_inputs_figure, ds, title)),
    ]
    if "rotor_speed" in ds:
        figure_builders.append(("fig7b_rotor_speeds.png", partial(_rotor_speeds_figure, ds, title)))
    figure_builders += [
        ("fig8_sliding_surfaces.png", partial(_sliding_surfaces_figure, ds, title)),
        ("trajectory_3d.png", partial(_trajectory_3d_figure, ds, title)),
    ]
    return [_save(build(), out_dir / name) for name, build in figure_builders]


def plot_trajectory_summary(ds: xr.Dataset, path: str | Path) -> Path:
    """Write a compact 2x2 overview (positions, attitude, thrust, error) of one trajectory
    (as :func:`plot_paper_figures` takes it) to ``path``; returns ``path``."""
    ds = one_trajectory(ds)
    fig, axes = _time_grid(2, 2, (9.0, 6.0), _suptitle(ds, None, "trajectory summary"))
    t = ds["time"].values
    positions_ax, attitude_ax, thrust_ax, error_ax = axes.flat
    for name in POSITIONS:
        (line,) = positions_ax.plot(t, _state(ds, "X", name), label=f"${name}$")
        positions_ax.plot(t, _reference(ds, name), ":", color=line.get_color())
    positions_ax.set_ylabel("position (m)")
    reference_key = Line2D([], [], linestyle=":", color="black", label="reference")
    positions_ax.legend(handles=[*positions_ax.get_lines()[::2], reference_key], **LEGEND_KWARGS)
    for name in ATTITUDE:
        attitude_ax.plot(t, _state(ds, "X", name), label=f"${STATE_SYMBOLS[name][0]}$")
    attitude_ax.set_ylabel("attitude (rad)")
    attitude_ax.legend(**LEGEND_KWARGS)
    thrust_ax.plot(t, ds["u"].sel(input="T").values)
    thrust_ax.set_ylabel(_label(*INPUT_SYMBOLS["T"]))
    position_error = ds["X_hat"].sel(state=POSITIONS) - ds["X"].sel(state=POSITIONS)
    error_ax.plot(t, np.linalg.norm(position_error.transpose("time", "state").values, axis=1))
    error_ax.set_yscale("log")
    error_ax.set_ylabel(r"$\|\hat{p} - p\|$ (m)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, path)


def _position_attitude_figure(ds: xr.Dataset, title: str | None) -> Figure:
    """Fig. 3: true, estimated, measured and reference position and attitude."""
    fig, axes = _time_grid(2, 3, GRID_FIGSIZE, _suptitle(ds, title, "position and attitude"))
    t = ds["time"].values
    outputs = set(ds["output"].values.tolist())
    for ax, name in zip(axes.flat, POSITION_ATTITUDE, strict=True):
        if name in outputs:
            ax.plot(
                t,
                ds["y_meas"].sel(output=name).values,
                ".",
                color="0.5",
                markersize=2,
                alpha=0.3,
                zorder=0,
                label="measured",
            )
        _plot_true_and_estimate(ax, ds, name)
        if name in outputs:
            ax.plot(t, _reference(ds, name), ":", color="black", label="reference")
    axes.flat[0].legend(**LEGEND_KWARGS)
    return fig


def _velocities_figure(ds: xr.Dataset, title: str | None) -> Figure:
    """Fig. 4: true and estimated linear and angular velocities."""
    fig, axes = _time_grid(2, 3, GRID_FIGSIZE, _suptitle(ds, title, "velocities"))
    for ax, name in zip(axes.flat, VELOCITIES, strict=True):
        _plot_true_and_estimate(ax, ds, name)
    axes.flat[0].legend(**LEGEND_KWARGS)
    return fig


def _estimation_error_figure(
    ds: xr.Dataset, names: list[str], title: str | None, subject: str
) -> Figure:
    """Figs. 5 and 6: estimation error X_hat - X of the given states."""
    fig, axes = _time_grid(2, 3, GRID_FIGSIZE, _suptitle(ds, title, subject))
    t = ds["time"].values
    for ax, name in zip(axes.flat, names, strict=True):
        symbol, unit = STATE_SYMBOLS[name]
        error = _state(ds, "X_hat", name) - _state(ds, "X", name)
        ax.plot(t, error, color="tab:red", label="estimate $-$ true")
        ax.set_ylabel(f"$\\hat{{{symbol}}} - {symbol}$ ({unit})")
    axes.flat[0].legend(**LEGEND_KWARGS)
    return fig


def _control_inputs_figure(ds: xr.Dataset, title: str | None) -> Figure:
    """Fig. 7: total thrust and the three body torques."""
    return _coordinate_grid(ds["u"], "input", INPUT_SYMBOLS, _suptitle(ds, title, "control inputs"))


def _sliding_surfaces_figure(ds: xr.Dataset, title: str | None) -> Figure:
    """Fig. 8: sliding surfaces of x, y, z and psi."""
    return _coordinate_grid(
        ds["sigma"], "surface", SURFACE_SYMBOLS, _suptitle(ds, title, "sliding surfaces")
    )


def _rotor_speeds_figure(ds: xr.Dataset, title: str | None) -> Figure:
    """Fig. 7b: the four rotor speeds on one axes."""
    fig, axes = _time_grid(1, 1, (8.0, 4.5), _suptitle(ds, title, "rotor speeds"))
    ax = axes.flat[0]
    speeds = ds["rotor_speed"]
    for rotor in speeds["rotor"].values:
        ax.plot(ds["time"].values, speeds.sel(rotor=rotor).values, label=f"rotor {rotor}")
    ax.set_ylabel(r"$\omega$ (rad/s)")
    ax.legend(**LEGEND_KWARGS)
    return fig


def _trajectory_3d_figure(ds: xr.Dataset, title: str | None) -> Figure:
    """True, estimated and reference paths in 3D with start and end markers."""
    fig = Figure(figsize=(8.0, 7.0), layout="constrained")
    fig.suptitle(_suptitle(ds, title, "3D trajectory"))
    ax = fig.add_subplot(projection="3d")
    true_path = ds["X"].sel(state=POSITIONS).transpose("time", "state").values
    estimated_path = ds["X_hat"].sel(state=POSITIONS).transpose("time", "state").values
    reference_path = ds["reference"].sel(output=POSITIONS).transpose("time", "output").values
    ax.plot(*true_path.T, label="true")
    ax.plot(*estimated_path.T, "--", label="estimate")
    ax.plot(*reference_path.T, ":", color="black", label="reference")
    finite = np.flatnonzero(np.isfinite(true_path).all(axis=1))
    if finite.size:
        ax.scatter(*true_path[finite[0]], color="tab:green", marker="o", s=40, label="start")
        ax.scatter(*true_path[finite[-1]], color="tab:red", marker="s", s=40, label="end")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(**LEGEND_KWARGS)
    return fig


def _coordinate_grid(
    data: xr.DataArray, dim: str, symbols: dict[str, tuple[str, str]], suptitle: str
) -> Figure:
    """2x2 grid with one panel per coordinate label of ``dim``."""
    fig, axes = _time_grid(2, 2, SQUARE_FIGSIZE, suptitle)
    t = data["time"].values
    for ax, name in zip(axes.flat, symbols, strict=True):
        symbol, unit = symbols[name]
        ax.plot(t, data.sel({dim: name}).values, label=f"${symbol}$")
        ax.set_ylabel(_label(symbol, unit))
    axes.flat[0].legend(**LEGEND_KWARGS)
    return fig


def _plot_true_and_estimate(ax: Axes, ds: xr.Dataset, name: str) -> None:
    """Plot the true state (solid) and its estimate (dashed) and label the axes."""
    t = ds["time"].values
    ax.plot(t, _state(ds, "X", name), color="tab:blue", label="true")
    ax.plot(t, _state(ds, "X_hat", name), "--", color="tab:orange", label="estimate")
    ax.set_ylabel(_label(*STATE_SYMBOLS[name]))


def _time_grid(
    nrows: int, ncols: int, figsize: tuple[float, float], suptitle: str
) -> tuple[Figure, np.ndarray]:
    """Figure with an ``nrows`` x ``ncols`` grid of gridded axes over time."""
    fig = Figure(figsize=figsize, layout="constrained")
    fig.suptitle(suptitle)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.flat:
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.4)
    return fig, axes


def _suptitle(ds: xr.Dataset, title: str | None, subject: str) -> str:
    """Figure title: user title, figure subject and the divergence note if any."""
    text = f"{title}: {subject}" if title else subject[0].upper() + subject[1:]
    if "diverged" in ds and bool(ds["diverged"]):
        reason = DIVERGENCE_REASONS[int(ds["divergence_reason"])]
        text += f" (diverged: {reason} at t={float(ds['divergence_time']):.2f} s)"
    return text


def one_trajectory(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` if it holds one trajectory; a clear error naming the extra dimensions if not."""
    extra = [d for d in ds["X"].dims if d not in ("time", "state")]
    if extra:
        example = ", ".join(f"{d!r}: 0" for d in extra)
        raise ValueError(
            f"the dataset holds several trajectories (dimensions {extra}); select one, "
            f"e.g. ds.isel({{{example}}})"
        )
    return ds


def _state(ds: xr.Dataset, variable: str, name: str) -> np.ndarray:
    """Time series of one state component of ``X`` or ``X_hat``."""
    return ds[variable].sel(state=name).values


def _reference(ds: xr.Dataset, name: str) -> np.ndarray:
    """Time series of one reference output."""
    return ds["reference"].sel(output=name).values


def _label(symbol: str, unit: str) -> str:
    """Axis label such as ``$x$ (m)``."""
    return f"${symbol}$ ({unit})"


def _save(fig: Figure, path: Path) -> Path:
    """Render ``fig`` to ``path`` with Agg and release its artists."""
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI)
    fig.clear()
    return path
