"""The docs' tables, written from the committed results (``report.results``).

Each entry of ``TABLES`` renders one Markdown table from ``results/*.json``; a page holds it
between ``<!-- results-table: NAME -->`` and ``<!-- /results-table -->``, and a test keeps the
two equal (``python scripts/results.py docs`` rewrites them).
"""

from __future__ import annotations

from mjx_reflex.report.areas import PAPER_AREAS
from mjx_reflex.report.results import load

CONTROLLERS = ("baseline", "partial", "full")
PITCH_MM = 12.5


def _result(name: str) -> dict:
  return load(name)["result"]


def _rows(header: list[str], rows: list[list[str]]) -> str:
  lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
  lines += ["| " + " | ".join(r) + " |" for r in rows]
  return "\n".join(lines) + "\n"


def _ci(lo, hi, fmt="{:,.0f}") -> str:
  return f"[{fmt.format(lo)}, {fmt.format(hi)}]"


def paper_grid(name: str = "paper_grid") -> str:
  """README's results table (and a paper sweep's of another model): each controller's cells,
  area and gain, beside the paper's."""
  r = _result(name)["controllers"]
  base = PAPER_AREAS["baseline"]
  rows = []
  for n in CONTROLLERS:
    c = r[n]
    gain = "" if n == "baseline" else (
        f"{c['gain_pct']:+.1f} % {_ci(*c['gain_ci_pct'], fmt='{:+.1f}')}")
    paper = PAPER_AREAS[n]
    ptext = (f"{paper:,.0f} ({paper / PITCH_MM ** 2:.0f} cells)" if n == "baseline" else
             f"{paper:,.0f} ({100 * (paper / base - 1):+.1f} %)")
    rows.append([n, str(c["cells"]), f"{c['area_mm2']:,.0f} {_ci(*c['area_ci_mm2'])}", gain,
                 ptext])
  return _rows(["controller", "cells", "area mm² [95 % interval]",
                "gain over baseline [95 %]", "paper"], rows)


def grid_shape() -> str:
  """The success sets' shape against the paper's two statements."""
  s = _result("paper_grid")["shape"]
  rows = [[n, f"{s[n]['near_width_cells']:.1f}", str(s[n]["ahead_cells"]),
           str(s[n]["far_cells"]), f"{s[n]['farthest_mm']:.0f}"] for n in CONTROLLERS]
  return _rows(["controller", "cells a row, dx = -25 to +12.5 mm", "cells ahead (dx > 0)",
                "cells over 50 mm from the nominal spot", "farthest cell, mm"], rows)


def _values(values: dict) -> str:
  return ", ".join(f"`{k.split('.')[-1]} = {v}`" for k, v in values.items())


def rows_ahead() -> str:
  """Step 6.2: each set's cells and the protocol's measure."""
  r = _result("rows_ahead")
  rows = []
  for s in r["sets"]:
    mark = "**chosen**" if s["id"] == r["chosen"] else ""
    rows.append([s["id"], _values(s["values"]),
                 " / ".join(str(s["cells"][n]) for n in CONTROLLERS),
                 f"{s['regrasped_successes_ahead']} of {s['rollouts_ahead']}",
                 str(s["full_cells_outside"]), mark])
  return _rows(["set", "readings", "cells", "full: successes after a re-grasp, rows ahead",
                "full cells elsewhere", ""], rows)


def calibration_sets(name: str, by_distance: bool = True, mark: str = "") -> str:
  """A calibration against the grid (the readings protocol's steps 2, 4 and 6.4): each set's
  readings, cells, gains and distance from the paper, nearest first or in the file's order; the
  chosen set (or, where none was accepted, the nearest) marked ``mark``."""
  r = _result(name)
  mark = mark or ("**chosen**" if r["accepted"] else "**nearest**")
  order = (lambda s: (s["error"], s["id"])) if by_distance else (lambda s: s["id"])
  rows = []
  for s in sorted(r["sets"], key=order):
    rows.append([s["id"], _values(s["values"]),
                 " / ".join(str(s["cells"][n]) for n in CONTROLLERS),
                 " / ".join(f"{s['gains_pct'][n]:+.0f} %" for n in ("partial", "full")),
                 f"{s['error']:.3f}", "yes" if s["accepted"] else "no",
                 mark if s["id"] == r["chosen"] else ""])
  return _rows(["set", "readings", "cells", "gains", "distance from the paper", "accepted", ""],
               rows)


