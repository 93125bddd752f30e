"""Figures of a sweep, of a study and of single rollouts (matplotlib, headless).

* ``success_grid_figure``: the success regions of the controllers over the grid of object
  displacements, one panel per controller, in the style of the paper's Fig. 7, each cell shaded
  by the success fraction of its replicas.
* ``area_bar_figure``: the success area of each controller, with its 95 % interval, beside the
  paper's.
* ``rollout_figure``: one rollout seen from above, with its forces and palm distance over time.
* ``sweep_figures``: the first two for a finished sweep, written as PNG and PDF.
* ``tornado_figure``, ``response_figure``, ``heatmap_figure``: a study's areas over its
  parameters (``experiments/grid/study.py``).

Displacements are in the gripper frame, in mm, from the nominal grasp location (the object's
nominal centre): ``dx`` forward (from the palm toward the fingertips), ``dy`` toward the left
finger. The grid plots put dy on the horizontal axis (increasing to the right) and dx on the
vertical one (increasing upward, the direction the fingers point); the rollout plot uses the same
orientation for the world's x-y plane.

Every figure is a ``matplotlib.figure.Figure`` on an Agg canvas, made without ``pyplot``: nothing
here needs a display or changes the backend of a caller that uses pyplot itself.
"""

from __future__ import annotations

import os
import pathlib
import shutil
from typing import NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.ticker import FuncFormatter
from matplotlib.transforms import blended_transform_factory

from mjx_reflex.control import controllers as ctl
from mjx_reflex.report import areas

# Fill of the cells each controller adds beyond the earlier ones (the paper's Fig. 7 colours)
TIER_COLORS = {"baseline": "#c9c9c9", "partial": "#a6cee3", "full": "#7fc97f"}
_SPARE_COLORS = ("#fdbf6f", "#cab2d6", "#fb9a99", "#ffff99")
NOMINAL_COLOR = "#404040"
LOSS_COLOR = "#d62728"
BASE_COLOR = "#d62728"
PAPER_COLOR = "#8c8c8c"
DX_LABEL = "dx: forward [mm]"
DY_LABEL = "dy: toward left finger [mm]"
_LOSS_HATCH = "////"


def _new_figure(**kw) -> Figure:
  fig = Figure(**kw)
  FigureCanvasAgg(fig)
  return fig


def _tier_order(names) -> list[str]:
  """Controllers in the order they build on each other: the registry's, unknown ones last."""
  reg = list(ctl.REGISTRY)
  known = [n for n in reg if n in names]
  return known + [n for n in names if n not in reg]


def _tier_color(name: str, order: list[str]) -> str:
  if name in TIER_COLORS:
    return TIER_COLORS[name]
  return _SPARE_COLORS[order.index(name) % len(_SPARE_COLORS)]


def _whiskers(v, lo, hi):
  """Error-bar lengths below and above ``v`` reaching ``lo`` and ``hi`` (a percentile interval
  need not hold its point estimate: a side beyond the value gets no whisker)."""
  return [[max(v - lo, 0.0)], [max(hi - v, 0.0)]]


def _fmt_area(a: float) -> str:
  return f"{a:,.0f}"


def _cell_patches(ys, xs, mask, pitch):
  ii, jj = np.nonzero(mask)
  return [Rectangle((ys[j] - pitch / 2, xs[i] - pitch / 2), pitch, pitch) for i, j in zip(ii, jj)]


def _shaded(face, p):
  """``face`` lightened toward white for a success fraction p (full colour at p = 1)."""
  rgb = np.asarray(to_rgb(face))
  return tuple(1.0 - (1.0 - rgb) * (0.2 + 0.8 * float(p)))


def _add_cells(ax, ys, xs, mask, pitch, face, edge="none", hatch=None, lw=0.0, z=1, shade=None,
               ls="-"):
  patches = _cell_patches(ys, xs, mask, pitch)
  if not patches:
    return
  if shade is not None:  # one colour per cell, by its success fraction
    face = [_shaded(face, shade[i, j]) for i, j in zip(*np.nonzero(mask))]
  kw = {"linestyle": ls}
  if hatch:
    kw["hatch"] = hatch
    try:  # matplotlib >= 3.10 colours hatches separately
      PatchCollection([], hatchcolor=LOSS_COLOR)
      kw["hatchcolor"] = LOSS_COLOR
    except (TypeError, AttributeError, ValueError):
      pass
  ax.add_collection(PatchCollection(patches, facecolor=face, edgecolor=edge, linewidth=lw,
                                    zorder=z, **kw))


# ----------------------------------------------------------------------------- success grid


