"""The paper's second experiment: a camera-aimed hand clears a cluttered shelf, object by object.

In the paper's Section V.B a depth camera looks at a shelf holding several of five everyday
objects, close together; the closest graspable object's visible surface gives the grasp target
(``perception``), the full-reflex controller picks the object and places it elsewhere, and the
next trial starts from whatever the last one left. This module runs that loop for many random
shelves at once:

* **A scene** (``layout``): ``Shelf.per_scene`` of the shelf's objects, placed uniformly at
  random on a ``depth`` x ``width`` board around the nominal grasp location, their footprints at
  least ``gap`` apart, each round object turned by any angle and a box by at most ``box_yaw``.
* **A round**: every unfinished scene settles (C MuJoCo, the hand out of the way), the camera
  takes one picture of it (neighbours occlude one another), and its target object is the one
  closest to the camera whose points number at least ``min_points``, that stands upright on
  the board, that has had fewer than ``attempts`` trials, and whose approach starts clear of
  every object. The hand is sent to that target: seen from the hand, every object is displaced
  by its true position less the target, so one rollout of the shelf's scene (every shelf
  object in it, ``scene.build_scene`` with the others as neighbours of the first) that names
  the target (``episode.Batch.target``) is the trial. The trials of a round, whatever their
  targets, run as one batch of one compiled program on either engine.
* **Pairs**: every trial runs the lead controller (``Shelf.lead``, the paper's full-reflex
  controller) and every other controller of the sweep from the same start, the same target and
  the same sensor noise. The shelf evolves with the lead's outcome: a success takes the object
  off the shelf, a failure leaves everything where the rollout left it.
* **The end**: a scene ends when no object is left to try.

``run(path, out)`` resumes round by round (from the last saved round whose files check out:
``resume``) and writes ``clutter.parquet`` (one row per trial and controller),
``scenes.parquet`` (one row per scene and object: tried, cleared, why not) and ``clutter.json``
(per object and controller: trials, successes, the success rate with its 95 % Wilson interval,
the mean pick and place times of the successes, the failure reasons; per scene: how much of it
was cleared).
"""

from __future__ import annotations

import json
import math
import pathlib
import re
import sys

import numpy as np

from mjx_reflex.experiments.config import ConfigError
from mjx_reflex.experiments.shelf.config import (ABSENT, ON_SHELF, PICKED, ClutterConfig, footprint,
                                                 load, check_layouts)
from mjx_reflex.experiments.shelf.report import format_table, summarize
from mjx_reflex.experiments.shelf.world import State, World, first_state, upright_on_board

RESULTS, SCENES = "clutter.parquet", "scenes.parquet"
SUMMARY, STAMP = "clutter.json", "clutter_run.json"


def _gap(world: World, poses, status, i) -> float:
  """The smallest footprint gap between object ``i`` and another on the shelf, m (inf: none)."""
  r = [footprint(o) for o in world.cc.specs]
  gaps = [np.linalg.norm(poses[i, :2] - poses[j, :2]) - r[i] - r[j]
          for j in range(len(r)) if j != i and status[j] == ON_SHELF]
  return float(min(gaps)) if gaps else math.inf


def plan(world: World, st: State, s: int):
  """Scene ``s``'s next trial after it settles: (target, estimate) or None, the scene done.
  Updates the scene's poses (settled) and, when it ends, why each object was left."""
  sh = world.cc.shelf
  st.poses[s] = world.settle(st.poses[s])
  rng = np.random.default_rng([sh.seed, s, st.round + 1])
  origin, ests = world.picture(st.poses[s], rng)
  why = {}
  for i, o in enumerate(world.cc.specs):
    if st.status[s, i] != ON_SHELF:
      continue
    why[i] = ("tries used" if st.tries[s, i] >= sh.attempts else
              "fallen" if not upright_on_board(o, st.poses[s, i]) else
              "unseen" if ests[i].n_points < sh.min_points else "")
  ready = sorted((i for i, w in why.items() if not w),
                 key=lambda i: np.linalg.norm(ests[i].target - origin))
  for i in ready:
    dz = float(aims(world.cc, i, [ests[i]]).get("dz", [0.0])[0])
    if world.clear_start(i, world.rollout_poses(i, st.poses[s], ests[i].target[:2]), dz):
      return i, ests[i]
    why[i] = "blocked"
  st.done[s] = True
  for i, w in why.items():
    st.left[s, i] = w
  return None


