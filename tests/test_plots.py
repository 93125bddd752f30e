"""Tests for mjx_reflex.report.plots: the figures of a tiny fake sweep and of a synthetic rollout."""

import numpy as np
import pandas as pd
import pytest

from mjx_reflex.engines import episode as ep
from mjx_reflex.experiments import config
from mjx_reflex.report import areas, plots
from mjx_reflex.report import summary as sm
from mjx_reflex.sim.scene import build_scene

TOML_TEXT = """
[sweep]
object = "cup"
controllers = ["baseline", "partial", "full"]
seeds = [0, 1]
[grid]
pitch_mm = 12.5
x_mm = [-25, 25]
y_mm = [-25, 25]
"""


@pytest.fixture(scope="module")
def scene():
  return build_scene("cup")


@pytest.fixture(scope="module")
def fake_sweep():
  cfg = config.parse_config(TOML_TEXT)
  rows = []
  for name in cfg.controllers:
    for dx in cfg.xs_mm:
      for dy in cfg.ys_mm:
        r = max(abs(dx), abs(dy))
        # nested: baseline the centre cell and its 4 neighbours, partial the 3x3 block, full
        # the 3x3 block plus the forward row
        ok = {"baseline": abs(dx) + abs(dy) <= 12.5, "partial": r <= 12.5,
                    "full": r <= 12.5 or (dx == 25.0 and abs(dy) <= 12.5)}[name]
        for seed in cfg.seeds:
          rows.append({"controller": name, "dx_mm": dx, "dy_mm": dy, "seed": seed,
                                    "success": ok, "reason": "success" if ok else "missed",
                                    "regrasps": int(name == "full" and not ok)})
  df = pd.DataFrame(rows)
  return cfg, df, sm.summarize(cfg, df)


def test_fake_sweep_is_nested(fake_sweep):
  cfg, df, summary = fake_sweep
  cells = {n: areas.success_cells(*kn) for n, kn in areas.counts(df, cfg.controllers, cfg.xs_mm, cfg.ys_mm).items()}
  assert (cells["baseline"] <= cells["partial"]).all()
  assert (cells["partial"] <= cells["full"]).all()
  assert [summary["controllers"][n]["cells"] for n in cfg.controllers] == [5, 9, 12]


def test_sweep_figures_writes_files(fake_sweep, scene, tmp_path):
  cfg, df, summary = fake_sweep
  out, copy = tmp_path / "out", tmp_path / "figs" / "nested"
  paths = plots.sweep_figures(cfg, df, summary, out, copy_to=copy, scene=scene)
  names = {"success_grid.png", "success_grid.pdf", "area_bars.png", "area_bars.pdf"}
  for d in (out, copy):
    for n in names:
      assert (d / n).is_file() and (d / n).stat().st_size > 1000, d / n
  assert {str(p) for p in paths} == {str(d / n) for d in (out, copy) for n in names}


def test_success_grid_panels_and_titles(fake_sweep, scene):
  cfg, df, summary = fake_sweep
  counts = areas.counts(df, cfg.controllers, cfg.xs_mm, cfg.ys_mm)
  fig = plots.success_grid_figure(cfg, counts, summary, plots.finger_bases_mm(scene))
  axes = fig.get_axes()
  assert len(axes) == len(cfg.controllers)
  for ax, name in zip(axes, cfg.controllers):
    area = summary["controllers"][name]["area_mm2"]
    title = ax.get_title()
    assert title.startswith(f"{name}: {area:,.0f} mm²"), title
    assert f"({summary['controllers'][name]['cells']} cells)" in title
  assert "dy" in axes[0].get_xlabel() and "dx" in axes[0].get_ylabel()
  fig.canvas.draw()


