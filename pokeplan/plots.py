"""Matplotlib figures. Imports matplotlib (Agg backend) only when called."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import se2
from .errors import PokeplanError
from .files import atomic_write
from .validate import number
from .objects import ObjectSpec


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


PLOT_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg")


def check_plot_path(path, inputs=(), name: str = "plot") -> Path:
    """Raise before any work if a plot cannot go to ``path``: an unknown format (the suffix:
    png, pdf, svg, jpg; none means png), or one of ``inputs`` / an existing dataset."""
    from .errors import InvalidArgument
    from .files import check_output

    path = check_output(path, inputs, name)
    fmt = path.suffix[1:].lower() or "png"
    if fmt not in PLOT_FORMATS:
        raise InvalidArgument(f"{name} {path}: format {fmt!r} is not one of {', '.join(PLOT_FORMATS)}")
    return path


def _save(fig, path, inputs=()):
    """Write ``fig`` atomically (format from the suffix, PNG by default); never over an input."""
    path = Path(path)
    fmt = path.suffix[1:].lower() or "png"
    try:
        atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, dpi=130, bbox_inches="tight"), what="plot",
                     inputs=inputs, name="plot")
    except ValueError as exc:  # matplotlib: an unknown format
        raise PokeplanError(f"cannot write plot {path}: {exc}") from None
    finally:
        _pyplot().close(fig)


def busiest_contact(s, window: float) -> float:
    """The contact parameter whose ``±window`` neighbourhood (in s, wrapped) holds most samples."""
    s = np.sort(np.asarray(s, dtype=float))
    if len(s) == 0:
        raise PokeplanError("the dataset is empty")
    ext = np.concatenate([s - 1.0, s, s + 1.0])
    counts = np.searchsorted(ext, s + window, side="right") - np.searchsorted(ext, s - window, side="left")
    return float(s[int(np.argmax(counts))])


def plot_exploration(spec: ObjectSpec, arrays: dict, path, contact_s: float | None = None,
                     window_m: float = 0.004, max_pushes: int = 40, inputs=()):
    """Fig. 3 of Kayser et al.: pushes that share (nearly) one contact point.

    Draws, in the object frame before the push, the object's footprint, each
    selected push as a line from its contact along its direction for its
    distance, and the footprint after the push. Left: the chosen contact;
    right: every sample's displacement (dx, dy) coloured by dgamma.
    """
    plt = _pyplot()
    s_all = arrays["s"]
    window = window_m / spec.contour.perimeter
    if contact_s is not None:
        contact_s = number(contact_s, "contact_s", 0.0, 1.0, high_open=True)
    s0 = busiest_contact(s_all, window) if contact_s is None else contact_s
    ds = np.abs(se2.wrap_angle(2 * np.pi * (s_all - s0))) / (2 * np.pi)
    idx = np.flatnonzero(ds <= window)[:max_pushes]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    base = spec.contour.vertices
    ax.fill(*np.vstack([base, base[:1]]).T, color="0.85", ec="k", lw=1.5, zorder=3, label="before")
    cmap = plt.get_cmap("viridis")
    f = arrays["features"]
    d_max = max(float(f[idx, 4].max()) if len(idx) else 1.0, 1e-9)
    for i in idx:
        x, y, a, b, d = f[i]
        col = cmap(d / d_max)
        ang = a + b
        ax.plot([x - d * np.cos(ang), x], [y - d * np.sin(ang), y], color=col, lw=1.2, zorder=4)
        fp = spec.footprint_world(arrays["displacement"][i])
        ax.plot(*np.vstack([fp, fp[:1]]).T, color=col, lw=0.8, alpha=0.8)
    if len(idx):
        ax.plot(f[idx[0], 0], f[idx[0], 1], "ro", zorder=5, label="contact")
    ax.plot(*spec.com_offset, "k+", ms=10, mew=2, zorder=5, label="centre of mass")
    ax.set_aspect("equal")
    ax.set_title(f"{spec.name}: {len(idx)} pushes at contact s={s0:.3f} (±{window_m * 1000:.0f} mm)\n"
                 "lines: push (pusher travel, drawn ending at the contact), outlines: object after")
    ax.set_xlabel("x (m, object frame)")
    ax.set_ylabel("y (m, object frame)")
    ax.legend(loc="upper right", fontsize=8)
    disp = arrays["displacement"]
    sc = ax2.scatter(disp[:, 0], disp[:, 1], c=disp[:, 2], s=4, cmap="coolwarm")
    fig.colorbar(sc, ax=ax2, label="dγ (rad)")
    ax2.set_aspect("equal")
    ax2.set_title(f"all {len(disp)} displacements (object frame)")
    ax2.set_xlabel("dx (m)")
    ax2.locator_params(axis="x", nbins=5)
    ax2.set_ylabel("dy (m)")
    _save(fig, path, inputs)
    return s0, len(idx)


def _prediction_panels(axes, pred, true):
    labels = ("dx (m)", "dy (m)", "dγ (rad)")
    for k, ax in enumerate(axes):
        ax.scatter(true[:, k], pred[:, k], s=3, alpha=0.5)
        lo = float(min(true[:, k].min(), pred[:, k].min()))
        hi = float(max(true[:, k].max(), pred[:, k].max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"true {labels[k]}")
        ax.set_ylabel(f"predicted {labels[k]}")
        ax.set_aspect("equal")


def plot_predictions(pred, true, path, title: str = "", inputs=()):
    """Predicted against true displacement, one panel each for x, y and gamma."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.3))
    _prediction_panels(axes, np.asarray(pred), np.asarray(true))
    fig.suptitle(title)
    _save(fig, path, inputs)