def aims(cc: ClutterConfig, target: int, ests: list) -> dict:
  """The ``episode.Batch`` fields ``dz`` and ``width`` of trials at the camera estimates
  ``ests`` of shelf object ``target``, as the shelf's readings say (None: the scene's own)."""
  sh, obj = cc.shelf, cc.specs[target]
  out = {}
  if sh.grasp_z == "target":  # the target's height above the task's grasp height
    out["dz"] = np.array([e.target[2] - cc.sweep.task.grasp_height * obj.height for e in ests],
                         np.float32)
  if sh.baseline_width == "camera":  # the points' spread across the approach (the world's y)
    out["width"] = np.array([np.ptp(e.points[:, 1]) for e in ests], np.float32)
  return out


def _bucket(n: int) -> int:
  """Rollouts a C batch is padded to: the next power of two (few jitted shapes)."""
  return max(8, 1 << (n - 1).bit_length())


def run_trials(world: World, engines: dict, st: State, trials: list, engine_name: str):
  """Every trial of a round on every controller, in one batch (each rollout's target object is
  data, ``episode.Batch.target``): the rows, and the lead's outcome per trial."""
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.engines.base import engine_class
  from mjx_reflex.engines.base import make_engine
  cc = world.cc
  names = list(cc.sweep.controllers)
  nc = len(names)
  # an engine that compiles whole rollouts per batch shape (MJX) runs every round in one shape,
  # the largest a round can have (one trial a scene), so it compiles once; one that compiles
  # a tick's controller (C MuJoCo) is padded to few shapes
  invariant = not engine_class(engine_name).whole_program
  if "shelf" not in engines:
    kw = {} if invariant else {"chunk": cc.shelf.scenes * nc}
    engines["shelf"] = make_engine(engine_name, world.scene, **kw)
  n = len(trials) * nc
  rp = np.stack([world.rollout_poses(t, st.poses[s], e.target[:2]) for s, t, e in trials])
  size = _bucket(n) if invariant else n
  row = np.minimum(np.arange(size), n - 1)  # padding repeats the last rollout
  trial, ci = row // nc, row % nc
  yaw = [2 * math.atan2(q[6], q[3]) for q in rp[:, 0]]
  target = np.array([t for _, t, _ in trials], np.int32)
  aim = [aims(cc, t, [e]) for _, t, e in trials]
  aim = {k: np.concatenate([a[k] for a in aim])[trial] for k in aim[0]}
  batch = ep.Batch(
      variant=np.array([ctl.controller_index(names[c]) for c in ci], np.int32),
      dx=rp[trial, 0, 0].astype(np.float32), dy=rp[trial, 0, 1].astype(np.float32),
      yaw=np.asarray(yaw, np.float32)[trial],
      key=ep.rollout_keys([trials[t][0] * 1000 + st.round for t in trial], cc.shelf.seed),
      poses=rp[trial].astype(np.float32), target=target[trial], **aim)
  out, _ = engines["shelf"].run(batch, cc.sweep.cparams, cc.sweep.sensors)
  out = {k: np.asarray(v)[:n] for k, v in out._asdict().items()}
  if out["nan"].any():
    bad = sorted({trials[t][0] for t in trial[:n][out["nan"]]})
    objs = sorted({cc.specs[trials[t][1]].name for t in trial[:n][out["nan"]]})
    raise RuntimeError(f"the physics went NaN in scene(s) {bad[:5]} of round {st.round} "
                       f"({', '.join(objs)} the target); rerun on the C engine or with a "
                       "smaller [timing] dt")
  k = names.index(cc.shelf.lead)
  lead = {s: (t, e, {f: v[i * nc + k] for f, v in out.items()})
          for i, (s, t, e) in enumerate(trials)}
  return _rows(world, st, trials, names, out, rp), lead


