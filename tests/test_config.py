"""Sweep files: the parameter sections, [object], [vary], replicas, and what they refuse."""

import dataclasses
import math

import pytest

from mjx_reflex.sim.objects import OBJECTS
from mjx_reflex.experiments import config
from mjx_reflex.experiments.config import ConfigError, parse_config

BASE = """
[sweep]
object = "cup"
controllers = ["baseline", "full"]
replicas = 2
[grid]
pitch_mm = 12.5
x_mm = [-50, 50]
y_mm = [-37.5, 37.5]
"""


def test_replicas_are_seeds_and_cannot_be_given_twice():
  cfg = parse_config(BASE)
  assert cfg.seeds == (0, 1) and cfg.replicas == 2
  assert cfg.n_rollouts == 2 * 9 * 7 * 2
  with pytest.raises(ConfigError, match="replicas = N or seeds"):
    parse_config(BASE.replace("replicas = 2", "replicas = 2\nseeds = [0]"))
  for bad in ("replicas = 0", "replicas = 1.5", "replicas = true"):
    with pytest.raises(ConfigError, match="replicas must be"):
      parse_config(BASE.replace("replicas = 2", bad))


def _numeric_keys():
  """(section, key, default) of every number or list of numbers a sweep file may set."""
  out = []
  for section, cls in config.PARAMETER_SECTIONS.items():
    defaults = config.defaults(cls) if section != "object" else dataclasses.asdict(
        OBJECTS["cup"])
    for key in config.SECTIONS[section]:
      d = defaults.get(key)
      if isinstance(d, bool) or isinstance(d, str):
        continue
      if isinstance(d, (int, float, tuple)) or d is None:
        out.append((section, key, d))
  return out


@pytest.mark.parametrize("section, key, default", _numeric_keys())
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_every_numeric_field_refuses_nan_and_infinity_by_name(section, key, default, bad):
  if isinstance(default, int) and not isinstance(default, bool):
    value = bad  # an integer field: a float of any kind is refused
  elif isinstance(default, tuple):
    value = "[" + ", ".join([bad] + [repr(float(v)) for v in default[1:]]) + "]"
  else:
    value = bad
  with pytest.raises(ConfigError, match=rf"\[{section}\].*{key}"):
    parse_config(BASE + f"\n[{section}]\n{key} = {value}\n")


def test_grid_and_sweep_numbers_refuse_nan():
  with pytest.raises(ConfigError, match="pitch_mm must be a finite number"):
    parse_config(BASE.replace("pitch_mm = 12.5", "pitch_mm = nan"))
  with pytest.raises(ConfigError, match="x_mm must be a finite number"):
    parse_config(BASE.replace("x_mm = [-50, 50]", "x_mm = [-inf, 50]"))


def test_object_fields_can_be_overridden():
  cfg = parse_config(BASE + "\n[object]\nmass = 0.073\nfriction = 0.5\nsolref = [0.01, 1.0]\n")
  assert cfg.object.name == "cup" and cfg.object.mass == 0.073 and cfg.object.friction == 0.5
  assert cfg.object.solref == (0.01, 1.0) and cfg.object.size == (0.065, 0.110)
  assert cfg.scene().model.body_mass[cfg.scene().object_body] == pytest.approx(0.073)


def test_a_sweep_file_can_declare_a_new_object():
  cfg = parse_config(BASE.replace('object = "cup"', 'object = "mug"') +
                     '\n[object]\nshape = "cylinder"\nsize = [0.08, 0.095]\nmass = 0.3\n'
                     'friction = 0.4\n')
  assert cfg.object.name == "mug" and cfg.object.radius == pytest.approx(0.04)
  # a new soft, sloped object, its contact parameters as lists
  cfg = parse_config(BASE.replace('object = "cup"', 'object = "tub"') +
                     '\n[object]\nshape = "frustum"\nsize = [0.08, 0.1, 0.07]\nmass = 0.2\n'
                     'friction = 0.4\nsolref = [0.01, 1.0]\ngrip_solref = [0.04, 1.0]\n')
  assert cfg.object.shape == "frustum" and cfg.object.grip_solref == (0.04, 1.0)
  assert cfg.object.solref == (0.01, 1.0) and cfg.scene().proxy == "grip"
  with pytest.raises(ConfigError, match=r"new object must declare \['friction', 'mass'\]"):
    parse_config(BASE.replace('object = "cup"', 'object = "mug"') +
                 '\n[object]\nshape = "cylinder"\nsize = [0.08, 0.095]\n')
  with pytest.raises(ConfigError, match="unknown object 'mug'"):
    parse_config(BASE.replace('object = "cup"', 'object = "mug"'))