def success_grid_figure(cfg, counts: dict, summary: dict, finger_bases_mm=None) -> Figure:
  """The success regions, one panel per controller of ``cfg.controllers`` (the paper's Fig. 7).

  Args:
    cfg: the ``config.SweepConfig``.
    counts: per controller (successes k, tries n), each (len(cfg.xs_mm), len(cfg.ys_mm)); [i, j]
      is the cell at dx = xs_mm[i], dy = ys_mm[j] (``areas.counts``).
    summary: ``summary.summarize``'s dict (areas, intervals and cell counts for the titles).
    finger_bases_mm: optional (2, 2) (dx, dy) of the left and right finger bases, mm from the
      nominal object centre; drawn as red dots when inside or near the grid.

  Each panel shows in grey the cells the baseline grasps (on every panel, for reference) and
  colours the cells this controller grasps beyond the controllers it builds on (registry order:
  baseline, partial, full) by the controller that first grasps them. A cell counts when at
  least half of its replicas succeed; its shade is this controller's success fraction, and
  cells where some but fewer than half succeed are drawn faintly with a dotted edge. Cells an
  earlier controller grasps but this one does not are hatched red.
  """
  xs, ys = np.asarray(cfg.xs_mm, float), np.asarray(cfg.ys_mm, float)
  pitch = float(cfg.pitch_mm)
  names = list(cfg.controllers)
  order = _tier_order(names)
  shape = (len(xs), len(ys))
  empty = (np.zeros(shape, int), np.zeros(shape, int))
  sets = {n: areas.success_cells(*counts.get(n, empty)) for n in names}
  rate = {n: areas.rates(*counts.get(n, empty)) for n in names}
  empty = np.zeros(shape, bool)
  ctrl_summary = summary.get("controllers", {})
  frame = _grid_frame(xs, ys, pitch, finger_bases_mm)

  n = len(names)
  span_w, span_h = frame.ly1 - frame.ly0, frame.lx1 - frame.lx0
  panel_w = 4.3
  panel_h = panel_w * span_h / span_w
  fig = _new_figure(figsize=(panel_w * n + 0.6, panel_h + 2.3), layout="constrained")
  axes = fig.subplots(1, n, squeeze=False, sharex=True, sharey=True)[0]
  base_name = "baseline" if "baseline" in names else None
  base_set = sets[base_name] if base_name else empty
  i0 = int(np.argmin(np.abs(xs)))
  j0 = int(np.argmin(np.abs(ys)))

  for ax, name in zip(axes, names):
    _panel_cells(ax, name, xs, ys, pitch, sets, rate, order, base_name, base_set)
    _panel_marks(ax, xs, ys, pitch, frame, i0, j0)
    ax.set_title(_panel_title(name, sets[name], pitch, ctrl_summary, base_name), fontsize=10)
    ax.set_xlim(frame.ly0, frame.ly1)
    ax.set_ylim(frame.lx0, frame.lx1)
    ax.set_aspect("equal")
    ax.set_xlabel(DY_LABEL)
    ax.tick_params(labelsize=8)
  axes[0].set_ylabel(DX_LABEL)

  reps = summary.get("replicas", len(summary.get("seeds", cfg.seeds)))
  _grid_legend(fig, order, base_name, reps, frame)
  fig.suptitle(
      f"Grasp success over object displacement: {summary.get('object', cfg.object.name)}, "
      f"{pitch:g} mm cells, {reps} replica(s) per cell (a cell counts when at least half "
      f"succeed; shade: its success fraction; [95 % interval])", fontsize=11)
  return fig


class _GridFrame(NamedTuple):
  """The grid's extent (mm), the plotted extent, and the finger bases near and far from it."""

  y_lo: float
  y_hi: float
  x_lo: float
  x_hi: float
  ly0: float
  ly1: float
  lx0: float
  lx1: float
  bases_in: list  # (index, dx, dy) of each finger base drawn on the panels
  bases_out: list  # (index, dx, dy) of each too far off the grid, named in the legend


def _grid_frame(xs, ys, pitch: float, finger_bases_mm) -> _GridFrame:
  """The extent of the grid, widened to hold the finger bases when they are near it."""
  y_lo, y_hi = ys[0] - pitch / 2, ys[-1] + pitch / 2
  x_lo, x_hi = xs[0] - pitch / 2, xs[-1] + pitch / 2
  near = max(0.5 * max(y_hi - y_lo, x_hi - x_lo), 3 * pitch)
  bases_in, bases_out = [], []
  if finger_bases_mm is not None:
    fb = np.asarray(finger_bases_mm, float).reshape(-1, 2)
    for k, (bx, by) in enumerate(fb):
      out_by = max(y_lo - by, by - y_hi, x_lo - bx, bx - x_hi, 0.0)
      (bases_in if out_by <= near else bases_out).append((k, bx, by))
  pad = 0.6 * pitch
  ly0, ly1, lx0, lx1 = y_lo, y_hi, x_lo, x_hi
  for _, bx, by in bases_in:
    ly0, ly1 = min(ly0, by - pad), max(ly1, by + pad)
    lx0, lx1 = min(lx0, bx - pad), max(lx1, bx + pad)
  return _GridFrame(y_lo, y_hi, x_lo, x_hi, ly0, ly1, lx0, lx1, bases_in, bases_out)


