"""Parameter studies: a sweep file with a ``[vary]`` table, run as one sweep per variant.

``run_study`` expands the file into its variants (``config.variants``), runs each as an ordinary
sweep in ``DIR/variants/ID/`` (so each resumes on its own, and a study stopped half-way loses at
most one batch), and collects one row per variant and controller into ``DIR/study.parquet``: the
varied values, the counted and expected areas with their 95 % intervals, the gains over the
variant's own baseline, the success rate and the failure reasons. Its figures show how each area
moves: a tornado chart per controller for a one-at-a-time design, an area-against-value plot for
a single parameter, a heat map for a grid of two.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import sys

import numpy as np

from mjx_reflex.experiments.config import ConfigError, SweepConfig, Variant, base_value, variants
from mjx_reflex.experiments.grid.sweep import run_sweep
from mjx_reflex.report import areas

STUDY_FILE = "study.json"


def _cell(value):
  """A value as a table cell: numbers and strings as they are, lists as JSON text."""
  return json.dumps(value) if isinstance(value, (list, tuple)) else value


def rows_of(cfg: SweepConfig, variant: Variant, summary: dict) -> list[dict]:
  """The study table's rows of one finished variant (one per controller)."""
  values = {n: _cell(variant.values.get(n, base_value(cfg, n))) for n in cfg.vary.names}
  out = []
  for name, c in summary["controllers"].items():
    row = {"variant": variant.id, **values, "controller": name, "cells": c["cells"],
           "area_mm2": c["area_mm2"], "area_lo_mm2": c["area_ci_mm2"][0],
           "area_hi_mm2": c["area_ci_mm2"][1], "expected_area_mm2": c["expected_area_mm2"],
           "expected_lo_mm2": c["expected_area_ci_mm2"][0],
           "expected_hi_mm2": c["expected_area_ci_mm2"][1],
           "gain_pct": c.get("gain_pct", np.nan),
           "gain_lo_pct": c.get("gain_ci_pct", [np.nan] * 2)[0],
           "gain_hi_pct": c.get("gain_ci_pct", [np.nan] * 2)[1],
           "success_rate": c["success_rate"], "replicas": c["replicas"],
           "touches_border": c["touches_border"], "reasons": json.dumps(c["reasons"])}
    paper = areas.PAPER_AREAS.get(name)
    row["vs_paper_pct"] = 100.0 * (c["area_mm2"] / paper - 1.0) if paper else np.nan
    out.append(row)
  return out


def bind(out: pathlib.Path, cfg: SweepConfig, vs: list[Variant]) -> None:
  """Tie ``out`` to this study, or refuse a directory that holds another one."""
  stamp = out / STUDY_FILE
  # the study is its variants: their configs (resolved) and what each varies
  key = json.dumps([[v.id, v.values, v.config.digest()] for v in vs], sort_keys=True)
  meta = {"digest": hashlib.sha256(key.encode()).hexdigest()[:16], "design": cfg.vary.design,
          "variants": [{"id": v.id, "values": v.values} for v in vs], "config": cfg.raw}
  if stamp.exists():
    old = json.loads(stamp.read_text())
    if old.get("digest") != meta["digest"]:
      raise ConfigError(f"{out} holds a different study (digest {old.get('digest')} != "
                        f"{meta['digest']}); use another --out directory, or delete it")
    return
  out.mkdir(parents=True, exist_ok=True)
  stamp.write_text(json.dumps(meta, indent=1, sort_keys=True))


def _cap_threads(n: int) -> None:
  """A worker process's C engines use ``n`` threads (``CEngine``'s default)."""
  import os
  os.environ["MJX_REFLEX_C_THREADS"] = str(n)


def _run_variant(job) -> str:
  """One variant's sweep in a worker process (``run_in_processes``)."""
  config, where, engine, grids = job
  run_sweep(config, where, engine=engine, quiet=True, figures=grids, progress_bar=False)
  return str(where)


