"""Results made numbers, tables and figures, above ``engines``: success cells, areas and their
intervals (``areas``), the results table, ``summary.json`` and a run's provenance (``summary``),
the golden numbers CI checks (``golden``), the figures (``plots``) and rollout videos
(``video``). It takes runs, sweep files and scenes as data and imports nothing from
``experiments``.
"""