def _panel_cells(ax, name, xs, ys, pitch, sets, rate, order, base_name, base_set) -> None:
  """One controller's cells: the baseline's for reference, those it adds coloured by the first
  controller that grasps them, the ones fewer than half its replicas grasp, and its losses."""
  own = sets[name]
  shape = own.shape
  # the controllers this one builds on (those before it in registry order), and the baseline
  earlier = order[:order.index(name)] if name in order else []
  # reference: the baseline's set on every panel
  if base_name:
    keep = base_set & own
    _add_cells(ax, ys, xs, keep, pitch, _tier_color(base_name, order), shade=rate[name])
  # this controller's cells, coloured by the first controller (up to this one) that grasps them
  claimed = base_set.copy()
  for m in [m for m in earlier if m != base_name] + [name]:
    if m == base_name:
      continue
    add = own & sets[m] & ~claimed
    _add_cells(ax, ys, xs, add, pitch, _tier_color(m, order), shade=rate[name])
    claimed |= sets[m]
  # cells where some replicas succeed, fewer than half
  some = (rate[name] > 0) & ~own
  _add_cells(ax, ys, xs, some, pitch, _tier_color(name, order), edge="#777777", lw=0.6,
             shade=rate[name], ls=":", z=2)
  # losses: grasped by an earlier controller (or the baseline), not by this one
  claimed = np.zeros(shape, bool)
  for m in ([base_name] if base_name else []) + [m for m in earlier if m != base_name]:
    lost = sets[m] & ~own & ~claimed
    _add_cells(ax, ys, xs, lost, pitch, _tier_color(m, order), edge=LOSS_COLOR,
               hatch=_LOSS_HATCH, lw=1.0, z=4)
    claimed |= sets[m]


def _panel_marks(ax, xs, ys, pitch, frame: _GridFrame, i0: int, j0: int) -> None:
  """The grid lines, the grid's border, the nominal grasp location and the finger bases."""
  # grid lines at the cell edges
  ey = np.concatenate([ys - pitch / 2, ys[-1:] + pitch / 2])
  ex = np.concatenate([xs - pitch / 2, xs[-1:] + pitch / 2])
  segs = [[(y, ex[0]), (y, ex[-1])] for y in ey] + [[(ey[0], x), (ey[-1], x)] for x in ex]
  ax.add_collection(LineCollection(segs, colors="#dddddd", linewidths=0.6, zorder=3))
  ax.add_patch(Rectangle((frame.y_lo, frame.x_lo), frame.y_hi - frame.y_lo,
                         frame.x_hi - frame.x_lo, fill=False, edgecolor="#999999",
                         linewidth=0.8, zorder=3))
  # nominal grasp location
  ax.add_patch(Rectangle((ys[j0] - pitch / 2, xs[i0] - pitch / 2), pitch, pitch, fill=False,
                         edgecolor=NOMINAL_COLOR, linewidth=2.2, zorder=5))
  ax.plot([ys[j0]], [xs[i0]], marker="+", color=NOMINAL_COLOR, markersize=7, mew=1.5,
          zorder=5)
  # finger bases
  for k, bx, by in frame.bases_in:
    ax.plot([by], [bx], "o", color=BASE_COLOR, markersize=7, zorder=6, clip_on=False)
    side = "left" if k == 0 else "right" if k == 1 else f"#{k}"
    ax.annotate(f"{side}\nfinger base", (by, bx), xytext=(0, 9), textcoords="offset points",
                ha="center", va="bottom", fontsize=7, color=BASE_COLOR, zorder=6)


def _panel_title(name: str, own, pitch: float, ctrl_summary: dict, base_name) -> str:
  """A panel's title: the area with its interval and cells, the gain over the baseline, the
  paper's area, and whether the set touches the grid's border."""
  c = ctrl_summary.get(name, {})
  area = float(c.get("area_mm2", own.sum() * pitch**2))
  ncell = int(c.get("cells", own.sum()))
  ci = c.get("area_ci_mm2")
  ci = f" [{_fmt_area(ci[0])}, {_fmt_area(ci[1])}]" if ci and ci[0] != ci[1] else ""
  lines = [f"{name}: {_fmt_area(area)}{ci} mm² ({ncell} cells)"]
  extra = []
  base_area = ctrl_summary.get(base_name, {}).get("area_mm2") if base_name else None
  if base_area and name != base_name:
    extra.append(f"{100 * (area / base_area - 1):+.1f}% vs baseline")
  if name in areas.PAPER_AREAS:
    extra.append(f"paper {_fmt_area(areas.PAPER_AREAS[name])} mm²")
  if extra:
    lines.append(", ".join(extra))
  if c.get("touches_border"):
    lines.append("(touches the grid border: area truncated)")
  return "\n".join(lines)


def _grid_legend(fig, order: list, base_name, reps: int, frame: _GridFrame) -> None:
  """The success grid's legend, below the panels."""
  handles = []
  for m in order:
    if m == base_name:
      label = f"{m} grasps"
    else:
      before = order[:order.index(m)]
      label = f"{m} adds beyond {' ∪ '.join(before)}" if before else f"{m} grasps"
    handles.append(Patch(facecolor=_tier_color(m, order), edgecolor="#999999", label=label))
  handles.append(Patch(facecolor="white", edgecolor="#999999", label="fails"))
  if reps > 1:
    handles.append(Patch(facecolor=_shaded(TIER_COLORS["baseline"], 0.25), edgecolor="#777777",
                         linestyle=":", label="some replicas succeed, fewer than half"))
  handles.append(Patch(facecolor="white", edgecolor=LOSS_COLOR, hatch=_LOSS_HATCH,
                       label="lost: an earlier controller grasps it"))
  handles.append(Line2D([], [], color=NOMINAL_COLOR, marker="+", markersize=7, mew=1.5, lw=0,
                        label="nominal grasp location (cell outlined)"))
  if frame.bases_in:
    handles.append(Line2D([], [], color=BASE_COLOR, marker="o", lw=0, label="finger base"))
  if frame.bases_out:
    where = ", ".join(f"({bx:.0f}, {by:.0f})" for _, bx, by in frame.bases_out)
    handles.append(Line2D([], [], color=BASE_COLOR, marker="o", lw=0, mfc="none",
                          label=f"finger bases off the plot at (dx, dy) = {where} mm"))
  fig.legend(handles=handles, loc="outside lower center", ncol=min(4, len(handles)), fontsize=8,
             frameon=False)


