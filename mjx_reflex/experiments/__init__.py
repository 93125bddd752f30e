"""What a user runs, above ``report``: sweep files, their validation and ``[vary]`` variants
(``config``), the generated reference of their keys (``reference``), the resumable grid-sweep
runner (``sweep``), parameter studies (``study``), the calibration protocol (``calibrate``), the
bandwidth study (``bandwidth``), grasps aimed at a depth camera's target (``targets``), the
cluttered-shelf experiment (``clutter``) and device scaling (``scaling``).
"""
