"""The committed results: a small summary of every experiment the docs quote, with its provenance.

A run's own folder (``runs/``) holds every rollout and is not committed. What the docs quote is
gathered from it into ``results/NAME.json``, a file small enough to commit:

    {"name": ..., "what": ..., "command": ..., "provenance": {...}, "result": {...}}

``provenance`` says where and how the numbers were made: the machine (its CPU and cores), the
package, MuJoCo and JAX versions, the commit, the engine and the run's wall time where the run
recorded them. The docs quote a result in two ways, both checked by a test and rewritten by
``python scripts/results.py docs``:

* a generated table: ``<!-- results-table: NAME -->`` ... ``<!-- /results-table -->``, whose text
  is ``report.doc_tables.TABLES[NAME]()``;
* a number in a sentence: ``<!-- q: RESULT PATH FORMAT -->TEXT<!-- /q -->``, where TEXT must be
  the value at the dotted PATH of ``results/RESULT.json``'s ``result``, formatted by FORMAT (a
  Python format spec, or ``pct`` for a fraction as a whole percentage).
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"
PAGES = ("README.md", "BENCHMARKS.md", "docs/*.md")
TABLE = re.compile(r"(<!-- results-table: (?P<name>[\w-]+) -->\n)(?P<body>.*?)"
                   r"(<!-- /results-table -->)", re.S)
QUOTE = re.compile(r"<!-- q: (?P<result>[\w-]+) (?P<path>[\w.\-]+) (?P<fmt>\S+) -->"
                   r"(?P<text>.*?)<!-- /q -->", re.S)


def machine() -> str:
  """This host in words: its CPU model, how many cores this process may use, its memory."""
  name = ""
  try:
    with open("/proc/cpuinfo") as f:
      name = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")),
                  "")
  except OSError:
    pass
  mem = ""
  try:
    with open("/proc/meminfo") as f:
      kb = int(next(line.split()[1] for line in f if line.startswith("MemTotal")))
    mem = f", {kb / 2 ** 20:.0f} GiB"
  except (OSError, StopIteration, ValueError):
    pass
  cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
  return f"{cores} cores of {name or 'an unknown CPU'}{mem}"


def provenance(run: dict | None = None, where: str | None = None,
               run_commit: str | None = None) -> dict:
  """Where a result comes from: the machine the run was made on (``where``, in words; by
  default this one), the library versions the run recorded (else this process's), the commit it
  was gathered at, and what the run itself recorded (``run``: a sweep summary's or a clutter
  run's provenance; ``run_commit`` names the run's commit where its own record cannot, as for a
  copy of the tree without this project's history)."""
  from mjx_reflex.report.summary import commit
  import jax
  import mujoco
  run = dict(run or {})
  out = {"machine": where or machine(), "date": datetime.date.today().isoformat(),
         "commit": commit(), "mujoco": run.get("mujoco", mujoco.__version__),
         "jax": run.get("jax", jax.__version__)}
  if run_commit:
    run["git_commit"] = run_commit
  for key in ("engine", "wall_s", "resumed", "processes", "batch_size", "host_cpus",
              "git_commit"):
    if key in run:
      out["run_" + key] = run[key]
  return out


def write(name: str, what: str, command: str, result: dict, run: dict | None = None,
          folder: pathlib.Path = RESULTS, where: str | None = None,
          run_commit: str | None = None) -> pathlib.Path:
  """Write ``results/NAME.json``; returns its path (``where``, ``run_commit``: ``provenance``)."""
  folder.mkdir(parents=True, exist_ok=True)
  path = folder / f"{name}.json"
  doc = {"name": name, "what": what, "command": command,
         "provenance": provenance(run, where, run_commit), "result": result}
  path.write_text(json.dumps(doc, indent=1, sort_keys=False, default=_plain) + "\n")
  return path


def _plain(value):
  """numpy scalars and arrays as JSON numbers and lists."""
  import numpy as np
  if isinstance(value, np.generic):
    return value.item()
  if isinstance(value, np.ndarray):
    return value.tolist()
  raise TypeError(f"{type(value).__name__} is not JSON")


def load(name: str, folder: pathlib.Path = RESULTS) -> dict:
  """The committed result ``name`` (its whole file); a clear error where it is missing."""
  path = folder / f"{name}.json"
  if not path.is_file():
    raise FileNotFoundError(f"results/{name}.json is missing: make it with python "
                            f"scripts/results.py collect {name} RUN")
  return json.loads(path.read_text())


def lookup(name: str, path: str, folder: pathlib.Path = RESULTS):
  """The value at the dotted ``path`` of result ``name``'s ``result`` (list items by index), or
  of its ``provenance`` where the path starts with it."""
  doc = load(name, folder)
  value = doc if path.split(".")[0] == "provenance" else doc["result"]
  for part in path.split("."):
    value = value[int(part)] if isinstance(value, list) else value[part]
  return value


def formatted(value, fmt: str) -> str:
  """A quoted number as the docs write it: ``pct``, a fraction as a whole percentage; ``len``,
  how many items a list or table holds; ``min``,
  seconds as minutes and seconds; ``mmN``
  and ``cmN``, metres as millimetres or centimetres to N decimals; else a Python format spec
  (``,`` thousands separators included)."""
  if fmt == "pct":
    return f"{100 * value:.0f} %"
  if fmt == "len":  # how many a list or table holds
    return f"{len(value):,}"
  if fmt == "min":  # seconds as minutes and seconds
    minutes, seconds = divmod(round(value), 60)
    return f"{minutes} min {seconds} s" if minutes else f"{seconds} s"
  for unit, scale in (("mm", 1000), ("cm", 100)):
    if fmt.startswith(unit) and fmt[len(unit):].isdigit():
      return f"{scale * value:.{int(fmt[len(unit):])}f}"
  return format(value, fmt)


def pages() -> list[pathlib.Path]:
  return sorted(p for pattern in PAGES for p in ROOT.glob(pattern) if p.is_file())


def render(text: str, tables: dict, folder: pathlib.Path = RESULTS) -> str:
  """``text`` with every results table regenerated and every quote reformatted."""
  def table(m):
    try:
      return m.group(1) + tables[m.group("name")]() + m.group(4)
    except (FileNotFoundError, KeyError):
      return m.group(0)  # left as it is: problems() names it

  text = TABLE.sub(table, text)

  def quote(m):
    try:
      value = lookup(m.group("result"), m.group("path"), folder)
    except (FileNotFoundError, KeyError, IndexError, ValueError, TypeError):
      return m.group(0)  # left as it is: problems() names it
    head = m.group(0)[:m.group(0).index("-->") + 3]
    return head + formatted(value, m.group("fmt")) + "<!-- /q -->"

  return QUOTE.sub(quote, text)


def _table(fn) -> str | None:
  try:
    return fn()
  except (FileNotFoundError, KeyError):
    return None


def problems(path: pathlib.Path, tables: dict, folder: pathlib.Path = RESULTS) -> list[str]:
  """Every table or quote of the page ``path`` that differs from the committed results."""
  text = path.read_text()
  where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
  out = []
  for m in TABLE.finditer(text):
    name = m.group("name")
    if name not in tables:
      out.append(f"{where}: no results table named {name!r}")
    elif (body := _table(tables[name])) is None:
      out.append(f"{where}: the table {name!r} cannot be made from results/")
    elif m.group("body") != body:
      out.append(f"{where}: the table {name!r} differs from results/ (python scripts/results.py "
                 "docs rewrites it)")
  for m in QUOTE.finditer(text):
    try:
      want = formatted(lookup(m.group("result"), m.group("path"), folder), m.group("fmt"))
    except (FileNotFoundError, KeyError, IndexError, ValueError, TypeError) as e:
      out.append(f"{where}: the quote of {m.group('result')} {m.group('path')} cannot be read "
                 f"({type(e).__name__}: {e})")
      continue
    if m.group("text") != want:
      out.append(f"{where}: {m.group('text')!r} quotes {m.group('result')} {m.group('path')}, "
                 f"which is {want!r}")
  return out