@pytest.mark.parametrize("table, message", [
    ("mass = -0.1", "mass must be positive"),
    ("size = [0.3, 0.1]", "gripper encloses at most"),
    ('shape = "cone"', "unknown shape"),
    ("solimp = [0.9, 0.95, 0.001]", "solimp"),
    ("colour = 3", "unknown key"),
    ("proxy = 1", "proxy must be true or false"),
])
def test_bad_object_values_are_refused(table, message):
  with pytest.raises(ConfigError, match=message):
    parse_config(BASE + f"\n[object]\n{table}\n")


def test_hand_and_perturb_sections():
  cfg = parse_config(BASE + "\n[hand]\nfinger_kp = 2.5\ntip_condim = 6\n"
                     "[perturb]\nposition = 0.001\nyaw = 3.14159\n")
  assert cfg.hand.finger_kp == 2.5 and cfg.hand.tip_condim == 6
  assert cfg.perturb.position == 0.001
  with pytest.raises(ConfigError, match="tip_condim must be 3, 4 or 6"):
    parse_config(BASE + "\n[hand]\ntip_condim = 5\n")
  with pytest.raises(ConfigError, match="well inside a grid cell"):
    parse_config(BASE + "\n[perturb]\nposition = 0.01\n")
  with pytest.raises(ConfigError, match="latency .* exceeds timing.max_latency"):
    parse_config(BASE + "\n[sensors]\nlatency = 0.2\n")
  assert parse_config(BASE + "\n[sensors]\nlatency = 0.2\n[timing]\nmax_latency = 0.2\n")


def test_one_at_a_time_design_varies_each_parameter_around_the_base():
  cfg = parse_config(BASE + "\n[vary]\ntask.approach_speed = [0.1, 0.4]\n"
                     "object.mass = [0.05, 0.1, 0.15]\n")
  vs = config.variants(cfg)
  # the base, approach 0.1 (0.4 is the base's), masses 0.05 and 0.15 (0.1 is the base's)
  assert [v.values for v in vs] == [{}, {"task.approach_speed": 0.1}, {"object.mass": 0.05},
                                    {"object.mass": 0.15}]
  assert vs[0].id == "base" and len({v.id for v in vs}) == 4
  assert vs[1].config.task.approach_speed == 0.1 and vs[1].config.object.mass == 0.1
  assert vs[3].config.object.mass == 0.15 and vs[3].config.vary is None
  assert len({v.config.digest() for v in vs}) == 4


def test_grid_design_takes_every_combination_and_quoted_names_work():
  cfg = parse_config(BASE + '\n[vary]\ndesign = "grid"\n"timing.control_substeps" = [3, 30]\n'
                     "task.approach_speed = [0.1, 0.2, 0.4]\n")
  vs = config.variants(cfg)
  assert len(vs) == 6
  assert {(v.config.timing.control_substeps, v.config.task.approach_speed) for v in vs} == {
      (a, b) for a in (3, 30) for b in (0.1, 0.2, 0.4)}


def test_together_design_moves_parameters_in_step():
  cfg = parse_config(BASE + '\n[vary]\ndesign = "together"\nsensors.noise_d = [0.0, 0.002]\n'
                     "sensors.noise_f = [0.0, 0.05]\n")
  assert [(v.config.sensors.noise_d, v.config.sensors.noise_f)
          for v in config.variants(cfg)] == [(0.0, 0.0), (0.002, 0.05)]
  with pytest.raises(ConfigError, match="same number of values"):
    parse_config(BASE + '\n[vary]\ndesign = "together"\nsensors.noise_d = [0.0, 0.002]\n'
                 "sensors.noise_f = [0.05]\n")


def test_the_object_itself_can_be_varied():
  vs = config.variants(parse_config(BASE + '\n[vary]\nsweep.object = ["cup", "apple"]\n'))
  assert [v.config.object.name for v in vs] == ["cup", "apple"]
  # in step, one parameter may repeat a value where another moves
  cfg = parse_config(BASE + '\n[vary]\ndesign = "together"\n"sweep.object" = ["cup", "can", '
                     '"apple"]\n"object.friction" = [0.2, 0.4, 0.4]\n')
  assert [(v.config.object.name, v.config.object.friction)
          for v in config.variants(cfg)] == [("cup", 0.2), ("can", 0.4), ("apple", 0.4)]


