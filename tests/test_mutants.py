"""The mutation run's scope (scripts/mutants.py): which mutants make mutants tests.

A function renamed or moved out of the scope's lists would silently leave the mutation run, so
every name the scope lists must still be a function of its module, and mutmut's mangled names
must map to the functions they mutate.
"""

import ast
import json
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
  ("mjx_reflex.experiments.shelf.rounds.x_run__mutmut_3", "mjx_reflex.experiments.shelf.rounds", "run"),
  ("mjx_reflex.experiments.shelf.rounds.x__gap__mutmut_12", "mjx_reflex.experiments.shelf.rounds", "_gap"),
  ("mjx_reflex.experiments.shelf.world.x\u01c1World\u01c1settle__mutmut_2",
   "mjx_reflex.experiments.shelf.world", "World.settle"),
  ("mjx_reflex.experiments.grid.sweep.x\u01c1_Batches\u01c1__init____mutmut_1",
   "mjx_reflex.experiments.grid.sweep", "_Batches.__init__"),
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
  assert mutants.in_scope("mjx_reflex.experiments.shelf.rounds.x_resume__mutmut_1")
  assert not mutants.in_scope("mjx_reflex.experiments.shelf.rounds.x_show__mutmut_1")
  assert mutants.in_scope("mjx_reflex.experiments.grid.sweep.x_read_chunk__mutmut_1")
  assert not mutants.in_scope("mjx_reflex.experiments.grid.sweep.x_auto_batch__mutmut_1")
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
  assert {"jax", "mjx_reflex.control.controllers", "mjx_reflex.experiments.grid.sweep"} <= set(mods)
  code = ("import importlib, sys\n"
          f"for m in {mods!r}: importlib.import_module(m)\n"
          "from jax._src import xla_bridge\n"
          "print(xla_bridge.backends_are_initialized(), 'mujoco.mjx' in sys.modules)\n")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       check=True).stdout.split()
  assert out == ["False", "False"]


def test_every_marked_equivalent_names_a_kind_a_scoped_mutant_and_a_hash():
  kinds, marked = mutants.equivalents()
  assert {"clamped_index", "same_axis", "float32_default"} <= set(kinds)
  for name, (kind, h) in marked.items():
    assert kind in kinds and mutants.in_scope(name), name
    assert isinstance(h, str) and len(h) == 12 and int(h, 16) >= 0, name


def test_an_equivalent_of_another_kind_is_refused(tmp_path):
  f = tmp_path / "eq.toml"
  f.write_text('[kinds]\nsame_axis = "x"\n[mutants]\n"m.x_f__mutmut_1" = { kind = "typo", '
               'hash = "0123456789ab" }\n')
  with pytest.raises(ValueError, match="m.x_f__mutmut_1 has kind 'typo', not one of"):
    mutants.equivalents(f)


def test_a_verdict_holds_only_while_its_function_is_unchanged():
  marked = {"m.x_f__mutmut_1": ("same_axis", "aaaaaaaaaaaa")}
  assert mutants.is_equivalent("m.x_f__mutmut_1", marked, {"m.x_f__mutmut_1": "aaaaaaaaaaaa"})
  assert not mutants.is_equivalent("m.x_f__mutmut_1", marked, {"m.x_f__mutmut_1": "bbbbbbbbbbbb"})
  assert not mutants.is_equivalent("m.x_f__mutmut_1", marked, {"m.x_f__mutmut_1": None})
  assert not mutants.is_equivalent("m.x_f__mutmut_2", marked, {"m.x_f__mutmut_2": "aaaaaaaaaaaa"})


def _fake_run(root, codes, hashes):
  """A mutants/ tree of one mutated module, as mutmut leaves it."""
  meta = root / "mutants" / "mjx_reflex" / "control" / "reflexes.py.meta"
  meta.parent.mkdir(parents=True)
  meta.write_text(json.dumps({"exit_code_by_key": codes, "hash_by_function_name": hashes}))


