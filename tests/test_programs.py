"""Programs kept on disk (engines/programs.py): the first process exports, a later one loads
the same program and gets the same bits, and anything that shapes a program makes another key."""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_reflex.engines import programs


class Out(NamedTuple):
  total: jax.Array
  scaled: jax.Array


@dataclasses.dataclass
class TinyScene:
  model: mujoco.MjModel
  gain: float


def _scene(gain=2.0):
  return TinyScene(mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>"), gain)


def _fn(x, p):
  return Out(total=jnp.sum(jnp.sin(x) * p["w"]), scaled=x * p["w"])


ARGS = (jnp.linspace(0.0, 1.0, 5), {"w": jnp.float32(3.0)})


@pytest.fixture
def folder(tmp_path, monkeypatch):
  monkeypatch.setenv("MJX_REFLEX_PROGRAMS", str(tmp_path))
  return tmp_path


def test_a_second_process_loads_the_program_and_gets_the_same_bits(folder):
  first = programs.Saved(_fn, _scene(), {"slots": None}, "t")
  a = first(*ARGS)
  assert (first.exported, first.loaded) == (1, 0) and len(list(folder.glob("t-*.jax"))) == 1
  first(*ARGS)
  assert first.exported == 1  # one trace a process
  again = programs.Saved(_fn, _scene(), {"slots": None}, "t")  # as a new process would
  b = again(*ARGS)
  assert (again.exported, again.loaded) == (0, 1)
  assert isinstance(b, Out)
  np.testing.assert_array_equal(a.total, b.total)
  np.testing.assert_array_equal(a.scaled, b.scaled)
  np.testing.assert_array_equal(b.scaled, _fn(*ARGS).scaled)
  compiled = again.lower(*ARGS).compile()
  np.testing.assert_array_equal(compiled(*ARGS).total, a.total)
  assert compiled.memory_analysis() is not None


def test_what_shapes_a_program_makes_another_key():
  key = programs.program_key(_scene(), {"slots": None}, ARGS)
  assert programs.program_key(_scene(), {"slots": None}, ARGS) == key
  assert programs.program_key(_scene(), {"slots": 8}, ARGS) != key  # a setting
  assert programs.program_key(_scene(3.0), {"slots": None}, ARGS) != key  # the scene
  longer = (jnp.linspace(0.0, 1.0, 6), ARGS[1])
  assert programs.program_key(_scene(), {"slots": None}, longer) != key  # a shape
  wide = (ARGS[0], {"w": jnp.float32(3.0), "b": jnp.float32(0.0)})
  assert programs.program_key(_scene(), {"slots": None}, wide) != key  # the tree


def test_a_torn_file_is_traced_again_and_replaced(folder):
  programs.Saved(_fn, _scene(), {}, "t")(*ARGS)
  (path,) = folder.glob("t-*.jax")
  path.write_bytes(b"not a program")
  again = programs.Saved(_fn, _scene(), {}, "t")
  np.testing.assert_array_equal(again(*ARGS).scaled, _fn(*ARGS).scaled)
  assert again.exported == 1 and path.stat().st_size > 100


def test_an_empty_folder_setting_saves_nothing(tmp_path, monkeypatch):
  monkeypatch.setenv("MJX_REFLEX_PROGRAMS", "")
  assert programs.folder() is None
  saved = programs.Saved(_fn, _scene(), {}, "t")
  saved(*ARGS)
  assert saved.exported == 1 and not list(tmp_path.iterdir())


def test_the_sources_key_follows_the_engines_code_but_not_autos_choice(tmp_path, monkeypatch):
  """A program's (and the agreement cache's) sources key changes with any file a rollout follows
  from, and not with engines/choice.py, whose measured priors change with each GPU run."""
  import shutil
  for layer in programs._LAYERS:
    shutil.copytree(programs._PACKAGE / layer, tmp_path / layer)
  monkeypatch.setattr(programs, "_PACKAGE", tmp_path)

  def digest():
    monkeypatch.setattr(programs, "_sources_digest", None)
    return programs.sources_digest()
  first = digest()
  (tmp_path / "engines" / "choice.py").write_text("PRIOR_MJX = 1.0\n")
  assert digest() == first
  with open(tmp_path / "engines" / "slots.py", "a") as f:
    f.write("# another line\n")
  assert digest() != first