def run_in_processes(jobs: list[tuple[SweepConfig, pathlib.Path]], processes: int, engine=None,
                     grids: bool = False, quiet: bool = False) -> None:
  """Run the sweeps ``jobs`` ((config, out) pairs) in ``processes`` worker processes, each on
  the C engine with an equal share of the host's cores.

  A variant's rollouts do not depend on the thread count, so each comes out as it would alone;
  the caller's own pass over the variants then finds them finished (a sweep's resume checks
  every chunk it reuses). MJX runs one program at a time on its device, so it is refused.
  """
  import multiprocessing as mp
  import os
  from mjx_reflex.experiments.config import pick_engine
  from mjx_reflex.experiments.grid.sweep import finished
  if pick_engine(engine or "auto") != "c":
    raise ConfigError("--jobs runs a study's variants in processes on the C engine (add "
                      "--engine c); MJX runs one batch at a time on its device")
  todo = [(c, pathlib.Path(w)) for c, w in jobs if not finished(c, w)]
  if not todo:
    return
  threads = max(1, (os.cpu_count() or 1) // processes)
  if not quiet:
    print(f"{len(todo)} sweeps in {processes} processes, {threads} C threads each",
          file=sys.stderr)
  # spawn, not fork: JAX is not fork-safe once it has run; each worker, and only the workers,
  # caps its C engine's threads
  with mp.get_context("spawn").Pool(processes, initializer=_cap_threads,
                                    initargs=(threads,)) as pool:
    for i, where in enumerate(pool.imap_unordered(
        _run_variant, [(c, w, "c", grids) for c, w in todo]), 1):
      if not quiet:
        print(f"  [{i}/{len(todo)}] {where}", file=sys.stderr)


def run_study(cfg: SweepConfig, out, engine: str | None = None, quiet: bool = False,
              figures: bool = True, grids: bool = False, figures_dir=None, jobs: int = 1):
  """Run (or resume) every variant of the study ``cfg`` into ``out``; returns the study table.

  Args:
    grids: also draw each variant's success-grid and area figures in its own folder.
    figures_dir: also copy the study's figures here.
    jobs: run the variants in this many processes first (C engine; ``run_in_processes``).
  """
  import pandas as pd
  if cfg.vary is None:
    raise ConfigError(f"{cfg.name} has no [vary] table: run it with mjx-reflex sweep")
  out = pathlib.Path(out)
  vs = variants(cfg)
  bind(out, cfg, vs)
  if jobs > 1:
    run_in_processes([(v.config, out / "variants" / v.id) for v in vs], jobs, engine, grids,
                     quiet)
  engines: dict = {}
  rows = []
  for i, v in enumerate(vs, 1):
    where = ", ".join(f"{k} = {json.dumps(x)}" for k, x in v.values.items()) or "base"
    if not quiet:
      print(f"[{i}/{len(vs)}] variant {v.id}: {where}", file=sys.stderr)
    summary = run_sweep(v.config, out / "variants" / v.id, engine=engine, quiet=True,
                        figures=grids, engines=engines, progress_bar=not quiet)
    rows += rows_of(cfg, v, summary)
  table = pd.DataFrame(rows)
  table.to_parquet(out / "study.parquet", index=False)
  if not quiet:
    print(format_study(cfg, table))
  if figures:
    write_figures(cfg, table, out, copy_to=figures_dir)
  return table


def format_study(cfg: SweepConfig, table) -> str:
  """A text table of the study: per variant, each controller's cells and area with interval."""
  names = list(cfg.vary.names)
  base = {n: _cell(base_value(cfg, n)) for n in names}
  lines = []
  for vid, sub in table.groupby("variant", sort=False):
    first = sub.iloc[0]
    # the values this variant sets (a one-at-a-time variant differs from the base in one)
    head = ", ".join(f"{n}={first[n]}" for n in names
                     if cfg.vary.design != "one-at-a-time" or str(first[n]) != str(base[n]))
    head = head or "(the base)"
    cols = []
    for _, r in sub.iterrows():
      gain = "" if np.isnan(r.gain_pct) else f" {r.gain_pct:+.0f}%"
      cols.append(f"{r.controller} {r.cells:3d} [{r.area_lo_mm2 / cfg.pitch_mm ** 2:.0f}-"
                  f"{r.area_hi_mm2 / cfg.pitch_mm ** 2:.0f}]{gain}")
    lines.append(f"{vid:<5} {head:<40} " + "  ".join(cols))
  return "variant values                                   cells [95% interval] gain\n" + \
      "\n".join(lines)


def write_figures(cfg: SweepConfig, table, out, copy_to=None) -> list[pathlib.Path]:
  """The study's figures, PNG and PDF, in ``out`` (and copied to ``copy_to``)."""
  import shutil
  from mjx_reflex.report import plots
  figs = {}
  names = list(cfg.vary.names)
  if len(names) == 1 or cfg.vary.design == "together":
    figs["response"] = plots.response_figure(table, names[0], base=base_value(cfg, names[0]))
  elif cfg.vary.design == "grid" and len(names) == 2:
    for c in table.controller.unique():
      figs[f"heatmap_{c}"] = plots.heatmap_figure(table[table.controller == c], names[0],
                                                  names[1], title=c)
  else:
    for c in table.controller.unique():
      figs[f"tornado_{c}"] = plots.tornado_figure(
          table[table.controller == c], names, {n: base_value(cfg, n) for n in names}, title=c)
  written = []
  for stem, fig in figs.items():
    for ext in ("png", "pdf"):
      path = pathlib.Path(out) / f"{stem}.{ext}"
      fig.savefig(path, dpi=150)
      written.append(path)
  if copy_to is not None:
    dest = pathlib.Path(copy_to)
    dest.mkdir(parents=True, exist_ok=True)
    for path in list(written):
      shutil.copyfile(path, dest / path.name)
  return written


def read_study(out) -> tuple[dict, "object"]:
  """A finished study's ``study.json`` and its table."""
  import pandas as pd
  out = pathlib.Path(out)
  return json.loads((out / STUDY_FILE).read_text()), pd.read_parquet(out / "study.parquet")

