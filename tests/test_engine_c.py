"""The C MuJoCo engine: same interface and outcomes as MJX's, deterministic at any thread count."""

import jax
import numpy as np
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.c_mujoco import CEngine
from mjx_reflex.sim.scene import build_scene

# whole rollouts on an engine (make mutants leaves them out: docs/testing.md)
pytestmark = pytest.mark.rollouts

# the same cells as tests/test_rollout.py, where MJX and C MuJoCo agree (BENCHMARKS.md)
CASES = [("baseline", 0.0, 0.0), ("partial", 0.0, 0.0), ("full", 0.0, 0.0),
         ("baseline", 0.0, -50.0), ("full", 0.0, -50.0)]


def _batch(cases):
  return ep.make_batch([ctl.controller_index(c) for c, _, _ in cases],
                       [dx / 1000 for _, dx, _ in cases], [dy / 1000 for _, _, dy in cases],
                       [0] * len(cases))


@pytest.fixture(scope="module")
def scene():
  return build_scene("cup")


@pytest.fixture(scope="module")
def result(scene):
  return CEngine(scene, log_every=10).run(_batch(CASES))


def test_outcomes_match_the_physical_expectations(result):
  out, _ = result
  assert out.success[:3].all(), [ep.REASONS[r] for r in out.reason]
  assert not out.success[3]
  assert out.success[4]
  assert not out.nan.any()


def test_what_the_object_did_follows_its_logged_pose(result):
  """The outcome's motion and its measures agree with the logged trajectory of the object: a
  success lifted it (and rose as far as the log shows), and the baseline's miss beside the
  nominal spot moved it less than the pushes the motion names."""
  out, frames = result
  rise = frames.obj[..., 2].max(1) - frames.obj[:, 0, 2]
  shift = np.linalg.norm(frames.obj[..., :2] - frames.obj[:, :1, :2], axis=-1).max(1)
  for i in np.flatnonzero(out.success):
    assert ep.MOTIONS[out.motion[i]] == "lifted"
    assert out.max_rise[i] == pytest.approx(rise[i], abs=0.01)  # the log is every 10th tick
  assert out.max_shift[3] == pytest.approx(shift[3], abs=0.005)
  assert (ep.MOTIONS[out.motion[3]] in ("still", "pushed")) == (out.max_rise[3] <= ep.LIFT_RISE)


def test_the_planners_grasp_height_and_width_reach_the_hand(scene):
  """A rollout told to grasp 12 mm higher (Batch.dz) holds its fingertips 12 mm higher through
  the approach; the baseline told the cup is 20 mm narrower (Batch.width) opens 10 mm less a
  side. The first 0.3 s only (the approach), in a batch of the module's shape, whose programs
  are then compiled already."""
  import dataclasses
  base = _batch(CASES)  # baseline and full at the nominal cell first
  told = dataclasses.replace(base, dz=np.float32([0.012, 0, 0.012, 0, 0]),
                             width=np.float32([0.045, 0, 0, 0, 0]))
  eng = CEngine(scene, log_every=5)
  ticks = int(round(0.3 / scene.timing.control_dt))
  (_, a), (_, b) = eng.run(base, ticks=ticks), eng.run(told, ticks=ticks)
  a, b = (jax.tree.map(lambda x: x[[0, 2]], f) for f in (a, b))  # baseline, full
  late = slice(-10, None)  # the last frames of the approach: the hand has settled at its height
  np.testing.assert_allclose(b.tips[:, late, :, 2] - a.tips[:, late, :, 2], 0.012, atol=1.5e-3)
  gap = lambda f, i: np.abs(f.tips[i, late, 0, 1] - f.tips[i, late, 1, 1]).mean()
  assert gap(a, 0) - gap(b, 0) == pytest.approx(0.020, abs=2e-3)  # the baseline, 10 mm a side
  assert gap(b, 1) == pytest.approx(gap(a, 1), abs=1e-4)  # the reflex hand keeps its open pose


