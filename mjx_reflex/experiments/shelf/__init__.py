"""The paper's second experiment, a camera-aimed hand clearing cluttered shelves
(``rounds``: the loop, what a run writes and how it resumes), and its relatives.

The names a user needs are here (``shelf.load``, ``shelf.run``, ``shelf.World``, ...); the
modules, in the order they build on one another: ``config`` (the clutter file and the scenes'
layouts), ``world`` (the compiled scene, the camera, the settling, the shelves' state),
``report`` (the tables), ``rounds`` (plan, trials, advance; a run and its resume);
``targets`` (grasps aimed at a camera's target on a clear table) and ``density`` (the shelf
study) beside them.
"""

from mjx_reflex.experiments.shelf.config import (ABSENT, BASELINE_WIDTHS, CLUTTER_SEED, GRASP_ZS,
                                                 ON_SHELF, PICKED, ClutterConfig, Shelf,
                                                 check_layouts, footprint, from_raw, layout,
                                                 load)
from mjx_reflex.experiments.shelf.world import (HAND_AWAY, State, World, first_state,
                                                upright_on_board)
from mjx_reflex.experiments.shelf.report import format_table, summarize
from mjx_reflex.experiments.shelf.rounds import (RESULTS, SCENES, STAMP, SUMMARY, advance, aims,
                                                 clear, plan, play_round, resume, run, run_trials,
                                                 scene_table, scenes_open, show, state_path,
                                                 state_problem, step_problem, trials_path,
                                                 trials_problem)