@pytest.mark.parametrize("vary, message", [
    ("task.approach_sped = [0.1]", "'task.approach_sped' is not a parameter"),
    ("grid.pitch_mm = [10.0]", "'grid.pitch_mm' is not a parameter"),
    ("speed = [0.1]", "'speed' is not a parameter"),
    ("task.approach_speed = 0.1", "must be a non-empty list"),
    ("task.approach_speed = []", "must be a non-empty list"),
    ("task.approach_speed = [0.1, 0.1]", "lists a value twice"),
    ('design = "together"\ntask.approach_speed = [0.1, 0.1]\ntask.lift_height = [0.05, 0.05]',
     "two steps of design \"together\" set the same values"),
    ('design = "random"\ntask.approach_speed = [0.1]', "design must be one of"),
    ('design = "grid"', "names no parameter"),
    # a bad value is refused before anything runs, naming the variant
    ("task.approach_speed = [0.1, -0.2]", r"variant v002 \(task.approach_speed = -0.2\).*positive"),
    ("reflex.d_des_in = [0.1]", "d_des_in must be < d_thresh_in"),
    ("object.mass = [nan]", "finite"),
    ("timing.control_substeps = [2.5]", "must be an integer"),
])
def test_bad_vary_tables_are_refused_before_anything_runs(vary, message):
  with pytest.raises(ConfigError, match=message):
    parse_config(BASE + f"\n[vary]\n{vary}\n")


def test_base_value_is_the_files_or_the_default():
  cfg = parse_config(BASE + "\n[task]\napproach_speed = 0.2\n")
  assert config.base_value(cfg, "task.approach_speed") == 0.2
  assert config.base_value(cfg, "reflex.k_in") == 12.0
  assert config.base_value(cfg, "controller.stage_time") == [0.15, 0.3, 0.25, 0.3]
  assert config.base_value(cfg, "sweep.object") == "cup"
  assert math.isclose(config.base_value(cfg, "reflex.gamma_a"), math.radians(20))


def test_the_reference_lists_every_key_of_every_section():
  from mjx_reflex import reference
  text = reference.markdown()
  for section, keys in config.SECTIONS.items():
    assert f"**[{section}]**" in text
    for key in keys:
      if key != "...":
        assert f"| `{key}` |" in text, (section, key)
  # and it says what the keys mean, from the dataclasses' own docstrings
  assert "potential-field stiffnesses [N/m]" in text
  assert "whole millimetres" in text


def test_a_file_can_extend_another_and_override_it(tmp_path):
  (tmp_path / "base.toml").write_text(BASE + "\n[task]\napproach_speed = 0.2\ngrasp_height = 0.5\n")
  (tmp_path / "sub").mkdir()
  child = tmp_path / "sub" / "child.toml"
  child.write_text('[sweep]\nname = "child"\nextends = "../base.toml"\nreplicas = 3\n'
                   "[task]\napproach_speed = 0.1\n")
  cfg = config.load_config(child)
  assert cfg.name == "child" and cfg.replicas == 3 and cfg.controllers == ("baseline", "full")
  assert cfg.task.approach_speed == 0.1 and cfg.task.grasp_height == 0.5  # table by table
  assert "extends" not in cfg.raw["sweep"]
  child.write_text('[sweep]\nextends = "missing.toml"\n')
  with pytest.raises(ConfigError, match="no such file"):
    config.load_config(child)
  (tmp_path / "loop.toml").write_text('[sweep]\nextends = "loop.toml"\n')
  with pytest.raises(ConfigError, match="circle"):
    config.load_config(tmp_path / "loop.toml")


def test_the_shipped_study_extends_the_paper_grid():
  import pathlib
  root = pathlib.Path(__file__).resolve().parents[1]
  paper = config.load_config(root / "sweeps" / "paper_grid.toml")
  study = config.load_config(root / "sweeps" / "studies" / "sensitivity.toml")
  assert study.vary is not None and study.vary.design == "one-at-a-time"
  base = config.variants(study)[0].config
  assert (base.x_mm, base.y_mm, base.bounded, base.perturb, base.timing) == (
      paper.x_mm, paper.y_mm, paper.bounded, paper.perturb, paper.timing)
  # the study ran before both calibrations, which it informed: the hand and the reflex opening
  # the grid calibration chose sit at their prior values, and the four numbers of the baseline's
  # calibration at theirs
  import dataclasses
  assert base.hand == dataclasses.replace(paper.hand, tip_friction=1.0) != paper.hand
  assert config.base_value(base, "controller.open_spread") == 0.0
  assert config.base_value(paper, "controller.open_spread") == 0.02
  calibration = config.load_config(root / "sweeps" / "calibration.toml")
  assert set(calibration.vary.names) == {"controller.open_ahead", "controller.overshoot",
                                         "object.friction", "task.grasp_height"}
  prior = {"controller.open_ahead": 0.0, "controller.overshoot": 0.01, "object.friction": 0.35,
           "task.grasp_height": 0.55}
  for name, value in prior.items():
    assert config.base_value(base, name) == value
    assert config.base_value(paper, name) != value