# ----------------------------------------------------------------------------- area bars


def area_bar_figure(summary: dict) -> Figure:
  """Success area per controller, simulated beside the paper's (``areas.PAPER_AREAS``)."""
  ctrl = summary.get("controllers", {})
  names = list(ctrl)
  order = _tier_order(names)
  base = ctrl.get("baseline", {}).get("area_mm2")
  pbase = areas.PAPER_AREAS["baseline"]
  fig = _new_figure(figsize=(max(4.5, 1.9 * len(names) + 2.0), 4.6), layout="constrained")
  ax = fig.add_subplot()
  x = np.arange(len(names))
  w = 0.38
  top = 0.0
  for k, name in enumerate(names):
    c = ctrl[name]
    a = float(c["area_mm2"])
    gain = f"\n{100 * (a / base - 1):+.1f}%" if base and name != "baseline" else ""
    lo, hi = c.get("area_ci_mm2", [a, a])
    ax.bar(x[k] - w / 2, a, w, color=_tier_color(name, order), edgecolor="#555555")
    ax.errorbar([x[k] - w / 2], [a], yerr=_whiskers(a, lo, hi), color="black", capsize=4, lw=1)
    if "expected_area_mm2" in c:
      e = c["expected_area_mm2"]
      elo, ehi = c.get("expected_area_ci_mm2", [e, e])
      ax.errorbar([x[k] - w / 2 + 0.09], [e], yerr=_whiskers(e, elo, ehi), fmt="D", ms=4,
                  color="#333333", mfc="white", capsize=2, lw=0.8)
    ax.annotate(f"{_fmt_area(a)}{gain}", (x[k] - w / 2, max(a, hi)), xytext=(0, 3),
                textcoords="offset points", ha="center", va="bottom", fontsize=8)
    top = max(top, hi)
    p = areas.PAPER_AREAS.get(name)
    if p is not None:
      pgain = f"\n{100 * (p / pbase - 1):+.1f}%" if name != "baseline" else ""
      ax.bar(x[k] + w / 2, p, w, color="white", edgecolor=PAPER_COLOR, hatch="...")
      ax.annotate(f"{_fmt_area(p)}{pgain}", (x[k] + w / 2, p), xytext=(0, 3),
                  textcoords="offset points", ha="center", va="bottom", fontsize=8,
                  color="#444444")
      top = max(top, p)
  ticks = []
  for name in names:
    c = ctrl[name]
    t = f"{name}\n{int(c.get('cells', 0))} cells"
    if c.get("touches_border"):
      t += "\n(truncated)"
    ticks.append(t)
  ax.set_xticks(x, ticks)
  ax.set_ylabel("success area [mm²]")
  ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}"))
  ax.set_ylim(0, 1.25 * top if top > 0 else 1.0)
  ax.set_xlim(-0.7, len(names) - 0.3)
  ax.legend(handles=[
      Patch(facecolor="#dddddd", edgecolor="#555555",
            label="simulated: counted area (solid), 95 % interval"),
      Line2D([], [], marker="D", ms=4, color="#333333", mfc="white", lw=0,
             label="simulated: expected area, 95 % interval"),
      Patch(facecolor="white", edgecolor=PAPER_COLOR, hatch="...",
            label="paper, SaLoutos et al. 2023 (dotted)")],
      loc="upper left", fontsize=8, frameon=False)
  ax.grid(axis="y", color="#eeeeee")
  ax.set_axisbelow(True)
  ax.set_title(f"Success area: simulation vs paper ({summary.get('object', '')}); "
               "% = gain over baseline", fontsize=10)
  return fig


# ----------------------------------------------------------------------------- one rollout


def _phase_name(code: int) -> str:
  return ctl.PHASE_NAMES[code] if 0 <= code < len(ctl.PHASE_NAMES) else f"phase {code}"


def _object_outline(ax, obj, centre_mm, **kw):
  cy, cx = centre_mm[1], centre_mm[0]
  if obj.shape == "box":
    lx, ly = obj.size[0] * 1000, obj.size[1] * 1000
    ax.add_patch(Rectangle((cy - ly / 2, cx - lx / 2), ly, lx, fill=False, **kw))
  else:  # seen from above: a frustum shows its widest end
    ax.add_patch(Circle((cy, cx), obj.width * 500, fill=False, **kw))


def _unstack_labels(fig, labels, step=11.0, tries=40):
  """Move annotations down (in points) until none overlaps an earlier one."""
  if len(labels) < 2:
    return
  fig.draw_without_rendering()  # runs the layout, so the extents below are final
  renderer = fig.canvas.get_renderer()
  px = fig.dpi / 72.0
  placed = []
  for a in labels:
    box = a.get_window_extent(renderer)
    moved = 0
    while any(box.overlaps(b) for b in placed) and moved < tries:
      moved += 1
      box = box.translated(0, -step * px)
    if moved:
      x, y = a.xyann
      a.xyann = (x, y - step * moved)
    placed.append(box)


