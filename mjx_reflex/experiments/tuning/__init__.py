"""Tuning the reflexes' parameters with Optuna (``search``) and the held-out report (``report``)."""
