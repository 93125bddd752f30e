"""What a finished sweep reports: ``summary.json``, the end-of-run table, and where it came from.

The summary holds, per controller, the counted and expected success areas with their 95 %
intervals and the gains over the baseline (``areas.area_stats``), which grid edges the success set
reaches, the failure reasons and the re-grasp count; and the provenance of the run (package and
commit, JAX and MuJoCo versions, engine, device, wall time, and the settings that change a GPU
program's last bits).
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
import sys

from mjx_reflex.report import areas


def summarize(cfg, df) -> dict:
  """The summary.json dict (without provenance) of sweep ``cfg``'s results ``df``."""
  counts = areas.counts(df, cfg.controllers, cfg.xs_mm, cfg.ys_mm)
  base = counts.get("baseline")
  ctrl = {}
  for name, (k, n) in counts.items():
    stats = areas.area_stats(k, n, cfg.pitch_mm, base=base if name != "baseline" else None)
    sides = areas.border_sides(areas.success_cells(k, n))
    sub = df[df.controller == name]
    ctrl[name] = {
        # reaching an edge the experiment declares as its bound is no truncation
        **stats, "touches_border": bool(set(sides) - set(cfg.bounded)), "border_sides": sides,
        "success_rate": float(sub.success.mean()),
        "reasons": {str(r): int(v) for r, v in sub.reason.value_counts().items()},
        "mean_regrasps": float(sub.regrasps.mean()),
    }
  return {"grid": {"pitch_mm": cfg.pitch_mm, "x_mm": list(cfg.x_mm), "y_mm": list(cfg.y_mm),
                   "bounded": list(cfg.bounded)},
          "object": cfg.object.name, "replicas": cfg.replicas, "seeds": list(cfg.seeds),
          "controllers": ctrl}


def warn_border(summary: dict, stream=None) -> None:
  """A loud warning when a success set reaches the grid's edge: its area is truncated."""
  stream = stream or sys.stderr
  bounded = set(summary.get("grid", {}).get("bounded", []))
  touching = {n: [s for s in c.get("border_sides", []) if s not in bounded]
              for n, c in summary["controllers"].items() if c["touches_border"]}
  if touching:
    line = "!" * 78
    where = "; ".join(f"{n} at {', '.join(s)}" for n, s in touching.items())
    print(f"\n{line}\nWARNING: success sets touch the grid border ({where}): their areas are "
          f"truncated.\nWiden x_mm / y_mm in the sweep file so that every success set has failing "
          f"cells around it\n"
          f'(dx_min is the palm side: see docs/calibration.md, "The palm-side border").\n{line}',
          file=stream)


def _ci(c: dict, key: str, fmt: str = ".0f") -> str:
  lo, hi = c.get(key, [None, None])
  return "" if lo is None else f"[{lo:{fmt}}, {hi:{fmt}}]"


def format_table(summary: dict) -> str:
  """The end-of-sweep table: cells, areas with 95 % intervals, gains, the paper's numbers."""
  ctrl = summary["controllers"]
  pbase = areas.PAPER_AREAS["baseline"]
  reps = summary.get("replicas", 1)
  rows = [f"{'controller':<10} {'cells':>5} {'area mm2':>9} {'95% interval':>16} "
          f"{'expected':>9} {'gain':>8} {'95% interval':>17} {'paper mm2':>9} {'paper gain':>10}"]
  for name, c in ctrl.items():
    gain = f"{c['gain_pct']:+.1f}%" if "gain_pct" in c else ""
    gci = _ci(c, "gain_ci_pct", "+.1f") if "gain_ci_pct" in c else ""
    paper = areas.PAPER_AREAS.get(name)
    pgain = f"{100 * (paper / pbase - 1):+.1f}%" if paper and name != "baseline" else ""
    rows.append(f"{name:<10} {c['cells']:>5} {c['area_mm2']:>9.0f} {_ci(c, 'area_ci_mm2'):>16} "
                f"{c['expected_area_mm2']:>9.0f} {gain:>8} {gci:>17} "
                f"{paper if paper else '':>9} {pgain:>10}")
  rows.append(f"({reps} replica(s) per cell; a cell counts when at least half succeed; "
              "intervals: bootstrap over replicas)")
  return "\n".join(rows)


def write_results(df, out: pathlib.Path) -> pathlib.Path:
  try:
    import pyarrow  # noqa: F401
    path = out / "results.parquet"
    df.to_parquet(path, index=False)
  except ImportError:
    path = out / "results.csv"
    df.to_csv(path, index=False)
  return path


def read_results(run_dir: pathlib.Path):
  """A finished run's results table (the file its summary names)."""
  import pandas as pd
  run_dir = pathlib.Path(run_dir)
  summary = json.loads((run_dir / "summary.json").read_text())
  path = run_dir / summary["results"]
  return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)


def gpu_determinism() -> bool | None:
  """Whether this run's GPU kernels are deterministic; None off a GPU, where the question is moot.

  With atomics, the same GPU program can give different answers from run to run.
  """
  import jax
  import mjx_reflex
  return mjx_reflex.gpu_deterministic_ops() if jax.devices()[0].platform == "gpu" else None


def nondeterminism_hint() -> str:
  if gpu_determinism() is not False:
    return ""
  return (" This GPU run has fast (nondeterministic) kernels, and the rollouts stayed non-finite "
          "when run again; mjx-reflex --deterministic (MJX_REFLEX_GPU_KERNELS=deterministic) "
          "repeats a run bit for bit, to study it.")