def _rows(world, st, trials, names, out, rp):
  """The round's rows: one per trial (``trials``' (scene, target, estimate)) and controller,
  from the batch's outcomes ``out`` and start poses ``rp`` (target first), with what each
  failure did to its object (``report.anatomy``) and how long each success took."""
  import pandas as pd
  from mjx_reflex.engines.episode import MOTIONS, MOVED, REASONS
  from mjx_reflex.report import anatomy
  cc, nc = world.cc, len(names)
  task = cc.sweep.task
  rows = []
  for t, (s, target, e) in enumerate(trials):
    order = world.order[target]
    true = st.poses[s, target]
    others = [j for j in range(1, len(order)) if st.status[s, order[j]] == ON_SHELF]
    gap = _gap(world, st.poses[s], st.status[s], target)
    for c in range(nc):
      j = t * nc + c
      end = out["poses"][j]
      knocked = sum(upright_on_board(cc.specs[order[m]], rp[t, m])
                    and not upright_on_board(cc.specs[order[m]], end[m]) for m in others)
      shifts = [float(np.linalg.norm(end[m, :2] - rp[t, m, :2])) for m in others]
      moved = max(shifts, default=0.0)
      t_success = float(out["t_success"][j])
      rows.append({
          "scene": s, "round": st.round, "object": cc.specs[target].name, "controller": names[c],
          "lead": names[c] == cc.shelf.lead, "success": bool(out["success"][j]),
          "reason": REASONS[int(out["reason"][j])], "t_trigger": float(out["t_trigger"][j]),
          "t_success": float(out["t_success"][j]), "t_end": float(out["t_end"][j]),
          "regrasps": int(out["regrasps"][j]), "peak_force": float(out["peak_force"][j]),
          "motion": MOTIONS[int(out["motion"][j])],
          "max_shift": float(out["max_shift"][j]), "max_rise": float(out["max_rise"][j]),
          "max_tilt": float(out["max_tilt"][j]),
          # from the start of the approach to the hand at the place position, where it lets go
          "grasp_s": t_success + task.lift_time + task.transport_time
          if out["success"][j] else math.nan,
          "carried": bool(out["carried"][j]), "pinched": bool(out["pinched"][j]),
          "upright": cc.specs[target].shape != "sphere",
          "end_dx": float(end[0, 0] - rp[t, 0, 0]), "end_dy": float(end[0, 1] - rp[t, 0, 1]),
          "end_rise": float(end[0, 2] - rp[t, 0, 2]),
          "err_x": float(true[0] - e.target[0]), "err_y": float(true[1] - e.target[1]),
          "err_z": float(e.target[2] - true[2]), "n_points": e.n_points,
          "box_points": len(e.points), "on_object": float(e.on_object),
          "neighbours": len(others), "gap": gap,
          "neighbours_knocked": int(knocked), "neighbour_moved": moved,
          "neighbours_moved": int(sum(x > MOVED for x in shifts))})
  df = pd.DataFrame(rows)
  modes = anatomy.mode(df.carried, df.max_tilt, df.max_rise, df.max_shift, df.pinched,
                       df.upright, df.end_rise)  # m and rad, as the rows hold them
  df["mode"] = modes
  df["direction"] = anatomy.direction(modes, df.end_dx, df.end_dy)
  df["failure"] = np.where(df.success, "", anatomy.label(modes, df.direction))
  return df


def advance(world: World, st: State, lead: dict) -> None:
  """The shelf after the lead controller's trials: a success takes the object away, and every
  object is where the rollout left it."""
  for s, (target, e, out) in lead.items():
    order = world.order[target]
    end = np.array(out["poses"], float)
    end[:, :2] += e.target[:2]
    for m, i in enumerate(order):
      if st.status[s, i] == ON_SHELF:
        st.poses[s, i] = end[m]
    st.tries[s, target] += 1
    if out["success"]:
      st.status[s, target] = PICKED
      st.poses[s, target] = world.parked[target]


