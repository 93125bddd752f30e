"""The shelf experiment over what the paper leaves open about the shelf: a study of clutter runs.

The paper's shelves were "cluttered" and gives no density, nor the camera's pose. A shelf-study
file is a clutter file (``sweeps/clutter.toml``) with a ``[vary]`` table over ``[shelf]`` and
``[camera]`` keys (``shelf.gap``, ``shelf.per_scene``, ``camera.offset``, ``camera.box_sd_px``,
...), combined by a design as in a sweep study (``config.vary``). ``run``
writes each variant's clutter file (the study's tables with the variant's values, whole: a file
that ``mjx-reflex clutter`` runs and ``--show`` redraws) to ``DIR/variants/ID/clutter.toml``,
runs it there (each resumes round by round on its own, so a study stopped half-way loses at
most one round), and gathers ``DIR/study.parquet``: one row per variant, object and controller
with the success rate and its 95 % Wilson interval, and the same over all objects
(``object = "all"``). ``overtakes`` says where the lead controller's rate is above another's.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from mjx_reflex.experiments import config
from mjx_reflex.experiments.config import ConfigError

STUDY_FILE = "study.json"


VARIED = ("shelf", "camera")  # the tables a shelf study's [vary] may name keys of


def _varied(name: str) -> str | None:
  table, _, key = name.partition(".")
  if table in VARIED and key:
    return None
  return "is not one a shelf study varies: name [shelf] and [camera] keys only, e.g. shelf.gap"


def variants(raw: dict, source: str) -> list[tuple[str, dict]]:
  """(id, {"table.key": value}) for each variant of the study file's ``[vary]`` table, every
  varied key's value given (the file's own where the variant leaves it)."""
  vary = config.vary.parse(raw.get("vary", {}), source, _varied, default_design="grid")
  names = vary.names
  own = {n: raw.get(n.split(".")[0], {}).get(n.split(".", 1)[1]) for n in names}
  out = []
  for vid, values in zip(config.variant_ids(config.combine(vary)), config.combine(vary)):
    full = {n: values.get(n, own[n]) for n in names}
    out.append((vid, {n: v for n, v in full.items() if v is not None}))
  return out


def variant_file(raw: dict, name: str, vid: str, values: dict) -> str:
  """The clutter file of one variant: the study's tables less [vary], its values set."""
  out = config.with_values(raw, values)
  out.setdefault("sweep", {})["name"] = f"{name}/{vid}"
  return config.to_toml(out)


def _read(path) -> tuple[dict, str, list[tuple[str, dict]]]:
  """The study file's tables, its name and its variants; raises ``ConfigError``."""
  raw, source = config.load(path, "shelf study")
  return raw, raw.get("sweep", {}).get("name", pathlib.Path(path).stem), variants(raw, source)


def _write_variants(raw: dict, name: str, vs, out: pathlib.Path) -> list[pathlib.Path]:
  """Each variant's clutter file under ``out/variants/ID/``, each loaded (so checked) before any
  runs. Raises ``ConfigError`` naming the variant, or where ``out`` holds another study."""
  from mjx_reflex.experiments.shelf import config as shelf_config
  files = []
  for vid, values in vs:
    text = variant_file(raw, name, vid, values)
    where = out / "variants" / vid
    where.mkdir(parents=True, exist_ok=True)
    f = where / "clutter.toml"
    if f.exists() and f.read_text() != text:
      raise ConfigError(f"{out} holds another shelf study ({f} differs); use another --out")
    f.write_text(text)
    try:
      shelf_config.load(f)
    except ConfigError as e:
      raise ConfigError(f"[vary] variant {vid} {values}: {e}") from None
    files.append(f)
  return files


@dataclasses.dataclass(frozen=True)
class ShelfStudy:
  """A shelf-study file, read and every variant's clutter file checked."""

  source: str
  raw: dict
  name: str
  variants: tuple  # (id, {"table.key": value}) each


