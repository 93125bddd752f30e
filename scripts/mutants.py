"""Mutation testing of the science's code (make mutants): a resumable run and its report.

``run`` tests, with mutmut, the mutants of SCOPE that have no result yet (so a stopped run
resumes where it stopped; ``--only PATTERN`` narrows it further, e.g. to one function).
``files`` runs each survivor again against the whole files of the tests that reach it (mutmut
credits a fixture shared by a module's tests to the first of them only).
``report`` reads mutmut's results under mutants/ (one .meta file per mutated module), prints the
mutants of SCOPE per status and module with the kill rate, and writes mutants/report.md with the
diff of every mutant that was neither killed nor a known equivalent, so that each can be killed by
a new test or found equivalent. It exits 1 when a module's kill rate is below --goal.

An equivalent mutant computes what the code computes, so no test can kill it. ``mark`` records
one in EQUIVALENT (scripts/mutants_equivalent.toml) with the kind of equivalence
(docs/testing.md explains each kind) and the hash mutmut gives its function's source: once the
function changes, the verdict lapses and the mutant counts as a survivor again until it is
read anew. The kill rate is (killed + timed out) / (tested - equivalent): a mutant that outlasts
its timeout would hang make test, which CI stops and fails. The report prints the raw rate too.

``named`` runs the hand-written mutants of NAMED (scripts/mutants_named.toml), bugs that once
passed the whole default suite, each against make test's tests of its files.

usage: python scripts/mutants.py named [--only TEXT ...]
       python scripts/mutants.py run [--jobs N] [--only PATTERN ...] [--retest] [--keep-kills]
       python scripts/mutants.py files [--jobs N] [--only PATTERN ...] [--in FILE ...]
       python scripts/mutants.py report [--goal 0.9]
       python scripts/mutants.py mark KIND NAME ...
"""

import argparse
import fnmatch
import hashlib
import json
import os
import pathlib
import re
import subprocess
import sys
import tomllib

from mutmut.stats import status_by_exit_code

ROOT = pathlib.Path(__file__).resolve().parents[1]
EQUIVALENT = ROOT / "scripts" / "mutants_equivalent.toml"

# What the mutation run covers: the controller and the reflexes whole; of the shelf experiment
# its loop (the target's choice, the rollouts' bookkeeping, the state carried between rounds and
# its resume), and of the sweep runner its chunks and their resume. Left out: configuration
# loading and validation, the shelf's random layout, tables, figures and progress lines, and the
# batch-size heuristics (pyproject.toml's [tool.mutmut] still generates their mutants).
SCOPE = {
  "mjx_reflex.control.controllers": ["*"],
  "mjx_reflex.control.reflexes": ["*"],
  "mjx_reflex.experiments.shelf.config": ["footprint", "ClutterConfig.digest"],
  "mjx_reflex.experiments.shelf.world": ["first_state", "_tilt", "upright_on_board", "State.save", "State.load", "World.__init__", "World.shelf_qpos", "World.settle", "World.rollout_poses", "World.clear_start"],
  "mjx_reflex.experiments.shelf.rounds": ["run", "play_round", "scenes_open", "run_trials", "resume", "plan", "advance", "aims", "_gap", "state_problem", "step_problem", "trials_problem", "state_path", "trials_path"],
  "mjx_reflex.experiments.shelf.report": ["summarize"],
  "mjx_reflex.experiments.grid.sweep": [
    "run_sweep", "finished", "n_chunks", "chunk_path", "_Batches.*", "_gather", "_finish",
    "_frame", "_check_finite", "rerun_nan", "chunk_stamp", "expected_keys", "_stamp_problem",
    "_rows_problem",
    "check_chunk", "read_stamp", "read_chunk", "_bound_stamp", "_wait_for"],
}


def _function(name: str) -> tuple[str, str]:
  """A mutant's module and function (``Class.method`` for a method) from mutmut's mangled name."""
  head, _, _ = name.rpartition("__mutmut_")
  module, _, fn = head.rpartition(".")
  fn = fn[2:] if fn.startswith("x_") else fn[1:].replace("\u01c1", ".").strip(".")
  return module, fn


