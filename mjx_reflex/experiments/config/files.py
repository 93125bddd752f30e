"""Config files as data: reading one (with the file it extends), overriding values, its digest,
and writing tables back out as TOML, whole or not at all.

A config file's tables are read into a plain dict (``read``); every change to a file is made to
that dict (``with_values``) and written with ``to_toml``: no file is ever edited as text.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import pathlib
import socket
import tomllib

from mjx_reflex.experiments.config.values import ConfigError


def digest(value) -> str:
  """A 16-hex-digit hash of a JSON-able value (keys sorted, tuples as lists)."""
  return hashlib.sha256(json.dumps(value, sort_keys=True, default=list).encode()).hexdigest()[:16]


def merge(base: dict, over: dict) -> dict:
  """``base`` with ``over``'s keys on top, table by table (a copy; neither is changed)."""
  out = copy.deepcopy(base)
  for k, v in over.items():
    out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
  return out


def read(text: str, source: str = "<file>", base_dir=None, _seen=()) -> dict:
  """A config file's tables, with the file it ``extends`` (``[sweep] extends``, a path from
  ``base_dir``) underneath: the file's own keys win, table by table. The result holds no
  ``extends`` (it is whole), and the base's ``[sweep] name`` is dropped (a run is named by its
  own file)."""
  try:
    raw = tomllib.loads(text)
  except tomllib.TOMLDecodeError as e:
    raise ConfigError(f"{source}: not valid TOML: {e}") from None
  parent = raw.get("sweep", {}).pop("extends", None) if isinstance(raw.get("sweep"), dict) else None
  if parent is None:
    return raw
  if not isinstance(parent, str):
    raise ConfigError(f"{source}: [sweep] extends must be the path of a sweep file")
  path = (pathlib.Path(base_dir or ".") / parent).resolve()
  if not path.is_file():
    raise ConfigError(f"{source}: [sweep] extends {parent!r}: no such file ({path})")
  if path in _seen:
    raise ConfigError(f"{source}: [sweep] extends {parent!r} goes round in a circle")
  base = read(path.read_text(), str(path), path.parent, _seen + (path,))
  base.get("sweep", {}).pop("name", None)
  return merge(base, raw)


def load(path, kind: str = "config") -> tuple[dict, str]:
  """(tables, source) of the file at ``path``; ``kind`` names it in the error if it is absent."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise ConfigError(f"{kind} file {path} does not exist")
  return read(path.read_text(), str(path), path.parent), str(path)


def with_values(raw: dict, values: dict, drop=("vary",)) -> dict:
  """A copy of ``raw`` less the tables ``drop``, each ``"section.key"`` of ``values`` set (a key
  may itself be dotted: ``"shelf.gap"``, ``"sweep.object"``)."""
  out = copy.deepcopy({k: v for k, v in raw.items() if k not in drop})
  for name, value in values.items():
    section, _, key = name.partition(".")
    out.setdefault(section, {})[key] = copy.deepcopy(value)
  return out


def flatten(table: dict, prefix: str = "") -> list[tuple[str, object]]:
  """("a.b.c", value) for every leaf of nested tables, in file order."""
  out = []
  for k, v in table.items():
    if isinstance(v, dict):
      out += flatten(v, f"{prefix}{k}.")
    else:
      out.append((f"{prefix}{k}", v))
  return out


def _value(where: str, v) -> str:
  if isinstance(v, bool):
    return "true" if v else "false"
  if isinstance(v, (int, float)):
    if not math.isfinite(v):
      raise ConfigError(f"{where} = {v!r} cannot be written: not a finite number")
    return repr(v) if isinstance(v, float) else str(v)
  if isinstance(v, str):
    return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
  if isinstance(v, (list, tuple)):
    return "[" + ", ".join(_value(f"{where}[{i}]", x) for i, x in enumerate(v)) + "]"
  raise ConfigError(f"{where} = {v!r} cannot be written as TOML (a {type(v).__name__})")


def to_toml(raw: dict) -> str:
  """Tables (numbers, strings, booleans, lists, nested tables) as TOML text that ``read`` gives
  back equal."""
  lines = []

  def table(name: str, t: dict):
    lines.append(f"[{name}]")
    subs = []
    for k, v in t.items():
      if isinstance(v, dict):
        subs.append((f"{name}.{k}", v))
      else:
        lines.append(f"{k} = {_value(f'[{name}] {k}', v)}")
    lines.append("")
    for sub in subs:
      table(*sub)

  for section, t in raw.items():
    if not isinstance(t, dict):
      raise ConfigError(f"{section} = {t!r}: a config file's top level holds tables only")
    table(section, t)
  return "\n".join(lines)


def write_atomic(path, data: str | bytes) -> None:
  """Write ``path`` whole or not at all (a temporary file renamed over it)."""
  path = pathlib.Path(path)
  # host and pid in the name: processes on several hosts may write the same file at once
  tmp = path.with_name(f".{path.name}.{socket.gethostname()}.{os.getpid()}.tmp")
  tmp.write_bytes(data.encode() if isinstance(data, str) else data)
  os.replace(tmp, path)


def write_json(path, value) -> None:
  """``value`` as indented JSON at ``path``, whole or not at all."""
  write_atomic(path, json.dumps(value, indent=2))