def test_stopping_when_decided_or_keeping_whole_data_changes_no_outcome(scene, result):
  """The engine stops each rollout once it is decided; with a log it runs the whole horizon:
  every outcome field agrees, bit for bit, and the decided rollouts ended early. The early run
  keeps each simulation's whole MjData, the logged one states only: that changes no bit
  either."""
  early, _ = CEngine(scene).run(_batch(CASES), whole_data=True)
  full, _ = result
  for name in ("success", "reason", "regrasps", "t_trigger", "t_success", "t_end", "peak_force",
               "final_phase", "motion", "max_shift", "max_rise", "max_tilt"):
    np.testing.assert_array_equal(getattr(early, name), getattr(full, name), err_msg=name)
  assert (early.t_end < scene.timing.horizon).all()


def test_log_has_the_mjx_engine_layout(scene, result):
  _, frames = result
  n_frames = -(-scene.n_ticks // 10)
  assert frames.t.shape == (len(CASES), n_frames)
  assert frames.tips.shape == (len(CASES), n_frames, 2, 3)
  # time advances by 10 control ticks a frame
  np.testing.assert_allclose(np.diff(frames.t[0]), 10 * scene.timing.control_dt, atol=1e-5)


@pytest.mark.slow  # a batch at two more thread counts (the CI golden checks every bit at the default)
def test_bit_identical_at_any_thread_count(scene):
  cases = CASES[:3]
  one = CEngine(scene, nthread=1).run(_batch(cases))[0]
  two = CEngine(scene, nthread=2).run(_batch(cases))[0]
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two)):
    assert np.array_equal(a, b, equal_nan=True)


@pytest.mark.slow  # each case run again alone
def test_batch_equals_one_by_one(scene, result):
  out, _ = result
  eng = CEngine(scene)
  for i in (0, 4):
    single = eng.run(_batch([CASES[i]]))[0]
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(single)):
      assert np.array_equal(a[i:i + 1], b, equal_nan=True), CASES[i]


@pytest.mark.slow  # a whole rollout of the paper's scene, compiled for a batch of one
def test_show_draws_one_rollout(tmp_path, capsys):
  import json
  import pathlib
  from mjx_reflex import cli
  root = pathlib.Path(__file__).resolve().parents[1]
  out = tmp_path / "full.png"
  rc = cli.main(["show", str(root / "sweeps" / "paper_grid.toml"), "--controller", "full",
                 "--cell", "0,-50", "--engine", "c", "--out", str(out)])
  assert rc == 0
  report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
  assert report["success"] and report["reason"] == "success"
  assert out.stat().st_size > 10_000


def test_show_refuses_unknown_controller_and_bad_cell(capsys):
  import pathlib
  from mjx_reflex import cli
  root = pathlib.Path(__file__).resolve().parents[1]
  cfg = str(root / "sweeps" / "paper_grid.toml")
  assert cli.main(["show", cfg, "--controller", "psychic", "--cell", "0,0"]) == 2
  assert "known controllers: baseline, partial, full" in capsys.readouterr().err
  with pytest.raises(SystemExit, match="DX_MM,DY_MM"):
    cli.main(["show", cfg, "--controller", "full", "--cell", "zero"])