def calibration_baseline() -> str:
  """The baseline-only calibration: each accepted set's values, the baseline's cells and the
  reflex controllers' predicted cells and gains, nearest the paper's baseline first."""
  r = _result("calibration")
  target = r["target_cells"]["baseline"]
  rows = []
  for s in sorted((s for s in r["sets"] if s["accepted"]),
                  key=lambda s: (abs(s["baseline_cells"] - target), s["id"])):
    p = s["predictions"]
    rows.append([s["id"], _values(s["values"]), str(s["baseline_cells"])]
                + [f"{p[n]['cells']} {p[n]['gain_pct']:+.0f} %" for n in ("partial", "full")]
                + ["**chosen**" if s["id"] == r["chosen"] else ""])
  return _rows(["set", "values", "baseline", "partial (predicted)", "full (predicted)", ""],
               rows)


def _rate(c: dict) -> str:
  return f"{c['rate']:.2f} {_ci(*c['rate_95'], fmt='{:.2f}')}"


def _test_set_objects():
  """(label, the object's result, its controllers') of each object of the shelf test set and of
  "all" (bold), in the result's order; the rows without a camera target are left out."""
  for obj, o in _result("clutter")["objects"].items():
    if "target_error_mm" in o:
      yield (f"**{obj}**" if obj == "all" else obj), o, o["controllers"]


def clutter_objects() -> str:
  """The test set per object and over all: each controller's success rate and the full
  controller's time per grasp."""
  rows = []
  for obj, o, c in _test_set_objects():
    e = o["target_error_mm"]
    rows.append([obj, str(c["full"]["trials"]),
                 *[_rate(c[n]) for n in ("full", "partial", "baseline") if n in c],
                 f"{c['full']['grasp_s']:.2f}" if c["full"]["grasp_s"] else "",
                 " / ".join(f"{round(e[k]) + 0:+d}" for k in ("mean_x", "mean_y", "mean_z")),
                 f"{o['box_on_object']:.2f}"])
  return _rows(["object", "trials", "full reflex [95 %]", "partial reflex", "baseline",
                "full: grasp s", "object beyond the target x / y, target above its centre z, mm",
                "box points on the object"],
               rows)


def _modes(failures: dict, top: int | None = None) -> str:
  """"label count (share)" of each failure label, the commonest first."""
  total = sum(failures.values())
  items = sorted(failures.items(), key=lambda kv: (-kv[1], kv[0]))[:top]
  return ", ".join(f"{k} {v} ({100 * v / total:.0f} %)" for k, v in items)


def clutter_failures() -> str:
  """The full controller's failures per object by what they did to their object, with each
  mode's share, and what they did to the neighbours."""
  rows = []
  for obj, _, c in _test_set_objects():
    f = c["full"]
    rows.append([obj, str(sum(f["failures"].values())),
                 _modes(f["failures"]), str(f["neighbours_knocked"]),
                 str(f["trials_moving_a_neighbour"])])
  return _rows(["object", "failures", "what the object did (share of the failures)",
                "neighbours knocked over", "trials that moved a neighbour"], rows)


def clutter_failures_others() -> str:
  """The partial controller's and the baseline's failures per object: their three commonest
  modes with their shares."""
  rows = []
  for obj, _, c in _test_set_objects():
    rows.append([obj,
                 *[f"{sum(c[n]['failures'].values())}: {_modes(c[n]['failures'], 3)}"
                   for n in ("partial", "baseline")]])
  return _rows(["object", "partial reflex: failures, the commonest modes",
                "baseline: failures, the commonest modes"], rows)


def clutter_shown() -> str:
  """One failed trial of the full controller per object and mode, to draw with --show."""
  shown = _result("clutter")["shown"]
  return _rows(["object / what it did", "SCENE:ROUND"], [[k, f"`{v}`"] for k, v in
                                                          shown.items()])