def test_success_grid_one_controller_and_bases_in_view(scene):
  cfg = config.parse_config(TOML_TEXT.replace('["baseline", "partial", "full"]', '["partial"]')
                                                    .replace("[-25, 25]", "[-100, 100]"))
  shape = (len(cfg.xs_mm), len(cfg.ys_mm))
  k, n = np.zeros(shape, int), np.full(shape, 2)
  k[8, 8] = 2
  k[8, 9] = 1  # half of its replicas: it counts
  k[8, 10] = 0
  counts = {"partial": (k, n)}
  summary = {"controllers": {"partial": {"cells": 2, "area_mm2": 312.5}}, "object": "cup",
             "replicas": 2}
  bases = plots.finger_bases_mm(scene)
  assert bases[0, 1] > 0 > bases[1, 1] and (bases[:, 0] < 0).all()
  fig = plots.success_grid_figure(cfg, counts, summary, bases)
  (ax,) = fig.get_axes()
  lo, hi = ax.get_ylim()
  assert lo < bases[:, 0].min()  # the axes were widened to hold the finger bases
  fig.canvas.draw()


def test_area_bar_figure(fake_sweep):
  _, _, summary = fake_sweep
  fig = plots.area_bar_figure(summary)
  texts = [t.get_text() for t in fig.get_axes()[0].texts]
  assert any("+80.0%" in t for t in texts)  # partial: 9 cells over the baseline's 5
  assert any(f"{areas.PAPER_AREAS['full']:,.0f}" in t for t in texts)
  fig.canvas.draw()


def _synthetic_frames(T=120):
  t = np.linspace(0.0, 3.0, T)
  phase = np.zeros(T, np.int32)
  phase[40:], phase[55:], phase[70:], phase[95:] = 1, 2, 4, 5
  s = np.clip(t / 1.0, 0, 1)[:, None]
  tips = np.zeros((T, 2, 3))
  tips[:, :, 0] = (-0.2 + 0.2 * s)
  tips[:, 0, 1] = 0.06 - 0.025 * (phase >= 1)
  tips[:, 1, 1] = -0.06 + 0.025 * (phase >= 1)
  tips[:, :, 2] = 0.06
  obj = np.tile([0.0, 0.0, 0.055], (T, 1))
  carry = t > 2.2
  obj[carry, 1] = -0.15 * (t[carry] - 2.2) / 0.8
  tips[carry, :, 1] += obj[carry, 1][:, None]
  contact = np.stack([phase >= 1, phase >= 1], axis=1)
  force = np.zeros((T, 2, 3))
  force[:, :, 2] = np.where(contact, 1.5, 0.0)
  d = np.full((T, 7), 0.255)
  d[:, 3] = np.clip(0.0325 + 0.2 * (1 - s[:, 0]), 0, 0.255)
  return ep.LogFrame(t=t, phase=phase, tips=tips, obj=obj, tilt=np.zeros(T),
                                                  wrist=tips.mean(axis=1) - [0.118, 0, 0], contact=contact, force=force,
                                                  d=d, regrasps=np.zeros(T, np.int32),
                                                  qpos=np.zeros((T, 18)),
                                                  contact_pos=np.zeros((T, 2, 3)),
                                                  contact_force=np.zeros((T, 2, 3)))


def test_rollout_figure(scene, tmp_path):
  fig = plots.rollout_figure(_synthetic_frames(), scene, title="synthetic rollout")
  assert fig.get_suptitle() == "synthetic rollout"
  assert len(fig.get_axes()) == 3  # top-down, time series and its twin
  texts = " ".join(t.get_text() for ax in fig.get_axes() for t in ax.texts)
  for name in ("approach", "grasp", "evaluate", "lift", "transport"):
    assert name in texts
  path = tmp_path / "rollout.png"
  fig.savefig(path, dpi=80)
  assert path.stat().st_size > 1000


def test_rollout_figure_refuses_a_batch(scene):
  f = _synthetic_frames()
  batch = ep.LogFrame(*(np.stack([np.asarray(x)] * 2) for x in f))
  with pytest.raises(ValueError, match="one rollout"):
    plots.rollout_figure(batch, scene)
