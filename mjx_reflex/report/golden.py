"""Golden numbers: what a finished reference run holds, and how a new run is checked against it.

A golden file (``sweeps/golden/NAME.json``) is made from a real run of this code
(``mjx-reflex golden make RUN_DIR GOLDEN``) and holds, per controller, the counted cells, the
failure reasons and the successes that needed a re-grasp, beside a table of every rollout's
outcome (``NAME.rollouts.csv``: success, reason and re-grasps of each (controller, cell, seed)).
It names the machine that made it (``summary.fingerprint``): the engine, the MuJoCo and JAX versions, the
CPU's kind and instruction set, and the XLA flags. A run is checked in one of two ways:

* **exact**, where the run's fingerprint is the golden's: the engines are deterministic (the C
  engine bit for bit at any thread count, MJX for one batch shape and device), so every rollout
  must have the golden's outcome, and every count must be the golden's;
* **within tolerance** otherwise: each count may move by the golden's ``tolerance``, which comes
  from measured variation across instruction sets, library versions and machines
  (``mjx-reflex golden compare``; BENCHMARKS.md has the measurements).

Either way the paper's ordering must hold strictly, by at least ``order_margin_cells``.
"""

from __future__ import annotations

import json
import pathlib

KEYS = ["controller", "dx_mm", "dy_mm", "seed"]
OUTCOME = ["success", "reason", "regrasps"]
# the order the paper found, as (lower, higher) controller pairs
ORDER = (("baseline", "partial"), ("partial", "full"))


def rollouts(df):
  """Every rollout's outcome, in the table's order: ``KEYS`` + ``OUTCOME`` columns."""
  out = df[KEYS + OUTCOME].copy()
  out["success"] = out.success.astype(bool)
  out["regrasps"] = out.regrasps.astype(int)
  return out.sort_values(KEYS, kind="stable").reset_index(drop=True)


def counts(summary: dict, df) -> dict:
  """Per controller: counted cells, rollouts per failure reason, successes after a re-grasp."""
  out = {}
  for name, c in summary["controllers"].items():
    sub = df[df.controller == name]
    out[name] = {"cells": int(c["cells"]),
                 "reasons": {str(r): int(v) for r, v in sorted(c["reasons"].items())},
                 "regrasped_successes": int((sub.success.astype(bool) & (sub.regrasps > 0)).sum())}
  return out


def read_run(run_dir) -> tuple[dict, "object"]:
  from mjx_reflex.report.summary import read_results
  run_dir = pathlib.Path(run_dir)
  return json.loads((run_dir / "summary.json").read_text()), read_results(run_dir)


def make(run_dir, golden_path, command: str, tolerance: dict | None = None,
         order_margin: dict | None = None) -> dict:
  """Write the golden file ``golden_path`` and its rollout table from the finished run in
  ``run_dir``; ``tolerance`` and ``order_margin`` as measured (see ``compare``)."""
  summary, df = read_run(run_dir)
  golden_path = pathlib.Path(golden_path)
  table = golden_path.with_suffix(".rollouts.csv")
  rollouts(df).to_csv(table, index=False)
  golden = {"command": command, "fingerprint": summary["provenance"].get("fingerprint"),
            "provenance": summary["provenance"], "replicas": summary["replicas"],
            "grid": summary["grid"], "rollouts": table.name,
            "controllers": {n: {**counts(summary, df)[n],
                                **{k: c[k] for k in ("area_mm2", "area_ci_mm2")}}
                            for n, c in summary["controllers"].items()},
            "tolerance": tolerance or {}, "order_margin_cells": order_margin or {}}
  golden_path.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
  return golden


def _diffs(a: dict, b: dict) -> dict:
  """Per controller, how far the counts of ``b`` are from ``a``'s (absolute, cells/rollouts)."""
  out = {}
  for name, ca in a.items():
    cb = b[name]
    reasons = set(ca["reasons"]) | set(cb["reasons"])
    out[name] = {"cells": abs(cb["cells"] - ca["cells"]),
                 "reasons": max(abs(cb["reasons"].get(r, 0) - ca["reasons"].get(r, 0))
                                for r in reasons),
                 "regrasped_successes": abs(cb["regrasped_successes"] - ca["regrasped_successes"])}
  return out


def _gaps(c: dict) -> dict:
  return {f"{hi}_over_{lo}": c[hi]["cells"] - c[lo]["cells"] for lo, hi in ORDER
          if lo in c and hi in c}


def compare(ref_dir, others: dict) -> dict:
  """How runs of the same sweep differ from the reference run in ``ref_dir``: per labelled run
  (``others``: label -> run dir), the rollouts whose outcome differs, and per controller the
  absolute change of each count and of each gap of the paper's order. The largest of them are
  what a golden's tolerance and order margin rest on."""
  s0, d0 = read_run(ref_dir)
  c0, r0 = counts(s0, d0), rollouts(d0)
  out = {"reference": str(ref_dir), "runs": {}}
  for label, run in others.items():
    s, d = read_run(run)
    c, r = counts(s, d), rollouts(d)
    differ = int((r[OUTCOME] != r0[OUTCOME]).any(axis=1).sum()) if len(r) == len(r0) else None
    out["runs"][label] = {
        "fingerprint": s["provenance"].get("fingerprint"), "rollouts_differing": differ,
        "cells": {n: v["cells"] for n, v in c.items()}, "diff": _diffs(c0, c),
        "gap_change": {k: abs(v - _gaps(c0)[k]) for k, v in _gaps(c).items()}}
  runs = list(out["runs"].values())
  fields = ("cells", "reasons", "regrasped_successes")
  out["largest"] = {n: {k: max((r["diff"][n][k] for r in runs), default=0) for k in fields}
                    for n in c0}
  out["largest_gap_change"] = {k: max((r["gap_change"][k] for r in runs), default=0)
                               for k in _gaps(c0)}
  return out


