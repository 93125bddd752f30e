"""Grasps aimed at a camera's target: the paper's second experiment's perception, one object at
a time on a clear table.

In the paper's second experiment the grasp target is no longer the object's centre but the
trimmed mean of the depth points a camera sees on it (``perception``), which lies toward the
camera. Each trial here places the object at random near the nominal spot (``SCATTER`` each way,
turned within the study's ``perturb.yaw``), makes the camera's target for it, and sends the hand
to that target: seen from the hand, the object is displaced by its true position less the
target. Every trial of an object is then one rollout per controller at that displacement, on
either engine.

``run(study, out)`` takes a study file whose variants are the objects (``sweeps/studies/
objects.toml``), resumes per object, and writes ``targets.parquet`` (one row per trial and
controller) and ``targets.json`` (per object and controller: trials, successes, the success
rate with its 95 % Wilson interval, the mean pick and place times of the successes, the failure
reasons, and the target's error).
"""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

from mjx_reflex.experiments.config import ConfigError, variants

SCATTER = 0.03  # m: each way, where on the table the object stands before the camera sees it
TARGET_SEED = 20230529  # of the placements and the camera noise; each rollout's key folds in its trial
RESULTS, SUMMARY, STAMP = "targets.parquet", "targets.json", "targets_run.json"


def placements(n: int, scatter: float, seed: int, yaw: float = np.pi) -> np.ndarray:
  """(n, 3) true placements: dx, dy uniform in +-``scatter`` m, the turn uniform in +-``yaw``
  rad (the study's ``perturb.yaw``: any angle for round objects, a few degrees for a box)."""
  rng = np.random.default_rng(seed)
  return np.stack([rng.uniform(-scatter, scatter, n), rng.uniform(-scatter, scatter, n),
                   rng.uniform(-yaw, yaw, n)], 1)


def aim(scene, cam, place: np.ndarray, seed: int) -> np.ndarray:
  """For each placement (n, 3), the camera's target error (n, 4): the object's true centre less
  the target along x and y (the displacement the hand meets), m, the target's height error, m,
  and the number of depth points."""
  import mujoco
  from mjx_reflex.sim import perception
  from mjx_reflex.sim.scene import initial_qpos
  m = scene.model
  d = mujoco.MjData(m)
  rng = np.random.default_rng(seed)
  out = np.zeros((len(place), 4))
  for i, (dx, dy, yaw) in enumerate(place):
    d.qpos[:] = initial_qpos(scene, dx, dy, yaw)
    mujoco.mj_forward(m, d)
    est = perception.estimate(scene, d, cam, rng)
    if est.n_points == 0:
      raise RuntimeError(f"the camera sees no point of the {scene.obj.name} placed at "
                         f"({dx:.3f}, {dy:.3f}) m: move the camera (perception.Camera.offset)")
    true = d.xpos[scene.object_body]
    out[i] = [true[0] - est.target[0], true[1] - est.target[1], est.target[2] - true[2],
              est.n_points]
  return out


def _trials(v, cam, n: int, engine_name: str):
  """Every trial of one object (a study variant) on every controller: a DataFrame."""
  import pandas as pd
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.engines.base import make_engine
  cfg = v.config
  scene = cfg.scene()
  place = placements(n, SCATTER, TARGET_SEED, cfg.perturb.yaw)
  err = aim(scene, cam, place, TARGET_SEED + 1)
  names = list(cfg.controllers)
  idx = np.repeat([ctl.controller_index(c) for c in names], n)
  trial = np.tile(np.arange(n), len(names))
  batch = ep.Batch(variant=idx.astype(np.int32), dx=err[trial, 0].astype(np.float32),
                   dy=err[trial, 1].astype(np.float32), yaw=place[trial, 2].astype(np.float32),
                   key=ep.rollout_keys(trial, TARGET_SEED))
  eng = make_engine(engine_name, scene)
  res, _ = eng.run(batch, cfg.cparams, cfg.sensors)
  res = {k: np.asarray(x) for k, x in res._asdict().items()}
  if res["nan"].any():
    raise RuntimeError(f"{int(res['nan'].sum())} rollouts of the {scene.obj.name} went NaN in "
                       "the physics; rerun on the C engine or with smaller timing.dt")
  return pd.DataFrame({
      "object": scene.obj.name, "controller": np.repeat(names, n), "trial": trial,
      "place_dx": place[trial, 0], "place_dy": place[trial, 1], "yaw": place[trial, 2],
      "err_x": err[trial, 0], "err_y": err[trial, 1], "err_z": err[trial, 2],
      "n_points": err[trial, 3].astype(int), "success": res["success"].astype(bool),
      "reason": [ep.REASONS[r] for r in res["reason"]], "t_success": res["t_success"],
      "t_end": res["t_end"], "regrasps": res["regrasps"]})


