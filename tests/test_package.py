"""The package's shape: its layers and import graph, its lazy public names, and the process-wide
settings it makes when imported."""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _flags_after_import(xla_flags, kernels=None, check=True):
  env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MJX_REFLEX_GPU_KERNELS")}
  if xla_flags is not None:
    env["XLA_FLAGS"] = xla_flags
  if kernels is not None:
    env["MJX_REFLEX_GPU_KERNELS"] = kernels
  env["PYTHONPATH"] = str(ROOT)
  code = "import os, mjx_reflex; print(os.environ['XLA_FLAGS'])"
  proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        check=check)
  return proc.stdout.strip() if check else proc


EIGEN = "--xla_cpu_multi_thread_eigen=false"
DETERMINISTIC = "--xla_gpu_deterministic_ops=true"
FAST = "--xla_gpu_deterministic_ops=false"


def test_import_sets_its_xla_flags_and_keeps_user_flags():
  assert _flags_after_import(None).split() == [EIGEN, FAST]  # fast GPU kernels by default
  both = _flags_after_import("--xla_force_host_platform_device_count=2")
  assert both.split() == ["--xla_force_host_platform_device_count=2", EIGEN, FAST]
  # a user who sets a flag either way keeps their choice
  assert _flags_after_import("--xla_cpu_multi_thread_eigen=true").split() == \
      ["--xla_cpu_multi_thread_eigen=true", FAST]
  assert _flags_after_import(DETERMINISTIC).split() == [DETERMINISTIC, EIGEN]
  assert _flags_after_import(DETERMINISTIC, kernels="fast").split() == [DETERMINISTIC, EIGEN]


def test_gpu_kernels_are_chosen_by_name():
  assert _flags_after_import(None, kernels="deterministic").split() == [EIGEN, DETERMINISTIC]
  assert _flags_after_import(None, kernels="fast").split() == [EIGEN, FAST]
  proc = _flags_after_import(None, kernels="exact", check=False)
  assert proc.returncode != 0
  assert "MJX_REFLEX_GPU_KERNELS must be one of ('fast', 'deterministic'), got 'exact'" in \
      proc.stderr


def test_the_command_line_asks_for_deterministic_kernels_before_jax_starts(monkeypatch):
  import mjx_reflex
  from mjx_reflex import cli
  seen = []
  # the cache set-up is the first thing that starts JAX: the flag must be in place by then
  monkeypatch.setattr(cli, "_enable_compile_cache", lambda: seen.append(os.environ["XLA_FLAGS"]))
  monkeypatch.setattr(cli, "cmd_run", lambda args: 0)
  for argv, want in ((["--deterministic", "sweep", "any.toml"], True), (["sweep", "any.toml"], False)):
    monkeypatch.setenv("XLA_FLAGS", f"{EIGEN} {FAST}")
    assert cli.main(argv) == 0
    assert mjx_reflex.gpu_deterministic_ops() is want and seen[-1] == os.environ["XLA_FLAGS"]


def test_gpu_deterministic_ops_reads_the_last_setting(monkeypatch):
  import mjx_reflex
  for flags, want in [("", False), ("--xla_gpu_deterministic_ops=true", True),
                      ("--xla_gpu_deterministic_ops", True),
                      ("--xla_gpu_deterministic_ops=false", False),
                      (f"{DETERMINISTIC} --xla_gpu_deterministic_ops=false", False),
                      (f"--xla_gpu_deterministic_ops=false {EIGEN} {DETERMINISTIC}", True)]:
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert mjx_reflex.gpu_deterministic_ops() is want, flags


# The layers, lowest first; the top-level modules (cli, bench) stand above them all. The package's
# root (mjx_reflex/__init__.py) is under every module: Python runs it before any of them, it
# imports none, and a module may read its own names (__version__, gpu_deterministic_ops).
LAYERS = ("sim", "control", "engines", "report", "experiments")
TOP = len(LAYERS)


def _modules(pkg: pathlib.Path) -> dict[str, pathlib.Path]:
  """Every module of the package in ``pkg`` (subpackages' too) by dotted name."""
  out = {}
  for path in sorted(pkg.rglob("*.py")):
    parts = path.relative_to(pkg.parent).with_suffix("").parts
    out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
  return out


