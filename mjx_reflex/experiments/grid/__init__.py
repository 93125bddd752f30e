"""The grid experiments: a sweep of the paper's displacement grid and what is built of sweeps
(studies, the calibration, the bandwidth study, device scaling)."""
