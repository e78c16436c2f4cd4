"""Pictures of forms for designers: a shaded view, a side elevation and a section.

matplotlib (Agg) is imported inside each function.  A form is given as a sampled
surface grid (R, R, 3), a BSplineSurface, or a dict of DoorForm outputs (its
``mesh_glb`` and ``window_outline``).  The paint is shaded with a diffuse light and
a studio reflection (a bright horizon band), which shows the crown, the tumblehome and
any ripple of the surface the way highlights on a clay model do.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ._bspline import BSplineSurface
from ._gltf import model_from_gltf

#: Camera: from the front, outside and a little above (matplotlib azimuth, elevation).
VIEW = (112.0, 10.0)
PAINT = np.array([0.33, 0.42, 0.55])
GLASS = np.array([0.10, 0.13, 0.17])
ORIGIN_EDGE = "#c0392b"


def _grid_and_outline(form: Any) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(form, BSplineSurface):
        t = np.linspace(0.0, 1.0, 64)
        return form.grid(t, t), None
    if isinstance(form, Mapping):
        outline = form.get("window_outline")
        if "samples" in form:
            grid = np.asarray(form["samples"], dtype=float)
        else:
            import trimesh

            blob = form["mesh_glb"]
            scene = trimesh.load(io.BytesIO(blob.data), file_type="glb", process=False)
            mesh = next(iter(scene.geometry.values())) if isinstance(scene, trimesh.Scene) else scene
            grid = model_from_gltf(np.asarray(mesh.vertices, dtype=float))  # glTF is Y-up: back to z up
        r = int(round(np.sqrt(grid.size // 3)))
        return grid.reshape(r, r, 3), None if outline is None else np.asarray(outline, dtype=float)
    grid = np.asarray(form, dtype=float)
    if grid.ndim != 3 or grid.shape[-1] != 3:
        raise ValueError(f"render: expected a sampled surface (R, R, 3), got shape {grid.shape}")
    return grid, None


def _refine(grid: np.ndarray, count: int) -> np.ndarray:
    """The sampled grid resampled to count x count by bicubic interpolation (smoother pictures)."""
    if grid.shape[0] >= count and grid.shape[1] >= count:
        return grid
    from scipy.interpolate import RectBivariateSpline

    a, b = np.linspace(0.0, 1.0, grid.shape[0]), np.linspace(0.0, 1.0, grid.shape[1])
    t = np.linspace(0.0, 1.0, count)
    return np.stack([RectBivariateSpline(a, b, grid[..., c])(t, t) for c in range(3)], axis=-1)


def _window_mask(grid: np.ndarray, outline: np.ndarray | None) -> np.ndarray:
    if outline is None:
        return np.zeros(grid.shape[:2], dtype=bool)
    from matplotlib.path import Path

    return Path(outline[:, [0, 2]]).contains_points(grid[..., [0, 2]].reshape(-1, 2)).reshape(grid.shape[:2])


def _shade(grid: np.ndarray, mask: np.ndarray, view: tuple[float, float] = VIEW) -> np.ndarray:
    """RGBA per vertex: paint (glass inside the window) lit by a key light and a studio horizon."""
    du = np.gradient(grid, axis=0)
    dv = np.gradient(grid, axis=1)
    n = np.cross(dv, du)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    az, el = np.radians(view[0]), np.radians(view[1])
    eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    light = np.array([-0.45, 0.65, 0.62])
    light /= np.linalg.norm(light)
    diffuse = np.clip(n @ light, 0.0, 1.0)[..., None]
    refl = 2.0 * (n @ eye)[..., None] * n - eye
    rz = refl[..., 2:3]
    horizon = np.exp(-((rz + 0.02) / 0.035) ** 2)
    sky = np.clip(rz, 0.0, 1.0) ** 0.7
    base = np.where(mask[..., None], GLASS, PAINT)
    gloss = np.where(mask[..., None], 0.55, 0.35)
    rgb = base * (0.18 + 0.95 * diffuse) + gloss * (0.85 * horizon + 0.45 * sky)
    rgb = np.clip(rgb, 0.0, 1.0)
    return np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,))], axis=-1)


def _box_limits(grids: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.min([g.reshape(-1, 3).min(0) for g in grids], axis=0)
    hi = np.max([g.reshape(-1, 3).max(0) for g in grids], axis=0)
    return lo, hi


def _draw_3d(ax, grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, outline: np.ndarray | None = None,
             count: int = 128) -> None:
    grid = _refine(grid, count)
    colors = _shade(grid, _window_mask(grid, outline))
    ax.plot_surface(grid[..., 0], grid[..., 1], grid[..., 2], facecolors=colors, rstride=1, cstride=1,
                    linewidth=0, antialiased=False, shade=False)
    for edge in (grid[0], grid[-1], grid[:, 0], grid[:, -1]):
        ax.plot(edge[:, 0], edge[:, 1], edge[:, 2], color="#1b2430", linewidth=0.6)
    pad = 0.02
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_zlim(lo[2] - pad, hi[2] + pad)
    ax.set_box_aspect(tuple(hi - lo + 2 * pad))
    ax.view_init(elev=VIEW[1], azim=VIEW[0])
    ax.set_axis_off()


def _outline_xz(grid: np.ndarray) -> np.ndarray:
    ring = np.vstack([grid[:, 0], grid[-1], grid[::-1, -1], grid[0, ::-1]])
    return ring[:, [0, 2]]


def _section(grid: np.ndarray, outline: np.ndarray | None) -> tuple[np.ndarray, float]:
    """The v-isoparametric column nearest the window's middle (or the door's): points (R, 3)."""
    target = float(np.mean(outline[:, 0])) if outline is not None else float(grid[..., 0].mean())
    col = int(np.argmin(np.abs(grid[:, grid.shape[1] // 2, 0] - target)))
    return grid[col], float(grid[col, grid.shape[1] // 2, 0])


def _style(ax) -> None:
    ax.grid(True, color="#e3e6ea", linewidth=0.6)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.tick_params(labelsize=7, colors="#555")


def render_door(form: Any, path: str | os.PathLike[str], title: str | None = None) -> str:
    """A PNG of one form: a shaded view, the side elevation from outside and a vertical section.

    ``form``: a sampled grid (R, R, 3), a BSplineSurface, or DoorForm outputs.  Returns the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid, outline = _grid_and_outline(form)
    lo, hi = _box_limits([grid])
    fig = plt.figure(figsize=(12, 5.6), dpi=110, facecolor="white")
    ax3 = fig.add_axes((0.0, 0.02, 0.52, 0.9), projection="3d")
    _draw_3d(ax3, grid, lo, hi, outline, count=160)
    ax_e = fig.add_axes((0.56, 0.12, 0.27, 0.74))
    ring = _outline_xz(grid)
    ax_e.fill(ring[:, 0], ring[:, 1], color="#dfe4ea", zorder=1)
    ax_e.plot(ring[:, 0], ring[:, 1], color="#1b2430", linewidth=1.2, zorder=3)
    if outline is not None:
        ax_e.fill(outline[:, 0], outline[:, 2], color="#3b4a5c", alpha=0.85, zorder=2)
        ax_e.plot(outline[:, 0], outline[:, 2], color="#1b2430", linewidth=0.8, zorder=3)
    ax_e.invert_xaxis()
    ax_e.set_aspect("equal")
    ax_e.set_xlabel("x, m (front at right)", fontsize=8)
    ax_e.set_ylabel("z, m", fontsize=8)
    ax_e.set_title("side elevation, from outside", fontsize=9, color="#333")
    _style(ax_e)
    section, x_sec = _section(grid, outline)
    ax_e.axvline(x_sec, color="#c0392b", linewidth=0.7, linestyle="--", zorder=4)
    ax_s = fig.add_axes((0.86, 0.12, 0.12, 0.74))
    ax_s.plot(section[:, 1], section[:, 2], color="#1b2430", linewidth=1.4)
    if outline is not None:
        inside = _window_mask(section[None], outline)[0]
        ax_s.plot(section[inside, 1], section[inside, 2], color="#4d7fb3", linewidth=3.0, alpha=0.8)
    ax_s.set_aspect("equal")
    ax_s.set_xlim(lo[1] - 0.04, hi[1] + 0.04)
    ax_s.set_title(f"section x={x_sec:.2f}", fontsize=9, color="#c0392b")
    ax_s.set_xlabel("y, m (out)", fontsize=8)
    _style(ax_s)
    fig.suptitle(title or "door form", fontsize=12, x=0.03, ha="left", color="#222")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return os.fspath(path)