@pytest.mark.slow  # a renderer's child process and a rollout's log: most of a minute
def test_show_renders_a_video_on_a_cpu_only_machine(tmp_path):
  """show --video writes a GIF with MuJoCo's renderer where an OpenGL back end exists and with
  matplotlib where none does (forced here by asking for OSMesa, which the renderer's child
  process may or may not find), plus a still frame."""
  import json
  import os
  import pathlib
  import subprocess
  import sys
  from PIL import Image
  root = pathlib.Path(__file__).resolve().parents[1]
  short = tmp_path / "short.toml"
  short.write_text((root / "sweeps" / "paper_grid.toml").read_text() + "\n[timing]\nhorizon = 1.0\n")
  for backend in ("osmesa", None):
    env = dict(os.environ, PYTHONPATH=str(root))
    env.pop("MUJOCO_GL", None)
    if backend:
      env["MUJOCO_GL"] = backend
    out = tmp_path / f"v_{backend}.gif"
    proc = subprocess.run([sys.executable, "-m", "mjx_reflex.cli", "show", str(short),
                           "--controller", "full", "--cell", "0,-50", "--engine", "c",
                           "--out", str(tmp_path / "f.png"), "--video", str(out),
                           "--still", "0.6"], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["renderer"] in ("mujoco-egl", "mujoco-osmesa", "matplotlib")
    gif = Image.open(out)
    assert gif.n_frames >= 25  # 1 s at 30 frames a second
    assert Image.open(out.with_suffix(".png")).size[0] > 300


def test_a_video_renders_a_scene_no_sweep_file_describes(tmp_path):
  """The renderer's child process loads the scene's compiled model (an MJB file beside the
  frames), so any scene renders, not only a sweep file's: here a bowl built in the test, as a
  shelf's scenes are built by the clutter run (its ``--show --video``)."""
  from PIL import Image
  from mjx_reflex.report import video
  from mjx_reflex.sim.scene import build_scene, initial_qpos
  scene = build_scene("bowl")
  n = 8  # 0.25 s at 30 frames a second
  zeros = lambda *shape: np.zeros((n, *shape))
  frames = ep.LogFrame(t=np.linspace(0.0, 0.25, n), phase=np.zeros(n, int), tips=zeros(2, 3),
                       obj=zeros(3), tilt=zeros(), wrist=zeros(3), contact=zeros(2),
                       force=zeros(2, 3), d=zeros(7), regrasps=np.zeros(n, int),
                       qpos=np.stack([initial_qpos(scene, 0.0, 0.01 * i) for i in range(n)]),
                       contact_pos=zeros(2, 3), contact_force=zeros(2, 3))
  path, renderer = video.write(frames, scene, tmp_path / "bowl.gif", title="a bowl", still=0.1)
  assert renderer in ("mujoco-egl", "mujoco-osmesa", "matplotlib")
  assert Image.open(path).n_frames == n
  assert (tmp_path / "bowl.png").exists()


def test_show_refuses_a_video_format_it_cannot_write(tmp_path, capsys):
  import pathlib
  from mjx_reflex import cli
  root = pathlib.Path(__file__).resolve().parents[1]
  assert cli.main(["show", str(root / "sweeps" / "paper_grid.toml"), "--controller", "full",
                   "--cell", "0,0", "--engine", "c", "--out", str(tmp_path / "f.png"),
                   "--video", str(tmp_path / "v.avi")]) == 2
  assert "write a .gif or an .mp4" in capsys.readouterr().err


# the calibrated paper sweep's height and the model's default: most of a minute each (make test-all)
@pytest.mark.parametrize("height", [pytest.param(0.55, marks=pytest.mark.slow),
                                    pytest.param(0.7, marks=pytest.mark.slow)])
def test_the_cup_proxy_holds_every_gripper_contact_on_its_straight_side(height):
  """Through approach, pushes, grasps, re-grasps, lift and place, every contact of a gripper geom
  with the cup's capsule proxy lies on the capsule's straight side, where it is the cylinder:
  the proxy changes nothing there."""
  import dataclasses
  from mjx_reflex.sim.objects import OBJECTS
  from mjx_reflex.sim.scene import Task
  scene = build_scene(dataclasses.replace(OBJECTS["cup"], proxy=True),
                      task=Task(grasp_height=height))
  m = scene.model
  half = m.geom_size[scene.contact_geom][1]
  cases = [("baseline", 0.0, 0.0), ("full", 0.0, -50.0), ("full", -62.5, -62.5),
           ("partial", 12.5, 37.5), ("baseline", -87.5, 0.0), ("full", 25.0, 12.5),
           ("full", -25.0, 62.5), ("baseline", 0.0, 37.5)]
  heights = []

  def audit(b, active):
    for i in np.flatnonzero(active):
      d = b.get_data(int(i))
      axis = d.geom_xmat[scene.object_geom].reshape(3, 3)[:, 2]
      for c in d.contact[:d.ncon]:
        if scene.contact_geom in (c.geom1, c.geom2):
          heights.append(float((c.pos - d.geom_xpos[scene.object_geom]) @ axis))

  out, _ = CEngine(scene).run(_batch(cases), on_tick=audit)
  assert out.success.sum() >= 4 and len(heights) > 1000  # the cases really held the cup
  assert max(abs(h) for h in heights) <= half, (max(heights), min(heights), half)


def test_a_slower_control_rate_holds_each_command_over_more_1khz_steps():
  """At 100 Hz commands (10 substeps) the physics still steps at 1 kHz, and each tick's state is
  exactly ten 1 ms steps of the previous tick's state under that tick's command, held: the
  zero-order hold the bandwidth study's control-rate axis rests on."""
  import mujoco
  from mjx_reflex.sim.scene import Timing
  sc = build_scene("cup", timing=Timing(control_substeps=10))
  m = sc.model
  assert m.opt.timestep == 0.001
  snaps = []
  CEngine(sc).run(_batch([("full", 0.0, 0.0), ("full", 25.0, 0.0)]), ticks=40,
                  on_tick=lambda b, active: snaps.append(b.get_data(1)))
  assert [round(s.time, 6) for s in snaps] == [round(0.01 * (k + 1), 6) for k in range(40)]
  assert np.ptp([s.ctrl for s in snaps], axis=0).max() > 0  # the commands do change tick to tick
  spec = mujoco.mjtState.mjSTATE_INTEGRATION
  state = np.empty(mujoco.mj_stateSize(m, spec))
  for before, after in zip(snaps, snaps[1:]):
    d = mujoco.MjData(m)
    mujoco.mj_getState(m, before, state, spec)
    mujoco.mj_setState(m, d, state, spec)
    d.ctrl[:] = after.ctrl
    for _ in range(10):
      mujoco.mj_step(m, d)
    np.testing.assert_array_equal(d.qpos, after.qpos)


def test_the_video_fallback_outlines_a_mesh_object():
  """The matplotlib video draws the bowl: its outline is the mesh's vertices, as wide as the rim."""
  import mujoco
  from mjx_reflex.report import video
  from mjx_reflex.sim.scene import initial_qpos
  sc = build_scene("bowl")
  d = mujoco.MjData(sc.model)
  d.qpos[:] = initial_qpos(sc, 0.0, 0.0)
  mujoco.mj_kinematics(sc.model, d)
  meshes = [s for s in video._geom_outlines(sc, d) if s[0] == "mesh"]
  assert len(meshes) == 1
  _, pos, mat, verts = meshes[0]
  world = pos + verts @ mat.T
  assert np.ptp(world[:, 1]) == pytest.approx(sc.obj.size[1], rel=0.01)
  assert world[:, 2].min() == pytest.approx(0.0, abs=1e-6)


@pytest.fixture(scope="module")
def pair(scene):
  """An engine, a batch of two full-reflex rollouts and their first 60 ticks run plainly (one
  engine for both kinds of batch: its steps compile once)."""
  eng = CEngine(scene)
  b = ep.make_batch([ctl.FULL, ctl.FULL], [0.0, 0.0], [0.0, 0.0], [0, 0])
  return eng, b, eng.run(b, ticks=60)[0]


@pytest.mark.parametrize("whole_data", [True, False])
def test_a_state_c_mujoco_resets_is_a_non_finite_rollout(pair, whole_data):
  """C MuJoCo resets a simulation whose velocities or accelerations blow up and steps on, every
  number finite: the engine must still report that rollout as non-finite (so the sweep refuses
  it), and leave the others of the batch as they were."""
  import warnings
  eng, b, plain = pair
  sc = eng.scene

  def blow_up(batch, active):
    qvel = batch.bind("qvel")
    if batch.bind("time")[1] > 0.09:  # once, a tenth of a second in
      qvel[1, sc.object_qvel] = 1e12

  with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    out, _ = eng.run(b, ticks=60, on_tick=blow_up, whole_data=whole_data)
  assert list(out.nan) == [False, True] and not out.success[1]
  assert out.reason[1] == ep.UNSTABLE
  for f in ("nan", "reason", "t_end", "peak_force"):
    np.testing.assert_array_equal(getattr(out, f)[0], getattr(plain, f)[0], err_msg=f)