def shelf_camera() -> str:
  """The camera and detector study: over all objects, each variant's success rates and its
  targets' error along the approach."""
  r = _result("shelf_camera")
  by: dict = {}
  for row in r["rows"]:
    by.setdefault(row["variant"], {"values": row["values"]})[row["controller"]] = row
  out = []
  for vid, v in sorted(by.items()):
    t = r["targets"][vid]
    out.append([vid, _values(v["values"]), str(v["full"]["trials"]),
                *[_rate(v[n]) for n in ("full", "partial", "baseline") if n in v],
                f"{t['mean_x']:+.0f} ({t['sd_x']:.0f})", f"{t['box_on_object']:.2f}"])
  return _rows(["variant", "camera", "trials", "full reflex [95 %]", "partial reflex",
                "baseline", "object beyond the target, mm (sd)", "points on the object"], out)


def objects() -> str:
  """The five objects on the paper grid: each controller's cells [95 %] and gain."""
  rows = []
  for v in _result("objects")["variants"]:
    c = v["controllers"]
    cell = lambda n: (f"{c[n]['cells']} {_ci(*c[n]['cells_95'], fmt='{}')}"
                      + (f" {c[n]['gain_pct']:+.0f} %" if "gain_pct" in c[n] else ""))
    rows.append([v["values"]["sweep.object"], *[cell(n) for n in CONTROLLERS]])
  return _rows(["object", "baseline", "partial", "full"], rows)


def targets() -> str:
  """Grasps aimed at the camera's target, each object alone: the target's error and each
  controller's success rate."""
  rows = []
  for obj, o in _result("targets").items():
    e, c = o["target_error_mm"], o["controllers"]
    rows.append([obj, f"{e['mean_x']:+.0f} / {e['mean_y']:+.0f}",
                 *[_rate(c[n]) for n in CONTROLLERS if n in c]])
  return _rows(["object", "object beyond the target x / y, mm", "baseline [95 %]", "partial",
                "full"], rows)


def shelf_density() -> str:
  """The shelf at several densities: over all objects, each variant's success rates."""
  by: dict = {}
  for row in _result("shelf_density")["rows"]:
    by.setdefault(row["variant"], {"values": row["values"]})[row["controller"]] = row
  out = []
  for vid, v in sorted(by.items()):
    out.append([f"{1000 * v['values']['shelf.gap']:.0f} mm", str(v["values"]["shelf.per_scene"]),
                str(v["full"]["trials"]),
                *[_rate(v[n]) for n in ("full", "partial", "baseline") if n in v]])
  return _rows(["footprint gap", "objects a shelf", "trials", "full reflex [95 %]",
                "partial reflex", "baseline"], out)


def _study_cells(c: dict, base: dict | None) -> str:
  """"cells [lo, hi] +gain %" of one controller of a study variant; only the cells where they
  equal the base's."""
  if base is not None and c == base:
    return str(c["cells"])
  out = f"{c['cells']} {_ci(*c['cells_95'], fmt='{}')}"
  return out + (f" {c['gain_pct']:+.0f} %" if "gain_pct" in c else "")


def study_readings() -> str:
  """Step 1 of the readings protocol: each reading alone, cells [95 %] and gains."""
  variants = _result("readings")["variants"]
  base = variants[0]["controllers"]
  rows = []
  for v in variants:
    label = ", ".join(f"`{k.split('.', 1)[1] if k.startswith('controller.') else k} = "
                      f"{json_value(x)}`" for k, x in v["values"].items()) or "today's (the base)"
    c = v["controllers"]
    rows.append([label, str(c["baseline"]["cells"]),
                 *[_study_cells(c[n], None if v is variants[0] else base[n])
                   for n in ("partial", "full")]])
  return _rows(["reading", "baseline", "partial", "full"], rows)


def json_value(x) -> str:
  return f'"{x}"' if isinstance(x, str) else str(x)


def study_sensitivity() -> str:
  """The sensitivity study: each number's values and the change in counted cells each gave,
  against the study's base."""
  variants = _result("sensitivity")["variants"]
  base = variants[0]["cells"]
  by: dict = {}
  for v in variants[1:]:
    (key, value), = v["values"].items()
    by.setdefault(key, []).append((value, {n: v["cells"][n] - base[n] for n in CONTROLLERS}))
  rows = []
  for key, vals in by.items():
    rows.append([f"`{key}`", " / ".join(json_value(x) for x, _ in vals),
                 *[" / ".join(f"{d[n]:+d}" for _, d in vals) for n in CONTROLLERS]])
  return _rows(["number", "values", "baseline", "partial", "full"], rows)