def render_before_after(before: Any, after: Any, path: str | os.PathLike[str],
                        labels: tuple[str, str] = ("before", "after"), title: str | None = None) -> str:
    """A PNG comparing two forms: both shaded views, the elevations and sections overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (g0, o0), (g1, o1) = _grid_and_outline(before), _grid_and_outline(after)
    lo, hi = _box_limits([g0, g1])
    fig = plt.figure(figsize=(12, 8.4), dpi=110, facecolor="white")
    for k, (g, o, label) in enumerate(((g0, o0, labels[0]), (g1, o1, labels[1]))):
        ax = fig.add_axes((0.01 + 0.33 * k, 0.42, 0.33, 0.52), projection="3d")
        _draw_3d(ax, g, lo, hi, o, count=128)
        ax.set_title(label, fontsize=10, y=0.98)
    ax_e = fig.add_axes((0.69, 0.46, 0.29, 0.44))
    styles = (("#8a94a0", "--", 1.2), ("#c0392b", "-", 1.6))
    for (g, o, label), (color, ls, lw) in zip(((g0, o0, labels[0]), (g1, o1, labels[1])), styles):
        ring = _outline_xz(g)
        ax_e.plot(ring[:, 0], ring[:, 1], color=color, linestyle=ls, linewidth=lw, label=label)
        if o is not None:
            ax_e.plot(o[:, 0], o[:, 2], color=color, linestyle=ls, linewidth=lw * 0.8)
    ax_e.invert_xaxis()
    ax_e.set_aspect("equal")
    ax_e.set_title("side elevation, from outside (front at right)", fontsize=9)
    ax_e.legend(fontsize=8, frameon=False, loc="upper right", bbox_to_anchor=(1.0, 1.0))
    _style(ax_e)
    # Vertical sections at three stations along the door, both forms overlaid.
    for k, frac in enumerate((0.25, 0.55, 0.85)):
        ax_s = fig.add_axes((0.1 + 0.3 * k, 0.06, 0.2, 0.32))
        for g, (color, ls, lw) in zip((g0, g1), styles):
            col = int(round(frac * (g.shape[0] - 1)))
            ax_s.plot(g[col, :, 1], g[col, :, 2], color=color, linestyle=ls, linewidth=lw)
        x_here = float(g0[int(round(frac * (g0.shape[0] - 1))), 0, 0])
        ax_s.set_title(f"section near x = {x_here:.2f} m", fontsize=9, color="#444")
        ax_s.set_aspect("equal")
        ax_s.set_xlim(lo[1] - 0.05, hi[1] + 0.05)
        ax_s.set_ylim(lo[2] - 0.03, hi[2] + 0.03)
        ax_s.set_xlabel("y, m (out)", fontsize=8)
        if k == 0:
            ax_s.set_ylabel("z, m", fontsize=8)
        _style(ax_s)
    fig.suptitle(title or f"{labels[0]} / {labels[1]}", fontsize=12, x=0.03, ha="left")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return os.fspath(path)


def render_grid(forms: Sequence[Any], labels: Sequence[str], path: str | os.PathLike[str], rows: int = 3,
                cols: int = 3, title: str | None = None, origin: int | None = None,
                outlines: Sequence[np.ndarray | None] | None = None) -> str:
    """A contact sheet of variants, one shaded view each with its label under it.

    ``outlines`` (one window outline per form, or None) tints the windows of sampled
    grids, which carry no outline of their own.
    All cells share one camera and one scale, so differences are differences of form.
    ``origin`` (default: the centre cell when there are rows * cols forms) is framed.
    A cell given a list of forms (and of outlines) draws them side by side: the
    parents of a mating at the centre.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if len(forms) > rows * cols:
        raise ValueError(f"render_grid: {len(forms)} forms do not fit {rows} x {cols} cells")
    if len(labels) != len(forms):
        raise ValueError(f"render_grid: {len(labels)} labels for {len(forms)} forms")
    def with_outline(go: tuple[np.ndarray, np.ndarray | None], extra: Any) -> tuple[np.ndarray, np.ndarray | None]:
        g, o = go
        return g, o if o is not None else (None if extra is None else np.asarray(extra, dtype=float))

    cells: list[list[tuple[np.ndarray, np.ndarray | None]]] = []
    for k, f in enumerate(forms):
        group = f if isinstance(f, list) else [f]
        extras = outlines[k] if outlines is not None else None
        extras = extras if isinstance(extras, list) else [extras] * len(group)
        cells.append([with_outline(_grid_and_outline(x), e) for x, e in zip(group, extras)])
    lo, hi = _box_limits([g for cell in cells for g, _ in cell])
    if origin is None and len(forms) == rows * cols and rows % 2 and cols % 2:
        origin = (rows // 2) * cols + cols // 2
    fig = plt.figure(figsize=(3.4 * cols, 3.3 * rows), dpi=100, facecolor="white")
    w, h = 1.0 / cols, (0.95 if title else 1.0) / rows
    # Labels of several lines (a number and its verdicts) get the lower third of the cell, in smaller type.
    lines = max((label.count("\n") + 1 for label in labels), default=1)
    band = 0.12 if lines <= 2 else 0.32
    for k, (cell, label) in enumerate(zip(cells, labels)):
        r, c = divmod(k, cols)
        x0, y0 = c * w, (rows - 1 - r) * h
        n = len(cell)
        for i, (g, o) in enumerate(cell):
            ax = fig.add_axes((x0 + i * w / n, y0 + band * h, w / n, (1 - band) * h), projection="3d")
            _draw_3d(ax, g, lo, hi, o, count=96 if n == 1 else 64)
        fig.text(x0 + w / 2, y0 + band / 2 * h, label, ha="center", va="center", fontsize=10 if lines <= 2 else 8,
                 color=ORIGIN_EDGE if k == origin else "#222", weight="bold" if k == origin else "normal",
                 linespacing=1.3)
        if k == origin:
            fig.add_artist(plt.Rectangle((x0 + 0.01 * w, y0 + 0.01 * h), 0.98 * w, 0.98 * h, fill=False,
                                         edgecolor=ORIGIN_EDGE, linewidth=1.5, transform=fig.transFigure))
    if title:
        fig.suptitle(title, fontsize=12, y=0.99)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return os.fspath(path)