# ----------------------------------------------------------------------------- the run


def play_round(world: World, engines: dict, st: State, engine_name: str):
  """One round: every unfinished scene planned, its trial run on every controller, the shelves
  advanced by the lead's outcomes. Returns the round's rows (None: no scene had a trial); the
  caller moves ``st.round`` on."""
  trials = [(s, *pick) for s in np.flatnonzero(~st.done) if (pick := plan(world, st, s))]
  if not trials:
    if not st.done.all():  # the callers' loops (until every scene ends) would spin for ever
      raise RuntimeError(f"clutter: round {st.round} ran no trial yet left "
                         f"{int((~st.done).sum())} scene(s) open: plan must end a scene it "
                         "has nothing to try in")
    return None
  rows, lead = run_trials(world, engines, st, trials, engine_name)
  advance(world, st, lead)
  return rows


def scenes_open(world: World, st: State) -> bool:
  """Whether a scene is still open, the loop condition of every clearing run. A round tries one
  object of each open scene or ends it, and an object takes at most ``Shelf.attempts`` tries,
  so a shelf of N objects is cleared within N * attempts + 1 rounds: a run past that is a bug,
  refused rather than left spinning."""
  if st.done.all():
    return False
  n, tries = len(world.cc.specs), world.cc.shelf.attempts
  if st.round > n * tries:
    raise RuntimeError(f"clutter: round {st.round} finds {int((~st.done).sum())} scene(s) open, "
                       f"though {n * tries + 1} rounds clear any shelf of {n} objects at "
                       f"{tries} tries each")
  return True


def play(world: World, engines: dict, st: State, engine_name: str, after=None) -> list:
  """The shelf loop: rounds from ``st`` until every scene has ended, ``st`` advanced in place.
  After each round, ``after(rows, st)`` (its trials, or None; ``st.round`` counts it already).
  Returns the rounds' trial tables (a run on disk keeps them in files, tuning in memory)."""
  frames = []
  while scenes_open(world, st):
    rows = play_round(world, engines, st, engine_name)
    if rows is not None:
      frames.append(rows)
    st.round += 1
    if after is not None:
      after(rows, st)
  return frames


def clear(cc: ClutterConfig, engines: dict, engine_name: str):
  """Every shelf of ``cc`` cleared in memory, as ``run`` does on disk: (the trials' rows, or
  None if none ran; the last state)."""
  import pandas as pd
  world = World(cc)
  st = first_state(world)
  frames = play(world, engines, st, engine_name)
  return (pd.concat(frames, ignore_index=True) if frames else None), st


def _stamp(cc: ClutterConfig, engine_name: str) -> dict:
  return {"digest": cc.digest(), "engine": engine_name}


def state_path(rounds: pathlib.Path, r: int) -> pathlib.Path:
  """The shelves after ``r`` rounds."""
  return rounds / f"state_{r:03d}.npz"


def trials_path(rounds: pathlib.Path, r: int) -> pathlib.Path:
  """The trials of round ``r`` (0-based), one row per trial and controller."""
  return rounds / f"trials_{r:03d}.parquet"


def seconds_path(rounds: pathlib.Path, r: int) -> pathlib.Path:
  """How long round ``r`` took (s), in the run that made it."""
  return rounds / f"seconds_{r:03d}.txt"


def rounds_seconds(rounds: pathlib.Path, n: int) -> tuple[float, int]:
  """(the seconds of the first ``n`` rounds, whichever runs made them; how many of them were
  timed): a resumed run's own time counts only the rounds it ran."""
  times = [float(f.read_text()) for r in range(n) if (f := seconds_path(rounds, r)).exists()]
  return round(sum(times), 1), len(times)