PROJECT = "mjx-reflex"  # the name in pyproject.toml of the checkout whose commit is recorded


def _git(cwd: pathlib.Path, *args: str) -> str | None:
  """What ``git args`` prints in ``cwd``, stripped; None if it fails or there is no git."""
  try:
    proc = subprocess.run(["git", *args], capture_output=True, text=True, cwd=cwd, timeout=10)
  except (OSError, subprocess.SubprocessError):
    return None
  return proc.stdout.strip() if proc.returncode == 0 else None


def _is_project_checkout(top: pathlib.Path, package: pathlib.Path) -> bool:
  """Whether ``top``, a repository's top level, is a checkout of this project holding
  ``package``: its pyproject.toml names the project, and the package is its mjx_reflex/, tracked."""
  import tomllib
  try:
    name = tomllib.loads((top / "pyproject.toml").read_text())["project"]["name"]
  except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError):
    return False
  return (name == PROJECT and package == (top / "mjx_reflex").resolve()
          and bool(_git(top, "ls-files", "--", "mjx_reflex/__init__.py")))


def commit() -> str:
  """The commit of the checkout of this project that the package was imported from, or
  "unknown" (an installed copy, or a copy inside another repository, names no commit of ours)."""
  # a copy of the tree names its commit in the environment, and that wins over a .git it carries
  if given := os.environ.get("MJX_REFLEX_COMMIT"):
    return given
  # git looks upward from where the package is, not from the working directory, and only a
  # repository that is this project counts: a copy inside another checkout would name its commit
  package = pathlib.Path(__file__).resolve().parents[1]
  top = _git(package, "rev-parse", "--show-toplevel")
  if top is None or not _is_project_checkout(pathlib.Path(top).resolve(), package):
    return "unknown"
  head = _git(package, "rev-parse", "HEAD")
  ok = head is not None and len(head) in (40, 64) and all(c in "0123456789abcdef" for c in head)
  return head if ok else "unknown"


def cpu() -> dict:
  """This host's CPU as the XLA CPU compiler sees it: vendor, family and model (which pick the
  compiler's tuning) and the vector instruction sets it may use (which change the last bits)."""
  info = {}
  try:
    with open("/proc/cpuinfo") as f:
      for line in f:
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
  except OSError:
    return {"machine": platform.machine()}
  flags = set(info.get("flags", "").split())
  isa = sorted(flags & {"sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl",
                        "avx512dq", "avx512_bf16", "avx512_fp16", "amx_tile"})
  return {"vendor": info.get("vendor_id", ""), "family": info.get("cpu family", ""),
          "model": info.get("model", ""), "isa": isa}


def fingerprint(engine: str) -> dict:
  """What decides a run's last bits on ``engine``, beside the code itself."""
  import jax
  import jaxlib
  import mujoco
  fp = {"engine": engine, "mujoco": mujoco.__version__, "jax": jax.__version__,
        "jaxlib": jaxlib.__version__, "xla_flags": os.environ.get("XLA_FLAGS", "")}
  dev = jax.devices()[0]
  if engine == "c" or dev.platform == "cpu":
    fp["cpu"] = cpu()  # the C engine's controller code runs on the host CPU
  if engine == "mjx":
    fp["device"] = f"{dev.platform}:{getattr(dev, 'device_kind', '')}"
  return fp


def provenance(engine: str, wall: float, resumed: bool) -> dict:
  import jax
  import mujoco
  from importlib import metadata
  import mjx_reflex
  try:
    version = metadata.version("mjx-reflex")
  except metadata.PackageNotFoundError:
    version = mjx_reflex.__version__
  dev = jax.devices()[0]
  prov = {"package": version, "git_commit": commit(), "jax": jax.__version__,
          "mujoco": mujoco.__version__, "engine": engine,
          "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
          "host_cpus": os.cpu_count(), "wall_s": round(wall, 2), "resumed": resumed}
  prov["fingerprint"] = fingerprint(engine)  # what a golden's exact check compares
  if (det := gpu_determinism()) is not None:
    prov["gpu_deterministic_ops"] = prov["fingerprint"]["gpu_deterministic_ops"] = det
  return prov


REASON_LETTERS = {"success": "#", "missed": "m", "knocked_over": "k", "dropped": "d",
                  "timed_out": "t", "unstable": "u"}


def cell_map(run_dir) -> str:
  """Each controller's grid of a finished run as text: per cell its most common outcome ('#'
  success, a letter per failure reason), rows from the largest dx down."""
  df = read_results(run_dir)
  xs = sorted(df.dx_mm.unique())[::-1]
  ys = sorted(df.dy_mm.unique())
  lines = [" ".join(f"{k}={v}" for k, v in REASON_LETTERS.items())]
  for name, sub in df.groupby("controller", sort=False):
    top = sub.groupby(["dx_mm", "dy_mm"]).reason.agg(lambda r: r.value_counts().index[0])
    lines.append(f"\n{name} (rows dx from {xs[0]:+g} down to {xs[-1]:+g} mm, columns dy from "
                 f"{ys[0]:+g} to {ys[-1]:+g} mm)")
    for x in xs:
      lines.append(f"{x:7.1f} " + " ".join(REASON_LETTERS[top.loc[(x, y)]] for y in ys))
  return "\n".join(lines)
