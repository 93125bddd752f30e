"""What a user runs, above ``report``, in wings that import only the wings before them:

* ``config``: the config toolkit every file kind is read, validated and written through, and
  the sweep file itself.
* ``grid``: the grid experiments: the resumable grid sweep (``sweep``), parameter studies
  (``study``), the calibration protocol (``calibrate``), the bandwidth study (``bandwidth``)
  and device scaling (``scaling``).
* ``shelf``: the cluttered-shelf experiment: its file (``config``), its world (``world``), its
  rounds and their resume (``rounds``), its tables (``report``); grasps aimed at a camera's
  target on a clear table (``targets``); the shelf study (``density``).
* ``tuning``: the Optuna search of the reflexes' parameters (``search``) and its held-out report
  (``report``).

``mjx_reflex.registry`` names each experiment with its file kind, default file and output
folder; the command line is made from it.
"""
