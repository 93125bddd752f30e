"""The shelf experiment: scenes with neighbours, their sensing, layouts, and a small clearing run."""

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest

from mjx_reflex.control import controllers as ctl
from mjx_reflex.engines import episode as ep
from mjx_reflex.engines.c_mujoco import CEngine
from mjx_reflex.experiments import shelf as clutter
from mjx_reflex.experiments.config import ConfigError
from mjx_reflex.sim import perception
from mjx_reflex.sim import sensors as sn
from mjx_reflex.sim.objects import get_object
from mjx_reflex.sim.scene import build_scene, initial_qpos, pose_qpos, touching_gripper

# the test shelf pins what these tests were written against (the shelf protocol before the fresh
# test set: two controllers, its seed and density, the perfect segmentation from above)
SMALL = """
[sweep]
name = "small"
extends = "{root}/sweeps/clutter.toml"
controllers = ["baseline", "full"]
[shelf]
objects = ["cup", "can"]
scenes = 1
attempts = 1
settle = 0.1
seed = 20230601
gap = 0.015
width = 0.40
grasp_z = "task"
wall_height = 0.0
[camera]
offset = [-0.15, 0.0, 0.7]
segmentation = "mask"
"""


@pytest.fixture(scope="module")
def shelf_scene():
  return build_scene("cup", neighbours=["can", "coffee"])


def _write(tmp_path, text, name="c.toml"):
  import pathlib
  root = pathlib.Path(__file__).resolve().parents[1]
  p = tmp_path / name
  p.write_text(text.format(root=root))
  return p


def test_one_object_scene_is_unchanged_by_the_neighbour_code():
  sc = build_scene("cup")
  m = sc.model
  assert len(sc.contact_adr) == 2 and len(sc.neighbours) == 0
  # no collision bit 4, and the object's geoms as before: the cylinder meets the table only
  assert not (m.geom_contype & 4).any() and not (m.geom_conaffinity & 4).any()
  assert m.geom_contype[sc.object_geom] == 1 and m.geom_conaffinity[sc.object_geom] == 1


def test_neighbours_collide_through_pairs_mjx_has(shelf_scene):
  from mujoco import mjx
  m = shelf_scene.model
  mjx.put_model(m)  # raises NotImplementedError for a pair MJX lacks (cylinder-box)
  true = shelf_scene.objects_geom
  # no two true geoms of cylinders meet: the cup and the can bump through their capsules
  cyl = [g for g in true if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER]
  assert all(m.geom_contype[g] == 0 for g in cyl)
  assert len(shelf_scene.contact_adr) == 2 * 3


def _shelf_data(sc, nb_xy, hand_away=False):
  """The start pose with each neighbour stood at nb_xy (K, 2) m, the cup at the origin."""
  poses = [[0, 0, sc.obj.com_height, 1, 0, 0, 0]]
  poses += [[x, y, o.com_height, 1, 0, 0, 0] for (x, y), o in zip(nb_xy, sc.neighbours)]
  d = mujoco.MjData(sc.model)
  d.qpos[:] = pose_qpos(sc, poses)
  if hand_away:
    d.qpos[sc.wrist_qpos[0]] = clutter.HAND_AWAY
  mujoco.mj_forward(sc.model, d)
  return d


def test_proximity_sees_a_neighbour(shelf_scene):
  sc = shelf_scene
  sm = sn.SensorModel.from_scene(sc)
  far = _shelf_data(sc, [(-10, 0), (-11, 0)])
  tip = far.site_xpos[sc.tip_sites[0]]
  # the can's side 30 mm beyond the left fingertip's outside (+y), level with it
  y = tip[1] + sc.fingers.tip_radius + 0.03 + get_object("can").size[0] / 2
  near = _shelf_data(sc, [(tip[0], y), (-11, 0)])
  d_far = np.asarray(sn.proximity(sm, sn.kinematics_of(sc, far)))
  d_near = np.asarray(sn.proximity(sm, sn.kinematics_of(sc, near)))
  assert abs(d_near[0] - 0.03) < 0.002 and d_far[0] > 0.1  # l_out reads the can
  # the rays that point away from it do not (r_in, across the hand, may: it passes the left tip)
  np.testing.assert_allclose(d_near[[1, 3, 5, 6]], d_far[[1, 3, 5, 6]], atol=1e-6)


