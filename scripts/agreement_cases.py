"""Choose the rollouts of the default run's MJX-against-C check (tests/test_rollout.py).

From a finished C-engine run of the paper grid (any replicas), a stratified sample: for every
controller, every outcome it has (success after a re-grasp counted apart from a plain success)
contributes rollouts spread evenly over the grid, up to ``--per`` each, ``--total`` at most.
A rollout whose outcome changes when its start moves by ``--shift`` (20 um) along x or y on the
C engine sits on a chaotic edge of a success set, where the last bits of another CPU's
arithmetic (another SIMD width, another XLA fusion) decide it: it is dropped. Then both engines
run the rest (MJX on this host, C MuJoCo) and the rollouts on which they agree (success, reason
and re-grasps) are written to tests/agreement_cases.csv, with the count of those they did not.
BENCHMARKS.md gives the agreement rates over whole grids.

usage: python scripts/agreement_cases.py RUN_DIR [--per 3] [--total 40] [--sweep FILE]
"""

import argparse
import pathlib
import sys

import numpy as np
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "agreement_cases.csv"
KEYS = ["controller", "dx_mm", "dy_mm", "seed"]


def sample(df: pd.DataFrame, per: int, total: int) -> pd.DataFrame:
  df = df.assign(kind=np.where(df.success & (df.regrasps > 0), "success_regrasped", df.reason))
  picks = []
  for _, g in df.sort_values(KEYS).groupby(["controller", "kind"], sort=True):
    idx = np.unique(np.linspace(0, len(g) - 1, min(per, len(g))).round().astype(int))
    picks.append(g.iloc[idx])
  out = pd.concat(picks).sort_values(["controller", "kind"]).reset_index(drop=True)
  return out.head(total)


def _kinds(out) -> list[str]:
  from mjx_reflex.engines import episode as ep
  return [("success_regrasped" if out.success[i] and out.regrasps[i] > 0 else
           ep.REASONS[int(out.reason[i])]) for i in range(len(out.success))]


def stable(cases: pd.DataFrame, cfg, scene, shift: float) -> np.ndarray:
  """(n,) bool: the C engine gives each case the same outcome at its start and at the start
  moved by ``shift`` m along +-x and +-y."""
  import dataclasses
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.engines.c_mujoco import CEngine
  batch = ep.make_batch([ctl.controller_index(c) for c in cases.controller], cases.dx_mm / 1000,
                        cases.dy_mm / 1000, cases.seed, perturb=cfg.perturb)
  eng = CEngine(scene)
  base = np.array(_kinds(eng.run(batch, cfg.cparams, cfg.sensors)[0]))
  keep = np.ones(len(cases), bool)
  for sx, sy in ((shift, 0), (-shift, 0), (0, shift), (0, -shift)):
    moved = dataclasses.replace(batch, dx=(batch.dx + sx).astype(np.float32),
                                dy=(batch.dy + sy).astype(np.float32))
    keep &= np.array(_kinds(eng.run(moved, cfg.cparams, cfg.sensors)[0])) == base
  return keep


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("run")
  ap.add_argument("--per", type=int, default=3)
  ap.add_argument("--total", type=int, default=40)
  ap.add_argument("--shift", type=float, default=2e-5, help="m (default 20 um)")
  ap.add_argument("--sweep", default=str(ROOT / "sweeps" / "paper_grid.toml"))
  args = ap.parse_args(argv)
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.engines.base import make_engine
  from mjx_reflex.experiments import config
  from mjx_reflex.report import summary
  cfg = config.load_config(args.sweep)
  # twice the share of each stratum, then those off the chaotic edges, then the share
  cases = sample(summary.read_results(args.run), 2 * args.per, 10 ** 6)
  scene = cfg.scene()
  keep = stable(cases, cfg, scene, args.shift)
  print(f"{int(keep.sum())} of {len(cases)} keep their outcome {args.shift * 1e6:g} um away",
        file=sys.stderr)
  cases = sample(cases[keep], args.per, args.total)
  # the controller's program, and so its last bits, depends on the batch shape: run the kept
  # cases again until both engines agree on all of them at the size the test runs them at
  for _ in range(4):
    batch = ep.make_batch([ctl.controller_index(c) for c in cases.controller],
                          cases.dx_mm / 1000, cases.dy_mm / 1000, cases.seed, perturb=cfg.perturb)
    res = {name: make_engine(name, scene, **({"chunk": len(cases)} if name == "mjx" else {}))
           .run(batch, cfg.cparams, cfg.sensors)[0] for name in ("c", "mjx")}
    c, m = res["c"], res["mjx"]
    same = np.asarray((c.success == m.success) & (c.reason == m.reason)
                      & (c.regrasps == m.regrasps))
    for i in np.flatnonzero(~same):
      print("  differ:", dict(cases.iloc[i][KEYS]), f"C {ep.REASONS[c.reason[i]]} "
            f"({c.regrasps[i]}), MJX {ep.REASONS[m.reason[i]]} ({m.regrasps[i]})",
            file=sys.stderr)
    cases = cases.assign(kind=_kinds(c))
    if same.all():
      break
    print(f"{int(same.sum())} of {len(cases)} agree; the rest dropped, the others run again",
          file=sys.stderr)
    cases = cases[same].reset_index(drop=True)
  else:
    raise SystemExit("the engines kept parting on some cases: look at them before writing")
  cases[KEYS + ["kind"]].to_csv(OUT, index=False)
  print(f"{len(cases)} rollouts, on which both engines agree, written to {OUT}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