def in_scope(name: str) -> bool:
  module, fn = _function(name)
  return any(fnmatch.fnmatchcase(fn, pat) for pat in SCOPE.get(module, []))


def results(mutants: pathlib.Path) -> tuple[dict, dict]:
  """(module -> {mutant name: status}, mutant name -> the hash of its function's source)."""
  out, hashes = {}, {}
  for meta in sorted(mutants.rglob("*.py.meta")):
    module = meta.relative_to(mutants).as_posix()[:-len(".py.meta")].replace("/", ".")
    data = json.loads(meta.read_text())
    out[module] = {k: status_by_exit_code[v] for k, v in data["exit_code_by_key"].items()}
    by_fn = data.get("hash_by_function_name", {})
    for k in data["exit_code_by_key"]:
      hashes[k] = by_fn.get(k.rpartition("__mutmut_")[0][len(module) + 1:])
  return out, hashes


def equivalents(path: pathlib.Path | None = None) -> tuple[dict, dict]:
  """(kind -> why, mutant name -> (kind, function hash)) from the equivalents file."""
  path = path or EQUIVALENT
  if not path.exists():
    return {}, {}
  data = tomllib.loads(path.read_text())
  kinds, marked = data.get("kinds", {}), {}
  for name, entry in data.get("mutants", {}).items():
    if entry.get("kind") not in kinds:
      raise ValueError(f"{path.name}: {name} has kind {entry.get('kind')!r}, not one of "
                       f"[kinds]: {', '.join(kinds)}")
    marked[name] = (entry["kind"], entry.get("hash"))
  return kinds, marked


def is_equivalent(name: str, marked: dict, hashes: dict) -> bool:
  """Marked equivalent, and its function unchanged since (a lapsed verdict counts for nothing)."""
  return name in marked and hashes.get(name) is not None and marked[name][1] == hashes[name]


def mark(kind: str, names: list[str]) -> int:
  """Record ``names`` as equivalent mutants of ``kind`` with their functions' current hashes."""
  kinds, marked = equivalents()
  if kind not in kinds:
    print(f"unknown kind {kind!r}: add it to [kinds] in {EQUIVALENT.name} with what makes such "
          f"mutants equivalent (known: {', '.join(kinds)})", file=sys.stderr)
    return 2
  _, hashes = results(ROOT / "mutants")
  unknown = [n for n in names if hashes.get(n) is None]
  if unknown:
    print(f"no such mutant under mutants/ (or no hash for its function): {', '.join(unknown)}",
          file=sys.stderr)
    return 2
  for n in names:
    marked[n] = (kind, hashes[n])
  text = EQUIVALENT.read_text()
  first = re.search(r"^\[mutants", text, re.M)  # the entries follow the header and the kinds
  head = (text[:first.start()] if first else text).rstrip() + "\n\n"
  rows = [f'[mutants."{n}"]\nkind = "{k}"\nhash = "{h}"\n' for n, (k, h) in sorted(marked.items())]
  EQUIVALENT.write_text(head + "\n".join(rows))
  print(f"{len(names)} marked {kind}; {len(marked)} in {EQUIVALENT.name}")
  return 0


def diff(name: str) -> str:
  proc = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=ROOT,
                        capture_output=True, text=True)
  return proc.stdout.strip() or proc.stderr.strip()


def _named(name: str, only: list[str]) -> bool:
  """Whether the mutant's name holds one of ``only`` (every name does when ``only`` is empty)."""
  return not only or any(fnmatch.fnmatchcase(name, f"*{pat}*") for pat in only)


def _pending(name: str, result, only: list[str], retest: bool, settled: set) -> bool:
  """Whether ``run`` tests the mutant: in scope and matching ``only``; without a result (or,
  with ``retest``, not killed); and not ``settled`` (killed by its tests' whole files or marked
  equivalent, its function unchanged: no run of mutmut's can change either)."""
  again = result is None or (retest and status_by_exit_code[result] != "killed")
  return again and in_scope(name) and name not in settled and _named(name, only)


def _settled(mutants: pathlib.Path) -> set:
  """Mutants killed by their tests' whole files or marked equivalent, each while its function
  is as the metas under ``mutants`` record it (mutmut writes them as it generates)."""
  _, hashes = results(mutants)
  marked = equivalents()[1]
  return killed_by_files(hashes) | {k for k in marked if is_equivalent(k, marked, hashes)}