def _numbered(rounds: pathlib.Path, stem: str, suffix: str) -> list[int]:
  """The round numbers of the files ``{stem}_NNN{suffix}`` in ``rounds``."""
  pattern = re.compile(rf"{stem}_(\d{{3,}}){re.escape(suffix)}")
  return sorted(int(m.group(1)) for p in rounds.iterdir() if (m := pattern.fullmatch(p.name)))


def state_problem(first: State, st: State, r: int) -> str | None:
  """Why ``st``, read from ``state_path(r)``, is not the shelves of this run after ``r`` rounds
  (``first``: the run's shelves before any round); None if it can be."""
  for name in ("poses", "status", "tries", "left", "done"):
    want, got = getattr(first, name).shape, np.shape(getattr(st, name))
    if got != want:
      return (f"its {name} has the shape {got}, not {want} (the file's {want[0]} scenes of "
              f"{first.poses.shape[1]} objects)")
  if st.round != r:
    return f"it holds the shelves after {st.round} rounds, not {r}"
  if not np.isfinite(st.poses).all():
    return "its poses are not all finite"
  if not np.isin(st.status, (ABSENT, ON_SHELF, PICKED)).all():
    return "its object status holds values other than absent, on the shelf and picked"
  if ((st.status == ABSENT) != (first.status == ABSENT)).any():
    return "its shelves hold other objects than the file's layouts"
  return None


def step_problem(prev: State, st: State) -> str | None:
  """Why ``st`` cannot follow ``prev`` by one round; None if it can."""
  if (st.tries < prev.tries).any() or (prev.done & ~st.done).any():
    return f"it has fewer trials or more open scenes than the shelves after {prev.round} rounds"
  return None


def trials_problem(rounds: pathlib.Path, prev: State, st: State, n_controllers: int):
  """Why the trials of the round between ``prev`` and ``st`` are not whole; None if they are.

  The round ran one trial per try it added, each on every controller; it wrote its trials file
  before ``st``, so the file must be there, holding that round's rows only.
  """
  import pandas as pd
  r, path = prev.round, trials_path(rounds, prev.round)
  n = int(st.tries.sum() - prev.tries.sum())
  if n == 0:
    return f"{path.name} is there, though round {r} ran no trial" if path.exists() else None
  if not path.exists():
    return f"{path.name} is missing, though round {r} ran {n} trial(s)"
  try:
    df = pd.read_parquet(path)
    rows, lead, seen = len(df), int(df["lead"].sum()), sorted(set(df["round"].tolist()))
  except Exception as e:  # any failure to read it (a cut file, a missing column) is damage
    return f"{path.name} cannot be read ({type(e).__name__}: {str(e)[:120]})"
  if seen != [r]:
    return f"{path.name} holds rows of round(s) {seen}, not of round {r} only"
  if rows != n * n_controllers or lead != n:
    return (f"{path.name} holds {rows} rows ({lead} of the lead controller), not {n} trial(s) "
            f"x {n_controllers} controllers")
  return None


def resume(world: World, rounds: pathlib.Path, say) -> State:
  """The shelves after the last round whose state and trials files check out, every round
  before it checked too; the files of later rounds are deleted (``say`` tells why), so that
  they are run again from there."""
  first = first_state(world)
  st, names = first, len(world.cc.sweep.controllers)
  for r in range(1, max(_numbered(rounds, "state", ".npz"), default=0) + 1):
    path = state_path(rounds, r)
    try:
      nxt = State.load(path)
    except FileNotFoundError:
      why = f"{path.name} is missing"
    except Exception as e:  # any failure to load it (a cut file, a missing array) is damage
      why = f"{path.name} cannot be read ({type(e).__name__}: {str(e)[:120]})"
    else:
      why = state_problem(first, nxt, r) or step_problem(st, nxt)
      why = f"{path.name} is damaged: {why}" if why else trials_problem(rounds, st, nxt, names)
    if why:
      say(f"clutter: {why}: running round {r - 1} and every later round again")
      break
    st = nxt
  for r in _numbered(rounds, "state", ".npz"):
    if r > st.round:
      state_path(rounds, r).unlink()
  for r in _numbered(rounds, "trials", ".parquet"):
    if r >= st.round:  # of a round that runs again
      trials_path(rounds, r).unlink()
  for r in _numbered(rounds, "seconds", ".txt"):
    if r >= st.round:
      seconds_path(rounds, r).unlink()
  return st