def test_the_report_counts_equivalents_apart_and_lists_the_rest(tmp_path, monkeypatch, capsys):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  # 8 killed (exit code 1), 2 survived (0), 1 timed out (36), 1 not tested yet
  codes = {f"{m}{i}": 1 for i in range(1, 9)} | {f"{m}9": 0, f"{m}10": 0, f"{m}11": 36,
                                                   f"{m}12": None}
  _fake_run(tmp_path, codes, {"x_grasp_success": "aaaaaaaaaaaa"})
  eq = tmp_path / "eq.toml"
  eq.write_text(f'[kinds]\nsame_axis = "x"\n[mutants]\n'
                f'"{m}9" = {{ kind = "same_axis", hash = "aaaaaaaaaaaa" }}\n'
                f'"{m}11" = {{ kind = "same_axis", hash = "bbbbbbbbbbbb" }}\n')
  monkeypatch.setattr(mutants, "ROOT", tmp_path)
  monkeypatch.setattr(mutants, "EQUIVALENT", eq)
  monkeypatch.setattr(mutants, "diff", lambda name: f"diff of {name}")
  assert mutants.report(0.8) == 1  # one mutant is not tested yet
  out = capsys.readouterr().out
  # (killed + timed out) / (tested - equivalent) = (8 + 1) / (11 - 1); raw 9 / 11
  assert "90.0%" in out and "81.8%" in out
  text = (tmp_path / "mutants" / "report.md").read_text()
  assert f"{m}10: survived" in text and f"{m}9:" not in text
  # a verdict whose function changed since lapses: the timed-out mutant is listed, and says so
  assert f"{m}11: timeout (marked equivalent, but its function has changed since)" in text
  (tmp_path / "mutants" / "mjx_reflex" / "control" / "reflexes.py.meta").write_text(
    json.dumps({"exit_code_by_key": codes | {f"{m}12": 1},
                "hash_by_function_name": {"x_grasp_success": "aaaaaaaaaaaa"}}))
  named = [m["what"] for m in mutants.named_mutants(check=False)]
  results = tmp_path / "mutants" / mutants.NAMED_RESULTS
  results.write_text(json.dumps({w: "killed" for w in named[1:]}))
  assert mutants.report(0.8) == 1  # a hand-written mutant has not run
  assert f"not killed: {named[0]} (not run" in capsys.readouterr().err
  results.write_text(json.dumps({w: "killed" for w in named[1:]} | {named[0]: "SURVIVED"}))
  assert mutants.report(0.8) == 1
  assert f"not killed: {named[0]} (SURVIVED)" in capsys.readouterr().err
  results.write_text(json.dumps({w: "killed" for w in named}))
  assert mutants.report(0.8) == 0  # 10 / 11 >= 0.8 with nothing left untested
  assert f"{len(named)} of {len(named)} killed" in capsys.readouterr().out
  assert mutants.report(0.95) == 1  # 10 / 11


def test_a_run_tests_what_has_no_result_and_is_not_settled_already():
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  pend = lambda k, r, only=(), retest=False, settled=(): mutants._pending(k, r, only, retest,
                                                                          set(settled))
  assert pend(f"{m}1", None) and not pend(f"{m}1", 1) and not pend(f"{m}1", 0)
  assert pend(f"{m}1", 0, retest=True) and not pend(f"{m}1", 1, retest=True)
  assert not pend(f"{m}1", None, settled=[f"{m}1"])  # killed by whole files, or equivalent
  assert not pend(f"{m}1", 0, retest=True, settled=[f"{m}1"])
  assert pend(f"{m}1", None, only=["x_grasp_success"]) and not pend(f"{m}1", None, only=["x_fit"])
  assert not pend("mjx_reflex.experiments.shelf.rounds.x_show__mutmut_1", None)  # out of scope


def _one_killed_by_files_one_equivalent(tmp_path, monkeypatch, codes, killed, equivalent):
  """A fake run of grasp_success's mutants (name -> exit code) where ``killed`` failed its
  whole files and ``equivalent`` is marked so, both of the function as it is."""
  _fake_run(tmp_path, codes, {"x_grasp_success": "aaaaaaaaaaaa"})
  (tmp_path / "mutants" / mutants.RETESTS).write_text(json.dumps(
      {killed: {"hash": "aaaaaaaaaaaa", "exit": 1, "files": ["tests/t.py"]}}))
  eq = tmp_path / "eq.toml"
  eq.write_text(f'[kinds]\nsame_axis = "x"\n[mutants]\n'
                f'"{equivalent}" = {{ kind = "same_axis", hash = "aaaaaaaaaaaa" }}\n')
  monkeypatch.setattr(mutants, "ROOT", tmp_path)
  monkeypatch.setattr(mutants, "EQUIVALENT", eq)


