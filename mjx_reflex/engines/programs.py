"""Rollout programs kept on disk: a second run of a sweep traces nothing.

JAX traces a jitted function in every new process, and the rollout program's trace (sensors,
controller, the physics step under ``vmap`` and ``scan``) is seconds on a GPU host, tens of
seconds on a small CPU, before the persistent XLA cache can hand back the compiled executable.
``Saved`` wraps such a function: the first call for a set of argument shapes exports it
(``jax.export``: the traced program as serialised StableHLO) into a file named by a key of
everything that shapes the program, and every call, that one included, runs the exported
program. A later process with the same key loads the file instead of tracing; the compile that
follows is XLA's, which its disk cache answers. Cold and warm runs thus run one program and give
the same bits.

What shapes a program, and so goes into its key (``program_key``): the sources of the layers a
rollout follows from (``sim``, ``control``, ``engines``), the compiled scene (its MuJoCo model
and its other fields), the engine's settings (``static``), the arguments' shapes, dtypes and
tree (a parameter set's static fields are in its tree), the versions of JAX, jaxlib, MuJoCo and
MJX, and the platform. A stale file is never found: any change to these makes another key.

The folder: ``MJX_REFLEX_PROGRAMS``, else ``programs/`` beside JAX's disk cache when one is set,
else ``~/.cache/mjx_reflex/programs``; an empty ``MJX_REFLEX_PROGRAMS`` turns saving off.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import os
import pathlib
import pickle

import jax
import mujoco
import numpy as np

_PACKAGE = pathlib.Path(__file__).resolve().parents[1]
_LAYERS = ("sim", "control", "engines")
_VERSIONS = ("jax", "jaxlib", "mujoco", "mujoco-mjx")
_sources_digest: str | None = None


def folder() -> pathlib.Path | None:
  """Where programs are kept; None when saving is off."""
  env = os.environ.get("MJX_REFLEX_PROGRAMS")
  if env is not None:
    return pathlib.Path(env) if env else None
  xla = jax.config.jax_compilation_cache_dir
  if xla:
    return pathlib.Path(xla) / "programs"
  return pathlib.Path.home() / ".cache" / "mjx_reflex" / "programs"


# sources of the layers that no program or outcome follows from: auto's choice of an engine (its
# measured priors change with every GPU run)
_NOT_IN_PROGRAMS = ("engines/choice.py",)


def sources_digest() -> str:
  """A hash of the package layers' sources (computed once a process)."""
  global _sources_digest
  if _sources_digest is None:
    h = hashlib.sha256()
    for p in sorted(q for layer in _LAYERS for q in (_PACKAGE / layer).rglob("*")
                    if q.suffix in (".py", ".xml")
                    and q.relative_to(_PACKAGE).as_posix() not in _NOT_IN_PROGRAMS):
      h.update(p.relative_to(_PACKAGE).as_posix().encode())
      h.update(p.read_bytes())
    _sources_digest = h.hexdigest()
  return _sources_digest


def versions() -> dict:
  """The versions of the libraries a rollout's last bits depend on: JAX, jaxlib, MuJoCo, MJX."""
  return {d: importlib.metadata.version(d) for d in _VERSIONS}


def scene_digest(scene) -> str:
  """A hash of a compiled scene: its MuJoCo model's bytes and every other field's value."""
  h = hashlib.sha256()
  buf = np.zeros(mujoco.mj_sizeModel(scene.model), np.uint8)
  mujoco.mj_saveModel(scene.model, None, buf)
  h.update(buf.tobytes())
  rest = {f.name: getattr(scene, f.name) for f in dataclasses.fields(scene) if f.name != "model"}
  h.update(pickle.dumps(rest, protocol=4))
  return h.hexdigest()


def signature(args: tuple) -> tuple:
  """What of ``args`` (arrays, or ``jax.ShapeDtypeStruct``) shapes a program: their tree (a
  parameter set's static fields are in it) and each leaf's shape and dtype."""
  leaves, tree = jax.tree.flatten(args)
  dtype = lambda x: x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype
  return str(tree), tuple((tuple(np.shape(x)), str(dtype(x))) for x in leaves)