def test_the_digest_is_of_what_a_file_means_not_how_it_says_it():
  plain = parse_config(BASE)
  spelled = parse_config(BASE + "\n[controller]\noverscoot = 1\n".replace("overscoot = 1", "overshoot = 0.01")
                         + "\n[task]\napproach_speed = 0.4\n")
  assert spelled.digest() == plain.digest()  # the defaults, written out
  assert parse_config(BASE.replace("replicas = 2", "replicas = 3")).digest() != plain.digest()
  assert parse_config(BASE + "\n[reflex]\nk_in = 13.0\n").digest() != plain.digest()
  # a field added later leaves the digest of a file that keeps its default as it was (the runs
  # made before it resume), and changes it otherwise
  assert config.ADDED_AT_DEFAULT == (
      ("timing", "cone", "elliptic"), ("timing", "impratio", 10.0),
      ("cparams", "close_at", "tips"), ("cparams", "pull_grip", "squeeze"),
      ("cparams", "pull_depth", 0.005), ("cparams", "empty_close", "regrasp"))
  assert parse_config(BASE + '\n[timing]\ncone = "elliptic"\nimpratio = 10.0\n').digest() == (
      plain.digest())
  # the paper sweep's digest as its runs were stamped: the readings before step 6 written out
  # give the digest the code before those fields gave the file then
  import pathlib
  paper = pathlib.Path(__file__).resolve().parents[1] / "sweeps" / "paper_grid.toml"
  assert config.load_config(paper).digest() == "2e9243867d7adec4"
  before = paper.read_text().replace('close_at = "reach"', 'close_at = "tips"').replace(
      'pull_grip = "surface"', 'pull_grip = "squeeze"').replace(
      'empty_close = "reapproach"', 'empty_close = "regrasp"')
  assert config.parse_config(before, str(paper), paper.parent).digest() == "d30b198665d51415"
  for extra in ('cone = "pyramidal"', "impratio = 1.0"):
    assert parse_config(BASE + f"\n[timing]\n{extra}\n").digest() != plain.digest()
  for extra in ('close_at = "reach"', 'pull_grip = "surface"', "pull_depth = 0.002",
                'empty_close = "reapproach"'):
    assert parse_config(BASE + f"\n[controller]\n{extra}\n").digest() != plain.digest()
  # engine, batch size and name do not change results
  assert parse_config(BASE.replace("[sweep]", '[sweep]\nengine = "mjx"\nbatch_size = 7\n'
                                   'name = "x"')).digest() == plain.digest()


def test_every_shipped_sweep_and_study_file_loads():
  """Each file under sweeps/ parses and, for a study, every variant validates: a file that a
  user would run is never the first to find its own mistake."""
  import pathlib
  root = pathlib.Path(__file__).resolve().parents[1] / "sweeps"
  files = sorted(root.rglob("*.toml"))
  assert len(files) >= 10
  for path in files:
    text = path.read_text()
    if "[shelf]" in text and "[vary]" in text:  # a shelf study: clutter files over [shelf] keys
      from mjx_reflex.experiments.shelf import density as shelf_study
      assert len(shelf_study.check(path)) >= 2, path
      continue
    if "[tune]" in text:  # a tune file (mjx-reflex tune): its base and shelf files load too
      from mjx_reflex.experiments.tuning import search as tune
      assert tune.load(path).space, path
      continue
    if "[shelf]" in text:  # a clutter file: a sweep file plus [shelf] and [camera]
      from mjx_reflex.experiments import shelf as clutter
      assert clutter.load(path).shelf.scenes >= 1, path
      continue
    cfg = config.load_config(path)
    if cfg.vary is not None:
      assert len(config.variants(cfg)) >= 1, path
  objects = config.load_config(root / "studies" / "objects.toml")
  assert [v.config.object.name for v in config.variants(objects)] == [
      "cup", "can", "apple", "bowl", "coffee"]
