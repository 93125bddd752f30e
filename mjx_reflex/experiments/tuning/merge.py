"""A study's trials run on a host that reaches no shared database, added back to the study.

Such a host takes a copy of the study (its SQLite file, copied while no trial runs), runs
``mjx-reflex tune --worker --timeout SECONDS`` on the copy, and the copy comes back: ``merge``
adds its complete trials that the study lacks, as they were run (parameters, values, records,
times, the sampler's generation), numbered after the study's own. A trial is matched by its
parameters (every trial sees one fixed training draw, so a set has one answer:
``search.Objective``): the trials the two share from before the copy are not added again, nor
is one run on both, and merging the same copy twice adds nothing.
"""

from __future__ import annotations

import copy
import json
import pathlib

from mjx_reflex.experiments.config import ConfigError
from mjx_reflex.experiments.tuning import search


def storage_url(text: str) -> str:
  """A copy's storage: a database URL as given, or an SQLite file's path."""
  if "://" in text:
    return text
  path = pathlib.Path(text)
  if not path.is_file():
    raise ConfigError(f"--merge {text}: no such file; give a copy of the study's SQLite file "
                      f"or a database URL")
  return f"sqlite:///{path.resolve()}"


def _key(trial) -> str:
  return json.dumps(trial.params, sort_keys=True, default=str)


def merge(into, other) -> list[int]:
  """Add ``other``'s complete trials that ``into`` lacks to ``into`` (two Optuna studies of one
  tune file); returns the numbers they got there. A trial whose parameters ``into`` has
  completed already is left out: it ran on both hosts (the study keeps its own), or it is a
  copy (a set proposed again, ``Objective``), which ran nothing."""
  from optuna.trial import TrialState
  mine = into.get_trials(deepcopy=False)
  done = {_key(t) for t in mine if t.state == TrialState.COMPLETE}
  added, n = [], len(mine)
  for t in other.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
    if _key(t) in done:  # shared from before the copy, or run here too
      continue
    t = copy.deepcopy(t)
    t.system_attrs["merged_from_number"] = t.number
    into.add_trial(t)
    done.add(_key(t))
    added.append(n)
    n += 1
  return added


def run(tc: search.TuneConfig, url: str, other: str) -> list[int]:
  """``mjx-reflex tune --merge OTHER``: the copy's new trials added to the study in ``url``;
  both must hold this tune file's study (the same digest)."""
  other_url = storage_url(other)  # a missing copy: refused before the study is opened
  return merge(search.open_study(tc, url), search.open_study(tc, other_url))