def _package_imports(pkg: pathlib.Path = ROOT / "mjx_reflex", public=None) -> dict[str, set[str]]:
  """Each module of the package and the package modules it imports, anywhere in its file (inside
  functions too). ``from mjx_reflex import NAME`` of a public name (``public``: name -> module,
  the root's lazy names) imports the module that defines it; of another of the root's own names,
  the root."""
  import ast
  if public is None:
    import mjx_reflex
    public = {k: f"mjx_reflex.{v}" for k, v in mjx_reflex._PUBLIC.items()}
  root = pkg.name
  modules = _modules(pkg)
  graph = {}
  for name, path in modules.items():
    here = name if path.name == "__init__.py" else name.rpartition(".")[0]
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
      if isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:  # relative: from the module's package up
          up = here.split(".")[:len(here.split(".")) - node.level + 1]
          base = ".".join(up + ([node.module] if node.module else []))
        if base != root and not base.startswith(root + "."):
          continue
        for a in node.names:
          if f"{base}.{a.name}" in modules:
            deps.add(f"{base}.{a.name}")
          elif base == root and a.name in public:
            deps.add(public[a.name])
          else:
            deps.add(base)
      elif isinstance(node, ast.Import):
        deps |= {a.name for a in node.names if a.name == root or a.name.startswith(root + ".")}
    graph[name] = deps - {name}
  return graph


def _layer(module: str) -> int:
  """The layer of a module below the root: its index in LAYERS, TOP for cli and bench."""
  part = module.split(".")[1]
  return LAYERS.index(part) if part in LAYERS else TOP


def _upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
  """(module, what it imports) for every import of a higher layer."""
  return sorted((m, d) for m, deps in graph.items() if m != "mjx_reflex" for d in deps
                if d != "mjx_reflex" and _layer(d) > _layer(m))


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
  """An import cycle of ``graph`` as the path round it, or None."""
  state = {}

  def visit(node, path):
    state[node] = "open"
    for dep in sorted(graph.get(node, ())):
      if state.get(dep) == "open":
        return path + [node, dep]
      if dep not in state and (found := visit(dep, path + [node])):
        return found
    state[node] = "done"
    return None

  for node in sorted(graph):
    if node not in state and (found := visit(node, [])):
      return found
  return None


def test_every_module_of_every_layer_is_in_the_import_graph():
  graph = _package_imports()
  plain = [m for m, path in _modules(ROOT / "mjx_reflex").items() if path.name != "__init__.py"]
  assert len(plain) >= 25, plain
  assert {f"mjx_reflex.{layer}" for layer in LAYERS} <= set(graph)
  assert {"mjx_reflex.experiments.config", "mjx_reflex.report.areas", "mjx_reflex.sim.scene",
          "mjx_reflex.engines.mjx", "mjx_reflex.cli"} <= set(graph)
  # each module sits in a layer or at the top, never loose beside cli and bench
  assert {m for m in graph if m.count(".") == 1 and m.split(".")[1] not in LAYERS} == \
      {"mjx_reflex.cli", "mjx_reflex.bench", "mjx_reflex.registry", "mjx_reflex.reference"}
  # the root imports no module of the package (its public names are imported on first use)
  assert graph["mjx_reflex"] == set()
  # a layer's __init__ says what the layer is and imports nothing
  for layer in LAYERS:
    assert graph[f"mjx_reflex.{layer}"] == set(), layer


WINGS = ("config", "grid", "shelf", "tuning")  # experiments/, each importing only those before it


def test_the_experiments_wings_import_only_the_wings_before_them():
  graph = _package_imports()
  wing = lambda m: WINGS.index(m.split(".")[2]) if m.startswith("mjx_reflex.experiments.") else -1
  mods = [m for m in graph if m.startswith("mjx_reflex.experiments.")]
  assert {m.split(".")[2] for m in mods} == set(WINGS), mods
  back = sorted((m, d) for m in mods for d in graph[m] if wing(d) > wing(m))
  assert not back, back


def test_no_module_uses_another_modules_private_names():
  """A name with a leading underscore is its module's own: no other module of the package
  imports it or reaches it through the module (``other._name``)."""
  import ast
  modules = _modules(ROOT / "mjx_reflex")
  short = {name.rpartition(".")[2] for name in modules}
  found = []
  for name, path in modules.items():
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
      if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("mjx_reflex"):
        found += [(name, a.name) for a in node.names if a.name.startswith("_")
                  and not a.name.startswith("__")]
      if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
          and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
          and node.value.id in short and node.value.id not in ("self", "cls")):
        found.append((name, f"{node.value.id}.{node.attr}"))
  assert not found, found


def test_no_module_imports_one_that_imports_it_back():
  """The package reads top-down: its import graph has no cycle, however long."""
  cycle = _cycle(_package_imports())
  assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_module_imports_from_a_higher_layer():
  """sim < control < engines < report < experiments < cli and bench: a module imports from its
  own layer and those below, anywhere in its file."""
  assert _upward(_package_imports()) == []