def _object_extent_mm(obj) -> float:
  if obj.shape == "box":
    return 500.0 * float(np.hypot(obj.size[0], obj.size[1]))
  return obj.width * 500


def rollout_figure(frames, scene, title: str = "") -> Figure:
  """One rollout from above (world x-y plane) and its tip forces and palm distance over time.

  Args:
    frames: an ``episode.LogFrame`` of ONE rollout, each field with a leading time axis.
    scene: the ``Scene`` it ran in.
    title: the figure's title.
  """
  t = np.asarray(frames.t, float).reshape(-1)
  if np.asarray(frames.tips).ndim != 3:
    raise ValueError("rollout_figure takes the frames of one rollout (tips of shape (T, 2, 3)); "
                     f"got tips of shape {np.asarray(frames.tips).shape}: pick one rollout first")
  phase = np.asarray(frames.phase).astype(int).reshape(-1)
  tips = np.asarray(frames.tips, float) * 1000
  obj = np.asarray(frames.obj, float) * 1000
  wrist = np.asarray(frames.wrist, float) * 1000
  contact = np.asarray(frames.contact).astype(bool)
  force = np.asarray(frames.force, float)
  d = np.asarray(frames.d, float)
  changes = [0] + list(np.flatnonzero(np.diff(phase) != 0) + 1) if len(phase) else []
  path = _RolloutPath(t, phase, tips, obj, wrist, contact, changes)

  fig = _new_figure(figsize=(9.0, 10.5), layout="constrained")
  top, bottom = fig.subfigures(2, 1, height_ratios=[2.5, 1.0])
  _rollout_from_above(fig, top, path, scene)
  _rollout_over_time(bottom, path, force, d)
  fig.suptitle(title or f"rollout: {scene.obj.name}", fontsize=11)
  return fig


TIP_COLORS = ("tab:blue", "tab:orange")
TIP_NAMES = ("left tip", "right tip")


class _RolloutPath(NamedTuple):
  """One rollout's frames as ``rollout_figure`` draws them (positions in mm)."""

  t: np.ndarray  # (T,) s
  phase: np.ndarray  # (T,) the controller's phase
  tips: np.ndarray  # (T, 2, 3)
  obj: np.ndarray  # (T, 3)
  wrist: np.ndarray  # (T, 3) the palm origin
  contact: np.ndarray  # (T, 2) whether each tip touches the object
  changes: list  # the frames where the phase changes (the first frame included)


def _rollout_from_above(fig, top, path: _RolloutPath, scene) -> None:
  """The rollout in the world x-y plane: the tips, the palm and the object's paths, the object at
  the start and the end, the place target and the phase changes, labelled."""
  t, phase, tips, obj, wrist, contact, changes = path
  ax = top.add_subplot()
  ax.plot(wrist[:, 1], wrist[:, 0], color="#aaaaaa", lw=1.0, ls="--", label="palm origin")
  for k in range(2):
    ax.plot(tips[:, k, 1], tips[:, k, 0], color=TIP_COLORS[k], lw=1.4, label=TIP_NAMES[k])
    on = contact[:, k]
    if on.any():
      ax.plot(tips[on, k, 1], tips[on, k, 0], "o", ms=4, mfc=TIP_COLORS[k], mec="black",
              mew=0.5, lw=0, label=f"{TIP_NAMES[k]} in contact")
  ax.plot(obj[:, 1], obj[:, 0], color="black", lw=1.4, label="object centre")
  if len(obj):
    _object_outline(ax, scene.obj, obj[0], edgecolor="#555555", lw=1.2, ls="-")
    _object_outline(ax, scene.obj, obj[-1], edgecolor="black", lw=1.2, ls=":")
    ax.plot([obj[0, 1]], [obj[0, 0]], "s", color="#555555", ms=4)
    ax.plot([obj[-1, 1]], [obj[-1, 0]], "s", color="black", ms=4, mfc="white")
  ax.plot([], [], color="#555555", lw=1.2, label="object at start")
  ax.plot([], [], color="black", lw=1.2, ls=":", label="object at end")
  # where the object should be placed, and the tolerance around it
  task = scene.task
  home = np.asarray(scene.object_home, float) * 1000
  place = home[:2] + np.asarray(task.place_offset, float) * 1000
  ax.plot([place[1]], [place[0]], "x", color="tab:green", ms=8, mew=2, label="place target")
  ax.add_patch(Circle((place[1], place[0]), task.place_tolerance * 1000, fill=False,
                      edgecolor="tab:green", lw=0.8, ls="--"))
  # phase changes, at the midpoint between the tips
  hand = tips[:, :, :2].mean(axis=1)
  labels = []
  for i in changes:
    p = hand[i]
    ax.plot([p[1]], [p[0]], "D", color="black", mfc="yellow", ms=6, zorder=5)
    labels.append(ax.annotate(
        f"{_phase_name(phase[i])} ({t[i]:.2f} s)", (p[1], p[0]), xytext=(10, 6),
        textcoords="offset points", fontsize=8, zorder=6, annotation_clip=False,
        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85),
        arrowprops=dict(arrowstyle="-", color="#777777", lw=0.5, shrinkA=0, shrinkB=3)))
    labels[-1].set_in_layout(False)
  ax.plot([], [], "D", color="black", mfc="yellow", ms=6, lw=0, label="phase change")
  # frame the tips, the object and the place target; the palm path may leave the view
  r = _object_extent_mm(scene.obj)
  pts = [tips[:, :, :2].reshape(-1, 2), obj[:, :2] - r, obj[:, :2] + r,
         place[None] - task.place_tolerance * 1000, place[None] + task.place_tolerance * 1000]
  pts = np.concatenate([q for q in pts if q.size])
  pts = pts[np.all(np.isfinite(pts), axis=1)]
  if len(pts):
    (x0, y0), (x1, y1) = pts.min(axis=0) - 15.0, pts.max(axis=0) + 15.0
    ax.set_xlim(y0, y1)
    ax.set_ylim(x0, x1)
  ax.set_aspect("equal", adjustable="box")
  ax.set_xlabel("world y: toward the left finger [mm]")
  ax.set_ylabel("world x: forward [mm]")
  ax.grid(color="#eeeeee")
  ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
  ax.set_title("from above", fontsize=10)
  _unstack_labels(fig, labels)