def _keeping_kills(reset):
  """mutmut's reset after test changes, told no test was edited: a test file that only gained
  tests since the last run sends back its functions' survivors and untested mutants, not their
  kills, which the tests that made them still make."""
  return lambda edited_functions, recollected_tests: reset(set(), recollected_tests)


def _fastest_first(tests_by_fn: dict, duration_by_test: dict) -> None:
  """Each function's tests in place, ordered by their measured time, fastest first (a test with
  no time last): mutmut hands a mutant's tests to pytest in the order it holds them, and pytest
  stops at the first failure, so a kill comes after the cheap tests, not after whichever slow
  ones a set happened to put first. A survivor runs them all either way."""
  slow = float("inf")
  for fn, tests in tests_by_fn.items():
    tests_by_fn[fn] = sorted(tests, key=lambda t: (duration_by_test.get(t, slow), t))


def run(jobs: int, only: list[str], retest: bool = False, keep_kills: bool = False) -> int:
  """Test the mutants of SCOPE (and of ``only``, if given) that have no result yet; with
  ``retest``, also those that have one but were not killed (after a new test). ``keep_kills``:
  the test files changed since the last run only gained tests (mutmut otherwise tests again
  every mutant of a function that a changed file's tests reach, kills too)."""
  import mutmut.__main__ as mm
  collect, chosen = mm.collect_source_file_mutation_data, []

  def scoped(*, mutant_names):  # mutmut generates every mutant; this picks which it tests
    mutants, by_path = collect(mutant_names=())
    stats = mm.state()  # loaded by now: mutmut collects its stats before its mutants
    _fastest_first(stats.tests_by_mangled_function_name, stats.duration_by_test)
    settled = _settled(ROOT / "mutants")  # of the functions as generated now, not as before
    keep = [(m, k, None) for m, k, r in mutants if _pending(k, r, only, retest, settled)]
    for m, k, _ in keep:  # mutmut tests only the mutants without a result
      m.exit_code_by_key[k] = None
    if not keep:
      print("every mutant in scope has a result: python scripts/mutants.py report")
      raise SystemExit(0)
    chosen.extend(k for _, k, _ in keep)
    print(f"{len(keep)} mutants to test")
    return keep, by_path

  tests_for = mm.tests_for_mutant_names  # the clean baseline runs only the chosen mutants' tests
  mm.collect_source_file_mutation_data = scoped
  mm.tests_for_mutant_names = lambda names: tests_for(names or chosen)
  if keep_kills:
    mm._reset_results_for_test_changes = _keeping_kills(mm._reset_results_for_test_changes)
  # the mutated copies and the test files' rewritten asserts are compiled once and kept, not in
  # every worker again: the copy of controllers.py alone (51,000 lines) took 4 s to compile
  os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
  sys.dont_write_bytecode = False
  os.chdir(ROOT)
  mm._run((), jobs)
  return 0


RETESTS = "file_retests.json"  # under mutants/: the survivors run again against whole files
PYTEST = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:randomly", "-p", "no:cacheprovider",
          "--tb=line", "-m", "not slow and not rollouts"]


def _files_of(name: str, tests_by_fn: dict) -> list[str]:
  """The test files that hold a test reaching the mutant's function."""
  tests = tests_by_fn.get(name.rpartition("__mutmut_")[0], [])
  return sorted({t.partition("::")[0] for t in tests})


