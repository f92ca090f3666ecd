"""Figures (matplotlib, Agg backend): LCO time history and phase plane (paper Fig. 3), amplitude
vs λ (Fig. 2), the first AEM against the LCO shape (Fig. 1), and λ_max's pass rate over λ.
Only the CLI and `reproduce` import this module; the library itself never imports matplotlib."""

from __future__ import annotations

from pathlib import Path

try:
    import matplotlib
except ModuleNotFoundError as err:  # the core library does not need it
    raise ModuleNotFoundError("figures need matplotlib: pip install 'jaxflutter[plot]'",
                              name="matplotlib") from err

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import ticker  # noqa: E402

from .assembly import FEModel, deflection_matrix  # noqa: E402
from .control import ClosedLoopResponse, RobustLambdaMax  # noqa: E402
from .outcome import Outcome  # noqa: E402
from .rom import ReducedModel  # noqa: E402
from .simulate import LCOResponse, Trajectory  # noqa: E402
from .sweep import SweepResult  # noqa: E402


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_lco(rom: ReducedModel, history: Trajectory, response: LCOResponse, path,
             title: str = "") -> Path:
    """Paper Fig. 3: w/h at the output point vs τ over the whole run, the phase plane of the
    measured window, and the modal coordinates q̂_1, q̂_2 over that window."""
    out = np.asarray(rom.output[0])
    w = np.asarray(history.q) @ out
    fig, ax = plt.subplots(2, 2, figsize=(10, 7), layout="constrained")
    ax[0, 0].plot(history.ts, w, lw=0.6)
    ax[0, 0].set(xlabel="τ = ω0 t", ylabel="w/h at output point", title="time history")
    win = response.window
    ax[0, 1].plot(np.asarray(win.q) @ out, np.asarray(win.q_dot) @ out, lw=0.8)
    ax[0, 1].set(xlabel="w/h", ylabel="d(w/h)/dτ", title="phase plane (last window)")
    for k, a in enumerate((ax[1, 0], ax[1, 1])):
        if k < rom.size:
            a.plot(win.ts, np.asarray(win.q)[:, k], lw=0.8)
            a.set(xlabel="τ", ylabel=f"q̂_{k + 1}", title=f"mode {k + 1} (last window)")
    fig.suptitle(title or f"λ = {float(response.lam):g}: {response.outcome_name}, "
                 f"W_max/h = {float(response.w_max_over_h):.4f}")
    return _save(fig, path)