def test_a_mutant_is_settled_only_while_its_function_is_as_generated(tmp_path, monkeypatch):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  _one_killed_by_files_one_equivalent(tmp_path, monkeypatch, {f"{m}1": None, f"{m}2": None,
                                                              f"{m}3": None}, f"{m}1", f"{m}2")
  assert mutants._settled(tmp_path / "mutants") == {f"{m}1", f"{m}2"}
  # mutmut generated the mutants of a changed function: neither verdict holds
  _meta = tmp_path / "mutants" / "mjx_reflex" / "control" / "reflexes.py.meta"
  _meta.write_text(json.dumps({"exit_code_by_key": {f"{m}1": None, f"{m}2": None},
                               "hash_by_function_name": {"x_grasp_success": "bbbbbbbbbbbb"}}))
  assert mutants._settled(tmp_path / "mutants") == set()


def test_keeping_kills_resets_as_if_no_test_were_edited():
  calls = []
  reset = mutants._keeping_kills(lambda edited, recollected: calls.append((edited, recollected)))
  reset({"m.x_f", "m.x_g"}, {"tests/t.py::t_new"})
  # mutmut resets every verdict of an edited test's functions, only survivors of the others
  assert calls == [(set(), {"tests/t.py::t_new"})]


def test_a_mutants_tests_run_fastest_first_and_untimed_ones_last():
  tests = {"m.x_f": {"t.py::slow", "t.py::fast", "t.py::untimed", "t.py::mid"}, "m.x_g": []}
  mutants._fastest_first(tests, {"t.py::slow": 12.0, "t.py::fast": 0.1, "t.py::mid": 2.5})
  assert tests == {"m.x_f": ["t.py::fast", "t.py::mid", "t.py::slow", "t.py::untimed"],
                   "m.x_g": []}


def test_a_settled_mutant_without_a_result_counts_as_settled(tmp_path, monkeypatch, capsys):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  # 1 killed by mutmut, 2 by whole files, 3 equivalent, 4 untested: 2 and 3 sent back untested
  codes = {f"{m}1": 1, f"{m}2": None, f"{m}3": None, f"{m}4": None}
  _one_killed_by_files_one_equivalent(tmp_path, monkeypatch, codes, f"{m}2", f"{m}3")
  monkeypatch.setattr(mutants, "diff", lambda name: "")
  assert mutants.report(0.9) == 1
  out, err = capsys.readouterr()
  assert "1 mutants in scope not tested yet" in err  # 4 only
  assert "100.0%" in out  # (1 + 1) / (3 - 1)


def test_mark_records_the_functions_hash(tmp_path, monkeypatch):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  _fake_run(tmp_path, {f"{m}1": 0, f"{m}2": 0}, {"x_grasp_success": "cccccccccccc"})
  eq = tmp_path / "eq.toml"
  eq.write_text('# header kept\n[kinds]\nsame_axis = "x"\n')
  monkeypatch.setattr(mutants, "ROOT", tmp_path)
  monkeypatch.setattr(mutants, "EQUIVALENT", eq)
  assert mutants.mark("same_axis", [f"{m}2"]) == 0
  assert mutants.mark("no_such_kind", [f"{m}1"]) == 2
  assert mutants.mark("same_axis", [f"{m}7"]) == 2  # no such mutant
  text = eq.read_text()
  assert text.startswith("# header kept\n[kinds]")
  assert mutants.equivalents(eq)[1] == {f"{m}2": ("same_axis", "cccccccccccc")}


def test_a_survivor_is_retested_against_the_whole_files_of_its_tests():
  tests = {"mjx_reflex.experiments.shelf.rounds.x_plan": [
      "tests/test_shelf_loop.py::test_a[1]", "tests/test_clutter.py::test_b",
      "tests/test_shelf_loop.py::test_c"]}
  assert mutants._files_of("mjx_reflex.experiments.shelf.rounds.x_plan__mutmut_7", tests) == [
      "tests/test_clutter.py", "tests/test_shelf_loop.py"]
  assert mutants._files_of("mjx_reflex.experiments.shelf.rounds.x_run__mutmut_7", tests) == []