def test_the_layer_check_finds_an_upward_import_inside_a_function(tmp_path):
  pkg = tmp_path / "mjx_reflex"
  for rel, text in {"__init__.py": "", "sim/__init__.py": "", "experiments/__init__.py": "",
                    "sim/a.py": "def f():\n  from mjx_reflex.experiments import b\n",
                    "experiments/b.py": "from mjx_reflex import A, __version__\n"}.items():
    (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
    (pkg / rel).write_text(text)
  graph = _package_imports(pkg, public={"A": "mjx_reflex.sim.a"})
  assert graph["mjx_reflex.sim.a"] == {"mjx_reflex.experiments.b"}
  assert graph["mjx_reflex.experiments.b"] == {"mjx_reflex.sim.a", "mjx_reflex"}
  assert _upward(graph) == [("mjx_reflex.sim.a", "mjx_reflex.experiments.b")]
  assert _cycle(graph) == ["mjx_reflex.experiments.b", "mjx_reflex.sim.a",
                           "mjx_reflex.experiments.b"]


def test_the_package_ships_the_files_it_reads():
  """An installed wheel holds what the package reads from beside its modules: the MJCF files and,
  through the link mjx_reflex/sweeps -> ../sweeps, the bandwidth study's files and what they
  extend (pyproject.toml's package data)."""
  import fnmatch
  import tomllib
  from mjx_reflex.experiments.grid import bandwidth
  from mjx_reflex.sim import scene
  pkg = ROOT / "mjx_reflex"
  shipped = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
      "package-data"]["mjx_reflex"]
  assert (pkg / "sweeps").is_symlink() and (pkg / "sweeps").resolve() == ROOT / "sweeps"
  assert bandwidth.STUDIES == ROOT / "sweeps" / "studies" / "bandwidth"  # as before the link
  read = [*scene.ASSETS.glob("*.xml"), ROOT / "sweeps" / "paper_grid.toml",
          *(bandwidth.STUDIES / spec[0] for spec in [*bandwidth.AXES.values(), bandwidth.MAP])]
  assert len(read) == 8
  for path in read:
    rel = (path.relative_to(ROOT / "sweeps") if path.is_relative_to(ROOT / "sweeps") else None)
    rel = f"sweeps/{rel}" if rel else str(path.relative_to(pkg))
    assert path.is_file() and any(fnmatch.fnmatch(rel, g) for g in shipped), rel


def _runs_without_jax(code: str) -> str:
  env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
  env["PYTHONPATH"] = str(ROOT)
  code = f"import sys\n{code}\nassert 'jax' not in sys.modules, 'jax was imported'\nprint('ok')"
  proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
  assert proc.returncode == 0, proc.stderr[-2000:]
  return proc.stdout


def test_importing_the_package_and_its_help_start_no_jax():
  _runs_without_jax("import mjx_reflex\nmjx_reflex.__all__\ndir(mjx_reflex)\nmjx_reflex.sim")
  out = _runs_without_jax("from mjx_reflex import cli\ntry:\n  cli.main(['--help'])\n"
                          "except SystemExit as e:\n  assert e.code == 0")
  assert "sweep" in out and "bench" in out


def test_the_public_names_are_importable_from_the_package():
  import mjx_reflex
  from mjx_reflex.engines import base
  from mjx_reflex.sim import scene
  assert mjx_reflex.build_scene is scene.build_scene
  assert mjx_reflex.make_engine is base.make_engine
  from mjx_reflex import CEngine, ControllerParams, run_sweep  # noqa: F401
  for name in mjx_reflex.__all__:
    assert getattr(mjx_reflex, name) is not None, name
  assert set(mjx_reflex.__all__) <= set(dir(mjx_reflex))
  with pytest.raises(AttributeError, match="no attribute 'sweep'"):
    mjx_reflex.sweep  # a module of the flat layout: gone, not silently kept


def test_the_reference_documents_every_key_each_file_kind_accepts():
  from mjx_reflex import reference
  from mjx_reflex.experiments.tuning import search
  assert set(reference.TUNE_DOC) == set(search.SECTIONS)
  for section, keys in search.SECTIONS.items():
    assert set(reference.TUNE_DOC[section]) == set(keys or ("SECTION.KEY",)), section
  text = reference.markdown()
  for section in ("shelf", "camera", "tune", "space", "train", "check", "heldout"):
    assert f"**[{section}]**" in text, section
  assert "| `box_sd_px` |" in text and "| `per_scene` |" in text and "| `heartbeat_s` |" in text


def test_the_docs_reference_is_the_generated_one():
  """docs/reference.md's sweep-file reference is what `mjx-reflex reference` prints: regenerate it
  with python -c 'from mjx_reflex import reference; print(reference.markdown())'
  when a field moves. The markers appear once each, in order, and nowhere else carries a copy."""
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