def plot_sweep(curves: dict[str, SweepResult], path, title: str = "",
               reference: dict[str, tuple] | None = None) -> Path:
    """Paper Fig. 2: W_max/h vs λ for each labelled sweep (runs that are not an LCO are drawn
    hollow at their window amplitude); `reference` adds labelled (λ, W/h) point sets."""
    fig, ax = plt.subplots(figsize=(7, 5))
    for label, res in curves.items():
        ok = np.asarray(res.outcome == Outcome.lco)
        line, = ax.plot(res.lam[ok], res.w_max_over_h[ok], "-", label=label)
        if np.any(~ok):
            ax.plot(res.lam[~ok], res.w_max_over_h[~ok], "o", mfc="none", color=line.get_color())
    for label, (lam, amp) in (reference or {}).items():
        ax.plot(lam, amp, "k^", label=label)
    ax.set(xlabel="λ", ylabel="W_max / h", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_mode_vs_lco(model: FEModel, rom: ReducedModel, response: LCOResponse, path) -> Path:
    """Paper Fig. 1: the first right AEM and the LCO deflection at the instant of its largest
    |w| at the output point, both normalised to a maximum of 1, along y = b/2 and x = 0.75 a."""
    a, b = float(model.a), float(model.b)
    s = np.linspace(0.0, 1.0, 121)
    x0, y0 = (float(v) for v in np.asarray(rom.output_points)[0])
    along_x = np.stack([s * a, np.full_like(s, y0)], axis=1)
    along_y = np.stack([np.full_like(s, x0), s * b], axis=1)
    win = response.window
    k = int(np.argmax(np.abs(np.asarray(response.w))))
    shape = np.asarray(rom.shapes()) @ np.asarray(win.q)[k]
    mode = np.asarray(rom.shapes())[:, 0]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for axis, pts, lab in ((ax[0], along_x, f"x/a at y = {y0 / b:.2f} b"),
                           (ax[1], along_y, f"y/b at x = {x0 / a:.2f} a")):
        rows = np.asarray(deflection_matrix(model, pts))
        for vec, name in ((mode, "AEM 1"), (shape, "LCO deflection")):
            w = rows @ vec
            axis.plot(s, w / np.max(np.abs(rows @ vec)), label=name)
        axis.set(xlabel=lab, ylabel="normalised w")
        axis.grid(alpha=0.3)
        axis.legend()
    fig.suptitle(f"first AEM vs LCO shape, λ = {float(response.lam):g}")
    return _save(fig, path)


def plot_control(response: ClosedLoopResponse, v_max: float, path, title: str = "") -> Path:
    """Paper Fig. 5: w/h at the output point, demanded and applied voltages, and the EKF's
    relative estimation error, against τ after switch-on."""
    ts = np.asarray(response.ts)
    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True, layout="constrained")
    ax[0].plot(ts, np.asarray(response.w), lw=0.7)
    ax[0].set(ylabel="w/h at output point",
              title=title or f"closed loop: {response.outcome_name}")
    for k in range(response.voltage_applied.shape[1]):
        line, = ax[1].plot(ts, np.asarray(response.voltage_applied)[:, k], lw=0.8,
                           label=f"channel {k + 1} applied")
        ax[1].plot(ts, np.asarray(response.voltage_demanded)[:, k], lw=0.5, ls="--",
                   color=line.get_color(), label=f"channel {k + 1} demanded")
    for v in (-v_max, v_max):
        ax[1].axhline(v, color="k", lw=0.5, ls=":")
    ax[1].set(ylabel="voltage (V)")
    ax[1].legend(fontsize=7)
    x, xh = np.asarray(response.q), np.asarray(response.q_estimate)
    err = np.linalg.norm(x - xh, axis=1) / np.maximum(np.linalg.norm(x, axis=1), 1e-300)
    ax[2].semilogy(ts, np.maximum(err, 1e-16), lw=0.7)
    ax[2].set(xlabel="τ after switch-on", ylabel="EKF relative error (q̂)")
    return _save(fig, path)


def plot_placement(mesh, nfcg, nkfeg, layout, path, title: str = "") -> Path:
    """Paper Figs. 4, 6, 8, 11: the NFCG and NKFEG maps over the elements and the selected
    layout (actuators A, sensors S)."""
    nx, ny = mesh
    fig, ax = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
    for a, values, name in ((ax[0], nfcg, "NFCG ‖K_LQR‖"), (ax[1], nkfeg, "NKFEG ‖K_Kalman‖")):
        im = a.imshow(np.asarray(values).reshape(ny, nx), origin="lower", cmap="viridis")
        fig.colorbar(im, ax=a, shrink=0.8)
        a.set(title=name, xlabel="element i (x, flow →)", ylabel="element j (y)")
    roles = np.zeros((ny, nx))
    act = np.asarray(layout.actuator_channel).reshape(ny, nx)
    sen = np.asarray(layout.sensor_channel).reshape(ny, nx)
    roles[act >= 0] = 1
    roles[sen >= 0] = 2
    ax[2].imshow(roles, origin="lower", cmap="Pastel1", vmin=0, vmax=8)
    for j in range(ny):
        for i in range(nx):
            if act[j, i] >= 0:
                ax[2].text(i, j, f"A{act[j, i] + 1}", ha="center", va="center", fontsize=7)
            elif sen[j, i] >= 0:
                ax[2].text(i, j, f"S{sen[j, i] + 1}", ha="center", va="center", fontsize=7)
    ax[2].set(title=f"layout ({layout.area_fraction:.1%} of the area)", xlabel="element i",
              ylabel="element j")
    fig.suptitle(title)
    return _save(fig, path)