def summarize(df) -> dict:
  """Per object and controller: the success rate with its Wilson interval, times, reasons."""
  out = {}
  for (obj, c), g in df.groupby(["object", "controller"], sort=False):
    out.setdefault(obj, {"target_error_mm": {
        "mean_x": round(1000 * float(g.err_x.mean()), 1),
        "mean_y": round(1000 * float(g.err_y.mean()), 1),
        "sd_x": round(1000 * float(g.err_x.std()), 1), "sd_y": round(1000 * float(g.err_y.std()), 1),
        "mean_height": round(1000 * float(g.err_z.mean()), 1)},
        "points": int(g.n_points.median()), "controllers": {}})
    out[obj]["controllers"][c] = rates(g)
  return out


def rates(g) -> dict:
  """One object and controller's trials (rows with success, reason, t_success, t_end): the
  success rate with its 95 % Wilson interval, the mean pick and place times of the successes
  (s), the failure reasons."""
  from mjx_reflex.report.areas import wilson
  k, n = int(g.success.sum()), len(g)
  lo, hi = wilson(k, n)
  ok = g[g.success]
  return {"trials": n, "successes": k, "rate": round(k / n, 3),
          "rate_95": [round(float(lo), 3), round(float(hi), 3)],
          "pick_s": round(float(ok.t_success.mean()), 2) if k else None,
          "place_s": round(float((ok.t_end - ok.t_success).mean()), 2) if k else None,
          "reasons": {r: int(x) for r, x in g.reason.value_counts().items()}}


def format_table(summary: dict) -> str:
  lines = [f"{'object':<8} {'target error x / y mm':>22} {'controller':<9} "
           f"{'success':>8} {'[95 %]':>13} {'pick s':>7} {'place s':>8}"]
  for obj, s in summary.items():
    e = s["target_error_mm"]
    for i, (c, r) in enumerate(s["controllers"].items()):
      err = f"{e['mean_x']:+.1f} / {e['mean_y']:+.1f}" if i == 0 else ""
      lines.append(f"{obj if i == 0 else '':<8} {err:>22} {c:<9} "
                   f"{r['successes']:>3}/{r['trials']:<4} [{r['rate_95'][0]:.2f}, "
                   f"{r['rate_95'][1]:.2f}] {r['pick_s'] or float('nan'):>7.2f} "
                   f"{r['place_s'] or float('nan'):>8.2f}")
  return "\n".join(lines)


def run(study_cfg, out, trials: int = 100, engine: str | None = None, cam=None,
        quiet: bool = False) -> dict:
  """Run (or resume, object by object) the camera-target trials of every object of the study."""
  import pandas as pd
  from mjx_reflex.experiments.config import pick_engine
  from mjx_reflex.sim import perception
  if study_cfg.vary is None:
    raise ConfigError(f"{study_cfg.name}: the targets experiment takes a study whose variants "
                      "are its objects (sweeps/studies/objects.toml)")
  if trials < 1:
    raise ConfigError(f"trials must be at least 1, got {trials}")
  cam = cam or perception.Camera()
  out = pathlib.Path(out)
  (out / "objects").mkdir(parents=True, exist_ok=True)
  engine_name = pick_engine(engine or study_cfg.engine)
  stamp = {"digest": study_cfg.digest(), "trials": trials, "camera": repr(cam),
           "scatter": SCATTER, "engine": engine_name}
  if (out / STAMP).exists() and json.loads((out / STAMP).read_text()) != stamp:
    raise ConfigError(f"{out} holds a targets run of another study, trial count, camera or "
                      "engine; use another --out directory, or delete it to start over")
  (out / STAMP).write_text(json.dumps(stamp, indent=1))
  frames = []
  for v in variants(study_cfg):
    path = out / "objects" / f"{v.id}.parquet"
    if not path.exists():
      if not quiet:
        print(f"targets: {v.config.object.name}, {trials} trials x "
              f"{len(v.config.controllers)} controllers on '{engine_name}'", file=sys.stderr)
      df = _trials(v, cam, trials, engine_name)
      df.to_parquet(path.with_suffix(".tmp"), index=False)
      path.with_suffix(".tmp").replace(path)  # an object's trials are whole or absent
    frames.append(pd.read_parquet(path))
  df = pd.concat(frames, ignore_index=True)
  df.to_parquet(out / RESULTS, index=False)
  summary = summarize(df)
  (out / SUMMARY).write_text(json.dumps(summary, indent=2))
  if not quiet:
    print(format_table(summary))
  return summary