def program_key(scene, static: dict, args: tuple, fixed: str | None = None) -> str:
  """The key of the program an engine with settings ``static`` traces for ``scene`` and
  ``args``; ``fixed``: ``fixed_part(scene, static)``, where the caller keeps it."""
  fixed = fixed or fixed_part(scene, static)
  return hashlib.sha256(f"{fixed}\n{signature(args)!r}".encode()).hexdigest()[:32]


def fixed_part(scene, static: dict) -> str:
  """The part of a program's key that its arguments do not change: the sources, the scene, the
  engine's settings, the versions and the platform."""
  return "\n".join([sources_digest(), scene_digest(scene), repr(sorted(static.items())),
                    repr(sorted(versions().items())), jax.default_backend()])


class Saved:
  """``fn`` (a function of arrays, as ``jax.jit`` takes) run through its export, kept on disk.

  Args:
    fn: the function.
    scene, static: what its key takes from the engine (``program_key``).
    name: the files' prefix.

  The export is of ``fn`` on the flat list of its arguments' leaves, so that no pytree type
  needs registering for serialisation; the file holds it and the output's tree.
  ``loaded`` counts the programs read from disk, ``exported`` those traced (and written).
  """

  def __init__(self, fn, scene, static: dict, name: str):
    self.fn, self.scene, self.static, self.name = fn, scene, static, name
    self.loaded = self.exported = 0
    self._fixed: str | None = None  # fixed_part, made at the first call
    self._calls: dict = {}  # signature -> (the jitted call of the exported program, output tree)

  def _program(self, args):
    sig = signature(args)
    if sig not in self._calls:
      self._fixed = self._fixed or fixed_part(self.scene, self.static)
      key = program_key(self.scene, self.static, args, self._fixed)
      where = folder()
      path = where / f"{self.name}-{key}.jax" if where else None
      got = _read(path)
      if got is not None:
        self.loaded += 1
      else:
        got = self._export(args)
        self.exported += 1
        if path is not None:
          _write(path, pickle.dumps({"exported": bytes(got[0].serialize()), "out_tree": got[1]}))
      exp, out_tree = got
      self._calls[sig] = (jax.jit(exp.call), out_tree)
    return self._calls[sig]

  def _export(self, args):
    """(the export of ``fn`` on ``args``' leaves, its output's tree): the one trace."""
    leaves, in_tree = jax.tree.flatten(args)
    out_tree = []

    def flat(*xs):
      out, tree = jax.tree.flatten(self.fn(*jax.tree.unflatten(in_tree, xs)))
      out_tree.append(tree)
      return out

    spec = [jax.ShapeDtypeStruct(np.shape(x), x.dtype) for x in leaves]
    exp = jax.export.export(jax.jit(flat))(*spec)
    return exp, out_tree[0]

  def __call__(self, *args):
    call, out_tree = self._program(args)
    return jax.tree.unflatten(out_tree, call(*jax.tree.leaves(args)))

  def lower(self, *args) -> "Lowered":
    """The program for ``args``, lowered (``.compile()`` it, as a jitted function's)."""
    call, out_tree = self._program(args)
    return Lowered(call.lower(*jax.tree.leaves(args)), out_tree)


@dataclasses.dataclass
class Lowered:
  """A saved program lowered for some arguments; ``compile()`` gives a callable of those
  arguments (structured, as the wrapped function's) with the executable's
  ``memory_analysis``."""

  lowered: object
  out_tree: object

  def compile(self) -> "Compiled":
    return Compiled(self.lowered.compile(), self.out_tree)


@dataclasses.dataclass
class Compiled:
  executable: object
  out_tree: object

  def __call__(self, *args):
    return jax.tree.unflatten(self.out_tree, self.executable(*jax.tree.leaves(args)))

  def memory_analysis(self):
    return self.executable.memory_analysis()


def _read(path: pathlib.Path | None):
  """(exported program, output tree) from ``path``; None when absent or unreadable (a torn or
  foreign file is traced anew and replaced)."""
  if path is None or not path.exists():
    return None
  try:
    saved = pickle.loads(path.read_bytes())
    return jax.export.deserialize(bytearray(saved["exported"])), saved["out_tree"]
  except Exception:  # any unreadable file: the program is traced again
    return None


def _write(path: pathlib.Path, blob: bytes) -> None:
  """Write ``blob`` to ``path`` atomically; a folder that cannot be written leaves no file."""
  try:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(blob)
    tmp.replace(path)
  except OSError:
    pass
