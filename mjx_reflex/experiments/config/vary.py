"""A study's ``[vary]`` table: which parameters it varies over which values, and how they combine.

One combiner serves every study kind (a sweep study, a calibration, a shelf study). Its
``design`` (``DESIGNS``):

* ``one-at-a-time``: each parameter over its values, the others as the file has them. Given the
  file's own values (``base``), the file itself comes first (the variant with no values) and a
  value equal to the file's is skipped (it would repeat the base); without ``base``, every
  value is a variant (a study whose variants all stand beside a result made elsewhere).
* ``grid``: every combination of the parameters' values.
* ``together``: the i-th value of every parameter at once (lists of one length), one axis.
"""

from __future__ import annotations

import dataclasses
import itertools
import json

from mjx_reflex.experiments.config.files import flatten
from mjx_reflex.experiments.config.values import ConfigError

DESIGNS = ("one-at-a-time", "grid", "together")


@dataclasses.dataclass(frozen=True)
class Vary:
  """A ``[vary]`` table: the design and each parameter's values, in file order."""

  design: str
  params: tuple[tuple[str, tuple], ...]

  @property
  def names(self) -> tuple[str, ...]:
    return tuple(n for n, _ in self.params)


def parse(table: dict, source: str, allowed, default_design: str = "one-at-a-time") -> Vary:
  """The ``[vary]`` table of the file ``source``. ``allowed(name)``: None if the dotted
  parameter name may be varied, else the message that says which may."""
  table = dict(table)
  design = table.pop("design", default_design)
  if design not in DESIGNS:
    raise ConfigError(f"{source}: [vary] design must be one of {DESIGNS}, got {design!r}")
  params = []
  for name, values in flatten(table):
    why = allowed(name)
    if why:
      raise ConfigError(f"{source}: [vary] {name!r} {why}")
    if not (isinstance(values, list) and values):
      raise ConfigError(f"{source}: [vary] {name} must be a non-empty list of values")
    # in step with others, one parameter may repeat a value; alone or in a grid it is a typo
    if design != "together" and len({json.dumps(v) for v in values}) != len(values):
      raise ConfigError(f"{source}: [vary] {name} lists a value twice")
    params.append((name, tuple(values)))
  if not params:
    raise ConfigError(f"{source}: [vary] names no parameter to vary")
  if design == "together":
    if len({len(v) for _, v in params}) != 1:
      raise ConfigError(f"{source}: [vary] design \"together\" moves every parameter in step: "
                        f"give each the same number of values, got "
                        f"{ {n: len(v) for n, v in params} }")
    steps = [json.dumps([v[i] for _, v in params]) for i in range(len(params[0][1]))]
    if len(set(steps)) != len(steps):
      raise ConfigError(f"{source}: [vary] two steps of design \"together\" set the same values")
  return Vary(design=design, params=tuple(params))


def combine(vary: Vary, base: dict | None = None) -> list[dict]:
  """The values of each variant, ``{dotted name: value}``, in order (module docstring).
  ``base``: the file's own value of each parameter, for ``one-at-a-time``."""
  lists = [v for _, v in vary.params]
  if vary.design == "grid":
    return [dict(zip(vary.names, vs)) for vs in itertools.product(*lists)]
  if vary.design == "together":
    return [dict(zip(vary.names, vs)) for vs in zip(*lists)]
  if base is None:
    return [{n: v} for n, vs in vary.params for v in vs]
  return [{}] + [{n: v} for n, vs in vary.params for v in vs if v != base[n]]


def variant_ids(combos: list[dict]) -> list[str]:
  """Each variant's id: "base" for the file itself, else ``vNNN`` by its place in the list."""
  return ["base" if not c else f"v{i:03d}" for i, c in enumerate(combos)]
