"""The config toolkit: every file kind (sweep, study, calibration, clutter, shelf study, tune)
is read, validated and written through it.

* ``values``: typed values (numbers, names, choices) and dataclasses from tables.
* ``files``: reading a file with the one it extends, overrides, digests, TOML out, atomic writes.
* ``vary``: a study's ``[vary]`` table and the one combiner of its variants.
* ``sweep``: the sweep file (``SweepConfig``), the base of every other kind.

The names a user of the package needs are here: ``config.load_config``, ``config.ConfigError``,
``config.variants``, ...
"""

from mjx_reflex.experiments.config.values import (ConfigError, boolean, choice, dataclass_from,
                                                  defaults, names, number, positive,
                                                  positive_int, text, typed)
from mjx_reflex.experiments.config.files import (digest, flatten, load, merge, read, to_toml,
                                                 with_values, write_atomic, write_json)
from mjx_reflex.experiments.config.vary import DESIGNS, Vary, combine, variant_ids
from mjx_reflex.experiments.config.sweep import (ADDED_AT_DEFAULT, CALIBRATION_TARGETS, ENGINES,
                                                 GRID_KEYS, PARAMETER_SECTIONS, SECTIONS, SIDES,
                                                 SWEEP_KEYS, Calibration, SweepConfig, Variant,
                                                 base_value, config_from_raw, load_config,
                                                 parse_config, parse_grid, pick_engine, variants)
