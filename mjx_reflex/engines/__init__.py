"""Rollouts, above ``control``: one grasp attempt's inputs, perturbations, bookkeeping and outcome
(``episode``), what every engine is, its start check and the registry by name (``base``), and
the two engines that step it: MJX, the whole batch as one compiled program on an accelerator
(``mjx``), and C MuJoCo's batch of simulations on the host's cores (``c_mujoco``).
"""