def _state_at(world: World, rounds: pathlib.Path, r: int) -> State:
  """The shelves as round ``r`` found them (before they settled)."""
  return State.load(state_path(rounds, r)) if r else first_state(world)


def run(path, out, engine: str | None = None, quiet: bool = False) -> dict:
  """Run (or resume, round by round) the clearing of every scene of the clutter file ``path``
  (or of a ``ClutterConfig`` already read)."""
  import time
  import pandas as pd
  from mjx_reflex.experiments.config import pick_engine
  cc = path if isinstance(path, ClutterConfig) else load(path)
  check_layouts(cc)  # before anything is written
  out = pathlib.Path(out)
  rounds = out / "rounds"
  rounds.mkdir(parents=True, exist_ok=True)
  engine_name = pick_engine(engine or cc.sweep.engine)
  stamp = _stamp(cc, engine_name)
  if (out / STAMP).exists():
    old = json.loads((out / STAMP).read_text())
    if {k: old.get(k) for k in stamp} != stamp:
      raise ConfigError(f"{out} holds a clutter run of another file or engine; use another "
                        "--out directory, or delete it to start over")
  (out / STAMP).write_text(json.dumps({**stamp, "config": cc.source}, indent=1))
  world = World(cc)
  # even when quiet: rounds the run would otherwise have trusted are being run again
  st = resume(world, rounds, lambda msg: print(msg, file=sys.stderr))
  engines: dict = {}
  t0 = last = time.perf_counter()

  def keep(rows, st: State) -> None:  # after each round: its trials, then the shelves after it
    nonlocal last
    r, now = st.round - 1, time.perf_counter()
    seconds_path(rounds, r).write_text(f"{now - last:.3f}\n")
    last = now
    if rows is not None:
      tmp = rounds / f".trials_{r:03d}.tmp.parquet"
      rows.to_parquet(tmp, index=False)
      tmp.replace(trials_path(rounds, r))  # whole or absent, and before the round's state
    if not quiet:
      n = 0 if rows is None else int(rows.lead.sum())
      print(f"clutter: round {r}, {n} trials, {int(st.done.sum())} of "
            f"{len(st.done)} scenes ended, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    st.save(state_path(rounds, st.round))  # a round is whole or absent

  play(world, engines, st, engine_name, keep)
  files = [f for r in range(st.round) if (f := trials_path(rounds, r)).exists()]
  df = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True) if files else None
  if df is None:
    raise RuntimeError("no trial ran: the camera found no graspable object on any shelf; "
                       "check [camera] and [shelf] min_points")
  df.to_parquet(out / RESULTS, index=False)
  scenes = scene_table(world, st)
  scenes.to_parquet(out / SCENES, index=False)
  summary = summarize(df, scenes, cc.shelf.lead)
  summary["run_s"] = round(time.perf_counter() - t0, 1)  # this process's
  summary["rounds_s"], summary["rounds_timed"] = rounds_seconds(rounds, st.round)
  (out / SUMMARY).write_text(json.dumps(summary, indent=2))
  if not quiet:
    print(format_table(summary))
  return summary


def scene_table(world: World, st: State):
  """One row per scene and object that stood on its shelf: tried, picked, or why it was left."""
  import pandas as pd
  rows = []
  for s in range(len(st.done)):
    for i, o in enumerate(world.cc.specs):
      if st.status[s, i] == ABSENT:
        continue
      rows.append({"scene": s, "object": o.name, "tries": int(st.tries[s, i]),
                   "picked": bool(st.status[s, i] == PICKED), "left": str(st.left[s, i])})
  return pd.DataFrame(rows)