def _machine(fp: dict | None) -> dict | None:
  """A fingerprint as far as it decides the bits: off a GPU, the GPU-only XLA flags (the
  kernels' determinism, say) do nothing, and a golden made before a default of theirs changed
  stays exact."""
  if not fp or str(fp.get("device", "")).startswith("gpu"):
    return fp
  flags = [f for f in str(fp.get("xla_flags", "")).split() if not f.startswith("--xla_gpu_")]
  return {**fp, "xla_flags": " ".join(flags)}


def same_machine(run_fp: dict | None, golden_fp: dict | None) -> bool:
  """Whether a run's fingerprint is the golden's, so that it must repeat it exactly."""
  return run_fp is not None and _machine(run_fp) == _machine(golden_fp)


def check(golden: dict, summary: dict, df, golden_dir) -> list[str]:
  """What is wrong with a run against ``golden``: an empty list when it passes. Exact where the
  run's fingerprint is the golden's, within the golden's tolerance otherwise; the order always."""
  got = counts(summary, df)
  want = {n: {k: g[k] for k in ("cells", "reasons", "regrasped_successes")}
          for n, g in golden["controllers"].items()}
  problems = []
  exact = same_machine(summary["provenance"].get("fingerprint"), golden["fingerprint"])
  if exact:
    r0 = pathlib.Path(golden_dir) / golden["rollouts"]
    import pandas as pd
    ref, now = rollouts(pd.read_csv(r0)), rollouts(df)
    if len(ref) != len(now) or not (ref[KEYS] == now[KEYS]).all().all():
      problems.append(f"the run's rollouts are not the golden's {len(ref)} rollouts")
    else:
      bad = (ref[OUTCOME] != now[OUTCOME]).any(axis=1)
      if bad.any():
        shown = now[bad].head(5).assign(golden=ref[bad].head(5).apply(
            lambda r: f"{r.reason} ({r.regrasps} re-grasps)", axis=1))
        problems.append(f"{int(bad.sum())} rollouts differ from the golden's (same fingerprint: "
                        f"they must agree exactly), e.g.\n{shown.to_string(index=False)}")
    for n in want:
      if got[n] != want[n]:
        problems.append(f"{n}: {got[n]} != golden {want[n]}")
  else:
    tol = golden["tolerance"]
    for n, d in _diffs(want, got).items():
      for k, v in d.items():
        if v > tol[n][k]:
          problems.append(f"{n}: {k} moved by {v} (golden {want[n][k]}, now {got[n][k]}; "
                          f"tolerance {tol[n][k]}, for another machine or library version)")
  for k, gap in _gaps(got).items():
    margin = golden["order_margin_cells"][k]
    if gap < margin:
      problems.append(f"the paper's order fails: {k.replace('_', ' ')} by {gap} cells, "
                      f"fewer than the margin of {margin}")
  return problems


def tolerances(golden_counts: dict, variation: dict) -> tuple[dict, dict]:
  """A golden's tolerance and order margin from a ``compare`` of runs of its sweep on other
  instruction sets, library versions or machines: each count may move as far as it moved there;
  each gap of the paper's order must keep what was left of it in the worst of them (at least a
  cell: the order is strict)."""
  labels = ", ".join(variation["runs"])
  tol = {n: dict(v) for n, v in variation["largest"].items()}
  tol["why"] = (f"the largest change of each count measured between the golden's run and the same "
                f"sweep run as {labels} (golden compare; BENCHMARKS.md)")
  gaps = _gaps(golden_counts)
  margin = {k: max(1, g - variation["largest_gap_change"].get(k, 0)) for k, g in gaps.items()}
  margin["why"] = ("each gap of the paper's order less its largest measured change across the "
                   "same runs, and at least one cell")
  return tol, margin


def main(argv=None) -> int:
  """``python -m mjx_reflex.report.golden compare REF LABEL=RUN ... [--out F]`` and
  ``python -m mjx_reflex.report.golden make RUN GOLDEN --command C --variation F``."""
  import argparse
  ap = argparse.ArgumentParser(prog="python -m mjx_reflex.report.golden", description=__doc__.split("\n")[0])
  sub = ap.add_subparsers(dest="cmd", required=True)
  c = sub.add_parser("compare", help="how runs of one sweep differ from a reference run")
  c.add_argument("ref")
  c.add_argument("runs", nargs="+", help="LABEL=RUN_DIR")
  c.add_argument("--out", help="write the comparison here (JSON)")
  m = sub.add_parser("make", help="write a golden file from a finished run")
  m.add_argument("run")
  m.add_argument("golden")
  m.add_argument("--command", required=True, help="the command that made the run")
  m.add_argument("--variation", required=True, help="a compare JSON of the same sweep")
  args = ap.parse_args(argv)
  if args.cmd == "compare":
    res = compare(args.ref, dict(r.split("=", 1) for r in args.runs))
    text = json.dumps(res, indent=1, sort_keys=True)
    if args.out:
      pathlib.Path(args.out).write_text(text + "\n")
    print(text)
    return 0
  summary, df = read_run(args.run)
  tol, margin = tolerances(counts(summary, df), json.loads(pathlib.Path(args.variation).read_text()))
  make(args.run, args.golden, args.command, tol, margin)
  print(f"wrote {args.golden}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
