"""The controllers, above ``sim``: Section IV of the paper as pure functions (``reflexes``) and the
baseline, partial-reflex and full-reflex controllers as one branchless JAX program
(``controllers``). They read sensor readings and the scene's facts, and know nothing of how the
physics is stepped.
"""
