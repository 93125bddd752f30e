"""The engines by name: what ``make_engine(name, scene)`` builds, kept apart from the engines
themselves so that naming one (a command line's ``--engine`` choices) starts no JAX."""

# engine name -> "module:class" (imported only when the engine is made: the C engine needs no
# MJX, and ``mjx-reflex --help`` needs neither) or the class itself; ``register`` adds one
REGISTRY = {"mjx": "mjx_reflex.engines.mjx:MJXEngine",
            "mjx-warp": "mjx_reflex.engines.mjx:MJXWarpEngine",
            "c": "mjx_reflex.engines.c_mujoco:CEngine",
            "fake": "mjx_reflex.engines.fake:FakeEngine"}


def register(name: str, entry) -> None:
  """Register an engine under ``name``: its class, or "module:class" to import when made."""
  REGISTRY[name] = entry