def show(out, which: str, video: str | None = None) -> dict:
  """Draw one trial of the finished run in ``out``: ``which`` is "SCENE:ROUND[:CONTROLLER]".

  The trial is run again on the C engine from the shelf as its round found it (settled, seen
  and aimed as then), with a log: a figure of the rollout from above (``show_*.png`` in
  ``out``) and, with ``video``, the whole scene with its neighbours as a video and a still at
  the moment the rollout was decided. Returns what happened, beside what the run recorded.
  """
  import pandas as pd
  from mjx_reflex.control import controllers as ctl
  from mjx_reflex.engines import episode as ep
  from mjx_reflex.engines.c_mujoco import CEngine
  from mjx_reflex.report import plots
  out = pathlib.Path(out)
  if not (out / STAMP).exists():
    raise ConfigError(f"{out} holds no clutter run: run mjx-reflex clutter --out {out} first")
  cc = load(json.loads((out / STAMP).read_text())["config"])
  parts = which.split(":")
  try:
    s, r = int(parts[0]), int(parts[1])
  except (ValueError, IndexError):
    raise ConfigError(f"--show {which!r}: give SCENE:ROUND or SCENE:ROUND:CONTROLLER, e.g. 3:1")
  controller = parts[2] if len(parts) > 2 else cc.shelf.lead
  if controller not in cc.sweep.controllers:
    raise ConfigError(f"--show: {controller!r} is not one of {list(cc.sweep.controllers)}")
  world = World(cc)
  rounds = out / "rounds"
  if not (r == 0 or state_path(rounds, r).exists()) or not 0 <= s < cc.shelf.scenes:
    raise ConfigError(f"--show {which!r}: the run in {out} has no round {r} of scene {s}")
  st = _state_at(world, rounds, r)
  pick = None if st.done[s] else plan(world, st, s)
  if pick is None:
    raise ConfigError(f"--show {which!r}: scene {s} had ended before round {r}")
  target, e = pick
  rp = world.rollout_poses(target, st.poses[s], e.target[:2])
  batch = ep.Batch(variant=np.array([ctl.controller_index(controller)], np.int32),
                   dx=np.float32([rp[0, 0]]), dy=np.float32([rp[0, 1]]),
                   yaw=np.float32([2 * math.atan2(rp[0, 6], rp[0, 3])]),
                   key=ep.rollout_keys([s * 1000 + r], cc.shelf.seed),
                   poses=rp[None].astype(np.float32), target=np.array([target], np.int32),
                   **aims(cc, target, [e]))
  res, frames = CEngine(world.scene, log_every=2).run(batch, cc.sweep.cparams, cc.sweep.sensors)
  scene = world.scene_of(target)  # what the drawings show: the target as the scene's object
  one = ep.LogFrame(*(np.asarray(f)[0] for f in frames))
  reason = ep.REASONS[int(res.reason[0])]
  name = cc.specs[target].name
  title = (f"shelf {s}, trial {r}: {controller} on the {name} "
           f"(target {1000 * (rp[0, 0]):+.1f} / {1000 * rp[0, 1]:+.1f} mm off): {reason}")
  path = out / f"show_{s}_{r}_{controller}.png"
  plots.rollout_figure(one, scene, title=title).savefig(path, dpi=150)
  report = {"scene": s, "round": r, "object": name, "controller": controller,
            "reason": reason, "regrasps": int(res.regrasps[0]), "figure": str(path)}
  f = out / RESULTS
  if f.exists():
    df = pd.read_parquet(f)
    row = df[(df.scene == s) & (df["round"] == r) & (df.controller == controller)]
    report["recorded_reason"] = str(row.reason.iloc[0]) if len(row) else None
  if video:
    from mjx_reflex.report import video as vid
    report["video"], report["renderer"] = vid.write(one, scene, video, title=title,
                                                    still=float(res.t_end[0]))
  return report