def load(path) -> ShelfStudy:
  """Read the shelf study ``path`` and check every variant (each variant's clutter file is
  written to a temporary folder and loaded); raises ``ConfigError`` naming the variant."""
  import tempfile
  raw, name, vs = _read(path)
  with tempfile.TemporaryDirectory() as tmp:
    _write_variants(raw, name, vs, pathlib.Path(tmp))
  return ShelfStudy(source=str(path), raw=raw, name=name, variants=tuple(vs))


def check(path) -> list[tuple[str, dict]]:
  """Validate every variant of the shelf study ``path`` without running any; returns them."""
  return list(load(path).variants)


def run(study, out, engine: str | None = None, quiet: bool = False):
  """Run (or resume) every variant of the shelf study (a ``ShelfStudy``, or its file's path)
  into ``out``; returns the table."""
  import pandas as pd
  from mjx_reflex.experiments.shelf import rounds
  study = study if isinstance(study, ShelfStudy) else load(study)
  out = pathlib.Path(out)
  raw, name, vs = study.raw, study.name, list(study.variants)
  files = _write_variants(raw, name, vs, out)
  (out / STUDY_FILE).write_text(json.dumps({"file": study.source, "variants": dict(vs)},
                                           indent=1))
  rows = []
  for (vid, values), f in zip(vs, files):
    if not quiet:
      print(f"[{vid}] {values}", file=sys.stderr)
    summary = rounds.run(f, f.parent, engine=engine, quiet=True)
    rows += rows_of(vid, values, summary, pd.read_parquet(f.parent / rounds.RESULTS))
  table = pd.DataFrame(rows)
  table.to_parquet(out / "study.parquet", index=False)
  if not quiet:
    print(format_study(table))
  return table


def rows_of(vid: str, values: dict, summary: dict, df) -> list[dict]:
  """The study table's rows of one finished variant: per object and controller, and over all
  objects, the trials, successes, success rate and its Wilson interval."""
  from mjx_reflex.experiments.shelf.targets import rates
  out = []
  groups = [(("all", c), g) for c, g in df.groupby("controller")] + list(
      df.groupby(["object", "controller"]))
  for (obj, c), g in groups:
    r = rates(g)
    out.append({"variant": vid, **{k: str(v) if isinstance(v, list) else v
                                   for k, v in values.items()}, "object": obj,
                "controller": c, "trials": r["trials"], "successes": r["successes"],
                "rate": r["rate"], "rate_lo": r["rate_95"][0], "rate_hi": r["rate_95"][1],
                "cleared": summary["scenes"]["cleared_fraction_mean"]})
  return out


def overtakes(table, lead: str = "full", other: str = "baseline") -> list[dict]:
  """Where the lead controller's success rate is above the other's: each variant and object
  whose lead rate is higher, and whether their 95 % intervals part (the lead's low end above
  the other's high end)."""
  out = []
  for (vid, obj), g in table.groupby(["variant", "object"], sort=True):
    by = g.set_index("controller")
    if lead in by.index and other in by.index and by.rate[lead] > by.rate[other]:
      out.append({"variant": vid, "object": obj, lead: float(by.rate[lead]),
                  other: float(by.rate[other]),
                  "intervals_part": bool(by.rate_lo[lead] > by.rate_hi[other])})
  return out


def format_study(table) -> str:
  """A text table: per variant, its shelf values and each controller's rate over all objects."""
  keys = [c for c in table.columns if c.split(".")[0] in VARIED]
  lines = [f"{'variant':<7} " + " ".join(f"{k:>15}" for k in keys)
           + "  controller  success [95 %] (all objects)"]
  for vid, g in table[table.object == "all"].groupby("variant", sort=True):
    for i, (_, r) in enumerate(g.iterrows()):
      values = " ".join(f"{(str(r[k]) if i == 0 else ''):>15}" for k in keys)
      lines.append(f"{vid if i == 0 else '':<7} {values}  {r.controller:<10}  {r.rate:.2f} "
                   f"[{r.rate_lo:.2f}, {r.rate_hi:.2f}]")
  return "\n".join(lines)