def _pytest(mutant: str, files: list[str], timeout: float) -> int:
  """Exit code of the default tests of ``files`` against ``mutant`` (the mutated copy under
  mutants/ is imported; "" runs the code as it is); -1 if they outlast ``timeout`` s."""
  env = {**os.environ, "MUTANT_UNDER_TEST": mutant, "PYTHONPATH": str(ROOT / "mutants")}
  env.pop("PYTHONDONTWRITEBYTECODE", None)
  try:
    return subprocess.run(PYTEST + files, cwd=ROOT / "mutants", env=env, timeout=timeout,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
  except subprocess.TimeoutExpired:
    return -1


def retest_files(jobs: int, only: list[str] = (), cap: float = 60.0, within: list[str] = (),
                 untested: bool = False) -> int:
  """Run every survivor in scope again against the whole test files of the tests that reach its
  function, and record the outcome in mutants/file_retests.json (the report counts a mutant
  these kill as killed). mutmut runs a mutant only against the tests that reached its function
  while it counted them, and a fixture shared by a module reaches it in the first test only;
  a file holds the tests that share its fixtures. Each file must pass on the code as it is
  first, and a file whose default tests take longer than ``cap`` s is left out (mutmut has run
  its reaching tests one by one already). A mutant that makes a loop spin is stopped after ten
  times its files' own time (at least a minute) and counts as surviving. Entries carry the
  hashes of the function and of the files, so a survivor is retested once either has changed.
  ``within`` narrows each survivor's files to those named (a mutant killed by some of make test's
  files is killed by make test; one that survives them may still be killed by the others).
  ``untested``: the mutants mutmut has not tested yet are tried too (with ``within``, a file
  whose tests fail at once is a cheaper first pass than mutmut's run of every reaching test;
  what survives it is left to mutmut, untested as before)."""
  import time
  from concurrent.futures import ThreadPoolExecutor
  found, hashes = results(ROOT / "mutants")
  stats = json.loads((ROOT / "mutants" / "mutmut-stats.json").read_text())
  tests_by_fn = stats["tests_by_mangled_function_name"]
  path = ROOT / "mutants" / RETESTS
  done = json.loads(path.read_text()) if path.exists() else {}
  def tests_hash(k):  # a retest is stale once its function or one of its files has changed
    h = hashlib.sha256()
    for f in _files_of(k, tests_by_fn):
      h.update(f.encode() + (ROOT / "mutants" / f).read_bytes())
    return h.hexdigest()[:12]

  marked = equivalents()[1]  # read once, not once a mutant
  def due(k: str, st: str) -> bool:  # a survivor (or untested) not retested as it now is
    tried = done.get(k, {})
    return (in_scope(k) and st not in ("killed", "skipped") and (untested or st != "not checked")
            and not is_equivalent(k, marked, hashes) and bool(_files_of(k, tests_by_fn))
            and (tried.get("hash"), tried.get("tests")) != (hashes.get(k), tests_hash(k))
            and _named(k, only))

  todo = [k for r in found.values() for k, st in r.items() if due(k, st)]
  print(f"{len(todo)} {'mutants' if untested else 'survivors'} to run against their tests' "
        "whole files")
  files_of = lambda k: [f for f in _files_of(k, tests_by_fn) if not within or f in within]
  usable, took = {}, {}
  for f in sorted({f for k in todo for f in files_of(k)}):
    t0 = time.perf_counter()
    rc = _pytest("", [f], 10 * cap)
    took[f] = time.perf_counter() - t0
    usable[f] = rc == 0 and took[f] <= cap
    print(f"  {f}: {'used' if usable[f] else 'left out'} (exit {rc} in {took[f]:.0f} s without "
          "a mutant)")

  def one(k):
    files = [f for f in files_of(k) if usable[f]]
    limit = max(60.0, 10 * sum(took[f] for f in files))
    return k, files, (_pytest(k, files, limit) if files else None)

  with ThreadPoolExecutor(jobs) as pool:
    for i, (k, files, rc) in enumerate(pool.map(one, todo), 1):
      if rc is not None and not (within and rc in (0, -1)):  # a survivor of some files only
        done[k] = {"hash": hashes.get(k), "tests": tests_hash(k), "exit": rc, "files": files}
        path.write_text(json.dumps(done, indent=1))  # a stopped retest keeps what it learned
      if i % 20 == 0 or i == len(todo):
        print(f"{i}/{len(todo)}: {sum(v['exit'] not in (0, -1) for v in done.values())} "
              "killed by whole files so far")
  return 0


def killed_by_files(hashes: dict) -> set:
  """Mutants whose whole-file retest failed, their function unchanged since."""
  path = ROOT / "mutants" / RETESTS
  done = json.loads(path.read_text()) if path.exists() else {}
  return {k for k, v in done.items() if v["exit"] not in (0, -1) and v["hash"] == hashes.get(k)}


def report(goal: float) -> int:
  """Print the kill rate of SCOPE per module; write every unexplained survivor's diff to
  mutants/report.md."""
  found, hashes = results(ROOT / "mutants")
  _, marked = equivalents()
  by_files = killed_by_files(hashes)

  def status(k, s):  # a whole-file kill or an equivalence needs no result of mutmut's
    if s in ("killed", "skipped"):
      return s
    return "killed" if k in by_files else "equivalent" if is_equivalent(k, marked, hashes) else s

  res = {}
  for module, r in found.items():
    r = {k: status(k, s) for k, s in r.items() if in_scope(k)}
    if r:
      res[module] = r
  if not res:
    print("no mutation results under mutants/: run make mutants", file=sys.stderr)
    return 2
  statuses = sorted({s for r in res.values() for s in r.values()})
  print(f"{'module':<32} " + " ".join(f"{s:>11}" for s in statuses) + "   kill rate   raw")
  short, untested = [], 0
  lines = ["# Mutants not killed and not known to be equivalent\n"]
  for module, r in res.items():
    n = {s: sum(v == s for v in r.values()) for s in statuses}
    untested += n.get("not checked", 0)
    tried = sum(c for s, c in n.items() if s not in ("not checked", "skipped"))
    killable = tried - n.get("equivalent", 0)
    # a mutant that outlasts its timeout hangs make test, which CI stops and fails: detected
    found = n.get("killed", 0) + n.get("timeout", 0)
    rate = found / killable if killable else float("nan")
    raw = found / tried if tried else float("nan")
    print(f"{module:<32} " + " ".join(f"{n[s]:>11}" for s in statuses)
          + f"   {rate:9.1%}   {raw:5.1%}")
    if not rate >= goal:
      short.append(module)
    for name, status in r.items():
      if status not in ("killed", "not checked", "skipped", "equivalent"):
        lapsed = (" (marked equivalent, but its function has changed since)"
                  if name in marked else "")
        lines += [f"## {name}: {status}{lapsed}\n", "```diff", diff(name), "```\n"]
  (ROOT / "mutants" / "report.md").write_text("\n".join(lines))
  print(f"survivors and their diffs: {ROOT / 'mutants' / 'report.md'}")
  named = _named_results()
  if untested:
    print(f"{untested} mutants in scope not tested yet: make mutants resumes", file=sys.stderr)
  if short:
    print(f"below the goal of {goal:.0%}: {', '.join(short)}", file=sys.stderr)
  return 1 if short or untested or named else 0


NAMED = ROOT / "scripts" / "mutants_named.toml"
NAMED_RESULTS = "named.json"  # under mutants/: each hand-written mutant's outcome
COPIED = ["mjx_reflex", "tests", "sweeps", "docs", "scripts", "pyproject.toml", "README.md",
          "BENCHMARKS.md", "Makefile"]


def named_mutants(path: pathlib.Path = NAMED, check: bool = True) -> list[dict]:
  """The hand-written mutants of ``path``; with ``check``, each checked to apply: its ``old``
  text occurs exactly once in its file."""
  found = tomllib.loads(path.read_text())["mutant"]
  for m in found if check else ():
    n = (ROOT / m["file"]).read_text().count(m["old"])
    if n != 1:
      raise SystemExit(f"{path.name}: the mutant '{m['what']}' expects its old text once in "
                       f"{m['file']}, found it {n} times: bring the entry up to the code")
  return found


def apply_named(m: dict, where: pathlib.Path) -> None:
  """Write the project's files into ``where`` with the mutant ``m`` applied."""
  import shutil
  for name in COPIED:
    src = ROOT / name
    (shutil.copytree(src, where / name, ignore=shutil.ignore_patterns("__pycache__"))
     if src.is_dir() else shutil.copy2(src, where / name))
  f = where / m["file"]
  f.write_text(f.read_text().replace(m["old"], m["new"], 1))


def run_named(only: list[str] = ()) -> int:
  """Run make test's tests of each hand-written mutant's files against it; 1 if any passes."""
  import tempfile
  import time
  survived = []
  path = ROOT / "mutants" / NAMED_RESULTS
  path.parent.mkdir(exist_ok=True)
  # a narrowed run adds to the last whole run's outcomes; a whole run starts afresh
  done = json.loads(path.read_text()) if only and path.exists() else {}
  for m in named_mutants():
    if only and not any(pat in m["what"] for pat in only):
      continue
    with tempfile.TemporaryDirectory(prefix="mutant_") as tmp:
      where = pathlib.Path(tmp)
      apply_named(m, where)
      # the copy comes first on the path, before the editable install of the project itself
      env = {**os.environ, "PYTHONPATH": str(where)}
      t0 = time.perf_counter()
      rc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                           "--tb=no", *m["tests"]], cwd=where, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    said = "killed" if rc == 1 else "SURVIVED" if rc == 0 else f"error (pytest exit {rc})"
    print(f"{said:>8} in {time.perf_counter() - t0:4.0f} s: {m['what']}")
    if rc != 1:
      survived.append(m["what"])
    done[m["what"]] = said
    path.write_text(json.dumps(done, indent=1))
  if survived:
    print(f"{len(survived)} hand-written mutant(s) not killed: add a test that fails on each",
          file=sys.stderr)
  return 1 if survived else 0