def test_the_report_counts_a_whole_file_kill_while_its_function_is_unchanged(
    tmp_path, monkeypatch, capsys):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  codes = {f"{m}{i}": 1 for i in range(1, 7)} | {f"{m}7": 0, f"{m}8": 0, f"{m}9": 0, f"{m}10": 0}
  _fake_run(tmp_path, codes, {"x_grasp_success": "aaaaaaaaaaaa"})
  # whole files failed on 7 (killed) and on 8 of an older version of the function; 9 passed
  # them, 10 outlasted them
  (tmp_path / "mutants" / mutants.RETESTS).write_text(json.dumps({
      f"{m}7": {"hash": "aaaaaaaaaaaa", "exit": 1, "files": ["tests/t.py"]},
      f"{m}8": {"hash": "bbbbbbbbbbbb", "exit": 1, "files": ["tests/t.py"]},
      f"{m}9": {"hash": "aaaaaaaaaaaa", "exit": 0, "files": ["tests/t.py"]},
      f"{m}10": {"hash": "aaaaaaaaaaaa", "exit": -1, "files": ["tests/t.py"]}}))
  monkeypatch.setattr(mutants, "ROOT", tmp_path)
  monkeypatch.setattr(mutants, "EQUIVALENT", tmp_path / "none.toml")
  monkeypatch.setattr(mutants, "diff", lambda name: "")
  (tmp_path / "mutants" / mutants.NAMED_RESULTS).write_text(json.dumps(
      {n["what"]: "killed" for n in mutants.named_mutants(check=False)}))
  assert mutants.killed_by_files({k: "aaaaaaaaaaaa" for k in codes}) == {f"{m}7"}
  assert mutants.report(0.7) == 0  # 7 of 10
  assert "70.0%" in capsys.readouterr().out
  text = (tmp_path / "mutants" / "report.md").read_text()
  assert all(f"{m}{i}: survived" in text for i in (8, 9, 10)) and f"{m}7:" not in text


def _two_test_files(tmp_path, monkeypatch, codes):
  """A fake run of grasp_success's mutants (name -> exit code) whose function two test files
  (test_a.py, test_b.py) reach; returns their folder."""
  _fake_run(tmp_path, codes, {"x_grasp_success": "aaaaaaaaaaaa"})
  tests = tmp_path / "mutants" / "tests"
  tests.mkdir()
  (tests / "test_a.py").write_text("# a\n")
  (tests / "test_b.py").write_text("# b\n")
  (tmp_path / "mutants" / "mutmut-stats.json").write_text(json.dumps(
      {"tests_by_mangled_function_name": {"mjx_reflex.control.reflexes.x_grasp_success": [
          "tests/test_a.py::t1", "tests/test_b.py::t2"]}}))
  monkeypatch.setattr(mutants, "ROOT", tmp_path)
  monkeypatch.setattr(mutants, "EQUIVALENT", tmp_path / "none.toml")
  return tests


def test_the_whole_file_retest_runs_each_survivor_once_until_its_file_changes(
    tmp_path, monkeypatch):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  tests = _two_test_files(tmp_path, monkeypatch, {f"{m}1": 0, f"{m}2": 1, f"{m}3": 0})
  calls = []

  def fake_pytest(mutant, files, timeout):
    calls.append((mutant, tuple(files)))
    # test_b.py fails without a mutant, so it is left out; mutant 1 fails test_a.py
    return 1 if (not mutant and files == ["tests/test_b.py"]) or mutant == f"{m}1" else 0
  monkeypatch.setattr(mutants, "_pytest", fake_pytest)
  assert mutants.retest_files(1) == 0
  # the survivors 1 and 3 (2 is killed) against the clean file only
  assert sorted(c for c in calls if c[0]) == [(f"{m}1", ("tests/test_a.py",)),
                                              (f"{m}3", ("tests/test_a.py",))]
  done = json.loads((tmp_path / "mutants" / mutants.RETESTS).read_text())
  assert {k: v["exit"] for k, v in done.items()} == {f"{m}1": 1, f"{m}3": 0}
  assert mutants.killed_by_files({f"{m}1": "aaaaaaaaaaaa", f"{m}3": "aaaaaaaaaaaa"}) == {f"{m}1"}
  calls.clear()
  mutants.retest_files(1)
  assert not [c for c in calls if c[0]]  # nothing changed: nothing runs again
  (tests / "test_a.py").write_text("# a, with a new test\n")
  mutants.retest_files(1)
  assert sorted(c[0] for c in calls if c[0]) == [f"{m}1", f"{m}3"]


