"""Process-wide settings the package makes when imported."""

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _flags_after_import(xla_flags):
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  if xla_flags is not None:
    env["XLA_FLAGS"] = xla_flags
  env["PYTHONPATH"] = str(ROOT)
  code = "import os, mjx_reflex; print(os.environ['XLA_FLAGS'])"
  return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        check=True).stdout.strip()


EIGEN = "--xla_cpu_multi_thread_eigen=false"
DETERMINISTIC = "--xla_gpu_deterministic_ops=true"


def test_import_sets_its_xla_flags_and_keeps_user_flags():
  assert _flags_after_import(None).split() == [EIGEN, DETERMINISTIC]
  both = _flags_after_import("--xla_force_host_platform_device_count=2")
  assert both.split() == ["--xla_force_host_platform_device_count=2", EIGEN, DETERMINISTIC]
  # a user who sets a flag either way keeps their choice
  assert _flags_after_import("--xla_cpu_multi_thread_eigen=true").split() == \
      ["--xla_cpu_multi_thread_eigen=true", DETERMINISTIC]
  assert _flags_after_import("--xla_gpu_deterministic_ops=false").split() == \
      ["--xla_gpu_deterministic_ops=false", EIGEN]


def test_gpu_deterministic_ops_reads_the_last_setting(monkeypatch):
  import mjx_reflex
  for flags, want in [("", False), ("--xla_gpu_deterministic_ops=true", True),
                      ("--xla_gpu_deterministic_ops", True),
                      ("--xla_gpu_deterministic_ops=false", False),
                      (f"{DETERMINISTIC} --xla_gpu_deterministic_ops=false", False),
                      (f"--xla_gpu_deterministic_ops=false {EIGEN} {DETERMINISTIC}", True)]:
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert mjx_reflex.gpu_deterministic_ops() is want, flags


def _package_imports() -> dict[str, set[str]]:
  """Each module of mjx_reflex and the package modules it imports (anywhere in its file)."""
  import ast
  pkg = ROOT / "mjx_reflex"
  names = {p.stem for p in pkg.glob("*.py")} - {"__init__"}
  graph = {}
  for name in names:
    tree = ast.parse((pkg / f"{name}.py").read_text())
    deps = set()
    for node in ast.walk(tree):
      if isinstance(node, ast.ImportFrom) and node.module:
        if node.module == "mjx_reflex":
          deps |= {a.name for a in node.names if a.name in names}
        elif node.module.startswith("mjx_reflex."):
          deps.add(node.module.split(".")[1])
      elif isinstance(node, ast.Import):
        deps |= {a.name.split(".")[1] for a in node.names
                 if a.name.startswith("mjx_reflex.") and a.name.split(".")[1] in names}
    graph[name] = deps - {name}
  return graph


def test_no_module_imports_one_that_imports_it_back():
  """The package reads top-down: its import graph has no cycle, however long."""
  graph = _package_imports()
  assert {"config", "areas", "summary", "sweep", "study", "plots"} <= set(graph)
  state = {}

  def visit(node, path):
    state[node] = "open"
    for dep in sorted(graph[node]):
      if state.get(dep) == "open":
        raise AssertionError("import cycle: " + " -> ".join(path + [node, dep]))
      if dep not in state:
        visit(dep, path + [node])
    state[node] = "done"

  for node in sorted(graph):
    if node not in state:
      visit(node, [])
  # the layers a newcomer reads upward: the physics and reflexes know nothing of sweeps or plots
  for low in ("objects", "scene", "sensors", "reflexes", "controllers", "episode"):
    assert not graph[low] & {"config", "sweep", "study", "summary", "plots", "cli", "bench"}, low


def test_the_docs_reference_is_the_generated_one():
  """docs/reference.md's sweep-file reference is what `mjx-reflex reference` prints: regenerate it
  with python -c 'from mjx_reflex import reference; print(reference.markdown())' when a field
  moves. The markers appear once each, in order, and nowhere else carries a copy."""
  from mjx_reflex import reference
  start, end = "<!-- reference:start -->\n", "<!-- reference:end -->"
  text = (ROOT / "docs" / "reference.md").read_text()
  assert text.count(start) == 1 and text.count(end) == 1
  assert text.index(start) < text.index(end)
  block = text.split(start, 1)[1].split(end, 1)[0]
  assert block == reference.markdown()
  for other in [ROOT / "README.md", ROOT / "BENCHMARKS.md", *(ROOT / "docs").glob("*.md")]:
    if other != ROOT / "docs" / "reference.md":
      assert "reference:start" not in other.read_text(), other