def _named_results() -> list[str]:
  """Print how many hand-written mutants the last ``named`` run killed; return those it did
  not (or did not run)."""
  path = ROOT / "mutants" / NAMED_RESULTS
  done = json.loads(path.read_text()) if path.exists() else {}
  found = [m["what"] for m in named_mutants(check=False)]
  left = [w for w in found if done.get(w) != "killed"]
  print(f"hand-written mutants (scripts/mutants_named.toml): {len(found) - len(left)} of "
        f"{len(found)} killed")
  for w in left:
    print(f"  not killed: {w} ({done.get(w, 'not run: python scripts/mutants.py named')})",
          file=sys.stderr)
  return left


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  sub = ap.add_subparsers(dest="cmd", required=True)
  r = sub.add_parser("run", help="test the mutants in scope that have no result yet")
  r.add_argument("--jobs", type=int, default=os.cpu_count(), help="mutants tested at once")
  r.add_argument("--only", nargs="+", default=[], metavar="PATTERN",
                 help="only mutants whose name holds one of these (e.g. controllers.x_next_phase)")
  r.add_argument("--retest", action="store_true",
                 help="test again the mutants in scope that survived (after new tests)")
  r.add_argument("--keep-kills", action="store_true",
                 help="the test files changed since the last run only gained tests: keep kills")
  f = sub.add_parser("files", help="run the survivors against their tests' whole files")
  f.add_argument("--jobs", type=int, default=os.cpu_count(), help="mutants tested at once")
  f.add_argument("--only", nargs="+", default=[], metavar="PATTERN",
                 help="only survivors whose name holds one of these")
  f.add_argument("--cap", type=float, default=60.0,
                 help="leave out test files whose default tests take longer, s")
  f.add_argument("--untested", action="store_true",
                 help="also the mutants mutmut has not tested yet (best with --in)")
  f.add_argument("--in", dest="within", nargs="+", default=[], metavar="FILE",
                 help="only these test files (e.g. tests/test_phases.py)")
  p = sub.add_parser("report", help="the kill rate per module and the survivors")
  p.add_argument("--goal", type=float, default=0.9, help="the kill rate each module must reach")
  m = sub.add_parser("mark", help="record mutants as equivalent (scripts/mutants_equivalent.toml)")
  m.add_argument("kind", help="the kind of equivalence, one of the file's [kinds]")
  m.add_argument("names", nargs="+", metavar="NAME", help="mutant names, as the report gives them")
  n = sub.add_parser("named", help="the hand-written mutants of scripts/mutants_named.toml")
  n.add_argument("--only", nargs="+", default=[], metavar="TEXT",
                 help="only the mutants whose description holds one of these")
  args = ap.parse_args(argv)
  if args.cmd == "named":
    return run_named(args.only)
  if args.cmd == "run":
    return run(args.jobs, args.only, args.retest, args.keep_kills)
  if args.cmd == "files":
    return retest_files(args.jobs, args.only, args.cap, args.within, args.untested)
  return report(args.goal) if args.cmd == "report" else mark(args.kind, args.names)


if __name__ == "__main__":
  raise SystemExit(main())