def plot_fit(result, path, title: str = "", inputs=()):
    """Learning curves and test-split predictions of a :class:`pokeplan.model.FitResult`."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.3))
    ax = axes[0]
    if result.train_loss:
        ax.plot(result.train_loss, label="train")
        ax.plot(result.val_loss, label="validation")
        ax.axvline(result.best_epoch, color="k", ls=":", lw=0.8, label=f"best epoch {result.best_epoch}")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    else:  # a physics model: least squares, no epochs
        ax.text(0.5, 0.5, "least squares fit\n(no epochs)", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("epoch")
    ax.set_ylabel("SE(2) loss")
    _prediction_panels(axes[1:], result.test_predictions, result.test_targets)
    fig.suptitle(title)
    _save(fig, path, inputs)


def _draw_scene(ax, scene):
    """The workspace outline and the obstacles' footprints."""
    x0, x1, y0, y1 = scene.workspace
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="0.4", lw=1)
    for o in scene.obstacles:
        fp = np.vstack([o.footprint, o.footprint[:1]])
        ax.fill(fp[:, 0], fp[:, 1], color="0.55", zorder=2)


def _finish_table_axes(ax, scene, title):
    x0, x1, y0, y1 = scene.workspace
    ax.set_xlim(x0 - 0.02, x1 + 0.02)
    ax.set_ylim(y0 - 0.02, y1 + 0.02)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)


def plot_plan(plan, scene, spec: ObjectSpec, path, title: str = "", inputs=()):
    """Fig. 2 of Kayser et al.: obstacles, the explored tree (black), the object's footprint
    along the plan, the goal (green) and the pushes as arrows."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    _draw_scene(ax, scene)
    ts, tp = plan.tree_states, plan.tree_parents
    if len(ts) > 1:
        from matplotlib.collections import LineCollection

        child = np.flatnonzero(tp >= 0)
        segs = np.stack([ts[tp[child], :2], ts[child, :2]], axis=1)
        ax.add_collection(LineCollection(segs, colors="k", linewidths=0.4, alpha=0.6, zorder=1))
    g = spec.footprint_world(plan.goal)
    ax.fill(*np.vstack([g, g[:1]]).T, color="tab:green", alpha=0.35, zorder=3, label="goal")
    cmap = plt.get_cmap("autumn")
    n = len(plan.poses)
    for i, pose in enumerate(plan.poses):
        fp = spec.footprint_world(pose)
        ax.plot(*np.vstack([fp, fp[:1]]).T, color=cmap(i / max(n - 1, 1)), lw=1.2, zorder=4,
                label="object along the plan" if i == 0 else None)
    for i in range(plan.num_pushes):
        p0, u, d = plan.prepush_world[i], plan.direction_world[i], plan.controls[i, 2] + 0.005
        ax.annotate("", xy=p0 + u * d, xytext=p0, zorder=5,
                    arrowprops=dict(arrowstyle="->", color="tab:blue", lw=1.3))
    ax.plot(*plan.poses[:, :2].T, color="tab:red", lw=0.8, ls="--", zorder=4)
    _finish_table_axes(ax, scene, title or f"{plan.planner}: {plan.status}, {plan.num_pushes} pushes, tree "
                                           f"{plan.tree_size} nodes, {plan.planning_time_s:.2f} s")
    _save(fig, path, inputs)


def plot_run(record, scene, spec: ObjectSpec, path, title: str = "", inputs=()):
    """The executed trajectory (observed poses, blue) over the plans (dashed), the goal in green."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    _draw_scene(ax, scene)
    for k, plan in enumerate(record.plans):
        ax.plot(*plan.poses[:, :2].T, ls="--", lw=1, color="tab:orange", alpha=0.8, zorder=3,
                label="plans (first and replans)" if k == 0 else None)
    g = spec.footprint_world(record.goal)
    ax.fill(*np.vstack([g, g[:1]]).T, color="tab:green", alpha=0.35, zorder=3, label="goal")
    observed = np.vstack([record.start[None]] + [s.observed_pose[None] for s in record.steps])
    for i, pose in enumerate(observed):
        fp = spec.footprint_world(pose)
        ax.plot(*np.vstack([fp, fp[:1]]).T, color="tab:blue", lw=1.0, alpha=0.35 + 0.65 * i / max(len(observed) - 1, 1),
                zorder=4, label="executed" if i == 0 else None)
    ax.plot(*observed[:, :2].T, "o-", color="tab:blue", ms=3, lw=1.2, zorder=5)
    for s in record.steps:
        p0, p1 = s.push.prepush_world, s.push.end_world
        ax.annotate("", xy=p1, xytext=p0, zorder=6, arrowprops=dict(arrowstyle="->", color="k", lw=0.8))
        if s.replanned:
            ax.plot(*s.observed_pose[:2], "x", color="tab:red", ms=8, mew=2, zorder=6)
    _finish_table_axes(ax, scene, title or f"{record.policy}: {record.reason}, {record.num_pushes} pushes, "
                                           f"{record.num_replans} replans (red x)")
    _save(fig, path, inputs)


def save_gif(frames, path, fps: int = 4, inputs=()):
    """Write RGB frames (list of (H, W, 3) uint8) as an animated GIF."""
    from PIL import Image

    if not frames:
        raise PokeplanError("no frames to record")
    images = [Image.fromarray(f) for f in frames]
    atomic_write(path, lambda fh: images[0].save(fh, format="GIF", save_all=True, append_images=images[1:],
                                                 duration=int(1000 / fps), loop=0),
                 what="recording", inputs=inputs, name="record")