def test_a_retest_within_some_files_records_its_kills_only(tmp_path, monkeypatch):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  _two_test_files(tmp_path, monkeypatch, {f"{m}1": 0, f"{m}3": 0})
  calls = []

  def fake_pytest(mutant, files, timeout):
    calls.append((mutant, tuple(files)))
    return 1 if mutant == f"{m}1" else 0
  monkeypatch.setattr(mutants, "_pytest", fake_pytest)
  mutants.retest_files(1, within=["tests/test_b.py"])
  assert sorted(c for c in calls if c[0]) == [(f"{m}1", ("tests/test_b.py",)),
                                              (f"{m}3", ("tests/test_b.py",))]
  done = json.loads((tmp_path / "mutants" / mutants.RETESTS).read_text())
  assert {k: v["exit"] for k, v in done.items()} == {f"{m}1": 1}  # 3 survived test_b.py only
  calls.clear()
  mutants.retest_files(1)  # so the whole files still try it
  assert [c for c in calls if c[0]] == [(f"{m}3", ("tests/test_a.py", "tests/test_b.py"))]

def test_an_untested_mutant_is_retested_only_when_asked_and_a_survivor_stays_untested(
    tmp_path, monkeypatch):
  m = "mjx_reflex.control.reflexes.x_grasp_success__mutmut_"
  _two_test_files(tmp_path, monkeypatch, {f"{m}1": None, f"{m}2": None, f"{m}3": 0})
  calls = []

  def fake_pytest(mutant, files, timeout):
    calls.append(mutant)
    return 1 if mutant == f"{m}1" else 0
  monkeypatch.setattr(mutants, "_pytest", fake_pytest)
  mutants.retest_files(1, within=["tests/test_b.py"])
  assert [c for c in calls if c] == [f"{m}3"]  # survivors only, by default
  calls.clear()
  mutants.retest_files(1, within=["tests/test_b.py"], untested=True)
  assert sorted(c for c in calls if c) == [f"{m}1", f"{m}2", f"{m}3"]
  done = json.loads((tmp_path / "mutants" / mutants.RETESTS).read_text())
  assert {k: v["exit"] for k, v in done.items()} == {f"{m}1": 1}  # 2 is left to mutmut
  assert mutants._settled(tmp_path / "mutants") == {f"{m}1"}


# mutmut's own tree (mutants/) holds every function once per mutant: the hand-written mutants'
# texts can only be held to the project's source itself
MUTATED = "__mutmut_" in (ROOT / "mjx_reflex" / "control" / "controllers.py").read_text()
in_source = pytest.mark.skipif(MUTATED, reason="the mutation run's copy of the code")


@in_source
def test_every_hand_written_mutant_applies_once_to_the_code_and_names_its_tests():
  """Each bug of scripts/mutants_named.toml must still be a change of today's code (its old text
  found once in its file), tested by files of make test, and described apart from the rest."""
  found = mutants.named_mutants()
  assert len(found) >= 12 and len({m["what"] for m in found}) == len(found)
  for m in found:
    assert m["old"] != m["new"], m["what"]
    assert m["tests"] and all((ROOT / t).is_file() for t in m["tests"]), m["what"]


def test_a_named_mutant_out_of_step_with_the_code_is_refused(tmp_path):
  f = tmp_path / "named.toml"
  f.write_text('[[mutant]]\nwhat = "gone"\nfile = "mjx_reflex/control/controllers.py"\n'
               'old = "no such text"\nnew = "x"\ntests = ["tests/test_phases.py"]\n')
  with pytest.raises(SystemExit, match="the mutant 'gone' expects its old text once in "
                                       "mjx_reflex/control/controllers.py, found it 0 times"):
    mutants.named_mutants(f)


@in_source
def test_a_named_mutant_changes_its_copy_of_the_project_only(tmp_path):
  m = mutants.named_mutants()[0]
  mutants.apply_named(m, tmp_path)
  changed = (tmp_path / m["file"]).read_text()
  assert changed == (ROOT / m["file"]).read_text().replace(m["old"], m["new"])
  assert (tmp_path / "tests" / "conftest.py").read_text() == (
      ROOT / "tests" / "conftest.py").read_text()