def _rollout_over_time(bottom, path: _RolloutPath, force, d) -> None:
  """The tips' normal forces and the palm distance over time, with the phase changes marked."""
  t, phase, changes = path.t, path.phase, path.changes
  bx = bottom.add_subplot()
  for k in range(2):
    bx.plot(t, force[:, k, 2], color=TIP_COLORS[k], lw=1.2, label=f"{TIP_NAMES[k]} normal force")
  bx.set_xlabel("time [s]")
  bx.set_ylabel("normal force [N]")
  bx2 = bx.twinx()
  bx2.plot(t, d[:, 3] * 1000, color="tab:purple", lw=1.0, ls="--", label="palm distance d[3]")
  bx2.set_ylabel("palm distance [mm]", color="tab:purple")
  bx2.tick_params(axis="y", colors="tab:purple")
  trans = blended_transform_factory(bx.transData, bx.transAxes)
  for i in changes:
    if i > 0:
      bx.axvline(t[i], color="#888888", lw=0.8, ls=":")
    bx.text(t[i], 0.98, f" {_phase_name(phase[i])}", transform=trans, rotation=90, ha="left",
            va="top", fontsize=7, color="#444444")
  if len(t):
    if t[-1] > t[0]:
      bx.set_xlim(t[0], t[-1])
    # headroom above the curves for the phase labels
    fz = force[:, :, 2][np.isfinite(force[:, :, 2])]
    lo, hi = (min(0.0, fz.min()), max(fz.max(), 0.1)) if fz.size else (0.0, 1.0)
    bx.set_ylim(lo - 0.05 * (hi - lo), hi + 0.35 * (hi - lo))
    dm = d[:, 3][np.isfinite(d[:, 3])] * 1000
    if dm.size:
      lo, hi = min(0.0, dm.min()), max(dm.max(), 1.0)
      bx2.set_ylim(lo - 0.05 * (hi - lo), hi + 0.35 * (hi - lo))
  h1, l1 = bx.get_legend_handles_labels()
  h2, l2 = bx2.get_legend_handles_labels()
  bx.legend(h1 + h2, l1 + l2, loc="upper left", bbox_to_anchor=(1.1, 1.0), fontsize=8,
            frameon=False)


# ----------------------------------------------------------------------------- a sweep's figures


ENGINE_COLORS = ("#4c72b0", "#dd8452")  # only in run A, only in run B


def engine_diff_figure(cfg, cells_a: dict, cells_b: dict, label_a: str, label_b: str) -> Figure:
  """Two sweeps of the same grid side by side, one panel per controller.

  Cells where both succeed are grey; cells only ``label_a`` or only ``label_b`` grasps are
  coloured, so that the disagreement of two engines (or devices) is visible at a glance.
  ``cells_*[name]`` are bool grids (``areas.success_cells``).
  """
  names = [n for n in cfg.controllers if n in cells_a and n in cells_b]
  xs, ys, pitch = np.asarray(cfg.xs_mm), np.asarray(cfg.ys_mm), cfg.pitch_mm
  fig = _new_figure(figsize=(4.6 * len(names), 5.4), layout="constrained")
  axes = fig.subplots(1, len(names), squeeze=False)[0]
  for ax, name in zip(axes, names):
    a, b = cells_a[name], cells_b[name]
    _add_cells(ax, ys, xs, a & b, pitch, TIER_COLORS["baseline"], edge="white", lw=0.5)
    _add_cells(ax, ys, xs, a & ~b, pitch, ENGINE_COLORS[0], edge="white", lw=0.5)
    _add_cells(ax, ys, xs, b & ~a, pitch, ENGINE_COLORS[1], edge="white", lw=0.5)
    ax.set_xlim(ys[0] - pitch / 2, ys[-1] + pitch / 2)
    ax.set_ylim(xs[0] - pitch / 2, xs[-1] + pitch / 2)
    ax.set_aspect("equal")
    ax.set_xlabel("dy: toward left finger [mm]")
    ax.grid(True, color="#e5e5e5", lw=0.5)
    ax.set_title(f"{name}: {int(a.sum())} ({label_a}) vs {int(b.sum())} ({label_b}),\n"
                 f"{int((a != b).sum())} cells differ")
  axes[0].set_ylabel("dx: forward [mm]")
  fig.legend(handles=[Patch(color=TIER_COLORS["baseline"], label="both succeed"),
                      Patch(color=ENGINE_COLORS[0], label=f"only {label_a}"),
                      Patch(color=ENGINE_COLORS[1], label=f"only {label_b}")],
             loc="outside lower center", ncols=3)
  return fig