def test_a_fingertip_feels_a_neighbour(shelf_scene):
  sc = shelf_scene
  d = _shelf_data(sc, [(-10, 0), (-11, 0)])
  tip = d.site_xpos[sc.tip_sites[0]].copy()
  # the can's side pressed 1 mm into the left fingertip, from the fingertip's outside
  can = get_object("can")
  r = can.size[0] / 2 + sc.fingers.tip_radius - 0.001
  d = _shelf_data(sc, [(tip[0], tip[1] + r), (-11, 0)])
  reading = sn.read(sn.SensorModel.from_scene(sc), sn.kinematics_of(sc, d), sn.SensorParams())
  assert bool(reading.contact[0]) and not bool(reading.contact[1])
  assert touching_gripper(sc, d)


def test_a_neighbour_hides_what_stands_behind_it(shelf_scene):
  sc = shelf_scene
  cam = perception.Camera(offset=(-0.35, 0.0, 0.1))
  rng = np.random.default_rng(0)
  look = lambda d: perception.points_on(
      perception.look(sc.model, d, cam, np.array([-0.35, 0, 0.1]), np.zeros(3)),
      sc.object_geom, cam, rng).n_points
  alone = look(_shelf_data(sc, [(-10, 0), (-11, 0)], hand_away=True))
  # the bag of coffee between the camera and the cup
  hidden = look(_shelf_data(sc, [(-10, 0), (-0.12, 0.0)], hand_away=True))
  assert alone > 100 and hidden < alone / 4


@pytest.mark.rollouts
@pytest.mark.slow  # half a minute of rollouts
def test_parked_neighbours_leave_a_rollout_as_it_was():
  """A rollout of the shelf scene with every neighbour parked is the one-object rollout."""
  plain, shelf = build_scene("cup"), build_scene("cup", neighbours=["can"])
  b = ep.make_batch([ctl.BASELINE, ctl.FULL], [0.0, 0.0], [0.0, 0.01], [0, 1])
  o1, _ = CEngine(plain).run(b)
  poses = np.zeros((2, 2, 7), np.float32)
  poses[:, 0] = [[0.0, 0.0, plain.obj.com_height, 1, 0, 0, 0], [0.0, 0.01, plain.obj.com_height,
                                                                1, 0, 0, 0]]
  poses[:, 1] = [shelf.neighbour_home[0].tolist() + [1, 0, 0, 0]] * 2
  o2, _ = CEngine(shelf).run(dataclasses.replace(b, poses=poses))
  for f in ("success", "reason", "t_end", "regrasps"):
    np.testing.assert_array_equal(getattr(o1, f), getattr(o2, f))
  assert o2.poses.shape == (2, 2, 7)


def test_batch_refuses_malformed_poses():
  b = ep.make_batch([0], [0.0], [0.0], [0])
  with pytest.raises(ValueError, match="poses"):
    dataclasses.replace(b, poses=np.zeros((1, 7)))


def test_shelf_refuses_bad_values():
  with pytest.raises(ValueError, match="unknown object|known"):
    clutter.Shelf(objects=("cup", "teapot"))
  with pytest.raises(ValueError, match="once"):
    clutter.Shelf(objects=("cup", "cup"))
  with pytest.raises(ValueError, match="per_scene"):
    clutter.Shelf(objects=("cup", "can"), per_scene=3)
  with pytest.raises(ValueError, match="gap"):
    clutter.Shelf(gap=-0.01)
  with pytest.raises(ValueError, match="scenes"):
    clutter.Shelf(scenes=0)


