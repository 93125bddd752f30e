"""Typed values of a config file: numbers, names, choices and whole dataclasses from tables.

Every file kind (sweep, study, clutter, tune) reads its values through these, so a wrong value
is refused the same way whatever file holds it: a ``ConfigError`` whose message starts with
where the value is (``where``: the file and the key, e.g. ``"sweeps/x.toml: [grid] pitch_mm"``)
and says what it must be.
"""

from __future__ import annotations

import dataclasses
import math


class ConfigError(ValueError):
  """A config file that cannot be run; the message says what to fix."""


def number(where: str, value, integer: bool = False):
  """``value`` as a finite float (or, with ``integer``, an int); booleans are not numbers."""
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    raise ConfigError(f"{where} must be a{'n integer' if integer else ' number'}, got {value!r}")
  if integer:
    if isinstance(value, float):
      raise ConfigError(f"{where} must be an integer, got {value!r}")
    return value
  if not math.isfinite(value):
    raise ConfigError(f"{where} must be a finite number, got {value!r}")
  return float(value)


def positive_int(where: str, value) -> int:
  """``value`` as an integer >= 1."""
  n = number(where, value, integer=True)
  if n < 1:
    raise ConfigError(f"{where} must be an integer >= 1, got {value!r}")
  return n


def positive(where: str, value) -> float:
  """``value`` as a finite number > 0."""
  v = number(where, value)
  if not v > 0:
    raise ConfigError(f"{where} must be a positive number, got {value!r}")
  return v


def boolean(where: str, value) -> bool:
  """``value`` as true or false (TOML's own booleans only: "no" or 0 are refused)."""
  if not isinstance(value, bool):
    raise ConfigError(f"{where} must be true or false, got {value!r}")
  return value


def text(where: str, value) -> str:
  if not isinstance(value, str):
    raise ConfigError(f"{where} must be a string, got {value!r}")
  return value


def choice(where: str, value, choices) -> str:
  """``value``, one of ``choices``."""
  if value not in tuple(choices):
    raise ConfigError(f"{where} must be one of {tuple(choices)}, got {value!r}")
  return value


def names(where: str, value, known=None, allow_empty: bool = False) -> tuple[str, ...]:
  """A list of distinct names (each among ``known`` when given)."""
  if not (isinstance(value, list) and all(isinstance(v, str) for v in value)
          and (value or allow_empty)):
    raise ConfigError(f"{where} must be a{'' if allow_empty else ' non-empty'} list of names, "
                      f"got {value!r}")
  if len(set(value)) != len(value):
    raise ConfigError(f"{where} lists a name twice: {value}")
  for v in value:
    if known is not None and v not in known:
      raise ConfigError(f"{where}: unknown {v!r}; known: {', '.join(known)}")
  return tuple(value)


def typed(where: str, value, default):
  """``value`` converted to the type of the field's ``default``, or a ConfigError."""
  if isinstance(default, bool):
    return boolean(where, value)
  if isinstance(default, int):
    return number(where, value, integer=True)
  if isinstance(default, str):
    return text(where, value)
  if isinstance(default, tuple):
    if default and all(isinstance(d, str) for d in default):  # a list of names
      if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
        raise ConfigError(f"{where} must be a list of names, got {value!r}")
      return tuple(value)
    if not isinstance(value, list):
      raise ConfigError(f"{where} must be a list of numbers, got {value!r}")
    return tuple(number(f"{where}[{i}]", v) for i, v in enumerate(value))
  return number(where, value)  # floats, and fields whose default is None


def defaults(cls) -> dict:
  """The default of each field of the dataclass ``cls`` that has one."""
  out = {}
  for f in dataclasses.fields(cls):
    if f.default is not dataclasses.MISSING:
      out[f.name] = f.default
    elif f.default_factory is not dataclasses.MISSING:
      out[f.name] = f.default_factory()
  return out


def dataclass_from(section: str, cls, table: dict, source: str):
  """The dataclass ``cls`` from the file's ``[section]`` table: each value typed as its field's
  default, the class's own checks (``__post_init__``) turned into a ConfigError."""
  if not isinstance(table, dict):
    raise ConfigError(f"{source}: {section} must be a [{section}] table")
  known = defaults(cls)
  fields = {f.name for f in dataclasses.fields(cls)}
  unknown = sorted(set(table) - fields)
  if unknown:
    raise ConfigError(f"{source}: unknown key(s) {unknown} in [{section}]; known: "
                      f"{sorted(fields)}")
  values = {k: typed(f"{source}: [{section}] {k}", v, known.get(k)) for k, v in table.items()}
  try:
    return cls(**values)
  except (TypeError, ValueError) as e:
    raise ConfigError(f"{source}: [{section}] {e}") from None