def finger_bases_mm(scene) -> np.ndarray:
  """(2, 2) (dx, dy) of the left and right finger bases, mm from the nominal object centre."""
  base = np.asarray(scene.fingers.base, float)
  return np.stack([(base[:, 0] - scene.task.x_grasp) * 1000, base[:, 1] * 1000], axis=1)


def sweep_figures(cfg, df, summary: dict, out_dir, copy_to=None, scene=None) -> list[pathlib.Path]:
  """Write ``success_grid`` and ``area_bars`` (PNG and PDF) into ``out_dir``, and into ``copy_to``.

  Returns the written paths (those in ``out_dir`` first).
  """
  counts = areas.counts(df, cfg.controllers, cfg.xs_mm, cfg.ys_mm)
  if scene is None:
    scene = cfg.scene()
  out_dir = pathlib.Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  written = []
  figs = {"success_grid": success_grid_figure(cfg, counts, summary, finger_bases_mm(scene)),
          "area_bars": area_bar_figure(summary)}
  for stem, fig in figs.items():
    for ext in ("png", "pdf"):
      path = out_dir / f"{stem}.{ext}"
      fig.savefig(path, dpi=150)
      written.append(path)
    fig.clear()
  if copy_to is not None:
    dest = pathlib.Path(copy_to)
    dest.mkdir(parents=True, exist_ok=True)
    for path in list(written):
      target = dest / path.name
      if os.path.abspath(target) != os.path.abspath(path):
        shutil.copyfile(path, target)
        written.append(target)
  return written


# ----------------------------------------------------------------------------- a study's figures


def _ordered(values):
  """Distinct values in a sortable order (numbers ascending; others as first seen)."""
  seen = list(dict.fromkeys(values))
  try:
    return sorted(seen, key=float)
  except (TypeError, ValueError):
    return seen


def tornado_figure(table, names, base: dict, title: str = "") -> Figure:
  """One controller's area at the lowest and highest value of each parameter (the others at
  the base), around the base area: a one-at-a-time study's sensitivity (a tornado chart).

  Args:
    table: the study table's rows of one controller (``study.rows_of``).
    names: the varied parameters' dotted names.
    base: each parameter's base value.
  """
  rows = table.set_index("variant")
  base_row = rows.loc["base"]
  a0 = float(base_row.area_mm2)
  effects = []
  for n in names:
    sub = table[table[n].astype(str) != str(_cell_str(base[n]))]
    sub = sub[[all(str(r[m]) == str(_cell_str(base[m])) for m in names if m != n)
               for _, r in sub.iterrows()]]
    if sub.empty:
      continue
    vals = _ordered(list(sub[n]))
    lo = sub[sub[n].astype(str) == str(vals[0])].iloc[0]
    hi = sub[sub[n].astype(str) == str(vals[-1])].iloc[0]
    effects.append((n, lo, hi, max(abs(lo.area_mm2 - a0), abs(hi.area_mm2 - a0))))
  effects.sort(key=lambda e: e[3])
  fig = _new_figure(figsize=(8.0, 1.0 + 0.55 * max(len(effects), 1)), layout="constrained")
  ax = fig.add_subplot()
  for y, (n, lo, hi, _) in enumerate(effects):
    one = lo.variant == hi.variant  # a single value beside the base: one bar
    for r, color, side in ((lo, "#4c72b0", "low"), (hi, "#dd8452", "high"))[:1 if one else 2]:
      a = float(r.area_mm2)
      ax.barh(y + (-0.18 if side == "low" else 0.18), a - a0, left=a0, height=0.34, color=color,
              edgecolor="#444444", lw=0.5)
      ax.errorbar([a], [y + (-0.18 if side == "low" else 0.18)],
                  xerr=_whiskers(a, r.area_lo_mm2, r.area_hi_mm2), color="black", lw=0.8,
                  capsize=2)
      ax.annotate(f"{r[n]}", (a, y + (-0.18 if side == "low" else 0.18)),
                  xytext=(4 if a >= a0 else -4, 0), textcoords="offset points", va="center",
                  ha="left" if a >= a0 else "right", fontsize=7)
  ax.axvline(a0, color="black", lw=1.0)
  lo0, hi0 = base_row.area_lo_mm2, base_row.area_hi_mm2
  ax.axvspan(lo0, hi0, color="#cccccc", alpha=0.5, lw=0)
  ax.set_yticks(range(len(effects)), [f"{n}\n(base {_cell_str(base[n])})" for n, *_ in effects],
                fontsize=8)
  ax.set_xlabel("success area [mm²] (counted; whiskers: 95 % interval)")
  ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}"))
  ax.legend(handles=[Patch(color="#4c72b0", label="lowest value"),
                     Patch(color="#dd8452", label="highest value"),
                     Patch(color="#cccccc", label="base area, 95 % interval")],
            loc="lower right", fontsize=7, frameon=False)
  ax.set_title(f"{title}: area at the lowest and highest value of each parameter "
               f"(base {a0:,.0f} mm²)", fontsize=10)
  return fig