def test_file_refusals(tmp_path):
  bad_lead = SMALL + 'lead = "partial"\n'
  with pytest.raises(ConfigError, match="lead"):
    clutter.load(_write(tmp_path, bad_lead))
  with pytest.raises(ConfigError, match="objects"):
    clutter.load(_write(tmp_path, SMALL.replace('["cup", "can"]', '["cup", 3]')))
  tight = SMALL.replace("attempts = 1", "attempts = 1\ndepth = 0.05").replace(
      "width = 0.40", "width = 0.1")
  # refused when the file is read, before any run writes a thing
  with pytest.raises(ConfigError, match="cannot hold"):
    clutter.load(_write(tmp_path, tight))


def test_layouts_keep_their_gaps_on_the_board():
  cc = clutter.load("sweeps/clutter.toml")
  r = np.array([clutter.footprint(o) for o in cc.specs])
  for s in range(5):
    on, xy, yaw = clutter.layout(cc, s)
    assert on.sum() == len(cc.specs)
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - r[:, None] - r[None]
    assert (gaps[~np.eye(len(r), dtype=bool)] >= cc.shelf.gap - 1e-12).all()
    assert (np.abs(xy[:, 0]) + r <= cc.shelf.depth / 2 + 1e-12).all()
    assert (np.abs(xy[:, 1]) + r <= cc.shelf.width / 2 + 1e-12).all()
    box = [o.shape == "box" for o in cc.specs]
    assert (np.abs(yaw[box]) <= cc.shelf.box_yaw).all()
  a, b = clutter.layout(cc, 3), clutter.layout(cc, 3)
  assert all(np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.rollouts
@pytest.mark.slow  # a clearing run of real rounds, twice: most of two minutes (tests/test_shelf_loop.py checks the resume with a fake engine)
def test_a_small_clearing_run_resumes_and_adds_up(tmp_path):
  path = _write(tmp_path, SMALL)
  out = tmp_path / "run"
  summary = clutter.run(path, out, engine="c", quiet=True)
  import pandas as pd
  df = pd.read_parquet(out / clutter.RESULTS)
  scenes = pd.read_parquet(out / clutter.SCENES)
  lead = df[df.lead]
  # every trial ran both controllers from the same start and target
  assert len(df) == 2 * len(lead) and set(df.controller) == {"baseline", "full"}
  for _, g in df.groupby(["scene", "round"]):
    assert g.err_x.nunique() == 1 and g.object.nunique() == 1
  # one try each: every object was tried once or left for a stated reason, never twice
  assert (scenes.tries <= 1).all()
  assert ((scenes.tries == 1) | (scenes.left != "")).all()
  assert scenes.picked.sum() == lead.success.sum()
  for obj, s in summary["objects"].items():
    for c, r in s["controllers"].items():
      g = df[(df.object == obj) & (df.controller == c)]
      assert r["trials"] == len(g) and r["successes"] == int(g.success.sum())
      assert r["rate_95"][0] <= r["rate"] <= r["rate_95"][1]
  # a rerun resumes from the saved rounds: nothing runs again, the same numbers come out
  again = clutter.run(path, out, engine="c", quiet=True)
  assert again["objects"] == summary["objects"]
  with pytest.raises(ConfigError, match="another file"):
    clutter.run(_write(tmp_path, SMALL.replace("settle = 0.1", "settle = 0.2"), "d.toml"), out,
                engine="c", quiet=True)
  shown = clutter.show(out, "0:0")
  assert shown["reason"] == shown["recorded_reason"]
  assert json.dumps(shown)


def test_a_scenes_static_points_cannot_be_edited_in_place():
  """Scene.object_home feeds every episode model built from it: an in-place edit by one caller
  (the camera's look-at point once) would move another's place target."""
  sc = build_scene("cup", neighbours=["can"])
  for a in (sc.object_home, sc.palm_origin, sc.neighbour_home):
    with pytest.raises(ValueError):
      a[0] = 1.0