def plot_optimized_layout(mesh, density, optimized, gain_norm, sensors, path,
                          title: str = "") -> Path:
    """The optimised densities, the 0/1 actuators kept, and the gain-norm actuators (each
    (nelem,); sensors (nelem,) bool marked S in both layouts)."""
    nx, ny = mesh
    fig, ax = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
    im = ax[0].imshow(np.asarray(density).reshape(ny, nx), origin="lower", cmap="viridis",
                      vmin=0, vmax=1)
    fig.colorbar(im, ax=ax[0], shrink=0.8)
    ax[0].set(title="optimised densities ρ", xlabel="element i (x, flow →)",
              ylabel="element j (y)")
    sen = np.asarray(sensors).reshape(ny, nx)
    for a, chosen, name in ((ax[1], optimized, "optimised (0/1)"),
                            (ax[2], gain_norm, "NFCG/NKFEG")):
        act = np.asarray(chosen).reshape(ny, nx)
        a.imshow(np.where(act, 1, np.where(sen, 2, 0)), origin="lower", cmap="Pastel1",
                 vmin=0, vmax=8)
        for j, i in zip(*np.nonzero(sen)):
            a.text(i, j, "S", ha="center", va="center", fontsize=7)
        for j, i in zip(*np.nonzero(act)):
            a.text(i, j, "A", ha="center", va="center", fontsize=7)
        a.set(title=name, xlabel="element i", ylabel="element j")
    fig.suptitle(title)
    return _save(fig, path)


def plot_pass_rate(record: RobustLambdaMax, path, title: str = "") -> Path:
    """The fraction of the switch-on runs suppressed at every λ a `robust_lambda_max` tried
    (against λ/λ_cr), with λ_max marked: a ragged boundary shows as rates between 0 and 1."""
    lams = np.array([p.lam for p in record.points]) / record.lambda_cr
    rates = np.array([p.pass_rate for p in record.points])
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(lams, rates, "o-", ms=3, lw=0.8)
    ax.axvline(record.ratio, color="k", ls="--", lw=0.8,
               label=f"λ_max = {record.lambda_max:.1f} ({record.ratio:.3f} λ_cr)")
    ax.set_xlabel("λ / λ_cr")
    ax.set_ylabel(f"suppressed runs (of {record.phases})")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(loc="lower left")
    ax.set_title(title)
    return _save(fig, path)


def plot_weights(study, path, title: str = "") -> Path:
    """λ_max/λ_cr of a `jaxflutter.studies.weights_study` against the demanded peak voltage and
    the control energy at λ_max (log axes), one marker per c_e, each point labelled by c_R/c_Q;
    weight sets without a λ_max are listed in the title's second line."""
    rows = [r for r in study.rows if r["lambda_max"] is not None]
    missing = [r for r in study.rows if r["lambda_max"] is None]
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 3.8), sharey=True)
    markers = "osD^v<>p*h"
    for k, c_e in enumerate(sorted({r["c_e"] for r in rows})):
        group = [r for r in rows if r["c_e"] == c_e]
        for ax, field in zip(axes, ("v_peak_demanded", "control_energy")):
            x = [r[field] for r in group]
            ax.plot(x, [r["ratio"] for r in group], markers[k % len(markers)], ls="none",
                    label=f"c_e = {c_e:g}")
            for r, xi in zip(group, x):
                ax.annotate(f"{r['c_r'] / r['c_q']:g}", (xi, r["ratio"]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
    axes[0].set_xlabel("demanded peak voltage at λ_max (V)")
    axes[1].set_xlabel("control energy at λ_max (V² s)")
    axes[0].set_ylabel("λ_max / λ_cr (labels: c_R / c_Q)")
    for ax in axes:
        ax.set_xscale("log")
        # Within a decade the minor ticks carry the labels, which then overlap: plain numbers.
        ax.xaxis.set_major_formatter(ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(ticker.FormatStrFormatter("%g"))
        ax.tick_params(axis="x", which="minor", labelsize=7)
    axes[0].legend(loc="best", fontsize=8)
    if missing:
        title += "\nno λ_max: " + ", ".join(f"c_R/c_Q {r['c_r'] / r['c_q']:g}, c_e {r['c_e']:g}"
                                             for r in missing)
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)