def _cell_str(v):
  import json
  return json.dumps(v) if isinstance(v, (list, tuple)) else v


def response_figure(table, name: str, base=None, xlabel: str | None = None, log: bool = False,
                    paper_label: str = "base") -> Figure:
  """Each controller's area (with its 95 % interval) against the one varied parameter (a
  column of ``table``); the base (the paper's operating point) marked; ``log``: a log x axis."""
  order = _tier_order(list(dict.fromkeys(table.controller)))
  vals = _ordered(list(table[name]))
  numeric = all(isinstance(v, (int, float, np.integer, np.floating)) for v in vals)
  fig = _new_figure(figsize=(7.0, 4.4), layout="constrained")
  ax = fig.add_subplot()
  width = 0.8 / len(order)
  for k, c in enumerate(order):
    sub = table[table.controller == c]
    sub = sub.set_index(sub[name].astype(str)).loc[[str(v) for v in vals]]
    color = _tier_color(c, order) if c != "baseline" else "#777777"
    if numeric:  # a response curve with its band
      x = np.asarray(vals, float)
      ax.plot(x, sub.area_mm2, "o-", color=color, label=c, lw=1.5, mec="#333333", mew=0.5)
      ax.fill_between(x, sub.area_lo_mm2, sub.area_hi_mm2, color=color, alpha=0.25, lw=0)
    else:  # categories (objects, controller variants): grouped bars with error bars
      x = np.arange(len(vals)) + (k - (len(order) - 1) / 2) * width
      err = np.clip([sub.area_mm2 - sub.area_lo_mm2, sub.area_hi_mm2 - sub.area_mm2], 0, None)
      ax.bar(x, sub.area_mm2, width, yerr=err, color=color, label=c, edgecolor="#333333",
             lw=0.5, error_kw=dict(lw=0.8, capsize=2))
  if base is not None and numeric:
    ax.axvline(float(base), color="black", ls="--", lw=0.8, label=f"{paper_label} ({base:.3g})")
  if not numeric:  # the base is named in its tick
    ax.set_xticks(range(len(vals)), [f"{v}\n({paper_label})" if v == base else str(v)
                                     for v in vals])
  elif log:
    ax.set_xscale("log")
    ax.set_xticks(np.asarray(vals, float), [f"{v:.3g}" for v in vals])
    ax.minorticks_off()
  ax.set_xlabel(xlabel or name)
  ax.set_ylabel("success area [mm²]")
  ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}"))
  ax.grid(color="#eeeeee")
  ax.legend(fontsize=8, frameon=False)
  ax.set_title(f"Success area against {name} "
               f"({'bands' if numeric else 'error bars'}: 95 % intervals)", fontsize=10)
  return fig


def heatmap_figure(table, x_name: str, y_name: str, title: str = "", lines=None,
                   log_lines: bool = False) -> Figure:
  """One controller's area over a grid of two parameters, each cell annotated with its area.

  ``lines``: optional [(label, xs, ys)] curves to draw over the map, in parameter units, placed
  between the cells by interpolation (of the values' logarithms with ``log_lines``).
  """
  xv, yv = _ordered(list(table[x_name])), _ordered(list(table[y_name]))
  grid = np.full((len(yv), len(xv)), np.nan)
  for _, r in table.iterrows():
    grid[yv.index(r[y_name]), xv.index(r[x_name])] = r.area_mm2
  fig = _new_figure(figsize=(1.2 * len(xv) + 2.5, 0.8 * len(yv) + 1.8), layout="constrained")
  ax = fig.add_subplot()
  im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
  for i in range(len(yv)):
    for j in range(len(xv)):
      if np.isfinite(grid[i, j]):
        ax.text(j, i, f"{grid[i, j]:,.0f}", ha="center", va="center", fontsize=7,
                color="white" if grid[i, j] < np.nanmean(grid) else "black")
  f = np.log if log_lines else np.asarray
  for label, lx, ly in (lines or []):
    # parameter units to cell coordinates, by interpolation along each axis
    cx = np.interp(f(lx), f(np.asarray(xv, float)), np.arange(len(xv)), left=np.nan,
                   right=np.nan)
    cy = np.interp(f(ly), f(np.asarray(yv, float)), np.arange(len(yv)), left=np.nan,
                   right=np.nan)
    ax.plot(cx, cy, color="white", lw=1.0, ls="--")
    ok = np.flatnonzero(np.isfinite(cx) & np.isfinite(cy))
    if ok.size:
      ax.annotate(label, (cx[ok[-1]], cy[ok[-1]]), color="white", fontsize=7, ha="right",
                  va="bottom")
  ax.set_xticks(range(len(xv)), [str(v) for v in xv])
  ax.set_yticks(range(len(yv)), [str(v) for v in yv])
  ax.set_xlabel(x_name)
  ax.set_ylabel(y_name)
  fig.colorbar(im, ax=ax, label="success area [mm²]")
  ax.set_title(f"{title}: success area over {x_name} and {y_name}", fontsize=10)
  return fig
