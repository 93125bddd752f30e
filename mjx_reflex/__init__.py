"""mjx-reflex: a JAX-vectorised grasp-robustness benchmark on MuJoCo MJX.

Reproduces, in simulation, the reflexive-grasping experiment of SaLoutos et al. (ICRA 2023).
Start at ``scene.build_scene``, ``controllers.make_controllers`` and ``rollout.MJXEngine``, or run
``mjx-reflex sweep sweeps/paper_grid.toml``.
"""

__version__ = "0.1.0"