BANDWIDTH_AXES = {"control_rate": ("control rate", "{:.0f} Hz", "{:.0f}"),
                  "sensor_rate": ("sensor rate", "{:.0f} Hz", "{:.0f}"),
                  "latency": ("sensor latency", "{:.0f} ms", "{:.0f}"),
                  "noise": ("noise (distance / force)", "none", "{:.0f} mm")}


def bandwidth_axis(axis: str) -> str:
  """One axis of the bandwidth study: baseline / partial / full cells at each value, the paper's
  point first."""
  r = _result("bandwidth")
  label, first, rest = BANDWIDTH_AXES[axis]
  values = r["findings"][axis]["values"]
  head = [label] + [first.format(values[0])] + [rest.format(v) for v in values[1:]]
  if axis == "noise":  # each level is a distance and a force
    head[2:] = [f"{v['values']['sensors.noise_d'] * 1000:g} mm / "
                f"{v['values']['sensors.noise_f']:g} N" for v in r["axes"][axis][1:]]
  cells = ["cells"] + [" / ".join(str(v["cells"][n]) for n in CONTROLLERS)
                       for v in r["axes"][axis]]
  return _rows(head, [cells])


def bandwidth_speed_rate() -> str:
  """The full controller's cells, approach speed by control rate."""
  cells = _result("bandwidth")["findings"]["speed_rate"]["cells"]
  rates = sorted({c["rate_hz"] for c in cells}, reverse=True)
  speeds = sorted({c["speed_m_s"] for c in cells})
  at = {(c["speed_m_s"], c["rate_hz"]): c["cells"] for c in cells}
  rows = [[f"{v:g} m/s" + (" (the paper's)" if v == 0.4 else ""),
           *[str(at[(v, hz)]) for hz in rates]] for v in speeds]
  return _rows(["approach speed", *[f"{hz:.0f} Hz" for hz in rates]], rows)


VARIATION_LABELS = {"isa_avx2": "XLA's CPU code held to AVX2 (`--xla_cpu_max_isa=AVX2`)",
                    "isa_sse42": "held to SSE4.2", "jax0101": "JAX and jaxlib 0.10.1",
                    "mj410": "MuJoCo 4.1.0"}


def _variation(name: str) -> str:
  g = _result("goldens")[name]
  cells = lambda c: " / ".join(str(c[n]) for n in CONTROLLERS)
  rows = [["native", cells(g["cells"]), "", "", ""]]
  for label, v in g.get("variation", {}).items():
    rows.append([VARIATION_LABELS.get(label, label), cells(v["cells"]), str(v["rollouts_differing"]),
                 str(v["reasons"]), str(v["regrasped_successes"])])
  return _rows(["run", "cells", "rollouts changed", "reasons", "re-grasp successes"], rows)


TABLES = {"paper-grid": paper_grid, "grid-shape": grid_shape, "rows-ahead": rows_ahead,
          "paper-grid-step5": lambda: paper_grid("paper_grid_step5"),
          "paper-grid-2ms": lambda: paper_grid("paper_grid_2ms"),
          "empty-close": lambda: calibration_sets("empty_close", mark="**chosen**"),
          "calibration-grid": lambda: calibration_sets("calibration_grid", by_distance=False),
          "calibration-grid-numbers": lambda: calibration_sets("calibration_grid_numbers"),
          "calibration-baseline": calibration_baseline, "clutter-objects": clutter_objects,
          "clutter-failures": clutter_failures, "clutter-failures-others": clutter_failures_others,
          "clutter-shown": clutter_shown,
          "shelf-camera": shelf_camera,
          "variation-ci-paper-grid": lambda: _variation("ci_paper_grid"),
          "variation-ci-coarse-grid": lambda: _variation("ci_coarse_grid"),
          "variation-paper-grid": lambda: _variation("paper_grid"),
          "objects": objects, "targets": targets, "shelf-density": shelf_density,
          "study-readings": study_readings, "study-sensitivity": study_sensitivity,
          **{f"bandwidth-{a.replace('_', '-')}": (lambda a=a: bandwidth_axis(a))
             for a in BANDWIDTH_AXES},
          "bandwidth-speed-rate": bandwidth_speed_rate}
