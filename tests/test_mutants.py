"""The mutation run's scope (scripts/mutants.py): which mutants make mutants tests.

A function renamed or moved out of the scope's lists would silently leave the mutation run, so
every name the scope lists must still be a function of its module, and mutmut's mangled names
must map to the functions they mutate.
"""

import ast
import fnmatch
import importlib.util
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mutants_script", ROOT / "scripts" / "mutants.py")
mutants = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mutants)


def functions(module: str) -> set[str]:
  """The module's functions and methods (``Class.method``), read from its source."""
  tree = ast.parse((ROOT / (module.replace(".", "/") + ".py")).read_text())
  out = set()
  for node in tree.body:
    if isinstance(node, ast.FunctionDef):
      out.add(node.name)
    elif isinstance(node, ast.ClassDef):
      out |= {f"{node.name}.{f.name}" for f in node.body if isinstance(f, ast.FunctionDef)}
  return out


@pytest.mark.parametrize("name, module, function", [
  ("mjx_reflex.control.controllers.x_next_phase__mutmut_10",
   "mjx_reflex.control.controllers", "next_phase"),
  ("mjx_reflex.experiments.clutter.x_run__mutmut_3", "mjx_reflex.experiments.clutter", "run"),
  ("mjx_reflex.experiments.clutter.x__gap__mutmut_12", "mjx_reflex.experiments.clutter", "_gap"),
  ("mjx_reflex.experiments.clutter.x\u01c1World\u01c1settle__mutmut_2",
   "mjx_reflex.experiments.clutter", "World.settle"),
  ("mjx_reflex.experiments.sweep.x\u01c1_Batches\u01c1__init____mutmut_1",
   "mjx_reflex.experiments.sweep", "_Batches.__init__"),
])
def test_a_mangled_mutant_name_maps_to_its_function(name, module, function):
  assert mutants._function(name) == (module, function)


def test_every_function_the_scope_names_exists_and_the_rest_stay_out():
  for module, patterns in mutants.SCOPE.items():
    fns = functions(module)
    for pat in patterns:
      assert any(fnmatch.fnmatchcase(f, pat) for f in fns), f"{module}: no function {pat}"
    chosen = {f for f in fns if any(fnmatch.fnmatchcase(f, p) for p in patterns)}
    for f in fns:
      cls, _, meth = f.rpartition(".")
      mangled = f"x\u01c1{cls}\u01c1{meth}" if cls else f"x_{f}"
      assert mutants.in_scope(f"{module}.{mangled}__mutmut_1") == (f in chosen), f
  # the shelf loop and the sweep's resume are in; the figures and the batch heuristics are out
  assert mutants.in_scope("mjx_reflex.experiments.clutter.x_resume__mutmut_1")
  assert not mutants.in_scope("mjx_reflex.experiments.clutter.x_show__mutmut_1")
  assert mutants.in_scope("mjx_reflex.experiments.sweep.x_read_chunk__mutmut_1")
  assert not mutants.in_scope("mjx_reflex.experiments.sweep.x_auto_batch__mutmut_1")
  assert not mutants.in_scope("mjx_reflex.experiments.config.x_load__mutmut_1")


def test_the_modules_the_workers_fork_from_start_no_jax_backend():
  """mutmut forks every mutant's worker from a server that has imported ``preload_modules``; a
  JAX backend started before a fork leaves the worker without its threads, and it hangs. So
  importing them must start none (the test runs them in a fresh process)."""
  import subprocess
  import sys
  import tomllib
  cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
  assert cfg["process_isolation"] == "forkserver" and cfg["forkserver_warmup"] == "import"
  mods = cfg["preload_modules"]
  assert {"jax", "mjx_reflex.control.controllers", "mjx_reflex.experiments.sweep"} <= set(mods)
  code = ("import importlib, sys\n"
          f"for m in {mods!r}: importlib.import_module(m)\n"
          "from jax._src import xla_bridge\n"
          "print(xla_bridge.backends_are_initialized(), 'mujoco.mjx' in sys.modules)\n")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       check=True).stdout.split()
  assert out == ["False", "False"]
